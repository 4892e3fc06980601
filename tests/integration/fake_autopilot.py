"""A test double of ``autopilot.core.Autopilot``: the same contract, no control law.

It keeps arming state, modes and a *virtual* flight phase (take-off and goto
are accepted and reported, but the motors get zero volts, so the real vehicle
stays on the ground), validates command values like the real one (DENIED for
bad values, FAILED when the state does not allow), and records every call in
``calls`` so tests can check what the MAVLink face asked for.

``FakeEmbedded`` is a controller factory for ``python -m sitl --controller
tests.integration.fake_autopilot:FakeEmbedded`` (run from the repository root).
"""
from __future__ import annotations

import math

import numpy as np

from autopilot.api import AutopilotStatus, CommandResult, LandedState, Mode, VtolState
from sitl.controller import ActuatorCommand, controller_factory

MAX_RANGE_M = 10_000.0
MAX_SPEED_MPS = 30.0


def _finite(*v) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)


class FakeAutopilot:
    """Arming, modes and command validation of the autopilot contract; zero actuator commands."""

    def __init__(self, vehicle, home_ned_m=(0.0, 0.0, 0.0), rate_hz: float = 100.0, supports_velocity: bool = True,
                 land_time_s: float = 1.0):
        self.vehicle = vehicle
        self.rate_hz = float(rate_hz)
        self.home = np.asarray(home_ned_m, float).copy()
        self.mode = Mode.QHOVER
        self.armed = False
        self.in_air = False               # virtual: the vehicle itself never leaves the ground
        self.landed_state = LandedState.ON_GROUND
        self.vtol_state = VtolState.MC
        self.target: np.ndarray | None = None
        self.velocity: np.ndarray | None = None
        self.speed = 13.0
        self.supports_velocity = supports_velocity
        self.land_time_s = land_time_s
        self._land_at: float | None = None
        self.calls: list[tuple] = []
        self._messages: list[tuple[int, str]] = []
        self.truth = None
        self.t = 0.0
        self.updates = 0
        self._zero = ActuatorCommand(np.zeros(vehicle.n_rotors), np.zeros(vehicle.n_servos))

    # ------------------------------------------------------------------ loop
    def update(self, truth):
        self.truth = truth
        self.t = truth.t_s
        self.updates += 1
        if self.landed_state == LandedState.TAKEOFF:
            self.landed_state = LandedState.IN_AIR
        if self._land_at is not None and self.t >= self._land_at:
            self._land_at = None
            self.in_air = False
            self.armed = False
            self.landed_state = LandedState.ON_GROUND
            self.target = None
            self._messages.append((6, "landed, disarmed"))
        return self._zero

    def status(self) -> AutopilotStatus:
        msgs = tuple(self._messages)
        self._messages.clear()
        dist = float("nan")
        if self.target is not None and self.truth is not None:
            dist = float(np.linalg.norm(self.target - self.truth.position_ned_m))
        return AutopilotStatus(self.t, self.mode, self.armed, self.vtol_state, self.landed_state, self.home.copy(),
                               None if self.target is None else self.target.copy(), self.speed,
                               "forward" if self.vtol_state == VtolState.FW else "axial", dist, msgs)

    # ------------------------------------------------------------------ commands
    def _rec(self, *call):
        self.calls.append(call)

    def arm(self, force=False) -> CommandResult:
        self._rec("arm", force)
        if self.armed:
            return CommandResult(True, "already armed")
        if not force:
            tr = self.truth
            if tr is None:
                return CommandResult(False, "pre-arm: no state estimate yet")
            if tr.crashed:
                return CommandResult(False, "pre-arm: vehicle crashed")
            if tr.battery_soc < 0.2:
                return CommandResult(False, "pre-arm: battery low")
        self.armed = True
        self._messages.append((6, "armed"))
        return CommandResult(True)

    def disarm(self, force=False) -> CommandResult:
        self._rec("disarm", force)
        if not self.armed:
            return CommandResult(True, "already disarmed")
        if self.in_air and not force:
            return CommandResult(False, "refusing to disarm in the air (use force)")
        self.armed = False
        self.in_air = False
        self.landed_state = LandedState.ON_GROUND
        self._messages.append((6, "disarmed"))
        return CommandResult(True)

    def set_mode(self, mode) -> CommandResult:
        self._rec("set_mode", mode)
        try:
            mode = Mode(int(mode))
        except (ValueError, TypeError):
            return CommandResult(False, f"unknown mode {mode}", denied=True)
        if mode == Mode.AUTO:
            return CommandResult(False, "AUTO needs a mission")
        if mode == Mode.QLAND:
            return self.land()
        if mode == Mode.RTL:
            return self.return_to_launch()
        self.mode = mode
        if mode != Mode.GUIDED:
            self.target = None
        return CommandResult(True)

    def takeoff(self, altitude_m) -> CommandResult:
        self._rec("takeoff", altitude_m)
        if not _finite(altitude_m) or not 1.0 <= altitude_m <= 500.0:
            return CommandResult(False, f"take-off altitude {altitude_m} m outside 1..500 m", denied=True)
        if not self.armed:
            return CommandResult(False, "not armed")
        self.mode = Mode.TAKEOFF
        self.in_air = True
        self.landed_state = LandedState.TAKEOFF
        self.target = np.array([0.0, 0.0, self.home[2] - altitude_m])
        return CommandResult(True)

    def land(self) -> CommandResult:
        self._rec("land")
        if not self.armed:
            return CommandResult(False, "not armed")
        self.mode = Mode.QLAND
        self.landed_state = LandedState.LANDING
        self._land_at = self.t + self.land_time_s
        return CommandResult(True)

    def return_to_launch(self) -> CommandResult:
        self._rec("return_to_launch")
        if not self.armed or not self.in_air:
            return CommandResult(False, "not flying")
        self.mode = Mode.RTL
        self.target = self.home.copy()
        return CommandResult(True)

    def goto(self, north_m, east_m, down_m, speed_mps=None) -> CommandResult:
        self._rec("goto", north_m, east_m, down_m, speed_mps)
        if not _finite(north_m, east_m, down_m) or max(abs(north_m), abs(east_m), abs(down_m)) > MAX_RANGE_M:
            return CommandResult(False, "goto target not finite or out of range", denied=True)
        if speed_mps is not None and (not _finite(speed_mps) or not 0 < speed_mps <= MAX_SPEED_MPS):
            return CommandResult(False, "speed out of range", denied=True)
        if not self.armed or not self.in_air:
            return CommandResult(False, "not flying (arm and take off first)")
        self.mode = Mode.GUIDED
        self.target = np.array([north_m, east_m, down_m], float)
        if speed_mps is not None:
            self.speed = float(speed_mps)
        return CommandResult(True)

    def set_velocity(self, vn, ve, vd, yaw_rad=None, yaw_rate_radps=None, position_ned=None) -> CommandResult:
        self._rec("set_velocity", vn, ve, vd, yaw_rad, yaw_rate_radps, position_ned)
        if not self.supports_velocity:
            return CommandResult(False, "velocity setpoints are not supported")
        extra = [v for v in (yaw_rad, yaw_rate_radps) if v is not None] + list(position_ned or ())
        if not _finite(vn, ve, vd, *extra) or max(abs(vn), abs(ve), abs(vd)) > MAX_SPEED_MPS:
            return CommandResult(False, "velocity out of range", denied=True)
        if not self.armed or not self.in_air:
            return CommandResult(False, "not flying")
        self.velocity = np.array([vn, ve, vd], float)
        self.target = None
        return CommandResult(True)

    def set_heading(self, yaw_rad=None, yaw_rate_radps=None) -> CommandResult:
        self._rec("set_heading", yaw_rad, yaw_rate_radps)
        if not _finite(*[v for v in (yaw_rad, yaw_rate_radps) if v is not None]):
            return CommandResult(False, "yaw not finite", denied=True)
        if not self.armed or not self.in_air:
            return CommandResult(False, "not flying")
        return CommandResult(True)

    def set_speed(self, speed_mps) -> CommandResult:
        self._rec("set_speed", speed_mps)
        if not _finite(speed_mps) or not 0 < speed_mps <= MAX_SPEED_MPS:
            return CommandResult(False, "speed out of range", denied=True)
        self.speed = float(speed_mps)
        return CommandResult(True)

    def transition(self, to_forward) -> CommandResult:
        self._rec("transition", to_forward)
        if not self.armed or not self.in_air:
            return CommandResult(False, "not flying")
        self.vtol_state = VtolState.FW if to_forward else VtolState.MC
        return CommandResult(True)


@controller_factory
def FakeEmbedded(vehicle, config=None):
    """Controller factory: the MAVLink face hosting a :class:`FakeAutopilot`."""
    from autopilot.embedded import EmbeddedAutopilot
    return EmbeddedAutopilot(vehicle, config, autopilot=FakeAutopilot(vehicle))
