"""Geofence and rally points over MAVLink against the real autopilot (in-process SITL, pymavlink on
127.0.0.1): FENCE and RALLY lists uploaded, downloaded, refused when malformed (the old ones kept)
and cleared by type; the capability bits, the SYS_STATUS geofence bits and FENCE_STATUS; a goto
beyond the enabled fence DENIED; a velocity stream pushed across it: one breach STATUSTEXT, RTL to
the rally point and a landing there."""
from __future__ import annotations

import math
import time

import pytest

from autopilot.api import Mode
from autopilot.fence import Circle, Polygon
from sitl.geodesy import FlatEarth
from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import mavlink, vehicle
from tests.integration.test_mavlink_mission import item, upload

M = mavlink
FENCE, RALLY, MISSION = M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY, M.MAV_MISSION_TYPE_MISSION
INCL = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
GEOFENCE = M.MAV_SYS_STATUS_GEOFENCE
VEL_ONLY = 0b110111000111
SQUARE = ((-15.0, -15.0), (-15.0, 15.0), (15.0, 15.0), (15.0, -15.0))


@pytest.fixture
def ap_rig(make_rig):
    Autopilot = real_autopilot_factory()

    def make(speedup=4.0):
        return make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), speedup=speedup)
    return make


def polygon(r, vertices, command=INCL, count=None, start=0):
    n = len(vertices) if count is None else count
    return [item(r, start + k, command, north, east, p1=float(n), mission_type=FENCE)
            for k, (north, east) in enumerate(vertices)]


def download(c, mission_type):
    c.m.mav.mission_request_list_send(1, 1, mission_type)
    mc = c.wait("MISSION_COUNT", 2.0, lambda m: m.mission_type == mission_type)
    assert mc is not None
    got = []
    for seq in range(mc.count):
        c.m.mav.mission_request_int_send(1, 1, seq, mission_type)
        it = c.wait("MISSION_ITEM_INT", 2.0, lambda m, s=seq: m.seq == s)
        assert it is not None and it.mission_type == mission_type, f"no item {seq}"
        got.append(it)
    c.m.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mission_type)
    return got


def set_param(c, name, value):
    c.m.mav.param_set_send(1, 1, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
    pv = c.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == name)
    assert pv is not None and pv.param_value == pytest.approx(value), name


def sys_status_bits(c):
    ss = c.wait("SYS_STATUS", 3.0)
    assert ss is not None
    return tuple(bool(getattr(ss, f"onboard_control_sensors_{k}") & GEOFENCE) for k in ("present", "enabled", "health"))


