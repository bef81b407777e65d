"""`make bench`: bake's speed against Blender 5.0.1's Cycles baker, and per-mesh figures.

1. Writes the benchmark inputs: the bumpy torus (about 300k faces) and its 3k-face
   simplification unwrapped for 2048 px (bake simplify + bake unwrap).
2. Times `bake maps` for all three maps at 2048 px and 1 sample, and Blender's Cycles
   bake of the same three maps (bench/blender_peer.py), alternating, ROUNDS times each,
   as whole processes (wall time, start-up included).
3. Prints bake's stage times, its rays per second against the raw Embree rate for the
   same rays, and the peak memory of a 4096 px bake.
3a. The scale table (`scale_table`, `python bench/bench.py scale [FACES ...]` alone): bumpy tori
   of 1M to 50M faces as binary PLY onto 5,000 faces at 4096 px, stage times, peak memory and
   object-space accuracy, with Blender's import and bake of the 10M one beside them.
   `python bench/bench.py core` runs step 2-3 alone.
3c. With ../shared/meshes present, `unwrap_levels` (`python bench/bench.py unwrap` alone):
   50,000-face levels of the armadillo and the turbine blade unwrapped at 1024, 2048 and 4096 px
   (seconds, charts, the texture's share that texel centres cover), in pieces as bake does, and
   as one mesh (SPLIT_FACES raised past the level) for the figure it replaces.
3b. Times the appearance maps the same way (`appearance_speed`): base colour, tangent-space
   normal and AO at 2048 px from the coloured torus, against Cycles' DIFFUSE colour, NORMAL
   and AO bakes writing the same files, and AO rays/s against bare Embree occluded queries.
   `python bench/bench.py appearance-speed` runs this part alone.
4. With ../shared/meshes present: render fidelity, the armadillo compare, the fit's deviation
   figures, and a bake of each mesh (faces, seconds, rays/s, misses).

Blender comes from the Python named by BAKE_BLENDER_PYTHON, else from .venv-blender
(made here with `pip install bpy==5.0.1` when missing). Timings are reported, never asserted.
"""

import json
import os
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bake.names import DEFAULT_MAPS

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "out" / "bench"
BIN = Path(sys.executable).parent
ROUNDS = int(os.environ.get("BAKE_BENCH_ROUNDS", "3"))
# The shape's maps, the set the core timings (against Blender, batch throughput) were measured
# with before `ao` joined the default set.
SHAPE_MAPS = ",".join(DEFAULT_MAPS)
SHARED = ROOT.parent / "shared" / "meshes"


def sh(*args: object, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(a) for a in args], check=True, text=True, capture_output=True, **kw)  # type: ignore[call-overload]


def timed(*args: object) -> tuple[float, str]:
    start = time.perf_counter()
    done = sh(*args)
    return time.perf_counter() - start, done.stdout


def blender_python() -> Path | None:
    named = os.environ.get("BAKE_BLENDER_PYTHON")
    if named:
        return Path(named)
    venv = ROOT / ".venv-blender"
    python = venv / "bin" / "python"
    if not python.exists():
        print("installing bpy==5.0.1 into .venv-blender (once) ...", flush=True)
        try:
            sh("python3", "-m", "venv", venv)
            sh(python, "-m", "pip", "install", "--quiet", "bpy==5.0.1")
        except subprocess.CalledProcessError as exc:
            print(f"Blender is not available ({exc.stderr.strip()[-200:]}); skipping the comparison")
            return None
    return python


def inputs() -> tuple[Path, Path]:
    OUT.mkdir(parents=True, exist_ok=True)
    dense, low, low_uv = OUT / "torus-300k.obj", OUT / "torus-3k.obj", OUT / "torus-3k-uv.obj"
    if not low_uv.exists():
        sh(BIN / "python", "-m", "fixtures.shapes", "torus", dense, "--faces", "300000", cwd=ROOT)
        sh(BIN / "bake", "simplify", dense, "-o", low, "--faces", "3000")
        sh(BIN / "bake", "unwrap", low, "-o", low_uv, "--size", "2048", "--padding", "8")
    return dense, low_uv


def raw_embree_rate(
    dense: Path, low_uv: Path, front: float, back: float, which: tuple[str, ...] = ("bare", "forward", "loop", "bake")
) -> dict[str, float]:
    """Rays per second on every core, in chunks of the bake's size, median of 5 rounds that
    alternate the four, in one process on one scene (the machine's speed drifts from minute to
    minute, so figures measured apart do not compare): `bare`, EmbreeScene.run on the bake's own
    two rays per sample (the one in front to `front`, the one behind to `back` or to the hit in
    front, as the bake cuts it); `forward`, the forward rays alone, each to 0.05, as measured
    before; `loop`, the bake's own trace loop (`_trace`) on the same samples and chunks; `bake`,
    the bake's whole ray stage (`bake_maps` of the three shape maps: the trace loop and the maps'
    arithmetic). `which` names those to measure."""
    from concurrent.futures import ThreadPoolExecutor

    from bake.io import load_mesh
    from bake.maps.baking import CHUNK, START_OFFSET, _surface_rays, _trace, bake_maps, low_poly_tangents
    from bake.mesh import diagonal, with_smooth_normals
    from bake.parallel import default_threads, even_spans
    from bake.raycast import build_scene
    from bake.texels import texel_samples

    low = with_smooth_normals(load_mesh(low_uv))
    mesh = with_smooth_normals(load_mesh(dense))  # as the bake builds its scene
    scene = build_scene(mesh)
    s = texel_samples(low, size_px=2048)
    tangents = low_poly_tangents(low)
    r = len(s.face)
    offset = START_OFFSET * diagonal(mesh)
    point, normal = np.zeros((r, 3)), np.zeros((r, 3))
    ahead_o, behind_o, ahead_d, behind_d = (np.zeros((r, 3), np.float32) for _ in range(4))
    _surface_rays(
        low.positions,
        low.normals,
        low.faces,
        s.face,
        s.barycentric,
        scene.centre,
        offset,
        point,
        normal,
        ahead_o,
        behind_o,
        ahead_d,
        behind_d,
    )
    spans = even_spans(r, CHUNK)
    step = np.float32(offset)

    def both(a: int, b: int) -> None:
        ahead = scene.embree.run(ahead_o[a:b], ahead_d[a:b], dists=np.float32(front + offset), output=1)
        limit = np.full(b - a, back + offset, np.float32)
        found = ahead["primID"] >= 0
        nearer = np.abs(ahead["tfar"][found] - step) + step
        limit[found] = np.minimum(limit[found], nearer * np.float32(1.0 + 1e-6))
        scene.embree.run(behind_o[a:b], behind_d[a:b], dists=limit, output=1)

    def forward(a: int, b: int) -> None:
        scene.embree.run(ahead_o[a:b], ahead_d[a:b], dists=np.float32(0.05), output=1)

    def loop(a: int, b: int) -> None:
        _trace(scene, low, s.face[a:b], s.barycentric[a:b], front, back, offset, None, True)

    def on_every_core(work: Any) -> None:
        with ThreadPoolExecutor(default_threads()) as pool:
            list(pool.map(work, *zip(*spans, strict=True)))

    def whole_stage() -> None:
        bake_maps(scene, low, s, max_front=front, max_back=back, maps=tuple(SHAPE_MAPS.split(",")), tangents=tangents)

    works = {
        "bare": (lambda: on_every_core(both), 2 * r),
        "forward": (lambda: on_every_core(forward), r),
        "loop": (lambda: on_every_core(loop), 2 * r),
        "bake": (whole_stage, 2 * r),
    }
    works = {name: works[name] for name in which}
    seconds: dict[str, list[float]] = {name: [] for name in works}
    for _ in range(5):
        for name, (work, _rays) in works.items():
            start = time.perf_counter()
            work()
            seconds[name].append(time.perf_counter() - start)
    return {name: rays / statistics.median(seconds[name]) for name, (_work, rays) in works.items()}


