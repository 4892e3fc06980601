"""SITL benchmark: start-up time, free-running speed of a closed-loop flight, real-time pacing quality.

Run ``python -m bench.sitl`` (``--sensors-only`` times only the free-running flight with
``--sensors ideal``, ``modelled`` and, unless ``--estimator off``, ``--estimator on``; ``--seconds 10`` shortens the real-time part,
``--cold`` adds a start-up with empty numba and gain-schedule caches, i.e. what a
first run costs).  Three figures:

1. **start-up**: wall time from launching ``python -m sitl`` to the first HEARTBEAT
   received on a UDP socket (warm caches, best and median of ``--starts``).
2. **as fast as possible**: real-time factor (sim time / wall time) of a
   closed-loop flight (arm, vertical take-off to 10 m, goto 20 m N 10 m E, land)
   at 1 kHz physics and a 100 Hz autopilot, with all telemetry streams sent over
   UDP and the tlog and truth.csv written, best of ``--afap-runs`` flights (the
   VM's speed varies between runs; timeit takes the best too), beside the same
   without truth.csv (the issue asks for telemetry and tlog), each also with the
   physics thread (:mod:`sitl.physics_thread`) the other way round from the
   loop's own choice, the four interleaved in every round; then one more
   flight, physics inline, with every part timed, for where the wall time went,
   including the physics alone (the compiled ``vehicle.advance_sampled`` calls).  The target is >= 100x real time.
   JSBSim's c172x (``bench.plant``'s reference, when jsbsim is installed) is timed in every round
   too: the machine's speed, for reading figures of different runs and machines side by side.
3. **real time**: the same flight at speedup 1 for ``--seconds`` (default 60):
   drift of sim time against wall time at the end (target < 5 ms), the largest
   drift, and the 50th/99th percentile and maximum of the tick lateness (how late
   each 10 ms tick started behind its wall-clock deadline).

The flight uses the real ``autopilot.core.Autopilot`` when it exists; otherwise the
FakeAutopilot of the tests (zero volts: the vehicle stays on the ground, where
the contact model makes the physics slower) and it says so.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


class _Timed:
    """Wraps an object, accumulating the wall time of some of its methods."""

    def __init__(self, obj, names, acc):
        object.__setattr__(self, "_obj", obj)
        object.__setattr__(self, "_acc", acc)
        for n in names:
            fn = getattr(obj, n)

            def timed(*a, _fn=fn, _n=n, **k):
                t0 = time.perf_counter()
                try:
                    return _fn(*a, **k)
                finally:
                    acc[_n] = acc.get(_n, 0.0) + time.perf_counter() - t0
            object.__setattr__(self, n, timed)

    def __getattr__(self, name):
        return getattr(self._obj, name)


def _autopilot(vehicle):
    try:
        from autopilot.core import Autopilot
        return Autopilot(vehicle), "autopilot.core.Autopilot"
    except ImportError:
        sys.path.insert(0, str(ROOT))
        from tests.integration.fake_autopilot import FakeAutopilot
        return FakeAutopilot(vehicle), "FakeAutopilot (autopilot.core absent: the vehicle stays on the ground)"


class _Script:
    """The flight: commands at fixed sim times (through the autopilot API, as the MAVLink face would).

    ``estimator``: the controller's :class:`autopilot.estimation.onboard.OnboardEstimator` (None: the
    autopilot flies on the truth); with one the times count from the first tick its pre-arm check
    passes (aligned, GPS fix, converged), as a pilot waits for it."""

    def __init__(self, ap, estimator=None):
        self.ap = ap
        self.estimator = estimator
        self.t0_s = None if estimator is not None else 0.0
        # (sim time s, command), in time order; a command runs at the first tick at or after its time
        self.todo = [(0.5, ap.arm), (1.0, lambda: ap.takeoff(10.0)), (12.0, lambda: ap.goto(20.0, 10.0, -10.0)),
                     (40.0, ap.land)]

    def before_update(self, t_us, truth):
        if self.t0_s is None:
            if self.estimator.prearm_failure() is not None:
                return
            self.t0_s = t_us / 1e6
        todo = self.todo
        while todo and t_us / 1e6 - self.t0_s >= todo[0][0]:
            todo.pop(0)[1]()


def _sink():
    """A bound UDP socket the telemetry is sent to.  It is not read (the kernel drops what overflows), so no
    receiving thread competes for the GIL with the loop; a real ground station is another process."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1], s


