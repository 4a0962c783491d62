"""The grasping function g (SPEC §2): compiled kernels against the shapely twin, invariances, formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from app.core.geometry import rotation
from app.core.grasping import axis_contacts, g_points_kernel, grasp_function, grasp_grid
from app.errors import InvalidInputError
from tests import shapes
from tests.twins import QUAD_SEGS, slow_grasp_function

FloatArray = NDArray[np.float64]

# rho = 0: both sides intersect the same straight edges, only the rounding differs
REL_TOL_EXACT = 1e-9
# rho > 0: the twin's buffer replaces each arc by chords; a crossing moves by about the chord error,
# more where the axis meets an arc obliquely, and g adds four crossings doubled
ABS_TOL_BUFFER_MM = 1e-3


@st.composite
def star_polygons(draw: st.DrawFn, convex: bool | None = None) -> FloatArray:
    """A simple polygon of 3-30 vertices, star-shaped about the origin, counter-clockwise, mm.

    Vertex k sits at angle 2 pi (k + j_k) / n with jitter |j_k| <= 0.2, so consecutive vertices are
    less than pi apart and the polygon is simple. ``convex`` True returns the convex hull instead.
    """
    n = draw(st.integers(3, 30))
    phase = draw(st.floats(-math.pi, math.pi))
    jitter = draw(st.lists(st.floats(-0.2, 0.2), min_size=n, max_size=n))
    radii = draw(st.lists(st.floats(2.0, 40.0), min_size=n, max_size=n))
    angles = phase + 2 * math.pi * (np.arange(n) + np.array(jitter)) / n
    poly_object_mm = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
    if convex is None:
        convex = draw(st.booleans())
    if convex:
        hull = shapely.Polygon(poly_object_mm).convex_hull.exterior.coords
        poly_object_mm = np.asarray(hull, dtype=np.float64)[:-1]
        if shapely.LinearRing(poly_object_mm).is_ccw is False:
            poly_object_mm = poly_object_mm[::-1].copy()
    return poly_object_mm


def configurations(count: int, reach_mm: float = 50.0) -> st.SearchStrategy[FloatArray]:
    """(count, 3) configurations x, y in [-reach, reach] mm, theta in [-pi, pi)."""
    row = st.tuples(
        st.floats(-reach_mm, reach_mm),
        st.floats(-reach_mm, reach_mm),
        st.floats(-math.pi, math.pi, exclude_max=True),
    )
    return st.lists(row, min_size=1, max_size=count).map(lambda rows: np.array(rows, dtype=np.float64))


pin_radii = st.one_of(st.just(0.0), st.floats(0.1, 5.0))


def assert_same_g(actual: FloatArray, expected: FloatArray) -> None:
    """Same infeasible set; finite values equal to rounding (two exact evaluations of one g)."""
    np.testing.assert_array_equal(np.isinf(actual), np.isinf(expected))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(actual[finite], expected[finite], rtol=1e-9, atol=1e-9)


def assert_g_equal(actual: FloatArray, expected: FloatArray, pin_radius: float) -> None:
    """Same infeasible set; finite values within the tolerance that fits the twin's geometry."""
    np.testing.assert_array_equal(np.isinf(actual), np.isinf(expected))
    finite_mask = np.isfinite(expected)
    if pin_radius == 0:
        np.testing.assert_allclose(actual[finite_mask], expected[finite_mask], rtol=REL_TOL_EXACT, atol=0)
    else:
        np.testing.assert_allclose(actual[finite_mask], expected[finite_mask], rtol=0, atol=ABS_TOL_BUFFER_MM)


# ---------------------------------------------------------------------------------------------------
# the compiled kernels against the twin


@settings(max_examples=150, deadline=None)
@given(polygon=star_polygons(), X=configurations(20), pin_radius=pin_radii)
def test_grasp_function_matches_twin(polygon: FloatArray, X: FloatArray, pin_radius: float) -> None:
    assert_g_equal(
        grasp_function(polygon, X, pin_radius), slow_grasp_function(polygon, X, pin_radius), pin_radius
    )


