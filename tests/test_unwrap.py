"""The atlas: square texels, gutters, and many charts in a small texture."""

import numpy as np
import pytest

from bake.errors import UVError
from bake.mesh import (
    Mesh,
)
from bake.simplify import simplify
from bake.unwrap import check_uvs, unwrap
from fixtures import shapes


def test_unwrap_fits_the_texture_with_square_texels_and_a_gutter(torus):
    low = simplify(torus, target_faces=1000).mesh
    result = unwrap(low, size_px=256, padding_px=4)
    uv = result.mesh.uvs
    assert uv.min() >= 0 and uv.max() <= 1
    assert max(result.atlas_px) <= 256 and max(result.atlas_px) >= 0.9 * 256
    # Split vertices keep the position and normal of the vertex they came from.
    assert np.array_equal(result.mesh.positions, low.positions[result.source_vertex])
    check_uvs(result.mesh, "low")
    with pytest.raises(UVError, match="no texture coordinates"):
        check_uvs(low, "low.obj")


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
    print(f"{result.charts} charts at 64 px: gutter {result.gutter_px:.2f} px")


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
