"""A log that cannot be written (a full disk) stops itself, says so once, and the flight goes on.

The full disk is real where it can be: ``/dev/full`` accepts the open and refuses the data with
ENOSPC, so a log folder whose ``flight.tlog`` and ``truth.csv`` are symlinks to it is a disk that
is full from the start.
"""
from __future__ import annotations

import errno
import json
import os
import time

import pytest

from tests.integration.mav_helpers import Client, SimRig, free_udp_port, mavlink, mavutil, start_sitl, wait_started

needs_dev_full = pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
NO_SPACE = os.strerror(errno.ENOSPC)


class FullDisk:
    """Stands in for the tlog's file object: every write fails as on a full disk."""

    def __init__(self, fh):
        self.fh = fh

    def write(self, data):
        raise OSError(errno.ENOSPC, NO_SPACE)

    def flush(self):
        raise OSError(errno.ENOSPC, NO_SPACE)

    def close(self):
        self.fh.close()


def _strict_json(text: str):
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def _texts_with_severity(client, msgs):
    out = []
    for m in msgs:
        if m.get_type() == "STATUSTEXT":
            t = client.statustext(m)
            if t is not None:
                out.append((m.severity, t))
    return out


def test_a_tlog_write_failure_in_flight_keeps_the_emulator_flying(tmp_path, capfd):
    """The tlog's writes start failing with ENOSPC in flight: one ERROR STATUSTEXT and one stderr line,
    then telemetry and command handling go on (the loop keeps ticking), and the tlog on disk holds
    whole packets up to the failure."""
    r = SimRig(speedup=2.0, log_dir=tmp_path)
    try:
        c = r.client
        ack, _ = c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        c.collect(0.3)
        w = r.face._tlog
        w._fh = FullDisk(w._fh)
        msgs = c.collect(1.0)
        assert (mavlink.MAV_SEVERITY_ERROR, f"tlog stopped: {NO_SPACE}") in _texts_with_severity(c, msgs)
        ticks = r.loop.ticks
        after = c.collect(1.5)
        assert sum(m.get_type() == "ATTITUDE" for m in after) >= 10          # 10 Hz at 2x: ~30
        assert r.loop.ticks > ticks + 100 and r.thread.is_alive()
        ack, _ = c.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert [t for _, t in _texts_with_severity(c, after)].count(f"tlog stopped: {NO_SPACE}") == 0
        assert r.face.tlog_error == f"{tmp_path / 'flight.tlog'}: {NO_SPACE}"
        assert r.loop.log_errors() == [r.face.tlog_error]
    finally:
        r.close()                      # the loop ended without an error (close raises the loop's)
    err = capfd.readouterr().err.splitlines()
    assert [ln for ln in err if "tlog" in ln] == [
        f"autopilot.mavlink: tlog stopped: {NO_SPACE} ({tmp_path / 'flight.tlog'})"]
    m = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    n = 0
    while (msg := m.recv_match()) is not None:
        assert msg.get_type() != "BAD_DATA"
        n += 1
    assert n > 10


@needs_dev_full
def test_a_truth_log_on_a_full_disk_is_relayed_as_statustext(tmp_path, capfd):
    """The truth log's writer fails (ENOSPC): the loop's event reaches the ground station as a
    STATUSTEXT, once, and telemetry goes on."""
    os.symlink("/dev/full", tmp_path / "truth.csv")
    r = SimRig(speedup=2.0, truth_csv=tmp_path / "truth.csv")
    try:
        c = r.client
        text = c.wait_text("truth log stopped", timeout=10.0)
        assert text == f"truth log stopped: {NO_SPACE}"
        after = c.collect(1.5)
        assert sum(m.get_type() == "ATTITUDE" for m in after) >= 10
        assert not any("truth log" in t for t in c.texts(after))
        assert r.loop.log_errors() == [f"{tmp_path / 'truth.csv'}: {NO_SPACE}"]
    finally:
        r.close()
    err = capfd.readouterr().err.splitlines()
    assert [ln for ln in err if "truth log" in ln] == [
        f"sitl: truth log stopped: {NO_SPACE} ({tmp_path / 'truth.csv'})"]


@needs_dev_full
def test_the_emulator_flies_its_duration_on_a_full_disk(tmp_path):
    """``python -m sitl`` with flight.tlog and truth.csv on a full disk: both logs stop with one
    STATUSTEXT and one stderr line each, telemetry goes on to the end of --duration, the exit status is
    0, and run.json is written (strict JSON) with both log errors."""
    os.symlink("/dev/full", tmp_path / "flight.tlog")
    os.symlink("/dev/full", tmp_path / "truth.csv")
    port = free_udp_port()
    client = Client(port)
    proc = start_sitl("--speedup", "4", "--duration", "14", "--log-dir", tmp_path, port=port)
    msgs = []
    try:
        wait_started(proc)
        client.wait_heartbeat(30.0)
        end = time.monotonic() + 60.0
        while proc.poll() is None and time.monotonic() < end:
            msg = client.recv(0.1)
            if msg is not None:
                msgs.append((time.monotonic(), msg))
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        client.close()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert "duration reached" in out
    lines = err.splitlines()
    assert [ln for ln in lines if "tlog stopped" in ln] == [
        f"autopilot.mavlink: tlog stopped: {NO_SPACE} ({tmp_path / 'flight.tlog'})"]
    assert [ln for ln in lines if "truth log stopped" in ln] == [
        f"sitl: truth log stopped: {NO_SPACE} ({tmp_path / 'truth.csv'})"]
    texts = [(t, m.severity, client.statustext(m)) for t, m in msgs if m.get_type() == "STATUSTEXT"]
    tlog = [(t, sev) for t, sev, text in texts if text == f"tlog stopped: {NO_SPACE}"]
    truth = [(t, sev) for t, sev, text in texts if text == f"truth log stopped: {NO_SPACE}"]
    assert len(tlog) == 1 and tlog[0][1] == mavlink.MAV_SEVERITY_ERROR
    assert len(truth) == 1 and truth[0][1] == mavlink.MAV_SEVERITY_CRITICAL
    # both found while flying, and the telemetry went on for seconds after them
    last = max(tlog[0][0], truth[0][0])
    assert sum(1 for t, m in msgs if t > last and m.get_type() == "HEARTBEAT") >= 1
    assert sum(1 for t, m in msgs if t > last and m.get_type() == "ATTITUDE") >= 20
    info = _strict_json((tmp_path / "run.json").read_text())
    assert info["log_errors"] == [f"{tmp_path / 'truth.csv'}: {NO_SPACE}", f"{tmp_path / 'flight.tlog'}: {NO_SPACE}"]
    assert info["stats"]["stop_reason"] == "duration reached" and info["stats"]["ticks"] == 1400
    assert [e for _, e in info["stats"]["events"]] == [f"truth log stopped: {NO_SPACE}"]
