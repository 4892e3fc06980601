"""SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT over UDP -> goto, set_velocity, set_heading (FakeAutopilot)."""
from __future__ import annotations

import math
import time

import pytest

from autopilot.api import Mode
from tests.integration.mav_helpers import mavlink

NAN = float("nan")
POS = 0b110111111000          # position only
VEL = 0b110111000111          # velocity only
POS_XY = POS | 0b100          # z ignored
POS_VEL = 0b110111000000      # position and velocity
YAW_IGNORED, RATE_IGNORED = 1 << 10, 1 << 11


def airborne(rig, alt=10.0):
    c = rig.client
    assert c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == 0
    assert c.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, alt)[0].result == 0
    assert c.set_mode(Mode.GUIDED)[0].result == 0


def local(c, frame, mask, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, target=(1, 1), yaw=0.0, yaw_rate=0.0):
    c.m.mav.set_position_target_local_ned_send(0, target[0], target[1], frame, mask, x, y, z, vx, vy, vz,
                                               0, 0, 0, yaw, yaw_rate)


def glob(c, frame, mask, lat, lon, alt, vx=0.0, vy=0.0, vz=0.0, target=(1, 1), yaw=0.0, yaw_rate=0.0):
    c.m.mav.set_position_target_global_int_send(0, target[0], target[1], frame, mask, int(lat), int(lon), alt,
                                                vx, vy, vz, 0, 0, 0, yaw, yaw_rate)


