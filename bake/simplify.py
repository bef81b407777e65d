"""Dense mesh -> low-poly mesh with fast-simplification (quadric edge collapse), then fitted.

The collapse's result is cleaned: fast-simplification can leave back-to-back duplicate
triangles and collapsed faces, which would confuse the unwrap and the bake.

Then its vertices are fitted to the dense surface with the connectivity fixed, the continuous
step of Hoppe et al., *Mesh Optimization* (SIGGRAPH 1993), two-sided: points spread over the
dense surface are paired with their nearest points on the low-poly (a face and barycentric
weights), points fixed on the low-poly's faces with their nearest points on the dense surface,
and the vertex positions that minimise the squared distances of all pairs are solved for
(sparse linear least squares), then the pairs are found again. Quadric collapse places each
vertex well for the collapses around it but never revisits it; the fit lowers the two-sided
RMS deviation (armadillo at 2 % of its faces: 0.149 % -> 0.115 % of the diagonal), so the
detail the maps carry lands nearer to where the dense mesh has it.

Hoppe's spring term (edges pulled to zero length) shrinks a coarse mesh; the regulariser here
keeps each edge near its vector after the collapse instead (a membrane on the displacement),
so the fit moves the surface without reshaping the triangles much. A step is shortened around
any face it would turn over or whose corner normals it would turn away from the face: the bake
casts its rays along those normals.
"""

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.errors import MeshError, TearError
from bake.mesh import (
    Cleaning,
    Mesh,
    Topology,
    bodies,
    bounds,
    clean,
    edge_uses,
    face_normals,
    first_equal,
    smooth_normals,
    surface_samples,
    topology,
    welded,
)
from bake.nearest import closest_points

if TYPE_CHECKING:
    from bake.raycast import Scene

__all__ = [
    "Fit",
    "Simplified",
    "fit_to_surface",
    "simplify",
    "target_face_count",
    "tears",
    "check_tears",
    "target_notes",
]

# fast-simplification's `agg` (how freely it collapses): a pass at 3, finished at the library's
# default of 7 where the first stops short of the target (at 3 it often does: the armadillo at
# 2 % of its faces stopped at 3,902 instead of 1,730). At 2 % of the faces, renders with the
# baked normal map came closer to the dense mesh than renders with vertex normals by a mean-FLIP
# factor of 3.5-4.9 on the bunny and 2.6-2.8 on the armadillo this way, against 2.4-3.2 and
# 2.4-2.5 with 7 alone (3 views each, 320 px).
AGGRESSIVENESS = 3.0
FINISHING_AGGRESSIVENESS = 7.0

# The first pass stands when it lands within this factor of the target; at 1 % the face
# count the user asked for is met.
TARGET_TOLERANCE = 1.01
# Collapses tried per body, asking for more or fewer faces when the last one missed its share.
COLLAPSE_RETRIES = 6
# Bodies asked again, largest first, when the shares of all bodies missed the target.
REBALANCED_BODIES = 8
# The fewest faces a body keeps, so that a separate part of the input stays a separate part of
# the low-poly however small the target: a tetrahedron if it is closed, a quad if it is open
# (the plates of the glTF NormalTangent scenes).
MIN_CLOSED_BODY_FACES = 4
MIN_OPEN_BODY_FACES = 2

# Bodies of more faces than this are first collapsed in pieces (`_in_pieces`) to an
# intermediate count, PREPASS_PER_TARGET times their share of the target and at least
# PREPASS_FACES, when that is less than a third of their faces.
PREPASS_FROM_FACES = 2_000_000
PREPASS_FACES = 300_000
PREPASS_PER_TARGET = 40
# Faces per piece: slabs across the body's longest axis, small enough that fast-simplification's
# buffers, kept from piece to piece, are touched fresh only once.
PIECE_FACES = 1_250_000

