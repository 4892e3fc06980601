"""MAVSDK-Python (its gRPC API: the package ``mavsdk-grpc``, imported as ``mavsdk_grpc``, whose wheel
carries ``mavsdk_server``) flies ``python -m sitl --persona px4`` over UDP on 127.0.0.1, unmodified:
connect, health all ok and armable, arm, takeoff, goto_location, offboard set_position_ned (and, in a flight of its own,
set_velocity_ned and set_velocity_body; in another, ManualControl in Position; in another, a geofence uploaded
and its breach handled; in another, the quadplane flown on its state estimate with ``--estimator on``,
compared with the truth log), mission upload and run (progress
and is_mission_finished), return_to_launch (tail-sitter) or land (quadplane), and the position,
attitude, flight-mode and in-air telemetry.  MAVSDK expects PX4's mode encoding, hence the PX4 persona (docs/personas.md).

MAVSDK tolerates a speed-up: its timeouts are wall-clock and generous, and our streams follow sim time.
"""
from __future__ import annotations

import asyncio
import math
import subprocess
import threading
import time

import pytest

from tests.integration.conftest import need_client, real_autopilot_factory
from tests.integration.mav_helpers import free_tcp_port, free_udp_port, start_sitl, stop_sitl, wait_started

try:
    from mavsdk_grpc import System
    from mavsdk_grpc.mission import MissionItem, MissionPlan
    from mavsdk_grpc.offboard import PositionNedYaw, VelocityBodyYawspeed, VelocityNedYaw
    from mavsdk_grpc.telemetry import FlightMode
    HAVE_MAVSDK = True
except ImportError:                               # pragma: no cover - installed in CI
    HAVE_MAVSDK = False

# every MAVSDK System here starts its own mavsdk_server: its temporary files go to the test's folder
pytestmark = pytest.mark.usefixtures("mavsdk_server_tmpdir")

SPEEDUP = "3"
M_PER_DEG = 111_111.0


async def first(gen, cond=lambda v: True, timeout=60.0, what="a value"):
    """The first value of an async telemetry stream satisfying ``cond``, within a wall-clock timeout.

    The stream is closed explicitly (a cancelled gRPC stream can otherwise keep the loop alive).
    """
    end = time.monotonic() + timeout
    last = None
    while True:
        left = end - time.monotonic()
        try:
            v = await asyncio.wait_for(gen.__anext__(), max(left, 0.01))
        except asyncio.TimeoutError:
            raise AssertionError(f"MAVSDK: no {what} within {timeout:.0f} s (last seen: {last})") from None
        last = v
        if cond(v):
            await gen.aclose()
            return v


async def samples_until(gen, done):
    """Every value of the async generator ``gen`` up to and including the first for which ``done``."""
    out = []
    async for v in gen:
        out.append(v)
        if done(v):
            break
    return out


async def fly_with_mavsdk(udp_port: int, grpc_port: int, log: list, finish: str):
    drone = System(port=grpc_port)
    await drone.connect(system_address=f"udpin://127.0.0.1:{udp_port}")
    await first(drone.core.connection_state(), lambda s: s.is_connected, 30.0)
    health = await first(drone.telemetry.health(), lambda h: h.is_armable and h.is_global_position_ok
                         and h.is_home_position_ok and h.is_local_position_ok, 30.0)
    assert health.is_gyrometer_calibration_ok and health.is_accelerometer_calibration_ok
    assert await first(drone.telemetry.health_all_ok(), lambda ok: ok, 10.0)
    home = await first(drone.telemetry.home())
    assert await first(drone.telemetry.flight_mode()) == FlightMode.HOLD
    assert not await first(drone.telemetry.in_air())

    # PX4's take-off altitude parameter (our TKOFF_ALT through the persona's alias)
    await drone.action.set_takeoff_altitude(10.0)
    assert await drone.action.get_takeoff_altitude() == pytest.approx(10.0)
    await drone.action.arm()
    assert await first(drone.telemetry.armed(), lambda a: a, 10.0)
    await drone.action.takeoff()
    assert await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.TAKEOFF, 10.0)
    assert await first(drone.telemetry.in_air(), lambda a: a, 10.0)
    await first(drone.telemetry.position(), lambda p: p.relative_altitude_m > 9.4, 60.0)
    log.append("takeoff")

    # goto_location: Hold, then DO_REPOSITION (AMSL altitude)
    lat = home.latitude_deg + 10.0 / M_PER_DEG
    await drone.action.goto_location(lat, home.longitude_deg, home.absolute_altitude_m + 12.0, float("nan"))
    await first(drone.telemetry.position_velocity_ned(), lambda p: abs(p.position.north_m - 10.0) < 0.7
                     and abs(p.position.down_m + 12.0) < 0.7 and math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) < 0.3, 90.0)
    assert await first(drone.telemetry.flight_mode()) == FlightMode.HOLD
    log.append("goto_location")

    # offboard: the setpoint stream first, then the mode
    await drone.offboard.set_position_ned(PositionNedYaw(0.0, 8.0, -10.0, 0.0))
    await drone.offboard.start()
    assert await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.OFFBOARD, 10.0)
    await first(drone.telemetry.position_velocity_ned(), lambda p: math.hypot(p.position.north_m, p.position.east_m - 8.0)
                < 0.7 and math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) < 0.3, 90.0)
    await drone.offboard.stop()
    assert await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, 10.0)
    log.append("offboard")

    # attitude telemetry is sane while hovering
    att = await first(drone.telemetry.attitude_euler())
    assert abs(att.roll_deg) < 15.0 and abs(att.pitch_deg) < 15.0

    # a mission: two waypoints (one with a speed), flown in Mission mode, progress to the end
    def wp(north, east, alt, speed=float("nan")):
        return MissionItem(home.latitude_deg + north / M_PER_DEG,
                           home.longitude_deg + east / (M_PER_DEG * math.cos(math.radians(home.latitude_deg))),
                           alt, speed, True, float("nan"), float("nan"), MissionItem.CameraAction.NONE,
                           float("nan"), float("nan"), 1.0, float("nan"), float("nan"),
                           MissionItem.VehicleAction.NONE)
    plan = MissionPlan([wp(5.0, 3.0, 12.0, 3.0), wp(-4.0, 6.0, 10.0)])
    await drone.mission.upload_mission(plan)
    down = await drone.mission.download_mission()
    assert len(down.mission_items) == 2
    await drone.mission.start_mission()
    assert await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.MISSION, 10.0)
    await first(drone.mission.mission_progress(), lambda p: p.current == p.total == 2, 120.0)
    assert await drone.mission.is_mission_finished()
    log.append("mission")

    if finish == "rtl":
        await drone.action.return_to_launch()
        assert await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH, 10.0)
    else:
        at = (await first(drone.telemetry.position_velocity_ned())).position
        await drone.action.land()
        assert await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.LAND, 10.0)
    await first(drone.telemetry.in_air(), lambda a: not a, 180.0)
    assert await first(drone.telemetry.armed(), lambda a: not a, 20.0) is False
    p = (await first(drone.telemetry.position_velocity_ned())).position
    log.append(finish)
    if finish == "land":         # where it was: report the distance from there
        p.north_m -= at.north_m
        p.east_m -= at.east_m
    return p


