"""MAVLink FTP (autopilot.mavlink.ftp): a pymavlink client opening, burst-reading and closing
``@PARAM/param.pck``, the file decoded against the PARAM_VALUE list, and the NAKs of what is not served.

In-process SITL (SimLoop + EmbeddedAutopilot hosting autopilot.core.Autopilot; the PX4 persona
test uses the fake autopilot), a pymavlink client on 127.0.0.1.
"""
from __future__ import annotations

import random
import struct
import time

import pytest

from autopilot.mavlink import ftp
from autopilot.parameters import BY_NAME, INT32
from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import Client, free_udp_port, mavlink, vehicle

HEADER = struct.Struct("<HBBBBBxI")
PARAM_FILE = "@PARAM/param.pck"
#: a NAK or an answer "at once": well under MAVProxy's first retry (1 s)
PROMPT_S = 0.5


@pytest.fixture
def real_rig(make_rig):
    Autopilot = real_autopilot_factory()
    return make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), speedup=2.0)


class Ftp:
    """A minimal MAVLink FTP client over a test Client (sysid 255, compid 190)."""

    def __init__(self, c):
        self.c = c

    def send(self, seq, op, session=0, size=None, offset=0, data=b""):
        size = len(data) if size is None else size
        payload = HEADER.pack(seq, session, op, size, 0, 0, offset) + data
        self.c.m.mav.file_transfer_protocol_send(0, 1, 1, list(payload.ljust(251, b"\0")))

    def replies(self, timeout=PROMPT_S, until=None):
        """FILE_TRANSFER_PROTOCOL messages received within ``timeout`` s (or until ``until(reply)``), parsed."""
        out = []
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.c.wait("FILE_TRANSFER_PROTOCOL", max(0.01, end - time.monotonic()))
            if m is None:
                break
            out.append(parse(m))
            if until is not None and until(out[-1]):
                break
        return out

    def one(self, seq, op, **kw):
        """Send a request and return its answer (the first FTP message, within PROMPT_S)."""
        t0 = time.monotonic()
        self.send(seq, op, **kw)
        got = self.replies(PROMPT_S, until=lambda r: True)
        assert got, f"no answer to opcode {op} within {PROMPT_S} s"
        got[0]["dt"] = time.monotonic() - t0
        return got[0]

    def fetch(self, name=PARAM_FILE, session=1):
        """Open, burst-read to the end and terminate -> (file bytes, every burst reply, the open ACK)."""
        seq = 0
        ack = self.one(seq, ftp.OP_OPEN_FILE_RO, session=session, data=name.encode())
        assert ack["opcode"] == ftp.OP_ACK, ack
        size = struct.unpack("<I", ack["data"][:4])[0]
        data, bursts = bytearray(), []
        while True:
            seq += 1
            self.send(seq, ftp.OP_BURST_READ_FILE, session=session, size=239, offset=len(data))
            got = self.replies(2.0, until=lambda r: r["burst_complete"] or r["opcode"] == ftp.OP_NAK)
            assert got, "burst without an answer"
            bursts += got
            for r in got:
                if r["opcode"] == ftp.OP_ACK:
                    assert r["offset"] == len(data), (r, len(data))
                    data += r["data"]
            last = got[-1]
            if last["opcode"] == ftp.OP_NAK or last["size"] < 239:
                break
        seq += 1
        assert self.one(seq, ftp.OP_TERMINATE_SESSION, session=session)["opcode"] == ftp.OP_ACK
        assert len(data) == size
        return bytes(data), bursts, ack


def parse(m):
    p = bytes(bytearray(m.payload))
    seq, session, opcode, size, req_opcode, bc, offset = HEADER.unpack_from(p)
    return dict(seq=seq, session=session, opcode=opcode, size=size, req_opcode=req_opcode, burst_complete=bc,
                offset=offset, data=p[12:12 + size], raw=p, target=(m.target_system, m.target_component))


def decode_pck(data):
    """The packed parameter file -> (magic, num, total, [(name, type, value, default or None)])."""
    magic, num, total = struct.unpack_from("<HHH", data)
    i, last, out = 6, b"", []
    while i < len(data):
        if data[i] == 0:          # pad byte
            i += 1
            continue
        ptype, flags, common, rest = data[i] & 15, data[i] >> 4, data[i + 1] & 15, (data[i + 1] >> 4) + 1
        name = last[:common] + data[i + 2:i + 2 + rest]
        i += 2 + rest
        fmt = {3: "<i", 4: "<f"}[ptype]
        (value,) = struct.unpack_from(fmt, data, i)
        i += 4
        default = None
        if flags & 1:
            (default,) = struct.unpack_from(fmt, data, i)
            i += 4
        out.append((name.decode(), ptype, value, default))
        last = name
    return magic, num, total, out