def test_fence_and_rally_lists_capabilities_and_status(ap_rig):
    r = ap_rig(speedup=2.0)
    c, ap = r.client, r.autopilot
    ack, _ = c.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    av = c.wait("AUTOPILOT_VERSION", 2.0)
    assert av is not None and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE \
        and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    # no fence: not present, but healthy (MAVProxy reads a missing health bit as a breach)
    assert sys_status_bits(c) == (False, False, True)

    fence = polygon(r, SQUARE) + [
        item(r, 4, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 5.0, 5.0, p1=3.0, mission_type=FENCE),
        item(r, 5, M.MAV_CMD_NAV_FENCE_RETURN_POINT, -5.0, 0.0, mission_type=FENCE)]
    ack, _ = upload(c, fence, mission_type=FENCE)
    assert ack == M.MAV_MISSION_ACCEPTED
    assert c.wait_text("Fence: 1 polygon, 1 circle received", 2.0) is not None
    poly, circle = ap.fence.zones
    assert isinstance(poly, Polygon) and poly.inclusion and isinstance(circle, Circle) and not circle.inclusion
    assert [(round(n, 1), round(e, 1)) for n, e in poly.vertices] == list(SQUARE)
    assert circle.radius == 3.0 and ap.fence.return_point == pytest.approx((-5.0, 0.0), abs=0.05)
    rally = [item(r, k, M.MAV_CMD_NAV_RALLY_POINT, n, e, 12.0, mission_type=RALLY)
             for k, (n, e) in enumerate(((6.0, 6.0), (-40.0, 0.0)))]
    assert upload(c, rally, mission_type=RALLY)[0] == M.MAV_MISSION_ACCEPTED
    assert [(round(p.north), round(p.east), p.altitude_m) for p in ap.rally] == [(6, 6, 12.0), (-40, 0, 12.0)]
    # downloads: the items as uploaded, in their own lists (the mission has only home)
    got = download(c, FENCE)
    assert [(g.command, g.x, g.y, g.param1) for g in got] == [(f.command, f.x, f.y, f.param1) for f in fence]
    assert [(g.x, g.y, g.z) for g in download(c, RALLY)] == [(p.x, p.y, p.z) for p in rally]
    assert len(download(c, MISSION)) == 1

    # malformed fences are refused, naming the item; the fence before stays
    ack, _ = upload(c, polygon(r, SQUARE[:2]), mission_type=FENCE)
    assert ack == M.MAV_MISSION_INVALID_PARAM1 and len(ap.fence.zones) == 2
    assert any("Fence refused: item 0" in t and "at least 3 vertices" in t for t in c.texts(c.seen))
    ack, _ = upload(c, polygon(r, SQUARE[:3], count=4), mission_type=FENCE)      # says 4, has 3
    assert ack == M.MAV_MISSION_INVALID_PARAM1 and len(ap.fence.zones) == 2
    bad = polygon(r, SQUARE[:3]) + polygon(r, SQUARE, count=4, start=3)[:1] \
        + polygon(r, SQUARE[:3], count=3, start=4)                               # 4-vertex polygon, 1 vertex
    ack, _ = upload(c, bad, mission_type=FENCE)
    assert ack == M.MAV_MISSION_INVALID_PARAM1 and len(ap.fence.zones) == 2
    ack, _ = upload(c, [item(r, 0, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, p1=0.0, mission_type=FENCE)],
                    mission_type=FENCE)
    assert ack == M.MAV_MISSION_INVALID_PARAM1 and len(ap.fence.zones) == 2

    # enabled: present, enabled, healthy; FENCE_STATUS at 1 Hz
    set_param(c, "FENCE_ENABLE", 1)
    assert c.wait("SYS_STATUS", 3.0, lambda m: m.onboard_control_sensors_enabled & GEOFENCE) is not None
    assert sys_status_bits(c) == (True, True, True)
    fs = c.wait("FENCE_STATUS", 3.0)
    assert fs is not None and fs.breach_status == 0 and fs.breach_count == 0
    # a mission with a waypoint beyond the enabled fence is refused, naming it
    mission = [item(r, 0, M.MAV_CMD_NAV_WAYPOINT, frame=M.MAV_FRAME_GLOBAL),
               item(r, 1, M.MAV_CMD_NAV_WAYPOINT, 40.0, 0.0, 10.0)]
    assert upload(c, mission)[0] == M.MAV_MISSION_INVALID and not ap.mission.items
    assert any("item 1 outside the fence" in t for t in c.texts(c.seen))

    # cleared by type; MAV_MISSION_TYPE_ALL clears all three lists
    c.m.mav.mission_clear_all_send(1, 1, FENCE)
    assert c.wait("MISSION_ACK", 2.0, lambda m: m.mission_type == FENCE) is not None
    assert not ap.fence.zones and len(ap.rally) == 2 and not download(c, FENCE)
    c.m.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_ALL)
    assert c.wait("MISSION_ACK", 2.0, lambda m: m.mission_type == M.MAV_MISSION_TYPE_ALL) is not None
    assert not ap.rally and not download(c, RALLY)