def run_guarded(coro, timeout_s: float, log: list):
    """Run the MAVSDK session in its own thread and event loop with a hard wall-clock limit: a
    failing gRPC stream can hang the loop's shutdown, which must fail the test, not stall it."""
    box = {}

    def target():
        try:
            box["value"] = asyncio.run(coro)
        except BaseException as exc:        # re-raised in the test's thread
            box["error"] = exc
    th = threading.Thread(target=target, daemon=True)
    th.start()
    th.join(timeout_s)
    if th.is_alive():
        raise AssertionError(f"MAVSDK session still running after {timeout_s:.0f} s (done: {log})")
    if "error" in box:
        raise box["error"]
    return box["value"]


def px4_session(tmp_path, session, vehicle: str = "hybrid_quadrotor", duration_s: int = 600,
                timeout_s: float = 300.0, options: tuple = ()):
    """Start ``python -m sitl --persona px4`` for ``vehicle`` (with the further command-line
    ``options``) and run the MAVSDK ``session(udp_port, grpc_port, log)`` against it
    (:func:`run_guarded`), then stop both.  Returns ``(result, log, wall_s, returncode, stderr)``."""
    port = free_udp_port()
    proc = start_sitl("--vehicle", vehicle, "--persona", "px4", "--speedup", SPEEDUP, "--log-dir", tmp_path,
                      "--duration", str(duration_s), *options, "--out", f"udp:127.0.0.1:{port}", controller=None)
    log: list = []
    grpc_port = free_tcp_port()
    t0 = time.monotonic()
    try:
        wait_started(proc)
        t0 = time.monotonic()
        got = run_guarded(session(port, grpc_port, log), timeout_s, log)
    finally:
        # the mavsdk_server of a failed session may outlive it
        subprocess.run(["pkill", "-f", f"mavsdk_server -p {grpc_port}"], check=False)
        code, out, err = stop_sitl(proc)
    return got, log, time.monotonic() - t0, code, err


@pytest.mark.parametrize("vehicle, finish", [("hybrid_quadrotor", "rtl"), ("hybrid_plane", "land")])
def test_mavsdk_flies_the_px4_persona(tmp_path, vehicle, finish):
    need_client(HAVE_MAVSDK, "MAVSDK-Python", 'pip install mavsdk-grpc')
    real_autopilot_factory()
    final, log, wall, code, err = px4_session(
        tmp_path, lambda port, grpc, log: fly_with_mavsdk(port, grpc, log, finish), vehicle, 900, 400.0)
    print(f"\nMAVSDK ({vehicle}): {', '.join(log)} in {wall:.0f} s wall at {SPEEDUP}x; "
          f"landed {math.hypot(final.north_m, final.east_m):.2f} m from {'home' if finish == 'rtl' else 'where it was'}")
    assert math.hypot(final.north_m, final.east_m) < 1.0
    assert code == 0, err
    assert (tmp_path / "flight.tlog").stat().st_size > 10_000


async def params_with_mavsdk(address: str, grpc_port: int):
    """MAVSDK's param plugin on the PX4 persona: integers bytewise, floats as they are."""
    drone = System(port=grpc_port)
    try:
        await drone.connect(system_address=address)
        await first(drone.core.connection_state(), lambda s: s.is_connected, 30.0)
        out = {"FS_GCS_ACTION": await drone.param.get_param_int("FS_GCS_ACTION")}
        await drone.param.set_param_int("FS_GCS_ACTION", 2)
        out["FS_GCS_ACTION set"] = await drone.param.get_param_int("FS_GCS_ACTION")
        out["FS_GCS_TIMEOUT"] = await drone.param.get_param_float("FS_GCS_TIMEOUT")
        await drone.param.set_param_float("FS_GCS_TIMEOUT", 7.5)
        out["FS_GCS_TIMEOUT set"] = await drone.param.get_param_float("FS_GCS_TIMEOUT")
        return out
    finally:
        drone._stop_mavsdk_server()          # the server this System started