# The fit: alternating projection and solve; the RMS settles within a few rounds.
FIT_ITERATIONS = 4
# Dense-surface points: enough for every low-poly vertex to be pulled by many, whatever the level.
FIT_SAMPLES_PER_VERTEX = 10
FIT_MIN_SAMPLES = 50_000
# Dense points farther from the low-poly than this many times the largest low-to-dense distance
# are left out: they lie on parts the simplifier dropped (48 % and 73 % of the points on the two
# glTF NormalTangent test scenes at 3,000 faces, whose small separate parts collapse; none on the
# armadillo at 0.6 % and 2 %, bunny, spot, nefertiti or fandisk). Pulled in, they dragged the
# low-poly off the surface it had (9.9 % of the rays missed).
FIT_UNREPRESENTED = 2.0
# Weight of the membrane term against the data term, per vertex (each vertex carries
# samples / vertices points of data on average).
FIT_STIFFNESS = 0.01
# Rounds of shortening the steps of the vertices around faces a step would fold (halved each
# round, held in place after the last); a step still folding after them is dropped and the
# fit ends.
FIT_HOLD_ROUNDS = 6


@dataclass(frozen=True, slots=True)
class Fit:
    """What `fit_to_surface` did; RMS over points on both surfaces, each to the other."""

    iterations: int  # solves kept
    samples: int  # on the dense surface; three per face on the low-poly
    rms_before: float  # two-sided, object units
    rms_after: float
    damped_vertices: int  # whose step was shortened because it would have folded a face there


@dataclass(frozen=True, slots=True)
class Simplified:
    mesh: Mesh
    cleaning: Cleaning
    target_faces: int
    fit: Fit | None = None


def target_face_count(face_count: int, *, faces: int | None = None, ratio: float | None = None) -> int:
    """The face count asked for by `faces` (absolute) or `ratio` (fraction of `face_count`).

    A count above `face_count` is returned as asked: `simplify` then keeps the mesh whole, and
    the caller says so.
    """
    if (faces is None) == (ratio is None):
        raise ValueError("give exactly one of faces and ratio")
    if faces is not None:
        if faces < 4:
            raise ValueError(f"`faces`: expected at least 4 faces, found {faces}")
        return int(faces)
    assert ratio is not None
    if not 0.0 < ratio <= 1.0:
        raise ValueError(f"`ratio`: expected a fraction in (0, 1], found {ratio}")
    return max(4, int(round(face_count * ratio)))


