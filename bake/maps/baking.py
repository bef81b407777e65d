"""The bake driver: every sample's two rays traced once, and the hits handed to each map kind.

Input: the dense mesh's Embree scene, the low-poly Mesh with uvs and smooth normals, and its
TexelSamples. Output: Maps, float images of `size_px` squared, row 0 at v = 1 (see texels.py).

For each sample p on the low-poly with interpolated smooth normal n, two rays are cast: along
+n up to `max_front` and along -n up to `max_back`; the hit nearest the low-poly surface wins
(the xNormal and Marmoset rule; Blender keeps the first hit from its cage instead). What each
map makes of a hit is its kind's (bake/maps/<name>.py, listed in bake.names.MAP_KINDS).

Samples of one texel are averaged (unit vectors renormalised). Texels with no hit keep the
kind's fill and `covered` is False there; `dilate` (padding.py) then grows every map outward.
"""

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from importlib import import_module
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._malloc import sparse_zeros
from bake._numba import numba
from bake.appearance import load_textures
from bake.embree import (
    PACKET,
    intersect_call,
    intersect_one,
    intersect_packet,
    packet_call,
    packet_hit,
    packet_words,
    ray_words,
    set_packet_ray,
)
from bake.errors import MissError
from bake.maps.kind import Chunk, MapKind, SampleOptions
from bake.maps.surface import dense_frames, shading_normals
from bake.maps.surface import warm_up as surface_warm_up
from bake.material import TEXTURE_SLOTS
from bake.mesh import Mesh, diagonal, edge_uses, face_cross, welded, with_smooth_normals
from bake.names import DEFAULT_MAPS, MAP_KINDS, MAP_NAMES
from bake.parallel import default_threads, even_spans, run_spans
from bake.raycast import Scene, closest
from bake.tangents import CornerTangents, mikktspace, with_unit_tangents
from bake.texels import TexelSamples

__all__ = [
    "Maps",
    "join_tiles",
    "Deviation",
    "measure_deviation",
    "bake_maps",
    "low_poly_tangents",
    "kind_of",
    "warm_up",
    "default_ao_distance",
]

# Samples per worker task (whole texel rows, so a task holds at least this many but for the
# last): large enough to keep Embree busy, small enough that each task's buffers come back from
# the allocator warm (1 << 18 took 3x the page faults, and 0.1 to 0.3 s more, for a 2048 px
# bake on a virtual machine where first-touched memory is slow).
CHUNK = 1 << 16

# Rays start this fraction of the dense mesh's diagonal behind the sample, so
# dense surface lying exactly on the low-poly is still found from both sides.
START_OFFSET = 1e-5

# Every PILOT_STRIDE-th sample is traced without a distance limit to measure how
# far the dense surface lies from the low-poly.
PILOT_STRIDE = 128
# On a dense mesh with holes, a pilot hit farther than this many times the pilots' 99th
# percentile whose sample's nearest dense point lies on the border went in through a hole (or
# beside an edge) to a far wall: it does not set the ray limit. The Stanford bunny at 1,000 faces:
# 25 of 18,525 pilots lay beyond 5x the p99 (up to half the diagonal; the limit went to its cap
# and 457 texels took the inside of the body for their normal); the armadillo, closed, 3.
FAR_PILOT = 5.0

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True, slots=True)
class Deviation:
    """How far the dense surface lies from the low-poly, along the low-poly normals."""

    samples: int  # pilot rays traced
    missed: int  # pilot samples with no hit in either direction
    front_max: float  # largest distance to a nearest hit in front (+n), object units
    back_max: float  # largest distance to a nearest hit behind (-n)
    p99: float  # 99th percentile of the nearest-hit distance
    max_distance: float  # the derived default for max_front and max_back
    retry_distance: float  # samples missing within max_distance are traced again up to this
    through_holes: int = 0  # pilot hits left out: far, beside the border of a dense mesh with holes


@dataclass(frozen=True, slots=True)
class Maps:
    """The baked images by kind name, and what the rays did. `maps.normal_ts` and the like read
    `images` (None for a kind not baked)."""

    size_px: int
    covered: NDArray[np.bool_]  # (S, S) texels with at least one hit
    in_atlas: NDArray[np.bool_]  # (S, S) texels with at least one sample
    images: dict[str, NDArray[np.float32]]  # (S, S, 3) or (S, S); the kind's fill where not covered
    hit_points: NDArray[np.float64] | None  # (S, S, 3) mean hit point, if asked for
    samples: int
    missed_samples: int
    retried_samples: int  # found no hit within the limits and were traced again
    found_on_retry: int  # of those, the ones whose longer rays found the dense surface
    found_by_nearest: int  # of those left, the ones given the nearest dense point (see _trace)
    backface_only_texels: int  # texels left uncovered because every hit on the way was a back face
    max_front: float
    max_back: float

    def __getattr__(self, name: str) -> Any:
        if name in MAP_KINDS:
            return self.images.get(name)
        raise AttributeError(f"'Maps' object has no attribute {name!r}")

    @property
    def miss_fraction(self) -> float:
        return self.missed_samples / self.samples if self.samples else 0.0


def join_tiles(tiles: Sequence[Maps]) -> Maps:
    """The maps of UDIM tiles 1001, 1002, ... side by side: images (S, N * S), tile k in
    columns k * S to (k + 1) * S; the counts summed. One tile is returned as it is."""
    if len(tiles) == 1:
        return tiles[0]
    first = tiles[0]

    def side_by_side(arrays: list[Any]) -> Any:
        return np.concatenate(arrays, axis=1)

    return Maps(
        size_px=first.size_px,
        covered=side_by_side([t.covered for t in tiles]),
        in_atlas=side_by_side([t.in_atlas for t in tiles]),
        images={name: side_by_side([t.images[name] for t in tiles]) for name in first.images},
        hit_points=None if first.hit_points is None else side_by_side([t.hit_points for t in tiles]),
        samples=sum(t.samples for t in tiles),
        missed_samples=sum(t.missed_samples for t in tiles),
        retried_samples=sum(t.retried_samples for t in tiles),
        found_on_retry=sum(t.found_on_retry for t in tiles),
        found_by_nearest=sum(t.found_by_nearest for t in tiles),
        backface_only_texels=sum(t.backface_only_texels for t in tiles),
        max_front=first.max_front,
        max_back=first.max_back,
    )


