"""The autopilot's tunable parameters, by their ground-station names (the one table).

Each entry maps an ArduPilot-style upper-case name (at most 16 characters, the
MAVLink ``param_id`` size) to a field of :class:`autopilot.config.AutopilotParams`,
with its allowed range, its MAVLink type (``REAL32`` or ``INT32``) and a
description.  ``SYSID_THISMAV`` has no field: it belongs to the MAVLink face and
is read-only.  The autopilot core validates and applies values against this
table (:meth:`autopilot.core.Autopilot.set_parameter`); the MAVLink face only
translates the parameter protocol.  No pymavlink here.

Parameter files are text, one parameter a line: ``NAME VALUE`` or ``NAME,VALUE`` (ArduPilot
``.parm``, MAVProxy, Mission Planner) or QGroundControl's ``VEHICLE COMPONENT NAME VALUE TYPE``;
``#`` starts a comment (:func:`read_entries`).

A second table, :data:`SIM_PARAMS`, holds the simulation's sensor-fault parameters by ArduPilot
SITL's ``SIM_*`` names (docs/sensors.md): not the autopilot's (a parameter file may not set them),
they are written through :class:`SimParameters` to the fault state the host hands the autopilot.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

__all__ = ["ParamDef", "PARAMS", "BY_NAME", "SIM_PARAMS", "SIM_BY_NAME", "SYSID_NAME", "ParamRefused", "SimParameters",
           "definition", "check_value", "apply_values", "values_of", "read_file", "read_entries", "FileEntry",
           "whole_number_refusal", "write_file"]

REAL32, INT32 = "REAL32", "INT32"
SYSID_NAME = "SYSID_THISMAV"


@dataclass(frozen=True)
class ParamDef:
    name: str               #: ground-station name (<= 16 characters)
    field: str | None       #: AutopilotParams field (None: owned by the MAVLink face)
    lo: float | None        #: None: the field's ``in_range`` check in autopilot.config (one home for limits)
    hi: float | None
    type: str               #: REAL32 or INT32
    description: str
    readonly: bool = False


def _with_field_bounds(d: ParamDef) -> ParamDef:
    """Fill ``lo``/``hi`` from the AutopilotParams field's ``in_range`` check."""
    if d.lo is not None:
        return d
    from autopilot.config import AutopilotParams
    f = {f.name: f for f in dataclasses.fields(AutopilotParams)}[d.field]
    lo, hi = f.metadata["check"].bounds
    return dataclasses.replace(d, lo=lo, hi=hi)


