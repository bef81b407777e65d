"""Tests for bake.tangents: Blender's own tangents, hand-built cases, a literal replay.

Truth comes from three places: Blender 5.0.1's per-corner tangents for five meshes
(shared/reference/mikktspace, with its README), small meshes whose tangent follows
from their UV mapping, and a slow corner-by-corner replay of the MikkTSpace rules
(below) that the vectorised module must agree with bit for bit.
"""

from pathlib import Path

import numpy as np
import pytest

from bake.errors import MeshError, UVError
from bake.tangents import CornerTangents, mikktspace

REFERENCE = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "mikktspace"
CASES = ["spot", "bunny-3k", "fandisk-2k", "torus-mirrored", "degenerate"]


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between rows, robust to float32 unit vectors that are off by 1e-7 in length."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.einsum("...i,...i->...", a, b)))


def _load(case: str) -> dict[str, np.ndarray]:
    if not REFERENCE.is_dir():
        pytest.skip(f"Blender reference tangents not found at {REFERENCE}")
    with np.load(REFERENCE / f"{case}.npz") as data:
        return {key: data[key] for key in data.files}


def _run_reference(ref: dict[str, np.ndarray]) -> CornerTangents:
    faces = ref["corner_vertex"].size // 3
    return mikktspace(
        ref["positions"][ref["corner_vertex"]].reshape(faces, 3, 3),
        ref["normal"].reshape(faces, 3, 3),
        ref["corner_uv"].reshape(faces, 3, 2),
    )


# ---------------------------------------------------------------------------
# Blender's own tangents


@pytest.mark.shared
@pytest.mark.parametrize("case", CASES)
def test_matches_blender_reference(case: str) -> None:
    ref = _load(case)
    result = _run_reference(ref)
    tangent, sign = result.tangent.reshape(-1, 3), result.sign.ravel()
    # Flags 1 and 2 mark zero, default or axis-dependent tangents (README); 3 would
    # be float32-sensitive ones, which are still real tangents.
    use = np.isin(ref["tangent_flag"], (0, 3))
    err = _angle_deg(tangent[use], ref["tangent"][use])
    within = np.mean(err <= 0.05)
    p99, worst = np.percentile(err, 99), err.max()
    mismatches = int(np.sum(sign[use] != ref["bitangent_sign"][use]))
    summary = (
        f"{case}: {use.sum()} of {use.size} corners compared, p99 {p99:.2e} deg, "
        f"max {worst:.2e} deg, {within:.4%} within 0.05 deg, {mismatches} sign mismatches"
    )
    # The README's separately written numpy version reaches 0.004 deg at most, so
    # 0.05 deg on 99.9 % leaves room only for float32 noise, not for a wrong rule.
    assert within >= 0.999, summary
    assert mismatches == 0, summary


@pytest.mark.shared
def test_degenerate_reference_defaults_and_copies() -> None:
    """The README's face-by-face account of the degenerate mesh, corner by corner."""
    ref = _load("degenerate")
    result = _run_reference(ref)
    tangent, sign = result.tangent.reshape(-1, 3), result.sign.ravel()
    default = [73, 77, 78, 79, 80, 83]  # no group and nothing to copy
    np.testing.assert_array_equal(tangent[default], np.tile([1.0, 0.0, 0.0], (6, 1)))
    np.testing.assert_array_equal(sign[default], -1.0)
    # Face 25 has two equal positions: corner 76 copies corner 19 (v4).
    np.testing.assert_array_equal(tangent[76], tangent[19])
    # Face 27 has zero UV area, but its corners 81 and 82 join the grid's groups.
    np.testing.assert_array_equal(tangent[[81, 82]], tangent[[53, 50]])
    np.testing.assert_array_equal(sign[[81, 82]], -1.0)
    # Every corner, degenerate ones included, is what Blender stored.
    err = _angle_deg(tangent, ref["tangent"])
    assert err.max() <= 1e-4, f"max {err.max():.2e} deg over all {err.size} corners"
    assert np.array_equal(sign, ref["bitangent_sign"]), "signs differ"


@pytest.mark.shared
def test_fandisk_sliver_corner_gets_zero_tangent() -> None:
    # Corner 1222's angle (0.028 deg) has a float32 cosine of exactly 1, so its
    # one-corner group sums to zero; Blender writes the zero vector.
    ref = _load("fandisk-2k")
    tangent = _run_reference(ref).tangent.reshape(-1, 3)
    np.testing.assert_array_equal(ref["tangent"][1222], 0.0)
    np.testing.assert_array_equal(tangent[1222], 0.0)


