"""ISA / U.S. Standard Atmosphere 1976 against tabulated values (geometric altitude)."""
import math

import pytest

from sitl.physics.atmosphere import R_AIR, AtmosphereParams, atmosphere_ned, isa, pack_atmosphere
from sitl.physics.params import ParamError

# z (m), rho (kg/m^3), T (K), p (Pa), a (m/s): U.S. Standard Atmosphere 1976 tables
TABLE = [
    (0.0, 1.2250, 288.150, 101325.0, 340.294),
    (1000.0, 1.1117, 281.651, 89876.0, 336.435),
    (2000.0, 1.0066, 275.154, 79501.0, 332.532),
    (5000.0, 0.73643, 255.676, 54048.0, 320.545),
    (10000.0, 0.41351, 223.252, 26500.0, 299.532),
    (15000.0, 0.19476, 216.650, 12111.0, 295.069),
    (20000.0, 0.088910, 216.650, 5529.3, 295.069),
    (30000.0, 0.018410, 226.509, 1197.0, 301.709),
]


@pytest.mark.parametrize("z, rho, t, p, a", TABLE)
def test_table_values(z, rho, t, p, a):
    r, tt, pp, aa = isa(z)
    assert r == pytest.approx(rho, rel=1.5e-4)
    assert tt == pytest.approx(t, abs=2e-3)
    assert pp == pytest.approx(p, rel=1e-4)
    assert aa == pytest.approx(a, abs=2e-3)


def test_brief_values():
    assert isa(0.0)[0] == pytest.approx(1.225, abs=5e-5)
    assert isa(1000.0)[0] == pytest.approx(1.1117, abs=5e-5)
    assert isa(5000.0)[0] == pytest.approx(0.7364, abs=5e-5)


@pytest.mark.parametrize("h_geopot", [11000.0, 20000.0])
def test_continuous_at_layer_boundaries(h_geopot):
    z = 6356766.0 * h_geopot / (6356766.0 - h_geopot)  # geometric altitude of the boundary
    lo, hi = isa(z - 1e-6), isa(z + 1e-6)
    for x, y in zip(lo, hi):
        assert x == pytest.approx(y, rel=1e-9)


def test_temperature_offset_keeps_pressure():
    r0, t0, p0, a0 = isa(500.0)
    r, t, p, a = isa(500.0, 15.0)
    assert p == p0 and t == pytest.approx(t0 + 15.0)
    assert r == pytest.approx(p / (R_AIR * t))
    assert a == pytest.approx(math.sqrt(1.4 * R_AIR * t))
    assert r < r0


def test_ned_origin_altitude():
    row = pack_atmosphere(AtmosphereParams(origin_altitude_m=1000.0, temperature_offset_K=-5.0))
    assert atmosphere_ned(-200.0, row) == isa(1200.0, -5.0)
    assert atmosphere_ned(0.0, pack_atmosphere(AtmosphereParams())) == isa(0.0)


def test_below_sea_level_is_denser():
    assert isa(-300.0)[0] > 1.225


def _err(tmp_path, text):
    f = tmp_path / "bad_atm.toml"
    f.write_text(text)
    with pytest.raises(ParamError) as ei:
        AtmosphereParams.from_toml(f)
    msg = str(ei.value)
    assert "\n" not in msg and "bad_atm.toml" in msg
    return msg


def test_param_errors(tmp_path):
    assert "atmosphere.temperature_offset_K" in _err(
        tmp_path, '[atmosphere]\ntemperature_offset_K = "hot"\n')
    assert "atmosphere.qnh_hPa" in _err(tmp_path, "[atmosphere]\nqnh_hPa = 1013.0\n")
    assert "atmosphere.origin_altitude_m" in _err(tmp_path, "[atmosphere]\norigin_altitude_m = -5000.0\n")
    assert "atmosphere" in _err(tmp_path, "[air]\n")
    f = tmp_path / "ok.toml"
    f.write_text("[atmosphere]\norigin_altitude_m = 300.0\n")
    assert AtmosphereParams.from_toml(f).origin_altitude_m == 300.0
