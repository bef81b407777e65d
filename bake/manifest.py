"""manifest.json: what a bake read, did and wrote, for pipelines to read.

Everything in it is deterministic for the same inputs and settings except the
`seconds` block (wall times) and `rays.rays_per_second`.
"""

import json
import os
import platform
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bake import __version__
from bake.io import sha256, side_files
from bake.mesh import Cleaning, Mesh, Topology, bounds, topology

if TYPE_CHECKING:
    from bake.settings import BakeSettings

__all__ = [
    "MANIFEST_SCHEMA",
    "versions",
    "manifest_text",
    "TANGENT_CONVENTION",
    "input_record",
    "settings_record",
    "side_records",
]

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


def input_record(path: Path, mesh: Mesh, cleaning: Cleaning) -> dict[str, Any]:
    # The file's checksum on a thread of its own while the topology is found (hashlib lets go of
    # the GIL): a textured 10M-face OBJ's record 1.51 -> 0.89-0.94 s (checksum 0.51 s, topology 0.94).
    with ThreadPoolExecutor(1) as pool:
        checksum = pool.submit(sha256, path)
        beside = pool.submit(side_records, path, mesh)
        shape = topology(mesh)
        return _record(path, mesh, cleaning, checksum.result(), shape) | {"files": beside.result()}


def side_records(path: Path, mesh: Mesh) -> list[dict[str, str]]:
    """The other files the mesh was read from (its materials, textures, buffers), relative to
    its folder, with their checksums: a batch rebakes when one of them changes."""
    return [{"path": str(f), "sha256": sha256(path.parent / f)} for f in side_files(path, mesh)]


def _record(path: Path, mesh: Mesh, cleaning: Cleaning, checksum: str, shape: Topology) -> dict[str, Any]:
    return {
        "path": str(path),
        # The folder is read from anywhere (`bake render --grid`), not only where the bake ran.
        "absolute_path": str(Path(os.path.abspath(path))),
        "sha256": checksum,
        "faces": mesh.face_count + cleaning.degenerate_faces + cleaning.duplicate_faces,
        "vertices": mesh.vertex_count + cleaning.unreferenced_vertices,
        "dropped": {k: v for k, v in asdict(cleaning).items() if k != "notes"},
        # What the reader merged (objects, scene nodes) or ignored (lines, points, materials).
        "notes": list(cleaning.notes),
        "has_uvs": mesh.uvs is not None,
        "has_normals": mesh.normals is not None,
        "topology": asdict(shape),
        # Renders of the dense mesh and of the low-poly frame the same box, so cameras match.
        "bounds": [side.tolist() for side in bounds(mesh.positions)],
    }


def settings_record(settings: "BakeSettings") -> dict[str, Any]:
    record = asdict(settings)
    # "default": what the dense mesh feeds (the manifest's `maps` lists them), so that a batch's
    # up-to-date check compares what was asked for.
    record["maps"] = "default" if settings.maps is None else list(settings.maps)
    record.pop("threads")  # does not change the output
    record.pop("max_memory_gb")  # nor does the bound (a bake it refuses writes nothing)
    return record
