"""A fast decoder for the PNGs cameras and robot controllers write: 8 or 16 bits, not interlaced, grey,
RGB or RGBA.

libpng (inside ``cv2.imdecode``) spends most of a photo-like PNG's time in zlib's inflate: 3.6-4.8 of
5.1 ms for a 640 x 480 RGB photo. ISA-L's inflate does the same in 1.9 ms, and the rows' unfiltering
here takes 0.7 ms, so the whole decode drops to about 2.9 ms (bench/bench_vision.py). Neither pyspng
nor imagecodecs was more than 25 % faster than libpng, since both inflate with zlib.

Anything else, and anything this module does not find exactly as the PNG specification has it (a bad
CRC, a chunk it does not know, an IDAT stream with too little or too much data, a bad filter byte),
returns None: libpng then decodes the image, or refuses it, just as before. So for every image this
decoder returns, the samples are the ones libpng gives, which the tests check against ``cv2.imdecode``
on generated images with every filter, depth and colour type.
"""

from __future__ import annotations

import struct
from typing import cast

import numpy as np
from isal import isal_zlib
from numba import njit
from numpy.typing import NDArray

__all__ = ["PNG_SIGNATURE", "decode_png"]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# colour type -> samples per pixel; grey + alpha (4) is rare and OpenCV widens it to four channels,
# so libpng keeps it
_CHANNELS = {0: 1, 2: 3, 6: 4}
# ancillary chunks libpng reads without changing the samples OpenCV gets (OpenCV asks libpng for no
# gamma, colour-space or background transform); tRNS (which becomes alpha), PLTE, eXIf, APNG's
# frames and every unknown chunk go to libpng instead
_PASSIVE = frozenset({b"tEXt", b"zTXt", b"iTXt", b"tIME", b"pHYs", b"gAMA", b"cHRM", b"sRGB", b"iCCP"})
# python-isal's stub declares its error an instance, not a class
_INFLATE_ERROR = cast("type[Exception]", isal_zlib.error)
_chunk_header = struct.Struct(">I4s")
_crc = struct.Struct(">I")


def decode_png(data: bytes) -> NDArray[np.uint8] | NDArray[np.uint16] | None:
    """The samples of a common PNG, (H, W, C) in the file's channel order (grey, RGB or RGBA), uint8
    or native uint16; None when libpng should decode it (see the module docstring).

    ``data`` must start with the PNG signature; its size is not checked here (the caller's limits come
    first).
    """
    if not data.startswith(PNG_SIGNATURE) or len(data) < 33:
        return None
    view = memoryview(data)
    length, kind = _chunk_header.unpack_from(data, 8)
    if kind != b"IHDR" or length != 13 or not _crc_ok(view, 8, length):
        return None
    width, height, depth, colour, compression, filtering, interlace = struct.unpack_from(">IIBBBBB", data, 16)
    channels = _CHANNELS.get(colour)
    if channels is None or depth not in (8, 16) or (compression, filtering, interlace) != (0, 0, 0):
        return None
    if width == 0 or height == 0:
        return None
    compressed = _idat_stream(view, 33)
    if compressed is None:
        return None
    bpp = channels * depth // 8
    stride = width * bpp
    expected = height * (stride + 1)
    inflater = isal_zlib.decompressobj()
    try:
        filtered = inflater.decompress(compressed, expected)
    except _INFLATE_ERROR:
        return None
    # exactly the rows, at the end of the zlib stream and nothing after it
    if len(filtered) != expected or not inflater.eof or inflater.unused_data or inflater.unconsumed_tail:
        return None
    rows, ok = _unfilter(np.frombuffer(filtered, dtype=np.uint8), height, stride, bpp)
    if not ok:
        return None
    if depth == 8:
        return rows.reshape(height, width, channels)
    return rows.view(">u2").astype(np.uint16).reshape(height, width, channels)


