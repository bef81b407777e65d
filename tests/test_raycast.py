"""Ray queries against the dense mesh."""

import numpy as np
import trimesh

from bake.mesh import (
    Mesh,
)
from bake.raycast import build_scene, cast, hit_points
from fixtures import shapes


def test_every_ray_from_inside_a_closed_sphere_hits_even_at_vertices():
    rng = np.random.default_rng(7)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    jitter = sphere.vertices * (1 + 0.02 * rng.standard_normal((len(sphere.vertices), 1)))
    mesh = Mesh(jitter, np.asarray(sphere.faces, np.int64))
    scene = build_scene(mesh)
    directions = jitter / np.linalg.norm(jitter, axis=1, keepdims=True)  # aimed at every vertex
    hits = cast(scene, np.zeros_like(directions), directions)
    assert (hits.face >= 0).all()
    points = hit_points(scene, hits)
    assert np.abs(np.linalg.norm(points, axis=1) - np.linalg.norm(jitter, axis=1)).max() < 1e-5


def test_a_ray_leaving_a_hit_point_misses_its_own_face():
    plane = shapes.plane(cells=1)
    scene = build_scene(plane)
    hits = cast(scene, [[0.3, 0.4, 0.0 + 1e-6]], [[0.0, 0.0, 1.0]])
    assert hits.face[0] == -1 and np.isinf(hits.distance[0])
    hits = cast(scene, [[0.3, 0.4, 1.0]], [[0.0, 0.0, -1.0]], max_distance=0.5)
    assert hits.face[0] == -1