def wait_call(rig, name, n_before, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        calls = [c for c in rig.autopilot.calls if c[0] == name]
        if len(calls) > n_before:
            return calls[-1]
        time.sleep(0.01)
    raise AssertionError(f"no new {name} call: {rig.autopilot.calls[-5:]}")


def n_calls(rig, name):
    return sum(1 for c in rig.autopilot.calls if c[0] == name)


def test_local_ned_goto_and_feedback(rig):
    airborne(rig)
    c = rig.client
    n0 = n_calls(rig, "goto")
    local(c, mavlink.MAV_FRAME_LOCAL_NED, POS, 20.0, -5.0, -12.0)
    assert wait_call(rig, "goto", n0) == ("goto", 20.0, -5.0, -12.0, None)
    fb = c.wait("POSITION_TARGET_LOCAL_NED", 3.0, lambda m: m.x == 20.0)
    assert fb is not None and (fb.y, fb.z) == (-5.0, -12.0) and fb.type_mask == POS
    # z ignored: keeps the current target's down
    n0 = n_calls(rig, "goto")
    local(c, mavlink.MAV_FRAME_LOCAL_NED, POS_XY, 3.0, 4.0, 999.0)
    assert wait_call(rig, "goto", n0) == ("goto", 3.0, 4.0, -12.0, None)


def test_local_offset_ned_is_relative_to_the_vehicle(rig):
    airborne(rig)
    c = rig.client
    here = rig.loop.last_truth.position_ned_m.copy()
    n0 = n_calls(rig, "goto")
    local(c, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, POS, 5.0, 1.0, -2.0)
    _, n, e, d, _ = wait_call(rig, "goto", n0)
    assert (n, e, d) == (pytest.approx(here[0] + 5.0, abs=1e-3), pytest.approx(here[1] + 1.0, abs=1e-3),
                         pytest.approx(here[2] - 2.0, abs=1e-3))


@pytest.mark.parametrize("frame, alt_kind", [
    (mavlink.MAV_FRAME_GLOBAL_INT, "amsl"), (mavlink.MAV_FRAME_GLOBAL, "amsl"),
    (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, "rel"), (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, "rel"),
    (mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, "rel"), (mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, "rel")])
def test_global_goto_in_every_frame(rig, frame, alt_kind):
    airborne(rig)
    c = rig.client
    lat, lon, _ = rig.face.geo.to_geodetic(-40.0, 25.0, 0.0)
    alt = rig.config.home[2] + 15.0 if alt_kind == "amsl" else 15.0
    n0 = n_calls(rig, "goto")
    glob(c, frame, POS, round(lat * 1e7), round(lon * 1e7), alt)
    _, n, e, d, spd = wait_call(rig, "goto", n0)
    # degE7 resolution is 1.1 cm
    assert n == pytest.approx(-40.0, abs=0.02) and e == pytest.approx(25.0, abs=0.02)
    assert d == pytest.approx(-15.0, abs=1e-4) and spd is None
    fb = c.wait("POSITION_TARGET_GLOBAL_INT", 3.0, lambda m: abs(m.lat_int - round(lat * 1e7)) <= 1)
    assert fb is not None and fb.alt == pytest.approx(rig.config.home[2] + 15.0, abs=1e-3)


def test_global_altitude_only(rig):
    airborne(rig, alt=10.0)
    c = rig.client
    n0 = n_calls(rig, "goto")
    glob(c, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS | 0b011, 0, 0, 22.0)     # lat/lon ignored
    _, n, e, d, _ = wait_call(rig, "goto", n0)
    assert abs(n) < 0.02 and abs(e) < 0.02 and d == -22.0


def test_velocity_setpoints(make_rig):
    r = make_rig()
    airborne(r)
    c = r.client
    n0 = n_calls(r, "set_velocity")
    local(c, mavlink.MAV_FRAME_LOCAL_NED, VEL, vx=1.0, vy=-2.0, vz=0.5)
    assert wait_call(r, "set_velocity", n0) == ("set_velocity", 1.0, -2.0, 0.5, None, None, None)
    n0 = n_calls(r, "set_velocity")
    glob(c, mavlink.MAV_FRAME_GLOBAL_INT, VEL | 0b100000, 0, 0, 0, vx=3.0, vy=0.0, vz=9.0)   # vz ignored
    assert wait_call(r, "set_velocity", n0) == ("set_velocity", 3.0, 0.0, 0.0, None, None, None)
    # position and velocity together: the velocity is fed forward from the position
    n0 = n_calls(r, "set_velocity")
    local(c, mavlink.MAV_FRAME_LOCAL_NED, POS_VEL, 1.0, 2.0, -13.0, vx=5.0)
    assert wait_call(r, "set_velocity", n0) == ("set_velocity", 5.0, 0.0, 0.0, None, None, (1.0, 2.0, -13.0))
    lat, lon, _ = r.face.geo.to_geodetic(3.0, 4.0, 0.0)
    n0 = n_calls(r, "set_velocity")
    glob(c, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_VEL, round(lat * 1e7), round(lon * 1e7), 12.0, vy=-1.0)
    _, vn, ve, vd, yaw, rate, ned = wait_call(r, "set_velocity", n0)
    assert (vn, ve, vd, yaw, rate) == (0.0, -1.0, 0.0, None, None)
    assert ned == (pytest.approx(3.0, abs=0.02), pytest.approx(4.0, abs=0.02), pytest.approx(-12.0, abs=1e-4))
    # ... but a zero velocity beside a position is a plain goto (position-only flights unchanged)
    n0 = n_calls(r, "goto")
    local(c, mavlink.MAV_FRAME_LOCAL_NED, POS_VEL, 1.0, 2.0, -3.0)
    assert wait_call(r, "goto", n0) == ("goto", 1.0, 2.0, -3.0, None)


def test_yaw_and_yaw_rate_setpoints(make_rig):
    r = make_rig()
    airborne(r)
    c = r.client
    # a position with a yaw: the goto, then its hover heading
    n0, h0 = n_calls(r, "goto"), n_calls(r, "set_heading")
    local(c, mavlink.MAV_FRAME_LOCAL_NED, POS & ~YAW_IGNORED, 2.0, 0.0, -12.0, yaw=1.25)
    assert wait_call(r, "goto", n0) == ("goto", 2.0, 0.0, -12.0, None)
    assert wait_call(r, "set_heading", h0) == ("set_heading", pytest.approx(1.25), None)
    # a velocity with a yaw rate; yaw and yaw rate both used: the yaw is flown
    n0 = n_calls(r, "set_velocity")
    local(c, mavlink.MAV_FRAME_LOCAL_NED, VEL & ~RATE_IGNORED, vx=1.0, yaw_rate=-0.2)
    assert wait_call(r, "set_velocity", n0) == ("set_velocity", 1.0, 0.0, 0.0, None, pytest.approx(-0.2), None)
    n0 = n_calls(r, "set_velocity")
    local(c, mavlink.MAV_FRAME_LOCAL_NED, VEL & ~YAW_IGNORED & ~RATE_IGNORED, vy=1.0, yaw=0.5, yaw_rate=0.3)
    assert wait_call(r, "set_velocity", n0) == ("set_velocity", 0.0, 1.0, 0.0, 0.5, None, None)
    # only a yaw: hover here (a zero velocity) and turn; a NaN yaw is unused (as PX4)
    n0 = n_calls(r, "set_velocity")
    local(c, mavlink.MAV_FRAME_LOCAL_NED, 0b100111111111, yaw=-1.0)
    assert wait_call(r, "set_velocity", n0) == ("set_velocity", 0.0, 0.0, 0.0, -1.0, None, None)
    n0 = n_calls(r, "set_velocity")
    local(c, mavlink.MAV_FRAME_LOCAL_NED, VEL & ~YAW_IGNORED, vx=0.5, yaw=NAN)
    assert wait_call(r, "set_velocity", n0) == ("set_velocity", 0.5, 0.0, 0.0, None, None, None)


def test_body_frame_velocity_is_turned_by_the_heading(make_rig):
    from autopilot.guidance import wing_heading
    r = make_rig()
    airborne(r)
    c = r.client
    psi = wing_heading(r.loop.last_truth.quaternion)
    for frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD):
        n0 = n_calls(r, "set_velocity")
        local(c, frame, VEL & ~RATE_IGNORED, vx=2.0, vy=1.0, vz=-0.5, yaw_rate=0.1)
        _, vn, ve, vd, yaw, rate, ned = wait_call(r, "set_velocity", n0)
        assert vn == pytest.approx(2.0 * math.cos(psi) - math.sin(psi), abs=1e-3)
        assert ve == pytest.approx(2.0 * math.sin(psi) + math.cos(psi), abs=1e-3)
        assert (vd, yaw, rate, ned) == (-0.5, None, pytest.approx(0.1), None)
    # a position in a body frame is not flown
    c.drain()
    n0 = n_calls(r, "goto")
    local(c, mavlink.MAV_FRAME_BODY_NED, POS, 1.0, 0.0, 0.0)
    assert c.wait_text("not supported for a position", 2.0) is not None and n_calls(r, "goto") == n0


