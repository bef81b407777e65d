"""Thickness: at each sample's dense hit, how far the dense mesh reaches behind it, measured along
the inverted dense normal and averaged over a cone of rays into the surface, object units.

Per hit, `ao_rays` rays (Embree's nearest-hit query) leave the surface inward, set off behind the
face's plane by the `ao` map's OFFSET of the diagonal; their directions fill a cone of half-angle
CONE_DEG about -n (n the dense smooth normal), cosine-weighted inside it, from the same
Hammersley set and per-sample rotation as `ao` (bake.maps.ao), so the map is deterministic for
any chunking or thread count. A direction above the face's plane (the smooth normal tilts past
it) is mirrored below it.

Each ray contributes the component of its hit distance along -n, `distance * cos(angle to -n)`:
a slab of width w gives w for every ray, not w / cos; a sphere of radius R gives 2 R cos^2, whose
mean over the cone is R (2 - sin^2 CONE_DEG) = 1.75 R. A ray that meets nothing within the
dense mesh's bounding-box diagonal (an open mesh, a hole) counts as the whole diagonal. The map
is the mean over the rays and over the texel's samples.

Written twice: `thickness.exr` (32-bit float, channel Y, object units) and `thickness.png`
(16-bit linear grey, value / the largest covered value, so 1 = thickest, 0 = thin; Substance's
convention with its "auto normalize", black thin and white thick); 0 beyond the padding.
"""

import math
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from bake.maps.ao import BATCH, OFFSET, _hash01, _radical_inverse
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output, dense_normal_at
from bake.maps.unit import read_scalar

EXR_ENCODING = (
    "32-bit float, object units: mean over a cone of rays into the surface of the hit distance "
    "projected on the inverted dense normal; a ray that meets nothing counts as the dense diagonal"
)
PNG_ENCODING = "16-bit linear grey, value = thickness / range[1]: 0 thin, 1 the thickest covered texel"
# Half-angle of the cone of rays about -n. Wide enough to average over the far wall's local
# relief, narrow enough that no ray runs along a thin part instead of across it (at 30 deg a ray
# travels at most 1.15 times the width of a slab).
CONE_DEG = 30.0


@numba.njit(nogil=True, cache=True)
def _inward_rays(
    picked: NDArray[np.int64],
    first_sample: int,
    hit_face: NDArray[np.int64],
    hit_uv: NDArray[np.float64],
    positions: NDArray[np.float64],
    faces: NDArray[np.int64],
    normals: NDArray[np.float64],
    centre: NDArray[np.float64],
    offset: float,
    rays: int,
    sin_cone: float,
    origin: NDArray[np.float32],
    direction: NDArray[np.float32],
    cosine: NDArray[np.float64],
) -> None:
    """`rays` origins and directions per picked sample (Embree-centred float32), and each ray's
    cosine to the inverted dense normal."""
    for j in range(picked.shape[0]):
        i = picked[j]
        g = hit_face[i]
        u, v = hit_uv[i, 0], hit_uv[i, 1]
        a, b, c = faces[g, 0], faces[g, 1], faces[g, 2]
        e1 = positions[b] - positions[a]
        e2 = positions[c] - positions[a]
        gx = e1[1] * e2[2] - e1[2] * e2[1]
        gy = e1[2] * e2[0] - e1[0] * e2[2]
        gz = e1[0] * e2[1] - e1[1] * e2[0]
        nx, ny, nz = dense_normal_at(g, u, v, faces, normals)
        # The face's plane normal on the smooth normal's side, whatever the winding: "inside" is
        # behind it.
        length = max(math.sqrt(gx * gx + gy * gy + gz * gz), 1e-300)
        if gx * nx + gy * ny + gz * nz < 0.0:
            length = -length
        gx, gy, gz = gx / length, gy / length, gz / length
        # An orthonormal frame about m = -n (Duff et al. 2017), as ao.py builds one about n.
        mx, my, mz = -nx, -ny, -nz
        sign = 1.0 if mz >= 0.0 else -1.0
        k = -1.0 / (sign + mz)
        m = mx * my * k
        tx, ty, tz = 1.0 + sign * mx * mx * k, sign * m, -sign * mx
        bx, by, bz = m, sign + my * my * k, -my
        w = 1.0 - u - v
        px = w * positions[a, 0] + u * positions[b, 0] + v * positions[c, 0] - gx * offset - centre[0]
        py = w * positions[a, 1] + u * positions[b, 1] + v * positions[c, 1] - gy * offset - centre[1]
        pz = w * positions[a, 2] + u * positions[b, 2] + v * positions[c, 2] - gz * offset - centre[2]
        shift1 = _hash01(first_sample + i, 1)
        shift2 = _hash01(first_sample + i, 2)
        for r in range(rays):
            s1 = (r + 0.5) / rays + shift1
            s2 = _radical_inverse(r) + shift2
            s1 -= math.floor(s1)
            s2 -= math.floor(s2)
            # The cosine-weighted hemisphere's disc, shrunk to the cone's: sin^2 of the angle to
            # the axis is uniform in [0, sin^2 CONE_DEG].
            radius = sin_cone * math.sqrt(s1)
            phi = 2.0 * math.pi * s2
            x, y, z = radius * math.cos(phi), radius * math.sin(phi), math.sqrt(max(0.0, 1.0 - radius * radius))
            dx = x * tx + y * bx + z * mx
            dy = x * ty + y * by + z * my
            dz = x * tz + y * bz + z * mz
            above = dx * gx + dy * gy + dz * gz
            if above > 0.0:  # over the face's plane: mirrored below it
                dx -= 2.0 * above * gx
                dy -= 2.0 * above * gy
                dz -= 2.0 * above * gz
            q = j * rays + r
            origin[q, 0], origin[q, 1], origin[q, 2] = px, py, pz
            direction[q, 0], direction[q, 1], direction[q, 2] = dx, dy, dz
            cosine[q] = -(dx * nx + dy * ny + dz * nz)


