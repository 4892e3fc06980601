"""A bad link between a ground station and ``python -m sitl`` (real autopilot), over UDP on 127.0.0.1:
a small proxy in the test drops 30 % of the packets both ways (a goto still completes), or cuts the
link altogether (the GCS failsafe acts; when the link returns the vehicle obeys again).

The client is pymavlink, written as a careful ground station is: commands repeated until their
COMMAND_ACK arrives, heartbeats at 5 Hz.
"""
from __future__ import annotations

import math
import random
import socket
import threading
import time

import pytest

from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import free_udp_port, mavlink, mavutil, start_sitl, stop_sitl, wait_started

M = mavlink
SPEEDUP = "5"
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED


class LossyProxy:
    """UDP relay SITL <-> client dropping a fraction of the datagrams each way (seeded), or all when cut.

    The SITL sends to ``sitl_side`` (its --out); the client listens on ``client_port`` and its
    replies, arriving at the proxy's client-side socket, go back to the SITL's source address.
    """

    def __init__(self, client_port: int, loss: float, seed: int = 1):
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", 0))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        for s in (self.a, self.b):
            s.settimeout(0.05)
        self.sitl_side = self.a.getsockname()[1]
        self.client = ("127.0.0.1", client_port)
        self.sitl_addr = None
        self.loss = loss
        self.cut = False
        self.rng = {"up": random.Random(seed), "down": random.Random(seed + 1)}   # one sequence per way
        self.counts = {"up": [0, 0], "down": [0, 0]}       # [forwarded, dropped]
        self._stop = False
        self.threads = [threading.Thread(target=self._pump, args=(self.a, "down"), daemon=True),
                        threading.Thread(target=self._pump, args=(self.b, "up"), daemon=True)]
        for t in self.threads:
            t.start()

    def _pump(self, sock, way):
        while not self._stop:
            try:
                data, addr = sock.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            if way == "down":
                self.sitl_addr = addr
            if self.cut or self.rng[way].random() < self.loss:
                self.counts[way][1] += 1
                continue
            self.counts[way][0] += 1
            try:
                if way == "down":
                    self.b.sendto(data, self.client)
                elif self.sitl_addr is not None:
                    self.a.sendto(data, self.sitl_addr)
            except OSError:
                pass

    def close(self):
        self._stop = True
        for t in self.threads:
            t.join(1.0)
        self.a.close()
        self.b.close()


class Station:
    """A pymavlink ground station that repeats commands until acknowledged and beats at 5 Hz."""

    def __init__(self, port: int):
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        self._hb = 0.0
        self.texts: list[str] = []
        self.last: dict = {}

    def pump(self, timeout=0.05):
        if time.monotonic() - self._hb > 0.2:
            self._hb = time.monotonic()
            self.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        msg = self.m.recv_match(blocking=True, timeout=timeout)
        if msg is not None:
            t = msg.get_type()
            self.last[t] = msg
            if t == "STATUSTEXT":
                self.texts.append(msg.text)
        return msg

    def wait(self, cond, timeout: float, what: str):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.pump()
            if msg is not None and cond(msg):
                return msg
        raise AssertionError(f"timed out waiting for {what}; texts: {self.texts[-10:]}")

    def command(self, cmd, *params, tries: int = 30, is_int=False, frame=0):
        p = list(params) + [0.0] * (7 - len(params))
        for k in range(tries):
            if is_int:
                self.m.mav.command_int_send(1, 1, frame, cmd, 0, 0, *p[:4], int(p[4]), int(p[5]), p[6])
            else:
                self.m.mav.command_long_send(1, 1, cmd, k, *p)
            end = time.monotonic() + 0.4
            while time.monotonic() < end:
                msg = self.pump()
                if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
                    return msg.result
        raise AssertionError(f"no COMMAND_ACK for {cmd} after {tries} tries")

    def set_param(self, name, value, tries=30):
        for _ in range(tries):
            self.m.mav.param_set_send(1, 1, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
            end = time.monotonic() + 0.4
            while time.monotonic() < end:
                msg = self.pump()
                if msg is not None and msg.get_type() == "PARAM_VALUE" and msg.param_id == name:
                    return msg.param_value
        raise AssertionError(f"no PARAM_VALUE for {name}")

    def local(self):
        return self.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED", 5.0, "LOCAL_POSITION_NED")


@pytest.fixture
def lossy_sitl(tmp_path):
    real_autopilot_factory()
    made = []

    def make(loss: float, vehicle="hybrid_quadrotor"):
        client_port = free_udp_port()
        proxy = LossyProxy(client_port, loss)
        proc = start_sitl("--vehicle", vehicle, "--speedup", SPEEDUP, "--log-dir", tmp_path, "--duration", "600",
                          "--out", f"udp:127.0.0.1:{proxy.sitl_side}", controller=None)
        made.append((proc, proxy))
        wait_started(proc)
        return proxy, Station(client_port)
    yield make
    for proc, proxy in made:
        code, out, err = stop_sitl(proc)
        proxy.close()
        assert code == 0, err


def _goto(st: Station, north, east, alt):
    """GUIDED and a DO_REPOSITION (COMMAND_INT, relative altitude) to a point north/east of home."""
    home = st.wait(lambda m: m.get_type() == "HOME_POSITION", 20.0, "HOME_POSITION")
    lat = home.latitude * 1e-7 + north / 111_111.0
    lon = home.longitude * 1e-7 + east / (111_111.0 * math.cos(math.radians(home.latitude * 1e-7)))
    assert st.command(M.MAV_CMD_DO_REPOSITION, -1, M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, float("nan"),
                      int(lat * 1e7), int(lon * 1e7), alt, is_int=True,
                      frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) == M.MAV_RESULT_ACCEPTED


def _arrive(st: Station, north, east, down, timeout=90.0, tol=1.0):
    return st.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and math.dist((m.x, m.y, m.z), (north, east, down))
                   < tol and math.hypot(m.vx, m.vy) < 0.3, timeout, f"arrival at {(north, east, down)}")