def _crc_ok(view: memoryview, at: int, length: int) -> bool:
    """Whether the chunk at byte ``at`` (its length field) carries the CRC of its type and data."""
    end = at + 8 + length
    if end + 4 > len(view):
        return False
    stored: int = _crc.unpack_from(view, end)[0]
    return isal_zlib.crc32(view[at + 4 : end]) == stored


def _idat_stream(view: memoryview, at: int) -> bytes | None:
    """The concatenated IDAT data of the chunks from byte ``at`` (after IHDR) to IEND, or None when a
    chunk is out of place, unknown, damaged or cut short."""
    parts: list[memoryview] = []
    idat_done = False
    n = len(view)
    while at + 12 <= n:
        length, kind = _chunk_header.unpack_from(view, at)
        if not _crc_ok(view, at, length):
            return None
        if kind == b"IDAT":
            if idat_done:
                return None  # IDAT chunks must be consecutive
            parts.append(view[at + 8 : at + 8 + length])
        elif kind == b"IEND":
            return b"".join(parts) if parts and length == 0 else None
        elif kind in _PASSIVE:
            idat_done = idat_done or bool(parts)
        else:
            return None
        at += 12 + length
    return None


@njit(cache=True, nogil=True)
def _unfilter(
    filtered: NDArray[np.uint8], height: int, stride: int, bpp: int
) -> tuple[NDArray[np.uint8], bool]:  # pragma: no cover - compiled
    """Undo the PNG filters (PNG spec, section 9): each row is its filter type byte, then ``stride``
    bytes; ``bpp`` bytes per complete pixel. False, with a partial result, on an unknown filter type.

    Flat arrays and unsigned offsets: numba then drops the negative-index wraparound from every
    access, which made the Sub filter's loop 15 % slower."""
    out = np.empty((height, stride), dtype=np.uint8)
    flat = out.reshape(height * stride)
    n = np.uint64(stride)
    lead = np.uint64(min(bpp, stride))  # the bytes with no left neighbour
    for i in range(height):
        kind = filtered[i * (stride + 1)]
        src = np.uint64(i * (stride + 1) + 1)
        dst = np.uint64(i * stride)
        above = dst - n  # only read when i > 0
        first = i == 0
        if kind == 0 or (kind == 2 and first):  # None, or Up with no row above
            for j in range(n):
                flat[dst + j] = filtered[src + j]
        elif kind == 1 or (kind == 4 and first):  # Sub; Paeth with no row above picks the left byte
            for j in range(lead):
                flat[dst + j] = filtered[src + j]
            for j in range(lead, n):
                flat[dst + j] = np.uint8(filtered[src + j] + flat[dst + j - lead])
        elif kind == 2:  # Up
            for j in range(n):
                flat[dst + j] = np.uint8(filtered[src + j] + flat[above + j])
        elif kind == 3:  # Average
            for j in range(n):
                left = np.int32(flat[dst + j - lead]) if j >= lead else np.int32(0)
                up = np.int32(0) if first else np.int32(flat[above + j])
                flat[dst + j] = np.uint8((np.int32(filtered[src + j]) + ((left + up) >> 1)) & 0xFF)
        elif kind == 4:  # Paeth, with a row above
            for j in range(lead):
                flat[dst + j] = np.uint8(filtered[src + j] + flat[above + j])  # left and upper-left are 0
            for j in range(lead, n):
                a = np.int32(flat[dst + j - lead])
                b = np.int32(flat[above + j])
                c = np.int32(flat[above + j - lead])
                pa = abs(b - c)  # |p - a| for p = a + b - c
                pb = abs(a - c)
                pc = abs(a + b - 2 * c)
                # selects, not branches: on photo rows the choice is a coin toss the predictor loses
                pred = b if pb <= pc else c
                pred = a if (pa <= pb) & (pa <= pc) else pred
                flat[dst + j] = np.uint8((np.int32(filtered[src + j]) + pred) & 0xFF)
        else:
            return out, False
    return out, True
