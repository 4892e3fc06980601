"""The filter's per-tick arithmetic, compiled: the IMU prediction and a gated measurement update.

The same mathematics as :func:`autopilot.estimation.eskf.predict_numpy` and ``Eskf._fuse`` (the
tests check that both give the same numbers), written as loops on preallocated arrays so that numba
compiles them without allocating (``sitl._jit.njit(borrow=True)``): on 18 states the numpy
versions spend most of their time in numpy's per-call overhead. ``SITL_NO_JIT=1`` runs this source
uncompiled (slow: the filter then uses the numpy versions).
"""
from __future__ import annotations

import math

from sitl._jit import JIT_ENABLED, njit
from sitl.physics.rigid_body import quat_to_dcm_into

__all__ = ["JIT_ENABLED", "predict_kernel", "fuse_kernel", "mag_heading_row", "airspeed_row", "tick_kernel",
           "gps_kernel", "estimate_kernel"]

N = 18
#: the tick's scratch, one array (one argument, not eleven: each costs the call's dispatch about 50 ns):
#: ``F``, ``T`` (18 x 18), ``R`` (3 x 3), ``q4`` (4), ``H`` (3 x 18), ``nu``, ``r`` (3), ``S`` (3 x 3),
#: ``PHt``, ``K`` (18 x 3), ``work`` (18), in that order (:func:`scratch_views`)
SCRATCH_SHAPES = ((N, N), (N, N), (3, 3), (4,), (3, N), (3,), (3,), (3, 3), (N, 3), (N, 3), (N,))
SCRATCH_SIZE = 856


def scratch_views(scratch):
    """The views of :data:`SCRATCH_SHAPES` into ``scratch`` (:data:`SCRATCH_SIZE` floats), as
    :func:`tick_kernel` takes them apart."""
    out, i = [], 0
    for shape in SCRATCH_SHAPES:
        n = 1
        for d in shape:
            n *= d
        out.append(scratch[i:i + n].reshape(shape))
        i += n
    return tuple(out)


@njit(borrow=True, inline="always")
def _carve(w):
    """:func:`scratch_views` in the kernel."""
    return (w[0:324].reshape((N, N)), w[324:648].reshape((N, N)), w[648:657].reshape((3, 3)), w[657:661],
            w[661:715].reshape((3, N)), w[715:718], w[718:721], w[721:730].reshape((3, 3)),
            w[730:784].reshape((N, 3)), w[784:838].reshape((N, 3)), w[838:856])


@njit(borrow=True, inline="always")
def _exp(r0, r1, r2, out):
    """The unit quaternion of a rotation vector into ``out`` (4)."""
    a = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    if a < 1e-9:
        n = 1.0 / math.sqrt(1.0 + 0.25 * a * a)
        out[0] = n
        out[1] = 0.5 * r0 * n
        out[2] = 0.5 * r1 * n
        out[3] = 0.5 * r2 * n
    else:
        s = math.sin(0.5 * a) / a
        out[0] = math.cos(0.5 * a)
        out[1] = s * r0
        out[2] = s * r1
        out[3] = s * r2


@njit(borrow=True, inline="always")
def _rotate_attitude(x, d):
    """``x[0:4] <- normalise(x[0:4] (x) d)``."""
    a0, a1, a2, a3 = x[0], x[1], x[2], x[3]
    b0, b1, b2, b3 = d[0], d[1], d[2], d[3]
    c0 = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
    c1 = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
    c2 = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
    c3 = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
    n = 1.0 / math.sqrt(c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3)
    x[0] = c0 * n
    x[1] = c1 * n
    x[2] = c2 * n
    x[3] = c3 * n


