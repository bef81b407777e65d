"""Seeded mutations of small valid files of every input format, and of batch configs.

Each case must end within a time limit in one of two ways: exit 0 with complete outputs (every
file the manifest lists, nothing else), or exit 2/3 with one `bake: error:` line, no traceback,
no warning, nothing in --out and no staging folder left. All failures of a run are collected
and shown together.
"""

import faulthandler
import json
import random
import re
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import trimesh

from bake.cli.main import main
from bake.io import write_obj
from bake.mesh import Mesh
from fixtures import shapes

SEED = 2026
CASE_SECONDS = 20.0  # a hang is a failure; the slowest case that bakes takes about 1 s here
# What a message in the library's terms instead of the file's looks like.
LIBRARY_WORDS = re.compile(
    r"reshape|out of bounds for axis|list index out of range|AssertionError|setting an array element|"
    r"charset_normalizer|site-packages|corner_uvs|NoneType|has no attribute|unsupported operand|"
    r"invalid literal|could not convert|Traceback|numpy|dtype|KeyError|IndexError|ValueError|TypeError"
)
RUN = ["--size", "32", "--samples", "1", "--padding", "1", "--faces", "60", "--max-miss", "1.0", "--quiet"]


def _base_mesh() -> Mesh:
    torus = shapes.bumpy_torus(faces=400)
    return Mesh(torus.positions, torus.faces, uvs=torus.uvs)


def _bases(folder: Path) -> dict[str, bytes]:
    """One small valid file of each format, by suffix (and variant)."""
    mesh = _base_mesh()
    tm = trimesh.Trimesh(mesh.positions, mesh.faces, process=False)
    write_obj(folder / "base.obj", mesh)
    files = {
        ".obj": (folder / "base.obj").read_bytes(),
        ".ply ascii": tm.export(file_type="ply", encoding="ascii"),
        ".ply binary": tm.export(file_type="ply", encoding="binary"),
        ".stl binary": tm.export(file_type="stl"),
        ".stl ascii": tm.export(file_type="stl_ascii").encode(),
        ".off": tm.export(file_type="off").encode(),
        ".glb": tm.export(file_type="glb"),
    }
    return {k: v if isinstance(v, bytes) else v.encode() for k, v in files.items()}


def _numbers(data: bytes) -> list[re.Match[bytes]]:
    return list(re.finditer(rb"-?\d+(\.\d+)?(e[-+]?\d+)?", data))


def _mutations(kind: str, data: bytes, rng: random.Random) -> Iterator[tuple[str, bytes]]:
    """(description, bytes) of every mutation this kind gets."""
    text = not kind.endswith(("binary", ".glb"))
    for _ in range(6):
        flipped = bytearray(data)
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(flipped))
            flipped[i] ^= 1 << rng.randrange(8)
        yield "bit flips", bytes(flipped)
    for fraction in (0.0, 0.02, 0.3, 0.5, 0.97):
        yield f"truncated at {fraction:.0%}", data[: int(len(data) * fraction)]
    for _ in range(3):
        i = rng.randrange(len(data))
        yield "inserted bytes", data[:i] + bytes(rng.randrange(256) for _ in range(rng.randint(1, 16))) + data[i:]
    numbers = _numbers(data[:4096] if not text else data)
    for value in (b"1e38", b"1e308", b"nan", b"inf", b"-inf", b"0", b"-1", b"99999999999", b"4294967295", b"255"):
        if numbers:
            m = numbers[rng.randrange(len(numbers))]
            yield f"number -> {value.decode()}", data[: m.start()] + value + data[m.end() :]
    if text:
        lines = data.split(b"\n")
        faces = [i for i, line in enumerate(lines) if re.match(rb"(f |3 )", line)]
        if faces:
            i = rng.choice(faces)
            line = lines[i]
            grown = b"4 " + line[2:] + b" 1" if line.startswith(b"3 ") else line + b" 1"
            yield "a quad", b"\n".join(lines[:i] + [grown] + lines[i + 1 :])
            shrunk = b"2 " + b" ".join(line.split()[1:3]) if line.startswith(b"3 ") else b" ".join(line.split()[:3])
            yield "a two-vertex face", b"\n".join(lines[:i] + [shrunk] + lines[i + 1 :])
            yield "a 255-corner face", b"\n".join(lines[:i] + [b"255 " + line[2:]] + lines[i + 1 :])
        yield "a long line", data[:200] + b"#" + b"x" * 200_000 + b"\n" + data[200:]
        yield "CRLF", data.replace(b"\n", b"\r\n")
        yield "a BOM", b"\xef\xbb\xbf" + data
        yield "Latin-1 bytes", data[:50] + b"\xe9\xe8\xff\n" + data[50:]
        counts = list(re.finditer(rb"(element \w+ |^)(\d+)", data[:300], re.M))
        for m in counts[:3]:
            lied = str(int(m[2]) + 10).encode()
            yield "a count 10 too high", data[: m.start(2)] + lied + data[m.end(2) :]
    if kind == ".glb":
        for offset in (8, 12, 20):  # total length, JSON chunk length, BIN chunk length
            lied = bytearray(data)
            lied[offset : offset + 4] = rng.choice((0, 7, 0xFFFFFF, len(data) * 2)).to_bytes(4, "little")
            yield f"GLB length at {offset} lies", bytes(lied)


