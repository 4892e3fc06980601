"""Two emulators with one system id on one machine: the second one learns who holds the id."""
from __future__ import annotations

import os

import pytest

from sitl import instance


@pytest.fixture(autouse=True)
def runtime_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    return tmp_path


@pytest.mark.skipif(instance.fcntl is None, reason="POSIX flock only")
def test_a_second_claim_of_a_system_id_names_the_holder():
    first, holder = instance.claim_sysid(1, "hybrid_plane, out udp:127.0.0.1:14550")
    assert first is not None and holder is None
    second, holder = instance.claim_sysid(1, "hybrid_quadrotor")
    assert second is None and holder == f"pid {os.getpid()}: hybrid_plane, out udp:127.0.0.1:14550"
    other, holder = instance.claim_sysid(2, "hybrid_quadrotor")      # another id is free
    assert other is not None and holder is None
    first.release()
    first.release()                                                   # idempotent
    again, holder = instance.claim_sysid(1, "hybrid_quadrotor")
    assert again is not None and holder is None
    again.release()
    other.release()


@pytest.mark.skipif(instance.fcntl is None or not hasattr(os, "O_NOFOLLOW"), reason="POSIX only")
def test_a_planted_symlink_is_not_written_through(runtime_dir):
    victim = runtime_dir / "victim.txt"
    victim.write_text("keep me")
    instance._lock_path(7).symlink_to(victim)
    claim, holder = instance.claim_sysid(7, "x")
    assert claim is None and holder is None
    assert victim.read_text() == "keep me"
