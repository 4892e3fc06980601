"""The autopilot's MAVLink face: telemetry out, commands in, over UDP (MAVLink 2, pymavlink).

The package :mod:`autopilot.mavlink` is the only part of ``autopilot/`` that imports pymavlink.  It turns an
:class:`~autopilot.api.AutopilotStatus` and a truth sample into telemetry, and
MAVLink commands and setpoints into calls of the autopilot's command methods
(``arm``, ``set_mode``, ``takeoff``, ``goto`` ...), answering each command with
a ``COMMAND_ACK``.  PWM, degrees-E7, centidegrees and the other MAVLink units
appear only here.

The face is one class, :class:`MavlinkFace`, assembled from one module per concern:
:mod:`~autopilot.mavlink.telemetry`, :mod:`~autopilot.mavlink.commands`,
:mod:`~autopilot.mavlink.setpoints`, :mod:`~autopilot.mavlink.manual` (joystick input),
:mod:`~autopilot.mavlink.param_protocol`,
:mod:`~autopilot.mavlink.mission_protocol` and :mod:`~autopilot.mavlink.ftp` (MAVLink FTP); this module holds the links, the receive path, the
tlog and the GCS failsafe.

Links
-----
UDP only, non-blocking sockets, no threads.  An *out* endpoint (``--out``)
sends to a fixed address from an ephemeral local port and answers whatever
comes back to that port; a *listen* endpoint (``--listen``) binds an address
and sends telemetry to every peer that has sent it a valid packet (at most 16;
peers that sent a HEARTBEAT are kept ahead of the others, see
:class:`~autopilot.mavlink.wire._Endpoint`).  Every packet is packed once and
sent to all peers (one sequence number stream); answers to requests (a
parameter list or value, a mission item, a requested message) go to the
requester only.  Each received datagram is parsed on its own (a garbage
datagram cannot corrupt the next one) with pymavlink's robust parser; bad
CRCs, bad prefixes and unknown message ids are counted and dropped; a handler
that raises is counted and logged, never propagated.

Budgets
-------
Input is bounded by time and work, not by what arrives: each tick, reading and
handling stop once ``RX_BUDGET_SHARE`` of the tick's wall-clock period is used
(or ``RX_MAX_DATAGRAMS_PER_TICK`` datagrams read, ``RX_MAX_PACKETS_PER_TICK``
packets parsed); the rest waits in the socket buffers, where the kernel drops
what overflows.  Each source address has a token bucket (generous for a fixed
or heartbeat peer, stricter for others); a datagram from a source over its rate
is dropped unparsed, and a datagram's packets stop where its source's bucket
runs out; where the tick's budget runs out inside a datagram, its remaining
packets are kept and handled first at the next tick (nothing a budget stops is
lost: it waits, as input in the socket buffers does).  Output beyond the telemetry streams is bounded
too: a parameter list is sent ``PARAM_VALUES_PER_TICK`` at a time, a repeated
request merged into the list being sent, and at most ``TX_REPLIES_PER_TICK``
other answers leave a tick (a request repeated within one datagram is answered
once); what handlers send is inside the input budget, so a tick's MAVLink work
is that budget, its telemetry and at most ``PARAM_VALUES_PER_TICK`` values.  What is shed is counted in :class:`FaceStats` and reported (STATUSTEXT
and stderr) at most every ``SHED_REPORT_INTERVAL_S``.

Trust
-----
With a signing key (``signing_key``, or a SETUP_SIGNING) packets sent are signed and only
correctly signed packets are obeyed or make a peer; with ``gcs_sysids`` only those system ids
may command the vehicle or keep the GCS failsafe quiet (:mod:`autopilot.mavlink.trust`).
Without either, every sender is obeyed, as before.

Time
----
``time_boot_ms`` and ``time_usec`` fields are *sim* time since start;
``SYSTEM_TIME.time_unix_usec`` and the tlog timestamps are the sim clock's
calendar time (unix time at start + sim time), so a log recorded at any
speed-up replays at the simulated pace.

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

GCS failsafe
------------
The last HEARTBEAT of a non-autopilot (``MAV_AUTOPILOT_INVALID``) sender (a trusted one, see
*Trust*) is timed here; after
FS_GCS_TIMEOUT s of sim time (and at least min(timeout, 1.5) s of wall time) the face calls the
autopilot's ``gcs_link_lost()``, and ``gcs_link_restored()`` on the next one (docs/mavlink.md).
"""
from __future__ import annotations

