"""bake batch: statuses and reasons, resuming, confinement to --out, configs, and a killed batch."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bake.cli.main import main
from bake.io import write_obj
from fixtures import shapes

FAST = ["--jobs", "2"]


def _assets(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    write_obj(folder / "torus_a.obj", shapes.bumpy_torus(faces=6000))
    write_obj(folder / "torus_b.obj", shapes.bumpy_torus(faces=9000))
    (folder / "empty.obj").write_text("# nothing\n")
    (folder / "nan.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    (folder / "broken.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 9\x00")
    return folder


def _config(folder: Path, body: str) -> Path:
    path = folder / "batch.toml"
    path.write_text(body)
    return path


SMALL = "[defaults]\nfaces = 300\nsize = 64\nsamples = 1\npadding = 2\n"


def test_broken_assets_are_reported_and_the_others_finish(tmp_path, capsys):
    inputs = _assets(tmp_path / "in")
    config = _config(inputs, 'include = ["*.obj", "*.ply"]\nout = "../out"\n' + SMALL)
    assert main(["batch", str(config), *FAST]) == 1
    out = tmp_path / "out"
    report = json.loads((out / "batch.json").read_text())
    status = {a["name"]: a["status"] for a in report["assets"]}
    assert status == {"torus_a": "ok", "torus_b": "ok", "empty": "failed", "nan": "failed", "broken": "failed"}
    reasons = {a["name"]: a for a in report["assets"] if a["status"] == "failed"}
    assert "no triangle mesh" in reasons["empty"]["reason"] and reasons["empty"]["stage"] == "load"
    assert "non-finite" in reasons["nan"]["reason"]
    assert "broken.ply: the header never ends" in reasons["broken"]["reason"]
    assert {p.name for p in out.iterdir()} == {"batch.json", "torus_a", "torus_b"}
    assert json.loads((out / "torus_a" / "manifest.json").read_text())["settings"]["size_px"] == 64
    # Run again: nothing to do; --force bakes again.
    assert main(["batch", str(config), *FAST]) == 1
    again = json.loads((out / "batch.json").read_text())
    assert {a["name"]: a["status"] for a in again["assets"]}["torus_a"] == "skipped"
    assert main(["batch", str(config), *FAST, "--force"]) == 1
    forced = json.loads((out / "batch.json").read_text())
    assert {a["name"]: a["status"] for a in forced["assets"]}["torus_a"] == "ok"
    assert "3 failed" in capsys.readouterr().out


def test_high_and_low_pair_up_and_a_changed_input_is_rebaked(tmp_path):
    inputs = tmp_path / "in"
    inputs.mkdir()
    write_obj(inputs / "ring_high.obj", shapes.bumpy_torus(faces=6000))
    assert main(["simplify", str(inputs / "ring_high.obj"), "-o", str(tmp_path / "low.obj"), "--faces", "300"]) == 0
    assert (
        main(
            ["unwrap", str(tmp_path / "low.obj"), "-o", str(inputs / "ring_low.obj"), "--size", "64", "--padding", "2"]
        )
        == 0
    )
    args = ["batch", "--out", str(tmp_path / "out"), str(inputs / "*.obj"), *FAST, "--quiet"]
    assert main(args) == 0
    report = json.loads((tmp_path / "out" / "batch.json").read_text())
    assert [(a["name"], a["status"], Path(a["low"]).name) for a in report["assets"]] == [("ring", "ok", "ring_low.obj")]
    manifest = json.loads((tmp_path / "out" / "ring" / "manifest.json").read_text())
    assert manifest["command"] == "maps"
    write_obj(inputs / "ring_high.obj", shapes.bumpy_torus(faces=6100))
    assert main(args) == 0
    report = json.loads((tmp_path / "out" / "batch.json").read_text())
    assert report["assets"][0]["status"] == "ok"  # the dense mesh changed: baked again


@pytest.mark.parametrize("name", ["../escape", "/abs", ".hidden", "a/b", "batch.json"])
def test_names_that_would_write_outside_out_are_refused(tmp_path, name, capsys):
    # Refused with the config's check, before any job (it was found when the job ran).
    inputs = _assets(tmp_path / "in")
    config = _config(inputs, SMALL + f'[[asset]]\nname = "{name}"\ndense = "torus_a.obj"\n')
    assert main(["batch", str(config), "--out", str(tmp_path / "out"), *FAST, "--quiet"]) == 3
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"bake: error: {config}:7: `name` {name!r} "), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in"]


def test_a_link_out_of_the_folder_is_refused(tmp_path):
    inputs = _assets(tmp_path / "in")
    out = tmp_path / "out"
    out.mkdir()
    (tmp_path / "elsewhere").mkdir()
    (out / "torus_a").symlink_to(tmp_path / "elsewhere")
    config = _config(inputs, SMALL + '[[asset]]\nname = "torus_a"\ndense = "torus_a.obj"\n')
    assert main(["batch", str(config), "--out", str(out), *FAST, "--quiet"]) == 1
    assert list((tmp_path / "elsewhere").iterdir()) == []


def _outputs(folder: Path) -> dict[str, bytes]:
    files = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path.name != "batch.json":
            data = path.read_bytes()
            if path.name == "manifest.json":
                m = json.loads(data)
                m.pop("seconds")
                m["rays"].pop("rays_per_second")
                data = json.dumps(m, sort_keys=True).encode()
            files[str(path.relative_to(folder))] = data
    return files


def test_a_batch_killed_at_random_moments_finishes_with_identical_outputs(tmp_path):
    inputs = tmp_path / "in"
    inputs.mkdir()
    for i in range(4):
        write_obj(inputs / f"t{i}.obj", shapes.bumpy_torus(faces=8000 + 1000 * i))
    command = [
        sys.executable,
        "-m",
        "bake.cli.main",
        "batch",
        "--out",
        str(tmp_path / "killed"),
        str(inputs / "*.obj"),
        "--jobs",
        "2",
        "--maps",
        "normal_ts,normal_os,height",  # the shape's maps: the batch, not ao, is under test
        "--quiet",
    ]
    import random

    # Random moments, seeded so a failure can be replayed: start-up, mid-bake, between assets.
    rng = random.Random(7)
    for delay in sorted(rng.uniform(0.5, 3.0) for _ in range(3)):
        proc = subprocess.Popen(command, cwd=Path(__file__).resolve().parents[1], start_new_session=True)
        time.sleep(delay)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert subprocess.run(command, cwd=Path(__file__).resolve().parents[1]).returncode == 0
    clean = [
        sys.executable,
        "-m",
        "bake.cli.main",
        "batch",
        "--out",
        str(tmp_path / "clean"),
        str(inputs / "*.obj"),
        "--jobs",
        "2",
        "--maps",
        "normal_ts,normal_os,height",  # the shape's maps: the batch, not ao, is under test
        "--quiet",
    ]
    assert subprocess.run(clean, cwd=Path(__file__).resolve().parents[1]).returncode == 0
    killed, reference = _outputs(tmp_path / "killed"), _outputs(tmp_path / "clean")
    assert killed.keys() == reference.keys() and len(killed) == 4 * 8  # eight files per asset (low.mtl with them)
    # Named where they differ (CI once saw a difference this assert did not say; it has not
    # come back in runs here, with the machine loaded or not).
    differ = [k for k in reference if killed[k] != reference[k]]
    assert not differ, (differ, [_first_difference(killed[k], reference[k]) for k in differ])
    assert not list((tmp_path / "killed").glob(".*"))


def _first_difference(a: bytes, b: bytes) -> str:
    """Where two outputs part: the byte, and the text around it for JSON."""
    at = next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), min(len(a), len(b)))
    if a[:1] == b"{":
        return f"byte {at}: {a[max(0, at - 80) : at + 80]!r} | {b[max(0, at - 80) : at + 80]!r}"
    return f"byte {at} of {len(a)} and {len(b)}"


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_for(port: int, seconds: float = 30.0) -> None:
    import socket

    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")


def test_a_dask_cluster_finishes_the_batch_when_a_worker_is_killed(tmp_path):
    pytest.importorskip("distributed")
    dask = Path(sys.executable).parent / "dask"
    root = Path(__file__).resolve().parents[1]
    inputs = tmp_path / "in"
    inputs.mkdir()
    for i in range(6):
        write_obj(inputs / f"t{i}.obj", shapes.bumpy_torus(faces=15_000 + 1000 * i))
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = open(tmp_path / "cluster.log", "w")  # closed in the finally below
    spawn = {
        "cwd": tmp_path,
        "stdout": logs,
        "stderr": subprocess.STDOUT,
        "start_new_session": True,
        "env": {**os.environ, "PYTHONPATH": str(root)},
    }
    processes = [
        subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], **spawn)
    ]
    try:
        _wait_for(port)
        for name in ("w1", "w2"):
            processes.append(
                subprocess.Popen(
                    [dask, "worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard", "--name", name],
                    **spawn,
                )
            )
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        batch = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "bake.cli.main",
                "batch",
                "--out",
                str(tmp_path / "out"),
                str(inputs / "*.obj"),
                "--scheduler",
                address,
                "--maps",
                "normal_ts,normal_os,height",  # the shape's maps: the batch, not ao, is under test
                "--quiet",
            ],
            cwd=root,
        )
        time.sleep(2.0)
        os.killpg(processes[1].pid, signal.SIGKILL)  # worker w1, nanny and all, mid-batch
        assert batch.wait(timeout=300) == 0
    finally:
        for p in processes:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()
        logs.close()
    report = json.loads((tmp_path / "out" / "batch.json").read_text())
    assert report["scheduler"] == address and report["counts"] == {"ok": 6, "skipped": 0, "failed": 0}
    for i in range(6):
        assert (tmp_path / "out" / f"t{i}" / "manifest.json").is_file()


def test_forty_assets_five_broken(tmp_path):
    inputs = tmp_path / "in"
    inputs.mkdir()
    for i in range(34):
        write_obj(inputs / f"good{i:02d}.obj", shapes.bumpy_torus(faces=1500 + 100 * i))
    # A pair: an artist's low-poly with its scan.
    from bake.mesh import Mesh
    from bake.simplify import simplify
    from bake.unwrap import unwrap

    scan = shapes.bumpy_torus(faces=3000)
    write_obj(inputs / "pair_high.obj", scan)
    write_obj(inputs / "pair_low.obj", unwrap(simplify(scan, target_faces=200).mesh, size_px=64, padding_px=2).mesh)
    low = shapes.uv_sphere(rings=10)
    # Five broken: empty, NaN, faces that cannot be triangulated, a low-poly far away, unreadable.
    (inputs / "b_empty.obj").write_text("# nothing\n")
    (inputs / "b_nan.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    (inputs / "b_lines.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\nf 2 3\n")
    write_obj(inputs / "b_far_high.obj", shapes.bumpy_torus(faces=3000))
    write_obj(inputs / "b_far_low.obj", Mesh(low.positions * 0.1 + 50.0, low.faces, uvs=low.uvs))
    (inputs / "b_unreadable.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\x00\xff")
    config = _config(inputs, 'include = ["*.obj", "*.ply"]\n' + SMALL.replace("faces = 300", "faces = 200"))
    assert main(["batch", str(config), "--out", str(tmp_path / "out"), *FAST, "--quiet"]) == 1
    report = json.loads((tmp_path / "out" / "batch.json").read_text())
    status = {a["name"]: a for a in report["assets"]}
    assert len(status) == 40 and report["counts"] == {"ok": 35, "skipped": 0, "failed": 5}
    assert {n for n, a in status.items() if a["status"] == "failed"} == {
        "b_empty",
        "b_nan",
        "b_lines",
        "b_far",
        "b_unreadable",
    }
    assert "b_lines.obj:4: a face needs 3 corners, this one has 2" in status["b_lines"]["reason"]
    assert "rays found no dense surface" in status["b_far"]["reason"] and status["b_far"]["stage"] == "rays"
    for name, a in status.items():
        if a["status"] == "ok":
            assert (tmp_path / "out" / name / "low.glb").is_file(), name


def test_the_progress_display_counts_running_and_failed_assets():
    from rich.console import Console

    from bake.cli.progress import BatchProgress

    console = Console(record=True, force_terminal=True, width=120)
    with BatchProgress(3, 2, console=console) as progress:
        progress.update({"name": "a", "status": "ok", "seconds": 1.0, "rays_per_second": 4e6}, 1, 3)
        assert progress.status() == "running 2, failed 0, 4.0 M rays/s"
        progress.update({"name": "b", "status": "failed", "seconds": 0.1, "stage": "load", "reason": "no faces"}, 2, 3)
        assert progress.status() == "running 1, failed 1, 4.0 M rays/s"
    text = console.export_text()
    assert "[2/3] b: failed (0.1 s): load: no faces" in text and "[1/3] a: ok" in text


def test_jobs_start_largest_first_and_workers_keep_freed_memory(tmp_path):
    from bake._malloc import keep_freed_memory
    from bake.batch import Job, _largest_first

    for name, size in (("a", 10), ("b", 300), ("c", 20), ("d", 300)):
        (tmp_path / f"{name}.obj").write_bytes(b"#" * size)
    jobs = [Job(n, str(tmp_path / f"{n}.obj")) for n in "abcd"]
    jobs.append(Job("missing", str(tmp_path / "missing.obj")))
    jobs.append(Job("pair", str(tmp_path / "a.obj"), low=str(tmp_path / "c.obj")))
    # Input bytes (dense plus low), largest first; equal sizes keep their order.
    assert [j.name for j in _largest_first(jobs)] == ["b", "d", "pair", "c", "a", "missing"]
    if sys.platform.startswith("linux"):
        assert keep_freed_memory()


def test_a_batch_after_images_and_rays_in_the_same_process_does_not_hang(tmp_path):
    # A pipeline that read an EXR and traced rays in-process, then runs a batch: forked workers
    # would wait forever on OpenImageIO's (OpenEXR's) and Embree's thread pools. bake writes its
    # EXR files itself; reading one back goes through OpenImageIO. Run in a child process,
    # under a timeout, so a regression fails instead of hanging the suite.
    inputs = tmp_path / "in"
    inputs.mkdir()
    write_obj(inputs / "torus_a.obj", shapes.bumpy_torus(faces=6000))
    write_obj(inputs / "torus_b.obj", shapes.bumpy_torus(faces=9000))
    script = f"""
