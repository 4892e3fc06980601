"""A fleet (``python -m sitl --count 10``, the real autopilot): each pymavlink client sees only its own
vehicle on its own port, and flies it; the others are unaffected.

Ports by the fleet's rule: vehicle i sends to ``--out`` port + 20 * i (docs/emulator.md, *Fleets*).
"""
from __future__ import annotations

import asyncio
import math
import random
import re

import pytest

from sitl.fleet import PORT_STRIDE, offset_home
from sitl.geodesy import DEFAULT_HOME
from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import Beats, Client, mavlink, start_sitl, stop_sitl, wait_started

N = 10
SPEEDUP = "2"
NAN = float("nan")


def clients_on_the_port_rule(n: int, stride: int = PORT_STRIDE):
    """n pymavlink ``udpin`` clients on ports base + stride * i (a base where all n are free)."""
    rnd = random.Random()
    for _ in range(50):
        base = rnd.randrange(20_000, 60_000 - stride * n)
        clients = []
        try:
            for i in range(n):
                clients.append(Client(base + stride * i))
            return base, clients
        except OSError:
            for c in clients:
                c.close()
    raise AssertionError("no free run of UDP ports")


def command(c, sysid, cmd, *params):
    """COMMAND_LONG to ``sysid``, its ACK's result (the backlog of telemetry read while the test
    talked to the other vehicles is dropped first, or the ACK would wait behind it)."""
    c.drain()
    ack, _ = c.command_long(cmd, *params, target=(sysid, 1), timeout=10.0)
    return None if ack is None else ack.result


def systems(msgs) -> set:
    """The system ids the messages come from (messages this pymavlink cannot decode carry none)."""
    return {m.get_srcSystem() for m in msgs if not m.get_type().startswith("UNKNOWN")}


def armed(hb) -> bool:
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def sent_stamps(tlog, sysid: int) -> list:
    """(sim-clock stamp in us, message id) of every packet system ``sysid`` sent, from a tlog."""
    raw, out, k = tlog.read_bytes(), [], 0
    while k + 8 + 12 <= len(raw):
        us = int.from_bytes(raw[k:k + 8], "big")
        p = raw[k + 8:]
        assert p[0] == 0xFD, k
        size = 12 + p[1] + (13 if p[2] & 1 else 0)
        if p[5] == sysid:
            out.append((us, p[7] | p[8] << 8 | p[9] << 16))
        k += 8 + size
    return out


def check_staggered_streams(tlog, i: int):
    """Vehicle ``i`` of a fleet sends its streams ``i`` ticks (10 ms) after vehicle 0's, at their rates:
    every ATTITUDE (10 Hz) at ``i * 10 ms`` past a tenth of a second of its sim clock and, but vehicle 0
    (whose streams are a single run's: a HEARTBEAT sent out of turn, on arming or a mode change,
    restarts its period), nine HEARTBEATs in ten (the others sent out of turn) at ``i * 10 ms`` past a
    second."""
    sent = sent_stamps(tlog, i + 1)
    t0 = sent[0][0]                           # its first packet: the HEARTBEAT of its first tick
    span_s = (sent[-1][0] - t0) * 1e-6
    att = [t - t0 for t, m in sent if m == mavlink.MAVLINK_MSG_ID_ATTITUDE]
    assert all((t - i * 10_000) % 100_000 == 0 for t in att), (i, att[:5])
    assert abs(len(att) - 10 * span_s) <= 2, (i, len(att), span_s)
    hb = [t - t0 for t, m in sent if m == mavlink.MAVLINK_MSG_ID_HEARTBEAT]
    on_phase = sum(1 for t in hb if (t - i * 10_000) % 1_000_000 == 0)
    assert span_s - 2 <= len(hb) <= span_s + 12, (i, len(hb), span_s)
    if i:
        assert on_phase >= 0.9 * span_s - 1, (i, on_phase, len(hb), span_s)


