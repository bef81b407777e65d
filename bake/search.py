"""The fewest faces within an error bound: `bake run --max-flip E [--max-deviation D]`.

Candidates are baked with `bake.pipeline.run` and measured against the dense mesh (mean FLIP of
the normal-mapped render, `bake.metrics`); the face count is found by bisection on a log scale.
A candidate is baked with the maps its measurement reads (`measured_maps`), the count found
once more with every map, from the same low-poly and atlas (`bake.pipeline.Reuse`).
"""

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from bake.appearance import keeping_textures
from bake.errors import BakeError
from bake.io import as_read, load_clean, load_mesh, staging, write_text
from bake.manifest import manifest_text
from bake.mesh import Cleaning, Mesh, bounds, with_smooth_normals
from bake.metrics import flip_mean
from bake.pipeline import Progress, Reuse, check_textures_for, resolve_maps, run
from bake.render import frame, light_for_view, light_from, load_relief_maps, render, render_relief, views_around
from bake.settings import BakeSettings

__all__ = ["SearchResult", "SEARCH_RESOLUTION", "level_error", "measured_maps", "search_faces", "run_within"]


@dataclass(frozen=True, slots=True)
class SearchResult:
    faces: int  # the fewest faces found within the bounds
    flip_mean: float  # what that count reached
    deviation: float  # largest |height| of its bake, object units
    tried: list[dict[str, Any]]  # every count evaluated, in order


def measured_maps(dense_path: Path, dense: Mesh, settings: BakeSettings) -> tuple[str, ...]:
    """The maps a candidate's measurement reads: the normal map and the heights (its deviation),
    and the base colour where the bake would ship one (the render draws with it)."""
    shipped, _ = resolve_maps(dense_path, dense, settings.maps)
    return ("normal_ts", "height", *(["base_color"] if "base_color" in shipped else []))


def level_error(
    dense_path: Path,
    faces: int,
    folder: Path,
    settings: BakeSettings,
    *,
    views: int = 3,
    render_px: int = 256,
    dense: Mesh | None = None,
    up: str = "y",
    loaded: tuple[Mesh, Cleaning] | None = None,
    reuse: Reuse | None = None,
) -> dict[str, Any]:
    """Bake `faces` into `folder` with `settings` (a BakeSettings), with the maps its
    measurement reads (`measured_maps`), and measure it.

    Returns the normal-mapped render's mean FLIP against the dense mesh (mean over `views`) and
    the largest distance between the two surfaces along the low-poly normals (the bake's heights).
    `dense`: the dense mesh with smooth normals, where the caller has it loaded already; `up`:
    its up axis, which the views circle; `loaded` and `reuse` as `bake.pipeline.run` takes them.
    """
    dense = with_smooth_normals(load_mesh(dense_path)) if dense is None else dense
    maps_to = measured_maps(dense_path, dense, settings)
    result = run(
        dense_path, folder, replace(settings, faces=faces, ratio=None, maps=maps_to), loaded=loaded, reuse=reuse
    )
    maps = load_relief_maps(folder)
    lo, hi = bounds(dense.positions)
    flips = []
    for az, el in views_around(views):
        camera = frame(lo, hi, azimuth_deg=az, elevation_deg=el, size_px=render_px, up=up)
        lights = [light_from(*light_for_view(az, el), up=up)]
        ref = render(dense, camera, lights)
        r = render_relief(maps, "normal_ts", camera, lights)
        flips.append(flip_mean(ref.rgb, r.rgb, ref.mask | r.mask))
    covered = result.maps.covered
    assert maps.height is not None
    deviation = float(np.abs(maps.height[covered]).max()) if covered.any() else 0.0
    return {"faces": result.low.face_count, "flip_mean": float(np.mean(flips)), "deviation": deviation}


# The search stops once the bracket's two ends are within this factor of each other.
SEARCH_RESOLUTION = 1.05


