"""Telemetry over UDP: HEARTBEAT and mode names via mavutil, message contents, intervals and requests."""
from __future__ import annotations

import math
import time

import pytest

from autopilot.api import Mode
from autopilot.mavlink.face import STREAMS
from tests.integration.mav_helpers import mavlink, mavutil

ACCEPTED, DENIED, FAILED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_FAILED
ALL_TELEMETRY = ("HEARTBEAT", "ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
                 "GPS_RAW_INT", "VFR_HUD", "SYS_STATUS", "BATTERY_STATUS", "HOME_POSITION", "EXTENDED_SYS_STATE",
                 "SERVO_OUTPUT_RAW", "STATUSTEXT", "AUTOPILOT_VERSION", "SYSTEM_TIME", "POSITION_TARGET_LOCAL_NED",
                 "POSITION_TARGET_GLOBAL_INT", "MISSION_CURRENT", "RAW_IMU", "SCALED_IMU", "SCALED_PRESSURE", "VIBRATION")


@pytest.mark.parametrize("name, mav_type", [("hybrid_quadrotor", 20), ("hybrid_plane", mavlink.MAV_TYPE_FIXED_WING)])
def test_heartbeat_type_and_mavutil_mode_names(make_rig, name, mav_type):
    r = make_rig(vehicle_name=name)
    c = r.client
    hb = r.hb
    assert hb.type == mav_type and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == Mode.QHOVER and hb.system_status == mavlink.MAV_STATE_STANDBY
    assert c.m.flightmode == "QHOVER" and mavutil.mode_string_v10(hb) == "QHOVER"
    mapping = c.m.mode_mapping()
    for mode in Mode:                         # every mode has its ArduPlane name in pymavlink
        assert mapping[mode.name] == int(mode)
    for mode in (Mode.GUIDED, Mode.LOITER, Mode.QHOVER):
        c.m.set_mode(mode.name)               # by name, through pymavlink's map
        got = c.wait("HEARTBEAT", 3.0, lambda m: m.custom_mode == mode)
        assert got is not None and c.m.flightmode == mode.name
    c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    hb = c.wait("HEARTBEAT", 3.0, lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None and c.m.motors_armed()


def test_every_telemetry_message_arrives_with_sane_fields(make_rig):
    r = make_rig(speedup=4.0)
    c = r.client
    home = r.config.home
    c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)           # STATUSTEXT "armed"
    c.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)  # a target for POSITION_TARGET_*
    c.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    got = {}
    end = time.monotonic() + 3.0
    while time.monotonic() < end and not set(ALL_TELEMETRY) <= set(got):
        m = c.recv(0.1)
        if m is not None:
            got.setdefault(m.get_type(), m)
    missing = set(ALL_TELEMETRY) - set(got)
    assert not missing, missing
    t_sim_ms = r.loop.t_us / 1000.0
    gp = got["GLOBAL_POSITION_INT"]
    assert abs(gp.lat * 1e-7 - home[0]) < 1e-6 and abs(gp.lon * 1e-7 - home[1]) < 1e-6
    assert gp.relative_alt == pytest.approx(-r.vehicle.resting_state()[2] * 1000, abs=5)
    assert gp.alt == pytest.approx(home[2] * 1000 + gp.relative_alt, abs=1)
    assert 0 <= gp.time_boot_ms <= t_sim_ms
    hp = got["HOME_POSITION"]
    assert (hp.latitude, hp.longitude, hp.altitude) == (round(home[0] * 1e7), round(home[1] * 1e7), home[2] * 1000)
    att = got["ATTITUDE"]
    # the tail-sitter stands on its tail: level in the hover view of ATTITUDE, nose-up in the true quaternion
    assert abs(math.degrees(att.pitch)) < 0.5 and abs(math.degrees(att.roll)) < 0.5
    q = got["ATTITUDE_QUATERNION"]
    assert math.sqrt(q.q1 ** 2 + q.q2 ** 2 + q.q3 ** 2 + q.q4 ** 2) == pytest.approx(1.0, abs=1e-6)
    assert math.degrees(2 * math.asin(q.q3)) == pytest.approx(90.0, abs=0.5)
    lp = got["LOCAL_POSITION_NED"]
    assert abs(lp.x) < 0.01 and abs(lp.y) < 0.01 and lp.z == pytest.approx(r.vehicle.resting_state()[2], abs=0.01)
    gps = got["GPS_RAW_INT"]
    assert gps.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible > 5 and gps.lat == gp.lat
    ss = got["SYS_STATUS"]
    assert ss.voltage_battery == pytest.approx(16800, abs=50) and ss.battery_remaining == 100
    assert ss.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    bs = got["BATTERY_STATUS"]
    assert list(bs.voltages[:4]) == [pytest.approx(4200, abs=15)] * 4 and set(bs.voltages[4:]) == {65535}
    es = got["EXTENDED_SYS_STATE"]
    assert es.vtol_state in (mavlink.MAV_VTOL_STATE_MC,) and es.landed_state in (1, 2, 3)
    so = got["SERVO_OUTPUT_RAW"]
    assert [so.servo1_raw, so.servo2_raw, so.servo3_raw, so.servo4_raw] == [1000] * 4 and so.servo5_raw == 0
    av = got["AUTOPILOT_VERSION"]
    for cap in ("MAVLINK2", "COMMAND_INT", "MISSION_INT", "SET_POSITION_TARGET_LOCAL_NED",
                "SET_POSITION_TARGET_GLOBAL_INT"):
        assert av.capabilities & getattr(mavlink, "MAV_PROTOCOL_CAPABILITY_" + cap), cap
    st = got["SYSTEM_TIME"]
    assert st.time_unix_usec == r.loop.unix_time_us(st.time_boot_ms * 1000)
    pt = got["POSITION_TARGET_LOCAL_NED"]
    assert (pt.x, pt.y, pt.z) == (0.0, 0.0, -10.0) and pt.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    pg = got["POSITION_TARGET_GLOBAL_INT"]
    assert pg.alt == pytest.approx(home[2] + 10.0) and abs(pg.lat_int - round(home[0] * 1e7)) <= 1
    # ideal sensors (the default): the tail-sitter at rest reads +1 g on body x (up), ISA pressure, no vibration
    si = got["SCALED_IMU"]
    assert (si.xacc, si.yacc, si.zacc) == (1000, 0, 0) and (got["RAW_IMU"].xacc, got["RAW_IMU"].zacc) == (1000, 0)
    from sitl.physics.atmosphere import isa          # the plant's air at its home altitude (this rig's: 0 m)
    alt = r.vehicle.params.environment.home_altitude_m - r.vehicle.resting_state()[2]
    assert got["SCALED_PRESSURE"].press_abs == pytest.approx(isa(alt, 0.0)[2] / 100.0, abs=1e-3)
    assert got["VIBRATION"].vibration_x == 0.0 and got["VIBRATION"].clipping_0 == 0
    vh = got["VFR_HUD"]
    assert vh.alt == pytest.approx(gp.alt / 1000.0, abs=0.01) and vh.throttle == 0


