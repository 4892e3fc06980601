"""Autopilot personas: how the MAVLink face names its modes to a ground station.

One set of mode numbers cannot satisfy every client: pymavlink, MAVProxy and
QGroundControl name ArduPilot's ``custom_mode`` numbers when the HEARTBEAT says
``MAV_AUTOPILOT_ARDUPILOTMEGA``; MAVSDK drives PX4 and expects PX4's encoding
(``custom_mode = main_mode << 16 | sub_mode << 24``, HEARTBEAT autopilot
``MAV_AUTOPILOT_PX4``, flight modes set by ``MAV_CMD_DO_SET_MODE`` with the main
mode in param2 and the sub mode in param3).  ``--persona`` chooses:

``ardupilot`` (default)
    ArduPlane's numbers (:class:`autopilot.api.Mode` is numbered so); mission item 0
    is home.  Use with pymavlink/mavutil, MAVProxy, QGroundControl (as ArduPilot).
``px4``
    PX4's modes: Hold (AUTO_LOITER), Position (POSCTL), Altitude (ALTCTL), Takeoff, Mission,
    Return, Land and Offboard; every mission item is flown (no home item).  Use with MAVSDK
    (and QGroundControl as PX4).

How PX4 modes map onto the autopilot core's modes:

========================  ==========================================================
PX4 mode                  core
========================  ==========================================================
AUTO_LOITER (Hold)        GUIDED: holds, and DO_REPOSITION moves the hold point (as PX4)
POSCTL (Position)         QHOVER: holds where it is; a joystick (manual input) moves it
ALTCTL (Altitude)         QHOVER, flown as Position: the height held, the sticks move it horizontally,
                          and centred sticks hold the position too (PX4's Altitude drifts with the wind)
AUTO_TAKEOFF / VTOL_TO    TAKEOFF
AUTO_MISSION              AUTO
AUTO_RTL                  RTL
AUTO_LAND                 QLAND
OFFBOARD                  GUIDED flown by the setpoint stream (entering it needs one)
========================  ==========================================================

PX4 clients' parameter names MIS_TAKEOFF_ALT, MPC_XY_CRUISE, NAV_ACC_RAD and COM_OF_LOSS_T read and
set TKOFF_ALT, WPNAV_SPEED, WP_RADIUS and FS_SP_TIMEOUT (answered under the name asked for); a
NAV_TAKEOFF without an altitude climbs to TKOFF_ALT, as PX4 to MIS_TAKEOFF_ALT.  PX4's geofence
and failsafe parameters GF_ACTION, GF_MAX_HOR_DIST, GF_MAX_VER_DIST, GF_SOURCE, COM_RC_LOSS_T,
NAV_RCL_ACT, COM_DL_LOSS_T and NAV_DLL_ACT are views (:class:`ParamView`): each reads from and writes
to our FENCE_*, FS_* and THR_FAILSAFE parameters with PX4's value meanings and type
(``PX4_PARAM_VIEWS``; docs/parameters.md). They and the aliases are in the PX4 persona's parameter
list after ours, and the failsafe and geofence ones start at PX4's defaults (``PX4_PARAM_DEFAULTS``).
A PARAM_SET and a ``--params`` file line translate them alike (:meth:`Persona.param_changes`); a file's
names of the persona's autopilot that we do not model are told from names of no autopilot or of the
other one by their group (:func:`param_group`, ``PX4_PARAM_GROUPS``, ``ARDUPILOT_PARAM_GROUPS``).

The face remembers the PX4 mode a client asked for and shows it while the core
stays in the mode it maps to (Hold and Offboard are both GUIDED in the core);
otherwise the core's mode is shown through the table above.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.api import Mode

__all__ = ["Persona", "PERSONAS", "persona", "px4_custom_mode", "PX4", "ParamView", "PX4_PARAM_VIEWS",
           "PX4_PARAM_ALIASES", "PX4_PARAM_DEFAULTS", "PX4_PARAM_GROUPS", "ARDUPILOT_PARAM_GROUPS", "param_group"]


class PX4:
    """PX4's main and sub mode numbers (px4_custom_mode.h)."""
    MANUAL, ALTCTL, POSCTL, AUTO, ACRO, OFFBOARD, STABILIZED = 1, 2, 3, 4, 5, 6, 7
    READY, TAKEOFF, LOITER, MISSION, RTL, LAND, RTGS, FOLLOW, PRECLAND, VTOL_TAKEOFF = range(1, 11)


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (int(main) << 16) | (int(sub) << 24)


