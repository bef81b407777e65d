"""What a map kind declares, for the bake driver, the writer and the renderer to share.

A kind is one module under bake/maps/ with a `KIND = MapKind(...)` and one line in
`bake.names.MAP_KINDS`. The driver traces each sample once and hands every requested kind the
same `Chunk` of hits; the kind adds them to its texel sums. The driver then takes each texel's
mean (renormalised for unit vectors), fills texels no ray covered with `fill`, and pads the
image outward; the kind says how the image is written (`encode`) and read back (`decode`).
"""

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.mesh import Mesh
from bake.tangents import CornerTangents

__all__ = ["Chunk", "SampleOptions", "Output", "MapKind", "EncodeOptions", "dense_normal_at", "shading_of"]


@dataclass(frozen=True, slots=True)
class SampleOptions:
    """What kinds that trace rays of their own are told (the same for every chunk of a bake)."""

    ao_rays: int = 16  # occlusion rays per sample
    ao_distance: float = 1.0  # object units: farther surfaces do not occlude
    diagonal: float = 1.0  # of the dense mesh's bounding box, for offsets off its surface
    size_px: int = 1  # the maps' side, and samples per texel side: a sample's footprint
    per_side: int = 1
    textures: Any = None  # slot -> bake.appearance.Textures of the dense mesh's materials, those the kinds read


@dataclass(frozen=True, slots=True)
class Chunk:
    """One worker's run of samples (whole texels) and what their rays found."""

    texel: NDArray[np.int64]  # (R,) each sample's row of the sums: its texel's slot among the chunk's texels
    low_face: NDArray[np.int64]  # (R,) low-poly face under the sample
    barycentric: NDArray[np.float64]  # (R, 3) the sample's weights in that face
    point: NDArray[np.float64]  # (R, 3) the sample on the low-poly
    normal: NDArray[np.float64]  # (R, 3) its unit interpolated low-poly normal
    hit_face: NDArray[np.int64]  # (R,) dense face hit, -1 for none
    signed: NDArray[np.float64]  # (R,) distance along `normal` to the hit, positive outward
    hit_uv: NDArray[np.float64]  # (R, 2) barycentrics of the hit's 2nd and 3rd vertex
    dense: Mesh  # with smooth normals: `dense_normal_at` reads the normal at a hit
    low: Mesh  # with uvs and smooth normals
    tangents: CornerTangents | None  # the low-poly's MikkTSpace frames, for kinds that need them
    scene: Any = None  # the dense mesh's bake.raycast.Scene, for kinds that trace rays (None: trace none)
    options: SampleOptions = field(default_factory=SampleOptions)
    first_sample: int = 0  # index of the chunk's first sample among the bake's: seeds per sample
    # (R, 3) the dense surface's shading normal at each hit, where its materials have normal
    # maps (bake.maps.surface.shading_normals); None: the smooth normal, `dense_normal_at`.
    shading_normal: NDArray[np.float64] | None = None
    # What each kind's `prepare` made once for the whole bake, by kind name (absent: none).
    prepared: dict[str, Any] = field(default_factory=dict)


@numba.njit(nogil=True, cache=True)
def dense_normal_at(
    g: int, u: float, v: float, dense_faces: NDArray[np.int64], dense_normals: NDArray[np.float64]
) -> tuple[float, float, float]:
    """The dense mesh's unit interpolated smooth normal on face `g` at barycentrics (u, v) of its
    2nd and 3rd vertex. Computed in each kernel that needs it rather than stored per sample: a
    (R, 3) array per chunk was 1.5 MB of fresh memory, 0.1 s of a 2048 px bake here."""
    a, b, c = dense_faces[g, 0], dense_faces[g, 1], dense_faces[g, 2]
    w0 = 1.0 - u - v
    dx = w0 * dense_normals[a, 0] + u * dense_normals[b, 0] + v * dense_normals[c, 0]
    dy = w0 * dense_normals[a, 1] + u * dense_normals[b, 1] + v * dense_normals[c, 1]
    dz = w0 * dense_normals[a, 2] + u * dense_normals[b, 2] + v * dense_normals[c, 2]
    length = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-300)
    return dx / length, dy / length, dz / length


def shading_of(chunk: Chunk) -> tuple[NDArray[np.float64], bool]:
    """The chunk's shading normals for a kernel, and whether it has them (a stand-in if not)."""
    if chunk.shading_normal is None:
        return np.zeros((1, 3)), False
    return chunk.shading_normal, True


@dataclass(frozen=True, slots=True)
class EncodeOptions:
    flip_green: bool = False  # DirectX tangent-space maps
    normal_bits: int = 16  # normal_ts.png: 16, or 8 dithered
    materials: tuple[Any, ...] = ()  # the dense mesh's bake.material.Material, for records that name them


@dataclass(frozen=True, slots=True)
class Output:
    """One file a map writes: its name, its manifest entry and what goes into it."""

    name: str  # file name in the bake folder
    record: dict[str, Any]  # the manifest's `outputs` entry
    pixels: NDArray[np.float32]
    # "png16" (scale and offset into [0, 1]), "exr" (`channels`), "png8colour" (sRGB, alpha
    # linear) or "png8" (linear)
    format: str
    scale: float = 1.0
    offset: float = 0.0
    channels: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class MapKind:
    name: str
    channels: int  # 3 for vectors, 1 for scalars
    fill: tuple[float, ...]  # texels no ray covered, and a unit mean that cancels to zero
    unit: bool  # unit vectors: texel means and padding are renormalised
    # Add the chunk's hits to `sums` (texels of the chunk, channels), float64, in sample order.
    accumulate: Callable[[Chunk, NDArray[np.float64]], None]
    # The files of the padded image; `covered` marks texels some ray reached.
    encode: Callable[[NDArray[np.float32], NDArray[np.bool_], EncodeOptions], list[Output]]
    # The image from a bake folder and its manifest, as baked (None when the folder lacks it).
    decode: Callable[[Path, dict[str, Any]], NDArray[np.float32] | None]
    needs_tangents: bool = False
    # Texels whose samples all missed take their samples' low-poly value instead of `fill`: "normal"
    # (the unit interpolated normal, as normal_ts's flat fill means) or "point" (the surface
    # point, as height's 0 means); None: `fill`.
    fill_from: str | None = None
    # Its texels are labels, never blends (material_id): the padding copies a neighbour's label
    # (the most common among its filled neighbours) instead of their mean.
    labels: bool = False
    # It casts occlusion rays (`bake.maps.ao.occlusion_batches`): the bake builds their scene.
    occludes: bool = False
    # The dense materials' texture slots it reads (bake.material.TEXTURE_SLOTS): the driver loads
    # them into `SampleOptions.textures`. It bakes from the first; the others refine it.
    slots: tuple[str, ...] = ()
    # The slots are read where the dense mesh has them, and the map bakes without them too (the
    # dense mesh's own normal map, in the normal maps).
    optional_slots: bool = False
    # Top-level manifest entries the kind adds (the height map's range), from the unpadded image.
    summary: Callable[[NDArray[np.float32], NDArray[np.bool_]], dict[str, Any]] = field(
        default=lambda image, covered: {}
    )
    # Work done once per bake, before any ray, from the dense mesh (with smooth normals) and the
    # options (per-vertex curvature of the dense mesh, say); `accumulate` finds the result in
    # `chunk.prepared[name]`. None: nothing to prepare.
    prepare: Callable[[Mesh, SampleOptions], Any] | None = None
