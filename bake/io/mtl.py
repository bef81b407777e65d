"""Wavefront material libraries (MTL): the base colour an OBJ's materials give (Kd, d, map_Kd).

Other statements (Ka, Ks, Ns, illum, map_Bump, ...) are not baked yet and are said in a note.
A texture path resolves against the MTL's folder and must lie inside the OBJ's folder.
"""

from pathlib import Path

import numpy as np

from bake.errors import MeshError
from bake.io.images import from_srgb
from bake.material import Material

__all__ = ["read_mtl"]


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
        if key in ("Kd", "d"):
            try:
                values = [float(x) for x in rest]
            except ValueError:
                raise MeshError(f"{at}: `{key}` needs numbers, found {' '.join(rest)!r}") from None
            if len(values) != (3 if key == "Kd" else 1) or not all(np.isfinite(values)):
                raise MeshError(f"{at}: `{key}` needs {3 if key == 'Kd' else 1} finite numbers")
            current[key] = values
        elif key == "map_Kd":
            if not rest:
                raise MeshError(f"{at}: `map_Kd` names no file")
            if rest[0].startswith("-"):
                raise MeshError(f"{at}: map_Kd options ({rest[0]}) are not supported: give the file alone")
            target = (path.parent / " ".join(rest)).resolve()
            if not target.is_relative_to(root.resolve()):
                raise MeshError(f"{at}: map_Kd {' '.join(rest)!r} lies outside the mesh's folder: not read")
            if not target.is_file():
                raise MeshError(f"{at}: map_Kd {' '.join(rest)!r}: no such file")
            current["map_Kd"] = target
        else:  # Ka, Ks, Ns, illum, map_Bump, ...: not baked yet
            ignored.add(key)
    out = {}
    for name, fields in materials.items():
        kd = fields.get("Kd", [1.0, 1.0, 1.0])
        d = fields.get("d", [1.0])
        assert isinstance(kd, list) and isinstance(d, list)
        # Kd is a display colour, as artists pick it: decoded from sRGB like the texture.
        linear = from_srgb(np.asarray(kd, np.float32))
        texture = fields.get("map_Kd")
        out[name] = Material(
            name=name,
            base_color=(float(linear[0]), float(linear[1]), float(linear[2]), float(np.clip(d[0], 0.0, 1.0))),
            base_color_texture=texture if isinstance(texture, Path) else None,
        )
    notes = [f"{path}: {', '.join(sorted(ignored))} not read (only Kd, d and map_Kd are)"] if ignored else []
    return out, notes