#: (main, sub) -> core mode, for the PX4 modes we fly
_PX4_TO_CORE = {
    (PX4.AUTO, PX4.LOITER): Mode.GUIDED,
    (PX4.POSCTL, 0): Mode.QHOVER,
    (PX4.ALTCTL, 0): Mode.QHOVER,
    (PX4.AUTO, PX4.TAKEOFF): Mode.TAKEOFF,
    (PX4.AUTO, PX4.VTOL_TAKEOFF): Mode.TAKEOFF,
    (PX4.AUTO, PX4.MISSION): Mode.AUTO,
    (PX4.AUTO, PX4.RTL): Mode.RTL,
    (PX4.AUTO, PX4.LAND): Mode.QLAND,
    (PX4.OFFBOARD, 0): Mode.GUIDED,
}
#: core mode -> the PX4 mode shown when no client request says otherwise
_CORE_TO_PX4 = {
    Mode.GUIDED: (PX4.AUTO, PX4.LOITER), Mode.LOITER: (PX4.AUTO, PX4.LOITER), Mode.QHOVER: (PX4.AUTO, PX4.LOITER),
    Mode.QLOITER: (PX4.AUTO, PX4.LOITER),
    Mode.TAKEOFF: (PX4.AUTO, PX4.TAKEOFF), Mode.AUTO: (PX4.AUTO, PX4.MISSION), Mode.RTL: (PX4.AUTO, PX4.RTL),
    Mode.QLAND: (PX4.AUTO, PX4.LAND),
}
_PX4_NAMES = {(PX4.AUTO, PX4.LOITER): "Hold", (PX4.POSCTL, 0): "Position", (PX4.ALTCTL, 0): "Altitude",
              (PX4.AUTO, PX4.TAKEOFF): "Takeoff",
              (PX4.AUTO, PX4.VTOL_TAKEOFF): "VTOL takeoff", (PX4.AUTO, PX4.MISSION): "Mission",
              (PX4.AUTO, PX4.RTL): "Return", (PX4.AUTO, PX4.LAND): "Land", (PX4.OFFBOARD, 0): "Offboard"}


