"""Base colour: the dense surface's colour at each sample's hit, averaged over the texel's samples
in linear light: its material's base colour factor, times its texture at the hit's UV (trilinear,
the level from the sample's footprint on the dense surface), times its vertex colour, of those
the mesh has.

The footprint: a sample covers 1 / (size_px * per_side) of the low-poly's UV square, so
sqrt(world area / UV area) of its low face times that in object units; on the dense face that
is sqrt(UV area / world area) of it in dense UV units.

Stored as `base_color.png`, 8-bit sRGB (glTF's baseColorTexture), RGBA where some covered
texel's alpha is below 1, else RGB; black beyond the padding.
"""

import math
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from bake.appearance import sample_trilinear
from bake.errors import BakeError
from bake.io import from_srgb, read_image
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output

ENCODING = "8-bit sRGB colour (alpha linear, where there is alpha): the dense surface's colour"


@numba.njit(nogil=True, cache=True)
def _add(
    texel: NDArray[np.int64],
    hit_face: NDArray[np.int64],
    hit_uv: NDArray[np.float64],
    faces: NDArray[np.int64],
    colors: NDArray[np.float64],
    sums: NDArray[np.float64],
) -> None:
    for i in range(texel.shape[0]):
        g = hit_face[i]
        if g < 0:
            continue
        u, v = hit_uv[i, 0], hit_uv[i, 1]
        a, b, c = faces[g, 0], faces[g, 1], faces[g, 2]
        w = 1.0 - u - v
        for k in range(4):
            sums[texel[i], k] += w * colors[a, k] + u * colors[b, k] + v * colors[c, k]


@numba.njit(nogil=True, cache=True)
def _scale(positions: NDArray[np.float64], uvs: NDArray[np.float64], f: NDArray[np.int64]) -> float:
    """sqrt(UV area / world area) of a triangle: UV units per object unit."""
    a, b, c = f[0], f[1], f[2]
    e1 = positions[b] - positions[a]
    e2 = positions[c] - positions[a]
    cx = e1[1] * e2[2] - e1[2] * e2[1]
    cy = e1[2] * e2[0] - e1[0] * e2[2]
    cz = e1[0] * e2[1] - e1[1] * e2[0]
    world = math.sqrt(cx * cx + cy * cy + cz * cz)
    t1 = uvs[b] - uvs[a]
    t2 = uvs[c] - uvs[a]
    uv = abs(t1[0] * t2[1] - t1[1] * t2[0])
    return math.sqrt(uv / world) if world > 0.0 else 0.0


@numba.njit(nogil=True, cache=True)
def _add_materials(
    texel: NDArray[np.int64],
    low_face: NDArray[np.int64],
    hit_face: NDArray[np.int64],
    hit_uv: NDArray[np.float64],
    low_positions: NDArray[np.float64],
    low_uvs: NDArray[np.float64],
    low_faces: NDArray[np.int64],
    positions: NDArray[np.float64],
    uvs: NDArray[np.float64],
    faces: NDArray[np.int64],
    face_material: NDArray[np.int64],
    colors: NDArray[np.float64],
    has_colors: bool,
    texels: NDArray[np.float32],
    levels: NDArray[np.int64],
    level_count: NDArray[np.int64],
    of_material: NDArray[np.int64],
    factor: NDArray[np.float64],
    sample_uv_side: float,
    sums: NDArray[np.float64],
) -> None:
    colour = np.zeros(4)
    scratch = np.zeros(4)
    spare = np.zeros(4)
    for i in range(texel.shape[0]):
        g = hit_face[i]
        if g < 0:
            continue
        u, v = hit_uv[i, 0], hit_uv[i, 1]
        a, b, c = faces[g, 0], faces[g, 1], faces[g, 2]
        w = 1.0 - u - v
        m = face_material[g]
        for k in range(4):
            colour[k] = factor[m, k] if m >= 0 else 1.0
        t = of_material[m] if m >= 0 else -1
        if t >= 0:
            su = w * uvs[a, 0] + u * uvs[b, 0] + v * uvs[c, 0]
            sv = w * uvs[a, 1] + u * uvs[b, 1] + v * uvs[c, 1]
            low_scale = _scale(low_positions, low_uvs, low_faces[low_face[i]])
            world = sample_uv_side / low_scale if low_scale > 0.0 else 0.0
            footprint = world * _scale(positions, uvs, faces[g])
            sample_trilinear(texels, levels, level_count[t], t, su, sv, footprint, scratch, spare)
            for k in range(4):
                colour[k] *= scratch[k]
        if has_colors:
            for k in range(4):
                colour[k] *= w * colors[a, k] + u * colors[b, k] + v * colors[c, k]
        for k in range(4):
            sums[texel[i], k] += colour[k]


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    dense, low = chunk.dense, chunk.low
    colors = dense.colors
    if dense.face_material is not None and chunk.options.textures is not None:
        textures = chunk.options.textures
        assert low.uvs is not None
        uvs = dense.uvs if dense.uvs is not None else np.zeros((dense.vertex_count, 2))
        _add_materials(
            chunk.texel,
            chunk.low_face,
            chunk.hit_face,
            chunk.hit_uv,
            low.positions,
            low.uvs,
            low.faces,
            dense.positions,
            uvs,
            dense.faces,
            dense.face_material,
            colors if colors is not None else np.zeros((1, 4)),
            colors is not None,
            textures.texels,
            textures.levels,
            textures.level_count,
            textures.of_material,
            textures.factor,
            1.0 / (chunk.options.size_px * chunk.options.per_side),
            sums,
        )
        return
    if colors is None:
        if (chunk.hit_face >= 0).any():
            raise BakeError("the dense mesh has no colours for `base_color` (vertex colours or a colour texture)")
        colors = np.zeros((max(dense.vertex_count, 1), 4))  # nothing hit: nothing to add
    _add(chunk.texel, chunk.hit_face, chunk.hit_uv, dense.faces, colors, sums)


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    alpha = bool(covered.any() and (image[covered][:, 3] < 1.0 - 0.5 / 255).any())
    pixels = image if alpha else image[..., :3]
    record = {"map": "base_color", "encoding": ENCODING, "channels": "RGBA" if alpha else "RGB"}
    return [Output("base_color.png", record, np.ascontiguousarray(pixels), "png8colour")]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    path = folder / "base_color.png"
    if not path.is_file():
        return None
    encoded = read_image(path)
    rgba = np.ones(encoded.shape[:2] + (4,), np.float32)
    rgba[..., :3] = from_srgb(encoded[..., :3])
    if encoded.shape[2] == 4:
        rgba[..., 3] = encoded[..., 3]
    return rgba


KIND = MapKind(
    name="base_color",
    channels=4,
    fill=(0.0, 0.0, 0.0, 1.0),
    unit=False,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
)