def test_quadplane_servo_outputs(make_rig):
    r = make_rig(vehicle_name="hybrid_plane")
    so = r.client.wait("SERVO_OUTPUT_RAW", 5.0)
    raw = [getattr(so, f"servo{i}_raw") for i in range(1, 17)]
    nr, ns = r.vehicle.n_rotors, r.vehicle.n_servos
    assert raw[:nr] == [1000] * nr and raw[nr:nr + ns] == [1500] * ns and set(raw[nr + ns:]) <= {0}
    att = r.client.wait("ATTITUDE", 3.0)
    assert abs(math.degrees(att.pitch)) < 10.0


def _sim_times(c, mtype, seconds_sim, speedup):
    """time_boot_ms of the messages of one type over a window of sim time."""
    first = c.wait(mtype, 3.0)
    assert first is not None, mtype
    t0 = first.time_boot_ms
    out = [t0]
    end = time.monotonic() + seconds_sim / speedup + 2.0
    while time.monotonic() < end:
        m = c.recv(0.05)
        if m is not None and m.get_type() == mtype:
            if m.time_boot_ms - t0 >= seconds_sim * 1000:
                break
            out.append(m.time_boot_ms)
    return out


def _set_interval(c, name, us):
    return c.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(mavlink, "MAVLINK_MSG_ID_" + name), us)


