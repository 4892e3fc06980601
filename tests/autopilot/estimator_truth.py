"""Synthetic truth for the estimator's tests: analytic trajectories read by the project's sensor models.

Each trajectory is ``traj(t_s) -> (position_ned_m, velocity_ned_mps, quaternion)``, exact and smooth;
:func:`fly` samples it at the 100 Hz controller tick, makes the IMU's tick-mean specific force and
rate from consecutive samples (``sitl.sensors.tick``'s formulas, as the emulator does), polls a
:class:`sitl.sensors.suite.SensorSuite` with that truth, runs the filter on the readings and records
its error state against the truth (the IMU's true biases, the wind, the barometer's true offset).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from autopilot.estimation import Eskf, EstimatorParams, error_state
from sitl.physics.atmosphere import isa
from sitl.sensors.barometer import pressure_altitude_m
from sitl.sensors.frames import ned_to_body
from sitl.sensors.params import SensorParams
from sitl.sensors.suite import SensorSuite
from sitl.sensors.tick import tick_mean_rates, tick_mean_specific_force

TICK_S = 0.01
G = 9.80665
HOME = (-35.363261, 149.165230, 584.0)


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Body -> NED quaternion of ZYX Euler angles (scalar first)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def _smooth(tau: float) -> tuple[float, float, float]:
    """Quintic smoothstep ``s``, its integral over ``[0, tau]`` and its derivative, ``tau`` clipped to [0, 1]."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.5 + (tau - 1.0), 0.0
    s = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)
    si = tau ** 4 * (2.5 - 3.0 * tau + tau * tau)
    ds = 30.0 * tau * tau * (1.0 - tau) ** 2
    return s, si, ds


def hover(pitch_deg: float = 90.0, yaw_deg: float = 40.0, down_m: float = -10.0):
    """At rest: a tail-sitter standing on its tail (body x up) by default."""
    q = quat_from_euler(0.0, math.radians(pitch_deg), math.radians(yaw_deg))
    p = np.array([3.0, -2.0, down_m])

    def traj(t):
        return p, np.zeros(3), q
    return traj


def pushed(accel_mps2: float = 1.5, push_s: float = 2.0, pitch_deg: float = 90.0, yaw_deg: float = 40.0,
           down_m: float = -0.2):
    """A parked vehicle (a tail-sitter on its tail by default) pushed north by a gust and back:
    its acceleration ``accel_mps2 sin(2 pi t / push_s)`` for one period, then at rest, 0.6 m
    on; no rotation."""
    q = quat_from_euler(0.0, math.radians(pitch_deg), math.radians(yaw_deg))
    w = 2.0 * math.pi / push_s

    def traj(t):
        tt = min(t, push_s)
        v = accel_mps2 / w * (1.0 - math.cos(w * tt)) if t < push_s else 0.0
        n = accel_mps2 / w * (tt - math.sin(w * tt) / w)
        return np.array([n, 0.0, down_m]), np.array([v, 0.0, 0.0]), q
    return traj


def circle(radius_m: float = 50.0, speed_mps: float = 10.0, start_s: float = 3.0, ramp_s: float = 8.0,
           down_m: float = -20.0):
    """At rest until ``start_s``, then round a circle, the speed ramped up over ``ramp_s``; level,
    heading along the track, banked for the turn (a clockwise circle seen from above)."""
    w0 = speed_mps / radius_m
    th0 = 0.3

    def traj(t):
        s, si, ds = _smooth((t - start_s) / ramp_s)
        th = th0 + w0 * ramp_s * si
        thd = w0 * s
        c, sn = math.cos(th), math.sin(th)
        p = np.array([-radius_m * math.cos(th0) + radius_m * c, -radius_m * math.sin(th0) + radius_m * sn, down_m])
        v = radius_m * thd * np.array([-sn, c, 0.0])
        bank = math.atan2(radius_m * thd * thd, G)
        return p, v, quat_from_euler(bank, 0.0, th + math.pi / 2)
    return traj


