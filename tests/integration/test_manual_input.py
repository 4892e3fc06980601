"""Manual input over MAVLink (autopilot.mavlink.manual): MANUAL_CONTROL and RC_CHANNELS_OVERRIDE fly
the real tail-sitter autopilot in QHOVER / LOITER (in-process SITL at 4x, pymavlink on 127.0.0.1),
RC_CHANNELS reports the sticks in force, and packets for another system, out of range or random
are ignored or clamped without stopping the loop.  The encodings are checked without a simulation."""
from __future__ import annotations

import math
import random
import time

import numpy as np
import pytest

from autopilot.api import Mode
from autopilot.mavlink.manual import manual_control_sticks, rc_override_sticks, sticks_pwm
from autopilot.mavlink.persona import PX4, px4_custom_mode
from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import mavlink, stream_for, random_message, vehicle

M = mavlink
NO = 65535                      # RC_CHANNELS_OVERRIDE: ignore this channel
HOLD, POSITION = px4_custom_mode(PX4.AUTO, PX4.LOITER), px4_custom_mode(PX4.POSCTL)


# ---------------------------------------------------------------------- encodings (no simulation)
def test_manual_control_axes_map_to_the_sticks():
    assert manual_control_sticks(1000, 0, 500, 0) == (0.0, 1.0, 0.0, 0.0)           # x: pitch forward
    assert manual_control_sticks(0, -1000, 1000, 1000) == (-1.0, 0.0, 1.0, 1.0)     # y left, z full, r right
    assert manual_control_sticks(0, 0, 0, 0)[2] == -1.0                              # z 0: full down
    # out of range: clamped; INT16_MAX: the axis is unused
    assert manual_control_sticks(-32768, 32000, -5000, 32767) == (1.0, -1.0, -1.0, None)


def test_rc_override_channels_map_to_the_sticks_and_back():
    assert rc_override_sticks((2000, 1000, 1500, 1250)) == (1.0, 1.0, 0.0, -0.5)    # ch2 low: pitch forward
    assert rc_override_sticks((NO, 0, NO, 3000)) == (None, 0.0, None, 1.0)          # ignore, release, clamp
    assert rc_override_sticks((1, 999, 65534, 1500)) == (-1.0, 1.0, 1.0, 0.0)
    assert sticks_pwm((1.0, 1.0, 0.0, -0.5)) == [2000, 1000, 1500, 1250]
    assert sticks_pwm((float("nan"), 0.0, 0.0, 0.0))[0] == 1500


def test_rc_channels_stream_and_an_autopilot_without_sticks(rig):
    """RC_CHANNELS at its default 4 Hz of sim time, centred; sticks sent to an autopilot that takes
    none are refused with a STATUSTEXT at most once a second, and the loop runs on."""
    c = rig.client
    got, texts, last = [], [], 0.0
    end = time.monotonic() + 4.0
    while time.monotonic() < end:
        if time.monotonic() - last > 0.1:
            last = time.monotonic()
            c.m.mav.manual_control_send(1, 1000, 0, 500, 0, 0)
        m = c.recv(0.05)
        if m is not None and m.get_type() == "RC_CHANNELS":
            got.append(m)
        elif m is not None and m.get_type() == "STATUSTEXT":
            texts.append(m.text)
    span = (got[-1].time_boot_ms - got[0].time_boot_ms) / 1000.0
    print(f"\nRC_CHANNELS: {len(got)} in {span:.2f} s of sim time")
    assert (len(got) - 1) / span == pytest.approx(4.0, abs=0.5)
    assert all((m.chan1_raw, m.chan2_raw, m.chan3_raw, m.chan4_raw) == (1500,) * 4 for m in got)
    refused = [t for t in texts if t.startswith("MANUAL_CONTROL")]
    print(f"refusals: {refused[:1]} x{len(refused)}")
    assert 1 <= len(refused) <= 10                # 4 s of wall time at 2x: one a second of sim time
    assert rig.face.stats.rx_handler_errors == 0 and rig.error is None
    ack, _ = c.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_RC_CHANNELS, 100_000)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    c.drain()
    fast = [m for m in c.collect(1.0) if m.get_type() == "RC_CHANNELS"]
    span = (fast[-1].time_boot_ms - fast[0].time_boot_ms) / 1000.0
    assert (len(fast) - 1) / span == pytest.approx(10.0, abs=1.0)


