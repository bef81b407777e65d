"""UV atlas for the low-poly mesh (xatlas), or the UVs the mesh already has.

xatlas packs charts in texel units. A fixed `resolution` makes it choose a
small scale (a 1024 request packs into about 350 x 380 texels) and can give a
non-square atlas, so instead the charts are packed once at a guessed
texels-per-unit with gutters PAD_HEADROOM times wider than asked, and the whole
atlas is then scaled uniformly so its longer side is `size_px`: texels stay
square, the atlas fills the texture's side, and the gutters stay at least
`padding_px` texels.
"""

import math
import threading
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake.errors import UVError
from bake.mesh import Mesh, with_smooth_normals
from bake.names import MAX_TILES

__all__ = ["Unwrapped", "unwrap", "check_uvs"]

# Square root of the surface area, and distance of the box centre from the origin, within which
# xatlas is given the mesh as it is (see _pack).
ORDINARY_SIZE = (1e-3, 1e4)
# Gutters are packed this much wider than asked, so the atlas can be scaled down to fit.
PAD_HEADROOM = 1.25
# xatlas charts one mesh on one thread, in time that grows faster than its faces (armadillo
# levels, 2 cores: 12.5k faces 2.0 s, 25k 4.1 s, 50k 14.1 s) but charts the meshes of one atlas
# on a thread each. A mesh over SPLIT_FACES is cut into pieces of about PIECE_FACES (halved along
# the longest axis, by face centre) given to xatlas as meshes of one atlas, packed together:
# 50k-face levels at 1024 px, 2 cores: 14.4 s -> 3.2 s on the armadillo, 29.8 s -> 3.5 s on the
# turbine blade (`bench.py unwrap`), with other charts (219 -> 301, 211 -> 171) and about the
# same coverage. Below it the charts are what they were.
SPLIT_FACES = 10_000
PIECE_FACES = 1_500
# From this texture side up, charts are packed at half the side with half the gutter and the
# atlas scaled twice as far; xatlas's packing time grows with the texels it places charts
# among. A 5k-face torus level: 4096 px 1.79 s -> 0.99 s, 8192 px 4.25 s -> 1.56 s, covering
# 50.5 -> 53.2 % and 50.4 -> 51.2 %; the armadillo's 50k-face level 3.95 -> 3.28 s and
# 9.36 -> 5.20 s, 57.0 -> 57.3 % and 60.2 -> 58.3 % (gutters 6.6 and 7.3 px where 4 were asked).
HALF_PACK_PX = 4096


@dataclass(frozen=True, slots=True)
class Unwrapped:
    mesh: Mesh  # vertices split at chart seams; normals carried over
    source_vertex: NDArray[np.int64]  # (V',) vertex of the input mesh each output vertex came from
    charts: int
    atlas_px: tuple[int, int]  # packed width and height in texels
    gutter_px: float  # the gutter kept between charts: `padding_px` unless too many charts left no room
    tile_px: tuple[tuple[int, int], ...] = ()  # with tiles: each tile's packed width and height


@dataclass(frozen=True, slots=True)
class _Packed:
    source: NDArray[np.int64]  # (V',) input vertex of each output vertex
    faces: NDArray[np.int64]  # (F, 3) into the output vertices, in the input's face order
    texel: NDArray[np.float64]  # (V', 2) packed position in texels
    width: int
    height: int
    charts: int


# xatlas's TaskScheduler (xatlas.cpp, ~TaskScheduler) wakes its worker thread for shutdown
# without taking the worker's mutex: a worker between its wait's predicate and its sleep misses
# that wake-up, and xatlas::Destroy, joining it, waits forever. Seen once in the test suite
# (the main thread in ~TaskScheduler's join, the worker asleep on its condition variable,
# holding up an unwrap inside the fuzz test); 3,300 atlases made and dropped in a loop did not
# hang. So an atlas is destroyed only when the next one has been packed (or the process ends),
# long after its worker went to sleep: one atlas stays alive in the meantime.
_RETIRED: list[Any] = []
_RETIRED_LOCK = threading.Lock()


