"""The sensor suite's tick, compiled: the IMU, magnetometer, barometer and airspeed samples in one call.

:class:`sitl.sensors.tick.TickSensors` samples the suite once per controller tick; on a few
numbers per sensor the Python models (:mod:`sitl.sensors.imu`, ``magnetometer``, ``barometer``,
``airspeed``) spend most of their time in the interpreter's per-operation cost. :func:`tick_kernel`
does the same arithmetic, in the same order (the readings are the same, bit for bit: the tests
compare them), on arrays shared with the models: each sensor's schedule
(:attr:`sitl.sensors.sampling.Sensor.schedule`), its noise block and position
(:class:`sitl.sensors.sampling.NormalStream`, drawn by numpy's generator as before: the kernel only
reads the draws), the IMU's turn-on values, bias walk and rotor phases, the barometer's drift.
The GPS's latency history is a preallocated buffer (:func:`gps_record`, :func:`gps_delayed`, which
:class:`sitl.sensors.gps.Gps` itself calls) that the tick feeds too; the GPS reading (5 Hz: its
error process and the geodetic position) and the faults stay in Python.

Array layouts (float64)
-----------------------
``par`` (:data:`N_PAR`), the constants, packed once (:func:`pack_params`):

=======  ==========================================================
 index    quantity
=======  ==========================================================
 0        gravity (m/s^2)
 1        IMU rate (Hz)
 2-7      IMU white-noise sigma per axis (accel x y z, gyro x y z)
 8-13     IMU bias random walk per axis (unit/s/sqrt(Hz))
 14-19    IMU range per axis; 20-25 its LSB (0: none)
 26, 27   vibration coefficients (accelerometer, gyroscope)
 28       magnetometer rate (Hz); 29-31 the field in NED (nT); 32-40 soft iron (rows); 41-43 hard iron (nT)
 44-46    magnetometer noise sigma, range, LSB (nT)
 47-53    barometer rate (Hz), noise and drift sigma (Pa), drift time constant (s), LSB (Pa), home
          altitude (m), temperature offset (K); 54 the temperature LSB (K)
 55-64    airspeed rate (Hz), axis (3), noise sigma, offset, range, LSB (Pa), home altitude (m),
          temperature offset (K)
 65-67    vibration filters' coefficients (floor, RMS) and the clipping threshold (m/s^2)
=======  ==========================================================

``state`` (:data:`N_STATE`), what the tick itself remembers: 0 a previous tick (1/0), 1 its time
(s), 2-4 its NED velocity, 5-8 its quaternion; 9 the vibration filter started (1/0), 10-12 its
low-pass, 13-15 its mean squares, 16 the clipping count.

``out`` (:data:`N_OUT`): 0-5 the IMU reading (accel, gyro), 6-8 the magnetometer's, 9 the
barometer's pressure (Pa), 10 its temperature before the 9-decimal rounding (K), 11 the airspeed
sensor's differential pressure (Pa); 12-14 the IMU's truth (the tick-mean specific force), 15-17 its
rates (the tick-mean rates).

``par[68]`` is the GPS's latency (us). ``out`` 18-23: the GPS's truth of the latency before the
tick (NED position, velocity), at a tick with a GPS reading due.

GPS history (:class:`sitl.sensors.gps.Gps`): ``hist`` (capacity x 7: time (us), NED position (m),
NED velocity (m/s)), its entries the rows ``meta[0]`` to ``meta[0] + meta[1] - 1`` (``meta``: 2,
int64), oldest first.

Noise streams: ``bufs`` (4 x block) and ``pos`` (4, int64), rows IMU (12 draws a sample),
magnetometer (3), barometer (2), airspeed (1).
"""
from __future__ import annotations

import math

import numpy as np

from sitl._jit import JIT_ENABLED, njit
from sitl.physics.atmosphere import isa

__all__ = ["JIT_ENABLED", "tick_kernel", "vibration_kernel", "pack_params", "gps_record", "gps_delayed", "N_PAR",
           "N_STATE", "N_OUT", "MAG_DUE", "BARO_DUE", "AIRSPEED_DUE", "GPS_DUE", "GPS_FULL"]

