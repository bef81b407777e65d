"""UV atlas for the low-poly mesh (xatlas), or the UVs the mesh already has.

xatlas packs charts in texel units. A fixed `resolution` makes it choose a
small scale (a 1024 request packs into about 350 x 380 texels) and can give a
non-square atlas, so instead the charts are packed once at a guessed
texels-per-unit with gutters PAD_HEADROOM times wider than asked, and the whole
atlas is then scaled uniformly so its longer side is `size_px`: texels stay
square, the atlas fills the texture's side, and the gutters stay at least
`padding_px` texels.
"""

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bake.errors import UVError
from bake.mesh import Mesh, with_smooth_normals

__all__ = ["Unwrapped", "unwrap", "check_uvs"]

# Square root of the surface area, and distance of the box centre from the origin, within which
# xatlas is given the mesh as it is (see _pack).
ORDINARY_SIZE = (1e-3, 1e4)
# Gutters are packed this much wider than asked, so the atlas can be scaled down to fit.
PAD_HEADROOM = 1.25


@dataclass(frozen=True, slots=True)
class Unwrapped:
    mesh: Mesh  # vertices split at chart seams; normals carried over
    source_vertex: NDArray[np.int64]  # (V',) vertex of the input mesh each output vertex came from
    charts: int
    atlas_px: tuple[int, int]  # packed width and height in texels
    gutter_px: float  # the gutter kept between charts: `padding_px` unless too many charts left no room


def _pack(mesh: Mesh, texels_per_unit: float, padding_px: int) -> tuple[object, int, int]:
    """xatlas's charts and packing, in coordinates it can work with.

    xatlas needs only the shape, and works in float32: at 1e19 its squared lengths overflow
    (an `isNormalized` assertion that loops while memory grows), at 1e-20 they underflow, and
    far from the origin the shape drowns in rounding.
    """
    import xatlas

    positions, scale = mesh.positions, 1.0
    size = math.sqrt(_area(positions, mesh.faces))
    centre = 0.5 * (positions.min(axis=0) + positions.max(axis=0))
    # xatlas's tolerances are absolute, tuned for meshes of about unit size: a mesh of ordinary
    # size and place is given as it is (the atlas of every earlier bake stays bit for bit), any
    # other is moved to the origin and scaled to unit area.
    if not (ORDINARY_SIZE[0] <= size <= ORDINARY_SIZE[1]) or np.abs(centre).max() > ORDINARY_SIZE[1]:
        positions, scale = (positions - centre) / max(size, 1e-300), max(size, 1e-300)
    atlas = xatlas.Atlas()
    atlas.add_mesh(
        positions.astype(np.float32),
        mesh.faces.astype(np.uint32),
        None if mesh.normals is None else mesh.normals.astype(np.float32),
    )
    pack = xatlas.PackOptions()
    pack.padding = int(padding_px)
    pack.bilinear = True
    pack.texels_per_unit = float(texels_per_unit * scale)
    pack.resolution = 0
    atlas.generate(pack_options=pack)
    return atlas, int(atlas.width), int(atlas.height)


def _area(positions: NDArray[np.float64], faces: NDArray[np.int64]) -> float:
    corners = positions[faces]
    return float(
        0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1).sum()
    )


def unwrap(mesh: Mesh, *, size_px: int, padding_px: int = 4, name: str = "low-poly") -> Unwrapped:
    """Charts and packing by xatlas into a square `size_px` texture.

    Parameters
    ----------
    mesh : Mesh
        Low-poly mesh; its smooth normals are computed first (welded) if it has none,
        so the split vertices keep the normals of the unsplit mesh.
    size_px : int
        Side of the texture the atlas is packed for.
    padding_px : int
        Minimum gutter between charts, in texels.
    """
    mesh = with_smooth_normals(mesh)
    area = _area(mesh.positions, mesh.faces)
    # First guess: charts cover about half of the texture.
    tpu = float(np.sqrt(0.5 * size_px * size_px / max(area, 1e-300)))
    # Pack once with wider gutters, then scale the whole atlas to the texture: the gutters
    # scale too, and stay at least `padding_px` while the scale is at least 1 / PAD_HEADROOM.
    # A 50k-face mesh takes about 7 s per xatlas pack, so one pack instead of a search matters.
    # Where many charts make the gutters alone outgrow the texture, the charts shrink first,
    # then the packing gutter narrows to what is needed (xatlas pads each chart on every side,
    # plus a texel for bilinear: charts packed with padding P lie 2P + 2 texels apart, measured
    # on the armadillo at P = 2, 4, 8), and as a last resort the gutter shrinks with the atlas.
    best = None
    last = None
    for packed_padding, gap in (
        (math.ceil(padding_px * PAD_HEADROOM), math.ceil(padding_px * PAD_HEADROOM)),
        (math.ceil(padding_px / 2), 2 * math.ceil(padding_px / 2) + 2),
    ):
        previous_side = math.inf
        for _ in range(8):
            atlas, width, height = _pack(mesh, tpu, packed_padding)
            side = max(width, height, 1)
            scale = size_px / side
            last = (atlas, width, height, scale, gap * scale)
            if scale * gap >= padding_px:
                best = last
                break
            if side > 0.97 * previous_side:
                break  # the gutters, not the charts, set the atlas's size now
            previous_side = side
            # Charts too large for the gutters to survive the shrink: shrink the charts instead.
            tpu *= scale * gap / padding_px * 0.98
        if best is not None:
            break
    assert last is not None
    atlas, width, height, scale, gutter = best if best is not None else last
    vmapping, indices, uv = atlas[0]  # type: ignore[index]
    source = np.asarray(vmapping, dtype=np.int64)
    texel = np.asarray(uv, dtype=np.float64) * np.array([width, height], dtype=np.float64)
    uvs = texel * (scale / float(size_px))
    out = Mesh(
        positions=mesh.positions[source],
        faces=np.asarray(indices, dtype=np.int64).reshape(-1, 3),
        uvs=uvs,
        normals=None if mesh.normals is None else mesh.normals[source],
    )
    atlas_px = (min(size_px, round(width * scale)), min(size_px, round(height * scale)))
    return Unwrapped(out, source, int(atlas.chart_count), atlas_px, min(float(padding_px), gutter))  # type: ignore[attr-defined]


def check_uvs(mesh: Mesh, name: str) -> Mesh:
    """The mesh if it has usable UVs, else `UVError` naming `name`."""
    if mesh.uvs is None:
        raise UVError(f"{name}: the mesh has no texture coordinates (`unwrap` makes an atlas)")
    corner_uvs = mesh.uvs[mesh.faces]
    e1 = corner_uvs[:, 1] - corner_uvs[:, 0]
    e2 = corner_uvs[:, 2] - corner_uvs[:, 0]
    signed = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    if not (signed != 0).any():
        raise UVError(f"{name}: every face has zero UV area")
    return mesh