import numpy as np
from bake import _forksafe
from bake.batch import discover, run_batch
from bake.io import read_image, write_exr
from bake.raycast import build_scene
from fixtures import shapes

write_exr({str(tmp_path / "h.exr")!r}, np.zeros((64, 64), np.float32), channels=("Y",))
assert _forksafe.started() == set()
read_image({str(tmp_path / "h.exr")!r})
build_scene(shapes.bumpy_torus(faces=2000))
assert _forksafe.started() == {{"OpenImageIO", "Embree"}}
jobs = discover([{str(inputs / "*.obj")!r}], dict(faces=300, size_px=64, samples=1, padding_px=2))
report = run_batch(jobs, {str(tmp_path / "out")!r}, workers=2)
print(sorted(a["status"] for a in report["assets"]))
"""
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=root, capture_output=True, text=True, timeout=180, check=False
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "['ok', 'ok']"


def test_a_worker_the_system_kills_fails_its_asset_alone(tmp_path):
    # The out-of-memory killer's SIGKILL in one asset's process used to break the whole pool:
    # a traceback, no batch.json, the other assets never tried. Each asset now has a process
    # of its own; the killed one is failed with the signal and its stage, the others baked.
    inputs = tmp_path / "in"
    inputs.mkdir()
    for name, faces in (("a", 6000), ("b", 7000), ("c", 8000)):
        write_obj(inputs / f"torus_{name}.obj", shapes.bumpy_torus(faces=faces))
    script = f"""