def test_a_zero_tangent_gets_the_stand_in_the_glb_ships() -> None:
    # A corner MikkTSpace cannot orient (here its normal lies along the face's u direction):
    # the bake decoded it with a zero tangent while low.glb shipped a unit stand-in, 83° apart.
    from bake.io.gltf import glb_vertices
    from bake.maps import low_poly_tangents
    from bake.mesh import Mesh

    positions = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    normals = np.array([[1.0, 0, 0], [0, 0, 1], [0, 0, 1]])  # corner 0's normal is +u
    low = Mesh(positions, np.array([[0, 1, 2]]), uvs=positions[:, :2].copy(), normals=normals)
    raw = mikktspace(positions[None], normals[None], low.uvs[None])
    assert np.linalg.norm(raw.tangent[0, 0]) == 0.0 and np.linalg.norm(raw.tangent[0, 1]) > 0.5
    baked = low_poly_tangents(low)
    t = baked.tangent[0]
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0, rtol=1e-12)
    assert abs(float(t[0] @ normals[0])) < 1e-12  # ⟂ its normal
    np.testing.assert_array_equal(t[1:], raw.tangent[0, 1:])  # the others as MikkTSpace gives them
    _, faces, shipped = glb_vertices(low, baked)
    np.testing.assert_allclose(shipped[faces[0], :3], t, atol=1e-15)
    np.testing.assert_array_equal(shipped[faces[0], 3], baked.sign[0])


# ---------------------------------------------------------------------------
# Hand-built meshes


