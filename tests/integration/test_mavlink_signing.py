"""Authentication at the MAVLink edge: MAVLink 2 signing, SETUP_SIGNING, the GCS system-id filter
and a mission upload bound to its uploader.

In-process SITL hosting the FakeAutopilot (a failsafe-aware subclass where the GCS failsafe is
checked), pymavlink clients on 127.0.0.1; crafted packets for the garbage signature and the
replay; ``python -m sitl --signing-key-file`` for the command line.
"""
from __future__ import annotations

import hashlib
import json
import time
from types import SimpleNamespace

import pytest

from autopilot.api import CommandResult
from autopilot.mavlink import signing as sg
from autopilot.mavlink.trust import parse_gcs_sysids
from tests.integration.fake_autopilot import FakeAutopilot
from tests.integration.mav_helpers import PY, ROOT, Beats, Client, encoder, free_udp_port, mavlink, vehicle

M = mavlink
ACCEPTED, DENIED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED
KEY = hashlib.sha256(b"correct horse battery staple").digest()
OTHER_KEY = hashlib.sha256(b"another passphrase").digest()
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


class GuardedFake(FakeAutopilot):
    """The FakeAutopilot with the core's GCS-failsafe hooks (counted) and a mission store."""

    def __init__(self, veh, fs_gcs_timeout_s=1.0):
        super().__init__(veh)
        self.p = SimpleNamespace(fs_gcs_timeout_s=fs_gcs_timeout_s)
        self.lost = self.restored = 0
        self.mission = None

    def gcs_link_lost(self):
        self.lost += 1

    def gcs_link_restored(self):
        self.restored += 1

    def set_mission(self, items):
        self.mission = list(items)
        return CommandResult(True)

    def clear_mission(self):
        self.mission = []
        return CommandResult(True)


def key_file(tmp_path, key=KEY):
    p = tmp_path / "mavlink.key"
    p.write_text("# the vehicle's key\n" + key.hex() + "\n")
    return p


@pytest.fixture
def signed_rig(make_rig, tmp_path):
    """A rig started with KEY (``--signing-key-file``), a second port to listen on, its client keyed."""
    listen = free_udp_port()
    r = make_rig(autopilot=GuardedFake(vehicle()), listens=(("127.0.0.1", listen),),
                 options=(("signing_key_file", str(key_file(tmp_path))),))
    r.listen_port = listen
    r.client.m.setup_signing(KEY, sign_outgoing=True)
    return r


def verifies(msg, key) -> bool:
    """The packet's signature, checked here with hashlib (not by pymavlink)."""
    buf = bytes(msg.get_msgbuf())
    return bool(buf[2] & 1) and hashlib.sha256(key + buf[:-6]).digest()[:6] == buf[-6:]


def signed_encoder(key, sysid=255, compid=190, link_id=7, timestamp=None):
    e = encoder(sysid, compid)
    e.signing.secret_key, e.signing.sign_outgoing, e.signing.link_id = key, True, link_id
    e.signing.timestamp = sg.mavlink_timestamp(time.time()) if timestamp is None else timestamp
    return e


def arm_packet(e) -> bytes:
    return bytes(e.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(e))


def until(cond, timeout=3.0) -> bool:
    """Wait for ``cond()`` (the loop runs in another thread, on a loaded machine)."""
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.02)
    return cond()


def ack_of(c, command, timeout=1.5):
    return c.wait("COMMAND_ACK", timeout, lambda m: m.command == command)


def side_client(port, sysid, key=None):
    """Another ground station, talking to the rig's --listen port (it learns peers from what it hears)."""
    c = Client(port, sysid=sysid, compid=190, connect=f"udpout:127.0.0.1:{port}")
    if key is not None:
        c.m.setup_signing(key, sign_outgoing=True)
    return c


# ---------------------------------------------------------------------- the pieces, without sockets
def test_key_file_formats_and_refusals(tmp_path):
    assert sg.read_key_file(key_file(tmp_path)) == KEY
    spaced = tmp_path / "spaced"
    spaced.write_text(" ".join(KEY.hex()[i:i + 8] for i in range(0, 64, 8)).upper() + "  # comment\n")
    assert sg.read_key_file(spaced) == KEY
    for text, why in [("abc\n", "found 3 characters"), ("zz" * 32, "not 0-9 or a-f"), ("00" * 32, "all-zero"),
                      ("my passphrase", "found 12 characters")]:
        p = tmp_path / "bad"
        p.write_text(text)
        with pytest.raises(ValueError, match=why) as exc:
            sg.read_key_file(p)
        assert str(exc.value).startswith(str(p)) and "\n" not in str(exc.value)
    with pytest.raises(ValueError, match="cannot read"):
        sg.read_key_file(tmp_path / "missing")