def _retire(atlas: Any) -> None:
    """Keep `atlas` alive until the next call; the atlas kept before is dropped now. Its worker
    thread lives on meanwhile, which a forked child would not have (bake._forksafe)."""
    from bake import _forksafe

    _forksafe.mark("xatlas")
    with _RETIRED_LOCK:
        previous = list(_RETIRED)
        _RETIRED[:] = [atlas]
    del previous


def _pack(mesh: Mesh, texels_per_unit: float, padding_px: int) -> _Packed:
    """xatlas's charts and packing, in coordinates it can work with.

    xatlas needs only the shape, and works in float32: at 1e19 its squared lengths overflow
    (an `isNormalized` assertion that loops while memory grows), at 1e-20 they underflow, and
    far from the origin the shape drowns in rounding.
    """
    import xatlas

    positions, scale = mesh.positions, 1.0
    size = math.sqrt(_area(positions, mesh.faces))
    centre = 0.5 * (positions.min(axis=0) + positions.max(axis=0))
    # xatlas's tolerances are absolute, tuned for meshes of about unit size: a mesh of ordinary
    # size and place is given as it is (the atlas of every earlier bake stays bit for bit), any
    # other is moved to the origin and scaled to unit area.
    if not (ORDINARY_SIZE[0] <= size <= ORDINARY_SIZE[1]) or np.abs(centre).max() > ORDINARY_SIZE[1]:
        positions, scale = (positions - centre) / max(size, 1e-300), max(size, 1e-300)
    normals = mesh.normals
    atlas = xatlas.Atlas()
    pieces = _pieces(positions, mesh.faces)
    kept = []
    for ids in pieces:
        if len(pieces) == 1:
            used, local = np.arange(len(positions)), mesh.faces
        else:
            used, local = np.unique(mesh.faces[ids], return_inverse=True)
        atlas.add_mesh(
            positions[used].astype(np.float32),
            local.reshape(-1, 3).astype(np.uint32),
            None if normals is None else normals[used].astype(np.float32),
        )
        kept.append(used)
    pack = xatlas.PackOptions()
    pack.padding = int(padding_px)
    pack.bilinear = True
    pack.texels_per_unit = float(texels_per_unit * scale)
    pack.resolution = 0
    atlas.generate(pack_options=pack)
    width, height = int(atlas.width), int(atlas.height)
    sources, uvs = [], []
    faces = np.empty_like(mesh.faces)
    offset = 0
    for index, (ids, used) in enumerate(zip(pieces, kept, strict=True)):
        vmapping, indices, uv = atlas[index]  # type: ignore[index]
        sources.append(used[np.asarray(vmapping, dtype=np.int64)])
        uvs.append(np.asarray(uv, dtype=np.float64))
        faces[ids] = np.asarray(indices, dtype=np.int64).reshape(-1, 3) + offset
        offset += len(vmapping)
    texel = np.concatenate(uvs) * np.array([width, height], dtype=np.float64)
    charts = int(atlas.chart_count)  # type: ignore[attr-defined]
    _retire(atlas)
    return _Packed(np.concatenate(sources), faces, texel, width, height, charts)


def _pieces(positions: NDArray[np.float64], faces: NDArray[np.int64]) -> list[NDArray[np.int64]]:
    """Face ids of the pieces xatlas charts apart (see SPLIT_FACES): one piece, all the faces,
    up to SPLIT_FACES; beyond it, halves of halves along the longest axis of the face centres."""
    if len(faces) <= SPLIT_FACES:
        return [np.arange(len(faces))]
    return _halves(positions[faces].mean(axis=1), math.ceil(len(faces) / PIECE_FACES))