def raw_occlusion_rate(dense: Path, low_uv: Path, distance: float, rays: int = 16) -> tuple[float, float]:
    """Rays per second of bare occluded queries on every core, on bake's own AO rays (bake.maps.ao)
    from the dense hits of one sample per texel at 2048 px, `rays` per hit, in texel order and
    batches of bake's size: (against the scene the bake asks, EmbreeScene.occluded, not robust;
    against the robust one, EmbreeScene.run), each the best of 3 rounds, alternating."""
    from concurrent.futures import ThreadPoolExecutor

    from bake.io import load_mesh
    from bake.maps.ao import BATCH, OFFSET, cone_rays
    from bake.maps.baking import _surface_rays
    from bake.mesh import diagonal, with_smooth_normals
    from bake.parallel import default_threads, even_spans
    from bake.raycast import build_scene
    from bake.texels import texel_samples

    low = with_smooth_normals(load_mesh(low_uv))
    mesh = with_smooth_normals(load_mesh(dense))
    scene = build_scene(mesh)
    s = texel_samples(low, size_px=2048)
    r = len(s.face)
    point, normal = np.zeros((r, 3)), np.zeros((r, 3))
    ahead_o, behind_o, ahead_d, behind_d = (np.zeros((r, 3), np.float32) for _ in range(4))
    _surface_rays(
        low.positions,
        low.normals,
        low.faces,
        s.face,
        s.barycentric,
        scene.centre,
        1e-5,
        point,
        normal,
        ahead_o,
        behind_o,
        ahead_d,
        behind_d,
    )
    # The nearer of the two hits along the low-poly's normal, as the bake takes it.
    reach = np.full(r, 0.05, np.float32)
    ahead = scene.embree.run(ahead_o, ahead_d, dists=reach, output=1)
    behind = scene.embree.run(behind_o, behind_d, dists=reach, output=1)
    take_behind = (behind["primID"] >= 0) & ((ahead["primID"] < 0) | (behind["tfar"] < ahead["tfar"]))
    face = np.where(take_behind, behind["primID"], ahead["primID"]).astype(np.int64)
    uv = np.stack([np.where(take_behind, behind[k], ahead[k]) for k in ("u", "v")], axis=1).astype(np.float64)
    hit = face >= 0
    face, uv = face[hit], uv[hit]
    origin = np.zeros((len(face) * rays, 3), np.float32)
    direction = np.zeros((len(face) * rays, 3), np.float32)
    cone_rays(
        np.arange(len(face)),
        0,
        face,
        uv,
        mesh.positions,
        mesh.faces,
        mesh.normals,
        scene.centre,
        OFFSET * diagonal(mesh),
        rays,
        False,
        1.0,
        origin,
        direction,
        np.zeros(len(origin)),
    )
    limit = np.float32(distance)  # one for all, as the bake asks
    spans = even_spans(len(origin), BATCH * rays)
    queries = {
        "occluded": lambda b: scene.embree.occluded(origin[b[0] : b[1]], direction[b[0] : b[1]], limit),
        "robust": lambda b: scene.embree.run(
            origin[b[0] : b[1]], direction[b[0] : b[1]], dists=limit, query="OCCLUDED"
        ),
    }
    best = dict.fromkeys(queries, 0.0)
    for _ in range(3):
        for name, query in queries.items():
            start = time.perf_counter()
            with ThreadPoolExecutor(default_threads()) as pool:
                list(pool.map(query, spans))
            best[name] = max(best[name], len(origin) / (time.perf_counter() - start))
    return best["occluded"], best["robust"]


def _machine_busy_s() -> float:
    """CPU seconds the whole machine has spent busy since boot (all cores, /proc/stat)."""
    fields = [int(x) for x in Path("/proc/stat").read_text().split("\n")[0].split()[1:8]]
    return (sum(fields) - fields[3] - fields[4]) / os.sysconf("SC_CLK_TCK")  # less idle, iowait


def wait_for_quiet(limit_s: float = 120.0, threshold: float = 0.15) -> float:
    """Wait (up to `limit_s`) until other processes use under `threshold` of the machine for a
    second, so that a timed run starts on a quiet machine; returns the last busy fraction."""
    if not Path("/proc/stat").exists():
        return 0.0
    cores = os.cpu_count() or 1
    deadline = time.perf_counter() + limit_s
    while True:
        start = _machine_busy_s()
        time.sleep(1.0)
        busy = (_machine_busy_s() - start) / cores
        if busy < threshold or time.perf_counter() > deadline:
            return busy


@dataclass(frozen=True, slots=True)
class Run:
    wall_s: float  # the whole command, start-up and writing included
    cpu_s: float  # the child's user + system time
    others: float  # fraction of the machine other processes used meanwhile
    stdout: str


def quiet_run(*args: object, tries: int = 3, threshold: float = 0.1) -> Run:
    """Run a command on a quiet machine: started after `wait_for_quiet`, and run again (up to
    `tries` times in all) while other processes took more than `threshold` of the machine
    during it; the least disturbed run is kept. The machine here is shared: a test suite
    started elsewhere halves a 2-core bake's speed."""
    runs: list[Run] = []
    proc = Path("/proc/stat").exists()
    for _ in range(tries):
        wait_for_quiet()
        before, busy = resource.getrusage(resource.RUSAGE_CHILDREN), _machine_busy_s() if proc else 0.0
        seconds, stdout = timed(*args)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
        others = max(0.0, (_machine_busy_s() - busy - cpu) / (seconds * (os.cpu_count() or 1))) if proc else 0.0
        runs.append(Run(seconds, cpu, others, stdout))
        if others < threshold:
            break
    return min(runs, key=lambda r: r.others)


