"""Image fuzzing: malformed and edge-case uploads get their 4xx quickly, and nothing else escapes.

1. A table of images built here (truncated, bit-flipped, empty, wrong magic, 1 x 1, 16-bit, palette,
   CMYK, animated, pixel and allocation bombs, no object), each POSTed to /v1/cages: the status the
   SPEC gives (400 undecodable, 413 too large, 415 unsupported type, 422 no usable object; 200 for the
   valid ones), problem+json with a ``detail`` that names the problem, within a time bound, and within
   a bound on the process's peak memory (a decoder allocating what a header claims shows there).
2. The table, three rounds, against a real `cagenet serve` worker: its RSS after round 3 is within
   ``RSS_GROWTH_LIMIT_MB`` of its RSS after round 1.
3. A Hypothesis fuzz of the core (decode, segment, outline): mutated PNG/JPEG/BMP/TIFF/GIF encodings of
   an object, header sizes included, end in a silhouette inside the image or in a cagenet error that
   the service maps to a 4xx; each example within a time bound. Deterministic: derandomized, no
   example database.

Decisions the table records: a single-frame GIF is decoded, an animated one refused (415); an animated
PNG is its first frame (the default image, what a decoder without APNG shows); a CMYK JPEG is converted
to RGB; 16-bit PNG and TIFF are scaled to 8 bits.
"""

from __future__ import annotations

import io
import random
import shutil
import struct
import time
import zlib
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from PIL import Image

from app.api import Settings, create_app
from app.api.problems import problem_for
from app.core.vision.decode import MAX_JPEG_SCANS
from app.core.vision.pipeline import image_silhouette
from app.core.vision.segment import compile_kernels
from app.errors import CagenetError
from tests.live import ROOT, live_server
from tests.mutations import mutate

U8 = NDArray[np.uint8]

GRID = (41, 41, 90)  # coarse: the successes run the analytic caging set too
MM_PER_PX = 0.5
WIDTH, HEIGHT = 160, 120
OBJECT_BOX = (50, 40, 60, 40)  # x, y, w, h px: a dark plate on a light table
OBJECT_AREA_MM2 = OBJECT_BOX[2] * OBJECT_BOX[3] * MM_PER_PX**2
# Generous bounds, several times what a loaded 2-core machine takes: they catch a pathological decode
# (the scan bomb below took 7 s before it was refused, the 2 GB chunk 1.6 s), not a slow machine.
REFUSAL_TIME_LIMIT_S = 1.0
SUCCESS_TIME_LIMIT_S = 5.0
PEAK_MEMORY_LIMIT_MB = 150.0  # the tile bomb peaked at 860 MB, the chunk bomb at 1.9 GB
RSS_GROWTH_LIMIT_MB = 50.0
ROUNDS = 3

SLUGS = {
    200: {"ok"},
    400: {"undecodable"},
    413: {"too-large"},
    415: {"unsupported-type"},
    422: {"no-object", "several-objects", "object-cut", "object-too-small", "invalid-input"},
}


# ---------------------------------------------------------------------------------------------------
# encodings


def scene(width: int = WIDTH, height: int = HEIGHT, box: tuple[int, int, int, int] | None = OBJECT_BOX) -> U8:
    """(H, W, 3) RGB: a light table with a dark plate on it (or nothing, ``box=None``)."""
    rgb = np.empty((height, width, 3), np.uint8)
    rgb[:] = (205, 200, 190)
    if box is not None:
        x, y, w, h = box
        rgb[y : y + h, x : x + w] = (40, 50, 60)
    return rgb


def cv2_encode(pixels: NDArray[Any], ext: str, params: tuple[int, ...] = ()) -> bytes:
    """cv2.imencode of grey (H, W) or RGB (H, W, 3) pixels given in RGB order."""
    if pixels.ndim == 3:
        pixels = cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(ext, pixels, list(params))
    assert ok, f"cv2 could not encode {ext}"
    return bytes(buf.tobytes())