import os, signal
import bake.batch
from bake.batch import discover, run_batch

bake_one = bake.batch._bake_one

def killed_in_b(job, out, force, on_stage=None):
    if job.name == "torus_b":
        on_stage("rays")
        os.kill(os.getpid(), signal.SIGKILL)
    return bake_one(job, out, force, on_stage)

bake.batch._bake_one = killed_in_b  # the workers fork from here
jobs = discover([{str(inputs / "*.obj")!r}], dict(faces=300, size_px=64, samples=1, padding_px=2))
report = run_batch(jobs, {str(tmp_path / "out")!r}, workers=2)
print(report["counts"])
"""
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=root, capture_output=True, text=True, timeout=180, check=False
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "{'ok': 2, 'skipped': 0, 'failed': 1}"
    report = json.loads((tmp_path / "out" / "batch.json").read_text())
    failed = next(a for a in report["assets"] if a["status"] == "failed")
    assert failed["name"] == "torus_b" and failed["stage"] == "rays"
    assert failed["reason"].startswith("its process was killed by SIGKILL"), failed["reason"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["batch.json", "torus_a", "torus_c"]


def test_a_changed_texture_or_a_lost_output_is_baked_again(tmp_path):
    # The skip looked at the OBJ and the settings only: a repainted texture kept its stale
    # base_color.png, and a deleted map stayed missing while its manifest listed it.
    import numpy as np
    from conftest import textured_torus

    from bake.io import write_png8_srgb

    inputs = tmp_path / "in"
    inputs.mkdir()
    textured_torus(inputs, faces=6000, texture_px=8)
    (inputs / "textured.obj").rename(inputs / "ring.obj")  # its mtllib line names textured.mtl
    (inputs / "colour.png").rename(inputs / "paint.png")
    (inputs / "textured.mtl").write_text("newmtl skin\nmap_Kd paint.png\n")
    args = ["batch", "--out", str(tmp_path / "out"), str(inputs / "*.obj"), *FAST, "--quiet", "--faces", "300"]
    args += ["--size", "64", "--samples", "1"]

    def status() -> dict:
        assert main(args) == 0
        return json.loads((tmp_path / "out" / "batch.json").read_text())["assets"][0]

    first = status()
    manifest = json.loads((tmp_path / "out" / "ring" / "manifest.json").read_text())
    assert {f["path"] for f in manifest["inputs"]["dense"]["files"]} == {"textured.mtl", "paint.png"}
    assert first["status"] == "ok" and "base_color.png" in first["outputs"]
    again = status()
    # Skipped, with the figures and outputs of the bake it kept.
    assert again["status"] == "skipped"
    assert {k: again[k] for k in ("faces", "outputs")} == {k: first[k] for k in ("faces", "outputs")}
    write_png8_srgb(inputs / "paint.png", np.full((8, 8, 3), 0.75, np.float32))
    assert status()["status"] == "ok"
    (inputs / "textured.mtl").write_text("newmtl skin\nKd 1 0 0\nmap_Kd paint.png\n")
    assert status()["status"] == "ok"
    assert status()["status"] == "skipped"
    (tmp_path / "out" / "ring" / "normal_ts.png").unlink()
    assert status()["status"] == "ok" and (tmp_path / "out" / "ring" / "normal_ts.png").is_file()
    # A file cut short (a full disk, a copy stopped midway) is as good as lost: the manifest
    # gives each output's size.
    manifest = json.loads((tmp_path / "out" / "ring" / "manifest.json").read_text())
    png = tmp_path / "out" / "ring" / "base_color.png"
    assert manifest["outputs"]["base_color.png"]["bytes"] == png.stat().st_size
    os.truncate(png, 100)
    assert status()["status"] == "ok" and png.stat().st_size == manifest["outputs"]["base_color.png"]["bytes"]


def test_a_folder_is_its_meshes_and_a_pattern_that_finds_none_is_said(tmp_path, capsys):
    # A folder was "no meshes found", and a mistyped glob beside a good one passed without a word.
    inputs = tmp_path / "in"
    inputs.mkdir()
    write_obj(inputs / "torus_a.obj", shapes.bumpy_torus(faces=6000))
    (inputs / "readme.txt").write_text("not a mesh")
    typo = str(tmp_path / "nomatch" / "*.obj")
    out = tmp_path / "out"
    args = ["batch", "--out", str(out), str(inputs), typo, *FAST, "--faces", "300", "--size", "64", "--samples", "1"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert f"bake: note: {typo}: matches no mesh" in err
    report = json.loads((out / "batch.json").read_text())
    assert [a["name"] for a in report["assets"]] == ["torus_a"] and report["unmatched"] == [typo]


def test_a_config_can_turn_the_fit_off(tmp_path):
    from bake.batch import load_config

    inputs = tmp_path / "in"
    inputs.mkdir()
    write_obj(inputs / "torus.obj", shapes.bumpy_torus(faces=6000))
    config = _config(inputs, 'include = ["*.obj"]\nout = "../out"\n' + SMALL + "fit = false\n")
    assert [job.settings["fit"] for job in load_config(config)] == [False]
    assert main(["batch", str(config), *FAST, "--quiet"]) == 0
    manifest = json.loads((tmp_path / "out" / "torus" / "manifest.json").read_text())
    assert manifest["settings"]["fit"] is False and manifest["low_poly"]["fit"] is None


@pytest.mark.parametrize(
    "body, line, words",
    [
        ('includes = ["*.obj"]\n', 1, "unknown key or table `includes`"),
        ('out = "x"\noutt = "y"\n', 2, "unknown key or table `outt`"),
        ("[default]\nfaces = 300\n", 1, "`default`"),
        ('[[assets]]\nname = "a"\ndense = "torus_a.obj"\n', 1, "`assets`"),
        ('[defaults]\nfaces = 300\nsize = "4096"\n', 3, "`size` must be a whole number px, found '4096' (a string)"),
        ('include = "*.obj"\n', 1, "`include` must be a list of glob strings"),
        ('[[asset]]\nname = "a"\ndense = 5\n', 3, "`dense` must be a file path string, found 5 (an integer)"),
        ("out = 3\n", 1, "`out` must be a folder path string"),
        ('[defaults]\nfit = "no"\n', 2, "`fit` must be true or false, found 'no'"),
        ('\n[defaults]\nflip_green = "yes"\n', 3, "`flip_green` must be true or false"),
        ("[defaults]\nsamples = 3\n", 2, "`samples` must be a square number"),
        ("[defaults]\nmax_memory = -2\n", 2, "`max_memory` must be GB > 0"),
        ('[defaults]\nmaps = "albedo"\n', 2, "`maps` must be a comma-separated string or a list"),
        ('[[asset]]\nname = "a"\ndense = "a.obj"\n[[asset]]\nname = "b"\nsize = 8\n', 6, "`size` must be 16 to 16384"),
        ('[[asset]]\nname = "a"\ndense = "a.obj"\n[[asset]]\nname = "b"\n', 4, "[[asset]] 2 needs a `dense`"),
        ("[defaults]\nfaces = 300\nratio = 0.5\n", 3, "give `faces` or `ratio`, not both"),
        ("faces = [\n", 1, "not valid TOML"),
        ("[defaults]\nsize = = 3\n", 2, "not valid TOML: Invalid value"),
    ],
)
def test_a_config_is_checked_whole_before_any_job(tmp_path, capsys, body, line, words):
    # Typos were ignored (a bake with the wrong settings), wrong types failed per asset later.
    inputs = _assets(tmp_path / "in")
    config = _config(inputs, 'include = ["*.obj"]\n' + body if "include" not in body else body)
    line += "include" not in body
    out = tmp_path / "out"
    assert main(["batch", str(config), "--out", str(out), "--quiet"]) == 3
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"bake: error: {config}:{line}: ") and words in err and "\n" not in err, err
    assert not out.exists()


def test_settings_layer_defaults_then_the_command_line_then_the_asset(tmp_path):
    from bake.batch import load_config

    inputs = _assets(tmp_path / "in")
    body = (
        'include = ["torus_*.obj"]\n[defaults]\nsize = 128\nfaces = 300\nsamples = 1\n'
        '[[asset]]\nname = "own"\ndense = "torus_b.obj"\nsize = 32\nratio = 0.05\n'
    )
    config = _config(inputs, body)
    # torus_b.obj is named by an [[asset]] too: that job replaces the found one (baked once).
    jobs = {j.name: j.settings for j in load_config(config, {"size_px": 64, "padding_px": 2})}
    assert set(jobs) == {"own", "torus_a"}
    assert jobs["torus_a"] == {"size_px": 64, "faces": 300, "samples": 1, "padding_px": 2}
    assert jobs["own"] == {"size_px": 32, "ratio": 0.05, "samples": 1, "padding_px": 2}


def test_map_options_on_the_batch_command_line(tmp_path, capsys):
    inputs = _assets(tmp_path / "in")
    out = tmp_path / "out"
    args = ["--size", "64", "--faces", "300", "--samples", "1", "--padding", "2", "--maps", "height", "--no-fit"]
    assert main(["batch", "--out", str(out), str(inputs / "torus_a.obj"), *args, "--quiet"]) == 0
    settings = json.loads((out / "torus_a" / "manifest.json").read_text())["settings"]
    assert (settings["size_px"], settings["faces"], settings["maps"], settings["fit"]) == (64, 300, ["height"], False)
    with pytest.raises(SystemExit) as stop:
        main(["batch", "--out", str(out), str(inputs / "torus_a.obj"), "--size", "4"])
    assert stop.value.code == 2


def test_a_second_batch_into_the_same_folder_is_refused_while_the_first_runs(tmp_path, capsys):
    import fcntl

    from bake.batch import LOCK_NAME

    inputs = _assets(tmp_path / "in")
    out = tmp_path / "out"
    out.mkdir()
    with open(out / LOCK_NAME, "w") as held:  # the first batch's lock
        fcntl.flock(held, fcntl.LOCK_EX)
        assert main(["batch", "--out", str(out), str(inputs / "torus_a.obj"), "--size", "64", "--quiet"]) == 3
    err = capsys.readouterr().err.strip()
    assert err == f"bake: error: {out}: another batch is writing into this folder; wait for it to finish or " + (
        "choose another --out"
    )
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]


def test_two_batches_started_together_leave_complete_outputs(tmp_path):
    inputs = tmp_path / "in"
    inputs.mkdir()
    for i in range(3):
        write_obj(inputs / f"t{i}.obj", shapes.bumpy_torus(faces=4000 + 500 * i))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "bake", "batch", "--out", str(out), str(inputs / "*.obj"), "--quiet"]
    cmd += ["--size", "64", "--faces", "200", "--samples", "1", "--padding", "2", "--jobs", "1"]
    runs = [subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(r.communicate(timeout=300)[1], r.returncode)[::-1] for r in runs]
    assert sorted(code for code, _ in results)[0] == 0
    for code, err in results:
        assert code == 0 or (code == 3 and "another batch is writing" in err), err
    report = json.loads((out / "batch.json").read_text())
    assert [a["status"] for a in report["assets"]] in (["ok"] * 3, ["skipped"] * 3)
    for i in range(3):
        manifest = json.loads((out / f"t{i}" / "manifest.json").read_text())
        assert {p.name for p in (out / f"t{i}").iterdir()} == set(manifest["outputs"])
    assert sorted(p.name for p in out.iterdir()) == ["batch.json", "t0", "t1", "t2"]


def test_a_batch_makes_chains_and_skips_them_when_up_to_date(tmp_path, capsys):
    import struct

    inputs = _assets(tmp_path / "in")
    body = (
        'include = ["torus_*.obj"]\nout = "../out"\n[defaults]\nlod = true\nlod_faces = [1200, 300]\n'
        'screen_sizes = [64, 32]\nup = "z"\nsize = 256\nsamples = 1\nmaps = "normal_ts"\n'
        '[[asset]]\nname = "one"\ndense = "torus_b.obj"\nlod_levels = 1\nlod = false\n'
    )
    config = _config(inputs, body)
    assert main(["batch", str(config), *FAST, "--quiet"]) == 0
    out = tmp_path / "out"
    report = json.loads((out / "batch.json").read_text())
    assets = {a["name"]: a for a in report["assets"]}
    assert {n: a["status"] for n, a in assets.items()} == {"one": "ok", "torus_a": "ok"}
    # torus_a is a chain of two levels, as `bake lod` writes it; `one` turned it off: one bake.
    chain = json.loads((out / "torus_a" / "lod.json").read_text())
    assert [lv["target_faces"] for lv in chain["levels"]] == [1200, 300]
    assert assets["torus_a"]["faces"] == [lv["faces"] for lv in chain["levels"]]
    assert chain["lod_settings"]["screen_sizes"] == [64, 32] and chain["lod_settings"]["up"] == "z"
    data = (out / "torus_a" / "lod.glb").read_bytes()
    document = json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])
    assert len(document["meshes"]) == 2 and "MSFT_lod" in document["extensionsUsed"]
    assert {"lod.glb", "lod.json", "index.html"} <= set(assets["torus_a"]["outputs"])
    assert (out / "one" / "manifest.json").is_file() and not (out / "one" / "lod.json").exists()
    # Unchanged inputs and settings: both skipped; a changed bound rebakes the chain only.
    assert main(["batch", str(config), *FAST, "--quiet"]) == 0
    assert {a["status"] for a in json.loads((out / "batch.json").read_text())["assets"]} == {"skipped"}
    assert main(["batch", str(config), *FAST, "--lod-max-flip", "0.2", "--quiet"]) == 0
    statuses = {a["name"]: a["status"] for a in json.loads((out / "batch.json").read_text())["assets"]}
    assert statuses == {"one": "skipped", "torus_a": "ok"}
    assert json.loads((out / "torus_a" / "lod.json").read_text())["max_flip"] == 0.2


def test_lod_settings_are_checked_and_a_chain_takes_no_low_poly(tmp_path, capsys):
    inputs = _assets(tmp_path / "in")
    config = _config(inputs, 'include = ["*.obj"]\n[defaults]\nlod_faces = [300]\nlod_levels = 2\n')
    assert main(["batch", str(config), "--out", str(tmp_path / "o1"), "--quiet"]) == 3
    assert f"{config}:4: give `lod_faces` or `lod_levels`, not both" in capsys.readouterr().err
    config = _config(inputs, 'include = ["*.obj"]\n[defaults]\ntextures = "jpeg"\n')
    assert main(["batch", str(config), "--out", str(tmp_path / "o2"), "--quiet"]) == 3
    assert '`textures` must be "png" or "ktx2"' in capsys.readouterr().err
    write_obj(inputs / "pair_high.obj", shapes.bumpy_torus(faces=6000))
    write_obj(inputs / "pair_low.obj", shapes.bumpy_torus(faces=300))
    out = tmp_path / "o3"
    args = ["--lod", "--lod-faces", "300", "--screen-sizes", "32", "--size", "64", "--samples", "1", "--quiet"]
    assert main(["batch", str(inputs / "pair_*.obj"), "--out", str(out), *args]) == 1
    (failed,) = json.loads((out / "batch.json").read_text())["assets"]
    assert failed["status"] == "failed" and "takes no low-poly" in failed["reason"]
    with pytest.raises(SystemExit):
        main(["batch", str(inputs / "pair_*.obj"), "--out", str(out), "--lod-faces", "300", "--lod-levels", "2"])


def _in_session(leader: int) -> list[int]:
    """The processes still alive in the session `leader` started (the batch and its workers)."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # ended while read
        if fields[0] != "Z" and int(fields[3]) == leader:  # state, ppid, pgrp, session: fields[3]
            alive.append(int(stat.parent.name))
    return alive


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM])
def test_a_batch_killed_alone_takes_its_workers_with_it(tmp_path, how):
    # The batch killed, its workers not: they kept baking, then waited for work forever holding
    # the folder's lock, and every later batch there was refused.
    inputs = tmp_path / "in"
    inputs.mkdir()
    for i in range(3):
        write_obj(inputs / f"t{i}.obj", shapes.bumpy_torus(faces=60_000 + 1000 * i))
    out = tmp_path / "out"
    command = [sys.executable, "-m", "bake.cli.main", "batch", "--out", str(out), str(inputs / "*.obj")]
    command += ["--jobs", "2", "--maps", "normal_ts", "--size", "512", "--quiet"]
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.Popen(command, cwd=root, start_new_session=True, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while len(_in_session(proc.pid)) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)  # until both workers have started
        time.sleep(0.5)  # into their first assets (each takes seconds)
        os.kill(proc.pid, how)  # the batch alone, as the out-of-memory killer or `kill` would
        # The workers hold stderr too: it ends when the last of them does.
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == -how
        if how == signal.SIGTERM:
            expected = "bake: stopped by SIGTERM; the assets done are kept: run it again to finish"
            assert err.strip().splitlines() == [expected]
        while (left := _in_session(proc.pid)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert left == []
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # whatever is left of it, should the test fail
        except ProcessLookupError:
            pass
    assert subprocess.run(command, cwd=root).returncode == 0
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["t0", "t1", "t2"]
    assert not list(out.rglob("*.partial"))


def test_two_meshes_of_one_name_are_refused_naming_both(tmp_path, capsys):
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        write_obj(tmp_path / folder / "t.obj", shapes.bumpy_torus(faces=2000))
    first, second = tmp_path / "a" / "t.obj", tmp_path / "b" / "t.obj"
    assert main(["batch", "--out", str(tmp_path / "out"), str(first), str(second), "--quiet"]) == 3
    err = capsys.readouterr().err.strip()
    assert err == (
        f"bake: error: {first} and {second}: both would write to the same folder, t "
        "(give them names of their own in a config)"
    )  # it named the folder alone


def test_a_quiet_batch_still_says_each_failed_asset(tmp_path, capsys):
    # --quiet printed nothing at all: only the exit code told that an asset had failed.
    inputs = tmp_path / "in"
    inputs.mkdir()
    write_obj(inputs / "good.obj", shapes.bumpy_torus(faces=2000))
    (inputs / "nan.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    args = ["--faces", "300", "--size", "64", "--samples", "1", "--maps", "normal_ts", "--quiet"]
    assert main(["batch", "--out", str(tmp_path / "out"), str(inputs / "*.obj"), *args]) == 1
    out, err = capsys.readouterr()
    assert out == ""
    (line,) = err.strip().splitlines()
    assert line.startswith(f"bake: error: {inputs / 'nan.obj'}: load: ") and "non-finite" in line


def test_a_failed_assets_reason_names_the_configs_keys(tmp_path):
    # It named the library's fields ("that `max_memory_gb` allows: lower `size_px`").
    inputs = tmp_path / "in"
    inputs.mkdir()
    write_obj(inputs / "t.obj", shapes.bumpy_torus(faces=2000))
    config = _config(
        inputs, 'include = ["*.obj"]\n' + SMALL.replace("[defaults]\n", "[defaults]\nmax_memory = 0.00001\n")
    )
    assert main(["batch", str(config), "--out", str(tmp_path / "out"), "--quiet"]) == 1
    (asset,) = json.loads((tmp_path / "out" / "batch.json").read_text())["assets"]
    assert asset["status"] == "failed" and "that `max_memory` allows: lower `size`" in asset["reason"], asset