# The appearance comparison: bake's default sampling, 4 samples per texel x 16 occlusion rays
# = 64 AO rays per texel; Cycles shoots one AO ray per sample, so it gets 64 AO samples (and
# 1 sample for the colour and normal bakes, where more only jitter inside the hit triangle).
APPEARANCE_MAPS = "base_color,normal_ts,ao"
SAMPLES, AO_RAYS, CYCLES_AO_SAMPLES = 4, 16, 64
PADDING_PX = 8  # bake's default padding; Blender's margin ('Adjacent Faces') the same


def coloured_torus_ply() -> tuple[Path, float]:
    """The 300k-face bumpy torus with smooth vertex colours as binary PLY (8-bit sRGB, the way
    scanners write them; both bake and Blender read it), and a tenth of its diagonal (bake's
    default AO distance)."""
    import trimesh

    from bake.io import to_srgb
    from fixtures import shapes

    path = OUT / "torus-300k-colour.ply"
    torus = shapes.coloured_torus(faces=300_000)
    if not path.exists():
        assert torus.colors is not None
        srgb = np.concatenate([to_srgb(torus.colors[:, :3]), torus.colors[:, 3:]], axis=1)
        rgba8 = np.rint(srgb * 255).astype(np.uint8)
        trimesh.Trimesh(torus.positions, torus.faces, vertex_colors=rgba8, process=False).export(path)
    lo, hi = torus.positions.min(axis=0), torus.positions.max(axis=0)
    return path, float(np.linalg.norm(hi - lo)) / 10.0


def appearance_speed(low_uv: Path) -> None:
    """Wall time of `bake maps` baking base colour, tangent-space normal and AO at 2048 px from
    the coloured 300k-face torus onto its 3k-face low-poly, against Cycles baking the same three
    maps (DIFFUSE colour pass, NORMAL, AO) and writing the same files; alternating, ROUNDS times
    each, whole processes, each started on a quiet machine (`quiet_run`); medians. Then AO rays
    per second against bare Embree's."""
    dense, distance = coloured_torus_ply()
    folder = OUT / "appearance-speed"
    ours_out, peer_out, no_ao_out = folder / "bake", folder / "blender", folder / "bake-no-ao"
    common = [BIN / "bake", "maps", dense, low_uv, "--size", 2048, "--samples", SAMPLES, "--padding", PADDING_PX]
    common += ["--ao-rays", AO_RAYS, "--ao-distance", f"{distance:.6g}", "--quiet"]
    ours_cmd = [*common, "--out", ours_out, "--maps", APPEARANCE_MAPS]
    no_ao_cmd = [*common, "--out", no_ao_out, "--maps", APPEARANCE_MAPS.replace(",ao", "")]
    sh(*ours_cmd)  # warm the numba cache and the file cache
    manifest = json.loads((ours_out / "manifest.json").read_text())
    front, back = manifest["rays"]["max_front"], manifest["rays"]["max_back"]
    peer = blender_python()
    peer_cmd = [
        peer,
        ROOT / "bench" / "blender_peer.py",
        "--dense",
        dense,
        "--low",
        low_uv,
        "--out",
        peer_out,
        "--size",
        2048,
        "--maps",
        APPEARANCE_MAPS,
        "--samples",
        1,
        "--ao-samples",
        CYCLES_AO_SAMPLES,
        "--ao-distance",
        f"{distance:.6g}",
        "--margin",
        PADDING_PX,
        "--extrusion",
        front,
        "--max-ray-distance",
        front + back,
        "--smooth-dense",
        "--save",
        "images",
    ]
    runs: dict[str, list[Run]] = {"bake": [], "Blender": []}
    ray_stage: dict[str, list[float]] = {"ao": [], "no ao": []}
    for i in range(ROUNDS):
        runs["bake"].append(quiet_run(*ours_cmd))
        ray_stage["ao"].append(json.loads((ours_out / "manifest.json").read_text())["seconds"]["rays"])
        if peer is not None:
            runs["Blender"].append(quiet_run(*peer_cmd))
        quiet_run(*no_ao_cmd)
        ray_stage["no ao"].append(json.loads((no_ao_out / "manifest.json").read_text())["seconds"]["rays"])
        print(
            f"appearance round {i + 1}: "
            + ", ".join(
                f"{k} {r[-1].wall_s:.2f} s (cpu {r[-1].cpu_s:.1f} s, others {r[-1].others:.0%})"
                for k, r in runs.items()
                if r
            ),
            flush=True,
        )

    def median(values: Iterable[float]) -> float:
        return statistics.median(list(values))

    def summary(of: list[Run]) -> str:
        return (
            f"median {median(r.wall_s for r in of):6.2f} s, cpu {median(r.cpu_s for r in of):6.1f} s "
            f"(runs: {', '.join(f'{r.wall_s:.2f}' for r in of)})"
        )

    print(
        f"\nappearance maps, 300k -> 3k faces, 2048 px, {APPEARANCE_MAPS.replace(',', ' + ')}, AO distance "
        f"{distance:.4g}, margin {PADDING_PX} px (wall, whole process, writing the same files)"
    )
    print(f"  bake: {SAMPLES} samples per texel x {AO_RAYS} AO rays, all cores   {summary(runs['bake'])}")
    ours = median(r.wall_s for r in runs["bake"])
    peer_seconds = [json.loads(r.stdout.strip().splitlines()[-1]) for r in runs["Blender"]]
    if peer_seconds:
        theirs = median(r.wall_s for r in runs["Blender"])
        cpu_ratio = median(r.cpu_s for r in runs["Blender"]) / median(r.cpu_s for r in runs["bake"])
        print(
            f"  Blender {peer_seconds[0]['blender']} Cycles CPU, {peer_seconds[0]['threads']} threads: 1 sample, "
            f"{CYCLES_AO_SAMPLES} AO samples   {summary(runs['Blender'])}"
        )
        print(
            f"  bake is {theirs / ours:.2f}x faster in wall time (the issue asks for at least 5x), "
            f"{cpu_ratio:.2f}x in CPU time"
        )
        stages = [p["seconds"] for p in peer_seconds]
        print("  Blender stages (median s): " + ", ".join(f"{k} {median(s[k] for s in stages):.2f}" for k in stages[0]))
    else:
        print("  Blender is skipped (no Python with bpy): no comparison")
    hits = manifest["rays"]["samples"] - manifest["rays"]["missed"]
    ao_rays = hits * AO_RAYS
    whole = median(ray_stage["ao"])
    extra = whole - median(ray_stage["no ao"])
    print(
        f"  bake's AO rays: {ao_rays / 1e6:.0f} M; {ao_rays / whole / 1e6:.2f} M/s over its whole ray stage "
        f"({whole:.2f} s, colour and normals included), {ao_rays / extra / 1e6:.2f} M/s over the time ao adds "
        f"to it ({extra:.2f} s against the same bake without ao)"
    )
    if peer_seconds:
        # Blender bakes the texels whose centre lies in a chart: about bake's hits / SAMPLES.
        cycles_rays = hits / SAMPLES * CYCLES_AO_SAMPLES
        cycles_ao = median(p["seconds"]["bake_ao"] for p in peer_seconds)
        print(
            f"  Cycles' AO rays: about {cycles_rays / 1e6:.0f} M in its AO bake's {cycles_ao:.2f} s: "
            f"{cycles_rays / cycles_ao / 1e6:.2f} M/s"
        )
    wait_for_quiet()
    raw_ao, robust_ao = raw_occlusion_rate(dense, low_uv, distance, AO_RAYS)
    wait_for_quiet()
    raw = raw_embree_rate(dense, low_uv, front, back, which=("bare",))["bare"]
    print(
        f"  raw Embree, all cores: {raw_ao / 1e6:.2f} M/s occluded queries on bake's own AO rays "
        f"({robust_ao / 1e6:.2f} M/s on the robust scene the maps' rays ask), "
        f"{raw / 1e6:.2f} M/s closest-hit queries on its two rays per sample (raw_embree_rate)"
    )