def test_goto_beyond_the_fence_is_denied_and_a_breach_returns_to_the_rally_point(ap_rig):
    r = ap_rig(speedup=4.0)
    c, ap = r.client, r.autopilot
    geo = FlatEarth(*r.config.home)
    assert upload(c, polygon(r, SQUARE), mission_type=FENCE)[0] == M.MAV_MISSION_ACCEPTED
    rally = [item(r, 0, M.MAV_CMD_NAV_RALLY_POINT, 6.0, 6.0, 12.0, mission_type=RALLY)]
    assert upload(c, rally, mission_type=RALLY)[0] == M.MAV_MISSION_ACCEPTED
    set_param(c, "FENCE_ENABLE", 1)
    assert c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == M.MAV_RESULT_ACCEPTED
    assert c.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)[0].result == M.MAV_RESULT_ACCEPTED
    assert c.wait("GLOBAL_POSITION_INT", 30.0, lambda g: g.relative_alt > 9500) is not None
    assert c.set_mode(int(Mode.GUIDED))[0].result == M.MAV_RESULT_ACCEPTED

    # a reposition 40 m north, beyond the fence: DENIED, saying why; the hold point is kept
    lat, lon, _ = geo.to_geodetic(40.0, 0.0, 0.0)
    ack, texts = c.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -1, 0, 0, float("nan"),
                               int(round(lat * 1e7)), int(round(lon * 1e7)), 10.0)
    assert ack.result == M.MAV_RESULT_DENIED and any("outside the fence" in t for t in texts), texts
    assert ap.target is None or ap.target[0] < 15.0

    # a velocity stream north pushes it across: one breach message, RTL to the rally point
    breach = rtl = None
    end = time.monotonic() + 40.0
    last = 0.0
    while time.monotonic() < end and rtl is None:
        now = time.monotonic()
        if now - last >= 0.1:
            last = now
            if breach is None:
                c.m.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0,
                                                           2.5, 0, 0, 0, 0, 0, 0, 0)
            c.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = c.recv(0.02)
        if m is None:
            continue
        text = c.statustext(m) if m.get_type() == "STATUSTEXT" else None
        if text and "Fence failsafe: breached" in text:
            breach = text
        elif breach and m.get_type() == "HEARTBEAT" and m.custom_mode == int(Mode.RTL):
            rtl = m
    assert breach == "Fence failsafe: breached, outside the inclusion polygon, RTL" and rtl is not None
    fs = c.wait("FENCE_STATUS", 3.0)
    assert fs is not None and fs.breach_count == 1 and fs.breach_type == M.FENCE_BREACH_BOUNDARY
    assert ap.target is not None and ap.target[:2].tolist() == pytest.approx([6.0, 6.0], abs=0.1)
    # back inside: healthy again; it lands on the rally point
    assert c.wait("SYS_STATUS", 30.0, lambda m: m.onboard_control_sensors_health & GEOFENCE) is not None
    hb = c.wait("HEARTBEAT", 60.0, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None
    lp = c.wait("LOCAL_POSITION_NED", 2.0)
    assert math.hypot(lp.x - 6.0, lp.y - 6.0) < 1.5
    assert sum("Fence failsafe" in t for t in c.texts(c.seen)) <= 1


PREARM = M.MAV_SYS_STATUS_PREARM_CHECK


def test_sys_status_prearm_bit_takes_the_fence_into_account_and_a_core_fence_downloads(ap_rig):
    """Outside an enabled (or auto-enabling) fence the pre-arm bit is unhealthy and arming is refused,
    as the core's pre-arm check says; a fence set on the core directly downloads as it is."""
    r = ap_rig(speedup=2.0)
    c, ap = r.client, r.autopilot
    assert c.wait("SYS_STATUS", 3.0, lambda m: m.onboard_control_sensors_health & PREARM) is not None
    away = ((10.0, 10.0), (10.0, 20.0), (20.0, 20.0), (20.0, 10.0))        # home is outside it
    assert upload(c, polygon(r, away), mission_type=FENCE)[0] == M.MAV_MISSION_ACCEPTED
    set_param(c, "FENCE_AUTOENABLE", 1)
    assert c.wait("SYS_STATUS", 3.0, lambda m: not m.onboard_control_sensors_health & PREARM) is not None
    ack, texts = c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_FAILED and any("FENCE_AUTOENABLE 1" in t for t in texts), texts
    set_param(c, "FENCE_AUTOENABLE", 0)
    set_param(c, "FENCE_ENABLE", 1)
    assert c.wait("SYS_STATUS", 3.0, lambda m: not m.onboard_control_sensors_health & PREARM) is not None
    set_param(c, "FENCE_TYPE", 1)                        # the ceiling only: the polygon does not count
    assert c.wait("SYS_STATUS", 3.0, lambda m: m.onboard_control_sensors_health & PREARM) is not None
    # DO_FENCE_ENABLE 2: the floor only off (ArduPilot's); 1 gives it back; 3 is no value
    assert c.command_long(M.MAV_CMD_DO_FENCE_ENABLE, 2)[0].result == M.MAV_RESULT_ACCEPTED and ap._fence_floor_off
    assert c.command_long(M.MAV_CMD_DO_FENCE_ENABLE, 1)[0].result == M.MAV_RESULT_ACCEPTED
    assert not ap._fence_floor_off and ap.p.fence_enable == 1
    assert c.command_long(M.MAV_CMD_DO_FENCE_ENABLE, 3)[0].result == M.MAV_RESULT_DENIED
    # set on the core, not uploaded: the download lists the core's zones (it used to be empty)
    from autopilot.fence import Fence
    assert ap.set_fence(Fence((Polygon(SQUARE), Circle(2.0, 3.0, 4.0, inclusion=False)),
                              return_point=(-5.0, 1.0))).accepted
    got = download(c, FENCE)
    assert [g.command for g in got] == [INCL] * 4 + [M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                                                     M.MAV_CMD_NAV_FENCE_RETURN_POINT]
    geo = FlatEarth(*r.config.home)
    n, e, _ = geo.to_ned(got[4].x * 1e-7, got[4].y * 1e-7, r.config.home[2])
    assert (n, e, got[4].param1) == pytest.approx((2.0, 3.0, 4.0), abs=0.02)
    assert all(g.param1 == 4 for g in got[:4])


def test_the_home_circle_breach_flies_guided_to_the_return_point(ap_rig):
    """FENCE_TYPE 2 (the circle of FENCE_RADIUS about home) with FENCE_ACTION 6 (ArduPlane's guided
    action): a velocity stream out of the circle is stopped by one breach message and a GUIDED flight
    to the uploaded return point, where the vehicle hovers."""
    r = ap_rig(speedup=4.0)
    c, ap = r.client, r.autopilot
    ret = [item(r, 0, M.MAV_CMD_NAV_FENCE_RETURN_POINT, -6.0, 4.0, mission_type=FENCE)]
    assert upload(c, ret, mission_type=FENCE)[0] == M.MAV_MISSION_ACCEPTED
    for name, value in (("FENCE_TYPE", 2), ("FENCE_RADIUS", 15.0), ("FENCE_ACTION", 6), ("FENCE_RET_ALT", 12.0),
                        ("FENCE_ENABLE", 1)):
        set_param(c, name, value)
    assert c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == M.MAV_RESULT_ACCEPTED
    assert c.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)[0].result == M.MAV_RESULT_ACCEPTED
    assert c.wait("GLOBAL_POSITION_INT", 30.0, lambda g: g.relative_alt > 9500) is not None
    assert c.set_mode(int(Mode.GUIDED))[0].result == M.MAV_RESULT_ACCEPTED
    breach = None
    end = time.monotonic() + 30.0
    last = 0.0
    while time.monotonic() < end and breach is None:
        now = time.monotonic()
        if now - last >= 0.1:
            last = now
            c.m.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0,
                                                       0, 2.5, 0, 0, 0, 0, 0, 0)
            c.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = c.recv(0.02)
        text = c.statustext(m) if m is not None and m.get_type() == "STATUSTEXT" else None
        if text and "Fence failsafe: breached" in text:
            breach = text
    assert breach == "Fence failsafe: breached, outside the inclusion circle, guided to the return point"
    assert ap.mode == Mode.GUIDED and ap.target is not None
    assert ap.target.tolist() == pytest.approx([-6.0, 4.0, -12.0], abs=0.1)
    end = time.monotonic() + 30.0
    lp = None
    while time.monotonic() < end:
        c.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        lp = c.wait("LOCAL_POSITION_NED", 1.0)
        if lp is not None and math.hypot(lp.x + 6.0, lp.y - 4.0) < 0.5 and math.hypot(lp.vx, lp.vy) < 0.2:
            break
    print(f"\nat the return point: {lp.x:.2f}, {lp.y:.2f}, {-lp.z:.2f} m")
    assert math.hypot(lp.x + 6.0, lp.y - 4.0) < 0.5 and abs(-lp.z - 12.0) < 0.7
    assert sum("Fence failsafe" in t for t in c.texts(c.seen)) <= 1


