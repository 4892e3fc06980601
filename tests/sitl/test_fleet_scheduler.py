"""Fleets (sitl/fleet.py): the port and home rules of --count, fleet-file validation, the scheduler."""
from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from sitl.controller import ActuatorCommand
from sitl.fleet import (FLEET_SPACING_M, PORT_STRIDE, Fleet, FleetError, FleetMember, count_members, load_fleet_file,
                        member_ports)
from sitl.geodesy import DEFAULT_HOME, FlatEarth
from sitl.loop import SimLoop
from sitl.physics.params import ParamError

DEFAULT_OUTS = (("127.0.0.1", 14550), ("127.0.0.1", 14540))


def members(n, **kw):
    args = dict(sysid=1, vehicle="hybrid_quadrotor", home=DEFAULT_HOME, outs=DEFAULT_OUTS, listens=(),
                persona="ardupilot")
    args.update(kw)
    return count_members(n, **args)


# ---------------------------------------------------------------------- the rules of --count
def test_vehicle_0_is_the_single_run_and_vehicle_i_adds_the_stride():
    ms = members(4)
    assert ms[0].outs == DEFAULT_OUTS and ms[0].home == tuple(DEFAULT_HOME) and ms[0].sysid == 1
    for i, m in enumerate(ms):
        assert m.sysid == 1 + i
        assert m.outs == (("127.0.0.1", 14550 + PORT_STRIDE * i), ("127.0.0.1", 14540 + PORT_STRIDE * i))
    ports = [p for m in ms for p in m.ports()]
    assert len(ports) == len(set(ports))


def test_homes_lie_on_a_line_east_at_the_spacing():
    ms = members(5, spacing_m=25.0)
    fe = FlatEarth(*DEFAULT_HOME)
    for i, m in enumerate(ms):
        n, e, d = fe.to_ned(*m.home)
        assert abs(n) < 1e-6 and abs(e - 25.0 * i) < 1e-6 and d == 0.0
    assert members(2)[1].offset_m == (0.0, FLEET_SPACING_M)


def test_listen_ports_follow_the_rule_too_and_sysids_start_at_the_base():
    ms = members(3, sysid=10, listens=(("127.0.0.1", 5760),), stride=7)
    assert [m.sysid for m in ms] == [10, 11, 12]
    assert [m.listens[0][1] for m in ms] == [5760, 5767, 5774]


@pytest.mark.parametrize("kw, needle", [
    (dict(n=3, sysid=254), "beyond 255"),
    (dict(n=300), "1..255"),
    (dict(n=3, outs=(("127.0.0.1", 65500),)), "beyond 65535"),
    (dict(n=2, stride=10), "both use port 14550"),             # 14540 + 10 = vehicle 0's 14550
])
def test_impossible_fleets_are_refused(kw, needle):
    n = kw.pop("n")
    with pytest.raises(FleetError, match=needle):
        members(n, **kw)


def test_member_ports_names_the_option():
    with pytest.raises(FleetError, match="--listen udp:h:65000"):
        member_ports((("h", 65000),), 100, 20, "--listen")


# ---------------------------------------------------------------------- fleet files
DEFAULTS = FleetMember(index=0, sysid=1, vehicle="hybrid_quadrotor", home=tuple(DEFAULT_HOME), outs=DEFAULT_OUTS,
                       listens=(), persona="ardupilot")

EXAMPLE = """
[[vehicle]]
vehicle = "hybrid_quadrotor"

[[vehicle]]
vehicle = "hybrid_plane"
sysid = 7
offset_m = [30, -20]
out = ["udp:127.0.0.1:15000"]
listen = ["udp:127.0.0.1:15001"]
persona = "px4"
params = "plane.parm"
param = { "body.mass_kg" = 2.8, "rotors[0].spin" = -1 }

[[vehicle]]
home = [-35.0, 149.0, 600]
"""


