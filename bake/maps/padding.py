"""Padding: every map grown outward from its charts, so bilinear filtering and mip-maps never
read the fill beyond them. Each ring takes the mean of its filled 8-neighbours (renormalised for
unit vectors); the rings come from one chessboard distance transform shared by all maps.
"""

import numpy as np
from numpy.typing import NDArray

from bake import _kernels

__all__ = ["dilate", "padding_rings"]


def padding_rings(covered: NDArray[np.bool_], padding_px: int) -> list[NDArray[np.int64]]:
    """Flat texel indices of each of the `padding_px` rings that grow outward from `covered`."""
    if padding_px <= 0:
        return []
    indices, starts = _kernels.chessboard_rings(covered, int(padding_px))
    rings = [indices[starts[k - 1] : starts[k]] for k in range(1, int(padding_px) + 1)]
    return [ring for ring in rings if ring.size]


def dilate(
    image: NDArray[np.float32],
    covered: NDArray[np.bool_],
    padding_px: int,
    *,
    renormalise: bool = False,
    rings: list[NDArray[np.int64]] | None = None,
    in_place: bool = False,
) -> NDArray[np.float32]:
    """Grow `image` outward from `covered` texels by `padding_px` rings.

    Each ring takes the mean of its already-filled 8-neighbours, so values flow
    outward from chart borders; texels further out keep their value. Pass the
    `padding_rings` of `covered` to share them between maps; `in_place` pads a
    float32 `image` itself instead of a copy.
    """
    img = image if in_place and image.dtype == np.float32 else np.array(image, dtype=np.float32, copy=True)
    view = img[:, :, None] if img.ndim == 2 else img
    filled = covered.copy()
    for indices in padding_rings(covered, padding_px) if rings is None else rings:
        _kernels.fill_ring(view, filled, indices, renormalise)
        filled.ravel()[indices] = True
    return img
