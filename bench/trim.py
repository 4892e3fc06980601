"""Trim and linearisation speed: the full propeller sweep and one linearisation, on one core.

Run ``python -m bench.trim``.  After a warm-up that excludes compilation (numba caches the kernels
on disk) it times:

* the full sweep of the brief: both vehicles, three propellers each (Hybrid Quadrotor 14x7E, 14x10E,
  14x12E on all rotors; Hybrid Plane 17x8E, 14x7E, 14x10E on the lift rotors), 0-25 m/s in 1 m/s
  steps, level flight, with continuation and multistart (target < 5 s);
* the linearisation of one point (A and B by Richardson-extrapolated central differences plus the
  labelled ``control.StateSpace``; target < 50 ms), averaged over the sweep's points;

and prints how many points trimmed, the solver iterations and the plant evaluations per second.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

PROPS = {"hybrid_quadrotor": ("apc_14x7e", "apc_14x10e", "apc_14x12e"),
         "hybrid_plane": ("apc_17x8e", "apc_14x7e", "apc_14x10e")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.trim", description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="timed repetitions of the sweep (best is shown)")
    args = ap.parse_args(argv)

    from autopilot.design.linearise import linearise
    from autopilot.design.performance import vehicle_with_props
    from autopilot.design.trim import trim_sweep
    from sitl.physics.vehicle import load_vehicle

    speeds = np.arange(0.0, 25.0 + 1e-9, 1.0)
    cases = []
    for name, props in PROPS.items():
        base = load_vehicle(name)
        for prop in props:
            cases.append((name, prop, vehicle_with_props(base, prop)))
    # warm-up: load every compiled kernel once
    t0 = time.perf_counter()
    for name, prop, v in cases[::3]:
        linearise(v, trim_sweep(v, [0.0, 1.0])[-1])
    warm = time.perf_counter() - t0

    best = None
    for _ in range(max(1, args.repeats)):
        per = []
        t_all = time.perf_counter()
        results = []
        for name, prop, v in cases:
            t = time.perf_counter()
            pts = trim_sweep(v, speeds)
            per.append(time.perf_counter() - t)
            results.append((name, prop, v, pts))
        total = time.perf_counter() - t_all
        if best is None or total < best[0]:
            best = (total, per, results)
    total, per, results = best
    print(f"warm-up (kernel load/compile) {warm:.2f} s")
    print(f"{'vehicle':18s} {'prop':11s} {'sweep s':>8s} {'ok':>6s} {'iter/pt':>8s}  failures")
    n_pts = 0
    for (name, prop, v, pts), t in zip(results, per):
        ok = sum(p.success for p in pts)
        n_pts += len(pts)
        fails = ", ".join(f"{p.airspeed_mps:g}" for p in pts if not p.success) or "-"
        print(f"{name:18s} {prop:11s} {t:8.3f} {ok:3d}/{len(pts):<3d} {np.mean([p.iterations for p in pts]):8.1f}"
              f"  {fails}")
    print(f"full sweep: {n_pts} points in {total:.2f} s ({1e3 * total / n_pts:.1f} ms per point; target < 5 s)")

    lin = []
    for name, prop, v, pts in results:
        for p in pts:
            if p.success:
                t = time.perf_counter()
                linearise(v, p)
                lin.append(time.perf_counter() - t)
    lin = np.array(lin)
    print(f"linearisation: {1e3 * lin.mean():.2f} ms mean, {1e3 * lin.max():.2f} ms max over {lin.size} points "
          f"(target < 50 ms)")
    # raw plant speed through the compiled trim kernel, for scale
    from autopilot.design.trim import _Problem, reference_attitude
    from sitl.physics.equilibrium import hover_state_and_inputs
    v = cases[0][2]
    x, u = hover_state_and_inputs(v)
    prob = _Problem(v, 13.0, 0.0, 0.0, 30.0, reference_attitude(v), x, u)
    z = np.concatenate([np.zeros(3), x[13 + v.n_rotors:13 + 2 * v.n_rotors] / prob.om_scale])
    n = 200
    t = time.perf_counter()
    for _ in range(n):
        prob._cache_j = (None, None, None)
        prob.jac(z)
    dt = (time.perf_counter() - t) / n
    evals = 2 * (1 + 2 * prob.nz)
    print(f"trim Jacobian ({prob.nz} unknowns, {evals} plant evaluations): {1e6 * dt:.0f} us "
          f"= {1e6 * dt / evals:.1f} us per plant evaluation incl. overhead")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
