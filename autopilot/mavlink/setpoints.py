"""Setpoints: SET_POSITION_TARGET_LOCAL_NED and SET_POSITION_TARGET_GLOBAL_INT.

``SET_POSITION_TARGET_LOCAL_NED`` (frames ``LOCAL_NED`` = relative to home,
``LOCAL_OFFSET_NED`` = relative to the vehicle, and for velocities only
``BODY_NED``, ``BODY_OFFSET_NED``, ``BODY_FRD`` = forward/right/down of the
vehicle's heading) and ``SET_POSITION_TARGET_GLOBAL_INT`` (``GLOBAL(_INT)`` =
AMSL, ``GLOBAL_RELATIVE_ALT(_INT)`` = above home, ``GLOBAL_TERRAIN_ALT(_INT)`` =
above the ground, which is flat at home altitude) are honoured in GUIDED mode
only (like ArduPilot; Offboard in the PX4 persona).  type_mask:

* position bits -> ``goto`` (an ignored axis keeps the current target's, or else
  the vehicle's, coordinate); with a non-zero velocity too -> ``set_velocity``
  with the position (the velocity fed forward from it, hovering; a position
  farther than the core's ``FEED_FORWARD_MAX_M`` is a goto);
* position all ignored, velocity used -> ``set_velocity`` (ignored components 0);
* yaw / yaw rate used -> the hover heading (with a position: ``set_heading``
  after the goto; yaw wins when both are used); NaN means unused (as PX4);
* only yaw or yaw rate -> ``set_velocity`` of zero with it (hover here, turn);
* acceleration/force are always ignored.

Values that are not finite are refused.  Setpoints addressed to another system
id are ignored; refusals are reported by STATUSTEXT (at most once a second per
kind of reason, whatever the numbers in it: a 10 Hz stream of targets below
TGT_MIN_ALT gives one a second) and the setpoint is not flown (the vehicle keeps
its target).
"""
from __future__ import annotations

import math
import re

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.api import Mode
from autopilot.guidance import wing_heading
from autopilot.mavlink.wire import ACCEPTED, _FRAMES_AMSL, _FRAMES_REL, _finite

_DIGITS = re.compile(r"[-+]?\d+(\.\d*)?")   # numbers in a reason: one warning key per kind

_TM_POS = 0b000000000111

_TM_VEL = 0b000000111000

_TM_YAW, _TM_YAW_RATE = 1 << 10, 1 << 11

#: frames whose velocity is forward/right/down of the vehicle's heading (no positions in them)
_FRAMES_BODY = (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD)


