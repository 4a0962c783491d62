"""The table plane seen by the camera: a homography from image pixels to table millimetres.

Frames. Image pixels: u right, v down, pixel centres at integer coordinates (the silhouette's contour
uses the same convention). Table frame: x and y in mm on the table, z up out of the table towards the
camera, right-handed; seen from above, y is 90 degrees counter-clockwise from x. The gripper frame at
theta = 0 has the table's axes once a calibration is used (SPEC §1 with "image axes" replaced by
"table axes").

The homography is fitted table -> pixel (the detection noise lives in pixels): normalised DLT, then
Levenberg-Marquardt on the reprojection error (:func:`fit_homography`), after checks that refuse
point sets that cannot pin it down: fewer than four pairs, coincident points, (nearly) collinear
points, a near-degenerate DLT system, a mirrored table frame, points on both sides of the horizon.
Residuals are reported in px (image) and mm (table); a fit whose RMS reprojection error exceeds the
threshold, or one pair's error three times the threshold (an outlier), is refused with the numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.core.geometry import FloatArray
from app.errors import (
    CalibrationAccuracyError,
    CollinearPointsError,
    IllConditionedCalibrationError,
    InvalidInputError,
)

__all__ = [
    "DEFAULT_MAX_RMS_PX",
    "MIN_DLT_CONDITION",
    "MIN_SPREAD_RATIO",
    "Residuals",
    "TableCalibration",
    "apply_homography",
    "fit_homography",
    "fit_table",
]

#: Refuse a fit whose RMS reprojection error (px) is above this (sub-pixel detection gives ~0.1-0.3).
DEFAULT_MAX_RMS_PX = 1.0
#: Points whose spread across their best line is under this fraction of the spread along it are
#: collinear (a 200 mm row of points off the line by less than 2 mm).
MIN_SPREAD_RATIO = 0.01
#: Second-smallest over largest singular value of the normalised DLT system: below this the homography
#: has a second solution within the noise (e.g. three of four points on one line).
MIN_DLT_CONDITION = 1e-4
MAX_COORDINATE = 1e7
#: One pair's reprojection error above this many times the RMS threshold is an outlier: refused.
OUTLIER_FACTOR = 3.0


def apply_homography(H: FloatArray, points: FloatArray) -> FloatArray:
    """(N, 2) points mapped through the 3 x 3 homography ``H`` (homogeneous divide included)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    w = H[2, 0] * pts[:, 0] + H[2, 1] * pts[:, 1] + H[2, 2]
    x = (H[0, 0] * pts[:, 0] + H[0, 1] * pts[:, 1] + H[0, 2]) / w
    y = (H[1, 0] * pts[:, 0] + H[1, 1] * pts[:, 1] + H[1, 2]) / w
    out: FloatArray = np.stack([x, y], axis=1)
    return out


def _w(H: FloatArray, points: FloatArray) -> FloatArray:
    w: FloatArray = H[2, 0] * points[:, 0] + H[2, 1] * points[:, 1] + H[2, 2]
    return w


@dataclass(frozen=True)
class Residuals:
    """Distances between the measured points and the fitted model, in image px and table mm."""

    rms_px: float
    max_px: float
    rms_mm: float
    max_mm: float
    per_point_px: FloatArray = field(repr=False)

    def document(self) -> dict[str, float]:
        return {
            "rms_px": round(self.rms_px, 6),
            "max_px": round(self.max_px, 6),
            "rms_mm": round(self.rms_mm, 6),
            "max_mm": round(self.max_mm, 6),
        }


