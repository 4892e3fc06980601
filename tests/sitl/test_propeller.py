"""Propeller model: closed form, inflow, edge cases, parameter files, command line."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sitl.physics.propeller as P
from sitl.physics.params import ParamError
from sitl.physics.propeller_reference import model6_quadrature

ROOT = Path(__file__).resolve().parents[2]
RHO = 1.225


def _thesis_prop(hub=0.15, nonuniform=True, **section):
    sec = dict(cl_max=1.2, cl_delta=0.8, cl_alpha_per_rad=3.0, cd0=0.02, cd_alpha_per_rad2=1.0,
               cd90=1.3, alpha_attached_min_deg=-6.0, alpha_attached_max_deg=25.0, stall_blend_deg=5.0)
    sec.update(section)
    return P.PropellerParams(source="test", diameter_m=0.3556, blades=2, hub_radius_ratio=hub,
                             nonuniform_inflow=nonuniform, section=P.SectionParams(**sec),
                             chord_m=0.025, theta0_deg=35.0, theta_tw_deg=-20.0)


@pytest.fixture(scope="module")
def pk_thesis():
    return P.pack_propeller(_thesis_prop())


@pytest.fixture(scope="module", params=["apc_14x12e", "apc_14x10e", "apc_17x8e", "apc_14x7e"])
def prop(request):
    return P.Propeller(request.param)


# ------------------------------------------------------------------------------- closed form
@pytest.mark.parametrize("name", ["thesis", "apc_14x12e", "apc_17x8e"])
def test_closed_form_equals_quadrature_of_the_same_integrand(name):
    pk = P.pack_propeller(_thesis_prop() if name == "thesis" else P.load_propeller(name))
    ri = pk[P.P_RI]
    worst = 0.0
    for mu in (0.0, 1e-7, 1e-3, 0.02, 0.06, 0.1, 0.8 * ri):
        for lam in (-0.15, 0.0, 0.04, 0.12, 0.3):
            for kap in (-0.08, 0.0, 0.03):
                a = np.array(P.model6_coefficients(mu, lam, kap, pk))
                b = np.array(model6_quadrature(mu, lam, kap, pk, nr=40, npsi=512))
                err = np.abs(a - b) / np.maximum(np.abs(b), 1e-6)
                worst = max(worst, err.max())
                assert np.all(np.abs(a - b) <= 1e-9 * np.abs(b) + 1e-15), (mu, lam, kap, a, b)
    print(f"{name}: worst relative difference closed form vs quadrature {worst:.2e}")


def test_annuli_sum_to_whole_blade(pk_thesis):
    for mu in (0.0, 0.05, 0.3, 0.7, 1.5):      # also inside the reverse-flow circle (principal values)
        for lam, kap in ((0.05, 0.02), (-0.1, 0.0), (0.2, -0.05)):
            whole = np.array(P.model6_coefficients(mu, lam, kap, pk_thesis))
            parts = sum(np.array(P.model6_coefficients_annulus(mu, lam, kap, pk_thesis, k))
                        for k in range(P.N_ANNULI))
            np.testing.assert_allclose(parts, whole, rtol=1e-11, atol=1e-15)


def test_closed_form_continuous_through_reverse_flow_edges(pk_thesis):
    """mu crossing r_i (reverse flow starts) and 1 (whole blade reversed): no jump, no NaN.

    (At mu = r_i the H-force has a square-root type corner, sqrt(r_i^2 - mu^2): continuous, not
    differentiable, hence the loose tolerance for a 1e-9 step.)"""
    ri = pk_thesis[P.P_RI]
    for edge in (ri, 1.0):
        lo = np.array(P.model6_coefficients(edge * (1 - 1e-9), 0.05, 0.02, pk_thesis))
        hi = np.array(P.model6_coefficients(edge * (1 + 1e-9), 0.05, 0.02, pk_thesis))
        at = np.array(P.model6_coefficients(edge, 0.05, 0.02, pk_thesis))
        assert np.all(np.isfinite(at))
        np.testing.assert_allclose(lo, hi, rtol=1e-4, atol=1e-12)


def test_principal_value_region_against_regularised_quadrature(pk_thesis):
    """Inside the reverse-flow circle (mu > r_i) the psi-integral of 1/(r + mu sin psi) is a
    principal value; check the closed form against quadrature of Re 1/(u + i eps), eps -> 0."""
    mu, lam, kap = 0.35, 0.08, 0.03
    g = dict(th0=pk_thesis[P.P_TH0], thtw=pk_thesis[P.P_THTW], A0=pk_thesis[P.P_A0], B=pk_thesis[P.P_B],
             a2=pk_thesis[P.P_A2], cd0=pk_thesis[P.P_CD0], cda=pk_thesis[P.P_CDA])
    ri = pk_thesis[P.P_RI]
    x, w = np.polynomial.legendre.leggauss(400)
    r = 0.5 * (1 - ri) * x + 0.5 * (1 + ri)
    wr = 0.5 * (1 - ri) * w
    psi = 2 * np.pi * (np.arange(20000) + 0.5) / 20000
    rr, pp = np.meshgrid(r, psi, indexing="ij")
    s, c = np.sin(pp), np.cos(pp)
    u = rr + mu * s
    eps = 2e-3
    inv_u = u / (u * u + eps * eps)              # Re 1/(u + i eps)
    lm = lam + kap * rr * c
    th = g["th0"] + g["thtw"] * rr
    # torque integrand r [lambda u C_L + u^2 C_D] expanded so that only 1/u is singular
    uCLu = (g["A0"] * u * u + g["B"] * (th * u * u - lm * u) - g["a2"] * (th * th * u * u - 2 * th * lm * u)
            - g["a2"] * lm * lm * u * u * inv_u)     # = u^2 C_L  (regular)
    E = lm * (g["A0"] * u + g["B"] * (th * u - lm) - g["a2"] * (th * th * u - 2 * th * lm)) \
        - g["a2"] * lm ** 3 * inv_u + g["cd0"] * u * u + g["cda"] * (th * th * u * u - 2 * th * lm * u + lm * lm)
    h = 0.5 * pk_thesis[P.P_SIGMA]
    cq_num = h * np.sum(wr * (rr * E).mean(axis=1))
    chw_num = -h * np.sum(wr * (E * s).mean(axis=1))
    chn_num = h * np.sum(wr * (E * c).mean(axis=1))
    ct, cq, chw, chn, *_ = P.model6_coefficients(mu, lam, kap, pk_thesis)
    assert np.isfinite(uCLu).all()
    for a, b in ((cq, cq_num), (chw, chw_num), (chn, chn_num)):
        assert abs(a - b) <= 2e-3 * abs(b) + 2e-7, (a, b)


# ------------------------------------------------------------------------------- inflow
def test_vrs_bridge_is_monotone_c1_and_close_to_the_empirical_curve():
    s = np.linspace(P.VRS_S_WINDMILL + 1e-9, -1e-9, 4001)
    h = np.array([P._vrs_bridge(x)[0] for x in s])
    dh = np.array([P._vrs_bridge(x)[1] for x in s])
    assert np.all(2 * h - s * dh > 0.05)          # mass flow strictly increasing in v: unique root
    assert np.all(h > 0.2)
    for k, sk in enumerate(P.VRS_KNOTS_S):        # C1 at the knots and at both ends
        for side in (-1e-9, 1e-9):
            x = min(max(sk + side, P.VRS_S_WINDMILL + 1e-12), -1e-12)
            hv, dv = P._vrs_bridge(x)
            assert hv == pytest.approx(P.VRS_KNOTS_H[k], abs=1e-6)
            assert dv == pytest.approx(P.VRS_KNOTS_DH[k], abs=1e-6)
    # induced velocity in axial descent, v/v_h against Leishman's fit of the measurements
    from scipy.optimize import brentq
    for x in np.linspace(-1.9, 0.0, 20):
        def F(g):
            G, _ = P.mass_flow_velocity(x, g)
            return g * abs(G) - 1.0
        g = brentq(F, 0.3, 5.0)
        ref = 1 - 1.125 * x - 1.372 * x ** 2 - 1.718 * x ** 3 - 0.655 * x ** 4
        assert abs(g - ref) <= 0.13 * ref, (x, g, ref)


def _momentum_residual(prop, omega, v):
    d = P.prop_loads_detail(omega, v[0], v[1], v[2], RHO, prop.pk)
    G, _ = P.mass_flow_velocity(v[0], d[6])
    Tm = 2 * RHO * prop.pk[P.P_AREA] * d[6] * math.hypot(math.hypot(v[1], v[2]), G)
    return d, Tm


def test_no_nan_sweep_and_momentum_balance(prop):
    """Omega in [0, 1500] rad/s, hub velocity up to 40 m/s in all directions: finite loads, the
    inflow solve converges (momentum thrust = blade thrust) within the iteration budget."""
    dirs = []
    for th in np.linspace(0, np.pi, 7):
        for ph in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            dirs.append((math.cos(th), math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph)))
            if th in (0.0, np.pi):
                break
    worst_it = 0
    for om in np.linspace(0.0, 1500.0, 13):
        for d in dirs:
            for V in (0.0, 0.05, 1.0, 5.0, 12.0, 25.0, 40.0):
                v = (V * d[0], V * d[1], V * d[2])
                r, Tm = _momentum_residual(prop, om, v)
                assert np.all(np.isfinite(r)), (om, v, r)
                worst_it = max(worst_it, r[9])
                assert abs(r[0] - Tm) <= 1e-7 * (abs(r[0]) + 1e-3 * (1 + om)), (om, v, r[0], Tm)
    assert worst_it <= 40
    print(f"{prop.params.name}: worst inflow iteration count {worst_it}")


def test_pure_function_and_negative_omega_clamped(prop):
    a = prop.detail(600.0, (3.0, 4.0, -2.0))
    prop.detail(100.0, (-20.0, 1.0, 0.0))
    b = prop.detail(600.0, (3.0, 4.0, -2.0))
    assert a == b
    np.testing.assert_array_equal(prop.loads(-50.0, (5.0, 2.0, 0.0))[0], prop.loads(0.0, (5.0, 2.0, 0.0))[0])


def test_thrust_and_inflow_continuous_through_vortex_ring_region():
    """Axial descent from climb through the vortex ring and turbulent wake into the windmill-brake
    state: thrust and inflow finite and continuous.  Continuity is checked by refinement: at the
    steepest step of a 0.01 m/s sweep, a 10x finer sweep must give ~10x smaller steps (a jump would
    not shrink)."""
    prop = P.Propeller("apc_17x8e")
    om = 450.0
    T0 = prop.loads(om, (0.0, 0.0, 0.0))[0][0]

    def sweep(vx, ve):
        d = np.array([P.prop_loads_detail(om, x, ve, 0.0, RHO, prop.pk) for x in vx])
        return d[:, 0], d[:, 6]

    for ve in (0.0, 0.3, 1.0):
        vx = np.arange(10.0, -45.0, -0.01)
        T, v = sweep(vx, ve)
        assert np.all(np.isfinite(T)) and np.all(np.isfinite(v))
        # thrust stays positive and plausible (between 0.5 and 2 x hover thrust) in descent
        assert np.all(T[vx < 0] > 0.5 * T0) and np.all(T[vx < 0] < 2.0 * T0)
        for y, name in ((T, "T"), (v, "v")):
            dy = np.abs(np.diff(y))
            i = int(np.argmax(dy))
            fine = np.linspace(vx[i], vx[i + 1], 11)
            Tf, vf = sweep(fine, ve)
            yf = Tf if name == "T" else vf
            ratio = np.max(np.abs(np.diff(yf))) / dy[i]
            print(f"edgewise {ve} m/s: steepest {name} step {dy[i]:.4f} per 0.01 m/s at vx = {vx[i]:.2f}, "
                  f"refined 10x: {ratio:.3f} of it")
            assert ratio < 0.2
        assert np.max(np.abs(np.diff(T))) < 0.01 * T0
    # and in rpm at a fixed descent rate (what a trim solver for Omega sees)
    oms = np.arange(50.0, 900.0, 0.5)
    T = np.array([P.prop_loads(w, -6.0, 0.0, 0.0, RHO, prop.pk)[0] for w in oms])
    assert np.max(np.abs(np.diff(T))) < 0.01 * T0
    assert np.all(np.diff(T) > 0)                # more rpm, more thrust


def test_inflow_root_is_unique_in_descent():
    """The momentum residual has a single sign change in v (no hysteresis folds) on a grid of
    descent rates, rpm and small edgewise speeds, for every propeller file."""
    for name in ("apc_14x12e", "apc_17x8e"):
        pk = P.Propeller(name).pk
        for om in np.linspace(100.0, 1500.0, 8):
            OR = om * pk[P.P_R]
            vgrid = np.linspace(-3.0, 6.0, 600) * (1.0 + 0.05 * OR)
            for vx in np.linspace(-40.0, 5.0, 46):
                for ve in (0.0, 0.5, 2.0):
                    f = np.array([P._residual(v, OR, vx, ve, pk)[0] for v in vgrid])
                    assert np.count_nonzero(np.diff(np.sign(f)) != 0) == 1, (name, om, vx, ve)


def test_thrust_increases_with_rpm_in_normal_operation(prop):
    for V in (0.0, 5.0, 10.0):
        oms = np.linspace(200, 1000, 81)
        T = np.array([P.prop_loads(w, V, 0.0, 0.0, RHO, prop.pk)[0] for w in oms])
        pos = T[:-1] > 0                          # propeller state (windmilling excluded)
        assert np.all(np.diff(T)[pos] > 0)


# ------------------------------------------------------------------------------- edge cases
def test_stopped_propeller_in_axial_flow_has_finite_drag(prop):
    pk = prop.pk
    R = pk[P.P_R]
    blade_area = pk[P.P_NB] * pk[P.P_CHORD] * R * (1 - pk[P.P_RI])
    q = 0.5 * RHO * 20.0 ** 2
    for sgn in (1.0, -1.0):
        F, M = prop.loads(0.0, (20.0 * sgn, 0.0, 0.0))
        assert np.all(np.isfinite(F)) and np.all(np.isfinite(M))
        assert -F[0] * sgn > 0.2 * q * blade_area          # drag opposes the motion along the axis
        assert abs(F[0]) < 2.0 * q * blade_area * 2.0
        assert abs(F[1]) < 1e-9 and abs(F[2]) < 1e-9
    # moving forward, the air turns the stopped blades the way the propeller spins (windmill start)
    assert prop.loads(0.0, (20.0, 0.0, 0.0))[1][0] > 0


def test_stopped_propeller_in_edgewise_flow_has_finite_drag(prop):
    pk = prop.pk
    R = pk[P.P_R]
    blade_area = pk[P.P_NB] * pk[P.P_CHORD] * R * (1 - pk[P.P_RI])
    q = 0.5 * RHO * 20.0 ** 2
    for vy, vz in ((20.0, 0.0), (0.0, 20.0), (-14.142, 14.142)):
        F, M = prop.loads(0.0, (0.0, vy, vz))
        assert np.all(np.isfinite(F)) and np.all(np.isfinite(M))
        drag = -(F[1] * vy + F[2] * vz) / 20.0               # component opposing the motion
        side = (F[1] * vz - F[2] * vy) / 20.0
        assert drag > 0.02 * q * blade_area
        assert drag < 1.5 * q * blade_area
        assert abs(side) < 1e-6 * drag + 1e-12


def test_parked_closed_form_equals_the_flat_plate_sum(prop):
    """The parked fast path (_parked_loads) is the annulus-by-annulus flat plate, summed, wherever
    _is_parked holds (stopped, or turning slowly enough), and _is_parked implies weight 1."""
    pk = prop.pk
    rng = np.random.default_rng(3)
    n_slow = 0
    for ve, Lam, v, kx in [(0.0, 3.0, 0.1, 0.0), (13.6, -0.4, 0.02, 0.9), (0.0, 0.0, 0.0, 0.0),
                           (0.01, 0.001, 1e-5, 0.0)] + [
            tuple(rng.normal(0.0, 8.0, 4) * (1.0, 1.0, 0.1, 0.1)) for _ in range(20)]:
        ve = abs(ve)
        for OR in (0.0, 1e-12, 1e-10, 3e-9 * math.hypot(ve, Lam)):
            if not P._is_parked(OR, ve, Lam):
                continue
            n_slow += OR > 0.0
            ref = np.zeros(7)
            for k in range(P.N_ANNULI):
                b = P.P_ANN + k * P.ANN_STRIDE
                assert OR == 0.0 or P._annulus_weight(OR, ve, Lam, 0.0, pk, b) == (1.0, 0.0)
                ref += np.array(P._flat_plate(OR, ve, Lam, v, kx, pk, b, True))
            fast = np.array(P._parked_loads(OR, ve, Lam, v * kx, pk))
            np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-14 * (1.0 + np.max(np.abs(ref))))
    assert n_slow > 20
    d = prop.detail(0.0, (-0.4, 13.6, 0.0))
    assert d["w_separated"] == pytest.approx(1.0, abs=1e-15)


def test_annulus_weight_fast_paths_equal_the_direct_blend(prop):
    """The tan-limit shortcuts of _annulus_weight (attached band, full separation) give the weight
    of the direct formula 1 - (1 - w_alpha)(1 - w_mu), w_alpha from the mid-radius angle of attack."""
    pk = prop.pk

    def smooth(x):
        return 0.0 if x <= 0 else 1.0 if x >= 1 else x * x * (3 - 2 * x)

    rng = np.random.default_rng(5)
    n_fast = 0
    for _ in range(3000):
        OR = rng.uniform(0.01, 150.0)
        Lam = rng.normal(0.0, 1.0) * OR * rng.choice([0.05, 0.3, 2.0, 20.0])
        wm = rng.choice([0.0, 0.4, 1.0])
        for k in range(P.N_ANNULI):
            b = P.P_ANN + k * P.ANN_STRIDE
            q = OR * pk[b + P.A_RMID]
            a = pk[b + P.A_THMID] - math.atan2(Lam, q)
            wa = min(1.0, smooth((pk[P.P_ALO] - a) / pk[P.P_DALPHA]) + smooth((a - pk[P.P_AHI]) / pk[P.P_DALPHA]))
            w, _ = P._annulus_weight(OR, 0.0, Lam, wm, pk, b)
            assert w == pytest.approx(1.0 - (1.0 - wa) * (1.0 - wm), abs=1e-12)
            n_fast += Lam <= q * pk[b + P.A_TSLO] or Lam >= q * pk[b + P.A_TSHI]
    assert n_fast > 100                   # the separated shortcut was exercised


def test_weight_estimate_is_the_annulus_weight_within_1e_7(prop):
    """_weight_estimate (the separated-flow weight of the stalled start, no arctangent) gives
    _annulus_weight's weight within 1e-7 and its slope within 1e-5 of its scale, the blends included."""
    pk = prop.pk
    rng = np.random.default_rng(7)
    n_blend = 0
    for _ in range(4000):
        OR = rng.uniform(0.01, 150.0)
        Lam = rng.normal(0.0, 1.0) * OR * rng.choice([0.05, 0.3, 1.0, 20.0])
        for k in range(P.N_ANNULI):
            b = P.P_ANN + k * P.ANN_STRIDE
            w, dw = P._annulus_weight(OR, 0.0, Lam, 0.0, pk, b)
            we, dwe = P._weight_estimate(OR, 0.0, Lam, pk, b)
            assert abs(we - w) <= 1e-7, (OR, Lam, k, w, we)
            q = OR * pk[b + P.A_RMID]
            assert abs(dwe - dw) <= 1e-5 / (pk[P.P_DALPHA] * q), (OR, Lam, k, dw, dwe)
            n_blend += 0.0 < w < 1.0
    assert n_blend > 100                  # the blends were exercised


