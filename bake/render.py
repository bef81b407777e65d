"""Verification renderer: the dense mesh, and the low-poly with each relief technique.

Input: a Mesh (and, for the relief techniques, the ReliefMaps of a bake folder), a Camera and
lights. Output: a Render, a linear RGB image in [0, 1] with its coverage mask, row 0 on top.

Primary samples (k x k per pixel with `samples`) are rasterised (bake.raster: the face and
point each camera ray would hit first; traced by Embree where the mesh reaches behind the eye);
then every sample is shaded at once (deferred shading): Blinn-Phong with the half vector H (Blinn 1977), white
directional lights, optional shadow rays. The techniques, one function each:

- `vertex`: the interpolated vertex normals (the reference for the dense mesh, the baseline
  for the low-poly);
- `normal_os`: the object-space normal map;
- `normal_ts`: the tangent-space normal map, shaded as the classic vertex/fragment pipeline
  does: L and H carried into tangent space by the MikkTSpace frame M = [T B N] of the bake
  (L_ts = M^T L), N.L and N.H taken there against the normal read from the texture, which
  is the exact inverse of the bake's normalize(M^-1 n);
- `bump`: Blinn (1978) bump mapping from the height map alone: the smooth normal perturbed by
  the height's derivatives along dP/du and dP/dv;
- `parallax`: Kaneko et al. (2001) parallax mapping with Welsh's (2004) offset limiting: the
  texture coordinate moved by height times the tangential view vector, every map read there;
- `pom`: parallax occlusion mapping (Tatarchuk 2006): a linear march through the height field
  along the view ray, 8 to 50 steps by view angle, a linear refinement between the last two
  steps, and with `shadows` self-shadowing by a second march toward the light;
- `displace`: the low-poly tessellated to about a pixel per edge, its vertices moved along
  the normal by the height map, drawn again and shaded with the object-space normal map.

Texture lookups follow the bake's convention (texels.py): u * size and (1 - v) * size are
pixel coordinates, texel centres at + 0.5, bilinear, clamped at the border.
"""

import json
import math
import os
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.appearance import sample_trilinear
from bake.embree import PACKET, intersect_packet, packet_hit, packet_words, set_packet_ray
from bake.errors import BakeError, MissingMapError
from bake.io import load_mesh
from bake.maps import kind_of, low_poly_tangents
from bake.mesh import Mesh, bounds, diagonal, face_cross, with_smooth_normals
from bake.names import FIRST_TILE, MAP_KINDS, MAP_NAMES, TECHNIQUES, UP_AXES
from bake.parallel import default_threads, even_spans, run_spans
from bake.raster import camera_samples
from bake.raycast import THREAD_CHUNK, Scene, build_scene, cast
from bake.tangents import CornerTangents, frame_at

__all__ = [
    "TECHNIQUES",
    "UP_AXES",
    "Camera",
    "Light",
    "Render",
    "ReliefMaps",
    "frame",
    "light_from",
    "light_for_view",
    "load_relief_maps",
    "render",
    "render_relief",
    "sample_bilinear",
    "displaced_mesh",
    "with_low",
    "views_around",
]

# Blinn-Phong material: grey, a little ambient so unlit sides keep their silhouette.
ALBEDO = 0.8
AMBIENT = 0.06
SPECULAR = 0.25
SHININESS = 32.0

# Parallax occlusion: steps at grazing and at normal incidence (Tatarchuk's 50 and 8).
POM_MAX_STEPS, POM_MIN_STEPS = 50, 8
POM_SHADOW_STEPS = 16
# Below this cosine of the view angle the parallax offset stops growing.
GRAZING_COSINE = 0.1


@dataclass(frozen=True, slots=True)
class Camera:
    eye: NDArray[np.float64]  # (3,)
    forward: NDArray[np.float64]  # (3,) unit, towards the target
    right: NDArray[np.float64]  # (3,) unit
    up: NDArray[np.float64]  # (3,) unit
    tan_half_fov: float
    size_px: int


@dataclass(frozen=True, slots=True)
class Light:
    direction: NDArray[np.float64]  # (3,) unit, from the surface towards the light
    intensity: float = 1.0


@dataclass(frozen=True, slots=True)
class Render:
    rgb: NDArray[np.float32]  # (S, S, 3) linear, in [0, 1], row 0 on top
    mask: NDArray[np.bool_]  # (S, S) pixels where at least one sample hit the mesh


@dataclass(frozen=True, slots=True)
class ReliefMaps:
    """What the relief techniques read from a bake folder: `maps.normal_ts` and the like read
    `images` (None for a map the bake does not have)."""

    low: Mesh  # with uvs and the normals the maps were baked with
    tangents: CornerTangents
    images: dict[str, NDArray[np.float32]]  # by map kind, as baked: unit vectors (S, S, 3), heights (S, S)
    height_range: tuple[float, float]
    bounds: tuple[NDArray[np.float64], NDArray[np.float64]]  # the dense mesh's box

    def __getattr__(self, name: str) -> Any:
        if name in MAP_KINDS:
            return self.images.get(name)
        raise AttributeError(f"'ReliefMaps' object has no attribute {name!r}")


def _direction(azimuth_deg: float, elevation_deg: float, up: str = "y") -> NDArray[np.float64]:
    """Unit vector toward (azimuth, elevation): elevation above the plane normal to `up`;
    azimuth 0 is the front (+Z) with +Y up, +X with +Z up, and grows counter-clockwise seen
    from above (toward +X, resp. +Y)."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    if up == "y":
        return np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    if up == "z":
        return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    raise ValueError(f"`up`: expected one of {', '.join(UP_AXES)}, found {up!r}")


def views_around(count: int) -> list[tuple[float, float]]:
    """`count` (azimuth, elevation) views in degrees, evenly around the mesh, 25 degrees up."""
    return [(30.0 + 360.0 * i / count, 25.0) for i in range(count)]


def frame(
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    *,
    azimuth_deg: float = 30.0,
    elevation_deg: float = 20.0,
    size_px: int = 1024,
    fov_deg: float = 30.0,
    up: str = "y",
) -> Camera:
    """Perspective camera looking at the box (lo, hi) from (azimuth, elevation) about the `up`
    axis ("y" or "z"), that axis pointing up in the image.

    The eye is as near as lets every corner of the box project inside the view, so the same
    box and view always give the same camera, whatever mesh is drawn.
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre = 0.5 * (lo + hi)
    half = math.radians(fov_deg) / 2.0
    back = _direction(azimuth_deg, elevation_deg, up)
    forward = -back
    axis = UP_AXES.index(up) + 1
    world_up = np.eye(3)[axis] if abs(back[axis]) < 0.999 else np.eye(3)[3 - axis]
    right = np.cross(forward, world_up)
    right /= np.linalg.norm(right)
    image_up = np.cross(right, forward)
    # Near enough that the box fills the view: every corner projects inside it, with 4% margin.
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - centre
    spread = np.maximum(np.abs(corners @ right), np.abs(corners @ image_up))
    distance = float(np.max(spread / (math.tan(half) / 1.04) + corners @ back))
    eye = centre + back * max(distance, 1e-9)
    return Camera(eye, forward, right, image_up, math.tan(half), int(size_px))


def light_from(azimuth_deg: float, elevation_deg: float, intensity: float = 1.0, up: str = "y") -> Light:
    """A directional light from (azimuth, elevation) in degrees about the `up` axis."""
    return Light(_direction(azimuth_deg, elevation_deg, up), intensity)


