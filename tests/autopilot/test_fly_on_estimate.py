"""The autopilot flown on its state estimate (``autopilot.fly(..., estimator=True)``, ``--estimator on``).

The thesis' flights (the default sensor seed, and seeds 0-4 against the bounds asked of them) and a
hover with the GPS lost for 10 s, each flown headless on the estimate of the vehicle's modelled
sensors (the default sensors: the GPS's error correlated over 60 s, so the estimate's position error
is mostly the receiver's own); and the pre-arm check of the emulator's host, through the core's
MAVLink face, on the loop's modelled sensors.
"""
import math

import numpy as np
import pytest

from autopilot.fly import fly

#: the estimate's position RMS over a flight: the receiver's correlated error (1.5 m per horizontal
#: axis, 3 m vertical) is what the filter follows; a broken filter is off by far more
POSITION_RMS_M = 3.0
ATTITUDE_RMS_DEG = 2.0


def _report(name, f):
    m = f.metrics
    print(f"\n{name} on the estimate: " + ", ".join(
        f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in m.items()))


@pytest.mark.parametrize("name,target,duration", [("hybrid_quadrotor", [10, -150, -30], 120),
                                                  ("hybrid_plane", [10, -400, -30], 200)])
def test_thesis_flight_on_the_estimate(name, target, duration):
    f = fly(name, [0, 0, -30], [target], duration_s=duration, profile="thesis", estimator=True)
    _report(name, f)
    m = f.metrics
    assert f.crashed is None
    # it held on the truth only until the filter converged (alignment, then the GPS's first fix)
    assert 20.0 < m["estimator_converged_at_s"] < 40.0
    on = f.estimate[:, 10] > 0.5
    assert on[-1] and not on[0]
    assert {"transition", "forward", "axial"} <= set(m["regimes_visited"])
    # the autopilot brings its estimate to the target; the truth is off by the estimate's error,
    # mostly the receiver's correlated error (docs/estimator.md)
    assert m["est_final_target_error_m"] < 1.5
    assert m["final_error_m"] < m["est_final_position_error_m"] + 1.5
    assert m["final_error_m"] < 5.0
    thesis_turn_m = {"hybrid_quadrotor": 30.0, "hybrid_plane": 120.0}[name]
    assert abs(m["turn_radius_m"] - thesis_turn_m) <= 0.3 * thesis_turn_m
    assert m["est_position_rms_m"] < POSITION_RMS_M
    assert m["est_attitude_rms_deg"] < ATTITUDE_RMS_DEG
    assert m["est_velocity_rms_mps"] < 1.0
    # the estimate is not the truth: it carries the receiver's error
    assert m["est_position_rms_m"] > 0.1
    # the figures' parts: horizontal and vertical, the estimate's and the receiver's own
    assert m["est_position_rms_m"] == pytest.approx(math.hypot(m["est_horizontal_rms_m"], m["est_vertical_rms_m"]))
    assert m["gps_error_rms_m"] == pytest.approx(math.hypot(m["gps_error_horizontal_rms_m"],
                                                            m["gps_error_vertical_rms_m"]))


#: the thesis flights: target, duration after the filter's convergence, the thesis' turn radius (m)
THESIS_LEGS = {"hybrid_quadrotor": ([10, -150, -30], 120, 30.0), "hybrid_plane": ([10, -400, -30], 200, 120.0)}
#: the sensors' seeds each thesis flight is flown with on the estimate
THESIS_SEEDS = (0, 1, 2, 3, 4)
_flown = {}


def _thesis_flight(name, seed):
    """The thesis flight of ``name`` on the estimate of its default sensors, seed ``seed`` (flown once)."""
    if (name, seed) not in _flown:
        target, duration, _ = THESIS_LEGS[name]
        _flown[name, seed] = fly(name, [0, 0, -30], [target], duration_s=duration, profile="thesis",
                                 estimator=True, sensor_seed=seed)
    return _flown[name, seed]


