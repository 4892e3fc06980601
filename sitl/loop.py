"""The simulation loop: owns time, steps the physics, hosts a flight controller.

Clock and rates
---------------
Simulation time is an integer number of microseconds (``t_us``); floating-point
seconds are derived from it (``t_us * 1e-6``) and never accumulated.  The
physics runs at a fixed rate (``physics_hz``, 1 kHz by default, whose period
must be a whole number of microseconds).  The hosted controller runs every
``divider = physics_hz / controller.rate_hz`` physics steps (an integer, or
the loop refuses to start); between two controller updates the command is held
and the physics is advanced by **one** compiled call,
``vehicle.advance_sampled(x, u, t, divider, dt, t_next)``, which also returns
the truth numbers of the end state (the next tick's sample).  A controller
update is a *tick*.  Free-running without a truth log on a machine with a core
to spare, that call runs on a thread of its own while the loop sends the tick's telemetry and
truth-log row (:mod:`sitl.physics_thread`; the same numbers, bit for bit).
Participants (telemetry, logging, scripted commands) run at ticks and schedule
themselves in whole ticks, so every stream's period is an integer multiple of
the physics period too (e.g. 10 ms at a 100 Hz controller).

Pacing
------
``speedup`` > 0 paces the loop against the wall clock: tick ``k`` is due at
``wall0 + t_us(k) / speedup`` measured from a fixed origin (the loop sleeps,
or waits on its participants' sockets, until each absolute deadline), so sleep
errors never accumulate and sim time does not drift from wall time.
``speedup = 1`` is real time; ``speedup = 0`` runs as fast as possible.  ``clock="stepped"`` runs
no tick on its own: :meth:`SimLoop.run_stepped` advances sim time only when a test asks, serving
the participants' input between steps (:mod:`sitl.stepping`).  If the
loop falls more than ``max_lag_s`` behind (the process was suspended, the
machine is overloaded) it re-bases its origin instead of racing to catch up
and counts a *slip*.  The physics never depends on the pacing: the chunking of
the integration is fixed by the divider alone, so the same commands at the
same sim times give the same flight, bit for bit, at any speedup.

Hosting
-------
The loop never imports ``autopilot``.  It hosts one
:class:`~sitl.controller.FlightController` (``rate_hz``, ``update(truth)``)
and any number of *participants*; the controller is itself a participant if it
has any of these optional methods (all called with sim time ``t_us``):

``start(host)``
    once, before the first tick; ``host`` is the :class:`SimLoop` (its
    ``tick_us``, ``physics_dt_us``, ``vehicle``, ``config``,
    ``unix_time_us(t_us)``, ``request_stop()``, ``load_permille``,
    ``stagger_ticks`` and ``reset_vehicle()``: the vehicle back at rest at
    the origin, the crash flag cleared - what a simulator's reboot does).
    ``stagger_ticks`` (0 unless a host of several loops sets it: a fleet's
    vehicle *i* has *i*) is how many ticks after the loop's first tick a
    participant's periodic work (telemetry streams, log flushes) falls due:
    a stream of period *P* ticks then runs at the ticks ``k`` with
    ``k % P == stagger_ticks % P``, so the vehicles of a fleet do not all
    send their 1 Hz messages at one tick.
``service_io(t_us)``
    read inputs without blocking: called at the start of every tick and
    whenever one of ``io_handles()`` (sockets, anything with ``fileno``)
    becomes readable while the loop waits for a deadline.  Returning ``False``
    says its input budget for this tick is used and the rest is left waiting on
    purpose: the loop then stops watching its handles until the next deadline
    (it sleeps instead of spinning on a socket that stays readable).
``before_update(t_us, truth)``
    just before the controller update (scripted commands go here).
``after_update(t_us, truth, command)``
    just after it (telemetry goes here).
``on_event(t_us, text)``
    a simulation event (``"crash: ..."``, ``"truth log stopped: ..."``).
``log_errors() -> list``
    the participant's own logs that stopped on an error (``"<path>: <reason>"``); with the
    truth log's, :meth:`SimLoop.log_errors` (``run.json``).
``log_fields() -> dict``
    (controller only) extra truth-log columns, e.g. ``{"mode": "QHOVER"}``.
``stop()``
    once, when the loop ends (close sockets and logs).
"""
from __future__ import annotations

import json
import math
import re
import select
import struct
import subprocess
import sys
import time
from array import array
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sitl import physics_thread as _physics_thread
from sitl.geodesy import DEFAULT_HOME

__all__ = ["SitlConfig", "SimLoop", "LoopStats", "TruthLog", "TRUTH_COLUMNS", "load_factory"]

_FRAME = struct.Struct("=II")        # a block's row count and text length (see sitl.truth_writer)
_F64 = np.dtype(np.float64)

#: the first columns of ``truth.csv`` (then ``mode``, other controller fields, and the rest)
TRUTH_COLUMNS = ("t_s", "north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps", "qw", "qx", "qy", "qz",
                 "p_radps", "q_radps", "r_radps", "airspeed_mps")


