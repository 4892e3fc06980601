"""Floods do not blind the vehicle: input within a time and work budget per tick, bulk answers paced
and bounded, real clients not evicted by spam (in-process SITL over UDP on 127.0.0.1; the floods
come from a separate process, ``python -m bench.flood --sender``)."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import threading
import time

import pytest

from autopilot.mavlink.wire import _Endpoint, heartbeat_like
from autopilot.parameters import PARAMS
from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import PY, ROOT, Client, encoder, free_udp_port, mavlink, vehicle

#: ATTITUDE is 10 Hz: two periods and a half of slack for a loaded 2-core CI machine
MAX_GAP_S = 0.5


class Flood:
    """``python -m bench.flood --sender KIND`` in a process of its own, flooding 127.0.0.1:port."""

    def __init__(self, kind: str, port: int, rate: float, seconds: float, sources: int = 32):
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen([PY, "-m", "bench.flood", "--sender", kind, "--port", str(port), "--rate",
                                      str(rate), "--seconds", str(seconds), "--sources", str(sources)],
                                     cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline().strip()
        assert line == "start", f"the flood sender did not start: {line!r}"

    def result(self, timeout: float = 60.0) -> dict:
        out, _ = self.proc.communicate(timeout=timeout)
        return json.loads(out)


class Heartbeats(threading.Thread):
    """A ground station's HEARTBEAT at 2 Hz from ``client``'s socket."""

    def __init__(self, client: Client):
        super().__init__(daemon=True)
        self.c, self.halt = client, False
        self.start()

    def run(self):
        while not self.halt:
            self.c.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            time.sleep(0.5)

    def close(self):
        self.halt = True
        self.join(2.0)


def attitude_times(client: Client, seconds: float) -> list[float]:
    """Arrival times (wall) of the ATTITUDEs ``client`` receives in the next ``seconds``."""
    times = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = client.recv(0.05)
        if m is not None and m.get_type() == "ATTITUDE":
            times.append(time.monotonic())
    return times


def largest_gap(times, t0, t1) -> float:
    ts = [t0] + [t for t in times if t0 <= t <= t1] + [t1]
    return max(b - a for a, b in zip(ts, ts[1:]))


def listen_client(port: int) -> Client:
    return Client(port, sysid=254, connect=f"udpout:127.0.0.1:{port}")


@pytest.mark.parametrize("kind", ["random", "requests"])
def test_a_flood_at_real_time_keeps_the_telemetry_and_the_pace(make_rig, kind):
    """20 000 datagrams/s for 3 s from 32 source ports at the --listen port, random bytes or requests
    that each ask for an answer: the --out client and a listen client (its HEARTBEATs on the flooded
    socket) see no ATTITUDE gap over MAX_GAP_S, the loop does not slip, and a command is answered after."""
    lport = free_udp_port()
    r = make_rig(speedup=1.0, listens=(("127.0.0.1", lport),))
    lis = listen_client(lport)
    hb = Heartbeats(lis)
    try:
        assert lis.wait("ATTITUDE", 5.0) is not None, "the listen client gets no telemetry"
        rx_before = r.face.stats.rx_datagrams
        flood = Flood(kind, lport, rate=20_000, seconds=3.0)
        t0 = time.monotonic()
        got = {}

        def watch(name, c):
            got[name] = attitude_times(c, 3.0)
        th = threading.Thread(target=watch, args=("listen", lis), daemon=True)
        th.start()
        watch("out", r.client)
        th.join(5.0)
        t1 = t0 + 3.0
        sent = flood.result()
        st = r.face.stats
        assert sent["sent"] > 30_000 and st.rx_datagrams - rx_before > 1_000, (sent, st)   # the flood arrived
        for name, times in got.items():
            assert largest_gap(times, t0 + 0.2, t1) < MAX_GAP_S, (name, kind, largest_gap(times, t0, t1))
            assert len(times) > 20, (name, len(times))
        assert r.loop._slips == 0
        assert st.rx_budget_full > 0 or st.rx_shed_rate > 0 or st.rx_bad > 1_000    # it had to shed
        ack, _ = r.client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=5.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
    finally:
        hb.close()
        lis.close()


def _storm(n: int = 6500) -> bytes:
    """``n`` PARAM_REQUEST_LISTs (MAVLink 1, 10 bytes each) in one datagram."""
    mav = encoder()
    one = bytes(mav.param_request_list_encode(1, 1).pack(mav, force_mavlink1=True))
    assert len(one) == 10
    return one * n


def _param_values(c: Client, seconds: float) -> list:
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = c.recv(0.05)
        if m is not None and m.get_type() == "PARAM_VALUE":
            out.append(m)
    return out


def test_a_one_datagram_parameter_request_storm_gives_one_list(make_rig):
    """6,500 PARAM_REQUEST_LISTs in one datagram: at most two lists' worth of PARAM_VALUEs come back
    (one whole list, every index), to the requester only (not to the other client), paced over
    ticks while telemetry goes on; a normal list afterwards is complete."""
    Autopilot = real_autopilot_factory()
    lport = free_udp_port()
    r = make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), speedup=1.0, listens=(("127.0.0.1", lport),))
    c, lis = r.client, listen_client(lport)
    try:
        lis.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert lis.wait("ATTITUDE", 5.0) is not None
        c.drain()
        c.send_raw(_storm())
        got = {}
        th = threading.Thread(target=lambda: got.setdefault("listen", _param_values(lis, 2.0)), daemon=True)
        th.start()
        mine = _param_values(c, 2.0)
        th.join(5.0)
        n = len(PARAMS)
        assert n <= len(mine) <= 2 * n, len(mine)
        assert {m.param_index for m in mine} == set(range(n))
        assert got["listen"] == []                           # answers go to the requester
        st = r.face.stats
        assert st.param_lists_merged > 0 or st.rx_shed_cut > 0 or st.rx_carried > 0
        assert c.wait("ATTITUDE", 1.0) is not None
        # a ground station's ordinary download: the whole list, quickly
        c.drain()
        t0 = time.monotonic()
        c.m.mav.param_request_list_send(1, 1)
        seen = set()
        while len(seen) < n and time.monotonic() - t0 < 3.0:
            m = c.wait("PARAM_VALUE", 0.5)
            if m is not None:
                seen.add(m.param_index)
        assert len(seen) == n and time.monotonic() - t0 < 1.5, (len(seen), time.monotonic() - t0)
    finally:
        lis.close()


def test_spoofed_sources_do_not_evict_a_heartbeat_listen_client(make_rig):
    """32 source ports sending 1-byte datagrams never become peers; 32 sending valid packets (no
    HEARTBEAT) become ordinary peers but do not push out the listen client that sends HEARTBEATs, nor
    the --out peer: both keep their ATTITUDE at ~10/s."""
    lport = free_udp_port()
    r = make_rig(speedup=1.0, listens=(("127.0.0.1", lport),))
    lis = listen_client(lport)
    hb = Heartbeats(lis)
    spoofers = []
    try:
        assert lis.wait("ATTITUDE", 5.0) is not None
        ep = next(e for e in r.face.endpoints if e.label.startswith("listen"))
        me = next(a for a, p in ep.learned.items() if p[0])            # the listen client: a heartbeat peer
        for _ in range(32):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            spoofers.append(s)
        mav = encoder(200, 1)
        valid = bytes(mav.param_request_read_encode(77, 1, b"X", -1).pack(mav))     # for another system
        for payload in (b"\x00", valid):
            stop = time.monotonic() + 2.0
            times = []
            while time.monotonic() < stop:
                for s in spoofers:
                    s.sendto(payload, ("127.0.0.1", lport))
                m = lis.recv(0.02)
                if m is not None and m.get_type() == "ATTITUDE":
                    times.append(time.monotonic())
            rate = len(times) / 2.0
            assert rate > 7.0, (payload[:1], rate)
            spoofed = {s.getsockname() for s in spoofers}
            if payload == b"\x00":
                assert not spoofed & set(ep.learned), "garbage made a peer"
            else:
                assert len(spoofed & set(ep.learned)) == ep.MAX_LEARNED - 1     # every other slot
            assert me in ep.learned and ep.learned[me][0]
        times = attitude_times(r.client, 1.0)
        assert len(times) >= 7, len(times)                               # the --out peer too
    finally:
        hb.close()
        lis.close()
        for s in spoofers:
            s.close()


# ---------------------------------------------------------------------- the pieces, without the loop
def test_endpoint_tiers():
    """Heartbeat peers are evicted only by heartbeat peers not heard for HOLD_S; ordinary peers by
    anyone (the least recently heard first); fixed peers are never learned nor evicted."""
    fixed = ("127.0.0.1", 9)
    ep = _Endpoint(None, "listen", fixed=[fixed])
    hb = [("10.0.0.1", p) for p in range(ep.MAX_LEARNED)]
    for k, a in enumerate(hb):
        assert ep.learn(a, heartbeat=True, now=0.1 * k)
    assert not ep.learn(("10.0.0.2", 1), heartbeat=False, now=2.0)       # no room for an ordinary peer
    assert not ep.learn(("10.0.0.2", 2), heartbeat=True, now=2.0)        # all heard lately
    assert ep.learn(fixed, now=3.0) and fixed not in ep.learned
    late = ep.HOLD_S + 0.5
    for a in hb[1:]:
        ep.learn(a, now=late)                                            # heard again (any packet)
    assert ep.learn(("10.0.0.2", 2), heartbeat=True, now=late)           # hb[0] silent for > HOLD_S
    assert hb[0] not in ep.learned and ep.trusted(("10.0.0.2", 2)) and ep.trusted(fixed)
    # a table with ordinary peers: newcomers evict the least recently heard ordinary peer
    ep = _Endpoint(None, "listen")
    ep.learn(("10.0.0.9", 1), heartbeat=True, now=0.0)
    for p in range(100):
        assert ep.learn(("10.0.0.3", p), now=1.0 + p)
    assert len(ep.learned) == ep.MAX_LEARNED and ("10.0.0.9", 1) in ep.learned
    assert ("10.0.0.3", 99) in ep.learned and ("10.0.0.3", 0) not in ep.learned
    assert not ep.trusted(("10.0.0.3", 99))
    assert ep.peers()[0] == ("10.0.0.9", 1)


def test_token_buckets():
    """A trusted source may send TRUSTED_BURST packets at once and TRUSTED_RATE_PPS after; another
    source OTHER_BURST and OTHER_RATE_PPS; all other sources together OTHER_TOTAL_BURST (except
    HEARTBEAT-like datagrams)."""
    ep = _Endpoint(None, "listen")
    a, b = ("10.0.0.1", 1), ("10.0.0.1", 2)
    assert sum(ep.take(a, 0.0, True) for _ in range(5000)) == ep.TRUSTED_BURST
    assert sum(ep.take(a, 0.5, True) for _ in range(5000)) == pytest.approx(0.5 * ep.TRUSTED_RATE_PPS, abs=1)
    assert sum(ep.take(b, 0.0, False) for _ in range(5000)) == ep.OTHER_BURST
    assert sum(ep.take(b, 1.0, False) for _ in range(5000)) == pytest.approx(ep.OTHER_RATE_PPS, abs=1)
    ep = _Endpoint(None, "listen")
    got = sum(ep.take(("10.0.1.1", p), 0.0, False) for p in range(100) for _ in range(50))
    assert got == ep.OTHER_TOTAL_BURST                                  # many sources share one bucket
    assert ep.take(("10.0.1.1", 999), 0.0, False, shared=False)         # a HEARTBEAT-like datagram
    mav = encoder()
    assert heartbeat_like(bytes(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)))
    assert heartbeat_like(bytes(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav, force_mavlink1=True)))
    assert not heartbeat_like(bytes(mav.param_request_list_encode(1, 1).pack(mav)))
    assert not heartbeat_like(b"\xfd" * 21)


def test_the_input_budget_stops_reading_and_leaves_the_rest_waiting():
    """A socket holding more than a tick's packet budget: one tick reads RX_MAX_PACKETS_PER_TICK
    packets and saturates; the next tick goes on; a zero time budget reads nothing."""
    from autopilot.embedded import vehicle_info
    from autopilot.mavlink.face import MavlinkFace
    from tests.integration.fake_autopilot import FakeAutopilot

    v = vehicle("hybrid_quadrotor")
    port = free_udp_port()
    face = MavlinkFace(FakeAutopilot(v), vehicle_info(v), outs=(), listens=(("127.0.0.1", port),))
    face.open(tick_us=10_000)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    try:
        face._rx_budget_s = 10.0                        # the packet budget decides here, not the clock
        face.endpoints[0].TRUSTED_BURST = face.endpoints[0].TRUSTED_RATE_PPS = 1e9
        mav = encoder()
        hb = bytes(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav))
        tx.sendto(hb, ("127.0.0.1", port))
        time.sleep(0.05)
        assert face.receive(0) == 1                     # a heartbeat peer now: trusted
        other = bytes(mav.command_long_encode(77, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav))
        n = face.RX_MAX_PACKETS_PER_TICK + 500
        for _ in range(n):
            tx.sendto(other, ("127.0.0.1", port))
        time.sleep(0.1)
        first = face.receive(10_000)
        assert first == face.RX_MAX_PACKETS_PER_TICK and face.input_saturated
        assert face.receive(10_000) == 0                 # the same tick: nothing more
        assert face.receive(20_000) == 500 and not face.input_saturated
        assert face.stats.rx_other_target == n and face.stats.rx_budget_full == 1
        face._rx_budget_s = 0.0
        tx.sendto(other, ("127.0.0.1", port))
        time.sleep(0.05)
        assert face.receive(30_000) == 0 and face.input_saturated
        face._rx_budget_s = 10.0
        assert face.receive(40_000) == 1
    finally:
        tx.close()
        face.close()


def test_shedding_is_reported_at_most_every_interval(capsys):
    """Datagrams dropped by the face give one warning (stderr and STATUSTEXT) per interval; a tick
    that merely used its budget now and then gives none until SHED_REPORT_FULL_TICKS add up."""
    from autopilot.embedded import vehicle_info
    from autopilot.mavlink.face import MavlinkFace
    from tests.integration.fake_autopilot import FakeAutopilot

    v = vehicle("hybrid_quadrotor")
    face = MavlinkFace(FakeAutopilot(v), vehicle_info(v), outs=())
    face.open(tick_us=10_000)
    texts = []
    face.statustext = lambda severity, text: texts.append((severity, text))
    try:
        st = face.stats
        st.rx_shed_rate += 5
        face.receive(10_000)
        st.rx_shed_rate += 7
        face.receive(20_000)                                   # within the interval: not again
        assert texts == [(mavlink.MAV_SEVERITY_WARNING, "MAVLink input shed: 5 datagrams over their source's rate")]
        assert "autopilot.mavlink: MAVLink input shed: 5 datagrams" in capsys.readouterr().err
        face._shed_report_wall -= face.SHED_REPORT_INTERVAL_S
        face.receive(30_000)                                   # the 7 since, once the interval is over
        assert texts[-1][1] == "MAVLink input shed: 7 datagrams over their source's rate"
        face._shed_report_wall -= face.SHED_REPORT_INTERVAL_S
        st.rx_budget_full += 1
        face.receive(40_000)
        assert len(texts) == 2                                  # one slow tick is not a flood
        st.rx_budget_full += face.SHED_REPORT_FULL_TICKS
        face.receive(50_000)
        assert texts[-1][1] == f"MAVLink input shed: {face.SHED_REPORT_FULL_TICKS + 1} ticks at the input budget"
    finally:
        face.close()
