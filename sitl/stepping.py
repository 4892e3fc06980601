"""The stepped clock: sim time advances only when a test asks; MAVLink is served between steps.

``python -m sitl --clock stepped`` (or ``SimLoop(..., clock="stepped")`` and :meth:`SimLoop.run_stepped`)
runs no tick on its own.  It waits on a *control connection* and on the participants' sockets:

* whatever arrives on the participants' sockets meanwhile (MAVLink) is read and handled at once,
  at the current sim time, and answered at once (COMMAND_ACKs, parameters, a mission upload's
  requests); nothing is read while ticks run;
* a control line ``advance S`` first reads whatever input is still waiting, then runs the ticks
  of ``S`` seconds of sim time as fast as possible (telemetry and truth-log rows as usual) and
  answers with the new sim time once they are done, their telemetry sent.

So a command sent before an ``advance`` is acted on at the first tick of that advance, and the
same commands between the same steps fly the same flight, bit for bit (the face's own timers run
on sim time, see :meth:`autopilot.mavlink.face.MavlinkFace.open`).

Control protocol
----------------
One ASCII line each way, ``\\n``-terminated, over TCP (``--control HOST:PORT``, loopback by
default, port 0: a free one, printed at start) or any connected stream socket (a socketpair in
process).  One connection at a time; when it closes, the emulator stops (logs closed, as at Ctrl-C),
so a test that dies leaves no emulator behind.

=================  =========================================================================
request            answer
=================  =========================================================================
``advance S``      ``ok T_US``: ``ceil(S / tick)`` ticks run (``S`` >= 0 s, at most 1e6), the new
                   sim time in whole microseconds
``time``           ``ok T_US``
``truth``          ``ok {json}``: the true state now (``t_s``, ``north_m`` ... the first
                   truth.csv columns, ``battery_V``, ``battery_soc``, ``crashed``, and the
                   controller's log fields such as ``mode`` and ``armed``)
``stop``           ``ok T_US``, then the emulator stops
anything else      ``error REASON``
=================  =========================================================================
"""
from __future__ import annotations

import json
import math
import select
import socket

__all__ = ["SteppedClock", "parse_control", "MAX_ADVANCE_S"]

#: the longest single advance (s of sim time)
MAX_ADVANCE_S = 1e6
#: rounds of reading waiting input before an advance (each reads every ready socket once)
DRAIN_ROUNDS = 1000


def parse_control(text: str) -> tuple[str, int]:
    """``HOST:PORT`` / ``tcp:HOST:PORT`` / ``PORT`` -> (host, port); ValueError if malformed.
    Port 0 asks for a free port."""
    s = str(text).strip()
    if s.lower().startswith("tcp:"):
        s = s[4:]
    host, sep, port = s.rpartition(":")
    host = host.strip("[]") if sep else ""
    host = "127.0.0.1" if host in ("", "localhost") else host
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"expected HOST:PORT, got {text!r}") from None
    if not 0 <= p < 65536:
        raise ValueError(f"port must be 0..65535, got {p}")
    return host, p


