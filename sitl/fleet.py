"""Fleets: many vehicles in one emulator process (``python -m sitl --count N`` or ``--fleet FILE``).

Each vehicle is a :class:`~sitl.loop.SimLoop` of its own (its physics, controller, MAVLink
sockets, logs and system id); :class:`Fleet` runs them all on **one thread**, stepping whichever
loop's next tick is due first (earliest deadline first).  A hovering vehicle with its telemetry
and tlog costs about 0.2 ms of CPU per 10 ms tick (``bench.fleet``), so a few dozen fit on one
core at real time; a thread per vehicle would only add the GIL's hand-overs.  The loops are paced from one origin, each one
``i / N`` of a tick later than the first (their ticks interleave instead of all falling due at
once, which would make the last of N late by N - 1 ticks' work).  The phase is pacing only: each
vehicle's flight depends on its own commands and sim times, as in a run of its own.

The vehicles' periodic work is staggered too: vehicle ``i``'s loop has ``stagger_ticks = i``, so
its telemetry streams run ``i`` ticks after vehicle 0's (a stream of period ``P`` ticks at the ticks
``k`` with ``k % P == i % P``) and its tlog flushes ``i`` ticks later.  A vehicle's heavy tick, the
one where all its 1 Hz messages fall due with its faster streams (0.8 ms of telemetry against
0.02 ms at most ticks), then comes at a tick of its own instead of at the same tick as every other vehicle's:
with the streams in step, 30 vehicles' heavy ticks asked for about 30 ms of work in one 10 ms
period, and the vehicles paced behind them started up to tens of ms late.  Vehicle 0 keeps the
streams of a run of its own.

Who is who
----------
Vehicle ``i`` (0-based) of ``--count N`` has system id ``--sysid + i``, home ``--home`` moved
``i * --fleet-spacing`` metres east (default 10 m), and the ports of a single run (``--out``,
``--listen``, default 14550 and 14540) plus ``--port-stride * i`` (default 20; see
:func:`member_ports`): vehicle 0 is exactly the vehicle a run without ``--count`` gives.  A fleet
file (:func:`load_fleet_file`) says the same per vehicle, each key optional.

Standard library and :mod:`sitl.geodesy` only at import; :class:`Fleet` needs nothing of the
loop but its methods.
"""
from __future__ import annotations

import gc
import heapq
import json
import math
import selectors
import time
from dataclasses import dataclass
from pathlib import Path

from sitl.geodesy import FlatEarth
from sitl.physics.files import InputError

__all__ = ["PORT_STRIDE", "FLEET_SPACING_M", "MAX_VEHICLES", "FleetMember", "member_ports", "count_members",
           "load_fleet_file", "check_members", "Fleet", "FleetTrace",
           "FleetError"]

#: default port stride: vehicle i's ports are vehicle 0's plus ``PORT_STRIDE * i``.  20, not
#: ArduPilot's 10: the two default ports (14550, 14540) are 10 apart, so with 10 vehicle 1's 14550
#: would be vehicle 0's second port
PORT_STRIDE = 20
#: default distance between the homes of ``--count`` vehicles, m (east)
FLEET_SPACING_M = 10.0
#: at most this many vehicles in one fleet (system ids 1..255)
MAX_VEHICLES = 255
#: the keys of one ``[[vehicle]]`` table of a fleet file
VEHICLE_KEYS = ("vehicle", "sysid", "home", "offset_m", "out", "listen", "persona", "params", "param")
PERSONAS = ("ardupilot", "px4")


class FleetError(InputError):
    """A fleet that cannot be made (two vehicles on one port or system id ...): one line, exit 2."""