async def px4_views_with_mavsdk(address: str, grpc_port: int):
    """MAVSDK's param plugin on PX4's geofence and RC-loss names (views of ours)."""
    drone = System(port=grpc_port)
    try:
        await drone.connect(system_address=address)
        await first(drone.core.connection_state(), lambda s: s.is_connected, 30.0)
        out = {}
        for name, kind in PX4_PARAM_TYPES.items():      # every PX4 name the persona lists, at its start value
            out[name] = await (drone.param.get_param_int(name) if kind == "INT32" else drone.param.get_param_float(name))
        await drone.param.set_param_int("GF_ACTION", 3)
        await drone.param.set_param_float("GF_MAX_HOR_DIST", 80.0)
        await drone.param.set_param_int("NAV_RCL_ACT", 3)
        await drone.param.set_param_float("COM_RC_LOSS_T", 1.0)
        for name in ("GF_ACTION", "NAV_RCL_ACT"):
            out[name + " set"] = await drone.param.get_param_int(name)
        for name in ("GF_MAX_HOR_DIST", "COM_RC_LOSS_T"):
            out[name + " set"] = await drone.param.get_param_float(name)
        return out
    finally:
        drone._stop_mavsdk_server()


#: the PX4 persona's own parameter names and types (their values at start: test_mavlink_params.py)
PX4_PARAM_TYPES = {"GF_ACTION": "INT32", "GF_MAX_HOR_DIST": "REAL32", "GF_MAX_VER_DIST": "REAL32", "GF_SOURCE": "INT32",
                   "NAV_RCL_ACT": "INT32", "COM_RC_LOSS_T": "REAL32", "NAV_DLL_ACT": "INT32", "COM_DL_LOSS_T": "INT32",
                   "COM_OF_LOSS_T": "REAL32", "MIS_TAKEOFF_ALT": "REAL32", "MPC_XY_CRUISE": "REAL32",
                   "NAV_ACC_RAD": "REAL32"}


def test_mavsdk_sets_px4_geofence_and_rc_loss_parameters(make_rig):
    """MAVSDK reads every PX4 parameter of the PX4 persona with its type (``get_param_int`` /
    ``_float``) at PX4's defaults, and sets GF_ACTION, GF_MAX_HOR_DIST, NAV_RCL_ACT and COM_RC_LOSS_T
    (views of the FENCE_* and RC failsafe parameters) exactly, with PX4's values."""
    need_client(HAVE_MAVSDK, "MAVSDK-Python", 'pip install mavsdk-grpc')
    from tests.integration.mav_helpers import vehicle
    Autopilot = real_autopilot_factory()
    port = free_udp_port()
    rig = make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), persona="px4", listens=(("127.0.0.1", port),))
    got = run_guarded(px4_views_with_mavsdk(f"udpout://127.0.0.1:{port}", free_tcp_port()), 120.0, [])
    print(f"\nMAVSDK, PX4 parameter views: {got}")
    start = {"GF_ACTION": 2, "GF_MAX_HOR_DIST": 0.0, "GF_MAX_VER_DIST": 0.0, "GF_SOURCE": 0, "NAV_RCL_ACT": 2,
             "COM_RC_LOSS_T": 0.5, "NAV_DLL_ACT": 0, "COM_DL_LOSS_T": 10, "COM_OF_LOSS_T": 1.0,
             "MIS_TAKEOFF_ALT": 30.0, "MPC_XY_CRUISE": 13.0, "NAV_ACC_RAD": 1.0}     # PX4's; the vehicle's tuning
    for name, value in start.items():
        assert got[name] == pytest.approx(value), name
        assert isinstance(got[name], int) == (PX4_PARAM_TYPES[name] == "INT32"), name
    assert got["GF_ACTION set"] == 3 and got["NAV_RCL_ACT set"] == 3
    assert got["GF_MAX_HOR_DIST set"] == pytest.approx(80.0) and got["COM_RC_LOSS_T set"] == pytest.approx(1.0)
    p = rig.autopilot.p
    assert p.fence_enable == 1 and p.fence_action == 1 and p.fence_radius_m == 80.0 and p.fence_type & 2
    assert p.rc_fs_short_act == 0 and p.rc_fs_long_s == pytest.approx(1.0) and p.rc_fs_short_s == pytest.approx(1.0)


def test_mavsdk_reads_and_writes_integer_and_float_parameters(make_rig):
    """MAVSDK decodes a PX4's integer parameters bytewise: FS_GCS_ACTION reads 1 (not 1065353216) and
    ``set_param_int(.., 2)`` sets 2 (not 2.8e-45 rounded to 0), with no timeout."""
    need_client(HAVE_MAVSDK, "MAVSDK-Python", 'pip install mavsdk-grpc')
    from tests.integration.mav_helpers import vehicle
    Autopilot = real_autopilot_factory()
    port = free_udp_port()
    rig = make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), persona="px4", listens=(("127.0.0.1", port),))
    got = run_guarded(params_with_mavsdk(f"udpout://127.0.0.1:{port}", free_tcp_port()), 120.0, [])
    # at start PX4's datalink-loss defaults: NAV_DLL_ACT 0 (FS_GCS_ACTION 0), COM_DL_LOSS_T 10 s
    assert got["FS_GCS_ACTION"] == 0 and got["FS_GCS_ACTION set"] == 2
    assert rig.autopilot.p.fs_gcs_action == 2
    assert got["FS_GCS_TIMEOUT"] == pytest.approx(10.0) and got["FS_GCS_TIMEOUT set"] == pytest.approx(7.5)
    assert rig.autopilot.p.fs_gcs_timeout_s == pytest.approx(7.5)


