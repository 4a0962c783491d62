"""Timing of the vision path (decode, segment, silhouette) on 640 x 480 photos, printed as markdown tables.

1. Decoding: ``cv2.imdecode`` alone on the same bytes (the reference: the IMREAD_UNCHANGED call
   decode_image makes for a JPEG, and made for a PNG before app/core/vision/png.py) against
   ``decode_image`` (header parse, limits, colour conversion; a common PNG without libpng), and their
   ratio.
2. Per image, without and with GrabCut: ``segment`` alone (on the decoded RGB), ``silhouette`` alone (on
   that segmentation) and decode + segment + silhouette in a row. A segmentation or outline that raises
   (``SegmentationError`` on some real photos) is recorded as the outcome and still timed, to the raise.
3. The refusal of over-limit input by ``decode_image``: a 20,000 x 20,000 pixel-bomb PNG of a few hundred
   bytes, a JPEG whose frame header declares 30,000 x 30,000, and a 30 MB byte string.

Every figure is the median of N repeats after one warm-up call. Images: ../shared/data/photos/umd/*.jpg
and gt_affkp/*.png when that checkout is present, and always a synthetic 640 x 480 JPEG (a dark polygon on
a light gradient), so the bench runs without shared data. The issue's bars: decode + segment + contour
median <= 10 ms without GrabCut for a 640 x 480 photo, and an over-limit refusal <= 5 ms.

Run from the repository root: ``python bench/bench_vision.py [--repeats N] [--grabcut-repeats N]
[--quick] [--photos DIR]``. Wall-clock on whatever else the machine is doing; the script asserts nothing.
"""

from __future__ import annotations

import argparse
import statistics
import struct
import sys
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import tables  # noqa: E402  (bench/tables.py: run as a script, bench/ is on sys.path)

from app.core.vision.decode import decode_image  # noqa: E402
from app.core.vision.segment import Segmentation, segment  # noqa: E402
from app.core.vision.silhouette import silhouette  # noqa: E402
from app.errors import CagenetError  # noqa: E402

DEFAULT_PHOTOS = ROOT / ".." / "shared" / "data" / "photos"
PHOTO_GLOBS = ("umd/*.jpg", "gt_affkp/*.png")
SIZE = (640, 480)  # (width, height) px
PIPELINE_BAR_MS = 10.0
REFUSAL_BAR_US = 5000.0
MB = 1024 * 1024


@dataclass(frozen=True)
class Timing:
    """Median and minimum wall time (s) of ``repeats`` calls after a warm-up, and how the calls ended."""

    median_s: float
    min_s: float
    repeats: int
    outcome: str  # "ok" or the CagenetError subclass raised


@dataclass(frozen=True)
class ImageRow:
    name: str
    data: bytes
    size: tuple[int, int]
    imdecode: Timing
    decode: Timing


@dataclass(frozen=True)
class PipelineRow:
    name: str
    grabcut: bool
    segment: Timing
    silhouette: Timing | None  # None when segment raised: there is nothing to outline
    pipeline: Timing


def timed(call: Callable[[], object], repeats: int) -> Timing:
    """Time ``call`` ``repeats`` times after one warm-up; a CagenetError is an outcome, not a failure."""

    def once() -> tuple[float, str]:
        started = time.perf_counter()
        try:
            call()
            outcome = "ok"
        except CagenetError as exc:
            outcome = type(exc).__name__
        return time.perf_counter() - started, outcome

    once()  # warm-up: imports, caches, page faults
    runs = [once() for _ in range(repeats)]
    outcomes = sorted({outcome for _, outcome in runs})
    return Timing(
        median_s=statistics.median(t for t, _ in runs),
        min_s=min(t for t, _ in runs),
        repeats=repeats,
        outcome=" / ".join(outcomes),
    )


# ---------------------------------------------------------------------------------------------------
# inputs


