"""TlogWriter: the tlog format, and a log that stops itself on an error instead of its caller."""
from __future__ import annotations

import errno
import os
import struct

import pytest

from autopilot.mavlink.tlog import TlogWriter

ENOSPC = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


class FullDisk:
    """A file object whose writes fail as on a full disk (and that records being closed)."""

    def __init__(self, fh):
        self.fh = fh
        self.closed = False

    def write(self, data):
        raise ENOSPC

    def flush(self):
        raise ENOSPC

    def close(self):
        self.closed = True
        self.fh.close()


def test_packets_are_stamped_big_endian_microseconds(tmp_path):
    w = TlogWriter(tmp_path / "f.tlog")
    w.write(1_700_000_000_123_456, b"\xfd\x01\x02")
    w.write(1_700_000_000_223_456, b"\xfe\x03")
    w.close()
    w.close()
    assert w.closed and w.error is None
    assert (tmp_path / "f.tlog").read_bytes() == (struct.pack(">Q", 1_700_000_000_123_456) + b"\xfd\x01\x02"
                                                  + struct.pack(">Q", 1_700_000_000_223_456) + b"\xfe\x03")


def test_a_failed_write_stops_the_log_and_reports_once(tmp_path):
    told = []
    w = TlogWriter(tmp_path / "f.tlog", on_error=told.append)
    w.write(1, b"ok")
    fake = FullDisk(w._fh)
    w._fh = fake
    w.write(2, b"lost")                       # does not raise
    assert w.closed and fake.closed
    assert told == ["tlog stopped: No space left on device"]
    assert w.error == f"{tmp_path / 'f.tlog'}: No space left on device"
    for k in range(100):                       # later writes, flushes and the close: nothing more
        w.write(3 + k, b"x")
    w.flush()
    w.maybe_flush()
    w.close()
    assert len(told) == 1


def test_a_full_device_fails_at_the_flush_and_is_reported_once(tmp_path):
    """/dev/full accepts the open and the buffered writes, and refuses the flush (a real ENOSPC)."""
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    os.symlink("/dev/full", tmp_path / "f.tlog")
    told = []
    w = TlogWriter(tmp_path / "f.tlog", on_error=told.append, flush_s=0.0)
    w.write(1, b"\xfd" * 100)
    assert not w.closed and told == []
    w.maybe_flush()
    assert w.closed and told == ["tlog stopped: No space left on device"]
    w.write(2, b"\xfd" * 100_000)
    w.close()
    assert len(told) == 1


def test_a_failure_at_close_is_reported(tmp_path):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    os.symlink("/dev/full", tmp_path / "f.tlog")
    told = []
    w = TlogWriter(tmp_path / "f.tlog", on_error=told.append)
    w.write(1, b"\xfd" * 100)
    w.close()
    assert w.closed and told == ["tlog stopped: No space left on device"]


def test_maybe_flush_flushes_at_most_every_flush_s(tmp_path, monkeypatch):
    from types import SimpleNamespace

    import autopilot.mavlink.tlog as tlog
    now = [5000.0]
    monkeypatch.setattr(tlog, "time", SimpleNamespace(monotonic=lambda: now[0]))
    w = TlogWriter(tmp_path / "f.tlog", flush_s=1.0)
    w.write(1, b"a")
    w.maybe_flush()                            # the first call flushes (none before)
    assert (tmp_path / "f.tlog").stat().st_size == 9
    w.write(2, b"b")
    now[0] += 0.9
    w.maybe_flush()                            # within the second: still buffered
    assert (tmp_path / "f.tlog").stat().st_size == 9
    now[0] += 0.2
    w.maybe_flush()
    assert (tmp_path / "f.tlog").stat().st_size == 18
    w.close()


def test_a_callback_that_raises_does_not_reach_the_writer(tmp_path, capsys):
    def bad(message):
        raise RuntimeError("the report failed too")
    w = TlogWriter(tmp_path / "f.tlog", on_error=bad)
    w._fh = FullDisk(w._fh)
    w.write(1, b"x")
    assert w.closed and "the report failed too" in capsys.readouterr().err


def test_a_path_that_cannot_be_opened_raises(tmp_path):
    with pytest.raises(OSError):
        TlogWriter(tmp_path / "missing" / "f.tlog")
