"""What the dense mesh's materials give at each hit of a chunk: one texture slot's factor times its
texture (trilinear, the level from the sample's footprint on the dense surface), for the kinds
that bake appearance (base_color, metallic_roughness, occlusion, emissive, and the dense mesh's
own normal map in normal_ts and normal_os).

The footprint: a sample covers 1 / (size_px * per_side) of the low-poly's UV square, so
sqrt(world area / UV area) of its low face times that in object units; on the dense face that
is sqrt(UV area / world area) of it in dense UV units.
"""

import math

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.appearance import Textures, sample_trilinear
from bake.maps.kind import Chunk
from bake.mesh import Mesh, face_cross
from bake.tangents import CornerTangents, frame_at, mikktspace

__all__ = [
    "slot_at_hits",
    "add_rows",
    "vertex_values_at_hits",
    "add_vertex_values",
    "shading_normals",
    "dense_frames",
    "perturb",
]


@numba.njit(nogil=True, cache=True)
def _scale(positions: NDArray[np.float64], uvs: NDArray[np.float64], f: NDArray[np.int64]) -> float:
    """sqrt(UV area / world area) of a triangle: UV units per object unit. In scalars (the
    world area from `face_cross`): its edges as row differences allocated four small arrays a
    call, twice a sample: `_at_hits` took 358 ns a sample on NormalTangentMirrorTest's hits, 56 ns
    so (its `bake run` 21.8-27.2 s -> 12.1 s, the same bytes)."""
    a, b, c = f[0], f[1], f[2]
    cx, cy, cz = face_cross(positions, a, b, c)
    world = math.sqrt(cx * cx + cy * cy + cz * cz)
    t1u, t1v = uvs[b, 0] - uvs[a, 0], uvs[b, 1] - uvs[a, 1]
    t2u, t2v = uvs[c, 0] - uvs[a, 0], uvs[c, 1] - uvs[a, 1]
    uv = abs(t1u * t2v - t1v * t2u)
    return math.sqrt(uv / world) if world > 0.0 else 0.0


@numba.njit(nogil=True, cache=True)
def _at_hits(
    low_face: NDArray[np.int64],
    hit_face: NDArray[np.int64],
    hit_uv: NDArray[np.float64],
    low_positions: NDArray[np.float64],
    low_uvs: NDArray[np.float64],
    low_faces: NDArray[np.int64],
    positions: NDArray[np.float64],
    uvs: NDArray[np.float64],
    faces: NDArray[np.int64],
    face_material: NDArray[np.int64],
    texels: NDArray[np.float32],
    levels: NDArray[np.int64],
    level_count: NDArray[np.int64],
    of_material: NDArray[np.int64],
    factor: NDArray[np.float64],
    sample_uv_side: float,
    out: NDArray[np.float64],
    textured: NDArray[np.bool_],
) -> None:
    scratch = np.zeros(4)
    spare = np.zeros(4)
    for i in range(hit_face.shape[0]):
        g = hit_face[i]
        if g < 0:
            continue
        m = face_material[g]
        for k in range(4):
            out[i, k] = factor[m, k] if m >= 0 else 1.0
        t = of_material[m] if m >= 0 else -1
        if t < 0:
            continue
        textured[i] = True
        u, v = hit_uv[i, 0], hit_uv[i, 1]
        a, b, c = faces[g, 0], faces[g, 1], faces[g, 2]
        w = 1.0 - u - v
        su = w * uvs[a, 0] + u * uvs[b, 0] + v * uvs[c, 0]
        sv = w * uvs[a, 1] + u * uvs[b, 1] + v * uvs[c, 1]
        low_scale = _scale(low_positions, low_uvs, low_faces[low_face[i]])
        world = sample_uv_side / low_scale if low_scale > 0.0 else 0.0
        footprint = world * _scale(positions, uvs, faces[g])
        sample_trilinear(texels, levels, level_count[t], t, su, sv, footprint, scratch, spare)
        for k in range(4):
            out[i, k] *= scratch[k]


