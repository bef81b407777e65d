"""bake.embree against embreex on the same rays: the same hits, bit for bit."""

import numpy as np
import pytest

from bake.embree import EmbreeScene
from fixtures import shapes


@pytest.fixture(scope="module")
def torus():
    mesh = shapes.bumpy_torus(faces=20_000)
    rng = np.random.default_rng(3)
    n = 5_000
    theta, phi = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)
    # From the tube's centre line outward (all hit), and from far outside inward (some miss).
    centre = np.stack([np.cos(theta), np.sin(theta), 0 * theta], axis=1)
    out = np.stack([np.cos(phi) * np.cos(theta), np.cos(phi) * np.sin(theta), np.sin(phi)], axis=1)
    origins = np.concatenate([centre, 3 * rng.standard_normal((n, 3))]).astype(np.float32)
    directions = np.concatenate([out, -rng.standard_normal((n, 3))]).astype(np.float32)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return mesh, origins, directions


def _embreex(mesh, offset):
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(
        scene=scene,
        vertices=np.ascontiguousarray(mesh.positions - offset, dtype=np.float32),
        indices=np.ascontiguousarray(mesh.faces, dtype=np.int32),
    )
    return scene


def test_hits_are_embreexs_bit_for_bit(torus):
    mesh, origins, directions = torus
    offset = np.array([0.1, -0.2, 0.05])
    ours, theirs = EmbreeScene(mesh.positions, mesh.faces, offset=offset), _embreex(mesh, offset)
    dists = np.full(len(origins), 2.0, np.float32)
    got = ours.run(origins, directions, dists=dists, output=1)
    assert (dists == 2.0).all()  # never written to, unlike embreex's
    want = theirs.run(origins, directions, dists=dists.copy(), output=1)
    for key in ("primID", "geomID", "tfar"):
        assert np.array_equal(got[key], want[key]), key
    hit = got["primID"] >= 0
    for key in ("u", "v", "Ng"):  # undefined at a miss: zeros in ours
        assert np.array_equal(got[key][hit], want[key][hit]), key
        assert not got[key][~hit].any()
    assert (got["primID"][: len(origins) // 2] >= 0).all()
    assert 0 < (got["primID"] < 0).sum() < len(origins) // 2
    assert np.array_equal(ours.run(origins, directions, dists=dists), got["primID"])


def test_occlusion_is_embreexs(torus):
    mesh, origins, directions = torus
    ours, theirs = EmbreeScene(mesh.positions, mesh.faces), _embreex(mesh, 0.0)
    for limit in (0.01, 0.3, 5.0):
        got = ours.run(origins, directions, dists=limit, query="OCCLUDED")
        want = theirs.run(origins, directions, dists=limit, query="OCCLUDED")
        assert got.dtype == np.int32 and np.array_equal(got, want), limit
        assert 0 < (got == 0).sum() < len(origins) or limit == 5.0


def test_occlusion_packets_answer_every_ray_of_a_short_tail(torus):
    # Rays go to Embree 16 at a time: a count that is no multiple of 16 leaves a masked tail.
    mesh, origins, directions = torus
    ours = EmbreeScene(mesh.positions, mesh.faces)
    limits = np.random.default_rng(8).uniform(0.01, 3.0, len(origins)).astype(np.float32)
    for count in (1, 15, 16, 17, 37):
        got = ours.run(origins[:count], directions[:count], dists=limits[:count], query="OCCLUDED")
        hit = ours.run(origins[:count], directions[:count], dists=limits[:count], output=1)
        assert np.array_equal(got == 0, hit["primID"] >= 0), count


def test_the_occlusion_scene_answers_as_the_robust_one(torus):
    # `occluded` asks a second scene on the same buffers, not robust: on these rays, from the
    # centre line and from far outside, every answer is the robust scene's, tails included.
    mesh, origins, directions = torus
    offset = np.array([0.1, -0.2, 0.05])
    ours = EmbreeScene(mesh.positions, mesh.faces, offset=offset)
    shifted = (origins - offset).astype(np.float32)
    for limit in (0.01, 0.3, 5.0):
        got = ours.occluded(shifted, directions, limit)
        want = ours.run(shifted, directions, dists=limit, query="OCCLUDED")
        assert got.dtype == np.int32 and np.array_equal(got, want), limit
    for count in (1, 17):
        got = ours.occluded(shifted[:count], directions[:1], np.float32(0.3))
        assert np.array_equal(got, ours.run(shifted[:count], directions[:1], dists=0.3, query="OCCLUDED"))
    limits = np.random.default_rng(8).uniform(0.01, 3.0, len(origins)).astype(np.float32)  # one a ray
    want = ours.run(shifted, directions, dists=limits, query="OCCLUDED")
    assert np.array_equal(ours.occluded(shifted, directions, limits), want)
    with pytest.raises(ValueError, match="2 directions for 3 rays"):
        ours.occluded(shifted[:3], directions[:2], 1.0)
    with pytest.raises(ValueError, match="2 limits for 3 rays"):
        ours.occluded(shifted[:3], directions[:3], limits[:2])


def test_one_direction_serves_every_ray():
    plane = shapes.plane(cells=4)
    scene = EmbreeScene(plane.positions, plane.faces)
    origins = np.array([[0.25, 0.5, 1.0], [0.75, 0.5, 1.0], [2.0, 2.0, 1.0]], np.float32)
    hit = scene.run(origins, np.array([[0.0, 0.0, -1.0]], np.float32), output=1)
    assert hit["primID"].tolist()[2] == -1 and (hit["primID"][:2] >= 0).all()
    assert np.allclose(hit["tfar"][:2], 1.0)
    with pytest.raises(ValueError, match="expected INTERSECT or OCCLUDED"):
        scene.run(origins, origins, query="DISTANCE")


def test_the_scene_outlives_the_callers_arrays():
    plane = shapes.plane(cells=2)
    positions, faces = plane.positions.copy(), plane.faces.copy()
    scene = EmbreeScene(positions, faces)
    positions[:] = 99.0
    faces[:] = 0
    del positions, faces
    hit = scene.run(np.array([[0.5, 0.5, 1.0]], np.float32), np.array([[0.0, 0.0, -1.0]], np.float32), output=1)
    assert hit["primID"][0] >= 0 and np.isclose(hit["tfar"][0], 1.0)
