"""The estimator on board: the filter run on the sensors each tick, and the state it hands the autopilot.

:class:`OnboardEstimator` takes the controller's truth sample (:class:`sitl.controller.TruthSample`)
with its sensor readings (``truth.sensors``, ``python -m sitl --sensors modelled``), runs the
error-state Kalman filter (:class:`~autopilot.estimation.eskf.Eskf`) on them and gives back a
sample with the same fields, taken from the estimate: the autopilot core flies on it unchanged,
and the MAVLink face reports it. The truth stays with the loop (its log, crash detection).

What the estimated sample holds
-------------------------------
==========================  ========================================================================
field                       from
==========================  ========================================================================
``position_ned_m``          the filter's position (NED about home, m)
``velocity_ned_mps``        the filter's velocity; ``velocity_body_mps`` the same rotated into body axes
``quaternion``              the filter's attitude (body -> NED, scalar first)
``rates_radps``             the gyro's tick-mean rate minus the estimated gyro bias
``wind_ned_mps``            the estimated north and east wind; down, the vertical wind the vehicle's
                            model and the accelerometer give (:mod:`~autopilot.estimation.vertical_wind`,
                            ``vertical_wind_model``; 0 where the wing does not make it observable, and
                            with the option off or no vehicle model: the filter has no vertical wind)
``airspeed_mps``            the speed of the estimated velocity relative to the estimated wind (the
                            pitot reads along one axis only, and nothing in hover)
``x``                       the plant state with its rigid-body part (position, body velocity,
                            quaternion, rates) replaced by the above; the actuator states after it
                            (motor currents and speeds, servo angles) kept, as ESC telemetry and
                            servo feedback give them on a real vehicle
``battery_V``, ``battery_A``  kept: a power module measures them
``battery_soc``             kept (the autopilot's own coulomb count would give nearly the same)
``contacts``                kept: a stand-in for a landing detector (named simplification: a real
                            autopilot infers touchdown from its estimate and its thrust)
``crashed``, ``sensors``    kept
==========================  ========================================================================

Each tick the host passes the core's arming state (``step(truth, armed=...)``): disarmed, or touching
the ground (``contacts``), the filter is told the vehicle is on the ground, and fuses no airspeed and
holds its wind (:meth:`~autopilot.estimation.eskf.Eskf.set_on_ground`, ArduPilot EKF3's convention).

Before the filter is aligned and has its first GPS fix the estimate is not usable; the sample is
still made from the filter's state (as a real autopilot reports its unaligned attitude), and
arming is refused (:meth:`OnboardEstimator.prearm_failure`) until the filter has converged and the
GPS has a 3-D fix.
"""
from __future__ import annotations

import math

import numpy as np

from autopilot.estimation.eskf import Eskf, quat_multiply, rotation_vector
from autopilot.estimation.params import EstimatorParams

__all__ = ["OnboardEstimator", "ESTIMATE_LOG_COLUMNS"]

#: the truth log's estimate columns (``truth.csv`` with the estimator on), in order
ESTIMATE_LOG_COLUMNS = ("est_north_m", "est_east_m", "est_down_m", "est_vn_mps", "est_ve_mps", "est_vd_mps",
                        "est_qw", "est_qx", "est_qy", "est_qz", "est_wind_n_mps", "est_wind_e_mps",
                        "est_converged", "est_aiding", "est_pos_test_ratio", "est_vel_test_ratio",
                        "est_hgt_test_ratio", "est_mag_test_ratio", "est_pos_innov_n_m", "est_pos_innov_e_m",
                        "est_pos_innov_d_m", "est_pos_sigma_m", "est_wind_d_mps")

#: GPS_FIX_TYPE_3D_FIX
_FIX_3D = 3

_CONJ = np.array([1.0, -1.0, -1.0, -1.0])
#: the gyro argument of the sample kernel without a gyro reading (not read)
_NO_VECTOR = np.zeros(3)
#: the truth sample's fields the estimate replaces, in the order the compiled step fills them
_ESTIMATED = ("x", "position_ned_m", "velocity_ned_mps", "velocity_body_mps", "quaternion", "rates_radps",
              "airspeed_mps", "wind_ned_mps")
#: their places in :class:`sitl.controller.TruthSample` (1, then 3-9: the sample made as one tuple)
_TRUTH_PLACES = (1, 3, 4, 5, 6, 7, 8, 9)
_new_tuple = tuple.__new__


