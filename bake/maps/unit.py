"""Reading maps back: unit vectors (16-bit PNG, rgb = n * 0.5 + 0.5, renormalised) and scalars
(the first channel of an EXR or PNG)."""

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.io import read_image
from bake.parallel import default_threads, even_spans, run_spans

__all__ = ["read_unit_png", "read_scalar"]


def read_scalar(path: Path) -> NDArray[np.float32] | None:
    """(S, S) the first channel of the image at `path` as stored; None if no file."""
    return read_image(path)[:, :, 0].copy() if path.is_file() else None


def read_unit_png(path: Path, *, flip_green: bool = False) -> NDArray[np.float32] | None:
    """(S, S, 3) unit vectors from `path`, green negated with `flip_green`; None if no file.

    Each texel as `t * 2 - 1` over its length (at least 1e-12), in float32 as numpy computes
    `img / np.maximum(np.linalg.norm(img, axis=2, keepdims=True), 1e-12)`, to the bit, in numba on
    every core: with numpy's temporaries a 2048 px map took 0.27-0.44 s to read, of which the
    file's decoding 0.15-0.18 s; now 0.18 s."""
    if not path.is_file():
        return None
    image = read_image(path)
    height, width = image.shape[:2]
    texels = image.reshape(height * width, image.shape[2])
    out = np.zeros((height * width, 3), np.float32)
    run_spans(
        lambda a, b: _unit_texels(texels, flip_green, out, a, b),
        even_spans(len(texels), 1 << 16),
        threads=default_threads(),
    )
    return out.reshape(height, width, 3)


@numba.njit(nogil=True, cache=True)
def _unit_texels(texels: NDArray[np.float32], flip_green: bool, out: NDArray[np.float32], a: int, b: int) -> None:
    """Rows a to b: the first three channels times 2 less 1 (green negated with `flip_green`),
    over sqrt((x * x + y * y) + z * z), every step in float32 as numpy takes it."""
    two, one, least = np.float32(2.0), np.float32(1.0), np.float32(1e-12)
    for j in range(a, b):
        x = texels[j, 0] * two - one
        y = texels[j, 1] * two - one
        z = texels[j, 2] * two - one
        if flip_green:
            y = -y
        length = np.sqrt((x * x + y * y) + z * z)
        if not (length >= least or np.isnan(length)):
            length = least
        out[j, 0], out[j, 1], out[j, 2] = x / length, y / length, z / length