async def _connect_armable(drone, address: str):
    """Connect and wait until MAVSDK reports the vehicle armable with a local position."""
    await drone.connect(system_address=address)
    await first(drone.core.connection_state(), lambda s: s.is_connected, 30.0)
    await first(drone.telemetry.health(), lambda h: h.is_armable and h.is_local_position_ok, 30.0)


async def _collect_texts(drone, texts: list):
    """Append every STATUSTEXT's text to ``texts`` (run as a task; cancel it when done)."""
    async for t in drone.telemetry.status_text():
        texts.append(t.text)


async def _take_off_to_hold(drone, altitude_m: float):
    """Arm, take off to ``altitude_m`` and wait for Hold there."""
    await drone.action.set_takeoff_altitude(altitude_m)
    await drone.action.arm()
    await drone.action.takeoff()
    await first(drone.telemetry.position(), lambda p: p.relative_altitude_m > altitude_m - 0.6, 60.0)
    await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, 30.0)


async def offboard_velocity_with_mavsdk(udp_port: int, grpc_port: int, log: list):
    """Take off, then Offboard by velocity: ``set_velocity_ned`` 2 m/s north, a yaw to 90 deg, then
    ``set_velocity_body`` 1.5 m/s forward (east, the heading), zero, and ``offboard.stop()`` (Hold).
    Returns what was measured."""
    drone = System(port=grpc_port)
    out = {}
    try:
        await _connect_armable(drone, f"udpin://127.0.0.1:{udp_port}")
        texts: list = []
        watcher = asyncio.ensure_future(_collect_texts(drone, texts))
        await _take_off_to_hold(drone, 10.0)
        log.append("takeoff")

        # PX4's order: a setpoint first, then Offboard
        await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await drone.offboard.start()
        assert await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.OFFBOARD, 10.0)
        start = (await first(drone.telemetry.position_velocity_ned())).position
        await drone.offboard.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))
        # settled once 4 m north; then sampled over the next 8 m
        await first(drone.telemetry.position_velocity_ned(), lambda p: p.position.north_m - start.north_m > 4.0, 60.0)
        samples = await samples_until(drone.telemetry.position_velocity_ned(),
                                      lambda pv: pv.position.north_m - start.north_m > 12.0)
        out["ned_vn"] = [p.velocity.north_m_s for p in samples]
        out["ned_drift"] = max(max(abs(p.position.east_m - start.east_m), abs(p.position.down_m - start.down_m))
                               for p in samples)
        out["ned_moved"] = samples[-1].position.north_m - start.north_m
        assert await first(drone.telemetry.flight_mode()) == FlightMode.OFFBOARD
        log.append("velocity_ned")

        # stop and face east (yaw 90 deg), then fly forward in the body frame: east
        await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
        await first(drone.telemetry.heading(), lambda h: abs(h.heading_deg - 90.0) < 3.0, 60.0)
        await first(drone.telemetry.position_velocity_ned(), lambda p: math.hypot(p.velocity.north_m_s,
                                                                                   p.velocity.east_m_s) < 0.2, 60.0)
        here = (await first(drone.telemetry.position_velocity_ned())).position
        await drone.offboard.set_velocity_body(VelocityBodyYawspeed(1.5, 0.0, 0.0, 0.0))
        await first(drone.telemetry.position_velocity_ned(), lambda p: p.position.east_m - here.east_m > 3.0, 60.0)
        samples = await samples_until(drone.telemetry.position_velocity_ned(),
                                      lambda pv: pv.position.east_m - here.east_m > 7.0)
        out["body_ve"] = [p.velocity.east_m_s for p in samples]
        out["body_vn"] = [p.velocity.north_m_s for p in samples]
        assert await first(drone.telemetry.flight_mode()) == FlightMode.OFFBOARD
        log.append("velocity_body")

        # stop, leave Offboard: Hold, hovering where it stopped
        await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
        await first(drone.telemetry.position_velocity_ned(), lambda p: math.hypot(p.velocity.north_m_s,
                                                                                   p.velocity.east_m_s) < 0.2, 60.0)
        await drone.offboard.stop()
        assert await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, 10.0)
        stopped = (await first(drone.telemetry.position_velocity_ned())).position
        await asyncio.sleep(3.0)
        held = await first(drone.telemetry.position_velocity_ned())
        out["hold_drift"] = math.hypot(held.position.north_m - stopped.north_m, held.position.east_m - stopped.east_m)
        out["hold_speed"] = math.hypot(held.velocity.north_m_s, held.velocity.east_m_s)
        assert await first(drone.telemetry.flight_mode()) == FlightMode.HOLD
        log.append("stop")
        watcher.cancel()
        out["texts"] = list(texts)
        return out
    finally:
        drone._stop_mavsdk_server()


def test_mavsdk_offboard_velocity(tmp_path):
    """MAVSDK's ``set_velocity_ned`` and ``set_velocity_body`` fly in Offboard (PX4 persona): the stream is
    accepted, Offboard starts and holds, the tail-sitter flies 2 m/s north and 1.5 m/s forward (east,
    after a yaw setpoint of 90 deg), and ``offboard.stop()`` holds it there with no failsafe."""
    need_client(HAVE_MAVSDK, "MAVSDK-Python", 'pip install mavsdk-grpc')
    real_autopilot_factory()
    got, log, wall, code, err = px4_session(tmp_path, offboard_velocity_with_mavsdk)
    vn, ve, vnb = got["ned_vn"], got["body_ve"], got["body_vn"]
    print(f"\nMAVSDK offboard velocity: {', '.join(log)} in {wall:.0f} s wall at {SPEEDUP}x; "
          f"set_velocity_ned 2 m/s north: vn {min(vn):.2f}..{max(vn):.2f} (mean {sum(vn) / len(vn):.2f}) m/s over "
          f"{len(vn)} samples, {got['ned_moved']:.1f} m north, drift {got['ned_drift']:.2f} m; set_velocity_body "
          f"1.5 m/s forward at heading 90: ve {min(ve):.2f}..{max(ve):.2f}, vn within {max(map(abs, vnb)):.2f} m/s; "
          f"held {got['hold_drift']:.2f} m, {got['hold_speed']:.2f} m/s")
    assert code == 0, err
    assert len(vn) >= 5 and all(abs(v - 2.0) < 0.2 for v in vn) and got["ned_moved"] > 12.0
    assert got["ned_drift"] < 1.0
    assert len(ve) >= 3 and all(abs(v - 1.5) < 0.2 for v in ve) and max(map(abs, vnb)) < 0.3
    assert got["hold_drift"] < 0.5 and got["hold_speed"] < 0.2
    assert not any("failsafe" in t.lower() for t in got["texts"]), got["texts"]