def param_list(c, timeout=10.0):
    """Every PARAM_VALUE of a PARAM_REQUEST_LIST, by index."""
    c.m.mav.param_request_list_send(1, 1)
    got, count = {}, None
    end = time.monotonic() + timeout
    while time.monotonic() < end and (count is None or len(got) < count):
        m = c.wait("PARAM_VALUE", 1.0)
        if m is not None:
            got[m.param_index], count = m, m.param_count
    assert count is not None and len(got) == count
    return [got[k] for k in range(count)]


def capabilities(c):
    c.m.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                              0, 0, 0, 0, 0, 0)
    m = c.wait("AUTOPILOT_VERSION", 3.0)
    assert m is not None
    return m.capabilities


# -- the packed format, without a vehicle ----------------------------------------------------------------------

def test_pack_params_layout():
    """Header, type/flags byte, common-prefix byte, the name's own bytes, the value; a default only where it differs."""
    data = ftp.pack_params([("ABC_X", True, 7), ("ABC_YZ", False, 0.5), ("Q", True, -2)],
                           defaults={"ABC_X": 7, "ABC_YZ": 1.5, "Q": -2})
    expect = (struct.pack("<HHH", 0x671C, 3, 3)
              + bytes((3, 0 | 4 << 4)) + b"ABC_X" + struct.pack("<i", 7)
              + bytes((4 | 1 << 4, 4 | 1 << 4)) + b"YZ" + struct.pack("<ff", 0.5, 1.5)
              + bytes((3, 0 | 0 << 4)) + b"Q" + struct.pack("<i", -2))
    assert data == expect
    sliced = ftp.pack_params([("A", True, 1), ("B", True, 2), ("C", True, 3)], start=1, count=1)
    assert sliced == struct.pack("<HHH", 0x671B, 1, 3) + bytes((3, 0)) + b"B" + struct.pack("<i", 2)
    with pytest.raises(ValueError):
        ftp.pack_params([("SEVENTEEN_LETTERS", False, 1.0)])


# -- a pymavlink FTP client ------------------------------------------------------------------------------------

