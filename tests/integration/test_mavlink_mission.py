"""The MAVLink mission protocol against the real autopilot: upload, download, clear, set current,
refusals that keep the old mission, a lost request asked again, and an AUTO flight whose progress
is reported by MISSION_CURRENT and MISSION_ITEM_REACHED (in-process SITL, pymavlink on 127.0.0.1)."""
from __future__ import annotations

import math
import time

import pytest

from autopilot.api import Mode
from sitl.geodesy import FlatEarth
from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import mavlink, vehicle

M = mavlink
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


@pytest.fixture
def ap_rig(make_rig):
    Autopilot = real_autopilot_factory()

    def make(persona="ardupilot", speedup=2.0):
        return make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), speedup=speedup, persona=persona)
    return make


def item(rig, seq, command, north=0.0, east=0.0, alt=0.0, p1=0.0, p2=0.0, frame=REL, current=0, mission_type=0):
    """A MISSION_ITEM_INT at local (north, east) and ``alt`` m above home (of ``mission_type``'s list)."""
    lat, lon, _ = FlatEarth(*rig.config.home).to_geodetic(north, east, 0.0)
    if frame == M.MAV_FRAME_MISSION:
        lat = lon = 0.0
    return M.MAVLink_mission_item_int_message(1, 1, seq, frame, command, current, 1, p1, p2, 0.0, float("nan"),
                                              int(round(lat * 1e7)), int(round(lon * 1e7)), alt, mission_type)


def upload(c, items, mission_type=0, drop_first_request=False, timeout=5.0):
    """Answer the vehicle's requests with ``items``; return (MISSION_ACK type or None, requests seen)."""
    c.m.mav.mission_count_send(1, 1, len(items), mission_type)
    requests, dropped = [], not drop_first_request
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv(0.05)
        if m is None:
            continue
        t = m.get_type()
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            requests.append((m.seq, time.monotonic()))
            if not dropped:
                dropped = True
                continue
            c.m.mav.send(items[m.seq])
        elif t == "MISSION_ACK":
            return m.type, requests
    return None, requests


def download(c, timeout=5.0):
    c.m.mav.mission_request_list_send(1, 1)
    mc = c.wait("MISSION_COUNT", 2.0)
    assert mc is not None
    got = []
    for seq in range(mc.count):
        c.m.mav.mission_request_int_send(1, 1, seq)
        it = c.wait("MISSION_ITEM_INT", 2.0, lambda m, s=seq: m.seq == s)
        assert it is not None, f"no item {seq}"
        got.append(it)
    c.m.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED)
    return got


def test_upload_download_clear_and_refusals(ap_rig):
    r = ap_rig()
    c, ap = r.client, r.autopilot
    items = [item(r, 0, M.MAV_CMD_NAV_WAYPOINT, frame=M.MAV_FRAME_GLOBAL),          # home (ArduPilot)
             item(r, 1, M.MAV_CMD_NAV_VTOL_TAKEOFF, alt=12.0),
             item(r, 2, M.MAV_CMD_NAV_WAYPOINT, 40.0, -30.0, 15.0, p1=2.0, p2=3.0),
             item(r, 3, M.MAV_CMD_DO_CHANGE_SPEED, p1=1.0, p2=6.0, frame=M.MAV_FRAME_MISSION),
             item(r, 4, M.MAV_CMD_NAV_VTOL_LAND, frame=M.MAV_FRAME_MISSION)]
    ack, requests = upload(c, items, drop_first_request=True)
    assert ack == M.MAV_MISSION_ACCEPTED
    # the unanswered first request was asked again after about RETRY_S
    assert requests[0][0] == requests[1][0] == 0 and requests[1][1] - requests[0][1] > 0.3
    kinds = [(it.seq, it.kind) for it in ap.mission.items]
    assert kinds == [(1, "takeoff"), (2, "waypoint"), (3, "change_speed"), (4, "land")]
    wp = ap.mission.items[1]
    assert wp.hold_s == 2.0 and wp.radius_m == 3.0 and math.isclose(wp.north_m, 40.0, abs_tol=0.05) \
        and math.isclose(wp.east_m, -30.0, abs_tol=0.05) and wp.down_m == pytest.approx(-15.0)
    got = download(c)
    assert len(got) == 5 and [g.command for g in got[1:]] == [i.command for i in items[1:]]
    assert got[0].x == pytest.approx(r.config.home[0] * 1e7, abs=1) and got[2].x == items[2].x

    # an unsupported item: refused, named, and the mission is unchanged
    bad = items[:2] + [item(r, 2, M.MAV_CMD_NAV_LOITER_TURNS, 10.0, 0.0, 10.0, p1=3.0)]
    ack, _ = upload(c, bad)
    assert ack == M.MAV_MISSION_UNSUPPORTED and len(ap.mission.items) == 4
    assert any("item 2" in t and "LOITER_TURNS" in t for t in c.texts(c.seen))
    # a local frame for a waypoint: UNSUPPORTED_FRAME
    ack, _ = upload(c, items[:2] + [item(r, 2, M.MAV_CMD_NAV_WAYPOINT, frame=M.MAV_FRAME_LOCAL_NED)])
    assert ack == M.MAV_MISSION_UNSUPPORTED_FRAME and len(ap.mission.items) == 4
    # a waypoint is no fence item (fences: tests/integration/test_mavlink_fence.py)
    fence = [item(r, k, M.MAV_CMD_NAV_WAYPOINT, mission_type=M.MAV_MISSION_TYPE_FENCE) for k in range(2)]
    ack, _ = upload(c, fence, mission_type=M.MAV_MISSION_TYPE_FENCE)
    assert ack == M.MAV_MISSION_UNSUPPORTED and len(ap.mission.items) == 4 and not ap.fence.zones

    # set current (MISSION_SET_CURRENT and the command), then clear
    c.m.mav.mission_set_current_send(1, 1, 3)
    assert c.wait("MISSION_CURRENT", 2.0, lambda m: m.seq == 3) is not None
    ack, _ = c.command_long(M.MAV_CMD_DO_SET_MISSION_CURRENT, 2)
    assert ack.result == M.MAV_RESULT_ACCEPTED and ap.mission.current_seq == 2
    ack, _ = c.command_long(M.MAV_CMD_DO_SET_MISSION_CURRENT, 9)
    assert ack.result != M.MAV_RESULT_ACCEPTED
    c.m.mav.mission_clear_all_send(1, 1)
    a = c.wait("MISSION_ACK", 2.0)
    assert a is not None and a.type == M.MAV_MISSION_ACCEPTED and not ap.mission.items
    mc = c.wait("MISSION_CURRENT", 2.0)
    assert mc is not None and mc.mission_state == M.MISSION_STATE_NO_MISSION