def test_signer_verdicts_and_timestamps():
    now = [1_700_000_000.0]
    ours = encoder(1, 1)
    s = sg.Signer(ours, clock=lambda: now[0])
    s.set_key(KEY)
    assert s.timestamp == sg.mavlink_timestamp(now[0])
    e = signed_encoder(KEY, timestamp=sg.mavlink_timestamp(now[0]) + 5)
    good = arm_packet(e)
    assert s.check(good) == sg.OK and s.timestamp == sg.mavlink_timestamp(now[0]) + 5   # pulled up to theirs
    assert s.check(good) == sg.REPLAYED                                     # the same timestamp again
    assert s.check(arm_packet(e)) == sg.OK                                   # the next one
    assert s.check(arm_packet(encoder())) == sg.UNSIGNED
    forged = bytearray(arm_packet(e))
    forged[-1] ^= 0x55
    assert s.check(forged) == sg.BAD_SIGNATURE
    tampered = bytearray(arm_packet(e))
    tampered[14] ^= 1                                                        # the payload, not the signature
    assert s.check(tampered) == sg.BAD_SIGNATURE
    assert s.check(arm_packet(signed_encoder(OTHER_KEY))) == sg.BAD_SIGNATURE
    # a forged packet with a huge timestamp must not block the stream it names
    big = signed_encoder(OTHER_KEY, link_id=7, timestamp=2 ** 47)
    assert s.check(arm_packet(big)) == sg.BAD_SIGNATURE and s.check(arm_packet(e)) == sg.OK
    # a stream not heard yet: up to a minute behind our timestamp is accepted, more is stale
    t0 = s.timestamp
    assert s.check(arm_packet(signed_encoder(KEY, link_id=8, timestamp=t0 - 59 * 100_000))) == sg.OK
    assert s.check(arm_packet(signed_encoder(KEY, link_id=9, timestamp=t0 - 61 * 100_000))) == sg.REPLAYED
    # our timestamp follows the clock
    now[0] += 100.0
    s.refresh()
    assert s.timestamp == sg.mavlink_timestamp(now[0])
    s.set_key(None)
    assert not ours.signing.sign_outgoing and s.key is None


def test_unsigned_copy_for_logs():
    e = signed_encoder(KEY)
    signed = arm_packet(e)
    plain = sg.unsigned_copy(signed)
    assert len(plain) == len(signed) - 13 and not plain[2] & 1
    p = encoder(0, 0)
    p.robust_parsing = True
    (m,) = p.parse_buffer(plain)
    assert m.get_type() == "COMMAND_LONG" and m.command == ARM       # the CRC was made again
    assert sg.unsigned_copy(plain) == plain


def test_gcs_sysid_lists():
    assert parse_gcs_sysids("255,250") == {250, 255}
    assert parse_gcs_sysids("250-252, 7") == {7, 250, 251, 252}
    assert parse_gcs_sysids(None) is None
    for bad in ("", "0", "256", "a", "255-250"):
        with pytest.raises(ValueError):
            parse_gcs_sysids(bad)


# ---------------------------------------------------------------------- over UDP
def test_signed_client_flies_and_its_telemetry_verifies(signed_rig):
    r = signed_rig
    c, ap = r.client, r.autopilot
    msgs = c.collect(1.5)
    types = {m.get_type() for m in msgs}
    assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS"} <= types
    assert all(m._signed and verifies(m, KEY) for m in msgs          # the streams' fast framing signs too
               if not m.get_type().startswith("UNKNOWN_"))
    # messages the client's dialect lacks (CURRENT_MODE) are not checked by pymavlink: checked here
    assert all(verifies(m, KEY) for m in msgs if m.get_type().startswith("UNKNOWN_"))
    assert c.command_long(ARM, 1)[0].result == ACCEPTED
    assert c.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, 12.0)[0].result == ACCEPTED
    assert c.set_mode(15)[0].result == ACCEPTED                    # GUIDED
    assert ("arm", False) in ap.calls and ("takeoff", 12.0) in ap.calls and ap.mode == 15
    st = r.face.stats
    assert st.rx_unsigned == st.rx_bad_signature == st.rx_replayed == 0
    # a client holding another key verifies nothing of it
    c.m.setup_signing(OTHER_KEY, sign_outgoing=True)
    c.drain()
    got = c.collect(1.0)              # pymavlink checks no signature of a message its dialect lacks
    assert [m for m in got if not m.get_type().startswith("UNKNOWN_")] == [] and c.m.mav.signing.badsig_count > 0
    assert not any(verifies(m, OTHER_KEY) for m in got)


