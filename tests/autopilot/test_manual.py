"""Manual input of the core (``Autopilot.set_sticks``), flown headless on the plant: in QHOVER and
LOITER the sticks fly velocities in the heading's axes (Q_LOIT_SPEED), a climb rate (Q_VELZ_MAX) and a
heading rate; centred, the vehicle brakes and holds; a stale joystick reads centred; sticks are ignored
in other modes and refused when not finite."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.api import Mode
from autopilot.core import STICK_TIMEOUT_S, YAW_RATE_MAX_DEGPS, _deadband
from autopilot.fly import fly
from autopilot.guidance import wrap_pi
from tests.autopilot.flight_record import arrays, recorded_script

START = [0.0, 0.0, -10.0]


def _sticks(schedule, mode=None, rate_hz=20.0):
    """A flight script sending ``set_sticks(**kw)`` at ``rate_hz`` for each ``(t_on, t_off, kw)`` of
    ``schedule``, after choosing ``mode``; it records time, position, velocity, heading and messages."""
    def choose(ap):
        assert ap.set_mode(mode).accepted
    return recorded_script([(t_on, t_off, lambda ap, kw=kw: ap.set_sticks(**kw)) for t_on, t_off, kw in schedule],
                           rate_hz, first=None if mode is None else choose)



@pytest.mark.parametrize("name, mode", [("hybrid_quadrotor", Mode.LOITER), ("hybrid_plane", Mode.QHOVER)])
def test_pitch_stick_flies_forward_at_the_pilot_speed_then_centred_holds(name, mode):
    script, rec = _sticks([(1.0, 9.0, {"pitch": 1.0, "roll": 0.0, "throttle": 0.0, "yaw": 0.0}),
                           (9.0, 10.0, {"pitch": 0.0})], mode=mode)
    f = fly(name, START, [], duration_s=18.0, script=script)
    t, pos, vel, psi = arrays(rec)
    assert f.crashed is None and all(r.accepted for r in rec["results"])
    psi0 = psi[0]
    fwd = np.array([math.cos(psi0), math.sin(psi0)])
    steady = (t >= 5.0) & (t < 9.0)
    along = vel[steady, :2] @ fwd
    across = vel[steady, :2] @ np.array([-fwd[1], fwd[0]])
    print(f"\n{name} {mode.name}: forward {along.mean():.2f} m/s ({along.min():.2f}..{along.max():.2f}), "
          f"across {np.abs(across).max():.2f} m/s, height {np.abs(pos[steady, 2] + 10).max():.2f} m off")
    assert along.mean() == pytest.approx(3.0, abs=0.2) and np.abs(across).max() < 0.5
    assert np.abs(pos[steady, 2] + 10.0).max() < 0.7
    # centred at 9 s: it brakes (a few metres) and holds there
    at9 = pos[np.searchsorted(t, 9.0)]
    late = t >= 14.0
    overshoot = float(np.linalg.norm(pos[late][-1, :2] - at9[:2]))
    print(f"  centred: stopped {overshoot:.2f} m on, then within {np.ptp(pos[late, :2], axis=0).max():.2f} m")
    assert overshoot < 6.0 and np.ptp(pos[late, :2], axis=0).max() < 0.3
    assert np.abs(vel[late]).max() < 0.3 and f.modes[-1] == mode.name and f.phases[-1] == "hold"


def test_throttle_climbs_at_the_pilot_rate_and_yaw_turns_the_heading():
    script, rec = _sticks([(1.0, 6.0, {"throttle": 1.0}), (6.0, 7.0, {"throttle": 0.0}),
                           (7.0, 12.0, {"yaw": 1.0}), (12.0, 13.0, {"yaw": 0.0})])
    f = fly("hybrid_quadrotor", START, [], duration_s=16.0, script=script)
    t, pos, vel, psi = arrays(rec)
    assert f.crashed is None and f.modes[-1] == "QHOVER"
    climb = -vel[(t >= 3.0) & (t < 6.0), 2]
    print(f"\nclimb {climb.mean():.2f} m/s; height after {-pos[t >= 7.0][0, 2]:.1f} m")
    assert climb.mean() == pytest.approx(2.0, abs=0.15)          # Q_VELZ_MAX
    # (centred at 6 s: the climb stops near where it was)
    assert -pos[-1, 2] == pytest.approx(10.0 + 2.0 * 5.0, abs=2.0)
    turned = math.degrees(wrap_pi(psi[-1] - psi[np.searchsorted(t, 7.0)]))
    print(f"yaw stick 5 s: turned {turned:.1f} deg; held within {np.ptp(pos[t >= 7.0, :2], axis=0).max():.2f} m")
    assert turned == pytest.approx(YAW_RATE_MAX_DEGPS * 5.0, abs=6.0)
    assert np.ptp(pos[t >= 7.0, :2], axis=0).max() < 0.6


def test_a_stale_joystick_reads_centred_and_the_vehicle_holds():
    # a roll stick sent until 4 s, then nothing: it reads centred STICK_TIMEOUT_S later
    script, rec = _sticks([(1.0, 4.0, {"roll": 1.0})])
    seen = {}

    def record(t, ap, tr):
        if abs(t - 4.5) < 1e-6 or abs(t - (4.0 + STICK_TIMEOUT_S + 0.2)) < 1e-6:
            seen[round(t, 2)] = ap.sticks()
        return script(t, ap, tr)
    f = fly("hybrid_quadrotor", START, [], duration_s=12.0, script=record)
    t, pos, vel, psi = arrays(rec)
    assert f.crashed is None
    assert seen[4.5][0] == 1.0 and seen[round(4.0 + STICK_TIMEOUT_S + 0.2, 2)] == (0.0, 0.0, 0.0, 0.0)
    assert any("manual input lost" in m for m in rec["msgs"])
    right = np.array([-math.sin(psi[0]), math.cos(psi[0])])
    late = t >= 9.0
    print(f"\nstale: moved {float(pos[late][0, :2] @ right):.1f} m right, then within "
          f"{np.ptp(pos[late, :2], axis=0).max():.2f} m")
    assert float(pos[late][0, :2] @ right) > 5.0
    assert np.ptp(pos[late, :2], axis=0).max() < 0.3 and np.abs(vel[late]).max() < 0.3


def test_sticks_are_ignored_in_guided_and_not_finite_ones_refused():
    seen = {}

    def script(t, ap, tr):
        if "first" not in seen:
            seen["first"] = [ap.set_sticks(roll=float("nan")), ap.set_sticks(pitch=math.inf),
                             ap.set_sticks(throttle="up")]
            seen["after"] = ap.sticks()
            ap.set_mode(Mode.GUIDED)
        seen["ok"] = ap.set_sticks(pitch=5.0, throttle=-7.0)       # clamped to full travel
        seen["sticks"] = ap.sticks()
        return False
    f = fly("hybrid_quadrotor", START, [], duration_s=5.0, script=script)
    assert all(not r.accepted and r.denied for r in seen["first"]) and seen["after"] == (0.0, 0.0, 0.0, 0.0)
    assert seen["ok"].accepted and seen["sticks"] == (0.0, 1.0, -1.0, 0.0)
    assert f.modes[-1] == "GUIDED" and np.abs(f.position[-1] - np.array(START)).max() < 0.3


def test_the_deadband_is_continuous():
    assert _deadband(0.05) == 0.0 and _deadband(-0.1) == 0.0
    assert _deadband(1.0) == 1.0 and _deadband(-1.0) == -1.0
    assert 0.0 < _deadband(0.11) < 0.02


@pytest.mark.parametrize("name", ["hybrid_quadrotor", "hybrid_plane"])
def test_on_the_wing_the_sticks_wait_for_the_hover(name):
    """QHOVER chosen on a forward leg brakes to a hover (an arrival); the pitch stick, held all the
    while, is flown once the reference speed is down, along the heading at Q_LOIT_SPEED."""
    seen = {"t_qhover": None, "phase_at_stick": None}
    rec = {"t": [], "vel": [], "phase": []}

    def script(t, ap, tr):
        if t == 0.0:
            assert ap.goto(400.0, 0.0, -30.0).accepted
        if ap.phase == "forward" and seen["t_qhover"] is None:
            seen["t_qhover"] = t
            assert ap.set_mode(Mode.QHOVER).accepted
        if seen["t_qhover"] is not None:
            ap.set_sticks(pitch=1.0, roll=0.0, throttle=0.0, yaw=0.0)
        rec["t"].append(t)
        rec["vel"].append(tr.velocity_ned_mps.copy())
        rec["phase"].append(ap.phase)
        return False
    f = fly(name, [0.0, 0.0, -30.0], [], duration_s=60.0, script=script)
    t, vel, phase = np.array(rec["t"]), np.array(rec["vel"]), rec["phase"]
    assert f.crashed is None and seen["t_qhover"] is not None and f.modes[-1] == "QHOVER"
    k0 = int(np.searchsorted(t, seen["t_qhover"])) + 1
    t_hold = t[k0 + phase[k0:].index("hold")]
    print(f"\n{name}: QHOVER on the wing at {seen['t_qhover']:.1f} s, braked and flying the stick at {t_hold:.1f} s; "
          f"north {vel[t >= t_hold + 10.0, 0].mean():.2f} m/s after")
    assert phase[k0] == "arrive" and t_hold - seen["t_qhover"] > 3.0
    assert all(p == "hold" for p in phase[k0 + phase[k0:].index("hold"):])
    assert vel[t >= t_hold + 10.0, 0].mean() == pytest.approx(3.0, abs=0.2)


def test_q_loit_speed_sets_the_stick_speed_and_the_descent_stops_at_tgt_min_alt():
    seen = {}

    def first(t, ap, tr):
        if "set" not in seen:
            seen["set"] = (ap.set_parameter("Q_LOIT_SPEED", 1.5), ap.set_parameter("Q_VELZ_MAX_DN", 0.5))
    script, rec = _sticks([(1.0, 7.0, {"pitch": 1.0}), (7.0, 8.0, {"pitch": 0.0}), (8.0, 16.0, {"throttle": -1.0})])

    def both(t, ap, tr):
        first(t, ap, tr)
        return script(t, ap, tr)
    f = fly("hybrid_quadrotor", [0.0, 0.0, -7.0], [], duration_s=17.0, script=both)
    t, pos, vel, psi = arrays(rec)
    assert f.crashed is None and all(r.accepted for r in seen["set"])
    fwd = vel[(t >= 4.0) & (t < 7.0), :2] @ np.array([math.cos(psi[0]), math.sin(psi[0])])
    sink = vel[(t >= 9.0) & (t < 11.0), 2]
    print(f"\nQ_LOIT_SPEED 1.5: forward {fwd.mean():.2f} m/s; Q_VELZ_MAX_DN 0.5: sink {sink.mean():.2f} m/s; "
          f"lowest {-pos[:, 2].max():.2f} m")
    assert fwd.mean() == pytest.approx(1.5, abs=0.1) and sink.mean() == pytest.approx(0.5, abs=0.08)
    # from 7 m the descent stops at TGT_MIN_ALT (5 m above home), said once a second at most
    assert -pos[t >= 14.0, 2].min() == pytest.approx(5.0, abs=0.3)
    said = [m for m in rec["msgs"] if "manual descent stopped" in m]
    assert 1 <= len(said) <= 8 and "TGT_MIN_ALT" in said[0]


# ---------------------------------------------------------------------- the RC failsafe's decisions (rc_link_lost)
def _hovering_core(**params):
    from autopilot.core import Autopilot
    from sitl.physics.vehicle import load_vehicle
    v = load_vehicle("hybrid_quadrotor")
    ap = Autopilot(v)
    ap.update(v.truth(0.0, v.resting_state(), np.zeros(v.nu)))
    for k, val in params.items():
        assert ap.set_parameter(k, val).accepted
    assert ap.arm().accepted
    ap.phase, ap.mode = "hold", Mode.QHOVER          # as if hovering (the decisions only, no flight)
    return ap


def test_rc_failsafe_short_event_lands_and_the_sticks_wait_for_a_mode():
    ap = _hovering_core()
    assert ap.set_sticks(pitch=1.0).accepted
    r = ap.rc_link_lost(1)
    assert r.accepted and r.reason == "land" and ap.mode == Mode.QLAND
    assert "RC failsafe: manual input lost, land" in [t for _, t in ap.status().messages]
    assert not ap.rc_link_lost(2).accepted                  # not a manual mode any more: once
    assert not ap.set_sticks(pitch=1.0).accepted and ap.rc_failsafe
    ap.rc_link_restored()
    assert ap.set_mode(Mode.QHOVER).accepted and not ap.rc_failsafe and ap.set_sticks(pitch=0.5).accepted


@pytest.mark.parametrize("params, stage, mode, reason", [
    ({"FS_SHORT_ACTN": 3}, 1, Mode.QHOVER, None),          # short event disabled: nothing
    ({"FS_SHORT_ACTN": 3}, 2, Mode.RTL, "RTL"),            # the long one: FS_LONG_ACTN 0 -> RTL
    ({"FS_SHORT_ACTN": 3, "FS_LONG_ACTN": 2}, 2, Mode.QLAND, "land"),
    ({"THR_FAILSAFE": 2}, 1, Mode.QHOVER, "reported"),     # detected and said, nothing done
    ({"THR_FAILSAFE": 0}, 1, Mode.QHOVER, None),           # no RC failsafe
])
def test_rc_failsafe_parameters(params, stage, mode, reason):
    ap = _hovering_core(**params)
    r = ap.rc_link_lost(stage)
    assert r.accepted == (reason is not None) and ap.mode == mode
    if reason is not None:
        assert r.reason == reason
    ap.mode = Mode.GUIDED                                  # outside the manual modes: never
    assert not ap.rc_link_lost(1).accepted and not ap.rc_link_lost(2).accepted


def test_px4_rc_loss_and_geofence_views_translate_values():
    """The PX4 persona's NAV_RCL_ACT, COM_RC_LOSS_T, GF_ACTION, GF_MAX_HOR_DIST and GF_MAX_VER_DIST
    read and write our parameters with PX4's meanings."""
    from autopilot.mavlink.persona import PX4_PARAM_VIEWS as V
    from autopilot.parameters import values_of
    ap = _hovering_core()
    vals = values_of(ap.p)
    assert V["NAV_RCL_ACT"].read(vals) == 3 and V["COM_RC_LOSS_T"].read(vals) == 1.5    # our defaults: land, 1.5 s
    for act in (1, 2, 3):
        assert ap.set_parameters(V["NAV_RCL_ACT"].write(act, values_of(ap.p))).accepted
        assert V["NAV_RCL_ACT"].read(values_of(ap.p)) == act
    assert ap.set_parameters(V["COM_RC_LOSS_T"].write(0.5, values_of(ap.p))).accepted
    assert ap.p.rc_fs_short_s == 0.5 and V["COM_RC_LOSS_T"].read(values_of(ap.p)) == 0.5
    for bad in (5, 6):
        with pytest.raises(ValueError):
            V["NAV_RCL_ACT"].write(bad, values_of(ap.p))
    assert V["GF_ACTION"].read(values_of(ap.p)) == 0                                   # FENCE_ENABLE 0: None
    for act, ours in ((1, 0), (2, 4), (3, 1), (5, 2)):
        assert ap.set_parameters(V["GF_ACTION"].write(act, values_of(ap.p))).accepted
        assert ap.p.fence_enable == 1 and ap.p.fence_action == ours and V["GF_ACTION"].read(values_of(ap.p)) == act
    with pytest.raises(ValueError):
        V["GF_ACTION"].write(4, values_of(ap.p))
    assert ap.set_parameters(V["GF_MAX_HOR_DIST"].write(75.0, values_of(ap.p))).accepted
    assert ap.p.fence_type & 2 and ap.p.fence_radius_m == 75.0
    assert ap.set_parameters(V["GF_MAX_VER_DIST"].write(0.0, values_of(ap.p))).accepted
    assert not ap.p.fence_type & 1 and V["GF_MAX_VER_DIST"].read(values_of(ap.p)) == 0.0
