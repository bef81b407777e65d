"""BakeSettings and the stages in order: load, simplify, unwrap, sample, trace, pad, write.

`run` bakes a dense mesh onto its own simplification; `bake_onto` bakes onto an
artist's low-poly. Both write into a staging folder beside `out` and move the
finished files into place only when every stage has succeeded, so a failed run
leaves no partial output.
"""

import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake.asset import (
    MTL_NAME,
    alpha_mode,
    double_sided,
    glb_textures,
    has_mtl,
    mtl_names,
    tile_file,
    write_mtl,
    write_orm,
)
from bake.errors import BakeError
from bake.io import (
    check_output,
    load_clean,
    staging,
    write_exr,
    write_obj,
    write_png8_colour,
    write_png8_linear,
    write_png16,
    write_text,
)
from bake.manifest import MANIFEST_SCHEMA, TANGENT_CONVENTION, input_record, manifest_text, settings_record, versions
from bake.maps import (
    Deviation,
    Maps,
    bake_maps,
    default_ao_distance,
    dilate,
    join_tiles,
    kind_of,
    low_poly_tangents,
    measure_deviation,
    padding_rings,
)
from bake.maps.kind import EncodeOptions, Output
from bake.material import Material, feeds
from bake.memory import check_fits
from bake.mesh import Cleaning, Mesh, Topology, with_smooth_normals
from bake.names import APPEARANCE_MAPS, DEFAULT_MAPS, FIRST_TILE, MAP_NAMES, MAX_TILES
from bake.raycast import Scene, build_scene
from bake.settings import BakeSettings, target_faces
from bake.simplify import Fit, Simplified, check_tears, fit_to_surface, simplify, target_notes, tears
from bake.tangents import CornerTangents
from bake.texels import texel_samples
from bake.unwrap import Unwrapped, check_uvs, unwrap

__all__ = ["BakeResult", "Reuse", "run", "bake_onto"]

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True, slots=True)
class BakeResult:
    out: Path
    manifest: dict[str, Any]
    maps: Maps  # padded as written; normal_ts +Y (OpenGL) even with flip_green
    low: Mesh


@dataclass
class Reuse:
    """What `run` made that later runs on the same dense mesh with the same settings take as it
    is: the dense mesh's Embree scene, the simplified and fitted low-poly per face count, and its
    atlas per texture size (`bake lod` bakes a count at several texture sizes, then once more
    with every map). Every stage is deterministic, so a run that takes them writes what it would
    have made; its manifest times the stages it ran, and `low_poly.reused` names the others.
    On the armadillo's chain, 20 bakes of 12 counts, the stages not run again took 0.6 to 1.3 s
    a bake."""

    dense_sha256: str | None = None  # the dense file's, set by the first run
    scene: Scene | None = None
    fitted: dict[tuple[int, bool, int | None], tuple[Simplified, Mesh, Fit | None]] = field(default_factory=dict)
    unwrapped: dict[tuple[int, bool, int | None, int, int, int], Unwrapped] = field(default_factory=dict)


class _Clock:
    def __init__(self, progress: Progress | None) -> None:
        self.seconds: dict[str, float] = {}
        self.progress = progress

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        if self.progress is not None:
            self.progress(name, 0, 1)
        start = time.perf_counter()
        yield
        self.seconds[name] = round(time.perf_counter() - start, 4)
        if self.progress is not None:
            self.progress(name, 1, 1)


# What a map's texture slot needs of the dense mesh, as its refusal says it.
NEEDS = {
    "base_color": "colours (vertex colours or materials)",
    "metallic_roughness": "metallic-roughness materials (glTF's PBR)",
    "occlusion": "occlusion textures",
    "emissive": "emissive colour or texture",
}


def fed(dense: Mesh, name: str) -> bool:
    """Whether the dense mesh has what map `name` bakes from (its colour, its materials' textures)."""
    kind = kind_of(name)
    if kind.optional_slots or not kind.slots:
        return True
    # A kind bakes from its first slot; the others refine it where the mesh has them.
    slot = kind.slots[0]
    return feeds(dense.materials, slot) or (slot == "base_color" and dense.colors is not None)