def pil_encode(images: list[Image.Image], fmt: str, **options: Any) -> bytes:
    buf = io.BytesIO()
    if len(images) > 1:
        options |= {"save_all": True, "append_images": images[1:]}
    images[0].save(buf, format=fmt, **options)
    return buf.getvalue()


def png_chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def png_grey_bomb(width: int, height: int) -> bytes:
    """A well-formed grey PNG of a few hundred bytes whose header declares ``width`` x ``height``."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    rows = zlib.compress(b"".join(b"\x00" + bytes(width) for _ in range(4)))
    return (
        b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", rows) + png_chunk(b"IEND", b"")
    )


def png_with_huge_chunk(length: int = 2_000_000_000) -> bytes:
    """A valid PNG with a text chunk before its image data declaring ``length`` bytes it does not have:
    OpenCV allocated them before finding out (2 GB and 1.6 s)."""
    data = cv2_encode(scene(), ".png")
    at = data.index(b"IDAT") - 4
    return data[:at] + struct.pack(">I", length) + b"tEXt" + b"Comment\x00" + data[at:]


def tiff_bytes(width: int, height: int, pixels: bytes, *, tile: int | None = None) -> bytes:
    """An uncompressed little-endian RGB TIFF written by hand: one strip, or one ``tile`` x ``tile``
    tile of ``pixels``, the directory first."""
    entries: list[tuple[int, int, int]] = [  # (tag, type, value), by tag as TIFF requires
        (256, 4, width),
        (257, 4, height),
        (258, 3, 8),
        (259, 3, 1),
        (262, 3, 2),
        (277, 3, 3),
    ]
    if tile is None:
        entries += [(273, 4, -1), (278, 4, height), (279, 4, len(pixels))]
    else:
        entries += [(322, 4, tile), (323, 4, tile), (324, 4, -1), (325, 4, len(pixels))]
    entries.sort()
    data_offset = 8 + 2 + 12 * len(entries) + 4
    out = b"II*\x00" + struct.pack("<IH", 8, len(entries))
    for tag, kind, value in entries:
        value = data_offset if value == -1 else value
        out += (
            struct.pack("<HHIHH", tag, kind, 1, value, 0)
            if kind == 3
            else struct.pack("<HHII", tag, kind, 1, value)
        )
    return out + struct.pack("<I", 0) + pixels


def with_jpeg_frame_size(jpeg: bytes, width: int, height: int) -> bytes:
    out = bytearray(jpeg)
    sof = next(i for i in range(2, len(out) - 1) if out[i] == 0xFF and out[i + 1] in (0xC0, 0xC1, 0xC2))
    out[sof + 5 : sof + 9] = struct.pack(">HH", height, width)
    return bytes(out)


def jpeg_scan_bomb(side: int = 4000, extra_scans: int = 10_000) -> bytes:
    """A flat progressive JPEG with its smallest scan repeated ``extra_scans`` times (12 bytes each):
    libjpeg warns of the bogus progression and re-reads the whole image for every one of them."""
    jpeg = cv2_encode(np.full((side, side, 3), 128, np.uint8), ".jpg", (cv2.IMWRITE_JPEG_PROGRESSIVE, 1))
    starts = [i for i in range(len(jpeg) - 1) if jpeg[i] == 0xFF and jpeg[i + 1] in (0xC4, 0xDA)]
    segments = [jpeg[a:b] for a, b in zip(starts, [*starts[1:], len(jpeg) - 2], strict=True)]
    smallest = min((s for s in segments if s[1] == 0xDA), key=len)
    return jpeg[:-2] + smallest * extra_scans + b"\xff\xd9"


def flipped(data: bytes, seed: int, flips: int = 4) -> bytes:
    """``data`` with ``flips`` random bits flipped after its magic number (16 bytes)."""
    rng = random.Random(seed)
    out = bytearray(data)
    for _ in range(flips):
        out[rng.randrange(16, len(out))] ^= 1 << rng.randrange(8)
    return bytes(out)


@cache
def valid() -> dict[str, bytes]:
    """The object scene in each supported format and variant."""
    rgb = scene()
    rgb16 = rgb.astype(np.uint16) * 257
    pil_rgb = Image.fromarray(rgb)
    blank = Image.fromarray(scene(box=None))
    return {
        "png": cv2_encode(rgb, ".png"),
        "jpeg": cv2_encode(rgb, ".jpg", (cv2.IMWRITE_JPEG_QUALITY, 90)),
        "jpeg progressive": cv2_encode(rgb, ".jpg", (cv2.IMWRITE_JPEG_PROGRESSIVE, 1)),
        "bmp": cv2_encode(rgb, ".bmp"),
        "tiff": cv2_encode(rgb, ".tiff"),
        "gif": pil_encode([pil_rgb.quantize(16)], "GIF"),
        "png 16-bit": cv2_encode(rgb16, ".png"),
        "png 16-bit grey": cv2_encode(rgb16[..., 0], ".png"),
        "tiff 16-bit": cv2_encode(rgb16, ".tiff"),
        "png palette": pil_encode([pil_rgb.quantize(16)], "PNG"),
        "jpeg cmyk": pil_encode([pil_rgb.convert("CMYK")], "JPEG", quality=90),
        "png animated (first frame used)": pil_encode([pil_rgb, blank], "PNG"),
    }


# ---------------------------------------------------------------------------------------------------
# the table


@dataclass(frozen=True)
class Case:
    """An upload (and ``form`` fields) and what it must get: one of ``statuses`` (with that status's
    slug), a detail matching every word of ``says`` ("a|b" is either), and for a 200 the plate's area
    (``exact``) or any object."""

    name: str
    data: bytes
    statuses: frozenset[int]
    says: tuple[str, ...] = ()
    slug: str | None = None
    exact: bool = True
    form: tuple[tuple[str, str], ...] = ()


def refused(name: str, data: bytes, status: int, slug: str, *says: str) -> Case:
    return Case(name, data, frozenset({status}), says, slug)


@cache
def cases() -> tuple[Case, ...]:
    images = valid()
    table: list[Case] = []
    for name in ("png", "jpeg", "tiff"):
        data = images[name]
        # OpenCV writes a TIFF's directory last, so a cut TIFF is told apart from a corrupt one only
        # when the cut reaches the directory
        says = "truncated" if name != "tiff" else "truncated|corrupt"
        # in the header, at its end, mid-body, one byte short
        table.extend(
            refused(f"{name} cut at {cut}", data[:cut], 400, "undecodable", says, name)
            for cut in sorted({12, 30, len(data) // 2, len(data) - 1})
        )
    # a flip may land where the decoder never looks, or change pixels only: then it still decodes,
    # and what counts is an answer the SPEC allows (never a 5xx), whatever the segmentation makes of it
    table += [
        Case(f"{name} bit-flipped seed {seed}", flipped(images[name], seed), frozenset(SLUGS), exact=False)
        for name in ("png", "jpeg", "tiff")
        for seed in range(3)
    ]
    table += [
        refused("zero bytes", b"", 400, "undecodable", "empty", "0 bytes"),
        refused("text", b"name,width\nplate,60\n", 415, "unsupported-type", "unsupported image type"),
        refused(
            "pdf header",
            b"%PDF-1.7\n%\xe2\xe3\xcf\xd3\n1 0 obj\n<<>>\nendobj\n",
            415,
            "unsupported-type",
            "unsupported image type",
            "25 50 44 46",  # its first bytes, "%PDF"
        ),
        refused(
            "png magic then garbage",
            b"\x89PNG\r\n\x1a\n" + random.Random(1).randbytes(200),
            400,
            "undecodable",
            "corrupt",
            "png",
        ),
        refused(
            "animated gif",
            pil_encode([Image.fromarray(scene()), Image.fromarray(scene(box=None))], "GIF"),
            415,
            "unsupported-type",
            "animated gif",
            "2 frames",
        ),
        refused("1 x 1", cv2_encode(scene(1, 1, None), ".png"), 422, "object-too-small", "1 x 1 px"),
        refused("1 x 100", cv2_encode(scene(1, 100, None), ".png"), 422, "object-too-small", "1 x 100 px"),
        refused(
            "20000 x 20 strip",
            cv2_encode(scene(20_000, 20, (9000, 4, 12, 12)), ".png"),
            422,
            "invalid-input",
            "20000 x 20",
            "long and thin",
        ),
        Case(
            "region of interest 1 x 1",
            images["png"],
            frozenset({422}),
            ("region of interest is 1 x 1 px",),
            "object-too-small",
            form=(("roi", "70,50,1,1"),),
        ),
        refused("uniform colour", cv2_encode(scene(box=None), ".png"), 422, "no-object", "no object found"),
        refused(
            "png 20000 x 20000", png_grey_bomb(20_000, 20_000), 413, "too-large", "20000 x 20000", "pixels"
        ),
        refused(
            "png 100000 x 100000",
            png_grey_bomb(100_000, 100_000),
            413,
            "too-large",
            "100000 x 100000",
            "pixels",
        ),
        refused(
            "jpeg frame 30000 x 30000",
            with_jpeg_frame_size(images["jpeg"], 30_000, 30_000),
            413,
            "too-large",
            "30000 x 30000",
        ),
        refused(
            "tiff 100000 x 100000",
            tiff_bytes(100_000, 100_000, bytes(300)),
            413,
            "too-large",
            "100000 x 100000",
        ),
        refused(
            "tiff 64 x 48 in 15008 x 15008 tiles",
            tiff_bytes(64, 48, bytes(300), tile=15_008),
            413,
            "too-large",
            "tiles",
            "15008 x 15008",
        ),
        refused(
            "png chunk declaring 2 GB", png_with_huge_chunk(), 400, "undecodable", "text", "2000000012 bytes"
        ),
        refused(
            "jpeg with 10000 repeated scans",
            jpeg_scan_bomb(),
            400,
            "undecodable",
            f"more than {MAX_JPEG_SCANS} scans",
        ),
    ]
    table += [
        Case(name, images[name], frozenset({200}))
        for name in (
            "png 16-bit",
            "png 16-bit grey",
            "tiff 16-bit",
            "png palette",
            "jpeg cmyk",
            "gif",
            "png animated (first frame used)",
        )
    ]
    return tuple(table)


# ---------------------------------------------------------------------------------------------------
# uploading and judging


@dataclass(frozen=True)
class Answer:
    status: int
    slug: str
    detail: str
    seconds: float
    peak_mb: float | None
    body: dict[str, Any]


def vm_mb(pid: int | str, field: str) -> float:
    """A /proc/<pid>/status memory field (VmRSS, VmHWM) in MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no {field} in /proc/{pid}/status")


