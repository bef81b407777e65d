"""BakeSettings and the stages in order: load, simplify, unwrap, sample, trace, pad, write.

`run` bakes a dense mesh onto its own simplification; `bake_onto` bakes onto an
artist's low-poly. Both write into a staging folder beside `out` and move the
finished files into place only when every stage has succeeded, so a failed run
leaves no partial output.
"""

import json
import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from bake.errors import BakeError, MeshError, TearError
from bake.io import load_mesh, sha256, staging, write_exr, write_obj, write_png16, write_text
from bake.manifest import MANIFEST_SCHEMA, TANGENT_CONVENTION, manifest_text, versions
from bake.maps import (
    MAP_NAMES,
    Deviation,
    Maps,
    bake_maps,
    dilate,
    kind_of,
    low_poly_tangents,
    measure_deviation,
    padding_rings,
)
from bake.maps.kind import EncodeOptions, Output
from bake.mesh import Cleaning, Mesh, Topology, clean, topology, with_smooth_normals
from bake.parallel import default_threads
from bake.raycast import build_scene
from bake.simplify import fit_to_surface, simplify, target_face_count
from bake.tangents import CornerTangents
from bake.texels import samples_per_side, texel_samples
from bake.unwrap import Unwrapped, check_uvs, unwrap

__all__ = ["BakeSettings", "BakeResult", "run", "bake_onto", "simplify_file", "unwrap_file", "render_file"]

Progress = Callable[[str, int, int], None]

DEFAULT_FACES = 5_000


@dataclass(frozen=True, slots=True)
class BakeSettings:
    faces: int | None = None  # target face count of the simplification
    ratio: float | None = None  # or a fraction of the dense face count
    size_px: int = 2048
    samples: int = 4  # per texel, a square number
    maps: tuple[str, ...] = MAP_NAMES
    padding_px: int = 8
    max_front: float | None = None  # None: derived from the measured deviation
    max_back: float | None = None
    flip_green: bool = False  # DirectX-style tangent-space maps (-Y)
    unwrap: bool = False  # bake_onto: make a new atlas even if the low-poly has uvs
    max_miss_fraction: float = 0.05
    fit: bool = True  # run: fit the simplified vertices to the dense surface (bake.simplify)
    allow_tears: bool = False  # run: keep a low-poly with more bodies or boundary edges than the dense mesh
    threads: int = field(default_factory=default_threads)

    def check(self) -> None:
        if self.faces is not None and self.ratio is not None:
            raise ValueError("give `faces` or `ratio`, not both")
        if not 16 <= self.size_px <= 16384:
            raise ValueError(f"`size_px`: expected 16 to 16384 px, found {self.size_px}")
        samples_per_side(self.samples)
        if not 0 <= self.padding_px <= 256:
            raise ValueError(f"`padding_px`: expected 0 to 256 px, found {self.padding_px}")
        unknown = [m for m in self.maps if m not in MAP_NAMES]
        if unknown or not self.maps:
            raise ValueError(
                f"`maps`: expected a comma-separated subset of {','.join(MAP_NAMES)}, found {','.join(self.maps)}"
            )
        for name, value in (("`max_front`", self.max_front), ("`max_back`", self.max_back)):
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected a distance >= 0, found {value}")


@dataclass(frozen=True, slots=True)
class BakeResult:
    out: Path
    manifest: dict[str, Any]
    maps: Maps  # padded as written; normal_ts +Y (OpenGL) even with flip_green
    low: Mesh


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


def _input_record(path: Path, mesh: Mesh, cleaning: Cleaning) -> dict[str, Any]:
    return {
        "path": str(path),
        "sha256": sha256(path),
        "faces": mesh.face_count + cleaning.degenerate_faces + cleaning.duplicate_faces,
        "vertices": mesh.vertex_count + cleaning.unreferenced_vertices,
        "dropped": asdict(cleaning),
        "has_uvs": mesh.uvs is not None,
        "has_normals": mesh.normals is not None,
        "topology": asdict(topology(mesh)),
        # Renders of the dense mesh and of the low-poly frame the same box, so cameras match.
        "bounds": [mesh.positions.min(axis=0).tolist(), mesh.positions.max(axis=0).tolist()],
    }


