"""Missions flown by the autopilot core in AUTO (headless, no sockets), and the battery and
setpoint-stream failsafes."""
from __future__ import annotations

import numpy as np
import pytest

from autopilot.api import Mode
from autopilot.config import autopilot_params
from autopilot.core import Autopilot
from autopilot.fly import fly
from autopilot.mission import MissionItem as MI
from sitl.physics.vehicle import load_vehicle


def _run_mission(items, name="hybrid_quadrotor", duration_s=300.0):
    """Fly ``items`` from the ground at home; returns (flight, [(t, seq reached)], texts)."""
    reached, texts = [], []

    def script(t, ap, truth):
        if t == 0.0:
            assert ap.set_mission(items).accepted
            assert ap.arm().accepted and ap.set_mode(Mode.AUTO).accepted
        st = ap.status()
        reached.extend((t, s) for s in st.mission_reached)
        texts.extend(text for _sev, text in st.messages)
        return t > 1.0 and not ap.armed and ap.mission.complete

    f = fly(name, [0.0, 0.0, 0.0], [], on_ground=True, duration_s=duration_s, script=script)
    return f, reached, texts


def test_item_checks_name_the_problem():
    assert MI(1, "hover").check().startswith("unknown kind")
    assert "north" in MI(1, "waypoint", 1.0, None, -10.0).check()
    assert "finite" in MI(1, "waypoint", float("nan"), 0.0, -10.0).check()
    assert "altitude" in MI(1, "takeoff", altitude_m=0.2).check()
    assert "speed" in MI(1, "change_speed", value=-1.0).check()
    assert "3 (MC) or 4 (FW)" in MI(1, "transition", value=2.0).check()
    assert MI(1, "waypoint", 10.0, 0.0, -10.0).check() is None


def test_bad_mission_is_refused_whole_and_the_old_one_kept():
    v = load_vehicle("hybrid_quadrotor")
    ap = Autopilot(v)
    assert not ap.set_mode(Mode.AUTO).accepted                   # no mission yet
    good = [MI(1, "takeoff", altitude_m=10.0), MI(2, "land")]
    assert ap.set_mission(good).accepted
    r = ap.set_mission([MI(1, "takeoff", altitude_m=10.0), MI(2, "waypoint", 1e7, 0.0, -10.0)])
    assert not r.accepted and r.denied and "item 2" in r.reason
    assert ap.mission.items == good and ap.set_mode(Mode.AUTO).accepted
    st = ap.status()
    assert st.mode == Mode.AUTO and st.mission_seq == 1 and st.mission_count == 2
    assert ap.set_mission_current(2).accepted and ap.status().mission_seq == 2
    assert not ap.set_mission_current(7).accepted
    assert ap.clear_mission().accepted and ap.mode == Mode.LOITER and ap.status().mission_seq == -1


def test_quadrotor_flies_a_vtol_mission_and_lands_home():
    """Take-off, a 150 m leg (forward flight by the 20 m rule), a speed change, a short leg with a
    hold, a timed loiter, a transition to MC (the next 38 m leg is flown in axial flight), RTL."""
    items = [MI(1, "takeoff", altitude_m=30.0), MI(2, "waypoint", 0.0, -150.0, -30.0),
             MI(3, "change_speed", value=8.0), MI(4, "waypoint", 10.0, -155.0, -32.0, hold_s=2.0),
             MI(5, "loiter_time", 0.0, -155.0, -30.0, hold_s=3.0), MI(6, "transition", value=3.0),
             MI(7, "waypoint", -10.0, -120.0, -30.0), MI(8, "rtl")]
    f, reached, texts = _run_mission(items)
    print(f"\nmission: {len(reached)} items reached at t = {[round(t, 1) for t, _ in reached]} s; "
          f"landed at {np.round(f.position[-1], 2)} after {f.t_s[-1]:.0f} s")
    assert f.crashed is None
    assert [s for _, s in reached] == [1, 2, 3, 4, 5, 6, 7, 8]
    assert "forward" in f.regimes and "transition" in f.regimes
    t_reached = dict((s, t) for t, s in reached)
    # the leg after the transition to MC never leaves axial flight
    k6, k7 = np.searchsorted(f.t_s, t_reached[6]), np.searchsorted(f.t_s, t_reached[7])
    assert all(r == "axial" for r in f.regimes[k6:k7])
    assert t_reached[5] - t_reached[4] >= 3.0 - 0.05                       # the loiter time was kept
    assert np.hypot(*f.position[-1][:2]) < 1.0 and f.position[-1][2] > -0.5   # landed at home
    assert "mission complete" in texts


