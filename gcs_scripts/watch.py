#!/usr/bin/env python3
"""Print a vehicle's telemetry: one status line a second, STATUSTEXTs as they come.

pymavlink only; works with any MAVLink autopilot.  ``--messages`` also prints
chosen messages in full, ``--rate MSG=HZ`` asks the vehicle for a stream rate
(MAV_CMD_SET_MESSAGE_INTERVAL) and ``--seconds`` stops after a while.

Examples::

    python gcs_scripts/watch.py --connect udpin:127.0.0.1:14550
    python gcs_scripts/watch.py --connect udpout:127.0.0.1:5760 --messages ATTITUDE --rate ATTITUDE=2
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

from gcs_link import EMULATOR_HINT, TwinWatch, send_gcs_heartbeat  # noqa: E402

mavlink = mavutil.mavlink


def enum_name(enum: str, value, prefix: str) -> str:
    e = mavlink.enums.get(enum, {}).get(value)
    return e.name[len(prefix):] if e is not None and e.name.startswith(prefix) else str(value)


def main(argv=None) -> int:
    ap = cli.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", default="udpin:127.0.0.1:14550",
                    help="pymavlink connection string (default udpin:127.0.0.1:14550)")
    ap.add_argument("--sysid", type=cli.number(1, 255, integer=True), default=None, help="only this system id")
    ap.add_argument("--interval", type=cli.number(hi=3600.0, above=0.0), default=1.0, help="seconds between status lines (default 1)")
    ap.add_argument("--seconds", type=cli.number(above=0.0), default=None, help="stop after this many wall seconds")
    ap.add_argument("--messages", default="", help="comma-separated message types to print in full")
    ap.add_argument("--rate", action="append", default=[], metavar="MSG=HZ",
                    help="request a stream rate (repeatable; HZ 0 = default, -1 = off)")
    args = ap.parse_args(argv)

    full = {s.strip().upper() for s in args.messages.split(",") if s.strip()}
    m = mavutil.mavlink_connection(args.connect, source_system=248, source_component=190)
    TwinWatch().attach(m)
    end = None if args.seconds is None else time.monotonic() + args.seconds
    print(f"waiting for a vehicle on {args.connect} ...", flush=True)
    t_start = last_told = time.monotonic()
    last_line = 0.0
    last_rx = None                  # wall time of the last message from a vehicle
    fresh = False                   # a vehicle message since the last status line
    st = {}
    counts: dict[str, int] = {}
    requested = False
    while end is None or time.monotonic() < end:
        now = time.monotonic()
        send_gcs_heartbeat(m)
        msg = m.recv_match(blocking=True, timeout=0.2)
        if msg is not None and msg.get_type() != "BAD_DATA" and \
                (args.sysid is None or msg.get_srcSystem() == args.sysid):
            t = msg.get_type()
            last_rx, fresh = now, True
            counts[t] = counts.get(t, 0) + 1
            if t == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS:
                st["mode"] = mavutil.mode_string_v10(msg)
                st["armed"] = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                st["sys"] = msg.get_srcSystem()
                if not requested and args.rate:
                    requested = True
                    for item in args.rate:
                        name, _, hz = item.partition("=")
                        mid = getattr(mavlink, "MAVLINK_MSG_ID_" + name.strip().upper(), None)
                        if mid is None:
                            print(f"unknown message {name}", file=sys.stderr)
                            continue
                        hz = float(hz)
                        us = hz if hz <= 0 else 1e6 / hz
                        m.mav.command_long_send(msg.get_srcSystem(), msg.get_srcComponent(),
                                                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, us, 0, 0, 0, 0, 0)
            elif t == "GLOBAL_POSITION_INT":
                st["pos"] = (msg.lat * 1e-7, msg.lon * 1e-7, msg.relative_alt * 1e-3, msg.time_boot_ms / 1000.0)
            elif t == "LOCAL_POSITION_NED":
                st["ned"] = (msg.x, msg.y, msg.z)
            elif t == "ATTITUDE":
                st["att"] = tuple(math.degrees(a) for a in (msg.roll, msg.pitch, msg.yaw))
            elif t == "VFR_HUD":
                st["hud"] = (msg.airspeed, msg.groundspeed, msg.throttle, msg.climb)
            elif t == "SYS_STATUS":
                st["batt"] = (msg.voltage_battery / 1000.0, msg.battery_remaining)
            elif t == "EXTENDED_SYS_STATE":
                st["ext"] = (enum_name("MAV_VTOL_STATE", msg.vtol_state, "MAV_VTOL_STATE_"),
                             enum_name("MAV_LANDED_STATE", msg.landed_state, "MAV_LANDED_STATE_"))
            elif t == "STATUSTEXT":
                print(f"[{enum_name('MAV_SEVERITY', msg.severity, 'MAV_SEVERITY_')}] {msg.text}", flush=True)
            elif t == "COMMAND_ACK":
                print(f"ACK {enum_name('MAV_CMD', msg.command, 'MAV_CMD_')}: "
                      f"{enum_name('MAV_RESULT', msg.result, 'MAV_RESULT_')}", flush=True)
            if t in full:
                print(msg, flush=True)
        # say why nothing comes rather than repeat old numbers
        quiet = now - (last_rx if last_rx is not None else t_start)
        if quiet >= 5.0 and now - last_told >= 5.0:
            last_told = now
            if last_rx is None:
                print(f"still waiting for a vehicle on {args.connect} ({quiet:.0f} s): {EMULATOR_HINT}", flush=True)
            else:
                print(f"no telemetry for {quiet:.0f} s on {args.connect}: the vehicle stopped, or another program "
                      f"now receives this port (two programs cannot share one udpin port: give each its own "
                      f"--out port on the emulator)", flush=True)
        if now - last_line >= args.interval and st and fresh:
            last_line, fresh = now, False
            parts = [f"sys {st.get('sys', '?')}", f"{st.get('mode', '?'):8s}",
                     "ARMED" if st.get("armed") else "disarmed"]
            if "ext" in st:
                parts.append("/".join(st["ext"]))
            if "pos" in st:
                la, lo, rel, tb = st["pos"]
                parts.insert(0, f"t {tb:8.2f}")
                parts.append(f"{la:.7f},{lo:.7f} rel {rel:6.2f} m")
            if "ned" in st:
                parts.append("NED " + " ".join(f"{v:7.2f}" for v in st["ned"]))
            if "att" in st:
                parts.append("RPY " + " ".join(f"{v:6.1f}" for v in st["att"]))
            if "hud" in st:
                parts.append(f"as {st['hud'][0]:4.1f} gs {st['hud'][1]:4.1f} thr {st['hud'][2]:3d}%")
            if "batt" in st:
                parts.append(f"{st['batt'][0]:5.2f} V {st['batt'][1]:3d}%")
            print(" | ".join(parts), flush=True)
    print("messages received: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())), flush=True)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(0)
