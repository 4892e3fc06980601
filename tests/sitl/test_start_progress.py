"""A slow first start says what it is doing; a quick one says nothing."""
from __future__ import annotations

import time

from sitl import _jit
from sitl.__main__ import _StartProgress


def test_a_slow_start_prints_progress_lines_and_a_quick_one_none():
    said = []
    p = _StartProgress(said.append, first_s=0.05, every_s=0.05)
    time.sleep(0.3)
    p.cancel()
    time.sleep(0.1)
    n = len(said)
    assert n >= 2 and "still starting" in said[0] and "gain schedule" in said[0]
    time.sleep(0.15)
    assert len(said) == n                      # cancelled: quiet
    quick = []
    q = _StartProgress(quick.append, first_s=0.5)
    q.cancel()
    time.sleep(0.6)
    assert quick == []


def test_the_kernel_cache_is_cold_in_an_empty_folder(tmp_path, monkeypatch):
    if not _jit.JIT_ENABLED:
        assert _jit.kernel_cache_is_warm()         # nothing to compile
        return
    monkeypatch.setattr(_jit._numba.config, "CACHE_DIR", str(tmp_path / "numba-empty"))
    assert not _jit.kernel_cache_is_warm()
    (tmp_path / "numba-empty" / "sitl").mkdir(parents=True)
    (tmp_path / "numba-empty" / "sitl" / "vehicle._plant-1.py311.nbi").write_bytes(b"")
    assert _jit.kernel_cache_is_warm()
