"""The library's import graph: no circles, imports inside functions included, and a command line
that answers `--help` without loading the numerical code."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import bake

LIBRARY = Path(bake.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(LIBRARY.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """The library modules `path` imports anywhere in its body (functions included; a block
    under `if TYPE_CHECKING:` is for the type checker only and is left out)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    typing_only = {
        id(node)
        for block in ast.walk(tree)
        if isinstance(block, ast.If) and isinstance(block.test, ast.Name) and block.test.id == "TYPE_CHECKING"
        for node in ast.walk(block)
    }
    found = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name in modules}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                # `from bake import pipeline` imports a module; `from bake import __version__` a name.
                child = f"{node.module}.{alias.name}"
                found.add(child if child in modules else node.module)
    return {m for m in found if m in modules}


def _graph() -> dict[str, set[str]]:
    paths = sorted(LIBRARY.rglob("*.py"))
    modules = {_module_name(p) for p in paths}
    return {_module_name(p): _imports(p, modules) - {_module_name(p)} for p in paths}


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every circle found by depth-first search, each as the modules along it."""
    found, state, stack = [], {}, []

    def visit(module: str) -> None:
        state[module] = "open"
        stack.append(module)
        for other in sorted(graph[module]):
            if state.get(other) == "open":
                found.append(stack[stack.index(other) :] + [other])
            elif other not in state:
                visit(other)
        stack.pop()
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module)
    return found


def test_the_import_walk_sees_imports_inside_functions():
    graph = _graph()
    # bake.pipeline imports bake.io.gltf inside a function only; the walk must count it.
    assert "bake.io.gltf" in graph["bake.pipeline"]
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]


def test_the_library_has_no_import_circles():
    circles = _circles(_graph())
    assert not circles, "import circles: " + "; ".join(" -> ".join(c) for c in circles)


def test_help_loads_no_numerical_code():
    probe = (
        "import sys\n"
        "from bake.cli.main import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in ('numba', 'embreex', 'scipy', 'trimesh', 'OpenImageIO') if m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert done.stdout.strip().splitlines()[-1] == "[]", done.stdout


def test_a_bake_onto_a_given_low_poly_loads_no_scipy(tmp_path):
    """`bake maps` starts without scipy: numba's BLAS probe is refused (bake._numba) and the
    tangent frames' components are found by union-find (0.2-0.4 s of a 1.4-2.5 s bake)."""
    from bake.io import write_obj
    from bake.simplify import simplify
    from bake.unwrap import unwrap
    from fixtures import shapes

    dense = shapes.bumpy_torus(faces=4000)
    write_obj(tmp_path / "dense.obj", dense)
    write_obj(tmp_path / "low.obj", unwrap(simplify(dense, target_faces=300).mesh, size_px=64, padding_px=2).mesh)
    probe = (
        "import sys\n"
        "from bake.cli.main import main\n"
        f"main(['maps', {str(tmp_path / 'dense.obj')!r}, {str(tmp_path / 'low.obj')!r}, '--out', "
        f"{str(tmp_path / 'out')!r}, '--size', '64', '--samples', '1', '--maps', 'normal_ts,normal_os,height', "
        "'--quiet'])\n"
    )
    report = "print(sorted(m for m in ('scipy.linalg', 'scipy.sparse') if m in sys.modules))\n"
    done = subprocess.run([sys.executable, "-c", probe + report], capture_output=True, text=True)
    assert (tmp_path / "out" / "normal_ts.png").is_file(), done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]", done.stdout


def test_numba_still_compiles_what_needs_blas_after_bake_loaded_it():
    """Refusing the probe leaves scipy importable, and a kernel with np.dot still compiles."""
    probe = (
        "import numpy as np\n"
        "import bake.mesh\n"
        "from bake._numba import numba\n"
        "import scipy.linalg\n"
        "f = numba.njit(lambda a, b: np.dot(a, b))\n"
        "print(f(np.ones(3), np.ones(3)))"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "3.0"


def test_the_python_api_names_what_the_library_has():
    import importlib

    assert set(bake.__all__) == {"__version__", *bake._API}
    for name in bake.__all__:
        assert getattr(bake, name) is not None, name
    assert bake.run is importlib.import_module("bake.pipeline").run
    assert issubclass(bake.TearError, bake.BakeError)
    probe = "import sys, bake\nprint('numba' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"  # `import bake` alone loads nothing heavy


def test_python_api_bakes_a_mesh(tmp_path):
    from bake.io import write_obj
    from fixtures import shapes

    write_obj(tmp_path / "torus.obj", shapes.bumpy_torus(faces=4000))
    result = bake.run(tmp_path / "torus.obj", tmp_path / "out", bake.BakeSettings(faces=300, size_px=64, samples=1))
    assert result.manifest["low_poly"]["faces"] == result.low.face_count
    assert (tmp_path / "out" / "manifest.json").is_file()


@pytest.mark.parametrize(
    ("fields", "words"),
    [
        ({"maps": "normal_ts"}, "`maps`: expected a tuple of map names, found the string 'normal_ts'"),
        ({"threads": 0}, "`threads`: expected at least 1, found 0"),
        ({"size_px": 8}, "`size_px`: expected 16 to 16384 px, found 8"),
        ({"samples": 3}, "`samples`: expected a square number"),
    ],
)
def test_python_api_settings_out_of_range_are_bake_errors(tmp_path, fields, words):
    # They were ValueErrors, which the README's `except bake.BakeError` let through; a string of
    # maps was read letter by letter ("found n,o,r,m,a,l,_,t,s"), and 0 threads ran.
    with pytest.raises(bake.BakeError) as refused:
        bake.run(tmp_path / "any.obj", tmp_path / "out", bake.BakeSettings(**fields))
    assert str(refused.value).startswith(words) and isinstance(refused.value, ValueError)
    assert not (tmp_path / "out").exists()


def test_numba_is_given_a_cache_folder_where_it_could_write_none(monkeypatch):
    # A read-only install run by a user without a writable home: numba refused to load every
    # kernel marked for caching ("cannot cache function ...: no locator available"), so bake
    # did not start. bake then names a folder in the temporary directory.
    import os
    import tempfile

    import bake._numba as module

    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(module.os, "access", lambda path, mode: False)
    assert module._cache_dir() == str(Path(tempfile.gettempdir()) / f"bake-numba-cache-{os.getuid()}")
    monkeypatch.setattr(module.os, "access", lambda path, mode: True)
    assert module._cache_dir() is None  # beside the code, numba's own choice
    monkeypatch.setenv("NUMBA_CACHE_DIR", "/anywhere")
    monkeypatch.setattr(module.os, "access", lambda path, mode: False)
    assert module._cache_dir() is None  # the user's choice stands
