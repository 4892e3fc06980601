"""Parameter files for ``python -m sitl --params FILE``: the formats read, each persona's names mapped
through its PARAM_SET translation, the refusals (file, line, key, what was expected; nothing applied),
the summary of what is skipped, and the round trip of a file saved over MAVLink (no subprocess)."""
from __future__ import annotations

import struct

import pytest

from autopilot import parameters as P
from autopilot.mavlink.persona import ARDUPILOT_PARAM_GROUPS, PX4_PARAM_GROUPS, param_group
from tests.integration.conftest import real_autopilot_factory
from tests.integration.mav_helpers import mavlink, vehicle


@pytest.fixture(scope="module")
def quad():
    return vehicle("hybrid_quadrotor")


def embedded(quad, persona):
    """An EmbeddedAutopilot with the real core and ``persona`` (no sockets: the face is not opened)."""
    from autopilot.embedded import EmbeddedAutopilot
    from sitl.loop import SitlConfig
    Autopilot = real_autopilot_factory()
    cfg = SitlConfig(vehicle="hybrid_quadrotor", outs=(), options=(("persona", persona),))
    return EmbeddedAutopilot(quad, cfg, autopilot=Autopilot(quad, home_ned_m=(0.0, 0.0, 0.0)))


def write(tmp_path, text, name="vehicle.params"):
    path = tmp_path / name
    path.write_text(text)
    return path


# ---------------------------------------------------------------------- the formats
def test_the_three_formats_comments_and_blank_lines(tmp_path):
    path = write(tmp_path, "\ufeff# Onboard parameters for Vehicle 1\n#\n# Stack: PX4 Pro\n"
                           "# Vehicle-Id Component-Id Name Value Type\n"
                           "1\t1\tMPC_XY_CRUISE\t9.5\t9\n"
                           "1\t1\tNAV_DLL_ACT\t2\t6\n"
                           "\n"
                           "WPNAV_SPEED      10.000000\n"           # MAVProxy's param save
                           "FS_GCS_TIMEOUT,4   # Mission Planner's .param, a trailing comment\n"
                           "1 100 CAM_CAP_FBACK 0 6\n")             # QGroundControl's columns, spaces
    got = P.read_entries(path)
    assert [(e.name, e.value, e.line, e.component) for e in got] == [
        ("MPC_XY_CRUISE", 9.5, 5, 1), ("NAV_DLL_ACT", 2.0, 6, 1), ("WPNAV_SPEED", 10.0, 8, None),
        ("FS_GCS_TIMEOUT", 4.0, 9, None), ("CAM_CAP_FBACK", 0.0, 10, 100)]
    assert P.read_file(path)[0] == ("MPC_XY_CRUISE", 9.5, 5)          # the core's reader: the same lines


@pytest.mark.parametrize("text, message", [
    ("WPNAV_SPEED 8\nWPNAV_SPEED 8 9\n", r"vehicle\.params:2: expected NAME VALUE, NAME,VALUE or QGroundControl's"),
    ("1\t1\tWPNAV_SPEED\t8\n", r":1: expected NAME VALUE"),
    ("WPNAV_SPEED fast\n", r":1: WPNAV_SPEED: 'fast' is not a number"),
    ("1\tone\tWPNAV_SPEED\t8\t9\n", r":1: WPNAV_SPEED: component id 'one' is not a whole number \(expected QGroundControl's"),
    ("1\t1\tWPNAV_SPEED\t8\t12\n", r":1: WPNAV_SPEED: type 12 is not a MAV_PARAM_TYPE \(expected 1\.\.10"),
    ("A_NAME_OF_MORE_THAN_16 1\n", r":1: 'A_NAME_OF_MORE_THAN_16' is not a parameter name \(expected at most 16"),
])
def test_malformed_lines_name_the_file_and_line(tmp_path, text, message):
    with pytest.raises(ValueError, match=message):
        P.read_entries(write(tmp_path, text))


def test_groups():
    assert [param_group(n) for n in ("RC3_MIN", "EKF2_GPS_CHECK", "SERVO1_FUNCTION", "FLTMODE1", "Q_ENABLE")] == \
        ["RC", "EKF", "SERVO", "FLTMODE", "Q"]
    assert {"MPC", "NAV", "COM", "GF", "EKF", "VT"} <= PX4_PARAM_GROUPS
    assert {"Q", "ARSPD", "SERVO", "FENCE", "WP", "EK"} <= ARDUPILOT_PARAM_GROUPS
    assert "FENCE" not in PX4_PARAM_GROUPS and "MPC" not in ARDUPILOT_PARAM_GROUPS


