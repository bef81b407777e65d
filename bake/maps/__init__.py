"""The maps a bake makes: one module per kind, a driver that traces once for all of them.

- `kind.py`: what a kind declares (`MapKind`: channels, fill, how it accumulates a chunk of
  hits, how it is written and read back) and the `Chunk` of hits it is handed;
- the kinds, listed in `bake.names.MAP_KINDS`: the shape's (`normal_ts.py`, `normal_os.py`,
  `height.py`, `curvature.py`, `position.py`), those that trace rays of their own (`ao.py`,
  `bent_normal.py`, `thickness.py`) and the dense materials' (`base_color.py`,
  `metallic_roughness.py`, `occlusion.py`, `emissive.py`, `material_id.py`);
- `surface.py`: what the dense materials give at the hits (factor x texture by slot, and the
  dense mesh's own normal maps in its tangent frames);
- `baking.py`: the driver (`bake_maps`, `measure_deviation`, `Maps`, `join_tiles`);
- `padding.py`: growing every map outward from its charts (`dilate`).

A new map is one module here with its `KIND`, one line in `bake.names.MAP_KINDS`, and its tests.
"""

from bake.maps.baking import (
    Deviation,
    Maps,
    bake_maps,
    default_ao_distance,
    join_tiles,
    kind_of,
    low_poly_tangents,
    measure_deviation,
    warm_up,
)
from bake.maps.padding import dilate, padding_rings
from bake.names import MAP_NAMES

__all__ = [
    "MAP_NAMES",
    "Maps",
    "join_tiles",
    "Deviation",
    "measure_deviation",
    "bake_maps",
    "dilate",
    "padding_rings",
    "low_poly_tangents",
    "kind_of",
    "warm_up",
    "default_ao_distance",
]
