"""A chain of levels of detail as one asset: `bake lod DENSE --out DIR`.

Each level is simplified from the dense mesh, fitted, unwrapped and baked against the original
dense mesh (`bake.pipeline.run`, every map `bake run` bakes), in `DIR/level-<faces>/`. What a
level looks like is measured where it would be shown: at each screen size s (pixels across the
framed bounding box, bake.render.frame), the level's normal-mapped render against the dense
mesh's, mean FLIP over three views about the up axis, both at s px with 4 samples a pixel. A
level's maps are baked at TEXELS_PER_PIXEL times the largest screen size it is shown at (a power
of two, at most `size_px`): a level never seen above 128 px needs no 2048 px maps.

- `--faces A,B,C` or `--levels N` (halving from the dense count): the levels are given; each is
  shown at the screen sizes where it is the coarsest level within `max_flip`, and its switch size
  is the smallest screen size at which it is shown.
- `--max-flip E` alone: for each screen size, smallest first, the fewest faces within E there, by
  bisection between the halving ladder's rungs (to within LOD_RESOLUTION); the chain is the
  distinct counts found, finest first.

Both take a level's error to grow with the screen size: a count that fails at one size is not
tried at larger ones (`_shown`, `_search`). That can only cost triangles, never the bound.

Outputs: `lod.glb` (the levels, MSFT_lod on the finest level's node, MSFT_screencoverage in its
extras), `lod.json` (LOD_SCHEMA: per level faces, vertices, bytes, switch size and coverage, FLIP
at each screen size, two-sided Hausdorff and RMS distance), `index.html` (the chain, a plot of
FLIP against screen size, each level beside the dense mesh at its switch size), the level folders.

With `textures="ktx2"` every measurement, the search's included, renders the level with the
normal and base colour maps it ships: UASTC KTX2, transcoded to BC7 and decoded.
"""

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bake.errors import BakeError
from bake.io import as_read, load_clean, load_mesh, sha256, staging, write_text
from bake.mesh import Cleaning, Mesh, bounds, diagonal, with_smooth_normals
from bake.metrics import flip_mean
from bake.settings import BakeSettings

if TYPE_CHECKING:
    from bake.pipeline import Reuse

__all__ = ["SCREEN_SIZES", "LOD_SCHEMA", "LodSettings", "make_chain", "halving_ladder"]

SCREEN_SIZES = (2048, 1024, 512, 256, 128)
LOD_SCHEMA = 1
# The bisection between two rungs stops once its ends are within this factor.
LOD_RESOLUTION = 1.1
# The coarsest level worth baking.
SMALLEST = 32
# Samples per pixel of every render: at a few hundred pixels the dense mesh's triangles are
# smaller than a pixel, and one sample a pixel aliases them into noise no level can match (at
# one sample, the armadillo needed more faces at 256 px than at 512).
PIXEL_SAMPLES = 4
# Map texels per screen pixel of the largest size a level is shown at. An atlas covers part of
# its square and a view sees part of the surface: on the armadillo at 5,405 faces, maps at 1x
# the screen size made the error grow as the screen shrank (mean FLIP 0.048, 0.090, 0.140 at
# 512, 256, 128 px), at 2x it still grew at 128 px, at 4x it falls (0.038, 0.032, 0.030).
TEXELS_PER_PIXEL = 4
# The smallest texture a level gets.
SMALLEST_TEXTURE = 64
# Folders whose decoded maps a chain keeps: at 2048 px a normal and a base colour map take 117 MB.
DECODED_FOLDERS = 4

Report = Callable[[str], None]