#: the table, in the order of the parameter indices
PARAMS: tuple[ParamDef, ...] = (
    ParamDef("AIRSPEED_MAX", "max_airspeed_mps", None, None, REAL32,
             "envelope profile: the largest airspeed a head wind raises the cruise to, m/s"),
    ParamDef("ATT_REF_LIM", "attitude_ref_limit_deg", None, None, REAL32,
             "largest step of the attitude reference from the current attitude, deg"),
    ParamDef("BATT_CRT_PCT", "batt_crt_pct", None, None, REAL32,
             "battery critical below this state of charge, percent (0 disables)"),
    ParamDef("BATT_FS_CRT_ACT", "batt_fs_crt_act", None, None, INT32,
             "action on critical battery: 0 none, 1 RTL, 2 land, 3 hold"),
    ParamDef("BATT_FS_LOW_ACT", "batt_fs_low_act", None, None, INT32,
             "action on low battery: 0 none, 1 RTL, 2 land, 3 hold"),
    ParamDef("BATT_LOW_PCT", "batt_low_pct", None, None, REAL32,
             "battery low below this state of charge, percent (0 disables); no arming below it"),
    ParamDef("BATT_LOW_TIMER", "batt_low_timer_s", None, None, REAL32,
             "state of charge below a level this long triggers its action, s"),
    ParamDef("FENCE_ACTION", "fence_action", None, None, INT32,
             "action on a fence breach: 0 report only, 1 RTL (or land), 2 land, 3 RTL, 4 hold, 5 land, "
             "6/7 guided to the return point"),
    ParamDef("FENCE_ALT_MAX", "fence_alt_max_m", None, None, REAL32, "fence ceiling, m above home"),
    ParamDef("FENCE_ALT_MIN", "fence_alt_min_m", None, None, REAL32,
             "fence floor, m above home (0 none; counts once climbed above it)"),
    ParamDef("FENCE_AUTOENABLE", "fence_autoenable", None, None, INT32,
             "fence auto-enable: 0 off, 1 after take-off until landing, 2 as 1 but landing drops the floor "
             "only, 3 while armed"),
    ParamDef("FENCE_ENABLE", "fence_enable", None, None, INT32, "geofence: 0 off, 1 enforced"),
    ParamDef("FENCE_MARGIN", "fence_margin_m", None, None, REAL32,
             "targets must lie at least this far inside the fence, m"),
    ParamDef("FENCE_RADIUS", "fence_radius_m", None, None, REAL32,
             "radius of the circle about home (FENCE_TYPE bit 2), m"),
    ParamDef("FENCE_RET_ALT", "fence_ret_alt_m", None, None, REAL32,
             "altitude of the guided breach action's return point, m above home (0: mid floor-ceiling)"),
    ParamDef("FENCE_RET_RALLY", "fence_ret_rally", None, None, INT32,
             "guided breach action: 0 to the fence return point, 1 to the nearest rally point"),
    ParamDef("FENCE_TYPE", "fence_type", None, None, INT32,
             "fence limits enforced (bits): 1 ceiling, 2 circle about home, 4 uploaded zones, 8 floor"),
    ParamDef("FS_DR_ENABLE", "fs_dr_enable", None, None, INT32,
             "flying on the estimate: action after FS_DR_TIMEOUT of dead reckoning (no GPS): 0 none, 1 land"),
    ParamDef("FS_DR_TIMEOUT", "fs_dr_timeout_s", None, None, REAL32,
             "dead reckoning (no GPS position) allowed this long before FS_DR_ENABLE's action, s"),
    ParamDef("FS_EKF_ACTION", "fs_ekf_action", None, None, INT32,
             "estimator failsafe (test ratios over FS_EKF_THRESH for 1 s): 0 report only, 1 land"),
    ParamDef("FS_EKF_THRESH", "fs_ekf_thresh", None, None, REAL32,
             "estimator failsafe threshold of the test-ratio figures (0 disables the check)"),
    ParamDef("FS_GCS_ACTION", "fs_gcs_action", None, None, INT32,
             "action on loss of GCS heartbeat: 0 none, 1 RTL, 2 land, 3 hold"),
    ParamDef("FS_GCS_TIMEOUT", "fs_gcs_timeout_s", None, None, REAL32,
             "GCS heartbeat missing this long (sim s) triggers the GCS failsafe"),
    ParamDef("FS_LONG_ACTN", "rc_fs_long_act", None, None, INT32,
             "RC failsafe, long event (still in a manual mode): 0/1 RTL, 2 land"),
    ParamDef("FS_LONG_TIMEOUT", "rc_fs_long_s", None, None, REAL32,
             "manual input missing this long (s) is the RC failsafe's long event"),
    ParamDef("FS_SHORT_ACTN", "rc_fs_short_act", None, None, INT32,
             "RC failsafe, short event in QHOVER/QLOITER/LOITER: 3 disabled, otherwise land (QLAND)"),
    ParamDef("FS_SHORT_TIMEOUT", "rc_fs_short_s", None, None, REAL32,
             "manual input missing this long (s) is the RC failsafe's short event"),
    ParamDef("FS_SP_ACTION", "fs_sp_action", None, None, INT32,
             "action when a GUIDED/offboard setpoint stream stops: 0 none, 1 RTL, 2 land, 3 hold"),
    ParamDef("FS_SP_TIMEOUT", "fs_sp_timeout_s", None, None, REAL32,
             "a setpoint stream missing this long (sim s) triggers the setpoint failsafe"),
    ParamDef("GUID_ALIGN_DEG", "align_heading_deg", None, None, REAL32,
             "envelope profile: a leg from hover more than this off the heading faces its target first, deg"),
    ParamDef("GUID_ATT_LIM", "envelope_attitude_limit_deg", None, None, REAL32,
             "envelope profile: largest step of the attitude reference from the current attitude, deg"),
    ParamDef("GUID_DEP_LEAD", "departure_lead_mps", None, None, REAL32,
             "envelope profile: departing, the reference speed leads the airspeed by at most this, m/s"),
    ParamDef("GUID_HWIND_GAIN", "headwind_speed_gain", None, None, REAL32,
             "envelope profile: cruising on the wing, the airspeed rises by this times the head wind (0 never)"),
    ParamDef("GUID_BANK_MAX", "max_bank_deg", None, None, REAL32,
             "envelope profile: bank the turns on the wing are planned with, deg"),
    ParamDef("GUID_WING_ALT", "wing_min_alt_m", None, None, REAL32,
             "envelope profile: forward legs are flown on the wing at least this high above home, m"),
    ParamDef("GUID_HOLD_ITIME", "hold_integral_time_s", None, None, REAL32,
             "envelope profile: hovering within 3 m of its point, the integral time of the position error, s"),
    ParamDef("GUID_HOVER_LEG", "hover_leg_max_m", None, None, REAL32,
             "envelope profile: a leg at most this long is always flown hovering, whatever the leg-time model finds (longer down a tail wind; 0: the model alone decides), m"),
    ParamDef("GUID_LEG_MODE", "leg_choice", None, None, INT32,
             "envelope profile: legs from a hover flown 0 hovered or on the wing, whichever the leg-time model finds faster; 1 all hovered; 2 all on the wing"),
    ParamDef("GUID_PROFILE", "guidance_profile", None, None, INT32,
             "how legs are flown: 0 envelope (stop, face, straight legs, braked arrival), 1 thesis rules"),
    ParamDef("GUID_SPAN_WIND", "span_wind_mps", None, None, REAL32,
             "envelope profile: hovering in a wind stronger than this, turn the span into it (a tail-sitter), m/s (0 never)"),
    ParamDef("GUID_WVANE_WIND", "weathervane_wind_mps", None, None, REAL32,
             "envelope profile: hovering in a wind stronger than this, face into it, m/s (0 never)"),
    ParamDef("Q_ACCEL", "acceleration_mps2", None, None, REAL32, "rate of change of the reference speed, m/s/s"),
    ParamDef("Q_LAND_SPEED", "descent_rate_mps", None, None, REAL32, "landing descent rate, m/s"),
    ParamDef("Q_LOIT_SPEED", "pilot_speed_mps", None, None, REAL32,
             "manual input: horizontal speed at full roll/pitch stick (QHOVER, LOITER), m/s"),
    ParamDef("Q_TRANS_DIST", "transition_distance_m", None, None, REAL32,
             "farther than this from the target: transition to forward flight, m"),
    ParamDef("Q_VELZ_MAX", "pilot_climb_mps", None, None, REAL32,
             "manual input: climb rate at full throttle (QHOVER, LOITER), m/s"),
    ParamDef("Q_VELZ_MAX_DN", "pilot_descent_mps", None, None, REAL32,
             "manual input: descent rate at zero throttle (QHOVER, LOITER), m/s"),
    ParamDef("Q_WP_SPEED", "axial_max_speed_mps", None, None, REAL32, "largest speed in axial flight, m/s"),
    ParamDef("Q_WP_SPEED_UP", "climb_rate_mps", None, None, REAL32, "take-off climb rate, m/s"),
    ParamDef("SYSID_THISMAV", None, 1, 255, INT32, "MAVLink system id (read-only; --sysid)", readonly=True),
    ParamDef("TGT_MIN_ALT", "target_min_alt_m", None, None, REAL32,
             "lowest target altitude accepted (landing excepted) and RTL altitude floor, m above home"),
    ParamDef("THR_FAILSAFE", "rc_fs_enable", None, None, INT32,
             "RC failsafe (manual input lost while it flies): 0 off, 1 on, 2 reported only"),
    ParamDef("TKOFF_ALT", "takeoff_altitude_m", None, None, REAL32,
             "take-off altitude of the TAKEOFF mode, m above home"),
    ParamDef("TURN_RATE_MAX", "max_turn_rate_degps", None, None, REAL32,
             "turn rate of the heading reference in forward flight, deg/s"),
    ParamDef("WP_RADIUS", "acceptance_radius_m", None, None, REAL32, "a target is reached within this distance, m"),
    ParamDef("WPNAV_SPEED", "max_speed_mps", None, None, REAL32, "largest commanded (cruise) speed, m/s"),
)
PARAMS = tuple(_with_field_bounds(d) for d in PARAMS)
BY_NAME = {p.name: p for p in PARAMS}
assert all(len(p.name) <= 16 for p in PARAMS)

