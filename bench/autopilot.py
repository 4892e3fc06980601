"""Autopilot benchmark: wall time of the thesis flights and of the gain-schedule design.

Run ``python -m bench.autopilot``.  Prints, for each vehicle, the time to design its
gain schedule from scratch (trim + linearise + discrete LQR for every set; normally
cached on disk and only redone when a parameter file or the code changes) and the wall
time and real-time factor of the thesis goto flight (physics at 1 kHz, controller at
its own rate), with compiled kernels already loaded.
Targets: the Hybrid Quadrotor's 150 m goto under 1 s; design under 1 s.
"""
from __future__ import annotations

import argparse
import time

FLIGHTS = {"hybrid_quadrotor": ([0.0, 0.0, -30.0], [10.0, -150.0, -30.0]),
           "hybrid_plane": ([0.0, 0.0, -30.0], [10.0, -400.0, -30.0])}


def main(argv=None) -> int:
    argparse.ArgumentParser(
        prog="python -m bench.autopilot",
        description="Autopilot benchmark: wall time of the gain-schedule design and of each vehicle's "
                    "thesis leg (the vehicle's default guidance profile), compiled kernels loaded.").parse_args(argv)
    from autopilot.config import autopilot_params
    from autopilot.core import Autopilot
    from autopilot.fly import fly
    from autopilot.design.schedule import design_schedule
    from sitl.physics.vehicle import load_vehicle

    print(f"{'vehicle':18s} {'design (s)':>11s} {'flight (s)':>11s} {'sim (s)':>9s} {'x real time':>12s}")
    for name, (start, target) in FLIGHTS.items():
        v = load_vehicle(name)
        p = autopilot_params(v)
        design_schedule(v, p, use_cache=False)            # warm the compiled kernels
        t0 = time.perf_counter()
        sched = design_schedule(v, p, use_cache=False)
        t_design = time.perf_counter() - t0
        ap = Autopilot(v, (start[0], start[1], 0.0), p, sched)
        fly(name, start, [target], duration_s=5.0, autopilot=ap)     # warm-up
        ap = Autopilot(v, (start[0], start[1], 0.0), p, sched)
        t0 = time.perf_counter()
        f = fly(name, start, [target], duration_s=300.0, autopilot=ap)
        t_fly = time.perf_counter() - t0
        print(f"{name:18s} {t_design:11.2f} {t_fly:11.2f} {f.t_s[-1]:9.1f} {f.t_s[-1] / t_fly:12.1f}")
    print("targets: hybrid_quadrotor flight < 1 s; schedule design < 1 s (or cached)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
