"""Flood benchmark: what a datagram flood does to a running emulator's telemetry and pacing.

Run ``python -m bench.flood`` (``--seconds 10 --rate 50000`` by default; ``--scenarios`` picks
some).  For every scenario it starts ``python -m sitl`` at speed-up 1 (the real autopilot, the
tail-sitter by default) with a ``--out`` endpoint and a ``--listen`` endpoint, and two ground
stations on the side, in this process: one on the ``--out`` port (``udpin``) and one talking to the
``--listen`` port (``udpout``), both sending a HEARTBEAT a second.  The first arms the vehicle and
takes off.  Then one or more sender processes (``--senders``; separate processes, so that the
emulator's core is the one measured) flood the ``--listen`` port (``--target out``: the ``--out``
socket) for ``--seconds`` at ``--rate`` datagrams per second, from ``--sources`` source ports:

``baseline``
    no flood: the figures of a quiet link.
``random``
    random bytes, 1-300 per datagram.
``valid``
    valid MAVLink packets of every message type of the dialect, random fields, addressed to
    another system (parsed and checked, then ignored).
``requests``
    single valid requests addressed to the vehicle, each of which asks for an answer:
    PARAM_REQUEST_LIST, PARAM_REQUEST_READ, MISSION_REQUEST_LIST, MISSION_REQUEST_INT,
    COMMAND_LONG REQUEST_MESSAGE (AUTOPILOT_VERSION).
``storm``
    datagrams of 140 PARAM_REQUEST_LISTs each (MAVLink 1, 10 bytes a request: 1400 bytes).
``bigstorm``
    the one-datagram storm: 6,500 PARAM_REQUEST_LISTs in a 65,000-byte datagram, at
    ``--big-rate`` datagrams per second (default 200; 13 MB/s).

Figures per scenario, during the flood: the largest gap between two ATTITUDE messages (10 Hz: 0.1
s on a quiet link) and the ATTITUDE rate seen by each ground station, the PARAM_VALUE and
AUTOPILOT_VERSION messages they got, the loop's slips and tick lateness (the whole run's, from
``run.json``: p50 and p99 include the quiet seconds before and after), the emulator's CPU use,
what the senders sent and the face's input counters (``run.json``'s ``mavlink``, when the emulator
writes them).
"""
from __future__ import annotations

import argparse
import json
import os
import random
import select
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SCENARIOS = ("baseline", "random", "valid", "requests", "storm", "bigstorm")

#: PARAM_REQUEST_LIST for system 1 component 1 as MAVLink 1 (10 bytes: the smallest request there is)
_STORM_REQUESTS_SMALL = 140
_STORM_REQUESTS_BIG = 6500


