"""The envelope guidance profile's leg plan (docs/guidance.md), piece by piece.

The whole profile is proven by the envelope campaigns (tests/autopilot/test_envelope_campaign.py,
docs/guidance.md); these tests pin its parts: the profile's own gain sets, a repeated target that
continues its leg, the climb made hovering, a target inside the turning circle, the yaw-first
desaturation, the campaign's time budget in wind, the take-off's horizontal authority near the
ground, and the rehearsed turn on the wing (campaign runs that failed without them).
"""
import dataclasses
import math

import numpy as np
import pytest

from autopilot.campaign.metrics import cruise_ground_speed_mps
from autopilot.control_law import _control_law, _desaturate, _segment, _segment2, _trim_at, rotor_groups
from autopilot.core import ALIGN, ARRIVE, DEPART, FORWARD, HOLD, Autopilot
from autopilot.fly import fly
from autopilot.guidance import wrap_pi
from sitl.physics.vehicle import load_vehicle
from sitl.physics.wind import Wind, WindParams


def test_each_profile_blends_its_own_gain_sets():
    ap = Autopilot(load_vehicle("hybrid_quadrotor"))
    names = lambda: {s.name for s in ap.active_sets()}          # noqa: E731
    assert {"forward_envelope", "transition_envelope"} <= names() and "forward" not in names()
    ap._law_tables()
    assert ap.set_parameter("GUID_PROFILE", 1).accepted
    assert ap._tables is None                                    # rebuilt for the thesis' sets
    assert {"forward", "transition"} <= names() and "forward_envelope" not in names()
    assert {"axial_start", "axial_stop"} <= names()              # "any": both profiles


def test_a_repeated_target_continues_the_leg():
    """A setpoint stream repeats its target at 4-50 Hz: each repeat must not plan the leg anew
    (it reset the alignment and, departing, stopped the vehicle to face the target again)."""
    seen = {}

    def script(t, ap, truth):
        if ap.phase == ALIGN and "align" not in seen:
            seen["align"] = (ap._align_s, ap.heading_ref)
        if "align" in seen and ap.phase in (ALIGN, DEPART):
            before = (ap.phase, ap._align_s, ap.heading_ref, ap._replan)
            assert ap.goto(*ap.target).accepted
            assert (ap.phase, ap._align_s, ap.heading_ref, ap._replan) == before
            seen.setdefault(ap.phase, t)
        return DEPART in seen and t > seen[DEPART] + 2.0

    fly("hybrid_quadrotor", [0, 0, -30], [[0, 120, -30]], duration_s=40, script=script)
    assert ALIGN in seen and DEPART in seen


@pytest.mark.parametrize("name", ["hybrid_quadrotor", "hybrid_plane"])
def test_a_climbing_leg_climbs_hovering_before_it_departs(name):
    """Climbing through the transition pitched the quadplane up near the stall and it dropped a
    wing: the envelope profile climbs first (phase align), then departs at the leg's height."""
    f = fly(name, [0, 0, -20], [[150, 0, -40]], duration_s=120)
    k = f.phases.index("depart")
    assert f.phases[0] == "align" and -f.x[k, 2] > 40.0 - 2.0
    assert f.crashed is None and f.metrics["final_error_m"] < 1.0


def test_a_target_inside_the_turning_circle_is_reached_by_stopping_and_facing_it():
    """The quadplane on the wing (a ~125 m turning circle) is sent a target 100 m abeam: it cannot
    turn to it, so it brakes as an arrival, faces the target hovering and flies the leg (on the
    wing: longer than the leg-time model hovers)."""
    log, target = [], [0.0, 0.0, 0.0]

    def script(t, ap, truth):
        if ap.phase == FORWARD and not log:
            p = truth.position_ned_m
            target[:] = [p[0] + 10.0, p[1] + 100.0, p[2]]
            assert ap.goto(*target).accepted
            log.append(("sent", t, ap.phase, ap._replan))
        elif log and ap.phase != log[-1][2]:
            log.append(("phase", t, ap.phase, ap._replan))
        return len(log) > 1 and ap.phase == "arrive" and truth.airspeed_mps < 0.3 and not ap._replan \
            and ap.status().distance_to_target_m < 1.0

    f = fly("hybrid_plane", [0, 0, -30], [[600, 0, -30]], duration_s=200, script=script)
    phases = [entry[2] for entry in log]
    assert phases[0] == ARRIVE and log[0][3], "not braking to plan again"
    assert ALIGN in phases and DEPART in phases[phases.index(ALIGN):]
    assert f.crashed is None and math.dist(f.x[-1, 0:3], target) < 1.0


def test_a_gust_on_a_vehicle_braked_to_a_hover_is_no_wing_borne_flight():
    """Braked from the wing (reference speed near 0), a gust's 9 m/s of airspeed must not make the
    vehicle "on the wing": its re-planned leg was turned to on the wing from a hover, and the
    forward sets at 0.5 m/s of reference speed dived the tail-sitter in."""
    seen = {}

    def script(t, ap, truth):
        if ap.phase == ARRIVE and ap.forward_trip and ap.v_ref < 0.5 and "hover" not in seen:
            gusty = truth._replace(airspeed_mps=9.0)
            ap._last = gusty
            seen["hover"] = ap._on_the_wing()
            # a new far target now is planned from the hover: faced first, not flown as a turn
            p = truth.position_ned_m
            assert ap.goto(p[0] - 200.0, p[1], p[2]).accepted
            seen["phase"] = ap.phase
        if ap.phase == FORWARD and "cruise" not in seen:
            seen["cruise"] = ap._on_the_wing()
        return "phase" in seen

    fly("hybrid_quadrotor", [0, 0, -30], [[250, 0, -30]], duration_s=120, script=script)
    assert seen == {"cruise": True, "hover": False, "phase": ALIGN}


@pytest.mark.parametrize("name", ["hybrid_quadrotor", "hybrid_plane"])
def test_hovering_in_a_steady_wind_holds_its_point_within_the_arrival_radius(name):
    """The LQRs have no integrator: leaning into an 8 m/s wind, the tail-sitter held 2.6 m off its
    point with the envelope's 22.5 deg attitude step, and the 1 m arrival never came; the hold's
    integral of the position error closes the offset."""
    w = Wind.from_params(WindParams(steady_ned_mps=(-8.0, 0.0, 0.0)), duration_s=100)
    f = fly(name, [0, 0, -30], [[10, 0, -30]], wind=w, duration_s=60)
    assert f.crashed is None and f.metrics["final_error_m"] < 0.8


