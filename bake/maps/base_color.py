"""Base colour: the dense surface's colour at each sample's hit, its vertex colours interpolated
in linear light, averaged over the texel's samples.

Stored as `base_color.png`, 8-bit sRGB (glTF's baseColorTexture), RGBA where some covered
texel's alpha is below 1, else RGB; black beyond the padding.
"""

from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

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


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    colors = chunk.dense.colors
    if colors is None:
        if (chunk.hit_face >= 0).any():
            raise BakeError("the dense mesh has no colours for `base_color` (vertex colours or a colour texture)")
        colors = np.zeros((max(chunk.dense.vertex_count, 1), 4))  # nothing hit: nothing to add
    _add(chunk.texel, chunk.hit_face, chunk.hit_uv, chunk.dense.faces, colors, sums)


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