@dataclass(frozen=True, slots=True)
class LodSettings:
    """The chain's own choices, beside the BakeSettings of its levels' bakes: `bake lod`'s
    options, a batch config's `lod_*` keys."""

    faces: tuple[int, ...] | None = None  # the levels' face counts, given
    levels: int | None = None  # or this many, halving from the dense count
    max_flip: float = 0.05  # the mean FLIP a level keeps to where it is shown
    screen_sizes: tuple[int, ...] = SCREEN_SIZES
    textures: str = "png"  # lod.glb's textures: png, or ktx2 (UASTC)
    up: str = "y"  # the renders' up axis

    def check(self) -> None:
        if self.faces is not None and self.levels is not None:
            raise ValueError("give the levels' `faces` or their number of `levels`, not both")
        if self.faces is not None and (not self.faces or min(self.faces) < 4):
            raise ValueError(f"`faces`: expected face counts of at least 4, found {list(self.faces)}")
        if self.levels is not None and self.levels < 1:
            raise ValueError(f"`levels`: expected at least 1, found {self.levels}")
        if not 0.0 < self.max_flip <= 1.0:
            raise ValueError(f"`max_flip`: expected a fraction in (0, 1], found {self.max_flip}")
        if not self.screen_sizes or not all(16 <= s <= 16384 for s in self.screen_sizes):
            raise ValueError(f"`screen_sizes`: expected sizes of 16 to 16384 px, found {list(self.screen_sizes)}")
        if self.textures not in ("png", "ktx2"):
            raise ValueError(f"`textures`: expected png or ktx2, found {self.textures}")
        if self.up not in ("y", "z"):
            raise ValueError(f"`up`: expected y or z, found {self.up}")


