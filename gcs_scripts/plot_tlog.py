#!/usr/bin/env python3
"""Plot a flight from a MAVLink telemetry log (.tlog) to a PNG.

pymavlink and matplotlib only.  Panels: the ground track (north/east of the
first position, from GLOBAL_POSITION_INT), altitude above home and climb rate,
attitude (ATTITUDE), air and ground speed (VFR_HUD) and battery voltage
(SYS_STATUS), with the flight modes (HEARTBEAT) shaded along the time axis.
Time is the vehicle's ``time_boot_ms``.

Example::

    python gcs_scripts/plot_tlog.py runs/sitl/20250101-120000/flight.tlog --out flight.png
"""
from __future__ import annotations

import argparse
import math
import os
import sys

# the project's option helpers (standard library only): the checkout's own, else the installed package's
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.path.isfile(os.path.join(_ROOT, "sitl", "cli.py")) and _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)
from sitl import cli  # noqa: E402

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402


def read(path: str, sysid: int | None):
    m = mavutil.mavlink_connection(path, robust_parsing=True)
    d = {k: [] for k in ("pos", "att", "hud", "batt", "mode", "target")}
    want = sysid
    t_last = 0.0
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        t = msg.get_type()
        if t == "BAD_DATA":
            continue
        if t == "HEARTBEAT":
            if msg.type == mavutil.mavlink.MAV_TYPE_GCS or msg.autopilot == mavutil.mavlink.MAV_AUTOPILOT_INVALID:
                continue
            if want is None:
                want = msg.get_srcSystem()
            if msg.get_srcSystem() == want:
                armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                d["mode"].append((t_last, mavutil.mode_string_v10(msg), armed))
            continue
        if want is not None and msg.get_srcSystem() != want:
            continue
        tb = getattr(msg, "time_boot_ms", None)
        if tb is None:
            if t == "VFR_HUD":
                d["hud"].append((t_last, msg.airspeed, msg.groundspeed, msg.throttle))
            elif t == "SYS_STATUS":
                d["batt"].append((t_last, msg.voltage_battery / 1000.0))
            continue
        ts = tb / 1000.0
        t_last = ts
        if t == "GLOBAL_POSITION_INT":
            d["pos"].append((ts, msg.lat * 1e-7, msg.lon * 1e-7, msg.relative_alt * 1e-3, -msg.vz / 100.0))
        elif t == "ATTITUDE":
            d["att"].append((ts, math.degrees(msg.roll), math.degrees(msg.pitch), math.degrees(msg.yaw)))
        elif t == "POSITION_TARGET_GLOBAL_INT":
            d["target"].append((ts, msg.lat_int * 1e-7, msg.lon_int * 1e-7))
    return d


def main(argv=None) -> int:
    ap = cli.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tlog", type=cli.path_text, help="the .tlog file")
    ap.add_argument("--out", type=cli.path_text, default=None, help="PNG file (default: the tlog name with .png)")
    ap.add_argument("--sysid", type=cli.number(1, 255, integer=True), default=None, help="vehicle system id (default: the first one)")
    ap.add_argument("--title", default=None)
    args = ap.parse_args(argv)
    d = read(args.tlog, args.sysid)
    if not d["pos"]:
        print(f"error: no GLOBAL_POSITION_INT in {args.tlog}", file=sys.stderr)
        return 1
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, lat, lon, rel, climb = zip(*d["pos"])
    lat0, lon0 = lat[0], lon[0]
    k_lat = 6371008.8 * math.pi / 180.0
    k_lon = k_lat * math.cos(math.radians(lat0))
    north = [(la - lat0) * k_lat for la in lat]
    east = [(lo - lon0) * k_lon for lo in lon]
    fig, ax = plt.subplots(2, 2, figsize=(12, 8))
    a = ax[0, 0]
    a.plot(east, north, "-", lw=1.2, label="track")
    a.plot(east[0], north[0], "go", label="start")
    a.plot(east[-1], north[-1], "rs", label="end")
    if d["target"]:
        tt = sorted({(round(la, 7), round(lo, 7)) for _, la, lo in d["target"]})
        a.plot([(lo - lon0) * k_lon for _, lo in tt], [(la - lat0) * k_lat for la, _ in tt], "kx", label="targets")
    a.set_xlabel("east (m)")
    a.set_ylabel("north (m)")
    a.set_aspect("equal", adjustable="datalim")
    a.grid(True)
    a.legend(fontsize=8)
    a.set_title("ground track")

    def shade(axis):
        modes = d["mode"]
        k = 0
        for i, (t0, name, armed) in enumerate(modes):
            t1 = modes[i + 1][0] if i + 1 < len(modes) else t[-1]
            if i == 0 or name != modes[i - 1][1]:
                axis.axvline(t0, color="0.6", lw=0.6)
                axis.text(t0, 0.98 - 0.12 * (k % 3), " " + name, transform=axis.get_xaxis_transform(), fontsize=7,
                          va="top", ha="left", color="0.3")
                k += 1
            if armed:
                axis.axvspan(t0, t1, color="orange", alpha=0.06, lw=0)

    a = ax[0, 1]
    a.plot(t, rel, label="altitude above home (m)")
    a.plot(t, climb, label="climb (m/s)", lw=0.8)
    a.set_xlabel("time (s)")
    a.grid(True)
    a.legend(fontsize=8)
    shade(a)
    a = ax[1, 0]
    if d["att"]:
        ta, r, p, y = zip(*d["att"])
        a.plot(ta, r, label="roll")
        a.plot(ta, p, label="pitch")
        a.plot(ta, y, label="yaw", lw=0.7)
    a.set_xlabel("time (s)")
    a.set_ylabel("deg")
    a.grid(True)
    a.legend(fontsize=8)
    shade(a)
    a = ax[1, 1]
    if d["hud"]:
        th, airs, gs, thr = zip(*d["hud"])
        a.plot(th, airs, label="airspeed (m/s)")
        a.plot(th, gs, label="ground speed (m/s)")
        a.plot(th, [v / 10.0 for v in thr], label="throttle (% / 10)", lw=0.7)
    if d["batt"]:
        tb, vb = zip(*d["batt"])
        a.plot(tb, vb, label="battery (V)")
    a.set_xlabel("time (s)")
    a.grid(True)
    a.legend(fontsize=8)
    shade(a)
    fig.suptitle(args.title or os.path.basename(args.tlog))
    fig.tight_layout()
    out = args.out or os.path.splitext(args.tlog)[0] + ".png"
    fig.savefig(out, dpi=110)
    modes = []
    for _, name, _armed in d["mode"]:
        if not modes or modes[-1] != name:
            modes.append(name)
    print(f"{out}: {t[-1] - t[0]:.1f} s, max altitude {max(rel):.1f} m, "
          f"{math.hypot(north[-1], east[-1]):.1f} m from the start; modes {' > '.join(modes)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