def reset_peak(pid: int | str) -> bool:
    """Reset VmHWM to the current RSS (Linux's clear_refs "5"); False where the kernel does not allow it."""
    try:
        Path(f"/proc/{pid}/clear_refs").write_text("5")
    except OSError:
        return False
    return True


def upload(client: httpx.Client, case: Case, *, pid: int | str | None = None) -> Answer:
    """POST the case's bytes as the image; ``pid``: the serving process, whose peak memory to measure."""
    rss_before = vm_mb(pid, "VmRSS") if pid is not None and reset_peak(pid) else None
    started = time.perf_counter()
    response = client.post(
        "/v1/cages",
        files={"image": ("upload", case.data, "application/octet-stream")},
        data={"mm_per_px": str(MM_PER_PX), "method": "analytic", **dict(case.form)},
    )
    seconds = time.perf_counter() - started
    peak = None if pid is None or rss_before is None else vm_mb(pid, "VmHWM") - rss_before
    body: dict[str, Any] = response.json()
    if response.status_code == 200:
        return Answer(200, "ok", "", seconds, peak, body)
    assert response.headers["content-type"].startswith("application/problem+json"), response.headers
    slug = str(body.get("type", "")).removeprefix("urn:cagenet:problem:")
    return Answer(response.status_code, slug, str(body.get("detail", "")), seconds, peak, body)


