#!/usr/bin/env python3
"""Fly an airborne vehicle to a latitude/longitude/altitude by streaming SET_POSITION_TARGET_GLOBAL_INT.

pymavlink only.  The vehicle must be flying; the script switches it to GUIDED
(unless ``--no-guided``), streams the setpoint at ``--rate`` Hz until the
vehicle is within ``--tolerance`` (horizontal and vertical) and slow for 2 s,
and exits 0 (1 on timeout).  ``--frame``: ``relative`` (altitude above home,
``GLOBAL_RELATIVE_ALT_INT``, default), ``amsl`` (``GLOBAL_INT``) or
``terrain`` (``GLOBAL_TERRAIN_ALT_INT``).  ``--north/--east`` give the point as
an offset from home instead of ``--lat/--lon``.  ``--no-wait`` only checks the
vehicle's POSITION_TARGET_GLOBAL_INT feedback.

Examples::

    python gcs_scripts/goto_global.py --connect udpin:127.0.0.1:14550 --lat -35.36300 --lon 149.16550 --alt 15
    python gcs_scripts/goto_global.py --connect udpin:127.0.0.1:14550 --north 25 --east 0 --alt 10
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
EARTH_A, EARTH_F = 6378137.0, 1.0 / 298.257223563
FRAMES = {"relative": mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, "amsl": mavlink.MAV_FRAME_GLOBAL_INT,
          "terrain": mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}


def radii(lat0, alt0):
    e2 = EARTH_F * (2 - EARTH_F)
    s = math.sin(math.radians(lat0))
    w = 1 - e2 * s * s
    return EARTH_A * (1 - e2) / w ** 1.5 + alt0, (EARTH_A / math.sqrt(w) + alt0) * math.cos(math.radians(lat0))


def offset_m(lat0, lon0, alt0, lat, lon):
    """North/east distance (m) between two nearby points."""
    m_lat, m_lon = radii(lat0, alt0)
    return math.radians(lat - lat0) * m_lat, math.radians((lon - lon0 + 180) % 360 - 180) * m_lon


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
    ap.add_argument("--lat", type=cli.number(-90.0, 90.0), default=None, help="latitude, deg")
    ap.add_argument("--lon", type=cli.number(-180.0, 180.0), default=None, help="longitude, deg")
    ap.add_argument("--north", type=cli.number(*cli.DISTANCE_M), default=None, help="instead of --lat: m north of home")
    ap.add_argument("--east", type=cli.number(*cli.DISTANCE_M), default=None, help="instead of --lon: m east of home")
    ap.add_argument("--alt", type=cli.number(-500.0, 10000.0), required=True, help="altitude, m (meaning set by --frame)")
    ap.add_argument("--frame", choices=tuple(FRAMES), default="relative",
                    help="altitude reference: relative to home (default), amsl, terrain")
    ap.add_argument("--rate", type=cli.number(0.1, 100.0), default=4.0, help="setpoint rate, Hz (default 4)")
    ap.add_argument("--tolerance", type=cli.number(hi=1000.0, above=0.0), default=1.0, help="arrival tolerance, m (default 1)")
    ap.add_argument("--timeout", type=cli.number(hi=1e6, above=0.0), default=120.0, help="timeout, vehicle seconds (default 120)")
    ap.add_argument("--no-guided", action="store_true", help="do not switch to GUIDED first")
    ap.add_argument("--no-wait", action="store_true", help="only check the POSITION_TARGET_GLOBAL_INT feedback")
    args = ap.parse_args(argv)

    m = mavutil.mavlink_connection(args.connect, source_system=247, source_component=190)
    hb = wait_vehicle(m, args.connect, args.sysid, twins=TwinWatch())
    print(f"vehicle {m.target_system}: {mavutil.mode_string_v10(hb)}", flush=True)
    m.mav.command_long_send(m.target_system, m.target_component, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                            mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
    home = m.recv_match(type="HOME_POSITION", blocking=True, timeout=10)
    if home is None:
        raise SystemExit("error: no HOME_POSITION")
    h = (home.latitude * 1e-7, home.longitude * 1e-7, home.altitude * 1e-3)
    if args.lat is not None and args.lon is not None:
        lat, lon = args.lat, args.lon
    elif args.north is not None or args.east is not None:
        m_lat, m_lon = radii(h[0], h[2])
        lat = h[0] + math.degrees((args.north or 0.0) / m_lat)
        lon = h[1] + math.degrees((args.east or 0.0) / m_lon)
    else:
        ap.error("give --lat and --lon, or --north/--east")
    frame = FRAMES[args.frame]
    alt_amsl = args.alt + (h[2] if args.frame != "amsl" else 0.0)   # flat ground at home altitude
    print(f"target {lat:.7f},{lon:.7f} alt {args.alt:.1f} m ({args.frame}); home {h[0]:.7f},{h[1]:.7f},{h[2]:.1f}",
          flush=True)
    if not args.no_guided:
        mapping = m.mode_mapping() or {}
        res = command(m, mavlink.MAV_CMD_DO_SET_MODE, [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                       mapping.get("GUIDED", 15)])
        print(f"GUIDED: {'accepted' if res == mavlink.MAV_RESULT_ACCEPTED else res}", flush=True)

    period = 1.0 / max(args.rate, 0.1)
    t_last = -1e9
    t0_ms = None
    settled = None
    wall_end = time.monotonic() + 1.5 * args.timeout + 10.0
    lat_i, lon_i = int(round(lat * 1e7)), int(round(lon * 1e7))
    while True:
        now = time.monotonic()
        if now - t_last >= period:
            t_last = now
            m.mav.set_position_target_global_int_send(0, m.target_system, m.target_component, frame, POSITION_ONLY,
                                                      lat_i, lon_i, args.alt, 0, 0, 0, 0, 0, 0, 0, 0)
        send_gcs_heartbeat(m)
        if now > wall_end:
            print("error: timed out (wall clock)", file=sys.stderr)
            return 1
        msg = m.recv_match(blocking=True, timeout=0.1)
        if msg is None:
            continue
        t = msg.get_type()
        if t == "STATUSTEXT":
            print(f"  vehicle says: {msg.text}", flush=True)
        elif t == "POSITION_TARGET_GLOBAL_INT" and args.no_wait:
            dn, de = offset_m(lat, lon, h[2], msg.lat_int * 1e-7, msg.lon_int * 1e-7)
            if math.hypot(dn, de) < 0.05 and abs(msg.alt - alt_amsl) < 0.05:
                print(f"target acknowledged: {msg.lat_int * 1e-7:.7f},{msg.lon_int * 1e-7:.7f} alt {msg.alt:.2f} m AMSL",
                      flush=True)
                return 0
        elif t == "GLOBAL_POSITION_INT":
            t0_ms = msg.time_boot_ms if t0_ms is None else t0_ms
            elapsed = (msg.time_boot_ms - t0_ms) / 1000.0
            if args.no_wait:
                if elapsed > 5.0:
                    print("error: no matching POSITION_TARGET_GLOBAL_INT", file=sys.stderr)
                    return 1
                continue
            dn, de = offset_m(lat, lon, h[2], msg.lat * 1e-7, msg.lon * 1e-7)
            dh = math.hypot(dn, de)
            dv = msg.alt * 1e-3 - alt_amsl
            slow = math.sqrt(msg.vx ** 2 + msg.vy ** 2 + msg.vz ** 2) / 100.0 < 0.5
            if dh < args.tolerance and abs(dv) < args.tolerance and slow:
                settled = settled if settled is not None else msg.time_boot_ms
                if msg.time_boot_ms - settled > 2000:
                    print(f"arrived: {dh:.2f} m horizontally, {dv:+.2f} m vertically from the target", flush=True)
                    return 0
            else:
                settled = None
            if elapsed > args.timeout:
                print(f"error: not there after {elapsed:.0f} s ({dh:.1f} m away)", file=sys.stderr)
                return 1


if __name__ == "__main__":
    sys.exit(main())
