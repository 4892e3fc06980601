"""Fleet benchmark: how many vehicles one emulator process holds at real time.

Run ``python -m bench.fleet`` (``--vehicles 30 --seconds 20``; ``--find-max`` also searches the largest
fleet that holds).  Each trial is the real command line,
``python -m sitl --count N --speedup 1 --out udp:127.0.0.1:BASE --duration S`` (the embedded autopilot,
every telemetry stream at its default rate, the tlog; ``--logs all`` adds truth.csv, ``--logs none``
writes nothing), with a ground station per vehicle in this process on the fleet's ports: it reads
(and drops) the vehicle's telemetry, sends a GCS HEARTBEAT a second, and arms the vehicle and takes
it off to 10 m, so the vehicles hover under closed-loop control for most of the run (``--ground``:
they stay on the ground).  Printed per trial: the tick lateness over every tick of every vehicle
(p50, p99, max: how late each 10 ms controller tick started behind its wall-clock deadline), the
slips (more than 0.5 s behind), the emulator's CPU use, the load average before and after and what
other jobs used of the machine meanwhile (its busy time less the emulator's and the bench's, from
``/proc/stat``), and whether real time held: p99 < 2 ms and no slip.  ``--trace DIR`` records each trial's every tick (:class:`sitl.fleet.FleetTrace`) and prints
which ticks carried the most work and where the late ticks came from.  Before and after, the machine's own jitter: the lateness of a bare sleep-until-deadline
loop (on a machine shared with other jobs it alone can miss the 2 ms).

Timings depend on the machine and on what else runs on it: the figures of docs/benchmarks.md
name the machine, and the tests never assert any.
"""
from __future__ import annotations

import argparse
import os
import random
import re
import resource
import select
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: the fleet's port stride (sitl.fleet.PORT_STRIDE)
STRIDE = 20
#: real time holds when the 99th percentile of the tick lateness is below this, ms
P99_TARGET_MS = 2.0
_FLEET_LINE = re.compile(r"fleet stopped .*?(\d+) ticks in ([\d.]+) s wall, CPU (\d+) % of a core; tick lateness "
                         r"p50 ([\d.]+) ms, "
                         r"p99 ([\d.]+) ms, max ([\d.]+) ms; slips (\d+)")


class GroundStations:
    """One UDP socket per vehicle on the fleet's ports: reads and drops the telemetry, answers with
    GCS HEARTBEATs (1 Hz), and arms and takes off each vehicle once it is heard."""

    def __init__(self, n: int, takeoff: bool = True):
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import ardupilotmega as mavlink
        self.mavlink = mavlink
        self.n, self.takeoff = n, takeoff
        rnd = random.Random()
        for _ in range(100):
            base = rnd.randrange(20_000, 60_000 - STRIDE * n)
            socks = []
            try:
                for i in range(n):
                    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    socks.append(s)
                    s.bind(("127.0.0.1", base + STRIDE * i))
                    s.setblocking(False)
                break
            except OSError:
                for s in socks:
                    s.close()
        else:
            raise RuntimeError("no free run of UDP ports")
        self.base, self.socks = base, socks
        self.peer = [None] * n
        self.packets = [0] * n
        self.flying = [False] * n
        self.enc = [mavlink.MAVLink(None, srcSystem=255, srcComponent=190) for _ in range(n)]
        self._on = True
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _send(self, i, msg):
        if self.peer[i] is not None:
            try:
                self.socks[i].sendto(msg.pack(self.enc[i]), self.peer[i])
            except OSError:
                pass

    def _run(self):
        mav = self.mavlink
        by_fd = {s.fileno(): i for i, s in enumerate(self.socks)}
        next_beat = time.monotonic()
        while self._on:
            ready, _, _ = select.select(self.socks, [], [], 0.05)
            for s in ready:
                i = by_fd[s.fileno()]
                try:
                    while True:
                        _, addr = s.recvfrom(65535)
                        self.packets[i] += 1
                        self.peer[i] = addr
                except (BlockingIOError, OSError):
                    pass
            now = time.monotonic()
            if now >= next_beat:
                next_beat = now + 1.0
                for i in range(self.n):
                    self._send(i, mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
                    if self.takeoff and self.peer[i] is not None and not self.flying[i]:
                        self.flying[i] = True          # arm, then take off (repeated commands are harmless)
                        for cmd, p in ((mav.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0]),
                                       (mav.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, float("nan"), float("nan"),
                                                                  float("nan"), 10.0])):
                            self._send(i, mav.MAVLink_command_long_message(i + 1, 1, cmd, 0, *p))

    def close(self):
        self._on = False
        self._t.join(2.0)
        for s in self.socks:
            s.close()


