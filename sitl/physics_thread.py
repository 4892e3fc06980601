"""The physics on a second core: a compiled kernel that waits for jobs without the GIL.

Why
---
A tick of the loop is: the controller update (Python), the tick's outputs
(telemetry and the truth-log row, Python), then ``divider`` physics steps (one
compiled call).  The outputs do not feed the physics, and the physics does not
feed the outputs, so on a machine with a second core they can run at the same
time.  Handing the physics to an ordinary Python thread does not pay: each
hand-over then goes through the GIL and a futex wake-up, which on a virtual
machine costs tens of microseconds (a helper *output* thread, measured:
62x real time against 82x without it).

How
---
:class:`PhysicsThread` starts one thread that enters a compiled kernel,
:func:`_serve`, and stays in it: the kernel releases the GIL and spins on a
job counter (an atomic acquire load, so the compiler re-reads it).  The loop
writes the start state, the input and the times into arrays the kernel shares,
then bumps the counter (:meth:`PhysicsThread.submit`); the kernel runs exactly
:func:`sitl.physics.vehicle._advance_truth`, the function the synchronous
:meth:`~sitl.physics.vehicle.Vehicle.advance_sampled` runs, writes its results and
publishes them with an atomic release store of the finished job's number.
:meth:`PhysicsThread.collect` waits for that number and copies the results
out.  The flight is therefore the same, bit for bit, with and without the
thread (``tests/sitl/test_physics_thread.py``).

x86 and ARM order these plain stores and the atomic ones as needed: the job
arrays are written before the counter (program order, then a release store on
the kernel's side, and CPython's own stores are in program order and the
counter's store happens after them); the kernel's acquire load sees the job
whole.

Idle and failure
----------------
A kernel that sees no job for ``idle_spins`` polls returns to Python and the
thread sleeps on an :class:`threading.Event` until the next job (so a loop
that is paused, or waits on the wall clock, does not keep a core busy).  The
loop's wait spins for a while, then yields the CPU, so on an over-subscribed
machine the two threads do not starve each other.  An exception in the kernel
ends the thread; :meth:`collect` raises it in the loop.
"""
from __future__ import annotations

import os
import threading
import time

import numpy as np

from sitl._jit import JIT_ENABLED, njit
from sitl.physics.vehicle import _advance_truth

__all__ = ["PhysicsThread", "available"]

# ctl layout (int64): the last submitted job, the last finished job; -1 submitted = stop
C_SUBMITTED, C_DONE = 0, 1
# job layout (float64): start time, step, number of steps, time of the end state's truth numbers
J_T0, J_DT, J_N, J_T1 = 0, 1, 2, 3

