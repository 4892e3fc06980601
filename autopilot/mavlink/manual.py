"""Manual input: MANUAL_CONTROL and RC_CHANNELS_OVERRIDE as a virtual joystick, RC_CHANNELS back.

Both messages become the core's stick deflections (:meth:`autopilot.core.Autopilot.set_sticks`,
-1..1 from centre: roll right, pitch forward, throttle up, yaw right), flown in QHOVER and LOITER
while hovering.  The PX4 persona passes them on in Position only (its Hold, which a take-off ends
in, ignores them, as PX4's does).  Each axis a packet sets is fresh for the core's
``STICK_TIMEOUT_S`` (1 s of sim time) and, at a speed-up, for ``STICK_WALL_S`` of wall time (the
face sets it again every tick meanwhile: a joystick sends at its wall-clock rate); then it reads
centred.

``MANUAL_CONTROL`` (``target`` must be this system id, as ArduPilot has it)
    ``x`` pitch (forward 1000, back -1000), ``y`` roll (right 1000), ``r`` yaw (right 1000),
    each -1000..1000; ``z`` throttle 0..1000 with 500 the centre (hold the height), as ArduPilot
    and PX4 read a joystick's thrust axis.  INT16_MAX marks an axis unused (left as it is).
``RC_CHANNELS_OVERRIDE`` (``target_system``/``target_component``: ours or 0)
    Channels 1-4 are roll, pitch, throttle and yaw (ArduPilot's RCMAP defaults), 1000-2000 us
    with 1500 the centre; a low pitch channel is the stick forward (nose down), as on an
    ArduPilot transmitter.  0 releases a channel (there is no RC receiver behind it: centred);
    UINT16_MAX leaves it as it is.  Channels 5-18 are ignored.

Values out of range are clamped (a pulse of 3000 us is full stick); a packet for another system
is ignored and counted (``rx_other_target``).  ``RC_CHANNELS`` (a stream, 4 Hz by default, in
REQUEST_DATA_STREAM's RC_CHANNELS group; REQUEST_MESSAGE and SET_MESSAGE_INTERVAL as any stream)
reports the sticks in force as pulses on channels 1-4, the others unused (UINT16_MAX), RSSI
unknown (255).

RC failsafe: input that has flown a manual mode and stops for FS_SHORT_TIMEOUT (then
FS_LONG_TIMEOUT) s of sim time, and at least min(timeout, 1.5) s of wall time, calls the core's
``rc_link_lost(stage)`` once per event (the core decides: ArduPlane's Q-mode short and long
failsafes); the face says it in the persona's words (ArduPlane's ``RC Short Failsafe: switched to
QLAND``, PX4's ``Manual control lost``) and, when input returns, ``RC Short Failsafe Cleared`` /
``Manual control regained`` (docs/mavlink.md, *RC failsafe*).
"""
from __future__ import annotations


from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.api import Mode
from autopilot.mavlink.persona import PX4, px4_custom_mode
from autopilot.mavlink.wire import ACCEPTED, UINT16_MAX, _clamp_int

INT16_MAX = 32767
#: RC_CHANNELS_OVERRIDE: a channel's pulse range and centre, us
PWM_MIN, PWM_MID, PWM_MAX = 1000, 1500, 2000
#: the sticks' channels (ArduPilot's RCMAP defaults): roll, pitch, throttle, yaw
RC_CHANNELS_USED = 4
#: a joystick axis reads centred this long after its last packet, in wall-clock seconds too (the
#: core's STICK_TIMEOUT_S counts sim time; at a speed-up a joystick sends at its wall-clock rate)
STICK_WALL_S = 1.0
_PX4_STICK_MODES = (px4_custom_mode(PX4.POSCTL), px4_custom_mode(PX4.ALTCTL))
#: the core's modes the sticks fly (autopilot.core.MANUAL_MODES; the face does not import the core)
_MANUAL_MODES = (Mode.QHOVER, Mode.LOITER, Mode.QLOITER)


def _clamp(v: float, lo: float = -1.0, hi: float = 1.0) -> float:
    return lo if v < lo else hi if v > hi else v


