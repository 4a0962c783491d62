"""decode_image, read_dimensions, sniff_format: round trips, every refusal, a fuzz, the real photos.

Encodings come from cv2.imencode (cv2 stores BGR, so every helper converts from RGB first) or are
written here byte by byte (palette PNGs, pixel bombs, TIFFs with the directory first, top-down BMPs).
"""

from __future__ import annotations

import csv
import struct
import time
import tracemalloc
import zlib
from functools import cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from app.core.vision.decode import (
    MIN_ALPHA_FRACTION,
    DecodedImage,
    ImageFormat,
    decode_image,
    gif_frames,
    read_dimensions,
    sniff_format,
)
from app.errors import ImageDecodeError, ImageError, ImageTooLargeError, UnsupportedImageTypeError
from tests.mutations import mutate

U8 = NDArray[np.uint8]

PHOTOS_DIR = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "photos"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
RED = (255, 0, 0)
TEXT = b"hello, this is not a png\n"
MB = 1024 * 1024
EXTENSIONS = [
    (".png", ImageFormat.PNG),
    (".jpg", ImageFormat.JPEG),
    (".bmp", ImageFormat.BMP),
    (".tiff", ImageFormat.TIFF),
]


# ---------------------------------------------------------------------------------------------------
# encodings


def textured_rgb(height: int = 48, width: int = 64, seed: int = 0, noise_levels: int = 12) -> U8:
    """(H, W, 3) uint8: gradients per channel plus +-``noise_levels`` noise, a pure red block at the
    top left."""
    v, u = np.mgrid[0:height, 0:width]
    noise = np.random.default_rng(seed).integers(-noise_levels, noise_levels + 1, (height, width, 3))
    base = np.stack([255 * u / max(width - 1, 1), 255 * v / max(height - 1, 1), 128 + 0 * u], axis=-1)
    rgb: U8 = np.clip(base + noise, 0, 255).astype(np.uint8)
    rgb[: height // 4, : width // 4] = RED
    return rgb


def encode(pixels: NDArray[Any], ext: str, params: tuple[int, ...] = ()) -> bytes:
    """cv2.imencode of grey (H, W), RGB (H, W, 3) or RGBA (H, W, 4) pixels, in RGB order."""
    if pixels.ndim == 3 and pixels.shape[2] == 3:
        pixels = cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR)
    elif pixels.ndim == 3 and pixels.shape[2] == 4:
        pixels = cv2.cvtColor(pixels, cv2.COLOR_RGBA2BGRA)
    ok, buf = cv2.imencode(ext, pixels, list(params))
    assert ok, f"cv2 could not encode {ext}"
    return bytes(buf.tobytes())


def png_chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def png_bytes(
    width: int, height: int, color_type: int, bit_depth: int, rows: list[bytes], extra: bytes = b""
) -> bytes:
    """A PNG written by hand: IHDR, ``extra`` chunks (PLTE, tRNS), one IDAT of filter-0 ``rows``, IEND.

    ``rows`` may be fewer than ``height``: a pixel bomb declares a size its data does not have.
    """
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, color_type, 0, 0, 0)
    idat = zlib.compress(b"".join(b"\x00" + row for row in rows))
    return PNG_MAGIC + png_chunk(b"IHDR", ihdr) + extra + png_chunk(b"IDAT", idat) + png_chunk(b"IEND", b"")


def tiff_bytes(
    width: int, height: int, pixels: bytes, *, endian: str = "<", samples: int = 3, dims_type: int = 4
) -> bytes:
    """An uncompressed chunky TIFF, one strip, the directory first (cv2 writes it last).

    ``dims_type``: 3 (SHORT) or 4 (LONG) for ImageWidth and ImageLength.
    """
    photometric = 2 if samples >= 3 else 1
    entries = [  # (tag, type, value), sorted by tag as TIFF requires
        (256, dims_type, width),
        (257, dims_type, height),
        (258, 3, 8),
        (259, 3, 1),
        (262, 3, photometric),
        (273, 4, -1),  # StripOffsets: filled in below
        (277, 3, samples),
        (278, 4, height),
        (279, 4, len(pixels)),
    ]
    data_offset = 8 + 2 + 12 * len(entries) + 4
    out = (b"II*\x00" if endian == "<" else b"MM\x00*") + struct.pack(endian + "I", 8)
    out += struct.pack(endian + "H", len(entries))
    for tag, kind, value in entries:
        value = data_offset if tag == 273 else value
        if kind == 3:  # a SHORT sits in the first two bytes of the value field, either byte order
            out += struct.pack(endian + "HHIHH", tag, kind, 1, value, 0)
        else:
            out += struct.pack(endian + "HHII", tag, kind, 1, value)
    return out + struct.pack(endian + "I", 0) + pixels


def bmp_top_down(rgb: U8) -> bytes:
    """A 24-bit BITMAPINFOHEADER BMP with a negative height: rows stored top row first."""
    bottom_up = encode(rgb, ".bmp")
    offset = struct.unpack("<I", bottom_up[10:14])[0]
    height = rgb.shape[0]
    stride = (3 * rgb.shape[1] + 3) // 4 * 4
    rows = [bottom_up[offset + k * stride : offset + (k + 1) * stride] for k in range(height)]
    header = bytearray(bottom_up[:offset])
    header[22:26] = struct.pack("<i", -height)
    return bytes(header) + b"".join(reversed(rows))


