"""Tangent-space normal map: the dense normal at each hit in the low-poly's MikkTSpace frame.

The frame is rebuilt per sample the way Blender's baker does (`RE_bake_normal_world_to_tangent`):
T and N interpolated, not renormalised, B = sign * cross(N, T) with the sign of the
interpolated corner signs, then normalize(inv([T B N]) @ n). Stored as 16-bit linear RGB,
rgb = n * 0.5 + 0.5, +Y up (OpenGL, glTF); with `flip_green` the file is -Y (DirectX) and the
manifest says so. (0, 0, 1) beyond the padding.
"""

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output, dense_normal_at, shading_of
from bake.maps.unit import read_unit_png
from bake.tangents import frame_at

ENCODING = "rgb = n_tangent * 0.5 + 0.5, 16-bit linear"
ENCODING_8 = "rgb = n_tangent * 0.5 + 0.5, 8-bit linear, dithered (R2 sequence, half a level)"


@numba.njit(nogil=True, cache=True)
def _add(
    texel: NDArray[np.int64],
    low_face: NDArray[np.int64],
    bary: NDArray[np.float64],
    hit_face: NDArray[np.int64],
    hit_uv: NDArray[np.float64],
    dense_faces: NDArray[np.int64],
    dense_normals: NDArray[np.float64],
    shading: NDArray[np.float64],
    has_shading: bool,
    low_faces: NDArray[np.int64],
    low_normals: NDArray[np.float64],
    corner_tangent: NDArray[np.float64],
    corner_sign: NDArray[np.float64],
    sums: NDArray[np.float64],
) -> None:
    for i in range(texel.shape[0]):
        g = hit_face[i]
        if g < 0:
            continue
        t = texel[i]
        if has_shading:
            dx, dy, dz = shading[i, 0], shading[i, 1], shading[i, 2]
        else:
            dx, dy, dz = dense_normal_at(g, hit_uv[i, 0], hit_uv[i, 1], dense_faces, dense_normals)
        f = low_face[i]
        nx = ny = nz = 0.0
        for corner in range(3):
            w = bary[i, corner]
            vtx = low_faces[f, corner]
            nx += w * low_normals[vtx, 0]
            ny += w * low_normals[vtx, 1]
            nz += w * low_normals[vtx, 2]
        tx, ty, tz, bx, by, bz = frame_at(corner_tangent, corner_sign, f, bary[i], nx, ny, nz)
        # inv([T B N]) has rows (B x N, N x T, T x B) / det, det = T . (B x N).
        r0x, r0y, r0z = by * nz - bz * ny, bz * nx - bx * nz, bx * ny - by * nx
        r1x, r1y, r1z = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
        r2x, r2y, r2z = ty * bz - tz * by, tz * bx - tx * bz, tx * by - ty * bx
        det = tx * r0x + ty * r0y + tz * r0z
        if abs(det) > 1e-300:
            lx = (r0x * dx + r0y * dy + r0z * dz) / det
            ly = (r1x * dx + r1y * dy + r1z * dz) / det
            lz = (r2x * dx + r2y * dy + r2z * dz) / det
            ll = max(math.sqrt(lx * lx + ly * ly + lz * lz), 1e-300)
            sums[t, 0] += lx / ll
            sums[t, 1] += ly / ll
            sums[t, 2] += lz / ll
        else:
            sums[t, 2] += 1.0


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    assert chunk.tangents is not None and chunk.low.normals is not None and chunk.dense.normals is not None
    _add(
        chunk.texel,
        chunk.low_face,
        chunk.barycentric,
        chunk.hit_face,
        chunk.hit_uv,
        chunk.dense.faces,
        chunk.dense.normals,
        *shading_of(chunk),
        chunk.low.faces,
        chunk.low.normals,
        chunk.tangents.tangent,
        chunk.tangents.sign,
        sums,
    )


def quantise_8bit(image: NDArray[np.float32]) -> NDArray[np.float32]:
    """rgb = n * 0.5 + 0.5 in 8 bits, dithered: each texel offset by up to half a level before
    rounding, by the R2 low-discrepancy sequence over its column and row (Roberts 2018), so that smooth
    gradients do not band; the same offsets every time. Returns the levels / 255."""
    y, x = np.mgrid[: image.shape[0], : image.shape[1]].astype(np.float64)
    offset = np.modf(x * 0.7548776662466927 + y * 0.5698402909980532)[0] - 0.5
    levels = np.rint(np.clip((image * 0.5 + 0.5) * 255.0 + offset[..., None], 0.0, 255.0))
    return (levels / 255.0).astype(np.float32)


def _error_8bit(
    image: NDArray[np.float32], encoded: NDArray[np.float32], covered: NDArray[np.bool_]
) -> dict[str, float]:
    """Angle between the baked normals and the 8-bit file's, decoded and renormalised, degrees."""
    if not covered.any():
        return {"p50": 0.0, "p99": 0.0}
    decoded = encoded[covered] * 2.0 - 1.0
    decoded /= np.maximum(np.linalg.norm(decoded, axis=1, keepdims=True), 1e-12)
    baked = image[covered] / np.maximum(np.linalg.norm(image[covered], axis=1, keepdims=True), 1e-12)
    angle = np.degrees(np.arccos(np.clip((decoded * baked).sum(axis=1), -1.0, 1.0)))
    return {"p50": round(float(np.percentile(angle, 50)), 4), "p99": round(float(np.percentile(angle, 99)), 4)}


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    pixels = image * np.array([1.0, -1.0, 1.0], np.float32) if options.flip_green else image
    record: dict[str, Any] = {"map": "normal_ts", "encoding": ENCODING, "green": "-Y" if options.flip_green else "+Y"}
    if options.normal_bits == 8:
        encoded = quantise_8bit(pixels)
        record["encoding"] = ENCODING_8
        record["error_deg"] = _error_8bit(pixels, encoded, covered)
        return [Output("normal_ts.png", record, encoded, "png8")]
    return [Output("normal_ts.png", record, pixels, "png16", scale=0.5, offset=0.5)]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    flipped = str(manifest["tangent_space"]["green"]).startswith("-Y")
    return read_unit_png(folder / "normal_ts.png", flip_green=flipped)


KIND = MapKind(
    name="normal_ts",
    channels=3,
    fill=(0.0, 0.0, 1.0),
    unit=True,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
    slots=("normal",),
    optional_slots=True,
    needs_tangents=True,
)
