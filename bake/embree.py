"""Embree 4 without copies: a triangle scene on the caller's arrays, traced by numba loops.

embreex's `TriangleMesh` copies the vertices and indices with Python-level indexing, holding
the GIL (7.5 s for 10M faces, where Embree's own BVH build is 2.3 s on 2 cores). Here the
scene is made through Embree's C API (ctypes, on the libembree4 that embreex's wheel ships)
with `rtcSetSharedGeometryBuffer`: Embree reads the float32 vertex and int32 index arrays in
place. Rays are traced by numba loops that call `rtcIntersect1` (a ray at a time) and
`rtcOccluded16` (packets) through the library's function pointers, passed in as arguments (so
the compiled loops can be cached: the addresses differ from process to process), with the GIL
released.

`EmbreeScene.run` answers as embreex's does (the same dict of u, v, Ng, tfar, primID, geomID,
or for OCCLUDED 0 where blocked and -1 where not), except that `dists` is never written to.
The scene is built as embreex builds it: robust (RTC_SCENE_FLAG_ROBUST), rays from tnear 0,
every mask bit set, triangles hit from both sides; `occluded` asks a second one, not robust.

Measured on the 2-core dev VM, the bumpy torus at 10M faces: scene 2.25 s against 6.37 s for
embreex (arrays 0.35 s of it); 4M rays from the tube's centre line, 2 threads: 6.6 against 6.3
M rays/s, every primID, tfar, u, v and Ng bit-identical.

Sources: Embree 4's API (rtcore_common.h, rtcore_ray.h, rtcore_geometry.h): the struct
layouts and enum values below.
"""

import ctypes
import functools
import math
import threading
from pathlib import Path
from typing import Any

import numba.extending
import numpy as np
from numpy.typing import ArrayLike, NDArray

from bake._numba import numba
from bake.errors import BakeError
from bake.nearest import closest_on_corners

__all__ = [
    "EmbreeScene",
    "intersect_call",
    "intersect_one",
    "intersect_packet",
    "library_path",
    "occluded_call",
    "packet_blocked",
    "packet_call",
    "packet_hit",
    "packet_words",
    "ray_words",
    "set_packet_ray",
]

# Enum values of Embree 4's API.
_GEOMETRY_TRIANGLE = 0
_BUFFER_INDEX, _BUFFER_VERTEX = 0, 1
_FORMAT_UINT3, _FORMAT_FLOAT3 = 0x5003, 0x9003
_SCENE_FLAG_ROBUST = 1 << 2
_ERRORS = {1: "unknown error", 2: "invalid argument", 3: "out of memory", 4: "unsupported CPU", 5: "cancelled"}
_INVALID = 0xFFFFFFFF

# RTCRayHit as float32 words: RTCRay (org 0-2, tnear 3, dir 4-6, time 7, tfar 8, mask 9, id 10,
# flags 11), then RTCHit (Ng 12-14, u 15, v 16, primID 17, geomID 18, instID 19, and an
# instPrimID in builds with instance arrays). 32 words cover both; it must be 16-byte aligned.
_WORDS = 32
PACKET = 16  # occlusion rays per rtcOccluded16 call


def library_path() -> Path:
    """The libembree4 shared library that embreex's wheel ships (embreex.libs beside it)."""
    import embreex

    site = Path(embreex.__file__).resolve().parent.parent
    for folder in (site / "embreex.libs", site / "embreex" / ".dylibs", site / "embreex"):
        found = sorted(folder.glob("libembree4*")) if folder.is_dir() else []
        if found:
            return found[0]
    raise BakeError(f"Embree: no libembree4 in embreex's install ({site}): reinstall embreex")


