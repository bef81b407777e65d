"""Object-space normal, tangent-space normal and height maps, by ray casting.

Input: the dense mesh's Embree scene, the low-poly Mesh with uvs and smooth
normals, and its TexelSamples. Output: Maps, float images of `size_px` squared,
row 0 at v = 1 (see texels.py).

For each sample p on the low-poly with interpolated smooth normal n, two rays
are cast: along +n up to `max_front` and along -n up to `max_back`; the hit
nearest the low-poly surface wins (the xNormal and Marmoset rule; Blender keeps
the first hit from its cage instead). Then

- normal_os is the dense mesh's interpolated smooth normal at the hit;
- normal_ts is that normal in the MikkTSpace frame of the low-poly, rebuilt per
  sample the way Blender's baker does (`RE_bake_normal_world_to_tangent`):
  T and N interpolated, not renormalised, B = sign * cross(N, T) with the sign
  of the interpolated corner signs, then normalize(inv([T B N]) @ n). +Y is up
  (OpenGL, glTF); the writer flips green for DirectX;
- height is the signed distance from p to the hit along n, positive outward,
  in object units.

Samples of one texel are averaged (normals renormalised). Texels with no hit
keep a fixed fill and `covered` is False there; `dilate` then grows every map
outward from the charts so bilinear filtering and mip-maps never read the fill.
"""

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bake import _kernels
from bake.errors import MissError
from bake.mesh import Mesh, diagonal, with_smooth_normals
from bake.names import MAP_NAMES
from bake.parallel import default_threads
from bake.raycast import Scene
from bake.tangents import CornerTangents, mikktspace
from bake.texels import TexelSamples

__all__ = [
    "MAP_NAMES",
    "Maps",
    "Deviation",
    "measure_deviation",
    "bake_maps",
    "dilate",
    "padding_rings",
    "low_poly_tangents",
]

# Samples per worker task: large enough to keep Embree busy, small enough that each task's
# buffers come back from the allocator warm (1 << 18 took 3x the page faults, and 0.1 to 0.3 s
# more, for a 2048 px bake on a virtual machine where first-touched memory is slow).
CHUNK = 1 << 16

# Rays start this fraction of the dense mesh's diagonal behind the sample, so
# dense surface lying exactly on the low-poly is still found from both sides.
START_OFFSET = 1e-5

# Every PILOT_STRIDE-th sample is traced without a distance limit to measure how
# far the dense surface lies from the low-poly.
PILOT_STRIDE = 128

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True, slots=True)
class Deviation:
    """How far the dense surface lies from the low-poly, along the low-poly normals."""

    samples: int  # pilot rays traced
    missed: int  # pilot samples with no hit in either direction
    front_max: float  # largest distance to a nearest hit in front (+n), object units
    back_max: float  # largest distance to a nearest hit behind (-n)
    p99: float  # 99th percentile of the nearest-hit distance
    max_distance: float  # the derived default for max_front and max_back
    retry_distance: float  # samples missing within max_distance are traced again up to this


@dataclass(frozen=True, slots=True)
class Maps:
    size_px: int
    covered: NDArray[np.bool_]  # (S, S) texels with at least one hit
    in_atlas: NDArray[np.bool_]  # (S, S) texels with at least one sample
    normal_os: NDArray[np.float32] | None  # (S, S, 3) unit; (0, 0, 0) where not covered
    normal_ts: NDArray[np.float32] | None  # (S, S, 3) unit; (0, 0, 1) where not covered
    height: NDArray[np.float32] | None  # (S, S) object units; 0 where not covered
    hit_points: NDArray[np.float64] | None  # (S, S, 3) mean hit point, if asked for
    samples: int
    missed_samples: int
    retried_samples: int  # found no hit within the limits and were traced again
    max_front: float
    max_back: float

    @property
    def miss_fraction(self) -> float:
        return self.missed_samples / self.samples if self.samples else 0.0


