"""Safe targets and crash handling over MAVLink, against the real autopilot (in-process SITL,
pymavlink on 127.0.0.1).

* targets lower than TGT_MIN_ALT above home are refused whichever way they arrive: NAV_TAKEOFF,
  SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT in every frame, DO_REPOSITION by
  COMMAND_INT and COMMAND_LONG (DENIED with a STATUSTEXT), mission uploads
  (MAV_MISSION_INVALID_PARAM7, the mission before kept); setpoint refusals are rate-limited;
  a target just above the minimum is flown; the minimum is a parameter; landing still works;
* a crash disarms, is reported once, shows as MAV_STATE_EMERGENCY, refuses arming (forced too)
  and is cleared by MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, which puts the vehicle back at home.
"""
from __future__ import annotations

import time

import pytest

from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import mavlink, vehicle
from tests.integration.test_mavlink_mission import item, upload

M = mavlink
NAN = float("nan")
ACCEPTED, DENIED, FAILED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_FAILED
POS = 0b110111111000          # position only
REL_INT = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
FORCE = 21196


@pytest.fixture
def real_rig(make_rig):
    Autopilot = real_autopilot_factory()

    def make(name="hybrid_quadrotor", speedup=4.0, **kw):
        return make_rig(vehicle_name=name, autopilot=Autopilot(vehicle(name)), speedup=speedup, **kw)
    return make