def _halves(
    centres: NDArray[np.float64], count: int, weights: NDArray[np.float64] | None = None
) -> list[NDArray[np.int64]]:
    """`count` groups of face ids, each sorted: halves of halves along the longest axis of the
    face centres, cut at equal face counts, or at equal sums of `weights` where given."""
    out: list[NDArray[np.int64]] = []

    def halve(ids: NDArray[np.int64], count: int) -> None:
        if count == 1:
            out.append(np.sort(ids))
            return
        spread = centres[ids].max(axis=0) - centres[ids].min(axis=0)
        order = ids[np.argsort(centres[ids, int(np.argmax(spread))], kind="stable")]
        first = count // 2
        if weights is None:
            cut = round(len(order) * first / count)
        else:
            running = np.cumsum(weights[order])
            cut = int(np.searchsorted(running, running[-1] * first / count))
        # Every group keeps at least a face per group it is still to be cut into.
        cut = min(max(cut, first), len(order) - (count - first))
        halve(order[:cut], first)
        halve(order[cut:], count - first)

    halve(np.arange(len(centres)), count)
    return out


def _face_areas(positions: NDArray[np.float64], faces: NDArray[np.int64]) -> NDArray[np.float64]:
    corners = positions[faces]
    return 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)


def _area(positions: NDArray[np.float64], faces: NDArray[np.int64]) -> float:
    return float(_face_areas(positions, faces).sum())


def unwrap(mesh: Mesh, *, size_px: int, padding_px: int = 4, name: str = "low-poly", tiles: int = 1) -> Unwrapped:
    """Charts and packing by xatlas into a square `size_px` texture, or into `tiles` of them.

    Parameters
    ----------
    mesh : Mesh
        Low-poly mesh; its smooth normals are computed first (welded) if it has none,
        so the split vertices keep the normals of the unsplit mesh.
    size_px : int
        Side of the texture the atlas is packed for.
    padding_px : int
        Minimum gutter between charts, in texels.
    tiles : int
        UDIM tiles, 1 to MAX_TILES: tile k (0-based, UDIM 1001 + k) holds u in [k, k + 1],
        v in [0, 1]. The mesh is cut into `tiles` parts of equal area (halves of halves along
        the longest axis), each part packed into its own tile, and every tile's charts scaled
        to the texel density of the sparsest tile, so a texel covers the same surface on all.
    """
    mesh = with_smooth_normals(mesh)
    if not 1 <= tiles <= MAX_TILES:
        raise ValueError(f"`tiles`: expected 1 to {MAX_TILES}, found {tiles}")
    if tiles == 1:
        done = _unwrap_one(mesh, size_px, padding_px)
    else:
        done = _unwrap_tiles(mesh, size_px, padding_px, tiles, name)
    return replace(done, gutter_px=min(float(padding_px), done.gutter_px))


def _unwrap_tiles(mesh: Mesh, size_px: int, padding_px: int, tiles: int, name: str) -> Unwrapped:
    """`unwrap` into `tiles` UDIM tiles (see there). The faces come tile by tile, each tile's in
    the order they had, so an OBJ writes one usemtl per tile."""
    if mesh.face_count < tiles:
        raise UVError(f"{name}: {mesh.face_count} faces cannot fill {tiles} tiles")
    centres = mesh.positions[mesh.faces].mean(axis=1)
    parts = _halves(centres, tiles, weights=_face_areas(mesh.positions, mesh.faces))
    assert mesh.normals is not None
    kept, packed = [], []
    for ids in parts:
        used, local = np.unique(mesh.faces[ids], return_inverse=True)
        kept.append(used)
        packed.append(
            _unwrap_one(
                Mesh(mesh.positions[used], local.reshape(-1, 3), normals=mesh.normals[used]), size_px, padding_px
            )
        )
    # Texels per unit length of each tile (the square root of uv area over surface area): every
    # tile is shrunk about uv (0, 0) to the least of them.
    density = [math.sqrt(_uv_area(p.mesh) / max(_area(p.mesh.positions, p.mesh.faces), 1e-300)) for p in packed]
    shrink = [min(density) / d for d in density]
    faces = []
    sources, uvs = [], []
    offset = 0
    for k, (used, one, s) in enumerate(zip(kept, packed, shrink, strict=True)):
        assert one.mesh.uvs is not None
        uv = one.mesh.uvs * s
        uv[:, 0] += k
        uvs.append(uv)
        sources.append(used[one.source_vertex])
        faces.append(one.mesh.faces + offset)
        offset += one.mesh.vertex_count
    source = np.concatenate(sources)
    out = Mesh(
        positions=mesh.positions[source],
        faces=np.concatenate(faces),
        uvs=np.concatenate(uvs),
        normals=mesh.normals[source],
    )
    tile_px = tuple((round(p.atlas_px[0] * s), round(p.atlas_px[1] * s)) for p, s in zip(packed, shrink, strict=True))
    gutter = min(p.gutter_px * s for p, s in zip(packed, shrink, strict=True))
    return Unwrapped(
        out,
        source,
        sum(p.charts for p in packed),
        (max(w for w, _ in tile_px), max(h for _, h in tile_px)),
        gutter,
        tile_px,
    )


