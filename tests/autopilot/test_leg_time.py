"""The leg-time model that chooses between hovering and the wing (autopilot/leg_time.py): its
kinematics against closed forms, its wind terms, the autopilot's choice, and its times against
flights in calm air."""
import dataclasses
import math

import pytest

from autopilot.config import autopilot_params
from autopilot.core import ALIGN_GRACE_S, ALIGN_RATE_DEGPS, ALIGN_RATE_TAU_S, Autopilot
from autopilot.fly import fly, hover_start_state
from autopilot.leg_time import NOSE_LAG_S, LegLimits, _ramp_time_s, hover_time_s, wing_time_s
from sitl.physics.vehicle import load_vehicle


def _limits(vehicle: str) -> LegLimits:
    """The autopilot's limits for the model, home at the ground's level (the wing's floor 15 m up)."""
    return Autopilot(load_vehicle(vehicle)).leg_limits()


def test_the_ramp_is_the_closed_form_trapezoid_and_triangle():
    a = 2.0
    # long enough to cruise: 0 -> 10 m/s in 5 s (25 m), 10 -> 2 in 4 s (24 m), 51 m at 10 m/s
    assert _ramp_time_s(a, 100.0, 0.0, 10.0, 2.0) == pytest.approx(5.0 + 4.0 + 51.0 / 10.0)
    # too short: a triangle whose peak v satisfies (v^2 - 0)/2a + (v^2 - 4)/2a = 20
    v = math.sqrt((2 * a * 20.0 + 4.0) / 2.0)
    assert _ramp_time_s(a, 20.0, 0.0, 10.0, 2.0) == pytest.approx(v / a + (v - 2.0) / a)
    # shorter than the one ramp from 0 to the end's 8 m/s (16 m): that ramp cut short
    assert _ramp_time_s(a, 9.0, 0.0, 10.0, 8.0) == pytest.approx(math.sqrt(2 * a * 9.0) / a)
    # the triangle meets the trapezoid where the cruise is just reached
    d = (100.0 + 96.0) / (2 * a)
    assert _ramp_time_s(a, d, 0.0, 10.0, 2.0) == pytest.approx(_ramp_time_s(a, d + 1e-9, 0.0, 10.0, 2.0))


def test_hovering_goes_at_the_axial_speed_along_the_way_faster_down_the_wind():
    lim = _limits("hybrid_plane")
    va = lim.axial_speed_mps
    assert hover_time_s(lim, 90.0, 0.0, 0.0) == pytest.approx(90.0 / va)
    assert hover_time_s(lim, 90.0, 0.0, -5.0) == pytest.approx(90.0 / va)           # head wind: the same
    # down a 5 m/s wind the air carries it at 8 m/s from the start, braked at 1 m/s^2 to 3 m/s at the
    # end (27.5 m); a leg shorter than that is braked all the way
    assert hover_time_s(lim, 90.0, 0.0, 5.0) == pytest.approx(5.0 + (90.0 - 27.5) / 8.0)
    assert hover_time_s(lim, 15.0, 0.0, 5.0) == pytest.approx(8.0 - math.sqrt(64.0 - 30.0))
    assert hover_time_s(lim, 40.0, 30.0, 0.0) == pytest.approx(50.0 / va)           # the 3-D way
    assert hover_time_s(lim, 0.0, -12.0, 4.0) == pytest.approx(12.0 / va)


