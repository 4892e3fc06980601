"""Sensor faults at run time (``sitl.sensors.faults``, applied by ``TickSensors`` each sample).

Two suites of the same seed fly the same truth; one has faults set: the faulted readings differ
from the twin's exactly as the fault says, the others are the twin's bit for bit, and once the
faults are cleared every reading is the twin's again (the models' random streams are untouched).
"""
import math

import numpy as np
import pytest

from sitl.physics.vehicle import load_vehicle
from sitl.sensors.faults import SensorFaults
from sitl.sensors.tick import TickSensors

TICK_S = 0.01


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle("hybrid_quadrotor")


def _truths(vehicle, n, t0=0.0):
    """A hover-like truth drifting slowly north at 20 m up, one per tick."""
    x = vehicle.resting_state()
    u = np.zeros(vehicle.nu)
    out = []
    for k in range(n):
        xk = x.copy()
        xk[0] = 0.5 * (t0 + k * TICK_S)
        xk[2] = -20.0
        xk[3] = 0.0
        out.append(vehicle.truth(t0 + k * TICK_S, xk, u))
    return out


def _pair(vehicle):
    return TickSensors.for_vehicle(vehicle, TICK_S, seed=3), TickSensors.for_vehicle(vehicle, TICK_S, seed=3)


def _same(r1, r2):
    if r1 is None or r2 is None:
        return r1 is r2
    for f1, f2 in zip(r1, r2):
        if isinstance(f1, np.ndarray):
            if not np.array_equal(f1, f2, equal_nan=True):
                return False
        elif not (f1 == f2 or (isinstance(f1, float) and math.isnan(f1) and math.isnan(f2))):
            return False
    return True


def _run(vehicle, setup, n=4000, clear_at=None):
    """Sample a faulted suite and its twin over ``n`` ticks; ``setup(faults)`` at tick 3000 (after the
    GPS's 26 s cold start), cleared at ``clear_at``. Returns the pairs of samples."""
    a, b = _pair(vehicle)
    pairs = []
    for k, tr in enumerate(_truths(vehicle, n)):
        if k == 3000:
            setup(b.faults)
        if clear_at is not None and k == clear_at:
            b.faults.clear()
        pairs.append((k, a.sample(tr), b.sample(tr)))
    return pairs


def test_no_fault_is_the_model_bit_for_bit_and_a_cleared_fault_leaves_no_trace(vehicle):
    def setup(f):
        f.mag_fail = 1
        f.baro_freeze = 1
        f.gps_glitch_lat_deg = 1e-4
        f.gps_noise_m = 3.0
        f.gyro_bias_x_radps = 0.1
        f.arspd_fail = 1
    pairs = _run(vehicle, setup, n=3600, clear_at=3300)
    for k, sa, sb in pairs:
        same = all(_same(getattr(sa, n), getattr(sb, n)) for n in ("imu", "mag", "baro", "gps", "airspeed"))
        if k < 3000 or k >= 3300 + 100:          # (the last readings before the clearing may still be held)
            assert same, k
        elif k == 3050:
            assert not same
    assert not SensorFaults().active()


def test_gps_disable_and_glitch_in_ardupilots_units(vehicle):
    def setup(f):
        f.gps_glitch_lat_deg = 20.0 / 111_195.0          # about 20 m north (ArduPilot's SIM_GPS_GLITCH_X is degrees)
        f.gps_glitch_alt_m = 5.0                         # 5 m up
    pairs = _run(vehicle, setup, n=3300)
    k, sa, sb = pairs[-1]
    ga, gb = sa.gps, sb.gps
    assert ga.fix_type == gb.fix_type == 3
    assert gb.lat_deg - ga.lat_deg == pytest.approx(20.0 / 111_195.0, rel=1e-9)
    assert gb.alt_m - ga.alt_m == pytest.approx(5.0, abs=1e-6)
    d = gb.position_ned_m - ga.position_ned_m
    assert d[0] == pytest.approx(20.0, rel=0.01) and abs(d[1]) < 1e-6 and d[2] == pytest.approx(-5.0, abs=1e-6)
    assert np.array_equal(ga.velocity_ned_mps, gb.velocity_ned_mps)

    pairs = _run(vehicle, lambda f: setattr(f, "gps_disable", 1), n=3100)
    g = pairs[-1][2].gps
    assert g.fix_type == 1 and g.satellites_visible == 0 and np.isnan(g.position_ned_m).all()
    assert pairs[-1][1].gps.fix_type == 3


def test_gps_noise_has_its_sigma(vehicle):
    pairs = _run(vehicle, lambda f: setattr(f, "gps_noise_m", 10.0), n=3000 + 100 * 50)
    diffs = []
    last = None
    for k, sa, sb in pairs[3000:]:
        if sb.gps is not None and sb.gps.t_s != last:
            last = sb.gps.t_s
            diffs.append(sb.gps.position_ned_m - sa.gps.position_ned_m)
    diffs = np.array(diffs)
    assert len(diffs) > 200
    assert np.std(diffs, axis=0) == pytest.approx([10.0] * 3, rel=0.15)


def test_mag_fail_baro_disable_and_freeze(vehicle):
    def setup(f):
        f.mag_fail = 1
        f.baro_disable = 1
    k, sa, sb = _run(vehicle, setup, n=3100)[-1]
    assert sb.mag.t_s < 30.0 <= sa.mag.t_s            # no new readings since the fault
    assert sb.baro.t_s < 30.0 <= sa.baro.t_s
    pairs = _run(vehicle, lambda f: setattr(f, "baro_freeze", 1), n=3300)
    frozen = [sb.baro for k, sa, sb in pairs[3001:]]
    assert len({b.pressure_Pa for b in frozen}) == 1 and len({b.t_s for b in frozen}) > 10
    assert len({sa.baro.pressure_Pa for k, sa, sb in pairs[3001:]}) > 1


def test_airspeed_fail_reads_the_failure_pressure(vehicle):
    def setup(f):
        f.arspd_fail = 1
        f.arspd_fail_pressure_Pa = 150.0
    k, sa, sb = _run(vehicle, setup, n=3100)[-1]
    assert sb.airspeed.differential_pressure_Pa == 150.0
    assert sb.airspeed.indicated_airspeed_mps == pytest.approx(math.sqrt(2 * 150.0 / 1.225))


def test_imu_bias_and_stuck(vehicle):
    def setup(f):
        f.accel_bias_y_mps2 = 1.5
        f.gyro_bias_z_radps = -0.2
    for k, sa, sb in _run(vehicle, setup, n=3050)[3000:]:
        assert np.allclose(sb.imu.accel_mps2 - sa.imu.accel_mps2, [0.0, 1.5, 0.0], atol=1e-12)
        assert np.allclose(sb.imu.gyro_radps - sa.imu.gyro_radps, [0.0, 0.0, -0.2], atol=1e-12)
    pairs = _run(vehicle, lambda f: setattr(f, "accel_fail", 1), n=3050)
    stuck = [sb.imu for k, sa, sb in pairs[3000:]]
    assert all(np.array_equal(s.accel_mps2, stuck[0].accel_mps2) and np.array_equal(s.gyro_radps, stuck[0].gyro_radps)
               for s in stuck)
    assert stuck[-1].t_s > stuck[0].t_s
    assert len({tuple(sa.imu.accel_mps2) for k, sa, sb in pairs[3000:]}) > 1
