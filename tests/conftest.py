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