def render_times(dense_path: Path, bake_folder: Path) -> None:
    """Seconds for one 1024 x 1024 frame: the 300k-face dense mesh, then each technique."""
    from bake.io import load_mesh
    from bake.render import TECHNIQUES, frame, light_from, load_relief_maps, render, render_relief

    maps = load_relief_maps(bake_folder)
    dense = load_mesh(dense_path)
    camera = frame(*maps.bounds, azimuth_deg=30.0, elevation_deg=35.0, size_px=1024, up="z")  # the torus is z-up
    lights = [light_from(70.0, 60.0, up="z")]
    render(dense, camera, lights)  # warm the kernels
    times = {}
    start = time.perf_counter()
    render(dense, camera, lights)
    times[f"dense vertex ({dense.face_count:,} faces)"] = time.perf_counter() - start
    for name in TECHNIQUES:
        start = time.perf_counter()
        render_relief(maps, name, camera, lights)
        times[name] = time.perf_counter() - start
    print("\nrender, one 1024 x 1024 frame (1 sample per pixel, in-process)")
    for name, seconds in times.items():
        print(f"  {name:34s} {seconds:6.2f} s")


def render_fidelity() -> None:
    """Mean FLIP against the dense mesh, bunny and armadillo simplified to 2 %, three views each."""
    from bake.io import load_mesh
    from bake.metrics import image_error
    from bake.pipeline import run
    from bake.render import frame, light_for_view, light_from, load_relief_maps, render, render_relief
    from bake.settings import BakeSettings

    print("\nrender fidelity, 2 % of the faces, 1024 px maps, 320 px renders: mean FLIP against the dense mesh")
    for name in ("stanford-bunny.obj", "armadillo.obj"):
        out = OUT / "fidelity" / name
        settings = BakeSettings(ratio=0.02, size_px=1024, samples=1, max_miss_fraction=1.0, maps=DEFAULT_MAPS)
        run(SHARED / name, out, settings)
        maps = load_relief_maps(out)
        dense = load_mesh(SHARED / name)
        for az, el in ((30.0, 20.0), (120.0, 10.0), (250.0, 40.0)):
            camera = frame(*maps.bounds, azimuth_deg=az, elevation_deg=el, size_px=320)
            lights = [light_from(*light_for_view(az, el))]
            reference = render(dense, camera, lights)
            err = {}
            for technique in ("vertex", "normal_ts", "normal_os", "displace"):
                r = render_relief(maps, technique, camera, lights)
                err[technique] = image_error(reference.rgb, r.rgb, reference.mask | r.mask).flip_mean
            print(
                f"  {name:20s} view {az:5.0f},{el:3.0f}: "
                + ", ".join(f"{k} {v:.4f}" for k, v in err.items())
                + f"; vertex / normal_ts = {err['vertex'] / err['normal_ts']:.2f}"
            )


def appearance_figures() -> None:
    """spot with its texture and the two NormalTangent scenes at 2 % of their faces: mean FLIP
    (3 views, 384 px) of the low-poly with its baked normal and colour maps, and with colours at
    its vertices only, against the dense asset in its own texture (the appearance issue asks
    for at least 3x)."""
    import shutil

    from bake.io import load_mesh
    from bake.mesh import with_smooth_normals
    from bake.metrics import image_error
    from bake.pipeline import run
    from bake.render import frame, light_for_view, light_from, load_relief_maps, render, render_relief, views_around
    from bake.settings import BakeSettings

    folder = OUT / "appearance"
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(SHARED / "spot_texture.png", folder / "spot_texture.png")
    (folder / "spot.mtl").write_text("newmtl spot\nmap_Kd spot_texture.png\n")
    (folder / "spot.obj").write_text("mtllib spot.mtl\nusemtl spot\n" + (SHARED / "spot.obj").read_text())
    print("\nappearance, 2 % of the faces, 1024 px, 4 samples, mean FLIP over 3 views against the textured dense mesh")
    for path in (folder / "spot.obj", SHARED / "NormalTangentTest.glb", SHARED / "NormalTangentMirrorTest.glb"):
        maps_to = ("normal_ts", "normal_os", "height", "base_color")
        settings = BakeSettings(ratio=0.02, size_px=1024, samples=4, maps=maps_to, allow_tears=True)
        run(path, folder / path.stem, settings)
        maps = load_relief_maps(folder / path.stem)
        dense = with_smooth_normals(load_mesh(path))
        lo, hi = dense.positions.min(axis=0), dense.positions.max(axis=0)
        # normal_ts is what a glTF viewer draws; the others read the same maps (height too).
        errors: dict[str, list[float]] = {t: [] for t in ("normal_ts", "vertex", "parallax", "pom", "displace")}
        for az, el in views_around(3):
            camera = frame(lo, hi, azimuth_deg=az, elevation_deg=el, size_px=384)
            lights = [light_from(*light_for_view(az, el))]
            ref = render(dense, camera, lights)
            for technique, into in errors.items():
                r = render_relief(maps, technique, camera, lights)
                into.append(image_error(ref.rgb, r.rgb, ref.mask | r.mask).flip_mean)
        b, v = float(np.mean(errors["normal_ts"])), float(np.mean(errors["vertex"]))
        print(
            f"  {path.name:28s} {maps.low.face_count:5,} faces: baked maps {b:.4f}, colours at the vertices "
            f"{v:.4f}: {v / b:.2f}x closer (per view {', '.join(f'{x:.3f}' for x in errors['normal_ts'])} "
            f"against {', '.join(f'{x:.3f}' for x in errors['vertex'])}); the same maps drawn with "
            + ", ".join(f"{t} {v / float(np.mean(errors[t])):.2f}x" for t in ("parallax", "pom", "displace"))
        )


