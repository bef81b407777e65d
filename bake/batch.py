"""Batch baking: many assets, local worker processes, failures isolated, resumable.

Input: meshes named on the command line (paths or globs) or a TOML config; `NAME_high.*` beside
`NAME_low.*` pairs into one `bake maps` job, any other mesh is a dense-only `bake run` job.
Output: `OUT/NAME/` per asset (a complete bake folder, written atomically by the pipeline; with
`lod = true`, a chain's folder as `bake lod` writes it) and `OUT/batch.json` listing every asset's
status (`ok`, `skipped`, `failed`), figures and outputs.

An asset whose inputs (sha256) and settings match its existing manifest is skipped unless
`force`. Every output stays inside OUT: an asset name that is not one plain path component, or
that resolves outside OUT (`..`, absolute paths, links), is refused.
"""

import fcntl
import glob
import json
import os
import re
import signal
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from bake.config import (
    BATCH_REPORT,
    LOD_FIELDS,
    check_settings,
    config_out,
    in_config_keys,
    name_problem,
    read_config,
)
from bake.errors import BakeError
from bake.io import MESH_SUFFIXES, sha256, write_text

__all__ = ["Job", "BATCH_SCHEMA", "discover", "load_config", "config_out", "run_batch", "safe_output"]

BATCH_SCHEMA = 1
# Held (flock) while a batch writes into its folder; removed when it is done.
LOCK_NAME = ".bake-batch.lock"
# A chain's own files beside its level folders (bake.lod).
CHAIN_FILES = ("lod.glb", "lod.json", "index.html", "flip.png")
_PAIR = re.compile(r"^(?P<name>.+)_(?P<role>high|low)$", re.IGNORECASE)


@dataclass(frozen=True, slots=True)
class Job:
    name: str
    dense: str
    low: str | None = None
    settings: dict[str, Any] = field(default_factory=dict)  # BakeSettings fields


def _mesh_files(patterns: list[str], unmatched: list[str] | None = None) -> list[Path]:
    """The mesh files `patterns` name: paths, globs, and folders (the meshes directly inside).
    A glob or folder that gives none is added to `unmatched`."""
    found: list[Path] = []
    for pattern in patterns:
        if os.path.isdir(pattern):
            matches = [str(p) for p in sorted(Path(pattern).iterdir()) if p.is_file()]
        elif any(c in pattern for c in "*?["):
            matches = sorted(glob.glob(pattern))
        else:
            matches = [pattern]  # one named file: a missing one fails as that asset
        meshes = [Path(m) for m in matches if Path(m).suffix.lower() in MESH_SUFFIXES or not Path(m).exists()]
        if not meshes and unmatched is not None:
            unmatched.append(pattern)
        found.extend(meshes)
    return list(dict.fromkeys(found))


def discover(
    patterns: list[str], defaults: dict[str, Any] | None = None, unmatched: list[str] | None = None
) -> list[Job]:
    """Jobs for the meshes matching `patterns` (paths, globs, folders): NAME_high with NAME_low
    pairs, others dense-only. A pattern that matches no mesh is added to `unmatched`.

    `defaults` are every job's settings (BakeSettings fields), checked as a config's are."""
    defaults = check_settings(defaults or {}, "`defaults`")
    files = _mesh_files(patterns, unmatched)
    pairs: dict[str, dict[str, Path]] = {}
    single: list[Path] = []
    for path in files:
        m = _PAIR.match(path.stem)
        if m:
            pairs.setdefault(m["name"], {})[m["role"].lower()] = path
        else:
            single.append(path)
    jobs = []
    for name, roles in sorted(pairs.items()):
        if "high" in roles:
            low = roles.get("low")
            jobs.append(Job(name, str(roles["high"]), None if low is None else str(low), dict(defaults or {})))
        else:
            single.append(roles["low"])
    jobs.extend(Job(p.stem, str(p), None, dict(defaults or {})) for p in sorted(single))
    return sorted(jobs, key=lambda j: j.name)