async def manual_control_with_mavsdk(address: str, grpc_port: int, log: list):
    """Take off, then MAVSDK's ManualControl: inputs first, ``start_position_control()`` (PX4's Position),
    full forward stick, then centred.  Returns what was measured."""
    drone = System(port=grpc_port)
    out = {}
    try:
        await drone.connect(system_address=address)
        await first(drone.core.connection_state(), lambda s: s.is_connected, 30.0)
        await first(drone.telemetry.health(), lambda h: h.is_armable and h.is_local_position_ok, 30.0)
        await drone.action.set_takeoff_altitude(10.0)
        await drone.action.arm()
        await drone.action.takeoff()
        await first(drone.telemetry.position(), lambda p: p.relative_altitude_m > 9.4, 60.0)
        await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, 30.0)
        log.append("takeoff")
        stick = [0.0, 0.0, 0.5, 0.0]           # x forward, y right, z throttle 0..1 (0.5 centre), r yaw

        async def joystick():
            while True:
                await drone.manual_control.set_manual_control_input(*stick)
                await asyncio.sleep(0.05)
        feeder = asyncio.ensure_future(joystick())
        await asyncio.sleep(0.5)
        await drone.manual_control.start_position_control()
        assert await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.POSCTL, 10.0)
        start = (await first(drone.telemetry.position_velocity_ned())).position
        stick[0] = 1.0
        await first(drone.telemetry.position_velocity_ned(), lambda p: p.position.north_m - start.north_m > 6.0, 60.0)
        samples = await samples_until(drone.telemetry.position_velocity_ned(),
                                      lambda pv: pv.position.north_m - start.north_m > 14.0)
        out["vn"] = [p.velocity.north_m_s for p in samples]
        out["drift"] = max(max(abs(p.position.east_m - start.east_m), abs(p.position.down_m - start.down_m))
                           for p in samples)
        log.append("forward")
        stick[0] = 0.0
        await first(drone.telemetry.position_velocity_ned(), lambda p: math.hypot(p.velocity.north_m_s,
                                                                                   p.velocity.east_m_s) < 0.2, 60.0)
        out["mode"] = await first(drone.telemetry.flight_mode())
        log.append("centred")
        feeder.cancel()
        return out
    finally:
        drone._stop_mavsdk_server()


def test_mavsdk_manual_control_flies_position_mode(make_rig):
    """MAVSDK's ManualControl plugin (MANUAL_CONTROL at 20 Hz, ``start_position_control``) flies the
    tail-sitter in the PX4 persona's Position: full forward stick at 3 m/s (Q_LOIT_SPEED) north, the
    heading, and centred it stops and holds, in Position."""
    need_client(HAVE_MAVSDK, "MAVSDK-Python", 'pip install mavsdk-grpc')
    from tests.integration.mav_helpers import vehicle
    Autopilot = real_autopilot_factory()
    port = free_udp_port()
    make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), persona="px4", listens=(("127.0.0.1", port),))
    log: list = []
    got = run_guarded(manual_control_with_mavsdk(f"udpout://127.0.0.1:{port}", free_tcp_port(), log), 180.0, log)
    vn = got["vn"]
    print(f"\nMAVSDK manual control: {', '.join(log)}; full forward stick: vn {min(vn):.2f}..{max(vn):.2f} m/s "
          f"over {len(vn)} samples, drift {got['drift']:.2f} m")
    assert len(vn) >= 5 and all(abs(v - 3.0) < 0.3 for v in vn) and got["drift"] < 1.0
    assert got["mode"] == FlightMode.POSCTL