def judge(case: Case, answer: Answer) -> list[str]:
    """What is wrong with the answer to a case (nothing: an empty list)."""
    wrong = []
    if answer.status not in case.statuses:
        wrong.append(f"status {answer.status}, expected {sorted(case.statuses)}")
    elif answer.slug not in SLUGS[answer.status] or (case.slug is not None and answer.slug != case.slug):
        wrong.append(
            f"type {answer.slug!r} for {answer.status}, expected {case.slug or SLUGS[answer.status]}"
        )
    if answer.status != 200:
        detail = answer.detail.lower().replace(",", "")
        if answer.body.get("status") != answer.status or not answer.body.get("title"):
            wrong.append(f"not a problem document: {answer.body}")
        if "\n" in detail or not 10 <= len(detail) <= 300:
            wrong.append(f"detail not one clear line: {answer.detail!r}")
        missing = [word for word in case.says if not any(w in detail for w in word.split("|"))]
        if missing:
            wrong.append(f"detail {answer.detail!r} does not say {missing}")
    else:
        area = answer.body["object"]["area_mm2"]
        if case.exact and abs(area - OBJECT_AREA_MM2) > 0.05 * OBJECT_AREA_MM2:
            wrong.append(f"object area {area} mm^2, the plate is {OBJECT_AREA_MM2}")
        if not area > 0:
            wrong.append(f"object area {area} mm^2")
    limit = SUCCESS_TIME_LIMIT_S if answer.status == 200 else REFUSAL_TIME_LIMIT_S
    if answer.seconds > limit:
        wrong.append(f"took {answer.seconds:.2f} s, more than {limit} s")
    if answer.peak_mb is not None and answer.peak_mb > PEAK_MEMORY_LIMIT_MB:
        wrong.append(
            f"peak memory {answer.peak_mb:.0f} MB above the RSS before, more than {PEAK_MEMORY_LIMIT_MB}"
        )
    return wrong