@numba.njit(nogil=True, cache=True)
def _add_depth(
    picked: NDArray[np.int64],
    texel: NDArray[np.int64],
    prim: NDArray[np.int32],
    tfar: NDArray[np.float32],
    cosine: NDArray[np.float64],
    rays: int,
    offset: float,
    max_distance: float,
    sums: NDArray[np.float64],
) -> None:
    for j in range(picked.shape[0]):
        total = 0.0
        for r in range(rays):
            q = j * rays + r
            # From the surface, not from the origin `offset` behind it.
            total += offset + tfar[q] * cosine[q] if prim[q] >= 0 else max_distance
        sums[texel[picked[j]], 0] += total / rays


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    dense = chunk.dense
    assert dense.normals is not None
    rays = chunk.options.ao_rays
    max_distance = chunk.options.diagonal
    hit = np.flatnonzero(chunk.hit_face >= 0)
    centre = np.zeros(3) if chunk.scene is None else chunk.scene.centre
    offset = OFFSET * chunk.options.diagonal
    sin_cone = math.sin(math.radians(CONE_DEG))
    for start in range(0, max(len(hit), 1), BATCH):
        picked = hit[start : start + BATCH]
        origin = np.zeros((len(picked) * rays, 3), np.float32)
        direction = np.zeros((len(picked) * rays, 3), np.float32)
        cosine = np.zeros(len(picked) * rays)
        _inward_rays(
            picked,
            chunk.first_sample,
            chunk.hit_face,
            chunk.hit_uv,
            dense.positions,
            dense.faces,
            dense.normals,
            centre,
            offset,
            rays,
            sin_cone,
            origin,
            direction,
            cosine,
        )
        if len(picked) and chunk.scene is not None:
            # EmbreeScene.run writes the hit distances into `dists`: a fresh array each call.
            limit = np.full(len(origin), max_distance, np.float32)
            found = chunk.scene.embree.run(origin, direction, dists=limit, output=1)
            prim = np.ascontiguousarray(found["primID"], np.int32)
            tfar = np.ascontiguousarray(found["tfar"], np.float32)
        else:
            prim, tfar = np.full(len(origin), -1, np.int32), np.zeros(len(origin), np.float32)
        _add_depth(picked, chunk.texel, prim, tfar, cosine, rays, offset, max_distance, sums)


def thickness_range(image: NDArray[np.float32], covered: NDArray[np.bool_]) -> list[float]:
    """[0, the largest covered thickness]; [0, 1] when no texel is covered or all are 0."""
    values = image[covered]
    hi = float(values.max()) if values.size else 0.0
    return [0.0, hi if hi > 0.0 else 1.0]


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    lo, hi = thickness_range(image, covered)
    exr = {"map": "thickness", "encoding": EXR_ENCODING, "channel": "Y", "cone_half_angle_deg": CONE_DEG}
    return [
        Output("thickness.exr", exr, image, "exr", channels=("Y",)),
        Output(
            "thickness.png",
            {"map": "thickness", "encoding": PNG_ENCODING, "range": [lo, hi]},
            image,
            "png16",
            scale=1.0 / hi,
        ),
    ]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    return read_scalar(folder / "thickness.exr")


KIND = MapKind(
    name="thickness",
    channels=1,
    fill=(0.0,),
    unit=False,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
)