async def geofence_breach_with_mavsdk(udp_port: int, grpc_port: int, half_side_m: float, log: list):
    """Upload an inclusion square of ``half_side_m`` round home with MAVSDK's geofence plugin, take off,
    fly north in Offboard by velocity until the breach action (PX4's default GF_ACTION 2: Hold) takes
    over.  Returns what was measured."""
    from mavsdk_grpc.geofence import FenceType, GeofenceData, Point, Polygon
    drone = System(port=grpc_port)
    out = {}
    try:
        await _connect_armable(drone, f"udpin://127.0.0.1:{udp_port}")
        home = await first(drone.telemetry.home())
        dlat = half_side_m / M_PER_DEG
        dlon = half_side_m / (M_PER_DEG * math.cos(math.radians(home.latitude_deg)))
        square = [Point(home.latitude_deg + a * dlat, home.longitude_deg + b * dlon)
                  for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
        await drone.geofence.upload_geofence(GeofenceData([Polygon(square, FenceType.INCLUSION)], []))
        log.append("geofence")
        texts: list = []
        watcher = asyncio.ensure_future(_collect_texts(drone, texts))
        await _take_off_to_hold(drone, 10.0)
        log.append("takeoff")
        await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await drone.offboard.start()
        assert await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.OFFBOARD, 10.0)
        await drone.offboard.set_velocity_ned(VelocityNedYaw(3.0, 0.0, 0.0, 0.0))
        # the breach: the geofence's action takes the vehicle out of Offboard
        out["mode"] = await first(drone.telemetry.flight_mode(), lambda m: m != FlightMode.OFFBOARD, 60.0,
                                  "a mode other than Offboard (the breach action)")
        out["north_at_breach"] = (await first(drone.telemetry.position_velocity_ned())).position.north_m
        log.append("breach")
        # it stops and holds: a few seconds later at rest, not far past the fence
        await first(drone.telemetry.position_velocity_ned(), lambda p: math.hypot(p.velocity.north_m_s,
                                                                                   p.velocity.east_m_s) < 0.3, 60.0)
        await asyncio.sleep(3.0)
        held = await first(drone.telemetry.position_velocity_ned())
        out["north_held"] = held.position.north_m
        out["speed_held"] = math.hypot(held.velocity.north_m_s, held.velocity.east_m_s)
        out["mode_held"] = await first(drone.telemetry.flight_mode())
        out["in_air"] = await first(drone.telemetry.in_air())
        watcher.cancel()
        out["texts"] = list(texts)
        return out
    finally:
        drone._stop_mavsdk_server()


def test_mavsdk_uploads_a_geofence_and_sees_a_breach_handled(tmp_path):
    """MAVSDK's geofence plugin uploads an inclusion polygon (the mission protocol's FENCE type) to the
    PX4 persona; flying out of it in Offboard, the breach is handled as PX4's default GF_ACTION 2 says:
    the vehicle leaves Offboard for Hold, stops just past the fence and hovers there, and says why."""
    need_client(HAVE_MAVSDK, "MAVSDK-Python", 'pip install mavsdk-grpc')
    real_autopilot_factory()
    half = 20.0
    got, log, wall, code, err = px4_session(
        tmp_path, lambda port, grpc, log: geofence_breach_with_mavsdk(port, grpc, half, log))
    print(f"\nMAVSDK geofence: {', '.join(log)} in {wall:.0f} s wall at {SPEEDUP}x; breach at "
          f"{got['north_at_breach']:.1f} m north (fence {half:g} m): {got['mode']}, held at {got['north_held']:.1f} m, "
          f"{got['speed_held']:.2f} m/s, {got['mode_held']}; texts {[t for t in got['texts'] if 'ence' in t]}")
    assert code == 0, err
    assert got["mode"] == FlightMode.HOLD and got["mode_held"] == FlightMode.HOLD and got["in_air"]
    assert half - 1.0 <= got["north_at_breach"] <= half + 5.0
    assert half <= got["north_held"] <= half + 10.0 and got["speed_held"] < 0.3
    assert any("fence" in t.lower() for t in got["texts"]), got["texts"]


async def _sim_time_s(drone) -> float:
    """The vehicle's clock: ATTITUDE's ``time_boot_ms`` (sim time since the start), in seconds."""
    return (await first(drone.telemetry.attitude_euler())).timestamp_us * 1e-6


async def estimator_flight_with_mavsdk(udp_port: int, grpc_port: int, log: list, *, alt_m: float,
                                       hover_s: float, north_m: float, east_m: float):
    """The quadplane flown on its estimate: wait for MAVSDK's health to report the global and home
    positions (the filter converged), arm (retried: refused until the filter's variances are low
    enough), take off to ``alt_m``, hover ``hover_s`` of sim time, ``goto_location`` ``north_m``,
    ``east_m`` from home at the same altitude, hold there, then return to launch and wait for the
    disarm.  Returns the sim times of each phase (ATTITUDE's clock, as ``truth.csv``'s ``t_s``), what
    MAVSDK saw and every STATUSTEXT (``texts``; the first ``texts_before_arming`` up to the arming)."""
    from mavsdk_grpc.action import ActionError
    drone = System(port=grpc_port)
    out: dict = {"t": {}}
    texts: list = []
    try:
        await drone.connect(system_address=f"udpin://127.0.0.1:{udp_port}")
        await first(drone.core.connection_state(), lambda s: s.is_connected, 30.0)
        watcher = asyncio.ensure_future(_collect_texts(drone, texts))
        # before the filter has converged (the GPS's first fix is 26 s after the start) arming is
        # refused, with a "PreArm: ..." text each time; asked again until one is seen (the text
        # subscription can go live after the first refusal's text on a loaded machine)
        until = time.monotonic() + 5.0
        while True:
            try:
                await drone.action.arm()
                out["early_arm"] = "accepted"
                break
            except ActionError as exc:
                out["early_arm"] = str(exc._result.result)
            if any(x.startswith("PreArm: ") for x in texts) or time.monotonic() > until:
                break
            await asyncio.sleep(0.5)
        out["t"]["early_arm"] = await _sim_time_s(drone)
        await first(drone.telemetry.health(), lambda h: h.is_global_position_ok and h.is_home_position_ok
                    and h.is_local_position_ok, 120.0, "a global and home position (the filter converged)")
        out["t"]["healthy"] = await _sim_time_s(drone)
        home = await first(drone.telemetry.home())
        log.append("healthy")
        refused = 0
        end = time.monotonic() + 60.0
        while True:
            try:
                await drone.action.arm()
                break
            except ActionError:
                refused += 1
                assert time.monotonic() < end, f"arming refused {refused} times: {texts[-5:]}"
                await asyncio.sleep(0.5)
        out["arm_refused"] = refused
        out["texts_before_arming"] = len(texts)
        out["t"]["armed"] = await _sim_time_s(drone)
        await drone.action.set_takeoff_altitude(alt_m)
        await drone.action.takeoff()
        await first(drone.telemetry.position(), lambda p: p.relative_altitude_m > alt_m - 0.6, 90.0, f"{alt_m:g} m")
        await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, 30.0, "Hold after the take-off")
        out["t"]["took_off"] = await _sim_time_s(drone)
        log.append("takeoff")

        # the hover: hover_s of sim time at the take-off altitude
        t_end = out["t"]["took_off"] + hover_s
        while await _sim_time_s(drone) < t_end:
            await asyncio.sleep(0.2)
        out["t"]["hovered"] = await _sim_time_s(drone)
        log.append("hover")

        # goto_location (DO_REPOSITION): north_m, east_m from home at the same altitude
        lat = home.latitude_deg + north_m / M_PER_DEG
        lon = home.longitude_deg + east_m / (M_PER_DEG * math.cos(math.radians(home.latitude_deg)))
        await drone.action.goto_location(lat, lon, home.absolute_altitude_m + alt_m, float("nan"))
        out["t"]["goto"] = await _sim_time_s(drone)
        await first(drone.telemetry.position_velocity_ned(), lambda p: math.hypot(
            p.position.north_m - north_m, p.position.east_m - east_m) < 1.0 and abs(p.position.down_m + alt_m) < 1.0
            and math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) < 0.3, 180.0, "the goto's arrival")
        out["t"]["arrived"] = await _sim_time_s(drone)
        await asyncio.sleep(3.0)
        out["t"]["held"] = await _sim_time_s(drone)
        out["held"] = await first(drone.telemetry.position_velocity_ned())
        out["mode_held"] = await first(drone.telemetry.flight_mode())
        log.append("goto_location")

        await drone.action.return_to_launch()
        assert await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH, 10.0)
        out["t"]["rtl"] = await _sim_time_s(drone)
        await first(drone.telemetry.in_air(), lambda a: not a, 240.0, "the touchdown")
        assert await first(drone.telemetry.armed(), lambda a: not a, 30.0, "the disarm") is False
        out["t"]["disarmed"] = await _sim_time_s(drone)
        log.append("rtl")
        watcher.cancel()
        return out
    finally:
        out["texts"] = texts
        drone._stop_mavsdk_server()