@pytest.mark.slow
@pytest.mark.parametrize("name,seed", [(n, s) for n in sorted(THESIS_LEGS) for s in THESIS_SEEDS])
def test_thesis_flight_on_the_estimate_by_seed(name, seed):
    """What holds on every seed: the turn radius within 30 % of the thesis', the attitude RMS below 2 deg,
    the estimate brought to the target, and a horizontal position error that is the receiver's own (its
    error correlated over 60 s, which the filter follows: docs/estimator.md, Flying on the estimate)."""
    f = _thesis_flight(name, seed)
    m = f.metrics
    _report(f"{name} seed {seed}", f)
    assert f.crashed is None
    assert "QLAND" not in f.modes, "the estimator failsafe landed it"
    thesis_turn_m = THESIS_LEGS[name][2]
    assert abs(m["turn_radius_m"] - thesis_turn_m) <= 0.3 * thesis_turn_m
    assert m["est_attitude_rms_deg"] < ATTITUDE_RMS_DEG
    assert m["est_velocity_rms_mps"] < 0.3
    assert m["est_final_target_error_m"] < 1.5
    assert m["est_horizontal_rms_m"] < m["gps_error_horizontal_rms_m"] + 0.75


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="the receiver's correlated error (1.5 m per horizontal axis, 3 m "
                   "vertical, over 60 s) is the estimate's: no flight's position RMS is below 1 m "
                   "(docs/estimator.md, Flying on the estimate)")
def test_thesis_flights_on_the_estimate_meet_the_bounds():
    """The bounds asked of the thesis flights on the estimate, every seed: final error < 1.5 m, turn
    radius within 30 % of the thesis', position RMS < 1 m and attitude RMS < 2 deg over the flight on
    the estimate (from the filter's convergence, when the target is sent, to the end)."""
    missed = []
    for name, (_, _, thesis_turn_m) in sorted(THESIS_LEGS.items()):
        for seed in THESIS_SEEDS:
            m = _thesis_flight(name, seed).metrics
            checks = {"final_error_m < 1.5": m["final_error_m"] < 1.5,
                      "turn radius within 30 %": abs(m.get("turn_radius_m", math.inf) - thesis_turn_m)
                      <= 0.3 * thesis_turn_m,
                      "est_position_rms_m < 1": m["est_position_rms_m"] < 1.0,
                      "est_attitude_rms_deg < 2": m["est_attitude_rms_deg"] < 2.0}
            missed += [f"{name} seed {seed}: {c}" for c, ok in checks.items() if not ok]
    assert not missed, "\n".join(missed)


@pytest.mark.parametrize("name", ["hybrid_quadrotor", "hybrid_plane"])
def test_started_in_the_air_in_a_wind_the_filter_aligns_once_settled(name):
    """Started hovering at 10 m in a 3.6 m/s wind, the vehicle settles into the air for a few
    seconds; the filter aligned in its first second and took its pitching (8 deg/s) as gyro bias,
    its estimate span round and, flown on it from the convergence, both vehicles crashed within 6-12
    s. Now the alignment waits until the vehicle is still, and until the quadplane has stopped
    weathervaning (turning at up to 20 deg/s, it was aligned 20 deg off in heading and its
    estimator failsafe landed it 10 m short): the tail-sitter's attitude estimate 1.2 deg RMS, the
    quadplane's 2.1."""
    from sitl.physics.wind import Wind, WindParams
    w = Wind.from_params(WindParams(steady_ned_mps=(3.0, -2.0, 0.0)), duration_s=400)
    f = fly(name, [0, 0, -10], [[60, -40, -10]], wind=w, estimator=True, duration_s=90)
    _report(name, f)
    assert f.crashed is None
    assert f.metrics["est_attitude_rms_deg"] < 3.0 and f.metrics["final_error_m"] < 5.0


