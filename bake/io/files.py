"""Files written atomically (a temporary file in the target folder, then a rename), so a reader
never sees half a file; their checksums; the process umask the outputs are given; the refusal
of an input the system cannot read."""

import hashlib
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from bake.errors import MeshError

__all__ = ["atomic_path", "write_text", "write_lines", "sha256", "umask", "one_line", "cannot_read"]


def sha256(path: str | os.PathLike[str]) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        # mkstemp makes owner-only files; outputs get the usual umask permissions.
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# Read once: os.umask is process-wide, and setting it from writer threads would race.
_UMASK = _read_umask()


def umask() -> int:
    """The process umask at import time."""
    return _UMASK


def write_text(path: str | os.PathLike[str], text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_lines(path: str | os.PathLike[str], write: Callable[[object], None]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as f:
        write(f)


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:200]


def cannot_read(path: str | os.PathLike[str], exc: OSError) -> MeshError:
    """Every mesh reader's one line for a file the system will not give it: the file, and the
    system's reason (a folder, no permission, a vanished file)."""
    return MeshError(f"{path}: cannot read the file: {exc.strerror or one_line(exc)}")
