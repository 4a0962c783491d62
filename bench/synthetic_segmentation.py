"""Segmentation accuracy on synthetic camera images with known masks (tests/core/vision/synth.py).

For seeds 0 .. N-1: render the case, ``segment`` it, and compare with the true mask (IoU); the outline
from ``silhouette`` is rasterised back and compared too. "edge limit" is the IoU an ideal segmenter
would reach (the noise-free blurred coverage cut at half contrast, ``synth.edge_limit_iou``): below
it a case is lost to the optics, not to the segmenter.

Prints markdown tables of IoU statistics per size class, contrast class, shadow, JPEG, shape and grey,
then the worst seeds with their parameters. ``--montage OUT.png`` writes the worst 12 as overlays
(truth outline blue, found outline green), cropped around the object.

Run from the repository root: ``python bench/synthetic_segmentation.py [--seeds N] [--montage OUT.png]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
# the generator lives in the tests package, which is not installed: reach it from the checkout
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from app.core.vision import Segmentation  # noqa: E402
from tests.core.vision import synth  # noqa: E402

BAR = 0.97
TILE = (400, 300)  # (width, height) px of a montage tile


@dataclass(frozen=True)
class Outcome:
    """One seed's scores (no images: 300 of them would take a gigabyte)."""

    params: synth.SynthParams
    iou: float  # segmentation mask vs truth; 0 when segment raised
    silhouette_iou: float  # silhouette polygon rasterised vs truth; 0 when either step raised
    edge_limit: float
    error: str  # "" or "step: ExceptionName: message"
    raised: bool  # segment itself raised
    mode: str  # failure_mode() when iou < BAR, else ""
    offset_px: float  # (found area - true area) / true perimeter: the mean outward shift of the edge
    error_px: float  # (false positives + false negatives) / true perimeter: the mean |edge error|
    ms: float  # segment + silhouette


THIN_PX = 4  # parts of the truth an opening of this radius removes are "thin" (under ~8 px across)


def failure_mode(case: synth.SynthCase, found: NDArray[np.bool_] | None, error: str) -> str:
    """What went wrong, judged against the truth (heuristic, first match wins):

    "raised X" (segment raised X); "shadow merged" (false positives covering >= 2 % of the object's area,
    mostly where its shadow lies); "partly missed" (>= 2 % of the area missed deeper than 2.5 px inside
    the true outline); "tips lost" (the misses lie mostly in parts under ~8 px across); then errors in a
    band along the outline: "ragged edge" (both ways, neither side twice the other), else "edge outside"
    or "edge inside".
    """
    import cv2

    if found is None:
        return "raised " + error.split(":")[1].strip()
    truth = case.mask
    area = int(truth.sum())
    extra, missed = found & ~truth, truth & ~found
    in_shadow = extra & (synth.shadow_coverage(case) > 0.3)
    if extra.sum() >= 0.02 * area and in_shadow.sum() >= 0.5 * extra.sum():
        return "shadow merged"
    depth = cv2.distanceTransform(np.pad(truth, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    if (missed & (depth > 2.5)).sum() >= 0.02 * area:
        return "partly missed"
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * THIN_PX + 1, 2 * THIN_PX + 1))
    thin = truth & ~(cv2.morphologyEx(truth.astype(np.uint8), cv2.MORPH_OPEN, disk) > 0)
    if missed.sum() > extra.sum() and (missed & thin).sum() >= 0.5 * missed.sum():
        return "tips lost"
    if min(extra.sum(), missed.sum()) >= 0.5 * max(extra.sum(), missed.sum()):
        return "ragged edge"
    return "edge outside" if extra.sum() > missed.sum() else "edge inside"


def run(case: synth.SynthCase) -> tuple[Outcome, Segmentation | None]:
    p = case.params
    started = time.perf_counter()
    e = synth.evaluate(case)
    seg, iou, sil_iou, error = e.segmentation, e.iou, e.silhouette_iou, e.error
    ms = 1e3 * (time.perf_counter() - started)
    found = seg.mask if seg is not None else None
    mode = failure_mode(case, found, error) if iou < BAR else ""
    perimeter = float(np.linalg.norm(case.polygon_px - np.roll(case.polygon_px, -1, axis=0), axis=1).sum())
    offset = error_px = float("nan")
    if found is not None:
        offset = (int(found.sum()) - int(case.mask.sum())) / perimeter
        error_px = int((found ^ case.mask).sum()) / perimeter
    limit = synth.edge_limit_iou(case)
    return Outcome(p, iou, sil_iou, limit, error, seg is None, mode, offset, error_px, ms), seg


