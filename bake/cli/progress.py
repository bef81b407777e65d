"""Progress of `bake batch`: a rich bar on a terminal, one line per asset otherwise."""

import sys
from typing import Any


class BatchProgress:
    """What a running batch shows: a rich progress bar with assets done, running and failed and
    the mean rays per second on a terminal, else one line per finished asset."""

    def __init__(self, total: int, workers: int | None, *, console: Any = None, quiet: bool = False) -> None:
        self.total, self.workers, self.console, self.quiet = total, workers, console, quiet
        self.done = self.failed = 0
        self.rays: list[float] = []
        self._progress: Any = None
        self._task: Any = None

    def __enter__(self) -> "BatchProgress":
        if self.console is not None and not self.quiet:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(
                TextColumn("bake batch"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[status]}"),
                TimeElapsedColumn(),
                console=self.console,
            )
            self._progress.start()
            self._task = self._progress.add_task("assets", total=self.total, status=self.status())
        return self

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()

    def status(self) -> str:
        left = self.total - self.done
        running = left if self.workers is None else min(self.workers, left)
        rate = f", {sum(self.rays) / len(self.rays) / 1e6:.1f} M rays/s" if self.rays else ""
        return f"running {running}, failed {self.failed}{rate}"

    def update(self, record: dict[str, Any], done: int, total: int) -> None:
        self.done = done
        self.failed += record["status"] == "failed"
        if record.get("rays_per_second"):
            self.rays.append(float(record["rays_per_second"]))
        why = f": {record.get('stage')}: {record.get('reason')}" if record["status"] == "failed" else ""
        line = f"[{done}/{total}] {record['name']}: {record['status']} ({record['seconds']:.1f} s){why}"
        if self._progress is not None:
            self._progress.console.print(line, highlight=False, markup=False)
            self._progress.update(self._task, completed=done, status=self.status())
        elif not self.quiet:
            print(line, flush=True)
        elif record["status"] == "failed":  # quiet says nothing but errors: a failed asset is one
            print(f"bake: error: {record['dense']}: {record.get('stage')}: {record.get('reason')}", file=sys.stderr)
