"""Synthetic camera images of one object on a plain surface, with the true mask: ``render(seed)``.

A case is fully determined by its seed (numpy's PCG64 via ``default_rng(seed)``), so a failing seed can
be re-rendered and looked at. The scene, in sRGB floats in [0, 1] (the space cv2's Lab expects):

1. Background: a base colour, a mild texture (low-pass filtered noise quantised to a few levels, a few
   grey levels strong) and, on about half of the cases, the object's cast shadow (the polygon offset by
   a few % of its size, blurred, darkening the surface by 15-35 %).
2. Object: a random star-shaped polygon (convex, with concavities, or elongated about 3:1) of diameter
   8-60 % of the smaller image side, inside the frame with a margin, in a colour at a CIE76 distance of
   15-80 from the base colour (darker or lighter; some grey-on-grey cases with luminance contrast only),
   sometimes with a slight texture of its own. Its edge is anti-aliased by 4 x 4 supersampling.
3. Illumination: a smooth multiplicative linear + quadratic field over the whole scene, peak deviation
   up to +-25 % brightness.
4. Camera: Gaussian optical blur (sigma 0.5-2 px), per-pixel Gaussian noise (sigma 1-5 grey levels),
   8-bit quantisation and, on about half of the cases, JPEG re-compression at quality 60-95.

Pixel convention as in ``app.core.vision.silhouette``: u right, v down, pixel centres at integers. The
ground-truth mask is the polygon rasterised exactly at the image's resolution (a pixel is True when
its centre is inside), before any blur; ``edge_limit_iou`` says how much of it a perfect edge finder
could recover from the blurred image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from app.core.vision.segment import Segmentation

__all__ = [
    "SIZES",
    "SynthCase",
    "SynthParams",
    "contrast_class",
    "edge_limit_iou",
    "mask_iou",
    "rasterise",
    "render",
    "shadow_coverage",
    "size_class",
]

SIZES = ((640, 480), (800, 600), (480, 360))  # (width, height) px
SUPERSAMPLE = 4  # per axis, for the anti-aliased edge in the image

FloatArray = NDArray[np.float64]
FloatImage = NDArray[np.float32]


@dataclass(frozen=True)
class SynthParams:
    """Everything a case was drawn with. Colours are CIELAB (L 0-100) of the unlit scene."""

    seed: int
    width: int
    height: int
    shape: str  # "convex", "lobed", "jagged" or "star", maybe prefixed "elongated "
    n_vertices: int
    elongation: float  # stretch x aspect before rotation (1 for an unstretched non-convex shape)
    diameter_px: float  # largest vertex-to-vertex distance
    size_fraction: float  # diameter_px / min(width, height)
    centre_px: tuple[float, float]
    background_lab: tuple[float, float, float]
    object_lab: tuple[float, float, float]
    delta_e: float  # CIE76 distance object - background
    polarity: str  # "dark" or "light": the sign of the luminance difference
    grey: bool  # both colours low-chroma: luminance contrast only
    illumination: float  # peak relative brightness deviation of the illumination field
    background_texture: float  # grey levels (std of the quantised texture)
    object_texture: float  # grey levels, 0 for a flat fill
    shadow: bool
    shadow_offset_px: tuple[float, float]
    shadow_darkening: float  # fraction of the surface's brightness removed at the shadow's core
    shadow_blur_px: float
    blur_sigma_px: float
    noise_sigma: float  # grey levels
    jpeg_quality: int | None

    def describe(self) -> str:
        """One line for assertion messages and bench listings."""
        shadow = (
            f"shadow {self.shadow_darkening:.0%} off {math.hypot(*self.shadow_offset_px):.0f}px"
            if self.shadow
            else "no shadow"
        )
        jpeg = f"jpeg q{self.jpeg_quality}" if self.jpeg_quality is not None else "png"
        return (
            f"seed {self.seed}: {self.width}x{self.height} {self.shape} n={self.n_vertices} "
            f"d={self.diameter_px:.0f}px ({self.size_fraction:.0%}) dE={self.delta_e:.0f} "
            f"{self.polarity}{' grey' if self.grey else ''} L {self.background_lab[0]:.0f}->"
            f"{self.object_lab[0]:.0f} illum {self.illumination:.0%} {shadow} "
            f"blur {self.blur_sigma_px:.1f} noise {self.noise_sigma:.1f} {jpeg}"
        )


@dataclass(frozen=True)
class SynthCase:
    """``rgb`` (H, W, 3) uint8 as a camera would deliver it, ``mask`` (H, W) bool ground truth,
    ``polygon_px`` (N, 2) float64 [u, v] the true outline (vertices in order), ``jpeg`` the
    encoded bytes when the case was JPEG-compressed (``rgb`` is then their decoding)."""

    rgb: NDArray[np.uint8] = field(repr=False)
    mask: NDArray[np.bool_] = field(repr=False)
    polygon_px: FloatArray = field(repr=False)
    params: SynthParams
    jpeg: bytes | None = field(default=None, repr=False)


def size_class(params: SynthParams) -> str:
    f = params.size_fraction
    return "small 8-20%" if f < 0.2 else "medium 20-40%" if f < 0.4 else "large 40-60%"


def contrast_class(params: SynthParams) -> str:
    e = params.delta_e
    return "low dE 15-30" if e < 30 else "mid dE 30-50" if e < 50 else "high dE 50-80"


def rasterise(polygon_px: FloatArray, height: int, width: int) -> NDArray[np.bool_]:
    """(H, W) bool: the pixels whose centre lies inside ``polygon_px`` (N, 2) [u, v] px (even-odd rule).

    Exact scanline filling: on each pixel row v the polygon's edge crossings x_0 <= x_1 <= ... pair up
    into spans, and the pixel centres u with x_2i <= u < x_2i+1 are inside. ``cv2.fillPoly`` is not used
    because it also sets every pixel its outline touches: its masks are about half a pixel too large all
    round (+1.5 % area on a 160 px polygon, as much as the 0.97 IoU bar allows in total).
    """
    poly = np.asarray(polygon_px, dtype=np.float64)
    mask = np.zeros((height, width), dtype=bool)
    v0 = max(0, math.ceil(float(poly[:, 1].min())))
    v1 = min(height - 1, math.floor(float(poly[:, 1].max())))
    if v1 < v0:
        return mask
    rows = np.arange(v0, v1 + 1, dtype=np.float64)[:, None]  # (R, 1)
    a, b = poly, np.roll(poly, -1, axis=0)
    # half-open rule: an edge crosses row v when exactly one end has y <= v (so vertices count once)
    crosses = (a[:, 1] <= rows) != (b[:, 1] <= rows)  # (R, N)
    dy = np.where(b[:, 1] == a[:, 1], 1.0, b[:, 1] - a[:, 1])
    x = a[:, 0] + (rows - a[:, 1]) * (b[:, 0] - a[:, 0]) / dy
    x = np.sort(np.where(crosses, x, np.inf), axis=1)
    starts, ends = x[:, 0::2], x[:, 1::2]
    n_pairs = min(starts.shape[1], ends.shape[1])
    starts, ends = starts[:, :n_pairs], ends[:, :n_pairs]
    valid = np.isfinite(starts) & np.isfinite(ends)
    first = np.clip(np.ceil(starts), 0, width).astype(np.intp)  # first centre u >= x_2i
    stop = np.clip(np.ceil(ends), 0, width).astype(np.intp)  # first centre u >= x_2i+1
    diff = np.zeros((len(rows), width + 1), dtype=np.int32)
    r_idx = np.broadcast_to(np.arange(len(rows))[:, None], first.shape)
    np.add.at(diff, (r_idx[valid], first[valid]), 1)
    np.add.at(diff, (r_idx[valid], stop[valid]), -1)
    mask[v0 : v1 + 1] = np.cumsum(diff[:, :width], axis=1) > 0
    return mask


def mask_iou(a: NDArray[np.bool_], b: NDArray[np.bool_]) -> float:
    """Intersection over union of two (H, W) bool masks (1 when both are empty)."""
    union = int(np.count_nonzero(a | b))
    return int(np.count_nonzero(a & b)) / union if union else 1.0


def edge_limit_iou(case: SynthCase) -> float:
    """The IoU of an ideal segmenter: the noise-free, evenly lit object coverage after the case's optical
    blur, cut at half contrast. Corners and details finer than the blur are lost even by it."""
    import cv2

    p = case.params
    blurred = cv2.GaussianBlur(_coverage(case.polygon_px, p.height, p.width), (0, 0), p.blur_sigma_px)
    return mask_iou(blurred > 0.5, case.mask)


def shadow_coverage(case: SynthCase) -> FloatImage:
    """(H, W) float32 in [0, 1]: the cast shadow's strength before the object covers it (0 without)."""
    p = case.params
    if not p.shadow:
        return np.zeros((p.height, p.width), dtype=np.float32)
    return _cast(case.polygon_px + np.asarray(p.shadow_offset_px), p.shadow_blur_px, p.height, p.width)


