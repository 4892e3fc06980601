"""Bad input over UDP never stops the loop or the telemetry; bad commands get DENIED/FAILED, not silence."""
from __future__ import annotations

import random
import struct
import time

from autopilot.api import Mode
from tests.integration.mav_helpers import encoder, every_message_packets, mavlink, mutate

NAN, INF = float("nan"), float("inf")


def packet(msg, sysid=255, compid=190, v1=False) -> bytes:
    mav = encoder(sysid, compid)
    return bytes(msg.pack(mav, force_mavlink1=v1))


def arm_packet(target=1, **kw) -> bytes:
    mav = encoder()
    return packet(mav.command_long_encode(target, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0), **kw)


def unknown_packet(msgid=0x12_3456, n=12) -> bytes:
    payload = bytes(range(n))
    hdr = struct.pack("<BBBBBBB", 0xFD, n, 0, 0, 7, 255, 190) + struct.pack("<I", msgid)[:3]
    return hdr + payload + b"\x12\x34"


def still_alive(rig, seconds=0.5):
    """The loop keeps ticking and the telemetry keeps flowing."""
    t0 = rig.loop.t_us
    hb = rig.client.wait("ATTITUDE", 3.0)
    assert hb is not None, "telemetry stopped"
    time.sleep(seconds)
    assert rig.loop.t_us > t0, "the loop stopped"
    assert rig.thread.is_alive()


def test_garbage_datagrams(rig):
    rnd = random.Random(5)
    c = rig.client
    c.wait("HEARTBEAT", 2.0)
    for n in (0, 1, 2, 10, 280, 2000, 65000):
        c.send_raw(bytes(rnd.randrange(256) for _ in range(n)))
    for lead in (b"\xfd", b"\xfe", b"\xfd\xff\x00\x00", b"\xfe\xff", b"\xfd\x09\x00\x00\x00\x01\x01"):
        c.send_raw(lead)
    still_alive(rig)
    assert rig.face.stats.rx_bad > 0
    ack, _ = c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED


def test_bad_crc_is_dropped(rig):
    c = rig.client
    b = bytearray(arm_packet())
    b[-1] ^= 0x5A
    c.send_raw(bytes(b))
    assert c.wait("COMMAND_ACK", 0.5) is None and not rig.autopilot.armed
    assert rig.face.stats.rx_bad >= 1
    b = bytearray(arm_packet())
    b[12] ^= 0x01                      # a payload bit flipped in transit
    c.send_raw(bytes(b))
    assert c.wait("COMMAND_ACK", 0.5) is None and not rig.autopilot.armed
    c.send_raw(arm_packet())
    assert c.wait("COMMAND_ACK", 2.0) is not None and rig.autopilot.armed


def test_unknown_message_ids_are_ignored(rig):
    c = rig.client
    for mid in (0x12_3456, 0xFF_FFFF, 60000, 250):
        c.send_raw(unknown_packet(mid))
    still_alive(rig, 0.2)
    assert rig.face.stats.rx_unknown >= 3


def test_a_truncated_packet_does_not_swallow_the_next_datagram(rig):
    c = rig.client
    good = arm_packet()
    c.send_raw(good[:len(good) // 2])
    c.send_raw(good)
    assert c.wait("COMMAND_ACK", 2.0) is not None and rig.autopilot.armed


def test_several_packets_per_datagram_and_mavlink1(rig):
    c = rig.client
    mav = encoder()
    a = packet(mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 7.0, -1, 0, 0, 0, 0))
    b = packet(mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, int(Mode.LOITER), 0, 0, 0, 0, 0),
               v1=True)
    assert b[0] == 0xFE
    c.send_raw(a + b"\x00\x01junk" + b)
    acks = [c.wait("COMMAND_ACK", 2.0) for _ in range(2)]
    assert sorted(m.command for m in acks if m is not None) == sorted([mavlink.MAV_CMD_DO_CHANGE_SPEED,
                                                                       mavlink.MAV_CMD_DO_SET_MODE])
    assert rig.autopilot.mode == Mode.LOITER


