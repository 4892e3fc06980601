"""MAVLink FTP (FILE_TRANSFER_PROTOCOL): the parameter file ``@PARAM/param.pck``, read-only.

What is served
--------------
One virtual file, ``@PARAM/param.pck``, ArduPilot's packed parameter file (below), so a ground
station that asks for it (MAVProxy does, at connect) gets every parameter in one transfer instead of
a PARAM_VALUE per parameter.  It is served by the ArduPilot persona only (AUTOPILOT_VERSION then has
``MAV_PROTOCOL_CAPABILITY_FTP``); the PX4 persona, like PX4, has no such file and NAKs its open
with FileNotFound.  The file is a snapshot of the parameters taken when it is opened: a value set
meanwhile shows in the next open, and a block read again is the same block.

Operations
----------
Requests are answered to the requester only, within the face's reply budget; each answer's
sequence number is the request's plus one (a burst's packets count on from there); the session is
the one the client named, as ArduPilot (at most ``FTP_SESSIONS`` at once; a new one takes the place
of one idle for ``FTP_SESSION_IDLE_S``, else NoSessionsAvailable).

* **OpenFileRO**: ACK with the file's size (4 bytes); an unknown file NAKs FileNotFound, a bad
  query FailErrno EINVAL, a session that already has a file open Fail (unless idle for
  ``FTP_SESSION_IDLE_S``: then it is reopened, as ArduPilot).
* **ReadFile**: up to 239 bytes at an offset; EndOfFile past the end.
* **BurstReadFile**: consecutive packets from the offset, the last one flagged ``burst_complete``;
  a burst ends at the end of the file (a short packet, or a NAK EndOfFile when the file ends on a
  packet boundary) or after ``FTP_BURST_PER_TICK`` packets (or what is left of the tick's reply
  budget), and the client asks for the next burst from where it ended.
* **TerminateSession**, **ResetSessions** (every session of the requester), **None**: ACK.
* Read or burst on a session without an open file: FileNotFound (as ArduPilot).
* CreateFile, OpenFileWO, RemoveFile, CreateDirectory, RemoveDirectory, Rename, TruncateFile:
  FileProtected (the file system is read-only); WriteFile: FileNotFound (no file is open for
  writing); ListDirectory, ListDirectoryWithTime, CalcFileCRC32 and unknown opcodes:
  UnknownCommand.  ACKs and NAKs sent to us are ignored.
* A request that repeats a session's last request byte for byte (the client missed the answer)
  gets the stored answer again; it is not carried out again (a burst, a read of the snapshot, is
  read again: the same bytes).

The packed file (ArduPilot's AP_Filesystem_Param)
-------------------------------------------------
A 6-byte header ``<HHH``: magic 0x671b (0x671c with defaults), the number of parameters in the
file and the total; then one entry a parameter, in the PARAM_VALUE index order:

* byte 0: the type (low 4 bits: 1 INT8, 2 INT16, 3 INT32, 4 FLOAT; here 3 or 4, the parameter's
  PARAM_VALUE type) and flags (high 4 bits; bit 0: a default value follows the value);
* byte 1: the number of leading name bytes shared with the previous entry's name (low 4 bits,
  0..15) and the length of the rest of the name minus one (high 4 bits);
* the rest of the name, then the value (little-endian ``int32`` or ``float32``) and, with the flag,
  the default.

Query options, as ArduPilot takes them: ``?withdefaults=1`` adds the default after each value that
differs from it (the default here: the value when the face started, the vehicle's configuration);
``start=N`` and ``count=C`` serve a slice.  Any other option, or a value out of range, NAKs the
open (FailErrno EINVAL); ArduPilot would skip an unknown one.  ArduPilot pads an entry so that no
value straddles a read block, because it packs the file again on every read; a snapshot needs no
pads (readers skip zero bytes there anyway).
"""
from __future__ import annotations

