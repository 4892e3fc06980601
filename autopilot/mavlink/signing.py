"""MAVLink 2 message signing for the face: the key, our timestamps, incoming signatures checked.

As https://mavlink.io/en/guide/message_signing.html specifies:

* a signed packet carries ``link_id`` (1 byte), a timestamp (6 bytes, 10 us units since
  2015-01-01 GMT) and the first 6 bytes of ``sha256(key + packet up to the signature)``;
* our timestamp starts from the host clock (nothing is stored between runs: the clock is the
  larger of the spec's two sources here), grows by one per packet sent, is pulled up to the clock
  before each packet and to the timestamp of every correctly signed packet received;
* an incoming packet is accepted when its signature matches, and its timestamp is later than
  the last one of its stream ``(link_id, system id, component id)``, or, for a stream not seen
  yet, no more than one minute (6,000,000 units) behind our timestamp.  The signature is checked
  before the timestamp, so a forged packet never moves a stream's timestamp.

Signing outgoing packets is pymavlink's (``MAVLink.signing``, which :func:`autopilot.mavlink.wire._frame`
uses when ``sign_outgoing`` is set); the checks of incoming packets are done here, on the raw
packet, so the face's parser needs no key.  Which unsigned packets are still accepted is the
face's rule (:mod:`autopilot.mavlink.trust`).
"""
from __future__ import annotations

import hashlib
import hmac
import struct
import time
from collections import OrderedDict
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.mavlink.wire import _crc
from autopilot.mavlink.services import EXTRA_MESSAGES

__all__ = ["KEY_BYTES", "Signer", "read_key_file", "mavlink_timestamp", "unsigned_copy",
           "OK", "UNSIGNED", "BAD_SIGNATURE", "REPLAYED"]

KEY_BYTES = 32
#: 1970-01-01 to 2015-01-01, s (the signing timestamp's epoch)
EPOCH_2015_S = 1420070400
#: a stream not seen yet may start at most this far behind our timestamp (one minute, 10 us units)
NEW_STREAM_WINDOW = 60 * 100_000
SIGNATURE_LEN = 13
_HEADER_V2 = 10

#: verdicts of :meth:`Signer.check`
OK, UNSIGNED, BAD_SIGNATURE, REPLAYED = range(4)


def mavlink_timestamp(unix_s: float) -> int:
    """The signing timestamp (10 us units since 2015-01-01 GMT) of a unix time in seconds."""
    return max(0, int((unix_s - EPOCH_2015_S) * 100_000))


