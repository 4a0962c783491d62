"""Camera, table and robot frames (numpy and OpenCV only: no files, no HTTP).

- :mod:`.table`: the homography image px -> table mm from point pairs, checked and refused when poor;
- :mod:`.markers`: the same from ArUco markers of a known layout;
- :mod:`.frames`: rigid transforms, table -> robot base (given or fitted), the gripper mounting;
- :mod:`.calibration`: the three together, as one plain-JSON document;
- :mod:`.poses`: gripper, tool, flange and pin poses in the base frame, the waypoints of a grasp;
- :mod:`.document`: what a calibration adds to a result document;
- :mod:`.urscript`: the grasp as a URScript program.
"""

from app.core.calibration.calibration import Calibration, point_pairs_from_document, robot_from_document
from app.core.calibration.frames import GripperMount, RigidTransform, RobotFrame, fit_rigid
from app.core.calibration.markers import MarkerLayout, calibrate_markers, detect_markers
from app.core.calibration.poses import GraspMotion, Waypoint, grasp_waypoints
from app.core.calibration.table import TableCalibration, fit_table
from app.core.calibration.urscript import UrScriptOptions, urscript_program

__all__ = [
    "Calibration",
    "GraspMotion",
    "GripperMount",
    "MarkerLayout",
    "RigidTransform",
    "RobotFrame",
    "TableCalibration",
    "UrScriptOptions",
    "Waypoint",
    "calibrate_markers",
    "detect_markers",
    "fit_rigid",
    "fit_table",
    "grasp_waypoints",
    "point_pairs_from_document",
    "robot_from_document",
    "urscript_program",
]
