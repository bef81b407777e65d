"""The names of what bake makes: map kinds and relief techniques.

Kept apart from the numerical code (numba, Embree) so that the command line can list them,
and `bake --help` answer, without loading it.
"""

__all__ = ["MAP_KINDS", "MAP_NAMES", "DEFAULT_MAPS", "APPEARANCE_MAPS", "TECHNIQUES", "UP_AXES"]

# The map kinds, in the order they are baked and listed: name -> the module that defines it
# (its `KIND`, a bake.maps.kind.MapKind). A new map is a new module and one line here.
MAP_KINDS = {
    "normal_ts": "bake.maps.normal_ts",
    "normal_os": "bake.maps.normal_os",
    "height": "bake.maps.height",
    "ao": "bake.maps.ao",
    "base_color": "bake.maps.base_color",
    "metallic_roughness": "bake.maps.metallic_roughness",
    "occlusion": "bake.maps.occlusion",
    "emissive": "bake.maps.emissive",
    "curvature": "bake.maps.curvature",
    "thickness": "bake.maps.thickness",
    "bent_normal": "bake.maps.bent_normal",
    "position": "bake.maps.position",
    "material_id": "bake.maps.material_id",
}
MAP_NAMES = tuple(MAP_KINDS)
# The maps of the dense mesh's shape, which every mesh feeds (bake_maps' default).
DEFAULT_MAPS = ("normal_ts", "normal_os", "height")
# What `bake run` and `bake maps` make unless `maps` says otherwise (settings.maps None): the shape's
# maps, these of its appearance where the dense mesh has them (bake.pipeline.default_maps), and
# `ao`. Curvature, thickness, bent normals, positions and material IDs are asked for by name.
APPEARANCE_MAPS = ("base_color", "metallic_roughness", "occlusion", "emissive")

# UDIM tiles in one row, 1001 to 1010: tile k (from 0) holds u in [k, k + 1], v in [0, 1].
MAX_TILES = 10
FIRST_TILE = 1001

# Relief techniques of the verification renderer (bake.render), plainest first.
TECHNIQUES = ("vertex", "normal_os", "normal_ts", "bump", "parallax", "pom", "displace")

# The up axis of a mesh, which the renderer's views circle: +Y by glTF's specification and by
# the convention of most OBJ, PLY and STL scans (spot, the armadillo); +Z for CAD and for
# bake's own fixtures.
UP_AXES = ("y", "z")
