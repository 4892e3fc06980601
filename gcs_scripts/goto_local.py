#!/usr/bin/env python3
"""Fly an airborne vehicle to a local NED point by streaming SET_POSITION_TARGET_LOCAL_NED.

pymavlink only.  The vehicle must be flying; the script switches it to GUIDED
(unless ``--no-guided``), streams the setpoint at ``--rate`` Hz (PX4's offboard
mode wants > 2 Hz) until the vehicle is within ``--tolerance`` and slow for
2 s, and exits 0 (1 on timeout).  Frames: ``LOCAL_NED`` (north/east/down from
the local origin, which is home on ArduPilot-style autopilots) or, with
``--offset``, ``LOCAL_OFFSET_NED`` (relative to where the vehicle is now).
``--velocity VN,VE,VD`` streams a velocity setpoint instead (for ``--seconds``).
``--no-wait`` sends the setpoint for a moment and only checks the vehicle's
POSITION_TARGET_LOCAL_NED feedback.

Examples::

    python gcs_scripts/goto_local.py --connect udpin:127.0.0.1:14550 --north 20 --east -5 --alt 12
    python gcs_scripts/goto_local.py --connect udpin:127.0.0.1:14550 --offset --north 3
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

from gcs_link import TwinWatch, send_gcs_heartbeat, wait_vehicle  # noqa: E402

mavlink = mavutil.mavlink
POSITION_ONLY = 0b110111111000
VELOCITY_ONLY = 0b110111000111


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
    ap = cli.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", default="udpin:127.0.0.1:14550", help="pymavlink connection string")
    ap.add_argument("--sysid", type=cli.number(1, 255, integer=True), default=None, help="vehicle system id (default: first heard)")
    ap.add_argument("--north", type=cli.number(*cli.DISTANCE_M), default=0.0, help="north, m")
    ap.add_argument("--east", type=cli.number(*cli.DISTANCE_M), default=0.0, help="east, m")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--down", type=cli.number(*cli.DOWN_M), default=None, help="down, m (LOCAL_NED: negative is up)")
    g.add_argument("--alt", type=cli.number(-cli.DOWN_M[1], -cli.DOWN_M[0]), default=None, help="altitude above the origin, m (= -down)")
    ap.add_argument("--offset", action="store_true", help="LOCAL_OFFSET_NED: relative to the vehicle")
    ap.add_argument("--velocity", type=cli.vector(3, "--velocity", "VN,VE,VD", (-100.0, 100.0), "m/s"), default=None, metavar="VN,VE,VD", help="stream a velocity setpoint instead (m/s)")
    ap.add_argument("--seconds", type=cli.number(hi=1e6, above=0.0), default=5.0, help="how long to stream a velocity setpoint (default 5)")
    ap.add_argument("--rate", type=cli.number(0.1, 100.0), default=4.0, help="setpoint rate, Hz (default 4)")
    ap.add_argument("--tolerance", type=cli.number(hi=1000.0, above=0.0), default=1.0, help="arrival tolerance, m (default 1)")
    ap.add_argument("--timeout", type=cli.number(hi=1e6, above=0.0), default=120.0, help="timeout, vehicle seconds (default 120)")
    ap.add_argument("--no-guided", action="store_true", help="do not switch to GUIDED first")
    ap.add_argument("--no-wait", action="store_true", help="only check the POSITION_TARGET_LOCAL_NED feedback")
    args = ap.parse_args(argv)

    m = mavutil.mavlink_connection(args.connect, source_system=246, source_component=190)
    hb = wait_vehicle(m, args.connect, args.sysid, twins=TwinWatch())
    print(f"vehicle {m.target_system}: {mavutil.mode_string_v10(hb)}", flush=True)
    if not args.no_guided:
        mapping = m.mode_mapping() or {}
        res = command(m, mavlink.MAV_CMD_DO_SET_MODE, [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                       mapping.get("GUIDED", 15)])
        print(f"GUIDED: {'accepted' if res == mavlink.MAV_RESULT_ACCEPTED else res}", flush=True)

    # where are we (for the offset frame and the arrival test)
    local = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=10)
    if local is None:
        raise SystemExit("error: no LOCAL_POSITION_NED")
    frame = mavlink.MAV_FRAME_LOCAL_OFFSET_NED if args.offset else mavlink.MAV_FRAME_LOCAL_NED
    if args.alt is not None:
        down = -args.alt
    elif args.down is not None:
        down = args.down
    else:
        down = 0.0 if args.offset else local.z
    target = (args.north, args.east, down)
    if args.offset:
        target_abs = (local.x + args.north, local.y + args.east, local.z + down)
    else:
        target_abs = target
    vel = args.velocity

    period = 1.0 / max(args.rate, 0.1)
    t_last = -1e9
    t0_ms = local.time_boot_ms
    wall_end = time.monotonic() + 1.5 * args.timeout + 10.0
    settled = None
    echo_ok = False
    while True:
        now = time.monotonic()
        if now - t_last >= period:
            t_last = now
            if vel is not None:
                m.mav.set_position_target_local_ned_send(0, m.target_system, m.target_component,
                                                         mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, 0, 0, 0,
                                                         vel[0], vel[1], vel[2], 0, 0, 0, 0, 0)
            else:
                m.mav.set_position_target_local_ned_send(0, m.target_system, m.target_component, frame,
                                                         POSITION_ONLY, *target, 0, 0, 0, 0, 0, 0, 0, 0)
                if args.offset:       # an offset is sent once, then held as an absolute target
                    frame, target = mavlink.MAV_FRAME_LOCAL_NED, target_abs
        send_gcs_heartbeat(m)
        msg = m.recv_match(blocking=True, timeout=0.1)
        if now > wall_end:
            print("error: timed out (wall clock)", file=sys.stderr)
            return 1
        if msg is None:
            continue
        t = msg.get_type()
        if t == "STATUSTEXT":
            print(f"  vehicle says: {msg.text}", flush=True)
        elif t == "POSITION_TARGET_LOCAL_NED" and vel is None:
            err = math.dist((msg.x, msg.y, msg.z), target_abs)
            if err < 0.05 and not echo_ok:
                echo_ok = True
                print(f"target acknowledged: N {msg.x:.2f} E {msg.y:.2f} D {msg.z:.2f}", flush=True)
                if args.no_wait:
                    return 0
        elif t == "LOCAL_POSITION_NED":
            elapsed = (msg.time_boot_ms - t0_ms) / 1000.0
            if vel is not None:
                if elapsed > args.seconds:
                    print(f"velocity setpoint streamed for {elapsed:.1f} s; at N {msg.x:.2f} E {msg.y:.2f} "
                          f"D {msg.z:.2f}", flush=True)
                    return 0
                continue
            if args.no_wait:
                if elapsed > 5.0:
                    print("error: no matching POSITION_TARGET_LOCAL_NED", file=sys.stderr)
                    return 1
                continue
            d = math.dist((msg.x, msg.y, msg.z), target_abs)
            slow = math.sqrt(msg.vx ** 2 + msg.vy ** 2 + msg.vz ** 2) < 0.5
            if d < args.tolerance and slow:
                settled = settled if settled is not None else msg.time_boot_ms
                if msg.time_boot_ms - settled > 2000:
                    print(f"arrived: N {msg.x:.2f} E {msg.y:.2f} D {msg.z:.2f} ({d:.2f} m from the target)",
                          flush=True)
                    return 0
            else:
                settled = None
            if elapsed > args.timeout:
                print(f"error: not there after {elapsed:.0f} s ({d:.1f} m away)", file=sys.stderr)
                return 1


if __name__ == "__main__":
    sys.exit(main())