@dataclass(frozen=True)
class FleetMember:
    """One vehicle of a fleet, as planned (nothing built yet).

    ``params`` is an autopilot parameter file (``--params``) or None; ``param`` the vehicle-file
    overrides (``--param`` pairs, KEY and TOML value text) on top of the command line's.
    """
    index: int
    sysid: int
    vehicle: str
    home: tuple
    outs: tuple
    listens: tuple
    persona: str
    params: Path | None = None
    param: tuple = ()
    offset_m: tuple = (0.0, 0.0)

    def ports(self) -> list[int]:
        return [p for _, p in self.outs] + [p for _, p in self.listens]

    def describe(self) -> str:
        eps = [f"out udp:{h}:{p}" for h, p in self.outs] + [f"listen udp:{h}:{p}" for h, p in self.listens]
        return ", ".join(eps) or "no MAVLink"


# ---------------------------------------------------------------------- the rules
def member_ports(endpoints, index: int, stride: int = PORT_STRIDE, option: str = "--out") -> tuple:
    """Vehicle ``index``'s endpoints: each ``(host, port)`` of vehicle 0 with ``port + stride * index``.

    Raises
    ------
    FleetError
        A port beyond 65535.
    """
    out = []
    for host, port in endpoints:
        p = int(port) + int(stride) * int(index)
        if not 0 < p < 65536:
            raise FleetError(f"{option} udp:{host}:{port}: vehicle {index} would use port {p} "
                             f"(port + {stride} * {index}), beyond 65535: fewer vehicles or a lower --port-stride")
        out.append((host, p))
    return tuple(out)


def offset_home(home, north_m: float, east_m: float) -> tuple:
    """``home`` (lat, lon, alt) moved ``north_m``, ``east_m`` metres (flat earth about home, as the
    vehicles' own geodesy)."""
    lat, lon, alt = FlatEarth(*home).to_geodetic(float(north_m), float(east_m), 0.0)
    return (lat, lon, float(home[2]))


def count_members(n: int, *, sysid: int, vehicle: str, home, outs, listens, persona: str,
                  params=None, spacing_m: float = FLEET_SPACING_M, stride: int = PORT_STRIDE) -> list[FleetMember]:
    """The vehicles of ``--count n``: system ids ``sysid + i``, homes ``i * spacing_m`` east of
    ``home``, ports by :func:`member_ports`."""
    n = int(n)
    if not 1 <= n <= MAX_VEHICLES:
        raise FleetError(f"--count: expected 1..{MAX_VEHICLES} vehicles, got {n}")
    if sysid + n - 1 > 255:
        raise FleetError(f"--count {n} with --sysid {sysid}: system ids {sysid}..{sysid + n - 1} go beyond 255 "
                         f"(at most {256 - sysid} vehicles from --sysid {sysid})")
    members = [FleetMember(index=i, sysid=sysid + i, vehicle=vehicle,
                           home=tuple(home) if i == 0 else offset_home(home, 0.0, i * spacing_m),
                           outs=member_ports(outs, i, stride, "--out"),
                           listens=member_ports(listens, i, stride, "--listen"),
                           persona=persona, params=params, offset_m=(0.0, i * spacing_m)) for i in range(n)]
    check_members(members, "--count")
    return members


def check_members(members, source: str):
    """Refuse a fleet with two vehicles on one system id or one port (``source`` names the option
    or file in the message)."""
    by_sysid, by_port = {}, {}
    for m in members:
        if m.sysid in by_sysid:
            raise FleetError(f"{source}: vehicles {by_sysid[m.sysid]} and {m.index} both have system id {m.sysid} "
                             "(each vehicle needs its own)")
        by_sysid[m.sysid] = m.index
        for p in m.ports():
            other = by_port.get(p)
            if other is not None:
                who = f"vehicle {m.index} uses port {p} twice" if other == m.index else \
                    f"vehicles {other} and {m.index} both use port {p}"
                raise FleetError(f"{source}: {who} (each vehicle needs ports of its own: see the port rule, "
                                 "--port-stride)")
            by_port[p] = m.index


# ---------------------------------------------------------------------- fleet files
def _toml_text(v, where: str, source: str) -> str:
    """A parsed TOML value back as TOML value text (for ``--param``-style overrides)."""
    from sitl.physics.params import ParamError
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_text(x, where, source) for x in v) + "]"
    raise ParamError(source, where, "a number, string, boolean or array (vehicle-file value)", v)