def test_set_message_interval(make_rig):
    r = make_rig(speedup=4.0)
    c = r.client
    ack, _ = _set_interval(c, "ATTITUDE", 20_000)               # 50 Hz
    assert ack.result == ACCEPTED
    c.drain()
    ts = _sim_times(c, "ATTITUDE", 2.0, 4.0)
    assert len(ts) == 100 and {b - a for a, b in zip(ts, ts[1:])} == {20}
    ack, _ = _set_interval(c, "GLOBAL_POSITION_INT", 250_000)   # 4 Hz
    assert ack.result == ACCEPTED
    c.drain()
    ts = _sim_times(c, "GLOBAL_POSITION_INT", 2.0, 4.0)
    assert len(ts) == 8 and {b - a for a, b in zip(ts, ts[1:])} == {250}
    # intervals are whole controller ticks: 14 ms rounds to 10 ms, GET_MESSAGE_INTERVAL says so
    assert _set_interval(c, "VFR_HUD", 14_000)[0].result == ACCEPTED
    ack, _ = c.command_long(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_VFR_HUD)
    assert ack.result == ACCEPTED
    mi = c.wait("MESSAGE_INTERVAL", 2.0, lambda m: m.message_id == mavlink.MAVLINK_MSG_ID_VFR_HUD)
    assert mi is not None and mi.interval_us == 10_000
    # a MAVLink message that is no stream here: 0, "not available", and FAILED (as ArduPilot answers);
    # an id no message has: DENIED
    ack, _ = c.command_long(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW)
    assert ack.result == FAILED
    mi = c.wait("MESSAGE_INTERVAL", 2.0, lambda m: m.message_id == mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW)
    assert mi is not None and mi.interval_us == 0
    assert c.command_long(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 1e9)[0].result == DENIED
    # -1 switches off, 0 restores the default
    assert _set_interval(c, "ATTITUDE", -1)[0].result == ACCEPTED
    c.drain()
    assert c.wait("ATTITUDE", 0.6) is None
    assert _set_interval(c, "ATTITUDE", 0)[0].result == ACCEPTED
    c.drain()
    ts = _sim_times(c, "ATTITUDE", 1.0, 4.0)
    assert len(ts) == STREAMS["ATTITUDE"][0]
    # refusals
    assert _set_interval(c, "HEARTBEAT", -1)[0].result == DENIED
    # a message that exists but is no stream: FAILED with ArduPilot's words, not DENIED (the value is valid)
    ack, texts = c.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW, 1e5)
    assert ack.result == FAILED
    assert any(f"No ap_message for mavlink id ({mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW})" in t for t in texts), texts
    assert c.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 300, 1e6)[0].result == FAILED   # PROTOCOL_VERSION: one-shot
    assert c.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 1e9, 1e5)[0].result == DENIED
    assert c.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float("nan"), 1e5)[0].result == DENIED
    assert _set_interval(c, "ATTITUDE", float("nan"))[0].result == DENIED
    assert _set_interval(c, "ATTITUDE", -7)[0].result == DENIED
    # the same through COMMAND_INT
    ack, _ = c.command_int(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mavlink.MAVLINK_MSG_ID_ATTITUDE, 100_000)
    assert ack.result == ACCEPTED


def test_message_interval_of_a_message_that_is_no_stream_px4(make_rig):
    """The PX4 persona: SET FAILED (PX4's stream lookup fails), GET answers 0 and ACCEPTED, no ArduPilot text."""
    r = make_rig(persona="px4")
    c = r.client
    ack, texts = c.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW, 1e5)
    assert ack.result == FAILED and not any("ap_message" in t for t in texts)
    ack, _ = c.command_long(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW)
    assert ack.result == ACCEPTED
    mi = c.wait("MESSAGE_INTERVAL", 2.0, lambda m: m.message_id == mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW)
    assert mi is not None and mi.interval_us == 0
    assert c.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 1e9, 1e5)[0].result == DENIED


