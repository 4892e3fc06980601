#!/usr/bin/env python3
"""Plot a flight from a MAVLink telemetry log (.tlog) to a PNG.

pymavlink and matplotlib only.  Panels, one unit per axis: the ground track (north/east of the
first position, from GLOBAL_POSITION_INT, equal scales), height above home (m) and climb rate
(m/s), attitude (deg), air and ground speed (m/s, VFR_HUD), throttle (%) and battery voltage
(V, SYS_STATUS), with the flight modes (HEARTBEAT) marked along the time axis and the armed
time shaded.  Time is the vehicle's ``time_boot_ms``.  The title names the vehicle (HEARTBEAT
type, and the vehicle of a ``run.json`` beside the log), the log's date and time (UTC, from the
tlog's timestamps) and the file.

Attitude: a tail-sitter (HEARTBEAT type 19, 20 or 23) hovers at 90 deg body pitch, where the
3-2-1 Euler angles are singular (roll and yaw jump by 180 deg), and its ATTITUDE message reports
the hover view (the body pitched down 90 deg) in multicopter flight and the body frame on the
wing.  For a tail-sitter the panel therefore shows the body attitude from ATTITUDE_QUATERNION
(or from ATTITUDE with the hover view undone, by the EXTENDED_SYS_STATE VTOL state) as three
angles regular at every pitch: the thrust axis' (body x) elevation above the horizon, the wing's
bank (body y below the horizon) and the wing heading, unwrapped; the VTOL state is shaded
behind.  Other vehicles: roll, pitch and (unwrapped) yaw of ATTITUDE.

Example::

    python gcs_scripts/plot_tlog.py runs/sitl/20250101-120000/flight.tlog --out flight.png
"""
from __future__ import annotations

import argparse
import datetime
import json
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

#: HEARTBEAT types of tail-sitters (VTOL_TAILSITTER_DUOROTOR, _QUADROTOR, VTOL_TAILSITTER)
TAILSITTER_TYPES = (19, 20, 23)
TYPE_NAMES = {1: "fixed wing / quadplane", 2: "quadrotor", 19: "tail-sitter duo-rotor",
              20: "tail-sitter quadrotor", 21: "tilt-rotor VTOL", 22: "VTOL fixed-rotor (quadplane)",
              23: "tail-sitter"}
#: EXTENDED_SYS_STATE vtol_state: name, colour of the band behind the attitude panel
VTOL_STATES = {0: ("undefined", None), 1: ("transition to FW", "gold"), 2: ("transition to MC", "orange"),
               3: ("MC (hover)", "tab:blue"), 4: ("FW (wing-borne)", "tab:green")}


def read(path: str, sysid: int | None):
    """The vehicle's messages in ``path``, by kind, each with its time (s since boot)."""
    m = mavutil.mavlink_connection(path, robust_parsing=True)
    d = {k: [] for k in ("pos", "att", "attq", "hud", "batt", "mode", "target", "vtol")}
    d.update(mav_type=None, autopilot=None, sysid=sysid, unix=[])
    want = sysid
    t_last = 0.0
    vtol = 0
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
                d["mav_type"], d["autopilot"], d["sysid"] = msg.type, msg.autopilot, want
                armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                d["mode"].append((t_last, mavutil.mode_string_v10(msg), armed))
                _stamp(d, msg)
            continue
        if want is not None and msg.get_srcSystem() != want:
            continue
        _stamp(d, msg)
        tb = getattr(msg, "time_boot_ms", None)
        if tb is None:
            if t == "VFR_HUD":
                d["hud"].append((t_last, msg.airspeed, msg.groundspeed, msg.throttle))
            elif t == "SYS_STATUS":
                d["batt"].append((t_last, msg.voltage_battery / 1000.0))
            elif t == "EXTENDED_SYS_STATE":
                vtol = msg.vtol_state
                d["vtol"].append((t_last, vtol))
            continue
        ts = tb / 1000.0
        t_last = ts
        if t == "GLOBAL_POSITION_INT":
            d["pos"].append((ts, msg.lat * 1e-7, msg.lon * 1e-7, msg.relative_alt * 1e-3, -msg.vz / 100.0))
        elif t == "ATTITUDE":
            d["att"].append((ts, msg.roll, msg.pitch, msg.yaw, vtol))
        elif t == "ATTITUDE_QUATERNION":
            d["attq"].append((ts, (msg.q1, msg.q2, msg.q3, msg.q4)))
        elif t == "POSITION_TARGET_GLOBAL_INT":
            d["target"].append((ts, msg.lat_int * 1e-7, msg.lon_int * 1e-7))
    return d


