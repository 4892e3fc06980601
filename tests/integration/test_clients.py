"""Client compatibility over UDP on 127.0.0.1: ``python -m sitl`` (the real autopilot) driven by
pymavlink's ``mavutil`` as a user script would, by MAVProxy as a user would (commands typed on its
stdin, its ``rc`` overrides too), and by several clients at once.

The MAVProxy test is skipped when ``mavproxy.py`` is not installed (``pip install --no-deps MAVProxy
pyserial``: nothing else is imported by a headless session).
"""
from __future__ import annotations

import csv
import math
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import free_udp_port, mavlink, mavutil, start_sitl, stop_sitl, wait_started

SPEEDUP = "5"
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
VEHICLES = [("hybrid_quadrotor", 20), ("hybrid_plane", mavlink.MAV_TYPE_FIXED_WING)]


@pytest.fixture(autouse=True)
def _needs_the_real_autopilot():
    real_autopilot_factory()


@pytest.fixture
def sitl(tmp_path):
    """Factory: ``python -m sitl`` (real autopilot) with one ``--out`` per requested port."""
    procs = []

    def start(vehicle="hybrid_quadrotor", n_outs=1, speedup=SPEEDUP):
        ports = [free_udp_port() for _ in range(n_outs)]
        outs = [a for p in ports for a in ("--out", f"udp:127.0.0.1:{p}")]
        proc = start_sitl("--vehicle", vehicle, "--speedup", speedup, "--log-dir", tmp_path, "--duration", "600",
                          *outs, controller=None)
        procs.append(proc)
        wait_started(proc)
        return ports
    yield start
    for proc in procs:
        code, out, err = stop_sitl(proc)
        assert code == 0, err


def connect(port, sysid=255, compid=190):
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=sysid, source_component=compid)
    return m


def recv(m, mtype, timeout=10.0, cond=None):
    """The next message of a type satisfying cond (recv_match with a deadline, as a script would)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = m.recv_match(type=mtype, blocking=True, timeout=max(0.01, min(0.5, end - time.monotonic())))
        if msg is not None and (cond is None or cond(msg)):
            return msg
    return None


def within(seconds, fn, *args):
    """Run a blocking pymavlink call (which has no timeout of its own) in a thread, with a deadline."""
    box = {}

    def run():
        box["r"] = fn(*args)
    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), f"{getattr(fn, '__name__', fn)} did not return within {seconds} s"
    return box.get("r")


def truth_rows(log_dir, until=None, timeout=10.0):
    """The rows of a running emulator's truth.csv, once ``until(last row)`` holds (the file trails the
    flight by up to half a second of wall time: its rows are formatted in blocks by a writer process)."""
    end = time.monotonic() + timeout
    while True:
        with open(Path(log_dir) / "truth.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        if until is None or (rows and until(rows[-1])) or time.monotonic() > end:
            return rows
        time.sleep(0.1)


# -- 1. pymavlink mavutil, as a user script -------------------------------------------------------------------

@pytest.mark.parametrize("vehicle, mav_type", VEHICLES)
def test_mavutil_script(sitl, vehicle, mav_type):
    (port,) = sitl(vehicle)
    m = connect(port)
    try:
        hb = within(30.0, m.wait_heartbeat)
        assert hb.type == mav_type and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert m.target_system == 1             # (mavutil leaves target_component 0: any component)
        assert m.flightmode == "QHOVER"
        for name in ("GUIDED", "QHOVER", "GUIDED"):
            m.set_mode(name)
            ack = recv(m, "COMMAND_ACK", 5.0, lambda a: a.command == mavlink.MAV_CMD_DO_SET_MODE)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            assert recv(m, "HEARTBEAT", 5.0, lambda h: mavutil.mode_string_v10(h) == name) is not None
            assert m.flightmode == name
        m.arducopter_arm()
        within(10.0, m.motors_armed_wait)
        assert m.motors_armed()
        att = recv(m, "ATTITUDE")
        gp = recv(m, "GLOBAL_POSITION_INT")
        hud = recv(m, "VFR_HUD")
        assert att is not None and gp is not None and hud is not None
        assert abs(gp.lat * 1e-7 + 35.363261) < 1e-5 and abs(gp.lon * 1e-7 - 149.165230) < 1e-5
        assert abs(hud.alt - gp.alt / 1000.0) < 0.01
        m.mav.command_long_send(m.target_system, m.target_component, mavlink.MAV_CMD_NAV_TAKEOFF, 0,
                                0, 0, 0, 0, 0, 0, 5.0)
        ack = recv(m, "COMMAND_ACK", 5.0, lambda a: a.command == mavlink.MAV_CMD_NAV_TAKEOFF)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert recv(m, "GLOBAL_POSITION_INT", 30.0, lambda g: g.relative_alt > 4000) is not None
        assert recv(m, "VFR_HUD", 5.0, lambda h: h.alt > 584 + 3.5) is not None
        m.set_mode("QLAND")
        assert recv(m, "HEARTBEAT", 40.0, lambda h: not h.base_mode & ARMED) is not None
        assert not m.motors_armed() and m.flightmode == "QLAND"
    finally:
        m.close()


# -- 2. MAVProxy, commands typed on its stdin --------------------------------------------------------------------

def _mavproxy_script() -> str | None:
    """MAVProxy's ``mavproxy.py`` for this interpreter to run: the one installed beside it, else one
    on PATH that is a Python script (None: neither). A ``mavproxy.py`` on PATH may be another
    installation's launcher, e.g. a pyenv shim, a shell script this interpreter cannot run."""
    own = Path(sys.executable).with_name("mavproxy.py")
    if own.exists():
        return str(own)
    found = shutil.which("mavproxy.py")
    if found is None:
        return None
    with open(found, "rb") as fh:
        first = fh.readline()
    return found if first.startswith(b"#!") and b"python" in first else None