def test_request_data_stream(make_rig):
    r = make_rig(speedup=4.0)
    c = r.client
    c.m.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_ALL, 0, 0)     # stop everything
    time.sleep(0.2)
    c.drain()
    types = {m.get_type() for m in c.collect(0.8)}
    assert types <= {"HEARTBEAT", "UNKNOWN_436", "HOME_POSITION", "AUTOPILOT_VERSION"}    # 436: CURRENT_MODE
    c.m.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 4, 1)
    c.drain()
    ts = _sim_times(c, "GLOBAL_POSITION_INT", 2.0, 4.0)
    assert len(ts) == 8
    assert {m.get_type() for m in c.collect(0.5)} <= {"HEARTBEAT", "UNKNOWN_436", "GLOBAL_POSITION_INT",
                                                      "LOCAL_POSITION_NED", "HOME_POSITION"}
    c.m.mav.request_data_stream_send(9, 1, mavlink.MAV_DATA_STREAM_ALL, 10, 1)   # another system: ignored
    assert c.wait("ATTITUDE", 0.5) is None


def test_request_message(rig):
    c = rig.client
    ack, _ = c.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == ACCEPTED and c.wait("HOME_POSITION", 1.0) is not None
    ack, _ = c.command_long(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert ack.result == ACCEPTED and c.wait("AUTOPILOT_VERSION", 1.0) is not None
    # a message we cannot send: UNSUPPORTED (the command protocol's answer), not DENIED
    unsupported = mavlink.MAV_RESULT_UNSUPPORTED
    assert c.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW)[0].result == unsupported
    assert c.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, float("inf"))[0].result == DENIED


def test_time_boot_ms_is_sim_time(make_rig):
    r = make_rig(speedup=5.0)
    c = r.client
    a = c.wait("ATTITUDE", 2.0)
    w0 = time.monotonic()
    time.sleep(1.0)
    c.drain()
    b = c.wait("ATTITUDE", 2.0)
    w1 = time.monotonic()
    assert (b.time_boot_ms - a.time_boot_ms) / 1000.0 == pytest.approx(5.0 * (w1 - w0), rel=0.15)


def test_minimal_mission_and_parameter_protocol(rig):
    c = rig.client
    c.m.mav.mission_request_list_send(1, 1)
    mc = c.wait("MISSION_COUNT", 2.0)
    # the ArduPilot persona: no mission is just the home item
    assert mc is not None and mc.count == 1 and mc.target_system == 255
    c.m.mav.mission_count_send(1, 1, 3, mavlink.MAV_MISSION_TYPE_FENCE)       # no geofences
    ma = c.wait("MISSION_ACK", 2.0)
    assert ma is not None and ma.type == mavlink.MAV_MISSION_UNSUPPORTED
    c.m.mav.param_request_list_send(1, 1)
    pv = c.wait("PARAM_VALUE", 2.0)
    assert pv is not None and pv.param_id == "SYSID_THISMAV" and pv.param_value == 1.0 and pv.param_count == 1


def test_altitude_odometry_nav_and_wind_come_when_asked_for(make_rig):
    """Off by default, at the asked rate over UDP once requested (as MAVSDK's set_rate_* does)."""
    r = make_rig(speedup=4.0)
    c = r.client
    c.drain()
    names = ("ALTITUDE", "ODOMETRY", "NAV_CONTROLLER_OUTPUT", "WIND")
    assert not [m for m in c.collect(1.0) if m.get_type() in names]
    for name in names:
        assert _set_interval(c, name, 100_000)[0].result == ACCEPTED        # 10 Hz
    c.drain()
    got = c.collect(1.0)
    counts = {n: sum(m.get_type() == n for m in got) for n in names + ("ATTITUDE",)}
    for name in names:                       # at ATTITUDE's default rate, 10 Hz
        assert abs(counts[name] - counts["ATTITUDE"]) <= 1 and counts[name] >= 10, counts
    odo = c.wait("ODOMETRY", 2.0)
    lp = c.wait("LOCAL_POSITION_NED", 2.0)
    assert abs(odo.z - lp.z) < 0.5 and odo.frame_id == mavlink.MAV_FRAME_LOCAL_NED
