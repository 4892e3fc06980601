"""Pieces of the MAVLink face without sockets: attitude conventions, field clamping, endpoints, stream table."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.mavlink import face as mf
from autopilot.mavlink import telemetry, wire
from autopilot.embedded import vehicle_info
from sitl.physics.rigid_body import quat_from_euler
from tests.integration.fake_autopilot import FakeAutopilot
from tests.integration.mav_helpers import mavlink, vehicle


@pytest.mark.parametrize("rpy", [(0.1, -0.2, 2.5), (0.0, 0.0, -3.0), (-1.0, 0.7, 0.3)])
def test_euler_inverts_quat_from_euler(rpy):
    assert telemetry._euler(quat_from_euler(*rpy)) == pytest.approx(rpy, abs=1e-12)


def test_euler_at_gimbal_lock():
    roll, pitch, yaw = telemetry._euler(quat_from_euler(0.0, math.pi / 2, 0.7))
    assert pitch == pytest.approx(math.pi / 2) and roll == 0.0 and yaw == pytest.approx(0.7, abs=1e-6)


@pytest.mark.parametrize("yaw", [0.0, 0.6, -2.0, 3.0])
def test_tailsitter_hover_view_reads_level(yaw):
    q = quat_from_euler(0.0, math.pi / 2, yaw)
    r, p, y = telemetry._euler(telemetry._hover_view(q))
    assert (r, p) == (pytest.approx(0.0, abs=1e-9), pytest.approx(0.0, abs=1e-9))
    assert math.remainder(y - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    # a small nose-forward tilt of the hover shows as pitch down in the view
    r, p, y = telemetry._euler(telemetry._hover_view(quat_from_euler(0.0, math.pi / 2 - 0.1, yaw)))
    assert p == pytest.approx(-0.1, abs=1e-9)


def test_clamp_int():
    assert wire._clamp_int(1e20, 0, 100) == 100 and wire._clamp_int(-5, 0, 100) == 0
    assert wire._clamp_int(float("nan"), -1, 1, 7) == 7 and wire._clamp_int(float("inf"), 0, 9) == 0
    assert wire._clamp_int("x", 0, 9, 3) == 3 and wire._clamp_int(2.6, 0, 9) == 3


def test_parse_endpoint():
    assert mf.parse_endpoint("udp:127.0.0.1:14550") == ("127.0.0.1", 14550)
    assert mf.parse_endpoint("14551") == ("127.0.0.1", 14551)
    assert mf.parse_endpoint("udp::5760", "0.0.0.0") == ("0.0.0.0", 5760)
    for bad in ("tcp:127.0.0.1:5760", "udp:127.0.0.1:0", "udp:x:y"):
        with pytest.raises(ValueError):
            mf.parse_endpoint(bad)


def test_vehicle_info_and_mav_types():
    q, p = vehicle_info(vehicle("hybrid_quadrotor")), vehicle_info(vehicle("hybrid_plane"))
    assert q.tailsitter and q.mav_type == 20 and q.n_rotors == 4 and q.servo_limits_rad == ()
    assert not p.tailsitter and p.mav_type == mavlink.MAV_TYPE_FIXED_WING and p.n_rotors == 5
    assert len(p.servo_limits_rad) == vehicle("hybrid_plane").n_servos and q.battery_cells == 4


def test_streams_round_to_ticks_and_overrides():
    v = vehicle("hybrid_quadrotor")
    face = mf.MavlinkFace(FakeAutopilot(v), vehicle_info(v), outs=(), stream_rates_hz={"ATTITUDE": 30.0})
    face.open(tick_us=10_000)
    try:
        assert face._streams["ATTITUDE"].ticks == 3            # 30 Hz -> 33 ms -> 3 ticks of 10 ms
        assert face._streams["HEARTBEAT"].ticks == 100
        assert face._streams["AUTOPILOT_VERSION"].ticks == 0
    finally:
        face.close()
    with pytest.raises(ValueError, match="unknown telemetry stream"):
        mf.MavlinkFace(FakeAutopilot(v), vehicle_info(v), outs=(), stream_rates_hz={"NOPE": 1.0})
    with pytest.raises(ValueError, match="sysid"):
        mf.MavlinkFace(FakeAutopilot(v), vehicle_info(v), outs=(), sysid=0)


def test_publish_without_sockets_is_deterministic():
    """The face's output (bytes) is a function of sim time and state: same inputs, same packets."""
    v = vehicle("hybrid_quadrotor")
    outs = []
    for _ in range(2):
        ap = FakeAutopilot(v)
        face = mf.MavlinkFace(ap, vehicle_info(v), outs=())
        face.open(tick_us=10_000, clock=lambda t: 1_700_000_000_000_000 + t)
        sent = []
        face._send = lambda msg, to=None, _s=sent, _f=face: _s.append(wire._frame(msg, _f.mav))
        x = v.resting_state()
        for k in range(300):
            tr = v.truth(k * 0.01, x, np.zeros(v.nu))
            cmd = ap.update(tr)
            if k == 50:
                ap.arm()
            face.publish(k * 10_000, tr, cmd)
        outs.append(sent)
        face.close()
    assert outs[0] == outs[1] and len(outs[0]) > 100