def manual_control_sticks(x: int, y: int, z: int, r: int) -> tuple:
    """MANUAL_CONTROL axes -> ``(roll, pitch, throttle, yaw)`` deflections (-1..1; None: axis unused)."""
    def axis(v, scale=1000.0, offset=0.0):
        return None if v == INT16_MAX else _clamp((float(v) - offset) / scale)
    return axis(y), axis(x), axis(z, 500.0, 500.0), axis(r)


def rc_override_sticks(raw) -> tuple:
    """Channels 1-4 of an RC_CHANNELS_OVERRIDE -> ``(roll, pitch, throttle, yaw)`` (None: ignore)."""
    out = []
    for k, v in enumerate(raw[:RC_CHANNELS_USED]):
        if v == UINT16_MAX:
            out.append(None)                # "ignore this field"
        elif v == 0:
            out.append(0.0)                 # released to the RC radio: there is none, the stick is centred
        else:
            d = _clamp((float(v) - PWM_MID) / (PWM_MAX - PWM_MID))
            out.append(-d if k == 1 else d)     # pitch: a low pulse is the stick forward
    return tuple(out)


def sticks_pwm(sticks) -> list:
    """``(roll, pitch, throttle, yaw)`` deflections -> channel 1-4 pulses, us (the override's encoding)."""
    half = PWM_MAX - PWM_MID
    return [_clamp_int(PWM_MID + half * (-v if k == 1 else v), PWM_MIN, PWM_MAX, PWM_MID)
            for k, v in enumerate(sticks)]