@pytest.mark.parametrize("name, ti", [("hybrid_plane", 10.0), ("hybrid_quadrotor", 5.0)])
def test_the_hold_integral_time_is_the_vehicles(name, ti):
    """Hovering within 3 m of its point, the position error is integrated at the vehicle's
    GUID_HOLD_ITIME (the tail-sitter's 5 s: with 10 s it hovered 0.8-1 m off its target for
    20-40 s in gusty wind before the 1 m arrival held): a standing 1 m error for 1 s adds 1/ti m."""
    ap = Autopilot(load_vehicle(name))
    assert ap.p.hold_integral_time_s == ti
    for _ in range(100):
        to = [1.0, 0.0, 0.0]
        ap._integrate_hold(to, False, 1.0, 0.01)
    assert to[0] == pytest.approx(1.0 + 1.0 / ti) and to[1] == 0.0
    assert ap.set_parameter("GUID_HOLD_ITIME", 20.0).accepted and ap.p.hold_integral_time_s == 20.0


@pytest.mark.parametrize("profile, limit_deg", [(None, 22.5), ("thesis", 11.25)])
def test_each_profile_steps_its_attitude_reference_by_its_own_limit(profile, limit_deg, monkeypatch):
    """GUID_ATT_LIM (22.5 deg) for the envelope profile, ATT_REF_LIM (the thesis' pi/16) for the
    thesis profile: with the thesis' step the LQRs' attitude error was capped at 11 deg and a gust
    that pitched the tail-sitter's wing down dived it in (26 of 500 turbulent envelope runs)."""
    import autopilot.core as core
    steps, law = [], core._control_law

    def spy(*args):
        steps.append(args[12])          # att_lim, rad
        return law(*args)
    monkeypatch.setattr(core, "_control_law", spy)
    fly("hybrid_quadrotor", [0, 0, -30], [[0, 0, -30]], duration_s=1.0, profile=profile)
    assert steps and all(a == pytest.approx(math.radians(limit_deg)) for a in steps)


@pytest.mark.parametrize("name, arrive_s, before_m", [("hybrid_plane", 34.9, 17.3), ("hybrid_quadrotor", 34.6, 6.4)])
def test_braking_on_the_wing_stops_at_the_target_in_a_gust_from_behind(name, arrive_s, before_m):
    """The arrival brakes by the way left, not only by a ramp of the airspeed: a 4 m/s gust from
    behind rising (and staying) as the braking began carried the vehicles past a 400 m leg's
    target (``before_m``: the quadplane 17 m, the tail-sitter 6 m)."""
    w = Wind.from_params(WindParams(gust_start_s=arrive_s + 0.5, gust_duration_s=3.0, gust_shape="ramp",
                                    gust_amplitude_ned_mps=(0.0, 4.0, 0.0)), duration_s=120)
    f = fly(name, [0, 0, -40], [[0, 400, -40]], wind=w, duration_s=120)
    k = f.phases.index(ARRIVE)
    assert f.t_s[k] == pytest.approx(arrive_s, abs=1.0)       # the gust comes as the braking begins
    assert f.crashed is None and f.metrics["final_error_m"] < 1.0
    assert f.x[:, 1].max() - 400.0 < 3.0


@pytest.mark.parametrize("floor_m", [15.0, 0.0])
def test_a_low_leg_is_cruised_at_the_wings_floor_and_descends_to_its_target_once_slow(floor_m):
    """GUID_WING_ALT: a leg at 10 m above home is flown on the wing at 15 m (climbed to hovering,
    descended to once braked): cruising at 10 m the gusts took the tail-sitter 2-3 m lower, below
    the envelope's 8 m.  With the floor at 0 the leg is cruised at its own height."""
    ap = Autopilot(load_vehicle("hybrid_quadrotor"), home_ned_m=(0.0, 0.0, 0.0))
    assert ap.set_parameter("GUID_WING_ALT", floor_m).accepted
    f = fly("hybrid_quadrotor", [0, 0, -10], [[0, 300, -10]], duration_s=120, autopilot=ap)
    assert f.crashed is None and f.metrics["final_error_m"] < 1.0
    cruise = np.array([p == FORWARD for p in f.phases])
    height = -f.x[cruise, 2]
    if floor_m:
        assert height.min() > floor_m - 1.0
    else:
        assert abs(np.median(height) - 10.0) < 1.0


@pytest.mark.parametrize("name, lift_only", [("hybrid_plane", True), ("hybrid_quadrotor", False)])
def test_departing_the_lift_rotors_feed_forward_is_the_trim_at_the_airspeed_flown(name, lift_only):
    """The control law's ``v_ff``: the lift rotors' feed-forward from the trim at the (lower) airspeed,
    the rest from the reference speed's trim; a vehicle whose rotors also propel it (the
    tail-sitter) keeps the reference's.  (A quadplane whose lift rotors were cut back for a wing not
    yet flying sank, pitched up and stalled in the departure.)"""
    ap = Autopilot(load_vehicle(name))
    fa, ia = ap._law_tables()
    speeds, xs, us, logs = (_segment(fa, ia, 3), _segment2(fa, ia, 4), _segment2(fa, ia, 5), _segment2(fa, ia, 6))

    def trim(v):
        x, u = np.empty(xs.shape[1]), np.empty(us.shape[1])
        _trim_at(v, speeds, xs, us, logs, x, u)
        return x, u
    x7 = trim(7.0)[0].copy()                   # flying the reference: the LQRs add nothing

    def law(v_ff):
        return _control_law(x7, np.zeros(3), fa, ia, 50.0, 0.0, 0.0, 0.0, 7.0, 7.0, v_ff, 1, 0.4, 0.5, 6.0, 22.0, 1.0, 0.0, 0.0)
    nr = ap.vehicle.n_rotors
    slow, fast = law(5.0), law(7.0)
    lift = rotor_groups(ap.vehicle) >= 0
    ff_step = trim(5.0)[1] - trim(7.0)[1]
    if lift_only:
        assert np.allclose(slow[:nr][lift], fast[:nr][lift] + ff_step[:nr][lift])
        assert np.abs(ff_step[:nr][lift]).max() > 1.0             # (a step worth testing)
        assert np.allclose(slow[:nr][~lift], fast[:nr][~lift]) and np.allclose(slow[nr:], fast[nr:])
    else:
        assert np.allclose(slow, fast)


