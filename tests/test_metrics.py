"""Geometric metrics: exact nearest points and the two-sided deviation."""

import numpy as np
import pytest

from fixtures import shapes


def test_closest_distances_match_brute_force_and_deviation_of_offset_planes():
    from bake.mesh import Mesh
    from bake.metrics import closest_distances, deviation
    from bake.nearest import _closest_on_triangle, closest_points

    rng = np.random.default_rng(5)
    torus = shapes.bumpy_torus(faces=600)
    points = rng.uniform(-1.6, 1.6, (200, 3))
    triangles = torus.positions[torus.faces]

    def distance(p, t):
        return np.linalg.norm(p - np.asarray(_closest_on_triangle(*p, t)) @ t)

    brute = [min(distance(p, t) for t in triangles) for p in points]
    assert np.allclose(closest_distances(points, torus), brute, rtol=0, atol=1e-12)
    # The face and weights returned rebuild a point at that distance, inside the face.
    closest = closest_points(points, torus)
    rebuilt = np.einsum("pk,pkc->pc", closest.barycentric, triangles[closest.face])
    assert np.allclose(np.linalg.norm(points - rebuilt, axis=1), brute, rtol=0, atol=1e-12)
    assert closest.barycentric.min() >= 0.0 and np.allclose(closest.barycentric.sum(axis=1), 1.0)
    a, b = shapes.plane(cells=3), shapes.plane(cells=5)
    lifted = Mesh(b.positions + [0.0, 0.0, 0.3], b.faces)
    d = deviation(a, lifted, samples=2000)
    assert d["hausdorff"] == pytest.approx(0.3, abs=1e-12) and d["rms"] == pytest.approx(0.3, abs=1e-12)