@dataclass
class Persona:
    """Mode numbering and protocol details of one autopilot family (see the module notes)."""
    name: str
    autopilot: int                 #: HEARTBEAT autopilot field
    home_item: bool                #: mission item 0 is home
    #: the PX4 (main, sub) a client last asked for, and the core mode it was mapped to
    shown: tuple | None = None
    #: other names clients use for our parameters (PX4's, as MAVSDK's Action plugin reads them)
    param_aliases: dict = field(default_factory=dict)
    #: the persona's parameters that are views of several of ours, with their own values (:class:`ParamView`)
    param_views: dict = field(default_factory=dict)
    #: the persona's own defaults, ``(name, value)`` by the persona's names, set when it starts
    param_defaults: tuple = ()
    #: the autopilot it stands for, as a user names it ("ArduPilot", "PX4")
    family: str = ""
    #: that autopilot's parameter groups (:func:`param_group`): its names we do not model
    param_groups: frozenset = frozenset()

    @property
    def px4(self) -> bool:
        return self.name == "px4"

    @property
    def param_bytewise(self) -> bool:
        """Integer parameters travel bytewise (the INT32 bits in the float field, as PX4), else as
        their float value (C cast, as ArduPilot)."""
        return self.px4

    @property
    def param_capability(self) -> int:
        """AUTOPILOT_VERSION capability bits of the parameter encoding (PX4 sets BYTEWISE; ArduPilot
        C_CAST and the older PARAM_FLOAT)."""
        if self.param_bytewise:
            return mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        return mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT

    @property
    def param_error(self) -> bool:
        """Refused PARAM_SETs and unknown names also get PARAM_ERROR (ArduPilot does; PX4 does not)."""
        return not self.px4

    def param_changes(self, name: str, value: float, vals: dict) -> dict:
        """The changes to our parameters (name -> value) that setting the persona's parameter ``name``
        (ours, an alias or a view) to ``value`` makes, given the values ``vals`` in force (ours and the
        persona's, by name): the one translation of a PARAM_SET and of a ``--params`` file line.
        ValueError, its message the reason, for a value the parameter cannot take."""
        view = self.param_views.get(name)
        if view is not None:
            if not math.isfinite(value) or (view.is_int and value != math.floor(value)):
                raise ValueError(f"{view.name} {value:g} is not a valid value")
            return dict(view.write(value, vals))
        return {self.param_aliases.get(name, name): value}

    def param_names(self) -> tuple:
        """The persona's own names for our parameters (aliases and views; the ArduPilot persona's are ours)."""
        return tuple(self.param_aliases) + tuple(self.param_views)

    def available_modes(self) -> list:
        """The modes a ground station can choose, for AVAILABLE_MODES: ``(standard_mode, custom_mode,
        properties, name)`` in index order (from 1); the name is empty for a standard mode."""
        table = _PX4_STANDARD if self.px4 else _AP_STANDARD
        out = []
        for key, std, props in table:
            custom = px4_custom_mode(*key) if self.px4 else int(key)
            name = "" if std else (_PX4_NAMES[key] if self.px4 else key.name)
            out.append((std, custom, props, name))
        return out

    def mav_type(self, tailsitter: bool) -> int:
        """HEARTBEAT type (see :func:`autopilot.mavlink.face.mav_type_for` for ArduPilot's choice)."""
        if tailsitter:
            return 20                                  # MAV_TYPE_VTOL_TAILSITTER_QUADROTOR
        return 22 if self.px4 else mavlink.MAV_TYPE_FIXED_WING   # PX4 calls a quadplane VTOL_FIXEDROTOR

    def custom_mode(self, mode: Mode) -> int:
        """HEARTBEAT custom_mode of the core's ``mode``."""
        if not self.px4:
            return int(mode)
        if self.shown is not None and self.shown[1] == mode:
            return px4_custom_mode(*self.shown[0])
        self.shown = None
        return px4_custom_mode(*_CORE_TO_PX4.get(mode, (PX4.AUTO, PX4.LOITER)))

    def is_offboard(self, mode: Mode) -> bool:
        return self.px4 and self.shown is not None and self.shown[0] == (PX4.OFFBOARD, 0) and self.shown[1] == mode

    def decode(self, main, sub=0):
        """The core mode asked for by (custom_mode) or (main, sub) -> (Mode or None, (main, sub) or None, why)."""
        if not self.px4:
            try:
                return Mode(int(main)), None, ""
            except ValueError:
                return None, None, f"unknown mode {int(main)}"
        key = (int(main), int(sub))
        if key[0] in (PX4.POSCTL, PX4.OFFBOARD, PX4.ALTCTL):
            key = (key[0], 0)
        mode = _PX4_TO_CORE.get(key)
        if mode is None:
            return None, None, (f"PX4 mode {key[0]}/{key[1]} not available (Manual, Acro and Stabilized are "
                                f"not flown; Position and Altitude take a joystick)")
        return mode, key, ""

    def decode_custom_mode(self, custom_mode: int):
        if not self.px4:
            return self.decode(custom_mode)
        return self.decode((int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF)

    def remember(self, key, mode: Mode):
        """A client's PX4 mode request was accepted: show it while the core stays in ``mode``."""
        if self.px4:
            self.shown = (key, mode) if key is not None else None

    def mode_name(self, mode: Mode) -> str:
        if not self.px4:
            return mode.name
        cm = self.custom_mode(mode)
        return _PX4_NAMES.get(((cm >> 16) & 0xFF, (cm >> 24) & 0xFF), mode.name)


# MAV_STANDARD_MODE and MAV_MODE_PROPERTY (development dialect of pymavlink 2.4)
_NON_STANDARD, _POSITION_HOLD, _ALTITUDE_HOLD, _SAFE_RECOVERY, _MISSION, _LAND, _TAKEOFF = 0, 1, 4, 5, 6, 7, 8
_ADVANCED = 1
#: the persona's selectable modes: (mode, MAV_STANDARD_MODE, MAV_MODE_PROPERTY bits)
_AP_STANDARD = ((Mode.QHOVER, _POSITION_HOLD, 0), (Mode.LOITER, _NON_STANDARD, 0), (Mode.GUIDED, _NON_STANDARD, 0),
                (Mode.AUTO, _MISSION, 0), (Mode.RTL, _SAFE_RECOVERY, 0), (Mode.TAKEOFF, _TAKEOFF, 0),
                (Mode.QLAND, _LAND, 0), (Mode.QLOITER, _NON_STANDARD, 0))
_PX4_STANDARD = (((PX4.POSCTL, 0), _POSITION_HOLD, 0), ((PX4.AUTO, PX4.LOITER), _NON_STANDARD, 0),
                 ((PX4.AUTO, PX4.MISSION), _MISSION, 0), ((PX4.AUTO, PX4.RTL), _SAFE_RECOVERY, 0),
                 ((PX4.AUTO, PX4.TAKEOFF), _TAKEOFF, 0), ((PX4.AUTO, PX4.VTOL_TAKEOFF), _NON_STANDARD, 0),
                 ((PX4.AUTO, PX4.LAND), _LAND, 0), ((PX4.OFFBOARD, 0), _NON_STANDARD, _ADVANCED),
                 ((PX4.ALTCTL, 0), _ALTITUDE_HOLD, 0))

PERSONAS = ("ardupilot", "px4")


@dataclass(frozen=True)
class ParamView:
    """A persona's parameter that is not one of ours but a view of some of them, with its own values.

    Attributes
    ----------
    name : str
        The persona's name (PX4's GF_ACTION ...).
    is_int : bool
        INT32 (else REAL32).
    read : callable
        ``read(values)`` -> its value, from ours (name -> value).
    write : callable
        ``write(value, values)`` -> the changes to ours (name -> value); ValueError (its message the
        reason) for a value it cannot take.
    """
    name: str
    is_int: bool
    read: object
    write: object


def _bit(vals, bit) -> bool:
    return bool(int(vals["FENCE_TYPE"]) & bit)


def _gf_action_read(v):
    if not v["FENCE_ENABLE"] and not v["FENCE_AUTOENABLE"]:
        return 0                                     # None: no geofence
    return {0: 1, 1: 3, 2: 5, 3: 3, 4: 2, 5: 5, 6: 2, 7: 2}[int(v["FENCE_ACTION"])]


def _gf_action_write(x, v):
    x = int(x)
    if x == 0:
        return {"FENCE_ENABLE": 0}
    act = {1: 0, 2: 4, 3: 1, 5: 2}.get(x)
    if act is None:
        raise ValueError(f"GF_ACTION {x} not available (0 none, 1 warning, 2 hold, 3 return, 5 land; "
                         f"no flight termination)")
    return {"FENCE_ENABLE": 1, "FENCE_ACTION": act}


def _gf_dist(bit, limit):
    def read(v):
        return float(v[limit]) if _bit(v, bit) else 0.0

    def write(x, v):
        t = int(v["FENCE_TYPE"])
        if float(x) == 0.0:
            return {"FENCE_TYPE": t & ~bit}
        if float(x) < 0.0:
            raise ValueError(f"{limit}: {x:g} m must be >= 0")
        return {limit: float(x), "FENCE_TYPE": t | bit}
    return read, write


def _gf_source_write(x, v):
    if int(x) != 0:
        raise ValueError("GF_SOURCE 1 (GPS) not modelled: the fence checks the position the autopilot flies on")
    return {}


def _rcl_act_read(v):
    if int(v["THR_FAILSAFE"]) == 2:
        return 1                                     # Hold: reported, the vehicle holds where it is
    if int(v["FS_SHORT_ACTN"]) != 3 or int(v["FS_LONG_ACTN"]) == 2:
        return 3                                     # Land
    return 2                                         # Return


def _rcl_act_write(x, v):
    x = int(x)
    if x == 1:
        return {"THR_FAILSAFE": 2}
    if x == 2:
        return {"THR_FAILSAFE": 1, "FS_SHORT_ACTN": 3, "FS_LONG_ACTN": 1}
    if x == 3:
        return {"THR_FAILSAFE": 1, "FS_SHORT_ACTN": 0}
    raise ValueError(f"NAV_RCL_ACT {x} not available (1 hold, 2 return, 3 land; no termination or disarm)")


def _rc_loss_t_read(v):
    return float(v["FS_SHORT_TIMEOUT"] if int(v["FS_SHORT_ACTN"]) != 3 else v["FS_LONG_TIMEOUT"])


def _rc_loss_t_write(x, v):
    return {"FS_SHORT_TIMEOUT": float(x), "FS_LONG_TIMEOUT": float(x)}


#: PX4's NAV_DLL_ACT -> our FS_GCS_ACTION (0 none, 1 RTL, 2 land, 3 hold)
_DLL_TO_OURS = {0: 0, 1: 3, 2: 1, 3: 2}


def _dll_act_read(v):
    return {ours: px4 for px4, ours in _DLL_TO_OURS.items()}[int(v["FS_GCS_ACTION"])]


def _dll_act_write(x, v):
    act = _DLL_TO_OURS.get(int(x))
    if act is None:
        raise ValueError(f"NAV_DLL_ACT {int(x)} not available (0 disabled, 1 hold, 2 return, 3 land; "
                         f"no termination or disarm)")
    return {"FS_GCS_ACTION": act}


def _dl_loss_t_write(x, v):
    return {"FS_GCS_TIMEOUT": float(x)}


#: PX4's geofence, RC-loss and datalink-loss parameters, as views of ours (in the PX4 persona's list)
PX4_PARAM_VIEWS = {p.name: p for p in (
    ParamView("GF_ACTION", True, _gf_action_read, _gf_action_write),
    ParamView("GF_MAX_HOR_DIST", False, *_gf_dist(2, "FENCE_RADIUS")),
    ParamView("GF_MAX_VER_DIST", False, *_gf_dist(1, "FENCE_ALT_MAX")),
    ParamView("GF_SOURCE", True, lambda v: 0, _gf_source_write),
    ParamView("COM_RC_LOSS_T", False, _rc_loss_t_read, _rc_loss_t_write),
    ParamView("NAV_RCL_ACT", True, _rcl_act_read, _rcl_act_write),
    ParamView("COM_DL_LOSS_T", True, lambda v: int(round(float(v["FS_GCS_TIMEOUT"]))), _dl_loss_t_write),
    ParamView("NAV_DLL_ACT", True, _dll_act_read, _dll_act_write),
)}

#: PX4 parameter names read or set by PX4 clients -> ours (same units: m, m/s, s)
PX4_PARAM_ALIASES = {"MIS_TAKEOFF_ALT": "TKOFF_ALT", "MPC_XY_CRUISE": "WPNAV_SPEED", "NAV_ACC_RAD": "WP_RADIUS",
                     "COM_OF_LOSS_T": "FS_SP_TIMEOUT"}


#: PX4's defaults of the failsafe and geofence parameters the PX4 persona honours (PX4-Autopilot's
#: parameter definitions: src/modules/commander/commander_params.yaml for COM_RC_LOSS_T, NAV_RCL_ACT,
#: COM_DL_LOSS_T, NAV_DLL_ACT, COM_OF_LOSS_T; src/modules/navigator/geofence_params.yaml for GF_*),
#: set when the persona starts (a ``--params`` file applies after them). In this order: each view is
#: written on top of the previous ones. The aliases of the vehicle's tuning (MIS_TAKEOFF_ALT,
#: MPC_XY_CRUISE, NAV_ACC_RAD) keep the vehicle file's values, as a PX4 airframe file overrides them.
PX4_PARAM_DEFAULTS = (("GF_ACTION", 2), ("GF_MAX_HOR_DIST", 0.0), ("GF_MAX_VER_DIST", 0.0), ("GF_SOURCE", 0),
                      ("NAV_RCL_ACT", 2), ("COM_RC_LOSS_T", 0.5), ("NAV_DLL_ACT", 0), ("COM_DL_LOSS_T", 10),
                      ("COM_OF_LOSS_T", 1.0))


def param_group(name: str) -> str:
    """A parameter's group: its name up to the first underscore, without trailing digits (``RC3_MIN``
    -> ``RC``, ``EKF2_GPS_CHECK`` -> ``EKF``, ``SERVO1_FUNCTION`` -> ``SERVO``, ``FLTMODE1`` -> ``FLTMODE``)."""
    return re.sub(r"\d+$", "", str(name).upper().split("_", 1)[0])


#: PX4's parameter groups: the prefixes of PX4-Autopilot's parameter definitions (1.12 to 1.15; the
#: groups of QGroundControl's PX4 parameter metadata, with the later modules' CA_, UXRCE_, NPFG_ ...).
#: A name in one of them that the PX4 persona does not honour is a PX4 parameter the emulator does
#: not model
PX4_PARAM_GROUPS = frozenset("""
    ASPD ATT AVC BAT CA CAL CAM CANNODE CBRK COM CP CYPHAL DSHOT EKF ESC EV EXFW FD FLW FW GF GND GPS HTE
    ICE IMU INA ISBD LAUN LL40LS LND LNDFW LNDMC LPE LTEST MAN MAV MBE MC MIS MNT MOT MPC MXS NAV NPFG
    OSD PCF PLD PPS PWM RA RBCLW RC RD RM RO RPM RTL RV RWTO SDLOG SENS SEP SER SF SIH SIM SYS TC TEL
    TEST THR TRIG TRIM UAVCAN UCAN UUV UWB UXRCE VM VOXL VOXLPM VT WV
""".split())

#: ArduPilot's parameter groups (ArduPlane 3.x to 4.x with its QuadPlane: the vehicle's top-level
#: parameters and its libraries' prefixes, as ArduPilot's parameter documentation lists them)
ARDUPILOT_PARAM_GROUPS = frozenset("""
    ACRO ADSB AFS AHRS AIRSPEED ALT ARMING ARSPD AUTOTUNE AVD BARO BATT BCN BRD BTN CAM CAN CHUTE COMPASS
    CRASH CUST DEV DID DSPOIL EAHRS EFI EK ESC FBWB FENCE FFT FLAP FLIGHT FLOW FLTMODE FOLL FORMAT FRSKY
    FS GCS GEN GLIDE GND GPS GRIP GROUND GUIDED HOME ICE INITIAL INS KFF LAND LEVEL LGR LIM LOG MAN MIN
    MIS MIXING MNT MSP NAVL NET NMEA NTF OA ONESHOT OSD PLND PRX PTCH PTCH2SRV Q RALLY RC RCMAP RELAY RLL
    RLL2SRV RNGFND RPM RSSI RTL RUDD RUDDER SCALING SCHED SCR SERIAL SERVO SIM SOAR SR STAB STALL STAT
    STEER2SRV STICK SYSID TECS TELEM TEMP TERRAIN THR THROTTLE TKOFF TRIM TUNE USE VISO VTX WP YAW2SRV
""".split())


def persona(name: str) -> Persona:
    """A fresh persona by name (``ardupilot`` or ``px4``)."""
    if name == "ardupilot":
        return Persona("ardupilot", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, home_item=True, family="ArduPilot",
                       param_groups=ARDUPILOT_PARAM_GROUPS)
    if name == "px4":
        return Persona("px4", mavlink.MAV_AUTOPILOT_PX4, home_item=False, param_aliases=dict(PX4_PARAM_ALIASES),
                       param_views=dict(PX4_PARAM_VIEWS), param_defaults=PX4_PARAM_DEFAULTS, family="PX4",
                       param_groups=PX4_PARAM_GROUPS)
    raise ValueError(f"unknown persona {name!r} (choose from {', '.join(PERSONAS)})")