def straight(speed_mps: float = 13.0, start_s: float = 3.0, ramp_s: float = 10.0, heading_deg: float = 30.0,
             down_m: float = -15.0, crab_wind_ne_mps=None):
    """At rest until ``start_s``, then accelerating along a straight line (track ``heading_deg``)
    to ``speed_mps`` over ``ramp_s`` (peak 2 m/s^2 for the defaults), level. ``crab_wind_ne_mps``:
    the nose along the velocity through that wind (crabbed, no sideslip, as a plane flies a track
    in a cross wind) instead of along the track."""
    h = math.radians(heading_deg)
    u = np.array([math.cos(h), math.sin(h), 0.0])
    q = quat_from_euler(0.0, 0.0, h)

    def traj(t):
        s, si, _ = _smooth((t - start_s) / ramp_s)
        v = speed_mps * s * u
        if crab_wind_ne_mps is None:
            return np.array([0.0, 0.0, down_m]) + speed_mps * ramp_s * si * u, v, q
        air = v[:2] - np.asarray(crab_wind_ne_mps, dtype=float)
        return (np.array([0.0, 0.0, down_m]) + speed_mps * ramp_s * si * u, v,
                quat_from_euler(0.0, 0.0, math.atan2(air[1], air[0])))
    return traj


def climb(speed_mps: float = 7.0, pitch_deg: float = 84.0, start_s: float = 3.0, ramp_s: float = 4.0,
          yaw_deg: float = 40.0, down_m: float = -10.0):
    """A tail-sitter's take-off: on its tail (body x up, ``pitch_deg`` above the horizon), at rest
    until ``start_s``, then climbing vertically, the speed ramped to ``speed_mps`` over ``ramp_s``."""
    q = quat_from_euler(0.0, math.radians(pitch_deg), math.radians(yaw_deg))

    def traj(t):
        s, si, _ = _smooth((t - start_s) / ramp_s)
        return np.array([0.0, 0.0, down_m - speed_mps * ramp_s * si]), np.array([0.0, 0.0, -speed_mps * s]), q
    return traj


def sensor_params(white_gps: bool = True, scale_errors: bool = False, time_to_fix_s: float = 0.0) -> SensorParams:
    """The default sensors, the IMU at the 100 Hz tick; ``white_gps``: the GPS's position error
    decorrelated between its samples (the filter models it as white); no scale errors unless asked
    (the filter does not estimate them)."""
    p = SensorParams()
    imu = dataclasses.replace(p.imu, rate_hz=1.0 / TICK_S)
    if not scale_errors:
        imu = dataclasses.replace(imu, gyro_scale_error_sigma_pct=0.0, accel_scale_error_sigma_pct=0.0)
    gps = dataclasses.replace(p.gps, time_to_fix_s=time_to_fix_s)
    if white_gps:
        gps = dataclasses.replace(gps, time_constant_s=0.05)
    return dataclasses.replace(p, imu=imu, gps=gps)


@dataclasses.dataclass
class Run:
    """One flight's record, at every tick after alignment."""
    t_s: np.ndarray
    err: np.ndarray                 # (n, 18) true error state
    P_diag: np.ndarray              # (n, 18)
    nees: np.ndarray                # (n,)
    gps_t_s: np.ndarray             # GPS updates: time, NIS of velocity and position
    gps_nis: np.ndarray             # (m, 2)
    converged: np.ndarray
    aiding: np.ndarray
    status: object
    filt: Eskf