def lod_chains() -> None:
    """`bake lod` of the armadillo with --max-flip 0.05 at the default screen sizes (2048 down to
    128 px) and the default maps: its chain and the halving chain switched by the same bound,
    side by side, and the wall time."""
    out = OUT / "lod-armadillo"
    seconds, _ = timed(BIN / "bake", "lod", SHARED / "armadillo.obj", "--out", out, "--max-flip", "0.05", "--quiet")
    record = json.loads((out / "lod.json").read_text())
    print(
        f"\nbake lod armadillo --max-flip 0.05, screen sizes {','.join(map(str, record['screen_sizes']))}: "
        f"{seconds:.0f} s, "
        f"{len(record['levels'])} levels"
    )
    print(f"  {'screen px':>9s} {'chain faces':>12s} {'halving faces':>14s}")
    for size in record["screen_sizes"]:
        ours, halving = record["triangles_shown"][str(size)], record["halving_chain_triangles_shown"][str(size)]
        print(f"  {size:9d} {ours:12,d} {halving:14,d}")
    # Every level within the bound where it is shown, from renders made here, not lod.json's.
    for level in record["levels"]:
        for size in level["shown_at_px"]:
            redrawn = lod_flip(SHARED / "armadillo.obj", out / level["folder"], size)
            print(f"  {level['faces']:,} faces at {size} px, redrawn: mean FLIP {redrawn:.4f}")
            assert redrawn <= record["max_flip"], (level["faces"], size, redrawn)


def lod_flip(dense_path: Path, folder: Path, size: int, up: str = "y") -> float:
    """Mean FLIP of a bake folder's normal-mapped renders against the dense mesh's, three views
    about `up`, 4 samples a pixel: what `bake lod` measures, drawn again."""
    from bake.io import load_mesh
    from bake.mesh import with_smooth_normals
    from bake.metrics import image_error
    from bake.render import frame, light_for_view, light_from, load_relief_maps, render, render_relief, views_around

    dense = with_smooth_normals(load_mesh(dense_path))
    maps = load_relief_maps(folder)
    lo, hi = dense.positions.min(axis=0), dense.positions.max(axis=0)
    errors = []
    for az, el in views_around(3):
        camera = frame(lo, hi, azimuth_deg=az, elevation_deg=el, size_px=size, up=up)
        lights = [light_from(*light_for_view(az, el), up=up)]
        ref, low = render(dense, camera, lights, samples=4), render_relief(maps, "normal_ts", camera, lights, samples=4)
        errors.append(image_error(ref.rgb, low.rgb, ref.mask | low.mask).flip_mean)
    return float(np.mean(errors))


def compare_figures() -> None:
    """`bake compare` of the armadillo, four levels at 1024 px: wall time and per-level FLIP."""
    out = OUT / "compare-armadillo"
    seconds, _ = timed(
        BIN / "bake",
        "compare",
        SHARED / "armadillo.obj",
        "--out",
        out,
        "--faces",
        "50000,10000,2000,500",
        "--size",
        1024,
    )
    report = json.loads((out / "report.json").read_text())
    print(f"\nbake compare armadillo.obj, 4 levels at 1024 px: {seconds:.1f} s (whole process)")
    dense_faces = report["dense"]["faces"]
    for level in report["levels"]:
        if level["status"] != "ok":
            print(f"  {level['target_faces']:>7,d} faces: {level['status']} ({level.get('reason', '')})")
            continue
        vertex, mapped = (level["images"][t]["flip_mean"] for t in ("vertex", "normal_ts"))
        print(
            f"  {level['faces']:7,d} faces ({100 * level['faces'] / dense_faces:5.2f} %): mean FLIP vertex "
            f"{vertex:.4f}, normal_ts {mapped:.4f}, normal_ts / vertex {mapped / vertex:.3f}"
        )


def fit_figures() -> None:
    """Two-sided deviation of the simplifier's low-poly before and after the fit, and the fit's time."""
    from bake.io import load_mesh
    from bake.metrics import deviation
    from bake.simplify import fit_to_surface, simplify

    print("\nfit of the simplified vertices: two-sided deviation (% of the diagonal), simplifier -> fitted")
    cases = [("armadillo.obj", 0.02), ("armadillo.obj", 0.006), ("armadillo.obj", 0.578)]
    cases += [("stanford-bunny.obj", 0.02), ("fandisk.obj", 0.05), ("nefertiti.obj", 0.02), ("spot.obj", 0.1)]
    for name, ratio in cases:
        dense = load_mesh(SHARED / name)
        low = simplify(dense, target_faces=round(dense.face_count * ratio), fit=False).mesh
        start = time.perf_counter()
        fitted, fit = fit_to_surface(low, dense)
        seconds = time.perf_counter() - start
        before, after = deviation(dense, low), deviation(dense, fitted)
        print(
            f"  {name:20s} {low.face_count:7,d} faces: RMS {100 * before['rms_of_diagonal']:.4f} -> "
            f"{100 * after['rms_of_diagonal']:.4f}, Hausdorff {100 * before['hausdorff_of_diagonal']:.3f} -> "
            f"{100 * after['hausdorff_of_diagonal']:.3f}, fit {seconds:.2f} s, {fit.damped_vertices} vertices damped"
        )


def batch_throughput() -> None:
    """Assets per minute of `bake batch`: --jobs 1, --jobs 2 and a local Dask cluster, alternating
    ROUNDS times, 12 tori of 40k-65k faces at 1024 px; medians."""
    from bake.io import write_obj
    from fixtures import shapes

    folder = OUT / "batch"
    (folder / "in").mkdir(parents=True, exist_ok=True)
    for i in range(12):
        path = folder / "in" / f"t{i}.obj"
        if not path.exists():
            write_obj(path, shapes.bumpy_torus(faces=40_000 + 5_000 * (i % 6)))
    config = folder / "batch.toml"
    config.write_text(
        f'include = ["in/*.obj"]\n[defaults]\nfaces = 2000\nsize = 1024\nsamples = 1\nmaps = "{SHAPE_MAPS}"\n'
    )
    runs: dict[str, list[float]] = {"--jobs 1": [], "--jobs 2": [], "Dask": []}
    with dask_cluster() as address:
        if address is not None:
            # The workers load bake's modules and kernels on their first asset: warm them.
            sh(
                BIN / "bake",
                "batch",
                config,
                "--out",
                folder / "out-dask",
                "--scheduler",
                address,
                "--force",
                "--quiet",
            )
        for i in range(ROUNDS):
            for name, args in (
                ("--jobs 1", ["--jobs", 1]),
                ("--jobs 2", ["--jobs", 2]),
                ("Dask", ["--scheduler", address]),
            ):
                if name == "Dask" and address is None:
                    continue
                out = folder / f"out-{name.strip('-').replace(' ', '')}"
                seconds, _ = timed(BIN / "bake", "batch", config, "--out", out, *args, "--force", "--quiet")
                runs[name].append(12 / seconds * 60)
            print(
                f"batch round {i + 1}: " + ", ".join(f"{k} {v[-1]:.0f}" for k, v in runs.items() if v) + " assets/min",
                flush=True,
            )
    rate = {k: statistics.median(v) for k, v in runs.items() if v}
    print(
        f"\nbake batch, 12 assets at 1024 px (median assets/min): --jobs 1 {rate['--jobs 1']:.0f}, --jobs 2 "
        f"{rate['--jobs 2']:.0f} ({rate['--jobs 2'] / rate['--jobs 1']:.2f}x)"
    )
    if "Dask" in rate:
        print(
            f"  on a local Dask cluster (scheduler + 2 workers of 1 thread): {rate['Dask']:.0f} assets/min "
            f"({100 * (rate['Dask'] / rate['--jobs 2'] - 1):+.0f} % against --jobs 2)"
        )