def _machine_cpu_s():
    """(busy, steal) CPU seconds of the whole machine so far, every core (``/proc/stat``; None elsewhere)."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    hz = os.sysconf("SC_CLK_TCK")
    user, nice, system, idle, iowait, irq, softirq, steal = (v + [0] * 8)[:8]
    return (user + nice + system + irq + softirq) / hz, steal / hz


def trial(n: int, seconds: float, logs: str = "tlog", takeoff: bool = True, quiet: bool = False,
          trace=None) -> dict:
    """One fleet of ``n`` at speed-up 1 for ``seconds``: lateness figures, CPU, whether real time held
    (``trace``: a path, the fleet's timing record of every tick is written there, ``.npz``)."""
    load = os.getloadavg()[0]
    gcs = GroundStations(n, takeoff)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if trace:
        env["SITL_FLEET_TRACE"] = str(trace)
    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, "-m", "sitl", "--count", str(n), "--speedup", "1", "--duration", f"{seconds:g}",
               "--out", f"udp:127.0.0.1:{gcs.base}"]
        cmd += ["--no-logs"] if logs == "none" else ["--log-dir", d] + (["--no-truth-log"] if logs == "tlog" else [])
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        self0, machine0 = resource.getrusage(resource.RUSAGE_SELF), _machine_cpu_s()
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=seconds + 600)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        self1, machine1 = resource.getrusage(resource.RUSAGE_SELF), _machine_cpu_s()
    gcs.close()
    if proc.returncode != 0:
        raise RuntimeError(f"python -m sitl --count {n} exited with {proc.returncode}: {proc.stderr[-800:]}")
    m = _FLEET_LINE.search(proc.stdout)
    if m is None:
        raise RuntimeError(f"no fleet summary in the output:\n{proc.stdout[-2000:]}")
    started = re.search(r"started in ([\d.]+) s", proc.stdout)
    start_s = float(started.group(1)) if started else float("nan")
    ticks, fleet_wall, run_cpu, p50, p99, mx, slips = (int(m.group(1)), float(m.group(2)), int(m.group(3)) / 100,
                                                      float(m.group(4)), float(m.group(5)), float(m.group(6)),
                                                      int(m.group(7)))
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    # what other jobs used of the machine meanwhile: its busy time less the emulator's and this process's
    # (the ground stations), in cores; and the time the hypervisor took (steal)
    others = steal = float("nan")
    if machine0 is not None and machine1 is not None and wall > 0:
        mine = cpu + (self1.ru_utime - self0.ru_utime) + (self1.ru_stime - self0.ru_stime)
        others = max(0.0, (machine1[0] - machine0[0]) - mine) / wall
        steal = (machine1[1] - machine0[1]) / wall
    out = {"vehicles": n, "ticks": ticks, "wall_s": fleet_wall, "p50_ms": p50, "p99_ms": p99, "max_ms": mx,
           "slips": slips, "start_s": start_s, "process_wall_s": wall, "run_cpu_fraction": run_cpu,
           "cpu_fraction": cpu / wall if wall > 0 else float("nan"),
           "flying": sum(gcs.flying), "heard": sum(1 for p in gcs.packets if p > 0),
           "held": p99 < P99_TARGET_MS and slips == 0, "load_before": load, "load_after": os.getloadavg()[0],
           "others_cores": others, "steal_cores": steal}
    if not quiet:
        print(f"   {n:3d} vehicles: tick lateness p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {mx:.3f} ms; slips {slips}; "
              f"{ticks} ticks in {fleet_wall:.1f} s; CPU while running {100 * run_cpu:.0f} % of a core "
              f"({100 * run_cpu / n:.1f} % a vehicle{', behind: it got no more' if p50 > 1.0 else ''}; start-up "
              f"{start_s:.1f} s); {out['heard']} heard, {out['flying']} commanded "
              f"to fly; load average {load:.1f} before, {out['load_after']:.1f} after, other jobs "
              f"{100 * others:.0f} % of a core meanwhile (steal {100 * steal:.1f} %) -> real time "
              f"{'held' if out['held'] else 'NOT held'}", flush=True)
    return out