def _check_feeds(dense_path: Path, dense: Mesh, maps: tuple[str, ...]) -> None:
    """BakeError, before any stage, for a map the dense mesh has nothing to bake from, or whose
    source bake cannot read faithfully."""
    for name in maps:
        kind = kind_of(name)
        if not fed(dense, name):
            missing = kind.slots[0]
            raise BakeError(f"{dense_path}: `{name}` needs the dense mesh's {NEEDS[missing]}, and it has none")
        for slot in kind.slots:
            unread = next((m.unread[slot] for m in dense.materials if slot in m.unread), None)
            if unread:
                raise BakeError(f"{dense_path}: `{name}`: {unread}")
            if dense.uvs is None and any(slot in m.textures for m in dense.materials):
                raise BakeError(
                    f"{dense_path}: its materials have {slot} textures, but the mesh has no texture coordinates"
                )


def _source(dense: Mesh, name: str) -> str:
    """What of the dense mesh map `name` is baked from, for the manifest."""
    kind = kind_of(name)
    textured = any(slot in m.textures for m in dense.materials for slot in kind.slots)
    if name == "material_id":
        return "the dense materials' names"
    if not kind.slots:
        return "the dense geometry"
    if kind.optional_slots:
        return "the dense geometry and its normal maps" if textured else "the dense geometry"
    parts = ["vertex colours"] if name == "base_color" and dense.colors is not None else []
    if dense.materials:
        parts.append("material factors and textures" if textured else "material factors")
    return " x ".join(parts)


def check_textures_for(dense: Mesh, maps: tuple[str, ...]) -> None:
    """The texture files the maps will read open as images (`check_textures`): a broken one is
    refused before the stages that take time, not after them."""
    from bake.appearance import check_textures

    check_textures(dense.materials, {slot for name in maps for slot in kind_of(name).slots})


def resolve_maps(
    dense_path: Path, dense: Mesh, asked: tuple[str, ...] | None
) -> tuple[tuple[str, ...], dict[str, Any]]:
    """The maps to bake, checked against what the dense mesh feeds (`_check_feeds`), and the
    manifest's record of them. `asked` None is the default: the shape's maps, each appearance
    map the dense mesh feeds and bake can read (one it cannot read is left out, with a note),
    and ao."""
    notes = []
    given = asked
    if asked is None:
        chosen = set(DEFAULT_MAPS) | {"ao"}
        for name in APPEARANCE_MAPS:
            if not fed(dense, name):
                continue
            unread = next((m.unread[s] for m in dense.materials for s in kind_of(name).slots if s in m.unread), None)
            if unread:
                notes.append(f"{dense_path}: `{name}` not baked: {unread}")
                continue
            chosen.add(name)
        asked = tuple(n for n in MAP_NAMES if n in chosen)
    _check_feeds(dense_path, dense, asked)
    record = {
        "asked": "default" if given is None else list(given),
        "baked": list(asked),
        "sources": {name: _source(dense, name) for name in asked},
        "notes": notes,
    }
    return asked, record


def _check_memory(
    dense_path: Path, dense: Mesh, settings: BakeSettings, maps: tuple[str, ...], *, simplify: bool
) -> None:
    """The memory check (bake.memory) of a bake of `dense` into `maps` with `settings`, before
    its first heavy stage."""
    check_fits(
        dense_path,
        dense.face_count,
        settings.size_px,
        settings.samples,
        simplify=simplify,
        max_memory_gb=settings.max_memory_gb,
        tiles=settings.tiles,
        occlusion=any(kind_of(name).occludes for name in maps),
    )


def hard_edges_without_seams(low: Mesh) -> int:
    """The edges between two faces (welded by position) where the normals split but the uvs do
    not: there one texel row serves two tangent frames, and a tangent-space map shows a line."""
    if low.normals is None or low.uvs is None or low.face_count == 0:
        return 0
    _, point = np.unique(low.positions, axis=0, return_inverse=True)
    point = point.reshape(-1)
    a, b = low.faces.reshape(-1), np.roll(low.faces, -1, axis=1).reshape(-1)  # each face's edges
    swap = point[a] > point[b]
    a, b = np.where(swap, b, a), np.where(swap, a, b)  # ends ordered by point
    order = np.lexsort((point[b], point[a]))
    a, b = a[order], b[order]
    pa, pb = point[a], point[b]
    starts = np.flatnonzero(np.r_[True, (pa[1:] != pa[:-1]) | (pb[1:] != pb[:-1])])
    runs = np.diff(np.r_[starts, len(a)])
    first = starts[runs == 2]  # edges met by exactly two faces
    x, y = first, first + 1  # the two faces' copies of one edge
    normals_split = (low.normals[a[x]] != low.normals[a[y]]).any(axis=1) | (low.normals[b[x]] != low.normals[b[y]]).any(
        axis=1
    )
    uvs_split = (low.uvs[a[x]] != low.uvs[a[y]]).any(axis=1) | (low.uvs[b[x]] != low.uvs[b[y]]).any(axis=1)
    return int((normals_split & ~uvs_split).sum())


