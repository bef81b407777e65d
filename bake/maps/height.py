"""Height map: the signed distance from the low-poly to the dense surface along the low-poly
normal, positive outward, object units.

Written twice: `height.exr` (32-bit float, channel Y) and `height.png` (16-bit, the range in
the manifest's `height_range`); 0 beyond the padding.
"""

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output
from bake.maps.unit import read_scalar

EXR_ENCODING = "32-bit float, object units, signed distance along the low-poly normal, positive outward"
PNG_ENCODING = "16-bit linear, value = (height - range[0]) / (range[1] - range[0])"


@numba.njit(nogil=True, cache=True)
def _add(
    texel: NDArray[np.int64], hit_face: NDArray[np.int64], signed: NDArray[np.float64], sums: NDArray[np.float64]
) -> None:
    for i in range(texel.shape[0]):
        if hit_face[i] >= 0:
            sums[texel[i], 0] += signed[i]


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    _add(chunk.texel, chunk.hit_face, chunk.signed, sums)


def height_range(image: NDArray[np.float32], covered: NDArray[np.bool_]) -> list[float]:
    """[lo, hi] of the covered heights; a flat map gets a unit span around its value."""
    values = image[covered]
    lo, hi = (float(values.min()), float(values.max())) if values.size else (0.0, 0.0)
    if hi <= lo:
        lo, hi = lo - 0.5, lo + 0.5
    return [lo, hi]


def _summary(image: NDArray[np.float32], covered: NDArray[np.bool_]) -> dict[str, Any]:
    return {"height_range": height_range(image, covered)}


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    lo, hi = height_range(image, covered)
    span = hi - lo
    return [
        Output(
            "height.exr", {"map": "height", "encoding": EXR_ENCODING, "channel": "Y"}, image, "exr", channels=("Y",)
        ),
        Output(
            "height.png",
            {"map": "height", "encoding": PNG_ENCODING, "range": [lo, hi]},
            image,
            "png16",
            scale=1.0 / span,
            offset=-lo / span,
        ),
    ]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    return read_scalar(folder / "height.exr")


KIND = MapKind(
    name="height",
    channels=1,
    fill=(0.0,),
    unit=False,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
    summary=_summary,
)
