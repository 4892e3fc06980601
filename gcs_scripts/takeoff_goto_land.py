#!/usr/bin/env python3
"""Arm, take off vertically, go to a point, land there and wait for the disarm.

A plain MAVLink 2 ground-station script (pymavlink only): it works against any
autopilot that speaks ArduPilot-style commands (GUIDED mode, NAV_TAKEOFF with
the altitude above home, DO_REPOSITION / SET_POSITION_TARGET_*, NAV_LAND or
QLAND).  Timeouts are in *vehicle* time (HEARTBEAT-independent: the
``time_boot_ms`` of its telemetry), so it works at any simulator speed-up.

Examples::

    python gcs_scripts/takeoff_goto_land.py --connect udpin:127.0.0.1:14550 --alt 10 --north 30 --east 10
    python gcs_scripts/takeoff_goto_land.py --connect udpin:127.0.0.1:14550 --lat -35.3630 --lon 149.1655 \\
        --method global
    python gcs_scripts/takeoff_goto_land.py --connect udpout:127.0.0.1:5760 --method local --north 5

Exit status 0 when it landed within ``--tolerance`` of the target, 1 otherwise.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

# the project's option helpers (standard library only): the checkout's own, else the installed package's
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.path.isfile(os.path.join(_ROOT, "sitl", "cli.py")) and _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)
from sitl import cli  # noqa: E402

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from gcs_link import TwinWatch, wait_vehicle  # noqa: E402

mavlink = mavutil.mavlink
EARTH_A, EARTH_F = 6378137.0, 1.0 / 298.257223563
#: ArduPlane mode numbers (used when the vehicle's type gives no mode names)
PLANE_MODES = {"AUTO": 10, "RTL": 11, "LOITER": 12, "TAKEOFF": 13, "GUIDED": 15, "QHOVER": 18, "QLAND": 20}


# ---------------------------------------------------------------------- a small link helper
class Link:
    """A MAVLink connection that tracks the vehicle's clock, position and state."""

    def __init__(self, connect: str, sysid: int | None, source_system: int = 245, verbose: bool = True):
        self.m = mavutil.mavlink_connection(connect, source_system=source_system, source_component=190,
                                            autoreconnect=True)
        self.connect = connect
        self.want_sysid = sysid
        self.verbose = verbose
        self.t_ms = None            # latest vehicle time_boot_ms
        self.pos = None             # GLOBAL_POSITION_INT
        self.local = None           # LOCAL_POSITION_NED
        self.home = None            # (lat, lon, alt)
        self.armed = None
        self.mode = None
        self.landed = None
        self.vtol = None
        self._hb_sent = 0.0
        self.texts = []

    def log(self, *a):
        if self.verbose:
            print(*a, flush=True)

    def _gcs_heartbeat(self):
        now = time.monotonic()
        if now - self._hb_sent > 1.0:
            self._hb_sent = now
            self.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def _track(self, msg):
        t = msg.get_type()
        if self.want_sysid is not None and msg.get_srcSystem() != self.want_sysid:
            return
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None and t != "HEARTBEAT":
            self.t_ms = tb
        if t == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS:
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self.mode = mavutil.mode_string_v10(msg)
        elif t == "GLOBAL_POSITION_INT":
            self.pos = msg
        elif t == "LOCAL_POSITION_NED":
            self.local = msg
        elif t == "HOME_POSITION":
            self.home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        elif t == "EXTENDED_SYS_STATE":
            self.landed, self.vtol = msg.landed_state, msg.vtol_state
        elif t == "STATUSTEXT":
            self.texts.append(msg.text)
            self.log(f"  vehicle says: {msg.text}")

    def recv(self, timeout: float = 0.2):
        self._gcs_heartbeat()
        msg = self.m.recv_match(blocking=True, timeout=timeout)
        if msg is not None and msg.get_type() != "BAD_DATA":
            self._track(msg)
        return msg

    def wait_vehicle(self, timeout_s: float = 30.0):
        msg = wait_vehicle(self.m, self.connect, self.want_sysid, timeout_s, twins=TwinWatch(), log=self.log)
        self._track(msg)
        self.want_sysid = msg.get_srcSystem()
        self.log(f"vehicle {self.m.target_system}: {mavutil.mode_string_v10(msg)}, type {msg.type}")
        return msg

    def vehicle_seconds(self) -> float:
        return (self.t_ms or 0) / 1000.0

    def wait_until(self, cond, timeout_s: float, what: str):
        """Wait until ``cond()`` holds, ``timeout_s`` of vehicle time (and 1.5x + 10 s of wall time)."""
        t0 = self.vehicle_seconds()
        wall_end = time.monotonic() + 1.5 * timeout_s + 10.0
        while True:
            if cond():
                return True
            if self.vehicle_seconds() - t0 > timeout_s or time.monotonic() > wall_end:
                raise SystemExit(f"error: timed out waiting for {what}")
            self.recv(0.2)

    def command(self, cmd: int, params, timeout_s: float = 5.0, use_int: bool = False, frame: int = 0):
        """Send COMMAND_LONG (or COMMAND_INT: params[4:6] as int x, y) and return the ACK's result."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(3):
            if use_int:
                self.m.mav.command_int_send(self.m.target_system, self.m.target_component, frame, cmd, 0, 0,
                                            p[0], p[1], p[2], p[3], int(p[4]), int(p[5]), p[6])
            else:
                self.m.mav.command_long_send(self.m.target_system, self.m.target_component, cmd, attempt, *p)
            end = time.monotonic() + timeout_s / 3
            while time.monotonic() < end:
                msg = self.recv(0.2)
                if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
                    return msg.result
        return None

    def mode_number(self, name: str) -> int:
        mapping = self.m.mode_mapping() or {}
        return mapping.get(name, PLANE_MODES[name])

    def set_mode(self, name: str) -> bool:
        res = self.command(mavlink.MAV_CMD_DO_SET_MODE,
                           [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, self.mode_number(name)])
        self.log(f"mode {name}: {result_name(res)}")
        return res == mavlink.MAV_RESULT_ACCEPTED

    def request(self, msg_id: int):
        self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, [msg_id], timeout_s=3.0)


def result_name(res) -> str:
    if res is None:
        return "no answer"
    e = mavlink.enums["MAV_RESULT"].get(res)
    return e.name if e else str(res)


def ned_from_latlon(home, lat, lon):
    """North/east (m) of a point from home (flat earth with WGS-84 radii of curvature)."""
    e2 = EARTH_F * (2 - EARTH_F)
    s = math.sin(math.radians(home[0]))
    w = 1 - e2 * s * s
    m_rad = EARTH_A * (1 - e2) / w ** 1.5 + home[2]
    n_rad = EARTH_A / math.sqrt(w) + home[2]
    return (math.radians(lat - home[0]) * m_rad,
            math.radians((lon - home[1] + 180) % 360 - 180) * n_rad * math.cos(math.radians(home[0])))


def latlon_from_ned(home, north, east):
    e2 = EARTH_F * (2 - EARTH_F)
    s = math.sin(math.radians(home[0]))
    w = 1 - e2 * s * s
    m_rad = EARTH_A * (1 - e2) / w ** 1.5 + home[2]
    n_rad = EARTH_A / math.sqrt(w) + home[2]
    return (home[0] + math.degrees(north / m_rad),
            home[1] + math.degrees(east / (n_rad * math.cos(math.radians(home[0])))))


# ---------------------------------------------------------------------- the mission
def main(argv=None) -> int:
    ap = cli.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 epilog="Positions: --north/--east (m from home) or --lat/--lon (deg).",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", default="udpin:127.0.0.1:14550",
                    help="pymavlink connection string (default udpin:127.0.0.1:14550; e.g. udpout:HOST:PORT, "
                         "tcp:HOST:PORT, /dev/ttyUSB0)")
    ap.add_argument("--sysid", type=cli.number(1, 255, integer=True), default=None, help="vehicle system id (default: the first one heard)")
    ap.add_argument("--alt", type=cli.number(1.0, 500.0), default=10.0, help="take-off altitude, m above home (default 10)")
    ap.add_argument("--goto-alt", type=cli.number(0.0, 10000.0), default=None, help="altitude of the goto, m above home (default --alt)")
    ap.add_argument("--north", type=cli.number(*cli.DISTANCE_M), default=0.0, help="target north of home, m")
    ap.add_argument("--east", type=cli.number(*cli.DISTANCE_M), default=0.0, help="target east of home, m")
    ap.add_argument("--lat", type=cli.number(-90.0, 90.0), default=None, help="target latitude, deg (with --lon; overrides N/E)")
    ap.add_argument("--lon", type=cli.number(-180.0, 180.0), default=None, help="target longitude, deg")
    ap.add_argument("--method", choices=("reposition", "local", "global"), default="reposition",
                    help="how to go there: DO_REPOSITION (COMMAND_INT, default), SET_POSITION_TARGET_LOCAL_NED "
                         "or SET_POSITION_TARGET_GLOBAL_INT (streamed at --rate)")
    ap.add_argument("--speed", type=cli.number(hi=100.0, above=0.0), default=None, help="ground speed for the goto, m/s (default: vehicle's)")
    ap.add_argument("--rate", type=cli.number(0.1, 100.0), default=4.0, help="setpoint stream rate for local/global, Hz (default 4)")
    ap.add_argument("--tolerance", type=cli.number(hi=1000.0, above=0.0), default=1.0, help="arrival/landing tolerance, m (default 1)")
    ap.add_argument("--timeout", type=cli.number(hi=1e6, above=0.0), default=120.0, help="timeout of each phase, vehicle seconds (default 120)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    if (args.lat is None) != (args.lon is None):
        ap.error("give both --lat and --lon")
    goto_alt = args.alt if args.goto_alt is None else args.goto_alt

    link = Link(args.connect, args.sysid, verbose=not args.quiet)
    link.wait_vehicle()
    link.request(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    link.wait_until(lambda: link.pos is not None, 10.0, "position")
    if link.home is None:
        link.wait_until(lambda: link.home is not None, 10.0, "HOME_POSITION")
    home = link.home
    if args.lat is not None:
        tn, te = ned_from_latlon(home, args.lat, args.lon)
        tlat, tlon = args.lat, args.lon
    else:
        tn, te = args.north, args.east
        tlat, tlon = latlon_from_ned(home, tn, te)
    link.log(f"home {home[0]:.7f},{home[1]:.7f},{home[2]:.1f} m; target N {tn:.2f} m E {te:.2f} m "
             f"({tlat:.7f},{tlon:.7f}) at {goto_alt:.1f} m")

    def here():
        if link.local is not None:
            return link.local.x, link.local.y, -link.local.z
        n, e = ned_from_latlon(home, link.pos.lat * 1e-7, link.pos.lon * 1e-7)
        return n, e, link.pos.relative_alt * 1e-3

    # 1. GUIDED, arm (retrying while pre-arm checks fail), take off
    link.set_mode("GUIDED")
    t_arm = time.monotonic()
    while True:
        res = link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
        link.log(f"arm: {result_name(res)}")
        if res == mavlink.MAV_RESULT_ACCEPTED:
            break
        if time.monotonic() - t_arm > 20.0:
            return 1
        time.sleep(1.0)
    res = link.command(mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, float("nan"), float("nan"), float("nan"), args.alt])
    if res == mavlink.MAV_RESULT_UNSUPPORTED:
        res = link.command(mavlink.MAV_CMD_NAV_VTOL_TAKEOFF, [0, 0, 0, float("nan"), float("nan"), float("nan"),
                                                               args.alt])
    link.log(f"take-off to {args.alt:.1f} m: {result_name(res)}")
    if res != mavlink.MAV_RESULT_ACCEPTED:
        return 1
    link.wait_until(lambda: link.pos is not None and link.pos.relative_alt * 1e-3 > args.alt - 0.5,
                    args.timeout, "take-off altitude")
    link.log(f"at {link.pos.relative_alt * 1e-3:.1f} m after {link.vehicle_seconds():.1f} s")

    # 2. goto
    link.set_mode("GUIDED")
    period = 1.0 / max(args.rate, 0.1)
    last_sent = [-1e9]

    def send_setpoint():
        if args.method == "reposition" or time.monotonic() - last_sent[0] < period:
            return
        last_sent[0] = time.monotonic()
        if args.method == "local":
            link.m.mav.set_position_target_local_ned_send(
                link.t_ms or 0, link.m.target_system, link.m.target_component, mavlink.MAV_FRAME_LOCAL_NED,
                0b110111111000, tn, te, -goto_alt, 0, 0, 0, 0, 0, 0, 0, 0)
        else:
            link.m.mav.set_position_target_global_int_send(
                link.t_ms or 0, link.m.target_system, link.m.target_component,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000, int(round(tlat * 1e7)),
                int(round(tlon * 1e7)), goto_alt, 0, 0, 0, 0, 0, 0, 0, 0)

    if args.speed is not None:
        link.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, [1, args.speed, -1])
    if args.method == "reposition":
        res = link.command(mavlink.MAV_CMD_DO_REPOSITION,
                           [args.speed or -1, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, float("nan"),
                            int(round(tlat * 1e7)), int(round(tlon * 1e7)), goto_alt],
                           use_int=True, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        link.log(f"reposition: {result_name(res)}")
        if res != mavlink.MAV_RESULT_ACCEPTED:
            return 1
    settled = [None]

    def arrived():
        send_setpoint()
        if link.pos is None:
            return False
        n, e, alt = here()
        gs = math.hypot(link.pos.vx, link.pos.vy) / 100.0
        ok = math.hypot(n - tn, e - te) < args.tolerance and abs(alt - goto_alt) < args.tolerance and gs < 0.5
        if not ok:
            settled[0] = None
            return False
        if settled[0] is None:
            settled[0] = link.vehicle_seconds()
        return link.vehicle_seconds() - settled[0] > 2.0

    link.wait_until(arrived, args.timeout, "arrival at the target")
    n, e, alt = here()
    link.log(f"arrived: N {n:.2f} E {e:.2f} alt {alt:.2f} m (error {math.hypot(n - tn, e - te):.2f} m)")

    # 3. land and wait for the disarm
    res = link.command(mavlink.MAV_CMD_NAV_LAND, [0, 0, 0, float("nan"), float("nan"), float("nan"), 0])
    link.log(f"land: {result_name(res)}")
    if res != mavlink.MAV_RESULT_ACCEPTED:
        if not link.set_mode("QLAND"):
            return 1
    link.wait_until(lambda: link.armed is False, args.timeout, "touchdown and disarm")
    if link.landed is not None:
        link.wait_until(lambda: link.landed == mavlink.MAV_LANDED_STATE_ON_GROUND, 10.0, "landed state")
    for _ in range(10):
        link.recv(0.1)
    n, e, alt = here()
    err = math.hypot(n - tn, e - te)
    link.log(f"landed and disarmed at N {n:.2f} E {e:.2f} m, {err:.2f} m from the target")
    return 0 if err <= args.tolerance else 1


if __name__ == "__main__":
    sys.exit(main())