def _cast(polygon_px: FloatArray, blur_px: float, height: int, width: int) -> FloatImage:
    import cv2

    out: FloatImage = cv2.GaussianBlur(_coverage(polygon_px, height, width), (0, 0), blur_px)
    return out


def _coverage(polygon_px: FloatArray, height: int, width: int) -> FloatImage:
    """(H, W) float32 in [0, 1]: the fraction of each pixel's square inside, by s x s supersampling."""
    import cv2

    s = SUPERSAMPLE
    out = np.zeros((height, width), dtype=np.float32)
    u0 = max(0, math.floor(float(polygon_px[:, 0].min())) - 1)
    v0 = max(0, math.floor(float(polygon_px[:, 1].min())) - 1)
    u1 = min(width, math.ceil(float(polygon_px[:, 0].max())) + 2)
    v1 = min(height, math.ceil(float(polygon_px[:, 1].max())) + 2)
    if u1 <= u0 or v1 <= v0:
        return out
    # sub-pixel k of an s x s split has its centre at (k + 0.5) / s - 0.5 in image coordinates
    local = polygon_px - np.array([u0, v0], dtype=np.float64)
    fine = rasterise((local + 0.5) * s - 0.5, (v1 - v0) * s, (u1 - u0) * s)
    out[v0:v1, u0:u1] = cv2.resize(fine.astype(np.float32), (u1 - u0, v1 - v0), interpolation=cv2.INTER_AREA)
    return out


