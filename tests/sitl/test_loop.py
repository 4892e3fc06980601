"""The simulation loop: integer clock, dividers, pacing, determinism, crash detection, hosting."""
from __future__ import annotations

import json
import math
import os
import socket
import threading
import time

import numpy as np
import pytest

from sitl._jit import JIT_ENABLED
from sitl.controller import ActuatorCommand, controller_factory
from sitl.loop import TRUTH_COLUMNS, SimLoop, check_controller, load_factory, write_run_info

needs_jit = pytest.mark.skipif(not JIT_ENABLED, reason="the physics thread needs numba")


class Scripted:
    """Open-loop controller: hover voltages times a factor that scripted commands change at sim times."""

    def __init__(self, vehicle, u_hover, rate_hz=100.0):
        self.rate_hz = rate_hz
        self.u = np.asarray(u_hover, float)
        self.ns = vehicle.n_servos
        self.factor = 1.0
        self.diff = 0.0
        self.times = []
        self.states = []

    def update(self, truth):
        self.times.append(truth.t_s)
        self.states.append(truth.x.copy())
        u = self.u * self.factor
        u[0] += self.diff
        return ActuatorCommand(u, np.zeros(self.ns))


class Commands:
    """A participant applying ``(t_us, attr, value)`` commands to the controller at exact sim times."""

    def __init__(self, ctrl, script):
        self.ctrl = ctrl
        self.script = sorted(script)

    def before_update(self, t_us, truth):
        while self.script and self.script[0][0] <= t_us:
            _, attr, value = self.script.pop(0)
            setattr(self.ctrl, attr, value)


SCRIPT = [(200_000, "factor", 1.08), (500_000, "diff", 0.3), (900_000, "factor", 0.97), (1_300_000, "diff", -0.2)]


def _fly(quad, hover, speedup, duration_s):
    x0, u0 = hover
    c = Scripted(quad, u0)
    loop = SimLoop(quad, c, speedup=speedup, participants=[Commands(c, SCRIPT)], x0=x0)
    stats = loop.run(duration_s)
    return np.array(c.times), np.array(c.states), loop, stats


def test_integer_clock_and_divider(quad, hover):
    x0, u0 = hover
    c = Scripted(quad, u0, rate_hz=50.0)
    loop = SimLoop(quad, c, physics_hz=1000.0, speedup=0, x0=x0)
    assert loop.divider == 20 and loop.tick_us == 20_000 and loop.physics_dt_us == 1000
    loop.run(1.0)
    assert loop.t_us == 1_000_000 and isinstance(loop.t_us, int)
    assert loop.ticks == 50
    # truth times are exactly k * tick, derived from the integer clock
    assert c.times == [k * 20_000 / 1e6 for k in range(50)]


def test_advance_called_once_per_controller_period(quad, hover):
    x0, u0 = hover
    calls = []

    class Spy:
        def __init__(self, v):
            self.v = v

        def __getattr__(self, name):
            return getattr(self.v, name)

        def advance_sampled(self, x, u, t, n, dt, t_end):
            calls.append((t, n, dt))
            assert abs(t_end - (t + n * dt)) < 1e-12
            return self.v.advance_sampled(x, u, t, n, dt, t_end)

    # the inline call (free-running, the loop may hand the physics to its thread instead: see
    # tests/sitl/test_physics_thread.py)
    loop = SimLoop(Spy(quad), Scripted(quad, u0), speedup=0, x0=x0, physics_thread=False)
    loop.run(0.1)
    run_calls = calls[1:]          # the first is start()'s one-step warm-up, whose result is discarded
    assert [n for _, n, _ in run_calls] == [10] * 10
    assert [t for t, _, _ in run_calls] == [k * 10_000 / 1e6 for k in range(10)]
    assert all(dt == 1e-3 for _, _, dt in run_calls)