# ---------------------------------------------------------------------- flown
def hover(make_rig, persona="ardupilot"):
    """A rig whose real tail-sitter autopilot is armed and hovering at 10 m in QHOVER (PX4: shown as Hold)."""
    Autopilot = real_autopilot_factory()
    r = make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), speedup=4.0, persona=persona)
    c = r.client
    assert c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == M.MAV_RESULT_ACCEPTED
    assert c.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)[0].result == M.MAV_RESULT_ACCEPTED
    assert c.wait("GLOBAL_POSITION_INT", 30.0, lambda g: g.relative_alt > 9500) is not None
    assert c.wait("HEARTBEAT", 10.0, lambda h: h.custom_mode == (HOLD if persona == "px4" else Mode.QHOVER))
    return r


@pytest.fixture
def hovering(make_rig):
    return hover(make_rig)


def _pos(seen):
    return [m for m in seen if m.get_type() == "LOCAL_POSITION_NED"]


def test_manual_control_flies_forward_and_rc_channels_report_it(hovering):
    r = hovering
    c, ap = r.client, r.autopilot
    psi = ap.heading_ref
    seen = stream_for(c, 8.0, lambda _: c.m.mav.manual_control_send(1, 1000, 0, 500, 0, 0),
                      keep=("LOCAL_POSITION_NED", "RC_CHANNELS"))
    pos = _pos(seen)
    t0 = pos[0].time_boot_ms
    steady = [m for m in pos if m.time_boot_ms - t0 >= 4000]
    dt = (steady[-1].time_boot_ms - steady[0].time_boot_ms) / 1000.0
    along = ((steady[-1].x - steady[0].x) * math.cos(psi) + (steady[-1].y - steady[0].y) * math.sin(psi)) / dt
    print(f"\nMANUAL_CONTROL x=1000 in QHOVER: {along:.2f} m/s along the heading "
          f"{math.degrees(psi):.0f} deg; height {-steady[-1].z:.1f} m")
    assert ap.mode == Mode.QHOVER and along == pytest.approx(3.0, abs=0.3)
    assert abs(steady[-1].z + 10.0) < 1.0
    rc = [m for m in seen if m.get_type() == "RC_CHANNELS"]
    assert len(rc) >= 4 and rc[-1].chancount == 4
    assert (rc[-1].chan1_raw, rc[-1].chan2_raw, rc[-1].chan3_raw, rc[-1].chan4_raw) == (1500, 1000, 1500, 1500)
    assert rc[-1].chan5_raw == NO
    # the joystick stops: it reads centred 1 s (wall) later, 4 s of sim time at 4x, and the vehicle
    # brakes and holds
    after = _pos(stream_for(c, 12.0, lambda _: None))
    late = [m for m in after if m.time_boot_ms - after[0].time_boot_ms >= 9000]
    print(f"joystick gone: {math.hypot(after[-1].x - after[0].x, after[-1].y - after[0].y):.1f} m more, then "
          f"{max(math.hypot(m.vx, m.vy) for m in late):.2f} m/s at most")
    assert ap.sticks() == (0.0, 0.0, 0.0, 0.0) and max(math.hypot(m.vx, m.vy) for m in late) < 0.3
    ack, _ = c.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_RC_CHANNELS, linger=0.0)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    got = c.wait("RC_CHANNELS", 2.0)
    assert got is not None and got.chan2_raw == 1500


