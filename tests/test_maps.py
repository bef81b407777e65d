"""Maps against analytic truth: the bumpy torus, the bumpy plane, a mesh baked onto itself."""

import json
from dataclasses import replace
from typing import Any

import numba
import numpy as np
import pytest
from conftest import angle_deg, base_color_at_hits, procedural, textured_torus, uv_at
from numpy.typing import NDArray

from bake.embree import intersect_one, ray_words
from bake.errors import MissError
from bake.io import write_obj
from bake.maps import bake_maps, dilate, low_poly_tangents, measure_deviation, padding_rings
from bake.maps.baking import _keep_nearer, _past_back_faces, _sample_point, _sample_ray
from bake.mesh import Mesh, with_smooth_normals
from bake.raycast import build_scene
from bake.simplify import simplify
from bake.texels import texel_samples
from bake.unwrap import unwrap
from fixtures import shapes


@pytest.fixture(scope="module")
def torus_bake():
    """The issue's case: about 300k analytic faces onto about 3k, 1024 px, 1 sample."""
    bumps = shapes.TorusBumps()
    dense = with_smooth_normals(shapes.bumpy_torus(faces=300_000, bumps=bumps))
    low = unwrap(simplify(dense, target_faces=3000).mesh, size_px=1024, padding_px=4).mesh
    samples = texel_samples(low, size_px=1024, samples=1)
    scene = build_scene(dense)
    dev = measure_deviation(scene, low, samples)
    maps = bake_maps(
        scene,
        low,
        samples,
        max_front=dev.max_distance,
        max_back=dev.max_distance,
        retry_distance=dev.retry_distance,  # as the pipeline bakes: one longer try past the estimate
        keep_hit_points=True,
    )
    return bumps, low, samples, maps


def _decode_tangent_space(low: Mesh, samples, maps) -> np.ndarray:
    """Object-space normals from the tangent-space map, with the frame the bake used."""
    t = low_poly_tangents(low)
    w = samples.barycentric[:, :, None]
    tangent = (t.tangent[samples.face] * w).sum(axis=1)
    normal = (low.normals[low.faces[samples.face]] * w).sum(axis=1)
    sign = np.where((t.sign[samples.face] * w[:, :, 0]).sum(axis=1) < 0, -1.0, 1.0)
    bitangent = sign[:, None] * np.cross(normal, tangent)
    ts = maps.normal_ts.reshape(-1, 3)[samples.texel].astype(np.float64)
    n = tangent * ts[:, 0:1] + bitangent * ts[:, 1:2] + normal * ts[:, 2:3]
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_torus_object_space_normals_match_the_analytic_normal(torus_bake):
    bumps, _, _, maps = torus_bake
    c = maps.covered
    err = angle_deg(maps.normal_os[c], shapes.torus_truth(bumps, maps.hit_points[c]))
    p50, p99 = np.percentile(err, [50, 99])
    # Bounds from the issue; Blender 5.0.1 reaches 0.37 / 0.69 deg on such a torus.
    assert p50 <= 0.4 and p99 <= 0.8, f"object-space error p50 {p50:.3f} p99 {p99:.3f} deg"
    print(f"object-space normal error p50 {p50:.3f} p99 {p99:.3f} max {err.max():.3f} deg")


def test_torus_tangent_space_map_decodes_to_the_analytic_normal(torus_bake):
    bumps, low, samples, maps = torus_bake
    assert samples.per_side == 1  # one sample per texel: the sample is the texel centre
    hit = maps.covered.reshape(-1)[samples.texel]
    decoded = _decode_tangent_space(low, samples, maps)[hit]
    truth = shapes.torus_truth(bumps, maps.hit_points.reshape(-1, 3)[samples.texel[hit]])
    err = angle_deg(decoded, truth)
    p50, p99 = np.percentile(err, [50, 99])
    assert p50 <= 0.4 and p99 <= 0.8, f"tangent-space error p50 {p50:.3f} p99 {p99:.3f} deg"
    print(f"tangent-space normal error p50 {p50:.3f} p99 {p99:.3f} deg")