@njit(borrow=True)
def predict_kernel(x, P, accel_mps2, gyro_radps, dt_s, gravity_mps2, psd, acc_ned_out, F, T, R, q4):
    """One IMU prediction in place (see :func:`autopilot.estimation.eskf.predict_numpy`).

    ``F``, ``T`` (18x18), ``R`` (3x3) and ``q4`` (4) are scratch arrays.
    """
    w0 = gyro_radps[0] - x[10]
    w1 = gyro_radps[1] - x[11]
    w2 = gyro_radps[2] - x[12]
    f0 = accel_mps2[0] - x[13]
    f1 = accel_mps2[1] - x[14]
    f2 = accel_mps2[2] - x[15]
    p0, p1, p2, p3 = x[0], x[1], x[2], x[3]
    _exp(w0 * dt_s, w1 * dt_s, w2 * dt_s, q4)
    # Exp(-w dt): the transpose of the increment's rotation
    quat_to_dcm_into(q4[0], q4[1], q4[2], q4[3], R)
    for i in range(N):
        for j in range(N):
            F[i, j] = 0.0
        F[i, i] = 1.0
    for i in range(3):
        for j in range(3):
            F[i, j] = R[j, i]
        F[i, 9 + i] = -dt_s
        F[6 + i, 3 + i] = dt_s
    _rotate_attitude(x, q4)
    m0, m1, m2, m3 = p0 + x[0], p1 + x[1], p2 + x[2], p3 + x[3]
    n = 1.0 / math.sqrt(m0 * m0 + m1 * m1 + m2 * m2 + m3 * m3)
    quat_to_dcm_into(m0 * n, m1 * n, m2 * n, m3 * n, R)
    for i in range(3):
        a = R[i, 0] * f0 + R[i, 1] * f1 + R[i, 2] * f2
        if i == 2:
            a += gravity_mps2
        acc_ned_out[i] = a
        v_old = x[4 + i]
        x[4 + i] = v_old + a * dt_s
        x[7 + i] += 0.5 * (v_old + x[4 + i]) * dt_s
        # R [f]x, row i
        rf0 = R[i, 1] * f2 - R[i, 2] * f1
        rf1 = R[i, 2] * f0 - R[i, 0] * f2
        rf2 = R[i, 0] * f1 - R[i, 1] * f0
        h = 0.5 * dt_s * dt_s
        F[3 + i, 0] = -dt_s * rf0
        F[3 + i, 1] = -dt_s * rf1
        F[3 + i, 2] = -dt_s * rf2
        F[6 + i, 0] = -h * rf0
        F[6 + i, 1] = -h * rf1
        F[6 + i, 2] = -h * rf2
        for j in range(3):
            F[3 + i, 12 + j] = -dt_s * R[i, j]
            F[6 + i, 12 + j] = -h * R[i, j]
    # T = F P; the columns of F that are not the identity's are 0-2, 3-5, 9-11, 12-14 (rows 0-8)
    for i in range(N):
        for j in range(N):
            if i < 9:
                s = 0.0
                for k in range(N):
                    s += F[i, k] * P[k, j]
                T[i, j] = s
            else:
                T[i, j] = P[i, j]
    # P = T F^T + Q dt, symmetric
    for i in range(N):
        for j in range(i, N):
            if j < 9:
                s = 0.0
                for k in range(N):
                    s += T[i, k] * F[j, k]
            else:
                s = T[i, j]
            if i == j:
                s += psd[i] * dt_s
            P[i, j] = s
            P[j, i] = s


