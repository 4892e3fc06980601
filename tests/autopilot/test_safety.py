"""Safe targets and the crash check of the autopilot core (no MAVLink; see
tests/integration/test_mavlink_safety.py for the MAVLink side).

* a target lower than TGT_MIN_ALT above home (default 5 m) is refused (denied, with the altitude
  asked and the minimum) by every path of the core: goto, take-off, the TAKEOFF mode, mission
  items; landing still works; RTL flies home no lower than the minimum;
* a crash (the simulator's flag, or tipped over on the ground while armed) disarms at once,
  is reported once and refuses arming, forced or not, until a reboot.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.api import Mode
from autopilot.core import Autopilot
from autopilot.fly import fly
from autopilot.mission import MissionItem as MI
from sitl.physics.rigid_body import quat_from_euler, quat_multiply
from sitl.physics.vehicle import load_vehicle

VEHICLES = ("hybrid_quadrotor", "hybrid_plane")


def _resting(name):
    v = load_vehicle(name)
    ap = Autopilot(v)
    truth = v.truth(0.0, v.resting_state(), np.zeros(v.nu))
    ap.update(truth)
    return v, ap, truth


def _texts(ap):
    return [(s, t) for s, t in ap.status().messages]


# ---------------------------------------------------------------------- safe targets
def test_targets_below_the_minimum_are_refused_by_every_core_path():
    v, ap, truth = _resting("hybrid_quadrotor")
    assert ap.p.target_min_alt_m == 5.0
    assert ap.arm().accepted
    # take-off: below the minimum refused (DENIED, saying why), just above it accepted
    r = ap.takeoff(4.9)
    assert not r.accepted and r.denied and "4.9 m above home" in r.reason and "minimum 5 m" in r.reason
    assert ap.phase == "ground"
    # goto: below the ground and below the minimum refused, before and after the take-off
    for down in (3.0, 0.0, -4.9):
        r = ap.goto(10.0, 0.0, down)
        assert not r.accepted and r.denied and "TGT_MIN_ALT" in r.reason, down
    assert ap.takeoff(5.1).accepted and ap.phase == "takeoff"
    assert ap.goto(10.0, 0.0, -5.1).accepted and ap.target[2] == pytest.approx(-5.1)
    r = ap.goto(20.0, 0.0, 2.0)
    assert r.denied and "-2.0 m above home" in r.reason
    assert ap.target.tolist() == pytest.approx([10.0, 0.0, -5.1])      # the refused target is not flown
    # the TAKEOFF mode at a TKOFF_ALT below the minimum
    assert ap.set_parameter("TKOFF_ALT", 3.0).accepted
    assert ap.set_mode(Mode.TAKEOFF).denied
    # landing is never checked
    assert ap.land().accepted and ap.mode == Mode.QLAND


def test_the_minimum_is_a_parameter(tmp_path):
    v, ap, truth = _resting("hybrid_plane")
    f = tmp_path / "safe.parm"
    f.write_text("TGT_MIN_ALT 7.5\n")
    ap.load_parameters(f)
    assert ap.p.target_min_alt_m == 7.5 and ap.takeoff(7.0).denied
    f.write_text("TGT_MIN_ALT 500\n")
    with pytest.raises(ValueError, match="TGT_MIN_ALT"):
        ap.load_parameters(f)
    assert ap.set_parameter("TGT_MIN_ALT", 5.0).accepted
    assert ap.parameters()["TGT_MIN_ALT"] == 5.0
    assert not ap.set_parameter("TGT_MIN_ALT", -1.0).accepted
    assert not ap.set_parameter("TGT_MIN_ALT", 101.0).accepted
    assert ap.set_parameter("TGT_MIN_ALT", 12.0).accepted
    assert ap.arm().accepted and ap.takeoff(15.0).accepted
    r = ap.goto(0.0, 50.0, -11.0)
    assert r.denied and "minimum 12 m" in r.reason
    assert ap.goto(0.0, 50.0, -12.5).accepted
    # 0: anything at or above home, nothing below it
    assert ap.set_parameter("TGT_MIN_ALT", 0.0).accepted
    assert ap.goto(0.0, 50.0, 0.0).accepted and ap.goto(0.0, 50.0, 0.5).denied


def test_mission_items_below_the_minimum_refuse_the_whole_mission():
    v, ap, truth = _resting("hybrid_quadrotor")
    good = [MI(1, "takeoff", altitude_m=10.0), MI(2, "waypoint", 30.0, 0.0, -5.5), MI(3, "land", 30.0, 0.0)]
    assert ap.set_mission(good).accepted
    for bad in ([MI(1, "takeoff", altitude_m=3.0)],
                [MI(1, "takeoff", altitude_m=10.0), MI(2, "waypoint", 30.0, 0.0, -4.0)],
                [MI(1, "loiter_time", 30.0, 0.0, 1.0, hold_s=5.0)],
                [MI(1, "loiter_unlim", 30.0, 0.0, -2.0)]):
        r = ap.set_mission(bad)
        assert not r.accepted and r.denied and f"item {bad[-1].seq}" in r.reason and "TGT_MIN_ALT" in r.reason
        assert [it.seq for it in ap.mission.items] == [1, 2, 3]           # the mission before stays
    # landing items and items at the current altitude are not checked
    assert ap.set_mission([MI(1, "loiter_time", hold_s=1.0), MI(2, "land", 0.0, 0.0), MI(3, "rtl")]).accepted


def test_rtl_from_below_the_minimum_climbs_to_it_and_lands_home():
    v = load_vehicle("hybrid_quadrotor")
    ap = Autopilot(v, home_ned_m=(12.0, 0.0, 0.0))
    log = {"alt": []}

    def script(t, a, truth):
        alt = -float(truth.position_ned_m[2])
        if t == 0.0:
            assert a.arm().accepted and a.takeoff(10.0).accepted
        if "rtl" not in log and alt > 2.0:
            assert a.return_to_launch().accepted and a.mode == Mode.RTL
            log["rtl"] = t
            assert a.target[2] == pytest.approx(-5.0)                   # home at the minimum altitude
        if "rtl" in log:
            log["alt"].append(alt)
        return "rtl" in log and not a.armed

    f = fly("hybrid_quadrotor", [0.0, 0.0, 0.0], [], on_ground=True, duration_s=90.0, autopilot=ap, script=script)
    print(f"\nRTL from {log['alt'][0]:.1f} m: highest {max(log['alt']):.1f} m, landed "
          f"{np.hypot(*(f.position[-1][:2] - [12.0, 0.0])):.2f} m from home at {f.t_s[-1]:.0f} s")
    assert f.crashed is None and not ap.armed
    assert max(log["alt"]) > 4.5 and max(log["alt"]) < 7.0
    assert np.hypot(*(f.position[-1][:2] - [12.0, 0.0])) < 1.0


# ---------------------------------------------------------------------- the crash check
def _tipped(name, v, truth, deg=90.0):
    """``truth`` turned ``deg`` about the body's pitch (tail-sitter) or roll (quadplane) axis,
    touching the ground, at rest."""
    rot = quat_from_euler(0.0, math.radians(deg), 0.0) if name == "hybrid_quadrotor" else \
        quat_from_euler(math.radians(deg), 0.0, 0.0)
    q = quat_multiply(truth.quaternion, rot)
    return truth._replace(quaternion=np.asarray(q), contacts=2, crashed=False)


@pytest.mark.parametrize("name", VEHICLES)
def test_tipped_over_on_the_ground_disarms_and_refuses_arming(name):
    v, ap, rest = _resting(name)
    dt = ap.dt
    assert ap.arm().accepted
    _texts(ap)
    # upright on the ground, armed, for 5 s: no crash
    for k in range(500):
        ap.update(rest._replace(t_s=k * dt))
    assert ap.armed and not ap.crashed
    # tilted 45 deg: still no crash; in the air (no contact) tipped 120 deg: no crash
    for k in range(300):
        ap.update(_tipped(name, v, rest, 45.0)._replace(t_s=5.0 + k * dt))
        ap.update(_tipped(name, v, rest, 120.0)._replace(t_s=5.0 + k * dt, contacts=0))
    assert ap.armed and not ap.crashed
    # on its side on the ground: disarmed after CRASH_TIME_S (1 s), reported once
    side = _tipped(name, v, rest, 90.0)
    for k in range(95):
        ap.update(side._replace(t_s=10.0 + k * dt))
    assert ap.armed
    cmd = None
    for k in range(95, 300):
        cmd = ap.update(side._replace(t_s=10.0 + k * dt))
    assert not ap.armed and ap.crashed and "tipped over" in ap.crash_reason
    assert not np.any(cmd.motor_voltage_V)
    crash = [(s, t) for s, t in _texts(ap) if "Crash detected" in t]
    assert crash == [(0, "Crash detected: tipped over on the ground (90 deg from upright), disarmed")], crash
    # no arming, forced or not, until a reboot
    for force in (False, True):
        r = ap.arm(force=force)
        assert not r.accepted and not r.denied and "reboot" in r.reason
    # the other vehicle's resting attitude is tipped for this one: "upright" is the vehicle's own
    other = load_vehicle(VEHICLES[1 - VEHICLES.index(name)])
    q_other = other.resting_state()[6:10]
    assert ap._tilt_deg(rest._replace(quaternion=np.asarray(q_other))) == pytest.approx(90.0, abs=1.0)


def test_reboot_clears_the_crash_latch():
    name = "hybrid_plane"
    v, ap, rest = _resting(name)
    assert ap.set_parameter("WPNAV_SPEED", 9.0).accepted
    assert ap.set_mission([MI(1, "takeoff", altitude_m=10.0), MI(2, "land")]).accepted
    assert ap.arm().accepted
    upside_down = _tipped(name, v, rest, 180.0)
    for k in range(120):
        ap.update(upside_down._replace(t_s=k * ap.dt))
    assert ap.crashed and not ap.armed
    _texts(ap)
    # without a reset of the vehicle: only at rest on the ground
    ap._last = upside_down._replace(contacts=0)
    assert not ap.reboot().accepted and ap.crashed
    ap._last = upside_down
    r = ap.reboot()
    assert r.accepted and not ap.crashed and ap.mode == Mode.QHOVER and not ap.armed
    assert (5, "rebooted: crash cleared") in _texts(ap)
    assert ap.p.max_speed_mps == 9.0 and [it.seq for it in ap.mission.items] == [1, 2]   # kept
    # still upside down: the pre-arm check says so (force arms, and the crash check disarms again)
    r = ap.arm()
    assert not r.accepted and "not upright (180 deg" in r.reason
    ap.update(rest)
    assert ap.arm().accepted
    assert not ap.reboot().accepted                                       # never while armed
    assert ap.disarm().accepted


def test_the_simulators_crash_flag_latches_once():
    v, ap, rest = _resting("hybrid_quadrotor")
    assert ap.simulation_event("crash: touchdown at 4.20 m/s (limit 3.0 m/s)")
    assert not ap.simulation_event("physics diverged (non-finite state): stopping")
    crashed = rest._replace(crashed=True)
    for k in range(50):
        ap.update(crashed._replace(t_s=k * ap.dt))
    assert ap.crashed and [t for _, t in _texts(ap) if "Crash" in t] == \
        ["Crash detected: touchdown at 4.20 m/s (limit 3.0 m/s)"]             # disarmed already: said once
    assert not ap.arm(force=True).accepted
    # a reboot without a vehicle reset: the simulator's flag, still set, is not a new crash
    assert ap.reboot().accepted and ap.arm().accepted
    ap.update(crashed)
    assert ap.armed and ap.disarm().accepted
    # the flag cleared (a reset vehicle) and set again: a new crash
    ap.update(rest)
    ap.update(crashed)
    assert ap.crashed


@pytest.mark.parametrize("name", VEHICLES)
def test_headless_crash_disarms_the_motors_at_once(name):
    """Dropped from 20 m with the motors off, re-armed (forced) just above the ground: the touchdown
    is a crash, the autopilot disarms at its next step (0 V on every motor) and refuses to arm."""
    texts, log = [], {}

    def script(t, ap, truth):
        texts.extend(text for _s, text in ap.status().messages)
        log["ap"] = ap
        if "cut" not in log and t >= 0.2:
            assert ap.disarm(force=True).accepted
            log["cut"] = t
        if "cut" in log and "rearm" not in log and truth.position_ned_m[2] > -3.0:
            assert ap.arm(force=True).accepted
            log["rearm"] = t
        return t > log.get("rearm", 1e9) + 3.0

    f = fly(name, [0.0, 0.0, -20.0], [], duration_s=10.0, script=script)
    assert f.crashed and "crash:" in f.crashed
    t_crash = float(f.crashed.split("t=")[1].split(" s")[0])
    nr = len(f.u_limits[0])
    after = f.t_s > t_crash + 0.05
    print(f"\n{name}: {f.crashed}; motors {f.u[~after, :nr][-1].round(1)} V before, "
          f"{np.abs(f.u[after, :nr]).max():.1f} V after")
    assert np.any(f.u[(f.t_s > log['rearm']) & ~after, :nr] > 1.0)        # they were driven
    assert not np.any(f.u[after, :nr])                                      # 0 V from the next step on
    crash = [t for t in texts if "Crash detected" in t]
    cause = f.crashed.split("crash: ")[1]                   # the simulator's words: touchdown speed or structure
    assert crash == [f"Crash detected: {cause}, disarmed"], texts
    ap = log["ap"]
    assert ap.crashed and not ap.armed
    assert not ap.arm().accepted and not ap.arm(force=True).accepted