class SteppedClock:
    """Runs a :class:`sitl.loop.SimLoop` on a stepped clock (see the module notes).

    Parameters
    ----------
    loop : SimLoop
        Built with ``clock="stepped"``.
    control : socket.socket
        A listening stream socket (one connection is accepted at a time) or a connected one.
    """

    def __init__(self, loop, control: socket.socket):
        self.loop = loop
        self.control = control
        try:
            listening = bool(control.getsockopt(socket.SOL_SOCKET, socket.SO_ACCEPTCONN))
        except OSError:
            listening = False
        self.listener = control if listening else None
        self.conn = None if listening else control
        self._buf = b""
        self._end_us = None
        self._service = []

    # ------------------------------------------------------------------ run
    def run(self, duration_s: float | None = None):
        """Serve until stopped (``stop``, the control connection closed, :meth:`SimLoop.request_stop`,
        or ``duration_s`` of sim time); returns the loop's :class:`~sitl.loop.LoopStats`."""
        loop = self.loop
        loop.start()
        self._end_us = None if duration_s is None else loop.t_us + int(round(float(duration_s) * 1e6))
        # input only between steps: the ticks of an advance do not read it
        self._service, loop._hooks["service_io"] = loop._hooks["service_io"], []
        try:
            while not loop._stop:
                ctrl = self.conn if self.conn is not None else self.listener
                fds = list(loop._io_handles) + ([ctrl] if ctrl is not None else [])
                try:
                    ready, _, _ = select.select(fds, [], [], 0.5)
                except InterruptedError:
                    continue
                except (ValueError, OSError):          # a participant closed its socket
                    loop.request_stop("a socket was closed")
                    break
                io = [fd for fd in ready if fd is not ctrl]
                if io:
                    self._serve(io)
                if ctrl is not None and ctrl in ready:
                    if ctrl is self.listener:
                        self._accept()
                    else:
                        self._read_control()
        finally:
            loop._hooks["service_io"] = self._service
            for s in (self.conn, self.listener):
                if s is not None:
                    try:
                        s.close()
                    except OSError:
                        pass
            loop.finish()
        return loop.stats()

    def _serve(self, fds):
        t_us = self.loop.t_us
        served = set()
        for fd in fds:
            fn = self.loop._io.get(fd)
            if fn is not None and fn not in served:
                served.add(fn)
                fn(t_us)

    def _drain(self):
        """Read every input waiting now (before the ticks of an advance)."""
        t_us = self.loop.t_us
        for fn in self._service:
            fn(t_us)
        fds = self.loop._io_handles
        for _ in range(DRAIN_ROUNDS):
            if not fds:
                return
            try:
                ready, _, _ = select.select(fds, [], [], 0)
            except (ValueError, OSError):
                return
            if not ready:
                return
            self._serve(ready)

    def _accept(self):
        try:
            conn, _ = self.listener.accept()
        except OSError:
            return
        if self.conn is not None:
            try:
                conn.sendall(b"error another control connection is open\n")
            finally:
                conn.close()
            return
        if conn.family in (socket.AF_INET, socket.AF_INET6):
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)     # one short line each way
        self.conn = conn

    def _read_control(self):
        try:
            data = self.conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self.loop.request_stop("control connection closed")
            return
        self._buf += data
        if len(self._buf) > 1 << 20:
            self.loop.request_stop("control connection sent a line over 1 MiB")
            return
        while b"\n" in self._buf and not self.loop._stop:
            line, self._buf = self._buf.split(b"\n", 1)
            reply = self.handle(line.decode("ascii", "replace").strip())
            try:
                self.conn.sendall(reply.encode("ascii", "replace") + b"\n")
            except OSError:
                self.loop.request_stop("control connection closed")
                return

    # ------------------------------------------------------------------ requests
    def handle(self, line: str) -> str:
        """The answer to one control line (see the module notes)."""
        words = line.split()
        if not words:
            return "error empty request"
        cmd, args = words[0].lower(), words[1:]
        loop = self.loop
        if cmd == "advance":
            if len(args) != 1:
                return "error usage: advance SECONDS"
            try:
                s = float(args[0])
            except ValueError:
                return f"error not a number of seconds: {args[0]!r}"
            if not (math.isfinite(s) and 0.0 <= s <= MAX_ADVANCE_S):
                return f"error seconds must be in [0, {MAX_ADVANCE_S:g}], got {args[0]}"
            self.advance(s)
            return f"ok {loop.t_us}"
        if args:
            return f"error {cmd} takes no argument"
        if cmd == "time":
            return f"ok {loop.t_us}"
        if cmd == "truth":
            return "ok " + json.dumps(self.truth(), allow_nan=False, default=str)
        if cmd == "stop":
            loop.request_stop("stop requested by the control connection")
            return f"ok {loop.t_us}"
        return f"error unknown request {cmd!r} (advance S, time, truth, stop)"

    def advance(self, seconds: float):
        """Read waiting input, then run the ticks of ``seconds`` of sim time."""
        loop = self.loop
        self._drain()
        n = max(0, math.ceil(seconds * 1e6 / loop.tick_us - 1e-9))
        for _ in range(n):
            if loop._stop:
                break
            if self._end_us is not None and loop.t_us >= self._end_us:
                loop.request_stop("duration reached")
                break
            loop.step()
            loop._update_load()

    def truth(self) -> dict:
        """The true state at the current sim time, with the controller's log fields."""
        loop = self.loop
        tr = loop._next_truth
        if tr is None:
            tr = loop.vehicle.truth(loop.t_s, loop.x, loop.u, loop.crashed)

        def fin(v):
            v = float(v)
            return v if math.isfinite(v) else None
        out = {"t_s": loop.t_us / 1e6}
        for name, v in zip(("north_m", "east_m", "down_m"), tr.position_ned_m.tolist()):
            out[name] = fin(v)
        for name, v in zip(("vn_mps", "ve_mps", "vd_mps"), tr.velocity_ned_mps.tolist()):
            out[name] = fin(v)
        for name, v in zip(("qw", "qx", "qy", "qz"), tr.quaternion.tolist()):
            out[name] = fin(v)
        for name, v in zip(("p_radps", "q_radps", "r_radps"), tr.rates_radps.tolist()):
            out[name] = fin(v)
        out.update(airspeed_mps=fin(tr.airspeed_mps), battery_V=fin(tr.battery_V), battery_soc=fin(tr.battery_soc),
                   crashed=bool(loop.crashed))
        fields = loop._log_fields() if callable(loop._log_fields) else {}
        for k, v in (fields or {}).items():
            out.setdefault(str(k), v if isinstance(v, (int, float, str, bool)) or v is None else str(v))
        return out