import math
import select
import socket
import sys
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.geodesy import DEFAULT_HOME, FlatEarth

from autopilot.api import Mode
from autopilot.mavlink.commands import FORCE_MAGIC, CommandsMixin
from autopilot.mavlink.ftp import FtpMixin
from autopilot.mavlink.manual import ManualMixin
from autopilot.mavlink.mission_protocol import MissionProtocol
from autopilot.mavlink.param_protocol import ParamProtocolMixin
from autopilot.mavlink.persona import persona as make_persona
from autopilot.mavlink.services import ServicesMixin
from autopilot.mavlink.setpoints import SetpointsMixin
from autopilot.mavlink.signing import unsigned_copy
from autopilot.mavlink.tlog import TlogWriter
from autopilot.mavlink.telemetry import (_MSG_ID, _PACK, PERSONA_STREAM_RATES, STREAMS, TelemetryMixin, VehicleInfo,
                                         _Stream, mav_type_for)
from autopilot.mavlink.trust import TrustMixin
from autopilot.mavlink.wire import (ACCEPTED, DENIED, FAILED, UNSUPPORTED, _clamp_int, _Endpoint, _frame,
                                    heartbeat_like, parse_endpoint)

__all__ = ["MavlinkFace", "VehicleInfo", "STREAMS", "FORCE_MAGIC", "parse_endpoint", "mav_type_for"]

_START_BYTES = (mavlink.PROTOCOL_MARKER_V2, mavlink.PROTOCOL_MARKER_V1)


@dataclass
class FaceStats:
    """What the face received and sent (in ``run.json`` as ``mavlink``)."""
    rx_datagrams: int = 0
    rx_packets: int = 0
    rx_bad: int = 0
    rx_unknown: int = 0
    rx_other_target: int = 0
    rx_handler_errors: int = 0
    rx_unsigned: int = 0          # signing on: refused, no signature (autopilot.mavlink.trust)
    rx_bad_signature: int = 0     # signing on: refused, signature wrong
    rx_replayed: int = 0          # signing on: refused, timestamp not later than its stream's, or stale
    rx_untrusted: int = 0         # --gcs-sysid: control refused from another system id
    #: datagrams dropped unparsed: their source was over its rate
    rx_shed_rate: int = 0
    #: datagrams whose remaining packets were dropped (their source's rate ran out)
    rx_shed_cut: int = 0
    #: datagrams whose remaining packets waited for the next tick (the tick's input budget ran out)
    rx_carried: int = 0
    #: ticks whose input budget was used up with input left waiting in the socket buffers
    rx_budget_full: int = 0
    #: answers not sent: a repeat of a request earlier in the same datagram, or the tick's replies were used up
    tx_replies_shed: int = 0
    #: PARAM_REQUEST_LISTs merged into the list already being sent to their requester
    param_lists_merged: int = 0
    tx_packets: int = 0
    tx_encode_errors: int = 0
    commands: int = 0
    acks: dict = field(default_factory=dict)


class _BudgetParser(mavlink.MAVLink):
    """pymavlink's parser, handing out a datagram's packets one at a time while the face allows.

    ``parse_buffer`` returns an iterator instead of a list: each packet is handled before the next
    is parsed, and while bytes are left ``more()`` decides whether the datagram goes on (its
    source's rate, the tick's budget); the face drops the rest of a datagram its source's rate
    stopped and keeps, for the next tick, the rest of one the budget stopped.  An exception
    from pymavlink ends the datagram and calls ``on_error()``, as a failed ``parse_buffer`` counted
    the datagram bad.
    """

    def __init__(self, more, on_error):
        super().__init__(None)
        self.more, self.on_error = more, on_error

    def parse_buffer(self, s):
        return self._packets(s)

    def _packets(self, s):
        try:
            m = self.parse_char(s)
            while m is not None:
                yield m
                if not self.buf_len() or not self.more():     # asked only when bytes are left
                    return
                m = self.parse_char(b"")
        except Exception:
            self.on_error()


