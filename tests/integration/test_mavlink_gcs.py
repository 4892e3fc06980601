"""What ground stations ask for at connection: PROTOCOL_VERSION, PING, TIMESYNC, home, one-shot
REQUEST_MESSAGE for every message we send, the standard modes, the personas' parameter encodings,
and a replay of QGroundControl's connection sequence (src/Vehicle/InitialConnectStateMachine.cc).

pymavlink 2.4.50's ``ardupilotmega`` dialect (the client's) lacks PROTOCOL_VERSION and the standard
modes messages: they arrive as ``UNKNOWN_<id>`` and are decoded here from their payload.
"""
from __future__ import annotations

import struct
import time

import pytest
from pymavlink.dialects.v20 import development as dev

from autopilot.mavlink.persona import persona as make_persona
from autopilot.mavlink.telemetry import STREAMS
from autopilot.parameters import BY_NAME
from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import mavlink, vehicle

ACCEPTED, DENIED, FAILED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_FAILED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
REQ = mavlink.MAV_CMD_REQUEST_MESSAGE
PROTOCOL_VERSION, COMPONENT_INFORMATION, COMPONENT_METADATA = 300, 395, 397
AVAILABLE_MODES, CURRENT_MODE, AVAILABLE_MODES_MONITOR = 435, 436, 437
BYTEWISE = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
C_CAST = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST


def unknown(msg_id):
    return f"UNKNOWN_{msg_id}"


def payload(msg, size):
    """A MAVLink 2 payload with its truncated trailing zeros put back."""
    buf = bytes(msg.get_msgbuf())
    assert buf[0] == mavlink.PROTOCOL_MARKER_V2
    return buf[10:10 + buf[1]].ljust(size, b"\0")


def protocol_version(msg):
    return struct.unpack("<HHH8B8B", payload(msg, 22))[:3]


def decode(msg, cls):
    """A development-dialect message from an UNKNOWN_<id> packet."""
    vals = cls.unpacker.unpack(payload(msg, cls.unpacker.size))
    return dict(zip(cls.ordered_fieldnames, vals))


def request(c, msg_id, *params, timeout=1.0):
    """REQUEST_MESSAGE -> (ACK, the requested message or None); the message must follow the ACK."""
    t0 = time.monotonic()
    ack, _ = c.command_long(REQ, msg_id, *params, timeout=timeout, linger=0.0)
    assert ack is not None, f"no ACK for REQUEST_MESSAGE {msg_id}"
    assert time.monotonic() - t0 < timeout
    cls = mavlink.mavlink_map.get(msg_id)
    got = c.wait(cls.msgname if cls is not None else unknown(msg_id), 1.0) if ack.result == ACCEPTED else None
    return ack, got


@pytest.mark.parametrize("persona", ["ardupilot", "px4"])
def test_protocol_version_both_routes_mavlink2(make_rig, persona):
    c = make_rig(persona=persona).client
    ack, msg = request(c, PROTOCOL_VERSION)
    assert ack.result == ACCEPTED and msg is not None
    assert protocol_version(msg) == (200, 100, 200)
    assert msg.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2
    ack, _ = c.command_long(mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1)
    assert ack.result == ACCEPTED
    msg = c.wait(unknown(PROTOCOL_VERSION), 1.0)
    assert msg is not None and protocol_version(msg) == (200, 100, 200)
    assert msg.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2


def test_ping_and_timesync(rig):
    c = rig.client
    c.drain()
    c.m.mav.ping_send(123456789, 42, 0, 0)
    pong = c.wait("PING", 1.0)
    assert pong is not None and (pong.time_usec, pong.seq) == (123456789, 42)
    assert (pong.target_system, pong.target_component) == (c.sysid, c.compid)
    assert pong.get_srcSystem() == 1
    c.m.mav.ping_send(1, 43, 1, 1)                 # an answer to a ping of ours: not answered
    assert c.wait("PING", 0.5) is None

    st = c.wait("SYSTEM_TIME", 2.0)
    c.m.mav.timesync_send(0, 987654321)
    ts = c.wait("TIMESYNC", 1.0)
    assert ts is not None and ts.ts1 == 987654321
    # our time: the sim clock's calendar time, as SYSTEM_TIME (2x real time here: within a few s)
    assert abs(ts.tc1 / 1e9 - st.time_unix_usec / 1e6) < 3.0
    c.m.mav.timesync_send(5, 987654321)           # an answer (tc1 != 0): ignored
    assert c.wait("TIMESYNC", 0.5) is None


