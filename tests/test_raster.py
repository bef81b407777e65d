"""The renders' camera samples rasterised: the faces and points Embree's camera rays hit, no cracks."""

import numpy as np
import pytest

from bake.mesh import Mesh, bounds, with_smooth_normals
from bake.raster import camera_samples
from bake.raycast import build_scene
from bake.render import Camera, _gbuffer, _trace_camera, frame
from fixtures import shapes


def _both(mesh: Mesh, camera: Camera, k: int) -> tuple[list[np.ndarray], tuple[np.ndarray, ...] | None]:
    """The camera's samples traced by Embree and rasterised: (face, u, v) each (None where the
    rasteriser declines)."""
    total = camera.size_px**2 * k * k
    traced = [np.zeros(total, np.int32), np.zeros(total, np.float32), np.zeros(total, np.float32)]
    _trace_camera(build_scene(mesh), camera, k, *traced)
    args = (camera.forward, camera.right, camera.up, float(camera.tan_half_fov), camera.size_px, k)
    return traced, camera_samples(mesh.positions, mesh.faces, np.asarray(camera.eye, np.float64), *args)


def _points(mesh: Mesh, face: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    corners = mesh.positions[mesh.faces[face]]
    u, v = u.astype(np.float64)[:, None], v.astype(np.float64)[:, None]
    return corners[:, 0] * (1 - u - v) + corners[:, 1] * u + corners[:, 2] * v


@pytest.mark.parametrize("faces", [20_000, 600])
@pytest.mark.parametrize("view", [(30.0, 25.0), (200.0, -40.0)])
def test_rasterised_samples_hit_what_the_camera_rays_hit(faces, view):
    mesh = shapes.bumpy_torus(faces=faces)
    camera = frame(*bounds(mesh.positions), azimuth_deg=view[0], elevation_deg=view[1], size_px=256, up="z")
    (face, u, v), drawn = _both(mesh, camera, 2)
    assert drawn is not None
    r_face, r_u, r_v = drawn
    hit = face >= 0
    assert hit.mean() > 0.15  # the view is of the mesh
    # The same face at all but a few samples of the 262,144 (ties on edges and grazing
    # silhouettes, decided in float32 by Embree and in float64 here).
    assert (face != r_face).sum() <= 10  # 1 to 4 here
    assert (hit != (r_face >= 0)).sum() <= 3  # 0 or 1
    assert np.all(r_u[r_face < 0] == 0) and np.all(r_v[r_face < 0] == 0)
    # And the same point: 0.0006-0.0008 of the samples' spacing at the 99.9th percentile, at most 0.014.
    same = hit & (face == r_face)
    gap = np.linalg.norm(
        _points(mesh, face[same], u[same], v[same]) - _points(mesh, face[same], r_u[same], r_v[same]), axis=1
    )
    spacing = 2 * np.linalg.norm(camera.eye - mesh.positions.mean(axis=0)) * camera.tan_half_fov / (2 * camera.size_px)
    assert np.percentile(gap, 99.9) < 0.005 * spacing and gap.max() < 0.1 * spacing


def test_a_surface_filling_the_view_leaves_no_sample_unhit():
    """A plane of many jittered triangles seen from close by covers every sample: watertight
    edges give none of them to no face, however the edges cross the samples."""
    n = 60
    grid = np.stack(np.meshgrid(np.linspace(-1, 1, n + 1), np.linspace(-1, 1, n + 1), indexing="ij"), axis=-1)
    inner = np.zeros_like(grid, dtype=bool)
    inner[1:-1, 1:-1] = True
    rng = np.random.default_rng(3)
    grid = grid + inner * rng.uniform(-0.4, 0.4, grid.shape) * (2 / n)
    positions = np.column_stack([grid.reshape(-1, 2), np.zeros((n + 1) ** 2)])
    ids = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = ids[:-1, :-1].ravel(), ids[1:, :-1].ravel(), ids[1:, 1:].ravel(), ids[:-1, 1:].ravel()
    mesh = Mesh(positions=positions, faces=np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]))
    # Looking down at the middle of the plane from above, close enough to see none of its edge.
    camera = frame(
        np.array([-0.2, -0.2, 0.0]), np.array([0.2, 0.2, 0.0]), azimuth_deg=0.0, elevation_deg=90.0, size_px=128, up="z"
    )
    args = (camera.forward, camera.right, camera.up, float(camera.tan_half_fov), 128, 3)
    drawn = camera_samples(positions, mesh.faces, np.asarray(camera.eye, np.float64), *args)
    assert drawn is not None
    face, u, v = drawn
    assert len(face) == 128 * 128 * 9 and np.all(face >= 0)
    assert np.all((u >= 0) & (v >= 0) & (u + v <= 1 + 1e-6))


def test_a_mesh_reaching_behind_the_eye_is_traced_instead():
    mesh = shapes.bumpy_torus(faces=2_000)
    lo, hi = bounds(mesh.positions)
    camera = frame(lo, hi, azimuth_deg=30.0, elevation_deg=20.0, size_px=64, up="z")
    # The eye moved into the torus's tube: some faces lie behind it, some in front.
    inside = Camera(
        eye=mesh.positions[mesh.faces[0]].mean(axis=0) - 1e-3 * camera.forward,
        forward=camera.forward,
        right=camera.right,
        up=camera.up,
        tan_half_fov=camera.tan_half_fov,
        size_px=64,
    )
    (face, u, v), drawn = _both(mesh, inside, 1)
    assert drawn is None
    surface = _gbuffer(with_smooth_normals(mesh), inside, 1)
    hit = np.flatnonzero(face >= 0)
    assert len(hit) > 0
    assert np.array_equal(surface.index, hit) and np.array_equal(surface.face, face[hit])