class _Api:
    """The library's functions, typed for ctypes; pointers and handles pass as uint64."""

    rtcNewDevice: Any
    rtcReleaseDevice: Any
    rtcGetDeviceError: Any
    rtcNewScene: Any
    rtcReleaseScene: Any
    rtcSetSceneFlags: Any
    rtcCommitScene: Any
    rtcNewGeometry: Any
    rtcSetSharedGeometryBuffer: Any
    rtcCommitGeometry: Any
    rtcAttachGeometry: Any
    rtcReleaseGeometry: Any
    point_query: Any

    def __init__(self, path: Path) -> None:
        lib = ctypes.CDLL(str(path))
        h, u64, i32, u32 = ctypes.c_uint64, ctypes.c_uint64, ctypes.c_int, ctypes.c_uint
        size = ctypes.c_size_t
        for name, restype, argtypes in (
            ("rtcNewDevice", h, [ctypes.c_char_p]),
            ("rtcReleaseDevice", None, [h]),
            ("rtcGetDeviceError", i32, [h]),
            ("rtcNewScene", h, [h]),
            ("rtcReleaseScene", None, [h]),
            ("rtcSetSceneFlags", None, [h, i32]),
            ("rtcCommitScene", None, [h]),
            ("rtcNewGeometry", h, [h, i32]),
            ("rtcSetSharedGeometryBuffer", None, [h, i32, u32, i32, u64, size, size, size]),
            ("rtcCommitGeometry", None, [h]),
            ("rtcAttachGeometry", u32, [h, h]),
            ("rtcReleaseGeometry", None, [h]),
        ):
            function = getattr(lib, name)
            function.restype, function.argtypes = restype, argtypes
            setattr(self, name, function)
        # The ray queries, as numba calls them: rtcIntersect1(scene, RTCRayHit*, args = 0) and
        # rtcOccluded16(valid*, scene, RTCRay16*, args = 0).
        self.intersect = ctypes.CFUNCTYPE(None, u64, u64, u64)(_address(lib.rtcIntersect1))
        self.occluded = ctypes.CFUNCTYPE(None, u64, u64, u64, u64)(_address(lib.rtcOccluded16))
        # rtcIntersect16(valid*, scene, RTCRayHit16*, args = 0).
        self.intersect16 = ctypes.CFUNCTYPE(None, u64, u64, u64, u64)(_address(lib.rtcIntersect16))
        # rtcPointQuery(scene, RTCPointQuery*, RTCPointQueryContext*, callback, userPtr) -> bool
        self.point_query = ctypes.CFUNCTYPE(ctypes.c_bool, u64, u64, u64, u64, u64)(_address(lib.rtcPointQuery))
        self.lib = lib


def _address(function: Any) -> int:
    address = ctypes.cast(function, ctypes.c_void_p).value
    assert address is not None
    return address


_API: _Api | None = None


def _api() -> _Api:
    global _API
    if _API is None:
        _API = _Api(library_path())
    return _API


