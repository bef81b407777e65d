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


def test_flip_over_the_masks_box_equals_flip_over_the_whole_frame():
    # image_error runs FLIP on the mask's box and a margin: the figures must not change; nor
    # flip_mean's, the mean alone that bake lod and the search read.
    from bake.metrics import flip_map, flip_mean, image_error
    from bake.render import frame, light_from, render

    mesh = shapes.bumpy_torus(faces=4000)
    lo, hi = mesh.positions.min(axis=0), mesh.positions.max(axis=0)
    camera = frame(lo - 0.3 * (hi - lo), hi + 0.3 * (hi - lo), azimuth_deg=30, elevation_deg=20, size_px=192, up="z")
    lights = [light_from(70, 45, up="z")]
    reference = render(mesh, camera, lights, samples=1)
    test = render(shapes.bumpy_torus(faces=1000), camera, lights, samples=1)
    mask = reference.mask | test.mask
    assert 0.02 < mask.mean() < 0.5  # the box leaves much of the frame out
    whole = flip_map(reference.rgb, test.rgb)[mask]
    cropped = image_error(reference.rgb, test.rgb, mask)
    assert cropped.flip_mean == float(whole.mean()) > 0 and cropped.flip_p99 == float(np.percentile(whole, 99))
    assert flip_mean(reference.rgb, test.rgb, mask) == cropped.flip_mean