if JIT_ENABLED:
    from numba.core import cgutils, types
    from numba.extending import intrinsic

    def _int64_item(arr, i):
        """Whether ``(arr, i)`` types an item of an int64 array (the intrinsics' one case)."""
        return isinstance(arr, types.Array) and arr.dtype == types.int64 and isinstance(i, types.Integer)

    def _item_pointer(context, builder, sig, args):
        """The address of ``args[0][args[1]]`` (strides honoured)."""
        aty = sig.args[0]
        ary = context.make_array(aty)(context, builder, args[0])
        idx = context.cast(builder, args[1], sig.args[1], types.intp)
        return cgutils.get_item_pointer(context, builder, aty, ary, [idx])

    @intrinsic
    def _load_acquire(typingctx, arr, i):
        """``arr[i]`` of an int64 array as an atomic acquire load (never hoisted out of a loop)."""
        if not _int64_item(arr, i):
            return None

        def codegen(context, builder, sig, args):
            return builder.load_atomic(_item_pointer(context, builder, sig, args), "acquire", 8)
        return types.int64(arr, i), codegen

    @intrinsic
    def _store_release(typingctx, arr, i, value):
        """``arr[i] = value`` of an int64 array as an atomic release store (earlier stores are seen first)."""
        if not (_int64_item(arr, i) and isinstance(value, types.Integer)):
            return None

        def codegen(context, builder, sig, args):
            val = context.cast(builder, args[2], sig.args[2], types.int64)
            builder.store_atomic(val, _item_pointer(context, builder, sig, args), "release", 8)
            return context.get_dummy_value()
        return types.void(arr, i, value), codegen

    @njit(borrow=True)
    def _serve(ctl, job, x0, u, co, m, x, ws, pw, capacity_C, buf, idle_spins):
        """Run physics jobs until told to stop (returns 0) or idle for ``idle_spins`` polls (returns 1).

        A job is :func:`sitl.physics.vehicle._advance_truth` from ``x0`` under ``u`` with the times in ``job``;
        its results land in ``x`` and ``buf``.  Called without the GIL (the module's ``njit`` is nogil).
        """
        done = ctl[C_DONE]
        spins = 0
        while True:
            s = _load_acquire(ctl, C_SUBMITTED)
            if s < 0:
                return 0
            if s == done:
                spins += 1
                if spins >= idle_spins:
                    return 1
                continue
            spins = 0
            _advance_truth(job[J_T0], x0, u, job[J_DT], np.int64(job[J_N]), co, m, x, ws, pw, job[J_T1],
                           capacity_C, buf)
            done = s
            _store_release(ctl, C_DONE, s)
else:  # pragma: no cover - without numba the kernel would hold the GIL: no thread
    _serve = None


#: bytes per cache line; arrays the two threads share start on a line (a page) of their own
_LINE = 64
_PAGE = 4096


