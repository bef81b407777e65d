"""The finished low-poly asset around the maps: the ORM texture glTF packs, low.glb's PBR
material and low.obj's material library (low.mtl).

- `orm.png` (8-bit linear RGB; R occlusion, G roughness, B metallic, glTF's channel layout) is
  written whenever metallic-roughness and an occlusion (`ao`, the dense mesh's `occlusion`, or
  both multiplied) are baked; low.glb then points its metallicRoughnessTexture and
  occlusionTexture at it.
- low.glb's material: baseColorTexture (with the dense materials' alpha mode where the map has
  alpha), metallicRoughnessTexture, normalTexture, occlusionTexture, emissiveTexture.
- low.mtl: map_Kd, map_Ke, norm and map_Bump (the normal map, as Blender's exporter writes it)
  for the maps that were baked.
"""

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake.io import write_png8_linear, write_text
from bake.material import Material
from bake.names import FIRST_TILE

__all__ = [
    "occlusion_of",
    "write_orm",
    "glb_texture_files",
    "glb_textures",
    "alpha_mode",
    "double_sided",
    "has_mtl",
    "write_mtl",
    "MTL_NAME",
    "tile_file",
    "mtl_names",
]

MTL_NAME = "low.mtl"
ORM_RECORD = {
    "map": "orm",
    "encoding": "8-bit linear, R = occlusion, G = roughness, B = metallic (glTF's occlusion and metallicRoughness)",
}


def occlusion_of(images: dict[str, NDArray[np.float32]]) -> tuple[NDArray[np.float32] | None, list[str]]:
    """The occlusion the asset carries: `ao` (the dense geometry's), `occlusion` (the dense
    materials' own, painted below that geometry), their product where both are baked."""
    names: list[str] = [n for n in ("ao", "occlusion") if n in images]
    if not names:
        return None, []
    product = np.ones_like(images[names[0]])
    for name in names:
        product *= images[name]
    return product, names


def tile_file(name: str, tile: int | None) -> str:
    """A map's file name in UDIM tile `tile` (counted from 0): `normal_ts.png` -> `normal_ts.1001.png`,
    the `<name>.<udim>.<ext>` that Mari, Substance and Blender read; `name` itself for None."""
    if tile is None:
        return name
    stem, dot, ext = name.rpartition(".")
    return f"{stem}.{FIRST_TILE + tile}{dot}{ext}"


def write_orm(stage: Path, images: dict[str, NDArray[np.float32]], tile: int | None = None) -> dict[str, Any] | None:
    """orm.png (of UDIM tile `tile`, see `tile_file`) from the padded maps, when
    metallic-roughness and an occlusion are both baked; returns its manifest record."""
    occlusion, sources = occlusion_of(images)
    if occlusion is None or "metallic_roughness" not in images:
        return None
    orm = images["metallic_roughness"].copy()
    orm[..., 0] = occlusion
    write_png8_linear(stage / tile_file("orm.png", tile), orm)
    return {**ORM_RECORD, "occlusion": " x ".join(sources)}


def glb_texture_files(stage: Path, normal_png: Path, tile: int | None = None) -> dict[str, Path]:
    """The written files low.glb embeds, by glTF slot: the first of each slot's files (of UDIM
    tile `tile`) that the bake wrote (the ORM texture serves two slots)."""
    files = {"normal": normal_png}
    for slot, names in (
        ("base_color", ["base_color.png"]),
        ("metallic_roughness", ["orm.png", "metallic_roughness.png"]),
        ("occlusion", ["orm.png", "ao.png", "occlusion.png"]),
        ("emissive", ["emissive.png"]),
    ):
        found = next((path for path in (stage / tile_file(f, tile) for f in names) if path.is_file()), None)
        if found is not None:
            files[slot] = found
    return files


def glb_textures(stage: Path, normal_png: Path, tile: int | None = None) -> dict[str, bytes]:
    """`glb_texture_files`' bytes (the ORM texture is embedded once: equal bytes)."""
    return {slot: path.read_bytes() for slot, path in glb_texture_files(stage, normal_png, tile).items()}


def alpha_mode(materials: tuple[Material, ...], has_alpha: bool) -> tuple[str, float]:
    """low.glb's alphaMode for a base colour map with or without alpha: MASK (with the cutoff)
    where every dense material that cuts does, BLEND otherwise."""
    if not has_alpha:
        return "OPAQUE", 0.5
    see_through = [m for m in materials if m.alpha_mode != "OPAQUE"]
    if see_through and all(m.alpha_mode == "MASK" for m in see_through):
        return "MASK", see_through[0].alpha_cutoff
    return "BLEND", 0.5


def double_sided(materials: tuple[Material, ...]) -> bool:
    """low.glb's doubleSided: where any dense material is (an open surface, a plate, a leaf),
    the one baked material draws both sides too."""
    return any(m.double_sided for m in materials)


DIRECTX_NOTE = (
    "normal_ts.png is baked -Y (DirectX); OBJ importers read +Y, so low.mtl leaves it out (low.glb embeds a +Y copy)"
)

# The maps low.mtl names, with its statements for each.
MTL_MAPS = {
    "base_color": ["map_Kd base_color.png"],
    "emissive": ["Ke 1 1 1", "map_Ke emissive.png"],
    "normal_ts": ["norm normal_ts.png", "map_Bump -bm 1 normal_ts.png"],
}


def has_mtl(maps: tuple[str, ...]) -> bool:
    """Whether low.obj gets a material library: some map it names is baked."""
    return any(name in MTL_MAPS for name in maps)


def mtl_names(tiles: int) -> list[str]:
    """low.mtl's material names: `baked`, or `baked_1001`, `baked_1002`, ... with UDIM tiles
    (an MTL file has no UDIM: each tile is a material of its own, as in low.glb)."""
    return ["baked"] if tiles == 1 else [f"baked_{FIRST_TILE + k}" for k in range(tiles)]


def write_mtl(stage: Path, maps: tuple[str, ...], tiles: int = 1, *, flip_green: bool = False) -> dict[str, Any]:
    """low.mtl naming the baked maps an OBJ user expects (`has_mtl`), a material per UDIM tile;
    returns its manifest record. With `flip_green` the normal map is DirectX's (-Y), which OBJ
    importers (Blender's) would read as +Y, green inverted: low.mtl leaves it out and says so."""
    named = [n for n in MTL_MAPS if n in maps and not (flip_green and n == "normal_ts")]
    lines = ["# bake: the low-poly's baked maps (low.obj's material)"]
    if flip_green and "normal_ts" in maps:
        lines.append(f"# {DIRECTX_NOTE}")
    for k, material in enumerate(mtl_names(tiles)):
        lines.append(f"newmtl {material}")
        lines.append("Kd 1 1 1" if "base_color" in maps else "Kd 0.8 0.8 0.8")
        for name in named:
            file = f"{name}.png"
            lines += [s.replace(file, tile_file(file, None if tiles == 1 else k)) for s in MTL_MAPS[name]]
    write_text(stage / MTL_NAME, "\n".join(lines) + "\n")
    record = {"content": "low.obj's material: " + ", ".join(named)}
    return record | ({"note": DIRECTX_NOTE} if flip_green and "normal_ts" in maps else {})
