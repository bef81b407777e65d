"""Ambient occlusion: at each sample's dense hit, the fraction of cosine-weighted directions about
the dense normal that meet no dense surface within `ao_distance` (1 = open, 0 = closed in).

The first kind that traces rays of its own. Per hit, `ao_rays` occlusion rays (Embree's
rtcOccluded, which stops at the first hit; a hit's rays lie together, so they go to Embree as
packets from one origin, bake.embree) leave the dense surface, set off along the face's
geometric normal (turned to the smooth normal's side) by OFFSET of the diagonal; a direction
below the face's plane (the smooth normal tilts past it) is mirrored above it (`cone_rays`).
Directions are a Hammersley set, stratified and low-discrepancy, mapped to the cosine-weighted
hemisphere and rotated per sample by a hash of the sample's index (Cranley-Patterson):
deterministic for any chunking or thread count, and unbiased across samples. Stored as
`ao.png`, 16-bit grey, linear, 1 beyond the charts.
"""

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output, dense_normal_at
from bake.maps.unit import read_scalar
from bake.mesh import face_cross

ENCODING = "16-bit linear grey, 1 = open, 0 = occluded: unoccluded fraction of cosine-weighted directions"
# Origins leave the dense surface by this fraction of its diagonal along the face normal.
OFFSET = 1e-5
# Hits traced per Embree call: BATCH * ao_rays rays (64 rays: 8 MB of origins and directions).
BATCH = 4096


@numba.njit(nogil=True, cache=True)
def _radical_inverse(i: int) -> float:
    """Van der Corput's base-2 radical inverse of i, in [0, 1)."""
    result, scale = 0.0, 0.5
    while i > 0:
        if i & 1:
            result += scale
        i >>= 1
        scale *= 0.5
    return result


@numba.njit(nogil=True, cache=True)
def _hash01(seed: int, salt: int) -> float:
    """A float in [0, 1) from (seed, salt) by splitmix64: the same sample, the same rotation."""
    z = np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(salt) * np.uint64(0xD1B54A32D192ED03)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return float(z >> np.uint64(11)) / 9007199254740992.0  # 2**53


@numba.njit(nogil=True, cache=True)
def cone_rays(
    picked: NDArray[np.int64],
    first_sample: int,
    hit_face: NDArray[np.int64],
    hit_uv: NDArray[np.float64],
    positions: NDArray[np.float64],
    faces: NDArray[np.int64],
    normals: NDArray[np.float64],
    centre: NDArray[np.float64],
    offset: float,
    rays: int,
    inward: bool,
    sin_cone: float,
    origin: NDArray[np.float32],
    direction: NDArray[np.float32],
    cosine: NDArray[np.float64],
) -> None:
    """`rays` origins and directions per picked sample's dense hit (Embree-centred float32), and
    each direction's cosine to the axis: cosine-weighted about the dense smooth normal n (the
    hemisphere for `sin_cone` 1), or about -n with `inward` (thickness). The origin leaves the
    face's plane by `offset` on the axis's side; the face normal is first turned to n's side,
    whatever the winding, and a direction past the plane is mirrored back across it. One
    Hammersley set, rotated per sample by a hash of its index: the kinds that share these rays
    (ao, bent_normal, thickness) agree ray for ray, for any chunking or thread count."""
    side = -1.0 if inward else 1.0
    # The Hammersley set before its rotation, the same for every sample.
    first = np.array([(r + 0.5) / rays for r in range(rays)])
    # Its angles as cosines and sines: a sample's rotation of the angle by 2 pi shift2 is then
    # a product, not a cosine and a sine per ray (a third of this loop's time).
    turn = np.array([2.0 * math.pi * _radical_inverse(r) for r in range(rays)])
    cos_turn, sin_turn = np.cos(turn), np.sin(turn)
    for j in range(picked.shape[0]):
        i = picked[j]
        g = hit_face[i]
        u, v = hit_uv[i, 0], hit_uv[i, 1]
        a, b, c = faces[g, 0], faces[g, 1], faces[g, 2]
        gx, gy, gz = face_cross(positions, a, b, c)
        nx, ny, nz = dense_normal_at(g, u, v, faces, normals)
        length = max(math.sqrt(gx * gx + gy * gy + gz * gz), 1e-300)
        if gx * nx + gy * ny + gz * nz < 0.0:
            length = -length
        gx, gy, gz = gx / length, gy / length, gz / length
        # The axis, and an orthonormal frame about it (Duff et al. 2017).
        mx, my, mz = side * nx, side * ny, side * nz
        sign = 1.0 if mz >= 0.0 else -1.0
        k = -1.0 / (sign + mz)
        m = mx * my * k
        tx, ty, tz = 1.0 + sign * mx * mx * k, sign * m, -sign * mx
        bx, by, bz = m, sign + my * my * k, -my
        w = 1.0 - u - v
        lift = side * offset
        px = w * positions[a, 0] + u * positions[b, 0] + v * positions[c, 0] + gx * lift - centre[0]
        py = w * positions[a, 1] + u * positions[b, 1] + v * positions[c, 1] + gy * lift - centre[1]
        pz = w * positions[a, 2] + u * positions[b, 2] + v * positions[c, 2] + gz * lift - centre[2]
        shift1 = _hash01(first_sample + i, 1)
        spin = 2.0 * math.pi * _hash01(first_sample + i, 2)
        cos_spin, sin_spin = math.cos(spin), math.sin(spin)
        for r in range(rays):
            s1 = first[r] + shift1
            s1 -= math.floor(s1)
            # The cosine-weighted disc, shrunk to the cone's: sin^2 of the angle to the axis is
            # uniform in [0, sin_cone^2]; the angle about the axis is the set's, turned by spin.
            radius = sin_cone * math.sqrt(s1)
            x, y, z = (
                radius * (cos_turn[r] * cos_spin - sin_turn[r] * sin_spin),
                radius * (sin_turn[r] * cos_spin + cos_turn[r] * sin_spin),
                math.sqrt(max(0.0, 1.0 - sin_cone * sin_cone * s1)),
            )
            dx = x * tx + y * bx + z * mx
            dy = x * ty + y * by + z * my
            dz = x * tz + y * bz + z * mz
            across = dx * gx + dy * gy + dz * gz
            if across * side < 0.0:  # past the face's plane: mirrored back
                dx -= 2.0 * across * gx
                dy -= 2.0 * across * gy
                dz -= 2.0 * across * gz
            q = j * rays + r
            origin[q, 0], origin[q, 1], origin[q, 2] = px, py, pz
            direction[q, 0], direction[q, 1], direction[q, 2] = dx, dy, dz
            cosine[q] = dx * mx + dy * my + dz * mz


