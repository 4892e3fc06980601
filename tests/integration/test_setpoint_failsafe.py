"""The setpoint-stream failsafe and PX4's Offboard rules, against the real autopilot (in-process SITL,
pymavlink on 127.0.0.1): Offboard is refused without a setpoint stream; a stream being flown that
stops for FS_SP_TIMEOUT triggers FS_SP_ACTION; in the ArduPilot persona a GUIDED stream does too,
and a single goto does not."""
from __future__ import annotations

import time

import pytest

from autopilot.api import Mode
from autopilot.mavlink.persona import PX4, px4_custom_mode
from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import mavlink, vehicle

M = mavlink
POSITION_ONLY = 0b110111111000
OFFBOARD = px4_custom_mode(PX4.OFFBOARD)
HOLD = px4_custom_mode(PX4.AUTO, PX4.LOITER)


@pytest.fixture
def flying(make_rig):
    """A rig whose real autopilot is armed and holding at 10 m."""
    Autopilot = real_autopilot_factory()

    def make(persona):
        r = make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), speedup=4.0, persona=persona)
        c = r.client
        assert c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == M.MAV_RESULT_ACCEPTED
        assert c.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)[0].result == M.MAV_RESULT_ACCEPTED
        assert c.wait("GLOBAL_POSITION_INT", 30.0, lambda g: g.relative_alt > 9500) is not None
        return r
    return make


def stream(c, north, east, down, seconds, rate_hz=10.0, frame=M.MAV_FRAME_LOCAL_NED):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        c.m.mav.set_position_target_local_ned_send(0, 1, 1, frame, POSITION_ONLY, north, east, down,
                                                   0, 0, 0, 0, 0, 0, 0, 0)
        c.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        c.recv(1.0 / rate_hz)


def test_px4_offboard_needs_a_stream_and_its_loss_holds(flying):
    r = flying("px4")
    c, ap = r.client, r.autopilot
    ack, _ = c.command_long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4.OFFBOARD)
    assert ack.result == M.MAV_RESULT_DENIED and any("setpoint stream" in t for t in c.texts(c.seen))
    # setpoints before Offboard are kept, not flown (PX4: the stream comes first)
    stream(c, 6.0, 0.0, -10.0, 0.5)
    assert ap.target is None or abs(ap.target[0] - 6.0) > 1e-6
    ack, _ = c.command_long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4.OFFBOARD)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert c.wait("HEARTBEAT", 3.0, lambda h: h.custom_mode == OFFBOARD) is not None
    stream(c, 6.0, 0.0, -10.0, 1.5)
    assert ap.mode == Mode.GUIDED and abs(ap.target[0] - 6.0) < 1e-6
    # the stream stops (heartbeats go on): after FS_SP_TIMEOUT (1 s) the vehicle holds
    end = time.monotonic() + 6.0
    hb = None
    while time.monotonic() < end and hb is None:
        c.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = c.wait("HEARTBEAT", 0.3, lambda h: h.custom_mode == HOLD)
    assert hb is not None and ap.mode == Mode.QHOVER
    assert any("Setpoint failsafe" in t for t in c.texts(c.seen))


def test_ardupilot_guided_stream_loss_and_single_goto(flying):
    r = flying("ardupilot")
    c, ap = r.client, r.autopilot
    assert c.set_mode(int(Mode.GUIDED))[0].result == M.MAV_RESULT_ACCEPTED
    # one setpoint (a goto) is not a stream: no failsafe when nothing follows
    c.m.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POSITION_ONLY, 3.0, 0.0, -10.0,
                                               0, 0, 0, 0, 0, 0, 0, 0)
    # (waits for what the loop has done, not for fixed times: beside another test worker the
    # loop may run behind its speed-up for a while)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30.0 and (ap.target is None or abs(ap.target[0] - 3.0) > 1e-6):
        c.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        c.recv(0.2)
    assert ap.target is not None and abs(ap.target[0] - 3.0) < 1e-6
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.5:
        c.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        c.recv(0.2)
    assert ap.mode == Mode.GUIDED and abs(ap.target[0] - 3.0) < 1e-6
    # a stream (10 Hz) that stops: FS_SP_ACTION (3: hold)
    stream(c, -4.0, 2.0, -11.0, 1.0)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30.0 and ap.mode == Mode.GUIDED:
        c.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        c.recv(0.2)
    assert ap.mode == Mode.QHOVER
    # (the mode is seen changed a moment before the loop thread has sent the STATUSTEXT)
    assert any("Setpoint failsafe: stream lost, hold" in t for t in c.texts(c.seen)) or \
        c.wait_text("Setpoint failsafe: stream lost, hold", 3.0) is not None