import struct
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["FtpMixin", "pack_params", "PARAM_FILE", "PCK_MAGIC", "PCK_MAGIC_DEFAULTS",
           "OP_NONE", "OP_TERMINATE_SESSION", "OP_RESET_SESSIONS", "OP_LIST_DIRECTORY", "OP_OPEN_FILE_RO",
           "OP_READ_FILE", "OP_CREATE_FILE", "OP_WRITE_FILE", "OP_REMOVE_FILE", "OP_CREATE_DIRECTORY",
           "OP_REMOVE_DIRECTORY", "OP_OPEN_FILE_WO", "OP_TRUNCATE_FILE", "OP_RENAME", "OP_CALC_FILE_CRC32",
           "OP_BURST_READ_FILE", "OP_ACK", "OP_NAK", "ERR_FAIL", "ERR_FAIL_ERRNO", "ERR_INVALID_DATA_SIZE",
           "ERR_INVALID_SESSION", "ERR_NO_SESSIONS_AVAILABLE", "ERR_EOF", "ERR_UNKNOWN_COMMAND",
           "ERR_FILE_EXISTS", "ERR_FILE_PROTECTED", "ERR_FILE_NOT_FOUND", "DATA_MAX"]

# opcodes and error codes of the MAVLink FTP specification
(OP_NONE, OP_TERMINATE_SESSION, OP_RESET_SESSIONS, OP_LIST_DIRECTORY, OP_OPEN_FILE_RO, OP_READ_FILE,
 OP_CREATE_FILE, OP_WRITE_FILE, OP_REMOVE_FILE, OP_CREATE_DIRECTORY, OP_REMOVE_DIRECTORY, OP_OPEN_FILE_WO,
 OP_TRUNCATE_FILE, OP_RENAME, OP_CALC_FILE_CRC32, OP_BURST_READ_FILE) = range(16)
OP_ACK, OP_NAK = 128, 129
(ERR_NONE, ERR_FAIL, ERR_FAIL_ERRNO, ERR_INVALID_DATA_SIZE, ERR_INVALID_SESSION, ERR_NO_SESSIONS_AVAILABLE,
 ERR_EOF, ERR_UNKNOWN_COMMAND, ERR_FILE_EXISTS, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND) = range(11)
EINVAL = 22

#: the payload's header: seq, session, opcode, size, req_opcode, burst_complete, padding, offset
_HEADER = struct.Struct("<HBBBBBxI")
#: data bytes after the 12-byte header of the 251-byte payload
DATA_MAX = 239

PARAM_FILE = "@PARAM/param.pck"
PCK_MAGIC, PCK_MAGIC_DEFAULTS = 0x671B, 0x671C
_PCK_INT32, _PCK_FLOAT = 3, 4
_WRITE_OPS = frozenset({OP_CREATE_FILE, OP_OPEN_FILE_WO, OP_REMOVE_FILE, OP_CREATE_DIRECTORY,
                        OP_REMOVE_DIRECTORY, OP_RENAME, OP_TRUNCATE_FILE})


def pack_params(params, defaults=None, start: int = 0, count: int = 0) -> bytes:
    """ArduPilot's packed parameter file (see the module notes).

    Parameters
    ----------
    params : sequence of (name, is_int, value)
        Every parameter, in index order; ``name`` ASCII, 1..16 characters.
    defaults : dict, optional
        name -> default value: the file has them (magic 0x671c), after each value that differs.
    start, count : int
        The first parameter in the file and how many (0: to the end).
    """
    params = list(params)
    sel = params[start:start + count] if count else params[start:]
    out = bytearray(struct.pack("<HHH", PCK_MAGIC if defaults is None else PCK_MAGIC_DEFAULTS, len(sel),
                                len(params)))
    last = b""
    for name, is_int, value in sel:
        nb = name.encode("ascii")
        if not 1 <= len(nb) <= 16:
            raise ValueError(f"parameter name {name!r} is not 1..16 characters")
        common = 0
        while common < min(len(nb), len(last), 15) and nb[common] == last[common]:
            common += 1
        if common == len(nb):        # at least one byte of its own (a repeated name)
            common -= 1
        fmt = "<i" if is_int else "<f"
        data = struct.pack(fmt, int(value) if is_int else float(value))
        flags = 0
        if defaults is not None and name in defaults:
            d = struct.pack(fmt, int(defaults[name]) if is_int else float(defaults[name]))
            if d != data:
                data += d
                flags = 1
        rest = nb[common:]
        out += bytes(((_PCK_INT32 if is_int else _PCK_FLOAT) | flags << 4, common | (len(rest) - 1) << 4))
        out += rest + data
        last = nb
    return bytes(out)


class _Session:
    """One client's FTP session: its open file (a snapshot) and its last request and answers."""
    __slots__ = ("file", "wall", "last_request", "last_replies")

    def __init__(self, wall: float):
        self.file: bytes | None = None
        self.wall = wall
        self.last_request: bytes | None = None
        self.last_replies: list = []