def test_get_home_position(rig):
    c = rig.client
    ack, _ = c.command_long(mavlink.MAV_CMD_GET_HOME_POSITION)
    assert ack.result == ACCEPTED
    home = c.wait("HOME_POSITION", 1.0)
    lat, lon, alt = rig.face.home
    assert home is not None and home.latitude == round(lat * 1e7) and home.longitude == round(lon * 1e7)


@pytest.mark.parametrize("persona", ["ardupilot", "px4"])
def test_request_message_for_every_message_we_send(make_rig, persona):
    r = make_rig(persona=persona)
    c = r.client
    for name in STREAMS:                     # streams off: what comes is the one-shot answer
        if name != "HEARTBEAT":
            c.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(mavlink, "MAVLINK_MSG_ID_" + name), -1)
    c.collect(0.3)
    c.drain()
    for name in STREAMS:
        msg_id = getattr(mavlink, "MAVLINK_MSG_ID_" + name)
        ack, msg = request(c, msg_id)
        if name.startswith("POSITION_TARGET") and r.face.status.target_ned_m is None:
            assert ack.result == FAILED, name            # nothing to report at rest
            continue
        if name in ("EKF_STATUS_REPORT", "ESTIMATOR_STATUS") and r.face.estimator is None:
            assert ack.result == UNSUPPORTED, name       # no estimator flown on (--estimator off)
            continue
        assert ack.result == ACCEPTED and msg is not None, name
    for msg_id in (PROTOCOL_VERSION, CURRENT_MODE, AVAILABLE_MODES_MONITOR):
        ack, msg = request(c, msg_id)
        assert ack.result == ACCEPTED and msg is not None, msg_id
    cur = decode(c.wait(unknown(CURRENT_MODE), 2.0), dev.MAVLink_current_mode_message)
    assert cur["custom_mode"] == make_persona(persona).custom_mode(r.face.status.mode)
    # what we cannot send: UNSUPPORTED at once, no STATUSTEXT
    for msg_id in (mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW, COMPONENT_METADATA, COMPONENT_INFORMATION, 12345):
        t0 = time.monotonic()
        ack, texts = c.command_long(REQ, msg_id)
        assert ack.result == UNSUPPORTED and time.monotonic() - t0 < 0.5 and not texts, msg_id


@pytest.mark.parametrize("persona", ["ardupilot", "px4"])
def test_available_and_current_modes(make_rig, persona):
    r = make_rig(persona=persona)
    c = r.client
    modes = make_persona(persona).available_modes()
    ack, _ = c.command_long(REQ, AVAILABLE_MODES, 0, linger=0.0)
    assert ack.result == ACCEPTED
    got = []
    for _ in modes:
        m = c.wait(unknown(AVAILABLE_MODES), 1.0)
        assert m is not None
        got.append(decode(m, dev.MAVLink_available_modes_message))
    assert [g["mode_index"] for g in got] == list(range(1, len(modes) + 1))
    assert all(g["number_modes"] == len(modes) for g in got)
    assert [(g["standard_mode"], g["custom_mode"]) for g in got] == [(m[0], m[1]) for m in modes]
    ack, m = request(c, AVAILABLE_MODES, 2)
    assert ack.result == ACCEPTED and decode(m, dev.MAVLink_available_modes_message)["mode_index"] == 2
    assert c.command_long(REQ, AVAILABLE_MODES, len(modes) + 1)[0].result == DENIED
    # CURRENT_MODE follows a mode change at once, with the intended mode
    if persona == "px4":
        ack, _ = c.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 3)            # Position
        want, want_std = 3 << 16, 1                                          # MAV_STANDARD_MODE_POSITION_HOLD
    else:
        ack, _ = c.set_mode(15)                                              # GUIDED
        want, want_std = 15, 0                                               # not a standard mode
    assert ack.result == ACCEPTED
    cur = c.wait(unknown(CURRENT_MODE), 1.5, lambda m: decode(m, dev.MAVLink_current_mode_message)["custom_mode"]
                 == want)
    assert cur is not None
    cur = decode(cur, dev.MAVLink_current_mode_message)
    assert cur["intended_custom_mode"] == want and cur["standard_mode"] == want_std