N_PAR = 69
N_STATE = 17
N_OUT = 24
#: bits of the kernel's result: the sensors sampled (the GPS: due, for the caller to read) at this tick
MAG_DUE, BARO_DUE, AIRSPEED_DUE, GPS_DUE = 1, 2, 4, 8
#: the bit of a negative result for a full GPS history (the caller grows it, as ``Gps.record`` would)
GPS_FULL = 16


@njit(borrow=True, inline="always")
def _lsb_round(v, q):
    """``q * round(v / q)`` as Python's ``round`` (half to even, never a negative zero); ``q = 0``: ``v``."""
    if q > 0.0:
        r = np.rint(v / q)
        if r == 0.0:
            r = 0.0
        return q * r
    return v


@njit(borrow=True, inline="always")
def _to_body(qw, qx, qy, qz, x, y, z):
    """``R^T v`` (:func:`sitl.sensors.frames.ned_to_body_floats`, the same expressions)."""
    return ((1 - 2 * (qy * qy + qz * qz)) * x + 2 * (qx * qy + qw * qz) * y + 2 * (qx * qz - qw * qy) * z,
            2 * (qx * qy - qw * qz) * x + (1 - 2 * (qx * qx + qz * qz)) * y + 2 * (qy * qz + qw * qx) * z,
            2 * (qx * qz + qw * qy) * x + 2 * (qy * qz - qw * qx) * y + (1 - 2 * (qx * qx + qy * qy)) * z)


@njit(borrow=True, inline="always")
def _book(sch, t_us, rate_hz):
    """:meth:`sitl.sensors.sampling.Sensor._step` on the schedule ``sch`` (4): returns ``(t_s, dt_s)``."""
    t_s = t_us / 1000000
    dt = 0.0
    if sch[2] != 0.0:
        dt = max(t_s - sch[1], 0.0)
    k = math.floor(t_us * rate_hz / 1000000) + 1
    nxt = math.ceil(k * 1000000 / rate_hz - 1e-6)
    if nxt <= t_us:
        nxt = math.ceil((k + 1) * 1000000 / rate_hz - 1e-6)
    sch[0] = nxt
    sch[1] = t_s
    sch[2] = 1.0
    sch[3] += 1.0
    return t_s, dt


@njit(borrow=True)
def gps_record(t_us, position_ned_m, velocity_ned_mps, hist, meta, latency_us):
    """Store the truth at ``t_us`` (us) in the GPS history ``hist``, ``meta`` (see the module notes;
    it must have a free row: ``meta[1] < hist.shape[0]``): an entry at an earlier time than the last
    clears the history (a new run), one at the same time replaces it; then the oldest entries are
    dropped while the second oldest is at or before ``t_us - latency_us`` (the oldest still needed
    brackets the delayed time)."""
    start, n = meta[0], meta[1]
    if n > 0:
        last = hist[start + n - 1, 0]
        if t_us <= last:
            if t_us < last:
                start, n = 0, 0
            else:
                n -= 1
    if start + n >= hist.shape[0]:               # no row after the last: the entries moved to the front
        for i in range(n):
            for j in range(7):
                hist[i, j] = hist[start + i, j]
        start = 0
    row = start + n
    hist[row, 0] = t_us
    for j in range(3):
        hist[row, 1 + j] = position_ned_m[j]
        hist[row, 4 + j] = velocity_ned_mps[j]
    n += 1
    keep = t_us - latency_us
    while n > 2 and hist[start + 1, 0] <= keep:
        start += 1
        n -= 1
    meta[0] = start
    meta[1] = n


@njit(borrow=True)
def gps_delayed(t_us, hist, meta, latency_us, out):
    """The NED position and velocity at ``t_us - latency_us`` into ``out`` (6), linearly interpolated
    in the GPS history (clamped to its ends; it must not be empty)."""
    start, n = meta[0], meta[1]
    tq = t_us - latency_us
    row = start + n - 1
    if tq <= hist[start, 0]:
        row = start
    else:
        for i in range(start + 1, start + n):    # the bracket is near the front (see gps_record)
            t0, t1 = hist[i - 1, 0], hist[i, 0]
            if t0 <= tq <= t1:
                f = (tq - t0) / (t1 - t0)
                for j in range(6):
                    a = hist[i - 1, 1 + j]
                    out[j] = a + f * (hist[i, 1 + j] - a)
                return
    for j in range(6):
        out[j] = hist[row, 1 + j]


