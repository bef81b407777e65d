"""Image error between renders: FLIP (Andersson et al. 2020, flip-evaluator) and PSNR, over a mask.

Renders are linear RGB in [0, 1]; FLIP's LDR mode is given them as linear (inputsRGB=False).
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["ImageError", "image_error", "flip_map"]


@dataclass(frozen=True, slots=True)
class ImageError:
    flip_mean: float  # mean FLIP over the masked pixels, 0 = identical, 1 = as different as can be
    flip_p99: float
    psnr_db: float  # over the masked pixels, peak 1.0
    pixels: int


def flip_map(reference: NDArray[np.floating], test: NDArray[np.floating]) -> NDArray[np.float32]:
    """(H, W) per-pixel FLIP error of `test` against `reference`, both (H, W, 3) linear RGB."""
    import flip_evaluator

    error = flip_evaluator.evaluate(
        np.ascontiguousarray(reference, dtype=np.float32),
        np.ascontiguousarray(test, dtype=np.float32),
        "LDR",
        inputsRGB=False,
        applyMagma=False,
        computeMeanError=False,
    )[0]
    return np.asarray(error, dtype=np.float32).reshape(reference.shape[:2])


def image_error(reference: NDArray[np.floating], test: NDArray[np.floating], mask: NDArray[np.bool_]) -> ImageError:
    """FLIP and PSNR of `test` against `reference` over the pixels of `mask`."""
    error = flip_map(reference, test)[mask]
    diff = (np.asarray(reference, np.float64) - np.asarray(test, np.float64))[mask]
    mse = float((diff**2).mean()) if diff.size else 0.0
    return ImageError(
        flip_mean=float(error.mean()) if error.size else 0.0,
        flip_p99=float(np.percentile(error, 99)) if error.size else 0.0,
        psnr_db=float(10.0 * np.log10(1.0 / mse)) if mse > 0 else float("inf"),
        pixels=int(mask.sum()),
    )