def _root_by_bisection(OR, vx, ve, pk, v):
    """The inflow equation's root bracketed around ``v`` and bisected to round-off."""
    step = 1e-3 * (abs(v) + abs(vx) + ve + 1e-3 * OR + 1e-6)
    lo, hi = v - step, v + step
    while P._residual(lo, OR, vx, ve, pk)[0] > 0.0:
        lo -= 4.0 * (hi - lo)
    while P._residual(hi, OR, vx, ve, pk)[0] < 0.0:
        hi += 4.0 * (hi - lo)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if P._residual(mid, OR, vx, ve, pk)[0] > 0.0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def test_stalled_start_converges_to_the_root():
    """With annuli out of the attached band at the attached start (the stalled start of
    _solve_inflow) the solve converges to the inflow equation's root within the solver's tolerance,
    over climb, cruise, windmilling and descent; and the tail-sitter's cruise rotors (its APC 14x10E
    at 277-289 rad/s, 12.9 m/s along the axis, 1.2 m/s edgewise) take one full evaluation."""
    for name in ("apc_14x10e", "apc_17x8e"):
        pk = P.Propeller(name).pk
        n_stalled = 0
        for om in (30.0, 120.0, 280.0, 500.0, 900.0):
            OR = om * pk[P.P_R]
            for vx in (-25.0, -8.0, -2.0, 0.0, 3.0, 8.0, 13.0, 20.0, 35.0):
                for ve in (0.0, 0.3, 1.2, 5.0, 12.0):
                    v, it = P._solve_inflow(OR, vx, ve, pk)
                    L = vx + v
                    n_stalled += any(not (OR * pk[b + P.A_RMID] * pk[b + P.A_TLO] <= L
                                          <= OR * pk[b + P.A_RMID] * pk[b + P.A_THI])
                                     for b in P.P_ANN + P.ANN_STRIDE * np.arange(P.N_ANNULI))
                    ref = _root_by_bisection(OR, vx, ve, pk, v)
                    scale = abs(ref) + abs(vx) + ve + 1e-3 * OR + 1e-6
                    assert abs(v - ref) <= 1e-10 * scale, (name, om, vx, ve, v, ref, it)
        assert n_stalled > 50
    pk = P.Propeller("apc_14x10e").pk
    for om in (276.7, 289.3):
        r = P.prop_loads_detail(om, 12.945, 0.0, 1.193, RHO, pk)
        assert r[8] > 0.05 and r[9] == 1, r   # the hub annulus separated, one evaluation


