"""Analytic checks of the rigid body and quaternion kinematics (thesis eq. 1-2)."""
import math

import numpy as np
import pytest

from sitl.physics.integrate import etdrk4_coefficients, normalise_quaternion
from sitl.physics.rigid_body import (euler_from_quat, quat_from_euler, quat_multiply, quat_to_dcm,
                             rigid_body_rates)


def _rk4(f, x, dt):
    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _body(m, J, force_ned=np.zeros(3), moment_b=np.zeros(3)):
    Ji = np.linalg.inv(J)

    def f(x):
        R = quat_to_dcm(*x[6:10])
        out = np.zeros(13)
        rigid_body_rates(x, R.T @ force_ned, moment_b, m, J, Ji, out, R)
        return out
    return f


def _state(q=(1, 0, 0, 0), v=(0, 0, 0), w=(0, 0, 0)):
    x = np.zeros(13)
    x[3:6] = v
    x[6:10] = q
    x[10:13] = w
    return x


def test_free_fall_matches_analytic_parabola():
    m, g = 2.0, 9.80665
    J = np.diag([0.1, 0.2, 0.3])
    q = quat_from_euler(0.3, 1.2, -2.0)            # any attitude: gravity is applied in body axes
    v0_ned = np.array([3.0, -1.0, -4.0])
    R = quat_to_dcm(*q)
    x = _state(q, R.T @ v0_ned)
    f = _body(m, J, force_ned=np.array([0, 0, m * g]))
    dt, T = 0.01, 2.0
    for _ in range(int(T / dt)):
        x = _rk4(f, x, dt)
    expected = v0_ned * T + 0.5 * np.array([0, 0, g]) * T ** 2
    np.testing.assert_allclose(x[0:3], expected, atol=1e-9)
    np.testing.assert_allclose(quat_to_dcm(*x[6:10]) @ x[3:6], v0_ned + np.array([0, 0, g * T]), atol=1e-9)


def test_torque_free_rotation_conserves_energy_and_momentum_and_norm():
    J = np.array([[0.17, 0.01, -0.02], [0.01, 0.062, 0.005], [-0.02, 0.005, 0.16]])
    x = _state(quat_from_euler(0.1, 0.2, 0.3), w=(4.0, 0.5, 3.0))     # near the unstable middle axis
    f = _body(1.0, J)

    def invariants(x):
        w = x[10:13]
        R = quat_to_dcm(*x[6:10])
        return 0.5 * w @ J @ w, R @ (J @ w)       # energy, angular momentum in the inertial frame

    e0, h0 = invariants(x)
    dt = 1e-3
    for i in range(5000):
        x = _rk4(f, x, dt)
        normalise_quaternion(x, 6)
    e1, h1 = invariants(x)
    assert abs(e1 - e0) / e0 < 1e-9
    np.testing.assert_allclose(h1, h0, rtol=0, atol=1e-9 * np.linalg.norm(h0))
    assert abs(np.linalg.norm(x[6:10]) - 1) < 1e-14


def test_quaternion_norm_drift_without_renormalisation_is_small_and_renormalisation_removes_it():
    J = np.diag([0.1, 0.2, 0.3])
    f = _body(1.0, J)
    x = _state(w=(10.0, -7.0, 5.0))
    for _ in range(2000):
        x = _rk4(f, x, 2e-3)
    drift = abs(np.linalg.norm(x[6:10]) - 1)
    assert 0 < drift < 1e-4
    normalise_quaternion(x, 6)
    assert abs(np.linalg.norm(x[6:10]) - 1) < 1e-15


def test_constant_rate_rotation_matches_exact_quaternion():
    w = np.array([0.3, -0.2, 0.5])
    f = _body(1.0, np.eye(3) * 0.1)     # symmetric body: omega stays constant
    x = _state(w=w)
    T, dt = 3.0, 1e-2
    for _ in range(int(T / dt)):
        x = _rk4(f, x, dt)
    ang = np.linalg.norm(w) * T
    axis = w / np.linalg.norm(w)
    q_exact = np.concatenate([[math.cos(ang / 2)], math.sin(ang / 2) * axis])
    np.testing.assert_allclose(x[6:10], q_exact, atol=1e-10)