def fly(traj, seed: int, duration_s: float, sensors: SensorParams | None = None,
        params: EstimatorParams = EstimatorParams(), wind_ne_mps=None, gps_filter=None, on_tick=None,
        record_every: int = 10, wind_walk: bool = True, use_jit: bool | None = None,
        rotor_speeds_radps=None, wind_down_mps: float = 0.0) -> Run:
    """Fly ``traj`` for ``duration_s`` through the sensor suite (seed ``seed``) and the filter.

    ``wind_ne_mps``: the wind at the start (default: drawn from the filter's prior, seeded), a random
    walk of the filter's ``wind_random_walk_mps_rts`` unless ``wind_walk`` is False;
    ``gps_filter(t_s, reading) -> reading or None``: what reaches the filter of each GPS reading
    (a loss, a glitch); ``on_tick(t_s, filt)``: called after each tick; the error state is
    recorded every ``record_every`` ticks; ``use_jit``: the filter's (default: numba's switch);
    ``rotor_speeds_radps``: constant rotor speeds for the IMU's vibration (default: none);
    ``wind_down_mps``: a steady vertical air speed, which the pitot reads and the filter does not
    model (its wind is horizontal).
    """
    sensors = sensors or sensor_params()
    rng = np.random.default_rng(10_000 + seed)
    wind = (rng.normal(0.0, params.wind_init_sigma_mps, 2) if wind_ne_mps is None
            else np.asarray(wind_ne_mps, dtype=float))
    wind3 = np.array([wind[0], wind[1], float(wind_down_mps)])
    # the wind wanders as the filter's model has it (a random walk), so that NEES tests the model
    walk = params.wind_random_walk_mps_rts * math.sqrt(TICK_S) if wind_walk else 0.0
    suite = SensorSuite(sensors, seed=seed, home=HOME)
    filt = Eskf(params, use_jit=use_jit)
    n = int(round(duration_s / TICK_S))
    ts, errs, pds, nees, gt, gn, conv, aid = [], [], [], [], [], [], [], []
    prev = None
    for k in range(n + 1):
        t = k * TICK_S
        p, v, q = traj(t)
        if prev is None:
            fb, wb = ned_to_body(q, [0.0, 0.0, -G]), np.zeros(3)
        else:
            fb = np.array(tick_mean_specific_force(prev[1], v, prev[2], q, TICK_S, G))
            wb = np.array(tick_mean_rates(prev[2], q, TICK_S))
        prev = (p, v, q)
        if k and walk:
            wind3[:2] += walk * rng.standard_normal(2)
        r = suite.poll(k * 10_000, fb, wb, rotor_speeds_radps, q, p, v, ned_to_body(q, v - wind3))
        if r.imu is not None:
            filt.predict(r.imu.t_s, r.imu.accel_mps2, r.imu.gyro_radps)
        if r.mag is not None:
            filt.update_mag(r.mag)
        if r.baro is not None:
            filt.update_baro(r.baro)
        if r.gps is not None:
            g = r.gps if gps_filter is None else gps_filter(t, r.gps)
            if g is not None:
                before = (filt.fused["gps_pos"] + filt.rejected["gps_pos"])
                filt.update_gps(g)
                if filt.fused["gps_pos"] + filt.rejected["gps_pos"] > before:
                    gt.append(t)
                    gn.append((filt.innovations["gps_vel"].nis, filt.innovations["gps_pos"].nis))
        if r.airspeed is not None:
            filt.update_airspeed(r.airspeed)
        if on_tick is not None:
            on_tick(t, filt)
        if not filt.position_initialised or k % record_every:
            continue
        h = HOME[2] - p[2]
        b_true = pressure_altitude_m(isa(h, 0.0)[2] + suite.baro.drift_Pa) - h
        e = error_state(filt, q, v, p, suite.imu.gyro_bias_radps, suite.imu.accel_bias_mps2, wind3[:2], b_true)
        ts.append(t)
        errs.append(e)
        pds.append(np.diag(filt.P).copy())
        nees.append(float(e @ np.linalg.solve(filt.P, e)))
        conv.append(filt.converged)
        aid.append(filt.aiding_position)
    return Run(np.array(ts), np.array(errs), np.array(pds), np.array(nees), np.array(gt), np.array(gn).reshape(-1, 2),
               np.array(conv), np.array(aid), filt.status(), filt)