@dataclass(frozen=True)
class TableCalibration:
    """Image px -> table mm. ``H`` maps homogeneous [u, v, 1] to table [x, y, 1] (up to scale).

    ``image_size`` (w, h) px: the resolution the calibration holds for (None when unknown, e.g. point
    pairs given without it). ``pixels`` / ``table_mm``: the correspondences it was fitted to.
    ``condition``: the DLT conditioning number (see ``MIN_DLT_CONDITION``); ``spread_ratio``: the
    smaller of the image and table point clouds' across/along spread (see ``MIN_SPREAD_RATIO``).
    """

    H: FloatArray = field(repr=False)
    image_size: tuple[int, int] | None
    source: str
    pixels: FloatArray = field(repr=False)
    table_mm: FloatArray = field(repr=False)
    residuals: Residuals
    condition: float
    spread_ratio: float
    markers: dict[str, Any] | None = None

    @property
    def table_to_pixel_h(self) -> FloatArray:
        """Table mm -> image px."""
        inv = np.asarray(np.linalg.inv(self.H), dtype=np.float64)
        out: FloatArray = inv / inv[2, 2]
        return out

    def to_table(self, pixels: FloatArray) -> FloatArray:
        """(N, 2) [u, v] px -> (N, 2) [x, y] table mm."""
        return apply_homography(self.H, pixels)

    def to_pixel(self, table_mm: FloatArray) -> FloatArray:
        """(N, 2) [x, y] table mm -> (N, 2) [u, v] px."""
        return apply_homography(self.table_to_pixel_h, table_mm)

    def mm_per_px_at(self, pixel: tuple[float, float]) -> float:
        """The local scale (geometric mean of the two directions) at an image point, mm per px."""
        return math.sqrt(abs(_jacobian_det(self.H, np.array([pixel], dtype=np.float64))[0]))

    def rectify(self, contour_px: FloatArray, image_size: tuple[int, int] | None = None) -> FloatArray:
        """A contour (K, 2) [u, v] px (sub-pixel) mapped vertex by vertex onto the table, mm.

        A homography maps straight lines to straight lines, so a polygon's edges stay its edges. The
        image itself is never warped.

        Raises
        ------
        InvalidInputError
            ``image_size`` differs from the calibration's (the camera's resolution changed, so the
            homography no longer holds), or the contour reaches the horizon of the table plane.
        """
        if image_size is not None and self.image_size is not None and tuple(image_size) != self.image_size:
            (w, h), (cw, ch) = image_size, self.image_size
            raise InvalidInputError(
                f"the image is {w} x {h} px but the calibration was made at {cw} x {ch} px: "
                "calibrate again at this resolution"
            )
        pts = np.asarray(contour_px, dtype=np.float64).reshape(-1, 2)
        w_ref = float(np.median(_w(self.H, self.pixels)))
        if not np.all(np.sign(_w(self.H, pts)) == np.sign(w_ref)):
            raise InvalidInputError(
                "the contour crosses the horizon of the table plane: it is not on the table"
            )
        return self.to_table(pts)

    def document(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "homography_px_to_table": [[float(v) for v in row] for row in self.H],
            "image_size": None if self.image_size is None else list(self.image_size),
            "points": len(self.pixels),
            "reprojection": self.residuals.document(),
            "conditioning": {"dlt": _sig(self.condition), "spread_ratio": _sig(self.spread_ratio)},
            "pairs": [
                {"px": [float(u), float(v)], "table_mm": [float(x), float(y)]}
                for (u, v), (x, y) in zip(self.pixels, self.table_mm, strict=True)
            ],
            "markers": self.markers,
        }

    @classmethod
    def from_document(cls, doc: dict[str, Any]) -> TableCalibration:
        """Read :meth:`document` back (a stored calibration); the residuals are recomputed."""
        try:
            H = np.asarray(doc["homography_px_to_table"], dtype=np.float64)
            pairs = doc["pairs"]
            pixels = np.asarray([p["px"] for p in pairs], dtype=np.float64).reshape(-1, 2)
            table = np.asarray([p["table_mm"] for p in pairs], dtype=np.float64).reshape(-1, 2)
            size = doc.get("image_size")
            image_size = None if size is None else (int(size[0]), int(size[1]))
            source = str(doc["source"])
            markers = doc.get("markers")
        except (KeyError, TypeError, ValueError, IndexError) as error:
            raise InvalidInputError(f"not a table calibration document ({error!r})") from None
        if H.shape != (3, 3) or not np.isfinite(H).all() or abs(np.linalg.det(H)) < 1e-300:
            raise InvalidInputError("homography_px_to_table must be an invertible 3 x 3 matrix")
        cond = doc.get("conditioning", {})
        return cls(
            H=H / H[2, 2] if H[2, 2] != 0 else H,
            image_size=image_size,
            source=source,
            pixels=pixels,
            table_mm=table,
            residuals=_residuals(H, pixels, table),
            condition=float(cond.get("dlt", math.nan)),
            spread_ratio=float(cond.get("spread_ratio", math.nan)),
            markers=markers,
        )


