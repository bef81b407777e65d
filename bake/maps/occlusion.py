"""Occlusion from the dense mesh's own textures: its materials' occlusion at each sample's hit,
1 + strength * (texel - 1) with glTF's occlusionTexture (R channel, linear) and strength; 1 on
faces whose material has none. It is the occlusion the asset was painted or baked with, below
its geometry; the `ao` map is the occlusion of the dense geometry itself.

Stored as `occlusion.png`, 16-bit grey, linear, 1 = open (1 beyond the charts).
"""

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output
from bake.maps.surface import add_rows, slot_at_hits
from bake.maps.unit import read_scalar

ENCODING = "16-bit linear grey, 1 = open: the dense materials' occlusion textures at the hit"


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    values, textured = slot_at_hits(chunk, "occlusion")
    dense = chunk.dense
    occlusion = np.ones((len(values), 1))
    if textured.any():
        assert dense.face_material is not None
        strength = np.array([m.occlusion_strength for m in dense.materials], np.float64)
        s = strength[dense.face_material[chunk.hit_face[textured]]]
        occlusion[textured, 0] = 1.0 + s * (values[textured, 0] - 1.0)
    add_rows(chunk.texel, chunk.hit_face, occlusion, sums)


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    record = {"map": "occlusion", "encoding": ENCODING}
    return [Output("occlusion.png", record, image, "png16")]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    return read_scalar(folder / "occlusion.png")


KIND = MapKind(
    name="occlusion",
    channels=1,
    fill=(1.0,),
    unit=False,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
    slots=("occlusion",),
)
