"""The sensors sampled at the controller tick (``--sensors modelled``): the tick-mean IMU, the readings on
the truth sample, and ideal mode unchanged."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.controller import ActuatorCommand
from sitl.loop import SimLoop
from sitl.sensors.frames import dcm_body_to_ned
from sitl.sensors.tick import (STANDARD_GRAVITY, IdealSensors, SensorSample, TickSensors, tick_mean_rates,
                               tick_mean_specific_force)

G = STANDARD_GRAVITY
T = 0.01


def _quat(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * a])


ATTITUDES = [np.array([1.0, 0.0, 0.0, 0.0]), _quat([0, 1, 0], math.pi / 2),      # level; tail-sitter on its tail
             _quat([0.3, -0.5, 0.8], 1.1)]


@pytest.mark.parametrize("q", ATTITUDES)
def test_free_fall_reads_zero(q):
    v0 = np.array([3.0, -1.0, 2.0])
    f = tick_mean_specific_force(v0, v0 + np.array([0.0, 0.0, G]) * T, q, q, T, G)
    np.testing.assert_allclose(f, 0.0, atol=1e-9)


@pytest.mark.parametrize("q", ATTITUDES)
def test_at_rest_reads_g_up(q):
    f = np.array(tick_mean_specific_force([0, 0, 0], [0, 0, 0], q, q, T, G))
    R = dcm_body_to_ned(q)
    np.testing.assert_allclose(R @ f, [0.0, 0.0, -G], atol=1e-12)     # in NED: g, pointing up
    assert np.linalg.norm(f) == pytest.approx(G)


def test_level_and_tail_sitter_axes_at_rest():
    level = tick_mean_specific_force([0, 0, 0], [0, 0, 0], ATTITUDES[0], ATTITUDES[0], T, G)
    np.testing.assert_allclose(level, [0.0, 0.0, -G], atol=1e-12)    # FRD: z down reads -g
    tail = tick_mean_specific_force([0, 0, 0], [0, 0, 0], ATTITUDES[1], ATTITUDES[1], T, G)
    np.testing.assert_allclose(tail, [G, 0.0, 0.0], atol=1e-12)      # body x up reads +g


@pytest.mark.parametrize("q", ATTITUDES)
def test_constant_acceleration_reads_a_minus_g(q):
    a = np.array([1.5, -2.0, -4.0])
    v0 = np.array([10.0, 0.0, -1.0])
    f = tick_mean_specific_force(v0, v0 + a * T, q, q, T, G)
    np.testing.assert_allclose(f, dcm_body_to_ned(q).T @ (a - [0.0, 0.0, G]), atol=1e-9)


def test_mean_rates_of_a_rotation_about_a_fixed_axis():
    q0 = ATTITUDES[2]
    w = np.array([0.4, -1.2, 2.5])                 # body rates, rad/s, constant over the tick
    ang = np.linalg.norm(w) * T
    q1 = _qmul(q0, _quat(w, ang))
    np.testing.assert_allclose(tick_mean_rates(q0, q1, T), w, rtol=1e-9)
    np.testing.assert_allclose(tick_mean_rates(q0, -q1, T), w, rtol=1e-9)        # either sign of q1
    np.testing.assert_allclose(tick_mean_rates(q0, q0, T), 0.0, atol=1e-12)


def _qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


class Hold:
    """Open loop: hold the hover voltages; keeps what it was given."""

    def __init__(self, vehicle, u):
        self.rate_hz = 100.0
        self.u = np.asarray(u, float)
        self.ns = vehicle.n_servos
        self.truths = []

    def update(self, truth):
        self.truths.append(truth)
        return ActuatorCommand(self.u.copy(), np.zeros(self.ns))


def _run(vehicle, x0, u, sensors, seconds=1.0):
    c = Hold(vehicle, u)
    loop = SimLoop(vehicle, c, speedup=0, x0=x0, physics_thread=False)
    if sensors:
        loop.sensors = TickSensors.for_vehicle(vehicle, loop.tick_us / 1e6, seed=3)
    loop.run(seconds)
    return c, loop


def test_the_sensors_do_not_change_the_flight_and_ideal_attaches_nothing(quad, hover):
    x0, u0 = hover
    ideal, li = _run(quad, x0, u0, False)
    modelled, lm = _run(quad, x0, u0, True)
    assert li.sensors is None and all(t.sensors is None for t in ideal.truths)
    np.testing.assert_array_equal(li.x, lm.x)                                     # bit for bit
    np.testing.assert_array_equal(np.array([t.x for t in ideal.truths]), np.array([t.x for t in modelled.truths]))
    s = modelled.truths[-1].sensors
    assert isinstance(s, SensorSample) and s.t_s == modelled.truths[-1].t_s
    assert s.imu.t_s == s.t_s and s.mag is not None and s.baro is not None and s.gps is not None
    assert s.airspeed is not None


def test_at_rest_the_modelled_imu_reads_g_up_with_noise(quad):
    """Resting on its tail: body x up reads +g (within the turn-on bias and scale error), the noise
    of an averaged sample density / sqrt(T)."""
    c, loop = _run(quad, None, np.zeros(quad.nu), True, seconds=2.0)
    acc = np.array([t.sensors.imu.accel_mps2 for t in c.truths[1:]])
    assert acc[:, 0].mean() == pytest.approx(G, abs=0.5)
    assert abs(acc[:, 1].mean()) < 0.5 and abs(acc[:, 2].mean()) < 0.5
    p = loop.sensors.suite.imu.params
    sigma = p.accel_noise_density_mps2_rthz / math.sqrt(loop.tick_us / 1e6)
    assert acc[:, 1].std() == pytest.approx(sigma, rel=0.3)                       # 0.02 m/s^2 at 100 Hz
    assert loop.sensors.suite.imu.rate_hz == 100.0
    # ideal readings of the same truth: exactly the tick mean, no error
    ideal = IdealSensors.for_vehicle(quad)
    r = ideal.sample(c.truths[-2], c.truths[-1])
    np.testing.assert_allclose(r.imu.accel_mps2, tick_mean_specific_force(
        c.truths[-2].velocity_ned_mps, c.truths[-1].velocity_ned_mps, c.truths[-2].quaternion,
        c.truths[-1].quaternion, 0.01, quad.params.environment.gravity_mps2))
    assert r.imu.accel_mps2[0] == pytest.approx(quad.params.environment.gravity_mps2, abs=1e-3)
    assert r.gps is None and r.vibration_mps2 == (0.0, 0.0, 0.0)


def test_gps_cold_start_and_rates_at_ticks(quad):
    c, loop = _run(quad, None, np.zeros(quad.nu), True, seconds=1.0)
    gps = [t.sensors.gps for t in c.truths]
    assert {g.fix_type for g in gps} == {1}                                       # a cold start: 26 s
    assert len({g.t_s for g in gps}) == 5                                         # 5 Hz
    assert len({t.sensors.baro.t_s for t in c.truths}) == 50                      # 50 Hz
    assert len({t.sensors.mag.t_s for t in c.truths}) == 100


def test_vibration_grows_with_the_rotors(quad, hover):
    x0, u0 = hover
    hov, _ = _run(quad, x0, u0, True, seconds=2.0)
    rest, _ = _run(quad, None, np.zeros(quad.nu), True, seconds=2.0)
    v_hover = np.array(hov.truths[-1].sensors.vibration_mps2)
    v_rest = np.array(rest.truths[-1].sensors.vibration_mps2)
    assert v_rest.max() < 0.1 and v_hover.max() > 0.5, (v_rest, v_hover)
    assert hov.truths[-1].sensors.accel_clipping == 0


def _truths(vehicle, n, seed=3):
    """A tumbling, accelerating truth sequence at 100 Hz (what ``TickSensors.sample`` reads of a truth sample)."""
    from types import SimpleNamespace
    rng = np.random.default_rng(seed)
    q, v, p = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3)
    nr = len(vehicle.params.rotors)
    for k in range(n):
        w = rng.normal(0.0, 0.5, 3)
        q = _qmul(q, _quat(w, 0.01 * np.linalg.norm(w)))
        v = v + rng.normal(0.0, 0.05, 3)
        p = p + 0.01 * v
        yield k, SimpleNamespace(t_s=k * T, velocity_ned_mps=v.copy(), quaternion=q.copy(), rates_radps=w,
                                 rotor_speeds_radps=300.0 + 50.0 * rng.random(nr), position_ned_m=p.copy(),
                                 wind_ned_mps=np.array([3.0, -1.0, 0.2]))


def _same(a, b):
    """Equal floats, bit for bit (a NaN equals a NaN; 0.0 and -0.0 differ), through tuples and arrays."""
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, float) and isinstance(b, float):
        return np.float64(a).tobytes() == np.float64(b).tobytes()
    return type(a) is type(b) and a == b


@pytest.mark.skipif(not __import__("sitl.sensors.kernels", fromlist=["JIT_ENABLED"]).JIT_ENABLED,
                    reason="numba disabled: there is no compiled path")
def test_the_compiled_tick_reads_what_the_models_read_bit_for_bit(quad):
    """The kernel (sitl.sensors.kernels) against the models' own sample methods, over 40 s with faults
    set and cleared, a discontinuity, a reset with another seed and noise blocks used up (12 draws a
    tick: a new IMU block every 341 ticks); the kernel's warm-up changes nothing."""
    runs = []
    for use_jit in (True, False):
        ts = TickSensors.for_vehicle(quad, T, seed=7)
        ts.use_jit = use_jit and ts.use_jit
        assert ts.use_jit is use_jit
        ts.warm_up()                                 # (loads the kernel on copies: the state untouched)
        out = []
        for k, truth in _truths(quad, 4000):
            if k == 1500:
                ts.discontinuity()
            elif k == 2000:
                ts.faults.accel_bias_x_mps2, ts.faults.baro_freeze, ts.faults.mag_fail = 0.5, 1, 1
            elif k == 2300:
                ts.faults.clear()
                ts.faults.accel_fail, ts.faults.arspd_fail, ts.faults.gps_noise_m = 1, 1, 2.0
            elif k == 2600:
                ts.faults.clear()
            elif k == 3500:
                ts.reset(11)
            out.append(ts.sample(truth))
        s = ts.suite
        out.append((s.imu.bias_walk, s.imu.phase_rad, s.baro.drift_Pa, tuple(x.next_due_us for x in s.sensors),
                    tuple(x.samples_taken for x in s.sensors)))
        runs.append(out)
    compiled, reference = runs
    assert len({r.mag.t_s for r in reference[:-1] if r.mag is not None}) > 3000
    assert sum(r.vibration_mps2 != (0.0, 0.0, 0.0) for r in reference[:-1]) >= 3990      # not after a (re)start
    for k, (a, b) in enumerate(zip(compiled, reference)):
        assert _same(a, b), (k, a, b)


