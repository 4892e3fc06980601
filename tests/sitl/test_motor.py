"""Brushless DC motor (eq. 7): constants, rates, steady state, stiffness, parameter files."""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sitl.physics.motor import (M_DECAY, M_EPS, M_K, MOTOR_ROW_SIZE, MotorParams, current_decay_rate,
                        current_step_exact, kv_to_k, load_motor, motor_rates, pack_motor,
                        steady_state)
from sitl.physics.params import PARAMS_DIR, ParamError

MOTOR_FILES = sorted((PARAMS_DIR / "motors").glob("*.toml"))

# APC 14x10E static: Q = KQ * Omega^2 (from shared/data/apc_per3_14x10e_static.csv at 3000 rpm)
KQ14 = 0.1218 / (3000 * math.pi / 30) ** 2


def mt2826(**kw):
    base = dict(resistance_ohm=0.04, inductance_H=20e-6, kv_rpm_per_V=380.0, no_load_current_A=0.7,
                rotor_inertia_kgm2=1.5e-5 + 5e-4, friction_Nms=2e-6, max_current_A=30.0)
    base.update(kw)
    return MotorParams(**base)


def test_motor_files_exist_and_load():
    names = {f.name for f in MOTOR_FILES}
    assert {"quadrotor_motor.toml", "plane_lift_motor.toml", "plane_pusher_motor.toml"} <= names
    for f in MOTOR_FILES:
        p = load_motor(f)
        assert p.name
        # electrical time constant a fraction of a millisecond
        assert 1e-4 < p.electrical_time_constant_s < 1e-3


def test_kv_conversion_and_packing():
    p = mt2826()
    k = 60.0 / (2.0 * math.pi * 380.0)
    assert kv_to_k(380.0) == pytest.approx(k, rel=1e-15)
    row = pack_motor(p)
    assert row.shape == (MOTOR_ROW_SIZE,)
    assert row.dtype == np.float64
    assert row[M_K] == pytest.approx(k, rel=1e-15)
    assert row[M_DECAY] == pytest.approx(0.04 / 20e-6)
    assert current_decay_rate(p) == pytest.approx(2000.0)
    assert current_decay_rate(row) == pytest.approx(2000.0)
    # power balance of the ideal machine: K_t * I * Omega == K_e * Omega * I
    assert p.k_Vs_per_rad == pytest.approx(k)
    q = p.with_added_inertia(1e-3)
    assert q.rotor_inertia_kgm2 == pytest.approx(p.rotor_inertia_kgm2 + 1e-3)
    np.testing.assert_array_equal(pack_motor(p, extra_inertia_kgm2=1e-3), pack_motor(q))


def test_rates_match_equation_7():
    p = mt2826()
    row = pack_motor(p)
    k = p.k_Vs_per_rad
    i, w, v, q = 7.0, 400.0, 12.0, 0.15
    di, dw, shaft = motor_rates(i, w, v, q, row)
    assert di == pytest.approx((v - 0.04 * i - k * w) / 20e-6, rel=1e-13)
    fr = 2e-6 * w + k * 0.7 * math.tanh(w / row[M_EPS])
    assert shaft == pytest.approx(k * i - fr, rel=1e-13)
    assert dw == pytest.approx((shaft - q) / p.rotor_inertia_kgm2, rel=1e-13)


def test_no_load_friction_zero_at_rest_and_odd():
    row = pack_motor(mt2826())
    _, _, s0 = motor_rates(3.0, 0.0, 0.0, 0.0, row)
    assert s0 == row[M_K] * 3.0  # no friction at rest
    _, _, sp = motor_rates(0.0, 50.0, 0.0, 0.0, row)
    _, _, sn = motor_rates(0.0, -50.0, 0.0, 0.0, row)
    assert sp == pytest.approx(-sn, rel=1e-15)
    assert sp < 0
    # at operating speed the smoothing is invisible: full K_t * I0
    _, _, s = motor_rates(0.0, 300.0, 0.0, 0.0, row)
    assert s == pytest.approx(-(2e-6 * 300.0 + row[M_K] * 0.7), rel=1e-15)


@pytest.mark.parametrize("path", MOTOR_FILES, ids=lambda f: f.stem)
@pytest.mark.parametrize("volts", [6.0, 11.1, 14.8, 22.2])
def test_steady_state_matches_quadratic(path, volts):
    """With Q = kQ Omega^2 (and tanh = 1 at speed) steady state solves a quadratic."""
    p = MotorParams.from_toml(path).with_added_inertia(5e-4)
    r, k, i0, b = p.resistance_ohm, p.k_Vs_per_rad, p.no_load_current_A, p.friction_Nms
    w, i = steady_state(volts, lambda x: KQ14 * x * x, p)
    # kQ w^2 + (k^2/R + B) w + k I0 - k V / R = 0
    aa, bb, cc = KQ14, k * k / r + b, k * i0 - k * volts / r
    w_exact = (-bb + math.sqrt(bb * bb - 4 * aa * cc)) / (2 * aa)
    i_exact = (volts - k * w_exact) / r
    assert w == pytest.approx(w_exact, rel=1e-12)
    assert i == pytest.approx(i_exact, rel=1e-10)
    di, dw, shaft = motor_rates(i, w, volts, KQ14 * w * w, pack_motor(p))
    assert abs(di) * p.inductance_H < 1e-9 * volts
    assert abs(dw) * p.rotor_inertia_kgm2 < 1e-12
    assert shaft == pytest.approx(KQ14 * w * w, rel=1e-10)


