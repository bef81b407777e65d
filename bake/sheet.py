"""One labelled sheet: the dense mesh, then the low-poly with each relief technique.

Drawn with matplotlib (Agg, no display); each panel's title carries its mean FLIP against the
dense render, and a FLIP heat map row shows where each technique differs.
"""

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bake.io import atomic_path, to_srgb
from bake.metrics import flip_map

__all__ = ["write_sheet"]


def write_sheet(
    path: str | os.PathLike[str],
    reference: NDArray[np.floating],
    mask: NDArray[np.bool_],
    panels: list[tuple[str, NDArray[np.floating], NDArray[np.bool_]]],
    *,
    title: str = "",
    reference_label: str = "dense (vertex normals)",
) -> dict[str, float]:
    """Write the sheet as PNG; return each panel's mean FLIP over the union of the two masks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = len(panels) + 1
    fig, axes = plt.subplots(2, columns, figsize=(2.6 * columns, 5.6), dpi=150)
    figures: dict[str, float] = {}
    axes[0, 0].imshow(to_srgb(reference), interpolation="lanczos")
    axes[0, 0].set_title(reference_label, fontsize=8)
    axes[1, 0].axis("off")
    image = None
    for c, (name, rgb, panel_mask) in enumerate(panels, start=1):
        union = mask | panel_mask
        error = flip_map(reference, rgb)
        figures[name] = float(error[union].mean()) if union.any() else 0.0
        axes[0, c].imshow(to_srgb(rgb), interpolation="lanczos")
        axes[0, c].set_title(f"low-poly: {name}\nmean FLIP {figures[name]:.4f}", fontsize=8)
        image = axes[1, c].imshow(np.where(union, error, 0.0), cmap="magma", vmin=0.0, vmax=1.0)
        axes[1, c].set_title("FLIP error", fontsize=8)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    if image is not None:
        fig.colorbar(image, ax=axes[1, :].tolist(), fraction=0.01, pad=0.01)
    if title:
        fig.suptitle(title, fontsize=9)
    path = Path(path)
    with atomic_path(path) as tmp:
        # A fixed creation-software stamp and no date keep the bytes reproducible.
        fig.savefig(tmp, format="png", metadata={"Software": "bake", "Creation Time": None})
    plt.close(fig)
    return figures