# ---------------------------------------------------------------------- each persona's names
def test_px4_names_set_what_their_param_sets_set(quad, tmp_path):
    e = embedded(quad, "px4")
    path = write(tmp_path, "# QGroundControl save of a PX4 vehicle\n"
                           "1\t1\tMPC_XY_CRUISE\t11\t9\n1\t1\tNAV_DLL_ACT\t3\t6\n1\t1\tCOM_DL_LOSS_T\t7\t6\n"
                           "1\t1\tGF_ACTION\t3\t6\n1\t1\tGF_MAX_HOR_DIST\t150\t9\n1\t1\tNAV_RCL_ACT\t3\t6\n"
                           "1\t1\tCOM_RC_LOSS_T\t1.5\t9\n1\t1\tMIS_TAKEOFF_ALT\t12\t9\n"
                           "1\t1\tEKF2_GPS_CHECK\t245\t6\n1\t1\tMPC_XY_VEL_MAX\t12\t9\n1\t1\tRC1_MIN\t1000\t9\n"
                           "1\t1\tSYS_AUTOSTART\t4001\t6\n1\t1\tVT_TYPE\t2\t6\n1\t1\tMAV_SYS_ID\t1\t6\n"
                           "1\t154\tGMB_MODE\t1\t6\n"
                           "1\t1\tQ_TRANS_DIST\t25\t9\n")           # ours, in either persona
    warnings = e.load_parameters(path)
    p = e.autopilot.p
    assert p.max_speed_mps == 11.0 and p.fs_gcs_action == 2 and p.fs_gcs_timeout_s == 7.0     # Land
    assert p.fence_enable == 1 and p.fence_action == 1                                         # Return
    assert p.fence_radius_m == 150.0 and p.fence_type & 2
    assert p.rc_fs_enable == 1 and p.rc_fs_short_act == 0                                      # Land
    assert p.rc_fs_short_s == 1.5 and p.rc_fs_long_s == 1.5 and p.takeoff_altitude_m == 12.0
    assert p.transition_distance_m == 25.0
    assert warnings == [f"{path}: skipped 6 PX4 parameters the emulator does not model (EKF2_GPS_CHECK, "
                        f"MPC_XY_VEL_MAX, RC1_MIN, SYS_AUTOSTART, VT_TYPE and 1 more) and 1 parameter of other "
                        f"components (component 154)"]


def test_ardupilot_names_load_and_unmodelled_ones_are_summed_up(quad, tmp_path):
    e = embedded(quad, "ardupilot")
    path = write(tmp_path, "ARSPD_TYPE,0\nWPNAV_SPEED,9\nSERVO1_FUNCTION,33\nQ_ENABLE,1\nFS_GCS_ACTION,2\n"
                           "SYSID_THISMAV,7\n", name="plane.parm")
    assert e.load_parameters(path) == [f"{path}: skipped 3 ArduPilot parameters the emulator does not model "
                                       f"(ARSPD_TYPE, SERVO1_FUNCTION, Q_ENABLE)"]
    assert e.autopilot.p.max_speed_mps == 9.0 and e.autopilot.p.fs_gcs_action == 2
    assert e.load_parameters(write(tmp_path, "WPNAV_SPEED 8\n", name="ours.parm")) == []


def test_later_lines_win_as_one_param_set_a_line(quad, tmp_path):
    e = embedded(quad, "px4")
    e.load_parameters(write(tmp_path, "FS_GCS_ACTION 1\nNAV_DLL_ACT 1\nWPNAV_SPEED 9\nMPC_XY_CRUISE 10\n"))
    assert e.autopilot.p.fs_gcs_action == 3 and e.autopilot.p.max_speed_mps == 10.0       # Hold


