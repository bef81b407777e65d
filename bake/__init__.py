"""bake: simplify a dense mesh and bake its lost detail into normal and height maps.

The Python API, for a pipeline that calls bake rather than the `bake` command:

    import bake

    result = bake.run("scan.obj", "out/scan", bake.BakeSettings(faces=5000, size_px=2048))
    result.manifest["low_poly"]["faces"]       # what manifest.json holds
    bake.bake_onto("sculpt.ply", "game.obj", "out/game", bake.BakeSettings(size_px=4096))
    bake.render_file("out/scan", "scan.png", technique="normal_ts")
    bake.compare_levels("scan.obj", "out/levels", bake.CompareSettings(faces=(10_000, 2_000)))
    bake.run_within("scan.obj", "out/fit", bake.BakeSettings(), max_flip=0.05)
    bake.run_batch(bake.discover(["scans/*.obj"]), "out/batch", workers=2)

Each name is loaded on first use, so `import bake` costs nothing until then. Every refused
input raises a `bake.BakeError` (or one of its kinds) with a one-line message.
"""

from importlib import import_module
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

# The public names and the module each comes from.
_API = {
    "BakeSettings": "bake.settings",
    "BakeResult": "bake.pipeline",
    "run": "bake.pipeline",
    "bake_onto": "bake.pipeline",
    "simplify_file": "bake.tools",
    "unwrap_file": "bake.tools",
    "render_file": "bake.tools",
    "CompareSettings": "bake.comparison",
    "compare_levels": "bake.comparison",
    "run_within": "bake.search",
    "Job": "bake.batch",
    "discover": "bake.batch",
    "load_config": "bake.batch",
    "run_batch": "bake.batch",
    "BakeError": "bake.errors",
    "MeshError": "bake.errors",
    "UVError": "bake.errors",
    "MissError": "bake.errors",
    "TearError": "bake.errors",
    "DependencyError": "bake.errors",
}

__all__ = [
    "__version__",
    "BakeSettings",
    "BakeResult",
    "run",
    "bake_onto",
    "simplify_file",
    "unwrap_file",
    "render_file",
    "CompareSettings",
    "compare_levels",
    "run_within",
    "Job",
    "discover",
    "load_config",
    "run_batch",
    "BakeError",
    "MeshError",
    "UVError",
    "MissError",
    "TearError",
    "DependencyError",
]

if TYPE_CHECKING:
    from bake.batch import Job, discover, load_config, run_batch
    from bake.comparison import CompareSettings, compare_levels
    from bake.errors import BakeError, DependencyError, MeshError, MissError, TearError, UVError
    from bake.pipeline import BakeResult, bake_onto, run
    from bake.search import run_within
    from bake.settings import BakeSettings
    from bake.tools import render_file, simplify_file, unwrap_file


def __getattr__(name: str) -> Any:
    if name not in _API:
        raise AttributeError(f"module 'bake' has no attribute {name!r}")
    value = getattr(import_module(_API[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