@contextmanager
def dask_cluster() -> Iterator[str | None]:
    """A real `dask scheduler` and two `dask worker`s of one thread on 127.0.0.1; None without Dask."""
    import signal
    import socket

    dask = BIN / "dask"
    if not dask.exists():
        print("  (Dask is not installed: no cluster figure)")
        yield None
        return
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "start_new_session": True}
    procs = [
        subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], **quiet)
    ]
    try:
        time.sleep(3)
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [dask, "worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard"], **quiet
                )
            )
        time.sleep(5)
        yield address
    finally:
        for p in procs:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


# The scale table: bumpy tori of these many faces onto 5,000 at 4096 px, one sample.
SCALE_FACES = (1_000_000, 5_000_000, 10_000_000, 20_000_000, 50_000_000)
SCALE_ARGS = ("--faces", "5000", "--size", "4096", "--samples", "1", "--maps", SHAPE_MAPS, "--quiet")


def torus_ply(faces: int) -> Path:
    """The bumpy torus of about `faces` faces as a binary PLY (written once, not committed)."""
    path = OUT / "scale" / f"torus-{faces // 1_000_000}m.ply"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        sh(BIN / "python", "-m", "fixtures.shapes", "torus", path, "--faces", str(faces), cwd=ROOT)
    return path


def _memory_used_mb() -> float:
    """The machine's memory in use (MemTotal less MemAvailable), MB."""
    info = dict(line.split(":", 1) for line in Path("/proc/meminfo").read_text().splitlines())
    return (float(info["MemTotal"].split()[0]) - float(info["MemAvailable"].split()[0])) / 1024.0


def timed_peak(*args: object) -> tuple[float, float, float]:
    """Wall seconds of one command, its peak resident MB (/usr/bin/time, the process alone),
    and the peak growth of the machine's memory in use while it ran (sampled every 20 ms: the
    process with the workers it forks)."""
    import threading

    base, peak, running = _memory_used_mb(), [0.0], [True]

    def sample() -> None:
        while running[0]:
            peak[0] = max(peak[0], _memory_used_mb() - base)
            time.sleep(0.02)

    watcher = threading.Thread(target=sample, daemon=True)
    watcher.start()
    try:
        done = sh("/usr/bin/time", "-f", "%e %M", *args)
    finally:
        running[0] = False
        watcher.join()
    wall, kb = done.stderr.strip().splitlines()[-1].split()
    return float(wall), float(kb) / 1024.0, peak[0]


def os_error_deg(folder: Path, samples: int = 400_000) -> tuple[float, float]:
    """Median and 99th-percentile angle (degrees) of the baked object-space normals against
    the torus's analytic normal, at texels drawn from the covered ones: each texel's dense
    point is its low-poly point moved by the height map along the low-poly's normal."""
    from bake.io import load_mesh, read_image
    from bake.mesh import with_smooth_normals
    from bake.texels import texel_samples
    from fixtures.shapes import TorusBumps, torus_truth

    low = with_smooth_normals(load_mesh(folder / "low.obj"))
    manifest = json.loads((folder / "manifest.json").read_text())
    size = manifest["settings"]["size_px"]
    s = texel_samples(low, size_px=size, samples=1)
    pick = np.random.default_rng(0).choice(len(s.face), size=min(samples, len(s.face)), replace=False)
    face, bary, texel = s.face[pick], s.barycentric[pick], s.texel[pick]
    w = bary[:, :, None]
    point = (low.positions[low.faces[face]] * w).sum(axis=1)
    normal = (low.normals[low.faces[face]] * w).sum(axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    height = read_image(folder / "height.exr").reshape(-1)[texel]
    baked = read_image(folder / "normal_os.png").reshape(-1, 3)[texel].astype(np.float64) * 2.0 - 1.0
    truth = torus_truth(TorusBumps(), point + height[:, None] * normal)
    # atan2 of the cross and dot products: exact for small angles, where arccos of a dot is not.
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(baked, truth), axis=1), (baked * truth).sum(axis=1)))
    return float(np.median(angle)), float(np.percentile(angle, 99))


def scale_table(sizes: Iterable[int] = SCALE_FACES, blender_at: int | None = 10_000_000) -> None:
    """Wall time and peak memory of `bake run` per stage on bumpy tori of 1M to 50M faces
    (binary PLY) onto 5,000 faces at 4096 px, the object-space accuracy, and Blender's import
    and Cycles bake of the same three maps onto bake's low-poly at `blender_at` faces."""
    print("\nscale: bake run TORUS.ply " + " ".join(SCALE_ARGS[:-1]))
    print(
        f"  {'faces':>11s} {'wall s':>7s} {'peak MB':>8s} {'tree MB':>8s} {'os median':>9s} {'os p99':>7s}  stages (s)"
    )
    for faces in sizes:
        dense = torus_ply(faces)
        out = OUT / "scale" / f"bake-{faces // 1_000_000}m"
        wall, peak, tree = timed_peak(BIN / "bake", "run", dense, "--out", out, *SCALE_ARGS)
        manifest = json.loads((out / "manifest.json").read_text())
        median, p99 = os_error_deg(out)
        stages = ", ".join(f"{k} {v:.1f}" for k, v in manifest["seconds"].items())
        count = manifest["inputs"]["dense"]["faces"]
        print(f"  {count:11,d} {wall:7.1f} {peak:8.0f} {tree:8.0f} {median:8.4f}° {p99:6.3f}°  {stages}", flush=True)
        peer = blender_python() if faces == blender_at else None
        if peer is not None:
            front, back = manifest["rays"]["max_front"], manifest["rays"]["max_back"]
            wall, peak, tree = timed_peak(
                peer, ROOT / "bench" / "blender_peer.py", "--dense", dense, "--low", out / "low.obj",
                "--out", OUT / "scale" / "blender", "--size", "4096", "--samples", "1",
                "--extrusion", front, "--max-ray-distance", front + back, "--smooth-dense", "--save", "images",
            )  # fmt: skip
            print(
                f"  {'Blender':>11s} {wall:7.1f} {peak:8.0f} {tree:8.0f}  (import and Cycles bake of the same maps)",
                flush=True,
            )


