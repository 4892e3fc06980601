"""``flight.tlog``: every MAVLink packet, each an 8-byte big-endian unix-us timestamp + the raw packet.

The format of MAVProxy and QGroundControl telemetry logs, read by
``mavutil.mavlink_connection("flight.tlog")``, ``mavlogdump.py`` and MAVExplorer.

A log must never end a flight: the first write, flush or close that fails (a full disk, an I/O
error, a removed device) closes the file, keeps the error, calls ``on_error`` once, and every
later write is ignored.  Only opening the file raises (before anything flies).
"""
from __future__ import annotations

import struct
import sys
import time
import traceback
from pathlib import Path

__all__ = ["TlogWriter"]

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append-only writer of a telemetry log that stops itself, rather than its caller, on an error.

    Parameters
    ----------
    path : path
        The log file (created or truncated; its folder must exist).
    on_error : callable, optional
        ``on_error(message)``, called once, at the first failure, with a one-line message such as
        ``"tlog stopped: No space left on device"``.
    flush_s : float
        :meth:`maybe_flush` flushes at most this often (wall-clock seconds).
    buffering : int
        Write buffer size, bytes.
    first_flush_s : float, optional
        The first flush comes this long (modulo ``flush_s``) after the first :meth:`maybe_flush`,
        not at it; the later ones every ``flush_s`` as usual.  Writers of several vehicles in one
        process get different ones, so that they do not all flush at one tick (a fleet's vehicle
        *i*: *i* ticks).  None (default): at the first :meth:`maybe_flush`.

    Raises
    ------
    OSError
        When the file cannot be opened.
    """

    def __init__(self, path, on_error=None, flush_s: float = 1.0, buffering: int = 1 << 16,
                 first_flush_s: float | None = None):
        self.path = Path(path)
        self.on_error = on_error
        self.flush_s = float(flush_s)
        #: ``"<path>: <reason>"`` once the log has stopped on an error, else None
        self.error: str | None = None
        self._last_flush = 0.0
        self._first_flush_s = (None if first_flush_s is None or not self.flush_s > 0
                               else float(first_flush_s) % self.flush_s)
        self._fh = open(self.path, "wb", buffering=buffering)

    @property
    def closed(self) -> bool:
        return self._fh is None

    def write(self, unix_us: int, buf: bytes):
        """Append one packet ``buf`` stamped ``unix_us`` (microseconds since the unix epoch)."""
        fh = self._fh
        if fh is None:
            return
        try:
            fh.write(_STAMP.pack(unix_us) + buf)
        except OSError as exc:
            self._fail(exc)

    def maybe_flush(self):
        """Flush if the last flush is more than ``flush_s`` of wall time ago (call it every tick)."""
        if self._fh is None:
            return
        now = time.monotonic()
        if self._first_flush_s is not None:     # the first flush, first_flush_s from now
            self._last_flush = now - self.flush_s + self._first_flush_s
            self._first_flush_s = None
        if now - self._last_flush > self.flush_s:
            self._last_flush = now
            self.flush()

    def flush(self):
        fh = self._fh
        if fh is None:
            return
        try:
            fh.flush()
        except OSError as exc:
            self._fail(exc)

    def close(self):
        """Write what is buffered and close (idempotent; a failure here is reported like any other)."""
        fh, self._fh = self._fh, None
        if fh is None:
            return
        try:
            fh.close()
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError):
        fh, self._fh = self._fh, None
        if fh is not None:
            try:
                fh.close()          # closes the file even when the flush of its buffer fails again
            except OSError:
                pass
        if self.error is not None:
            return
        reason = exc.strerror or str(exc)
        self.error = f"{self.path}: {reason}"
        if self.on_error is not None:
            try:
                self.on_error(f"tlog stopped: {reason}")
            except Exception:       # the report of a lost log must not end the flight either
                traceback.print_exc(file=sys.stderr)
