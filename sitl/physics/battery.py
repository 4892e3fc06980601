"""LiPo battery pack and a lossless ESC.

Battery
-------
State: the charge drawn from the pack, ``q`` in coulombs (``dq/dt = I_battery``).
``SOC = 1 - q / Q_capacity`` (clamped to [0, 1] where it is used).  The terminal
voltage is a Thevenin source without RC branches::

    V_terminal = N_series * OCV_cell(SOC) - R_pack * I_battery   (clamped >= 0)

``OCV_cell`` is a piecewise-linear table of rested per-cell voltage against SOC.
The default table is the widely reproduced hobby LiPo "voltage chart" of AMPOW
(blog.ampow.com/lipo-voltage-chart, rested voltage per cell against remaining
capacity in 5 % steps, 4.20 V full, 3.27 V empty).  Its 0 % point is a rebound
voltage after discharge to about 3.0 V/cell (discussion in the rctalk.com
thread "LiPo Battery Voltage Capacity Relation"); the table was reproduced from
that chart as commonly quoted, not measured here.  ``min_cell_V`` (default files:
3.3 V, ArduPilot's "critical" LiPo voltage) is the low-voltage limit for
telemetry and failsafes; the model itself keeps running below it.

ESC
---
:func:`esc` maps a commanded motor voltage to ``motor_V = clip(cmd, 0, bus)``
and a duty ``motor_V / bus``.  The ESC is lossless and bidirectional: the
battery current is ``sum_i duty_i * I_i`` (power balance ``bus * I_bat =
sum_i motor_V_i * I_i``).  A negative motor current (a windmilling or braking
motor) therefore charges the battery (regeneration is allowed).  ``cmd <= 0``
gives ``motor_V = 0``: shorted windings (see :mod:`sitl.physics.motor`).

Because the bus voltage depends on the battery current, which depends on the
duty cycles, which depend on the bus voltage, there is an algebraic loop;
:func:`esc_bus_solve` solves it exactly (a quadratic per saturation set).

Packed row layout (``pack_battery`` -> ``(row, soc_tab, v_tab)``), float64
-----------------------------------------------------------------------
====  ===========================  ====
 idx  quantity                     unit
====  ===========================  ====
  0   cells in series              -
  1   capacity                     C (coulomb) = 3600 * capacity_Ah
  2   pack internal resistance     ohm
  3   minimum cell voltage         V
====  ===========================  ====
``soc_tab`` (increasing, 0..1) and ``v_tab`` (V per cell) are the OCV table.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sitl._jit import njit
from sitl.physics.params import build, nonnegative, positive, TomlParams

__all__ = [
    "BatteryParams", "pack_battery", "state_of_charge", "open_circuit_voltage",
    "battery_terminal_voltage", "esc", "esc_bus_solve", "esc_bus_voltage", "LIPO_OCV_SOC",
    "LIPO_OCV_V_PER_CELL",
    "B_CELLS", "B_CAPACITY_C", "B_R", "B_MIN_CELL_V", "BATTERY_ROW_SIZE",
]

B_CELLS, B_CAPACITY_C, B_R, B_MIN_CELL_V = range(4)
BATTERY_ROW_SIZE = 4

#: SOC points of the default LiPo open-circuit curve (AMPOW chart, 5 % steps).
LIPO_OCV_SOC = tuple(i / 20.0 for i in range(21))
#: Rested per-cell voltage at those SOC points, V.
LIPO_OCV_V_PER_CELL = (
    3.27, 3.61, 3.69, 3.71, 3.73, 3.75, 3.77, 3.79, 3.80, 3.82, 3.84,
    3.85, 3.87, 3.91, 3.95, 3.98, 4.02, 4.08, 4.11, 4.15, 4.20,
)


@dataclass(frozen=True)
class BatteryParams(TomlParams):
    """Battery pack: cells in series, capacity, internal resistance, OCV curve."""

    TOML_TABLE = "battery"
    #: plausible physical range of each key (inclusive; see sitl.physics.params, listed in docs/sitl.md)
    BOUNDS = {
        "cells_series": (1, 14),                # 1S .. 14S packs
        "capacity_Ah": (0.05, 100.0),
        "internal_resistance_ohm": (0.0, 1.0),
        "min_cell_V": (2.0, 4.5),               # Li-ion cut-off 2.5 V, LiPo 3.0-3.5 V
        "ocv_soc": (0.0, 1.0),
        "ocv_V_per_cell": (2.0, 4.5),           # LiPo 3.0 .. 4.2 V, LiHV 4.35 V
    }

    cells_series: int = field(metadata={"check": positive, "doc": "cells in series"})
    capacity_Ah: float = field(metadata={"check": positive, "doc": "capacity, Ah"})
    internal_resistance_ohm: float = field(metadata={"check": nonnegative, "doc": "pack resistance, ohm"})
    min_cell_V: float = field(metadata={"check": positive, "doc": "low-voltage limit per cell, V"})
    ocv_soc: tuple[float, ...] = LIPO_OCV_SOC
    ocv_V_per_cell: tuple[float, ...] = field(default=LIPO_OCV_V_PER_CELL, metadata={"check": positive})
    name: str = ""

    def validate(self):
        """Cross-field checks, called by :func:`sitl.physics.params.build`."""
        s = np.asarray(self.ocv_soc, dtype=float)
        v = np.asarray(self.ocv_V_per_cell, dtype=float)
        if s.size < 2 or s[0] != 0.0 or s[-1] != 1.0 or np.any(np.diff(s) <= 0):
            return "ocv_soc", "a strictly increasing list from 0 to 1"
        if v.size != s.size:
            return "ocv_V_per_cell", f"a list of {s.size} values (one per ocv_soc point)"
        if np.any(np.diff(v) < 0):
            return "ocv_V_per_cell", "non-decreasing voltages"
        return None

    @property
    def capacity_C(self) -> float:
        """Capacity in coulombs."""
        return self.capacity_Ah * 3600.0


def pack_battery(params):
    """``(row, soc_tab, v_tab)`` float64 arrays for the kernels.

    ``params`` is a :class:`BatteryParams` or a raw TOML table (validated here;
    prefer typing the enclosing field as :class:`BatteryParams` so that errors
    name the file).
    """
    if isinstance(params, dict):
        params = build(BatteryParams, params, "<battery table>", "battery")
    row = np.zeros(BATTERY_ROW_SIZE)
    row[B_CELLS] = params.cells_series
    row[B_CAPACITY_C] = params.capacity_C
    row[B_R] = params.internal_resistance_ohm
    row[B_MIN_CELL_V] = params.min_cell_V
    return (row, np.array(params.ocv_soc, dtype=float), np.array(params.ocv_V_per_cell, dtype=float))


# ---------------------------------------------------------------- kernels
@njit(borrow=True)
def state_of_charge(charge_used_C, row):
    """``1 - q / Q``, clamped to [0, 1]."""
    s = 1.0 - charge_used_C / row[B_CAPACITY_C]
    if s < 0.0:
        return 0.0
    if s > 1.0:
        return 1.0
    return s


@njit(borrow=True)
def _interp(x, xs, ys):
    n = xs.shape[0]
    if x <= xs[0]:
        return ys[0]
    if x >= xs[n - 1]:
        return ys[n - 1]
    lo, hi = 0, n - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if xs[mid] <= x:
            lo = mid
        else:
            hi = mid
    f = (x - xs[lo]) / (xs[hi] - xs[lo])
    return ys[lo] + f * (ys[hi] - ys[lo])


@njit(borrow=True)
def open_circuit_voltage(charge_used_C, row, soc_tab, v_tab):
    """Pack open-circuit voltage at the charge state, V."""
    return row[B_CELLS] * _interp(state_of_charge(charge_used_C, row), soc_tab, v_tab)


@njit(borrow=True)
def battery_terminal_voltage(charge_used_C, current_A, row, soc_tab, v_tab):
    """``OCV(SOC) - R I`` clamped to >= 0 (``current_A`` > 0 discharges)."""
    v = open_circuit_voltage(charge_used_C, row, soc_tab, v_tab) - row[B_R] * current_A
    return v if v > 0.0 else 0.0


@njit(borrow=True)
def esc(voltage_cmd_V, bus_V):
    """Lossless ESC: ``(motor_V, duty)`` with ``motor_V = clip(cmd, 0, bus)``, ``duty = motor_V / bus``.

    The ESC's share of the battery current is ``duty * motor_current``.
    A dead bus (``bus_V <= 0``) gives ``(0, 0)``.
    """
    if bus_V <= 0.0:
        return 0.0, 0.0
    v = voltage_cmd_V
    if v < 0.0:
        v = 0.0
    elif v > bus_V:
        v = bus_V
    return v, v / bus_V


@njit(borrow=True, inline="always")
def esc_bus_voltage(ocv_V, resistance_ohm, voltage_cmd_V, motor_current_A):
    """The bus voltage of :func:`esc_bus_solve` alone (V), for callers that sum the battery
    current themselves (the plant, with the ESC duties it needs anyway)."""
    n = voltage_cmd_V.shape[0]
    if ocv_V <= 0.0:
        return 0.0
    bus = ocv_V
    for _ in range(n + 2):
        p = 0.0
        isat = 0.0
        for i in range(n):
            c = voltage_cmd_V[i]
            if c <= 0.0:
                continue
            if c < bus:
                p += c * motor_current_A[i]
            else:
                isat += motor_current_A[i]
        a = ocv_V - resistance_ohm * isat
        disc = a * a - 4.0 * resistance_ohm * p
        if disc < 0.0:
            new = 0.5 * a
        else:
            new = 0.5 * (a + math.sqrt(disc))
        if new < 1e-9:
            new = 1e-9
        if new == bus:
            break
        bus = new
    return bus


@njit(borrow=True)
def esc_bus_solve(ocv_V, resistance_ohm, voltage_cmd_V, motor_current_A):
    """Solve the bus/ESC algebraic loop for one battery feeding n ESCs.

    Finds ``bus`` with ``bus = ocv - R * I_bat``, ``I_bat = sum_i duty_i I_i``,
    ``duty_i = clip(cmd_i, 0, bus) / bus``.  Motors with ``cmd_i < bus`` draw
    power ``cmd_i I_i`` (a ``1/bus`` term), saturated ones draw ``I_i``, giving
    ``bus^2 - (ocv - R I_sat) bus + R P = 0``; the larger root is taken and the
    saturation set is iterated to consistency.  If the unsaturated motors
    demand more power than the source can deliver (no real root) the iterate
    goes to the maximum-power point ``(ocv - R I_sat) / 2``, which saturates
    them; if the saturated currents alone exceed ``ocv / R`` the bus collapses
    to ~0 (floored at 1e-9 V) and those currents pass straight through.

    Parameters
    ----------
    ocv_V, resistance_ohm : float
        Pack open-circuit voltage and resistance.
    voltage_cmd_V, motor_current_A : 1-D arrays
        Per-ESC commanded voltage and motor current (states).

    Returns
    -------
    (bus_V, battery_current_A)
    """
    bus = esc_bus_voltage(ocv_V, resistance_ohm, voltage_cmd_V, motor_current_A)
    ibat = 0.0
    for i in range(voltage_cmd_V.shape[0]):
        mv, duty = esc(voltage_cmd_V[i], bus)
        ibat += duty * motor_current_A[i]
    return bus, ibat