class OnboardEstimator:
    """The filter on the tick's sensors and the estimated state sample (see the module notes).

    Parameters
    ----------
    params : EstimatorParams, optional
        The filter's parameters (default: those of the project's default sensors).
    home_altitude_m : float, optional
        Altitude AMSL of the NED origin (m); None: from the first GPS fix.
    """

    def __init__(self, params: EstimatorParams | None = None, home_altitude_m: float | None = None):
        self.filter = Eskf(params or EstimatorParams(), home_altitude_m)
        self._estimate = self._fields = None
        if self.filter.use_jit:
            from autopilot.estimation.kernels import estimate_kernel
            self._estimate = estimate_kernel
        #: the last estimated sample (None before the first tick)
        self.sample = None
        #: the vertical wind from the vehicle's model (:meth:`for_vehicle`), or None: down 0
        self.vertical_wind = None
        self._vw_t = None
        self._truth = None
        self._status = None
        self._status_t = None

    @classmethod
    def for_vehicle(cls, vehicle, home_altitude_m: float | None = None) -> "OnboardEstimator":
        """The filter of a loaded vehicle (``sitl.physics.vehicle.Vehicle``): its ``[estimator]`` table
        validated (a malformed value names the vehicle file and the key), the defaults without one."""
        table = getattr(vehicle.params, "estimator", None)
        est = cls(EstimatorParams.from_mapping({} if table is None else table, str(vehicle.source)),
                  home_altitude_m)
        p = est.filter.params
        if p.vertical_wind_model:
            from autopilot.estimation.vertical_wind import VerticalWindObserver
            est.vertical_wind = VerticalWindObserver(vehicle, p.gravity_mps2, p.vertical_wind_min_sensitivity_per_s,
                                                     p.vertical_wind_max_mps, p.vertical_wind_min_airspeed_mps)
        return est

    def reset(self) -> None:
        """Start again, unaligned (a reboot: the vehicle is put back at rest)."""
        self.filter.reset()
        self.sample = self._truth = self._status = self._status_t = self._vw_t = None
        if self.vertical_wind is not None:
            self.vertical_wind.reset()

    def warm_up(self) -> None:
        """Load (or on a fresh machine compile) the filter's kernels on a throwaway filter fed readings
        of a vehicle at rest, so that it is not done inside the first ticks of a paced run. This
        filter is untouched."""
        from types import SimpleNamespace as Reading
        f = Eskf(self.filter.params)
        g = f.params.gravity_mps2
        t = 0.0
        for _ in range(int(f.params.alignment_time_s * 100) + 2):        # 100 Hz until aligned
            t += 0.01
            f.predict(t, np.array([0.0, 0.0, -g]), np.zeros(3))
            f.update_mag(Reading(t_s=t, field_body_nT=f.field_ned_nT.copy()))
        for k in range(2):                       # the first fix sets the position, the second is fused
            f.update_gps(Reading(t_s=t + 0.2 * k, fix_type=_FIX_3D, position_ned_m=np.zeros(3),
                                 velocity_ned_mps=np.zeros(3), alt_m=0.0, h_acc_m=2.0, v_acc_m=3.0, s_acc_mps=0.1))
        f.update_baro(Reading(t_s=t, pressure_altitude_m=0.0, pressure_Pa=101325.0, temperature_K=288.15))
        f.update_airspeed(Reading(t_s=t, indicated_airspeed_mps=10.0))
        f.status()
        # a tick through process() (aligned and positioned: the one-call kernel) and the sample's kernel
        t += 0.01
        f.process(Reading(imu=Reading(t_s=t, accel_mps2=np.array([0.0, 0.0, -g]), gyro_radps=np.zeros(3)),
                          mag=Reading(t_s=t, field_body_nT=f.field_ned_nT.copy()),
                          baro=Reading(t_s=t, pressure_altitude_m=0.0, pressure_Pa=101325.0, temperature_K=288.15),
                          gps=None, airspeed=Reading(t_s=t, indicated_airspeed_mps=10.0)))
        if self._estimate is not None:
            self._estimate(f.x, np.zeros(13), np.zeros(3), True, np.zeros(3), np.zeros(3), np.zeros(3))

    # ------------------------------------------------------------------ each tick
    def step(self, truth, armed: bool | None = None, fly_forward: bool | None = None):
        """Run the filter on ``truth.sensors`` and return the estimated sample (the truth itself when
        the sample carries no sensor readings: ``--sensors ideal``).

        ``armed``: the autopilot's arming state, from its last step (None: not known). The filter is
        told the vehicle is on the ground (:meth:`~autopilot.estimation.eskf.Eskf.set_on_ground`: no
        airspeed fused, the wind held) while it is disarmed or touching the ground (``contacts``, the
        landing detector's stand-in), and flying otherwise. ``fly_forward``: the autopilot flies on
        the wing (:meth:`~autopilot.estimation.eskf.Eskf.set_fly_forward`: "no sideslip" fused;
        None: unchanged). With a vehicle model (:meth:`for_vehicle`), the sample's vertical wind is
        the model's (:meth:`_with_vertical_wind`)."""
        sample = self._filtered(truth, armed, fly_forward)
        if self.vertical_wind is None or sample is truth:
            return sample
        return self._with_vertical_wind(truth, sample, armed)

    def _with_vertical_wind(self, truth, sample, armed):
        """``sample`` with the vertical wind of the vehicle's model in the specific force the IMU
        measured (less the filter's accelerometer bias) and the airspeed through it; on the ground
        (disarmed or touching) the model's solution starts again from 0."""
        obs = self.vertical_wind
        imu = truth.sensors.imu
        t = float(truth.t_s)
        dt = t - self._vw_t if self._vw_t is not None and t > self._vw_t else 0.0
        self._vw_t = t
        if imu is None or armed is False or truth.contacts > 0:
            obs.reset()
            return sample
        acc = np.asarray(imu.accel_mps2, dtype=float) - self.filter.x[13:16]
        w = obs.update(dt, sample.x, sample.wind_ned_mps, acc, float(sample.airspeed_mps))
        wn, we = float(sample.wind_ned_mps[0]), float(sample.wind_ned_mps[1])
        vn, ve, vd = (float(c) for c in sample.velocity_ned_mps)
        self.sample = sample._replace(wind_ned_mps=np.array([wn, we, w]),
                                      airspeed_mps=math.sqrt((vn - wn) ** 2 + (ve - we) ** 2 + (vd - w) ** 2))
        return self.sample

    def _filtered(self, truth, armed, fly_forward):
        """:meth:`step` without the vertical wind: the filter's sample."""
        sens = getattr(truth, "sensors", None)
        self._truth = truth
        if sens is None:
            self.sample = truth
            return truth
        f = self.filter
        f.set_on_ground(armed is False or truth.contacts > 0)
        if fly_forward is not None:
            f.set_fly_forward(fly_forward)
        f.process(sens)
        x = f.x
        if self._estimate is not None:
            return self._step_compiled(truth, sens, x)
        xl = x.tolist()
        # (in floats: this runs every tick, and numpy's small-array calls cost more than the arithmetic)
        qw, qx, qy, qz = xl[0:4]
        vn, ve, vd = xl[4:7]
        wn, we = xl[16], xl[17]
        xs = truth.x.copy()                           # the truth's buffer belongs to the loop
        xs[0:3] = x[7:10]
        # body velocity R^T v, R the body -> NED rotation of q
        xs[3] = (1 - 2 * (qy * qy + qz * qz)) * vn + 2 * (qx * qy + qw * qz) * ve + 2 * (qx * qz - qw * qy) * vd
        xs[4] = 2 * (qx * qy - qw * qz) * vn + (1 - 2 * (qx * qx + qz * qz)) * ve + 2 * (qy * qz + qw * qx) * vd
        xs[5] = 2 * (qx * qz + qw * qy) * vn + 2 * (qy * qz - qw * qx) * ve + (1 - 2 * (qx * qx + qy * qy)) * vd
        xs[6:10] = x[0:4]
        imu = sens.imu
        xs[10:13] = (np.asarray(imu.gyro_radps, dtype=float) - x[10:13]) if imu is not None else truth.rates_radps
        v = x[4:7].copy()
        pw = f.pitot_wind(sens.airspeed) if f.params.sample_pitot_wind else None
        if pw is not None:
            wn, we = pw
        wind = np.array([wn, we, 0.0])
        airspeed = math.sqrt((vn - wn) ** 2 + (ve - we) ** 2 + vd * vd)
        self.sample = truth._replace(x=xs, position_ned_m=xs[0:3], velocity_ned_mps=v, velocity_body_mps=xs[3:6],
                                     quaternion=xs[6:10], rates_radps=xs[10:13], airspeed_mps=airspeed,
                                     wind_ned_mps=wind)
        return self.sample

    def _step_compiled(self, truth, sens, x):
        """:meth:`step`'s sample by the compiled kernel (the same numbers)."""
        xs = truth.x.copy()                           # the truth's buffer belongs to the loop
        v, wind = np.empty(3), np.empty(3)
        imu = sens.imu
        if imu is None:
            self._estimate(x, xs, _NO_VECTOR, False, truth.rates_radps, v, wind)
        else:
            self._estimate(x, xs, np.asarray(imu.gyro_radps, dtype=float), True, truth.rates_radps, v, wind)
        vn, ve, vd, _, _, _, _, _, _, _, _, _, wn, we = x[4:18].tolist()
        f = self.filter
        pw = f.pitot_wind(sens.airspeed) if f.params.sample_pitot_wind else None
        if pw is not None:
            wn, we = pw
            wind[0], wind[1] = pw
        airspeed = math.sqrt((vn - wn) ** 2 + (ve - we) ** 2 + vd * vd)
        kind = type(truth)
        fields = self._fields
        if fields is None or fields[0] is not kind:        # the fields' places, once per type
            places = tuple(truth._fields.index(n) for n in _ESTIMATED)
            fields = self._fields = (kind, places, places == _TRUTH_PLACES)
        if fields[2]:                                 # TruthSample's order: one tuple, no loop over the fields
            self.sample = _new_tuple(kind, (truth[0], xs, truth[2], xs[0:3], v, xs[3:6], xs[6:10], xs[10:13],
                                            airspeed, wind) + truth[10:])
            return self.sample
        vals = list(truth)
        for i, value in zip(fields[1], (xs, xs[0:3], v, xs[3:6], xs[6:10], xs[10:13], airspeed, wind)):
            vals[i] = value
        self.sample = truth._make(vals)
        return self.sample

    # ------------------------------------------------------------------ health
    def status(self):
        """The filter's :class:`~autopilot.estimation.eskf.EstimatorStatus` as of the last tick (made
        once a tick)."""
        t = self.filter.t_s
        if self._status is None or self._status_t != t:
            self._status, self._status_t = self.filter.status(), t
        return self._status

    def gps_fix_type(self) -> int:
        """The last GPS reading's fix type (0: no reading yet)."""
        sens = getattr(self._truth, "sensors", None)
        g = getattr(sens, "gps", None)
        return int(g.fix_type) if g is not None else 0

    def gps_healthy(self) -> bool:
        """The GPS has a 3-D fix."""
        return self.gps_fix_type() >= _FIX_3D

    def ahrs_healthy(self) -> bool:
        """The estimate can be flown on: aligned, its position set and aided by the GPS. (Not each
        measurement's last test: a 3-sigma gate rejects one magnetometer sample in a few hundred, which
        would make the health bit flicker.)"""
        st = self.status()
        return bool(st.aligned and st.position_initialised and st.aiding_position)

    def prearm_failure(self) -> str | None:
        """Why arming must wait, in ArduPilot's words (``"PreArm: GPS 1: Bad fix"``), or None."""
        f = self.filter
        if not f.aligned:
            return "PreArm: AHRS: EKF3 still initialising"
        if not self.gps_healthy():
            return "PreArm: GPS 1: Bad fix"
        if not f.position_initialised:
            return "PreArm: AHRS: waiting for home"
        if not f.converged:
            return "PreArm: EKF3 variances too high"
        return None

    # ------------------------------------------------------------------ the truth log
    def log_fields(self) -> dict:
        """The estimate columns of ``truth.csv`` (:data:`ESTIMATE_LOG_COLUMNS`), formatted."""
        f = self.filter
        x = f.x
        st = self.status()
        inn = f.innovations.get("gps_pos")
        nu = inn.innovation.tolist() if inn is not None else []
        nu = (nu + [math.nan] * 3)[:3]
        vals = x[7:10].tolist() + x[4:7].tolist() + x[0:4].tolist() + x[16:18].tolist()
        out = {k: f"{v:.6g}" for k, v in zip(ESTIMATE_LOG_COLUMNS[:12], vals)}
        out["est_converged"] = str(int(st.converged))
        out["est_aiding"] = str(int(st.aiding_position))
        out["est_pos_test_ratio"] = f"{st.position_test_ratio:.4g}"
        out["est_vel_test_ratio"] = f"{st.velocity_test_ratio:.4g}"
        out["est_hgt_test_ratio"] = f"{st.height_test_ratio:.4g}"
        out["est_mag_test_ratio"] = f"{st.mag_test_ratio:.4g}"
        for k, v in zip(ESTIMATE_LOG_COLUMNS[18:21], nu):
            out[k] = f"{v:.4g}"
        out["est_pos_sigma_m"] = f"{float(np.max(st.position_sigma_m[:2])):.4g}"
        w = self.sample.wind_ned_mps[2] if self.sample is not None else 0.0
        out["est_wind_d_mps"] = f"{float(w):.6g}"
        return out


def attitude_error_rad(q_true, q_est) -> float:
    """The angle of the rotation between two attitudes (rad)."""
    return float(np.linalg.norm(rotation_vector(quat_multiply(np.asarray(q_est, float) * _CONJ,
                                                              np.asarray(q_true, float)))))