def _wait(cond, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def _target(ap):
    return None if ap.target is None else [round(float(v), 3) for v in ap.target]


def _refused(c, send, needle, ap, timeout=3.0):
    """Send a setpoint (again every 0.1 s) until a STATUSTEXT with ``needle`` comes; the target unchanged."""
    before = _target(ap)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        send()
        text = c.wait_text(needle, 0.1)
        if text is not None:
            assert _target(ap) == before, (before, _target(ap))
            return text
    raise AssertionError(f"no STATUSTEXT with {needle!r}")


def test_targets_below_the_minimum_are_refused_in_every_mavlink_path(real_rig):
    r = real_rig()
    c, ap, geo = r.client, r.autopilot, r.face.geo
    home_alt = r.config.home[2]
    assert c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == ACCEPTED

    # NAV_TAKEOFF below the minimum, by COMMAND_LONG (above home) and COMMAND_INT (AMSL)
    ack, texts = c.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 3.0)
    assert ack.result == DENIED and any("take-off altitude 3.0 m above home is below the minimum 5 m" in t
                                        for t in texts), texts
    ack, texts = c.command_int(M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_GLOBAL_INT, z=home_alt + 4.0)
    assert ack.result == DENIED and any("4.0 m above home" in t for t in texts), texts
    assert c.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 10.0)[0].result == ACCEPTED
    assert c.set_mode(15)[0].result == ACCEPTED                                  # GUIDED

    # a local setpoint just above the minimum is flown; below the ground or the minimum refused
    c.m.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS, 10.0, 0.0, -5.2,
                                               0, 0, 0, 0, 0, 0, 0, 0)
    assert _wait(lambda: _target(ap) == [10.0, 0.0, -5.2])
    for z, alt in ((2.0, "-2.0"), (-4.9, "4.9")):
        _refused(c, lambda z=z: c.m.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS, 20.0, 5.0, z, 0, 0, 0, 0, 0, 0, 0, 0),
            f"local setpoint: target altitude {alt} m above home is below the minimum 5 m (TGT_MIN_ALT)", ap)
    _refused(c, lambda: c.m.mav.set_position_target_local_ned_send(
        0, 1, 1, M.MAV_FRAME_LOCAL_OFFSET_NED, POS, 0.0, 0.0, 30.0, 0, 0, 0, 0, 0, 0, 0, 0),
        "local setpoint: target altitude", ap)

    # a 50 Hz stream of bad setpoints (each a different altitude): about one STATUSTEXT a second
    c.drain()
    n0 = len(c.seen)
    t0 = r.loop.t_s
    for k in range(50):
        c.m.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS, 20.0, 5.0, -1.0 - 0.05 * k,
                                                   0, 0, 0, 0, 0, 0, 0, 0)
        time.sleep(0.02)
    c.collect(0.3)
    sim_s = r.loop.t_s - t0
    n = sum(1 for t in c.texts(c.seen[n0:]) if "local setpoint: target altitude" in t)
    print(f"\n50 bad setpoints over {sim_s:.1f} s of sim time: {n} STATUSTEXTs")
    assert 1 <= n <= sim_s + 1.5
    assert _target(ap) == [10.0, 0.0, -5.2]

    # SET_POSITION_TARGET_GLOBAL_INT in every frame, 3 m above home: refused
    lat, lon, _ = geo.to_geodetic(-20.0, 15.0, 0.0)
    lat_i, lon_i = int(round(lat * 1e7)), int(round(lon * 1e7))
    for frame, alt in ((M.MAV_FRAME_GLOBAL_INT, home_alt + 3.0), (M.MAV_FRAME_GLOBAL, home_alt + 3.0),
                       (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 3.0), (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, 3.0),
                       (M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, 3.0), (M.MAV_FRAME_GLOBAL_TERRAIN_ALT, 3.0),
                       (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -4.0)):
        want = "3.0" if alt != -4.0 else "-4.0"
        _refused(c, lambda frame=frame, alt=alt: c.m.mav.set_position_target_global_int_send(
            0, 1, 1, frame, POS, lat_i, lon_i, alt, 0, 0, 0, 0, 0, 0, 0, 0),
            f"global setpoint: target altitude {want} m above home is below the minimum", ap)
    c.m.mav.set_position_target_global_int_send(0, 1, 1, REL_INT, POS, lat_i, lon_i, 6.0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert _wait(lambda: _target(ap) is not None and _target(ap)[2] == -6.0)

    # DO_REPOSITION: COMMAND_INT in its frames, COMMAND_LONG (AMSL): DENIED with the reason
    lat, lon, _ = geo.to_geodetic(15.0, -10.0, 0.0)
    for frame, z, alt in ((REL_INT, 3.0, "3.0"), (M.MAV_FRAME_GLOBAL_INT, home_alt - 2.0, "-2.0"),
                          (M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, 4.5, "4.5")):
        ack, texts = c.command_int(M.MAV_CMD_DO_REPOSITION, frame, -1, 0, 0, NAN, int(round(lat * 1e7)),
                                   int(round(lon * 1e7)), z)
        assert ack.result == DENIED and any(f"Reposition: target altitude {alt} m above home is below the minimum"
                                            in t for t in texts), (frame, texts)
    ack, texts = c.command_long(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat, lon, home_alt + 4.0)
    assert ack.result == DENIED and any("4.0 m above home" in t for t in texts), texts
    assert _target(ap)[2] == -6.0
    ack, _ = c.command_long(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat, lon, home_alt + 8.0)
    assert ack.result == ACCEPTED and _wait(lambda: abs(_target(ap)[2] + 8.0) < 0.01)
    # ArduPilot's guided waypoint (MISSION_ITEM_INT current=2): MAV_MISSION_INVALID and the reason
    c.drain()
    c.m.mav.send(item(r, 0, M.MAV_CMD_NAV_WAYPOINT, 15.0, -10.0, 3.0, current=2))
    a = c.wait("MISSION_ACK", 3.0)
    assert a is not None and a.type == M.MAV_MISSION_INVALID
    assert any("Guided waypoint refused: target altitude 3.0 m above home" in t for t in c.texts(c.seen))
    assert abs(_target(ap)[2] + 8.0) < 0.01

    # the minimum is a parameter
    c.m.mav.param_set_send(1, 1, b"TGT_MIN_ALT", 9.0, M.MAV_PARAM_TYPE_REAL32)
    pv = c.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "TGT_MIN_ALT")
    assert pv is not None and pv.param_value == 9.0 and ap.p.target_min_alt_m == 9.0
    ack, texts = c.command_long(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat, lon, home_alt + 8.0)
    assert ack.result == DENIED and any("minimum 9 m" in t for t in texts), texts
    c.m.mav.param_set_send(1, 1, b"TGT_MIN_ALT", 5.0, M.MAV_PARAM_TYPE_REAL32)
    assert c.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "TGT_MIN_ALT" and m.param_value == 5.0)

    # landing is never refused: down to the ground and disarmed
    assert c.command_long(M.MAV_CMD_NAV_LAND)[0].result == ACCEPTED
    hb = c.wait("HEARTBEAT", 60.0, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None and not r.loop.crashed and r.loop.last_truth.position_ned_m[2] > -0.5


def test_mission_items_below_the_minimum_refuse_the_upload(real_rig):
    r = real_rig()
    c, ap = r.client, r.autopilot
    home_alt = r.config.home[2]
    good = [item(r, 0, M.MAV_CMD_NAV_WAYPOINT, frame=M.MAV_FRAME_GLOBAL),
            item(r, 1, M.MAV_CMD_NAV_VTOL_TAKEOFF, alt=12.0),
            item(r, 2, M.MAV_CMD_NAV_WAYPOINT, 40.0, -30.0, 5.5),
            item(r, 3, M.MAV_CMD_NAV_VTOL_LAND, 40.0, -30.0, 0.0)]       # landing: altitude 0, fine
    assert upload(c, good)[0] == M.MAV_MISSION_ACCEPTED
    kinds = [(it.seq, it.kind) for it in ap.mission.items]
    for bad, seq, alt in (
            ([item(r, 2, M.MAV_CMD_NAV_WAYPOINT, 40.0, -30.0, 3.0)], 2, "3.0"),
            ([item(r, 2, M.MAV_CMD_NAV_WAYPOINT, 40.0, -30.0, home_alt - 3.0, frame=M.MAV_FRAME_GLOBAL_INT)],
             2, "-3.0"),
            ([item(r, 2, M.MAV_CMD_NAV_LOITER_TIME, 40.0, -30.0, 1.0, p1=5.0)], 2, "1.0"),
            ([item(r, 2, M.MAV_CMD_NAV_LOITER_UNLIM, 40.0, -30.0, 4.0, frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)],
             2, "4.0")):
        c.drain()
        n0 = len(c.seen)
        ack, _ = upload(c, good[:2] + bad + good[3:])
        assert ack == M.MAV_MISSION_INVALID_PARAM7, (bad, ack)
        texts = c.texts(c.seen[n0:])
        assert any(f"Mission refused: item {seq} altitude {alt} m above home is below the minimum 5 m" in t
                   for t in texts), texts
        assert [(it.seq, it.kind) for it in ap.mission.items] == kinds               # the mission before stays
    ack, _ = upload(c, [good[0], item(r, 1, M.MAV_CMD_NAV_TAKEOFF, alt=2.0)])
    assert ack == M.MAV_MISSION_INVALID_PARAM7 and [(it.seq, it.kind) for it in ap.mission.items] == kinds


@pytest.mark.parametrize("name", ["hybrid_quadrotor", "hybrid_plane"])
def test_crash_disarms_shows_emergency_refuses_arming_until_reboot(make_rig, name):
    Autopilot = real_autopilot_factory()
    v = vehicle(name)
    ap = Autopilot(v)
    assert ap.arm(force=True).accepted            # armed on the ground phase: the motors stay at 0 V
    x0 = v.resting_state()
    x0[2] -= 20.0                                  # dropped from 20 m
    r = make_rig(vehicle_name=name, autopilot=ap, speedup=2.0, x0=x0)
    c = r.client
    assert r.hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and r.hb.system_status == M.MAV_STATE_ACTIVE
    hb = c.wait("HEARTBEAT", 10.0, lambda m: m.system_status == M.MAV_STATE_EMERGENCY)
    assert hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert r.loop.crashed and ap.crashed and not ap.armed
    c.collect(1.5)
    texts = c.texts(c.seen)
    crash = [t for t in texts if "rash" in t]
    print(f"\n{name}: {crash}")
    assert len(crash) == 1 and crash[0].startswith("Crash detected: ") and crash[0].endswith(", disarmed"), texts
    sev = [m.severity for m in c.seen if m.get_type() == "STATUSTEXT" and m.text.startswith("Crash detected")]
    assert sev == [M.MAV_SEVERITY_EMERGENCY]
    # still EMERGENCY a while later; arming refused, forced or not (FAILED: the state does not allow it)
    assert c.wait("HEARTBEAT", 3.0, lambda m: m.system_status == M.MAV_STATE_EMERGENCY) is not None
    for force in (0, FORCE):
        ack, texts = c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, force)
        assert ack.result == FAILED and any("crashed (" in t and "reboot" in t for t in texts), texts
    # reboot: param1 1 only (0, shutdown, bootloader: UNSUPPORTED); it clears the crash and puts the vehicle back at rest at home
    for what in (0, 2, 3):
        assert c.command_long(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, what)[0].result == M.MAV_RESULT_UNSUPPORTED
    ack, texts = c.command_long(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    assert ack.result == ACCEPTED, texts
    hb = c.wait("HEARTBEAT", 3.0, lambda m: m.system_status == M.MAV_STATE_STANDBY)
    assert hb is not None and not ap.crashed
    c.collect(1.0)
    tr = r.loop.last_truth
    rest = v.resting_state()
    assert not r.loop.crashed and not tr.crashed and tr.contacts > 0
    assert abs(tr.position_ned_m[0]) < 0.05 and abs(tr.position_ned_m[1]) < 0.05
    assert abs(tr.position_ned_m[2] - rest[2]) < 0.05
    assert any("vehicle reset" in e for _t, e in r.loop.events)
    ack, texts = c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == ACCEPTED, texts
    assert c.command_long(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)[0].result == FAILED       # never while armed
    assert c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)[0].result == ACCEPTED
    assert c.wait("HEARTBEAT", 3.0, lambda m: m.system_status == M.MAV_STATE_STANDBY) is not None