def test_unsigned_client_is_refused_and_its_heartbeats_keep_no_failsafe(signed_rig):
    r = signed_rig
    ap, st = r.autopilot, r.face.stats
    intruder = side_client(r.listen_port, sysid=255)                 # same sysid as the GCS, no key
    signed_beats, intruder_beats = Beats(r.client.m), Beats(intruder.m)
    try:
        intruder.m.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
        intruder.m.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15)
        assert intruder.collect(1.5) == []          # no ACK, and no telemetry: it was not made a peer
        assert not any(c[0] in ("arm", "set_mode") for c in ap.calls)
        assert st.rx_unsigned >= 3 and not r.face.endpoints[1].learned
        assert ap.lost == 0                                            # the signed GCS keeps it quiet
        signed_beats.stop()
        assert until(lambda: ap.lost > 0, 6.0) and ap.lost == 1, \
            "the unsigned heartbeats kept the GCS failsafe from firing"
        assert r.client.wait_text("Refused unsigned packet(s) from 255/190", 3.0) is not None
    finally:
        signed_beats.stop()
        intruder_beats.stop()
        intruder.close()


def test_garbage_signature_is_refused(signed_rig):
    r = signed_rig
    c, st = r.client, r.face.stats
    bad_before = st.rx_bad
    garbage = bytearray(arm_packet(signed_encoder(KEY)))
    garbage[-6:] = b"\xde\xad\xbe\xef\x00\x01"
    c.send_raw(bytes(garbage))
    c.send_raw(arm_packet(signed_encoder(OTHER_KEY, link_id=3)))
    assert ack_of(c, ARM) is None and ("arm", False) not in r.autopilot.calls
    assert until(lambda: st.rx_bad_signature == 2) and st.rx_bad == bad_before   # parsed, then refused
    c.send_raw(arm_packet(signed_encoder(KEY)))                      # the same packet, signed right
    ack = ack_of(c, ARM)
    assert ack is not None and ack.result == ACCEPTED


def test_replayed_signed_packet_is_refused(signed_rig):
    r = signed_rig
    c, ap, st = r.client, r.autopilot, r.face.stats
    e = signed_encoder(KEY, link_id=5)
    mode = bytes(e.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0).pack(e))
    c.send_raw(mode)
    assert ack_of(c, M.MAV_CMD_DO_SET_MODE).result == ACCEPTED
    assert c.set_mode(18)[0].result == ACCEPTED                      # QHOVER again, by the client itself
    c.send_raw(mode)                                                 # the recording, same timestamp
    assert ack_of(c, M.MAV_CMD_DO_SET_MODE) is None and ap.mode == 18 and st.rx_replayed == 1
    stale = signed_encoder(KEY, link_id=6, timestamp=sg.mavlink_timestamp(time.time() - 120))
    c.send_raw(bytes(stale.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0).pack(stale)))
    assert ack_of(c, M.MAV_CMD_DO_SET_MODE) is None and ap.mode == 18 and st.rx_replayed == 2


