#!/usr/bin/env python3
"""Upload a QGC WPL 110 waypoint file and fly it in AUTO.

pymavlink only.  Reads a standard ``QGC WPL 110`` file (what QGroundControl,
Mission Planner and MAVProxy's ``wp save`` write: one tab-separated line per item,
``seq current frame command p1 p2 p3 p4 x y z autocontinue``, item 0 is home),
uploads it with the MAVLink mission protocol (answering the vehicle's
MISSION_REQUEST_INT / MISSION_REQUEST), then - unless ``--upload-only`` - arms,
switches to AUTO and prints the progress (MISSION_CURRENT, MISSION_ITEM_REACHED)
until the vehicle has reached the last item and, if the mission lands, disarmed.
Exits 0 on success, 1 on a refusal or a timeout.

Examples::

    python gcs_scripts/fly_mission.py --connect udpin:127.0.0.1:14550 --file mission.waypoints
    python gcs_scripts/fly_mission.py --file mission.waypoints --upload-only
"""
from __future__ import annotations

import argparse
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

from gcs_link import TwinWatch, send_gcs_heartbeat, wait_vehicle  # noqa: E402

mavlink = mavutil.mavlink
_GLOBAL = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
           mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
           mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
_LANDS = (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_VTOL_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)


def read_wpl(path: str) -> list[tuple]:
    """The items of a QGC WPL 110 file: (seq, current, frame, command, p1..p4, x, y, z, autocontinue)."""
    try:
        lines = open(path).read().splitlines()
    except OSError as exc:
        raise SystemExit(f"error: cannot read {path}: {exc.strerror or exc}")
    if not lines or not lines[0].startswith("QGC WPL 110"):
        raise SystemExit(f"error: {path}:1: expected the header 'QGC WPL 110'")
    items = []
    for k, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        f = line.split()
        if len(f) != 12:
            raise SystemExit(f"error: {path}:{k}: expected 12 fields, got {len(f)}")
        try:
            seq, cur, frame, cmd = (int(v) for v in f[0:4])
            p = [float(v) for v in f[4:11]]
            auto = int(float(f[11]))
        except ValueError as exc:
            raise SystemExit(f"error: {path}:{k}: {exc}")
        if seq != len(items):
            raise SystemExit(f"error: {path}:{k}: sequence number {seq}, expected {len(items)}")
        items.append((seq, cur, frame, cmd, *p, auto))
    if not items:
        raise SystemExit(f"error: {path}: no items")
    return items


def send_item(m, it, as_int: bool):
    seq, cur, frame, cmd, p1, p2, p3, p4, x, y, z, auto = it
    if as_int:
        ifr = {mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
               mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
               mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}.get(frame, frame)
        xi, yi = (int(round(x * 1e7)), int(round(y * 1e7))) if frame in _GLOBAL else (int(x), int(y))
        m.mav.mission_item_int_send(m.target_system, m.target_component, seq, ifr, cmd, cur, auto, p1, p2, p3, p4,
                                    xi, yi, z)
    else:
        m.mav.mission_item_send(m.target_system, m.target_component, seq, frame, cmd, cur, auto, p1, p2, p3, p4,
                                x, y, z)


def upload(m, items, timeout_s: float) -> bool:
    """The mission protocol's upload; True when the vehicle ACKs it ACCEPTED."""
    for attempt in range(3):
        m.mav.mission_count_send(m.target_system, m.target_component, len(items))
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            send_gcs_heartbeat(m)
            msg = m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "STATUSTEXT"],
                               blocking=True, timeout=0.2)
            if msg is None:
                continue
            t = msg.get_type()
            if t == "STATUSTEXT":
                print(f"  vehicle says: {msg.text}", flush=True)
            elif t == "MISSION_ACK":
                if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                    return True
                name = mavlink.enums["MAV_MISSION_RESULT"].get(msg.type)
                print(f"error: mission refused: {name.name if name else msg.type}", file=sys.stderr)
                return False
            elif 0 <= msg.seq < len(items):
                send_item(m, items[msg.seq], t == "MISSION_REQUEST_INT")
                end = time.monotonic() + timeout_s
        print(f"  no answer to the upload, trying again ({attempt + 1})", flush=True)
    return False


def command(m, cmd, params, timeout_s=3.0):
    p = list(params) + [0.0] * (7 - len(params))
    for attempt in range(3):
        m.mav.command_long_send(m.target_system, m.target_component, cmd, attempt, *p)
        end = time.monotonic() + timeout_s / 3
        while time.monotonic() < end:
            msg = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
            if msg is not None and msg.command == cmd:
                return msg.result
    return None


def main(argv=None) -> int:
    ap = cli.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--connect", default="udpin:127.0.0.1:14550", help="pymavlink connection string")
    ap.add_argument("--sysid", type=cli.number(1, 255, integer=True), default=None, help="vehicle system id (default: first heard)")
    ap.add_argument("--file", type=cli.input_file, required=True, help="QGC WPL 110 waypoint file")
    ap.add_argument("--upload-only", action="store_true", help="upload, do not arm or fly")
    ap.add_argument("--timeout", type=cli.number(hi=1e6, above=0.0), default=600.0, help="flight timeout, vehicle seconds (default 600)")
    args = ap.parse_args(argv)
    items = read_wpl(args.file)

    m = mavutil.mavlink_connection(args.connect, source_system=255, source_component=190)
    hb = wait_vehicle(m, args.connect, args.sysid, twins=TwinWatch())
    print(f"vehicle {m.target_system}: uploading {len(items)} items from {args.file}", flush=True)
    if not upload(m, items, 3.0):
        return 1
    print("mission accepted", flush=True)
    if args.upload_only:
        return 0
    if not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
        res = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
        if res != mavlink.MAV_RESULT_ACCEPTED:
            print(f"error: arming refused ({res})", file=sys.stderr)
            return 1
        print("armed", flush=True)
    mode = (m.mode_mapping() or {}).get("AUTO", 10)
    res = command(m, mavlink.MAV_CMD_DO_SET_MODE, [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode])
    if res != mavlink.MAV_RESULT_ACCEPTED:
        print(f"error: AUTO refused ({res})", file=sys.stderr)
        return 1
    print("AUTO", flush=True)
    last = items[-1]
    lands = last[3] in _LANDS
    reached, t0_ms, current = set(), None, None
    while True:
        send_gcs_heartbeat(m)
        msg = m.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        t = msg.get_type()
        if t == "STATUSTEXT":
            print(f"  vehicle says: {msg.text}", flush=True)
        elif t == "MISSION_CURRENT" and msg.seq != current:
            current = msg.seq
            print(f"  current item {current}", flush=True)
        elif t == "MISSION_ITEM_REACHED" and msg.seq not in reached:
            reached.add(msg.seq)
            print(f"  reached item {msg.seq}", flush=True)
        elif t == "HEARTBEAT" and msg.get_srcSystem() == m.target_system and msg.autopilot != \
                mavlink.MAV_AUTOPILOT_INVALID:
            disarmed = not msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            if last[0] in reached and (disarmed or not lands):
                print(f"mission done{' and landed' if lands else ''}", flush=True)
                return 0
        elif t == "SYSTEM_TIME":
            t0_ms = msg.time_boot_ms if t0_ms is None else t0_ms
            if (msg.time_boot_ms - t0_ms) / 1000.0 > args.timeout:
                print(f"error: mission not done after {args.timeout:.0f} s", file=sys.stderr)
                return 1


if __name__ == "__main__":
    sys.exit(main())
