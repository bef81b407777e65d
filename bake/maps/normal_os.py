"""Object-space normal map: the dense mesh's interpolated smooth normal at each hit.

Stored as 16-bit linear RGB, rgb = n * 0.5 + 0.5; (0, 0, 0) beyond the padding.
"""

from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output
from bake.maps.unit import read_unit_png

ENCODING = "rgb = n_object * 0.5 + 0.5, 16-bit linear"


@numba.njit(nogil=True, cache=True)
def _add(
    texel: NDArray[np.int64], hit_face: NDArray[np.int64], hit_normal: NDArray[np.float64], sums: NDArray[np.float64]
) -> None:
    for i in range(texel.shape[0]):
        if hit_face[i] < 0:
            continue
        t = texel[i]
        sums[t, 0] += hit_normal[i, 0]
        sums[t, 1] += hit_normal[i, 1]
        sums[t, 2] += hit_normal[i, 2]


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    _add(chunk.texel, chunk.hit_face, chunk.hit_normal, sums)


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    record = {"map": "normal_os", "encoding": ENCODING}
    return [Output("normal_os.png", record, image, "png16", scale=0.5, offset=0.5)]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    return read_unit_png(folder / "normal_os.png")


KIND = MapKind(
    name="normal_os",
    channels=3,
    fill=(0.0, 0.0, 0.0),
    unit=True,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
)