def test_setup_signing_over_a_trusted_link_only(make_rig):
    r = make_rig(autopilot=GuardedFake(vehicle()))
    c, face, ap = r.client, r.face, r.autopilot
    zero = [0] * 32
    # no key yet: the link is trusted, an unsigned SETUP_SIGNING sets one
    c.m.mav.setup_signing_send(1, 1, list(KEY), sg.mavlink_timestamp(time.time()))
    assert c.wait_text("Signing on", 3.0) is not None and face._signer.key == KEY
    assert c.command_long(ARM, 1)[0] is None                       # the client itself still sends unsigned
    c.m.setup_signing(KEY, sign_outgoing=True)
    assert c.command_long(ARM, 1)[0].result == ACCEPTED
    assert c.command_long(ARM, 0)[0].result == ACCEPTED            # disarmed again for the next steps
    # untrusted: unsigned, or signed with another key: refused, the key stays
    plain = encoder()
    c.send_raw(bytes(plain.setup_signing_encode(1, 1, list(OTHER_KEY), 0).pack(plain)))
    forged = signed_encoder(OTHER_KEY)
    c.send_raw(bytes(forged.setup_signing_encode(1, 1, zero, 0).pack(forged)))
    assert until(lambda: face.stats.rx_unsigned >= 1 and face.stats.rx_bad_signature >= 1)
    assert face._signer.key == KEY
    # refused while armed, even signed
    assert c.command_long(ARM, 1)[0].result == ACCEPTED
    c.m.mav.setup_signing_send(1, 1, list(OTHER_KEY), 0)
    assert c.wait_text("Signing setup refused: armed", 3.0) is not None and face._signer.key == KEY
    assert c.command_long(ARM, 0)[0].result == ACCEPTED
    # signed with the current key: a new key, then all zeros turn signing off
    c.m.mav.setup_signing_send(1, 1, list(OTHER_KEY), 0)
    assert until(lambda: face._signer.key == OTHER_KEY)
    c.m.setup_signing(OTHER_KEY, sign_outgoing=True)
    c.m.mav.setup_signing_send(1, 1, zero, 0)
    assert c.wait_text("Signing off", 3.0) is not None
    assert until(lambda: not face.signing)        # the loop's thread clears the key right after telling
    c.m.disable_signing()
    assert c.command_long(ARM, 1)[0].result == ACCEPTED            # unsigned is obeyed again


def test_gcs_sysid_filter(make_rig):
    listen = free_udp_port()
    r = make_rig(autopilot=GuardedFake(vehicle()), listens=(("127.0.0.1", listen),),
                 options=(("gcs_sysids", "255"),))
    c, ap, face = r.client, r.autopilot, r.face
    other = side_client(listen, sysid=42)
    beats255, beats42 = Beats(c.m), Beats(other.m)
    try:
        assert other.wait_heartbeat(5.0) is not None                # a peer all the same: telemetry is open
        ack, texts = other.command_long(ARM, 1)
        assert ack.result == DENIED and ack.target_system == 42
        assert any("Refused COMMAND_LONG from system 42: not a trusted GCS" in t for t in texts)
        assert not any(call[0] == "arm" for call in ap.calls)
        other.m.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15)
        ack = ack_of(other, M.MAVLINK_MSG_ID_SET_MODE)
        assert ack.result == DENIED and ap.mode != 15
        other.m.mav.mission_clear_all_send(1, 1)
        assert other.wait("MISSION_ACK", 2.0).type == M.MAV_MISSION_DENIED and ap.mission is None
        other.m.mav.param_request_read_send(1, 1, b"SYSID_THISMAV", -1)
        assert other.wait("PARAM_VALUE", 2.0) is not None               # reading stays open
        c.drain()                                                       # (the ACKs to 42 reached it too)
        ack = c.command_long(ARM, 1)[0]
        assert ack.result == ACCEPTED and ack.target_system == 255      # 255 is obeyed
        assert c.set_mode(15)[0].result == ACCEPTED
        other.m.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                       50, 0, -20, 0, 0, 0, 0, 0, 0, 0, 0)
        other.m.mav.setup_signing_send(1, 1, list(KEY), 0)
        other.m.mav.param_set_send(1, 1, b"SYSID_THISMAV", 42.0, M.MAV_PARAM_TYPE_INT32)
        other.m.mav.manual_control_send(1, 1000, 0, 500, 0, 0)          # nor its joystick
        other.m.mav.rc_channels_override_send(1, 1, 2000, 2000, 2000, 2000, 0, 0, 0, 0)
        assert until(lambda: face.stats.rx_untrusted >= 8)
        assert not any(call[0] == "goto" for call in ap.calls) and not face.signing
        # only 255's heartbeats keep the GCS failsafe quiet
        assert ap.lost == 0
        beats255.stop()
        assert until(lambda: ap.lost > 0, 6.0) and ap.lost == 1, \
            "sysid 42's heartbeats kept the GCS failsafe from firing"
    finally:
        beats255.stop()
        beats42.stop()
        other.close()