def test_steady_state_negative_voltage_and_no_load():
    p = mt2826()
    w, i = steady_state(-10.0, lambda x: KQ14 * x * abs(x), p)
    wp, ip = steady_state(10.0, lambda x: KQ14 * x * abs(x), p)
    assert w == pytest.approx(-wp, rel=1e-12) and i == pytest.approx(-ip, rel=1e-10)
    w0, i0 = steady_state(14.8, lambda x: 0.0, p)
    assert i0 == pytest.approx(0.7 + 2e-6 * w0 / p.k_Vs_per_rad, rel=1e-9)


# ---------------------------------------------------------------- stiffness
def _full_rhs(row, volts, kq):
    def f(y):
        di, dw, _ = motor_rates(y[0], y[1], volts, kq * y[1] * abs(y[1]), row)
        return np.array([di, dw])
    return f


def rk4(row, volts, kq, dt, t_end, y0=(0.0, 0.0)):
    f = _full_rhs(row, volts, kq)
    y = np.array(y0, dtype=float)
    with np.errstate(all="ignore"):
        for _ in range(int(round(t_end / dt))):
            k1 = f(y)
            k2 = f(y + 0.5 * dt * k1)
            k3 = f(y + 0.5 * dt * k2)
            k4 = f(y + dt * k3)
            y = y + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            if not np.all(np.isfinite(y)) or abs(y[0]) > 1e8:
                return None  # diverged
    return y


def euler(row, volts, kq, dt, t_end):
    f = _full_rhs(row, volts, kq)
    y = np.zeros(2)
    with np.errstate(all="ignore"):
        for _ in range(int(round(t_end / dt))):
            y = y + dt * f(y)
            if not np.all(np.isfinite(y)) or abs(y[0]) > 1e8:
                return None
    return y


def exponential(row, volts, kq, dt, t_end):
    """Current advanced exactly with Omega frozen; Omega by explicit Euler with the new current."""
    i, w = 0.0, 0.0
    for _ in range(int(round(t_end / dt))):
        i = current_step_exact(i, w, volts, dt, row)
        _, dw, _ = motor_rates(i, w, volts, kq * w * abs(w), row)
        w = w + dt * dw
    return np.array([i, w])


def reference(row, volts, kq, t_end):
    sol = solve_ivp(lambda t, y: _full_rhs(row, volts, kq)(y), (0.0, t_end), [0.0, 0.0],
                    method="Radau", rtol=1e-11, atol=1e-10)
    return sol.y[:, -1]


@pytest.mark.parametrize("dt", [1e-3, 4e-3])
@pytest.mark.parametrize("path", MOTOR_FILES, ids=lambda f: f.stem)
def test_exponential_step_stable_and_reaches_steady_state(path, dt):
    p = MotorParams.from_toml(path).with_added_inertia(5e-4)
    row = pack_motor(p)
    volts = 12.0
    y = exponential(row, volts, KQ14, dt, 1.5)
    w_ss, i_ss = steady_state(volts, lambda x: KQ14 * x * x, p)
    assert np.all(np.isfinite(y))
    assert y[1] == pytest.approx(w_ss, rel=1e-6)
    assert y[0] == pytest.approx(i_ss, rel=1e-5)
    # explicit RK4 at the same step: stable iff R dt / L is inside RK4's real-axis limit (~2.785)
    ratio = row[0] * dt / row[1]
    if ratio > 2.8:
        assert rk4(row, volts, KQ14, dt, 0.2) is None


def test_exponential_step_converges_first_order():
    p = mt2826()
    row = pack_motor(p)
    volts, t_end = 12.0, 0.048  # spin-up transient (a multiple of every dt)
    y_ref = reference(row, volts, KQ14, t_end)
    errs = []
    for dt in (4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4):
        y = exponential(row, volts, KQ14, dt, t_end)
        errs.append(abs(y[1] - y_ref[1]) / abs(y_ref[1]))
    errs = np.array(errs)
    assert np.all(np.diff(errs) < 0)
    orders = np.log2(errs[:-1] / errs[1:])
    assert np.all(orders > 0.8), orders
    assert errs[2] < 1e-2  # 1 ms: under one percent in speed (first-order scheme)