def test_sampled_advance_equals_advance_then_truth(quad, hover):
    """The loop's fused physics call gives the state and the truth sample of the separate calls, bit for bit."""
    x0, u0 = hover
    x, numbers = quad.advance_sampled(x0, u0, 0.25, 10, 1e-3, 0.26)
    np.testing.assert_array_equal(x, quad.advance(x0, u0, 0.25, 10, 1e-3))
    a, b = quad.truth_from(0.26, numbers, True), quad.truth(0.26, x, u0, True)
    for name in a._fields:
        va, vb = getattr(a, name), getattr(b, name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb)
        else:
            assert va == vb, name


def test_state_set_from_outside_is_sampled_afresh(quad, hover):
    """Replacing the loop's state between ticks (a test harness, a reset) is seen by the next truth sample."""
    x0, u0 = hover
    loop = SimLoop(quad, Scripted(quad, u0), speedup=0, x0=x0)
    loop.start()
    loop.step()
    moved = loop.x.copy()
    moved[2] -= 5.0
    loop.x = moved
    loop.step()
    assert loop.last_truth.position_ned_m[2] == moved[2]
    loop.finish()


def test_rates_must_divide(quad, hover):
    x0, u0 = hover
    with pytest.raises(ValueError, match="divide"):
        SimLoop(quad, Scripted(quad, u0, rate_hz=300.0))
    with pytest.raises(ValueError, match="microsecond"):
        SimLoop(quad, Scripted(quad, u0), physics_hz=3000.0)
    with pytest.raises(ValueError, match="speedup"):
        SimLoop(quad, Scripted(quad, u0), speedup=-1.0)
    loop = SimLoop(quad, Scripted(quad, u0, rate_hz=250.0), physics_hz=1000.0)
    assert loop.divider == 4


def test_physics_does_not_depend_on_pacing(quad, hover):
    """The same scripted commands at the same sim times give the same flight at speedup 1, 10 and AFAP."""
    t_rt, x_rt, _, st_rt = _fly(quad, hover, 1.0, 0.6)
    t_10, x_10, _, _ = _fly(quad, hover, 10.0, 1.6)
    t_ff, x_ff, _, _ = _fly(quad, hover, 0.0, 1.6)
    assert len(t_ff) == 160 and len(t_rt) == 60
    np.testing.assert_array_equal(t_10, t_ff)
    np.testing.assert_array_equal(x_10, x_ff)                 # bit for bit
    np.testing.assert_array_equal(x_rt, x_ff[:len(x_rt)])     # bit for bit
    # and the script did something: the vehicle climbed and rolled
    assert x_ff[-1][2] < x_ff[0][2] - 0.05
    assert np.max(np.abs(x_ff[:, 10:13])) > 1e-3
    assert st_rt.speedup == 1.0 and 0.55 < st_rt.wall_s < 0.75


def test_real_time_pacing_has_no_drift(quad, hover):
    t0 = time.perf_counter()
    _, _, loop, st = _fly(quad, hover, 1.0, 1.5)
    wall = time.perf_counter() - t0
    assert abs(st.sim_s - 1.5) < 1e-12
    assert 1.45 < wall < 1.7
    assert abs(st.final_drift_ms) < 5.0
    assert st.lateness_p50_ms < 2.0
    assert st.slips == 0


def test_speedup_factor(quad, hover):
    _, _, _, st = _fly(quad, hover, 5.0, 2.0)
    assert 0.38 < st.wall_s < 0.6
    assert 3.5 < st.real_time_factor < 5.2
    assert abs(st.final_drift_ms) < 5.0


def test_as_fast_as_possible_beats_real_time(quad, hover):
    _, _, _, st = _fly(quad, hover, 0.0, 2.0)
    assert st.real_time_factor > 3.0
    assert math.isnan(st.lateness_p99_ms)