def slot_at_hits(chunk: Chunk, slot: str) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(R, 4) factor x texture of `slot` at each hit (1 for a face without a material, untouched
    zeros where a sample hit nothing), and (R,) which hits read a texture."""
    dense, low = chunk.dense, chunk.low
    r = len(chunk.hit_face)
    out = np.zeros((r, 4))
    textured = np.zeros(r, np.bool_)
    textures: Textures | None = (chunk.options.textures or {}).get(slot)
    if dense.face_material is None or textures is None:
        out[chunk.hit_face >= 0] = 1.0
        return out, textured
    assert low.uvs is not None
    uvs = dense.uvs if dense.uvs is not None else np.zeros((dense.vertex_count, 2))
    _at_hits(
        chunk.low_face,
        chunk.hit_face,
        chunk.hit_uv,
        low.positions,
        low.uvs,
        low.faces,
        dense.positions,
        uvs,
        dense.faces,
        dense.face_material,
        textures.texels,
        textures.levels,
        textures.level_count,
        textures.of_material,
        textures.factor,
        1.0 / (chunk.options.size_px * chunk.options.per_side),
        out,
        textured,
    )
    return out, textured


@numba.njit(nogil=True, cache=True)
def vertex_values_at_hits(
    hit_face: NDArray[np.int64],
    hit_uv: NDArray[np.float64],
    faces: NDArray[np.int64],
    values: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    """(R, C) `out`: the dense mesh's (V, C) per-vertex `values` interpolated at each hit (its
    face and the barycentrics of the 2nd and 3rd vertex); rows with no hit untouched."""
    for i in range(hit_face.shape[0]):
        g = hit_face[i]
        if g < 0:
            continue
        u, v = hit_uv[i, 0], hit_uv[i, 1]
        a, b, c = faces[g, 0], faces[g, 1], faces[g, 2]
        w = 1.0 - u - v
        for k in range(values.shape[1]):
            out[i, k] = w * values[a, k] + u * values[b, k] + v * values[c, k]


def add_vertex_values(chunk: Chunk, values: NDArray[np.float64], sums: NDArray[np.float64]) -> None:
    """Add the dense mesh's (V, C) per-vertex `values`, interpolated at each hit, to the texel sums."""
    at = np.zeros((len(chunk.hit_face), values.shape[1]))
    vertex_values_at_hits(chunk.hit_face, chunk.hit_uv, chunk.dense.faces, values, at)
    add_rows(chunk.texel, chunk.hit_face, at, sums)


@numba.njit(nogil=True, cache=True)
def add_rows(
    texel: NDArray[np.int64], hit_face: NDArray[np.int64], values: NDArray[np.float64], sums: NDArray[np.float64]
) -> None:
    """Add each hit's row of `values` to its texel's sums, in sample order."""
    for i in range(texel.shape[0]):
        if hit_face[i] < 0:
            continue
        for k in range(sums.shape[1]):
            sums[texel[i], k] += values[i, k]


