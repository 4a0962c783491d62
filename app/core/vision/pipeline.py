"""Image bytes to silhouette in one call: what the CLI and the service run."""

from __future__ import annotations

import time
from dataclasses import dataclass

from app.core.vision.decode import DEFAULT_MAX_BYTES, DEFAULT_MAX_PIXELS, DecodedImage, decode_image
from app.core.vision.segment import Polarity, Segmentation, segment
from app.core.vision.silhouette import Silhouette, silhouette
from app.errors import InvalidInputError

__all__ = ["ImageSilhouette", "image_silhouette"]


@dataclass(frozen=True)
class ImageSilhouette:
    image: DecodedImage
    segmentation: Segmentation
    silhouette: Silhouette
    timings_ms: dict[str, float]


def image_silhouette(
    data: bytes,
    mm_per_px: float = 1.0,
    *,
    roi: tuple[int, int, int, int] | None = None,
    mask_data: bytes | None = None,
    polarity: Polarity = Polarity.AUTO,
    grabcut: bool = False,
    max_bytes: int = DEFAULT_MAX_BYTES,
    max_pixels: int = DEFAULT_MAX_PIXELS,
) -> ImageSilhouette:
    """Decode, segment and outline. A supplied mask (any non-zero pixel is object) or the image's own
    alpha channel replaces the segmentation; the object checks still apply."""
    t0 = time.perf_counter()
    image = decode_image(data, max_bytes=max_bytes, max_pixels=max_pixels)
    mask = image.alpha_mask
    if mask_data is not None:
        supplied = decode_image(mask_data, max_bytes=max_bytes, max_pixels=max_pixels)
        if supplied.size != image.size:
            (mw, mh), (iw, ih) = supplied.size, image.size
            raise InvalidInputError(f"the mask is {mw} x {mh} px, the image {iw} x {ih} px: they must match")
        mask = supplied.rgb.max(axis=2) > 0
    t1 = time.perf_counter()
    seg = segment(image.rgb, roi=roi, mask=mask, polarity=polarity, grabcut=grabcut)
    t2 = time.perf_counter()
    sil = silhouette(seg, mm_per_px)
    t3 = time.perf_counter()
    timings = {
        "decode": 1e3 * (t1 - t0),
        "segment": 1e3 * (t2 - t1),
        "contour": 1e3 * (t3 - t2),
        "total": 1e3 * (t3 - t0),
    }
    return ImageSilhouette(image, seg, sil, timings)