@dataclass
class _Measure:
    """The dense mesh's renders at each screen size, and every level measured so far."""

    dense_path: Path
    dense: Mesh
    settings: BakeSettings
    work: Path
    up: str
    loaded: tuple[Mesh, Cleaning]  # the dense mesh as the bakes read it (load_clean), once for all
    views: int = 3
    textures: str = "png"  # ktx2: levels are measured with the textures compressed, as lod.glb ships them
    references: dict[int, list[Any]] = field(default_factory=dict)
    flips: dict[tuple[int, int, int], float] = field(default_factory=dict)  # (faces, maps px, size) -> mean FLIP
    folders: dict[tuple[int, int, tuple[str, ...]], Path] = field(default_factory=dict)  # (faces, px, maps) -> bake
    # The maps the renders read, by folder, the latest few: the search measures a 2048 px
    # candidate at up to three screen sizes, and reading its normal map back took 0.3 s each time.
    decoded: dict[Path, Any] = field(default_factory=dict)
    # Its scene, and each count's low-poly and atlas, made once for all the bakes (a count is
    # baked at several texture sizes, and a level kept once more with every map).
    reuse: "Reuse" = field(init=False)
    shipped_maps: tuple[str, ...] = ()
    measured_maps: tuple[str, ...] = ()
    report: Report | None = None

    def _views(self, size: int) -> list[tuple[Any, list[Any]]]:
        from bake.render import frame, light_for_view, light_from, views_around

        lo, hi = bounds(self.dense.positions)
        out = []
        for az, el in views_around(self.views):
            camera = frame(lo, hi, azimuth_deg=az, elevation_deg=el, size_px=size, up=self.up)
            out.append((camera, [light_from(*light_for_view(az, el), up=self.up)]))
        return out

    def __post_init__(self) -> None:
        from bake.pipeline import Reuse, resolve_maps

        self.reuse = Reuse()

        self.shipped_maps, _ = resolve_maps(self.dense_path, self.dense, self.settings.maps)
        # A candidate is baked with the maps its renders read, and a level kept with all of them
        # (the same low-poly and atlas: the same normal map, to the byte): on the armadillo at
        # 2048 px the default set's ao alone took longer than the normal map.
        self.measured_maps = ("normal_ts", *(["base_color"] if "base_color" in self.shipped_maps else []))

    def bake(self, faces: int, texture_px: int, *, every_map: bool = False) -> Path:
        """The level of `faces` baked with `texture_px` maps (once): the maps its renders read,
        or with `every_map` all that `bake run` would bake."""
        from bake.pipeline import run

        maps = self.shipped_maps if every_map else self.measured_maps
        key = (faces, texture_px, maps)
        if key not in self.folders:
            folder = self.work / f"level-{faces}-{texture_px}-{len(self.folders)}"
            # All maps: as the user asked (None: bake run's default set, recorded so in the manifest).
            asked = self.settings.maps if every_map else maps
            settings = replace(self.settings, faces=faces, ratio=None, size_px=texture_px, maps=asked)
            run(self.dense_path, folder, settings, loaded=self.loaded, reuse=self.reuse)
            self.folders[key] = folder
        return self.folders[key]

    def faces_drawn(self, faces: int) -> int:
        """The faces of the level baked for a count of `faces` (the count where none was baked)."""
        folder = next((f for key, f in self.folders.items() if key[0] == faces), None)
        if folder is None:
            return faces
        return int(json.loads((folder / "manifest.json").read_text())["low_poly"]["faces"])

    def flip(self, faces: int, size: int, texture_px: int | None = None) -> float:
        """Mean FLIP of the level of `faces` at screen size `size`, its maps at `texture_px`
        (by default the size's own, `texture_size`: what the search compares)."""
        from bake.render import render, render_relief

        texture_px = texture_size(size, self.settings.size_px) if texture_px is None else texture_px
        key = (faces, texture_px, size)
        if key in self.flips:
            return self.flips[key]
        try:
            folder = self.bake(faces, texture_px)
        except BakeError as exc:  # too coarse to bake at all
            if self.report is not None:
                self.report(f"{faces:,} faces: not baked ({exc})")
            self.flips[key] = math.inf
            return math.inf
        if size not in self.references:
            self.references[size] = [
                render(self.dense, c, lights, samples=PIXEL_SAMPLES) for c, lights in self._views(size)
            ]
        maps = self.rendered_maps(folder)
        errors = []
        for (camera, lights), ref in zip(self._views(size), self.references[size], strict=True):
            r = render_relief(maps, "normal_ts", camera, lights, samples=PIXEL_SAMPLES)
            errors.append(flip_mean(ref.rgb, r.rgb, ref.mask | r.mask))
        value = float(np.mean(errors))
        self.flips[key] = value
        if self.report is not None:
            self.report(f"{faces:,} faces at {size} px: mean FLIP {value:.4f}")
        return value

    def rendered_maps(self, folder: Path) -> Any:
        """The folder's maps that the renders read (normal and base colour), as shipped; the
        last DECODED_FOLDERS folders' are kept."""
        from bake.render import load_relief_maps

        if folder not in self.decoded:
            if len(self.decoded) >= DECODED_FOLDERS:
                del self.decoded[next(iter(self.decoded))]  # the oldest
            self.decoded[folder] = self.as_shipped(folder, load_relief_maps(folder, self.measured_maps))
        return self.decoded[folder]

    def normal_png(self, folder: Path) -> Path:
        """The tangent-space normal map as glTF takes it (+Y): the bake's own, or with
        `flip_green` the map re-encoded +Y beside the work."""
        if not self.settings.flip_green:
            return folder / "normal_ts.png"
        from bake.io import write_png16
        from bake.render import load_relief_maps

        png = self.work / f"{folder.name}-normal_ts.png"
        if not png.is_file():
            png.parent.mkdir(parents=True, exist_ok=True)
            write_png16(png, load_relief_maps(folder, ["normal_ts"]).normal_ts, scale=0.5, offset=0.5)
        return png

    def as_shipped(self, folder: Path, maps: Any) -> Any:
        """`maps` with the textures the renders read (the normal map, the base colour) as lod.glb
        carries them: with `ktx2`, compressed into the level's folder and decoded as a GPU would
        (BC7), so that what is measured is what is shipped."""
        if self.textures != "ktx2":
            return maps
        from bake.asset import glb_texture_files
        from bake.io import from_srgb
        from bake.io.ktx2 import decode, decode_normals

        read = glb_texture_files(folder, self.normal_png(folder))
        files = _compressed(folder, {slot: read[slot] for slot in ("normal", "base_color") if slot in read})
        images = dict(maps.images, normal_ts=decode_normals(files["normal"]))
        if "base_color" in files:
            colour = decode(files["base_color"])
            colour[..., :3] = from_srgb(colour[..., :3])
            images["base_color"] = colour
        return replace(maps, images=images)


