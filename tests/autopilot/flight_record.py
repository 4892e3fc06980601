"""A recording flight script for :func:`autopilot.fly.fly`, shared by the headless tests that stream
commands to the core (velocity setpoints, the sticks)."""
from __future__ import annotations

import numpy as np

from autopilot.guidance import wing_heading


def recorded_script(windows, rate_hz: float, first=None):
    """A flight script calling ``send(ap)`` at ``rate_hz`` (of the 100 Hz controller) for each
    ``(t_on, t_off, send)`` of ``windows`` while ``t_on <= t < t_off`` (s), and ``first(ap)`` at the
    first step; it records every step's time, position, velocity and heading, the autopilot's
    messages and the results of the calls.  Returns ``(script, rec)``."""
    rec = {"t": [], "pos": [], "vel": [], "psi": [], "msgs": [], "results": []}
    every = int(round(100.0 / rate_hz))
    step = [0]

    def script(t, ap, tr):
        k = step[0]
        step[0] += 1
        if k == 0 and first is not None:
            first(ap)
        for t_on, t_off, send in windows:
            if t_on <= t < t_off and k % every == 0:
                rec["results"].append(send(ap))
        rec["t"].append(t)
        rec["pos"].append(tr.position_ned_m.copy())
        rec["vel"].append(tr.velocity_ned_mps.copy())
        rec["psi"].append(wing_heading(tr.quaternion))
        rec["msgs"] += [m[1] for m in ap._messages]
        ap._messages.clear()               # (the MAVLink face reads them with status())
        return False
    return script, rec


def arrays(rec):
    """``(t, pos, vel, psi)`` of a record as arrays."""
    return np.array(rec["t"]), np.array(rec["pos"]), np.array(rec["vel"]), np.array(rec["psi"])
