import os

import pytest

os.environ.setdefault("MAVLINK20", "1")

from tests.integration.mav_helpers import SimRig  # noqa: E402


@pytest.fixture
def rig():
    """An in-process tail-sitter SITL hosting the FakeAutopilot at 2x real time, with a client."""
    r = SimRig()
    try:
        yield r
    finally:
        r.close()


@pytest.fixture
def make_rig():
    """Factory of SimRigs (closed at the end of the test)."""
    rigs = []

    def make(**kw):
        r = SimRig(**kw)
        rigs.append(r)
        return r
    try:
        yield make
    finally:
        for r in rigs:
            r.close()


@pytest.fixture
def mavsdk_server_tmpdir(tmp_path_factory, monkeypatch):
    """A temporary folder of the test's own for the ``mavsdk_server`` a MAVSDK ``System`` starts: it
    leaves a ``mavsdk-component-metadata-*`` folder in its temporary directory (``TMPDIR``) per run,
    which in the system's /tmp nothing removes; pytest's own temporary folders are pruned."""
    monkeypatch.setenv("TMPDIR", str(tmp_path_factory.mktemp("mavsdk_server")))


def real_autopilot_factory():
    """``autopilot.core.Autopilot`` if it imports and builds; otherwise skip the calling test."""
    core = pytest.importorskip("autopilot.core", reason="autopilot.core (the control law) is not written yet")
    if not hasattr(core, "Autopilot"):
        pytest.skip("autopilot.core has no Autopilot class yet")
    return core.Autopilot


def need_client(available: bool, what: str, install: str):
    """Skip a client test when the client is not installed, except in CI (``CI`` set), where a
    missing client is an installation error and fails the test instead."""
    if available:
        return
    if os.environ.get("CI"):
        pytest.fail(f"{what} is not installed in CI ({install})")
    pytest.skip(f"{what} is not installed ({install})")