def _stamp(d, msg):
    ts = getattr(msg, "_timestamp", None)
    if ts:
        if len(d["unix"]) < 2:
            d["unix"].append(ts)
        else:
            d["unix"][1] = ts


# ---------------------------------------------------------------- attitude
def _qmul(a, b):
    return (a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
            a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
            a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
            a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0])


def quat_from_euler(roll, pitch, yaw):
    """Scalar-first body->NED quaternion of 3-2-1 Euler angles (rad)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


#: q_y(+90 deg): the body seen from the hover view is the hover view turned nose-up by 90 deg
_Q_UP = (math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0)


def body_quaternions(d, tailsitter: bool):
    """``(times, body quaternions, source)``: ATTITUDE_QUATERNION if logged, else ATTITUDE's Euler
    angles, for a tail-sitter with its hover view (sent in the MC and undefined VTOL states) undone."""
    if d["attq"]:
        return [t for t, _ in d["attq"]], [q for _, q in d["attq"]], "ATTITUDE_QUATERNION"
    ts, qs = [], []
    for t, r, p, y, state in d["att"]:
        q = quat_from_euler(r, p, y)
        if tailsitter and state in (0, 3):
            q = _qmul(q, _Q_UP)
        ts.append(t)
        qs.append(q)
    return ts, qs, "ATTITUDE (hover view undone in MC)" if tailsitter else "ATTITUDE"


def unwrap_deg(a):
    """Remove the 360 deg jumps of an angle sequence (deg)."""
    out, off = [], 0.0
    for k, v in enumerate(a):
        if k:
            step = v + off - out[-1]
            off -= 360.0 * round(step / 360.0)
        out.append(v + off)
    return out


def tailsitter_attitude(quats):
    """Elevation of body x above the horizon, bank of body y below it and the wing heading
    (unwrapped), deg, of scalar-first body->NED quaternions: regular at every pitch, so a
    tail-sitter's hover (body x vertical) plots without jumps.  The heading is where the wing's
    normal points: the usual heading on the wing, the belly's direction in hover."""
    elev, bank, head = [], [], []
    for q in quats:
        n = math.sqrt(sum(c * c for c in q)) or 1.0
        w, x, y, z = (c / n for c in q)
        elev.append(math.degrees(math.asin(max(-1.0, min(1.0, -2 * (x * z - w * y))))))
        bank.append(math.degrees(math.asin(max(-1.0, min(1.0, 2 * (y * z + w * x))))))
        head.append(math.degrees(math.atan2(-2 * (x * y - w * z), 1 - 2 * (x * x + z * z))))
    return elev, bank, unwrap_deg(head)


# ---------------------------------------------------------------- title
def vehicle_text(d, tlog: str) -> str:
    """``hybrid_quadrotor (tail-sitter quadrotor, HEARTBEAT type 20, sysid 1)``: the vehicle of a
    ``run.json`` beside the log (as the SITL writes it), else the HEARTBEAT type alone."""
    name = None
    info = os.path.join(os.path.dirname(os.path.abspath(tlog)), "run.json")
    try:
        with open(info) as fh:
            name = json.load(fh).get("vehicle")
    except (OSError, ValueError, AttributeError):
        pass
    t = d["mav_type"]
    kind = "no HEARTBEAT" if t is None else f"{TYPE_NAMES.get(t, _enum_name('MAV_TYPE', t))}, HEARTBEAT type {t}"
    sysid = f", sysid {d['sysid']}" if d["sysid"] is not None else ""
    return f"{name} ({kind}{sysid})" if name else f"{kind}{sysid}"


def _enum_name(enum, value):
    e = mavutil.mavlink.enums.get(enum, {}).get(value)
    return e.name.removeprefix(enum + "_").lower() if e is not None else f"type {value}"