#: the simulation's sensor-fault parameters, by ArduPilot SITL's SIM_* names (docs/sensors.md): not
#: the autopilot's own; their ``field`` is the :class:`sitl.sensors.faults.SensorFaults` attribute
#: they set. They are listed (both personas) when the host hands the autopilot the sensors' fault
#: state (``python -m sitl --sensors modelled``), see :class:`SimParameters`.
SIM_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("SIM_ACC1_BIAS_X", "accel_bias_x_mps2", -50.0, 50.0, REAL32, "accelerometer bias added, body x, m/s/s"),
    ParamDef("SIM_ACC1_BIAS_Y", "accel_bias_y_mps2", -50.0, 50.0, REAL32, "accelerometer bias added, body y, m/s/s"),
    ParamDef("SIM_ACC1_BIAS_Z", "accel_bias_z_mps2", -50.0, 50.0, REAL32, "accelerometer bias added, body z, m/s/s"),
    ParamDef("SIM_ACCEL1_FAIL", "accel_fail", 0, 1, INT32, "1: the IMU's readings stuck at their last value"),
    ParamDef("SIM_ARSPD_FAIL", "arspd_fail", 0, 1, INT32, "1: the airspeed sensor reads SIM_ARSPD_FAILP"),
    ParamDef("SIM_ARSPD_FAILP", "arspd_fail_pressure_Pa", -10000.0, 10000.0, REAL32,
             "differential pressure a failed airspeed sensor reads, Pa (0: a blocked pitot)"),
    ParamDef("SIM_BARO_DISABLE", "baro_disable", 0, 1, INT32, "1: the barometer gives no new readings"),
    ParamDef("SIM_BARO_FREEZE", "baro_freeze", 0, 1, INT32, "1: the barometer reads what it read when frozen"),
    ParamDef("SIM_GPS_DISABLE", "gps_disable", 0, 1, INT32, "1: the GPS has no fix (no satellites)"),
    ParamDef("SIM_GPS_GLITCH_X", "gps_glitch_lat_deg", -1.0, 1.0, REAL32,
             "GPS glitch: latitude offset, deg (as ArduPilot; 1e-5 deg is 1.1 m)"),
    ParamDef("SIM_GPS_GLITCH_Y", "gps_glitch_lon_deg", -1.0, 1.0, REAL32, "GPS glitch: longitude offset, deg"),
    ParamDef("SIM_GPS_GLITCH_Z", "gps_glitch_alt_m", -1000.0, 1000.0, REAL32, "GPS glitch: altitude offset (up), m"),
    ParamDef("SIM_GPS_NOISE", "gps_noise_m", 0.0, 100.0, REAL32,
             "extra white GPS position noise, one sigma per axis, m"),
    ParamDef("SIM_GYR1_BIAS_X", "gyro_bias_x_radps", -10.0, 10.0, REAL32, "gyroscope bias added, body x, rad/s"),
    ParamDef("SIM_GYR1_BIAS_Y", "gyro_bias_y_radps", -10.0, 10.0, REAL32, "gyroscope bias added, body y, rad/s"),
    ParamDef("SIM_GYR1_BIAS_Z", "gyro_bias_z_radps", -10.0, 10.0, REAL32, "gyroscope bias added, body z, rad/s"),
    ParamDef("SIM_MAG1_FAIL", "mag_fail", 0, 1, INT32, "1: the magnetometer gives no new readings"),
)
SIM_BY_NAME = {p.name: p for p in SIM_PARAMS}
assert all(len(p.name) <= 16 for p in SIM_PARAMS) and not set(SIM_BY_NAME) & set(BY_NAME)


