"""The envelope flown over MAVLink as a user flies it: ``python -m sitl`` with the real
autopilot as a subprocess, driven by pymavlink alone.

Per vehicle: GUIDED, arm, NAV_TAKEOFF (COMMAND_LONG) to 30 m, then 24 chained gotos - 100, 200 and
300 m in each of eight directions (N, NE, ... NW), each measured from where the vehicle is, at
altitudes that change by up to 15 m between legs - half by SET_POSITION_TARGET_LOCAL_NED streamed at
4 Hz (``MAV_FRAME_LOCAL_NED``, position-only type_mask, as ``gcs_scripts/takeoff_goto_land.py``
sends) and half by DO_REPOSITION (COMMAND_INT, ``MAV_FRAME_GLOBAL_RELATIVE_ALT_INT``, lat/lon from
HOME_POSITION + the offset), alternating so each distance and each direction is flown by both; then
RTL, landing at home and the disarm.

Every leg must arrive (within 1 m of the target, under 0.5 m/s, held for 1 s of vehicle time, read
from LOCAL_POSITION_NED) within 1.5 x (distance / 13 m/s + 40 s) of vehicle time (``time_boot_ms``),
overshoot the target along the leg by at most 15 m, and never be more than 5 m below the lower of
the leg's start and target altitude.  A crash (a STATUSTEXT with "crash", HEARTBEAT system_status
EMERGENCY/CRITICAL) fails at once; other failed legs are collected and reported together, with the
per-leg table (printed with ``-s``).

The emulator runs at 20x (~40-50 s of wall time a vehicle); every wait is in vehicle time, with a wall
limit of twice that at the speed-up.  A stream of setpoints is watched by the setpoint-stream failsafe,
and a DO_REPOSITION that follows a streamed leg is sent straight after the stream's last setpoint:
the command ends the stream's watch (no setpoint failsafe); its change-mode flag selects GUIDED.  FS_GCS_TIMEOUT and
FS_SP_TIMEOUT are raised by PARAM_SET (see FAILSAFE_PARAMS) so that a ground station starved of the
CPU for a second on a busy machine does not trigger a link failsafe; failsafe STATUSTEXTs during a leg
fail it all the same.  Logs (flight.tlog, truth.csv every 10 ticks, the emulator's output) are in the
test's tmp_path, named in every failure.
"""
from __future__ import annotations

import math
import os
import subprocess
import time
from dataclasses import dataclass, field

import pytest

from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import PY, ROOT, Client, free_udp_port, mavlink, mavutil

SPEEDUP = 20
CRUISE_MPS = 13.0
TAKEOFF_ALT_M = 30.0
DISTANCES_M = (100.0, 200.0, 300.0)
DIRECTIONS = (("N", 0), ("NE", 45), ("E", 90), ("SE", 135), ("S", 180), ("SW", 225), ("W", 270), ("NW", 315))
LEG_ALTS_M = (40.0, 25.0, 35.0, 30.0)      # target altitudes above home, cycled over the legs
ARRIVE_M, SLOW_MPS, SETTLE_S = 1.0, 0.5, 1.0
MAX_OVERSHOOT_M, MAX_SINK_M = 15.0, 5.0
SETPOINT_HZ = 4.0
POS_ONLY = 0b110111111000
FAILSAFE_PARAMS = {"FS_GCS_TIMEOUT": 60.0, "FS_SP_TIMEOUT": 30.0}     # vehicle seconds (3 s / 1.5 s wall)
# the 24 legs (4.8 km, 24 stops, turns and climbs, at 584 m) are longer than the envelope's flights:
# the low-battery levels are lowered (the RTL failsafe is tested elsewhere), and the quadplane
# flies a 6 Ah pack instead of its 5 Ah (its departures hold the height on the lift rotors until
# the wing flies, and its 111 Wh took it through 20 of the 24 legs)
BATTERY_PARAMS = {"BATT_LOW_PCT": 10.0, "BATT_CRT_PCT": 5.0}
PLANT_PARAMS = {"hybrid_plane": ["--param", "battery.capacity_Ah=6.0"]}
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
GUIDED = 15                                 # ArduPlane's mode number
NAN = float("nan")
EARTH_A, EARTH_F = 6378137.0, 1.0 / 298.257223563


