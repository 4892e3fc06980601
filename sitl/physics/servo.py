"""Control-surface servo: first-order lag of eq. (8) with travel and rate limits.

::

    cmd'     = clip(cmd, min, max)
    ddelta/dt = clip(K_delta * (cmd' - delta), -rate_max, +rate_max)

``K_delta`` (``bandwidth_radps``) is the inverse time constant.  The command is
clipped to the travel before the lag, so a deflection that starts inside the
travel stays inside it: the rate always points toward a target that lies in
``[min, max]`` (with an explicit integrator this holds as long as
``K_delta * dt <= 1``; RK4 is stable for ``K_delta * dt < 2.78``).  The rate
limit is a hard clip: below it the servo is exactly linear (the small-signal
time constant is ``1 / K_delta``), above it the deflection slews at
``rate_limit_degps``.  A deflection that starts outside the travel is driven
back into it.

Packed row layout (``pack_servo``), float64, angles in radians
-------------------------------------------------------------
====  ========================  =====
 idx  quantity                  unit
====  ========================  =====
  0   K_delta bandwidth         rad/s (1/s)
  1   min deflection            rad
  2   max deflection            rad
  3   rate limit                rad/s
====  ========================  =====
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sitl._jit import njit
from sitl.physics.params import positive, TomlParams

__all__ = ["ServoParams", "pack_servo", "servo_rate", "S_K", "S_MIN", "S_MAX", "S_RATE", "SERVO_ROW_SIZE"]

S_K, S_MIN, S_MAX, S_RATE = range(4)
SERVO_ROW_SIZE = 4


@dataclass(frozen=True)
class ServoParams(TomlParams):
    """First-order servo: bandwidth, travel limits and slew-rate limit."""

    TOML_TABLE = "servo"
    #: plausible physical range of each key (inclusive; see sitl.physics.params, listed in docs/sitl.md)
    BOUNDS = {
        "bandwidth_radps": (1.0, 1000.0),       # time constant 1 ms .. 1 s
        "min_deg": (-180.0, 180.0),
        "max_deg": (-180.0, 180.0),
        "rate_limit_degps": (1.0, 10000.0),
    }

    bandwidth_radps: float = field(metadata={"check": positive, "doc": "K_delta, 1/s"})
    min_deg: float = field(metadata={"doc": "lower travel limit, deg"})
    max_deg: float = field(metadata={"doc": "upper travel limit, deg"})
    rate_limit_degps: float = field(metadata={"check": positive, "doc": "slew-rate limit, deg/s"})
    name: str = ""

    def validate(self):
        """``min_deg < max_deg``."""
        if not self.min_deg < self.max_deg:
            return "max_deg", f"a value > min_deg ({self.min_deg})"
        return None



def pack_servo(params: ServoParams) -> np.ndarray:
    """Row of floats (radians) read by :func:`servo_rate`."""
    row = np.zeros(SERVO_ROW_SIZE)
    row[S_K] = params.bandwidth_radps
    row[S_MIN] = math.radians(params.min_deg)
    row[S_MAX] = math.radians(params.max_deg)
    row[S_RATE] = math.radians(params.rate_limit_degps)
    return row


@njit(borrow=True)
def servo_rate(delta_rad, cmd_rad, row):
    """``d delta / dt`` (rad/s) for deflection ``delta_rad`` and command ``cmd_rad``."""
    c = cmd_rad
    if c < row[S_MIN]:
        c = row[S_MIN]
    elif c > row[S_MAX]:
        c = row[S_MAX]
    r = row[S_K] * (c - delta_rad)
    lim = row[S_RATE]
    if r > lim:
        return lim
    if r < -lim:
        return -lim
    return r