def test_stopped_limit_is_continuous():
    prop = P.Propeller("apc_17x8e")
    for v in ((20.0, 0.0, 0.0), (0.0, 20.0, 0.0), (5.0, 10.0, -3.0)):
        L0 = np.concatenate(prop.loads(0.0, v))
        L1 = np.concatenate(prop.loads(1e-6, v))
        np.testing.assert_allclose(L1, L0, rtol=1e-4, atol=1e-6)
        oms = np.linspace(0.0, 400.0, 801)
        T = np.array([P.prop_loads(w, *v, RHO, prop.pk) for w in oms])
        assert np.max(np.abs(np.diff(T, axis=0))) < 0.1     # N or N m per 0.5 rad/s


def test_windmilling_extracts_power():
    prop = P.Propeller("apc_17x8e")
    F, M = prop.loads(300.0, (30.0, 0.0, 0.0))
    assert F[0] < 0            # drag
    assert M[0] > 0            # the air drives the rotor: aerodynamic torque along +x (spin direction)


def test_edgewise_flow_changes_thrust_and_gives_transverse_moments():
    """Low-pitch 17x8E at a hover speed, hub moving along +y_p in the disk plane.

    * Thrust: the blade meets the air faster on average (<U_T^2> = (Omega R r)^2 + V^2/2) and the
      edgewise mass flow lowers the induced velocity (Glauert), so thrust rises.
    * The rotor spins about +x_p, so the blade at -z_p moves along +y_p, with the flight: that is the
      advancing side, where U_T = Omega R r + V is largest and so is the lift.  More thrust at
      -z_p gives a moment (-z_p) x (T x_p) = -T y_p: My < 0.
    * Inflow skew (k_x): the wake is swept back, so the induced inflow is larger at the rear of the
      disk (-y_p side) and smaller at the front; the front (+y_p) produces more thrust,
      (+y_p) x (T x_p) = -T z_p: Mz < 0 (for a section below stall, where lift falls with inflow).
    * Blade drag on the advancing side and the tilt of the lift give an in-plane H-force against
      the motion: Fy < 0.
    """
    prop = P.Propeller("apc_17x8e")
    om = 450.0
    T0 = prop.loads(om, (0.0, 0.0, 0.0))[0][0]
    prev = T0
    for V in (2.0, 5.0, 10.0, 15.0):
        F, M = prop.loads(om, (0.0, V, 0.0))
        assert F[0] > prev                 # thrust grows with edgewise speed
        prev = F[0]
        assert M[1] < 0 and M[2] < 0 and F[1] < 0
    assert prev > 1.03 * T0
    # without inflow skew the Mz from the inflow distribution disappears (what is left comes from the
    # lift tilt only, which has no psi = 0/180 asymmetry in Model 6)
    pk_uni = P.pack_propeller(__import__("dataclasses").replace(prop.params, nonuniform_inflow=False))
    r = P.prop_loads(om, 0.0, 10.0, 0.0, RHO, pk_uni)
    assert abs(r[5]) < 1e-9 and r[4] < 0 and abs(r[2]) < 1e-9    # no skew: no Mz, no side force