def bmp_os2(rgb: U8) -> bytes:
    """A 24-bit OS/2 BMP (12-byte BITMAPCOREHEADER, 16-bit width and height), bottom-up."""
    v3 = encode(rgb, ".bmp")
    pixels = v3[struct.unpack("<I", v3[10:14])[0] :]
    height, width = rgb.shape[:2]
    core = struct.pack("<IHHHH", 12, width, height, 1, 24)
    return b"BM" + struct.pack("<IHHI", 26 + len(pixels), 0, 0, 26) + core + pixels


def gif_bytes() -> bytes:
    """A 1 x 1 GIF89a: screen descriptor, 2-colour table, image descriptor, LZW data, trailer."""
    screen = struct.pack("<HHBBB", 1, 1, 0x80, 0, 0) + bytes([0, 0, 0, 255, 255, 255])
    image = b"," + struct.pack("<HHHHB", 0, 0, 1, 1, 0) + bytes([2, 2, 0x44, 0x01, 0])
    return b"GIF89a" + screen + image + b";"


def animated_gif_bytes(frames: int = 3) -> bytes:
    """``gif_bytes`` with the image (and a graphic control extension before it) repeated."""
    single = gif_bytes()
    screen, image = single[:19], single[19:-1]
    control = b"!\xf9\x04" + struct.pack("<BHB", 0, 10, 0) + b"\x00"  # 0.1 s delay per frame
    return screen + (control + image) * frames + b";"


def test_gif_decodes_with_its_palette_colours() -> None:
    image = decode_image(gif_bytes())
    assert image.format is ImageFormat.GIF and image.size == (1, 1)
    assert image.rgb.tolist() == [[[0, 0, 0]]]  # colour index 0 of the table: black


def test_gif_from_cv2_round_trips() -> None:
    rgb = textured_rgb()
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    binary = np.where(grey > 128, 255, 0).astype(np.uint8)  # two colours: GIF's palette holds them exactly
    image = decode_image(encode(np.dstack([binary] * 3), ".gif"))  # cv2 writes GIF from colour only
    assert image.format is ImageFormat.GIF and image.size == (64, 48)
    assert np.array_equal(image.rgb[..., 0] > 127, binary > 127)


def test_gif_frames_are_counted_without_decoding() -> None:
    assert gif_frames(gif_bytes()) == 1
    assert gif_frames(animated_gif_bytes(3)) == 3
    assert gif_frames(gif_bytes()[:-1]) == -1  # no trailer


def test_gif_pixel_bomb_is_refused_from_its_screen_descriptor() -> None:
    bomb = bytearray(gif_bytes())
    bomb[6:10] = struct.pack("<HH", 60_000, 60_000)
    with pytest.raises(ImageTooLargeError, match="60000 x 60000"):
        decode_image(bytes(bomb))


def with_jpeg_sof_size(jpeg: bytes, width: int, height: int) -> bytes:
    """The same JPEG with the frame header's size overwritten (the scan data no longer matches)."""
    out = bytearray(jpeg)
    i = next(k for k in range(2, len(out) - 1) if out[k] == 0xFF and out[k + 1] in (0xC0, 0xC1, 0xC2))
    out[i + 5 : i + 9] = struct.pack(">HH", height, width)
    return bytes(out)


def with_bmp_size(bmp: bytes, width: int, height: int) -> bytes:
    out = bytearray(bmp)
    out[18:26] = struct.pack("<ii", width, height)
    return bytes(out)


def with_bmp_file_size_zero(bmp: bytes) -> bytes:
    """bfSize = 0 is allowed, so the decoder alone must notice a truncation."""
    return bmp[:2] + b"\x00\x00\x00\x00" + bmp[6:]


def png_pixel_bomb(width: int = 20_000, height: int = 20_000) -> bytes:
    """A valid-looking grey PNG of a few hundred bytes whose IHDR declares ``width`` x ``height``."""
    return png_bytes(width, height, 0, 8, [bytes(width)] * 4)


@cache
def encodings() -> dict[str, bytes]:
    """One small encoding per format and variant, each of ``textured_rgb(48, 64)`` (or its grey)."""
    rgb = textured_rgb()
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    rgba = np.dstack([rgb, np.where(np.arange(64) < 32, 255, 0).astype(np.uint8)[None, :].repeat(48, 0)])
    return {
        "png": encode(rgb, ".png"),
        "png_rgba": encode(rgba, ".png"),
        "png_16": encode(grey.astype(np.uint16) * 257, ".png"),
        "png_palette": png_bytes(
            4, 2, 3, 8, [bytes([0, 1, 2, 0]), bytes([2, 1, 0, 1])], png_chunk(b"PLTE", bytes(range(9)))
        ),
        "jpeg": encode(rgb, ".jpg", (cv2.IMWRITE_JPEG_QUALITY, 90)),
        "jpeg_grey": encode(grey, ".jpg"),
        "jpeg_progressive": encode(rgb, ".jpg", (cv2.IMWRITE_JPEG_PROGRESSIVE, 1)),
        "bmp": encode(rgb, ".bmp"),
        "bmp_rgba": encode(rgba, ".bmp"),
        "bmp_no_file_size": with_bmp_file_size_zero(encode(rgb, ".bmp")),
        "tiff": encode(rgb, ".tiff"),
        "tiff_directory_first": tiff_bytes(64, 48, rgb.tobytes()),
        "tiff_big_endian": tiff_bytes(64, 48, rgb.tobytes(), endian=">"),
    }