def test_auto_flight_reports_progress_and_lands_on_the_land_item(ap_rig):
    r = ap_rig(speedup=8.0)
    c, ap = r.client, r.autopilot
    items = [item(r, 0, M.MAV_CMD_NAV_WAYPOINT, frame=M.MAV_FRAME_GLOBAL),
             item(r, 1, M.MAV_CMD_NAV_TAKEOFF, alt=10.0),
             item(r, 2, M.MAV_CMD_NAV_WAYPOINT, 12.0, 6.0, 12.0),
             item(r, 3, M.MAV_CMD_NAV_LOITER_TIME, 12.0, 6.0, 12.0, p1=2.0),
             item(r, 4, M.MAV_CMD_NAV_LAND, 4.0, 8.0, 0.0)]
    assert upload(c, items)[0] == M.MAV_MISSION_ACCEPTED
    assert c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == M.MAV_RESULT_ACCEPTED
    ack, _ = c.command_long(M.MAV_CMD_MISSION_START, 0, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    hb = c.wait("HEARTBEAT", 3.0, lambda m: m.custom_mode == Mode.AUTO)
    assert hb is not None and c.m.flightmode == "AUTO"
    reached, currents = [], []
    end = time.monotonic() + 60.0
    while time.monotonic() < end:
        m = c.recv(0.1)
        if m is None:
            continue
        if m.get_type() == "MISSION_ITEM_REACHED":
            reached.append(m.seq)
        elif m.get_type() == "MISSION_CURRENT":
            currents.append((m.seq, m.mission_state))
        elif m.get_type() == "HEARTBEAT" and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and 4 in reached:
            break
    print(f"\nreached {reached}; MISSION_CURRENT seqs {sorted(set(s for s, _ in currents))}")
    assert reached == [1, 2, 3, 4]
    assert {1, 2, 3, 4} <= {s for s, _ in currents} and (4, M.MISSION_STATE_ACTIVE) in currents
    assert not ap.armed and ap.mission.complete
    p = r.loop.x[0:3]
    assert math.hypot(p[0] - 4.0, p[1] - 8.0) < 1.0


def test_px4_persona_has_no_home_item(ap_rig):
    r = ap_rig(persona="px4")
    c, ap = r.client, r.autopilot
    assert r.hb.autopilot == M.MAV_AUTOPILOT_PX4
    items = [item(r, 0, M.MAV_CMD_NAV_WAYPOINT, 5.0, 5.0, 10.0, current=1),
             item(r, 1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=M.MAV_FRAME_MISSION)]
    assert upload(c, items)[0] == M.MAV_MISSION_ACCEPTED
    assert [(it.seq, it.kind) for it in ap.mission.items] == [(0, "waypoint"), (1, "rtl")]
    assert len(download(c)) == 2
