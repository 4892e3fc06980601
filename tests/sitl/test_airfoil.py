"""Airfoil tables: validation, periodic PCHIP interpolation, packing."""
import math

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

from sitl.physics.airfoil import (AIRFOIL_DIR, airfoil_coeffs, airfoil_coeffs_k, graft_cm, load_airfoil,
                          pack_airfoils, pchip_periodic_coef)
from sitl.physics.params import ParamError

NAMES = sorted(p.name for p in AIRFOIL_DIR.glob("*.csv"))
REQUIRED = ["naca0012_re360k_sheldahl.csv", "naca0015_re360k_sheldahl.csv",
            "naca0018_re360k_sheldahl.csv", "naca0021_re360k_sheldahl.csv",
            "naca0012_re2000k_sheldahl.csv"]


@pytest.fixture(scope="module")
def tables():
    return {n: load_airfoil(n) for n in NAMES}


def test_required_tables_shipped_and_documented(tables):
    prov = (AIRFOIL_DIR / "PROVENANCE.md").read_text()
    for n in REQUIRED:
        assert n in tables
    for n in NAMES:
        assert n in prov or n.split("_re")[0] in prov


def test_cm_blank_reads_as_zero(tables):
    t = tables["naca0015_re360k_sheldahl.csv"]
    assert not t.has_cm and np.all(t.cm == 0.0)
    assert tables["naca0021_re360k_sheldahl.csv"].has_cm


def test_plus_minus_180_identical(tables):
    for t in tables.values():
        lo = airfoil_coeffs(-math.pi, t.knots_rad, t.nknots, t.coef)
        hi = airfoil_coeffs(math.pi, t.knots_rad, t.nknots, t.coef)
        assert lo == hi
        assert np.allclose(airfoil_coeffs(3 * math.pi, t.knots_rad, t.nknots, t.coef), lo, atol=1e-12)
        # just either side of the seam agrees to first order
        e = 1e-9
        a = np.array(airfoil_coeffs(math.pi - e, t.knots_rad, t.nknots, t.coef))
        b = np.array(airfoil_coeffs(-math.pi + e, t.knots_rad, t.nknots, t.coef))
        assert np.allclose(a, b, atol=1e-6)


def test_wraps_any_angle(tables):
    t = tables["naca0012_re360k_sheldahl.csv"]
    for a in np.linspace(-3, 3, 13):
        base = np.array(airfoil_coeffs(a, t.knots_rad, t.nknots, t.coef))
        for n in (-3, -1, 1, 4):
            assert np.allclose(airfoil_coeffs(a + 2 * math.pi * n, t.knots_rad, t.nknots, t.coef),
                               base, atol=1e-11)


def test_reproduces_table_points(tables):
    for t in tables.values():
        cl, cd, cm = t(np.deg2rad(t.alpha_deg))
        assert np.max(np.abs(cl - t.cl)) <= 1e-12
        assert np.max(np.abs(cd - t.cd)) <= 1e-12
        assert np.max(np.abs(cm - t.cm)) <= 1e-12


def _deriv(coef, i, t):
    c = coef[i]
    return c[:, 1] + 2 * c[:, 2] * t + 3 * c[:, 3] * t * t


def test_c1_at_knots_analytic(tables):
    for t in tables.values():
        h = np.diff(t.knots_rad)
        n = t.nknots
        for i in range(n - 1):
            left = _deriv(t.coef, i - 1 if i > 0 else n - 2, h[i - 1 if i > 0 else n - 2])
            right = _deriv(t.coef, i, 0.0)
            assert np.allclose(left, right, rtol=1e-9, atol=1e-9), (t.name, i)
            # and the value is continuous
            c = t.coef[i - 1 if i > 0 else n - 2]
            hh = h[i - 1 if i > 0 else n - 2]
            val = c[:, 0] + hh * (c[:, 1] + hh * (c[:, 2] + hh * c[:, 3]))
            assert np.allclose(val, t.coef[i][:, 0], atol=1e-12)


def test_c1_one_sided_finite_differences(tables):
    t = tables["naca0012_re360k_sheldahl.csv"]
    e = 1e-7
    for a in np.deg2rad(t.alpha_deg):
        f0 = np.array(t(a)).ravel()
        fp = np.array(t(a + e)).ravel()
        fm = np.array(t(a - e)).ravel()
        right = (fp - f0) / e
        left = (f0 - fm) / e
        # a slope jump of a kinked linear interpolant would be O(1..10) per rad here
        assert np.allclose(left, right, atol=2e-3), math.degrees(a)


def test_no_overshoot_between_table_points(tables):
    s = np.linspace(0.0, 1.0, 41)
    for t in tables.values():
        for i in range(t.nknots - 1):
            xs = t.knots_rad[i] + s * (t.knots_rad[i + 1] - t.knots_rad[i])
            vals = t(xs)
            for col, v in zip((t.cl, t.cd, t.cm), vals):
                lo, hi = min(col[i], col[i + 1]), max(col[i], col[i + 1])
                assert v.min() >= lo - 1e-12 and v.max() <= hi + 1e-12, (t.name, t.alpha_deg[i])