@pytest.mark.skipif(not __import__("sitl.sensors.kernels", fromlist=["JIT_ENABLED"]).JIT_ENABLED,
                    reason="numba disabled: there is no compiled path")
def test_the_compiled_tick_grows_the_gps_history_and_reads_the_models_gps(quad):
    """A GPS latency of 1.5 s at the 100 Hz tick keeps 152 entries: the tick's history (32 rows at first)
    grows, as the model's own; the readings are the models', bit for bit, through a discontinuity (the
    history forgotten) and time going back (a new run: the history cleared)."""
    from dataclasses import replace

    from sitl.sensors.params import sensor_params
    from sitl.sensors.suite import SensorSuite
    p = sensor_params(quad)
    p = replace(p, imu=replace(p.imu, rate_hz=1.0 / T), gps=replace(p.gps, latency_s=1.5, time_to_fix_s=0.0))
    env = quad.params.environment
    runs, rows = [], []
    for use_jit in (True, False):
        suite = SensorSuite(p, 3, (-35.0, 149.0, env.home_altitude_m), env.temperature_offset_K,
                            [r.axis for r in quad.params.rotors])
        ts = TickSensors(suite, T, env.gravity_mps2)
        ts.use_jit = use_jit and ts.use_jit
        truths = list(_truths(quad, 900))
        out = []
        for k, truth in truths + truths[100:300]:                 # then back to 1 s: a new run
            if k == 500:
                ts.discontinuity()
            out.append(ts.sample(truth).gps)
        runs.append(out)
        rows.append(suite.gps.history.shape[0])
    compiled, reference = runs
    assert rows == [256, 256]
    assert sum(g is not None and g.fix_type == 3 for g in reference) > 1000
    for k, (a, b) in enumerate(zip(compiled, reference)):
        assert _same(a, b), (k, a, b)


