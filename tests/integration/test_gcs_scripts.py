"""gcs_scripts/: pymavlink-only ground-station scripts, run as subprocesses against the SITL (FakeAutopilot)."""
from __future__ import annotations

import ast
import subprocess
import sys

import pytest

from autopilot.api import Mode
from tests.integration.mav_helpers import GCS, PY, ROOT, SimRig, free_udp_port, mavlink

#: the scripts a user runs (gcs_link.py is their shared link helper)
SCRIPTS = sorted(p.name for p in GCS.glob("*.py") if p.name != "gcs_link.py")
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


@pytest.mark.parametrize("name", SCRIPTS + ["gcs_link.py"])
def test_scripts_import_nothing_of_the_project_but_its_option_helpers(name):
    """pymavlink, matplotlib, the standard library and ``sitl.cli`` (itself standard library only)."""
    tree = ast.parse((GCS / name).read_text())
    allowed = set(sys.stdlib_module_names) | {"pymavlink", "matplotlib", "__future__", "gcs_link"}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "sitl":
            assert [a.name for a in node.names] == ["cli"], f"{name} imports more of sitl than sitl.cli"
            continue
        mods = [a.name for a in node.names] if isinstance(node, ast.Import) else \
            [node.module] if isinstance(node, ast.ImportFrom) else []
        for mod in mods:
            assert mod and mod.split(".")[0] in allowed, f"{name} imports {mod}"


@pytest.mark.parametrize("helper", ["sitl/cli.py", "sitl/physics/files.py"])
def test_the_option_helpers_import_only_the_standard_library_at_import(helper):
    """``sitl.cli`` and the file reader it takes from the physics: the standard library only, at
    module level (the functions import the physics when called)."""
    tree = ast.parse((ROOT / helper).read_text())
    for node in tree.body:
        mods = [a.name for a in node.names] if isinstance(node, ast.Import) else \
            [node.module] if isinstance(node, ast.ImportFrom) else []
        for mod in mods:
            assert mod and (mod.split(".")[0] in set(sys.stdlib_module_names) | {"__future__"}
                            or mod == "sitl.physics.files"), mod


@pytest.mark.parametrize("name", SCRIPTS)
def test_scripts_have_help(name):
    out = run_script(name, "--help")
    assert out.returncode == 0, out.stderr
    if name != "plot_tlog.py":
        assert "--connect" in out.stdout


WAITERS = {"watch.py": (), "goto_local.py": ("--north", "5"), "goto_global.py": ("--north", "5", "--alt", "20"),
           "takeoff_goto_land.py": (), "fly_mission.py": ("--file", str(GCS / "missions" / "short_vtol.waypoints"))}


@pytest.mark.parametrize("name", sorted(WAITERS))
def test_scripts_say_what_they_wait_for(name):
    """Without a vehicle a script says at once what it waits for, on which connection."""
    connect = f"udpin:127.0.0.1:{free_udp_port()}"
    proc = subprocess.Popen([PY, str(GCS / name), "--connect", connect, *WAITERS[name]], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd="/")
    try:
        line = proc.stdout.readline()          # the first line, before any vehicle could answer
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert "waiting for" in line and connect in line, line


def test_two_vehicles_with_one_system_id_are_reported():
    """Two senders of vehicle HEARTBEATs as system 1 (two emulators with one --sysid): the watcher warns."""
    import socket
    import threading
    import time
    from pymavlink.dialects.v20 import ardupilotmega as mav2
    port = free_udp_port()
    stop = threading.Event()

    def vehicle():
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        m = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
        while not stop.is_set():
            buf = m.heartbeat_encode(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3).pack(m)
            sock.sendto(buf, ("127.0.0.1", port))
            time.sleep(0.2)
        sock.close()
    threads = [threading.Thread(target=vehicle, daemon=True) for _ in range(2)]
    for t in threads:
        t.start()
    try:
        out = run_script("watch.py", "--connect", f"udpin:127.0.0.1:{port}", "--seconds", "2.5", timeout=30)
    finally:
        stop.set()
    assert out.returncode == 0, out.stderr
    assert "two vehicles answer as system 1 component 1" in out.stderr, out.stderr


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
    assert "QHOVER > TAKEOFF" in out.stdout and "tail-sitter quadrotor, HEARTBEAT type 20" in out.stdout


# ---------------------------------------------------------------- plot_tlog's figure, on logs written here
def _plot_tlog_module():
    import importlib.util
    spec = importlib.util.spec_from_file_location("plot_tlog", GCS / "plot_tlog.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _q(roll_deg, pitch_deg, yaw_deg):
    import math
    from sitl.physics.rigid_body import quat_from_euler
    return quat_from_euler(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg))


