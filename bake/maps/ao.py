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
from bake.embree import PACKET, occluded_call, packet_blocked, packet_words, set_packet_ray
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


@numba.njit(nogil=True, cache=True, inline="always")
def _directions_set(rays: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The Hammersley set of `rays` directions before a sample's rotation: its radial
    coordinates, and its angles as cosines and sines (a sample's rotation of the angle is then a
    product, not a cosine and a sine per ray: a third of the ray loop's time)."""
    first = np.array([(r + 0.5) / rays for r in range(rays)])
    turn = np.array([2.0 * math.pi * _radical_inverse(r) for r in range(rays)])
    return first, np.cos(turn), np.sin(turn)


@numba.njit(nogil=True, cache=True, inline="always")
def _cone_start(
    i: int,
    first_sample: int,
    hit_face: NDArray[np.int64],
    hit_uv: NDArray[np.float64],
    positions: NDArray[np.float64],
    faces: NDArray[np.int64],
    normals: NDArray[np.float64],
    centre: NDArray[np.float64],
    offset: float,
    side: float,
) -> tuple[float, ...]:
    """Sample i's rays' common part (`cone_rays`): origin (px, py, pz), the face normal turned to
    the smooth normal's side (g), the frame about the axis (t, b, m), and the sample's rotation
    of the set (shift1, cos_spin, sin_spin), 18 numbers."""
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
    return px, py, pz, gx, gy, gz, tx, ty, tz, bx, by, bz, mx, my, mz, shift1, math.cos(spin), math.sin(spin)


@numba.njit(nogil=True, cache=True, inline="always")
def _cone_direction(
    start: tuple[float, ...],
    first: float,
    cos_turn: float,
    sin_turn: float,
    side: float,
    sin_cone: float,
) -> tuple[float, float, float]:
    """One ray's direction from its sample's `_cone_start` and its member of the set."""
    gx, gy, gz, tx, ty, tz, bx, by, bz = start[3:12]
    mx, my, mz, shift1, cos_spin, sin_spin = start[12:18]
    s1 = first + shift1
    if s1 >= 1.0:  # s1 - floor(s1), both terms in [0, 1): the same numbers, 2 ns a ray sooner
        s1 -= 1.0
    # The cosine-weighted disc, shrunk to the cone's: sin^2 of the angle to the axis is
    # uniform in [0, sin_cone^2]; the angle about the axis is the set's, turned by spin.
    radius = sin_cone * math.sqrt(s1)
    x, y, z = (
        radius * (cos_turn * cos_spin - sin_turn * sin_spin),
        radius * (sin_turn * cos_spin + cos_turn * sin_spin),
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
    return dx, dy, dz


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
    first, cos_turn, sin_turn = _directions_set(rays)
    for j in range(picked.shape[0]):
        start = _cone_start(picked[j], first_sample, hit_face, hit_uv, positions, faces, normals, centre, offset, side)
        mx, my, mz = start[12], start[13], start[14]
        for r in range(rays):
            dx, dy, dz = _cone_direction(start, first[r], cos_turn[r], sin_turn[r], side, sin_cone)
            q = j * rays + r
            origin[q, 0], origin[q, 1], origin[q, 2] = start[0], start[1], start[2]
            direction[q, 0], direction[q, 1], direction[q, 2] = dx, dy, dz
            cosine[q] = dx * mx + dy * my + dz * mz


@numba.njit(nogil=True, cache=True)
def _open_fractions(
    call: Any,
    scene: int,
    first_sample: int,
    texel: NDArray[np.int64],
    hit_face: NDArray[np.int64],
    hit_uv: NDArray[np.float64],
    positions: NDArray[np.float64],
    faces: NDArray[np.int64],
    normals: NDArray[np.float64],
    centre: NDArray[np.float64],
    offset: float,
    rays: int,
    distance: np.float32,
    sums: NDArray[np.float64],
) -> None:
    """The `ao` sums: each hit sample's fraction of its `cone_rays` hemisphere (the same rays,
    to the bit) that meets nothing within `distance`, into its texel. The rays go to Embree as
    they are made, a sample's PACKET at a time (rtcOccluded16, `call`; scene 0 traces nothing:
    all open), with no arrays of rays between. The fandisk onto 5,000 faces, `--maps ao` at 2048
    px, 4 samples, 16 rays: its ray stage 5.50 s against 6.01 s (medians of 8 alternating runs)
    while the rays went through arrays (`cone_rays`, then EmbreeScene.occluded), the ao map
    the same to the byte; the occlusion work 5.5-7.4 thread-s where making the rays, tracing
    them and counting took 9.3."""
    f, w, valid = packet_words()
    first, cos_turn, sin_turn = _directions_set(rays)
    for i in range(texel.shape[0]):
        if hit_face[i] < 0:
            continue
        start = _cone_start(i, first_sample, hit_face, hit_uv, positions, faces, normals, centre, offset, 1.0)
        o = (start[0], start[1], start[2])
        open_count = 0
        for base in range(0, rays, PACKET):
            count = min(PACKET, rays - base)
            for k in range(PACKET):
                valid[k] = -1 if k < count else 0
                r = base + k if k < count else base
                d = _cone_direction(start, first[r], cos_turn[r], sin_turn[r], 1.0, 1.0)
                set_packet_ray(f, w, k, o, d, distance)
            if scene == 0:
                open_count += count
                continue
            call(valid.ctypes.data, scene, f.ctypes.data, 0)
            for k in range(count):
                if not packet_blocked(f, k):
                    open_count += 1
        sums[texel[i], 0] += open_count / rays


def occlusion_batches(chunk: Chunk) -> Iterator[tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.int32]]]:
    """The chunk's occlusion rays, BATCH hits at a time: (picked samples, their `ao_rays`
    directions each, and rtcOccluded's answer per ray: -1 where nothing is in the way), for
    bent_normal; ao makes the same rays as it traces them (`_open_fractions`), so the two agree
    ray for ray."""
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
    dense = chunk.dense
    assert dense.normals is not None
    call, scene = (occluded_call(), 0) if chunk.scene is None else chunk.scene.embree.occlusion_kernel()
    _open_fractions(
        call,
        scene,
        chunk.first_sample,
        chunk.texel,
        chunk.hit_face,
        chunk.hit_uv,
        dense.positions,
        dense.faces,
        dense.normals,
        np.zeros(3) if chunk.scene is None else chunk.scene.centre,
        OFFSET * chunk.options.diagonal,
        chunk.options.ao_rays,
        np.float32(chunk.options.ao_distance),
        sums,
    )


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