def synthetic_jpeg(width: int = SIZE[0], height: int = SIZE[1], seed: int = 0) -> bytes:
    """A light left-to-right and top-to-bottom gradient with a dark, non-convex polygon near the middle."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    grey = 185.0 + 45.0 * u / (width - 1) + 15.0 * v / (height - 1)
    rgb = np.stack([grey, grey - 5.0, grey - 12.0], axis=-1)
    polygon_px = np.array(
        [[250, 150], [420, 170], [450, 260], [380, 330], [330, 280], [260, 320], [220, 240]], np.int32
    )
    mask = np.zeros((height, width), np.uint8)
    cv2.fillPoly(mask, [polygon_px], 255)
    mask_f = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (5, 5), 1.2)[..., None]
    rgb = rgb * (1.0 - mask_f) + np.array([55.0, 48.0, 42.0]) * mask_f
    rgb += np.random.default_rng(seed).normal(0.0, 2.0, rgb.shape)
    bgr = np.clip(rgb, 0, 255).astype(np.uint8)[:, :, ::-1]
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(bgr), [cv2.IMWRITE_JPEG_QUALITY, 90])
    if not ok:
        raise SystemExit("cv2 could not encode the synthetic JPEG")
    return bytes(buf.tobytes())


def _png_chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def png_pixel_bomb(width: int = 20_000, height: int = 20_000) -> bytes:
    """A grey PNG with correct CRCs whose IHDR declares ``width`` x ``height`` but holds four rows."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress((b"\x00" + bytes(width)) * 4)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", idat)
        + _png_chunk(b"IEND", b"")
    )


def jpeg_declaring(jpeg: bytes, width: int, height: int) -> bytes:
    """``jpeg`` with its first frame header's size overwritten."""
    out = bytearray(jpeg)
    i = next(k for k in range(2, len(out) - 1) if out[k] == 0xFF and out[k + 1] in (0xC0, 0xC1, 0xC2))
    out[i + 5 : i + 9] = struct.pack(">HH", height, width)
    return bytes(out)


def load_images(photos: Path | None) -> list[tuple[str, bytes]]:
    images = [("synthetic polygon (JPEG)", synthetic_jpeg())]
    if photos is None:
        return images
    if not photos.is_dir():
        print(f"_no photos at {photos.resolve()}: the synthetic image only_\n")
        return images
    paths = [path for pattern in PHOTO_GLOBS for path in sorted(photos.glob(pattern))]
    return images + [(f"{path.parent.name}/{path.name}", path.read_bytes()) for path in paths]


# ---------------------------------------------------------------------------------------------------
# measurements


def time_image(name: str, data: bytes, repeats: int) -> ImageRow:
    buffer = np.frombuffer(data, dtype=np.uint8)
    image = decode_image(data)
    return ImageRow(
        name=name,
        data=data,
        size=image.size,
        imdecode=timed(lambda: cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED), repeats),
        decode=timed(lambda: decode_image(data), repeats),
    )


def time_pipeline(row: ImageRow, grabcut: bool, repeats: int) -> PipelineRow:
    rgb: NDArray[np.uint8] = decode_image(row.data).rgb
    seg: Segmentation | None
    try:
        seg = segment(rgb, grabcut=grabcut)
    except CagenetError:
        seg = None
    outline = None if seg is None else timed(partial(silhouette, seg), repeats)

    def whole() -> None:
        image = decode_image(row.data)
        silhouette(segment(image.rgb, grabcut=grabcut))

    return PipelineRow(
        name=row.name,
        grabcut=grabcut,
        segment=timed(lambda: segment(rgb, grabcut=grabcut), repeats),
        silhouette=outline,
        pipeline=timed(whole, repeats),
    )


def time_refusals(jpeg: bytes, repeats: int) -> list[tuple[str, int, Timing]]:
    cases = [
        ("PNG pixel bomb, IHDR 20,000 x 20,000", png_pixel_bomb()),
        ("JPEG, SOF 30,000 x 30,000", jpeg_declaring(jpeg, 30_000, 30_000)),
        ("30 MB byte string (limit 20 MB)", bytes(30 * MB)),
    ]
    return [(label, len(data), timed(partial(decode_image, data), repeats)) for label, data in cases]


# ---------------------------------------------------------------------------------------------------
# output


def ms(t: Timing | None) -> str:
    return "n/a" if t is None else f"{1e3 * t.median_s:.2f}"


def machine_line() -> str:
    return tables.machine_line(
        f"numpy {np.__version__}", f"OpenCV {cv2.__version__} ({cv2.getNumThreads()} threads)"
    )


def print_decoding(rows: list[ImageRow]) -> None:
    print("## Decoding: median wall time per call (ms)\n")
    table = []
    for r in rows:
        ratio = r.decode.median_s / r.imdecode.median_s
        table.append(
            [
                r.name,
                f"{r.size[0]} x {r.size[1]}",
                f"{len(r.data) / 1024:.0f}",
                str(r.decode.repeats),
                ms(r.imdecode),
                ms(r.decode),
                f"{ratio:.2f}",
            ]
        )
    tables.print_table(["image", "size", "KiB", "repeats", "cv2.imdecode", "decode_image", "ratio"], table)


