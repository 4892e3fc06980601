"""Wind: steady, 1-cos gust, Dryden turbulence (statistics and spectrum), parameters."""
import math

import numpy as np
import pytest
from scipy.signal import welch

from sitl.physics.params import ParamError
from sitl.physics.wind import (W_ROW_SIZE, Wind, WindParams, dryden_psd_hz, dryden_scales, dryden_series,
                       wind_ned)


def test_calm_is_zero():
    assert tuple(Wind.calm().at(3.0)) == (0.0, 0.0, 0.0)
    w = Wind.from_params(WindParams(), 10.0)
    for t in (0.0, 1.3, 9.99, 50.0):
        assert tuple(w.at(t)) == (0.0, 0.0, 0.0)
    row, t0, dt, table = w.packed()
    assert row.shape == (W_ROW_SIZE,) and table.shape == (2, 3)


def test_steady_wind_constant():
    w = Wind.from_params(WindParams(steady_ned_mps=(3.0, -4.0, 0.5)), 10.0)
    for t in np.linspace(0.0, 100.0, 37):
        np.testing.assert_array_equal(w.at(t, (10.0, -3.0, -50.0)), [3.0, -4.0, 0.5])


def test_full_gust_peak_and_duration():
    amp = (0.0, 5.0, -2.0)
    p = WindParams(steady_ned_mps=(1.0, 0.0, 0.0), gust_start_s=2.0, gust_duration_s=3.0,
                   gust_amplitude_ned_mps=amp)
    w = Wind.from_params(p, 10.0)
    base = np.array([1.0, 0.0, 0.0])
    np.testing.assert_array_equal(w.at(1.999), base)
    np.testing.assert_array_equal(w.at(2.0), base)
    np.testing.assert_allclose(w.at(3.5), base + amp, atol=1e-15)  # peak at start + T/2
    np.testing.assert_allclose(w.at(2.75), base + 0.5 * np.array(amp), atol=1e-14)
    np.testing.assert_array_equal(w.at(5.0), base)
    np.testing.assert_array_equal(w.at(7.0), base)
    ts = np.linspace(2.0, 5.0, 3001)
    e = np.array([w.at(t)[1] for t in ts])
    assert e.max() == pytest.approx(5.0, abs=1e-6) and ts[e.argmax()] == pytest.approx(3.5, abs=1e-3)
    np.testing.assert_allclose(e, e[::-1], atol=1e-12)  # symmetric
    assert np.all(np.diff(e[:1500]) >= 0)  # monotone rise


def test_ramp_gust_holds_amplitude():
    p = WindParams(gust_start_s=1.0, gust_duration_s=2.0, gust_amplitude_ned_mps=(4.0, 0.0, 0.0),
                   gust_shape="ramp")
    w = Wind.from_params(p, 10.0)
    assert w.at(1.0)[0] == 0.0
    assert w.at(2.0)[0] == pytest.approx(2.0)
    assert w.at(3.0)[0] == pytest.approx(4.0)
    assert w.at(30.0)[0] == 4.0


def test_same_seed_same_series_different_seed_different():
    p = WindParams(turbulence="moderate", seed=7)
    a = Wind.from_params(p, 60.0).table
    b = Wind.from_params(p, 60.0).table
    c = Wind.from_params(WindParams(turbulence="moderate", seed=8), 60.0).table
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 0.1
    # extending keeps the common part
    long = Wind.from_params(p, 120.0)
    np.testing.assert_array_equal(long.table[: a.shape[0]], a)
    np.testing.assert_array_equal(Wind.from_params(p, 60.0).extended(120.0).table, long.table)


def test_interpolation_and_wrap():
    w = Wind.from_params(WindParams(sigma_mps=1.0, seed=3), 5.0)
    row, t0, dt, tab = w.packed()
    for k in (0, 1, 17, 250, tab.shape[0] - 1):
        np.testing.assert_allclose(w.at(k * dt), tab[k], atol=1e-12)
    np.testing.assert_allclose(w.at(17.5 * dt), 0.5 * (tab[17] + tab[18]), atol=1e-12)
    period = w.duration_s
    np.testing.assert_allclose(w.at(period + 17.25 * dt), w.at(17.25 * dt), atol=1e-12)
    np.testing.assert_allclose(w.at(-period + 3.0 * dt), tab[3], atol=1e-12)


def test_turbulence_aligned_with_steady_wind():
    calm = Wind.from_params(WindParams(turbulence="light", seed=1), 20.0).table
    east = Wind.from_params(WindParams(turbulence="light", seed=1, steady_ned_mps=(0.0, 6.0, 0.0)), 20.0)
    np.testing.assert_allclose(east.table[:, 1], calm[:, 0], atol=1e-12)  # u along the wind (east)
    np.testing.assert_allclose(east.table[:, 0], -calm[:, 1], atol=1e-12)
    np.testing.assert_allclose(east.table[:, 2], calm[:, 2], atol=1e-12)


def test_mil_f_8785c_scales():
    s = dryden_scales(WindParams(turbulence="moderate", turbulence_altitude_m=20.0))
    h = 20.0 / 0.3048
    assert s.sigma_w == pytest.approx(0.1 * 30 * 0.514444)
    assert s.sigma_u == pytest.approx(s.sigma_w / (0.177 + 0.000823 * h) ** 0.4)
    assert s.L_w == pytest.approx(20.0)
    assert s.L_u == pytest.approx(h / (0.177 + 0.000823 * h) ** 1.2 * 0.3048)
    assert s.L_v == s.L_u
    light = dryden_scales(WindParams(turbulence="light"))
    severe = dryden_scales(WindParams(turbulence="severe"))
    assert light.sigma_w * 3 == pytest.approx(severe.sigma_w)
    low = dryden_scales(WindParams(sigma_mps=1.0, turbulence_altitude_m=0.5))
    assert low.L_w == pytest.approx(10 * 0.3048)  # clamped at 10 ft