class SetpointsMixin:
    """The face's setpoint handlers and the setpoint-stream failsafe."""

    def _setpoint_allowed(self, what: str) -> bool:
        """Setpoints are flown in GUIDED (ArduPilot persona) or Offboard (PX4 persona)."""
        st = self.status
        if st is None or st.mode != Mode.GUIDED:
            if not self.persona.px4:
                self._warn_once_per_s(f"{what} ignored: not in GUIDED")
            return False
        if self.persona.px4 and not self.persona.is_offboard(st.mode):
            return False          # PX4: setpoints stream before Offboard is entered; kept, not flown
        return True

    def _setpoint_goto(self, what: str, ned, yaw=None, yaw_rate=None):
        """A position setpoint (and its hover heading, if any): see :meth:`_setpoint_fly`."""
        calls = [("goto", (float(ned[0]), float(ned[1]), float(ned[2]), None))]
        if yaw is not None or yaw_rate is not None:
            calls.append(("set_heading", (yaw, yaw_rate)))
        self._setpoint_fly(what, calls)

    def _setpoint_fly(self, what: str, calls):
        """A setpoint, as autopilot calls ``[(method, args), ...]`` (the first one's result counts):
        flown when allowed, else kept (PX4: for entering Offboard)."""
        now = self._now()
        gap = now - self._sp_last_wall
        self._sp_run = self._sp_run + 1 if gap < 1.0 else 1
        self._sp_last_wall, self._sp_last_us = now, self.t_us
        if not self._setpoint_allowed(what):
            self._sp_pending = (tuple(calls), now)
            return
        res = self._setpoint_calls(calls)
        # three setpoints less than a second apart make a stream, whose loss is a failsafe (refused
        # ones are not flown: they make none)
        self._sp_stream = self._sp_stream or (self._sp_run >= 3 and res[0] == ACCEPTED)
        self._setpoint_result(what, res)

    def _setpoint_calls(self, calls):
        """Make a setpoint's autopilot calls; the later ones only if the first is accepted."""
        res = self._call(calls[0][0], *calls[0][1])
        if res[0] == ACCEPTED:
            for method, args in calls[1:]:
                more = self._call(method, *args)
                if more[0] != ACCEPTED:
                    return more
        return res

    def _setpoint_yaw(self, what: str, m, mask):
        """``(ok, yaw, yaw_rate)`` of a setpoint (None: unused; NaN means unused, as PX4); a
        value that is otherwise not finite refuses the setpoint."""
        out = []
        for bit, v in ((_TM_YAW, m.yaw), (_TM_YAW_RATE, m.yaw_rate)):
            v = None if mask & bit or (isinstance(v, float) and math.isnan(v)) else float(v)
            if v is not None and not math.isfinite(v):
                self._warn_once_per_s(f"{what}: yaw not finite")
                return False, None, None
            out.append(v)
        if out[0] is not None:
            out[1] = None                  # a heading and a rate: the heading is flown
        return True, out[0], out[1]

    def _setpoint_velocity(self, what: str, vel, yaw, yaw_rate, ned=None, body=False):
        """A velocity setpoint (NED, or forward/right/down of the heading if ``body``); with a
        position ``ned`` the velocity is fed forward from it, unless it is all zero (a goto)."""
        if not _finite(*[v for v in vel if v is not None]):
            self._warn_once_per_s(f"{what}: velocity not finite")
            return
        vn, ve, vd = [0.0 if v is None else float(v) for v in vel]
        if body:
            psi = wing_heading(self.truth.quaternion) if self.truth is not None else 0.0
            c, s_ = math.cos(psi), math.sin(psi)
            vn, ve = c * vn - s_ * ve, s_ * vn + c * ve
        if ned is not None and vn == ve == vd == 0.0:
            self._setpoint_goto(what, ned, yaw, yaw_rate)
            return
        args = (vn, ve, vd, yaw, yaw_rate) + (() if ned is None else (tuple(float(v) for v in ned),))
        self._setpoint_fly(what, [("set_velocity", args)])

    def _end_setpoint_stream(self):
        """The ground station took control by a command: the stream being watched, if any, is over."""
        self._sp_stream = False
        self._sp_run = 0

    def _check_setpoint_stream(self):
        """FS_SP_TIMEOUT s of sim time (and as much wall time, at most 1.5 s) without a setpoint
        ends a stream being flown: the core's ``setpoint_stream_lost`` acts (FS_SP_ACTION)."""
        st = self.status
        if not self._sp_stream:
            return
        if st is None or st.mode != Mode.GUIDED or (self.persona.px4 and not self.persona.is_offboard(st.mode)):
            self._sp_stream = False        # left GUIDED/Offboard: no stream to lose
            return
        timeout = float(getattr(getattr(self.ap, "p", None), "fs_sp_timeout_s", 1.0))
        if self.t_us - (self._sp_last_us or 0) < timeout * 1e6:
            return
        if self._now() - self._sp_last_wall < min(timeout, self.GCS_MIN_WALL_GAP_S):
            return
        self._sp_stream = False
        self._sp_run = 0
        self._failsafe_call("setpoint_stream_lost")

    def _setpoint_result(self, what: str, result):
        code, reason = result
        if code != ACCEPTED:
            # one a second per kind of refusal: a stream of targets that differ only in their numbers
            # (a slowly moving target below TGT_MIN_ALT) must not flood the link
            self._warn_once_per_s(f"{what}: {reason}", key=f"{what}: {_DIGITS.sub('#', str(reason))}")
        elif self.truth is not None:
            self._refresh_status()

    def _current_target(self):
        st = self.status
        if st is not None and st.target_ned_m is not None:
            t = st.target_ned_m
            return float(t[0]), float(t[1]), float(t[2])
        return self._current_ned()

    def _on_setpoint_local(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        what = "local setpoint"
        frame, mask = m.coordinate_frame, m.type_mask
        body = frame in _FRAMES_BODY
        if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED) and not body:
            self._warn_once_per_s(f"{what}: frame {frame} not supported")
            return
        if not self.persona.px4 and not self._setpoint_allowed(what):
            return
        pos = [None if mask & (1 << i) else v for i, v in enumerate((m.x, m.y, m.z))]
        vel = [None if mask & (8 << i) else v for i, v in enumerate((m.vx, m.vy, m.vz))]
        ok, yaw, yaw_rate = self._setpoint_yaw(what, m, mask)
        if not ok:
            return
        if any(v is not None for v in pos):
            if body:
                self._warn_once_per_s(f"{what}: frame {frame} not supported for a position (velocity only)")
                return
            if not _finite(*[v for v in pos if v is not None]):
                self._warn_once_per_s(f"{what}: position not finite")
                return
            if frame == mavlink.MAV_FRAME_LOCAL_NED:
                base = self._current_target()
                ned = [base[i] if pos[i] is None else float(pos[i]) for i in range(3)]
            else:
                cur = self._current_ned()
                ned = [cur[i] + (0.0 if pos[i] is None else float(pos[i])) for i in range(3)]
            if any(v is not None for v in vel):
                self._setpoint_velocity(what, vel, yaw, yaw_rate, ned)
            else:
                self._setpoint_goto(what, ned, yaw, yaw_rate)
        elif any(v is not None for v in vel) or yaw is not None or yaw_rate is not None:
            self._setpoint_velocity(what, vel, yaw, yaw_rate, body=body)
        else:
            self._warn_once_per_s(f"{what}: no position, velocity, yaw or yaw rate used")

    def _on_setpoint_global(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        what = "global setpoint"
        frame, mask = m.coordinate_frame, m.type_mask
        if frame not in _FRAMES_AMSL + _FRAMES_REL:
            self._warn_once_per_s(f"{what}: frame {frame} not supported")
            return
        if not self.persona.px4 and not self._setpoint_allowed(what):
            return
        vel = [None if mask & (8 << i) else v for i, v in enumerate((m.vx, m.vy, m.vz))]
        ok, yaw, yaw_rate = self._setpoint_yaw(what, m, mask)
        if not ok:
            return
        if mask & _TM_POS != _TM_POS:
            base = self._current_target()
            n, e, d = base
            lat_used, lon_used, alt_used = not mask & 1, not mask & 2, not mask & 4
            if lat_used or lon_used:
                blat, blon, _ = self.geo.to_geodetic(n, e, d)
                lat = m.lat_int * 1e-7 if lat_used else blat
                lon = m.lon_int * 1e-7 if lon_used else blon
                if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                    self._warn_once_per_s(f"{what}: lat/lon out of range")
                    return
                n, e, _ = self.geo.to_ned(lat, lon, self.home[2])
            if alt_used:
                if not _finite(m.alt):
                    self._warn_once_per_s(f"{what}: altitude not finite")
                    return
                d = self.home[2] - float(m.alt) if frame in _FRAMES_AMSL else -float(m.alt)
            if mask & _TM_VEL != _TM_VEL:
                self._setpoint_velocity(what, vel, yaw, yaw_rate, (n, e, d))
            else:
                self._setpoint_goto(what, (n, e, d), yaw, yaw_rate)
        elif mask & _TM_VEL != _TM_VEL or yaw is not None or yaw_rate is not None:
            self._setpoint_velocity(what, vel, yaw, yaw_rate)
        else:
            self._warn_once_per_s(f"{what}: no position, velocity, yaw or yaw rate used")
