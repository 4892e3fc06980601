"""The MAVLink parameter protocol and the GCS-heartbeat failsafe, against the real autopilot.

In-process SITL (SimLoop + EmbeddedAutopilot hosting autopilot.core.Autopilot), a pymavlink
client on 127.0.0.1; and ``python -m sitl --params FILE``.
"""
from __future__ import annotations

import math
import struct
import subprocess
import threading
import time

import pytest

from autopilot.parameters import BY_NAME, PARAMS
from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import PY, ROOT, Client, free_udp_port, mavlink, start_sitl, stop_sitl, \
    vehicle, wait_started

ACCEPTED, FAILED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED


@pytest.fixture
def real_rig(make_rig):
    Autopilot = real_autopilot_factory()
    return make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), speedup=2.0)


def read(c, name=None, index=-1, timeout=2.0):
    c.m.mav.param_request_read_send(1, 1, (name or "").encode(), index)
    return c.wait("PARAM_VALUE", timeout, lambda m: index >= 0 and m.param_index == index or m.param_id == name)


def set_param(c, name, value, timeout=2.0):
    """PARAM_SET -> (the PARAM_VALUE answer or None, STATUSTEXTs seen meanwhile)."""
    c.m.mav.param_set_send(1, 1, name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32)
    texts, pv = [], None
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv(0.05)
        if m is None:
            continue
        if m.get_type() == "STATUSTEXT":
            t = c.statustext(m)
            if t is not None:
                texts.append(t)
        elif m.get_type() == "PARAM_VALUE" and m.param_id == name:
            pv = m
            end = min(end, time.monotonic() + 0.2)       # the STATUSTEXT of a refusal comes first
    return pv, texts


def test_list_read_and_set_round_trip(real_rig):
    c, ap = real_rig.client, real_rig.autopilot
    got = c.param_list(len(PARAMS))
    assert set(got) == set(BY_NAME)
    assert sorted(m.param_index for m in got.values()) == list(range(len(PARAMS)))
    assert all(m.param_count == len(PARAMS) for m in got.values())
    for name, m in got.items():
        want = mavlink.MAV_PARAM_TYPE_INT32 if BY_NAME[name].type == "INT32" else mavlink.MAV_PARAM_TYPE_REAL32
        assert m.param_type == want, name
    assert got["SYSID_THISMAV"].param_value == 1.0
    assert got["WPNAV_SPEED"].param_value == pytest.approx(ap.p.max_speed_mps)
    assert got["FS_GCS_TIMEOUT"].param_value == 5.0 and got["FS_GCS_ACTION"].param_value == 1.0

    pv = read(c, "Q_TRANS_DIST")
    assert pv is not None and pv.param_value == pytest.approx(ap.p.transition_distance_m)
    by_index = read(c, index=pv.param_index)
    assert by_index is not None and by_index.param_id == "Q_TRANS_DIST"

    pv, texts = set_param(c, "WPNAV_SPEED", 9.5)
    assert pv is not None and pv.param_value == pytest.approx(9.5) and ap.p.max_speed_mps == 9.5
    assert read(c, "WPNAV_SPEED").param_value == pytest.approx(9.5)
    pv, texts = set_param(c, "FS_GCS_ACTION", 3)
    assert pv.param_value == 3.0 and pv.param_type == mavlink.MAV_PARAM_TYPE_INT32 and ap.p.fs_gcs_action == 3


#: the PX4 persona's own parameters: type and value at start. The failsafe and geofence ones are PX4's
#: defaults (PX4-Autopilot's commander_params.yaml and geofence_params.yaml); MIS_TAKEOFF_ALT,
#: MPC_XY_CRUISE and NAV_ACC_RAD the vehicle file's (TKOFF_ALT, WPNAV_SPEED, WP_RADIUS)
PX4_START = {"GF_ACTION": ("INT32", 2), "GF_MAX_HOR_DIST": ("REAL32", 0.0), "GF_MAX_VER_DIST": ("REAL32", 0.0),
             "GF_SOURCE": ("INT32", 0), "NAV_RCL_ACT": ("INT32", 2), "COM_RC_LOSS_T": ("REAL32", 0.5),
             "NAV_DLL_ACT": ("INT32", 0), "COM_DL_LOSS_T": ("INT32", 10), "COM_OF_LOSS_T": ("REAL32", 1.0),
             "MIS_TAKEOFF_ALT": ("REAL32", 30.0), "MPC_XY_CRUISE": ("REAL32", 13.0), "NAV_ACC_RAD": ("REAL32", 1.0)}


def _bytewise(m):
    """A PX4 PARAM_VALUE's value: INT32 bits read as INT32, REAL32 as it is."""
    if m.param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", m.param_value))[0]
    return m.param_value