def outcome(data: bytes, **limits: int) -> str:
    """What decode_image made of ``data``: "W x H" or the error class, for readable failure messages."""
    try:
        image = decode_image(data, **limits)
    except ImageError as exc:
        return type(exc).__name__
    return f"{image.size[0]} x {image.size[1]}"


def check_image(image: DecodedImage, width: int, height: int) -> None:
    """The invariants of every DecodedImage of a ``width`` x ``height`` image."""
    assert image.size == (width, height)
    assert image.rgb.shape == (height, width, 3)
    assert image.rgb.dtype == np.uint8
    assert image.rgb.flags.c_contiguous
    if image.alpha_mask is not None:
        assert image.alpha_mask.shape == (height, width)
        assert image.alpha_mask.dtype == np.bool_
        opaque = image.alpha_mask.mean()
        assert MIN_ALPHA_FRACTION <= opaque <= 1 - MIN_ALPHA_FRACTION  # else it would be None


# ---------------------------------------------------------------------------------------------------
# round trips


@pytest.mark.parametrize(("ext", "fmt"), [(e, f) for e, f in EXTENSIONS if e != ".jpg"])
def test_lossless_rgb_round_trip(ext: str, fmt: ImageFormat) -> None:
    rgb = textured_rgb()
    image = decode_image(encode(rgb, ext))
    check_image(image, 64, 48)
    assert (image.format, image.bit_depth, image.channels) == (fmt, 8, 3)
    assert image.alpha_mask is None
    np.testing.assert_array_equal(image.rgb, rgb)


def test_jpeg_rgb_round_trip_is_close() -> None:
    rgb = textured_rgb(noise_levels=0)  # noise is what JPEG drops first
    image = decode_image(encode(rgb, ".jpg", (cv2.IMWRITE_JPEG_QUALITY, 95)))
    check_image(image, 64, 48)
    assert (image.format, image.bit_depth, image.channels) == (ImageFormat.JPEG, 8, 3)
    error = np.abs(image.rgb.astype(np.int16) - rgb.astype(np.int16))
    assert error.mean() < 3  # lossy, but nowhere near a swapped channel (~100)


@pytest.mark.parametrize("ext", [".png", ".jpg", ".bmp", ".tiff"])
def test_pure_red_stays_red(ext: str) -> None:
    rgb = np.zeros((8, 8, 3), np.uint8)
    rgb[:] = RED
    image = decode_image(encode(rgb, ext))
    r, g, b = (image.rgb[..., k].astype(int) for k in range(3))
    assert (r >= 250).all() and (g <= 5).all() and (b <= 5).all(), image.rgb[0, 0]


@pytest.mark.parametrize("ext", [".png", ".jpg", ".bmp", ".tiff"])
def test_grey_round_trip(ext: str) -> None:
    grey = cv2.cvtColor(textured_rgb(), cv2.COLOR_RGB2GRAY)
    image = decode_image(encode(grey, ext))
    check_image(image, 64, 48)
    assert (image.bit_depth, image.channels, image.alpha_mask) == (8, 1, None)
    for k in range(3):
        np.testing.assert_array_equal(image.rgb[..., k], image.rgb[..., 0])
    tolerance = 8 if ext == ".jpg" else 0
    assert np.abs(image.rgb[..., 0].astype(int) - grey).max() <= tolerance


@pytest.mark.parametrize("ext", [".png", ".bmp", ".tiff"])
def test_rgba_alpha_becomes_the_mask(ext: str) -> None:
    rgb = textured_rgb()
    alpha = np.full((48, 64), 255, np.uint8)
    alpha[10:30, 20:50] = 0
    image = decode_image(encode(np.dstack([rgb, alpha]), ext))
    check_image(image, 64, 48)
    assert image.channels == 4
    assert image.alpha_mask is not None
    np.testing.assert_array_equal(image.alpha_mask, alpha == 255)
    np.testing.assert_array_equal(image.rgb, rgb)


@pytest.mark.parametrize("ext", [".png", ".bmp", ".tiff"])
def test_fully_opaque_alpha_gives_no_mask(ext: str) -> None:
    rgb = textured_rgb()
    image = decode_image(encode(np.dstack([rgb, np.full((48, 64), 255, np.uint8)]), ext))
    assert image.channels == 4
    assert image.alpha_mask is None
    np.testing.assert_array_equal(image.rgb, rgb)