def _configs(folder: Path, rng: random.Random) -> Iterator[tuple[str, bytes]]:
    base = (
        b'include = ["*.obj"]\nout = "o"\n[defaults]\nfaces = 60\nsize = 32\nsamples = 1\npadding = 1\n'
        b'[[asset]]\nname = "one"\ndense = "base.obj"\n'
    )
    yield "valid", base
    yield from _mutations("config", base, rng)
    for swap in (b'size = "4096"', b"fit = 1", b'include = "*.obj"', b"[default]", b"name = 3", b'dense = "../x.obj"'):
        yield f"with {swap.decode()}", base + swap + b"\n"


def _check(run: Callable[[], int], out: Path, capsys: pytest.CaptureFixture[str], batch: bool) -> str | None:
    """None if the case ended as it must, else what went wrong."""
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            code = run()
        except SystemExit as stop:
            code = stop.code if isinstance(stop.code, int) else 2
        except Exception as exc:  # a traceback: always a defect
            return f"raised {type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
    seconds = time.perf_counter() - start
    captured = capsys.readouterr()
    if seconds > CASE_SECONDS:
        return f"took {seconds:.1f} s"
    if caught:
        return f"warned {caught[0].category.__name__}: {str(caught[0].message)[:120]}"
    if "Traceback" in captured.err:
        return "printed a traceback"
    if code == 0 or (batch and code == 1):
        if batch:
            report = json.loads((out / "batch.json").read_text())
            folders = [out / a["name"] for a in report["assets"] if a["status"] == "ok"]
        else:
            folders = [out]
        for folder in folders:
            manifest = json.loads((folder / "manifest.json").read_text())
            if {p.name for p in folder.iterdir()} != set(manifest["outputs"]):
                return f"exit {code} but {folder.name} holds other files than its manifest lists"
        return None
    if code in (2, 3):
        lines = [line for line in captured.err.splitlines() if line.strip()]
        errors = [line for line in lines if line.startswith("bake: error: ") or "error:" in line]
        if code == 3 and (len(lines) != 1 or not lines[0].startswith("bake: error: ")):
            return f"exit 3 with stderr {captured.err.strip()[:300]!r}"
        if LIBRARY_WORDS.search(captured.err):
            return f"answered in the library's terms: {captured.err.strip()[:300]!r}"
        if code == 2 and not errors:
            return f"exit 2 with stderr {captured.err.strip()[:300]!r}"
        if out.exists() and not batch:
            return f"exit {code} but {out} exists"
        if list(out.parent.glob(f".{out.name}*")):
            return f"exit {code} and a staging folder is left"
        return None
    return f"exit {code}: {captured.err.strip()[:300]!r}"


def test_mutated_meshes_bake_or_are_refused_in_one_line(tmp_path, capsys):
    rng = random.Random(SEED)
    bases = _bases(tmp_path)
    failures = []
    cases = 0
    start = time.perf_counter()
    faulthandler.dump_traceback_later(
        10 * 60, exit=True, file=sys.__stderr__
    )  # the whole test, should a case hang in C
    try:
        for kind, data in bases.items():
            suffix = kind.split()[0]
            for n, (description, mutated) in enumerate(_mutations(kind, data, rng)):
                case = tmp_path / f"case{cases}"
                case.mkdir()
                path = case / f"mesh{suffix}"
                path.write_bytes(mutated)
                out = case / "out"
                problem = _check(
                    lambda path=path, out=out: main(["run", str(path), "--out", str(out), *RUN]),
                    out,
                    capsys,
                    batch=False,
                )
                if problem:
                    failures.append(f"{kind} #{n} ({description}): {problem}")
                cases += 1
    finally:
        faulthandler.cancel_dump_traceback_later()
    seconds = time.perf_counter() - start
    print(f"{cases} mutated meshes in {seconds:.1f} s, {len(failures)} failures")
    assert not failures, f"{len(failures)} of {cases} cases:\n" + "\n".join(failures)


def test_mutated_batch_configs_are_refused_before_any_job_or_run(tmp_path, capsys):
    rng = random.Random(SEED + 1)
    write_obj(tmp_path / "base.obj", _base_mesh())
    failures = []
    cases = 0
    for n, (description, data) in enumerate(_configs(tmp_path, rng)):
        case = tmp_path / f"case{n}"
        case.mkdir()
        (case / "base.obj").write_bytes((tmp_path / "base.obj").read_bytes())
        config = case / "batch.toml"
        config.write_bytes(data)
        out = case / "o"
        problem = _check(
            lambda config=config, out=out: main(["batch", str(config), "--out", str(out), "--jobs", "1", "--quiet"]),
            out,
            capsys,
            True,
        )
        if problem:
            failures.append(f"config #{n} ({description}): {problem}")
        cases += 1
    print(f"{cases} mutated configs, {len(failures)} failures")
    assert not failures, f"{len(failures)} of {cases} cases:\n" + "\n".join(failures)


def test_no_input_reads_a_file_outside_its_folder(tmp_path, capsys):
    """A glTF buffer URI or an OBJ mtllib that points outside the input's folder is never opened."""
    secret = tmp_path / "secret.bin"
    secret.write_bytes(np.arange(64, dtype=np.float32).tobytes())
    inner = tmp_path / "assets"
    inner.mkdir()
    mesh = _base_mesh()
    gltf = trimesh.Trimesh(mesh.positions, mesh.faces, process=False).export(file_type="gltf")
    document = json.loads(gltf["model.gltf"])
    for uri in ("../secret.bin", str(secret), "%2E%2E/secret.bin"):
        document["buffers"][0]["uri"] = uri
        path = inner / "model.gltf"
        path.write_text(json.dumps(document))
        out = tmp_path / "out"
        assert main(["run", str(path), "--out", str(out), *RUN]) == 3, uri
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"bake: error: {path}: ") and ("outside" in err or "absolute path" in err), err