def _lab_to_rgb(lab: tuple[float, float, float]) -> FloatArray:
    import cv2

    pixel = np.asarray(lab, dtype=np.float32).reshape(1, 1, 3)
    rgb: FloatArray = cv2.cvtColor(pixel, cv2.COLOR_Lab2RGB).reshape(3).astype(np.float64)
    return rgb


def _rgb_to_lab(rgb: FloatArray) -> tuple[float, float, float]:
    import cv2

    pixel = np.asarray(rgb, dtype=np.float32).reshape(1, 1, 3)
    L, a, b = (float(c) for c in cv2.cvtColor(pixel, cv2.COLOR_RGB2Lab).reshape(3))
    return L, a, b


def _in_gamut(rgb: FloatArray, top: float) -> bool:
    return bool(np.all(rgb >= 0.01) and np.all(rgb <= top))


def _colours(
    rng: np.random.Generator, top: float
) -> tuple[tuple[float, float, float], tuple[float, float, float], float, str, bool]:
    """(background Lab, object Lab, CIE76 distance, polarity, grey), both colours within [0.01, top]
    in RGB so that brighter illumination does not clip them."""
    grey = bool(rng.random() < 0.25)
    for _ in range(1000):
        delta_e = float(rng.uniform(15.0, 80.0))
        polarity = "dark" if rng.random() < 0.5 else "light"
        sign = -1.0 if polarity == "dark" else 1.0
        chroma = 3.0 if grey else 30.0
        hue = rng.uniform(0, 2 * math.pi)
        radius = chroma * math.sqrt(rng.random())
        bg = (float(rng.uniform(20.0, 90.0)), radius * math.cos(hue), radius * math.sin(hue))
        if grey:
            # luminance contrast only; a and b jitter by at most a unit or two
            da, db = rng.uniform(-1.5, 1.5, size=2)
            dl = sign * math.sqrt(max(delta_e**2 - da * da - db * db, 0.0))
        else:
            # the luminance share of the contrast, from pure L to mostly chroma (up to 80 degrees off L)
            tilt = rng.uniform(0.0, math.radians(80.0))
            dl = sign * delta_e * math.cos(tilt)
            hue_d = rng.uniform(0, 2 * math.pi)
            da = delta_e * math.sin(tilt) * math.cos(hue_d)
            db = delta_e * math.sin(tilt) * math.sin(hue_d)
        obj = (bg[0] + dl, bg[1] + float(da), bg[2] + float(db))
        bg_rgb, obj_rgb = _lab_to_rgb(bg), _lab_to_rgb(obj)
        if not (_in_gamut(bg_rgb, top) and _in_gamut(obj_rgb, top)):
            continue
        # report the colours the uint8 image can show, after the round trip through RGB
        bg_lab, obj_lab = _rgb_to_lab(bg_rgb), _rgb_to_lab(obj_rgb)
        measured = math.dist(bg_lab, obj_lab)
        return bg_lab, obj_lab, measured, polarity, grey
    raise RuntimeError("no in-gamut colour pair in 1000 draws")  # pragma: no cover