def test_px4_persona_lists_its_parameters_at_px4_defaults(make_rig):
    """The PX4 persona's PARAM_REQUEST_LIST holds ours and, after them, every PX4 name it honours,
    with PX4's types (INT32 bytewise) and defaults; by index they answer under their own name; the
    parameters behind them hold what PX4's defaults mean."""
    Autopilot = real_autopilot_factory()
    r = make_rig(autopilot=Autopilot(vehicle("hybrid_quadrotor")), persona="px4", speedup=2.0)
    c, ap = r.client, r.autopilot
    n = len(PARAMS) + len(PX4_START)
    got = c.param_list(n, timeout=10.0)
    assert set(got) == set(BY_NAME) | set(PX4_START)
    assert sorted(m.param_index for m in got.values()) == list(range(n))
    assert all(m.param_count == n for m in got.values())
    assert max(got[k].param_index for k in BY_NAME) == len(PARAMS) - 1          # ours first, as in the other persona
    for name, (kind, value) in PX4_START.items():
        want = mavlink.MAV_PARAM_TYPE_INT32 if kind == "INT32" else mavlink.MAV_PARAM_TYPE_REAL32
        assert got[name].param_type == want, name
        assert _bytewise(got[name]) == pytest.approx(value), name
    p = ap.p
    assert p.fence_enable == 1 and p.fence_action == 4 and p.fence_type == 12          # Hold; no circle, no ceiling
    assert p.rc_fs_enable == 1 and p.rc_fs_short_act == 3 and p.rc_fs_long_act == 1   # Return
    assert p.rc_fs_short_s == 0.5 and p.rc_fs_long_s == 0.5
    assert p.fs_gcs_action == 0 and p.fs_gcs_timeout_s == 10.0 and p.fs_sp_timeout_s == 1.0
    for name in ("NAV_DLL_ACT", "MIS_TAKEOFF_ALT"):
        pv = read(c, index=got[name].param_index)
        assert pv is not None and pv.param_id == name and pv.param_index == got[name].param_index
    # NAV_DLL_ACT and COM_DL_LOSS_T set the GCS failsafe (bytewise INT32, as PX4)
    c.m.mav.param_set_send(1, 1, b"NAV_DLL_ACT", struct.unpack("<f", struct.pack("<i", 3))[0],
                           mavlink.MAV_PARAM_TYPE_INT32)
    pv = c.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "NAV_DLL_ACT")
    assert pv is not None and _bytewise(pv) == 3 and ap.p.fs_gcs_action == 2                   # Land
    c.m.mav.param_set_send(1, 1, b"COM_DL_LOSS_T", struct.unpack("<f", struct.pack("<i", 20))[0],
                           mavlink.MAV_PARAM_TYPE_INT32)
    pv = c.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_DL_LOSS_T")
    assert pv is not None and _bytewise(pv) == 20 and ap.p.fs_gcs_timeout_s == 20.0
    c.m.mav.param_set_send(1, 1, b"NAV_DLL_ACT", struct.unpack("<f", struct.pack("<i", 5))[0],
                           mavlink.MAV_PARAM_TYPE_INT32)
    pv = c.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "NAV_DLL_ACT")
    assert pv is not None and _bytewise(pv) == 3 and ap.p.fs_gcs_action == 2                   # Terminate refused


@pytest.mark.parametrize("name, value, why", [("WPNAV_SPEED", 500.0, "outside 1..40"),
                                              ("WPNAV_SPEED", math.nan, "finite"),
                                              ("TKOFF_ALT", -3.0, "outside"),
                                              ("SYSID_THISMAV", 7.0, "read-only")])
def test_out_of_range_and_read_only_are_refused_with_the_current_value(real_rig, name, value, why):
    c, ap = real_rig.client, real_rig.autopilot
    before = ap.p
    current = read(c, name).param_value
    pv, texts = set_param(c, name, value)
    assert pv is not None and pv.param_value == current
    assert any(why in t for t in texts), texts
    assert ap.p == before


def test_unknown_names_are_refused_without_a_value(real_rig):
    c = real_rig.client
    pv, texts = set_param(c, "NO_SUCH_PARAM", 1.0, timeout=1.0)
    assert pv is None and any("unknown parameter NO_SUCH_PARAM" in t for t in texts)
    assert read(c, "ALSO_NOT_HERE", timeout=1.0) is None
    assert read(c, index=len(PARAMS), timeout=1.0) is None