def test_torus_height_is_the_distance_to_the_analytic_surface(torus_bake):
    bumps, low, samples, maps = torus_bake
    hit = maps.covered.reshape(-1)[samples.texel]
    w = samples.barycentric[hit, :, None]
    f = low.faces[samples.face[hit]]
    p = (low.positions[f] * w).sum(axis=1)
    n = (low.normals[f] * w).sum(axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    measured = maps.height.reshape(-1)[samples.texel[hit]].astype(np.float64)
    # Secant iterations on the analytic surface along the same ray, from the baked height.
    t0, t1 = measured - 1e-4, measured + 1e-4
    g0, g1 = bumps.radial_gap(p + n * t0[:, None]), bumps.radial_gap(p + n * t1[:, None])
    for _ in range(8):
        step = np.where(g1 != g0, g1 * (t1 - t0) / np.where(g1 != g0, g1 - g0, 1.0), 0.0)
        t0, g0 = t1, g1
        t1 = t1 - step
        g1 = bumps.radial_gap(p + n * t1[:, None])
    err = np.abs(measured - t1) / bumps.amplitude
    p99 = np.percentile(err, 99)
    assert p99 <= 0.01, f"height error p99 {100 * p99:.3f}% of the amplitude"
    assert maps.missed_samples == 0, f"{maps.missed_samples} rays missed"
    print(f"height error p50 {100 * np.median(err):.3f}% p99 {100 * p99:.3f}% of the amplitude; no misses")


def test_a_mesh_baked_onto_itself_gives_a_flat_tangent_space_map():
    dense = unwrap(shapes.bumpy_torus(faces=4000), size_px=256, padding_px=2).mesh
    samples = texel_samples(dense, size_px=256, samples=4)
    scene = build_scene(with_smooth_normals(dense))
    maps = bake_maps(scene, dense, samples, max_front=0.01, max_back=0.01)
    err = angle_deg(maps.normal_ts[maps.covered], np.array([0.0, 0.0, 1.0]))
    assert err.max() < 0.5, f"self-bake max {err.max():.4f} deg from +Z"
    assert np.abs(maps.height[maps.covered]).max() < 1e-5
    print(f"self-bake: max {err.max():.5f} deg from +Z over {maps.covered.sum()} texels")


def test_bumpy_plane_height_within_one_percent_of_the_amplitude():
    amplitude = 0.02
    dense = shapes.bumpy_plane(cells=400, amplitude=amplitude, waves=3)
    low = shapes.plane(cells=4)
    samples = texel_samples(low, size_px=256, samples=1)
    maps = bake_maps(build_scene(dense), low, samples, max_front=0.05, max_back=0.05, maps=("height",))
    col, row = np.meshgrid(np.arange(256), np.arange(256))
    x, y = (col + 0.5) / 256, 1.0 - (row + 0.5) / 256
    truth = shapes.plane_height(x, y, amplitude=amplitude, waves=3)
    err = np.abs(maps.height - truth)[maps.covered] / amplitude
    assert maps.covered.all()
    assert err.max() < 0.01, f"max height error {100 * err.max():.3f}% of the amplitude"
    print(f"bumpy plane: height error max {100 * err.max():.3f}% of the amplitude")


def test_flat_low_poly_under_a_tilted_plane_sees_the_tilt():
    # A dense plane tilted by 10 deg about y, above a flat low-poly: every normal is tilted by 10 deg.
    tilt = np.radians(10.0)
    dense = shapes.plane(cells=8)
    p = dense.positions.copy()
    p[:, 2] = 0.1 + (p[:, 0] - 0.5) * np.tan(tilt)
    dense = Mesh(p, dense.faces)
    low = shapes.plane(cells=2)
    samples = texel_samples(low, size_px=64, samples=1)
    maps = bake_maps(build_scene(dense), low, samples, max_front=0.3, max_back=0.3)
    expect = np.array([-np.sin(tilt), 0.0, np.cos(tilt)])
    assert angle_deg(maps.normal_os[maps.covered], expect).max() < 1e-4
    # On a plane with uvs = (x, y) the tangent frame is the identity.
    assert angle_deg(maps.normal_ts[maps.covered], expect).max() < 1e-4
    h = maps.height[maps.covered]
    assert h.min() > 0.0 and np.isclose(h.mean(), 0.1, atol=1e-3)


def test_nearest_hit_wins_over_a_farther_one():
    # Two dense sheets, at +0.02 and -0.05: the nearer one (in front) gives the height.
    a, b = shapes.plane(cells=2), shapes.plane(cells=2)
    pa, pb = a.positions.copy(), b.positions.copy()
    pa[:, 2], pb[:, 2] = 0.02, -0.05
    dense = Mesh(np.concatenate([pa, pb]), np.concatenate([a.faces, b.faces + len(pa)]))
    low = shapes.plane(cells=1)
    maps = bake_maps(build_scene(dense), low, texel_samples(low, size_px=32), max_front=0.1, max_back=0.1)
    assert np.allclose(maps.height[maps.covered], 0.02, atol=1e-6)


def test_dilate_fills_exactly_the_padding_rings():
    img = np.zeros((16, 16), np.float32)
    covered = np.zeros((16, 16), bool)
    covered[6:10, 6:10] = True
    img[covered] = 5.0
    out = dilate(img, covered, 2)
    assert (out[4:12, 4:12] == 5.0).all()
    assert (out[:3] == 0).all() and (out[13:] == 0).all()
    assert out is not img and (img[~covered] == 0).all()


@pytest.mark.parametrize("band_rows", [1, 3, 7, 256])
def test_padding_rings_are_the_8_neighbour_growth_layers(monkeypatch, band_rows):
    import bake.maps.padding

    # Bands of rows narrower than the padding, as wide: the same rings, each in row order.
    monkeypatch.setattr(bake.maps.padding, "RING_BAND_ROWS", band_rows)
    rng = np.random.default_rng(3)
    for _ in range(20):
        h, w = rng.integers(1, 40, 2)
        covered = rng.random((h, w)) < rng.random() * 0.2
        filled, expect = covered.copy(), []
        for _ in range(5):
            # One 8-neighbour growth step, by shifting the mask.
            grown = filled.copy()
            grown[1:] |= filled[:-1]
            grown[:-1] |= filled[1:]
            grown[:, 1:] |= grown[:, :-1].copy()
            grown[:, :-1] |= grown[:, 1:].copy()
            ring = np.flatnonzero(grown & ~filled)
            if ring.size == 0:
                break
            expect.append(ring)
            filled.ravel()[ring] = True
        got = padding_rings(covered, 5)
        assert len(got) == len(expect) and all(np.array_equal(a, b) for a, b in zip(got, expect, strict=True))


def test_every_registered_kind_loads_under_its_name():
    from bake.maps import kind_of
    from bake.names import MAP_KINDS, MAP_NAMES

    assert MAP_NAMES == tuple(MAP_KINDS)
    for name in MAP_NAMES:
        kind = kind_of(name)
        assert kind.name == name and len(kind.fill) == kind.channels


def test_a_new_kind_is_one_module_and_one_registry_line(monkeypatch, tmp_path):
    # The registry line, as bake/names.py would hold it; the module is tests/distance_kind.py.
    from bake.maps import kind_of
    from bake.maps.kind import EncodeOptions
    from bake.names import MAP_KINDS
    from bake.pipeline import _write_output

    monkeypatch.setitem(MAP_KINDS, "distance", "distance_kind")
    dense = shapes.bumpy_plane(cells=64, amplitude=0.03)
    low = with_smooth_normals(shapes.plane(cells=2))
    samples = texel_samples(low, size_px=32)
    maps = bake_maps(build_scene(dense), low, samples, max_front=0.1, max_back=0.1, maps=("height", "distance"))
    # One sample a texel: the distance is the height's magnitude, texel for texel.
    assert maps.distance is maps.images["distance"] and maps.normal_ts is None
    assert np.allclose(maps.distance[maps.covered], np.abs(maps.height[maps.covered]), atol=1e-7)
    assert (maps.distance[~maps.covered] == 0).all() and maps.covered.mean() > 0.9
    kind = kind_of("distance")
    for output in kind.encode(maps.distance, maps.covered, EncodeOptions()):
        _write_output(tmp_path, output)
    assert np.array_equal(kind.decode(tmp_path, {}), maps.distance)


def _thin_part_scene():
    """A low-poly square at z = 0 over the ground (a box topped at z = -0.01), with a thin slab
    hovering just above part of it (z = 0.004 .. 0.006): a ray up from the square reaches the
    slab's underside first, a face that points back at the low-poly."""
    import trimesh

    ground = trimesh.creation.box(extents=(3.0, 3.0, 1.0))
    ground.apply_translation((0.5, 0.5, -0.51))
    slab = trimesh.creation.box(extents=(0.4, 0.4, 0.002))
    slab.apply_translation((0.5, 0.5, 0.005))
    both = trimesh.util.concatenate([ground, slab])
    dense = with_smooth_normals(Mesh(np.asarray(both.vertices, np.float64), np.asarray(both.faces, np.int64)))
    square = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    low = with_smooth_normals(Mesh(square, np.array([[0, 1, 2], [0, 2, 3]]), uvs=square[:, :2].copy()))
    return dense, low


def test_back_facing_hits_are_skipped_unless_kept():
    # On scans with thin parts, rays reached a thin part's far side and baked a normal that
    # points into the low-poly (tangent-space z < 0); Substance and Marmoset skip such hits.
    dense, low = _thin_part_scene()
    samples = texel_samples(low, size_px=64)
    scene = build_scene(dense)
    kept = bake_maps(scene, low, samples, max_front=0.05, max_back=0.05, keep_backfaces=True)
    skipped = bake_maps(scene, low, samples, max_front=0.05, max_back=0.05)
    under_slab = kept.covered & (kept.normal_ts[..., 2] < 0)
    assert under_slab.mean() > 0.1  # the slab's underside, as it was baked
    assert skipped.covered.all() and (skipped.normal_ts[..., 2] > 0).all()
    # Past the underside the ray goes on: the slab's top (z = 0.006) is nearer than the ground.
    height = bake_maps(scene, low, samples, max_front=0.05, max_back=0.05, maps=("height",)).height
    assert np.allclose(height[under_slab], 0.006, atol=1e-6)
    assert skipped.backface_only_texels == 0


@numba.njit(nogil=True, inline="always")
def _front_facing_hit(
    call: Any,
    scene: int,
    f: NDArray[np.float32],
    w: NDArray[np.uint32],
    o: tuple[np.float32, np.float32, np.float32],
    d: tuple[np.float32, np.float32, np.float32],
    limit: np.float32,
    normal: tuple[float, float, float],
    skip_backfaces: bool,
    step: np.float32,
) -> tuple[int, np.float32, np.float32, np.float32, bool]:
    """The ray's first answer, asked of Embree a ray at a time, and `_past_back_faces` from it
    where back faces are skipped."""
    prim, t, u, v, gx, gy, gz = intersect_one(call, scene, f, w, o, d, limit)
    if not skip_backfaces:
        return prim, t, u, v, False
    return _past_back_faces(call, scene, f, w, o, d, limit, normal, step, prim, t, u, v, gx, gy, gz)


@numba.njit(nogil=True)
def _trace_samples(
    call: Any,
    scene: int,
    positions: NDArray[np.float64],
    normals: NDArray[np.float64],
    faces: NDArray[np.int64],
    face: NDArray[np.int64],
    bary: NDArray[np.float64],
    centre: NDArray[np.float64],
    offset: float,
    front: np.float32,
    back: np.float32,
    skip_backfaces: bool,
    point: NDArray[np.float64],
    normal: NDArray[np.float64],
    hit: NDArray[np.int64],
    signed: NDArray[np.float64],
    uv: NDArray[np.float64],
    backface_only: NDArray[np.bool_],
) -> int:
    """`_trace_samples_packets` a ray at a time: the reference it is tested against (bake traces
    in packets only)."""
    f, w = ray_words()
    step = np.float32(offset)
    nudge = np.float32(1.0 + 1e-6)
    missed = 0
    for i in range(face.shape[0]):
        px, py, pz, nx, ny, nz = _sample_point(positions, normals, faces, face[i], bary[i, 0], bary[i, 1], bary[i, 2])
        point[i, 0], point[i, 1], point[i, 2] = px, py, pz
        normal[i, 0], normal[i, 1], normal[i, 2] = nx, ny, nz
        n = (nx, ny, nz)
        o, d = _sample_ray(px, py, pz, nx, ny, nz, offset, False, centre)
        ahead, ta, ua, va, skipped_ahead = _front_facing_hit(call, scene, f, w, o, d, front, n, skip_backfaces, step)
        limit = back
        if ahead >= 0:
            limit = min(limit, np.float32(np.float32(abs(np.float32(ta - step)) + step) * nudge))
        o, d = _sample_ray(px, py, pz, nx, ny, nz, offset, True, centre)
        behind, tb, ub, vb, skipped_behind = _front_facing_hit(call, scene, f, w, o, d, limit, n, skip_backfaces, step)
        missed += _keep_nearer(
            i, offset, (ahead, ta, ua, va, skipped_ahead), (behind, tb, ub, vb, skipped_behind),
            hit, signed, uv, backface_only,
        )  # fmt: skip
    return missed


def test_rays_in_packets_answer_as_rays_one_at_a_time():
    # The bake traces each PACKET neighbouring samples' rays together (rtcIntersect16), and a ray
    # that meets a back face goes on alone: the same answers as the samples traced one by one.
    from bake.maps.baking import _trace_samples_packets

    dense, low = _thin_part_scene()
    torus = shapes.bumpy_torus(faces=20_000)
    torus_low = unwrap(simplify(torus, target_faces=500).mesh, size_px=128).mesh
    for dense_mesh, low_mesh, skip in ((dense, low, True), (dense, low, False), (torus, torus_low, True)):
        low_mesh = with_smooth_normals(low_mesh)
        scene = build_scene(with_smooth_normals(dense_mesh))
        samples = texel_samples(low_mesh, size_px=64, samples=4)
        r = len(samples.face) - 5  # not a whole number of packets
        answers = []
        for trace, calls in (
            (_trace_samples, (scene.embree.kernel()[0],)),
            (_trace_samples_packets, (scene.embree.kernel()[0], scene.embree.packet_kernel()[0])),
        ):
            out = (np.zeros((r, 3)), np.zeros((r, 3)), np.zeros(r, np.int64), np.zeros(r), np.zeros((r, 2)))
            backface_only = np.zeros(r, np.bool_)
            missed = trace(
                *calls, scene.embree.kernel()[1], low_mesh.positions, low_mesh.normals, low_mesh.faces,
                samples.face[:r], samples.barycentric[:r], scene.centre, 1e-4, np.float32(0.05), np.float32(0.05),
                skip, *out, backface_only,
            )  # fmt: skip
            answers.append((missed, *out, backface_only))
        assert (answers[0][3] >= 0).mean() > 0.9
        for one, packet in zip(*answers, strict=True):
            assert np.array_equal(one, packet)


def test_texels_that_meet_only_back_faces_are_counted():
    import trimesh

    dense, low = _thin_part_scene()
    slab = trimesh.creation.box(extents=(0.4, 0.4, 0.002))
    slab.apply_translation((0.5, 0.5, 0.005))
    # Only the slab, within reach of the rays above but not its top: its underside alone.
    only = with_smooth_normals(Mesh(np.asarray(slab.vertices, np.float64), np.asarray(slab.faces, np.int64)))
    samples = texel_samples(low, size_px=64)
    maps = bake_maps(build_scene(only), low, samples, max_front=0.0055, max_back=0.0055)
    # Nothing front-facing is in reach anywhere; under the slab (0.4 x 0.4 of the square) the
    # rays met its underside, and those texels are counted.
    assert not maps.covered.any()
    assert 0.14 < maps.backface_only_texels / maps.in_atlas.sum() < 0.18


def _torus_in_an_open_box():
    """The bumpy torus (R 1, r 0.4, lying in z = 0) standing on the floor of an open box that
    reaches above it: real occlusion beneath and beside the ring, open sky above."""
    torus = with_smooth_normals(shapes.bumpy_torus(faces=60_000))
    corners = np.array([[x, y, z] for z in (-0.45, 0.8) for y in (-1.6, 1.6) for x in (-1.6, 1.6)], np.float64)
    # Floor and four walls (no lid), wound to face inward; 0..3 the bottom corners, 4..7 the top.
    box = np.array(
        [[0, 1, 3], [0, 3, 2], [0, 4, 5], [0, 5, 1], [1, 5, 7], [1, 7, 3], [3, 7, 6], [3, 6, 2], [2, 6, 4], [2, 4, 0]]
    )
    positions = np.concatenate([torus.positions, corners])
    faces = np.concatenate([torus.faces, box + torus.vertex_count])
    return with_smooth_normals(Mesh(positions, faces)), torus


def _reference_ao(scene, points, normals, distance, rays, seed):
    """Plain Monte Carlo AO, apart from bake.maps.ao: independent uniform cosine-weighted
    directions (numpy's generator, not the Hammersley set), about the analytic normal."""
    rng = np.random.default_rng(seed)
    out = np.zeros(len(points))
    for start in range(0, len(points), 256):
        p, n = points[start : start + 256], normals[start : start + 256]
        k = len(p)
        u1, u2 = rng.random((k, rays)), rng.random((k, rays))
        r, phi = np.sqrt(u1), 2 * np.pi * u2
        local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u1)], axis=2)
        helper = np.where(np.abs(n[:, 2:3]) < 0.9, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
        t = np.cross(helper, n)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        b = np.cross(n, t)
        d = local[..., 0:1] * t[:, None] + local[..., 1:2] * b[:, None] + local[..., 2:3] * n[:, None]
        o = (p + n * 1e-5 * 4.5)[:, None, :] - scene.centre
        hit = scene.embree.run(
            np.ascontiguousarray(np.broadcast_to(o, d.shape).reshape(-1, 3), np.float32),
            np.ascontiguousarray(d.reshape(-1, 3), np.float32),
            dists=np.full(k * rays, distance, np.float32),
            query="OCCLUDED",
        )
        out[start : start + 256] = (np.asarray(hit).reshape(k, rays) == -1).mean(axis=1)
    return out


def test_ambient_occlusion_matches_a_monte_carlo_reference():
    # The bound: 256 rays against 4,096 per point, mean error <= 0.01, p95 <= 0.03
    # (Blender 5.0.1 on the same kind of check: mean 0.0063, p95 0.0166).
    dense, torus = _torus_in_an_open_box()
    bumps = shapes.TorusBumps()
    low = unwrap(simplify(torus, target_faces=2000).mesh, size_px=128, padding_px=2).mesh
    samples = texel_samples(low, size_px=128, samples=1)
    scene = build_scene(dense)
    maps = bake_maps(
        scene,
        low,
        samples,
        max_front=0.05,
        max_back=0.05,
        maps=("ao",),
        ao_rays=256,
        ao_distance=1.0,
        keep_hit_points=True,
    )
    covered = np.flatnonzero(maps.covered.reshape(-1))
    pick = np.random.default_rng(1).choice(covered, size=min(1500, len(covered)), replace=False)
    points = maps.hit_points.reshape(-1, 3)[pick]
    reference = _reference_ao(scene, points, shapes.torus_truth(bumps, points), 1.0, 4096, seed=7)
    baked = maps.ao.reshape(-1)[pick]
    error = np.abs(baked - reference)
    mean, p95 = float(error.mean()), float(np.percentile(error, 95))
    print(f"AO against 4,096-ray Monte Carlo: mean |error| {mean:.4f}, p95 {p95:.4f}; AO {reference.min():.2f}..1")
    assert reference.min() < 0.6  # the box does occlude
    assert mean <= 0.01 and p95 <= 0.03


def test_ambient_occlusion_is_deterministic_for_any_thread_count():
    dense, torus = _torus_in_an_open_box()
    low = unwrap(simplify(torus, target_faces=500).mesh, size_px=64, padding_px=2).mesh
    samples = texel_samples(low, size_px=64, samples=4)
    scene = build_scene(dense)
    one, two = (
        bake_maps(scene, low, samples, max_front=0.05, max_back=0.05, maps=("ao",), ao_rays=8, threads=t).ao
        for t in (1, 2)
    )
    assert np.array_equal(one, two)


def test_maps_are_the_same_for_any_chunking_of_the_rows(monkeypatch):
    # The workers take runs of whole texel rows of about CHUNK samples, each gathering its own
    # samples (TexelSamples.rows); ao seeds each sample's rays by its index in the whole bake.
    import bake.maps.baking as baking

    dense, torus = _torus_in_an_open_box()
    low = unwrap(simplify(torus, target_faces=500).mesh, size_px=64, padding_px=2).mesh
    samples = texel_samples(low, size_px=64, samples=4)
    scene = build_scene(dense)
    maps = ("normal_ts", "height", "ao")
    whole = bake_maps(scene, low, samples, max_front=0.05, max_back=0.05, maps=maps, ao_rays=8)
    for chunk in (1, 300):  # a row a chunk; a few rows
        monkeypatch.setattr(baking, "CHUNK", chunk)
        rows = bake_maps(scene, low, samples, max_front=0.05, max_back=0.05, maps=maps, ao_rays=8)
        assert all(np.array_equal(whole.images[name], rows.images[name]) for name in maps), chunk
        assert np.array_equal(whole.covered, rows.covered) and np.array_equal(whole.in_atlas, rows.in_atlas)


def test_ambient_occlusion_counts_the_rays_bent_normal_reads():
    # ao makes its rays as it traces them, a sample's at a time in packets; bent_normal reads the
    # same rays from arrays (occlusion_batches): the same open fractions to the bit, for ray
    # counts that fill whole packets and ones that do not.
    from bake.maps.ao import KIND, occlusion_batches
    from bake.maps.baking import _trace
    from bake.maps.kind import Chunk, SampleOptions
    from bake.mesh import diagonal

    dense, torus = _torus_in_an_open_box()
    low = with_smooth_normals(unwrap(simplify(torus, target_faces=500).mesh, size_px=64, padding_px=2).mesh)
    samples = texel_samples(low, size_px=64, samples=4)
    scene = build_scene(dense)
    traced = _trace(scene, low, samples.face, samples.barycentric, 0.05, 0.05, 1e-5)
    assert (traced.face >= 0).mean() > 0.9
    for rays in (8, 16, 20):
        options = SampleOptions(ao_rays=rays, ao_distance=1.0, diagonal=diagonal(dense))
        chunk = Chunk(
            samples.texel, samples.face, samples.barycentric, traced.point, traced.normal, traced.face,
            traced.signed, traced.uv, dense, low, None, scene, options, first_sample=3,
        )  # fmt: skip
        made = np.zeros((64 * 64, 1))
        KIND.accumulate(chunk, made)
        read = np.zeros((64 * 64, 1))
        for picked, _, occluded in occlusion_batches(chunk):
            for j, i in enumerate(picked):
                read[samples.texel[i], 0] += int((occluded[j * rays : (j + 1) * rays] == -1).sum()) / rays
        assert np.array_equal(made, read)
        hits = np.bincount(samples.texel[traced.face >= 0], minlength=64 * 64)
        assert 0.0 < made[hits > 0, 0].sum() < hits.sum()  # some rays open, some blocked


def _coloured_torus(faces: int = 100_000) -> Mesh:
    """The bumpy torus with smooth per-vertex colours (linear light), a few cycles round it."""
    torus = with_smooth_normals(shapes.bumpy_torus(faces=faces))
    p = torus.positions
    rgb = 0.5 + 0.45 * np.sin(np.stack([3 * p[:, 0], 2 * p[:, 1] + 1, 4 * p[:, 2] + 2], axis=1))
    return replace(torus, colors=np.concatenate([rgb, np.ones((len(p), 1))], axis=1))


def test_base_color_is_the_colour_interpolated_at_the_hit():
    # The bound: p99 <= 1 level (8-bit sRGB) against the dense mesh's vertex colours
    # interpolated at the true hit (Blender 5.0.1 on such a check: 0.52 levels).
    from bake.io import to_srgb

    dense = _coloured_torus()
    written, near = base_color_at_hits(dense, faces=2000, size_px=256)
    # The true hit's colour, found apart from the bake's rays: the nearest surface point.
    truth = (dense.colors[dense.faces[near.face]] * near.barycentric[:, :, None]).sum(axis=1)
    error = np.abs(written - to_srgb(truth[:, :3]) * 255)
    p99 = float(np.percentile(error, 99))
    print(f"base colour against the colours at the hit: p99 {p99:.2f} levels, max {error.max():.2f}")
    assert p99 <= 1.0


def test_base_color_needs_colours_and_is_written_as_srgb(tmp_path, capsys):
    import trimesh

    from bake.cli.main import main
    from bake.io import read_image, to_srgb

    dense = _coloured_torus(faces=20_000)
    rgba8 = np.rint(np.concatenate([to_srgb(dense.colors[:, :3]), dense.colors[:, 3:]], axis=1) * 255)
    path = tmp_path / "coloured.ply"
    trimesh.Trimesh(dense.positions, dense.faces, vertex_colors=rgba8.astype(np.uint8), process=False).export(path)
    out = tmp_path / "out"
    args = ["--faces", "800", "--size", "64", "--samples", "1", "--padding", "2", "--quiet"]
    assert main(["run", str(path), "--out", str(out), "--maps", "base_color", *args]) == 0
    png = read_image(out / "base_color.png")
    assert png.shape == (64, 64, 3)  # opaque colours: RGB
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["outputs"]["base_color.png"]["channels"] == "RGB"
    plain = tmp_path / "plain.obj"
    write_obj(plain, shapes.bumpy_torus(faces=2000))
    assert main(["run", str(plain), "--out", str(tmp_path / "o2"), "--maps", "base_color", *args]) == 3
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"bake: error: {plain}: `base_color` needs the dense mesh's colours")
    assert not (tmp_path / "o2").exists()