def test_open_burst_read_repeat_and_terminate(real_rig):
    c = real_rig.client
    f = Ftp(c)
    assert capabilities(c) & mavlink.MAV_PROTOCOL_CAPABILITY_FTP
    data, bursts, ack = f.fetch(session=3)
    assert ack["seq"] == 1 and ack["session"] == 3 and ack["req_opcode"] == ftp.OP_OPEN_FILE_RO
    assert ack["size"] == 4 and ack["target"] == (255, 190)
    acks = [r for r in bursts if r["opcode"] == ftp.OP_ACK]
    assert len(acks) == -(-len(data) // 239) > 1            # several packets in one burst
    assert acks[0]["seq"] == 2 and [r["seq"] for r in acks] == list(range(2, 2 + len(acks)))
    assert all(r["req_opcode"] == ftp.OP_BURST_READ_FILE and r["session"] == 3 for r in bursts)
    assert acks[-1]["burst_complete"] == 1 and not any(r["burst_complete"] for r in acks[:-1])
    assert data[:2] == struct.pack("<H", ftp.PCK_MAGIC)

    # a repeated open is answered again (the same bytes), not refused as a second open of the session
    first = f.one(10, ftp.OP_OPEN_FILE_RO, session=4, data=PARAM_FILE.encode())
    again = f.one(10, ftp.OP_OPEN_FILE_RO, session=4, data=PARAM_FILE.encode())
    assert first["opcode"] == ftp.OP_ACK and again["raw"] == first["raw"]
    # a new open on a session with its file open is refused (one file a session)
    busy = f.one(11, ftp.OP_OPEN_FILE_RO, session=4, data=PARAM_FILE.encode())
    assert (busy["opcode"], busy["data"]) == (ftp.OP_NAK, bytes((ftp.ERR_FAIL,)))
    # ReadFile: the same bytes as the burst; past the end: EndOfFile
    rd = f.one(12, ftp.OP_READ_FILE, session=4, size=100, offset=50)
    assert (rd["opcode"], rd["offset"], rd["data"]) == (ftp.OP_ACK, 50, data[50:150])
    rd2 = f.one(12, ftp.OP_READ_FILE, session=4, size=100, offset=50)      # a repeat: the same answer
    assert rd2["raw"] == rd["raw"]
    eof = f.one(13, ftp.OP_READ_FILE, session=4, size=100, offset=len(data))
    assert (eof["opcode"], eof["data"]) == (ftp.OP_NAK, bytes((ftp.ERR_EOF,)))
    assert f.one(14, ftp.OP_TERMINATE_SESSION, session=4)["opcode"] == ftp.OP_ACK
    gone = f.one(15, ftp.OP_READ_FILE, session=4, size=100)
    assert (gone["opcode"], gone["data"]) == (ftp.OP_NAK, bytes((ftp.ERR_FILE_NOT_FOUND,)))
    # ResetSessions closes every session of the requester
    assert f.one(20, ftp.OP_OPEN_FILE_RO, session=5, data=PARAM_FILE.encode())["opcode"] == ftp.OP_ACK
    assert f.one(21, ftp.OP_RESET_SESSIONS)["opcode"] == ftp.OP_ACK
    assert f.one(22, ftp.OP_BURST_READ_FILE, session=5, size=239)["data"] == bytes((ftp.ERR_FILE_NOT_FOUND,))


def test_unknown_file_and_unsupported_operations_nak_at_once(real_rig):
    f = Ftp(real_rig.client)
    name = b"@PARAM/param.pck"
    cases = [
        (ftp.OP_OPEN_FILE_RO, b"@PARAM/nothing.pck", (ftp.ERR_FILE_NOT_FOUND,)),
        (ftp.OP_OPEN_FILE_RO, b"/etc/passwd", (ftp.ERR_FILE_NOT_FOUND,)),
        (ftp.OP_OPEN_FILE_RO, name + b"?withdefaults=2", (ftp.ERR_FAIL_ERRNO, 22)),
        (ftp.OP_OPEN_FILE_RO, name + b"?colour=red", (ftp.ERR_FAIL_ERRNO, 22)),
        (ftp.OP_LIST_DIRECTORY, b"@PARAM", (ftp.ERR_UNKNOWN_COMMAND,)),
        (ftp.OP_CALC_FILE_CRC32, name, (ftp.ERR_UNKNOWN_COMMAND,)),
        (ftp.OP_CREATE_FILE, b"new.txt", (ftp.ERR_FILE_PROTECTED,)),
        (ftp.OP_OPEN_FILE_WO, name, (ftp.ERR_FILE_PROTECTED,)),
        (ftp.OP_REMOVE_FILE, name, (ftp.ERR_FILE_PROTECTED,)),
        (ftp.OP_WRITE_FILE, b"data", (ftp.ERR_FILE_NOT_FOUND,)),
        (ftp.OP_READ_FILE, b"", (ftp.ERR_FILE_NOT_FOUND,)),        # no file open on the session
        (99, b"", (ftp.ERR_UNKNOWN_COMMAND,)),
    ]
    for k, (op, data, err) in enumerate(cases):
        r = f.one(100 + k, op, session=7, data=data)
        assert (r["opcode"], r["req_opcode"], r["seq"], r["data"]) == (ftp.OP_NAK, op, 101 + k, bytes(err)), (op, data)
        assert r["dt"] < PROMPT_S
    # start/count as ArduPilot takes them: a slice of the file
    data, _, _ = f.fetch(PARAM_FILE + "?start=2&count=3", session=8)
    magic, num, total, entries = decode_pck(data)
    assert (magic, num, len(entries)) == (ftp.PCK_MAGIC, 3, 3) and total > 3


def test_param_pck_equals_the_param_value_list(real_rig):
    c, ap = real_rig.client, real_rig.autopilot
    f = Ftp(c)
    listed = param_list(c)
    data, _, _ = f.fetch()
    magic, num, total, entries = decode_pck(data)
    assert magic == ftp.PCK_MAGIC and num == total == len(listed) == len(entries)
    want_type = {mavlink.MAV_PARAM_TYPE_INT32: 3, mavlink.MAV_PARAM_TYPE_REAL32: 4}
    for pv, (name, ptype, value, default) in zip(listed, entries):
        assert name == pv.param_id and ptype == want_type[pv.param_type] and default is None
        assert value == pv.param_value, name           # both float32 (C cast for INT32): exactly equal
        assert (ptype == 3) == (BY_NAME[name].type == INT32)
    try:        # MAVProxy's own decoder reads it the same, when MAVProxy is installed
        from MAVProxy.modules.lib.param_ftp import ftp_param_decode
    except ImportError:
        pass
    else:
        pd = ftp_param_decode(data)
        assert [(n.decode(), v) for n, v, _t in pd.params] == [(e[0], e[2]) for e in entries]

    # withdefaults=1: a parameter changed since the start carries its start value as default
    name = next(n for n, _t, _v, _d in entries if BY_NAME[n].type != INT32 and not BY_NAME[n].readonly)
    d = BY_NAME[name]
    old = ap.parameters()[name]
    new = d.lo + 0.37 * (d.hi - d.lo)
    c.m.mav.param_set_send(1, 1, name.encode(), new, mavlink.MAV_PARAM_TYPE_REAL32)
    assert c.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == name) is not None
    assert ap.parameters()[name] == pytest.approx(new) != old
    data, _, _ = f.fetch(PARAM_FILE + "?withdefaults=1", session=2)
    magic, num, total, entries2 = decode_pck(data)
    assert magic == ftp.PCK_MAGIC_DEFAULTS and len(entries2) == len(entries)
    changed = {e[0]: e for e in entries2 if e[3] is not None}
    assert list(changed) == [name]
    assert changed[name][2] == struct.unpack("<f", struct.pack("<f", new))[0]
    assert changed[name][3] == struct.unpack("<f", struct.pack("<f", old))[0]