def row(case: Case, answer: Answer) -> str:
    peak = "-" if answer.peak_mb is None else f"{answer.peak_mb:5.1f} MB"
    shown = answer.detail if answer.status != 200 else f"object {answer.body['object']['area_mm2']:.1f} mm^2"
    took = f"{answer.seconds * 1e3:7.1f} ms"
    return f"{case.name:42s} {answer.status} {answer.slug:17s} {took} {peak:>9s}  {shown}"


# ---------------------------------------------------------------------------------------------------
# 1. the table over HTTP (in process: TestClient)


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    folder = tmp_path_factory.mktemp("image-fuzz")
    shutil.copytree(ROOT / "model_store", folder / "model_store")
    service = Settings(
        store=folder / "model_store", grid=GRID, results_dir=folder / "results", sync_label_seconds=60.0
    )
    with TestClient(create_app(service), raise_server_exceptions=False) as test_client:
        # the first image pays for the JIT and the caches: not a case's time; and the kernels of a
        # support surface, which that image does not reach, are compiled too (a bit-flipped JPEG that
        # reached them first took 2 s in a clean clone)
        test_client.post("/v1/cages", files={"image": ("warm", valid()["png"])}, data={"method": "analytic"})
        compile_kernels()
        yield test_client


@pytest.mark.parametrize("case", cases(), ids=[c.name for c in cases()])
def test_image_gets_its_answer_quickly_in_bounded_memory(client: TestClient, case: Case) -> None:
    answer = upload(client, case, pid="self")
    print(row(case, answer))
    assert judge(case, answer) == [], row(case, answer)