def test_a_second_uploader_cannot_corrupt_an_upload(make_rig):
    r = make_rig(autopilot=GuardedFake(vehicle()), persona="px4")   # PX4 numbering: every item flown
    c, ap, face = r.client, r.autopilot, r.face
    lat0, lon0 = int(r.config.home[0] * 1e7), int(r.config.home[1] * 1e7)

    def wp(seq, d_lat, alt, sysid_target=1):
        return M.MAVLink_mission_item_int_message(sysid_target, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                  M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, lat0 + d_lat, lon0,
                                                  alt, 0)
    mine = [wp(0, 1000, 20.0), wp(1, 2000, 25.0), wp(2, 3000, 30.0)]
    intruder = encoder(250, 190)

    def from_intruder(msg):
        c.send_raw(bytes(msg.pack(intruder)))
        return c.wait("MISSION_ACK", 2.0, lambda m: m.target_system == 250)

    c.m.mav.mission_count_send(1, 1, len(mine), 0)
    req = c.wait("MISSION_REQUEST_INT", 2.0, lambda m: m.target_system == 255)
    assert req is not None and req.seq == 0
    # the intruder tries to restart, to slip an item in, and to clear: each is DENIED
    assert from_intruder(M.MAVLink_mission_count_message(1, 1, 1, 0)).type == M.MAV_MISSION_DENIED
    assert from_intruder(wp(0, 9000, 99.0)).type == M.MAV_MISSION_DENIED
    assert from_intruder(M.MAVLink_mission_clear_all_message(1, 1, 0)).type == M.MAV_MISSION_DENIED
    # nor may anyone download while the upload runs (ArduPilot denies it too)
    assert from_intruder(M.MAVLink_mission_request_list_message(1, 1, 0)).type == M.MAV_MISSION_DENIED
    assert ap.mission is None
    acked = None
    end = time.monotonic() + 5.0
    c.m.mav.send(mine[0])
    while acked is None and time.monotonic() < end:
        m = c.recv(0.05)
        if m is None:
            continue
        if m.get_type() == "MISSION_REQUEST_INT" and m.target_system == 255 and m.seq > 0:
            c.m.mav.send(mine[m.seq])
        elif m.get_type() == "MISSION_ACK" and m.target_system == 255:
            acked = m.type
    assert acked == M.MAV_MISSION_ACCEPTED
    assert [(it.seq, round(it.z)) for it in face.missions.raw] == [(0, 20), (1, 25), (2, 30)]
    assert len(ap.mission) == 3
    c.send_raw(bytes(M.MAVLink_mission_request_list_message(1, 1, 0).pack(intruder)))   # done: downloads again
    count = c.wait("MISSION_COUNT", 2.0, lambda m: m.target_system == 250)
    assert count is not None and count.count == 3
    # after the upload, a clear from anyone is a clear again (no filter set)
    assert from_intruder(M.MAVLink_mission_clear_all_message(1, 1, 0)).type == M.MAV_MISSION_ACCEPTED
    assert ap.mission == []


def test_command_line_signing_key_file(tmp_path):
    import subprocess
    bad = tmp_path / "bad.key"
    bad.write_text("not a key\n")
    out = subprocess.run([PY, "-m", "sitl", "--no-logs", "--duration", "0.1", "--speedup", "0", "--out", "none",
                          "--controller", "tests.integration.fake_autopilot:FakeEmbedded",
                          "--signing-key-file", str(bad)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1 and str(bad) in lines[0] and "64 hexadecimal" in lines[0], \
        out.stderr
    port = free_udp_port()
    client = Client(port)
    from tests.integration.mav_helpers import start_sitl, stop_sitl, wait_started
    logs = tmp_path / "logs"
    proc = start_sitl("--log-dir", logs, "--no-truth-log", "--speedup", "2", "--signing-key-file", key_file(tmp_path),
                      "--gcs-sysid", "255", port=port)
    try:
        banner = wait_started(proc, 300.0)
        assert banner.startswith("hybrid-sitl:")
        hb = client.wait_heartbeat(20.0)
        assert verifies(hb, KEY)
        assert client.command_long(ARM, 1)[0] is None                    # unsigned: refused
        client.m.setup_signing(KEY, sign_outgoing=True)
        assert client.command_long(ARM, 1)[0].result == ACCEPTED
    finally:
        client.close()
        rc, out_text, err = stop_sitl(proc)
    assert rc == 0, err
    info = json.loads((logs / "run.json").read_text())
    assert info["signing"] is True and info["gcs_sysids"] == "255"
    # the tlog holds the flight without signatures (the spec's rule for logs)
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(logs / "flight.tlog"))
    seen = []
    while (m := log.recv_match()) is not None:
        seen.append(m)
    assert any(m.get_type() == "COMMAND_ACK" for m in seen) and all(not m.get_msgbuf()[2] & 1 for m in seen
                                                                    if m.get_msgbuf()[0] == 253)
