"""The bake folder as a whole: outputs are made in a staging folder beside it and moved into
place only when every stage has succeeded, so a failed run leaves no partial output."""

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from bake.errors import BakeError
from bake.io.files import umask

__all__ = ["staging"]


@contextmanager
def staging(out: Path) -> Iterator[Path]:
    """A fresh folder beside `out`; its files replace those in `out` when the block succeeds."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise BakeError(f"{out}: exists and is not a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    os.chmod(stage, 0o777 & ~umask())
    try:
        yield stage
        if not out.exists():
            os.rename(stage, out)
            return
        names = sorted(p.name for p in stage.iterdir())
        # The manifest goes last: a reader that finds it finds the files it lists.
        names.sort(key=lambda n: n == "manifest.json")
        for name in names:
            target = out / name
            if (stage / name).is_dir() and target.is_dir():
                # A folder cannot be replaced by rename: move the old one aside first.
                old = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=".old", dir=out))
                os.replace(target, old / name)
                os.replace(stage / name, target)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(stage / name, target)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