# ---------------------------------------------------------------------- the flood (a sender process)
def _pool(kind: str, seed: int, n: int = 4096) -> list[bytes]:
    """The datagrams a sender cycles through."""
    sys.path.insert(0, str(ROOT))
    from tests.integration.mav_helpers import encoder, every_message_packets, mavlink
    rnd = random.Random(seed)
    if kind == "random":
        return [bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 301))) for _ in range(n)]
    if kind == "valid":
        pool = every_message_packets(rnd, copies=max(1, n // len(mavlink.mavlink_map)), target=(77, 1))
        rnd.shuffle(pool)
        return pool
    mav = encoder(255, 190)
    if kind == "requests":
        pool = []
        for i in range(n):
            k = i % 5
            if k == 0:
                msg = mav.param_request_list_encode(1, 1)
            elif k == 1:
                msg = mav.param_request_read_encode(1, 1, b"", rnd.randrange(30))
            elif k == 2:
                msg = mav.mission_request_list_encode(1, 1, 0)
            elif k == 3:
                msg = mav.mission_request_int_encode(1, 1, 0, 0)
            else:
                msg = mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                              mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
            pool.append(bytes(msg.pack(mav)))
            mav.seq = (mav.seq + 1) % 256
        return pool
    one = bytes(mav.param_request_list_encode(1, 1).pack(mav, force_mavlink1=True))
    assert len(one) == 10
    if kind == "storm":
        return [one * _STORM_REQUESTS_SMALL]
    if kind == "bigstorm":
        return [one * _STORM_REQUESTS_BIG]
    raise ValueError(f"unknown flood kind {kind!r}")


def sender(kind: str, host: str, port: int, rate: float, seconds: float, sources: int, seed: int) -> dict:
    """Send ``kind`` datagrams to (host, port) at ``rate`` per second for ``seconds``, from ``sources``
    source ports in turn; returns what was sent."""
    pool = _pool(kind, seed)
    socks = []
    for _ in range(max(1, sources)):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    addr = (host, port)
    sent = errors = nbytes = 0
    i = 0
    npool, nsock = len(pool), len(socks)
    print("start", flush=True)                 # the pool is made: the flood starts now
    t0 = time.perf_counter()
    end = t0 + seconds
    while True:
        now = time.perf_counter()
        if now >= end:
            break
        due = int((now - t0) * rate) - sent - errors
        if due <= 0:
            time.sleep(0.0005)
            continue
        for _ in range(min(due, 2000)):
            data = pool[i % npool]
            try:
                socks[i % nsock].sendto(data, addr)
                sent += 1
                nbytes += len(data)
            except OSError:                # the sender's own buffer full: counted, not retried
                errors += 1
            i += 1
    wall = time.perf_counter() - t0
    for s in socks:
        s.close()
    return dict(kind=kind, sent=sent, errors=errors, bytes=nbytes, seconds=wall, rate=sent / wall)


# ---------------------------------------------------------------------- the ground stations (this process)
class _Station:
    """A ground station's socket: records when each message type arrives; sends a HEARTBEAT a second."""

    def __init__(self, name: str, bind=None, peer=None, sysid: int = 255):
        from pymavlink.dialects.v20 import ardupilotmega as mavlink
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(bind or ("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.peer = peer
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.mavlink = mavlink
        self.times: dict[str, list[float]] = {}
        self.texts: list[str] = []
        self.last_hb = 0.0

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def send(self, msg):
        if self.peer is not None:
            try:
                self.sock.sendto(bytes(msg.pack(self.mav)), self.peer)
            except OSError:
                pass
            self.mav.seq = (self.mav.seq + 1) % 256

    def heartbeat(self, now):
        if now - self.last_hb >= 1.0:
            self.last_hb = now
            m = self.mavlink
            self.send(self.mav.heartbeat_encode(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def read(self, now):
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if self.peer is None:
                self.peer = addr                # the --out station answers where the telemetry comes from
            p = self.parser
            p.buf, p.buf_index = bytearray(), 0
            try:
                msgs = p.parse_buffer(data) or ()
            except Exception:
                continue
            for m in msgs:
                t = m.get_type()
                if t == "BAD_DATA":
                    continue
                self.times.setdefault(t, []).append(now)
                if t == "STATUSTEXT":
                    self.texts.append(m.text)

    def count(self, mtype, t0, t1) -> int:
        return sum(1 for t in self.times.get(mtype, ()) if t0 <= t <= t1)

    def largest_gap(self, mtype, t0, t1) -> float:
        """The longest time without ``mtype`` in [t0, t1] (its edges count as arrivals)."""
        ts = [t0] + [t for t in self.times.get(mtype, ()) if t0 <= t <= t1] + [t1]
        return max(b - a for a, b in zip(ts, ts[1:]))

    def close(self):
        self.sock.close()


class _Stations(threading.Thread):
    """Serves the two stations' sockets until stopped (a thread of this process, not of the emulator)."""

    def __init__(self, stations):
        super().__init__(daemon=True)
        self.stations = stations
        self._halt = False

    def run(self):
        socks = {s.sock: s for s in self.stations}
        while not self._halt:
            ready, _, _ = select.select(list(socks), [], [], 0.05)
            now = time.monotonic()
            for sk in ready:
                socks[sk].read(now)
            for s in self.stations:
                s.heartbeat(now)

    def stop(self):
        self._halt = True
        self.join(2.0)


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (Linux /proc; NaN elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def scenario(kind: str, args, log_dir: Path) -> dict:
    """Run one scenario; returns its figures."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink
    out = _Station("out")
    listen_port = _free_port()
    lis = _Station("listen", peer=("127.0.0.1", listen_port), sysid=254)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "sitl", "--vehicle", args.vehicle, "--speedup", "1", "--out",
           f"udp:127.0.0.1:{out.port}", "--listen", f"udp:127.0.0.1:{listen_port}", "--log-dir", str(log_dir),
           "--no-truth-log", "--quiet"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    stations = _Stations([out, lis])
    stations.start()
    senders = []
    try:
        end = time.monotonic() + 900
        while "HEARTBEAT" not in out.times or "HEARTBEAT" not in lis.times:
            if proc.poll() is not None:
                raise RuntimeError("python -m sitl exited: " + proc.stderr.read()[-800:])
            if time.monotonic() > end:
                raise RuntimeError("no HEARTBEAT from python -m sitl")
            time.sleep(0.1)
        # a flying vehicle: arm and take off (the controller's whole tick is being paid for)
        out.send(out.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        time.sleep(0.3)
        out.send(out.mav.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 10.0))
        time.sleep(args.settle)
        target = ("127.0.0.1", listen_port) if args.target == "listen" else out.peer
        if kind != "baseline":
            rate = args.big_rate if kind == "bigstorm" else args.rate
            for k in range(args.senders):
                senders.append(subprocess.Popen(
                    [sys.executable, "-m", "bench.flood", "--sender", kind, "--port", str(target[1]),
                     "--rate", str(rate / args.senders), "--seconds", str(args.seconds),
                     "--sources", str(max(1, args.sources // args.senders)), "--seed", str(17 + k)],
                    cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True))
            for s in senders:
                assert s.stdout.readline().strip() == "start", "a sender did not start"
            cpu0, t0 = _cpu_s(proc.pid), time.monotonic()
            sent = [json.loads(s.communicate(timeout=args.seconds + 120)[0]) for s in senders]
            t1 = time.monotonic()
        else:
            cpu0, t0 = _cpu_s(proc.pid), time.monotonic()
            time.sleep(args.seconds)
            t1, sent = time.monotonic(), []
        cpu1 = _cpu_s(proc.pid)
        time.sleep(1.0)
    finally:
        for s in senders:
            if s.poll() is None:
                s.kill()
        if proc.poll() is None:
            proc.send_signal(2)
        try:
            err = proc.communicate(timeout=30)[1]
        except subprocess.TimeoutExpired:
            proc.kill()
            err = proc.communicate()[1]
        stations.stop()
        out.close()
        lis.close()
    info = json.loads((log_dir / "run.json").read_text()) if (log_dir / "run.json").exists() else {}
    st = info.get("stats", {})
    return dict(
        kind=kind, seconds=t1 - t0, cpu=(cpu1 - cpu0) / (t1 - t0),
        sent=sum(s["sent"] for s in sent), sent_rate=sum(s["rate"] for s in sent),
        sent_mb=sum(s["bytes"] for s in sent) / 1e6,
        gap_out=out.largest_gap("ATTITUDE", t0, t1), gap_listen=lis.largest_gap("ATTITUDE", t0, t1),
        att_out=out.count("ATTITUDE", t0, t1) / (t1 - t0), att_listen=lis.count("ATTITUDE", t0, t1) / (t1 - t0),
        pv_out=out.count("PARAM_VALUE", t0, t1 + 1.0), pv_listen=lis.count("PARAM_VALUE", t0, t1 + 1.0),
        av_out=out.count("AUTOPILOT_VERSION", t0, t1 + 1.0), av_listen=lis.count("AUTOPILOT_VERSION", t0, t1 + 1.0),
        slips=st.get("slips"), late_p50=st.get("lateness_p50_ms"), late_p99=st.get("lateness_p99_ms"),
        late_max=st.get("lateness_max_ms"), mavlink=info.get("mavlink"),
        texts=sorted(set(t for t in out.texts if "shed" in t or "failsafe" in t.lower()))[:4],
        stderr=err.strip().splitlines()[-3:])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help=f"comma-separated, of {', '.join(SCENARIOS)}")
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each flood (default 10)")
    ap.add_argument("--rate", type=float, default=50_000.0, help="datagrams per second (default 50000)")
    ap.add_argument("--big-rate", type=float, default=200.0,
                    help="65,000-byte storm datagrams per second of the bigstorm scenario (default 200)")
    ap.add_argument("--sources", type=int, default=32, help="source ports of the flood (default 32)")
    ap.add_argument("--senders", type=int, default=1, help="sender processes (default 1)")
    ap.add_argument("--target", choices=("listen", "out"), default="listen",
                    help="flood the --listen port (default) or the --out socket")
    ap.add_argument("--vehicle", default="hybrid_quadrotor")
    ap.add_argument("--settle", type=float, default=2.0, help="seconds between take-off and flood (default 2)")
    ap.add_argument("--json", type=Path, help="also write the figures there")
    # the sender process
    ap.add_argument("--sender", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=17, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.sender:
        print(json.dumps(sender(args.sender, "127.0.0.1", args.port, args.rate, args.seconds, args.sources,
                                args.seed)))
        return 0
    kinds = [k.strip() for k in args.scenarios.split(",") if k.strip()]
    bad = [k for k in kinds if k not in SCENARIOS]
    if bad:
        ap.error(f"unknown scenario {bad[0]!r} (known: {', '.join(SCENARIOS)})")
    print(f"flood benchmark: {args.vehicle} at speed-up 1, {args.seconds:g} s floods of {args.rate:,.0f} datagrams/s "
          f"({args.big_rate:g}/s for bigstorm) from {args.sources} source ports to the {args.target} endpoint, "
          f"{args.senders} sender process(es), {os.cpu_count()} CPUs")
    results = []
    for kind in kinds:
        with tempfile.TemporaryDirectory() as d:
            r = scenario(kind, args, Path(d))
        results.append(r)
        mv = r["mavlink"] or {}
        counters = (", ".join(f"{k} {v}" for k, v in mv.items() if isinstance(v, int) and v) or "-") if mv else \
            "not in run.json"
        print(f"\n{kind}: sent {r['sent']:,} datagrams ({r['sent_rate']:,.0f}/s, {r['sent_mb']:.1f} MB) in "
              f"{r['seconds']:.1f} s; emulator CPU {100 * r['cpu']:.0f} % of a core")
        print(f"  ATTITUDE largest gap: out {r['gap_out']:.3f} s, listen {r['gap_listen']:.3f} s; rate out "
              f"{r['att_out']:.1f}/s, listen {r['att_listen']:.1f}/s (10/s asked)")
        print(f"  answers received: PARAM_VALUE out {r['pv_out']:,}, listen {r['pv_listen']:,}; AUTOPILOT_VERSION "
              f"out {r['av_out']:,}, listen {r['av_listen']:,}")
        if r["slips"] is None:
            print(f"  loop: no run.json (the emulator did not stop cleanly within 30 s: {' '.join(r['stderr'])})")
        else:
            print(f"  loop: slips {r['slips']}, tick lateness p50 {r['late_p50']:.3f} ms, p99 {r['late_p99']:.3f} ms, "
                  f"max {r['late_max']:.1f} ms (whole run)")
        print(f"  face counters: {counters}")
        if r["texts"]:
            print(f"  STATUSTEXT: {' | '.join(r['texts'])}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
