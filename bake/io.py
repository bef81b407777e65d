"""Meshes in (trimesh, processing off), images and meshes out (OpenImageIO, OBJ), atomically.

Loading keeps vertex and face order; plain OBJ files take a fast reader (_obj.py)
that gives what trimesh gives, everything else goes through trimesh. glTF's flipped v is converted by trimesh on
load, so every Mesh here uses the OBJ convention (v = 1 is the top image row).
Every writer goes through a temporary file in the target folder and a rename, so
a reader never sees half a file.
"""

import hashlib
import os
import struct
import tempfile
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray

from bake.errors import BakeError, MeshError
from bake.mesh import Mesh, validate

__all__ = [
    "MESH_SUFFIXES",
    "load_mesh",
    "write_obj",
    "write_png16",
    "write_png8_srgb",
    "to_srgb",
    "write_exr",
    "read_image",
    "write_text",
    "atomic_path",
    "sha256",
    "umask",
]

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")

# EXR writers stamp the current time; a fixed stamp keeps two bakes byte-identical.
FIXED_DATETIME = "2000:01:01 00:00:00"


def sha256(path: str | os.PathLike[str]) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_mesh(path: str | os.PathLike[str]) -> Mesh:
    """Read a triangle mesh without reordering anything, and validate it.

    Raises
    ------
    MeshError
        Unreadable or unsupported file, no faces, non-finite coordinates, bad indices.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: no such file")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{path}: unsupported mesh format {path.suffix!r} (expected one of {', '.join(MESH_SUFFIXES)})")
    if path.suffix.lower() == ".obj":
        from bake._obj import read_plain_obj

        try:
            plain = read_plain_obj(path.read_bytes())
        except OSError as exc:
            raise MeshError(f"{path}: cannot read the file: {_one_line(exc)}") from None
        if plain is not None:
            positions, faces, uvs, normals = plain
            return validate(Mesh(positions=positions, faces=faces, uvs=uvs, normals=normals), str(path))
    import trimesh

    try:
        loaded = trimesh.load(path, process=False)
    except Exception as exc:  # trimesh raises many types for a broken file
        raise MeshError(f"{path}: cannot read the file: {_one_line(exc)}") from None
    parts = _parts(loaded)
    if not parts:
        raise MeshError(f"{path}: the file holds no triangle mesh")
    mesh = _concatenate(parts)
    return validate(mesh, str(path))


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:200]


def _parts(loaded: object) -> list[Mesh]:
    import trimesh

    if isinstance(loaded, trimesh.Trimesh):
        return [_from_trimesh(loaded, np.eye(4))]
    if isinstance(loaded, trimesh.Scene):
        parts = []
        for node in loaded.graph.nodes_geometry:
            transform, name = loaded.graph[node]
            geometry = loaded.geometry[name]
            if isinstance(geometry, trimesh.Trimesh):
                parts.append(_from_trimesh(geometry, np.asarray(transform, dtype=np.float64)))
        return parts
    return []


def _from_trimesh(tm: object, transform: NDArray[np.float64]) -> Mesh:
    import trimesh

    assert isinstance(tm, trimesh.Trimesh)
    positions = np.array(tm.vertices, dtype=np.float64)
    faces = np.array(tm.faces, dtype=np.int64).reshape(-1, 3)
    # Only normals that came from the file are kept; trimesh computes others lazily.
    normals = tm._cache.cache.get("vertex_normals")
    normals = None if normals is None else np.array(normals, dtype=np.float64)
    uvs = None
    uv = getattr(tm.visual, "uv", None)
    if uv is not None and len(uv) == len(positions):
        uvs = np.array(uv, dtype=np.float64)
    if not np.array_equal(transform, np.eye(4)):
        positions = positions @ transform[:3, :3].T + transform[:3, 3]
        if normals is not None:
            normals = normals @ np.linalg.inv(transform[:3, :3])
    return Mesh(positions=positions, faces=faces, uvs=uvs, normals=normals)


def _concatenate(parts: list[Mesh]) -> Mesh:
    if len(parts) == 1:
        return parts[0]
    offsets = np.cumsum([0] + [p.vertex_count for p in parts])
    uvs = normals = None
    if all(p.uvs is not None for p in parts):
        uvs = np.concatenate([p.uvs for p in parts if p.uvs is not None])
    if all(p.normals is not None for p in parts):
        normals = np.concatenate([p.normals for p in parts if p.normals is not None])
    return Mesh(
        positions=np.concatenate([p.positions for p in parts]),
        faces=np.concatenate([p.faces + o for p, o in zip(parts, offsets, strict=False)]),
        uvs=uvs,
        normals=normals,
    )


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        # mkstemp makes owner-only files; outputs get the usual umask permissions.
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# Read once: os.umask is process-wide, and setting it from writer threads would race.
_UMASK = _read_umask()


def umask() -> int:
    """The process umask at import time."""
    return _UMASK


def write_text(path: str | os.PathLike[str], text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def _write_lines(path: str | os.PathLike[str], write: Callable[[object], None]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as f:
        write(f)


def write_obj(path: str | os.PathLike[str], mesh: Mesh, *, header: str = "") -> None:
    """OBJ with v, vt (if uvs), vn (if normals) and f lines, one index per vertex.

    Coordinates are written with 17 significant digits so that float64 survives the
    round trip, and faces keep their order.
    """

    def write(f: object) -> None:
        assert hasattr(f, "write")
        for line in header.splitlines():
            f.write(f"# {line}\n")
        f.write("".join("v %.17g %.17g %.17g\n" % tuple(p) for p in mesh.positions.tolist()))
        if mesh.uvs is not None:
            f.write("".join("vt %.17g %.17g\n" % tuple(t) for t in mesh.uvs.tolist()))
        if mesh.normals is not None:
            f.write("".join("vn %.17g %.17g %.17g\n" % tuple(n) for n in mesh.normals.tolist()))
        one = (mesh.faces + 1).tolist()
        if mesh.uvs is not None and mesh.normals is not None:
            f.write("".join("f {0}/{0}/{0} {1}/{1}/{1} {2}/{2}/{2}\n".format(*t) for t in one))
        elif mesh.uvs is not None:
            f.write("".join("f {0}/{0} {1}/{1} {2}/{2}\n".format(*t) for t in one))
        elif mesh.normals is not None:
            f.write("".join("f {0}//{0} {1}//{1} {2}//{2}\n".format(*t) for t in one))
        else:
            f.write("".join("f {0} {1} {2}\n".format(*t) for t in one))

    _write_lines(path, write)


def _write_image(path: Path, pixels: NDArray[np.generic], fmt: Any, attributes: dict[str, Any]) -> None:
    import OpenImageIO as oiio

    from bake import _forksafe

    _forksafe.mark("OpenImageIO")

    if pixels.ndim == 2:
        # A 2-D array is written scrambled by OpenImageIO: give it a channel axis.
        pixels = pixels[:, :, None]
    height, width, channels = pixels.shape
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise BakeError(f"{path}: cannot write image: {oiio.geterror()}")
        spec = oiio.ImageSpec(width, height, channels, fmt)
        for key, value in attributes.items():
            spec.attribute(key, value)
        ok = out.open(str(tmp), spec) and out.write_image(np.ascontiguousarray(pixels))
        out.close()
        if not ok:
            raise BakeError(f"{path}: cannot write image: {out.geterror()}")


# PNG: zlib streams from ISA-L at level 1, scanlines with the Sub filter. For a 2048 px 16-bit
# normal map that is 0.04 s of deflate against 0.47 s for zlib at level 1 (and OpenImageIO's
# libpng), and 5% fewer bytes. The image is filtered and compressed a strip of rows at a time,
# so no full-size byte buffer is made: fresh memory is slow to touch on some virtual machines.
PNG_LEVEL = 1
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_GAMMA_LINEAR = 100_000  # gAMA is 1 / gamma * 100000: 1.0, linear samples
PNG_COLOUR_TYPES = {1: 0, 2: 4, 3: 2, 4: 6}  # by channel count: grey, grey + alpha, RGB, RGBA
PNG_STRIP_BYTES = 1 << 20  # filtered bytes per strip, about one IDAT chunk each


def _write_png_chunk(out: BinaryIO, kind: bytes, data: bytes) -> None:
    out.write(struct.pack(">I", len(data)))
    out.write(kind)
    out.write(data)
    out.write(struct.pack(">I", zlib.crc32(data, zlib.crc32(kind))))


def write_png16(
    path: str | os.PathLike[str], pixels: NDArray[np.floating], *, scale: float = 1.0, offset: float = 0.0
) -> None:
    """16-bit PNG of clip(pixels * scale + offset, 0, 1); (H, W[, C]), C in 1..4; row 0 is the top row; linear."""
    from isal import isal_zlib

    from bake._kernels import png16_rows

    image = np.ascontiguousarray(pixels, dtype=np.float32)
    if image.ndim == 2:
        image = image[:, :, None]
    height, width, channels = image.shape
    if channels not in PNG_COLOUR_TYPES:
        raise BakeError(f"{path}: a PNG holds 1 to 4 channels, not {channels}")
    header = struct.pack(">IIBBBBB", width, height, 16, PNG_COLOUR_TYPES[channels], 0, 0, 0)
    strip = max(1, PNG_STRIP_BYTES // (1 + width * channels * 2))
    with atomic_path(path) as tmp, open(tmp, "wb") as out:
        out.write(PNG_SIGNATURE)
        _write_png_chunk(out, b"IHDR", header)
        _write_png_chunk(out, b"gAMA", struct.pack(">I", PNG_GAMMA_LINEAR))
        stream = isal_zlib.compressobj(PNG_LEVEL)
        for top in range(0, height, strip):
            rows = png16_rows(image[top : top + strip], float(scale), float(offset))
            compressed = stream.compress(memoryview(rows).cast("B"))
            if compressed:
                _write_png_chunk(out, b"IDAT", compressed)
        _write_png_chunk(out, b"IDAT", stream.flush())
        _write_png_chunk(out, b"IEND", b"")


def to_srgb(rgb: NDArray[np.floating]) -> NDArray[np.float64]:
    """Linear light in [0, 1] (clipped) to sRGB-encoded values in [0, 1] (IEC 61966-2-1)."""
    linear = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    return np.asarray(np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055))


def write_png8_srgb(path: str | os.PathLike[str], rgb: NDArray[np.floating]) -> None:
    """8-bit sRGB PNG of a linear (H, W, 3) image in [0, 1], for looking at renders."""
    import OpenImageIO as oiio

    pixels = np.rint(to_srgb(rgb) * 255.0).astype(np.uint8)
    _write_image(Path(path), pixels, oiio.UINT8, {"png:compressionLevel": 6, "oiio:ColorSpace": "sRGB"})


def write_exr(path: str | os.PathLike[str], pixels: NDArray[np.floating], *, channels: tuple[str, ...]) -> None:
    """32-bit float EXR, zip-compressed, with a fixed DateTime so bakes are byte-identical."""
    import OpenImageIO as oiio

    pixels = np.asarray(pixels, dtype=np.float32)
    attributes = {"DateTime": FIXED_DATETIME, "compression": "zip"}
    if len(channels) == 1:
        attributes["oiio:ChannelNames"] = channels[0]
    _write_image(Path(path), pixels, oiio.FLOAT, attributes)


def read_image(path: str | os.PathLike[str]) -> NDArray[np.float32]:
    """(H, W, C) float32; row 0 is the top row; integer formats are scaled to [0, 1]."""
    import OpenImageIO as oiio

    from bake import _forksafe

    _forksafe.mark("OpenImageIO")

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise BakeError(f"{path}: cannot read image: {oiio.geterror()}")
    try:
        pixels = inp.read_image(format=oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None:
        raise BakeError(f"{path}: cannot read image")
    return np.asarray(pixels, dtype=np.float32).reshape(inp.spec().height, inp.spec().width, -1)