@njit(borrow=True)
def fuse_kernel(x, P, H, nu, r, m, threshold, S, PHt, K, work, q4):
    """Gate and fuse a measurement of dimension ``m`` (1-3) in place; returns its NIS.

    ``H`` (3x18, rows ``0:m`` used), ``nu`` (3), ``r`` (3): the Jacobian, innovation and noise
    variances. ``S`` (3x3) receives the innovation covariance. Fused only when ``nis <= threshold``:
    ``K = P H^T S^-1``, ``P -= K (P H^T)^T``, the correction injected into ``x`` and the attitude
    error's covariance reset. ``PHt``, ``K`` (18x3), ``work`` (18), ``q4`` (4) are scratch.
    """
    for i in range(N):
        for a in range(m):
            s = 0.0
            for k in range(N):
                s += P[i, k] * H[a, k]
            PHt[i, a] = s
    for a in range(m):
        for b in range(m):
            s = 0.0
            for k in range(N):
                s += H[a, k] * PHt[k, b]
            S[a, b] = s
        S[a, a] += r[a]
    # S^-1 by cofactors (m <= 3), into the upper-left of a 3x3 kept in work[0:9]
    if m == 1:
        work[0] = 1.0 / S[0, 0]
    elif m == 2:
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        work[0] = S[1, 1] / det
        work[1] = -S[0, 1] / det
        work[3] = -S[1, 0] / det
        work[4] = S[0, 0] / det
    else:
        c00 = S[1, 1] * S[2, 2] - S[1, 2] * S[2, 1]
        c01 = S[1, 2] * S[2, 0] - S[1, 0] * S[2, 2]
        c02 = S[1, 0] * S[2, 1] - S[1, 1] * S[2, 0]
        det = S[0, 0] * c00 + S[0, 1] * c01 + S[0, 2] * c02
        work[0] = c00 / det
        work[3] = c01 / det
        work[6] = c02 / det
        work[1] = (S[0, 2] * S[2, 1] - S[0, 1] * S[2, 2]) / det
        work[4] = (S[0, 0] * S[2, 2] - S[0, 2] * S[2, 0]) / det
        work[7] = (S[0, 1] * S[2, 0] - S[0, 0] * S[2, 1]) / det
        work[2] = (S[0, 1] * S[1, 2] - S[0, 2] * S[1, 1]) / det
        work[5] = (S[0, 2] * S[1, 0] - S[0, 0] * S[1, 2]) / det
        work[8] = (S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]) / det
    nis = 0.0
    for a in range(m):
        for b in range(m):
            nis += nu[a] * work[3 * a + b] * nu[b]
    if nis > threshold:
        return nis
    for i in range(N):
        for b in range(m):
            s = 0.0
            for a in range(m):
                s += PHt[i, a] * work[3 * a + b]
            K[i, b] = s
    for i in range(N):
        for j in range(i, N):
            s = 0.0
            for a in range(m):
                s += K[i, a] * PHt[j, a]
            v = P[i, j] - s
            P[i, j] = v
            P[j, i] = v
    # the correction dx into work[0:18]
    for i in range(N):
        s = 0.0
        for a in range(m):
            s += K[i, a] * nu[a]
        work[i] = s
    d0, d1, d2 = work[0], work[1], work[2]
    _exp(d0, d1, d2, q4)
    _rotate_attitude(x, q4)
    for i in range(3, N):
        x[i + 1] += work[i]
    # P <- G P G^T on the attitude rows and columns, G = I - [d/2]x
    h0, h1, h2 = 0.5 * d0, 0.5 * d1, 0.5 * d2
    for j in range(N):
        a0, a1, a2 = P[0, j], P[1, j], P[2, j]
        P[0, j] = a0 + h2 * a1 - h1 * a2
        P[1, j] = -h2 * a0 + a1 + h0 * a2
        P[2, j] = h1 * a0 - h0 * a1 + a2
    for i in range(N):
        a0, a1, a2 = P[i, 0], P[i, 1], P[i, 2]
        P[i, 0] = a0 + h2 * a1 - h1 * a2
        P[i, 1] = -h2 * a0 + a1 + h0 * a2
        P[i, 2] = h1 * a0 - h0 * a1 + a2
    return nis


@njit(borrow=True)
def mag_heading_row(x, field_ned_nT, declination_rad, m_body_nT, H, R):
    """The magnetic-heading innovation (rad), its Jacobian into ``H[0]`` (the numpy version is
    ``Eskf.update_mag``'s); ``R`` (3x3) is scratch."""
    quat_to_dcm_into(x[0], x[1], x[2], x[3], R)
    mn0 = R[0, 0] * m_body_nT[0] + R[0, 1] * m_body_nT[1] + R[0, 2] * m_body_nT[2]
    mn1 = R[1, 0] * m_body_nT[0] + R[1, 1] * m_body_nT[1] + R[1, 2] * m_body_nT[2]
    nu = math.atan2(mn1, mn0) - declination_rad
    nu = (nu + math.pi) % (2.0 * math.pi) - math.pi
    B0, B1, B2 = field_ned_nT[0], field_ned_nT[1], field_ned_nT[2]
    bh2 = B0 * B0 + B1 * B1
    g0, g1 = -B1 / bh2, B0 / bh2
    # row = g^T [B]x R, with g = (g0, g1, 0)
    s0 = g1 * B2
    s1 = -g0 * B2
    s2 = g0 * B1 - g1 * B0
    for j in range(N):
        H[0, j] = 0.0
    for j in range(3):
        H[0, j] = s0 * R[0, j] + s1 * R[1, j] + s2 * R[2, j]
    return nu