def core_comparison() -> None:
    """bake maps of the 300k-face torus against Blender's Cycles bake of the same three maps,
    alternating; stage times, rays/s against bare Embree, and the peak memory at 4096 px."""
    dense, low_uv = inputs()
    ours_out, peer_out = OUT / "bake-2048", OUT / "blender-2048"
    ours_cmd = [BIN / "bake", "maps", dense, low_uv, "--out", ours_out, "--size", "2048", "--samples", "1"]
    ours_cmd += ["--maps", SHAPE_MAPS, "--quiet"]
    sh(*ours_cmd)  # warm the numba cache and the file cache
    manifest = json.loads((ours_out / "manifest.json").read_text())
    front, back = manifest["rays"]["max_front"], manifest["rays"]["max_back"]
    peer = blender_python()
    peer_cmd = [
        peer,
        ROOT / "bench" / "blender_peer.py",
        "--dense",
        dense,
        "--low",
        low_uv,
        "--out",
        peer_out,
        "--size",
        "2048",
        "--samples",
        "1",
        "--extrusion",
        front,
        "--max-ray-distance",
        front + back,
        "--smooth-dense",
    ]
    ours: list[float] = []
    theirs: dict[str, list[float]] = {"images": [], "npy": []}
    stages, rates = [], []
    for i in range(ROUNDS):
        seconds, _ = timed(*ours_cmd)
        ours.append(seconds)
        manifest = json.loads((ours_out / "manifest.json").read_text())
        stages.append(manifest["seconds"])
        rates.append(manifest["rays"]["rays_per_second"])
        line = f"round {i + 1}: bake {ours[-1]:.2f} s"
        if peer is not None:
            for save in theirs:
                seconds, _ = timed(*peer_cmd, "--save", save)
                theirs[save].append(seconds)
                line += f", Blender ({save}) {seconds:.2f} s"
        print(line, flush=True)
    print("\nbake maps, 300k -> 3k faces, 2048 px, 1 sample, normal_ts + normal_os + height (wall, whole process)")
    print(
        f"  bake                          median {statistics.median(ours):.2f} s  "
        f"(runs: {', '.join(f'{s:.2f}' for s in ours)})"
    )
    for save, runs in theirs.items():
        if not runs:
            continue
        what = "the same files as bake" if save == "images" else "raw .npy arrays"
        print(
            f"  Blender, saving {what:22s} median {statistics.median(runs):.2f} s  "
            f"(runs: {', '.join(f'{s:.2f}' for s in runs)}); bake is "
            f"{statistics.median(runs) / statistics.median(ours):.1f}x faster"
        )
    print(
        "  bake stages (median s): "
        + ", ".join(f"{k} {statistics.median(s[k] for s in stages):.2f}" for k in stages[0])
    )
    rate = statistics.median(rates)
    alternating = raw_embree_rate(dense, low_uv, front, back)
    raw = alternating["bare"]
    print(f"  rays/s in the bake's runs above {rate / 1e6:.2f} M (two rays per sample, shading included, median)")
    print(
        f"  in one process, alternating: the bake's ray stage {alternating['bake'] / 1e6:.2f} M "
        f"({100 * alternating['bake'] / raw:.0f} % of bare Embree on the same rays, {raw / 1e6:.2f} M); its trace "
        f"loop alone {alternating['loop'] / 1e6:.2f} M ({100 * alternating['loop'] / raw:.0f} %); "
        f"the forward rays alone, each to 0.05: {alternating['forward'] / 1e6:.2f} M"
    )

    big = OUT / "bake-4096"
    _, mb, _ = timed_peak(
        BIN / "bake",
        "maps",
        dense,
        low_uv,
        "--out",
        big,
        "--size",
        "4096",
        "--samples",
        "1",
        "--maps",
        SHAPE_MAPS,
        "--quiet",
    )
    print(f"  peak memory at 4096 px, 1 sample: {mb:.0f} MB (/usr/bin/time)")


def unwrap_levels() -> None:
    """50k-face levels of two shared scans unwrapped in pieces (as bake does) and as one mesh."""
    import bake.unwrap as unwrap_module
    from bake.io import load_clean
    from bake.mesh import with_smooth_normals
    from bake.simplify import simplify
    from bake.texels import texel_samples

    print("\nunwrap, 50,000-face levels (fit off), padding 4 px: seconds, charts, texture covered")
    split = unwrap_module.SPLIT_FACES
    for name in ("armadillo.obj", "turbineblade.ply"):
        dense, _ = load_clean(SHARED / name)
        level = with_smooth_normals(simplify(dense, target_faces=50_000, fit=False).mesh)
        for label, limit in (("in pieces", split), ("one mesh", 10**9)):
            unwrap_module.SPLIT_FACES = limit
            cells = []
            for size in (1024, 2048, 4096):
                start = time.perf_counter()
                result = unwrap_module.unwrap(level, size_px=size, padding_px=4)
                seconds = time.perf_counter() - start
                covered = float(texel_samples(result.mesh, size_px=size).covered.mean())
                cells.append(f"{size} px {seconds:5.2f} s {result.charts:4d} charts {covered:6.1%}")
            print(f"  {name:17s} {level.face_count:,} faces, {label:9s}: " + "; ".join(cells), flush=True)
        unwrap_module.SPLIT_FACES = split


# One load in a fresh process, as `bake run` meets it (its first-touched memory included): the
# reader's seconds, the load's (checks and cleaning too), the peak resident memory it added
# and the bytes of the arrays it returned. The peak is the process's VmHWM: its ru_maxrss
# starts at the high-water mark of the process that started it (Linux carries it across
# exec), which made every figure 0 once the bench itself had read a big mesh.
_LOAD_CHILD = """
import sys, time
from pathlib import Path
from bake.io import load_clean
from bake.io.meshes import read_mesh
from bake.io.obj import read_plain_obj
def high_water():
    return int(open("/proc/self/status").read().split("VmHWM:")[1].split()[0]) * 1024
read_plain_obj(b"v 0 0 0\\nv 1 0 0\\nv 0 1 0\\nvt 0 0\\nf 1/1 2/1 3/1\\n")  # numba's kernels loaded
read_mesh(Path(sys.argv[2]))
before = high_water()
start = time.perf_counter()
mesh = read_mesh(Path(sys.argv[1]))[0]
read = time.perf_counter() - start
peak = high_water()
arrays = sum(a.nbytes for a in (mesh.positions, mesh.faces, mesh.uvs, mesh.normals, mesh.colors) if a is not None)
del mesh
start = time.perf_counter()
load_clean(Path(sys.argv[1]))
print(read, time.perf_counter() - start, peak - before, arrays)
"""


