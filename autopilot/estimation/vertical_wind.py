"""The vertical wind from the vehicle's own model and the accelerometer (a synthetic angle of attack).

No sensor on board measures the vertical wind, and the filter does not estimate it (the pitot
reads along one axis). On the wing it is observable all the same: the aerodynamic force depends on
the air's velocity past the airframe, and the accelerometer measures that force (the specific
force). A vertical wind ``w`` (down, m/s) turns the air's velocity past the vehicle by
``R^T (0, 0, w)``; at 13 m/s on the wing each m/s of it moves the specific force by 6-10 m/s^2
(the angle of attack by 4.4 deg), so the accelerometer's noise of a few hundredths of a m/s^2 is
a few thousandths of a m/s of wind. Aircraft without vanes compute a *synthetic* angle of attack
the same way, from the lift curve and the normal acceleration.

:class:`VerticalWindObserver` finds, each tick, the ``w`` at which the vehicle's model (the plant
the autopilot designs its gains on, evaluated in calm air with the velocity shifted by the wind;
the estimated attitude, velocity and rates, the estimated horizontal wind, the rotors and surfaces
as their telemetry gives them) produces the measured specific force, low-passed over
``ACCEL_FILTER_S`` against the rotors' vibration: up to ``NEWTON_ITERATIONS`` Gauss-Newton steps
from the last solution (two evaluations of the model each). Near the stall the lift curve peaks
and the force there is the same at two angles of attack: a step from the wrong side stops at the
peak, so a residual above ``SCAN_RESIDUAL_MPS2`` has the whole range scanned (every
``SCAN_STEP_MPS``), the grid's best local minima polished, and one of them taken if it leaves at
most ``SCAN_SWITCH_RATIO`` of the residual (so that noise does not move it from branch to branch).
Slower than ``min_airspeed_mps``, or where the force hardly moves with ``w`` (the wing not lifting),
it is not sought, and the solution decays to 0 (``DECAY_S``).

Named simplification: the model is taken as exact, the vehicle being the plant (on a real vehicle
the lift curve would be identified in flight, as for any synthetic angle of attack); checked in
``tests/autopilot/test_vertical_wind.py`` against the plant in a known vertical wind, past the
stall included.
"""
from __future__ import annotations

import math

import numpy as np

from autopilot.estimation.eskf import quat_to_dcm

__all__ = ["VerticalWindObserver", "SCAN_RESIDUAL_MPS2", "SCAN_STEP_MPS"]

#: the step of the finite difference in ``w``, m/s
DW_MPS = 0.25
#: the largest change of ``w`` by one step, m/s (a step near the stall's peak can be wild)
MAX_STEP_MPS = 0.5
#: Gauss-Newton steps a tick at most, and the step (m/s) below which it stops
NEWTON_ITERATIONS = 3
NEWTON_TOLERANCE_MPS = 0.002
#: a residual of the specific force (m/s^2) above this has the range scanned
SCAN_RESIDUAL_MPS2 = 0.4
#: the scan's grid step (m/s), and the ticks at least between two scans
SCAN_STEP_MPS = 0.5
SCAN_EVERY_TICKS = 10
#: the grid's local minima each polished by Gauss-Newton, at most
SCAN_STARTS = 3
#: a scan's solution is taken only with its residual below this fraction of the current one
SCAN_SWITCH_RATIO = 0.5
#: the time constant of the low-pass on the measured specific force, s
ACCEL_FILTER_S = 0.03
#: where ``w`` is not observable, the time constant of its decay to 0 (s)
DECAY_S = 2.0


