"""Image decoding with limits: the type from the content, the size from the header before decoding.

A 20,000 x 20,000 PNG of a few kilobytes (a "pixel bomb") must be refused before a decoder allocates
1.2 GB for it, so each supported format's header is read here, by hand, for its dimensions.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core.vision.png import decode_png
from app.errors import ImageDecodeError, ImageTooLargeError, UnsupportedImageTypeError

__all__ = [
    "DEFAULT_MAX_BYTES",
    "DEFAULT_MAX_PIXELS",
    "MAX_JPEG_SCANS",
    "DecodedImage",
    "ImageFormat",
    "decode_image",
    "gif_frames",
    "jpeg_scans",
    "read_dimensions",
    "sniff_format",
]

DEFAULT_MAX_BYTES = 20 * 1024 * 1024
DEFAULT_MAX_PIXELS = 40_000_000
MIN_ALPHA_FRACTION = 0.005
# libjpeg re-reads the whole image for every scan, repeated ones too: 3,000 extra 23-byte scans made a
# 280 kB 6000 x 6000 JPEG take 3.3 s to decode. Encoders write about 10 (progressive) or 1 to 4.
MAX_JPEG_SCANS = 256


class ImageFormat(Enum):
    PNG = "png"
    JPEG = "jpeg"
    BMP = "bmp"
    TIFF = "tiff"
    GIF = "gif"  # single-frame only: MPEG-7 and other silhouette sets ship as GIF


@dataclass(frozen=True)
class DecodedImage:
    """An image as RGB uint8 (H, W, 3), with its alpha as a mask when it has a meaningful one.

    ``alpha_mask`` is (H, W) bool, True where opaque, or None when the image has no alpha channel or
    one that is opaque (or transparent) on all but 0.5 % of the pixels. ``bit_depth`` is the
    source's (8 or 16); 16-bit data is scaled to 8 bits.
    """

    rgb: NDArray[np.uint8]
    alpha_mask: NDArray[np.bool_] | None
    format: ImageFormat
    bit_depth: int
    channels: int

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in px."""
        return int(self.rgb.shape[1]), int(self.rgb.shape[0])


def sniff_format(data: bytes) -> ImageFormat:
    """The format from the leading bytes. Raises UnsupportedImageTypeError or ImageDecodeError (empty)."""
    if not data:
        raise ImageDecodeError("the image is empty (0 bytes)")
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return ImageFormat.PNG
    if data.startswith(b"\xff\xd8\xff"):
        return ImageFormat.JPEG
    if data.startswith(b"BM"):
        return ImageFormat.BMP
    if data.startswith((b"II*\x00", b"MM\x00*")):
        return ImageFormat.TIFF
    if data.startswith((b"GIF87a", b"GIF89a")):
        return ImageFormat.GIF
    shown = data[:8].hex(" ")
    raise UnsupportedImageTypeError(
        f"unsupported image type (first bytes {shown}): send PNG, JPEG, BMP, TIFF or GIF"
    )


def _png_dimensions(data: bytes) -> tuple[int, int]:
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise ImageDecodeError("truncated or corrupt PNG: no IHDR header")
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def _jpeg_dimensions(data: bytes) -> tuple[int, int]:
    # walk the marker segments to the first start-of-frame (SOF0..SOF15 but DHT, JPG, DAC)
    i = 2
    n = len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            raise ImageDecodeError(f"corrupt JPEG: no marker at byte {i}")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if i + 9 > n:
                break
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return width, height
        if marker == 0xD9 or length < 2:
            break
        i += 2 + length
    raise ImageDecodeError("truncated or corrupt JPEG: no frame header")


# in entropy-coded data a 0xFF byte is followed by 0x00 (stuffing), a restart marker or the next marker
_MARKER_AFTER_SCAN = re.compile(rb"\xff[^\x00\xd0-\xd7\xff]")


def jpeg_scans(data: bytes, stop_after: int = MAX_JPEG_SCANS + 1) -> int:
    """The number of scans (SOS segments) before the end of a JPEG's image, counting no further than
    ``stop_after``, by walking its segments (nothing is decoded)."""
    i, n, scans = 2, len(data), 0
    while i + 4 <= n and data[i] == 0xFF and scans < stop_after:
        marker = data[i + 1]
        if marker == 0xFF:
            i += 1
            continue
        if marker == 0xD9:
            break
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        i += 2 + length
        if marker == 0xDA:
            scans += 1
            found = _MARKER_AFTER_SCAN.search(data, i)
            if found is None:
                break
            i = found.start()
    return scans