def test_non_finite_velocity_and_yaw_are_refused(make_rig):
    r = make_rig()
    airborne(r)
    c = r.client
    c.drain()
    n0, g0 = n_calls(r, "set_velocity"), n_calls(r, "goto")
    local(c, mavlink.MAV_FRAME_LOCAL_NED, VEL, vx=NAN)
    glob(c, mavlink.MAV_FRAME_GLOBAL_INT, VEL, 0, 0, 0, vy=float("inf"))
    local(c, mavlink.MAV_FRAME_LOCAL_NED, POS_VEL, 1.0, 0.0, -12.0, vz=NAN)
    local(c, mavlink.MAV_FRAME_LOCAL_NED, VEL & ~YAW_IGNORED, vx=1.0, yaw=float("inf"))
    texts = c.texts(c.collect(0.6))
    assert any("velocity not finite" in t for t in texts) and any("yaw not finite" in t for t in texts), texts
    assert n_calls(r, "set_velocity") == n0 and n_calls(r, "goto") == g0


def test_velocity_refused_by_the_autopilot_is_reported(make_rig):
    r = make_rig(fake_kwargs={"supports_velocity": False})
    airborne(r)
    c = r.client
    c.drain()
    local(c, mavlink.MAV_FRAME_LOCAL_NED, VEL, vx=1.0)
    txt = c.wait_text("not supported", 2.0)
    assert txt is not None and txt.startswith("local setpoint")
    # the same refusal is not repeated more than once a (sim) second
    for _ in range(5):
        local(c, mavlink.MAV_FRAME_LOCAL_NED, VEL, vx=1.0)
    texts = [t for t in c.texts(c.collect(0.3)) if "not supported" in t]
    assert len(texts) <= 1


def test_setpoints_need_guided(rig):
    c = rig.client
    assert c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == 0
    assert c.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 10)[0].result == 0
    n0 = n_calls(rig, "goto")
    c.drain()
    local(c, mavlink.MAV_FRAME_LOCAL_NED, POS, 20.0, 0.0, -10.0)
    txt = c.wait_text("GUIDED", 2.0)
    assert txt is not None and n_calls(rig, "goto") == n0


def test_ignored_setpoints(rig):
    airborne(rig)
    c = rig.client
    n0 = n_calls(rig, "goto")
    local(c, mavlink.MAV_FRAME_LOCAL_NED, POS, 20.0, 0.0, -10.0, target=(2, 1))      # another system
    glob(c, mavlink.MAV_FRAME_GLOBAL_INT, POS, 0, 0, 600.0, target=(2, 1))
    local(c, mavlink.MAV_FRAME_LOCAL_NED, POS, NAN, 0.0, -10.0)                       # not finite
    local(c, mavlink.MAV_FRAME_BODY_FRD, POS, 1.0, 0.0, 0.0)                          # body frame: velocity only
    local(c, mavlink.MAV_FRAME_LOCAL_ENU, POS, 1.0, 0.0, 0.0)                         # frame not supported
    glob(c, mavlink.MAV_FRAME_GLOBAL_INT, POS, 95 * 10 ** 7, 0, 600.0)                # latitude out of range
    glob(c, mavlink.MAV_FRAME_GLOBAL_INT, POS, 0, 0, float("inf"))                    # altitude not finite
    local(c, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111111)                             # nothing usable
    texts = c.texts(c.collect(0.6))
    assert n_calls(rig, "goto") == n0
    for expected in ("not finite", "frame 12 not supported for a position", "frame 4 not supported", "out of range",
                     "no position, velocity, yaw or yaw rate used"):
        assert any(expected in t for t in texts), (expected, texts)
    assert rig.face.stats.rx_other_target >= 2
    # a goto the autopilot refuses (out of its range) is reported, the previous target stays
    local(c, mavlink.MAV_FRAME_LOCAL_NED, POS, 1e6, 0.0, -10.0)
    txt = c.wait_text("out of range", 2.0)
    assert txt is not None
