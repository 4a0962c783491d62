"""`cagenet segment`: the object's silhouette in an image, in mm and px."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from app.cli.common import add_image_options, image_silhouette, read_bytes, writable_target


def register(sub: Any) -> None:
    seg = sub.add_parser("segment", help="the object's silhouette in an image (polygon in mm and px)")
    seg.add_argument("image", help="PNG, JPEG, BMP, TIFF or GIF")
    add_image_options(seg)
    seg.add_argument("--json", action="store_true", help="print the silhouette document as one JSON object")
    seg.add_argument("--plot", metavar="OUT.png", help="write the image with the outline drawn on it")
    seg.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from app.core.vision.decode import DEFAULT_MAX_BYTES
    from app.report import silhouette_document

    data = read_bytes(args.image, DEFAULT_MAX_BYTES)
    plot_target = writable_target(args.plot) if args.plot else None
    found = image_silhouette(args, data)
    doc = silhouette_document(found)
    if plot_target is not None:
        from app.plotting import render_overlay_png, write_atomic

        sil = found.silhouette
        write_atomic(plot_target, render_overlay_png(found.image.rgb, sil.contour_px, sil.bbox_px))
    if args.json:
        json.dump(doc, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    sil = found.silhouette
    x, y, w, h = sil.bbox_px
    print(
        f"{found.segmentation.method}: {len(sil.polygon_mm)} vertices, "
        f"image {sil.image_size[0]} x {sil.image_size[1]} px"
    )
    print(f"area {sil.area_px:.1f} px = {sil.area_mm2:.2f} mm^2 ({sil.area_fraction:.2%} of the image)")
    print(
        f"centroid ({sil.centroid_px[0]:.2f}, {sil.centroid_px[1]:.2f}) px, "
        f"alpha {math.degrees(sil.alpha_rad):.2f} deg"
    )
    print(f"bounding box x {x}, y {y}, w {w}, h {h} px")
    print("time " + ", ".join(f"{k} {v:.1f} ms" for k, v in found.timings_ms.items()))
    if plot_target is not None:
        print(f"overlay written to {plot_target}")
    return 0