def test_desaturation_gives_up_yaw_before_collective_where_the_axis_is_vertical():
    """Four rotors of one group, spins + + - -: a yaw demand that drives two of them below 0 V.
    Yaw-first, the mean (collective) and the roll/pitch parts are kept and just enough yaw is
    given up; otherwise (the axis horizontal: the tail-sitter's roll on the wing) the group is
    shifted up as a whole, keeping the yaw."""
    group = np.array([0, 0, 0, 0])
    spin = np.array([1.0, 1.0, -1.0, -1.0])
    ff = np.full(4, 8.0)
    rollpitch = np.array([1.0, -1.0, 0.5, -0.5])
    yaw = 10.0 * spin
    u = 8.0 + rollpitch + yaw
    u1 = u.copy()
    _desaturate(u1, ff, group, 22.0, spin, np.array([True]))
    assert u1.min() >= -1e-12 and u1.max() <= 22.0 + 1e-12
    assert u1.mean() == pytest.approx(u.mean())
    kept = ((u1 - u1.mean()) * spin).mean()
    assert 0.0 < kept < 10.0 and u1.min() == pytest.approx(0.0)
    assert np.allclose((u1 - u1.mean()) - kept * spin, rollpitch - (rollpitch * spin).mean() * spin)
    u2 = u.copy()
    _desaturate(u2, ff, group, 22.0, spin, np.array([False]))
    assert np.allclose(u2 - u2.mean(), u - u.mean()) and u2.min() == pytest.approx(0.0)


def test_cruise_ground_speed_in_wind():
    assert cruise_ground_speed_mps(13.0, (0.0, 0.0), (1.0, 0.0)) == pytest.approx(13.0)
    assert cruise_ground_speed_mps(13.0, (-8.0, 0.0), (1.0, 0.0)) == pytest.approx(5.0)     # head wind
    assert cruise_ground_speed_mps(13.0, (8.0, 0.0), (1.0, 0.0)) == pytest.approx(21.0)     # tail wind
    assert cruise_ground_speed_mps(13.0, (0.0, 5.0), (1.0, 0.0)) == pytest.approx(12.0)     # 5-12-13
    assert cruise_ground_speed_mps(13.0, (-20.0, 0.0), (1.0, 0.0)) == 1.0


def test_a_straight_leg_in_turbulence_across_the_wind_is_not_taken_for_circling(monkeypatch):
    """Run 497 of the tail-sitter's envelope campaign: two legs of 466 and 220 m across a 4.8 m/s
    wind in moderate turbulence.  The crab angle was computed with the instantaneous airspeed, so
    the turbulence swung the heading reference by +-7 deg at the turn rate's limit; the sum of
    those swings reached the "circling" full turn after 23 s, and the vehicle stopped twice
    mid-leg to face a target it was flying straight at (time ratio 1.71).  Now the crab uses the
    low-passed airspeed and the circling check the net turn."""
    said = _said(monkeypatch)
    res = _envelope_run("hybrid_quadrotor", 497)
    assert not [t for t in said if "circling" in t]
    legs = [leg for leg in res.legs if leg["kind"] == "goto"]
    assert [leg["outcome"] for leg in legs] == ["arrived", "arrived"]
    assert max(leg["time_ratio"] for leg in legs) < 1.5


def test_the_axial_sets_horizontal_authority_scales_their_horizontal_errors():
    """``h_auth`` = 0: the axial sets hold the attitude whatever the horizontal way to the goal and
    the horizontal velocity flown (the vehicle drifts), as if both were zero; the vertical part is
    untouched.  1 is the law as it was."""
    ap = Autopilot(load_vehicle("hybrid_plane"))
    fa, ia = ap._law_tables()
    x = np.asarray(ap.vehicle.resting_state(), float).copy()
    x[2] = -10.0

    def law(state, t0, t1, h_auth, t2=-1.0):
        return _control_law(state, np.zeros(3), fa, ia, t0, t1, t2, 0.0, 0.0, 0.0, 0.0, 4, 0.4, 0.5, 6.0,
                            22.0, h_auth, 0.0, 0.0)
    still = law(x, 0.0, 0.0, 1.0)
    drifting = x.copy()
    drifting[3:5] = (2.0, -1.5)                  # level: body x, y are north, east
    assert np.allclose(law(drifting, 5.0, 3.0, 0.0), still)
    assert not np.allclose(law(drifting, 5.0, 3.0, 1.0), still)
    assert not np.allclose(law(x, 5.0, 3.0, 0.5), still)
    assert not np.allclose(law(x, 0.0, 0.0, 0.0, t2=-3.0), law(x, 0.0, 0.0, 0.0))      # the climb is kept


def _envelope_run(vehicle: str, run: int, keep: bool = False, **changes):
    """Run ``run`` of ``vehicle``'s envelope campaign (``fly_run``), with the spec's fields
    ``changes`` replaced (``seed=2024``, ``autopilot={...}``)."""
    from autopilot.campaign.run import fly_run
    from autopilot.campaign.spec import find_spec, load_spec
    spec = load_spec(find_spec(f"envelope_{vehicle}"))
    return fly_run(dataclasses.replace(spec, **changes) if changes else spec, run, keep=keep)


def _said(monkeypatch):
    import autopilot.core as core
    said, say = [], core.Autopilot._say

    def spy(self, severity, text):
        said.append(text)
        return say(self, severity, text)
    monkeypatch.setattr(core.Autopilot, "_say", spy)
    return said


def test_a_take_off_into_a_gust_climbs_level_near_the_ground():
    """Run 413 of the quadplane's envelope campaign: lift-off in a 6 m/s wind from behind the right
    wing with a 14 m/s gust.  The fin yawed the plane round, the hover sets leaned it 27 deg
    against the air to hold its point, and at 0.47 m a wing tip (1 m from its centre) touched the
    ground.  Now the axial sets' horizontal authority grows with the height over the first two
    reaches of the vehicle: it climbs level, drifts, and comes back once clear."""
    res = _envelope_run("hybrid_plane", 413, keep=True)
    assert res.flown.crashed is None
    assert [leg["outcome"] for leg in res.legs] == ["arrived", "arrived", "arrived"]
    f = res.flown
    low = -f.x[:, 2] < 2.0
    q = f.x[low][:, 6:10]
    tilt = np.degrees(np.arccos(np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0)))
    assert tilt.max() < 22.0


def test_on_its_gear_the_heading_follows_the_vehicle():
    """Run 382 of the quadplane's envelope campaign on master seed 2024: lift-off in a 12 m/s gust
    from behind.  Holding its heading on the ground against the gust's yaw, the LQRs spent half the
    lift rotors' differential on it (the rear right rotor at the bus voltage), and the plane
    pitched 16 deg onto its tail: crashed 0.85 s after the rotors spun up.  Now, on
    its gear, the heading reference follows the vehicle (as ArduPilot resets its yaw target while
    landed): it lifts off, weathervanes into the wind and flies both legs."""
    res = _envelope_run("hybrid_plane", 382, keep=True, seed=2024)
    assert res.flown.crashed is None
    assert [leg["outcome"] for leg in res.legs] == ["arrived", "arrived", "arrived"]


