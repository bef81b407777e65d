"""A map kind defined outside the library, as a new map would be: the mean unsigned distance
from the low-poly to the dense surface. Used by test_maps.py to plug a kind into the registry."""

from pathlib import Path
from typing import Any

import numpy as np

from bake.io import read_image
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output


def _accumulate(chunk: Chunk, sums: np.ndarray) -> None:
    hit = chunk.hit_face >= 0
    np.add.at(sums[:, 0], chunk.texel[hit], np.abs(chunk.signed[hit]))


def _encode(image: np.ndarray, covered: np.ndarray, options: EncodeOptions) -> list[Output]:
    return [Output("distance.exr", {"map": "distance"}, image, "exr", channels=("Y",))]


def _decode(folder: Path, manifest: dict[str, Any]) -> np.ndarray | None:
    path = folder / "distance.exr"
    return read_image(path)[:, :, 0] if path.is_file() else None


KIND = MapKind(
    name="distance", channels=1, fill=(0.0,), unit=False, accumulate=_accumulate, encode=_encode, decode=_decode
)
