"""The pytest plugin of hybrid-vtol-sitl (registered by the package's ``pytest11`` entry point).

Fixtures
--------
``sitl``
    A running emulator (:class:`sitl_testing.Sitl`) for the test, stopped after it.  Its options
    come from the test's ``@pytest.mark.sitl(...)`` marker (the keyword arguments of
    :class:`~sitl_testing.Sitl`: ``vehicle``, ``clock``, ``speedup``, ``persona``, ``wind``,
    ``turbulence``, ``params``, ...), over an indirect parametrisation
    (``@pytest.mark.parametrize("sitl", [{"vehicle": "hybrid_plane"}], indirect=True)``), over the
    command line's ``--sitl-clock`` and ``--sitl-speedup``.  Its logs go to pytest's temporary
    folder of the test and are kept; a failed test's report says where.
``gcs``
    A :class:`sitl_testing.Gcs` on the emulator's ``--out`` port, connected (the vehicle's
    HEARTBEAT seen), sending GCS HEARTBEATs.
``sitl_factory``
    ``sitl_factory(**options)`` starts more emulators (all stopped after the test).

Markers
-------
``sitl(**options)``
    The emulator's options for the test.
"""
from __future__ import annotations

import pytest

from sitl_testing.emulator import Sitl
from sitl_testing.gcs import Gcs

_KEY = pytest.StashKey[list]() if hasattr(pytest, "StashKey") else None


def pytest_addoption(parser):
    g = parser.getgroup("hybrid-sitl", "hybrid-vtol-sitl emulator fixtures")
    g.addoption("--sitl-clock", choices=("stepped", "paced"), default=None,
                help="clock of the sitl fixture's emulator unless a test's marker says (default stepped)")
    g.addoption("--sitl-speedup", type=float, default=None,
                help="speed-up of a paced emulator unless a test's marker says (default 5)")
    g.addoption("--sitl-in-process", action="store_true", default=False,
                help="run the sitl fixture's emulator in the test process instead of a subprocess")


def pytest_configure(config):
    config.addinivalue_line("markers", "sitl(**options): options of the sitl fixture's emulator "
                                       "(vehicle, clock, speedup, persona, wind, turbulence, params, ...)")


def _options(request) -> dict:
    cfg = request.config
    opts: dict = {}
    if cfg.getoption("--sitl-clock"):
        opts["clock"] = cfg.getoption("--sitl-clock")
    if cfg.getoption("--sitl-speedup") is not None:
        opts["speedup"] = cfg.getoption("--sitl-speedup")
    if cfg.getoption("--sitl-in-process"):
        opts["in_process"] = True
    for mark in reversed(list(request.node.iter_markers("sitl"))):       # the closest marker last
        if mark.args:
            opts["vehicle"] = mark.args[0]
        opts.update(mark.kwargs)
    param = getattr(request, "param", None)
    if isinstance(param, str):
        opts["vehicle"] = param
    elif isinstance(param, dict):
        opts.update(param)
    return opts


def _started(request) -> list:
    node = request.node
    if _KEY is not None:
        return node.stash.setdefault(_KEY, [])
    if not hasattr(node, "_hybrid_sitl"):
        node._hybrid_sitl = []
    return node._hybrid_sitl


def _start(request, tmp_path_factory, **opts) -> Sitl:
    started = _started(request)
    opts.setdefault("log_dir", tmp_path_factory.mktemp(f"sitl-{request.node.name[:40]}", numbered=True))
    sim = Sitl(**opts)
    started.append(sim)
    sim.start()
    return sim


@pytest.fixture
def sitl(request, tmp_path_factory):
    """A running emulator for this test (see the module notes for its options)."""
    sim = _start(request, tmp_path_factory, **_options(request))
    try:
        yield sim
    finally:
        sim.stop()


@pytest.fixture
def sitl_factory(request, tmp_path_factory):
    """``sitl_factory(**options)``: another running emulator (stopped after the test)."""
    made = []

    def make(**opts):
        sim = _start(request, tmp_path_factory, **opts)
        made.append(sim)
        return sim
    try:
        yield make
    finally:
        errors = []
        for sim in made:
            try:
                sim.stop()
            except Exception as exc:
                errors.append(exc)
        if errors:
            raise errors[0]


@pytest.fixture
def gcs(sitl):
    """A pymavlink ground station connected to the ``sitl`` fixture's vehicle."""
    g = Gcs(sitl.gcs_url, sitl)
    try:
        g.connect()
        yield g
    finally:
        g.close()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if not report.failed:
        return
    sims = item.stash.get(_KEY, []) if _KEY is not None else getattr(item, "_hybrid_sitl", [])
    for sim in sims:
        text = sim.describe()
        tail = sim.console_tail(10)
        if tail:
            text += "\n  last console lines:\n    " + tail.replace("\n", "\n    ")
        report.sections.append((f"hybrid-sitl logs ({report.when})", text))
