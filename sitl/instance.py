"""Which emulators run on this machine, by MAVLink system id.

Two emulators started with the same ``--sysid`` send to the same ground-station ports by default;
the ground station then sees one vehicle whose telemetry jumps between two, and both obey its
commands.  Each emulator therefore holds an advisory lock (``flock``) on a small file named after
its system id (and the user id) in the runtime directory while it runs; a second one finds the lock
held, reads who holds it, and warns.  The lock goes with the process, however it ends.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no check
    fcntl = None

__all__ = ["SysidClaim", "claim_sysid"]


def _lock_path(sysid: int) -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    uid = os.getuid() if hasattr(os, "getuid") else 0
    return Path(base) / f"hybrid-sitl-u{uid}-sysid{int(sysid)}.lock"


class SysidClaim:
    """A held claim on a system id (see the module notes); :meth:`release` drops it (idempotent)."""

    def __init__(self, fd: int, path: Path):
        self._fd, self.path = fd, path

    def release(self):
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def claim_sysid(sysid: int, description: str) -> tuple[SysidClaim | None, str | None]:
    """Claim ``sysid`` for this process, describing it (pid, ports) for whoever checks later.

    Returns
    -------
    claim : SysidClaim or None
        The claim (keep it for as long as the emulator runs), or None if it could not be taken.
    holder : str or None
        When another running emulator holds the id, what it wrote about itself; else None.
    """
    if fcntl is None:
        return None, None
    path = _lock_path(sysid)
    try:
        # O_NOFOLLOW: a symlink planted in a shared /tmp must not make us write through it
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o600)
    except OSError:
        return None, None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            holder = os.read(fd, 4096).decode("utf-8", "replace").strip() or "another emulator"
        except OSError:
            holder = "another emulator"
        os.close(fd)
        return None, holder
    except OSError:
        os.close(fd)
        return None, None
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()}: {description}\n".encode())
    except OSError:
        pass
    return SysidClaim(fd, path), None
