"""MAVSDK-Python's sensor and estimator telemetry against ``python -m sitl --persona px4``: ``imu``
(HIGHRES_IMU), ``scaled_imu``, ``raw_imu``, ``scaled_pressure``, ``altitude``, ``odometry`` and
``wind`` (WIND_COV), each subscribed to (after its ``set_rate_*`` where MAVSDK has one, which must
be accepted), with the vehicle at rest on the ground: the values checked against physics (gravity in
the body axes of the attitude MAVSDK reports, ISA pressure at the home altitude, the configured
wind) and against MAVSDK's own position and attitude telemetry.

One emulator a test: the quadplane with modelled sensors and the estimator on (the values noisy,
the wind the estimate's), and the tail-sitter (resting on its tail, body x up) with ideal sensors
(the values exact).  How MAVSDK maps each message: MAVSDK's ``telemetry_impl.cpp``.
"""
from __future__ import annotations

import asyncio
import math
import subprocess
import time

import pytest

from sitl.physics.atmosphere import isa
from tests.integration.conftest import need_client, real_autopilot_factory
from tests.integration.mav_helpers import free_tcp_port, free_udp_port, start_sitl, stop_sitl, wait_started
from tests.integration.test_mavsdk import HAVE_MAVSDK, first, run_guarded

if HAVE_MAVSDK:
    from mavsdk_grpc import System
    from mavsdk_grpc.telemetry import TelemetryError

# every MAVSDK System here starts its own mavsdk_server: its temporary files go to the test's folder
pytestmark = pytest.mark.usefixtures("mavsdk_server_tmpdir")

HOME_ALT_M = 584.0                 # the default home (ArduPilot's CMAC), m AMSL
G_MPS2 = 9.80665
WIND_NED_MPS = (3.0, -2.0, 0.0)    # --wind: the air's velocity, NED
SPEEDUP = "2"


