"""Wing strips (eq. 9-13) and body drag."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from sitl.physics.airfoil import load_airfoil, pack_airfoils
from sitl.physics.params import ParamError, build
from sitl.physics.wing import (COL_DALPHA_DDELTA, NCOL_STRIP, BodyDragParams, StripParams, body_drag,
                       flap_effectiveness, load_strip_airfoils, pack_body_drag, pack_strips,
                       strip_loads, strips_from_toml, strips_total)

FOIL = "naca0015_re360k_sheldahl.csv"
RHO = 1.225
V = 12.0
BASE = dict(name="s", position_m=[0.0, 0.0, 0.0], area_m2=0.2, chord_m=0.25,
            incidence_deg=0.0, inclination_deg=0.0, airfoil=FOIL)


def strip(**kw):
    d = dict(BASE)
    d.update(kw)
    return build(StripParams, d, "test.toml", "strip")


def setup(*strips):
    tables, index = load_strip_airfoils(strips)
    knots, nknots, coef = pack_airfoils(tables)
    return pack_strips(strips, index), (knots, nknots, coef), tables


def loads(rows, packed, j=0, v=(V, 0.0, 0.0), w=(0.0, 0.0, 0.0), delta=0.0, rho=RHO):
    return np.array(strip_loads(v[0], v[1], v[2], w[0], w[1], w[2], rho, rows[j], delta, *packed))


@pytest.fixture(scope="module")
def table():
    return load_airfoil(FOIL)


def test_row_layout():
    rows, _, _ = setup(strip())
    assert rows.shape == (1, NCOL_STRIP)


def test_known_alpha_reproduces_table(table):
    rows, packed, _ = setup(strip())
    a = math.radians(10.0)
    out = loads(rows, packed, v=(V * math.cos(a), 0.0, V * math.sin(a)))
    cl, cd, cm = table(a)
    qa = 0.5 * RHO * V**2 * 0.2
    # lift perpendicular to the flow, drag along -flow (flow angle 10 deg in the x-z plane)
    fx = qa * (cl * math.sin(a) - cd * math.cos(a))
    fz = qa * (-cl * math.cos(a) - cd * math.sin(a))
    assert np.allclose(out[:3], [fx, 0.0, fz], rtol=1e-12, atol=1e-12)
    assert out[2] < 0                         # upward lift
    vhat = np.array([math.cos(a), 0.0, math.sin(a)])
    assert np.isclose(out[:3] @ vhat, -qa * cd)   # drag opposes the motion through the air
    assert math.isclose(out[6], a, rel_tol=1e-12) and math.isclose(out[7], V, rel_tol=1e-12)
    assert np.allclose(out[3:6], 0.0, atol=1e-12)  # at the CG, cm = 0 for this table


def test_roll_rate_raises_alpha_of_right_strip():
    rows, packed, _ = setup(strip(position_m=[0.0, 1.0, 0.0]), strip(position_m=[0.0, -1.0, 0.0]))
    p = 2.0
    right = loads(rows, packed, 0, w=(p, 0.0, 0.0))
    left = loads(rows, packed, 1, w=(p, 0.0, 0.0))
    assert math.isclose(right[6], math.atan(p * 1.0 / V), rel_tol=1e-12)
    assert math.isclose(left[6], -math.atan(p * 1.0 / V), rel_tol=1e-12)
    # roll damping: the pair opposes the roll rate
    assert right[3] + left[3] < 0


def test_pitch_rate_at_tail():
    rows, packed, _ = setup(strip(position_m=[-1.0, 0.0, 0.0]))
    out = loads(rows, packed, w=(0.0, 1.5, 0.0))
    assert math.isclose(out[6], math.atan(1.5 / V), rel_tol=1e-12)   # tail goes down when nose pitches up
    assert out[4] < 0                                                  # pitch damping


def test_incidence_adds_to_alpha(table):
    rows, packed, _ = setup(strip(incidence_deg=5.0))
    out = loads(rows, packed)
    a = math.radians(5.0)
    assert math.isclose(out[6], a, rel_tol=1e-12)
    cl, cd, _ = table(a)
    qa = 0.5 * RHO * V**2 * 0.2
    # flow is along body x, so lift is along -z and drag along -x
    assert np.allclose(out[:3], [-qa * cd, 0.0, -qa * cl], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("zeta", [90.0, -90.0])
def test_fin_opposes_sideslip(zeta):
    rows, packed, _ = setup(strip(inclination_deg=zeta, position_m=[-0.8, 0.0, -0.2]))
    beta = math.radians(6.0)
    out = loads(rows, packed, v=(V * math.cos(beta), V * math.sin(beta), 0.0))
    assert out[1] < 0                  # side force against the sideslip
    assert abs(out[2]) < 1e-12         # no vertical force from a vertical fin
    assert out[5] > 0                  # weathercock: yaws the nose into the wind (r > 0)
    assert math.isclose(abs(out[6]), beta, rel_tol=1e-12)


def test_fin_sign_of_zeta_does_not_change_force():
    rows, packed, _ = setup(strip(inclination_deg=90.0), strip(inclination_deg=-90.0))
    v = (V, 2.0, 0.5)
    assert np.allclose(loads(rows, packed, 0, v=v)[:6], loads(rows, packed, 1, v=v)[:6], atol=1e-12)


def test_dihedral_effect_rolls_away_from_sideslip():
    g = 8.0
    rows, packed, _ = setup(strip(position_m=[0.0, 0.6, 0.0], inclination_deg=g),
                            strip(position_m=[0.0, -0.6, 0.0], inclination_deg=-g))
    v = (V, 1.5, 0.6)   # sideslip to the right, small alpha
    r, l = loads(rows, packed, 0, v=v), loads(rows, packed, 1, v=v)
    assert r[6] > l[6]                 # right wing sees more alpha
    assert r[3] + l[3] < 0             # roll to the left: C_l_beta < 0


def test_section_moment_uses_chord():
    s = strip(cm_airfoil="naca0021_re360k_sheldahl.csv", position_m=[0.1, 0.0, -0.05])
    rows, packed, tables = setup(s)
    a = math.radians(60.0)
    out = loads(rows, packed, v=(V * math.cos(a), 0.0, V * math.sin(a)))
    _, _, cm = tables[0](a)
    assert cm < -0.3
    qa = 0.5 * RHO * V**2 * 0.2
    x, z = 0.1, -0.05
    fx, fz = out[0], out[2]
    assert math.isclose(out[4], z * fx - x * fz + qa * 0.25 * cm, rel_tol=1e-12)
    assert abs(out[3]) < 1e-12 and abs(out[5]) < 1e-12


def test_moment_is_r_cross_f_plus_span_moment():
    s = strip(position_m=[0.3, -0.7, 0.1], incidence_deg=3.0, inclination_deg=-20.0,
              cm_airfoil="naca0021_re360k_sheldahl.csv")
    rows, packed, tables = setup(s)
    v, w = (V, 1.0, 2.0), (0.3, -0.2, 0.4)
    out = loads(rows, packed, v=v, w=w)
    r = np.array(s.position_m)
    vef = np.array(v) + np.cross(w, r)
    cl, cd, cm = tables[0](out[6])
    span = rows[0, 9:12]
    qa = 0.5 * RHO * out[7] ** 2 * 0.2
    assert np.allclose(out[3:6], np.cross(r, out[:3]) + qa * 0.25 * cm * span, atol=1e-12)
    # force: drag along the in-plane flow, lift perpendicular; spanwise flow ignored
    xs, ns = rows[0, 3:6], rows[0, 6:9]
    vin = (vef @ xs) * xs + (vef @ ns) * ns
    assert math.isclose(np.linalg.norm(vin), out[7], rel_tol=1e-12)
    assert math.isclose(out[:3] @ vin / out[7], -qa * cd, rel_tol=1e-10)
    assert abs(out[:3] @ span) < 1e-12
    assert math.isclose(np.linalg.norm(out[:3]), qa * math.hypot(cl, cd), rel_tol=1e-12)


def test_flap_effectiveness_formula():
    # independent: thin-airfoil zero-lift angle of a flat plate with a flap deflected by 1 rad
    for e in (0.1, 0.25, 0.4, 0.7):
        th_h = math.acos(2 * e - 1)
        # dz/dx = -1 aft of the hinge (theta > theta_h); alpha_L0 = -(1/pi) int dz/dx (cos th - 1) dth
        a_l0 = -quad(lambda th: -1.0 * (math.cos(th) - 1.0), th_h, math.pi)[0] / math.pi
        assert math.isclose(flap_effectiveness(e), -a_l0, rel_tol=1e-12)
    assert flap_effectiveness(1.0) == 1.0 and flap_effectiveness(0.0) == 0.0
    assert math.isclose(flap_effectiveness(0.25), 0.6090, abs_tol=1e-4)


def test_control_surface_shifts_lift_by_tau_delta(table):
    s = strip(surface="elevator", flap_chord_ratio=0.3)
    rows, packed, _ = setup(s)
    tau = flap_effectiveness(0.3)
    assert math.isclose(rows[0, COL_DALPHA_DDELTA], tau)
    a = math.radians(2.0)
    v = (V * math.cos(a), 0.0, V * math.sin(a))
    base = loads(rows, packed, v=v)
    d = math.radians(5.0)
    up = loads(rows, packed, v=v, delta=d)
    assert up[2] < base[2]             # trailing edge down: more (upward) lift
    assert math.isclose(up[6], a, rel_tol=1e-12)   # reported alpha is the geometric one
    qa = 0.5 * RHO * V**2 * 0.2
    lift_dir = np.array([math.sin(a), 0.0, -math.cos(a)])   # force directions follow the flow
    cl, cd, _ = table(a + tau * d)
    assert math.isclose(up[:3] @ lift_dir, qa * cl, rel_tol=1e-12)
    assert math.isclose(up[:3] @ np.array([-math.cos(a), 0.0, -math.sin(a)]), qa * cd, rel_tol=1e-12)


def test_surface_gain_and_no_surface():
    rows, packed, _ = setup(strip(surface="ail", flap_chord_ratio=0.25, surface_gain=-1.0,
                                  flap_efficiency=0.8), strip())
    assert math.isclose(rows[0, COL_DALPHA_DDELTA], -0.8 * flap_effectiveness(0.25))
    assert rows[1, COL_DALPHA_DDELTA] == 0.0
    assert np.array_equal(loads(rows, packed, 1, delta=0.3), loads(rows, packed, 1))


def test_zero_airspeed_gives_zero_loads():
    rows, packed, _ = setup(strip(position_m=[0.0, 0.0, 0.0]), strip(inclination_deg=90.0))
    for v in [(0.0, 0.0, 0.0), (0.0, 3.0, 0.0)]:   # still air; purely spanwise flow
        out = loads(rows, packed, 0, v=v)
        assert np.all(out[:6] == 0.0) and np.all(np.isfinite(out))
    out = loads(rows, packed, 1, v=(0.0, 0.0, 2.0))  # along a fin's span
    assert np.all(out[:6] == 0.0) and np.all(np.isfinite(out))
    tiny = loads(rows, packed, 0, v=(1e-5, 0.0, 1e-5))
    assert np.all(np.isfinite(tiny)) and np.all(np.abs(tiny[:6]) < 1e-9)


def test_large_angles_finite_and_continuous():
    rows, packed, _ = setup(strip(position_m=[0.1, 0.3, 0.0]))
    prev = None
    for a in np.linspace(-math.pi, math.pi, 721):
        out = loads(rows, packed, v=(V * math.cos(a), 0.0, V * math.sin(a)))
        assert np.all(np.isfinite(out))
        if prev is not None:
            assert np.all(np.abs(out[:6] - prev[:6]) < 3.0)
        prev = out


def test_strips_total_sums_strips():
    ss = (strip(position_m=[0.0, 0.5, 0.0], surface="a", flap_chord_ratio=0.2),
          strip(position_m=[0.0, -0.5, 0.0], inclination_deg=-5.0),
          strip(position_m=[-0.9, 0.0, -0.2], inclination_deg=90.0, surface="r", flap_chord_ratio=0.4))
    rows, packed, _ = setup(*ss)
    deltas = np.array([0.1, 0.0, -0.2])
    v, w = (V, 1.0, 1.5), (0.2, 0.1, -0.3)
    tot = strips_total(*v, *w, RHO, rows, deltas, *packed)
    ref = sum(loads(rows, packed, j, v=v, w=w, delta=deltas[j])[:6] for j in range(3))
    assert np.allclose(tot, ref, atol=1e-12)


def test_body_drag():
    b = build(BodyDragParams, {"cd_area_m2": [0.01, 0.05, 0.08], "centre_m": [0.05, 0.0, 0.02]},
              "test.toml", "body")
    row = pack_body_drag(b)
    v, w = np.array([10.0, -2.0, 3.0]), np.array([0.5, -0.4, 0.2])
    out = np.array(body_drag(*v, *w, RHO, row))
    c = np.array(b.centre_m)
    vl = v + np.cross(w, c)
    f = -0.5 * RHO * np.linalg.norm(vl) * vl * np.array(b.cd_area_m2)
    assert np.allclose(out[:3], f, atol=1e-12)
    assert np.allclose(out[3:], np.cross(c, f), atol=1e-12)
    assert out[:3] @ vl < 0
    assert np.all(np.array(body_drag(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, RHO, row)) == 0.0)


# ------------------------------------------------------------ bad parameter blocks
@pytest.mark.parametrize("change, key", [
    ({"area_m2": -0.1}, "strip.area_m2"),
    ({"chord_m": 0.0}, "strip.chord_m"),
    ({"position_m": [0.0, 1.0]}, "strip.position_m"),
    ({"incidence_deg": "5"}, "strip.incidence_deg"),
    ({"inclination_deg": 270.0}, "strip.inclination_deg"),
    ({"airfoil": "naca9999.csv"}, "strip.airfoil"),
    ({"cm_airfoil": "nope.csv"}, "strip.cm_airfoil"),
    ({"surface": "elevator"}, "strip.flap_chord_ratio"),                     # no flap ratio
    ({"surface": "elevator", "flap_chord_ratio": 1.5}, "strip.flap_chord_ratio"),
    ({"flap_chord_ratio": 0.3}, "strip.flap_chord_ratio"),                   # ratio without surface
    ({"surface": "e", "flap_chord_ratio": 0.3, "surface_gain": 0.0}, "strip.surface_gain"),
    ({"surface": "e", "flap_chord_ratio": 0.3, "flap_efficiency": 0.0}, "strip.flap_efficiency"),
    ({"span_m": 1.0}, "strip.span_m"),                                       # unknown key
    ({"name": ""}, "strip.name"),
])
def test_bad_strip_blocks(change, key):
    d = dict(BASE)
    d.update(change)
    with pytest.raises(ParamError) as exc:
        build(StripParams, d, "test.toml", "strip")
    msg = str(exc.value)
    assert msg.startswith("test.toml: " + key) and "\n" not in msg


def test_missing_strip_key():
    d = dict(BASE)
    del d["inclination_deg"]
    with pytest.raises(ParamError, match=r"test.toml: strip.inclination_deg: expected this key"):
        build(StripParams, d, "test.toml", "strip")


def test_strips_from_toml_indexes_errors():
    bad = dict(BASE, area_m2=-1.0)
    with pytest.raises(ParamError, match=r"v.toml: wing.strip\[1\].area_m2"):
        strips_from_toml([dict(BASE), bad], "v.toml", "wing.strip")
    assert len(strips_from_toml([dict(BASE), dict(BASE)], "v.toml")) == 2


def test_bad_body_drag_block():
    with pytest.raises(ParamError, match=r"t.toml: body.cd_area_m2"):
        build(BodyDragParams, {"cd_area_m2": [0.1, -0.1, 0.1], "centre_m": [0, 0, 0]}, "t.toml", "body")
