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

PANEL_IN = 2.2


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
    # Square panels PANEL_IN inches a side, packed with room for their two-line titles and the
    # colour bar at the right: matplotlib's default margins left the panels a third of the sheet.
    # Each line of the title past its first takes 0.17 inch more at the top.
    more = 0.17 * title.count("\n")
    width, height = PANEL_IN * columns + 0.7, 2 * PANEL_IN + 1.15 + more
    fig, axes = plt.subplots(2, columns, figsize=(width, height), dpi=150)
    fig.subplots_adjust(
        left=0.1 / width,
        right=1.0 - 0.6 / width,
        bottom=0.05 / height,
        top=1.0 - (0.7 + more) / height,
        wspace=0.05,
        hspace=0.2,
    )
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
        bottom = axes[1, -1].get_position()
        bar = fig.add_axes((bottom.x1 + 0.12 / width, bottom.y0, 0.12 / width, bottom.height))
        fig.colorbar(image, cax=bar)
        bar.tick_params(labelsize=7)
    if title:
        fig.suptitle(title, fontsize=9, y=1.0 - 0.12 / height, va="top")
    path = Path(path)
    with atomic_path(path) as tmp:
        # A fixed creation-software stamp and no date keep the bytes reproducible.
        fig.savefig(tmp, format="png", metadata={"Software": "bake", "Creation Time": None})
    plt.close(fig)
    return figures