def flight(vehicle_name: str, speedup: float, seconds: float, log_dir: Path, physics_hz: float = 1000.0,
           timed: bool = True, truth_csv: bool = True, physics_thread: bool | None = None, sensors: str = "ideal",
           estimator: str = "off"):
    """Fly the scripted flight in-process; returns (stats, breakdown dict, autopilot label, packets sent).

    ``timed``: wrap the parts in timers for the breakdown (about a microsecond per wrapped call, a
    few per cent of the wall time: the headline figure comes from flights without them); the timed
    flight runs its physics inline (``physics_thread`` False), so the physics can be timed.
    ``truth_csv``: write the truth log too.  ``physics_thread``: as :class:`sitl.loop.SimLoop`'s.
    ``sensors``: ``"ideal"`` or ``"modelled"``, as ``python -m sitl --sensors``; ``estimator``: ``"on"``
    flies on the state estimate, as ``python -m sitl --estimator on`` (and implies the modelled sensors)."""
    from autopilot.embedded import EmbeddedAutopilot
    from sitl.loop import SimLoop, SitlConfig
    from sitl.physics.vehicle import load_vehicle

    acc: dict = {}
    vehicle = load_vehicle(vehicle_name)
    ap, label = _autopilot(vehicle)
    port, sock = _sink()
    if estimator == "on":
        sensors = "modelled"                 # the estimator needs the sensor models' readings
    cfg = SitlConfig(vehicle=vehicle_name, outs=(("127.0.0.1", port),), log_dir=log_dir,
                     options=(("estimator", estimator),))
    if timed:
        ctrl = EmbeddedAutopilot(vehicle, cfg, autopilot=_Timed(ap, ["update"], acc))
        ctrl_t = _Timed(ctrl, ["after_update", "service_io"], acc)
        tv = _Timed(vehicle, ["advance_sampled", "truth", "truth_from", "ground_event_from"], acc)
    else:
        ctrl = ctrl_t = EmbeddedAutopilot(vehicle, cfg, autopilot=ap)
        tv = vehicle
    loop = SimLoop(tv, ctrl_t, speedup=speedup, config=cfg, truth_csv=log_dir / "truth.csv" if truth_csv else None,
                   participants=[_Script(ap, ctrl.estimator)], physics_hz=physics_hz,
                   physics_thread=False if timed else physics_thread)
    if sensors == "modelled":
        from sitl.sensors.tick import TickSensors
        loop.sensors = TickSensors.for_vehicle(vehicle, loop.tick_us / 1e6, home=cfg.home)
        # a hot start (a fix from the first reading, not after the receiver's cold start): the flight
        # with the estimator flies the same script as the others, within the same time
        gps = loop.sensors.suite.gps
        gps.params = dataclasses.replace(gps.params, time_to_fix_s=0.0)
    if timed:
        outputs = loop._after_update              # the tick's outputs: telemetry and the truth-log row

        def timed_outputs(*a):
            t0 = time.perf_counter()
            try:
                return outputs(*a)
            finally:
                acc["outputs"] = acc.get("outputs", 0.0) + time.perf_counter() - t0
        loop._after_update = timed_outputs
    loop.start()
    acc.clear()                              # not the warm-up
    stats = loop.run(seconds)
    sock.close()
    acc["physics_thread"] = loop.physics_on_thread
    return stats, acc, label, ctrl.face.stats.tx_packets


def startup(n: int, env_extra=None, controller=None) -> list[float]:
    """Seconds from launching ``python -m sitl`` to its first HEARTBEAT, ``n`` times."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as mavlink
    times = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.5)
        port = s.getsockname()[1]
        env = dict(os.environ, **(env_extra or {}))
        cmd = [sys.executable, "-m", "sitl", "--out", f"udp:127.0.0.1:{port}", "--no-logs", "--duration", "600",
               "--quiet"]
        if controller:
            cmd += ["--controller", controller]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        parser = mavlink.MAVLink(None)
        got = None
        try:
            while got is None and time.perf_counter() - t0 < 900:
                if proc.poll() is not None:
                    raise RuntimeError("python -m sitl exited: " + proc.stderr.read().decode()[-500:])
                try:
                    data = s.recv(65535)
                except socket.timeout:
                    continue
                for m in parser.parse_buffer(data) or ():
                    if m.get_type() == "HEARTBEAT":
                        got = time.perf_counter() - t0
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
            s.close()
        times.append(got)
    return times


def sleep_baseline(seconds: float, period_s: float = 0.01):
    """Lateness (ms: p50, p99, max) of a bare sleep-until-absolute-deadline loop: the machine's own jitter."""
    import numpy as np
    late = []
    t0 = time.perf_counter()
    for k in range(1, int(seconds / period_s) + 1):
        deadline = t0 + k * period_s
        while True:
            rem = deadline - time.perf_counter()
            if rem <= 0:
                break
            time.sleep(rem)
        late.append(time.perf_counter() - deadline)
    a = np.array(late) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max())


#: JSBSim steps per machine-speed reference timing (0.2-0.4 s on the dev VM)
REFERENCE_STEPS = 20_000


