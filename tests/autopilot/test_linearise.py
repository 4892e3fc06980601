"""Linearisation in the regular error state: coordinates, finite-difference check, nonlinear response,
controllability."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from autopilot.design.linearise import (compose_state, controllability, error_input_names, error_state,
                                 error_state_names, jacobians, linearise, quat_exp, quat_log)
from autopilot.design.trim import trim_sweep
from sitl.physics.rigid_body import quat_from_euler
from sitl.physics.vehicle import VEHICLES, load_vehicle

SPEEDS = [0.0, 5.0, 10.0, 11.0, 13.0, 20.0]


@pytest.fixture(scope="module")
def vehicles():
    return {n: load_vehicle(n) for n in VEHICLES}


@pytest.fixture(scope="module")
def points(vehicles):
    return {n: {p.airspeed_mps: p for p in trim_sweep(v, SPEEDS)} for n, v in vehicles.items()}


# ---------------------------------------------------------------- independent quaternion maths
def _qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _exp(v):
    th = np.linalg.norm(v)
    if th == 0.0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([[math.cos(th / 2)], math.sin(th / 2) * np.asarray(v) / th])


def _log(q):
    q = q if q[0] >= 0 else -q
    s = np.linalg.norm(q[1:])
    return np.zeros(3) if s == 0.0 else 2.0 * math.atan2(s, q[0]) * q[1:] / s


def _compose(xr, dx):
    x = np.array(xr, float)
    x[0:6] += dx[0:6]
    x[6:10] = _qmul(xr[6:10], _exp(dx[6:9]))
    x[10:-1] += dx[9:]
    return x


def _err(x, xr):
    qi = np.array([xr[6], -xr[7], -xr[8], -xr[9]])
    return np.concatenate([x[0:6] - xr[0:6], _log(_qmul(qi, x[6:10])), x[10:-1] - xr[10:-1]])


def _err_rate(v, xr, u, dx, pos_rate, tau=1e-6):
    """d(dx)/dt at x_ref (+) dx: plant derivative, the attitude part from the plant's own qdot."""
    x = _compose(xr, dx)
    xd = v.derivative(0.0, x, u)
    g = np.empty(len(dx))
    g[0:3] = xd[0:3] - pos_rate
    g[3:6] = xd[3:6]
    qp = x[6:10] + tau * xd[6:10]
    qm = x[6:10] - tau * xd[6:10]
    g[6:9] = (_err(np.concatenate([x[:6], qp / np.linalg.norm(qp), x[10:]]), xr)[6:9]
              - _err(np.concatenate([x[:6], qm / np.linalg.norm(qm), x[10:]]), xr)[6:9]) / (2 * tau)
    g[9:] = xd[10:-1]
    return g


def _fd_jacobians(v, p, rel=3e-5):
    """Plain central differences, steps unrelated to the module's."""
    xr, ur = np.array(p.x), np.array(p.u)
    ne = v.nx - 2
    pos_rate = v.derivative(0.0, xr, ur)[0:3]
    scale = np.concatenate([np.ones(3), np.full(3, max(1.0, np.linalg.norm(xr[3:6]))), np.full(3, 0.1),
                            np.ones(3), np.full(v.n_rotors, 10.0), np.full(v.n_rotors, 300.0),
                            np.full(v.n_servos, 0.1)])
    A = np.empty((ne, ne))
    for j in range(ne):
        h = rel * scale[j]
        e = np.zeros(ne)
        e[j] = h
        omega_j = 12 + v.n_rotors <= j < 12 + 2 * v.n_rotors
        if omega_j and xr[j + 1] <= h:           # rotor at rest: the propeller model clamps negative speeds
            A[:, j] = (_err_rate(v, xr, ur, e, pos_rate) - _err_rate(v, xr, ur, 0 * e, pos_rate)) / h
        else:
            A[:, j] = (_err_rate(v, xr, ur, e, pos_rate) - _err_rate(v, xr, ur, -e, pos_rate)) / (2 * h)
    B = np.empty((ne, v.nu))
    for j in range(v.nu):
        h = rel * (3.0 if j < v.n_rotors else 0.1)
        up, um = ur.copy(), ur.copy()
        up[j] += h
        if j < v.n_rotors and ur[j] <= h:        # motor off: the ESC cannot go below 0 V
            B[:, j] = (_err_rate(v, xr, up, np.zeros(ne), pos_rate) - _err_rate(v, xr, ur, np.zeros(ne), pos_rate)) / h
        else:
            um[j] -= h
            B[:, j] = (_err_rate(v, xr, up, np.zeros(ne), pos_rate) - _err_rate(v, xr, um, np.zeros(ne), pos_rate)) / (2 * h)
    return A, B


