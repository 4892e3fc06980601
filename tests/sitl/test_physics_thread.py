"""The physics on a thread of its own: the same numbers as the synchronous call, hand-over, idling, failure."""
from __future__ import annotations

import time

import numpy as np
import pytest

from sitl import physics_thread as pt_mod
from sitl.loop import SimLoop

from test_loop import SCRIPT, Commands, Scripted

pytestmark = pytest.mark.skipif(not pt_mod.JIT_ENABLED, reason="the physics thread needs numba")


@pytest.fixture
def thread(quad):
    t = pt_mod.PhysicsThread(quad, 1e-3)
    yield t
    t.close()


def _jobs(quad, hover, n=25):
    """Physics jobs from a spread of states: hover, climbing, rolled, on the ground."""
    x0, u0 = hover
    rng = np.random.default_rng(3)
    jobs = []
    for k in range(n):
        x = np.array(x0, float)
        x[3:6] += rng.normal(0.0, 2.0, 3)
        x[10:13] += rng.normal(0.0, 0.5, 3)
        u = np.asarray(u0, float) * rng.uniform(0.6, 1.3)
        t = 0.01 * k
        jobs.append((x, u, t, 10, 1e-3, t + 0.01))
    jobs.append((quad.resting_state(), np.zeros(quad.nu), 1.0, 10, 1e-3, 1.01))
    return jobs


def test_results_equal_the_synchronous_call_bit_for_bit(quad, hover, thread):
    for x, u, t, n, dt, t_end in _jobs(quad, hover):
        thread.submit(x, u, t, n, t_end)
        xt, bt = thread.collect()
        xs, bs = quad.advance_sampled(x, u, t, n, dt, t_end)
        np.testing.assert_array_equal(xt, xs)
        np.testing.assert_array_equal(bt, bs)


def test_results_are_fresh_arrays_and_inputs_are_copied_at_submit(quad, hover, thread):
    x0, u0 = hover
    x = np.array(x0, float)
    u = np.array(u0, float)
    thread.submit(x, u, 0.0, 10, 0.01)
    x[:] = np.nan                     # the caller reuses its arrays while the physics runs
    u[:] = 0.0
    x1, b1 = thread.collect()
    np.testing.assert_array_equal(x1, quad.advance_sampled(x0, u0, 0.0, 10, 1e-3, 0.01)[0])
    thread.submit(x0, u0, 0.0, 10, 0.01)
    x2, b2 = thread.collect()
    assert x2 is not x1 and b2 is not b1 and not np.shares_memory(x1, x2)
    np.testing.assert_array_equal(x1, x2)


def test_submit_and_collect_alternate(quad, hover, thread):
    x0, u0 = hover
    with pytest.raises(RuntimeError, match="without submit"):
        thread.collect()
    thread.submit(x0, u0, 0.0, 1, 0.001)
    with pytest.raises(RuntimeError, match="twice"):
        thread.submit(x0, u0, 0.0, 1, 0.001)
    thread.collect()


def test_an_idle_thread_sleeps_and_wakes_for_the_next_job(quad, hover):
    x0, u0 = hover
    t = pt_mod.PhysicsThread(quad, 1e-3, idle_spins=1000)
    try:
        deadline = time.monotonic() + 10
        while not t._parked and time.monotonic() < deadline:
            time.sleep(0.001)
        assert t._parked, "the kernel did not return to sleep when idle"
        for k in range(3):
            t.submit(x0, u0, 0.01 * k, 10, 0.01 * (k + 1))
            np.testing.assert_array_equal(t.collect()[0],
                                          quad.advance_sampled(x0, u0, 0.01 * k, 10, 1e-3, 0.01 * (k + 1))[0])
            time.sleep(0.01)          # long enough to park again between jobs
    finally:
        t.close()
    assert not t._thread.is_alive()
    t.close()                         # idempotent


def test_a_failing_kernel_is_reported_by_collect(quad, hover, thread):
    x0, u0 = hover
    bad = np.array(x0, float)
    bad[6:10] = 0.0                   # a zero quaternion: the plant divides by its norm
    with pytest.raises(ZeroDivisionError):
        quad.advance_sampled(bad, u0, 0.0, 1, 1e-3, 0.001)
    thread.submit(bad, u0, 0.0, 1, 0.001)
    with pytest.raises(RuntimeError, match="physics thread failed") as info:
        thread.collect()
    assert isinstance(info.value.__cause__, ZeroDivisionError)


def _fly(quad, hover, physics_thread, duration_s=1.6):
    x0, u0 = hover
    c = Scripted(quad, u0)
    loop = SimLoop(quad, c, speedup=0.0, participants=[Commands(c, SCRIPT)], x0=x0, physics_thread=physics_thread)
    loop.run(duration_s)
    return np.array(c.times), np.array(c.states), loop


def test_a_flight_is_the_same_with_and_without_the_thread(quad, hover):
    t_a, x_a, loop_a = _fly(quad, hover, True)
    t_b, x_b, loop_b = _fly(quad, hover, False)
    assert loop_a._use_physics_thread and not loop_b._use_physics_thread
    assert loop_a._physics_thread is None                       # closed and dropped with the loop
    np.testing.assert_array_equal(t_a, t_b)
    np.testing.assert_array_equal(x_a, x_b)                     # bit for bit
    np.testing.assert_array_equal(loop_a.x, loop_b.x)
    assert x_a[-1][2] < x_a[0][2] - 0.05                        # the script flew the vehicle


def test_auto_uses_the_thread_only_free_running_and_with_a_core_free(quad, hover, monkeypatch, tmp_path):
    x0, u0 = hover
    c = Scripted(quad, u0)
    monkeypatch.setattr(pt_mod, "available", lambda: True)
    assert SimLoop(quad, c, speedup=0.0)._use_physics_thread
    assert not SimLoop(quad, c, speedup=1.0)._use_physics_thread
    assert SimLoop(quad, c, speedup=1.0, physics_thread=True)._use_physics_thread
    # not beside a truth log, whose writer process needs the second core (the log opens at start())
    assert not SimLoop(quad, c, speedup=0.0, truth_csv=tmp_path / "truth.csv")._use_physics_thread
    assert SimLoop(quad, c, speedup=0.0, truth_csv=tmp_path / "t2.csv", physics_thread=True)._use_physics_thread
    monkeypatch.setattr(pt_mod, "available", lambda: False)
    assert not SimLoop(quad, c, speedup=0.0)._use_physics_thread


def test_available_needs_a_free_core(monkeypatch):
    monkeypatch.setattr(pt_mod, "_usable_cpus", lambda: 1)
    assert not pt_mod.available()
    monkeypatch.setattr(pt_mod, "_usable_cpus", lambda: 2)
    monkeypatch.setattr(pt_mod, "_runnable_tasks", lambda: 2)      # another busy process besides this one
    assert not pt_mod.available()
    monkeypatch.setattr(pt_mod, "_runnable_tasks", lambda: 1)
    assert pt_mod.available()
    monkeypatch.setattr(pt_mod, "_runnable_tasks", lambda: None)   # unknown: the CPU count decides
    assert pt_mod.available()