def test_a_datagram_the_tick_budget_stops_loses_nothing(rig):
    """The tick's input budget (machine speed: a slow tick uses it up) may stop a datagram between
    its packets; the rest waits for the next tick instead of being dropped, in order."""
    c = rig.client
    mav = encoder()
    rates = (3.0, 5.0, 7.0)
    pk = [packet(mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 1, v, -1, 0, 0, 0, 0))
          for v in rates]
    pk.append(packet(mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, int(Mode.LOITER),
                                             0, 0, 0, 0, 0)))
    c.wait("HEARTBEAT", 2.0)
    c.drain()
    before = (rig.face.stats.rx_shed_cut, rig.face.stats.rx_carried)
    rig.face.RX_MAX_PACKETS_PER_TICK = 1          # the budget: one packet a tick
    try:
        c.send_raw(b"".join(pk))
        acks = []
        t0 = time.monotonic()
        while len(acks) < 4 and time.monotonic() - t0 < 3.0:
            m = c.wait("COMMAND_ACK", 0.5)
            if m is not None:
                acks.append(m)
    finally:
        del rig.face.RX_MAX_PACKETS_PER_TICK
    assert [m.command for m in acks] == [mavlink.MAV_CMD_DO_CHANGE_SPEED] * 3 + [mavlink.MAV_CMD_DO_SET_MODE]
    assert all(m.result == mavlink.MAV_RESULT_ACCEPTED for m in acks)
    assert rig.autopilot.mode == Mode.LOITER
    assert rig.face.stats.rx_shed_cut == before[0]             # nothing dropped
    assert rig.face.stats.rx_carried >= before[1] + 3          # each packet after the first waited a tick
    still_alive(rig, 0.2)


def test_own_packets_looped_back_are_ignored(rig):
    c = rig.client
    c.send_raw(arm_packet(sysid=1, compid=1))
    assert c.wait("COMMAND_ACK", 0.5) is None and not rig.autopilot.armed


def test_every_command_with_nan_and_inf_params_gets_an_answer(rig):
    c = rig.client
    commands = (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_VTOL_TAKEOFF,
                mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_VTOL_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_DO_VTOL_TRANSITION,
                mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE,
                mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES)
    for value in (NAN, INF, -INF, 1e38):
        for cmd in commands:
            ack, _ = c.command_long(cmd, *([value] * 7), linger=0.0)
            assert ack is not None, (cmd, value)
            ack, _ = c.command_int(cmd, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, value, value, value, value,
                                   2 ** 31 - 1, -2 ** 31, value, linger=0.0)
            assert ack is not None, (cmd, value)
    assert rig.face.stats.rx_handler_errors == 0
    still_alive(rig, 0.2)


def test_extreme_setpoint_fields(rig):
    c = rig.client
    c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    c.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
    c.set_mode(Mode.GUIDED)
    for v in (NAN, INF, -INF, 3e38):
        c.m.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0, v, v, v, v, v, v, v, v, v, v, v)
        c.m.mav.set_position_target_global_int_send(0, 1, 1, 5, 0, 2 ** 31 - 1, -2 ** 31, v, v, v, v, v, v, v, v, v)
        c.m.mav.set_position_target_local_ned_send(0, 1, 1, 255, 65535, v, v, v, v, v, v, v, v, v, v, v)
    still_alive(rig, 0.3)
    assert rig.face.stats.rx_handler_errors == 0
    tgt = rig.autopilot.target
    assert tgt is not None and all(abs(x) < 1e6 for x in tgt)      # nothing absurd was accepted


def test_handler_exceptions_are_contained(rig):
    def broken(m):
        raise RuntimeError("bug in a handler")
    rig.face._handlers["HEARTBEAT"] = broken
    for _ in range(3):
        rig.client.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    still_alive(rig, 0.2)
    assert rig.face.stats.rx_handler_errors == 3


