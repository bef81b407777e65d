"""The Mesh: validation, cleaning, smooth normals and topology, on tiny hand-built meshes."""

import numpy as np
import pytest
from conftest import angle_deg, split_into_sectors

from bake.errors import MeshError
from bake.mesh import (
    Mesh,
    Topology,
    clean,
    smooth_normals,
    topology,
    validate,
)
from fixtures import shapes

TRI = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])


@pytest.mark.parametrize(
    ("positions", "faces", "message"),
    [
        (TRI, np.zeros((0, 3), np.int64), "no faces"),
        (TRI, np.array([[0, 1]]), "triangles"),
        (
            np.where(np.arange(9).reshape(3, 3) == 4, np.inf, TRI),
            np.array([[0, 1, 2]]),
            r"1 vertex has non-finite coordinates \(first: vertex 1, counted from 0, at \[1.0, inf, 0.0\]\)",
        ),
        (np.where(np.arange(9).reshape(3, 3) >= 4, np.nan, TRI), np.array([[0, 1, 2]]), "2 vertices have non-finite"),
        (np.where(np.arange(9).reshape(3, 3) == 0, 1e30, TRI), np.array([[0, 1, 2]]), "1 vertex lies beyond"),
        (TRI, np.array([[0, 1, 3]]), "face 0 uses vertex 3, but the mesh has 3 vertices"),
    ],
)
def test_validate_names_the_problem(positions, faces, message):
    with pytest.raises(MeshError, match=message):
        validate(Mesh(positions, faces), "m.obj")


def test_validate_keeps_usable_vertex_data_as_numpy_rounds_it_and_drops_the_rest():
    from bake.errors import UVError

    # Vertex 3 is used by no face: its zero normal and NaN UV do not count against the file.
    rng = np.random.default_rng(3)
    positions, faces = np.vstack([TRI, [[5.0, 5, 5]]]), np.array([[0, 1, 2]])
    normals = np.vstack([rng.normal(size=(3, 3)) * [[1e-3], [1.0], [1e3]], [[0.0, 0, 0]]])
    uvs = np.array([[0.0, 0], [1, 0], [0, 1], [np.nan, 0]])
    out = validate(Mesh(positions, faces, uvs=uvs, normals=normals), "m.obj")
    with np.errstate(invalid="ignore"):
        want = normals / np.linalg.norm(normals, axis=1)[:, None]
    assert np.array_equal(out.normals, want, equal_nan=True) and out.normals is not normals
    # A used vertex's zero or NaN normal: the file's normals are not used; its UV: refused.
    for bad in (0.0, np.nan):
        broken = normals.copy()
        broken[1] = bad
        assert validate(Mesh(positions, faces, uvs=uvs, normals=broken), "m.obj").normals is None
    with pytest.raises(UVError, match="m.obj: some texture coordinates are not finite"):
        validate(Mesh(positions, faces, uvs=np.where(np.arange(8).reshape(4, 2) == 3, np.inf, uvs)), "m.obj")
    with pytest.raises(UVError, match="m.obj: texture coordinates reach 3e\\+13"):
        validate(Mesh(positions, faces, uvs=np.where(np.arange(8).reshape(4, 2) == 2, -3e13, uvs)), "m.obj")


def test_clean_drops_degenerate_and_back_to_back_faces_and_keeps_order():
    p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 0, 0]])
    f = np.array([[0, 1, 2], [1, 3, 2], [2, 1, 0], [0, 1, 4], [1, 1, 3]])
    out, info = clean(Mesh(p, f))
    assert info.degenerate_faces == 2 and info.duplicate_faces == 1 and info.unreferenced_vertices == 1
    assert out.faces.tolist() == [[0, 1, 2], [1, 3, 2]]


def test_smooth_normals_do_not_crack_at_uv_seams():
    sphere = shapes.uv_sphere(rings=24)  # split along the u = 0 seam
    n = smooth_normals(sphere.positions, sphere.faces)
    seam = np.isclose(sphere.positions[:, 1], 0.0) & (sphere.positions[:, 0] > 0)
    left, right = seam & (sphere.uvs[:, 0] == 0.0), seam & (sphere.uvs[:, 0] == 1.0)
    assert left.sum() == right.sum() > 10
    assert np.array_equal(n[left], n[right])  # the two sides of the seam: identical normals
    # A unit sphere's normal is its point; one diagonal per quad tilts it by up to half a ring (3.75 deg).
    assert angle_deg(n, sphere.positions).max() < 3.76


def test_topology_welds_by_position_and_counts_boundaries():
    square = shapes.plane(cells=2)  # 8 triangles, a boundary of 8 edges
    assert topology(square) == Topology(bodies=1, boundary_edges=8, nonmanifold_edges=0)
    centred = Mesh(positions=square.positions - (0.5, 0.5, 0.0), faces=square.faces)
    split = split_into_sectors(centred, 4)  # vertices split, surface the same
    assert split.vertex_count > square.vertex_count and topology(split) == topology(square)
    apart = Mesh(
        positions=np.concatenate([square.positions, square.positions + (2.0, 0.0, 0.0)]),
        faces=np.concatenate([square.faces, square.faces + square.vertex_count]),
    )
    assert topology(apart).bodies == 2 and topology(apart).boundary_edges == 16
    fin = Mesh(positions=square.positions, faces=np.concatenate([square.faces, square.faces[:1, ::-1]]))
    # The reversed copy of a corner face: its two inner edges now have three faces, its outer
    # edge two.
    assert topology(fin) == Topology(bodies=1, boundary_edges=7, nonmanifold_edges=2)
    sphere = shapes.uv_sphere(rings=8)
    assert topology(sphere) == Topology(bodies=1, boundary_edges=0, nonmanifold_edges=0)


def test_components_number_the_sets_as_scipy_does():
    # The tangent frames' grouping took scipy's connected components; the union-find that
    # replaced it must give the same labels, in the same order, isolated nodes included.
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from bake.mesh import components

    rng = np.random.default_rng(7)
    for nodes, edges in ((1, 0), (6, 3), (1000, 600), (50_000, 45_000)):
        a, b = rng.integers(0, nodes, edges), rng.integers(0, nodes, edges)
        _, expected = connected_components(coo_matrix((np.ones(edges), (a, b)), shape=(nodes, nodes)), directed=False)
        assert np.array_equal(components(nodes, a, b), expected), nodes