def test_rc_override_climbs_and_yaws_in_loiter(hovering):
    r = hovering
    c, ap = r.client, r.autopilot
    assert c.set_mode(int(Mode.LOITER))[0].result == M.MAV_RESULT_ACCEPTED
    psi0 = ap.heading_ref
    seen = _pos(stream_for(c, 6.0, lambda _: c.m.mav.rc_channels_override_send(
        1, 1, 1500, 1500, 2000, 2000, NO, NO, NO, NO)))
    t0 = seen[0].time_boot_ms
    steady = [m for m in seen if m.time_boot_ms - t0 >= 2000]
    dt = (steady[-1].time_boot_ms - steady[0].time_boot_ms) / 1000.0
    climb = (steady[0].z - steady[-1].z) / dt
    turned = math.degrees((ap.heading_ref - psi0) % (2 * math.pi))
    print(f"\nRC override throttle and yaw high in LOITER: climb {climb:.2f} m/s, turned {turned:.0f} deg, "
          f"drift {max(math.hypot(m.x - seen[0].x, m.y - seen[0].y) for m in seen):.2f} m")
    assert ap.mode == Mode.LOITER and climb == pytest.approx(2.0, abs=0.3)
    assert turned == pytest.approx(20.0 * 6.0, abs=25.0)
    assert max(math.hypot(m.x - seen[0].x, m.y - seen[0].y) for m in seen) < 1.5
    # released (0) and ignored (UINT16_MAX) channels: centred, or as they were
    c.m.mav.rc_channels_override_send(1, 1, NO, 0, 0, NO, NO, NO, NO, NO)
    assert c.wait("RC_CHANNELS", 3.0, lambda m: m.chan3_raw == 1500 and m.chan4_raw == 2000) is not None


def test_packets_for_another_system_out_of_range_or_random_are_harmless(hovering):
    r = hovering
    c, ap, face = r.client, r.autopilot, r.face
    other = face.stats.rx_other_target
    # for system 2: not flown
    seen = _pos(stream_for(c, 3.0, lambda _: (c.m.mav.manual_control_send(2, 1000, 1000, 1000, 1000, 0),
                                            c.m.mav.rc_channels_override_send(2, 1, 2000, 2000, 2000, 2000,
                                                                              NO, NO, NO, NO))))
    assert face.stats.rx_other_target - other >= 10 and ap.sticks() == (0.0, 0.0, 0.0, 0.0)
    assert max(math.hypot(m.x - seen[0].x, m.y - seen[0].y) for m in seen) < 0.5
    # out of range: clamped to full travel (and still flown within the limits)
    c.m.mav.manual_control_send(1, -32768, 32000, -30000, 0, 0)
    assert c.wait("RC_CHANNELS", 3.0, lambda m: (m.chan1_raw, m.chan2_raw, m.chan3_raw) == (2000, 2000, 1000))
    # random MANUAL_CONTROL and RC_CHANNELS_OVERRIDE packets (every field anywhere in its range)
    rnd = random.Random(7)
    for k in range(200):
        cls = (M.MAVLink_manual_control_message, M.MAVLink_rc_channels_override_message)[k % 2]
        msg = random_message(cls, rnd, target=(1, 1))
        if k % 2 == 0:
            msg.target = 1
        c.m.mav.send(msg)
    stream_for(c, 1.0, lambda _: None)          # (GCS heartbeats go on: no GCS failsafe)
    assert face.stats.rx_handler_errors == 0 and r.loop.t_us > 0 and r.error is None
    assert all(-1.0 <= v <= 1.0 for v in ap.sticks())
    # centred again: the vehicle hovers on
    stream_for(c, 4.0, lambda _: c.m.mav.manual_control_send(1, 0, 0, 500, 0, 0))
    assert ap.armed and ap.mode == Mode.QHOVER and ap.phase == "hold" and ap.crash_reason is None


def test_px4_persona_flies_the_joystick_in_position_only(make_rig):
    r = hover(make_rig, "px4")
    c, ap = r.client, r.autopilot
    # Hold (where the take-off ends): the joystick is not flown
    seen = _pos(stream_for(c, 2.0, lambda _: c.m.mav.manual_control_send(1, 0, 1000, 500, 0, 0)))
    assert ap.sticks() == (0.0, 0.0, 0.0, 0.0)
    assert max(math.hypot(m.x - seen[0].x, m.y - seen[0].y) for m in seen) < 0.5
    ack, _ = c.command_long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4.POSCTL)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert c.wait("HEARTBEAT", 3.0, lambda h: h.custom_mode == POSITION) is not None
    psi = ap.heading_ref
    seen = _pos(stream_for(c, 6.0, lambda _: c.m.mav.manual_control_send(1, 0, 1000, 500, 0, 0)))
    steady = [m for m in seen if m.time_boot_ms - seen[0].time_boot_ms >= 3000]
    dt = (steady[-1].time_boot_ms - steady[0].time_boot_ms) / 1000.0
    right = ((steady[-1].y - steady[0].y) * math.cos(psi) - (steady[-1].x - steady[0].x) * math.sin(psi)) / dt
    print(f"\nPX4 Position, MANUAL_CONTROL y=1000: {right:.2f} m/s to the right of the heading")
    assert ap.mode == Mode.QHOVER and right == pytest.approx(3.0, abs=0.3)