def test_crash_detection(quad):
    """Dropped from 6 m with the motors off: one crash event, then truth.crashed stays set."""
    seen = []

    class Off:
        rate_hz = 100.0

        def update(self, truth):
            seen.append(truth.crashed)
            return ActuatorCommand(np.zeros(quad.n_rotors), np.zeros(quad.n_servos))

    class Listener:
        events = []

        def on_event(self, t_us, text):
            self.events.append((t_us, text))

    x0 = quad.resting_state()
    x0[2] -= 6.0
    lis = Listener()
    loop = SimLoop(quad, Off(), speedup=0, x0=x0, participants=[lis])
    st = loop.run(2.0)
    assert st.crashed and len(lis.events) == 1 and lis.events[0][1].startswith("crash:")
    t_crash = lis.events[0][0] * 1e-6
    assert 1.0 < t_crash < 1.3            # sqrt(2 * 6 / g) = 1.1 s
    assert seen[-1] is True and seen[0] is False
    assert st.events[0][1].startswith("crash:")


@pytest.mark.parametrize("physics_thread", [False, pytest.param(True, marks=needs_jit)])
def test_reset_vehicle_puts_it_back_at_rest_and_clears_the_crash(quad, physics_thread):
    """What a controller's reboot asks the host for: the vehicle at rest at the origin, the crash
    flag cleared, the next tick sampled from the new state; a new crash is detected again.  The
    second ``run`` comes after the first one finished (its physics thread closed): it steps inline."""
    seen = []

    class Off:
        rate_hz = 100.0

        def update(self, truth):
            seen.append((truth.crashed, truth.position_ned_m.copy(), truth.contacts))
            return ActuatorCommand(np.zeros(quad.n_rotors), np.zeros(quad.n_servos))

    x0 = quad.resting_state()
    x0[2] -= 6.0
    loop = SimLoop(quad, Off(), speedup=0, x0=x0, physics_thread=physics_thread)
    loop.run(2.0)
    assert loop.crashed and seen[-1][0]
    loop.reset_vehicle()
    assert not loop.crashed and loop.events[-1][1].startswith("vehicle reset")
    loop.run(1.0)
    crashed, pos, contacts = seen[-1]
    assert not crashed and not loop.crashed and contacts > 0
    np.testing.assert_allclose(pos, quad.resting_state()[0:3], atol=0.01)
    assert [e for _t, e in loop.events if e.startswith("crash:")] == [loop.events[0][1]]


def test_participant_hooks_order_and_stop(quad, hover):
    x0, u0 = hover
    log = []

    class P:
        def start(self, host):
            log.append(("start", host.tick_us))

        def service_io(self, t_us):
            log.append(("io", t_us))

        def before_update(self, t_us, truth):
            log.append(("before", t_us))

        def after_update(self, t_us, truth, cmd):
            log.append(("after", t_us))

        def stop(self):
            log.append(("stop",))

    loop = SimLoop(quad, Scripted(quad, u0), speedup=0, x0=x0, participants=[P()])
    loop.run(0.02)
    assert log == [("start", 10_000), ("io", 0), ("before", 0), ("after", 0), ("io", 10_000),
                   ("before", 10_000), ("after", 10_000), ("stop",)]


def test_stop_is_called_when_the_controller_raises(quad, hover):
    stopped = []

    class Bad:
        rate_hz = 100.0

        def update(self, truth):
            raise RuntimeError("boom")

        def stop(self):
            stopped.append(True)

    with pytest.raises(RuntimeError, match="boom"):
        SimLoop(quad, Bad(), speedup=0).run(0.1)
    assert stopped == [True]


def test_request_stop_from_another_thread(quad, hover):
    x0, u0 = hover
    loop = SimLoop(quad, Scripted(quad, u0), speedup=1.0, x0=x0)
    threading.Timer(0.3, loop.request_stop, args=("test",)).start()
    t0 = time.perf_counter()
    st = loop.run()
    assert time.perf_counter() - t0 < 1.0
    assert st.stop_reason == "test" and 0.2 < st.sim_s < 0.5