@dataclass(frozen=True)
class SitlConfig:
    """What the command line tells the hosted controller (the loop itself reads none of it).

    Attributes
    ----------
    vehicle : str
        Vehicle name or parameter-file path.
    home : (lat_deg, lon_deg, alt_m)
        Geodetic position of the local NED origin (altitude AMSL).
    sysid : int
        MAVLink system id.
    outs : tuple of (host, port)
        UDP destinations the telemetry is sent to (replies are answered).
    listens : tuple of (host, port)
        UDP addresses to bind and answer whoever talks to them.
    bind_address : str
        Local address of the sending sockets (loopback unless told otherwise).
    log_dir : Path or None
        Where logs go (None: no logs).
    stream_rates_hz : tuple of (message name, Hz)
        Overrides of the default telemetry rates.
    options : tuple of (key, value)
        Free-form controller options.
    """
    vehicle: str = "hybrid_quadrotor"
    home: tuple = DEFAULT_HOME
    sysid: int = 1
    outs: tuple = (("127.0.0.1", 14550), ("127.0.0.1", 14540))
    listens: tuple = ()
    bind_address: str = "127.0.0.1"
    log_dir: Path | None = None
    stream_rates_hz: tuple = ()
    options: tuple = ()

    def option(self, key: str, default=None):
        for k, v in self.options:
            if k == key:
                return v
        return default


_IDENTIFIERS = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")


def load_factory(spec: str):
    """Import ``"package.module:attribute"`` and return it if it is a controller factory.

    ``--controller`` names code the emulator will run, so what it accepts is narrowed before
    anything is called:

    * ``MODULE:ATTRIBUTE``, both dotted Python identifiers;
    * the module is imported (that runs its top-level code, as importing any plugin does: the
      module is code the user chose, on their ``sys.path``);
    * the attribute must be a **class with an ``update`` method** (a :class:`FlightController`
      class, e.g. ``autopilot.embedded:EmbeddedAutopilot``) or a **function marked**
      :func:`sitl.controller.controller_factory`; nothing else is called: ``os:system``,
      ``builtins:eval``, a module, an unmarked function, a class without ``update`` are refused;
    * nothing of the standard library or the builtins, whatever it defines
      (``collections:Counter`` has an ``update``).

    Not an allow-list of known controllers: the loop exists to host controllers written
    elsewhere, which only have to say what they are.  The object the factory returns is checked
    by :func:`check_controller`.

    Raises
    ------
    ImportError
        The module cannot be imported.
    ValueError
        Anything else, with the reason.
    """
    import importlib
    import inspect
    mod_name, sep, attr = str(spec).partition(":")
    if not sep or not mod_name or not attr:
        raise ValueError(f"controller must be given as module:attribute, got {spec!r}")
    if not _IDENTIFIERS.match(mod_name) or not _IDENTIFIERS.match(attr):
        raise ValueError(f"module and attribute must be dotted Python names, got {spec!r}")
    module = importlib.import_module(mod_name)
    try:
        obj = module
        for part in attr.split("."):
            obj = getattr(obj, part)
    except AttributeError:
        raise ValueError(f"{mod_name} has no attribute {attr!r}") from None
    home = str(getattr(obj, "__module__", "") or "").split(".")[0]
    if home == "builtins" or home in sys.stdlib_module_names:
        raise ValueError(f"{spec} is part of Python's standard library, not a controller factory")
    if inspect.isclass(obj):
        if not callable(getattr(obj, "update", None)):
            raise ValueError(f"{spec} is a class without an update(truth) method, not a flight controller")
        return obj
    if inspect.isfunction(obj) and getattr(obj, "__controller_factory__", False):
        return obj
    raise ValueError(f"{spec} is not a controller factory (a class with an update(truth) method, or a "
                     "function marked @sitl.controller.controller_factory)")


def check_controller(controller):
    """``controller`` if it can be hosted (``rate_hz`` a positive number, ``update`` callable); else ValueError."""
    rate = getattr(controller, "rate_hz", None)
    if not callable(getattr(controller, "update", None)):
        raise ValueError(f"the controller factory returned {type(controller).__name__}, which has no update method")
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"the controller's rate_hz must be a positive number, got {rate!r}")
    return controller


@dataclass
class LoopStats:
    """What a run did: sim and wall time, real-time factor and (when paced) timing quality."""
    sim_s: float = 0.0
    wall_s: float = 0.0
    ticks: int = 0
    physics_steps: int = 0
    speedup: float = 1.0
    real_time_factor: float = 0.0
    #: lateness of ticks behind their wall-clock deadline (paced runs only), ms
    lateness_p50_ms: float = float("nan")
    lateness_p99_ms: float = float("nan")
    lateness_max_ms: float = float("nan")
    #: wall time elapsed minus sim time / speedup at the end (paced runs only), ms: the median lateness of the
    #: ticks of the last second, i.e. the systematic offset, not one tick's scheduling jitter
    final_drift_ms: float = float("nan")
    slips: int = 0
    busy_fraction: float = float("nan")
    events: list = field(default_factory=list)
    crashed: bool = False
    stop_reason: str = ""

    def as_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        s = (f"{self.sim_s:.2f} s simulated in {self.wall_s:.2f} s wall "
             f"({self.real_time_factor:.1f}x real time, {self.ticks} ticks)")
        if self.speedup > 0 and self.ticks:
            s += (f"; tick lateness p50 {self.lateness_p50_ms:.3f} ms, p99 {self.lateness_p99_ms:.3f} ms, "
                  f"max {self.lateness_max_ms:.3f} ms; drift {self.final_drift_ms:.3f} ms; slips {self.slips}")
        return s


