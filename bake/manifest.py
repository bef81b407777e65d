"""manifest.json: what a bake read, did and wrote, for pipelines to read.

Everything in it is deterministic for the same inputs and settings except the
`seconds` block (wall times) and `rays.rays_per_second`.
"""

import json
import platform
from importlib import metadata
from typing import Any

from bake import __version__

__all__ = ["MANIFEST_SCHEMA", "versions", "manifest_text", "TANGENT_CONVENTION"]

MANIFEST_SCHEMA = 1

TANGENT_CONVENTION = {
    "basis": "MikkTSpace (Mikkelsen 2008), as Blender 5.0 computes it",
    "tangent": "per corner, follows +u; interpolated per pixel, not renormalised",
    "bitangent": "sign * cross(n, t) per pixel; sign from the interpolated corner signs",
    "normal": "the low-poly's interpolated smooth vertex normal (low.obj's vn)",
    "decode": "n_object = normalize(T * x + B * y + N * z)",
}


def versions() -> dict[str, str]:
    found = {"python": platform.python_version(), "bake": __version__}
    for package in ("numpy", "trimesh", "embreex", "xatlas", "fast-simplification", "OpenImageIO", "numba"):
        try:
            found[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            found[package] = "not installed"
    return found


def manifest_text(manifest: dict[str, Any]) -> str:
    return json.dumps(manifest, indent=2, sort_keys=False, allow_nan=False) + "\n"