@settings(max_examples=150, deadline=None)
@given(polygon=star_polygons(), X=configurations(20), pin_radius=pin_radii)
def test_g_points_kernel_equals_grasp_function_exactly(
    polygon: FloatArray, X: FloatArray, pin_radius: float
) -> None:
    """The squeeze's kernel computes g in one pass, with the same operations: the same bits."""
    poly, configurations = np.ascontiguousarray(polygon, np.float64), np.ascontiguousarray(X, np.float64)
    np.testing.assert_array_equal(
        g_points_kernel(poly, configurations, pin_radius), grasp_function(polygon, X, pin_radius)
    )


@settings(max_examples=60, deadline=None)
@given(
    polygon=star_polygons(),
    xs=st.lists(st.floats(-50, 50), min_size=1, max_size=5),
    ys=st.lists(st.floats(-50, 50), min_size=1, max_size=5),
    thetas=st.lists(st.floats(-math.pi, math.pi), min_size=1, max_size=4),
    pin_radius=pin_radii,
)
def test_grasp_grid_matches_twin(
    polygon: FloatArray, xs: list[float], ys: list[float], thetas: list[float], pin_radius: float
) -> None:
    G = grasp_grid(polygon, xs, ys, thetas, pin_radius)
    assert G.shape == (len(xs), len(ys), len(thetas))
    X = np.array([(x, y, t) for x in xs for y in ys for t in thetas])
    expected = slow_grasp_function(polygon, X, pin_radius).reshape(G.shape)
    assert_g_equal(G, expected, pin_radius)


@pytest.mark.parametrize("pin_radius", [0.0, 2.0])
def test_infeasible_configurations_agree(pin_radius: float) -> None:
    """Axes that miss: beyond the object along x, along y, and both; grazing just inside still hits."""
    polygon = shapes.square(40.0)
    edge = 20.0 + pin_radius
    X = np.array(
        [
            [0.0, edge + 0.5, 0.0],  # x-axis passes above the object
            [-edge - 0.5, 0.0, 0.0],  # y-axis passes left of it
            [2 * edge, 2 * edge, 0.3],  # the turned square reaches 20 (cos 0.3 + sin 0.3) + rho
            [0.0, edge - 1e-3, 0.0],  # still crossing
            [100.0, -100.0, 1.0],
        ]
    )
    g = grasp_function(polygon, X, pin_radius)
    assert_g_equal(g, slow_grasp_function(polygon, X, pin_radius), pin_radius)
    assert np.isinf(g[[0, 1, 2, 4]]).all()
    assert np.isfinite(g[3])


def test_twin_buffer_is_fine_enough() -> None:
    """The tolerance above covers the twin's chord error on a disc."""
    r, rho = 10.0, 5.0
    chord_error = rho * (1 - math.cos(math.pi / (4 * QUAD_SEGS)))
    g = slow_grasp_function(shapes.disc(r), np.zeros((1, 3)), rho)
    assert abs(g[0] - 4 * (r + rho)) <= 4 * chord_error + 4 * r * (1 - math.cos(math.pi / 720))
    assert 4 * chord_error < ABS_TOL_BUFFER_MM


# ---------------------------------------------------------------------------------------------------
# invariances


@settings(max_examples=100, deadline=None)
@given(polygon=star_polygons(), X=configurations(20), pin_radius=pin_radii)
def test_quarter_turn_identity(polygon: FloatArray, X: FloatArray, pin_radius: float) -> None:
    """g(R90 (x, y), theta + pi/2) = g(x, y, theta) (SPEC §2)."""
    turned = np.stack([-X[:, 1], X[:, 0], X[:, 2] + math.pi / 2], axis=1)
    g = grasp_function(polygon, X, pin_radius)
    g_turned = grasp_function(polygon, turned, pin_radius)
    assert_same_g(g_turned, g)


@settings(max_examples=100, deadline=None)
@given(
    polygon=star_polygons(),
    X=configurations(20),
    pin_radius=pin_radii,
    shift=st.tuples(st.floats(-30, 30), st.floats(-30, 30)),
)
def test_translating_the_polygon_is_absorbed_by_the_configuration(
    polygon: FloatArray, X: FloatArray, pin_radius: float, shift: tuple[float, float]
) -> None:
    """R(theta) (p + t) + (x, y) = R(theta) p + ((x, y) + R(theta) t): the same placed object."""
    t = np.array(shift)
    moved = X.copy()
    for i, theta in enumerate(X[:, 2]):
        moved[i, :2] += rotation(theta) @ t
    g_shifted = grasp_function(polygon + t, X, pin_radius)
    g = grasp_function(polygon, moved, pin_radius)
    assert_same_g(g_shifted, g)