class FtpMixin:
    """The face's FILE_TRANSFER_PROTOCOL handler (see the module notes)."""

    #: sessions at once (all clients), and how long (wall clock, s) one is idle before another may take its place
    FTP_SESSIONS = 4
    FTP_SESSION_IDLE_S = 3.0
    #: packets of a burst sent in one go (the tick's reply budget may cut it shorter)
    FTP_BURST_PER_TICK = 10

    def _init_ftp(self):
        #: (requester, sysid, compid, session id) -> _Session
        self._ftp_sessions: dict = {}
        # the parameter defaults of withdefaults=1: the values in force when the face started
        self._ftp_defaults = dict(self._param_values())

    @property
    def ftp_params(self) -> bool:
        """This persona serves ``@PARAM/param.pck`` (ArduPilot's does; PX4 has no such file)."""
        return not self.persona.px4

    def _ftp_capability(self) -> int:
        """AUTOPILOT_VERSION's MAV_PROTOCOL_CAPABILITY_FTP, where the persona serves the parameter file."""
        return mavlink.MAV_PROTOCOL_CAPABILITY_FTP if self.ftp_params else 0

    def _on_file_transfer_protocol(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return               # (target_network is not looked at, as ArduPilot)
        req = bytes(bytearray(m.payload))
        if len(req) < _HEADER.size:
            return
        seq, sid, op, size, _req_op, _bc, offset = _HEADER.unpack_from(req)
        if op in (OP_ACK, OP_NAK):
            return               # answers are not requests (ArduPilot eats them too)
        who = (self._rx_from, m.get_srcSystem(), m.get_srcComponent())
        data = req[_HEADER.size:]
        now = time.monotonic()
        if op == OP_RESET_SESSIONS:
            for k in [k for k in self._ftp_sessions if k[:3] == who]:
                del self._ftp_sessions[k]
            self._ftp_send([self._ftp_reply(who, seq, sid, OP_ACK, op)])
            return
        key = who + (sid,)
        s = self._ftp_sessions.get(key)
        if s is not None:
            if s.last_request == req and op != OP_BURST_READ_FILE:
                s.wall = now
                self._ftp_send(s.last_replies)      # a repeat: the answer again, not done again
                return
        if op == OP_BURST_READ_FILE:
            replies = self._ftp_burst(who, s, seq, sid, size, offset)
        else:
            replies, s = self._ftp_one(who, key, s, seq, sid, op, size, offset, data, now)
        if s is not None:
            s.wall, s.last_request, s.last_replies = now, req, replies
        self._ftp_send(replies)

    # ------------------------------------------------------------------ requests
    def _ftp_one(self, who, key, s, seq, sid, op, size, offset, data, now):
        """The answer to one request other than a burst -> ([reply], the session, or None)."""
        def nak(err, errno=None):
            return [self._ftp_nak(who, seq, sid, op, err, errno)], s

        if op == OP_NONE:
            return [self._ftp_reply(who, seq, sid, OP_ACK, op)], s
        if op == OP_TERMINATE_SESSION:
            self._ftp_sessions.pop(key, None)
            return [self._ftp_reply(who, seq, sid, OP_ACK, op)], None
        if op == OP_OPEN_FILE_RO:
            if s is not None and s.file is not None and now - s.wall < self.FTP_SESSION_IDLE_S:
                return nak(ERR_FAIL)                 # one file a session
            if not 0 < size <= DATA_MAX:
                return nak(ERR_INVALID_DATA_SIZE)
            name = data[:size].split(b"\0", 1)[0].decode("ascii", errors="replace")
            content, err = self._ftp_file(name)
            if content is None:
                return nak(*err)
            if s is None:
                s = self._ftp_new_session(key, now)
                if s is None:
                    return nak(ERR_NO_SESSIONS_AVAILABLE)
            s.file = content
            return [self._ftp_reply(who, seq, sid, OP_ACK, op, struct.pack("<I", len(content)))], s
        if op == OP_READ_FILE:
            if s is None or s.file is None:
                return nak(ERR_FILE_NOT_FOUND)
            chunk = s.file[offset:offset + min(size or DATA_MAX, DATA_MAX)]
            if not chunk:
                return nak(ERR_EOF)
            return [self._ftp_reply(who, seq, sid, OP_ACK, op, chunk, offset)], s
        if op in _WRITE_OPS:
            return nak(ERR_FILE_PROTECTED)
        if op == OP_WRITE_FILE:
            return nak(ERR_FILE_NOT_FOUND)
        return nak(ERR_UNKNOWN_COMMAND)

    def _ftp_burst(self, who, s, seq, sid, size, offset) -> list:
        """A burst's packets from ``offset``: to the end of the file or of this burst (the last flagged
        burst_complete), and a NAK EndOfFile when the file has nothing from ``offset`` on."""
        op = OP_BURST_READ_FILE
        if s is None or s.file is None:
            return [self._ftp_nak(who, seq, sid, op, ERR_FILE_NOT_FOUND)]
        step = min(size or DATA_MAX, DATA_MAX)
        f = s.file
        if offset >= len(f):
            return [self._ftp_nak(who, seq, sid, op, ERR_EOF, offset=min(offset, len(f)))]
        n = min(-(-(len(f) - offset) // step), self.FTP_BURST_PER_TICK, max(1, self._ftp_replies_left()))
        out = []
        for i in range(n):
            ofs = offset + i * step
            chunk = f[ofs:ofs + step]
            last = i == n - 1 or len(chunk) < step
            out.append(self._ftp_reply(who, seq + i, sid, OP_ACK, op, chunk, ofs, burst_complete=last))
        return out

    def _ftp_file(self, name: str):
        """The content of the file ``name`` (with its query) -> (bytes, None) or (None, (error, errno))."""
        path, _, query = name.partition("?")
        if path != PARAM_FILE or not self.ftp_params:
            return None, (ERR_FILE_NOT_FOUND,)
        opts = {"start": 0, "count": 0, "withdefaults": 0}
        for item in filter(None, query.split("&")):
            k, eq, v = item.partition("=")
            limit = 1 if k == "withdefaults" else 65534
            if k not in opts or not eq or not v.isdigit() or int(v) > limit:
                return None, (ERR_FAIL_ERRNO, EINVAL)
            opts[k] = int(v)
        vals = self._param_values()
        if opts["start"] >= len(vals):
            return None, (ERR_FAIL_ERRNO, EINVAL)
        params = [(n, self._param_encode(n, v)[1] == mavlink.MAV_PARAM_TYPE_INT32, v) for n, v in vals.items()]
        defaults = self._ftp_defaults if opts["withdefaults"] else None
        return pack_params(params, defaults, opts["start"], opts["count"]), None

    def _ftp_new_session(self, key, now):
        """A session for ``key``, in place of the longest idle one when all are taken (None: none idle)."""
        sessions = self._ftp_sessions
        if len(sessions) >= self.FTP_SESSIONS:
            oldest = min(sessions, key=lambda k: sessions[k].wall)
            if now - sessions[oldest].wall < self.FTP_SESSION_IDLE_S:
                return None
            del sessions[oldest]
        s = sessions[key] = _Session(now)
        return s

    # ------------------------------------------------------------------ answers
    def _ftp_reply(self, who, req_seq, sid, opcode, req_opcode, data=b"", offset=0, burst_complete=False):
        """A FILE_TRANSFER_PROTOCOL answer to ``who`` = (requester, sysid, compid)."""
        hdr = _HEADER.pack((req_seq + 1) & 0xFFFF, sid, opcode, len(data), req_opcode, int(burst_complete),
                           offset & 0xFFFFFFFF)
        payload = hdr + data
        return self.mav.file_transfer_protocol_encode(0, who[1], who[2], list(payload.ljust(251, b"\0")))

    def _ftp_nak(self, who, req_seq, sid, req_opcode, err, errno=None, offset=0):
        data = bytes((err,)) if errno is None else bytes((err, errno))
        return self._ftp_reply(who, req_seq, sid, OP_NAK, req_opcode, data, offset)

    def _ftp_replies_left(self) -> int:
        """Answers the tick's reply budget still allows."""
        if self.t_us // self.tick_us != self._tx_tick:
            return self.TX_REPLIES_PER_TICK
        return max(0, self.TX_REPLIES_PER_TICK - self._tx_replies)

    def _ftp_send(self, replies):
        """Send the answers to the requester, each within the reply budget (a request repeated in one
        datagram is answered once)."""
        for msg in replies:
            seq, sid = struct.unpack_from("<HB", bytes(bytearray(msg.payload[:3])))
            if self._reply_allowed(("FTP", msg.target_system, msg.target_component, sid, seq)):
                self._send(msg, self._rx_from)
