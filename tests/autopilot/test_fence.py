"""Geofence geometry (autopilot.fence): analytic cases for polygons (convex and concave), circles,
exclusion zones, the altitude limits and the margin; the nearest rally point."""
from __future__ import annotations

import math

import pytest

from autopilot.fence import (BREACH_BOUNDARY, BREACH_MAXALT, BREACH_MINALT, Circle, Fence, Polygon, RallyPoint,
                             nearest_rally)

SQUARE = Polygon(((0, 0), (0, 100), (100, 100), (100, 0)))
# a U (concave): the notch 40..60 east, north of 30 m, is outside
U = Polygon(((0, 0), (0, 100), (100, 100), (100, 60), (30, 60), (30, 40), (100, 40), (100, 0)))


def test_point_in_convex_polygon_and_distance():
    assert SQUARE.contains(50, 50) and not SQUARE.contains(150, 50) and not SQUARE.contains(-1, 50)
    assert SQUARE.signed_distance(50, 50) == pytest.approx(50.0)
    assert SQUARE.signed_distance(10, 50) == pytest.approx(10.0)
    assert SQUARE.signed_distance(110, 50) == pytest.approx(-10.0)
    # beyond a corner: the distance to the vertex
    assert SQUARE.signed_distance(103, 104) == pytest.approx(-5.0)
    # the winding does not matter
    rev = Polygon(tuple(reversed(SQUARE.vertices)))
    assert rev.signed_distance(10, 50) == pytest.approx(10.0)


def test_point_in_concave_polygon():
    assert U.contains(80, 20) and U.contains(80, 80) and U.contains(10, 50)
    assert not U.contains(80, 50)                       # in the notch
    assert U.signed_distance(80, 50) == pytest.approx(-10.0)   # 10 m from the notch's sides
    assert U.signed_distance(20, 50) == pytest.approx(10.0)    # 10 m below the notch's bottom
    assert U.signed_distance(65, 20) == pytest.approx(20.0)    # 20 m from the east edge and from the notch


def test_polygon_needs_three_vertices():
    with pytest.raises(ValueError):
        Polygon(((0, 0), (1, 1)))
    with pytest.raises(ValueError):
        Circle(0, 0, 0.0)


def test_circle():
    c = Circle(10.0, -20.0, 50.0)
    assert c.contains(10, 20) and not c.contains(10, 40)
    assert c.signed_distance(10.0, 10.0) == pytest.approx(20.0)
    assert c.signed_distance(70.0, -20.0) == pytest.approx(-10.0)


def test_fence_inclusion_exclusion_altitude_and_margin():
    f = Fence((SQUARE, Circle(50, 50, 10, inclusion=False)), alt_max_m=60.0, alt_min_m=5.0, home_down_m=0.0)
    assert not f.breached((20, 20, -30))
    assert f.distance_to_breach((20, 20, -30)) == pytest.approx(20.0)
    # within the margin of the edge: a breach with the margin, not without
    assert not f.breached((2, 50, -30)) and f.breached((2, 50, -30), margin=3.0)
    assert f.breaches((-5, 50, -30)) == [(BREACH_BOUNDARY, "outside the inclusion polygon")]
    assert f.breaches((52, 50, -30)) == [(BREACH_BOUNDARY, "inside the exclusion circle")]
    assert f.distance_to_breach((50, 65, -30)) == pytest.approx(5.0)   # 5 m from the exclusion circle
    assert [k for k, _ in f.breaches((20, 20, -70))] == [BREACH_MAXALT]
    assert [k for k, _ in f.breaches((20, 20, -2))] == [BREACH_MINALT]
    assert f.distance_to_breach((20, 20, -58)) == pytest.approx(2.0)
    # altitudes from home's down coordinate
    g = f.with_limits(60.0, None, -10.0)
    assert not g.breached((20, 20, -65)) and g.breached((20, 20, -75))
    assert Fence().distance_to_breach((1e4, 0, -1e3)) == math.inf


def test_two_inclusion_zones_intersect():
    f = Fence((SQUARE, Circle(0, 0, 60)))
    assert not f.breached((20, 20, 0))
    assert f.breached((80, 80, 0))      # inside the square, outside the circle


def test_nearest_rally():
    pts = [RallyPoint(100, 0, 20.0), RallyPoint(-30, 40), RallyPoint(0, -200)]
    assert nearest_rally(pts, (60, 0, -10)) is pts[0]
    assert nearest_rally(pts, (0, 10, -10)) is pts[1]
    assert nearest_rally([], (0, 0, 0)) is None