def _star_polygon(rng: np.random.Generator) -> tuple[FloatArray, str, float]:
    """A star-shaped polygon (N, 2) around the origin (radius about 1), its kind and elongation.

    Kinds: "convex" (vertices on an ellipse of aspect 1-1.6), "lobed" (radius a random low-order
    Fourier series: smooth bays), "jagged" (an independent random radius per vertex) and "star" (long
    and short rays alternating). A fifth of them are then stretched 2.5-3.5 : 1 ("elongated ...").
    """
    n = int(rng.integers(5, 41))
    gaps = rng.uniform(0.4, 1.0, size=n)
    angles = rng.uniform(0, 2 * math.pi) + 2 * math.pi * np.cumsum(gaps) / gaps.sum()
    kind = str(rng.choice(["convex", "lobed", "jagged", "star"], p=[0.3, 0.3, 0.25, 0.15]))
    aspect = 1.0
    if kind == "convex":
        radii = np.ones(n)
        aspect = float(rng.uniform(1.0, 1.6))
    elif kind == "lobed":
        harmonics = np.arange(2, int(rng.integers(3, 7)))
        amplitude = rng.uniform(0.2, 1.0, size=len(harmonics)) / harmonics
        phase = rng.uniform(0, 2 * math.pi, size=len(harmonics))
        wave = (amplitude * np.cos(np.outer(angles, harmonics) + phase)).sum(axis=1)
        wave /= max(float(np.abs(wave).max()), 1e-9)
        radii = 1.0 + float(rng.uniform(0.2, 0.6)) * wave
    elif kind == "jagged":
        radii = 1.0 - float(rng.uniform(0.2, 0.6)) * rng.random(n)
    else:
        n = max(6, min(n, 24) & ~1)  # an even count: 3 to 12 rays
        angles = angles[0] + 2 * math.pi * (np.arange(n) + rng.uniform(-0.2, 0.2, size=n)) / n
        radii = np.ones(n)
        radii[1::2] = float(rng.uniform(0.35, 0.7))
    elongation = float(rng.uniform(2.5, 3.5)) if rng.random() < 0.2 else 1.0
    x = radii * np.cos(angles) * aspect * elongation
    y = radii * np.sin(angles)
    if elongation > 1.0:
        kind = "elongated " + kind
    # a linear map keeps a star-shaped polygon star-shaped, hence simple
    return np.stack([x, y], axis=1), kind, elongation * aspect


def _diameter(points: FloatArray) -> float:
    diff = points[:, None, :] - points[None, :, :]
    return float(np.sqrt((diff**2).sum(-1)).max())