def _slots(kinds: list[MapKind]) -> list[str]:
    """The texture slots of the dense mesh's materials that the kinds read."""
    return [slot for slot in TEXTURE_SLOTS if any(slot in k.slots for k in kinds)]


def kind_of(name: str) -> MapKind:
    """The map kind called `name` (bake.names.MAP_KINDS)."""
    if name not in MAP_KINDS:
        raise ValueError(f"`maps`: unknown map {name!r}; expected one of {', '.join(MAP_NAMES)}")
    kind: MapKind = import_module(MAP_KINDS[name]).KIND
    return kind


@numba.njit(nogil=True, cache=True)
def _texel_slots(texel: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Each sample's slot among the distinct texels of a chunk (samples come in texel order), and
    each slot's texel: the kinds sum into one row per texel the chunk has, not per texel of its
    rows (on the 300k-face torus at 2048 px, 53 % of them)."""
    slot = np.zeros(texel.shape[0], np.int64)
    texels = np.zeros(texel.shape[0], np.int64)
    n = -1
    for i in range(texel.shape[0]):
        if n < 0 or texel[i] != texels[n]:
            n += 1
            texels[n] = texel[i]
        slot[i] = n
    return slot, texels[: n + 1].copy()


@numba.njit(nogil=True, cache=True)
def _count_hits(
    slot: NDArray[np.int64],
    hit_face: NDArray[np.int64],
    texels: NDArray[np.int64],
    count: NDArray[np.int64],
    out: NDArray[np.int32],
) -> None:
    """Hits per slot of a chunk, into `count` and at the slots' `texels` of the full image's
    slice `out` (GIL released)."""
    for i in range(slot.shape[0]):
        if hit_face[i] >= 0:
            count[slot[i]] += 1
    for j in range(count.shape[0]):
        out[texels[j]] = count[j]


# Texels per span of the fill of texels no sample hit.
FILL_SPAN = 1 << 20


@numba.njit(nogil=True, cache=True)
def _fill_empty(a: int, b: int, count: NDArray[np.int32], fill: NDArray[np.float64], out: NDArray[np.floating]) -> None:
    """The non-zero channels of `fill` into texels a..b of the image that no sample hit. Where
    numpy's masked assignment took 28-65 ms for the +Z of a 2048 px normal_ts, on one thread."""
    for t in range(a, b):
        if count[t] == 0:
            for k in range(fill.shape[0]):
                if fill[k] != 0.0:
                    out[t, k] = fill[k]


@numba.njit(nogil=True, cache=True)
def _hit_point_sums(
    texel: NDArray[np.int64],
    hit_face: NDArray[np.int64],
    point: NDArray[np.float64],
    normal: NDArray[np.float64],
    signed: NDArray[np.float64],
    sums: NDArray[np.float64],
) -> None:
    for i in range(texel.shape[0]):
        if hit_face[i] >= 0:
            for k in range(3):
                sums[texel[i], k] += point[i, k] + normal[i, k] * signed[i]


@numba.njit(nogil=True, cache=True)
def _means(
    base: int,
    texels: NDArray[np.int64],
    count: NDArray[np.int64],
    sums: NDArray[np.float64],
    unit: bool,
    fill: NDArray[np.float64],
    out: NDArray[np.floating],
) -> None:
    """One chunk's texel means into the full image at `base` + `texels`, a slot at a time: unit
    vectors renormalised (a sum that cancels gets `fill`), others divided by the hit count;
    texels with no hit untouched."""
    for i in range(count.shape[0]):
        n = count[i]
        if n == 0:
            continue
        t = base + texels[i]
        if unit:
            length = 0.0
            for k in range(sums.shape[1]):
                length += sums[i, k] ** 2
            length = math.sqrt(length)
            for k in range(sums.shape[1]):
                out[t, k] = sums[i, k] / length if length > 0.0 else fill[k]
        else:
            for k in range(sums.shape[1]):
                out[t, k] = sums[i, k] / n


def _fill_from_low(
    chunk: Chunk,
    missed: NDArray[np.bool_],
    where: NDArray[np.int64],
    from_low: dict[str, str],
    images: dict[str, NDArray[np.float32]],
) -> None:
    """Texels of the chunk that no ray covered (`missed`, by slot; `where` in the image): the mean
    of their samples' low-poly normals (renormalised) or points, into the maps that ask for one."""
    inside = missed[chunk.texel]
    order = np.cumsum(missed) - 1  # slot -> row among the missed
    rows = order[chunk.texel[inside]]
    count = np.bincount(rows, minlength=len(where)).astype(np.float64)[:, None]
    for source in set(from_low.values()):
        if source == "normal":  # the low-poly's own (shading) normal; its rays may follow another
            assert chunk.low.normals is not None
            corners = chunk.low.normals[chunk.low.faces[chunk.low_face[inside]]]  # (R', 3, 3)
            values = np.einsum("rc,rck->rk", chunk.barycentric[inside], corners)
        else:
            values = chunk.point[inside]
        mean = np.stack([np.bincount(rows, values[:, k], minlength=len(where)) for k in range(3)], axis=1) / count
        if source == "normal":
            length = np.linalg.norm(mean, axis=1, keepdims=True)
            mean = np.divide(mean, length, out=np.zeros_like(mean), where=length > 0.0)
        for name, wanted in from_low.items():
            if wanted == source:
                images[name][where] = mean


def ray_mesh(low: Mesh) -> Mesh:
    """`low` with the normals its rays follow: where vertices at one point have different normals
    (hard edges), each takes their normalised mean, as bakers cast along averaged normals
    (Substance's default, Marmoset's cage): rays along split normals leave a wedge of the dense
    surface unsampled at every hard edge and, beside it, reach far surfaces on their retry. Where
    no point's normals differ, `low` itself (the maps are the same to the bit). The maps are still
    encoded in `low`'s own normals and tangent frames."""
    assert low.normals is not None
    if low.vertex_count == 0:
        return low
    _, group = np.unique(low.positions, axis=0, return_inverse=True)
    group = group.reshape(-1)
    # Each distinct normal at a point counted once (a flat-shaded soup has a vertex a corner).
    distinct = np.unique(np.c_[group.astype(np.float64), low.normals], axis=0)
    at, values = distinct[:, 0].astype(np.int64), distinct[:, 1:]
    points = int(group.max()) + 1
    count = np.bincount(at, minlength=points).astype(np.float64)
    mean = np.stack([np.bincount(at, values[:, k], minlength=points) for k in range(3)], axis=1) / count[:, None]
    split = count[group] > 1
    if not split.any():
        return low
    length = np.linalg.norm(mean, axis=1)
    usable = split & (length[group] > 1e-9)  # normals that cancel keep their own
    normals = low.normals.copy()
    normals[usable] = mean[group[usable]] / length[group[usable], None]
    return replace(low, normals=normals)


def low_poly_tangents(low: Mesh) -> CornerTangents:
    """MikkTSpace corner tangents of a low-poly mesh with uvs and normals, each a unit vector
    (`with_unit_tangents`: the stand-in low.glb ships where MikkTSpace gives none)."""
    assert low.uvs is not None and low.normals is not None
    f = low.faces
    return with_unit_tangents(mikktspace(low.positions[f], low.normals[f], low.uvs[f]), low.normals[f])


@numba.njit(nogil=True, cache=True, inline="always")
def _sample_point(
    positions: NDArray[np.float64],
    normals: NDArray[np.float64],
    faces: NDArray[np.int64],
    f: int,
    w0: float,
    w1: float,
    w2: float,
) -> tuple[float, float, float, float, float, float]:
    """The sample at barycentrics (w0, w1, w2) of low-poly face `f`, and its unit interpolated
    normal (the face normal where the corner normals cancel): (px, py, pz, nx, ny, nz)."""
    a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
    nx = w0 * normals[a, 0] + w1 * normals[b, 0] + w2 * normals[c, 0]
    ny = w0 * normals[a, 1] + w1 * normals[b, 1] + w2 * normals[c, 1]
    nz = w0 * normals[a, 2] + w1 * normals[b, 2] + w2 * normals[c, 2]
    length = math.sqrt(nx * nx + ny * ny + nz * nz)
    if length < 1e-12:
        # Opposite corner normals cancel: use the face normal.
        nx, ny, nz = face_cross(positions, a, b, c)
        length = max(math.sqrt(nx * nx + ny * ny + nz * nz), 1e-300)
    px = w0 * positions[a, 0] + w1 * positions[b, 0] + w2 * positions[c, 0]
    py = w0 * positions[a, 1] + w1 * positions[b, 1] + w2 * positions[c, 1]
    pz = w0 * positions[a, 2] + w1 * positions[b, 2] + w2 * positions[c, 2]
    return px, py, pz, nx / length, ny / length, nz / length


@numba.njit(nogil=True, cache=True)
def _surface_rays(
    positions: NDArray[np.float64],
    normals: NDArray[np.float64],
    faces: NDArray[np.int64],
    face: NDArray[np.int64],
    bary: NDArray[np.float64],
    centre: NDArray[np.float64],
    offset: float,
    point: NDArray[np.float64],
    normal: NDArray[np.float64],
    ahead_origin: NDArray[np.float32],
    behind_origin: NDArray[np.float32],
    ahead_dir: NDArray[np.float32],
    behind_dir: NDArray[np.float32],
) -> None:
    """Sample points, unit interpolated normals, and both rays (float32, centred for Embree),
    as `_trace_samples_packets` makes them: for the bench's bare-Embree figures."""
    for i in range(face.shape[0]):
        sample = _sample_point(positions, normals, faces, face[i], bary[i, 0], bary[i, 1], bary[i, 2])
        for k in range(3):
            pk, nk = sample[k], sample[3 + k]
            point[i, k], normal[i, k] = pk, nk
            ahead_origin[i, k] = pk - nk * offset - centre[k]
            behind_origin[i, k] = pk + nk * offset - centre[k]
            ahead_dir[i, k] = nk
            behind_dir[i, k] = -nk


# A ray that hits only back faces is continued past each at most this many times.
BACKFACE_CONTINUATIONS = 16


# Not inlined: called only where the first answer is a back face (`_meets_back_face`). Inlined
# into the packet loop, its continuation loop cost that loop 12-14 % where it never ran (the
# 300k-face torus onto 3k faces at 2048 px, one thread, best of 6 alternating: 0.863 s inlined,
# 0.755 s called, 0.745 s with no back-face skipping at all; the same answers). The guard stays
# at the two call sites: folded into an inlined wrapper around this loop, the gain was gone
# (0.914 s against 0.797 s for this form, alternating).
@numba.njit(nogil=True, cache=True)
def _past_back_faces(
    call: Any,
    scene: int,
    f: NDArray[np.float32],
    w: NDArray[np.uint32],
    o: tuple[np.float32, np.float32, np.float32],
    d: tuple[np.float32, np.float32, np.float32],
    limit: np.float32,
    normal: tuple[float, float, float],
    step: np.float32,
    prim: Any,
    t: Any,
    u: Any,
    v: Any,
    gx: Any,
    gy: Any,
    gz: Any,
) -> tuple[int, np.float32, np.float32, np.float32, bool]:
    """Embree's nearest front-facing hit along one ray, from its first answer (prim, t, u, v,
    Ng): primID (-1 for none), distance, u, v, and whether a back face was skipped. A hit on a
    dense face whose geometric normal (Embree's Ng, outward for faces wound counter-clockwise)
    points against the sample's normal (the far side of a thin part, reached through it) is
    passed: the ray goes on from `step` beyond it, a ray at a time (`f`, `w`: `ray_words()`), up
    to BACKFACE_CONTINUATIONS times, and a ray left with only back faces misses. Called where
    back faces are skipped."""
    skipped = False
    for attempt in range(BACKFACE_CONTINUATIONS + 1):
        if not _meets_back_face(True, prim, gx, gy, gz, normal):
            break
        skipped = True
        travelled = np.float32(t + step)
        left = np.float32(limit - travelled)
        prim = -1
        if attempt == BACKFACE_CONTINUATIONS or not left > 0:
            break
        # Float32 steps, as numpy takes them: origin + (direction * travelled).
        on = (
            np.float32(o[0] + np.float32(d[0] * travelled)),
            np.float32(o[1] + np.float32(d[1] * travelled)),
            np.float32(o[2] + np.float32(d[2] * travelled)),
        )
        prim, t_on, u, v, gx, gy, gz = intersect_one(call, scene, f, w, on, d, left)
        if prim >= 0:
            t = np.float32(travelled + t_on)
    return prim, t, u, v, skipped


@numba.njit(nogil=True, cache=True, inline="always")
def _meets_back_face(
    skip_backfaces: bool, prim: Any, gx: Any, gy: Any, gz: Any, normal: tuple[float, float, float]
) -> bool:
    """Whether a first answer (primID, Embree's Ng) is a back face the ray must go on past."""
    return skip_backfaces and prim >= 0 and not gx * normal[0] + gy * normal[1] + gz * normal[2] > 0.0


@numba.njit(nogil=True, cache=True, inline="always")
def _sample_ray(
    px: float, py: float, pz: float, nx: float, ny: float, nz: float, offset: float, behind: bool, centre: Any
) -> tuple[tuple[np.float32, np.float32, np.float32], tuple[np.float32, np.float32, np.float32]]:
    """A sample's ray (float32, centred for Embree) from `offset` behind the sample along its
    line: the ray in front along the normal, or with `behind` the ray behind, against it."""
    if behind:
        o = (
            np.float32(px + nx * offset - centre[0]),
            np.float32(py + ny * offset - centre[1]),
            np.float32(pz + nz * offset - centre[2]),
        )
        return o, (-np.float32(nx), -np.float32(ny), -np.float32(nz))
    o = (
        np.float32(px - nx * offset - centre[0]),
        np.float32(py - ny * offset - centre[1]),
        np.float32(pz - nz * offset - centre[2]),
    )
    return o, (np.float32(nx), np.float32(ny), np.float32(nz))


@numba.njit(nogil=True, cache=True, inline="always")
def _keep_nearer(
    i: int,
    offset: float,
    ahead: tuple[Any, Any, Any, Any, bool],
    behind: tuple[Any, Any, Any, Any, bool],
    hit: NDArray[np.int64],
    signed: NDArray[np.float64],
    uv: NDArray[np.float64],
    backface_only: NDArray[np.bool_],
) -> int:
    """Sample i's answer from its ray in front and its ray behind (each primID, distance, u, v,
    back face skipped): the nearer hit, signed positive outward; 1 where neither hit, else 0."""
    da = (ahead[1] - offset) if ahead[0] >= 0 else np.inf
    db = (behind[1] - offset) if behind[0] >= 0 else np.inf
    backface_only[i] = False
    if ahead[0] < 0 and behind[0] < 0:
        hit[i], signed[i], uv[i, 0], uv[i, 1] = -1, 0.0, 0.0, 0.0
        backface_only[i] = ahead[4] or behind[4]
        return 1
    if abs(da) <= abs(db):
        hit[i], signed[i], uv[i, 0], uv[i, 1] = ahead[0], da, ahead[2], ahead[3]
    else:
        hit[i], signed[i], uv[i, 0], uv[i, 1] = behind[0], -db, behind[2], behind[3]
    return 0


@numba.njit(nogil=True, cache=True)
def _trace_samples_packets(
    call: Any,
    call16: Any,
    scene: int,
    positions: NDArray[np.float64],
    normals: NDArray[np.float64],
    faces: NDArray[np.int64],
    face: NDArray[np.int64],
    bary: NDArray[np.float64],
    centre: NDArray[np.float64],
    offset: float,
    front: np.float32,
    back: np.float32,
    skip_backfaces: bool,
    point: NDArray[np.float64],
    normal: NDArray[np.float64],
    hit: NDArray[np.int64],
    signed: NDArray[np.float64],
    uv: NDArray[np.float64],
    backface_only: NDArray[np.bool_],
) -> int:
    """Both rays of each sample, traced as they are made (no arrays of rays or of Embree's
    answers), the nearest hit kept: `hit` (-1 for none), `signed` (positive outward) and the
    hit's barycentrics `uv`. Each ray starts `offset` behind the sample along its line; the ray
    behind is cut at the distance of the hit in front, shorter rays tracing faster. Returns how
    many samples found nothing.

    The rays of PACKET neighbouring samples go to Embree at a time (rtcIntersect16, `call16`):
    their rays in front together, then those behind, each cut at its own sample's hit in front;
    a ray that meets a back face goes on past it alone (`call`). The same answers as a ray at a
    time (the reference in tests/test_maps.py); in one process, alternating 8 rounds on both
    cores: the armadillo onto 4,752 faces at 2048 px, 4 samples (8.7M samples), 1.25-1.29 s
    against 1.35-1.38 s a ray at a time; the 300k-face torus onto 3k faces at 1 sample, 0.355 s
    against 0.377 s. The maps the same to the byte."""
    f, w = ray_words()
    pf, pw, valid = packet_words()
    step = np.float32(offset)
    nudge = np.float32(1.0 + 1e-6)
    missed = 0
    ahead = np.zeros(PACKET, np.int64)
    behind = np.zeros(PACKET, np.int64)
    ta, ua, va = np.zeros(PACKET, np.float32), np.zeros(PACKET, np.float32), np.zeros(PACKET, np.float32)
    tb, ub, vb = np.zeros(PACKET, np.float32), np.zeros(PACKET, np.float32), np.zeros(PACKET, np.float32)
    skipped_ahead = np.zeros(PACKET, np.bool_)
    skipped_behind = np.zeros(PACKET, np.bool_)
    limits = np.zeros(PACKET, np.float32)
    for first in range(0, face.shape[0], PACKET):
        count = min(PACKET, face.shape[0] - first)
        for lane in range(PACKET):
            valid[lane] = -1 if lane < count else 0
        for lane in range(count):
            i = first + lane
            px, py, pz, nx, ny, nz = _sample_point(
                positions, normals, faces, face[i], bary[i, 0], bary[i, 1], bary[i, 2]
            )
            point[i, 0], point[i, 1], point[i, 2] = px, py, pz
            normal[i, 0], normal[i, 1], normal[i, 2] = nx, ny, nz
            o, d = _sample_ray(px, py, pz, nx, ny, nz, offset, False, centre)
            set_packet_ray(pf, pw, lane, o, d, front)
        intersect_packet(call16, scene, pf, valid)
        for lane in range(count):
            i = first + lane
            px, py, pz = point[i, 0], point[i, 1], point[i, 2]
            nx, ny, nz = normal[i, 0], normal[i, 1], normal[i, 2]
            o, d = _sample_ray(px, py, pz, nx, ny, nz, offset, False, centre)
            prim, t, u, v, gx, gy, gz = packet_hit(pf, pw, lane)
            skipped = False
            if _meets_back_face(skip_backfaces, prim, gx, gy, gz, (nx, ny, nz)):
                prim, t, u, v, skipped = _past_back_faces(
                    call, scene, f, w, o, d, front, (nx, ny, nz), step, prim, t, u, v, gx, gy, gz
                )
            ahead[lane], ta[lane], ua[lane], va[lane], skipped_ahead[lane] = prim, t, u, v, skipped
            limit = back
            if ahead[lane] >= 0:
                limit = min(limit, np.float32(np.float32(abs(np.float32(ta[lane] - step)) + step) * nudge))
            limits[lane] = limit
        for lane in range(count):
            i = first + lane
            px, py, pz = point[i, 0], point[i, 1], point[i, 2]
            nx, ny, nz = normal[i, 0], normal[i, 1], normal[i, 2]
            o, d = _sample_ray(px, py, pz, nx, ny, nz, offset, True, centre)
            set_packet_ray(pf, pw, lane, o, d, limits[lane])
        intersect_packet(call16, scene, pf, valid)
        for lane in range(count):
            i = first + lane
            px, py, pz = point[i, 0], point[i, 1], point[i, 2]
            nx, ny, nz = normal[i, 0], normal[i, 1], normal[i, 2]
            o, d = _sample_ray(px, py, pz, nx, ny, nz, offset, True, centre)
            prim, t, u, v, gx, gy, gz = packet_hit(pf, pw, lane)
            skipped = False
            if _meets_back_face(skip_backfaces, prim, gx, gy, gz, (nx, ny, nz)):
                prim, t, u, v, skipped = _past_back_faces(
                    call, scene, f, w, o, d, limits[lane], (nx, ny, nz), step, prim, t, u, v, gx, gy, gz
                )
            behind[lane], tb[lane], ub[lane], vb[lane], skipped_behind[lane] = prim, t, u, v, skipped
            missed += _keep_nearer(
                i, offset, (ahead[lane], ta[lane], ua[lane], va[lane], skipped_ahead[lane]),
                (behind[lane], tb[lane], ub[lane], vb[lane], skipped_behind[lane]), hit, signed, uv, backface_only,
            )  # fmt: skip
    return missed


# The `ao` map's reach, by default: this fraction of the dense mesh's bounding-box diagonal.
AO_DISTANCE = 0.1


def default_ao_distance(dense: Mesh) -> float:
    """How far a surface still occludes for the `ao` map unless told: AO_DISTANCE of the diagonal."""
    return AO_DISTANCE * diagonal(dense)


@dataclass(frozen=True, slots=True)
class _Traced:
    point: NDArray[np.float64]  # (R, 3) sample on the low-poly
    normal: NDArray[np.float64]  # (R, 3) its unit interpolated normal
    face: NDArray[np.int64]  # (R,) dense face hit, -1 for none
    signed: NDArray[np.float64]  # (R,) distance along normal to the hit, positive outward
    uv: NDArray[np.float64]  # (R, 2) barycentrics of the hit's 2nd and 3rd vertex
    retried: int  # samples traced a second time, up to the retry distance
    found_on_retry: int  # of those, the ones that found the dense surface then
    found_by_nearest: int  # of those left, the ones given the nearest dense point
    backface_only: NDArray[np.bool_]  # (R,) no hit, but a back face was skipped on the way


def _trace(
    scene: Scene,
    low: Mesh,
    face: NDArray[np.int64],
    bary: NDArray[np.float64],
    front: float,
    back: float,
    offset: float,
    retry: float | None = None,
    skip_backfaces: bool = False,
    nearest: "_Nearest | None" = None,
) -> _Traced:
    """Both rays of each sample, nearest hit kept (one thread; callers run chunks in parallel).

    With `skip_backfaces`, hits on dense faces that point against the sample's normal are
    skipped and the ray goes on, as Substance and Marmoset do. With `nearest`, a sample that
    still has no hit after the retry, and lies within `nearest.limit` of the dense surface, takes
    the surface's nearest point (signed by its side of the sample's normal) unless that point
    is on the dense mesh's border: there the line along the normal passes beside the dense
    mesh altogether, as where a low-poly face folds beside a thin part (armadillo, 3k faces at
    512 px: one texel whose rays met nothing in either direction at any distance), while a
    nearest point on the border is a hole's rim, and the sample over the hole stays a miss
    (the bunny's 3k-face bake at 512 px: 450 samples over its holes stay misses, 12 elsewhere
    take their nearest point)."""
    assert low.normals is not None
    r = face.shape[0]
    point = np.zeros((r, 3), np.float64)
    normal = np.zeros((r, 3), np.float64)
    hit = np.zeros(r, np.int64)
    signed = np.zeros(r, np.float64)
    uv = np.zeros((r, 2), np.float64)
    backface_only = np.zeros(r, np.bool_)
    top = float(np.finfo(np.float32).max)
    call, handle = scene.embree.kernel()
    call16, _ = scene.embree.packet_kernel()
    missed = _trace_samples_packets(
        call,
        call16,
        handle,
        low.positions,
        low.normals,
        low.faces,
        face,
        bary,
        scene.centre,
        offset,
        np.float32(min(front + offset, top)),
        np.float32(min(back + offset, top)),
        skip_backfaces,
        point,
        normal,
        hit,
        signed,
        uv,
        backface_only,
    )
    if retry is not None and retry <= max(front, back):
        retry = None  # nothing farther to look
    found_again = 0
    if missed and retry is not None:
        # A derived limit is an estimate; a sample beyond it gets one more, longer try.
        again = np.flatnonzero(hit < 0)
        second = _trace(scene, low, face[again], bary[again], retry, retry, offset, skip_backfaces=skip_backfaces)
        hit[again], signed[again], uv[again] = second.face, second.signed, second.uv
        backface_only[again] = second.backface_only
        if nearest is not None:  # found past the limit beside a hole's rim: through the hole
            found = again[second.face >= 0]
            through = found[nearest.beside_border(point[found], np.abs(signed[found]))]
            hit[through], signed[through] = -1, 0.0
        found_again = int((hit[again] >= 0).sum())
    retried = int(missed) if retry is not None else 0
    by_nearest = 0
    if nearest is not None and missed:
        by_nearest = nearest.fill(point, normal, hit, signed, uv, backface_only)
    return _Traced(point, normal, hit, signed, uv, retried, found_again, by_nearest, backface_only)


class _Nearest:
    """The nearest-point fallback of one bake (see `_trace`): the ray limit it works within, and
    the dense mesh's border, found on first use (welded by position) and shared by the threads."""

    def __init__(self, scene: Scene, limit: float, open_surface: bool = False) -> None:
        self.scene, self.limit, self.open_surface = scene, limit, open_surface
        self._lock = threading.Lock()
        self._border: tuple[NDArray[np.bool_], NDArray[np.bool_]] | None = None

    def fill(
        self,
        point: NDArray[np.float64],
        normal: NDArray[np.float64],
        hit: NDArray[np.int64],
        signed: NDArray[np.float64],
        uv: NDArray[np.float64],
        backface_only: NDArray[np.bool_],
    ) -> int:
        """Give the samples without a hit their nearest dense point where `_trace` says; in place.
        Returns how many."""
        lost = np.flatnonzero(hit < 0)
        if not lost.size:
            return 0
        near = closest(self.scene, point[lost], threads=1)
        close = (near.distance <= self.limit) & ~self._on_border(near.face, near.barycentric)
        lost, dense = lost[close], self.scene.mesh
        corners = dense.positions[dense.faces[near.face[close]]]
        offset_to = np.einsum("rk,rkd->rd", near.barycentric[close], corners) - point[lost]
        side = np.where(np.einsum("rd,rd->r", offset_to, normal[lost]) < 0, -1.0, 1.0)
        hit[lost], signed[lost] = near.face[close], side * near.distance[close]
        uv[lost] = near.barycentric[close, 1:]
        backface_only[lost] = False
        return int(lost.size)

    def beside_border(self, point: NDArray[np.float64], distance: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Whether each point's hit at `distance` along its normal lies beyond a hole of the
        dense mesh: its nearest dense point is on the border (a hole's rim, an open edge), or
        FAR_PILOT times nearer than the hit (the ray went in through a hole, past the wall beside
        it, to a far one). All False on a closed mesh."""
        if not self.open_surface or not len(point):
            return np.zeros(len(point), np.bool_)
        near = closest(self.scene, point, threads=1)
        return self._on_border(near.face, near.barycentric) | (distance > FAR_PILOT * near.distance)

    def _on_border(self, face: NDArray[np.int64], barycentric: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Whether each point (a dense face and its weights) lies on a boundary edge or vertex."""
        with self._lock:
            if self._border is None:
                surface, _ = welded(self.scene.mesh)
                on_edge = edge_uses(surface.faces) == 1  # (F, 3): edges v0 v1, v1 v2, v2 v0
                vertex = np.zeros(surface.vertex_count, np.bool_)
                vertex[surface.faces[:, :2][on_edge[:, 0]]] = True
                vertex[surface.faces[:, 1:][on_edge[:, 1]]] = True
                vertex[surface.faces[:, [2, 0]][on_edge[:, 2]]] = True
                self._border = (on_edge, vertex[surface.faces])
        on_edge, at_vertex = self._border
        zero = barycentric == 0.0
        # On edge v0 v1 the weight of v2 is 0, and so on; at a vertex, the other two are 0.
        edge = (zero[:, 2] & on_edge[face, 0]) | (zero[:, 0] & on_edge[face, 1]) | (zero[:, 1] & on_edge[face, 2])
        corner = (zero.sum(axis=1) >= 2) & (at_vertex[face] & ~zero).any(axis=1)
        return edge | corner


def measure_deviation(
    scene: Scene,
    low: Mesh,
    samples: TexelSamples | Sequence[TexelSamples],
    *,
    threads: int | None = None,
    keep_backfaces: bool = False,
    open_surface: bool = False,
) -> Deviation:
    """Trace every PILOT_STRIDE-th sample with no distance limit and summarise the distances;
    of each texture's samples in turn where given several (UDIM tiles), so all share the limit.

    The derived limit is twice the largest nearest-hit distance (margin for the samples
    not traced), at most a tenth of the dense mesh's diagonal, at least 1e-4 of it;
    samples that miss within it are traced again up to a tenth of the diagonal. With
    `open_surface` (the dense mesh has boundary edges), hits beyond FAR_PILOT times the p99
    whose sample's nearest dense point lies on the border went through a hole: left out.
    """
    low = with_smooth_normals(low)
    every = [samples] if isinstance(samples, TexelSamples) else list(samples)
    pilots = [s.every(PILOT_STRIDE) for s in every]
    face = np.concatenate([f for f, _ in pilots])
    bary = np.concatenate([b for _, b in pilots])
    diag = diagonal(scene.mesh)
    traced = _trace(
        scene,
        low,
        face,
        bary,
        np.inf,
        np.inf,
        START_OFFSET * diag,
        skip_backfaces=not keep_backfaces,
    )
    face, signed = traced.face, traced.signed
    hit = face >= 0
    through = 0
    if open_surface and hit.any():
        p99 = float(np.percentile(np.abs(signed[hit]), 99))
        far = np.flatnonzero(hit & (np.abs(signed) > FAR_PILOT * p99))
        beside = far[_Nearest(scene, np.inf, open_surface=True).beside_border(traced.point[far], np.abs(signed[far]))]
        hit[beside], through = False, int(beside.size)
    d = np.abs(signed[hit])
    front = signed[hit & (signed >= 0)] if hit.any() else np.zeros(0)
    back = -signed[hit & (signed < 0)] if hit.any() else np.zeros(0)
    largest = float(d.max()) if d.size else 0.0
    limit = float(np.clip(2.0 * largest, 1e-4 * diag, 0.1 * diag))
    return Deviation(
        samples=len(face),
        missed=int((~hit).sum()),
        front_max=float(front.max()) if front.size else 0.0,
        back_max=float(back.max()) if back.size else 0.0,
        p99=float(np.percentile(d, 99)) if d.size else 0.0,
        max_distance=limit,
        retry_distance=0.1 * diag,
        through_holes=through,
    )


def _row_chunks(row_start: NDArray[np.int64], samples: int) -> list[tuple[int, int]]:
    """Runs [a, b) of texel rows holding at least `samples` samples each (the last, what is
    left), rows without samples at either end of the texture left out."""
    nonempty = np.flatnonzero(np.diff(row_start))
    if not nonempty.size:
        return []
    chunks, a = [], int(nonempty[0])
    last = int(nonempty[-1]) + 1
    for row in range(a + 1, last + 1):
        if row == last or row_start[row] - row_start[a] >= samples:
            chunks.append((a, row))
            a = row
    return chunks


def bake_maps(
    scene: Scene,
    low: Mesh,
    samples: TexelSamples,
    *,
    max_front: float,
    max_back: float,
    maps: tuple[str, ...] = DEFAULT_MAPS,
    tangents: CornerTangents | None = None,
    keep_hit_points: bool = False,
    max_miss_fraction: float = 1.0,
    retry_distance: float | None = None,
    threads: int | None = None,
    progress: Progress | None = None,
    name: str = "low-poly",
    keep_backfaces: bool = False,
    ao_rays: int = 16,
    ao_distance: float | None = None,
    open_surface: bool = False,
) -> Maps:
    """Cast the rays of every sample and accumulate the requested maps per texel.

    Parameters
    ----------
    scene : Scene
        Dense mesh (its smooth normals are computed if it has none).
    low : Mesh
        Low-poly with uvs; smooth normals are computed (welded) if it has none.
    samples : TexelSamples
        From `texel_samples(low, ...)`.
    max_front, max_back : float
        Ray lengths outward and inward from the low-poly surface, object units.
    max_miss_fraction : float
        Raise `MissError` when a larger fraction of samples finds no hit along its rays (those
        given their nearest point, see `_trace`, count here).
    retry_distance : float, optional
        Samples with no hit within the limits are traced again up to this distance both ways.
    keep_backfaces : bool
        Keep hits on dense faces that point against the low-poly normal (the far side of a thin
        part); by default they are skipped and the ray goes on, as in Substance and Marmoset.
    ao_rays, ao_distance : int, float
        For the `ao` map: occlusion rays per sample, and how far a surface still occludes
        (default `default_ao_distance`).
    open_surface : bool
        The dense mesh has holes or open edges (boundary edges): a sample found only on the
        retry, whose nearest dense point lies on that border, is over a hole and stays a miss.
    """
    kinds = [kind_of(name) for name in maps]
    low = with_smooth_normals(low)
    dense = with_smooth_normals(scene.mesh)
    assert dense.normals is not None and low.normals is not None
    if any(k.needs_tangents for k in kinds) and tangents is None:
        tangents = low_poly_tangents(low)
    threads = default_threads() if threads is None else threads
    size = samples.size_px
    texels = size * size
    offset = START_OFFSET * diagonal(dense)
    options = SampleOptions(
        ao_rays=int(ao_rays),
        ao_distance=default_ao_distance(dense) if ao_distance is None else float(ao_distance),
        diagonal=diagonal(dense),
        size_px=samples.size_px,
        per_side=samples.per_side,
        textures={slot: load_textures(dense.materials, slot) for slot in _slots(kinds)} if dense.materials else None,
    )
    prepared = {k.name: k.prepare(dense, options) for k in kinds if k.prepare is not None}
    # The dense mesh's own normal maps, for the kinds that read them: its MikkTSpace frames, once.
    frames = None
    if options.textures and "normal" in options.textures and any("normal" in m.textures for m in dense.materials):
        frames = dense_frames(dense)
    count = samples.count

    # Full-size results in float32; each chunk sums its own texels in float64. Texels with no
    # hit are filled after the rays: the workers touch the pages first, in parallel.
    images = {k.name: sparse_zeros((texels, k.channels), np.float32) for k in kinds}
    points = sparse_zeros((texels if keep_hit_points else 0, 3), np.float64)
    hits_per_texel = sparse_zeros(texels, np.int32)
    fills = {k.name: np.asarray(k.fill, np.float64) for k in kinds}

    retried: list[int] = []
    found_on_retry: list[int] = []
    found_by_nearest: list[int] = []
    nearest = None if retry_distance is None else _Nearest(scene, max(max_front, max_back), open_surface)
    backface_only = sparse_zeros(texels, np.bool_)  # texels with a sample that met only back faces

    rays = ray_mesh(low)

    def work(a: int, b: int) -> None:
        """Texel rows a to b: their samples gathered here, their texels' means written."""
        texel, face, bary = samples.rows(a, b)
        base = a * size
        slot, chunk_texels = _texel_slots(texel - base)
        traced = _trace(
            scene,
            rays,
            face,
            bary,
            max_front,
            max_back,
            offset,
            retry_distance,
            not keep_backfaces,
            nearest=nearest,
        )
        retried.append(traced.retried)
        found_on_retry.append(traced.found_on_retry)
        found_by_nearest.append(traced.found_by_nearest)
        backface_only[texel[traced.backface_only]] = True
        chunk = Chunk(
            texel=slot,
            low_face=face,
            barycentric=bary,
            point=traced.point,
            normal=traced.normal,
            hit_face=traced.face,
            signed=traced.signed,
            hit_uv=traced.uv,
            dense=dense,
            low=low,
            tangents=tangents,
            scene=scene,
            options=options,
            first_sample=int(samples.row_start[a]),
            prepared=prepared,
        )
        if frames is not None:
            chunk = replace(chunk, shading_normal=shading_normals(chunk, frames))
        local = len(chunk_texels)
        hits = np.zeros(local, np.int64)
        _count_hits(slot, traced.face, chunk_texels, hits, hits_per_texel[base : base + (b - a) * size])
        for kind in kinds:
            sums = np.zeros((local, kind.channels))
            kind.accumulate(chunk, sums)
            _means(base, chunk_texels, hits, sums, kind.unit, fills[kind.name], images[kind.name])
        missed_texels = hits == 0
        if from_low and missed_texels.any():  # a hole in the dense mesh, say: the low-poly's own values
            _fill_from_low(chunk, missed_texels, base + chunk_texels[missed_texels], from_low, images)
        if keep_hit_points:
            sums = np.zeros((local, 3))
            _hit_point_sums(slot, traced.face, traced.point, traced.normal, traced.signed, sums)
            _means(base, chunk_texels, hits, sums, False, np.zeros(3), points)

    from_low = {k.name: k.fill_from for k in kinds if k.fill_from is not None}

    # Chunks of whole texel rows, about CHUNK samples each: no two threads add to one texel.
    chunks = _row_chunks(samples.row_start, CHUNK)
    traced = 0

    def report(a: int, b: int) -> None:
        nonlocal traced
        traced += int(samples.row_start[b] - samples.row_start[a])
        if progress is not None:
            progress("rays", traced, count)

    run_spans(work, chunks, threads=max(1, threads), done=report)

    missed = count - int(hits_per_texel.sum(dtype=np.int64))
    # The refusal counts what the rays missed, the samples given their nearest point too: a
    # low-poly far from matching the dense mesh is refused as before.
    if count and (missed + sum(found_by_nearest)) / count > max_miss_fraction:
        raise MissError(
            f"{name}: {100.0 * missed / count:.1f}% of rays found no dense surface within "
            f"{max_front:.4g} in front and {max_back:.4g} behind (is the low-poly aligned "
            "with the dense mesh? see `max_front`/`max_back`)"
        )
    covered = hits_per_texel > 0
    uncovered = ~covered
    # Images start at zero: only the fill's other channels need writing (+Z of normal_ts).
    filled = [k.name for k in kinds if any(value != 0.0 for value in k.fill) and k.fill_from is None]
    if filled:
        run_spans(
            lambda a, b: [_fill_empty(a, b, hits_per_texel, fills[name], images[name]) for name in filled],
            even_spans(texels, FILL_SPAN),
            threads=max(1, threads),
        )
    return Maps(
        size_px=size,
        covered=covered.reshape(size, size),
        in_atlas=samples.covered,
        images={
            k.name: images[k.name].reshape((size, size) if k.channels == 1 else (size, size, k.channels)) for k in kinds
        },
        hit_points=points.reshape(size, size, 3) if keep_hit_points else None,
        samples=count,
        missed_samples=missed,
        retried_samples=sum(retried),
        found_on_retry=sum(found_on_retry),
        found_by_nearest=sum(found_by_nearest),
        backface_only_texels=int((backface_only & uncovered).sum()),
        max_front=float(max_front),
        max_back=float(max_back),
    )


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel of the driver, of each map kind and of
    the padding, on a two-triangle square, without tracing a ray: batch workers forked after
    this start warm."""
    from bake.maps.padding import dilate
    from bake.texels import texel_samples

    square = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    mesh = with_smooth_normals(Mesh(square, np.array([[0, 1, 2], [0, 2, 3]]), uvs=square[:, :2].copy()))
    assert mesh.normals is not None
    samples = texel_samples(mesh, size_px=8)
    r = len(samples.face)
    point, normal = np.zeros((r, 3)), np.zeros((r, 3))
    face, signed, uv = np.full(r, -1, np.int64), np.zeros(r), np.zeros((r, 2))
    # With no samples, so without a scene: nothing is traced.
    _trace_samples_packets(
        intersect_call(),
        packet_call(),
        0,
        mesh.positions,
        mesh.normals,
        mesh.faces,
        np.zeros(0, np.int64),
        np.zeros((0, 3)),
        np.zeros(3),
        1e-5,
        np.float32(1.0),
        np.float32(1.0),
        True,
        point,
        normal,
        face,
        signed,
        uv,
        np.zeros(r, np.bool_),
    )
    slot, texels = _texel_slots(samples.texel)
    chunk = Chunk(
        slot,
        samples.face,
        samples.barycentric,
        point,
        normal,
        face,
        signed,
        uv,
        mesh,
        mesh,
        low_poly_tangents(mesh),
    )
    hits = np.zeros(len(texels), np.int64)
    _count_hits(slot, face, texels, hits, np.zeros(64, np.int32))
    for name in MAP_NAMES:
        kind = kind_of(name)
        if kind.prepare is not None:
            chunk = replace(chunk, prepared={name: kind.prepare(mesh, chunk.options)})
        sums = np.zeros((len(texels), kind.channels))
        kind.accumulate(chunk, sums)
        fill = np.asarray(kind.fill, np.float64)
        _means(0, texels, hits, sums, kind.unit, fill, np.zeros((64, kind.channels), np.float32))
    sums = np.zeros((len(texels), 3))
    _hit_point_sums(slot, face, point, normal, signed, sums)
    _means(0, texels, hits, sums, False, np.zeros(3), np.zeros((64, 3)))
    _fill_empty(0, 64, np.zeros(64, np.int32), np.zeros(3), np.zeros((64, 3), np.float32))
    dilate(np.zeros((8, 8), np.float32), samples.covered, 1)
    dilate(np.zeros((8, 8, 3), np.float32), samples.covered, 1, labels=True)
    surface_warm_up()
