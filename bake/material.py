"""A material of the dense mesh, as its file gives it (an OBJ's MTL, a glTF's PBR material): kept
apart from the texture machinery (bake.appearance) so that the Mesh can name its materials
without it.

Its textures are kept by slot, glTF's names for what a texture holds:

- `base_color`: sRGB colour, alpha linear (MTL map_Kd; glTF baseColorTexture);
- `metallic_roughness`: linear, G = roughness, B = metallic (glTF metallicRoughnessTexture);
- `occlusion`: linear, R = occlusion (glTF occlusionTexture);
- `emissive`: sRGB colour (MTL map_Ke; glTF emissiveTexture);
- `normal`: linear, rgb = n * 0.5 + 0.5 in the surface's MikkTSpace frame, +Y up (MTL norm or
  map_Bump; glTF normalTexture);
- `opacity`: linear, the base colour's alpha is multiplied by it (MTL map_d: the file's alpha
  channel where it has one, else its first; glTF keeps alpha in baseColorTexture).

A texture is a file resolved inside the input's folder, or the pixels a file embeds (a GLB's
images: (H, W, C) encoded values in [0, 1]).
"""

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Material", "TEXTURE_SLOTS", "SRGB_SLOTS", "feeds"]

TEXTURE_SLOTS = ("base_color", "metallic_roughness", "occlusion", "emissive", "normal", "opacity")
# The slots whose texels are colours, encoded in sRGB (glTF 2.0, 3.9.2 and 3.9.5); the others hold
# data and are read as they are.
SRGB_SLOTS = ("base_color", "emissive")


@dataclass(frozen=True, slots=True)
class Material:
    name: str
    base_color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # linear RGBA factor
    # glTF's metallicFactor and roughnessFactor; None where the file has no metallic-roughness
    # model (an MTL), so that a `metallic_roughness` bake has nothing to read there.
    metallic: float | None = None
    roughness: float | None = None
    emissive: tuple[float, float, float] = (0.0, 0.0, 0.0)  # linear RGB factor
    occlusion_strength: float = 1.0  # glTF: occlusion = 1 + strength * (texel - 1)
    normal_scale: float = 1.0  # glTF: the texel's x and y are scaled by it
    # glTF's alphaMode: OPAQUE ignores the alpha; MASK cuts at alpha_cutoff; BLEND blends. An MTL's
    # d and texture alpha blend.
    alpha_mode: str = "BLEND"
    alpha_cutoff: float = 0.5
    double_sided: bool = False  # glTF's doubleSided: both sides drawn (an open surface's back too)
    # slot -> texture (a Path, or the pixels a file embeds). Compared by identity, not by value.
    textures: Mapping[str, Any] = field(default_factory=dict, compare=False)
    # slot -> why bake cannot read that part of the material faithfully (a bake of it is refused).
    unread: Mapping[str, str] = field(default_factory=dict)
    library: Path | None = None  # the MTL file it came from, for an OBJ's

    @property
    def base_color_texture(self) -> Path | None:
        """The base colour texture's file, when it is one."""
        texture = self.textures.get("base_color")
        return texture if isinstance(texture, Path) else None

    @property
    def base_color_pixels(self) -> Any:
        """The base colour texture's embedded pixels, when it is such."""
        texture = self.textures.get("base_color")
        return None if texture is None or isinstance(texture, Path) else texture


def feeds(materials: tuple[Material, ...], slot: str) -> bool:
    """Whether some material gives `slot` something of its own: a texture, or a factor that means
    something without one (a metallic-roughness model; an emissive colour; any base colour)."""
    for m in materials:
        if slot in m.textures or slot == "base_color":
            return True
        if slot == "metallic_roughness" and (m.metallic is not None or m.roughness is not None):
            return True
        if slot == "emissive" and any(e > 0.0 for e in m.emissive):
            return True
    return False