def _hard_edge_notes(low: Mesh, low_path: Path) -> list[str]:
    count = hard_edges_without_seams(low)
    if not count:
        return []
    return [
        f"{low_path}: {count:,} hard edges (split normals) have no uv seam: one texel serves both faces' tangent "
        "frames there, so a tangent-space map shows a line along them; split the uvs at hard edges, or smooth "
        "those normals"
    ]


def _gutter_notes(unwrapped: Unwrapped, settings: BakeSettings) -> list[str]:
    if unwrapped.gutter_px >= settings.padding_px:
        return []
    return [
        f"{unwrapped.charts:,} charts leave room for a {unwrapped.gutter_px:.1f} px gutter at {settings.size_px} px, "
        f"not the {settings.padding_px} px asked"
    ]


def _atlas_record(unwrapped: Unwrapped) -> dict[str, Any]:
    record: dict[str, Any] = {
        "charts": unwrapped.charts,
        "atlas_px": list(unwrapped.atlas_px),
        "gutter_px": round(unwrapped.gutter_px, 3),
    }
    if unwrapped.tile_px:
        record["tile_atlas_px"] = [list(px) for px in unwrapped.tile_px]
    return record


def run(
    dense_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    settings: BakeSettings,
    progress: Progress | None = None,
    *,
    loaded: tuple[Mesh, Cleaning] | None = None,
    reuse: Reuse | None = None,
) -> BakeResult:
    """Load, simplify, unwrap and bake `dense_path` into `out`. `loaded`: the dense mesh as
    `load_clean(dense_path)` gives it, where the caller has it already (`bake lod` bakes a
    candidate level at a time from one dense mesh); `reuse`: what earlier runs on it made, which
    this run adds to (`Reuse`)."""
    settings.check()
    check_output(out)
    clock = _Clock(progress)
    dense_path = Path(dense_path)
    with clock.stage("load"):
        dense, cleaning = load_clean(dense_path) if loaded is None else loaded
    maps, maps_record = resolve_maps(dense_path, dense, settings.maps)
    _check_memory(dense_path, dense, settings, maps, simplify=True)
    if loaded is None:  # a caller that loaded the mesh for many bakes (bake lod) checks them once
        check_textures_for(dense, maps)
    # The input's record holds its checksum and topology (bodies, boundary edges): timed apart.
    with clock.stage("inputs"):
        inputs = {"dense": input_record(dense_path, dense, cleaning)}
    target = target_faces(dense.face_count, settings.faces, settings.ratio)
    # Without `reuse`, nothing outlives this run.
    made = Reuse() if reuse is None else reuse
    if made.dense_sha256 is None:
        made.dense_sha256 = inputs["dense"]["sha256"]
    elif made.dense_sha256 != inputs["dense"]["sha256"]:
        raise ValueError(f"`reuse`: made from another dense mesh than {dense_path}")
    reused = []
    fitted_key = (target, settings.fit, settings.threads)
    earlier = made.fitted.get(fitted_key)
    if earlier is not None:
        simplified, low, fit = earlier
        reused += ["simplify", "fit"] if fit is not None else ["simplify"]
    else:
        with clock.stage("simplify"):
            simplified = simplify(dense, target_faces=target, fit=False, threads=settings.threads)
        low, fit = simplified.mesh, None
    # One Embree scene of the dense mesh serves the fit's nearest points and the bake's rays.
    scene = made.scene
    if scene is None:
        with clock.stage("scene"):
            scene = made.scene = build_scene(with_smooth_normals(dense))
    else:
        reused.append("scene")
    if earlier is None:
        if settings.fit and target < dense.face_count:
            with clock.stage("fit"):
                low, fit = fit_to_surface(low, dense, threads=settings.threads, scene=scene)
        made.fitted[fitted_key] = (simplified, low, fit)
    dense_shape = Topology(**inputs["dense"]["topology"])
    shape = check_tears(dense_path, dense_shape, low, allow=settings.allow_tears)
    atlas_key = (*fitted_key, settings.size_px, settings.padding_px, settings.tiles)
    if atlas_key in made.unwrapped:
        unwrapped = made.unwrapped[atlas_key]
        reused.append("unwrap")
    else:
        with clock.stage("unwrap"):
            unwrapped = unwrap(
                low,
                size_px=settings.size_px,
                padding_px=settings.padding_px,
                name=f"{dense_path} (simplified)",
                tiles=settings.tiles,
            )
        made.unwrapped[atlas_key] = unwrapped
    del made
    low_info = {
        "source": "simplified and unwrapped",
        "target_faces": target,
        "notes": target_notes(
            dense_path, dense, low, target, shape, asked=settings.faces is not None or settings.ratio is not None
        )
        + _gutter_notes(unwrapped, settings),
        "dropped_after_simplify": asdict(simplified.cleaning),
        "fit": None if fit is None else asdict(fit),
        "topology": asdict(shape),
        "tears": tears(dense_shape, shape),
        **_atlas_record(unwrapped),
        # The stages whose output an earlier run made (`reuse`), untimed here.
        **({"reused": reused} if reused else {}),
    }
    return _bake_and_write(
        "run",
        dense,
        unwrapped.mesh,
        out,
        replace(settings, maps=maps),
        clock,
        inputs,
        low_info,
        maps_record,
        scene=scene,
    )


