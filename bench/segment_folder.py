"""Segment every image of a folder and write an overlay montage: `python bench/segment_folder.py DIR OUT.png`.

Each tile shows the photo with the outline found (green) and its bounding box, or the error that came
back (red text). Look at the montage: it is how the real-photo results are judged by eye.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.core.vision import Polarity, decode_image, segment, silhouette  # noqa: E402
from app.errors import CagenetError  # noqa: E402

SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
TILE = (320, 240)


def tile_for(path: Path, grabcut: bool) -> tuple[np.ndarray, str]:
    import cv2

    data = path.read_bytes()
    try:
        image = decode_image(data)
    except CagenetError as exc:
        blank = np.zeros((TILE[1], TILE[0], 3), np.uint8)
        return blank, f"{type(exc).__name__}: {exc}"
    bgr = np.ascontiguousarray(image.rgb[:, :, ::-1])
    started = time.perf_counter()
    try:
        seg = segment(image.rgb, polarity=Polarity.AUTO, grabcut=grabcut)
        sil = silhouette(seg)
        elapsed = 1e3 * (time.perf_counter() - started)
        status = f"ok {seg.method}, {sil.area_fraction:.1%} of frame, {elapsed:.0f} ms"
        cv2.polylines(bgr, [np.round(sil.contour_px).astype(np.int32)], True, (0, 255, 0), 2)
        x, y, w, h = seg.bbox_px
        cv2.rectangle(bgr, (x, y), (x + w, y + h), (255, 200, 0), 1)
    except CagenetError as exc:
        status = f"{type(exc).__name__}: {exc}"
    scale = min(TILE[0] / bgr.shape[1], TILE[1] / bgr.shape[0])
    fitted = (int(bgr.shape[1] * scale), int(bgr.shape[0] * scale))
    small = cv2.resize(bgr, fitted, interpolation=cv2.INTER_AREA)
    canvas = np.zeros((TILE[1], TILE[0], 3), np.uint8)
    canvas[: small.shape[0], : small.shape[1]] = small
    return canvas, status


def main(argv: list[str] | None = None) -> int:
    import cv2

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("folder", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--grabcut", action="store_true")
    parser.add_argument("--columns", type=int, default=5)
    args = parser.parse_args(argv)
    paths = sorted(p for p in args.folder.rglob("*") if p.suffix.lower() in SUFFIXES)
    if not paths:
        print(f"no images under {args.folder}", file=sys.stderr)
        return 2
    tiles = []
    for path in paths:
        tile, status = tile_for(path, args.grabcut)
        ok = status.startswith("ok")
        colour = (0, 255, 0) if ok else (0, 0, 255)
        cv2.putText(tile, path.name[:34], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 255, 255), 1)
        for k, start in enumerate(range(0, min(len(status), 150), 50)):
            at = (4, TILE[1] - 34 + 13 * k)
            cv2.putText(tile, status[start : start + 50], at, cv2.FONT_HERSHEY_SIMPLEX, 0.36, colour, 1)
        tiles.append(tile)
        print(f"{path.relative_to(args.folder)}: {status}")
    while len(tiles) % args.columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + args.columns]) for i in range(0, len(tiles), args.columns)]
    cv2.imwrite(str(args.out), np.vstack(rows))
    print(f"montage written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