def light_for_view(azimuth_deg: float, elevation_deg: float) -> tuple[float, float]:
    """The default light of a view, (azimuth, elevation) in degrees: 40 degrees round and 25
    above the camera (at most 89), so relief casts visible shading toward the viewer."""
    return azimuth_deg + 40.0, min(elevation_deg + 25.0, 89.0)


@numba.njit(nogil=True, cache=True)
def _bilinear(image: NDArray[Any], uv: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """`sample_bilinear`'s lookups: the 2 x 2 texels about each uv (clamped at the border),
    weighted by their distances, into (P, C) `out`."""
    h, w, channels = image.shape
    for i in range(uv.shape[0]):
        x = min(max(uv[i, 0] * h - 0.5, 0.0), w - 1.0)
        y = min(max((1.0 - uv[i, 1]) * h - 0.5, 0.0), h - 1.0)
        if math.isnan(x) or math.isnan(y):  # no texel to read: NaN, not an index out of range
            out[i, :] = math.nan
            continue
        x0 = min(int(math.floor(x)), w - 2) if w > 1 else 0
        y0 = min(int(math.floor(y)), h - 2) if h > 1 else 0
        fx, fy = x - x0, y - y0
        x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
        for c in range(channels):
            top = image[y0, x0, c] * (1 - fx) + image[y0, x1, c] * fx
            bottom = image[y1, x0, c] * (1 - fx) + image[y1, x1, c] * fx
            out[i, c] = top * (1 - fy) + bottom * fy


def _on_every_core(count: int, work: Callable[[int, int], None]) -> None:
    """`work(a, b)` over [0, count) in spans, on every core: the numba kernels below write rows
    a to b of their outputs and release the GIL."""
    run_spans(work, even_spans(count, THREAD_CHUNK), threads=default_threads())


def sample_bilinear(image: NDArray[np.floating], uv: NDArray[np.float64]) -> NDArray[np.float64]:
    """(P, C) bilinear lookups of an (S, N * S[, C]) image at (P, 2) uvs, clamped at the border.
    N > 1 is UDIM tiles side by side (`join_tiles`): u in [k, k + 1] is tile k's square. In
    numba on every core: numpy's gathers were 15 s of the armadillo's LOD chain."""
    img = image if image.ndim == 3 else image[:, :, None]
    uv = np.ascontiguousarray(uv, dtype=np.float64)
    out = np.zeros((len(uv), img.shape[2]))
    _on_every_core(len(uv), lambda a, b: _bilinear(img, uv[a:b], out[a:b]))
    return out


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """(P, 3) rows over their lengths (at least 1e-300), as `v / np.maximum(np.linalg.norm(v,
    axis=-1, keepdims=True), 1e-300)` computes them, to the bit, in numba on every core (numpy's
    took 0.32 s a call on a 2048 px render's 5.8M samples)."""
    rows = np.ascontiguousarray(v, np.float64)
    out = np.zeros_like(rows)
    _on_every_core(len(rows), lambda a, b: _unit_rows(rows, out, a, b))
    return out


@numba.njit(nogil=True, cache=True)
def _unit_rows(v: NDArray[np.float64], out: NDArray[np.float64], a: int, b: int) -> None:
    """Rows a to b: each over sqrt((x * x + y * y) + z * z), numpy's order; np.maximum's NaN kept."""
    for j in range(a, b):
        x, y, z = v[j, 0], v[j, 1], v[j, 2]
        length = math.sqrt((x * x + y * y) + z * z)
        if not (length >= 1e-300 or math.isnan(length)):
            length = 1e-300
        out[j, 0], out[j, 1], out[j, 2] = x / length, y / length, z / length


def _dot(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.einsum("ij,ij->i", a, b)


@dataclass(frozen=True, slots=True)
class _Surface:
    """The G-buffer of the samples that hit: one row per hit."""

    index: NDArray[np.int64]  # (P,) sample index into the ray list
    face: NDArray[np.int64]  # (P,)
    weights: NDArray[np.float64]  # (P, 3) barycentrics of the face's corners
    position: NDArray[np.float64]  # (P, 3)
    view: NDArray[np.float64]  # (P, 3) unit, towards the eye
    normal: NDArray[np.float64]  # (P, 3) interpolated vertex normal, not renormalised
    back: NDArray[np.bool_]  # (P,) the face is seen from behind (through a hole): light both sides


@numba.njit(nogil=True, cache=True, inline="always")
def _camera_direction(
    i: int,
    forward: NDArray[np.float64],
    right: NDArray[np.float64],
    up: NDArray[np.float64],
    tan_half_fov: float,
    size: int,
    k: int,
) -> tuple[np.float32, np.float32, np.float32]:
    """The unit direction (float32) of camera sample i: pixel by pixel, row by row, the k * k
    samples of a pixel together, each at its sub-pixel centre."""
    q = i % k
    p = (i // k) % k
    col = (i // (k * k)) % size
    row = i // (k * k * size)
    # The sample's place on the image plane at unit distance, (2 (column + sub) / S - 1) tan(fov / 2).
    x = (2.0 * (col + (q + 0.5) / k) / size - 1.0) * tan_half_fov
    y = (1.0 - 2.0 * (row + (p + 0.5) / k) / size) * tan_half_fov
    dx = forward[0] + x * right[0] + y * up[0]
    dy = forward[1] + x * right[1] + y * up[1]
    dz = forward[2] + x * right[2] + y * up[2]
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    return np.float32(dx / length), np.float32(dy / length), np.float32(dz / length)


@numba.njit(nogil=True, cache=True)
def _trace_camera_packets(
    call: Any,
    handle: int,
    eye: NDArray[np.float64],
    forward: NDArray[np.float64],
    right: NDArray[np.float64],
    up: NDArray[np.float64],
    tan_half_fov: float,
    size: int,
    per_side: int,
    start: int,
    stop: int,
    half: NDArray[np.float64],
    face: NDArray[np.int32],
    u: NDArray[np.float32],
    v: NDArray[np.float32],
) -> None:
    """Samples [start, stop) of the camera's S * S * k * k rays (pixel by pixel, row by row, the
    k * k samples of a pixel together, each at its sub-pixel centre), each made and traced as
    it comes (the eye given less the scene's centre): the mesh face hit (-1 for none) and its
    barycentrics, as `cast` answers them, without (R, 3) arrays of rays and their float64
    temporaries. A ray that misses the box [-half, half] about the scene's centre (a margin
    wider than the mesh's) is not handed to Embree: it cannot hit. Rays go to Embree PACKET
    at a time (rtcIntersect16): neighbouring samples of a row of pixels."""
    f, w, valid = packet_words()
    o = (np.float32(eye[0]), np.float32(eye[1]), np.float32(eye[2]))
    far = np.float32(np.finfo(np.float32).max)
    k = per_side
    for first in range(start, stop, PACKET):
        count = min(PACKET, stop - first)
        live = 0
        for lane in range(PACKET):
            valid[lane] = 0
            if lane >= count:
                continue
            i = first + lane
            d = _camera_direction(i, forward, right, up, tan_half_fov, size, k)
            face[i], u[i], v[i] = -1, 0.0, 0.0
            if _meets_box(o, d, half):
                set_packet_ray(f, w, lane, o, d, far)
                valid[lane] = -1
                live += 1
        if live == 0:
            continue
        intersect_packet(call, handle, f, valid)
        for lane in range(count):
            if valid[lane]:
                prim, _, hu, hv, _, _, _ = packet_hit(f, w, lane)
                if prim >= 0:
                    face[first + lane], u[first + lane], v[first + lane] = prim, hu, hv


@numba.njit(nogil=True, cache=True, inline="always")
def _meets_box(o: tuple[float, float, float], d: tuple[float, float, float], half: NDArray[np.float64]) -> bool:
    """Whether the ray from `o` along `d` (t >= 0) meets the box [-half, half] (slabs)."""
    near, far = 0.0, np.inf
    for t in range(3):
        origin, direction = float(o[t]), float(d[t])
        if direction == 0.0:
            if abs(origin) > half[t]:
                return False
            continue
        a, b = (-half[t] - origin) / direction, (half[t] - origin) / direction
        near, far = max(near, min(a, b)), min(far, max(a, b))
    return near <= far


@numba.njit(nogil=True, cache=True)
def _surface_at(
    hit_face: NDArray[np.int64],
    hit_u: NDArray[np.float64],
    hit_v: NDArray[np.float64],
    positions: NDArray[np.float64],
    faces: NDArray[np.int64],
    normals: NDArray[np.float64],
    eye: NDArray[np.float64],
    weights: NDArray[np.float64],
    position: NDArray[np.float64],
    normal: NDArray[np.float64],
    view: NDArray[np.float64],
    back: NDArray[np.bool_],
) -> None:
    """The G-buffer of each hit (`_Surface`'s rows), in the order of numpy's sums over corners."""
    for j in range(hit_face.shape[0]):
        g = hit_face[j]
        a, b, c = faces[g, 0], faces[g, 1], faces[g, 2]
        w0, w1, w2 = 1.0 - hit_u[j] - hit_v[j], hit_u[j], hit_v[j]
        weights[j, 0], weights[j, 1], weights[j, 2] = w0, w1, w2
        for t in range(3):
            position[j, t] = positions[a, t] * w0 + positions[b, t] * w1 + positions[c, t] * w2
            normal[j, t] = normals[a, t] * w0 + normals[b, t] * w1 + normals[c, t] * w2
        vx, vy, vz = eye[0] - position[j, 0], eye[1] - position[j, 1], eye[2] - position[j, 2]
        length = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-300)
        view[j, 0], view[j, 1], view[j, 2] = vx / length, vy / length, vz / length
        # A back face seen through a hole is lit as its front side. The test is on the face's
        # own normal: near a silhouette the smooth normal may face away while the face does not.
        nx, ny, nz = face_cross(positions, a, b, c)
        back[j] = nx * view[j, 0] + ny * view[j, 1] + nz * view[j, 2] < 0


def _trace_camera(
    scene: Scene, camera: Camera, per_side: int, face: NDArray[np.int32], u: NDArray[np.float32], v: NDArray[np.float32]
) -> None:
    """The camera's rays traced: the face each sample's ray hits first (-1 for none) and its u, v."""
    call, handle = scene.embree.packet_kernel()
    eye = np.asarray(camera.eye, np.float64) - scene.centre
    args = (camera.forward, camera.right, camera.up, float(camera.tan_half_fov), camera.size_px, per_side)
    # The scene's box with a margin far wider than float32's rounding: on the armadillo's views
    # 42-48 % of the rays miss it and no longer reach Embree (its dense render at 2048 px and 4
    # samples: 0.87 s instead of 1.00).
    half = scene.half * (1 + 1e-3) + 2e-6 * float(scene.half.max())
    # In packets of 16 neighbouring samples: the armadillo's dense view at 2048 px and 4 samples
    # traced in 0.372-0.383 s against 0.453-0.463 s a ray at a time (tests/test_render.py), the whole
    # render 0.633-0.656 s against 0.712-0.724 s (one process, alternating); the hits the same.
    _on_every_core(len(face), lambda a, b: _trace_camera_packets(call, handle, eye, *args, a, b, half, face, u, v))


def _gbuffer(mesh: Mesh, camera: Camera, per_side: int, scene: Scene | None = None) -> _Surface:
    """The face each camera sample sees and the G-buffer of those points, in numba on every
    core: rasterised (bake.raster; the armadillo's 5,405-face level at 2048 px and 4 samples in
    0.11 s where Embree's camera rays took 1.13 s, the dense mesh's view 0.15 s against 0.81,
    the same faces at all but 43 and 174 of the 16.8M samples, hits within 0.23 px), or where
    the mesh reaches behind the eye, traced (`scene`, built here when not given). The numpy
    version (rays as (R, 3) float64 arrays, `cast`, sums over corners) took 100 s of the
    armadillo's 228 s LOD chain, three quarters of it in numpy's temporaries."""
    assert mesh.normals is not None
    eye_world = np.asarray(camera.eye, np.float64)
    args = (camera.forward, camera.right, camera.up, float(camera.tan_half_fov), camera.size_px, per_side)
    drawn = camera_samples(mesh.positions, mesh.faces, eye_world, *args)
    if drawn is None:
        total = camera.size_px * camera.size_px * per_side * per_side
        # Embree's own widths (int32 faces, float32 barycentrics): at 2048 px and 4 samples,
        # 200 MB to write instead of 400.
        drawn = np.zeros(total, np.int32), np.zeros(total, np.float32), np.zeros(total, np.float32)
        _trace_camera(build_scene(mesh) if scene is None else scene, camera, per_side, *drawn)
    face, u, v = drawn
    index = np.flatnonzero(face >= 0)
    hits = len(index)
    weights, position, normal, view = (np.zeros((hits, 3)) for _ in range(4))
    back = np.zeros(hits, np.bool_)
    hit_face, hit_u, hit_v = face[index].astype(np.int64), u[index].astype(np.float64), v[index].astype(np.float64)
    arrays = (weights, position, normal, view, back)
    _on_every_core(
        hits,
        lambda a, b: _surface_at(
            hit_face[a:b], hit_u[a:b], hit_v[a:b], mesh.positions, mesh.faces, mesh.normals, eye_world,
            *(x[a:b] for x in arrays),
        ),
    )  # fmt: skip
    return _Surface(index, hit_face, weights, position, view, normal, back)


def _blinn_phong(
    n_dot_l: list[NDArray[np.float64]],
    n_dot_h: list[NDArray[np.float64]],
    lights: list[Light],
    shadow: list[NDArray[np.float64]] | None = None,
    albedo: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """(P,) grey level from the cosines of each light (lists in light order), with the grey
    ALBEDO; or (P, 3) linear colour with a (P, 3) `albedo` (the surface's base colour). In
    numba on every core, a pass per light over the output, numpy's arithmetic in its order
    (its pow differs from numpy's SIMD pow in the last bit at about 0.03 % of the values, the
    float32 renders the same). Alternating in one process, the armadillo at 2048 px and 4
    samples: a level's normal_ts render 0.535-0.598 s against 0.697-0.770 s with numpy, the
    dense render 0.598-0.609 s against 0.604-0.625 s. (A first version, its light terms
    stacked into new (L, P) arrays, was slower than numpy inside a render.)"""
    count = len(n_dot_l[0])
    out = np.zeros(count) if albedo is None else np.zeros((count, 3))
    rows = out.reshape(count, 1 if albedo is None else 3)
    colour = np.zeros((0, 3)) if albedo is None else np.ascontiguousarray(albedo, np.float64)
    none = np.zeros(0)
    for i, light in enumerate(lights):
        nl, nh = np.ascontiguousarray(n_dot_l[i], np.float64), np.ascontiguousarray(n_dot_h[i], np.float64)
        lit = none if shadow is None else np.ascontiguousarray(shadow[i], np.float64)
        args = (float(light.intensity), ALBEDO, AMBIENT, SPECULAR, SHININESS, i == 0)

        def rows_of(a: int, b: int, nl: Any = nl, nh: Any = nh, lit: Any = lit, args: Any = args) -> None:
            _light_rows(nl[a:b], nh[a:b], lit[a:b], colour[a:b], *args, rows[a:b])

        _on_every_core(count, rows_of)
    return out


@numba.njit(nogil=True, cache=True)
def _light_rows(
    nl: NDArray[np.float64],
    nh: NDArray[np.float64],
    shadow: NDArray[np.float64],
    albedo: NDArray[np.float64],
    intensity: float,
    grey: float,
    ambient: float,
    specular: float,
    shininess: float,
    first: bool,
    out: NDArray[np.float64],
) -> None:
    """One light's Blinn-Phong term added to `out` (P, 1) grey or (P, 3), which the first light
    starts at the ambient term; `shadow` (P,) or empty for none, `albedo` (P, 3) or empty for
    the grey `grey`. np.maximum(x, 0): x where x >= 0 or x is NaN."""
    for j in range(nl.shape[0]):
        lit = nl[j] if nl[j] >= 0.0 or math.isnan(nl[j]) else 0.0
        spec = 0.0
        if lit > 0:
            half = nh[j] if nh[j] >= 0.0 or math.isnan(nh[j]) else 0.0
            spec = half**shininess
        for c in range(out.shape[1]):
            diffuse = albedo[j, c] if albedo.shape[0] else grey
            term = intensity * (diffuse * lit + specular * spec)
            if shadow.shape[0]:
                term = term * shadow[j]
            out[j, c] = (0.0 + ambient * diffuse if first else out[j, c]) + term


def _shade_world(
    normal: NDArray[np.float64],
    surface: "_Surface",
    lights: list[Light],
    shadow: list[NDArray[np.float64]] | None = None,
    albedo: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Blinn-Phong with world-space normals; back faces are lit as their front side."""
    n = np.where(surface.back[:, None], -1.0, 1.0) * _unit(normal)
    view = surface.view
    nl = [n @ light.direction for light in lights]
    nh = [_dot(n, _unit(view + light.direction)) for light in lights]
    return _blinn_phong(nl, nh, lights, shadow, albedo)


def _shadow_rays(scene: Scene, surface: _Surface, lights: list[Light], diag: float) -> list[NDArray[np.float64]]:
    """1 where the light reaches the point, 0 where the mesh blocks it."""
    out = []
    side = np.where(surface.back[:, None], -1.0, 1.0)
    start = surface.position + side * _unit(surface.normal) * (1e-4 * diag)
    for light in lights:
        d = np.broadcast_to(light.direction, start.shape)
        hits = cast(scene, start, d, max_distance=4.0 * diag)
        out.append((hits.face < 0).astype(np.float64))
    return out


@numba.njit(nogil=True, cache=True)
def _pixel_means(
    index: NDArray[np.int64],
    values: NDArray[np.float64],
    kk: int,
    rgb: NDArray[np.float32],
    mask: NDArray[np.bool_],
    first_pixel: int,
    end_pixel: int,
    j: int,
) -> None:
    """Each pixel's mean of its kk samples' values clipped to [0, 1] ((P, C), at the samples
    `index` lists in order, from row `j` on; a miss counts 0), summed in sample order (numpy's
    order up to 8 samples per pixel; beyond, numpy sums pairwise, within an ulp of this), into
    (S * S, 3) `rgb` over pixels [first_pixel, end_pixel), a grey value (C = 1) in all three;
    `mask` where a sample hit."""
    channels = values.shape[1]
    acc = np.zeros(channels)
    for pixel in range(first_pixel, end_pixel):
        for q in range(kk):
            hit = j < index.shape[0] and index[j] == pixel * kk + q
            for c in range(channels):
                v = min(max(values[j, c], 0.0), 1.0) if hit else 0.0
                acc[c] = v if q == 0 else acc[c] + v
            if hit:
                mask[pixel] = True
                j += 1
        for c in range(3):
            rgb[pixel, c] = np.float32(acc[min(c, channels - 1)] / kk)


def _resolve(values: NDArray[np.float64], surface: _Surface, camera: Camera, per_side: int) -> Render:
    """Average the samples of each pixel (grey (P,) or colour (P, 3)); pixels whose samples
    missed are black. In numba: numpy's full-size arrays of every sample were 10 s of the
    armadillo's LOD chain."""
    s, kk = camera.size_px, per_side * per_side
    rgb = np.zeros((s * s, 3), np.float32)
    mask = np.zeros(s * s, np.bool_)
    table = np.ascontiguousarray(values[:, None] if values.ndim == 1 else values, dtype=np.float64)
    index = np.ascontiguousarray(surface.index, dtype=np.int64)
    # Spans of pixels on every core, each from its first sample's row (the armadillo's dense
    # render at 2048 px, 4 samples: 0.643-0.655 s against 0.678-0.686 s on one core, alternating
    # in one process).
    _on_every_core(
        s * s,
        lambda a, b: _pixel_means(index, table, kk, rgb, mask, a, b, int(np.searchsorted(index, a * kk))),
    )
    return Render(rgb=rgb.reshape(s, s, 3), mask=mask.reshape(s, s))


def render(
    mesh: Mesh,
    camera: Camera,
    lights: list[Light],
    *,
    samples: int = 1,
    shadows: bool = False,
    scene: Scene | None = None,
) -> Render:
    """`vertex`: the mesh with its interpolated (smooth) vertex normals, in its own colours
    (vertex colours, material factors and textures) where it has any, else grey."""
    mesh = with_smooth_normals(mesh)
    if shadows and scene is None:
        scene = build_scene(mesh)
    k = _per_side(samples)
    surface = _gbuffer(mesh, camera, k, scene)
    shadow = _shadow_rays(scene, surface, lights, diagonal(mesh)) if scene is not None and shadows else None
    albedo = surface_colour(mesh, surface.face, surface.weights)
    normal = _normal_mapped(mesh, surface)
    return _resolve(_shade_world(normal, surface, lights, shadow, albedo), surface, camera, k)


@numba.njit(nogil=True, cache=True, inline="always")
def _uv_at(
    uvs: NDArray[np.float64], faces: NDArray[np.int64], f: int, weights: NDArray[np.float64], j: int
) -> tuple[float, float]:
    """Face `f`'s uv at row `j` of the corner `weights`, summed over the corners in numpy's order."""
    i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
    w0, w1, w2 = weights[j, 0], weights[j, 1], weights[j, 2]
    return uvs[i0, 0] * w0 + uvs[i1, 0] * w1 + uvs[i2, 0] * w2, uvs[i0, 1] * w0 + uvs[i1, 1] * w1 + uvs[i2, 1] * w2


def _normal_mapped(mesh: Mesh, surface: _Surface) -> NDArray[np.float64]:
    """The surface's shading normals: its own normal maps applied where its materials have them
    (in its MikkTSpace frames, as the bake reads them), else the interpolated vertex normals.
    Texels and perturbation in numba on every core: NormalTangentTest at 2048 px and 4 samples a
    pixel took 2.98 s here in numpy (of a 4.3 s render), the same normals to the bit."""
    if mesh.uvs is None or mesh.face_material is None or not any("normal" in m.textures for m in mesh.materials):
        return surface.normal
    from bake.appearance import load_textures
    from bake.maps.surface import dense_frames, perturb

    textures = load_textures(mesh.materials, "normal")
    count = len(surface.face)
    face = np.ascontiguousarray(surface.face, np.int64)
    weights = np.ascontiguousarray(surface.weights, np.float64)
    faces = np.ascontiguousarray(mesh.faces, np.int64)
    uvs = np.ascontiguousarray(mesh.uvs, np.float64)
    material = np.ascontiguousarray(mesh.face_material, np.int64)
    normal_scale = np.array([m.normal_scale for m in mesh.materials], np.float64)
    texel, textured, scale = np.zeros((count, 4)), np.zeros(count, np.bool_), np.zeros(count)
    _on_every_core(
        count,
        lambda a, b: _normal_texels(
            face,
            weights,
            faces,
            uvs,
            material,
            textures.of_material,
            normal_scale,
            textures.texels,
            textures.levels,
            textures.level_count,
            texel,
            textured,
            scale,
            a,
            b,
        ),
    )
    frames = dense_frames(mesh)
    assert mesh.normals is not None
    hit_uv = np.ascontiguousarray(weights[:, 1:])
    normals = np.ascontiguousarray(mesh.normals, np.float64)
    out = np.zeros((count, 3))
    _on_every_core(
        count,
        lambda a, b: perturb(
            face[a:b],
            hit_uv[a:b],
            faces,
            normals,
            frames.tangent,
            frames.sign,
            texel[a:b],
            textured[a:b],
            scale[a:b],
            out[a:b],
        ),
    )
    return out


@numba.njit(nogil=True, cache=True)
def _normal_texels(
    face: NDArray[np.int64],
    weights: NDArray[np.float64],
    faces: NDArray[np.int64],
    uvs: NDArray[np.float64],
    material: NDArray[np.int64],
    of_material: NDArray[np.int64],
    normal_scale: NDArray[np.float64],
    texels: NDArray[np.float32],
    levels: NDArray[np.int64],
    level_count: NDArray[np.int64],
    texel: NDArray[np.float64],
    textured: NDArray[np.bool_],
    scale: NDArray[np.float64],
    a: int,
    b: int,
) -> None:
    """Rows a to b of the normal-map texel at each point (level 0, bilinear, at the uv summed over
    the corners in numpy's order), whether its material has a normal map, and the map's scale
    (1 without a material)."""
    value = np.zeros(4)
    spare = np.zeros(4)
    for j in range(a, b):
        f = face[j]
        m = material[f]
        t = of_material[m] if m >= 0 else -1
        scale[j] = normal_scale[m] if m >= 0 else 1.0
        textured[j] = t >= 0
        if t < 0:
            continue
        u, v = _uv_at(uvs, faces, f, weights, j)
        sample_trilinear(texels, levels, level_count[t], t, u, v, 0.0, value, spare)
        for k in range(4):
            texel[j, k] = value[k]


def surface_colour(
    mesh: Mesh, face: NDArray[np.int64], weights: NDArray[np.float64], textures: Any = None
) -> NDArray[np.float64] | None:
    """(P, 3) linear base colour of `mesh` at points given by face and (P, 3) weights: material
    factor x texture (bilinear at full resolution) x vertex colour, of those it has; None for
    a mesh with none of them. In numba on every core, point by point: the numpy form's gathers
    took 0.98 s for spot's 3.1M samples at 2048 px and 4 samples a pixel (2.16 s for the 5.8M of
    NormalTangentTest) and held 0.45 GB of temporaries; the same colours to the bit."""
    if mesh.colors is None and not mesh.materials:
        return None
    from bake.appearance import Textures, load_textures

    textured = bool(mesh.materials) and mesh.face_material is not None
    if not textured:  # no material drawn: the kernel reads no table (every point's material is -1)
        textures = Textures(
            np.zeros((0, 4), np.float32), np.zeros((0, 1, 3), np.int64), *(np.zeros(0, np.int64),) * 2, np.zeros((0, 4))
        )
    elif textures is None:
        textures = load_textures(mesh.materials)
    colors = np.zeros((0, 4)) if mesh.colors is None else np.ascontiguousarray(mesh.colors, np.float64)
    material = np.ascontiguousarray(mesh.face_material, np.int64) if textured else np.zeros(0, np.int64)
    uvs = np.ascontiguousarray(mesh.uvs, np.float64) if textured and mesh.uvs is not None else np.zeros((0, 2))
    faces = np.ascontiguousarray(mesh.faces, np.int64)
    face, weights = np.ascontiguousarray(face, np.int64), np.ascontiguousarray(weights, np.float64)
    out = np.zeros((len(face), 3))
    t = textures
    _on_every_core(
        len(face),
        lambda a, b: _colour_rows(
            face,
            weights,
            faces,
            colors,
            material,
            t.factor,
            t.of_material,
            t.texels,
            t.levels,
            t.level_count,
            uvs,
            out,
            a,
            b,
        ),
    )
    return out


@numba.njit(nogil=True, cache=True)
def _colour_rows(
    face: NDArray[np.int64],
    weights: NDArray[np.float64],
    faces: NDArray[np.int64],
    colors: NDArray[np.float64],
    material: NDArray[np.int64],
    factor: NDArray[np.float64],
    of_material: NDArray[np.int64],
    texels: NDArray[np.float32],
    levels: NDArray[np.int64],
    level_count: NDArray[np.int64],
    uvs: NDArray[np.float64],
    out: NDArray[np.float64],
    a: int,
    b: int,
) -> None:
    """`surface_colour`'s rows a to b (an empty `colors`, `material` or `uvs`: the mesh has
    none): 1, times the vertex colours summed over the corners, times the material's factor,
    times its texture's bilinear sample at level 0, in the order of numpy's operations."""
    colour = np.ones(4)
    value = np.zeros(4)
    spare = np.zeros(4)
    for j in range(a, b):
        f = face[j]
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        w0, w1, w2 = weights[j, 0], weights[j, 1], weights[j, 2]
        for k in range(4):
            colour[k] = 1.0
        if colors.shape[0]:
            for k in range(4):
                colour[k] *= colors[i0, k] * w0 + colors[i1, k] * w1 + colors[i2, k] * w2
        m = material[f] if material.shape[0] else -1
        if m >= 0:
            for k in range(4):
                colour[k] *= factor[m, k]
            t = of_material[m]
            if t >= 0 and uvs.shape[0]:
                u, v = _uv_at(uvs, faces, f, weights, j)
                sample_trilinear(texels, levels, level_count[t], t, u, v, 0.0, value, spare)
                for k in range(4):
                    colour[k] *= value[k]
        for k in range(3):
            out[j, k] = colour[k]


def _per_side(samples: int) -> int:
    k = math.isqrt(samples)
    if samples < 1 or k * k != samples:
        raise ValueError(f"`samples`: expected a square number, found {samples}")
    return k


@dataclass(frozen=True, slots=True)
class _Frame:
    """Per-sample texture frame of the low-poly."""

    uv: NDArray[np.float64]  # (P, 2)
    tangent: NDArray[np.float64]  # (P, 3) interpolated MikkTSpace tangent, not renormalised
    bitangent: NDArray[np.float64]  # (P, 3) sign * cross(N, T)
    normal: NDArray[np.float64]  # (P, 3) interpolated normal, not renormalised
    pu: NDArray[np.float64]  # (P, 3) dP/du of the face
    pv: NDArray[np.float64]  # (P, 3) dP/dv of the face


@numba.njit(nogil=True, cache=True)
def _frame_rows(
    face: NDArray[np.int64],
    weights: NDArray[np.float64],
    normal: NDArray[np.float64],
    positions: NDArray[np.float64],
    uvs: NDArray[np.float64],
    faces: NDArray[np.int64],
    corner_tangent: NDArray[np.float64],
    corner_sign: NDArray[np.float64],
    uv: NDArray[np.float64],
    tangent: NDArray[np.float64],
    bitangent: NDArray[np.float64],
    pu: NDArray[np.float64],
    pv: NDArray[np.float64],
) -> None:
    """`_Frame`'s rows: the uv, the MikkTSpace frame (`frame_at`) and dP/du, dP/dv from
    [e1 e2] = [Pu Pv] [duv1 duv2], in the order of numpy's sums over corners."""
    for j in range(face.shape[0]):
        f = face[j]
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        uv[j, 0], uv[j, 1] = _uv_at(uvs, faces, f, weights, j)
        frame = frame_at(corner_tangent, corner_sign, f, weights[j], normal[j, 0], normal[j, 1], normal[j, 2])
        d1u, d1v = uvs[b, 0] - uvs[a, 0], uvs[b, 1] - uvs[a, 1]
        d2u, d2v = uvs[c, 0] - uvs[a, 0], uvs[c, 1] - uvs[a, 1]
        det = d1u * d2v - d1v * d2u
        if not abs(det) > 1e-300:
            det = 1e-300
        for k in range(3):
            tangent[j, k], bitangent[j, k] = frame[k], frame[3 + k]
            e1, e2 = positions[b, k] - positions[a, k], positions[c, k] - positions[a, k]
            pu[j, k] = (e1 * d2v - e2 * d1v) / det
            pv[j, k] = (e2 * d1u - e1 * d2u) / det


def _texture_frame(low: Mesh, tangents: CornerTangents, surface: _Surface) -> _Frame:
    """The low-poly's texture frame at each hit, in numba on every core (in numpy, its (P, 3, 3)
    gathers were 30 s of the armadillo's LOD chain)."""
    assert low.uvs is not None
    hits = len(surface.face)
    uv = np.zeros((hits, 2))
    tangent, bitangent, pu, pv = (np.zeros((hits, 3)) for _ in range(4))
    corner_tangent = np.ascontiguousarray(tangents.tangent, dtype=np.float64)
    corner_sign = np.ascontiguousarray(tangents.sign, dtype=np.float64)
    rows = (uv, tangent, bitangent, pu, pv)
    _on_every_core(
        hits,
        lambda a, b: _frame_rows(
            surface.face[a:b], surface.weights[a:b], surface.normal[a:b], low.positions, low.uvs, low.faces,
            corner_tangent, corner_sign, *(x[a:b] for x in rows),
        ),
    )  # fmt: skip
    return _Frame(uv, tangent, bitangent, surface.normal, pu, pv)


def _tangent_offset_to_uv(frame_: _Frame, offset: NDArray[np.float64]) -> NDArray[np.float64]:
    """(P, 2) uv change whose surface displacement (Pu du + Pv dv) best matches `offset`."""
    a, b, c = _dot(frame_.pu, frame_.pu), _dot(frame_.pu, frame_.pv), _dot(frame_.pv, frame_.pv)
    r0, r1 = _dot(frame_.pu, offset), _dot(frame_.pv, offset)
    det = a * c - b * b
    det = np.where(np.abs(det) > 1e-300, det, 1e-300)
    return np.stack([(c * r0 - b * r1) / det, (a * r1 - b * r0) / det], axis=1)


def _need(maps: ReliefMaps, name: str) -> NDArray[np.float32]:
    image = getattr(maps, name)
    if image is None:
        raise MissingMapError(f"the bake has no {name} map (bake it with `maps` including {name})", name)
    return np.asarray(image)


def _normal_ts(
    maps: ReliefMaps,
    fr: _Frame,
    surface: _Surface,
    lights: list[Light],
    shadow: list[NDArray[np.float64]] | None,
    albedo: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    n_ts = sample_bilinear(_need(maps, "normal_ts"), fr.uv)
    directions = np.ascontiguousarray([light.direction for light in lights], dtype=np.float64).reshape(-1, 3)
    nl, nh = np.zeros((len(lights), len(n_ts))), np.zeros((len(lights), len(n_ts)))
    rows = (fr.tangent, fr.bitangent, fr.normal, surface.back, surface.view)
    _on_every_core(
        len(n_ts),
        lambda a, b: _tangent_cosines(n_ts[a:b], *(x[a:b] for x in rows), directions, nl[:, a:b], nh[:, a:b]),
    )
    return _blinn_phong(list(nl), list(nh), lights, shadow, albedo)


@numba.njit(nogil=True, cache=True)
def _tangent_cosines(
    n_ts: NDArray[np.float64],
    tangent: NDArray[np.float64],
    bitangent: NDArray[np.float64],
    normal: NDArray[np.float64],
    back: NDArray[np.bool_],
    view: NDArray[np.float64],
    directions: NDArray[np.float64],
    nl: NDArray[np.float64],
    nh: NDArray[np.float64],
) -> None:
    """n . L and n . H per light of the tangent-space map's normals (`_normal_ts`), in numba:
    the numpy version's (P, 3) temporaries were most of its time."""
    for j in range(n_ts.shape[0]):
        n0, n1, n2 = n_ts[j, 0], n_ts[j, 1], n_ts[j, 2]
        # M = [T B N]; the bake stored normalize(M^-1 n), so n is along M n_ts. Dot products
        # with L and H are taken in tangent space: n . L = n_ts . (M^T L) / |M n_ts|.
        mx = tangent[j, 0] * n0 + bitangent[j, 0] * n1 + normal[j, 0] * n2
        my = tangent[j, 1] * n0 + bitangent[j, 1] * n1 + normal[j, 1] * n2
        mz = tangent[j, 2] * n0 + bitangent[j, 2] * n1 + normal[j, 2] * n2
        # A back face is lit as its front side, as in _shade_world.
        length = max(math.sqrt(mx * mx + my * my + mz * mz), 1e-300) * (-1.0 if back[j] else 1.0)
        for k in range(directions.shape[0]):
            lx, ly, lz = directions[k, 0], directions[k, 1], directions[k, 2]
            hx, hy, hz = view[j, 0] + lx, view[j, 1] + ly, view[j, 2] + lz
            h_length = max(math.sqrt(hx * hx + hy * hy + hz * hz), 1e-300)
            hx, hy, hz = hx / h_length, hy / h_length, hz / h_length
            l_t = tangent[j, 0] * lx + tangent[j, 1] * ly + tangent[j, 2] * lz
            l_b = bitangent[j, 0] * lx + bitangent[j, 1] * ly + bitangent[j, 2] * lz
            l_n = normal[j, 0] * lx + normal[j, 1] * ly + normal[j, 2] * lz
            h_t = tangent[j, 0] * hx + tangent[j, 1] * hy + tangent[j, 2] * hz
            h_b = bitangent[j, 0] * hx + bitangent[j, 1] * hy + bitangent[j, 2] * hz
            h_n = normal[j, 0] * hx + normal[j, 1] * hy + normal[j, 2] * hz
            nl[k, j] = (n0 * l_t + n1 * l_b + n2 * l_n) / length
            nh[k, j] = (n0 * h_t + n1 * h_b + n2 * h_n) / length


def _bump_normal(maps: ReliefMaps, fr: _Frame, uv: NDArray[np.float64]) -> NDArray[np.float64]:
    """Blinn's perturbed normal: (Pu + h_u N) x (Pv + h_v N), oriented like N.

    The base is the flat face's Pu x Pv, not the smooth normal: the height was measured from
    the flat face, so its gradient already holds the difference between the two.
    """
    height = _need(maps, "height")
    step = 1.0 / height.shape[0]
    du, dv = np.array([step, 0.0]), np.array([0.0, step])
    h_u = (sample_bilinear(height, uv + du) - sample_bilinear(height, uv - du))[:, 0] / (2 * step)
    h_v = (sample_bilinear(height, uv + dv) - sample_bilinear(height, uv - dv))[:, 0] / (2 * step)
    n = _unit(fr.normal)
    cross = np.cross(fr.pu, fr.pv)
    s = np.where(_dot(cross, n) < 0, -1.0, 1.0)[:, None]
    return s * (cross + h_u[:, None] * np.cross(n, fr.pv) + h_v[:, None] * np.cross(fr.pu, n))


def _tangential(v: NDArray[np.float64], n: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Component of v in the tangent plane of unit n, and the cosine v . n (kept off zero)."""
    cos = _dot(v, n)
    return v - cos[:, None] * n, np.maximum(cos, GRAZING_COSINE)


def _parallax_uv(maps: ReliefMaps, fr: _Frame, surface: _Surface) -> NDArray[np.float64]:
    """Kaneko's offset with Welsh's limit: uv + h * V_tangential (no division by V . N)."""
    height = _need(maps, "height")
    h = sample_bilinear(height, fr.uv)[:, 0]
    v_tan, _ = _tangential(surface.view, _unit(fr.normal))
    return fr.uv + _tangent_offset_to_uv(fr, h[:, None] * v_tan)


def _pom(
    maps: ReliefMaps, fr: _Frame, surface: _Surface, lights: list[Light]
) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
    """uv where the view ray meets the height field, and a 0..1 light factor per light (none
    for an empty `lights`: no self-shadowing)."""
    height = _need(maps, "height")
    lo, hi = maps.height_range
    n = _unit(fr.normal)
    v_tan, v_cos = _tangential(surface.view, n)
    # Over a height H above the base point, the eye ray lies H * V_tan / (V . N) towards the eye.
    per_height = _tangent_offset_to_uv(fr, v_tan / v_cos[:, None])
    steps = np.round(POM_MAX_STEPS + (POM_MIN_STEPS - POM_MAX_STEPS) * np.clip(v_cos, 0, 1)).astype(np.int64)
    p = len(steps)
    prev_ray = np.full(p, hi)
    prev_gap = hi - sample_bilinear(height, fr.uv + per_height * hi)[:, 0]
    found_ray = np.full(p, lo)
    done = prev_gap <= 0
    found_ray[done] = hi
    for i in range(1, POM_MAX_STEPS + 1):
        active = ~done & (i <= steps)
        if not active.any():
            break
        ray = hi - (hi - lo) * i / steps[active]
        gap = ray - sample_bilinear(height, fr.uv[active] + per_height[active] * ray[:, None])[:, 0]
        crossed = gap <= 0
        idx = np.flatnonzero(active)
        # Linear refinement between the last step above and the first below the surface.
        pa, ga = prev_ray[idx], prev_gap[idx]
        t = np.where(crossed, ga / np.maximum(ga - gap, 1e-300), 0.0)
        found_ray[idx[crossed]] = (pa + t * (ray - pa))[crossed]
        done[idx[crossed]] = True
        prev_ray[idx], prev_gap[idx] = ray, gap
    uv = fr.uv + per_height * found_ray[:, None]
    factors = []
    for light in lights:
        l_dir = np.broadcast_to(light.direction, n.shape)
        l_tan, l_cos = _tangential(l_dir, n)
        toward = _tangent_offset_to_uv(fr, l_tan / l_cos[:, None])
        lit = np.ones(p)
        for j in range(1, POM_SHADOW_STEPS + 1):
            rise = (hi - found_ray) * j / POM_SHADOW_STEPS
            above = sample_bilinear(height, uv + toward * rise[:, None])[:, 0] > found_ray + rise + 1e-12
            lit[above] = 0.0
        # Facing away from the light is the shading's business, not the shadow's.
        factors.append(lit)
    return uv, factors


def render_relief(
    maps: ReliefMaps, technique: str, camera: Camera, lights: list[Light], *, samples: int = 1, shadows: bool = False
) -> Render:
    """The low-poly of a bake drawn with one technique of TECHNIQUES."""
    if technique not in TECHNIQUES:
        raise ValueError(f"`technique`: expected one of {', '.join(TECHNIQUES)}, found {technique!r}")
    k = _per_side(samples)
    low = maps.low
    if technique == "displace":
        mesh, source_face, source_weights = displaced_mesh(maps, camera)
        scene = build_scene(mesh) if shadows else None
        surface = _gbuffer(mesh, camera, k, scene)
        # Shade with the normal map read at the uv the tessellated point came from.
        w = (source_weights[surface.face] * surface.weights[:, :, None]).sum(axis=1)
        assert low.uvs is not None
        uv = (low.uvs[low.faces[source_face[surface.face]]] * w[:, :, None]).sum(axis=1)
        normal = sample_bilinear(_need(maps, "normal_os"), uv)
        shadow = _shadow_rays(scene, surface, lights, diagonal(mesh)) if scene is not None else None
        albedo = _baked_colour(maps, uv)
        return _resolve(_shade_world(normal, surface, lights, shadow, albedo), surface, camera, k)
    scene = build_scene(low) if shadows else None
    surface = _gbuffer(low, camera, k, scene)
    shadow = _shadow_rays(scene, surface, lights, diagonal(low)) if scene is not None else None
    if technique == "vertex":
        # With a baked colour: the colour at each vertex only, interpolated, as a level of detail
        # without baking would carry it.
        albedo = None
        if maps.base_color is not None and low.uvs is not None:
            at_vertices = sample_bilinear(maps.base_color, low.uvs)[:, :3]
            albedo = (at_vertices[low.faces[surface.face]] * surface.weights[:, :, None]).sum(axis=1)
        values = _shade_world(surface.normal, surface, lights, shadow, albedo)
        return _resolve(values, surface, camera, k)
    fr = _texture_frame(low, maps.tangents, surface)
    if technique == "normal_os":
        albedo = _baked_colour(maps, fr.uv)
        values = _shade_world(sample_bilinear(_need(maps, "normal_os"), fr.uv), surface, lights, shadow, albedo)
    elif technique == "normal_ts":
        values = _normal_ts(maps, fr, surface, lights, shadow, _baked_colour(maps, fr.uv))
    elif technique == "bump":
        values = _shade_world(_bump_normal(maps, fr, fr.uv), surface, lights, shadow, _baked_colour(maps, fr.uv))
    elif technique == "parallax":
        uv = _parallax_uv(maps, fr, surface)
        albedo = _baked_colour(maps, uv)
        values = _shade_world(sample_bilinear(_need(maps, "normal_os"), uv), surface, lights, shadow, albedo)
    else:
        # The height field's self-shadowing is a shadow like any other: drawn with `shadows` only,
        # as the dense mesh's own (against the unshadowed dense render, spot's POM at 2 % of its
        # faces was 2.96x closer than its vertex colours with it, 3.70x without).
        uv, self_shadow = _pom(maps, fr, surface, lights if shadow is not None else [])
        if shadow is not None:
            shadow = [a * b for a, b in zip(self_shadow, shadow, strict=True)]
        albedo = _baked_colour(maps, uv)
        values = _shade_world(sample_bilinear(_need(maps, "normal_os"), uv), surface, lights, shadow, albedo)
    return _resolve(values, surface, camera, k)


def _baked_colour(maps: ReliefMaps, uv: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """(P, 3) the bake's base colour at `uv` (linear), or None where it has none (grey)."""
    return None if maps.base_color is None else sample_bilinear(maps.base_color, uv)[:, :3]


# Tessellation aims at this many pixels per edge, and stops at this many faces.
DISPLACED_EDGE_PX = 2.0
MAX_DISPLACED_FACES = 1_000_000


def displaced_mesh(
    maps: ReliefMaps, camera: Camera, *, level: int | None = None
) -> tuple[Mesh, NDArray[np.int64], NDArray[np.float64]]:
    """The low-poly split uniformly until its mean edge covers about two pixels, moved by the height.

    Returns the mesh, the low-poly face of each new face, and (F', 3, 3) barycentrics of each new
    face's corners in that low-poly face.
    """
    low = maps.low
    height = _need(maps, "height")
    assert low.uvs is not None and low.normals is not None
    if level is None:
        p = low.positions[low.faces]
        edge = float(np.linalg.norm(p[:, 1] - p[:, 0], axis=1).mean())
        distance = float(np.linalg.norm(camera.eye - low.positions.mean(axis=0)))
        pixel = 2.0 * distance * camera.tan_half_fov / camera.size_px
        level = max(0, math.ceil(math.log2(max(edge / (DISPLACED_EDGE_PX * pixel), 1.0))))
        while level > 0 and low.face_count * 4**level > MAX_DISPLACED_FACES:
            level -= 1
    n = 2**level
    # Barycentric grid of one triangle split n times per edge: (i, j) with i + j <= n.
    ii, jj = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = ii + jj <= n
    gi, gj = ii[keep], jj[keep]
    lookup = -np.ones((n + 1, n + 1), np.int64)
    lookup[gi, gj] = np.arange(len(gi))
    tris = []
    for i in range(n):
        for j in range(n - i):
            tris.append((lookup[i, j], lookup[i + 1, j], lookup[i, j + 1]))
            if i + j < n - 1:
                tris.append((lookup[i + 1, j], lookup[i + 1, j + 1], lookup[i, j + 1]))
    local = np.array(tris, np.int64)
    grid_w = np.stack([n - gi - gj, gi, gj], axis=1) / n  # weights of corners 0, 1, 2
    f = low.face_count
    g = len(gi)
    corners = low.faces  # (F, 3)
    w = grid_w[None, :, :, None]  # (1, G, 3, 1)
    pos = (low.positions[corners][:, None, :, :] * w).sum(axis=2).reshape(-1, 3)
    nrm = _unit((low.normals[corners][:, None, :, :] * w).sum(axis=2).reshape(-1, 3))
    uv = (low.uvs[corners][:, None, :, :] * w).sum(axis=2).reshape(-1, 2)
    h = sample_bilinear(height, uv)[:, 0]
    faces = (local[None, :, :] + (np.arange(f) * g)[:, None, None]).reshape(-1, 3)
    # The normals only orient the surface (shading reads the normal map): the low-poly's will do.
    mesh = Mesh(positions=pos + nrm * h[:, None], faces=faces, normals=nrm)
    source = np.repeat(np.arange(f), len(local))
    weights = np.broadcast_to(grid_w[local][None], (f, len(local), 3, 3)).reshape(-1, 3, 3)
    return mesh, source, weights


def load_relief_maps(folder: str | Path, names: Iterable[str] | None = None) -> ReliefMaps:
    """Read a bake's output folder: manifest.json, low.obj and whichever maps it has (of `names`
    only, where given: a 2048 px folder's normal map alone decodes in a quarter of the time of all
    its maps)."""
    folder = Path(folder)
    manifest_path = folder / "manifest.json"
    if not manifest_path.is_file():
        raise BakeError(f"{folder}: no manifest.json (not a bake output folder)")
    manifest = json.loads(manifest_path.read_text())
    # Drawn in its baked maps: low.mtl's materials, which name them, are not read again.
    low = with_smooth_normals(replace(load_mesh(folder / "low.obj"), face_material=None, materials=()))
    if low.uvs is None:
        raise BakeError(f"{folder / 'low.obj'}: no texture coordinates")

    wanted = MAP_NAMES if names is None else tuple(n for n in MAP_NAMES if n in set(names))
    images = _decode_tiles(folder, manifest, int(manifest["settings"].get("tiles", 1)), wanted)
    lo, hi = manifest.get("height_range") or (0.0, 0.0)
    dense_box = manifest["inputs"]["dense"].get("bounds")
    box = (np.array(dense_box[0]), np.array(dense_box[1])) if dense_box else bounds(low.positions)
    assert low.normals is not None
    # The frames the bake used and low.glb ships.
    return ReliefMaps(low, low_poly_tangents(low), images, (float(lo), float(hi)), box)


def _decode_tiles(
    folder: Path, manifest: dict[str, Any], tiles: int, names: tuple[str, ...]
) -> dict[str, NDArray[np.float32]]:
    """The maps of `names` the folder has, as baked, by kind name; with UDIM tiles, each map's tiles side by
    side: each tile's files (`NAME.1001.png`, ...) are shown to the kinds' `decode` under their
    plain names in a folder of links, one per tile."""
    if tiles == 1:
        found = {name: kind_of(name).decode(folder, manifest) for name in names}
        return {name: image for name, image in found.items() if image is not None}
    parts: dict[str, list[NDArray[np.float32]]] = {name: [] for name in names}
    missing: set[str] = set()
    for k in range(tiles):
        with tempfile.TemporaryDirectory(prefix=".bake-tile.") as view:
            for file in folder.glob(f"*.{FIRST_TILE + k}.*"):
                stem, _, ext = file.name.rpartition(f".{FIRST_TILE + k}.")
                os.symlink(file.resolve(), Path(view) / f"{stem}.{ext}")
            for name in names:
                image = kind_of(name).decode(Path(view), manifest)
                if image is None:
                    missing.add(name)
                else:
                    parts[name].append(image)
    return {name: np.concatenate(tiled, axis=1) for name, tiled in parts.items() if name not in missing}


def with_low(maps: ReliefMaps, low: Mesh) -> ReliefMaps:
    """The same maps on another low-poly (tests)."""
    assert low.uvs is not None and low.normals is not None
    return replace(maps, low=low, tangents=low_poly_tangents(low))