def search_faces(
    dense_path: str | os.PathLike[str],
    workdir: Path,
    settings: BakeSettings,
    *,
    max_flip: float | None,
    max_deviation: float | None,
    smallest: int = 16,
    up: str = "y",
    report: Callable[[dict[str, Any]], None] | None = None,
    loaded: tuple[Mesh, Cleaning] | None = None,
    reuse: Reuse | None = None,
) -> SearchResult:
    """The fewest faces whose bake meets `max_flip` (mean FLIP of the normal-mapped render) and
    `max_deviation` (object units), by bisection on a log scale of face counts.

    Error falls with the face count but not strictly, so the answer is the smallest passing
    count of the bracket, found to within SEARCH_RESOLUTION; every count tried is returned, and
    handed to `report` as it is measured (each one is a bake: progress for a caller). The
    candidates share the dense mesh as loaded (`loaded`, as `bake.pipeline.run` takes it,
    loaded here where not given) and its Embree scene, and add what they made to `reuse` where
    given.
    """
    dense_path = Path(dense_path)
    loaded = load_clean(dense_path) if loaded is None else loaded
    # The textures the maps read, once for all the candidates (`run` leaves it to a caller that
    # gives it the mesh loaded).
    check_textures_for(loaded[0], resolve_maps(Path(dense_path), loaded[0], settings.maps)[0])
    dense = with_smooth_normals(as_read(dense_path, loaded))
    total = dense.face_count
    tried: list[dict[str, Any]] = []
    reuse = Reuse() if reuse is None else reuse

    def passes(faces: int) -> bool:
        try:
            figures = level_error(
                dense_path,
                faces,
                workdir / f"candidate-{faces}",
                settings,
                dense=dense,
                up=up,
                loaded=loaded,
                reuse=reuse,
            )
        except BakeError as exc:  # too coarse to bake at all (rays miss, atlas overflows)
            tried.append({"target_faces": faces, "passes": False, "reason": str(exc)})
            if report is not None:
                report(tried[-1])
            return False
        ok = (max_flip is None or figures["flip_mean"] <= max_flip) and (
            max_deviation is None or figures["deviation"] <= max_deviation
        )
        tried.append({**figures, "target_faces": faces, "passes": ok})
        if report is not None:
            report(tried[-1])
        return ok

    # The full mesh is taken to pass until the bracket closes on it: baking it is the slowest try.
    low, high = min(smallest, total), total
    if passes(low):
        high = low
    while high > low * SEARCH_RESOLUTION and high - low > 1:
        middle = int(round(np.sqrt(low * high)))
        if middle in (low, high):
            break
        if passes(middle):
            high = middle
        else:
            low = middle
    if not any(int(t["target_faces"]) == high for t in tried) and not passes(high):
        best = tried[-1]
        flip, deviation = best.get("flip_mean", float("nan")), best.get("deviation", float("nan"))
        raise BakeError(
            f"{dense_path}: even all {total:,} faces miss `max_flip`/`max_deviation` "
            f"(mean FLIP {flip:.4f}, deviation {deviation:.4g})"
        )
    chosen = next(t for t in tried if int(t["target_faces"]) == high)
    return SearchResult(high, chosen["flip_mean"], chosen["deviation"], tried)


def run_within(
    dense_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    settings: BakeSettings,
    *,
    max_flip: float | None = None,
    max_deviation: float | None = None,
    up: str = "y",
    report: Callable[[dict[str, Any]], None] | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """`bake run --max-flip E [--max-deviation D]`: the fewest faces within the bounds, baked.

    Candidates are baked in a hidden folder inside the staging folder, with the maps their
    measurement reads; the count found is baked there again with every map, from the same
    low-poly and atlas (the same normal map, to the byte), and those files become the output,
    its manifest saying what was asked, chosen, reached and tried; that last bake's stages go
    to `progress`, as `bake.pipeline.run`'s do. The armadillo at 0.05 (9
    candidates): 48.3-53.9 s against 116.8-124.3 s when each candidate was baked with every map
    (ao's rays most of a 2048 px bake) from a dense mesh loaded again, alternating runs, the
    same count and the same files to the byte.
    """
    settings.check()
    with keeping_textures(), staging(Path(out)) as stage:
        work = stage / ".search"
        loaded, reuse = load_clean(Path(dense_path)), Reuse()
        found = search_faces(
            dense_path,
            work,
            settings,
            max_flip=max_flip,
            max_deviation=max_deviation,
            up=up,
            report=report,
            loaded=loaded,
            reuse=reuse,
        )
        chosen = work / "chosen"
        final = replace(settings, faces=found.faces, ratio=None)
        run(dense_path, chosen, final, progress, loaded=loaded, reuse=reuse)
        manifest = json.loads((chosen / "manifest.json").read_text())
        manifest["search"] = {
            "max_flip": max_flip,
            "max_deviation": max_deviation,
            "chosen_faces": found.faces,
            "reached_flip_mean": found.flip_mean,
            "reached_deviation": found.deviation,
            "measured_on": f"normal_ts renders, 3 views about +{up.upper()}, 256 px, mean FLIP against the dense mesh",
            "tried": found.tried,
        }
        for item in chosen.iterdir():
            os.replace(item, stage / item.name)
        write_text(stage / "manifest.json", manifest_text(manifest))
        shutil.rmtree(work)
    return manifest
