"""What every sensor model shares: its own sample rate, a seeded noise source, saturation and LSBs.

A sensor runs at ``rate_hz`` on the simulation clock: its ``k``-th sample is due at
``k / rate_hz`` seconds (``k = 0, 1, 2, ...``), rounded up to the microsecond, whatever the rate
of the calls.  Times are accepted as float seconds or as integer microseconds (a Python or
numpy integer is read as microseconds, a float as seconds), so a loop with an integer
microsecond clock and a test with float seconds see the same schedule.

The verbs of every sensor (:class:`Sensor`):

* ``reset(seed)``: back to the state it had when built with that seed (turn-on biases drawn
  again, processes restarted, first sample due at time 0); equal seeds give equal series.
* ``due(t)``: whether a sample is due at ``t``; ``next_due_us``: when the next one is.
* ``sample(t, ...)``: take a sample now (due or not) from the truth passed in, and return the
  reading (an immutable ``NamedTuple``); the schedule moves past ``t``.
* ``poll(t, ...)``: ``sample(t, ...)`` if one is due, else ``None``: what a loop calls every
  physics step.

Noise is drawn from ``numpy.random.default_rng(seed)`` (PCG64) in blocks of standard normals
(:class:`NormalStream`), which makes a draw cost a slice instead of a generator call; the order
of the draws is fixed by the code, so a series depends only on the seed, the parameters and the
times and truths passed in.

White noise of a density ``N`` (unit/sqrt(Hz)) sampled at ``rate_hz`` has the standard deviation
``N sqrt(rate_hz)``: the sensor's noise bandwidth is taken as its Nyquist band (no anti-aliasing
or digital low-pass filter is modelled).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["Sensor", "NormalStream", "time_us", "quantise", "US_PER_S"]

US_PER_S = 1_000_000


def time_us(t) -> int:
    """A time as integer microseconds: an integer is microseconds already, a float is seconds."""
    if isinstance(t, (int, np.integer)) and not isinstance(t, bool):
        return int(t)
    return int(round(float(t) * US_PER_S))


def quantise(x, lsb):
    """``x`` rounded to a multiple of ``lsb`` (``lsb = 0``: unchanged)."""
    return lsb * np.rint(x / lsb) if lsb > 0.0 else x


class NormalStream:
    """Standard normal draws from a generator, taken from a block drawn ahead.

    Parameters
    ----------
    rng : numpy.random.Generator
    block : int
        Normals drawn at a time; a request that does not fit the rest of a block starts a new
        block (the rest is discarded), so the stream is a pure function of the generator's seed
        and the sequence of request sizes.

    Notes
    -----
    The block is one preallocated array (``buffer``) refilled in place, and the position in it is
    ``position[0]`` (a one-element array): a compiled kernel can take its draws from them directly
    (:mod:`sitl.sensors.kernels`), and :class:`sitl.sensors.tick.TickSensors` can move both into
    arrays of its own (:meth:`share`). A request of more than ``block`` normals gets a block of its
    size (a new array).
    """

    def __init__(self, rng: np.random.Generator, block: int = 4096):
        self.block = int(block)
        self.buffer = np.empty(self.block)
        self.position = np.zeros(1, dtype=np.int64)
        self.restart(rng)

    def restart(self, rng: np.random.Generator) -> None:
        """Draw from ``rng`` from now on, starting with a new block (none drawn ahead)."""
        self.rng = rng
        self.position[0] = self.buffer.shape[0]          # used up: the first request draws a block

    def share(self, buffer: np.ndarray, position: np.ndarray) -> None:
        """Keep the block in ``buffer`` (an array of ``block`` floats) and the position in
        ``position`` (a one-element int64 array) from now on, their contents copied over."""
        buffer[:] = self.buffer
        position[0] = self.position[0]
        self.buffer, self.position = buffer, position

    def refill(self, n: int = 0) -> None:
        """A new block (of ``max(block, n)`` normals), the position at its start."""
        if n > self.buffer.shape[0]:
            self.buffer = self.rng.standard_normal(n)
        else:
            self.buffer[:] = self.rng.standard_normal(self.buffer.shape[0])
        self.position[0] = 0

    def short(self, n: int) -> bool:
        """Whether a request of ``n`` normals starts a new block."""
        return int(self.position[0]) + n > self.buffer.shape[0]

    def take(self, n: int) -> np.ndarray:
        """``n`` standard normals (a read-only view: copy it to keep it)."""
        i = int(self.position[0])
        if i + n > self.buffer.shape[0]:
            self.refill(n)
            i = 0
        self.position[0] = i + n
        return self.buffer[i:i + n]

    def one(self) -> float:
        """One standard normal."""
        return float(self.take(1)[0])


class Sensor:
    """Base of the sensor models: the rate, the schedule, the seeded generator.

    Parameters
    ----------
    rate_hz : float
        Sample rate (Hz).
    seed : int
        Seed of the sensor's ``numpy.random.Generator``.

    Attributes
    ----------
    rng : numpy.random.Generator
        The generator (turn-on draws come from it directly, in a fixed order, before any noise).
    normals : NormalStream
        The noise source.
    Notes
    -----
    The schedule lives in ``schedule`` (4 floats: the next due time in us, the last sample's time in
    s, 1 once a sample was taken, the samples taken), which a compiled kernel may update in place
    (:mod:`sitl.sensors.kernels`); ``next_due_us`` and ``samples_taken`` read it.

    A subclass implements ``_restart()`` (draw its turn-on values and restart its processes, called
    by :meth:`reset`) and ``sample(t, ...)``, which calls :meth:`_step` first to get the time in
    seconds and the time elapsed since the previous sample.
    """

    def __init__(self, rate_hz: float, seed: int = 0):
        rate_hz = float(rate_hz)
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        self.schedule = np.zeros(4)
        self.reset(seed)

    @property
    def next_due_us(self) -> int:
        """When the next sample is due (us)."""
        return int(self.schedule[0])

    @property
    def samples_taken(self) -> int:
        """Samples since the last :meth:`reset`."""
        return int(self.schedule[3])

    # ------------------------------------------------------------ the verbs
    def reset(self, seed: int | None = None) -> None:
        """Restart as built with ``seed`` (default: the current seed): turn-on values drawn again,
        processes restarted, the first sample due at time 0."""
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
            self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        if getattr(self, "normals", None) is None:
            self.normals = NormalStream(self.rng)
        else:
            self.normals.restart(self.rng)
        self.schedule[:] = 0.0
        self._restart()

    def due(self, t) -> bool:
        """Whether a sample is due at ``t`` (float seconds or integer microseconds)."""
        return time_us(t) >= self.next_due_us

    def poll(self, t, *truth, **kw):
        """``sample(t, ...)`` if a sample is due at ``t``, else None."""
        if time_us(t) < self.next_due_us:
            return None
        return self.sample(t, *truth, **kw)

    # ------------------------------------------------------------ for subclasses
    def _restart(self) -> None:          # pragma: no cover - every model overrides it
        raise NotImplementedError

    def _step(self, t) -> tuple[float, float]:
        """Book a sample at ``t``: returns ``(t_s, dt_s)``, the time in seconds and the time since
        the previous sample (0 for the first), and moves the schedule to the first due instant
        after ``t``."""
        t_us = time_us(t)
        t_s = t_us / US_PER_S
        sch = self.schedule
        dt = 0.0 if sch[2] == 0.0 else max(t_s - float(sch[1]), 0.0)
        k = math.floor(t_us * self.rate_hz / US_PER_S) + 1      # the first instant after t
        nxt = math.ceil(k * US_PER_S / self.rate_hz - 1e-6)
        if nxt <= t_us:                                         # float rounding at an instant
            nxt = math.ceil((k + 1) * US_PER_S / self.rate_hz - 1e-6)
        sch[0] = nxt
        sch[1] = t_s
        sch[2] = 1.0
        sch[3] += 1.0
        return t_s, dt
