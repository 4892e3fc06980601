"""What the embedded autopilot offers the outside world (its MAVLink face, scripts, tests).

The autopilot core does no I/O.  It is driven by :meth:`Autopilot.update` with
a truth sample at its own rate and returns actuator commands; commands from a
ground station arrive as method calls that answer with a :class:`CommandResult`;
its state is read back as an :class:`AutopilotStatus` snapshot.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


class Mode(enum.IntEnum):
    """Flight modes, numbered as ArduPilot Plane numbers them (ground stations know these names)."""
    AUTO = 10       #: fly the uploaded mission
    RTL = 11        #: go home, then land vertically (ArduPlane's QRTL behaviour)
    LOITER = 12     #: hold the current position (axial flight)
    TAKEOFF = 13    #: climb vertically to the take-off altitude, then hold
    GUIDED = 15     #: fly to the commanded position (forward flight beyond the transition distance)
    QHOVER = 18     #: hold position in axial flight
    QLOITER = 19    #: ArduPlane's QLOITER: flown as LOITER (holds position hovering; the sticks move it)
    QLAND = 20      #: land vertically where it is, disarm on touchdown


class VtolState(enum.IntEnum):
    """MAV_VTOL_STATE values."""
    UNDEFINED = 0
    TRANSITION_TO_FW = 1
    TRANSITION_TO_MC = 2
    MC = 3
    FW = 4


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE values."""
    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class CommandResult:
    """Outcome of a command: ``accepted`` or refused with a human-readable ``reason``."""
    accepted: bool
    reason: str = ""
    #: True when refused because the value was out of range / malformed (MAV_RESULT_DENIED vs FAILED)
    denied: bool = False


class AutopilotStatus(NamedTuple):
    """A snapshot of the autopilot for telemetry (immutable).

    Positions are local NED (m) relative to home; ``target_ned_m`` is None when holding.
    """
    t_s: float
    mode: Mode
    armed: bool
    vtol_state: VtolState
    landed_state: LandedState
    home_ned_m: np.ndarray
    target_ned_m: np.ndarray | None
    commanded_speed_mps: float
    flight_regime: str                      #: e.g. "axial", "transition", "forward"
    distance_to_target_m: float = float("nan")
    messages: tuple = ()                     #: (severity, text) pairs queued for STATUSTEXT since last read
    mission_seq: int = -1                    #: current mission item's sequence number (-1: no mission)
    mission_count: int = 0                   #: items in the mission
    mission_complete: bool = False
    mission_reached: tuple = ()              #: sequence numbers of the items done since last read


class FenceStatus(NamedTuple):
    """The geofence as telemetry shows it (SYS_STATUS geofence bits, FENCE_STATUS)."""
    present: bool                  #: zones are uploaded, or the fence is enabled (its altitude limits)
    enabled: bool                  #: enforced now (FENCE_ENABLE, or FENCE_AUTOENABLE's state)
    breached: bool                 #: the vehicle is past a limit now
    breach_count: int = 0          #: breaches since start
    breach_type: int = 0           #: the last breach, MAVLink FENCE_BREACH numbers (0 none)
    breach_time_s: float = 0.0     #: sim time of the last breach, s