def simplify(
    mesh: Mesh,
    *,
    target_faces: int,
    aggressiveness: float = AGGRESSIVENESS,
    fit: bool = True,
    seed: int = 0,
    threads: int | None = None,
) -> Simplified:
    """Quadric simplification to `target_faces` faces, then (with `fit`) the vertices fitted to
    `mesh`'s surface; uvs and normals are dropped.

    The collapse works on the surface, not on the file's vertex list: vertices are welded by
    position first, so UV and normal seams are not cracks for it to open. Each body (connected
    piece) is simplified on its own, to a share of the target in proportion to its faces and
    never below a floor (MIN_CLOSED_BODY_FACES, MIN_OPEN_BODY_FACES), so no separate part
    collapses away; the shares add up to the target unless the floors alone exceed it. A target
    at or above the input's face count returns the welded input, cleaned and not moved.

    A body of millions of faces is first collapsed in pieces to an intermediate count
    (`_in_pieces`, on up to `threads` processes), then to its share like any other.
    """
    surface, _ = welded(mesh)
    if target_faces >= surface.face_count:
        low, cleaning = clean(surface)
        return Simplified(low, cleaning, target_faces)
    label = bodies(surface, welded_already=True)
    counts = np.bincount(label)
    if len(counts) == 1:
        budgets = np.array([target_faces])
        pieces = [(surface.positions, surface.faces)]
    else:
        open_body = np.zeros(len(counts), bool)
        open_body[label[(edge_uses(surface.faces) == 1).any(axis=1)]] = True
        budgets = _budgets(counts, np.where(open_body, MIN_OPEN_BODY_FACES, MIN_CLOSED_BODY_FACES), target_faces)
        # Each body as its own compact mesh, bodies in label order.
        order = np.argsort(label, kind="stable")
        pieces = [
            (surface.positions[used], local.reshape(-1, 3))
            for used, local in (
                np.unique(f, return_inverse=True) for f in np.split(surface.faces[order], np.cumsum(counts)[:-1])
            )
        ]
    pieces = [_in_pieces(p, f, int(b), threads) for (p, f), b in zip(pieces, budgets, strict=True)]
    parts = [_collapse(p, f, int(b), aggressiveness) for (p, f), b in zip(pieces, budgets, strict=True)]
    # Bodies land a face or two off their shares; the largest ones, asked again, take up the
    # difference where they have room.
    for b in np.argsort(-counts, kind="stable")[:REBALANCED_BODIES]:
        miss = target_faces - sum(len(f) for _, f in parts)
        if _close_enough(miss, target_faces):
            break
        share = int(np.clip(len(parts[b][1]) + miss, min(counts[b], MIN_CLOSED_BODY_FACES), counts[b]))
        again = _collapse(pieces[b][0], pieces[b][1], share, aggressiveness)
        if abs(miss - (len(again[1]) - len(parts[b][1]))) < abs(miss):
            parts[b] = again
    offsets = np.cumsum([0] + [len(p) for p, _ in parts])
    low, cleaning = clean(
        Mesh(
            positions=np.concatenate([p for p, _ in parts]),
            faces=np.concatenate([f + o for (_, f), o in zip(parts, offsets, strict=False)]),
        )
    )
    if low.face_count == 0:
        raise MeshError(f"simplification to {target_faces} faces left no faces")
    if not fit:
        return Simplified(low, cleaning, target_faces)
    fitted, report = fit_to_surface(low, mesh, seed=seed)
    return Simplified(fitted, cleaning, target_faces, report)


def _budgets(counts: NDArray[np.int64], least: NDArray[np.int64], target: int) -> NDArray[np.int64]:
    """(B,) faces for each body: shares of `target` in proportion to `counts`, each at least
    min(count, least) and at most its count, adding up to `target` where they can."""
    floors = np.minimum(counts, least)
    if floors.sum() >= target:
        return floors
    if counts.sum() <= target:
        return counts.copy()

    def total(scale: float) -> float:
        return float(np.clip(scale * counts, floors, counts).sum())

    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if total(mid) < target else (lo, mid)
    share = np.clip(hi * counts, floors, counts)
    budget = np.maximum(np.floor(share).astype(np.int64), floors)
    # Largest remainders first, among bodies below their count, until the shares add up.
    short = int(target - budget.sum())
    room = np.flatnonzero(budget < counts)
    extra = room[np.argsort(-(share[room] - np.floor(share[room])), kind="stable")][: max(short, 0)]
    budget[extra] += 1
    return budget


# fast-simplification keeps the mesh it works on in process-wide C++ vectors, and its
# `simplify` loads, collapses and returns it in separate calls, between which Python may switch
# threads: two threads simplifying at once read each other's meshes (bake lod, with a level's
# bake on a second thread, once shipped a 1,498-face level measured as the 1,500-face one).
# One call at a time per process; processes (batch, _in_pieces) have their own.
_COLLAPSE_LOCK = threading.Lock()


