"""IMU: a three-axis accelerometer and a three-axis gyroscope, with rotor vibration.

Input: the truth in body axes (FRD): the specific force ``f`` (m/s^2, what an ideal
accelerometer measures: ``R^T (a - g)``, see :func:`sitl.sensors.frames.specific_force_body`),
the body rates ``w`` (rad/s), and the rotor speeds (rad/s).  Each axis of each instrument reads::

    y = quantise(saturate((1 + s) (x + v) + b0 + b(t) + n))

* ``x``: the truth (``f`` or ``w``);
* ``v``: vibration (below);
* ``s``: scale-factor error, drawn once per seed, ``N(0, scale_error_sigma_pct / 100)``;
* ``b0``: turn-on bias, drawn once per seed, ``N(0, turn_on_bias_sigma)``;
* ``b(t)``: bias random walk, ``b += K sqrt(dt) N(0, 1)`` with ``K`` the rate random walk
  (``..._bias_random_walk_...``, unit/s/sqrt(Hz)), starting at 0; its Allan deviation is
  ``K sqrt(tau / 3)``;
* ``n``: white noise of density ``N`` (``..._noise_density_...``, unit/sqrt(Hz)), standard
  deviation ``N sqrt(rate_hz)``; its Allan deviation is ``N / sqrt(tau)``;
* saturation at ``+-range``, then rounding to the ``lsb`` (0: none).

**Vibration.** Each rotor ``i`` is taken as slightly out of balance: a force rotating with the
rotor in its disc plane, of amplitude proportional to ``omega_i^2``, read by both instruments::

    u_i(phi) = c * omega_i^2 (cos(phi) e1_i + sin(phi) e2_i)

with ``e1_i, e2_i`` unit vectors of rotor ``i``'s disc plane (perpendicular to its axis),
``phi`` its phase (random per seed at reset) and ``c`` the coefficient
``accel_vibration_mps2_per_radps2`` (accelerometer) or ``gyro_vibration_radps_per_radps2``
(gyroscope).  So vibration is a sinusoid at each rotor's rotation frequency and grows with the
square of its speed, i.e. with throttle.  A sample reads its **mean over the sample interval**,
the phase going from ``phi0`` to ``phi1 = phi0 + omega_i dt``, as an integrating (delta-velocity)
IMU output does::

    v = sum_i sinc(omega_i dt / 2) u_i((phi0 + phi1) / 2),    sinc(x) = sin(x) / x

(the same as ``c omega^2 ((sin phi1 - sin phi0), (cos phi0 - cos phi1)) / (phi1 - phi0)`` in
``e1, e2``, written without its cancellation; exact for a speed constant over the interval, the
speed at the sample).  The response ``sinc(omega dt / 2)`` is 1 at low speed, 0.44 for a 3900 rpm
rotor at 100 Hz and zero where a rotor turns once per sample (``omega dt = 2 pi``): a rotor near the
sample rate does not alias to a slow, large error as a point sample would.  The first sample
(``dt = 0``) is the point value.

Simplifications (named)
-----------------------
* No temperature dependence of bias or scale; no bias instability (flicker) term: the bias is a
  pure random walk, unbounded (over a flight it stays small).
* Scale-factor error per axis only: no cross-axis sensitivity, no misalignment, no g-sensitivity
  of the gyroscope.
* Vibration: one sinusoid per rotor at its rotation frequency (imbalance); no blade-pass
  harmonics, no airframe resonance, no damping of the mount; the same shape in both instruments.
  Each sample is the sinusoid's mean over the sample interval at the speed of the sample (what an
  integrating IMU output gives; exact for a speed constant over the interval, a speed changing
  within it is taken at its end); the phase advances with that speed.
* No anti-aliasing filter beyond that mean: white noise fills the Nyquist band (its sigma that of
  the rate, ``N sqrt(rate_hz)``), and vibration above ``rate_hz / 2`` still aliases, attenuated by
  the mean's ``sinc(omega dt / 2)`` (its sidelobes: at most 0.22 above one turn per sample); no
  digital low-pass filter of the chip.
* The accelerometer is at the centre of gravity (no lever-arm term from rotation).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sitl.physics.params import TomlParams, nonnegative, positive
from sitl.sensors.sampling import Sensor

__all__ = ["ImuParams", "ImuReading", "Imu"]

_DPS = math.pi / 180.0
_G = 9.80665


@dataclass(frozen=True)
class ImuParams(TomlParams):
    """Accelerometer and gyroscope parameters (every key optional).

    Defaults: an ICM-20689 / BMI088 class MEMS IMU of a small UAV flight controller (datasheet
    orders of magnitude, not a copy of one part): gyroscope noise ~0.01 deg/s/sqrt(Hz), range
    +-2000 deg/s on 16 bits; accelerometer noise ~200 ug/sqrt(Hz), range +-16 g on 16 bits;
    turn-on biases as left by a boot-time calibration; bias random walks of the order of the
    Allan-variance figures published for consumer MEMS IMUs; vibration coefficients of an
    imbalance force of ~2 m/s^2 per rotor at a 3900 rpm hover (``c omega^2``, the acceleration the
    imbalance gives the airframe), in the "good" band of common autopilot vibration guidance.

    The coefficient is the imbalance's, a physical quantity, not a reading: a sample reads the
    vibration's mean over its interval (module notes), so the reading is lower than ``c omega^2``
    by ``sinc(omega dt / 2)``; at 400 Hz a 3900 rpm rotor reads 1.9 m/s^2 (0.96 of it), at the
    loop's 100 Hz 0.87 m/s^2 (0.44). The coefficients are kept at the imbalance's figure, so a
    sensor sampled faster reads more of it, as a real one would.
    """

    #: plausible physical range of each key (inclusive; listed in docs/parameters.md)
    BOUNDS = {
        "rate_hz": (1.0, 10000.0),
        "gyro_noise_density_radps_rthz": (0.0, 0.1),
        "gyro_bias_random_walk_radps2_rthz": (0.0, 0.01),
        "gyro_turn_on_bias_sigma_radps": (0.0, 1.0),
        "gyro_scale_error_sigma_pct": (0.0, 20.0),
        "gyro_range_radps": (0.1, 100.0),
        "gyro_lsb_radps": (0.0, 0.1),
        "gyro_vibration_radps_per_radps2": (0.0, 1e-5),
        "accel_noise_density_mps2_rthz": (0.0, 1.0),
        "accel_bias_random_walk_mps3_rthz": (0.0, 1.0),
        "accel_turn_on_bias_sigma_mps2": (0.0, 5.0),
        "accel_scale_error_sigma_pct": (0.0, 20.0),
        "accel_range_mps2": (1.0, 2000.0),
        "accel_lsb_mps2": (0.0, 1.0),
        "accel_vibration_mps2_per_radps2": (0.0, 1e-2),
    }

    #: the rate ArduCopter's main loop consumes the IMU at (the chip samples faster and averages)
    rate_hz: float = field(default=400.0, metadata={"check": positive})
    # gyroscope: 0.014 deg/s/rtHz (BMI088 class) = 2.4e-4 rad/s/rtHz
    gyro_noise_density_radps_rthz: float = field(default=2.5e-4, metadata={"check": nonnegative})
    gyro_bias_random_walk_radps2_rthz: float = field(default=3.0e-5, metadata={"check": nonnegative})
    gyro_turn_on_bias_sigma_radps: float = field(default=0.5 * _DPS, metadata={"check": nonnegative})
    gyro_scale_error_sigma_pct: float = field(default=0.5, metadata={"check": nonnegative})
    gyro_range_radps: float = field(default=2000.0 * _DPS, metadata={"check": positive})
    gyro_lsb_radps: float = field(default=2000.0 / 32768.0 * _DPS, metadata={"check": nonnegative})
    gyro_vibration_radps_per_radps2: float = field(default=2.0e-8, metadata={"check": nonnegative})
    # accelerometer: 200 ug/rtHz = 2.0e-3 m/s^2/rtHz
    accel_noise_density_mps2_rthz: float = field(default=2.0e-3, metadata={"check": nonnegative})
    accel_bias_random_walk_mps3_rthz: float = field(default=4.0e-4, metadata={"check": nonnegative})
    accel_turn_on_bias_sigma_mps2: float = field(default=0.1, metadata={"check": nonnegative})
    accel_scale_error_sigma_pct: float = field(default=0.5, metadata={"check": nonnegative})
    accel_range_mps2: float = field(default=16.0 * _G, metadata={"check": positive})
    accel_lsb_mps2: float = field(default=16.0 * _G / 32768.0, metadata={"check": nonnegative})
    accel_vibration_mps2_per_radps2: float = field(default=1.2e-5, metadata={"check": nonnegative})


class ImuReading(NamedTuple):
    """One IMU sample.

    Attributes
    ----------
    t_s : float
        Sample time (s).
    accel_mps2 : ndarray (3,)
        Specific force measured, body axes (m/s^2).
    gyro_radps : ndarray (3,)
        Body rates measured (rad/s).
    """
    t_s: float
    accel_mps2: np.ndarray
    gyro_radps: np.ndarray


def _disc_axes(axes) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the disc plane of each rotor axis (rows)."""
    a = np.asarray(axes, dtype=float).reshape(-1, 3)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    e1 = np.empty_like(a)
    for i, ax in enumerate(a):
        ref = np.array([0.0, 0.0, 1.0]) if abs(ax[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        v = np.cross(ax, ref)
        e1[i] = v / np.linalg.norm(v)
    return e1, np.cross(a, e1)


class Imu(Sensor):
    """Accelerometer + gyroscope (see the module notes for the model).

    Parameters
    ----------
    params : ImuParams
    seed : int
    rotor_axes_body : array_like (n_rotors, 3), optional
        Thrust axis of each rotor in body axes (the vehicle file's ``rotors[i].axis``), for the
        vibration's plane; default: ``n_rotors`` rotors along body -z (a multirotor's).
    n_rotors : int
        Number of rotors when ``rotor_axes_body`` is not given.

    Examples
    --------
    >>> imu = Imu(ImuParams(), seed=1, n_rotors=4)
    >>> r = imu.sample(0.0, [0.0, 0.0, -9.80665], [0.0, 0.0, 0.0], [0.0] * 4)
    >>> r.accel_mps2.shape, imu.due(0.0005), imu.due(2500)    # 400 Hz: the next sample at 2.5 ms
    ((3,), False, True)
    """

    def __init__(self, params: ImuParams = ImuParams(), seed: int = 0, rotor_axes_body=None, n_rotors: int = 4):
        p = params
        self.params = p
        if rotor_axes_body is None:
            rotor_axes_body = [[0.0, 0.0, -1.0]] * int(n_rotors)
        self.e1, self.e2 = _disc_axes(rotor_axes_body) if len(rotor_axes_body) else (np.zeros((0, 3)),) * 2
        self.n_rotors = self.e1.shape[0]
        self._e12 = [(tuple(a), tuple(b)) for a, b in zip(self.e1.tolist(), self.e2.tolist())]
        # per axis (accelerometer x, y, z, gyroscope x, y, z), as plain floats: on six numbers a
        # loop of float arithmetic costs a third of the numpy calls doing the same
        a, g = (0, 1, 2), (3, 4, 5)
        per = lambda acc, gyr: [acc if i in a else gyr for i in a + g]          # noqa: E731
        self._white = [v * math.sqrt(p.rate_hz) for v in per(p.accel_noise_density_mps2_rthz,
                                                               p.gyro_noise_density_radps_rthz)]
        self._walk = per(p.accel_bias_random_walk_mps3_rthz, p.gyro_bias_random_walk_radps2_rthz)
        self._range = per(p.accel_range_mps2, p.gyro_range_radps)
        self._lsb = per(p.accel_lsb_mps2, p.gyro_lsb_radps)
        self._vib = (p.accel_vibration_mps2_per_radps2, p.gyro_vibration_radps_per_radps2)
        # the state, in arrays updated in place (a compiled kernel may share them, sitl.sensors.kernels):
        # turn-on bias and scale, the bias random walk, the rotors' phases
        self._b0, self._scale, self._walked = np.zeros(6), np.ones(6), np.zeros(6)
        self._phase = np.zeros(self.n_rotors)
        super().__init__(p.rate_hz, seed)

    def _restart(self):
        p = self.params
        three = np.ones(3)
        sig_b0 = np.concatenate([three * p.accel_turn_on_bias_sigma_mps2, three * p.gyro_turn_on_bias_sigma_radps])
        sig_s = np.concatenate([three * p.accel_scale_error_sigma_pct, three * p.gyro_scale_error_sigma_pct]) / 100.0
        # turn-on draws, in this order: bias (6), scale (6), rotor phases (n)
        self.turn_on_bias = sig_b0 * self.rng.standard_normal(6)
        self.scale = 1.0 + sig_s * self.rng.standard_normal(6)
        self._b0[:] = self.turn_on_bias
        self._scale[:] = self.scale
        self._phase[:] = self.rng.uniform(0.0, 2.0 * math.pi, self.n_rotors)
        self._walked[:] = 0.0

    @property
    def phase_rad(self) -> np.ndarray:
        """The rotors' present vibration phases (rad)."""
        return np.array(self._phase)

    @property
    def bias_walk(self) -> np.ndarray:
        """The random-walk part of the biases (accelerometer x, y, z, then gyroscope x, y, z)."""
        return np.array(self._walked)

    @property
    def accel_bias_mps2(self) -> np.ndarray:
        """The accelerometer's present bias (turn-on + random walk), body axes."""
        return self.turn_on_bias[:3] + self.bias_walk[:3]

    @property
    def gyro_bias_radps(self) -> np.ndarray:
        """The gyroscope's present bias (turn-on + random walk), body axes."""
        return self.turn_on_bias[3:] + self.bias_walk[3:]

    def vibration(self, rotor_speeds_radps) -> np.ndarray:
        """The unscaled vibration vector ``sum_i omega_i^2 (cos phi_i e1_i + sin phi_i e2_i)`` at the
        present phases ((rad/s)^2, body axes): its point value (a sample reads its mean over the
        sample interval, :meth:`sample`)."""
        w2 = np.square(np.asarray(rotor_speeds_radps, dtype=float))
        ph = self.phase_rad
        return (w2 * np.cos(ph)) @ self.e1 + (w2 * np.sin(ph)) @ self.e2

    def sample(self, t, specific_force_body_mps2, rates_body_radps, rotor_speeds_radps=None) -> ImuReading:
        """Take a sample at ``t`` (float s or integer us).

        Parameters
        ----------
        specific_force_body_mps2 : array_like (3,)
            True specific force, body axes (m/s^2).
        rates_body_radps : array_like (3,)
            True body rates p, q, r (rad/s).
        rotor_speeds_radps : array_like (n_rotors,), optional
            Rotor speeds (rad/s); None or empty: no vibration.
        """
        t_s, dt = self._step(t)
        noise = self.normals.take(12).tolist()
        x = _floats(specific_force_body_mps2) + _floats(rates_body_radps)
        walked = self._walked.tolist()
        if dt > 0.0:
            sq = math.sqrt(dt)
            walk = self._walk
            for i in range(6):
                walked[i] += walk[i] * sq * noise[6 + i]
        if rotor_speeds_radps is not None and self.n_rotors:
            vx = vy = vz = 0.0
            phase = self._phase.tolist()
            cos, sin = math.cos, math.sin
            for i, (w, (a, b)) in enumerate(zip(_floats(rotor_speeds_radps), self._e12)):
                # the sinusoid's mean over the interval [ph0, ph0 + w dt]: its mid-interval value times
                # sinc(w dt / 2) (the same as (sin ph1 - sin ph0) / (w dt), without its cancellation)
                h = 0.5 * w * dt
                ph0 = phase[i]
                ph = ph0 + w * dt               # (unwrapped: 1e-10 rad of resolution after days)
                phase[i] = ph
                mid = ph0 + h
                k = sin(h) / h if abs(h) > 1e-4 else 1.0 - h * h / 6.0      # (series: exact to round-off)
                w2 = k * w * w
                c, s = w2 * cos(mid), w2 * sin(mid)
                vx += c * a[0] + s * b[0]
                vy += c * a[1] + s * b[1]
                vz += c * a[2] + s * b[2]
            ca, cg = self._vib
            x[0] += ca * vx
            x[1] += ca * vy
            x[2] += ca * vz
            x[3] += cg * vx
            x[4] += cg * vy
            x[5] += cg * vz
            self._phase[:] = phase
        self._walked[:] = walked
        scale, b0, white, rng, lsb = self._scale.tolist(), self._b0.tolist(), self._white, self._range, self._lsb
        y = [0.0] * 6
        for i in range(6):
            v = scale[i] * x[i] + b0[i] + walked[i] + white[i] * noise[i]
            r = rng[i]
            v = r if v > r else (-r if v < -r else v)
            q = lsb[i]
            y[i] = q * round(v / q) if q > 0.0 else v
        return ImuReading(t_s, np.array(y[:3]), np.array(y[3:]))


def _floats(v) -> list:
    """A vector as a list of floats (``tolist`` for an array: the cheapest way out of numpy)."""
    return v.tolist() if type(v) is np.ndarray else [float(a) for a in v]