# ---------------------------------------------------------------------- refusals: nothing applied
@pytest.mark.parametrize("persona, text, message", [
    ("px4", "WPNAV_SPEED 9\nBOGUS_THING 1\n",
     ":2: unknown parameter BOGUS_THING: expected one of ours or a PX4 parameter"),
    ("ardupilot", "WPNAV_SPEED 9\nBOGUS_THING 1\n",
     ":2: unknown parameter BOGUS_THING: expected one of ours or an ArduPilot parameter"),
    ("ardupilot", "WPNAV_SPEED 9\n1\t1\tNAV_DLL_ACT\t1\t6\n",
     ":2: NAV_DLL_ACT is PX4's name (the px4 persona's, --persona px4); the ardupilot persona takes ours: FS_GCS_ACTION"),
    ("ardupilot", "MPC_XY_CRUISE 9\n",
     ":1: MPC_XY_CRUISE is PX4's name (the px4 persona's, --persona px4); the ardupilot persona takes ours: WPNAV_SPEED"),
    ("ardupilot", "WPNAV_SPEED 9\nEKF2_GPS_CHECK 245\n",
     ":2: EKF2_GPS_CHECK is not an ArduPilot parameter but PX4's (its group EKF_); the ardupilot persona takes ours"),
    ("px4", "WPNAV_SPEED 9\nQ_ENABLE 1\n",
     ":2: Q_ENABLE is not a PX4 parameter but ArduPilot's (its group Q_); the px4 persona takes ours and PX4's "
     "names (an ArduPilot file loads with --persona ardupilot)"),
    ("px4", "WPNAV_SPEED 9\n1\t1\tMPC_XY_CRUISE\t900\t9\n", ":2: MPC_XY_CRUISE: WPNAV_SPEED 900 outside 1..40"),
    ("ardupilot", "WPNAV_SPEED 900\n", ":1: WPNAV_SPEED 900 outside 1..40"),
    ("px4", "WPNAV_SPEED 9\nNAV_DLL_ACT 5\n", ":2: NAV_DLL_ACT 5 not available (0 disabled, 1 hold, 2 return, 3 land"),
    ("px4", "NAV_DLL_ACT 1.5\n", ":1: NAV_DLL_ACT 1.5 is not a valid value"),
    ("px4", "GF_MAX_HOR_DIST -5\n", ":1: GF_MAX_HOR_DIST: FENCE_RADIUS: -5 m must be >= 0"),
    ("ardupilot", "WPNAV_SPEED 9\nFS_GCS_ACTION 2.5\n", ":2: FS_GCS_ACTION 2.5 is not a whole number (an INT32 parameter)"),
    ("ardupilot", "WPNAV_SPEED nan\n", ":1: WPNAV_SPEED: value must be finite"),
    ("px4", "WPNAV_SPEED 9\nCOM_DL_LOSS_T x\n", ":2: COM_DL_LOSS_T: 'x' is not a number"),
    ("px4", "WPNAV_SPEED 9\nSIM_GPS_DISABLE 3\n", ":2: SIM_GPS_DISABLE 3 outside 0..1"),
])
def test_refusals_name_file_line_key_and_change_nothing(quad, tmp_path, persona, text, message):
    e = embedded(quad, persona)
    before = e.autopilot.p
    path = write(tmp_path, text)
    with pytest.raises(ValueError) as exc:
        e.load_parameters(path)
    assert str(exc.value).startswith(str(path) + ":") and message in str(exc.value), str(exc.value)
    assert e.autopilot.p == before and e.pending_sim_parameters == {}


# ---------------------------------------------------------------------- the round trip
def _decoded(m) -> float:
    """A PX4 PARAM_VALUE's value (INT32 bytewise)."""
    if m.param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
    return m.param_value


def _f32(x) -> bytes:
    return struct.pack("<f", float(x))


