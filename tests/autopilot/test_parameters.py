"""The tunable-parameter table, the core's set/save/load, and the GCS-failsafe decision (no sockets)."""
from __future__ import annotations

import dataclasses
import math

import pytest

from autopilot import core
from autopilot.api import Mode
from autopilot.config import AutopilotParams
from autopilot.core import Autopilot
from autopilot.parameters import BY_NAME, PARAMS
from sitl.physics.vehicle import load_vehicle


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle("hybrid_quadrotor")


@pytest.fixture
def ap(vehicle):
    return Autopilot(vehicle)


def flying(ap):
    ap.armed = True
    ap.phase = core.HOLD
    ap.mode = Mode.GUIDED
    return ap


def test_the_table_names_fields_and_ranges():
    fields = {f.name: f for f in dataclasses.fields(AutopilotParams)}
    assert len(BY_NAME) == len(PARAMS)
    for d in PARAMS:
        assert len(d.name) <= 16 and d.name == d.name.upper()
        assert d.type in ("REAL32", "INT32") and d.lo < d.hi and d.description
        assert d.field is None and d.readonly or d.field in fields
    for name in ("WPNAV_SPEED", "Q_TRANS_DIST", "ATT_REF_LIM", "TKOFF_ALT", "WP_RADIUS", "FS_GCS_TIMEOUT",
                 "FS_GCS_ACTION", "SYSID_THISMAV"):
        assert name in BY_NAME


def test_every_default_lies_in_its_range(ap):
    for name, value in ap.parameters().items():
        d = BY_NAME[name]
        assert d.lo <= value <= d.hi, name


def test_set_applies_in_flight_and_refusals_change_nothing(ap):
    assert ap.set_parameter("WPNAV_SPEED", 9.0).accepted
    assert ap.p.max_speed_mps == 9.0 and ap.speed_cmd == 9.0        # the cruise speed follows
    assert ap.set_parameter("TKOFF_ALT", 12.5).accepted and ap.takeoff_alt == 12.5
    assert ap.set_parameter("FS_GCS_ACTION", 2.2).accepted and ap.p.fs_gcs_action == 2
    before = ap.p
    for name, value, why in [("WPNAV_SPEED", 500.0, "outside"), ("WPNAV_SPEED", math.nan, "finite"),
                             ("WPNAV_SPEED", math.inf, "finite"), ("NO_SUCH", 1.0, "unknown"),
                             ("SYSID_THISMAV", 3.0, "read-only"), ("FS_GCS_ACTION", 7.0, "outside")]:
        r = ap.set_parameter(name, value)
        assert not r.accepted and r.denied and why in r.reason, (name, r.reason)
    assert ap.p == before


def test_save_and_load_round_trip(ap, vehicle, tmp_path):
    ap.set_parameter("Q_TRANS_DIST", 35.0)
    ap.set_parameter("FS_GCS_TIMEOUT", 2.5)
    path = tmp_path / "ap.parm"
    ap.save_parameters(path)
    text = path.read_text()
    assert "Q_TRANS_DIST 35.0" in text and "FS_GCS_ACTION 1\n" in text
    other = Autopilot(vehicle)
    other.load_parameters(path)
    assert other.parameters() == ap.parameters()
    # ArduPilot-style comma separator, comments, and a ground station's SYSID_THISMAV (read-only: skipped)
    path.write_text("# comment\nWPNAV_SPEED,8  # cruise\nSYSID_THISMAV 7\n\n")
    other.load_parameters(path)
    assert other.p.max_speed_mps == 8.0


@pytest.mark.parametrize("text, message", [
    ("WPNAV_SPEED 8\nBOGUS 1\n", ":2: unknown parameter BOGUS"),
    ("WPNAV_SPEED 800\n", ":1: WPNAV_SPEED 800 outside"),
    ("WPNAV_SPEED fast\n", ":1: WPNAV_SPEED: 'fast' is not a number"),
    ("WPNAV_SPEED\n", ":1: expected NAME VALUE"),
])
def test_load_errors_name_the_line_and_change_nothing(ap, tmp_path, text, message):
    path = tmp_path / "bad.parm"
    path.write_text(text)
    before = ap.p
    with pytest.raises(ValueError, match=message.replace(".", r"\.").replace("(", r"\(")):
        ap.load_parameters(path)
    assert ap.p == before
    with pytest.raises(ValueError, match="cannot read"):
        ap.load_parameters(tmp_path / "missing.parm")


@pytest.mark.parametrize("action, mode", [(1, Mode.RTL), (2, Mode.QLAND), (3, Mode.QHOVER)])
def test_gcs_link_lost_performs_the_action_while_flying(ap, action, mode):
    flying(ap)
    assert ap.set_parameter("FS_GCS_ACTION", action).accepted
    r = ap.gcs_link_lost()
    assert r.accepted and ap.mode == mode and ap.gcs_failsafe
    assert any("GCS failsafe" in text for _sev, text in ap.status().messages)
    assert ap.gcs_link_restored().accepted and not ap.gcs_failsafe
    assert ap.mode == mode                 # stays in the failsafe mode until the GCS changes it
    assert any("restored" in text for _sev, text in ap.status().messages)


def test_gcs_link_lost_does_nothing_on_the_ground_or_with_action_0(ap):
    r = ap.gcs_link_lost()
    assert not r.accepted and not ap.gcs_failsafe and ap.mode == Mode.QHOVER
    flying(ap)
    ap.set_parameter("FS_GCS_ACTION", 0)
    r = ap.gcs_link_lost()
    assert not r.accepted and not ap.gcs_failsafe and ap.mode == Mode.GUIDED