@njit(borrow=True)
def airspeed_row(x, axis, k, H, R):
    """The predicted equivalent airspeed along ``axis`` (m/s, ``k = sqrt(rho / rho0)``), its Jacobian
    into ``H[0]`` (the numpy version is ``Eskf.update_airspeed``'s); ``R`` (3x3) is scratch."""
    quat_to_dcm_into(x[0], x[1], x[2], x[3], R)
    a0, a1, a2 = x[4] - x[16], x[5] - x[17], x[6]
    # air velocity in body axes, R^T (v - wind)
    b0 = R[0, 0] * a0 + R[1, 0] * a1 + R[2, 0] * a2
    b1 = R[0, 1] * a0 + R[1, 1] * a1 + R[2, 1] * a2
    b2 = R[0, 2] * a0 + R[1, 2] * a1 + R[2, 2] * a2
    x0, x1, x2 = axis[0], axis[1], axis[2]
    for j in range(N):
        H[0, j] = 0.0
    # axis^T [b]x
    H[0, 0] = k * (x1 * b2 - x2 * b1)
    H[0, 1] = k * (x2 * b0 - x0 * b2)
    H[0, 2] = k * (x0 * b1 - x1 * b0)
    for i in range(3):
        r = k * (R[i, 0] * x0 + R[i, 1] * x1 + R[i, 2] * x2)
        H[0, 3 + i] = r
        if i < 2:
            H[0, 15 + i] = -r
    return k * (x0 * b0 + x1 * b1 + x2 * b2)


@njit(borrow=True)
def tick_kernel(x, P, accel_mps2, gyro_radps, dt_s, c, f_body, acc_ned, mag_body_nT, baro_altitude_m,
                home_altitude_m, ias_mps, k_air, r_air, todo, res, scratch):
    """One tick of the aligned, positioned filter in one call (``Eskf.process``): the IMU prediction,
    then the magnetometer's heading, the barometer and the airspeed, each when its bit is in ``todo``
    (1 predict, 2 magnetometer, 4 barometer, 8 airspeed; 16: the prediction with the on-ground
    process noise, the wind held), in that order, as ``Eskf.predict``,
    ``update_mag``, ``update_baro`` and ``update_airspeed`` do with the kernels above (the same
    numbers, bit for bit).

    ``c``: the filter's constants (``Eskf._tick_constants``: gravity, the declination (rad), the
    magnetometer's and barometer's noise variances and the four gates' thresholds (mag, baro,
    airspeed), the pitot's axis (3), the field in NED (3), the process-noise PSDs (18), and those on
    the ground (18: the wind's 0)).
    ``f_body`` (3) receives the bias-corrected specific force, ``acc_ned`` (3) the NED
    acceleration; ``res`` (3 x 3) for the magnetometer, barometer and airspeed the NIS, the
    innovation and its variance. ``scratch`` (:data:`SCRATCH_SIZE`): the scratch of
    :func:`predict_kernel` and :func:`fuse_kernel` (:func:`scratch_views`).
    """
    F, T, R, q4, H, nu, r, S, PHt, K, work = _carve(scratch)
    if todo & 1:
        predict_kernel(x, P, accel_mps2, gyro_radps, dt_s, c[0], c[31:49] if todo & 16 else c[13:31], acc_ned,
                       F, T, R, q4)
        for i in range(3):
            f_body[i] = accel_mps2[i] - x[13 + i]
    if todo & 2:
        v = mag_heading_row(x, c[10:13], c[1], mag_body_nT, H, R)
        nu[0] = v
        r[0] = c[2]
        res[0, 0] = fuse_kernel(x, P, H, nu, r, 1, c[4], S, PHt, K, work, q4)
        res[0, 1] = v
        res[0, 2] = S[0, 0]
    if todo & 4:
        for j in range(N):
            H[0, j] = 0.0
        H[0, 8] = -1.0
        H[0, 17] = 1.0
        v = baro_altitude_m - (home_altitude_m - x[9] + x[18])
        nu[0] = v
        r[0] = c[3]
        res[1, 0] = fuse_kernel(x, P, H, nu, r, 1, c[5], S, PHt, K, work, q4)
        res[1, 1] = v
        res[1, 2] = S[0, 0]
    if todo & 8:
        v = ias_mps - airspeed_row(x, c[7:10], k_air, H, R)
        nu[0] = v
        r[0] = r_air
        res[2, 0] = fuse_kernel(x, P, H, nu, r, 1, c[6], S, PHt, K, work, q4)
        res[2, 1] = v
        res[2, 2] = S[0, 0]