def test_a_target_the_turn_cannot_reach_is_faced_again_not_looped_to(monkeypatch):
    """Run 409 of the quadplane's envelope campaign: a 48 m leg up a 7.5 m/s wind.  The gusts
    yawed the hovering plane off the leg, it departed 30 deg off, and on the wing (6 deg/s) it
    could not turn onto the target before passing it.  It flew a loop, was blown 450 m downwind,
    and the leg timed out.  The rehearsed turn shows such a target falling behind (a target
    abeam inside the turn, or behind), and not one ahead; run 409 now arrives without a loop
    (its alignment no longer waits out the half turn's 14 s with the nose held off by the fin, so
    it departs facing the target and the rehearsal is not needed there)."""
    ap = Autopilot(load_vehicle("hybrid_plane"))
    ap.heading_ref, ap.v_ref, ap._airspeed_lp, ap._wind = 0.0, 13.0, 13.0, [0.0, 0.0]
    assert ap._turn_reaches([400.0, 100.0])          # ahead and a little off: turned to
    assert not ap._turn_reaches([20.0, 60.0])        # abeam, inside the 124 m turn
    assert not ap._turn_reaches([-30.0, 40.0])       # behind
    said = _said(monkeypatch)
    # (the leg on the wing, as then, whatever the leg-time model would choose for it)
    res = _envelope_run("hybrid_plane", 409, keep=True, autopilot={"leg_choice": 2})
    assert not [t for t in said if "circling" in t]
    legs = [leg for leg in res.legs if leg["kind"] == "goto"]
    assert [leg["outcome"] for leg in legs] == ["arrived", "arrived"]
    f, leg = res.flown, legs[0]
    during = (f.t_s >= leg["t_start_s"]) & (f.t_s <= leg["t_start_s"] + leg["duration_s"])
    away = np.hypot(f.x[during, 0] - leg["target_n_m"], f.x[during, 1] - leg["target_e_m"])
    assert away.max() < 120.0                   # (450 m, looping)


def test_a_turn_into_a_strong_head_wind_is_not_taken_for_out_of_reach(monkeypatch):
    """Runs 137 and 155 of the quadplane's envelope campaign: legs of 397 and 314 m into an
    11-12 m/s head wind, 4-6 m/s over the ground.  A turning circle of the ground speed's radius
    put targets 35-60 m ahead and 25-40 deg off inside it, and the plane stopped to face them
    (35-40 s lost); the rehearsed turn reaches them."""
    said = _said(monkeypatch)
    for run, leg in ((137, 2), (155, 2)):
        res = _envelope_run("hybrid_plane", run)
        row = res.legs[leg]
        assert row["outcome"] == "arrived" and row["time_ratio"] < 1.6
    assert not [t for t in said if "out of the turn" in t]


@pytest.mark.parametrize("name", ["hybrid_quadrotor", "hybrid_plane"])
def test_the_climb_reference_matches_a_climbing_trim(name):
    """The wing-borne reference on a flight path (the control law's ``gamma``) is the level trim
    plus its slope (``climb_slopes``): checked against the trim solved at that path, 5 deg up
    and down at the forward set's airspeed, and the identity at 0."""
    from autopilot.control_law import _climb_at
    from autopilot.design.trim import trim
    ap = Autopilot(load_vehicle(name))
    fa, ia = ap._law_tables()
    speeds, xs, us, logs = (_segment(fa, ia, 3), _segment2(fa, ia, 4), _segment2(fa, ia, 5), _segment2(fa, ia, 6))
    dxs, dus, rots = _segment2(fa, ia, 11), _segment2(fa, ia, 12), _segment2(fa, ia, 13)
    v = 13.0
    x0, u0 = np.empty(ap.vehicle.nx), np.empty(ap.vehicle.nu)
    _trim_at(v, speeds, xs, us, logs, x0, u0)
    x, u = x0.copy(), u0.copy()
    _climb_at(v, 0.0, speeds, dxs, dus, rots, x, u)
    assert np.array_equal(x, x0) and np.array_equal(u, u0)

    def pitch_deg(q):
        w, qx, qy, qz = q
        return math.degrees(math.asin(2.0 * (w * qy - qz * qx)))
    for gamma_deg in (5.0, -5.0):
        g = math.radians(gamma_deg)
        x, u = x0.copy(), u0.copy()
        _climb_at(v, g, speeds, dxs, dus, rots, x, u)
        calm = ap.vehicle.with_wind(Wind.calm())
        tp = trim(calm, v, g, guess=trim(calm, v, 0.0), multistart=False)    # (the level trim's branch)
        assert tp.success
        assert pitch_deg(x[6:10]) == pytest.approx(pitch_deg(tp.x[6:10]), abs=0.3)
        assert pitch_deg(x[6:10]) - pitch_deg(x0[6:10]) == pytest.approx(gamma_deg, rel=0.15)
        nr = ap.vehicle.n_rotors
        # (linear in the path: the rotors' voltage grows faster than that, within a fifth at 5 deg)
        assert np.all(np.abs(u[:nr] - tp.u[:nr]) <= 0.2 * np.abs(tp.u[:nr] - u0[:nr]) + 0.05)
        assert np.abs(x[3:6] - tp.x[3:6]).max() < 0.1                    # body velocity, m/s: the angle of attack kept
        assert (u[:nr].sum() - u0[:nr].sum()) * gamma_deg > 0.0          # more thrust to climb


@pytest.mark.parametrize("run, before_m", [(411, 9.4), (387, 9.3)])
def test_the_wing_climbs_through_the_air_in_a_downdraft(run, before_m):
    """Runs 411 and 387 of the tail-sitter's envelope campaign: forward legs through 10 s of air
    sinking at 2.8-3.1 m/s (moderate turbulence).  The wing-borne LQRs, with the wind in their
    velocity reference and the height error seen within 3 m, let the vehicle sink with the air:
    9.3-9.4 m below the leg's lower end.  Now the flight path through the air climbs against the
    draft (``_wing_path``)."""
    res = _envelope_run("hybrid_quadrotor", run, keep=True)
    legs = [leg for leg in res.legs if leg["kind"] == "goto"]
    assert [leg["outcome"] for leg in legs] == ["arrived", "arrived"]
    # within the envelope's 5 m (run 387 leg 1: 3.9 m, 4.6 m since the cross wind's crab is no
    # longer flown at the turn speed, which meets the draft at another time)
    assert max(leg["altitude_loss_m"] for leg in legs) < 5.0 < before_m


@pytest.mark.parametrize("vehicle, run, leg, before_m", [("hybrid_quadrotor", 5, 1, 5.3), ("hybrid_quadrotor", 91, 1, 6.2),
                                                        ("hybrid_quadrotor", 451, 2, 6.0), ("hybrid_plane", 441, 2, 5.5)])
