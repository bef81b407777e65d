"""Simplification and the fit: targets, seams, separate parts, fins, deviation."""

import numpy as np
import pytest
from conftest import split_into_sectors

from bake.errors import MeshError
from bake.mesh import (
    Mesh,
    clean,
    face_normals,
    surface_samples,
    topology,
    weld_by_position,
)
from bake.simplify import _budgets, _drop_fins, fit_to_surface, simplify, target_face_count
from fixtures import shapes


def test_simplify_reaches_the_target_and_leaves_no_duplicates(torus):
    dense = torus
    low = simplify(dense, target_faces=1000).mesh
    assert 900 <= low.face_count <= 1000
    _, info = clean(low)
    assert info.degenerate_faces == info.duplicate_faces == 0
    assert target_face_count(20_000, ratio=0.05) == 1000
    with pytest.raises(ValueError, match="`ratio`") as refused:
        target_face_count(100, ratio=2.0)
    # A bad argument is the caller's error, not a bad mesh.
    assert not isinstance(refused.value, MeshError)


def _radial_offsets(mesh: Mesh) -> np.ndarray:
    """Distance from the unit sphere of points spread over `mesh`, signed outward."""
    return np.linalg.norm(surface_samples(mesh, 50_000, np.random.default_rng(1)), axis=1) - 1.0


def test_fit_moves_an_inscribed_sphere_onto_the_sphere_and_keeps_it_closed():
    # A coarse uv sphere has its vertices on the unit sphere and its faces inside it; the
    # least-squares fit to a fine one pushes it out until the surface straddles the sphere.
    dense, coarse = shapes.uv_sphere(rings=96), shapes.uv_sphere(rings=8)
    fitted, fit = fit_to_surface(coarse, dense)
    before, after = _radial_offsets(coarse), _radial_offsets(fitted)
    assert before.mean() < -0.02 and abs(after.mean()) < 0.05 * abs(before.mean())
    assert np.sqrt((after**2).mean()) < 0.4 * np.sqrt((before**2).mean())
    assert fit.rms_after < 0.4 * fit.rms_before and fit.damped_vertices == 0
    # Same faces; the seam's split vertices still share their positions; no face turned over.
    assert np.array_equal(fitted.faces, coarse.faces) and np.array_equal(fitted.uvs, coarse.uvs)
    assert np.array_equal(weld_by_position(fitted.positions), weld_by_position(coarse.positions))
    turned = (face_normals(fitted.positions, fitted.faces) * face_normals(coarse.positions, coarse.faces)).sum(axis=1)
    assert turned.min() > 0
    again, _ = fit_to_surface(coarse, dense, threads=1)  # the default splits the queries over 2+
    assert np.array_equal(again.positions, fitted.positions)


def test_simplify_fits_by_default_and_lowers_the_deviation(torus):
    from bake.metrics import deviation

    dense = torus
    raw = simplify(dense, target_faces=1000, fit=False)
    fitted = simplify(dense, target_faces=1000)
    assert raw.fit is None and fitted.fit is not None
    assert np.array_equal(raw.mesh.faces, fitted.mesh.faces)
    d_raw, d_fit = deviation(dense, raw.mesh), deviation(dense, fitted.mesh)
    assert d_fit["rms"] < 0.9 * d_raw["rms"], (d_raw["rms"], d_fit["rms"])
    assert fitted.fit.rms_after < fitted.fit.rms_before


def test_simplify_keeps_a_mesh_split_at_seams_whole(torus):
    # Split at 12 seams the vertex list falls apart, but the surface is one closed body: the
    # simplifier must see the surface (unwelded, the collapse opened every seam into a crack).
    dense = split_into_sectors(torus, 12)
    shape = topology(dense)
    assert (shape.bodies, shape.boundary_edges, shape.nonmanifold_edges) == (1, 0, 0)
    assert dense.vertex_count > len(np.unique(weld_by_position(dense.positions)))  # split indeed
    for target in (2_000, 400, 100):
        low = simplify(dense, target_faces=target, fit=False).mesh
        after = topology(low)
        assert (after.bodies, after.boundary_edges, after.nonmanifold_edges) == (1, 0, 0), (target, after)
        # Within 1 % of the target, or a face (a closed mesh has an even face count).
        assert abs(low.face_count - target) <= max(1, 0.01 * target), (target, low.face_count)


def test_simplify_keeps_every_separate_part():
    # Thirty spheres of three sizes: one budget shared in proportion to faces, none dropped.
    spheres = [shapes.uv_sphere(rings=r) for r in (6, 12, 24) for _ in range(10)]
    offsets = np.cumsum([0] + [s.vertex_count for s in spheres])
    dense = Mesh(
        positions=np.concatenate([s.positions + (3.0 * i, 0.0, 0.0) for i, s in enumerate(spheres)]),
        faces=np.concatenate([s.faces + o for s, o in zip(spheres, offsets, strict=False)]),
    )
    assert topology(dense).bodies == 30
    for target in (3_000, 400, 120):
        low = simplify(dense, target_faces=target, fit=False).mesh
        shape = topology(low)
        assert (shape.bodies, shape.boundary_edges, shape.nonmanifold_edges) == (30, 0, 0), (target, shape)
        assert abs(low.face_count - target) <= max(1, 0.01 * target), (target, low.face_count)
    # Below four faces a sphere the target cannot be met without dropping parts: each keeps four.
    low = simplify(dense, target_faces=60, fit=False).mesh
    assert topology(low).bodies == 30 and low.face_count == 120


