"""What every `cagenet` subcommand shares: one-line errors, argument types, reading inputs."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from app.errors import InvalidInputError

EXIT_USAGE = 2


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # one line, like every other input error
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


IMAGE_MAGIC = (b"\x89PNG", b"\xff\xd8\xff", b"BM", b"II*\x00", b"MM\x00*", b"GIF87a", b"GIF89a")


def read_bytes(path: str, limit: int) -> bytes:
    """At most ``limit + 1`` bytes: enough to tell that a file is over the limit without reading it all."""
    try:
        with Path(path).open("rb") as f:
            return f.read(limit + 1)
    except OSError as exc:
        raise InvalidInputError(f"cannot read {path}: {exc.strerror or exc}") from None


def shape_points(data: bytes, path: str) -> Any:
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        detail = f"{exc.msg} at line {exc.lineno}" if isinstance(exc, json.JSONDecodeError) else "not UTF-8"
        raise InvalidInputError(
            f"{path} is not JSON ({detail}) and not a PNG/JPEG/BMP/TIFF/GIF image"
        ) from None
    if not isinstance(doc, dict) or "points" not in doc:
        raise InvalidInputError(f'{path} must be a JSON object {{"points": [[x_mm, y_mm], ...]}}')
    return doc["points"]


def image_silhouette(args: argparse.Namespace, data: bytes) -> Any:
    from app.core.vision import Polarity
    from app.core.vision.decode import DEFAULT_MAX_BYTES
    from app.core.vision.pipeline import image_silhouette

    mask = read_bytes(args.mask, DEFAULT_MAX_BYTES) if args.mask else None
    return image_silhouette(
        data,
        args.mm_per_px,
        roi=tuple(args.roi) if args.roi else None,
        mask_data=mask,
        polarity=Polarity(args.polarity),
        grabcut=args.grabcut,
    )


def int_at_least(minimum: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}, got {v}")
        return v

    return parse


positive_int = int_at_least(1)
non_negative_int = int_at_least(0)


def non_negative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return v


def positive(text: str) -> float:
    v = non_negative(text)
    if v == 0:
        raise argparse.ArgumentTypeError("expected a number > 0")
    return v


def writable_target(path: str) -> Path:
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise InvalidInputError(f"cannot write {path}: folder {parent} does not exist")
    return target


def add_image_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mm-per-px", type=positive, default=1.0, metavar="S", help="image scale (default 1)")
    p.add_argument(
        "--roi",
        type=non_negative_int,
        nargs=4,
        metavar=("X", "Y", "W", "H"),
        help="look for the object only inside this rectangle (px)",
    )
    p.add_argument("--mask", metavar="MASK.png", help="a binary mask of the object: skips segmentation")
    p.add_argument(
        "--polarity",
        choices=["auto", "dark", "light"],
        default="auto",
        help="the object is darker or lighter than the background, when known",
    )
    p.add_argument("--grabcut", action="store_true", help="refine the mask with GrabCut (slower)")


def is_binary(rgb: Any) -> bool:
    """An image of at most two grey levels: a silhouette drawn or exported, not a photo."""
    import numpy as np

    grey = rgb[..., 0]
    if not (np.array_equal(grey, rgb[..., 1]) and np.array_equal(grey, rgb[..., 2])):
        return False
    return int(np.count_nonzero(np.bincount(grey.ravel(), minlength=256))) <= 2


def load_outline(path: str, args: argparse.Namespace | None = None) -> Any:
    """The outline (K, 2) of the shape in ``path``: a SHAPE.json polygon (mm), a binary silhouette image
    (the object is the colour that does not own the border; px), or a photo, segmented (px).

    Shape context is scale-free, so outlines in mm and in px compare as they are.
    """
    import numpy as np

    from app.core.vision.decode import DEFAULT_MAX_BYTES, decode_image
    from app.core.vision.silhouette import mask_outline

    data = read_bytes(path, DEFAULT_MAX_BYTES)
    if not data.startswith(IMAGE_MAGIC):
        return np.asarray(shape_points(data, path), dtype=np.float64)
    image = decode_image(data)
    if image.alpha_mask is not None:
        return mask_outline(image.alpha_mask)
    if is_binary(image.rgb):
        grey = image.rgb[..., 0]
        light = grey > 127
        border = np.concatenate([light[0], light[-1], light[:, 0], light[:, -1]])
        return mask_outline(~light if border.mean() > 0.5 else light)
    if args is None:
        from app.core.vision.pipeline import image_silhouette as run_pipeline

        return run_pipeline(data).silhouette.contour_px
    return image_silhouette(args, data).silhouette.contour_px
