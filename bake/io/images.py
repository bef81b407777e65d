"""Images in and out: 16- and 8-bit PNG and 32-bit float EXR (writers of our own, bake.io.exr),
read by OpenImageIO (plain PNGs by bake.io.png).

Row 0 is the top row; arrays are (H, W[, C]). EXR files get a fixed time stamp so two bakes
are byte-identical.
"""

import os
import struct
import types
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.errors import BakeError
from bake.io.files import atomic_path

__all__ = [
    "probe_image",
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


# PNG: zlib streams from ISA-L at level 1, scanlines with the Sub filter. For a 2048 px 16-bit
# normal map that is 0.04 s of deflate against 0.47 s for zlib at level 1 (and OpenImageIO's
# libpng), and 5% fewer bytes; an 8-bit RGB colour map took 0.63-0.93 s through OpenImageIO
# (zlib level 6) and takes 0.22-0.40 s (`_deflate_bands`). The image is encoded, filtered and
# compressed a band of rows at a time, so no full-size copy of it is made: fresh memory is slow
# to touch on some virtual machines, and an 8192 px colour map's float64 encoding alone was 1.6 GB.
PNG_LEVEL = 1
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_GAMMA_LINEAR = 100_000  # gAMA is 1 / gamma * 100000: 1.0, linear samples
PNG_GAMMA_SRGB = 45_455  # 1 / 2.2, what the PNG specification pairs with an sRGB chunk
# cHRM of the sRGB primaries and D65 white (x, y times 100000), also paired with sRGB.
PNG_CHROMATICITIES_SRGB = (31_270, 32_900, 64_000, 33_000, 30_000, 60_000, 15_000, 6_000)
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


@numba.njit(nogil=True, cache=True)
def png8_rows(samples: NDArray[np.uint8], above: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The filtered scanlines of an 8-bit PNG of (H, W, C) `samples`, whose row above is `above`
    (W * C bytes; zeros for the image's first row): (H, 1 + W * C) bytes, each row filter type 2
    (Up) followed by each byte minus the one above it, modulo 256. Up compresses baked colour
    maps best of the five filters here (2048 px RGB: Up 1.07 MB, Paeth 1.11, Sub 1.13 at zlib 6)."""
    height, width, channels = samples.shape
    flat = samples.reshape(height, width * channels)
    out = np.zeros((height, 1 + width * channels), np.uint8)
    for y in range(height):
        out[y, 0] = 2
        for i in range(width * channels):
            up = flat[y - 1, i] if y > 0 else above[i]
            out[y, 1 + i] = (flat[y, i] - up) & 255
    return out


def _write_png(
    path: str | os.PathLike[str],
    shape: tuple[int, int, int],
    depth: int,
    rows: Callable[[int, int], NDArray[np.uint8]],
    *,
    srgb: bool = False,
) -> None:
    """A PNG of `shape` (H, W, C) at `depth` bits, whose filtered scanlines `rows(top, bottom)`
    gives a band at a time; tagged linear (gAMA 1.0), or sRGB with the gAMA and cHRM the PNG
    specification pairs with it. 16-bit images are deflated by ISA-L, 8-bit ones, the maps a
    glTF ships, by zlib at level 6 (`_deflate_bands`): a quarter smaller (2048 px RGB colour:
    1.07 MB against ISA-L's 1.41-1.51 MB at levels 1 to 3), where ISA-L makes 16-bit normal maps
    smaller than zlib does (10.5 MB against 10.8 MB at level 6)."""
    height, width, channels = shape
    if channels not in PNG_COLOUR_TYPES:
        raise BakeError(f"{path}: a PNG holds 1 to 4 channels, not {channels}")
    header = struct.pack(">IIBBBBB", width, height, depth, PNG_COLOUR_TYPES[channels], 0, 0, 0)
    strip = max(1, PNG_STRIP_BYTES // (1 + width * channels * depth // 8))
    with atomic_path(path) as tmp, open(tmp, "wb") as out:
        out.write(PNG_SIGNATURE)
        _write_png_chunk(out, b"IHDR", header)
        if srgb:
            _write_png_chunk(out, b"sRGB", bytes([0]))  # perceptual rendering intent
            _write_png_chunk(out, b"gAMA", struct.pack(">I", PNG_GAMMA_SRGB))
            _write_png_chunk(out, b"cHRM", struct.pack(">8I", *PNG_CHROMATICITIES_SRGB))
        else:
            _write_png_chunk(out, b"gAMA", struct.pack(">I", PNG_GAMMA_LINEAR))
        for compressed in _deflate_bands(rows, height, strip, isal=depth == 16):
            _write_png_chunk(out, b"IDAT", compressed)
        _write_png_chunk(out, b"IEND", b"")


PNG8_LEVEL = 6
ZLIB_HEADER = b"\x78\x9c"  # deflate, 32 KB window, default level


def _deflate_bands(
    rows: Callable[[int, int], NDArray[np.uint8]], height: int, strip: int, *, isal: bool = False
) -> Iterator[bytes]:
    """One zlib stream of every band's scanlines, the bands filtered and deflated on all cores,
    each by a compressor of its own ended by a full flush, as pigz does (so the bytes do not
    depend on the threads), joined in order with the stream's header and Adler-32: by zlib at
    PNG8_LEVEL, or with `isal` by ISA-L at PNG_LEVEL. A 2048 px RGB colour map: 0.6 s of zlib's
    deflate on one core. 16-bit normal maps of the torus, as one ISA-L stream and in bands on two
    cores (medians of 5): 4096 px 317-383 -> 180-185 ms, 2048 px 78-82 -> 49-52 ms, 0.06 % and
    0.03 % larger; a bake's write stage, which writes its maps side by side already, gains
    nothing (4096 px, 6 alternating runs: 0.945 s against 0.96), a bake of one map does."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor
    from itertools import islice

    from bake.parallel import default_threads

    tops = list(range(0, height, strip))
    threads = max(1, min(default_threads(), len(tops)))

    library: types.ModuleType = zlib
    if isal:
        from isal import isal_zlib as library
    level = PNG_LEVEL if isal else PNG8_LEVEL

    def deflate(k: int) -> tuple[NDArray[np.uint8], bytes]:
        band = rows(tops[k], min(tops[k] + strip, height))
        compressor = library.compressobj(level, library.DEFLATED, -15)
        last = k == len(tops) - 1
        data = compressor.compress(band.data.cast("B"))
        return band, data + compressor.flush(library.Z_FINISH if last else library.Z_FULL_FLUSH)

    check = zlib.adler32(b"")
    yield ZLIB_HEADER
    with ThreadPoolExecutor(threads) as pool:
        # At most two bands per thread in flight: the image is never held whole.
        waiting = iter(range(len(tops)))
        ahead = deque(pool.submit(deflate, k) for k in islice(waiting, 2 * threads))
        while ahead:
            band, compressed = ahead.popleft().result()
            following = next(waiting, None)
            if following is not None:
                ahead.append(pool.submit(deflate, following))
            check = zlib.adler32(band.data.cast("B"), check)
            yield compressed
    yield struct.pack(">I", check)


def _with_channels(pixels: NDArray[Any]) -> NDArray[Any]:
    """(H, W) as (H, W, 1); (H, W, C) as it is."""
    return pixels[:, :, None] if pixels.ndim == 2 else pixels


def write_png16(
    path: str | os.PathLike[str], pixels: NDArray[np.floating], *, scale: float = 1.0, offset: float = 0.0
) -> None:
    """16-bit PNG of clip(pixels * scale + offset, 0, 1); (H, W[, C]), C in 1..4; row 0 is the top row; linear."""
    image = _with_channels(np.ascontiguousarray(pixels, dtype=np.float32))
    _write_png(path, image.shape, 16, lambda top, bottom: png16_rows(image[top:bottom], float(scale), float(offset)))


def _write_png8(
    path: str | os.PathLike[str],
    pixels: NDArray[np.floating],
    encode: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    *,
    srgb: bool,
) -> None:
    """8-bit PNG of rint(clip(encode(band), 0, 1) * 255) for each band of rows of `pixels`
    (H, W[, C])."""
    image = _with_channels(np.asarray(pixels))

    def rows(top: int, bottom: int) -> NDArray[np.uint8]:
        # The row above the band, encoded again for the Up filter of the band's first row.
        start = max(top - 1, 0)
        band = np.clip(encode(np.asarray(image[start:bottom], dtype=np.float64)), 0.0, 1.0)
        samples = np.ascontiguousarray(np.rint(band * 255.0).astype(np.uint8))
        above = samples[0].reshape(-1) if top > 0 else np.zeros(samples[0].size, np.uint8)
        return png8_rows(samples[top - start :], above)

    _write_png(path, image.shape, 8, rows, srgb=srgb)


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
    _write_png8(path, rgb, to_srgb, srgb=True)


def _colour(rgba: NDArray[np.float64]) -> NDArray[np.float64]:
    """Colour sRGB-encoded, alpha (a 4th channel) linear, both clipped to [0, 1]."""
    encoded = to_srgb(rgba[..., :3])
    if rgba.shape[-1] == 4:
        encoded = np.concatenate([encoded, np.clip(rgba[..., 3:4], 0.0, 1.0)], axis=-1)
    return encoded


def write_png8_colour(path: str | os.PathLike[str], rgba: NDArray[np.floating]) -> None:
    """8-bit PNG of a linear (H, W, 3 or 4) colour image in [0, 1]: colour sRGB-encoded, alpha
    (if any) linear, as PNG and glTF's baseColorTexture define them."""
    _write_png8(path, rgba, _colour, srgb=True)


def _clipped(values: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.clip(values, 0.0, 1.0)


def write_png8_display(path: str | os.PathLike[str], display: NDArray[np.floating]) -> None:
    """8-bit sRGB PNG of values already encoded for display, such as a colour map's colours."""
    _write_png8(path, display, _clipped, srgb=True)


def write_png8_linear(path: str | os.PathLike[str], pixels: NDArray[np.floating]) -> None:
    """8-bit PNG of data in [0, 1] as it is (clipped), tagged linear: glTF's metallic-roughness
    and occlusion textures."""
    _write_png8(path, pixels, _clipped, srgb=False)


def write_exr(path: str | os.PathLike[str], pixels: NDArray[np.floating], *, channels: tuple[str, ...]) -> None:
    """32-bit float EXR, zip-compressed, with a fixed DateTime so bakes are byte-identical
    (bake.io.exr, on every core)."""
    from bake.io.exr import write_float_exr
    from bake.parallel import default_threads

    image = _with_channels(np.asarray(pixels, dtype=np.float32))
    if len(channels) != image.shape[2]:
        raise BakeError(f"{path}: {len(channels)} channel names for {image.shape[2]} channels")
    write_float_exr(path, image, channels, FIXED_DATETIME, default_threads())


def read_image(path: str | os.PathLike[str]) -> NDArray[np.float32]:
    """(H, W, C) float32; row 0 is the top row; integer formats are scaled to [0, 1]; colour
    with alpha as stored (not multiplied by it)."""
    import OpenImageIO as oiio

    from bake import _forksafe
    from bake.io.png import read_png

    if str(path).lower().endswith(".png") and os.path.isfile(path):
        plain = read_png(Path(path))  # every PNG bake writes, faster; None for the others
        if plain is not None:
            return plain
    _forksafe.mark("OpenImageIO")

    # Straight (unassociated) alpha, as PNG, TGA and glTF define it: by default OpenImageIO
    # multiplies the colour of an RGBA PNG by its alpha as it reads it.
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), config)
    if inp is None:
        raise BakeError(f"{path}: cannot read image: {oiio.geterror()}")
    try:
        pixels = inp.read_image(format=oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None:
        raise BakeError(f"{path}: cannot read image")
    return np.asarray(pixels, dtype=np.float32).reshape(inp.spec().height, inp.spec().width, -1)


def probe_image(path: str | os.PathLike[str]) -> None:
    """Raise BakeError where `path` cannot be an image bake reads: not there, or its header
    unreadable, or (a PNG) its chunks broken. Cheap, so that a bake refuses a broken texture
    before its long stages; a file whose pixel data is broken past its header is found when read."""
    from bake import _forksafe
    from bake.io.png import SIGNATURE, check_png

    path = Path(path)
    try:
        with open(path, "rb") as f:
            png = f.read(len(SIGNATURE)) == SIGNATURE
    except OSError as exc:
        raise BakeError(f"{path}: cannot read image: {exc.strerror or exc}") from None
    if png:
        check_png(path)
        return
    import OpenImageIO as oiio

    _forksafe.mark("OpenImageIO")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise BakeError(f"{path}: cannot read image: {oiio.geterror()}")
    inp.close()