def test_rotational_symmetry_about_the_axis(prop):
    """Loads for edgewise flow along +z_p are those for +y_p turned by +90 deg about x_p."""
    for om, V in ((500.0, 8.0), (0.0, 15.0), (120.0, 20.0)):
        Fa, Ma = prop.loads(om, (2.0, V, 0.0))
        Fb, Mb = prop.loads(om, (2.0, 0.0, V))
        np.testing.assert_allclose([Fb[0], Fb[1], Fb[2]], [Fa[0], -Fa[2], Fa[1]], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose([Mb[0], Mb[1], Mb[2]], [Ma[0], -Ma[2], Ma[1]], rtol=1e-9, atol=1e-12)


def test_coefficients_match_loads_and_definitions():
    prop = P.Propeller("apc_14x12e")
    c = prop.coefficients(3000.0, [0.0, 5.0, 10.0], edgewise_deg=30.0, rho=1.1)
    n = 50.0
    D = prop.diameter_m
    for i, V in enumerate(c.V_mps):
        a = math.radians(30.0)
        F, M = prop.loads(2 * math.pi * n, (V * math.cos(a), V * math.sin(a), 0.0), rho=1.1)
        assert c.CT[i] == pytest.approx(F[0] / (1.1 * n * n * D ** 4))
        assert c.CP[i] == pytest.approx(-M[0] * 2 * math.pi * n / (1.1 * n ** 3 * D ** 5))
        assert c.J[i] == pytest.approx(V / (n * D))
    # density only scales the loads
    a = prop.loads(500.0, (3.0, 1.0, 0.5), rho=1.0)
    b = prop.loads(500.0, (3.0, 1.0, 0.5), rho=0.8)
    np.testing.assert_allclose(b[0], 0.8 * a[0], rtol=1e-12)


def test_hover_numbers_are_plausible():
    """17x8E at 4000 rpm: about 14 N and 0.37 N m (APC PER3: 3.3 lbf = 14.5 N, 3.52 in-lbf)."""
    prop = P.Propeller("apc_17x8e")
    F, M = prop.loads(4000 * math.pi / 30, (0.0, 0.0, 0.0))
    assert 11.0 < F[0] < 17.0
    assert 0.25 < -M[0] < 0.5


# ------------------------------------------------------------------------------- parameter files
GOOD = """
name = "t"
source = "test"
diameter_m = 0.3
blades = 2
hub_radius_ratio = 0.15
nonuniform_inflow = true
chord_m = 0.02
theta0_deg = 30.0
theta_tw_deg = -20.0

[section]
cl_max = 1.1
cl_delta = 0.6
cl_alpha_per_rad = 3.3
cd0 = 0.026
cd_alpha_per_rad2 = 2.8
cd90 = 1.3
alpha_attached_min_deg = -6.0
alpha_attached_max_deg = 25.0
stall_blend_deg = 5.0
"""

TABLE = GOOD.replace("chord_m = 0.02\ntheta0_deg = 30.0\ntheta_tw_deg = -20.0\n", "") + """
[geometry]
r_over_R = [0.15, 0.5, 0.75, 1.0]
c_over_R = [0.1, 0.15, 0.1, 0.04]
beta_deg = [45.0, 28.0, 20.0, 15.0]
"""


def test_good_files_load(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text(GOOD)
    p = P.load_propeller(f)
    chord, th0, thtw = P.derived_geometry(p)
    assert chord == 0.02 and math.degrees(th0) == pytest.approx(30.0)
    f.write_text(TABLE)
    p = P.load_propeller(f)
    chord, th0, thtw = P.derived_geometry(p)
    assert 0.01 < chord < 0.03 and thtw < 0
    for name in ("apc_14x12e", "apc_14x10e", "apc_17x8e", "apc_14x7e"):
        p = P.load_propeller(name)
        assert p.geometry is not None and p.section.cl_max > 0


BAD = [
    ("missing key", GOOD.replace("blades = 2\n", ""), "blades"),
    ("unknown key", GOOD.replace("blades = 2\n", "blades = 2\ncolour = 3\n"), "colour"),
    ("wrong type", GOOD.replace("diameter_m = 0.3", 'diameter_m = "0.3"'), "diameter_m"),
    ("negative size", GOOD.replace("diameter_m = 0.3", "diameter_m = -0.3"), "diameter_m"),
    ("zero chord", GOOD.replace("chord_m = 0.02", "chord_m = 0.0"), "chord_m"),
    ("unknown section key", GOOD.replace("cd0 = 0.026", "cd0 = 0.026\ncdd = 1"), "section.cdd"),
    ("missing section key", GOOD.replace("cd90 = 1.3\n", ""), "section.cd90"),
    ("non-monotonic table", TABLE.replace("[0.15, 0.5, 0.75, 1.0]", "[0.15, 0.75, 0.5, 1.0]"),
     "geometry.r_over_R"),
    ("table length", TABLE.replace("beta_deg = [45.0, 28.0, 20.0, 15.0]", "beta_deg = [45.0, 28.0, 20.0]"),
     "geometry.beta_deg"),
    ("both geometries", TABLE.replace("blades = 2\n", "blades = 2\nchord_m = 0.02\n"), "chord_m"),
    ("no geometry", GOOD.replace("theta0_deg = 30.0\n", ""), "theta0_deg"),
    ("bad band", GOOD.replace("alpha_attached_min_deg = -6.0", "alpha_attached_min_deg = 0.0")
     .replace("alpha_attached_max_deg = 25.0", "alpha_attached_max_deg = 0.0"), "section.alpha_attached_min_deg"),
    ("band out of range", GOOD.replace("alpha_attached_min_deg = -6.0", "alpha_attached_min_deg = 5.0"),
     "section.alpha_attached_min_deg"),
    ("bad toml", GOOD.replace("blades = 2", "blades = = 2"), "<syntax>"),
]


@pytest.mark.parametrize("label,text,key", BAD, ids=[b[0] for b in BAD])
def test_bad_files_give_one_line_errors(tmp_path, label, text, key):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ParamError) as ei:
        P.load_propeller(f)
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith(str(f)) and f": {key}" in msg and "expected" in msg


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "sitl.physics.propeller", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def test_cli_smoke():
    r = _cli("apc_14x12e", "--rpm", "3000", "--speeds", "0:10:2.5")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0] == "V_mps,J,CT,CP,thrust_N,torque_Nm,My_Nm,Mz_Nm"
    rows = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])
    assert rows.shape == (5, 8) and np.all(np.isfinite(rows))
    np.testing.assert_allclose(rows[:, 0], [0, 2.5, 5, 7.5, 10])
    assert 0.07 < rows[0, 2] < 0.11          # static CT of the 14x12E
    r = _cli(str(ROOT / "params" / "propellers" / "apc_17x8e.toml"), "--rpm", "4000", "--speeds", "5:5:1",
             "--edgewise-deg", "90", "--rho", "1.1")
    assert r.returncode == 0, r.stderr
    row = [float(x) for x in r.stdout.strip().splitlines()[1].split(",")]
    assert row[6] < 0                        # advancing-side lift: My < 0


def test_cli_bad_file_one_line_error(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(GOOD.replace("diameter_m = 0.3", "diameter_m = -0.3"))
    r = _cli(str(f), "--rpm", "3000")
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {f}: diameter_m: expected"), r.stderr
    r = _cli("no_such_prop", "--rpm", "3000")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
