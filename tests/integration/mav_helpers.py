"""Helpers of the MAVLink integration tests: a pymavlink client, an in-process SITL rig, a subprocess SITL.

Everything talks UDP on 127.0.0.1 only.
"""
from __future__ import annotations

import collections
import math
import os
import signal
import subprocess
import sys
import threading
import time
from functools import lru_cache
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from sitl_testing import free_tcp_port, free_udp_port  # noqa: E402,F401  (the test kit's: one copy)

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink

ROOT = Path(__file__).resolve().parents[2]
GCS = ROOT / "gcs_scripts"
PY = sys.executable


@lru_cache(maxsize=None)
def vehicle(name: str = "hybrid_quadrotor"):
    from sitl.physics.vehicle import load_vehicle
    return load_vehicle(name)


class Beats:
    """5 Hz GCS HEARTBEATs from a pymavlink connection on a thread of their own, until stopped: a
    ground station that stays connected while the test waits on something else (a script)."""

    def __init__(self, conn):
        self.conn, self.on = conn, True
        self.t = threading.Thread(target=self._run, daemon=True)
        self.t.start()

    def _run(self):
        while self.on:
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            time.sleep(0.2)

    def stop(self):
        self.on = False
        self.t.join(2.0)


class Client:
    """A pymavlink ``udpin`` ground station bound to 127.0.0.1:port (the SITL's --out)."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190, connect: str | None = None):
        self.port = port
        self.m = mavutil.mavlink_connection(connect or f"udpin:127.0.0.1:{port}", source_system=sysid,
                                            source_component=compid)
        self.sysid, self.compid = sysid, compid
        self.seen: list = []
        self.backlog = collections.deque()
        self._chunks: dict = {}

    def statustext(self, msg):
        """The full text of a STATUSTEXT, reassembling MAVLink 2 chunks (None until the last chunk)."""
        if not msg.id:
            return msg.text
        parts = self._chunks.setdefault(msg.id, {})
        parts[msg.chunk_seq] = msg.text
        if len(msg.text) < 50:
            del self._chunks[msg.id]
            return "".join(parts[k] for k in sorted(parts))
        return None

    def close(self):
        try:
            self.m.close()
        except Exception:
            pass

    @property
    def vehicle_addr(self):
        """Where the SITL's packets come from (a udpin connection keeps its peers in ``clients``)."""
        if getattr(self.m, "last_address", None):
            return self.m.last_address
        clients = getattr(self.m, "clients", None)
        return next(iter(clients)) if clients else None

    def recv(self, timeout: float = 0.5):
        """The next message (first those read meanwhile by a command's wait for its ACK)."""
        if self.backlog:
            return self.backlog.popleft()
        return self._recv_raw(timeout)

    def _recv_raw(self, timeout):
        msg = self.m.recv_match(blocking=True, timeout=timeout)
        if msg is not None and msg.get_type() != "BAD_DATA":
            self.seen.append(msg)
            return msg
        return None

    def wait(self, mtype, timeout: float = 5.0, cond=None):
        """The next message of a type (or types) satisfying ``cond``, or None after ``timeout`` s."""
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.recv(min(0.2, max(0.01, end - time.monotonic())))
            if msg is not None and msg.get_type() in types and (cond is None or cond(msg)):
                return msg
        return None

    def wait_text(self, needle: str, timeout: float = 3.0):
        """The next (reassembled) STATUSTEXT containing ``needle``, or None."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.recv(0.05)
            if msg is not None and msg.get_type() == "STATUSTEXT":
                text = self.statustext(msg)
                if text is not None and needle in text:
                    return text
        return None

    def texts(self, msgs) -> list:
        """The (reassembled) STATUSTEXT texts among some messages."""
        out = []
        for m in msgs:
            if m.get_type() == "STATUSTEXT":
                t = self.statustext(m)
                if t is not None:
                    out.append(t)
        return out

    def wait_heartbeat(self, timeout: float = 30.0):
        hb = self.wait("HEARTBEAT", timeout, lambda m: m.type != mavlink.MAV_TYPE_GCS)
        assert hb is not None, "no HEARTBEAT from the SITL"
        self.m.target_system, self.m.target_component = hb.get_srcSystem(), hb.get_srcComponent()
        return hb

    def param_list(self, count: int, timeout: float = 5.0) -> dict:
        """PARAM_REQUEST_LIST, then the PARAM_VALUEs by name until ``count`` came or ``timeout`` (s)."""
        self.m.mav.param_request_list_send(1, 1)
        got = {}
        end = time.monotonic() + timeout
        while len(got) < count and time.monotonic() < end:
            m = self.wait("PARAM_VALUE", 1.0)
            if m is not None:
                got[m.param_id] = m
        return got

    def collect(self, seconds: float) -> list:
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = self.recv(0.05)
            if msg is not None:
                out.append(msg)
        return out

    def drain(self):
        self.backlog.clear()
        while self.m.recv_match(blocking=False) is not None:
            pass

    def _await_ack(self, command: int, timeout: float, linger: float):
        texts = []
        ack = None
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self._recv_raw(0.05)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                text = self.statustext(msg)
                if text is not None:
                    texts.append(text)
            if msg.get_type() == "COMMAND_ACK" and msg.command == command and ack is None:
                ack = msg
                end = min(end, time.monotonic() + linger)
            else:
                self.backlog.append(msg)
        return ack, texts

    def command_long(self, command: int, *params, target=(1, 1), timeout: float = 3.0, linger: float = 0.15):
        """Send COMMAND_LONG; return (COMMAND_ACK or None, STATUSTEXT texts seen meanwhile)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(target[0], target[1], command, 0, *p)
        return self._await_ack(command, timeout, linger)

    def command_int(self, command: int, frame: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0,
                    target=(1, 1), timeout: float = 3.0, linger: float = 0.15):
        self.m.mav.command_int_send(target[0], target[1], frame, command, 0, 0, p1, p2, p3, p4, int(x), int(y), z)
        return self._await_ack(command, timeout, linger)

    def set_mode(self, number: int, timeout: float = 3.0):
        return self.command_long(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number,
                                 timeout=timeout)

    def send_raw(self, data: bytes):
        """Send raw bytes to the SITL socket that talks to us."""
        self.m.port.sendto(data, self.vehicle_addr)