class VerticalWindObserver:
    """Vertical wind (down, m/s) from the vehicle's model and the measured specific force.

    Parameters
    ----------
    vehicle : sitl.physics.vehicle.Vehicle
        The vehicle's model (evaluated in calm air: its own wind field is not used).
    gravity_mps2 : float
        Gravity (m/s^2), as the filter's.
    min_sensitivity_per_s : float
        Least norm of d(specific force)/dw, (m/s^2)/(m/s), at which ``w`` is solved for; below it
        the solution decays to 0 (``DECAY_S``).
    max_wind_mps : float
        ``|w|`` limit (m/s), also the scan's range.
    min_airspeed_mps : float
        Least airspeed (m/s) at which ``w`` is solved for: slower, the wing does not lift, and the
        force moves with ``w`` through the lift rotors' inflow alone, where the model's solution,
        with the estimate's errors, was metres per second off (the hovering quadplane's up to 9 m/s
        in a calm, and it flew into the ground on it); the solution decays to 0.
    """

    def __init__(self, vehicle, gravity_mps2: float = 9.80665, min_sensitivity_per_s: float = 2.0,
                 max_wind_mps: float = 10.0, min_airspeed_mps: float = 8.0):
        from sitl.physics.vehicle import _plant
        from sitl.physics.wind import Wind
        self._plant = _plant
        self._model = vehicle.with_wind(Wind.calm())._model
        self.g = float(gravity_mps2)
        self.min_sensitivity_per_s = float(min_sensitivity_per_s)
        self.max_wind_mps = float(max_wind_mps)
        self.min_airspeed_mps = float(min_airspeed_mps)
        self._u = np.zeros(vehicle.nu)
        self._out = np.empty(vehicle.nx)
        self._diag = np.empty(vehicle.nd)
        self._xs = np.empty(vehicle.nx)
        self.reset()

    def reset(self) -> None:
        """Start again from 0 (on the ground)."""
        #: the solution, m/s (down positive)
        self.w_down_mps = 0.0
        #: the last norm of d(specific force)/dw, 1/s
        self.sensitivity_per_s = 0.0
        #: the last residual of the specific force, m/s^2
        self.residual_mps2 = 0.0
        #: scans done
        self.scans = 0
        self._scan_wait = 0
        self._acc = None

    def specific_force(self, x, R, wind_ned, w_down_mps: float) -> np.ndarray:
        """The model's specific force (body axes, m/s^2) at the plant state ``x`` (velocity inertial,
        body axes; ``R`` its body-to-NED rotation) in the wind ``(wind_ned[0], wind_ned[1], w_down_mps)``."""
        xs = self._xs
        xs[:] = x
        wn, we = float(wind_ned[0]), float(wind_ned[1])
        for a in range(3):
            xs[3 + a] = x[3 + a] - (R[0, a] * wn + R[1, a] * we + R[2, a] * w_down_mps)
        self._plant(0.0, xs, self._u, *self._model, self._out, self._diag)
        # F/m = v' + omega x v - R^T g (the velocity the model was given: the force depends on
        # the air's velocity, the kinematic terms cancel)
        v, om = xs[3:6], xs[10:13]
        return self._out[3:6] + np.cross(om, v) - self.g * R[2, :]

    def _force_and_slope(self, x, R, wind_ned, w: float):
        """The model's specific force at ``w`` and its forward difference d/dw (m/s^2, 1/s)."""
        f0 = self.specific_force(x, R, wind_ned, w)
        return f0, (self.specific_force(x, R, wind_ned, w + DW_MPS) - f0) / DW_MPS

    def _sensitivity(self, x, R, wind_ned, w: float) -> float:
        """The norm of d(specific force)/dw at ``w`` (1/s)."""
        ss = float(np.sum(self._force_and_slope(x, R, wind_ned, w)[1] ** 2))
        return math.sqrt(ss) if math.isfinite(ss) else 0.0

    def _newton(self, x, R, wind_ned, a, w: float):
        """Gauss-Newton on ``|F(w) - a|^2`` from ``w``: ``(w, residual, slope)`` (m/s, m/s^2, 1/s),
        the residual at the returned ``w``, the slope the last step's (at the stall's peak it
        vanishes: the step stops there)."""
        slope = 0.0
        for _ in range(NEWTON_ITERATIONS):
            f0, s = self._force_and_slope(x, R, wind_ned, w)
            ss = float(s @ s)
            if not (math.isfinite(ss) and ss > 1e-12):
                break
            slope = math.sqrt(ss)
            step = min(MAX_STEP_MPS, max(-MAX_STEP_MPS, -float(s @ (f0 - a)) / ss))
            w = min(self.max_wind_mps, max(-self.max_wind_mps, w + step))
            if abs(step) < NEWTON_TOLERANCE_MPS:
                break
        r = self.specific_force(x, R, wind_ned, w) - a
        rr = float(r @ r)
        return w, (math.sqrt(rr) if math.isfinite(rr) else math.inf), slope

    def _decay(self, dt_s: float, sensitivity_per_s: float = 0.0) -> float:
        self.sensitivity_per_s, self.residual_mps2 = sensitivity_per_s, math.inf
        self.w_down_mps -= min(1.0, dt_s / DECAY_S) * self.w_down_mps
        return self.w_down_mps

    def update(self, dt_s: float, x, wind_ned, accel_body_mps2, airspeed_mps: float = math.inf) -> float:
        """One tick: ``x`` the plant state the autopilot flies on (the estimated rigid body, the
        actuator states from their telemetry), ``wind_ned`` the estimated wind (north and east
        used), ``accel_body_mps2`` the measured specific force less the estimated bias, ``dt_s``
        the time since the last tick (s), ``airspeed_mps`` the estimated airspeed (below
        ``min_airspeed_mps`` no solution is sought). Returns the vertical wind (down, m/s)."""
        R = quat_to_dcm(x[6:10])
        a = np.asarray(accel_body_mps2, dtype=float)
        if self._acc is None or dt_s <= 0.0:
            self._acc = a.copy()
        else:
            # the rotors' vibration left in the tick's mean, 0.3-1.4 m/s^2 rms (a tenth to a fifth
            # of a m/s of wind), through a first-order low-pass
            self._acc += min(1.0, dt_s / ACCEL_FILTER_S) * (a - self._acc)
        a = self._acc
        if not airspeed_mps >= self.min_airspeed_mps:
            return self._decay(dt_s)
        w, res, sens = self._newton(x, R, wind_ned, a, self.w_down_mps)
        if not sens >= self.min_sensitivity_per_s:
            # flat where it stopped: at a stall's peak of a lifting wing (observable, as it is
            # without a vertical wind), or not lifting (hovering: not observable, decay to 0)
            sens = self._sensitivity(x, R, wind_ned, 0.0)
            if not sens >= self.min_sensitivity_per_s:
                return self._decay(dt_s, sens)
        self._scan_wait -= 1
        if res > SCAN_RESIDUAL_MPS2 and self._scan_wait <= 0:
            # stopped at a minimum of the residual that is no solution (near the lift curve's
            # peak): from the grid's best local minima over the whole range, if one ends nearer
            self._scan_wait = SCAN_EVERY_TICKS
            self.scans += 1
            grid = np.arange(-self.max_wind_mps, self.max_wind_mps + 1e-9, SCAN_STEP_MPS)
            errs = [float(np.sum((self.specific_force(x, R, wind_ned, float(g)) - a) ** 2)) for g in grid]
            n = len(errs)
            minima = [i for i in range(n) if (i == 0 or errs[i] <= errs[i - 1]) and (i == n - 1 or errs[i] <= errs[i + 1])]
            # each of the grid's best local minima polished (where the force is nearly the same at
            # two angles the grid's best point can lie on the wrong one)
            for i in sorted(minima, key=errs.__getitem__)[:SCAN_STARTS]:
                w2, res2, _ = self._newton(x, R, wind_ned, a, float(grid[i]))
                if res2 < SCAN_SWITCH_RATIO * res:
                    w, res = w2, res2
        self.w_down_mps, self.residual_mps2, self.sensitivity_per_s = w, res, sens
        return w