def test_the_transition_climbs_through_the_air_in_a_downdraft(vehicle, run, leg, before_m):
    """Runs of the envelope campaigns whose transition met air sinking at 1.5-4 m/s (moderate
    turbulence): held level through the air, the departing vehicle sank with it, 5.3-6.2 m
    below the leg's lower end (the tail-sitter as it pitched over onto the wing).  Now, departing
    faster than the axial speed, the flight path through the air climbs against the draft as
    on the wing (``_wing_path``, climbs only)."""
    res = _envelope_run(vehicle, run, keep=True)
    assert res.flown.crashed is None
    legs = [x for x in res.legs if x["kind"] == "goto"]
    assert [x["outcome"] for x in legs] == ["arrived", "arrived"]
    assert res.legs[leg]["altitude_loss_m"] < 5.0 < before_m


@pytest.mark.parametrize("bearing_deg", [90.0, -150.0])
def test_aligning_the_hover_turns_with_its_reference(bearing_deg):
    """Facing a target hovering (phase align), the LQRs' heading error is clipped at 3 deg: alone,
    it turned the quadplane at about 3 deg/s, so ALIGN ran to its time limit (14 s) even in calm
    air and the plane departed up to 60 deg off.  Now the heading reference's rate is their
    body-rate reference too: it faces the target in half the time and departs facing it."""
    from autopilot.guidance import wing_heading
    b = math.radians(bearing_deg)
    f = fly("hybrid_plane", [0, 0, -30], [[200.0 * math.cos(b), 200.0 * math.sin(b), -30.0]], duration_s=20)
    dt = float(np.diff(f.t_s).mean())
    assert f.phases.count("align") * dt < 9.0
    k = f.phases.index("depart")
    assert abs(math.degrees(wrap_pi(wing_heading(f.x[k, 6:10]) - b))) < 4.0


@pytest.mark.parametrize("vehicle, short_m, long_m", [("hybrid_plane", 60.0, 100.0), ("hybrid_quadrotor", 35.0, 80.0)])
def test_a_short_leg_is_flown_hovering(vehicle, short_m, long_m):
    """A target abeam in calm air: the leg-time model hovers legs up to 72 m (quadplane) and 59 m
    (tail-sitter), which aligned, transitioned and braked on the wing take longer; hovering at the
    axial speed they are well within the envelope's time.  A longer leg is flown on the wing."""
    f = fly(vehicle, [0, 0, -30], [[0, short_m, -30]], duration_s=60)
    assert "depart" not in f.phases and f.crashed is None and f.metrics["final_error_m"] < 1.0
    assert f.metrics["settle_time_s"] < 1.5 * (short_m / 13.0 + 20.0)
    f = fly(vehicle, [0, 0, -30], [[0, long_m, -30]], duration_s=15)
    assert "depart" in f.phases


def test_hovering_down_a_tail_wind_makes_it_good():
    """Hovering to a goto's target, the axial speed limit (a speed over the ground) is raised by
    the tail wind along the way, within the braking profile to the target: the axial limit down a
    7.4 m/s wind asked the quadplane braked from the wing to fly backwards through the air, and it
    crawled its last 150 m at 3.8 m/s.  Into the wind, or across it, the limit is the axial one;
    the height's share of the carrot is the axial carrot's (at least HOVER_HEIGHT_CARROT_M)."""
    from autopilot.core import HOVER_HEIGHT_CARROT_M
    ap = Autopilot(load_vehicle("hybrid_plane"))
    kp, va = ap.p.position_gain_per_s, ap.p.axial_max_speed_mps
    axial = va / kp
    ap._wind = [5.0, 0.0]
    to = [100.0, 0.0, -20.0]
    c = ap._downwind_carrot_m(to, 100.0, axial)
    assert math.hypot(to[0], to[1]) == pytest.approx((va + 5.0) / kp)     # axial + tail, over kp
    # the height's share: the axial carrot's, at least HOVER_HEIGHT_CARROT_M (1.2 and 3 m here)
    assert to[2] == pytest.approx(-max(20.0 * axial / math.hypot(100.0, 20.0), HOVER_HEIGHT_CARROT_M))
    assert c == pytest.approx(math.hypot(to[0], to[2]))                   # (the law leaves it so)
    # braking to the target: at most sqrt(va^2 + 2 a d) (at 20 m: 7 < 3 + 5 m/s)
    to = [20.0, 0.0, 0.0]
    ap._downwind_carrot_m(to, 20.0, axial)
    assert to[0] == pytest.approx(math.sqrt(va * va + 2.0 * ap.p.acceleration_mps2 * 20.0) / kp)
    to = [4.0, 0.0, 0.0]                                   # within the carrot: the target itself
    assert ap._downwind_carrot_m(to, 4.0, axial) == axial and to == [4.0, 0.0, 0.0]
    for wind in ([-5.0, 0.0], [0.0, 5.0]):
        ap._wind = wind
        to = [100.0, 0.0, -20.0]
        assert ap._downwind_carrot_m(to, 100.0, axial) == axial and to[2] == -20.0


def test_a_leg_down_a_tail_wind_is_hovered_as_far_as_the_time_allows():
    """Down a tail wind hovering makes good the wind too, and the leg-time model hovers longer
    legs: departing a 114 m leg down a 4.8 m/s wind (campaign run 72) the quadplane never reached
    the wing's speed, braked from 9 m/s and overshot by 49 m.  150 m down a 5 m/s wind (the nose
    weathervaned into it, the target behind) is hovered at more than twice the axial speed and
    arrives within the envelope's time; into the wind, the nose on the target, the same leg is
    flown on the wing."""
    ap = Autopilot(load_vehicle("hybrid_plane"))
    for wn, hovered in ((5.0, True), (-5.0, False)):
        w = Wind.from_params(WindParams(steady_ned_mps=(wn, 0.0, 0.0)), duration_s=120)
        f = fly("hybrid_plane", [0, 0, -30], [[0, 0, -30], [150, 0, -30]], wind=w, duration_s=25 if not hovered else 60)
        assert ("depart" not in f.phases) == hovered and f.crashed is None
        if hovered:
            assert f.metrics["final_error_m"] < 1.0 and f.metrics["overshoot_m"] < 5.0
            assert np.linalg.norm(f.x[:, 3:6], axis=1).max() > 2.0 * ap.p.axial_max_speed_mps
            # the first target (the start) is held 3 s before the leg is sent
            assert f.metrics["settle_time_s"] - 3.0 < 1.5 * (150.0 / 18.0 + 20.0)


