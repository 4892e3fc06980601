"""Small MAVLink microservices: protocol version, ping, time sync and the standard modes.

* **PROTOCOL_VERSION** (id 300), answered to ``MAV_CMD_REQUEST_MESSAGE`` and
  ``MAV_CMD_REQUEST_PROTOCOL_VERSION`` (519): version 200, min 100, max 200, both hashes zero
  (pymavlink carries no git hash of the definitions it was generated from).  pymavlink 2.4.50's
  dialects lack the message (it was work in progress in ``minimal.xml`` when they were
  generated), so its class is defined here from the definition in ``common.xml``; it is always
  sent as MAVLink 2, which is the point of the handshake: QGroundControl falls back to MAVLink 1
  when the answer does not come.
* **PING**: a request (target system and component 0) is answered with the same ``time_usec``
  and ``seq`` and the target fields set to the sender, as the ping protocol asks.  A PING
  addressed to us is an answer to a ping we never sent: ignored.
* **TIMESYNC**: a request (``tc1`` = 0) is answered with ``tc1`` = our time in ns and ``ts1``
  echoed.  Our time is the sim clock's calendar time (``SYSTEM_TIME.time_unix_usec`` x 1000): the
  one clock of ours a ground station can see in absolute terms, so the offset it estimates is
  the offset SYSTEM_TIME shows.  At a speed-up it runs faster than the wall clock, and a client's
  estimate drifts (MAVSDK resets it when it jumps).  Answers (``tc1`` != 0) are ignored.
* **Standard modes** (``AVAILABLE_MODES``, ``CURRENT_MODE``, ``AVAILABLE_MODES_MONITOR``, from
  pymavlink's ``development`` dialect, which has them): the persona's modes
  (:meth:`autopilot.mavlink.persona.Persona.available_modes`), requested all at once (param2 0)
  or by index from 1 (param2 k); CURRENT_MODE goes with every HEARTBEAT (1 Hz and on every mode
  or arming change); the set of modes never changes, so the monitor's ``seq`` is always 0 and it
  is only sent on request.
"""
from __future__ import annotations

import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.mavlink.wire import ACCEPTED, DENIED, _finite

try:        # the standard modes messages are in the development dialect of pymavlink 2.4
    from pymavlink.dialects.v20 import development as _dev
    _MODES_MSGS = all(hasattr(_dev, f"MAVLink_{n}_message")
                      for n in ("available_modes", "current_mode", "available_modes_monitor"))
except ImportError:                       # pragma: no cover - every pymavlink 2.4 has it
    _dev, _MODES_MSGS = None, False

__all__ = ["ServicesMixin", "MAVLink_protocol_version_message", "MSG_ID_PROTOCOL_VERSION", "STANDARD_MODES", "EXTRA_MESSAGES",
           "MSG_ID_AVAILABLE_MODES", "MSG_ID_CURRENT_MODE", "MSG_ID_AVAILABLE_MODES_MONITOR"]

MSG_ID_PROTOCOL_VERSION = 300
MSG_ID_AVAILABLE_MODES, MSG_ID_CURRENT_MODE, MSG_ID_AVAILABLE_MODES_MONITOR = 435, 436, 437
#: the standard modes microservice can be answered (the installed pymavlink has its messages)
STANDARD_MODES = _MODES_MSGS

#: MAVLink 2.0 spoken, 1.0 understood
PROTOCOL_VERSION, PROTOCOL_MIN, PROTOCOL_MAX = 200, 100, 200