class TruthLog:
    """``truth.csv``: one row per tick (or per ``every`` ticks) of the true state, mode and inputs.

    The loop only collects each row's doubles; a writer process (:mod:`sitl.truth_writer`) formats
    them, in blocks of ``block_rows`` rows (or every ``flush_s`` of wall time, whichever comes first),
    on another core.  :meth:`close` sends the rest and waits for the file to be complete.

    The flight is never stopped by its log: a file that cannot be written (a full disk) or a writer
    that dies stops the log at the next block sent, or at :meth:`close`; ``error`` then says why and
    ``on_error(message)`` is called once (``"truth log stopped: No space left on device"``).  Only a
    path that cannot be opened raises, here.
    """

    def __init__(self, path, vehicle, extra_names=(), every: int = 1, block_rows: int = 256,
                 flush_s: float = 0.5, on_error=None):
        self.path = Path(path)
        self.on_error = on_error
        #: ``"<path>: <reason>"`` once the log has stopped on an error, else None
        self.error: str | None = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.every = max(1, int(every))
        nr, ns = vehicle.n_rotors, vehicle.n_servos
        extra = [n for n in extra_names if n != "mode"]
        self.extra_names = tuple(extra)
        rotor_names = [n[len("omega_"):-len("_radps")] for n in vehicle.state_names[13 + nr:13 + 2 * nr]]
        tail = (["battery_V", "battery_A", "battery_soc", "contacts", "crashed"]
                + [f"omega_{r}_radps" for r in rotor_names]
                + list(vehicle.state_names[13 + 2 * nr:13 + 2 * nr + ns]) + list(vehicle.input_names))
        self.columns = TRUTH_COLUMNS + ("mode",) + self.extra_names + tuple(tail)
        # a path that cannot be opened fails now, with its own error; the writer writes the header,
        # so a disk that is full (or fills) stops the log, not the start
        open(self.path, "w").close()
        self._layout(vehicle)
        # in a session of its own: a terminal's Ctrl-C (SIGINT to the whole process group) is for the
        # loop, which stops, sends the rest and closes the pipe; the writer then finishes the file
        self._proc = subprocess.Popen(
            [sys.executable, "-I", "-S", str(Path(__file__).with_name("truth_writer.py")), str(self.path),
             str(self._record_len), ",".join(map(str, self._head)), ",".join(map(str, self._tail)),
             ",".join(self.columns)],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        self._nums = array("d")
        self._texts: list[str] = []
        self._block_rows = max(1, int(block_rows))
        self._flush_s = float(flush_s)
        self._last_send = time.perf_counter()
        self._closed = False
        self._k = 0
        self.rows = 0

    @staticmethod
    def _numbers(truth, u):
        """The columns' values of a sample, in column order (without the string fields)."""
        return ([truth.t_s] + truth.position_ned_m.tolist() + truth.velocity_ned_mps.tolist()
                + truth.quaternion.tolist() + truth.rates_radps.tolist() + [truth.airspeed_mps]
                + [truth.battery_V, truth.battery_A, truth.battery_soc, truth.contacts, float(truth.crashed)]
                + truth.rotor_speeds_radps.tolist() + truth.servo_rad.tolist() + np.asarray(u, float).tolist())

    def _layout(self, vehicle):
        """Where each column is in a row's record ``[t, truth numbers..., crashed, u...]``.

        A sample's arrays are views of the one buffer of truth numbers the physics filled
        (:meth:`sitl.physics.vehicle.Vehicle.truth_from`), so the loop sends that buffer as it is and the
        writer picks the columns.  The positions are found by making a sample of the buffer
        ``0, 1, 2, ...``: whatever the vehicle's layout, each column then holds its own index.
        """
        u0 = np.zeros(vehicle.nu)
        self._nbuf = vehicle.truth(0.0, vehicle.resting_state(), u0).x.base.shape[0]
        probe = vehicle.truth_from(-1.0, np.arange(self._nbuf, dtype=float), False)
        n = 1 + self._nbuf
        # buffer number i sits at record index i + 1; the probe's inputs are numbered n, n + 1, ...
        cols = [int(v) + 1 for v in self._numbers(probe, np.arange(n, n + vehicle.nu))]
        cols[0] = 0                                              # the time (the probe's, -1)
        cols[len(TRUTH_COLUMNS) + 4] = n                         # the crash flag
        self._record_len = n + 1 + vehicle.nu
        self._head, self._tail = cols[:len(TRUTH_COLUMNS)], cols[len(TRUTH_COLUMNS):]
        if sorted(set(cols)) != sorted(cols):
            raise ValueError(f"{vehicle!r}: truth samples are not views of one buffer of distinct numbers")

    def write(self, truth, u, fields: dict | None):
        k = self._k
        self._k += 1
        if k % self.every or self.error is not None:
            return
        fields = fields or {}
        nums = self._nums
        buf = truth.x.base
        # (dtype identity: the native float64 dtype is a singleton; anything else takes the other path)
        if buf is not None and buf.dtype is _F64 and buf.ndim == 1 and buf.size == self._nbuf:
            nums.append(truth.t_s)
            nums.frombytes(buf.tobytes())
            nums.append(float(truth.crashed))
            nums.frombytes(np.asarray(u, dtype=np.float64).tobytes())
        else:                       # a sample made some other way: its values put where the writer looks
            rec = [0.0] * self._record_len
            for i, v in zip(self._head + self._tail, self._numbers(truth, u)):
                rec[i] = v
            nums.extend(rec)
        text = str(fields.get("mode", ""))
        for n in self.extra_names:
            text += "," + str(fields.get(n, ""))
        self._texts.append(text.replace("\0", " "))
        self.rows += 1
        if len(self._texts) >= self._block_rows:
            self._send()
        elif self._flush_s >= 0.0 and (self.rows & 15) == 0 and time.perf_counter() - self._last_send > self._flush_s:
            self._send()                 # paced runs: the file follows the flight within ~flush_s

    def _send(self):
        rows, self._texts = self._texts, []
        nums, self._nums = self._nums, array("d")
        self._last_send = time.perf_counter()
        if not rows or self.error is not None:
            return
        text = "\0".join(rows).encode("utf-8")
        try:
            self._proc.stdin.write(_FRAME.pack(len(rows), len(text)) + nums.tobytes() + text)
            # the whole frame now: a tail left in the pipe's buffer would hold the block back until the next
            self._proc.stdin.flush()
        except OSError as exc:           # the writer has gone (it could not write the file, or died)
            self._finish_writer(5.0, f"the writer stopped ({exc.strerror or exc})")

    def _finish_writer(self, timeout_s: float, lost: str):
        """Close the pipe, wait for the writer and report a failure (once); ``lost``: the reason when
        the writer gives none."""
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        try:
            code = self._proc.wait(timeout=timeout_s)
            err = self._proc.stderr.read().decode("utf-8", "replace").strip()
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
            err, code = f"the writer did not finish within {timeout_s:g} s", -1
        finally:
            self._proc.stderr.close()
        if code != 0 or lost:
            self._fail(err.splitlines()[-1] if err else lost or f"the writer exited with status {code}")

    def _fail(self, reason: str):
        if self.error is not None:
            return
        self.error = f"{self.path}: {reason}"
        self._nums, self._texts = array("d"), []
        if self.on_error is not None:
            self.on_error(f"truth log stopped: {reason}")

    def close(self):
        """Write the remaining rows and wait until ``truth.csv`` is complete (idempotent; a failure is
        reported as in :meth:`write`, never raised)."""
        if self._closed:
            return
        self._closed = True
        self._send()
        if self._proc.returncode is None:
            self._finish_writer(60.0, "")

    @property
    def closed(self) -> bool:
        return self._closed


class SimLoop:
    """Fixed-rate physics hosting a flight controller, with real-time, speed-up or free-running pacing.

    Parameters
    ----------
    vehicle : sitl.physics.vehicle.Vehicle
    controller : FlightController
        Anything with ``rate_hz`` and ``update(truth) -> ActuatorCommand``.
    physics_hz : float
        Physics rate; its period must be a whole number of microseconds.
    speedup : float
        1 = real time, k > 0 = k times real time, 0 = as fast as possible.
    participants : sequence
        Extra hosted objects (see the module notes for their optional methods).
    x0 : array_like, optional
        Initial state (default: resting on the ground at home).
    config : SitlConfig, optional
        Passed through to participants (``host.config``).
    truth_csv : path, optional
        Write the truth log there; ``truth_every`` ticks per row.
    max_lag_s : float
        Re-base the pacing origin when further than this behind.
    epoch_s : float, optional
        Unix time of sim time 0 (default: wall clock at start).
    clock : {"paced", "stepped"}
        ``"paced"`` (default): ``speedup`` says how fast; ``"stepped"``: sim time advances only
        when asked (:meth:`run_stepped`, :mod:`sitl.stepping`), the ticks of a step as fast as
        possible (``speedup`` is then 0).  Participants see it as ``host.stepped``.
    sensors : sitl.sensors.suite.SensorSuite or sitl.sensors.tick.TickSensors, optional
        Sensor models to sample once per tick (``--sensors modelled``): the controller's truth
        sample then carries their readings (``truth.sensors``, :mod:`sitl.sensors.tick`). A suite
        is wrapped in a :class:`~sitl.sensors.tick.TickSensors` at the loop's tick (its IMU should
        run at the tick rate: :meth:`TickSensors.for_vehicle` builds it so). None (default,
        ``--sensors ideal``): no sensor work at all, ``truth.sensors`` is None.
    physics_thread : bool or None
        Run the physics on a second core (:mod:`sitl.physics_thread`) while this thread does the
        tick's outputs; the flight is the same, bit for bit.  None (default): only as fast as
        possible (a paced loop has time to spare), without a truth log (whose writer process needs
        the second core) and where a core is free (:func:`sitl.physics_thread.available`).
    """

    def __init__(self, vehicle, controller, *, physics_hz: float = 1000.0, speedup: float = 1.0,
                 participants=(), x0=None, config: SitlConfig | None = None, truth_csv=None,
                 truth_every: int = 1, max_lag_s: float = 0.5, epoch_s: float | None = None,
                 physics_thread: bool | None = None, clock: str = "paced", sensors=None):
        self.vehicle = vehicle
        self.controller = controller
        self.config = config or SitlConfig()
        dt_us = 1e6 / float(physics_hz)
        if not (physics_hz > 0 and abs(dt_us - round(dt_us)) < 1e-9 and round(dt_us) >= 1):
            raise ValueError(f"physics rate {physics_hz} Hz has no whole-microsecond period")
        self.physics_hz = float(physics_hz)
        self.physics_dt_us = int(round(dt_us))
        self.dt_s = self.physics_dt_us / 1_000_000
        rate = float(getattr(controller, "rate_hz"))
        ratio = self.physics_hz / rate if rate > 0 else float("nan")
        if not (math.isfinite(ratio) and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
            raise ValueError(f"controller rate {rate} Hz must divide the physics rate {self.physics_hz} Hz")
        self.divider = int(round(ratio))
        self.tick_us = self.divider * self.physics_dt_us
        if not (math.isfinite(speedup) and speedup >= 0):
            raise ValueError(f"speedup must be >= 0 (0 = as fast as possible), got {speedup}")
        if clock not in ("paced", "stepped"):
            raise ValueError(f"clock must be 'paced' or 'stepped', got {clock!r}")
        #: sim time advances only when asked (run_stepped); the ticks of a step run as fast as possible
        self.stepped = clock == "stepped"
        self.speedup = 0.0 if self.stepped else float(speedup)
        if physics_thread is None:
            # auto: where the loop never waits for the clock and a core is free.  Not beside a truth
            # log: its writer process needs that core, and measured (bench.sitl) the two only took turns
            physics_thread = self.speedup == 0.0 and truth_csv is None and _physics_thread.available()
        elif physics_thread and not _physics_thread.JIT_ENABLED:
            raise ValueError("the physics thread needs compiled kernels (numba; SITL_NO_JIT is set or numba is "
                             "missing)")
        self._use_physics_thread = bool(physics_thread)
        if sensors is not None and not callable(getattr(sensors, "attach", None)):
            from sitl.sensors.tick import TickSensors
            sensors = TickSensors(sensors, self.tick_us / 1_000_000, vehicle.params.environment.gravity_mps2)
        #: the sensor models sampled every tick (None: ideal sensors, nothing done)
        self.sensors = sensors
        self._physics_thread = None
        self.max_lag_s = float(max_lag_s)
        self.x = np.array(vehicle.resting_state() if x0 is None else x0, dtype=float)
        self.u = np.zeros(vehicle.nu)
        self.t_us = 0
        self.ticks = 0
        self.crashed = False
        self.events: list[tuple[int, str]] = []
        self._epoch_s = epoch_s
        self._epoch_us = int(round(epoch_s * 1e6)) if epoch_s is not None else 0
        self._truth_csv = truth_csv
        self._truth_every = truth_every
        self.truth_log: TruthLog | None = None
        self._stop = False
        self.stop_reason = ""
        self._started = False
        self._finished = False
        self.last_truth = None
        self.last_command = None
        # the truth sample of the next tick, taken by the physics call, and the (x, u, crashed) it is of
        self._next_truth = None
        self._sampled = (None, None, False)
        parts = [controller] + [p for p in participants if p is not controller]
        self.participants = parts
        self._hooks = {name: [getattr(p, name) for p in parts if callable(getattr(p, name, None))]
                       for name in ("start", "service_io", "before_update", "after_update", "on_event", "stop")}
        self._log_fields = getattr(controller, "log_fields", None)
        self._io: dict[int, Any] = {}
        self._io_handles: list = []
        # crash detection is only needed when some gear/structure point can reach the ground
        self._reach_m = vehicle.params.ground.reach_m + 0.05
        self._late: list[float] = []
        #: ticks whose lateness is kept for the percentiles of :meth:`stats` (the first ones; the maximum counts
        #: every tick): 2 million, 5.5 h at 100 Hz, about 64 MB
        self.lateness_samples = 2_000_000
        self._late_max = 0.0
        self._slips = 0
        self._busy = 0.0
        self._busy_window = [0.0, 0.0]   # busy time and wall time of the current 1-s window
        self.load_permille = 0
        #: ticks by which the participants' periodic work is offset (see the module notes; a fleet sets it)
        self.stagger_ticks = 0
        self._wall0 = 0.0
        self._t0_us = 0
        self._wall_start = 0.0
        self._last_drift = float("nan")
        self._nonfinite_warned = False

    # ------------------------------------------------------------------ host API
    def request_stop(self, reason: str = "stop requested"):
        """Ask the loop to stop at the next tick (safe from signal handlers and other threads)."""
        if not self._stop:
            self.stop_reason = reason
        self._stop = True

    def reset_vehicle(self, x=None):
        """Put the vehicle back at rest on the ground at the origin (or into state ``x``), motors and
        servos commanded to zero, battery full, and clear the crash flag: what restarting a simulator
        does (a controller's reboot asks for it).  Call it from a hook or between ticks; the next tick
        samples the new state.  Recorded in ``events`` (participants are not told)."""
        self.x = np.array(self.vehicle.resting_state() if x is None else x, dtype=float)
        self.u = np.zeros(self.vehicle.nu)
        self.crashed = False
        self._next_truth = None
        self.events.append((self.t_us, "vehicle reset: at rest at the origin"))

    @property
    def physics_on_thread(self) -> bool:
        """Whether the physics runs on its own thread (:mod:`sitl.physics_thread`), as chosen at construction."""
        return self._use_physics_thread

    @property
    def t_s(self) -> float:
        return self.t_us / 1_000_000

    @property
    def epoch_us(self) -> int:
        """Unix time (us) of sim time 0 (fixed when the loop starts)."""
        return self._epoch_us

    def unix_time_us(self, t_us: int | None = None) -> int:
        """Unix time (us) corresponding to a sim time (the sim clock's own calendar)."""
        return self._epoch_us + int(self.t_us if t_us is None else t_us)

    # ------------------------------------------------------------------ lifecycle
    def start(self):
        """Start participants and open logs (done by :meth:`run` if not called)."""
        if self._started:
            return
        self._started = True
        faults = getattr(self.sensors, "faults", None)
        attach = getattr(self.controller, "attach_sensor_faults", None)
        if faults is not None and callable(attach):
            # the sensors' fault state handed to the controller: its SIM_* parameters write it
            attach(faults)
        if self._epoch_s is None:
            self._epoch_s = time.time()
        self._epoch_us = int(round(self._epoch_s * 1e6))
        if self._truth_csv is not None:
            names = tuple(self._log_fields().keys()) if callable(self._log_fields) else ()
            self.truth_log = TruthLog(self._truth_csv, self.vehicle, names, self._truth_every,
                                      on_error=self._truth_log_failed)
        try:
            for fn in self._hooks["start"]:
                fn(self)
        except BaseException:
            self.finish()
            raise
        for p in self.participants:
            handles = getattr(p, "io_handles", None)
            if callable(handles) and callable(getattr(p, "service_io", None)):
                for h in handles():
                    fd = h.fileno() if hasattr(h, "fileno") else int(h)
                    self._io[fd] = p.service_io
                    self._io_handles.append(fd)
        # load the compiled kernels now, not inside the first paced tick
        self.vehicle.truth(self.t_s, self.x, self.u, self.crashed)
        self.vehicle.advance_sampled(self.x, self.u, self.t_s, 1, self.dt_s, self.t_s + self.dt_s)
        if callable(getattr(self.sensors, "warm_up", None)):
            self.sensors.warm_up()
        if self._use_physics_thread:
            # one job now: the thread's kernel is compiled or loaded, and running, before the clock starts
            self._physics_thread = _physics_thread.PhysicsThread(self.vehicle, self.dt_s)
            self._physics_thread.submit(self.x, self.u, self.t_s, 1, self.t_s + self.dt_s)
            self._physics_thread.collect()
        self._wall0 = self._wall_start = time.perf_counter()
        self._t0_us = self.t_us

    def finish(self):
        """Stop participants and close logs (idempotent)."""
        if self._finished:
            return
        self._finished = True
        errors = []
        if self._physics_thread is not None:
            # a later run() (after a reset, say) steps inline: the same flight, bit for bit
            self._physics_thread.close()
            self._physics_thread = None
        for fn in self._hooks["stop"]:
            try:
                fn()
            except Exception as exc:  # keep closing the others
                errors.append(exc)
        if self.truth_log is not None:
            try:
                self.truth_log.close()
            except Exception as exc:
                errors.append(exc)
        if errors:
            raise errors[0]

    def event(self, text: str):
        """Record a simulation event and tell the participants."""
        self.events.append((self.t_us, text))
        for fn in self._hooks["on_event"]:
            fn(self.t_us, text)

    def _truth_log_failed(self, message: str):
        # the flight goes on without its truth log: one line now, and an event (participants relay it;
        # once they are stopped, at the end, it is only recorded)
        eprint(f"sitl: {message} ({self._truth_csv})")
        if self._finished:
            self.events.append((self.t_us, message))
        else:
            self.event(message)

    def log_errors(self) -> list:
        """The logs that stopped on an error, ``"<path>: <reason>"`` each: the truth log's and the
        participants' (their ``log_errors()``)."""
        out = [self.truth_log.error] if self.truth_log is not None and self.truth_log.error else []
        for p in self.participants:
            fn = getattr(p, "log_errors", None)
            if callable(fn):
                out += [str(e) for e in fn() or ()]
        return out

    # ------------------------------------------------------------------ one tick
    def step(self):
        """One tick: inputs, controller update, outputs, ``divider`` physics steps (no pacing)."""
        t0 = time.perf_counter()
        t_us = self.t_us
        t = t_us / 1_000_000
        for fn in self._hooks["service_io"]:
            fn(t_us)
        truth = self._next_truth
        sx, su, sc = self._sampled
        if truth is None or sx is not self.x or su is not self.u or sc != self.crashed:   # changed from outside
            truth = self.vehicle.truth(t, self.x, self.u, self.crashed)
            if self.sensors is not None and self.ticks:
                self.sensors.discontinuity()
        if self.sensors is not None:
            truth = self.sensors.attach(truth)
        for fn in self._hooks["before_update"]:
            fn(t_us, truth)
        cmd = self.controller.update(truth)
        u = np.asarray(cmd.as_input(), dtype=float)
        if u.shape != (self.vehicle.nu,):
            raise ValueError(f"controller returned {u.shape} inputs, the vehicle has {self.vehicle.nu} "
                             f"{self.vehicle.input_names}")
        # the sum of the floats is the cheapest finiteness screen of a small vector (should a sum of
        # huge values overflow, the exact test decides)
        if not math.isfinite(sum(u.tolist())) and not np.isfinite(u).all():
            u = np.where(np.isfinite(u), u, 0.0)
            if not self._nonfinite_warned:
                self._nonfinite_warned = True
                self.event("controller returned non-finite commands: replaced by 0")
        self.last_truth, self.last_command = truth, cmd
        t_next_us = t_us + self.tick_us
        # the physics, and the truth numbers of its end state for the next tick, in one compiled call
        pt = self._physics_thread
        if pt is not None:            # on its own core, while this thread does the tick's outputs
            pt.submit(self.x, u, t, self.divider, t_next_us / 1_000_000)
            try:
                self._after_update(t_us, truth, cmd, u)
            finally:
                x, numbers = pt.collect()
        else:
            self._after_update(t_us, truth, cmd, u)
            x, numbers = self.vehicle.advance_sampled(self.x, u, t, self.divider, self.dt_s,
                                                      t_next_us / 1_000_000)
        self.u = u
        self.x = x
        self.t_us = t_next_us
        self.ticks += 1
        xl = x.tolist()
        if not math.isfinite(sum(xl)) and not np.isfinite(x).all():
            self.event("physics diverged (non-finite state): stopping")
            self.request_stop("physics diverged")
        elif not self.crashed and xl[2] > -self._reach_m:
            ev = self.vehicle.ground_event_from(numbers)
            if ev:
                self.crashed = True
                self.event(ev)
        self._next_truth = self.vehicle.truth_from(t_next_us / 1_000_000, numbers, self.crashed)
        self._sampled = (x, u, self.crashed)
        self._busy += time.perf_counter() - t0

    def _after_update(self, t_us, truth, cmd, u):
        """A tick's outputs: the participants' ``after_update`` (telemetry) and the truth-log row."""
        for fn in self._hooks["after_update"]:
            fn(t_us, truth, cmd)
        if self.truth_log is not None:
            self.truth_log.write(truth, u, self._log_fields() if callable(self._log_fields) else None)

    # ------------------------------------------------------------------ pacing
    @property
    def due_s(self) -> float:
        """When tick ``t_us`` is due: a ``time.perf_counter()`` instant (paced runs; ``-inf`` at speed-up 0)."""
        if self.speedup <= 0.0:
            return -math.inf
        return self._wall0 + (self.t_us - self._t0_us) / (1e6 * self.speedup)

    def set_clock(self, wall0: float):
        """Pace from ``wall0`` (a ``time.perf_counter()`` instant): tick ``t_us`` is now due at ``wall0``
        and the next ones after it; wall time and load count from there.  For a host that starts
        several loops and runs them in phase (:mod:`sitl.fleet`); call it after :meth:`start`."""
        self._wall0 = self._wall_start = float(wall0)
        self._t0_us = self.t_us
        self._busy_window = [self._busy, 0.0]

    def io_fds(self) -> list:
        """The participants' input handles (file descriptors) the loop watches while it waits."""
        return list(self._io_handles)

    def serve_io(self, fd) -> bool:
        """Serve the participant behind handle ``fd`` (readable while the loop waits), as the wait
        does; False when its input budget for this tick is used (do not watch it until the tick)."""
        fn = self._io.get(fd)
        if fn is None:
            return True
        t0 = time.perf_counter()
        try:
            return fn(self.t_us) is not False
        finally:
            self._busy += time.perf_counter() - t0

    def record_lateness(self, now: float | None = None):
        """Count how late tick ``t_us`` starts behind :attr:`due_s` (the wait for it has ended at
        ``now``, default the clock now), and re-base the pacing after a lag over ``max_lag_s``."""
        if self.speedup <= 0.0 or self._stop:
            return
        late = (time.perf_counter() if now is None else now) - self.due_s
        self._last_drift = late
        if len(self._late) < self.lateness_samples:
            self._late.append(late)
        if late > self._late_max:
            self._late_max = late
        if late > self.max_lag_s:
            self._wall0 += late
            self._slips += 1

    def lateness_s(self) -> np.ndarray:
        """The lateness of every tick counted so far (s; the figures of :meth:`stats`)."""
        return np.asarray(self._late, dtype=float)

    def _wait_until_due(self):
        """Wait for the wall-clock deadline of tick ``t_us`` (serving inputs meanwhile)."""
        if self.speedup <= 0.0:
            return
        deadline = self.due_s
        fds = self._io_handles
        while not self._stop:
            rem = deadline - time.perf_counter()
            if rem <= 0.0:
                break
            if fds:
                try:
                    ready, _, _ = select.select(fds, [], [], rem)
                except (ValueError, OSError):        # a participant closed its socket: just sleep
                    time.sleep(rem)
                    ready = []
                if ready:
                    t0 = time.perf_counter()
                    served = set()
                    for fd in ready:
                        fn = self._io.get(fd)
                        if fn is not None and fn not in served:
                            served.add(fn)
                            if fn(self.t_us) is False:       # its budget is used: not watched until the deadline
                                fds = [h for h in fds if self._io.get(h) is not fn]
                    self._busy += time.perf_counter() - t0
            else:
                time.sleep(rem)
        # (stopping: this deadline will not be kept, it is not counted)
        self.record_lateness()

    def _update_load(self):
        now = time.perf_counter()
        w = self._busy_window
        if now - w[1] >= 1.0:
            span = now - w[1] if w[1] else now - self._wall_start
            self.load_permille = int(min(1000, max(0, 1000.0 * (self._busy - w[0]) / max(span, 1e-9))))
            w[0], w[1] = self._busy, now

    # ------------------------------------------------------------------ run
    def run(self, duration_s: float | None = None) -> LoopStats:
        """Run until ``duration_s`` of sim time has passed (None: until :meth:`request_stop`)."""
        self.start()
        end_us = None if duration_s is None else self.t_us + int(round(float(duration_s) * 1e6))
        try:
            while not self._stop:
                if end_us is not None and self.t_us >= end_us:
                    self.stop_reason = self.stop_reason or "duration reached"
                    break
                self.step()
                self._update_load()
                self._wait_until_due()
        finally:
            self.finish()
        return self.stats()

    def run_stepped(self, control, duration_s: float | None = None) -> LoopStats:
        """Run on the stepped clock (``clock="stepped"``): ticks only when the ``control`` socket (a
        listening or a connected stream socket) asks, input served between them; see
        :mod:`sitl.stepping`.  Returns when stopped (``stop``, the connection closed,
        :meth:`request_stop`, or ``duration_s`` of sim time)."""
        if not self.stepped:
            raise ValueError("run_stepped needs a loop built with clock='stepped'")
        from sitl.stepping import SteppedClock
        return SteppedClock(self, control).run(duration_s)

    def stats(self) -> LoopStats:
        wall = time.perf_counter() - self._wall_start if self._started else 0.0
        sim = (self.t_us - self._t0_us) * 1e-6
        st = LoopStats(sim_s=sim, wall_s=wall, ticks=self.ticks, physics_steps=self.ticks * self.divider,
                       speedup=self.speedup, real_time_factor=sim / wall if wall > 0 else float("inf"),
                       slips=self._slips, busy_fraction=self._busy / wall if wall > 0 else float("nan"),
                       events=[(t * 1e-6, e) for t, e in self.events], crashed=self.crashed,
                       stop_reason=self.stop_reason)
        if self._late:
            a = np.asarray(self._late) * 1e3
            st.lateness_p50_ms = float(np.percentile(a, 50))
            st.lateness_p99_ms = float(np.percentile(a, 99))
            st.lateness_max_ms = float(self._late_max * 1e3)
            per_s = max(1, int(round(1e6 * self.speedup / self.tick_us)))
            st.final_drift_ms = float(np.median(a[-per_s:]))
        return st


def _strict_json(o):
    """``o`` with what strict JSON cannot hold replaced: NaN and infinities by None (null), paths
    by strings, arrays and tuples by lists, other objects by their repr."""
    if isinstance(o, bool) or o is None or isinstance(o, (str, int)):
        return o
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, np.generic):
        return _strict_json(o.item())
    if isinstance(o, dict):
        return {str(k): _strict_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple, np.ndarray)):
        return [_strict_json(v) for v in (o.tolist() if isinstance(o, np.ndarray) else o)]
    if isinstance(o, Path):
        return str(o)
    return repr(o)


def write_run_info(path, info: dict):
    """Write a JSON summary (command line, vehicle, stats) next to the logs: strict JSON (a value
    that is not a number, e.g. the lateness of an unpaced run, is null; JSON has no NaN)."""
    Path(path).write_text(json.dumps(_strict_json(info), indent=2, allow_nan=False) + "\n")


def eprint(*args):
    print(*args, file=sys.stderr, flush=True)
