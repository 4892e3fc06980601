"""GPS receiver: delayed position and velocity with a correlated error, fix, satellites, DOPs.

Every call of :meth:`Gps.sample` or :meth:`Gps.poll` (or :meth:`Gps.record`) stores the truth
(time, NED position, NED velocity) in a short history (a preallocated buffer, grown when full,
kept by the compiled :func:`sitl.sensors.kernels.gps_record`); a reading reports the truth of
``latency_s`` before the sample time, linearly interpolated in that history (so call it every
physics step: the latency is resolved to the call period), plus:

* position error: a first-order Gauss-Markov process per axis (N, E: ``horizontal_sigma_m``;
  D: ``vertical_sigma_m``; time constant ``time_constant_s``), started from its stationary
  distribution and discretised exactly at the sample times:
  ``e <- e exp(-dt/T) + sigma sqrt(1 - exp(-2 dt/T)) N(0, 1)``, so its autocorrelation at lag
  ``T`` is ``exp(-1)``;
* velocity error: white, ``N(0, velocity_sigma_mps)`` per axis.

The position is reported in NED (m, about home) and as latitude, longitude (deg) and altitude
(m AMSL) by the SITL's mapping (:class:`sitl.geodesy.FlatEarth` about ``home``).

**Fix.** No fix (``fix_type`` 1, position and velocity NaN) until ``time_to_fix_s`` after the
first sample (a cold start), then a 3-D fix (``fix_type`` 3).  The values follow MAVLink's
``GPS_FIX_TYPE``.  ``satellites_visible`` rises linearly to ``satellites`` over the acquisition
and stays there.

**Dilution of precision.** With the user-equivalent range error ``uere_m``, the reported DOPs
are those that the error sigmas imply, ``HDOP = sqrt(2) horizontal_sigma_m / uere_m`` and
``VDOP = vertical_sigma_m / uere_m`` (the horizontal accuracy ``sqrt(2) horizontal_sigma_m`` is
HDOP x UERE, the vertical one VDOP x UERE), and ``h_acc_m``, ``v_acc_m``, ``s_acc_mps`` are those
one-sigma accuracies.

Simplifications (named)
-----------------------
* No constellation: the satellite count and the DOPs are constant once fixed (no geometry, no
  masking by the airframe's attitude or by terrain, no multipath), and the error sigmas do not
  change with them.
* The error is a Gauss-Markov process in NED, not a sum of pseudorange errors; the horizontal
  axes are independent and alike; the velocity error is white and independent of the position
  error.
* The fix never drops once acquired; no jamming, no glitches, no RTK.
* The latency is the same for position and velocity, and constant.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sitl.geodesy import DEFAULT_HOME, FlatEarth
from sitl.physics.params import TomlParams, nonnegative, positive
from sitl.sensors.kernels import gps_delayed, gps_record
from sitl.sensors.sampling import Sensor, time_us, US_PER_S

__all__ = ["GpsParams", "GpsReading", "Gps", "FIX_NONE", "FIX_3D"]

#: MAVLink GPS_FIX_TYPE values used
FIX_NONE = 1
FIX_3D = 3
#: the history's first capacity (entries): a latency of 0.1 s at a 100 Hz tick needs 12
_HISTORY_ROWS = 32


@dataclass(frozen=True)
class GpsParams(TomlParams):
    """GPS parameters (every key optional).

    Defaults: a u-blox M8/M9 class receiver in open sky with SBAS: 5 Hz, 0.1 s latency, 1.5 m
    per horizontal axis (about 2 m CEP) and 3 m vertical, correlated over a minute, 0.1 m/s
    velocity noise, the M8 datasheet's 26 s cold-start time to first fix, 12 satellites, a UERE
    of 2 m (HDOP 1.06, VDOP 1.5).
    """

    #: plausible physical range of each key (inclusive; listed in docs/parameters.md)
    BOUNDS = {
        "rate_hz": (0.1, 100.0),
        "latency_s": (0.0, 2.0),
        "horizontal_sigma_m": (0.0, 100.0),
        "vertical_sigma_m": (0.0, 200.0),
        "time_constant_s": (0.1, 1e5),
        "velocity_sigma_mps": (0.0, 10.0),
        "time_to_fix_s": (0.0, 3600.0),
        "satellites": (0, 64),
        "uere_m": (0.1, 100.0),
    }

    rate_hz: float = field(default=5.0, metadata={"check": positive})
    latency_s: float = field(default=0.1, metadata={"check": nonnegative})
    horizontal_sigma_m: float = field(default=1.5, metadata={"check": nonnegative})
    vertical_sigma_m: float = field(default=3.0, metadata={"check": nonnegative})
    time_constant_s: float = field(default=60.0, metadata={"check": positive})
    velocity_sigma_mps: float = field(default=0.1, metadata={"check": nonnegative})
    time_to_fix_s: float = field(default=26.0, metadata={"check": nonnegative})
    satellites: int = field(default=12, metadata={"check": nonnegative})
    uere_m: float = field(default=2.0, metadata={"check": positive})

    @property
    def hdop(self) -> float:
        """Horizontal dilution of precision the sigmas imply."""
        return math.sqrt(2.0) * self.horizontal_sigma_m / self.uere_m

    @property
    def vdop(self) -> float:
        """Vertical dilution of precision the sigmas imply."""
        return self.vertical_sigma_m / self.uere_m


class GpsReading(NamedTuple):
    """One GPS sample (position and velocity NaN without a fix).

    Attributes
    ----------
    t_s : float
        Sample time (s); the position and velocity are those of ``t_s - latency_s``.
    fix_type : int
        MAVLink GPS_FIX_TYPE: 1 no fix, 3 3-D fix.
    satellites_visible : int
    lat_deg, lon_deg : float
        Latitude and longitude (deg).
    alt_m : float
        Altitude (m AMSL).
    position_ned_m : ndarray (3,)
        The same position in NED about home (m).
    velocity_ned_mps : ndarray (3,)
        Velocity in NED (m/s).
    hdop, vdop : float
        Dilutions of precision.
    h_acc_m, v_acc_m, s_acc_mps : float
        One-sigma horizontal and vertical position accuracy (m) and speed accuracy (m/s).
    """
    t_s: float
    fix_type: int
    satellites_visible: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    position_ned_m: np.ndarray
    velocity_ned_mps: np.ndarray
    hdop: float
    vdop: float
    h_acc_m: float
    v_acc_m: float
    s_acc_mps: float


class Gps(Sensor):
    """GPS receiver (see the module notes).

    Parameters
    ----------
    params : GpsParams
    seed : int
    home : (lat_deg, lon_deg, alt_m)
        The NED origin's geodetic position (default: ArduPilot SITL's, ``sitl.geodesy.DEFAULT_HOME``).
    """

    def __init__(self, params: GpsParams = GpsParams(), seed: int = 0, home=DEFAULT_HOME):
        self.params = params
        self.earth = FlatEarth(*home)
        p = params
        self._sigma = np.array([p.horizontal_sigma_m, p.horizontal_sigma_m, p.vertical_sigma_m])
        self._acc = (math.sqrt(2.0) * p.horizontal_sigma_m, p.vertical_sigma_m, p.velocity_sigma_mps)
        self._latency_us = time_us(float(p.latency_s))
        #: the truth's history (see :mod:`sitl.sensors.kernels`: rows of time (us), NED position and
        #: velocity; ``history_meta`` the first row and the count), shared with the sensors' tick
        self.history = np.zeros((_HISTORY_ROWS, 7))
        self.history_meta = np.zeros(2, dtype=np.int64)
        self._delayed_pv = np.zeros(6)
        #: False: the receiver has lost the sky (a fault or a test): its readings have no fix and no
        #: satellites until it is set True again; the error process runs on meanwhile
        self.enabled = True
        super().__init__(p.rate_hz, seed)

    @property
    def latency_us(self) -> int:
        """The latency (us)."""
        return self._latency_us

    def _restart(self):
        self.error_ned_m = self._sigma * self.rng.standard_normal(3)        # stationary start
        self.clear_history()
        self._first_us: int | None = None

    # ------------------------------------------------------------ the truth's history
    def clear_history(self) -> None:
        """Forget the truth recorded (the state was set from outside: no interpolation across the jump)."""
        self.history_meta[:] = 0

    def grow_history(self) -> None:
        """Twice the history's rows, the entries kept (in place of a full history)."""
        h, (start, n) = self.history, self.history_meta.tolist()
        grown = np.zeros((2 * h.shape[0], 7))
        grown[:n] = h[start:start + n]
        self.history = grown
        self.history_meta[0] = 0

    def record(self, t, position_ned_m, velocity_ned_mps) -> None:
        """Store the truth at ``t`` (float s or integer us) for the latency (``sample`` and ``poll``
        do it themselves): an earlier time than the last clears the history (a new run), the same
        time replaces its entry."""
        if self.history_meta[1] >= self.history.shape[0]:
            self.grow_history()
        gps_record(time_us(t), np.asarray(position_ned_m, dtype=float), np.asarray(velocity_ned_mps, dtype=float),
                   self.history, self.history_meta, self._latency_us)

    def _delayed(self, t_us: int):
        """Position and velocity at ``t_us - latency`` interpolated in the history (clamped to its ends;
        views of one scratch array)."""
        out = self._delayed_pv
        gps_delayed(t_us, self.history, self.history_meta, self._latency_us, out)
        return out[0:3], out[3:6]

    def poll(self, t, position_ned_m, velocity_ned_mps):
        """Record the truth at ``t``, and ``sample`` if a reading is due (else None)."""
        if time_us(t) < self.next_due_us:
            self.record(t, position_ned_m, velocity_ned_mps)
            return None
        return self.sample(t, position_ned_m, velocity_ned_mps)

    # ------------------------------------------------------------ sampling
    def sample(self, t, position_ned_m, velocity_ned_mps) -> GpsReading:
        """Record the truth at ``t`` (float s or integer us) and take a reading (of the truth
        ``latency_s`` earlier)."""
        t_us = time_us(t)
        self.record(t_us, position_ned_m, velocity_ned_mps)
        return self.read(t_us)

    def read(self, t_us: int, delayed=None) -> GpsReading:
        """Take a reading of the truth recorded (:meth:`sample` without the record).

        Parameters
        ----------
        t_us : int
            The reading's time (us).
        delayed : ndarray (6,), optional
            The truth of ``latency_s`` before ``t_us``, NED position (m) and velocity (m/s), when the
            caller has it from the history already (the sensors' compiled tick); None: interpolated
            here.
        """
        p = self.params
        t_s, dt = self._step(t_us)
        if self._first_us is None:
            self._first_us = t_us
        w = self.normals.take(6)
        if dt > 0.0:
            a = math.exp(-dt / p.time_constant_s)
            self.error_ned_m = a * self.error_ned_m + self._sigma * math.sqrt(1.0 - a * a) * w[:3]
        since = (t_us - self._first_us) / US_PER_S
        if not self.enabled:
            nan3 = np.full(3, math.nan)
            return GpsReading(t_s, FIX_NONE, 0, math.nan, math.nan, math.nan, nan3, nan3.copy(),
                              99.99, 99.99, math.inf, math.inf, math.inf)
        if since < p.time_to_fix_s:
            sats = int(p.satellites * since / p.time_to_fix_s)
            nan3 = np.full(3, math.nan)
            return GpsReading(t_s, FIX_NONE, sats, math.nan, math.nan, math.nan, nan3, nan3.copy(),
                              99.99, 99.99, math.inf, math.inf, math.inf)
        if delayed is None:
            pos, vel = self._delayed(t_us)
        else:
            pos, vel = delayed[0:3], delayed[3:6]
        pos = pos + self.error_ned_m
        vel = vel + p.velocity_sigma_mps * w[3:]
        lat, lon, alt = self.earth.to_geodetic(float(pos[0]), float(pos[1]), float(pos[2]))
        return GpsReading(t_s, FIX_3D, p.satellites, lat, lon, alt, pos, vel, p.hdop, p.vdop, *self._acc)
