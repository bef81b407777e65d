"""The Mesh dataclass, its validation and its smooth normals.

A Mesh is plain arrays: positions (V, 3) float64, faces (F, 3) int64, and
optional per-vertex uvs (V, 2) and normals (V, 3). Vertices may be split at UV
seams (one vertex per position and UV pair, as OBJ loaders and xatlas give);
smooth normals are therefore computed on vertices welded by position, so they
do not crack at seams (Blender's smooth vertex normals: each face normal
weighted by its corner angle, Thürmer and Wüthrich 1998).
"""

import math
import weakref
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.errors import MeshError, UVError
from bake.material import Material

__all__ = [
    "Mesh",
    "Cleaning",
    "validate",
    "bounds",
    "face_cross",
    "clean",
    "weld_by_position",
    "first_equal",
    "smooth_normals",
    "face_normals",
    "with_smooth_normals",
    "diagonal",
    "surface_samples",
    "Topology",
    "topology",
    "edge_uses",
    "welded",
    "bodies",
    "components",
]


@dataclass(frozen=True, slots=True)
class Mesh:
    positions: NDArray[np.float64]  # (V, 3)
    faces: NDArray[np.int64]  # (F, 3) counter-clockwise seen from outside
    uvs: NDArray[np.float64] | None = None  # (V, 2) v = 1 is the top image row
    normals: NDArray[np.float64] | None = None  # (V, 3) unit, smooth
    colors: NDArray[np.float64] | None = None  # (V, 4) RGBA in linear light, [0, 1] (files' sRGB decoded)
    # (V, 4) the file's own tangents (glTF TANGENT: unit xyz, w = bitangent sign, B = w N x T),
    # for its normal maps; None: MikkTSpace, as glTF says for a mesh without them.
    tangents: NDArray[np.float64] | None = None
    face_material: NDArray[np.int64] | None = None  # (F,) index into `materials`, -1 for none
    materials: tuple[Material, ...] = ()

    @property
    def face_count(self) -> int:
        return int(self.faces.shape[0])

    @property
    def vertex_count(self) -> int:
        return int(self.positions.shape[0])


@dataclass(frozen=True, slots=True)
class Cleaning:
    """What `clean` dropped (and what the reader merged or ignored, in `notes`)."""

    degenerate_faces: int  # a repeated vertex, or zero area
    duplicate_faces: int  # same three positions as an earlier face, either winding
    unreferenced_vertices: int
    notes: tuple[str, ...] = ()  # one line each, naming the file: "3 objects ... are merged into one mesh"


@numba.njit(nogil=True, cache=True)
def first_equal(bits: NDArray[np.uint64]) -> NDArray[np.int64]:
    """(N,) index of the first row equal to each row of an (N, 3) array, by open-addressing hash."""
    n = bits.shape[0]
    size = 1
    while size < 2 * n:
        size *= 2
    mask = np.uint64(size - 1)
    table = np.full(size, -1, np.int64)
    first = np.zeros(n, np.int64)
    for i in range(n):
        a, b, c = bits[i, 0], bits[i, 1], bits[i, 2]
        h = a * np.uint64(0x9E3779B97F4A7C15)
        h = (h ^ (h >> np.uint64(29)) ^ b) * np.uint64(0xBF58476D1CE4E5B9)
        h = (h ^ (h >> np.uint64(32)) ^ c) * np.uint64(0x94D049BB133111EB)
        slot = (h ^ (h >> np.uint64(31))) & mask
        while True:
            j = table[slot]
            if j < 0:
                table[slot] = i
                first[i] = i
                break
            if bits[j, 0] == a and bits[j, 1] == b and bits[j, 2] == c:
                first[i] = j
                break
            slot = (slot + np.uint64(1)) & mask
    return first


