"""The autopilot's MAVLink face: telemetry out, commands in, over UDP (MAVLink 2, pymavlink).

This is the only module of ``autopilot/`` that imports pymavlink.  It turns an
:class:`~autopilot.api.AutopilotStatus` and a truth sample into telemetry, and
MAVLink commands and setpoints into calls of the autopilot's command methods
(``arm``, ``set_mode``, ``takeoff``, ``goto`` ...), answering each command with
a ``COMMAND_ACK``.  PWM, degrees-E7, centidegrees and the other MAVLink units
appear only here.

Links
-----
UDP only, non-blocking sockets, no threads.  An *out* endpoint (``--out``)
sends to a fixed address from an ephemeral local port and answers whatever
comes back to that port; a *listen* endpoint (``--listen``) binds an address
and sends telemetry to every peer that has talked to it (at most 16, least
recently heard dropped first).  Every packet is packed once and sent to all
peers (one sequence number stream).  Each received datagram is parsed on its
own (a garbage datagram cannot corrupt the next one) with pymavlink's robust
parser; bad CRCs, bad prefixes and unknown message ids are counted and
dropped; a handler that raises is counted and logged, never propagated.

Time
----
``time_boot_ms`` and ``time_usec`` fields are *sim* time since start;
``SYSTEM_TIME.time_unix_usec`` and the tlog timestamps are the sim clock's
calendar time (unix time at start + sim time), so a log recorded at any
speed-up replays at the simulated pace.

Telemetry rates
---------------
Every stream's interval is a whole number of controller ticks (10 ms at
100 Hz); requested intervals are rounded to the nearest tick (at least one).
Rates change with ``MAV_CMD_SET_MESSAGE_INTERVAL`` (param2 in us, 0 = default,
-1 = off), ``REQUEST_DATA_STREAM`` (ArduPilot's stream groups) and one-shot
``MAV_CMD_REQUEST_MESSAGE``.  HEARTBEAT is also sent at once on every mode or
arming change, EXTENDED_SYS_STATE on every VTOL or landed-state change.

Setpoints
---------
``SET_POSITION_TARGET_LOCAL_NED`` (frames ``LOCAL_NED`` = relative to home,
and ``LOCAL_OFFSET_NED`` = relative to the vehicle) and
``SET_POSITION_TARGET_GLOBAL_INT`` (``GLOBAL(_INT)`` = AMSL,
``GLOBAL_RELATIVE_ALT(_INT)`` = above home, ``GLOBAL_TERRAIN_ALT(_INT)`` =
above the ground, which is flat at home altitude) are honoured in GUIDED mode
only (like ArduPilot), as a full 3-D ``goto``.  type_mask: position bits ->
``goto`` (an ignored axis keeps the current target's, or else the vehicle's,
coordinate); position all ignored and velocity used -> ``set_velocity``
(ignored components 0); a velocity given together with a position is ignored
(no feed-forward); acceleration/force, yaw and yaw-rate are always ignored.
Setpoints addressed to another system id are ignored; refusals are reported
by STATUSTEXT (at most once a second per kind of reason, whatever the numbers in
it: a 10 Hz stream of targets below TGT_MIN_ALT gives one a second) and the
setpoint is not flown (the vehicle keeps its target).

Crashes and reboot
------------------
HEARTBEAT ``system_status`` is ``MAV_STATE_EMERGENCY`` while a crash is latched
(the autopilot's ``crash_reason``; with an autopilot that keeps none, the
simulator's crash flag), as ArduPlane shows a detected crash.
``MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN`` with param1 = 1 calls the autopilot's
``reboot`` (refused while armed) and, where the host can (``plant_reset``, set
by :class:`autopilot.embedded.EmbeddedAutopilot` from the simulation loop's
``reset_vehicle``), puts the vehicle back at rest at home, as ArduPilot's SITL
restarts its physics with a reboot.

Parameters and GCS failsafe
---------------------------
PARAM_REQUEST_LIST/READ/SET expose the autopilot's ``parameters()`` (the table of
:mod:`autopilot.parameters`) plus the face's read-only SYSID_THISMAV; values are
validated and applied by the autopilot's ``set_parameter``.  The last HEARTBEAT
of a non-autopilot (``MAV_AUTOPILOT_INVALID``) sender is timed here; after
FS_GCS_TIMEOUT s of sim time (and at least min(timeout, 1.5) s of wall time)
the face calls the autopilot's ``gcs_link_lost()``, and ``gcs_link_restored()``
on the next one (docs/sitl.md).
"""
from __future__ import annotations

import math
import re
import select
import socket
import struct
import sys
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.geodesy import DEFAULT_HOME, FlatEarth

from . import parameters as _pdefs
from .api import Mode, VtolState
from .mission_protocol import MissionProtocol
from .persona import PX4, persona as make_persona
from .tlog import TlogWriter

__all__ = ["MavlinkFace", "VehicleInfo", "STREAMS", "FORCE_MAGIC", "parse_endpoint", "mav_type_for"]

#: COMPONENT_ARM_DISARM param2 that forces arming/disarming (ArduPilot's value)
FORCE_MAGIC = 21196
FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255   # 0.1.0 official
INT32_MAX = 2 ** 31 - 1
UINT16_MAX = 65535

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED

_RESULT_NAMES = {ACCEPTED: "ACCEPTED", mavlink.MAV_RESULT_TEMPORARILY_REJECTED: "TEMPORARILY_REJECTED",
                 DENIED: "DENIED", UNSUPPORTED: "UNSUPPORTED", FAILED: "FAILED"}

# ArduPilot's REQUEST_DATA_STREAM groups
_DS = mavlink
#: name -> (default rate Hz, REQUEST_DATA_STREAM group or None)
STREAMS = OrderedDict([
    ("HEARTBEAT", (1.0, None)),
    ("SYS_STATUS", (1.0, _DS.MAV_DATA_STREAM_EXTENDED_STATUS)),
    ("SYSTEM_TIME", (1.0, _DS.MAV_DATA_STREAM_EXTRA3)),
    ("ATTITUDE", (10.0, _DS.MAV_DATA_STREAM_EXTRA1)),
    ("ATTITUDE_QUATERNION", (5.0, _DS.MAV_DATA_STREAM_EXTRA1)),
    ("GLOBAL_POSITION_INT", (5.0, _DS.MAV_DATA_STREAM_POSITION)),
    ("LOCAL_POSITION_NED", (5.0, _DS.MAV_DATA_STREAM_POSITION)),
    ("GPS_RAW_INT", (2.0, _DS.MAV_DATA_STREAM_EXTENDED_STATUS)),
    ("VFR_HUD", (4.0, _DS.MAV_DATA_STREAM_EXTRA2)),
    ("BATTERY_STATUS", (1.0, _DS.MAV_DATA_STREAM_EXTRA3)),
    ("HOME_POSITION", (0.2, None)),
    ("EXTENDED_SYS_STATE", (1.0, _DS.MAV_DATA_STREAM_EXTRA3)),
    ("SERVO_OUTPUT_RAW", (2.0, _DS.MAV_DATA_STREAM_RC_CHANNELS)),
    ("POSITION_TARGET_LOCAL_NED", (2.0, _DS.MAV_DATA_STREAM_EXTENDED_STATUS)),
    ("POSITION_TARGET_GLOBAL_INT", (2.0, _DS.MAV_DATA_STREAM_EXTENDED_STATUS)),
    ("MISSION_CURRENT", (1.0, _DS.MAV_DATA_STREAM_EXTENDED_STATUS)),
    ("AUTOPILOT_VERSION", (0.0, None)),
])
_MSG_ID = {name: getattr(mavlink, "MAVLINK_MSG_ID_" + name) for name in STREAMS}
_MSG_NAME = {v: k for k, v in _MSG_ID.items()}

_CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)

_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_GPS
            | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
_CONTROL = (mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)

_TM_POS = 0b000000000111
_TM_VEL = 0b000000111000
#: type_mask of the POSITION_TARGET_* feedback: position only
_TM_POSITION_ONLY = 0b110111111000

_FRAMES_AMSL = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
_FRAMES_REL = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
               mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)

_GUIDED_FLAG_MODES = (Mode.GUIDED, Mode.AUTO, Mode.RTL)