# ---------------------------------------------------------------------------------------------------
# 2. the table, three rounds, against a real worker


def child_pids(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def test_worker_memory_stays_bounded_over_rounds(tmp_path: Path) -> None:
    rss_mb: list[float] = []
    peaks_mb: list[float] = []
    wrong: list[str] = []
    with live_server(tmp_path, env={"CAGENET_GRID": str(list(GRID))}) as server:
        # with one worker uvicorn serves in the `cagenet serve` process itself, no supervisor above it
        worker = server.process.pid
        spawned = [p for p in child_pids(worker) if b"spawn" in Path(f"/proc/{p}/cmdline").read_bytes()]
        assert spawned == [], f"uvicorn started worker processes {spawned}: measure those instead"
        with httpx.Client(base_url=server.url, timeout=60.0) as http:
            http.post("/v1/cages", files={"image": ("warm", valid()["png"])}, data={"method": "analytic"})
            warm_mb = vm_mb(worker, "VmRSS")
            for _ in range(ROUNDS):
                for case in cases():
                    answer = upload(http, case, pid=worker)
                    wrong += [f"{case.name}: {w}" for w in judge(case, answer)]
                    peaks_mb.append(answer.peak_mb or 0.0)
                rss_mb.append(vm_mb(worker, "VmRSS"))
        log = server.log_tail()
    print(
        f"worker RSS: {warm_mb:.1f} MB after warm-up, after rounds 1..{ROUNDS}: "
        + ", ".join(f"{r:.1f}" for r in rss_mb)
        + f" MB; growth {rss_mb[-1] - rss_mb[0]:+.1f} MB; largest peak of one request {max(peaks_mb):.1f} MB"
    )
    assert wrong == [], "\n".join(wrong) + "\n" + log
    assert rss_mb[-1] - rss_mb[0] <= RSS_GROWTH_LIMIT_MB, (rss_mb, log)


# ---------------------------------------------------------------------------------------------------
# 3. a Hypothesis fuzz of the core: decode, segment, outline


FUZZ_EXAMPLES = 1000
FUZZ_MAX_PIXELS = 1_000_000  # a mutated header may declare millions of pixels: keep each example cheap
FUZZ_EXAMPLE_LIMIT_S = 2.0


@cache
def fuzz_seeds() -> dict[str, bytes]:
    """The table's valid encodings, and a PNG whose alpha channel cuts the plate out (the mask path)."""
    rgba = np.dstack([scene(), np.where(scene()[..., :1] < 100, 255, 0).astype(np.uint8)])
    ok, png_rgba = cv2.imencode(".png", cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))
    assert ok
    return valid() | {"png alpha cut-out": bytes(png_rgba.tobytes())}


def with_size(data: bytes, width: int, height: int) -> bytes:
    """The encoding with its header's image size overwritten, the rest as it was (PNG: CRC fixed, so
    that the decoder believes it)."""
    out = bytearray(data)
    if data.startswith(b"\x89PNG"):
        out[16:24] = struct.pack(">II", width, height)
        out[29:33] = struct.pack(">I", zlib.crc32(bytes(out[12:29])))
    elif data.startswith(b"\xff\xd8"):
        return with_jpeg_frame_size(data, width & 0xFFFF, height & 0xFFFF)
    elif data.startswith(b"BM"):
        out[18:26] = struct.pack("<II", width, height)  # read as signed: above 2**31 is top-down
    elif data.startswith(b"GIF"):
        out[6:10] = struct.pack("<HH", width & 0xFFFF, height & 0xFFFF)
    else:  # TIFF: the first directory's ImageWidth and ImageLength, SHORT or LONG
        endian = "<" if data[:2] == b"II" else ">"
        (directory,) = struct.unpack_from(endian + "I", data, 4)
        (count,) = struct.unpack_from(endian + "H", data, directory)
        for k in range(count):
            entry = directory + 2 + 12 * k
            tag, kind = struct.unpack_from(endian + "HH", data, entry)
            if tag in (256, 257):
                value = width if tag == 256 else height
                fmt = "H" if kind == 3 else "I"
                struct.pack_into(endian + fmt, out, entry + 8, value & (0xFFFF if kind == 3 else 0xFFFFFFFF))
    return bytes(out)