def bake_onto(
    dense_path: str | os.PathLike[str],
    low_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    settings: BakeSettings,
    progress: Progress | None = None,
) -> BakeResult:
    """Bake `dense_path` onto the artist's low-poly `low_path` (its own uvs, or a new atlas)."""
    settings.check()
    check_output(out)
    clock = _Clock(progress)
    dense_path, low_path = Path(dense_path), Path(low_path)
    with clock.stage("load"):
        dense, dense_cleaning = load_clean(dense_path)
        maps, maps_record = resolve_maps(dense_path, dense, settings.maps)
        _check_memory(dense_path, dense, settings, maps, simplify=False)
        check_textures_for(dense, maps)
        low, low_cleaning = load_clean(low_path)
    with clock.stage("inputs"):
        inputs = {
            "dense": input_record(dense_path, dense, dense_cleaning),
            "low": input_record(low_path, low, low_cleaning),
        }
    if settings.unwrap:
        with clock.stage("unwrap"):
            unwrapped = unwrap(
                Mesh(low.positions, low.faces, normals=low.normals),
                size_px=settings.size_px,
                padding_px=settings.padding_px,
                name=str(low_path),
                tiles=settings.tiles,
            )
        low = unwrapped.mesh
        low_info: dict[str, Any] = {
            "source": f"{low_path}, unwrapped",
            **_atlas_record(unwrapped),
            "notes": _gutter_notes(unwrapped, settings),
        }
    else:
        low = check_uvs(low, str(low_path))
        low_info = {"source": f"{low_path}, its own uvs", "notes": _hard_edge_notes(low, low_path)}
    return _bake_and_write(
        "maps",
        dense,
        low,
        out,
        replace(settings, maps=maps),
        clock,
        inputs,
        low_info,
        maps_record,
        low_name=str(low_path),
    )