def test_the_wing_pays_for_its_alignment_the_fin_and_a_climb_to_its_floor():
    lim = _limits("hybrid_plane")
    assert NOSE_LAG_S == ALIGN_RATE_TAU_S                 # the nose lags the reference by the guidance's
    calm = dict(wind_along_mps=0.0, wind_cross_mps=0.0, wind_speed_mps=0.0, off_wind_rad=0.0)
    ahead = wing_time_s(lim, 300.0, -30.0, -30.0, 0.0, **calm)
    # the cruise: 13 m/s reached in 13 s (84.5 m), braked to 3 m/s (80 m), 115.5 m at 13 m/s, 20 m hovered
    assert ahead == pytest.approx(13.0 + 10.0 + 115.5 / 13.0 + 20.0 / 3.0)
    assert wing_time_s(lim, 300.0, -30.0, -30.0, math.pi / 2, **calm) == pytest.approx(
        ahead + 90.0 / ALIGN_RATE_DEGPS + NOSE_LAG_S)
    # the quadplane weathervanes: a target off the wind's heading waits the departure's grace too
    windy = dict(wind_along_mps=0.0, wind_cross_mps=-4.0, wind_speed_mps=4.0, off_wind_rad=-math.pi / 2)
    assert wing_time_s(lim, 300.0, -30.0, -30.0, math.pi / 2, **windy) - wing_time_s(
        lim, 300.0, -30.0, -30.0, 0.0, **windy) == pytest.approx(90.0 / ALIGN_RATE_DEGPS + NOSE_LAG_S + ALIGN_GRACE_S)
    # a leg at 10 m climbs to the wing's 15 m first and comes down hovering (5 m each way)
    low = wing_time_s(lim, 300.0, -10.0, -10.0, 0.0, **calm)
    assert low == pytest.approx(5.0 / 3.0 + ahead - 20.0 / 3.0 + math.hypot(20.0 / 3.0, 5.0 / 3.0))
    # on the wing already, at the cruise's ground speed: no alignment, no ramp up
    assert wing_time_s(lim, 300.0, -30.0, -30.0, math.pi / 2, ground_speed_mps=13.0, on_the_wing=True,
                       **calm) == pytest.approx(10.0 + (280.0 - 80.0) / 13.0 + 20.0 / 3.0)