def write(tmp_path, text, name="fleet.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_fleet_file_example(tmp_path):
    (tmp_path / "plane.parm").write_text("WPNAV_SPEED 10\n")
    ms = load_fleet_file(write(tmp_path, EXAMPLE), defaults=DEFAULTS)
    a, b, c = ms
    assert (a.sysid, a.vehicle, a.outs, a.home, a.persona) == (1, "hybrid_quadrotor", DEFAULT_OUTS,
                                                                tuple(DEFAULT_HOME), "ardupilot")
    assert (b.sysid, b.vehicle, b.persona) == (7, "hybrid_plane", "px4")
    assert b.outs == (("127.0.0.1", 15000),) and b.listens == (("127.0.0.1", 15001),)
    assert b.params == tmp_path / "plane.parm"
    assert dict(b.param) == {"body.mass_kg": "2.8", "rotors[0].spin": "-1"}
    n, e, _ = FlatEarth(*DEFAULT_HOME).to_ned(*b.home)
    assert abs(n - 30.0) < 1e-6 and abs(e + 20.0) < 1e-6
    # the third: its own home, the default sysid (base + index) and the port rule by index
    assert c.home == (-35.0, 149.0, 600.0) and c.sysid == 3
    assert c.outs == tuple((h, p + 2 * PORT_STRIDE) for h, p in DEFAULT_OUTS)


@pytest.mark.parametrize("text, key, expected", [
    ("[[vehicle]]\ncolour = 'red'\n", "vehicle[0].colour", "one of the keys"),
    ("x = 1\n[[vehicle]]\n", "x", "[[vehicle]] tables"),
    ("title = 'no vehicles'\n", "title", "[[vehicle]]"),
    ("[vehicle]\nsysid = 1\n", "vehicle", "one or more [[vehicle]] tables"),
    ("[[vehicle]]\nsysid = 0\n", "vehicle[0].sysid", "1..255"),
    ("[[vehicle]]\nsysid = true\n", "vehicle[0].sysid", "1..255"),
    ("[[vehicle]]\nvehicle = 'nope'\n", "vehicle[0].vehicle", "hybrid_quadrotor"),
    ("[[vehicle]]\nhome = [1, 2]\n", "vehicle[0].home", "three numbers"),
    ("[[vehicle]]\nhome = [95, 2, 3]\n", "vehicle[0].home", "latitude"),
    ("[[vehicle]]\nhome = [1, 2, 3]\noffset_m = [0, 0]\n", "vehicle[0].home", "not both"),
    ("[[vehicle]]\noffset_m = [0, 'a']\n", "vehicle[0].offset_m", "two numbers"),
    ("[[vehicle]]\nout = 'udp:1.2.3.4:5'\n", "vehicle[0].out", "list of"),
    ("[[vehicle]]\nout = ['udp:127.0.0.1:99999']\n", "vehicle[0].out[0]", "udp:HOST:PORT"),
    ("[[vehicle]]\npersona = 'inav'\n", "vehicle[0].persona", "ardupilot or px4"),
    ("[[vehicle]]\nparams = 'missing.parm'\n", "vehicle[0].params", "no such file"),
    ("[[vehicle]]\nparam = 3\n", "vehicle[0].param", "a table"),
    ("[[vehicle]]\nparam = { body = { mass_kg = 2 } }\n", "vehicle[0].param.body", "a number"),
    ("[[vehicle]]\nsysid = 4\n[[vehicle]]\nsysid = 4\n", "", "both have system id 4"),
    ("[[vehicle]]\nout = ['udp:127.0.0.1:15000']\n[[vehicle]]\nout = ['udp:127.0.0.1:15000']\n", "",
     "both use port 15000"),
    ("[[vehicle]\n", "<syntax>", "valid TOML"),
])
def test_bad_fleet_files_name_the_file_and_key(tmp_path, text, key, expected):
    p = write(tmp_path, text)
    with pytest.raises((ParamError, FleetError)) as ei:
        load_fleet_file(p, defaults=DEFAULTS)
    msg = str(ei.value)
    assert str(p) in msg and expected in msg
    if key:
        assert f": {key}: expected" in msg


def test_a_vehicle_file_beside_the_fleet_file_is_found(tmp_path):
    from sitl.physics.params import resolve_vehicle
    src = resolve_vehicle("hybrid_quadrotor")
    (tmp_path / "mine.toml").write_text(src.read_text())
    ms = load_fleet_file(write(tmp_path, "[[vehicle]]\nvehicle = 'mine.toml'\n"), defaults=DEFAULTS)
    assert ms[0].vehicle == str(tmp_path / "mine.toml")


# ---------------------------------------------------------------------- the command line
def test_cli_refuses_count_with_fleet_and_bad_files_in_one_line(tmp_path, capsys):
    from sitl.__main__ import main
    f = write(tmp_path, "[[vehicle]]\nsysid = 300\n")
    ctrl = ["--controller", "tests.integration.fake_autopilot:FakeEmbedded", "--no-logs", "--out", "none"]
    for argv, needle in ((["--count", "2", "--fleet", str(f)], "--count and --fleet"),
                         (["--fleet", str(f)], f"{f}: vehicle[0].sysid: expected an integer system id 1..255"),
                         (["--count", "2", "--physics-thread", "on"], "--physics-thread on"),
                         (["--port-stride", "5"], "--port-stride: only with --count or --fleet"),
                         (["--count", "3", "--sysid", "254"], "beyond 255")):
        assert main(ctrl + argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], err


# ---------------------------------------------------------------------- the scheduler
class Idle:
    """Zero volts at 100 Hz; records the wall instant of each update."""

    def __init__(self, vehicle, log, name):
        self.rate_hz, self.vehicle, self.log, self.name = 100.0, vehicle, log, name

    def update(self, truth):
        import time
        self.log.append((time.perf_counter(), self.name, truth.t_s))
        return ActuatorCommand(np.zeros(self.vehicle.n_rotors), np.zeros(self.vehicle.n_servos))


def _loops(quad, n, speedup, log):
    return [SimLoop(quad, Idle(quad, log, i), speedup=speedup, physics_thread=False) for i in range(n)]


def test_free_running_fleet_keeps_the_vehicles_in_step(quad):
    log = []
    loops = _loops(quad, 3, 0.0, log)
    stats = Fleet(loops, freeze_heap=False).run(0.5)
    assert [s.ticks for s in stats] == [50, 50, 50]
    assert all(s.stop_reason == "duration reached" for s in stats)
    # round-robin by sim time: no vehicle runs more than a tick ahead of another
    seen = {0: 0.0, 1: 0.0, 2: 0.0}
    for _, name, t in log:
        seen[name] = t
        assert max(seen.values()) - min(seen.values()) <= 0.0100001


def test_paced_fleet_interleaves_the_ticks_and_counts_lateness(quad):
    log = []
    loops = _loops(quad, 4, 2.0, log)
    fleet = Fleet(loops)
    stats = fleet.run(0.4)
    assert [s.ticks for s in stats] == [40] * 4
    assert all(math.isfinite(s.lateness_p50_ms) for s in stats)
    assert fleet.wall_s >= 0.19                      # paced: 0.4 s at 2x
    # ticks come in order of their (phased) deadlines: vehicle 0, 1, 2, 3, 0, 1, ...
    order = [name for _, name, _ in log]
    assert order[:8] == [0, 1, 2, 3, 0, 1, 2, 3]


def test_a_traced_fleet_records_every_tick_and_an_untraced_one_nothing(quad):
    """Fleet(trace=True): one record per tick stepped (which vehicle, which of its ticks, due and
    start instants from the clock's origin, wall and CPU time) and per served input; the run is the
    same as untraced (the same ticks, in the same order)."""
    import gc
    runs = []
    for trace in (False, True):
        log = []
        fleet = Fleet(_loops(quad, 3, 4.0, log), trace=trace)
        stats = fleet.run(0.2)
        runs.append(([s.ticks for s in stats], [name for _, name, _ in log]))
        if not trace:
            assert fleet.trace is None
            continue
        a = fleet.trace.arrays()
        n = 3 * 20
        assert set(a) >= {"tick_vehicle", "tick_index", "tick_due_s", "tick_start_s", "tick_wall_s", "tick_cpu_s",
                          "tick_preempted", "io_vehicle", "io_start_s", "io_wall_s", "io_cpu_s", "gc_generation",
                          "gc_start_s", "gc_wall_s"}
        assert all(len(a[k]) == n for k in a if k.startswith("tick_"))
        assert a["tick_vehicle"].tolist() == [float(name) for _, name, _ in log]
        for i in range(3):
            assert a["tick_index"][a["tick_vehicle"] == i].tolist() == list(range(20))
        # paced: each tick starts at or after its deadline; the deadlines 10 ms of sim (2.5 ms of wall) apart
        assert (a["tick_start_s"] >= a["tick_due_s"]).all()
        due0 = a["tick_due_s"][a["tick_vehicle"] == 0]
        assert np.allclose(np.diff(due0), 0.0025)
        assert (a["tick_wall_s"] >= 0).all() and (a["tick_cpu_s"] >= 0).all()
        assert fleet.trace._on_gc not in gc.callbacks          # (unhooked when the run ends)
    assert runs[0] == runs[1]


def test_request_stop_stops_every_vehicle(quad):
    import threading
    log = []
    loops = _loops(quad, 3, 1.0, log)
    fleet = Fleet(loops)
    threading.Timer(0.3, fleet.request_stop, args=("test",)).start()
    stats = fleet.run(None)
    assert fleet.stop_reason == "test" and all(s.stop_reason == "test" for s in stats)
    assert all(lp._finished for lp in loops)


def test_a_vehicle_that_stops_leaves_the_others_flying(quad):
    log, host = [], []

    class StopAt:
        def start(self, h):
            host.append(h)

        def before_update(self, t_us, truth):
            if t_us >= 100_000:
                host[0].request_stop("its own reason")
    loops = [SimLoop(quad, Idle(quad, log, 0), speedup=0.0, physics_thread=False, participants=[StopAt()]),
             SimLoop(quad, Idle(quad, log, 1), speedup=0.0, physics_thread=False)]
    stats = Fleet(loops).run(0.3)
    assert stats[0].stop_reason == "its own reason" and stats[0].ticks <= 12
    assert stats[1].ticks == 30 and stats[1].stop_reason == "duration reached"


def test_fleet_serves_every_vehicles_sockets_while_waiting(quad):
    """A participant's socket of vehicle 1 is served while the fleet waits for vehicle 0's tick."""
    served = []

    class Sock:
        def __init__(self):
            self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.s.bind(("127.0.0.1", 0))
            self.s.setblocking(False)

        def io_handles(self):
            return [self.s]

        def service_io(self, t_us):
            try:
                while True:
                    served.append(self.s.recv(100))
            except BlockingIOError:
                pass

        def stop(self):
            self.s.close()
    sock = Sock()
    log = []
    loops = [SimLoop(quad, Idle(quad, log, 0), speedup=1.0, physics_thread=False),
             SimLoop(quad, Idle(quad, log, 1), speedup=1.0, physics_thread=False, participants=[sock])]
    addr = sock.s.getsockname()
    import threading
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    threading.Timer(0.1, lambda: tx.sendto(b"hello", addr)).start()
    Fleet(loops).run(0.3)
    tx.close()
    assert served == [b"hello"]


def test_fleet_refuses_mixed_speedups_and_physics_threads(quad):
    with pytest.raises(ValueError, match="speed-up"):
        Fleet([SimLoop(quad, Idle(quad, [], 0), speedup=1.0, physics_thread=False),
               SimLoop(quad, Idle(quad, [], 1), speedup=2.0, physics_thread=False)])


def test_fleet_staggers_each_vehicles_periodic_work_by_its_index(quad):
    """Vehicle i's loop has stagger_ticks = i before it starts (its participants read it at start);
    a loop of its own, or a fleet without stagger, has 0."""
    seen = []

    class Reads:
        def start(self, host):
            seen.append(host.stagger_ticks)
    assert SimLoop(quad, Idle(quad, [], 0), speedup=0.0, physics_thread=False).stagger_ticks == 0
    loops = [SimLoop(quad, Idle(quad, [], i), speedup=0.0, physics_thread=False, participants=[Reads()])
             for i in range(4)]
    Fleet(loops, freeze_heap=False).run(0.05)
    assert seen == [0, 1, 2, 3]
    loops = [SimLoop(quad, Idle(quad, [], i), speedup=0.0, physics_thread=False) for i in range(3)]
    assert [lp.stagger_ticks for lp in Fleet(loops, stagger=False).loops] == [0, 0, 0]