def _coloured_ply(ply: Path) -> Path:
    """`ply` with a uchar RGB colour a vertex (its position's, scaled into 0..255), as scanners
    write a coloured scan."""
    from bake.io.meshes import read_mesh
    from fixtures.shapes import write_binary_ply

    path = ply.with_name(ply.stem + "-rgb.ply")
    if path.exists():
        return path
    mesh = read_mesh(ply)[0]
    lo, hi = mesh.positions.min(axis=0), mesh.positions.max(axis=0)
    write_binary_ply(path, mesh, ((mesh.positions - lo) / (hi - lo) * 255).astype(np.uint8))
    return path


def loading(faces: int = 10_000_000, rounds: int = 3) -> None:
    """The bumpy torus of `faces` faces read as binary PLY (plain, and with an RGB colour a
    vertex) and as OBJ written `%.6f` (as most
    exporters write), `%.17g` (as bake writes), `%.6f` with a UV a vertex (`f a/a b/b c/c`,
    as textured scans come), the same with a material library (as photogrammetry tools write
    them) and with a UV and a normal a vertex (`f a/a/a ...`, as Blender
    writes by default): the reader alone and the load with its checks and cleaning
    (`load_clean`, bake's load stage), each in a fresh process, best and worst of `rounds`,
    and the peak memory the read added against the arrays it returned."""
    from bake.io import write_obj
    from bake.io.meshes import read_mesh

    ply = torus_ply(faces)
    files = [ply, _coloured_ply(ply)]
    names = (("%.6f", "6f"), ("%.17g", "17g"), ("%.6f", "6f-uv"), ("%.6f", "6f-uv-mtl"), ("%.6f", "6f-uvn"))
    for form, name in names:
        path = OUT / "scale" / f"torus-{faces // 1_000_000}m-{name}.obj"
        if not path.exists():
            mesh = read_mesh(ply)[0]
            if form == "%.17g":
                write_obj(path, mesh)
            else:
                # A UV a vertex (its x and y), and for "uvn" a normal a vertex too (its direction
                # from the centre: only the numbers' count and form matter to a reader).
                uv, normal = "uv" in name, name.endswith("uvn")
                with open(path, "w") as f:
                    if name.endswith("mtl"):  # as photogrammetry tools export a textured scan
                        (path.parent / "scan.mtl").write_text("newmtl material_0\nKd 0.8 0.8 0.8\n")
                        f.write("mtllib scan.mtl\nusemtl material_0\n")
                    f.write("".join("v %.6f %.6f %.6f\n" % tuple(p) for p in mesh.positions.tolist()))
                    if uv:
                        f.write("".join("vt %.6f %.6f\n" % tuple(p) for p in mesh.positions[:, :2].tolist()))
                    if normal:
                        unit = mesh.positions / np.linalg.norm(mesh.positions, axis=1, keepdims=True)
                        f.write("".join("vn %.6f %.6f %.6f\n" % tuple(p) for p in unit.tolist()))
                    corner = "%d/%d/%d" if normal else "%d/%d" if uv else "%d"
                    row = f"f {corner} {corner} {corner}\n"
                    corners = np.repeat(mesh.faces + 1, corner.count("%"), axis=1)
                    f.write("".join(row % tuple(t) for t in corners.tolist()))
        files.append(path)
    small = OUT / "scale" / "load-warm.obj"
    small.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    print(f"\nloading a {faces:,}-face torus, fresh processes (best-worst of {rounds}): reader, load with checks")
    print("and cleaning, and the peak memory the read added against the arrays it returned")
    for path in files:
        size = path.stat().st_size
        runs = [
            [float(x) for x in sh(BIN / "python", "-c", _LOAD_CHILD, path, small).stdout.split()] for _ in range(rounds)
        ]
        read, load, added, arrays = (np.array(column) for column in zip(*runs, strict=True))
        print(
            f"  {path.name:26s} {size / 1e6:5.0f} MB: read {read.min():5.2f}-{read.max():5.2f} s "
            f"({size / read.min() / 1e6:4.0f} MB/s), load {load.min():5.2f}-{load.max():5.2f} s, "
            f"peak {added.max() / 1e6:5.0f} MB for {arrays[0] / 1e6:4.0f} MB of arrays "
            f"({added.max() / arrays[0]:.2f}x)",
            flush=True,
        )


def main() -> None:
    core_comparison()
    dense, low_uv = inputs()
    ours_out = OUT / "bake-2048"
    appearance_speed(low_uv)

    render_times(dense, ours_out)
    batch_throughput()
    scale_table()
    loading()
    if SHARED.is_dir():
        render_fidelity()
        unwrap_levels()
        appearance_figures()
        compare_figures()
        lod_chains()
        fit_figures()
        print("\nshared meshes, bake run --faces 3000 --size 1024 --samples 1")
        print(f"  {'mesh':30s} {'faces in':>9s} {'out':>6s} {'seconds':>8s} {'rays/s':>8s} {'missed':>8s}")
        for mesh in sorted(SHARED.iterdir()):
            if mesh.suffix not in (".obj", ".ply", ".glb"):
                continue
            out = OUT / "shared" / mesh.stem
            seconds, _ = timed(
                BIN / "bake",
                "run",
                mesh,
                "--out",
                out,
                "--faces",
                "3000",
                "--size",
                "1024",
                "--samples",
                "1",
                "--maps",
                SHAPE_MAPS,
                "--quiet",
                "--max-miss",
                "1",
            )
            m = json.loads((out / "manifest.json").read_text())
            print(
                f"  {mesh.name:30s} {m['inputs']['dense']['faces']:9,d} {m['low_poly']['faces']:6,d} "
                f"{seconds:8.2f} {m['rays']['rays_per_second'] / 1e6:7.2f}M {m['rays']['miss_fraction']:8.4%}"
            )


if __name__ == "__main__":
    # bake's modules byte-compiled first, as a first run leaves them for a user: where
    # PYTHONDONTWRITEBYTECODE is set (this machine's shells set it), every `bake` process would
    # compile its 45 modules from source again, 0.1 s of a 1.4 s bake.
    sh(BIN / "python", "-m", "compileall", "-q", ROOT / "bake")
    # `bench.py appearance-speed` runs that comparison alone (what `make bench` runs in its turn).
    if sys.argv[1:] == ["appearance-speed"]:
        appearance_speed(inputs()[1])
    elif sys.argv[1:] == ["unwrap"]:
        unwrap_levels()  # `bench.py unwrap`: the 50k-face levels' unwrap alone
    elif sys.argv[1:] == ["loading"]:
        loading()  # `bench.py loading`: the 10M-face torus read as PLY and as OBJ
    elif sys.argv[1:] == ["core"]:
        core_comparison()  # `bench.py core`: the 300k-face comparison with Blender alone
    elif sys.argv[1:2] == ["scale"]:
        # `bench.py scale [FACES ...]`: the scale table alone, at the sizes given.
        scale_table([int(float(n)) for n in sys.argv[2:]] or SCALE_FACES)
    else:
        main()