def test_the_wing_in_wind_crabs_rises_with_a_head_wind_and_runs_down_a_tail_wind():
    lim = _limits("hybrid_plane")
    kw = dict(wind_speed_mps=6.0, off_wind_rad=0.0)
    calm = wing_time_s(lim, 500.0, -30.0, -30.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    cross = wing_time_s(lim, 500.0, -30.0, -30.0, 0.0, 0.0, 6.0, **kw)
    head = wing_time_s(lim, 500.0, -30.0, -30.0, 0.0, -6.0, 0.0, **kw)
    tail = wing_time_s(lim, 500.0, -30.0, -30.0, 0.0, 6.0, 0.0, **kw)
    assert tail < calm < cross < head
    # into a 6 m/s head wind the cruise rises by half of it: 16 m/s of air, 10 over the ground
    g = 16.0 - 6.0
    assert head == pytest.approx(g / 1.0 + (g - 3.0) / 1.0 + (480.0 - g * g / 2 - (g * g - 9.0) / 2) / g + 20.0 / 3.0)
    # a cross wind beyond the crab's asin 0.9 still makes ground (the guidance's crab limit)
    assert math.isfinite(wing_time_s(lim, 500.0, -30.0, -30.0, 0.0, 0.0, 14.0, 14.0, 0.0))
    # a head wind the wing cannot outrun by more than the hover does: hover
    slow = dataclasses.replace(lim, max_airspeed_mps=9.0, cruise_airspeed_mps=9.0, headwind_speed_gain=0.0)
    assert wing_time_s(slow, 500.0, -30.0, -30.0, 0.0, -6.5, 0.0, 6.5, 0.0) == math.inf


@pytest.mark.parametrize("vehicle, calm_break_even_m", [("hybrid_plane", (60.0, 90.0)),
                                                         ("hybrid_quadrotor", (40.0, 70.0))])
def test_the_autopilot_hovers_the_legs_the_model_finds_faster(vehicle, calm_break_even_m):
    """From a hover at 30 m in calm air, a target abeam: hovered below the model's break-even and
    flown on the wing above it (the vehicle file's ``hover_leg_max_m`` floor set to 0); down a
    strong tail wind the hover's break-even grows, so the longer leg is hovered too."""
    v = load_vehicle(vehicle)
    p = dataclasses.replace(autopilot_params(v), hover_leg_max_m=0.0)
    ap = Autopilot(v, home_ned_m=(0.0, 0.0, 0.0), params=p)
    x, u = hover_start_state(v, ap, (0.0, 0.0, -30.0))
    ap.update(v.truth(0.0, x, u))
    ap.arm(force=True)
    lo, hi = calm_break_even_m
    for dist, hover in ((lo, True), (hi, False)):
        ap.target = [0.0, dist, -30.0]
        assert ap._hover_faster(ap._last.position_ned_m, dist) is hover, dist
    ap._wind = [0.0, 7.0]                     # the air going east: the target downwind
    ap.target = [0.0, hi, -30.0]
    assert ap._hover_faster(ap._last.position_ned_m, hi) is True


def _flown_s(vehicle: str, dist: float, bearing_deg: float, hover: bool) -> float:
    """The arrival time (s) of a calm-air leg from a hover at 30 m, flown hovering or on the wing."""
    v = load_vehicle(vehicle)
    p = dataclasses.replace(autopilot_params(v), leg_choice=1 if hover else 2)
    ap = Autopilot(v, home_ned_m=(0.0, 0.0, 0.0), params=p)
    b = math.radians(bearing_deg)
    f = fly(vehicle, (0.0, 0.0, -30.0), [(dist * math.cos(b), dist * math.sin(b), -30.0)], autopilot=ap,
            duration_s=150.0)
    assert f.crashed is None
    assert ("forward" in f.phases or "depart" in f.phases) is not hover
    return f.metrics["flight_time_s"] - 3.0               # (less the 3 s settle the flight waits)


@pytest.mark.parametrize("vehicle, dist, bearing", [("hybrid_plane", 80.0, 90.0), ("hybrid_plane", 200.0, 90.0),
                                                    ("hybrid_quadrotor", 50.0, 90.0), ("hybrid_quadrotor", 60.0, 0.0)])
def test_the_model_times_calm_air_legs_as_flown(vehicle, dist, bearing):
    """Flown both ways, calm air: the wing within 10 % of the model, the hover within 25 % (the
    axial speed is the carrot's; the LQRs' position error adds to it or lags it: the quadplane
    hovered at 3.3-3.5 m/s, the tail-sitter at 2.7-3.1 m/s, their axial speed 3)."""
    lim = _limits(vehicle)
    b = math.radians(bearing)
    wing = wing_time_s(lim, dist, -30.0, -30.0, b, 0.0, 0.0, 0.0, 0.0)
    hover = hover_time_s(lim, dist, 0.0, 0.0)
    flown_wing = _flown_s(vehicle, dist, bearing, hover=False)
    flown_hover = _flown_s(vehicle, dist, bearing, hover=True)
    print(f"{vehicle} {dist:.0f} m at {bearing:.0f} deg: wing {flown_wing:.1f} s (model {wing:.1f}), "
          f"hover {flown_hover:.1f} s (model {hover:.1f})")
    assert flown_wing == pytest.approx(wing, rel=0.10)
    assert flown_hover == pytest.approx(hover, rel=0.25)


def test_leg_choice_overrules_the_model():
    """GUID_LEG_MODE 1 hovers every leg, 2 flies every leg on the wing; 0 is the model's choice."""
    ap = Autopilot(load_vehicle("hybrid_plane"))
    x, u = hover_start_state(ap.vehicle, ap, (0.0, 0.0, -30.0))
    ap.update(ap.vehicle.truth(0.0, x, u))
    ap.target = [0.0, 400.0, -30.0]
    pos = ap._last.position_ned_m
    assert ap._hover_faster(pos, 400.0) is False
    assert ap.set_parameter("GUID_LEG_MODE", 1).accepted and ap._hover_faster(pos, 400.0) is True
    ap.target = [0.0, 30.0, -30.0]
    assert ap.set_parameter("GUID_LEG_MODE", 2).accepted and ap._hover_faster(pos, 30.0) is False
    assert ap.set_parameter("GUID_LEG_MODE", 0).accepted and ap._hover_faster(pos, 30.0) is True
    assert not ap.set_parameter("GUID_LEG_MODE", 3).accepted