@pytest.mark.slow
def test_a_fleet_of_ten_each_client_sees_and_flies_its_own_vehicle(tmp_path):
    real_autopilot_factory()
    base, clients = clients_on_the_port_rule(N)
    proc = start_sitl("--count", N, "--speedup", SPEEDUP, "--out", f"udp:127.0.0.1:{base}", "--duration", "900",
                      "--log-dir", tmp_path, controller=None)
    beats = []
    targets = [(6.0 + i, -4.0 + 0.5 * i, 6.0 + 0.5 * i) for i in range(N)]       # north, east, alt of each
    try:
        banner = wait_started(proc)
        assert f"fleet of {N} vehicles" in banner
        # each client: its own vehicle's HEARTBEAT, and nothing from any other system
        for i, c in enumerate(clients):
            hb = c.wait_heartbeat(60.0)
            assert hb.get_srcSystem() == i + 1 and hb.type == 20
        for i, c in enumerate(clients):
            c.drain()
            srcs = systems(c.collect(0.5))
            assert srcs == {i + 1}, f"client {i} heard systems {srcs}"
        beats = [Beats(c.m) for c in clients]

        # one vehicle flies; the others stay on the ground, disarmed
        k = 3
        ck = clients[k]
        assert command(ck, k + 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert command(ck, k + 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, targets[k][2]) == 0
        ck.drain()
        assert ck.wait("GLOBAL_POSITION_INT", 60.0, lambda m: m.relative_alt > 1000 * (targets[k][2] - 1)) is not None
        for i, c in enumerate(clients):
            if i == k:
                continue
            c.drain()
            hb = c.wait("HEARTBEAT", 10.0, lambda m: m.get_srcSystem() == i + 1)
            lp = c.wait("LOCAL_POSITION_NED", 10.0)
            assert hb is not None and not armed(hb), f"vehicle {i} armed"
            assert lp is not None and abs(lp.z) < 0.5, f"vehicle {i} left the ground: {lp}"

        # now every vehicle: arm, take off, go to its own point (its own home + its own offset)
        for i, c in enumerate(clients):
            if i == k:
                continue
            assert command(c, i + 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0, i
            assert command(c, i + 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, targets[i][2]) == 0, i
        for i, c in enumerate(clients):
            c.drain()
            assert c.wait("GLOBAL_POSITION_INT", 60.0, lambda m: m.relative_alt > 1000 * (targets[i][2] - 1)), i
        for i, c in enumerate(clients):
            n, e, alt = targets[i]
            lat, lon, _ = offset_home(DEFAULT_HOME, n, e + 10.0 * i)      # vehicle i's home is 10 m * i east
            c.drain()
            ack, _ = c.command_int(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                   -1, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, NAN,
                                   int(round(lat * 1e7)), int(round(lon * 1e7)), alt, target=(i + 1, 1),
                                   timeout=10.0)
            assert ack is not None and ack.result == 0, i
        for i, c in enumerate(clients):
            n, e, alt = targets[i]

            def there(m, n=n, e=e, alt=alt):
                return math.hypot(m.x - n, m.y - e) < 1.0 and abs(-m.z - alt) < 1.0 and math.hypot(m.vx, m.vy) < 0.5
            c.drain()
            assert c.wait("LOCAL_POSITION_NED", 90.0, there) is not None, f"vehicle {i} did not reach {targets[i]}"
        # and each still hears only itself
        for i, c in enumerate(clients):
            c.drain()
            assert systems(c.collect(0.3)) == {i + 1}
    finally:
        for b in beats:
            b.stop()
        code, out, err = stop_sitl(proc, timeout=60.0)
        for c in clients:
            c.close()
    assert code == 0, err
    # a summary line per vehicle, a log folder per vehicle, each truth.csv its own flight
    lines = [ln for ln in out.splitlines() if re.match(r"hybrid-sitl: vehicle \d+ sysid \d+ ", ln)]
    assert len(lines) == N, out
    assert "hybrid-sitl: fleet stopped" in out
    assert (tmp_path / "fleet.json").is_file()
    for i in range(N):
        d = tmp_path / f"vehicle-{i + 1}"
        assert (d / "flight.tlog").stat().st_size > 0 and (d / "run.json").is_file()
        rows = (d / "truth.csv").read_text().splitlines()
        head, last = rows[0].split(","), dict(zip(rows[0].split(","), rows[-1].split(",")))
        assert "north_m" in head
        n, e, alt = targets[i]
        assert math.hypot(float(last["north_m"]) - n, float(last["east_m"]) - e) < 1.5, (i, last)
        assert abs(-float(last["down_m"]) - alt) < 1.5, (i, last)
        check_staggered_streams(d / "flight.tlog", i)


async def _fly_three_with_mavsdk(ports, grpc_ports, alts, log):
    from mavsdk_grpc import System
    from tests.integration.test_mavsdk import first
    drones = [System(port=g) for g in grpc_ports]
    try:
        for d, p in zip(drones, ports):
            await d.connect(system_address=f"udpin://127.0.0.1:{p}")
        homes = []
        for d in drones:
            await first(d.core.connection_state(), lambda s: s.is_connected, 30.0)
            await first(d.telemetry.health(), lambda h: h.is_armable and h.is_home_position_ok, 30.0)
            homes.append(await first(d.telemetry.home()))
        log.append("connected")

        async def fly(d, alt):
            await d.action.set_takeoff_altitude(alt)
            await d.action.arm()
            await d.action.takeoff()
            await first(d.telemetry.position(), lambda p: p.relative_altitude_m > alt - 0.6, 90.0)
            return (await first(d.telemetry.position_velocity_ned())).position
        # one after the other: while the first climbs the others stay on the ground
        first_up = await fly(drones[0], alts[0])
        for d in drones[1:]:
            assert not await first(d.telemetry.in_air()) and not await first(d.telemetry.armed())
        log.append("one flying")
        rest = await asyncio.gather(*(fly(d, a) for d, a in zip(drones[1:], alts[1:])))
        log.append("all flying")
        final = [(await first(d.telemetry.position())).relative_altitude_m for d in drones]
        return homes, [first_up] + list(rest), final
    finally:
        for d in drones:
            d._stop_mavsdk_server()


@pytest.mark.slow
def test_mavsdk_flies_each_vehicle_of_a_fleet_of_three(tmp_path):
    """Three mavsdk_servers, one per vehicle's port (the PX4 persona): each sees its own vehicle
    (its own home, 10 m apart) and takes it to its own altitude."""
    from tests.integration.conftest import need_client
    from tests.integration.mav_helpers import free_tcp_port
    from tests.integration.test_mavsdk import HAVE_MAVSDK, run_guarded
    need_client(HAVE_MAVSDK, "MAVSDK-Python", 'pip install mavsdk-grpc')
    real_autopilot_factory()
    base, clients = clients_on_the_port_rule(3)
    for c in clients:                 # the ports were free; mavsdk_server binds them itself
        c.close()
    ports = [base + PORT_STRIDE * i for i in range(3)]
    proc = start_sitl("--count", 3, "--persona", "px4", "--speedup", "2", "--out", f"udp:127.0.0.1:{base}",
                      "--duration", "900", "--log-dir", tmp_path, controller=None)
    alts, log = [5.0, 7.0, 9.0], []
    try:
        wait_started(proc)
        homes, ups, final = run_guarded(_fly_three_with_mavsdk(ports, [free_tcp_port() for _ in range(3)], alts, log),
                                        300.0, log)
    finally:
        code, out, err = stop_sitl(proc, timeout=60.0)
    assert code == 0, err
    for i, h in enumerate(homes):
        lat, lon, _ = offset_home(DEFAULT_HOME, 0.0, 10.0 * i)
        assert abs(h.latitude_deg - lat) < 1e-6 and abs(h.longitude_deg - lon) < 2e-6, (i, h)
    for i, (p, alt) in enumerate(zip(final, alts)):
        assert abs(p - alt) < 1.0, (i, final)


def test_ctrl_c_stops_every_vehicle_and_closes_its_logs(tmp_path):
    """SIGINT: every vehicle stops at its next tick, each writes its run.json, exit status 0."""
    import json
    import signal
    base, clients = clients_on_the_port_rule(3)
    proc = start_sitl("--count", 3, "--speedup", "1", "--out", f"udp:127.0.0.1:{base}", "--log-dir", tmp_path)
    try:
        wait_started(proc)
        for i, c in enumerate(clients):
            assert c.wait_heartbeat(30.0).get_srcSystem() == i + 1
        clients[0].collect(0.5)
    finally:
        code, out, err = stop_sitl(proc, signal.SIGINT)
        for c in clients:
            c.close()
    assert code == 0, err
    assert len(re.findall(r"vehicle \d sysid \d \(hybrid_quadrotor\) stopped \(signal SIGINT\)", out)) == 3, out
    assert "fleet stopped (signal SIGINT)" in out
    for i in range(3):
        info = json.loads((tmp_path / f"vehicle-{i + 1}" / "run.json").read_text())
        assert info["sysid"] == i + 1 and info["outs"] == [["127.0.0.1", base + PORT_STRIDE * i]]
        assert info["stats"]["stop_reason"] == "signal SIGINT" and info["stats"]["ticks"] > 0
        assert (tmp_path / f"vehicle-{i + 1}" / "truth.csv").read_text().count("\n") > 1
    fleet = json.loads((tmp_path / "fleet.json").read_text())
    assert [v["sysid"] for v in fleet["vehicles"]] == [1, 2, 3]


def test_a_port_taken_stops_the_start_in_one_line(tmp_path):
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    taken = s.getsockname()[1]
    try:
        # vehicle 1 would listen on the taken port
        proc = start_sitl("--count", 2, "--out", "none", "--listen", f"udp:127.0.0.1:{taken - PORT_STRIDE}",
                          "--no-logs", "--duration", "5")
        out, err = proc.communicate(timeout=120)
    finally:
        s.close()
    assert proc.returncode == 2, out + err
    # (another test's emulator running as system id 1 at the same moment adds its warning line:
    # that one is about the machine, not this start)
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("warning: another emulator runs")]
    assert len(lines) == 1 and lines[0].startswith("error:") and str(taken) in lines[0], err


@pytest.mark.slow
def test_mavproxy_per_vehicle_of_a_fleet(tmp_path):
    """A MAVProxy on each of two vehicles' ports detects only its own vehicle and arms it; the other
    vehicle stays disarmed (seen on each vehicle's second --out by a silent pymavlink listener)."""
    from tests.integration.test_clients import MavProxy
    real_autopilot_factory()
    watch_base, watchers = clients_on_the_port_rule(2)          # the second --out of each vehicle
    base = watch_base + 1                                       # the first: MAVProxy's (free: checked below)
    import socket
    for i in range(2):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("127.0.0.1", base + PORT_STRIDE * i))
        except OSError:
            pytest.skip("the port next to a free one is taken")
        finally:
            s.close()
    proc = start_sitl("--count", 2, "--speedup", "2", "--out", f"udp:127.0.0.1:{base}",
                      "--out", f"udp:127.0.0.1:{watch_base}", "--duration", "600", "--log-dir", tmp_path,
                      controller=None)
    proxies = []
    try:
        wait_started(proc)
        for i, w in enumerate(watchers):
            assert w.wait_heartbeat(30.0).get_srcSystem() == i + 1
        proxies = [MavProxy(base + PORT_STRIDE * i, tmp_path / f"mavproxy-{i}") for i in range(2)]
        for i, mp in enumerate(proxies):
            assert mp.wait_output(f"Detected vehicle {i + 1}:1"), mp.text()
        proxies[1].type("arm throttle")
        w0, w1 = watchers
        w1.drain()
        assert w1.wait("HEARTBEAT", 15.0, lambda h: armed(h)) is not None, proxies[1].text()
        w0.drain()
        hb = w0.wait("HEARTBEAT", 10.0)
        assert hb is not None and not armed(hb)
        for i, mp in enumerate(proxies):
            other = 2 - i
            assert f"Detected vehicle {other}:1" not in mp.text(), mp.text()
        assert "COMPONENT_ARM_DISARM: ACCEPTED" in proxies[1].text()
    finally:
        for mp in proxies:
            mp.close()
        code, out, err = stop_sitl(proc, timeout=60.0)
        for w in watchers:
            w.close()
    assert code == 0, err


