"""Reading maps back: unit vectors (16-bit PNG, rgb = n * 0.5 + 0.5, renormalised) and scalars
(the first channel of an EXR or PNG)."""

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bake.io import read_image

__all__ = ["read_unit_png", "read_scalar"]


def read_scalar(path: Path) -> NDArray[np.float32] | None:
    """(S, S) the first channel of the image at `path` as stored; None if no file."""
    return read_image(path)[:, :, 0].copy() if path.is_file() else None


def read_unit_png(path: Path, *, flip_green: bool = False) -> NDArray[np.float32] | None:
    """(S, S, 3) unit vectors from `path`, green negated with `flip_green`; None if no file."""
    if not path.is_file():
        return None
    img = read_image(path)[:, :, :3] * 2.0 - 1.0
    if flip_green:
        img[..., 1] *= -1.0
    return (img / np.maximum(np.linalg.norm(img, axis=2, keepdims=True), 1e-12)).astype(np.float32)