def test_budgets_add_up_within_floors_and_counts():
    counts = np.array([1000, 100, 10, 3])
    budget = _budgets(counts, np.full(4, 4), 200)
    assert budget.sum() == 200 and (budget <= counts).all() and (budget >= np.minimum(counts, 4)).all()
    assert budget[0] > budget[1] > budget[2]
    assert np.array_equal(_budgets(counts, np.full(4, 4), 5), [4, 4, 4, 3])  # floors exceed the target
    assert np.array_equal(_budgets(counts, np.full(4, 4), 5_000), counts)


def test_fins_go_both_faces_and_duplicates_in_one_winding_stay():
    faces = np.array([[0, 1, 2], [2, 1, 0], [1, 2, 3], [3, 1, 2], [4, 5, 6]])
    # (0 1 2) and (2 1 0) are back to back; (1 2 3) and (3 1 2) are one face twice.
    assert _drop_fins(faces).tolist() == [[1, 2, 3], [3, 1, 2], [4, 5, 6]]


@pytest.mark.parametrize("threads", [1, 2])
def test_a_very_dense_body_is_collapsed_in_pieces_that_still_meet(monkeypatch, threads):
    import bake.simplify as simplification

    dense = shapes.bumpy_torus(faces=120_000)
    # Pieces of 30k faces to an intermediate 20k: four slabs, their borders held, welded back.
    monkeypatch.setattr(simplification, "PREPASS_FROM_FACES", 100_000)
    monkeypatch.setattr(simplification, "PREPASS_FACES", 20_000)
    monkeypatch.setattr(simplification, "PIECE_FACES", 30_000)
    surface, _ = clean(dense)
    p, f = simplification._in_pieces(surface.positions, surface.faces, 400, threads)
    middle = Mesh(p, f)
    assert 19_000 <= middle.face_count <= 21_000
    assert topology(middle) == topology(dense)  # one closed body: the slabs meet vertex for vertex
    pieces = simplify(dense, target_faces=400, fit=False, threads=threads).mesh
    assert 396 <= pieces.face_count <= 400 and topology(pieces) == topology(dense)
    again = simplify(dense, target_faces=400, fit=False, threads=3 - threads).mesh
    assert np.array_equal(again.positions, pieces.positions) and np.array_equal(again.faces, pieces.faces)


def test_pieces_lose_no_more_than_five_percent_of_the_deviation(monkeypatch):
    import bake.simplify as simplification
    from bake.metrics import deviation

    # The proportions of the 10M-face bake (dense : intermediate : target = 33 : 60 : 1) scaled
    # down: 1.2M faces, four slabs, 100k between, 1,000 at the end (the README has 10M's figures).
    dense = shapes.bumpy_torus(faces=1_200_000)
    direct = simplify(dense, target_faces=1_000, fit=False).mesh
    monkeypatch.setattr(simplification, "PREPASS_FROM_FACES", 1_000_000)
    monkeypatch.setattr(simplification, "PREPASS_FACES", 100_000)
    monkeypatch.setattr(simplification, "PIECE_FACES", 300_000)
    pieces = simplify(dense, target_faces=1_000, fit=False, threads=2).mesh
    assert topology(pieces) == topology(dense)
    assert deviation(dense, pieces)["rms"] <= 1.05 * deviation(dense, direct)["rms"]


def test_pieces_of_an_open_surface_keep_its_border(monkeypatch):
    import bake.simplify as simplification

    plane = shapes.bumpy_plane(cells=200)  # 80k faces, one open border
    monkeypatch.setattr(simplification, "PREPASS_FROM_FACES", 50_000)
    monkeypatch.setattr(simplification, "PREPASS_FACES", 10_000)
    monkeypatch.setattr(simplification, "PIECE_FACES", 20_000)
    p, f = simplification._in_pieces(plane.positions, plane.faces, 500, 2)
    before, after = topology(plane), topology(Mesh(p, f))
    assert after.bodies == 1 and after.nonmanifold_edges == 0
    assert after.boundary_edges == before.boundary_edges  # border vertices never move or go
    lo, hi = p.min(axis=0), p.max(axis=0)
    assert np.allclose(lo[:2], plane.positions.min(axis=0)[:2]) and np.allclose(hi[:2], plane.positions.max(axis=0)[:2])


def test_simplify_on_several_threads_at_once_gives_each_thread_its_own_mesh():
    # fast-simplification's mesh lives in process-wide state between its calls; bake's lock
    # keeps concurrent simplifications (a pipeline on threads, the Python API) from mixing.
    from concurrent.futures import ThreadPoolExecutor

    meshes = [shapes.bumpy_torus(faces=n) for n in (12_000, 16_000, 20_000, 24_000)]
    alone = [simplify(m, target_faces=800, fit=False).mesh for m in meshes]
    with ThreadPoolExecutor(4) as pool:
        for _ in range(3):
            together = list(pool.map(lambda m: simplify(m, target_faces=800, fit=False).mesh, meshes))
            for a, b in zip(alone, together, strict=True):
                assert np.array_equal(a.faces, b.faces) and np.array_equal(a.positions, b.positions)
