"""MAVLink on the wire: endpoints, packet framing, result codes and field ranges.

The face packs every packet once and sends it to all peers (one sequence number stream).  The
periodic streams are packed straight from their encode arguments (:func:`_packer`) and framed here
(:func:`_frame`), which is a third of the cost of pymavlink's ``pack``; signed links go through
pymavlink.
"""
from __future__ import annotations

import math
import socket
import struct
import time
from collections import OrderedDict

from pymavlink.dialects.v20 import ardupilotmega as mavlink

INT32_MAX = 2 ** 31 - 1
UINT16_MAX = 65535

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED

_FRAMES_AMSL = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)

_FRAMES_REL = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
               mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)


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
    """One UDP socket, the peers it sends to and what each source may send it.

    Peers
        ``fixed`` ones (an ``--out`` address) are never dropped.  *Learned* ones, at most
        ``MAX_LEARNED``, are sources that sent a valid MAVLink packet, in two tiers: a source that
        sent a HEARTBEAT (a ground station, a companion computer) is a *heartbeat peer*, evicted
        only by another heartbeat peer (the least recently heard first), and not while it has been
        heard in the last ``HOLD_S`` (a peer that talks is not pushed out by newcomers, however
        many); any other source is an *ordinary* peer, evicted by any newcomer (the least recently
        heard ordinary peer first).  A newcomer that finds no peer to evict is answered but not
        added.  A source that sent only garbage never becomes a peer.  The source of the datagram
        being handled (``current``) is answered even before it is a peer, so a client's first
        command gets its ACK.
    Rates
        Every source has a token bucket of packets (:meth:`take`): ``TRUSTED_RATE_PPS`` and
        ``TRUSTED_BURST`` for a fixed or heartbeat peer, ``OTHER_RATE_PPS`` and ``OTHER_BURST`` for
        anyone else.  The other sources also share one bucket, ``OTHER_TOTAL_RATE_PPS``, so a flood
        from many addresses is shed as cheaply as one from a single address (a datagram that looks
        like a HEARTBEAT is not charged to it, so a ground station can still make itself known).
        The buckets of at most ``MAX_SOURCES`` sources are kept (least recently heard dropped
        first; a source seen again starts with a full bucket).
    """
    MAX_LEARNED = 16
    #: a heartbeat peer heard this recently keeps its place (under a flood the kernel drops most of its HEARTBEATs)
    HOLD_S = 30.0
    MAX_SOURCES = 256
    #: a GCS sends 50-200 packets/s, mission uploads and parameter bursts included: ten times that
    TRUSTED_RATE_PPS = 2000.0
    TRUSTED_BURST = 2000.0
    #: sources that have not sent a HEARTBEAT (a client's first packets, scripts without heartbeats)
    OTHER_RATE_PPS = 200.0
    OTHER_BURST = 400.0
    #: all those sources together
    OTHER_TOTAL_RATE_PPS = 1000.0
    OTHER_TOTAL_BURST = 1000.0

    def __init__(self, sock: socket.socket, label: str, fixed=()):
        self.sock = sock
        self.label = label
        self.fixed = list(fixed)
        #: address -> [heartbeat peer?, last heard (monotonic s)], least recently heard first
        self.learned: OrderedDict = OrderedDict()
        self.current = None
        self._buckets: OrderedDict = OrderedDict()     # address -> [tokens, time of the last refill]
        self._others = [self.OTHER_TOTAL_BURST, 0.0]     # the shared bucket of the untrusted sources
        self.tx_errors = 0

    def learn(self, addr, heartbeat: bool = False, now: float | None = None):
        """``addr`` sent a valid packet (``heartbeat``: a HEARTBEAT among them) at ``now`` (monotonic s):
        make it a peer or refresh it; returns whether it is one."""
        if addr in self.fixed:
            return True
        now = time.perf_counter() if now is None else now
        learned = self.learned
        peer = learned.get(addr)
        if peer is not None:
            peer[0] = peer[0] or heartbeat
            peer[1] = now
            learned.move_to_end(addr)
            return True
        if len(learned) >= self.MAX_LEARNED:
            victim = next((a for a, p in learned.items() if not p[0]), None)
            if victim is None and heartbeat:
                a, p = next(iter(learned.items()))
                victim = a if now - p[1] > self.HOLD_S else None
            if victim is None:
                return False        # heartbeat peers fill the table: answered, not added
            del learned[victim]
        learned[addr] = [heartbeat, now]
        return True

    def trusted(self, addr) -> bool:
        """A fixed peer or a heartbeat peer."""
        peer = self.learned.get(addr)
        return peer[0] if peer is not None else addr in self.fixed

    def take(self, addr, now: float, trusted: bool, shared: bool = True) -> bool:
        """Take one packet's token from ``addr``'s bucket (``now``: monotonic seconds) and, for an
        untrusted source (unless not ``shared``), from the others' shared bucket; False when one is empty."""
        if not trusted and shared:
            o = self._others
            tokens = o[0] + (now - o[1]) * self.OTHER_TOTAL_RATE_PPS
            o[0] = self.OTHER_TOTAL_BURST if tokens > self.OTHER_TOTAL_BURST else tokens
            o[1] = now
            if o[0] < 1.0:
                return False
            if not self.take(addr, now, False, False):
                return False
            o[0] -= 1.0
            return True
        b = self._buckets.get(addr)
        rate, burst = (self.TRUSTED_RATE_PPS, self.TRUSTED_BURST) if trusted else (self.OTHER_RATE_PPS,
                                                                                  self.OTHER_BURST)
        if b is None:
            b = self._buckets[addr] = [burst, now]
            if len(self._buckets) > self.MAX_SOURCES:
                self._buckets.popitem(last=False)
        else:
            self._buckets.move_to_end(addr)
            tokens = b[0] + (now - b[1]) * rate
            b[0] = burst if tokens > burst else tokens
            b[1] = now
        if b[0] < 1.0:
            return False
        b[0] -= 1.0
        return True

    def peers(self):
        return self.fixed + [a for a in self.learned if a not in self.fixed]

    def send(self, buf: bytes):
        for addr in self.fixed:
            self._sendto(buf, addr)
        for addr in self.learned:
            self._sendto(buf, addr)
        cur = self.current
        if cur is not None and cur not in self.learned and cur not in self.fixed:
            self._sendto(buf, cur)

    def _sendto(self, buf, addr):
        try:
            self.sock.sendto(buf, addr)
        except OSError:      # buffer full, nobody listening (ICMP), network down: drop, keep going
            self.tx_errors += 1


def heartbeat_like(data: bytes) -> bool:
    """A datagram the size and id of one HEARTBEAT (MAVLink 1 or 2, unsigned): cheap to tell, before parsing."""
    n = len(data)
    if 12 < n <= 21 and data[0] == 0xFD:
        return data[7] == 0 and data[8] == 0 and data[9] == 0
    return n == 17 and data[0] == 0xFE and data[5] == 0