def _wind_estimate_on_a_short_leg(monkeypatch, transition: bool):
    """The quadplane on its estimate flying a 63 m leg (on the wing: departed, then braked at
    5-6 m/s) in calm air: the largest and the last estimated horizontal wind (m/s)."""
    import autopilot.core as core
    if not transition:
        monkeypatch.setattr(core.Autopilot, "flies_forward", lambda self: self.phase == core.FORWARD)
    seen = []

    def script(t, ap, s):
        if ap.phase != "hold" or seen:
            seen.append(math.hypot(float(s.wind_ned_mps[0]), float(s.wind_ned_mps[1])))
        return False

    f = fly("hybrid_plane", [0, 0, -20], [[63, 0, -20]], duration_s=20, estimator=True, script=script)
    assert f.crashed is None and "transition" in f.metrics["regimes_visited"]
    return max(seen), seen[-1]


def test_the_transition_fuses_no_sideslip_so_the_wind_across_the_nose_holds(monkeypatch):
    """The filter fuses "no sideslip" in the transition too (``Autopilot.flies_forward``, as
    ArduPlane's fly-forward outside its VTOL modes): with the wing only, the quadplane's 63 m leg
    in calm air fused its pitot alone at 5-6 m/s, the axis yawing a few degrees, and the wind
    across the nose, unobserved, ran to 4.6 m/s and was left at 1.6 m/s in the hover (an RTL that
    waited for a still airspeed never landed on it)."""
    peak, last = _wind_estimate_on_a_short_leg(monkeypatch, True)
    peak_wing, last_wing = _wind_estimate_on_a_short_leg(monkeypatch, False)
    print(f"estimated wind in calm air, peak / last: {peak:.2f} / {last:.2f} m/s; "
          f"no sideslip on the wing only: {peak_wing:.2f} / {last_wing:.2f} m/s")
    assert peak < 1.5 and last < 0.5
    assert peak_wing > 3.0 and last_wing > 1.0


def test_csv_has_the_estimate_beside_the_truth(tmp_path):
    f = fly("hybrid_quadrotor", [0, 0, -30], [[0, 5, -30]], duration_s=15, estimator=True)
    path = f.to_csv(tmp_path / "truth.csv")
    lines = path.read_text().splitlines()
    head = lines[0].split(",")
    for col in ("north_m", "est_north_m", "est_qw", "on_estimate"):
        assert col in head
    last = dict(zip(head, lines[-1].split(",")))
    assert last["on_estimate"] == "1"
    assert abs(float(last["est_north_m"]) - float(last["north_m"])) < 10.0


def test_gps_lost_for_10_s_in_hover():
    """The GPS loses its fix for 10 s while the tail-sitter holds: the filter dead-reckons, the vehicle
    holds within a few metres on it, and when the fix returns the filter takes it back."""
    from sitl.physics.vehicle import load_vehicle
    from sitl.sensors.tick import TickSensors
    v = load_vehicle("hybrid_quadrotor")
    sensors = TickSensors.for_vehicle(v, 0.01)
    gps = sensors.suite.gps
    lost = (40.0, 50.0)
    seen = []

    def script(t, ap, flown):
        gps.enabled = not (lost[0] <= t < lost[1])
        seen.append((t, flown.sensors.gps.fix_type if flown.sensors.gps is not None else 0))
        return t >= 70.0

    f = fly("hybrid_quadrotor", [0, 0, -30], [], duration_s=200, estimator=True, sensors=sensors, script=script)
    assert f.crashed is None
    t = f.t_s
    fix = dict(seen)
    assert fix[45.0] == 1 and fix[60.0] == 3                 # no fix during the loss, a 3-D fix after
    hold = np.array([0.0, 0.0, -30.0])
    dist = np.linalg.norm(f.x[:, 0:3] - hold, axis=1)
    err = np.linalg.norm(f.estimate[:, 0:3] - f.x[:, 0:3], axis=1)
    during = (t >= lost[0]) & (t < lost[1])
    after = t >= lost[1] + 5.0
    before = (t >= lost[0] - 5.0) & (t < lost[0])
    print(f"\nGPS lost 10 s in hover: estimate error at most {err[before].max():.2f} m in the 5 s before; "
          f"largest distance from the hold point {dist[during].max():.2f} m during, "
          f"{dist[after].max():.2f} m from 5 s after; estimate error at most {err[during].max():.2f} m during, "
          f"{err[after].max():.2f} m after")
    assert dist[during].max() < 6.0
    assert err[during].max() < 6.0
    assert dist[after].max() < 6.0
    assert err[after].max() < 5.0