def _load_clean(path: Path) -> tuple[Mesh, Cleaning]:
    mesh, cleaning = clean(load_mesh(path))
    if mesh.face_count == 0:
        raise MeshError(f"{path}: every face is degenerate or a duplicate")
    return mesh, cleaning


def _target(dense: Mesh, faces: int | None, ratio: float | None) -> int:
    if faces is None and ratio is None:
        return min(DEFAULT_FACES, dense.face_count)
    return target_face_count(dense.face_count, faces=faces, ratio=ratio)


def _tears(dense: Topology, low: Topology) -> bool:
    return low.bodies > dense.bodies or low.boundary_edges > dense.boundary_edges


def _check_tears(dense_path: Path, dense: Topology, low: Mesh, *, allow: bool) -> Topology:
    """The low-poly's topology; `TearError` where it has more bodies or boundary edges than the
    dense mesh (welded by position), unless `allow`."""
    shape = topology(low)
    if _tears(dense, shape) and not allow:
        raise TearError(
            f"{dense_path}: the simplified mesh tore: bodies {shape.bodies:,}, boundary edges "
            f"{shape.boundary_edges:,}, where the dense mesh has bodies {dense.bodies:,}, boundary edges "
            f"{dense.boundary_edges:,} (`allow_tears` keeps it)"
        )
    return shape


def _target_notes(dense_path: Path, dense: Mesh, low: Mesh, target: int, shape: Topology) -> list[str]:
    """What a user should hear about the face count: a target the mesh does not exceed, or one
    missed by more than 1 %."""
    if target >= dense.face_count:
        return [f"{dense_path} has {dense.face_count:,} faces, no more than the {target:,} asked: kept whole"]
    if abs(low.face_count - target) <= max(1, 0.01 * target):
        return []
    why = f": the fewest that keep its {shape.bodies:,} separate parts" if low.face_count > target else ""
    return [f"{low.face_count:,} faces for the {target:,} asked{why}"]


def _gutter_notes(unwrapped: Unwrapped, settings: BakeSettings) -> list[str]:
    if unwrapped.gutter_px >= settings.padding_px:
        return []
    return [
        f"{unwrapped.charts:,} charts leave room for a {unwrapped.gutter_px:.1f} px gutter at {settings.size_px} px, "
        f"not the {settings.padding_px} px asked"
    ]


def run(
    dense_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    settings: BakeSettings,
    progress: Progress | None = None,
) -> BakeResult:
    """Load, simplify, unwrap and bake `dense_path` into `out`."""
    settings.check()
    clock = _Clock(progress)
    dense_path = Path(dense_path)
    with clock.stage("load"):
        dense, cleaning = _load_clean(dense_path)
    target = _target(dense, settings.faces, settings.ratio)
    with clock.stage("simplify"):
        simplified = simplify(dense, target_faces=target, fit=False)
    low, fit = simplified.mesh, None
    if settings.fit and target < dense.face_count:
        with clock.stage("fit"):
            low, fit = fit_to_surface(low, dense, threads=settings.threads)
    inputs = {"dense": _input_record(dense_path, dense, cleaning)}
    dense_shape = Topology(**inputs["dense"]["topology"])
    shape = _check_tears(dense_path, dense_shape, low, allow=settings.allow_tears)
    with clock.stage("unwrap"):
        unwrapped = unwrap(
            low, size_px=settings.size_px, padding_px=settings.padding_px, name=f"{dense_path} (simplified)"
        )
    low_info = {
        "source": "simplified and unwrapped",
        "target_faces": target,
        "notes": _target_notes(dense_path, dense, low, target, shape) + _gutter_notes(unwrapped, settings),
        "dropped_after_simplify": asdict(simplified.cleaning),
        "fit": None if fit is None else asdict(fit),
        "topology": asdict(shape),
        "tears": _tears(dense_shape, shape),
        "charts": unwrapped.charts,
        "atlas_px": list(unwrapped.atlas_px),
        "gutter_px": round(unwrapped.gutter_px, 3),
    }
    return _bake_and_write("run", dense, unwrapped.mesh, out, settings, clock, inputs, low_info)