def _rotation_deg(a, b):
    import math
    import numpy as np
    return math.degrees(2.0 * math.acos(min(1.0, abs(float(np.dot(a, b))))))


def _tailsitter_flight(n=400, dt=0.1):
    """A tail-sitter's attitude and VTOL state at 10 Hz: hover (body x up, wobbling a few degrees,
    the belly turning through 180 deg), transition to the wing, wing-borne, back through the
    vertical (to 95 deg) and hover again."""
    import math
    from sitl.physics.rigid_body import quat_multiply
    out = []
    for k in range(n):
        t = k * dt
        if t < 10:
            pitch, state = 90.0, 3
        elif t < 15:
            pitch, state = 90.0 - 85.0 * (t - 10) / 5, 1
        elif t < 25:
            pitch, state = 5.0, 4
        elif t < 30:
            pitch, state = 5.0 + 90.0 * (t - 25) / 5, 2
        else:
            pitch, state = 95.0 - 5.0 * min(1.0, (t - 30) / 2), 3
        heading = 170.0 + 2.0 * t                          # through 180 deg
        wob = _q(3.0 * math.sin(1.3 * t), 2.0 * math.sin(0.7 * t), 4.0 * math.cos(0.9 * t))
        q = quat_multiply(quat_multiply(_q(0.0, 0.0, heading), _q(0.0, pitch, 0.0)), wob)
        out.append((t, q, state))
    return out


def _write_tlog(path, flight, mav_type=20, t0_unix=1735732800.0):
    """A tlog as the SITL writes it: ATTITUDE in the hover view in MC (the face's own functions),
    ATTITUDE_QUATERNION of the body, the VTOL state on change, positions, VFR_HUD, SYS_STATUS."""
    import struct
    from autopilot.mavlink.telemetry import _euler, _hover_view
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    last = None
    with open(path, "wb") as fh:
        def put(t, msg):
            fh.write(struct.pack(">Q", int((t0_unix + t) * 1e6)) + msg.pack(mav))
        for k, (t, q, state) in enumerate(flight):
            ms = int(round(t * 1000))
            if k % 10 == 0:
                put(t, mav.heartbeat_encode(mav_type, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                            | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 15, mavlink.MAV_STATE_ACTIVE))
                put(t, mav.sys_status_encode(0, 0, 0, 0, 16000 - k, -1, -1, 0, 0, 0, 0, 0, 0))
            if state != last:
                put(t, mav.extended_sys_state_encode(state, mavlink.MAV_LANDED_STATE_IN_AIR))
                last = state
            tailsitter_hover = mav_type == 20 and state in (0, 3)
            r, p, y = _euler(_hover_view(q)) if tailsitter_hover else _euler(q)
            put(t, mav.attitude_encode(ms, r, p, y, 0.0, 0.0, 0.0))
            put(t, mav.attitude_quaternion_encode(ms, *map(float, q), 0.0, 0.0, 0.0))
            put(t, mav.global_position_int_encode(ms, int(-353632620 + 10 * k), int(1491652370 + 5 * k), 600000,
                                                  20000 + 10 * k, 100, 50, -10, 9000))
            put(t, mav.vfr_hud_encode(8.0, 8.5, 90, 55, 20.0 + 0.01 * k, 0.1))


def test_tailsitter_attitude_is_regular_through_hover():
    """The tail-sitter's displayed angles never jump where the body turns little; its Euler angles do."""
    import math
    import numpy as np
    from sitl.physics.rigid_body import euler_from_quat
    m = _plot_tlog_module()
    rng = np.random.default_rng(3)
    qs = [_q(0.0, 90.0, 0.0)]
    from sitl.physics.rigid_body import quat_multiply
    for _ in range(3000):                  # a random walk of 0-2 deg steps about the vertical, heading drifting
        step = _q(*rng.normal(0.0, 0.7, 3))
        q = quat_multiply(qs[-1], step)
        el = math.degrees(math.asin(max(-1.0, min(1.0, -2 * (q[1] * q[3] - q[0] * q[2])))))
        if el < 70.0:                      # keep it near hover: undo the step
            q = qs[-1]
        qs.append(q / np.linalg.norm(q))
    disp = np.array(m.tailsitter_attitude(qs)).T
    euler = np.degrees(np.array([euler_from_quat(q) for q in qs]))
    true = np.array([_rotation_deg(a, b) for a, b in zip(qs[:-1], qs[1:])])
    small = true < 5.0
    assert small.all()
    assert np.abs(np.diff(disp, axis=0))[small].max() < 30.0
    assert np.abs(np.diff(euler, axis=0))[small].max() > 90.0          # what the Euler panel did
    # the three angles are what they claim: body x elevation, body y below the horizon, heading
    from sitl.physics.rigid_body import quat_to_dcm
    for q, (el, bank, head) in zip(qs[::97], disp[::97]):
        R = quat_to_dcm(*q)
        assert el == pytest.approx(math.degrees(math.asin(-R[2, 0])), abs=1e-9)
        assert bank == pytest.approx(math.degrees(math.asin(R[2, 1])), abs=1e-9)
        assert (head - math.degrees(math.atan2(-R[0, 1], R[1, 1])) + 180.0) % 360.0 - 180.0 == \
            pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("with_quaternion", [True, False])
