"""decode_png, the libpng-free decoder of common PNGs: the samples libpng gives, or None.

The oracle is libpng itself, through ``cv2.imdecode(..., IMREAD_UNCHANGED)``: PNGs are written here
byte by byte, with each row's filter, the IDAT split and the ancillary chunks drawn by hypothesis, so
every filter meets every depth and colour type, which no encoder's own choices would guarantee.
"""

from __future__ import annotations

import itertools
import struct
import tracemalloc
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from app.core.vision.decode import decode_image
from app.core.vision.png import PNG_SIGNATURE, decode_png
from app.errors import ImageDecodeError

PHOTOS_DIR = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "photos"
CHANNELS = {0: 1, 2: 3, 6: 4}


def chunk(kind: bytes, payload: bytes, *, crc_delta: int = 0) -> bytes:
    crc = (zlib.crc32(kind + payload) + crc_delta) & 0xFFFFFFFF
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", crc)


def paeth(a: int, b: int, c: int) -> int:
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return a if pa <= pb and pa <= pc else b if pb <= pc else c


def filtered_row(row: bytes, above: bytes, bpp: int, kind: int) -> bytes:
    """``row`` under PNG filter ``kind`` (spec section 9.2), written plainly as the reference."""
    out = bytearray([kind])
    for j, x in enumerate(row):
        a = row[j - bpp] if j >= bpp else 0
        b = above[j]
        c = above[j - bpp] if j >= bpp else 0
        predictor = [0, a, b, (a + b) // 2, paeth(a, b, c)][kind]
        out.append((x - predictor) & 0xFF)
    return bytes(out)


def png(
    samples: NDArray[np.uint8] | NDArray[np.uint16],
    colour: int,
    filters: list[int],
    *,
    splits: int = 1,
    level: int = 6,
    before: bytes = b"",
    between: bytes = b"",
    stream: bytes | None = None,
    ihdr: tuple[int, ...] | None = None,
) -> bytes:
    """``samples`` (H, W, C) as a PNG, row i filtered by ``filters[i]``, the zlib stream (or ``stream``)
    cut into ``splits`` IDAT chunks, ``before`` chunks ahead of them and ``between`` after the first."""
    h, w, c = samples.shape
    depth = 8 * samples.dtype.itemsize
    raw = samples.astype(">u2").tobytes() if depth == 16 else samples.tobytes()
    stride = w * c * depth // 8
    bpp = c * depth // 8
    rows = [raw[i * stride : (i + 1) * stride] for i in range(h)]
    body = b"".join(
        filtered_row(row, rows[i - 1] if i else bytes(stride), bpp, filters[i]) for i, row in enumerate(rows)
    )
    data = zlib.compress(body, level) if stream is None else stream
    cuts = np.linspace(0, len(data), splits + 1).astype(int)
    idats = [chunk(b"IDAT", data[a:b]) for a, b in itertools.pairwise(cuts)]
    header = ihdr if ihdr is not None else (w, h, depth, colour, 0, 0, 0)
    return (
        PNG_SIGNATURE
        + chunk(b"IHDR", struct.pack(">IIBBBBB", *header))
        + before
        + idats[0]
        + between
        + b"".join(idats[1:])
        + chunk(b"IEND", b"")
    )


def libpng(data: bytes) -> NDArray[np.generic] | None:
    """libpng's samples in the file's channel order, (H, W, C); None when it refuses the data."""
    out: NDArray[np.generic] | None = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if out is None:
        return None
    if out.ndim == 2:
        return out[:, :, None]
    ordered: NDArray[np.generic] = out[:, :, 2::-1] if out.shape[2] == 3 else out[:, :, [2, 1, 0, 3]]
    return ordered


@st.composite
def images(draw: st.DrawFn) -> tuple[NDArray[np.uint8] | NDArray[np.uint16], int, list[int], int, int]:
    colour = draw(st.sampled_from(sorted(CHANNELS)))
    depth = draw(st.sampled_from([8, 16]))
    h = draw(st.integers(1, 9))
    w = draw(st.integers(1, 9))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    # smooth or noisy: filters predict well or badly, both must decode
    noisy = rng.integers(0, 2**depth, (h, w, CHANNELS[colour]))
    smooth = np.cumsum(rng.integers(-3, 4, (h, w, CHANNELS[colour])), axis=1) % (2**depth)
    values = noisy if draw(st.booleans()) else smooth
    samples: NDArray[np.uint8] | NDArray[np.uint16] = (
        values.astype(np.uint8) if depth == 8 else values.astype(np.uint16)
    )
    filters = draw(st.lists(st.integers(0, 4), min_size=h, max_size=h))
    splits = draw(st.integers(1, 4))
    level = draw(st.integers(0, 9))
    return samples, colour, filters, splits, level


@settings(max_examples=300, deadline=None)
@given(images())
def test_every_filter_depth_and_colour_type_decodes_as_libpng_does(
    case: tuple[NDArray[np.uint8] | NDArray[np.uint16], int, list[int], int, int],
) -> None:
    samples, colour, filters, splits, level = case
    data = png(samples, colour, filters, splits=splits, level=level)
    fast = decode_png(data)
    assert fast is not None
    assert fast.dtype == samples.dtype
    np.testing.assert_array_equal(fast, samples)
    reference = libpng(data)
    assert reference is not None
    np.testing.assert_array_equal(fast, reference)


PASSIVE = [b"tEXt", b"zTXt", b"iTXt", b"tIME", b"pHYs", b"gAMA", b"cHRM", b"sRGB", b"iCCP"]


@pytest.mark.parametrize("kind", PASSIVE)
def test_passive_chunks_change_nothing_libpng_gives(kind: bytes) -> None:
    payloads = {
        b"tEXt": b"Comment\x00a camera",
        b"zTXt": b"Comment\x00\x00" + zlib.compress(b"a camera"),
        b"iTXt": b"Comment\x00\x00\x00\x00\x00a camera",
        b"tIME": struct.pack(">HBBBBB", 2026, 12, 25, 4, 0, 0),
        b"pHYs": struct.pack(">IIB", 3780, 3780, 1),
        b"gAMA": struct.pack(">I", 22727),  # gamma 2.2: OpenCV applies none
        b"cHRM": struct.pack(">8I", 31270, 32900, 64000, 33000, 30000, 60000, 15000, 6000),
        b"sRGB": b"\x00",
        b"iCCP": b"profile\x00\x00" + zlib.compress(b"not a real profile"),
    }
    samples = np.random.default_rng(1).integers(0, 256, (6, 5, 3)).astype(np.uint8)
    plain = png(samples, 2, [4] * 6)
    extra = chunk(kind, payloads[kind])
    # where the specification allows each: text and time anywhere, the colour chunks before IDAT
    with_chunk = png(samples, 2, [4] * 6, before=extra, between=extra if kind in (b"tEXt", b"tIME") else b"")
    fast = decode_png(with_chunk)
    assert fast is not None
    np.testing.assert_array_equal(fast, samples)
    np.testing.assert_array_equal(libpng(with_chunk), libpng(plain))


def rgb_samples() -> NDArray[np.uint8]:
    return np.random.default_rng(2).integers(0, 256, (6, 5, 3)).astype(np.uint8)


def body(samples: NDArray[np.uint8], rows: int | None = None, filter_byte: int = 0) -> bytes:
    h = samples.shape[0] if rows is None else rows
    row = samples.reshape(samples.shape[0], -1)
    return b"".join(bytes([filter_byte]) + row[i % samples.shape[0]].tobytes() for i in range(h))


def crc_damaged(data: bytes, kind: bytes) -> bytes:
    """``data`` with the CRC of its first ``kind`` chunk off by one."""
    at = data.index(kind) - 4
    (length,) = struct.unpack_from(">I", data, at)
    crc_at = at + 8 + length
    (crc,) = struct.unpack_from(">I", data, crc_at)
    return data[:crc_at] + struct.pack(">I", (crc + 1) & 0xFFFFFFFF) + data[crc_at + 4 :]


LIBPNG_CASES = {
    "interlaced": png(rgb_samples(), 2, [0] * 6, ihdr=(5, 6, 8, 2, 0, 0, 1)),
    "grey + alpha": png(np.zeros((6, 5, 2), np.uint8), 4, [0] * 6),
    "a tRNS colour key": png(rgb_samples(), 2, [0] * 6, before=chunk(b"tRNS", bytes(6))),
    "a bKGD chunk": png(rgb_samples(), 2, [0] * 6, before=chunk(b"bKGD", bytes(6))),
    "an unknown chunk": png(rgb_samples(), 2, [0] * 6, before=chunk(b"prVt", b"vendor")),
    "a damaged IHDR CRC": PNG_SIGNATURE
    + chunk(b"IHDR", struct.pack(">IIBBBBB", 5, 6, 8, 2, 0, 0, 0), crc_delta=1)
    + png(rgb_samples(), 2, [0] * 6)[33:],
    "a damaged IDAT CRC": crc_damaged(png(rgb_samples(), 2, [0] * 6), b"IDAT"),
    "a damaged ancillary CRC": png(rgb_samples(), 2, [0] * 6, before=chunk(b"tEXt", b"a\x00b", crc_delta=1)),
    "IDAT chunks apart": png(rgb_samples(), 2, [0] * 6, splits=2, between=chunk(b"tEXt", b"a\x00b")),
    "too few rows": png(rgb_samples(), 2, [0] * 6, stream=zlib.compress(body(rgb_samples(), rows=5))),
    "too many rows": png(rgb_samples(), 2, [0] * 6, stream=zlib.compress(body(rgb_samples(), rows=7))),
    "data after the zlib stream": png(
        rgb_samples(), 2, [0] * 6, stream=zlib.compress(body(rgb_samples())) + b"\x00\x01"
    ),
    "a bad Adler-32": png(
        rgb_samples(), 2, [0] * 6, stream=zlib.compress(body(rgb_samples()))[:-1] + b"\x00"
    ),
    "filter type 5": png(rgb_samples(), 2, [0] * 6, stream=zlib.compress(body(rgb_samples(), filter_byte=5))),
    "not zlib": png(rgb_samples(), 2, [0] * 6, stream=b"not a zlib stream"),
    "no IDAT": PNG_SIGNATURE
    + chunk(b"IHDR", struct.pack(">IIBBBBB", 5, 6, 8, 2, 0, 0, 0))
    + chunk(b"IEND", b""),
    "a palette": png(np.zeros((6, 5, 1), np.uint8), 3, [0] * 6, before=chunk(b"PLTE", bytes(3))),
    "4-bit grey": png(np.zeros((6, 5, 1), np.uint8), 0, [0] * 6, ihdr=(10, 6, 4, 0, 0, 0, 0)),
    "no IEND": png(rgb_samples(), 2, [0] * 6)[:-12],
}


@pytest.mark.parametrize("name", sorted(LIBPNG_CASES))
def test_anything_unusual_is_left_to_libpng_with_the_same_outcome(name: str) -> None:
    data = LIBPNG_CASES[name]
    assert decode_png(data) is None
    # decode_image's answer is libpng's: the same pixels, or a decode error where libpng refuses
    reference = libpng(data)
    if reference is None:
        with pytest.raises(ImageDecodeError):
            decode_image(data)
    else:
        try:
            image = decode_image(data)
        except ImageDecodeError:
            return  # decode_image's own checks (the header's size, the end of the data) may refuse first
        assert image.rgb.shape[:2] == reference.shape[:2]


@pytest.mark.parametrize("colour", sorted(CHANNELS))
def test_decode_image_gives_the_same_image_with_or_without_libpng(
    colour: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    samples = np.random.default_rng(colour).integers(0, 256, (7, 9, CHANNELS[colour])).astype(np.uint8)
    samples[..., -1] = np.where(np.arange(9) < 4, 0, 255) if colour == 6 else samples[..., -1]
    data = png(samples, colour, [0, 1, 2, 3, 4, 4, 1])
    fast = decode_image(data)
    monkeypatch.setattr("app.core.vision.decode.decode_png", lambda _data: None)
    slow = decode_image(data)
    np.testing.assert_array_equal(fast.rgb, slow.rgb)
    assert (fast.format, fast.bit_depth, fast.channels) == (slow.format, slow.bit_depth, slow.channels)
    if slow.alpha_mask is None:
        assert fast.alpha_mask is None
    else:
        assert fast.alpha_mask is not None
        np.testing.assert_array_equal(fast.alpha_mask, slow.alpha_mask)


def test_the_rgb_of_the_fast_path_is_contiguous_and_writable() -> None:
    image = decode_image(png(rgb_samples(), 2, [1] * 6))
    assert image.rgb.flags.c_contiguous
    assert image.rgb.dtype == np.uint8


def test_cv2_encoded_pngs_take_the_fast_path() -> None:
    bgr = np.random.default_rng(3).integers(0, 256, (48, 64, 3)).astype(np.uint8)
    for level in (0, 1, 9):
        ok, encoded = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, level])
        assert ok
        fast = decode_png(encoded.tobytes())
        assert fast is not None
        np.testing.assert_array_equal(fast, bgr[:, :, ::-1])


def shared_pngs() -> list[Path]:
    return sorted(PHOTOS_DIR.glob("**/*.png")) if PHOTOS_DIR.is_dir() else []


@pytest.mark.skipif(not shared_pngs(), reason="../shared/data/photos is absent (a fresh clone)")
@pytest.mark.parametrize("path", shared_pngs(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_the_shared_photos_decode_as_libpng_does(path: Path) -> None:
    data = path.read_bytes()
    fast = decode_png(data)
    assert fast is not None
    np.testing.assert_array_equal(fast, libpng(data))


def test_a_short_stream_declaring_many_pixels_is_left_to_libpng_without_a_large_buffer() -> None:
    """A 6000 x 6000 RGBA header over four rows of data: the inflate stops where the data does, instead
    of allocating the 144 MB the header promises (libpng then refuses the image)."""
    rows = np.zeros((4, 6000, 4), np.uint8)
    data = png(rows, 6, [0] * 4, ihdr=(6000, 6000, 8, 6, 0, 0, 0))
    tracemalloc.start()
    try:
        assert decode_png(data) is None
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 4 * 6000 * 4 * 4  # a few times the data there is, not the 144 MB declared
