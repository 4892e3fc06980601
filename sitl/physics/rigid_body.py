"""6-DOF rigid body (thesis eq. 1-2): Newton-Euler in body axes, NED position,
scalar-first unit quaternion body-to-NED attitude.

The state block is ``[north, east, down, u, v, w, qw, qx, qy, qz, p, q, r]``
(m, m/s in body axes, -, rad/s).  Velocity is integrated in body axes as the
thesis writes it (eq. 1); position in NED (eq. 2).

Quaternion kinematics use the standard form ``qdot = 1/2 q (x) [0, omega]``.
The printed eq. 2 (a 4x4 matrix with an overall minus sign) is the same
relation written for the conjugate quaternion; we keep the body-to-NED
convention of the architecture note.
"""
import math

import numpy as np

from sitl._jit import njit

#: Names of the 13 rigid-body states, in order.
RIGID_BODY_STATES = ("north_m", "east_m", "down_m", "u_mps", "v_mps", "w_mps",
                     "qw", "qx", "qy", "qz", "p_radps", "q_radps", "r_radps")


@njit(borrow=True)
def quat_to_dcm_into(qw, qx, qy, qz, R):
    """Write the body -> NED rotation matrix of a unit quaternion into ``R`` (3x3)."""
    R[0, 0] = 1 - 2 * (qy * qy + qz * qz)
    R[0, 1] = 2 * (qx * qy - qw * qz)
    R[0, 2] = 2 * (qx * qz + qw * qy)
    R[1, 0] = 2 * (qx * qy + qw * qz)
    R[1, 1] = 1 - 2 * (qx * qx + qz * qz)
    R[1, 2] = 2 * (qy * qz - qw * qx)
    R[2, 0] = 2 * (qx * qz - qw * qy)
    R[2, 1] = 2 * (qy * qz + qw * qx)
    R[2, 2] = 1 - 2 * (qx * qx + qy * qy)


@njit
def quat_to_dcm(qw, qx, qy, qz):
    """Rotation matrix body -> NED of a unit quaternion (scalar first)."""
    R = np.empty((3, 3))
    quat_to_dcm_into(qw, qx, qy, qz, R)
    return R


@njit
def quat_multiply(a, b):
    """Hamilton product ``a (x) b`` of scalar-first quaternions."""
    return np.array([
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ])


def quat_from_euler(roll_rad, pitch_rad, yaw_rad):
    """Quaternion (body->NED) of aerospace 3-2-1 Euler angles. For set-up only, never inside the dynamics."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def euler_from_quat(q):
    """3-2-1 Euler angles (roll, pitch, yaw) of a quaternion, for display/telemetry only."""
    qw, qx, qy, qz = q
    roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (qw * qy - qz * qx))))
    yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return roll, pitch, yaw


@njit
def rigid_body_rates(x, F_b, M_b, mass_kg, J, J_inv, out, R=None):
    """Write d/dt of the 13 rigid-body states into ``out[0:13]``.

    Parameters
    ----------
    x : ndarray
        State vector whose first 13 entries are the rigid-body block.
    F_b, M_b : ndarray (3,)
        Total external force (N) and moment about the CG (N m) in body axes,
        gravity included, plus any internal angular-momentum terms.
    mass_kg : float
    J, J_inv : ndarray (3, 3)
        Inertia matrix about the CG in body axes (kg m^2) and its inverse.
    out : ndarray
        Derivative vector (written in place).
    R : ndarray (3, 3), optional
        Body -> NED rotation of ``x``'s attitude, if the caller has it already.
    """
    if R is None:
        R = quat_to_dcm(x[6], x[7], x[8], x[9])
    jj = np.empty(18)
    for i in range(3):
        for j in range(3):
            jj[3 * i + j] = J[i, j]
            jj[9 + 3 * i + j] = J_inv[i, j]
    rigid_body_rates_flat(x, F_b, M_b, mass_kg, jj, 0, 9, out, R)


@njit(borrow=True, inline="always")
def rigid_body_rates_flat(x, F_b, M_b, mass_kg, jrow, i_J, i_Jinv, out, R):
    """:func:`rigid_body_rates` with ``J`` and ``J_inv`` read row-major from ``jrow[i_J:i_J+9]`` and
    ``jrow[i_Jinv:i_Jinv+9]`` and ``R`` given: the plant's hot path (a reshape to 3x3 costs a
    helper call per evaluation, more than the arithmetic here).
    """
    u, v, w = x[3], x[4], x[5]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    p, q, r = x[10], x[11], x[12]
    for i in range(3):
        out[i] = R[i, 0] * u + R[i, 1] * v + R[i, 2] * w
    # m Vdot = -omega x m V + F   (eq. 1)
    out[3] = F_b[0] / mass_kg - (q * w - r * v)
    out[4] = F_b[1] / mass_kg - (r * u - p * w)
    out[5] = F_b[2] / mass_kg - (p * v - q * u)
    # qdot = 1/2 q (x) [0, omega]
    out[6] = 0.5 * (-qx * p - qy * q - qz * r)
    out[7] = 0.5 * (qw * p + qy * r - qz * q)
    out[8] = 0.5 * (qw * q + qz * p - qx * r)
    out[9] = 0.5 * (qw * r + qx * q - qy * p)
    # J omegadot = -omega x J omega + M
    J = i_J
    h0 = jrow[J] * p + jrow[J + 1] * q + jrow[J + 2] * r
    h1 = jrow[J + 3] * p + jrow[J + 4] * q + jrow[J + 5] * r
    h2 = jrow[J + 6] * p + jrow[J + 7] * q + jrow[J + 8] * r
    m0 = M_b[0] - (q * h2 - r * h1)
    m1 = M_b[1] - (r * h0 - p * h2)
    m2 = M_b[2] - (p * h1 - q * h0)
    for i in range(3):
        k = i_Jinv + 3 * i
        out[10 + i] = jrow[k] * m0 + jrow[k + 1] * m1 + jrow[k + 2] * m2