def jpeg_orientation(data: bytes) -> int:
    """The EXIF orientation (1-8) of a JPEG, 1 when it has none or it cannot be read.

    Phones store a rotated photo as the sensor saw it plus this tag; browsers show it turned, OpenCV
    (with IMREAD_UNCHANGED) does not. Only the APP1 Exif segments before the frame header are read.
    """
    i, n = 2, len(data)
    while i + 4 <= n and data[i] == 0xFF:
        marker = data[i + 1]
        if marker == 0xFF:
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if (0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC)) or length < 2:
            return 1
        segment = data[i + 4 : i + 2 + length]
        if marker == 0xE1 and segment.startswith(b"Exif\x00\x00"):
            return _tiff_orientation(segment[6:])
        i += 2 + length
    return 1


def _tiff_orientation(tiff: bytes) -> int:
    if len(tiff) < 8 or tiff[:2] not in (b"II", b"MM"):
        return 1
    order = "<" if tiff[:2] == b"II" else ">"
    (ifd,) = struct.unpack(order + "I", tiff[4:8])
    if ifd + 2 > len(tiff):
        return 1
    (count,) = struct.unpack(order + "H", tiff[ifd : ifd + 2])
    for k in range(count):
        entry = ifd + 2 + 12 * k
        if entry + 12 > len(tiff):
            return 1
        tag, kind = struct.unpack(order + "HH", tiff[entry : entry + 4])
        if tag == 0x0112 and kind == 3:  # Orientation, SHORT
            (value,) = struct.unpack(order + "H", tiff[entry + 8 : entry + 10])
            return value if 1 <= value <= 8 else 1
    return 1


def _oriented(image: NDArray[Any], orientation: int) -> NDArray[Any]:
    """``image`` as EXIF ``orientation`` says it is to be shown (TIFF 6.0 tag 274)."""
    if orientation in (5, 6, 7, 8):
        image = np.swapaxes(image, 0, 1)  # transpose: rows become columns
        # after the transpose: 5 = as is, 6 = mirror columns, 7 = rotate 180, 8 = mirror rows
        flips = {5: (), 6: (1,), 7: (0, 1), 8: (0,)}[orientation]
    else:
        flips = {1: (), 2: (1,), 3: (0, 1), 4: (0,)}[orientation]
    for axis in flips:
        image = np.flip(image, axis=axis)
    return np.ascontiguousarray(image)


def _bmp_dimensions(data: bytes) -> tuple[int, int]:
    if len(data) < 26:
        raise ImageDecodeError("truncated BMP: header incomplete")
    (header_size,) = struct.unpack("<I", data[14:18])
    if header_size not in (12, 40, 52, 56, 64, 108, 124):
        raise UnsupportedImageTypeError(
            f"unsupported image type: starts with 'BM' but has no bitmap header (size {header_size})"
        )
    if header_size == 12:  # OS/2 BITMAPCOREHEADER
        width, height, planes = struct.unpack("<HHH", data[18:24])
    else:
        if len(data) < 28:
            raise ImageDecodeError("truncated BMP: header incomplete")
        width, height, planes = struct.unpack("<iiH", data[18:28])
    if planes != 1:
        raise UnsupportedImageTypeError(
            "unsupported image type: starts with 'BM' but is no bitmap (planes != 1)"
        )
    return abs(width), abs(height)


_TIFF_SIZE_TAGS = (256, 257, 322, 323)  # ImageWidth, ImageLength, TileWidth, TileLength


def _tiff_sizes(data: bytes) -> dict[int, int]:
    """The first directory's size fields (``_TIFF_SIZE_TAGS``, SHORT or LONG) that are present."""
    endian = "<" if data[:2] == b"II" else ">"
    try:
        (offset,) = struct.unpack(endian + "I", data[4:8])
        (count,) = struct.unpack(endian + "H", data[offset : offset + 2])
        sizes: dict[int, int] = {}
        for k in range(count):
            entry = data[offset + 2 + 12 * k : offset + 14 + 12 * k]
            tag, kind, _n = struct.unpack(endian + "HHI", entry[:8])
            if tag in _TIFF_SIZE_TAGS:
                fmt = "H" if kind == 3 else "I"
                sizes[tag] = struct.unpack(endian + fmt, entry[8 : 8 + struct.calcsize(fmt)])[0]
    except struct.error:
        raise ImageDecodeError("truncated or corrupt TIFF: first directory unreadable") from None
    return sizes


def _tiff_dimensions(data: bytes) -> tuple[int, int]:
    dims = _tiff_sizes(data)
    if 256 not in dims or 257 not in dims:
        raise ImageDecodeError("corrupt TIFF: no image width or length")
    return dims[256], dims[257]


def _gif_dimensions(data: bytes) -> tuple[int, int]:
    if len(data) < 13:
        raise ImageDecodeError("truncated GIF: no logical screen descriptor")
    width, height = struct.unpack("<HH", data[6:10])
    return width, height


