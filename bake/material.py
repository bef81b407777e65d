"""A material of the dense mesh, as its file gives it (OBJ's MTL so far): kept apart from the
texture machinery (bake.appearance) so that the Mesh can name its materials without it."""

from dataclasses import dataclass
from pathlib import Path

__all__ = ["Material"]


@dataclass(frozen=True, slots=True)
class Material:
    name: str
    base_color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # linear RGBA factor
    base_color_texture: Path | None = None  # sRGB colour texture, resolved inside the input's folder
