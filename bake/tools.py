"""The single-stage commands on files: `bake simplify`, `bake unwrap`, `bake render`.

Each reads its input, runs one stage (or draws a bake) and writes one file; `bake run` and
`bake maps` (bake.pipeline) run the stages together.
"""

import json
import os
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from bake.errors import BakeError, MissingMapError
from bake.io import check_file_output, load_clean, load_mesh, write_obj
from bake.mesh import bounds, topology, with_smooth_normals
from bake.settings import target_faces
from bake.simplify import check_tears, simplify, target_notes
from bake.unwrap import check_uvs, unwrap

__all__ = ["simplify_file", "unwrap_file", "render_file", "dense_input_path"]


def dense_input_path(manifest: dict[str, Any]) -> Path:
    """The dense mesh a bake folder was baked from, by its absolute path (a manifest written
    before that field has only the path as given, relative to where the bake ran)."""
    record = manifest["inputs"]["dense"]
    return Path(record.get("absolute_path", record["path"]))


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
    dense_path, out = Path(dense_path), check_file_output(out, (".obj",))
    dense, cleaning = load_clean(dense_path)
    target = target_faces(dense.face_count, faces, ratio)
    result = simplify(dense, target_faces=target, fit=fit)
    shape = check_tears(dense_path, topology(dense), result.mesh, allow=allow_tears)
    low = with_smooth_normals(result.mesh)
    write_obj(out, low, header=f"bake simplify: {dense.face_count} -> {low.face_count} faces")
    info: dict[str, Any] = {
        "faces_in": dense.face_count,
        "faces_out": low.face_count,
        "topology": asdict(shape),
        "notes": list(cleaning.notes)
        + target_notes(dense_path, dense, low, target, shape, asked=faces is not None or ratio is not None),
    }
    if result.fit is not None:
        info["fit"] = asdict(result.fit)
    return info


def unwrap_file(
    low_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    size_px: int = 2048,
    padding_px: int = 8,
    tiles: int = 1,
) -> dict[str, Any]:
    """`bake unwrap`: write `low_path` with a new xatlas atlas as OBJ (in `tiles` UDIM tiles)."""
    out = check_file_output(out, (".obj",))
    low, _ = load_clean(Path(low_path))
    result = unwrap(replace(low, uvs=None), size_px=size_px, padding_px=padding_px, name=str(low_path), tiles=tiles)
    across = f" in {tiles} UDIM tiles" if tiles > 1 else ""
    write_obj(out, result.mesh, header=f"bake unwrap: {result.charts} charts for {size_px} px{across}")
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
    up: str = "y",
) -> dict[str, float]:
    """`bake render`: one image, or with `grid` one sheet of every technique; returns figures.

    MESH may be a bake folder (its low-poly and maps) or a mesh file. The camera frames the
    bake's dense box when there is a bake, so dense and low-poly renders line up pixel for pixel.
    `light` (azimuth, elevation) defaults to the view's own light (`bake.render.light_for_view`);
    both are angles about the mesh's `up` axis ("y", glTF's and most scans', or "z").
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

    out = check_file_output(out, (".png",))  # before any work
    mesh_path = Path(mesh_path)
    folder = Path(maps) if maps is not None else (mesh_path if mesh_path.is_dir() else None)
    relief = load_relief_maps(folder) if folder is not None else None
    lights = [light_from(*(light_for_view(*view) if light is None else light), up=up)]
    if grid:
        if relief is None or folder is None:
            raise BakeError(f"{mesh_path}: `grid` needs a bake folder (`mesh_path` or `maps`)")
        camera = frame(*relief.bounds, azimuth_deg=view[0], elevation_deg=view[1], size_px=size_px, up=up)
        manifest = json.loads((folder / "manifest.json").read_text())
        dense = load_mesh(dense_input_path(manifest))
        reference = render(dense, camera, lights, samples=samples, shadows=shadows)
        panels = []
        missing: dict[str, list[str]] = {}  # technique -> why not drawn
        for name in TECHNIQUES:
            try:
                r = render_relief(relief, name, camera, lights, samples=samples, shadows=shadows)
            except MissingMapError as exc:  # the sheet shows what the bake can draw
                missing.setdefault(exc.map_name, []).append(name)
                continue
            panels.append((name, r.rgb, r.mask))
        from bake.sheet import write_sheet

        title = (
            f"{Path(manifest['inputs']['dense']['path']).name}: {manifest['inputs']['dense']['faces']:,} faces -> "
            f"{manifest['low_poly']['faces']:,} faces, rendered at {size_px} px"
        )
        if missing:
            title += "\nnot drawn: " + "; ".join(f"{', '.join(t)} (no {m} map)" for m, t in missing.items())
        own = any("normal" in m.textures for m in dense.materials)
        label = "dense (its normal maps)" if own else "dense (vertex normals)"
        return write_sheet(out, reference.rgb, reference.mask, panels, title=title, reference_label=label)
    if technique == "vertex" and not mesh_path.is_dir():
        mesh = load_mesh(mesh_path)
        lo, hi = relief.bounds if relief is not None else bounds(mesh.positions)
        camera = frame(lo, hi, azimuth_deg=view[0], elevation_deg=view[1], size_px=size_px, up=up)
        image = render(mesh, camera, lights, samples=samples, shadows=shadows)
    else:
        if relief is None:
            raise BakeError(f"{mesh_path}: `technique` {technique} needs a bake folder (`maps`)")
        if not mesh_path.is_dir() and folder is not None and mesh_path.resolve() != (folder / "low.obj").resolve():
            low = load_mesh(mesh_path)
            if low.uvs is None:
                raise BakeError(
                    f"{mesh_path}: the mesh has no texture coordinates: render the bake's own low-poly "
                    f"(its folder, or {folder / 'low.obj'})"
                )
            relief = with_low(relief, with_smooth_normals(check_uvs(low, str(mesh_path))))
        camera = frame(*relief.bounds, azimuth_deg=view[0], elevation_deg=view[1], size_px=size_px, up=up)
        try:
            image = render_relief(relief, technique, camera, lights, samples=samples, shadows=shadows)
        except MissingMapError as exc:
            raise MissingMapError(f"{folder}: `technique` {technique}: {exc}", exc.map_name) from None
    write_png8_srgb(out, image.rgb)
    return {"coverage": float(image.mask.mean())}
