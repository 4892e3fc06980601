"""gcs_scripts/: pymavlink-only ground-station scripts, run as subprocesses against the SITL (FakeAutopilot)."""
from __future__ import annotations

import ast
import subprocess
import sys

import pytest

from autopilot.api import Mode
from tests.integration.mav_helpers import GCS, PY, ROOT, SimRig, free_udp_port, mavlink

SCRIPTS = sorted(p.name for p in GCS.glob("*.py"))
NAN = float("nan")


def run_script(name, *args, timeout=60):
    return subprocess.run([PY, str(GCS / name), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          cwd="/")     # not the repository: they must not need it


@pytest.fixture
def listened(tmp_path):
    """A SITL rig with a --listen endpoint the scripts reach with udpout."""
    port = free_udp_port()
    r = SimRig(speedup=2.0, listens=(("127.0.0.1", port),), log_dir=tmp_path)
    r.listen = f"udpout:127.0.0.1:{port}"
    try:
        yield r
    finally:
        r.close()


def airborne(r, alt=10.0):
    c = r.client
    assert c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == 0
    assert c.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, alt)[0].result == 0


def test_the_scripts_exist():
    assert set(SCRIPTS) >= {"watch.py", "takeoff_goto_land.py", "goto_local.py", "goto_global.py", "plot_tlog.py",
                            "fly_mission.py"}


@pytest.mark.parametrize("name", SCRIPTS)
def test_scripts_import_nothing_of_the_project_but_its_option_helpers(name):
    """pymavlink, matplotlib, the standard library and ``sitl.cli`` (itself standard library only)."""
    tree = ast.parse((GCS / name).read_text())
    allowed = set(sys.stdlib_module_names) | {"pymavlink", "matplotlib", "__future__"}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "sitl":
            assert [a.name for a in node.names] == ["cli"], f"{name} imports more of sitl than sitl.cli"
            continue
        mods = [a.name for a in node.names] if isinstance(node, ast.Import) else \
            [node.module] if isinstance(node, ast.ImportFrom) else []
        for mod in mods:
            assert mod and mod.split(".")[0] in allowed, f"{name} imports {mod}"


def test_the_option_helpers_import_only_the_standard_library_at_import():
    tree = ast.parse((ROOT / "sitl" / "cli.py").read_text())
    for node in tree.body:                  # module level (its functions import the physics when called)
        mods = [a.name for a in node.names] if isinstance(node, ast.Import) else \
            [node.module] if isinstance(node, ast.ImportFrom) else []
        for mod in mods:
            assert mod and mod.split(".")[0] in set(sys.stdlib_module_names) | {"__future__"}, mod


@pytest.mark.parametrize("name", SCRIPTS)
def test_scripts_have_help(name):
    out = run_script(name, "--help")
    assert out.returncode == 0, out.stderr
    if name != "plot_tlog.py":
        assert "--connect" in out.stdout


def test_watch_prints_telemetry(listened):
    out = run_script("watch.py", "--connect", listened.listen, "--seconds", "3", "--messages", "EXTENDED_SYS_STATE",
                     "--rate", "ATTITUDE=20")
    assert out.returncode == 0, out.stderr
    assert "QHOVER" in out.stdout and "disarmed" in out.stdout and "MC/ON_GROUND" in out.stdout
    assert "EXTENDED_SYS_STATE {" in out.stdout and "ACK SET_MESSAGE_INTERVAL: ACCEPTED" in out.stdout
    assert "messages received:" in out.stdout and "GLOBAL_POSITION_INT" in out.stdout


def test_goto_local_sets_the_target(listened):
    r = listened
    airborne(r)
    out = run_script("goto_local.py", "--connect", r.listen, "--north", 7, "--east", -3, "--alt", 12, "--no-wait")
    assert out.returncode == 0, out.stdout + out.stderr
    assert "target acknowledged: N 7.00 E -3.00 D -12.00" in out.stdout
    assert r.autopilot.mode == Mode.GUIDED and list(r.autopilot.target) == [7.0, -3.0, -12.0]


def test_goto_local_offset_and_velocity(listened):
    r = listened
    airborne(r)
    here = r.loop.last_truth.position_ned_m.copy()
    out = run_script("goto_local.py", "--connect", r.listen, "--offset", "--north", 2, "--no-wait")
    assert out.returncode == 0, out.stdout + out.stderr
    assert r.autopilot.target[0] == pytest.approx(here[0] + 2.0, abs=1e-3)
    out = run_script("goto_local.py", "--connect", r.listen, "--velocity", "1,0,-0.5", "--seconds", "1")
    assert out.returncode == 0, out.stdout + out.stderr
    assert list(r.autopilot.velocity) == [1.0, 0.0, -0.5]


def test_goto_global_sets_the_target(listened):
    r = listened
    airborne(r)
    out = run_script("goto_global.py", "--connect", r.listen, "--north", 10, "--east", -4, "--alt", 9, "--no-wait")
    assert out.returncode == 0, out.stdout + out.stderr
    assert list(r.autopilot.target) == [pytest.approx(10.0, abs=0.02), pytest.approx(-4.0, abs=0.02), -9.0]
    lat, lon, _ = r.face.geo.to_geodetic(-6.0, 12.0, 0.0)
    out = run_script("goto_global.py", "--connect", r.listen, "--lat", f"{lat:.8f}", "--lon", f"{lon:.8f}",
                     "--alt", r.config.home[2] + 20.0, "--frame", "amsl", "--no-wait")
    assert out.returncode == 0, out.stdout + out.stderr
    assert list(r.autopilot.target) == [pytest.approx(-6.0, abs=0.02), pytest.approx(12.0, abs=0.02),
                                        pytest.approx(-20.0, abs=1e-3)]


def test_takeoff_goto_land_drives_the_command_sequence(listened):
    """With the fake (no thrust) the script arms and commands the take-off, then times out waiting to climb."""
    r = listened
    out = run_script("takeoff_goto_land.py", "--connect", r.listen, "--alt", 8, "--north", 5, "--timeout", 2)
    assert out.returncode != 0
    assert "arm: MAV_RESULT_ACCEPTED" in out.stdout and "take-off to 8.0 m: MAV_RESULT_ACCEPTED" in out.stdout
    assert "timed out waiting for take-off altitude" in out.stderr
    names = [c[0] for c in r.autopilot.calls]
    assert names[:3] == ["set_mode", "arm", "takeoff"] and r.autopilot.calls[2] == ("takeoff", 8.0)


def test_plot_tlog(listened, tmp_path):
    r = listened
    airborne(r)
    r.client.collect(1.0)
    r.close()
    png = tmp_path / "flight.png"
    out = run_script("plot_tlog.py", r.config.log_dir / "flight.tlog", "--out", png)
    assert out.returncode == 0, out.stderr
    assert png.stat().st_size > 20_000
    assert "QHOVER > TAKEOFF" in out.stdout
