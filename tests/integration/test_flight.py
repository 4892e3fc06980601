"""Closed-loop flights with the real autopilot: ``python -m sitl`` and the gcs_scripts as subprocesses.

Arm, take off, go to a point (by DO_REPOSITION, SET_POSITION_TARGET_LOCAL_NED and _GLOBAL_INT), land;
the vehicle must end within 1 m of the target and the tlog must hold the flight.  Skipped while
``autopilot.core`` is absent.
"""
from __future__ import annotations

import math
import subprocess

import pytest

from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import (GCS, PY, Beats, Client, free_udp_port, mavlink, mavutil, start_sitl, stop_sitl,
                                           wait_started)

SPEEDUP = "10"
NAN = float("nan")


@pytest.fixture(autouse=True)
def _needs_the_real_autopilot():
    real_autopilot_factory()


def final_truth(log_dir):
    lines = (log_dir / "truth.csv").read_text().splitlines()
    header = lines[0].split(",")
    return dict(zip(header, lines[-1].split(",")))


def tlog_summary(path):
    m = mavutil.mavlink_connection(str(path))
    out = {"max_rel_alt": -1e9, "modes": [], "gcs_types": set(), "armed_seen": False, "last_armed": None}
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        t = msg.get_type()
        if msg.get_srcSystem() != 1:
            out["gcs_types"].add(t)
            continue
        if t == "GLOBAL_POSITION_INT":
            out["max_rel_alt"] = max(out["max_rel_alt"], msg.relative_alt / 1000.0)
        elif t == "HEARTBEAT":
            name = mavutil.mode_string_v10(msg)
            if not out["modes"] or out["modes"][-1] != name:
                out["modes"].append(name)
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            out["armed_seen"] |= armed
            out["last_armed"] = armed
    return out


def fly(tmp_path, vehicle, method, north, east, alt=10.0, timeout=200):
    port = free_udp_port()
    proc = start_sitl("--vehicle", vehicle, "--speedup", SPEEDUP, "--log-dir", tmp_path, "--duration", "400",
                      "--out", "none", "--listen", f"udp:127.0.0.1:{port}", controller=None)
    try:
        wait_started(proc)
        res = subprocess.run([PY, str(GCS / "takeoff_goto_land.py"), "--connect", f"udpout:127.0.0.1:{port}",
                              "--alt", str(alt), "--north", str(north), "--east", str(east), "--method", method,
                              "--timeout", "90"], capture_output=True, text=True, timeout=timeout)
    finally:
        code, out, err = stop_sitl(proc)
    assert code == 0, err
    assert res.returncode == 0, res.stdout + res.stderr
    row = final_truth(tmp_path)
    err_m = math.hypot(float(row["north_m"]) - north, float(row["east_m"]) - east)
    assert err_m < 1.0, f"landed {err_m:.2f} m from the target"
    assert row["armed"] == "0" and row["crashed"] == "0" and float(row["down_m"]) > -0.5
    s = tlog_summary(tmp_path / "flight.tlog")
    assert s["max_rel_alt"] > alt - 1.0 and s["armed_seen"] and s["last_armed"] is False
    assert "GUIDED" in s["modes"] and "QLAND" in s["modes"]
    assert {"COMMAND_LONG", "HEARTBEAT"} <= s["gcs_types"]
    return res, s


def test_takeoff_reposition_land_quadrotor(tmp_path):
    res, s = fly(tmp_path, "hybrid_quadrotor", "reposition", 18.0, -6.0)
    assert "COMMAND_INT" in s["gcs_types"]


def test_takeoff_goto_local_ned_land_quadrotor(tmp_path):
    res, s = fly(tmp_path, "hybrid_quadrotor", "local", -12.0, 9.0)
    assert "SET_POSITION_TARGET_LOCAL_NED" in s["gcs_types"]


def test_takeoff_goto_global_int_land_quadrotor(tmp_path):
    res, s = fly(tmp_path, "hybrid_quadrotor", "global", 10.0, 14.0, alt=12.0)
    assert "SET_POSITION_TARGET_GLOBAL_INT" in s["gcs_types"]


def test_takeoff_goto_global_int_land_quadplane(tmp_path):
    res, s = fly(tmp_path, "hybrid_plane", "global", 15.0, -8.0)
    assert "SET_POSITION_TARGET_GLOBAL_INT" in s["gcs_types"]