def test_non_finite_commands_are_replaced(quad):
    class NaNs:
        rate_hz = 100.0

        def update(self, truth):
            return ActuatorCommand(np.full(quad.n_rotors, np.nan), np.zeros(quad.n_servos))

    loop = SimLoop(quad, NaNs(), speedup=0)
    st = loop.run(0.1)
    assert np.all(np.isfinite(loop.x)) and np.all(loop.u == 0.0)
    assert any("non-finite" in e for _, e in st.events)


def test_wrong_command_shape_is_an_error(quad):
    class Short:
        rate_hz = 100.0

        def update(self, truth):
            return ActuatorCommand(np.zeros(2), np.zeros(0))

    with pytest.raises(ValueError, match="inputs"):
        SimLoop(quad, Short(), speedup=0).run(0.05)


def test_truth_log(quad, hover, tmp_path):
    x0, u0 = hover

    class WithMode(Scripted):
        def log_fields(self):
            return {"mode": "QHOVER", "armed": 1}

    path = tmp_path / "truth.csv"
    loop = SimLoop(quad, WithMode(quad, u0), speedup=0, x0=x0, truth_csv=path, truth_every=2)
    loop.run(0.5)
    assert loop.truth_log.closed
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    for col in TRUTH_COLUMNS + ("mode", "armed", "battery_V", "contacts", "crashed"):
        assert col in header
    assert header[:len(TRUTH_COLUMNS)] == list(TRUTH_COLUMNS) and header[len(TRUTH_COLUMNS)] == "mode"
    assert len(lines) == 1 + 25
    row = dict(zip(header, lines[1].split(",")))
    assert row["mode"] == "QHOVER" and float(row["down_m"]) == pytest.approx(x0[2])
    assert float(lines[2].split(",")[0]) == pytest.approx(0.02)


def test_truth_log_rows_do_not_depend_on_how_the_sample_was_made(quad, hover, tmp_path):
    """A sample that is not a view of the physics' buffer (made field by field) gives the same row."""
    from sitl.loop import TruthLog
    x0, u0 = hover
    tr = quad.truth(0.37, x0, u0, False)
    copied = tr._replace(**{f: getattr(tr, f).copy() for f in tr._fields if isinstance(getattr(tr, f), np.ndarray)})
    assert copied.x.base is None
    log = TruthLog(tmp_path / "t.csv", quad, ("mode", "armed"))
    log.write(tr, u0, {"mode": "QHOVER", "armed": 1})
    log.write(copied, u0, {"mode": "QHOVER", "armed": 1})
    log.close()
    header, a, b = (tmp_path / "t.csv").read_text().splitlines()
    assert a == b
    row = dict(zip(header.split(","), a.split(",")))
    assert float(row["vn_mps"]) == pytest.approx(tr.velocity_ned_mps[0], rel=1e-8)
    assert float(row["battery_V"]) == pytest.approx(tr.battery_V, rel=1e-8) and row["mode"] == "QHOVER"
    assert float(row[quad.input_names[0]]) == pytest.approx(u0[0], rel=1e-8)