def test_base_color_from_a_texture_is_the_texture_at_the_hit(tmp_path):
    # The bound: p99 <= 2 levels against the texture sampled at the true hit (an OBJ +
    # MTL with analytic UVs and a procedural texture).
    from bake.io import load_clean, to_srgb

    dense, _ = load_clean(textured_torus(tmp_path))
    assert dense.materials and dense.materials[0].base_color_texture == (tmp_path / "colour.png").resolve()
    dense = with_smooth_normals(dense)
    written, near = base_color_at_hits(dense, faces=2000, size_px=256)
    uv = uv_at(dense, near)
    truth = to_srgb(procedural(uv[:, 0], uv[:, 1])) * 255
    error = np.abs(written - truth)
    p99 = float(np.percentile(error, 99))
    print(f"base colour from a texture against the texture at the hit: p99 {p99:.2f} levels, max {error.max():.2f}")
    assert p99 <= 2.0


def test_a_texture_baked_smaller_is_filtered_not_aliased(tmp_path):
    # A fine checkerboard (a 4 px check in a 1024 px texture) baked into a 64 px map: point
    # sampling would give black or white texels; the footprint's mip level gives their mean.
    from bake.io import load_clean, write_png8_srgb

    path = textured_torus(tmp_path, faces=20_000)
    check = ((np.arange(1024)[:, None] // 4 + np.arange(1024)[None, :] // 4) % 2).astype(np.float64)
    write_png8_srgb(tmp_path / "colour.png", np.repeat(check[:, :, None], 3, axis=2))
    dense = with_smooth_normals(load_clean(path)[0])
    low = unwrap(simplify(dense, target_faces=500).mesh, size_px=64, padding_px=2).mesh
    maps = bake_maps(
        build_scene(dense), low, texel_samples(low, size_px=64), max_front=0.05, max_back=0.05, maps=("base_color",)
    )
    grey = maps.base_color[maps.covered][:, 0]
    assert abs(float(np.median(grey)) - 0.5) < 0.05 and np.percentile(np.abs(grey - 0.5), 95) < 0.15


@pytest.mark.parametrize(
    ("x", "height", "found"),
    [(0.5, 0.002, True), (0.5, 0.5, False), (1.001, 0.002, False)],
    ids=["over the plane", "too far", "beside its border"],
)
def test_a_sample_whose_rays_pass_beside_the_dense_surface_takes_its_nearest_point(x, height, found):
    # The dense mesh is the unit square at z = 0; the low-poly is a small wall `height` above it
    # whose normals run along +x: no ray along them meets the plane at any distance. Within the
    # ray limit, the nearest point of the plane is the hit, unless it lies on the plane's border
    # (a hole's rim, a sample over the hole): then, as when it is too far, a miss stays a miss.
    dense = with_smooth_normals(shapes.plane(cells=4))
    wall = np.array([[x, 0.2, height], [x, 0.8, height], [x, 0.5, height + 0.001]])
    low = with_smooth_normals(Mesh(wall, np.array([[0, 1, 2]]), uvs=np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]])))
    samples = texel_samples(low, size_px=16)
    scene = build_scene(dense)
    maps = bake_maps(scene, low, samples, max_front=0.01, max_back=0.01, retry_distance=0.1, maps=("height",))
    count = len(samples.face)
    assert maps.retried_samples == count and maps.found_on_retry == 0
    if found:
        assert maps.found_by_nearest == count and maps.missed_samples == 0
        # The plane point straight below, at the sample's height above it.
        assert np.allclose(np.abs(maps.height[maps.covered]), height, atol=0.0011)
    else:
        assert maps.found_by_nearest == 0 and maps.missed_samples == count
    # The refusal counts the samples given their nearest point: they found nothing along their rays.
    with pytest.raises(MissError):
        bake_maps(scene, low, samples, max_front=0.01, max_back=0.01, retry_distance=0.1, max_miss_fraction=0.5)