def log_time_text(d) -> str:
    """The log's span, UTC: ``2025-01-01 12:00:03 - 12:04:10 UTC``."""
    if not d["unix"]:
        return "no timestamps"
    a = datetime.datetime.fromtimestamp(d["unix"][0], datetime.timezone.utc)
    b = datetime.datetime.fromtimestamp(d["unix"][-1], datetime.timezone.utc)
    end = b.strftime("%H:%M:%S") if b.date() == a.date() else b.strftime("%Y-%m-%d %H:%M:%S")
    return f"{a:%Y-%m-%d %H:%M:%S} - {end} UTC"


# ---------------------------------------------------------------- figure
def make_figure(d, tlog: str, what: str | None = None):
    """The Figure of a log read by :func:`read` (needs GLOBAL_POSITION_INT)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, lat, lon, rel, climb = zip(*d["pos"])
    lat0, lon0 = lat[0], lon[0]
    k_lat = 6371008.8 * math.pi / 180.0
    k_lon = k_lat * math.cos(math.radians(lat0))
    north = [(la - lat0) * k_lat for la in lat]
    east = [(lo - lon0) * k_lon for lo in lon]
    tailsitter = d["mav_type"] in TAILSITTER_TYPES
    fig = plt.figure(figsize=(14, 12), constrained_layout=True)
    gs = fig.add_gridspec(4, 2)
    a = fig.add_subplot(gs[0:2, 0])
    a.plot(east, north, "-", lw=1.2, label="track")
    a.plot(east[0], north[0], "go", label="start")
    a.plot(east[-1], north[-1], "rs", label="end")
    if d["target"]:
        tt = sorted({(round(la, 7), round(lo, 7)) for _, la, lo in d["target"]})
        a.plot([(lo - lon0) * k_lon for _, lo in tt], [(la - lat0) * k_lat for la, _ in tt], "kx", label="targets")
    a.set_xlabel("east of the start (m)")
    a.set_ylabel("north of the start (m)")
    a.set_aspect("equal", adjustable="datalim")
    a.grid(True)
    a.legend(fontsize=8)
    a.set_title("ground track (GLOBAL_POSITION_INT)")

    time_axes = []

    def panel(slot, ylabel, title):
        ax = fig.add_subplot(slot, sharex=time_axes[0] if time_axes else None)
        time_axes.append(ax)
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
        ax.grid(True)
        return ax

    def none(ax, what):
        ax.text(0.5, 0.5, f"no {what} in the log", transform=ax.transAxes, ha="center", va="center", color="0.4")

    a = panel(gs[2, 0], "height above home (m)", "altitude (GLOBAL_POSITION_INT relative_alt)")
    a.plot(t, rel)
    a = panel(gs[3, 0], "climb rate (m/s)", "climb rate (GLOBAL_POSITION_INT -vz)")
    a.plot(t, climb, lw=0.8)
    a.axhline(0.0, color="0.5", lw=0.6)

    a = panel(gs[0, 1], "angle (deg)", "attitude")
    if tailsitter and (d["attq"] or d["att"]):
        ta, qs, src = body_quaternions(d, True)
        elev, bank, head = tailsitter_attitude(qs)
        a.plot(ta, elev, label="thrust axis (body x) elevation: 90 = hover")
        a.plot(ta, bank, label="wing bank (body y below horizon)")
        a.plot(ta, head, label="wing heading (unwrapped)", lw=0.8)
        a.set_title(f"attitude: tail-sitter body frame from {src}\n"
                    "angles regular at every pitch (no Euler angles); VTOL state along the bottom", fontsize=10)
        _vtol_bands(a, d["vtol"], t[-1])
    elif d["att"]:
        ta, r, p, y, _ = zip(*d["att"])
        a.plot(ta, [math.degrees(v) for v in r], label="roll")
        a.plot(ta, [math.degrees(v) for v in p], label="pitch")
        a.plot(ta, unwrap_deg([math.degrees(v) for v in y]), label="yaw (unwrapped)", lw=0.8)
        a.set_title("attitude (ATTITUDE: 3-2-1 Euler angles, body frame)", fontsize=10)
    else:
        none(a, "ATTITUDE")
    if a.lines:
        a.legend(fontsize=7, loc="best", framealpha=0.7, ncol=2)

    a = panel(gs[1, 1], "speed (m/s)", "air and ground speed (VFR_HUD)")
    if d["hud"]:
        th, airs, gsp, thr = zip(*d["hud"])
        a.plot(th, airs, label="airspeed")
        a.plot(th, gsp, label="ground speed")
        a.legend(fontsize=8)
    else:
        none(a, "VFR_HUD")
    a = panel(gs[2, 1], "throttle (%)", "throttle (VFR_HUD)")
    if d["hud"]:
        a.plot(th, thr, lw=0.8, color="C2")
    else:
        none(a, "VFR_HUD")
    a = panel(gs[3, 1], "battery voltage (V)", "battery (SYS_STATUS)")
    if d["batt"]:
        tb, vb = zip(*d["batt"])
        a.plot(tb, vb, color="C3")
    else:
        none(a, "SYS_STATUS")
    for ax in time_axes:
        _shade_modes(ax, d["mode"], t[-1])
    for ax in (time_axes[1], time_axes[-1]):
        ax.set_xlabel("time since boot (s)")
    fig.suptitle(f"{vehicle_text(d, tlog)}: {what or 'flight log'}\n{log_time_text(d)} | {os.path.abspath(tlog)}",
                 fontsize=11)
    return fig


def _shade_modes(axis, modes, t_end):
    k = 0
    for i, (t0, name, armed) in enumerate(modes):
        t1 = modes[i + 1][0] if i + 1 < len(modes) else t_end
        if i == 0 or name != modes[i - 1][1]:
            axis.axvline(t0, color="0.6", lw=0.6)
            axis.text(t0, 0.98 - 0.12 * (k % 3), " " + name, transform=axis.get_xaxis_transform(), fontsize=7,
                      va="top", ha="left", color="0.3")
            k += 1
        if armed:
            axis.axvspan(t0, t1, color="orange", alpha=0.06, lw=0)


def _vtol_bands(axis, vtol, t_end):
    """The VTOL state (EXTENDED_SYS_STATE) as coloured bands at the bottom of the panel."""
    seen = set()
    for i, (t0, state) in enumerate(vtol):
        t1 = vtol[i + 1][0] if i + 1 < len(vtol) else t_end
        name, colour = VTOL_STATES.get(state, (str(state), None))
        if colour is None or t1 <= t0:
            continue
        axis.axvspan(t0, t1, ymin=0.0, ymax=0.04, color=colour, alpha=0.6, lw=0,
                     label=None if name in seen else f"VTOL state: {name}")
        seen.add(name)


def main(argv=None) -> int:
    ap = cli.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tlog", type=cli.path_text, help="the .tlog file")
    ap.add_argument("--out", type=cli.path_text, default=None, help="PNG file (default: the tlog name with .png)")
    ap.add_argument("--sysid", type=cli.number(1, 255, integer=True), default=None,
                    help="vehicle system id (default: the first one)")
    ap.add_argument("--title", default=None, help="what the figure shows (default 'flight log'); the vehicle, "
                                                  "the log's date and the file are always added")
    args = ap.parse_args(argv)
    d = read(args.tlog, args.sysid)
    if not d["pos"]:
        print(f"error: no GLOBAL_POSITION_INT in {args.tlog}", file=sys.stderr)
        return 1
    fig = make_figure(d, args.tlog, args.title)
    out = args.out or os.path.splitext(args.tlog)[0] + ".png"
    fig.savefig(out, dpi=100)
    t, lat, lon, rel = (c for c in list(zip(*d["pos"]))[:4])
    k_lat = 6371008.8 * math.pi / 180.0
    dist = math.hypot((lat[-1] - lat[0]) * k_lat, (lon[-1] - lon[0]) * k_lat * math.cos(math.radians(lat[0])))
    modes = []
    for _, name, _armed in d["mode"]:
        if not modes or modes[-1] != name:
            modes.append(name)
    print(f"{out}: {vehicle_text(d, args.tlog)}, {log_time_text(d)}; {t[-1] - t[0]:.1f} s, "
          f"max altitude {max(rel):.1f} m, {dist:.1f} m from the start; modes {' > '.join(modes)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