def load_fleet_file(path, *, defaults: FleetMember, spacing_m: float = FLEET_SPACING_M,
                    stride: int = PORT_STRIDE, parse_endpoint=None, base_sysid: int = 1) -> list[FleetMember]:
    """The vehicles of a fleet file: ``[[vehicle]]`` tables, one per vehicle, each key optional::

        [[vehicle]]
        vehicle = "hybrid_plane"          # name or vehicle .toml (default --vehicle)
        sysid = 7                         # default --sysid + index
        home = [-35.36, 149.16, 584]      # or offset_m = [north, east] from --home
        out = ["udp:127.0.0.1:14600"]     # default: the port rule (--out + stride * index)
        listen = []                       # default: the port rule on --listen
        persona = "px4"                   # default --persona
        params = "plane.parm"             # autopilot parameters (default --params); relative to the file
        param = { "body.mass_kg" = 2.8 }  # vehicle-file overrides, on top of --param

    ``defaults`` holds what the command line says (vehicle, home, outs, listens, persona, params);
    ``parse_endpoint(text, option)`` turns ``"udp:HOST:PORT"`` into ``(host, port)`` (raising
    ValueError with the reason).

    Raises
    ------
    sitl.physics.params.ParamError
        ``FILE: vehicle[i].KEY: expected ..., got ...`` (exit status 2 in ``python -m sitl``).
    """
    from sitl.physics.params import ParamError, load_toml, resolve_vehicle
    from sitl.geodesy import parse_home
    p = Path(path)
    src = str(p)
    data = load_toml(p)
    extra = sorted(set(data) - {"vehicle"})
    if extra:
        raise ParamError(src, extra[0], "only [[vehicle]] tables (one per vehicle) at the top level")
    tables = data.get("vehicle")
    if not isinstance(tables, list) or not tables or not all(isinstance(t, dict) for t in tables):
        raise ParamError(src, "vehicle", "one or more [[vehicle]] tables", tables)
    if len(tables) > MAX_VEHICLES:
        raise ParamError(src, "vehicle", f"at most {MAX_VEHICLES} vehicles", len(tables))
    members = []
    for i, t in enumerate(tables):
        k = f"vehicle[{i}]"
        unknown = sorted(set(t) - set(VEHICLE_KEYS))
        if unknown:
            raise ParamError(src, f"{k}.{unknown[0]}", "one of the keys " + ", ".join(VEHICLE_KEYS))
        name = t.get("vehicle", defaults.vehicle)
        if not isinstance(name, str) or not name.strip():
            raise ParamError(src, f"{k}.vehicle", "a vehicle name or .toml path", name)
        if "vehicle" in t:
            cand = Path(name)
            if not cand.is_absolute() and (p.parent / cand).suffix == ".toml" and (p.parent / cand).is_file():
                name = str(p.parent / cand)
            try:
                resolve_vehicle(name, source="")
            except ParamError as exc:
                raise ParamError(src, f"{k}.vehicle", exc.expected, t["vehicle"]) from None
        sysid = t.get("sysid", base_sysid + i)
        if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
            raise ParamError(src, f"{k}.sysid", "an integer system id 1..255", sysid)
        if "home" in t and "offset_m" in t:
            raise ParamError(src, f"{k}.home", "home or offset_m, not both")
        offset = (0.0, i * spacing_m)
        if "home" in t:
            h = t["home"]
            if not (isinstance(h, list) and len(h) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                                 for v in h)):
                raise ParamError(src, f"{k}.home", "[lat_deg, lon_deg, alt_m] (three numbers)", h)
            try:
                home = parse_home(",".join(repr(float(v)) for v in h))
            except ValueError as exc:
                raise ParamError(src, f"{k}.home", str(exc).replace("home ", "a home ", 1), h) from None
            offset = None
        else:
            if "offset_m" in t:
                o = t["offset_m"]
                if not (isinstance(o, list) and len(o) == 2 and all(
                        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                        and abs(v) <= 100_000.0 for v in o)):
                    raise ParamError(src, f"{k}.offset_m", "[north_m, east_m] (two numbers within +-100 km)", o)
                offset = (float(o[0]), float(o[1]))
            home = tuple(defaults.home) if offset == (0.0, 0.0) else offset_home(defaults.home, *offset)
        eps = {}
        for key, option, base in (("out", "--out", defaults.outs), ("listen", "--listen", defaults.listens)):
            if key not in t:
                try:
                    eps[key] = member_ports(base, i, stride, option)
                except FleetError as exc:
                    raise ParamError(src, f"{k}.{key}", f"explicit endpoints ({exc})") from None
                continue
            v = t[key]
            if not isinstance(v, list) or not all(isinstance(e, str) for e in v):
                raise ParamError(src, f"{k}.{key}", 'a list of "udp:HOST:PORT" strings ([] for none)', v)
            got = []
            for j, e in enumerate(v):
                try:
                    got.append(parse_endpoint(e, option) if parse_endpoint is not None else _endpoint(e))
                except ValueError as exc:
                    raise ParamError(src, f"{k}.{key}[{j}]", f"udp:HOST:PORT ({exc})", e) from None
            eps[key] = tuple(got)
        persona = t.get("persona", defaults.persona)
        if persona not in PERSONAS:
            raise ParamError(src, f"{k}.persona", " or ".join(PERSONAS), persona)
        params = defaults.params
        if "params" in t:
            pv = t["params"]
            if not isinstance(pv, str) or not pv.strip() or "\x00" in pv:
                raise ParamError(src, f"{k}.params", "an autopilot parameter file (NAME VALUE lines)", pv)
            pp = Path(pv)
            params = pp if pp.is_absolute() else p.parent / pp
            from sitl.physics.files import file_problem
            why = file_problem(params)
            if why:
                raise ParamError(src, f"{k}.params", f"a readable parameter file ({params}: {why})", pv)
        overrides = tuple(defaults.param)
        if "param" in t:
            pt = t["param"]
            if not isinstance(pt, dict):
                raise ParamError(src, f"{k}.param", 'a table of vehicle-file overrides, e.g. { "body.mass_kg" = 2.8 }',
                                 pt)
            overrides += tuple((str(key), _toml_text(val, f"{k}.param.{key}", src)) for key, val in pt.items())
        members.append(FleetMember(index=i, sysid=sysid, vehicle=name, home=home, outs=eps["out"],
                                   listens=eps["listen"], persona=persona, params=params, param=overrides,
                                   offset_m=offset if offset is not None else (float("nan"), float("nan"))))
    check_members(members, src)
    return members