def _collapse(
    positions: NDArray[np.float64], faces: NDArray[np.int64], target: int, aggressiveness: float
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """One body collapsed to about `target` faces with fast-simplification, its fins removed."""
    import fast_simplification

    if target >= len(faces):
        return positions, faces
    ask, short, over = target, 0, len(faces)  # asks known to give too few / too many faces
    best: tuple[NDArray[np.float64], NDArray[np.int64]] | None = None
    for _ in range(COLLAPSE_RETRIES):
        points, triangles = positions, faces
        # A careful pass first; where it stops short of the target (it can, at low agg), a pass
        # at the library's default finishes the job.
        for agg in (aggressiveness, max(aggressiveness, FINISHING_AGGRESSIVENESS)):
            with _COLLAPSE_LOCK:
                points, triangles = fast_simplification.simplify(
                    np.asarray(points, np.float64), np.asarray(triangles, np.int32), target_count=int(ask), agg=agg
                )
            if len(triangles) <= ask * TARGET_TOLERANCE:
                break
        triangles = _drop_fins(np.asarray(triangles, np.int64))
        if best is None or abs(len(triangles) - target) < abs(len(best[1]) - target):
            best = np.asarray(points, np.float64), triangles
        # Fins removed (two faces each) leave the body short, or the collapse stopped past the
        # target: ask again, off by as much the other way, or halfway between two asks that
        # fell on either side.
        miss = target - len(triangles)
        if _close_enough(miss, target):
            break
        if miss > 0:
            short = max(short, ask)
        else:
            over = min(over, ask)
        ask = int(np.clip(ask + miss, short + 1, over - 1)) if over - short > 1 else -1
        if not 4 <= ask < len(faces):
            break
    assert best is not None
    return best


# The body being cut into pieces, for the forked workers of `_in_pieces` to read.
_BODY: tuple[NDArray[np.float64], NDArray[np.int64], list[NDArray[np.int64]], list[int]] | None = None


def _in_pieces(
    positions: NDArray[np.float64], faces: NDArray[np.int64], budget: int, threads: int | None
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """A very dense body collapsed to an intermediate count, in slabs collapsed on their own
    with their borders held (fast-simplification's preserve_border), so the slabs still meet
    vertex for vertex and are welded back by position; the body as it is where it is not
    dense enough to need it.

    fast-simplification costs about 0.6-1.2 us a face and holds the GIL; its first call in a
    process also touches GBs of fresh memory. Measured on the 10M-face bumpy torus (2 cores):
    one call to 5,000 faces 13-20 s in the bake; eight slabs to 300k faces on two forked
    processes, then 300k to 5,000, see the README's scale table.
    """
    from bake.parallel import default_threads

    intermediate = max(PREPASS_FACES, PREPASS_PER_TARGET * budget)
    if len(faces) < PREPASS_FROM_FACES or 3 * intermediate > len(faces):
        return positions, faces
    lo, hi = bounds(positions)
    axis = int(np.argmax(hi - lo))
    centre = positions[faces[:, 0], axis] + positions[faces[:, 1], axis] + positions[faces[:, 2], axis]
    count = -(-len(faces) // PIECE_FACES)
    # Slabs of about equal face counts between quantiles of the faces' centres (a partition,
    # not a sort: 0.2 s for 10M faces where the argsort took 1.4 s), each in the file's face
    # order, and so its locality.
    cuts = np.quantile(centre, np.arange(1, count) / count)
    slab = np.searchsorted(cuts, centre, side="right")
    order = np.argsort(slab, kind="stable")  # small integers: a radix sort
    slabs = np.split(order, np.cumsum(np.bincount(slab, minlength=count))[:-1])
    shares = [max(4, int(round(intermediate * len(s) / len(faces)))) for s in slabs]
    global _BODY
    _BODY = (positions, faces, slabs, shares)
    try:
        workers = max(1, min(default_threads() if threads is None else threads, count))
        results = _run_pieces(count, workers)
    finally:
        _BODY = None
    offsets = np.cumsum([0] + [len(p) for p, _ in results])
    joined = Mesh(
        positions=np.concatenate([p for p, _ in results]),
        faces=np.concatenate([f + o for (_, f), o in zip(results, offsets, strict=False)]),
    )
    surface, _ = clean(welded(joined)[0])
    return surface.positions, surface.faces


def _run_pieces(count: int, workers: int) -> list[tuple[NDArray[np.float64], NDArray[np.int64]]]:
    """`_piece` of every slab: in forked processes where this process has started no thread
    pool that a fork would break (bake._forksafe), else one after another."""
    from bake import _forksafe

    # Held throughout (the forked workers' copies are never taken): no other thread's collapse
    # is half-way through fast-simplification's state, here or at the fork.
    with _COLLAPSE_LOCK:
        if workers <= 1 or _forksafe.started():
            return [_piece(i) for i in range(count)]
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
            return list(pool.map(_piece, range(count)))


def _piece(index: int) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Slab `index` of `_BODY`, collapsed to its share with its border held."""
    import fast_simplification

    assert _BODY is not None
    positions, faces, slabs, shares = _BODY
    used, local = _compact(faces[slabs[index]], len(positions))
    if shares[index] >= len(slabs[index]):
        return positions[used], local
    points, triangles = fast_simplification.simplify(
        positions[used],
        local.astype(np.int32),
        target_count=shares[index],
        agg=FINISHING_AGGRESSIVENESS,
        preserve_border=True,
    )
    return np.asarray(points, np.float64), np.asarray(triangles, np.int64)


@numba.njit(nogil=True, cache=True)
def _compact(faces: NDArray[np.int64], count: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The vertices `faces` use, in order, and the faces in their new numbers: np.unique's
    answer with return_inverse, by marking instead of sorting (0.05 s a 1.25M-face slab, not 0.25)."""
    new = np.full(count, -1, np.int64)
    for f in range(faces.shape[0]):
        for k in range(3):
            new[faces[f, k]] = 0
    used = np.zeros(count, np.int64)
    n = 0
    for v in range(count):
        if new[v] == 0:
            new[v] = n
            used[n] = v
            n += 1
    local = np.zeros_like(faces)
    for f in range(faces.shape[0]):
        for k in range(3):
            local[f, k] = new[faces[f, k]]
    return used[:n].copy(), local


def _close_enough(miss: int, target: int) -> bool:
    """A collapse `miss` faces off `target` is kept: within a face (a closed body has an even
    face count), or half a percent above 200 faces."""
    return abs(miss) <= max(1, target // 200)


def _drop_fins(faces: NDArray[np.int64]) -> NDArray[np.int64]:
    """`faces` without back-to-back pairs: two faces on the same three vertices, wound oppositely.

    fast-simplification leaves such fins where it folds a thin pocket shut (armadillo, nefertiti
    and spot at 2 % and 0.5 % of their faces). Glued to the surface along an edge, a fin makes
    that edge non-manifold, and keeping one of its faces would leave a hole: both go.
    """
    # Rotate each face to start at its lowest vertex: the same triple in the same winding
    # then reads the same, and the opposite winding reads with its last two swapped.
    turn = np.argmin(faces, axis=1)
    rows = np.arange(len(faces))[:, None]
    rotated = faces[rows, (turn[:, None] + np.arange(3)) % 3]
    flipped = rotated[:, [0, 2, 1]]
    first_of = first_equal(np.concatenate([rotated, flipped]).view(np.uint64))
    # A face whose reversed copy appears among the faces is half of a fin.
    reversed_copy = first_of[len(faces) :] < len(faces)
    return faces[~reversed_copy]


def tears(dense: Topology, low: Topology) -> bool:
    """Whether the low-poly has more bodies or boundary edges than the dense mesh."""
    return low.bodies > dense.bodies or low.boundary_edges > dense.boundary_edges


def check_tears(dense_path: Path, dense: Topology, low: Mesh, *, allow: bool) -> Topology:
    """The low-poly's topology; `TearError` where it has more bodies or boundary edges than the
    dense mesh (welded by position), unless `allow`."""
    shape = topology(low)
    if tears(dense, shape) and not allow:
        raise TearError(
            f"{dense_path}: the simplified mesh tore: bodies {shape.bodies:,}, boundary edges "
            f"{shape.boundary_edges:,}, where the dense mesh has bodies {dense.bodies:,}, boundary edges "
            f"{dense.boundary_edges:,} (`allow_tears` keeps it)"
        )
    return shape


def target_notes(
    dense_path: Path, dense: Mesh, low: Mesh, target: int, shape: Topology, *, asked: bool = True
) -> list[str]:
    """What a user should hear about the face count: a target the mesh does not exceed, or one
    missed by more than 1 %. `asked`: the target is the user's, not the default one."""
    if target >= dense.face_count:
        if not asked:
            return [f"{dense_path} has {dense.face_count:,} faces, no more than the default target: kept whole"]
        return [f"{dense_path} has {dense.face_count:,} faces, no more than the {target:,} asked: kept whole"]
    if abs(low.face_count - target) <= max(1, 0.01 * target):
        return []
    why = f": the fewest that keep its {shape.bodies:,} separate parts" if low.face_count > target else ""
    return [f"{low.face_count:,} faces for the {target:,} asked{why}"]


def fit_to_surface(
    low: Mesh,
    dense: Mesh,
    *,
    iterations: int = FIT_ITERATIONS,
    seed: int = 0,
    threads: int | None = None,
    scene: "Scene | None" = None,
) -> tuple[Mesh, Fit]:
    """`low` with its vertices moved, faces kept, to lie closer to `dense`'s surface.

    Minimises, two-sided, sum |x - sum_k b_k v_k|^2 over points x on the dense surface (b: the
    weights of x's nearest point on the low-poly) plus sum |sum_k c_k v_k - y|^2 over points
    fixed on the low-poly's faces (c: their weights, y: the nearest dense point), plus a
    stiffness times sum over edges |(v_i - v_j) - (v0_i - v0_j)|^2, v0 the positions before
    the fit. The second sum holds down the parts of the low-poly no dense point projects to.
    Vertices that share a position move as one, so the surface stays closed. Deterministic
    for a given `seed`, whatever `threads` (which split the nearest-point queries).

    The dense side is sampled, never walked: `surface_samples` is one pass over its faces, and
    the low points' nearest dense points come from Embree's point query on `scene` (the bake's
    own scene of `dense`, built here when not given), so no grid of the dense faces is built.
    """
    import scipy.sparse as sparse
    from scipy.sparse.linalg import splu

    from bake.raycast import build_scene, closest

    surface, inverse = welded(low)
    faces, start, count = surface.faces, surface.positions, surface.vertex_count
    samples = max(FIT_MIN_SAMPLES, FIT_SAMPLES_PER_VERTEX * count)
    points = surface_samples(dense, samples, np.random.default_rng(seed))
    # On the low-poly side, three fixed points in every face (the degree-2 quadrature rule
    # at barycentric (2/3, 1/6, 1/6) and its turns), weighted by area so that the side weighs
    # as much as the dense one: every face is held, however small (random points missed some,
    # which then drifted off the surface far enough for their rays to miss).
    quadrature = np.array([[4.0, 1.0, 1.0], [1.0, 4.0, 1.0], [1.0, 1.0, 4.0]]) / 6.0
    low_face = np.repeat(np.arange(len(faces)), 3)
    on_low = _weights(low_face, np.tile(quadrature, (len(faces), 1)), faces, count)
    normals_before = face_normals(start, faces)
    area = np.linalg.norm(normals_before, axis=1)
    corner_area = np.repeat(np.maximum(area, 1e-300), 3)
    low_side = sparse.diags(corner_area * (samples / corner_area.sum()))
    scene = build_scene(dense) if scene is None else scene

    edges = np.unique(np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    rows = np.repeat(np.arange(len(edges)), 2)
    difference = sparse.csr_matrix((np.tile([1.0, -1.0], len(edges)), (rows, edges.ravel())), shape=(len(edges), count))
    stiffness = FIT_STIFFNESS * 2 * samples / count
    membrane = (difference.T @ difference) * stiffness
    rest = membrane @ start
    # A faint pull to the current position keeps the system regular in any corner the data
    # leaves free.
    tether = 1e-9 * stiffness
    fixed = (on_low.T @ low_side @ on_low + membrane + tether * sparse.identity(count)).tocsr()
    sound = ~_folded(start, faces, np.ones(len(faces), bool), normals_before)

    def measure(positions: NDArray[np.float64]) -> tuple[Any, NDArray[np.float64], float]:
        """The dense points' weights on the low-poly, the low points' nearest dense points,
        and the two-sided RMS distance."""
        to_low = closest_points(points, Mesh(positions=positions, faces=faces), threads=threads)
        to_dense = closest(scene, on_low @ positions, threads=threads)
        targets = (dense.positions[dense.faces[to_dense.face]] * to_dense.barycentric[:, :, None]).sum(axis=1)
        rms = float(np.sqrt((np.mean(to_low.distance**2) + np.average(to_dense.distance**2, weights=corner_area)) / 2))
        # A dense point much farther from the low-poly than any low-poly point is from the
        # dense surface lies on a part the simplifier dropped: it must not pull.
        kept = to_low.distance <= FIT_UNREPRESENTED * to_dense.distance.max()
        return _weights(to_low.face, to_low.barycentric * kept[:, None], faces, count), targets, rms

    positions = start
    weights, targets, rms_before = measure(positions)
    rms = rms_before
    damped: set[int] = set()
    done = 0
    for _ in range(iterations):
        system = (weights.T @ weights + fixed).tocsc()
        right = weights.T @ points + on_low.T @ (low_side @ targets) + rest + tether * positions
        step = splu(system).solve(np.asarray(right)) - positions
        # Around a face the step would fold, the vertices' steps are halved, round after round
        # (the corners' normals depend on the vertices' neighbours too, so the whole ring);
        # after the last round they stay where they are.
        scale = np.ones(count)
        folded = _folded(positions + step, faces, sound, normals_before)
        for attempt in range(FIT_HOLD_ROUNDS):
            if not folded.any():
                break
            ring = np.unique(faces[np.isin(faces, faces[folded]).any(axis=1)])
            damped.update(ring.tolist())
            scale[ring] = 0.0 if attempt == FIT_HOLD_ROUNDS - 1 else scale[ring] * 0.5
            folded = _folded(positions + step * scale[:, None], faces, sound, normals_before)
        if folded.any():
            break  # folds beyond every ring held back: the fit ends with the last good step
        positions = positions + step * scale[:, None]
        weights, targets, rms = measure(positions)
        done += 1
    moved = Mesh(positions=positions[inverse], faces=low.faces, uvs=low.uvs)
    return moved, Fit(done, samples, rms_before, rms, len(damped))


def _folded(
    positions: NDArray[np.float64],
    faces: NDArray[np.int64],
    sound: NDArray[np.bool_],
    normals_before: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """(F,) faces turned by 90 degrees or more from `normals_before`, and `sound` faces with a
    corner whose smooth vertex normal points away from the face (rays cast along such a
    normal run along the surface, not across it)."""
    normals = face_normals(positions, faces)
    turned = np.einsum("ij,ij->i", normals, normals_before) <= 0.0
    corners = np.einsum("ikj,ij->ik", smooth_normals(positions, faces)[faces], normals)
    return np.asarray(turned | (sound & (corners.min(axis=1) <= 0.0)))


def _weights(face: NDArray[np.int64], barycentric: NDArray[np.float64], faces: NDArray[np.int64], count: int) -> Any:
    """(P, count) sparse matrix: row p holds point p's barycentric weights at its face's vertices."""
    import scipy.sparse as sparse

    rows = np.repeat(np.arange(len(face)), 3)
    return sparse.csr_matrix((barycentric.ravel(), (rows, faces[face].ravel())), shape=(len(face), count))
