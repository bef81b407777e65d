"""Shared helpers: the shared mesh folder, angular error, small baked scenes."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from bake.io import write_obj
from bake.mesh import Mesh
from fixtures import shapes

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


# The Khronos glTF-Validator, as `make validator` installs it (npm).
VALIDATOR = Path(__file__).resolve().parents[1] / ".cache" / "node" / "node_modules" / "gltf-validator"


def validator_node() -> str:
    """Node.js, where the glTF-Validator is installed beside it; skips the calling test otherwise."""
    node = shutil.which("node")
    if node is None or not VALIDATOR.is_dir():
        pytest.skip("the glTF-Validator is not installed (make validator: Node.js and npm)")
    return node


def khronos_issues(*paths: Path) -> list[dict]:
    """The glTF-Validator's `issues` report of each file (numErrors, numWarnings, numInfos,
    messages), all in one Node.js process; skips the calling test where it is not installed."""
    script = (
        "const v = require(process.argv[1]); const fs = require('fs');"
        "Promise.all(process.argv.slice(2).map(p => v.validateBytes(new Uint8Array(fs.readFileSync(p)))))"
        ".then(rs => console.log(JSON.stringify(rs.map(r => r.issues))))"
        ".catch(e => { console.error(String(e)); process.exit(2); });"
    )
    command = [validator_node(), "-e", script, str(VALIDATOR), *map(str, paths)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def shared_mesh(name: str) -> Path:
    """Path of a mesh in ../shared/meshes, or skip the test where that folder is absent."""
    path = SHARED / "meshes" / name
    if not path.is_file():
        pytest.skip(f"{path} not found (the shared mesh folder sits beside the checkout)")
    return path


def angle_deg(a: NDArray[np.floating], b: NDArray[np.floating]) -> NDArray[np.float64]:
    """Angle between rows, atan2(|a x b|, a . b): exact near 0, unlike arccos on float32."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(axis=-1)))


@pytest.fixture(scope="session")
def torus() -> Mesh:
    """The 20,000-face bumpy torus most stage and command tests bake (stages never modify it)."""
    return shapes.bumpy_torus(faces=20_000)


@pytest.fixture(scope="session")
def torus_obj(tmp_path_factory, torus) -> Path:
    """`torus` written as OBJ, once for the whole session."""
    path = tmp_path_factory.mktemp("in") / "torus.obj"
    write_obj(path, torus)
    return path