def test_goto_completes_with_30_percent_loss_both_ways(lossy_sitl):
    proxy, st = lossy_sitl(0.30)
    st.wait(lambda m: m.get_type() == "HEARTBEAT", 30.0, "a HEARTBEAT")
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert st.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_ACCEPTED
    st.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > 9500, 60.0, "10 m")
    _goto(st, 15.0, -8.0, 10.0)
    pos = _arrive(st, 15.0, -8.0, -10.0)
    assert st.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    st.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & ARMED, 90.0, "disarmed after landing")
    up, down = proxy.counts["up"], proxy.counts["down"]
    print(f"\n30 % loss: arrived within {math.dist((pos.x, pos.y), (15.0, -8.0)):.2f} m; dropped "
          f"{down[1]}/{sum(down)} down, {up[1]}/{sum(up)} up")
    # the telemetry (about a thousand packets) shows the 30 %; the station's few dozen, roughly
    assert 0.25 < down[1] / sum(down) < 0.35 and sum(up) > 20 and 0.1 < up[1] / sum(up) < 0.5


def test_link_cut_triggers_the_gcs_failsafe_and_control_resumes(lossy_sitl, tmp_path):
    proxy, st = lossy_sitl(0.0)
    st.wait(lambda m: m.get_type() == "HEARTBEAT", 30.0, "a HEARTBEAT")
    assert st.set_param("FS_GCS_ACTION", 3) == 3.0           # hold
    assert st.set_param("FS_GCS_TIMEOUT", 0.5) == 0.5         # (and as much wall time: 2.5 sim s at 5x)
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert st.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_ACCEPTED
    st.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > 9500, 60.0, "10 m")
    _goto(st, 18.0, 0.0, 10.0)
    st.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.x > 1.0, 30.0, "on the way")
    proxy.cut = True                                          # nothing gets through for 4 s (20 sim s)
    end = time.monotonic() + 4.0
    while time.monotonic() < end:
        st.pump()
    proxy.cut = False
    hb = st.wait(lambda m: m.get_type() == "HEARTBEAT", 5.0, "a HEARTBEAT after the cut")
    assert mavutil.mode_string_v10(hb) == "QHOVER", "the failsafe should hold (FS_GCS_ACTION 3)"
    held = st.local()
    assert held.x < 16.0, "the vehicle should have stopped short of the target"
    # the link is back (our heartbeats reach it): commands are obeyed again
    if not any("restored" in t for t in st.texts):
        st.wait(lambda m: m.get_type() == "STATUSTEXT" and "restored" in m.text, 10.0, "GCS heartbeat restored")
    _goto(st, 5.0, 6.0, 12.0)
    _arrive(st, 5.0, 6.0, -12.0)
    assert st.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    st.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & ARMED, 90.0, "disarmed after landing")
    print(f"\nlink cut: held at N {held.x:.1f} m in QHOVER, then flew the next goto and landed")
    # the failsafe's STATUSTEXT, sent while the link was down, is in the vehicle's tlog
    log = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    texts = []
    while True:
        msg = log.recv_match(type="STATUSTEXT")
        if msg is None:
            break
        texts.append(msg.text)
    assert any("GCS failsafe" in t for t in texts), texts
