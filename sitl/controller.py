"""The narrow interface between the simulation loop and whatever flies the vehicle.

The loop (``sitl``) hands a :class:`TruthSample` to a flight controller at the
controller's rate and applies the :class:`ActuatorCommand` it returns until the
next update.  Any object with an ``update(truth) -> ActuatorCommand`` method
and a ``rate_hz`` attribute is a flight controller (:class:`FlightController`);
the loop never imports ``autopilot``.
"""
from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np


class TruthSample(NamedTuple):
    """True vehicle state at one instant (what perfect sensors would report); immutable.

    A NamedTuple, not a dataclass: the loop makes one every tick, and ``TruthSample._make(values)``
    (every field, in order) costs a tenth of a frozen dataclass's constructor.

    Attributes
    ----------
    t_s : float
        Simulation time (s).
    x : ndarray
        Full plant state vector (labels: ``state_names``).
    state_names : tuple of str
    position_ned_m, velocity_ned_mps, velocity_body_mps : ndarray (3,)
    quaternion : ndarray (4,)
        Body-to-NED, scalar first.
    rates_radps : ndarray (3,)
        Body rates p, q, r.
    airspeed_mps : float
    wind_ned_mps : ndarray (3,)
    rotor_speeds_radps : ndarray (n_rotors,)
    servo_rad : ndarray (n_servos,)
    battery_V, battery_A, battery_soc : float
        Bus voltage, battery current and state of charge (0..1).
    contacts : int
        Number of ground-contact points touching.
    crashed : bool
        A crash (hard touchdown, structure strike) has happened.
    sensors : sitl.sensors.tick.SensorSample or None
        What the sensor models read as of this tick (the latest reading of each sensor), with
        ``python -m sitl --sensors modelled``; None with ``--sensors ideal`` (the default: perfect
        sensors are the fields above). See docs/sensors.md.
    """
    t_s: float
    x: np.ndarray
    state_names: tuple
    position_ned_m: np.ndarray
    velocity_ned_mps: np.ndarray
    velocity_body_mps: np.ndarray
    quaternion: np.ndarray
    rates_radps: np.ndarray
    airspeed_mps: float
    wind_ned_mps: np.ndarray
    rotor_speeds_radps: np.ndarray
    servo_rad: np.ndarray
    battery_V: float
    battery_A: float
    battery_soc: float
    contacts: int
    crashed: bool = False
    sensors: object = None


class ActuatorCommand(NamedTuple):
    """What a flight controller asks of the vehicle (immutable).

    Attributes
    ----------
    motor_voltage_V : ndarray (n_rotors,)
        ESC voltage commands (the ESC clips them to [0, bus voltage]).
    servo_rad : ndarray (n_servos,)
        Servo commands (the servo clips them to its travel).
    """
    motor_voltage_V: np.ndarray
    servo_rad: np.ndarray

    def as_input(self) -> np.ndarray:
        """The plant input vector ``u`` (voltages, then servo commands)."""
        if not len(self.servo_rad):                  # no control surfaces: a copy is cheaper than a join
            return np.array(self.motor_voltage_V, dtype=float)
        return np.concatenate([self.motor_voltage_V, self.servo_rad])


def controller_factory(fn):
    """Mark a function as a controller factory, ``fn(vehicle, config) -> FlightController``, that
    ``python -m sitl --controller MODULE:FUNCTION`` may call (a class with an ``update`` method
    needs no mark; any other function is refused, see :func:`sitl.loop.load_factory`)."""
    fn.__controller_factory__ = True
    return fn


class FlightController(Protocol):
    """Anything the loop can host."""
    rate_hz: float

    def update(self, truth: TruthSample) -> ActuatorCommand:
        """Compute the actuator commands for the current truth sample."""