def replay_lateness_ms(tr: dict, overhead_s: float = 15e-6):
    """The tick lateness (ms) the fleet's own work would give on a core of its own: the traced ticks
    replayed in deadline order on one server, each taking its CPU time (``time.thread_time``, not
    stretched by other jobs) plus ``overhead_s`` of scheduling; a trace of a loaded machine so tells
    the fleet's lumps of work from the machine's interruptions."""
    import numpy as np
    due, cpu = tr["tick_due_s"], tr["tick_cpu_s"]
    late = np.empty(len(due))
    t = -np.inf
    for j in np.lexsort((tr["tick_vehicle"], due)):
        t = max(t, due[j])
        late[j] = t - due[j]
        t += cpu[j] + overhead_s
    return late * 1e3


def trace_summary(path, lines: int = 6) -> str:
    """What a fleet trace (``--trace``) shows: the ticks' CPU time, the ticks where the whole fleet's
    work was largest (the lumps: sum over the vehicles of their tick ``k``), the late episodes (runs
    of ticks stepped back to back, with their CPU and wall time) and the replayed lateness."""
    import numpy as np
    tr = dict(np.load(path))
    v, k = tr["tick_vehicle"].astype(int), tr["tick_index"].astype(int)
    st, wall, cpu = tr["tick_start_s"], tr["tick_wall_s"], tr["tick_cpu_s"]
    late = (st - tr["tick_due_s"]) * 1e3
    out = [f"   trace {path}: {len(v)} ticks; CPU a tick p50 {1e3 * np.median(cpu):.3f} ms, p99 "
           f"{1e3 * np.percentile(cpu, 99):.3f} ms, max {1e3 * cpu.max():.3f} ms; wall beyond CPU in ticks "
           f"{(wall - cpu).sum():.2f} s, {int(tr['tick_preempted'].sum())} preemptions; "
           f"{len(tr['gc_wall_s'])} collections (max {1e3 * tr['gc_wall_s'].max() if len(tr['gc_wall_s']) else 0:.2f} ms)"]
    per_k = np.bincount(k, weights=cpu)
    med = np.median(per_k)
    top = np.argsort(per_k)[::-1][:lines]
    out.append(f"   the fleet's CPU at tick k (all vehicles), median {1e3 * med:.2f} ms; largest: " +
               ", ".join(f"k={j} {1e3 * per_k[j]:.2f} ms" for j in sorted(top)))
    o = np.argsort(st)
    gap = np.r_[np.inf, st[o][1:] - (st[o] + wall[o])[:-1]]
    run = np.cumsum(gap > 60e-6) - 1                     # runs of ticks stepped back to back
    n_late = np.bincount(run, weights=late[o] > P99_TARGET_MS)
    for r in np.argsort(n_late)[::-1][:lines]:
        if n_late[r] == 0:
            break
        sel = o[run == r]
        out.append(f"   late episode at {st[sel[0]]:.3f} s (ticks k={k[sel].min()}..{k[sel].max()}): {len(sel)} ticks "
                   f"back to back, {int(n_late[r])} later than {P99_TARGET_MS:g} ms (max {late[sel].max():.2f}), the "
                   f"first {late[sel[0]]:.2f} ms late; CPU {1e3 * cpu[sel].sum():.1f} ms, wall {1e3 * wall[sel].sum():.1f} ms")
    rl = replay_lateness_ms(tr)
    out.append(f"   replayed on a core of its own (CPU time only): p50 {np.median(rl):.3f} ms, p99 "
               f"{np.percentile(rl, 99):.3f} ms, max {rl.max():.2f} ms; {int((rl > P99_TARGET_MS).sum())} ticks later "
               f"than {P99_TARGET_MS:g} ms")
    return "\n".join(out)