def test_a_flood_of_ten_thousand_packets(make_rig):
    """10 000 mixed packets as fast as possible: the loop keeps running and answers afterwards."""
    r = make_rig(speedup=1.0)
    c = r.client
    c.wait("HEARTBEAT", 2.0)
    mav = encoder()
    rnd = random.Random(1)
    good_hb = packet(mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    other = arm_packet(target=77)
    unsupported = packet(mav.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0))
    bad_crc = bytearray(arm_packet())
    bad_crc[-2] ^= 0xFF
    kinds = [good_hb, other, unknown_packet(), bytes(bad_crc), unsupported]
    t_sim0, t_wall0 = r.loop.t_us, time.monotonic()
    sent = 0
    for i in range(10_000):
        k = i % 6
        data = kinds[k] if k < 5 else bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 300)))
        try:
            c.send_raw(data)
            sent += 1
        except BlockingIOError:
            pass
    flood_wall = time.monotonic() - t_wall0
    time.sleep(0.5)
    c.drain()
    still_alive(r, 0.5)
    # the loop kept running through the flood (how closely it keeps real time on a loaded
    # 2-core machine is a benchmark figure, bench.sitl, not a correctness property)
    sim = (r.loop.t_us - t_sim0) / 1e6
    wall = time.monotonic() - t_wall0
    assert sim > 0.5 * wall, (sim, wall)
    st = r.face.stats
    assert st.rx_datagrams > 1000 and st.rx_other_target > 100 and st.rx_bad > 100 and st.rx_unknown > 100
    ack, _ = c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert sent == 10_000 and flood_wall < 10


def test_fuzz_random_mutated_and_every_message_type(rig):
    """Some thousands of datagrams, within a ground station's rate so that every one is parsed:
    random bytes (half of them after a MAVLink start byte), packets of every message type of the
    dialect with random fields addressed to the vehicle, and those packets mutated (bits flipped,
    cut short, grown, bad length and flag bytes, run together, headers alone).  The loop keeps its
    telemetry (no ATTITUDE gap over 0.5 s, HEARTBEATs go on), no handler raises, and a command is
    answered afterwards."""
    rnd = random.Random(11)
    c = rig.client
    # REQUEST_DATA_STREAM for us could switch the streams off, and SETUP_SIGNING set a key (anyone may
    # while none is set): valid requests, sent to another system
    typed = every_message_packets(rnd, copies=3, target=(1, 1), skip=("REQUEST_DATA_STREAM", "SETUP_SIGNING"))
    typed += every_message_packets(rnd, copies=1, target=(77, 1))
    mutated = [mutate(rnd, rnd.choice(typed)) for _ in range(2000)]
    noise = [bytes([rnd.choice((0xFD, 0xFE))] * (k % 2)) + bytes(rnd.randrange(256) for _ in range(rnd.randrange(300)))
             for k in range(1000)]
    datagrams = typed + mutated + noise
    rnd.shuffle(datagrams)
    assert len(datagrams) > 3500
    c.drain()
    st = rig.face.stats
    before = (st.rx_datagrams, st.rx_packets, st.rx_bad)
    times, heartbeats = [], 0
    t0 = time.monotonic()
    for k in range(0, len(datagrams), 100):            # 1000 a second: within a trusted source's rate
        for d in datagrams[k:k + 100]:
            c.send_raw(d)
        end = time.monotonic() + 0.1
        while time.monotonic() < end:
            m = c.recv(0.02)
            if m is not None and m.get_type() == "ATTITUDE":
                times.append(time.monotonic())
            elif m is not None and m.get_type() == "HEARTBEAT" and m.type != mavlink.MAV_TYPE_GCS:
                heartbeats += 1
    t1 = time.monotonic()
    gaps = [b - a for a, b in zip([t0] + times, times + [t1])]
    assert max(gaps) < 0.5, max(gaps)
    assert heartbeats >= (t1 - t0) * rig.loop.speedup * 0.5
    still_alive(rig, 0.2)
    assert st.rx_handler_errors == 0
    # every datagram was read and admitted (a tick's time budget may cut a multi-packet one short)
    assert st.rx_shed_rate == 0 and st.rx_datagrams - before[0] == len(datagrams)
    assert st.rx_packets - before[1] >= len(typed) and st.rx_bad - before[2] > 1000, st
    ack, _ = c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=5.0)
    assert ack is not None