@njit(borrow=True)
def gps_kernel(x, P, H_vel, H_pos, m, vel, pos, acc_ned, L, r_vel, r_h, r_v, th_vel, th_pos, res, H, nu, r, S, PHt, K,
               work, q4):
    """The GPS's velocity, then its position, gated and fused in place (``Eskf.update_gps``'s fusions, with
    :func:`fuse_kernel`: the same numbers as the two separate updates).

    ``H_vel`` (3 x 18) and ``H_pos`` (``m`` x 18, ``m`` 2 or 3): the Jacobians (the velocity's made by the
    caller from the attitude); ``vel``, ``pos`` (3): the reading's NED velocity (m/s) and position (m);
    ``acc_ned`` (3): the last prediction's NED acceleration; ``L``: the latency (s), the predictions
    ``v - a L`` and ``p - v L + a L^2 / 2`` (the state ``L`` earlier); ``r_vel``, ``r_h``, ``r_v``: the
    velocity's and the horizontal and vertical position's noise variances; ``th_vel``, ``th_pos``: the
    gates' thresholds. ``res`` (2 x 13) receives per fusion (velocity, position) the NIS, the
    innovation (3) and its covariance (3 x 3, row-major), ``m`` used of each. The rest are scratch, as
    for :func:`fuse_kernel`.
    """
    for i in range(3):
        nu[i] = vel[i] - (x[4 + i] - acc_ned[i] * L)
        r[i] = r_vel
        for j in range(N):
            H[i, j] = H_vel[i, j]
    nis = fuse_kernel(x, P, H, nu, r, 3, th_vel, S, PHt, K, work, q4)
    res[0, 0] = nis
    for i in range(3):
        res[0, 1 + i] = nu[i]
        for j in range(3):
            res[0, 4 + 3 * i + j] = S[i, j]
    # the position, predicted from the state after the velocity's fusion
    for i in range(m):
        nu[i] = pos[i] - (x[7 + i] - x[4 + i] * L + 0.5 * acc_ned[i] * L * L)
        r[i] = r_h if i < 2 else r_v
        for j in range(N):
            H[i, j] = H_pos[i, j]
    nis = fuse_kernel(x, P, H, nu, r, m, th_pos, S, PHt, K, work, q4)
    res[1, 0] = nis
    for i in range(m):
        res[1, 1 + i] = nu[i]
        for j in range(m):
            res[1, 4 + 3 * i + j] = S[i, j]


@njit(borrow=True)
def estimate_kernel(x, xs, gyro_radps, has_gyro, rates_radps, v_out, wind_out):
    """The estimated sample's numbers (``OnboardEstimator.step``) from the nominal state ``x``: into the
    plant state ``xs`` its position, body velocity ``R^T v``, quaternion and rates (the gyro's minus
    its estimated bias; ``rates_radps`` without a gyro reading, ``has_gyro`` False); the NED
    velocity into ``v_out`` (3), the wind (north, east, 0) into ``wind_out`` (3). (The airspeed is
    the caller's: Python's ``a ** 2`` and compiled code's square differ in the last bit now and then.)"""
    qw, qx, qy, qz = x[0], x[1], x[2], x[3]
    vn, ve, vd = x[4], x[5], x[6]
    wn, we = x[16], x[17]
    xs[0] = x[7]
    xs[1] = x[8]
    xs[2] = x[9]
    xs[3] = (1 - 2 * (qy * qy + qz * qz)) * vn + 2 * (qx * qy + qw * qz) * ve + 2 * (qx * qz - qw * qy) * vd
    xs[4] = 2 * (qx * qy - qw * qz) * vn + (1 - 2 * (qx * qx + qz * qz)) * ve + 2 * (qy * qz + qw * qx) * vd
    xs[5] = 2 * (qx * qz + qw * qy) * vn + 2 * (qy * qz - qw * qx) * ve + (1 - 2 * (qx * qx + qy * qy)) * vd
    for i in range(4):
        xs[6 + i] = x[i]
    for i in range(3):
        xs[10 + i] = gyro_radps[i] - x[10 + i] if has_gyro else rates_radps[i]
        v_out[i] = x[4 + i]
    wind_out[0] = wn
    wind_out[1] = we
    wind_out[2] = 0.0
