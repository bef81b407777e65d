"""What bake reads and writes: meshes (by a table of readers), images, the GLB, and the bake
folder (staged, then committed by renames).

- `meshes.py`: `load_mesh` (READERS: one reader per file suffix) and `write_obj`;
- `obj.py`: the fast reader of plain OBJ files;
- `images.py`: 16-bit PNG, 8-bit sRGB PNG, EXR, `read_image`;
- `gltf.py`: the low-poly as a GLB with its PBR material, and a chain of levels as one GLB (MSFT_lod);
- `gltf_check.py`: a glTF's structure checked before trimesh reads it, and what bake reads itself;
- `mtl.py`: an OBJ's material library;
- `files.py`: atomic writes, checksums, the umask;
- `folder.py`: the staging folder of a bake and its commit.
"""

from bake.io.files import atomic_path, sha256, umask, write_text
from bake.io.folder import check_file_output, check_output, staging
from bake.io.images import (
    FIXED_DATETIME,
    from_srgb,
    read_image,
    to_srgb,
    write_exr,
    write_png8_colour,
    write_png8_display,
    write_png8_linear,
    write_png8_srgb,
    write_png16,
)
from bake.io.meshes import MESH_SUFFIXES, READERS, as_read, load_clean, load_mesh, side_files, write_obj

__all__ = [
    "MESH_SUFFIXES",
    "READERS",
    "FIXED_DATETIME",
    "load_mesh",
    "load_clean",
    "as_read",
    "side_files",
    "write_obj",
    "write_png16",
    "write_png8_srgb",
    "write_png8_display",
    "write_png8_linear",
    "write_png8_colour",
    "write_exr",
    "read_image",
    "to_srgb",
    "from_srgb",
    "write_text",
    "check_output",
    "check_file_output",
    "atomic_path",
    "sha256",
    "umask",
    "staging",
]