def _bake_and_write(
    command: str,
    dense: Mesh,
    low: Mesh,
    out: str | os.PathLike[str],
    settings: BakeSettings,
    clock: _Clock,
    inputs: dict[str, Any],
    low_info: dict[str, Any],
    maps_record: dict[str, Any],
    low_name: str = "low-poly",
    scene: Scene | None = None,
) -> BakeResult:
    """Bake and write; `settings.maps` is resolved (`resolve_maps`), `maps_record` says so.
    `scene` is the dense mesh's, with its smooth normals, where the caller has built it."""
    assert settings.maps is not None
    out = Path(out)
    low = with_smooth_normals(low)
    # One set of frames serves the bake and low.glb, so the two can never differ.
    tangents = low_poly_tangents(low) if "normal_ts" in settings.maps else None
    tiles = settings.tiles
    tile_faces = _tile_faces(low, tiles)
    with clock.stage("texels"):
        samples = [
            texel_samples(low, size_px=settings.size_px, samples=settings.samples, faces=faces, tile=k)
            for k, faces in enumerate(tile_faces)
        ]
    for k, (faces, one) in enumerate(zip(tile_faces, samples, strict=True)):
        if faces is not None and len(faces) == 0:
            raise BakeError(f"{low_name}: no face's uvs lie in UDIM tile {FIRST_TILE + k} (u from {k} to {k + 1})")
        if one.count == 0:
            where = f"UDIM tile {FIRST_TILE + k}" if tiles > 1 else "any UV face"
            assert low.uvs is not None
            (u0, v0), (u1, v1) = low.uvs.min(axis=0), low.uvs.max(axis=0)
            square = tiles == 1 and (u0 >= 1.0 or u1 <= 0.0 or v0 >= 1.0 or v1 <= 0.0)
            why = (
                f": every uv lies outside the unit square (u {u0:.3g} to {u1:.3g}, v {v0:.3g} to {v1:.3g}); "
                "move them into [0, 1]"
                if square
                else ""
            )
            raise BakeError(f"{low_name}: no texel centre lies inside {where} at {settings.size_px} px{why}")
    if scene is None:
        with clock.stage("scene"):
            scene = build_scene(with_smooth_normals(dense))
    deviation: Deviation | None = None
    # Holes or open edges in the dense mesh: rays that pass them to a far wall are told apart.
    open_surface = inputs["dense"]["topology"]["boundary_edges"] > 0
    front, back = settings.max_front, settings.max_back
    if front is None or back is None:
        with clock.stage("deviation"):
            deviation = measure_deviation(
                scene,
                low,
                samples,
                threads=settings.threads,
                keep_backfaces=settings.keep_backfaces,
                open_surface=open_surface,
            )
        front = deviation.max_distance if front is None else front
        back = deviation.max_distance if back is None else back
    ao_distance = default_ao_distance(dense) if settings.ao_distance is None else settings.ao_distance
    start = time.perf_counter()
    with clock.stage("rays"):
        # Tile by tile: one tile's sums and images at a time while its rays are traced.
        maps = join_tiles(
            [
                bake_maps(
                    scene,
                    low,
                    one,
                    max_front=front,
                    max_back=back,
                    maps=settings.maps,
                    tangents=tangents,
                    max_miss_fraction=settings.max_miss_fraction,
                    retry_distance=None if deviation is None else deviation.retry_distance,
                    threads=settings.threads,
                    progress=clock.progress,
                    name=low_name if tiles == 1 else f"{low_name}, UDIM tile {FIRST_TILE + k}",
                    keep_backfaces=settings.keep_backfaces,
                    ao_rays=settings.ao_rays,
                    ao_distance=ao_distance,
                    open_surface=open_surface,
                )
                for k, one in enumerate(samples)
            ]
        )
    ray_seconds = time.perf_counter() - start
    overlapping = sum(one.overlapping for one in samples)
    placed = _tile_of_faces(low)
    # The samples and the Embree scene are done with: their memory serves the write stage (the
    # scene's where it was built here; `run` built its own for the fit too, and holds it).
    del samples, scene
    # Figures the kinds add to the manifest (the height map's range), from the unpadded maps.
    summaries: dict[str, Any] = {}
    for name, image in maps.images.items():
        summaries.update(kind_of(name).summary(image, maps.covered))
    manifest: dict[str, Any] = {
        "schema": MANIFEST_SCHEMA,
        "command": command,
        "inputs": inputs,
        "settings": {**settings_record(settings), "maps": maps_record["asked"]},
        "maps": maps_record,
        "low_poly": {
            **low_info,
            "notes": low_info["notes"]
            + _outside_notes(placed, tiles, low_name)
            + _overlap_notes(overlapping, maps.samples, low_name, maps.images),
            "faces": low.face_count,
            "vertices": low.vertex_count,
            "atlas_coverage": round(float(maps.in_atlas.mean()), 6),
            "overlapping_samples": overlapping,
            **_tiles_record(placed, maps, tile_faces),
        },
        "rays": {
            "max_front": front,
            "max_back": back,
            "derived_from": None if deviation is None else asdict(deviation),
            "samples": maps.samples,
            "retried": maps.retried_samples,
            "found_on_retry": maps.found_on_retry,
            # Still no hit, and the line along the normal passes beside the dense surface: the
            # nearest dense point within the limit.
            "found_by_nearest": maps.found_by_nearest,
            "missed": maps.missed_samples,
            # Texels where no front-facing hit was found: only the far sides of thin parts.
            "backface_only_texels": maps.backface_only_texels,
            "miss_fraction": round(maps.miss_fraction, 8),
            "rays_per_second": round(2 * maps.samples / max(ray_seconds, 1e-9)),
        },
        "height_range": summaries.get("height_range"),
        # The `ao` map's rays: how many per sample and how far a surface still occludes.
        "ao": {"rays": settings.ao_rays, "distance": ao_distance, "derived": settings.ao_distance is None}
        if "ao" in settings.maps
        else None,
        **{k: v for k, v in summaries.items() if k != "height_range"},
        "tangent_space": {
            **TANGENT_CONVENTION,
            "green": "-Y (DirectX)" if settings.flip_green else "+Y (OpenGL, glTF)",
        },
        "uv_convention": "v = 1 is image row 0 (OBJ, Blender)",
        "outputs": {},  # filled in as the files are written
        "versions": versions(),
        "seconds": clock.seconds,
    }
    with staging(out) as stage:
        with clock.stage("write"):
            outputs = _pad_and_write(stage, maps, low, tangents, settings, dense.materials)
        # Each file's size, so that a pipeline (and a batch's skip) can tell a cut-short one.
        manifest["outputs"] = {
            name: record if name == "manifest.json" else {**record, "bytes": (stage / name).stat().st_size}
            for name, record in outputs.items()
        }
        manifest["seconds"] = dict(clock.seconds)
        write_text(stage / "manifest.json", manifest_text(manifest))
    return BakeResult(out=out, manifest=manifest, maps=maps, low=low)


