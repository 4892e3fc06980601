"""International Standard Atmosphere (ISA / U.S. Standard Atmosphere 1976), 0-32 km.

Layers in geopotential altitude ``H`` (the input is geometric altitude ``z``,
converted with ``H = r0 z / (r0 + z)``, ``r0 = 6 356 766 m``):

=============  ===============  ==================
 H (km)         lapse (K/km)     base T (K)
=============  ===============  ==================
 0 - 11         -6.5             288.15
 11 - 20        0 (isothermal)   216.65
 20 - 32        +1.0             216.65
=============  ===============  ==================

Below 0 m the tropospheric law is extended (valid to a few km below sea level);
above 32 km the 20-32 km law is extended (not accurate there, and irrelevant
for these vehicles).  Constants: ``g0 = 9.80665``, ``R = 287.05287`` J/(kg K),
``gamma = 1.4``, ``p0 = 101325`` Pa.

Temperature offset (``ISA + dT``): the pressure follows the standard profile
(the altitude is read as pressure altitude), the temperature is shifted by
``dT``, and density and speed of sound follow from the shifted temperature,
``rho = p / (R T)``, ``a = sqrt(gamma R T)``.  This is the usual aviation
"ISA deviation" convention; it does not re-integrate the hydrostatic equation.

Packed row layout (``pack_atmosphere``), float64
------------------------------------------------
====  ============================================  ====
 idx  quantity                                      unit
====  ============================================  ====
  0   altitude (MSL) of the NED origin              m
  1   temperature offset from ISA                   K
====  ============================================  ====
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sitl._jit import njit
from sitl.physics.params import finite, in_range, TomlParams

__all__ = ["isa", "atmosphere_ned", "AtmosphereParams", "pack_atmosphere",
           "G0", "R_AIR", "GAMMA_AIR", "P0", "T0", "RHO0", "R_EARTH"]

G0 = 9.80665
R_AIR = 287.05287
GAMMA_AIR = 1.4
P0 = 101325.0
T0 = 288.15
RHO0 = P0 / (R_AIR * T0)
R_EARTH = 6356766.0

_L0 = -0.0065
_H1 = 11000.0
_T1 = T0 + _L0 * _H1                              # 216.65 K
_P1 = P0 * (_T1 / T0) ** (-G0 / (_L0 * R_AIR))    # 22632.06 Pa
_H2 = 20000.0
_P2 = _P1 * math.exp(-G0 * (_H2 - _H1) / (R_AIR * _T1))  # 5474.89 Pa
_L2 = 0.001


@njit(borrow=True)
def isa(altitude_m, temperature_offset_K=0.0):
    """Standard atmosphere at geometric altitude ``altitude_m`` (m above MSL).

    Returns
    -------
    (rho_kgm3, T_K, p_Pa, a_mps)
    """
    h = R_EARTH * altitude_m / (R_EARTH + altitude_m)
    if h < _H1:
        t_std = T0 + _L0 * h
        p = P0 * (t_std / T0) ** (-G0 / (_L0 * R_AIR))
    elif h < _H2:
        t_std = _T1
        p = _P1 * math.exp(-G0 * (h - _H1) / (R_AIR * _T1))
    else:
        t_std = _T1 + _L2 * (h - _H2)
        p = _P2 * (t_std / _T1) ** (-G0 / (_L2 * R_AIR))
    t = t_std + temperature_offset_K
    rho = p / (R_AIR * t)
    a = math.sqrt(GAMMA_AIR * R_AIR * t)
    return rho, t, p, a


@dataclass(frozen=True)
class AtmosphereParams(TomlParams):
    """Where the NED origin is and how far the day is from ISA."""

    TOML_TABLE = "atmosphere"

    origin_altitude_m: float = field(default=0.0, metadata={"check": in_range(-1000.0, 20000.0)})
    temperature_offset_K: float = field(default=0.0, metadata={"check": (finite, in_range(-80.0, 80.0))})


def pack_atmosphere(params: AtmosphereParams) -> np.ndarray:
    """Row ``[origin_altitude_m, temperature_offset_K]``."""
    return np.array([params.origin_altitude_m, params.temperature_offset_K], dtype=float)


@njit(borrow=True)
def atmosphere_ned(down_m, arow):
    """:func:`isa` at NED position ``down_m`` (altitude = origin altitude - down)."""
    return isa(arow[0] - down_m, arow[1])
