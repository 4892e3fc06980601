"""An error-state Kalman filter (ESKF): attitude, velocity, position, IMU biases, wind, baro offset.

The nominal state is propagated with the IMU; an 18-element error state ``dx`` and its covariance
``P`` are propagated with its linearisation and corrected by the other sensors (GPS, barometer,
magnetometer, pitot); each correction is injected into the nominal state and ``dx`` is reset to 0.

Nominal state (``Eskf.x``, 19 floats) and error state (``dx``, 18), NED world, FRD body, SI units:

=====  =========  ==========================================  ======  =====
 x      dx         quantity                                    unit    name
=====  =========  ==========================================  ======  =====
 0-3    0-2        attitude, quaternion body -> NED (scalar    -/rad   q, dtheta
                   first); dtheta a rotation in body axes,
                   ``q_true = q (x) Exp(dtheta)``
 4-6    3-5        velocity, NED                               m/s     v
 7-9    6-8        position, NED about home                    m       p
 10-12  9-11       gyroscope bias, body axes                   rad/s   bg
 13-15  12-14      accelerometer bias, body axes               m/s^2   ba
 16-17  15-16      wind, north and east                        m/s     wind
 18     17         barometer altitude offset                   m       b
=====  =========  ==========================================  ======  =====

Prediction, from one IMU sample: the mean specific force ``f_m`` (body, m/s^2) and mean rate
``w_m`` (rad/s) over ``dt`` (what :class:`sitl.sensors.imu.Imu` reads at a controller tick)::

    w = w_m - bg,   f = f_m - ba
    q1 = q0 (x) Exp(w dt)
    a  = R(q_mid) f + (0, 0, g)            q_mid: the normalised mean of q0 and q1
    v1 = v0 + a dt,   p1 = p0 + (v0 + v1) dt / 2

(the emulator's IMU rotates its mean specific force with the same mid-tick attitude, so the
velocity is propagated exactly), and ``P <- F P F^T + Q dt`` with the error dynamics::

    dtheta' = -[w]x dtheta - dbg - n_g        dv' = -R [f]x dtheta - R dba - n_a
    dp' = dv     dbg', dba', dwind', db' = random walks

Measurements (each with an innovation gate, a test ratio and counters):

* **GPS velocity and position**, delayed by ``gps_latency_s`` ``L``: predicted as ``v - a L`` and
  ``p - v L + a L^2 / 2`` (the state ``L`` earlier, from the last acceleration); noise from the
  receiver's reported ``h_acc_m`` (``sqrt(2)`` times the per-axis sigma), ``v_acc_m`` and
  ``s_acc_mps``, or the parameters.
* **Barometer**: ``pressure_altitude_m = home_altitude_m - p_d + b``.
* **Magnetometer, heading only**: the field read, rotated into NED with the estimated attitude,
  gives the measured magnetic heading ``atan2(m_E, m_N)``, compared with the declination. A scalar
  heading, not the 3-axis field: the field's magnitude and inclination stay out of the fusion, so a
  disturbed compass (motor currents, iron nearby) reads as a heading error rather than pulling the
  roll and pitch, and one scalar a sample is cheap. It is formed in NED from the whole rotation, not from Euler angles, so it
  holds at the tail-sitter's 90 deg hover pitch. Its Jacobian keeps the true coupling of the
  tilt error into the measured heading (``tan(inclination)`` times larger than the heading
  noise at the default site), so the fusion stays consistent.
* **Airspeed**: the indicated airspeed as the equivalent airspeed of the air velocity along the
  pitot, ``sqrt(rho / rho0) axis . R^T (v - wind)``, fused only above ``airspeed_min_mps``; the
  density from the barometer's pressure and temperature.

Gates and test ratios follow ArduPilot's EKF: a measurement of dimension ``m`` has the normalised
innovation squared ``NIS = nu^T S^-1 nu``; its test ratio is ``NIS / chi2_m(p_gate)``, with
``p_gate`` the probability within ``gate_sigma`` standard deviations of a scalar (so for a scalar
it is ``nu^2 / (gate^2 S)``, ArduPilot's); a ratio above 1 rejects the measurement.

Modes: until ``alignment_time_s`` of IMU samples and a magnetometer reading have come, the filter
averages them (the vehicle at rest) and then aligns: roll and pitch from the mean specific force
(the direction of gravity: any attitude, a tail-sitter standing on its tail reads ``+g`` along body
x), yaw from the mean field (TRIAD: gravity and the field's horizontal part), the gyro bias from
the mean rate. Until the first GPS fix it takes the vehicle as still at rest (a zero-velocity
pseudo-measurement); the fix sets position and velocity. Without a GPS position fused for
``aiding_timeout_s`` it dead-reckons and reports ``aiding_position`` False.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.special import gammainccinv

from autopilot.estimation.params import EstimatorParams
from sitl.physics.rigid_body import quat_to_dcm as _quat_to_dcm

__all__ = ["Eskf", "EstimatorStatus", "Innovation", "N_ERROR", "error_state", "quat_to_dcm", "dcm_to_quat",
           "quat_multiply", "quat_exp", "rotation_vector", "gate_threshold"]

N_ERROR = 18
N_NOMINAL = 19
# error-state offsets
TH, VEL, POS, BG, BA, WIND, BARO = 0, 3, 6, 9, 12, 15, 17
#: sea-level ISA density (kg/m^3) and the gas constant of air (J/(kg K)), as sitl.physics.atmosphere
_RHO0 = 101325.0 / (287.05287 * 288.15)
_R_AIR = 287.05287
_MEASUREMENTS = ("gps_vel", "gps_pos", "baro", "mag", "airspeed", "static", "sideslip")
#: a vector argument of the tick kernel that it does not read
_NO_VECTOR = np.zeros(3)


# ---------------------------------------------------------------- rotations (scalar-first, body -> NED)
def skew(v) -> np.ndarray:
    """``[v]x``: the matrix of ``v x``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def quat_multiply(a, b) -> np.ndarray:
    """The Hamilton product ``a (x) b`` of two scalar-first quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw])


def quat_exp(rotvec) -> np.ndarray:
    """The unit quaternion of a rotation vector (rad)."""
    r = np.asarray(rotvec, dtype=float)
    a = math.sqrt(float(r @ r))
    if a < 1e-9:
        return np.array([1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2]]) / math.sqrt(1.0 + 0.25 * a * a)
    s = math.sin(0.5 * a) / a
    return np.array([math.cos(0.5 * a), s * r[0], s * r[1], s * r[2]])


def rotation_vector(q) -> np.ndarray:
    """The rotation vector (rad) of a unit quaternion (the shorter way round)."""
    w, x, y, z = (float(c) for c in q)
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    k = 2.0 * math.atan2(s, w) / s if s > 1e-12 else 2.0
    return np.array([k * x, k * y, k * z])


def quat_to_dcm(q) -> np.ndarray:
    """The rotation matrix body -> NED of a unit quaternion (the plant's own)."""
    qw, qx, qy, qz = q
    return _quat_to_dcm(float(qw), float(qx), float(qy), float(qz))


def dcm_to_quat(R) -> np.ndarray:
    """The unit quaternion (scalar first, ``w >= 0``) of a rotation matrix (Shepperd's method)."""
    t = R[0, 0] + R[1, 1] + R[2, 2]
    k = int(np.argmax([t, R[0, 0], R[1, 1], R[2, 2]]))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = 2.0 * math.sqrt(1.0 - R[0, 0] + R[1, 1] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 - R[0, 0] - R[1, 1] + R[2, 2])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def _max(values) -> float:
    """numpy's maximum of a list of floats (NaN if any is NaN), without numpy's per-call cost."""
    m = values[0]
    for v in values[1:]:
        if not (m >= v or m != m):
            m = v
    return m


def gate_threshold(gate_sigma: float, dimension: int) -> float:
    """The chi-square value of ``dimension`` degrees of freedom with the probability of a scalar
    normal within ``gate_sigma`` standard deviations (``gate_sigma^2`` for one dimension)."""
    return float(2.0 * gammainccinv(0.5 * dimension, math.erfc(gate_sigma / math.sqrt(2.0))))


# ---------------------------------------------------------------- the prediction, in numpy
def predict_numpy(x, P, accel_mps2, gyro_radps, dt_s, gravity_mps2, psd, acc_ned_out) -> None:
    """One IMU prediction in place: the nominal state ``x`` (19), the covariance ``P`` (18x18).

    Parameters
    ----------
    x : ndarray (19,)
        Nominal state (see the module table), updated in place.
    P : ndarray (18, 18)
        Error covariance, updated in place.
    accel_mps2, gyro_radps : ndarray (3,)
        The IMU's mean specific force (m/s^2) and rate (rad/s) over the step, body axes.
    dt_s : float
        The step (s).
    gravity_mps2 : float
        Gravity (m/s^2).
    psd : ndarray (18,)
        Process-noise power spectral densities of the error states (their variance per second).
    acc_ned_out : ndarray (3,)
        Receives the NED acceleration used (m/s^2), for the GPS's latency.
    """
    q0 = x[0:4].copy()
    v0 = x[4:7].copy()
    w = gyro_radps - x[10:13]
    f = accel_mps2 - x[13:16]
    dq = quat_exp(w * dt_s)
    q1 = quat_multiply(q0, dq)
    q1 /= np.linalg.norm(q1)
    qm = q0 + q1
    qm /= np.linalg.norm(qm)
    Rm = quat_to_dcm(qm)
    a = Rm @ f
    a[2] += gravity_mps2
    v1 = v0 + a * dt_s
    x[0:4] = q1
    x[4:7] = v1
    x[7:10] += 0.5 * (v0 + v1) * dt_s
    acc_ned_out[:] = a
    Rf = Rm @ skew(f)
    F = np.eye(N_ERROR)
    F[0:3, 0:3] = quat_to_dcm(dq).T                   # Exp(-w dt)
    F[0:3, 9:12] = -dt_s * np.eye(3)
    F[3:6, 0:3] = -dt_s * Rf
    F[3:6, 12:15] = -dt_s * Rm
    F[6:9, 3:6] = dt_s * np.eye(3)
    F[6:9, 0:3] = -0.5 * dt_s * dt_s * Rf
    F[6:9, 12:15] = -0.5 * dt_s * dt_s * Rm
    Pn = F @ P @ F.T
    Pn[np.diag_indices(N_ERROR)] += psd * dt_s
    P[:, :] = 0.5 * (Pn + Pn.T)


def mag_heading_numpy(x, field_ned_nT, declination_rad: float, m_body_nT) -> tuple[float, np.ndarray]:
    """The magnetic-heading innovation and its Jacobian.

    Parameters
    ----------
    x : ndarray (19,)
        Nominal state.
    field_ned_nT : ndarray (3,)
        The field expected, NED (nT).
    declination_rad : float
    m_body_nT : ndarray (3,)
        The field measured, body axes (nT).

    Returns
    -------
    nu : float
        ``atan2(m_E, m_N) - declination`` of ``m = R m_body`` (rad, wrapped to +-pi).
    H : ndarray (1, 18)
        ``d nu / d dx``: with ``m = B + [B]x R dtheta`` to first order, ``g^T [B]x R`` on dtheta,
        ``g = (-B_E, B_N, 0) / (B_N^2 + B_E^2)`` the gradient of the heading.
    """
    B = field_ned_nT
    R = quat_to_dcm(x[0:4])
    m_n = R @ m_body_nT
    nu = math.atan2(m_n[1], m_n[0]) - declination_rad
    nu = (nu + math.pi) % (2.0 * math.pi) - math.pi
    gvec = np.array([-B[1], B[0], 0.0]) / (B[0] * B[0] + B[1] * B[1])
    H = np.zeros((1, N_ERROR))
    H[0, TH:TH + 3] = gvec @ skew(B) @ R
    return nu, H


def airspeed_numpy(x, axis, k: float) -> tuple[float, np.ndarray]:
    """The predicted equivalent airspeed along the pitot and its Jacobian.

    Parameters
    ----------
    x : ndarray (19,)
        Nominal state.
    axis : ndarray (3,)
        The pitot's direction, body axes.
    k : float
        ``sqrt(rho / rho0)``: equivalent over true airspeed.

    Returns
    -------
    pred : float
        ``k axis . R^T (v - wind)`` (m/s).
    H : ndarray (1, 18)
        ``d pred / d dx``: ``k axis^T [a]x`` on dtheta (``a`` the air velocity in body axes),
        ``k (R axis)^T`` on dv, its negative's north and east on dwind.
    """
    R = quat_to_dcm(x[0:4])
    air_b = R.T @ (x[4:7] - np.array([x[16], x[17], 0.0]))
    Rax = R @ axis
    H = np.zeros((1, N_ERROR))
    H[0, TH:TH + 3] = k * (axis @ skew(air_b))
    H[0, VEL:VEL + 3] = k * Rax
    H[0, WIND:WIND + 2] = -k * Rax[:2]
    return k * float(axis @ air_b), H


class Innovation(NamedTuple):
    """The last innovation of one measurement.

    Attributes
    ----------
    t_s : float
        Time of the measurement (s).
    innovation : ndarray (m,)
        Measured minus predicted (the measurement's unit: m, m/s, rad).
    variance : ndarray (m, m)
        Its predicted covariance ``S = H P H^T + R``.
    nis : float
        ``nu^T S^-1 nu``.
    test_ratio : float
        ``nis`` over the gate's chi-square value (> 1: rejected).
    accepted : bool
    """
    t_s: float
    innovation: np.ndarray
    variance: np.ndarray
    nis: float
    test_ratio: float
    accepted: bool


@dataclass(frozen=True)
class EstimatorStatus:
    """What the filter reports of itself (for pre-arm checks, failsafes and telemetry).

    Attributes
    ----------
    t_s : float
        Time of the state (s).
    aligned, position_initialised, aiding_position, converged : bool
        Attitude aligned; position and velocity set from the GPS; a GPS position fused within
        ``aiding_timeout_s``; every sigma below its ``converged_*`` threshold.
    velocity_test_ratio, position_test_ratio, height_test_ratio, mag_test_ratio, airspeed_test_ratio : float
        The last test ratio of the GPS velocity, GPS position, barometer, magnetometer and airspeed
        (ArduPilot's EKF_STATUS_REPORT figures; < 1 passes; 0 before the first).
    healthy : dict
        Per measurement, whether its last test passed.
    rejected, fused : dict
        Per measurement, how many were rejected by the gate and how many fused.
    position_resets : int
        Times position and velocity were reset to the GPS (its position or velocity rejected for
        ``gps_reset_timeout_s``, or its position back after a loss of aiding and outside the gate).
    tilt_sigma_rad, yaw_sigma_rad : float
        One-sigma attitude uncertainty about the NED horizontal axes (RMS of the two) and about down.
    velocity_sigma_mps, position_sigma_m : ndarray (3,)
        One-sigma uncertainty of velocity and position, NED.
    wind_sigma_mps : ndarray (2,)
        One-sigma uncertainty of the north and east wind (m/s).
    """
    t_s: float
    aligned: bool
    position_initialised: bool
    aiding_position: bool
    converged: bool
    velocity_test_ratio: float
    position_test_ratio: float
    height_test_ratio: float
    mag_test_ratio: float
    airspeed_test_ratio: float
    healthy: dict
    rejected: dict
    fused: dict
    position_resets: int
    tilt_sigma_rad: float
    yaw_sigma_rad: float
    velocity_sigma_mps: np.ndarray
    position_sigma_m: np.ndarray
    wind_sigma_mps: np.ndarray


class Eskf:
    """The error-state Kalman filter (see the module notes).

    Parameters
    ----------
    params : EstimatorParams
    home_altitude_m : float, optional
        Altitude AMSL of the NED origin (m), for the barometer; None: taken from the first GPS
        fix (its ``alt_m`` plus its NED down position).
    use_jit : bool, optional
        Predict and update with the compiled kernels (default: when numba is on, see ``sitl._jit``;
        the numpy versions otherwise, the same numbers).

    Examples
    --------
    >>> f = Eskf()
    >>> f.aligned, f.converged
    (False, False)
    """

    def __init__(self, params: EstimatorParams = EstimatorParams(), home_altitude_m: float | None = None,
                 use_jit: bool | None = None):
        p = params
        self.params = p
        self.home_altitude_m = None if home_altitude_m is None else float(home_altitude_m)
        d, i = math.radians(p.mag_declination_deg), math.radians(p.mag_inclination_deg)
        self.field_ned_nT = p.mag_total_intensity_nT * np.array(
            [math.cos(i) * math.cos(d), math.cos(i) * math.sin(d), math.sin(i)])
        self._declination_rad = d
        self._axis = np.array(p.airspeed_axis, dtype=float)
        self._axis_l = tuple(self._axis.tolist())
        self._sin_max_elevation = math.sin(math.radians(p.airspeed_max_elevation_deg))
        g2 = lambda s: s * s          # noqa: E731
        self.psd = np.array([g2(p.gyro_noise_density_radps_rthz)] * 3 + [g2(p.accel_noise_density_mps2_rthz)] * 3
                            + [0.0] * 3 + [g2(p.gyro_bias_random_walk_radps2_rthz)] * 3
                            + [g2(p.accel_bias_random_walk_mps3_rthz)] * 3 + [g2(p.wind_random_walk_mps_rts)] * 2
                            + [g2(p.baro_offset_random_walk_m_rts)])
        #: on the ground the wind states are held: no random walk
        self._psd_ground = self.psd.copy()
        self._psd_ground[WIND:WIND + 2] = 0.0
        gps_pos_dim = 3 if p.gps_use_height else 2
        # the GPS's Jacobians: constant but for the velocity's attitude and bias columns
        self._H_gps_vel = np.zeros((3, N_ERROR))
        self._H_gps_vel[:, VEL:VEL + 3] = np.eye(3)
        self._H_gps_pos = np.zeros((gps_pos_dim, N_ERROR))
        self._H_gps_pos[:, POS:POS + gps_pos_dim] = np.eye(3)[:gps_pos_dim]
        self._H_gps_pos[:, VEL:VEL + gps_pos_dim] = -p.gps_latency_s * np.eye(3)[:gps_pos_dim]
        self._threshold = {
            "gps_vel": gate_threshold(p.gps_velocity_gate_sigma, 3),
            "gps_pos": gate_threshold(p.gps_position_gate_sigma, gps_pos_dim),
            "baro": gate_threshold(p.baro_gate_sigma, 1),
            "mag": gate_threshold(p.mag_gate_sigma, 1),
            "airspeed": gate_threshold(p.airspeed_gate_sigma, 1),
            "static": gate_threshold(5.0, 3),
            "sideslip": gate_threshold(p.airspeed_gate_sigma, 1),
        }
        if use_jit is None:
            from autopilot.estimation.kernels import JIT_ENABLED
            use_jit = JIT_ENABLED
        self.use_jit = bool(use_jit)
        if self.use_jit:
            from autopilot.estimation.kernels import (SCRATCH_SIZE, airspeed_row, fuse_kernel, mag_heading_row,
                                                      predict_kernel, scratch_views)
            self._mag_row, self._airspeed_row, self._R3 = mag_heading_row, airspeed_row, np.empty((3, 3))
            # scratch for the kernels, allocated once (one array, the compiled tick's single argument)
            self._scratch = np.zeros(SCRATCH_SIZE)
            F, T, R3, q4, self._H3, self._nu3, self._r3, self._S3, self._PHt, self._K, self._work = \
                scratch_views(self._scratch)
            self._predict = lambda x, P, f, w, dt, g, psd, acc: predict_kernel(x, P, f, w, dt, g, psd, acc, F, T, R3, q4)
            self._fuse_kernel = fuse_kernel
            self._q4 = np.zeros(4)
            # one compiled call a tick once aligned and positioned (process): its constants and scratch
            from autopilot.estimation.kernels import tick_kernel
            B = self.field_ned_nT
            th = self._threshold
            self._tick_c = np.concatenate([
                [p.gravity_mps2, d, p.mag_noise_sigma_nT ** 2 / (B[0] * B[0] + B[1] * B[1]),
                 p.baro_noise_sigma_m ** 2, th["mag"], th["baro"], th["airspeed"]], self._axis, B, self.psd, self._psd_ground])
            self._tick_res = np.zeros((3, 3))
            self._tick = tick_kernel
            # the GPS's fusions (update_gps): the kernel, its results, the skew matrix of the specific force
            from autopilot.estimation.kernels import gps_kernel
            self._gps_kernel, self._gps_res, self._skew_f = gps_kernel, np.zeros((2, 13)), np.zeros((3, 3))
            self._gps_scratch = (self._H3, self._nu3, self._r3, self._S3, self._PHt, self._K, self._work, self._q4)
        else:
            self._predict = predict_numpy
            self._tick = None
        self.reset()

    # ------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the start: not aligned, nothing fused."""
        self.x = np.zeros(N_NOMINAL)
        self.x[0] = 1.0
        self.P = np.eye(N_ERROR)
        self.t_s: float | None = None
        self.aligned = False
        self.position_initialised = False
        self._acc_ned = np.zeros(3)
        self._f_body = np.zeros(3)
        self._w_imu = np.zeros(3)                # the last IMU sample's mean rate (rad/s, body)
        self._restart_alignment()
        self.alignment_restarts = 0
        self._last_baro = None                  # (t_s, altitude_m, pressure_Pa, temperature_K)
        self._last_pos_fused_s: float | None = None
        self._last_gps_s: float | None = None
        self._pos_rejected_since: float | None = None
        self._vel_rejected_since: float | None = None
        self.position_resets = 0
        self.rejected = dict.fromkeys(_MEASUREMENTS, 0)
        self.fused = dict.fromkeys(_MEASUREMENTS, 0)
        self._innovations: dict[str, Innovation] = {}
        #: the compiled tick's scalar innovations not yet made objects: name -> (t_s, [NIS, innovation,
        #: variance]); made at the next read of :attr:`innovations` (the status's rate, not the sensors')
        self._pending: dict = {}
        self._seen = {}
        self._on_ground = False
        self._fly_forward = False
        self._next_sideslip_s = -math.inf
        self._air_rejected_since: float | None = None
        #: times the wind was reset to the airspeed (flying forward, its fusion rejected too long)
        self.wind_resets = 0

    @property
    def innovations(self) -> dict:
        """The last :class:`Innovation` of each measurement fused or rejected so far, by name
        (``gps_vel``, ``gps_pos``, ``baro``, ``mag``, ``airspeed``, ``static``), in the order of their
        first."""
        pending = self._pending
        if pending:
            inn, th = self._innovations, self._threshold
            for name, (t_s, row) in pending.items():
                nis = row[0]
                inn[name] = Innovation(t_s, np.array([row[1]]), np.array([[row[2]]]), nis, nis / th[name],
                                       nis <= th[name])
            pending.clear()
        return self._innovations

    @property
    def quaternion(self) -> np.ndarray:
        """Attitude, body -> NED, scalar first."""
        return self.x[0:4].copy()

    @property
    def velocity_ned_mps(self) -> np.ndarray:
        """Velocity, NED (m/s)."""
        return self.x[4:7].copy()

    @property
    def position_ned_m(self) -> np.ndarray:
        """Position, NED about home (m)."""
        return self.x[7:10].copy()

    @property
    def gyro_bias_radps(self) -> np.ndarray:
        """Gyroscope bias, body axes (rad/s)."""
        return self.x[10:13].copy()

    @property
    def accel_bias_mps2(self) -> np.ndarray:
        """Accelerometer bias, body axes (m/s^2)."""
        return self.x[13:16].copy()

    @property
    def wind_ne_mps(self) -> np.ndarray:
        """Wind, north and east (m/s): the air's velocity over the ground."""
        return self.x[16:18].copy()

    @property
    def baro_offset_m(self) -> float:
        """The barometer's altitude minus the true altitude (m)."""
        return float(self.x[18])

    @property
    def on_ground(self) -> bool:
        """Whether the vehicle is on the ground (not flying), as the host last said
        (:meth:`set_on_ground`; False until it says: the filter then fuses as in flight)."""
        return self._on_ground

    def set_fly_forward(self, fly_forward: bool) -> None:
        """Tell the filter whether the vehicle flies forward on its wing (ArduPilot's
        ``set_fly_forward``): only then is "no sideslip" fused with the airspeed
        (``sideslip_noise_sigma_rad``)."""
        self._fly_forward = bool(fly_forward)

    def set_on_ground(self, on_ground: bool) -> None:
        """Tell the filter whether the vehicle is on the ground (disarmed, or touching it), as
        ArduPilot's EKF3 is told: on the ground the airspeed is not fused (a pitot on a parked vehicle
        reads the wind, or the flow round the ground) and the wind states are held, neither fused nor
        wandering (their process noise off, their covariance with the other states cleared when the
        vehicle lands, so that no other measurement moves them); in flight both as before."""
        on_ground = bool(on_ground)
        if on_ground and not self._on_ground:
            P = self.P
            wind_block = P[WIND:WIND + 2, WIND:WIND + 2].copy()
            P[WIND:WIND + 2, :] = 0.0
            P[:, WIND:WIND + 2] = 0.0
            P[WIND:WIND + 2, WIND:WIND + 2] = wind_block
        self._on_ground = on_ground

    @property
    def aiding_position(self) -> bool:
        """Whether a GPS position was fused within ``aiding_timeout_s``."""
        return (self._last_pos_fused_s is not None and self.t_s is not None
                and self.t_s - self._last_pos_fused_s <= self.params.aiding_timeout_s)

    def attitude_sigmas_rad(self) -> tuple[float, float]:
        """``(tilt, yaw)``: the one-sigma attitude error about the NED horizontal axes (RMS of the
        two) and about down (rad)."""
        R = quat_to_dcm(self.x[0:4])
        Pn = R @ self.P[0:3, 0:3] @ R.T
        return math.sqrt(0.5 * (Pn[0, 0] + Pn[1, 1])), math.sqrt(Pn[2, 2])

    @property
    def converged(self) -> bool:
        """Aligned, aiding position, and every sigma below its ``converged_*`` threshold: what a
        pre-arm check asks."""
        if not (self.aligned and self.position_initialised and self.aiding_position):
            return False
        tilt, yaw = self.attitude_sigmas_rad()
        return self._converged(tilt, yaw, np.diag(self.P))

    def _converged(self, tilt: float, yaw: float, d: np.ndarray) -> bool:
        """:attr:`converged`'s thresholds on the attitude sigmas and the covariance's diagonal ``d``."""
        p = self.params
        if not (tilt < math.radians(p.converged_tilt_sigma_deg) and yaw < math.radians(p.converged_yaw_sigma_deg)):
            return False
        dl = d.tolist()
        return bool(math.sqrt(_max(dl[VEL:VEL + 3])) < p.converged_velocity_sigma_mps
                    and math.sqrt(_max(dl[POS:POS + 2])) < p.converged_position_sigma_m)

    def status(self) -> EstimatorStatus:
        """A snapshot of the filter's flags, test ratios, counters and sigmas."""
        tilt, yaw = self.attitude_sigmas_rad()
        d = np.diag(self.P)
        inn = self.innovations
        ratio = lambda k: inn[k].test_ratio if k in inn else 0.0     # noqa: E731
        aiding = self.aiding_position
        # (converged from the sigmas at hand: the attitude's cost a few 3x3 products)
        converged = self.aligned and self.position_initialised and aiding and self._converged(tilt, yaw, d)
        sigma = np.sqrt(d)                            # (one call; the status's sigmas are views of it)
        return EstimatorStatus(
            t_s=float(self.t_s or 0.0), aligned=self.aligned, position_initialised=self.position_initialised,
            aiding_position=aiding, converged=bool(converged),
            velocity_test_ratio=ratio("gps_vel"), position_test_ratio=ratio("gps_pos"),
            height_test_ratio=ratio("baro"), mag_test_ratio=ratio("mag"), airspeed_test_ratio=ratio("airspeed"),
            healthy={k: v.accepted for k, v in inn.items()},
            rejected=dict(self.rejected), fused=dict(self.fused), position_resets=self.position_resets,
            tilt_sigma_rad=tilt, yaw_sigma_rad=yaw,
            velocity_sigma_mps=sigma[VEL:VEL + 3], position_sigma_m=sigma[POS:POS + 3],
            wind_sigma_mps=sigma[WIND:WIND + 2])

    # ------------------------------------------------------------ the IMU
    def predict(self, t_s: float, accel_mps2, gyro_radps) -> None:
        """Propagate to ``t_s`` with the IMU's mean specific force and rate since the last sample.

        Parameters
        ----------
        t_s : float
            Time of the IMU sample (s), the end of the interval it averages.
        accel_mps2 : array_like (3,)
            Mean specific force, body axes (m/s^2).
        gyro_radps : array_like (3,)
            Mean body rates (rad/s).
        """
        t_s = float(t_s)
        f = np.asarray(accel_mps2, dtype=float)
        w = np.asarray(gyro_radps, dtype=float)
        if not self.aligned:
            a = self._align
            if a[5] is None:
                a[5] = t_s
            a[0] += f
            a[1] += w
            a[2] += 1
            self._align_f.append(f.tolist())
            self.t_s = t_s
            if t_s - a[5] >= self.params.alignment_time_s and a[4] > 0:
                self._do_align()
            return
        dt = t_s - self.t_s
        if dt <= 0.0:
            return
        self._predict(self.x, self.P, f, w, dt, self.params.gravity_mps2,
                      self._psd_ground if self._on_ground else self.psd, self._acc_ned)
        self._f_body = f - self.x[13:16]
        self._w_imu = w
        self.t_s = t_s
        if not self.position_initialised:
            self._fuse_static()

    def _restart_alignment(self) -> None:
        """The alignment's averages emptied: it starts again at the next IMU sample."""
        self._align = [np.zeros(3), np.zeros(3), 0, np.zeros(3), 0, None]   # f sum, w sum, n, m sum, n, t0
        self._align_mag, self._align_mag_t = [], []     # the field's samples and their times, for the alignment
        self._align_f = []                               # the specific force's samples, for its steadiness

    def _accel_change(self) -> float:
        """The largest difference between the specific force's mean over a quarter of the
        alignment's samples and over all of them (m/s^2): how much the vehicle was accelerated
        (vibration averages out of a quarter's mean)."""
        F = np.array(self._align_f)
        if len(F) < 8:
            return 0.0
        mean = F.mean(axis=0)
        return max(float(np.linalg.norm(q.mean(axis=0) - mean)) for q in np.array_split(F, 4))

    def _do_align(self) -> None:
        p = self.params
        fs, ws, n, ms, nm, t0 = self._align
        f, w, m = fs / n, ws / n, ms / nm
        g = float(np.linalg.norm(f))
        down = -f / g
        Bh = math.hypot(self.field_ned_nT[0], self.field_ned_nT[1])
        sig_h2 = (p.mag_noise_sigma_nT / Bh) ** 2       # a field sample's heading noise (rad^2)
        # the rotation about the vertical during the averaging (a vehicle on its gear turned by the
        # wind): the slope of the field's heading, fitted by least squares; the field at the
        # alignment's instant and the gyro bias are taken without it
        rate_d = rate_var = 0.0
        mag_t = self._align_mag_t
        lag = 0.0                                        # the alignment's instant after the samples' mean time
        if len(mag_t) >= 3:
            ts = np.array(mag_t)
            M = np.array(self._align_mag)
            tc = ts - ts.mean()
            stt = float(tc @ tc)
            h0 = m - (m @ down) * down
            if stt > 0.0 and float(h0 @ h0) > 0.0:
                Hs = M - np.outer(M @ down, down)
                phi = np.arctan2(np.cross(h0, Hs) @ down, Hs @ h0)   # each sample's heading about down from the mean's
                slope = float(tc @ phi) / stt            # the field's rate about down, body axes
                rate_d = -slope                          # the body's rate about down
                rate_var = sig_h2 / stt
                lag = self.t_s - float(ts.mean())
                a = slope * lag                          # the field rotated on to the alignment's instant
                m = m * math.cos(a) + np.cross(down, m) * math.sin(a) + down * (down @ m) * (1.0 - math.cos(a))
        bias = w - rate_d * down                        # the mean rate less the rotation seen
        if (float(np.linalg.norm(bias)) > p.alignment_max_rate_radps or abs(rate_d) > p.alignment_max_turn_radps
                or self._accel_change() > p.alignment_max_accel_change_mps2):
            # moving, not a gyro bias (a vehicle started in the air settles into the wind: taken as
            # bias, 8 deg/s of pitching span the estimate round and the tail-sitter flown on it
            # crashed), or turning about the vertical faster than the fit of a steady turn serves
            # (the quadplane weathervaning in the air at up to 20 deg/s was aligned 20 deg off in
            # heading; parked, the wind turns it on its gear at up to 4 deg/s), or accelerated (a
            # parked tail-sitter slid by gusts was aligned 6 deg off): average again
            self._restart_alignment()
            self.alignment_restarts += 1
            return
        east = np.cross(down, m)
        east /= np.linalg.norm(east)
        north = np.cross(east, down)
        R_mag = np.vstack([north, east, down])          # body -> the magnetic north-east-down frame
        c, s = math.cos(self._declination_rad), math.sin(self._declination_rad)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self.x[:] = 0.0
        self.x[0:4] = dcm_to_quat(Rz @ R_mag)
        self.x[10:13] = bias                            # the gyro bias
        T = max(self.t_s - t0, 1e-3)
        P = np.zeros((N_ERROR, N_ERROR))
        # tilt error from the accelerometer bias: dtheta = (b / g) x down, so correlated with dba
        J = -skew(down) / g
        Sb = p.accel_bias_init_sigma_mps2 ** 2 * np.eye(3)
        horiz = np.eye(3) - np.outer(down, down)
        noise_tilt = p.accel_noise_density_mps2_rthz ** 2 / T / g ** 2
        tan_i = abs(self.field_ned_nT[2]) / Bh
        # yaw: the field's noise averaged (and its rotation's fit carried to the alignment's instant),
        # and the tilt error seen through the inclination
        yaw_var = sig_h2 / nm + rate_var * lag * lag + 2.0 * (tan_i * p.accel_bias_init_sigma_mps2 / g) ** 2
        P[0:3, 0:3] = J @ Sb @ J.T + noise_tilt * horiz + yaw_var * np.outer(down, down)
        P[0:3, 12:15] = J @ Sb
        P[12:15, 0:3] = (J @ Sb).T
        P[12:15, 12:15] = Sb
        P[9:12, 9:12] = (p.gyro_noise_density_radps_rthz ** 2 / T
                         + p.gyro_bias_random_walk_radps2_rthz ** 2 * T) * np.eye(3)
        # the fitted rotation's error is the gyro bias's about down, and the heading's carried by it
        dd = np.outer(down, down)
        P[9:12, 9:12] += rate_var * dd
        P[0:3, 9:12] = -rate_var * lag * dd
        P[9:12, 0:3] = -rate_var * lag * dd
        P[3:6, 3:6] = p.static_velocity_sigma_mps ** 2 * np.eye(3)
        P[6:9, 6:9] = 1.0e4 * np.eye(3)                # unknown until the GPS
        P[15:17, 15:17] = p.wind_init_sigma_mps ** 2 * np.eye(2)
        P[17, 17] = 1.0e4
        self.P = P
        self.aligned = True

    # ------------------------------------------------------------ fusion
    def _fuse(self, name: str, t_s: float, H: np.ndarray, nu: np.ndarray, r: np.ndarray) -> Innovation:
        """Gate and fuse a measurement: ``H`` (m x 18), innovation ``nu`` (m), noise variances ``r`` (m)."""
        m = len(nu)
        threshold = self._threshold[name]
        if self.use_jit:
            H3, nu3, r3 = self._H3, self._nu3, self._r3
            if H is not H3:
                H3[:m] = H
            nu3[:m] = nu
            r3[:m] = r
            nis = self._fuse_kernel(self.x, self.P, H3, nu3, r3, m, threshold, self._S3, self._PHt, self._K,
                                    self._work, self._q4)
            S = self._S3[:m, :m].copy()
        else:
            P = self.P
            PHt = P @ H.T
            S = H @ PHt
            S[np.diag_indices(m)] += r
            Sinv = np.linalg.inv(S)
            nis = float(nu @ Sinv @ nu)
            if nis <= threshold:
                K = PHt @ Sinv
                P -= K @ PHt.T
                self.P = 0.5 * (P + P.T)
                self._inject(K @ nu)
        return self._keep(name, Innovation(t_s, nu, S, nis, nis / threshold, nis <= threshold))

    def _keep(self, name: str, inn: Innovation) -> Innovation:
        """A fusion's innovation kept as the last of ``name`` (a pending scalar one of the compiled
        tick superseded) and counted as fused or rejected."""
        self._innovations[name] = inn
        if self._pending:
            self._pending.pop(name, None)
        if inn.accepted:
            self.fused[name] += 1
        else:
            self.rejected[name] += 1
        return inn

    def _inject(self, dx: np.ndarray) -> None:
        x = self.x
        dth = dx[0:3]
        q = quat_multiply(x[0:4], quat_exp(dth))
        x[0:4] = q / np.linalg.norm(q)
        x[4:19] += dx[3:18]
        # the reset of the error state: dtheta's covariance re-expressed about the new attitude
        G = np.eye(3) - skew(0.5 * dth)
        P = self.P
        P[0:3, :] = G @ P[0:3, :]
        P[:, 0:3] = P[:, 0:3] @ G.T

    def _fuse_static(self) -> None:
        H = np.zeros((3, N_ERROR))
        H[:, VEL:VEL + 3] = np.eye(3)
        r = np.full(3, self.params.static_velocity_sigma_mps ** 2)
        self._fuse("static", self.t_s, H, -self.x[4:7], r)

    def _gps_sigmas(self, reading) -> tuple[float, float, float]:
        p = self.params
        if p.gps_use_reported_accuracy:
            h, v, s = float(reading.h_acc_m), float(reading.v_acc_m), float(reading.s_acc_mps)
            if all(math.isfinite(a) and a > 0.0 for a in (h, v, s)):
                return h / math.sqrt(2.0), v, s
        return p.gps_horizontal_sigma_m, p.gps_vertical_sigma_m, p.gps_velocity_sigma_mps

    def update_gps(self, reading) -> None:
        """Fuse a GPS reading (:class:`sitl.sensors.gps.GpsReading` or anything with its fields):
        its NED velocity, then its NED position; the first one after alignment sets them."""
        if not self.aligned or reading.fix_type < 3:
            return
        pos = np.asarray(reading.position_ned_m, dtype=float)
        vel = np.asarray(reading.velocity_ned_mps, dtype=float)
        if not all(map(math.isfinite, pos.tolist() + vel.tolist())):
            return
        t = float(reading.t_s)
        sh, sv, ss = self._gps_sigmas(reading)
        L = self.params.gps_latency_s
        if self.home_altitude_m is None:
            self.home_altitude_m = float(reading.alt_m) + float(pos[2])
        if not self.position_initialised:
            self._set_position(pos + vel * L, vel, sh, sv, ss)
            self.position_initialised = True
            self._last_pos_fused_s = self._last_gps_s = t
            return
        # back from a loss of the GPS (no reading for the aiding timeout), not from rejections
        returning = self._last_gps_s is None or t - self._last_gps_s > self.params.aiding_timeout_s
        self._last_gps_s = t
        if self.use_jit:
            vel_ok, pos_ok = self._fuse_gps_compiled(t, pos, vel, L, sh, sv, ss)
        else:
            x, a = self.x, self._acc_ned
            R = quat_to_dcm(x[0:4])
            # velocity, L earlier: v - a L, with a = R f + g
            H = self._H_gps_vel
            H[:, TH:TH + 3] = L * R @ skew(self._f_body)
            H[:, BA:BA + 3] = L * R
            vel_ok = self._fuse("gps_vel", t, H, vel - (x[4:7] - a * L), np.full(3, ss * ss)).accepted
            # position, L earlier: p - v L + a L^2 / 2
            m = self._H_gps_pos.shape[0]
            pred = x[7:10] - x[4:7] * L + 0.5 * a * L * L
            r = np.array([sh * sh, sh * sh, sv * sv])[:m]
            pos_ok = self._fuse("gps_pos", t, self._H_gps_pos, (pos - pred)[:m], r).accepted
        if vel_ok:
            self._vel_rejected_since = None
        elif self._vel_rejected_since is None:
            self._vel_rejected_since = t
        if pos_ok:
            self._last_pos_fused_s = t
            self._pos_rejected_since = None
        elif self._pos_rejected_since is None:
            self._pos_rejected_since = t
        # back after a loss of aiding and outside the gate, or rejected too long: trust the GPS
        timeout = self.params.gps_reset_timeout_s
        pos_since, vel_since = self._pos_rejected_since, self._vel_rejected_since
        if (pos_since is not None and (returning or t - pos_since >= timeout)) or \
                (vel_since is not None and t - vel_since >= timeout):
            self._set_position(pos + vel * L, vel, sh, sv, ss)
            self.position_resets += 1
            self._last_pos_fused_s = t
            self._pos_rejected_since = self._vel_rejected_since = None

    def _set_position(self, pos, vel, sh, sv, ss) -> None:
        """Position and velocity set to the GPS's, their covariance to its, uncorrelated."""
        x, P = self.x, self.P
        x[7:10] = pos
        x[4:7] = vel
        for blk in (VEL, POS):
            P[blk:blk + 3, :] = 0.0
            P[:, blk:blk + 3] = 0.0
        P[VEL:VEL + 3, VEL:VEL + 3] = ss * ss * np.eye(3)
        P[POS:POS + 3, POS:POS + 3] = np.diag([sh * sh, sh * sh, sv * sv])
        if self._last_baro is not None and self.home_altitude_m is not None:
            # the barometer's offset against the GPS's height: db = dp_d - n_baro
            x[18] = self._last_baro[1] - (self.home_altitude_m - x[9])
            P[BARO, :] = 0.0
            P[:, BARO] = 0.0
            P[BARO, BARO] = sv * sv + self.params.baro_noise_sigma_m ** 2
            P[BARO, POS + 2] = P[POS + 2, BARO] = sv * sv

    def update_baro(self, reading) -> None:
        """Fuse a barometer reading (:class:`sitl.sensors.barometer.BarometerReading`): its
        ``pressure_altitude_m``."""
        h = float(reading.pressure_altitude_m)
        self._last_baro = (float(reading.t_s), h, float(reading.pressure_Pa), float(reading.temperature_K))
        if not (self.aligned and self.position_initialised and self.home_altitude_m is not None):
            return
        H = np.zeros((1, N_ERROR))
        H[0, POS + 2] = -1.0
        H[0, BARO] = 1.0
        pred = self.home_altitude_m - self.x[9] + self.x[18]
        self._fuse("baro", float(reading.t_s), H, np.array([h - pred]),
                   np.array([self.params.baro_noise_sigma_m ** 2]))

    def update_mag(self, reading) -> None:
        """Fuse a magnetometer reading (:class:`sitl.sensors.magnetometer.MagnetometerReading`) as a
        magnetic heading (before alignment: averaged for it)."""
        m_b = np.asarray(reading.field_body_nT, dtype=float)
        if not self.aligned:
            self._align[3] += m_b
            self._align[4] += 1
            self._align_mag.append(m_b)
            self._align_mag_t.append(float(reading.t_s))
            return
        B = self.field_ned_nT
        bh2 = B[0] * B[0] + B[1] * B[1]
        r = self.params.mag_noise_sigma_nT ** 2 / bh2
        if self.use_jit:
            nu = self._mag_row(self.x, B, self._declination_rad, m_b, self._H3, self._R3)
            self._fuse("mag", float(reading.t_s), self._H3, np.array([nu]), np.array([r]))
            return
        nu, H = mag_heading_numpy(self.x, B, self._declination_rad, m_b)
        self._fuse("mag", float(reading.t_s), H, np.array([nu]), np.array([r]))

    def _pitot_ned(self) -> tuple[float, float, float]:
        """The pitot's axis in NED by the estimated attitude (``R(q) a``, in floats)."""
        qw, qx, qy, qz = self.x[0:4].tolist()
        ax, ay, az = self._axis_l
        return ((1.0 - 2.0 * (qy * qy + qz * qz)) * ax + 2.0 * (qx * qy - qw * qz) * ay + 2.0 * (qx * qz + qw * qy) * az,
                2.0 * (qx * qy + qw * qz) * ax + (1.0 - 2.0 * (qx * qx + qz * qz)) * ay + 2.0 * (qy * qz - qw * qx) * az,
                2.0 * (qx * qz - qw * qy) * ax + 2.0 * (qy * qz + qw * qx) * ay + (1.0 - 2.0 * (qx * qx + qy * qy)) * az)

    def _density_ratio(self) -> float:
        """``sqrt(rho / rho0)``, equivalent over true airspeed, from the last barometer reading
        (sea level's without one)."""
        b = self._last_baro
        rho = b[2] / (_R_AIR * b[3]) if b is not None else _RHO0
        return math.sqrt(rho / _RHO0)

    def pitot_level(self) -> bool:
        """The pitot's axis, by the estimated attitude, within ``airspeed_max_elevation_deg`` of the
        horizontal: only then does its reading tell the (horizontal) wind."""
        return abs(self._pitot_ned()[2]) <= self._sin_max_elevation

    def pitot_wind(self, reading, max_age_s: float = 0.1) -> tuple[float, float] | None:
        """The wind north and east (m/s) that makes the estimated air velocity along the pitot
        what ``reading`` (an :class:`~sitl.sensors.airspeed.AirspeedReading`) says, changed from
        the filter's along the pitot's horizontal direction only; None where the reading is not
        fused (too old, below ``airspeed_min_mps``, the pitot steep, on the ground, not aligned)."""
        if (reading is None or self._on_ground or not (self.aligned and self.position_initialised)
                or self.t_s - float(reading.t_s) > max_age_s):
            return None
        ias = float(reading.indicated_airspeed_mps)
        if ias < self.params.airspeed_min_mps:
            return None
        an, ae, ad = self._pitot_ned()
        if abs(ad) > self._sin_max_elevation:            # (pitot_level's test, the axis at hand)
            return None
        vn, ve, vd, wn, we = self.x[4:7].tolist() + self.x[16:18].tolist()
        # the reading's true airspeed along the axis less the estimate's; the wind moves against it
        d = ias / self._density_ratio() - (an * (vn - wn) + ae * (ve - we) + ad * vd)
        h2 = an * an + ae * ae                         # >= cos^2 of the elevation limit
        return wn - d * an / h2, we - d * ae / h2

    def _after_airspeed(self, t_s: float, accepted: bool, tas_mps: float) -> None:
        """After an airspeed fusion (``accepted`` or not, the reading's true airspeed ``tas_mps``):
        flying forward, "no sideslip" fused, and the wind reset to the airspeed once the airspeed
        has been rejected for ``wind_reset_timeout_s`` (a sideslip's rejection does not count: the
        tail-sitter's roll-outs have some)."""
        if not self._fly_forward:
            self._air_rejected_since = None
            return
        self._fuse_sideslip(t_s)
        if accepted:
            self._air_rejected_since = None
        elif self._air_rejected_since is None:
            self._air_rejected_since = t_s
        elif t_s - self._air_rejected_since >= self.params.wind_reset_timeout_s - 1e-9:
            self._reset_wind(tas_mps)
            self._air_rejected_since = None

    def _reset_wind(self, tas_mps: float) -> None:
        """The wind set so that the air flows along the pitot at ``tas_mps`` (its horizontal part),
        its covariance to the prior's, uncorrelated."""
        x, P = self.x, self.P
        an, ae, _ = self._pitot_ned()
        x[16] = x[4] - tas_mps * an
        x[17] = x[5] - tas_mps * ae
        P[WIND:WIND + 2, :] = 0.0
        P[:, WIND:WIND + 2] = 0.0
        P[WIND:WIND + 2, WIND:WIND + 2] = self.params.wind_init_sigma_mps ** 2 * np.eye(2)
        self.wind_resets += 1

    def _fuse_sideslip(self, t_s: float) -> Innovation | None:
        """Fuse "no sideslip" (``beta = v / u`` of the air velocity in body axes, zero), flying
        forward and turning about the vertical slower than ``sideslip_max_turn_radps``, at most
        every ``sideslip_interval_s``; called where an airspeed reading is fused. The innovation
        (None: not due)."""
        if not self._fly_forward or t_s < self._next_sideslip_s:
            return None
        p = self.params
        x = self.x
        R = quat_to_dcm(x[0:4])
        if abs(float(R[2] @ (self._w_imu - x[10:13]))) > p.sideslip_max_turn_radps:
            return None                                     # turning: not due
        self._next_sideslip_s = t_s + p.sideslip_interval_s - 1e-9
        air_b = R.T @ (x[4:7] - np.array([x[16], x[17], 0.0]))
        u, v = float(air_b[0]), float(air_b[1])
        if u < p.airspeed_min_mps:
            return None
        g = np.array([-v / (u * u), 1.0 / u, 0.0])          # d beta / d air_b
        H = np.zeros((1, N_ERROR))
        H[0, TH:TH + 3] = g @ skew(air_b)
        gv = R @ g                                           # (g R^T)^T
        H[0, VEL:VEL + 3] = gv
        H[0, WIND:WIND + 2] = -gv[:2]
        return self._fuse("sideslip", t_s, H, np.array([-v / u]), np.array([p.sideslip_noise_sigma_rad ** 2]))

    def update_airspeed(self, reading) -> None:
        """Fuse an airspeed reading (:class:`sitl.sensors.airspeed.AirspeedReading`): its indicated
        airspeed along the pitot, above ``airspeed_min_mps`` only."""
        ias = float(reading.indicated_airspeed_mps)
        if (not (self.aligned and self.position_initialised) or ias < self.params.airspeed_min_mps or self._on_ground
                or not self.pitot_level()):
            return
        x = self.x
        k = self._density_ratio()
        sigma = self.params.airspeed_noise_sigma_Pa / (_RHO0 * ias)      # d IAS / d dp = 1 / (rho0 IAS)
        if self.use_jit:
            pred = self._airspeed_row(x, self._axis, k, self._H3, self._R3)
            inn = self._fuse("airspeed", float(reading.t_s), self._H3, np.array([ias - pred]), np.array([sigma ** 2]))
        else:
            pred, H = airspeed_numpy(x, self._axis, k)
            inn = self._fuse("airspeed", float(reading.t_s), H, np.array([ias - pred]), np.array([sigma ** 2]))
        self._after_airspeed(float(reading.t_s), inn.accepted, ias / k)

    def process(self, sample) -> None:
        """Take a tick's sensor sample (:class:`sitl.sensors.tick.SensorSample`, or anything with
        ``imu``, ``mag``, ``baro``, ``gps``, ``airspeed``): predict with the IMU, then fuse each
        reading that is new (its ``t_s`` not seen before).

        With the kernels, once aligned and positioned, the prediction and the magnetometer, barometer
        and airspeed updates are one compiled call (:func:`autopilot.estimation.kernels.tick_kernel`,
        the same numbers as the separate updates)."""
        if self._tick is not None and self.aligned and self.position_initialised and self.home_altitude_m is not None:
            self._process_compiled(sample)
            return
        imu = sample.imu
        if imu is not None and self._fresh("imu", imu.t_s):
            self.predict(imu.t_s, imu.accel_mps2, imu.gyro_radps)
        for name, fuse in (("mag", self.update_mag), ("baro", self.update_baro), ("gps", self.update_gps),
                           ("airspeed", self.update_airspeed)):
            r = getattr(sample, name)
            if r is not None and self._fresh(name, r.t_s):
                fuse(r)

    def _process_compiled(self, sample) -> None:
        """:meth:`process` in one compiled call (but the GPS, and the airspeed after it, at a tick
        with a GPS reading: the updates keep their order)."""
        seen = self._seen
        todo = 0
        f = w = m_b = _NO_VECTOR
        dt = h = ias = k = r_air = 0.0
        imu = sample.imu
        if imu is not None and seen.get("imu") != imu.t_s:
            seen["imu"] = imu.t_s
            t_imu = float(imu.t_s)
            dt = t_imu - self.t_s
            if dt > 0.0:
                todo = 1
                f = np.asarray(imu.accel_mps2, dtype=float)
                w = np.asarray(imu.gyro_radps, dtype=float)
                self._w_imu = w
        mag = sample.mag
        if mag is not None and seen.get("mag") != mag.t_s:
            seen["mag"] = mag.t_s
            todo |= 2
            m_b = np.asarray(mag.field_body_nT, dtype=float)
        baro = sample.baro
        if baro is not None and seen.get("baro") != baro.t_s:
            seen["baro"] = baro.t_s
            h = float(baro.pressure_altitude_m)
            self._last_baro = (float(baro.t_s), h, float(baro.pressure_Pa), float(baro.temperature_K))
            todo |= 4
        gps = sample.gps
        gps_new = gps is not None and seen.get("gps") != gps.t_s
        if gps_new:
            seen["gps"] = gps.t_s
        air = sample.airspeed
        air_new = air is not None and seen.get("airspeed") != air.t_s
        if air_new:
            seen["airspeed"] = air.t_s
            if not gps_new:                          # (else after the GPS, below)
                air_new = False
                ias = float(air.indicated_airspeed_mps)
                if ias >= self.params.airspeed_min_mps and not self._on_ground and self.pitot_level():
                    k = self._density_ratio()
                    r_air = (self.params.airspeed_noise_sigma_Pa / (_RHO0 * ias)) ** 2
                    todo |= 8
        if todo & 1 and self._on_ground:
            todo |= 16                               # the prediction with the wind held
        if todo:
            res = self._tick_res
            self._tick(self.x, self.P, f, w, dt, self._tick_c, self._f_body, self._acc_ned, m_b, h,
                       self.home_altitude_m, ias, k, r_air, todo, res, self._scratch)
            if todo & 1:
                self.t_s = t_imu
            if todo & 14:
                rows = res.tolist()
                if todo & 2:
                    self._record("mag", float(mag.t_s), rows[0])
                if todo & 4:
                    self._record("baro", float(baro.t_s), rows[1])
                if todo & 8:
                    self._record("airspeed", float(air.t_s), rows[2])
                    self._after_airspeed(float(air.t_s), rows[2][0] <= self._threshold["airspeed"], ias / k)
        if gps_new:
            self.update_gps(gps)
        if air_new:
            self.update_airspeed(air)

    def _fuse_gps_compiled(self, t: float, pos, vel, L: float, sh: float, sv: float, ss: float) -> tuple[bool, bool]:
        """:meth:`update_gps`'s two fusions (velocity, then position) in one compiled call
        (:func:`~autopilot.estimation.kernels.gps_kernel`, the same numbers as :meth:`_fuse`'s); returns
        whether each was accepted."""
        x = self.x
        R = quat_to_dcm(x[0:4])
        H = self._H_gps_vel
        # (skew(f) filled in place: the same matrix, without building one from lists)
        sk = self._skew_f
        f0, f1, f2 = self._f_body.tolist()
        sk[0, 1], sk[0, 2], sk[1, 0], sk[1, 2], sk[2, 0], sk[2, 1] = -f2, f1, f2, -f0, -f1, f0
        LR = L * R
        H[:, TH:TH + 3] = LR @ sk
        H[:, BA:BA + 3] = LR
        m = self._H_gps_pos.shape[0]
        res = self._gps_res
        th = self._threshold
        self._gps_kernel(x, self.P, H, self._H_gps_pos, m, vel, pos, self._acc_ned, L, ss * ss, sh * sh, sv * sv,
                         th["gps_vel"], th["gps_pos"], res, *self._gps_scratch)
        rows = res.tolist()
        return self._record_gps("gps_vel", t, rows[0], 3), self._record_gps("gps_pos", t, rows[1], m)

    def _record_gps(self, name: str, t_s: float, row, m: int) -> bool:
        """A GPS fusion's innovation and counters from :func:`~autopilot.estimation.kernels.gps_kernel`'s
        ``row`` (NIS, innovation (3), its covariance (3 x 3)) of dimension ``m``, as :meth:`_fuse` keeps
        them; returns whether it was accepted."""
        nis = row[0]
        threshold = self._threshold[name]
        S = np.array(row[4:13]).reshape(3, 3)[:m, :m].copy()
        return self._keep(name, Innovation(t_s, np.array(row[1:1 + m]), S, nis, nis / threshold,
                                           nis <= threshold)).accepted

    def _record(self, name: str, t_s: float, row) -> None:
        """A scalar measurement's innovation and counters (``row``: NIS, innovation, its variance), as
        :meth:`_fuse` keeps them (the innovation made an object when :attr:`innovations` is read)."""
        if row[0] <= self._threshold[name]:
            self.fused[name] += 1
        else:
            self.rejected[name] += 1
        inn = self._innovations
        if name not in inn:
            inn[name] = None                         # its place in the order of the first ones
        self._pending[name] = (t_s, row)

    def _fresh(self, name: str, t_s: float) -> bool:
        if self._seen.get(name) == t_s:
            return False
        self._seen[name] = t_s
        return True


def error_state(f: Eskf, quaternion, velocity_ned_mps, position_ned_m, gyro_bias_radps, accel_bias_mps2,
                wind_ne_mps, baro_offset_m: float) -> np.ndarray:
    """The true error state ``dx`` (18) of the filter ``f`` given the truth (units of the module
    table): ``q_true = q (x) Exp(dtheta)``, the other states true minus estimated."""
    x = f.x
    q_err = quat_multiply(x[0:4] * np.array([1.0, -1.0, -1.0, -1.0]), np.asarray(quaternion, dtype=float))
    return np.concatenate([rotation_vector(q_err), np.asarray(velocity_ned_mps) - x[4:7],
                           np.asarray(position_ned_m) - x[7:10], np.asarray(gyro_bias_radps) - x[10:13],
                           np.asarray(accel_bias_mps2) - x[13:16], np.asarray(wind_ne_mps) - x[16:18],
                           [baro_offset_m - x[18]]])
