"""Plant speed benchmark: RK4 steps per second at a 1 ms step, against JSBSim.

Run ``python -m bench.plant``.  For each vehicle it times the compiled
integrator (all components, ETDRK4/RK4, 4 plant evaluations per step) in a
representative flight condition (hover, and level flight trimmed at 13 m/s),
after a warm-up that excludes compilation, and prints steps/s.  In the same run it
times JSBSim's c172x at 1 kHz (``pip install jsbsim``), the reference the
project's target is set against (Hybrid Plane >= 2x JSBSim).

``--options lifting_line,slipstream`` adds rows for each vehicle with those physics options of
its file turned on (``wing_model = "lifting_line"``, ``slipstream = true``; both off in the
shipped files); the option may be repeated, one set of rows per set of options.

Both are timed the same way, best of ``--repeats`` rounds in which every model
runs once (interleaved, so that the ratios compare the models at the same
machine speed): by default on the CPU time of the calling thread
(``time.thread_time``; JSBSim and the compiled plant both run in it), which on a
shared machine is not inflated by other processes taking the cores; ``--clock
wall`` times wall-clock instead (``time.perf_counter``).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time


CLOCKS = {"cpu": time.thread_time, "wall": time.perf_counter}

#: the physics options ``--options`` turns on, as fields of the vehicle file (``VehicleParams``)
OPTIONS = {"lifting_line": {"wing_model": "lifting_line"}, "slipstream": {"slipstream": True}}


def parse_options(text: str) -> tuple[str, ...]:
    """``"lifting_line,slipstream"`` -> ``("lifting_line", "slipstream")`` (each a key of :data:`OPTIONS`)."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in OPTIONS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"options are a comma-separated list of {', '.join(OPTIONS)}; got {text!r}")
    return names


def _cruise(v):
    """The vehicle trimmed in level flight at 13 m/s (``autopilot.design.trim``): open loop it stays in
    cruise for the timed steps (an untrimmed state accelerated, or fell, out of it)."""
    from autopilot.design.trim import trim
    p = trim(v, 13.0)
    if not p.success:
        raise RuntimeError(f"{v.params.name}: no trim at 13 m/s ({p.message})")
    return p.x, p.u


def vehicle_runners(name: str, options: tuple[str, ...] = ()) -> dict:
    """``{condition: run(n)}``: ``n`` compiled steps of the vehicle from hover or trimmed cruise,
    with the physics ``options`` (keys of :data:`OPTIONS`) turned on."""
    from sitl.physics.vehicle import Vehicle, load_vehicle
    from sitl.physics.equilibrium import hover_state_and_inputs

    v = load_vehicle(name)
    if options:
        fields = {k: val for o in options for k, val in OPTIONS[o].items()}
        v = Vehicle(dataclasses.replace(v.params, **fields), v.source)
    out = {}
    for label, make in (("hover", hover_state_and_inputs), ("cruise 13 m/s", _cruise)):
        x, u = make(v)
        v.advance(x, u, 0.0, 10)                  # compile / load cache
        out[label] = lambda n, x=x, u=u: v.advance(x, u, 0.0, n)
    return out


def jsbsim_runner():
    """``run(n)``: ``n`` steps of JSBSim's c172x at 1 kHz in level flight (None without jsbsim)."""
    try:
        import jsbsim
    except ImportError:
        return None
    import os
    import tempfile
    cwd = os.getcwd()
    os.chdir(tempfile.mkdtemp(prefix="jsbsim-"))     # c172x writes a CSV log into the cwd at load
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        # JSBSim's banner goes to the process' standard output (file descriptor 1), not sys.stdout
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            try:
                fdm = jsbsim.FGFDMExec(None)
                fdm.set_debug_level(0)
                fdm.load_model("c172x")
            finally:
                os.dup2(saved, 1)
        fdm.disable_output()          # the c172x model otherwise writes JSBout172B.csv into the cwd
        fdm.set_dt(0.001)
        fdm["ic/h-sl-ft"] = 3000.0
        fdm["ic/vc-kts"] = 100.0
        fdm.run_ic()
        fdm["fcs/mixture-cmd-norm"] = 1.0
        fdm["propulsion/magneto_cmd"] = 3
        fdm["propulsion/starter_cmd"] = 1
        fdm["propulsion/set-running"] = -1
        fdm["fcs/throttle-cmd-norm"] = 0.8
        for _ in range(1000):
            fdm.run()
    finally:
        os.close(saved)
        os.chdir(cwd)

    def run(n):
        for _ in range(n):
            fdm.run()
    return run


def timed(runners: dict, n_steps: int, repeats: int, clock) -> dict:
    """Best steps/s of each runner over ``repeats`` rounds, the runners interleaved in every round:
    the machine's speed drifts (other jobs, the VM's host), and a ratio of figures taken minutes
    apart measures that drift as much as the models."""
    best = {k: float("inf") for k in runners}
    for _ in range(repeats):
        for k, run in runners.items():
            t0 = clock()
            run(n_steps)
            best[k] = min(best[k], clock() - t0)
    return {k: n_steps / t for k, t in best.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.plant", description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50000, help="steps per timing (default 50000)")
    ap.add_argument("--repeats", type=int, default=5, help="timings per figure, the best is kept (default 5)")
    ap.add_argument("--clock", choices=sorted(CLOCKS), default="cpu",
                    help="cpu: CPU time of this thread (default); wall: wall-clock")
    ap.add_argument("--options", type=parse_options, action="append", default=[], metavar="NAME[,NAME]",
                    help=f"also time each vehicle with these physics options on ({', '.join(OPTIONS)}); "
                         "repeat for several sets")
    args = ap.parse_args(argv)
    runners = {}
    js_run = jsbsim_runner()
    if js_run is not None:
        runners["JSBSim c172x"] = js_run
    for name in ("hybrid_quadrotor", "hybrid_plane"):
        for options in [()] + args.options:
            tag = f" [{'+'.join(options)}]" if options else ""
            for label, run in vehicle_runners(name, options).items():
                runners[f"{name} {label}{tag}"] = run
    sps = timed(runners, args.steps, args.repeats, CLOCKS[args.clock])
    js = sps.get("JSBSim c172x")
    print(f"best of {args.repeats} x {args.steps} steps, {args.clock} clock, the models interleaved in every round")
    width = max(34, *(len(k) + 8 for k in sps))
    print(f"{'model':{width}s} {'steps/s':>12s} {'x real time':>12s} {'vs JSBSim':>10s}")
    if js is None:
        print("JSBSim not installed (pip install jsbsim): no reference figure")
    for k, v in sps.items():
        ratio = f"{v / js:10.2f}" if js else f"{'-':>10s}"
        print(f"{k + ' @ 1 kHz':{width}s} {v:12,.0f} {v / 1000:12.1f} {ratio}")
    print("target: hybrid_plane >= 2.00 x JSBSim")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
