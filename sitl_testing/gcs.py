"""A pymavlink ground station for tests: connect, command, and wait on *sim* time with telling failures."""
from __future__ import annotations

import math
import os
import socket
import threading
import time
from contextlib import contextmanager

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink

__all__ = ["Gcs", "SimTimeout", "wait_until", "mavlink", "mavutil"]

NAN = float("nan")
#: the messages whose ``time_boot_ms`` tells the vehicle's sim time
_TIMED = ("SYSTEM_TIME", "ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "VFR_HUD")
_MISSION_REPLIES = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
_LANDED = {mavlink.MAV_LANDED_STATE_UNDEFINED: "UNDEFINED", mavlink.MAV_LANDED_STATE_ON_GROUND: "ON_GROUND",
           mavlink.MAV_LANDED_STATE_IN_AIR: "IN_AIR", mavlink.MAV_LANDED_STATE_TAKEOFF: "TAKEOFF",
           mavlink.MAV_LANDED_STATE_LANDING: "LANDING"}


class SimTimeout(AssertionError):
    """What a test waited for did not happen within its sim-time limit; the message says what was
    expected and what the last telemetry said."""


class Gcs:
    """A ground station on a pymavlink connection (``gcs.conn``; ``gcs.mav`` sends any message).

    Parameters
    ----------
    url : str
        pymavlink connection string, e.g. ``sitl.gcs_url`` (``udpin:127.0.0.1:PORT``).
    sitl : Sitl, optional
        The emulator: a stepped one is advanced while waiting (and its sim time used); without
        it (or paced) the waits read the telemetry's ``time_boot_ms``.
    heartbeat_hz : float
        GCS HEARTBEATs: on a stepped clock once per ``1/heartbeat_hz`` s of *sim* time (before a
        step), paced on a thread at this rate of *wall* time times the speed-up (at least 2 Hz).
        0: none (to provoke the GCS failsafe).
    wall_timeout_s : float
        A paced wait also fails after ``sim_timeout_s / speedup`` + this much wall time (an
        emulator that stopped sending).

    Do not read ``conn`` yourself: :meth:`poll` (called by every wait) keeps the last message of
    each type in :attr:`last`, the STATUSTEXTs in :attr:`texts` and the messages of the types in
    :attr:`keep` in :attr:`kept`.
    """

    def __init__(self, url: str, sitl=None, *, sysid: int = 255, compid: int = 190, heartbeat_hz: float = 1.0,
                 wall_timeout_s: float = 60.0, keep=()):
        self.url, self.sitl = url, sitl
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid,
                                               dialect="ardupilotmega")
        try:
            self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        except (AttributeError, OSError):
            pass
        self.mav = self.conn.mav
        self.wall_timeout_s = float(wall_timeout_s)
        self.last: dict = {}
        self.texts: list[str] = []
        self.keep = set(keep)
        self.kept: list = []
        self._chunks: dict = {}
        self._collectors: list = []      # (types, list): every message of those types read meanwhile
        self._t_ms = None
        self._lock = threading.Lock()
        self.heartbeat_hz = float(heartbeat_hz)
        self._hb_next = None
        self._hb_on = False
        self._hb_thread = None
        self.vehicle_type = None
        if self.heartbeat_hz > 0:
            if self.stepped:
                sitl.on_step.append(self._step_heartbeat)
            else:
                self._hb_on = True
                self._hb_thread = threading.Thread(target=self._beat, name="gcs-heartbeat", daemon=True)
                self._hb_thread.start()

    # ------------------------------------------------------------------ plumbing
    @property
    def stepped(self) -> bool:
        return self.sitl is not None and getattr(self.sitl, "stepped", False)

    def heartbeat(self):
        with self._lock:
            self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def _step_heartbeat(self, t_s):
        if self._hb_next is None or t_s >= self._hb_next - 1e-9:
            self.heartbeat()
            self._hb_next = t_s + 1.0 / self.heartbeat_hz

    def _beat(self):
        speedup = getattr(self.sitl, "speedup", 1.0) or 10.0
        period = 1.0 / max(2.0, self.heartbeat_hz * speedup)
        while self._hb_on:
            try:
                self.heartbeat()
            except OSError:
                return
            time.sleep(period)

    def stop_heartbeats(self):
        """No more GCS HEARTBEATs (the vehicle's GCS failsafe will notice)."""
        self._hb_on = False
        if self.sitl is not None and self._step_heartbeat in getattr(self.sitl, "on_step", []):
            self.sitl.on_step.remove(self._step_heartbeat)
        if self._hb_thread is not None:
            self._hb_thread.join(2.0)

    def close(self):
        self.stop_heartbeats()
        try:
            self.conn.close()
        except Exception:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def send(self, msg):
        """Send a message built by ``gcs.mav.<name>_encode(...)``."""
        with self._lock:
            self.mav.send(msg)

    def poll(self, timeout_s: float = 0.0) -> int:
        """Read what has arrived (waiting up to ``timeout_s`` of wall time for the first message);
        returns how many messages were read."""
        n = 0
        end = time.monotonic() + timeout_s
        while True:
            m = self.conn.recv_match(blocking=False)
            if m is None:
                rem = end - time.monotonic()
                if n or rem <= 0:
                    return n
                m = self.conn.recv_match(blocking=True, timeout=min(rem, 0.05))
                if m is None:
                    continue
            if m.get_type() == "BAD_DATA":
                continue
            n += 1
            self._note(m)

    def _note(self, m):
        t = m.get_type()
        if t == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_GCS:
            return
        self.last[t] = m
        if t in self.keep:
            self.kept.append(m)
        for types, box in self._collectors:
            if t in types:
                box.append(m)
        if t in _TIMED:
            ms = getattr(m, "time_boot_ms", None)
            if ms is not None and (self._t_ms is None or ms > self._t_ms):
                self._t_ms = ms
        elif t == "HEARTBEAT":
            self.vehicle_type = m.type
        elif t == "STATUSTEXT":
            text = self._statustext(m)
            if text is not None:
                self.texts.append(text)

    def _statustext(self, m):
        if not m.id:
            return m.text
        parts = self._chunks.setdefault(m.id, {})
        parts[m.chunk_seq] = m.text
        if len(m.text) < 50:
            del self._chunks[m.id]
            return "".join(parts[k] for k in sorted(parts))
        return None

    # ------------------------------------------------------------------ time
    @property
    def sim_time_s(self) -> float | None:
        """The vehicle's sim time: a stepped emulator's own, else the last ``time_boot_ms`` seen (None before any)."""
        if self.stepped:
            return self.sitl.time_s
        return None if self._t_ms is None else self._t_ms / 1000.0

    def sleep(self, sim_s: float):
        """Let ``sim_s`` seconds of sim time pass (reading telemetry meanwhile)."""
        t0 = self._now_or_wait()
        self.wait_until(lambda g: g.sim_time_s - t0 >= sim_s - 1e-9, sim_s + 5.0, f"{sim_s:g} s of sim time")

    def _now_or_wait(self) -> float:
        if self.sim_time_s is None:
            self.wait_until(lambda g: g.sim_time_s is not None, 30.0, "telemetry with a time_boot_ms")
        return self.sim_time_s

    # ------------------------------------------------------------------ waiting
    def wait_until(self, predicate, sim_timeout_s: float, what: str = ""):
        """Wait until ``predicate(gcs)`` is truthy (returns it) or ``sim_timeout_s`` of sim time
        have passed (:class:`SimTimeout`, saying ``what`` was expected and the last telemetry).
        A stepped emulator is advanced ``sitl.step_s`` at a time; telemetry is read between steps."""
        self.poll(0.0)
        v = predicate(self)
        if v:
            return v
        t0 = self.sim_time_s
        wall_end = time.monotonic() + self.wall_timeout_s + (
            0.0 if self.stepped else sim_timeout_s / max(getattr(self.sitl, "speedup", 1.0) or 50.0, 0.1))
        while True:
            if self.stepped:
                self.sitl.advance(self.sitl.step_s)
                self.poll(0.0)
            else:
                self.poll(0.05)
                if t0 is None:
                    t0 = self.sim_time_s
            v = predicate(self)
            if v:
                return v
            now = self.sim_time_s
            if t0 is not None and now is not None and now - t0 >= sim_timeout_s:
                raise SimTimeout(f"expected {what or getattr(predicate, '__name__', 'a condition')} within "
                                 f"{sim_timeout_s:g} s of sim time (from t = {t0:.2f} s); {self.describe()}")
            if time.monotonic() > wall_end:
                raise SimTimeout(f"expected {what or 'a condition'}: sim time stopped at "
                                 f"{now if now is not None else 'none seen'} s for {self.wall_timeout_s:g} s of wall "
                                 f"time (is the emulator running?); {self.describe()}")

    @contextmanager
    def collecting(self, *types):
        """``with gcs.collecting("PARAM_VALUE") as got:``: every message of those types read inside
        the block is appended to ``got`` (:attr:`last` keeps only the latest of each type)."""
        entry = (frozenset(types), [])
        self._collectors.append(entry)
        try:
            yield entry[1]
        finally:
            self._collectors.remove(entry)

    def wait_message(self, mtype: str, cond=None, sim_timeout_s: float = 5.0):
        """The first ``mtype`` message (satisfying ``cond(msg)``) read from now on (one that waits in
        the socket already counts: to wait for the answer to a request, send it inside
        :meth:`collecting`, as :meth:`set_param` does)."""
        with self.collecting(mtype) as got:
            return self.wait_until(lambda g: next((m for m in got if cond is None or cond(m)), None), sim_timeout_s,
                                   f"a {mtype}" + (" satisfying the condition" if cond else ""))

    def connect(self, sim_timeout_s: float = 30.0):
        """Send a HEARTBEAT and wait for the vehicle's; sets the command target."""
        self.heartbeat()
        hb = self.wait_until(lambda g: g.last.get("HEARTBEAT"), sim_timeout_s, "the vehicle's HEARTBEAT")
        self.conn.target_system, self.conn.target_component = hb.get_srcSystem(), hb.get_srcComponent()
        self.conn.mav_type = hb.type
        return hb

    # ------------------------------------------------------------------ state
    @property
    def mode(self) -> str | None:
        hb = self.last.get("HEARTBEAT")
        return None if hb is None else mavutil.mode_string_v10(hb)

    @property
    def armed(self) -> bool | None:
        hb = self.last.get("HEARTBEAT")
        return None if hb is None else bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def relative_alt_m(self) -> float | None:
        m = self.last.get("GLOBAL_POSITION_INT")
        return None if m is None else m.relative_alt / 1000.0

    @property
    def position_ned_m(self):
        m = self.last.get("LOCAL_POSITION_NED")
        return None if m is None else (m.x, m.y, m.z)

    @property
    def landed_state(self) -> str | None:
        m = self.last.get("EXTENDED_SYS_STATE")
        return None if m is None else _LANDED.get(m.landed_state, str(m.landed_state))

    def describe(self) -> str:
        """The last telemetry, in one line (what a failed wait reports)."""
        parts = [f"last telemetry at sim t = {self.sim_time_s:.2f} s" if self.sim_time_s is not None
                 else "no telemetry with a time seen"]
        if self.last.get("HEARTBEAT") is None:
            parts.append("no HEARTBEAT from the vehicle")
        else:
            parts.append(f"mode {self.mode}, {'armed' if self.armed else 'disarmed'}")
        if self.relative_alt_m is not None:
            parts.append(f"altitude {self.relative_alt_m:.2f} m above home")
        p = self.position_ned_m
        if p is not None:
            parts.append(f"position N {p[0]:.2f} E {p[1]:.2f} D {p[2]:.2f} m")
        g = self.last.get("GLOBAL_POSITION_INT")
        if g is not None:
            parts.append(f"lat {g.lat / 1e7:.7f} lon {g.lon / 1e7:.7f}, ground speed "
                         f"{math.hypot(g.vx, g.vy) / 100.0:.1f} m/s")
        if self.landed_state is not None:
            parts.append(f"landed state {self.landed_state}")
        if self.texts:
            parts.append(f"last texts {self.texts[-3:]!r}")
        return "; ".join(parts)

    # ------------------------------------------------------------------ the usual waits
    def wait_for_mode(self, mode: str, sim_timeout_s: float = 10.0):
        return self.wait_until(lambda g: g.mode == mode, sim_timeout_s, f"mode {mode}")

    def wait_armed(self, armed: bool = True, sim_timeout_s: float = 10.0):
        return self.wait_until(lambda g: g.armed is armed, sim_timeout_s, "armed" if armed else "disarmed")

    def wait_altitude(self, alt_m: float, tolerance_m: float = 1.0, sim_timeout_s: float = 60.0):
        """Altitude above home within ``tolerance_m`` of ``alt_m``."""
        return self.wait_until(lambda g: g.relative_alt_m is not None and abs(g.relative_alt_m - alt_m) <= tolerance_m,
                               sim_timeout_s, f"altitude {alt_m:g} +- {tolerance_m:g} m above home")

    def wait_arrival(self, north_m: float | None = None, east_m: float | None = None, *, lat: float | None = None,
                     lon: float | None = None, radius_m: float = 2.0, sim_timeout_s: float = 120.0):
        """Horizontally within ``radius_m`` of a local NED point or a lat/lon."""
        if lat is not None:
            def dist(g):
                m = g.last.get("GLOBAL_POSITION_INT")
                if m is None:
                    return math.inf
                dn = (m.lat / 1e7 - lat) * 111_319.5
                de = (m.lon / 1e7 - lon) * 111_319.5 * math.cos(math.radians(lat))
                return math.hypot(dn, de)
            what = f"arrival within {radius_m:g} m of {lat:.7f},{lon:.7f}"
        else:
            def dist(g):
                p = g.position_ned_m
                return math.inf if p is None else math.hypot(p[0] - north_m, p[1] - east_m)
            what = f"arrival within {radius_m:g} m of N {north_m:g} E {east_m:g}"
        return self.wait_until(lambda g: dist(g) <= radius_m, sim_timeout_s, what)

    def wait_landed(self, disarmed: bool = True, sim_timeout_s: float = 120.0):
        """On the ground (EXTENDED_SYS_STATE), and disarmed unless told otherwise."""
        return self.wait_until(lambda g: g.landed_state == "ON_GROUND" and (not disarmed or g.armed is False),
                               sim_timeout_s, "landed" + (" and disarmed" if disarmed else ""))

    def wait_text(self, needle: str, sim_timeout_s: float = 10.0) -> str:
        """A STATUSTEXT containing ``needle`` (from now on)."""
        start = len(self.texts)
        return self.wait_until(lambda g: next((t for t in g.texts[start:] if needle in t), None), sim_timeout_s,
                               f"a STATUSTEXT with {needle!r}")

    # ------------------------------------------------------------------ commands
    def command_long(self, command: int, *params, sim_timeout_s: float = 3.0):
        """COMMAND_LONG; returns its COMMAND_ACK (:class:`SimTimeout` if none comes)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        return self._acked(command, lambda: self.mav.command_long_send(
            self.conn.target_system, self.conn.target_component, command, 0, *p), sim_timeout_s)

    def command_int(self, command: int, frame: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0,
                    sim_timeout_s: float = 3.0):
        return self._acked(command, lambda: self.mav.command_int_send(
            self.conn.target_system, self.conn.target_component, frame, command, 0, 0, p1, p2, p3, p4,
            int(x), int(y), float(z)), sim_timeout_s)

    def _acked(self, command, send, sim_timeout_s):
        self.poll(0.0)
        name = mavlink.enums["MAV_CMD"][command].name if command in mavlink.enums["MAV_CMD"] else str(command)

        def ack(g):
            return next((a for a in got if a.command == command), None)
        with self.collecting("COMMAND_ACK") as got:
            with self._lock:
                send()
            # the emulator answers at once (between steps, on the stepped clock): a moment of wall
            # time before stepping, so that the answer comes at the sim time the command was sent
            end = time.monotonic() + 1.0
            while time.monotonic() < end and (self.stepped or self.sim_time_s is not None):
                self.poll(0.02)
                a = ack(self)
                if a is not None:
                    return a
            return self.wait_until(ack, sim_timeout_s, f"a COMMAND_ACK of {name}")

    def _ok(self, ack, what):
        if ack.result != mavlink.MAV_RESULT_ACCEPTED:
            res = mavlink.enums["MAV_RESULT"][ack.result].name if ack.result in mavlink.enums["MAV_RESULT"] else ack.result
            raise AssertionError(f"{what} refused: {res}; {self.describe()}")
        return ack

    def arm(self, force: bool = False):
        return self._ok(self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196 if force else 0), "arm")

    def disarm(self, force: bool = False):
        return self._ok(self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0), "disarm")

    def set_mode(self, mode):
        """A mode by name (``"GUIDED"``, ``"QLAND"``... as pymavlink names the vehicle's modes) or number."""
        number = mode
        if isinstance(mode, str):
            mapping = self.conn.mode_mapping() or {}
            if mode not in mapping:
                raise ValueError(f"unknown mode {mode!r} (known: {', '.join(sorted(mapping))})")
            number = mapping[mode]
        return self._ok(self.command_long(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                          number), f"mode {mode}")

    def takeoff(self, alt_m: float):
        """NAV_TAKEOFF to ``alt_m`` above home (the vehicle must be armed)."""
        return self._ok(self.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, alt_m), "take-off")

    def goto(self, lat: float, lon: float, alt_m: float):
        """DO_REPOSITION to a lat/lon at ``alt_m`` above home (GUIDED)."""
        return self._ok(self.command_int(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                         -1, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, NAN,
                                         int(round(lat * 1e7)), int(round(lon * 1e7)), alt_m), "goto")

    def goto_ned(self, north_m: float, east_m: float, alt_m: float):
        """A SET_POSITION_TARGET_LOCAL_NED position (no ACK comes for a setpoint)."""
        mask = 0b0000_1111_1111_1000
        self.send(self.mav.set_position_target_local_ned_encode(
            0, self.conn.target_system, self.conn.target_component, mavlink.MAV_FRAME_LOCAL_NED, mask,
            north_m, east_m, -alt_m, 0, 0, 0, 0, 0, 0, 0, 0))

    def land(self):
        return self._ok(self.command_long(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, 0), "land")

    def rtl(self):
        return self._ok(self.command_long(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH), "return to launch")

    def set_param(self, name: str, value: float, sim_timeout_s: float = 3.0):
        """PARAM_SET; returns the PARAM_VALUE that answers it."""
        self.poll(0.0)

        def answer(g):
            return next((m for m in got if m.param_id == name), None)
        with self.collecting("PARAM_VALUE") as got:
            with self._lock:
                self.mav.param_set_send(self.conn.target_system, self.conn.target_component, name.encode(),
                                        float(value), mavlink.MAV_PARAM_TYPE_REAL32)
            return self.wait_until(answer, sim_timeout_s, f"the PARAM_VALUE of {name}")

    def upload_mission(self, items, sim_timeout_s: float = 10.0):
        """Upload a mission by the MAVLink mission protocol; returns its MISSION_ACK (AssertionError if
        refused).  ``items``: ``(lat, lon, alt_m)`` (a waypoint), ``(command, lat, lon, alt_m)`` or
        ``(command, lat, lon, alt_m, param1)`` tuples, altitudes above home.  With the ardupilot
        persona item 0 is home, not flown: a copy of the first item is put there."""
        ts, tc = self.conn.target_system, self.conn.target_component
        rows = []
        for it in items:
            it = tuple(it)
            if len(it) == 3:
                it = (mavlink.MAV_CMD_NAV_WAYPOINT,) + it
            rows.append(it + (0.0,) * (5 - len(it)))
        if rows and getattr(self.sitl, "persona", "ardupilot") != "px4":
            rows = [(mavlink.MAV_CMD_NAV_WAYPOINT,) + tuple(rows[0][1:4]) + (0.0,)] + rows
        msgs = [self.mav.mission_item_int_encode(
            ts, tc, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, int(cmd), 0, 1, float(p1), 0, 0, NAN,
            int(round(lat * 1e7)), int(round(lon * 1e7)), float(alt), mavlink.MAV_MISSION_TYPE_MISSION)
            for seq, (cmd, lat, lon, alt, p1) in enumerate(rows)]
        self.poll(0.0)
        pos = [0]

        def next_reply(g):
            while len(got) > pos[0]:
                pos[0] += 1
                m = got[pos[0] - 1]
                if getattr(m, "mission_type", 0) == mavlink.MAV_MISSION_TYPE_MISSION:
                    return m
            return None
        with self.collecting(*_MISSION_REPLIES) as got:
            with self._lock:
                self.mav.mission_count_send(ts, tc, len(msgs), mavlink.MAV_MISSION_TYPE_MISSION)
            while True:
                m = self.wait_until(next_reply, sim_timeout_s, "the mission upload's next request or its ACK")
                if m.get_type() == "MISSION_ACK":
                    if m.type != mavlink.MAV_MISSION_ACCEPTED:
                        raise AssertionError(f"mission refused: {mavlink.enums['MAV_MISSION_RESULT'][m.type].name}; "
                                             f"{self.describe()}")
                    return m
                if 0 <= m.seq < len(msgs):
                    self.send(msgs[m.seq])

    def start_mission(self):
        """MISSION_START (the vehicle flies its mission in AUTO)."""
        return self._ok(self.command_long(mavlink.MAV_CMD_MISSION_START, 0, 0), "mission start")


def wait_until(gcs: Gcs, predicate, sim_timeout_s: float, what: str = ""):
    """``gcs.wait_until(predicate, sim_timeout_s, what)``: see :meth:`Gcs.wait_until`."""
    return gcs.wait_until(predicate, sim_timeout_s, what)
