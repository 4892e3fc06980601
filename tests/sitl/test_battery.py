"""LiPo battery and lossless ESC."""
import numpy as np
import pytest

from sitl.physics.battery import (B_CAPACITY_C, BATTERY_ROW_SIZE, LIPO_OCV_SOC, LIPO_OCV_V_PER_CELL,
                          BatteryParams, battery_terminal_voltage, esc, esc_bus_solve,
                          open_circuit_voltage, pack_battery, state_of_charge)
from sitl.physics.params import ParamError


def pack4s():
    return BatteryParams(cells_series=4, capacity_Ah=5.0, internal_resistance_ohm=0.02, min_cell_V=3.3)


def test_default_ocv_table_is_a_lipo_curve():
    s, v = np.array(LIPO_OCV_SOC), np.array(LIPO_OCV_V_PER_CELL)
    assert s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) > 0)
    assert v[0] == pytest.approx(3.27) and v[-1] == pytest.approx(4.20)
    assert np.all(np.diff(v) > 0)
    assert 3.8 < np.interp(0.5, s, v) < 3.9  # nominal ~3.7-3.85 V plateau


def test_packing_and_files():
    row, s, v = pack_battery(pack4s())
    assert row.shape == (BATTERY_ROW_SIZE,) and row[B_CAPACITY_C] == pytest.approx(18000.0)
    assert s.dtype == np.float64 and v.shape == s.shape
    table = {"cells_series": 6, "capacity_Ah": 5.0, "internal_resistance_ohm": 0.024, "min_cell_V": 3.3}
    r6, s6, v6 = pack_battery(table)  # a raw TOML table is validated and packed
    assert r6[0] == 6 and s6.shape == v6.shape
    with pytest.raises(ParamError, match="battery.capacity_Ah"):
        pack_battery({**table, "capacity_Ah": -1.0})


def test_soc_and_voltage():
    row, s, v = pack_battery(pack4s())
    assert state_of_charge(0.0, row) == 1.0
    assert state_of_charge(9000.0, row) == pytest.approx(0.5)
    assert state_of_charge(30000.0, row) == 0.0  # over-drawn: clamped
    assert state_of_charge(-100.0, row) == 1.0  # over-charged: clamped
    assert open_circuit_voltage(0.0, row, s, v) == pytest.approx(16.8)
    assert open_circuit_voltage(18000.0, row, s, v) == pytest.approx(4 * 3.27)
    assert battery_terminal_voltage(0.0, 50.0, row, s, v) == pytest.approx(16.8 - 1.0)
    assert battery_terminal_voltage(0.0, -10.0, row, s, v) == pytest.approx(16.8 + 0.2)  # charging
    assert battery_terminal_voltage(0.0, 1e6, row, s, v) == 0.0  # clamped >= 0
    # linear between table points
    q = 18000.0 * (1 - 0.525)
    assert open_circuit_voltage(q, row, s, v) == pytest.approx(4 * 0.5 * (3.84 + 3.85))


def test_constant_current_energy_and_endurance():
    """10 A from a 5 Ah pack: empty after 1800 s; energy = capacity * mean OCV - I^2 R t."""
    p = pack4s()
    row, s, v = pack_battery(p)
    current, dt = 10.0, 0.5
    q, t, energy = 0.0, 0.0, 0.0
    while state_of_charge(q, row) > 0.0:
        # trapezoid on the terminal power over the step (charge is linear in time)
        v0 = battery_terminal_voltage(q, current, row, s, v)
        q += current * dt  # dq/dt = I
        v1 = battery_terminal_voltage(q, current, row, s, v)
        energy += 0.5 * (v0 + v1) * current * dt
        t += dt
    assert t == pytest.approx(p.capacity_Ah * 3600.0 / current, abs=dt)
    mean_ocv_cell = np.trapezoid(v, s)  # exact for the piecewise-linear table
    expected = p.cells_series * mean_ocv_cell * p.capacity_Ah * 3600.0 - current ** 2 * 0.02 * t
    assert energy == pytest.approx(expected, rel=2e-4)
    assert 70.0 < energy / 3600.0 < 80.0  # a 4S 5 Ah pack holds ~75 Wh