class MavProxy:
    def __init__(self, master_port, workdir: Path):
        exe = _mavproxy_script()
        if exe is None:
            pytest.skip("MAVProxy is not installed (pip install --no-deps MAVProxy pyserial)")
        workdir.mkdir(parents=True, exist_ok=True)
        self.out_path = workdir / "mavproxy.out"
        self.out = open(self.out_path, "w")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, exe, "--master", f"udpin:127.0.0.1:{master_port}",
                                      "--state-basedir", str(workdir)],
                                     stdin=subprocess.PIPE, stdout=self.out, stderr=subprocess.STDOUT,
                                     text=True, cwd=workdir, env=env)

    def type(self, line):
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def text(self):
        return self.out_path.read_text(errors="replace")

    def wait_output(self, needle, timeout=30.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if needle in self.text():
                return True
            assert self.proc.poll() is None, f"mavproxy.py exited:\n{self.text()}"
            time.sleep(0.1)
        return False

    def close(self):
        if self.proc.poll() is None:
            try:
                self.type("exit")
            except (BrokenPipeError, OSError):
                pass
            try:
                self.proc.wait(10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.out.close()


@pytest.mark.parametrize("vehicle", ["hybrid_quadrotor", "hybrid_plane"])
def test_mavproxy_arm_takeoff_goto_land(sitl, tmp_path, vehicle):
    gcs_port, watch_port = sitl(vehicle, n_outs=2)
    watch = connect(watch_port, sysid=254)          # our side: a silent listener on the second --out
    mp = MavProxy(gcs_port, tmp_path / "mavproxy")
    try:
        within(30.0, watch.wait_heartbeat)
        assert mp.wait_output("Detected vehicle 1:1"), mp.text()
        mp.type("mode GUIDED")
        assert recv(watch, "HEARTBEAT", 10.0, lambda h: mavutil.mode_string_v10(h) == "GUIDED") is not None, mp.text()
        mp.type("arm throttle")
        assert recv(watch, "HEARTBEAT", 10.0, lambda h: h.base_mode & ARMED) is not None, mp.text()
        mp.type("takeoff 8")
        assert recv(watch, "GLOBAL_POSITION_INT", 40.0, lambda g: g.relative_alt > 7000) is not None, mp.text()
        # "guided LAT LON ALT" is a DO_REPOSITION COMMAND_INT while guided_use_reposition is on (MAVProxy
        # 1.8.75's default); off, it is ArduPilot's MISSION_ITEM_INT with current=2: both are flown
        # (the quadrotor tries the second)
        mp.type(f"set guided_use_reposition {1 if vehicle == 'hybrid_plane' else 0}")
        gp = recv(watch, "GLOBAL_POSITION_INT")
        lat, lon = -35.363261 + 10.0 / 111_000.0, 149.165230    # 10 m north of home
        mp.type(f"guided {lat:.7f} {lon:.7f} 8")
        assert recv(watch, "GLOBAL_POSITION_INT", 40.0,
                    lambda g: abs(g.lat - lat * 1e7) < 20 and abs(g.lon - lon * 1e7) < 20) is not None, mp.text()
        assert gp is not None
        mp.type("mode QLAND")
        assert recv(watch, "HEARTBEAT", 10.0, lambda h: mavutil.mode_string_v10(h) == "QLAND") is not None
        assert recv(watch, "HEARTBEAT", 60.0, lambda h: not h.base_mode & ARMED) is not None, mp.text()
        out = mp.text()
        assert "COMPONENT_ARM_DISARM: ACCEPTED" in out and "NAV_TAKEOFF: ACCEPTED" in out
        if vehicle == "hybrid_plane":
            assert "DO_REPOSITION: ACCEPTED" in out
    finally:
        mp.close()
        watch.close()
    rows = truth_rows(tmp_path, until=lambda r: r["armed"] == "0")
    assert any(r["armed"] == "1" for r in rows)
    assert max(-float(r["down_m"]) for r in rows) > 7.0
    last = rows[-1]
    assert last["armed"] == "0" and last["crashed"] == "0" and float(last["down_m"]) > -0.5
    assert abs(float(last["north_m"]) - 10.0) < 1.5 and abs(float(last["east_m"])) < 1.5


MISSION = Path(__file__).resolve().parents[2] / "gcs_scripts" / "missions" / "short_vtol.waypoints"


@pytest.mark.parametrize("vehicle", ["hybrid_quadrotor", "hybrid_plane"])
def test_mavproxy_loads_and_flies_a_waypoint_file(sitl, tmp_path, vehicle):
    """``wp load`` a QGC WPL 110 file (VTOL take-off, waypoint, timed loiter, VTOL land where it is),
    ``wp list`` it back, arm, ``mode AUTO``: the vehicle flies it and lands at the loiter point."""
    gcs_port, watch_port = sitl(vehicle, n_outs=2)
    watch = connect(watch_port, sysid=254)
    mp = MavProxy(gcs_port, tmp_path / "mavproxy")
    try:
        within(30.0, watch.wait_heartbeat)
        assert mp.wait_output("Detected vehicle 1:1"), mp.text()
        mp.type(f"wp load {MISSION}")
        assert mp.wait_output("Sent all 5 waypoints", 30.0) or mp.wait_output("Loaded 5", 1.0), mp.text()
        mp.type("wp list")
        assert mp.wait_output("Saved 5 waypoints", 30.0) or mp.wait_output("Requesting 5 waypoints", 1.0), mp.text()
        mp.type("arm throttle")
        assert recv(watch, "HEARTBEAT", 10.0, lambda h: h.base_mode & ARMED) is not None, mp.text()
        mp.type("mode AUTO")
        assert recv(watch, "HEARTBEAT", 10.0, lambda h: mavutil.mode_string_v10(h) == "AUTO") is not None, mp.text()
        reached = set()
        end = time.monotonic() + 90.0
        while time.monotonic() < end and not (4 in reached):
            msg = recv(watch, "MISSION_ITEM_REACHED", 5.0)
            if msg is not None:
                reached.add(msg.seq)
        assert reached == {1, 2, 3, 4}, (reached, mp.text())
        assert recv(watch, "HEARTBEAT", 30.0, lambda h: not h.base_mode & ARMED) is not None, mp.text()
    finally:
        mp.close()
        watch.close()
    last = truth_rows(tmp_path, until=lambda r: r["armed"] == "0")[-1]
    assert last["armed"] == "0" and last["crashed"] == "0" and float(last["down_m"]) > -0.5
    assert math.hypot(float(last["north_m"]) - 12.0, float(last["east_m"]) - 10.0) < 1.0


# -- 3. several clients at once ---------------------------------------------------------------------------------

def test_two_clients_each_get_telemetry_and_their_own_acks(sitl):
    gcs_port, api_port = sitl("hybrid_quadrotor", n_outs=2)
    ids = {"gcs": (255, 190), "api": (246, 191)}
    cl = {"gcs": connect(gcs_port, *ids["gcs"]), "api": connect(api_port, *ids["api"])}
    try:
        for m in cl.values():
            within(30.0, m.wait_heartbeat)
            for t in ("ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD"):
                assert recv(m, t, 5.0) is not None
        commands = [(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 100_000),
                    (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0),
                    (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15)]
        for cmd, p1, p2 in commands:
            for m in cl.values():             # both send the same command before either reads
                m.mav.command_long_send(1, 1, cmd, 0, p1, p2, 0, 0, 0, 0, 0)
            for name, m in cl.items():
                sysid, compid = ids[name]
                ack = recv(m, "COMMAND_ACK", 5.0,
                           lambda a: a.command == cmd and (a.target_system, a.target_component) == (sysid, compid))
                assert ack is not None, f"{name} got no ACK of {cmd} addressed to it"
                assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        for m in cl.values():
            assert recv(m, "HEARTBEAT", 5.0, lambda h: mavutil.mode_string_v10(h) == "GUIDED") is not None
        # a command from one client changes what the other sees; telemetry goes on to both
        cl["api"].arducopter_arm()
        for m in cl.values():
            assert recv(m, "HEARTBEAT", 5.0, lambda h: h.base_mode & ARMED) is not None
            assert recv(m, "ATTITUDE", 5.0) is not None
    finally:
        for m in cl.values():
            m.close()


#: MAVProxy's wait before it gives up on the parameter file and asks for PARAM_VALUEs: 12 retries of
#: its open a second apart (measured before the autopilot served MAVLink FTP: ~12.8 s to "Received")
MAVPROXY_PARAM_FALLBACK_S = 12.0


def test_mavproxy_loads_the_parameters_by_ftp_at_connect(sitl, tmp_path):
    """MAVProxy (its default modules: ftp and param) loads every parameter in one FTP transfer of
    ``@PARAM/param.pck?withdefaults=1`` at connect, well before its PARAM_REQUEST_LIST fallback
    would, and has the values the PARAM_VALUE list has."""
    gcs_port, watch_port = sitl("hybrid_quadrotor", n_outs=2)
    watch = connect(watch_port, sysid=254)
    within(30.0, watch.wait_heartbeat)
    listed, count = {}, None
    end = time.monotonic() + 20.0
    while (count is None or len(listed) < count) and time.monotonic() < end:
        watch.mav.param_request_list_send(1, 1)
        while True:
            pv = recv(watch, "PARAM_VALUE", 1.0)
            if pv is None:
                break
            listed[pv.param_id], count = pv.param_value, pv.param_count
    watch.close()
    assert count and len(listed) == count, listed
    t0 = time.monotonic()
    mp = MavProxy(gcs_port, tmp_path / "mavproxy")
    try:
        assert mp.wait_output(f"Received {count} parameters (ftp)", 30.0), mp.text()
        dt = time.monotonic() - t0
        assert dt < MAVPROXY_PARAM_FALLBACK_S / 2, f"parameters loaded {dt:.1f} s after MAVProxy started"
        assert mp.wait_output("Saved", 5.0), mp.text()
        saved = dict(line.split() for line in (tmp_path / "mavproxy" / "mav.parm").read_text().splitlines()
                     if line.strip())
        assert sorted(saved) == sorted(listed)
        for name, value in listed.items():
            assert float(saved[name]) == pytest.approx(value, rel=1e-6, abs=1e-6), name
        assert "ftp open failed" not in mp.text() and "FTP: burst Nack" not in mp.text()
    finally:
        mp.close()


def _wpl(path, items):
    """A QGC WPL 110 file of ``(frame, command, param1, lat, lon, alt)`` items."""
    lines = ["QGC WPL 110"] + [f"{k}\t0\t{fr}\t{cmd}\t{p1}\t0\t0\t0\t{lat:.7f}\t{lon:.7f}\t{alt}\t1"
                               for k, (fr, cmd, p1, lat, lon, alt) in enumerate(items)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_mavproxy_loads_a_fence_and_rally_points_and_enables_the_fence(sitl, tmp_path):
    """MAVProxy's fence and rally modules (loaded by default) upload and list their items by the
    mission protocol (the MISSION_FENCE/RALLY capabilities), ``fence enable`` enables it
    (DO_FENCE_ENABLE), and the SYS_STATUS geofence bits never read as a breach."""
    gcs_port, watch_port = sitl("hybrid_quadrotor", n_outs=2)
    watch = connect(watch_port, sysid=254)
    mp = MavProxy(gcs_port, tmp_path / "mavproxy")
    lat0, lon0, d = -35.363261, 149.165230, 20.0 / 111_000.0
    square = [(lat0 - d, lon0 - d), (lat0 - d, lon0 + d), (lat0 + d, lon0 + d), (lat0 + d, lon0 - d)]
    fence = _wpl(tmp_path / "fence.txt", [(0, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 4, la, lo, 0)
                                          for la, lo in square])
    rally = _wpl(tmp_path / "rally.txt", [(3, mavlink.MAV_CMD_NAV_RALLY_POINT, 0, lat0 + d / 2, lon0, 15)])
    try:
        within(30.0, watch.wait_heartbeat)
        assert mp.wait_output("Detected vehicle 1:1"), mp.text()
        mp.type(f"fence load {fence}")
        assert mp.wait_output("Loaded 4 fence items from", 10.0), mp.text()
        mp.type(f"rally load {rally}")
        assert mp.wait_output("Loaded 1 rally items from", 10.0) or mp.wait_output("Loaded 1 rally", 1.0), mp.text()
        assert mp.wait_output("fence present", 10.0), mp.text()
        mp.type("fence list")
        assert mp.wait_output("Loaded 4 fence items in", 10.0), mp.text()
        mp.type("fence enable")
        assert mp.wait_output("fence enabled", 10.0), mp.text()
        ss = recv(watch, "SYS_STATUS", 5.0, lambda m: m.onboard_control_sensors_enabled & mavlink.MAV_SYS_STATUS_GEOFENCE)
        assert ss is not None and ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_GEOFENCE
        assert recv(watch, "FENCE_STATUS", 5.0) is not None
        time.sleep(1.0)
        assert "fence breach" not in mp.text(), mp.text()
    finally:
        mp.close()
        watch.close()


def test_mavproxy_rc_override_flies_loiter(sitl, tmp_path):
    """MAVProxy's ``rc`` command (RC_CHANNELS_OVERRIDE at its 10 Hz) flies the tail-sitter in LOITER:
    channel 2 low is the pitch stick forward, north along its heading; released (``rc 2 0``) it stops
    and holds.  RC_CHANNELS shows the override meanwhile."""
    gcs_port, watch_port = sitl("hybrid_quadrotor", n_outs=2)
    watch = connect(watch_port, sysid=254)
    mp = MavProxy(gcs_port, tmp_path / "mavproxy")
    try:
        within(30.0, watch.wait_heartbeat)
        assert mp.wait_output("Detected vehicle 1:1"), mp.text()
        mp.type("mode GUIDED")
        assert recv(watch, "HEARTBEAT", 10.0, lambda h: mavutil.mode_string_v10(h) == "GUIDED") is not None
        mp.type("arm throttle")
        assert recv(watch, "HEARTBEAT", 10.0, lambda h: h.base_mode & ARMED) is not None, mp.text()
        mp.type("takeoff 8")
        assert recv(watch, "GLOBAL_POSITION_INT", 40.0, lambda g: g.relative_alt > 7000) is not None, mp.text()
        mp.type("mode LOITER")
        assert recv(watch, "HEARTBEAT", 10.0, lambda h: mavutil.mode_string_v10(h) == "LOITER") is not None
        start = recv(watch, "LOCAL_POSITION_NED")
        mp.type("rc 2 1000")
        assert recv(watch, "RC_CHANNELS", 10.0, lambda m: m.chan2_raw == 1000) is not None, mp.text()
        moving = recv(watch, "LOCAL_POSITION_NED", 40.0, lambda p: p.x - start.x > 15.0)
        assert moving is not None and abs(moving.vx - 3.0) < 0.4 and abs(moving.y - start.y) < 1.5, moving
        mp.type("rc 2 0")
        assert recv(watch, "RC_CHANNELS", 10.0, lambda m: m.chan2_raw == 1500) is not None, mp.text()
        held = recv(watch, "LOCAL_POSITION_NED", 40.0, lambda p: math.hypot(p.vx, p.vy) < 0.1)
        assert held is not None
        later = recv(watch, "LOCAL_POSITION_NED", 10.0, lambda p: p.time_boot_ms > held.time_boot_ms + 5000)
        print(f"\nMAVProxy rc 2 1000 in LOITER: {moving.vx:.2f} m/s north; released, held "
              f"{math.hypot(later.x - held.x, later.y - held.y):.2f} m over 5 s")
        assert math.hypot(later.x - held.x, later.y - held.y) < 0.5
    finally:
        mp.close()
        watch.close()
