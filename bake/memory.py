"""Whether a bake fits in memory, said before its first heavy stage instead of the kernel killing
it half-way.

The estimate is a fit to peak resident memory (`/usr/bin/time -f %M`) of `bake maps` and `bake
run` on the bumpy torus, on this 2-core machine (shape maps, 1 sample unless said):

| input | measured |
|---|---|
| `maps`, 300k faces onto 3k, 256 px | 259 MB |
| `maps`, 1.2M faces onto 3k, 256 px | 398 MB |
| `run`, 1.2M faces to 3k, 256 px | 771 MB |
| `maps`, 300k faces, 4096 px | 920 MB |
| `maps`, 300k faces, 2048 px, 4 samples | 495 MB |
| `run`, 1M faces to 5k, 4096 px | 1,311 MB |
| `run`, 10M faces to 5k, 4096 px (binary PLY) | 2,269 MB |
| `run`, 20M faces to 5k, 4096 px | 3,849 MB |
| `maps`, 1.2M faces onto 3k, 256 px, with `ao` | 478 MB |
| `maps`, 300k faces, 2048 px, 4 samples, with `ao` | 535 MB |
| `run`, 1.2M faces to 3k, 256 px, with `ao` | 858 MB |

(OBJ files but the 10M row; the 20M row from the first fit, not measured again, and since then
the samples are gathered a band of rows at a time (bake.texels.TexelSamples), which took 250-310
MB off every 2048 px, 4-sample and 4096 px row (the 10M one 2,556 -> 2,269 MB); the others
measured 2026-12-25 after that change),
so about 280 MB of libraries, 150 bytes per dense face (its arrays, normals, the Embree scene
that reads them in place and its BVH, the reader's buffers), 90 more with the occlusion maps
(`ao`, `bent_normal`: their own Embree scene, bake.embree's `occluded`), 350 MB more for `bake
run` (the collapse's buffers, the fit's solve, the unwrap), 34 bytes per texel for the maps and
their padding, and 4 bytes per sample (the face that owns each sub-texel; the samples
themselves, 40 bytes each, exist a chunk at a time). The forked workers of the collapse in pieces add nothing to
the peak (the machine's memory in use, sampled while they ran, stayed below the process's own
peak). The estimate takes every texel as covered, so it errs high.
"""

import os
from pathlib import Path

from bake.errors import BakeError

__all__ = ["bake_bytes", "available_bytes", "check_fits"]

BASE_BYTES = 280e6
FACE_BYTES = 150
SIMPLIFY_BYTES = 350e6  # more, for `bake run`: the collapse's buffers, the fit's solve, the unwrap
TEXEL_BYTES = 34
SAMPLE_BYTES = 4
# The occlusion maps' own Embree scene (bake.embree's `occluded`): its BVH alone 66 bytes a face
# (peak resident memory 262 MB more with it than without, 4M faces), the ao rows above 90.
OCCLUSION_FACE_BYTES = 90


def bake_bytes(
    faces: int, size_px: int, samples: int, *, simplify: bool, tiles: int = 1, occlusion: bool = False
) -> float:
    """Peak memory of a bake of `faces` dense faces into `size_px` maps at `samples` per texel,
    in `tiles` UDIM tiles (every tile's samples and maps are held to the write), with
    `occlusion` maps (ao, bent_normal: their own Embree scene, bake.embree's `occluded`)."""
    texels = float(size_px) * size_px * tiles
    extra = (SIMPLIFY_BYTES if simplify else 0.0) + (faces * OCCLUSION_FACE_BYTES if occlusion else 0.0)
    return BASE_BYTES + extra + faces * FACE_BYTES + texels * (TEXEL_BYTES + samples * SAMPLE_BYTES)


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


def check_fits(
    name: str | os.PathLike[str],
    faces: int,
    size_px: int,
    samples: int,
    *,
    simplify: bool,
    max_memory_gb: float | None = None,
    tiles: int = 1,
    occlusion: bool = False,
) -> None:
    """BakeError naming `name`, with the estimate, when the bake would not fit in memory, or
    in `max_memory_gb` where that is less."""
    need = bake_bytes(faces, size_px, samples, simplify=simplify, tiles=tiles, occlusion=occlusion)
    have = available_bytes()
    what = "of memory available"
    if max_memory_gb is not None and (have is None or max_memory_gb * 1e9 < have):
        have, what = max_memory_gb * 1e9, "that `max_memory_gb` allows"
    if have is not None and need > have:
        raise BakeError(
            f"{name}: this bake needs about {need / 1e9:.2g} GB ({faces:,} dense faces, {size_px} px maps"
            f"{f' in {tiles} tiles' if tiles > 1 else ''}, "
            f"{samples} samples per texel), more than the {have / 1e9:.3g} GB {what}: "
            f"lower `size_px`{', `tiles`' if tiles > 1 else ''} or `samples`, or bake on a machine with more memory"
        )