def load_config(
    path: str | os.PathLike[str], command_line: dict[str, Any] | None = None, unmatched: list[str] | None = None
) -> list[Job]:
    """Jobs from a TOML config (bake.config: checked whole, `FILE:LINE: ...` otherwise).

    `command_line` settings (BakeSettings fields) lie over the config's `[defaults]` and under
    each `[[asset]]`'s own. An `[[asset]]` whose dense mesh an `include` glob also finds
    replaces the found job, so no mesh is baked twice. An `include` pattern that matches no
    mesh is added to `unmatched`.
    """
    assets, include, defaults = read_config(path, check_settings(command_line or {}, "the command line"))
    explicit = {os.path.realpath(a["dense"]) for a in assets}
    jobs = [j for j in discover(include, defaults, unmatched) if os.path.realpath(j.dense) not in explicit]
    jobs.extend(Job(a["name"], a["dense"], a["low"], a["settings"]) for a in assets)
    return sorted(jobs, key=lambda j: j.name)


def safe_output(out: Path, name: str) -> Path:
    """OUT/name, or BakeError if the name could write anywhere else."""
    if (why := name_problem(name)) is not None:
        raise BakeError(f"asset name {name!r}: {why}")
    target = out / name
    root = out.resolve()
    if target.is_symlink() or target.resolve().parent != root:
        raise BakeError(f"asset name {name!r}: {target} would lie outside {out}")
    return target


def _files_match(recorded: list[dict[str, str]], dense: str) -> bool:
    """Whether the files a bake read beside its dense mesh (materials, textures, buffers) are
    still as they were."""
    root = Path(dense).parent
    return all(sha256(root / f["path"]) == f["sha256"] for f in recorded)


def _outputs_present(folder: Path, manifest: dict[str, Any]) -> bool:
    """Every output the manifest lists is there, of the size it gives (a file cut short is not)."""
    for name, record in manifest["outputs"].items():
        path = folder / name
        if not path.is_file() or ("bytes" in record and path.stat().st_size != record["bytes"]):
            return False
    return True


def _up_to_date(folder: Path, job: Job, settings_record: dict[str, Any], lod: dict[str, Any] | None) -> bool:
    """Whether the folder holds a whole bake of the job's inputs (the mesh and every file read
    beside it) with its settings: each output its manifest lists still there."""
    try:
        if lod is not None:
            chain = json.loads((folder / "lod.json").read_text())
            if (chain["settings"], chain["lod_settings"], chain["dense_sha256"]) != (
                settings_record,
                lod,
                sha256(job.dense),
            ):
                return False
            if not _files_match(chain["dense_files"], job.dense):
                return False
            levels = [json.loads((folder / lv["folder"] / "manifest.json").read_text()) for lv in chain["levels"]]
            return all((folder / name).is_file() for name in CHAIN_FILES) and all(
                _outputs_present(folder / lv["folder"], m) for lv, m in zip(chain["levels"], levels, strict=True)
            )
        manifest = json.loads((folder / "manifest.json").read_text())
        if manifest["settings"] != settings_record:
            return False
        inputs = manifest["inputs"]
        if inputs["dense"]["sha256"] != sha256(job.dense) or not _files_match(inputs["dense"]["files"], job.dense):
            return False
        if job.low is not None and inputs.get("low", {}).get("sha256") != sha256(job.low):
            return False
        return _outputs_present(folder, manifest)
    except (OSError, ValueError, KeyError, TypeError):
        return False


def _bake_figures(manifest: dict[str, Any]) -> dict[str, Any]:
    """batch.json's figures and outputs of one bake, from its manifest."""
    return {
        "faces": manifest["low_poly"]["faces"],
        "miss_fraction": manifest["rays"]["miss_fraction"],
        "rays_per_second": manifest["rays"]["rays_per_second"],
        "outputs": sorted(manifest["outputs"]),
    }


def _chain_figures(folder: Path, chain: dict[str, Any]) -> dict[str, Any]:
    """batch.json's figures and outputs of one chain, from its lod.json."""
    return {
        "faces": [level["faces"] for level in chain["levels"]],
        "switch_px": [level["switch_px"] for level in chain["levels"]],
        "outputs": sorted(p.name for p in folder.iterdir() if not p.name.startswith(".")),
    }


def _lod_settings(job: Job) -> Any:
    """The job's chain settings (bake.lod.LodSettings), or None where it is one bake."""
    from bake.lod import LodSettings

    if not job.settings.get("lod"):
        return None
    if job.low is not None:
        raise BakeError(f"{job.low}: `lod` makes its own levels from the dense mesh; it takes no low-poly")
    own = {f.removeprefix("lod_"): v for f, v in job.settings.items() if f in LOD_FIELDS and f != "lod"}
    lod = LodSettings(**own)
    lod.check()
    return lod