def bake_onto(
    dense_path: str | os.PathLike[str],
    low_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    settings: BakeSettings,
    progress: Progress | None = None,
) -> BakeResult:
    """Bake `dense_path` onto the artist's low-poly `low_path` (its own uvs, or a new atlas)."""
    settings.check()
    clock = _Clock(progress)
    dense_path, low_path = Path(dense_path), Path(low_path)
    with clock.stage("load"):
        dense, dense_cleaning = _load_clean(dense_path)
        low, low_cleaning = _load_clean(low_path)
    inputs = {
        "dense": _input_record(dense_path, dense, dense_cleaning),
        "low": _input_record(low_path, low, low_cleaning),
    }
    if settings.unwrap:
        with clock.stage("unwrap"):
            unwrapped = unwrap(
                Mesh(low.positions, low.faces, normals=low.normals),
                size_px=settings.size_px,
                padding_px=settings.padding_px,
            )
        low = unwrapped.mesh
        low_info: dict[str, Any] = {
            "source": f"{low_path}, unwrapped",
            "charts": unwrapped.charts,
            "atlas_px": list(unwrapped.atlas_px),
            "gutter_px": round(unwrapped.gutter_px, 3),
            "notes": _gutter_notes(unwrapped, settings),
        }
    else:
        low = check_uvs(low, str(low_path))
        low_info = {"source": f"{low_path}, its own uvs"}
    return _bake_and_write("maps", dense, low, out, settings, clock, inputs, low_info, low_name=str(low_path))


