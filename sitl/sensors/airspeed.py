"""Airspeed sensor: a pitot-static probe on a differential-pressure sensor, read as indicated airspeed.

The probe points along a body axis ``axis`` (unit vector, body axes FRD): the axis that faces the
flow in forward flight, ``[1, 0, 0]`` for both vehicles of this project (the quadplane's nose;
the tail-sitter's thrust axis, which points forward on the wing and up in hover).  With the
air-relative velocity of the vehicle in body axes ``v`` (m/s; ``v = R^T (v_ground - wind)``), the
speed of the flow along the probe is ``u = v . axis`` and the probe reads the dynamic pressure of
that component, signed (flow from behind reads negative)::

    dp = quantise(saturate(0.5 rho u |u| + offset_Pa + n)),     n ~ N(0, noise_sigma_Pa)

with ``rho`` the ISA density at the true altitude (``home_altitude_m - down_m``, the day's
``temperature_offset_K``).  The indicated airspeed is what an airspeed indicator makes of it,
with the sea-level density ``rho0 = 1.225 kg/m^3``::

    IAS = sqrt(2 max(dp, 0) / rho0)

so it is never negative or NaN.  In hover (``u ~ 0``) it reads the noise through the square root:
a noise of ``sigma`` Pa alone gives readings of ``sqrt(2 sigma / rho0)`` order (1.6 m/s for
1.5 Pa), half of them 0 (the clamp): the reason autopilots ignore airspeed below a few m/s.

Simplifications (named)
-----------------------
* The probe reads the dynamic pressure of the velocity component along its axis, ``q cos^2(a)``
  for a flow at ``a`` to the axis (a real pitot is insensitive to ~15 deg and then reads less
  steeply); reversed flow reads ``-q`` (a real probe reads a fraction of it).
* Incompressible (Bernoulli): no compressibility correction (below 1 % of the dynamic pressure at
  these speeds); IAS is then the equivalent airspeed, and the TAS is ``IAS sqrt(rho0 / rho)``.
* No probe lag, no tubing, no position error (the flow at the probe is the free stream: no
  propeller slipstream, no wing upwash), no temperature dependence of the offset.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sitl.physics.atmosphere import RHO0, isa
from sitl.physics.params import TomlParams, finite, length, nonnegative, positive
from sitl.sensors.sampling import Sensor

__all__ = ["AirspeedParams", "AirspeedReading", "AirspeedSensor", "indicated_airspeed_mps"]


def _unit_axis(v):
    err = length(3)(v) or finite(v)
    if err:
        return err
    with np.errstate(over="ignore"):         # 1e300 components: not a unit vector either
        norm = float(np.linalg.norm(np.asarray(v, dtype=float)))
    return None if abs(norm - 1.0) < 1e-3 else "a unit vector (length 1)"


def indicated_airspeed_mps(differential_pressure_Pa: float) -> float:
    """Indicated airspeed (m/s) of a differential pressure: ``sqrt(2 max(dp, 0) / rho0)``."""
    return math.sqrt(2.0 * max(differential_pressure_Pa, 0.0) / RHO0)


@dataclass(frozen=True)
class AirspeedParams(TomlParams):
    """Airspeed sensor parameters (every key optional).

    Defaults: an MS4525DO class 1 psi differential-pressure sensor (14 bits over +-1 psi: about
    1 Pa per LSB, range +-6895 Pa, i.e. 106 m/s), noise 1.5 Pa, its offset zeroed at boot as
    autopilots do, 50 Hz; the probe along body x.
    """

    #: plausible physical range of each key (inclusive; listed in docs/parameters.md)
    BOUNDS = {
        "rate_hz": (1.0, 1000.0),
        "axis": (-1.0, 1.0),
        "noise_sigma_Pa": (0.0, 100.0),
        "offset_Pa": (-1000.0, 1000.0),
        "range_Pa": (100.0, 100000.0),
        "lsb_Pa": (0.0, 100.0),
    }

    rate_hz: float = field(default=50.0, metadata={"check": positive})
    axis: tuple[float, float, float] = field(default=(1.0, 0.0, 0.0), metadata={"check": _unit_axis})
    noise_sigma_Pa: float = field(default=1.5, metadata={"check": nonnegative})
    offset_Pa: float = 0.0
    range_Pa: float = field(default=6894.76, metadata={"check": positive})
    lsb_Pa: float = field(default=1.0, metadata={"check": nonnegative})


class AirspeedReading(NamedTuple):
    """One airspeed sample.

    Attributes
    ----------
    t_s : float
        Sample time (s).
    differential_pressure_Pa : float
        Pitot minus static pressure measured (Pa; may be negative).
    indicated_airspeed_mps : float
        ``sqrt(2 max(dp, 0) / rho0)`` (m/s; >= 0).
    """
    t_s: float
    differential_pressure_Pa: float
    indicated_airspeed_mps: float


class AirspeedSensor(Sensor):
    """Pitot-static airspeed sensor (see the module notes).

    Parameters
    ----------
    params : AirspeedParams
    seed : int
    home_altitude_m : float
        Altitude of the NED origin above MSL (m).
    temperature_offset_K : float
        The day's temperature offset from ISA (K).
    """

    def __init__(self, params: AirspeedParams = AirspeedParams(), seed: int = 0, home_altitude_m: float = 0.0,
                 temperature_offset_K: float = 0.0):
        self.params = params
        self.axis = tuple(float(a) for a in params.axis)
        self.home_altitude_m = float(home_altitude_m)
        self.temperature_offset_K = float(temperature_offset_K)
        super().__init__(params.rate_hz, seed)

    def _restart(self):
        pass                                   # no turn-on draws, no state: white noise only

    def sample(self, t, air_velocity_body_mps, down_m: float = 0.0) -> AirspeedReading:
        """Take a sample at ``t`` (float s or integer us).

        Parameters
        ----------
        air_velocity_body_mps : array_like (3,)
            The vehicle's velocity relative to the air, body axes (m/s).
        down_m : float
            NED down position (m; the altitude is ``home_altitude_m - down_m``).
        """
        t_s, _ = self._step(t)
        p = self.params
        ax = self.axis
        u = (float(air_velocity_body_mps[0]) * ax[0] + float(air_velocity_body_mps[1]) * ax[1]
             + float(air_velocity_body_mps[2]) * ax[2])
        rho = isa(self.home_altitude_m - float(down_m), self.temperature_offset_K)[0]
        dp = 0.5 * rho * u * abs(u) + p.offset_Pa + p.noise_sigma_Pa * self.normals.one()
        dp = min(max(dp, -p.range_Pa), p.range_Pa)
        if p.lsb_Pa > 0.0:
            dp = p.lsb_Pa * round(dp / p.lsb_Pa)
        return AirspeedReading(t_s, float(dp), indicated_airspeed_mps(dp))
