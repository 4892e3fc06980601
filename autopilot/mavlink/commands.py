"""Commands: COMMAND_LONG / COMMAND_INT and SET_MODE, answered with COMMAND_ACK.

Each command is handled by a ``_cmd_*`` method that returns a MAV_RESULT (and optionally a reason
sent as STATUSTEXT); the autopilot's command methods are called through the face's ``_call``.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.api import Mode
from autopilot.mavlink.persona import PX4
from autopilot.mavlink.wire import (ACCEPTED, DENIED, FAILED, INT32_MAX, UINT16_MAX, UNSUPPORTED, _FRAMES_AMSL,
                                    _FRAMES_REL, _clamp_int, _finite)

#: COMPONENT_ARM_DISARM param2 that forces arming/disarming (ArduPilot's value)
FORCE_MAGIC = 21196


class CommandsMixin:
    """The face's command handlers."""

    def _current_ned(self):
        if self.truth is None:
            return 0.0, 0.0, 0.0
        p = self.truth.position_ned_m
        return float(p[0]), float(p[1]), float(p[2])

    def _ack(self, command: int, result: int, src, reason: str = "", label: str = ""):
        self.stats.acks[result] = self.stats.acks.get(result, 0) + 1
        # on the link the command came in on, to its sender (as ArduPilot answers on the command's channel)
        self._send(self.mav.command_ack_encode(_clamp_int(command, 0, UINT16_MAX), result, 0, 0, src[0], src[1]),
                   self._rx_from)
        if reason and result in (DENIED, FAILED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED):
            # ArduPilot's pre-arm failures go out as they are ("PreArm: GPS 1: Bad fix"): ground stations
            # (QGroundControl) recognise the prefix
            labelled = label and not reason.startswith("PreArm:")
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"{label}: {reason}" if labelled else reason)
        if self.truth is not None:
            self._refresh_status()

    def _on_command_long(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(m.command, params, None, False, (m.get_srcSystem(), m.get_srcComponent()))

    def _on_command_int(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)
        self._command(m.command, params, m.frame, True, (m.get_srcSystem(), m.get_srcComponent()))

    def _command(self, command, params, frame, is_int, src):
        self.stats.commands += 1
        handler = self._commands.get(command)
        label = _cmd_name(command)
        if handler is None:
            self._ack(command, UNSUPPORTED, src)
            return
        self._after_ack = []
        try:
            result, reason = handler(params, frame, is_int)
        except Exception as exc:
            self._internal_error(f"command {label}")
            result, reason = FAILED, f"internal error ({type(exc).__name__})"
        self._ack(command, result, src, reason, label)
        after, self._after_ack = self._after_ack, []
        for fn in after:          # answers that follow the ACK (requested messages)
            fn()

    def _on_set_mode(self, m):
        if m.target_system not in (0, self.sysid):
            self.stats.rx_other_target += 1
            return
        result, reason = self._set_mode(*self.persona.decode_custom_mode(m.custom_mode))
        # like ArduPilot: answered with a COMMAND_ACK whose command is the SET_MODE message id (11)
        self._ack(mavlink.MAVLINK_MSG_ID_SET_MODE, result, (m.get_srcSystem(), m.get_srcComponent()), reason,
                  "Set mode")

    def _set_mode(self, mode, key, why):
        """Switch the core to ``mode`` for the persona's mode ``key`` (see :mod:`autopilot.mavlink.persona`)."""
        if mode is None:
            return DENIED, why
        offboard = key == (PX4.OFFBOARD, 0)
        if offboard:
            pend = self._sp_pending
            if pend is None or self._now() - pend[1] > 1.0:
                return DENIED, "Offboard needs a setpoint stream first"
        res = self._call("set_mode", mode)
        if res[0] == ACCEPTED:
            self.persona.remember(key, mode)
            self._intended_custom_mode = self.persona.custom_mode(mode)
            self._end_setpoint_stream()     # a chosen mode ends a stream (Offboard starts a new one below)
            if offboard:
                self._sp_pending = None
                self._sp_run, self._sp_stream = 3, True
                res = self._setpoint_calls(pend[0])
        return res

    # ------------------------------------------------------------------ commands
    def _cmd_arm_disarm(self, p, frame, is_int):
        if not _finite(p[0]) or p[0] not in (0.0, 1.0):
            return DENIED, "param1 must be 1 (arm) or 0 (disarm)"
        force = _finite(p[1]) and int(p[1]) == FORCE_MAGIC
        return self._call("arm" if p[0] == 1.0 else "disarm", force)

    def _cmd_takeoff(self, p, frame, is_int):
        alt = p[6]
        if isinstance(alt, float) and math.isnan(alt):
            # PX4 takes off to MIS_TAKEOFF_ALT (our TKOFF_ALT); ArduPilot's NaN is --takeoff-alt
            p = getattr(self.ap, "p", None)
            if self.persona.px4 and p is not None and hasattr(p, "takeoff_altitude_m"):
                return self._call("takeoff", float(p.takeoff_altitude_m))
            return self._call("takeoff", self.default_takeoff_alt_m)
        if not _finite(alt):
            return DENIED, "altitude must be a finite number"
        if is_int:
            if frame in _FRAMES_AMSL:
                alt = alt - self.home[2]
            elif frame == mavlink.MAV_FRAME_LOCAL_NED:
                alt = -alt
            elif frame not in _FRAMES_REL + (mavlink.MAV_FRAME_MISSION,):
                return DENIED, f"frame {frame} not supported"
        return self._call("takeoff", float(alt))

    def _cmd_land(self, p, frame, is_int):
        res = self._call("land")
        if res[0] == ACCEPTED:
            lat, lon = p[4], p[5]
            given = (lat not in (0, INT32_MAX) and lon not in (0, INT32_MAX)) if is_int else \
                (_finite(lat, lon) and (lat != 0.0 or lon != 0.0))
            if given:
                self._warn_once_per_s("landing where it is: the landing position is ignored",
                                      mavlink.MAV_SEVERITY_NOTICE)
        return res

    def _cmd_rtl(self, p, frame, is_int):
        return self._call("return_to_launch")

    def _cmd_set_mode(self, p, frame, is_int):
        main, sub = p[1], p[2]
        if not _finite(main) or float(main) != int(main):
            return DENIED, f"mode {main} is not a mode number"
        sub = int(sub) if _finite(sub) and float(sub) == int(sub) else 0
        if self.persona.px4:
            return self._set_mode(*self.persona.decode(int(main), sub))
        return self._set_mode(*self.persona.decode(int(main)))

    def _cmd_set_mission_current(self, p, frame, is_int):
        return self.missions.set_current(p[0])

    def _cmd_mission_start(self, p, frame, is_int):
        first = p[0]
        if _finite(first) and first > 0:
            res = self.missions.set_current(first)
            if res[0] != ACCEPTED:
                return res
        return self._set_mode(Mode.AUTO, (PX4.AUTO, PX4.MISSION) if self.persona.px4 else None, "")

    def _cmd_reposition(self, p, frame, is_int):
        speed, flags = p[0], p[1]
        if _finite(speed) and speed > 0:
            spd = float(speed)
        elif (isinstance(speed, float) and math.isnan(speed)) or (_finite(speed) and speed in (-1.0, 0.0)):
            spd = None
        else:
            return DENIED, "ground speed must be > 0, or -1 for the default"
        change_mode = _finite(flags) and (int(flags) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
        mode = self.status.mode if self.status is not None else None
        if not change_mode and mode != Mode.GUIDED:
            return FAILED, "not in GUIDED (set param2 bit 0 to switch)"
        cur = self._current_ned()
        x, y, z = p[4], p[5], p[6]
        if is_int:
            lat = None if x == INT32_MAX else x * 1e-7
            lon = None if y == INT32_MAX else y * 1e-7
            fr = mavlink.MAV_FRAME_GLOBAL if frame is None else frame
        else:
            lat = None if isinstance(x, float) and math.isnan(x) else x
            lon = None if isinstance(y, float) and math.isnan(y) else y
            fr = mavlink.MAV_FRAME_GLOBAL          # COMMAND_LONG: altitude AMSL
        for v in (lat, lon):
            if v is not None and not _finite(v):
                return DENIED, "latitude/longitude must be finite"
        if (lat is None) != (lon is None):
            return DENIED, "give both latitude and longitude, or neither"
        if lat is not None and not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return DENIED, "latitude/longitude out of range"
        if isinstance(z, float) and math.isnan(z):
            down = cur[2]
        elif not _finite(z):
            return DENIED, "altitude must be finite"
        elif fr in _FRAMES_AMSL:
            down = self.home[2] - float(z)
        elif fr in _FRAMES_REL:
            down = -float(z)
        else:
            return DENIED, f"frame {fr} not supported"
        if lat is None:
            n, e = cur[0], cur[1]
        else:
            n, e, _ = self.geo.to_ned(lat, lon, self.home[2])
        res = self._call("goto", n, e, down, spd)
        if res[0] == ACCEPTED:
            self.persona.remember((PX4.AUTO, PX4.LOITER), Mode.GUIDED)     # PX4 flies a reposition in Hold
            self._end_setpoint_stream()     # a commanded goto replaces a setpoint stream: no loss to fail safe on
        return res

    def _cmd_transition(self, p, frame, is_int):
        state = p[0]
        if not _finite(state) or int(state) not in (mavlink.MAV_VTOL_STATE_MC, mavlink.MAV_VTOL_STATE_FW):
            return DENIED, "param1 must be 3 (MC) or 4 (FW)"
        return self._call("transition", int(state) == mavlink.MAV_VTOL_STATE_FW)

    def _cmd_change_speed(self, p, frame, is_int):
        kind, speed = p[0], p[1]
        if isinstance(speed, float) and math.isnan(speed) or (_finite(speed) and speed == -1.0):
            return ACCEPTED, ""          # -1 / NaN: no change
        if not _finite(kind) or int(kind) not in (0, 1):
            return DENIED, "only airspeed (0) and ground speed (1) can be set"
        if not _finite(speed):
            return DENIED, "speed must be finite"
        return self._call("set_speed", float(speed))

    def _cmd_fence_enable(self, p, frame, is_int):
        """DO_FENCE_ENABLE (MAVProxy's ``fence enable``): param1 1 / 0 sets FENCE_ENABLE (1 also gives
        the floor back); 2 disables the floor only, as ArduPilot (``set_fence_floor``)."""
        if not hasattr(self.ap, "set_fence"):
            return UNSUPPORTED, "no geofence"
        if not (_finite(p[0]) and p[0] in (0.0, 1.0, 2.0)):
            return DENIED, "param1 must be 0 (disable), 1 (enable) or 2 (disable the floor)"
        if p[0] == 2.0:
            return self._call("set_fence_floor", False)
        res = self._call("set_parameter", "FENCE_ENABLE", int(p[0]))
        if res[0] == ACCEPTED and p[0] == 1.0 and hasattr(self.ap, "set_fence_floor"):
            self._call("set_fence_floor", True)
        return res

    def _cmd_reboot(self, p, frame, is_int):
        """PREFLIGHT_REBOOT_SHUTDOWN: param1 1 reboots the autopilot (clearing a crash) and, in the
        SITL, puts the vehicle back at rest at home; anything else is UNSUPPORTED (as ArduPilot answers
        a param1 other than 1 or 3; there is no bootloader here).  FAILED while armed, as ArduPilot."""
        if not (_finite(p[0]) and p[0] == 1.0):
            return UNSUPPORTED, "only param1 1 (reboot the autopilot) is supported"
        reset = self.plant_reset
        res = self._call("reboot", reset is not None)
        if res[0] != ACCEPTED:
            return res
        if reset is not None:
            try:
                reset()
            except Exception:
                self._internal_error("plant reset")
        self._sp_stream, self._sp_pending, self._sp_run = False, None, 0
        return res


_SHORT = {mavlink.MAV_CMD_COMPONENT_ARM_DISARM: "Arm/disarm", mavlink.MAV_CMD_NAV_TAKEOFF: "Takeoff",
          mavlink.MAV_CMD_NAV_VTOL_TAKEOFF: "VTOL takeoff", mavlink.MAV_CMD_NAV_LAND: "Land",
          mavlink.MAV_CMD_NAV_VTOL_LAND: "VTOL land", mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: "RTL",
          mavlink.MAV_CMD_DO_SET_MODE: "Set mode", mavlink.MAV_CMD_DO_REPOSITION: "Reposition",
          mavlink.MAV_CMD_DO_VTOL_TRANSITION: "Transition", mavlink.MAV_CMD_DO_CHANGE_SPEED: "Speed",
          mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: "Interval", mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: "Interval",
          mavlink.MAV_CMD_REQUEST_MESSAGE: "Request", mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: "Request",
          mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: "Reboot", mavlink.MAV_CMD_GET_HOME_POSITION: "Home",
          mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: "Request", mavlink.MAV_CMD_DO_FENCE_ENABLE: "Fence"}


def _cmd_name(command: int) -> str:
    """A short label for STATUSTEXTs (they hold 50 characters)."""
    if command in _SHORT:
        return _SHORT[command]
    e = mavlink.enums.get("MAV_CMD", {}).get(command)
    name = e.name if e is not None else str(command)
    return name[len("MAV_CMD_"):] if name.startswith("MAV_CMD_") else name