def _bake_and_write(
    command: str,
    dense: Mesh,
    low: Mesh,
    out: str | os.PathLike[str],
    settings: BakeSettings,
    clock: _Clock,
    inputs: dict[str, Any],
    low_info: dict[str, Any],
    low_name: str = "low-poly",
) -> BakeResult:
    out = Path(out)
    low = with_smooth_normals(low)
    # One set of frames serves the bake and low.glb, so the two can never differ.
    tangents = low_poly_tangents(low) if "normal_ts" in settings.maps else None
    with clock.stage("texels"):
        samples = texel_samples(low, size_px=settings.size_px, samples=settings.samples)
    if len(samples.face) == 0:
        raise BakeError(f"{low_name}: no texel centre lies inside any UV face at {settings.size_px} px")
    with clock.stage("scene"):
        scene = build_scene(with_smooth_normals(dense))
    deviation: Deviation | None = None
    front, back = settings.max_front, settings.max_back
    if front is None or back is None:
        with clock.stage("deviation"):
            deviation = measure_deviation(scene, low, samples, threads=settings.threads)
        front = deviation.max_distance if front is None else front
        back = deviation.max_distance if back is None else back
    start = time.perf_counter()
    with clock.stage("rays"):
        maps = bake_maps(
            scene,
            low,
            samples,
            max_front=front,
            max_back=back,
            maps=settings.maps,
            tangents=tangents,
            max_miss_fraction=settings.max_miss_fraction,
            retry_distance=None if deviation is None else deviation.retry_distance,
            threads=settings.threads,
            progress=clock.progress,
            name=low_name,
        )
    ray_seconds = time.perf_counter() - start
    overlapping = samples.overlapping
    # The samples and the Embree scene are done with: their memory serves the write stage.
    del samples, scene
    # Figures the kinds add to the manifest (the height map's range), from the unpadded maps.
    summaries: dict[str, Any] = {}
    for name, image in maps.images.items():
        summaries.update(kind_of(name).summary(image, maps.covered))
    manifest: dict[str, Any] = {
        "schema": MANIFEST_SCHEMA,
        "command": command,
        "inputs": inputs,
        "settings": _settings_record(settings),
        "low_poly": {
            **low_info,
            "faces": low.face_count,
            "vertices": low.vertex_count,
            "atlas_coverage": round(float(maps.in_atlas.mean()), 6),
            "overlapping_samples": overlapping,
            # Texels exist only inside [0, 1]^2: a face outside it gets no map.
            "faces_outside_unit_square": int(_outside_unit_square(low)),
        },
        "rays": {
            "max_front": front,
            "max_back": back,
            "derived_from": None if deviation is None else asdict(deviation),
            "samples": maps.samples,
            "retried": maps.retried_samples,
            "missed": maps.missed_samples,
            "miss_fraction": round(maps.miss_fraction, 8),
            "rays_per_second": round(2 * maps.samples / max(ray_seconds, 1e-9)),
        },
        "height_range": summaries.get("height_range"),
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
            manifest["outputs"] = _pad_and_write(stage, maps, low, tangents, settings)
        manifest["seconds"] = dict(clock.seconds)
        write_text(stage / "manifest.json", manifest_text(manifest))
    return BakeResult(out=out, manifest=manifest, maps=maps, low=low)


def _outside_unit_square(low: Mesh) -> int:
    assert low.uvs is not None
    uv = low.uvs[low.faces]
    return int(((uv < 0.0) | (uv > 1.0)).any(axis=(1, 2)).sum())


def _settings_record(settings: BakeSettings) -> dict[str, Any]:
    record = asdict(settings)
    record["maps"] = list(settings.maps)
    record.pop("threads")  # does not change the output
    return record


# What the manifest says of the files that are not maps.
LOW_OBJ = {"content": "low-poly positions, uvs and the smooth normals the maps were baked with"}
LOW_GLB = {
    "content": "the low-poly as glTF 2.0: POSITION, NORMAL, TEXCOORD_0 (u, 1 - v), TANGENT (the bake's "
    "MikkTSpace tangents, w = bitangent sign), the normal map embedded as its normalTexture"
}


def _write_output(stage: Path, output: Output) -> None:
    if output.format == "exr":
        write_exr(stage / output.name, output.pixels, channels=output.channels)
    else:
        write_png16(stage / output.name, output.pixels, scale=output.scale, offset=output.offset)


def _pad_and_write(
    stage: Path, maps: Maps, low: Mesh, tangents: CornerTangents | None, settings: BakeSettings
) -> dict[str, Any]:
    """Grow each map outward by the padding and write its files, maps in parallel; returns the
    manifest's `outputs`, in the order low.obj, low.glb, each kind's files, manifest.json."""
    pad = settings.padding_px
    rings = padding_rings(maps.covered, pad)
    options = EncodeOptions(flip_green=settings.flip_green)

    def pad_and_encode(name: str) -> list[Output]:
        kind = kind_of(name)
        image = dilate(maps.images[name], maps.covered, pad, renormalise=kind.unit, rings=rings, in_place=True)
        written = kind.encode(image, maps.covered, options)
        for output in written:
            _write_output(stage, output)
        return written

    with ThreadPoolExecutor(max(1, settings.threads)) as pool:
        jobs = [pool.submit(pad_and_encode, name) for name in maps.images]
        obj = pool.submit(write_obj, stage / "low.obj", low, header="bake low-poly: v, vt, vn in baked face order")
        written = [output for job in jobs for output in job.result()]
        obj.result()
    files: dict[str, Any] = {"low.obj": LOW_OBJ}
    if maps.normal_ts is not None and tangents is not None:
        # The glTF embeds the normal map as written, so it follows the PNG; glTF's normal maps
        # are +Y, so with flip_green it embeds the map as baked instead of the DirectX file.
        from bake.io.gltf import write_glb

        png = stage / "normal_ts.png"
        if settings.flip_green:
            png = stage / ".normal_ts_gl.png"
            write_png16(png, maps.normal_ts, scale=0.5, offset=0.5)
        write_glb(stage / "low.glb", low, tangents, png.read_bytes())
        if settings.flip_green:
            png.unlink()
        files["low.glb"] = LOW_GLB
    files.update({output.name: output.record for output in written})
    files["manifest.json"] = {"content": "this file"}
    return files


def simplify_file(
    dense_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    faces: int | None = None,
    ratio: float | None = None,
    fit: bool = True,
    allow_tears: bool = False,
) -> dict[str, Any]:
    """`bake simplify`: write the cleaned (and fitted) simplification of `dense_path` as OBJ."""
    dense_path = Path(dense_path)
    dense, _ = _load_clean(dense_path)
    target = _target(dense, faces, ratio)
    result = simplify(dense, target_faces=target, fit=fit)
    shape = _check_tears(dense_path, topology(dense), result.mesh, allow=allow_tears)
    low = with_smooth_normals(result.mesh)
    write_obj(out, low, header=f"bake simplify: {dense.face_count} -> {low.face_count} faces")
    info: dict[str, Any] = {
        "faces_in": dense.face_count,
        "faces_out": low.face_count,
        "topology": asdict(shape),
        "notes": _target_notes(dense_path, dense, low, target, shape),
    }
    if result.fit is not None:
        info["fit"] = asdict(result.fit)
    return info


def unwrap_file(
    low_path: str | os.PathLike[str], out: str | os.PathLike[str], *, size_px: int = 2048, padding_px: int = 8
) -> dict[str, Any]:
    """`bake unwrap`: write `low_path` with a new xatlas atlas as OBJ."""
    low, _ = _load_clean(Path(low_path))
    result = unwrap(replace(low, uvs=None), size_px=size_px, padding_px=padding_px)
    write_obj(out, result.mesh, header=f"bake unwrap: {result.charts} charts for {size_px} px")
    return {"faces": result.mesh.face_count, "charts": result.charts}


def render_file(
    mesh_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    maps: str | os.PathLike[str] | None = None,
    technique: str = "vertex",
    view: tuple[float, float] = (30.0, 25.0),
    light: tuple[float, float] | None = None,
    size_px: int = 1024,
    samples: int = 1,
    shadows: bool = False,
    grid: bool = False,
) -> dict[str, float]:
    """`bake render`: one image, or with `grid` one sheet of every technique; returns figures.

    MESH may be a bake folder (its low-poly and maps) or a mesh file. The camera frames the
    bake's dense box when there is a bake, so dense and low-poly renders line up pixel for pixel.
    `light` (azimuth, elevation) defaults to the view's own light (`bake.render.light_for_view`).
    """
    from bake.io import write_png8_srgb
    from bake.render import (
        TECHNIQUES,
        frame,
        light_for_view,
        light_from,
        load_relief_maps,
        render,
        render_relief,
        with_low,
    )

    mesh_path = Path(mesh_path)
    folder = Path(maps) if maps is not None else (mesh_path if mesh_path.is_dir() else None)
    relief = load_relief_maps(folder) if folder is not None else None
    lights = [light_from(*(light_for_view(*view) if light is None else light))]
    if grid:
        if relief is None or folder is None:
            raise BakeError(f"{mesh_path}: `grid` needs a bake folder (`mesh_path` or `maps`)")
        camera = frame(*relief.bounds, azimuth_deg=view[0], elevation_deg=view[1], size_px=size_px)
        manifest = json.loads((folder / "manifest.json").read_text())
        dense = load_mesh(manifest["inputs"]["dense"]["path"])
        reference = render(dense, camera, lights, samples=samples, shadows=shadows)
        panels = []
        for name in TECHNIQUES:
            r = render_relief(relief, name, camera, lights, samples=samples, shadows=shadows)
            panels.append((name, r.rgb, r.mask))
        from bake.sheet import write_sheet

        title = (
            f"{Path(manifest['inputs']['dense']['path']).name}: {manifest['inputs']['dense']['faces']:,} faces -> "
            f"{manifest['low_poly']['faces']:,} faces, rendered at {size_px} px"
        )
        return write_sheet(out, reference.rgb, reference.mask, panels, title=title)
    if technique == "vertex" and not mesh_path.is_dir():
        mesh = load_mesh(mesh_path)
        lo, hi = relief.bounds if relief is not None else (mesh.positions.min(axis=0), mesh.positions.max(axis=0))
        camera = frame(lo, hi, azimuth_deg=view[0], elevation_deg=view[1], size_px=size_px)
        image = render(mesh, camera, lights, samples=samples, shadows=shadows)
    else:
        if relief is None:
            raise BakeError(f"{mesh_path}: `technique` {technique} needs a bake folder (`maps`)")
        if not mesh_path.is_dir() and folder is not None and mesh_path.resolve() != (folder / "low.obj").resolve():
            relief = with_low(relief, with_smooth_normals(check_uvs(load_mesh(mesh_path), str(mesh_path))))
        camera = frame(*relief.bounds, azimuth_deg=view[0], elevation_deg=view[1], size_px=size_px)
        image = render_relief(relief, technique, camera, lights, samples=samples, shadows=shadows)
    write_png8_srgb(out, image.rgb)
    return {"coverage": float(image.mask.mean())}