def _rotate(points: FloatArray, angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    out: FloatArray = points @ np.array([[c, s], [-s, c]])
    return out


def _smooth_noise(rng: np.random.Generator, height: int, width: int, sigma_px: float) -> FloatImage:
    """Low-pass filtered white noise, zero mean and unit std."""
    import cv2

    noise = rng.standard_normal((height, width)).astype(np.float32)
    smooth: FloatImage = cv2.GaussianBlur(noise, (0, 0), sigma_px)
    smooth -= smooth.mean()
    smooth /= max(float(smooth.std()), 1e-6)
    return smooth


def _texture(rng: np.random.Generator, height: int, width: int, grey_levels: float) -> FloatImage:
    """A blotchy texture quantised to a few levels, ``grey_levels`` std, in [0, 1] units."""
    if grey_levels <= 0:
        return np.zeros((height, width), dtype=np.float32)
    smooth = _smooth_noise(rng, height, width, float(rng.uniform(2.0, 8.0)))
    levels = int(rng.integers(3, 6))
    quantised = np.round(np.clip(smooth, -2, 2) * (levels - 1) / 4) / ((levels - 1) / 4)
    std = max(float(quantised.std()), 1e-6)
    out: FloatImage = (quantised * (grey_levels / 255.0 / std)).astype(np.float32)
    return out


def _illumination(rng: np.random.Generator, height: int, width: int, peak: float) -> FloatImage:
    """1 + a linear + quadratic field over normalised (u, v) in [-1, 1], |deviation| <= ``peak``."""
    u = np.linspace(-1.0, 1.0, width)[None, :]
    v = np.linspace(-1.0, 1.0, height)[:, None]
    c = rng.standard_normal(5)
    if rng.random() < 0.5:
        c[2:] = 0.0  # linear only
    fieldv = c[0] * u + c[1] * v + c[2] * u * u + c[3] * u * v + c[4] * v * v
    fieldv -= 0.5 * (fieldv.max() + fieldv.min())
    scale = peak / max(float(np.abs(fieldv).max()), 1e-9)
    out: FloatImage = (1.0 + scale * fieldv).astype(np.float32)
    return out


def render(seed: int) -> SynthCase:
    """The synthetic case of ``seed`` (any int >= 0); the same seed gives the same bytes."""
    import cv2

    rng = np.random.default_rng(seed)
    width, height = SIZES[int(rng.integers(len(SIZES)))]
    side = min(width, height)

    illumination = float(rng.uniform(0.0, 0.25))
    bg_lab, obj_lab, delta_e, polarity, grey = _colours(rng, top=1.0 / (1.0 + illumination))

    unit, kind, elongation = _star_polygon(rng)
    unit = _rotate(unit, float(rng.uniform(0, 2 * math.pi)))
    size_fraction = float(rng.uniform(0.08, 0.60))
    diameter = size_fraction * side
    shape_px = unit * (diameter / _diameter(unit))

    shadow = bool(rng.random() < 0.5)
    shadow_offset = np.zeros(2)
    shadow_darkening = 0.0
    shadow_blur = 0.0
    if shadow:
        heading = rng.uniform(0, 2 * math.pi)
        offset = float(rng.uniform(0.02, 0.08)) * diameter
        shadow_offset = offset * np.array([math.cos(heading), math.sin(heading)])
        shadow_darkening = float(rng.uniform(0.15, 0.35))
        shadow_blur = max(0.8, float(rng.uniform(0.01, 0.04)) * diameter)

    # the object (and its shadow's core) inside the frame with a margin of 5 % of the smaller side
    margin = 0.05 * side + 3 * shadow_blur
    lo = np.minimum(shape_px.min(axis=0), shape_px.min(axis=0) + shadow_offset)
    hi = np.maximum(shape_px.max(axis=0), shape_px.max(axis=0) + shadow_offset)
    cu = float(rng.uniform(margin - lo[0], width - 1 - margin - hi[0]))
    cv = float(rng.uniform(margin - lo[1], height - 1 - margin - hi[1]))
    polygon = shape_px + np.array([cu, cv])

    bg_texture = float(rng.uniform(1.0, 5.0))
    obj_texture = float(rng.uniform(1.0, 4.0)) if rng.random() < 0.4 else 0.0
    blur_sigma = float(rng.uniform(0.5, 2.0))
    noise_sigma = float(rng.uniform(1.0, 5.0))
    jpeg_quality = int(rng.integers(60, 96)) if rng.random() < 0.5 else None

    # scene albedo, sRGB in [0, 1]
    bg_rgb = _lab_to_rgb(bg_lab).astype(np.float32)
    obj_rgb = _lab_to_rgb(obj_lab).astype(np.float32)
    cover = _coverage(polygon, height, width)[..., None]
    surface = bg_rgb + _texture(rng, height, width, bg_texture)[..., None]
    if shadow:
        cast = _cast(polygon + shadow_offset, shadow_blur, height, width)
        surface = surface * (1.0 - shadow_darkening * cast)[..., None]
    body = obj_rgb + _texture(rng, height, width, obj_texture)[..., None]
    light = _illumination(rng, height, width, illumination)[..., None]
    scene = (cover * body + (1.0 - cover) * surface) * light

    # camera: optics, sensor noise, 8 bits, maybe JPEG
    image = cv2.GaussianBlur(scene.astype(np.float32), (0, 0), blur_sigma)
    image = image * 255.0 + noise_sigma * rng.standard_normal(image.shape, dtype=np.float32)
    rgb = np.clip(np.round(image), 0, 255).astype(np.uint8)
    jpeg: bytes | None = None
    if jpeg_quality is not None:
        ok, buffer = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        decoded = cv2.imdecode(buffer, cv2.IMREAD_COLOR) if ok else None
        if decoded is None:
            raise RuntimeError(f"cv2 could not round-trip seed {seed} through JPEG")  # pragma: no cover
        jpeg = buffer.tobytes()
        rgb = np.ascontiguousarray(decoded[:, :, ::-1])

    params = SynthParams(
        seed=seed,
        width=width,
        height=height,
        shape=kind,
        n_vertices=len(polygon),
        elongation=elongation,
        diameter_px=diameter,
        size_fraction=size_fraction,
        centre_px=(cu, cv),
        background_lab=bg_lab,
        object_lab=obj_lab,
        delta_e=delta_e,
        polarity=polarity,
        grey=grey,
        illumination=illumination,
        background_texture=bg_texture,
        object_texture=obj_texture,
        shadow=shadow,
        shadow_offset_px=(float(shadow_offset[0]), float(shadow_offset[1])),
        shadow_darkening=shadow_darkening,
        shadow_blur_px=shadow_blur,
        blur_sigma_px=blur_sigma,
        noise_sigma=noise_sigma,
        jpeg_quality=jpeg_quality,
    )
    rgb.flags.writeable = False
    mask = rasterise(polygon, height, width)
    mask.flags.writeable = False
    polygon.flags.writeable = False
    return SynthCase(rgb=rgb, mask=mask, polygon_px=polygon, params=params, jpeg=jpeg)


@dataclass(frozen=True)
class Evaluation:
    """What segment + silhouette made of a case: mask and outline IoU with the truth, or the error."""

    segmentation: Segmentation | None
    iou: float
    silhouette_iou: float
    error: str


def evaluate(case: SynthCase) -> Evaluation:
    """Segment a case and score it; expected outcomes (CagenetError) are recorded, anything else raises."""
    from app.core.vision import segment, silhouette
    from app.errors import CagenetError

    seg = None
    iou = sil_iou = 0.0
    step = "segment"
    try:
        seg = segment(case.rgb)
        iou = mask_iou(seg.mask, case.mask)
        step = "silhouette"
        sil = silhouette(seg)
        h, w = case.mask.shape
        sil_iou = mask_iou(rasterise(sil.contour_px, h, w), case.mask)
    except CagenetError as exc:
        return Evaluation(seg, iou, sil_iou, f"{step}: {type(exc).__name__}: {exc}")
    return Evaluation(seg, iou, sil_iou, "")