def _uv_area(mesh: Mesh) -> float:
    assert mesh.uvs is not None
    uv = mesh.uvs[mesh.faces]
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    return float(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum())


def _unwrap_one(mesh: Mesh, size_px: int, padding_px: int) -> Unwrapped:
    """`unwrap` into one tile; `mesh` has its normals. The gutter is the one packed, even where
    wider than asked."""
    area = _area(mesh.positions, mesh.faces)
    # Packing time grows with the atlas's texels: from HALF_PACK_PX up the charts are packed at
    # half the side and scaled up twice as far (see HALF_PACK_PX).
    shrink = 2 if size_px >= HALF_PACK_PX else 1
    # First guess: charts cover about half of the texture.
    tpu = float(np.sqrt(0.5 * size_px * size_px / max(area, 1e-300))) / shrink
    # Pack once, then scale the whole atlas to the texture: the gutters scale too. xatlas pads
    # each chart on every side, plus a texel for bilinear, so charts packed with padding P lie
    # 2P + 1 texels apart (measured between the charts' edges on armadillo and turbine blade
    # levels at P = 2 and 5, and by tests/test_unwrap.py); P is the least that keeps the gutter
    # at least `padding_px` while the scale is at least 1 / PAD_HEADROOM of what was packed for.
    # (Packing with P = 1.25 x `padding_px`, as bake did first, left gutters of 2.5 x the
    # padding: 50k faces at 1024 px covered 41 % of the texture, 51 % now.) A 50k-face mesh
    # takes 3-5 s per xatlas pack, so one pack instead of a search matters. Where many charts
    # make the gutters alone outgrow the texture, the charts shrink first, and as a last resort
    # the gutter shrinks with the atlas.
    packed_padding = max(0, math.ceil((padding_px * PAD_HEADROOM / shrink - 1) / 2))
    gap = 2 * packed_padding + 1
    best = None
    last = None
    previous_side = math.inf
    for _ in range(8):
        packed = _pack(mesh, tpu, packed_padding)
        side = max(packed.width, packed.height, 1)
        scale = size_px / side
        last = (packed, scale, gap * scale)
        if scale * gap >= padding_px:
            best = last
            break
        if side > 0.97 * previous_side:
            break  # the gutters, not the charts, set the atlas's size now
        previous_side = side
        # Charts too large for the gutters to survive the shrink: shrink the charts instead.
        tpu *= scale * gap / padding_px * 0.98
    assert last is not None
    packed, scale, gutter = best if best is not None else last
    source = packed.source
    out = Mesh(
        positions=mesh.positions[source],
        faces=packed.faces,
        uvs=packed.texel * (scale / float(size_px)),
        normals=None if mesh.normals is None else mesh.normals[source],
    )
    atlas_px = (min(size_px, round(packed.width * scale)), min(size_px, round(packed.height * scale)))
    return Unwrapped(out, source, packed.charts, atlas_px, gutter)


def check_uvs(mesh: Mesh, name: str) -> Mesh:
    """The mesh if it has usable UVs, else `UVError` naming `name`."""
    if mesh.uvs is None:
        raise UVError(f"{name}: the mesh has no texture coordinates (`unwrap` makes an atlas)")
    corner_uvs = mesh.uvs[mesh.faces]
    e1 = corner_uvs[:, 1] - corner_uvs[:, 0]
    e2 = corner_uvs[:, 2] - corner_uvs[:, 0]
    signed = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    if not (signed != 0).any():
        raise UVError(f"{name}: every face has zero UV area")
    return mesh
