"""What a dense mesh looks like, beyond its shape: its materials and their textures.

A Mesh may carry `face_material` (F,), an index into its `materials`; each Material has factors
and textures by slot (bake.material). A slot's textures are decoded once (colour from sRGB to
linear light, data as it is, as the formats define) and kept as a mip pyramid (2 x 2 box filter),
packed for the numba sampler into one flat buffer with each material's factor: `Textures`.

Sampling is trilinear: the level comes from the sample's footprint on the dense surface,
measured in the texture's texels, so a 4k source baked into a 1k map is averaged, not aliased.
"""

import math
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.errors import BakeError, MeshError
from bake.material import SRGB_SLOTS, Material

__all__ = [
    "Material",
    "Textures",
    "check_textures",
    "keeping_textures",
    "load_textures",
    "sample_trilinear",
    "srgb_to_linear",
]


@dataclass(frozen=True, slots=True)
class Textures:
    """Every material's texture of one slot as mip levels in one buffer (numba takes no lists)."""

    texels: NDArray[np.float32]  # (N, 4) linear RGBA of every level of every texture, rows in order
    levels: NDArray[np.int64]  # (T, L, 3) per texture and level: offset into `texels`, width, height
    level_count: NDArray[np.int64]  # (T,) levels of each texture
    of_material: NDArray[np.int64]  # (M,) texture of each material, -1 for none
    factor: NDArray[np.float64]  # (M, 4) each material's linear RGBA factor


def srgb_to_linear(values: NDArray[np.float32]) -> NDArray[np.float32]:
    """sRGB-encoded values (clipped to [0, 1]) in linear light. Those of an 8-bit image (every
    value k / 255 in float32, as the texture readers give them) by a table of the same
    expression at the 256 values, the same to the bit: a 2048 px RGB texture in ~0.03 s where
    the expression took 0.46 s."""
    out = np.zeros(np.shape(values), np.float32)
    if np.ndim(values) == 3 and _decode_8bit(np.asarray(values, np.float32), _SRGB_TABLE[0], _SRGB_TABLE[1], out):
        return out
    return _srgb_expression(values)


def _srgb_expression(values: NDArray[np.float32]) -> NDArray[np.float32]:
    v = np.clip(values, 0.0, 1.0)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4).astype(np.float32)


# The 256 values of an 8-bit channel as float32 (k / 255, divided in float32), and each decoded.
_EIGHT_BIT = np.arange(256, dtype=np.float32) / np.float32(255.0)
_SRGB_TABLE = (_EIGHT_BIT, _srgb_expression(_EIGHT_BIT))


@numba.njit(nogil=True, cache=True)
def _decode_8bit(
    values: NDArray[np.float32], inputs: NDArray[np.float32], table: NDArray[np.float32], out: NDArray[np.float32]
) -> bool:
    """out = table[k] where every value is inputs[k] for its k = round(255 v); False (out part
    written) at the first that is not."""
    for y in range(values.shape[0]):
        for x in range(values.shape[1]):
            for c in range(values.shape[2]):
                v = values[y, x, c]
                scaled = v * np.float32(255.0)
                if not (scaled >= 0.0 and scaled <= 255.0):  # NaN too
                    return False
                k = int(round(scaled))
                if inputs[k] != v:
                    return False
                out[y, x, c] = table[k]
    return True


def _pyramid(image: NDArray[np.float32]) -> list[NDArray[np.float32]]:
    """Mip levels down to 1 x 1, each a 2 x 2 box filter of the one before (odd sides clamp),
    in numba: a 2048 px RGBA texture's in 0.016 s where numpy's gather and mean took 0.33 s,
    the same to the bit (numpy's mean of the four adds them in this order)."""
    levels = [np.ascontiguousarray(image, np.float32)]
    while max(levels[-1].shape[:2]) > 1:
        levels.append(_half(levels[-1]))
    return levels