def test_stall_region_bounded(tables):
    # NACA 0012 at Re 3.6e5 stalls abruptly between 10 and 13 deg
    t = tables["naca0012_re360k_sheldahl.csv"]
    a = np.deg2rad(np.linspace(9, 16, 701))
    cl, cd, _ = t(a)
    assert cl.max() <= 0.9811 + 1e-12     # table max at 10 deg
    assert cl.min() >= 0.2759 - 1e-12     # table min at 13 deg
    assert np.all(cd > 0)


def test_matches_scipy_pchip_on_tiled_table(tables):
    """Independent check: periodic slopes equal scipy's PCHIP on three copies of the table."""
    for name in REQUIRED:
        t = tables[name]
        a = t.knots_rad
        x = np.concatenate([a[:-1] - 2 * np.pi, a[:-1], a[:-1] + 2 * np.pi, [a[-1] + 2 * np.pi]])
        s = np.linspace(-np.pi, np.pi, 1201)
        mine = t(s)
        for col, v in zip((t.cl, t.cd, t.cm), mine):
            y = np.concatenate([col[:-1]] * 3 + [col[-1:]])
            assert np.allclose(v, PchipInterpolator(x, y)(s), atol=1e-12)


def test_packed_matches_single(tables):
    ts = [tables[n] for n in REQUIRED]
    knots, nknots, coef = pack_airfoils(ts)
    assert knots.shape == (len(ts), max(t.nknots for t in ts))
    assert nknots.dtype == np.int64 and coef.shape == knots.shape + (3, 4)
    for k, t in enumerate(ts):
        for a in np.linspace(-7, 7, 57):
            assert airfoil_coeffs_k(k, a, knots, nknots, coef) == airfoil_coeffs(
                a, t.knots_rad, t.nknots, t.coef)


def test_symmetric_sections_odd_even(tables):
    t = tables["naca0015_re360k_sheldahl.csv"]
    a = np.linspace(0, np.pi, 97)
    clp, cdp, _ = t(a)
    clm, cdm, _ = t(-a)
    assert np.allclose(clp, -clm, atol=1e-12) and np.allclose(cdp, cdm, atol=1e-12)


def test_graft_cm_passes_through_donor(tables):
    donor = tables["naca0021_re360k_sheldahl.csv"]
    g = graft_cm(tables["naca0015_re360k_sheldahl.csv"], donor)
    assert g.has_cm
    _, _, cm = g(np.deg2rad(donor.alpha_deg))
    assert np.allclose(cm, donor.cm, atol=1e-12)
    assert np.array_equal(g.cl, tables["naca0015_re360k_sheldahl.csv"].cl)


def test_pchip_flat_and_monotone_pieces():
    x = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    y = np.array([[0.0, 1.0, 1.0, 5.0, 0.0]])
    c = pchip_periodic_coef(x, y)
    assert np.allclose(c[1, 0], [1.0, 0.0, 0.0, 0.0])   # flat interval stays flat


# ------------------------------------------------------------ malformed files
GOOD = ["alpha_deg,cl,cd,cm", "-180,0.0,0.02,", "-90,0.1,1.8,", "0,0.0,0.01,", "90,-0.1,1.8,",
        "180,0.0,0.02,"]


def _write(tmp_path, lines, name="foil.csv"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def test_good_minimal_file(tmp_path):
    t = load_airfoil(_write(tmp_path, GOOD))
    assert t.nknots == 5 and t.name == "foil" and not t.has_cm


@pytest.mark.parametrize("edit, key", [
    (lambda L: L[:2] + [L[3], L[2]] + L[4:], "line 4 column alpha_deg"),       # non-monotonic
    (lambda L: L[:3] + [L[2]] + L[3:], "line 4 column alpha_deg"),             # repeated angle
    (lambda L: [L[0], "-175,0.0,0.02,"] + L[2:], "line 2 column alpha_deg"),   # not -180
    (lambda L: L[:-1] + ["179,0.0,0.02,"], "line 6 column alpha_deg"),         # not 180
    (lambda L: L[:-1] + ["180,0.1,0.02,"], "line 6 column cl"),                # periodic cl
    (lambda L: L[:-1] + ["180,0.0,0.03,"], "line 6 column cd"),                # periodic cd
    (lambda L: L[:3] + ["0,0.0,abc,"] + L[4:], "line 4 column cd"),            # not a number
    (lambda L: L[:3] + ["0,nan,0.01,"] + L[4:], "line 4 column cl"),           # not finite
    (lambda L: L[:3] + ["0,0.0,-0.01,"] + L[4:], "line 4 column cd"),          # negative cd
    (lambda L: ["alpha,cl,cd,cm"] + L[1:], "line 1 (header)"),                 # header
    (lambda L: L[:3] + ["0,0.0,0.01"] + L[4:], "line 4"),                      # 3 fields
    (lambda L: L[:3] + ["0,0.0,0.01,0.0"] + L[4:], "line 4 column cm"),        # mixed cm
    (lambda L: L[:3], "<rows>"),                                               # too short
])
def test_malformed_tables_rejected(tmp_path, edit, key):
    p = _write(tmp_path, edit(list(GOOD)))
    with pytest.raises(ParamError) as exc:
        load_airfoil(p)
    msg = str(exc.value)
    assert "\n" not in msg
    assert str(p) in msg and key in msg and "expected" in msg


def test_missing_file_rejected():
    with pytest.raises(ParamError, match="no_such_foil"):
        load_airfoil("no_such_foil.csv")
