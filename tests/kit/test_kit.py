"""The test kit (sitl_testing) and the stepped clock: the same script gives the same truth.csv bit for
bit; MAVLink is served between steps; the fixtures start and stop cleanly, keep their logs and say
where on a failure; a timeout reports the last telemetry.  (docs/testing-your-ground-station.md)"""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from sitl_testing import Gcs, SimTimeout, Sitl, SitlError, mavlink

ROOT = Path(__file__).resolve().parents[2]
#: the kernel and design cache, read before pytester moves HOME (the inner runs would start cold)
CACHE = os.environ.get("HYBRID_SITL_CACHE") or str(Path.home() / ".cache" / "hybrid-vtol-sitl")


def fly_script(gcs: Gcs):
    """A short scripted flight: arm, take off, a reposition, a mode change, land."""
    gcs.arm()
    gcs.takeoff(8.0)
    gcs.wait_altitude(8.0, tolerance_m=0.5, sim_timeout_s=60)
    g = gcs.last["GLOBAL_POSITION_INT"]
    gcs.goto(g.lat / 1e7 + 12.0 / 111_319.5, g.lon / 1e7, 9.0)
    gcs.wait_arrival(12.0, 0.0, radius_m=1.0, sim_timeout_s=60)
    gcs.set_mode("QHOVER")
    gcs.sleep(1.0)
    gcs.land()
    gcs.wait_landed(sim_timeout_s=60)


def scripted_run(log_dir, **kw) -> bytes:
    with Sitl("hybrid_quadrotor", log_dir=log_dir, **kw) as sim, Gcs(sim.gcs_url, sim) as gcs:
        gcs.connect()
        fly_script(gcs)
    assert sim.returncode == 0, sim.console_tail()
    return (Path(log_dir) / "truth.csv").read_bytes()


def test_the_same_script_on_the_stepped_clock_gives_the_same_truth_bit_for_bit(tmp_path):
    windy = dict(wind=(2.0, -1.0, 0.0), turbulence="light", wind_seed=7)
    a = scripted_run(tmp_path / "a", **windy)
    b = scripted_run(tmp_path / "b", **windy)
    assert len(a.splitlines()) > 1000           # a flight of some 20 s at 100 Hz
    assert a == b, "truth.csv differs between two runs of the same script"
    # the emulator in this process flies the same flight
    c = scripted_run(tmp_path / "c", in_process=True, **windy)
    assert c == a, "truth.csv differs in process"


def test_mavlink_is_served_between_steps(sitl, gcs):
    t0 = sitl.time_s
    # a parameter read and a command are answered while the clock stands still
    gcs.mav.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
    end = time.monotonic() + 5.0
    while "PARAM_VALUE" not in gcs.last and time.monotonic() < end:
        gcs.poll(0.05)
    assert gcs.last["PARAM_VALUE"].param_id == "WPNAV_SPEED"
    ack = gcs.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert sitl.time_s == t0, "answering advanced the clock"
    # ... and the arming acted on at the next tick
    assert sitl.truth()["armed"] == 1
    sitl.advance(0.01)
    assert sitl.truth()["armed"] == 1 and sitl.time_s == pytest.approx(t0 + 0.01)


def test_advance_runs_whole_ticks_and_answers_the_sim_time(sitl):
    t0 = sitl.time_s
    assert sitl.advance(0.5) == pytest.approx(t0 + 0.5)
    assert sitl.advance(0.0) == pytest.approx(t0 + 0.5)
    truth = sitl.truth()
    assert truth["t_s"] == pytest.approx(sitl.time_s) and truth["crashed"] is False
    assert {"north_m", "down_m", "qw", "battery_V", "mode", "armed"} <= set(truth)
    with pytest.raises(SitlError, match="seconds must be"):
        sitl._call("advance -1")
    with pytest.raises(SitlError, match="unknown request"):
        sitl._call("fly")


def test_a_timeout_reports_the_last_telemetry(gcs):
    with pytest.raises(SimTimeout) as err:
        gcs.wait_altitude(30.0, sim_timeout_s=1.5)
    text = str(err.value)
    for part in ("expected altitude 30 +- 1 m above home within 1.5 s of sim time", "last telemetry at sim t =",
                 "mode QHOVER, disarmed", "altitude 0.", "landed state ON_GROUND"):
        assert part in text, text
    # it waited 1.5 s of sim time, not of wall time
    assert 1.5 <= gcs.sim_time_s < 3.0


@pytest.mark.sitl("hybrid_plane", persona="px4", params={"WPNAV_SPEED": 7.5})
def test_the_marker_chooses_vehicle_persona_and_parameters(sitl, gcs):
    assert sitl.vehicle == "hybrid_plane"
    assert gcs.last["HEARTBEAT"].autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert gcs.set_param("WPNAV_SPEED", 7.5).param_value == pytest.approx(7.5)
    assert "--params" in sitl.argv


@pytest.mark.sitl(clock="paced", speedup=4)
def test_a_paced_emulator_runs_by_itself_and_waits_read_telemetry_time(sitl, gcs):
    assert not sitl.stepped
    with pytest.raises(SitlError, match="stepped"):
        sitl.advance(1.0)
    t0 = gcs.sim_time_s
    gcs.sleep(2.0)
    assert gcs.sim_time_s - t0 >= 2.0