MUTATIONS = st.lists(
    st.tuples(
        st.sampled_from(["truncate", "flip", "flip", "insert", "overwrite", "delete"]),
        st.integers(min_value=0, max_value=2**20),
        st.binary(min_size=1, max_size=16),
    ),
    max_size=4,
)
SIDES = st.sampled_from(
    [0, 1, 2, 13, 14, 15, 40, 119, 120, 121, 159, 160, 161, 401, 5000, 65535]
) | st.integers(0, 2**32 - 1)
# mostly around the plate (50..110, 40..80 px), some cutting it, some outside the image
ROIS = st.tuples(st.integers(0, 60), st.integers(0, 50), st.integers(0, 170), st.integers(0, 130))


def core_outcome(data: bytes, roi: tuple[int, int, int, int] | None = None) -> str:
    """What decode, segment and outline make of ``data``, checked: "silhouette" (inside the image) or
    the name of a cagenet error the service answers with a 4xx. Anything else raises."""
    started = time.perf_counter()
    refusal: CagenetError | None = None
    try:
        found = image_silhouette(data, MM_PER_PX, roi=roi, max_pixels=FUZZ_MAX_PIXELS)
    except CagenetError as error:
        refusal = error
    if refusal is not None:
        status = problem_for(refusal)[0]
        assert 400 <= status < 500, f"{type(refusal).__name__} would be answered {status}: {refusal}"
        outcome = type(refusal).__name__
    else:
        width, height = found.image.size
        contour = found.silhouette.contour_px
        assert np.isfinite(contour).all() and len(contour) >= 3
        assert (contour >= -1).all() and (contour[:, 0] <= width).all() and (contour[:, 1] <= height).all()
        assert 0 < found.silhouette.area_px <= width * height
        outcome = "silhouette"
    elapsed = time.perf_counter() - started
    assert elapsed < FUZZ_EXAMPLE_LIMIT_S, f"{outcome} after {elapsed:.2f} s"
    return outcome


def test_fuzz_decode_and_segment() -> None:
    outcomes: Counter[str] = Counter()

    @settings(max_examples=FUZZ_EXAMPLES, derandomize=True, database=None, deadline=None)
    @given(
        seed=st.sampled_from(sorted(fuzz_seeds())),
        size=st.none() | st.tuples(SIDES, SIDES),
        mutations=MUTATIONS,
        roi=st.none() | ROIS,
    )
    def example(
        seed: str,
        size: tuple[int, int] | None,
        mutations: list[tuple[str, int, bytes]],
        roi: tuple[int, int, int, int] | None,
    ) -> None:
        data = fuzz_seeds()[seed]
        if size is not None:
            data = with_size(data, *size)
        outcomes[core_outcome(mutate(data, mutations), roi)] += 1

    started = time.perf_counter()
    example()
    elapsed = time.perf_counter() - started
    print(f"{sum(outcomes.values())} examples in {elapsed:.1f} s: {dict(outcomes.most_common())}")
    # the fuzz reached the segmentation and the outline, not only the decoder's refusals (most
    # mutations break the encoding: 4 % of the examples end in a silhouette, 12 % in a segmentation error)
    assert outcomes["silhouette"] >= 20, outcomes
    segmentation = ("NoObjectError", "ObjectCutError", "ObjectTooSmallError", "SeveralObjectsError")
    assert sum(outcomes[name] for name in segmentation) >= 20, outcomes