@pytest.mark.parametrize("inductance_H", [5e-6, 10e-6])
def test_explicit_integrators_diverge_at_1ms_when_stiff(inductance_H):
    """R dt / L = 8 and 4 at 1 ms: beyond explicit RK4's (2.785) and Euler's (2) limits."""
    p = mt2826(inductance_H=inductance_H)
    row = pack_motor(p)
    dt = 1e-3
    assert row[0] * dt / row[1] > 2.8
    assert rk4(row, 12.0, KQ14, dt, 0.2) is None
    assert euler(row, 12.0, KQ14, dt, 0.2) is None
    y = exponential(row, 12.0, KQ14, dt, 1.5)
    w_ss, _ = steady_state(12.0, lambda x: KQ14 * x * x, p)
    assert y[1] == pytest.approx(w_ss, rel=1e-6)


def test_explicit_rk4_fine_when_not_stiff():
    """Sanity of the divergence criterion: R dt / L = 0.5 integrates fine with RK4."""
    row = pack_motor(mt2826())
    y = rk4(row, 12.0, KQ14, 2.5e-4, 0.05)
    y_ref = reference(row, 12.0, KQ14, 0.05)
    assert y is not None
    assert y[1] == pytest.approx(y_ref[1], rel=1e-8)


def test_current_step_exact_is_exact_for_frozen_speed():
    row = pack_motor(mt2826())
    i0, w, v, dt = 3.0, 250.0, 11.0, 3e-3
    sol = solve_ivp(lambda t, y: [(v - row[0] * y[0] - row[M_K] * w) / row[1]], (0, dt), [i0],
                    method="Radau", rtol=1e-12, atol=1e-12)
    assert current_step_exact(i0, w, v, dt, row) == pytest.approx(sol.y[0, -1], rel=1e-9)


# ---------------------------------------------------------------- parameter errors
GOOD = """[motor]
name = "test"
kv_rpm_per_V = 380.0
resistance_ohm = 0.04
no_load_current_A = 0.7
inductance_H = 2.0e-5
rotor_inertia_kgm2 = 1.5e-5
friction_Nms = 2.0e-6
max_current_A = 30.0
"""


def _err(tmp_path: Path, text: str) -> str:
    f = tmp_path / "bad_motor.toml"
    f.write_text(text)
    with pytest.raises(ParamError) as ei:
        MotorParams.from_toml(f)
    msg = str(ei.value)
    assert "\n" not in msg and "bad_motor.toml" in msg
    return msg


def test_good_file_loads(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text(GOOD)
    p = MotorParams.from_toml(f)
    assert dataclasses.is_dataclass(p) and p.kv_rpm_per_V == 380.0


def test_missing_key(tmp_path):
    assert "motor.inductance_H" in _err(tmp_path, GOOD.replace("inductance_H = 2.0e-5\n", ""))


def test_unknown_key(tmp_path):
    msg = _err(tmp_path, GOOD + "poles = 14\n")
    assert "motor.poles" in msg and "no such key" in msg


def test_wrong_type(tmp_path):
    msg = _err(tmp_path, GOOD.replace("kv_rpm_per_V = 380.0", 'kv_rpm_per_V = "380"'))
    assert "motor.kv_rpm_per_V" in msg and "a number" in msg


def test_negative_resistance(tmp_path):
    msg = _err(tmp_path, GOOD.replace("resistance_ohm = 0.04", "resistance_ohm = -0.04"))
    assert "motor.resistance_ohm" in msg and "> 0" in msg


def test_missing_table(tmp_path):
    assert "motor" in _err(tmp_path, GOOD.replace("[motor]", "[motors]"))


def test_friction_skips_tanh_only_where_it_is_exactly_one():
    """motor_rates takes tanh(Omega/omega_eps) as +-1 beyond TANH_ONE without calling it: there
    math.tanh is +-1.0 to the last bit, so the rates are those of the formula, bit for bit."""
    from sitl.physics.motor import M_EPS, M_I0, M_INV_J, M_K, M_B, TANH_ONE, motor_rates
    z = np.concatenate([np.linspace(-40.0, 40.0, 8001), [TANH_ONE, -TANH_ONE, np.nextafter(TANH_ONE, 99.0)]])
    assert all(math.tanh(float(v)) == math.copysign(1.0, v) for v in z if abs(v) > TANH_ONE)
    row = np.array([0.08, 4e-5, 0.011, 0.6, 3e-5, 2e-6, 5.0, 40.0, 2000.0, 1 / 4e-5, 1 / 3e-5])
    for omega in z * row[M_EPS]:
        di, dw, shaft = motor_rates(3.0, float(omega), 11.0, 0.01, row)
        friction = row[M_B] * omega + row[M_K] * row[M_I0] * math.tanh(omega / row[M_EPS])
        assert shaft == row[M_K] * 3.0 - friction
        assert dw == (shaft - 0.01) * row[M_INV_J]