def test_goto_local_and_goto_global_scripts_in_flight(tmp_path):
    """The two setpoint scripts one after the other, while a ground station (the test) arms, climbs and lands."""
    out_port, listen_port = free_udp_port(), free_udp_port()
    client = Client(out_port)
    proc = start_sitl("--vehicle", "hybrid_quadrotor", "--speedup", SPEEDUP, "--log-dir", tmp_path,
                      "--duration", "400", "--out", f"udp:127.0.0.1:{out_port}",
                      "--listen", f"udp:127.0.0.1:{listen_port}", controller=None)
    try:
        wait_started(proc)
        client.wait_heartbeat(30.0)
        assert client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == 0
        assert client.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 8.0)[0].result == 0
        assert client.wait("GLOBAL_POSITION_INT", 60.0, lambda m: m.relative_alt > 7500) is not None
        link = f"udpout:127.0.0.1:{listen_port}"
        # the test's ground station stays connected while the scripts fly (its HEARTBEATs keep the GCS
        # failsafe quiet in the second between two scripts, however slowly the next one starts)
        beats = Beats(client.m)
        r1 = subprocess.run([PY, str(GCS / "goto_local.py"), "--connect", link, "--north", "12", "--east", "-4",
                             "--alt", "9", "--timeout", "90"], capture_output=True, text=True, timeout=150)
        assert r1.returncode == 0, r1.stdout + r1.stderr
        assert "arrived" in r1.stdout
        r2 = subprocess.run([PY, str(GCS / "goto_global.py"), "--connect", link, "--north", "-5", "--east", "6",
                             "--alt", "11", "--timeout", "90"], capture_output=True, text=True, timeout=150)
        beats.stop()
        assert r2.returncode == 0, r2.stdout + r2.stderr
        client.drain()
        lp = client.wait("LOCAL_POSITION_NED", 5.0)
        assert math.hypot(lp.x + 5.0, lp.y - 6.0) < 1.0 and abs(-lp.z - 11.0) < 1.0
        assert client.command_long(mavlink.MAV_CMD_NAV_LAND)[0].result == 0
        hb = client.wait("HEARTBEAT", 60.0, lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None
    finally:
        code, out, err = stop_sitl(proc)
        client.close()
    assert code == 0, err
    row = final_truth(tmp_path)
    assert math.hypot(float(row["north_m"]) + 5.0, float(row["east_m"]) - 6.0) < 1.0


def test_closed_loop_flight_is_the_same_at_any_pacing(tmp_path):
    """The real autopilot behind its MAVLink face (telemetry on), commands at scripted sim times:
    the same states bit for bit at speedup 10 and as fast as possible."""
    import numpy as np

    from autopilot.embedded import EmbeddedAutopilot
    from sitl.loop import SimLoop, SitlConfig
    from tests.integration.mav_helpers import vehicle

    Autopilot = real_autopilot_factory()
    v = vehicle("hybrid_quadrotor")

    def run(speedup):
        ap = Autopilot(v)
        states = []

        class Script:
            def before_update(self, t_us, truth):
                states.append(truth.x.copy())
                if t_us == 200_000:
                    ap.arm()
                if t_us == 300_000:
                    ap.takeoff(6.0)
                if t_us == 2_500_000:
                    ap.goto(3.0, -2.0, -6.0)
        port = free_udp_port()
        cfg = SitlConfig(outs=(("127.0.0.1", port),))
        loop = SimLoop(v, EmbeddedAutopilot(v, cfg, autopilot=ap), speedup=speedup, config=cfg,
                       participants=[Script()])
        loop.run(4.0)
        return np.array(states)

    a, b = run(10.0), run(0.0)
    assert a.shape == b.shape == (400, v.nx)
    np.testing.assert_array_equal(a, b)
    assert a[-1, 2] < -2.0              # it did take off


@pytest.mark.parametrize("vehicle", ["hybrid_quadrotor", "hybrid_plane"])
def test_fly_mission_script_flies_a_waypoint_file(tmp_path, vehicle):
    """gcs_scripts/fly_mission.py uploads gcs_scripts/missions/short_vtol.waypoints (QGC WPL 110), arms,
    switches to AUTO and follows the progress to the landing; the tlog holds the mission traffic."""
    port = free_udp_port()
    proc = start_sitl("--vehicle", vehicle, "--speedup", SPEEDUP, "--log-dir", tmp_path, "--duration", "400",
                      "--out", "none", "--listen", f"udp:127.0.0.1:{port}", controller=None)
    try:
        wait_started(proc)
        res = subprocess.run([PY, str(GCS / "fly_mission.py"), "--connect", f"udpout:127.0.0.1:{port}",
                              "--file", str(GCS / "missions" / "short_vtol.waypoints"), "--timeout", "120"],
                             capture_output=True, text=True, timeout=200)
    finally:
        code, out, err = stop_sitl(proc)
    assert code == 0, err
    assert res.returncode == 0, res.stdout + res.stderr
    assert "mission done and landed" in res.stdout and "reached item 4" in res.stdout, res.stdout
    row = final_truth(tmp_path)
    assert math.hypot(float(row["north_m"]) - 12.0, float(row["east_m"]) - 10.0) < 1.0
    assert row["armed"] == "0" and row["crashed"] == "0"
    s = tlog_summary(tmp_path / "flight.tlog")
    assert "AUTO" in s["modes"] and {"MISSION_COUNT", "MISSION_ITEM_INT"} <= s["gcs_types"]


def test_fly_mission_script_reports_a_bad_file(tmp_path):
    bad = tmp_path / "bad.waypoints"
    bad.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\n")
    res = subprocess.run([PY, str(GCS / "fly_mission.py"), "--file", str(bad)], capture_output=True, text=True,
                         timeout=30)
    assert res.returncode != 0 and f"{bad}:2: expected 12 fields" in res.stderr + res.stdout