def texture_size(screen_px: int, most: int) -> int:
    """The maps' side for a level shown up to `screen_px`: TEXELS_PER_PIXEL times it, the next
    power of two, clamped to [SMALLEST_TEXTURE, most]."""
    wanted = TEXELS_PER_PIXEL * screen_px
    return int(min(most, max(SMALLEST_TEXTURE, 1 << max(0, math.ceil(math.log2(wanted))))))


def halving_ladder(total: int, smallest: int = SMALLEST) -> list[int]:
    """Face counts from `total` halving down to `smallest`: the fixed-ratio chain of engine tools."""
    counts = [total]
    while counts[-1] // 2 >= smallest:
        counts.append(counts[-1] // 2)
    return counts


def _shown(
    levels: list[int],
    flips: Callable[[int, int], float],
    sizes: list[int],
    bound: float,
    *,
    bisect_first: bool = False,
) -> dict[int, int]:
    """Screen size -> the coarsest of `levels` within `bound` there (the finest where none is).

    Sizes are taken smallest first, and a level coarser than the one a smaller size shows is not
    tried: a level's error grows with the screen size (more of what it lost is resolved). The
    assumption can only cost triangles, never the bound: every level is measured where it is shown.
    Levels are tried coarsest first; with `bisect_first`, at the smallest size they are bisected
    (`_coarsest_passing`), as `_search` bisects the halving ladder there: the halving chain is
    measured where the search measured it."""
    shown: dict[int, int] = {}
    finest_first = sorted(levels, reverse=True)
    start = len(finest_first) - 1
    for n, size in enumerate(sorted(sizes)):

        def within(faces: int, size: int = size) -> bool:
            return flips(faces, size) <= bound

        if bisect_first and n == 0:
            start = max(0, _coarsest_passing(finest_first, start, within)[0])
        else:
            start = next((i for i in range(start, -1, -1) if within(finest_first[i])), 0)
        shown[size] = finest_first[start]
    return shown


def _coarsest_passing(finest_first: list[int], last: int, passes: Callable[[int], bool]) -> tuple[int, int | None]:
    """The index of the coarsest of finest_first[0 .. last] that `passes` (-1 where none does),
    by bisection: the error falls with the face count, so those that pass are the finest ones.
    Also the index of the finest one found failing (None where none was tried).
    Against trying them coarsest first, the armadillo's chain at the default sizes measured 3
    rungs at 128 px instead of 7: 20 bakes and 35 measurements in all instead of 24 and 39, the
    same lod.json."""
    passing, failing = -1, last + 1  # those up to `passing` pass, those from `failing` on fail
    while failing - passing > 1:
        middle = (passing + failing) // 2
        if passes(finest_first[middle]):
            passing = middle
        else:
            failing = middle
    return passing, (failing if failing <= last else None)


def _search(measure: _Measure, sizes: list[int], bound: float, ladder: list[int]) -> dict[int, int]:
    """Screen size -> the fewest faces within `bound` there, to within LOD_RESOLUTION.

    Sizes are taken smallest first; at each, the counts at or below the largest count that failed
    at a smaller size are not tried (as in `_shown`). The smaller size's answer is tried first,
    then the halving ladder's rungs above it climbed to the first that passes (error falls with
    the face count, so the rungs above that one are not baked; at the first size, the rungs
    bisected, as `_shown` does), then the bracket between the
    largest count known to fail and the smallest that passes is closed (`_between`)."""
    found: dict[int, int] = {}
    failing, previous = 0, None
    for size in sorted(sizes):

        def within(faces: int, size: int = size) -> bool:
            return measure.flip(faces, size) <= bound

        high: int | None
        if previous is None:  # the first size: the rungs bisected (`_coarsest_passing`)
            index, above = _coarsest_passing(ladder, len(ladder) - 1, within)
            high = ladder[index] if index >= 0 else None
            tried = [] if above is None else [ladder[above]]
        else:
            tried = [previous] + [f for f in reversed(ladder) if f > max(previous, failing)]
            high = next((f for f in tried if within(f)), None)
        if high is None:  # nothing within the bound: the dense mesh's own count
            found[size] = previous = ladder[0]
            continue
        low = max([failing, *(f for f in tried if f < high)])
        while low and high > low * LOD_RESOLUTION and high - low > 1:
            middle = _between(
                low,
                high,
                measure.flips.get((low, texture_size(size, measure.settings.size_px), size)),
                measure.flip(high, size),
                bound,
            )
            if middle in (low, high):
                break
            if measure.flip(middle, size) <= bound:
                high = middle
            else:
                low = middle
        found[size] = previous = high
        failing = low
    return found


def _between(low: int, high: int, low_error: float | None, high_error: float, bound: float) -> int:
    """The count to try between a failing `low` and a passing `high`: where the error, taken as
    linear in the log of the faces between the two, meets `bound` (the middle of the logs where
    `low`'s error is not known or not above `high`'s), kept a factor sqrt(LOD_RESOLUTION) from
    either end, so that every try shrinks the bracket by that much at least and one try closes
    a bracket within LOD_RESOLUTION squared. Against halving the bracket's logs, the search of
    the armadillo's chain at the default sizes took 23 measurements instead of 27 and found
    5,405, 4,752, 4,100, 3,029 and 2,702 faces where bisection found 5,405, 4,746, 4,168, 3,214
    and 2,702."""
    margin = math.sqrt(LOD_RESOLUTION)
    first, last = low * margin, high / margin
    if first >= last or low_error is None or not math.isfinite(low_error) or low_error <= high_error:
        return int(round(math.sqrt(low * high)))
    at = (low_error - bound) / (low_error - high_error)
    return int(round(min(max(low * (high / low) ** at, first), last)))


def make_chain(
    dense_path: str | Path,
    out: str | Path,
    settings: BakeSettings,
    *,
    faces: list[int] | None = None,
    levels: int | None = None,
    max_flip: float = 0.05,
    screen_sizes: tuple[int, ...] = SCREEN_SIZES,
    up: str = "y",
    textures: str = "png",
    report: Report | None = None,
) -> dict[str, Any]:
    """Make, bake and measure the chain; write lod.glb, lod.json and the level folders into
    `out` (staged, replaced as a whole). Returns lod.json's content. `textures` "ktx2": lod.glb
    embeds each map as UASTC KTX2 (KHR_texture_basisu, bake.io.ktx2), and lod.json gives the
    normal maps' angular error after decoding."""
    from bake._malloc import from_the_heap
    from bake.appearance import keeping_textures
    from bake.asset import alpha_mode, double_sided, glb_texture_files
    from bake.io.gltf import LodLevel, write_lod_glb
    from bake.manifest import settings_record, side_records
    from bake.maps import low_poly_tangents
    from bake.metrics import deviation, gpu_bytes
    from bake.pipeline import check_textures_for

    settings.check()
    if settings.tiles > 1:
        raise BakeError(
            f"`tiles`: a chain bakes each level into one texture, found {settings.tiles} UDIM tiles "
            "(tiles are for `bake run` and `bake maps`)"
        )
    chosen = LodSettings(None if faces is None else tuple(faces), levels, max_flip, tuple(screen_sizes), textures, up)
    chosen.check()
    dense_path, out = Path(dense_path), Path(out)
    sizes = sorted({int(s) for s in screen_sizes}, reverse=True)
    loaded = load_clean(dense_path)  # as the bakes take it, read once
    dense = with_smooth_normals(as_read(dense_path, loaded))
    total = dense.face_count
    # Textures decoded once, and the renders' temporaries kept in the heap for the next render.
    with keeping_textures(), from_the_heap(), staging(out) as stage:
        measure = _Measure(dense_path, dense, settings, stage / ".work", up, loaded, textures=textures, report=report)
        check_textures_for(loaded[0], measure.shipped_maps)  # once, before the first bake
        ladder = halving_ladder(total)
        if faces is not None:
            chain = sorted({min(int(f), total) for f in faces}, reverse=True)
        elif levels is not None:
            chain = ladder[: max(1, levels)]
        else:
            chain = sorted(set(_search(measure, sizes, max_flip, ladder).values()), reverse=True)
        shown = _shown(chain, measure.flip, sizes, max_flip)
        given = faces is not None or levels is not None
        baseline = None if given else _shown(ladder, measure.flip, sizes, max_flip, bisect_first=True)
        (stage / "images").mkdir()
        records = []
        lod_levels = []
        notes: list[str] = []
        dropped: list[dict[str, Any]] = []
        for i, count in enumerate(chain):
            at = [s for s in sizes if shown[s] == count]
            if not at and i:  # never the coarsest within the bound anywhere: not worth shipping
                own = [v for (f, _, _), v in measure.flips.items() if f == count]
                if not own:  # a coarser level met the bound before the search came to it
                    why = f"shown at no screen size: a coarser level meets max_flip {max_flip:g} at every size"
                elif any(v <= max_flip for v in own):
                    why = f"shown at no screen size: wherever it meets max_flip {max_flip:g}, a coarser level does too"
                else:
                    why = f"over max_flip {max_flip:g} wherever it was measured (mean FLIP {min(own):.4f} at best)"
                dropped.append({"faces": count, "reason": why})
                notes.append(f"the {count:,}-face level is left out of the chain, {why}")
                continue
            if not at:
                notes.append(
                    f"the {count:,}-face level is kept for screens above {sizes[0]} px only: a coarser level "
                    f"meets max_flip {max_flip:g} at every size measured"
                )
            texture_px = texture_size(max(at) if at else sizes[0], settings.size_px)
            # Where it takes over; a finest level no size shows does so above the largest size
            # only (its coverage just above 1: the level shown at that size needs 1 itself).
            switch = min(at) if at else sizes[0] + 1
            # The level as shipped, from its measured bake (the same low-poly, atlas and normal
            # map): its FLIP at every size and its render at the switch size; then baked again
            # with every map (ao and the like, which no render reads). The every-map bakes were
            # tried on a thread beside the measurements: 138.7 s against 143.2 s on the armadillo
            # (within this machine's noise), 2.3 GB at the peak instead of 1.75.
            flips = {str(s): round(measure.flip(count, s, texture_px), 6) for s in sizes}
            over = [s for s in at if flips[str(s)] > max_flip]
            if over:
                notes.append(
                    f"the {count:,}-face level is shown at {', '.join(map(str, over))} px over max_flip "
                    f"{max_flip:g} (mean FLIP {', '.join(f'{flips[str(s)]:.4f}' for s in over)}): no level "
                    "of the chain is within it there"
                )
            # Named for the faces it has (the simplifier may stop a face or two short of the
            # count), or for the count too where two counts gave as many faces.
            drawn = measure.faces_drawn(count)
            name = f"level-{drawn}" if not (stage / f"level-{drawn}").exists() else f"level-{drawn}-{count}"
            _switch_render(measure, count, min(switch, sizes[0]), texture_px, stage / "images" / f"{name}.png")
            baked = measure.bake(count, texture_px, every_map=True)
            folder = stage / name
            baked.rename(folder)
            measure.folders[(count, texture_px, measure.shipped_maps)] = folder
            manifest = json.loads((folder / "manifest.json").read_text())
            low = with_smooth_normals(replace(load_mesh(folder / "low.obj"), face_material=None, materials=()))
            distances = deviation(dense, low)
            records.append(
                {
                    "faces": low.face_count,
                    "target_faces": count,
                    "vertices": low.vertex_count,
                    # POSITION, NORMAL, TEXCOORD_0 and TANGENT: 48 bytes a vertex, as in bake compare
                    "gpu_bytes": gpu_bytes(low.vertex_count, low.face_count, attributes_bytes=48),
                    "shown_at_px": at,
                    "over_max_flip_px": over,  # sizes it is shown at but above the bound (no level meets it)
                    "switch_px": switch,
                    "screen_coverage": None,  # set below, once the last level is known
                    "texture_px": texture_px,
                    "flip_mean": flips,
                    "hausdorff": distances["hausdorff"],
                    "rms": distances["rms"],
                    "hausdorff_px_at_switch": round(distances["hausdorff"] / diagonal(dense) * switch, 4),
                    "texture_bytes": sum(p.stat().st_size for p in folder.glob("*.png")),
                    "folder": folder.name,
                    # With --normal-bits 8: the delivered normal map's angle to the baked one.
                    "normal_map_error_deg": manifest["outputs"].get("normal_ts.png", {}).get("error_deg"),
                    "maps": manifest["maps"]["baked"],
                }
            )
            has_alpha = (manifest["outputs"].get("base_color.png") or {}).get("channels") == "RGBA"
            mode, cutoff = alpha_mode(dense.materials, has_alpha)
            normal_png = measure.normal_png(folder)  # glTF's normal maps are +Y
            files = glb_texture_files(folder, normal_png)
            if textures == "ktx2":
                files = _compressed(folder, files)
                from bake.io.ktx2 import normal_error_deg
                from bake.texels import texel_samples

                inside = texel_samples(low, size_px=texture_px, samples=1).covered  # the texels it draws
                records[-1]["normal_map_ktx2_error_deg"] = normal_error_deg(normal_png, files["normal"], inside)
            lod_levels.append(
                LodLevel(
                    mesh=low,
                    tangents=low_poly_tangents(low),
                    textures={slot: path.read_bytes() for slot, path in files.items()},
                    coverage=switch / sizes[0],
                    alpha_mode=mode,
                    alpha_cutoff=cutoff,
                    double_sided=double_sided(dense.materials),
                )
            )
        # MSFT_screencoverage: each level from its switch size down; nothing is drawn below the
        # last value, so the coarsest level's is 0 (it stays on screen however small).
        lod_levels[-1] = replace(lod_levels[-1], coverage=0.0)
        for record_, level in zip(records, lod_levels, strict=True):
            record_["screen_coverage"] = level.coverage
        write_lod_glb(stage / "lod.glb", lod_levels)
        record: dict[str, Any] = {
            "schema": LOD_SCHEMA,
            "dense": str(dense_path),
            "dense_sha256": sha256(dense_path),
            # Its materials, textures and buffers, where it has files of those.
            "dense_files": side_records(dense_path, dense),
            "dense_faces": total,
            "max_flip": max_flip,
            "screen_sizes": sizes,
            "measured_on": f"normal_ts renders, {measure.views} views about +{up.upper()}, at each screen size, "
            "mean FLIP against the dense mesh"
            + (", the level's KTX2 normal and base colour maps decoded as BC7" if textures == "ktx2" else ""),
            "screen_coverage": f"switch_px / {sizes[0]} (the largest screen size)",
            "levels": records,
            "dropped_levels": dropped,  # levels asked for or measured that no screen size shows
            "notes": notes,
            # The faces drawn: the simplifier may stop a face or two short of a level's count.
            "triangles_shown": {str(s): measure.faces_drawn(shown[s]) for s in sizes},
            # What made the chain, so that a batch can tell an up-to-date one (bake.batch).
            "settings": settings_record(settings),
            "lod_settings": asdict(chosen),
        }
        if baseline is not None:
            record["halving_chain_triangles_shown"] = {str(s): measure.faces_drawn(baseline[s]) for s in sizes}
        write_text(stage / "lod.json", json.dumps(record, indent=2, sort_keys=False) + "\n")
        _plot(stage / "flip.png", record)
        write_text(stage / "index.html", _page(record, stage))
        import shutil

        shutil.rmtree(stage / ".work", ignore_errors=True)
    return record


# How each glTF slot's texture is compressed: colour (sRGB) or linear data.
KTX2_KINDS = {"base_color": "colour", "emissive": "colour", "normal": "normal"}


def _compressed(folder: Path, files: dict[str, Path]) -> dict[str, Path]:
    """Each texture of a level as KTX2 in its folder, encoded once per file (the ORM serves two
    slots; the textures measured are the ones shipped): `normal_ts.ktx2`, else the PNG's name."""
    from bake.io.ktx2 import encode

    out: dict[str, Path] = {}
    for slot, png in files.items():
        ktx2 = folder / ("normal_ts.ktx2" if slot == "normal" else png.stem + ".ktx2")
        if not ktx2.is_file():
            encode(png, ktx2, kind=KTX2_KINDS.get(slot, "data"))
        out[slot] = ktx2
    return out


def _switch_render(measure: _Measure, faces: int, size: int, texture_px: int, path: Path) -> None:
    """The dense mesh and the level side by side at its switch size, first view, as `lod`
    measured them (index.html's images/level-<faces>.png)."""
    from bake.io import write_png8_srgb
    from bake.render import render_relief

    measure.flip(faces, size, texture_px)  # the dense renders at that size, cached
    camera, lights = measure._views(size)[0]
    ref = measure.references[size][0]
    maps = measure.rendered_maps(measure.bake(faces, texture_px))
    low = render_relief(maps, "normal_ts", camera, lights, samples=PIXEL_SAMPLES)
    write_png8_srgb(path, np.concatenate([ref.rgb, low.rgb], axis=1))


def _plot(path: Path, record: dict[str, Any]) -> None:
    """Mean FLIP against screen size, a line per level, the bound dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bake.io import atomic_path

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    sizes = record["screen_sizes"]
    for level in record["levels"]:
        ys = [level["flip_mean"][str(s)] for s in sizes]
        ax.plot(sizes, ys, marker="o", label=f"{level['faces']:,} faces")
    ax.axhline(record["max_flip"], linestyle="--", color="grey", label=f"bound {record['max_flip']}")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("screen size (px across the asset)")
    ax.set_ylabel("mean FLIP against the dense mesh")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", metadata={"Software": "bake", "Creation Time": None})
    plt.close(fig)


def _page(record: dict[str, Any], folder: Path) -> str:
    """index.html: the chain, the plot and each level at its switch size; one file (images
    embedded, as bake compare's page)."""
    import html

    from bake.comparison import embedded_image

    e = html.escape
    sizes = record["screen_sizes"]
    head = "".join(f"<th>FLIP at {s} px</th>" for s in sizes)
    rows = []
    for lv in record["levels"]:
        flips = "".join(
            f"<td{' class=shown' if s in lv['shown_at_px'] else ''}>{lv['flip_mean'][str(s)]:.4f}</td>" for s in sizes
        )
        rows.append(
            f"<tr><td>{lv['faces']:,}</td><td>{lv['vertices']:,}</td><td>{lv['texture_px']}</td>"
            f"<td>{', '.join(map(str, lv['shown_at_px']))}</td><td>{lv['switch_px']}</td>"
            f"<td>{lv['screen_coverage']:.4g}</td><td>{lv['hausdorff_px_at_switch']:.2f}</td>{flips}</tr>"
        )
    renders = "".join(
        f"<figure>{embedded_image(folder / 'images', lv['folder'] + '.png', lv['folder'])}"
        f"<figcaption>dense (left) and {lv['faces']:,} faces (right) at {lv['switch_px']} px</figcaption></figure>"
        for lv in record["levels"]
    )
    halving = record.get("halving_chain_triangles_shown")
    compare = ""
    if halving is not None:
        cells = "".join(f"<td>{record['triangles_shown'][str(s)]:,} / {halving[str(s)]:,}</td>" for s in sizes)
        compare = (
            "<h2>Faces drawn: this chain / halving</h2><table><tr>"
            + "".join(f"<th>{s} px</th>" for s in sizes)
            + f"</tr><tr>{cells}</tr></table>"
        )
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>bake lod: {e(Path(record["dense"]).name)}</title>
<style>body{{font-family:sans-serif;max-width:1400px;margin:1em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}td.shown{{background:#dfd}}
figure{{display:inline-block;margin:6px}}img{{max-width:680px}}</style></head><body>
<h1>{e(Path(record["dense"]).name)}: {record["dense_faces"]:,} faces, {len(record["levels"])} levels</h1>
<p>Each level within mean FLIP {record["max_flip"]} where it is shown (green): {e(record["measured_on"])}.</p>
<table><tr><th>faces</th><th>vertices</th><th>maps px</th><th>shown at px</th><th>switch px</th>
<th>screen coverage</th><th>Hausdorff px at switch</th>{head}</tr>{"".join(rows)}</table>
{compare}
<h2>Mean FLIP against screen size</h2>{embedded_image(folder, "flip.png", "mean FLIP against screen size")}
<h2>Each level at its switch size</h2>{renders}
</body></html>
"""