def test_a_set_takeoff_altitude_is_flown(real_rig):
    c = real_rig.client
    pv, _ = set_param(c, "TKOFF_ALT", 4.0)
    assert pv.param_value == 4.0
    ack, _ = c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == ACCEPTED
    ack, texts = c.set_mode(13)               # below TGT_MIN_ALT (5 m): the TAKEOFF mode is refused
    assert ack.result == mavlink.MAV_RESULT_DENIED and any("TGT_MIN_ALT" in t for t in texts), texts
    pv, _ = set_param(c, "TKOFF_ALT", 6.0)
    assert pv.param_value == 6.0
    ack, _ = c.set_mode(13)                   # TAKEOFF mode climbs to TKOFF_ALT
    assert ack.result == ACCEPTED
    text = c.wait_text("take-off complete at", 20.0)
    assert text is not None
    alt = float(text.split(" at ")[1].split()[0])
    assert alt == pytest.approx(6.0, abs=0.6)


class Heartbeats:
    """A ground station's 5 Hz HEARTBEAT, switchable."""

    def __init__(self, client: Client):
        self.c, self.on, self._stop = client, True, False
        self.t = threading.Thread(target=self._run, daemon=True)
        self.t.start()

    def _run(self):
        while not self._stop:
            if self.on:
                self.c.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            time.sleep(0.2)

    def close(self):
        self._stop = True
        self.t.join(2.0)


def test_gcs_heartbeat_loss_triggers_rtl_and_its_return_restores_command(real_rig):
    c, ap = real_rig.client, real_rig.autopilot
    assert set_param(c, "FS_GCS_TIMEOUT", 2.0)[0].param_value == 2.0
    assert set_param(c, "TKOFF_ALT", 8.0)[0].param_value == 8.0
    hb = Heartbeats(c)
    try:
        assert c.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == ACCEPTED
        assert c.set_mode(13)[0].result == ACCEPTED
        assert c.wait_text("take-off complete", 20.0) is not None
        time.sleep(1.0)
        assert ap.mode == 18 and not ap.gcs_failsafe          # heartbeats flowing: no failsafe
        hb.on = False
        m = c.wait("HEARTBEAT", 10.0, lambda m: m.type != mavlink.MAV_TYPE_GCS and m.custom_mode in (11, 20))
        assert m is not None, "no RTL/QLAND after the GCS heartbeat stopped"
        assert ap.gcs_failsafe and ap.armed
        assert any("GCS failsafe" in t for t in c.texts(c.seen))
        ack, texts = c.set_mode(15)                            # no heartbeat yet: refused
        assert ack.result == FAILED and any("GCS failsafe" in t for t in texts)
        hb.on = True
        assert c.wait_text("restored", 5.0) is not None
        assert ap.mode in (11, 20)                             # still in the failsafe mode...
        ack, _ = c.set_mode(18)                                # ...until the GCS changes it
        assert ack.result == ACCEPTED
        m = c.wait("HEARTBEAT", 3.0, lambda m: m.type != mavlink.MAV_TYPE_GCS and m.custom_mode == 18)
        assert m is not None and ap.armed
    finally:
        hb.close()