def test_a_joystick_at_its_wall_clock_rate_is_held_at_a_speed_up(hovering):
    """At 4x a joystick sending at 2 Hz of wall time is 2 s of sim time between packets, more than the
    core's 1 s: the face holds each axis for 1 s of wall time, so it never reads centred between
    packets, and reads centred about 1 s (wall) after the last one."""
    r = hovering
    c, ap = r.client, r.autopilot
    readings, last = [], 0.0
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        if time.monotonic() - last >= 0.5:
            last = time.monotonic()
            c.m.mav.manual_control_send(1, 1000, 0, 500, 0, 0)
            c.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        time.sleep(0.02)
        readings.append(ap.sticks()[1])
    held = readings[10:]                               # (after the first packet arrived)
    print(f"\n2 Hz (wall) joystick at 4x: pitch read full in {sum(v == 1.0 for v in held)} of {len(held)} samples")
    assert all(v == 1.0 for v in held)
    t_last = last
    while ap.sticks()[1] != 0.0 and time.monotonic() - t_last < 5.0:
        time.sleep(0.02)
    gone = time.monotonic() - t_last
    print(f"centred {gone:.2f} s (wall) after the last packet")
    assert 0.7 < gone < 1.6


# ---------------------------------------------------------------------- modes and the RC failsafe
def _set(c, name, value):
    c.m.mav.param_set_send(1, 1, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
    pv = c.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == name)
    assert pv is not None and pv.param_value == pytest.approx(value), name


def _joystick(c, seconds, x=1000):
    """MANUAL_CONTROL (pitch ``x``) and GCS heartbeats at 10 Hz of wall time for ``seconds`` of sim
    time; the texts seen."""
    seen = stream_for(c, seconds, lambda _: c.m.mav.manual_control_send(1, x, 0, 500, 0, 0), keep=("STATUSTEXT",))
    return c.texts(seen)


def _quiet(c, seconds):
    """Heartbeats only (no manual input) for ``seconds`` of sim time: the texts and HEARTBEATs seen."""
    seen = stream_for(c, seconds, lambda _: None, keep=("STATUSTEXT", "HEARTBEAT"))
    return c.texts(seen), [m for m in seen if m.get_type() == "HEARTBEAT"]


def test_qloiter_is_accepted_reported_and_flies_the_sticks(hovering):
    r = hovering
    c, ap = r.client, r.autopilot
    assert c.set_mode(19)[0].result == M.MAV_RESULT_ACCEPTED              # ArduPlane's QLOITER
    assert c.wait("HEARTBEAT", 3.0, lambda h: h.custom_mode == 19) is not None and c.m.flightmode == "QLOITER"
    x0 = ap._last.position_ned_m.copy()
    _set(c, "THR_FAILSAFE", 0)
    _joystick(c, 6.0)
    moved = float(np.hypot(*(ap._last.position_ned_m[:2] - x0[:2])))
    print(f"\nQLOITER, pitch stick 6 s: {moved:.1f} m")
    assert ap.mode == Mode.QLOITER and moved > 10.0


