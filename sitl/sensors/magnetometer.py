"""Magnetometer: the Earth's field at home, in body axes, with hard and soft iron and noise.

The field in NED is built from its total intensity ``F`` (nT), declination ``D`` (east of true
north positive) and inclination ``I`` (down positive; negative in the southern hemisphere)::

    B_ned = F (cos I cos D, cos I sin D, sin I)

and the magnetometer reads, in body axes (FRD), with ``R`` the body -> NED rotation::

    m = quantise(saturate(S R^T B_ned + h + n))

* ``S``: soft-iron matrix (``soft_iron``, 3x3, default the identity);
* ``h``: hard-iron offset (``hard_iron_nT``, body axes, a constant of the airframe);
* ``n``: white noise, ``N(0, noise_sigma_nT)`` per axis, independent between samples.

Simplifications (named)
-----------------------
* One field everywhere: the field at home (a vehicle within a few km of home sees it change by
  a few nT), constant in time (no diurnal variation, no magnetic storms).
* No field of the vehicle's currents (motor and battery currents disturb a real compass in
  proportion to the current): hard and soft iron are constants.
* No temperature dependence, no bias drift; white noise only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sitl.physics.params import TomlParams, finite, length, nonnegative, positive
from sitl.sensors.frames import ned_to_body_floats
from sitl.sensors.sampling import Sensor

__all__ = ["MagnetometerParams", "MagnetometerReading", "Magnetometer", "earth_field_ned_nT"]


def _vec3(v):
    return length(3)(v) or finite(v)


def _matrix3(v):
    if len(v) != 3 or any(len(r) != 3 for r in v):
        return "a 3x3 matrix (three rows of three numbers)"
    if abs(np.linalg.det(np.asarray(v, dtype=float))) < 1e-6:
        return "an invertible 3x3 matrix"
    return None


@dataclass(frozen=True)
class MagnetometerParams(TomlParams):
    """Magnetometer parameters (every key optional).

    Defaults: the field is that of ArduPilot SITL's default home (CMAC, Canberra: about
    57 300 nT, declination +12.5 deg, inclination -66 deg, WMM values rounded; set your site's
    from a World Magnetic Model calculator); the sensor is of the HMC5883L / IST8310 class
    found on small flight controllers: noise ~0.15 uT, ~0.1 uT per LSB, range +-800 uT,
    100 Hz; a calibrated compass (no hard or soft iron left).
    """

    #: plausible physical range of each key (inclusive; listed in docs/parameters.md)
    BOUNDS = {
        "rate_hz": (1.0, 1000.0),
        "total_intensity_nT": (20000.0, 70000.0),     # the Earth's surface: ~22 000 .. ~67 000 nT
        "declination_deg": (-180.0, 180.0),
        "inclination_deg": (-90.0, 90.0),
        "noise_sigma_nT": (0.0, 10000.0),
        "hard_iron_nT": (-100000.0, 100000.0),
        "soft_iron": (-2.0, 2.0),
        "range_nT": (10000.0, 1e7),
        "lsb_nT": (0.0, 10000.0),
    }

    rate_hz: float = field(default=100.0, metadata={"check": positive})
    total_intensity_nT: float = field(default=57300.0, metadata={"check": positive})
    declination_deg: float = 12.5
    inclination_deg: float = -66.0
    noise_sigma_nT: float = field(default=150.0, metadata={"check": nonnegative})
    hard_iron_nT: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0), metadata={"check": _vec3})
    soft_iron: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]] = field(
        default=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), metadata={"check": _matrix3})
    range_nT: float = field(default=800000.0, metadata={"check": positive})
    lsb_nT: float = field(default=100.0, metadata={"check": nonnegative})


class MagnetometerReading(NamedTuple):
    """One magnetometer sample.

    Attributes
    ----------
    t_s : float
        Sample time (s).
    field_body_nT : ndarray (3,)
        Field measured, body axes (nT; 1 mGauss = 100 nT).
    """
    t_s: float
    field_body_nT: np.ndarray


def earth_field_ned_nT(total_intensity_nT: float, declination_deg: float, inclination_deg: float) -> np.ndarray:
    """The Earth's field in NED (nT) from its intensity, declination and inclination."""
    d, i = math.radians(declination_deg), math.radians(inclination_deg)
    return total_intensity_nT * np.array([math.cos(i) * math.cos(d), math.cos(i) * math.sin(d), math.sin(i)])


class Magnetometer(Sensor):
    """Three-axis magnetometer (see the module notes).

    Parameters
    ----------
    params : MagnetometerParams
    seed : int
    """

    def __init__(self, params: MagnetometerParams = MagnetometerParams(), seed: int = 0):
        p = params
        self.params = p
        self.field_ned_nT = earth_field_ned_nT(p.total_intensity_nT, p.declination_deg, p.inclination_deg)
        self._field = tuple(self.field_ned_nT.tolist())
        self._soft = [tuple(float(v) for v in row) for row in p.soft_iron]
        self._hard = tuple(float(v) for v in p.hard_iron_nT)
        super().__init__(p.rate_hz, seed)

    def _restart(self):
        pass                                   # no turn-on draws, no state: white noise only

    def sample(self, t, quaternion) -> MagnetometerReading:
        """Take a sample at ``t`` (float s or integer us) at the attitude ``quaternion`` (body ->
        NED, scalar first)."""
        t_s, _ = self._step(t)
        p = self.params
        bb = ned_to_body_floats(quaternion, self._field)
        noise = self.normals.take(3).tolist()
        r, q = p.range_nT, p.lsb_nT
        out = [0.0] * 3
        for i in range(3):                      # plain floats: a third of the cost of numpy on 3 numbers
            row = self._soft[i]
            v = row[0] * bb[0] + row[1] * bb[1] + row[2] * bb[2] + self._hard[i] + p.noise_sigma_nT * noise[i]
            v = r if v > r else (-r if v < -r else v)
            out[i] = q * round(v / q) if q > 0.0 else v
        return MagnetometerReading(t_s, np.array(out))