def gif_frames(data: bytes) -> int:
    """The number of images in a GIF, by walking its blocks (no pixel is decoded); -1 when the data
    ends before the trailer."""
    packed = data[10]
    i = 13 + (3 * 2 ** ((packed & 7) + 1) if packed & 0x80 else 0)
    frames = 0
    n = len(data)

    def skip_sub_blocks(j: int) -> int:
        while j < n and data[j] != 0:
            j += data[j] + 1
        return j + 1

    while i < n:
        block = data[i]
        if block == 0x3B:  # trailer
            return frames
        if block == 0x21:  # extension: label, then data sub-blocks
            i = skip_sub_blocks(i + 2)
        elif block == 0x2C:  # image descriptor, optional local colour table, LZW code size, data
            if i + 10 > n:
                break
            local = data[i + 9]
            i += 10 + (3 * 2 ** ((local & 7) + 1) if local & 0x80 else 0)
            i = skip_sub_blocks(i + 1)
            frames += 1
        else:
            raise ImageDecodeError(f"corrupt GIF: unknown block 0x{block:02x} at byte {i}")
    return -1


_DIMENSIONS = {
    ImageFormat.PNG: _png_dimensions,
    ImageFormat.JPEG: _jpeg_dimensions,
    ImageFormat.BMP: _bmp_dimensions,
    ImageFormat.TIFF: _tiff_dimensions,
    ImageFormat.GIF: _gif_dimensions,
}


def read_dimensions(data: bytes) -> tuple[ImageFormat, int, int]:
    """(format, width, height) from the header alone."""
    fmt = sniff_format(data)
    width, height = _DIMENSIONS[fmt](data)
    if width <= 0 or height <= 0:
        raise ImageDecodeError(f"corrupt {fmt.value.upper()}: size {width} x {height}")
    return fmt, width, height


def _png_chunks_complete(data: bytes) -> bool:
    """Whether the chunks, walked by their lengths, reach IEND (trailing bytes after it are allowed).

    Raises ImageDecodeError for a chunk longer than the data left: OpenCV allocates a chunk's declared
    length before reading it, and a 500-byte PNG declaring a 3 GB chunk took 3 GB and 2.5 s.
    """
    i, n = 8, len(data)
    length_at = struct.Struct(">I").unpack_from  # the loop runs once per chunk: 1.7 M in 20 MB
    while i + 8 <= n:
        (length,) = length_at(data, i)
        if i + 12 + length > n:
            kind = data[i + 4 : i + 8]
            name = kind.decode("ascii") if kind.isalpha() else kind.hex(" ")
            raise ImageDecodeError(
                f"truncated or corrupt PNG: chunk {name} at byte {i} needs {12 + length:,} bytes, "
                f"{n - i:,} are left"
            )
        if data.startswith(b"IEND", i + 4):
            return True
        i += 12 + length
    return False


def _looks_complete(fmt: ImageFormat, data: bytes) -> bool:
    """A cheap end-of-stream check: decoders fill a truncated JPEG with grey instead of failing."""
    # anywhere after the header, not only at the very end: cameras and phones append trailers
    if fmt is ImageFormat.PNG:
        return _png_chunks_complete(data)
    if fmt is ImageFormat.JPEG:
        return data.rfind(b"\xff\xd9") > 2
    if fmt is ImageFormat.BMP:
        declared = int(struct.unpack("<I", data[2:6])[0])
        return declared == 0 or len(data) >= declared
    return True