def definition(name: str) -> ParamDef | None:
    """The table entry of ``name``, the autopilot's or a SIM_* one (None: unknown)."""
    return BY_NAME.get(name) or SIM_BY_NAME.get(name)


class ParamRefused(ValueError):
    """A parameter value that cannot be set; the message says why."""


def check_value(name: str, value) -> tuple[ParamDef, float]:
    """The definition and the value to store (INT32 rounded), or :class:`ParamRefused`."""
    d = definition(str(name))
    if d is None:
        raise ParamRefused(f"unknown parameter {name}")
    if d.readonly:
        raise ParamRefused(f"{d.name} is read-only")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParamRefused(f"{d.name}: {value!r} is not a number") from None
    if not math.isfinite(v):
        raise ParamRefused(f"{d.name}: value must be finite")
    if d.type == INT32:
        v = float(round(v))
    if not d.lo <= v <= d.hi:
        raise ParamRefused(f"{d.name} {v:g} outside {d.lo:g}..{d.hi:g}")
    return d, (int(v) if d.type == INT32 else v)


def values_of(params) -> dict:
    """name -> value of every table entry that has a field in ``params``."""
    return {d.name: getattr(params, d.field) for d in PARAMS if d.field is not None}


def apply_values(params, changes: dict):
    """A new AutopilotParams with ``changes`` (name -> value) applied and re-validated; ParamRefused if not."""
    kw = {}
    for name, value in changes.items():
        d, v = check_value(name, value)
        if d.name in SIM_BY_NAME:
            raise ParamRefused(f"{d.name} is a simulation parameter: set it on the running emulator")
        kw[d.field] = v
    new = dataclasses.replace(params, **kw)
    for f in dataclasses.fields(new):
        chk = f.metadata.get("check")
        if chk is not None and f.name in kw:
            why = chk(getattr(new, f.name))
            if why:
                raise ParamRefused(f"{f.name}: expected {why}")
    why = new.validate()
    if why:
        raise ParamRefused(f"{why[0]}: expected {why[1]}")
    return new