GROUPS: dict[str, Callable[[synth.SynthParams], str]] = {
    "size": synth.size_class,
    "contrast": synth.contrast_class,
    "shadow": lambda p: "shadow" if p.shadow else "no shadow",
    "JPEG": lambda p: "JPEG" if p.jpeg_quality is not None else "lossless",
    "shape": lambda p: p.shape.replace("elongated ", "") + (" (elongated)" if "elongated" in p.shape else ""),
    "colour": lambda p: "grey on grey" if p.grey else "chromatic",
}


def _row(label: str, group: list[Outcome]) -> str:
    ious = np.array([o.iou for o in group])
    sil = np.array([o.silhouette_iou for o in group])
    limit = np.array([o.edge_limit for o in group])
    raised = sum(o.raised for o in group)
    return (
        f"| {label} | {len(group)} | {raised} | {ious.min():.3f} | {np.percentile(ious, 1):.3f} | "
        f"{np.median(ious):.4f} | {np.mean(ious >= BAR):.1%} | {np.mean(sil >= BAR):.1%} | "
        f"{np.mean(limit >= BAR):.1%} |"
    )


def table(outcomes: list[Outcome]) -> str:
    header = (
        f"| group | n | raised | min IoU | p1 | median | IoU >= {BAR} | silhouette >= {BAR} | "
        f"edge limit >= {BAR} |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|"
    )
    lines = [header, _row("**all**", outcomes)]
    for name, key in GROUPS.items():
        lines.extend(
            _row(f"{name}: {label}", [o for o in outcomes if key(o.params) == label])
            for label in sorted({key(o.params) for o in outcomes})
        )
    return "\n".join(lines)


