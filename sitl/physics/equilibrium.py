"""Steady operating points of the plant: which rotors lift, a rotor's steady speed, current and
voltage for a thrust, and static hover and cruise states with the inputs that hold them.

These are static balances (no moment trim): :mod:`autopilot.design.trim` solves the full problem.
They are the starting points of trims, demos and tests.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from sitl.physics import motor as _motor
from sitl.physics import propeller as _prop
from sitl.physics.atmosphere import isa
from sitl.physics.params import ParamError
from sitl.physics.rigid_body import quat_from_euler, quat_to_dcm
from sitl.physics.vehicle import Vehicle

__all__ = ["lift_rotors", "rotor_steady_state", "hover_state_and_inputs", "cruise_state_and_inputs", "check_hover",
           "full_voltage_V", "max_static_thrust_N", "OMEGA_SEARCH_RADPS"]


def lift_rotors(vehicle: Vehicle, pitch_deg: float | None = None) -> list[int]:
    """Rotors whose thrust points up (within 25 deg) in the axial-flight (hover) attitude."""
    pitch = vehicle.params.ground.rest_pitch_deg if pitch_deg is None else pitch_deg
    R = quat_to_dcm(*quat_from_euler(0.0, math.radians(pitch), 0.0))
    up = []
    for k, rot in enumerate(vehicle.params.rotors):
        a = R @ (np.asarray(rot.axis, float) / np.linalg.norm(rot.axis))
        if -a[2] > math.cos(math.radians(25)):
            up.append(k)
    return up


#: the rotor speeds searched for a steady operating point, rad/s (3000 rad/s: 29000 rpm)
OMEGA_SEARCH_RADPS = (1.0, 3000.0)


def full_voltage_V(vehicle: Vehicle) -> float:
    """The pack's open-circuit voltage when full (V): no rotor can be driven harder."""
    b = vehicle.params.battery
    return b.cells_series * b.ocv_V_per_cell[-1]


def max_static_thrust_N(vehicle: Vehicle, k: int, rho: float = 1.225) -> float:
    """Thrust of rotor ``k`` in still air at :func:`full_voltage_V` (its motor and propeller at their
    steady state; the pack's sag under load not counted, so no rotor gives more)."""
    pk = vehicle._model[2][k]
    mrow = vehicle._model[3][k]
    omega, _ = _motor.steady_state(full_voltage_V(vehicle),
                                   lambda w: -_prop.prop_loads(w, 0.0, 0.0, 0.0, rho, pk)[3], mrow)
    return float(_prop.prop_loads(omega, 0.0, 0.0, 0.0, rho, pk)[0])


def check_hover(vehicle: Vehicle, rho: float = 1.225) -> None:
    """Refuse a vehicle whose lift rotors (:func:`lift_rotors`) cannot carry its weight.

    Raises
    ------
    sitl.physics.params.ParamError
        Naming the vehicle file and ``body.mass_kg``: the thrust hovering needs and the most the
        lift rotors give at full voltage.  A vehicle without lift rotors is not checked.
    """
    up = lift_rotors(vehicle)
    if not up:
        return
    pitch = math.radians(vehicle.params.ground.rest_pitch_deg)
    R = quat_to_dcm(*quat_from_euler(0.0, pitch, 0.0))
    most = 0.0
    for k in up:
        a = R @ (np.asarray(vehicle.params.rotors[k].axis, float) / np.linalg.norm(vehicle.params.rotors[k].axis))
        most += max_static_thrust_N(vehicle, k, rho) * -a[2]
    need = vehicle.weight_N
    if most < need:
        names = ", ".join(vehicle.params.rotors[k].name for k in up)
        raise ParamError(vehicle.source, "body.mass_kg",
                         f"a vehicle its lift rotors can hover: hovering needs {need:.4g} N, the rotors {names} give "
                         f"at most {most:.4g} N at full voltage ({full_voltage_V(vehicle):.3g} V)",
                         vehicle.params.body.mass_kg)