#: MAV_PARAM_TYPE numbers of a QGroundControl ``.params`` line: 1..8 the integers (UINT8 .. INT64), 9
#: REAL32, 10 REAL64
PARAM_FILE_TYPES = range(1, 11)


@dataclass(frozen=True)
class FileEntry:
    """One parameter line of a parameter file."""
    name: str                   #: upper-case
    value: float
    line: int                   #: 1-based line number
    component: int | None = None    #: a QGroundControl line's component id (None: a NAME VALUE line)


def read_entries(path) -> list[FileEntry]:
    """The parameter lines of a file, in file order; ValueError ``path:line: why``.

    Three line formats are read, in any mix: ``NAME VALUE`` (MAVProxy's ``param save``, ArduPilot
    ``.parm``), ``NAME,VALUE`` (Mission Planner's ``.param``) and QGroundControl's ``.params``,
    ``VEHICLE COMPONENT NAME VALUE TYPE`` separated by tabs or spaces (the vehicle's system id, the
    component id, the MAV_PARAM_TYPE number). ``#`` starts a comment; blank lines are skipped.
    """
    from sitl.cli import InputError, read_limited
    path = Path(path)
    try:
        text = read_limited(path).decode("utf-8-sig")
    except InputError as exc:        # a device (/dev/zero), a folder, a huge file: refused, not read
        raise ValueError(f"cannot read parameter file {path}: {exc}") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file") from None
    out = []
    for k, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        component = None
        if len(parts) == 5:                         # QGroundControl: VEHICLE COMPONENT NAME VALUE TYPE
            ids = []
            for what, text_ in (("vehicle id", parts[0]), ("component id", parts[1]), ("type", parts[4])):
                try:
                    ids.append(int(text_))
                except ValueError:
                    raise ValueError(f"{path}:{k}: {parts[2]}: {what} {text_!r} is not a whole number (expected "
                                     f"QGroundControl's VEHICLE COMPONENT NAME VALUE TYPE)") from None
            if ids[2] not in PARAM_FILE_TYPES:
                raise ValueError(f"{path}:{k}: {parts[2]}: type {ids[2]} is not a MAV_PARAM_TYPE (expected 1..10: "
                                 f"6 INT32, 9 REAL32)")
            component = ids[1]
            parts = parts[2:4]
        if len(parts) != 2:
            raise ValueError(f"{path}:{k}: expected NAME VALUE, NAME,VALUE or QGroundControl's VEHICLE COMPONENT "
                             f"NAME VALUE TYPE, got {line!r}")
        name = parts[0].upper()
        if len(name) > 16 or not all(ch.isalnum() or ch in "_.-" for ch in name):
            raise ValueError(f"{path}:{k}: {parts[0]!r} is not a parameter name (expected at most 16 letters, "
                             f"digits and underscores)")
        try:
            value = float(parts[1])
        except ValueError:
            raise ValueError(f"{path}:{k}: {parts[0]}: {parts[1]!r} is not a number") from None
        out.append(FileEntry(name, value, k, component))
    return out


