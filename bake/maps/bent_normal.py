"""Bent normal: at each sample's dense hit, the mean direction of the `ao` map's cosine-weighted
rays that meet no dense surface within `ao_distance`, normalised; object space.

The rays are the `ao` map's own (bake.maps.ao: the same Hammersley directions, per-sample
rotation, origins and reach), so the two maps agree texel for texel and are deterministic for
any chunking or thread count. Where every ray is occluded the sample gives the dense smooth
normal. On an open plane the map is the normal (up to the rays' sampling); beside a tall wall
it leans away from it: at the foot of an endless wall, the mean of the open quarter of the
cosine-weighted hemisphere, atan(2 / pi) = 32.5 deg from the normal.

Stored as `bent_normal.png`, 16-bit linear RGB, rgb = n * 0.5 + 0.5 (as `normal_os`); (0, 0, 0)
beyond the padding.
"""

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.maps.ao import occlusion_batches
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output, dense_normal_at
from bake.maps.unit import read_unit_png

ENCODING = (
    "rgb = n_object * 0.5 + 0.5, 16-bit linear: mean unoccluded direction of the ao map's rays "
    "(the dense normal where all are occluded)"
)


@numba.njit(nogil=True, cache=True)
def _add_open_directions(
    picked: NDArray[np.int64],
    texel: NDArray[np.int64],
    hit_face: NDArray[np.int64],
    hit_uv: NDArray[np.float64],
    faces: NDArray[np.int64],
    normals: NDArray[np.float64],
    direction: NDArray[np.float32],
    occluded: NDArray[np.int32],
    rays: int,
    sums: NDArray[np.float64],
) -> None:
    """Each picked sample's unit mean open direction, added to its texel."""
    for j in range(picked.shape[0]):
        i = picked[j]
        sx, sy, sz = 0.0, 0.0, 0.0
        for r in range(rays):
            q = j * rays + r
            if occluded[q] == -1:  # rtcOccluded's "nothing in the way"
                sx += direction[q, 0]
                sy += direction[q, 1]
                sz += direction[q, 2]
        length = math.sqrt(sx * sx + sy * sy + sz * sz)
        if length > 1e-12:
            sx, sy, sz = sx / length, sy / length, sz / length
        else:
            sx, sy, sz = dense_normal_at(hit_face[i], hit_uv[i, 0], hit_uv[i, 1], faces, normals)
        t = texel[i]
        sums[t, 0] += sx
        sums[t, 1] += sy
        sums[t, 2] += sz


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    dense = chunk.dense
    assert dense.normals is not None
    for picked, direction, occluded in occlusion_batches(chunk):
        _add_open_directions(
            picked,
            chunk.texel,
            chunk.hit_face,
            chunk.hit_uv,
            dense.faces,
            dense.normals,
            direction,
            occluded,
            chunk.options.ao_rays,
            sums,
        )


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    record = {"map": "bent_normal", "encoding": ENCODING}
    return [Output("bent_normal.png", record, image, "png16", scale=0.5, offset=0.5)]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    return read_unit_png(folder / "bent_normal.png")


KIND = MapKind(
    name="bent_normal",
    channels=3,
    fill=(0.0, 0.0, 0.0),
    fill_from="normal",
    unit=True,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
    occludes=True,
)