def rotor_steady_state(vehicle: Vehicle, k: int, thrust_N: float, v_prop_mps=(0.0, 0.0, 0.0), rho=1.225):
    """Speed, current and voltage of rotor ``k`` giving ``thrust_N`` in a given hub air velocity.

    Returns
    -------
    omega_radps, current_A, voltage_V : float

    Raises
    ------
    sitl.physics.params.ParamError
        (a ValueError) when no rotor speed in :data:`OMEGA_SEARCH_RADPS` gives that thrust.
    """
    pk = vehicle._model[2][k]
    mrow = vehicle._model[3][k]
    vx, vy, vz = v_prop_mps

    def thrust(w):
        return _prop.prop_loads(w, vx, vy, vz, rho, pk)[0] - thrust_N
    lo, hi = OMEGA_SEARCH_RADPS
    if thrust(lo) * thrust(hi) > 0.0:
        raise ParamError(vehicle.source, f"rotors[{k}]",
                         f"a rotor that can give {thrust_N:.4g} N (it gives {thrust(lo) + thrust_N:.4g} to "
                         f"{thrust(hi) + thrust_N:.4g} N at {lo:g} to {hi:g} rad/s)", vehicle.params.rotors[k].name)
    omega = brentq(thrust, lo, hi, xtol=1e-10)
    torque = -_prop.prop_loads(omega, vx, vy, vz, rho, pk)[3]
    # dOmega/dt = 0 and dI/dt = 0 are affine in I and V: two secant evaluations each are exact
    d0 = _motor.motor_rates(0.0, omega, 0.0, torque, mrow)[1]
    d1 = _motor.motor_rates(1.0, omega, 0.0, torque, mrow)[1]
    current = -d0 / (d1 - d0)
    e0 = _motor.motor_rates(current, omega, 0.0, torque, mrow)[0]
    e1 = _motor.motor_rates(current, omega, 1.0, torque, mrow)[0]
    voltage = -e0 / (e1 - e0)
    return omega, current, voltage


def hover_state_and_inputs(vehicle: Vehicle, down_m: float = -30.0):
    """A hover state in the air (axial attitude) and the inputs that hold it, rotors at steady state.

    Thrust is shared equally by the lift rotors; the others stay stopped.  This is the
    static balance only (no moment trim): :mod:`autopilot.design.trim` solves the full problem.

    Raises
    ------
    sitl.physics.params.ParamError
        When the lift rotors cannot carry the weight (:func:`check_hover`).
    """
    up = lift_rotors(vehicle)
    x = vehicle.initial_state((0.0, 0.0, down_m),
                              quat_from_euler(0.0, math.radians(vehicle.params.ground.rest_pitch_deg), 0.0))
    u = np.zeros(vehicle.nu)
    rho = isa(vehicle.params.environment.home_altitude_m - down_m, vehicle.params.environment.temperature_offset_K)[0]
    check_hover(vehicle, rho)
    for k in up:
        w, i, v = rotor_steady_state(vehicle, k, vehicle.weight_N / len(up), rho=rho)
        x[13 + k] = i
        x[13 + vehicle.n_rotors + k] = w
        u[k] = v
    return x, u


def cruise_state_and_inputs(vehicle: Vehicle, airspeed_mps: float = 13.0, pitch_deg: float = 6.0,
                            thrust_N: float = 4.0):
    """A representative (not trimmed) forward-flight state: wing level at ``pitch_deg``,
    the rotors along body x giving ``thrust_N`` in total, lift rotors of a quadplane stopped."""
    th = math.radians(pitch_deg)
    q = quat_from_euler(0.0, th, 0.0)
    v_b = (airspeed_mps * math.cos(th), 0.0, airspeed_mps * math.sin(th))
    x = vehicle.initial_state((0.0, 0.0, -30.0), q, v_b)
    u = np.zeros(vehicle.nu)
    rho = isa(vehicle.params.environment.home_altitude_m + 30.0, vehicle.params.environment.temperature_offset_K)[0]
    fwd = [k for k, r in enumerate(vehicle.params.rotors) if np.asarray(r.axis, float)[0] > 0.9]
    for k in fwd:
        a = vehicle._model[1][k, 3:12].reshape(3, 3)
        w, i, v = rotor_steady_state(vehicle, k, thrust_N / len(fwd), a.T @ np.asarray(v_b), rho)
        x[13 + k], x[13 + vehicle.n_rotors + k], u[k] = i, w, v
    return x, u
