"""A material of the dense mesh, as its file gives it (OBJ's MTL so far): kept apart from the
texture machinery (bake.appearance) so that the Mesh can name its materials without it."""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Material"]


@dataclass(frozen=True, slots=True)
class Material:
    name: str
    base_color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # linear RGBA factor
    base_color_texture: Path | None = None  # sRGB colour texture, resolved inside the input's folder
    # Or the texture's pixels as a file embedded them (a GLB's images): (H, W, C) sRGB-encoded in
    # [0, 1], alpha linear. Compared by identity, not by value.
    base_color_pixels: Any = field(default=None, compare=False)
    # Why bake cannot read this material's colour faithfully (a `base_color` bake is refused).
    unread: str | None = None