class MAVLink_protocol_version_message(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (id 300) as ``common.xml`` defines it, laid out as pymavlink's generated classes.

    ``crc_extra`` 217 is the definition's checksum (name and fields in wire order, as mavgen makes it).
    """
    id = MSG_ID_PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = fieldnames
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: dict = {}
    fieldenums_by_name: dict = {}
    fieldunits_by_name: dict = {}
    native_format = bytearray(b"<HHHBB")
    orders = [0, 1, 2, 3, 4]
    lengths = [1, 1, 1, 8, 8]
    array_lengths = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int, min_version: int, max_version: int, spec_version_hash, library_version_hash):
        mavlink.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = self.instance_field
        self._instance_offset = self.instance_offset
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = list(spec_version_hash)
        self.library_version_hash = list(library_version_hash)

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra,
                          self.unpacker.pack(self.version, self.min_version, self.max_version,
                                             *self.spec_version_hash, *self.library_version_hash),
                          force_mavlink1=force_mavlink1)


#: message id -> class of the messages we send that the ardupilotmega dialect lacks (their CRC
#: extras are needed to frame them again, e.g. without their signature for the tlog)
EXTRA_MESSAGES = {MSG_ID_PROTOCOL_VERSION: MAVLink_protocol_version_message}
if _MODES_MSGS:
    EXTRA_MESSAGES.update({MSG_ID_AVAILABLE_MODES: _dev.MAVLink_available_modes_message,
                           MSG_ID_CURRENT_MODE: _dev.MAVLink_current_mode_message,
                           MSG_ID_AVAILABLE_MODES_MONITOR: _dev.MAVLink_available_modes_monitor_message})


class ServicesMixin:
    """The face's PING, TIMESYNC, PROTOCOL_VERSION and standard-modes answers (see the module notes)."""

    # ------------------------------------------------------------------ ping and time sync
    def _on_ping(self, m):
        if m.target_system != 0 or m.target_component != 0:
            return          # an answer to somebody's ping (we send none), or a ping for another node
        self._send(self.mav.ping_encode(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))

    def _on_timesync(self, m):
        if m.tc1 != 0:
            return          # an answer: we send no requests
        self._send(self.mav.timesync_encode(self._time_ns(), m.ts1))

    def _time_ns(self) -> int:
        """Our TIMESYNC time: the sim clock's calendar time (as SYSTEM_TIME), in ns."""
        return int(self._clock(self.t_us)) * 1000

    # ------------------------------------------------------------------ protocol version
    def _protocol_version(self):
        return MAVLink_protocol_version_message(PROTOCOL_VERSION, PROTOCOL_MIN, PROTOCOL_MAX, [0] * 8, [0] * 8)

    def _cmd_request_protocol_version(self, p, frame, is_int):
        self._after_ack.append(lambda: self._send(self._protocol_version()))
        return ACCEPTED, ""

    # ------------------------------------------------------------------ standard modes
    def _current_custom_mode(self) -> int:
        st = self.status
        return self.persona.custom_mode(st.mode) if st is not None else 0

    def _msg_current_mode(self):
        if not STANDARD_MODES or self.status is None:
            return None
        custom = self._current_custom_mode()
        std = next((m[0] for m in self.persona.available_modes() if m[1] == custom), 0)
        intended = getattr(self, "_intended_custom_mode", 0) or 0
        return _dev.MAVLink_current_mode_message(std, custom, intended)

    def _available_modes(self, index: int) -> list:
        modes = self.persona.available_modes()
        n = len(modes)
        picks = range(1, n + 1) if index == 0 else (index,)
        return [_dev.MAVLink_available_modes_message(n, k, modes[k - 1][0], modes[k - 1][1], modes[k - 1][2],
                                                     modes[k - 1][3].encode()) for k in picks]

    def _one_shot(self, msg_id: int, p):
        """What a MAV_CMD_REQUEST_MESSAGE for a message that is not a stream sends (a callable), a
        refusal ``(result, reason)``, or None: not a message we can send."""
        if msg_id == MSG_ID_PROTOCOL_VERSION:
            return lambda: self._send(self._protocol_version())
        if not STANDARD_MODES:
            return None
        if msg_id == MSG_ID_AVAILABLE_MODES:
            index = p[1]
            n = len(self.persona.available_modes())
            if not _finite(index) or float(index) != int(index) or not 0 <= int(index) <= n:
                return DENIED, f"mode index {index} not 0 (all) or 1..{n}"
            msgs = self._available_modes(int(index))
            return lambda: [self._send(msg) for msg in msgs]
        if msg_id == MSG_ID_CURRENT_MODE:
            return lambda: self._send_current_mode()
        if msg_id == MSG_ID_AVAILABLE_MODES_MONITOR:
            return lambda: self._send(_dev.MAVLink_available_modes_monitor_message(0))
        return None

    def _send_current_mode(self):
        msg = self._msg_current_mode()
        if msg is not None:
            self._send(msg)