def test_truth_log_writer_lost_is_reported_once(quad, hover, tmp_path):
    """The writer process dying stops the log, not its caller: ``error`` and one ``on_error`` call say
    what happened, later writes and close() do nothing more."""
    from sitl.loop import TruthLog
    x0, u0 = hover
    tr = quad.truth(0.0, x0, u0)
    told = []
    log = TruthLog(tmp_path / "t.csv", quad, ("mode",), block_rows=4, on_error=told.append)
    log._proc.kill()
    log._proc.wait()
    for _ in range(200):
        log.write(tr, u0, {"mode": "QHOVER"})
    log.close()
    assert len(told) == 1 and told[0].startswith("truth log stopped: ")
    assert log.error.startswith(f"{tmp_path / 't.csv'}: ") and log.closed


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
def test_a_full_disk_stops_the_truth_log_not_the_flight(quad, hover, tmp_path, capfd):
    """truth.csv on a full device (a symlink to /dev/full: real ENOSPC, in the writer process): the
    loop records one event, tells the participants, prints one line on stderr, and flies on to the end
    of its duration, the same flight, bit for bit, as with a log that works."""
    x0, u0 = hover
    seen = []

    class Watcher:
        def on_event(self, t_us, text):
            seen.append(("event", t_us, text))

        def after_update(self, t_us, truth, cmd):
            seen.append(("tick", t_us, None))

    path = tmp_path / "truth.csv"
    os.symlink("/dev/full", path)
    c = Scripted(quad, u0)
    loop = SimLoop(quad, c, speedup=5.0, x0=x0, truth_csv=path, participants=[Watcher(), Commands(c, SCRIPT)])
    st = loop.run(12.0)
    assert st.ticks == 1200 and st.stop_reason == "duration reached"
    texts = [e for _, e in st.events if "log" in e]        # (the open-loop script ends in a crash event too)
    assert texts == ["truth log stopped: No space left on device"]
    told = [(t, text) for kind, t, text in seen if kind == "event" and "log" in text]
    assert [text for _, text in told] == texts
    # found while flying (the writer fails on the first block, the loop sees it at the next), not at the end
    assert told[0][0] < 10_000_000
    assert sum(1 for kind, t, _ in seen if kind == "tick" and t > told[0][0]) >= 200
    err = capfd.readouterr().err.splitlines()
    assert [ln for ln in err if "truth log" in ln] == [f"sitl: truth log stopped: No space left on device ({path})"]
    assert loop.log_errors() == [f"{path}: No space left on device"]
    ref = Scripted(quad, u0)
    SimLoop(quad, ref, speedup=0, x0=x0, truth_csv=tmp_path / "good.csv",
            participants=[Commands(ref, SCRIPT)]).run(12.0)
    assert np.array_equal(np.array(c.states), np.array(ref.states))
    assert len((tmp_path / "good.csv").read_text().splitlines()) == 1201


class _DrainingIO:
    """A loop participant whose one handle is ``rx``: each tick's service reads every waiting
    datagram and hands it, with the tick's time, to ``on_packet(data, t_us)``."""

    def __init__(self, rx, on_packet):
        self.rx, self.on_packet = rx, on_packet

    def io_handles(self):
        return [self.rx]

    def service_io(self, t_us):
        try:
            while True:
                self.on_packet(self.rx.recv(100), t_us)
        except BlockingIOError:
            pass


def test_io_handles_wake_the_paced_loop(quad, hover):
    """A datagram arriving while the loop waits for a deadline is served before the next tick."""
    x0, u0 = hover
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    served = []
    io = _DrainingIO(rx, lambda data, t_us: served.append(time.perf_counter()))

    loop = SimLoop(quad, Scripted(quad, u0, rate_hz=10.0), speedup=1.0, x0=x0, participants=[io])
    th = threading.Thread(target=loop.run, args=(1.0,))
    th.start()
    time.sleep(0.35)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = time.perf_counter()
    tx.sendto(b"x", rx.getsockname())
    th.join(5)
    tx.close()
    rx.close()
    assert served and served[0] - sent < 0.02      # the tick is 100 ms: served long before the next one