def _truth_rows(path):
    """``truth.csv`` as a dict of float arrays (the mode column as strings)."""
    import csv
    import numpy as np
    with open(path) as f:
        rows = list(csv.reader(f))
    cols = {}
    for i, name in enumerate(rows[0]):
        col = [r[i] for r in rows[1:]]
        try:
            cols[name] = np.array(col, dtype=float)
        except ValueError:
            cols[name] = np.array(col)
    return cols


def _attitude_error_deg(q1, q2):
    """The angle of the rotation between the attitudes ``q1`` and ``q2`` (arrays of shape (4, N))."""
    import numpy as np
    w = np.sum(q1 * q2, axis=0)
    v = (q1[0] * q2[1:] - q2[0] * q1[1:] - np.cross(q1[1:].T, q2[1:].T).T)
    return np.degrees(2.0 * np.arctan2(np.linalg.norm(v, axis=0), np.abs(w)))


@pytest.mark.slow
def test_mavsdk_flies_the_quadplane_on_its_estimate(tmp_path):
    """MAVSDK flies the quadplane on its state estimate (``--persona px4 --estimator on``, calm air,
    the vehicle file's sensor seed): MAVSDK's health reports the global and home positions once the
    filter has converged (after the GPS's first fix, 26-27 s), the arming is accepted, the take-off to
    15 m, 25 s of hover, a ``goto_location`` 60 m north and 20 m east (63 m, flown hovering at about
    3.7 m/s), a hold there, and a return to launch that lands and disarms.  The estimate is compared
    with the truth in ``truth.csv`` (its ``est_*`` columns are what the telemetry reports).

    Measured in five runs (46-47 s wall at 3x each, the shared 2-core VM): arming refused before the
    convergence (``PreArm: GPS 1: Bad fix``), accepted at the first try after it (27.1 s healthy,
    30.1 s armed); from the arming to the disarm the attitude estimate was 0.32-0.51 deg off the
    truth on average, 0.96-2.01 deg at most; the position estimate 1.31-1.54 m RMS (2.05-2.40 m at
    most) off horizontally and 1.34-1.35 m RMS (2.15-2.16 m at most) vertically: the receiver's
    correlated error, which the vehicle flies on (the truth hovered at 16.95 m for the 15 m asked,
    and drifted 1.56-2.40 m in the hover while the estimate moved 0.35-0.60 m).  The goto took
    19.6-19.8 s and held 0.10-0.17 m (estimate) and 1.64-2.05 m (truth) from its target, 0.55-0.58 m
    (truth) off its height; MAVSDK's position was within 0.04 m of the logged estimate; the return
    landed 0.50-0.89 m from home.  No crash, no QLAND but the return's own descent, no STATUSTEXT of
    the estimator's failsafes; the estimator failsafe's count (replayed from four of the logs)
    reached 0-2 of its 10 (at the touchdown).  The bounds below are about twice these figures (attitude
    5 deg, position 5 m, the truth at the goto and at home within 4 m, the hover's truth within 4 m of
    where it started).
    """
    import numpy as np
    need_client(HAVE_MAVSDK, "MAVSDK-Python", 'pip install mavsdk-grpc')
    real_autopilot_factory()
    alt, north, east, hover_s = 15.0, 60.0, 20.0, 25.0
    got, log, wall, code, err = px4_session(
        tmp_path, lambda port, grpc, log: estimator_flight_with_mavsdk(port, grpc, log, alt_m=alt, hover_s=hover_s,
                                                                       north_m=north, east_m=east),
        "hybrid_plane", 900, 500.0, options=("--estimator", "on"))
    tt = got["t"]
    d = _truth_rows(tmp_path / "truth.csv")
    t = d["t_s"]

    def span(a, b):
        return (t >= tt[a]) & (t <= tt[b])
    flying = span("armed", "disarmed")
    att = _attitude_error_deg(np.array([d[k][flying] for k in ("qw", "qx", "qy", "qz")]),
                              np.array([d[k][flying] for k in ("est_qw", "est_qx", "est_qy", "est_qz")]))
    err_h = np.hypot(d["est_north_m"] - d["north_m"], d["est_east_m"] - d["east_m"])
    err_v = np.abs(d["est_down_m"] - d["down_m"])
    hover = span("took_off", "hovered")
    hover_drift = np.hypot(d["north_m"][hover] - d["north_m"][hover][0], d["east_m"][hover] - d["east_m"][hover][0])
    hover_est = np.hypot(d["est_north_m"][hover] - d["est_north_m"][hover][0],
                         d["est_east_m"][hover] - d["est_east_m"][hover][0])
    held = span("arrived", "held")
    truth_held = np.array([d["north_m"][held].mean(), d["east_m"][held].mean(), d["down_m"][held].mean()])
    est_held = np.array([d["est_north_m"][held].mean(), d["est_east_m"][held].mean(), d["est_down_m"][held].mean()])
    miss_h = math.hypot(truth_held[0] - north, truth_held[1] - east)
    miss_est_h = math.hypot(est_held[0] - north, est_held[1] - east)
    at_held = int(np.argmin(np.abs(t - tt["held"])))
    mavsdk_held = got["held"].position
    telemetry_vs_log = math.hypot(mavsdk_held.north_m - d["est_north_m"][at_held],
                                  mavsdk_held.east_m - d["est_east_m"][at_held])
    landed_h = math.hypot(d["north_m"][-1], d["east_m"][-1])
    modes_before_rtl = set(d["mode"][span("armed", "rtl")])
    early, texts = got["texts"][:got["texts_before_arming"]], got["texts"][got["texts_before_arming"]:]
    print(f"\nMAVSDK, quadplane on its estimate: {', '.join(log)} in {wall:.0f} s wall at {SPEEDUP}x; sim times "
          + ", ".join(f"{k} {v:.1f}" for k, v in tt.items()) + f" s; arming before the convergence: "
          f"{got['early_arm']}, texts {early}; after it refused {got['arm_refused']} times")
    print(f"  estimate against the truth, armed: attitude mean {att.mean():.2f}, max {att.max():.2f} deg; horizontal "
          f"RMS {np.sqrt(np.mean(err_h[flying] ** 2)):.2f}, max {err_h[flying].max():.2f} m; vertical RMS "
          f"{np.sqrt(np.mean(err_v[flying] ** 2)):.2f}, max {err_v[flying].max():.2f} m")
    print(f"  hover {tt['hovered'] - tt['took_off']:.1f} s: the truth drifted {hover_drift.max():.2f} m (the estimate "
          f"{hover_est.max():.2f} m), height {-d['down_m'][hover].mean():.2f} m true, "
          f"{-d['est_down_m'][hover].mean():.2f} m estimated")
    print(f"  goto {math.hypot(north, east):.0f} m in {tt['arrived'] - tt['goto']:.1f} s: held {miss_h:.2f} m (truth), "
          f"{miss_est_h:.2f} m (estimate) from the target, {abs(truth_held[2] + alt):.2f} m (truth) off its height; "
          f"MAVSDK's position {telemetry_vs_log:.3f} m from the logged estimate")
    print(f"  RTL: landed {landed_h:.2f} m from home (truth), disarmed at {tt['disarmed']:.1f} s; modes before the "
          f"RTL {sorted(map(str, modes_before_rtl))}; crashed {d['crashed'].max():g}; texts {texts}")
    assert code == 0, err
    assert log == ["healthy", "takeoff", "hover", "goto_location", "rtl"], log
    # arming waits for the filter: refused before it converged, with ArduPilot's PreArm reason
    # (tried at 2.6-2.9 s of sim time; the GPS's first fix, and the convergence, come at 26 s)
    assert got["early_arm"] != "accepted" and tt["early_arm"] < 25.0, (got["early_arm"], tt)
    assert any(x.startswith("PreArm: ") for x in early), early
    # the estimate tracks the truth
    assert att.max() < 5.0 and att.mean() < 2.0
    assert err_h[flying].max() < 5.0 and err_v[flying].max() < 5.0
    assert np.all(d["est_converged"][flying] == 1) and np.all(d["est_aiding"][flying] == 1)
    # the hover held, the goto arrived, the return landed at home
    assert tt["hovered"] - tt["took_off"] >= hover_s
    assert hover_drift.max() < 4.0 and abs(-d["down_m"][hover].mean() - alt) < 4.0
    assert miss_est_h < 1.0 and miss_h < 4.0 and abs(truth_held[2] + alt) < 4.0
    assert got["mode_held"] == FlightMode.HOLD
    assert telemetry_vs_log < 0.5                      # MAVSDK's position is the estimate
    assert landed_h < 4.0
    # no crash, no estimator failsafe (its landing would be QLAND before the RTL) and no dead reckoning
    assert d["crashed"].max() == 0
    assert "QLAND" not in modes_before_rtl, modes_before_rtl
    assert not any(w in x.lower() for x in texts for w in ("ekf", "failsafe", "dead reckoning")), texts