@numba.njit(nogil=True, cache=True)
def _half(top: NDArray[np.float32]) -> NDArray[np.float32]:
    """The next mip level: each texel the mean of a 2 x 2 block, rows and columns past an odd
    side dropped, a side of 1 repeated."""
    h, w = top.shape[0], top.shape[1]
    out = np.zeros((max(h // 2, 1), max(w // 2, 1), top.shape[2]), np.float32)
    for y in range(out.shape[0]):
        y0, y1 = min(2 * y, h - 1), min(2 * y + 1, h - 1)
        for x in range(out.shape[1]):
            x0, x1 = min(2 * x, w - 1), min(2 * x + 1, w - 1)
            for c in range(top.shape[2]):
                total = ((top[y0, x0, c] + top[y0, x1, c]) + top[y1, x0, c]) + top[y1, x1, c]
                out[y, x, c] = total / np.float32(4.0)
    return out


def _factor(material: Material, slot: str) -> tuple[float, float, float, float]:
    """What a slot's texels are multiplied by (glTF's factors; 1 where the slot has none)."""
    if slot == "base_color":
        return material.base_color
    if slot == "metallic_roughness":
        metallic = 1.0 if material.metallic is None else material.metallic
        roughness = 1.0 if material.roughness is None else material.roughness
        return (1.0, roughness, metallic, 1.0)
    if slot == "emissive":
        return (*material.emissive, 1.0)
    return (1.0, 1.0, 1.0, 1.0)


# Within `keeping_textures`: each (materials, slot) loaded, by the materials' identity (the
# tuple is kept with its textures, so its id stays its own).
_KEPT: dict[tuple[int, str], tuple[tuple[Material, ...], Textures]] | None = None


@contextmanager
def keeping_textures() -> Iterator[None]:
    """Within it, `load_textures` answers the materials and slot it has loaded before from
    memory, until the outermost one ends. For callers that bake and render one dense mesh many
    times (`bake lod`: on NormalTangentMirrorTest, 58 loads of its 2048 px textures took 25.7 s
    of a 95 s chain); a single bake loads each slot once."""
    global _KEPT
    outermost = _KEPT is None
    if outermost:
        _KEPT = {}
    try:
        yield
    finally:
        if outermost:
            _KEPT = None


def check_textures(materials: tuple[Material, ...], slots: Iterable[str]) -> None:
    """Raise MeshError naming the first texture file of `slots` that cannot be an image
    (`probe_image`): a bake refuses it before its first long stage, not after them."""
    from bake.io.images import probe_image

    wanted = set(slots)
    files = sorted({t for m in materials for slot, t in m.textures.items() if slot in wanted and isinstance(t, Path)})
    for path in files:
        try:
            probe_image(path)
        except BakeError as exc:
            reason = " ".join(str(exc).split()).removeprefix(f"{path}: ").removeprefix("cannot read image: ")
            raise MeshError(f"{path}: cannot read the texture: {reason[:200]}") from None


def load_textures(materials: tuple[Material, ...], slot: str = "base_color") -> Textures:
    """Each distinct texture of `slot` (bake.material.TEXTURE_SLOTS) read once (OpenImageIO),
    decoded from sRGB where the slot holds colour, mip-mapped; with each material's factor.
    Within `keeping_textures`, once for each `materials` and slot."""
    kept = _KEPT
    if kept is None:
        return _load_textures(materials, slot)
    key = (id(materials), slot)
    if key not in kept or kept[key][0] is not materials:
        kept[key] = (materials, _load_textures(materials, slot))
    return kept[key][1]


def _load_textures(materials: tuple[Material, ...], slot: str) -> Textures:
    from bake.io.images import read_image

    sources = [m.textures.get(slot) for m in materials]
    paths = sorted({s for s in sources if isinstance(s, Path)})
    embedded = list({id(s): s for s in sources if s is not None and not isinstance(s, Path)}.values())
    decode = srgb_to_linear if slot in SRGB_SLOTS else (lambda v: np.clip(v, 0.0, 1.0).astype(np.float32))
    rows: list[NDArray[np.float32]] = []
    tables: list[list[tuple[int, int, int]]] = []
    offset = 0
    for source in [*paths, *embedded]:
        if isinstance(source, Path):
            try:
                pixels = read_image(source)
            except Exception as exc:  # OpenImageIO raises its own types
                # read_image's own errors say the path and "cannot read image": said once here.
                reason = " ".join(str(exc).split()).removeprefix(f"{source}: ").removeprefix("cannot read image: ")
                raise MeshError(f"{source}: cannot read the texture: {reason[:200]}") from None
        else:
            pixels = np.asarray(source, np.float32)
            pixels = pixels[:, :, None] if pixels.ndim == 2 else pixels
        channels = pixels.shape[2]
        rgba = np.ones(pixels.shape[:2] + (4,), np.float32)
        grey = channels in (1, 2)
        rgba[..., :3] = decode(pixels[..., :1] if grey else pixels[..., :3])
        if channels in (2, 4):
            rgba[..., 3] = pixels[..., channels - 1]
        if slot == "opacity":  # one value in every channel: the alpha where the file has one
            rgba[...] = (pixels[..., channels - 1] if channels in (2, 4) else pixels[..., 0])[..., None]
        table = []
        for level in _pyramid(rgba):
            h, w = level.shape[:2]
            table.append((offset, w, h))
            rows.append(level.reshape(-1, 4))
            offset += w * h
        tables.append(table)
    depth = max((len(t) for t in tables), default=1)
    levels = np.zeros((max(len(tables), 1), depth, 3), np.int64)
    for i, table in enumerate(tables):
        levels[i, : len(table)] = table
    index: dict[object, int] = {p: i for i, p in enumerate(paths)}
    index.update({id(pixels): len(paths) + i for i, pixels in enumerate(embedded)})
    of_material = [-1 if s is None else index[s if isinstance(s, Path) else id(s)] for s in sources]
    return Textures(
        texels=np.concatenate(rows) if rows else np.zeros((1, 4), np.float32),
        levels=levels,
        level_count=np.array([len(t) for t in tables] or [0], np.int64),
        of_material=np.array(of_material or [-1], np.int64),
        factor=np.array([_factor(m, slot) for m in materials] or [(1.0, 1.0, 1.0, 1.0)], np.float64),
    )


@numba.njit(nogil=True, cache=True)
def _bilinear(
    texels: NDArray[np.float32], offset: int, w: int, h: int, u: float, v: float, out: NDArray[np.float64]
) -> None:
    """Bilinear RGBA at (u, v), repeating, v = 1 the top row (OBJ's and bake's convention)."""
    x = (u - math.floor(u)) * w - 0.5
    y = ((1.0 - v) - math.floor(1.0 - v)) * h - 0.5
    x0, y0 = math.floor(x), math.floor(y)
    fx, fy = x - x0, y - y0
    for k in range(4):
        out[k] = 0.0
    for dy in range(2):
        for dx in range(2):
            weight = (fx if dx else 1.0 - fx) * (fy if dy else 1.0 - fy)
            xi = int(x0 + dx) % w
            yi = int(y0 + dy) % h
            row = offset + yi * w + xi
            for k in range(4):
                out[k] += weight * texels[row, k]


@numba.njit(nogil=True, cache=True)
def sample_trilinear(
    texels: NDArray[np.float32],
    levels: NDArray[np.int64],
    level_count: int,
    texture: int,
    u: float,
    v: float,
    footprint: float,
    out: NDArray[np.float64],
    scratch: NDArray[np.float64],
) -> None:
    """Trilinear RGBA of `texture` at (u, v) for a footprint of `footprint` UV units (its side):
    the two mip levels around log2(footprint x width), blended."""
    width = levels[texture, 0, 1]
    lod = math.log2(max(footprint * width, 1.0))
    lod = min(lod, level_count - 1.0)
    low = int(math.floor(lod))
    t = lod - low
    _bilinear(texels, levels[texture, low, 0], levels[texture, low, 1], levels[texture, low, 2], u, v, out)
    if t > 0.0 and low + 1 < level_count:
        _bilinear(
            texels, levels[texture, low + 1, 0], levels[texture, low + 1, 1], levels[texture, low + 1, 2], u, v, scratch
        )
        for k in range(4):
            out[k] = (1.0 - t) * out[k] + t * scratch[k]