def test_a_participant_whose_budget_is_used_is_not_spun_on(quad, hover):
    """A handle that stays readable (input left waiting on purpose): a participant whose service_io
    returns False is not called again before the next deadline; one returning None is, whenever
    the handle is readable."""
    x0, u0 = hover
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.sendto(b"never read", rx.getsockname())
    time.sleep(0.05)

    class IO:
        def __init__(self, answer):
            self.answer, self.calls = answer, 0

        def io_handles(self):
            return [rx]

        def service_io(self, t_us):
            self.calls += 1
            return self.answer

    counts = {}
    for answer in (False, None):
        io = IO(answer)
        loop = SimLoop(quad, Scripted(quad, u0, rate_hz=20.0), speedup=1.0, x0=x0, participants=[io])
        loop.run(0.5)                                  # 10 ticks of 50 ms
        counts[answer] = io.calls
    tx.close()
    rx.close()
    # False: once at each tick's start and once in each wait (at most 2 a tick, 10 ticks)
    assert counts[False] <= 22, counts
    assert counts[None] > 10 * counts[False], counts    # spun on the readable socket


def test_host_clock(quad, hover):
    x0, u0 = hover
    loop = SimLoop(quad, Scripted(quad, u0), speedup=0, x0=x0, epoch_s=1_700_000_000.0)
    loop.run(0.05)
    assert loop.unix_time_us(0) == 1_700_000_000_000_000
    assert loop.unix_time_us() == 1_700_000_000_050_000


@controller_factory
def _scripted_factory(vehicle, config):
    return Scripted(vehicle, np.zeros(vehicle.n_rotors))


def _unmarked_factory(vehicle, config):
    return Scripted(vehicle, np.zeros(vehicle.n_rotors))


def test_load_factory():
    assert load_factory(f"{__name__}:Scripted") is Scripted
    assert load_factory(f"{__name__}:_scripted_factory") is _scripted_factory
    with pytest.raises(ValueError, match="module:attribute"):
        load_factory("sitl.loop")
    with pytest.raises(ValueError, match="no attribute"):
        load_factory("sitl.loop:Nope")
    with pytest.raises(ImportError):
        load_factory("sitl.no_such_module:X")


@pytest.mark.parametrize("spec, message", [
    ("os:system", "standard library"),                       # a builtin function
    ("builtins:eval", "standard library"),
    ("collections:Counter", "standard library"),             # a class with an update method
    ("shutil:rmtree", "standard library"),
    ("sitl.loop:SimLoop", "without an update"),               # a class that is no controller
    ("sitl.loop:SitlConfig.option", "not a controller factory"),   # an unmarked function
    (f"{__name__}:_unmarked_factory", "not a controller factory"),
    ("sitl.loop:np", "not a controller factory"),             # a module
    ("sitl.loop:load_factory()", "dotted Python names"),
    ("../evil:X", "dotted Python names"),
])
def test_load_factory_refuses_what_is_not_a_controller_factory(spec, message):
    """Nothing that is not declared a controller is called (os:system would run a shell)."""
    with pytest.raises(ValueError, match=message):
        load_factory(spec)


def test_check_controller_wants_update_and_a_rate(quad):
    c = Scripted(quad, np.zeros(quad.n_rotors))
    assert check_controller(c) is c
    c.rate_hz = float("nan")
    with pytest.raises(ValueError, match="rate_hz"):
        check_controller(c)
    with pytest.raises(ValueError, match="no update"):
        check_controller(object())


def test_run_info_is_strict_json(tmp_path):
    """NaN and infinities (an unpaced run's lateness) are written as null, which every JSON parser reads."""
    write_run_info(tmp_path / "run.json", {"stats": {"lateness_p50_ms": float("nan"), "rtf": float("inf"),
                                                     "n": np.float64(2.5), "a": np.array([1.0, np.nan])},
                                           "log_dir": tmp_path, "home": (1.0, -2.0, 3.0)})
    text = (tmp_path / "run.json").read_text()

    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")
    data = json.loads(text, parse_constant=refuse)
    assert data["stats"] == {"lateness_p50_ms": None, "rtf": None, "n": 2.5, "a": [1.0, None]}
    assert data["log_dir"] == str(tmp_path) and data["home"] == [1.0, -2.0, 3.0]


