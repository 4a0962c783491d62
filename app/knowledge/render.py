"""Photo-like images of a view, for end-to-end tests of the image path (decode, segment, outline).

The scene: a plain surface under a smooth light gradient, the object's silhouette on it in a flat
darker colour with an anti-aliased edge (8 x 8 supersampling), a mild optical blur, sensor noise and
8-bit quantisation, encoded as PNG. Pixel convention as in ``app.core.vision.silhouette``: u right,
v down, pixel centres at integers, and mm x = u s, y = -v s with s = ``mm_per_px``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.core.geometry import FloatArray, as_polygon, rotation
from app.errors import InvalidInputError

__all__ = ["DEFAULT_SPAN_PX", "RenderedView", "render_view"]

DEFAULT_SPAN_PX = 320  # the object's larger extent in the image when mm_per_px is not given
SUPERSAMPLE = 8
MARGIN_PX = 40
BLUR_SIGMA_PX = 0.8
NOISE_SIGMA = 2.0  # grey levels
LIGHT_GRADIENT = 0.15  # peak relative brightness deviation across the image
BACKGROUND_RGB = (205.0, 200.0, 190.0)
OBJECT_RGB = (70.0, 74.0, 86.0)


@dataclass(frozen=True)
class RenderedView:
    """``png`` the encoded image, ``rgb`` (H, W, 3) uint8 its pixels, ``polygon_px`` (N, 2) [u, v] the
    true outline drawn, ``mm_per_px`` the scale it was drawn at."""

    png: bytes = field(repr=False)
    rgb: NDArray[np.uint8] = field(repr=False)
    polygon_px: FloatArray = field(repr=False)
    mm_per_px: float


def _coverage(polygon_px: FloatArray, height: int, width: int) -> NDArray[np.float32]:
    """Fraction of each pixel inside the polygon, by s x s supersampling with cv2's fixed-point fill."""
    import cv2

    s = SUPERSAMPLE
    shift = 4
    fine = np.zeros((height * s, width * s), dtype=np.uint8)
    # sub-pixel k of pixel i has its centre at (i - 0.5) + (k + 0.5) / s: fine coordinate (p + 0.5) s - 0.5
    vertices = np.round(((polygon_px + 0.5) * s - 0.5) * (1 << shift)).astype(np.int32)
    cv2.fillPoly(fine, [vertices.reshape(-1, 1, 2)], 255, lineType=cv2.LINE_8, shift=shift)
    small = cv2.resize(fine.astype(np.float32) / 255.0, (width, height), interpolation=cv2.INTER_AREA)
    coverage: NDArray[np.float32] = small.astype(np.float32)
    return coverage


def render_view(
    polygon_mm: ArrayLike,
    *,
    mm_per_px: float | None = None,
    angle_rad: float = 0.0,
    seed: int = 0,
) -> RenderedView:
    """A photo-like PNG of a silhouette lying on a table, seen from above.

    Parameters
    ----------
    polygon_mm : (N, 2) array-like, mm
        The silhouette, in any frame (it is centred in the image).
    mm_per_px : float or None
        Image scale; None draws the larger extent over ``DEFAULT_SPAN_PX`` pixels (rounded to 3
        significant digits).
    angle_rad : float
        In-plane rotation of the object before drawing (counter-clockwise in mm, y up).
    seed : int
        Noise and light-gradient direction (same seed, same bytes).
    """
    import cv2

    poly = as_polygon(polygon_mm)
    poly = (poly - poly.mean(axis=0)) @ rotation(angle_rad).T
    extent = float(np.ptp(poly, axis=0).max())
    if mm_per_px is None:
        raw = extent / DEFAULT_SPAN_PX
        digits = 2 - math.floor(math.log10(raw))
        mm_per_px = round(raw, digits)
    if not (math.isfinite(mm_per_px) and mm_per_px > 0):
        raise InvalidInputError(f"mm_per_px must be a number > 0, got {mm_per_px!r}")
    px = np.stack([poly[:, 0] / mm_per_px, -poly[:, 1] / mm_per_px], axis=1)
    lo, hi = px.min(axis=0), px.max(axis=0)
    width = math.ceil(hi[0] - lo[0]) + 2 * MARGIN_PX
    height = math.ceil(hi[1] - lo[1]) + 2 * MARGIN_PX
    polygon_px = px - lo + MARGIN_PX

    rng = np.random.default_rng(seed)
    heading = float(rng.uniform(0.0, 2.0 * math.pi))
    u = np.linspace(-1.0, 1.0, width, dtype=np.float32)[None, :]
    v = np.linspace(-1.0, 1.0, height, dtype=np.float32)[:, None]
    light = 1.0 + LIGHT_GRADIENT * (math.cos(heading) * u + math.sin(heading) * v) / math.sqrt(2.0)
    cover = _coverage(polygon_px, height, width)[..., None]
    background = np.asarray(BACKGROUND_RGB, dtype=np.float32)
    body = np.asarray(OBJECT_RGB, dtype=np.float32)
    scene = (cover * body + (1.0 - cover) * background) * light[..., None]
    image = cv2.GaussianBlur(scene.astype(np.float32), (0, 0), BLUR_SIGMA_PX)
    image = image + NOISE_SIGMA * rng.standard_normal(image.shape, dtype=np.float32)
    rgb = np.clip(np.round(image), 0, 255).astype(np.uint8)
    ok, buffer = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:  # pragma: no cover - PNG encoding of a uint8 image does not fail
        raise RuntimeError("cv2 could not encode the PNG")
    rgb.flags.writeable = False
    return RenderedView(png=buffer.tobytes(), rgb=rgb, polygon_px=polygon_px, mm_per_px=float(mm_per_px))