@numba.njit(nogil=True, cache=True)
def perturb(
    hit_face: NDArray[np.int64],
    hit_uv: NDArray[np.float64],
    faces: NDArray[np.int64],
    normals: NDArray[np.float64],
    corner_tangent: NDArray[np.float64],
    corner_sign: NDArray[np.float64],
    texel: NDArray[np.float64],
    textured: NDArray[np.bool_],
    scale: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    """(R, 3) unit normals at hits (face, barycentrics of its 2nd and 3rd vertex): the smooth
    normal, perturbed by the (R, 3) encoded normal-map texel where `textured` (its x and y times
    `scale`), in the MikkTSpace corner frames; rows with no hit untouched."""
    bary = np.zeros(3)
    for i in range(hit_face.shape[0]):
        g = hit_face[i]
        if g < 0:
            continue
        u, v = hit_uv[i, 0], hit_uv[i, 1]
        a, b, c = faces[g, 0], faces[g, 1], faces[g, 2]
        bary[0], bary[1], bary[2] = 1.0 - u - v, u, v
        nx = bary[0] * normals[a, 0] + u * normals[b, 0] + v * normals[c, 0]
        ny = bary[0] * normals[a, 1] + u * normals[b, 1] + v * normals[c, 1]
        nz = bary[0] * normals[a, 2] + u * normals[b, 2] + v * normals[c, 2]
        if textured[i]:
            x = (2.0 * texel[i, 0] - 1.0) * scale[i]
            y = (2.0 * texel[i, 1] - 1.0) * scale[i]
            z = 2.0 * texel[i, 2] - 1.0
            tx, ty, tz, bx, by, bz = frame_at(corner_tangent, corner_sign, g, bary, nx, ny, nz)
            nx, ny, nz = x * tx + y * bx + z * nx, x * ty + y * by + z * ny, x * tz + y * bz + z * nz
        length = max(math.sqrt(nx * nx + ny * ny + nz * nz), 1e-300)
        out[i, 0], out[i, 1], out[i, 2] = nx / length, ny / length, nz / length


def shading_normals(chunk: Chunk, frames: CornerTangents) -> NDArray[np.float64]:
    """(R, 3) the dense surface's unit shading normal at each hit: its interpolated smooth normal,
    perturbed by its material's normal map where it has one, in the dense mesh's MikkTSpace
    frame `frames` (glTF's rule: n = normalize(x T + y B + z N), x and y times the map's scale,
    T and B = sign N x T interpolated per point as MikkTSpace and Blender do). Zero rows where a
    sample hit nothing."""
    dense = chunk.dense
    assert dense.normals is not None and dense.face_material is not None
    texel, textured = slot_at_hits(chunk, "normal")
    scale = np.ones(len(texel))
    if textured.any():
        scales = np.array([m.normal_scale for m in dense.materials], np.float64)
        scale[textured] = scales[dense.face_material[chunk.hit_face[textured]]]
    out = np.zeros((len(texel), 3))
    perturb(
        chunk.hit_face,
        chunk.hit_uv,
        dense.faces,
        dense.normals,
        frames.tangent,
        frames.sign,
        texel,
        textured,
        scale,
        out,
    )
    return out


def dense_frames(dense: Mesh) -> CornerTangents:
    """The dense mesh's corner frames for its normal maps: the file's own tangents where it has
    them (glTF's TANGENT), else MikkTSpace of its smooth normals and uvs, as glTF says."""
    assert dense.normals is not None and dense.uvs is not None
    f = dense.faces
    if dense.tangents is not None:
        corner = dense.tangents[f]  # (F, 3, 4)
        length = np.maximum(np.linalg.norm(corner[..., :3], axis=2, keepdims=True), 1e-300)
        return CornerTangents(tangent=corner[..., :3] / length, sign=np.where(corner[..., 3] < 0, -1.0, 1.0))
    return mikktspace(dense.positions[f], dense.normals[f], dense.uvs[f])


def warm_up() -> None:
    """Compile (or load from numba's cache) the sampling kernels on one hit of a one-texel texture."""
    from bake.appearance import load_textures
    from bake.material import Material

    positions = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    faces = np.array([[0, 1, 2]])
    textures = load_textures((Material("warm", textures={"base_color": np.ones((1, 1, 4), np.float32)}),))
    one, hit = np.zeros(1, np.int64), np.full((1, 2), 1.0 / 3)
    out, textured = np.zeros((1, 4)), np.zeros(1, np.bool_)
    uvs = positions[:, :2].copy()
    _at_hits(one, one, hit, positions, uvs, faces, positions, uvs, faces, one, textures.texels, textures.levels,
             textures.level_count, textures.of_material, textures.factor, 0.1, out, textured)  # fmt: skip
    tangent, sign = np.tile([1.0, 0.0, 0.0], (1, 3, 1)), np.ones((1, 3))
    normals = np.tile([0.0, 0.0, 1.0], (3, 1))
    perturb(one, hit, faces, normals, tangent, sign, out, textured, np.ones(1), np.zeros((1, 3)))
