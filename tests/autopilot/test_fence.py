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


# ---------------------------------------------------------------------- the core's enforcement
import numpy as np  # noqa: E402

from autopilot.api import Mode  # noqa: E402
from autopilot.core import Autopilot  # noqa: E402
from autopilot.fly import fly  # noqa: E402
from autopilot.mission import MissionItem as MI  # noqa: E402
from sitl.physics.vehicle import load_vehicle  # noqa: E402

BOX = Polygon(((-15, -15), (-15, 15), (15, 15), (15, -15)))


def _resting(name="hybrid_quadrotor"):
    v = load_vehicle(name)
    ap = Autopilot(v)
    ap.update(v.truth(0.0, v.resting_state(), np.zeros(v.nu)))
    return ap


def test_targets_outside_the_fence_are_denied_while_it_is_enabled():
    ap = _resting()
    assert ap.set_fence(Fence((BOX,))).accepted
    assert ap.arm().accepted and ap.takeoff(10.0).accepted
    assert ap.goto(40.0, 0.0, -10.0).accepted            # FENCE_ENABLE 0: not checked
    assert ap.set_parameter("FENCE_ENABLE", 1).accepted
    st = ap.fence_status()
    assert st.present and st.enabled and not st.breached
    r = ap.goto(40.0, 0.0, -10.0)
    assert r.denied and "outside the inclusion polygon" in r.reason
    r = ap.goto(14.0, 0.0, -10.0)                        # inside, but within FENCE_MARGIN (2 m)
    assert r.denied and "FENCE_MARGIN" in r.reason
    assert ap.goto(12.0, 0.0, -10.0).accepted
    assert ap.set_parameter("FENCE_MARGIN", 0.5).accepted and ap.goto(14.0, 0.0, -10.0).accepted
    r = ap.goto(0.0, 0.0, -120.0)                        # above FENCE_ALT_MAX (100 m)
    assert r.denied and "ceiling" in r.reason
    # pos+vel setpoints and mission items too; a mission RTL or land is not checked
    assert ap.set_velocity(0.0, 1.0, 0.0, position_ned=(0.0, 16.0, -10.0)).denied
    assert ap.set_mission([MI(1, "waypoint", 30.0, 0.0, -10.0)]).denied
    assert ap.set_mission([MI(1, "waypoint", 5.0, 0.0, -10.0), MI(2, "rtl")]).accepted
    # an exclusion zone inside
    assert ap.set_fence(Fence((BOX, Circle(5.0, 5.0, 3.0, inclusion=False)))).accepted
    assert ap.goto(5.0, 6.0, -10.0).denied and ap.goto(-5.0, -5.0, -10.0).accepted


def test_rtl_goes_to_the_nearest_rally_point_below_the_ceiling():
    ap = _resting()
    assert ap.rtl_target()[3] is False
    assert ap.set_rally([RallyPoint(100.0, 0.0, 20.0), RallyPoint(-8.0, 6.0)]).accepted
    n, e, d, rally = ap.rtl_target()
    assert rally and (n, e) == (-8.0, 6.0) and d == pytest.approx(-5.0)    # its own altitude: none, TGT_MIN_ALT
    assert ap.set_rally([RallyPoint(10.0, 0.0, 150.0)]).accepted
    assert ap.rtl_target()[2] == pytest.approx(-150.0)
    assert ap.set_parameter("FENCE_ENABLE", 1).accepted
    assert ap.rtl_target()[2] == pytest.approx(-98.0)      # FENCE_ALT_MAX 100 less FENCE_MARGIN 2
    assert not ap.set_rally([RallyPoint(float("nan"), 0.0)]).accepted


def test_a_breach_is_reported_once_and_rtl_flies_to_the_rally_point():
    """A velocity setpoint pushes the tail-sitter across the fence: one message, RTL to the rally
    point (not home) and a landing there."""
    v = load_vehicle("hybrid_quadrotor")
    ap = Autopilot(v, home_ned_m=(0.0, 0.0, 0.0))
    ap.set_fence(Fence((BOX,)))
    ap.set_rally([RallyPoint(6.0, 6.0, 12.0)])
    ap.set_parameter("FENCE_ENABLE", 1)
    texts, seen = [], {}

    def script(t, ap, truth):
        texts.extend(txt for _, txt in ap.status().messages)
        if ap.mode in (Mode.GUIDED, Mode.QHOVER) and not ap.fence_status().breach_count:
            ap.set_velocity(2.5, 0.0, 0.0)
        if ap.fence_status().breached and "pos" not in seen:
            seen["pos"] = truth.position_ned_m.copy()
            seen["mode"] = ap.mode
        return not ap.armed

    f = fly("hybrid_quadrotor", [0.0, 0.0, -12.0], [], duration_s=60.0, autopilot=ap, script=script)
    assert f.crashed is None
    assert seen["mode"] == Mode.RTL and 15.0 <= seen["pos"][0] < 16.5
    breach = [t for t in texts if "Fence" in t and "breached" in t]
    assert breach == ["Fence failsafe: breached, outside the inclusion polygon, RTL"], texts
    assert any("rally point" in t for t in texts) and any("Fence breach cleared" in t for t in texts)
    st = ap.fence_status()
    assert st.breach_count == 1 and st.breach_type == BREACH_BOUNDARY and not st.breached
    end = f.x[-1]
    assert not ap.armed and math.hypot(end[0] - 6.0, end[1] - 6.0) < 1.5


