"""Wavefront material libraries (MTL): what an OBJ's materials give: base colour (Kd, d, map_Kd,
and map_d's opacity), emission (Ke, map_Ke) and a tangent-space normal map (norm, or map_Bump as
exporters such as Blender's write normal maps; its -bm option is the normal scale).

Other statements (Ka, Ks, Ns, illum, ...) are not baked and are said in a note. A texture
path resolves against the MTL's folder and must lie inside the OBJ's folder.
"""

import os
from pathlib import Path

import numpy as np

from bake.errors import MeshError
from bake.io.images import from_srgb
from bake.material import Material

__all__ = ["read_mtl"]

# Texture statements and the material slot (bake.material.TEXTURE_SLOTS) each fills.
TEXTURES = {
    "map_Kd": "base_color",
    "map_Ke": "emissive",
    "norm": "normal",
    "map_Bump": "normal",
    "bump": "normal",
    "map_d": "opacity",
}


def _texture(at: str, key: str, rest: list[str], folder: Path, root: Path) -> tuple[Path, float | None]:
    """The texture file of a `map_*` statement (inside `root`), and its -bm scale if it gives one."""
    scale = None
    if key in ("norm", "map_Bump", "bump") and len(rest) >= 2 and rest[0] == "-bm":
        try:
            scale = float(rest[1])
        except ValueError:
            raise MeshError(f"{at}: `{key} -bm` needs a number, found {rest[1]!r}") from None
        rest = rest[2:]
    if not rest:
        raise MeshError(f"{at}: `{key}` names no file")
    if rest[0].startswith("-"):
        raise MeshError(f"{at}: {key} options ({rest[0]}) are not supported: give the file alone")
    target = (folder / " ".join(rest)).resolve()
    if not target.is_relative_to(root.resolve()):
        if Path(os.path.normpath(folder / " ".join(rest))).is_relative_to(os.path.normpath(root.absolute())):
            raise MeshError(
                f"{at}: {key} {' '.join(rest)!r} is a symbolic link to {target}, outside the mesh's folder: "
                "not read (copy the file in)"
            )
        raise MeshError(f"{at}: {key} {' '.join(rest)!r} lies outside the mesh's folder: not read")
    if not target.is_file():
        raise MeshError(f"{at}: {key} {' '.join(rest)!r}: no such file")
    return target, scale


def read_mtl(path: Path, root: Path, where: str) -> tuple[dict[str, Material], list[str]]:
    """The materials of an MTL file (Kd, d, map_Kd), and notes on what it does not read.

    Texture paths resolve against the MTL's folder and must lie inside `root` (the OBJ's
    folder); `where` names the OBJ line that asked for the file, for messages."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise MeshError(f"{where}: cannot read the material library {path.name}: {exc.strerror or exc}") from None
    materials: dict[str, dict[str, object]] = {}
    current: dict[str, object] | None = None
    ignored: set[str] = set()
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].split()
        if not line:
            continue
        at = f"{path}:{number}"
        key, rest = line[0], line[1:]
        if key == "newmtl":
            current = materials.setdefault(" ".join(rest), {})
            continue
        if current is None:
            raise MeshError(f"{at}: `{key}` before any `newmtl`")
        if key in ("Kd", "Ke", "d"):
            try:
                values = [float(x) for x in rest]
            except ValueError:
                raise MeshError(f"{at}: `{key}` needs numbers, found {' '.join(rest)!r}") from None
            if len(values) != (1 if key == "d" else 3) or not all(np.isfinite(values)):
                raise MeshError(f"{at}: `{key}` needs {1 if key == 'd' else 3} finite numbers")
            current[key] = values
        elif key in TEXTURES:
            current[TEXTURES[key]], scale = _texture(at, key, rest, path.parent, root)
            if scale is not None:
                current["bm"] = scale
        else:  # Ka, Ks, Ns, illum, ...: not baked
            ignored.add(key)
    out = {}
    for name, fields in materials.items():
        kd = fields.get("Kd", [1.0, 1.0, 1.0])
        d = fields.get("d", [1.0])
        # A map_Ke without Ke shines at its own colour (Blender's importer reads it so too).
        ke = fields.get("Ke", [1.0, 1.0, 1.0] if "emissive" in fields else [0.0, 0.0, 0.0])
        assert isinstance(kd, list) and isinstance(d, list) and isinstance(ke, list)
        # Kd and Ke are display colours, as artists pick them: decoded from sRGB like textures.
        linear = from_srgb(np.asarray(kd, np.float32))
        glow = from_srgb(np.asarray(ke, np.float32))
        scale = float(fields.get("bm", 1.0))  # type: ignore[arg-type]
        out[name] = Material(
            name=name,
            base_color=(float(linear[0]), float(linear[1]), float(linear[2]), float(np.clip(d[0], 0.0, 1.0))),
            emissive=(float(glow[0]), float(glow[1]), float(glow[2])),
            normal_scale=scale,
            textures={slot: fields[slot] for slot in TEXTURES.values() if slot in fields},
            library=path,
        )
    read = "Kd, Ke, d, map_Kd, map_Ke, map_d, norm and map_Bump"
    notes = [f"{path}: {', '.join(sorted(ignored))} not read (only {read} are)"] if ignored else []
    return out, notes