def _sig(v: float) -> float:
    return float(f"{v:.6g}")


def _jacobian_det(H: FloatArray, pixels: FloatArray) -> FloatArray:
    """det of d(table)/d(pixel) at each pixel: det(H) / w^3 (H normalised so that this is in mm^2/px^2)."""
    w = _w(H, pixels)
    det: FloatArray = np.linalg.det(H) / w**3
    return det


def _residuals(H: FloatArray, pixels: FloatArray, table: FloatArray) -> Residuals:
    Hinv = np.asarray(np.linalg.inv(H), dtype=np.float64)
    err_px = np.linalg.norm(apply_homography(Hinv, table) - pixels, axis=1)
    err_mm = np.linalg.norm(apply_homography(H, pixels) - table, axis=1)
    return Residuals(
        rms_px=float(np.sqrt(np.mean(err_px**2))),
        max_px=float(err_px.max()),
        rms_mm=float(np.sqrt(np.mean(err_mm**2))),
        max_mm=float(err_mm.max()),
        per_point_px=err_px,
    )


def _normaliser(points: FloatArray) -> FloatArray:
    """Hartley's similarity: centroid to the origin, mean distance sqrt(2)."""
    c = points.mean(axis=0)
    d = float(np.mean(np.linalg.norm(points - c, axis=1)))
    s = math.sqrt(2) / d if d > 0 else 1.0
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1]], dtype=np.float64)


def dlt_condition(src: FloatArray, dst: FloatArray) -> float:
    """Second-smallest over largest singular value of the normalised DLT system src -> dst.

    A homography has 8 degrees of freedom: the system (2N x 9) has a one-dimensional null space when
    the points determine it; a second (near-)zero singular value means a family of homographies fits.
    """
    Ts, Td = _normaliser(src), _normaliser(dst)
    s = apply_homography(Ts, src)
    d = apply_homography(Td, dst)
    rows = []
    for (x, y), (u, v) in zip(s, d, strict=True):
        rows.append([-x, -y, -1, 0, 0, 0, u * x, u * y, u])
        rows.append([0, 0, 0, -x, -y, -1, v * x, v * y, v])
    sv = np.linalg.svd(np.asarray(rows), compute_uv=False)
    return float(sv[7] / sv[0])  # 8 or 9 values: index 7 is the second smallest of the 9