def test_mission_on_the_ground_without_takeoff_item_takes_off_first():
    """Like PX4: the first waypoint's altitude is climbed to vertically, then the mission is flown."""
    items = [MI(0, "waypoint", 12.0, 5.0, -12.0), MI(1, "land", 12.0, 5.0)]
    f, reached, texts = _run_mission(items, duration_s=120.0)
    assert f.crashed is None and [s for _, s in reached] == [0, 1]
    assert any("taking off to 12 m first" in t for t in texts)
    assert np.linalg.norm(f.position[-1][:2] - [12.0, 5.0]) < 1.0
    assert set(f.regimes) == {"axial"}                            # 13 m: never transitions


def _hover_flight(script, duration_s, start=(0.0, 0.0, -30.0), home=(10.0, -150.0, 0.0), **changes):
    v = load_vehicle("hybrid_quadrotor")
    p = autopilot_params(v)
    ap = Autopilot(v, home_ned_m=home, params=p)
    for k, val in changes.items():
        assert ap.set_parameter(k, val).accepted, k
    texts = []

    def wrapped(t, a, truth):
        texts.extend(text for _s, text in a.status().messages)
        return script(t, a, truth)
    f = fly("hybrid_quadrotor", list(start), [], duration_s=duration_s, autopilot=ap, script=wrapped)
    return f, ap, texts


def test_low_battery_returns_home_and_lands():
    # 99.9 %: reached within a second of hover; the action follows BATT_LOW_TIMER later
    f, ap, texts = _hover_flight(lambda t, a, tr: t > 1.0 and not a.armed, 200.0, BATT_LOW_PCT=99.9,
                                 BATT_CRT_PCT=0.0, BATT_LOW_TIMER=2.0)
    assert any("Battery failsafe: low" in t and "RTL" in t for t in texts), texts
    assert f.crashed is None and not ap.armed and "RTL" in f.modes
    assert np.linalg.norm(f.position[-1][:2] - [10.0, -150.0]) < 1.0 and f.position[-1][2] > -0.5


def test_critical_battery_lands_where_it_is():
    f, ap, texts = _hover_flight(lambda t, a, tr: t > 1.0 and not a.armed, 120.0, BATT_LOW_PCT=0.0,
                                 BATT_CRT_PCT=99.9, BATT_LOW_TIMER=1.0)
    assert any("Battery failsafe: critical" in t and "land" in t for t in texts), texts
    assert f.crashed is None and not ap.armed
    assert np.hypot(*f.position[-1][:2]) < 1.0


def test_battery_failsafe_off_and_prearm_check():
    v = load_vehicle("hybrid_quadrotor")
    ap = Autopilot(v)
    assert not ap.set_parameter("BATT_LOW_PCT", 101.0).accepted
    x = v.resting_state()
    x[-1] = 0.02 * 3600.0 * v.params.battery.capacity_Ah         # 2 % used
    truth = v.truth(0.0, x, np.zeros(v.nu))
    ap.update(truth)
    assert ap.set_parameter("BATT_LOW_PCT", 99.0).accepted           # 98 % is "low": no arming
    r = ap.arm()
    assert not r.accepted and "BATT_LOW_PCT" in r.reason
    assert ap.set_parameter("BATT_LOW_PCT", 0.0).accepted and ap.arm().accepted


@pytest.mark.parametrize("action, mode", [(3, Mode.QHOVER), (2, Mode.QLAND), (1, Mode.RTL)])
def test_setpoint_stream_lost_action(action, mode):
    v = load_vehicle("hybrid_quadrotor")
    ap = Autopilot(v)
    x = v.resting_state()
    ap.update(v.truth(0.0, x, np.zeros(v.nu)))
    assert not ap.setpoint_stream_lost().accepted                 # not in GUIDED
    ap.arm(force=True)
    ap.phase = "hold"
    assert ap.set_mode(Mode.GUIDED).accepted and ap.set_parameter("FS_SP_ACTION", action).accepted
    r = ap.setpoint_stream_lost()
    assert r.accepted and ap.mode == mode
    assert any("Setpoint failsafe" in t for _s, t in ap.status().messages)