def test_a_fleet_file_mixes_vehicles_personas_and_ports(tmp_path):
    """A fleet file: a tail-sitter and a quadplane (PX4 persona) on ports it names, each its own system id."""
    a, ca = clients_on_the_port_rule(1)
    b, cb = clients_on_the_port_rule(1)
    f = tmp_path / "fleet.toml"
    f.write_text(f'[[vehicle]]\nvehicle = "hybrid_quadrotor"\nsysid = 5\nout = ["udp:127.0.0.1:{a}"]\n\n'
                 f'[[vehicle]]\nvehicle = "hybrid_plane"\nsysid = 9\nout = ["udp:127.0.0.1:{b}"]\npersona = "px4"\n'
                 'offset_m = [30, 0]\n')
    proc = start_sitl("--fleet", f, "--no-logs", "--duration", "600")
    try:
        banner = wait_started(proc)
        assert "fleet of 2 vehicles" in banner
        hq, hp = ca[0].wait_heartbeat(30.0), cb[0].wait_heartbeat(30.0)
        assert (hq.get_srcSystem(), hq.type) == (5, 20)                          # VTOL tail-sitter
        assert hp.get_srcSystem() == 9 and hp.type != hq.type                  # the quadplane
        assert hq.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and hp.autopilot == mavlink.MAV_AUTOPILOT_PX4
        gp = cb[0].wait("GLOBAL_POSITION_INT", 10.0)
        lat, lon, _ = offset_home(DEFAULT_HOME, 30.0, 0.0)
        assert abs(gp.lat - lat * 1e7) < 20 and abs(gp.lon - lon * 1e7) < 20
    finally:
        code, out, err = stop_sitl(proc)
        for c in ca + cb:
            c.close()
    assert code == 0, err
