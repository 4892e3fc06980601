"""SIM_* fault parameters over MAVLink: ``python -m sitl --sensors modelled`` with the real autopilot on
loopback UDP, a pymavlink client. PARAM_SET SIM_GPS_DISABLE reaches the GPS model (GPS_RAW_INT loses
its fix, and gets it back); a hostile value (NaN, inf, out of range) is refused with a STATUSTEXT
and a PARAM_ERROR and the current value, and the loop runs on; both personas list the SIM_* names
(the PX4 persona's INT32 values bytewise); a ``--params`` file may set them too."""
from __future__ import annotations

import math
import struct
import subprocess
import time

import pytest

from autopilot.parameters import PARAMS, SIM_PARAMS
from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import PY, ROOT, Client, free_udp_port, mavlink, start_sitl, stop_sitl, \
    wait_started

SPEEDUP = 10.0


def _f32_of_int(v):
    return struct.unpack("<f", struct.pack("<i", v))[0]


def _int_of_f32(f):
    return struct.unpack("<i", struct.pack("<f", f))[0]


def _set(c, name, value, ptype=mavlink.MAV_PARAM_TYPE_REAL32, timeout=2.0):
    """PARAM_SET -> (PARAM_VALUEs of ``name``, PARAM_ERRORs, STATUSTEXTs) seen within ``timeout``."""
    c.drain()
    c.m.mav.param_set_send(1, 1, name.encode(), value, ptype)
    pv, err, texts = [], [], []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv(0.05)
        if m is None:
            continue
        t = m.get_type()
        if t == "PARAM_VALUE" and m.param_id == name:
            pv.append(m)
            end = min(end, time.monotonic() + 0.2)
        elif t == "PARAM_ERROR":
            err.append(m)
        elif t == "STATUSTEXT":
            s = c.statustext(m)
            if s is not None:
                texts.append(s)
    return pv, err, texts


def _wait_gps(c, cond, timeout=20.0):
    return c.wait("GPS_RAW_INT", timeout, cond)


@pytest.fixture
def sitl(request):
    real_autopilot_factory()
    persona = getattr(request, "param", "ardupilot")
    port = free_udp_port()
    client = Client(port)
    proc = start_sitl("--vehicle", "hybrid_quadrotor", "--sensors", "modelled", "--persona", persona,
                      "--speedup", SPEEDUP, "--no-logs", "--duration", "900", "--rate", "GPS_RAW_INT=5",
                      port=port, controller=None)
    try:
        wait_started(proc)
        client.wait_heartbeat(30.0)
        yield client
    finally:
        code, _, err = stop_sitl(proc)
        client.close()
        assert code == 0, err


def test_sim_gps_disable_over_mavlink_reaches_the_gps(sitl):
    c = sitl
    # the receiver's cold start (26 s of sim time), then a 3-D fix
    g = _wait_gps(c, lambda m: m.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX, 30.0)
    assert g is not None and g.satellites_visible > 0
    c.m.mav.param_request_read_send(1, 1, b"SIM_GPS_DISABLE", -1)
    m = c.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "SIM_GPS_DISABLE")
    assert m is not None and m.param_value == 0.0 and m.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert m.param_count == len(PARAMS) + len(SIM_PARAMS)
    pv, err, _ = _set(c, "SIM_GPS_DISABLE", 1.0)
    assert pv and pv[-1].param_value == 1.0 and not err
    g = _wait_gps(c, lambda m: m.fix_type <= mavlink.GPS_FIX_TYPE_NO_FIX, 5.0)
    assert g is not None and g.satellites_visible == 0
    pv, err, _ = _set(c, "SIM_GPS_DISABLE", 0.0)
    assert pv and pv[-1].param_value == 0.0
    assert _wait_gps(c, lambda m: m.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX, 5.0) is not None


def test_a_hostile_sim_value_is_refused_and_the_loop_runs_on(sitl):
    c = sitl
    for name, value, why in (("SIM_GPS_GLITCH_X", math.nan, "finite"), ("SIM_GPS_GLITCH_X", math.inf, "finite"),
                             ("SIM_GPS_GLITCH_X", 5.0, "outside -1..1"), ("SIM_GPS_DISABLE", 7.0, "outside 0..1"),
                             ("SIM_GPS_DISABLE", 0.5, "not a whole number"), ("SIM_GYR1_BIAS_X", -math.inf, "finite")):
        pv, err, texts = _set(c, name, value)
        assert pv and pv[-1].param_value == 0.0, (name, value)            # the value in force: unchanged
        assert err and err[-1].error == mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, (name, value)
        assert any(why in t for t in texts), (name, value, texts)
    # the loop runs on: heartbeats and the GPS's stream still come
    t0 = c.wait_heartbeat(3.0)
    assert t0 is not None
    assert c.wait("GPS_RAW_INT", 3.0) is not None
    pv, err, _ = _set(c, "SIM_GPS_GLITCH_X", 1e-4)
    assert pv and pv[-1].param_value == pytest.approx(1e-4) and not err