@pytest.mark.parametrize("alpha_value", [0, 255])
@pytest.mark.parametrize("odd_pixels", [0, 1, int(MIN_ALPHA_FRACTION * 64 * 48)])
def test_uniform_alpha_but_a_few_pixels_gives_no_mask(alpha_value: int, odd_pixels: int) -> None:
    # fully (or all but 0.5 % of the pixels) opaque or transparent: an export artefact, not a cut-out
    alpha = np.full(64 * 48, alpha_value, np.uint8)
    alpha[:odd_pixels] = 255 - alpha_value
    image = decode_image(encode(np.dstack([textured_rgb(), alpha.reshape(48, 64)]), ".png"))
    assert image.channels == 4
    assert image.alpha_mask is None


def test_alpha_just_over_the_artefact_fraction_is_a_mask() -> None:
    n = int(MIN_ALPHA_FRACTION * 64 * 48) + 1
    alpha = np.full(64 * 48, 255, np.uint8)
    alpha[:n] = 0
    image = decode_image(encode(np.dstack([textured_rgb(), alpha.reshape(48, 64)]), ".png"))
    assert image.alpha_mask is not None
    assert np.count_nonzero(~image.alpha_mask) == n


def sixteen_bit_grey() -> NDArray[np.uint16]:
    """(48, 64) uint16: the top half exact multiples of 257 (k * 257 -> k), the bottom half arbitrary."""
    exact = (np.arange(32 * 64) % 256 * 257).reshape(32, 64)
    arbitrary = np.random.default_rng(1).integers(0, 65536, (16, 64))
    return np.vstack([exact, arbitrary]).astype(np.uint16)


