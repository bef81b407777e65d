"""MikkTSpace tangent frames per face corner, as Blender 5.0.1 computes them.

Input is per-corner positions (F, 3, 3), unit normals (F, 3, 3) and UVs (F, 3, 2)
of a triangle mesh, in face corner order; output is a unit tangent (F, 3, 3)
that follows +u and a bitangent sign (F, 3), with
``bitangent = sign * cross(normal, tangent)`` (sign +1 where the face's UVs wind
counter-clockwise). This basis is the one Blender bakes and reads tangent-space
normal maps in, so a map baked with it displays correctly in Blender and in every
engine that uses MikkTSpace.

The steps are Mikkelsen's, in the order and with the tie rules of Blender's C++
rewrite:

1. Weld corners whose position, normal and UV have the same float32 bits.
2. Set aside triangles with two equal positions ("degenerate"); they take part
   in nothing until step 8.
3. Per triangle: the UV-gradient tangent dp/du (times the sign of the signed UV
   area, so it follows +u either way) and its orientation, signed UV area > 0.
   A triangle whose UV area, dp/du or dp/dv is zero (``|x| <= FLT_MIN``) is a
   "group with any" triangle: it adds nothing and never starts a group, but it
   joins the group that reaches it first and takes that group's orientation.
4. Pair each directed edge with the first later unpaired edge that runs the
   other way between the same welded vertices (triangles in order, then edges).
5. Group the corners at each welded vertex that are connected through paired
   edges and share an orientation.
6. Each triangle adds its tangent, projected onto the corner normal's plane and
   normalised, times the corner angle between the projected edges, to its
   corners' groups; the angle uses Blender's approximate acos (``fast_acosf``).
   Each group's sum is normalised (a zero sum stays zero).
7. A corner takes its group's tangent and orientation; a corner with no group
   keeps Blender's default, (1, 0, 0) with sign -1.
8. A corner of a degenerate triangle copies the result of the first good corner
   with the same welded vertex, or keeps the default.

All arithmetic is done in float32 in Blender's operation order, on purpose
rather than by habit: Blender stores and computes in float32, and its zero tests
(UV area, tangent length, a corner angle whose cosine rounds to 1) and its
welding decide in float32. Doing the same makes those decisions, and most
results, bit-identical. Only the outputs are float64.

Sources
-------
- M. S. Mikkelsen, "Simulation of Wrinkled Surfaces Revisited", MSc thesis,
  University of Copenhagen, 2008 (the tangent space and its four grouping rules).
- Blender 5.0, ``intern/mikktspace/mikktspace.hh`` (C++ rewrite of Mikkelsen's
  ``mikktspace.c``) and ``intern/cycles/util/math_fast.h`` (``fast_acosf``); read
  for their rules, not copied.
- ``shared/reference/mikktspace/README.md``: Blender's own tangents for five
  meshes and the degenerate cases, face by face.
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bake._numba import numba
from bake.errors import MeshError, UVError
from bake.mesh import components

__all__ = ["CornerTangents", "mikktspace", "frame_at", "with_unit_tangents"]

# Blender's "not zero" test is |x| > FLT_MIN, the smallest normal float32.
_FLT_MIN = np.float32(np.finfo(np.float32).tiny)
_ONE = np.float32(1.0)


@dataclass(frozen=True, slots=True)
class CornerTangents:
    tangent: NDArray[np.float64]  # (F, 3, 3) unit tangent per corner (follows +u), ⟂ normal
    sign: NDArray[np.float64]  # (F, 3) +1 or -1; bitangent = sign * cross(normal, tangent)


def with_unit_tangents(tangents: CornerTangents, corner_normals: NDArray[np.float64]) -> CornerTangents:
    """`tangents` with each zero tangent (MikkTSpace gives one to a corner it cannot orient: its
    group's sum vanishes, as where a corner's normal lies in its face's plane) replaced by a unit
    vector perpendicular to the corner's normal, the others as they are. glTF wants unit
    tangents, and a bake's frames must be the ones its low.glb ships: both take these."""
    t = tangents.tangent
    bad = ~(np.linalg.norm(t, axis=-1) > 1e-12)
    if not bad.any():
        return tangents
    n = np.asarray(corner_normals, np.float64)[bad]
    axis = np.where(np.abs(n[:, 0:1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    stand_in = np.cross(n, np.cross(axis, n))
    t = t.copy()
    t[bad] = stand_in / np.linalg.norm(stand_in, axis=1, keepdims=True)
    return CornerTangents(t, tangents.sign)


def mikktspace(corner_positions: ArrayLike, corner_normals: ArrayLike, corner_uvs: ArrayLike) -> CornerTangents:
    """MikkTSpace tangent and bitangent sign for every face corner, as Blender 5.0.1 gives them.

    Parameters
    ----------
    corner_positions : (F, 3, 3) float
        Position of each face's three corners, in face corner order.
    corner_normals : (F, 3, 3) float
        Unit normal of each corner, as the renderer shades with it (smooth vertex
        normals, or split normals at hard edges).
    corner_uvs : (F, 3, 2) float
        UV of each corner. Corners are welded inside on bit-equal float32
        (position, normal, UV), so vertices split at UV seams or hard edges are
        handled by the values themselves.

    Returns
    -------
    CornerTangents
        ``tangent`` (F, 3, 3) float64, unit and perpendicular to the corner normal
        (or zero where the corner's group sums to zero), ``sign`` (F, 3) float64.
        Corners MikkTSpace finds no tangent for get (1, 0, 0) with sign -1, as in
        Blender.

    Raises
    ------
    MeshError
        If positions or normals have the wrong shape or are not finite.
    UVError
        If the UVs have the wrong shape or are not finite.
    """
    positions = _corner_array(corner_positions, "corner_positions", 3, MeshError)
    face_count = positions.shape[0]
    normals = _corner_array(corner_normals, "corner_normals", 3, MeshError, face_count)
    uvs = _corner_array(corner_uvs, "corner_uvs", 2, UVError, face_count)

    tangent = np.zeros((face_count * 3, 3), dtype=np.float32)
    tangent[:, 0] = 1.0
    orient = np.zeros(face_count * 3, dtype=bool)
    if face_count == 0:
        return _result(tangent, orient, face_count)

    welded = _weld(positions, normals, uvs)  # (F, 3)

    # Step 2: two equal positions (float ==, so -0.0 equals 0.0, as in Blender).
    p0, p1, p2 = positions[:, 0], positions[:, 1], positions[:, 2]
    degenerate = np.all(p0 == p1, axis=1) | np.all(p0 == p2, axis=1) | np.all(p1 == p2, axis=1)
    good = np.flatnonzero(~degenerate)  # Blender keeps the good triangles in order
    if good.size:
        tri_tangent, tri_orient, group_with_any = _triangle_tangents(positions[good], uvs[good])
        neighbor, neighbor_edge = _pair_edges(welded[good])
        group, group_orient = _build_groups(welded[good], neighbor, neighbor_edge, tri_orient, group_with_any)
        group_tangent = _accumulate(positions[good], normals[good], tri_tangent, group_with_any, group)
        good_corners = (good[:, None] * 3 + np.arange(3)).ravel()
        grouped = group.ravel() >= 0
        tangent[good_corners[grouped]] = group_tangent[group.ravel()[grouped]]
        orient[good_corners[grouped]] = group_orient[group.ravel()[grouped]]

        # Step 8: a degenerate triangle's corner copies the first good corner at
        # its welded vertex (Blender keeps the first one it meets, in order).
        bad = np.flatnonzero(degenerate)
        if bad.size:
            good_weld = welded[good].ravel()
            vertex_ids, first = np.unique(good_weld, return_index=True)
            bad_corners = (bad[:, None] * 3 + np.arange(3)).ravel()
            bad_weld = welded[bad].ravel()
            at = np.minimum(np.searchsorted(vertex_ids, bad_weld), vertex_ids.size - 1)
            found = vertex_ids[at] == bad_weld
            source = good_corners[first[at[found]]]
            tangent[bad_corners[found]] = tangent[source]
            orient[bad_corners[found]] = orient[source]
    return _result(tangent, orient, face_count)


def _corner_array(
    values: ArrayLike,
    name: str,
    width: int,
    error: type[Exception],
    face_count: int | None = None,
) -> NDArray[np.float32]:
    """Validate one (F, 3, width) input and cast it to float32, Blender's storage type."""
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 3 or array.shape[1:] != (3, width):
        raise error(f"{name}: expected shape (F, 3, {width}), got {array.shape}")
    if face_count is not None and array.shape[0] != face_count:
        raise error(f"{name}: expected {face_count} faces (as corner_positions), got {array.shape[0]}")
    with np.errstate(over="ignore"):  # too large for float32 becomes inf, refused below
        single = np.ascontiguousarray(array, dtype=np.float32)
    finite = np.all(np.isfinite(single), axis=(1, 2))
    if not np.all(finite):
        bad = int(np.flatnonzero(~finite)[0])
        raise error(f"{name}: face {bad} has a value that is not a finite float32")
    return single


def _result(tangent: NDArray[np.float32], orient: NDArray[np.bool_], face_count: int) -> CornerTangents:
    return CornerTangents(
        tangent=tangent.astype(np.float64).reshape(face_count, 3, 3),
        sign=np.where(orient, 1.0, -1.0).reshape(face_count, 3),
    )


def _weld(positions: NDArray[np.float32], normals: NDArray[np.float32], uvs: NDArray[np.float32]) -> NDArray[np.int64]:
    """(F, 3) welded vertex id per corner: equal ids for equal float32 bits of all 8 values."""
    bits = np.concatenate([positions.reshape(-1, 3), normals.reshape(-1, 3), uvs.reshape(-1, 2)], axis=1).view(
        np.uint32
    )
    order = np.lexsort(bits.T[::-1])
    sorted_bits = bits[order]
    new_vertex = np.ones(order.size, dtype=bool)
    new_vertex[1:] = np.any(sorted_bits[1:] != sorted_bits[:-1], axis=1)
    welded = np.zeros(order.size, dtype=np.int64)
    welded[order] = np.cumsum(new_vertex) - 1
    return welded.reshape(-1, 3)


def _triangle_tangents(
    positions: NDArray[np.float32], uvs: NDArray[np.float32]
) -> tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.bool_]]:
    """Step 3: per-triangle unit tangent (T, 3), orientation (T,) and group-with-any flag (T,)."""
    t21x = uvs[:, 1, 0] - uvs[:, 0, 0]
    t21y = uvs[:, 1, 1] - uvs[:, 0, 1]
    t31x = uvs[:, 2, 0] - uvs[:, 0, 0]
    t31y = uvs[:, 2, 1] - uvs[:, 0, 1]
    d1 = positions[:, 1] - positions[:, 0]
    d2 = positions[:, 2] - positions[:, 0]

    signed_area_x2 = t21x * t31y - t21y * t31x
    # Mikkelsen 2008, eq. 18 and 19: dp/du and dp/dv, each times twice the UV area.
    v_os = t31y[:, None] * d1 - t21y[:, None] * d2
    v_ot = (-t31x)[:, None] * d1 + t21x[:, None] * d2

    orient = signed_area_x2 > 0
    area_ok = np.abs(signed_area_x2) > _FLT_MIN
    len_os2 = _dot(v_os, v_os)
    len_ot2 = _dot(v_ot, v_ot)
    os_ok = area_ok & (np.abs(len_os2) > _FLT_MIN)

    sign = np.where(orient, _ONE, -_ONE)
    scale = np.zeros_like(len_os2)
    scale[os_ok] = sign[os_ok] / np.sqrt(len_os2[os_ok])
    tangent = np.where(os_ok[:, None], v_os * scale[:, None], np.float32(0.0))
    group_with_any = ~(os_ok & (np.abs(len_ot2) > _FLT_MIN))
    return tangent, orient, group_with_any


def _pair_edges(welded: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Step 4: neighbour triangle (T, 3) across each edge i (corner i to i + 1), -1 if none,
    and the index of the matching edge in that neighbour (T, 3)."""
    tri_count = welded.shape[0]
    start = welded.ravel()
    end = np.roll(welded, -1, axis=1).ravel()
    low, high = np.minimum(start, end), np.maximum(start, end)
    # A stable sort on the undirected edge keeps each edge's entries in (triangle,
    # edge) order, the order Blender scans them in.
    order = np.lexsort((high, low))
    key_low, key_high = low[order], high[order]
    run_start = np.ones(order.size, dtype=bool)
    run_start[1:] = (key_low[1:] != key_low[:-1]) | (key_high[1:] != key_high[:-1])
    starts = np.flatnonzero(run_start)
    lengths = np.diff(np.append(starts, order.size))

    neighbor = np.full(tri_count * 3, -1, dtype=np.int64)
    neighbor_edge = np.full(tri_count * 3, -1, dtype=np.int64)

    # Manifold edges: two entries that run opposite ways pair with each other.
    two = starts[lengths == 2]
    a, b = order[two], order[two + 1]
    opposite = start[a] == end[b]
    a, b = a[opposite], b[opposite]
    neighbor[a], neighbor[b] = b // 3, a // 3
    neighbor_edge[a], neighbor_edge[b] = b % 3, a % 3

    # Edges shared by three or more triangles: each unpaired entry takes the first
    # later unpaired entry that runs the other way.
    for run_begin, run_length in zip(starts[lengths > 2].tolist(), lengths[lengths > 2].tolist(), strict=True):
        entries = order[run_begin : run_begin + run_length].tolist()
        for k, ea in enumerate(entries):
            if neighbor[ea] >= 0:
                continue
            for eb in entries[k + 1 :]:
                if neighbor[eb] < 0 and start[ea] == end[eb] and end[ea] == start[eb]:
                    neighbor[ea], neighbor[eb] = eb // 3, ea // 3
                    neighbor_edge[ea], neighbor_edge[eb] = eb % 3, ea % 3
                    break
    return neighbor.reshape(tri_count, 3), neighbor_edge.reshape(tri_count, 3)


def _build_groups(
    welded: NDArray[np.int64],
    neighbor: NDArray[np.int64],
    neighbor_edge: NDArray[np.int64],
    orient: NDArray[np.bool_],
    group_with_any: NDArray[np.bool_],
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Step 5: group id per corner (T, 3), -1 for a corner no group reached, and
    whether each group id preserves orientation (G,).

    Blender grows each group by a depth-first walk from its first corner, across
    paired edges, around one welded vertex, stopping at triangles of the other
    orientation. Without group-with-any triangles that is exactly the connected
    components of the corner graph whose links join same-orientation corners
    across a paired edge. A group-with-any triangle takes the orientation of the
    first group (in creation order) that reaches any of its corners, which couples
    vertices; only the vertices such triangles touch are replayed in order.
    """
    tri_count = welded.shape[0]
    corner_count = tri_count * 3
    # Each paired edge (t, e) to (u, m) links corner (t, e) with (u, m + 1) and
    # corner (t, e + 1) with (u, m); both pairs lie at one welded vertex.
    edge_tri = np.repeat(np.arange(tri_count), 3)
    edge_index = np.tile(np.arange(3), tri_count)
    other_tri = neighbor.ravel()
    other_edge = neighbor_edge.ravel()
    paired = other_tri >= 0
    t, e, u, m = edge_tri[paired], edge_index[paired], other_tri[paired], other_edge[paired]
    link_a = np.concatenate([t * 3 + e, t * 3 + (e + 1) % 3])
    link_b = np.concatenate([u * 3 + (m + 1) % 3, u * 3 + m])

    link_tri_a, link_tri_b = link_a // 3, link_b // 3
    fixed = ~group_with_any[link_tri_a] & ~group_with_any[link_tri_b] & (orient[link_tri_a] == orient[link_tri_b])
    label = components(corner_count, link_a[fixed], link_b[fixed])
    group = np.where(np.repeat(group_with_any, 3), -1, label)
    group_orient = np.zeros(int(label.max()) + 1, dtype=bool)
    group_orient[label] = np.repeat(orient, 3)  # one orientation per component

    if np.any(group_with_any):
        corner_vertex = welded.ravel()
        replay_vertices = np.unique(welded[group_with_any])
        replay = np.isin(corner_vertex, replay_vertices)
        # Every replayed corner gets a fresh id above the component labels.
        group[replay] = -1
        left = np.full(corner_count, -1, dtype=np.int64)  # across edge i
        right = np.full(corner_count, -1, dtype=np.int64)  # across edge i - 1
        left[t * 3 + e] = u * 3 + (m + 1) % 3
        right[t * 3 + (e + 1) % 3] = u * 3 + m
        replay_orient = _replay_groups(
            np.flatnonzero(replay),
            group,
            left,
            right,
            orient.copy(),
            group_with_any,
            next_id=group_orient.size,
        )
        group_orient = np.concatenate([group_orient, replay_orient])
    return group.reshape(tri_count, 3), group_orient


def _replay_groups(
    corners: NDArray[np.int64],
    group: NDArray[np.int64],
    left: NDArray[np.int64],
    right: NDArray[np.int64],
    orient: NDArray[np.bool_],
    group_with_any: NDArray[np.bool_],
    next_id: int,
) -> NDArray[np.bool_]:
    """Blender's group walk, in its order, over `corners`; fills `group` in place with
    ids from `next_id` up and returns those groups' orientations.

    Within one walk the reached set does not depend on the visiting order (a
    walk stays at one vertex, and a group-with-any triangle changes orientation
    only at its first contact), so a stack replaces the recursion.
    """
    group_list = group.tolist()
    left_list, right_list = left.tolist(), right.tolist()
    orient_list, any_list = orient.tolist(), group_with_any.tolist()
    new_orient: list[bool] = []
    for seed in corners.tolist():
        if any_list[seed // 3] or group_list[seed] >= 0:
            continue
        group_id, group_orient = next_id, orient_list[seed // 3]
        next_id += 1
        new_orient.append(group_orient)
        group_list[seed] = group_id
        stack = [left_list[seed], right_list[seed]]
        while stack:
            corner = stack.pop()
            if corner < 0 or group_list[corner] >= 0:
                continue
            tri = corner // 3
            if any_list[tri] and max(group_list[3 * tri : 3 * tri + 3]) < 0:
                orient_list[tri] = group_orient  # first contact decides
            if orient_list[tri] != group_orient:
                continue
            group_list[corner] = group_id
            stack.extend((left_list[corner], right_list[corner]))
    group[:] = group_list
    return np.array(new_orient, dtype=bool)


def _accumulate(
    positions: NDArray[np.float32],
    normals: NDArray[np.float32],
    tri_tangent: NDArray[np.float32],
    group_with_any: NDArray[np.bool_],
    group: NDArray[np.int64],
) -> NDArray[np.float32]:
    """Step 6: unit tangent (G, 3) per group id, zero where the sum is zero."""
    group_count = int(group.max()) + 1 if group.size else 0
    # Corner angle between the two edges leaving corner i, projected onto its normal plane.
    here = positions
    after = np.roll(positions, -1, axis=1)
    before = np.roll(positions, -2, axis=1)
    edge_a = _project(normals, after - here)
    edge_b = _project(normals, before - here)
    cos_angle = np.clip(_dot(edge_a, edge_b), -_ONE, _ONE)
    weight = _fast_acos(cos_angle)  # (T, 3)
    contribution = _project(normals, np.broadcast_to(tri_tangent[:, None, :], normals.shape))
    contribution = contribution * weight[..., None]

    adds = (group >= 0) & ~group_with_any[:, None]
    # Row-major order over (triangle, corner) is Blender's summation order; add.at
    # adds in float32 one value at a time in index order, as Blender does.
    total = np.zeros((group_count, 3), dtype=np.float32)
    np.add.at(total, group[adds], contribution[adds])
    length = np.sqrt(_dot(total, total))
    nonzero = length != 0
    inverse = np.zeros_like(length)
    inverse[nonzero] = _ONE / length[nonzero]
    total[nonzero] *= inverse[nonzero, None]
    return total


def _dot(a: NDArray[np.float32], b: NDArray[np.float32]) -> NDArray[np.float32]:
    """Dot product over the last axis, summed x, y, z in that order as Blender's float3 does."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _project(n: NDArray[np.float32], v: NDArray[np.float32]) -> NDArray[np.float32]:
    """``v`` minus its component along unit ``n``, normalised (left as is if zero)."""
    w = v - n * _dot(n, v)[..., None]
    length = np.sqrt(_dot(w, w))
    nonzero = length != 0
    inverse = np.ones_like(length)
    inverse[nonzero] = _ONE / length[nonzero]
    return w * inverse[..., None]


def _fast_acos(x: NDArray[np.float32]) -> NDArray[np.float32]:
    """Blender's ``fast_acosf`` (Cycles' ``math_fast.h``): acos to 4.5e-5 rad, in float32."""
    f = np.abs(x)
    m = np.where(f < _ONE, _ONE - (_ONE - f), _ONE)  # also flushes denormals
    poly = m * np.float32(-0.02164095)
    poly = m * (np.float32(0.077980478) + poly)
    poly = m * (np.float32(-0.213300989) + poly)
    a = np.sqrt(_ONE - m) * (np.float32(1.5707963267) + poly)
    return np.where(x < 0, np.float32(np.pi) - a, a)


@numba.njit(nogil=True, cache=True)
def frame_at(
    corner_tangent: NDArray[np.float64],
    corner_sign: NDArray[np.float64],
    f: int,
    bary: NDArray[np.float64],
    nx: float,
    ny: float,
    nz: float,
) -> tuple[float, float, float, float, float, float]:
    """The tangent T and bitangent B at a point of face `f` with corner weights `bary` and
    normal N, the way Blender's baker builds them per pixel: T the interpolated corner tangent,
    not renormalised; B = sign * (N x T), the sign of the interpolated corner signs. The one
    definition the tangent-space bake and the renderer share."""
    tx = ty = tz = s = 0.0
    for corner in range(3):
        w = bary[corner]
        tx += w * corner_tangent[f, corner, 0]
        ty += w * corner_tangent[f, corner, 1]
        tz += w * corner_tangent[f, corner, 2]
        s += w * corner_sign[f, corner]
    sign = -1.0 if s < 0.0 else 1.0
    return tx, ty, tz, sign * (ny * tz - nz * ty), sign * (nz * tx - nx * tz), sign * (nx * ty - ny * tx)
