"""Brushless DC motor: the DC-motor model of the thesis, eq. (7).

States are the winding current ``I`` (A) and the rotor speed ``Omega`` (rad/s)::

    dI/dt     = (V - R I - K_e Omega) / L
    dOmega/dt = (K_t I - Q_friction(Omega) - Q_load) / J

with the friction torque

    Q_friction(Omega) = B Omega + K_t I0 tanh(Omega / omega_eps)

Modelling choices (documented here once, referred to elsewhere)
---------------------------------------------------------------
* **Constants from Kv.**  Hobby motors are specified by ``Kv`` in rpm/V.  In SI
  units the back-EMF constant and the torque constant of an ideal (loss-free
  commutation) machine are equal by power balance,
  ``K_e = K_t = 60 / (2 pi Kv)`` in V s/rad = N m/A.
* **No-load current.**  MotoCalc/QPROP data give a no-load current ``I0`` that
  lumps bearing, windage, hysteresis and eddy losses.  It is applied as a
  friction torque ``K_t I0`` that opposes the rotation.  Its sign is smoothed
  with ``tanh(Omega / omega_eps)`` so that it is exactly zero at rest, odd in
  ``Omega`` and differentiable (no chattering, a well-defined Jacobian).
  ``omega_eps`` (``friction_smoothing_radps``, default 5 rad/s ~ 48 rpm) is far
  below any operating speed, where ``tanh`` is 1 to machine precision.
* **Viscous friction** ``B`` (``friction_Nms``) is the speed-proportional part
  that the sources do not give; the motor files carry a small estimate.
* **Inertia.**  ``rotor_inertia_kgm2`` is the motor's rotor (bell and magnets)
  alone; the vehicle adds the propeller's inertia (:meth:`MotorParams.with_added_inertia`).
* **Shaft torque and reaction.**  :func:`motor_rates` returns
  ``shaft_torque = K_t I - Q_friction``, the net torque the motor exerts on the
  rotor about its spin axis.  Electromagnetic torque and bearing friction both
  act between rotor and stator, so the airframe (stator) feels ``-shaft_torque``.
* **Applied voltage.**  ``voltage_V`` is the mean phase-to-phase voltage the ESC
  applies (see :func:`sitl.physics.battery.esc`).  ``V = 0`` means shorted windings, which
  brake a spinning rotor through the back-EMF current ``-K_e Omega / R``.  A real
  ESC at zero throttle may instead freewheel (open bridge); that is not modelled.
* **Stiffness.**  The electrical time constant ``L/R`` is a fraction of a
  millisecond, so explicit integration of ``I`` at the body's step is unstable
  (explicit RK4 needs ``R dt / L < 2.785``).  The current equation is linear in
  ``I`` at frozen ``Omega`` and ``V``: ``dI/dt = -c I + (V - K_e Omega)/L`` with
  ``c = R/L`` (:func:`current_decay_rate`), so an exponential integrator treats
  ``-c I`` exactly; :func:`current_step_exact` is the exponential-Euler step.

Packed row layout (``pack_motor``), float64
-------------------------------------------
====  =========================  =========
 idx  quantity                   unit
====  =========================  =========
  0   R  resistance              ohm
  1   L  inductance              H
  2   K  = K_e = K_t             V s/rad
  3   I0 no-load current         A
  4   J  rotor inertia           kg m^2
  5   B  viscous friction        N m s
  6   omega_eps friction smooth  rad/s
  7   max_current                A (telemetry/limits only)
  8   R/L current decay rate     1/s
  9   1/L                        1/H
 10   1/J                        1/(kg m^2)
====  =========================  =========
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from sitl._jit import njit
from sitl.physics.params import nonnegative, positive, TomlParams

__all__ = [
    "MotorParams", "pack_motor", "motor_rates", "current_decay_rate", "current_step_exact",
    "steady_state", "kv_to_k", "load_motor", "MOTOR_ROW_SIZE",
    "M_R", "M_L", "M_K", "M_I0", "M_J", "M_B", "M_EPS", "M_IMAX", "M_DECAY", "M_INV_L", "M_INV_J",
]

M_R, M_L, M_K, M_I0, M_J, M_B, M_EPS, M_IMAX, M_DECAY, M_INV_L, M_INV_J = range(11)
#: beyond this argument math.tanh returns exactly +-1.0 (1 - tanh z = 2 e^(-2z) < 2^-54 from z ~ 19.4)
TANH_ONE = 20.0
MOTOR_ROW_SIZE = 11


def kv_to_k(kv_rpm_per_V: float) -> float:
    """Back-EMF / torque constant ``K_e = K_t = 60 / (2 pi Kv)`` in V s/rad (= N m/A)."""
    return 60.0 / (2.0 * math.pi * kv_rpm_per_V)


@dataclass(frozen=True)
class MotorParams(TomlParams):
    """Brushless DC motor constants (eq. 7).

    Build from TOML with :meth:`from_toml` / :meth:`from_dict`; every field is
    checked and an error names the file and the key.
    """

    TOML_TABLE = "motor"
    #: plausible physical range of each key (inclusive; see sitl.physics.params, listed in docs/sitl.md)
    BOUNDS = {
        "resistance_ohm": (1e-4, 10.0),         # line-to-line, large outrunners .. micro motors
        "inductance_H": (1e-8, 1e-2),
        "kv_rpm_per_V": (10.0, 30000.0),        # 50 kg lifters ~100 rpm/V, micro quads ~20000
        "no_load_current_A": (0.0, 50.0),
        "rotor_inertia_kgm2": (1e-9, 0.1),
        "friction_Nms": (0.0, 0.01),
        "max_current_A": (0.1, 500.0),
        "friction_smoothing_radps": (0.01, 100.0),
    }

    resistance_ohm: float = field(metadata={"check": positive, "doc": "winding resistance R, ohm"})
    inductance_H: float = field(metadata={"check": positive, "doc": "winding inductance L, H"})
    kv_rpm_per_V: float = field(metadata={"check": positive, "doc": "speed constant Kv, rpm/V"})
    no_load_current_A: float = field(metadata={"check": nonnegative, "doc": "no-load current I0, A"})
    rotor_inertia_kgm2: float = field(metadata={"check": positive, "doc": "rotor inertia J, kg m^2"})
    friction_Nms: float = field(metadata={"check": nonnegative, "doc": "viscous friction B, N m s"})
    max_current_A: float = field(metadata={"check": positive, "doc": "rated max current, A"})
    friction_smoothing_radps: float = field(default=5.0, metadata={"check": positive})
    name: str = ""

    # ------------------------------------------------------------ derived
    @property
    def k_Vs_per_rad(self) -> float:
        """``K_e = K_t`` in SI (V s/rad = N m/A)."""
        return kv_to_k(self.kv_rpm_per_V)

    @property
    def electrical_time_constant_s(self) -> float:
        """``L / R`` in seconds."""
        return self.inductance_H / self.resistance_ohm

    def with_added_inertia(self, inertia_kgm2: float) -> "MotorParams":
        """Copy with ``inertia_kgm2`` (the propeller's) added to the rotor inertia."""
        return dataclasses.replace(self, rotor_inertia_kgm2=self.rotor_inertia_kgm2 + float(inertia_kgm2))

    # ------------------------------------------------------------ loading


def load_motor(path: str | Path, table: str | None = "motor") -> MotorParams:
    """:meth:`MotorParams.from_toml`: a motor file (``params/motors/*.toml``, table ``[motor]``)."""
    return MotorParams.from_toml(path, table)


def pack_motor(params: MotorParams, extra_inertia_kgm2: float = 0.0) -> np.ndarray:
    """Row of floats read by the kernels (layout in the module docstring).

    ``extra_inertia_kgm2`` (the propeller's) is added to the rotor inertia.
    """
    p = params.with_added_inertia(extra_inertia_kgm2) if extra_inertia_kgm2 else params
    row = np.zeros(MOTOR_ROW_SIZE)
    row[M_R] = p.resistance_ohm
    row[M_L] = p.inductance_H
    row[M_K] = p.k_Vs_per_rad
    row[M_I0] = p.no_load_current_A
    row[M_J] = p.rotor_inertia_kgm2
    row[M_B] = p.friction_Nms
    row[M_EPS] = p.friction_smoothing_radps
    row[M_IMAX] = p.max_current_A
    row[M_DECAY] = p.resistance_ohm / p.inductance_H
    row[M_INV_L] = 1.0 / p.inductance_H
    row[M_INV_J] = 1.0 / p.rotor_inertia_kgm2
    return row


def current_decay_rate(params) -> float:
    """``R / L`` (1/s): the stiff linear decay of the current, ``dI/dt = -(R/L) I + ...``.

    Accepts :class:`MotorParams` or a packed row.
    """
    if isinstance(params, MotorParams):
        return params.resistance_ohm / params.inductance_H
    row = np.asarray(params, dtype=float)
    return float(row[M_R] / row[M_L])


# ---------------------------------------------------------------- kernels
@njit(borrow=True, inline="always")
def friction_torque(omega_radps, row):
    """Friction torque ``B Omega + K_t I0 tanh(Omega / omega_eps)`` (N m) at rotor speed ``omega_radps``.

    The one copy of the formula (the plant's motor rates, trim, :func:`steady_state`)."""
    z = omega_radps / row[M_EPS]
    # tanh is exactly +-1.0 in double precision beyond |z| ~ 19.4: skip the libm call at speed
    th = 1.0 if z > TANH_ONE else (-1.0 if z < -TANH_ONE else math.tanh(z))
    return row[M_B] * omega_radps + row[M_K] * row[M_I0] * th


@njit(borrow=True)
def motor_rates(current_A, omega_radps, voltage_V, load_torque_Nm, row):
    """Right-hand side of eq. (7).

    Parameters
    ----------
    current_A, omega_radps : float
        States: winding current (A) and rotor speed (rad/s, positive in the
        motor's spin direction).
    voltage_V : float
        Applied (ESC output) voltage, V.
    load_torque_Nm : float
        Aerodynamic torque of the propeller opposing the rotation, N m.
    row : ndarray
        :func:`pack_motor` row.

    Returns
    -------
    (dI_dt, dOmega_dt, shaft_torque_Nm)
        ``shaft_torque = K_t I - B Omega - K_t I0 tanh(Omega/omega_eps)``; the
        airframe feels ``-shaft_torque`` about the spin axis.
    """
    r = row[M_R]
    k = row[M_K]
    # (multiplications by the packed 1/L, 1/J: the plant calls this for every rotor at every stage)
    di = (voltage_V - r * current_A - k * omega_radps) * row[M_INV_L]
    friction = friction_torque(omega_radps, row)
    shaft = k * current_A - friction
    dw = (shaft - load_torque_Nm) * row[M_INV_J]
    return di, dw, shaft


@njit(borrow=True)
def current_step_exact(current_A, omega_radps, voltage_V, dt_s, row):
    """Exponential-Euler step of the current with ``Omega`` and ``V`` frozen.

    ``I(t+dt) = I_ss + (I - I_ss) exp(-R dt / L)``, ``I_ss = (V - K_e Omega) / R``.
    Exact for the linear current equation; unconditionally stable.
    """
    i_ss = (voltage_V - row[M_K] * omega_radps) / row[M_R]
    return i_ss + (current_A - i_ss) * math.exp(-row[M_DECAY] * dt_s)


# ---------------------------------------------------------------- steady state
def steady_state(voltage_V: float, load_torque_fn: Callable[[float], float], params) -> tuple[float, float]:
    """Steady operating point of the motor at constant voltage.

    Solves ``0 = V - R I - K Omega`` and ``0 = K I - Q_friction(Omega) - Q_load(Omega)``
    for ``Omega`` (bracketing root search; the residual is decreasing in
    ``Omega`` for a non-decreasing load such as ``k Omega^2``).

    Parameters
    ----------
    voltage_V : float
        Applied voltage.
    load_torque_fn : callable
        ``Q_load(omega_radps) -> N m``.
    params : MotorParams or packed row

    Returns
    -------
    (omega_radps, current_A)
    """
    from scipy.optimize import brentq

    row = pack_motor(params) if isinstance(params, MotorParams) else np.asarray(params, dtype=float)
    r, k = row[M_R], row[M_K]

    def resid(w):
        i = (voltage_V - k * w) / r
        return k * i - friction_torque(w, row) - float(load_torque_fn(w))

    w_free = voltage_V / k
    lo, hi = min(0.0, w_free) - 1.0, max(0.0, w_free) + 1.0
    for _ in range(200):
        flo, fhi = resid(lo), resid(hi)
        if flo >= 0.0 >= fhi:
            break
        if flo < 0.0:
            lo -= 2.0 * (hi - lo)
        if fhi > 0.0:
            hi += 2.0 * (hi - lo)
    else:  # pragma: no cover - only with pathological load functions
        raise RuntimeError("steady_state: could not bracket the operating point")
    w = brentq(resid, lo, hi, xtol=1e-12, rtol=1e-15, maxiter=200)
    return float(w), float((voltage_V - k * w) / r)
