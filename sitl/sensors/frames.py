"""Frames for the sensor models: NED vectors into body axes, and the specific force.

Conventions of the project: NED world frame, FRD body frame, scalar-first unit quaternions
``(qw, qx, qy, qz)`` rotating body vectors into NED (the rotation matrix is that of
``sitl.physics.rigid_body.quat_to_dcm``, written here in plain numpy so that the sensor models
need no compiled kernel).
"""
from __future__ import annotations

import numpy as np

__all__ = ["dcm_body_to_ned", "ned_to_body", "ned_to_body_floats", "specific_force_body"]


def dcm_body_to_ned(quaternion) -> np.ndarray:
    """The 3x3 rotation matrix body -> NED of a unit quaternion (scalar first)."""
    qw, qx, qy, qz = (float(v) for v in quaternion)
    return np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
        [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
        [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)],
    ])


def ned_to_body(quaternion, v_ned) -> np.ndarray:
    """A NED vector in body axes (``R^T v``)."""
    return dcm_body_to_ned(quaternion).T @ np.asarray(v_ned, dtype=float)


def ned_to_body_floats(quaternion, v_ned) -> tuple[float, float, float]:
    """``R^T v`` in plain floats (what a sensor sampling at 100 Hz wants: no 3x3 array built)."""
    t = type(quaternion)
    qw, qx, qy, qz = quaternion.tolist() if t is np.ndarray else quaternion if t is list else (
        float(a) for a in quaternion)
    x, y, z = v_ned
    return ((1 - 2 * (qy * qy + qz * qz)) * x + 2 * (qx * qy + qw * qz) * y + 2 * (qx * qz - qw * qy) * z,
            2 * (qx * qy - qw * qz) * x + (1 - 2 * (qx * qx + qz * qz)) * y + 2 * (qy * qz + qw * qx) * z,
            2 * (qx * qz + qw * qy) * x + 2 * (qy * qz - qw * qx) * y + (1 - 2 * (qx * qx + qy * qy)) * z)


def specific_force_body(accel_ned_mps2, quaternion, gravity_mps2: float = 9.80665) -> np.ndarray:
    """What an ideal accelerometer measures, in body axes (m/s^2): ``R^T (a - g)`` with the
    gravity ``g = (0, 0, gravity_mps2)`` in NED and ``a`` the inertial acceleration in NED.

    At rest (``a = 0``) it is ``R^T (0, 0, -g)``: level, ``(0, 0, -g)`` (FRD: the body z axis
    points down, the accelerometer feels the ground push up).
    """
    a = np.asarray(accel_ned_mps2, dtype=float)
    return ned_to_body(quaternion, (a[0], a[1], a[2] - gravity_mps2))
