"""How far a simplification is from the dense mesh: image error between renders and the
geometric distance between the two surfaces, and what a level costs a GPU.

Image error: FLIP (Andersson et al. 2020; bake.flip, flip-evaluator's numbers) and PSNR over a
mask. Renders are linear RGB in [0, 1]; FLIP's LDR mode takes them as linear (inputsRGB=False).

Geometric deviation: two-sided, from surface samples and exact point-to-surface distances
(Hausdorff and RMS, object units and fraction of the dense diagonal).
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bake.mesh import Mesh, diagonal, surface_samples

__all__ = [
    "ImageError",
    "image_error",
    "flip_mean",
    "flip_map",
    "deviation",
    "closest_distances",
    "gpu_bytes",
    "DEVIATION_SAMPLES",
]

# Surface samples on each mesh for its side of the deviation.
DEVIATION_SAMPLES = 100_000


@dataclass(frozen=True, slots=True)
class ImageError:
    flip_mean: float  # mean FLIP over the masked pixels, 0 = identical, 1 = as different as can be
    flip_p99: float
    psnr_db: float  # over the masked pixels, peak 1.0
    pixels: int


def flip_map(reference: NDArray[np.floating], test: NDArray[np.floating]) -> NDArray[np.float32]:
    """(H, W) per-pixel FLIP error of `test` against `reference`, both (H, W, 3) linear RGB:
    flip-evaluator's LDR-FLIP to the last bit, 13-14x faster (bake.flip)."""
    from bake.flip import flip_error

    return flip_error(reference, test)


# FLIP's widest filter at its default 67 pixels per degree reaches 10 px (the colour filters;
# the feature filters reach 9): beyond this margin around the mask, a pixel's error cannot
# change a masked one's, so FLIP runs on the mask's box and the margin only. The error over the
# mask is the same to the last bit as over the whole frame (tested); the armadillo covers 15 %
# of its 2048 px frame, whose FLIP (flip-evaluator's) took 7.9 s whole and 2.3 s cropped.
FLIP_MARGIN_PX = 32


def _around_mask(
    reference: NDArray[np.floating], test: NDArray[np.floating], mask: NDArray[np.bool_]
) -> tuple[NDArray[np.floating], NDArray[np.floating], NDArray[np.bool_]]:
    """The three cropped to the mask's box and FLIP_MARGIN_PX about it."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if not rows.size:
        return reference, test, mask
    box = (
        slice(max(0, rows[0] - FLIP_MARGIN_PX), rows[-1] + 1 + FLIP_MARGIN_PX),
        slice(max(0, cols[0] - FLIP_MARGIN_PX), cols[-1] + 1 + FLIP_MARGIN_PX),
    )
    return reference[box], test[box], mask[box]


def flip_mean(reference: NDArray[np.floating], test: NDArray[np.floating], mask: NDArray[np.bool_]) -> float:
    """`image_error(...).flip_mean` alone, for callers that read nothing else (bake lod's and
    the search's measurements): the armadillo's 2048 px view 0.136 s against 0.180 s with the
    percentile and PSNR, the same value."""
    reference, test, mask = _around_mask(reference, test, mask)
    error = flip_map(reference, test)[mask]
    return float(error.mean()) if error.size else 0.0


def image_error(reference: NDArray[np.floating], test: NDArray[np.floating], mask: NDArray[np.bool_]) -> ImageError:
    """FLIP and PSNR of `test` against `reference` over the pixels of `mask`."""
    reference, test, mask = _around_mask(reference, test, mask)
    error = flip_map(reference, test)[mask]
    # The masked pixels only, then in float64: the same differences as of the whole images.
    diff = np.asarray(reference)[mask].astype(np.float64) - np.asarray(test)[mask].astype(np.float64)
    mse = float((diff**2).mean()) if diff.size else 0.0
    return ImageError(
        flip_mean=float(error.mean()) if error.size else 0.0,
        flip_p99=float(np.percentile(error, 99)) if error.size else 0.0,
        psnr_db=float(10.0 * np.log10(1.0 / mse)) if mse > 0 else float("inf"),
        pixels=int(mask.sum()),
    )


def deviation(dense: Mesh, low: Mesh, *, samples: int = DEVIATION_SAMPLES, seed: int = 0) -> dict[str, float]:
    """Two-sided geometric deviation from surface samples: each side's samples' exact distances
    to the other surface; Hausdorff is the largest, RMS over both sides' samples."""
    rng = np.random.default_rng(seed)
    to_low = closest_distances(surface_samples(dense, samples, rng), low)
    to_dense = closest_distances(surface_samples(low, samples, rng), dense)
    diag = diagonal(dense)
    both = np.concatenate([to_low, to_dense])
    hausdorff, rms = float(both.max()), float(np.sqrt((both**2).mean()))
    return {
        "hausdorff": hausdorff,
        "rms": rms,
        "hausdorff_of_diagonal": hausdorff / diag,
        "rms_of_diagonal": rms / diag,
        "dense_to_low_max": float(to_low.max()),
        "low_to_dense_max": float(to_dense.max()),
        "samples_per_side": samples,
    }


def closest_distances(points: NDArray[np.float64], mesh: Mesh) -> NDArray[np.float64]:
    """(P,) exact distance from each point to the nearest point of `mesh`'s surface, by Embree's
    point query (bake.raycast.closest): the same distances, bit for bit, as the grid of
    `bake.nearest` gives, with no grid of a dense mesh's faces to build (the grid's cost grew
    with the faces: 4 s and more at 10M)."""
    from bake.raycast import build_scene, closest

    return closest(build_scene(mesh), points).distance


def gpu_bytes(vertices: int, faces: int, *, attributes_bytes: int) -> dict[str, int]:
    """Vertex and index buffer bytes: float32 attributes, 16-bit indices when they fit."""
    index = 2 if vertices <= 65_536 else 4
    return {"vertex_buffer": vertices * attributes_bytes, "index_buffer": faces * 3 * index}