def split_into_sectors(mesh: Mesh, sectors: int) -> Mesh:
    """`mesh` with each vertex copied once per sector (by the angle of face centres around z)
    that uses it: the vertex list of an unwrapped, textured file, seams at every sector edge."""
    centre = mesh.positions[mesh.faces].mean(axis=1)
    sector = (np.floor((np.arctan2(centre[:, 1], centre[:, 0]) + np.pi) / (2 * np.pi) * sectors) % sectors).astype(
        np.int64
    )
    keys = mesh.faces * sectors + sector[:, None]
    unique, inverse = np.unique(keys.ravel(), return_inverse=True)
    return Mesh(positions=mesh.positions[unique // sectors], faces=inverse.reshape(-1, 3))


def base_color_at_hits(dense: Mesh, *, faces: int, size_px: int):
    """Bake `base_color` of `dense` (smooth normals) onto its `faces`-face simplification at
    `size_px`, one sample per texel; returns (the covered texels' 8-bit sRGB levels as written,
    the nearest dense point to each of their hits: `bake.nearest.Closest`), so a test can
    compare the bake with the truth at the hit, found apart from the bake's rays."""
    from bake.io import to_srgb
    from bake.maps import bake_maps
    from bake.nearest import closest_points
    from bake.raycast import build_scene
    from bake.simplify import simplify
    from bake.texels import texel_samples
    from bake.unwrap import unwrap

    low = unwrap(simplify(dense, target_faces=faces).mesh, size_px=size_px, padding_px=2).mesh
    samples = texel_samples(low, size_px=size_px, samples=1)
    maps = bake_maps(
        build_scene(dense), low, samples, max_front=0.05, max_back=0.05, maps=("base_color",), keep_hit_points=True
    )
    covered = maps.covered.reshape(-1)
    near = closest_points(maps.hit_points.reshape(-1, 3)[covered], dense)
    written = np.rint(to_srgb(maps.base_color.reshape(-1, 4)[covered, :3]) * 255)
    return written, near


def uv_at(mesh: Mesh, near) -> NDArray[np.float64]:
    """(P, 2) `mesh`'s uvs interpolated at closest points (`bake.nearest.Closest`)."""
    assert mesh.uvs is not None
    return (mesh.uvs[mesh.faces[near.face]] * near.barycentric[:, :, None]).sum(axis=1)


def bilinear(texture: NDArray[np.floating], uv: NDArray[np.float64]) -> NDArray[np.float64]:
    """(P, C) bilinear lookups of an (H, W, C) texture at (P, 2) uvs, repeating, v = 1 the top
    row: written here, apart from bake.appearance's sampler."""
    texture = np.asarray(texture, np.float64)
    h, w = texture.shape[:2]
    x, y = (uv[:, 0] % 1) * w - 0.5, (1 - uv[:, 1] % 1) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]

    def at(yy: NDArray[np.int64], xx: NDArray[np.int64]) -> NDArray[np.float64]:
        return texture[yy % h, xx % w]

    return (
        at(y0, x0) * (1 - fx) * (1 - fy)
        + at(y0, x0 + 1) * fx * (1 - fy)
        + at(y0 + 1, x0) * (1 - fx) * fy
        + at(y0 + 1, x0 + 1) * fx * fy
    )


def procedural(u, v):
    """A smooth colour pattern over the UV square, linear light (periodic, so it wraps)."""
    return np.stack(
        [
            0.45 + 0.35 * np.sin(2 * np.pi * 3 * u),
            0.45 + 0.35 * np.cos(2 * np.pi * 2 * v),
            0.45 + 0.35 * np.sin(2 * np.pi * (u + v)),
        ],
        axis=-1,
    )


def textured_torus(folder, faces: int = 60_000, texture_px: int = 1024):
    """The bumpy torus with analytic UVs (theta, phi over 2 pi, split at both seams), written as
    OBJ + MTL + an sRGB PNG of `_procedural`."""
    from bake.io import write_png8_srgb

    torus = shapes.bumpy_torus(faces=faces)
    theta, phi = shapes.TorusBumps().params(torus.positions)
    corner_uv = np.stack([theta, phi], axis=1)[torus.faces] / (2 * np.pi) % 1.0  # (F, 3, 2)
    for axis in range(2):  # a face across a seam: its small coordinates go past 1
        span = corner_uv[:, :, axis].max(axis=1) - corner_uv[:, :, axis].min(axis=1)
        across = span > 0.5
        corner_uv[across, :, axis] += corner_uv[across, :, axis] < 0.5
    soup = Mesh(
        torus.positions[torus.faces].reshape(-1, 3),
        np.arange(3 * torus.face_count).reshape(-1, 3),
        uvs=corner_uv.reshape(-1, 2),
    )
    write_obj(folder / "textured.obj", soup, header="textured torus")
    texels = (np.arange(texture_px) + 0.5) / texture_px
    u, v = np.meshgrid(texels, 1.0 - texels)  # row 0 is v = 1
    write_png8_srgb(folder / "colour.png", procedural(u, v))
    (folder / "textured.mtl").write_text("newmtl skin\nKd 1 1 1\nmap_Kd colour.png\n")
    text = (folder / "textured.obj").read_text()
    (folder / "textured.obj").write_text("mtllib textured.mtl\nusemtl skin\n" + text)
    return folder / "textured.obj"