def find_max(start: int, seconds: float, logs: str, takeoff: bool, limit: int = 255) -> int:
    """The largest fleet whose p99 lateness stays below the target: grow by half until it fails,
    then bisect."""
    lo, hi = 0, None
    n = max(1, start)
    while hi is None:
        if trial(n, seconds, logs, takeoff)["held"]:
            lo = n
            if n >= limit:
                return n
            n = min(limit, max(n + 1, int(n * 1.5)))
        else:
            hi = n
    while hi - lo > max(1, lo // 20):              # within 5 %
        mid = (lo + hi) // 2
        if trial(mid, seconds, logs, takeoff)["held"]:
            lo = mid
        else:
            hi = mid
    return lo


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.fleet", description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, default=30, help="fleet size of the trial (default 30)")
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each trial, s (default 20)")
    ap.add_argument("--logs", choices=("none", "tlog", "all"), default="tlog",
                    help="none; tlog and run.json (default); all: with truth.csv (a writer process per vehicle)")
    ap.add_argument("--ground", action="store_true", help="leave the vehicles on the ground (no take-off)")
    ap.add_argument("--find-max", action="store_true",
                    help=f"also search the largest fleet that holds real time (p99 < {P99_TARGET_MS:g} ms)")
    ap.add_argument("--repeat", type=int, default=1, help="trials of --vehicles (default 1)")
    ap.add_argument("--trace", metavar="DIR", type=Path,
                    help="record every tick's timing of each --vehicles trial (DIR/trial-K.npz, sitl.fleet.FleetTrace) "
                         "and print what it shows: the lumps of work, the late episodes")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    print(f"fleet benchmark: python -m sitl --count N --speedup 1, hybrid_quadrotor, physics 1000 Hz, autopilot "
          f"100 Hz, telemetry on, logs: {args.logs}, {'on the ground' if args.ground else 'hovering at 10 m'}; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} before")
    from bench.sitl import sleep_baseline
    b50, b99, bmax = sleep_baseline(5.0)
    print(f"0. the machine's own jitter now, a bare sleep-until-deadline loop (5 s): lateness p50 {b50:.3f} ms, "
          f"p99 {b99:.3f} ms, max {bmax:.3f} ms")
    print(f"1. {args.vehicles} vehicles for {args.seconds:g} s:")
    if args.trace is not None:
        args.trace.mkdir(parents=True, exist_ok=True)
    for j in range(max(1, args.repeat)):
        path = None if args.trace is None else (args.trace / f"trial-{j + 1}.npz").resolve()
        trial(args.vehicles, args.seconds, args.logs, not args.ground, trace=path)
        if path is not None:
            print(trace_summary(path), flush=True)
    if args.find_max:
        print(f"2. the largest fleet holding real time (p99 < {P99_TARGET_MS:g} ms, no slip), {args.seconds:g} s "
              "trials:")
        best = find_max(args.vehicles, args.seconds, args.logs, not args.ground)
        print(f"   largest fleet that held: {best} vehicles")
    b50, b99, bmax = sleep_baseline(5.0)
    print(f"3. the machine's own jitter after, the bare sleep loop (5 s): lateness p50 {b50:.3f} ms, p99 {b99:.3f} ms, "
          f"max {bmax:.3f} ms; load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