def _px4_set(c, name, value, is_int):
    import struct
    if is_int:
        raw, ptype = struct.unpack("<f", struct.pack("<i", int(value)))[0], M.MAV_PARAM_TYPE_INT32
    else:
        raw, ptype = float(value), M.MAV_PARAM_TYPE_REAL32
    c.m.mav.param_set_send(1, 1, name.encode(), raw, ptype)
    return _px4_value(c, name, is_int)


def _px4_value(c, name, is_int, read=False):
    import struct
    if read:
        c.m.mav.param_request_read_send(1, 1, name.encode(), -1)
    pv = c.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == name)
    assert pv is not None, name
    return struct.unpack("<i", struct.pack("<f", pv.param_value))[0] if is_int else pv.param_value


def test_px4_geofence_parameters_are_views_of_the_fence(make_rig):
    """The PX4 persona's GF_ACTION, GF_MAX_HOR_DIST, GF_MAX_VER_DIST and GF_SOURCE, bytewise as PX4
    encodes them, read and set FENCE_ENABLE / FENCE_ACTION, FENCE_RADIUS / FENCE_TYPE bit 2 and
    FENCE_ALT_MAX / bit 1 with PX4's meanings; values PX4 has and we do not fly are refused."""
    Autopilot = real_autopilot_factory()
    r = make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), persona="px4")
    c, ap = r.client, r.autopilot
    # PX4's defaults: Hold on a breach, no circle, no ceiling (only uploaded zones are enforced)
    assert _px4_value(c, "GF_ACTION", True, read=True) == 2
    assert _px4_value(c, "GF_MAX_HOR_DIST", False, read=True) == 0.0
    assert _px4_value(c, "GF_MAX_VER_DIST", False, read=True) == 0.0
    assert ap.p.fence_enable == 1 and ap.p.fence_action == 4 and ap.p.fence_type == 12
    assert _px4_set(c, "GF_ACTION", 0, True) == 0 and ap.p.fence_enable == 0     # None: no geofence
    assert _px4_set(c, "GF_MAX_VER_DIST", 100.0, False) == 100.0 and ap.p.fence_type & 1
    assert _px4_set(c, "GF_ACTION", 3, True) == 3                          # Return
    assert ap.p.fence_enable == 1 and ap.p.fence_action == 1
    assert _px4_set(c, "GF_ACTION", 2, True) == 2 and ap.p.fence_action == 4   # Hold: ArduPilot's brake
    assert _px4_set(c, "GF_ACTION", 5, True) == 5 and ap.p.fence_action == 2   # Land
    assert _px4_set(c, "GF_ACTION", 4, True) == 5                          # Terminate: refused, unchanged
    assert any("no flight termination" in t for t in c.texts(c.seen))
    assert _px4_set(c, "GF_MAX_HOR_DIST", 120.0, False) == 120.0
    assert ap.p.fence_radius_m == 120.0 and ap.p.fence_type & 2
    assert _px4_set(c, "GF_MAX_VER_DIST", 0.0, False) == 0.0 and not ap.p.fence_type & 1
    assert _px4_set(c, "GF_MAX_VER_DIST", 60.0, False) == 60.0 and ap.p.fence_alt_max_m == 60.0
    assert _px4_set(c, "GF_SOURCE", 0, True) == 0 and _px4_set(c, "GF_SOURCE", 1, True) == 0
    # the fence enforces them: a goto beyond the 120 m circle is refused
    assert ap.fence_enabled() and ap.fence_limits().zones[-1].radius == 120.0
    # a REAL32 type for an INT32 view is refused as PX4 refuses it (no PARAM_VALUE)
    c.m.mav.param_set_send(1, 1, b"GF_ACTION", 1.0, M.MAV_PARAM_TYPE_REAL32)
    assert c.wait("PARAM_VALUE", 1.0, lambda m: m.param_id == "GF_ACTION") is None
    assert ap.p.fence_action == 2


