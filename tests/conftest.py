"""Shared helpers: the shared mesh folder, angular error, small baked scenes."""

from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from bake.io import write_obj
from bake.mesh import Mesh
from fixtures import shapes

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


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
