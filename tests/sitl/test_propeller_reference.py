"""Model 6 kernel against the fuller blade-element reference (exact angles, element-wise stall).

The bounds asserted here are the ones documented in docs/propeller.md ("Model 6 versus the
reference"): they are properties of the approximations, not tuning targets.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import sitl.physics.propeller as P
from sitl.physics.propeller_reference import reference_loads, section_polar

RHO = 1.225


def _both(prop, om, vh):
    k = np.array(P.prop_loads(om, *vh, RHO, prop.pk))
    F, M, _ = reference_loads(om, vh, prop.pk, rho=RHO)
    return k, np.r_[F, M]


@pytest.fixture(scope="module", params=["apc_14x12e", "apc_17x8e"])
def prop(request):
    return P.Propeller(request.param)


def test_reference_agrees_with_itself_on_symmetry_and_sign():
    prop = P.Propeller("apc_17x8e")
    F, M, v = reference_loads(450.0, (0.0, 0.0, 0.0), prop.pk)
    assert F[0] > 0 and M[0] < 0 and v > 0
    assert abs(F[1]) < 1e-9 and abs(M[1]) < 1e-9
    # section polar: quadratic in the attached band, flat plate far outside, periodic
    a = np.radians([0.0, 10.0, 90.0, 180.0, -180.0])
    cl, cd = section_polar(a, prop.pk)
    assert cl[0] == pytest.approx(prop.pk[P.P_A0])
    assert cl[2] == pytest.approx(0.0, abs=1e-12) and cd[2] == pytest.approx(prop.pk[P.P_CN])
    assert cl[3] == pytest.approx(cl[4]) and cd[3] == pytest.approx(cd[4])


def test_axial_flight_versus_reference(prop):
    """Axial flight, 4000 rpm: Model 6 under-predicts thrust and torque as J grows (phi ~ tan phi,
    U ~ U_T, dD sin phi dropped); within 12 % of static thrust / 16 % of static torque up to
    J = 0.65 and 25 % / 35 % at J = 0.85."""
    n = 4000 / 60
    om = 2 * math.pi * n
    D = prop.diameter_m
    k0, r0 = _both(prop, om, (0.0, 0.0, 0.0))
    T0, Q0 = r0[0], -r0[3]
    assert abs(k0[0] - T0) < 0.04 * T0 and abs(k0[3] - r0[3]) < 0.03 * Q0
    print(f"\n{prop.params.name} axial, 4000 rpm: J, thrust error / T_static, torque error / Q_static")
    for J in (0.1, 0.2, 0.3, 0.4, 0.5, 0.65, 0.85):
        k, r = _both(prop, om, (J * n * D, 0.0, 0.0))
        dT = (k[0] - r[0]) / T0
        dQ = (-k[3] + r[3]) / Q0
        print(f"  J {J:4.2f}  T {k[0]:7.3f} ref {r[0]:7.3f} ({100 * dT:6.1f}%)  Q {-k[3]:.4f} ref {-r[3]:.4f} "
              f"({100 * dQ:6.1f}%)")
        lim = (0.12, 0.16) if J <= 0.65 else (0.25, 0.35)
        assert abs(dT) <= lim[0] and abs(dQ) <= lim[1]


def test_edgewise_flight_versus_reference(prop):
    """Oblique and edgewise flow at 4000 rpm, V <= 20 m/s.  Thrust within 6 % of static (angles
    >= 60 deg) / 18 % (30 deg), torque within 12 % / 35 %; the rolling moment My within 12 %;
    the skew moment Mz and the H-force with the same sign (the H-force of Model 6 is too large
    at high inflow, up to 2.5x at 30 deg and 20 m/s for the 14x12E)."""
    n = 4000 / 60
    om = 2 * math.pi * n
    k0, r0 = _both(prop, om, (0.0, 0.0, 0.0))
    T0, Q0 = r0[0], -r0[3]
    print(f"\n{prop.params.name} edgewise, 4000 rpm")
    for ang in (30, 60, 90):
        a = math.radians(ang)
        for V in (5.0, 10.0, 15.0, 20.0):
            k, r = _both(prop, om, (V * math.cos(a), V * math.sin(a), 0.0))
            dT = (k[0] - r[0]) / T0
            dQ = (-k[3] + r[3]) / Q0
            print(f"  {ang:2d} deg {V:4.1f} m/s: dT {100 * dT:6.1f}%  dQ {100 * dQ:6.1f}%  Fy {k[1]:7.3f} ref {r[1]:7.3f}"
                  f"  My {k[4]:7.4f} ref {r[4]:7.4f}  Mz {k[5]:7.4f} ref {r[5]:7.4f}")
            lim = (0.06, 0.12) if ang >= 60 else (0.18, 0.35)
            assert abs(dT) <= lim[0] and abs(dQ) <= lim[1]
            assert k[4] < 0 and r[4] < 0 and abs(k[4] - r[4]) <= 0.12 * abs(r[4])
            assert k[1] < 0 and r[1] < 0 and abs(k[1]) <= 2.6 * abs(r[1])
            if abs(r[5]) > 0.05 * abs(r[4]):
                assert np.sign(k[5]) == np.sign(r[5])


def test_stopped_and_slow_propeller_versus_reference():
    """The separated-flow (flat plate) side of the blend: axial flow within 5 %.  Edgewise flow:
    up to mu = 1 Model 6 (principal-value reverse flow) follows the reference within 20 % on drag
    and rolling moment; for a stopped or nearly stopped rotor (mu > 2, flat plate) the drag is
    within a factor 2.5 and the rolling moment has the right sign but is 2-3x too small (the
    kernel's flat plate misses the attached lift of the advancing blade, which the reference keeps
    element by element)."""
    prop = P.Propeller("apc_17x8e")
    print("\n17x8E at 20 m/s, slow or stopped")
    for om in (0.0, 30.0, 100.0, 200.0):
        k, r = _both(prop, om, (20.0, 0.0, 0.0))
        print(f"  axial    omega {om:5.1f}: T {k[0]:7.3f} ref {r[0]:7.3f}  Q {-k[3]:7.4f} ref {-r[3]:7.4f}")
        assert k[0] < 0 and abs(k[0] - r[0]) <= 0.05 * abs(r[0])
        assert abs(k[3] - r[3]) <= 0.1 * abs(r[3]) + 1e-3
        k, r = _both(prop, om, (0.0, 20.0, 0.0))
        print(f"  edgewise omega {om:5.1f}: Fy {k[1]:7.3f} ref {r[1]:7.3f}  T {k[0]:7.3f} ref {r[0]:7.3f}  "
              f"My {k[4]:7.4f} ref {r[4]:7.4f}")
        assert k[1] < 0 and r[1] < 0 and 0.4 <= k[1] / r[1] <= 2.5
        assert k[4] < 0 and r[4] < 0
    for om in (100.0, 150.0):                     # mu = 0.93, 0.62
        k, r = _both(prop, om, (0.0, 20.0, 0.0))
        assert abs(k[1] - r[1]) <= 0.2 * abs(r[1]) and abs(k[4] - r[4]) <= 0.2 * abs(r[4])
        assert abs(k[0] - r[0]) <= 0.1 * abs(r[0])
    # well above the blend (mu < 0.5) the two agree closely again
    k, r = _both(prop, 300.0, (0.0, 20.0, 0.0))
    assert abs(k[0] - r[0]) < 0.02 * r[0] and abs(k[1] - r[1]) < 0.05 * abs(r[1])


def test_descent_and_windmill_versus_reference():
    """Axial descent (vortex ring, turbulent wake, windmill brake) and windmilling: both models
    share the inflow model, so this checks the element-wise stall against the annulus blend."""
    prop = P.Propeller("apc_17x8e")
    T0 = _both(prop, 400.0, (0.0, 0.0, 0.0))[1][0]
    print("\n17x8E at 400 rad/s, axial descent / climb")
    for vx in (-2.0, -6.0, -10.0, -14.0, -20.0, -30.0, 10.0, 20.0, 30.0):
        k, r = _both(prop, 400.0, (vx, 0.0, 0.0))
        print(f"  vx {vx:6.1f}: T {k[0]:7.3f} ref {r[0]:7.3f} ({100 * (k[0] - r[0]) / T0:6.1f}% T_hover)")
        assert abs(k[0] - r[0]) <= 0.12 * T0
