"""A known perspective camera above a table with ArUco markers and one object: the issue's synthetic scene.

Table frame: x, y on the table (mm), z up. The camera looks at ``target`` from ``distance_mm`` away,
its optical axis tilted ``tilt_deg`` from the vertical towards azimuth ``azimuth_deg``. Rendering is
exact geometry: every pixel averages SUPERSAMPLE^2 point samples, each mapped back onto the table
through the true homography and tested against the object polygon and the marker cells, so edges are
anti-aliased like a real sensor's and the object's area carries no rasteriser bias.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from app.core.calibration.table import apply_homography

SUPERSAMPLE = 8
TABLE_GREY = 200
OBJECT_BGR = (40, 60, 90)


@dataclass(frozen=True)
class Camera:
    tilt_deg: float = 0.0
    azimuth_deg: float = 0.0
    roll_deg: float = 0.0
    height_mm: float = 450.0
    focal_px: float = 800.0
    size: tuple[int, int] = (640, 480)
    target: tuple[float, float] = (0.0, 0.0)
    K: np.ndarray = field(init=False, repr=False)
    R: np.ndarray = field(init=False, repr=False)
    t: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        w, h = self.size
        K = np.array([[self.focal_px, 0, (w - 1) / 2], [0, self.focal_px, (h - 1) / 2], [0, 0, 1.0]])
        tilt, az = math.radians(self.tilt_deg), math.radians(self.azimuth_deg)
        distance = self.height_mm / math.cos(tilt)
        target = np.array([*self.target, 0.0])
        centre = target + distance * np.array(
            [math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)]
        )
        z = (target - centre) / np.linalg.norm(target - centre)
        hint = np.array([0.0, -1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x = np.cross(hint, z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        roll = math.radians(self.roll_deg)
        x, y = math.cos(roll) * x + math.sin(roll) * y, -math.sin(roll) * x + math.cos(roll) * y
        R = np.stack([x, y, z])  # rows: camera axes in table coordinates (world -> camera)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", -R @ centre)

    @property
    def table_to_pixel(self) -> np.ndarray:
        """The true homography table mm -> image px."""
        H = self.K @ np.c_[self.R[:, 0], self.R[:, 1], self.t]
        return np.asarray(H / H[2, 2])

    @property
    def pixel_to_table(self) -> np.ndarray:
        Hinv = np.linalg.inv(self.table_to_pixel)
        return np.asarray(Hinv / Hinv[2, 2])

    def project(self, table_mm: np.ndarray) -> np.ndarray:
        return apply_homography(self.table_to_pixel, np.asarray(table_mm, dtype=np.float64))


def marker_cells(dictionary: int, marker_id: int) -> np.ndarray:
    """(n, n) bool, True = black, of a marker with its one-cell border (as generateImageMarker draws)."""
    d = cv2.aruco.getPredefinedDictionary(dictionary)
    n = d.markerSize + 2
    bitmap = cv2.aruco.generateImageMarker(d, marker_id, n)
    return np.asarray(bitmap < 128)


def _samples(camera: Camera, corners_table: np.ndarray) -> tuple[tuple[int, int, int, int], np.ndarray]:
    """The pixel box around projected points and the table coordinates of its sub-pixel sample centres,
    shape (h, w, S, S, 2)."""
    w, h = camera.size
    px = camera.project(corners_table)
    u0, v0 = np.maximum(np.floor(px.min(axis=0)).astype(int) - 1, 0)
    u1, v1 = np.minimum(np.ceil(px.max(axis=0)).astype(int) + 2, [w, h])
    offsets = (np.arange(SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5
    us = (np.arange(u0, u1)[:, None] + offsets[None, :]).ravel()
    vs = (np.arange(v0, v1)[:, None] + offsets[None, :]).ravel()
    uu, vv = np.meshgrid(us, vs)
    table = apply_homography(camera.pixel_to_table, np.c_[uu.ravel(), vv.ravel()])
    bh, bw = v1 - v0, u1 - u0
    grid = table.reshape(bh, SUPERSAMPLE, bw, SUPERSAMPLE, 2).transpose(0, 2, 1, 3, 4)
    return (int(u0), int(v0), int(u1), int(v1)), grid


def _composite(
    image: np.ndarray, box: tuple[int, int, int, int], colour: np.ndarray, alpha: np.ndarray
) -> None:
    """Blend per-sample colours (h, w, S, S, 3) with coverage (h, w, S, S) into ``image`` (area average)."""
    u0, v0, u1, v1 = box
    cov = alpha.mean(axis=(2, 3))[..., None]
    mean = np.where(cov > 0, (colour * alpha[..., None]).mean(axis=(2, 3)) / np.maximum(cov, 1e-12), 0.0)
    image[v0:v1, u0:u1] = image[v0:v1, u0:u1] * (1 - cov) + mean * cov


def render(
    camera: Camera,
    polygon_mm: np.ndarray | None,
    markers: dict[int, tuple[float, float, float]],
    *,
    marker_size_mm: float,
    dictionary: int = cv2.aruco.DICT_6X6_50,
    noise: float = 1.5,
    seed: int = 0,
) -> np.ndarray:
    """A BGR uint8 image of the table with its markers (white quiet zone of one cell) and the object.

    Each pixel is the average of SUPERSAMPLE x SUPERSAMPLE point samples of the exact scene (no
    rasteriser bias: the object's area in the image is its true projected area to ~0.1 %).
    """
    from matplotlib.path import Path

    w, h = camera.size
    image = np.full((h, w, 3), float(TABLE_GREY))
    for marker_id, (cx, cy, yaw_deg) in markers.items():
        cells = marker_cells(dictionary, marker_id)
        n = len(cells)
        cell = marker_size_mm / n
        half = marker_size_mm / 2 + cell  # the quiet zone
        c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
        corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
        rot = np.array([[c, s], [-s, c]])
        box, table = _samples(camera, corners @ rot + np.array([cx, cy]))
        local = (table - np.array([cx, cy])) @ rot.T  # table -> marker frame
        inside = (np.abs(local[..., 0]) < half) & (np.abs(local[..., 1]) < half)
        # bitmap column right = marker +x, bitmap row down = marker -y (yaw 0, seen from above)
        col = np.floor((local[..., 0] + marker_size_mm / 2) / cell).astype(int)
        row = np.floor((marker_size_mm / 2 - local[..., 1]) / cell).astype(int)
        in_code = (col >= 0) & (col < n) & (row >= 0) & (row < n)
        black = np.zeros(inside.shape, bool)
        black[in_code] = cells[row[in_code], col[in_code]]
        colour = np.where(black[..., None], 0.0, 255.0) * np.ones(3)
        _composite(image, box, colour, inside.astype(float))
    if polygon_mm is not None:
        poly = np.asarray(polygon_mm, dtype=np.float64)
        box, table = _samples(camera, poly)
        inside = Path(poly).contains_points(table.reshape(-1, 2)).reshape(table.shape[:-1])
        _composite(
            image, box, np.broadcast_to(np.array(OBJECT_BGR, float), (*inside.shape, 3)), inside.astype(float)
        )
    if noise > 0:
        rng = np.random.default_rng(seed)
        image = image + rng.normal(0, noise, image.shape)
    return np.asarray(np.clip(np.round(image), 0, 255).astype(np.uint8))


def png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    assert ok
    return bytes(buf)


#: Four 30 mm markers around a 280 x 200 mm working area, yaws varied so every rotation is exercised.
MARKER_SIZE_MM = 30.0
MARKERS: dict[int, tuple[float, float, float]] = {
    3: (-140.0, 100.0, 0.0),
    4: (140.0, 100.0, 90.0),
    5: (140.0, -100.0, 180.0),
    6: (-140.0, -100.0, -90.0),
}


def layout_document(
    markers: dict[int, tuple[float, float, float]] = MARKERS, size: float = MARKER_SIZE_MM
) -> dict[str, object]:
    return {
        "dictionary": "DICT_6X6_50",
        "marker_size_mm": size,
        "markers": {str(k): list(v) for k, v in markers.items()},
    }
