"""The sensors as the loop samples them: once per controller tick, into the truth sample.

``python -m sitl --sensors modelled`` gives the loop a :class:`TickSensors`; at every controller
tick it samples the suite (:class:`sitl.sensors.suite.SensorSuite`) from the truth and puts a
:class:`SensorSample` (the latest reading of each sensor) on the
:class:`sitl.controller.TruthSample` the controller receives (its ``sensors`` field).
``--sensors ideal`` (the default) attaches nothing (``sensors`` is None): the loop does no work
for the sensors at all, and whoever wants noiseless readings makes them from two consecutive
truth samples with :class:`IdealSensors` (the MAVLink face does, for its raw-sensor messages).

Simplifications (named)
-----------------------
* **Sensors sampled at the controller tick.** The IMU reports at every tick (its ``rate_hz`` is
  replaced by the tick rate, 100 Hz for the 100 Hz autopilot); the other sensors are sampled when
  due at their own rates, checked at ticks (a sensor faster than the tick gives one reading a
  tick). The GPS's latency history is fed at ticks (the latency is resolved to a tick).
* **A delta-velocity / delta-angle IMU.** Its reading at the tick ``t1`` is the mean over the tick
  ``[t0, t1]`` just flown: the mean specific force is ``R^T ((v1 - v0) / T - g)`` from the NED
  velocities at the tick's ends (exact in NED; rotated into body axes with the mid-tick attitude,
  the normalised mean of the two quaternions), and the mean rate is the rotation vector of
  ``q0* q1`` over ``T`` (exact for a rotation about a fixed axis; no coning term). No per-physics-step
  work is needed. Its white noise is that of an averaged sample, ``density / sqrt(T)``; the rotor
  vibration is likewise each sinusoid's mean over the tick (:mod:`sitl.sensors.imu`: its response
  ``sinc(omega T / 2)``, zero for a rotor turning once a tick), at the rotor speeds of ``t1``.
  At the first tick (and after the state was set from outside) there is no previous tick: the
  acceleration is taken as zero and the rates as the truth's.
* **Compiled.** With numba (:attr:`TickSensors.use_jit`) the IMU, magnetometer, barometer and
  airspeed samples of a tick are one call of :func:`sitl.sensors.kernels.tick_kernel`, the same
  arithmetic in the same order on the models' state arrays: the readings are those of the models'
  ``sample`` methods, bit for bit. The same call records the truth in the GPS's latency history;
  the GPS reading (at its 5 Hz) and the faults are made in Python.
* **VIBRATION** is ArduPilot's measure of the accelerometer's high-frequency content: each
  axis's reading minus its 5 Hz low-pass, squared and low-passed at 2 Hz, square-rooted
  (m/s^2 RMS), of the tick's readings: the vibration as the tick-mean IMU reads it (aliased into
  the 0-50 Hz band at 100 Hz), not the imbalance's own amplitude; the clipping count is of
  accelerometer samples with an axis at its range.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from sitl.geodesy import DEFAULT_HOME
from sitl.physics.atmosphere import isa
from sitl.sensors.airspeed import AirspeedReading, indicated_airspeed_mps
from sitl.sensors.barometer import BarometerReading
from sitl.sensors.faults import FaultState, SensorFaults
from sitl.sensors.frames import ned_to_body_floats
from sitl.sensors.gps import GpsReading
from sitl.sensors.imu import ImuReading
from sitl.sensors.magnetometer import MagnetometerReading, earth_field_ned_nT
from sitl.sensors.params import SensorParams, sensor_params
from sitl.sensors.sampling import US_PER_S
from sitl.sensors.suite import SensorSuite

__all__ = ["SensorSample", "TickSensors", "IdealSensors", "tick_mean_specific_force", "tick_mean_rates",
           "STANDARD_GRAVITY"]

STANDARD_GRAVITY = 9.80665

#: ArduPilot's vibration filters (AP_InertialSensor): the high-pass corner and the RMS low-pass
_VIBE_FLOOR_HZ = 5.0
_VIBE_RMS_HZ = 2.0
#: the rotor speeds of a truth sample without rotors (the kernel wants an array)
_NO_ROTORS = np.zeros(0)
_new = tuple.__new__


class SensorSample(NamedTuple):
    """What the sensors read, as of one tick: the latest reading of each (None before its first).

    Attributes
    ----------
    t_s : float
        The tick's time (s); each reading has its own ``t_s``.
    imu, mag, baro, gps, airspeed
        :class:`~sitl.sensors.imu.ImuReading`, ``MagnetometerReading``, ``BarometerReading``,
        ``GpsReading``, ``AirspeedReading`` (or None).
    vibration_mps2 : tuple of 3 floats
        The accelerometer's high-frequency content per axis (m/s^2 RMS, ArduPilot's VIBRATION).
    accel_clipping : int
        Accelerometer samples with an axis at its range, since the start.
    """
    t_s: float
    imu: ImuReading | None
    mag: MagnetometerReading | None
    baro: BarometerReading | None
    gps: GpsReading | None
    airspeed: AirspeedReading | None
    vibration_mps2: tuple = (0.0, 0.0, 0.0)
    accel_clipping: int = 0


def _qlist(q):
    return q.tolist() if type(q) is np.ndarray else [float(a) for a in q]


def tick_mean_specific_force(v0, v1, q0, q1, T: float, gravity_mps2: float = STANDARD_GRAVITY) -> tuple:
    """The mean specific force over a tick of ``T`` s, body axes (m/s^2): ``R_mid^T ((v1 - v0) / T - g)``.

    ``v0``, ``v1``: NED velocities at the tick's ends; ``q0``, ``q1``: the attitudes there
    (body -> NED, scalar first); ``R_mid`` is the rotation of their normalised mean (the nearer of
    ``q1`` and ``-q1``). In NED the mean is exact (the mean acceleration is the velocity change
    over the time); the rotation with the mid-tick attitude is exact for a constant attitude.
    """
    return _mean_specific_force(_qlist(v0), _qlist(v1), _qlist(q0), _qlist(q1), T, gravity_mps2)


def _mean_specific_force(w0, w1, a0, a1, T, gravity_mps2):
    """:func:`tick_mean_specific_force` on lists of floats."""
    if a0[0] * a1[0] + a0[1] * a1[1] + a0[2] * a1[2] + a0[3] * a1[3] < 0.0:
        a1 = [-c for c in a1]
    m = [a0[i] + a1[i] for i in range(4)]
    n = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2] + m[3] * m[3])
    m = [c / n for c in m] if n > 0.0 else a1
    inv = 1.0 / T
    return ned_to_body_floats(m, ((w1[0] - w0[0]) * inv, (w1[1] - w0[1]) * inv,
                                  (w1[2] - w0[2]) * inv - gravity_mps2))


def tick_mean_rates(q0, q1, T: float) -> tuple:
    """The mean body rates over a tick (rad/s): the rotation vector of ``q0* q1`` (the body-frame
    attitude change) over ``T``; exact for a rotation about a fixed axis."""
    return _mean_rates(_qlist(q0), _qlist(q1), T)


def _mean_rates(a0, a1, T):
    """:func:`tick_mean_rates` on lists of floats."""
    w0, x0, y0, z0 = a0
    w1, x1, y1, z1 = a1
    # conj(q0) * q1
    w = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
    x = w0 * x1 - x0 * w1 - y0 * z1 + z0 * y1
    y = w0 * y1 + x0 * z1 - y0 * w1 - z0 * x1
    z = w0 * z1 - x0 * y1 + y0 * x1 - z0 * w1
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    k = (2.0 * math.atan2(s, w) / s if s > 1e-12 else 2.0 / max(w, 1e-300)) / T
    return (k * x, k * y, k * z)


def _tick_means(prev, t_s, v1, q1, rates, gravity_mps2):
    """The IMU's truth over the tick ending at ``t_s``: ``(specific force, rates)`` in body axes,
    the tick means from ``prev = (t0_s, v0, q0)`` (float lists); with no previous tick (None, or not
    earlier) the vehicle at rest at attitude ``q1`` and the instantaneous ``rates``."""
    if prev is not None and t_s > prev[0]:
        T = t_s - prev[0]
        return _mean_specific_force(prev[1], v1, prev[2], q1, T, gravity_mps2), _mean_rates(prev[2], q1, T)
    return ned_to_body_floats(q1, (0.0, 0.0, -gravity_mps2)), rates


def _air_body(q1, v1, wind_ned):
    """The velocity through the air in body axes (m/s) from the NED velocity and wind (float lists)."""
    return ned_to_body_floats(q1, (v1[0] - wind_ned[0], v1[1] - wind_ned[1], v1[2] - wind_ned[2]))


class TickSensors:
    """The suite sampled once per controller tick (see the module notes).

    Parameters
    ----------
    suite : SensorSuite
        Its IMU should run at the tick rate (:meth:`for_vehicle` builds it so).
    tick_s : float
        The controller tick (s).
    gravity_mps2 : float
        The plant's gravity (the vehicle file's ``environment.gravity_mps2``): at rest the
        accelerometer reads exactly ``-g`` up.

    Attributes
    ----------
    faults : sitl.sensors.faults.SensorFaults
        The faults in force, applied to every sample's readings (none by default: the models'
        readings, bit for bit); the loop hands it to the controller (its SIM_* parameters).
    """

    def __init__(self, suite: SensorSuite, tick_s: float, gravity_mps2: float = STANDARD_GRAVITY,
                 use_jit: bool | None = None):
        self.suite = suite
        self.tick_s = float(tick_s)
        self.g = float(gravity_mps2)
        p = suite.imu.params
        self._accel_range = float(p.accel_range_mps2)
        self._air_axis = suite.airspeed.axis
        #: the faults in force (:mod:`sitl.sensors.faults`), read at every sample; set its attributes
        self.faults = SensorFaults()
        self._fault_state = FaultState(suite.seed)
        fs = 1.0 / self.tick_s
        self._a_floor = 1.0 / (1.0 + fs / (2.0 * math.pi * _VIBE_FLOOR_HZ))
        self._a_rms = 1.0 / (1.0 + fs / (2.0 * math.pi * _VIBE_RMS_HZ))
        if use_jit is None:
            from sitl.sensors.kernels import JIT_ENABLED as use_jit
        #: sampled by the compiled kernel (:mod:`sitl.sensors.kernels`; the same readings, bit for bit)
        #: rather than by the models' Python ``sample`` methods
        self.use_jit = bool(use_jit)
        #: the truth sample's type whose last field is ``sensors`` (attach's one-tuple path)
        self._attach_kind = None
        if self.use_jit:
            self._share_state()
        self.reset()

    def _share_state(self) -> None:
        """The models' state moved into arrays the kernel takes (the models keep views of them)."""
        from sitl.sensors import kernels as K
        s = self.suite
        imu, mag, baro, air = s.imu, s.mag, s.baro, s.airspeed
        sensors = (imu, mag, baro, air)
        block = imu.normals.block
        if any(x.normals.block != block or x.normals.buffer.shape[0] != block for x in sensors):
            raise ValueError("the sensors' noise streams must have blocks of one size")
        bufs, pos = np.empty((4, block)), np.zeros(4, dtype=np.int64)
        sched = np.zeros((5, 4))             # the four's schedules and the GPS's
        dyn = np.zeros(19)                   # IMU bias walk, scale, turn-on bias; the barometer's drift
        for k, x in enumerate(sensors):
            x.normals.share(bufs[k], pos[k:k + 1])
        for k, x in enumerate(sensors + (s.gps,)):
            sched[k] = x.schedule
            x.schedule = sched[k]
        for i, name in enumerate(("_walked", "_scale", "_b0")):
            dyn[6 * i:6 * i + 6] = getattr(imu, name)
            setattr(imu, name, dyn[6 * i:6 * i + 6])
        dyn[18] = baro.drift[0]
        baro.drift = dyn[18:19]
        self._kernel, self._vibration_kernel = K.tick_kernel, K.vibration_kernel
        self._due = (K.MAG_DUE, K.BARO_DUE, K.AIRSPEED_DUE, K.GPS_DUE)
        self._gps_full = K.GPS_FULL
        self._par = K.pack_params(s, self.g, self.tick_s, self._a_floor, self._a_rms)
        self._state = np.zeros(K.N_STATE)
        self._out = np.zeros(K.N_OUT)
        self._streams = tuple(x.normals for x in sensors)
        self._temperature_lsb = float(baro.params.temperature_lsb_K)
        e12 = np.ascontiguousarray(np.hstack([imu.e1, imu.e2]), dtype=float).reshape(-1, 6)
        self._gps_delayed = self._out[18:24]
        self._arrays = (self._par, self._state, e12, sched, dyn, imu._phase, bufs, pos, self._out, s.gps.history,
                        s.gps.history_meta)

    @classmethod
    def for_vehicle(cls, vehicle, tick_s: float, home=None, seed: int | None = None) -> "TickSensors":
        """The vehicle's suite (its ``[sensors]`` table, seed ``sensors.seed`` unless ``seed``), the IMU at
        the tick rate; ``home`` (lat, lon, alt) the NED origin (default: ArduPilot's CMAC at the
        vehicle's home altitude)."""
        env = vehicle.params.environment
        if home is None:
            home = (DEFAULT_HOME[0], DEFAULT_HOME[1], env.home_altitude_m)
        params = sensor_params(vehicle)
        params = replace(params, imu=replace(params.imu, rate_hz=1.0 / float(tick_s)))
        axes = [r.axis for r in vehicle.params.rotors]
        suite = SensorSuite(params, seed, home, env.temperature_offset_K, axes)
        return cls(suite, tick_s, env.gravity_mps2)

    def warm_up(self) -> None:
        """Load (or on a fresh machine compile) the compiled kernels now, on copies of the state (which
        stays untouched), not inside the first tick of a paced run."""
        if not self.use_jit:
            return
        a = [x.copy() for x in self._arrays]
        v, q = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
        self._kernel(0, 0.0, v, q, v, _NO_ROTORS, False, v, v, True, *a)
        self._vibration_kernel(v, a[0], a[1])

    def reset(self, seed: int | None = None) -> None:
        """Every sensor restarted (:meth:`SensorSuite.reset`), no previous tick."""
        self.suite.reset(seed)
        self._fault_state.reset(self.suite.seed)
        if self.use_jit:
            self._state[:] = 0.0
        self._prev = None
        self._latest = [None] * 5
        self._lp = None
        self._ms = [0.0, 0.0, 0.0]
        self._clip = 0

    def discontinuity(self) -> None:
        """The state was set from outside (a reset of the vehicle): forget the previous tick and the
        GPS's history (it would interpolate across the jump)."""
        self._prev = None
        if self.use_jit:
            self._state[0] = 0.0
        self.suite.gps.clear_history()

    def sample(self, truth) -> SensorSample:
        """Sample the sensors at the truth sample's time: the IMU always, the others when due."""
        if self.use_jit:
            return self._sample_compiled(truth)
        return self._sample_reference(truth)

    def _sample_compiled(self, truth) -> SensorSample:
        """:meth:`sample` by the compiled kernel (the same readings as :meth:`_sample_reference`)."""
        t_s = float(truth.t_s)
        t_us = int(round(t_s * 1e6))
        faults = self.faults if self.faults.active() else None
        rotors = truth.rotor_speeds_radps
        v1 = truth.velocity_ned_mps
        truth_args = (t_us, t_s, v1, truth.quaternion, truth.rates_radps, _NO_ROTORS if rotors is None else rotors,
                      rotors is not None, truth.position_ned_m, truth.wind_ned_mps, faults is None)
        due = self._kernel(*truth_args, *self._arrays)
        if due < 0:                                  # a noise block used up: the next one drawn, as take() would
            for k, stream in enumerate(self._streams):
                if -due & (1 << k):
                    stream.refill()
            if -due & self._gps_full:                # the GPS's history full: grown, as Gps.record would
                gps = self.suite.gps
                gps.grow_history()
                self._arrays = self._arrays[:-2] + (gps.history, gps.history_meta)
            due = self._kernel(*truth_args, *self._arrays)
        o = self._out
        ts = t_us / US_PER_S                         # the readings' time (Sensor._step's)
        acc_gyro = o[0:6].copy()
        # (the readings made by tuple.__new__, as NamedTuple's __new__ does, without its Python frame)
        imu = _new(ImuReading, (ts, acc_gyro[0:3], acc_gyro[3:6]))
        fst = self._fault_state
        if faults is not None:
            imu = fst.imu(faults, imu)
            self._vibration_kernel(imu.accel_mps2, self._par, self._state)
        elif fst.stuck_imu is not None or fst.frozen_baro is not None:
            fst.stuck_imu = fst.frozen_baro = None          # the faults were cleared
        latest = self._latest
        latest[0] = imu
        mag_due, baro_due, air_due, gps_due = self._due
        if due & mag_due and (faults is None or not faults.mag_fail):
            latest[1] = _new(MagnetometerReading, (ts, o[6:9].copy()))
        if due & baro_due:
            pres, temp, dp = o[9:12].tolist()
            b = _new(BarometerReading, (ts, pres, round(temp, 9) if self._temperature_lsb > 0.0 else temp))
            if faults is not None:
                b = fst.baro(faults, b)
            if b is not None:
                latest[2] = b
        if due & gps_due:                            # (the kernel recorded the truth in its history)
            gps = self.suite.gps
            g = gps.read(t_us, self._gps_delayed)
            latest[3] = g if faults is None else fst.gps(faults, g, gps.earth)
        if due & air_due:
            dp = float(o[11])
            a = _new(AirspeedReading, (ts, dp, indicated_airspeed_mps(dp)))
            latest[4] = a if faults is None else fst.airspeed(faults, a, indicated_airspeed_mps)
        m0, m1, m2, clip = self._state[13:17].tolist()
        return _new(SensorSample, (t_s, imu, latest[1], latest[2], latest[3], latest[4],
                                   (math.sqrt(m0), math.sqrt(m1), math.sqrt(m2)), int(clip)))

    def _sample_reference(self, truth) -> SensorSample:
        """:meth:`sample` by the models' own ``sample`` methods (without numba; the kernel's reference)."""
        s = self.suite
        t_s = float(truth.t_s)
        t_us = int(round(t_s * 1e6))
        v1 = truth.velocity_ned_mps
        q1, vl = truth.quaternion.tolist(), v1.tolist()
        f, w = _tick_means(self._prev, t_s, vl, q1, truth.rates_radps, self.g)
        self._prev = (t_s, vl, q1)
        imu = s.imu.sample(t_us, f, w, truth.rotor_speeds_radps)
        faults = self.faults if self.faults.active() else None
        fst = self._fault_state
        if faults is not None:
            imu = fst.imu(faults, imu)
        elif fst.stuck_imu is not None or fst.frozen_baro is not None:
            fst.stuck_imu = fst.frozen_baro = None          # the faults were cleared
        latest = self._latest
        latest[0] = imu
        # vibration: ArduPilot's high-pass, square, low-pass, root
        acc = imu.accel_mps2.tolist()
        lp = self._lp
        if lp is None:
            lp = self._lp = list(acc)
        af, ar, ms = self._a_floor, self._a_rms, self._ms
        rng = self._accel_range - 1e-9
        clipped = False
        for i in range(3):
            lp[i] += af * (acc[i] - lp[i])
            d = acc[i] - lp[i]
            ms[i] += ar * (d * d - ms[i])
            if abs(acc[i]) >= rng:
                clipped = True
        if clipped:
            self._clip += 1
        down = float(truth.position_ned_m[2])
        # (the schedules read directly: poll's time conversions cost more than the check)
        if t_us >= s.mag.next_due_us:
            m = s.mag.sample(t_us, q1)
            if faults is None or not faults.mag_fail:
                latest[1] = m
        if t_us >= s.baro.next_due_us:
            b = s.baro.sample(t_us, down)
            if faults is not None:
                b = fst.baro(faults, b)
            if b is not None:
                latest[2] = b
        g = s.gps.poll(t_us, truth.position_ned_m, v1)          # (records the truth every tick)
        if g is not None:
            latest[3] = g if faults is None else fst.gps(faults, g, s.gps.earth)
        if t_us >= s.airspeed.next_due_us:
            a = s.airspeed.sample(t_us, _air_body(q1, vl, truth.wind_ned_mps.tolist()), down)
            latest[4] = a if faults is None else fst.airspeed(faults, a, indicated_airspeed_mps)
        return SensorSample(t_s, imu, latest[1], latest[2], latest[3], latest[4],
                            (math.sqrt(ms[0]), math.sqrt(ms[1]), math.sqrt(ms[2])), self._clip)

    def attach(self, truth):
        """``truth`` with its ``sensors`` field set to :meth:`sample`'s reading."""
        sample = self.sample(truth)
        kind = type(truth)
        if kind is not self._attach_kind:
            if getattr(kind, "_fields", ())[-1:] != ("sensors",):
                return truth._replace(sensors=sample)
            self._attach_kind = kind
        # (the last field, as in sitl.controller.TruthSample: one tuple made, a third of _replace's cost)
        return _new(kind, truth[:-1] + (sample,))