def _isolated(a) -> np.ndarray:
    """A copy of ``a`` on whole cache lines of its own (page-aligned, padded to a line).

    A small numpy array shares its cache lines with whatever the allocator put next to it, often
    Python objects the loop thread writes all the time: every such write would evict the line from
    the physics thread's cache (false sharing), and every write of the physics thread's scratch
    from the loop thread's.  Measured without it: the physics on its own core ran slower than inline.
    """
    a = np.asarray(a)
    nbytes = max(a.nbytes, 1)
    raw = np.zeros(-(-nbytes // _LINE) * _LINE + _PAGE, dtype=np.uint8)
    off = (-raw.ctypes.data) % _PAGE
    out = raw[off:off + a.nbytes].view(a.dtype).reshape(a.shape)
    out[...] = a
    return out


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _runnable_tasks() -> int | None:
    """Threads runnable right now, this one included (Linux ``/proc/loadavg``), or None where unknown."""
    try:
        with open("/proc/loadavg") as fh:
            return int(fh.read().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return None


def available(samples: int = 5, interval_s: float = 0.002) -> bool:
    """Whether a physics thread would have a core to itself: compiled kernels, at least two usable
    CPUs, and no more runnable threads than CPUs less one (this one included), the fewest of
    ``samples`` looks ``interval_s`` apart (a kernel thread or a finishing log writer is runnable
    for a moment; another busy process stays).  Two free-running flights side by side, as
    ``pytest -n 2`` gives, would only take turns on the cores, each spinning while it waits."""
    cpus = _usable_cpus()
    if not JIT_ENABLED or cpus < 2:
        return False
    fewest = None
    for k in range(max(1, samples)):
        if k:
            time.sleep(interval_s)
        n = _runnable_tasks()
        if n is None:
            return True                   # unknown: the CPU count decides
        fewest = n if fewest is None else min(fewest, n)
        if fewest <= cpus - 1:
            return True
    return False


class PhysicsThread:
    """A vehicle's :meth:`~sitl.physics.vehicle.Vehicle.advance_sampled` on a thread of its own (see the module notes).

    Parameters
    ----------
    vehicle : sitl.physics.vehicle.Vehicle
        Its compiled call's constant arguments (:meth:`~sitl.physics.vehicle.Vehicle.sampled_kernel`) are
        read once, at construction.
    dt_s : float
        Physics step (s).
    idle_spins : int
        Polls of an empty job counter before the kernel returns and the thread sleeps.
    wait_spins : int
        Polls of :meth:`collect` before it starts yielding the CPU between polls.

    Use :meth:`submit` then :meth:`collect`, alternately; :meth:`close` ends the thread.
    """

    def __init__(self, vehicle, dt_s: float, idle_spins: int = 2_000_000, wait_spins: int = 2_000):
        if not JIT_ENABLED:
            raise RuntimeError("the physics thread needs numba (SITL_NO_JIT is set or numba is missing)")
        self.dt_s = float(dt_s)
        k = vehicle.sampled_kernel(self.dt_s)
        # each array on lines of its own (see _isolated); the job counter and the done counter apart,
        # as one thread writes each and the other polls it
        self._ctl = _isolated(np.zeros(2 * _LINE // 8, dtype=np.int64))[::_LINE // 8]
        self._job = _isolated(np.zeros(4))
        self._x0 = _isolated(np.zeros(vehicle.nx))
        self._u = _isolated(np.zeros(vehicle.nu))
        self._x = _isolated(np.zeros(vehicle.nx))
        self._buf = _isolated(np.zeros(k.numbers_size))
        model = tuple(_isolated(a) if isinstance(a, np.ndarray) else a for a in k.model)
        self._args = (self._ctl, self._job, self._x0, self._u, _isolated(k.coefficients), model, self._x,
                      _isolated(np.zeros(k.scratch_size)), _isolated(np.zeros(k.plant_scratch_shape)), k.capacity_C,
                      self._buf, int(idle_spins))
        self._wait_spins = int(wait_spins)
        self._seq = 0
        self._pending = False
        self._error: BaseException | None = None
        self._parked = False
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._main, name="sitl-physics", daemon=True)
        self._thread.start()

    def _main(self):
        ctl = self._ctl
        try:
            while _serve(*self._args):          # 1: idle, sleep until the next job
                self._wake.clear()
                self._parked = True
                if ctl[C_SUBMITTED] == ctl[C_DONE]:     # no job came in meanwhile
                    self._wake.wait()
                self._parked = False
        except BaseException as exc:            # handed to the loop by collect()
            self._error = exc

    def submit(self, x, u, t: float, n_steps: int, t_end: float):
        """Start ``n_steps`` physics steps from state ``x`` at time ``t`` (s) under input ``u``.

        The truth numbers are of the end state at ``t_end`` (s), as in
        :meth:`~sitl.physics.vehicle.Vehicle.advance_sampled`.  ``x`` and ``u`` are copied at once.
        """
        if self._pending:
            raise RuntimeError("submit() twice without collect()")
        self._x0[:] = x
        self._u[:] = u
        job = self._job
        job[J_T0] = t
        job[J_DT] = self.dt_s
        job[J_N] = n_steps
        job[J_T1] = t_end
        self._seq += 1
        self._ctl[C_SUBMITTED] = self._seq       # after the job's arrays: the kernel may start at once
        self._pending = True
        if self._parked:
            self._wake.set()

    def collect(self):
        """Wait for the submitted job; returns ``(x_end, numbers)``, fresh arrays, as ``advance_sampled`` does."""
        if not self._pending:
            raise RuntimeError("collect() without submit()")
        ctl = self._ctl
        seq = self._seq
        n = 0
        while ctl[C_DONE] != seq:
            n += 1
            if n > self._wait_spins:
                if self._error is not None or not self._thread.is_alive():
                    self._pending = False
                    raise RuntimeError("the physics thread failed") from self._error
                os.sched_yield()                  # over-subscribed: let the physics thread run
        self._pending = False
        return self._x.copy(), self._buf.copy()

    def close(self):
        """End the thread (idempotent)."""
        if self._thread.is_alive():
            self._ctl[C_SUBMITTED] = -1
            self._wake.set()
            self._thread.join(timeout=10)