class MavlinkFace(TelemetryMixin, CommandsMixin, SetpointsMixin, ManualMixin, ParamProtocolMixin, ServicesMixin,
                  TrustMixin, FtpMixin):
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
    signing_key : bytes, optional
        The 32-byte MAVLink 2 signing key: packets sent are signed, unsigned ones refused
        (:mod:`autopilot.mavlink.trust`).  None: no signing until a SETUP_SIGNING sets a key.
    gcs_sysids : iterable of int or str, optional
        The ground stations' system ids whose control packets are obeyed and whose HEARTBEATs
        feed the GCS failsafe (``"255,250"``, ``"250-255"``); None: every sender's.
    """

    #: share of a tick's wall-clock period that reading and handling input may use, and its floor (s)
    RX_BUDGET_SHARE = 0.25
    RX_BUDGET_MIN_S = 0.0005
    #: at most this many datagrams read (shed ones too) and packets parsed a tick
    RX_MAX_DATAGRAMS_PER_TICK = 4000
    RX_MAX_PACKETS_PER_TICK = 1000
    #: datagrams read from one socket before the next ready socket has its turn
    RX_BATCH = 32
    #: answers to requests (parameter values read, mission items and counts, requested messages) a tick
    TX_REPLIES_PER_TICK = 20
    #: PARAM_VALUEs of parameter lists a tick (all requesters together), and lists sent at once (a
    #: newcomer replaces the oldest untrusted requester's list; a trusted one's gives way to trusted ones only)
    PARAM_VALUES_PER_TICK = 10
    PARAM_LISTS_MAX = 4
    #: shedding is reported (STATUSTEXT and stderr) at most this often, wall-clock seconds; ticks at the
    #: input budget alone (input delayed, not dropped by the face) only once this many have added up
    SHED_REPORT_INTERVAL_S = 5.0
    SHED_REPORT_FULL_TICKS = 10
    #: the GCS failsafe also needs this much wall-clock time without a HEARTBEAT (or FS_GCS_TIMEOUT if less)
    GCS_MIN_WALL_GAP_S = 1.5

    def __init__(self, autopilot, info: VehicleInfo, *, sysid: int = 1, compid: int = 1, home=DEFAULT_HOME,
                 outs=(("127.0.0.1", 14550),), listens=(), bind_address: str = "127.0.0.1", tlog_path=None,
                 stream_rates_hz: dict | None = None, default_takeoff_alt_m: float = 10.0,
                 persona: str = "ardupilot", signing_key: bytes | None = None, gcs_sysids=None,
                 ideal_sensors=None):
        if not 1 <= int(sysid) <= 255:
            raise ValueError(f"sysid must be 1..255, got {sysid}")
        self.ap = autopilot
        self.info = info
        self.persona = make_persona(persona)
        self.auto_mode = Mode.AUTO
        self.missions = MissionProtocol(self, home_item=self.persona.home_item)
        self.sysid, self.compid = int(sysid), int(compid)
        self._apply_persona_defaults()          # PX4's failsafe and geofence defaults (before a --params file)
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
        self._parser = _BudgetParser(self._rx_more, self._rx_parse_error)
        self._parser.robust_parsing = True
        self._init_trust(signing_key, gcs_sysids)      # the parser needs no key: signatures are checked on raw packets
        self.endpoints: list[_Endpoint] = []
        self._poll = None
        self.stats = FaceStats()
        self.tick_us = 10_000
        # input budget of the current tick (see receive)
        self._rx_budget_s = self.RX_BUDGET_SHARE * self.tick_us * 1e-6
        self._rx_tick = -1
        self._rx_spent_s = 0.0
        self._rx_reads = 0
        self._rx_packets = 0
        self._rx_deadline = 0.0
        #: this tick's input budget is used up: input waits in the socket buffers until the next tick
        self.input_saturated = False
        self._rx_src = None              # (endpoint, address, trusted) of the datagram being handled
        self._rx_seq = 0                 # the number of the datagram being handled (its rest keeps it)
        #: the tick's budget stopped the datagram being handled: the rest is kept for the next tick
        self._rx_cut_by_budget = False
        #: (endpoint, address, trusted, bytes): the rest of a datagram the budget stopped, handled first next tick
        self._rx_pending = None
        self._rx_from = None             # (endpoint, address): where answers to it go
        self._rx_heartbeat = False
        self._rx_signed = False          # the datagram being handled held a correctly signed packet
        self._tx_tick = -1
        self._tx_replies = 0
        self._tx_keys: set = set()
        #: requester -> [next index, values left, count, trusted requester, datagram that last asked]
        self._param_lists: OrderedDict = OrderedDict()
        #: requester -> the datagram that asked for its last finished list (its carried rest, handled
        #: over later ticks, asks for no new one)
        self._param_lists_done: OrderedDict = OrderedDict()
        self._shed_seen = (0, 0, 0, 0)
        self._shed_report_wall = -math.inf
        self._clock = None
        #: the clock (s) of the face's own timers (GCS and setpoint failsafes' wall-clock gap, Offboard
        #: entry, held sticks, mission uploads): monotonic wall time, or sim time on a stepped clock
        self._now = time.monotonic
        #: stepped clock: input is read only between steps, without a time budget (see open)
        self.stepped = False
        self._tlog: TlogWriter | None = None
        self.t_us = 0
        self.truth = None
        #: the truth sample of the tick before (for the ideal IMU's tick mean)
        self._prev_truth = None
        self.command = None
        self.status = None
        self._snap = None
        self._sens = None
        if ideal_sensors is None:
            from sitl.sensors.tick import IdealSensors
            ideal_sensors = IdealSensors(home_altitude_m=float(home[2]))
        #: the raw-sensor messages' readings when the truth carries none (``--sensors ideal``):
        #: :class:`sitl.sensors.tick.IdealSensors`, noiseless readings of two consecutive truth samples
        self.ideal_sensors = ideal_sensors
        self._streams: OrderedDict[str, _Stream] = OrderedDict()
        #: the streams' phase in ticks (:meth:`open`; a fleet's vehicle i: i)
        self.stagger_ticks = 0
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
            "MANUAL_CONTROL": self._on_manual_control,
            "RC_CHANNELS_OVERRIDE": self._on_rc_channels_override,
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
            "SETUP_SIGNING": self._on_setup_signing,
            "PING": self._on_ping,
            "TIMESYNC": self._on_timesync,
            "FILE_TRANSFER_PROTOCOL": self._on_file_transfer_protocol,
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
            mavlink.MAV_CMD_DO_FENCE_ENABLE: self._cmd_fence_enable,
            mavlink.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._cmd_reboot,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home_position,
            mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: self._cmd_request_protocol_version,
        }
        #: ``plant_reset()`` puts the simulated vehicle back at rest at home (None: the host cannot)
        self.plant_reset = None
        #: the state estimator the autopilot flies on (:class:`autopilot.estimation.onboard.OnboardEstimator`;
        #: None: it reads the truth): EKF_STATUS_REPORT, ESTIMATOR_STATUS and SYS_STATUS's health bits
        self.estimator = None
        # the crash state shown: the autopilot's latch when it keeps one, else the simulator's flag
        self._core_crash_latch = hasattr(autopilot, "crash_reason")
        self._after_ack: list = []
        self._intended_custom_mode = 0          # CURRENT_MODE: the custom mode last chosen by a client (0 unknown)
        self._gcs_hb_us: int | None = None      # sim time of the last GCS HEARTBEAT
        self._gcs_hb_wall = 0.0
        self._gcs_lost = False
        # setpoint stream (failsafe) and the PX4 persona's latest setpoint outside OFFBOARD
        self._sp_last_us: int | None = None
        self._sp_last_wall = 0.0
        self._sp_run = 0                 # consecutive setpoints less than a second (wall) apart
        self._sp_stream = False          # a stream is being flown: its loss triggers the failsafe
        self._sp_pending: tuple | None = None   # (autopilot calls, wall time) of the last setpoint not flown
        self._init_ftp()
        self._init_manual()

    # ================================================================== lifecycle
    def open(self, tick_us: int = 10_000, clock=None, tick_wall_s: float | None = None, stepped: bool = False,
             stagger_ticks: int = 0):
        """Create the sockets and the tlog; ``clock(t_us)`` gives the unix time (us) of a sim time;
        ``tick_wall_s``: the wall-clock period of a tick (default: the tick, i.e. real time), which
        the input budget is a share of.

        ``stagger_ticks``: the periodic streams start this many ticks late (a stream of period ``P``
        ticks is sent at the ticks ``k`` with ``k % P == stagger_ticks % P``, its rate unchanged) and the
        tlog's flushes as many ticks of wall time later: a fleet's vehicle *i* has *i*, so that the
        vehicles' 1 Hz messages and flushes do not all fall on one tick.  0 (a single vehicle): every
        stream starts at the first tick.  Staggered, a rate a client sets later and a message sent out
        of turn (a HEARTBEAT on a mode change) keep the stream's phase (see
        :meth:`~autopilot.mavlink.telemetry.TelemetryMixin._send_now`).

        ``stepped``: the host's clock advances only when a test asks (``--clock stepped``) and reads
        input only between steps.  The face's timers then run on sim time, not wall time, and a
        read has no time budget (each call is a budget window of its own, bounded by the datagram
        and packet counts), so the same packets between the same steps do the same thing, whatever
        the machine's speed."""
        if self._opened:
            return
        self.tick_us = int(tick_us)
        self.stepped = bool(stepped)
        if self.stepped:
            tick_wall_s = None
            self._now = lambda: self.t_us * 1e-6
        wall = self.tick_us * 1e-6 if tick_wall_s is None or not tick_wall_s > 0 else float(tick_wall_s)
        self._rx_budget_s = math.inf if self.stepped else max(self.RX_BUDGET_MIN_S, self.RX_BUDGET_SHARE * wall)
        self._tick_wall_s = wall
        self._clock = clock
        if self._clock is None:
            epoch = int(time.time() * 1e6)
            self._clock = lambda t_us, _e=epoch: _e + int(t_us)
        persona_rates = PERSONA_STREAM_RATES.get(self.persona.name, {})
        stagger = max(0, int(stagger_ticks))
        self.stagger_ticks = stagger
        for name, (hz, _group) in STREAMS.items():
            ticks = self._ticks_for_hz(self._rate_overrides.get(name, persona_rates.get(name, hz)))
            self._streams[name] = _Stream(name, _MSG_ID[name], ticks, ticks, stagger % ticks if ticks else 0)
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
                self._tlog = TlogWriter(self.tlog_path, on_error=self._tlog_failed,
                                        first_flush_s=stagger * wall if stagger else None)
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
        print(f"autopilot.mavlink: {message} ({self.tlog_path})", file=sys.stderr, flush=True)

    def _send(self, msg, to=None):
        """Pack ``msg`` once and send it to every peer, or only to ``to`` = (endpoint, address)."""
        signing = self._signer.key is not None
        if signing:
            self._signer.refresh()
        try:
            buf = _frame(msg, self.mav)
        except Exception:
            self.stats.tx_encode_errors += 1
            return
        self.mav.seq = (self.mav.seq + 1) % 256
        self.stats.tx_packets += 1
        if to is None:
            for ep in self.endpoints:
                ep.send(buf)
        else:
            to[0]._sendto(buf, to[1])
        if self._tlog is not None:
            self._tlog.write(self._clock(self.t_us), unsigned_copy(buf) if signing else buf)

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

    def event(self, t_us: int, text: str):
        """A simulation event (crash...): a CRITICAL STATUSTEXT."""
        self.t_us = max(self.t_us, int(t_us))
        self.statustext(mavlink.MAV_SEVERITY_CRITICAL, str(text))

    # ================================================================== receiving
    def receive(self, t_us: int | None = None) -> int:
        """Read and handle waiting datagrams within this tick's input budget; returns how many were read.

        Reading stops once the tick's share of time (``RX_BUDGET_SHARE`` of its wall-clock period,
        spread over all the calls of the tick) or its datagram or packet budget is used
        (:attr:`input_saturated`); the rest waits in the socket buffers for the next tick (the kernel
        drops what overflows them).  Ready sockets take turns, ``RX_BATCH`` datagrams each, so a
        flood on one does not starve the others.  A datagram whose source is over its rate
        (:meth:`~autopilot.mavlink.wire._Endpoint.take`) is dropped before it is parsed.
        """
        if t_us is not None:
            self.t_us = max(self.t_us, int(t_us))
        tick = self.t_us // self.tick_us
        if tick != self._rx_tick or self.stepped:
            self._rx_tick = tick
            self._rx_spent_s = 0.0
            self._rx_reads = self._rx_packets = 0
            self.input_saturated = False
            self._report_shedding()
        if self.input_saturated:
            return 0
        eps = self.endpoints
        if self._poll is not None:
            try:
                ready = self._poll.poll(0)
            except (OSError, ValueError):
                ready = None
            if not ready and self._rx_pending is None:
                return 0
            ready = ready or ()
            fds = [fd for fd, _ev in ready]
            eps = [ep for ep in eps if ep.sock.fileno() in fds]
        st = self.stats
        n = 0
        t0 = time.perf_counter()
        self._rx_deadline = deadline = t0 + self._rx_budget_s - self._rx_spent_s
        active = list(eps)
        try:
            if self._rx_pending is not None:
                # the rest of a datagram a budget stopped last tick goes before anything newer
                ep, addr, trusted, data = self._rx_pending
                self._rx_pending = None
                self._rx_packets += 1
                self._handle(ep, addr, trusted, data, continued=True)
                if self.input_saturated:
                    return n
            while active:
                for ep in tuple(active):
                    for _ in range(self.RX_BATCH):
                        now = time.perf_counter()
                        if (now >= deadline or self._rx_reads >= self.RX_MAX_DATAGRAMS_PER_TICK
                                or self._rx_packets >= self.RX_MAX_PACKETS_PER_TICK):
                            self._saturate()
                            return n
                        try:
                            data, addr = ep.sock.recvfrom(65535)
                        except (BlockingIOError, InterruptedError):
                            active.remove(ep)
                            break
                        except OSError:          # e.g. ICMP errors reported on the socket: ignore
                            active.remove(ep)
                            break
                        self._rx_reads += 1
                        n += 1
                        if not data or data[0] not in _START_BYTES:
                            # MAVLink over UDP sends whole packets: a datagram is not worth parsing otherwise
                            st.rx_datagrams += 1
                            st.rx_bad += 1
                            continue
                        trusted = ep.trusted(addr)
                        if not ep.take(addr, now, trusted, trusted or not heartbeat_like(data)):
                            st.rx_datagrams += 1
                            st.rx_shed_rate += 1
                            continue
                        self._rx_packets += 1
                        self._handle(ep, addr, trusted, data)
        finally:
            self._rx_spent_s += time.perf_counter() - t0
        return n

    def _handle(self, ep, addr, trusted: bool, data: bytes, continued: bool = False):
        """One admitted datagram: its packets handled; its source answered, and learned if it sent a
        valid one (with a signing key: a correctly signed one).  ``continued``: the rest of one that
        the tick's budget stopped (not counted again as a datagram).  If the budget stops this one,
        its remaining bytes are kept (``_rx_pending``) and handled first at the next tick."""
        st = self.stats
        valid = st.rx_packets
        self._rx_src, self._rx_from, self._rx_heartbeat = (ep, addr, trusted), (ep, addr), False
        self._rx_signed = False
        if not continued:                # a request repeated within one datagram is answered once
            self._rx_seq += 1
            self._tx_keys.clear()
        # answered before it is a peer (a first command gets its ACK); with a signing key only once a
        # packet of it verified (_note_signed), so refusals of unsigned packets go to the peers only
        ep.current = addr if self._signer.key is None else None
        try:
            self._datagram(data, continued)
            if self._rx_cut_by_budget:
                p = self._parser
                rest = bytes(p.buf[p.buf_index:])
                if rest:
                    self.stats.rx_carried += 1
                    self._rx_pending = (ep, addr, trusted, rest)
        finally:
            self._rx_cut_by_budget = False
            ep.current = self._rx_src = self._rx_from = None
        if st.rx_packets > valid and (self._signer.key is None or self._rx_signed):
            ep.learn(addr, self._rx_heartbeat, time.perf_counter())

    def _note_signed(self):
        self._rx_signed = True
        src = self._rx_src
        if src is not None:
            src[0].current = src[1]

    def _rx_more(self) -> bool:
        """Asked by the parser before each further packet of a datagram: within its source's rate and
        the tick's budget?  (Outside :meth:`receive`: always.)"""
        src = self._rx_src
        if src is None:
            return True
        now = time.perf_counter()
        if now >= self._rx_deadline or self._rx_packets >= self.RX_MAX_PACKETS_PER_TICK:
            # a budget, not the sender, stopped it: the rest waits for the next tick (see _handle)
            self._rx_cut_by_budget = True
            self._saturate()
            return False
        if not src[0].take(src[1], now, src[2]):
            self.stats.rx_shed_cut += 1
            return False
        self._rx_packets += 1
        return True

    def _rx_parse_error(self):
        self.stats.rx_bad += 1

    def _saturate(self):
        """The tick's input budget is used: stop reading until the next tick (counted when input is left)."""
        if self.input_saturated:
            return
        self.input_saturated = True
        try:
            waiting = self._rx_cut_by_budget or self._poll is None or bool(self._poll.poll(0))
        except (OSError, ValueError):
            waiting = True
        if waiting:          # not a tick merely slowed down (the machine busy elsewhere) with nothing left
            self.stats.rx_budget_full += 1

    def _report_shedding(self):
        """A STATUSTEXT and a line on stderr when input or answers were shed, or input kept waiting
        for ``SHED_REPORT_FULL_TICKS`` ticks, at most every ``SHED_REPORT_INTERVAL_S`` (wall clock)."""
        st = self.stats
        seen = (st.rx_shed_rate, st.rx_shed_cut, st.rx_budget_full, st.tx_replies_shed)
        if seen == self._shed_seen:
            return
        now = time.monotonic()
        if now - self._shed_report_wall < self.SHED_REPORT_INTERVAL_S:
            return
        counts = [a - b for a, b in zip(seen, self._shed_seen)]
        if not (counts[0] or counts[1] or counts[3]) and counts[2] < self.SHED_REPORT_FULL_TICKS:
            return               # a slow tick now and then (the machine busy elsewhere) is not a flood
        self._shed_seen, self._shed_report_wall = seen, now
        what = ("datagrams over their source's rate", "datagrams cut short", "ticks at the input budget",
                "replies")
        text = "MAVLink input shed: " + ", ".join(f"{n} {w}" for n, w in zip(counts, what) if n)
        print(f"autopilot.mavlink: {text}", file=sys.stderr)
        self.statustext(mavlink.MAV_SEVERITY_WARNING, text)

    def _reply_allowed(self, what) -> bool:
        """May the answer ``what`` (a hashable name) to the requester being handled go out?  Not if it
        answered the same request earlier in the same datagram, nor beyond ``TX_REPLIES_PER_TICK`` a tick."""
        tick = self.t_us // self.tick_us
        if tick != self._tx_tick:
            self._tx_tick, self._tx_replies = tick, 0
        key = (self._rx_from, what)
        if key in self._tx_keys or self._tx_replies >= self.TX_REPLIES_PER_TICK:
            self.stats.tx_replies_shed += 1
            return False
        self._tx_keys.add(key)
        self._tx_replies += 1
        return True

    def _datagram(self, data: bytes, continued: bool = False):
        st = self.stats
        if not continued:
            st.rx_datagrams += 1
        signing = self._signer.key is not None
        # signing on: only a correctly signed packet makes its sender a peer (see _handle)
        learn = self._note_signed if signing else None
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
            if signing and not self._authentic(m, learn):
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
                if self._admitted(m, mtype):
                    handler(m)
            except Exception:
                st.rx_handler_errors += 1
                if st.rx_handler_errors <= 20:
                    print(f"autopilot.mavlink: error handling {mtype}:", file=sys.stderr)
                    traceback.print_exc(file=sys.stderr)

    def _tlog_in(self, m):
        if self._tlog is not None:
            buf = m.get_msgbuf()
            if buf[0] == mavlink.PROTOCOL_MARKER_V2 and (buf[2] & 1 or buf[7:10] == b"\x00\x01\x00"):
                if m.get_type() == "SETUP_SIGNING":
                    return       # the spec: a key never goes into a log
                buf = unsigned_copy(buf)     # nor signatures
            try:
                self._tlog.write(self._clock(self.t_us), bytes(buf))
            except Exception:
                pass

    def _for_us(self, target_system, target_component) -> bool:
        ok = target_system in (0, self.sysid) and target_component in (0, self.compid)
        if not ok:
            self.stats.rx_other_target += 1
        return ok

    def _internal_error(self, what: str):
        print(f"autopilot.mavlink: autopilot {what} raised:", file=sys.stderr)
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

    # ------------------------------------------------------------------ message handlers
    def _on_heartbeat(self, m):
        # its sender becomes a heartbeat peer; HEARTBEATs of non-autopilots (ground stations) feed the GCS failsafe
        self._rx_heartbeat = True
        if m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            return
        self._gcs_hb_us = self.t_us
        self._gcs_hb_wall = self._now()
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
        if self._now() - self._gcs_hb_wall < min(timeout, self.GCS_MIN_WALL_GAP_S):
            return           # a 1 Hz (wall-clock) ground station is not lost because the sim runs fast
        self._gcs_lost = True
        self._failsafe_call("gcs_link_lost")

    # ------------------------------------------------------------------ missions (autopilot.mavlink.mission_protocol)
    def _mission_handler(self, name: str):
        def handle(m):
            if self._for_us(m.target_system, m.target_component):
                getattr(self.missions, name)(m)
        return handle