@njit(borrow=True)
def vibration_kernel(acc, par, state):
    """The vibration filters and the clipping count (:class:`sitl.sensors.tick.TickSensors`) on one
    accelerometer reading ``acc`` (3)."""
    if state[9] == 0.0:
        state[9] = 1.0
        state[10] = acc[0]
        state[11] = acc[1]
        state[12] = acc[2]
    af, ar, rng = par[65], par[66], par[67]
    clipped = False
    for i in range(3):
        a = acc[i]
        state[10 + i] += af * (a - state[10 + i])
        d = a - state[10 + i]
        state[13 + i] += ar * (d * d - state[13 + i])
        if abs(a) >= rng:
            clipped = True
    if clipped:
        state[16] += 1.0


@njit(borrow=True)
def tick_kernel(t_us, t_s, v1, q1, rates, rotors, has_rotors, position, wind, vibrate, par, state, e12, sched, dyn,
                phase, bufs, pos, out, hist, gmeta):
    """One tick of :class:`sitl.sensors.tick.TickSensors`: the IMU's tick means from the previous
    tick, the IMU sample, the magnetometer, barometer and airspeed samples when due, and (``vibrate``)
    the vibration filters on the IMU's accelerometer; readings into ``out``; the truth into the
    GPS's history (:func:`gps_record`) and, with a GPS reading due, its delayed truth into ``out``
    (:func:`gps_delayed`; the reading itself is the caller's). Returns the bits ``MAG_DUE |
    BARO_DUE | AIRSPEED_DUE`` of the sensors sampled and ``GPS_DUE``; or, with nothing done, minus
    the bits ``1 << k`` of the noise streams ``k`` that have not the draws of a sample due now (the
    caller refills them, :meth:`sitl.sensors.sampling.NormalStream.refill`, as ``take`` would, and
    calls again) and ``GPS_FULL`` for a GPS history without a free row (the caller grows it).

    ``v1`` (3), ``q1`` (4), ``rates`` (3), ``rotors`` (n), ``position`` (3, NED, m), ``wind`` (3):
    the truth; ``e12`` (n x 6): each rotor's disc axes; the models' state: ``sched`` (5 x 4) the
    schedules of the IMU, magnetometer, barometer, airspeed sensor and GPS, ``dyn`` (19) the IMU's
    bias walk, scale and turn-on bias (6 each) and the barometer's drift (Pa), ``phase`` (n) the
    rotors' phases, ``hist`` and ``gmeta`` the GPS's history; see the module notes for the rest.
    """
    imu_sch, mag_sch, baro_sch, air_sch = sched[0], sched[1], sched[2], sched[3]
    walked, scale, b0 = dyn[0:6], dyn[6:12], dyn[12:18]
    # a stream without the draws of its sample now: nothing done, the caller draws new blocks
    block = bufs.shape[1]
    short = 0
    if pos[0] + 12 > block:
        short |= 1
    if t_us >= mag_sch[0] and pos[1] + 3 > block:
        short |= 2
    if t_us >= baro_sch[0] and pos[2] + 2 > block:
        short |= 4
    if t_us >= air_sch[0] and pos[3] + 1 > block:
        short |= 8
    if gmeta[1] >= hist.shape[0]:
        short |= GPS_FULL
    if short:
        return -short
    qw, qx, qy, qz = q1[0], q1[1], q1[2], q1[3]
    g = par[0]
    down = position[2]
    # the IMU's truth: the tick means (tick._tick_means)
    if state[0] != 0.0 and t_s > state[1]:
        T = t_s - state[1]
        a0, a1, a2, a3 = state[5], state[6], state[7], state[8]
        b_0, b_1, b_2, b_3 = qw, qx, qy, qz
        if a0 * b_0 + a1 * b_1 + a2 * b_2 + a3 * b_3 < 0.0:
            b_0, b_1, b_2, b_3 = -b_0, -b_1, -b_2, -b_3
        m0, m1, m2, m3 = a0 + b_0, a1 + b_1, a2 + b_2, a3 + b_3
        n = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2 + m3 * m3)
        if n > 0.0:
            m0, m1, m2, m3 = m0 / n, m1 / n, m2 / n, m3 / n
        else:
            m0, m1, m2, m3 = b_0, b_1, b_2, b_3
        inv = 1.0 / T
        out[12], out[13], out[14] = _to_body(m0, m1, m2, m3, (v1[0] - state[2]) * inv, (v1[1] - state[3]) * inv,
                                             (v1[2] - state[4]) * inv - g)
        # conj(q0) * q1 (tick._mean_rates)
        w = a0 * qw + a1 * qx + a2 * qy + a3 * qz
        x = a0 * qx - a1 * qw - a2 * qz + a3 * qy
        y = a0 * qy + a1 * qz - a2 * qw - a3 * qx
        z = a0 * qz - a1 * qy + a2 * qx - a3 * qw
        if w < 0.0:
            w, x, y, z = -w, -x, -y, -z
        s = math.sqrt(x * x + y * y + z * z)
        if s > 1e-12:
            kk = 2.0 * math.atan2(s, w) / s / T
        else:
            kk = 2.0 / max(w, 1e-300) / T
        out[15] = kk * x
        out[16] = kk * y
        out[17] = kk * z
    else:
        out[12], out[13], out[14] = _to_body(qw, qx, qy, qz, 0.0, 0.0, -g)
        out[15] = rates[0]
        out[16] = rates[1]
        out[17] = rates[2]
    state[0] = 1.0
    state[1] = t_s
    for i in range(3):
        state[2 + i] = v1[i]
    for i in range(4):
        state[5 + i] = q1[i]
    result = 0
    # the IMU (imu.Imu.sample), every tick
    ts_, dt = _book(imu_sch, t_us, par[1])
    p0 = pos[0]
    pos[0] = p0 + 12
    nz = bufs[0]
    if dt > 0.0:
        sq = math.sqrt(dt)
        for i in range(6):
            walked[i] += par[8 + i] * sq * nz[p0 + 6 + i]
    x0, x1, x2, x3, x4, x5 = out[12], out[13], out[14], out[15], out[16], out[17]
    n_rot = e12.shape[0]
    if has_rotors and n_rot > 0:
        vx = vy = vz = 0.0
        for i in range(min(n_rot, rotors.shape[0])):
            wr = rotors[i]
            # the mean over the interval (imu.Imu.sample): mid-interval value times sinc(wr dt / 2)
            h = 0.5 * wr * dt
            ph0 = phase[i]
            ph = ph0 + wr * dt
            phase[i] = ph
            mid = ph0 + h
            k = math.sin(h) / h if abs(h) > 1e-4 else 1.0 - h * h / 6.0
            w2 = k * wr * wr
            c, s = w2 * math.cos(mid), w2 * math.sin(mid)
            vx += c * e12[i, 0] + s * e12[i, 3]
            vy += c * e12[i, 1] + s * e12[i, 4]
            vz += c * e12[i, 2] + s * e12[i, 5]
        ca, cg = par[26], par[27]
        x0 += ca * vx
        x1 += ca * vy
        x2 += ca * vz
        x3 += cg * vx
        x4 += cg * vy
        x5 += cg * vz
    for i in range(6):
        xi = x0 if i == 0 else x1 if i == 1 else x2 if i == 2 else x3 if i == 3 else x4 if i == 4 else x5
        v = scale[i] * xi + b0[i] + walked[i] + par[2 + i] * nz[p0 + i]
        r = par[14 + i]
        v = r if v > r else (-r if v < -r else v)
        out[i] = _lsb_round(v, par[20 + i])
    if vibrate:
        vibration_kernel(out[0:3], par, state)
    # the magnetometer (magnetometer.Magnetometer.sample)
    if t_us >= mag_sch[0]:
        result |= MAG_DUE
        _book(mag_sch, t_us, par[28])
        bb0, bb1, bb2 = _to_body(qw, qx, qy, qz, par[29], par[30], par[31])
        p0 = pos[1]
        pos[1] = p0 + 3
        r, q = par[45], par[46]
        for i in range(3):
            v = (par[32 + 3 * i] * bb0 + par[33 + 3 * i] * bb1 + par[34 + 3 * i] * bb2 + par[41 + i]
                 + par[44] * bufs[1, p0 + i])
            v = r if v > r else (-r if v < -r else v)
            out[6 + i] = _lsb_round(v, q)
    # the barometer (barometer.Barometer.sample)
    if t_us >= baro_sch[0]:
        result |= BARO_DUE
        ts_, dt = _book(baro_sch, t_us, par[47])
        p0 = pos[2]
        pos[2] = p0 + 2
        if dt > 0.0:
            a = math.exp(-dt / par[50])
            dyn[18] = a * dyn[18] + par[49] * math.sqrt(1.0 - a * a) * bufs[2, p0]
        atm = isa(par[52] - down, par[53])
        pres = atm[2] + dyn[18] + par[48] * bufs[2, p0 + 1]
        out[9] = _lsb_round(pres, par[51])
        out[10] = _lsb_round(atm[1], par[54])
    # the airspeed sensor (airspeed.AirspeedSensor.sample)
    if t_us >= air_sch[0]:
        result |= AIRSPEED_DUE
        _book(air_sch, t_us, par[55])
        c0, c1, c2 = _to_body(qw, qx, qy, qz, v1[0] - wind[0], v1[1] - wind[1], v1[2] - wind[2])
        u = c0 * par[56] + c1 * par[57] + c2 * par[58]
        rho = isa(par[63] - down, par[64])[0]
        p0 = pos[3]
        pos[3] = p0 + 1
        dp = 0.5 * rho * u * abs(u) + par[60] + par[59] * bufs[3, p0]
        dp = min(max(dp, -par[61]), par[61])
        out[11] = _lsb_round(dp, par[62])
    # the GPS's history (gps.Gps.poll): recorded every tick, read when a reading is due
    gps_record(t_us, position, v1, hist, gmeta, par[68])
    if t_us >= sched[4, 0]:
        result |= GPS_DUE
        gps_delayed(t_us, hist, gmeta, par[68], out[18:24])
    return result