def low_poly_tangents(low: Mesh) -> CornerTangents:
    """MikkTSpace corner tangents of a low-poly mesh with uvs and normals."""
    assert low.uvs is not None and low.normals is not None
    f = low.faces
    return mikktspace(low.positions[f], low.normals[f], low.uvs[f])


@dataclass(frozen=True, slots=True)
class _Traced:
    point: NDArray[np.float64]  # (R, 3) sample on the low-poly
    normal: NDArray[np.float64]  # (R, 3) its unit interpolated normal
    face: NDArray[np.int64]  # (R,) dense face hit, -1 for none
    signed: NDArray[np.float64]  # (R,) distance along normal to the hit, positive outward
    uv: NDArray[np.float64]  # (R, 2) barycentrics of the hit's 2nd and 3rd vertex
    retried: int  # samples traced a second time, up to the retry distance


def _trace(
    scene: Scene,
    low: Mesh,
    face: NDArray[np.int64],
    bary: NDArray[np.float64],
    front: float,
    back: float,
    offset: float,
    retry: float | None = None,
) -> _Traced:
    """Both rays of each sample, nearest hit kept (one thread; callers run chunks in parallel)."""
    assert low.normals is not None
    r = face.shape[0]
    point = np.zeros((r, 3), np.float64)
    normal = np.zeros((r, 3), np.float64)
    rays = [np.zeros((r, 3), np.float32) for _ in range(4)]
    _kernels.surface_rays(low.positions, low.normals, low.faces, face, bary, scene.centre, offset, point, normal, *rays)
    top = float(np.finfo(np.float32).max)
    ahead = scene.embree.run(
        rays[0],
        rays[2],
        dists=np.full(r, min(front + offset, top), np.float32),
        output=1,
    )
    # A hit behind wins only if nearer than the hit in front: shorter rays trace faster.
    behind_limit = np.full(r, min(back + offset, top), np.float32)
    found = ahead["primID"] >= 0
    nearer = np.abs(ahead["tfar"][found] - np.float32(offset)) + np.float32(offset)
    behind_limit[found] = np.minimum(behind_limit[found], nearer * np.float32(1.0 + 1e-6))
    behind = scene.embree.run(rays[1], rays[3], dists=behind_limit, output=1)
    hit = np.zeros(r, np.int64)
    signed = np.zeros(r, np.float64)
    uv = np.zeros((r, 2), np.float64)
    missed = _kernels.nearest(
        ahead["primID"],
        ahead["tfar"],
        ahead["u"],
        ahead["v"],
        behind["primID"],
        behind["tfar"],
        behind["u"],
        behind["v"],
        offset,
        hit,
        signed,
        uv,
    )
    if retry is not None and retry <= max(front, back):
        retry = None  # nothing farther to look
    if missed and retry is not None:
        # A derived limit is an estimate; a sample beyond it gets one more, longer try.
        again = np.flatnonzero(hit < 0)
        second = _trace(scene, low, face[again], bary[again], retry, retry, offset)
        hit[again], signed[again], uv[again] = second.face, second.signed, second.uv
    return _Traced(point, normal, hit, signed, uv, int(missed) if retry is not None else 0)


