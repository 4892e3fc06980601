"""Barometer: ISA static pressure and temperature at the true altitude, with noise and drift.

The pressure is that of the International Standard Atmosphere (:func:`sitl.physics.atmosphere.isa`,
the one the plant flies in) at the geometric altitude ``home_altitude_m - down_m``::

    p = quantise(isa(home_altitude_m - down_m).p + d(t) + n)

* ``n``: white noise, ``N(0, noise_sigma_Pa)``, independent between samples;
* ``d(t)``: slow drift, a first-order Gauss-Markov process of standard deviation
  ``drift_sigma_Pa`` and time constant ``drift_time_constant_s``, started from its stationary
  distribution (the weather and the sensor's warm-up, seen over a flight), discretised exactly:
  ``d <- d exp(-dt/T) + drift_sigma_Pa sqrt(1 - exp(-2 dt/T)) N(0, 1)``;
* rounding to ``lsb_Pa`` (0: none).

The temperature read is the ISA temperature plus the day's offset
(``temperature_offset_K``), rounded to ``temperature_lsb_K``.

:func:`pressure_altitude_m` inverts the ISA pressure law (what an autopilot does to turn the
pressure into an altitude); near sea level ``dp/dh`` is about -12 Pa/m.

Simplifications (named)
-----------------------
* No static-port error: the pressure does not depend on the airspeed, the angle of attack or the
  rotors' downwash (real installations read a few Pa of dynamic pressure and prop wash, and a
  ground effect near the ground).
* The temperature read is the air's (no self-heating, no temperature noise), and the pressure
  error does not depend on temperature.
* No lag: the sensor's conversion time and filters are not modelled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sitl.physics.atmosphere import G0, P0, R_AIR, R_EARTH, T0, isa
from sitl.physics.params import TomlParams, nonnegative, positive
from sitl.sensors.sampling import Sensor

__all__ = ["BarometerParams", "BarometerReading", "Barometer", "pressure_altitude_m"]

_L0 = -0.0065                                   # ISA tropospheric lapse rate, K/m
_H1 = 11000.0                                   # tropopause, geopotential m
_T1 = T0 + _L0 * _H1
_P1 = P0 * (_T1 / T0) ** (-G0 / (_L0 * R_AIR))


def pressure_altitude_m(p_Pa: float) -> float:
    """The geometric altitude (m above MSL) at which the ISA pressure is ``p_Pa``: the inverse of
    :func:`sitl.physics.atmosphere.isa`'s pressure below 20 km (troposphere and the isothermal
    layer above it)."""
    if p_Pa >= _P1:
        h = (T0 / _L0) * ((p_Pa / P0) ** (-_L0 * R_AIR / G0) - 1.0)
    else:
        h = _H1 - R_AIR * _T1 / G0 * math.log(p_Pa / _P1)
    return R_EARTH * h / (R_EARTH - h)           # geopotential -> geometric


@dataclass(frozen=True)
class BarometerParams(TomlParams):
    """Barometer parameters (every key optional).

    Defaults: an MS5611 / BMP388 class sensor on a small flight controller: white noise 1.5 Pa
    (about 0.12 m near sea level, as an installed sensor reads in hover), a drift of 5 Pa over
    ten-minute scales, the MS5611's 0.01 mbar (1 Pa) output unit, 50 Hz.
    """

    #: plausible physical range of each key (inclusive; listed in docs/parameters.md)
    BOUNDS = {
        "rate_hz": (1.0, 1000.0),
        "noise_sigma_Pa": (0.0, 1000.0),
        "drift_sigma_Pa": (0.0, 1000.0),
        "drift_time_constant_s": (1.0, 1e6),
        "lsb_Pa": (0.0, 100.0),
        "temperature_lsb_K": (0.0, 10.0),
    }

    rate_hz: float = field(default=50.0, metadata={"check": positive})
    noise_sigma_Pa: float = field(default=1.5, metadata={"check": nonnegative})
    drift_sigma_Pa: float = field(default=5.0, metadata={"check": nonnegative})
    drift_time_constant_s: float = field(default=600.0, metadata={"check": positive})
    lsb_Pa: float = field(default=1.0, metadata={"check": nonnegative})
    temperature_lsb_K: float = field(default=0.01, metadata={"check": nonnegative})


class BarometerReading(NamedTuple):
    """One barometer sample.

    Attributes
    ----------
    t_s : float
        Sample time (s).
    pressure_Pa : float
        Static pressure measured (Pa).
    temperature_K : float
        Air temperature measured (K).
    """
    t_s: float
    pressure_Pa: float
    temperature_K: float

    @property
    def pressure_altitude_m(self) -> float:
        """The ISA altitude of the pressure read (m above MSL)."""
        return pressure_altitude_m(self.pressure_Pa)


class Barometer(Sensor):
    """Static-pressure sensor (see the module notes).

    Parameters
    ----------
    params : BarometerParams
    seed : int
    home_altitude_m : float
        Altitude of the NED origin above MSL (m; the vehicle file's ``environment.home_altitude_m``).
    temperature_offset_K : float
        The day's temperature offset from ISA (K).
    """

    def __init__(self, params: BarometerParams = BarometerParams(), seed: int = 0, home_altitude_m: float = 0.0,
                 temperature_offset_K: float = 0.0):
        self.params = params
        self.home_altitude_m = float(home_altitude_m)
        self.temperature_offset_K = float(temperature_offset_K)
        super().__init__(params.rate_hz, seed)

    def _restart(self):
        # (in a one-element array updated in place: a compiled kernel may share it, sitl.sensors.kernels)
        if getattr(self, "drift", None) is None:
            self.drift = np.zeros(1)
        self.drift[0] = self.params.drift_sigma_Pa * float(self.rng.standard_normal())   # stationary start

    @property
    def drift_Pa(self) -> float:
        """The present pressure drift (Pa)."""
        return float(self.drift[0])

    def sample(self, t, down_m: float) -> BarometerReading:
        """Take a sample at ``t`` (float s or integer us) at the height ``-down_m`` above home (m)."""
        t_s, dt = self._step(t)
        p = self.params
        w = self.normals.take(2)
        if dt > 0.0:
            a = math.exp(-dt / p.drift_time_constant_s)
            self.drift[0] = a * self.drift_Pa + p.drift_sigma_Pa * math.sqrt(1.0 - a * a) * float(w[0])
        _, temp, pres, _ = isa(self.home_altitude_m - float(down_m), self.temperature_offset_K)
        pres = pres + self.drift_Pa + p.noise_sigma_Pa * float(w[1])
        if p.lsb_Pa > 0.0:
            pres = p.lsb_Pa * round(pres / p.lsb_Pa)
        if p.temperature_lsb_K > 0.0:
            temp = round(p.temperature_lsb_K * round(temp / p.temperature_lsb_K), 9)
        return BarometerReading(t_s, float(pres), float(temp))
