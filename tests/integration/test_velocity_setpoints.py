"""Velocity and yaw setpoints flown by the real autopilot in GUIDED (in-process SITL at 4x, pymavlink on
127.0.0.1): a velocity-only stream moves the hovering tail-sitter north at 2 m/s and, once it stops,
the vehicle stops and holds (FS_SP_ACTION 3 after FS_SP_TIMEOUT); a yaw setpoint turns its heading; a
moving position with its velocity fed forward is followed.  Speeds and displacements are measured in
sim time (LOCAL_POSITION_NED), so a loaded machine only makes the test slower."""
from __future__ import annotations

import math

import pytest

from autopilot.api import Mode
from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import mavlink, stream_for, vehicle

M = mavlink
VEL_ONLY = 0b110111000111
POS_YAW = 0b100111111000             # position and yaw
POS_VEL = 0b110111000000


@pytest.fixture
def flying(make_rig):
    """A rig whose real tail-sitter autopilot is armed, holding at 10 m, in GUIDED."""
    Autopilot = real_autopilot_factory()
    r = make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), speedup=4.0)
    c = r.client
    assert c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == M.MAV_RESULT_ACCEPTED
    assert c.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)[0].result == M.MAV_RESULT_ACCEPTED
    assert c.wait("GLOBAL_POSITION_INT", 30.0, lambda g: g.relative_alt > 9500) is not None
    assert c.set_mode(int(Mode.GUIDED))[0].result == M.MAV_RESULT_ACCEPTED
    return r


def window(seen, first_s, last_s):
    """The samples between ``first_s`` and ``last_s`` of sim time after the first one."""
    t0 = seen[0].time_boot_ms
    return [m for m in seen if first_s * 1000 <= m.time_boot_ms - t0 <= last_s * 1000]


def test_velocity_stream_moves_north_then_stops_and_holds(flying):
    r = flying
    c, ap = r.client, r.autopilot
    seen = stream_for(c, 10.0, lambda _: c.m.mav.set_position_target_local_ned_send(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0))
    steady = window(seen, 5.0, 10.0)
    dt = (steady[-1].time_boot_ms - steady[0].time_boot_ms) / 1000.0
    moved = steady[-1].x - steady[0].x
    speeds = [m.vx for m in steady]
    print(f"\nGUIDED velocity 2 m/s north: {moved:.2f} m in {dt:.2f} s ({moved / dt:.3f} m/s), vx "
          f"{min(speeds):.2f}..{max(speeds):.2f}, east drift {max(abs(m.y) for m in steady):.2f} m")
    assert ap.mode == Mode.GUIDED and ap.phase == "hold"
    assert moved / dt == pytest.approx(2.0, abs=0.15) and min(speeds) > 1.7 and max(speeds) < 2.3
    assert max(abs(m.y) for m in steady) < 1.0 and max(abs(m.z + 10.0) for m in steady) < 0.7
    # the stream stops (heartbeats go on): FS_SP_ACTION 3 holds where it is, and the vehicle stops
    # (at 4x the failsafe waits for 1 s of wall time too: the velocity is flown its 3 s, VELOCITY_TIMEOUT_S)
    after = stream_for(c, 10.0, lambda _: None)
    last = window(after, 7.0, 10.0)
    print(f"after the stream: {after[-1].x - after[0].x:.2f} m more, then vx "
          f"{max(abs(m.vx) for m in last):.3f} m/s, x within {max(m.x for m in last) - min(m.x for m in last):.3f} m")
    assert ap.mode == Mode.QHOVER
    assert any("Setpoint failsafe: stream lost, hold" in t for t in c.texts(c.seen))
    # (x within 0.35 m: the hold's integral brings it back the 0.3 m it stopped past its point,
    # the tail-sitter's at GUID_HOLD_ITIME 5 s within this window)
    assert max(abs(m.vx) for m in last) < 0.15 and max(m.x for m in last) - min(m.x for m in last) < 0.35
    assert after[-1].x - after[0].x < 2.0 * 3.0 + 3.0      # 3 s at 2 m/s, the lag and the stop


def test_yaw_setpoint_turns_the_heading_in_hover(flying):
    r = flying
    c = r.client
    here = r.loop.last_truth.position_ned_m.copy()
    stream_for(c, 8.0, lambda _: c.m.mav.set_position_target_local_ned_send(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_YAW, here[0], here[1], here[2], 0, 0, 0, 0, 0, 0, math.pi / 2, 0))
    hud = c.wait("VFR_HUD", 3.0)
    pos = r.loop.last_truth.position_ned_m
    print(f"\nyaw setpoint 90 deg: heading {hud.heading} deg, {math.dist(pos, here):.2f} m from the hold point")
    assert abs(hud.heading - 90) <= 3 and math.dist(pos, here) < 0.5


def test_position_with_velocity_feed_forward_is_followed(flying):
    r = flying
    c = r.client
    p0 = r.loop.last_truth.position_ned_m.copy()
    t_first = []

    def send(m):
        # a target moving east at 1.5 m/s, its velocity fed forward (sim time from the telemetry)
        t = 0.0 if m is None else m.time_boot_ms / 1000.0
        t_first.append(t) if not t_first and m is not None else None
        k = t - t_first[0] if t_first else 0.0
        c.m.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_VEL, p0[0], p0[1] + 1.5 * k,
                                                   p0[2], 0, 1.5, 0, 0, 0, 0, 0, 0)
    seen = stream_for(c, 14.0, send)
    steady = window(seen, 9.0, 14.0)          # the lead that takes out the lag settles in a few s
    dt = (steady[-1].time_boot_ms - steady[0].time_boot_ms) / 1000.0
    lag = [p0[1] + 1.5 * (m.time_boot_ms / 1000.0 - t_first[0]) - m.y for m in steady]
    print(f"\npos+vel 1.5 m/s east: {(steady[-1].y - steady[0].y) / dt:.3f} m/s, behind the target "
          f"{min(lag):.2f}..{max(lag):.2f} m")
    assert (steady[-1].y - steady[0].y) / dt == pytest.approx(1.5, abs=0.15)
    assert max(abs(v) for v in lag) < 0.6 and max(abs(m.x - p0[0]) for m in steady) < 0.7


def test_clamped_velocity_is_said_once_a_second(flying):
    r = flying
    c = r.client
    c.drain()
    n0 = len(c.seen)
    # 10 Hz of 8 m/s east: hovering (below the wing-borne 10.4 m/s), clamped to Q_WP_SPEED (3 m/s)
    seen = stream_for(c, 6.0, lambda _: c.m.mav.set_position_target_local_ned_send(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0, 0, 8.0, 0, 0, 0, 0, 0, 0))
    said = [t for t in c.texts(c.seen[n0:]) if "velocity setpoint clamped" in t]
    late = window(seen, 4.0, 6.0)
    print(f"\n8 m/s east asked: {len(said)} STATUSTEXTs in 6 s ({said[0]!r}), flown at "
          f"{sum(m.vy for m in late) / len(late):.2f} m/s")
    assert 4 <= len(said) <= 7 and "horizontal 8.0 to 3 m/s (Q_WP_SPEED)" in said[0]
    assert sum(m.vy for m in late) / len(late) == pytest.approx(3.0, abs=0.2)
    assert r.autopilot.flight_regime() == "axial"