# ---------------------------------------------------------------------- the stepped clock (sitl.stepping)
def _stepped(quad, hover, participants=(), **kw):
    """A stepped loop on a thread, its control as a line-file of a socketpair."""
    x0, u0 = hover
    c = Scripted(quad, u0)
    loop = SimLoop(quad, c, clock="stepped", participants=[Commands(c, SCRIPT), *participants], x0=x0, **kw)
    ours, theirs = socket.socketpair()
    th = threading.Thread(target=loop.run_stepped, args=(ours,), daemon=True)
    th.start()
    f = theirs.makefile("rwb", buffering=0)

    def ask(line):
        f.write(line.encode() + b"\n")
        return f.readline().decode().strip()
    return c, loop, th, ask, (f, theirs)


def test_the_stepped_clock_flies_the_paced_flight_bit_for_bit(quad, hover):
    """Stepped in uneven steps, the same scripted commands give the same flight as free-running."""
    t_ff, x_ff, _, _ = _fly(quad, hover, 0.0, 1.6)
    c, loop, th, ask, conn = _stepped(quad, hover)
    assert loop.stepped and loop.speedup == 0.0
    assert ask("time") == "ok 0"
    for s in ("0.3", "0.005", "0", "0.6951", "0.6"):          # 30, 1, 0, 70 (rounded up), 60 ticks
        assert ask(f"advance {s}").startswith("ok ")
    assert ask("time") == "ok 1610000"
    truth = json.loads(ask("truth")[3:])
    assert truth["t_s"] == 1.61 and truth["crashed"] is False
    assert ask("stop") == "ok 1610000"
    th.join(10)
    assert not th.is_alive() and loop.stop_reason == "stop requested by the control connection"
    np.testing.assert_array_equal(np.array(c.times)[:160], t_ff)
    np.testing.assert_array_equal(np.array(c.states)[:160], x_ff)     # bit for bit
    for f in conn:
        f.close()


def test_the_stepped_clock_reads_input_between_steps_only(quad, hover):
    """Input waiting before an advance is read before its first tick, and none during its ticks."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    served = []
    io = _DrainingIO(rx, lambda data, t_us: served.append((data, t_us)))
    c, loop, th, ask, conn = _stepped(quad, hover, participants=[io])
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ask("advance 0.1")
    tx.sendto(b"a", rx.getsockname())
    end = time.monotonic() + 5
    while not served and time.monotonic() < end:         # served while the clock stands still
        time.sleep(0.01)
    assert served == [(b"a", 100_000)]
    tx.sendto(b"b", rx.getsockname())
    assert ask("advance 0.5") == "ok 600000"
    assert (b"b", 100_000) in served                    # read before the first tick of the advance
    assert all(t == 100_000 for _, t in served)         # nothing read during the ticks
    assert ask("advance x").startswith("error") and ask("advance 2e6").startswith("error")
    assert ask("").startswith("error") and ask("time 1").startswith("error")
    for f in conn:
        f.close()                                       # the connection closed: the loop stops
    th.join(10)
    assert not th.is_alive() and loop.stop_reason == "control connection closed"
    tx.close()
    rx.close()


def test_the_stepped_clock_stops_at_its_duration(quad, hover):
    x0, u0 = hover
    loop = SimLoop(quad, Scripted(quad, u0), clock="stepped", x0=x0)
    ours, theirs = socket.socketpair()
    th = threading.Thread(target=loop.run_stepped, args=(ours, 0.5), daemon=True)
    th.start()
    theirs.sendall(b"advance 2\n")
    th.join(10)
    assert not th.is_alive() and loop.t_us == 500_000 and loop.stop_reason == "duration reached"
    theirs.close()
    with pytest.raises(ValueError, match="clock"):
        SimLoop(quad, Scripted(quad, u0), clock="sometimes")
    with pytest.raises(ValueError, match="stepped"):
        SimLoop(quad, Scripted(quad, u0)).run_stepped(ours)
