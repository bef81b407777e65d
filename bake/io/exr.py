"""32-bit float OpenEXR files, written here: scanlines in ZIP blocks of 16, deflated on every core.

OpenImageIO writes the same files (through the OpenEXR library) on one thread: the 2048 px
height map of the 300k-face torus took it 112 ms (median of 7, alternating), this writer 56 ms
on one thread and 34 ms on two; the bake's write stage 0.38 -> 0.31 s (8 alternating runs).
The layout follows the OpenEXR file format (openexr.com, "OpenEXR File Layout"): the magic
number and version, the header's attributes sorted by name as OpenEXR writes them (the same
attributes OpenImageIO gave these files: capDate, channels, compression, dataWindow,
displayWindow, lineOrder, pixelAspectRatio, screenWindowCenter, screenWindowWidth), the table of
block offsets, then the blocks. A block holds 16 scanlines, each the row of every channel in
name order, its bytes split into the even and the odd ones and delta-coded (OpenEXR's ImfZip
predictor), then deflated as a zlib stream; a block that does not shrink is stored as it is.
OpenEXR reads them back to the bit (tests/test_io.py).
"""

import os
import struct
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.io.files import atomic_path

__all__ = ["write_float_exr"]

MAGIC = 20000630
VERSION = 2  # single-part scanline file
ZIP_COMPRESSION = 3
PIXEL_FLOAT = 2
LINES_PER_BLOCK = 16
# ISA-L's deflate level: on the torus's 2048 px height map, level 1 wrote 10.48 MB where
# OpenEXR's zlib (its level 4) wrote 10.37 MB; levels 2 and 3 took longer for 10.43 and 10.45 MB.
LEVEL = 1


def _attribute(name: str, kind: str, value: bytes) -> bytes:
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(value)) + value


def _header(width: int, height: int, channels: list[str], date: str) -> bytes:
    chlist = b"".join(c.encode() + b"\0" + struct.pack("<iB3xii", PIXEL_FLOAT, 0, 1, 1) for c in channels) + b"\0"
    window = struct.pack("<4i", 0, 0, width - 1, height - 1)
    return (
        struct.pack("<ii", MAGIC, VERSION)
        + _attribute("capDate", "string", date.encode())
        + _attribute("channels", "chlist", chlist)
        + _attribute("compression", "compression", bytes([ZIP_COMPRESSION]))
        + _attribute("dataWindow", "box2i", window)
        + _attribute("displayWindow", "box2i", window)
        + _attribute("lineOrder", "lineOrder", bytes([0]))  # increasing y
        + _attribute("pixelAspectRatio", "float", struct.pack("<f", 1.0))
        + _attribute("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0))
        + _attribute("screenWindowWidth", "float", struct.pack("<f", 1.0))
        + b"\0"
    )


@numba.njit(nogil=True, cache=True)
def _predicted(block: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """ImfZip's reordering and predictor: the even bytes then the odd ones, each byte stored as
    its difference from the one before, plus 128, modulo 256."""
    n = block.shape[0]
    half = (n + 1) // 2
    out = np.zeros(n, np.uint8)
    for i in range(n):
        out[i // 2 if i % 2 == 0 else half + i // 2] = block[i]
    previous = np.int64(out[0]) if n else 0
    for i in range(1, n):
        current = np.int64(out[i])
        out[i] = (current - previous + 384) & 255
        previous = current
    return out


def write_float_exr(
    path: str | os.PathLike[str], pixels: NDArray[np.float32], channels: tuple[str, ...], date: str, threads: int
) -> None:
    """(H, W, C) float32 `pixels` as a ZIP-compressed scanline EXR whose channels are named
    `channels` (stored in name order, as EXR requires), with `date` as its capDate; blocks
    deflated on `threads` threads. The same bytes for any thread count."""
    from isal import isal_zlib

    height, width, count = pixels.shape
    order = sorted(range(count), key=lambda c: channels[c])
    starts = range(0, height, LINES_PER_BLOCK)

    def block(top: int) -> bytes:
        # Each scanline's rows, channel after channel in name order: (16, C, W) little-endian float32.
        lines = np.moveaxis(pixels[top : top + LINES_PER_BLOCK][:, :, order], 2, 1)
        raw = np.ascontiguousarray(lines, dtype="<f4").reshape(-1).view(np.uint8)
        packed = isal_zlib.compress(_predicted(raw).data, LEVEL)
        data = packed if len(packed) < raw.size else raw.tobytes()
        return struct.pack("<ii", top, len(data)) + data

    with ThreadPoolExecutor(max(1, threads)) as pool:
        blocks = list(pool.map(block, starts))
    header = _header(width, height, [channels[c] for c in order], date)
    offsets = np.cumsum([len(header) + 8 * len(blocks)] + [len(b) for b in blocks[:-1]], dtype=np.uint64)
    with atomic_path(path) as tmp, open(tmp, "wb") as out:
        out.write(header)
        out.write(offsets.astype("<u8").tobytes())
        for b in blocks:
            out.write(b)