def test_psd_integrates_to_variance():
    f = np.linspace(0.0, 2000.0, 2_000_001)
    for kind in ("u", "v"):
        var = np.trapezoid(dryden_psd_hz(f, 1.7, 50.0, 13.0, kind), f)
        assert var == pytest.approx(1.7 ** 2, rel=2e-3)


@pytest.fixture(scope="module")
def long_series():
    p = WindParams(turbulence="moderate", turbulence_altitude_m=20.0, airspeed_mps=13.0, seed=11)
    s = dryden_scales(p)
    dt = 0.01
    x = dryden_series(s, p.airspeed_mps, dt, 2_000_000, p.seed)  # 20000 s
    return s, p.airspeed_mps, dt, x


def test_sample_std_matches_sigma(long_series):
    s, v, dt, x = long_series
    std = x.std(axis=0)
    # longest correlation time L_u/V ~ 9 s over 20000 s: sample std within ~2 %; allow 6 %
    np.testing.assert_allclose(std, [s.sigma_u, s.sigma_v, s.sigma_w], rtol=0.06)
    assert np.all(np.abs(x.mean(axis=0)) < 0.1 * np.array([s.sigma_u, s.sigma_v, s.sigma_w]))


def test_welch_psd_matches_dryden(long_series):
    s, v, dt, x = long_series
    fs = 1.0 / dt
    edges = np.geomspace(0.04, 5.0, 13)
    for col, (kind, sigma, length_m) in enumerate(
            (("u", s.sigma_u, s.L_u), ("v", s.sigma_v, s.L_v), ("w", s.sigma_w, s.L_w))):
        f, pxx = welch(x[:, col], fs=fs, nperseg=16384)
        theory = dryden_psd_hz(f, sigma, length_m, v, kind)
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = (f >= lo) & (f < hi)
            ratio = pxx[m].mean() / theory[m].mean()
            assert ratio == pytest.approx(1.0, abs=0.15), (kind, lo, hi, ratio)


def test_exact_discretisation_autocorrelation(long_series):
    """Lag-1 autocorrelation of u equals exp(-V dt / L_u) (exact discretisation, any dt)."""
    s, v, dt, x = long_series
    u = x[:, 0]
    rho = np.dot(u[:-1], u[1:]) / np.dot(u, u)
    assert rho == pytest.approx(math.exp(-v * dt / s.L_u), abs=2e-4)
    coarse = dryden_series(s, v, 0.5, 200_000, 5)[:, 0]
    rho_c = np.dot(coarse[:-1], coarse[1:]) / np.dot(coarse, coarse)
    assert rho_c == pytest.approx(math.exp(-v * 0.5 / s.L_u), abs=0.01)


def test_kernel_jit_callable_from_njit():
    from sitl._jit import njit

    @njit
    def loop(n, row, t0, dt, tab):
        acc = 0.0
        for k in range(n):
            a, b, c = wind_ned(k * 0.001, 0.0, 0.0, 0.0, row, t0, dt, tab)
            acc += a + b + c
        return acc

    w = Wind.from_params(WindParams(turbulence="light", gust_amplitude_ned_mps=(1.0, 0.0, 0.0)), 5.0)
    assert math.isfinite(loop(1000, *w.packed()))


# ---------------------------------------------------------------- parameter errors
def _err(tmp_path, text):
    f = tmp_path / "bad_wind.toml"
    f.write_text(text)
    with pytest.raises(ParamError) as ei:
        Wind.from_toml(f, 1.0)
    msg = str(ei.value)
    assert "\n" not in msg and "bad_wind.toml" in msg
    return msg


def test_toml_round_trip(tmp_path):
    f = tmp_path / "wind.toml"
    f.write_text('[wind]\nsteady_ned_mps = [2.0, 1.0, 0.0]\nturbulence = "light"\nseed = 4\n'
                 'gust_start_s = 3.0\ngust_duration_s = 2.0\ngust_amplitude_ned_mps = [0.0, 3.0, 0.0]\n')
    w = Wind.from_toml(f, 30.0)
    assert w.params.seed == 4 and w.duration_s >= 30.0
    assert np.all(np.isfinite(w.at(4.0)))


def test_unknown_key(tmp_path):
    assert "wind.gust_length_m" in _err(tmp_path, "[wind]\ngust_length_m = 10.0\n")


def test_missing_table(tmp_path):
    assert "wind" in _err(tmp_path, "[winds]\n")


def test_wrong_type(tmp_path):
    assert "wind.seed" in _err(tmp_path, '[wind]\nseed = "abc"\n')
    assert "wind.steady_ned_mps" in _err(tmp_path, "[wind]\nsteady_ned_mps = [1.0, 2.0]\n")


def test_bad_values(tmp_path):
    assert "wind.turbulence" in _err(tmp_path, '[wind]\nturbulence = "extreme"\n')
    assert "wind.sigma_mps" in _err(tmp_path, '[wind]\nturbulence = "light"\nsigma_mps = 1.0\n')
    assert "wind.sigma_mps" in _err(tmp_path, "[wind]\nsigma_mps = -1.0\n")
    assert "wind.airspeed_mps" in _err(tmp_path, "[wind]\nairspeed_mps = 0.0\n")
    assert "wind.gust_shape" in _err(tmp_path, '[wind]\ngust_shape = "square"\n')