# ---------------------------------------------------------------- coordinates
def test_quat_exp_log_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(100):
        v = rng.normal(size=3)
        v *= rng.uniform(0, 3.1) / np.linalg.norm(v)
        np.testing.assert_allclose(quat_log(quat_exp(v)), v, atol=1e-12)
        np.testing.assert_allclose(quat_exp(v), _exp(v), atol=1e-15)
    np.testing.assert_allclose(quat_log(quat_exp([1e-10, -2e-10, 3e-10])), [1e-10, -2e-10, 3e-10], rtol=1e-9)


def test_error_state_round_trip_at_every_attitude(vehicles):
    v = vehicles["hybrid_quadrotor"]
    rng = np.random.default_rng(7)
    for pitch in (0.0, 45.0, 89.999, 90.0, 90.001, 135.0):
        xr = v.initial_state((1.0, 2.0, -30.0), quat_from_euler(0.3, math.radians(pitch), -2.0), (5.0, 0.1, 1.0),
                             (0.1, -0.2, 0.05), rotor_speeds_radps=[400.0] * 4)
        for scale in (1e-6, 1e-2, 1.0, 3.0):
            dx = rng.normal(size=v.nx - 2) * scale
            d = dx[6:9]
            if np.linalg.norm(d) > 3.0:
                dx[6:9] = d * 3.0 / np.linalg.norm(d)
            x = compose_state(v, xr, dx)
            assert np.linalg.norm(x[6:10]) == pytest.approx(1.0, abs=1e-14)
            np.testing.assert_allclose(error_state(v, x, xr), dx, atol=1e-10 * max(1.0, scale))
            np.testing.assert_allclose(x, _compose(xr, dx), atol=1e-12)
            # e = x_ref - x in these coordinates is exactly the negative
            np.testing.assert_allclose(error_state(v, xr, x), -error_state(v, x, xr), atol=1e-10 * max(1.0, scale))


def test_error_state_ignores_quaternion_sign_and_drops_charge(vehicles):
    v = vehicles["hybrid_plane"]
    xr = v.initial_state((0, 0, -30), quat_from_euler(0.1, 0.2, 0.3))
    x = xr.copy()
    x[6:10] *= -1.0
    x[-1] = 123.0
    np.testing.assert_allclose(error_state(v, x, xr), 0.0, atol=1e-15)
    assert len(error_state_names(v)) == v.nx - 2
    assert "charge_used_C" not in " ".join(error_state_names(v))
    assert error_state_names(v)[6:9] == ("dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad")


# ---------------------------------------------------------------- A, B
@pytest.mark.parametrize("name", VEHICLES)
@pytest.mark.parametrize("speed", [0.0, 5.0, 13.0, 20.0])
def test_jacobians_match_independent_finite_differences(vehicles, points, name, speed):
    v = vehicles[name]
    p = points[name][speed]
    A, B = jacobians(v, p)
    At, Bt = _fd_jacobians(v, p)
    # compare per row against the row's scale (entries span 1e-6 .. 1e5)
    for M, Mt, label in ((A, At, "A"), (B, Bt, "B")):
        row = np.maximum(np.abs(Mt).max(axis=1, keepdims=True), 1e-9)
        err = np.abs(M - Mt) / row
        i, j = np.unravel_index(np.argmax(err), err.shape)
        assert err.max() < 2e-4, (label, error_state_names(v)[i], j, M[i, j], Mt[i, j])


def test_richardson_and_step_size_agree(vehicles, points):
    for name in VEHICLES:
        v = vehicles[name]
        p = points[name][13.0]
        A, B = jacobians(v, p)
        for kw in (dict(richardson=False), dict(step_factor=0.1), dict(step_factor=10.0)):
            A2, B2 = jacobians(v, p, **kw)
            assert np.max(np.abs(A2 - A)) <= 1e-5 * np.max(np.abs(A)), (name, kw)
            assert np.max(np.abs(B2 - B)) <= 1e-5 * np.max(np.abs(B)), (name, kw)


def test_state_space_is_labelled(vehicles, points):
    import control
    v = vehicles["hybrid_plane"]
    sys = linearise(v, points["hybrid_plane"][13.0])
    assert isinstance(sys, control.StateSpace)
    assert sys.nstates == v.nx - 2 and sys.ninputs == v.nu and sys.noutputs == v.nx - 2
    assert list(sys.state_labels) == list(error_state_names(v))
    assert list(sys.input_labels) == list(error_input_names(v))
    assert sys.name == "hybrid_plane@13mps"
    # the same model from (x, u) directly
    sys2 = linearise(v, points["hybrid_plane"][13.0].x, points["hybrid_plane"][13.0].u, name="x")
    np.testing.assert_array_equal(sys.A, sys2.A)


