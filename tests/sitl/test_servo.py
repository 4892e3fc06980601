"""First-order servo (eq. 8) with travel and rate limits."""
import math

import numpy as np
import pytest

from sitl.physics.params import ParamError
from sitl.physics.servo import S_MAX, S_MIN, S_RATE, SERVO_ROW_SIZE, ServoParams, pack_servo, servo_rate

K, LO, HI, RATE = 40.0, -25.0, 20.0, 300.0


def row():
    return pack_servo(ServoParams(bandwidth_radps=K, min_deg=LO, max_deg=HI, rate_limit_degps=RATE))


def rk4(delta, cmd_fn, r, dt, n):
    out = np.empty(n + 1)
    out[0] = delta
    t = 0.0
    for k in range(n):
        c = cmd_fn(t)
        k1 = servo_rate(delta, c, r)
        k2 = servo_rate(delta + 0.5 * dt * k1, c, r)
        k3 = servo_rate(delta + 0.5 * dt * k2, c, r)
        k4 = servo_rate(delta + dt * k3, c, r)
        delta += dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
        out[k + 1] = delta
    return out


def test_packing_in_radians():
    r = row()
    assert r.shape == (SERVO_ROW_SIZE,)
    assert r[S_MIN] == pytest.approx(math.radians(LO))
    assert r[S_MAX] == pytest.approx(math.radians(HI))
    assert r[S_RATE] == pytest.approx(math.radians(RATE))


def test_time_constant_small_step():
    """A step below the rate limit is a pure first-order lag with tau = 1/K."""
    r = row()
    step = math.radians(5.0)  # K*step = 200 deg/s < 300 deg/s
    dt = 1e-4
    n = int(round(3.0 / K / dt))
    y = rk4(0.0, lambda t: step, r, dt, n)
    t = np.arange(n + 1) * dt
    np.testing.assert_allclose(y, step * (1 - np.exp(-K * t)), atol=1e-12)
    i_tau = int(round(1.0 / K / dt))
    assert y[i_tau] / step == pytest.approx(1 - math.exp(-1), rel=1e-9)


def test_rate_limit_large_step():
    r = row()
    step = math.radians(18.0)  # K*step = 720 deg/s > 300 deg/s
    assert servo_rate(0.0, step, r) == pytest.approx(math.radians(RATE))
    assert servo_rate(step, 0.0, r) == pytest.approx(-math.radians(RATE))
    dt = 1e-4
    y = rk4(0.0, lambda t: step, r, dt, 400)
    # slews at the limit until K*(cmd - delta) < rate, i.e. for (step - rate/K)/rate seconds
    t_slew = (step - math.radians(RATE) / K) / math.radians(RATE)
    n_slew = int(t_slew / dt)
    np.testing.assert_allclose(y[:n_slew], math.radians(RATE) * np.arange(n_slew) * dt, atol=1e-12)
    assert np.max(np.abs(np.diff(y))) / dt <= math.radians(RATE) * (1 + 1e-12)


def test_limits_never_exceeded():
    r = row()
    rng = np.random.default_rng(1)
    cmds = rng.uniform(-60.0, 60.0, 200)  # far outside the travel
    dt = 4e-3  # K*dt = 0.16
    y = rk4(0.0, lambda t: math.radians(cmds[min(int(t / 0.05), 199)]), r, dt, 2500)
    assert y.max() <= r[S_MAX] + 1e-12
    assert y.min() >= r[S_MIN] - 1e-12
    assert y.max() > r[S_MAX] - 1e-3 and y.min() < r[S_MIN] + 1e-3  # the limits are reached


def test_command_clipped_and_outside_start_recovers():
    r = row()
    assert servo_rate(r[S_MAX], math.radians(90.0), r) == 0.0
    assert servo_rate(r[S_MIN], math.radians(-90.0), r) == 0.0
    y = rk4(math.radians(40.0), lambda t: math.radians(40.0), r, 1e-3, 2000)
    assert y[-1] == pytest.approx(r[S_MAX], abs=1e-9)


# ---------------------------------------------------------------- parameter errors
GOOD = """[servo]
bandwidth_radps = 40.0
min_deg = -25.0
max_deg = 20.0
rate_limit_degps = 300.0
"""


def _err(tmp_path, text):
    f = tmp_path / "bad_servo.toml"
    f.write_text(text)
    with pytest.raises(ParamError) as ei:
        ServoParams.from_toml(f)
    msg = str(ei.value)
    assert "\n" not in msg and "bad_servo.toml" in msg
    return msg


def test_good_file(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(GOOD)
    assert ServoParams.from_toml(f).bandwidth_radps == 40.0


def test_missing_key(tmp_path):
    assert "servo.rate_limit_degps" in _err(tmp_path, GOOD.replace("rate_limit_degps = 300.0\n", ""))


def test_unknown_key(tmp_path):
    assert "servo.deadband_deg" in _err(tmp_path, GOOD + "deadband_deg = 0.1\n")


def test_wrong_type(tmp_path):
    assert "servo.min_deg" in _err(tmp_path, GOOD.replace("min_deg = -25.0", "min_deg = [1.0]"))


def test_negative_bandwidth(tmp_path):
    assert "servo.bandwidth_radps" in _err(tmp_path, GOOD.replace("= 40.0", "= -40.0"))


def test_min_above_max(tmp_path):
    assert "servo.max_deg" in _err(tmp_path, GOOD.replace("max_deg = 20.0", "max_deg = -30.0"))