@pytest.mark.parametrize("ext", [".png", ".tiff"])
@pytest.mark.parametrize("channels", [1, 3])
def test_16_bit_is_scaled_to_8_bits(ext: str, channels: int) -> None:
    grey16 = sixteen_bit_grey()
    rgb16 = np.dstack([grey16, 65535 - grey16, np.full_like(grey16, 257 * 7)])
    image = decode_image(encode(grey16 if channels == 1 else rgb16, ext))
    check_image(image, 64, 48)
    assert (image.bit_depth, image.channels) == (16, channels)
    expected = np.repeat(grey16[..., None], 3, axis=2) if channels == 1 else rgb16
    np.testing.assert_array_equal(image.rgb[:32], expected[:32] // 257)
    # 65535 / 255 = 257; floor or round, never more than one level away
    assert np.abs(image.rgb.astype(np.float64) - expected / 257.0).max() < 1.0


def test_16_bit_rgba_png() -> None:
    rgba16 = np.zeros((2, 3, 4), ">u2")
    rgba16[..., 0] = 65535  # red
    rgba16[..., 3] = 65535
    rgba16[1, 2, 3] = 0
    image = decode_image(png_bytes(3, 2, 6, 16, [row.tobytes() for row in rgba16]))
    assert (image.bit_depth, image.channels) == (16, 4)
    np.testing.assert_array_equal(image.rgb, np.broadcast_to(np.array(RED, np.uint8), (2, 3, 3)))
    assert image.alpha_mask is not None
    np.testing.assert_array_equal(image.alpha_mask, [[True, True, True], [True, True, False]])


PALETTE = np.array([RED, (0, 255, 0), (0, 0, 255), (17, 34, 51)], np.uint8)
INDICES = np.array([[0, 1, 2, 3, 0], [3, 2, 1, 0, 1], [1, 1, 3, 3, 2]], np.uint8)


def test_palette_png() -> None:
    data = png_bytes(5, 3, 3, 8, [row.tobytes() for row in INDICES], png_chunk(b"PLTE", PALETTE.tobytes()))
    image = decode_image(data)
    check_image(image, 5, 3)
    assert (image.format, image.bit_depth, image.alpha_mask) == (ImageFormat.PNG, 8, None)
    np.testing.assert_array_equal(image.rgb, PALETTE[INDICES])


def test_2_bit_palette_png() -> None:
    # four indices per byte, most significant first
    packed = [bytes([(r[0] << 6) | (r[1] << 4) | (r[2] << 2) | r[3], r[4] << 6]) for r in INDICES.tolist()]
    image = decode_image(png_bytes(5, 3, 3, 2, packed, png_chunk(b"PLTE", PALETTE.tobytes())))
    np.testing.assert_array_equal(image.rgb, PALETTE[INDICES])


def test_palette_png_with_transparency() -> None:
    extra = png_chunk(b"PLTE", PALETTE.tobytes()) + png_chunk(b"tRNS", bytes([255, 0, 255, 255]))
    image = decode_image(png_bytes(5, 3, 3, 8, [row.tobytes() for row in INDICES], extra))
    assert image.alpha_mask is not None
    np.testing.assert_array_equal(image.alpha_mask, INDICES != 1)
    np.testing.assert_array_equal(image.rgb, PALETTE[INDICES])


def test_grey_alpha_png() -> None:
    pixels = np.zeros((2, 3, 2), np.uint8)
    pixels[..., 0] = 100
    pixels[..., 1] = 255
    pixels[0, 0, 1] = 0
    image = decode_image(png_bytes(3, 2, 4, 8, [row.tobytes() for row in pixels]))
    check_image(image, 3, 2)
    np.testing.assert_array_equal(image.rgb, np.full((2, 3, 3), 100, np.uint8))
    assert image.alpha_mask is not None
    np.testing.assert_array_equal(image.alpha_mask, [[False, True, True], [True, True, True]])


def test_top_down_bmp_keeps_its_orientation() -> None:
    rgb = textured_rgb(7, 5)  # odd width: rows are padded to 4 bytes
    rgb[-1, -1] = (0, 0, 255)
    data = bmp_top_down(rgb)
    assert struct.unpack("<i", data[22:26])[0] == -7
    assert read_dimensions(data) == (ImageFormat.BMP, 5, 7)
    np.testing.assert_array_equal(decode_image(data).rgb, rgb)


@pytest.mark.parametrize("endian", ["<", ">"])
@pytest.mark.parametrize("dims_type", [3, 4])
def test_hand_written_tiff(endian: str, dims_type: int) -> None:
    rgb = textured_rgb(9, 13)
    data = tiff_bytes(13, 9, rgb.tobytes(), endian=endian, dims_type=dims_type)
    assert read_dimensions(data) == (ImageFormat.TIFF, 13, 9)
    np.testing.assert_array_equal(decode_image(data).rgb, rgb)


# ---------------------------------------------------------------------------------------------------
# read_dimensions and sniff_format


SIZES = [(1, 1), (7, 3), (3, 7), (257, 2), (640, 480)]


@pytest.mark.parametrize(("ext", "fmt"), EXTENSIONS)
@pytest.mark.parametrize(("width", "height"), SIZES)
def test_read_dimensions_is_the_true_size(ext: str, fmt: ImageFormat, width: int, height: int) -> None:
    data = encode(textured_rgb(height, width), ext)
    assert read_dimensions(data) == (fmt, width, height)
    assert sniff_format(data) is fmt
    check_image(decode_image(data), width, height)


@pytest.mark.parametrize(("width", "height"), SIZES)
def test_read_dimensions_of_a_progressive_jpeg(width: int, height: int) -> None:
    data = encode(textured_rgb(height, width), ".jpg", (cv2.IMWRITE_JPEG_PROGRESSIVE, 1))
    assert b"\xff\xc2" in data  # SOF2: progressive
    assert read_dimensions(data) == (ImageFormat.JPEG, width, height)
    check_image(decode_image(data), width, height)


def test_read_dimensions_skips_segments_that_contain_marker_bytes() -> None:
    # an APP1 segment (EXIF-like) whose payload looks like a SOF0 of 30000 x 30000, then fill bytes:
    # the walker must jump over segments by their length, not scan for 0xFFC0
    fake_sof = b"\xff\xc0\x00\x11\x08" + struct.pack(">HH", 30000, 30000) + bytes(10)
    app1 = b"\xff\xe1" + struct.pack(">H", 2 + len(fake_sof)) + fake_sof
    jpeg = encode(textured_rgb(), ".jpg")
    data = jpeg[:2] + app1 + b"\xff\xff" + jpeg[2:]
    assert read_dimensions(data) == (ImageFormat.JPEG, 64, 48)
    check_image(decode_image(data), 64, 48)


def test_read_dimensions_of_an_os2_bmp() -> None:
    assert read_dimensions(bmp_os2(textured_rgb(7, 5))) == (ImageFormat.BMP, 5, 7)


def test_os2_bmp_keeps_its_colour() -> None:
    rgb = textured_rgb(7, 5)
    image = decode_image(bmp_os2(rgb))
    np.testing.assert_array_equal(image.rgb, rgb)


# ---------------------------------------------------------------------------------------------------
# refusals: empty, not an image, another format


def test_zero_bytes() -> None:
    with pytest.raises(ImageDecodeError, match="empty"):
        decode_image(b"")


def test_text_file() -> None:
    with pytest.raises(UnsupportedImageTypeError, match="unsupported image type"):
        decode_image(TEXT)


WRONG_MAGIC = {
    "png first byte": b"\x88" + encodings()["png"][1:],
    "png line ends mangled (text-mode transfer)": PNG_MAGIC.replace(b"\r\n", b"\n") + encodings()["png"][8:],
    "jpeg without the third 0xff": b"\xff\xd8\x00" + encodings()["jpeg"][3:],
    "tiff magic 43 (BigTIFF)": b"II+\x00" + encodings()["tiff"][4:],
    "lowercase bm": b"bm" + encodings()["bmp"][2:],
    "one zero byte": b"\x00",
    "zeros": bytes(64),
}

OTHER_FORMATS = {
    "webp": encode(textured_rgb(), ".webp"),
    "pdf": b"%PDF-1.7\n%\xe2\xe3\xcf\xd3\n1 0 obj\n",
    "zip": b"PK\x03\x04" + bytes(26),
    "svg": b'<svg xmlns="http://www.w3.org/2000/svg" width="10" height="10"/>',
    "jpeg 2000": b"\x00\x00\x00\x0cjP  \r\n\x87\n" + bytes(20),
    "heic": b"\x00\x00\x00\x18ftypheic" + bytes(16),
}


@pytest.mark.parametrize("data", list(WRONG_MAGIC.values()), ids=list(WRONG_MAGIC))
def test_wrong_magic_is_unsupported(data: bytes) -> None:
    with pytest.raises(UnsupportedImageTypeError):
        sniff_format(data)
    with pytest.raises(UnsupportedImageTypeError):
        decode_image(data)


@pytest.mark.parametrize("data", list(OTHER_FORMATS.values()), ids=list(OTHER_FORMATS))
def test_other_formats_are_unsupported(data: bytes) -> None:
    with pytest.raises(UnsupportedImageTypeError, match="PNG, JPEG, BMP, TIFF or GIF"):
        decode_image(data)


def test_text_starting_with_bm_is_not_called_too_large() -> None:
    with pytest.raises((UnsupportedImageTypeError, ImageDecodeError)):
        decode_image(b"BMW is a car, not a bitmap; this is a text file.\n")


# ---------------------------------------------------------------------------------------------------
# truncated and corrupt


MAGIC_LENGTH = {ImageFormat.PNG: 8, ImageFormat.JPEG: 3, ImageFormat.BMP: 2, ImageFormat.TIFF: 4}


def cut_points(data: bytes) -> list[int]:
    """From the end of the magic to one byte short: the header, its end, the body, the trailer."""
    n = len(data)
    start = MAGIC_LENGTH[sniff_format(data)]
    cuts = {start, start + 1, 12, 16, 20, 24, 26, 30, 40, 64, n // 4, n // 2, 3 * n // 4, n - 33, n - 16}
    cuts |= {n - 4, n - 3, n - 2, n - 1}
    return sorted(c for c in cuts if start <= c < n)


@pytest.mark.parametrize("name", sorted(encodings()))
def test_truncated_is_a_decode_error(name: str) -> None:
    data = encodings()[name]
    outcomes = {cut: outcome(data[:cut]) for cut in cut_points(data)}
    assert outcomes == dict.fromkeys(outcomes, "ImageDecodeError")


@pytest.mark.parametrize("name", ["png", "jpeg", "bmp", "tiff"])
def test_truncated_inside_the_magic_is_an_image_error(name: str) -> None:
    # too short to tell the type: either error is fair, as long as it is an ImageError
    data = encodings()[name]
    for cut in range(1, MAGIC_LENGTH[sniff_format(data)]):
        with pytest.raises(ImageError):
            decode_image(data[:cut])


BODY_FLIP_NAMES = ["png", "png_16", "jpeg", "jpeg_progressive", "bmp", "tiff", "tiff_big_endian"]


def body_range(data: bytes) -> tuple[int, int]:
    """[start, stop) of the pixel data: IDAT payload, JPEG scan, BMP rows, TIFF strips."""
    fmt = sniff_format(data)
    if fmt is ImageFormat.PNG:
        i = data.index(b"IDAT")
        return i + 4, i + 4 + struct.unpack(">I", data[i - 4 : i])[0]
    if fmt is ImageFormat.JPEG:
        i = data.index(b"\xff\xda")
        return i + 2 + struct.unpack(">H", data[i + 2 : i + 4])[0], len(data) - 2
    if fmt is ImageFormat.BMP:
        return struct.unpack("<I", data[10:14])[0], len(data)
    endian = "<" if data[:2] == b"II" else ">"
    directory = struct.unpack(endian + "I", data[4:8])[0]
    return (8, directory) if directory > 8 else (directory + 2 + 12 * 9 + 4, len(data))


@pytest.mark.parametrize("name", BODY_FLIP_NAMES)
def test_bit_flipped_body_decodes_to_the_true_size_or_is_a_decode_error(name: str) -> None:
    data = encodings()[name]
    start, stop = body_range(data)
    assert stop - start > 100, (start, stop)
    allowed = {"64 x 48", "ImageDecodeError"}
    outcomes = {}
    for fraction in (0.0, 0.1, 0.5, 0.9):
        for mask in (0x01, 0x80, 0xFF):
            i = start + int(fraction * (stop - start - 1))
            flipped = bytearray(data)
            flipped[i] ^= mask
            outcomes[(i, mask)] = outcome(bytes(flipped))
    assert {k: v for k, v in outcomes.items() if v not in allowed} == {}


def test_zero_width_is_a_decode_error() -> None:
    with pytest.raises(ImageDecodeError, match="0 x 5"):
        decode_image(png_bytes(0, 5, 0, 8, []))


def test_header_size_disagreeing_with_the_data_is_not_returned() -> None:
    # a JPEG whose SOF says 65 x 48 around 64 x 48 scan data: the decoder must not invent a column
    data = with_jpeg_sof_size(encodings()["jpeg"], 65, 48)
    assert outcome(data) in {"65 x 48", "ImageDecodeError"}


# ---------------------------------------------------------------------------------------------------
# limits: pixel bombs and byte counts, refused before decoding


BOMBS = {
    "png 20000 x 20000": (png_pixel_bomb(), 20_000, 20_000),
    "jpeg sof 30000 x 30000": (with_jpeg_sof_size(encodings()["jpeg"], 30_000, 30_000), 30_000, 30_000),
    "progressive jpeg 30000 x 30000": (
        with_jpeg_sof_size(encodings()["jpeg_progressive"], 30_000, 30_000),
        30_000,
        30_000,
    ),
    "bmp 100000 x 100000": (with_bmp_size(encodings()["bmp"], 100_000, 100_000), 100_000, 100_000),
    "bmp top-down 50000 x -50000": (with_bmp_size(encodings()["bmp"], 50_000, -50_000), 50_000, 50_000),
    "tiff 100000 x 100000": (tiff_bytes(100_000, 100_000, bytes(300)), 100_000, 100_000),
    "tiff big-endian 65535 x 65535 short": (
        tiff_bytes(65_535, 65_535, bytes(300), endian=">", dims_type=3),
        65_535,
        65_535,
    ),
}


@pytest.mark.parametrize(("data", "width", "height"), list(BOMBS.values()), ids=list(BOMBS))
def test_pixel_bomb_is_refused_quickly_without_allocating(
    data: bytes, width: int, height: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert len(data) < 10_000
    assert read_dimensions(data)[1:] == (width, height)

    def no_decoding(*args: object) -> None:
        raise AssertionError("cv2.imdecode was called on an over-limit image")

    monkeypatch.setattr(cv2, "imdecode", no_decoding)
    with pytest.raises(ImageTooLargeError) as caught:
        decode_image(data)  # warm-up
    message = str(caught.value).replace(",", "")
    assert f"{width} x {height}" in message and "pixels" in message and "40000000" in message

    elapsed = []
    for _ in range(3):
        started = time.perf_counter()
        with pytest.raises(ImageTooLargeError):
            decode_image(data)
        elapsed.append(time.perf_counter() - started)
    assert min(elapsed) < 0.05

    tracemalloc.start()
    try:
        with pytest.raises(ImageTooLargeError):
            decode_image(data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 10 * MB


def test_png_pixel_bomb_is_small_and_well_formed() -> None:
    data = png_pixel_bomb()
    assert len(data) < 1000
    for name in (b"IHDR", b"IDAT", b"IEND"):  # every chunk's CRC is right: only the size is a lie
        i = data.index(name)
        (length,) = struct.unpack(">I", data[i - 4 : i])
        (crc,) = struct.unpack(">I", data[i + 4 + length : i + 8 + length])
        assert crc == zlib.crc32(data[i : i + 4 + length])


def test_over_max_bytes_is_refused_before_anything_else(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cv2, "imdecode", lambda *args: pytest.fail("decoded an over-limit byte string"))
    data = bytes(30 * MB)  # 30 MB of zeros: not an image either, but the size is checked first
    started = time.perf_counter()
    with pytest.raises(ImageTooLargeError) as caught:
        decode_image(data)
    assert time.perf_counter() - started < 0.05
    message = str(caught.value).replace(",", "")
    assert str(len(data)) in message and str(20 * MB) in message and "bytes" in message


def test_limits_are_inclusive() -> None:
    data = encodings()["png"]
    check_image(decode_image(data, max_bytes=len(data)), 64, 48)
    check_image(decode_image(data, max_pixels=64 * 48), 64, 48)
    with pytest.raises(ImageTooLargeError, match="bytes"):
        decode_image(data, max_bytes=len(data) - 1)
    with pytest.raises(ImageTooLargeError, match="64 x 48"):
        decode_image(data, max_pixels=64 * 48 - 1)


MESSAGE_MAX_BYTES = 1000  # every other case is smaller
ERROR_CASES = {
    "empty": (b"", ImageDecodeError, "empty"),
    "text": (TEXT, UnsupportedImageTypeError, "unsupported"),
    "animated gif": (animated_gif_bytes(), UnsupportedImageTypeError, "animated"),
    "truncated gif": (gif_bytes()[:-3], ImageDecodeError, "truncated GIF"),
    "truncated png": (encodings()["png"][:100], ImageDecodeError, "truncated"),
    "truncated jpeg": (encodings()["jpeg"][:100], ImageDecodeError, "JPEG"),
    "truncated bmp": (encodings()["bmp"][:100], ImageDecodeError, "truncated"),
    "truncated tiff": (encodings()["tiff"][:100], ImageDecodeError, "TIFF"),
    "pixel bomb": (png_pixel_bomb(), ImageTooLargeError, "pixels"),
    "bytes": (bytes(MESSAGE_MAX_BYTES + 1), ImageTooLargeError, "bytes"),
}


@pytest.mark.parametrize(("data", "error", "says"), list(ERROR_CASES.values()), ids=list(ERROR_CASES))
def test_messages_are_one_line_and_say_what_is_wrong(data: bytes, error: type[ImageError], says: str) -> None:
    with pytest.raises(error) as caught:
        decode_image(data, max_bytes=MESSAGE_MAX_BYTES)
    message = str(caught.value)
    assert message.strip() == message and "\n" not in message and len(message) < 200
    assert says.lower() in message.lower()


# ---------------------------------------------------------------------------------------------------
# inputs that decode.py once refused or crashed on, kept as regression tests


def test_jpeg_with_trailing_data_decodes() -> None:
    check_image(decode_image(encodings()["jpeg"] + bytes(64)), 64, 48)


def test_png_with_trailing_data_decodes() -> None:
    check_image(decode_image(encodings()["png"] + bytes(64)), 64, 48)


def test_float_tiff_with_nan_is_an_image_error_or_decodes() -> None:
    samples = np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4)
    samples[0, 0] = np.nan
    assert outcome(encode(samples, ".tiff")) in {"4 x 3", "ImageDecodeError"}


# ---------------------------------------------------------------------------------------------------
# fuzz: any mutation of a valid encoding is a DecodedImage of its header's size or an ImageError


FUZZ_MAX_PIXELS = 1_000_000  # a mutated header may declare millions of pixels: keep each example cheap
MUTATIONS = st.lists(
    st.tuples(
        st.sampled_from(["truncate", "flip", "insert", "overwrite", "delete"]),
        st.integers(min_value=0, max_value=2**20),
        st.binary(min_size=1, max_size=16),
    ),
    min_size=1,
    max_size=4,
)


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(sorted(encodings())), mutations=MUTATIONS)
def test_fuzz_mutated_encodings(name: str, mutations: list[tuple[str, int, bytes]]) -> None:
    data = mutate(encodings()[name], mutations)
    try:
        image = decode_image(data, max_pixels=FUZZ_MAX_PIXELS)
    except ImageError:
        return
    fmt, width, height = read_dimensions(data)
    assert image.format is fmt
    check_image(image, width, height)


# ---------------------------------------------------------------------------------------------------
# the real photos in ../shared/data/photos, when that checkout is present


def manifest_sizes() -> dict[str, tuple[int, int, str]]:
    """MANIFEST.csv: relative path -> (width, height, format) as recorded when the data was collected."""
    path = PHOTOS_DIR / "MANIFEST.csv"
    if not path.is_file():
        return {}
    with path.open(newline="") as f:
        return {
            row["file"]: (int(row["width"]), int(row["height"]), row["format"]) for row in csv.DictReader(f)
        }


def photo_params() -> list[Any]:
    if not PHOTOS_DIR.is_dir():
        reason = f"no real photos: {PHOTOS_DIR.resolve()} is absent (the ../shared/data checkout)"
        return [pytest.param("", marks=pytest.mark.skip(reason=reason), id="no-photos")]
    suffixes = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
    files = sorted(p for p in PHOTOS_DIR.rglob("*") if p.suffix.lower() in suffixes)
    return [
        pytest.param(p.relative_to(PHOTOS_DIR).as_posix(), id=p.relative_to(PHOTOS_DIR).as_posix())
        for p in files
    ]


@pytest.mark.parametrize("relative", photo_params())
def test_photo_decodes_to_its_true_size(relative: str) -> None:
    data = (PHOTOS_DIR / relative).read_bytes()
    reference = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert reference is not None, f"cv2 cannot read {relative} either"
    listed = manifest_sizes().get(relative)
    width, height = (listed[0], listed[1]) if listed else (reference.shape[1], reference.shape[0])
    image = decode_image(data)
    check_image(image, width, height)
    assert read_dimensions(data) == (image.format, width, height)
    if listed:
        assert image.format.value == listed[2].lower()
    if image.bit_depth == 8:
        np.testing.assert_array_equal(image.rgb, cv2.cvtColor(reference, cv2.COLOR_BGR2RGB))


@pytest.mark.parametrize("orientation", range(1, 9))
def test_jpeg_exif_orientation_is_applied_as_a_browser_shows_it(orientation: int) -> None:
    """Phones store rotated photos with an EXIF orientation; the silhouette must be the one a person
    sees (and a browser draws), or pins drawn over the photo land elsewhere. Pillow's exif_transpose
    is the reference for what each of the eight values means."""
    import io

    from PIL import Image, ImageOps

    from app.core.vision.decode import jpeg_orientation

    h, w = 48, 80
    stored = np.zeros((h, w, 3), np.uint8)
    stored[5:20, 10:30] = (250, 30, 30)  # an asymmetric mark: every flip and turn moves it
    stored[30:44, 60:75] = (30, 30, 250)
    exif = Image.Exif()
    exif[0x0112] = orientation
    buf = io.BytesIO()
    Image.fromarray(stored).save(buf, format="JPEG", quality=95, exif=exif.tobytes())
    data = buf.getvalue()
    assert jpeg_orientation(data) == orientation
    expected = np.asarray(ImageOps.exif_transpose(Image.open(io.BytesIO(data))).convert("RGB"))
    decoded = decode_image(data).rgb
    assert decoded.shape == expected.shape
    assert np.abs(decoded.astype(int) - expected.astype(int)).mean() < 2.0


def test_orientation_of_a_jpeg_without_exif_is_normal() -> None:
    from app.core.vision.decode import jpeg_orientation

    ok, buf = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    assert ok and jpeg_orientation(bytes(buf)) == 1