def measure_deviation(scene: Scene, low: Mesh, samples: TexelSamples, *, threads: int | None = None) -> Deviation:
    """Trace every PILOT_STRIDE-th sample with no distance limit and summarise the distances.

    The derived limit is twice the largest nearest-hit distance (margin for the samples
    not traced), at most a tenth of the dense mesh's diagonal, at least 1e-4 of it;
    samples that miss within it are traced again up to a tenth of the diagonal.
    """
    low = with_smooth_normals(low)
    pick = np.arange(0, len(samples.face), PILOT_STRIDE)
    diag = diagonal(scene.mesh)
    traced = _trace(scene, low, samples.face[pick], samples.barycentric[pick], np.inf, np.inf, START_OFFSET * diag)
    face, signed = traced.face, traced.signed
    hit = face >= 0
    d = np.abs(signed[hit])
    front = signed[hit & (signed >= 0)] if hit.any() else np.zeros(0)
    back = -signed[hit & (signed < 0)] if hit.any() else np.zeros(0)
    largest = float(d.max()) if d.size else 0.0
    limit = float(np.clip(2.0 * largest, 1e-4 * diag, 0.1 * diag))
    return Deviation(
        samples=int(len(pick)),
        missed=int((~hit).sum()),
        front_max=float(front.max()) if front.size else 0.0,
        back_max=float(back.max()) if back.size else 0.0,
        p99=float(np.percentile(d, 99)) if d.size else 0.0,
        max_distance=limit,
        retry_distance=0.1 * diag,
    )


def bake_maps(
    scene: Scene,
    low: Mesh,
    samples: TexelSamples,
    *,
    max_front: float,
    max_back: float,
    maps: tuple[str, ...] = MAP_NAMES,
    tangents: CornerTangents | None = None,
    keep_hit_points: bool = False,
    max_miss_fraction: float = 1.0,
    retry_distance: float | None = None,
    threads: int | None = None,
    progress: Progress | None = None,
    name: str = "low-poly",
) -> Maps:
    """Cast the rays of every sample and accumulate the requested maps per texel.

    Parameters
    ----------
    scene : Scene
        Dense mesh (its smooth normals are computed if it has none).
    low : Mesh
        Low-poly with uvs; smooth normals are computed (welded) if it has none.
    samples : TexelSamples
        From `texel_samples(low, ...)`.
    max_front, max_back : float
        Ray lengths outward and inward from the low-poly surface, object units.
    max_miss_fraction : float
        Raise `MissError` when a larger fraction of samples finds no hit.
    retry_distance : float, optional
        Samples with no hit within the limits are traced again up to this distance both ways.
    """
    unknown = set(maps) - set(MAP_NAMES)
    if unknown:
        raise ValueError(f"unknown maps {sorted(unknown)}; expected some of {MAP_NAMES}")
    low = with_smooth_normals(low)
    dense = with_smooth_normals(scene.mesh)
    assert dense.normals is not None and low.normals is not None
    dense_normals = dense.normals
    if "normal_ts" in maps and tangents is None:
        tangents = low_poly_tangents(low)
    threads = default_threads() if threads is None else threads
    size = samples.size_px
    texels = size * size
    offset = START_OFFSET * diagonal(dense)
    count = len(samples.face)

    want = {"os": "normal_os" in maps, "ts": "normal_ts" in maps, "h": "height" in maps, "p": keep_hit_points}
    # Full-size results in float32; each chunk sums its own texels in float64. Texels with no
    # hit are filled after the rays: the workers touch the pages first, in parallel.
    out_os = np.zeros((texels if want["os"] else 0, 3), np.float32)
    out_ts = np.zeros((texels if want["ts"] else 0, 3), np.float32)
    out_h = np.zeros(texels if want["h"] else 0, np.float32)
    out_p = np.zeros((texels if want["p"] else 0, 3), np.float64)
    hits_per_texel = np.zeros(texels, np.int32)
    corner_tangent = tangents.tangent if tangents is not None else np.zeros((0, 3, 3))
    corner_sign = tangents.sign if tangents is not None else np.zeros((0, 3))

    retried: list[int] = []

    def work(span: tuple[int, int]) -> None:
        a, b = span
        face, bary = samples.face[a:b], samples.barycentric[a:b]
        base = int(samples.texel[a])
        local = int(samples.texel[b - 1]) - base + 1
        traced = _trace(scene, low, face, bary, max_front, max_back, offset, retry_distance)
        retried.append(traced.retried)
        sums = [
            np.zeros((local if want["os"] else 0, 3)),
            np.zeros((local if want["ts"] else 0, 3)),
            np.zeros(local if want["h"] else 0),
            np.zeros((local if want["p"] else 0, 3)),
        ]
        count = np.zeros(local, np.int64)
        _kernels.accumulate(
            samples.texel[a:b] - base,
            face,
            bary,
            traced.point,
            traced.normal,
            traced.face,
            traced.signed,
            traced.uv,
            low.faces,
            low.normals,
            corner_tangent,
            corner_sign,
            dense.faces,
            dense_normals,
            want["os"],
            want["ts"],
            want["h"],
            want["p"],
            *sums,
            count,
        )
        _kernels.finish(base, count, *sums, hits_per_texel, out_os, out_ts, out_h, out_p)

    # Chunk bounds fall on texel boundaries, so no two threads add to one texel.
    bounds = [0]
    while bounds[-1] < count:
        end = min(bounds[-1] + CHUNK, count)
        while end < count and samples.texel[end] == samples.texel[end - 1]:
            end += 1
        bounds.append(end)
    spans = list(zip(bounds[:-1], bounds[1:], strict=False))
    done = 0
    with ThreadPoolExecutor(max(1, threads)) as pool:
        for (a, b), _ in zip(spans, pool.map(work, spans), strict=False):
            done += b - a
            if progress is not None:
                progress("rays", done, count)

    missed = count - int(hits_per_texel.sum(dtype=np.int64))
    if count and missed / count > max_miss_fraction:
        raise MissError(
            f"{name}: {100.0 * missed / count:.1f}% of rays found no dense surface within "
            f"{max_front:.4g} in front and {max_back:.4g} behind (is the low-poly aligned "
            "with the dense mesh? see `max_front`/`max_back`)"
        )
    covered = hits_per_texel > 0
    if want["ts"]:
        out_ts[~covered, 2] = 1.0
    in_atlas = np.zeros(texels, dtype=bool)
    in_atlas[samples.texel] = True

    return Maps(
        size_px=size,
        covered=covered.reshape(size, size),
        in_atlas=in_atlas.reshape(size, size),
        normal_os=out_os.reshape(size, size, 3) if want["os"] else None,
        normal_ts=out_ts.reshape(size, size, 3) if want["ts"] else None,
        height=out_h.reshape(size, size) if want["h"] else None,
        hit_points=out_p.reshape(size, size, 3) if want["p"] else None,
        samples=count,
        missed_samples=missed,
        retried_samples=sum(retried),
        max_front=float(max_front),
        max_back=float(max_back),
    )