def _centre_tile(low: Mesh, tiles: int | None = None) -> NDArray[np.int64]:
    """(F,) the UDIM tile, counted from 0 (1001), that holds the centre of each face's uvs: the
    tile it is baked into, drawn with and written in; with `tiles`, clipped to those tiles."""
    assert low.uvs is not None
    tile = np.floor(low.uvs[low.faces][..., 0].mean(axis=1)).astype(np.int64)
    return tile if tiles is None else np.clip(tile, 0, tiles - 1)


def _tile_of_faces(low: Mesh) -> NDArray[np.int64]:
    """(F,) `_centre_tile`, or -1 for a face not wholly inside that tile's unit square."""
    assert low.uvs is not None
    uv = low.uvs[low.faces]
    tile = _centre_tile(low)
    inside = ((uv[..., 0] >= tile[:, None]) & (uv[..., 0] <= tile[:, None] + 1)).all(axis=1)
    inside &= ((uv[..., 1] >= 0.0) & (uv[..., 1] <= 1.0)).all(axis=1)
    return np.where(inside, tile, -1)


def _tile_faces(low: Mesh, tiles: int) -> list[NDArray[np.int64] | None]:
    """The faces each tile's texture is baked from: all of them with one tile (None), else the
    faces whose centre lies in the tile (`_tile_of_faces`)."""
    if tiles == 1:
        return [None]
    tile = _centre_tile(low)
    return [np.flatnonzero(tile == k) for k in range(tiles)]


def _tiles_record(placed: NDArray[np.int64], maps: Maps, tile_faces: list[NDArray[np.int64] | None]) -> dict[str, Any]:
    """The manifest's account of where the faces lie in the texture (`placed`: `_tile_of_faces`):
    texels exist only inside [0, 1]^2 (or the tiles' squares), so a face outside gets no map."""
    tiles, size = len(tile_faces), maps.size_px
    outside = int(((placed < 0) | (placed >= tiles)).sum())
    if tiles == 1:
        return {"faces_outside_unit_square": outside}
    return {
        "faces_outside_tiles": outside,
        "tiles": [
            {
                "udim": FIRST_TILE + k,
                "faces": len(faces),
                "atlas_coverage": round(float(maps.in_atlas[:, k * size : (k + 1) * size].mean()), 6),
            }
            for k, faces in enumerate(tile_faces)
            if faces is not None
        ],
    }


# Overlapping samples past this fraction are said: an atlas of bake's own leaves a few (16 of
# 8.5M on the armadillo's 5,404-face level), uvs mirrored or stacked by hand leave many.
OVERLAP_NOTE_FRACTION = 0.001
# Maps whose texels hold object-space values: a face baked under another's texels gets that face's.
OBJECT_SPACE_MAPS = ("normal_os", "position", "bent_normal")