def mav_type_for(vehicle_name: str, tailsitter: bool) -> int:
    """HEARTBEAT type of a vehicle.

    The tail-sitter is ``MAV_TYPE_VTOL_TAILSITTER_QUADROTOR`` (20, spelt
    ``MAV_TYPE_VTOL_QUADROTOR`` in pymavlink 2.4); the quadplane is
    ``MAV_TYPE_FIXED_WING`` (1), which is what ArduPlane itself reports for a
    quadplane (``Q_MAV_TYPE`` = 0) and which every client (pymavlink, MAVProxy,
    QGroundControl) names ArduPlane modes for.  ``MAV_TYPE_VTOL_FIXEDROTOR`` (22)
    would describe it better but pymavlink maps no mode names for it.  Both send
    the VTOL state in EXTENDED_SYS_STATE.
    """
    return 20 if tailsitter else mavlink.MAV_TYPE_FIXED_WING


@dataclass(frozen=True)
class VehicleInfo:
    """What the face needs to know about the airframe (built by :mod:`autopilot.embedded`)."""
    name: str
    tailsitter: bool
    n_rotors: int
    servo_limits_rad: tuple = ()          #: (min, max) per servo
    battery_cells: int = 4
    battery_capacity_Ah: float = 5.0
    battery_min_cell_V: float = 3.3
    battery_max_cell_V: float = 4.2

    @property
    def mav_type(self) -> int:
        return mav_type_for(self.name, self.tailsitter)


def parse_endpoint(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``udp:HOST:PORT``, ``HOST:PORT``, ``udp::PORT`` or ``PORT`` -> (host, port)."""
    s = str(text).strip()
    if s.lower().startswith("udp:"):
        s = s[4:]
    elif ":" in s and s.split(":", 1)[0].isalpha() and s.split(":", 1)[0].lower() not in ("localhost",):
        raise ValueError(f"only UDP endpoints are supported (udp:HOST:PORT), got {text!r}")
    host, sep, port = s.rpartition(":")
    if not sep:
        host, port = "", s
    host = host.strip("[]") or default_host
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"endpoint must be udp:HOST:PORT, got {text!r}") from None
    if not 0 < p < 65536:
        raise ValueError(f"port must be 1..65535, got {p}")
    return host, p


# ---------------------------------------------------------------------- helpers
def _finite(*vals) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals)


def _clamp_int(v, lo: int, hi: int, bad: int | None = None) -> int:
    """Round and clamp to an integer field's range; NaN/inf give ``bad`` (default ``lo``)."""
    if type(v) is not float:
        try:
            v = float(v)
        except (TypeError, ValueError):
            return lo if bad is None else bad
    if v - v != 0.0:                     # NaN or infinite
        return lo if bad is None else bad
    r = round(v)
    return int(hi) if r > hi else int(lo) if r < lo else r


def _floats(a) -> list:
    """An array's values as Python floats (numpy scalars cost ~10x per operation)."""
    return a.tolist() if hasattr(a, "tolist") else [float(v) for v in a]


def _euler(q):
    """Aerospace 3-2-1 Euler angles of a scalar-first quaternion, with the gimbal-lock case handled."""
    w, x, y, z = _floats(q)
    sinp = 2.0 * (w * y - z * x)
    if abs(sinp) >= 1.0 - 1e-12:
        pitch = math.copysign(math.pi / 2, sinp)
        return 0.0, pitch, math.atan2(2.0 * (w * z - x * y), 1.0 - 2.0 * (x * x + z * z))
    return (math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)), math.asin(sinp),
            math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def _hover_view(q):
    """The quaternion of the tail-sitter's hover view: the body frame pitched down 90 deg (q (x) q_y(-90))."""
    w, x, y, z = _floats(q)
    c = math.sqrt(0.5)
    return (c * (w + y), c * (x + z), c * (y - w), c * (z - x))


def _return_payload(mav, crc_extra, payload, force_mavlink1=False):
    return payload


_HEADER = struct.Struct("<BBBBBBBHB")


class _Packed:
    """A message packed straight from its encode arguments, without a pymavlink message object.

    Made by :func:`_packer`'s functions for the periodic streams; :func:`_frame` frames it, or, on a
    signed link, has pymavlink encode the same arguments.
    """
    __slots__ = ("name", "args", "msg_id", "crc_extra", "payload")

    def __init__(self, name, args, msg_id, crc_extra, payload):
        self.name, self.args, self.msg_id, self.crc_extra, self.payload = name, args, msg_id, crc_extra, payload


def _packer(cls):
    """``f(*encode_args) -> _Packed`` for a pymavlink message class (arguments as its ``*_encode`` takes them).

    The payload is the class's own ``struct`` over the fields in wire order (arrays flattened), i.e.
    what the generated ``pack()`` packs, without the object and its attribute writes.  Messages with
    ``char`` fields keep pymavlink's encoding (None is returned).
    """
    if "char" in cls.fieldtypes:
        return None
    order = [cls.fieldnames.index(n) for n in cls.ordered_fieldnames]
    lengths = list(cls.array_lengths)
    pack, name, mid, extra = cls.unpacker.pack, cls.msgname, cls.id, cls.crc_extra
    # the encode function's defaults (MAVLink 2 extension fields), for calls that leave them out
    n_fields = len(cls.fieldnames)
    defaults = getattr(mavlink.MAVLink, name.lower() + "_encode").__defaults__ or ()
    arrays = any(lengths)

    def packed(*args):
        if len(args) < n_fields:
            args += defaults[len(defaults) - (n_fields - len(args)):]
        if not arrays:
            vals = [args[i] for i in order]
        else:
            vals = []
            for i, n in zip(order, lengths):
                if n:
                    vals.extend(args[i])
                else:
                    vals.append(args[i])
        return _Packed(name, args, mid, extra, pack(*vals))
    return packed


#: the periodic streams' encoders, by message name (None: pymavlink's own)
_PACK = {n: _packer(getattr(mavlink, f"MAVLink_{n.lower()}_message")) for n in STREAMS}


def _frame(msg, mav) -> bytes:
    """The MAVLink 2 packet of ``msg`` (a pymavlink message or a :class:`_Packed`), as
    ``bytes(msg.pack(mav))`` makes it (sequence ``mav.seq``).

    pymavlink's own field packing makes the payload of its messages; the framing (trailing zeros
    stripped, header, CRC with the message's CRC extra) is done here, which is a third of the cost of
    ``pack``'s (it builds a header object and three intermediate buffers).  Signed links go through pymavlink.
    """
    if type(msg) is _Packed:
        if mav.signing.sign_outgoing:
            msg = getattr(mav, msg.name.lower() + "_encode")(*msg.args)
        else:
            return _frame_payload(msg.payload, msg.msg_id, msg.crc_extra, mav)
    if mav.signing.sign_outgoing:
        return bytes(msg.pack(mav))
    msg._pack = _return_payload        # an instance attribute: the generated pack() hands us its payload
    try:
        payload = msg.pack(mav)
    finally:
        del msg._pack
    return _frame_payload(payload, msg._header.msgId, msg.crc_extra, mav)   # not msg.id: a field of some


_CRC_EXTRA = [bytes((i,)) for i in range(256)]
_MCRF4XX = getattr(mavlink, "mcrf4xx", None)      # pymavlink's fastcrc kernel, when installed