def modes(outcomes: list[Outcome]) -> str:
    """The failures (IoU < BAR) by failure_mode, with how many an ideal segmenter would also fail."""
    failed = [o for o in outcomes if o.iou < BAR]
    lines = [
        f"### Failures (IoU < {BAR}) by mode\n",
        "| mode | cases | under edge limit too | dark objects | with shadow | median shift px "
        "| median abs error px | seeds |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for mode in sorted({o.mode for o in failed}, key=lambda m: -sum(o.mode == m for o in failed)):
        group = [o for o in failed if o.mode == mode]
        shifts = [o.offset_px for o in group if np.isfinite(o.offset_px)]
        errors = [o.error_px for o in group if np.isfinite(o.error_px)]
        shift = f"{np.median(shifts):+.2f} | {np.median(errors):.2f}" if shifts else "- | -"
        seeds = ", ".join(str(o.params.seed) for o in group[:15]) + (" ..." if len(group) > 15 else "")
        lines.append(
            f"| {mode} | {len(group)} | {sum(o.edge_limit < BAR for o in group)} | "
            f"{sum(o.params.polarity == 'dark' for o in group)} | {sum(o.params.shadow for o in group)} | "
            f"{shift} | {seeds} |"
        )
    return "\n".join(lines) + "\n"


def worst(outcomes: list[Outcome], count: int) -> list[Outcome]:
    return sorted(outcomes, key=lambda o: (o.iou, o.silhouette_iou))[:count]


def _outline(contour_px: NDArray[np.float64], origin: tuple[int, int], scale: float) -> NDArray[np.int32]:
    """[u, v] px -> tile pixels (4 fractional bits for cv2's shift argument)."""
    tile = (contour_px - np.asarray(origin, dtype=np.float64) + 0.5) * scale - 0.5
    return np.round(tile * 16).astype(np.int32).reshape(-1, 1, 2)


def overlay(seed: int) -> NDArray[np.uint8]:
    """A tile: the object's neighbourhood, truth outline blue, found outline green, label text."""
    import cv2

    case = synth.render(seed)
    outcome, seg = run(case)
    p = case.params
    found = seg.mask if seg is not None else np.zeros_like(case.mask)
    both = case.mask | found
    rows, cols = np.flatnonzero(both.any(axis=1)), np.flatnonzero(both.any(axis=0))
    pad = max(6, int(0.15 * max(rows[-1] - rows[0], cols[-1] - cols[0])))
    v0, v1 = max(0, rows[0] - pad), min(p.height, rows[-1] + pad + 1)
    u0, u1 = max(0, cols[0] - pad), min(p.width, cols[-1] + pad + 1)
    scale = min(TILE[0] / (u1 - u0), (TILE[1] - 40) / (v1 - v0))
    crop = np.ascontiguousarray(case.rgb[v0:v1, u0:u1, ::-1])
    size = (max(1, round((u1 - u0) * scale)), max(1, round((v1 - v0) * scale)))
    big = cv2.resize(crop, size, interpolation=cv2.INTER_NEAREST if scale > 3 else cv2.INTER_LINEAR)
    tile = np.zeros((TILE[1], TILE[0], 3), dtype=np.uint8)
    tile[: big.shape[0], : big.shape[1]] = big
    view = tile[: TILE[1] - 40]
    cv2.polylines(view, [_outline(case.polygon_px, (u0, v0), scale)], True, (255, 0, 0), 1, cv2.LINE_AA, 4)
    contours, _ = cv2.findContours(found.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    for contour in contours:
        pts = contour.reshape(-1, 2).astype(np.float64)
        cv2.polylines(view, [_outline(pts, (u0, v0), scale)], True, (0, 255, 0), 1, cv2.LINE_AA, 4)
    lines = [
        f"seed {p.seed} IoU {outcome.iou:.3f} limit {outcome.edge_limit:.3f} x{scale:.1f}",
        f"{p.shape} {p.size_fraction:.0%} dE {p.delta_e:.0f} {p.polarity}{' grey' if p.grey else ''}"
        + (f" shadow {p.shadow_darkening:.0%}" if p.shadow else "")
        + (f" q{p.jpeg_quality}" if p.jpeg_quality else ""),
        outcome.error[:60],
    ]
    for k, text in enumerate(line for line in lines if line):
        colour = (0, 0, 255) if k == 2 else (0, 255, 255)
        cv2.putText(tile, text, (4, TILE[1] - 28 + 12 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.36, colour, 1)
    return tile


def montage(outcomes: list[Outcome], path: Path, columns: int = 4) -> None:
    import cv2

    tiles = [overlay(o.params.seed) for o in outcomes]
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + columns]) for i in range(0, len(tiles), columns)]
    cv2.imwrite(str(path), np.vstack(rows))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=300, help="how many seeds, from 0 (default 300)")
    parser.add_argument("--montage", type=Path, help="write the worst 12 cases as overlays to this PNG")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")

    started = time.perf_counter()
    outcomes = [run(synth.render(seed))[0] for seed in range(args.seeds)]
    elapsed = time.perf_counter() - started
    seg_ms = np.array([o.ms for o in outcomes])
    print(f"## Synthetic segmentation, seeds 0-{args.seeds - 1}\n")
    print(table(outcomes))
    print(
        f'\n"raised": segment raised; those count as IoU 0. Segment + silhouette median '
        f"{np.median(seg_ms):.0f} ms, max {seg_ms.max():.0f} ms; {elapsed:.1f} s in all with rendering.\n"
    )
    print(modes(outcomes))
    print("### Worst 10\n")
    print(
        "| seed | IoU | silhouette | edge limit | mode | shift px | abs error px | parameters | error |\n"
        "|---:|---:|---:|---:|---|---:|---:|---|---|"
    )
    for o in worst(outcomes, 10):
        error = o.error.replace("|", "/")[:120]
        print(
            f"| {o.params.seed} | {o.iou:.3f} | {o.silhouette_iou:.3f} | {o.edge_limit:.3f} | {o.mode} | "
            f"{o.offset_px:+.2f} | {o.error_px:.2f} | {o.params.describe()} | {error} |"
        )
    if args.montage is not None:
        montage(worst(outcomes, 12), args.montage)
        print(f"\nmontage of the worst 12 written to {args.montage}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
