"""Wind: steady wind, a discrete "1-cosine" gust and Dryden turbulence.

The wind is the velocity of the *air* in NED (m/s); the vehicle's aerodynamics
use the air-relative velocity ``v_air = v_ground - wind``.

Components
----------
**Steady wind** ``steady_ned_mps``: constant in time and space.

**Discrete gust** (``gust_start_s``, ``gust_duration_s`` = T,
``gust_amplitude_ned_mps`` = A, ``gust_shape``), with ``t' = t - gust_start_s``:

* ``"full"`` (default): ``A/2 (1 - cos(2 pi t'/T))`` for ``0 <= t' <= T``, zero
  outside: the gust rises to ``A`` at ``t' = T/2`` and is gone at ``t' = T``.
  (This is the MIL-F-8785C shape with gust length ``d_m = T/2`` followed by its
  mirror image, the usual "1-cos" disturbance of gust-response tests.)
* ``"ramp"``: MIL-F-8785C sec. 3.7.4 literally: ``A/2 (1 - cos(pi t'/T))`` for
  ``0 <= t' <= T`` and ``A`` afterwards (builds up over ``d_m = V T`` and holds).

The standard defines the gust in distance ``x`` with length ``d_m``; here it is
given in time directly (``T = d_m / V``).

**Dryden turbulence** (MIL-F-8785C, low-altitude model, ``h`` in ft clamped to
10..1000 ft)::

    L_w = h,  L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = 0.1 W20,  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
    W20 = 15 / 30 / 45 kt for light / moderate / severe

or, with ``sigma_mps`` given instead of ``turbulence``, ``sigma_u = sigma_v =
sigma_w = sigma_mps`` with the same length scales.  One-sided spectra in
temporal frequency ``omega = V Omega`` (rad/s), ``tau = L / V``::

    Phi_u(omega) = sigma_u^2 (2 tau / pi) / (1 + (tau omega)^2)
    Phi_v(omega) = sigma_v^2 (tau / pi) (1 + 3 (tau omega)^2) / (1 + (tau omega)^2)^2

(``Phi_w`` like ``Phi_v``).  Shaping filters driven by unit-intensity white
noise: ``H_u = sigma sqrt(2 tau) / (1 + tau s)``, ``H_v,w = sigma sqrt(tau)
(1 + sqrt(3) tau s) / (1 + tau s)^2``.  They are discretised *exactly*
(state transition ``exp(A dt)`` and the exact process-noise covariance by Van
Loan's method), started from their stationary distribution, and driven by
seeded Gaussian noise (``numpy.random.RandomState``, whose stream is frozen
across numpy versions).  The series is sampled on a uniform grid (default
``dt = 0.01 s``) and linearly interpolated by :func:`wind_ned`.  Equal seeds
give equal series; a longer series from the same seed begins with the shorter
one (so a table can be extended by regenerating it).

Simplifications (named)
-----------------------
* Turbulence is generated in NED axes, not body axes: ``u`` along the
  horizontal direction of the steady wind (north when calm), ``v`` horizontal
  and perpendicular to it, ``w`` down.  Turbulence angular rates (p_g, q_g,
  r_g) are not modelled; the wind field is uniform over the airframe.
* Frozen field in *time*: the spatial spectra are converted to time with the
  constant nominal ``airspeed_mps``, not with the actual airspeed, so the
  series does not depend on the trajectory (the plant stays a pure function of
  time and state).  Near hover the true encounter frequency is lower.
* Length scales and intensities are taken at one nominal altitude
  (``turbulence_altitude_m``), not at the current altitude; the positions
  passed to :func:`wind_ned` are currently unused (no shear, uniform field).
* Beyond the generated duration the table repeats periodically (one jump per
  period); generate at least the scenario's length.

Packed layout (``Wind.packed()`` -> ``(wrow, turb_t0, turb_dt, turb_table)``)
-----------------------------------------------------------------------------
``wrow`` float64[10]:

====  ================================  =====
 idx  quantity                          unit
====  ================================  =====
 0-2  steady wind N, E, D               m/s
  3   gust start                        s
  4   gust duration                     s
 5-7  gust amplitude N, E, D            m/s
  8   gust shape (0 = full, 1 = ramp)   -
  9   turbulence on (1) or off (0)      -
====  ================================  =====

``turb_table`` float64[n, 3]: turbulence N, E, D at ``turb_t0 + k turb_dt``
(``n >= 2``; all zeros when turbulence is off).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from sitl._jit import njit
from sitl.physics.params import finite, length, nonnegative, positive, TomlParams

__all__ = [
    "WindParams", "Wind", "wind_ned", "DrydenScales", "dryden_scales", "dryden_psd_hz",
    "dryden_series", "W_ROW_SIZE", "TURBULENCE_W20_KT",
]

W_ROW_SIZE = 10
KNOT = 0.514444
FT = 0.3048
#: MIL-F-8785C wind speed at 20 ft for the low-altitude intensities, knots.
TURBULENCE_W20_KT = {"none": 0.0, "light": 15.0, "moderate": 30.0, "severe": 45.0}
_GUST_SHAPES = {"full": 0.0, "ramp": 1.0}


def _vec3(v):
    return length(3)(v) or finite(v)


@dataclass(frozen=True)
class WindParams(TomlParams):
    """Wind specification (every field optional; the default is calm air)."""

    TOML_TABLE = "wind"
    #: plausible physical range of each key (inclusive; see sitl.physics.params, listed in docs/sitl.md)
    BOUNDS = {
        "steady_ned_mps": (-50.0, 50.0),        # each component: a storm is 25-30 m/s
        "gust_start_s": (0.0, 1e6),
        "gust_duration_s": (0.1, 3600.0),       # a 1-cos gust shorter than 0.1 s is a step
        "gust_amplitude_ned_mps": (-50.0, 50.0),
        "sigma_mps": (0.0, 10.0),               # MIL-F-8785C severe, low altitude: 2-5 m/s
        "turbulence_altitude_m": (0.5, 1000.0),
        "airspeed_mps": (1.0, 100.0),
        "seed": (0, 2 ** 63 - 1),
        "turbulence_dt_s": (1e-4, 1.0),
    }

    steady_ned_mps: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0), metadata={"check": _vec3})
    gust_start_s: float = field(default=0.0, metadata={"check": nonnegative})
    gust_duration_s: float = field(default=1.0, metadata={"check": positive})
    gust_amplitude_ned_mps: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0),
                                                               metadata={"check": _vec3})
    gust_shape: str = "full"
    turbulence: str = "none"
    sigma_mps: float | None = field(default=None, metadata={"check": nonnegative})
    turbulence_altitude_m: float = field(default=20.0, metadata={"check": positive})
    airspeed_mps: float = field(default=13.0, metadata={"check": positive})
    seed: int = field(default=0, metadata={"check": nonnegative})
    turbulence_dt_s: float = field(default=0.01, metadata={"check": positive})

    def validate(self):
        """Cross-field checks, called by :func:`sitl.physics.params.build`."""
        if self.gust_shape not in _GUST_SHAPES:
            return "gust_shape", "one of " + ", ".join(repr(k) for k in _GUST_SHAPES)
        if self.turbulence not in TURBULENCE_W20_KT:
            return "turbulence", "one of " + ", ".join(repr(k) for k in TURBULENCE_W20_KT)
        if self.sigma_mps is not None and self.turbulence != "none":
            return "sigma_mps", "either turbulence or sigma_mps, not both"
        return None

    @property
    def turbulence_on(self) -> bool:
        """True if any turbulence intensity is non-zero."""
        if self.sigma_mps is not None:
            return self.sigma_mps > 0.0
        return self.turbulence != "none"



# ---------------------------------------------------------------- Dryden
class DrydenScales(NamedTuple):
    """Turbulence intensities (m/s) and length scales (m) of the three components."""

    sigma_u: float
    sigma_v: float
    sigma_w: float
    L_u: float
    L_v: float
    L_w: float


def dryden_scales(p: WindParams) -> DrydenScales:
    """MIL-F-8785C low-altitude intensities and scales at ``p.turbulence_altitude_m``."""
    h = min(max(p.turbulence_altitude_m / FT, 10.0), 1000.0)  # ft
    base = 0.177 + 0.000823 * h
    l_w = h * FT
    l_u = h / base ** 1.2 * FT
    if p.sigma_mps is not None:
        s = float(p.sigma_mps)
        return DrydenScales(s, s, s, l_u, l_u, l_w)
    s_w = 0.1 * TURBULENCE_W20_KT[p.turbulence] * KNOT
    s_u = s_w / base ** 0.4
    return DrydenScales(s_u, s_u, s_w, l_u, l_u, l_w)


def dryden_psd_hz(f_hz, sigma: float, length_m: float, airspeed_mps: float, kind: str):
    """One-sided Dryden PSD in (m/s)^2/Hz at temporal frequency ``f_hz``.

    ``kind`` is ``"u"`` (longitudinal, first order) or ``"v"``/``"w"``.
    It integrates to ``sigma^2`` over ``f in [0, inf)``.
    """
    tau = length_m / airspeed_mps
    x2 = (2.0 * np.pi * np.asarray(f_hz, dtype=float) * tau) ** 2
    if kind == "u":
        return 4.0 * sigma ** 2 * tau / (1.0 + x2)
    return 2.0 * sigma ** 2 * tau * (1.0 + 3.0 * x2) / (1.0 + x2) ** 2


def _shaping_filter(sigma: float, length_m: float, airspeed_mps: float, kind: str):
    """Continuous state space ``(A, B, C)`` of the shaping filter (unit-intensity input)."""
    tau = length_m / airspeed_mps
    if kind == "u":
        return (np.array([[-1.0 / tau]]), np.array([[sigma * math.sqrt(2.0 / tau)]]), np.array([[1.0]]))
    a = np.array([[0.0, 1.0], [-1.0 / tau ** 2, -2.0 / tau]])
    b = np.array([[0.0], [1.0]])
    c = np.array([[sigma * tau ** -1.5, sigma * math.sqrt(3.0) / math.sqrt(tau)]])
    return a, b, c


def _discretise(a, b, dt):
    """Exact discretisation: ``Phi = exp(A dt)``, ``Qd = int_0^dt e^{As} B B^T e^{A^T s} ds`` (Van Loan)."""
    from scipy.linalg import expm

    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a
    m[:n, n:] = b @ b.T
    m[n:, n:] = a.T
    e = expm(m * dt)
    phi = e[n:, n:].T
    qd = phi @ e[:n, n:]
    return phi, 0.5 * (qd + qd.T)


def _sqrtm_psd(q):
    w, v = np.linalg.eigh(0.5 * (q + q.T))
    return v @ np.diag(np.sqrt(np.clip(w, 0.0, None)))


@njit
def _propagate(phi, g, c, x0, noise, out, col):
    n = x0.shape[0]
    x = x0.copy()
    tmp = np.zeros(n)
    for k in range(out.shape[0]):
        y = 0.0
        for i in range(n):
            y += c[0, i] * x[i]
        out[k, col] = y
        if k < noise.shape[0]:
            for i in range(n):
                s = 0.0
                for j in range(n):
                    s += phi[i, j] * x[j] + g[i, j] * noise[k, j]
                tmp[i] = s
            for i in range(n):
                x[i] = tmp[i]


def dryden_series(scales: DrydenScales, airspeed_mps: float, dt_s: float, n: int, seed: int) -> np.ndarray:
    """Stationary Dryden samples ``u, v, w`` (columns) at ``k * dt_s``, ``k < n``.

    Noise layout: 5 normals for the stationary initial states (u: 1, v: 2,
    w: 2), then 5 per step, drawn in that order from ``RandomState(seed)``.
    """
    from scipy.linalg import solve_continuous_lyapunov

    n = max(int(n), 2)
    rng = np.random.RandomState(seed)
    init = rng.standard_normal(5)
    noise = rng.standard_normal((n - 1, 5))
    out = np.zeros((n, 3))
    specs = (("u", scales.sigma_u, scales.L_u, slice(0, 1)),
             ("v", scales.sigma_v, scales.L_v, slice(1, 3)),
             ("w", scales.sigma_w, scales.L_w, slice(3, 5)))
    for col, (kind, sigma, length_m, cols) in enumerate(specs):
        if sigma <= 0.0:
            continue
        a, b, c = _shaping_filter(sigma, length_m, airspeed_mps, kind)
        p_stat = solve_continuous_lyapunov(a, -b @ b.T)
        var = float((c @ p_stat @ c.T)[0, 0])
        if not abs(var - sigma ** 2) <= 1e-9 * sigma ** 2:  # pragma: no cover - derivation guard
            raise AssertionError(f"Dryden {kind} filter variance {var} != sigma^2 {sigma ** 2}")
        phi, qd = _discretise(a, b, dt_s)
        g = np.ascontiguousarray(_sqrtm_psd(qd))
        x0 = _sqrtm_psd(p_stat) @ init[cols]
        _propagate(np.ascontiguousarray(phi), g, np.ascontiguousarray(c), np.ascontiguousarray(x0),
                   np.ascontiguousarray(noise[:, cols]), out, col)
    return out


# ---------------------------------------------------------------- kernel
@njit(borrow=True, inline="always")
def wind_ned(t_s, north_m, east_m, down_m, wrow, turb_t0, turb_dt, turb_table):
    """Velocity of the air in NED (m/s) at time ``t_s``: steady + gust + turbulence.

    Positions are accepted for a future spatial model and are unused now.
    Returns ``(wn, we, wd)``.
    """
    wn = wrow[0]
    we = wrow[1]
    wd = wrow[2]
    dur = wrow[4]
    tp = t_s - wrow[3]
    if tp > 0.0 and dur > 0.0:
        g = 0.0
        if wrow[8] == 0.0:
            if tp < dur:
                g = 0.5 * (1.0 - math.cos(2.0 * math.pi * tp / dur))
        else:
            g = 0.5 * (1.0 - math.cos(math.pi * tp / dur)) if tp < dur else 1.0
        wn += g * wrow[5]
        we += g * wrow[6]
        wd += g * wrow[7]
    n = turb_table.shape[0]
    if wrow[9] != 0.0 and n >= 2:         # (a calm table is all zeros: nothing to interpolate)
        s = (t_s - turb_t0) / turb_dt
        span = n - 1.0
        if s < 0.0 or s >= span:
            s = s - span * math.floor(s / span)
        i = int(s)
        if i >= n - 1:
            i = n - 2
        f = s - i
        wn += turb_table[i, 0] + f * (turb_table[i + 1, 0] - turb_table[i, 0])
        we += turb_table[i, 1] + f * (turb_table[i + 1, 1] - turb_table[i, 1])
        wd += turb_table[i, 2] + f * (turb_table[i + 1, 2] - turb_table[i, 2])
    return wn, we, wd


# ---------------------------------------------------------------- builder
class Wind:
    """A wind field ready for the kernel: parameters plus the pre-generated turbulence table.

    Build with :meth:`from_params` (or :meth:`from_toml`); pass
    :meth:`packed` to :func:`wind_ned`; :meth:`at` evaluates from Python.
    """

    def __init__(self, params: WindParams, wrow: np.ndarray, t0: float, dt: float, table: np.ndarray):
        self.params = params
        self.wrow = wrow
        self.t0 = float(t0)
        self.dt = float(dt)
        self.table = table

    @classmethod
    def from_params(cls, p: WindParams, duration_s: float = 600.0, dt_s: float | None = None) -> "Wind":
        """Generate the turbulence table for ``[0, duration_s]`` (sampled every ``dt_s``)."""
        dt = float(p.turbulence_dt_s if dt_s is None else dt_s)
        wrow = np.zeros(W_ROW_SIZE)
        wrow[0:3] = p.steady_ned_mps
        wrow[3] = p.gust_start_s
        wrow[4] = p.gust_duration_s
        wrow[5:8] = p.gust_amplitude_ned_mps
        wrow[8] = _GUST_SHAPES[p.gust_shape]
        if p.turbulence_on:
            n = int(math.ceil(float(duration_s) / dt)) + 2
            uvw = dryden_series(dryden_scales(p), p.airspeed_mps, dt, n, p.seed)
            psi = math.atan2(p.steady_ned_mps[1], p.steady_ned_mps[0]) if (
                p.steady_ned_mps[0] != 0.0 or p.steady_ned_mps[1] != 0.0) else 0.0
            cs, sn = math.cos(psi), math.sin(psi)
            table = np.empty_like(uvw)
            table[:, 0] = cs * uvw[:, 0] - sn * uvw[:, 1]
            table[:, 1] = sn * uvw[:, 0] + cs * uvw[:, 1]
            table[:, 2] = uvw[:, 2]
            wrow[9] = 1.0
        else:
            table = np.zeros((2, 3))
        return cls(p, wrow, 0.0, dt, np.ascontiguousarray(table))

    @classmethod
    def calm(cls) -> "Wind":
        """No wind at all."""
        return cls.from_params(WindParams(), 0.0)

    @classmethod
    def from_toml(cls, path: str | Path, duration_s: float = 600.0, table: str | None = "wind") -> "Wind":
        """Read the wind table of a TOML file and generate the series."""
        return cls.from_params(WindParams.from_toml(path, table), duration_s)

    @property
    def duration_s(self) -> float:
        """Time span covered by the turbulence table before it repeats."""
        return (self.table.shape[0] - 1) * self.dt

    def extended(self, duration_s: float) -> "Wind":
        """Same wind over a longer span (the common part is identical)."""
        return Wind.from_params(self.params, duration_s, self.dt)

    def packed(self):
        """``(wrow, turb_t0, turb_dt, turb_table)`` for :func:`wind_ned`."""
        return self.wrow, self.t0, self.dt, self.table

    def at(self, t_s: float, ned_m=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Air velocity in NED at time ``t_s`` as a length-3 array."""
        return np.array(wind_ned(float(t_s), float(ned_m[0]), float(ned_m[1]), float(ned_m[2]),
                                 self.wrow, self.t0, self.dt, self.table))