def _quiet_tick_sensors(vehicle, use_jit, seed=5):
    """The vehicle's suite at the tick with a noiseless, error-free IMU (its vibration kept)."""
    from dataclasses import replace

    from sitl.sensors.params import sensor_params
    from sitl.sensors.suite import SensorSuite
    p = sensor_params(vehicle)
    imu = replace(p.imu, rate_hz=1.0 / T, gyro_noise_density_radps_rthz=0.0, accel_noise_density_mps2_rthz=0.0,
                  gyro_bias_random_walk_radps2_rthz=0.0, accel_bias_random_walk_mps3_rthz=0.0,
                  gyro_turn_on_bias_sigma_radps=0.0, accel_turn_on_bias_sigma_mps2=0.0,
                  gyro_scale_error_sigma_pct=0.0, accel_scale_error_sigma_pct=0.0, gyro_lsb_radps=0.0,
                  accel_lsb_mps2=0.0)
    env = vehicle.params.environment
    suite = SensorSuite(replace(p, imu=imu), seed, (-35.0, 149.0, env.home_altitude_m), env.temperature_offset_K,
                        [r.axis for r in vehicle.params.rotors])
    ts = TickSensors(suite, T, env.gravity_mps2)
    ts.use_jit = use_jit and ts.use_jit
    if ts.use_jit != use_jit:
        pytest.skip("numba disabled: there is no compiled path")
    return ts