def _overlap_notes(overlapping: int, baked: int, low_name: str, images: dict[str, Any]) -> list[str]:
    """A note for uvs where faces lie over each other (mirrored halves, stacked islands):
    `overlapping` claims on texel samples past the first, of `baked` samples."""
    if not baked or overlapping <= OVERLAP_NOTE_FRACTION * baked:
        return []
    note = (
        f"{low_name}: overlapping or mirrored uvs: {overlapping:,} claims on texel samples by a face under "
        f"another (of {baked:,} samples baked); each texel is baked from the first face over it"
    )
    wrong = [name for name in OBJECT_SPACE_MAPS if name in images]
    if wrong:
        verb = "holds" if len(wrong) == 1 else "hold"
        note += f", so {', '.join(wrong)} {verb} that face's values on the faces under it"
        note += " (normal_ts suits mirrored halves)"
    return [note]


def _outside_notes(tile: NDArray[np.int64], tiles: int, low_name: str) -> list[str]:
    """A note for faces that get no map, lying outside the texture's tiles (`tile`:
    `_tile_of_faces`); with the `tiles` that would bake them, where their uvs lie in UDIM tiles
    further along."""
    outside = (tile < 0) | (tile >= tiles)
    if not outside.any():
        return []
    where = "the unit square" if tiles == 1 else f"UDIM tiles {FIRST_TILE} to {FIRST_TILE + tiles - 1}"
    note = f"{low_name}: {int(outside.sum()):,} faces lie outside {where} and get no map"
    if ((tile >= tiles) & (tile < MAX_TILES)).any():
        note += f"; their uvs reach UDIM tile {FIRST_TILE + int(tile.max())}: `tiles` {int(tile.max()) + 1} bakes them"
    return [note]


# What the manifest says of the files that are not maps.
LOW_OBJ = {"content": "low-poly positions, uvs and the smooth normals the maps were baked with"}
LOW_GLB = {
    "content": "the low-poly as glTF 2.0: POSITION, NORMAL, TEXCOORD_0 (u, 1 - v), TANGENT (the bake's "
    "MikkTSpace tangents, w = bitangent sign), one PBR material embedding the baked maps (normalTexture, "
    "and where baked baseColorTexture, metallicRoughnessTexture, occlusionTexture, emissiveTexture)"
}
LOW_GLB_TILES = {
    "content": LOW_GLB["content"].replace(
        "one PBR material", "a primitive per UDIM tile, u moved into [0, 1], each with a PBR material"
    )
}


def _write_output(stage: Path, output: Output) -> None:
    if output.format == "exr":
        write_exr(stage / output.name, output.pixels, channels=output.channels)
    elif output.format == "png8colour":
        write_png8_colour(stage / output.name, output.pixels)
    elif output.format == "png8":
        write_png8_linear(stage / output.name, output.pixels)
    else:
        write_png16(stage / output.name, output.pixels, scale=output.scale, offset=output.offset)