def pack_params(suite, gravity_mps2: float, tick_s: float, a_floor: float, a_rms: float) -> np.ndarray:
    """``par`` (see the module notes) of a :class:`sitl.sensors.suite.SensorSuite`."""
    imu, mag, baro, air = suite.imu, suite.mag, suite.baro, suite.airspeed
    par = np.zeros(N_PAR)
    par[0] = gravity_mps2
    par[1] = imu.rate_hz
    par[2:8] = imu._white
    par[8:14] = imu._walk
    par[14:20] = imu._range
    par[20:26] = imu._lsb
    par[26:28] = imu._vib
    mp = mag.params
    par[28] = mag.rate_hz
    par[29:32] = mag._field
    par[32:41] = np.asarray(mag._soft, dtype=float).ravel()
    par[41:44] = mag._hard
    par[44:47] = (mp.noise_sigma_nT, mp.range_nT, mp.lsb_nT)
    bp = baro.params
    par[47:55] = (baro.rate_hz, bp.noise_sigma_Pa, bp.drift_sigma_Pa, bp.drift_time_constant_s, bp.lsb_Pa,
                  baro.home_altitude_m, baro.temperature_offset_K, bp.temperature_lsb_K)
    ap = air.params
    par[55] = air.rate_hz
    par[56:59] = air.axis
    par[59:65] = (ap.noise_sigma_Pa, ap.offset_Pa, ap.range_Pa, ap.lsb_Pa, air.home_altitude_m,
                  air.temperature_offset_K)
    par[65:68] = (a_floor, a_rms, float(imu.params.accel_range_mps2) - 1e-9)
    par[68] = suite.gps.latency_us
    return par