def _at_rest(vehicle, n, rotor_speeds):
    """Truth samples at rest, level, at 100 Hz, with the rotor speeds ``rotor_speeds(k)``."""
    from types import SimpleNamespace
    for k in range(n):
        yield SimpleNamespace(t_s=k * T, velocity_ned_mps=np.zeros(3), quaternion=np.array([1.0, 0.0, 0.0, 0.0]),
                              rates_radps=np.zeros(3), rotor_speeds_radps=np.asarray(rotor_speeds(k), float),
                              position_ned_m=np.zeros(3), wind_ned_mps=np.zeros(3))


@pytest.mark.parametrize("use_jit", [True, False], ids=["compiled", "models"])
def test_rotors_turning_once_per_tick_read_no_vibration(quad, use_jit):
    """Every rotor at omega T = 2 pi (100 Hz at the 100 Hz tick): the IMU's vibration, the mean over
    the tick, is zero to round-off after the first tick (a point sample: a constant 4.7 m/s^2 per rotor)."""
    ts = _quiet_tick_sensors(quad, use_jit)
    omega = 2 * math.pi / T
    n_rot = len(quad.params.rotors)
    g = quad.params.environment.gravity_mps2
    out = [ts.sample(t) for t in _at_rest(quad, 50, lambda k: np.full(n_rot, omega))]
    c = ts.suite.imu.params.accel_vibration_mps2_per_radps2 * omega ** 2
    assert c > 4.0
    first = out[0].imu.accel_mps2 - [0.0, 0.0, -g]
    assert np.linalg.norm(first) > 0.1                    # the first tick: a point sample of each rotor
    for s in out[1:]:
        np.testing.assert_allclose(s.imu.accel_mps2, [0.0, 0.0, -g], rtol=0, atol=1e-9 * c)
        np.testing.assert_allclose(s.imu.gyro_radps, 0.0, rtol=0, atol=1e-12)


@pytest.mark.skipif(not __import__("sitl.sensors.kernels", fromlist=["JIT_ENABLED"]).JIT_ENABLED,
                    reason="numba disabled: there is no compiled path")
@pytest.mark.parametrize("vehicle", ["hybrid_quadrotor", "hybrid_plane"])
def test_the_compiled_vibration_mean_is_the_models_through_the_tick_rate(vehicle):
    """Each rotor its own speed: stopped, 0.001 rad/s (below the series' threshold), swept from 0 through
    one turn per tick to 1.5 turns, wandering about one turn per tick, and climbing from 300 rad/s:
    the compiled tick's IMU readings and vibration levels are the models', bit for bit."""
    from sitl.physics.vehicle import load_vehicle
    v = load_vehicle(vehicle)
    n_rot = len(v.params.rotors)
    n = 1200
    once = 2 * math.pi / T

    def sweep(k):
        return [0.0, 0.001, 1.5 * once * k / n, once * (1.0 + 0.05 * math.sin(0.05 * k)), 300.0 + 0.3 * k][:n_rot]

    runs = []
    for use_jit in (True, False):
        ts = _quiet_tick_sensors(v, use_jit)
        runs.append([ts.sample(t) for t in _at_rest(v, n, sweep)])
    compiled, reference = runs
    for k, (a, b) in enumerate(zip(compiled, reference)):
        assert _same(a.imu, b.imu) and _same(a.vibration_mps2, b.vibration_mps2), (k, a.imu, b.imu)
    assert sum(r.vibration_mps2 != (0.0, 0.0, 0.0) for r in reference) >= n - 1