@numba.njit(nogil=True, cache=True)
def _add_open(
    picked: NDArray[np.int64],
    texel: NDArray[np.int64],
    occluded: NDArray[np.int32],
    rays: int,
    sums: NDArray[np.float64],
) -> None:
    for j in range(picked.shape[0]):
        open_count = 0
        for r in range(rays):
            if occluded[j * rays + r] == -1:  # rtcOccluded's "nothing in the way"
                open_count += 1
        sums[texel[picked[j]], 0] += open_count / rays


def occlusion_batches(chunk: Chunk) -> Iterator[tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.int32]]]:
    """The chunk's occlusion rays, BATCH hits at a time: (picked samples, their `ao_rays`
    directions each, and rtcOccluded's answer per ray: -1 where nothing is in the way). Shared
    by the kinds that read these rays (ao, bent_normal), so they agree ray for ray."""
    dense = chunk.dense
    assert dense.normals is not None
    rays = chunk.options.ao_rays
    hit = np.flatnonzero(chunk.hit_face >= 0)
    centre = np.zeros(3) if chunk.scene is None else chunk.scene.centre
    offset = OFFSET * chunk.options.diagonal
    for start in range(0, max(len(hit), 1), BATCH):
        picked = hit[start : start + BATCH]
        origin = np.zeros((len(picked) * rays, 3), np.float32)
        direction = np.zeros((len(picked) * rays, 3), np.float32)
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
            False,
            1.0,
            origin,
            direction,
            np.zeros(len(origin)),
        )
        if len(picked) and chunk.scene is not None:
            occluded = chunk.scene.embree.occluded(origin, direction, np.float32(chunk.options.ao_distance))
        else:
            occluded = np.full(len(origin), -1, np.int32)
        yield picked, direction, occluded


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    for picked, _, occluded in occlusion_batches(chunk):
        _add_open(picked, chunk.texel, occluded, chunk.options.ao_rays, sums)


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    return [Output("ao.png", {"map": "ao", "encoding": ENCODING}, image, "png16")]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    return read_scalar(folder / "ao.png")


KIND = MapKind(
    name="ao",
    channels=1,
    fill=(1.0,),
    unit=False,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
    occludes=True,
)