def _endpoint(text: str) -> tuple:
    host, sep, port = str(text).removeprefix("udp:").rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"expected udp:HOST:PORT, got {text!r}")
    return (host or "127.0.0.1", int(port))


# ---------------------------------------------------------------------- the scheduler
class Fleet:
    """Runs several :class:`~sitl.loop.SimLoop` on this thread, earliest deadline first.

    All loops must share the speed-up (paced: each tick waits for its wall-clock deadline, while
    every vehicle's sockets are served; at speed-up 0 the loop furthest behind in sim time goes
    next, so the vehicles stay within a tick of each other).  The loops' physics threads must be
    off.  A loop that stops (its duration, a diverged physics) leaves the fleet; the others go on.
    :meth:`request_stop` stops them all (signal handlers).

    Parameters
    ----------
    loops : sequence of SimLoop
    phase : bool
        Interleave the loops' ticks (loop ``i`` paced ``i / N`` of a tick after loop 0); default True.
    freeze_heap : bool
        Before the clock starts, move every object built so far out of the garbage collector's
        sight (:func:`gc.freeze`), so that its full collections do not stall the ticks; default True.
    stagger : bool
        Offset each vehicle's periodic work (telemetry streams, log flushes) by its index in ticks
        (``loop.stagger_ticks = i``, set here, before the loops start); default True.
    trace : bool
        Record every tick's and every served input's timing (:class:`FleetTrace`, in
        :attr:`trace`): which vehicle, which of its ticks, when it was due and started, its wall and
        CPU time (``time.thread_time``), and the garbage collections; default False (nothing
        recorded, nothing timed beyond what the loops time themselves).
    """

    #: waits longer than this go to epoll (which counts in whole milliseconds); shorter ones sleep
    FINE_S = 0.0015

    def __init__(self, loops, phase: bool = True, freeze_heap: bool = True, stagger: bool = True,
                 trace: bool = False):
        self.loops = list(loops)
        if not self.loops:
            raise ValueError("a fleet needs at least one vehicle")
        speedups = {lp.speedup for lp in self.loops}
        if len(speedups) != 1:
            raise ValueError(f"the vehicles of a fleet share one speed-up, got {sorted(speedups)}")
        if any(lp.physics_on_thread for lp in self.loops):
            raise ValueError("the vehicles of a fleet step their physics inline (physics_thread=False)")
        self.speedup = speedups.pop()
        for lp in self.loops:      # the lateness samples of all vehicles together as many as one loop keeps
            lp.lateness_samples = min(lp.lateness_samples, max(100_000, 2_000_000 // len(self.loops)))
        self.phase = bool(phase)
        self.freeze_heap = bool(freeze_heap)
        self.stagger = bool(stagger)
        for i, lp in enumerate(self.loops):     # read by the participants when the loops start
            lp.stagger_ticks = i if self.stagger else 0
        #: the timing record of :meth:`run` (``trace=True``), else None
        self.trace = FleetTrace() if trace else None
        self._stop = False
        self.stop_reason = ""
        self._started = False
        #: wall time and CPU time (this process, every thread) of :meth:`run`, s
        self.wall_s = 0.0
        self.cpu_s = 0.0

    def request_stop(self, reason: str = "stop requested"):
        """Stop every vehicle at its next tick (safe from signal handlers)."""
        if not self._stop:
            self.stop_reason = reason
        self._stop = True
        for lp in self.loops:
            lp.request_stop(reason)

    def start(self):
        """Start every loop (participants, sockets, logs); a failure finishes those started and raises."""
        if self._started:
            return
        self._started = True
        done = []
        try:
            for lp in self.loops:
                lp.start()
                done.append(lp)
        except BaseException:
            for lp in done:
                try:
                    lp.finish()
                except Exception:
                    pass
            raise

    def run(self, duration_s: float | None = None) -> list:
        """Run every vehicle until ``duration_s`` of sim time (None: until :meth:`request_stop`);
        the loops' :class:`~sitl.loop.LoopStats`, in order."""
        self.start()
        loops = self.loops
        n = len(loops)
        if self.freeze_heap:
            # what start-up built (N vehicles, autopilots, gain schedules: a few hundred thousand
            # objects) is never garbage: out of the collector's sight, a full collection no longer
            # walks it (tens of ms with 30 vehicles: a stall of every vehicle's ticks)
            gc.collect()
            gc.freeze()
        origin = time.perf_counter()
        cpu0 = time.process_time()
        for i, lp in enumerate(loops):
            shift = i * lp.tick_us / (n * 1e6 * self.speedup) if self.phase and self.speedup > 0 else 0.0
            lp.set_clock(origin + shift)
        ends = [None if duration_s is None else lp.t_us + int(round(float(duration_s) * 1e6)) for lp in loops]
        paced = self.speedup > 0
        heap = [((lp.due_s if paced else lp.t_us * 1e-6), i) for i, lp in enumerate(loops)]
        heapq.heapify(heap)
        sel = selectors.DefaultSelector()
        owner: dict[int, int] = {}                    # fd -> loop index
        fds_of = [lp.io_fds() for lp in loops]
        muted: set[int] = set()
        for i, fds in enumerate(fds_of):
            for fd in fds:
                if fd not in owner:
                    owner[fd] = i
                    sel.register(fd, selectors.EVENT_READ, i)
        tr = self.trace
        if tr is not None:
            tr.begin(origin)
        try:
            while heap and not self._stop:
                due, i = heap[0]
                lp = loops[i]
                if paced:
                    self._wait(due, sel, loops, fds_of, muted)
                    if self._stop:
                        break
                    lp.record_lateness()
                heapq.heappop(heap)
                if lp._stop or (ends[i] is not None and lp.t_us >= ends[i]):
                    if not lp._stop:
                        lp.stop_reason = lp.stop_reason or "duration reached"
                    self._drop(i, sel, fds_of, muted)
                    continue
                if tr is None:
                    lp.step()
                    lp._update_load()
                else:
                    r0 = tr.switches()
                    w0, c0 = time.perf_counter(), time.thread_time()
                    lp.step()
                    lp._update_load()
                    w1, c1 = time.perf_counter(), time.thread_time()
                    tr.tick(i, lp.ticks - 1, due, w0, w1 - w0, c1 - c0, tr.switches() - r0)
                if i in muted:                         # its budget is renewed at its tick
                    muted.discard(i)
                    for fd in fds_of[i]:
                        self._register(sel, fd, i)
                heapq.heappush(heap, ((lp.due_s if paced else lp.t_us * 1e-6), i))
        finally:
            if tr is not None:
                tr.end()
            self.wall_s = time.perf_counter() - origin
            self.cpu_s = time.process_time() - cpu0
            sel.close()
            if self.freeze_heap:
                gc.unfreeze()              # a host that goes on (tests, a library) collects them again
            errors = []
            for lp in loops:
                try:
                    lp.finish()
                except Exception as exc:           # keep closing the others
                    errors.append(exc)
            if errors:
                raise errors[0]
        if not self.stop_reason:
            self.stop_reason = "duration reached" if duration_s is not None else "every vehicle stopped"
        return [lp.stats() for lp in loops]

    @staticmethod
    def _register(sel, fd, i):
        try:
            sel.register(fd, selectors.EVENT_READ, i)
        except (KeyError, ValueError, OSError):      # already there, or closed meanwhile
            pass

    @staticmethod
    def _unregister(sel, fds):
        for fd in fds:
            try:
                sel.unregister(fd)
            except (KeyError, ValueError, OSError):      # not there, or closed meanwhile
                pass

    @staticmethod
    def _drop(i, sel, fds_of, muted):
        muted.discard(i)
        Fleet._unregister(sel, fds_of[i])
        fds_of[i] = []

    def _wait(self, due: float, sel, loops, fds_of, muted):
        """Until ``due``: epoll on every vehicle's sockets (serving what arrives) while more than
        :attr:`FINE_S` remains, then a sleep (epoll's timeout counts whole milliseconds)."""
        have_fds = bool(sel.get_map())
        while not self._stop:
            rem = due - time.perf_counter()
            if rem <= 0.0:
                return
            if rem <= self.FINE_S or not have_fds:
                time.sleep(rem)
                continue
            try:
                events = sel.select(rem - 0.001)
            except (OSError, ValueError):
                time.sleep(rem)
                continue
            tr = self.trace
            for key, _ in events:
                j = key.data
                if j in muted:
                    continue
                if tr is not None:
                    w0, c0 = time.perf_counter(), time.thread_time()
                    served = loops[j].serve_io(key.fd)
                    tr.io(j, w0, time.perf_counter() - w0, time.thread_time() - c0)
                else:
                    served = loops[j].serve_io(key.fd)
                if served is False:      # its budget for the tick is used
                    muted.add(j)
                    self._unregister(sel, fds_of[j])
            have_fds = bool(sel.get_map())


class FleetTrace:
    """The timing record of a traced :meth:`Fleet.run` (``Fleet(trace=True)``), for finding the
    ticks that make the lateness tail and what runs in them.

    Times are ``time.perf_counter()`` seconds from the fleet's clock origin; CPU times are this
    thread's (``time.thread_time()``: unlike wall time, not stretched by other jobs on the machine).
    :meth:`arrays` gives them as numpy arrays:

    ``tick_vehicle, tick_index, tick_due_s, tick_start_s, tick_wall_s, tick_cpu_s, tick_preempted``
        one entry per tick stepped (``tick_index``: the vehicle's own tick count, from 0; start
        minus due is the tick's lateness; ``tick_preempted``: the times this thread was switched
        out involuntarily during the tick, another task taking its core);
    ``io_vehicle, io_start_s, io_wall_s, io_cpu_s``
        one per input served while waiting (a vehicle's readable socket);
    ``gc_generation, gc_start_s, gc_wall_s``
        one per garbage collection during the run.

    A tick's record costs about 60 bytes and a few microseconds (two clock reads and a
    ``getrusage`` call): for finding where the late ticks come from, not for long runs.
    """

    _TICK = ("tick_vehicle", "tick_index", "tick_due_s", "tick_start_s", "tick_wall_s", "tick_cpu_s",
             "tick_preempted")
    _IO = ("io_vehicle", "io_start_s", "io_wall_s", "io_cpu_s")
    _GC = ("gc_generation", "gc_start_s", "gc_wall_s")

    def __init__(self):
        from array import array
        self._cols = {k: array("d") for k in self._TICK + self._IO + self._GC}
        self.origin = 0.0
        self._gc_t0 = None
        try:
            import resource
            who = resource.RUSAGE_THREAD
            self._rusage = lambda: resource.getrusage(who)
        except (ImportError, AttributeError):
            self._rusage = None

    def begin(self, origin: float):
        self.origin = float(origin)
        gc.callbacks.append(self._on_gc)

    def end(self):
        try:
            gc.callbacks.remove(self._on_gc)
        except ValueError:
            pass

    def _on_gc(self, phase, info):
        if phase == "start":
            self._gc_t0 = time.perf_counter()
        elif self._gc_t0 is not None:
            c = self._cols
            c["gc_generation"].append(info.get("generation", -1))
            c["gc_start_s"].append(self._gc_t0 - self.origin)
            c["gc_wall_s"].append(time.perf_counter() - self._gc_t0)
            self._gc_t0 = None

    def switches(self) -> int:
        """This thread's involuntary context switches so far (0 where the platform does not count them)."""
        return self._rusage().ru_nivcsw if self._rusage is not None else 0

    def tick(self, i, index, due, start, wall, cpu, preempted=0):
        c, o = self._cols, self.origin
        c["tick_preempted"].append(preempted)
        c["tick_vehicle"].append(i)
        c["tick_index"].append(index)
        c["tick_due_s"].append(due - o)
        c["tick_start_s"].append(start - o)
        c["tick_wall_s"].append(wall)
        c["tick_cpu_s"].append(cpu)

    def io(self, i, start, wall, cpu):
        c = self._cols
        c["io_vehicle"].append(i)
        c["io_start_s"].append(start - self.origin)
        c["io_wall_s"].append(wall)
        c["io_cpu_s"].append(cpu)

    def arrays(self) -> dict:
        """Every column as a numpy array (``np.savez(path, **trace.arrays())`` keeps them)."""
        import numpy as np
        return {k: np.asarray(v, dtype=float) for k, v in self._cols.items()}


def lateness_figures(loops) -> dict:
    """p50/p99/max tick lateness (ms) over every tick of every loop, and the slips."""
    import numpy as np
    arrays = [lp.lateness_s() for lp in loops]
    a = np.concatenate(arrays) * 1e3 if arrays else np.zeros(0)
    if a.size == 0:
        return {"ticks": 0, "p50_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan"), "slips": 0}
    return {"ticks": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "slips": int(sum(lp.stats().slips for lp in loops))}