#: the settings of figure 2b: (label, ``--sensors``, ``--estimator``)
SENSOR_SETTINGS = (("--sensors ideal", "ideal", "off"), ("--sensors modelled", "modelled", "off"),
                   ("--estimator on", "modelled", "on"))


def sensors_figure(args) -> int:
    """Figure 2b: the free-running flight (telemetry and tlog, no truth.csv, the physics thread as the
    loop chooses) with ``--sensors ideal``, ``--sensors modelled`` and (``--estimator on``, the default)
    the modelled sensors with the state estimator flown on, interleaved in every round, best of
    ``--afap-runs``; the differences per tick are what sampling the sensor suite and running the
    estimator cost."""
    print(f"SITL benchmark, {args.vehicle}, physics {args.physics_hz:g} Hz, autopilot 100 Hz, {os.cpu_count()} CPUs")
    settings = [s for s in SENSOR_SETTINGS if args.estimator == "on" or s[2] == "off"]
    runs = {name: [] for name, _, _ in settings}
    for _ in range(max(1, args.afap_runs)):
        for name, sensors, estimator in settings:
            with tempfile.TemporaryDirectory() as d:
                st, acc, label, sent = flight(args.vehicle, 0.0, args.afap_seconds, Path(d), args.physics_hz,
                                              timed=False, truth_csv=False, sensors=sensors, estimator=estimator)
                runs[name].append((st.wall_s, st, acc["physics_thread"], sent))
    print(f"2b. as fast as possible, {label}, telemetry and tlog, best of {args.afap_runs} flights each "
          f"(interleaved; target >= 100x):")
    best = {}
    for name, rs in runs.items():
        wall, st, threaded, sent = min(rs, key=lambda r: r[0])
        best[name] = st
        factors = [r[1].real_time_factor for r in rs]
        print(f"   {name:19s} {st.real_time_factor:6.1f}x real time ({st.sim_s:.0f} s in {st.wall_s:.2f} s, "
              f"{1e6 * st.wall_s / st.ticks:.1f} us a tick; median {statistics.median(factors):.1f}x, worst "
              f"{min(factors):.1f}x; physics thread {'on' if threaded else 'off'}; {sent} packets)")
    us = {name: 1e6 * st.wall_s / st.ticks for name, st in best.items()}
    names = list(us)
    for a, b in zip(names, names[1:]):
        print(f"   {b} - {a}: {us[b] - us[a]:+.1f} us a tick ({100 * (us[b] / us[a] - 1):+.1f} % wall time)")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.sitl", description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicle", default="hybrid_quadrotor")
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the real-time run (default 60)")
    ap.add_argument("--afap-seconds", type=float, default=60.0, help="length of the free-running flight (default 60)")
    ap.add_argument("--afap-runs", type=int, default=3,
                    help="free-running flights to time; the best is reported, as timeit does (default 3)")
    ap.add_argument("--starts", type=int, default=3, help="warm start-ups to time (default 3)")
    ap.add_argument("--cold", action="store_true", help="also time a start-up with empty caches (slow)")
    ap.add_argument("--physics-hz", type=float, default=1000.0, help="physics rate of the flights (default 1000)")
    ap.add_argument("--sensors-only", action="store_true",
                    help="only the free-running flight with --sensors ideal, modelled and (--estimator on) "
                         "the estimator flown on, interleaved (figure 2b)")
    ap.add_argument("--estimator", choices=("on", "off"), default="on",
                    help="with --sensors-only: also the modelled sensors with --estimator on (default on)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    if args.sensors_only:
        return sensors_figure(args)
    try:
        import autopilot.core  # noqa: F401
        controller = None
    except ImportError:
        controller = "tests.integration.fake_autopilot:FakeEmbedded"

    print(f"SITL benchmark, {args.vehicle}, physics {args.physics_hz:g} Hz, autopilot 100 Hz, {os.cpu_count()} CPUs")
    if args.cold:
        with tempfile.TemporaryDirectory() as nb, tempfile.TemporaryDirectory() as gs:
            cold = startup(1, {"NUMBA_CACHE_DIR": nb, "HYBRID_SITL_CACHE": gs}, controller)[0]
        print(f"1. start-up to first HEARTBEAT, cold (numba compiling, gain schedule designed): {cold:6.1f} s")
    warm = startup(args.starts, controller=controller) if args.starts > 0 else []
    if warm:
        print(f"1. start-up to first HEARTBEAT, warm caches: best {min(warm):.2f} s, median "
              f"{statistics.median(warm):.2f} s ({args.starts} starts)")

    # four settings, interleaved in every round (the VM's speed drifts between runs): everything on,
    # and the setting (telemetry and tlog, no truth.csv), each with the physics thread as the
    # loop chooses it (off beside a truth log, on without) and the other way round
    settings = [("telemetry, tlog and truth.csv", dict(truth_csv=True, physics_thread=None)),
                ("  the same, physics thread forced on", dict(truth_csv=True, physics_thread=True)),
                ("telemetry and tlog (no truth.csv)", dict(truth_csv=False, physics_thread=None)),
                ("  the same, physics thread off", dict(truth_csv=False, physics_thread=False))]
    runs = {name: [] for name, _ in settings}
    # the machine's speed in the same rounds: JSBSim's c172x, the plant benchmark's reference (a
    # factor above on a VM in a slow spell and one in a fast spell differ by up to 2x)
    from bench.plant import jsbsim_runner
    js_run = jsbsim_runner()
    js_sps = []
    for _ in range(max(1, args.afap_runs)):
        if js_run is not None:
            t0 = time.perf_counter()
            js_run(REFERENCE_STEPS)
            js_sps.append(REFERENCE_STEPS / (time.perf_counter() - t0))
        for name, kw in settings:
            with tempfile.TemporaryDirectory() as d:
                st, acc, label, sent = flight(args.vehicle, 0.0, args.afap_seconds, Path(d), args.physics_hz,
                                              timed=False, **kw)
                tlog = os.path.getsize(Path(d) / "flight.tlog")
                truth = os.path.getsize(Path(d) / "truth.csv") if kw["truth_csv"] else 0
                runs[name].append((st.wall_s, st, sent, tlog, truth, acc["physics_thread"]))
    print(f"2. as fast as possible, {label}, best of {args.afap_runs} flights per setting (target >= 100x):")
    for name, _ in settings:
        factors = [r[1].real_time_factor for r in runs[name]]
        _, st, sent, tlog, truth, threaded = min(runs[name], key=lambda r: r[0])
        files = f"tlog {tlog / 1e6:.1f} MB" + (f", truth.csv {truth / 1e6:.1f} MB" if truth else "")
        print(f"   {name:37s} {st.real_time_factor:6.1f}x real time ({st.sim_s:.0f} s in {st.wall_s:.2f} s; median "
              f"{statistics.median(factors):.1f}x, worst {min(factors):.1f}x; physics thread "
              f"{'on' if threaded else 'off'}; {sent} packets, {files})")
    if js_sps:
        print(f"   machine speed in the same rounds: JSBSim c172x at 1 kHz {max(js_sps):,.0f} steps/s (best of "
              f"{len(js_sps)}; median {statistics.median(js_sps):,.0f}), for comparing runs and machines")
    else:
        print("   machine speed: JSBSim not installed (pip install jsbsim), no reference figure")
    with tempfile.TemporaryDirectory() as d:
        st, acc, label, sent = flight(args.vehicle, 0.0, args.afap_seconds, Path(d), args.physics_hz)
    print(f"   where the time goes (one more flight, physics inline, each part timed: {st.real_time_factor:.1f}x "
          f"with the timers):")
    phys = acc.get("advance_sampled", 0.0)
    outputs = [("MAVLink out (face.publish)", acc.get("after_update", 0.0)),
               ("truth-log rows", acc.get("outputs", 0.0) - acc.get("after_update", 0.0))]
    parts = [("physics (vehicle.advance_sampled)", phys),
             ("truth sample", acc.get("truth", 0.0) + acc.get("truth_from", 0.0)),
             ("crash check", acc.get("ground_event_from", 0.0)), ("autopilot update", acc.get("update", 0.0)),
             ("MAVLink in (face.receive)", acc.get("service_io", 0.0))]
    other = st.wall_s - sum(v for _, v in parts + outputs)
    for name, v in parts + outputs + [("loop, script", other)]:
        print(f"   {name:34s} {v:7.3f} s {100 * v / st.wall_s:5.1f} %")
    print(f"   physics alone would run at {st.sim_s / phys:6.1f}x real time" if phys > 0 else "")
    with tempfile.TemporaryDirectory() as d:
        st, acc, label, sent = flight(args.vehicle, 1.0, args.seconds, Path(d), args.physics_hz)
        print(f"3. real time (speedup 1) for {st.sim_s:.0f} s, {label}:")
        print(f"   drift at the end {st.final_drift_ms:.3f} ms (target < 5 ms); tick lateness p50 "
              f"{st.lateness_p50_ms:.3f} ms, p99 {st.lateness_p99_ms:.3f} ms, max {st.lateness_max_ms:.3f} ms; "
              f"slips {st.slips}; busy {100 * st.busy_fraction:.1f} % of the wall time")
        b50, b99, bmax = sleep_baseline(min(args.seconds, 10.0))
        print(f"   baseline, a bare sleep-until-deadline loop on this machine: lateness p50 {b50:.3f} ms, "
              f"p99 {b99:.3f} ms, max {bmax:.3f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
