"""``python -m sitl`` as a subprocess: start-up, telemetry rates in real time, options, clean stop."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest

from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import (PY, ROOT, Client, free_udp_port, mavlink, mavutil, rate_of, start_sitl,
                                           stop_sitl, wait_started)


def test_telemetry_rates_in_real_time(tmp_path):
    """HEARTBEAT, ATTITUDE and GLOBAL_POSITION_INT arrive at their configured rates (within 10 %) at speedup 1."""
    port = free_udp_port()
    client = Client(port)
    proc = start_sitl("--vehicle", "hybrid_quadrotor", "--speedup", "1", "--rate", "ATTITUDE=20",
                      "--rate", "GLOBAL_POSITION_INT=10", "--log-dir", tmp_path, "--duration", "60", port=port)
    try:
        wait_started(proc)
        hb = client.wait_heartbeat(30.0)
        assert hb.type == 20 and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        times = {"HEARTBEAT": [], "ATTITUDE": [], "GLOBAL_POSITION_INT": []}
        boot = []
        end = time.monotonic() + 6.5
        while time.monotonic() < end:
            msg = client.recv(0.1)
            if msg is None:
                continue
            t = msg.get_type()
            if t in times:
                times[t].append(time.monotonic())
            if t == "ATTITUDE":
                boot.append((time.monotonic(), msg.time_boot_ms))
        expected = {"HEARTBEAT": 1.0, "ATTITUDE": 20.0, "GLOBAL_POSITION_INT": 10.0}
        for name, hz in expected.items():
            r = rate_of(times[name])
            assert abs(r - hz) <= 0.1 * hz, f"{name}: {r:.2f} Hz, configured {hz} Hz"
        # time_boot_ms is sim time, and at speedup 1 it runs with the wall clock
        (w0, b0), (w1, b1) = boot[0], boot[-1]
        assert abs((b1 - b0) / 1000.0 - (w1 - w0)) < 0.1
    finally:
        code, out, err = stop_sitl(proc)
        client.close()
    assert code == 0, err
    assert "real time" in out and "stopped" in out


@pytest.mark.parametrize("whole_group", [False, True], ids=["process", "terminal"])
def test_ctrl_c_stops_cleanly_and_closes_logs(tmp_path, whole_group):
    """SIGINT to the emulator, and, as a terminal's Ctrl-C does, to its whole process group (the
    truth-log writer process included: it must leave the shutdown to the emulator)."""
    port = free_udp_port()
    client = Client(port)
    proc = start_sitl("--speedup", "2", "--log-dir", tmp_path, port=port, start_new_session=whole_group)
    try:
        wait_started(proc)
        client.wait_heartbeat(30.0)
        ack, _ = client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        client.collect(0.5)
    finally:
        if whole_group:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                out, err = proc.communicate(timeout=15.0)
            finally:
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGKILL)
            code = proc.returncode
        else:
            code, out, err = stop_sitl(proc, signal.SIGINT)
        client.close()
    assert code == 0, err
    assert "signal SIGINT" in out
    assert "Traceback" not in err
    info = json.loads((tmp_path / "run.json").read_text())
    assert info["stats"]["stop_reason"] == "signal SIGINT" and info["stats"]["ticks"] > 50
    # the truth log ends with a complete row; the tlog ends with a complete packet
    lines = (tmp_path / "truth.csv").read_text().splitlines()
    assert len(lines[-1].split(",")) == len(lines[0].split(",")) and len(lines) > 50
    m = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    n, last, bad = 0, None, 0
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        if msg.get_type() == "BAD_DATA":
            bad += 1
        n += 1
        last = msg
    assert n > 50 and bad == 0 and last is not None


def test_sigterm_stops_cleanly(tmp_path):
    port = free_udp_port()
    client = Client(port)
    proc = start_sitl("--speedup", "4", "--log-dir", tmp_path, "--vehicle", "hybrid_plane", port=port)
    try:
        wait_started(proc)
        hb = client.wait_heartbeat(30.0)
        assert hb.type == mavlink.MAV_TYPE_FIXED_WING
    finally:
        code, out, err = stop_sitl(proc, signal.SIGTERM)
        client.close()
    assert code == 0, err
    assert json.loads((tmp_path / "run.json").read_text())["stats"]["stop_reason"] == "signal SIGTERM"


def test_duration_and_listen_endpoint(tmp_path):
    """--listen answers whoever talks to it (a udpout client); --duration ends the run by itself."""
    port = free_udp_port()
    proc = start_sitl("--speedup", "0", "--duration", "40", "--out", "none", "--listen", f"udp:127.0.0.1:{port}",
                      "--no-logs", "--sysid", "7")
    client = Client(port, connect=f"udpout:127.0.0.1:{port}")
    try:
        wait_started(proc)
        hb = None
        end = time.monotonic() + 30
        while hb is None and time.monotonic() < end:
            client.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = client.wait("HEARTBEAT", 1.0, lambda m: m.type != mavlink.MAV_TYPE_GCS)
        assert hb is not None and hb.get_srcSystem() == 7
        client.m.target_system = 7
        ack, _ = client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(7, 1))
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            stop_sitl(proc)
        client.close()
    assert proc.returncode == 0, err
    assert "duration reached" in out


def test_no_truth_log_keeps_the_tlog(tmp_path):
    """--no-truth-log writes flight.tlog and run.json but no truth.csv; free-running so, the loop
    may put the physics on a second core, and run.json says whether it did."""
    proc = subprocess.run([PY, "-m", "sitl", "--speedup", "0", "--duration", "3", "--out", "none", "--no-truth-log",
                           "--log-dir", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "flight.tlog").stat().st_size > 0 and not (tmp_path / "truth.csv").exists()
    info = json.loads((tmp_path / "run.json").read_text())
    assert info["truth_log"] is False and isinstance(info["physics_thread"], bool)
    assert ("physics on a second core" in proc.stdout) is info["physics_thread"]
    log = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    assert log.recv_match(type="HEARTBEAT") is not None


def test_help_explains_the_options():
    out = subprocess.run([PY, "-m", "sitl", "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for opt in ("--vehicle", "--home", "--speedup", "--wind", "--gust", "--turbulence", "--sysid", "--out",
                "--listen", "--bind", "--log-dir", "--param", "--duration", "--controller", "--rate",
                "--no-truth-log"):
        assert opt in out.stdout
    assert "as fast as possible" in out.stdout and "flight.tlog" in out.stdout


@pytest.mark.parametrize("args, message", [
    (["--param", "body.mass_kg=-2"], "body.mass_kg: expected a value > 0"),
    (["--param", "body.colour=3"], "body.colour: expected no such key"),
    (["--param", "rotors[9].spin=1"], "rotors[9].spin: expected an index below 4"),
    (["--home", "95,0,0"], "latitude"),
    (["--wind", "1,2"], "--wind needs 3"),
    (["--out", "tcp:127.0.0.1:5760"], "only udp"),
    (["--controller", "nosuchmodule:X"], "nosuchmodule"),
    (["--speedup", "-1"], "speed-up must be >= 0"),
    (["--listen", "udp:127.0.0.1:0x"], "endpoint must be udp:HOST:PORT"),
    (["--physics-hz", "3000", "--duration", "1"], "no whole-microsecond period"),
    (["--physics-hz", "1250", "--duration", "1"], "must divide the physics rate"),
    (["--rate", "NOPE=3"], "unknown telemetry stream"),
])
def test_bad_options_give_one_line_errors(args, message, tmp_path):
    out = subprocess.run([PY, "-m", "sitl", "--no-logs", "--controller", "tests.integration.fake_autopilot:FakeEmbedded",
                          *args], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    if message is not None:
        assert out.returncode == 2
        assert message in out.stderr, out.stderr
        assert "Traceback" not in out.stderr


def test_param_override_and_home_altitude_reach_the_vehicle():
    from sitl.__main__ import load_vehicle_with
    from sitl.physics.wind import Wind
    v = load_vehicle_with("hybrid_quadrotor", [("body.mass_kg", "2.9"), ("rotors[1].spin", "-1")], 1200.0,
                          Wind.calm())
    assert v.params.body.mass_kg == 2.9
    assert v.params.rotors[1].spin == -1
    assert v.params.environment.home_altitude_m == 1200.0
    v2 = load_vehicle_with("hybrid_quadrotor", [("environment.home_altitude_m", "0")], 1200.0, Wind.calm())
    assert v2.params.environment.home_altitude_m == 0.0      # an explicit --param wins over --home


def test_wind_options_build_a_wind():
    from sitl.__main__ import build_parser, build_wind
    a = build_parser().parse_args(["--wind", "3,-1,0", "--gust", "5,2,0,4,0", "--turbulence", "light",
                                   "--wind-seed", "3"])
    w = build_wind(a, 20.0)
    assert w.at(0.0)[0] != 0.0
    assert w.params.steady_ned_mps == (3.0, -1.0, 0.0) and w.params.gust_amplitude_ned_mps == (0.0, 4.0, 0.0)
    assert w.params.turbulence == "light" and w.params.seed == 3


def test_readme_command_with_the_real_autopilot(tmp_path):
    """The literal README command (default controller) starts and talks MAVLink."""
    real_autopilot_factory()
    port = free_udp_port()
    client = Client(port)
    proc = start_sitl("--vehicle", "hybrid_quadrotor", "--log-dir", tmp_path, port=port, controller=None)
    try:
        wait_started(proc)
        hb = client.wait_heartbeat(30.0)
        assert hb.type == 20
    finally:
        code, out, err = stop_sitl(proc)
        client.close()
    assert code == 0, err