def test_braking_across_the_wind_the_crab_grows_as_the_airspeed_falls():
    """Braking from the wing, the heading keeps turning to the crab that holds the track on the
    target (as in cruise) while the airspeed is above the wind's: held at its cruise value, the
    crab let a 6 m/s cross wind carry the braking quadplane 20 m off its track."""
    w = Wind.from_params(WindParams(steady_ned_mps=(0.0, -6.0, 0.0)), duration_s=120)
    f = fly("hybrid_plane", [0, 0, -30], [[0, 0, -30], [300, 0, -30]], wind=w, duration_s=90)
    arriving = np.array([p == "arrive" for p in f.phases]) & (f.x[:, 0] > 50.0)
    k = int(np.argmax(arriving))
    assert arriving.any() and f.crashed is None and f.metrics["final_error_m"] < 1.0
    assert np.abs(f.x[k:, 1]).max() < 17.0                  # (20.4 m with the cruise's crab)


def test_aligning_in_a_wind_that_holds_the_nose_off_departs_once_its_reference_has_waited():
    """Facing a target across a 7 m/s wind, the quadplane's fin holds its nose off the target;
    the envelope profile departs 5 s (ALIGN_GRACE_S) after the heading reference faces it, not
    after the half turn's 14 s whatever the turn (a quarter turn waited 14 s for nothing)."""
    from autopilot.core import ALIGN_GRACE_S, ALIGN_RATE_DEGPS
    w = Wind.from_params(WindParams(steady_ned_mps=(-7.0, 0.0, 0.0)), duration_s=80)
    f = fly("hybrid_plane", [0, 0, -30], [[0, 0, -30], [0, 200, -30]], wind=w, duration_s=40)
    dt = float(np.diff(f.t_s).mean())
    aligning = f.phases.count("align") * dt
    assert "depart" in f.phases and f.crashed is None
    assert aligning < 90.0 / ALIGN_RATE_DEGPS + ALIGN_GRACE_S + 1.0 < 180.0 / ALIGN_RATE_DEGPS + 5.0


def test_the_still_air_hover_lqr_is_unstable_in_a_wind_the_hover_sets_are_not():
    """The quadplane hovering in 8 m/s of air (leaning into it on its lift rotors, the hover
    sets' trim) under the still-air axial LQR oscillates unstably (the wing carries part of it);
    under the hover set designed there, and under the 4 m/s one there and in still air, the
    loop is stable with margin.  Hovering in 8 m/s gusting to 12-14 the axial set swung the
    plane +-20 deg in pitch and its height by 5-9 m."""
    from autopilot.design.poles import closed_loop_max_real
    ap = Autopilot(load_vehicle("hybrid_plane"))
    sets = {s.name: s for s in ap.active_sets()}
    v = ap.vehicle
    axial, w4, w8 = sets["axial"], sets["axial_wind_4"], sets["axial_wind_8"]
    assert (w4.use, w8.use, w4.airspeed_mps, w8.airspeed_mps) == ("hover", "hover", 4.0, 8.0)
    # the hover sets' trims lean into the air (pitch down), the pusher idle: not the wing's
    for s in (w4, w8):
        q = s.x_trim[6:10]
        assert math.degrees(math.asin(2.0 * (q[0] * q[2] - q[3] * q[1]))) < -1.0
        assert s.u_trim[4] < 0.5 < sets["transition_low"].u_trim[4]
    assert closed_loop_max_real(v, w8.x_trim, axial.K, w8.u_trim) > 0.0
    assert closed_loop_max_real(v, w8.x_trim, w8.K, w8.u_trim) < -0.4
    assert closed_loop_max_real(v, w4.x_trim, w4.K, w4.u_trim) < -0.4
    assert closed_loop_max_real(v, axial.x_trim, w4.K, axial.u_trim) < -0.2
    # the thesis profile has none: its hover is the thesis' axial set alone
    ap._law_tables()
    assert ap._hover_air_max == 8.0
    ap.p, ap._tables = dataclasses.replace(ap.p, guidance_profile=1), None
    ap._law_tables()
    assert not [s for s in ap.active_sets() if s.use == "hover"] and ap._hover_air_max == 0.0


def test_the_pole_table_command_prints_the_hover_sets_closed_loops(capsys):
    """``python -m autopilot.design.poles`` (docs/autopilot.md's table): at the hover's trims in
    still air and in 8 m/s of air, the quadplane's still-air axial set is stable in the one and
    not in the other, its hover sets stable in both."""
    from autopilot.design.poles import main
    assert main(["--vehicle", "hybrid_plane", "--airspeeds", "0,8"]) == 0
    rows = {}
    for line in capsys.readouterr().out.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].split(" ")[0] in ("axial", "axial_wind_4", "axial_wind_8"):
            rows[cells[0].split(" ")[0]] = [float(c) for c in cells[1:]]
    assert set(rows) == {"axial", "axial_wind_4", "axial_wind_8"}
    assert rows["axial"][0] < -0.5 and rows["axial"][1] > 0.0
    assert max(rows["axial_wind_4"] + rows["axial_wind_8"]) < -0.1


@pytest.mark.parametrize("name, profile, hover_wind", [("hybrid_plane", None, True),
                                                        ("hybrid_plane", "thesis", False),
                                                        ("hybrid_quadrotor", None, False)])
def test_hovering_in_a_head_wind_blends_the_hover_sets_by_the_air_past_the_nose(name, profile, hover_wind,
                                                                                  monkeypatch):
    """Holding a point nose into a steady 6 m/s wind: the envelope profile's quadplane flies its
    hover sets (flag bit 3), the blend and the reference trim at the air's speed past the nose
    (6 m/s once the wind's low-pass has settled, the carrot's velocity nearly nothing); the thesis
    profile and the tail-sitter (no hover sets) never."""
    import autopilot.core as core
    calls, law = [], core._control_law

    def spy(*args):
        calls.append((args[8], args[9], args[10], args[11]))      # v_ref, v_blend, v_ff, flags
        return law(*args)
    monkeypatch.setattr(core, "_control_law", spy)
    w = Wind.from_params(WindParams(steady_ned_mps=(-6.0, 0.0, 0.0)), duration_s=60)
    f = fly(name, [0, 0, -30], [[0, 0, -30]], wind=w, duration_s=40, profile=profile)
    assert f.crashed is None
    late = calls[-100:]
    if hover_wind:
        assert all(c[3] & 8 and c[3] & 4 for c in late)
        assert all(c[0] == c[1] == c[2] == pytest.approx(6.0, abs=0.3) for c in late)
    else:
        assert not any(c[3] & 8 for c in calls)


