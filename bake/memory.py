"""Whether a bake fits in memory, said before its first heavy stage instead of the kernel killing
it half-way.

The estimate is a fit to peak resident memory (`/usr/bin/time -f %M`) of `bake maps` and `bake
run` on the bumpy torus, on this 2-core machine:

| input | measured |
|---|---|
| 300k faces onto 3k, 256 px, 1 sample | 281 MB |
| 1.2M faces onto 3k, 256 px, 1 sample | 527 MB (`bake run` of it: 843 MB) |
| 300k faces, 4096 px, 1 sample | 1,189 MB |
| 300k faces, 2048 px, 4 samples | 716 MB |

so about 250 MB of libraries, 300 bytes per dense face for the ray-tracing scene, normals and
records (600 with the simplification and the fit), 40 bytes per texel for the maps and their
padding, and 20 bytes per sample. The estimate takes every texel as covered, so it errs high.
"""

import os
from pathlib import Path

from bake.errors import BakeError

__all__ = ["bake_bytes", "available_bytes", "check_fits"]

BASE_BYTES = 250e6
FACE_BYTES = 300
SIMPLIFY_FACE_BYTES = 300  # more, for `bake run`: the collapse, the fit's surface grid
TEXEL_BYTES = 40
SAMPLE_BYTES = 20


def bake_bytes(faces: int, size_px: int, samples: int, *, simplify: bool) -> float:
    """Peak memory of a bake of `faces` dense faces into `size_px` maps at `samples` per texel."""
    per_face = FACE_BYTES + (SIMPLIFY_FACE_BYTES if simplify else 0)
    texels = float(size_px) * size_px
    return BASE_BYTES + faces * per_face + texels * (TEXEL_BYTES + samples * SAMPLE_BYTES)


def available_bytes() -> float | None:
    """Memory a new allocation can have now: the kernel's MemAvailable, or the cgroup's limit
    less its use where that is smaller (a container). None where neither can be read."""
    found: list[float] = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append(float(line.split()[1]) * 1024)
    except OSError:
        pass
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        used = Path("/sys/fs/cgroup/memory.current").read_text().strip()
        if limit != "max":
            found.append(float(limit) - float(used))
    except (OSError, ValueError):
        pass
    return min(found) if found else None


def check_fits(name: str | os.PathLike[str], faces: int, size_px: int, samples: int, *, simplify: bool) -> None:
    """BakeError naming `name`, with the estimate, when the bake would not fit in memory."""
    need = bake_bytes(faces, size_px, samples, simplify=simplify)
    have = available_bytes()
    if have is not None and need > have:
        raise BakeError(
            f"{name}: this bake needs about {need / 1e9:.1f} GB ({faces:,} dense faces, {size_px} px maps, "
            f"{samples} samples per texel), more than the {have / 1e9:.1f} GB of memory available: "
            "lower `size_px` or `samples`, or bake on a machine with more memory"
        )