# ---------------------------------------------------------------------- python -m sitl --params
def _run_sitl(*args, timeout=120):
    return subprocess.run([PY, "-m", "sitl", "--no-logs", "--duration", "0.1", "--speedup", "0", "--out", "none",
                           *map(str, args)], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_params_file_errors_are_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.parm"
    bad.write_text("WPNAV_SPEED 8\nWPNAV_SPEED 900\n")
    px4 = tmp_path / "px4.params"
    px4.write_text("# Vehicle-Id Component-Id Name Value Type\n1\t1\tWPNAV_SPEED\t8\t9\n1\t1\tNAV_DLL_ACT\t1\t6\n")
    for args, message in [(["--params", tmp_path / "missing.parm"], "no such file"),
                          (["--params", "/dev/zero"], "not a regular file"),       # not read without limit
                          (["--params", tmp_path], "not a regular file"),
                          (["--params", bad], "bad.parm:2: WPNAV_SPEED 900 outside"),
                          (["--params", px4], "px4.params:3: NAV_DLL_ACT is PX4's name (the px4 persona's, "
                                              "--persona px4); the ardupilot persona takes ours: FS_GCS_ACTION"),
                          (["--params", bad, "--controller", "tests.integration.fake_autopilot:FakeEmbedded"],
                           "has no parameters")]:
        out = _run_sitl(*args)
        assert out.returncode == 2, out.stderr
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(("error: --params", "error: argument --params")), out.stderr
        assert message in lines[0], out.stderr


def test_params_file_is_loaded_at_start(tmp_path):
    path = tmp_path / "fast.parm"
    path.write_text("# from a ground station\nWPNAV_SPEED,10.5\nFS_GCS_TIMEOUT 3\nSYSID_THISMAV 1\n")
    port = free_udp_port()
    client = Client(port)
    proc = start_sitl("--params", path, "--no-logs", "--speedup", "2", "--out", f"udp:127.0.0.1:{port}",
                      controller=None)
    try:
        wait_started(proc, 120.0)
        client.wait_heartbeat(20.0)
        assert read(client, "WPNAV_SPEED").param_value == pytest.approx(10.5)
        assert read(client, "FS_GCS_TIMEOUT").param_value == pytest.approx(3.0)
    finally:
        client.close()
        rc, out, err = stop_sitl(proc)
    assert rc == 0, err


def _px4_persona_reads(path, names) -> tuple[dict, int, str]:
    """Start ``python -m sitl --persona px4 --params path`` and read ``names`` over MAVLink:
    ``({name: PARAM_VALUE}, returncode, stderr)``."""
    port = free_udp_port()
    client = Client(port)
    proc = start_sitl("--persona", "px4", "--params", path, "--no-logs", "--speedup", "2",
                      "--out", f"udp:127.0.0.1:{port}", controller=None)
    try:
        wait_started(proc, 120.0)
        client.wait_heartbeat(20.0)
        got = {n: read(client, n) for n in names}
    finally:
        client.close()
        rc, out, err = stop_sitl(proc)
    return got, rc, err


def test_a_params_file_applies_after_the_px4_personas_defaults(tmp_path):
    """``--persona px4 --params FILE``: the file's values win over PX4's defaults, the others stay PX4's."""
    path = tmp_path / "px4.parm"
    path.write_text("FS_GCS_ACTION 3\nFENCE_ENABLE 0\n")
    read_back, rc, err = _px4_persona_reads(path, ("NAV_DLL_ACT", "GF_ACTION", "NAV_RCL_ACT", "COM_DL_LOSS_T"))
    assert rc == 0, err
    got = {n: _bytewise(m) for n, m in read_back.items()}
    assert got == {"NAV_DLL_ACT": 1, "GF_ACTION": 0, "NAV_RCL_ACT": 2, "COM_DL_LOSS_T": 10}     # 1 Hold, 0 None


def test_a_qgroundcontrol_save_with_px4_names_loads_at_start(tmp_path):
    """``--persona px4 --params FILE`` with a QGroundControl save of a PX4 vehicle (PX4's names, tab-separated
    columns, parameters we do not model): PX4's names set the parameters behind them, read back over MAVLink
    as PX4 encodes them (INT32 bytewise); the names not modelled are one warning on stderr."""
    path = tmp_path / "px4_vehicle.params"
    path.write_text("# Onboard parameters for Vehicle 1\n#\n# Stack: PX4 Pro\n# Vehicle: Multi-Rotor\n"
                    "# Version: 1.14.3 dev\n#\n# Vehicle-Id Component-Id Name Value Type\n"
                    "1\t1\tCOM_DL_LOSS_T\t6\t6\n1\t1\tEKF2_GPS_CHECK\t245\t6\n1\t1\tGF_ACTION\t5\t6\n"
                    "1\t1\tGF_MAX_VER_DIST\t120\t9\n1\t1\tMAV_SYS_ID\t1\t6\n1\t1\tMPC_XY_CRUISE\t11.5\t9\n"
                    "1\t1\tNAV_ACC_RAD\t2\t9\n1\t1\tNAV_DLL_ACT\t2\t6\n1\t1\tSYS_AUTOSTART\t4001\t6\n")
    read_back, rc, err = _px4_persona_reads(
        path, ("COM_DL_LOSS_T", "GF_ACTION", "GF_MAX_VER_DIST", "MPC_XY_CRUISE", "NAV_ACC_RAD", "NAV_DLL_ACT",
               "FS_GCS_ACTION", "FENCE_ACTION", "FENCE_ALT_MAX", "FENCE_TYPE", "WPNAV_SPEED"))
    assert rc == 0, err
    assert all(m is not None for m in read_back.values()), read_back
    got = {n: (m.param_type, _bytewise(m)) for n, m in read_back.items()}
    I, F = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32
    assert got == {"COM_DL_LOSS_T": (I, 6), "GF_ACTION": (I, 5), "GF_MAX_VER_DIST": (F, 120.0),
                   "MPC_XY_CRUISE": (F, 11.5), "NAV_ACC_RAD": (F, 2.0), "NAV_DLL_ACT": (I, 2),
                   "FS_GCS_ACTION": (I, 1), "FENCE_ACTION": (I, 2), "FENCE_ALT_MAX": (F, 120.0),
                   "FENCE_TYPE": (I, 12 | 1), "WPNAV_SPEED": (F, 11.5)}     # Return; Land; PX4's fence + the ceiling
    warnings = [ln for ln in err.splitlines() if ln.startswith("warning: --params:")]
    assert warnings == [f"warning: --params: {path}: skipped 3 PX4 parameters the emulator does not model "
                        f"(EKF2_GPS_CHECK, MAV_SYS_ID, SYS_AUTOSTART)"], err
