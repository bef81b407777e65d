"""Material ID: one flat colour per source material of the dense mesh, for painters' masks.

A material's colour is a function of its name alone (`material_colour`): hue, saturation and
value from bits of the name's BLAKE2b hash, so it is the same in every run and in every file
that names the material, whatever order the file lists its materials in. Faces with no
material, and every face of a mesh without materials, get NO_MATERIAL, a grey no hashed colour
takes (their saturation is at least 0.5).

A texel takes the colour of the material most of its hit samples landed on (a tie goes to the
material whose name hashes lowest), never a blend: a mean of two materials' colours would read
as a third material. The padding beyond the charts copies labels too (`MapKind.labels`): each
padding texel takes the colour most of its filled neighbours have, so a mask made from the map
holds at chart borders, in mip-maps and under bilinear filtering.

Stored as `material_id.png`, 8-bit sRGB RGB (the colours are exact 8-bit sRGB levels); black
beyond the padding.
"""

import colorsys
import hashlib
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.io import from_srgb, read_image
from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output, SampleOptions
from bake.material import Material
from bake.mesh import Mesh

__all__ = ["material_colour", "material_colours", "NO_MATERIAL", "KIND"]

NO_MATERIAL = (128, 128, 128)  # 8-bit sRGB of faces with no material
ENCODING = (
    "8-bit sRGB RGB: per texel the colour of the material most of its samples hit; a material's "
    "colour is HSV from BLAKE2b-64 of its UTF-8 name: hue = bits 0-31 / 2^32, saturation = 0.5 + "
    "0.45 * bits 32-39 / 255, value = 0.7 + 0.3 * bits 40-47 / 255 (bit 0 the least significant), "
    "each channel rounded to 8 bits"
)


def _digest(name: str) -> int:
    return int.from_bytes(hashlib.blake2b(name.encode("utf-8"), digest_size=8).digest(), "little")


def material_colour(name: str) -> tuple[int, int, int]:
    """The 8-bit sRGB colour of the material called `name` (see ENCODING)."""
    bits = _digest(name)
    hue = (bits & 0xFFFFFFFF) / 2**32
    saturation = 0.5 + 0.45 * ((bits >> 32) & 0xFF) / 255
    value = 0.7 + 0.3 * ((bits >> 40) & 0xFF) / 255
    r, g, b = colorsys.hsv_to_rgb(hue, saturation, value)
    return round(r * 255), round(g * 255), round(b * 255)


def material_colours(materials: tuple[Material, ...]) -> dict[str, str]:
    """Name -> "#rrggbb" of each material, the table a material ID map was baked with."""
    return {m.name: "#{:02x}{:02x}{:02x}".format(*material_colour(m.name)) for m in materials}


def _prepare(dense: Mesh, options: SampleOptions) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """(M + 1, 3) linear colours and (M + 1,) tie-break keys: row 0 no material, row m + 1
    material m."""
    levels = [NO_MATERIAL] + [material_colour(m.name) for m in dense.materials]
    keys = [-1] + [_digest(m.name) >> 1 for m in dense.materials]
    return from_srgb(np.asarray(levels, np.float64) / 255.0), np.asarray(keys, np.int64)


@numba.njit(nogil=True, cache=True)
def _add_majority(
    texel: NDArray[np.int64],
    hit_face: NDArray[np.int64],
    face_material: NDArray[np.int64],
    has_materials: bool,
    colours: NDArray[np.float64],
    keys: NDArray[np.int64],
    sums: NDArray[np.float64],
) -> None:
    """Each texel's majority colour, times its hit count (the driver divides by it)."""
    texels = sums.shape[0]
    # The hit samples of each texel, gathered (counting sort): samples need not be in texel order.
    starts = np.zeros(texels + 1, np.int64)
    for i in range(texel.shape[0]):
        if hit_face[i] >= 0:
            starts[texel[i] + 1] += 1
    for t in range(texels):
        starts[t + 1] += starts[t]
    fill = starts[:-1].copy()
    rows = np.zeros(starts[texels], np.int64)  # colour row of each hit sample, by texel
    for i in range(texel.shape[0]):
        if hit_face[i] >= 0:
            rows[fill[texel[i]]] = face_material[hit_face[i]] + 1 if has_materials else 0
            fill[texel[i]] += 1
    seen = np.zeros(colours.shape[0], np.int64)  # votes per colour row, reset after each texel
    for t in range(texels):
        a, b = starts[t], starts[t + 1]
        if a == b:
            continue
        best = rows[a]
        for k in range(a, b):
            seen[rows[k]] += 1
        for k in range(a, b):
            m = rows[k]
            if seen[m] > seen[best] or (seen[m] == seen[best] and keys[m] < keys[best]):
                best = m
        for k in range(a, b):
            seen[rows[k]] = 0
        for c in range(3):
            sums[t, c] += colours[best, c] * (b - a)


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    colours, keys = chunk.prepared["material_id"]
    dense = chunk.dense
    has_materials = dense.face_material is not None and len(dense.materials) > 0
    face_material = dense.face_material if has_materials else np.zeros(1, np.int64)
    assert face_material is not None
    _add_majority(chunk.texel, chunk.hit_face, face_material, has_materials, colours, keys, sums)


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    record = {
        "map": "material_id",
        "encoding": ENCODING,
        "no_material": "#{:02x}{:02x}{:02x}".format(*NO_MATERIAL),
        "colours": material_colours(options.materials),
    }
    return [Output("material_id.png", record, image, "png8colour")]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    path = folder / "material_id.png"
    return from_srgb(read_image(path)[:, :, :3]).astype(np.float32) if path.is_file() else None


KIND = MapKind(
    name="material_id",
    channels=3,
    fill=(0.0, 0.0, 0.0),
    unit=False,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
    prepare=_prepare,
    labels=True,
)