def test_arming_outside_the_enabled_fence_is_refused():
    ap = _resting()
    assert ap.set_fence(Fence((Polygon(((10, 10), (10, 20), (20, 20), (20, 10))),))).accepted
    assert ap.set_parameter("FENCE_ENABLE", 1).accepted
    r = ap.arm()
    assert not r.accepted and "outside the inclusion polygon" in r.reason
    assert ap.set_parameter("FENCE_ENABLE", 0).accepted and ap.arm().accepted


# ---------------------------------------------------------------------- FENCE_TYPE, FENCE_RADIUS, auto-enable, return point
def test_fence_type_selects_the_limits_and_fence_radius_is_a_circle_about_home():
    ap = _resting()
    ap.set_fence(Fence((BOX,)))
    assert ap.set_parameter("FENCE_ENABLE", 1).accepted
    assert ap.p.fence_type == 13                         # ceiling, zones, floor (the limits before FENCE_TYPE)
    assert ap.arm().accepted and ap.takeoff(10.0).accepted
    assert ap.goto(40.0, 0.0, -10.0).denied              # the uploaded polygon (bit 4)
    assert ap.set_parameter("FENCE_TYPE", 1).accepted    # the ceiling only: the polygon is not enforced
    assert ap.goto(40.0, 0.0, -10.0).accepted
    assert ap.goto(0.0, 0.0, -120.0).denied
    assert ap.set_parameter("FENCE_TYPE", 2).accepted    # the circle about home only, FENCE_RADIUS 300 m
    assert ap.goto(0.0, 0.0, -120.0).accepted and ap.goto(250.0, 0.0, -10.0).accepted
    r = ap.goto(299.0, 0.0, -10.0)                       # within FENCE_MARGIN of the circle
    assert r.denied and "outside the inclusion circle" in r.reason
    assert ap.set_parameter("FENCE_RADIUS", 50.0).accepted
    assert ap.goto(60.0, 0.0, -10.0).denied and ap.goto(0.0, 40.0, -10.0).accepted
    assert ap.set_parameter("FENCE_TYPE", 0).accepted    # no limit at all
    assert ap.goto(500.0, 0.0, -300.0).accepted
    assert not ap.set_parameter("FENCE_TYPE", 16).accepted and not ap.set_parameter("FENCE_RADIUS", 0.0).accepted


def test_fence_autoenable_1_enables_after_take_off_and_disables_on_landing():
    """FENCE_AUTOENABLE 1 (ArduPlane): the fence is enforced from the end of the take-off until the
    landing starts; FENCE_ENABLE stays 0; outside the fence the pre-arm check refuses arming."""
    v = load_vehicle("hybrid_quadrotor")
    ap = Autopilot(v)
    ap.set_fence(Fence((BOX,)))
    assert ap.set_parameter("FENCE_AUTOENABLE", 1).accepted
    texts, seen = [], []

    def script(t, ap, truth):
        texts.extend(txt for _, txt in ap.status().messages)
        seen.append((round(t, 2), ap.phase, ap.fence_enabled()))
        if t < 0.05:
            assert ap.fence_status().present and not ap.fence_status().enabled
            assert ap.arm().accepted and ap.takeoff(8.0).accepted
        elif ap.phase == "hold" and ap.mode == Mode.QHOVER and not any("landing" in x for x in texts):
            assert ap.goto(40.0, 0.0, -8.0).denied      # enforced now
            assert ap.land().accepted
        return not ap.armed and t > 1.0

    f = fly("hybrid_quadrotor", [0.0, 0.0, 0.0], [], on_ground=True, duration_s=60.0, autopilot=ap, script=script)
    assert f.crashed is None and not ap.armed
    assert any(t.startswith("Fence enabled (FENCE_AUTOENABLE 1") for t in texts), texts
    assert any(t.startswith("Fence disabled (FENCE_AUTOENABLE 1: landing)") for t in texts), texts
    assert [e for _, ph, e in seen if ph == "takeoff"] and not any(e for _, ph, e in seen if ph == "takeoff")
    assert not ap.fence_enabled() and ap.p.fence_enable == 0
    # pre-arm: outside the fence it will enable, arming is refused (and SYS_STATUS shows it)
    ap2 = _resting()
    ap2.set_fence(Fence((Polygon(((10, 10), (10, 20), (20, 20), (20, 10))),)))
    ap2.set_parameter("FENCE_AUTOENABLE", 1)
    assert "FENCE_AUTOENABLE 1" in ap2.prearm_failure() and not ap2.arm().accepted
    ap2.set_parameter("FENCE_AUTOENABLE", 0)
    assert ap2.prearm_failure() is None and ap2.arm().accepted