@pytest.mark.parametrize("persona, have, lack", [("ardupilot", C_CAST, BYTEWISE), ("px4", BYTEWISE, C_CAST)])
def test_autopilot_version_says_the_parameter_encoding(make_rig, persona, have, lack):
    c = make_rig(persona=persona).client
    ack, av = request(c, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == ACCEPTED and av.capabilities & have and not av.capabilities & lack


# ---------------------------------------------------------------------- parameters (the real autopilot)
def f32_of_int(v):
    return struct.unpack("<f", struct.pack("<i", v))[0]


def int_of_f32(f):
    return struct.unpack("<i", struct.pack("<f", f))[0]


def set_and_watch(c, name, value, ptype, timeout=1.5):
    c.drain()
    c.m.mav.param_set_send(1, 1, name.encode(), value, ptype)
    msgs = c.collect(timeout)
    return ([m for m in msgs if m.get_type() == "PARAM_VALUE" and m.param_id == name],
            [m for m in msgs if m.get_type() == "PARAM_ERROR"], c.texts(msgs))


@pytest.fixture
def real_px4(make_rig):
    Autopilot = real_autopilot_factory()
    return make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), persona="px4")


@pytest.fixture
def real_ardupilot(make_rig):
    Autopilot = real_autopilot_factory()
    return make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")))