# ---------------------------------------------------------------- nonlinear response
def _scales(v):
    return np.concatenate([np.full(3, 0.1), np.full(3, 0.1), np.full(3, 0.01), np.full(3, 0.1),
                           np.full(v.n_rotors, 1.0), np.full(v.n_rotors, 10.0), np.full(v.n_servos, 0.01)])


# the Hybrid Quadrotor at 13 m/s diverges at 15 1/s (its wing sits on the 5-6 deg step of the cm table):
# a shorter horizon and a 100 times smaller perturbation keep the response in the linear range
@pytest.mark.parametrize("name,speed,horizon,amp", [("hybrid_quadrotor", 0.0, 0.5, 1.0),
                                                    ("hybrid_quadrotor", 20.0, 0.5, 1.0),
                                                    ("hybrid_quadrotor", 13.0, 0.2, 0.01),
                                                    ("hybrid_plane", 0.0, 0.5, 1.0), ("hybrid_plane", 13.0, 0.5, 1.0)])
def test_linear_model_predicts_the_nonlinear_response(vehicles, points, name, speed, horizon, amp):
    v = vehicles[name]
    p = points[name][speed]
    A, B = jacobians(v, p)
    nr = v.n_rotors
    rng = np.random.default_rng(11)
    dx0 = np.zeros(v.nx - 2)
    dx0[3:6] = rng.normal(size=3) * 0.02
    dx0[6:9] = rng.normal(size=3) * 2e-3
    dx0[9:12] = rng.normal(size=3) * 5e-3
    dx0[12 + nr:12 + 2 * nr] = rng.normal(size=nr) * 1.0
    du = np.zeros(v.nu)
    du[:nr] = np.abs(rng.normal(size=nr)) * 0.02           # >= 0: motors at 0 V stay admissible
    du[nr:] = rng.normal(size=v.nu - nr) * 2e-3
    dx0 *= amp
    du *= amp
    x0 = compose_state(v, p.x, dx0)
    u = np.array(p.u) + du
    hist = v.simulate(x0, u, horizon, 1e-3, 0.01)
    s = _scales(v) * amp
    worst = 0.0
    for t, x in zip(hist.t_s[1:], hist.x[1:]):
        ref = np.array(p.x)
        ref[0:3] += p.xdot[0:3] * t
        dnl = error_state(v, x, ref)
        # x(t) = e^{At} x0 + A^-1 (e^{At} - I) B du, via the augmented exponential
        n = len(dx0)
        M = np.zeros((n + 1, n + 1))
        M[:n, :n] = A
        M[:n, n] = B @ du
        E = expm(M * t)
        dlin = E[:n, :n] @ dx0 + E[:n, n]
        err = np.max(np.abs(dnl - dlin) / s)
        size = np.max(np.abs(dlin - dx0) / s)          # how far the response has moved
        worst = max(worst, err / max(size, 1e-3))
    print(f"{name} {speed} m/s: linear vs nonlinear over {horizon} s, worst relative error {worst:.2e}")
    assert worst < 0.05


# ---------------------------------------------------------------- controllability
@pytest.mark.parametrize("name", VEHICLES)
def test_controllable_at_every_operating_point(vehicles, points, name):
    v = vehicles[name]
    for speed, p in points[name].items():
        c = controllability(linearise(v, p))
        assert c.controllable, (name, speed, c.pbh_rank_deficient)
        assert c.ctrb_rank == c.n_states == v.nx - 2, (name, speed)
        print(f"{name} {speed:4.1f} m/s: PBH margin {c.min_pbh_margin:.1e}, staircase rank {c.ctrb_rank}/{c.n_states}")


def test_uncontrollable_modes_are_found(vehicles, points):
    """Hybrid Plane in hover with only its control surfaces as inputs: nothing but the servos moves."""
    import control
    v = vehicles["hybrid_plane"]
    sys = linearise(v, points["hybrid_plane"][0.0])
    nr = v.n_rotors
    surf = control.StateSpace(sys.A, sys.B[:, nr:], sys.C, sys.D[:, nr:], states=list(sys.state_labels),
                              inputs=list(sys.input_labels)[nr:])
    c = controllability(surf)
    assert not c.controllable
    assert c.ctrb_rank == v.n_servos
    bad_states = {s for _, s, _ in c.pbh_rank_deficient}
    assert not any(s.startswith("ddelta") for s in bad_states)