class EmbreeScene:
    """An Embree scene of one triangle mesh, `vertices` (V, 3) less `offset`, and `indices`
    (F, 3); Embree reads its own float32 and int32 arrays of them in place, which the scene
    keeps alive. `run` traces rays against it."""

    def __init__(self, vertices: ArrayLike, indices: ArrayLike, offset: ArrayLike = 0.0) -> None:
        from bake import _forksafe

        api = _api()
        _forksafe.mark("Embree")
        vertices = np.asarray(vertices)
        count = int(vertices.shape[0])
        # Embree reads vertices with 16-byte loads: the buffer has one spare float past the last.
        padded = np.zeros(3 * count + 1, np.float32)
        # Subtracted straight into float32, without a float64 temporary of the whole mesh.
        np.subtract(vertices, offset, out=padded[: 3 * count].reshape(count, 3), casting="unsafe")
        self._vertices = padded
        self._offset = np.broadcast_to(np.asarray(offset, np.float64), (3,)).copy()
        self._indices = np.ascontiguousarray(indices, dtype=np.int32)
        self._api = api
        self._device = api.rtcNewDevice(None)
        if not self._device:
            raise BakeError("Embree: no device (rtcNewDevice failed)")
        self._scene = self._commit(_SCENE_FLAG_ROBUST)
        self._fast: int | None = None  # the occlusion scene, made on first use (`occluded`)
        self._lock = threading.Lock()

    def _commit(self, flags: int) -> int:
        """A scene of the triangles on the shared buffers, with scene `flags`, built."""
        api, count = self._api, len(self._vertices) // 3
        scene = api.rtcNewScene(self._device)
        api.rtcSetSceneFlags(scene, flags)
        geometry = api.rtcNewGeometry(self._device, _GEOMETRY_TRIANGLE)
        api.rtcSetSharedGeometryBuffer(
            geometry, _BUFFER_VERTEX, 0, _FORMAT_FLOAT3, self._vertices.ctypes.data, 0, 12, count
        )
        api.rtcSetSharedGeometryBuffer(
            geometry, _BUFFER_INDEX, 0, _FORMAT_UINT3, self._indices.ctypes.data, 0, 12, len(self._indices)
        )
        api.rtcCommitGeometry(geometry)
        api.rtcAttachGeometry(scene, geometry)
        api.rtcReleaseGeometry(geometry)
        api.rtcCommitScene(scene)
        error = api.rtcGetDeviceError(self._device)
        if error:
            api.rtcReleaseScene(scene)
            raise BakeError(
                f"Embree: building the scene of {len(self._indices):,} faces failed: {_ERRORS.get(error, error)}"
            )
        return int(scene)

    def __del__(self) -> None:
        api = getattr(self, "_api", None)
        if api is not None and getattr(self, "_scene", None):
            if getattr(self, "_fast", None):
                api.rtcReleaseScene(self._fast)
            api.rtcReleaseScene(self._scene)
            api.rtcReleaseDevice(self._device)
            self._scene = 0

    def run(
        self,
        origins: NDArray[np.float32],
        directions: NDArray[np.float32],
        dists: ArrayLike | None = None,
        query: str = "INTERSECT",
        output: Any = None,
    ) -> Any:
        """embreex's `EmbreeScene.run`: (R, 3) float32 origins and directions (one direction
        for all, or one per ray), `dists` the rays' far ends (1e37 when None).

        INTERSECT with `output`: dict of u, v (R,) float32, Ng (R, 3) float32, tfar (R,)
        float32, primID and geomID (R,) int32, -1 at a miss (where u, v and Ng are 0). INTERSECT without: primID alone.
        OCCLUDED: (R,) int32, 0 where something lies within the ray, else -1.
        """
        if query == "OCCLUDED":
            return self._blocked(self._scene, origins, directions, 1e37 if dists is None else dists)
        o, d = _rays(origins, directions)
        r = o.shape[0]
        tfar = np.full(r, 1e37, np.float32) if dists is None else np.array(np.broadcast_to(dists, (r,)), np.float32)
        if query != "INTERSECT":
            raise ValueError(f"Embree ray query {query!r}: expected INTERSECT or OCCLUDED")
        prim = np.zeros(r, np.int32)
        geom = np.zeros(r, np.int32)
        u = np.zeros(r, np.float32)
        v = np.zeros(r, np.float32)
        ng = np.zeros((r, 3), np.float32)
        _intersect(self._api.intersect, self._scene, o, d, tfar, prim, geom, u, v, ng)
        if not output:
            return prim
        return {"u": u, "v": v, "Ng": ng, "tfar": tfar, "primID": prim, "geomID": geom}

    def occluded(
        self, origins: NDArray[np.float32], directions: NDArray[np.float32], dists: ArrayLike
    ) -> NDArray[np.int32]:
        """`run`'s OCCLUDED answer (0 where something lies within the ray, else -1), from a second
        scene on the same buffers built without RTC_SCENE_FLAG_ROBUST, made on first use (its
        BVH only: bake.memory's OCCLUSION_FACE_BYTES). For the occlusion maps (ao, bent_normal), whose
        texels average many rays: robust mode keeps a ray from slipping between two triangles, which
        matters to a normal map's texel, not to one of 64 rays. The armadillo's 4,752-face level
        at 2048 px, 4 samples, 16 AO rays, alternating: a ray stage of 10.05-11.60 s (median 10.4)
        against 10.82-14.39 s (12.85) robust; 1 AO texel of 4.2M differed, by one ray."""
        return self._blocked(self._occlusion_scene(), origins, directions, dists)

    def _occlusion_scene(self) -> int:
        """The occlusion scene's handle (`occluded`), made on first use."""
        if self._fast is None:
            with self._lock:
                if self._fast is None:
                    self._fast = self._commit(0)
        return self._fast

    def _blocked(self, scene: int, origins: ArrayLike, directions: ArrayLike, dists: ArrayLike) -> NDArray[np.int32]:
        """rtcOccluded16's answers against `scene`: 0 where something lies within the ray, else -1."""
        o, d = _rays(origins, directions)
        # One limit for all as an array of one (`_occluded` reads it for every ray), else one a ray.
        tfar = np.ascontiguousarray(np.asarray(dists, np.float32).reshape(-1))
        if tfar.shape[0] not in (1, o.shape[0]):
            raise ValueError(f"{tfar.shape[0]} limits for {o.shape[0]} rays")
        blocked = np.zeros(o.shape[0], np.int32)
        _occluded(self._api.occluded, scene, o, d, tfar, blocked)
        return blocked

    def kernel(self) -> tuple[Any, int]:
        """The ray query and the scene's handle, for numba loops that call `intersect_one`."""
        return self._api.intersect, self._scene

    def occlusion_kernel(self) -> tuple[Any, int]:
        """rtcOccluded16 and the occlusion scene's handle (`occluded`'s), for numba loops that
        make their rays as they trace them."""
        return self._api.occluded, self._occlusion_scene()

    def packet_kernel(self) -> tuple[Any, int]:
        """The packet query and the scene's handle, for numba loops that call `intersect_packet`."""
        return self._api.intersect16, self._scene

    def closest(
        self, points: ArrayLike, positions: NDArray[np.float64], faces: NDArray[np.int64]
    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """The exact nearest point of the surface to each of `points` (P, 3): its face (P,),
        the weights of the face's three vertices (P, 3) and the distance (P,), by Embree's
        point query over the BVH, each candidate face measured in float64 on `positions` and
        `faces` (the scene's own mesh, before its offset). One thread; callers split batches."""
        points = np.ascontiguousarray(points, dtype=np.float64)
        positions = np.ascontiguousarray(positions, dtype=np.float64)
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        face = np.zeros(len(points), np.int64)
        weights = np.zeros((len(points), 3), np.float64)
        distance = np.zeros(len(points), np.float64)
        _closest(
            self._api.point_query,
            self._scene,
            _nearest_face_callback().address,
            points,
            self._offset,
            positions,
            faces,
            _slop(self._vertices),
            face,
            weights,
            distance,
        )
        return face, weights, distance


def _rays(origins: ArrayLike, directions: ArrayLike) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """(R, 3) float32 origins and directions, C-contiguous: one direction for all, or one a ray."""
    o = np.ascontiguousarray(origins, dtype=np.float32)
    d = np.ascontiguousarray(directions, dtype=np.float32)
    if d.shape[0] not in (1, o.shape[0]):
        raise ValueError(f"{d.shape[0]} directions for {o.shape[0]} rays")
    return o, d


def intersect_call() -> Any:
    """The ray query numba loops are given (`EmbreeScene.kernel`), without a scene."""
    return _api().intersect


def occluded_call() -> Any:
    """The occlusion packet query numba loops are given (`EmbreeScene.occlusion_kernel`), without a scene."""
    return _api().occluded


def packet_call() -> Any:
    """The packet query numba loops are given (`EmbreeScene.packet_kernel`), without a scene."""
    return _api().intersect16


def _slop(vertices: NDArray[np.float32]) -> float:
    """How far Embree's float32 bounds may lie inside the float64 faces: a few float32 steps
    of the scene's largest coordinate."""
    return 4.0 * float(np.spacing(np.float32(np.abs(vertices).max(initial=1.0))))


@numba.extending.intrinsic
def _pointer(typingctx: Any, address: Any) -> Any:
    """An integer address as a void pointer, for numba.carray."""
    from numba.core import cgutils

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.inttoptr(args[0], cgutils.voidptr_t)

    return numba.types.voidptr(address), codegen


# The point query's user data, as float64 words: the query point (0-2), the best squared
# distance so far (3), its face (4) and weights (5-7), the slop (8), then the addresses of
# the positions (9) and the faces (10), and the vertex count (11).
_USER_WORDS = 12


def _nearest_face(arguments: Any) -> bool:
    """Embree's point query callback, for each face whose bounds reach the query sphere:
    measures the face in float64 and shrinks the sphere to the best distance so far."""
    words = numba.carray(arguments, 5, dtype=np.uint64)  # query*, userPtr, primID | geomID, ...
    query = numba.carray(_pointer(words[0]), 5, dtype=np.float32)  # x, y, z, time, radius
    user = numba.carray(_pointer(words[1]), _USER_WORDS, dtype=np.float64)
    face = np.int64(words[2] & np.uint64(0xFFFFFFFF))
    count = np.int64(user[11])
    positions = numba.carray(_pointer(np.uint64(user[9])), (count, 3), dtype=np.float64)
    faces = numba.carray(_pointer(np.uint64(user[10])), (face + 1, 3), dtype=np.int64)
    a, b, c = faces[face, 0], faces[face, 1], faces[face, 2]
    px, py, pz = user[0], user[1], user[2]
    w0, w1, w2 = closest_on_corners(
        px, py, pz,
        positions[a, 0], positions[a, 1], positions[a, 2],
        positions[b, 0], positions[b, 1], positions[b, 2],
        positions[c, 0], positions[c, 1], positions[c, 2],
    )  # fmt: skip
    qx = w0 * positions[a, 0] + w1 * positions[b, 0] + w2 * positions[c, 0]
    qy = w0 * positions[a, 1] + w1 * positions[b, 1] + w2 * positions[c, 1]
    qz = w0 * positions[a, 2] + w1 * positions[b, 2] + w2 * positions[c, 2]
    d2 = (qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2
    if d2 < user[3] or (d2 == user[3] and face < user[4]):
        user[3], user[4], user[5], user[6], user[7] = d2, face, w0, w1, w2
        query[4] = np.float32(math.sqrt(d2) + user[8])
        return True
    return False


@functools.cache
def _nearest_face_callback() -> Any:
    """`_nearest_face` compiled as a C callback on first use, and kept (its address must stay
    valid): a cfunc is made as its module is imported, which was 60 ms of every bake's start-up
    (from numba's cache), where most bakes never ask for a nearest point."""
    return numba.cfunc(numba.types.boolean(numba.types.voidptr), nopython=True, cache=True)(_nearest_face)


@numba.njit(nogil=True, cache=True)
def _closest(
    call: Any,
    scene: int,
    callback: int,
    points: NDArray[np.float64],
    offset: NDArray[np.float64],
    positions: NDArray[np.float64],
    faces: NDArray[np.int64],
    slop: float,
    face: NDArray[np.int64],
    weights: NDArray[np.float64],
    distance: NDArray[np.float64],
) -> None:
    # RTCPointQuery (x, y, z, time, radius) and RTCPointQueryContext (two 4x4 matrices, the
    # instance ids, the stack size: 36 words covers builds with and without instance arrays),
    # both 16-byte aligned.
    block = np.zeros(8 + 36 + 8, np.float32)
    skip = ((16 - block.ctypes.data % 16) % 16) // 4
    query = block[skip : skip + 8]
    context = block[skip + 8 : skip + 44]
    context.view(np.uint32)[32] = _INVALID  # instID[0]; the stack size after it stays 0
    user = np.zeros(_USER_WORDS, np.float64)
    user[8], user[9], user[10], user[11] = slop, positions.ctypes.data, faces.ctypes.data, positions.shape[0]
    for i in range(points.shape[0]):
        user[0], user[1], user[2] = points[i, 0], points[i, 1], points[i, 2]
        user[3], user[4] = np.inf, -1.0
        query[0] = np.float32(points[i, 0] - offset[0])
        query[1] = np.float32(points[i, 1] - offset[1])
        query[2] = np.float32(points[i, 2] - offset[2])
        query[3], query[4] = 0.0, np.inf
        call(scene, query.ctypes.data, context.ctypes.data, callback, user.ctypes.data)
        face[i] = np.int64(user[4])
        weights[i, 0], weights[i, 1], weights[i, 2] = user[5], user[6], user[7]
        distance[i] = math.sqrt(user[3])


@numba.njit(nogil=True, cache=True)
def ray_words() -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
    """A 16-byte aligned RTCRayHit, as float32 words and the same words as uint32."""
    buffer = np.zeros(_WORDS + 4, np.float32)
    skip = ((16 - buffer.ctypes.data % 16) % 16) // 4
    words = buffer[skip : skip + _WORDS]
    return words, words.view(np.uint32)


@numba.njit(nogil=True, cache=True, inline="always")
def intersect_one(
    call: Any,
    scene: int,
    f: NDArray[np.float32],
    w: NDArray[np.uint32],
    o: tuple[float, float, float],
    d: tuple[float, float, float],
    far: float,
) -> tuple[Any, ...]:
    """One ray, for numba loops that trace as they go (`EmbreeScene.kernel`; `f` and `w` from
    `ray_words()`): primID (-1 at a miss), tfar, u, v and Ng (float32), as `run` answers them."""
    f[0], f[1], f[2], f[3] = o[0], o[1], o[2], 0.0
    f[4], f[5], f[6], f[7] = d[0], d[1], d[2], 0.0
    f[8] = far
    w[9], w[10], w[11] = _INVALID, 0, 0
    w[17], w[18], w[19] = _INVALID, _INVALID, _INVALID
    call(scene, f.ctypes.data, 0)
    if w[18] == _INVALID:
        return -1, f[8], np.float32(0.0), np.float32(0.0), np.float32(0.0), np.float32(0.0), np.float32(0.0)
    return np.int32(w[17]), f[8], f[15], f[16], f[12], f[13], f[14]


# RTCRayHit16 as float32 words, structure of arrays, PACKET words each: RTCRay16 (org xyz 0-2,
# tnear 3, dir xyz 4-6, time 7, tfar 8, mask 9, id 10, flags 11), then RTCHit16 (Ng xyz 12-14,
# u 15, v 16, primID 17, geomID 18, instID 19, and instPrimID 20 in builds with instance
# arrays); 64-byte aligned.
_PACKET_FIELDS = 21


@numba.njit(nogil=True, cache=True)
def packet_words() -> tuple[NDArray[np.float32], NDArray[np.uint32], NDArray[np.int32]]:
    """A 64-byte aligned RTCRayHit16, as float32 words and the same words as uint32, and an
    aligned valid mask of PACKET lanes (-1 live, 0 not), for `intersect_packet`."""
    buffer = np.zeros(_PACKET_FIELDS * PACKET + 16, np.float32)
    skip = ((64 - buffer.ctypes.data % 64) % 64) // 4
    words = buffer[skip : skip + _PACKET_FIELDS * PACKET]
    live = np.zeros(2 * PACKET, np.int32)
    shift = ((64 - live.ctypes.data % 64) % 64) // 4
    return words, words.view(np.uint32), live[shift : shift + PACKET]


@numba.njit(nogil=True, cache=True, inline="always")
def set_packet_ray(
    f: NDArray[np.float32],
    w: NDArray[np.uint32],
    k: int,
    o: tuple[float, float, float],
    d: tuple[float, float, float],
    far: float,
) -> None:
    """Lane `k` of the packet (`packet_words`): the ray from `o` along `d` to `far`, no hit yet."""
    f[k], f[PACKET + k], f[2 * PACKET + k], f[3 * PACKET + k] = o[0], o[1], o[2], 0.0
    f[4 * PACKET + k], f[5 * PACKET + k], f[6 * PACKET + k], f[7 * PACKET + k] = d[0], d[1], d[2], 0.0
    f[8 * PACKET + k] = far
    w[9 * PACKET + k], w[10 * PACKET + k], w[11 * PACKET + k] = _INVALID, 0, 0
    w[17 * PACKET + k], w[18 * PACKET + k], w[19 * PACKET + k] = _INVALID, _INVALID, _INVALID


@numba.njit(nogil=True, cache=True, inline="always")
def intersect_packet(call: Any, scene: int, f: NDArray[np.float32], valid: NDArray[np.int32]) -> None:
    """rtcIntersect16 on the packet's live lanes (`packet_kernel`); lane k's primID is then
    packet_hit(f, w, k)."""
    call(valid.ctypes.data, scene, f.ctypes.data, 0)


@numba.njit(nogil=True, cache=True, inline="always")
def packet_hit(f: NDArray[np.float32], w: NDArray[np.uint32], k: int) -> tuple[Any, ...]:
    """Lane k's answer after `intersect_packet`, as `intersect_one` gives it: primID (-1 at a
    miss), tfar, u, v and Ng (float32)."""
    if w[18 * PACKET + k] == _INVALID:
        zero = np.float32(0.0)
        return -1, f[8 * PACKET + k], zero, zero, zero, zero, zero
    return (
        np.int32(w[17 * PACKET + k]),
        f[8 * PACKET + k],
        f[15 * PACKET + k],
        f[16 * PACKET + k],
        f[12 * PACKET + k],
        f[13 * PACKET + k],
        f[14 * PACKET + k],
    )


@numba.njit(nogil=True, cache=True, inline="always")
def packet_blocked(f: NDArray[np.float32], k: int) -> bool:
    """Whether lane k's ray met something, after rtcOccluded16 on the packet (`packet_words`):
    Embree marks an occluded ray by setting its tfar to -inf."""
    return f[8 * PACKET + k] < 0.0


@numba.njit(nogil=True, cache=True)
def _intersect(
    call: Any,
    scene: int,
    o: NDArray[np.float32],
    d: NDArray[np.float32],
    tfar: NDArray[np.float32],
    prim: NDArray[np.int32],
    geom: NDArray[np.int32],
    u: NDArray[np.float32],
    v: NDArray[np.float32],
    ng: NDArray[np.float32],
) -> None:
    f, w = ray_words()
    one_direction = d.shape[0] == 1
    for i in range(o.shape[0]):
        j = 0 if one_direction else i
        hit, tfar[i], u[i], v[i], ng[i, 0], ng[i, 1], ng[i, 2] = intersect_one(
            call, scene, f, w, (o[i, 0], o[i, 1], o[i, 2]), (d[j, 0], d[j, 1], d[j, 2]), tfar[i]
        )
        prim[i] = hit
        geom[i] = 0 if hit >= 0 else -1  # the scene's one geometry is geomID 0


@numba.njit(nogil=True, cache=True)
def _occluded(
    call: Any,
    scene: int,
    o: NDArray[np.float32],
    d: NDArray[np.float32],
    tfar: NDArray[np.float32],
    blocked: NDArray[np.int32],
) -> None:
    """rtcOccluded16 on each PACKET consecutive rays (the last packet masked where it runs
    short); one direction or one limit (`d` or `tfar` of one row) serves every ray. The AO
    kinds lay out each hit's rays together, from one origin: a packet of them traverses the BVH
    far more cheaply than its rays one by one (16 AO rays of a 300k-face torus: 13.6 M rays/s
    against 7.4 M/s with rtcOccluded1, 11.0 M/s in packets of 8, on 2 cores with AVX-512; the
    same answers ray for ray)."""
    f, w, valid = packet_words()  # an RTCRayHit16 buffer: its RTCRay16 part is the packet
    one_direction, one_limit = d.shape[0] == 1, tfar.shape[0] == 1
    for start in range(0, o.shape[0], PACKET):
        count = min(PACKET, o.shape[0] - start)
        for k in range(PACKET):
            valid[k] = -1 if k < count else 0
            i = start + k if k < count else start
            j = 0 if one_direction else i
            limit = tfar[0] if one_limit else tfar[i]
            set_packet_ray(f, w, k, (o[i, 0], o[i, 1], o[i, 2]), (d[j, 0], d[j, 1], d[j, 2]), limit)
        call(valid.ctypes.data, scene, f.ctypes.data, 0)
        for k in range(count):
            blocked[start + k] = 0 if packet_blocked(f, k) else -1
