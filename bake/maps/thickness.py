"""Thickness: at each sample's dense hit, how far the dense mesh reaches behind it, measured along
the inverted dense normal and averaged over a cone of rays into the surface, object units.

Per hit, `ao_rays` rays (Embree's nearest-hit query) leave the surface inward, set off behind the
face's plane by the `ao` map's OFFSET of the diagonal; their directions fill a cone of half-angle
CONE_DEG about -n (n the dense smooth normal), cosine-weighted inside it, from the same
Hammersley set and per-sample rotation as `ao` (bake.maps.ao), so the map is deterministic for
any chunking or thread count. A direction above the face's plane (the smooth normal tilts past
it) is mirrored below it.

Each ray contributes the component of its hit distance along -n, `distance * cos(angle to -n)`:
a slab of width w gives w for every ray, not w / cos; a sphere of radius R gives 2 R cos^2, whose
mean over the cone is R (2 - sin^2 CONE_DEG) = 1.75 R. A ray that meets nothing within the
dense mesh's bounding-box diagonal (an open mesh, a hole) counts as the whole diagonal. The map
is the mean over the rays and over the texel's samples.

Written twice: `thickness.exr` (32-bit float, channel Y, object units) and `thickness.png`
(16-bit linear grey, value / the largest covered value, so 1 = thickest, 0 = thin; Substance's
convention with its "auto normalize", black thin and white thick); 0 beyond the padding.
"""

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.maps.ao import BATCH, OFFSET, cone_rays
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output
from bake.maps.unit import read_scalar

EXR_ENCODING = (
    "32-bit float, object units: mean over a cone of rays into the surface of the hit distance "
    "projected on the inverted dense normal; a ray that meets nothing counts as the dense diagonal"
)
PNG_ENCODING = "16-bit linear grey, value = thickness / range[1]: 0 thin, 1 the thickest covered texel"
# Half-angle of the cone of rays about -n. Wide enough to average over the far wall's local
# relief, narrow enough that no ray runs along a thin part instead of across it (at 30 deg a ray
# travels at most 1.15 times the width of a slab).
CONE_DEG = 30.0


@numba.njit(nogil=True, cache=True)
def _add_depth(
    picked: NDArray[np.int64],
    texel: NDArray[np.int64],
    prim: NDArray[np.int32],
    tfar: NDArray[np.float32],
    cosine: NDArray[np.float64],
    rays: int,
    offset: float,
    max_distance: float,
    sums: NDArray[np.float64],
) -> None:
    for j in range(picked.shape[0]):
        total = 0.0
        for r in range(rays):
            q = j * rays + r
            # From the surface, not from the origin `offset` behind it.
            total += offset + tfar[q] * cosine[q] if prim[q] >= 0 else max_distance
        sums[texel[picked[j]], 0] += total / rays


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    dense = chunk.dense
    assert dense.normals is not None
    rays = chunk.options.ao_rays
    max_distance = chunk.options.diagonal
    hit = np.flatnonzero(chunk.hit_face >= 0)
    centre = np.zeros(3) if chunk.scene is None else chunk.scene.centre
    offset = OFFSET * chunk.options.diagonal
    sin_cone = math.sin(math.radians(CONE_DEG))
    for start in range(0, max(len(hit), 1), BATCH):
        picked = hit[start : start + BATCH]
        origin = np.zeros((len(picked) * rays, 3), np.float32)
        direction = np.zeros((len(picked) * rays, 3), np.float32)
        cosine = np.zeros(len(picked) * rays)
        cone_rays(
            picked,
            chunk.first_sample,
            chunk.hit_face,
            chunk.hit_uv,
            dense.positions,
            dense.faces,
            dense.normals,
            centre,
            offset,
            rays,
            True,
            sin_cone,
            origin,
            direction,
            cosine,
        )
        if len(picked) and chunk.scene is not None:
            # EmbreeScene.run writes the hit distances into `dists`: a fresh array each call.
            limit = np.full(len(origin), max_distance, np.float32)
            found = chunk.scene.embree.run(origin, direction, dists=limit, output=1)
            prim = np.ascontiguousarray(found["primID"], np.int32)
            tfar = np.ascontiguousarray(found["tfar"], np.float32)
        else:
            prim, tfar = np.full(len(origin), -1, np.int32), np.zeros(len(origin), np.float32)
        _add_depth(picked, chunk.texel, prim, tfar, cosine, rays, offset, max_distance, sums)


def thickness_range(image: NDArray[np.float32], covered: NDArray[np.bool_]) -> list[float]:
    """[0, the largest covered thickness]; [0, 1] when no texel is covered or all are 0."""
    values = image[covered]
    hi = float(values.max()) if values.size else 0.0
    return [0.0, hi if hi > 0.0 else 1.0]


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    lo, hi = thickness_range(image, covered)
    exr = {"map": "thickness", "encoding": EXR_ENCODING, "channel": "Y", "cone_half_angle_deg": CONE_DEG}
    return [
        Output("thickness.exr", exr, image, "exr", channels=("Y",)),
        Output(
            "thickness.png",
            {"map": "thickness", "encoding": PNG_ENCODING, "range": [lo, hi]},
            image,
            "png16",
            scale=1.0 / hi,
        ),
    ]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    return read_scalar(folder / "thickness.exr")


KIND = MapKind(
    name="thickness",
    channels=1,
    fill=(0.0,),
    unit=False,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
)