def encoder(sysid: int = 255, compid: int = 190):
    """A pymavlink MAVLink object for crafting packets."""
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


class SimRig:
    """An in-process SITL: SimLoop + EmbeddedAutopilot(FakeAutopilot) in a thread, a Client on its --out port."""

    def __init__(self, vehicle_name: str = "hybrid_quadrotor", speedup: float = 2.0, rates=None, log_dir=None,
                 listens=(), sysid: int = 1, fake_kwargs=None, autopilot=None, truth_csv=None, home=None,
                 persona: str = "ardupilot", x0=None, options=()):
        from autopilot.embedded import EmbeddedAutopilot
        from sitl.loop import SimLoop, SitlConfig
        from tests.integration.fake_autopilot import FakeAutopilot
        self.port = free_udp_port()
        self.vehicle = vehicle(vehicle_name)
        self.autopilot = autopilot if autopilot is not None else FakeAutopilot(self.vehicle, **(fake_kwargs or {}))
        kw = {} if home is None else {"home": tuple(home)}
        self.config = SitlConfig(vehicle=vehicle_name, sysid=sysid, outs=(("127.0.0.1", self.port),),
                                 listens=tuple(listens), log_dir=log_dir,
                                 stream_rates_hz=tuple((rates or {}).items()),
                                 options=(("persona", persona),) + tuple(options), **kw)
        self.ctrl = EmbeddedAutopilot(self.vehicle, self.config, autopilot=self.autopilot)
        self.face = self.ctrl.face
        self.loop = SimLoop(self.vehicle, self.ctrl, speedup=speedup, config=self.config, truth_csv=truth_csv, x0=x0)
        self.client = Client(self.port)
        self.error = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self.hb = self.client.wait_heartbeat(20.0)

    def _run(self):
        try:
            self.stats = self.loop.run()
        except BaseException as exc:  # pragma: no cover - reported by close()
            self.error = exc

    def close(self):
        self.loop.request_stop("test done")
        self.thread.join(10.0)
        self.client.close()
        assert not self.thread.is_alive(), "the loop did not stop"
        if self.error is not None:
            raise self.error

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def sitl_command(*args, port: int | None = None, controller: str | None = "tests.integration.fake_autopilot:FakeEmbedded"):
    """The README command line (plus test options)."""
    cmd = [PY, "-m", "sitl"]
    if controller:
        cmd += ["--controller", controller]
    if port is not None:
        cmd += ["--out", f"udp:127.0.0.1:{port}"]
    return cmd + [str(a) for a in args]


