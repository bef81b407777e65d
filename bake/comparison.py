"""Comparison across simplification levels, as in Cohen, Olano and Manocha (1998).

Input: a dense mesh and the face counts of the levels. Output, in one folder: each level's bake
(`level-<faces>/`, a full `bake run` folder), renders of the dense mesh and of every level with
each technique from the same views, FLIP heat maps, plots of error against triangle count,
`report.json` (every figure, with a schema version) and `index.html` (one self-contained page).

Per level: mean and p99 FLIP and PSNR of each technique against the dense render over the
mesh's pixels; the angle between the low-poly's own normal and the baked dense normal at each
texel (what the map restores); two-sided geometric deviation from surface samples and exact
point-to-surface distances (Hausdorff and RMS, object units and fraction of the dense diagonal); bytes of the vertex and
index buffers as a GPU holds them and of the maps; bake seconds per stage.
"""

import base64
import html
import json
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake.appearance import keeping_textures
from bake.errors import BakeError
from bake.io import atomic_path, check_output, load_mesh, staging, write_png8_display, write_png8_srgb, write_text
from bake.mesh import bounds, topology, with_smooth_normals
from bake.metrics import deviation, flip_map, gpu_bytes, image_error
from bake.pipeline import run
from bake.render import frame, light_for_view, light_from, load_relief_maps, render, render_relief, views_around
from bake.settings import BakeSettings
from bake.simplify import target_face_count

__all__ = ["REPORT_SCHEMA", "CompareSettings", "compare_levels", "embedded_image"]

REPORT_SCHEMA = 1
REPORT_MARKER = "report.json"  # the file that makes a folder a comparison report, replaced as a whole


@dataclass(frozen=True, slots=True)
class CompareSettings:
    faces: tuple[int, ...] = (50_000, 10_000, 2_000, 500)
    ratios: tuple[float, ...] | None = None  # instead of `faces`: fractions of the dense face count
    size_px: int = 2048  # map size of every level
    render_px: int = 384
    views: int = 3
    techniques: tuple[str, ...] = ("vertex", "normal_ts")
    samples: int = 1  # per texel, for the bakes
    seed: int = 0
    fit: bool = True  # fit each level's vertices to the dense surface (bake.simplify)
    up: str = "y"  # the mesh's up axis, which the views circle ("y" or "z")


def _dense_attribute_bytes(dense: Any) -> int:
    """The bytes a vertex of the dense mesh takes on the GPU, drawn as it is (float attributes)."""
    normal_mapped = any("normal" in m.textures for m in dense.materials)
    return 24 + 8 * (dense.uvs is not None) + 16 * normal_mapped + 4 * (dense.colors is not None)