def test_dcm_and_euler_helpers_are_consistent():
    q = quat_from_euler(0.2, -0.4, 1.0)
    np.testing.assert_allclose(euler_from_quat(q), (0.2, -0.4, 1.0), atol=1e-12)
    R = quat_to_dcm(*q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    # composition: R(a b) = R(a) R(b)
    b = quat_from_euler(-0.5, 0.1, 0.3)
    np.testing.assert_allclose(quat_to_dcm(*quat_multiply(q, b)), R @ quat_to_dcm(*b), atol=1e-14)
    # tail-sitter hover attitude: body x up, body z north (the thesis' start)
    qh = quat_from_euler(0.0, math.pi / 2, 0.0)
    Rh = quat_to_dcm(*qh)
    np.testing.assert_allclose(Rh[:, 0], [0, 0, -1], atol=1e-15)
    np.testing.assert_allclose(Rh[:, 2], [1, 0, 0], atol=1e-15)


def test_etdrk4_reduces_to_rk4_for_nonstiff_states_and_is_exact_for_constant_forcing():
    co = etdrk4_coefficients([0.0, 500.0], 1e-3, explicit_limit=0.0)
    E, E2, Q, f1, f2, f3, a_split = co
    assert a_split[1] == 500.0
    assert E[0] == 1 and E2[0] == 1 and Q[0] == 5e-4 and f1[0] == f2[0] == f3[0] == 1e-3 / 6
    # y' = -a y + b has the exact solution y = b/a + (y0 - b/a) e^{-a t}; ETDRK4 reproduces it
    a, b, y, h = 500.0, 3.0, 0.0, 1e-3
    E, E2, Q, f1, f2, f3, _ = [c[1] for c in co]
    for _ in range(10):
        N = b                     # constant forcing: every stage sees the same N
        y = E * y + f1 * N + 2 * f2 * (N + N) + f3 * N
    assert abs(y - (b / a) * (1 - math.exp(-a * 10 * h))) < 1e-14


@pytest.mark.parametrize("a", [0.0, 20.0, 2000.0])
def test_etdrk4_is_fourth_order(a):
    """y' = -a y + cos(t) y^0 + sin(3 t) has a smooth solution; the error falls as h^4."""
    def N(t, y):
        return math.cos(t) + math.sin(3 * t) * 0.5 * y / (1 + y * y)

    def run(h, T=0.4):
        co = etdrk4_coefficients([a], h, explicit_limit=0.0)
        E, E2, Q, f1, f2, f3, _ = [c[0] for c in co]
        y, t = 1.0, 0.0
        for _ in range(int(round(T / h))):
            n1 = N(t, y)
            ya = E2 * y + Q * n1
            n2 = N(t + h / 2, ya)
            yb = E2 * y + Q * n2
            n3 = N(t + h / 2, yb)
            yc = E2 * ya + Q * (2 * n3 - n1)
            n4 = N(t + h, yc)
            y = E * y + f1 * n1 + 2 * f2 * (n2 + n3) + f3 * n4
            t += h
        return y

    ref = run(1e-4)
    errs = [abs(run(h) - ref) for h in (0.04, 0.02, 0.01)]
    if a > 1000:
        # stiff: a h = 20..80, the solution sits on its slow manifold and the scheme keeps it
        assert max(errs) < 1e-7, errs
        return
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert all(o > 3.6 for o in orders), (errs, orders)


def test_mildly_stiff_states_fall_back_to_plain_rk4():
    co = etdrk4_coefficients([1000.0, 3000.0], 1e-3)      # a h = 1 (RK4) and 3 (exponential)
    assert co[6, 0] == 0.0 and co[3, 0] == 1e-3 / 6
    assert co[6, 1] == 3000.0 and co[0, 1] == pytest.approx(math.exp(-3.0))