def test_px4_persona_serves_no_param_file(make_rig):
    rig = make_rig(persona="px4")
    f = Ftp(rig.client)
    assert not capabilities(rig.client) & mavlink.MAV_PROTOCOL_CAPABILITY_FTP
    r = f.one(0, ftp.OP_OPEN_FILE_RO, data=PARAM_FILE.encode())
    assert (r["opcode"], r["data"]) == (ftp.OP_NAK, bytes((ftp.ERR_FILE_NOT_FOUND,))) and r["dt"] < PROMPT_S


def test_a_burst_cut_short_is_continued_and_the_file_is_whole(real_rig):
    """With one packet a burst (as when the tick's reply budget is nearly used), every packet ends
    its burst and the client's follow-up bursts still get the whole file, in order."""
    f = Ftp(real_rig.client)
    whole, bursts, _ = f.fetch(session=1)
    assert len([r for r in bursts if r["opcode"] == ftp.OP_ACK]) > 1
    real_rig.face.FTP_BURST_PER_TICK = 1
    again, bursts, _ = f.fetch(session=2)
    acks = [r for r in bursts if r["opcode"] == ftp.OP_ACK]
    assert again == whole and len(acks) == -(-len(whole) // 239)
    assert all(r["burst_complete"] == 1 for r in acks)


def test_answers_go_to_the_requester_only(make_rig):
    """Another ground station (a heartbeat peer on a --listen port) sees telemetry but none of the
    FTP answers to the first one."""
    lport = free_udp_port()
    rig = make_rig(listens=(("127.0.0.1", lport),))
    other = Client(lport, sysid=254, connect=f"udpout:127.0.0.1:{lport}")
    try:
        other.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert other.wait("HEARTBEAT", 5.0) is not None
        f = Ftp(rig.client)
        r = f.one(0, ftp.OP_OPEN_FILE_RO, data=PARAM_FILE.encode())
        assert r["opcode"] == ftp.OP_ACK
        f.send(1, ftp.OP_BURST_READ_FILE, size=239)
        assert f.replies(1.0, until=lambda r: r["burst_complete"])[-1]["burst_complete"]
        assert other.wait("FILE_TRANSFER_PROTOCOL", 0.5) is None
        assert other.wait("ATTITUDE", 1.0) is not None
    finally:
        other.close()


def test_random_requests_raise_nothing_and_the_file_is_served_after(real_rig):
    """1,000 requests with random opcodes, sizes, offsets, transfer ids and data (within a ground
    station's rate): no handler raises, every answer is an ACK or NAK, and after a ResetSessions a
    transfer gets the whole file."""
    rnd = random.Random(5)
    c, f = real_rig.client, Ftp(real_rig.client)
    ops = list(range(17)) + [ftp.OP_ACK, ftp.OP_NAK, 200]
    for k in range(1000):
        payload = HEADER.pack(rnd.randrange(65536), rnd.randrange(6), rnd.choice(ops), rnd.randrange(256), 0, 0,
                              rnd.choice((0, rnd.randrange(2000), rnd.randrange(2 ** 32))))
        payload += bytes(rnd.randrange(256) for _ in range(rnd.randrange(40)))
        if rnd.random() < 0.2:
            payload = payload[:12] + b"@PARAM/param.pck"
        c.m.mav.file_transfer_protocol_send(0, 1, 1, list(payload.ljust(251, b"\0")))
        if k % 50 == 49:
            time.sleep(0.05)
    answers = f.replies(1.0)
    assert answers and all(r["opcode"] in (ftp.OP_ACK, ftp.OP_NAK) for r in answers)
    assert real_rig.face.stats.rx_handler_errors == 0
    time.sleep(0.2)
    c.drain()
    assert f.one(7, ftp.OP_RESET_SESSIONS)["opcode"] == ftp.OP_ACK     # the random opens may hold every place
    data, _, _ = f.fetch(session=9)
    assert decode_pck(data)[1] == len(param_list(c))
    # four transfers open at once; a fifth, while they are active, has no place
    for sid in range(10, 14):
        assert f.one(0, ftp.OP_OPEN_FILE_RO, session=sid, data=PARAM_FILE.encode())["opcode"] == ftp.OP_ACK
    r = f.one(0, ftp.OP_OPEN_FILE_RO, session=14, data=PARAM_FILE.encode())
    assert (r["opcode"], r["data"]) == (ftp.OP_NAK, bytes((ftp.ERR_NO_SESSIONS_AVAILABLE,)))
