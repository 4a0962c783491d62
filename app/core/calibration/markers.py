"""ArUco markers of known ids, size and table positions: their corners give the table homography.

Layout document (JSON)::

    {
      "dictionary": "DICT_6X6_50",            # an OpenCV predefined dictionary (with or without DICT_)
      "marker_size_mm": 40.0,                 # side of the black square (the outer border included)
      "markers": {"3": [x_mm, y_mm, yaw_deg], # each marker's centre on the table and its rotation
                  "4": [x_mm, y_mm, yaw_deg], ...}
    }

A marker at yaw 0 reads upright (as ``cv2.aruco.generateImageMarker`` draws it) when the table is seen
from above with x to the right and y up; yaw turns it counter-clockwise. All four corners of every
found marker are used (OpenCV's order: top-left, top-right, bottom-right, bottom-left of the marker
as drawn), re-located to ~0.05 px as intersections of lines fitted to the marker's outer edges. The
markers need a light margin around their black border (printed markers have one).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core.calibration.table import DEFAULT_MAX_RMS_PX, TableCalibration, fit_table
from app.core.geometry import FloatArray
from app.errors import DuplicateMarkerError, InvalidInputError, MissingMarkersError

__all__ = [
    "DEFAULT_MIN_MARKERS",
    "MarkerLayout",
    "aruco_dictionary",
    "calibrate_markers",
    "detect_markers",
    "dictionary_names",
    "refine_corners",
]

#: Fewer found markers than this are refused: one or two markers pin the homography down only near them.
DEFAULT_MIN_MARKERS = 3
MAX_MARKERS = 1000


def dictionary_names() -> list[str]:
    """The predefined ArUco dictionaries of this OpenCV, e.g. ``DICT_6X6_50``."""
    import cv2

    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and n.upper() == n)


def _dictionary_name(name: object) -> str:
    if not isinstance(name, str):
        raise InvalidInputError(f"dictionary must be a name such as 'DICT_6X6_50', got {name!r}")
    full = name.strip().upper()
    full = full if full.startswith("DICT_") else f"DICT_{full}"
    if full not in dictionary_names():
        raise InvalidInputError(f"unknown ArUco dictionary {name!r}; known: {', '.join(dictionary_names())}")
    return full


def aruco_dictionary(name: str) -> Any:
    import cv2

    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, _dictionary_name(name)))


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    repeated = sorted({k for k in keys if keys.count(k) > 1})
    if repeated:
        raise DuplicateMarkerError(
            f"the layout lists marker id(s) {', '.join(repeated)} more than once", ids=repeated
        )
    return dict(pairs)


@dataclass(frozen=True)
class MarkerLayout:
    """Where the markers are on the table: ``positions`` id -> (x mm, y mm, yaw rad) of the centre."""

    dictionary: str
    marker_size_mm: float
    positions: dict[int, tuple[float, float, float]]

    @classmethod
    def from_json(cls, text: str | bytes) -> MarkerLayout:
        """Parse a layout file; a marker id given twice is refused (JSON itself would keep the last)."""
        try:
            doc = json.loads(text, object_pairs_hook=_no_duplicate_keys)
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise InvalidInputError(f"the marker layout is not JSON ({error})") from None
        return cls.from_document(doc)

    @classmethod
    def from_document(cls, doc: Any) -> MarkerLayout:
        if not isinstance(doc, dict):
            raise InvalidInputError("the marker layout must be a JSON object")
        unknown = sorted(set(doc) - {"dictionary", "marker_size_mm", "markers", "description"})
        if unknown:
            raise InvalidInputError(
                f"unknown marker layout key(s) {unknown}: expected dictionary, marker_size_mm, markers"
            )
        for key in ("dictionary", "marker_size_mm", "markers"):
            if key not in doc:
                raise InvalidInputError(f"the marker layout needs {key!r}")
        dictionary = _dictionary_name(doc["dictionary"])
        size = doc["marker_size_mm"]
        if isinstance(size, bool) or not isinstance(size, int | float) or not (0 < size <= 10_000):
            raise InvalidInputError(f"marker_size_mm must be a number in (0, 10000] mm, got {size!r}")
        markers = doc["markers"]
        if not isinstance(markers, dict) or not markers:
            raise InvalidInputError('markers must be a non-empty object {"id": [x_mm, y_mm, yaw_deg], ...}')
        if len(markers) > MAX_MARKERS:
            raise InvalidInputError(f"at most {MAX_MARKERS} markers, got {len(markers)}")
        positions: dict[int, tuple[float, float, float]] = {}
        for key, value in markers.items():
            try:
                marker_id = int(key)
            except (TypeError, ValueError):
                raise InvalidInputError(f"marker ids must be whole numbers, got {key!r}") from None
            if marker_id < 0 or str(marker_id) != str(key).strip():
                raise InvalidInputError(f"marker ids must be whole numbers >= 0, got {key!r}")
            if marker_id in positions:
                raise DuplicateMarkerError(f"the layout lists marker id {marker_id} twice", ids=[marker_id])
            ok = (
                isinstance(value, list | tuple)
                and len(value) in (2, 3)
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
                and all(math.isfinite(float(v)) and abs(float(v)) <= 1e6 for v in value)
            )
            if not ok:
                raise InvalidInputError(
                    f"marker {key}: expected [x_mm, y_mm] or [x_mm, y_mm, yaw_deg] numbers, got {value!r}"
                )
            x, y, *rest = (float(v) for v in value)
            positions[marker_id] = (x, y, math.radians(rest[0]) if rest else 0.0)
        dict_obj = aruco_dictionary(dictionary)
        count = int(dict_obj.bytesList.shape[0])
        too_big = sorted(i for i in positions if i >= count)
        if too_big:
            raise InvalidInputError(f"{dictionary} has ids 0 to {count - 1}; the layout names {too_big}")
        layout = cls(dictionary, float(size), positions)
        layout._check_overlap()
        return layout

    def _check_overlap(self) -> None:
        # two squares of side s whose centres are closer than s overlap (their inscribed circles do)
        ids = sorted(self.positions)
        for a_i, a in enumerate(ids):
            for b in ids[a_i + 1 :]:
                (xa, ya, _), (xb, yb, _) = self.positions[a], self.positions[b]
                distance = math.hypot(xa - xb, ya - yb)
                if distance < self.marker_size_mm:
                    raise InvalidInputError(
                        f"markers {a} and {b} overlap on the table: centres {distance:.1f} mm apart, "
                        f"markers {self.marker_size_mm:g} mm wide"
                    )

    def corners(self, marker_id: int) -> FloatArray:
        """(4, 2) table mm of a marker's corners in OpenCV's order (TL, TR, BR, BL as drawn)."""
        x, y, yaw = self.positions[marker_id]
        h = self.marker_size_mm / 2
        local = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])
        c, s = math.cos(yaw), math.sin(yaw)
        out: FloatArray = local @ np.array([[c, s], [-s, c]]) + np.array([x, y])
        return out

    def document(self) -> dict[str, Any]:
        return {
            "dictionary": self.dictionary,
            "marker_size_mm": self.marker_size_mm,
            "markers": {
                str(i): [x, y, round(math.degrees(yaw), 9)]
                for i, (x, y, yaw) in sorted(self.positions.items())
            },
        }


def _edge_line(
    gray: NDArray[np.float32], a: FloatArray, b: FloatArray, centre: FloatArray, cells: int
) -> tuple[FloatArray, FloatArray] | None:
    """The marker's outer edge from ``a`` to ``b`` as a line (point, unit direction) fitted to sub-pixel
    edge points: the half-way crossing between the black border and the white margin, measured on
    profiles across the edge (its middle 76 %, away from the corners)."""
    import cv2

    length = float(np.linalg.norm(b - a))
    if length < 8:
        return None
    d = (b - a) / length
    n = np.array([-d[1], d[0]])
    if np.dot(centre - (a + b) / 2, n) > 0:
        n = -n  # outwards
    reach = max(1.0, min(3.0, 0.45 * length / cells))  # stay inside the one-cell border and margin
    step = 0.2
    ss = np.arange(-reach, reach + 1e-9, step)
    ts = np.linspace(0.12, 0.88, int(np.clip(length, 8, 60)))
    base = a[None, :] + ts[:, None] * (b - a)[None, :]
    pts = base[:, None, :] + ss[None, :, None] * n[None, None, :]
    profile = cv2.remap(
        gray, pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32), cv2.INTER_LINEAR
    )
    half = len(ss) // 2
    inner, outer = profile[:, :half].min(axis=1), profile[:, half:].max(axis=1)
    level = (inner + outer) / 2
    first = np.argmax(profile >= level[:, None], axis=1)
    ok = (first > 0) & (outer - inner > 20)
    rows, i = np.flatnonzero(ok), first[ok]
    if len(rows) < 4:
        return None
    p0, p1 = profile[rows, i - 1], profile[rows, i]
    s_edge = ss[i - 1] + step * (level[rows] - p0) / np.maximum(p1 - p0, 1e-9)
    edge = base[rows] + s_edge[:, None] * n
    for _ in range(2):  # total least squares, then once more without the outliers
        c = edge.mean(axis=0)
        normal = np.linalg.svd(edge - c)[2][1]
        residual = (edge - c) @ normal
        edge = edge[np.abs(residual) <= max(3 * float(np.std(residual)), 0.05)]
        if len(edge) < 4:
            return None
    c = edge.mean(axis=0)
    return c, np.linalg.svd(edge - c)[2][0]


def refine_corners(gray: NDArray[np.uint8], quad: FloatArray, cells: int) -> FloatArray:
    """A detected marker's corners re-located as intersections of its four outer edges' fitted lines.

    OpenCV's sub-pixel corner search is made for saddle points; at a marker's corner (an L-shaped
    junction next to code cells) it is biased by ~0.2 px, where line fits are good to ~0.05 px (a
    homography keeps the edges straight). ``cells``: marker width in cells, border included. Falls
    back to the detected corners when an edge has no clean margin or the result moves more than 2 px.
    """
    g = np.asarray(gray, dtype=np.float32)
    q = np.asarray(quad, dtype=np.float64)
    centre = q.mean(axis=0)
    lines = [_edge_line(g, q[k], q[(k + 1) % 4], centre, cells) for k in range(4)]
    if any(line is None for line in lines):
        return q
    out = []
    for k in range(4):
        previous, current = lines[k - 1], lines[k]
        assert previous is not None and current is not None
        (c0, d0), (c1, d1) = previous, current
        A = np.array([d0, -d1]).T
        if abs(np.linalg.det(A)) < 1e-6:
            return q
        t = np.linalg.solve(A, c1 - c0)
        out.append(c0 + t[0] * d0)
    refined = np.asarray(out)
    if float(np.linalg.norm(refined - q, axis=1).max()) > 2.0:
        return q
    return refined


def detect_markers(gray: NDArray[np.uint8], dictionary: str) -> dict[int, list[FloatArray]]:
    """Every marker of ``dictionary`` in a grey image: id -> list of (4, 2) corner arrays (px), sub-pixel.

    A list, because an id can be found twice (a printed copy): the caller decides what that means.
    Corners: OpenCV's detection, then :func:`refine_corners`.
    """
    import cv2

    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 5
    params.cornerRefinementMaxIterations = 50
    params.cornerRefinementMinAccuracy = 0.01
    detector = cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), params)
    corners, ids, _ = detector.detectMarkers(gray)
    found: dict[int, list[FloatArray]] = {}
    if ids is None:
        return found
    cells = int(aruco_dictionary(dictionary).markerSize) + 2
    for quad, marker_id in zip(corners, ids.ravel(), strict=True):
        refined = refine_corners(gray, np.asarray(quad, dtype=np.float64).reshape(4, 2), cells)
        found.setdefault(int(marker_id), []).append(refined)
    return found


def calibrate_markers(
    rgb: NDArray[np.uint8],
    layout: MarkerLayout,
    *,
    min_markers: int = DEFAULT_MIN_MARKERS,
    max_rms_px: float = DEFAULT_MAX_RMS_PX,
) -> TableCalibration:
    """The table homography from the layout's markers found in an RGB (or grey) image.

    Raises
    ------
    MissingMarkersError
        None of the layout's markers, or fewer than ``min_markers`` of them, are in the image; the
        message lists the ids found, missing and detected but not in the layout.
    DuplicateMarkerError
        A layout id is detected more than once (two printed copies: which one is where?).
    CollinearPointsError, IllConditionedCalibrationError, CalibrationAccuracyError
        From the fit (see :func:`app.core.calibration.table.fit_table`).
    """
    import cv2

    if isinstance(min_markers, bool) or not isinstance(min_markers, int) or min_markers < 1:
        raise InvalidInputError(f"min_markers must be a whole number >= 1, got {min_markers!r}")
    image = np.asarray(rgb)
    if image.ndim == 3:
        gray = cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)
    elif image.ndim == 2:
        gray = image
    else:
        raise InvalidInputError(f"expected an RGB or grey image, got an array of shape {image.shape}")
    h, w = gray.shape
    detected = detect_markers(np.ascontiguousarray(gray, dtype=np.uint8), layout.dictionary)
    in_layout = sorted(i for i in detected if i in layout.positions)
    ignored = sorted(i for i in detected if i not in layout.positions)
    missing = sorted(i for i in layout.positions if i not in detected)
    twice = sorted(i for i in in_layout if len(detected[i]) > 1)
    if twice:
        raise DuplicateMarkerError(
            f"marker id(s) {twice} appear {[len(detected[i]) for i in twice]} times in the image: each "
            "layout marker must be printed once",
            ids=twice,
        )
    needed = min(min_markers, len(layout.positions))
    if len(in_layout) < needed:
        seen = (
            f"detected {layout.dictionary} ids: {sorted(detected)}"
            if detected
            else (
                f"no {layout.dictionary} marker detected at all "
                "(wrong dictionary, markers too small or blurred?)"
            )
        )
        raise MissingMarkersError(
            f"found {len(in_layout)} of the layout's {len(layout.positions)} markers (found {in_layout}, "
            f"missing {missing}); at least {needed} needed. {seen}",
            found=in_layout,
            missing=missing,
            ignored=ignored,
            needed=needed,
        )
    pixels = np.concatenate([detected[i][0] for i in in_layout])
    table = np.concatenate([layout.corners(i) for i in in_layout])
    markers_doc = layout.document() | {"found": in_layout, "missing": missing, "ignored": ignored}
    calibration = fit_table(
        pixels, table, image_size=(w, h), max_rms_px=max_rms_px, source="markers", markers=markers_doc
    )
    per_marker = calibration.residuals.per_point_px.reshape(-1, 4)
    markers_doc["rms_px_per_marker"] = {
        str(i): round(float(np.sqrt(np.mean(e**2))), 6) for i, e in zip(in_layout, per_marker, strict=True)
    }
    return calibration
