"""The tlog (both directions, standard format, readable by mavutil and mavlogdump.py) and truth.csv."""
from __future__ import annotations

import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.loop import TRUTH_COLUMNS
from tests.integration.mav_helpers import SimRig, mavlink, mavutil


@pytest.fixture
def logged(tmp_path):
    r = SimRig(speedup=4.0, log_dir=tmp_path, truth_csv=tmp_path / "truth.csv")
    c = r.client
    c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    c.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
    c.command_long(31999)
    c.collect(0.5)
    r.close()
    return r, tmp_path


def test_tlog_holds_both_directions_with_sim_timestamps(logged):
    r, d = logged
    assert r.face.tlog_closed and r.loop.truth_log.closed
    path = d / "flight.tlog"
    m = mavutil.mavlink_connection(str(path))
    by_src = {}
    stamps = []
    types = set()
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        assert msg.get_type() != "BAD_DATA"
        types.add((msg.get_srcSystem(), msg.get_type()))
        by_src[msg.get_srcSystem()] = by_src.get(msg.get_srcSystem(), 0) + 1
        stamps.append(msg._timestamp)
    assert (1, "HEARTBEAT") in types and (1, "COMMAND_ACK") in types and (1, "ATTITUDE") in types
    assert (255, "COMMAND_LONG") in types                 # what the ground station sent
    assert stamps == sorted(stamps)
    # timestamps are the sim clock's calendar time: unix time at start + sim time
    t0 = r.loop.unix_time_us(0) / 1e6
    assert stamps[0] == pytest.approx(t0, abs=1e-3)
    # and the last within a stream's period of the end (ATTITUDE's is 0.1 s; on a loaded machine a
    # run's last message came 0.08 s before it), which a wall-clock stamp at speed-up 4 is not
    end = r.loop.unix_time_us() / 1e6
    assert end - 0.25 <= stamps[-1] <= end + 1e-3
    # the raw format: 8-byte big-endian microseconds, then a MAVLink 2 packet
    raw = path.read_bytes()
    (us,) = struct.unpack(">Q", raw[:8])
    assert us == r.loop.unix_time_us(0) and raw[8] == 0xFD


def test_mavlogdump_reads_the_tlog(logged):
    r, d = logged
    tool = shutil.which("mavlogdump.py") or str(Path(sys.executable).parent / "mavlogdump.py")
    out = subprocess.run([sys.executable, tool, "--types", "COMMAND_ACK", str(d / "flight.tlog")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "COMMAND_ACK" in out.stdout and "command : 400" in out.stdout and "result : 3" in out.stdout


def test_truth_csv(logged):
    r, d = logged
    lines = (d / "truth.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[:len(TRUTH_COLUMNS) + 1] == list(TRUTH_COLUMNS) + ["mode"]
    rows = [dict(zip(header, ln.split(","))) for ln in lines[1:]]
    assert len(rows) == r.loop.ticks
    modes = [row["mode"] for row in rows]
    assert modes[0] == "QHOVER" and "TAKEOFF" in modes
    assert rows[-1]["armed"] == "1"
