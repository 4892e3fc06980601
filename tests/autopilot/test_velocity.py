"""Velocity and yaw setpoints of the core (``Autopilot.set_velocity``, ``set_heading``), flown
headless on the plant: the hold point moves at the commanded velocity, the vehicle follows it at
that speed, and holds where it is once the commands stop (``VELOCITY_TIMEOUT_S``, as ArduPilot's
GUID_TIMEOUT); yaw and yaw rate turn the hover heading; limits are clamped and said."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.core import VELOCITY_TIMEOUT_S, YAW_RATE_MAX_DEGPS
from autopilot.fly import fly
from autopilot.guidance import wing_heading, wrap_pi
from tests.autopilot.flight_record import arrays, recorded_script

START = [0.0, 0.0, -10.0]


def _stream(command, t_on, t_off, rate_hz=10.0):
    """A flight script sending ``command(ap)`` at ``rate_hz`` from ``t_on`` to ``t_off`` (s), recording
    the autopilot's messages and every step's time, position, velocity and heading."""
    return recorded_script([(t_on, t_off, command)], rate_hz)



@pytest.mark.parametrize("name", ["hybrid_quadrotor", "hybrid_plane"])
def test_velocity_setpoint_flies_north_then_holds(name):
    script, rec = _stream(lambda ap: ap.set_velocity(2.0, 0.0, 0.0), 2.0, 12.0)
    f = fly(name, START, [], duration_s=22.0, script=script)
    t, pos, vel, _ = arrays(rec)
    assert f.crashed is None and all(r.accepted for r in rec["results"])
    steady = (t >= 7.0) & (t < 12.0)
    vn = vel[steady, 0]
    moved = pos[steady][-1] - pos[steady][0]
    print(f"\n{name}: north speed {vn.mean():.3f} m/s (min {vn.min():.3f}, max {vn.max():.3f}) over 7-12 s, "
          f"{moved[0]:.2f} m in {t[steady][-1] - t[steady][0]:.2f} s; east/down drift "
          f"{np.abs(pos[steady, 1]).max():.2f} / {np.abs(pos[steady, 2] + 10).max():.2f} m")
    assert vn.mean() == pytest.approx(2.0, abs=0.1) and vn.min() > 1.7 and vn.max() < 2.3
    assert moved[0] == pytest.approx(2.0 * (t[steady][-1] - t[steady][0]), abs=0.5)
    assert np.abs(pos[steady, 1]).max() < 1.0 and np.abs(pos[steady, 2] + 10.0).max() < 0.5
    # the last command at ~11.9 s; it is flown for VELOCITY_TIMEOUT_S, then the vehicle stops and holds
    assert any("velocity setpoint timed out" in m for m in rec["msgs"])
    late = t >= 11.9 + VELOCITY_TIMEOUT_S + 4.0
    assert np.abs(vel[late]).max() < 0.15
    # (held: the hold's integral of the position error still brings it back the 0.3 m it stopped
    # past its point, the tail-sitter's at GUID_HOLD_ITIME 5 s within this window)
    assert np.ptp(pos[late, 0]) < 0.35 and f.modes[-1] == "GUIDED" and f.phases[-1] == "hold"


def test_yaw_and_yaw_rate_turn_the_hover_heading():
    # a heading of 60 deg while flying north at 1 m/s
    script, rec = _stream(lambda ap: ap.set_velocity(1.0, 0.0, 0.0, yaw_rad=math.radians(60.0)), 1.0, 8.0)
    fly("hybrid_quadrotor", START, [], duration_s=10.0, script=script)
    t, pos, vel, psi = arrays(rec)
    print(f"\nyaw 60 deg: heading {math.degrees(psi[-1]):.1f} deg at {t[-1]:.0f} s")
    assert abs(math.degrees(wrap_pi(psi[-1] - math.radians(60.0)))) < 3.0
    assert vel[t > 6.0, 0].mean() == pytest.approx(1.0, abs=0.1)
    # a yaw rate of 10 deg/s sent for 2 s (1.0-2.9 s), hovering: flown until VELOCITY_TIMEOUT_S after
    # the last one (as ArduPilot's GUID_TIMEOUT), 49 deg in all, then the heading is kept
    script, rec = _stream(lambda ap: ap.set_velocity(0.0, 0.0, 0.0, yaw_rate_radps=math.radians(10.0)), 1.0, 3.0)
    fly("hybrid_quadrotor", START, [], duration_s=12.0, script=script)
    t, pos, vel, psi = arrays(rec)
    turned = math.degrees(wrap_pi(psi[-1] - psi[0]))
    print(f"yaw rate 10 deg/s: turned {turned:.1f} deg, held within {np.abs(pos[:, :2]).max():.2f} m")
    assert turned == pytest.approx(10.0 * (1.9 + VELOCITY_TIMEOUT_S), abs=3.0)
    assert abs(math.degrees(wrap_pi(psi[-1] - psi[t >= 10.0][0]))) < 1.0
    assert np.abs(pos[:, :2]).max() < 0.5


def test_limits_are_clamped_and_said_once_a_second():
    script, rec = _stream(lambda ap: ap.set_velocity(10.0, 0.0, -5.0, yaw_rate_radps=2.0), 1.0, 9.0)
    f = fly("hybrid_quadrotor", START, [], duration_s=9.0, script=script)
    t, pos, vel, _ = arrays(rec)
    said = [m for m in rec["msgs"] if "clamped" in m]
    late = t > 6.0
    print(f"\nclamped: {said[0]!r} x{len(said)}; horizontal / climb speed after 6 s "
          f"{np.hypot(vel[late, 0], vel[late, 1]).mean():.2f} / {-vel[late, 2].mean():.2f} m/s, largest "
          f"{np.hypot(vel[:, 0], vel[:, 1]).max():.2f} / {-vel[:, 2].min():.2f} m/s")
    assert f.crashed is None and all(r.accepted for r in rec["results"])
    assert "Q_WP_SPEED" in said[0] and "Q_WP_SPEED_UP" in said[0] and f"{YAW_RATE_MAX_DEGPS:g} deg/s" in said[0]
    assert 7 <= len(said) <= 9                     # 80 commands in 8 s: one message a second
    assert np.hypot(vel[late, 0], vel[late, 1]).mean() == pytest.approx(3.0, abs=0.15)
    assert -vel[late, 2].mean() == pytest.approx(2.0, abs=0.15)
    # (the peak: the start of the climb and the 20 deg/s turn together)
    assert np.hypot(vel[:, 0], vel[:, 1]).max() < 3.8 and -vel[:, 2].min() < 2.3


def test_refusals_and_a_goto_ends_the_velocity():
    seen = {}

    def script(t, ap, tr):
        if "first" not in seen:
            seen["first"] = (ap.set_velocity(float("nan"), 0.0, 0.0), ap.set_velocity(1.0, 0.0, 0.0, yaw_rad=math.inf),
                             ap.set_heading(yaw_rate_radps=float("nan")))
            seen["ok"] = ap.set_velocity(1.0, 0.0, 0.0)
        elif t >= 2.0 and "goto" not in seen:
            seen["goto"] = ap.goto(0.0, 0.0, -10.0)
            seen["vel_after_goto"] = ap._vel
        return False
    fly("hybrid_quadrotor", START, [], duration_s=2.5, script=script)
    assert all(not r.accepted and r.denied for r in seen["first"])
    assert seen["ok"].accepted and seen["goto"].accepted and seen["vel_after_goto"] is None


def test_velocity_refused_on_the_ground():
    got = {}

    def script(t, ap, tr):
        got["r"] = ap.set_velocity(1.0, 0.0, 0.0)
        return True
    fly("hybrid_quadrotor", [0.0, 0.0, 0.0], [], duration_s=1.0, on_ground=True, script=script)
    assert not got["r"].accepted and "not flying" in got["r"].reason


@pytest.mark.parametrize("name", ["hybrid_quadrotor", "hybrid_plane"])
def test_position_with_velocity_is_tracked_without_lag(name):
    # a target moving east at 1.5 m/s from the start, sent with its velocity (10 Hz, as a follow-me)
    def target(t):
        return [START[0], START[1] + 1.5 * max(t - 1.0, 0.0), START[2]]
    script, rec = _stream(lambda ap: ap.set_velocity(0.0, 1.5, 0.0, position_ned=target(ap.t)), 1.0, 16.0)
    f = fly(name, START, [], duration_s=16.0, script=script)
    t, pos, vel, _ = arrays(rec)
    late = t >= 10.0
    err = np.array([np.linalg.norm(np.array(target(tt)) - p) for tt, p in zip(t[late], pos[late])])
    print(f"\n{name}: pos+vel 1.5 m/s east: east speed {vel[late, 1].mean():.3f} m/s, off the target "
          f"{err.min():.2f}..{err.max():.2f} m after 10 s")
    assert f.crashed is None and all(r.accepted for r in rec["results"])
    assert vel[late, 1].mean() == pytest.approx(1.5, abs=0.1) and err.max() < 0.5


def _course_deg(vel):
    return np.degrees(np.arctan2(vel[:, 1], vel[:, 0]))


@pytest.mark.parametrize("name", ["hybrid_quadrotor", "hybrid_plane"])
def test_wing_borne_velocity_flies_a_course_speed_and_climb(name):
    # 12 m/s north (on the wing: at least WING_MIN_FRACTION of WPNAV_SPEED), then east climbing at
    # 1 m/s; then the stream stops: the vehicle brakes to a hover and holds
    def command(ap):
        return ap.set_velocity(12.0, 0.0, 0.0) if ap.t < 30.0 else ap.set_velocity(0.0, 12.0, -1.0)
    script, rec = _stream(command, 2.0, 60.0)
    f = fly(name, [0.0, 0.0, -30.0], [], duration_s=85.0, script=script)
    t, pos, vel, _ = arrays(rec)
    assert f.crashed is None and all(r.accepted for r in rec["results"])
    north = (t >= 22.0) & (t < 30.0)
    east = (t >= 52.0) & (t < 60.0)             # (the quadplane turns on a 135 m radius)
    gs = np.hypot(vel[:, 0], vel[:, 1])
    print(f"\n{name}: north leg {gs[north].mean():.2f} m/s, course {_course_deg(vel[north]).mean():.1f} deg; east leg "
          f"{gs[east].mean():.2f} m/s, course {_course_deg(vel[east]).mean():.1f} deg, climb {-vel[east, 2].mean():.2f} "
          f"m/s; stopped {np.hypot(*vel[-1, :2]):.2f} m/s, regimes {sorted(set(f.regimes))}")
    assert "forward" in f.regimes
    assert gs[north].mean() == pytest.approx(12.0, abs=0.5) and np.abs(_course_deg(vel[north])).max() < 3.0
    assert gs[east].mean() == pytest.approx(12.0, abs=0.5) and np.abs(_course_deg(vel[east]) - 90.0).max() < 3.0
    assert -vel[east, 2].mean() == pytest.approx(1.0, abs=0.2)
    assert any("velocity setpoint timed out: stopping" in m for m in rec["msgs"])
    assert f.regimes[-1] == "axial" and np.abs(vel[-100:]).max() < 0.2
    assert f.phases[-1] in ("hold", "arrive") and f.modes[-1] == "GUIDED"


def test_below_the_wing_borne_range_a_velocity_is_flown_hovering():
    # 6 m/s: above Q_WP_SPEED (3 m/s), below the wing-borne range (10.4 m/s): hovering at 3 m/s
    script, rec = _stream(lambda ap: ap.set_velocity(6.0, 0.0, 0.0), 1.0, 12.0)
    f = fly("hybrid_quadrotor", START, [], duration_s=12.0, script=script)
    t, pos, vel, _ = arrays(rec)
    print(f"\n6 m/s asked: {vel[t > 7.0, 0].mean():.2f} m/s hovering, regimes {sorted(set(f.regimes))}")
    assert set(f.regimes) == {"axial"} and vel[t > 7.0, 0].mean() == pytest.approx(3.0, abs=0.15)
    assert any("horizontal 6.0 to 3 m/s (Q_WP_SPEED)" in m for m in rec["msgs"])


def test_a_hover_velocity_on_the_wing_brakes_to_a_hover_first():
    def command(ap):
        return ap.set_velocity(12.0, 0.0, 0.0) if ap.t < 25.0 else ap.set_velocity(0.0, 1.0, 0.0)
    script, rec = _stream(command, 2.0, 60.0)
    f = fly("hybrid_quadrotor", [0.0, 0.0, -30.0], [], duration_s=60.0, script=script)
    t, pos, vel, _ = arrays(rec)
    late = t >= 52.0
    print(f"\n12 m/s north, then 1 m/s east: {sorted(set(f.regimes))}; at the end {vel[late, 0].mean():.2f} / "
          f"{vel[late, 1].mean():.2f} m/s north / east, {f.regimes[-1]}")
    assert f.crashed is None and "forward" in f.regimes and f.regimes[-1] == "axial"
    assert any("back to axial flight first" in m for m in rec["msgs"])
    assert vel[late, 1].mean() == pytest.approx(1.0, abs=0.1) and abs(vel[late, 0].mean()) < 0.1
    assert f.phases[-1] == "hold"


def test_a_position_setpoints_yaw_is_flown_once_hovering():
    # a forward leg 100 m east with a yaw of 180 deg (as SET_POSITION_TARGET with position and yaw):
    # the leg's heading on the wing, then the yaw once the arrival has braked
    rec = {"psi": [], "phase": []}

    def script(t, ap, tr):
        if 0.05 < t < 0.1:
            assert ap.set_heading(yaw_rad=math.pi).accepted
        rec["psi"].append(math.degrees(wing_heading(tr.quaternion)))
        rec["phase"].append(ap.phase)
        return False
    f = fly("hybrid_quadrotor", [0.0, 0.0, -30.0], [[0.0, 100.0, -30.0]], duration_s=70.0, script=script)
    psi = np.array(rec["psi"])
    fwd = np.array([p == "forward" for p in rec["phase"]])
    print(f"\nheading on the wing {psi[fwd].min():.0f}..{psi[fwd].max():.0f} deg, at the end {psi[-1]:.0f} deg, "
          f"{np.linalg.norm(f.position[-1] - [0.0, 100.0, -30.0]):.2f} m from the target")
    assert f.crashed is None and fwd.any() and np.abs(psi[fwd] - 90.0).max() < 15.0
    assert abs(wrap_pi(math.radians(psi[-1]) - math.pi)) < math.radians(3.0)
    assert np.linalg.norm(f.position[-1] - [0.0, 100.0, -30.0]) < 1.0