@pytest.fixture(autouse=True)
def _needs_the_real_autopilot():
    real_autopilot_factory()


def leg_timeout_s(distance_m: float) -> float:
    return 1.5 * (distance_m / CRUISE_MPS + 40.0)


def latlon_from_ned(home, north, east):
    """Flat earth about home with the WGS-84 radii of curvature (as the gcs_scripts)."""
    e2 = EARTH_F * (2 - EARTH_F)
    s = math.sin(math.radians(home[0]))
    w = 1 - e2 * s * s
    m_rad = EARTH_A * (1 - e2) / w ** 1.5 + home[2]
    n_rad = EARTH_A / math.sqrt(w) + home[2]
    return (home[0] + math.degrees(north / m_rad),
            home[1] + math.degrees(east / (n_rad * math.cos(math.radians(home[0])))))


class Failed(AssertionError):
    pass


# ---------------------------------------------------------------------------------------- the ground station
class Gcs:
    """A pymavlink ground station: a HEARTBEAT twice a second (wall), the vehicle's clock and state,
    and a crash watch on everything it reads (a crash raises :class:`Failed` at once)."""

    def __init__(self, port: int, log_dir, proc=None):
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        self.log_dir = log_dir
        self.proc = proc
        self.t_ms = 0
        self.lp = None
        self.att = None
        self.hud = None
        self.hb = None
        self.battery_pct = None
        self.home = None
        self.landed = self.vtol = None
        self.texts: list[tuple[float, str]] = []
        self.context = "start-up"
        self._chunks: dict = {}
        self._hb_sent = 0.0

    # -- link
    @property
    def t(self) -> float:
        """Vehicle time, s (``time_boot_ms`` of its telemetry)."""
        return self.t_ms / 1000.0

    def heartbeat(self):
        now = time.monotonic()
        if now - self._hb_sent >= 0.5:
            self._hb_sent = now
            self.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv(self, timeout: float = 0.05):
        self.heartbeat()
        msg = self.m.recv_match(blocking=True, timeout=timeout)
        if msg is None or msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != 1:
            return None
        self._track(msg)
        return msg

    def _track(self, msg):
        t = msg.get_type()
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None:
            self.t_ms = max(self.t_ms, tb)
        if t == "LOCAL_POSITION_NED":
            self.lp = msg
        elif t == "ATTITUDE":
            self.att = msg
        elif t == "VFR_HUD":
            self.hud = msg
        elif t == "SYS_STATUS":
            self.battery_pct = msg.battery_remaining
        elif t == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS:
            self.hb = msg
            if msg.system_status in (mavlink.MAV_STATE_EMERGENCY, mavlink.MAV_STATE_CRITICAL):
                state = mavlink.enums["MAV_STATE"][msg.system_status].name
                self.fail(f"CRASH: HEARTBEAT system_status {state}")
        elif t == "HOME_POSITION":
            self.home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        elif t == "EXTENDED_SYS_STATE":
            self.landed, self.vtol = msg.landed_state, msg.vtol_state
        elif t == "STATUSTEXT":
            text = self._statustext(msg)
            if text is not None:
                self.texts.append((self.t, text))
                if "crash" in text.lower() and "cleared" not in text.lower():
                    self.fail(f"CRASH: STATUSTEXT {text!r}")

    # MAVLink 2 STATUSTEXT chunks reassembled as the helpers' client does (it keeps them in _chunks too)
    _statustext = Client.statustext

    def close(self):
        self.m.close()

    # -- reporting
    @property
    def mode(self) -> str:
        return mavutil.mode_string_v10(self.hb) if self.hb is not None else "?"

    @property
    def armed(self) -> bool:
        return self.hb is not None and bool(self.hb.base_mode & ARMED)

    def here(self):
        """(north, east, altitude above home), m."""
        return self.lp.x, self.lp.y, -self.lp.z

    def telemetry(self) -> str:
        out = [f"t {self.t:.1f} s"]
        if self.hb is not None:
            out.append(f"mode {mavutil.mode_string_v10(self.hb)}, {'armed' if self.armed else 'disarmed'}")
        if self.lp is not None:
            lp = self.lp
            out.append(f"LOCAL_POSITION_NED N {lp.x:.1f} E {lp.y:.1f} alt {-lp.z:.1f} m, "
                       f"v {lp.vx:.1f},{lp.vy:.1f},{lp.vz:.1f} m/s")
        if self.att is not None:
            a = self.att
            out.append(f"roll {math.degrees(a.roll):.0f} pitch {math.degrees(a.pitch):.0f} "
                       f"yaw {math.degrees(a.yaw):.0f} deg")
        if self.hud is not None:
            out.append(f"airspeed {self.hud.airspeed:.1f} m/s")
        out.append(f"vtol_state {self.vtol} landed_state {self.landed}, battery {self.battery_pct} %")
        recent = "; ".join(f"[{t:.1f}] {x}" for t, x in self.texts[-6:])
        return ", ".join(out) + f"\n  recent STATUSTEXTs: {recent}\n  logs: {self.log_dir}"

    def fail(self, what: str):
        raise Failed(f"{what} during {self.context}\n  last telemetry: {self.telemetry()}")

    # -- waiting and commanding
    def wait_until(self, cond, sim_s: float, what: str, each=None):
        """Wait ``sim_s`` of vehicle time (and at most 2x that in wall time at the speed-up, + 30 s)
        for ``cond()``; ``each()`` is called between reads."""
        t0 = self.t
        wall_end = time.monotonic() + 2.0 * sim_s / SPEEDUP + 30.0
        while not cond():
            if self.proc is not None and self.proc.poll() is not None:
                err = (self.log_dir / "sitl.stderr").read_text()[-2000:]
                self.fail(f"python -m sitl exited with {self.proc.returncode} while waiting for {what}:\n{err}")
            if self.t - t0 > sim_s or time.monotonic() > wall_end:
                self.fail(f"timed out ({sim_s:.0f} s vehicle time) waiting for {what}")
            if each is not None:
                each()
            self.recv()

    def command(self, cmd: int, params=(), use_int=False, frame=0, expect=mavlink.MAV_RESULT_ACCEPTED):
        p = list(params) + [0.0] * (7 - len(params))
        if use_int:
            self.m.mav.command_int_send(1, 1, frame, cmd, 0, 0, *p[:4], int(p[4]), int(p[5]), p[6])
        else:
            self.m.mav.command_long_send(1, 1, cmd, 0, *p)
        n_texts = len(self.texts)
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            msg = self.recv()
            if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
                if expect is not None and msg.result != expect:
                    name = mavlink.enums["MAV_CMD"][cmd].name
                    res = mavlink.enums["MAV_RESULT"][msg.result].name
                    said = [x for _, x in self.texts[n_texts:]]
                    self.fail(f"{name} answered {res}, expected ACCEPTED (vehicle said {said})")
                return msg.result
        self.fail(f"no COMMAND_ACK to {mavlink.enums['MAV_CMD'][cmd].name}")

    def set_param(self, name: str, value: float):
        """PARAM_SET, and the PARAM_VALUE that confirms it."""
        self.m.mav.param_set_send(1, 1, name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32)
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            msg = self.recv()
            if msg is not None and msg.get_type() == "PARAM_VALUE" and msg.param_id == name:
                if abs(msg.param_value - value) > 1e-3:
                    self.fail(f"PARAM_SET {name} {value}: the vehicle keeps {msg.param_value}")
                return
        self.fail(f"no PARAM_VALUE after PARAM_SET {name}")

    def set_mode(self, number: int):
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number])