def _bake_one(job: Job, out: str, force: bool, on_stage: Callable[[str], None] | None = None) -> dict[str, Any]:
    """One asset, in a worker process: its record for batch.json, never an exception.
    `on_stage` hears each stage's name as it starts."""
    from bake._malloc import keep_freed_memory
    from bake.lod import make_chain
    from bake.manifest import settings_record
    from bake.pipeline import bake_onto, run
    from bake.settings import BakeSettings

    # A Dask worker's nanny sets MALLOC_TRIM_THRESHOLD_=65536: undo its cost for the bake.
    keep_freed_memory()
    start = time.perf_counter()
    record: dict[str, Any] = {"name": job.name, "dense": job.dense, "low": job.low}
    stage = {"name": "setup"}

    def progress(name: str, done: int, total: int) -> None:
        if done == 0 and name != stage["name"]:
            stage["name"] = name
            if on_stage is not None:
                on_stage(name)

    try:
        folder = safe_output(Path(out), job.name)
        own = {f: v for f, v in job.settings.items() if f not in LOD_FIELDS}
        settings = replace(BakeSettings(threads=1), **own)
        settings.check()
        lod = _lod_settings(job)
        record["settings"] = settings_record(settings)
        lod_record = None if lod is None else json.loads(json.dumps(asdict(lod)))
        if lod_record is not None:
            record["lod_settings"] = lod_record
        if not force and _up_to_date(folder, job, record["settings"], lod_record):
            record.update(status="skipped", reason="inputs and settings match the existing outputs")
            if lod is not None:
                record.update(_chain_figures(folder, json.loads((folder / "lod.json").read_text())))
            else:
                record.update(_bake_figures(json.loads((folder / "manifest.json").read_text())))
        elif lod is not None:
            stage["name"] = "lod"
            if on_stage is not None:
                on_stage("lod")
            chain = make_chain(
                job.dense,
                folder,
                settings,
                faces=None if lod.faces is None else list(lod.faces),
                levels=lod.levels,
                max_flip=lod.max_flip,
                screen_sizes=lod.screen_sizes,
                up=lod.up,
                textures=lod.textures,
            )
            record.update(status="ok", **_chain_figures(folder, chain))
        else:
            result = (
                bake_onto(job.dense, job.low, folder, settings, progress=progress)
                if job.low
                else run(job.dense, folder, settings, progress=progress)
            )
            record.update(status="ok", **_bake_figures(result.manifest))
    except (BakeError, ValueError, TypeError) as exc:
        # In the config's terms (`size`, `max_memory`), not the library's (`size_px`).
        record.update(status="failed", stage=stage["name"], reason=in_config_keys(" ".join(str(exc).split()))[:500])
    except OSError as exc:  # the system's refusal (a full disk, a vanished file): this asset's alone
        where = f"{exc.filename}: " if exc.filename else ""
        record.update(status="failed", stage=stage["name"], reason=f"{where}{exc.strerror or exc}"[:500])
    except Exception as exc:  # noqa: BLE001  a fault of bake's own: this asset fails, the batch goes on
        text = f"internal error, {type(exc).__name__}: {' '.join(str(exc).split())}"
        record.update(status="failed", stage=stage["name"], reason=text[:500])
    record["seconds"] = round(time.perf_counter() - start, 3)
    return record


def _clean_partials(out: Path) -> None:
    """Remove the staging folders a killed batch left behind (their renames never happened)."""
    import shutil

    for partial in out.glob(".*.partial"):
        shutil.rmtree(partial, ignore_errors=True)


def _on_dask(scheduler: str, jobs: list[Job], out: Path, force: bool) -> Iterator[dict[str, Any]]:
    """Records as the jobs finish on an existing Dask cluster; a lost worker's job is rerun by Dask."""
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        from bake.errors import DependencyError

        raise DependencyError("`scheduler` needs Dask: pip install distributed") from None
    try:
        client = Client(scheduler, timeout="30s")
    except OSError as exc:
        raise BakeError(f"`scheduler` {scheduler}: cannot reach the Dask scheduler ({exc})") from None
    with client:
        # retries: a job whose worker died is run again elsewhere.
        futures = [
            client.submit(_bake_one, job, str(out), force, pure=False, retries=3, key=f"bake-{job.name}")
            for job in _largest_first(jobs)
        ]
        for future in dask_completed(futures):
            yield future.result()