def _quad(uv_of: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two triangles over a skewed, tilted parallelogram p = origin + u a + v b (u, v in [0, 1]).

    Returns corner positions, normals, uvs and the edge vectors a and b. `uv_of`
    maps the four (u, v) corners to the UVs the mesh gets.
    """
    origin = np.array([0.3, -0.2, 0.5])
    a = np.array([2.0, 0.5, 1.0])
    b = np.array([-0.25, 1.0, 0.5])
    params = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    corners = origin + params[:, :1] * a + params[:, 1:] * b
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    normal = np.cross(a, b) / np.linalg.norm(np.cross(a, b))
    return (
        corners[faces],
        np.broadcast_to(normal, (2, 3, 3)).copy(),
        uv_of(params)[faces],
        a,
        b,
    )


def test_quad_tangent_follows_u() -> None:
    positions, normals, uvs, a, b = _quad(lambda p: 0.25 + 0.5 * p)
    result = mikktspace(positions, normals, uvs)
    # With p = origin + u a + v b, dp/du = a, which lies in the plane of the quad.
    err = _angle_deg(result.tangent, a / np.linalg.norm(a))
    assert err.max() < 1e-4, f"max {err.max():.2e} deg from a"
    np.testing.assert_array_equal(result.sign, 1.0)
    bitangent = result.sign[..., None] * np.cross(normals, result.tangent)
    assert np.all(bitangent @ b > 0), "bitangent does not follow +v"


def test_mirrored_quad_has_sign_minus_one() -> None:
    positions, normals, uvs, a, b = _quad(lambda p: np.stack([1.0 - p[:, 0], p[:, 1]], axis=1))
    result = mikktspace(positions, normals, uvs)
    # u now decreases along a, so the tangent (+u) points along -a, and the
    # clockwise UVs give sign -1, which keeps the bitangent along +v.
    err = _angle_deg(result.tangent, -a / np.linalg.norm(a))
    assert err.max() < 1e-4, f"max {err.max():.2e} deg from -a"
    np.testing.assert_array_equal(result.sign, -1.0)
    bitangent = result.sign[..., None] * np.cross(normals, result.tangent)
    assert np.all(bitangent @ b > 0), "bitangent does not follow +v"


@pytest.mark.parametrize(
    "uv",
    [
        [[0.5, 0.5], [0.5, 0.5], [0.5, 0.5]],  # one point
        [[0.1, 0.2], [0.3, 0.2], [0.7, 0.2]],  # collinear
    ],
    ids=["point", "collinear"],
)
def test_zero_uv_area_triangle_gets_blender_default(uv: list[list[float]]) -> None:
    positions = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    normals = np.tile([0.0, 0.0, 1.0], (1, 3, 1))
    result = mikktspace(positions, normals, np.array([uv]))
    np.testing.assert_array_equal(result.tangent, np.tile([1.0, 0.0, 0.0], (1, 3, 1)))
    np.testing.assert_array_equal(result.sign, -1.0)


def test_zero_uv_area_triangle_joins_neighbour_group() -> None:
    # Triangle 1 shares edge (1, 2) with a good triangle; its UVs there are the
    # same, so corners 1 and 2 weld and take the good triangle's tangent.
    positions = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    uvs = np.array([[0.0, 0], [1, 0], [0, 1], [1, 0]])  # vertex 3 lies on u = 1 with 1
    faces = np.array([[0, 1, 2], [2, 1, 3]])
    normals = np.tile([0.0, 0.0, 1.0], (2, 3, 1))
    result = mikktspace(positions[faces], normals, uvs[faces])
    np.testing.assert_array_equal(result.tangent[1, :2], result.tangent[0, [2, 1]])
    np.testing.assert_array_equal(result.sign[1], [1.0, 1.0, -1.0])
    np.testing.assert_array_equal(result.tangent[1, 2], [1.0, 0.0, 0.0])


def test_two_equal_positions_copy_from_good_corner() -> None:
    positions = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0]])
    uvs = np.array([[0.0, 0], [1, 0], [0, 1], [0.5, 0.5]])
    faces = np.array([[0, 1, 2], [1, 3, 2]])  # face 1 repeats vertex 1's position
    normals = np.tile([0.0, 0.0, 1.0], (2, 3, 1))
    result = mikktspace(positions[faces], normals, uvs[faces])
    # Corners at vertices 1 and 2 weld to face 0's; vertex 3 matches nothing.
    np.testing.assert_array_equal(result.tangent[1, [0, 2]], result.tangent[0, [1, 2]])
    np.testing.assert_array_equal(result.sign[1], [1.0, -1.0, 1.0])
    np.testing.assert_array_equal(result.tangent[1, 1], [1.0, 0.0, 0.0])


def test_empty_input_gives_empty_output() -> None:
    result = mikktspace(np.zeros((0, 3, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3, 2)))
    assert result.tangent.shape == (0, 3, 3) and result.sign.shape == (0, 3)
    assert result.tangent.dtype == np.float64 and result.sign.dtype == np.float64


def test_bad_inputs_are_refused() -> None:
    positions, normals, uvs, _, _ = _quad(lambda p: p)
    with pytest.raises(MeshError, match="corner_positions"):
        mikktspace(positions[:, :2], normals, uvs)
    with pytest.raises(MeshError, match="corner_normals"):
        mikktspace(positions, normals[:1], uvs)
    with pytest.raises(UVError, match="corner_uvs"):
        mikktspace(positions, normals, uvs[..., :1])
    bad = positions.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(MeshError, match="face 1"):
        mikktspace(bad, normals, uvs)
    bad_uv = uvs.copy()
    bad_uv[0, 0, 0] = 1e39  # beyond float32
    with pytest.raises(UVError, match="face 0"):
        mikktspace(positions, normals, bad_uv)


def test_inputs_are_not_modified() -> None:
    positions, normals, uvs, _, _ = _quad(lambda p: p)
    before = [positions.copy(), normals.copy(), uvs.copy()]
    mikktspace(positions, normals, uvs)
    for array, copy in zip([positions, normals, uvs], before, strict=True):
        np.testing.assert_array_equal(array, copy)


# ---------------------------------------------------------------------------
# A literal, corner-by-corner replay of the rules, for meshes that stress the
# order-dependent ones (zero-UV-area triangles between groups of both
# orientations, edges shared by three or more triangles, repeated positions).

F32 = np.float32


def _dot3(a: list, b: list) -> np.float32:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _normalize3(v: list) -> list:
    length = np.sqrt(_dot3(v, v))
    if length != 0:
        inverse = F32(1) / length
        return [c * inverse for c in v]
    return v


def _project3(n: list, v: list) -> list:
    d = _dot3(n, v)
    return _normalize3([v[k] - n[k] * d for k in range(3)])


def _fast_acos(x: np.float32) -> np.float32:
    f = abs(x)
    m = F32(1) - (F32(1) - f) if f < 1 else F32(1)
    poly = F32(1.5707963267) + m * (F32(-0.213300989) + m * (F32(0.077980478) + m * F32(-0.02164095)))
    a = np.sqrt(F32(1) - m) * poly
    return F32(np.pi) - a if x < 0 else a


def _literal_mikktspace(positions: np.ndarray, normals: np.ndarray, uvs: np.ndarray) -> tuple:
    """Slow scalar float32 MikkTSpace, one loop per step, recursion as described."""
    pos = positions.astype(F32).reshape(-1, 3)
    nor = normals.astype(F32).reshape(-1, 3)
    tex = uvs.astype(F32).reshape(-1, 2)
    corners = pos.shape[0]
    first: dict[bytes, int] = {}
    weld = [first.setdefault(pos[c].tobytes() + nor[c].tobytes() + tex[c].tobytes(), c) for c in range(corners)]
    out_t = [[F32(1), F32(0), F32(0)] for _ in range(corners)]
    out_o = [False] * corners

    tris = [
        f
        for f in range(corners // 3)
        if not any((pos[3 * f + i] == pos[3 * f + j]).all() for i, j in ((0, 1), (0, 2), (1, 2)))
    ]
    vert = [[weld[3 * f + i] for i in range(3)] for f in tris]
    tan, orient, anyg = [], [], []
    for f in tris:
        p = [list(pos[3 * f + i]) for i in range(3)]
        t = [list(tex[3 * f + i]) for i in range(3)]
        t21x, t21y = t[1][0] - t[0][0], t[1][1] - t[0][1]
        t31x, t31y = t[2][0] - t[0][0], t[2][1] - t[0][1]
        d1 = [p[1][k] - p[0][k] for k in range(3)]
        d2 = [p[2][k] - p[0][k] for k in range(3)]
        area = t21x * t31y - t21y * t31x
        v_os = [t31y * d1[k] - t21y * d2[k] for k in range(3)]
        v_ot = [-t31x * d1[k] + t21x * d2[k] for k in range(3)]
        o = bool(area > 0)
        tangent, g_any = [F32(0)] * 3, True
        tiny = np.finfo(F32).tiny
        if abs(area) > tiny:
            l_os, l_ot = _dot3(v_os, v_os), _dot3(v_ot, v_ot)
            s = F32(1) if o else F32(-1)
            if abs(l_os) > tiny:
                scale = s / np.sqrt(l_os)
                tangent = [c * scale for c in v_os]
            g_any = not (abs(l_os) > tiny and abs(l_ot) > tiny)
        tan.append(tangent)
        orient.append(o)
        anyg.append(g_any)

    count = len(tris)
    neighbor = [[-1] * 3 for _ in range(count)]
    by_edge: dict[tuple, list] = {}
    for t in range(count):
        for i in range(3):
            a, b = vert[t][i], vert[t][(i + 1) % 3]
            by_edge.setdefault((min(a, b), max(a, b)), []).append((t, i))
    for entries in by_edge.values():
        for k, (ta, ia) in enumerate(entries):
            if neighbor[ta][ia] != -1:
                continue
            for tb, ib in entries[k + 1 :]:
                if neighbor[tb][ib] != -1:
                    continue
                if vert[ta][ia] == vert[tb][(ib + 1) % 3] and vert[ta][(ia + 1) % 3] == vert[tb][ib]:
                    neighbor[ta][ia], neighbor[tb][ib] = tb, ta
                    break

    group = [[-1] * 3 for _ in range(count)]
    groups: list[list] = []  # [vertex, orientation]

    def assign(t: int, g: int) -> None:
        if t == -1:
            return
        i = vert[t].index(groups[g][0])
        if group[t][i] != -1:
            return
        if anyg[t] and group[t] == [-1, -1, -1]:
            orient[t] = groups[g][1]
        if orient[t] != groups[g][1]:
            return
        group[t][i] = g
        assign(neighbor[t][i], g)
        assign(neighbor[t][(i + 2) % 3], g)

    for t in range(count):
        for i in range(3):
            if anyg[t] or group[t][i] != -1:
                continue
            group[t][i] = len(groups)
            groups.append([vert[t][i], orient[t]])
            assign(neighbor[t][i], group[t][i])
            assign(neighbor[t][(i + 2) % 3], group[t][i])

    sums = [[F32(0)] * 3 for _ in groups]
    for t, f in enumerate(tris):
        if anyg[t]:
            continue
        p = [list(pos[3 * f + i]) for i in range(3)]
        for i in range(3):
            if group[t][i] == -1:
                continue
            n = list(nor[3 * f + i])
            e1 = _project3(n, [p[(i + 1) % 3][k] - p[i][k] for k in range(3)])
            e2 = _project3(n, [p[(i + 2) % 3][k] - p[i][k] for k in range(3)])
            weight = _fast_acos(min(max(_dot3(e1, e2), F32(-1)), F32(1)))
            add = [c * weight for c in _project3(n, tan[t])]
            sums[group[t][i]] = [sums[group[t][i]][k] + add[k] for k in range(3)]
    for t, f in enumerate(tris):
        for i in range(3):
            if group[t][i] != -1:
                out_t[3 * f + i] = _normalize3(sums[group[t][i]])
                out_o[3 * f + i] = groups[group[t][i]][1]

    good_corner: dict[int, int] = {}
    for t, f in enumerate(tris):
        for i in range(3):
            good_corner.setdefault(vert[t][i], 3 * f + i)
    for c in range(corners):
        if c // 3 not in tris and weld[c] in good_corner:
            out_t[c], out_o[c] = out_t[good_corner[weld[c]]], out_o[good_corner[weld[c]]]
    return np.array(out_t, dtype=np.float64), np.where(out_o, 1.0, -1.0)


def _tricky_mesh(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A jittered grid whose coarse UVs give many zero-area triangles, with a mirrored
    half, duplicated and flipped faces, repeated positions and shuffled face order."""
    rng = np.random.default_rng(seed)
    n = 7
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    xy = np.stack([i.ravel(), j.ravel()], axis=1).astype(float)
    positions = np.column_stack([xy + rng.normal(0, 0.1, xy.shape), rng.normal(0, 0.2, n * n)])
    normals = rng.normal(0, 0.3, (n * n, 3)) + [0, 0, 1]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    u = np.abs(xy[:, 0] - 3) + rng.normal(0, 0.3, n * n)  # mirrored about column 3
    uvs = np.round(np.column_stack([u, xy[:, 1] + rng.normal(0, 0.3, n * n)]))  # coarse
    faces = []
    for a in range(n - 1):
        for b in range(n - 1):
            q = [a * n + b, (a + 1) * n + b, (a + 1) * n + b + 1, a * n + b + 1]
            if rng.random() < 0.5:
                faces += [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
            else:
                faces += [[q[0], q[1], q[3]], [q[1], q[2], q[3]]]
    faces = np.array(faces)
    extra = faces[rng.choice(len(faces), 12, replace=False)]
    extra[::2] = extra[::2, ::-1]  # some duplicates run the other way
    # A copy of a vertex's position with its own UV makes two-equal-position faces.
    copies = rng.choice(n * n, 4, replace=False)
    positions = np.vstack([positions, positions[copies]])
    normals = np.vstack([normals, normals[copies]])
    uvs = np.vstack([uvs, uvs[copies] + 0.5])
    degenerate = [[c, (c + 1) % (n * n), n * n + k] for k, c in enumerate(copies)]
    faces = np.vstack([faces, extra, degenerate])
    faces = faces[rng.permutation(len(faces))]
    return positions[faces], normals[faces], uvs[faces]


# Order matters on these meshes: replaying Blender's group walk in reverse seed
# order changed the result on 12 of these 20 seeds when this test was written.
@pytest.mark.parametrize("seed", range(20))
def test_matches_literal_replay_on_tricky_mesh(seed: int) -> None:
    positions, normals, uvs = _tricky_mesh(seed)
    expected_tangent, expected_sign = _literal_mikktspace(positions, normals, uvs)
    result = mikktspace(positions, normals, uvs)
    tangent = result.tangent.reshape(-1, 3)
    differ = np.flatnonzero(np.any(tangent != expected_tangent, axis=1))
    assert differ.size == 0, f"{differ.size} corners differ, first {differ[:10].tolist()}"
    sign_differ = np.flatnonzero(result.sign.ravel() != expected_sign)
    assert sign_differ.size == 0, f"{sign_differ.size} signs differ: {sign_differ[:10].tolist()}"


def test_tricky_mesh_exercises_the_rare_rules() -> None:
    """Guard for the test above: its meshes really hold the cases it is there for."""
    positions, normals, uvs = _tricky_mesh(0)
    t = uvs[:, 1] - uvs[:, 0], uvs[:, 2] - uvs[:, 0]
    area = t[0][:, 0] * t[1][:, 1] - t[0][:, 1] * t[1][:, 0]
    assert np.sum(area == 0) >= 5, f"only {np.sum(area == 0)} zero-UV-area faces"
    assert np.sum(area < 0) >= 10 and np.sum(area > 0) >= 10, "needs both orientations"
    same = [(positions[:, i] == positions[:, k]).all(axis=1) for i, k in ((0, 1), (0, 2), (1, 2))]
    assert np.sum(np.any(same, axis=0)) == 4, "expected 4 faces with two equal positions"
    assert len(positions) == 36 * 2 + 12 + 4, f"{len(positions)} faces"