def print_pipeline(rows: list[PipelineRow], sizes: dict[str, tuple[int, int]], grabcut: bool) -> None:
    print(f"## Segmentation and outline, grabcut={grabcut}: median wall time per call (ms)\n")
    columns = ["image", "outcome", "repeats", "segment", "silhouette", "decode+segment+silhouette"]
    if not grabcut:
        columns.append(f"<= {PIPELINE_BAR_MS:g} ms")
    table = []
    for r in rows:
        if r.grabcut != grabcut:
            continue
        cells = [r.name, r.pipeline.outcome, str(r.pipeline.repeats), ms(r.segment), ms(r.silhouette)]
        cells.append(ms(r.pipeline))
        if not grabcut:
            at_size = sizes[r.name] == SIZE
            cells.append(
                ("yes" if 1e3 * r.pipeline.median_s <= PIPELINE_BAR_MS else "no") if at_size else "-"
            )
        table.append(cells)
    tables.print_table(columns, table)


def print_refusals(rows: list[tuple[str, int, Timing]]) -> None:
    print("## Over-limit refusal by decode_image: wall time per call (us)\n")
    table = [
        [
            label,
            f"{n:,}",
            t.outcome,
            str(t.repeats),
            f"{1e6 * t.median_s:.1f}",
            f"{1e6 * t.min_s:.1f}",
            "yes" if 1e6 * t.median_s <= REFUSAL_BAR_US else "no",
        ]
        for label, n, t in rows
    ]
    columns = ["input", "bytes", "outcome", "repeats", "median", "min", f"<= {REFUSAL_BAR_US:g} us"]
    tables.print_table(columns, table)


def print_summary(pipelines: list[PipelineRow], sizes: dict[str, tuple[int, int]]) -> None:
    at_size = [r for r in pipelines if not r.grabcut and sizes[r.name] == SIZE]
    if not at_size:
        return
    medians = [1e3 * r.pipeline.median_s for r in at_size]
    ok = [1e3 * r.pipeline.median_s for r in at_size if r.pipeline.outcome == "ok"]
    passed = sum(m <= PIPELINE_BAR_MS for m in medians)
    print(
        f"Bar: decode + segment + contour <= {PIPELINE_BAR_MS:g} ms without GrabCut at "
        f"{SIZE[0]} x {SIZE[1]}: met by {passed} of {len(medians)} images; median over images "
        f"{statistics.median(medians):.1f} ms (max {max(medians):.1f} ms)"
        + (f"; over the {len(ok)} that segment: median {statistics.median(ok):.1f} ms." if ok else ".")
    )
    print()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=21, help="timed calls per figure (default 21)")
    parser.add_argument("--grabcut-repeats", type=int, default=5, help="timed calls with GrabCut (default 5)")
    parser.add_argument("--refusal-repeats", type=int, default=201, help="timed refusals (default 201)")
    parser.add_argument("--photos", type=Path, default=DEFAULT_PHOTOS, help="the shared photos folder")
    parser.add_argument("--no-photos", action="store_true", help="the synthetic image only")
    parser.add_argument("--quick", action="store_true", help="5 / 2 / 51 repeats")
    args = parser.parse_args(argv)
    if args.quick:
        args.repeats, args.grabcut_repeats, args.refusal_repeats = 5, 2, 51
    if min(args.repeats, args.grabcut_repeats, args.refusal_repeats) < 1:
        parser.error("repeats must be >= 1")

    print("# Vision bench\n")
    print(machine_line() + "\n")
    images = load_images(None if args.no_photos else args.photos)
    decoded = [time_image(name, data, args.repeats) for name, data in images]
    sizes = {r.name: r.size for r in decoded}
    pipelines = [time_pipeline(r, False, args.repeats) for r in decoded]
    pipelines += [time_pipeline(r, True, args.grabcut_repeats) for r in decoded]
    refusals = time_refusals(images[0][1], args.refusal_repeats)

    print_decoding(decoded)
    print_pipeline(pipelines, sizes, grabcut=False)
    print_summary(pipelines, sizes)
    print_pipeline(pipelines, sizes, grabcut=True)
    print_refusals(refusals)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