def test_a_file_saved_over_mavlink_in_qgroundcontrols_format_loads_back_unchanged(make_rig, quad, tmp_path):
    """The PX4 persona's whole list fetched over MAVLink, written as QGroundControl writes it, loads into a
    fresh emulator to the same values; also from a state PX4's views do not read back exactly (FENCE_ACTION 6
    reads as Hold, THR_FAILSAFE 0 as Return)."""
    Autopilot = real_autopilot_factory()
    r = make_rig(autopilot=Autopilot(quad), persona="px4", speedup=2.0)
    c = r.client
    for name, value, is_int in [("FENCE_ACTION", 6, True), ("THR_FAILSAFE", 0, True), ("FS_GCS_TIMEOUT", 2.5, False),
                                ("TURN_RATE_MAX", 11.3, False), ("MPC_XY_CRUISE", 9.7, False)]:
        raw = struct.unpack("<f", struct.pack("<i", value))[0] if is_int else value
        c.m.mav.param_set_send(1, 1, name.encode(), raw, mavlink.MAV_PARAM_TYPE_INT32 if is_int
                               else mavlink.MAV_PARAM_TYPE_REAL32)
        assert c.wait("PARAM_VALUE", 2.0, lambda m, n=name: m.param_id == n) is not None, name
    n = len(r.face._param_values())
    got = c.param_list(n, timeout=10.0)
    assert len(got) == n
    lines = ["# Onboard parameters for Vehicle 1", "#", "# Stack: PX4 Pro", "# Vehicle-Id Component-Id Name Value Type"]
    for name in sorted(got):
        m = got[name]
        v = _decoded(m)
        text = str(int(v)) if m.param_type == mavlink.MAV_PARAM_TYPE_INT32 else repr(v)
        lines.append(f"1\t1\t{name}\t{text}\t{m.param_type}")
    path = write(tmp_path, "\n".join(lines) + "\n", name="saved.params")
    fresh = embedded(quad, "px4")
    assert fresh.autopilot.p.fence_action != 6
    assert fresh.load_parameters(path) == []
    again = fresh.face._param_values()
    assert set(again) == set(got)
    assert {k: _f32(v) for k, v in again.items()} == {k: _f32(_decoded(m)) for k, m in got.items()}
    assert fresh.autopilot.p.fence_action == 6 and fresh.autopilot.p.rc_fs_enable == 0


#: parameters of real vehicles' saves (PX4's from its parameter definitions, ArduPlane's from its
#: parameter documentation) that the emulator does not model: skipped with the warning, never refused
PX4_SAVE = ("ASPD_BETA_GATE", "AVC_X_P", "BAT1_N_CELLS", "CAL_ACC0_ID", "CA_AIRFRAME", "CBRK_USB_CHK", "COM_ARM_WO_GPS",
            "EKF2_AID_MASK", "FW_AIRSPD_TRIM", "GPS_1_CONFIG", "IMU_GYRO_CUTOFF", "LNDMC_Z_VEL_MAX", "MAV_0_CONFIG",
            "MC_ROLLRATE_P", "MPC_XY_VEL_MAX", "NAV_LOITER_RAD", "PWM_MAIN_FUNC1", "RC1_MIN", "RC_MAP_ROLL",
            "RTL_RETURN_ALT", "SDLOG_MODE", "SENS_BOARD_ROT", "SER_TEL1_BAUD", "SYS_AUTOSTART", "TC_A_ENABLE",
            "UAVCAN_ENABLE", "UXRCE_DDS_CFG", "VT_TYPE", "NPFG_PERIOD", "GF_ALTMODE", "MIS_TAKEOFF_REQ")
ARDUPLANE_SAVE = ("AHRS_EKF_TYPE", "ARMING_CHECK", "ARSPD_TYPE", "BATT_MONITOR", "BRD_SAFETYENABLE", "COMPASS_USE",
                  "EK3_ENABLE", "FENCE_TOTAL", "FLTMODE1", "INS_GYRO_FILTER", "LOG_BITMASK", "Q_ENABLE", "Q_FRAME_CLASS",
                  "RC1_MIN", "RCMAP_ROLL", "RLL2SRV_TCONST", "SERIAL1_BAUD", "SERVO1_FUNCTION", "SR0_POSITION",
                  "STALL_PREVENTION", "TECS_CLMB_MAX", "TKOFF_THR_MAX", "WP_LOITER_RAD", "FORMAT_VERSION")


@pytest.mark.parametrize("persona, names", [("px4", PX4_SAVE), ("ardupilot", ARDUPLANE_SAVE)])
def test_a_real_vehicles_save_is_summed_up_not_refused(quad, tmp_path, persona, names):
    e = embedded(quad, persona)
    before = e.autopilot.p
    path = write(tmp_path, "".join(f"1\t1\t{n}\t1\t6\n" for n in names))
    warnings = e.load_parameters(path)
    assert len(warnings) == 1 and f"skipped {len(names)} " in warnings[0], warnings
    assert e.autopilot.p == before