def test_plot_tlog_tailsitter_figure(tmp_path, with_quaternion):
    """A tail-sitter log through hover and the wing: the attitude panel is continuous (from
    ATTITUDE_QUATERNION, or from ATTITUDE with its hover view undone), every axis has a unit, the
    title names the vehicle (run.json beside the log), the log's date and the file."""
    import json
    import numpy as np
    from tests.figure_checks import axes_without_units, axis_titled, line, suptitle
    m = _plot_tlog_module()
    flight = _tailsitter_flight()
    tlog = tmp_path / "flight.tlog"
    _write_tlog(tlog, flight)
    (tmp_path / "run.json").write_text(json.dumps({"vehicle": "hybrid_quadrotor"}))
    d = m.read(str(tlog), None)
    assert len(d["att"]) == len(flight) and [s for _, s in d["vtol"]] == [3, 1, 4, 2, 3]
    if not with_quaternion:
        d["attq"] = []
    naive = np.degrees(np.array([a[1:4] for a in d["att"]]))
    assert np.abs(np.diff(naive, axis=0)).max() > 80.0                 # ATTITUDE mixes views and jumps
    fig = m.make_figure(d, str(tlog))
    ax = axis_titled(fig, "attitude: tail-sitter body frame from " +
                     ("ATTITUDE_QUATERNION" if with_quaternion else "ATTITUDE (hover view undone in MC)"))
    true = np.array([_rotation_deg(a, b) for (_, a, _), (_, b, _) in zip(flight[:-1], flight[1:])])
    assert true.max() < 5.0
    for name in ("thrust axis", "wing bank", "wing heading"):
        t, y = line(ax, name)
        assert len(y) == len(flight) and np.abs(np.diff(y)).max() < 30.0, name
    _, el = line(ax, "thrust axis")
    assert el[:50].min() > 80.0 and abs(el[200] - 5.0) < 6.0         # hover near 90, wing-borne near 5
    _, head = line(ax, "wing heading")
    assert head[-1] - head[0] == pytest.approx(2.0 * flight[-1][0], abs=8.0)   # unwrapped through 180
    assert not axes_without_units(fig), axes_without_units(fig)
    title = suptitle(fig)
    assert "hybrid_quadrotor" in title and "tail-sitter" in title and "HEARTBEAT type 20" in title
    assert "2025-01-01 12:00:00 - 12:00:39 UTC" in title and str(tlog) in title
    import matplotlib.pyplot as plt
    plt.close(fig)


def test_plot_tlog_quadplane_yaw_unwrapped_and_png(tmp_path):
    """A quadplane log (HEARTBEAT fixed wing): Euler angles of ATTITUDE, yaw unwrapped through 180;
    the script writes the PNG and names the vehicle."""
    import numpy as np
    from tests.figure_checks import axes_without_units, axis_titled, line, suptitle
    m = _plot_tlog_module()
    flight = [(t, _q(2.0, 4.0, 170.0 + 2.0 * t), 4) for t in np.arange(0.0, 20.0, 0.1)]
    tlog = tmp_path / "plane.tlog"
    _write_tlog(tlog, flight, mav_type=mavlink.MAV_TYPE_FIXED_WING)
    fig = m.make_figure(m.read(str(tlog), None), str(tlog))
    ax = axis_titled(fig, "attitude (ATTITUDE: 3-2-1 Euler")
    _, yaw = line(ax, "yaw")
    assert np.abs(np.diff(yaw)).max() < 1.0 and yaw[-1] > 200.0
    assert not axes_without_units(fig), axes_without_units(fig)
    assert "fixed wing / quadplane" in suptitle(fig)
    out = run_script("plot_tlog.py", tlog, "--out", tmp_path / "plane.png")
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "plane.png").stat().st_size > 20_000 and "fixed wing / quadplane" in out.stdout