class IdealSensors:
    """Noiseless readings made from two consecutive truth samples (``--sensors ideal``).

    The IMU reads the tick-mean specific force and rates (the same formulas as the modelled IMU,
    no errors); the magnetometer the Earth's field of the ``[sensors.mag]`` table in body axes
    (its soft and hard iron applied, no noise, no LSB); the barometer the ISA pressure and
    temperature at the true altitude; the airspeed sensor the dynamic pressure along its axis.
    No GPS reading (an ideal receiver is the truth itself). No vibration.

    Parameters
    ----------
    params : SensorParams
    home_altitude_m, temperature_offset_K, gravity_mps2 : float
        The vehicle's environment.
    """

    def __init__(self, params: SensorParams = SensorParams(), home_altitude_m: float = 0.0,
                 temperature_offset_K: float = 0.0, gravity_mps2: float = STANDARD_GRAVITY):
        mp = params.mag
        self.field_ned_nT = tuple(earth_field_ned_nT(mp.total_intensity_nT, mp.declination_deg,
                                                     mp.inclination_deg).tolist())
        self._soft = [tuple(float(v) for v in row) for row in mp.soft_iron]
        self._hard = tuple(float(v) for v in mp.hard_iron_nT)
        self._axis = tuple(float(a) for a in params.airspeed.axis)
        self.home_altitude_m = float(home_altitude_m)
        self.temperature_offset_K = float(temperature_offset_K)
        self.g = float(gravity_mps2)

    @classmethod
    def for_vehicle(cls, vehicle, home_altitude_m: float | None = None) -> "IdealSensors":
        env = vehicle.params.environment
        alt = env.home_altitude_m if home_altitude_m is None else float(home_altitude_m)
        return cls(sensor_params(vehicle), alt, env.temperature_offset_K, env.gravity_mps2)

    def warm_up(self) -> None:
        """Load (or on a fresh machine compile) the compiled kernel of :meth:`sample` (the standard
        atmosphere) now, not inside the first tick that sends a raw-sensor message: its first call
        from Python loads it from numba's cache, about 5 ms, a late tick of a paced run."""
        isa(self.home_altitude_m, self.temperature_offset_K)

    def sample(self, prev, truth) -> SensorSample:
        """The readings at ``truth`` after the tick that started at ``prev`` (None: no previous tick,
        the acceleration taken as zero)."""
        t_s = float(truth.t_s)
        q1, vw = _qlist(truth.quaternion), _qlist(truth.velocity_ned_mps)
        before = None if prev is None else (float(prev.t_s), _qlist(prev.velocity_ned_mps), _qlist(prev.quaternion))
        f, w = _tick_means(before, t_s, vw, q1, truth.rates_radps, self.g)
        imu = ImuReading(t_s, np.array(f), np.array(w))
        bb = ned_to_body_floats(q1, self.field_ned_nT)
        mag = MagnetometerReading(t_s, np.array([r[0] * bb[0] + r[1] * bb[1] + r[2] * bb[2] + h
                                                 for r, h in zip(self._soft, self._hard)]))
        down = float(truth.position_ned_m[2])
        rho, temp, pres, _ = isa(self.home_altitude_m - down, self.temperature_offset_K)
        baro = BarometerReading(t_s, float(pres), float(temp))
        air = _air_body(q1, vw, _qlist(truth.wind_ned_mps))
        ax = self._axis
        u = air[0] * ax[0] + air[1] * ax[1] + air[2] * ax[2]
        dp = 0.5 * rho * u * abs(u)
        return SensorSample(t_s, imu, mag, baro, None, AirspeedReading(t_s, dp, indicated_airspeed_mps(dp)))