@settings(max_examples=100, deadline=None)
@given(
    polygon=star_polygons(),
    X=configurations(20),
    pin_radius=pin_radii,
    scale=st.floats(0.05, 20.0),
)
def test_scaling_scales_g(polygon: FloatArray, X: FloatArray, pin_radius: float, scale: float) -> None:
    """g(s p, (s x, s y, theta), s rho) = s g(p, X, rho)."""
    scaled_X = X * np.array([scale, scale, 1.0])
    g = grasp_function(polygon, X, pin_radius)
    g_scaled = grasp_function(scale * polygon, scaled_X, scale * pin_radius)
    assert_same_g(g_scaled, scale * g)


# ---------------------------------------------------------------------------------------------------
# closed forms


@pytest.mark.parametrize("r", [5.0, 20.0, 73.5])
@pytest.mark.parametrize("pin_radius", [0.0, 1.5])
def test_disc_at_its_centre(r: float, pin_radius: float) -> None:
    """g = 4 (r + rho) for any theta; the 720-gon's inscribed radius costs at most 1 - cos(pi/720)."""
    n = 720
    thetas = np.linspace(-math.pi, math.pi, 97)
    X = np.stack([np.zeros_like(thetas), np.zeros_like(thetas), thetas], axis=1)
    g = grasp_function(shapes.disc(r, n), X, pin_radius)
    expected = 4 * (r + pin_radius)
    np.testing.assert_allclose(g, expected, rtol=0, atol=4 * r * (1 - math.cos(math.pi / n)) + 1e-12)


@pytest.mark.parametrize("a", [10.0, 40.0])
def test_square_at_its_centre(a: float) -> None:
    polygon = shapes.square(a)
    g = grasp_function(polygon, [[0.0, 0.0, 0.0], [0.0, 0.0, math.pi / 4]])
    np.testing.assert_allclose(g, [2 * a, 2 * math.sqrt(2) * a], rtol=1e-12)


def test_square_with_pins() -> None:
    """Flat faces: each pin's centre stops rho off the face, so g = 2 a + 4 rho at theta = 0."""
    a, rho = 40.0, 3.0
    g = grasp_function(shapes.square(a), [[0.0, 0.0, 0.0], [0.0, 0.0, math.pi / 4]], rho)
    np.testing.assert_allclose(g, [2 * a + 4 * rho, 2 * math.sqrt(2) * a + 4 * rho], rtol=1e-12)


def test_axis_contacts_name_the_pins() -> None:
    """c1 on +x, c3 on -x, c2 on +y, c4 on -y, all shifted by the configuration."""
    polygon = shapes.rectangle(60.0, 30.0)
    x, y = 5.0, -2.0
    contacts = axis_contacts(polygon, [x, y, 0.0])
    np.testing.assert_allclose(
        [contacts.c1[0], contacts.c3[0], contacts.c2[0], contacts.c4[0]], [30 + x, -30 + x, 15 + y, -15 + y]
    )
    np.testing.assert_allclose(contacts.g, 2 * (30 + abs(x)) + 2 * (15 + abs(y)))


# ---------------------------------------------------------------------------------------------------
# input checks


@pytest.mark.parametrize("pin_radius", [-1.0, -1e-12, math.nan, math.inf])
def test_grasp_grid_rejects_bad_pin_radius(pin_radius: float) -> None:
    xs = np.linspace(-30, 30, 5)
    with pytest.raises(InvalidInputError, match="pin_radius"):
        grasp_grid(shapes.square(), xs, xs, np.zeros(2), pin_radius)


@pytest.mark.parametrize("pin_radius", [-1.0, math.nan])
def test_grasp_function_rejects_bad_pin_radius(pin_radius: float) -> None:
    with pytest.raises(InvalidInputError, match="pin_radius"):
        grasp_function(shapes.square(), [[0.0, 0.0, 0.0]], pin_radius)
