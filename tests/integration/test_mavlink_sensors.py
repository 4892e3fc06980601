"""``python -m sitl --sensors modelled|ideal`` over loopback UDP: the raw-sensor telemetry (RAW_IMU,
SCALED_IMU, SCALED_PRESSURE, VIBRATION, HIGHRES_IMU) and GPS_RAW_INT from the sensor models, or from
the truth."""
from __future__ import annotations

import math
import statistics
import time

import pytest

from sitl.physics.atmosphere import isa
from tests.integration.mav_helpers import Client, free_udp_port, mavlink, start_sitl, stop_sitl, wait_started

RAW = ("RAW_IMU", "SCALED_IMU", "SCALED_PRESSURE", "VIBRATION", "HIGHRES_IMU", "GPS_RAW_INT")
SPEEDUP = 10.0
#: the default home altitude (ArduPilot's CMAC) and the tail-sitter's resting height of its centre of gravity
HOME_ALT_M = 584.0


def _fly(sensors: str, wall_s: float, until=None):
    """Run the emulator (the test's fake autopilot: the vehicle stays at rest on the ground) and collect
    the raw-sensor messages for ``wall_s`` seconds of wall time (after ``until(msgs)`` is true, if given)."""
    port = free_udp_port()
    client = Client(port)
    rates = [a for n in ("RAW_IMU", "SCALED_IMU", "SCALED_PRESSURE", "VIBRATION", "HIGHRES_IMU") for a in ("--rate", f"{n}=10")]
    proc = start_sitl("--vehicle", "hybrid_quadrotor", "--sensors", sensors, "--speedup", SPEEDUP, "--no-logs",
                      "--duration", "600", "--rate", "GPS_RAW_INT=5", *rates, port=port)
    got = {n: [] for n in RAW}
    try:
        wait_started(proc)
        client.wait_heartbeat(30.0)
        end = math.inf if until is not None else time.monotonic() + wall_s
        deadline = time.monotonic() + 60.0
        while time.monotonic() < end:
            m = client.recv(0.1)
            if m is not None and m.get_type() in got:
                got[m.get_type()].append(m)
            if until is not None and until(got):
                until = None
                end = time.monotonic() + wall_s
            assert time.monotonic() < deadline, {k: len(v) for k, v in got.items()}
    finally:
        code, _, err = stop_sitl(proc)
        client.close()
    assert code == 0, err
    return got


def _fixed(got):
    return any(g.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX for g in got["GPS_RAW_INT"])


def _isa_hpa(rest_down_m):
    _, temp, pres, _ = isa(HOME_ALT_M - rest_down_m, 0.0)
    return pres / 100.0, temp


@pytest.fixture(scope="module")
def rest_down_m():
    from sitl.physics.vehicle import load_vehicle
    return float(load_vehicle("hybrid_quadrotor").resting_state()[2])