def test_esc_clip_and_duty():
    assert esc(8.0, 16.0) == (8.0, 0.5)
    assert esc(20.0, 16.0) == (16.0, 1.0)
    assert esc(-3.0, 16.0) == (0.0, 0.0)
    assert esc(5.0, 0.0) == (0.0, 0.0)


def test_bus_solve_power_balance_and_saturation():
    ocv, r = 16.8, 0.02
    cmd = np.array([8.0, 9.0, 10.0, 30.0])
    cur = np.array([5.0, 6.0, 7.0, 8.0])
    bus, ibat = esc_bus_solve(ocv, r, cmd, cur)
    assert bus == pytest.approx(ocv - r * ibat, rel=1e-14)
    mv = [esc(c, bus)[0] for c in cmd]
    assert bus * ibat == pytest.approx(float(np.dot(mv, cur)), rel=1e-13)  # lossless ESC
    assert mv[3] == bus  # saturated motor runs at the bus voltage
    # all idle
    assert esc_bus_solve(ocv, r, np.zeros(4), cur) == (ocv, 0.0)


def test_bus_solve_regeneration_raises_bus():
    bus, ibat = esc_bus_solve(16.0, 0.02, np.array([10.0, 10.0]), np.array([-20.0, -20.0]))
    assert ibat < 0 and bus > 16.0
    assert bus == pytest.approx(16.0 - 0.02 * ibat, rel=1e-14)


def test_bus_solve_overload_collapses_bus():
    # 200 W asked of a source that gives at most 64 W: the ESC saturates, the bus collapses
    bus, ibat = esc_bus_solve(16.0, 1.0, np.array([10.0]), np.array([20.0]))
    assert 0.0 < bus < 1e-6 and ibat == pytest.approx(20.0)
    # just inside the limit: the larger root of the quadratic
    bus, ibat = esc_bus_solve(16.0, 1.0, np.array([5.0]), np.array([10.0]))
    assert bus == pytest.approx(0.5 * (16.0 + np.sqrt(256.0 - 200.0)))
    assert bus * ibat == pytest.approx(50.0)


# ---------------------------------------------------------------- parameter errors
GOOD = """[battery]
cells_series = 4
capacity_Ah = 5.0
internal_resistance_ohm = 0.02
min_cell_V = 3.3
"""


def _err(tmp_path, text):
    f = tmp_path / "bad_battery.toml"
    f.write_text(text)
    with pytest.raises(ParamError) as ei:
        BatteryParams.from_toml(f)
    msg = str(ei.value)
    assert "\n" not in msg and "bad_battery.toml" in msg
    return msg


def test_missing_key(tmp_path):
    assert "battery.capacity_Ah" in _err(tmp_path, GOOD.replace("capacity_Ah = 5.0\n", ""))


def test_unknown_key(tmp_path):
    assert "battery.chemistry" in _err(tmp_path, GOOD + 'chemistry = "LiPo"\n')


def test_wrong_type(tmp_path):
    msg = _err(tmp_path, GOOD.replace("cells_series = 4", "cells_series = 4.0"))
    assert "battery.cells_series" in msg and "integer" in msg


def test_negative_resistance(tmp_path):
    msg = _err(tmp_path, GOOD.replace("= 0.02", "= -0.02"))
    assert "battery.internal_resistance_ohm" in msg


def test_table_length_mismatch(tmp_path):
    msg = _err(tmp_path, GOOD + "ocv_soc = [0.0, 0.5, 1.0]\nocv_V_per_cell = [3.3, 4.2]\n")
    assert "battery.ocv_V_per_cell" in msg


def test_table_must_span_0_to_1(tmp_path):
    msg = _err(tmp_path, GOOD + "ocv_soc = [0.1, 1.0]\nocv_V_per_cell = [3.3, 4.2]\n")
    assert "battery.ocv_soc" in msg