def _heat(error: NDArray[np.float32]) -> NDArray[np.float32]:
    """FLIP error in [0, 1] as magma's sRGB display colours."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import colormaps

    return np.asarray(colormaps["magma"](np.clip(error, 0, 1))[..., :3], dtype=np.float32)


def compare_levels(
    dense_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    settings: CompareSettings,
    report_level: Callable[[dict[str, Any], int, int], None] | None = None,
) -> dict[str, Any]:
    """Bake, render and measure every level; write the report folder; return report.json's content.

    `report_level(level, done, total)` is called as each level is measured (progress)."""
    dense_path, out = Path(dense_path), check_output(out, REPORT_MARKER)
    dense = with_smooth_normals(load_mesh(dense_path))
    lo, hi = bounds(dense.positions)
    views = views_around(settings.views)
    report: dict[str, Any] = {
        "schema": REPORT_SCHEMA,
        "dense": {
            "path": str(dense_path),
            "faces": dense.face_count,
            "vertices": dense.vertex_count,
            # POSITION and NORMAL, with TEXCOORD_0 where it has uvs, TANGENT where its materials
            # have normal maps, and COLOR_0 (8-bit RGBA) where it has vertex colours.
            "gpu_bytes": gpu_bytes(
                dense.vertex_count, dense.face_count, attributes_bytes=_dense_attribute_bytes(dense)
            ),
            "topology": asdict(topology(dense)),
        },
        "settings": {**{k: getattr(settings, k) for k in CompareSettings.__slots__}, "views": views},
        "levels": [],
    }
    with keeping_textures(), staging(out, REPORT_MARKER) as stage:
        cameras = [
            frame(lo, hi, azimuth_deg=az, elevation_deg=el, size_px=settings.render_px, up=settings.up)
            for az, el in views
        ]
        lights = [[light_from(*light_for_view(az, el), up=settings.up)] for az, el in views]
        references = []
        for v, (camera, light) in enumerate(zip(cameras, lights, strict=True)):
            ref = render(dense, camera, light)
            references.append(ref)
            write_png8_srgb(stage / f"dense-view{v}.png", ref.rgb)
        levels = settings.faces
        if settings.ratios is not None:
            levels = tuple(target_face_count(dense.face_count, ratio=r) for r in settings.ratios)
        # Each count once, as given (300,300 baked level-300 twice and reported it twice).
        for faces in dict.fromkeys(levels):
            level: dict[str, Any] = {"target_faces": faces}
            folder = f"level-{faces}"
            try:
                result = run(
                    dense_path,
                    stage / folder,
                    BakeSettings(
                        faces=faces,
                        size_px=settings.size_px,
                        samples=settings.samples,
                        max_miss_fraction=0.5,
                        fit=settings.fit,
                        # A torn level is measured and flagged in the report, not refused.
                        allow_tears=True,
                    ),
                )
            except BakeError as exc:
                level.update(status="failed", reason=str(exc))
                report["levels"].append(level)
                if report_level is not None:
                    report_level(level, len(report["levels"]), len(levels))
                continue
            manifest = result.manifest
            maps = load_relief_maps(stage / folder)
            low = maps.low
            level.update(
                status="ok",
                folder=folder,
                faces=low.face_count,
                vertices=low.vertex_count,
                gpu_bytes=gpu_bytes(low.vertex_count, low.face_count, attributes_bytes=48),
                map_file_bytes={p.name: p.stat().st_size for p in sorted((stage / folder).glob("*.png"))}
                | {p.name: p.stat().st_size for p in sorted((stage / folder).glob("*.exr"))},
                # Each map baked as one RGBA8 texture (the setting may be "default": the list is the bake's).
                map_gpu_bytes_rgba8=settings.size_px**2 * 4 * len(manifest["maps"]["baked"]),
                bake_seconds=manifest["seconds"],
                rays=manifest["rays"],
                topology=manifest["low_poly"]["topology"],
                tears=manifest["low_poly"]["tears"],
                notes=manifest["low_poly"]["notes"],
            )
            level["texture_normal_error_deg"] = _texture_normal_error(maps, result)
            level["deviation"] = deviation(dense, low, seed=settings.seed)
            errors: dict[str, list[dict[str, float]]] = {t: [] for t in settings.techniques}
            for v, (camera, light, ref) in enumerate(zip(cameras, lights, references, strict=True)):
                for technique in settings.techniques:
                    r = render_relief(maps, technique, camera, light)
                    mask = ref.mask | r.mask
                    e = image_error(ref.rgb, r.rgb, mask)
                    # Identical images have infinite PSNR; JSON has no infinity: 100 dB stands for it.
                    psnr = min(e.psnr_db, 100.0)
                    errors[technique].append({"flip_mean": e.flip_mean, "flip_p99": e.flip_p99, "psnr_db": psnr})
                    write_png8_srgb(stage / f"{folder}-{technique}-view{v}.png", r.rgb)
                    heat = np.where(mask[..., None], _heat(flip_map(ref.rgb, r.rgb)), 0.0)
                    # magma's colours are display values already: written as they are, not encoded again
                    write_png8_display(stage / f"{folder}-{technique}-view{v}-flip.png", heat)
            level["images"] = {
                t: {k: float(np.mean([x[k] for x in errors[t]])) for k in ("flip_mean", "flip_p99", "psnr_db")}
                | {"per_view": errors[t]}
                for t in settings.techniques
            }
            report["levels"].append(level)
            if report_level is not None:
                report_level(level, len(report["levels"]), len(levels))
        _plot(stage / "error.png", report)
        text = json.dumps(report, indent=2, allow_nan=False) + "\n"
        write_text(stage / "report.json", text)
        write_text(stage / "index.html", _page(report, stage))
    return dict(json.loads(text))  # exactly what report.json holds


def _texture_normal_error(maps: Any, result: Any) -> dict[str, float]:
    """Angle between the low-poly's interpolated normal and the baked dense normal, per texel.

    This is what the normal map restores: zero where the low-poly already had the dense
    normal, large where detail was simplified away.
    """
    from bake.texels import texel_samples

    low = result.low
    samples = texel_samples(low, size_px=maps.normal_os.shape[0], samples=1)
    covered = result.maps.covered.reshape(-1)[samples.texel]
    w = samples.barycentric[covered, :, None]
    n_low = (low.normals[low.faces[samples.face[covered]]] * w).sum(axis=1)
    n_map = maps.normal_os.reshape(-1, 3)[samples.texel[covered]].astype(np.float64)
    cross = np.linalg.norm(np.cross(n_low, n_map), axis=1)
    angle = np.degrees(np.arctan2(cross, np.einsum("ij,ij->i", n_low, n_map)))
    return {"p50": float(np.percentile(angle, 50)), "p99": float(np.percentile(angle, 99)), "mean": float(angle.mean())}


def _plot(path: Path, report: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [lv for lv in report["levels"] if lv["status"] == "ok"]
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for technique in report["settings"]["techniques"]:
        xs = [lv["faces"] for lv in ok]
        ys = [lv["images"][technique]["flip_mean"] for lv in ok]
        ax.plot(xs, ys, marker="o", label=technique)
    ax.set_xscale("log")
    ax.set_xlabel("triangles")
    ax.set_ylabel("mean FLIP against the dense mesh")
    ax.set_title(f"{Path(report['dense']['path']).name}: {report['dense']['faces']:,} triangles")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", metadata={"Software": "bake", "Creation Time": None})
    plt.close(fig)


def embedded_image(folder: Path, name: str, alt: str) -> str:
    """An <img> holding the PNG `name` of `folder` as a data URI, so the page is one file."""
    data = base64.b64encode((folder / name).read_bytes()).decode("ascii")
    return f"<img data-file='{html.escape(name)}' alt='{html.escape(alt)}' src='data:image/png;base64,{data}'>"


def _page(report: dict[str, Any], folder: Path) -> str:
    """index.html: one self-contained page (images embedded), every column labelled, laid out
    to fit a laptop screen (no sideways scrolling at 1,400 px)."""
    e = html.escape
    views = range(len(report["settings"]["views"]))
    techniques = report["settings"]["techniques"]
    rows = []
    for lv in report["levels"]:
        if lv["status"] != "ok":
            rows.append(f"<tr><td>{lv['target_faces']:,}</td><td colspan='9'>failed: {e(lv['reason'])}</td></tr>")
            continue
        flips = "".join(f"<td>{lv['images'][t]['flip_mean']:.4f}</td>" for t in techniques)
        gpu = lv["gpu_bytes"]["vertex_buffer"] + lv["gpu_bytes"]["index_buffer"]
        maps = sum(lv["map_file_bytes"].values())
        rows.append(
            f"<tr><td>{lv['faces']:,}</td>{flips}<td>{lv['texture_normal_error_deg']['p50']:.2f}</td>"
            f"<td>{lv['deviation']['hausdorff']:.4g} ({100 * lv['deviation']['hausdorff_of_diagonal']:.2f}%)</td>"
            f"<td>{lv['deviation']['rms']:.4g} ({100 * lv['deviation']['rms_of_diagonal']:.3f}%)</td>"
            f"<td>{gpu / 1e6:.2f}</td><td>{maps / 1e6:.2f}</td>"
            f"<td>{sum(lv['bake_seconds'].values()):.1f}</td>"
            + (
                f"<td class=tear>{_shape(lv['topology'])}, torn</td>"
                if lv["tears"]
                else f"<td>{_shape(lv['topology'])}</td>"
            )
            + "</tr>"
        )
    head = "".join(f"<th>mean FLIP, {e(t)}</th>" for t in techniques)
    dense_gpu = report["dense"]["gpu_bytes"]["vertex_buffer"] + report["dense"]["gpu_bytes"]["index_buffer"]
    labels = "".join(f"<th>{e(t)}</th><th>{e(t)}: FLIP error</th>" for t in techniques)
    figures = []
    for lv in report["levels"]:
        if lv["status"] != "ok":
            continue
        lines = []
        for v in views:
            cells = [
                f"<th>view {v + 1}</th><td>{embedded_image(folder, f'dense-view{v}.png', f'dense, view {v + 1}')}</td>"
            ]
            for t in techniques:
                base = f"{lv['folder']}-{t}-view{v}"
                cells.append(f"<td>{embedded_image(folder, base + '.png', f'{t}, view {v + 1}')}</td>")
                cells.append(f"<td>{embedded_image(folder, base + '-flip.png', f'FLIP of {t}, view {v + 1}')}</td>")
            lines.append(f"<tr>{''.join(cells)}</tr>")
        figures.append(
            f"<h3>{lv['faces']:,} triangles</h3><table class='imgs'><tr><th></th><th>dense mesh</th>{labels}</tr>"
            f"{''.join(lines)}</table>"
        )
    name = e(Path(report["dense"]["path"]).name)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width">
<title>bake compare: {name}</title>
<style>body{{font-family:sans-serif;margin:1.5em;max-width:1320px}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 8px;text-align:right}} th{{font-weight:600;vertical-align:bottom}}
.imgs{{width:100%;table-layout:fixed}} .imgs td,.imgs th{{border:none;padding:2px}}
.imgs th{{text-align:center;font-size:90%}} .imgs tr th:first-child{{width:4.5em}}
img{{width:100%;height:auto;display:block}} .plot{{width:600px;max-width:100%}}
.tear{{color:#b00;font-weight:bold}}</style>
<script>
// Marks the page once loaded: data-images is "ok" when every image decoded, data-fits "yes"
// when nothing runs past the window's width (both checked by the tests in a browser).
window.addEventListener("load", () => {{
  const all = [...document.images];
  document.body.dataset.images = all.every((i) => i.complete && i.naturalWidth > 0) ? "ok" : "broken";
  document.body.dataset.fits = document.documentElement.scrollWidth <= window.innerWidth ? "yes" : "no";
}});
</script></head><body>
<h1>{name}: {report["dense"]["faces"]:,} triangles, {dense_gpu / 1e6:.2f} MB of GPU buffers,
{_shape(report["dense"]["topology"])}</h1>
<p>Each level is simplified, unwrapped and baked; the renders use the same camera and light as the
dense mesh's. Mean FLIP is over the mesh's pixels (0 identical, 1 as different as can be).
Deviation: exact distances from 100,000 surface samples of each mesh to the other, in the mesh's
own units and as a percentage of the dense mesh's bounding-box diagonal. Bodies and boundary
edges are counted with vertices welded by position; a level with more of either than the dense
mesh is marked torn. This page holds its images; the PNG files beside it are the same images.</p>
<table><tr><th>triangles</th>{head}<th>texture normal error, median (degrees)</th>
<th>Hausdorff distance (units, % of diagonal)</th><th>RMS distance (units, % of diagonal)</th>
<th>GPU vertex and index buffers (MB)</th><th>map files (MB)</th><th>bake time (s)</th>
<th>bodies, boundary edges</th></tr>
{"".join(rows)}</table>
<h2>Error against triangle count</h2><div class="plot">{embedded_image(folder, "error.png", "error plot")}</div>
<h2>Renders: the dense mesh, then each technique with its FLIP heat map</h2>
{"".join(figures)}
</body></html>
"""


def _shape(topology: dict[str, int]) -> str:
    bodies, edges = topology["bodies"], topology["boundary_edges"]
    return f"{bodies:,} {'body' if bodies == 1 else 'bodies'}, {edges:,} boundary {'edge' if edges == 1 else 'edges'}"