def test_stream_encoders_equal_pymavlinks_pack():
    """The periodic streams are packed straight from their encode arguments (no pymavlink message
    object): every one must frame byte for byte as pymavlink encodes and packs the same arguments,
    arrays and extension fields included; a signed link gets pymavlink's own packet."""
    import random

    from autopilot.mavlink.telemetry import _PACK, STREAMS
    from autopilot.mavlink.wire import _frame
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    rng = random.Random(3)
    ranges = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
              "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1), "uint64_t": (0, 2**64 - 1)}

    def value(t):
        if t in ("float", "double"):
            return rng.uniform(-1e3, 1e3)
        lo, hi = ranges[t]
        return rng.randint(lo, hi)

    a = mav2.MAVLink(None, srcSystem=7, srcComponent=1)
    b = mav2.MAVLink(None, srcSystem=7, srcComponent=1)
    checked = 0
    for name in STREAMS:
        cls = getattr(mav2, f"MAVLink_{name.lower()}_message")
        if _PACK[name] is None:
            continue
        wire = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        for trial in range(5):
            args = []
            for f, t in zip(cls.fieldnames, cls.fieldtypes):
                n = wire[f]
                zero = trial == 0          # all-zero payload: truncation down to one byte
                args.append([0 if zero else value(t) for _ in range(n)] if n else (0 if zero else value(t)))
            a.seq = b.seq = trial
            mine = _frame(_PACK[name](*args), a)
            theirs = bytes(getattr(b, name.lower() + "_encode")(*args).pack(b))
            assert mine == theirs, name
            checked += 1
    assert checked >= 5 * 14
    # extension fields left out take the encode function's defaults
    args = (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13)
    assert _frame(_PACK["SYS_STATUS"](*args), a) == bytes(b.sys_status_encode(*args).pack(b))
    # a signed link: pymavlink encodes and signs the same arguments
    key = bytes(range(32))
    for m in (a, b):
        m.signing.secret_key, m.signing.sign_outgoing, m.signing.link_id, m.signing.timestamp = key, True, 1, 7
    signed = _frame(_PACK["ATTITUDE"](5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0), a)
    assert signed == bytes(b.attitude_encode(5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(b)) and signed[2] & 1


def test_own_mavlink2_framing_equals_pymavlinks_pack():
    """The face frames packets itself (a third of pymavlink's pack() cost): every message type it
    sends must come out byte for byte as pymavlink packs it, including trailing-zero truncation,
    24-bit message ids and extension fields."""
    from autopilot.mavlink.face import _frame
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    a = mav2.MAVLink(None, srcSystem=7, srcComponent=1)
    b = mav2.MAVLink(None, srcSystem=7, srcComponent=1)
    msgs = [a.heartbeat_encode(20, 3, 217, 15, 4, 3), a.attitude_encode(123, 0.1, -0.2, 3.0, 0.0, 0.0, 0.0),
            a.statustext_encode(6, b"armed", 0, 0), a.statustext_encode(4, b"x" * 50, 3, 1),
            a.command_ack_encode(400, 0, 0, 0, 255, 190), a.mission_current_encode(3, 5, 3, 1),
            a.mission_item_int_encode(255, 190, 2, 6, 16, 0, 1, 0.0, 1.0, 0.0, float("nan"), -353632610,
                                      1491652300, 12.0, 0),
            a.param_value_encode(b"WPNAV_SPEED", 13.0, 9, 20, 19),
            a.global_position_int_encode(1, 0, 0, 0, 0, 0, 0, 0, 0),          # all-zero payload
            a.autopilot_version_encode(0, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)]
    for seq, m in enumerate(msgs):
        a.seq = b.seq = seq
        mine = _frame(m, a)
        theirs = bytes(m.pack(b))
        assert mine == theirs, m.get_type()
        assert b.parse_buffer(mine)[0].get_type() == m.get_type()


def test_start_warms_the_core_kernels_on_a_copy(monkeypatch):
    """Starting the embedded autopilot runs the core's compiled control law once (so a fresh machine
    compiles it before the clock starts, not at the first take-off) without touching the core."""
    from autopilot import core
    from autopilot.embedded import EmbeddedAutopilot
    from sitl.loop import SimLoop, SitlConfig

    calls = []
    kernel = core._control_law
    monkeypatch.setattr(core, "_control_law", lambda *a: calls.append(1) or kernel(*a))
    v = vehicle("hybrid_quadrotor")
    emb = EmbeddedAutopilot(v, SitlConfig(outs=()))
    loop = SimLoop(v, emb, speedup=0)
    loop.start()
    try:
        assert calls == [1]
        st = emb.autopilot.status()
        assert not st.armed and st.mode == emb.autopilot.mode and not st.messages
    finally:
        loop.finish()


def test_start_builds_the_core_control_law_tables_and_flies_the_same():
    """The embedded autopilot's start builds the core's control-law tables (built at the first
    flying update otherwise: the take-off tick, with a fleet every vehicle's at once); a take-off
    flown from there is the same, bit for bit, as one whose tables are built at the take-off."""
    from autopilot.embedded import EmbeddedAutopilot
    from sitl.loop import SimLoop, SitlConfig

    v = vehicle("hybrid_quadrotor")
    runs = []
    for prebuilt in (True, False):
        emb = EmbeddedAutopilot(v, SitlConfig(outs=()))
        if not prebuilt:
            emb.autopilot.warm_up = lambda: None
        loop = SimLoop(v, emb, speedup=0)
        loop.start()
        try:
            assert (emb.autopilot._tables is not None) is prebuilt
            for k in range(300):
                if k == 5:
                    assert emb.autopilot.arm(force=True).accepted and emb.autopilot.takeoff(10.0).accepted
                loop.step()
            assert emb.autopilot._tables is not None
            runs.append((loop.x.tobytes(), loop.u.tobytes()))
        finally:
            loop.finish()
    assert runs[0] == runs[1]
    assert np.frombuffer(runs[0][0])[2] < -1.0          # (it took off)


def test_start_warms_the_telemetry_sensor_kernel_too(monkeypatch):
    """The raw-sensor messages' ideal readings call the standard atmosphere (a compiled kernel): the
    embedded autopilot's start calls it once, so that its first call from Python (a load from
    numba's cache, or on a fresh machine a compile) is not inside the first tick that sends RAW_IMU."""
    from autopilot.embedded import EmbeddedAutopilot
    from sitl.loop import SimLoop, SitlConfig
    from sitl.sensors import tick

    calls = []
    kernel = tick.isa
    monkeypatch.setattr(tick, "isa", lambda *a: calls.append(a) or kernel(*a))
    v = vehicle("hybrid_quadrotor")
    emb = EmbeddedAutopilot(v, SitlConfig(outs=()))
    loop = SimLoop(v, emb, speedup=0)
    loop.start()
    try:
        assert len(calls) == 1
        assert emb.face.t_us == 0 and emb.face.truth is None          # nothing published
    finally:
        loop.finish()


_NO_LOAD_IN_TICKS = """
import socket, sys
import numba.core.dispatcher as D
from autopilot.embedded import EmbeddedAutopilot
from sitl.loop import SimLoop, SitlConfig
from tests.integration.mav_helpers import vehicle
rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
rx.bind(("127.0.0.1", 0))
v = vehicle("hybrid_quadrotor")
loop = SimLoop(v, EmbeddedAutopilot(v, SitlConfig(outs=(("127.0.0.1", rx.getsockname()[1]),))), speedup=0)
loop.start()
loaded, orig = [], D.Dispatcher._compile_for_args
def hook(self, *a, **kw):
    loaded.append(self.py_func.__module__ + "." + self.py_func.__qualname__)
    return orig(self, *a, **kw)
D.Dispatcher._compile_for_args = hook
try:
    for _ in range(250):        # every default stream at least twice (1 Hz: 100 ticks)
        loop.step()
finally:
    loop.finish()
print("LOADED", sorted(set(loaded)))
"""


@pytest.mark.skipif(not __import__("sitl._jit", fromlist=["JIT_ENABLED"]).JIT_ENABLED,
                    reason="numba disabled: no kernel to load")
def test_no_compiled_kernel_is_first_called_inside_a_tick():
    """In a fresh process, every compiled kernel a vehicle's ticks call (physics, control law,
    telemetry) has been loaded by the loop's start: a kernel's first call from Python loads it from
    numba's cache (about 5 ms; on a fresh machine it compiles), which inside a tick of a paced run is
    a late tick, and in a fleet every vehicle's tick behind it late too."""
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", _NO_LOAD_IN_TICKS], cwd=root, capture_output=True, text=True,
                         timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "LOADED []" in out.stdout, out.stdout[-2000:]


def test_altitude_odometry_nav_controller_output_and_wind_on_request():
    """Off by default; at a requested rate each reports the truth in its message's own frame and units."""
    v = vehicle("hybrid_quadrotor")
    ap = FakeAutopilot(v)
    plain = mf.MavlinkFace(ap, vehicle_info(v), outs=())
    assert all(plain._ticks_for_hz(telemetry.STREAMS[n][0]) == 0
               for n in ("ALTITUDE", "ODOMETRY", "NAV_CONTROLLER_OUTPUT", "WIND"))
    face = mf.MavlinkFace(ap, vehicle_info(v), outs=(), stream_rates_hz={
        "ALTITUDE": 10.0, "ODOMETRY": 10.0, "NAV_CONTROLLER_OUTPUT": 10.0, "WIND": 10.0})
    face.open(tick_us=10_000)
    sent = {}
    face._send = lambda msg, to=None: sent.setdefault(getattr(msg, "name", None) or msg.get_type(), msg)
    try:
        x = v.resting_state()
        x[0:3] = (30.0, -40.0, -12.0)                       # 50 m from home, 12 m up
        tr = v.truth(0.0, x, np.zeros(v.nu))._replace(wind_ned_mps=np.array([0.0, -4.0, 0.5]))
        ap.update(tr)
        ap.target = np.array([30.0, 60.0, -20.0])            # 100 m east, 8 m above
        face.publish(0, tr, None)
        alt, odo, nav, wind = (sent[n].args for n in ("ALTITUDE", "ODOMETRY", "NAV_CONTROLLER_OUTPUT", "WIND"))
        assert alt[3] == pytest.approx(12.0) and alt[4] == pytest.approx(12.0) and alt[6] == pytest.approx(12.0)
        assert alt[2] == pytest.approx(face.home[2] + 12.0, abs=0.01)
        assert (odo[1], odo[2]) == (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD)
        assert odo[3:6] == pytest.approx((30.0, -40.0, -12.0)) and list(odo[6]) == pytest.approx(tr.quaternion.tolist())
        assert math.isnan(odo[13][0]) and math.isnan(odo[14][0])          # covariances unknown
        assert nav[3] == 90 and nav[4] == 100 and nav[5] == pytest.approx(8.0)   # east, 100 m, 8 m below it
        assert wind[0] == pytest.approx(90.0) and wind[1] == pytest.approx(4.0) and wind[2] == pytest.approx(-0.5)
    finally:
        face.close()


def _stream_sends(stagger, ticks=1000, arm_at=250, **open_kw):
    """A face's sends over ``ticks`` controller ticks (the FakeAutopilot armed at ``arm_at``): a list of
    (tick, message id, frame bytes)."""
    v = vehicle("hybrid_quadrotor")
    ap = FakeAutopilot(v)
    face = mf.MavlinkFace(ap, vehicle_info(v), outs=())
    face.open(tick_us=10_000, clock=lambda t: 1_700_000_000_000_000 + t, **open_kw)
    sent = []

    def send(msg, to=None):
        buf = wire._frame(msg, face.mav)
        sent.append((face.t_us // 10_000, buf[7] | buf[8] << 8 | buf[9] << 16, buf))
    face._send = send
    periods = {s.msg_id: s.ticks for s in face._streams.values() if s.ticks}
    x = v.resting_state()
    try:
        for k in range(ticks):
            tr = v.truth(k * 0.01, x, np.zeros(v.nu))
            cmd = ap.update(tr)
            if k == arm_at:
                ap.arm()
            face.publish(k * 10_000, tr, cmd)
    finally:
        face.close()
    return sent, periods


def test_a_stagger_of_0_is_the_single_vehicles_telemetry():
    """Vehicle 0 of a fleet streams as a run of its own, byte for byte."""
    assert [b for *_, b in _stream_sends(0, 400, stagger_ticks=0)[0]] == [b for *_, b in _stream_sends(0, 400)[0]]


@pytest.mark.parametrize("stagger", [1, 7, 37, 130])
def test_staggered_streams_keep_their_rates_at_the_vehicles_own_ticks(stagger):
    """A fleet's vehicle i (``stagger_ticks=i``): each periodic stream at the ticks k with k % P == i % P,
    as many messages as vehicle 0's; HEARTBEAT and EXTENDED_SYS_STATE, also sent out of turn (the first
    tick, the arming), come back to that phase at least half a period later."""
    base, periods = _stream_sends(0)
    got, _ = _stream_sends(stagger, stagger_ticks=stagger)
    out_of_turn = {0, 250}            # the first status and the arming (HEARTBEAT, EXTENDED_SYS_STATE, MISSION_CURRENT)
    hb, ess = mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
    assert len(periods) >= 15
    for mid, period in periods.items():
        ticks0 = [t for t, m, _ in base if m == mid]
        ticks = [t for t, m, _ in got if m == mid]
        if not ticks0:                          # a stream the fake autopilot gives nothing to send
            assert not ticks, mid
            continue
        regular = [t for t in ticks if t not in out_of_turn]
        assert regular and all(t % period == stagger % period for t in regular), (mid, period, ticks[:8])
        assert abs(len(ticks) - len(ticks0)) <= 1, (mid, len(ticks), len(ticks0))
        # no message follows another (out of turn or not) within half a period, none comes more than
        # one and a half periods after the one before (a message out of turn may come at any time)
        gaps = [b - a for a, b in zip(ticks, ticks[1:])
                if b not in out_of_turn and (a not in out_of_turn or mid in (hb, ess))]
        assert min(gaps) * 2 >= period and max(gaps) * 2 <= period * 3, (mid, gaps)


def test_a_rate_set_by_a_client_starts_at_the_staggered_vehicles_own_tick():
    v = vehicle("hybrid_quadrotor")
    for stagger, expect in ((0, 123), (7, 127)):
        face = mf.MavlinkFace(FakeAutopilot(v), vehicle_info(v), outs=())
        face.open(tick_us=10_000, stagger_ticks=stagger)
        try:
            face.t_us = 123 * 10_000
            assert face._cmd_set_message_interval([mavlink.MAVLINK_MSG_ID_ATTITUDE, 50_000], 0, False)[0] == \
                wire.ACCEPTED
            s = face._streams["ATTITUDE"]
            assert s.ticks == 5 and s.next_tick == expect
        finally:
            face.close()


def test_next_in_phase():
    assert telemetry._next_in_phase(0, 100, 0) == 100           # out of turn at the phase tick: a period on
    assert telemetry._next_in_phase(0, 100, 7) == 107           # 7 ticks on would be too soon
    assert telemetry._next_in_phase(0, 100, 60) == 60
    assert telemetry._next_in_phase(250, 10, 3) == 263 and telemetry._next_in_phase(250, 1, 5) == 251


def test_a_datagram_handled_over_ticks_asks_for_one_list():
    """PARAM_REQUEST_LISTs repeated in one datagram are answered with one list, also when the input
    budget spreads the datagram over more ticks than the list takes (its carried rest, the same
    datagram, asks for no new list once that one is sent); the next datagram's request does."""
    v = vehicle("hybrid_quadrotor")
    face = mf.MavlinkFace(FakeAutopilot(v), vehicle_info(v), outs=())
    sent = []
    face._answer = lambda name, vals, to=None: sent.append((name, to))
    n = len(face._param_values())
    key = ("endpoint", ("127.0.0.1", 14550))
    req = mavlink.MAVLink_param_request_list_message(face.sysid, 1)

    def ask(seq):
        face._rx_from, face._rx_seq = key, seq
        face._on_param_request_list(req)
        face._rx_from = None

    def ticks():
        for _ in range(100):
            face._send_param_lists()

    ask(7)
    ask(7)                                   # a repeat in the same datagram, the list under way
    ticks()
    assert len(sent) == n and {s[1] for s in sent} == {key}
    ask(7)                                   # the datagram's rest, a tick after its list was sent
    ticks()
    assert len(sent) == n
    ask(8)                                   # a new datagram: a new list
    ticks()
    assert len(sent) == 2 * n