def read_file(path) -> list[tuple[str, float, int]]:
    """``(name, value, line number)`` entries of a parameter file (:func:`read_entries`); ValueError
    ``path:line: why``."""
    return [(e.name, e.value, e.line) for e in read_entries(path)]


def whole_number_refusal(name: str, value: float) -> str:
    """Why ``value`` cannot be an INT32 parameter's (a finite fraction), else ""."""
    if math.isfinite(value) and value != math.floor(value):
        return f"{name} {value:g} is not a whole number"
    return ""


def write_file(path, values: dict):
    """Write ``name -> value`` as a ``NAME VALUE`` file (sorted by name, like ArduPilot)."""
    lines = ["# hybrid-VTOL autopilot parameters (NAME VALUE)"]
    for name in sorted(values):
        v = values[name]
        d = BY_NAME.get(name)
        lines.append(f"{name} {int(v)}" if d is not None and d.type == INT32 else f"{name} {float(v)!r}")
    Path(path).write_text("\n".join(lines) + "\n")


class SimParameters:
    """The SIM_* parameters written through the fault state the host hands the autopilot.

    ``sink`` is any object with the :data:`SIM_PARAMS` fields as settable attributes (the sensors'
    :class:`sitl.sensors.faults.SensorFaults`; the autopilot does not import it: the host hands it
    over, :meth:`autopilot.embedded.EmbeddedAutopilot.attach_sensor_faults`). Values are checked as
    every parameter is (finite, in range, INT32 whole) before they reach it.
    """

    def __init__(self, sink):
        self.sink = sink

    def parameters(self) -> dict:
        """name -> value of every SIM_* parameter, as the sink holds it."""
        out = {}
        for d in SIM_PARAMS:
            v = getattr(self.sink, d.field)
            out[d.name] = int(v) if d.type == INT32 else float(v)
        return out

    def set_parameter(self, name: str, value):
        """Check and write one SIM_* parameter; the autopilot's CommandResult (refused: the reason)."""
        from autopilot.api import CommandResult
        try:
            d, v = check_value(name, value)
        except ParamRefused as exc:
            return CommandResult(False, str(exc), denied=True)
        if d.name not in SIM_BY_NAME:
            return CommandResult(False, f"{d.name} is not a simulation parameter", denied=True)
        setattr(self.sink, d.field, v)
        return CommandResult(True)