def test_braking_from_the_wing_hovers_once_the_reference_falls_to_the_wind(monkeypatch):
    """A vehicle with hover gain sets (the quadplane) braking from the wing stops braking on the
    wing once its reference airspeed falls to the low-passed wind's speed (at most the hover
    sets' 8 m/s): below it the wing cannot hold its track, and gusts from the side or behind
    carried the braking quadplane 15-28 m past its target and up to 50 m off its track.  From
    there it hovers (the hover sets, flag bit 3) to the target.  The thesis profile brakes down
    the ramp as before."""
    import autopilot.core as core
    calls, law = [], core._control_law

    def spy(*args):
        calls.append((args[8], args[11]))          # v_ref (the hover sets' air past the nose with flag bit 3), flags
        return law(*args)
    monkeypatch.setattr(core, "_control_law", spy)
    w = Wind.from_params(WindParams(steady_ned_mps=(0.0, -6.0, 0.0)), duration_s=120)
    f = fly("hybrid_plane", [0, 0, -30], [[0, 0, -30], [300, 0, -30]], wind=w, duration_s=80)
    assert f.crashed is None and f.metrics["final_error_m"] < 1.0 and f.metrics["overshoot_m"] < 3.0
    # off the wing and not yet hovering (flag bits 0 and 3 clear) the reference speed was braked
    # down the ramp to about the wind's 6 m/s, then went at once to the hover sets: none between
    braking = [i for i, (v, fl) in enumerate(calls) if not fl & 9 and v > 0.0]
    assert braking and min(calls[i][0] for i in braking) > 5.0
    assert calls[braking[-1] + 1][1] & 8


def _wing_speed_refs(monkeypatch) -> list:
    """The reference airspeeds the control law is given on the wing (flag bit 0: forward), appended
    to the returned list as the flight goes."""
    import autopilot.core as core
    refs, law = [], core._control_law

    def spy(*args):
        if args[11] & 1:
            refs.append(args[8])
        return law(*args)
    monkeypatch.setattr(core, "_control_law", spy)
    return refs


def test_cruising_into_a_head_wind_flies_faster(monkeypatch):
    """The envelope profile's cruise airspeed rises by GUID_HWIND_GAIN (both vehicles 0.5) times
    the head wind along the way, up to AIRSPEED_MAX (17 m/s): a 14 m/s gust against the 13 m/s
    cruise held the quadplane still over the ground for 20 s.  Down a tail wind, with the gain 0
    and in the thesis profile, the cruise stays at 13 m/s."""
    refs = _wing_speed_refs(monkeypatch)
    for name in ("hybrid_plane", "hybrid_quadrotor"):
        ap = Autopilot(load_vehicle(name))
        assert (ap.p.headwind_speed_gain, ap.p.max_airspeed_mps) == (0.5, 17.0)
    off = Autopilot(load_vehicle("hybrid_plane"))
    assert off.set_parameter("GUID_HWIND_GAIN", 0.0).accepted
    for wn, profile, name, pilot, top in ((-6.0, None, "hybrid_plane", None, 16.0),
                                          (-10.0, None, "hybrid_plane", None, 17.0),
                                          (6.0, None, "hybrid_plane", None, 13.0),
                                          (-6.0, "thesis", "hybrid_plane", None, 13.0),
                                          (-6.0, None, "hybrid_plane", off, 13.0),
                                          (-6.0, None, "hybrid_quadrotor", None, 16.0)):
        refs.clear()
        w = Wind.from_params(WindParams(steady_ned_mps=(wn, 0.0, 0.0)), duration_s=120)
        f = fly(name, [0, 0, -40], [[0, 0, -40], [600, 0, -40]], wind=w, duration_s=60, profile=profile,
                autopilot=pilot)
        assert f.crashed is None and "forward" in f.phases
        assert max(refs) == pytest.approx(top, abs=0.3), (wn, profile, name, pilot is not None)


def test_the_turn_speed_ends_at_the_crab(monkeypatch):
    """The tail-sitter turns on the wing at TURN_SPEED (11.5 m/s) while its path through the air
    points more than 10 deg off where it should: in the envelope profile, the heading crabbed
    against the wind that makes good the track, not the target's bearing (in a 5 m/s cross wind
    the path through the air points 23 deg off the bearing for the whole leg: the tail-sitter flew
    whole legs at the turn speed, just above its slowest wing-borne trim, and gusts sank it 5-11 m)."""
    refs = _wing_speed_refs(monkeypatch)
    assert Autopilot(load_vehicle("hybrid_quadrotor")).p.turn_speed_mps == 11.5
    w = Wind.from_params(WindParams(steady_ned_mps=(0.0, -5.0, 0.0)), duration_s=120)
    f = fly("hybrid_quadrotor", [0, 0, -40], [[0, 0, -40], [600, 0, -40]], wind=w, duration_s=50)
    assert f.crashed is None and "forward" in f.phases
    assert refs[-1] == pytest.approx(13.0, abs=0.05) and max(refs) == pytest.approx(13.0, abs=0.3)


def test_hovering_far_from_the_goal_the_carrot_keeps_the_height_error():
    """Hovering to a goal farther than the carrot, the carrot (cut along the 3-D way) keeps at
    least HOVER_HEIGHT_CARROT_M of the height error, the downwind carrot too: cut along the way,
    3 m below a target 90 m away the LQRs saw 0.2 m, and a downdraft sank the quadplane hovering
    a leg at 10 m to 6.8 m above the ground.  A small error, or one near the goal, is kept whole."""
    from autopilot.core import HOVER_HEIGHT_CARROT_M as H
    ap = Autopilot(load_vehicle("hybrid_plane"))
    carrot = ap.p.axial_max_speed_mps / ap.p.position_gain_per_s
    for to, seen in (([90.0, 0.0, 5.0], H), ([90.0, 0.0, -2.0], -2.0), ([0.0, 60.0, 40.0], 40.0 * carrot / math.hypot(60, 40))):
        dz = ap._height_carrot_m(to, carrot)
        d = math.sqrt(to[0] ** 2 + to[1] ** 2 + dz ** 2)
        assert dz * carrot / d == pytest.approx(seen)            # what the control law's cut leaves
    assert ap._height_carrot_m([3.0, 0.0, 2.0], carrot) == 2.0   # within the carrot: whole
    ap._wind = [5.0, 0.0]
    to = [100.0, 0.0, -5.0]
    c = ap._downwind_carrot_m(to, 100.0, carrot)
    assert to[2] == -H and c == pytest.approx(math.hypot(to[0], to[2]))


def test_the_sink_is_measured_from_the_lower_of_the_legs_start_and_target():
    """The floor under a goto is the lower of the leg's start and its target (a climb or a descent
    to the target is no sink), under a held point the point; none while a velocity setpoint moves
    the point."""
    ap = Autopilot(load_vehicle("hybrid_plane"))
    ap.phase, ap.hold = HOLD, np.array([0.0, 0.0, -10.0])
    assert ap._sink_m(-8.0) == pytest.approx(2.0) and ap._sink_m(-12.0) == 0.0
    ap.phase, ap.target = ARRIVE, np.array([50.0, 0.0, -10.0])
    ap._leg_start_down = -30.0                                  # descending 30 -> 10 m
    assert ap._sink_m(-20.0) == 0.0 and ap._sink_m(-9.0) == pytest.approx(1.0)
    ap.target, ap._leg_start_down = np.array([50.0, 0.0, -30.0]), -10.0   # climbing 10 -> 30 m
    assert ap._sink_m(-20.0) == 0.0 and ap._sink_m(-8.5) == pytest.approx(1.5)
    ap._vel = (0.0, 0.0, -1.0)
    assert ap._sink_m(-8.5) == 0.0


