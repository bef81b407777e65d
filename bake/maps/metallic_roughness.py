"""Metallic-roughness: the dense materials' glTF metallic-roughness at each sample's hit
(metallicFactor and roughnessFactor times the metallicRoughnessTexture, read as linear data),
averaged over the texel's samples.

Stored as `metallic_roughness.png`, 8-bit linear RGB in glTF's layout: G = roughness,
B = metallic, R = 1 (no occlusion), so the file is also a valid ORM texture. When occlusion is
baked too, bake writes `orm.png` with it in R (bake.pipeline).
"""

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake.io import read_image
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output
from bake.maps.surface import add_rows, slot_at_hits

ENCODING = "8-bit linear, G = roughness, B = metallic, R = 1 (glTF's metallicRoughnessTexture)"


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    values, _ = slot_at_hits(chunk, "metallic_roughness")
    values[:, 0] = 1.0
    add_rows(chunk.texel, chunk.hit_face, values[:, :3], sums)


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    record = {"map": "metallic_roughness", "encoding": ENCODING}
    return [Output("metallic_roughness.png", record, image, "png8")]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    path = folder / "metallic_roughness.png"
    return read_image(path)[..., :3].copy() if path.is_file() else None


KIND = MapKind(
    name="metallic_roughness",
    channels=3,
    fill=(1.0, 1.0, 0.0),
    unit=False,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
    slots=("metallic_roughness",),
)
