"""Outer-loop guidance geometry: headings, attitude references and their limits.

All attitude arithmetic is on unit quaternions (scalar first, body-to-NED);
no Euler angle ever enters the controller (the tail-sitter hovers at 90 deg pitch,
where a 3-2-1 set is singular).
"""
from __future__ import annotations

import math

import numpy as np

from sitl._jit import njit
from sitl.physics.rigid_body import quat_to_dcm


def quat_conj(q) -> np.ndarray:
    """Conjugate (inverse) of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_exp(v) -> np.ndarray:
    """Unit quaternion of the rotation vector ``v`` (rad)."""
    v = np.asarray(v, dtype=float)
    a = float(np.linalg.norm(v))
    if a < 1e-12:
        return np.array([1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2]]) / math.sqrt(1 + 0.25 * a * a)
    s = math.sin(a / 2) / a
    return np.array([math.cos(a / 2), s * v[0], s * v[1], s * v[2]])


def quat_log(q) -> np.ndarray:
    """Rotation vector (rad) of a unit quaternion, taking the short way round."""
    q = np.asarray(q, dtype=float)
    if q[0] < 0:
        q = -q
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return 2.0 * q[1:]
    return 2.0 * math.atan2(s, q[0]) * q[1:] / s


@njit
def quat_yaw(psi_rad: float) -> np.ndarray:
    """Rotation by ``psi_rad`` about the NED down axis."""
    return np.array([math.cos(psi_rad / 2), 0.0, 0.0, math.sin(psi_rad / 2)])


def wing_heading(q) -> float:
    """Heading (rad) of a vehicle from its wing axis (body y).

    For a level aircraft this is the usual heading; for the tail-sitter in hover it
    is the direction its belly faces, which is where it goes when it pitches over.
    Regular at every attitude except a knife edge (wing vertical).
    """
    y = quat_to_dcm(*np.asarray(q, float))[:, 1]
    return math.atan2(-y[0], y[1])


def limit_attitude(q_current, q_target, max_angle_rad: float) -> np.ndarray:
    """The attitude reference: ``q_target``, or the attitude ``max_angle_rad`` from
    ``q_current`` along the shortest rotation towards it (thesis: at most pi/16)."""
    return _limit_attitude(np.asarray(q_current, float), np.asarray(q_target, float), float(max_angle_rad))


@njit
def _limit_attitude(qc, qt, max_angle_rad):
    """Compiled :func:`limit_attitude` (called every controller step): the same
    ``qc (x) exp(clip(log(qc^-1 (x) qt)))`` as :func:`quat_log` and :func:`quat_exp`."""
    # dq = conj(qc) (x) qt
    aw, ax, ay, az = qc[0], -qc[1], -qc[2], -qc[3]
    bw, bx, by, bz = qt[0], qt[1], qt[2], qt[3]
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    # v = log(dq), the short way round
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        vx, vy, vz = 2.0 * x, 2.0 * y, 2.0 * z
    else:
        k = 2.0 * math.atan2(s, w)
        vx, vy, vz = k * x / s, k * y / s, k * z / s
    a = math.sqrt(vx * vx + vy * vy + vz * vz)
    if a > max_angle_rad:
        f = max_angle_rad / a
        vx, vy, vz = vx * f, vy * f, vz * f
    out = np.empty(4)
    _times_exp(qc, vx, vy, vz, out)
    return out


@njit(inline="always")
def _times_exp(q, vx, vy, vz, out):
    """``out = q (x) exp(v)``: quaternion ``q`` turned by the rotation vector ``v`` (rad), with
    :func:`quat_exp`'s exponential (compiled; ``out`` may be a view, e.g. a state's quaternion)."""
    a = math.sqrt(vx * vx + vy * vy + vz * vz)
    if a < 1e-12:
        n = math.sqrt(1 + 0.25 * a * a)
        ew, ex, ey, ez = 1.0 / n, 0.5 * vx / n, 0.5 * vy / n, 0.5 * vz / n
    else:
        sh = math.sin(a / 2) / a
        ew, ex, ey, ez = math.cos(a / 2), sh * vx, sh * vy, sh * vz
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    out[0] = qw * ew - qx * ex - qy * ey - qz * ez
    out[1] = qw * ex + qx * ew + qy * ez - qz * ey
    out[2] = qw * ey - qx * ez + qy * ew + qz * ex
    out[3] = qw * ez + qx * ey - qy * ex + qz * ew


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def approach(value: float, target: float, max_step: float) -> float:
    """``value`` moved towards ``target`` by at most ``max_step``."""
    d = target - value
    return target if abs(d) <= max_step else value + math.copysign(max_step, d)