def padding_rings(covered: NDArray[np.bool_], padding_px: int) -> list[NDArray[np.int64]]:
    """Flat texel indices of each of the `padding_px` rings that grow outward from `covered`."""
    if padding_px <= 0:
        return []
    indices, starts = _kernels.chessboard_rings(covered, int(padding_px))
    rings = [indices[starts[k - 1] : starts[k]] for k in range(1, int(padding_px) + 1)]
    return [ring for ring in rings if ring.size]


def dilate(
    image: NDArray[np.float32],
    covered: NDArray[np.bool_],
    padding_px: int,
    *,
    renormalise: bool = False,
    rings: list[NDArray[np.int64]] | None = None,
    in_place: bool = False,
) -> NDArray[np.float32]:
    """Grow `image` outward from `covered` texels by `padding_px` rings.

    Each ring takes the mean of its already-filled 8-neighbours, so values flow
    outward from chart borders; texels further out keep their value. Pass the
    `padding_rings` of `covered` to share them between maps; `in_place` pads a
    float32 `image` itself instead of a copy.
    """
    img = image if in_place and image.dtype == np.float32 else np.array(image, dtype=np.float32, copy=True)
    view = img[:, :, None] if img.ndim == 2 else img
    filled = covered.copy()
    for indices in padding_rings(covered, padding_px) if rings is None else rings:
        _kernels.fill_ring(view, filled, indices, renormalise)
        filled.ravel()[indices] = True
    return img
