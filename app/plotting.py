"""The caging-set picture: the g landscape at y = y0 with the caging set, and the object between its pins.

A layer over the core (matplotlib, files): the core itself never draws or writes.
"""

from __future__ import annotations

import math
import os
import secrets
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon
from numpy.typing import NDArray

from app.core.caging import CagingResult
from app.core.geometry import FloatArray, rotation
from app.core.pins import PinConfiguration

__all__ = ["render_caging_png", "render_overlay_png", "save_caging_plot", "write_atomic"]

_PIN_COLOURS = ("#d62728", "#2ca02c", "#d62728", "#2ca02c")  # x-pair red, y-pair green


def _figure(result: CagingResult, pins: list[PinConfiguration], title: str) -> Figure:
    # the object-oriented API, not pyplot: no global figure state, safe to call from server threads.
    # Fixed margins rather than a layout engine: "tight" draws the figure once more to measure its
    # text, 40 % of the picture's time (400 ms), for margins this fixed layout does not need
    fig = Figure(figsize=(12, 5.2))
    fig.subplots_adjust(left=0.065, right=0.975, bottom=0.105, top=0.865, wspace=0.2)
    ax_g, ax_o = fig.subplots(1, 2, width_ratios=[1.35, 1])
    grid = result.grid
    basin, section = result.primary, result.section
    if basin is not None and section is not None:
        g_slice = section.landscape_slice(result.landscape, grid)
        thetas = section.thetas
        y0 = section.y0
    else:
        iy0 = grid.shape[1] // 2
        g_slice = result.landscape[:, iy0, :]
        thetas = grid.thetas
        y0 = float(grid.ys[iy0])
    finite = np.isfinite(g_slice)
    vmax = float(np.percentile(g_slice[finite], 95)) if finite.any() else 1.0
    mesh = ax_g.pcolormesh(
        grid.xs,
        np.degrees(thetas),
        np.ma.masked_invalid(g_slice).T,
        shading="nearest",
        cmap="viridis",
        vmax=vmax,
    )
    ax_g.set_facecolor("#bbbbbb")  # infeasible: the object escapes
    fig.colorbar(mesh, ax=ax_g, label="g (mm)")
    if basin is not None and section is not None:
        for k, piece in enumerate(section.pieces):
            for r, ring in enumerate((piece.exterior, *piece.holes)):
                ax_g.plot(
                    ring[:, 0],
                    np.degrees(ring[:, 1]),
                    color="white",
                    lw=2,
                    label="caging set" if k == 0 and r == 0 else None,
                )
        ax_g.plot(
            basin.X0[0],
            math.degrees(basin.X0[2]),
            marker="*",
            color="#ff7f0e",
            ms=16,
            mec="k",
            ls="none",
            label="stable grasp X0",
        )
        for pc in pins:
            if pc.kind != "tolerant":
                continue
            x, _, t = pc.X
            m = pc.margins
            ax_g.errorbar(
                x,
                math.degrees(t),
                xerr=[[m.x_minus], [m.x_plus]],
                yerr=[[math.degrees(m.theta_minus)], [math.degrees(m.theta_plus)]],
                fmt="o",
                color="#e377c2",
                mec="k",
                capsize=4,
                label="most tolerant start",
            )
        ax_g.legend(loc="upper right", fontsize=8, framealpha=0.8)
    ax_g.set_xlabel("x (mm)")
    ax_g.set_ylabel("theta (deg)")
    ax_g.set_title(f"g(x, y = {y0:.2f} mm, theta)")

    # right: the object placed at X0 in the gripper frame, with the pins at contact and at start
    X = basin.X0 if basin is not None else (0.0, 0.0, 0.0)
    placed = result.polygon @ rotation(X[2]).T + np.array(X[:2])
    ax_o.add_patch(Polygon(placed, closed=True, fc="#9ecae1", ec="#08519c", lw=1.5))
    extent = float(np.abs(placed).max())
    for pc in pins[:1]:
        half = pc.start_opening_mm
        ax_o.plot([-half[0] / 2, half[0] / 2], [0, 0], color=_PIN_COLOURS[0], lw=0.8, ls="--")
        ax_o.plot([0, 0], [-half[1] / 2, half[1] / 2], color=_PIN_COLOURS[1], lw=0.8, ls="--")
        radius = max(result.pin_radius, 0.012 * extent)
        for k, ((cx, cy), (sx, sy)) in enumerate(
            zip(pc.pins_contact_gripper_mm, pc.pins_start_gripper_mm, strict=True)
        ):
            ax_o.add_patch(Circle((cx, cy), radius, fc=_PIN_COLOURS[k], ec="k", zorder=3))
            ax_o.add_patch(Circle((sx, sy), radius, fc="none", ec=_PIN_COLOURS[k], ls=":", zorder=3))
            ax_o.annotate(str(k + 1), (sx, sy), textcoords="offset points", xytext=(6, 6), fontsize=9)
        extent = max(extent, max(half) / 2)
    ax_o.plot(0, 0, marker="+", color="k", ms=12)
    lim = 1.15 * extent + 2
    ax_o.set_xlim(-lim, lim)
    ax_o.set_ylim(-lim, lim)
    ax_o.set_aspect("equal")
    ax_o.set_xlabel("gripper x (mm)")
    ax_o.set_ylabel("gripper y (mm)")
    ax_o.set_title("object at X0; pins at contact (filled) and start (dotted)")
    ax_o.grid(alpha=0.3)
    fig.suptitle(title, fontsize=11)
    return fig


def _title(result: CagingResult) -> str:
    if result.primary is None:
        nx, ny, nt = result.grid.shape
        tol = result.tolerance
        return f"no cage: no basin deeper than the tolerance {tol:.2f} mm ({nx} x {ny} x {nt} grid)"
    b = result.primary
    return (
        f"g0 = {b.g0:.2f} mm, spill {b.sigma:.2f} mm ({b.stop_reason}), depth {b.depth:.2f} mm, "
        f"section {result.section.area if result.section else 0:.2f} mm rad, volume {b.volume:.1f} mm^2 rad"
    )


def render_caging_png(result: CagingResult, pins: list[PinConfiguration], dpi: int = 110) -> bytes:
    """The picture as PNG bytes."""
    import io

    fig = _figure(result, pins, _title(result))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def write_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: a reader never sees half a file."""
    target = Path(path)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    # os.open with mode 0o666 honours the umask, as any new file would (mkstemp's files are private)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_caging_plot(result: CagingResult, pins: list[PinConfiguration], path: str | Path) -> None:
    write_atomic(path, render_caging_png(result, pins))


def render_overlay_png(
    rgb: NDArray[np.uint8], contour_px: FloatArray, bbox_px: tuple[int, int, int, int]
) -> bytes:
    """The photo with the silhouette's outline (green), its bounding box and centroid drawn on it."""
    import cv2

    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    thickness = max(1, round(max(bgr.shape[:2]) / 400))
    # sub-pixel outline: cv2 draws with 4 fractional bits
    pts = np.round(contour_px * 16).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(bgr, [pts], True, (0, 255, 0), thickness, cv2.LINE_AA, shift=4)
    x, y, w, h = bbox_px
    cv2.rectangle(bgr, (x, y), (x + w - 1, y + h - 1), (255, 200, 0), 1)
    ok, buf = cv2.imencode(".png", bgr)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return bytes(buf)