def test_modelled_sensors_reach_the_ground_station(rest_down_m):
    got = _fly("modelled", 2.0, until=_fixed)
    for name in RAW:
        assert len(got[name]) >= 5, (name, len(got[name]))
    # the tail-sitter on its tail: body x up reads +1 g (the specific force), the others about 0
    imu = [m for m in got["SCALED_IMU"]]
    x = [m.xacc for m in imu]
    assert statistics.mean(x) == pytest.approx(1000.0, abs=30.0), x[:10]
    assert abs(statistics.mean(m.yacc for m in imu)) < 30 and abs(statistics.mean(m.zacc for m in imu)) < 30
    assert len({(m.xacc, m.yacc, m.zacc) for m in imu}) > 1                      # noise: not the truth
    raw = got["RAW_IMU"]
    assert statistics.mean(m.xacc for m in raw) == pytest.approx(1000.0, abs=30.0)
    mag = math.sqrt(statistics.mean(m.xmag ** 2 + m.ymag ** 2 + m.zmag ** 2 for m in imu))
    assert mag == pytest.approx(573.0, abs=10.0)                                  # 57 300 nT = 573 mGauss
    # the barometer: ISA at the home altitude (drift 5 Pa and noise 1.5 Pa, one sigma)
    p_hpa, temp_K = _isa_hpa(rest_down_m)
    sp = got["SCALED_PRESSURE"]
    assert statistics.mean(m.press_abs for m in sp) == pytest.approx(p_hpa, abs=0.25)
    assert {m.temperature for m in sp} == {round((temp_K - 273.15) * 100)}
    # the IMU's temperature is the air's (the barometer's reading), MAVLink's 0 ("not provided") never
    assert {m.temperature for m in imu} == {m.temperature for m in raw} == {round((temp_K - 273.15) * 100)}
    # HIGHRES_IMU: the same readings in SI units, every field marked updated
    hi = got["HIGHRES_IMU"]
    assert statistics.mean(m.xacc for m in hi) == pytest.approx(9.80665, abs=0.3)
    assert len({m.xacc for m in hi}) > 1 and {m.fields_updated for m in hi} == {0x1FFF}
    assert math.sqrt(statistics.mean(m.xmag ** 2 + m.ymag ** 2 + m.zmag ** 2 for m in hi)) == pytest.approx(0.573, abs=0.01)
    assert statistics.mean(m.abs_pressure for m in hi) == pytest.approx(p_hpa, abs=0.25)
    assert statistics.mean(m.pressure_alt for m in hi) == pytest.approx(HOME_ALT_M - rest_down_m, abs=3.0)
    vib = got["VIBRATION"][-1]                                                    # rotors stopped
    assert max(vib.vibration_x, vib.vibration_y, vib.vibration_z) < 0.2 and vib.clipping_0 == 0
    # the GPS: no fix during its cold start, then a 3-D fix with the model's error (metres, not zero)
    gps = got["GPS_RAW_INT"]
    assert gps[0].fix_type in (0, 1) and gps[0].lat == 0
    fixed = [g for g in gps if g.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX]
    assert len(fixed) >= 5 and all(g.satellites_visible == 12 for g in fixed)
    assert {(g.eph, g.epv) for g in fixed} == {(106, 150)}
    lat0, lon0 = -35.363261, 149.165230
    err = [math.hypot((g.lat * 1e-7 - lat0) * 111_320.0, (g.lon * 1e-7 - lon0) * 111_320.0
                      * math.cos(math.radians(lat0))) for g in fixed]
    up = [g.alt / 1000.0 - (HOME_ALT_M - rest_down_m) for g in fixed]
    assert 0.2 < max(err) < 15.0 and max(abs(u) for u in up) < 20.0, (err, up)
    assert len({(g.lat, g.lon, g.alt) for g in fixed}) > 1


def test_ideal_sensors_report_the_truth(rest_down_m):
    got = _fly("ideal", 1.5)
    for name in RAW:
        assert len(got[name]) >= 5, (name, len(got[name]))
    for name in ("RAW_IMU", "SCALED_IMU"):
        assert {(m.xacc, m.yacc, m.zacc) for m in got[name]} == {(1000, 0, 0)}, name       # scatter 0
        assert {(m.xgyro, m.ygyro, m.zgyro) for m in got[name]} == {(0, 0, 0)}, name
    p_hpa, _ = _isa_hpa(rest_down_m)
    assert {round(m.press_abs, 3) for m in got["SCALED_PRESSURE"]} == {round(p_hpa, 3)}
    hi = got["HIGHRES_IMU"]
    assert all(m.xacc == pytest.approx(9.80665, abs=1e-4) and abs(m.yacc) < 1e-4 and abs(m.zacc) < 1e-4 for m in hi)
    assert all(m.pressure_alt == pytest.approx(HOME_ALT_M - rest_down_m, abs=0.01) for m in hi)
    assert {(m.vibration_x, m.vibration_y, m.vibration_z) for m in got["VIBRATION"]} == {(0.0, 0.0, 0.0)}
    gps = got["GPS_RAW_INT"]
    assert {g.fix_type for g in gps} == {mavlink.GPS_FIX_TYPE_3D_FIX} and len({(g.lat, g.lon) for g in gps}) == 1
