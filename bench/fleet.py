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
slips (more than 0.5 s behind), the emulator's CPU use, and whether real time held: p99 < 2 ms and
no slip.  Before and after, the machine's own jitter: the lateness of a bare sleep-until-deadline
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
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=seconds + 600)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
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
    out = {"vehicles": n, "ticks": ticks, "wall_s": fleet_wall, "p50_ms": p50, "p99_ms": p99, "max_ms": mx,
           "slips": slips, "start_s": start_s, "process_wall_s": wall, "run_cpu_fraction": run_cpu,
           "cpu_fraction": cpu / wall if wall > 0 else float("nan"),
           "flying": sum(gcs.flying), "heard": sum(1 for p in gcs.packets if p > 0),
           "held": p99 < P99_TARGET_MS and slips == 0, "load_before": load}
    if not quiet:
        print(f"   {n:3d} vehicles: tick lateness p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {mx:.3f} ms; slips {slips}; "
              f"{ticks} ticks in {fleet_wall:.1f} s; CPU while running {100 * run_cpu:.0f} % of a core "
              f"({100 * run_cpu / n:.1f} % a vehicle{', behind: it got no more' if p50 > 1.0 else ''}; start-up "
              f"{start_s:.1f} s); {out['heard']} heard, {out['flying']} commanded "
              f"to fly; load average {load:.1f} before -> real time {'held' if out['held'] else 'NOT held'}", flush=True)
    return out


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
    for _ in range(max(1, args.repeat)):
        trial(args.vehicles, args.seconds, args.logs, not args.ground)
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