def start_sitl(*args, port: int | None = None, controller="tests.integration.fake_autopilot:FakeEmbedded", **kw):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen(sitl_command(*args, port=port, controller=controller), cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def wait_started(proc: subprocess.Popen, timeout: float = 600.0) -> str:
    """Wait for the SITL's start banner on stdout (it is printed once the controller is built and the
    sockets are open); fail with its stderr if it exits first."""
    import select
    end = time.monotonic() + timeout
    lines = []
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise AssertionError(f"python -m sitl exited with {proc.returncode}:\n{''.join(lines)}\n"
                                 f"{proc.stderr.read()}")
        ready, _, _ = select.select([proc.stdout], [], [], 0.5)
        if ready:
            line = proc.stdout.readline()
            lines.append(line)
            if line.startswith("hybrid-sitl:"):
                return line
    proc.kill()
    raise AssertionError(f"python -m sitl did not start within {timeout} s:\n{''.join(lines)}")


def stop_sitl(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 15.0):
    """Send a signal and return (returncode, stdout, stderr)."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"SITL did not stop on {sig!r}:\n{out}\n{err}")
    return proc.returncode, out, err


def rate_of(times) -> float:
    """Messages per second from arrival times (count-1 over the span)."""
    if len(times) < 2:
        return 0.0
    return (len(times) - 1) / (times[-1] - times[0])


def close(a, b, tol):
    return math.isclose(a, b, abs_tol=tol)


# ---------------------------------------------------------------------- crafted packets (fuzz tests, bench.flood)
_INT_RANGE = {"int8_t": (-2 ** 7, 2 ** 7 - 1), "uint8_t": (0, 2 ** 8 - 1), "int16_t": (-2 ** 15, 2 ** 15 - 1),
              "uint16_t": (0, 2 ** 16 - 1), "int32_t": (-2 ** 31, 2 ** 31 - 1), "uint32_t": (0, 2 ** 32 - 1),
              "int64_t": (-2 ** 63, 2 ** 63 - 1), "uint64_t": (0, 2 ** 64 - 1)}
_ODD_FLOATS = (0.0, -0.0, 1.0, -1.0, float("nan"), float("inf"), float("-inf"), 3.4e38, -3.4e38, 1e-45)


def random_message(cls, rnd, target=None):
    """A message of pymavlink class ``cls`` with random values in every field's range (strings of
    printable characters, floats now and then NaN, infinite or huge); ``target`` (sysid, compid), if
    given, goes into its ``target_system`` / ``target_component`` fields."""
    args = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if ftype == "char":
            args.append(bytes(rnd.randrange(32, 127) for _ in range(rnd.randrange(max(n, 1) + 1))))
            continue
        if ftype in ("float", "double"):
            def one():
                return rnd.choice(_ODD_FLOATS) if rnd.random() < 0.2 else rnd.uniform(-1e4, 1e4)
        else:
            lo, hi = _INT_RANGE[ftype[:-len("_mavlink_version")] if ftype.endswith("_mavlink_version") else ftype]

            def one(lo=lo, hi=hi):
                return rnd.choice((lo, hi, 0, 1)) if rnd.random() < 0.2 else rnd.randint(lo, hi)
        value = [one() for _ in range(n)] if n else one()
        if target is not None and name == "target_system":
            value = target[0]
        elif target is not None and name == "target_component":
            value = target[1]
        args.append(value)
    return cls(*args)


def every_message_packets(rnd, copies: int = 1, target=None, sysid: int = 255, compid: int = 190,
                          skip=()) -> list[bytes]:
    """``copies`` packets of every message type of the dialect with random fields (see
    :func:`random_message`), MAVLink 2 with now and then a MAVLink 1 one (for ids below 256); message
    names in ``skip`` are left out."""
    mav = encoder(sysid, compid)
    out = []
    for _ in range(copies):
        for mid, cls in sorted(mavlink.mavlink_map.items()):
            if cls.msgname in skip:
                continue
            try:
                msg = random_message(cls, rnd, target)
                out.append(bytes(msg.pack(mav, force_mavlink1=mid < 256 and rnd.random() < 0.2)))
            except Exception:         # a value pymavlink will not pack (rare): this type is covered by its other copies
                continue
            mav.seq = (mav.seq + 1) % 256
    return out


def mutate(rnd, packet: bytes) -> bytes:
    """A packet damaged as a link or an attacker might: bits flipped, cut short, grown, the length or
    incompatibility byte changed, a bogus signature flag, two packets run together, a header alone."""
    b = bytearray(packet)
    kind = rnd.randrange(8)
    if kind == 0:
        for _ in range(rnd.randrange(1, 4)):
            i = rnd.randrange(len(b))
            b[i] ^= 1 << rnd.randrange(8)
    elif kind == 1:
        b = b[:rnd.randrange(len(b))]
    elif kind == 2:
        b += bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 40)))
    elif kind == 3 and len(b) > 1:
        b[1] = rnd.randrange(256)                         # payload length
    elif kind == 4 and len(b) > 2 and b[0] == 0xFD:
        b[2] = rnd.randrange(1, 256)                      # incompat flags (bit 0: signed, with no signature)
    elif kind == 5:
        b = b + b[:rnd.randrange(1, len(b) + 1)]          # a packet and part of another
    elif kind == 6:
        b = b[:10 if b[0] == 0xFD else 6]                 # a header alone
    else:
        i = rnd.randrange(len(b))
        b[i] = rnd.randrange(256)
    return bytes(b)


def stream_for(c, sim_s, send, rate_hz=10.0, timeout_s=60.0, keep=("LOCAL_POSITION_NED",)):
    """Call ``send(local)`` at ``rate_hz`` (wall), ``local`` the last LOCAL_POSITION_NED seen (None
    before the first), with a GCS heartbeat each time, until ``sim_s`` of sim time have passed (by
    LOCAL_POSITION_NED); the messages of the types in ``keep`` seen meanwhile."""
    seen, t0, last, local = [], None, 0.0, None
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        now = time.monotonic()
        if now - last >= 1.0 / rate_hz:
            last = now
            send(local)
            c.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = c.recv(0.02)
        if m is None:
            continue
        if m.get_type() in keep:
            seen.append(m)
        if m.get_type() == "LOCAL_POSITION_NED":
            local = m
            t0 = m.time_boot_ms if t0 is None else t0
            if m.time_boot_ms - t0 >= sim_s * 1000:
                return seen
    raise AssertionError(f"{sim_s} s of sim time did not pass in {timeout_s} s")