def fit_homography(src: FloatArray, dst: FloatArray, iterations: int = 30) -> FloatArray:
    """The homography src -> dst minimising the squared distances in dst (for the table calibration:
    table mm -> image px, so the error is measured where the detection noise is).

    Normalised DLT (Hartley) for the start, then Levenberg-Marquardt on the 8 parameters in the
    normalised coordinates (a uniform scale of dst, so the same minimum), in float64 throughout.
    """
    Ts, Td = _normaliser(src), _normaliser(dst)
    s, d = apply_homography(Ts, src), apply_homography(Td, dst)
    rows = []
    for (x, y), (u, v) in zip(s, d, strict=True):
        rows.append([-x, -y, -1, 0, 0, 0, u * x, u * y, u])
        rows.append([0, 0, 0, -x, -y, -1, v * x, v * y, v])
    h = np.linalg.svd(np.asarray(rows))[2][-1]
    h = h / h[8]

    def residual(h8: FloatArray) -> tuple[FloatArray, FloatArray]:
        w = h8[6] * s[:, 0] + h8[7] * s[:, 1] + 1.0
        x = (h8[0] * s[:, 0] + h8[1] * s[:, 1] + h8[2]) / w
        y = (h8[3] * s[:, 0] + h8[4] * s[:, 1] + h8[5]) / w
        r = np.concatenate([x - d[:, 0], y - d[:, 1]])
        J = np.zeros((2 * len(s), 8))
        n = len(s)
        J[:n, 0], J[:n, 1], J[:n, 2] = s[:, 0] / w, s[:, 1] / w, 1 / w
        J[n:, 3], J[n:, 4], J[n:, 5] = s[:, 0] / w, s[:, 1] / w, 1 / w
        J[:n, 6], J[:n, 7] = -x * s[:, 0] / w, -x * s[:, 1] / w
        J[n:, 6], J[n:, 7] = -y * s[:, 0] / w, -y * s[:, 1] / w
        return r, J

    h8 = h[:8].copy()
    r, J = residual(h8)
    cost, damping = float(r @ r), 1e-3
    for _ in range(iterations):
        A, g = J.T @ J, J.T @ r
        step = np.linalg.solve(A + damping * np.diag(np.diag(A) + 1e-12), -g)
        r_new, J_new = residual(h8 + step)
        new_cost = float(r_new @ r_new)
        if new_cost < cost:
            h8, r, J, damping = h8 + step, r_new, J_new, damping / 10
            converged = cost - new_cost <= 1e-15 * max(cost, 1e-300)
            cost = new_cost
            if converged or np.abs(step).max() < 1e-15:
                break
        else:
            damping *= 10
            if damping > 1e10:
                break
    Hn = np.append(h8, 1.0).reshape(3, 3)
    H = np.asarray(np.linalg.inv(Td) @ Hn @ Ts, dtype=np.float64)
    out: FloatArray = H / H[2, 2]
    return out


def spread(points: FloatArray) -> tuple[float, float]:
    """RMS spread of a point cloud along and across its best-fitting line."""
    centred = points - points.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False) / math.sqrt(len(points))
    return float(sv[0]), float(sv[1]) if len(sv) > 1 else 0.0


def _check_points(pixels: FloatArray, table: FloatArray) -> tuple[float, float]:
    """The geometric checks before a fit; returns (DLT condition, spread ratio)."""
    n = len(pixels)
    if n < 4:
        raise IllConditionedCalibrationError(
            f"a table calibration needs at least 4 point pairs, got {n}", points=n, needed=4
        )
    for name, pts, unit in (("table", table, "mm"), ("image", pixels, "px")):
        if not np.isfinite(pts).all() or np.abs(pts).max() > MAX_COORDINATE:
            raise InvalidInputError(
                f"the {name} points must be finite numbers below {MAX_COORDINATE:g} {unit}"
            )
        diff = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
        i, j = np.triu_indices(n, 1)
        along, _ = spread(pts)
        close = np.flatnonzero(diff[i, j] <= 1e-6 * max(along, 1e-12))
        if len(close):
            a, b = int(i[close[0]]), int(j[close[0]])
            raise IllConditionedCalibrationError(
                f"{name} points {a} and {b} coincide ({pts[a].tolist()} {unit}): "
                "each pair must be a distinct point",
                points=n,
                coincident=[a, b],
            )
    ratios = []
    for name, pts, unit in (("table", table, "mm"), ("image", pixels, "px")):
        along, across = spread(pts)
        ratio = across / along
        ratios.append(ratio)
        if ratio < MIN_SPREAD_RATIO:
            raise CollinearPointsError(
                f"the {n} {name} points are (nearly) collinear: RMS spread {across:.3g} {unit} across their "
                f"best line vs {along:.3g} {unit} along it (ratio {ratio:.2g}, at least {MIN_SPREAD_RATIO:g} "
                "needed); spread them over the table in both directions",
                points=n,
                spread_along=along,
                spread_across=across,
                ratio=ratio,
            )
    condition = dlt_condition(table, pixels)
    if condition < MIN_DLT_CONDITION:
        raise IllConditionedCalibrationError(
            f"the {n} point pairs do not determine the homography: DLT conditioning {condition:.2g} "
            f"(at least {MIN_DLT_CONDITION:g} needed); typically three of four points lie on one line. "
            "Add points off the lines",
            points=n,
            condition=condition,
        )
    return condition, min(ratios)