def _pad_and_write(
    stage: Path,
    maps: Maps,
    low: Mesh,
    tangents: CornerTangents | None,
    settings: BakeSettings,
    materials: tuple[Material, ...],
) -> dict[str, Any]:
    """Grow each map outward by the padding and write its files, maps in parallel, then the
    finished asset around them (bake.asset); returns the manifest's `outputs`, in the order
    low.obj, low.mtl, low.glb, each kind's files, orm.png, manifest.json.

    With UDIM tiles the maps lie side by side (`join_tiles`): each tile is padded apart, so no
    tile's padding reads another's charts; each kind encodes all tiles at once, so the tiles of
    a map share one encoding (the height map's range, say), and writes a file per tile
    (`tile_file`)."""
    pad, size, tiles = settings.padding_px, maps.size_px, settings.tiles
    columns = [slice(k * size, (k + 1) * size) for k in range(tiles)]
    rings = [padding_rings(np.ascontiguousarray(maps.covered[:, c]), pad) for c in columns]
    options = EncodeOptions(flip_green=settings.flip_green, normal_bits=settings.normal_bits, materials=materials)
    which: list[int | None] = [None] if tiles == 1 else list(range(tiles))

    def pad_and_encode(name: str) -> list[tuple[int | None, Output]]:
        kind = kind_of(name)
        image = maps.images[name]
        for c, ring in zip(columns, rings, strict=True):
            if tiles == 1:
                dilate(image, maps.covered, pad, renormalise=kind.unit, labels=kind.labels, rings=ring, in_place=True)
            else:
                part = np.ascontiguousarray(image[:, c])
                covered = np.ascontiguousarray(maps.covered[:, c])
                image[:, c] = dilate(
                    part, covered, pad, renormalise=kind.unit, labels=kind.labels, rings=ring, in_place=True
                )
        written = []
        for output in kind.encode(image, maps.covered, options):
            for k, c in zip(which, columns, strict=True):
                one = output
                if k is not None:
                    one = replace(output, name=tile_file(output.name, k), pixels=output.pixels[:, c])
                _write_output(stage, one)
                written.append((k, one))
        return written

    baked = tuple(maps.images)
    library = (MTL_NAME, "baked") if has_mtl(baked) else None
    # The tile each face is drawn with: its own, the outermost for faces beyond the tiles.
    face_tile = None if tiles == 1 else _centre_tile(low, tiles)
    tile_of = None if face_tile is None else (mtl_names(tiles), face_tile)
    with ThreadPoolExecutor(max(1, settings.threads)) as pool:
        jobs = [pool.submit(pad_and_encode, name) for name in maps.images]
        header = "bake low-poly: v, vt, vn in baked face order"
        if tiles > 1:
            header += f"; uvs in UDIM tiles {FIRST_TILE} to {FIRST_TILE + tiles - 1}, a material per tile"
        obj = pool.submit(write_obj, stage / "low.obj", low, header=header, material=library, face_material=tile_of)
        written = [pair for job in jobs for pair in job.result()]
        obj.result()
    files: dict[str, Any] = {"low.obj": LOW_OBJ}
    if library is not None:
        files[MTL_NAME] = write_mtl(stage, baked, tiles, flip_green=settings.flip_green)
    # The images are padded now.
    orm = [
        (k, write_orm(stage, {n: i[:, c] for n, i in maps.images.items()}, k))
        for k, c in zip(which, columns, strict=True)
    ]
    if maps.normal_ts is not None and tangents is not None:
        has_alpha = any(o.name == tile_file("base_color.png", k) and o.record["channels"] == "RGBA" for k, o in written)
        mode, cutoff = alpha_mode(materials, has_alpha)
        _write_glb(stage, low, tangents, maps, settings, face_tile, columns, mode, cutoff, double_sided(materials))
        files["low.glb"] = LOW_GLB if tiles == 1 else LOW_GLB_TILES
    for k, one in written:
        files[one.name] = one.record if k is None else {**one.record, "udim": FIRST_TILE + k}
    for k, record in orm:
        if record is not None:
            files[tile_file("orm.png", k)] = record if k is None else {**record, "udim": FIRST_TILE + k}
    files["manifest.json"] = {"content": "this file"}
    return files


def _write_glb(
    stage: Path,
    low: Mesh,
    tangents: CornerTangents,
    maps: Maps,
    settings: BakeSettings,
    face_tile: NDArray[np.int64] | None,
    columns: list[slice],
    mode: str,
    cutoff: float,
    both: bool,
) -> None:
    """low.glb, embedding the files written: with UDIM tiles (glTF has none), a primitive and
    material per tile, drawing the faces `face_tile` puts in it. `mode` and `cutoff`: its
    alphaMode and alphaCutoff; `both`: doubleSided."""
    which: list[int | None] = [None] if face_tile is None else list(range(len(columns)))
    from bake.io.gltf import write_glb, write_tiled_glb

    # The glTF embeds the normal map as written, so it follows the PNG; glTF's normal maps are
    # +Y, so with flip_green it embeds the map as baked instead of the DirectX file.
    textures = []
    for k, c in zip(which, columns, strict=True):
        png = stage / tile_file("normal_ts.png", k)
        if settings.flip_green:
            png = stage / tile_file(".normal_ts_gl.png", k)
            assert maps.normal_ts is not None
            image = maps.normal_ts[:, c]
            if settings.normal_bits == 8:
                from bake.maps.normal_ts import quantise_8bit

                write_png8_linear(png, quantise_8bit(image))
            else:
                write_png16(png, image, scale=0.5, offset=0.5)
        textures.append(glb_textures(stage, png, k))
        if settings.flip_green:
            png.unlink()
    if face_tile is None:
        write_glb(
            stage / "low.glb", low, tangents, textures[0], alpha_mode=mode, alpha_cutoff=cutoff, double_sided=both
        )
    else:
        parts = [(np.flatnonzero(face_tile == k), t) for k, t in enumerate(textures)]
        write_tiled_glb(
            stage / "low.glb", low, tangents, parts, alpha_mode=mode, alpha_cutoff=cutoff, double_sided=both
        )