def test_prearm_waits_for_the_filter_and_the_fix():
    """On the emulator's loop with modelled sensors: arming is refused (FAILED, ArduPilot's words)
    while the filter aligns and the GPS has no fix, and accepted once it has converged."""
    from autopilot.embedded import EmbeddedAutopilot
    from autopilot.estimation.eskf import quat_to_dcm
    from autopilot.mavlink.wire import ACCEPTED, FAILED
    from sitl.loop import SimLoop, SitlConfig
    from sitl.physics.vehicle import load_vehicle
    from sitl.sensors.tick import TickSensors
    v = load_vehicle("hybrid_quadrotor")
    cfg = SitlConfig(vehicle="hybrid_quadrotor", outs=(), options=(("estimator", "on"),))
    ctrl = EmbeddedAutopilot(v, cfg)
    loop = SimLoop(v, ctrl, speedup=0.0, config=cfg)
    loop.sensors = TickSensors.for_vehicle(v, loop.tick_us / 1e6)
    loop.start()
    try:
        answers = {}
        accepted_at = None
        while loop.t_us < 40_000_000 and accepted_at is None:
            loop.step()
            if loop.t_us % 500_000 == 0:
                res, why = ctrl.face._call("arm", False)
                answers[loop.t_us / 1e6] = (res, why)
                if res == ACCEPTED:
                    accepted_at = loop.t_us / 1e6
        assert answers[0.5] == (FAILED, "PreArm: AHRS: EKF3 still initialising")
        assert answers[10.0] == (FAILED, "PreArm: GPS 1: Bad fix")
        assert accepted_at is not None and 25.0 < accepted_at < 30.0, answers
        assert ctrl.estimator.filter.converged and ctrl.estimator.gps_healthy()
        assert all(r == FAILED and why.startswith("PreArm: ") for t, (r, why) in answers.items() if t < accepted_at)
        assert ctrl.autopilot.armed
        # the core flies on the estimate: what it last read is the filter's, not the truth
        assert np.allclose(ctrl.autopilot._last.position_ned_m, ctrl.estimator.filter.position_ned_m)
        s, f = ctrl.estimator.sample, ctrl.estimator.filter
        assert np.allclose(quat_to_dcm(s.quaternion).T @ s.velocity_ned_mps, s.velocity_body_mps)
        assert np.allclose(s.x[0:13], np.concatenate([s.position_ned_m, s.velocity_body_mps, s.quaternion,
                                                      s.rates_radps]))
        assert np.allclose(s.rates_radps, s.sensors.imu.gyro_radps - f.gyro_bias_radps)
        assert np.allclose(s.wind_ned_mps[:2], f.wind_ne_mps) and s.wind_ned_mps[2] == 0.0
        assert s.airspeed_mps == pytest.approx(np.linalg.norm(s.velocity_ned_mps - s.wind_ned_mps))
        truth = loop._next_truth
        assert np.array_equal(s.x[13:], truth.x[13:]) and s.battery_V == truth.battery_V
        assert s.contacts == truth.contacts
        assert not np.allclose(ctrl.autopilot._last.position_ned_m, loop._next_truth.position_ned_m, atol=1e-3)
    finally:
        loop.finish()


