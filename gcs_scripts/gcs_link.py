"""What every ground-station script here does on a link: wait for the vehicle, saying what it waits
for; keep a GCS heartbeat going; notice a second vehicle that answers with the same system id.

pymavlink only (the scripts work with any MAVLink autopilot); imported by the scripts beside it.
"""
from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink

#: what the emulator sends to by default (``python -m sitl``: ``--out`` 14550 and 14540)
EMULATOR_HINT = ("start the emulator (python -m sitl); it sends to udp:127.0.0.1:14550 and :14540 by "
                 "default, and --out udp:127.0.0.1:PORT adds a port")


def send_gcs_heartbeat(m):
    """A GCS HEARTBEAT on connection ``m`` at most once a second (the vehicle's GCS failsafe watches for it)."""
    now = time.monotonic()
    if now - getattr(m, "_gcs_heartbeat_t", 0.0) > 1.0:
        m._gcs_heartbeat_t = now
        m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def is_vehicle_heartbeat(msg) -> bool:
    return (msg is not None and msg.get_type() == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)


class TwinWatch:
    """Warns once when two senders answer as the same vehicle (system and component id): a second
    emulator started with the same ``--sysid`` sends to the same ports, and both obey the script."""

    def __init__(self, out=sys.stderr):
        self._seen: dict[tuple, object] = {}
        self._warned: set = set()
        self._out = out
        self._addr = None              # the sender of the datagram being parsed

    def attach(self, m):
        """Watch every message ``m`` receives, wherever the script reads it (a pymavlink message hook,
        and a wrapper of the link's ``recv`` that notes each datagram's sender)."""
        if self.heard in m.message_hooks:
            return self
        recv = m.recv

        def noting_recv(n=None):
            data = recv(n)
            if data:
                # a udpin link keeps every client's last time: the newest is this datagram's sender
                alive = getattr(m, "clients_last_alive", None)
                self._addr = max(alive, key=alive.get) if alive else getattr(m, "last_address", None)
            return data
        m.recv = noting_recv
        m.message_hooks.append(self.heard)
        return self

    def heard(self, m, msg):
        if not is_vehicle_heartbeat(msg) or self._addr is None:
            return
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        first = self._seen.setdefault(key, self._addr)
        if first != self._addr and key not in self._warned:
            self._warned.add(key)
            where = " and ".join(f"{a[0]}:{a[1]}" if isinstance(a, tuple) else str(a) for a in (first, self._addr))
            print(f"warning: two vehicles answer as system {key[0]} component {key[1]} (from {where}): another "
                  f"emulator runs with the same --sysid, and both will obey this script; stop one, or give each "
                  f"its own --sysid and --out ports", file=self._out, flush=True)


def wait_vehicle(m, connect: str, sysid: int | None = None, timeout_s: float = 30.0, twins: TwinWatch | None = None,
                 log=print):
    """The first vehicle HEARTBEAT (of ``sysid`` if given) on ``m``; sets the link's target.

    Says what it waits for at once and every 5 s; exits with a message naming the connection and
    what to check after ``timeout_s`` of wall time.  ``twins`` is attached to the link (it keeps
    watching for a second vehicle with the same id for as long as the script reads the link).
    """
    if twins is not None:
        twins.attach(m)
    who = "a vehicle" if sysid is None else f"vehicle {sysid}"
    log(f"waiting for a heartbeat from {who} on {connect} ...")
    t0 = time.monotonic()
    told = t0
    while time.monotonic() - t0 < timeout_s:
        send_gcs_heartbeat(m)
        msg = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if is_vehicle_heartbeat(msg) and (sysid is None or msg.get_srcSystem() == sysid):
            m.target_system, m.target_component = msg.get_srcSystem(), msg.get_srcComponent()
            return msg
        if time.monotonic() - told >= 5.0:
            told = time.monotonic()
            log(f"  still waiting ({told - t0:.0f} s): {EMULATOR_HINT}")
    raise SystemExit(f"error: no heartbeat from {who} on {connect} in {timeout_s:.0f} s: {EMULATOR_HINT}")