@numba.njit(nogil=True, cache=True)
def _angle_weighted_sums(
    positions: NDArray[np.float64], faces: NDArray[np.int64], welded: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per welded vertex: sum of unit face normals times corner angle, and of raw face normals."""
    v = positions.shape[0]
    weighted = np.zeros((v, 3), np.float64)
    raw = np.zeros((v, 3), np.float64)
    q = np.zeros((3, 3), np.float64)
    for f in range(faces.shape[0]):
        for c in range(3):
            for k in range(3):
                q[c, k] = positions[faces[f, c], k]
        e1x, e1y, e1z = q[1, 0] - q[0, 0], q[1, 1] - q[0, 1], q[1, 2] - q[0, 2]
        e2x, e2y, e2z = q[2, 0] - q[0, 0], q[2, 1] - q[0, 1], q[2, 2] - q[0, 2]
        nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        for c in range(3):
            c1, c2 = (c + 1) % 3, (c + 2) % 3
            ax, ay, az = q[c1, 0] - q[c, 0], q[c1, 1] - q[c, 1], q[c1, 2] - q[c, 2]
            bx, by, bz = q[c2, 0] - q[c, 0], q[c2, 1] - q[c, 1], q[c2, 2] - q[c, 2]
            xx, xy, xz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
            angle = math.atan2(math.sqrt(xx * xx + xy * xy + xz * xz), ax * bx + ay * by + az * bz)
            w = welded[faces[f, c]]
            raw[w, 0] += nx
            raw[w, 1] += ny
            raw[w, 2] += nz
            if length > 0.0:
                scale = angle / length
                weighted[w, 0] += nx * scale
                weighted[w, 1] += ny * scale
                weighted[w, 2] += nz * scale
    return weighted, raw


# Embree intersects in float32 (largest 3.4e38) and forms products of three coordinates
# (a triangle's plane offset, dot(v0, cross(e1, e2))): 1e12 leaves a factor of 300 to spare.
MAX_COORDINATE = 1e12
# The same products underflow float32 (smallest normal 1.2e-38) for a mesh narrower than this.
MIN_EXTENT = 1e-12


@numba.njit(nogil=True, cache=True)
def _sound(positions: NDArray[np.float64], faces: NDArray[np.int64], limit: float) -> bool:
    """Every coordinate finite and within ±limit, every index a vertex."""
    for v in range(positions.shape[0]):
        for k in range(3):
            x = positions[v, k]
            if not (-limit <= x <= limit):  # NaN fails too
                return False
    count = positions.shape[0]
    for f in range(faces.shape[0]):
        for k in range(3):
            if not 0 <= faces[f, k] < count:
                return False
    return True


@numba.njit(nogil=True, cache=True)
def _finite_rows(values: NDArray[np.float64], referenced: NDArray[np.bool_]) -> tuple[bool, float]:
    """Whether the rows of `values` faces use are finite, and their largest magnitude: one
    pass, where masking out the rows copied them (80 MB of UVs for a 10M-face scan)."""
    largest = 0.0
    for v in range(values.shape[0]):
        if referenced[v]:
            for k in range(values.shape[1]):
                x = values[v, k]
                if not np.isfinite(x):
                    return False, np.inf
                largest = max(largest, abs(x))
    return True, largest


@numba.njit(nogil=True, cache=True, error_model="numpy")  # an unused vertex's zero normal: NaN, not an error
def _unit_rows(normals: NDArray[np.float64], referenced: NDArray[np.bool_]) -> tuple[NDArray[np.float64], bool]:
    """Each row over its length, as `normals / np.linalg.norm(normals, axis=1)[:, None]` rounds
    it, and whether all are usable (every length finite, and not 0 on a vertex faces use): one
    pass and one array, where numpy's made three temporaries (280 MB for 10M vertices)."""
    out = np.empty_like(normals)
    for v in range(normals.shape[0]):
        x, y, z = normals[v, 0], normals[v, 1], normals[v, 2]
        length = np.sqrt(x * x + y * y + z * z)
        if not np.isfinite(length) or (referenced[v] and length < 1e-12):
            return out, False
        out[v, 0], out[v, 1], out[v, 2] = x / length, y / length, z / length
    return out, True


def _vertices_do(count: int, verb: str) -> str:
    """ "1 vertex has", "3 vertices have": `verb` in its plural form ("have", "lie")."""
    if count == 1:
        return f"1 vertex {'has' if verb == 'have' else verb + 's'}"
    return f"{count:,} vertices {verb}"


def validate(mesh: Mesh, name: str) -> Mesh:
    """Check shapes, finiteness and index range; return the mesh with canonical dtypes.

    Raises `MeshError` (or `UVError` for texture coordinates) naming `name`.
    """
    positions = np.asarray(mesh.positions)
    faces = np.asarray(mesh.faces)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise MeshError(f"{name}: positions must be (V, 3), found shape {positions.shape}")
    if faces.size == 0:
        raise MeshError(f"{name}: the mesh has no faces")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"{name}: faces must be triangles (F, 3), found shape {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise MeshError(f"{name}: face indices must be integers, found {faces.dtype}")
    positions = positions.astype(np.float64, copy=False)
    faces = faces.astype(np.int64, copy=False)
    # One pass says whether a check below can fail (20M faces: 0.2 s where the checks took 2 s).
    sound = _sound(np.ascontiguousarray(positions), np.ascontiguousarray(faces), MAX_COORDINATE)
    bad = np.zeros(len(positions), bool) if sound else ~np.isfinite(positions).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise MeshError(
            f"{name}: {_vertices_do(int(bad.sum()), 'have')} non-finite coordinates "
            f"(first: vertex {first}, counted from 0, at {positions[first].tolist()})"
        )
    large = np.zeros(len(positions), bool) if sound else np.abs(positions).max(axis=1) > MAX_COORDINATE
    if large.any():
        first = int(np.flatnonzero(large)[0])
        raise MeshError(
            f"{name}: {_vertices_do(int(large.sum()), 'lie')} beyond ±{MAX_COORDINATE:.0e} (first: vertex {first}, "
            "counted from 0, at "
            f"{positions[first].tolist()}); ray tracing works in 32-bit floats, whose products of such "
            "coordinates overflow: scale the mesh down"
        )
    lo, hi = bounds(positions) if positions.size else (np.zeros(3), np.zeros(3))
    extent = float((hi - lo).max())
    if 0 < extent < MIN_EXTENT:
        raise MeshError(
            f"{name}: the mesh spans only {extent:.3g}; below {MIN_EXTENT:.0e} the ray tracer's 32-bit float "
            "products of its coordinates underflow: scale the mesh up"
        )
    out_of_range = np.zeros((1, 3), bool) if sound else (faces < 0) | (faces >= positions.shape[0])
    if out_of_range.any():
        f, c = (int(i[0]) for i in np.nonzero(out_of_range))
        raise MeshError(
            f"{name}: face {f} uses vertex {int(faces[f, c])}, but the mesh has {positions.shape[0]} vertices"
        )
    # The vertices faces use, for the per-vertex checks below: a mask, where np.unique(faces)
    # took 6.5 s of a 10M-face OBJ's 10.8 s load (numpy's hashed unique, on 2 cores here).
    referenced = np.zeros(0, bool)
    if mesh.uvs is not None or mesh.normals is not None or mesh.colors is not None or mesh.tangents is not None:
        referenced = np.zeros(len(positions), bool)
        referenced[faces.reshape(-1)] = True
    uvs = mesh.uvs
    if uvs is not None:
        uvs = np.asarray(uvs, dtype=np.float64)
        if uvs.shape != (positions.shape[0], 2):
            raise UVError(f"{name}: uvs must be (V, 2) = {(positions.shape[0], 2)}, found {uvs.shape}")
        finite, largest = _finite_rows(np.ascontiguousarray(uvs), referenced)
        if not finite:
            raise UVError(f"{name}: some texture coordinates are not finite")
        if largest > MAX_COORDINATE:
            raise UVError(
                f"{name}: texture coordinates reach {largest:.3g}; beyond ±{MAX_COORDINATE:.0e} "
                "they overflow the 32-bit floats of the tangent frames"
            )
    normals = mesh.normals
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        unit, usable = (
            _unit_rows(np.ascontiguousarray(normals), referenced) if normals.shape == positions.shape else (None, False)
        )
        # Unusable file normals are recomputed rather than trusted.
        normals = unit if usable else None
        del unit
    colors = mesh.colors
    if colors is not None:
        colors = np.asarray(colors, dtype=np.float64)
        if colors.shape != (positions.shape[0], 4):
            raise MeshError(f"{name}: vertex colours must be (V, 4) RGBA, found {colors.shape}")
        if not _finite_rows(np.ascontiguousarray(colors), referenced)[0]:
            raise MeshError(f"{name}: some vertex colours are not finite")
        if not (colors.min() >= 0.0 and colors.max() <= 1.0):  # a copy only where one is out of range
            colors = np.clip(colors, 0.0, 1.0)
    tangents = mesh.tangents
    if tangents is not None:
        tangents = np.asarray(tangents, dtype=np.float64)
        usable = tangents.shape == (positions.shape[0], 4) and normals is not None
        if not usable or not _finite_rows(np.ascontiguousarray(tangents), referenced)[0]:
            tangents = None  # unusable file tangents: MikkTSpace instead, as for a file without them
    face_material = mesh.face_material
    if face_material is not None:
        face_material = np.asarray(face_material, dtype=np.int64)
        if face_material.shape != (faces.shape[0],) or (
            face_material.size and (face_material.min() < -1 or face_material.max() >= len(mesh.materials))
        ):
            raise MeshError(f"{name}: face materials do not match the faces and the {len(mesh.materials)} materials")
    return Mesh(
        positions=positions,
        faces=faces,
        uvs=uvs,
        normals=normals,
        colors=colors,
        tangents=tangents,
        face_material=face_material,
        materials=mesh.materials,
    )


@numba.njit(nogil=True, cache=True, inline="always")
def face_cross(positions: NDArray[np.float64], a: int, b: int, c: int) -> tuple[float, float, float]:
    """(p_b - p_a) x (p_c - p_a) of the face (a, b, c), as scalars for numba loops: its normal
    times twice its area. Inlined, so no arrays are made per face (two small edge arrays per
    hit were a fifth of the AO rays' loop)."""
    e1x, e1y, e1z = (
        positions[b, 0] - positions[a, 0],
        positions[b, 1] - positions[a, 1],
        positions[b, 2] - positions[a, 2],
    )
    e2x, e2y, e2z = (
        positions[c, 0] - positions[a, 0],
        positions[c, 1] - positions[a, 1],
        positions[c, 2] - positions[a, 2],
    )
    return e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x


def bounds(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The least and the greatest coordinates of (N, 3) `points`, each (3,), a column at a time:
    numpy reduces an (N, 3) array along its first axis ten times slower than its three columns
    (5M vertices: 0.10 s against 0.01 s per reduction here; the 10M-face bake made 1.7 s of them)."""
    return np.array([column.min() for column in points.T]), np.array([column.max() for column in points.T])


def diagonal(mesh: Mesh) -> float:
    """Length of the bounding box's diagonal, object units."""
    lo, hi = bounds(mesh.positions)
    return float(np.linalg.norm(hi - lo))


def surface_samples(mesh: Mesh, count: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """(count, 3) points spread uniformly over the surface (area-weighted faces, uniform inside).

    The faces are drawn as `rng.choice(F, count, p=area / area.sum())` draws them (the same
    stream, the same faces), from areas computed in one pass: numpy's face normals of 10M faces
    made 1.4 GB of temporaries and took 3.6 s, this 0.2 s."""
    area = _double_areas(np.ascontiguousarray(mesh.positions, np.float64), np.ascontiguousarray(mesh.faces, np.int64))
    if not (np.isfinite(area).all() and area.sum() > 0):
        raise ValueError("surface_samples: the faces have no area")
    cdf = np.cumsum(area / area.sum())
    cdf /= cdf[-1]
    face = np.asarray(cdf.searchsorted(rng.random(count), side="right"), np.int64)
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    return np.asarray((mesh.positions[mesh.faces[face]] * w[:, :, None]).sum(axis=1))


@numba.njit(nogil=True, cache=True)
def _double_area(positions: NDArray[np.float64], i: int, j: int, k: int) -> float:
    """Twice the area of triangle (i, j, k): the length of its `face_normals` row, the same bits."""
    ux, uy, uz = positions[j, 0] - positions[i, 0], positions[j, 1] - positions[i, 1], positions[j, 2] - positions[i, 2]
    vx, vy, vz = positions[k, 0] - positions[i, 0], positions[k, 1] - positions[i, 1], positions[k, 2] - positions[i, 2]
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    return math.sqrt(nx * nx + ny * ny + nz * nz)


@numba.njit(nogil=True, cache=True)
def _double_areas(positions: NDArray[np.float64], faces: NDArray[np.int64]) -> NDArray[np.float64]:
    """(F,) twice each face's area: the length of `face_normals`, without its temporaries."""
    out = np.zeros(faces.shape[0], np.float64)
    for f in range(faces.shape[0]):
        out[f] = _double_area(positions, faces[f, 0], faces[f, 1], faces[f, 2])
    return out


def face_normals(positions: NDArray[np.float64], faces: NDArray[np.int64]) -> NDArray[np.float64]:
    """(F, 3) unnormalised face normals: the cross product of two edges, twice the area."""
    p = positions[faces]
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def clean(mesh: Mesh) -> tuple[Mesh, Cleaning]:
    """Drop degenerate faces, duplicate faces and unreferenced vertices; keep the order of the rest.

    A face is degenerate when it repeats a vertex (after welding by position) or its area is
    zero; it is a duplicate when an earlier face has the same three positions in either winding
    (fast-simplification leaves such back-to-back pairs).
    """
    faces = np.ascontiguousarray(mesh.faces, np.int64)
    welded = weld_by_position(mesh.positions)
    degenerate, keys = _face_keys(np.ascontiguousarray(mesh.positions, np.float64), faces, welded)
    is_first = _first_of_keys(keys, mesh.vertex_count)
    del keys
    # A duplicate of a degenerate face is counted as degenerate only.
    duplicate = ~is_first & ~degenerate
    keep = ~degenerate & ~duplicate
    if keep.all() and _uses_every_vertex(faces, mesh.vertex_count):
        # Nothing to drop (a well-made file): the mesh as it is, no copies of its arrays.
        return replace(mesh, faces=faces), Cleaning(degenerate_faces=0, duplicate_faces=0, unreferenced_vertices=0)
    faces = mesh.faces[keep]
    used = np.zeros(mesh.vertex_count, dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    out = Mesh(
        positions=mesh.positions[used],
        faces=remap[faces],
        uvs=None if mesh.uvs is None else mesh.uvs[used],
        normals=None if mesh.normals is None else mesh.normals[used],
        colors=None if mesh.colors is None else mesh.colors[used],
        tangents=None if mesh.tangents is None else mesh.tangents[used],
        face_material=None if mesh.face_material is None else mesh.face_material[keep],
        materials=mesh.materials,
    )
    return out, Cleaning(
        degenerate_faces=int(degenerate.sum()),
        duplicate_faces=int(duplicate.sum()),
        unreferenced_vertices=int((~used).sum()),
    )


@numba.njit(nogil=True, cache=True)
def _face_keys(
    positions: NDArray[np.float64], faces: NDArray[np.int64], welded: NDArray[np.int64]
) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """(F,) whether each face repeats a welded vertex or has no area, and (F, 3) its welded
    vertices sorted (equal for faces on the same three positions, either winding); one pass,
    where numpy's took 1.7 s and four 240 MB temporaries for 10M faces."""
    n = faces.shape[0]
    degenerate = np.zeros(n, np.bool_)
    keys = np.zeros((n, 3), np.int64)
    for f in range(n):
        a, b, c = welded[faces[f, 0]], welded[faces[f, 1]], welded[faces[f, 2]]
        area2 = _double_area(positions, faces[f, 0], faces[f, 1], faces[f, 2])
        degenerate[f] = a == b or b == c or a == c or area2 == 0.0
        if a > b:
            a, b = b, a
        if b > c:
            b, c = c, b
        if a > b:
            a, b = b, a
        keys[f, 0], keys[f, 1], keys[f, 2] = a, b, c
    return degenerate, keys


@numba.njit(nogil=True, cache=True)
def _first_of_keys(keys: NDArray[np.int64], count: int) -> NDArray[np.bool_]:
    """(F,) whether each row of sorted vertex triples is the first of its equal rows: rows
    bucketed by their lowest vertex and compared within each bucket, a few rows each (the
    hash of every row, `first_equal`, took 1.5 s at 20M faces, its table out of cache)."""
    n = keys.shape[0]
    start = np.zeros(count + 1, np.int64)
    for f in range(n):
        start[keys[f, 0] + 1] += 1
    for v in range(count):
        start[v + 1] += start[v]
    fill = start[:-1].copy()
    rows = np.zeros(n, np.int64)  # in each bucket in face order
    for f in range(n):
        rows[fill[keys[f, 0]]] = f
        fill[keys[f, 0]] += 1
    first = np.ones(n, np.bool_)
    for v in range(count):
        s, e = start[v], start[v + 1]
        if e - s <= BUCKET_SCAN:
            for i in range(s + 1, e):
                a = rows[i]
                for j in range(s, i):
                    b = rows[j]
                    if keys[a, 1] == keys[b, 1] and keys[a, 2] == keys[b, 2]:
                        first[a] = False
                        break
            continue
        # Many rows on one vertex (a fan's centre): sorted by their other two, runs compared.
        order = np.argsort(keys[rows[s:e], 1] * count + keys[rows[s:e], 2], kind="mergesort")
        for i in range(1, e - s):
            a, b = rows[s + order[i]], rows[s + order[i - 1]]
            if keys[a, 1] == keys[b, 1] and keys[a, 2] == keys[b, 2]:
                first[a] = False
    return first


@numba.njit(nogil=True, cache=True)
def _uses_every_vertex(faces: NDArray[np.int64], count: int) -> bool:
    used = np.zeros(count, np.bool_)
    for f in range(faces.shape[0]):
        for k in range(3):
            used[faces[f, k]] = True
    for v in range(count):
        if not used[v]:
            return False
    return True


# The last welds, by the positions array they were made of (a weak reference: an array freed
# leaves its entry dead). The stages of one bake weld the dense mesh's positions four times
# (clean, topology, the simplification, the smooth normals): 0.45-1.0 s each at 20M faces.
_WELDS: list[tuple["weakref.ref[NDArray[np.float64]]", NDArray[np.int64]]] = []


def weld_by_position(positions: NDArray[np.float64]) -> NDArray[np.int64]:
    """(V,) index of the first vertex with an equal position, for each vertex (positions finite).

    Read-only: the answer for an array is kept, as Meshes never change their arrays in place."""
    if positions.shape[0] == 0:
        return np.zeros(0, np.int64)
    for ref, first in _WELDS:
        if ref() is positions:
            return first
    # Adding 0.0 turns -0.0 into 0.0, so equal coordinates have equal bits; hashing the bits
    # is about 8 times faster than a lexicographic sort.
    canonical = np.ascontiguousarray(positions, dtype=np.float64) + 0.0
    first = first_equal(canonical.view(np.uint64))
    first.flags.writeable = False
    if isinstance(positions, np.ndarray):
        _WELDS[:] = [(weakref.ref(positions), first)] + _WELDS[:1]
    return first


def welded(mesh: Mesh) -> tuple[Mesh, NDArray[np.int64]]:
    """The surface with one vertex per distinct position, and (V,) each input vertex's welded one.

    UVs and normals are dropped: a vertex split at a UV or normal seam is one point of the
    surface, and a stage that works on the surface (simplification, topology) must see one.
    Welded vertices keep the order of their first occurrence.
    """
    first = weld_by_position(mesh.positions)
    kept = first == np.arange(len(first))  # each position's first vertex
    if kept.all():  # every position distinct: the surface as it is
        return Mesh(positions=mesh.positions, faces=mesh.faces), first
    # A vertex's first is at or before it and is its own first: numbered in order, they are
    # what np.unique(first, return_inverse=True) gives, in one pass instead of a sort.
    inverse = (np.cumsum(kept) - 1)[first]
    return Mesh(positions=mesh.positions[kept], faces=inverse[mesh.faces]), inverse


@dataclass(frozen=True, slots=True)
class Topology:
    """The shape of a surface as a whole, its vertices welded by position."""

    bodies: int  # connected pieces: faces that share a vertex are one body
    boundary_edges: int  # edges of exactly one face
    nonmanifold_edges: int  # edges of three faces or more


def bodies(mesh: Mesh, *, welded_already: bool = False) -> NDArray[np.int64]:
    """(F,) the body of each face, numbered from 0 in order of each body's lowest welded vertex.

    `welded_already`: `mesh` has one vertex per position (as `welded` gives), so welding again
    can be skipped.
    """
    surface = mesh if welded_already else welded(mesh)[0]
    return _bodies(surface.faces, surface.vertex_count)


def _bodies(f: NDArray[np.int64], count: int) -> NDArray[np.int64]:
    return _union_bodies(np.ascontiguousarray(f, dtype=np.int64), count)


@numba.njit(nogil=True, cache=True)
def _union_bodies(f: NDArray[np.int64], count: int) -> NDArray[np.int64]:
    """Faces' bodies by union-find over their vertices (10M faces: 0.2 s, where scipy's
    connected components over the vertex graph took 1.3 s). Components are numbered in order
    of their lowest vertex, a vertex of no face being one of its own, as scipy numbers them."""
    parent = np.arange(count)
    for i in range(f.shape[0]):
        for k in (1, 2):
            _join(parent, f[i, 0], f[i, k])
    label = _labels(parent)
    out = np.zeros(f.shape[0], np.int64)
    for i in range(f.shape[0]):
        out[i] = label[f[i, 0]]
    return out


def components(count: int, a: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.int64]:
    """(count,) the component of each node of the undirected graph with edges a[i] - b[i],
    numbered in order of each component's lowest node (as scipy's connected components number
    them; a union-find here, so that a bake does not import scipy: 0.17 s of its start)."""
    parent = np.arange(count)
    _join_all(parent, np.ascontiguousarray(a, dtype=np.int64), np.ascontiguousarray(b, dtype=np.int64))
    return _labels(parent)


@numba.njit(nogil=True, cache=True)
def _join_all(parent: NDArray[np.int64], a: NDArray[np.int64], b: NDArray[np.int64]) -> None:
    for i in range(a.shape[0]):
        _join(parent, a[i], b[i])


@numba.njit(nogil=True, cache=True)
def _join(parent: NDArray[np.int64], a: int, b: int) -> None:
    """Union the sets of `a` and `b`, the lower root becoming the root (path halving)."""
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    while parent[b] != b:
        parent[b] = parent[parent[b]]
        b = parent[b]
    if a < b:
        parent[b] = a
    elif b < a:
        parent[a] = b


@numba.njit(nogil=True, cache=True)
def _labels(parent: NDArray[np.int64]) -> NDArray[np.int64]:
    """Each node's set, numbered from 0 in order of the sets' lowest nodes (their roots, as
    `_join` keeps the lower root)."""
    label = np.full(parent.shape[0], -1, np.int64)
    sets = 0
    for v in range(parent.shape[0]):
        root = v
        while parent[root] != root:
            root = parent[root]
        if label[root] < 0:
            label[root] = sets
            sets += 1
        label[v] = label[root]
    return label


def edge_uses(faces: NDArray[np.int64]) -> NDArray[np.int64]:
    """(F, 3) how many faces share each face's edges (v0 v1, v1 v2, v2 v0), by vertex index.

    The edges are bucketed by their lower vertex (a counting sort, two passes over the faces)
    and counted within each bucket, a handful each: 10M faces took 0.4 s, where hashing the
    30M edges took 3.2 s and 1 GB."""
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    count = int(faces.max()) + 1 if faces.size else 0
    return _edge_uses(faces, count)


# Edges of one lower vertex compared pairwise up to this many; sorted beyond.
BUCKET_SCAN = 32


@numba.njit(nogil=True, cache=True)
def _edge_uses(faces: NDArray[np.int64], count: int) -> NDArray[np.int64]:
    n = faces.shape[0]
    start = np.zeros(count + 1, np.int64)
    for f in range(n):
        for k in range(3):
            a, b = faces[f, k], faces[f, (k + 1) % 3]
            start[min(a, b) + 1] += 1
    for v in range(count):
        start[v + 1] += start[v]
    fill = start[:-1].copy()
    other = np.zeros(3 * n, np.int64)  # each edge's higher vertex, bucketed by its lower
    slot = np.zeros(3 * n, np.int64)  # where the edge came from: 3 * face + corner
    for f in range(n):
        for k in range(3):
            a, b = faces[f, k], faces[f, (k + 1) % 3]
            lo = min(a, b)
            other[fill[lo]] = max(a, b)
            slot[fill[lo]] = 3 * f + k
            fill[lo] += 1
    uses = np.zeros(3 * n, np.int64)
    for v in range(count):
        s, e = start[v], start[v + 1]
        if e - s <= BUCKET_SCAN:
            for i in range(s, e):
                same = 0
                for j in range(s, e):
                    if other[j] == other[i]:
                        same += 1
                uses[slot[i]] = same
            continue
        # A vertex of many faces (the centre of a fan): its edges sorted, runs counted.
        order = np.argsort(other[s:e], kind="mergesort") + s
        run = 0
        while run < e - s:
            end = run + 1
            while end < e - s and other[order[end]] == other[order[run]]:
                end += 1
            for i in range(run, end):
                uses[slot[order[i]]] = end - run
            run = end
    return uses.reshape(n, 3)


def topology(mesh: Mesh) -> Topology:
    """Bodies, boundary edges and non-manifold edges of `mesh`, welded by position."""
    surface, _ = welded(mesh)
    uses = edge_uses(surface.faces).ravel()
    # An edge of k faces appears k times among the faces' edges.
    return Topology(
        bodies=int(_bodies(surface.faces, surface.vertex_count).max()) + 1 if surface.face_count else 0,
        boundary_edges=int((uses == 1).sum()),
        nonmanifold_edges=int(round(float((1.0 / uses[uses >= 3]).sum()))),
    )


def smooth_normals(positions: NDArray[np.float64], faces: NDArray[np.int64]) -> NDArray[np.float64]:
    """(V, 3) unit vertex normals, corner-angle weighted, welded across split vertices.

    Vertices with the same position get the same normal. A vertex whose faces cancel
    (or have zero area) falls back to the unweighted sum of its face normals, then +z.
    """
    welded = weld_by_position(positions)
    acc, fallback = _angle_weighted_sums(
        np.ascontiguousarray(positions, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64), welded
    )
    return _unit_normals(acc, fallback, welded)


@numba.njit(nogil=True, cache=True)
def _unit_normals(
    acc: NDArray[np.float64], fallback: NDArray[np.float64], welded: NDArray[np.int64]
) -> NDArray[np.float64]:
    """Each vertex's welded sum, or its fallback where the sum cancels, or +z, made unit: in
    one pass, the same bits as numpy's norms and divisions (10M faces: 0.1 s, not 0.7)."""
    out = np.zeros((welded.shape[0], 3), np.float64)
    for v in range(welded.shape[0]):
        w = welded[v]
        x, y, z = acc[w, 0], acc[w, 1], acc[w, 2]
        if math.sqrt(x * x + y * y + z * z) < 1e-12:
            x, y, z = fallback[w, 0], fallback[w, 1], fallback[w, 2]
        if math.sqrt(x * x + y * y + z * z) < 1e-300:
            x, y, z = 0.0, 0.0, 1.0
        n = math.sqrt(x * x + y * y + z * z)
        out[v, 0], out[v, 1], out[v, 2] = x / n, y / n, z / n
    return out


def with_smooth_normals(mesh: Mesh) -> Mesh:
    """The mesh with `normals` filled in (kept as they are when it already has them)."""
    if mesh.normals is not None:
        return mesh
    # The file's tangents belong to its own normals: without those, MikkTSpace on the new ones.
    return replace(mesh, normals=smooth_normals(mesh.positions, mesh.faces), tangents=None)