def read_key_file(path) -> bytes:
    """The 32-byte secret key held in a key file, as 64 hexadecimal characters.

    Blank lines and ``#`` comments are ignored; the key may be split by spaces.  A key made from
    a passphrase the way MAVProxy's ``signing setup`` makes it is ``sha256(passphrase)``, e.g.
    ``python -c "import hashlib; print(hashlib.sha256(b'my passphrase').hexdigest())" > key``.

    Raises
    ------
    ValueError
        One line naming the file and what is wrong with it.
    """
    p = Path(path).expanduser()
    try:
        text = p.read_text(encoding="ascii")
    except OSError as exc:
        raise ValueError(f"{p}: cannot read the signing key file: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ValueError(f"{p}: the signing key file must hold 64 hexadecimal characters (not a text file)") from None
    digits = "".join("".join(line.split("#", 1)[0].split()) for line in text.splitlines())
    if len(digits) != 2 * KEY_BYTES:
        raise ValueError(f"{p}: the signing key file must hold 64 hexadecimal characters (the 32-byte key), "
                         f"found {len(digits)} characters")
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise ValueError(f"{p}: the signing key file must hold 64 hexadecimal characters, found a "
                         "character that is not 0-9 or a-f") from None
    if not any(key):
        raise ValueError(f"{p}: an all-zero signing key means no signing; remove --signing-key-file instead")
    return key


def unsigned_copy(buf) -> bytes:
    """A signed MAVLink 2 packet without its signature (flag cleared, CRC made again), for logs.

    The spec asks that logs hold no signatures (they help an attack on the key).  A packet that
    is not signed, or of a message id this dialect does not know (its CRC extra is needed), is
    returned as it is.
    """
    buf = bytes(buf)
    if len(buf) < _HEADER_V2 + 2 + SIGNATURE_LEN or buf[0] != mavlink.PROTOCOL_MARKER_V2 or not buf[2] & 1:
        return buf
    msgid = buf[7] | buf[8] << 8 | buf[9] << 16
    cls = mavlink.mavlink_map.get(msgid) or EXTRA_MESSAGES.get(msgid)
    if cls is None:
        return buf
    body = bytearray(buf[:-SIGNATURE_LEN - 2])
    body[2] &= ~mavlink.MAVLINK_IFLAG_SIGNED & 0xFF
    return bytes(body) + struct.pack("<H", _crc(bytes(body[1:]) + bytes((cls.crc_extra,))))


class Signer:
    """The signing state of one MAVLink object (our packets) and the streams heard (theirs).

    Parameters
    ----------
    mav : pymavlink MAVLink
        The sending object: its ``signing`` holds the key, ``link_id`` (0) and our timestamp.
    clock : callable
        Unix time in seconds (``time.time``).
    """

    #: streams remembered (least recently heard forgotten first); only correctly signed packets make one
    MAX_STREAMS = 256

    def __init__(self, mav, clock=time.time):
        self._sig = mav.signing
        self._clock = clock
        self.key: bytes | None = None
        self.streams: OrderedDict = OrderedDict()

    def set_key(self, key: bytes | None, initial_timestamp: int = 0):
        """Sign with ``key`` from now on (None: no signing); the streams heard are forgotten."""
        sig = self._sig
        self.streams.clear()
        if key is None:
            self.key = None
            sig.secret_key, sig.sign_outgoing = None, False
            return
        key = bytes(key)
        if len(key) != KEY_BYTES:
            raise ValueError(f"a signing key has {KEY_BYTES} bytes, got {len(key)}")
        self.key = key
        sig.secret_key, sig.sign_outgoing, sig.link_id = key, True, 0
        sig.timestamp = max(int(sig.timestamp), int(initial_timestamp), mavlink_timestamp(self._clock()))

    @property
    def timestamp(self) -> int:
        """Our timestamp: that of the next packet sent (10 us units since 2015)."""
        return self._sig.timestamp

    def refresh(self):
        """Pull our timestamp up to the clock (before a packet is signed)."""
        now = mavlink_timestamp(self._clock())
        if now > self._sig.timestamp:
            self._sig.timestamp = now

    def check(self, buf) -> int:
        """The verdict on a received packet (raw bytes): OK, UNSIGNED, BAD_SIGNATURE or REPLAYED.

        REPLAYED covers a timestamp not later than its stream's last one and a new stream more
        than a minute behind our timestamp.  Only an OK packet changes any state.
        """
        if len(buf) < _HEADER_V2 + 2 + SIGNATURE_LEN or buf[0] != mavlink.PROTOCOL_MARKER_V2 or not buf[2] & 1:
            return UNSIGNED
        buf = bytes(buf)
        expected = hashlib.sha256(self.key + buf[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, buf[-6:]):
            return BAD_SIGNATURE
        ts = int.from_bytes(buf[-12:-6], "little")
        stream = (buf[-13], buf[5], buf[6])
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return REPLAYED
            self.streams.move_to_end(stream)
        else:
            if ts + NEW_STREAM_WINDOW < max(self._sig.timestamp, mavlink_timestamp(self._clock())):
                return REPLAYED
            while len(self.streams) >= self.MAX_STREAMS:
                self.streams.popitem(last=False)
        self.streams[stream] = ts
        if ts > self._sig.timestamp:
            self._sig.timestamp = ts
        return OK