def test_rc_failsafe_lands_once_in_arduplane_words_and_the_sticks_do_not_take_over_again(hovering):
    """ArduPlane's Q-mode short failsafe: manual input that flew QHOVER stops for FS_SHORT_TIMEOUT
    (and the wall-clock floor): one "RC Short Failsafe: switched to QLAND", QLAND; the joystick back:
    "RC Short Failsafe Cleared", still QLAND (a mode change gives the sticks back)."""
    r = hovering
    c, ap = r.client, r.autopilot
    assert not _quiet(c, 2.5)[0] or ap.mode == Mode.QHOVER      # no manual input yet: no failsafe
    assert ap.mode == Mode.QHOVER
    _joystick(c, 1.0)
    texts, hbs = _quiet(c, 10.0)           # 2.5 s of wall time: past FS_SHORT_TIMEOUT and the 1.5 s floor
    print(f"\nsticks stopped: {[t for t in texts if 'Failsafe' in t]}")
    assert [t for t in texts if t.startswith(("RC Short", "RC Long"))] == ["RC Short Failsafe: switched to QLAND"]
    assert "RC failsafe: manual input lost, land" in texts
    assert ap.mode == Mode.QLAND and hbs[-1].custom_mode == int(Mode.QLAND)
    texts = _joystick(c, 2.0)
    assert "RC Short Failsafe Cleared" in texts and ap.mode == Mode.QLAND
    assert sum(t.startswith("RC Short Failsafe:") for t in c.texts(c.seen)) <= 1


def test_rc_failsafe_long_event_rtl_when_the_short_one_is_disabled(hovering):
    r = hovering
    c, ap = r.client, r.autopilot
    _set(c, "FS_SHORT_ACTN", 3)
    _set(c, "FS_LONG_TIMEOUT", 8.0)
    _joystick(c, 1.0)
    texts, _ = _quiet(c, 5.0)
    assert ap.mode == Mode.QHOVER and not [t for t in texts if t.startswith(("RC Short", "RC Long"))]     # short: disabled
    texts, _ = _quiet(c, 6.0)
    assert [t for t in texts if t.startswith(("RC Short", "RC Long"))] == ["RC Long Failsafe On: switched to RTL"]
    assert ap.mode == Mode.RTL


def test_px4_rc_loss_hold_in_px4_words_and_position_again_takes_the_sticks(make_rig):
    """PX4 persona, NAV_RCL_ACT 1 (Hold): the joystick that flew Position stops for COM_RC_LOSS_T:
    "Manual control lost", the vehicle holds (HEARTBEAT Hold); it is back: "Manual control regained",
    not flown until Position is chosen again."""
    import struct
    r = hover(make_rig, "px4")
    c, ap = r.client, r.autopilot

    def px4_set(name, value, is_int):
        raw = struct.unpack("<f", struct.pack("<i", int(value)))[0] if is_int else float(value)
        c.m.mav.param_set_send(1, 1, name.encode(), raw, M.MAV_PARAM_TYPE_INT32 if is_int else M.MAV_PARAM_TYPE_REAL32)
        assert c.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == name) is not None
    px4_set("NAV_RCL_ACT", 1, True)
    px4_set("COM_RC_LOSS_T", 1.0, False)
    assert ap.p.rc_fs_enable == 2 and ap.p.rc_fs_short_s == 1.0
    assert c.command_long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4.POSCTL)[0].result == \
        M.MAV_RESULT_ACCEPTED
    _joystick(c, 2.0)
    texts, hbs = _quiet(c, 8.0)
    assert "Manual control lost" in texts and hbs[-1].custom_mode == HOLD, texts
    held = ap._last.position_ned_m.copy()
    texts = _joystick(c, 4.0)
    assert "Manual control regained" in texts
    assert float(np.hypot(*(ap._last.position_ned_m[:2] - held[:2]))) < 1.0      # not flown in Hold
    # Altitude (ALTCTL) takes the sticks again: flown as Position
    ack, _ = c.command_long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4.ALTCTL)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert c.wait("HEARTBEAT", 3.0, lambda h: h.custom_mode == px4_custom_mode(PX4.ALTCTL)) is not None
    x0 = ap._last.position_ned_m.copy()
    _joystick(c, 6.0)
    assert ap.mode == Mode.QHOVER and float(np.hypot(*(ap._last.position_ned_m[:2] - x0[:2]))) > 5.0
    # PX4's Manual, Acro and Stabilized stay refused
    for main in (PX4.MANUAL, PX4.ACRO, PX4.STABILIZED):
        ack, _ = c.command_long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main)
        assert ack.result == M.MAV_RESULT_DENIED