def _rotate_to_body(q, v):
    """``R^T v``: the NED vector ``v`` in the body axes of the body->NED quaternion ``q`` (w, x, y, z)."""
    w, x, y, z = q
    r = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
         (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
         (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
    return tuple(sum(r[i][j] * v[i] for i in range(3)) for j in range(3))


async def _samples(gen, n: int, timeout: float, what: str):
    """The next ``n`` values of a telemetry stream (within a wall-clock timeout)."""
    out = []
    end = time.monotonic() + timeout
    while len(out) < n:
        try:
            out.append(await asyncio.wait_for(gen.__anext__(), max(end - time.monotonic(), 0.01)))
        except asyncio.TimeoutError:
            raise AssertionError(f"MAVSDK: {len(out)} of {n} {what} within {timeout:.0f} s") from None
    await gen.aclose()
    return out


async def read_telemetry(udp_port: int, grpc_port: int, hover: bool):
    """Connect, set the rates (each must be accepted) and collect a few values of every stream; with
    ``hover`` also of imu, odometry and altitude hovering at 10 m."""
    drone = System(port=grpc_port)
    out = {}
    try:
        await drone.connect(system_address=f"udpin://127.0.0.1:{udp_port}")
        await first(drone.core.connection_state(), lambda s: s.is_connected, 30.0)
        # at rest, positioned: with the estimator on, once its position is aided by the GPS
        await first(drone.telemetry.health(), lambda h: h.is_local_position_ok and h.is_global_position_ok,
                    120.0, "a local and global position")
        for name in ("imu", "scaled_imu", "raw_imu", "odometry", "altitude"):
            try:
                await getattr(drone.telemetry, "set_rate_" + name)(10.0)
            except TelemetryError as exc:          # DENIED, FAILED, TIMEOUT ...
                raise AssertionError(f"set_rate_{name}(10 Hz): {exc}") from None
            out["rate " + name] = "ok"
        for name in ("imu", "scaled_imu", "raw_imu", "scaled_pressure", "altitude", "odometry"):
            out[name] = await _samples(getattr(drone.telemetry, name)(), 5, 30.0, name)
        out["wind"] = await _samples(drone.telemetry.wind(), 2, 30.0, "wind (WIND_COV at 0.5 Hz)")
        out["quaternion"] = await first(drone.telemetry.attitude_quaternion())
        out["pv"] = await first(drone.telemetry.position_velocity_ned())
        out["position"] = await first(drone.telemetry.position())
        if hover:
            # then take off and hover at 10 m (Hold): the same streams in flight
            await drone.action.set_takeoff_altitude(10.0)
            await drone.action.arm()
            await drone.action.takeoff()
            await first(drone.telemetry.position(), lambda p: p.relative_altitude_m > 9.5, 90.0, "10 m")
            await first(drone.telemetry.position_velocity_ned(), lambda p: math.hypot(
                p.velocity.north_m_s, p.velocity.east_m_s, p.velocity.down_m_s) < 0.1, 60.0, "a steady hover")
            await asyncio.sleep(3.0)          # 6 s of sim time: the take-off's overshoot settled
            for name in ("imu", "odometry", "altitude"):
                out["hover " + name] = await _samples(getattr(drone.telemetry, name)(), 5, 30.0, name)
            out["hover quaternion"] = await first(drone.telemetry.attitude_quaternion())
            out["hover pv"] = await first(drone.telemetry.position_velocity_ned())
            out["hover position"] = await first(drone.telemetry.position())
        return out
    finally:
        drone._stop_mavsdk_server()


def _run(tmp_path, vehicle: str, *options, hover: bool = False, wind=WIND_NED_MPS):
    need_client(HAVE_MAVSDK, "MAVSDK-Python", 'pip install mavsdk-grpc')
    real_autopilot_factory()
    port, grpc_port = free_udp_port(), free_tcp_port()
    proc = start_sitl("--vehicle", vehicle, "--persona", "px4", "--speedup", SPEEDUP, "--no-logs",
                      "--duration", "900", "--wind", ",".join(f"{w:g}" for w in wind), *options,
                      "--out", f"udp:127.0.0.1:{port}", controller=None)
    try:
        wait_started(proc)
        got = run_guarded(read_telemetry(port, grpc_port, hover), 300.0, [])
    finally:
        subprocess.run(["pkill", "-f", f"mavsdk_server -p {grpc_port}"], check=False)
        code, _, err = stop_sitl(proc)
    assert code == 0, err
    return got


def _check_common(got, accel_tol: float, gyro_tol: float):
    """What holds for any vehicle at rest: gravity in the body axes, no rotation, units, timestamps."""
    q = got["quaternion"]
    f_expect = _rotate_to_body((q.w, q.x, q.y, q.z), (0.0, 0.0, -G_MPS2))      # specific force at rest
    mean = lambda xs: sum(xs) / len(xs)                                           # noqa: E731
    for name, scale in (("imu", 1.0), ("scaled_imu", 9.81 / G_MPS2)):           # MAVSDK: mG * 9.81e-3
        s = got[name]
        acc = [mean([getattr(i.acceleration_frd, a) for i in s]) for a in ("forward_m_s2", "right_m_s2", "down_m_s2")]
        for a, e in zip(acc, f_expect):
            assert a == pytest.approx(e * scale, abs=accel_tol), (name, acc, f_expect)
        gyro = [mean([getattr(i.angular_velocity_frd, a) for i in s]) for a in ("forward_rad_s", "right_rad_s", "down_rad_s")]
        assert max(map(abs, gyro)) < gyro_tol, (name, gyro)
        mag = mean([math.sqrt(i.magnetic_field_frd.forward_gauss ** 2 + i.magnetic_field_frd.right_gauss ** 2
                              + i.magnetic_field_frd.down_gauss ** 2) for i in s])
        assert mag == pytest.approx(0.573, abs=0.02), (name, mag)           # the vehicle files' 57 300 nT field
        assert all(5.0 < i.temperature_degc < 20.0 for i in s), (name, [i.temperature_degc for i in s])
        ts = [i.timestamp_us for i in s]
        assert ts == sorted(ts) and ts[-1] > ts[0] > 0, (name, ts)
    # RAW_IMU travels in mG, mrad/s and mGauss (ArduPilot's units; MAVSDK passes a raw message's numbers on)
    raw = got["raw_imu"]
    racc = [mean([getattr(i.acceleration_frd, a) for i in raw]) for a in ("forward_m_s2", "right_m_s2", "down_m_s2")]
    for a, e in zip(racc, f_expect):
        assert a == pytest.approx(e / G_MPS2 * 1000.0, abs=accel_tol / G_MPS2 * 1000.0 + 1.0), (racc, f_expect)
    assert all(5.0 < i.temperature_degc < 20.0 for i in raw)
    # the same clock: every timestamp is sim time since boot, within a few seconds of each other
    t = [got[n][-1].timestamp_us for n in ("imu", "scaled_imu", "raw_imu", "scaled_pressure")]
    t += [got["altitude"][-1].timestamp_us, got["odometry"][-1].time_usec]
    assert max(t) - min(t) < 10e6, t


def _check_position(got, rest_alt_tol: float, pos_tol: float, heading_tol_deg: float = 2.0):
    """ALTITUDE, ODOMETRY and SCALED_PRESSURE against MAVSDK's position telemetry and ISA
    (``heading_tol_deg``: how far ODOMETRY's attitude may have turned from the one MAVSDK reported,
    read seconds apart; the tilt within 2 deg)."""
    pos, pv, q = got["position"], got["pv"], got["quaternion"]
    for a in got["altitude"]:
        assert a.altitude_amsl_m == pytest.approx(pos.absolute_altitude_m, abs=rest_alt_tol)
        assert a.altitude_relative_m == pytest.approx(pos.relative_altitude_m, abs=rest_alt_tol)
        assert a.altitude_local_m == pytest.approx(-pv.position.down_m, abs=rest_alt_tol)
        assert a.altitude_monotonic_m == pytest.approx(a.altitude_amsl_m, abs=1e-3)
        assert a.bottom_clearance_m == pytest.approx(a.altitude_relative_m, abs=1e-3)   # flat ground at home
    for o in got["odometry"]:
        # position from home, NED; velocity and rates in the body axes: at rest all about zero
        assert o.position_body.x_m == pytest.approx(pv.position.north_m, abs=pos_tol)
        assert o.position_body.y_m == pytest.approx(pv.position.east_m, abs=pos_tol)
        assert o.position_body.z_m == pytest.approx(pv.position.down_m, abs=pos_tol)
        assert math.hypot(o.velocity_body.x_m_s, o.velocity_body.y_m_s, o.velocity_body.z_m_s) < 0.3
        w = o.angular_velocity_body
        assert max(abs(w.roll_rad_s), abs(w.pitch_rad_s), abs(w.yaw_rad_s)) < 0.05
        dot = abs(o.q.w * q.w + o.q.x * q.x + o.q.y * q.y + o.q.z * q.z)
        assert dot > math.cos(math.radians(heading_tol_deg) / 2.0), (o.q, q)  # the attitude MAVSDK reports
        d_o, d_q = _rotate_to_body((o.q.w, o.q.x, o.q.y, o.q.z), (0, 0, 1)), _rotate_to_body((q.w, q.x, q.y, q.z), (0, 0, 1))
        assert sum(a * b for a, b in zip(d_o, d_q)) > math.cos(math.radians(2.0)), (o.q, q)   # its tilt
        assert math.isnan(o.pose_covariance.covariance_matrix[0])             # unknown, as the message says
    # the barometer: ISA at the vehicle's altitude (the sensors' drift and noise are a few Pa)
    _, temp_K, p_Pa, _ = isa(pos.absolute_altitude_m, 0.0)
    for s in got["scaled_pressure"]:
        assert s.absolute_pressure_hpa == pytest.approx(p_Pa / 100.0, abs=0.5), (s, p_Pa)
        assert s.temperature_deg == pytest.approx(temp_K - 273.15, abs=0.6)
        assert abs(s.differential_pressure_hpa) < 0.2                         # the wind on the pitot, at rest
        assert s.timestamp_us > 0


def test_mavsdk_sensor_telemetry_ideal_tailsitter(tmp_path):
    """Ideal sensors, the tail-sitter on its tail: MAVSDK's imu and scaled_imu read +1 g along body x
    (up), raw_imu 1000 mG; the true wind in ``wind``, exactly; then hovering at 10 m, imu, odometry
    and altitude in flight."""
    got = _run(tmp_path, "hybrid_quadrotor", "--sensors", "ideal", hover=True)
    q = got["quaternion"]
    assert _rotate_to_body((q.w, q.x, q.y, q.z), (0, 0, -1))[0] > 0.99       # body x is up: resting on its tail
    _check_common(got, accel_tol=0.02, gyro_tol=1e-3)
    assert got["imu"][0].acceleration_frd.forward_m_s2 == pytest.approx(G_MPS2, abs=1e-3)
    assert got["raw_imu"][0].acceleration_frd.forward_m_s2 == pytest.approx(1000.0, abs=1.0)
    _check_position(got, rest_alt_tol=0.05, pos_tol=0.05)
    for w in got["wind"]:
        assert (w.wind_x_ned_m_s, w.wind_y_ned_m_s, w.wind_z_ned_m_s) == pytest.approx(WIND_NED_MPS, abs=1e-3)
        assert w.horizontal_wind_speed_accuracy_m_s == 0.0
        assert w.wind_altitude_msl_m == pytest.approx(got["position"].absolute_altitude_m, abs=0.05)
    # hovering at 10 m in the wind: the thrust's specific force is gravity's opposite in the attitude
    # MAVSDK reports (the vehicle holds still), the odometry where MAVSDK's position says
    q = got["hover quaternion"]
    f_expect = _rotate_to_body((q.w, q.x, q.y, q.z), (0.0, 0.0, -G_MPS2))
    hi = got["hover imu"]
    for i in hi:
        f = (i.acceleration_frd.forward_m_s2, i.acceleration_frd.right_m_s2, i.acceleration_frd.down_m_s2)
        assert f == pytest.approx(f_expect, abs=0.2), (f, f_expect)         # tilted into the wind, body x up
        assert math.sqrt(sum(a * a for a in f)) == pytest.approx(G_MPS2, abs=0.05)
        w = i.angular_velocity_frd
        assert max(abs(w.forward_rad_s), abs(w.right_rad_s), abs(w.down_rad_s)) < 0.05
    pv = got["hover pv"]
    for o in got["hover odometry"]:
        assert (o.position_body.x_m, o.position_body.y_m, o.position_body.z_m) == pytest.approx(
            (pv.position.north_m, pv.position.east_m, pv.position.down_m), abs=0.3)
        assert o.position_body.z_m == pytest.approx(-10.0, abs=0.7)
        assert math.hypot(o.velocity_body.x_m_s, o.velocity_body.y_m_s, o.velocity_body.z_m_s) < 0.3
    for a in got["hover altitude"]:
        assert a.altitude_relative_m == pytest.approx(got["hover position"].relative_altitude_m, abs=0.3)
        assert a.altitude_amsl_m == pytest.approx(got["hover position"].absolute_altitude_m, abs=0.3)
    print(f"\nMAVSDK, ideal tail-sitter hovering: imu {got['hover imu'][0].acceleration_frd}, "
          f"odometry z {got['hover odometry'][0].position_body.z_m:.2f} m")
    print(f"\nMAVSDK, ideal tail-sitter: imu {got['imu'][0].acceleration_frd}, temperature "
          f"{got['imu'][0].temperature_degc:.2f} degC; scaled_pressure {got['scaled_pressure'][0].absolute_pressure_hpa:.3f} "
          f"hPa; wind {got['wind'][0]}")


def test_mavsdk_sensor_and_estimator_telemetry_modelled_quadplane(tmp_path):
    """Modelled sensors and the estimator, the quadplane on its wheels in the wind (which turns it
    slowly on its gear): MAVSDK's imu and scaled_imu read -1 g along body z (within the noise) in the
    attitude MAVSDK reports (the estimate's), the odometry is the estimate MAVSDK's position shows,
    and ``wind`` the estimated wind, held on the ground where the alignment put it, with an accuracy
    that covers the true wind."""
    got = _run(tmp_path, "hybrid_plane", "--estimator", "on")
    q = got["quaternion"]
    assert _rotate_to_body((q.w, q.x, q.y, q.z), (0, 0, -1))[2] < -0.99      # about level
    _check_common(got, accel_tol=0.15, gyro_tol=0.02)
    assert got["imu"][0].acceleration_frd.down_m_s2 == pytest.approx(-G_MPS2, abs=0.5)
    # (the wind turns the quadplane on its gear, 0.6 deg/s: ODOMETRY's heading is read seconds later)
    _check_position(got, rest_alt_tol=0.5, pos_tol=0.5, heading_tol_deg=10.0)
    true_h = math.hypot(WIND_NED_MPS[0], WIND_NED_MPS[1])
    for w in got["wind"]:
        acc = w.horizontal_wind_speed_accuracy_m_s
        assert 0.0 < acc < 20.0 and math.isnan(w.vertical_wind_speed_accuracy_m_s)
        err = math.hypot(w.wind_x_ned_m_s - WIND_NED_MPS[0], w.wind_y_ned_m_s - WIND_NED_MPS[1])
        assert err <= 3.0 * acc, (w, true_h)
        assert w.horizontal_variability_stddev_m_s == pytest.approx(acc * acc, rel=1e-3)
    print(f"\nMAVSDK, modelled quadplane with the estimator: imu {got['imu'][0].acceleration_frd}; "
          f"wind estimate ({got['wind'][-1].wind_x_ned_m_s:.2f}, {got['wind'][-1].wind_y_ned_m_s:.2f}) m/s, "
          f"accuracy {got['wind'][-1].horizontal_wind_speed_accuracy_m_s:.2f} m/s (true {true_h:.2f} m/s)")
