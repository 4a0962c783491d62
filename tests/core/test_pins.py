from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from app.core.caging import caging_set
from app.core.pins import Margins, pin_configurations
from app.core.squeeze import SqueezeOutcome
from app.errors import InvalidInputError
from tests import shapes
from tests.conftest import cached_caging


def test_square_stable_grasp_pins() -> None:
    a, clearance = 40.0, 2.0
    r = cached_caging("golden:square")
    stable, tolerant = pin_configurations(r, clearance_mm=clearance)
    assert stable.kind == "stable" and tolerant.kind == "tolerant"
    assert pytest.approx((0.0, 0.0, 0.0), abs=1e-9) == stable.X
    np.testing.assert_allclose(
        stable.pins_contact_gripper_mm, [[a / 2, 0], [0, a / 2], [-a / 2, 0], [0, -a / 2]]
    )
    assert stable.contact_opening_mm == pytest.approx((a, a))
    assert stable.start_opening_mm == pytest.approx((a + 2 * clearance, a + 2 * clearance))
    assert stable.T_object_gripper == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert stable.fits_stroke
    # the square's section is symmetric about X0, which is then also its most tolerant point
    assert pytest.approx(stable.X, abs=1e-9) == tolerant.X
    assert stable.margins.x_minus == pytest.approx(stable.margins.x_plus)


@pytest.mark.parametrize("name", ["mug_top", "piston", "star5", "L_connector", "golden:ellipse"])
@pytest.mark.parametrize("pin_radius", [0.0, 2.0])
def test_contact_pins_touch_the_object(name: str, pin_radius: float) -> None:
    r = cached_caging(name, pin_radius=pin_radius)
    outline = Polygon(r.polygon)
    for pc in pin_configurations(r):
        contact = pc.pins_in_object_frame(pc.pins_contact_gripper_mm)
        start = pc.pins_in_object_frame(pc.pins_start_gripper_mm)
        gap = [outline.distance(Point(x, y)) for x, y in contact]
        # a pair closes symmetrically: at first contact the pin nearer its side touches (a pin centre
        # pin_radius from the object), the other is clear or touching too
        for a, b in ((0, 2), (1, 3)):
            assert min(gap[a], gap[b]) == pytest.approx(pin_radius, abs=1e-6)
            assert max(gap[a], gap[b]) >= pin_radius - 1e-6
        assert all(outline.distance(Point(x, y)) > pin_radius for x, y in start)


@pytest.mark.parametrize("name", ["mug_top", "piston", "star5", "cup_side"])
def test_tolerant_start_is_inside_and_deeper_than_the_stable_grasp(name: str) -> None:
    r = cached_caging(name)
    stable, tolerant = pin_configurations(r)
    scale = r.scale_mm

    def normalised_depth(m: Margins) -> float:
        return min(m.x / scale, m.theta)

    assert tolerant.margins.x > 0 and tolerant.margins.theta > 0
    # deepest in the normalised plane by the cell distance transform: never much shallower than X0
    assert normalised_depth(tolerant.margins) >= 0.8 * normalised_depth(stable.margins)
    assert tolerant.X[1] == pytest.approx(stable.X[1])  # both in the section y = y0


def test_gripper_pose_inverts_the_object_pose() -> None:
    r = cached_caging("piston")
    for pc in pin_configurations(r):
        ox, oy, yaw = pc.T_object_gripper
        # the gripper centre, mapped into the gripper frame, is its origin
        x, y, theta = pc.X
        c, s = math.cos(theta), math.sin(theta)
        assert (c * ox - s * oy + x, s * ox + c * oy + y) == pytest.approx((0.0, 0.0), abs=1e-9)
        assert math.remainder(yaw + theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_stroke_check_and_no_cage() -> None:
    r = cached_caging("golden:square")
    assert not any(pc.fits_stroke for pc in pin_configurations(r, stroke_mm=30.0))
    assert pin_configurations(caging_set(shapes.knife())) == []
    with pytest.raises(InvalidInputError):
        pin_configurations(r, clearance_mm=-1)
    with pytest.raises(InvalidInputError):
        pin_configurations(r, stroke_mm=0)


def test_a_disc_tolerates_any_orientation() -> None:
    r = caging_set(shapes.disc(20.0, n=360), grid_shape=(41, 41, 90))
    for pc in pin_configurations(r):
        assert -math.pi <= pc.X[2] < math.pi
        assert pc.margins.theta == pytest.approx(math.pi)


@pytest.mark.parametrize("name", ["mug_top", "piston", "star5", "golden:square"])
def test_suggested_configurations_pass_their_squeeze_check(name: str) -> None:
    r = cached_caging(name)
    for pc in pin_configurations(r):
        assert pc.squeeze is SqueezeOutcome.CAGED, pc.kind