def fit_table(
    pixels: Any,
    table_mm: Any,
    *,
    image_size: tuple[int, int] | None = None,
    max_rms_px: float = DEFAULT_MAX_RMS_PX,
    source: str = "points",
    markers: dict[str, Any] | None = None,
) -> TableCalibration:
    """The homography image px -> table mm from N >= 4 correspondences, checked and refused when poor.

    Raises
    ------
    IllConditionedCalibrationError
        Fewer than 4 pairs, coincident points, a near-degenerate system, a mirrored table frame (y
        clockwise from x seen from above), points on both sides of the horizon.
    CollinearPointsError
        The image or table points lie (nearly) on one line.
    CalibrationAccuracyError
        RMS reprojection error above ``max_rms_px``, or one pair's above ``OUTLIER_FACTOR`` times it.
    """
    try:
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        mm = np.asarray(table_mm, dtype=np.float64).reshape(-1, 2)
    except (TypeError, ValueError) as error:
        raise InvalidInputError(
            f"point pairs must be [u, v] px and [x, y] mm number pairs ({error})"
        ) from None
    if len(px) != len(mm):
        raise InvalidInputError(f"{len(px)} image points but {len(mm)} table points: give them in pairs")
    if not (math.isfinite(max_rms_px) and max_rms_px > 0):
        raise InvalidInputError(f"max_rms_px must be > 0, got {max_rms_px!r}")
    condition, spread_ratio = _check_points(px, mm)
    H_t2p = fit_homography(mm, px)
    if not np.isfinite(H_t2p).all() or abs(np.linalg.det(H_t2p)) < 1e-300:
        raise IllConditionedCalibrationError("no homography fits these point pairs", points=len(px))
    H = np.linalg.inv(H_t2p)
    H = H / H[2, 2]
    w = _w(H, px)
    if not (np.all(w > 0) or np.all(w < 0)):
        raise IllConditionedCalibrationError(
            "the fitted homography puts the horizon between the points: some pairs are wrong",
            points=len(px),
        )
    jac = _jacobian_det(H, px)
    if np.any(jac > 0):
        raise IllConditionedCalibrationError(
            "the table frame is mirrored as seen from the camera: with x right and y up seen from above "
            "the table, the layout must be right-handed (y 90 degrees counter-clockwise from x)",
            points=len(px),
        )
    residuals = _residuals(H, px, mm)
    if residuals.rms_px > max_rms_px or residuals.max_px > OUTLIER_FACTOR * max_rms_px:
        worst = int(np.argmax(residuals.per_point_px))
        raise CalibrationAccuracyError(
            f"RMS reprojection error {residuals.rms_px:.3f} px ({residuals.rms_mm:.3f} mm on the table), "
            f"worst pair {worst}: {residuals.max_px:.3f} px; accepted: RMS {max_rms_px:g} px and "
            f"{OUTLIER_FACTOR * max_rms_px:g} px for any pair. "
            "Check the table positions (layout) and that the table is flat",
            rms_px=residuals.rms_px,
            max_px=residuals.max_px,
            rms_mm=residuals.rms_mm,
            max_mm=residuals.max_mm,
            threshold_px=max_rms_px,
            worst_pair=worst,
        )
    return TableCalibration(
        H=H,
        image_size=image_size,
        source=source,
        pixels=px,
        table_mm=mm,
        residuals=residuals,
        condition=condition,
        spread_ratio=spread_ratio,
        markers=markers,
    )
