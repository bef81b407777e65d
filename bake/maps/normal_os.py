"""Object-space normal map: the dense mesh's interpolated smooth normal at each hit.

Stored as 16-bit linear RGB, rgb = n * 0.5 + 0.5; (0, 0, 0) beyond the padding.
"""

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output, dense_normal_at, shading_of
from bake.maps.unit import read_unit_png

ENCODING = "rgb = n_object * 0.5 + 0.5, 16-bit linear"


@numba.njit(nogil=True, cache=True)
def _add(
    texel: NDArray[np.int64],
    hit_face: NDArray[np.int64],
    hit_uv: NDArray[np.float64],
    dense_faces: NDArray[np.int64],
    dense_normals: NDArray[np.float64],
    shading: NDArray[np.float64],
    has_shading: bool,
    sums: NDArray[np.float64],
) -> None:
    for i in range(texel.shape[0]):
        g = hit_face[i]
        if g < 0:
            continue
        t = texel[i]
        if has_shading:
            dx, dy, dz = shading[i, 0], shading[i, 1], shading[i, 2]
        else:
            dx, dy, dz = dense_normal_at(g, hit_uv[i, 0], hit_uv[i, 1], dense_faces, dense_normals)
        sums[t, 0] += dx
        sums[t, 1] += dy
        sums[t, 2] += dz


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    assert chunk.dense.normals is not None
    _add(chunk.texel, chunk.hit_face, chunk.hit_uv, chunk.dense.faces, chunk.dense.normals, *shading_of(chunk), sums)


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    record = {"map": "normal_os", "encoding": ENCODING}
    return [Output("normal_os.png", record, image, "png16", scale=0.5, offset=0.5)]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    return read_unit_png(folder / "normal_os.png")


KIND = MapKind(
    name="normal_os",
    channels=3,
    fill=(0.0, 0.0, 0.0),
    fill_from="normal",
    unit=True,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
    slots=("normal",),
    optional_slots=True,
)
