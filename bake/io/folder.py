"""The bake folder as a whole: outputs are made in a staging folder beside it and moved into
place only when every stage has succeeded, so a failed run leaves no partial output.

A new bake replaces the folder as a whole (no stale files of an earlier run stay beside the new
ones), and refuses a folder that holds other files: `check_output` says so before the first
stage, and so does a folder that cannot be written.
"""

import fcntl
import os
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from bake.errors import BakeError
from bake.io.files import one_line, umask

__all__ = ["staging", "check_output", "check_file_output", "BAKE_MARKERS"]

# The files that mark a folder as bake's own: a bake's manifest, a chain's lod.json (bake.lod).
# Either kind may replace the other (a batch asset turned into a chain, or back).
BAKE_MARKERS = ("manifest.json", "lod.json")


def _writable(folder: Path, what: Path) -> None:
    """Raise BakeError naming `what` unless a file can be made in `folder` or its nearest
    existing ancestor (tried for real: a probe folder made and removed, nothing left behind)."""
    ancestor = folder
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise BakeError(f"{what}: {ancestor} is not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".bake-probe.", dir=ancestor))
    except OSError as exc:
        raise BakeError(f"{what}: cannot write there: {one_line(exc)}") from None


@contextmanager
def _signals_held() -> Iterator[None]:
    """Ctrl-C and SIGTERM held back until the block ends, then raised as they would have been:
    between the two renames of a replacement the bake folder has no name."""
    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread runs Python's signal handlers
        return
    caught: list[int] = []
    kept = {s: signal.signal(s, lambda n, _: caught.append(n)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in kept.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        if caught:
            signal.raise_signal(caught[0])


def check_output(out: str | os.PathLike[str], marker: str | tuple[str, ...] = BAKE_MARKERS) -> Path:
    """`out` as a Path, if a bake can be written there: a new folder, an empty one, or one of
    bake's own (holding `marker`, or one of them), whose outputs the new bake replaces.
    Otherwise BakeError."""
    out = Path(out)
    markers = (marker,) if isinstance(marker, str) else marker
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise BakeError(f"{out}: exists and is not a folder")
        if not any((out / m).is_file() for m in markers) and any(out.iterdir()):
            raise BakeError(
                f"{out}: the folder holds other files and no {' or '.join(markers)}, so it is not one of bake's: "
                "name a new or empty folder (a bake replaces its folder as a whole)"
            )
        # The old folder is moved aside as a whole: it must allow that (a rename into another
        # folder rewrites its `..`), which a read-only or immutable folder does not.
        if out.is_dir() and not out.is_symlink() and not os.access(out, os.W_OK):
            raise BakeError(f"{out}: cannot replace it: the folder is read-only")
    _writable(out.parent, out)
    return out


def check_file_output(path: str | os.PathLike[str], suffixes: tuple[str, ...]) -> Path:
    """`path` as a Path, if a file of one of `suffixes` can be written there; otherwise BakeError."""
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise BakeError(f"{path}: writes {' or '.join(suffixes)} files only; name the output with that suffix")
    if path.is_dir():
        raise BakeError(f"{path}: is a folder")
    _writable(path.parent, path)
    return path


# Held (flock) in each staging folder while its bake runs: a folder whose lock is free belongs
# to a bake that was killed (SIGKILL, the out-of-memory killer) before it could remove it.
STAGE_LOCK = ".bake-stage.lock"
# A staging folder this young may be one whose bake has not taken its lock yet: left alone.
STALE_AFTER_S = 60.0


def _remove_stale_stages(out: Path, own: Path) -> None:
    """Remove the staging folders of `out` that killed bakes left behind (their lock is free):
    a scan baked again and again under an out-of-memory killer filled the disk with them."""
    for stage in out.parent.glob(f".{out.name}.*.partial"):
        lock = stage / STAGE_LOCK
        if stage == own or not lock.is_file():  # a bake of another version, or still starting
            continue
        try:
            if time.time() - stage.stat().st_mtime < STALE_AFTER_S:
                continue
            fd = os.open(lock, os.O_RDWR)
        except OSError:
            continue  # gone already, or not ours to open
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            continue  # its bake is running (or the file system has no locks)
        finally:
            os.close(fd)
        shutil.rmtree(stage, ignore_errors=True)


@contextmanager
def staging(out: Path, marker: str | tuple[str, ...] = BAKE_MARKERS) -> Iterator[Path]:
    """A fresh folder beside `out`; it replaces `out` as a whole when the block succeeds. The
    folder holds a lock while the bake runs, so that a later bake into `out` can remove the
    staging folders of bakes killed outright (`_remove_stale_stages`)."""
    out = check_output(out, marker)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    os.chmod(stage, 0o777 & ~umask())
    lock = os.open(stage / STAGE_LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX)
            _remove_stale_stages(out, stage)
        except OSError:
            pass  # a file system without locks: killed bakes' folders stay, as before
        yield stage
        check_output(out, marker)  # still ours: nothing else wrote there while the bake ran
        os.unlink(stage / STAGE_LOCK)  # not an output; the fd keeps the lock until it closes
        with _signals_held():
            old = _replace(out, stage)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        os.close(lock)
        shutil.rmtree(stage, ignore_errors=True)


def _replace(out: Path, stage: Path) -> Path | None:
    """`stage` renamed to `out`, an earlier `out` moved aside first: the folder it lies in now
    (for the caller to remove), None where there was none."""
    if out.exists() or out.is_symlink():
        # Two renames: the old folder moves aside, the new one takes its name.
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
        try:
            os.replace(out, old / out.name)
        except OSError as exc:
            os.rmdir(old)
            raise BakeError(f"{out}: cannot replace it: {exc.strerror or one_line(exc)}") from None
        try:
            os.rename(stage, out)
        except OSError as exc:
            os.replace(old / out.name, out)  # the old bake back in place
            os.rmdir(old)
            raise BakeError(f"{out}: cannot write it: {exc.strerror or one_line(exc)}") from None
        return old
    try:
        os.rename(stage, out)
    except OSError as exc:
        raise BakeError(f"{out}: cannot write it: {exc.strerror or one_line(exc)}") from None
    return None