def test_unit_pngs_read_back_as_numpy_normalises_them_to_the_bit(tmp_path):
    # read_unit_png's numba loop replaced numpy's expression; the same float32 vectors, the
    # zero vector of a mid-grey texel and the flipped green included.
    from bake.io import read_image, write_png16
    from bake.maps.unit import read_unit_png

    rng = np.random.default_rng(8)
    image = rng.random((64, 64, 3)).astype(np.float32)
    image[0, :4] = 0.5  # rgb = 0.5: the zero vector
    image[1, :4] = [0.0, 1.0, 0.0]
    write_png16(tmp_path / "n.png", image, scale=1.0, offset=0.0)
    for flip in (False, True):
        img = read_image(tmp_path / "n.png")[:, :, :3] * 2.0 - 1.0
        if flip:
            img[..., 1] *= -1.0
        expected = (img / np.maximum(np.linalg.norm(img, axis=2, keepdims=True), 1e-12)).astype(np.float32)
        assert np.array_equal(read_unit_png(tmp_path / "n.png", flip_green=flip), expected), flip


def _sphere(subdivisions: int, radius: float = 1.0) -> Mesh:
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return Mesh(np.asarray(sphere.vertices, np.float64), np.asarray(sphere.faces, np.int64))


def test_rays_through_a_hole_in_the_dense_mesh_to_a_far_wall_are_misses(tmp_path):
    # A shell with a hole over an inner ball, baked onto a closed sphere: the pilots over the
    # hole met the ball a quarter of the radius in, the ray limit went to its cap, and those
    # texels took the ball for their surface (the Stanford bunny's open base: 457 texels tilted
    # more than 60 degrees, its height range blown to the limit).
    from bake.pipeline import bake_onto
    from bake.settings import BakeSettings

    shell = _sphere(5)
    centre = shell.positions[shell.faces].mean(axis=1)
    cap = centre[:, 2] > np.cos(np.radians(10)) * np.linalg.norm(centre, axis=1)  # a 10-degree hole
    ball = _sphere(4, radius=0.75)
    faces = np.concatenate([shell.faces[~cap], ball.faces + shell.vertex_count])
    write_obj(tmp_path / "dense.obj", Mesh(np.concatenate([shell.positions, ball.positions]), faces))
    low = unwrap(_sphere(3), size_px=256).mesh
    write_obj(tmp_path / "low.obj", low)
    settings = BakeSettings(size_px=256, samples=1, maps=("normal_ts", "height"))
    manifest = bake_onto(tmp_path / "dense.obj", tmp_path / "low.obj", tmp_path / "out", settings).manifest
    rays = manifest["rays"]
    assert rays["derived_from"]["through_holes"] > 0 and rays["found_on_retry"] == 0
    low_end, high_end = manifest["height_range"]
    assert low_end > -0.02 and high_end < 0.02  # the ball lies 0.25 in: no texel reaches it
    assert rays["missed"] > 0  # the texels over the hole: the low-poly's own flat values
