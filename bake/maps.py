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

from bake.errors import MissError
from bake.mesh import Mesh, with_smooth_normals
from bake.raycast import Scene, cast, default_threads
from bake.tangents import CornerTangents, mikktspace
from bake.texels import TexelSamples

__all__ = [
    "MAP_NAMES",
    "Maps",
    "Deviation",
    "measure_deviation",
    "bake_maps",
    "dilate",
    "low_poly_tangents",
]

MAP_NAMES = ("normal_ts", "normal_os", "height")

# Samples per worker task: large enough to keep Embree busy, small enough to
# bound memory at 4096 px.
CHUNK = 1 << 18

# Rays start this fraction of the dense mesh's diagonal behind the sample, so
# dense surface lying exactly on the low-poly is still found from both sides.
START_OFFSET = 1e-5

# Every PILOT_STRIDE-th sample is traced without a distance limit to measure how
# far the dense surface lies from the low-poly.
PILOT_STRIDE = 16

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


def _diagonal(mesh: Mesh) -> float:
    return float(np.linalg.norm(mesh.positions.max(axis=0) - mesh.positions.min(axis=0)))


def _surface(low: Mesh, samples: TexelSamples, a: int, b: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    assert low.normals is not None
    f = low.faces[samples.face[a:b]]
    w = samples.barycentric[a:b, :, None]
    p = (low.positions[f] * w).sum(axis=1)
    n = (low.normals[f] * w).sum(axis=1)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    # Opposite corner normals can cancel; such a sample keeps its face normal.
    weak = length[:, 0] < 1e-12
    if weak.any():
        q = low.positions[f[weak]]
        fn = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
        n[weak] = fn
        length[weak] = np.linalg.norm(fn, axis=1, keepdims=True)
    return p, n / np.maximum(length, 1e-300)


def _nearest(
    scene: Scene, p: NDArray[np.float64], n: NDArray[np.float64], front: float, back: float, offset: float, threads: int
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Face, signed distance and (R, 2) barycentrics of the hit nearest p along +-n."""
    ahead = cast(scene, p - n * offset, n, max_distance=front + offset, threads=threads)
    behind = cast(scene, p + n * offset, -n, max_distance=back + offset, threads=threads)
    d_ahead = ahead.distance - offset
    d_behind = behind.distance - offset
    use_ahead = np.abs(d_ahead) <= np.abs(d_behind)
    face = np.where(use_ahead, ahead.face, behind.face)
    signed = np.where(use_ahead, d_ahead, -d_behind)
    bary = np.where(use_ahead[:, None], ahead.barycentric, behind.barycentric)
    return face, signed, bary


def measure_deviation(scene: Scene, low: Mesh, samples: TexelSamples, *, threads: int | None = None) -> Deviation:
    """Trace every PILOT_STRIDE-th sample with no distance limit and summarise the distances.

    The derived limit is twice the largest nearest-hit distance (margin for the samples
    not traced), at most a tenth of the dense mesh's diagonal, at least 1e-4 of it.
    """
    low = with_smooth_normals(low)
    threads = default_threads() if threads is None else threads
    pick = np.arange(0, len(samples.face), PILOT_STRIDE)
    sub = TexelSamples(
        samples.size_px, samples.per_side, samples.texel[pick], samples.face[pick], samples.barycentric[pick], 0
    )
    diag = _diagonal(scene.mesh)
    p, n = _surface(low, sub, 0, len(pick))
    face, signed, _ = _nearest(scene, p, n, np.inf, np.inf, START_OFFSET * diag, threads)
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
    offset = START_OFFSET * _diagonal(dense)
    count = len(samples.face)

    sum_os = np.zeros((texels, 3), np.float64) if "normal_os" in maps else None
    sum_ts = np.zeros((texels, 3), np.float64) if "normal_ts" in maps else None
    sum_h = np.zeros(texels, np.float64) if "height" in maps else None
    sum_p = np.zeros((texels, 3), np.float64) if keep_hit_points else None
    hits_per_texel = np.zeros(texels, np.int64)

    def work(span: tuple[int, int]) -> dict[str, NDArray[np.float64]]:
        a, b = span
        p, n = _surface(low, samples, a, b)
        face, signed, bary = _nearest(scene, p, n, max_front, max_back, offset, 1)
        hit = face >= 0
        fh = dense.faces[np.where(hit, face, 0)]
        w1, w2 = bary[:, 0:1], bary[:, 1:2]
        nd = dense_normals[fh[:, 0]] * (1.0 - w1 - w2) + dense_normals[fh[:, 1]] * w1 + dense_normals[fh[:, 2]] * w2
        nd /= np.maximum(np.linalg.norm(nd, axis=1, keepdims=True), 1e-300)
        out: dict[str, NDArray[np.float64]] = {"hit": hit.astype(np.float64)}
        if sum_os is not None:
            out["os"] = nd
        if sum_ts is not None:
            assert tangents is not None
            out["ts"] = _to_tangent_space(low, tangents, samples, a, b, nd)
        if sum_h is not None:
            out["h"] = signed
        if sum_p is not None:
            out["p"] = p + n * signed[:, None]
        return out

    # Chunk bounds fall on texel boundaries, so each texel is summed by one chunk.
    bounds = [0]
    while bounds[-1] < count:
        end = min(bounds[-1] + CHUNK, count)
        while end < count and samples.texel[end] == samples.texel[end - 1]:
            end += 1
        bounds.append(end)
    spans = list(zip(bounds[:-1], bounds[1:], strict=False))
    done = 0
    with ThreadPoolExecutor(max(1, threads)) as pool:
        for (a, b), out in zip(spans, pool.map(work, spans), strict=False):
            t = samples.texel[a:b]
            hit = out["hit"] > 0
            th = t[hit]
            hits_per_texel += np.bincount(th, minlength=texels)
            for key, acc in (("os", sum_os), ("ts", sum_ts), ("p", sum_p)):
                if acc is not None:
                    for c in range(3):
                        acc[:, c] += np.bincount(th, weights=out[key][hit, c], minlength=texels)
            if sum_h is not None:
                sum_h += np.bincount(th, weights=out["h"][hit], minlength=texels)
            done += b - a
            if progress is not None:
                progress("rays", done, count)

    missed = count - int(hits_per_texel.sum())
    if count and missed / count > max_miss_fraction:
        raise MissError(
            f"{name}: {100.0 * missed / count:.1f}% of rays found no dense surface within "
            f"{max_front:.4g} in front and {max_back:.4g} behind (is the low-poly aligned "
            "with the dense mesh? see --max-front/--max-back)"
        )
    covered = hits_per_texel > 0
    in_atlas = np.zeros(texels, dtype=bool)
    in_atlas[samples.texel] = True

    def unit(acc: NDArray[np.float64] | None, fill: tuple[float, float, float]) -> NDArray[np.float32] | None:
        if acc is None:
            return None
        img = np.zeros((texels, 3), np.float64)
        img[:] = fill
        length = np.linalg.norm(acc[covered], axis=1, keepdims=True)
        img[covered] = np.where(length > 0, acc[covered] / np.maximum(length, 1e-300), fill)
        return img.reshape(size, size, 3).astype(np.float32)

    height = None
    if sum_h is not None:
        h = np.zeros(texels, np.float64)
        h[covered] = sum_h[covered] / hits_per_texel[covered]
        height = h.reshape(size, size).astype(np.float32)
    points = None
    if sum_p is not None:
        mean_p = np.zeros((texels, 3), np.float64)
        mean_p[covered] = sum_p[covered] / hits_per_texel[covered, None]
        points = mean_p.reshape(size, size, 3)
    return Maps(
        size_px=size,
        covered=covered.reshape(size, size),
        in_atlas=in_atlas.reshape(size, size),
        normal_os=unit(sum_os, (0.0, 0.0, 0.0)),
        normal_ts=unit(sum_ts, (0.0, 0.0, 1.0)),
        height=height,
        hit_points=points,
        samples=count,
        missed_samples=missed,
        max_front=float(max_front),
        max_back=float(max_back),
    )


def _to_tangent_space(
    low: Mesh, tangents: CornerTangents, samples: TexelSamples, a: int, b: int, normal: NDArray[np.float64]
) -> NDArray[np.float64]:
    assert low.normals is not None
    face = samples.face[a:b]
    w = samples.barycentric[a:b, :, None]
    t = (tangents.tangent[face] * w).sum(axis=1)
    nn = (low.normals[low.faces[face]] * w).sum(axis=1)
    s = np.where((tangents.sign[face] * w[:, :, 0]).sum(axis=1) < 0.0, -1.0, 1.0)
    bt = s[:, None] * np.cross(nn, t)
    # inv([T B N]) has rows (B x N, N x T, T x B) / det, with det = T . (B x N).
    r0 = np.cross(bt, nn)
    r1 = np.cross(nn, t)
    r2 = np.cross(t, bt)
    det = np.einsum("ij,ij->i", t, r0)
    local = np.stack(
        [np.einsum("ij,ij->i", r0, normal), np.einsum("ij,ij->i", r1, normal), np.einsum("ij,ij->i", r2, normal)],
        axis=1,
    )
    good = np.abs(det) > 1e-300
    local[good] /= det[good, None]
    local[~good] = (0.0, 0.0, 1.0)
    length = np.linalg.norm(local, axis=1, keepdims=True)
    return local / np.maximum(length, 1e-300)


def dilate(
    image: NDArray[np.float32], covered: NDArray[np.bool_], padding_px: int, *, renormalise: bool = False
) -> NDArray[np.float32]:
    """Grow `image` outward from `covered` texels by `padding_px` rings.

    Each ring takes the mean of its already-filled 8-neighbours, so values flow
    outward from chart borders; texels further out keep their value. Only the
    ring's texels are touched, so the cost follows the chart borders, not the image.
    """
    img = np.array(image, dtype=np.float32, copy=True)
    flat = img.reshape(img.shape[0] * img.shape[1], -1)
    filled = covered.copy()
    h, w = filled.shape
    offsets = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
    for _ in range(int(padding_px)):
        grown = filled.copy()
        grown[1:, :] |= filled[:-1, :]
        grown[:-1, :] |= filled[1:, :]
        grown[:, 1:] |= grown[:, :-1].copy()
        grown[:, :-1] |= grown[:, 1:].copy()
        ring = np.flatnonzero(grown & ~filled)
        if ring.size == 0:
            break
        ys, xs = np.divmod(ring, w)
        total = np.zeros((ring.size, flat.shape[1]), np.float64)
        count = np.zeros(ring.size, np.float64)
        filled_flat = filled.ravel()
        for dy, dx in offsets:
            ny, nx = ys + dy, xs + dx
            ok = (ny >= 0) & (ny < h) & (nx >= 0) & (nx < w)
            j = np.where(ok, ny * w + nx, 0)
            ok &= filled_flat[j]
            total[ok] += flat[j[ok]]
            count[ok] += 1.0
        values = total / count[:, None]
        if renormalise:
            values /= np.maximum(np.linalg.norm(values, axis=1, keepdims=True), 1e-30)
        flat[ring] = values
        filled.ravel()[ring] = True
    return img