def decode_image(
    data: bytes, *, max_bytes: int = DEFAULT_MAX_BYTES, max_pixels: int = DEFAULT_MAX_PIXELS
) -> DecodedImage:
    """Decode PNG, JPEG, BMP, TIFF or (single-frame) GIF bytes into RGB uint8 and an optional alpha mask.

    Raises
    ------
    ImageTooLargeError
        More than ``max_bytes`` bytes, or a header declaring more than ``max_pixels`` pixels: checked
        before anything is decoded.
    UnsupportedImageTypeError
        Not one of the five formats (WebP, a text file named .png ...), or an animated GIF.
    ImageDecodeError
        Empty, truncated or corrupt.
    """
    import cv2

    if len(data) > max_bytes:
        raise ImageTooLargeError(f"the image has {len(data):,} bytes, more than the limit of {max_bytes:,}")
    fmt, width, height = read_dimensions(data)
    if width * height > max_pixels:
        raise ImageTooLargeError(
            f"the image declares {width} x {height} = {width * height:,} pixels, more than the limit of "
            f"{max_pixels:,}"
        )
    if fmt is ImageFormat.GIF:
        frames = gif_frames(data)
        if frames > 1:
            raise UnsupportedImageTypeError(
                f"unsupported image type: an animated GIF ({frames} frames); send a single image"
            )
        if frames < 1:
            raise ImageDecodeError("truncated GIF: the data ends before the image does")
    elif not _looks_complete(fmt, data):
        raise ImageDecodeError(f"truncated {fmt.value.upper()}: the data ends before the image does")
    if fmt is ImageFormat.TIFF:
        # OpenCV allocates one tile whatever the image's size: a 64 x 48 TIFF declaring 15008 x 15008
        # tiles took 860 MB
        sizes = _tiff_sizes(data)
        tile_w, tile_h = sizes.get(322, 0), sizes.get(323, 0)
        if tile_w * tile_h > max_pixels:
            raise ImageTooLargeError(
                f"the TIFF declares tiles of {tile_w} x {tile_h} = {tile_w * tile_h:,} pixels, more than the "
                f"limit of {max_pixels:,}"
            )
    if fmt is ImageFormat.JPEG and jpeg_scans(data) > MAX_JPEG_SCANS:
        raise ImageDecodeError(
            f"corrupt JPEG: more than {MAX_JPEG_SCANS} scans (encoders write up to about 10); refused "
            "before decoding, which reads the whole image once per scan"
        )
    # the common PNG without libpng, whose zlib inflate was most of a PNG photo's decode (png.py);
    # its samples are in the file's order, RGB(A), where OpenCV's are BGR(A)
    raw = decode_png(data) if fmt is ImageFormat.PNG else None
    bgr = raw is None
    if raw is None:
        # old OS/2 bitmaps (12-byte header) come back grey with UNCHANGED; they have no alpha to keep
        os2 = fmt is ImageFormat.BMP and data[14:18] == b"\x0c\x00\x00\x00"
        flags = cv2.IMREAD_COLOR if os2 else cv2.IMREAD_UNCHANGED
        raw = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
        if raw is None or raw.size == 0:
            raise ImageDecodeError(f"corrupt {fmt.value.upper()}: the decoder could not read it")
    if raw.shape[0] != height or raw.shape[1] != width:
        raise ImageDecodeError(
            f"corrupt {fmt.value.upper()}: header says {width} x {height}, "
            f"data is {raw.shape[1]} x {raw.shape[0]}"
        )
    if fmt is ImageFormat.JPEG and (orientation := jpeg_orientation(data)) != 1:
        raw = _oriented(raw, orientation)  # the photo as a person (and a browser) sees it
    bit_depth = 8 * raw.dtype.itemsize
    if raw.dtype == np.uint16:
        raw = ((raw.astype(np.uint32) + 128) // 257).astype(np.uint8)
    elif raw.dtype.kind == "f":
        # float TIFF: values in [0, 1]; NaN (no data) becomes 0
        raw = np.clip(np.nan_to_num(raw, nan=0.0) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    elif raw.dtype != np.uint8:
        raise ImageDecodeError(f"unsupported {fmt.value.upper()} sample type {raw.dtype}")
    channels = 1 if raw.ndim == 2 else int(raw.shape[2])
    alpha: NDArray[np.bool_] | None = None
    if channels == 1:
        rgb = cv2.cvtColor(np.ascontiguousarray(raw.reshape(raw.shape[:2])), cv2.COLOR_GRAY2RGB)
    elif channels == 2:  # grey + alpha
        rgb = cv2.cvtColor(np.ascontiguousarray(raw[:, :, 0]), cv2.COLOR_GRAY2RGB)
        alpha = raw[:, :, 1] >= 128
    elif channels == 3 and not bgr:
        rgb = raw
    elif channels == 3:
        # in place when the decoder's buffer allows: a second image-sized buffer per decode is a
        # fresh allocation the heap may fault in page by page
        inplace = raw.flags.c_contiguous and raw.flags.writeable
        rgb = cv2.cvtColor(raw, cv2.COLOR_BGR2RGB, dst=raw if inplace else None)
    elif channels == 4:
        rgb = cv2.cvtColor(raw, cv2.COLOR_BGRA2RGB if bgr else cv2.COLOR_RGBA2RGB)
        alpha = raw[:, :, 3] >= 128
    else:
        raise ImageDecodeError(f"unsupported {fmt.value.upper()} with {channels} channels")
    if alpha is not None and min(alpha.mean(), 1.0 - alpha.mean()) < MIN_ALPHA_FRACTION:
        # an (almost) opaque or transparent alpha says nothing about the object: a few stray
        # transparent pixels are an export artefact, not a cut-out
        alpha = None
    return DecodedImage(np.ascontiguousarray(rgb), alpha, fmt, bit_depth, channels)