# ---------------------------------------------------------------------------------------- the legs
@dataclass
class Leg:
    n: int
    distance_m: float
    direction: str
    bearing_deg: float
    method: str
    start: tuple
    target: tuple                    # north, east, altitude above home
    timeout_s: float
    arrived_s: float | None = None   # vehicle time from the command to arrival (start of the settled second)
    overshoot_m: float = 0.0         # furthest past the target along the leg's direction
    min_alt_m: float = math.inf
    cross_m: float = 0.0             # largest distance off the straight line (information)
    final_err_m: float = math.nan
    battery_pct: int | None = None   # SYS_STATUS battery_remaining at the end of the leg
    problems: list = field(default_factory=list)

    @property
    def floor_m(self) -> float:
        return min(self.start[2], self.target[2]) - MAX_SINK_M

    def row(self) -> str:
        arr = f"{self.arrived_s:7.1f}" if self.arrived_s is not None else "   none"
        return (f"{self.n:3d} {self.distance_m:5.0f} {self.direction:>3s} {self.method:>10s} "
                f"{self.start[2]:5.1f}->{self.target[2]:4.1f} {arr} {self.timeout_s:6.1f} "
                f"{self.overshoot_m:6.1f} {self.cross_m:6.1f} {self.min_alt_m:6.1f} {self.floor_m:6.1f} "
                f"{self.final_err_m:6.2f} {-1 if self.battery_pct is None else self.battery_pct:4d}  "
                f"{'; '.join(self.problems) or 'ok'}")

    def describe(self) -> str:
        return (f"leg {self.n} ({self.distance_m:.0f} m {self.direction} by {self.method}, "
                f"from N {self.start[0]:.1f} E {self.start[1]:.1f} alt {self.start[2]:.1f} "
                f"to N {self.target[0]:.1f} E {self.target[1]:.1f} alt {self.target[2]:.1f} m)")


