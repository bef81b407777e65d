"""Emissive: the dense materials' emitted colour at each sample's hit (the emissive factor times
the emissive texture, sRGB decoded), averaged over the texel's samples in linear light.

Stored as `emissive.png`, 8-bit sRGB RGB (glTF's emissiveTexture, with an emissiveFactor of 1);
values above 1 are clipped there (the EXR-free file format cannot hold them) and the manifest
says how many texels were.
"""

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake.io import from_srgb, read_image
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output
from bake.maps.surface import add_rows, slot_at_hits

ENCODING = "8-bit sRGB colour: the dense surface's emitted colour (glTF's emissiveTexture)"


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    values, _ = slot_at_hits(chunk, "emissive")
    add_rows(chunk.texel, chunk.hit_face, values[:, :3], sums)


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    clipped = int((image[covered] > 1.0).any(axis=1).sum()) if covered.any() else 0
    record = {"map": "emissive", "encoding": ENCODING, "clipped_texels": clipped}
    return [Output("emissive.png", record, np.ascontiguousarray(image), "png8colour")]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    path = folder / "emissive.png"
    return from_srgb(read_image(path)[..., :3]).astype(np.float32) if path.is_file() else None


KIND = MapKind(
    name="emissive",
    channels=3,
    fill=(0.0, 0.0, 0.0),
    unit=False,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
    slots=("emissive",),
)
