"""Base colour: the dense surface's colour at each sample's hit, averaged over the texel's samples
in linear light: its material's base colour factor, times its texture at the hit's UV (trilinear,
the level from the sample's footprint on the dense surface), times its vertex colour, of those
the mesh has (bake.maps.surface).

Stored as `base_color.png`, 8-bit sRGB (glTF's baseColorTexture), RGBA where some covered
texel's alpha is below 1, else RGB; black beyond the padding.
"""

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake.errors import BakeError
from bake.io import from_srgb, read_image
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output
from bake.maps.surface import add_rows, slot_at_hits, vertex_values_at_hits

ENCODING = "8-bit sRGB colour (alpha linear, where there is alpha): the dense surface's colour"


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    dense = chunk.dense
    if dense.colors is None and not dense.materials and (chunk.hit_face >= 0).any():
        raise BakeError("the dense mesh has no colours for `base_color` (vertex colours or a colour texture)")
    values, _ = slot_at_hits(chunk, "base_color")
    opacity, cut = slot_at_hits(chunk, "opacity")
    values[cut, 3] *= opacity[cut, 0]
    if dense.colors is not None:
        colours = np.ones_like(values)
        vertex_values_at_hits(chunk.hit_face, chunk.hit_uv, dense.faces, dense.colors, colours)
        values *= colours
    if dense.face_material is not None and any(m.alpha_mode == "OPAQUE" for m in dense.materials):
        # glTF: an OPAQUE material's alpha is ignored, whatever its texture holds.
        opaque = np.array([m.alpha_mode == "OPAQUE" for m in dense.materials] + [False])
        values[opaque[dense.face_material[chunk.hit_face]] & (chunk.hit_face >= 0), 3] = 1.0
    add_rows(chunk.texel, chunk.hit_face, values, sums)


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
    slots=("base_color", "opacity"),
)
