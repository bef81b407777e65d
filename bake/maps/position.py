"""Position: the object-space point where each sample's ray meets the dense surface, rebuilt in
float64 from the hit face and its barycentrics, averaged over the texel's samples.

Written twice: `position.exr` (32-bit float RGB = x, y, z, object units; 0 beyond the padding)
and `position.png` (16-bit linear RGB, each axis normalised to the bounding box of the covered
texels, `(p - min) / size`, the record giving `min` and `size`; 0 beyond the padding), which
painters use for gradients across the object.

The PNG's box is that of what was baked, not the dense mesh's: a kind's encoder sees the image
and its coverage only. On a complete bake the two differ by less than a texel's footprint.
"""

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake.io import read_image
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output
from bake.maps.surface import add_vertex_values

EXR_ENCODING = "32-bit float RGB = object-space x, y, z of the dense hit, object units"
PNG_ENCODING = "16-bit linear RGB, value = (p - min) / size per axis, over the covered texels' bounding box"


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    add_vertex_values(chunk, chunk.dense.positions, sums)


def position_box(image: NDArray[np.float32], covered: NDArray[np.bool_]) -> tuple[list[float], list[float]]:
    """(min, size) per axis of the covered positions; a flat axis gets a unit size centred on its
    value (as the height map's range), so it reads 0.5."""
    values = image[covered].astype(np.float64)
    lo = values.min(axis=0) if len(values) else np.zeros(3)
    hi = values.max(axis=0) if len(values) else np.zeros(3)
    flat = hi <= lo
    lo = np.where(flat, lo - 0.5, lo)
    size = np.where(flat, 1.0, hi - lo)
    return [float(x) for x in lo], [float(x) for x in size]


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    lo, size = position_box(image, covered)
    normalised = ((image - np.asarray(lo)) / np.asarray(size)).astype(np.float32)
    # Beyond the padding the image holds the fill, (0, 0, 0) exactly; a padded texel is a mean of
    # covered ones and is (0, 0, 0) only where they all are.
    normalised[~covered & (image == 0.0).all(axis=-1)] = 0.0
    return [
        Output("position.exr", {"map": "position", "encoding": EXR_ENCODING}, image, "exr", channels=("R", "G", "B")),
        Output(
            "position.png",
            {"map": "position", "encoding": PNG_ENCODING, "min": lo, "size": size},
            normalised,
            "png16",
        ),
    ]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    path = folder / "position.exr"
    return read_image(path)[:, :, :3].copy() if path.is_file() else None


KIND = MapKind(
    name="position",
    channels=3,
    fill=(0.0, 0.0, 0.0),
    fill_from="point",
    unit=False,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
)