def test_px4_persona_parameters_are_bytewise(real_px4):
    c, ap = real_px4.client, real_px4.autopilot
    got = c.param_list(len(real_px4.face._param_values()))
    assert set(BY_NAME) <= set(got)                      # ours, then PX4's names (test_mavlink_params.py)
    # FS_GCS_ACTION starts at 0: PX4's NAV_DLL_ACT default (no datalink-loss action), which stands for it
    assert int_of_f32(got["FS_GCS_ACTION"].param_value) == ap.p.fs_gcs_action == 0
    assert got["FS_GCS_ACTION"].param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert int_of_f32(got["SYSID_THISMAV"].param_value) == 1
    assert got["FS_GCS_TIMEOUT"].param_value == pytest.approx(ap.p.fs_gcs_timeout_s)

    pv, err, _ = set_and_watch(c, "FS_GCS_ACTION", f32_of_int(2), mavlink.MAV_PARAM_TYPE_INT32)
    assert ap.p.fs_gcs_action == 2 and pv and int_of_f32(pv[-1].param_value) == 2 and not err
    # a float-encoded value for an integer parameter: refused as PX4 does (no change, no PARAM_VALUE)
    pv, err, texts = set_and_watch(c, "FS_GCS_ACTION", 3.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert ap.p.fs_gcs_action == 2 and not pv and any("param types mismatch param: FS_GCS_ACTION" in t
                                                      for t in texts)
    # out of range: refused, the current value answered
    pv, err, texts = set_and_watch(c, "FS_GCS_ACTION", f32_of_int(7), mavlink.MAV_PARAM_TYPE_INT32)
    assert ap.p.fs_gcs_action == 2 and pv and int_of_f32(pv[-1].param_value) == 2 and texts and not err
    pv, err, _ = set_and_watch(c, "FS_GCS_TIMEOUT", 7.5, mavlink.MAV_PARAM_TYPE_REAL32)
    assert ap.p.fs_gcs_timeout_s == 7.5 and pv[-1].param_value == 7.5


def test_ardupilot_persona_refuses_what_is_not_a_whole_number(real_ardupilot):
    c, ap = real_ardupilot.client, real_ardupilot.autopilot
    # a bytewise 2 sent to a C-cast autopilot (2.8e-45): refused, not rounded to 0
    for bad in (f32_of_int(2), 2.5):
        pv, err, texts = set_and_watch(c, "FS_GCS_ACTION", bad, mavlink.MAV_PARAM_TYPE_INT32)
        assert ap.p.fs_gcs_action == 1 and pv and pv[-1].param_value == 1.0
        assert any("not a whole number" in t for t in texts)
        assert err and err[-1].error == mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    pv, err, _ = set_and_watch(c, "FS_GCS_ACTION", 2.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert ap.p.fs_gcs_action == 2 and pv[-1].param_value == 2.0 and not err
    pv, err, _ = set_and_watch(c, "NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert not pv and err and err[-1].error == mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST
    assert err[-1].param_id == "NO_SUCH_PARAM" and err[-1].target_system == c.sysid
    pv, err, _ = set_and_watch(c, "SYSID_THISMAV", 3.0, mavlink.MAV_PARAM_TYPE_INT32)
    assert pv and pv[-1].param_value == 1.0 and err[-1].error == mavlink.MAV_PARAM_ERROR_PERMISSION_DENIED


# ---------------------------------------------------------------------- QGroundControl's connection
def replay_qgc(c, persona):
    """QGroundControl's initial connection (InitialConnectStateMachine and Vehicle): every request
    must be answered, quickly, over MAVLink 2.  Returns the packets received."""
    seen = []

    def ask(msg_id, *params):
        ack, msg = request(c, msg_id, *params)
        seen.append(ack)
        return ack, msg

    c.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
    ack, av = ask(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == ACCEPTED and av is not None
    ack, pv = ask(PROTOCOL_VERSION)           # QGC asks a PX4 for it, and drops to MAVLink 1 without it
    assert ack.result == ACCEPTED and protocol_version(pv)[2] == 200
    # component information: COMPONENT_METADATA, then the deprecated COMPONENT_INFORMATION
    for msg_id in (COMPONENT_METADATA, COMPONENT_INFORMATION):
        assert ask(msg_id)[0].result == UNSUPPORTED
    # standard modes, one index at a time from 1 until mode_index == number_modes
    k, names = 1, []
    while True:
        ack, m = ask(AVAILABLE_MODES, k)
        assert ack.result == ACCEPTED and m is not None
        mode = decode(m, dev.MAVLink_available_modes_message)
        names.append(mode["custom_mode"])
        if mode["mode_index"] >= mode["number_modes"]:
            break
        k += 1
    assert len(names) == len(make_persona(persona).available_modes())
    # parameters
    c.m.mav.param_request_list_send(1, 1)
    got = set()
    end = time.monotonic() + 5.0
    while time.monotonic() < end:
        m = c.wait("PARAM_VALUE", 1.0)
        if m is not None:
            got.add(m.param_index)
            if len(got) == m.param_count:
                break
    assert got and len(got) == max(got) + 1
    # mission download, then the geofence and the rally points when AUTOPILOT_VERSION says they are kept
    lists = [mavlink.MAV_MISSION_TYPE_MISSION]
    if av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE:
        lists.append(mavlink.MAV_MISSION_TYPE_FENCE)
    if av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY:
        lists.append(mavlink.MAV_MISSION_TYPE_RALLY)
    for mt in lists:
        c.m.mav.mission_request_list_send(1, 1, mt)
        mc = c.wait("MISSION_COUNT", 2.0, lambda m, mt=mt: m.mission_type == mt)
        assert mc is not None, mt
        for seq in range(mc.count):
            c.m.mav.mission_request_int_send(1, 1, seq, mt)
            assert c.wait("MISSION_ITEM_INT", 2.0, lambda m, s=seq: m.seq == s) is not None
        if mc.count:
            c.m.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, mt)
    # home, the vehicle state, message rates
    ack, home = ask(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == ACCEPTED and home is not None
    ack, _ = c.command_long(mavlink.MAV_CMD_GET_HOME_POSITION)
    assert ack.result == ACCEPTED and c.wait("HOME_POSITION", 1.0) is not None
    ack, ext = ask(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
    assert ack.result == ACCEPTED and ext is not None
    ack, _ = c.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 50_000)
    assert ack.result == ACCEPTED
    return seen


@pytest.mark.parametrize("persona", ["ardupilot", "px4"])
def test_qgroundcontrol_connection_sequence(make_rig, persona):
    c = make_rig(persona=persona).client
    c.seen.clear()
    replay_qgc(c, persona)
    c.collect(0.5)
    assert c.seen and all(m.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2 for m in c.seen)


def test_qgroundcontrol_connection_sequence_with_a_geofence(real_ardupilot):
    """The real autopilot keeps a geofence and rally points: QGroundControl's connection downloads
    those lists too (MISSION_FENCE and MISSION_RALLY in AUTOPILOT_VERSION), each answered."""
    c = real_ardupilot.client
    c.seen.clear()
    replay_qgc(c, "ardupilot")
    counts = {m.mission_type: m.count for m in c.seen if m.get_type() == "MISSION_COUNT"}
    assert set(counts) == {mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                           mavlink.MAV_MISSION_TYPE_RALLY}, counts