HEADER = (" leg  dist dir     method  alt from->to  arrive  limit  overs  cross minalt  floor    err batt  result\n"
          "      (m)                    (m)          (s)     (s)    (m)    (m)    (m)    (m)    (m)  (%)")


def plan():
    """The 24 legs' distance, direction, method and target altitude (positions follow the flight)."""
    legs = []
    for k, dist in enumerate(DISTANCES_M):
        for i, (name, brg) in enumerate(DIRECTIONS):
            method = "local_ned" if (i + k) % 2 == 0 else "reposition"
            legs.append((dist, name, brg, method, LEG_ALTS_M[len(legs) % len(LEG_ALTS_M)]))
    return legs


def fly_leg(g: Gcs, leg: Leg, streaming: bool) -> bool:
    """Fly one leg; return whether a setpoint stream is running at the end."""
    tn, te, talt = leg.target
    g.context = leg.describe()
    last_sp = [-1e9]
    n_texts = len(g.texts)

    def send_setpoint():
        if leg.method == "local_ned" and time.monotonic() - last_sp[0] >= 1.0 / SETPOINT_HZ:
            last_sp[0] = time.monotonic()
            g.m.mav.set_position_target_local_ned_send(g.t_ms, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POS_ONLY,
                                                       tn, te, -talt, 0, 0, 0, 0, 0, 0, 0, 0)

    if leg.method == "local_ned":
        if g.hb.custom_mode != GUIDED:     # only after an earlier leg went wrong (a failsafe): take control back
            leg.problems.append(f"started in {g.mode}: GUIDED selected first")
            g.set_mode(GUIDED)
            g.wait_until(lambda: g.hb.custom_mode == GUIDED, 5.0, "GUIDED")
        send_setpoint()
    else:
        # straight from a setpoint stream (if any): the DO_REPOSITION ends it, no failsafe
        lat, lon = latlon_from_ned(g.home, tn, te)
        g.command(mavlink.MAV_CMD_DO_REPOSITION,
                  [-1.0, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, NAN,
                   round(lat * 1e7), round(lon * 1e7), talt],
                  use_int=True, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        g.wait_until(lambda: g.hb.custom_mode == GUIDED, 5.0, "GUIDED after the DO_REPOSITION")
    sn, se, _ = leg.start
    un, ue = tn - sn, te - se
    norm = math.hypot(un, ue)
    un, ue = un / norm, ue / norm
    t0 = g.t
    settled_since = [None]
    seen = [None]
    left_guided = [None]

    def arrived():
        if g.hb.custom_mode != GUIDED:
            left_guided[0] = g.mode
            return True
        lp = g.lp
        if lp is None or lp is seen[0]:
            return False
        seen[0] = lp
        n, e, alt = g.here()
        dn, de = n - tn, e - te
        leg.overshoot_m = max(leg.overshoot_m, dn * un + de * ue)
        leg.cross_m = max(leg.cross_m, abs(-(n - sn) * ue + (e - se) * un))
        leg.min_alt_m = min(leg.min_alt_m, alt)
        err = math.sqrt(dn * dn + de * de + (alt - talt) ** 2)
        leg.final_err_m = err
        t = lp.time_boot_ms / 1000.0
        if err < ARRIVE_M and math.sqrt(lp.vx ** 2 + lp.vy ** 2 + lp.vz ** 2) < SLOW_MPS:
            if settled_since[0] is None:
                settled_since[0] = t
            return t - settled_since[0] >= SETTLE_S
        settled_since[0] = None
        return False

    try:
        g.wait_until(arrived, leg.timeout_s, "arrival", each=send_setpoint)
        if left_guided[0] is not None:
            said = [x for _, x in g.texts[n_texts:]]
            leg.problems.append(f"left GUIDED for {left_guided[0]} {g.t - t0:.1f} s into the leg, "
                                f"{leg.final_err_m:.1f} m off (vehicle said {said})")
        else:
            leg.arrived_s = settled_since[0] - t0
    except Failed as exc:
        leg.battery_pct = g.battery_pct
        if "CRASH" in str(exc):
            leg.problems.append("CRASH")
            raise
        if "timed out" not in str(exc):
            leg.problems.append(str(exc).split(" during ")[0])
            raise
        leg.problems.append(f"timeout: not arrived after {leg.timeout_s:.0f} s, {leg.final_err_m:.1f} m off")
    leg.battery_pct = g.battery_pct
    leg.problems += [f"STATUSTEXT {x!r}" for _, x in g.texts[n_texts:] if "failsafe" in x.lower()]
    if leg.overshoot_m > MAX_OVERSHOOT_M:
        leg.problems.append(f"overshoot {leg.overshoot_m:.1f} m > {MAX_OVERSHOOT_M:.0f} m")
    if leg.min_alt_m < leg.floor_m:
        leg.problems.append(f"sank to {leg.min_alt_m:.1f} m, below {leg.floor_m:.1f} m "
                            f"(lower of {leg.start[2]:.1f}/{leg.target[2]:.1f} m - {MAX_SINK_M:.0f} m)")
    return leg.method == "local_ned" and left_guided[0] is None


# ---------------------------------------------------------------------------------------- the emulator
def start_emulator(vehicle: str, port: int, log_dir):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    out, err = open(log_dir / "sitl.stdout", "w"), open(log_dir / "sitl.stderr", "w")
    proc = subprocess.Popen([PY, "-m", "sitl", "--vehicle", vehicle, "--speedup", str(SPEEDUP),
                             "--log-dir", str(log_dir), "--truth-every", "10", "--duration", "4000",
                             "--out", f"udp:127.0.0.1:{port}", *PLANT_PARAMS.get(vehicle, [])],
                            cwd=ROOT, env=env, stdout=out, stderr=err, text=True)
    end = time.monotonic() + 600.0
    while time.monotonic() < end:
        text = (log_dir / "sitl.stdout").read_text()
        if "hybrid-sitl:" in text:
            return proc, (out, err)
        if proc.poll() is not None:
            break
        time.sleep(0.2)
    proc.kill()
    proc.wait()
    raise AssertionError(f"python -m sitl did not start (exit {proc.returncode}):\n"
                         f"{(log_dir / 'sitl.stdout').read_text()}\n{(log_dir / 'sitl.stderr').read_text()}")


def stop_emulator(proc, files):
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(20.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for f in files:
        f.close()


# ---------------------------------------------------------------------------------------- the test
@pytest.mark.slow
@pytest.mark.parametrize("vehicle", ["hybrid_quadrotor", "hybrid_plane"])
def test_envelope_gotos_over_mavlink(tmp_path, vehicle):
    port = free_udp_port()
    wall0, cpu0 = time.monotonic(), time.process_time()
    proc, files = start_emulator(vehicle, port, tmp_path)
    g = Gcs(port, tmp_path, proc)
    legs: list[Leg] = []

    def table() -> str:
        return HEADER + "\n" + "\n".join(leg.row() for leg in legs)

    try:
        g.wait_until(lambda: g.hb is not None and g.lp is not None, 60.0, "the vehicle's HEARTBEAT and position")
        g.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000])
        g.command(mavlink.MAV_CMD_REQUEST_MESSAGE, [mavlink.MAVLINK_MSG_ID_HOME_POSITION])
        g.wait_until(lambda: g.home is not None, 10.0, "HOME_POSITION")
        # The GCS and setpoint-stream failsafes need a gap in both vehicle time and wall time (1.5 s / 1 s
        # at the defaults); at 20x the vehicle-time gap is a fraction of a second of wall time, so a
        # ground station starved of the CPU for a second on a busy 2-core machine would trigger them.
        # Longer timeouts (a user's setting) keep the link failsafes out of a test of the guidance.
        for name, value in {**FAILSAFE_PARAMS, **BATTERY_PARAMS}.items():
            g.set_param(name, value)

        # take-off
        g.context = "take-off"
        g.set_mode(GUIDED)
        g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
        g.wait_until(lambda: g.armed, 5.0, "the armed HEARTBEAT")
        t_takeoff = g.t
        g.command(mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, NAN, NAN, NAN, TAKEOFF_ALT_M])
        g.wait_until(lambda: any("take-off complete" in x for t, x in g.texts if t >= t_takeoff)
                     and g.here()[2] > TAKEOFF_ALT_M - 1.0 and g.landed == mavlink.MAV_LANDED_STATE_IN_AIR,
                     1.5 * (TAKEOFF_ALT_M / 2.0 + 40.0), f"take-off to {TAKEOFF_ALT_M:.0f} m "
                     "(altitude, 'take-off complete', landed state IN_AIR)")
        print(f"\n{vehicle}: take-off to {TAKEOFF_ALT_M:.0f} m complete in {g.t - t_takeoff:.1f} s "
              f"at alt {g.here()[2]:.1f} m", flush=True)

        # the legs
        streaming = False
        t_legs = g.t
        print(HEADER, flush=True)
        for n, (dist, name, brg, method, alt) in enumerate(plan(), start=1):
            start = g.here()
            b = math.radians(brg)
            target = (start[0] + dist * math.cos(b), start[1] + dist * math.sin(b), alt)
            leg = Leg(n, dist, name, brg, method, start, target, leg_timeout_s(dist))
            legs.append(leg)
            streaming = fly_leg(g, leg, streaming)
            print(leg.row(), flush=True)
        t_legs = g.t - t_legs

        # RTL and landing at home
        n, e, alt = g.here()
        d_home = math.hypot(n, e)
        g.context = f"RTL from N {n:.1f} E {e:.1f} alt {alt:.1f} m ({d_home:.0f} m from home)"
        t_rtl = g.t
        g.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        g.wait_until(lambda: not g.armed, 1.5 * (d_home / CRUISE_MPS + 40.0 + alt / 0.8),
                     "the landing and disarm (HEARTBEAT armed bit clear)")
        g.wait_until(lambda: g.landed == mavlink.MAV_LANDED_STATE_ON_GROUND, 5.0, "landed state ON_GROUND")
        for _ in range(10):
            g.recv()
        n, e, alt = g.here()
        print(f"{vehicle}: legs {t_legs:.0f} s of vehicle time; RTL landed and disarmed {g.t - t_rtl:.1f} s "
              f"after the command at N {n:.2f} E {e:.2f} alt {alt:.2f} m ({math.hypot(n, e):.2f} m from home); "
              f"{time.monotonic() - wall0:.0f} s wall for {g.t:.0f} s of vehicle time "
              f"(ground station {time.process_time() - cpu0:.0f} s CPU)", flush=True)
        assert math.hypot(n, e) < 2.0 and abs(alt) < 0.5, \
            f"RTL landed {math.hypot(n, e):.2f} m from home (limit 2 m), alt {alt:.2f} m\n{g.telemetry()}"
    except Failed as exc:
        failure = str(exc)
    else:
        failure = None
    finally:
        g.close()
        stop_emulator(proc, files)
    if failure is not None:
        pytest.fail(f"{vehicle}: {failure}\n\nlegs so far:\n{table()}", pytrace=False)
    bad = [leg for leg in legs if leg.problems]
    if bad:
        pytest.fail(f"{vehicle}: {len(bad)} of {len(legs)} legs failed:\n"
                    + "\n".join(f"  {leg.describe()}: {'; '.join(leg.problems)}" for leg in bad)
                    + f"\n\n{table()}\n  logs: {tmp_path}", pytrace=False)