class ManualMixin:
    """The face's manual-input handlers, the wall-clock hold of the sticks and its RC_CHANNELS builder."""

    def _init_manual(self):
        #: per axis (roll, pitch, throttle, yaw): (value, wall time of its packet), or None
        self._stick_held: list = [None] * RC_CHANNELS_USED
        # RC failsafe (_check_rc_link): the last manual-input packet (sim us, face clock s), whether it
        # has flown a manual mode since the last event, and the events done (0 none, 1 short, 2 long)
        self._rc_last_us: int | None = None
        self._rc_last_wall = 0.0
        self._rc_driving = False
        self._rc_stage = 0
        self._rc_said = False            # the PX4 persona's "Manual control lost" said for this loss
        self._rc_event = False           # an event of this loss happened (acted on or reported)

    def _rc_heard(self):
        """A manual-input packet for us: the RC link is there (again: the failsafe is over)."""
        self._rc_last_us, self._rc_last_wall = self.t_us, self._now()
        self._rc_said = False
        if self._rc_stage:
            kind = "Long" if self._rc_stage == 2 else "Short"
            self._rc_stage, happened, self._rc_event = 0, self._rc_event, False
            if not happened:
                return
            if self.persona.px4:
                self.statustext(mavlink.MAV_SEVERITY_INFO, "Manual control regained")
            else:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"RC {kind} Failsafe Cleared")
            self._failsafe_call("rc_link_restored")

    def _check_rc_link(self):
        """The RC failsafe's timing (every tick): manual input that has flown a manual mode (QHOVER,
        QLOITER, LOITER; the PX4 persona's Position and Altitude) and stopped for FS_SHORT_TIMEOUT
        (then FS_LONG_TIMEOUT) s of sim time - and at least min(timeout, 1.5) s of wall time, as the GCS
        failsafe, since a joystick sends at its wall-clock rate - calls the core's ``rc_link_lost``
        once per event; the persona's words go out when it acted (docs/mavlink.md)."""
        if not self._rc_driving or self._rc_stage >= 2 or self._rc_last_us is None:
            return
        fn = getattr(self.ap, "rc_link_lost", None)
        p = getattr(self.ap, "p", None)
        if fn is None or p is None:
            return
        stage = self._rc_stage + 1
        timeout = float(p.rc_fs_short_s if stage == 1 else p.rc_fs_long_s)
        if self.t_us - self._rc_last_us < timeout * 1e6 or \
                self._now() - self._rc_last_wall < min(timeout, self.GCS_MIN_WALL_GAP_S):
            return
        self._rc_stage = stage
        mode_before = self.status.mode if self.status is not None else None
        try:
            res = fn(stage)
        except Exception:
            self._internal_error("rc_link_lost")
            return
        if self.truth is not None:
            self._refresh_status()
        if not res.accepted:
            if stage == 2:
                self._rc_driving = False    # nothing done: wait for the sticks to fly again
            return                          # (the short event disabled: the long one may still come)
        if self.persona.px4:
            if not self._rc_said:
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Manual control lost")
            if res.reason == "reported":
                self.persona.remember((PX4.AUTO, PX4.LOITER), mode_before)    # shown as PX4's Hold
        else:
            kind = "Short" if stage == 1 else "Long"
            if res.reason == "reported":
                text = f"RC {kind} Failsafe On"
            else:
                st = self.status
                name = self.persona.mode_name(st.mode) if st is not None else res.reason
                text = f"RC {kind} Failsafe{':' if stage == 1 else ' On:'} switched to {name}"
            self.statustext(mavlink.MAV_SEVERITY_WARNING, text)
        self._rc_said = self._rc_event = True
        if res.reason != "reported":
            self._rc_driving = False        # acted on (a new mode): no further event

    def _sticks_taken(self) -> bool:
        """The PX4 persona takes the sticks in Position and Altitude only; Hold (where a take-off ends,
        QHOVER in the core too) ignores them, as PX4's does."""
        st = self.status
        return not self.persona.px4 or (st is not None and self.persona.custom_mode(st.mode) in _PX4_STICK_MODES)

    def _stick_input(self, what: str, sticks):
        if all(v is None for v in sticks):
            return
        self._rc_heard()
        if not self._sticks_taken():
            return
        code, reason = self._call("set_sticks", *sticks)
        if code != ACCEPTED:
            self._warn_once_per_s(f"{what}: {reason}", key=f"{what} refused")
            return
        st = self.status
        if st is not None and st.mode in _MANUAL_MODES:
            self._rc_driving = True
        now = self._now()
        for k, v in enumerate(sticks):
            if v is not None:
                self._stick_held[k] = (v, now)

    def _hold_sticks(self):
        """Every tick: the axes whose last packet is younger than the wall-clock window are set again,
        so that a joystick reads centred ``STICK_WALL_S`` of wall time (and at least the core's
        ``STICK_TIMEOUT_S`` of sim time) after its last packet at any speed-up.  The window is what
        the core's own sim-time timeout leaves of it: nothing at real time."""
        held = self._stick_held
        if held[0] is None and held[1] is None and held[2] is None and held[3] is None:
            return
        now = self._now()
        sim_s = max(self.tick_us * 1e-6, 1e-9)
        window = STICK_WALL_S * (1.0 - getattr(self, "_tick_wall_s", sim_s) / sim_s)
        vals = []
        for k, e in enumerate(held):
            if e is not None and now - e[1] >= window:
                held[k] = e = None
            vals.append(None if e is None else e[0])
        fn = getattr(self.ap, "set_sticks", None)
        if fn is None or all(v is None for v in vals) or not self._sticks_taken() \
                or getattr(self.ap, "gcs_failsafe", False) is True:
            return
        try:
            fn(*vals)
        except Exception:
            self._internal_error("set_sticks")

    def _on_manual_control(self, m):
        if m.target != self.sysid:
            self.stats.rx_other_target += 1
            return
        self._stick_input("MANUAL_CONTROL", manual_control_sticks(m.x, m.y, m.z, m.r))

    def _on_rc_channels_override(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        raw = (m.chan1_raw, m.chan2_raw, m.chan3_raw, m.chan4_raw)
        self._stick_input("RC_CHANNELS_OVERRIDE", rc_override_sticks(raw))

    def _msg_rc_channels(self):
        read = getattr(self.ap, "sticks", None)
        sticks = (0.0, 0.0, 0.0, 0.0)
        if read is not None:
            try:
                sticks = tuple(read())
            except Exception:
                self._internal_error("sticks()")
        pwm = sticks_pwm(sticks) + [UINT16_MAX] * (18 - RC_CHANNELS_USED)
        return self._enc.rc_channels(self._snapshot()["ms"], RC_CHANNELS_USED, *pwm, 255)


__all__ = ["ManualMixin", "manual_control_sticks", "rc_override_sticks", "sticks_pwm"]