def test_a_failed_magnetometer_or_barometer_is_unhealthy_in_sys_status(sitl):
    c = sitl
    mag, baro = mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG, mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    s = c.wait("SYS_STATUS", 5.0)
    assert s is not None and s.onboard_control_sensors_health & mag and s.onboard_control_sensors_health & baro
    for name, bit in (("SIM_MAG1_FAIL", mag), ("SIM_BARO_DISABLE", baro)):
        pv, err, _ = _set(c, name, 1.0)
        assert pv and pv[-1].param_value == 1.0 and not err
        assert c.wait("SYS_STATUS", 5.0, lambda m: not m.onboard_control_sensors_health & bit) is not None, name
        assert c.wait("RAW_IMU", 3.0) is not None              # the rest of the telemetry goes on
        _set(c, name, 0.0)
        assert c.wait("SYS_STATUS", 5.0, lambda m: m.onboard_control_sensors_health & bit) is not None, name


@pytest.mark.parametrize("sitl", ["px4"], indirect=True)
def test_the_px4_persona_lists_and_sets_the_sim_parameters_bytewise(sitl):
    c = sitl
    c.m.mav.param_request_read_send(1, 1, b"SIM_MAG1_FAIL", -1)
    m = c.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "SIM_MAG1_FAIL")
    assert m is not None and m.param_type == mavlink.MAV_PARAM_TYPE_INT32 and _int_of_f32(m.param_value) == 0
    pv, err, _ = _set(c, "SIM_MAG1_FAIL", _f32_of_int(1), mavlink.MAV_PARAM_TYPE_INT32)
    assert pv and _int_of_f32(pv[-1].param_value) == 1
    pv, _, texts = _set(c, "SIM_GPS_NOISE", 2.0)
    assert pv and pv[-1].param_value == 2.0


def test_a_params_file_may_set_sim_parameters(tmp_path):
    """``--params FILE`` with SIM_* entries (as ArduPilot SITL's defaults files): the core's applied at
    start, the SIM_* ones written to the sensors' faults when the loop starts; a bad SIM_* value is
    one line naming the file's line; without modelled sensors they are refused."""
    real_autopilot_factory()
    good = tmp_path / "faults.parm"
    good.write_text("WPNAV_SPEED 10.5\nSIM_GPS_DISABLE 1\nSIM_GPS_NOISE 2.5\n")
    port = free_udp_port()
    c = Client(port)
    proc = start_sitl("--vehicle", "hybrid_quadrotor", "--sensors", "modelled", "--params", good,
                      "--speedup", SPEEDUP, "--no-logs", "--duration", "900", "--rate", "GPS_RAW_INT=5",
                      port=port, controller=None)
    try:
        wait_started(proc)
        c.wait_heartbeat(30.0)
        for name, want in (("SIM_GPS_DISABLE", 1.0), ("SIM_GPS_NOISE", 2.5), ("WPNAV_SPEED", 10.5)):
            c.m.mav.param_request_read_send(1, 1, name.encode(), -1)
            m = c.wait("PARAM_VALUE", 3.0, lambda m, n=name: m.param_id == n)
            assert m is not None and m.param_value == pytest.approx(want), name
        # past the receiver's cold start (26 s of sim time): still no fix, the GPS is disabled
        end = time.monotonic() + 40.0 / SPEEDUP
        fixes = []
        while time.monotonic() < end:
            m = c.recv(0.1)
            if m is not None and m.get_type() == "GPS_RAW_INT":
                fixes.append(m.fix_type)
        assert fixes and max(fixes) <= mavlink.GPS_FIX_TYPE_NO_FIX
    finally:
        code, _, err = stop_sitl(proc)
        c.close()
    assert code == 0, err

    def run(*args):
        return subprocess.run([PY, "-m", "sitl", "--no-logs", "--duration", "0.1", "--speedup", "0", "--out", "none",
                               *map(str, args)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    bad = tmp_path / "bad.parm"
    bad.write_text("WPNAV_SPEED 10.5\nSIM_GPS_GLITCH_X nan\n")
    for args, message in ((["--sensors", "modelled", "--params", bad],
                           "bad.parm:2: SIM_GPS_GLITCH_X: value must be finite"),
                          (["--params", good], "SIM_GPS_DISABLE, SIM_GPS_NOISE: the simulation's fault parameters "
                                               "need the modelled sensors")):
        out = run(*args)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: --params"), out.stderr
        assert message in lines[0], out.stderr