def _lowest_in_a_downdraft(monkeypatch, sink: bool) -> float:
    """The quadplane holding 10 m in a steady 10 m/s wind, hit by a 1-cos downdraft of 6 m/s
    over 4 s: its lowest height (m)."""
    import autopilot.core as core
    if not sink:
        monkeypatch.setattr(core.Autopilot, "_sink_m", lambda self, down_m: 0.0)
    w = Wind.from_params(WindParams(steady_ned_mps=(-10.0, 0.0, 0.0), gust_start_s=30.0, gust_duration_s=4.0,
                                    gust_amplitude_ned_mps=(0.0, 0.0, 6.0)), duration_s=50)
    f = fly("hybrid_plane", [0, 0, -10], [[0, 0, -10]], wind=w, duration_s=45, script=lambda t, ap, tr: False)
    assert f.crashed is None
    return float(-f.x[f.t_s > 25.0, 2].max())


def test_a_downdraft_on_the_hover_meets_the_full_height_error_once_sunk(monkeypatch):
    """Sunk below its floor the axial sets see their height error whole (to 3 m), not clipped at
    twice their Bryson height (1 m on the quadplane): hovering at 10 m in a downdraft in the
    envelope campaigns' turbulence the quadplane sat 2.4 m low on 14-15 V for 1.5 s and touched
    7.3 m.  Here the lowest point is 7.9 m with it, 6.2 m without."""
    with_it = _lowest_in_a_downdraft(monkeypatch, True)
    without = _lowest_in_a_downdraft(monkeypatch, False)
    print(f"lowest {with_it:.2f} m, clipped {without:.2f} m")
    assert with_it > 7.5 and with_it - without > 1.0


def _hover_in_wind(span_wind_mps, from_deg=0.0, speed_mps=12.0, seed=3):
    """The tail-sitter holding its point (belly north) for 60 s in a steady wind from ``from_deg``
    with moderate turbulence, with GUID_SPAN_WIND set: (lowest height, largest horizontal
    distance from the point after 15 s, the last heading reference, the last heading across the
    autopilot's low-passed wind)."""
    to = math.radians(from_deg + 180.0)
    w = Wind.from_params(WindParams(steady_ned_mps=(speed_mps * math.cos(to), speed_mps * math.sin(to), 0.0),
                                    turbulence="moderate", seed=seed), duration_s=100)
    seen = {"low": 1e9, "off": 0.0}

    def script(t, ap, truth):
        if t == 0.0:
            assert ap.set_parameter("GUID_SPAN_WIND", span_wind_mps).accepted
        p = truth.position_ned_m
        seen["low"] = min(seen["low"], -float(p[2]))
        if t > 15.0:
            seen["off"] = max(seen["off"], math.hypot(float(p[0]), float(p[1])))
        if ap._wind is not None:
            seen["heading"], seen["across"] = ap.heading_ref, math.atan2(ap._wind[1], ap._wind[0]) + 0.5 * math.pi
        return t > 60.0

    f = fly("hybrid_quadrotor", [0, 0, -30], [], wind=w, duration_s=62, script=script)
    assert f.crashed is None
    return seen["low"], seen["off"], seen["heading"], seen["across"]


def test_the_tail_sitter_hovers_with_its_span_into_the_wind():
    """Hovering, the tail-sitter's wing faces the air broadside and its axial sets' closed loops
    are unstable from 7-8 m/s of air there: in 12 m/s of wind on its belly, with moderate
    turbulence, it tumbled and lost 20 m. With GUID_SPAN_WIND (its 2 m/s) the heading turns
    across the wind, the air along the span, and it holds its point."""
    assert Autopilot(load_vehicle("hybrid_quadrotor")).p.span_wind_mps == 2.0
    assert Autopilot(load_vehicle("hybrid_plane")).p.span_wind_mps == 0.0      # it weathervanes
    low, off, heading, across = _hover_in_wind(2.0)
    assert abs(wrap_pi(2.0 * (heading - across))) < math.radians(2.0)     # the span along the wind
    assert low > 29.0 and off < 3.0
    low_broadside, _, heading, _ = _hover_in_wind(0.0)
    print(f"\nhovering in 12 m/s on its belly: span into the wind, lowest {low:.2f} m of 30, at most {off:.2f} m "
          f"off after 15 s; broadside, lowest {low_broadside:.2f} m")
    assert heading == 0.0 and low_broadside < 20.0


def test_a_transition_after_a_climb_holds_the_height_hovered_at(monkeypatch):
    """A leg that climbs first departs within CLIMB_FIRST_M (2 m) of the height it climbed to,
    still climbing: the transition holds that height (the hold's), not the one it passed at the
    switch (1.9 m lower: the tail-sitter cut its rotors for the difference as it pitched over, and
    sank 8 m in a downdraft, to 7.8 m above the ground)."""
    seen = {}
    orig = Autopilot.update

    def update(self, truth):
        u = orig(self, truth)
        if self.phase == DEPART and "level" not in seen:
            seen["level"], seen["at"] = self._level_down, float(truth.position_ned_m[2])
        return u

    monkeypatch.setattr(Autopilot, "update", update)
    fly("hybrid_quadrotor", [0, 0, -10], [[150, 0, -10]], duration_s=30,
        script=lambda t, ap, truth: "level" in seen)
    assert seen["level"] == pytest.approx(-15.0)                 # GUID_WING_ALT
    assert seen["at"] > -15.0 + 0.3                              # still below it when departing


@pytest.mark.parametrize("run, leg, before", [(490, 2, "82.8 m lost hovering broadside at its target in 11-13 m/s of air"),
                                              (156, 0, "turned just after lift-off: tumbled, touchdown at 8.7 m/s"),
                                              (209, 1, "turned braking from the wing at 7 m/s: pitched over, 27 m lost")])
def test_the_span_turns_into_the_wind_hovering_only(run, leg, before):
    """Runs of the tail-sitter's envelope campaign: 490 failed without the span rule; 156 and
    209 failed with it turning off the ground (TAKEOFF_CLEAR_REACHES) or faster than the axial
    speed over the ground."""
    res = _envelope_run("hybrid_quadrotor", run, keep=True)
    assert res.flown.crashed is None, before
    assert [x["outcome"] for x in res.legs] == ["arrived"] * 3, before
    assert res.legs[leg]["altitude_loss_m"] < 5.0, before