def _warm_up() -> None:
    """Import the pipeline and load its compiled kernels once, before the workers fork from us:
    each forked worker then starts with them in memory instead of paying about half a second.

    Embree is left alone: its TBB thread pool is not fork-safe, so each worker starts its own.
    """
    import numpy as np

    from bake import pipeline  # noqa: F401  (the import itself is half the point)
    from bake.io.images import png16_rows
    from bake.io.obj import read_plain_obj
    from bake.maps import warm_up

    warm_up()  # the bake driver's kernels, every map kind's and the padding's
    read_plain_obj(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    png16_rows(np.zeros((2, 2, 3), np.float32), 1.0, 0.0)


def _largest_first(jobs: list[Job]) -> list[Job]:
    """Jobs by input bytes, largest first, so the last jobs to start are short ones and no
    worker is left baking a big asset alone at the end (longest processing time first)."""

    def size(path: str | None) -> int:
        try:
            return os.path.getsize(path) if path else 0
        except OSError:
            return 0  # a missing file fails at once

    return sorted(jobs, key=lambda j: -(size(j.dense) + size(j.low)))


class _Stopped(BaseException):
    """SIGTERM in a worker, raised where it is: the job's staging folder is removed on the way out."""


_stop_asked: list[int] = []  # the signals heard: a raise in a __del__ or a callback is swallowed


def _stopped(signum: int, frame: object) -> None:
    _stop_asked.append(signum)
    raise _Stopped()


# prctl(2)'s PR_SET_PDEATHSIG: a signal to this process when the one that started it ends.
PR_SET_PDEATHSIG = 1


def _end_with_parent() -> None:
    """Have Linux send this worker SIGTERM when the process that started it ends, however it ends:
    a batch killed with SIGKILL (or by the out-of-memory killer) left its workers baking, then
    waiting for work forever, holding the batch's lock so that no batch could run again there.
    (A forked worker never reads end-of-file from its pipe: it holds a copy of the other end.)"""
    import ctypes

    parent = os.getppid()  # not 1 by itself: a batch may be a container's first process
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
            return
    except (OSError, AttributeError):  # not Linux: the pipe's end-of-file still ends a spawned one
        return
    if os.getppid() != parent:  # it ended before the call
        raise _Stopped()


def _serve(conn: Any) -> None:
    """A worker process: jobs from `conn` one at a time until None; for each, every stage's name
    as it starts, then the job's record. Ctrl-C, which a terminal sends the whole process group,
    is left to the batch (it stops its workers); SIGTERM, from it or when it is gone, stops the
    job with its staging folder removed."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _stopped)
    try:
        _end_with_parent()
        while not _stop_asked and (task := conn.recv()) is not None:
            job, out, force = task
            conn.send(_bake_one(job, out, force, on_stage=lambda name: conn.send(("stage", name))))
    except (_Stopped, EOFError, OSError):  # stopped, or the batch is gone: nothing to send to
        pass
    conn.close()


def _died(job: Job, exitcode: int | None, stage: str) -> dict[str, Any]:
    """The record of a job whose process ended without one (killed, or crashed in native code)."""
    import signal

    if exitcode is not None and exitcode < 0:
        name = signal.Signals(-exitcode).name if -exitcode in signal.valid_signals() else f"signal {-exitcode}"
        why = f"its process was killed by {name}" + (
            " (the system's out-of-memory killer sends it; see `max_memory`)" if -exitcode == signal.SIGKILL else ""
        )
    else:
        why = f"its process ended with exit code {exitcode} and no result"
    return {"name": job.name, "dense": job.dense, "low": job.low, "status": "failed", "stage": stage, "reason": why}


def _local(jobs: list[Job], out: Path, force: bool, workers: int) -> Iterator[dict[str, Any]]:
    """Records as the jobs finish, each job in a process of its own (at most `workers` at a
    time): a process the system kills (out of memory) fails its job alone, and the batch goes on."""
    import multiprocessing
    from multiprocessing.connection import wait

    from bake import _forksafe

    context: Any
    if _forksafe.started():
        # Forked workers would hang on this process's image or ray thread pools: start them
        # from a fresh server process instead (slower to start, about half a second each).
        server = multiprocessing.get_context("forkserver")
        server.set_forkserver_preload(["bake.pipeline"])
        context = server
    else:
        _warm_up()
        context = multiprocessing.get_context("fork")
    waiting = _largest_first(jobs)[::-1]  # popped from the end: the largest first
    idle: list[tuple[Any, Any]] = []  # (process, connection) with no job
    busy: dict[Any, tuple[Any, Job, list[str]]] = {}  # connection -> process, its job, its stage

    def start() -> tuple[Any, Any]:
        mine, theirs = context.Pipe()
        process = context.Process(target=_serve, args=(theirs,), daemon=True)
        process.start()
        theirs.close()  # the worker's end: when it exits, `mine` reads end-of-file
        return process, mine

    try:
        while waiting or busy:
            while waiting and len(busy) < max(1, workers):
                process, free = idle.pop() if idle else start()
                job = waiting.pop()
                try:
                    free.send((job, str(out), force))
                except OSError:  # it died waiting: its job goes to the next one
                    free.close()
                    process.join()
                    waiting.append(job)
                    continue
                busy[free] = (process, job, ["setup"])
            for ready in wait(list(busy)):
                conn: Any = ready  # a Connection: `wait` gives back what it was given
                process, job, stage = busy[conn]
                message: Any
                try:
                    message = conn.recv()
                except (EOFError, OSError):  # the worker died in the job (or starting up)
                    del busy[conn]
                    conn.close()
                    process.join()
                    yield _died(job, process.exitcode, stage[0])
                    continue
                if isinstance(message, tuple):
                    stage[0] = message[1]
                    continue
                del busy[conn]
                idle.append((process, conn))
                yield message
    finally:
        for _, conn in idle:
            try:
                conn.send(None)
            except OSError:
                pass  # already gone
        for process, _, _ in busy.values():
            process.terminate()
        for process, conn in [*idle, *((p, c) for c, (p, _, _) in busy.items())]:
            process.join()
            conn.close()


def run_batch(
    jobs: list[Job],
    out: str | os.PathLike[str],
    *,
    workers: int = 2,
    force: bool = False,
    report: Callable[[dict[str, Any], int, int], None] | None = None,
    scheduler: str | None = None,
    unmatched: list[str] | None = None,
) -> dict[str, Any]:
    """Bake every job in `workers` local processes, or on the existing Dask cluster at `scheduler`
    (tcp://HOST:PORT; Dask is the engine, bake writes no scheduler); write and return batch.json.
    `unmatched`: the patterns that found no mesh (`discover`), listed in batch.json."""
    out = Path(out)
    names = [j.name for j in jobs]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        same = [j.dense for j in jobs if j.name == duplicates[0]]
        raise BakeError(
            f"{same[0]} and {same[1]}: both would write to the same folder, {duplicates[0]} "
            "(give them names of their own in a config)"
        )
    if out.exists() and not out.is_dir():
        raise BakeError(f"{out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BakeError(f"{out}: cannot make the output folder: {exc.strerror or exc}") from None
    with _exclusive(out):
        return _run_locked(jobs, out, workers, force, report, scheduler, list(unmatched or []))


@contextmanager
def _exclusive(out: Path) -> Iterator[None]:
    """Hold OUT/LOCK_NAME for the batch: a second batch into the same folder is refused at once
    instead of deleting the first one's staging folders and interleaving batch.json writes."""
    path = out / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise BakeError(
                f"{out}: another batch is writing into this folder; wait for it to finish or choose another `out`"
            ) from None
        # The batch that held it may have removed the file as it let go: lock the file at the path.
        try:
            if os.fstat(fd).st_ino == os.stat(path).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    try:
        yield
    finally:
        os.unlink(path)
        os.close(fd)


def _run_locked(
    jobs: list[Job],
    out: Path,
    workers: int,
    force: bool,
    report: Callable[[dict[str, Any], int, int], None] | None,
    scheduler: str | None,
    unmatched: list[str],
) -> dict[str, Any]:
    _clean_partials(out)
    start = time.perf_counter()
    records: list[dict[str, Any]] = []
    results = _on_dask(scheduler, jobs, out, force) if scheduler else _local(jobs, out, force, workers)
    for done, record in enumerate(results, start=1):
        records.append(record)
        if report is not None:
            report(record, done, len(jobs))
    records.sort(key=lambda r: r["name"])
    counts = {s: sum(r["status"] == s for r in records) for s in ("ok", "skipped", "failed")}
    summary = {
        "schema": BATCH_SCHEMA,
        "out": str(out),
        "workers": workers,
        "scheduler": scheduler,
        "force": force,
        "counts": counts,
        "seconds": round(time.perf_counter() - start, 3),
        "assets": records,
        "jobs": [asdict(j) for j in jobs],
        "unmatched": unmatched,  # the patterns (globs, folders) that found no mesh
    }
    write_text(out / BATCH_REPORT, json.dumps(summary, indent=2, default=list) + "\n")
    return summary