def test_fence_autoenable_3_enforces_while_armed():
    ap = _resting()
    ap.set_fence(Fence((BOX,)))
    ap.set_parameter("FENCE_AUTOENABLE", 3)
    assert not ap.fence_enabled()
    assert ap.arm().accepted and ap.fence_enabled()
    assert ap.disarm().accepted and not ap.fence_enabled()


def test_the_guided_breach_action_flies_to_the_return_point_and_hovers_there():
    """FENCE_ACTION 6 (ArduPlane's GUIDED): a breach flies to the uploaded return point at
    FENCE_RET_ALT in GUIDED, and the vehicle hovers there (RTL does not use the return point)."""
    v = load_vehicle("hybrid_quadrotor")
    ap = Autopilot(v, home_ned_m=(0.0, 0.0, 0.0))
    ap.set_fence(Fence((BOX,), return_point=(-5.0, 4.0)))
    for name, value in (("FENCE_ENABLE", 1), ("FENCE_ACTION", 6), ("FENCE_RET_ALT", 14.0)):
        assert ap.set_parameter(name, value).accepted
    assert ap.fence_return_point() == (-5.0, 4.0, -14.0)
    assert ap.rtl_target()[:2] == (0.0, 0.0)
    texts = []

    def script(t, ap, truth):
        texts.extend(txt for _, txt in ap.status().messages)
        if ap.mode in (Mode.GUIDED, Mode.QHOVER) and not ap.fence_status().breach_count:
            ap.set_velocity(2.5, 0.0, 0.0)
        return False

    f = fly("hybrid_quadrotor", [0.0, 0.0, -12.0], [], duration_s=45.0, autopilot=ap, script=script)
    assert f.crashed is None and ap.armed and ap.mode == Mode.GUIDED
    assert "Fence failsafe: breached, outside the inclusion polygon, guided to the return point" in texts, texts
    end = f.x[-1]
    print(f"\nguided to the return point: ends at {end[0]:.2f}, {end[1]:.2f}, {-end[2]:.2f} m")
    assert math.hypot(end[0] + 5.0, end[1] - 4.0) < 0.5 and abs(-end[2] - 14.0) < 0.5
    # without an uploaded return point: the middle of the inclusion zone; the altitude midway between
    # floor and ceiling
    ap.set_fence(Fence((Polygon(((10, 10), (10, 30), (40, 30), (40, 10))),)))
    ap.set_parameter("FENCE_RET_ALT", 0.0)
    assert ap.fence_return_point() == (25.0, 20.0, -50.0)
    # FENCE_RET_RALLY 1: the nearest rally point, at its altitude (none: the return altitude)
    ap.set_rally([RallyPoint(30.0, 20.0, 18.0), RallyPoint(-100.0, 0.0)])
    assert ap.fence_return_point() == (25.0, 20.0, -50.0)
    assert ap.set_parameter("FENCE_RET_RALLY", 1).accepted
    assert ap.fence_return_point() == (30.0, 20.0, -18.0)      # the vehicle ended near (-5, 4)
    ap.set_rally([RallyPoint(-100.0, 0.0)])
    assert ap.fence_return_point() == (-100.0, 0.0, -50.0)


def test_a_fence_set_on_the_core_downloads_as_it_is():
    """The MAVLink face's FENCE download of a fence set on the core directly (not uploaded) lists its
    zones and return point, not an empty list."""
    from types import SimpleNamespace
    from autopilot.mavlink.mission_protocol import MissionProtocol, translate_fence
    from sitl.geodesy import FlatEarth
    ap = _resting()
    fence = Fence((BOX, Circle(3.0, 4.0, 2.5, inclusion=False)), return_point=(1.0, -2.0))
    assert ap.set_fence(fence).accepted
    geo = FlatEarth(-35.0, 149.0, 584.0)
    face = SimpleNamespace(ap=ap, geo=geo, home=geo.home)
    mp = MissionProtocol(face, home_item=True)
    items = mp._download_items(1)                        # MAV_MISSION_TYPE_FENCE
    assert len(items) == 4 + 1 + 1
    back = translate_fence(items, geo, geo.home)
    assert back.return_point == pytest.approx((1.0, -2.0), abs=1e-6)
    assert [type(z).__name__ for z in back.zones] == ["Polygon", "Circle"]
    assert np.allclose(back.zones[0].vertices, BOX.vertices, atol=1e-6) and back.zones[1].radius == 2.5
    assert not back.zones[1].inclusion
    ap.set_rally([RallyPoint(5.0, 5.0, 20.0)])
    rally = mp._download_items(2)                        # MAV_MISSION_TYPE_RALLY
    assert len(rally) == 1 and rally[0].z == 20.0
