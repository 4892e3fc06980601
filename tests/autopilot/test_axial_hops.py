"""Short gotos flown in axial flight, in every direction and with a climb or a descent, for both
vehicles: each settles on its target without overspeeding (a regression test: the axial velocity
reference once lived in the reference attitude's axes, and diagonal climbing hops became a limit
cycle at 10 m/s)."""
from __future__ import annotations

import numpy as np
import pytest

from autopilot.fly import fly

HOPS = [(5.0, -5.0, -2.0), (-4.0, -2.0, 2.0), (-9.0, 3.0, 0.0), (2.0, 7.0, -3.0)]


@pytest.mark.parametrize("name", ["hybrid_quadrotor", "hybrid_plane"])
def test_axial_hops_settle_on_target(name):
    start = np.array([0.0, 8.0, -10.0])
    targets = [start + np.array(h) for h in np.cumsum(HOPS, axis=0)]
    f = fly(name, list(start), [list(t) for t in targets], duration_s=80.0, settle_s=1.0)
    err = float(np.linalg.norm(f.position[-1] - targets[-1]))
    ground_speed = np.hypot(f.velocity_ned()[:, 0], f.velocity_ned()[:, 1])
    qx, qy = f.x[:, 7], f.x[:, 8]
    tilt_deg = np.degrees(np.arccos(np.clip(1.0 - 2.0 * (qx * qx + qy * qy), -1.0, 1.0)))   # body z from down
    print(f"\n{name}: {len(HOPS)} hops, final error {err:.2f} m, max airspeed {f.airspeed_mps.max():.1f} m/s, "
          f"max ground speed {ground_speed.max():.1f} m/s, {f.t_s[-1]:.0f} s"
          + (f", largest tilt {tilt_deg.max():.1f} deg" if name == "hybrid_plane" else ""))
    assert f.crashed is None and set(f.regimes) == {"axial"}
    # fly() ends once the last target has been held within the acceptance radius (1 m) for settle_s
    assert f.t_s[-1] < 79.0 and err < 1.0
    assert f.airspeed_mps.max() < 8.0          # axial speed limit 3 m/s; the overshoot stays bounded
