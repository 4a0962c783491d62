"""`cagenet calibrate`: camera -> table homography (ArUco markers or point pairs) and table -> robot frame.

Stored calibrations live in ``<store>/calibrations`` (the store is ``--store``, else ``$CAGENET_STORE``,
else ``./model_store``); ``cagenet cage --calibration NAME`` uses them. See docs/calibration.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from app.cli.common import positive, positive_int, read_bytes
from app.errors import InvalidInputError

__all__ = ["calibration_store", "load_calibration", "register", "robot_lines", "run"]

MAX_JSON_BYTES = 20_000_000


def register(sub: Any) -> None:
    cal = sub.add_parser(
        "calibrate",
        help="calibrate the camera to the table (ArUco markers or point pairs) and the table to the robot",
        description="cagenet calibrate IMAGE --markers LAYOUT.json | cagenet calibrate --points PAIRS.json",
    )
    cal.add_argument("image", nargs="?", help="photo of the table with the layout's ArUco markers")
    cal.add_argument(
        "--markers",
        metavar="LAYOUT.json",
        help='{"dictionary": "DICT_6X6_50", "marker_size_mm": 40, "markers": {"3": [x_mm, y_mm, yaw_deg]}}',
    )
    cal.add_argument(
        "--points", metavar="PAIRS.json", help='{"pairs": [{"px": [u, v], "table_mm": [x, y]}, ...]} (>= 4)'
    )
    cal.add_argument(
        "--image-size",
        type=positive_int,
        nargs=2,
        metavar=("W", "H"),
        help="with --points: the image resolution the pairs were measured at",
    )
    cal.add_argument(
        "--robot",
        metavar="ROBOT.json",
        help='table -> robot base: {"table_to_base": {"x_mm", "y_mm", "z_mm", "yaw_deg"}} or '
        '{"touched_points": [{"table_mm": [x, y], "base_mm": [X, Y, Z]}, ...]}, optional "mount"',
    )
    cal.add_argument("--name", help="store the calibration under this name (a new version if it exists)")
    cal.add_argument(
        "--store", default=None, metavar="PATH", help="model store (default: $CAGENET_STORE or ./model_store)"
    )
    cal.add_argument(
        "--max-error-px",
        type=positive,
        default=1.0,
        metavar="PX",
        help="refuse an RMS reprojection error above this (default 1 px)",
    )
    cal.add_argument(
        "--min-markers", type=positive_int, default=3, metavar="N", help="fewest layout markers (default 3)"
    )
    cal.add_argument("--json", action="store_true", help="print the calibration document as one JSON object")
    cal.set_defaults(run=run)


def calibration_store(args: argparse.Namespace) -> Any:
    from app.store.calibrations import CalibrationStore
    from app.training import default_store_path

    return CalibrationStore(Path(args.store if args.store else default_store_path()) / "calibrations")


def load_calibration(args: argparse.Namespace, reference: str) -> Any:
    """The stored calibration ``reference`` (``name`` or ``name@vNNNN``) as a core Calibration."""
    from app.core.calibration import Calibration
    from app.store.calibrations import parse_reference

    name, version = parse_reference(reference)
    stored = calibration_store(args).get(name, version)
    return Calibration.from_document(
        stored.calibration, name=stored.name, version=stored.version, sha256=stored.sha256
    )


def _json_file(path: str, what: str) -> Any:
    data = read_bytes(path, MAX_JSON_BYTES)
    if len(data) > MAX_JSON_BYTES:
        raise InvalidInputError(f"{path} is larger than {MAX_JSON_BYTES:,} bytes")
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InvalidInputError(f"{path} ({what}) is not JSON: {exc}") from None


def run(args: argparse.Namespace) -> int:
    from app.core.calibration import Calibration, MarkerLayout, calibrate_markers, robot_from_document
    from app.core.vision.decode import DEFAULT_MAX_BYTES, decode_image

    if (args.markers is None) == (args.points is None):
        raise InvalidInputError("give IMAGE --markers LAYOUT.json, or --points PAIRS.json")
    if args.markers is not None and args.image is None:
        raise InvalidInputError("--markers needs the IMAGE of the markers")
    if args.points is not None and args.image is not None:
        raise InvalidInputError("--points takes no IMAGE (give --image-size W H for the resolution)")
    robot = _json_file(args.robot, "robot frame") if args.robot else None
    if args.markers is not None:
        layout_bytes = read_bytes(args.markers, MAX_JSON_BYTES)
        layout = MarkerLayout.from_json(layout_bytes)
        image = decode_image(read_bytes(args.image, DEFAULT_MAX_BYTES))
        table = calibrate_markers(
            image.rgb, layout, min_markers=args.min_markers, max_rms_px=args.max_error_px
        )
        frame, mount = robot_from_document(robot)
        calibration = Calibration(table, frame, mount)
    else:
        size = tuple(args.image_size) if args.image_size else None
        calibration = Calibration.from_points(
            _json_file(args.points, "point pairs"),
            robot,
            image_size=size,
            max_rms_px=args.max_error_px,
        )
    document: dict[str, Any] = {"calibration": calibration.document(), "summary": calibration.summary()}
    stored = None
    if args.name:
        stored = calibration_store(args).save(args.name, calibration.document())
        document |= {"name": stored.name, "version": stored.version, "sha256": stored.sha256}
    if args.json:
        json.dump(document, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    print("\n".join(_summary(calibration)))
    if stored is not None:
        print(
            f"stored as {stored.name} {stored.version} ({stored.path}); "
            f"use: cagenet cage ... --calibration {stored.name}"
        )
    else:
        print("not stored: give --name NAME to store it")
    return 0


def _summary(calibration: Any) -> list[str]:
    table = calibration.table
    r = table.residuals
    lines = []
    if table.markers is not None:
        m = table.markers
        lines.append(
            f"{len(m['found'])} of {len(m['markers'])} {m['dictionary']} markers found (ids {m['found']}"
            + (f"; missing {m['missing']}" if m["missing"] else "")
            + (f"; ignored {m['ignored']}" if m["ignored"] else "")
            + ")"
        )
    size = "" if table.image_size is None else f" at {table.image_size[0]} x {table.image_size[1]} px"
    lines.append(
        f"table homography from {len(table.pixels)} points{size}: RMS reprojection {r.rms_px:.3f} px "
        f"({r.rms_mm:.3f} mm), max {r.max_px:.3f} px ({r.max_mm:.3f} mm)"
    )
    robot = calibration.robot
    if robot.source == "fitted":
        lines.append(
            f"robot frame fitted to {robot.fit_points} touched points: RMS {robot.fit_rms_mm:.3f} mm, "
            f"max {robot.fit_max_mm:.3f} mm"
        )
    elif robot.source == "given":
        x, y, z = robot.table_to_base.translation
        lines.append(
            f"robot frame given: table origin at ({x:.1f}, {y:.1f}, {z:.1f}) mm, "
            f"yaw {math.degrees(robot.table_to_base.yaw):.2f} deg"
        )
    else:
        lines.append("robot frame: none (base = table); give --robot ROBOT.json before running a robot")
    return lines


def robot_lines(doc: dict[str, Any]) -> list[str]:
    """`cagenet cage` lines for a calibrated result: each configuration's pose in the robot base frame."""
    lines = []
    for pc in doc.get("pin_configurations", []):
        robot = pc.get("robot")
        if robot is None:
            continue
        p = robot["gripper_pose_base"]
        lines.append(
            f"{pc['kind']:>8}: gripper in the robot base frame ({robot['robot_frame']}) at "
            f"({p['x_mm']:.2f}, {p['y_mm']:.2f}, {p['z_mm']:.2f}) mm, "
            f"yaw {math.degrees(p['yaw_rad']):.2f} deg"
        )
    return lines
