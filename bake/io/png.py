"""PNG files read here, where they are plain: 8- or 16-bit grey, grey + alpha, RGB or RGBA,
not interlaced, with no palette or tRNS chunk (every map bake writes, and most textures).

OpenImageIO reads them through libpng, inflating and unfiltering on one thread: the 2048 px
16-bit normal map of the armadillo's 5,000-face level took it 138-146 ms, this reader 77-90 ms
(ISA-L's inflate 65 ms of it; the codes turned into floats on every core); the 1024 px colour
of spot's bake 7.5 against 4.0 ms (best of 3 each). The values are OpenImageIO's to the bit: the stored codes times
float32(1 / 255) or float32(1 / 65535), colour as stored (no transfer function applied; alpha
not multiplied in). Any other PNG gives None, for OpenImageIO to read. Chunks follow the PNG
specification (W3C, third edition): every chunk's CRC is checked, the IDAT chunks inflated as
one zlib stream, each scanline unfiltered by its filter type (none, Sub, Up, Average, Paeth).
"""

import struct
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.errors import BakeError
from bake.parallel import default_threads, even_spans, run_spans

__all__ = ["read_png"]

SIGNATURE = b"\x89PNG\r\n\x1a\n"
CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}  # by colour type: grey, RGB, grey + alpha, RGBA
CRITICAL = (b"IHDR", b"PLTE", b"IDAT", b"IEND")


@numba.njit(nogil=True, cache=True)
def _paeth(a: int, b: int, c: int) -> int:
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    if pa <= pb and pa <= pc:
        return a
    return b if pb <= pc else c


