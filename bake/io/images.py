"""Images in and out: 16-bit PNG (a writer of our own), 8-bit sRGB PNG and EXR (OpenImageIO).

Row 0 is the top row; arrays are (H, W[, C]). EXR files get a fixed time stamp so two bakes
are byte-identical.
"""

import os
import struct
import zlib
from pathlib import Path
from typing import Any, BinaryIO

import numba
import numpy as np
from numpy.typing import NDArray

from bake.errors import BakeError
from bake.io.files import atomic_path

__all__ = [
    "write_png16",
    "write_png8_srgb",
    "write_png8_display",
    "write_png8_colour",
    "write_exr",
    "read_image",
    "to_srgb",
    "from_srgb",
    "FIXED_DATETIME",
]

# EXR writers stamp the current time; a fixed stamp keeps two bakes byte-identical.
FIXED_DATETIME = "2000:01:01 00:00:00"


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


@numba.njit(nogil=True, cache=True)
def png16_rows(image: NDArray[np.float32], scale: float, offset: float) -> NDArray[np.uint8]:
    """The filtered scanlines of a 16-bit PNG of round(clip(image * scale + offset, 0, 1) * 65535).

    (H, W, C) in, C-contiguous, (H, 1 + W * C * 2) bytes out: each row is filter type 1 (Sub)
    followed by its big-endian samples minus those of the pixel to the left, byte by byte,
    modulo 256.
    """
    height, width, channels = image.shape
    flat = image.reshape(height, width * channels)
    out = np.zeros((height, 1 + width * channels * 2), np.uint8)
    left = np.zeros(channels, np.int64)
    for y in range(height):
        out[y, 0] = 1
        left[:] = 0
        j = 1
        for i in range(width * channels):
            v = min(max(flat[y, i] * scale + offset, 0.0), 1.0)
            q = int(v * 65535.0 + 0.5)
            c = i % channels
            p = left[c]
            out[y, j] = ((q >> 8) - (p >> 8)) & 255
            out[y, j + 1] = ((q & 255) - (p & 255)) & 255
            left[c] = q
            j += 2
    return out


def write_png16(
    path: str | os.PathLike[str], pixels: NDArray[np.floating], *, scale: float = 1.0, offset: float = 0.0
) -> None:
    """16-bit PNG of clip(pixels * scale + offset, 0, 1); (H, W[, C]), C in 1..4; row 0 is the top row; linear."""
    from isal import isal_zlib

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


def from_srgb(encoded: NDArray[np.floating]) -> NDArray[np.float64]:
    """sRGB-encoded values in [0, 1] (clipped) to linear light (IEC 61966-2-1), `to_srgb`'s inverse."""
    value = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return np.asarray(np.where(value <= 0.04045, value / 12.92, ((value + 0.055) / 1.055) ** 2.4))


def write_png8_srgb(path: str | os.PathLike[str], rgb: NDArray[np.floating]) -> None:
    """8-bit sRGB PNG of a linear (H, W, 3) image in [0, 1], for looking at renders."""
    write_png8_display(path, to_srgb(rgb))


def write_png8_colour(path: str | os.PathLike[str], rgba: NDArray[np.floating]) -> None:
    """8-bit PNG of a linear (H, W, 3 or 4) colour image in [0, 1]: colour sRGB-encoded, alpha
    (if any) linear, as PNG and glTF's baseColorTexture define them."""
    image = np.asarray(rgba, dtype=np.float64)
    encoded = to_srgb(image[..., :3])
    if image.shape[-1] == 4:
        encoded = np.concatenate([encoded, np.clip(image[..., 3:4], 0.0, 1.0)], axis=-1)
    write_png8_display(path, encoded)


def write_png8_display(path: str | os.PathLike[str], display: NDArray[np.floating]) -> None:
    """8-bit sRGB PNG of values already encoded for display, such as a colour map's colours."""
    import OpenImageIO as oiio

    pixels = np.rint(np.clip(np.asarray(display, dtype=np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)
    _write_image(Path(path), pixels, oiio.UINT8, {"png:compressionLevel": 6, "oiio:ColorSpace": "sRGB"})


def write_png8_linear(path: str | os.PathLike[str], pixels: NDArray[np.floating]) -> None:
    """8-bit PNG of data in [0, 1] as it is (clipped), tagged linear: glTF's metallic-roughness
    and occlusion textures."""
    import OpenImageIO as oiio

    encoded = np.rint(np.clip(np.asarray(pixels, dtype=np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)
    _write_image(Path(path), encoded, oiio.UINT8, {"png:compressionLevel": 6, "oiio:ColorSpace": "linear"})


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
