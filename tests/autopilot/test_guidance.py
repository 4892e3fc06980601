"""Guidance geometry and gain blending (no flight needed)."""
import math

import numpy as np
import pytest

from autopilot.control_law import blend_weights
from autopilot.guidance import (approach, limit_attitude, quat_exp, quat_log, quat_yaw, wing_heading,
                                wrap_pi)
from sitl.physics.rigid_body import quat_from_euler, quat_multiply


def _angle(a, b):
    d = quat_multiply(np.array([a[0], -a[1], -a[2], -a[3]]), b)
    return float(np.linalg.norm(quat_log(d)))


def test_exp_log_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(50):
        v = rng.normal(size=3)
        v *= rng.uniform(0, 3.1) / np.linalg.norm(v)     # the log map takes the short way: |v| < pi
        np.testing.assert_allclose(quat_log(quat_exp(v)), v, atol=1e-12)
    np.testing.assert_allclose(quat_log(quat_exp([1e-9, 0, 0])), [1e-9, 0, 0], atol=1e-20)


def test_attitude_reference_moves_at_most_pi_over_16():
    hover = quat_from_euler(0, math.pi / 2, 0)           # tail-sitter hover, 90 deg pitch
    cruise = quat_from_euler(0, math.radians(6), 1.0)    # forward flight, another heading
    lim = math.pi / 16
    ref = limit_attitude(hover, cruise, lim)
    assert _angle(hover, ref) == pytest.approx(lim, abs=1e-12)
    # repeatedly stepping reaches the target and stops there
    q = hover
    for _ in range(20):
        q = limit_attitude(q, cruise, lim)
    assert _angle(q, cruise) < 1e-9
    # a target within the limit is returned as it is
    near = quat_multiply(hover, quat_exp([0.05, 0.02, 0.0]))
    np.testing.assert_allclose(limit_attitude(hover, near, lim), near, atol=1e-12)


def test_wing_heading_is_regular_through_the_tail_sitter_hover():
    for psi in (-2.5, -0.3, 0.0, 1.0, 3.0):
        for pitch in (0.0, 0.5, math.pi / 2, 1.9):
            q = quat_from_euler(0.0, pitch, psi)
            assert wrap_pi(wing_heading(q) - psi) == pytest.approx(0.0, abs=1e-12)
    # heading rotation composes: yaw(psi) * q_trim has heading psi
    q = quat_multiply(quat_yaw(0.8), quat_from_euler(0, math.pi / 2, 0))
    assert wing_heading(q) == pytest.approx(0.8, abs=1e-12)


def test_blend_weights_partition_of_unity():
    speeds = [0.0, 7.0, 13.0]
    for v, expect in ((0.0, [1, 0, 0]), (3.5, [0.5, 0.5, 0]), (10.0, [0, 0.5, 0.5]), (20.0, [0, 0, 1])):
        np.testing.assert_allclose(blend_weights(speeds, v), expect)
    w = blend_weights([13.0, 0.0, 7.0], 9.0)            # order does not matter
    assert w.sum() == pytest.approx(1.0) and w[1] == 0.0


def test_approach():
    assert approach(0.0, 1.0, 0.3) == 0.3 and approach(0.9, 1.0, 0.3) == 1.0 and approach(0.0, -1.0, 0.5) == -0.5


def test_compiled_set_blend_is_blend_weights():
    """The control law's compiled set choice (_blend_pair) gives blend_weights' weights, the two
    acting sets in file order, at the design airspeeds, between them and outside them."""
    from autopilot.control_law import _blend_pair
    rng = np.random.default_rng(3)
    for speeds in ([0.0, 7.0, 13.0], [13.0, 0.0, 7.0, 20.0], [4.0], [0.0, 0.0, 9.0]):
        a = np.asarray(speeds)
        order = np.argsort(a)
        vs = np.concatenate([a, a + 1e-9, a - 1e-9, rng.uniform(-5.0, 25.0, 40)])
        for v in vs:
            w0, i0, w1, i1 = _blend_pair(a[order], order.astype(np.int64), len(a), float(v))
            got = np.zeros(len(a))
            got[i0] += w0
            if i1 >= 0:
                got[i1] += w1
                assert i0 < i1 and w1 > 0.0
            assert w0 > 0.0
            np.testing.assert_allclose(got, blend_weights(a, float(v)), rtol=0, atol=1e-12)


def test_compiled_reference_trim_is_the_slerp():
    """The control law's compiled reference trim (_trim_at): linear in the states and inputs
    between neighbouring trims, the attitude by slerp (q_a exp(f log(q_a^-1 q_b))), the end trims
    outside."""
    from autopilot.control_law import _trim_at
    from autopilot.guidance import quat_conj
    rng = np.random.default_rng(4)
    speeds = np.array([0.0, 6.0, 13.0])
    xs = rng.normal(size=(3, 12))
    for k in range(3):
        xs[k, 6:10] = quat_from_euler(*rng.uniform(-1.0, 1.0, 3))
    us = rng.normal(size=(3, 5))
    logs = np.array([quat_log(quat_multiply(quat_conj(xs[j, 6:10]), xs[j + 1, 6:10])) for j in range(2)])
    x, u = np.empty(12), np.empty(5)
    for v in (-1.0, 0.0, 2.5, 6.0, 9.0, 13.0, 20.0):
        _trim_at(v, speeds, xs, us, logs, x, u)
        if v <= 0.0 or v >= 13.0:
            k = 0 if v <= 0.0 else 2
            np.testing.assert_array_equal(x, xs[k])
            np.testing.assert_array_equal(u, us[k])
            continue
        j = 0 if v < 6.0 else 1
        f = (v - speeds[j]) / (speeds[j + 1] - speeds[j])
        lin = (1 - f) * xs[j] + f * xs[j + 1]
        np.testing.assert_allclose(np.delete(x, range(6, 10)), np.delete(lin, range(6, 10)), atol=1e-12)
        np.testing.assert_allclose(u, (1 - f) * us[j] + f * us[j + 1], atol=1e-12)
        np.testing.assert_allclose(x[6:10], quat_multiply(xs[j, 6:10], quat_exp(f * logs[j])), atol=1e-12)
        # the slerp is the geodesic: it ends on q_b and its angle from q_a grows linearly with f
        assert _angle(xs[j, 6:10], x[6:10]) == pytest.approx(f * np.linalg.norm(logs[j]), abs=1e-9)