@numba.njit(nogil=True, cache=True)
def _unfilter(data: NDArray[np.uint8], height: int, stride: int, bpp: int) -> tuple[NDArray[np.uint8], int]:
    """(height, stride) bytes from the filtered scanlines in `data` (a filter byte, then the
    row); the row of the first unknown filter type (-1 if none)."""
    out = np.zeros((height, stride), np.uint8)
    for y in range(height):
        start = y * (stride + 1)
        kind = data[start]
        row = data[start + 1 : start + 1 + stride]
        if kind == 0:
            out[y] = row
        elif kind == 1:
            for i in range(stride):
                left = out[y, i - bpp] if i >= bpp else 0
                out[y, i] = (row[i] + left) & 255
        elif kind == 2:
            for i in range(stride):
                up = out[y - 1, i] if y else 0
                out[y, i] = (row[i] + up) & 255
        elif kind == 3:
            for i in range(stride):
                left = np.int64(out[y, i - bpp]) if i >= bpp else 0
                up = np.int64(out[y - 1, i]) if y else 0
                out[y, i] = (row[i] + (left + up) // 2) & 255
        elif kind == 4:
            for i in range(stride):
                left = np.int64(out[y, i - bpp]) if i >= bpp else 0
                up = np.int64(out[y - 1, i]) if y else 0
                corner = np.int64(out[y - 1, i - bpp]) if y and i >= bpp else 0
                out[y, i] = (row[i] + _paeth(left, up, corner)) & 255
        else:
            return out, y
    return out, -1


@numba.njit(nogil=True, cache=True)
def _to_float(rows: NDArray[np.uint8], depth: int, out: NDArray[np.float32], first: int, end: int) -> None:
    """Rows first..end of unfiltered bytes as their codes in (H, W, C) float32 `out`, scaled to
    [0, 1] as OpenImageIO scales them (times the float32 reciprocal of the largest code)."""
    width, channels = out.shape[1], out.shape[2]
    if depth == 8:
        scale = np.float32(1.0 / 255.0)
        for y in range(first, end):
            for x in range(width):
                for c in range(channels):
                    out[y, x, c] = np.float32(rows[y, x * channels + c]) * scale
    else:
        scale = np.float32(1.0 / 65535.0)
        for y in range(first, end):
            for x in range(width):
                for c in range(channels):
                    j = 2 * (x * channels + c)
                    out[y, x, c] = np.float32((np.int64(rows[y, j]) << 8) | rows[y, j + 1]) * scale


def _walk(path: Path, data: bytes) -> tuple[tuple[int, ...], list[bytes], bool]:
    """A PNG's chunks from its signature to IEND: (IHDR's fields, the IDAT bodies, whether it is
    plain: no PLTE or tRNS). Raises BakeError where the file is a PNG but broken (cut short, a
    critical chunk's CRC wrong, no IHDR)."""
    from isal import isal_zlib

    at, header, idat, plain = len(SIGNATURE), None, [], True
    while True:
        if at + 8 > len(data):
            raise BakeError(f"{path}: cannot read image: the file ends before its IEND chunk")
        length, kind = struct.unpack_from(">I4s", data, at)
        body = data[at + 8 : at + 8 + length]
        if at + 12 + length > len(data):
            raise BakeError(
                f"{path}: cannot read image: its {kind.decode(errors='replace')} chunk runs past the end of the file"
            )
        (crc,) = struct.unpack_from(">I", data, at + 8 + length)
        # As libpng does by default: a critical chunk's CRC must hold, an ancillary one's (a
        # lower-case first letter: text, gamma, ...) need not.
        if kind in CRITICAL and isal_zlib.crc32(body, isal_zlib.crc32(kind)) != crc:
            raise BakeError(f"{path}: cannot read image: the {kind.decode(errors='replace')} chunk's CRC is wrong")
        at += 12 + length
        if kind == b"IHDR":
            if len(body) != 13:
                raise BakeError(f"{path}: cannot read image: its IHDR chunk holds {len(body)} bytes, not 13")
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind in (b"PLTE", b"tRNS"):
            plain = False
        elif kind == b"IEND":
            break
    if header is None:
        raise BakeError(f"{path}: cannot read image: no IHDR chunk")
    return header, idat, plain


def check_png(path: Path) -> None:
    """Raise BakeError where `path` is a PNG whose chunks are broken (cut short, a critical CRC
    wrong): what can be told without inflating it, a millisecond for a 4k texture."""
    data = path.read_bytes()
    if data.startswith(SIGNATURE):
        _walk(path, data)


def read_png(path: Path) -> NDArray[np.float32] | None:
    """(H, W, C) float32 of a plain PNG (see the module), as OpenImageIO reads it; None for any
    other PNG (a palette, tRNS, interlacing, 1- to 4-bit samples) or a file that is not a PNG.
    Raises BakeError where the file is a PNG but broken (a CRC, the zlib stream, a filter type)."""
    from isal import isal_zlib

    data = path.read_bytes()
    if not data.startswith(SIGNATURE):
        return None
    header, idat, plain = _walk(path, data)
    if not plain:
        return None
    width, height, depth, colour, _, _, interlace = header
    if colour not in CHANNELS or depth not in (8, 16) or interlace != 0 or not idat or not width or not height:
        return None  # OpenImageIO reads it, or says what is wrong with it
    channels = CHANNELS[colour]
    bpp = channels * depth // 8
    stride = width * bpp
    try:
        raw = isal_zlib.decompress(b"".join(idat))
    except Exception as exc:  # isal's IsalError, which its stubs do not type as an exception
        raise BakeError(f"{path}: cannot read image: its image data does not inflate ({exc})") from None
    if len(raw) < height * (stride + 1):
        raise BakeError(f"{path}: cannot read image: {len(raw)} bytes of scanlines, {height * (stride + 1)} expected")
    rows, broken = _unfilter(np.frombuffer(raw, np.uint8), height, stride, bpp)
    if broken >= 0:
        raise BakeError(f"{path}: cannot read image: scanline {broken} has an unknown filter type")
    out = np.zeros((height, width, channels), np.float32)
    run_spans(lambda a, b: _to_float(rows, depth, out, a, b), even_spans(height, 256), threads=default_threads())
    return out
