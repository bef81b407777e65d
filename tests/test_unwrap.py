"""The atlas: square texels, gutters, and many charts in a small texture."""

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from bake.errors import UVError
from bake.mesh import (
    Mesh,
)
from bake.simplify import simplify
from bake.texels import texel_samples
from bake.unwrap import HALF_PACK_PX, SPLIT_FACES, check_uvs, unwrap
from fixtures import shapes


def _chart_gap_px(uvs_px: np.ndarray, faces: np.ndarray, reach: float = 16.0) -> float:
    """Smallest distance in texels between the boundaries of two different charts, from points
    0.1 texel apart along every boundary edge; inf when none are within `reach`. A chart is faces
    joined by vertices or by the same UV (xatlas's charts can touch themselves at a point)."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    count = len(uvs_px)
    _, same_uv = np.unique(uvs_px, axis=0, return_inverse=True)
    links = np.concatenate([edges, np.stack([np.arange(count), count + same_uv.ravel()], axis=1)])
    _, chart = connected_components(
        coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(2 * count, 2 * count)), directed=False
    )
    _, inverse, uses = np.unique(np.sort(edges, axis=1), axis=0, return_inverse=True, return_counts=True)
    boundary = edges[uses[inverse.ravel()] == 1]
    a, b = uvs_px[boundary[:, 0]], uvs_px[boundary[:, 1]]
    steps = np.ceil(np.linalg.norm(b - a, axis=1) / 0.1).astype(int) + 2
    edge = np.repeat(np.arange(len(boundary)), steps)
    t = np.concatenate([np.linspace(0.0, 1.0, n) for n in steps])[:, None]
    points, owner = a[edge] * (1 - t) + b[edge] * t, chart[boundary[edge, 0]]
    gap = np.inf
    for one in np.unique(owner):
        mine = points[owner == one]
        lo, hi = mine.min(axis=0) - reach, mine.max(axis=0) + reach
        near = (owner != one) & np.all((points >= lo) & (points <= hi), axis=1)
        if near.any():
            gap = min(gap, float(cKDTree(points[near]).query(mine, distance_upper_bound=reach)[0].min()))
    return gap


def test_unwrap_fits_the_texture_with_square_texels_and_a_gutter(torus):
    low = simplify(torus, target_faces=1000).mesh
    result = unwrap(low, size_px=256, padding_px=4)
    uv = result.mesh.uvs
    assert uv.min() >= 0 and uv.max() <= 1
    assert max(result.atlas_px) <= 256 and max(result.atlas_px) >= 0.9 * 256
    # Split vertices keep the position and normal of the vertex they came from.
    assert np.array_equal(result.mesh.positions, low.positions[result.source_vertex])
    check_uvs(result.mesh, "low")
    # The gutter it reports is there, measured between the charts' edges.
    assert result.gutter_px == 4 and _chart_gap_px(uv * 256, result.mesh.faces) >= 4
    with pytest.raises(UVError, match="no texture coordinates"):
        check_uvs(low, "low.obj")


def test_a_large_texture_is_packed_at_half_its_side_and_keeps_the_gutter(torus):
    # From HALF_PACK_PX up the charts are packed at half the side, then scaled twice as far.
    low = simplify(torus, target_faces=1000).mesh
    result = unwrap(low, size_px=HALF_PACK_PX, padding_px=4)
    uv = result.mesh.uvs
    assert uv.min() >= 0 and uv.max() <= 1 and max(result.atlas_px) == HALF_PACK_PX
    assert result.gutter_px == 4 and _chart_gap_px(uv * HALF_PACK_PX, result.mesh.faces, reach=24.0) >= 4
    assert texel_samples(result.mesh, size_px=HALF_PACK_PX).overlapping == 0


def test_unwrap_fits_many_charts_into_a_small_texture():
    # Forty separate spheres give far more charts than 64 px hold with 4 px gutters at their
    # first packing: the charts shrink, then the packing gutter narrows, and the atlas fits.
    spheres = [shapes.uv_sphere(rings=6) for _ in range(40)]
    offsets = np.cumsum([0] + [s.vertex_count for s in spheres])
    low = Mesh(
        positions=np.concatenate([s.positions + (3.0 * i, 0.0, 0.0) for i, s in enumerate(spheres)]),
        faces=np.concatenate([s.faces + o for s, o in zip(spheres, offsets, strict=False)]),
    )
    result = unwrap(low, size_px=64, padding_px=4)
    assert result.charts >= 40 and max(result.atlas_px) <= 64
    assert result.mesh.uvs.min() >= 0 and result.mesh.uvs.max() <= 1
    assert 0 < result.gutter_px <= 4
    assert _chart_gap_px(result.mesh.uvs * 64, result.mesh.faces) >= result.gutter_px - 0.05
    print(f"{result.charts} charts at 64 px: gutter {result.gutter_px:.2f} px")


def test_a_large_mesh_is_charted_in_pieces_and_packed_as_one_atlas(torus):
    # Over SPLIT_FACES faces, xatlas charts pieces of the mesh on threads of their own; the
    # atlas is still one texture, the faces keep their order, and the charts keep the gutter.
    low = torus
    assert len(low.faces) >= 2 * SPLIT_FACES
    result = unwrap(low, size_px=1024, padding_px=4)
    out = result.mesh
    assert len(out.faces) == len(low.faces)
    assert np.array_equal(out.positions[out.faces], low.positions[low.faces])
    assert np.array_equal(out.positions, low.positions[result.source_vertex])
    assert out.uvs.min() >= 0 and out.uvs.max() <= 1 and max(result.atlas_px) == 1024
    samples = texel_samples(out, size_px=1024)
    assert samples.overlapping == 0
    assert result.gutter_px == 4 and _chart_gap_px(out.uvs * 1024, out.faces) >= 4
    coverage = float(samples.covered.mean())
    print(f"{len(low.faces)} faces: {result.charts} charts, {coverage:.1%} of the texture covered")
    assert coverage >= 0.5


def test_the_atlas_does_not_depend_on_the_mesh_scale_or_place():
    # xatlas sees a mesh of any size or place at unit area about the origin (at 1e19 its float32
    # squares overflowed and it looped); a mesh of ordinary size is given to it as it is.
    mesh = shapes.uv_sphere(rings=10)

    def atlas(scale: float, offset: float):
        return unwrap(Mesh(mesh.positions * scale + offset, mesh.faces), size_px=256, padding_px=4)

    ordinary, tiny, huge, far = atlas(1.0, 0.0), atlas(1e-9, 0.0), atlas(1e11, 3e11), atlas(1.0, 1e7)
    for other in (huge, far):
        assert other.charts == tiny.charts and other.atlas_px == tiny.atlas_px
        assert np.abs(other.mesh.uvs - tiny.mesh.uvs).max() < 1e-4
    assert abs(tiny.charts - ordinary.charts) <= 2 and tiny.gutter_px == ordinary.gutter_px == 4