def test_the_emulator_stops_when_its_control_connection_closes(tmp_path):
    sim = Sitl(log_dir=tmp_path).start()
    try:
        sim._close_control()            # what the death of the test process does
        sim.proc.wait(20)
        assert sim.proc.returncode == 0
        assert "control connection closed" in sim.stdout_path.read_text()
        assert (tmp_path / "run.json").is_file() and (tmp_path / "truth.csv").is_file()
    finally:
        sim._kill()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_paced_emulator_stops_when_the_test_process_is_killed(tmp_path):
    """A paced emulator has no control connection: the kernel tells it when its parent dies."""
    script = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {str(ROOT)!r})
        from sitl_testing import Sitl
        sim = Sitl(clock="paced", speedup=1, log_dir={str(tmp_path)!r}).start()
        print(sim.proc.pid, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
        """)
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    pid = int(p.stdout.split()[0])
    end = time.monotonic() + 20.0
    while _alive(pid) and time.monotonic() < end:
        time.sleep(0.1)
    assert not _alive(pid), "the emulator outlived the killed test process"
    assert "signal SIGTERM" in (tmp_path / "emulator.out").read_text()


def test_a_start_that_fails_says_why(tmp_path):
    with pytest.raises(SitlError, match="exited with status 2"):
        Sitl(vehicle_params={"body.mass_kg": -1}, log_dir=tmp_path).start()


# ---------------------------------------------------------------------- the plugin, in pytest runs of its own
@pytest.fixture
def inner(pytester, monkeypatch):
    """Run a test file in a pytest of its own (a subprocess) with the plugin loaded as installed."""
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setenv("HYBRID_SITL_CACHE", CACHE)

    def run(source: str, *args):
        pytester.makepyfile(test_inner=textwrap.dedent(source))
        return pytester.runpytest_subprocess("-p", "sitl_testing.plugin", "-p", "no:cacheprovider", *args,
                                             timeout=300)
    return run


def _free(kind, port) -> bool:
    s = socket.socket(socket.AF_INET, kind)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:          # a zombie is dead: only its parent's wait is missing
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return True


def test_the_fixtures_start_and_stop_cleanly(inner, tmp_path):
    record = tmp_path / "record.txt"
    res = inner(f"""
        def test_one(sitl, gcs):
            gcs.arm()
            open({str(record)!r}, "a").write(f"{{sitl.proc.pid}} {{sitl.out_port}} {{sitl.listen_port}} {{sitl.log_dir}}\\n")

        def test_two(sitl, gcs, sitl_factory):
            other = sitl_factory(vehicle="hybrid_plane")
            assert other.out_port != sitl.out_port
            open({str(record)!r}, "a").write(f"{{sitl.proc.pid}} {{sitl.out_port}} {{sitl.listen_port}} {{sitl.log_dir}}\\n")
            open({str(record)!r}, "a").write(f"{{other.proc.pid}} {{other.out_port}} {{other.listen_port}} {{other.log_dir}}\\n")
        """)
    res.assert_outcomes(passed=2)
    rows = [line.split() for line in record.read_text().splitlines()]
    assert len(rows) == 3
    for pid, out_port, listen_port, log_dir in rows:
        assert not _alive(int(pid)), f"emulator {pid} outlived its test"
        assert _free(socket.SOCK_DGRAM, int(out_port)) and _free(socket.SOCK_DGRAM, int(listen_port))
        assert (Path(log_dir) / "truth.csv").is_file() and (Path(log_dir) / "run.json").is_file()


def test_a_failed_test_keeps_its_logs_and_says_where(inner):
    res = inner("""
        import pytest

        @pytest.mark.sitl("hybrid_plane")
        def test_fails(gcs):
            gcs.arm()
            gcs.wait_altitude(20.0, sim_timeout_s=1.0)
        """)
    res.assert_outcomes(failed=1)
    out = res.stdout.str()
    assert "SimTimeout: expected altitude 20 +- 1 m above home within 1 s of sim time" in out
    assert "mode QHOVER, armed" in out
    assert "hybrid-sitl logs (call)" in out
    line = next(ln for ln in out.splitlines() if "logs kept in" in ln)
    log_dir = Path(line.split("logs kept in", 1)[1].strip().rstrip(":"))
    assert (log_dir / "flight.tlog").stat().st_size > 0 and (log_dir / "truth.csv").is_file()


def test_indirect_parametrisation_and_the_command_line_options(inner):
    res = inner("""
        import pytest

        @pytest.mark.parametrize("sitl", ["hybrid_quadrotor", {"vehicle": "hybrid_plane"}], indirect=True)
        def test_vehicles(sitl, gcs):
            assert sitl.clock == "paced" and sitl.speedup == 3.0
            assert gcs.last["HEARTBEAT"].type == {"hybrid_quadrotor": 20, "hybrid_plane": 1}[sitl.vehicle]
        """, "--sitl-clock", "paced", "--sitl-speedup", "3")
    res.assert_outcomes(passed=2)


def test_the_example_runs_from_a_directory_outside_the_repo(tmp_path):
    """What CI does with the installed package (here: this checkout on PYTHONPATH): the docs'
    example file, copied out, run by pytest there.  Its slowest half is left to CI."""
    src = ROOT / "examples" / "test_my_gcs.py"
    (tmp_path / "test_my_gcs.py").write_text(src.read_text())
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([sys.executable, "-m", "pytest", "-p", "sitl_testing.plugin", "-p", "no:cacheprovider",
                          "-q", str(tmp_path), "-k", "connect or timeout or arm_take_off"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    assert "3 passed" in res.stdout