def _crc(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX of ``data`` (pymavlink's ``x25crc``, in one call of its fastcrc kernel)."""
    return _MCRF4XX(data, 0xFFFF) if _MCRF4XX is not None else mavlink.x25crc(data).crc


def _frame_payload(payload: bytes, mid: int, crc_extra: int, mav) -> bytes:
    payload = payload.rstrip(b"\0") or payload[:1]       # MAVLink 2 truncation (at least one byte)
    head = _HEADER.pack(253, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, mid & 0xFFFF, mid >> 16)
    body = head + payload
    return body + struct.pack("<H", _crc(body[1:] + _CRC_EXTRA[crc_extra]))


class _Endpoint:
    """One UDP socket and the peers it sends to."""
    MAX_LEARNED = 16

    def __init__(self, sock: socket.socket, label: str, fixed=()):
        self.sock = sock
        self.label = label
        self.fixed = list(fixed)
        self.learned: OrderedDict = OrderedDict()
        self.tx_errors = 0

    def learn(self, addr):
        if addr in self.fixed:
            return
        self.learned[addr] = True
        self.learned.move_to_end(addr)
        while len(self.learned) > self.MAX_LEARNED:
            self.learned.popitem(last=False)

    def peers(self):
        return self.fixed + [a for a in self.learned if a not in self.fixed]

    def send(self, buf: bytes):
        for addr in self.fixed:
            self._sendto(buf, addr)
        for addr in self.learned:
            self._sendto(buf, addr)

    def _sendto(self, buf, addr):
        try:
            self.sock.sendto(buf, addr)
        except OSError:      # buffer full, nobody listening (ICMP), network down: drop, keep going
            self.tx_errors += 1


@dataclass
class _Stream:
    name: str
    msg_id: int
    default_ticks: int
    ticks: int = 0          #: 0 = off
    next_tick: int = 0


@dataclass
class FaceStats:
    rx_datagrams: int = 0
    rx_packets: int = 0
    rx_bad: int = 0
    rx_unknown: int = 0
    rx_other_target: int = 0
    rx_handler_errors: int = 0
    tx_packets: int = 0
    tx_encode_errors: int = 0
    commands: int = 0
    acks: dict = field(default_factory=dict)


class MavlinkFace:
    """MAVLink 2 over UDP for one autopilot (see the module notes).

    Parameters
    ----------
    autopilot : object
        Has ``status()`` and the command methods of :class:`autopilot.core.Autopilot`.
    info : VehicleInfo
    sysid, compid : int
        This vehicle's system and component ids.
    home : (lat_deg, lon_deg, alt_m)
        Geodetic position of the local NED origin.
    outs, listens : sequence of (host, port)
    bind_address : str
        Local address of the out sockets.
    tlog_path : path, optional
        Write every packet both ways there (8-byte big-endian unix-us timestamp + packet).
    stream_rates_hz : dict, optional
        Default-rate overrides by message name.
    default_takeoff_alt_m : float
        Used when NAV_TAKEOFF's altitude is NaN.
    """

    MAX_DATAGRAMS_PER_CALL = 4000
    #: the GCS failsafe also needs this much wall-clock time without a HEARTBEAT (or FS_GCS_TIMEOUT if less)
    GCS_MIN_WALL_GAP_S = 1.5

    def __init__(self, autopilot, info: VehicleInfo, *, sysid: int = 1, compid: int = 1, home=DEFAULT_HOME,
                 outs=(("127.0.0.1", 14550),), listens=(), bind_address: str = "127.0.0.1", tlog_path=None,
                 stream_rates_hz: dict | None = None, default_takeoff_alt_m: float = 10.0,
                 persona: str = "ardupilot"):
        if not 1 <= int(sysid) <= 255:
            raise ValueError(f"sysid must be 1..255, got {sysid}")
        self.ap = autopilot
        self.info = info
        self.persona = make_persona(persona)
        self.auto_mode = Mode.AUTO
        self.missions = MissionProtocol(self, home_item=self.persona.home_item)
        self.sysid, self.compid = int(sysid), int(compid)
        self.geo = FlatEarth(*home)
        self.home = self.geo.home
        self.outs, self.listens = list(outs), list(listens)
        self.bind_address = bind_address
        self.tlog_path = Path(tlog_path) if tlog_path else None
        self.default_takeoff_alt_m = float(default_takeoff_alt_m)
        rates = dict(stream_rates_hz or {})
        for k in rates:
            if k not in STREAMS:
                raise ValueError(f"unknown telemetry stream {k!r} (known: {', '.join(STREAMS)})")
        self._rate_overrides = rates
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        #: the streams' encoders (``self._enc.attitude(...)`` as ``self.mav.attitude_encode(...)``)
        self._enc = SimpleNamespace(**{n.lower(): _PACK[n] or getattr(self.mav, n.lower() + "_encode")
                                       for n in STREAMS})
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.endpoints: list[_Endpoint] = []
        self._poll = None
        self.stats = FaceStats()
        self.tick_us = 10_000
        self._clock = None
        self._tlog: TlogWriter | None = None
        self.t_us = 0
        self.truth = None
        self.command = None
        self.status = None
        self._snap = None
        self._streams: OrderedDict[str, _Stream] = OrderedDict()
        #: no stream is due before this tick (0: look; reset whenever a stream's rate or phase is changed)
        self._next_due = 0
        self._pending: list[str] = []
        self._last_hb_key = None
        self._last_ext_key = None
        self._warned: dict[str, int] = {}
        self._text_id = 0
        self._opened = False
        self._closed = False
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_setpoint_global,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "MISSION_REQUEST_LIST": self._mission_handler("on_request_list"),
            "MISSION_COUNT": self._mission_handler("on_count"),
            "MISSION_ITEM_INT": self._mission_handler("on_item"),
            "MISSION_ITEM": self._mission_handler("on_item"),
            "MISSION_REQUEST_INT": self._mission_handler("on_request"),
            "MISSION_REQUEST": self._mission_handler("on_request"),
            "MISSION_CLEAR_ALL": self._mission_handler("on_clear_all"),
            "MISSION_SET_CURRENT": self._mission_handler("on_set_current"),
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
        }
        self._commands = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_VTOL_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: self._cmd_land,
            mavlink.MAV_CMD_NAV_VTOL_LAND: self._cmd_land,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            mavlink.MAV_CMD_DO_VTOL_TRANSITION: self._cmd_transition,
            mavlink.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_mission_current,
            mavlink.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._cmd_reboot,
        }
        #: ``plant_reset()`` puts the simulated vehicle back at rest at home (None: the host cannot)
        self.plant_reset = None
        # the crash state shown: the autopilot's latch when it keeps one, else the simulator's flag
        self._core_crash_latch = hasattr(autopilot, "crash_reason")
        self._after_ack: list = []
        self._gcs_hb_us: int | None = None      # sim time of the last GCS HEARTBEAT
        self._gcs_hb_wall = 0.0
        self._gcs_lost = False
        # setpoint stream (failsafe) and the PX4 persona's latest setpoint outside OFFBOARD
        self._sp_last_us: int | None = None
        self._sp_last_wall = 0.0
        self._sp_run = 0                 # consecutive setpoints less than a second (wall) apart
        self._sp_stream = False          # a stream is being flown: its loss triggers the failsafe
        self._sp_pending: tuple | None = None   # (ned, wall time) of the last setpoint not flown

    # ================================================================== lifecycle
    def open(self, tick_us: int = 10_000, clock=None):
        """Create the sockets and the tlog; ``clock(t_us)`` gives the unix time (us) of a sim time."""
        if self._opened:
            return
        self.tick_us = int(tick_us)
        self._clock = clock
        if self._clock is None:
            epoch = int(time.time() * 1e6)
            self._clock = lambda t_us, _e=epoch: _e + int(t_us)
        for name, (hz, _group) in STREAMS.items():
            ticks = self._ticks_for_hz(self._rate_overrides.get(name, hz))
            self._streams[name] = _Stream(name, _MSG_ID[name], ticks, ticks, 0)
        try:
            for host, port in self.outs:
                s = self._socket()
                s.bind((self.bind_address, 0))
                self.endpoints.append(_Endpoint(s, f"out udp:{host}:{port}", [(self._resolve(host), int(port))]))
            for host, port in self.listens:
                s = self._socket()
                try:
                    s.bind((self._resolve(host), int(port)))
                except OSError as exc:
                    s.close()
                    raise OSError(f"cannot listen on udp:{host}:{port}: {exc.strerror or exc}") from None
                self.endpoints.append(_Endpoint(s, f"listen udp:{host}:{port}"))
            if self.tlog_path is not None:
                self.tlog_path.parent.mkdir(parents=True, exist_ok=True)
                self._tlog = TlogWriter(self.tlog_path, on_error=self._tlog_failed)
        except BaseException:
            self.close()
            raise
        if hasattr(select, "poll"):
            # one poll(0) per tick tells which sockets have data: cheaper than a failing recvfrom on each
            self._poll = select.poll()
            for ep in self.endpoints:
                self._poll.register(ep.sock, select.POLLIN)
        self._opened = True

    @staticmethod
    def _resolve(host: str) -> str:
        return "127.0.0.1" if host in ("localhost", "") else host

    @staticmethod
    def _socket() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        except OSError:
            pass
        return s

    def sockets(self) -> list:
        return [ep.sock for ep in self.endpoints]

    def close(self):
        """Close sockets and the tlog (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._poll = None
        for ep in self.endpoints:
            try:
                ep.sock.close()
            except OSError:
                pass
        if self._tlog is not None:
            self._tlog.close()

    @property
    def tlog_closed(self) -> bool:
        return self._tlog is None or self._tlog.closed

    @property
    def tlog_error(self) -> str | None:
        """Why the tlog stopped (``"<path>: <reason>"``), or None."""
        return None if self._tlog is None else self._tlog.error

    def _tlog_failed(self, message: str):
        # the flight goes on without its tlog: say so once, to the ground station and the console
        self.statustext(mavlink.MAV_SEVERITY_ERROR, message)
        print(f"mavlink_face: {message} ({self.tlog_path})", file=sys.stderr, flush=True)

    # ================================================================== sending
    def _ticks_for_hz(self, hz: float) -> int:
        if not hz or hz <= 0:
            return 0
        return max(1, int(round(1e6 / hz / self.tick_us)))

    def _ticks_for_interval_us(self, us: float) -> int:
        return max(1, int(round(us / self.tick_us)))

    def _send(self, msg):
        try:
            buf = _frame(msg, self.mav)
        except Exception:
            self.stats.tx_encode_errors += 1
            return
        self.mav.seq = (self.mav.seq + 1) % 256
        self.stats.tx_packets += 1
        for ep in self.endpoints:
            ep.send(buf)
        if self._tlog is not None:
            self._tlog.write(self._clock(self.t_us), buf)

    def statustext(self, severity: int, text: str):
        """Send a STATUSTEXT, split into 50-byte chunks (MAVLink 2 id/chunk_seq) when longer."""
        data = str(text).encode("ascii", errors="replace")
        sev = _clamp_int(severity, 0, 7, 6)
        if len(data) <= 50:
            self._send(self.mav.statustext_encode(sev, data, 0, 0))
            return
        self._text_id = self._text_id % 65535 + 1
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")
        for k, c in enumerate(chunks[:256]):
            self._send(self.mav.statustext_encode(sev, c, self._text_id, k))

    def _warn_once_per_s(self, text: str, severity: int = mavlink.MAV_SEVERITY_WARNING, key: str | None = None):
        """A STATUSTEXT, at most once a second (sim time) per ``key`` (default: the text itself)."""
        key = text if key is None else key
        last = self._warned.get(key)
        if last is not None and self.t_us - last < 1_000_000:
            return
        if len(self._warned) > 256:
            self._warned.clear()
        self._warned[key] = self.t_us
        self.statustext(severity, text)

    # ================================================================== periodic output
    def publish(self, t_us: int, truth, command=None):
        """Called after every controller update: refresh the status and send the streams that are due."""
        self.t_us = int(t_us)
        self.truth, self.command = truth, command
        self._snap = None
        self._refresh_status()
        self._check_gcs_link()
        self._check_setpoint_stream()
        self.missions.poll()
        tick = self.t_us // self.tick_us
        if tick >= self._next_due:          # most ticks nothing is due: skip the walk over the streams
            for s in self._streams.values():
                if s.ticks and tick >= s.next_tick:
                    s.next_tick = tick + s.ticks
                    self._send_named(s.name)
            self._next_due = min((s.next_tick for s in self._streams.values() if s.ticks), default=tick + 1)
        if self._pending:
            pending, self._pending = self._pending, []
            for name in pending:
                self._send_named(name)
        if self._tlog is not None:
            self._tlog.maybe_flush()

    def _refresh_status(self):
        """Read the autopilot's status; send its messages, and HEARTBEAT/EXTENDED_SYS_STATE on change."""
        try:
            st = self.ap.status()
        except Exception:
            self._internal_error("status()")
            return
        self.status = st
        for item in st.messages or ():
            try:
                sev, text = item
            except (TypeError, ValueError):
                sev, text = mavlink.MAV_SEVERITY_INFO, str(item)
            self.statustext(sev, text)
        self.missions.on_status(st)
        if self.truth is None:
            return
        key = (self.persona.custom_mode(st.mode), bool(st.armed), self._crashed())
        if key != self._last_hb_key:
            self._last_hb_key = key
            self._send_now("HEARTBEAT")
        ext = (int(st.vtol_state), int(st.landed_state))
        if ext != self._last_ext_key:
            self._last_ext_key = ext
            self._send_now("EXTENDED_SYS_STATE")

    def _send_now(self, name: str):
        """Send a stream's message out of turn and restart its period from now."""
        self._send_named(name)
        s = self._streams.get(name)
        if s is not None and s.ticks:
            s.next_tick = self.t_us // self.tick_us + s.ticks

    def event(self, t_us: int, text: str):
        """A simulation event (crash...): a CRITICAL STATUSTEXT."""
        self.t_us = max(self.t_us, int(t_us))
        self.statustext(mavlink.MAV_SEVERITY_CRITICAL, str(text))

    # ------------------------------------------------------------------ snapshot of derived values
    def _snapshot(self):
        if self._snap is None:
            tr = self.truth
            n, e, d = tr.position_ned_m.tolist()
            lat, lon, alt = self.geo.to_geodetic(n, e, d)
            rates = tuple(tr.rates_radps.tolist())
            if self.info.tailsitter and self.status is not None and self.status.vtol_state in (
                    VtolState.MC, VtolState.UNDEFINED):
                # like ArduPilot's tail-sitter VTOL view: hovering nose-up reads level
                roll, pitch, yaw = _euler(_hover_view(tr.quaternion))
                rates = (rates[2], rates[1], -rates[0])
            else:
                roll, pitch, yaw = _euler(tr.quaternion)
            v = tr.velocity_ned_mps.tolist()
            self._snap = dict(lat=lat, lon=lon, alt=alt, rel=-d, roll=roll, pitch=pitch, yaw=yaw, rates=rates,
                              hdg=yaw % (2.0 * math.pi), gs=math.hypot(v[0], v[1]), ms=self.t_us // 1000, v=v)
        return self._snap

    def _send_named(self, name: str):
        if name == "AUTOPILOT_VERSION":
            self._send(self._autopilot_version())
            return
        if self.truth is None or self.status is None:
            if name not in self._pending:
                self._pending.append(name)
            return
        build = getattr(self, "_msg_" + name.lower())
        try:
            msg = build()
        except struct.error:                 # a field out of its type's range (packed by the builder)
            self.stats.tx_encode_errors += 1
            return
        if msg is not None:
            self._send(msg)

    # ------------------------------------------------------------------ message builders
    def _base_mode(self) -> int:
        st = self.status
        m = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if st.armed:
            m |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if st.mode in _GUIDED_FLAG_MODES:
            m |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if st.mode == Mode.AUTO:
            m |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        return m

    def _msg_heartbeat(self):
        st = self.status
        if self._crashed():
            state = mavlink.MAV_STATE_EMERGENCY
        else:
            state = mavlink.MAV_STATE_ACTIVE if st.armed else mavlink.MAV_STATE_STANDBY
        return self._enc.heartbeat(self.persona.mav_type(self.info.tailsitter), self.persona.autopilot,
                                   self._base_mode(), self.persona.custom_mode(st.mode), state, 3)

    def _msg_attitude(self):
        s = self._snapshot()
        w = s["rates"]
        return self._enc.attitude(s["ms"], s["roll"], s["pitch"], s["yaw"], w[0], w[1], w[2])

    def _msg_attitude_quaternion(self):
        q, w = self.truth.quaternion.tolist(), self.truth.rates_radps.tolist()
        return self._enc.attitude_quaternion(self._snapshot()["ms"], q[0], q[1], q[2], q[3], w[0], w[1], w[2],
                                             (0.0, 0.0, 0.0, 0.0))

    def _msg_global_position_int(self):
        s = self._snapshot()
        v = s["v"]
        return self._enc.global_position_int(
            s["ms"], _clamp_int(s["lat"] * 1e7, -900000000, 900000000),
            _clamp_int(s["lon"] * 1e7, -1800000000, 1800000000),
            _clamp_int(s["alt"] * 1000, -INT32_MAX, INT32_MAX), _clamp_int(s["rel"] * 1000, -INT32_MAX, INT32_MAX),
            _clamp_int(v[0] * 100, -32767, 32767), _clamp_int(v[1] * 100, -32767, 32767),
            _clamp_int(v[2] * 100, -32767, 32767), _clamp_int(math.degrees(s["hdg"]) * 100, 0, 35999))

    def _msg_local_position_ned(self):
        s, p = self._snapshot(), self.truth.position_ned_m.tolist()
        v = s["v"]
        return self._enc.local_position_ned(s["ms"], p[0], p[1], p[2], v[0], v[1], v[2])

    def _msg_gps_raw_int(self):
        s = self._snapshot()
        v = s["v"]
        cog = UINT16_MAX if s["gs"] < 0.2 else _clamp_int(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100, 0, 35999)
        alt_mm = _clamp_int(s["alt"] * 1000, -INT32_MAX, INT32_MAX)
        return self._enc.gps_raw_int(
            self.t_us, mavlink.GPS_FIX_TYPE_3D_FIX, _clamp_int(s["lat"] * 1e7, -900000000, 900000000),
            _clamp_int(s["lon"] * 1e7, -1800000000, 1800000000), alt_mm, 80, 120,
            _clamp_int(s["gs"] * 100, 0, UINT16_MAX - 1), cog, 14, alt_mm, 300, 500, 100, 0, 0)

    def _throttle_pct(self) -> int:
        cmd, tr = self.command, self.truth
        if cmd is None or self.info.n_rotors == 0 or not tr.battery_V > 0:
            return 0
        duty = [min(1.0, max(0.0, v / tr.battery_V)) for v in _floats(cmd.motor_voltage_V)]
        return _clamp_int(100.0 * sum(duty) / len(duty), 0, 100)

    def _msg_vfr_hud(self):
        s = self._snapshot()
        v = s["v"]
        return self._enc.vfr_hud(float(self.truth.airspeed_mps), s["gs"],
                                 _clamp_int(math.degrees(s["hdg"]), 0, 359), self._throttle_pct(),
                                 s["alt"], -float(v[2]))

    def _battery_fields(self):
        tr = self.truth
        mv = _clamp_int(tr.battery_V * 1000, 0, UINT16_MAX - 1, UINT16_MAX)
        ca = _clamp_int(tr.battery_A * 100, -32767, 32767, -1)
        pct = _clamp_int(tr.battery_soc * 100, 0, 100, -1)
        return mv, ca, pct

    def _msg_sys_status(self):
        st, tr, info = self.status, self.truth, self.info
        mv, ca, pct = self._battery_fields()
        present = _SENSORS | _CONTROL | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        enabled = _SENSORS | (_CONTROL if st.armed else 0) | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        health = present
        if not self._prearm_ok():
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if tr.battery_V < info.battery_min_cell_V * info.battery_cells:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        if self._crashed():
            health &= ~_CONTROL
        load = int(getattr(self, "load_permille", 0) or 0)
        return self._enc.sys_status(present, enabled, health, _clamp_int(load, 0, 1000), mv, ca, pct,
                                    0, 0, self.stats.rx_bad % 65536, 0, 0, 0)

    def _prearm_ok(self) -> bool:
        """The pre-arm checks the core makes (MAVSDK's ``is_armable``): not crashed, battery above BATT_LOW_PCT."""
        tr = self.truth
        low = float(getattr(getattr(self.ap, "p", None), "batt_low_pct", 0.0))
        return not self._crashed() and tr.battery_soc * 100.0 >= low

    def _crashed(self) -> bool:
        """A crash is shown: the autopilot's latch (cleared by a reboot), or for an autopilot that
        keeps none, the simulator's crash flag."""
        if self._core_crash_latch:
            return getattr(self.ap, "crash_reason", None) is not None
        return self.truth is not None and bool(self.truth.crashed)

    def _msg_mission_current(self):
        return self.missions.current_message()

    def _msg_battery_status(self):
        tr, info = self.truth, self.info
        mv, ca, pct = self._battery_fields()
        cells = max(1, int(info.battery_cells))
        cell_mv = _clamp_int(tr.battery_V / cells * 1000, 0, UINT16_MAX - 1, UINT16_MAX)
        volts = [cell_mv if i < min(cells, 10) else UINT16_MAX for i in range(10)]
        ext = [0] * 4
        used_mah = _clamp_int((1.0 - tr.battery_soc) * info.battery_capacity_Ah * 1000, 0, INT32_MAX, -1)
        return self._enc.battery_status(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                        32767, volts, ca, used_mah, -1, pct, 0,
                                        mavlink.MAV_BATTERY_CHARGE_STATE_OK, ext, 0, 0)

    def _msg_home_position(self):
        lat, lon, alt = self.home
        return self._enc.home_position(_clamp_int(lat * 1e7, -900000000, 900000000),
                                       _clamp_int(lon * 1e7, -1800000000, 1800000000),
                                       _clamp_int(alt * 1000, -INT32_MAX, INT32_MAX), 0.0, 0.0, 0.0,
                                       (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, self.t_us)

    def _msg_extended_sys_state(self):
        st = self.status
        return self._enc.extended_sys_state(int(st.vtol_state), int(st.landed_state))

    def _msg_servo_output_raw(self):
        cmd, tr, info = self.command, self.truth, self.info
        pwm = [0] * 16
        if cmd is not None:
            bus = float(tr.battery_V)
            k = 0
            for v in _floats(cmd.motor_voltage_V):
                duty = min(1.0, max(0.0, v / bus)) if bus > 0 and math.isfinite(v) else 0.0
                if k < 16:
                    pwm[k] = int(round(1000 + 1000 * duty))
                k += 1
            for j, d in enumerate(_floats(cmd.servo_rad)):
                lo, hi = info.servo_limits_rad[j] if j < len(info.servo_limits_rad) else (-0.5, 0.5)
                d = d if math.isfinite(d) else 0.0
                frac = d / hi if d >= 0 else -d / lo if lo < 0 else 0.0
                if k < 16:
                    pwm[k] = _clamp_int(1500 + 500 * frac, 1000, 2000)
                k += 1
        return self._enc.servo_output_raw(self.t_us % (1 << 32), 0, *pwm)

    def _msg_system_time(self):
        return self._enc.system_time(self._clock(self.t_us), self._snapshot()["ms"] % (1 << 32))

    def _msg_position_target_local_ned(self):
        tgt = self.status.target_ned_m
        if tgt is None:
            return None
        return self._enc.position_target_local_ned(self._snapshot()["ms"], mavlink.MAV_FRAME_LOCAL_NED,
                                                   _TM_POSITION_ONLY, float(tgt[0]), float(tgt[1]),
                                                   float(tgt[2]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _msg_position_target_global_int(self):
        tgt = self.status.target_ned_m
        if tgt is None:
            return None
        lat, lon, alt = self.geo.to_geodetic(float(tgt[0]), float(tgt[1]), float(tgt[2]))
        return self._enc.position_target_global_int(
            self._snapshot()["ms"], mavlink.MAV_FRAME_GLOBAL_INT, _TM_POSITION_ONLY,
            _clamp_int(lat * 1e7, -900000000, 900000000), _clamp_int(lon * 1e7, -1800000000, 1800000000),
            alt, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _autopilot_version(self):
        name = self.info.name.encode()[:8].ljust(8, b"\0")
        return self.mav.autopilot_version_encode(_CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, list(name),
                                                 [0] * 8, [0] * 8, 0, 0, 0x5155_4144_0000 + self.sysid)

    # ================================================================== receiving
    def receive(self, t_us: int | None = None) -> int:
        """Read and handle every waiting datagram (bounded per call); returns how many were read."""
        if t_us is not None:
            self.t_us = max(self.t_us, int(t_us))
        n = 0
        eps = self.endpoints
        if self._poll is not None:
            try:
                ready = self._poll.poll(0)
            except (OSError, ValueError):
                ready = None
            if not ready:
                return 0
            fds = [fd for fd, _ev in ready]
            eps = [ep for ep in eps if ep.sock.fileno() in fds]
        for ep in eps:
            budget = self.MAX_DATAGRAMS_PER_CALL
            while budget > 0:
                try:
                    data, addr = ep.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:          # e.g. ICMP errors reported on the socket: ignore
                    break
                budget -= 1
                n += 1
                ep.learn(addr)
                self._datagram(data)
        return n

    def _datagram(self, data: bytes):
        st = self.stats
        st.rx_datagrams += 1
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False
        try:
            msgs = p.parse_buffer(data) or ()
        except Exception:
            st.rx_bad += 1
            return
        for m in msgs:
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                st.rx_bad += 1
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                st.rx_unknown += 1
                self._tlog_in(m)
                continue
            if m.get_srcSystem() == self.sysid and m.get_srcComponent() == self.compid:
                continue     # our own packets looped back
            st.rx_packets += 1
            self._tlog_in(m)
            handler = self._handlers.get(mtype)
            if handler is None:
                continue
            try:
                handler(m)
            except Exception:
                st.rx_handler_errors += 1
                if st.rx_handler_errors <= 20:
                    print(f"mavlink_face: error handling {mtype}:", file=sys.stderr)
                    traceback.print_exc(file=sys.stderr)

    def _tlog_in(self, m):
        if self._tlog is not None:
            try:
                self._tlog.write(self._clock(self.t_us), bytes(m.get_msgbuf()))
            except Exception:
                pass

    def _for_us(self, target_system, target_component) -> bool:
        ok = target_system in (0, self.sysid) and target_component in (0, self.compid)
        if not ok:
            self.stats.rx_other_target += 1
        return ok

    def _internal_error(self, what: str):
        print(f"mavlink_face: autopilot {what} raised:", file=sys.stderr)
        traceback.print_exc(file=sys.stderr)

    # ------------------------------------------------------------------ calling the autopilot
    def _call(self, method: str, *args):
        """Call an autopilot command method -> (MAV_RESULT, reason)."""
        fn = getattr(self.ap, method, None)
        if fn is None:
            return UNSUPPORTED, f"{method} not supported by this autopilot"
        if method != "set_parameter" and getattr(self.ap, "gcs_failsafe", False) is True:
            return FAILED, "GCS failsafe: send HEARTBEATs first"
        try:
            r = fn(*args)
        except Exception as exc:
            self._internal_error(method)
            return FAILED, f"{method}: internal error ({type(exc).__name__})"
        if r.accepted:
            return ACCEPTED, ""
        return (DENIED if r.denied else FAILED), (r.reason or f"{method} refused")

    def _current_ned(self):
        if self.truth is None:
            return 0.0, 0.0, 0.0
        p = self.truth.position_ned_m
        return float(p[0]), float(p[1]), float(p[2])

    def _ack(self, command: int, result: int, src, reason: str = "", label: str = ""):
        self.stats.acks[result] = self.stats.acks.get(result, 0) + 1
        self._send(self.mav.command_ack_encode(_clamp_int(command, 0, UINT16_MAX), result, 0, 0, src[0], src[1]))
        if reason and result in (DENIED, FAILED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED):
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"{label}: {reason}" if label else reason)
        if self.truth is not None:
            self._refresh_status()

    # ------------------------------------------------------------------ message handlers
    def _on_heartbeat(self, m):
        # peers are learned from any packet; HEARTBEATs of non-autopilots (ground stations) feed the GCS failsafe
        if m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            return
        self._gcs_hb_us = self.t_us
        self._gcs_hb_wall = time.monotonic()
        if self._gcs_lost:
            self._gcs_lost = False
            self._failsafe_call("gcs_link_restored")

    def _failsafe_call(self, method: str):
        fn = getattr(self.ap, method, None)
        if fn is None:
            return
        try:
            fn()
        except Exception:
            self._internal_error(method)
        if self.truth is not None:
            self._refresh_status()

    def _check_gcs_link(self):
        """Declare the GCS lost after FS_GCS_TIMEOUT s of sim time without its HEARTBEAT (see the docs)."""
        if self._gcs_hb_us is None or self._gcs_lost or not hasattr(self.ap, "gcs_link_lost"):
            return
        timeout = float(getattr(getattr(self.ap, "p", None), "fs_gcs_timeout_s", 5.0))
        if self.t_us - self._gcs_hb_us < timeout * 1e6:
            return
        if time.monotonic() - self._gcs_hb_wall < min(timeout, self.GCS_MIN_WALL_GAP_S):
            return           # a 1 Hz (wall-clock) ground station is not lost because the sim runs fast
        self._gcs_lost = True
        self._failsafe_call("gcs_link_lost")

    def _on_command_long(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(m.command, params, None, False, (m.get_srcSystem(), m.get_srcComponent()))

    def _on_command_int(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)
        self._command(m.command, params, m.frame, True, (m.get_srcSystem(), m.get_srcComponent()))

    def _command(self, command, params, frame, is_int, src):
        self.stats.commands += 1
        handler = self._commands.get(command)
        label = _cmd_name(command)
        if handler is None:
            self._ack(command, UNSUPPORTED, src)
            return
        self._after_ack = []
        try:
            result, reason = handler(params, frame, is_int)
        except Exception as exc:
            self._internal_error(f"command {label}")
            result, reason = FAILED, f"internal error ({type(exc).__name__})"
        self._ack(command, result, src, reason, label)
        after, self._after_ack = self._after_ack, []
        for fn in after:          # answers that follow the ACK (requested messages)
            fn()

    def _on_set_mode(self, m):
        if m.target_system not in (0, self.sysid):
            self.stats.rx_other_target += 1
            return
        result, reason = self._set_mode(*self.persona.decode_custom_mode(m.custom_mode))
        # like ArduPilot: answered with a COMMAND_ACK whose command is the SET_MODE message id (11)
        self._ack(mavlink.MAVLINK_MSG_ID_SET_MODE, result, (m.get_srcSystem(), m.get_srcComponent()), reason,
                  "Set mode")

    def _set_mode(self, mode, key, why):
        """Switch the core to ``mode`` for the persona's mode ``key`` (see :mod:`autopilot.persona`)."""
        if mode is None:
            return DENIED, why
        offboard = key == (PX4.OFFBOARD, 0)
        if offboard:
            pend = self._sp_pending
            if pend is None or time.monotonic() - pend[1] > 1.0:
                return DENIED, "Offboard needs a setpoint stream first"
        res = self._call("set_mode", mode)
        if res[0] == ACCEPTED:
            self.persona.remember(key, mode)
            self._end_setpoint_stream()     # a chosen mode ends a stream (Offboard starts a new one below)
            if offboard:
                self._sp_pending = None
                self._sp_run, self._sp_stream = 3, True
                res = self._call("goto", *pend[0], None)
        return res

    # ------------------------------------------------------------------ commands
    def _cmd_arm_disarm(self, p, frame, is_int):
        if not _finite(p[0]) or p[0] not in (0.0, 1.0):
            return DENIED, "param1 must be 1 (arm) or 0 (disarm)"
        force = _finite(p[1]) and int(p[1]) == FORCE_MAGIC
        return self._call("arm" if p[0] == 1.0 else "disarm", force)

    def _cmd_takeoff(self, p, frame, is_int):
        alt = p[6]
        if isinstance(alt, float) and math.isnan(alt):
            # PX4 takes off to MIS_TAKEOFF_ALT (our TKOFF_ALT); ArduPilot's NaN is --takeoff-alt
            p = getattr(self.ap, "p", None)
            if self.persona.px4 and p is not None and hasattr(p, "takeoff_altitude_m"):
                return self._call("takeoff", float(p.takeoff_altitude_m))
            return self._call("takeoff", self.default_takeoff_alt_m)
        if not _finite(alt):
            return DENIED, "altitude must be a finite number"
        if is_int:
            if frame in _FRAMES_AMSL:
                alt = alt - self.home[2]
            elif frame == mavlink.MAV_FRAME_LOCAL_NED:
                alt = -alt
            elif frame not in _FRAMES_REL + (mavlink.MAV_FRAME_MISSION,):
                return DENIED, f"frame {frame} not supported"
        return self._call("takeoff", float(alt))

    def _cmd_land(self, p, frame, is_int):
        res = self._call("land")
        if res[0] == ACCEPTED:
            lat, lon = p[4], p[5]
            given = (lat not in (0, INT32_MAX) and lon not in (0, INT32_MAX)) if is_int else \
                (_finite(lat, lon) and (lat != 0.0 or lon != 0.0))
            if given:
                self._warn_once_per_s("landing where it is: the landing position is ignored",
                                      mavlink.MAV_SEVERITY_NOTICE)
        return res

    def _cmd_rtl(self, p, frame, is_int):
        return self._call("return_to_launch")

    def _cmd_set_mode(self, p, frame, is_int):
        main, sub = p[1], p[2]
        if not _finite(main) or float(main) != int(main):
            return DENIED, f"mode {main} is not a mode number"
        sub = int(sub) if _finite(sub) and float(sub) == int(sub) else 0
        if self.persona.px4:
            return self._set_mode(*self.persona.decode(int(main), sub))
        return self._set_mode(*self.persona.decode(int(main)))

    def _cmd_set_mission_current(self, p, frame, is_int):
        return self.missions.set_current(p[0])

    def _cmd_mission_start(self, p, frame, is_int):
        first = p[0]
        if _finite(first) and first > 0:
            res = self.missions.set_current(first)
            if res[0] != ACCEPTED:
                return res
        return self._set_mode(Mode.AUTO, (PX4.AUTO, PX4.MISSION) if self.persona.px4 else None, "")

    def _cmd_reposition(self, p, frame, is_int):
        speed, flags = p[0], p[1]
        if _finite(speed) and speed > 0:
            spd = float(speed)
        elif (isinstance(speed, float) and math.isnan(speed)) or (_finite(speed) and speed in (-1.0, 0.0)):
            spd = None
        else:
            return DENIED, "ground speed must be > 0, or -1 for the default"
        change_mode = _finite(flags) and (int(flags) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
        mode = self.status.mode if self.status is not None else None
        if not change_mode and mode != Mode.GUIDED:
            return FAILED, "not in GUIDED (set param2 bit 0 to switch)"
        cur = self._current_ned()
        x, y, z = p[4], p[5], p[6]
        if is_int:
            lat = None if x == INT32_MAX else x * 1e-7
            lon = None if y == INT32_MAX else y * 1e-7
            fr = mavlink.MAV_FRAME_GLOBAL if frame is None else frame
        else:
            lat = None if isinstance(x, float) and math.isnan(x) else x
            lon = None if isinstance(y, float) and math.isnan(y) else y
            fr = mavlink.MAV_FRAME_GLOBAL          # COMMAND_LONG: altitude AMSL
        for v in (lat, lon):
            if v is not None and not _finite(v):
                return DENIED, "latitude/longitude must be finite"
        if (lat is None) != (lon is None):
            return DENIED, "give both latitude and longitude, or neither"
        if lat is not None and not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return DENIED, "latitude/longitude out of range"
        if isinstance(z, float) and math.isnan(z):
            down = cur[2]
        elif not _finite(z):
            return DENIED, "altitude must be finite"
        elif fr in _FRAMES_AMSL:
            down = self.home[2] - float(z)
        elif fr in _FRAMES_REL:
            down = -float(z)
        else:
            return DENIED, f"frame {fr} not supported"
        if lat is None:
            n, e = cur[0], cur[1]
        else:
            n, e, _ = self.geo.to_ned(lat, lon, self.home[2])
        res = self._call("goto", n, e, down, spd)
        if res[0] == ACCEPTED:
            self.persona.remember((PX4.AUTO, PX4.LOITER), Mode.GUIDED)     # PX4 flies a reposition in Hold
            self._end_setpoint_stream()     # a commanded goto replaces a setpoint stream: no loss to fail safe on
        return res

    def _cmd_transition(self, p, frame, is_int):
        state = p[0]
        if not _finite(state) or int(state) not in (mavlink.MAV_VTOL_STATE_MC, mavlink.MAV_VTOL_STATE_FW):
            return DENIED, "param1 must be 3 (MC) or 4 (FW)"
        return self._call("transition", int(state) == mavlink.MAV_VTOL_STATE_FW)

    def _cmd_change_speed(self, p, frame, is_int):
        kind, speed = p[0], p[1]
        if isinstance(speed, float) and math.isnan(speed) or (_finite(speed) and speed == -1.0):
            return ACCEPTED, ""          # -1 / NaN: no change
        if not _finite(kind) or int(kind) not in (0, 1):
            return DENIED, "only airspeed (0) and ground speed (1) can be set"
        if not _finite(speed):
            return DENIED, "speed must be finite"
        return self._call("set_speed", float(speed))

    def _stream_of_id(self, msg_id):
        if not _finite(msg_id) or float(msg_id) != int(msg_id):
            return None
        return _MSG_NAME.get(int(msg_id))

    def _cmd_set_message_interval(self, p, frame, is_int):
        name = self._stream_of_id(p[0])
        if name is None:
            return DENIED, f"message {p[0]} is not available as a stream"
        us = p[1]
        if not _finite(us):
            return DENIED, "interval must be finite"
        s = self._streams[name]
        if us == -1:
            if name == "HEARTBEAT":
                return DENIED, "HEARTBEAT cannot be switched off"
            s.ticks = 0
        elif us == 0:
            s.ticks = s.default_ticks
            s.next_tick = self.t_us // self.tick_us
        elif us > 0:
            s.ticks = self._ticks_for_interval_us(us)
            s.next_tick = self.t_us // self.tick_us
        else:
            return DENIED, "interval must be > 0 us, 0 (default) or -1 (off)"
        self._next_due = 0
        return ACCEPTED, ""

    def _cmd_get_message_interval(self, p, frame, is_int):
        name = self._stream_of_id(p[0])
        if name is None:
            return DENIED, f"message {p[0]} is not available as a stream"
        s = self._streams[name]
        interval = s.ticks * self.tick_us if s.ticks else -1
        self._after_ack.append(lambda: self._send(self.mav.message_interval_encode(s.msg_id, interval)))
        return ACCEPTED, ""

    def _cmd_request_message(self, p, frame, is_int):
        name = self._stream_of_id(p[0])
        if name is None:
            return DENIED, f"message {p[0]} cannot be requested"
        self._after_ack.append(lambda: self._send_named(name))
        return ACCEPTED, ""

    def _cmd_request_capabilities(self, p, frame, is_int):
        self._after_ack.append(lambda: self._send_named("AUTOPILOT_VERSION"))
        return ACCEPTED, ""

    def _cmd_reboot(self, p, frame, is_int):
        """PREFLIGHT_REBOOT_SHUTDOWN: param1 1 reboots the autopilot (clearing a crash) and, in the
        SITL, puts the vehicle back at rest at home; anything else is UNSUPPORTED (as ArduPilot answers
        a param1 other than 1 or 3; there is no bootloader here).  FAILED while armed, as ArduPilot."""
        if not (_finite(p[0]) and p[0] == 1.0):
            return UNSUPPORTED, "only param1 1 (reboot the autopilot) is supported"
        reset = self.plant_reset
        res = self._call("reboot", reset is not None)
        if res[0] != ACCEPTED:
            return res
        if reset is not None:
            try:
                reset()
            except Exception:
                self._internal_error("plant reset")
        self._sp_stream, self._sp_pending, self._sp_run = False, None, 0
        return res

    # ------------------------------------------------------------------ data streams
    def _on_request_data_stream(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        group, rate, start = m.req_stream_id, m.req_message_rate, m.start_stop
        for name, (_hz, g) in STREAMS.items():
            if g is None or not (group == mavlink.MAV_DATA_STREAM_ALL or group == g):
                continue
            s = self._streams[name]
            if start and rate > 0:
                s.ticks = self._ticks_for_hz(rate)
                s.next_tick = self.t_us // self.tick_us
            elif start:
                s.ticks = s.default_ticks
            else:
                s.ticks = 0
        self._next_due = 0

    # ------------------------------------------------------------------ setpoints
    def _setpoint_allowed(self, what: str) -> bool:
        """Setpoints are flown in GUIDED (ArduPilot persona) or Offboard (PX4 persona)."""
        st = self.status
        if st is None or st.mode != Mode.GUIDED:
            if not self.persona.px4:
                self._warn_once_per_s(f"{what} ignored: not in GUIDED")
            return False
        if self.persona.px4 and not self.persona.is_offboard(st.mode):
            return False          # PX4: setpoints stream before Offboard is entered; kept, not flown
        return True

    def _setpoint_goto(self, what: str, ned):
        """A position setpoint: flown when allowed, else kept (PX4: for entering Offboard)."""
        now = time.monotonic()
        gap = now - self._sp_last_wall
        self._sp_run = self._sp_run + 1 if gap < 1.0 else 1
        self._sp_last_wall, self._sp_last_us = now, self.t_us
        if not self._setpoint_allowed(what):
            self._sp_pending = (tuple(float(v) for v in ned), now)
            return
        res = self._call("goto", ned[0], ned[1], ned[2], None)
        # three setpoints less than a second apart make a stream, whose loss is a failsafe (refused
        # ones are not flown: they make none)
        self._sp_stream = self._sp_stream or (self._sp_run >= 3 and res[0] == ACCEPTED)
        self._setpoint_result(what, res)

    def _end_setpoint_stream(self):
        """The ground station took control by a command: the stream being watched, if any, is over."""
        self._sp_stream = False
        self._sp_run = 0

    def _check_setpoint_stream(self):
        """FS_SP_TIMEOUT s of sim time (and as much wall time, at most 1.5 s) without a setpoint
        ends a stream being flown: the core's ``setpoint_stream_lost`` acts (FS_SP_ACTION)."""
        st = self.status
        if not self._sp_stream:
            return
        if st is None or st.mode != Mode.GUIDED or (self.persona.px4 and not self.persona.is_offboard(st.mode)):
            self._sp_stream = False        # left GUIDED/Offboard: no stream to lose
            return
        timeout = float(getattr(getattr(self.ap, "p", None), "fs_sp_timeout_s", 1.0))
        if self.t_us - (self._sp_last_us or 0) < timeout * 1e6:
            return
        if time.monotonic() - self._sp_last_wall < min(timeout, self.GCS_MIN_WALL_GAP_S):
            return
        self._sp_stream = False
        self._sp_run = 0
        self._failsafe_call("setpoint_stream_lost")

    def _setpoint_result(self, what: str, result):
        code, reason = result
        if code != ACCEPTED:
            # one a second per kind of refusal: a stream of targets that differ only in their numbers
            # (a slowly moving target below TGT_MIN_ALT) must not flood the link
            self._warn_once_per_s(f"{what}: {reason}", key=f"{what}: {_DIGITS.sub('#', str(reason))}")
        elif self.truth is not None:
            self._refresh_status()

    def _current_target(self):
        st = self.status
        if st is not None and st.target_ned_m is not None:
            t = st.target_ned_m
            return float(t[0]), float(t[1]), float(t[2])
        return self._current_ned()

    def _on_setpoint_local(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        what = "local setpoint"
        frame, mask = m.coordinate_frame, m.type_mask
        if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED):
            self._warn_once_per_s(f"{what}: frame {frame} not supported")
            return
        if not self.persona.px4 and not self._setpoint_allowed(what):
            return
        pos = [None if mask & (1 << i) else v for i, v in enumerate((m.x, m.y, m.z))]
        vel = [None if mask & (8 << i) else v for i, v in enumerate((m.vx, m.vy, m.vz))]
        if any(v is not None for v in pos):
            if not _finite(*[v for v in pos if v is not None]):
                self._warn_once_per_s(f"{what}: position not finite")
                return
            if frame == mavlink.MAV_FRAME_LOCAL_NED:
                base = self._current_target()
                ned = [base[i] if pos[i] is None else float(pos[i]) for i in range(3)]
            else:
                cur = self._current_ned()
                ned = [cur[i] + (0.0 if pos[i] is None else float(pos[i])) for i in range(3)]
            self._setpoint_goto(what, ned)
        elif any(v is not None for v in vel):
            if not _finite(*[v for v in vel if v is not None]):
                self._warn_once_per_s(f"{what}: velocity not finite")
                return
            vned = [0.0 if v is None else float(v) for v in vel]
            self._setpoint_result(what, self._call("set_velocity", *vned))
        else:
            self._warn_once_per_s(f"{what}: only position and velocity used")

    def _on_setpoint_global(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        what = "global setpoint"
        frame, mask = m.coordinate_frame, m.type_mask
        if frame not in _FRAMES_AMSL + _FRAMES_REL:
            self._warn_once_per_s(f"{what}: frame {frame} not supported")
            return
        if not self.persona.px4 and not self._setpoint_allowed(what):
            return
        if mask & _TM_POS != _TM_POS:
            base = self._current_target()
            n, e, d = base
            lat_used, lon_used, alt_used = not mask & 1, not mask & 2, not mask & 4
            if lat_used or lon_used:
                blat, blon, _ = self.geo.to_geodetic(n, e, d)
                lat = m.lat_int * 1e-7 if lat_used else blat
                lon = m.lon_int * 1e-7 if lon_used else blon
                if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                    self._warn_once_per_s(f"{what}: lat/lon out of range")
                    return
                n, e, _ = self.geo.to_ned(lat, lon, self.home[2])
            if alt_used:
                if not _finite(m.alt):
                    self._warn_once_per_s(f"{what}: altitude not finite")
                    return
                d = self.home[2] - float(m.alt) if frame in _FRAMES_AMSL else -float(m.alt)
            self._setpoint_goto(what, (n, e, d))
        elif mask & _TM_VEL != _TM_VEL:
            vel = [None if mask & (8 << i) else v for i, v in enumerate((m.vx, m.vy, m.vz))]
            if not _finite(*[v for v in vel if v is not None]):
                self._warn_once_per_s(f"{what}: velocity not finite")
                return
            self._setpoint_result(what, self._call("set_velocity", *[0.0 if v is None else float(v) for v in vel]))
        else:
            self._warn_once_per_s(f"{what}: only position and velocity used")

    # ------------------------------------------------------------------ missions (autopilot.mission_protocol)
    def _mission_handler(self, name: str):
        def handle(m):
            if self._for_us(m.target_system, m.target_component):
                getattr(self.missions, name)(m)
        return handle

    # ------------------------------------------------------------------ parameters
    def _param_values(self) -> dict:
        """name -> value: the autopilot's tunables (``parameters()``) and the face's SYSID_THISMAV."""
        vals = {}
        get = getattr(self.ap, "parameters", None)
        if get is not None:
            try:
                vals = dict(get())
            except Exception:
                self._internal_error("parameters()")
        vals[_pdefs.SYSID_NAME] = self.sysid
        order = [d.name for d in _pdefs.PARAMS if d.name in vals]
        return OrderedDict((n, vals[n]) for n in order + sorted(set(vals) - set(order)))

    def _param_value(self, name: str, vals: dict, alias: str | None = None):
        names = list(vals)
        d = _pdefs.BY_NAME.get(name)
        ptype = mavlink.MAV_PARAM_TYPE_INT32 if d is not None and d.type == _pdefs.INT32 else \
            mavlink.MAV_PARAM_TYPE_REAL32
        # like ArduPilot, integer parameters travel as their float value (C cast), typed INT32;
        # a parameter asked for by its persona alias is answered under that name
        self._send(self.mav.param_value_encode((alias or name).encode()[:16], float(vals[name]), ptype, len(names),
                                               names.index(name)))

    @staticmethod
    def _raw_param_id(m) -> str:
        """``param_id`` as sent (NUL padding removed)."""
        pid = m.param_id
        if isinstance(pid, (bytes, bytearray)):
            pid = pid.split(b"\0", 1)[0].decode("ascii", errors="replace")
        return str(pid).split("\0", 1)[0]

    def _param_id(self, m) -> str:
        """The parameter's own name (a persona alias, e.g. PX4's MIS_TAKEOFF_ALT, translated)."""
        pid = self._raw_param_id(m)
        return self.persona.param_aliases.get(pid, pid)

    def _alias(self, m, name: str):
        """The name the client used, when it is an alias of ``name`` (answers go back under it)."""
        pid = self._raw_param_id(m)
        return pid if pid != name else None

    def _on_param_request_list(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        vals = self._param_values()
        for name in vals:
            self._param_value(name, vals)

    def _on_param_request_read(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        vals = self._param_values()
        names = list(vals)
        if m.param_index >= 0:
            name = names[m.param_index] if m.param_index < len(names) else None
            what = f"index {m.param_index}"
        else:
            name = self._param_id(m)
            what = name
        if name in vals:
            self._param_value(name, vals, self._alias(m, name) if m.param_index < 0 else None)
        else:          # no PARAM_VALUE, as ArduPilot; say why
            self._warn_once_per_s(f"unknown parameter {what}")

    def _on_param_set(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        name = self._param_id(m)
        vals = self._param_values()
        if name not in vals:          # ArduPilot ignores it; we also say why (no PARAM_VALUE)
            self._warn_once_per_s(f"unknown parameter {name}")
            return
        d = _pdefs.BY_NAME.get(name)
        if d is not None and d.readonly:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param write denied ({name}): read-only")
        else:
            code, reason = self._call("set_parameter", name, float(m.param_value))
            if code == ACCEPTED:
                vals = self._param_values()
            else:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param {reason}" if reason else
                                f"Param write denied ({name})")
        self._param_value(name, vals, self._alias(m, name))      # the value now in force (unchanged when refused)


_DIGITS = re.compile(r"[-+]?\d+(\.\d*)?")

_SHORT = {mavlink.MAV_CMD_COMPONENT_ARM_DISARM: "Arm/disarm", mavlink.MAV_CMD_NAV_TAKEOFF: "Takeoff",
          mavlink.MAV_CMD_NAV_VTOL_TAKEOFF: "VTOL takeoff", mavlink.MAV_CMD_NAV_LAND: "Land",
          mavlink.MAV_CMD_NAV_VTOL_LAND: "VTOL land", mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: "RTL",
          mavlink.MAV_CMD_DO_SET_MODE: "Set mode", mavlink.MAV_CMD_DO_REPOSITION: "Reposition",
          mavlink.MAV_CMD_DO_VTOL_TRANSITION: "Transition", mavlink.MAV_CMD_DO_CHANGE_SPEED: "Speed",
          mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: "Interval", mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: "Interval",
          mavlink.MAV_CMD_REQUEST_MESSAGE: "Request", mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: "Request",
          mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: "Reboot"}


def _cmd_name(command: int) -> str:
    """A short label for STATUSTEXTs (they hold 50 characters)."""
    if command in _SHORT:
        return _SHORT[command]
    e = mavlink.enums.get("MAV_CMD", {}).get(command)
    name = e.name if e is not None else str(command)
    return name[len("MAV_CMD_"):] if name.startswith("MAV_CMD_") else name