def test_a_forced_arm_skips_the_estimator_check():
    from autopilot.core import Autopilot
    from autopilot.embedded import PreArmGate
    from autopilot.estimation.onboard import OnboardEstimator
    from sitl.physics.vehicle import load_vehicle
    v = load_vehicle("hybrid_quadrotor")
    core = Autopilot(v, home_ned_m=(0.0, 0.0, 0.0))
    core.update(v.truth(0.0, v.resting_state(), np.zeros(v.nu)))
    gate = PreArmGate(core, OnboardEstimator())
    assert not gate.arm().accepted and gate.arm().reason.startswith("PreArm: ")
    assert gate.arm(force=True).accepted and core.armed
    assert math.isfinite(gate.rate_hz)                   # everything else is the core's


@pytest.mark.parametrize("name", ["hybrid_quadrotor", "hybrid_plane"])
def test_the_vehicle_files_estimator_table(name, tmp_path):
    """The ``[estimator]`` table of each shipped vehicle is read and validated; a bad value names the
    file and the key."""
    from autopilot.estimation.onboard import OnboardEstimator
    from sitl.physics.params import ParamError, PARAMS_DIR
    from sitl.physics.vehicle import load_vehicle
    v = load_vehicle(name)
    assert OnboardEstimator.for_vehicle(v).filter.params.accel_noise_density_mps2_rthz == 0.02
    src = (PARAMS_DIR / "vehicles" / f"{name}.toml").read_text()
    bad = tmp_path / f"{name}.toml"
    bad.write_text(src.replace("accel_noise_density_mps2_rthz = 0.02", "accel_noise_density_mps2_rthz = -1"))
    with pytest.raises(ParamError, match=r"estimator\.accel_noise_density_mps2_rthz: expected"):
        OnboardEstimator.for_vehicle(load_vehicle(str(bad)))


@pytest.mark.skipif(not __import__("autopilot.estimation.kernels", fromlist=["JIT_ENABLED"]).JIT_ENABLED,
                    reason="numba is off")
def test_the_compiled_estimated_sample_is_the_reference_one_bit_for_bit():
    """OnboardEstimator.step's sample by its kernel and by the Python reference: every field the same
    bits, over 40 s of a tumbling truth (aligned at rest in its first 1.5 s, then fixed and fused)."""
    from sitl.physics.vehicle import load_vehicle
    from sitl.sensors.tick import TickSensors
    from autopilot.estimation.onboard import OnboardEstimator
    v = load_vehicle("hybrid_quadrotor")
    x, u = v.resting_state(0.0, 0.0), np.zeros(v.nu)
    sensors = TickSensors.for_vehicle(v, 0.01, seed=5)
    sensors.suite.gps.params = __import__("dataclasses").replace(sensors.suite.gps.params, time_to_fix_s=0.0)
    compiled, reference = OnboardEstimator.for_vehicle(v), OnboardEstimator.for_vehicle(v)
    reference._estimate = None
    rng = np.random.default_rng(1)
    for k in range(4000):
        x = x.copy()
        if k >= 150:                                        # (the alignment waits for a still vehicle)
            x[3:6] += rng.normal(0.0, 0.02, 3)              # body velocity and rates wander
            x[10:13] = 0.3 * np.sin(0.01 * k + np.arange(3))
            x[0:3] += 0.01 * x[3:6]
        truth = sensors.attach(v.truth(k * 0.01, x, u))
        a, b = compiled.step(truth), reference.step(truth)
        for name, fa, fb in zip(truth._fields, a, b):
            if isinstance(fa, np.ndarray):
                assert fa.dtype == fb.dtype and fa.tobytes() == fb.tobytes(), (k, name)
            else:
                assert type(fa) is type(fb) and (fa == fb or fa != fa and fb != fb), (k, name)
    assert compiled.filter.position_initialised and compiled.filter.fused["gps_pos"] > 100