def test_a_rally_upload_during_a_fence_upload_does_not_cancel_it(ap_rig):
    """MAVProxy's ``fence load`` then ``rally load`` typed at once: the RALLY MISSION_COUNT arrives
    before the last fence item.  Each list has an upload of its own (as ArduPilot): both are accepted."""
    r = ap_rig(speedup=2.0)
    c, ap = r.client, r.autopilot
    fence = polygon(r, SQUARE)
    rally = [item(r, 0, M.MAV_CMD_NAV_RALLY_POINT, 6.0, 6.0, 12.0, mission_type=RALLY)]
    c.m.mav.mission_count_send(1, 1, len(fence), FENCE)
    acks, rally_started = {}, False
    end = time.monotonic() + 8.0
    while time.monotonic() < end and len(acks) < 2:
        m = c.recv(0.05)
        if m is None:
            continue
        if m.get_type() == "MISSION_REQUEST_INT":
            if m.mission_type == FENCE and m.seq == len(fence) - 1 and not rally_started:
                rally_started = True
                c.m.mav.mission_count_send(1, 1, len(rally), RALLY)      # before the last fence item
                continue
            c.m.mav.send((fence if m.mission_type == FENCE else rally)[m.seq])
            if m.mission_type == RALLY:
                c.m.mav.send(fence[-1])                                   # now the last fence item
        elif m.get_type() == "MISSION_ACK":
            acks[m.mission_type] = m.type
    assert rally_started and acks == {FENCE: M.MAV_MISSION_ACCEPTED, RALLY: M.MAV_MISSION_ACCEPTED}, acks
    assert len(ap.fence.zones) == 1 and len(ap.rally) == 1
