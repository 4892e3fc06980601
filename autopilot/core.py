"""The embedded autopilot: modes, 3-level guidance and the blended LQR (thesis section 5).

Levels, as in the thesis' figure 20:

* **outer loop** - from the target position, a desired velocity (speed limited to
  ``max_speed_mps``, 13 m/s by default) and a desired attitude; each LQR's attitude
  reference moves at most ``attitude_ref_limit_deg`` (pi/16) from the current attitude;
* **intermediate** - the error of each LQR's own reference, ``e_i = x_ref_i - x``, in the
  regular error state of :mod:`autopilot.design.linearise`;
* **inner** - the LQR actions ``u_trim_i - K_i dx_i`` blended with weights that depend on
  the airspeed (piecewise-linear between the sets' design airspeeds) and on the distance
  to the target (the axial *start* set when departing, the *stop* set when arriving),
  saturated to what the actuators can do.

Mode logic: farther than ``transition_distance_m`` (20 m) from a goto target the vehicle
transitions to forward flight; within it, it returns to axial flight and stops on the
target; a goto that starts closer never transitions.  A leg shorter than five transition
distances whose target is more than 20 deg off the heading first turns, hovering, to face it
(phase *align*), so it is flown straight rather than turned on the wing near the target.
Take-off climbs vertically to an altitude; landing descends vertically to touchdown and disarms.

The core does no I/O: :meth:`Autopilot.update` maps a truth sample to actuator commands.
"""
from __future__ import annotations

import math

import numpy as np

from sitl.controller import ActuatorCommand, TruthSample
from sitl.physics.rigid_body import quat_multiply

from autopilot.api import AutopilotStatus, CommandResult, FenceStatus, LandedState, Mode, VtolState
from autopilot.config import PROFILE_NAMES, AutopilotParams, autopilot_params
from autopilot.control_law import _control_law, _pack_tables, blend_weights, rotor_groups  # noqa: F401 (re-exported)
from autopilot.guidance import approach, wrap_pi, quat_conj, quat_log, wing_heading
from autopilot.leg_time import LegLimits, cruise_reached, hover_time_s, wing_time_s
from autopilot.fence import BREACH_NONE, Circle, Fence, nearest_rally
from autopilot.mission import MissionRunner
from autopilot import parameters as _params
from autopilot.design.schedule import GainSet, climb_slopes, design_schedule, reference_trims

# phases of the mode logic
GROUND, TAKEOFF, HOLD, DEPART, FORWARD, ARRIVE, LANDING = "ground", "takeoff", "hold", "depart", "forward", "arrive", "landing"
# a short forward leg first turns, hovering, to face its target ("align"), then departs straight
ALIGN = "align"
ALIGN_BELOW_LEGS = 5.0      # legs shorter than this many transition distances align first...
ALIGN_ABOVE_DEG = 20.0      # ...when the target is farther off the heading than this (deg);
ALIGN_ALWAYS_DEG = 100.0    # any leg aligns first when its target is farther off than this (deg)
ALIGN_RATE_DEGPS = 20.0     # heading-reference rate while aligning (deg/s)
ALIGN_GRACE_S = 5.0         # envelope: aligning, the time the nose has to follow its reference there (s)
ALIGN_RATE_TAU_S = 1.0      # envelope: aligning, the body-rate reference is the heading error over this (s)
LEG_HOVERED = 1             # leg_choice (GUID_LEG_MODE): every leg hovered (2: every leg on the wing, 0: the model)
#: guidance profiles (``guidance_profile``)
PROFILE_ENVELOPE, PROFILE_THESIS = 0, 1
#: an arrival from a forward leg still counts as on the wing above this fraction of the cruise speed
WING_SPEED_FRACTION = 0.5
#: a goto this close (m) to the target being flown continues its leg (setpoint streams repeat it)
SAME_TARGET_M = 0.5
#: envelope profile: a leg that climbs more than this (m) climbs hovering before it departs
CLIMB_FIRST_M = 2.0
#: time constant of the wind estimate the heading crabs against, s
WIND_FILTER_S = 5.0
#: envelope profile: the low-pass time constant (s) of the airspeed the crab angle is computed with
AIRSPEED_FILTER_S = 2.0
#: envelope profile, holding a point hovering: the largest offset the integral of the position
#: error adds to the goal (m), and the distance within which it integrates (m); its integral time
#: is the vehicle's ``hold_integral_time_s`` (GUID_HOLD_ITIME)
HOLD_I_MAX_M = 3.0
HOLD_I_RADIUS_M = 3.0
#: envelope profile, hovering: the carrot keeps at least this much of the height error (m; the control
#: law's height reference is within 3 m of the vehicle, see _height_carrot_m)
HOVER_HEIGHT_CARROT_M = 3.0
#: envelope profile, taking off: the axial sets' horizontal authority grows from 0 on the ground to
#: 1 at this many times the vehicle's reach (the farthest contact point from its centre of mass)
TAKEOFF_CLEAR_REACHES = 2.0
#: envelope profile, on the wing: how often (s) the turn to the target is rehearsed (and its step)
TURN_CHECK_S = 0.5
#: envelope profile, on the wing: the height loop's climb-rate demand per metre of height error
#: (1/s, at most the climb rate either way), the low-pass time constant (s) of the vertical wind
#: the flight path through the air makes good, the integral time (s) of the climb-rate error that
#: trims it, its largest angle (deg) and its rate (deg/s)
WING_HEIGHT_GAIN_PER_S = 0.2
WING_DRAFT_FILTER_S = 1.0
WING_CLIMB_I_TIME_S = 4.0
WING_PATH_MAX_DEG = 15.0
WING_PATH_RATE_DEGPS = 10.0
G = 9.80665
#: a velocity setpoint is flown this long after it arrives, then the vehicle holds where its
#: reference is (ArduPilot's GUID_TIMEOUT)
VELOCITY_TIMEOUT_S = 3.0
#: a pos+vel setpoint's position is followed with the velocity fed forward when it is at most this
#: far (m, horizontally) from the vehicle; farther it is a leg (goto)
FEED_FORWARD_MAX_M = 20.0
#: time constant (s) of the lead that takes out the position loop's lag behind a pos+vel setpoint
FEED_FORWARD_TRIM_S = 2.0
#: a velocity setpoint at least this fraction of WPNAV_SPEED (horizontally) is flown on the wing, as
#: a course, speed and climb rate; slower ones are flown hovering (at most Q_WP_SPEED).  0.8: a
#: departure is wing-borne (DEPART -> FORWARD) above 0.8 of its speed, and the tail-sitter's
#: reference trims reach down to 10 m/s only
WING_MIN_FRACTION = 0.8
#: heading-reference rate of a yaw setpoint in hover, and the largest yaw-rate setpoint (deg/s)
YAW_RATE_MAX_DEGPS = ALIGN_RATE_DEGPS
#: a fence breach is over once the vehicle is this far (m) back inside (no breach-clear-breach chatter at the edge)
FENCE_CLEAR_M = 1.0
#: FENCE_ACTION (ArduPilot's numbers) -> the failsafe action of _failsafe (0 none, 1 RTL, 2 land, 3 hold,
#: 4 guided to the fence return point)
_FENCE_FAILSAFE = {0: 0, 1: 1, 2: 2, 3: 1, 4: 3, 5: 2, 6: 4, 7: 4}
#: FENCE_TYPE bits (ArduPilot's AC_FENCE_TYPE_*)
FENCE_TYPE_ALT_MAX, FENCE_TYPE_CIRCLE, FENCE_TYPE_POLYGON, FENCE_TYPE_ALT_MIN = 1, 2, 4, 8
#: manual input (set_sticks): a stick axis not set for this long (sim s) reads centred
STICK_TIMEOUT_S = 1.0
#: manual input: a deflection within this fraction of full travel of centre commands nothing
STICK_DEADBAND = 0.1
#: the modes the sticks fly (the PX4 persona's Position mode is QHOVER in the core)
MANUAL_MODES = (Mode.QHOVER, Mode.LOITER, Mode.QLOITER)
#: flight regime of a phase (``axial`` otherwise)
_REGIMES = {DEPART: "transition", FORWARD: "forward"}


def _deadband(v: float) -> float:
    """A stick deflection (-1..1) with ``STICK_DEADBAND`` about centre taken out, rescaled to -1..1."""
    a = abs(v)
    if a <= STICK_DEADBAND:
        return 0.0
    return math.copysign((a - STICK_DEADBAND) / (1.0 - STICK_DEADBAND), v)


class Autopilot:
    """Gain-scheduled LQR autopilot for one vehicle.

    Parameters
    ----------
    vehicle : sitl.physics.vehicle.Vehicle
    home_ned_m : array_like
        Home position in the local NED frame (m).
    params : AutopilotParams, optional
        Defaults to the vehicle file's ``[autopilot]`` table.
    schedule : list of GainSet, optional
        Defaults to :func:`autopilot.design.schedule.design_schedule` (cached).
    """

    def __init__(self, vehicle, home_ned_m=(0.0, 0.0, 0.0), params: AutopilotParams | None = None,
                 schedule: list[GainSet] | None = None):
        self.vehicle = vehicle
        self.p = params or autopilot_params(vehicle)
        self.sets = schedule or design_schedule(vehicle, self.p)
        self._trims = reference_trims(vehicle, self.p)      # (airspeed, x, u) besides the sets' trims
        self._climb = climb_slopes(vehicle, self.p)        # (airspeed, dx, du, rot) per radian of climb
        self.rate_hz = self.p.rate_hz
        self.dt = 1.0 / self.rate_hz
        self.home = np.asarray(home_ned_m, float).copy()
        self._reach_m = vehicle.params.ground.reach_m
        self.mode = Mode.QHOVER
        self.armed = False
        self.phase = GROUND
        self.target: np.ndarray | None = None
        self.hold = self.home.copy()
        self.speed_cmd = self.p.max_speed_mps
        self.v_ref = 0.0                 # reference speed along the path (m/s)
        self.heading_ref: float | None = None
        self.forward_trip = False
        self.takeoff_alt = self.p.takeoff_altitude_m
        self.climb_ref_down = 0.0
        self._touch_time = 0.0
        self._align_s = 0.0              # time spent aligning (ALIGN phase), s
        self._turn_check_s = 0.0         # time to the next rehearsal of the turn on the wing, s
        self._turned = 0.0               # heading-reference turn since entering FORWARD, rad
        self._replan = False             # braking from the wing for a target it cannot turn to
        self._braking_to = None          # the target an arrival from the wing brakes to (envelope)
        self._leg_start_down = 0.0       # the height (down, m) a goto's leg started at (envelope)
        self._wind = None                # low-passed wind (N, E), m/s: the crab's estimate
        self._airspeed_lp = 0.0          # low-passed airspeed, m/s: the crab's airspeed
        self._path = self._path_i = 0.0  # on the wing: the flight path through the air (rad) and its integral part
        self._draft = None               # on the wing: the low-passed vertical wind (down, m/s)
        self._hold_i = [0.0, 0.0, 0.0]   # integral of the hover position error (N, E, D), m s
        self._level_phase, self._level_down = None, 0.0   # the transition being flown and its height
        self._last: TruthSample | None = None
        self._messages: list = []
        self.t = 0.0
        nr, ns = vehicle.n_rotors, vehicle.n_servos
        self._zero = ActuatorCommand(np.zeros(nr), np.zeros(ns))
        servo_lo = np.radians([s.min_deg for s in vehicle.params.servos])
        servo_hi = np.radians([s.max_deg for s in vehicle.params.servos])
        self._servo_lim = (servo_lo, servo_hi)
        self._rotor_group = rotor_groups(vehicle)
        self._rotor_spin = np.array([float(r.spin) for r in vehicle.params.rotors])
        # each rotor group's thrust axis (body, unit; row g for group g): where it is near the
        # vertical the group's yaw part is given up first when it saturates (control_law._desaturate)
        self._group_axes = np.zeros((vehicle.n_rotors, 3))
        for k, r in enumerate(vehicle.params.rotors):
            g = self._rotor_group[k]
            if g >= 0 and not self._group_axes[g].any():
                self._group_axes[g] = np.asarray(r.axis, float) / np.linalg.norm(r.axis)
        self._tables = None              # the control law's constant tables, built at the first update
        self._hover_air_max = 0.0        # the hover sets' largest airspeed, m/s (set with the tables)
        self.gcs_failsafe = False        # True from a GCS-link loss acted on until the link is restored
        self.forward_allowed = True      # False after a transition to MC: gotos are flown in axial flight
        self.mission = MissionRunner(self)
        self._batt_level = 0             # battery failsafe level acted on: 0 none, 1 low, 2 critical
        self._batt_timer = [0.0, 0.0]    # time below the low / critical thresholds, s
        # crash check (_check_crash): the latched crash (None: none) refuses arming until reboot()
        self.crash_reason: str | None = None
        self._crash_cause: str | None = None  # the simulator's words for its crash (simulation_event)
        self._sim_crash_seen = False     # truth.crashed acted on (the simulator keeps it set)
        self._tipped_s = 0.0             # time tipped over on the ground while armed, s
        self._up_body = self._resting_up_axis()
        # velocity setpoints (set_velocity): NED velocity of the moving hold point, or None; sim
        # time it is flown until; yaw / yaw-rate setpoints (rad, rad/s) of the hover heading
        self._vel: tuple | None = None
        self._vel_until = 0.0
        self._vel_stopped = False            # holding where a timed-out velocity setpoint stopped
        # a velocity flown on the wing: (course rad, speed m/s, down rate m/s), the moving height
        # reference (down, m) and the commanded speed it replaced (restored when it ends)
        self._wing: tuple | None = None
        self._wing_down = 0.0
        self._speed_saved: float | None = None
        self._ff: np.ndarray | None = None   # a pos+vel setpoint's position, moved at its velocity
        self._ff_lead = np.zeros(3)          # the hold point's lead on it (integrated tracking error), m
        self._yaw_cmd: float | None = None
        self._yaw_rate_cmd: float | None = None
        self._said: dict = {}            # warning kind -> sim time last said (_say_limited)
        # geofence (autopilot.fence): the uploaded zones, rally points, the breach being acted on
        self.fence = Fence()
        self.rally: tuple = ()
        self._fence_cache = None         # (params, zones, floor counts) the limits below were built for
        self._fence_lim = self.fence
        self._fence_breach = None        # (FENCE_BREACH kind, what) while breached
        self._fence_breaches = 0
        self._fence_breach_type = BREACH_NONE
        self._fence_breach_t = 0.0
        self._fence_floor = False        # the floor counts: climbed above it since arming
        self._fence_auto = False         # FENCE_AUTOENABLE 1/2: enabled by the end of a take-off
        self._fence_floor_off = False    # FENCE_AUTOENABLE 2: a landing dropped the floor
        self._fence_returning = False    # the guided breach action is flying to the return point
        # manual input (set_sticks): roll, pitch, throttle, yaw (-1..1) and the sim time each was set
        self._sticks = [0.0, 0.0, 0.0, 0.0]
        self._stick_t = [-math.inf] * 4
        self._stick_flying = False       # the sticks moved the hold point this step (no weathervane)
        self._stick_moved = False        # roll, pitch or throttle moved it since last centred (then: brake)
        self._stick_yaw_rate = 0.0       # the yaw stick's heading rate this step, rad/s
        self.rc_failsafe = False         # an RC failsafe happened: the sticks are not flown until a mode is chosen

    # ------------------------------------------------------------------ commands
    def _say(self, severity: int, text: str):
        self._messages.append((severity, text))

    def arm(self, force: bool = False) -> CommandResult:
        if self.armed:
            return CommandResult(True, "already armed")
        # a crash refuses arming, forced or not, until a reboot (reboot()) clears it
        if self.crash_reason is not None:
            return CommandResult(False, f"crashed ({self.crash_reason}): reboot to clear")
        if self._last is not None and self._last.crashed and not self._sim_crash_seen:
            return CommandResult(False, "crashed: reboot to clear")
        if not force:
            why = self.prearm_failure()
            if why is not None:
                return CommandResult(False, why)
        self.armed = True
        self._hold_i = [0.0, 0.0, 0.0]      # (the last flight's hover offsets belong to its wind and place)
        self._fence_floor = False
        self._fence_breach = None            # a breach left from the last flight acts again in this one
        self._fence_auto = False
        self._fence_floor_off = False
        if self._last is not None and self._last.contacts == 0:
            self.phase = HOLD
            self.hold = self._last.position_ned_m.copy()
        else:
            self.phase = GROUND
        self._say(6, "armed")
        return CommandResult(True)

    def prearm_failure(self) -> str | None:
        """Why an unforced arming would be refused now (the pre-arm checks), or None: not upright,
        battery below ``BATT_LOW_PCT``, not on the ground, or outside the fence when it is enabled
        or set to enable itself (``FENCE_AUTOENABLE``, as ArduPilot checks it; disarmed only).  The crash latch is
        not a pre-arm check (it refuses forced arming too).  The MAVLink face shows the answer in
        SYS_STATUS's pre-arm bit."""
        tr = self._last
        if tr is None:
            return None
        tilt = self._tilt_deg(tr)
        if tr.contacts > 0 and tilt > self.CRASH_TILT_DEG:
            return f"pre-arm: not upright ({tilt:.0f} deg from the resting attitude)"
        if tr.battery_soc * 100.0 < max(self.p.batt_low_pct, 0.0):
            return f"pre-arm: battery at {tr.battery_soc * 100:.0f} % (BATT_LOW_PCT {self.p.batt_low_pct:.0f})"
        if tr.contacts == 0 and not self.armed:
            return "pre-arm: not on the ground (use force to arm in the air)"
        if (self.p.fence_enable or self.p.fence_autoenable) and not self.armed:
            # (the floor is not an arming fence: on the ground the vehicle is below it)
            hits = self.fence_limits(floor=False).breaches(tr.position_ned_m)
            if hits:
                which = "FENCE_ENABLE 1" if self.p.fence_enable else f"FENCE_AUTOENABLE {self.p.fence_autoenable}"
                return f"pre-arm: {hits[0][1]} of the fence ({which})"
        return None

    def disarm(self, force: bool = False) -> CommandResult:
        if not self.armed:
            return CommandResult(True, "already disarmed")
        if not force and self.phase not in (GROUND,) and (self._last is None or self._last.contacts == 0):
            return CommandResult(False, "refusing to disarm in the air (use force)")
        self.armed = False
        self.phase = GROUND
        self._say(6, "disarmed")
        return CommandResult(True)

    def set_mode(self, mode) -> CommandResult:
        try:
            mode = Mode(int(mode))
        except ValueError:
            return CommandResult(False, f"unknown mode {mode}", denied=True)
        self.rc_failsafe = False          # a chosen mode gives the sticks back after an RC failsafe
        self._fence_returning = False
        if mode == Mode.AUTO:
            if not self.mission.items:
                return CommandResult(False, "AUTO needs a mission: upload one first")
            if self.mission.complete:
                self.mission.set_current(self.mission.items[0].seq)
            self.mode = Mode.AUTO
            self.mission.restart_item()
            return CommandResult(True)
        if mode == Mode.TAKEOFF:
            return self.takeoff(self.takeoff_alt)
        if mode == Mode.QLAND:
            return self.land()
        if mode == Mode.RTL:
            return self.return_to_launch()
        if mode == Mode.GUIDED:
            self.mode = Mode.GUIDED
            if self.target is None:
                self._hold_here()
            return CommandResult(True)
        # QHOVER / LOITER: hold where we are
        self.mode = mode
        self._hold_here()
        return CommandResult(True)

    def _hold_here(self):
        self.target = None
        # a velocity being flown stops at its hold point, which the vehicle reaches without overshoot
        # (held where it is at 2 m/s, it went 3 m on and came back)
        keep = (self._vel is not None or self._vel_stopped) and self.phase == HOLD
        self._vel = self._yaw_cmd = self._yaw_rate_cmd = None      # a mode chosen ends velocity and yaw setpoints
        self._vel_stopped = False
        self._end_wing()
        if self._last is not None and not keep:
            self.hold = self._last.position_ned_m.copy()
        if self.phase not in (GROUND, TAKEOFF):
            self.phase = ARRIVE if self.forward_trip and self.phase in (DEPART, FORWARD) else HOLD
            if self.phase == ARRIVE:
                self.target = self.hold.copy()

    def takeoff(self, altitude_m: float) -> CommandResult:
        if not np.isfinite(altitude_m) or not 1.0 <= altitude_m <= 500.0:
            return CommandResult(False, f"take-off altitude {altitude_m} m outside 1..500 m", denied=True)
        res = self.target_allowed(self.home[2] - altitude_m, "take-off")
        if not res.accepted:
            return res
        if not self.armed:
            return CommandResult(False, "not armed")
        if self.mode != Mode.GUIDED:
            self.mode = Mode.TAKEOFF       # in GUIDED (as ArduPilot) it climbs and holds in GUIDED
        self._start_takeoff(altitude_m)
        return CommandResult(True)

    def _start_takeoff(self, altitude_m: float):
        """Climb vertically from where the vehicle is to ``altitude_m`` above home (mode unchanged)."""
        self.takeoff_alt = float(altitude_m)
        pos = self._last.position_ned_m if self._last is not None else self.home
        self.hold = np.array([pos[0], pos[1], self.home[2] - self.takeoff_alt])
        self.climb_ref_down = float(pos[2])
        self.phase = TAKEOFF
        self.target = None
        self.forward_trip = False

    def land(self) -> CommandResult:
        if not self.armed:
            return CommandResult(False, "not armed")
        self.mode = Mode.QLAND
        pos = self._last.position_ned_m if self._last is not None else self.hold
        if self.phase in (DEPART, FORWARD):
            # come back to axial flight first: stop where we are, then descend
            self._hold_here()
        self.hold = np.array([pos[0], pos[1], pos[2]]) if self.phase != ARRIVE else self.hold
        self.phase = LANDING if self.phase != ARRIVE else ARRIVE
        self.climb_ref_down = float(pos[2])
        return CommandResult(True)

    def _start_land(self, point_ned):
        """Descend vertically onto ``point_ned``'s north/east from the current altitude (mode unchanged)."""
        pos = self._last.position_ned_m if self._last is not None else point_ned
        self.hold = np.array([point_ned[0], point_ned[1], pos[2]], float)
        self.phase = LANDING
        self.climb_ref_down = float(pos[2])

    def _hold_point(self, point_ned):
        """Hover at ``point_ned`` (braking first when in forward flight); mode unchanged."""
        p = np.array(point_ned, float)
        if self.phase in (DEPART, FORWARD, ARRIVE):
            self.phase = ARRIVE
            self.target = p
        elif self.phase in (HOLD, ALIGN):
            self.phase = HOLD
            self.hold = p
            self.target = None

    def _allow_forward(self, allowed: bool):
        """Let later gotos beyond the transition distance fly forward (or not); an axial-only
        order brings a leg being flown forward back to axial flight, still towards its target."""
        self.forward_allowed = bool(allowed)
        if not allowed and self.phase in (DEPART, FORWARD):
            self.phase = ARRIVE
        elif not allowed and self.phase == ALIGN:
            self.phase, self.forward_trip = ARRIVE, False

    def return_to_launch(self) -> CommandResult:
        """Fly to the nearest rally point (home without any) and land there (mode RTL).

        The altitude: the rally point's if it has one, else the current one; at least
        ``TGT_MIN_ALT`` above home and, with the fence enabled, no higher than its ceiling less
        ``FENCE_MARGIN``.  The fence does not refuse it (it is the way back from a breach).
        """
        if not self.armed:
            return CommandResult(False, "not armed")
        n, e, down, rally = self.rtl_target()
        res = self._goto_unfenced(n, e, down, None)
        if res.accepted:
            self.mode = Mode.RTL
            if rally:
                pos = self._last.position_ned_m if self._last is not None else self.hold
                self._say(6, f"RTL to the rally point {math.hypot(n - pos[0], e - pos[1]):.0f} m away")
        return res

    def rtl_target(self) -> tuple:
        """``(north, east, down, rally)``: where an RTL flies (m, local NED; see :meth:`return_to_launch`)
        and whether it is a rally point."""
        pos = self._last.position_ned_m if self._last is not None else self.hold
        r = nearest_rally(self.rally, pos)
        n, e = (float(self.home[0]), float(self.home[1])) if r is None else (r.north, r.east)
        down = self.rtl_down_m() if r is None or r.altitude_m is None else float(self.home[2] - r.altitude_m)
        if self.fence_enabled() and self.p.fence_type & FENCE_TYPE_ALT_MAX:
            down = max(down, float(self.home[2] - self.p.fence_alt_max_m + self.p.fence_margin_m))
        down = min(down, float(self.home[2] - self.p.target_min_alt_m))
        return n, e, down, r is not None

    def goto(self, north_m: float, east_m: float, down_m: float, speed_mps: float | None = None) -> CommandResult:
        vals = (north_m, east_m, down_m)
        if not all(np.isfinite(v) for v in vals) or max(abs(v) for v in vals) > 1e5:
            return CommandResult(False, "goto target not finite or out of range", denied=True)
        if speed_mps is not None and (not np.isfinite(speed_mps) or speed_mps <= 0):
            return CommandResult(False, "speed must be positive", denied=True)
        res = self.fence_allows(north_m, east_m, down_m)
        if not res.accepted:
            return res
        res = self._goto_unfenced(north_m, east_m, down_m, speed_mps)
        if res.accepted:
            self._fence_returning = False      # a ground station's goto takes over from the fence's
        return res

    def _goto_unfenced(self, north_m: float, east_m: float, down_m: float, speed_mps: float | None) -> CommandResult:
        """:meth:`goto` of a finite target without the fence's check (RTL's way back)."""
        res = self.target_allowed(down_m)
        if not res.accepted:
            return res
        if not self.armed or self.phase in (GROUND, LANDING):
            return CommandResult(False, "not flying (arm and take off first)")
        self.mode = Mode.GUIDED
        self._goto(north_m, east_m, down_m, speed_mps)
        return CommandResult(True)

    def _goto(self, north_m: float, east_m: float, down_m: float, speed_mps: float | None):
        """Fly to a checked target (mode unchanged): by the guidance profile's leg plan
        (:meth:`_goto_envelope`) or the thesis' 20 m rule."""
        if speed_mps is not None:
            self.speed_cmd = min(float(speed_mps), self.p.max_speed_mps)
        self._vel = self._yaw_cmd = self._yaw_rate_cmd = None    # a leg ends velocity and yaw setpoints
        self._vel_stopped = False
        self._end_wing()
        new = np.array([north_m, east_m, down_m], float)
        if (self.target is not None and self.phase in (ALIGN, DEPART, FORWARD, ARRIVE)
                and float(np.linalg.norm(new - self.target)) < SAME_TARGET_M):
            # the leg being flown (a setpoint stream repeats its target at 4-50 Hz): no new plan
            if self._braking_to is self.target:
                self._braking_to = new
            self.target = new
            return
        self.target = new
        pos = self._last.position_ned_m if self._last is not None else self.hold
        self._leg_start_down = float(pos[2])
        dist = float(np.hypot(*(self.target[:2] - pos[:2])))
        far = dist > self.p.transition_distance_m and self.forward_allowed
        self._replan = False
        if self.p.guidance_profile == PROFILE_ENVELOPE:
            far = far and not self._hover_faster(pos, dist)
            self._goto_envelope(pos, dist, far)
            return
        if self.phase in (DEPART, FORWARD):
            self.forward_trip = far
            self.phase = FORWARD if self.forward_trip else ARRIVE
            self._turned = 0.0
        else:
            self.forward_trip = far and self.phase != TAKEOFF
            self.phase = DEPART if self.forward_trip else ARRIVE
            if self._last is not None:
                self.heading_ref = wing_heading(self._last.quaternion)
                off = abs(wrap_pi(math.atan2(self.target[1] - pos[1], self.target[0] - pos[0]) - self.heading_ref))
                short = dist < ALIGN_BELOW_LEGS * self.p.transition_distance_m
                if self.forward_trip and (off > math.radians(ALIGN_ALWAYS_DEG)
                                          or (short and off > math.radians(ALIGN_ABOVE_DEG))):
                    # too short a leg to turn on the wing near the target (a turn there, chasing
                    # the target's fast-moving bearing, made the tail-sitter yaw off and dive and
                    # the plane circle), or a turn-back (in wind the tail-sitter's half turn on
                    # its weak reaction-torque roll rolled it inverted): face the target
                    # hovering, then fly straight at it
                    self.phase = ALIGN
                    self.hold = np.array(pos, float)
                    self._align_s = 0.0

    def _hover_faster(self, pos, dist: float) -> bool:
        """Envelope profile: whether the leg to the target is flown hovering rather than on the wing.

        ``leg_choice`` 1 hovers every leg, 2 flies every leg on the wing; 0 (the default):
        hovering when the leg's time hovering is at most its time on the wing
        (:mod:`autopilot.leg_time`: the vehicle's axial speed, acceleration, cruise and alignment,
        in the low-passed wind) and the leg is too short for the wing to reach its cruise (longer,
        every metre is faster on the wing, and a hover's time over it rests on the wind holding:
        down a 4.3 m/s wind the quadplane's 379 m hovered took 83 s, the model's 52 s); or when it
        is at most ``hover_leg_max_m`` long (a floor, 0 by default; lengthened down a tail wind in
        the ratio of the hovering ground speed to the axial speed).  (Down a 4.8 m/s wind a
        quadplane departing a 114 m leg never reached the wing's speed, braked from 9 m/s of
        airspeed and overshot by 49 m; hovering, it drifts there at 7.8 m/s.)"""
        if self.p.leg_choice:
            return self.p.leg_choice == LEG_HOVERED
        dn, de = float(self.target[0] - pos[0]), float(self.target[1] - pos[1])
        if dist <= 0.0:
            return True
        wind = self._wind if self._wind is not None else (
            self._last.wind_ned_mps[:2].tolist() if self._last is not None else [0.0, 0.0])
        wn, we = float(wind[0]), float(wind[1])
        tail = (wn * dn + we * de) / dist
        cross = (we * dn - wn * de) / dist
        if self.p.hover_leg_max_m > 0.0 and dist <= self.p.hover_leg_max_m * (
                1.0 + max(0.0, tail) / self.p.axial_max_speed_mps):
            return True
        if self._last is None:
            return False
        lim = self.leg_limits()
        bearing = math.atan2(de, dn)
        heading = wing_heading(self._last.quaternion)
        vel = self._last.velocity_ned_mps
        on_wing = self._on_the_wing()
        ground = (float(vel[0]) * dn + float(vel[1]) * de) / dist if on_wing else 0.0
        if cruise_reached(lim, dist, tail, cross, ground):
            return False
        t_wing = wing_time_s(lim, dist, float(pos[2]), float(self.target[2]), wrap_pi(bearing - heading),
                             tail, cross, math.hypot(wn, we), wrap_pi(bearing - math.atan2(-we, -wn)), ground, on_wing)
        return hover_time_s(lim, dist, float(pos[2] - self.target[2]), tail) <= t_wing

    def leg_limits(self) -> LegLimits:
        """The guidance limits the leg-time model reads (:mod:`autopilot.leg_time`): the parameters,
        the commanded cruise speed, the alignment's rate and grace, and the wing's floor above home."""
        p = self.p
        return LegLimits(p.axial_max_speed_mps, p.acceleration_mps2, self.speed_cmd, p.max_airspeed_mps,
                         p.headwind_speed_gain, p.transition_distance_m, p.align_heading_deg, ALIGN_RATE_DEGPS,
                         ALIGN_GRACE_S, p.weathervane_wind_mps, float(self.home[2]) - p.wing_min_alt_m)

    def _on_the_wing(self) -> bool:
        """Flying a forward leg at speed: departing, forward, or still braking from it."""
        if self.phase in (DEPART, FORWARD):
            return True
        # (the reference speed too, as the arrival's gain blend: a gust gave a tail-sitter braked to
        # a hover 7 m/s of airspeed, its new leg was "turned to on the wing" from a hover, and the
        # forward sets at 0.5 m/s of reference speed dived it in)
        tr = self._last
        return (self.phase == ARRIVE and self.forward_trip and tr is not None
                and min(tr.airspeed_mps, self.v_ref) > WING_SPEED_FRACTION * self.p.max_speed_mps)

    def turn_radius_m(self, airspeed_mps: float, ground_speed_mps: float | None = None) -> float:
        """Radius (m) of the turn the envelope profile flies on the wing at ``airspeed_mps``.

        The heading reference turns at ``max_turn_rate_degps``, at most at the rate of a level
        turn at ``max_bank_deg`` (``g tan(bank) / V``); the track's radius is the ground speed
        over that rate (the airspeed when no ground speed is given).
        """
        v = max(float(airspeed_mps), 1.0)
        return (v if ground_speed_mps is None else max(float(ground_speed_mps), 1.0)) / self._wing_turn_rate_radps(v)

    def _wing_turn_rate_radps(self, airspeed_mps: float) -> float:
        """The envelope profile's heading rate on the wing (rad/s): ``max_turn_rate_degps``, at
        most a level turn's at ``max_bank_deg``, ``g tan(bank) / V`` (``airspeed_mps`` > 0)."""
        return min(math.radians(self.p.max_turn_rate_degps), G * math.tan(math.radians(self.p.max_bank_deg)) / airspeed_mps)

    def _plan_airspeed_mps(self) -> float:
        """The airspeed (m/s) the envelope profile plans its wing-borne turns, crabs and climbs with:
        the reference or the low-passed airspeed, whichever is more, at least 1 m/s."""
        return max(self.v_ref, self._airspeed_lp, 1.0)

    def _slew_heading(self, off_rad: float, rate_degps: float, dt: float) -> float:
        """Turn the heading reference by ``off_rad`` (rad), at most ``rate_degps`` (deg/s) for ``dt``
        (s); returns that largest step (rad)."""
        step = math.radians(rate_degps) * dt
        self.heading_ref = wrap_pi(self.heading_ref + min(step, max(-step, off_rad)))
        return step

    def _crabbed(self, bearing: float, airspeed_mps: float) -> float:
        """The heading (rad) whose track points along ``bearing`` in the low-passed wind at
        ``airspeed_mps`` (the crab at most asin 0.9)."""
        cross = (-math.sin(bearing) * self._wind[0] + math.cos(bearing) * self._wind[1]) / airspeed_mps
        return bearing - math.asin(min(0.9, max(-0.9, cross)))

    def _turn_to_crab(self, to_goal, dt: float) -> float:
        """Turn the heading reference towards the crabbed bearing to ``to_goal`` (NED, m) at the
        wing's heading rate, at the reference or low-passed airspeed; returns the turn (rad)."""
        va = self._plan_airspeed_mps()
        bearing = self._crabbed(math.atan2(to_goal[1], to_goal[0]), va)
        step = self._wing_turn_rate_radps(va) * dt
        turn = min(step, max(-step, wrap_pi(bearing - self.heading_ref)))
        self.heading_ref = wrap_pi(self.heading_ref + turn)
        return turn

    def stopping_distance_m(self, speed_mps: float) -> float:
        """Distance (m) the envelope profile's arrival needs from ``speed_mps``: braking at
        ``acceleration_mps2`` to the axial stop, then ``transition_distance_m`` in axial flight."""
        return float(speed_mps) ** 2 / (2.0 * self.p.acceleration_mps2) + self.p.transition_distance_m

    def _turning_circle(self, pos, target):
        """The target seen from the turning circle on its side of the current track: ``(dc, r,
        vg)``, its distance from the circle's centre (m), the circle's radius (m) and the ground
        speed (m/s); None below 1 m/s of ground speed (no track to turn from)."""
        tr = self._last
        if tr is None:
            return None
        vn, ve = float(tr.velocity_ned_mps[0]), float(tr.velocity_ned_mps[1])
        vg = math.hypot(vn, ve)
        if vg < 1.0:
            return None
        r = self.turn_radius_m(tr.airspeed_mps, vg)
        dn, de = float(target[0] - pos[0]), float(target[1] - pos[1])
        side = 1.0 if vn * de - ve * dn >= 0.0 else -1.0        # target to the right (+1) or left
        cn, ce = -side * ve / vg * r, side * vn / vg * r       # the turn's centre, from the vehicle
        return math.hypot(dn - cn, de - ce), r, vg

    def _turn_reaches(self, to_goal) -> bool:
        """Whether the turn the envelope profile flies on the wing brings the track onto the
        target before it passes it (a kinematic rehearsal of the turn, in the low-passed wind).

        The heading turns at the rate :meth:`turn_radius_m` uses towards the crabbed bearing, the
        air velocity along it at the low-passed airspeed, the wind added; the turn reaches the
        target if the heading reference gets there (a straight line is left) or the vehicle
        comes within its stopping distance closing on it (the arrival takes over), and not if
        the target falls behind or a full turn goes by.  A circle of the ground speed's radius
        is no model of this in a strong wind: into an 11 m/s head wind (4-6 m/s over the
        ground) it called targets 35-60 m ahead and 25-40 deg off unreachable, and the plane
        stopped and faced them for nothing.
        """
        dn, de = to_goal[0], to_goal[1]
        if math.hypot(dn, de) < 1.0 or self.heading_ref is None:
            return True
        va = self._plan_airspeed_mps()
        rate = self._wing_turn_rate_radps(va)
        wn, we = self._wind[0], self._wind[1]
        psi = self.heading_ref
        h = TURN_CHECK_S
        for _ in range(int(2.0 * math.pi / (rate * h)) + 1):
            d = math.hypot(dn, de)
            err = wrap_pi(self._crabbed(math.atan2(de, dn), va) - psi)
            gn, ge = va * math.cos(psi) + wn, va * math.sin(psi) + we
            closing = (gn * dn + ge * de) / d
            if abs(err) <= rate * h:
                return True                     # the heading is there: a straight line is left
            if closing > 0.0 and d <= self.stopping_distance_m(closing):
                return True                     # the arrival takes over
            if closing < 0.0 and abs(err) > 0.5 * math.pi:
                return False                    # the target is behind: it was passed
            psi = wrap_pi(psi + math.copysign(rate * h, err))
            dn, de = dn - gn * h, de - ge * h
        return False

    def _reachable_on_the_wing(self, pos, target) -> bool:
        """Whether a target can be reached by turning on the wing from the current flight: it lies
        outside the turning circle on its side, with enough straight line after the turn to stop."""
        c = self._turning_circle(pos, target)
        if c is None or c[0] <= c[1]:
            return False
        dc, r, vg = c
        return math.sqrt(dc * dc - r * r) >= self.stopping_distance_m(vg)

    def _goto_envelope(self, pos, dist: float, far: bool):
        """The envelope profile's leg plan.

        From axial flight a far target more than ``align_heading_deg`` off the heading is first
        faced hovering (phase *align*), so every leg from hover is flown straight: a turn on the
        wing near a target it cannot reach (inside the turning circle) was what circled or crashed
        the quadplane.  A new target given on the wing is turned to on the wing when it lies outside
        the turning circle (:meth:`_reachable_on_the_wing`); otherwise the vehicle stops, faces it
        and departs again (``_replan``)."""
        if self.phase == ALIGN and far:
            # still facing the leg: face the new target instead (and climb to it first)
            self.hold[2] = min(float(pos[2]), self._cruise_down())
            return
        if self.phase == DEPART and far and abs(wrap_pi(math.atan2(self.target[1] - pos[1], self.target[0] - pos[0])
                                                        - self.heading_ref)) <= math.radians(self.p.align_heading_deg):
            return                      # departing about that way already
        if self._on_the_wing():
            if far and self._reachable_on_the_wing(pos, self.target):
                self.forward_trip = True
                if self.phase == ARRIVE:
                    self.phase = FORWARD
                if self.phase == FORWARD:
                    self._turned = 0.0
                return
            # stop first (braking as an arrival), then plan the leg again from hover
            self.phase, self.forward_trip = ARRIVE, True
            self._replan = far
            return
        self.forward_trip = far and self.phase != TAKEOFF
        self.phase = DEPART if self.forward_trip else ARRIVE
        if self._last is not None:
            self.heading_ref = wing_heading(self._last.quaternion)
            off = abs(wrap_pi(math.atan2(self.target[1] - pos[1], self.target[0] - pos[0]) - self.heading_ref))
            # a climb is made hovering, while facing the target: climbing through the transition
            # pitched the quadplane up near the stall at 10-11 m/s, and it dropped a wing
            # (to the wing's floor, GUID_WING_ALT, if the leg is lower)
            climb = float(pos[2]) - self._cruise_down() if self.forward_trip else 0.0
            if self.forward_trip and (off > math.radians(self.p.align_heading_deg) or climb > CLIMB_FIRST_M):
                self.phase = ALIGN
                self.hold = np.array([pos[0], pos[1], min(float(pos[2]), self._cruise_down())], float)
                self._align_s = 0.0

    def _cruise_down(self) -> float:
        """Envelope profile: the height (down, m) a forward leg to the target is flown at on the
        wing: the target's, or the wing's floor ``wing_min_alt_m`` above home if that is higher."""
        return min(float(self.target[2]), float(self.home[2]) - self.p.wing_min_alt_m)

    def _say_limited(self, kind: str, severity: int, text: str):
        """A message at most once a second (sim time) per ``kind``: setpoints stream at 4-50 Hz."""
        last = self._said.get(kind)
        if last is None or self.t - last >= 1.0:
            self._said[kind] = self.t
            self._say(severity, text)

    def set_velocity(self, vn: float, ve: float, vd: float, yaw_rad: float | None = None,
                     yaw_rate_radps: float | None = None, position_ned=None) -> CommandResult:
        """Fly a NED velocity in axial flight (GUIDED): the hold point moves at it.

        The position loop follows the moving hold point (the axial carrot feeds its velocity
        forward), kept within the carrot distance of the vehicle so that it cannot run away.
        The command is flown for ``VELOCITY_TIMEOUT_S``; without a new one the hold point stops and
        the vehicle holds there.  A horizontal speed of at least ``WING_MIN_FRACTION`` of
        ``max_speed_mps`` (WPNAV_SPEED) is flown on the wing instead, as a course, speed and climb
        rate (:meth:`_set_wing_velocity`; not with a position, nor after a transition to MC); a
        slower one that arrives on the wing first brakes the vehicle to a hover.

        Parameters
        ----------
        vn, ve, vd : float
            Velocity, m/s (NED).  Hovering, clamped to ``axial_max_speed_mps`` horizontally (Q_WP_SPEED),
            ``climb_rate_mps`` up and ``descent_rate_mps`` down; the hold point does not descend
            below ``TGT_MIN_ALT``.  Clamping is reported, at most once a second.
        yaw_rad, yaw_rate_radps : float, optional
            Heading (rad from north) turned to at ``YAW_RATE_MAX_DEGPS``, or a heading rate
            (clamped to it); neither: the heading is kept.
        position_ned : sequence of 3 float, optional
            A position the velocity is fed forward from (pos+vel setpoints): the hold point is
            put there, then moves at the velocity; farther than ``FEED_FORWARD_MAX_M`` it is a
            :meth:`goto` (the velocity unused).

        Returns
        -------
        CommandResult
            Denied for values that are not finite; refused when not flying, and while the guided
            breach action flies to the fence return point (until the breach is over).
        """
        vals = [vn, ve, vd] + [v for v in (yaw_rad, yaw_rate_radps) if v is not None]
        if position_ned is not None:
            vals += list(position_ned)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            return CommandResult(False, "velocity setpoint not finite", denied=True)
        if not self.armed or self.phase in (GROUND, LANDING):
            return CommandResult(False, "not flying (arm and take off first)")
        if self.phase == TAKEOFF:
            return CommandResult(False, "taking off: velocity setpoints once the climb is over")
        if self._fence_returning and self._fence_breach is not None:
            return CommandResult(False, "fence breach: flying to the return point (choose a mode to take over)")
        pos = self._last.position_ned_m if self._last is not None else self.hold
        if position_ned is not None:
            res = self.target_allowed(float(position_ned[2]))
            if res.accepted:
                res = self.fence_allows(*[float(v) for v in position_ned])
            if not res.accepted:
                return res
            if float(np.hypot(position_ned[0] - pos[0], position_ned[1] - pos[1])) > FEED_FORWARD_MAX_M:
                return self.goto(*[float(v) for v in position_ned])
        vn, ve, vd = float(vn), float(ve), float(vd)
        lim_h, why = self.p.axial_max_speed_mps, []
        vh = math.hypot(vn, ve)
        if position_ned is None and self.forward_allowed and vh >= WING_MIN_FRACTION * self.p.max_speed_mps:
            return self._set_wing_velocity(vn, ve, vd, pos)
        self._end_wing()
        if vh > lim_h:
            vn, ve = vn * lim_h / vh, ve * lim_h / vh
            why.append(f"horizontal {vh:.1f} to {lim_h:g} m/s (Q_WP_SPEED)")
        vd = self._clamp_vertical_mps(vd, why)
        rate_max = math.radians(YAW_RATE_MAX_DEGPS)
        if yaw_rate_radps is not None and abs(yaw_rate_radps) > rate_max:
            why.append(f"yaw rate {math.degrees(abs(yaw_rate_radps)):.0f} to {YAW_RATE_MAX_DEGPS:g} deg/s")
            yaw_rate_radps = math.copysign(rate_max, yaw_rate_radps)
        if why:
            self._say_limited("velocity clamped", 4, "velocity setpoint clamped: " + ", ".join(why))
        self.mode = Mode.GUIDED
        if self._vel is None or position_ned is not None or self.phase not in (HOLD, ARRIVE):
            if self._on_the_wing():
                self._say_limited("velocity on the wing", 5, "velocity setpoint: back to axial flight first")
                self._hold_point(self._stop_point(pos))   # brakes as an arrival; flown once slow (_fly_velocity)
            else:
                if position_ned is not None:
                    if self._ff is None or self._vel is None:
                        self._ff_lead = np.zeros(3)
                    self._ff = np.array(position_ned, float)
                    self.hold = self._ff + self._ff_lead
                elif self._vel is None or self.phase != HOLD:
                    # from a hold: start at the hold point; from a leg: where the vehicle is
                    self.hold = np.array(pos if self.target is not None or self.phase != HOLD else self.hold, float)
                self.phase, self.target, self.forward_trip = HOLD, None, False
        if position_ned is None:
            self._ff = None
        self._vel_stopped = False
        self._vel = (vn, ve, vd)
        self._vel_until = self.t + VELOCITY_TIMEOUT_S
        self._yaw_cmd = None if yaw_rad is None else wrap_pi(float(yaw_rad))
        self._yaw_rate_cmd = None if yaw_rate_radps is None else float(yaw_rate_radps)
        return CommandResult(True)

    def _clamp_vertical_mps(self, vd: float, why: list) -> float:
        """A commanded down velocity (m/s) within the climb and descent rates; a clamp is noted in ``why``."""
        if vd < -self.p.climb_rate_mps:
            why.append(f"climb {-vd:.1f} to {self.p.climb_rate_mps:g} m/s (Q_WP_SPEED_UP)")
            return -self.p.climb_rate_mps
        if vd > self.p.descent_rate_mps:
            why.append(f"descent {vd:.1f} to {self.p.descent_rate_mps:g} m/s (Q_LAND_SPEED)")
            return self.p.descent_rate_mps
        return vd

    def _set_wing_velocity(self, vn: float, ve: float, vd: float, pos) -> CommandResult:
        """A velocity flown on the wing (:meth:`set_velocity` at ``WING_MIN_FRACTION`` of
        ``max_speed_mps`` or more): a leg towards a target kept far ahead along the course
        (planned as any leg: faced hovering, departed, turned at the bank limit, crabbed), at the
        speed (clamped to WPNAV_SPEED), the target's height moving at the climb rate.  The heading
        is the course's (yaw setpoints are not flown on the wing).  Without a new setpoint for
        ``VELOCITY_TIMEOUT_S`` the vehicle stops (braking to a hover) and holds."""
        why = []
        vh = math.hypot(vn, ve)
        speed = min(vh, self.p.max_speed_mps)
        if vh > speed:
            why.append(f"speed {vh:.1f} to {speed:g} m/s (WPNAV_SPEED)")
        vd = self._clamp_vertical_mps(vd, why)
        if why:
            self._say_limited("velocity clamped", 4, "velocity setpoint clamped: " + ", ".join(why))
        course = math.atan2(ve, vn)
        self.mode = Mode.GUIDED
        if self._wing is None:
            self._wing_down = float(pos[2])
            self._goto(*self._wing_target(pos, course, speed), None)   # (ends hover velocity and yaw setpoints)
            self._speed_saved = self.speed_cmd
        self.speed_cmd = speed
        self._wing = (course, speed, vd)
        self._vel, self._ff, self._vel_stopped = None, None, False
        self._vel_until = self.t + VELOCITY_TIMEOUT_S
        return CommandResult(True)

    def _wing_target(self, pos, course: float, speed: float) -> tuple:
        """The target a wing-borne velocity steers for: twice the stopping distance (at least
        150 m) ahead along the course, so that no arrival starts, at the moving height reference."""
        far = max(2.0 * self.stopping_distance_m(speed), 150.0)
        return (float(pos[0]) + far * math.cos(course), float(pos[1]) + far * math.sin(course), self._wing_down)

    def _stop_point(self, pos) -> np.ndarray:
        """Where a vehicle on the wing comes to a hover braking from now: the envelope's stopping
        distance ahead along its track (a stop where it is would be flown back to hovering)."""
        tr = self._last
        vn, ve = (float(tr.velocity_ned_mps[0]), float(tr.velocity_ned_mps[1])) if tr is not None else (0.0, 0.0)
        vg = math.hypot(vn, ve)
        if vg < 1.0:
            return np.array(pos, float)
        d = self.stopping_distance_m(vg)
        return np.array([pos[0] + d * vn / vg, pos[1] + d * ve / vg, pos[2]], float)

    def _end_wing(self):
        """A wing-borne velocity is over: the commanded speed it replaced is back."""
        if self._wing is not None:
            self._wing = None
            if self._speed_saved is not None:
                self.speed_cmd = self._speed_saved
            self._speed_saved = None

    def _fly_wing(self, pos, dt: float):
        """Keep a wing-borne velocity's target ahead on its course (update; see :meth:`_set_wing_velocity`)."""
        if self.mode != Mode.GUIDED or self.phase not in (ALIGN, DEPART, FORWARD):
            if self.mode == Mode.GUIDED and self.phase == ARRIVE:
                self._replan = False
                self._hold_point(pos)      # (a full circle flown: brake here, not at the far target)
            self._end_wing()
            return
        if self.t > self._vel_until:
            self._end_wing()
            self._hold_point(self._stop_point(pos))
            self._say(5, "velocity setpoint timed out: stopping")
            return
        course, speed, vd = self._wing
        down = self._wing_down + vd * dt
        floor = self.home[2] - self.p.target_min_alt_m
        if vd > 0.0 and down > floor:
            down = max(self._wing_down, floor)
        self._wing_down = down
        self.target = np.array(self._wing_target(pos, course, speed))

    def set_heading(self, yaw_rad: float | None = None, yaw_rate_radps: float | None = None) -> CommandResult:
        """The hover heading reference of a position setpoint (rad from north), or a heading rate
        (rad/s, at most ``YAW_RATE_MAX_DEGPS``); flown while hovering, on an axial leg and once an
        arrival from the wing has braked to the axial speed (on a forward leg the leg sets the
        heading).  The next goto without one keeps its own heading."""
        vals = [v for v in (yaw_rad, yaw_rate_radps) if v is not None]
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            return CommandResult(False, "yaw setpoint not finite", denied=True)
        if not self.armed or self.phase in (GROUND, LANDING):
            return CommandResult(False, "not flying (arm and take off first)")
        rate_max = math.radians(YAW_RATE_MAX_DEGPS)
        if yaw_rate_radps is not None and abs(yaw_rate_radps) > rate_max:
            self._say_limited("yaw rate clamped", 4, f"yaw rate setpoint clamped: {math.degrees(abs(yaw_rate_radps)):.0f}"
                                                     f" to {YAW_RATE_MAX_DEGPS:g} deg/s")
            yaw_rate_radps = math.copysign(rate_max, yaw_rate_radps)
        self._yaw_cmd = None if yaw_rad is None else wrap_pi(float(yaw_rad))
        self._yaw_rate_cmd = None if yaw_rate_radps is None else float(yaw_rate_radps)
        self._vel_until = self.t + VELOCITY_TIMEOUT_S     # a yaw rate times out as a velocity does
        return CommandResult(True)

    def _fly_velocity(self, pos, dt: float):
        """Move the hold point at the velocity setpoint (update, phase HOLD; see :meth:`set_velocity`)."""
        if self.mode != Mode.GUIDED or self.phase not in (HOLD, ARRIVE):
            self._vel = None               # another mode, a landing, a new leg: the setpoint is over
            return
        if self.phase == ARRIVE:
            # braking from the wing: fly the velocity once slow, from where the vehicle is
            if self.forward_trip and (self.v_ref > 0.5 or self._last.airspeed_mps > self.p.axial_max_speed_mps):
                return
            self.phase, self.target, self.forward_trip = HOLD, None, False
            self.hold = np.array(pos, float)
        if self.t > self._vel_until:
            self._vel = None
            self._vel_stopped = True
            self._yaw_rate_cmd = None
            self._say(5, "velocity setpoint timed out: holding")
            return
        vn, ve, vd = self._vel
        h = self.hold if self._ff is None else self._ff
        self._move_hold(h, vn, ve, vd, dt)
        if self._ff is not None:
            # pos+vel: the hold point leads the moving position by the integrated tracking error, so
            # that the vehicle is on it, not a velocity's lag behind it
            lead, k = self._ff_lead, dt / FEED_FORWARD_TRIM_S
            lead += k * (h - pos)
            n = float(np.linalg.norm(lead))
            cap = self.p.axial_max_speed_mps / self.p.position_gain_per_s
            if n > cap:
                lead *= cap / n
            self.hold = h = h + lead
        self._leash(h, pos)

    def _move_hold(self, h, vn: float, ve: float, vd: float, dt: float) -> bool:
        """Move the hold point ``h`` (in place) at a NED velocity (m/s) for ``dt`` (s); it descends
        no lower than ``TGT_MIN_ALT``.  Returns False when that floor stopped a descent."""
        h[0] += vn * dt
        h[1] += ve * dt
        down = h[2] + vd * dt
        floor = self.home[2] - self.p.target_min_alt_m
        stopped = vd > 0.0 and down > floor
        if stopped:
            down = max(float(h[2]), floor)   # no lower than TGT_MIN_ALT (nor higher than it was)
        h[2] = down
        return not stopped

    def _leash(self, h, pos):
        """Keep the hold point ``h`` (in place) within the carrot of the vehicle at ``pos``: a
        moving hold point cannot run away in a wind the vehicle cannot beat."""
        leash = self.p.axial_max_speed_mps / self.p.position_gain_per_s
        dn, de, dd = float(h[0] - pos[0]), float(h[1] - pos[1]), float(h[2] - pos[2])
        d = math.sqrt(dn * dn + de * de + dd * dd)
        if d > leash:
            f = leash / d
            h[0], h[1], h[2] = pos[0] + dn * f, pos[1] + de * f, pos[2] + dd * f

    # ------------------------------------------------------------------ manual input
    def set_sticks(self, roll: float | None = None, pitch: float | None = None, throttle: float | None = None,
                   yaw: float | None = None) -> CommandResult:
        """Manual input: a virtual joystick, flown in ``MANUAL_MODES`` (QHOVER, LOITER) while hovering.

        Hovering in those modes the sticks move the hold point: roll and pitch at up to
        ``pilot_speed_mps`` (Q_LOIT_SPEED, at most Q_WP_SPEED) along the heading's right and forward
        axes, throttle at up to ``pilot_climb_mps`` up (Q_VELZ_MAX) or ``pilot_descent_mps`` down
        (Q_VELZ_MAX_DN; no lower than TGT_MIN_ALT), and yaw turns the heading at up to
        ``YAW_RATE_MAX_DEGPS``; within ``STICK_DEADBAND`` of centre an axis commands nothing, and
        with every stick centred the vehicle holds where the hold point stopped.  Taking off,
        landing, in other modes and on the wing the sticks are ignored (a mode change on the wing
        brakes to a hover first, as an arrival; the sticks fly, from where the vehicle is, once
        its reference speed is down).

        Parameters
        ----------
        roll, pitch, throttle, yaw : float, optional
            Deflections from centre, -1..1 (clamped): roll right, pitch forward, throttle up
            (0 holds the height) and yaw right (clockwise seen from above) positive.  None leaves
            the axis as it is; an axis not set for ``STICK_TIMEOUT_S`` of sim time reads centred.

        Returns
        -------
        CommandResult
            Denied for a value that is not a finite number (nothing changes); refused (FAILED)
            after an RC failsafe until a mode is chosen (:meth:`rc_link_lost`); else accepted in any
            mode.
        """
        vals = (roll, pitch, throttle, yaw)
        for v in vals:
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v)):
                return CommandResult(False, "stick input not finite", denied=True)
        if self.rc_failsafe:
            return CommandResult(False, "RC failsafe: choose a mode to fly the sticks again")
        for k, v in enumerate(vals):
            if v is not None:
                self._sticks[k] = min(1.0, max(-1.0, float(v)))
                self._stick_t[k] = self.t
        return CommandResult(True)

    def sticks(self) -> tuple:
        """The stick deflections in force, ``(roll, pitch, throttle, yaw)`` in -1..1 (see
        :meth:`set_sticks`); an axis not set for ``STICK_TIMEOUT_S`` of sim time reads 0 (centred)."""
        t = self.t
        return tuple(v if t - ts <= STICK_TIMEOUT_S else 0.0 for v, ts in zip(self._sticks, self._stick_t))

    def _stick_brake(self, pos):
        """The sticks are centred: hold where braking at ``acceleration_mps2`` stops the vehicle, when
        that is nearer than the hold point (the moving hold point leads the vehicle by up to the
        carrot, 6 m at 3 m/s, which it would fly on to)."""
        v = self._last.velocity_ned_mps.tolist()
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        k = speed / (2.0 * self.p.acceleration_mps2)           # stopping distance over speed, s
        stop = [float(pos[i]) + k * v[i] for i in range(3)]
        floor = self.home[2] - self.p.target_min_alt_m
        stop[2] = min(stop[2], max(floor, float(pos[2])))
        if math.dist(stop, pos.tolist()) < math.dist(self.hold.tolist(), pos.tolist()):
            self.hold = np.array(stop)

    def _fly_sticks(self, pos, dt: float):
        """Move the hold point and set the heading rate by the sticks (update, in ``MANUAL_MODES``)."""
        s, t = self._sticks, self.t
        for k in range(4):
            if s[k] != 0.0 and t - self._stick_t[k] > STICK_TIMEOUT_S:
                s[k] = 0.0                 # a stale joystick is a centred one
                self._say_limited("sticks lost", 4, "manual input lost: sticks centred")
        roll, pitch, thr, yaw = (_deadband(v) for v in s)
        centred = roll == 0.0 and pitch == 0.0 and thr == 0.0 and yaw == 0.0
        if self.phase == ARRIVE and not centred and self.target is not None and not (
                self.forward_trip and self.v_ref > 0.5):
            # a hold chosen on the wing has braked to a hover (the reference speed down, the hover
            # sets flying it; HOLD flies the axial sets only): the sticks fly from where it is
            self.phase, self.hold, self.target, self.forward_trip = HOLD, np.array(pos, float), None, False
        if self.phase != HOLD or self._vel is not None or self._wing is not None:
            return                         # taking off, landing, braking from the wing: not yet
        if centred:
            if self._stick_moved:
                self._stick_moved = False
                self._stick_brake(pos)
            return
        self._stick_flying = True
        # (a yaw stick alone leaves the hold point: centred after it, there is no braking to do)
        self._stick_moved = self._stick_moved or roll != 0.0 or pitch != 0.0 or thr != 0.0
        psi = self.heading_ref if self.heading_ref is not None else wing_heading(self._last.quaternion)
        n = math.hypot(roll, pitch)
        if n > 1.0:                        # a diagonal stick is no faster than a straight one
            roll, pitch = roll / n, pitch / n
        vmax = min(self.p.pilot_speed_mps, self.p.axial_max_speed_mps)
        c, sn = math.cos(psi), math.sin(psi)
        vn, ve = vmax * (pitch * c - roll * sn), vmax * (pitch * sn + roll * c)
        vd = -thr * (self.p.pilot_climb_mps if thr > 0.0 else self.p.pilot_descent_mps)
        if not self._move_hold(self.hold, vn, ve, vd, dt):
            self._say_limited("sticks floor", 4, f"manual descent stopped at {self.p.target_min_alt_m:g} m "
                                                 f"(TGT_MIN_ALT): land with QLAND")
        self._leash(self.hold, pos)
        self._stick_yaw_rate = yaw * math.radians(YAW_RATE_MAX_DEGPS)

    def _fly_heading(self, dt: float):
        """Turn the heading reference by the yaw or yaw-rate setpoint (hovering)."""
        if self._yaw_rate_cmd is not None and self.t > self._vel_until:
            self._yaw_rate_cmd = None          # the stream stopped: keep the heading reached
        if self._yaw_rate_cmd is not None:
            self.heading_ref = wrap_pi(self.heading_ref + self._yaw_rate_cmd * dt)
        elif self._yaw_cmd is not None:
            self._slew_heading(wrap_pi(self._yaw_cmd - self.heading_ref), YAW_RATE_MAX_DEGPS, dt)

    def set_speed(self, speed_mps: float) -> CommandResult:
        if not np.isfinite(speed_mps) or speed_mps <= 0:
            return CommandResult(False, "speed must be positive", denied=True)
        self.speed_cmd = min(float(speed_mps), self.p.max_speed_mps)
        return CommandResult(True)

    def transition(self, to_forward: bool) -> CommandResult:
        """To MC: stop forward flight (hold here) and fly later gotos in axial flight; to FW: allow
        forward flight again for gotos beyond the transition distance (it is entered by a goto)."""
        if not self.armed or self.phase in (GROUND, LANDING, TAKEOFF):
            return CommandResult(False, "not flying")
        self.forward_allowed = bool(to_forward)
        if not to_forward and self.phase in (DEPART, FORWARD, ALIGN):
            self._hold_here()
        return CommandResult(True)

    # ------------------------------------------------------------------ missions (autopilot.mission)
    def set_mission(self, items) -> CommandResult:
        """Replace the mission with ``items`` (:class:`autopilot.mission.MissionItem`); all or nothing.

        In AUTO the new mission is flown from its first item.
        """
        why = self.mission.load(items)
        if why:
            return CommandResult(False, why, denied=True)
        if self.mode == Mode.AUTO and not self.mission.items:
            self.set_mode(Mode.LOITER)
        return CommandResult(True)

    def clear_mission(self) -> CommandResult:
        """Remove the mission; in AUTO the vehicle holds where it is (LOITER)."""
        self.mission.clear()
        if self.mode == Mode.AUTO:
            self.set_mode(Mode.LOITER)
        return CommandResult(True)

    def set_mission_current(self, seq: int) -> CommandResult:
        """Make item ``seq`` current (in AUTO it is flown at once)."""
        if not self.mission.items:
            return CommandResult(False, "no mission")
        if not self.mission.set_current(int(seq)):
            return CommandResult(False, f"no mission item {seq}", denied=True)
        return CommandResult(True)

    # ------------------------------------------------------------------ parameters (autopilot.parameters)
    def parameters(self) -> dict:
        """Ground-station name -> current value of every tunable (see :mod:`autopilot.parameters`)."""
        return _params.values_of(self.p)

    def set_parameter(self, name: str, value) -> CommandResult:
        """Validate and apply one parameter in flight; refused (no change) with the reason."""
        return self._set_parameters({name: value})

    def set_parameters(self, changes: dict) -> CommandResult:
        """Validate and apply several parameters together (all or nothing), e.g. a persona's parameter
        that stands for more than one of ours (:mod:`autopilot.mavlink.persona`)."""
        return self._set_parameters(dict(changes))

    def _set_parameters(self, changes: dict) -> CommandResult:
        try:
            new = _params.apply_values(self.p, changes)
        except _params.ParamRefused as exc:
            return CommandResult(False, str(exc), denied=True)
        old, self.p = self.p, new
        if new.guidance_profile != old.guidance_profile:
            self._tables = None          # the profile's own gain sets (GainSetParams.profile)
        # values copied out of the parameters at start follow them
        if self.speed_cmd >= old.max_speed_mps - 1e-9 or self.speed_cmd > new.max_speed_mps:
            self.speed_cmd = new.max_speed_mps
        if self.phase != TAKEOFF:
            self.takeoff_alt = new.takeoff_altitude_m
        return CommandResult(True)

    def save_parameters(self, path):
        """Write the tunables to a ``NAME VALUE`` text file (ArduPilot .parm style)."""
        _params.write_file(path, self.parameters())

    def load_parameters(self, path, skip_sim: bool = False):
        """Read a ``NAME VALUE`` file and apply it all or nothing; ValueError ``file:line: why``.

        Read-only entries (SYSID_THISMAV, as in a file saved by a ground station) are skipped, and
        with ``skip_sim`` the simulation's SIM_* entries (the host applies those: not the core's).
        """
        changes = {}
        for name, value, line in _params.read_file(path):
            d = _params.BY_NAME.get(name)
            if d is not None and d.readonly:
                continue
            if skip_sim and name in _params.SIM_BY_NAME:
                continue
            try:
                _params.check_value(name, value)
            except _params.ParamRefused as exc:
                raise ValueError(f"{path}:{line}: {exc}") from None
            changes[name] = value
        res = self._set_parameters(changes)
        if not res.accepted:
            raise ValueError(f"{path}: {res.reason}")

    # ------------------------------------------------------------------ failsafes
    def _failsafe(self, action: int, kind: str, what: str, param: str) -> CommandResult:
        """Perform the ``kind`` failsafe's ``action`` (0 none, 1 RTL, 2 land, 3 hold, 4 guided to the
        fence return point) for ``what``."""
        if not self.armed or self.phase in (GROUND, LANDING):
            return CommandResult(False, "not flying: no failsafe action")
        if action == 0:
            self._say(4, f"{kind} failsafe: {what} ({param} 0: no action)")
            return CommandResult(False, f"{param} is 0")
        res, name = CommandResult(False), "land"
        if action == 1:
            res, name = self.return_to_launch(), "RTL"
        if action == 2 or (action == 1 and not res.accepted):
            res, name = self.land(), "land"
        elif action == 3:
            res, name = self.set_mode(Mode.QHOVER), "hold"
        elif action == 4:
            res, name = self._fly_to_return_point(), "guided to the return point"
            if not res.accepted:
                res, name = self.land(), "land"
        self._say(2, f"{kind} failsafe: {what}, {name}")
        return res

    def gcs_link_lost(self) -> CommandResult:
        """The ground station's heartbeat is lost: perform FS_GCS_ACTION if armed and flying.

        Returns accepted when an action was taken.  Until :meth:`gcs_link_restored`,
        ``gcs_failsafe`` is True (the MAVLink face then refuses commands).
        """
        res = self._failsafe(int(self.p.fs_gcs_action), "GCS", "heartbeat lost", "FS_GCS_ACTION")
        if res.accepted:
            self.gcs_failsafe = True
        return res

    def gcs_link_restored(self) -> CommandResult:
        """The heartbeat is back: commands are obeyed again; the failsafe mode stays until changed."""
        was = self.gcs_failsafe
        self.gcs_failsafe = False
        if was:
            self._say(5, "GCS heartbeat restored")
        return CommandResult(True)

    def rc_link_lost(self, stage: int) -> CommandResult:
        """Manual input that flew QHOVER / QLOITER / LOITER stopped: the RC failsafe's short (``stage``
        1, after FS_SHORT_TIMEOUT) or long (2, after FS_LONG_TIMEOUT) event, as ArduPlane's in its Q
        modes.

        The MAVLink face times the input and calls this (it knows the persona's words).  The short
        event lands (QLAND) unless FS_SHORT_ACTN is 3 (disabled); the long one, still in a manual mode
        (the short one disabled), flies FS_LONG_ACTN: 0 or 1 RTL, 2 land.  THR_FAILSAFE 0: no RC
        failsafe; 2: the event is reported, nothing done (the vehicle holds where it is: centred
        sticks hold).  After an event the sticks are not flown again until a mode is chosen
        (:meth:`set_mode`), as ArduPilot gives control back only on a mode change.

        Returns
        -------
        CommandResult
            Accepted when the event happened (acted on, or reported only: ``reason`` "reported"),
            with the action's name in ``reason`` ("land", "RTL"); refused when nothing happened.
        """
        p = self.p
        if not p.rc_fs_enable:
            return CommandResult(False, "THR_FAILSAFE 0: no RC failsafe")
        if self.mode not in MANUAL_MODES or not self.armed or self.phase in (GROUND, LANDING):
            return CommandResult(False, "not flying a manual mode: no RC failsafe")
        if stage == 1:
            if int(p.rc_fs_short_act) == 3:
                return CommandResult(False, "FS_SHORT_ACTN 3: short failsafe disabled")
            action, param = 2, "FS_SHORT_ACTN"
        else:
            action, param = (2 if int(p.rc_fs_long_act) == 2 else 1), "FS_LONG_ACTN"
        self.rc_failsafe = True
        if p.rc_fs_enable == 2:
            self._say(4, "RC failsafe: manual input lost (THR_FAILSAFE 2: no action)")
            return CommandResult(True, "reported")
        res = self._failsafe(action, "RC", "manual input lost", param)
        self.rc_failsafe = True           # (a hold's set_mode cleared it)
        if not res.accepted:
            return CommandResult(False, res.reason)
        return CommandResult(True, "land" if self.mode == Mode.QLAND else self.mode.name)

    def rc_link_restored(self) -> CommandResult:
        """Manual input is back after an RC failsafe: said; the sticks fly again once a mode is chosen."""
        if self.rc_failsafe:
            self._say(5, "RC failsafe: manual input back; choose a mode to fly the sticks again")
        return CommandResult(True)

    def setpoint_stream_lost(self) -> CommandResult:
        """A stream of position setpoints (GUIDED/offboard) stopped: perform FS_SP_ACTION.

        Control returns to the ground station at once: a new mode and new setpoints are obeyed.
        """
        if self.mode != Mode.GUIDED:
            return CommandResult(False, "not in GUIDED: no setpoint failsafe")
        if self._fence_returning:
            return CommandResult(False, "flying to the fence return point: no setpoint failsafe")
        return self._failsafe(int(self.p.fs_sp_action), "Setpoint", "stream lost", "FS_SP_ACTION")

    def estimator_failsafe(self, what: str) -> CommandResult:
        """The state estimate cannot be trusted (the estimator failsafe): STATUSTEXT "EKF variance"
        (ArduCopter's words), then FS_EKF_ACTION: 0 report only, 1 land (vertically, where the
        estimate says the vehicle is)."""
        self._say(2, "EKF variance")
        return self._failsafe(2 if int(self.p.fs_ekf_action) == 1 else 0, "EKF", what, "FS_EKF_ACTION")

    def estimator_failsafe_cleared(self):
        """The estimator's figures are below the threshold again (the failsafe's mode stays)."""
        self._say(5, "EKF failsafe cleared")

    def dead_reckoning(self, started: bool):
        """The estimate has lost (True) or regained (False) its GPS position: ArduCopter's
        "Dead Reckoning started" / "Dead Reckoning stopped". The vehicle flies on as it was (a hold
        holds on the dead-reckoned estimate)."""
        self._say(2 if started else 5, "Dead Reckoning started" if started else "Dead Reckoning stopped")

    def dead_reckoning_timeout(self, seconds: float) -> CommandResult:
        """Dead reckoning for FS_DR_TIMEOUT: FS_DR_ENABLE's action (0 none, 1 land)."""
        return self._failsafe(2 if int(self.p.fs_dr_enable) == 1 else 0, "EKF",
                              f"dead reckoning for {seconds:.0f} s", "FS_DR_ENABLE")

    def _check_battery(self, truth):
        """Low and critical state-of-charge failsafes (BATT_LOW_PCT / BATT_CRT_PCT), debounced."""
        p = self.p
        soc = 100.0 * float(truth.battery_soc)
        if soc >= p.batt_low_pct and soc >= p.batt_crt_pct:      # the usual case: neither level reached
            self._batt_timer[0] = self._batt_timer[1] = 0.0
            return
        for level, pct, action, name in ((1, p.batt_low_pct, p.batt_fs_low_act, "BATT_FS_LOW_ACT"),
                                         (2, p.batt_crt_pct, p.batt_fs_crt_act, "BATT_FS_CRT_ACT")):
            if pct <= 0.0 or soc >= pct:
                self._batt_timer[level - 1] = 0.0
                continue
            self._batt_timer[level - 1] += self.dt
            if self._batt_level < level and self._batt_timer[level - 1] >= p.batt_low_timer_s:
                self._batt_level = level
                what = f"{'critical' if level == 2 else 'low'} ({soc:.0f} %)"
                if self.phase in (GROUND, LANDING):
                    self._say(2, f"Battery {what}")
                elif level == 1 or int(action) != 1 or self.mode != Mode.RTL:
                    self._failsafe(int(action), "Battery", what, name)

    # ------------------------------------------------------------------ safe targets, crash check, reboot
    #: crash check: touching the ground, tilted more than this from the resting attitude...
    CRASH_TILT_DEG = 60.0
    #: ...and slower than this...
    CRASH_SPEED_MPS = 2.0
    #: ...for this long is a crash
    CRASH_TIME_S = 1.0

    def target_allowed(self, down_m: float, what: str = "target") -> CommandResult:
        """Whether a target at ``down_m`` is high enough: at least ``TGT_MIN_ALT`` above home.

        The one altitude check of every way a target arrives: :meth:`goto` (and so setpoints,
        DO_REPOSITION and guided waypoints), :meth:`takeoff` and mission items at upload
        (:meth:`autopilot.mission.MissionRunner.load`). Landing is not checked.

        Parameters
        ----------
        down_m : float
            Down coordinate of the target, m (local NED).
        what : str
            What asks for it, for the reason (``"target"``, ``"take-off"``, ``"item 3"``).

        Returns
        -------
        CommandResult
            Accepted, or refused (``denied``) with the altitude asked and the minimum, both above home.
        """
        alt = float(self.home[2] - down_m)
        lim = float(self.p.target_min_alt_m)
        if alt >= lim - 1e-3:            # 1 mm: float32 altitudes AMSL of exactly the minimum pass
            return CommandResult(True)
        if not math.isfinite(alt):
            return CommandResult(False, f"{what} altitude not finite", denied=True)
        return CommandResult(False, f"{what} altitude {alt:.1f} m above home is below the minimum {lim:g} m "
                                    f"(TGT_MIN_ALT)", denied=True)

    def rtl_down_m(self) -> float:
        """The down coordinate RTL flies home at: the current altitude, at least ``TGT_MIN_ALT`` above home."""
        down = self._last.position_ned_m[2] if self._last is not None else self.home[2] - self.takeoff_alt
        return float(min(float(down), self.home[2] - self.p.target_min_alt_m))

    @property
    def crashed(self) -> bool:
        """A crash is latched: disarmed, arming refused until :meth:`reboot`."""
        return self.crash_reason is not None

    def simulation_event(self, text: str) -> bool:
        """A simulation event (the loop's ``on_event``; the headless driver's crash check).

        A crash (``"crash: ..."``) is noted for the report the crash check makes at the next
        update, where ``truth.crashed`` shows it: True (the autopilot reports it). Other events
        are not the autopilot's: False.
        """
        text = str(text)
        if not text.startswith("crash"):
            return False
        self._crash_cause = text.split(":", 1)[1].strip() if ":" in text else text
        return True

    def reboot(self, plant_reset: bool = False) -> CommandResult:
        """Restart the autopilot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN): disarmed, QHOVER, the crash
        latch cleared; the parameters and the mission are kept (the mission from its first item).

        Parameters
        ----------
        plant_reset : bool
            The host puts the vehicle back at rest at home with the reboot (the SITL does, as
            ArduPilot's SITL restarts its physics): no condition. Otherwise the vehicle must be at
            rest on the ground, and the simulator's crash flag, still set, is not a new crash.

        Refused while armed (as ArduPilot).
        """
        if self.armed:
            return CommandResult(False, "disarm before rebooting")
        tr = self._last
        if not plant_reset and tr is not None and (
                tr.contacts == 0 or float(np.linalg.norm(tr.velocity_ned_mps)) > 0.5):
            return CommandResult(False, "reboot at rest on the ground only")
        was = self.crash_reason
        items, msgs = list(self.mission.items), self._messages
        fence, rally = self.fence, self.rally
        self.__init__(self.vehicle, self.home, self.p, self.sets)
        self._messages = msgs
        self.fence, self.rally = fence, rally
        self.mission.load(items)
        if not plant_reset and tr is not None:
            self._last = tr
            self._sim_crash_seen = bool(tr.crashed)
        self._say(5, "rebooted: crash cleared" if was else "rebooted")
        return CommandResult(True)

    def _resting_up_axis(self) -> tuple:
        """The body axis that points up when the vehicle rests on its gear (from its resting state):
        about body x for the tail-sitter, about -z for the quadplane."""
        from sitl.physics.rigid_body import quat_to_dcm
        q = np.asarray(self.vehicle.resting_state()[6:10], float)
        R = quat_to_dcm(*(q / np.linalg.norm(q)))
        return tuple(float(v) for v in -R[2])

    def _tilt_deg(self, truth) -> float:
        """Angle between the resting up axis and the vertical, deg (0 upright, 180 upside down)."""
        w, x, y, z = truth.quaternion.tolist()
        ux, uy, uz = self._up_body
        # the up axis's down component: the body-to-NED rotation's third row times it
        d = 2.0 * (x * z - w * y) * ux + 2.0 * (y * z + w * x) * uy + (w * w - x * x - y * y + z * z) * uz
        return math.degrees(math.acos(max(-1.0, min(1.0, -d))))

    def _check_crash(self, truth):
        """The crash check, first in every update (as ArduPilot's): the simulator's crash flag, or,
        while armed, touching the ground tilted more than ``CRASH_TILT_DEG`` from the resting
        attitude and slower than ``CRASH_SPEED_MPS`` for ``CRASH_TIME_S``, latches a crash."""
        if truth.contacts == 0 and not truth.crashed:          # flying: the usual case
            self._sim_crash_seen = False
            self._tipped_s = 0.0
            return
        if truth.crashed:
            if not self._sim_crash_seen:
                self._sim_crash_seen = True
                if self.crash_reason is None:
                    self._crash(self._crash_cause or "the simulator reported a crash")
                return
        else:
            self._sim_crash_seen = False
        if not self.armed:
            self._tipped_s = 0.0
            return
        tilt = self._tilt_deg(truth)
        vn, ve, vd = truth.velocity_ned_mps.tolist()
        if tilt > self.CRASH_TILT_DEG and vn * vn + ve * ve + vd * vd < self.CRASH_SPEED_MPS ** 2:
            self._tipped_s += self.dt
            if self._tipped_s >= self.CRASH_TIME_S - 1e-9:
                self._crash(f"tipped over on the ground ({tilt:.0f} deg from upright)")
        else:
            self._tipped_s = 0.0

    def _crash(self, reason: str):
        """Latch a crash: the motors stop at once (disarmed), one EMERGENCY message; no arming until reboot()."""
        was_armed = self.armed
        self.crash_reason = reason
        self.armed = False
        self.phase = GROUND
        self.target = None
        self._tipped_s = 0.0
        self._say(0, f"Crash detected: {reason}" + (", disarmed" if was_armed else ""))

    # ------------------------------------------------------------------ geofence and rally points (autopilot.fence)
    def set_fence(self, fence: Fence) -> CommandResult:
        """Replace the fence's zones (and return point) with ``fence``'s; its altitude limits and the
        circle about home are the parameters' (FENCE_ALT_MAX, FENCE_ALT_MIN, FENCE_RADIUS, FENCE_TYPE)."""
        if not isinstance(fence, Fence):
            return CommandResult(False, "not a Fence", denied=True)
        if fence.return_point is not None and not all(
                math.isfinite(v) and abs(v) <= 1e5 for v in fence.return_point):
            return CommandResult(False, "fence return point not finite or more than 100 km from home", denied=True)
        self.fence = Fence(tuple(fence.zones), None if fence.return_point is None else
                           (float(fence.return_point[0]), float(fence.return_point[1])))
        self._fence_cache = None
        return CommandResult(True)

    def clear_fence(self) -> CommandResult:
        return self.set_fence(Fence())

    def set_rally(self, points) -> CommandResult:
        """Replace the rally points (:class:`autopilot.fence.RallyPoint`); RTL flies to the nearest."""
        pts = tuple(points)
        for r in pts:
            if not all(math.isfinite(v) and abs(v) <= 1e5 for v in (r.north, r.east)):
                return CommandResult(False, "rally point not finite or more than 100 km from home", denied=True)
        self.rally = pts
        return CommandResult(True)

    def clear_rally(self) -> CommandResult:
        return self.set_rally(())

    def set_fence_floor(self, enabled: bool) -> CommandResult:
        """Enforce the floor (FENCE_ALT_MIN) again, or not (DO_FENCE_ENABLE 2, ArduPilot's "disable
        the floor only"); a landing under FENCE_AUTOENABLE 2 drops it too."""
        self._fence_floor_off = not bool(enabled)
        return CommandResult(True)

    def fence_enabled(self) -> bool:
        """The fence is enforced now: FENCE_ENABLE 1, or FENCE_AUTOENABLE's state (1 and 2: from the
        end of a take-off (2: through a landing, without the floor), 1 until a landing starts; 3:
        while armed).  FENCE_ENABLE itself is not changed by the auto-enable (ArduPilot changes its
        enable state, not the stored parameter)."""
        p = self.p
        if p.fence_enable:
            return True
        if p.fence_autoenable == 3:
            return self.armed
        return p.fence_autoenable in (1, 2) and self._fence_auto and self.armed

    def fence_limits(self, floor: bool = True) -> Fence:
        """The fence in force: the limits FENCE_TYPE selects (cached): the uploaded zones (bit 4), the
        circle of FENCE_RADIUS about home (bit 2), the ceiling (bit 1) and the floor (bit 8, once
        climbed above it since arming; ``floor`` False leaves it out)."""
        use_floor = floor and self._fence_floor and not self._fence_floor_off
        c = self._fence_cache       # by identity: comparing the parameters by value each update costs
        if c is None or c[0] is not self.p or c[1] is not self.fence or c[2] != use_floor:
            p = self.p
            t = int(p.fence_type)
            zones = tuple(self.fence.zones) if t & FENCE_TYPE_POLYGON else ()
            if t & FENCE_TYPE_CIRCLE:
                zones += (Circle(float(self.home[0]), float(self.home[1]), float(p.fence_radius_m)),)
            ceiling = p.fence_alt_max_m if t & FENCE_TYPE_ALT_MAX else None
            low = p.fence_alt_min_m if use_floor and t & FENCE_TYPE_ALT_MIN and p.fence_alt_min_m > 0.0 else None
            lim = Fence(zones, self.fence.return_point).with_limits(ceiling, low, float(self.home[2]))
            self._fence_lim = lim
            self._fence_cache = (self.p, self.fence, use_floor)
            return lim
        return self._fence_lim

    def fence_allows(self, north_m: float, east_m: float, down_m: float | None, what: str = "target") -> CommandResult:
        """Whether a target lies at least ``FENCE_MARGIN`` inside the fence (always, with the fence not
        enforced: :meth:`fence_enabled`).

        Parameters
        ----------
        north_m, east_m : float
            The target, m (local NED).
        down_m : float or None
            Its down coordinate, m; None: the altitude limits are not checked (the current altitude).
        what : str
            What asks, for the reason.

        Returns
        -------
        CommandResult
            Accepted, or refused (``denied``) naming the limit.
        """
        if not self.fence_enabled():
            return CommandResult(True)
        f = self.fence_limits()
        if down_m is None:
            f = f.with_limits(None, None, f.home_down_m)
            down_m = f.home_down_m
        hits = f.breaches((north_m, east_m, down_m), self.p.fence_margin_m)
        if not hits:
            return CommandResult(True)
        return CommandResult(False, f"{what} outside the fence: {hits[0][1]} "
                                    f"(or within FENCE_MARGIN {self.p.fence_margin_m:g} m of it)", denied=True)

    def fence_status(self) -> FenceStatus:
        """The fence for telemetry (:class:`autopilot.api.FenceStatus`)."""
        enabled = self.fence_enabled()
        p = self.p
        present = enabled or bool(self.fence.zones) or bool(p.fence_autoenable)
        return FenceStatus(present, enabled, enabled and self._fence_breach is not None,
                           self._fence_breaches, self._fence_breach_type, self._fence_breach_t)

    def fence_return_point(self) -> tuple:
        """``(north, east, down)``, m: where the guided breach action (FENCE_ACTION 6, 7) flies.

        The uploaded return point (NAV_FENCE_RETURN_POINT); without one, the middle of the first
        inclusion zone's extent (ArduPlane takes the middle of the fence's extremes), or home.  The
        altitude: FENCE_RET_ALT above home, or with 0 midway between FENCE_ALT_MIN and FENCE_ALT_MAX
        (ArduPlane's rule), at least ``TGT_MIN_ALT``.  With FENCE_RET_RALLY 1 and rally points: the
        nearest rally point instead, at its own altitude if it has one.
        """
        p = self.p
        alt = p.fence_ret_alt_m if p.fence_ret_alt_m > 0.0 else 0.5 * (p.fence_alt_min_m + p.fence_alt_max_m)
        rally = nearest_rally(self.rally, self._last.position_ned_m if self._last is not None else self.home) \
            if p.fence_ret_rally else None
        if rally is not None:                  # FENCE_RET_RALLY 1: the nearest rally point, at its altitude
            n, e = rally.north, rally.east
            if rally.altitude_m is not None:
                alt = rally.altitude_m
        elif self.fence.return_point is not None:
            n, e = self.fence.return_point
        else:
            n, e = float(self.home[0]), float(self.home[1])
            for z in self.fence.zones:
                if z.inclusion:
                    if isinstance(z, Circle):
                        n, e = z.north, z.east
                    else:
                        ns, es = [v[0] for v in z.vertices], [v[1] for v in z.vertices]
                        n, e = 0.5 * (min(ns) + max(ns)), 0.5 * (min(es) + max(es))
                    break
        alt = max(alt, p.target_min_alt_m)
        return float(n), float(e), float(self.home[2] - alt)

    def _fly_to_return_point(self) -> CommandResult:
        """The guided breach action: fly to the fence return point in GUIDED and hover there (the
        fence does not refuse it: it is the way back)."""
        n, e, down = self.fence_return_point()
        res = self._goto_unfenced(n, e, down, None)
        # in GUIDED, but not the ground station's flight: a setpoint stream that stopped (it may be
        # what pushed the vehicle out) does not take over from it
        self._fence_returning = res.accepted
        return res

    def _update_fence_auto(self):
        """FENCE_AUTOENABLE: the end of a take-off enables the fence (1, 2); a landing disables it (1)
        or drops its floor (2).  Called from ``update`` (the phases are its)."""
        p = self.p
        if p.fence_autoenable not in (1, 2) or p.fence_enable:
            return
        if not self._fence_auto and self.phase not in (GROUND, TAKEOFF, LANDING):
            self._fence_auto, self._fence_floor_off = True, False
            self._say(6, f"Fence enabled (FENCE_AUTOENABLE {p.fence_autoenable}: take-off complete)")
        elif self._fence_auto and self.phase == LANDING and not self._fence_floor_off:
            if p.fence_autoenable == 1:
                self._fence_auto = False
                self._fence_breach = None
                self._say(6, "Fence disabled (FENCE_AUTOENABLE 1: landing)")
            else:
                self._fence_floor_off = True
                self._say(6, "Fence floor disabled (FENCE_AUTOENABLE 2: landing)")

    def _check_fence(self, truth):
        """The breach check (fence enforced, armed, every update): one message and FENCE_ACTION on a
        breach; the breach ends ``FENCE_CLEAR_M`` back inside."""
        pos = truth.position_ned_m
        p = self.p
        if not self._fence_floor and p.fence_alt_min_m > 0.0 and self.home[2] - pos[2] > p.fence_alt_min_m:
            self._fence_floor = True
        f = self.fence_limits()
        if self._fence_breach is not None:
            if f.distance_to_breach(pos) >= FENCE_CLEAR_M:
                self._fence_breach = None
                self._say(5, "Fence breach cleared")
            return
        if self.phase in (GROUND, TAKEOFF) and truth.contacts > 0:
            return
        hits = f.breaches(pos)
        if not hits:
            return
        kind, what = hits[0]
        self._fence_breach = (kind, what)
        self._fence_breaches += 1
        self._fence_breach_type = kind
        self._fence_breach_t = self.t
        action = _FENCE_FAILSAFE.get(int(p.fence_action), 0)
        if action and self.mode in (Mode.RTL, Mode.QLAND) or self.phase == LANDING:
            # already on the way back or down: that is what the breach would do
            self._say(2, f"Fence breached: {what} ({self.mode.name} continues)")
            return
        self._failsafe(action, "Fence", f"breached, {what}", "FENCE_ACTION")

    # ------------------------------------------------------------------ status
    def _vtol_state(self) -> VtolState:
        if self.phase == DEPART:
            return VtolState.TRANSITION_TO_FW
        if self.phase == FORWARD:
            return VtolState.FW
        if self.phase == ARRIVE and self.forward_trip:
            return VtolState.TRANSITION_TO_MC
        return VtolState.MC

    def flight_regime(self) -> str:
        return _REGIMES.get(self.phase, "axial")

    def flies_forward(self) -> bool:
        """Whether the vehicle flies forward for its estimator (ArduPilot's ``set_fly_forward``,
        :meth:`autopilot.estimation.eskf.Eskf.set_fly_forward`: "no sideslip" fused): on the wing
        and in the transition to it (phases depart and forward), as ArduPlane sets it outside its
        VTOL modes, the forward transition included.  (On the wing only, a quadplane departing a
        63 m leg in calm air fused its pitot alone at 5-6 m/s, the axis yawing a few degrees, and
        the wind across it, unobserved, ran to 4.6 m/s and was left at 1.6 m/s in the hover.)"""
        return self.phase in (DEPART, FORWARD)

    def status(self) -> AutopilotStatus:
        tr = self._last
        if not self.armed or self.phase == GROUND:
            landed = LandedState.ON_GROUND
        elif self.phase == TAKEOFF:
            landed = LandedState.TAKEOFF
        elif self.phase == LANDING:
            landed = LandedState.LANDING
        else:
            landed = LandedState.IN_AIR
        dist = float("nan")
        if self.target is not None and tr is not None:
            dist = math.dist(self.target.tolist(), tr.position_ned_m.tolist())   # floats: no numpy per tick
        msgs = ()
        if self._messages:
            msgs = tuple(self._messages)
            self._messages.clear()
        ms = self.mission
        reached = ()
        if ms.reached:
            reached = tuple(ms.reached)
            ms.reached.clear()
        return AutopilotStatus._make((
            self.t, self.mode, self.armed, self._vtol_state(), landed, self.home.copy(),
            None if self.target is None else self.target.copy(), self.speed_cmd, self.flight_regime(), dist, msgs,
            ms.current_seq, len(ms.items), ms.complete, reached))

    # ------------------------------------------------------------------ the control law
    def update(self, truth: TruthSample) -> ActuatorCommand:
        """One controller step: actuator commands for ``truth``."""
        self._last = truth
        self.t = truth.t_s
        self._check_crash(truth)
        if self.mode == Mode.AUTO:
            self.mission.step(truth)
        if not self.armed:
            return self._zero
        self._check_battery(truth)
        if self.p.fence_autoenable in (1, 2):
            self._update_fence_auto()
        if self.fence_enabled():
            self._check_fence(truth)
        x = truth.x
        pos = truth.position_ned_m
        q = truth.quaternion
        lim = math.radians(self.p.attitude_ref_limit_deg)
        dt = self.dt

        # ---------------- outer loop: phase logic, desired velocity and heading
        if self.phase == GROUND:
            return self._zero
        self._stick_flying, self._stick_yaw_rate = False, 0.0
        if self.mode in MANUAL_MODES:
            self._fly_sticks(pos, dt)
        if self._vel is not None:
            self._fly_velocity(pos, dt)
        elif self._wing is not None:
            self._fly_wing(pos, dt)
        goal = self.hold
        if self.phase == TAKEOFF:
            self.climb_ref_down = approach(self.climb_ref_down, self.hold[2], self.p.climb_rate_mps * dt)
            goal = np.array([self.hold[0], self.hold[1], self.climb_ref_down])
            if abs(pos[2] - self.hold[2]) < 0.5:
                self.phase = HOLD
                if self.mode == Mode.TAKEOFF:
                    self.mode = Mode.QHOVER
                self._say(6, f"take-off complete at {-(pos[2] - self.home[2]):.1f} m")
                if self.p.fence_autoenable in (1, 2):
                    self._update_fence_auto()          # enforced from this step on
        elif self.phase == LANDING:
            self.climb_ref_down = approach(self.climb_ref_down, pos[2] + 2.0, self.p.descent_rate_mps * dt)
            goal = np.array([self.hold[0], self.hold[1], self.climb_ref_down])
            if truth.contacts >= 3 and abs(truth.velocity_ned_mps[2]) < 0.3:
                self._touch_time += dt
                if self._touch_time > 0.5:
                    self.armed = False
                    self.phase = GROUND
                    self._say(6, "landed, disarmed")
                    return self._zero
            else:
                self._touch_time = 0.0
        elif self.phase in (DEPART, FORWARD, ARRIVE) and self.target is not None:
            goal = self.target
        pos_l = pos.tolist()             # plain floats from here on: numpy scalars cost ~10x per operation
        gn, ge, gd = goal.tolist()
        to_goal = [gn - pos_l[0], ge - pos_l[1], gd - pos_l[2]]
        dist_h = math.hypot(to_goal[0], to_goal[1])
        yaw_rate = 0.0                   # the heading reference's rate (rad/s), aligning
        if self.phase == ALIGN:
            # hover on the hold point, turning the heading reference towards the target
            brg = math.atan2(self.target[1] - pos[1], self.target[0] - pos[0])
            err = wrap_pi(brg - self.heading_ref)
            step = self._slew_heading(err, ALIGN_RATE_DEGPS, dt)
            # (envelope: the rate the LQRs are given: towards the target at the reference's rate
            # until the nose is within a second of it, whether or not the reference is there)
            yaw_rate = min(step, max(-step, wrap_pi(brg - wing_heading(q)) * dt / ALIGN_RATE_TAU_S)) / dt
            # depart once facing the target (or after the time a half turn takes, and 5 s more:
            # a heading held a few degrees off in a gust must not keep the vehicle here)
            # (envelope profile: 5 s after the reference faces it, whatever the turn: in 5-8 m/s of
            # wind the quadplane's fin held the nose 30-90 deg off a target across or down the
            # wind, and a quarter turn waited the half turn's 14 s for nothing; and at the leg's
            # height when it climbs, see _goto_envelope)
            if self.p.guidance_profile != PROFILE_ENVELOPE or self.p.weathervane_wind_mps <= 0.0:
                # (the grace is for a vehicle whose fin turns it in the wind, one that weathervanes)
                self._align_s += dt
                grace = 180.0 / ALIGN_RATE_DEGPS + 5.0
            else:
                self._align_s += dt if abs(err) <= step else 0.0
                grace = ALIGN_GRACE_S
            if abs(err) <= step and (abs(wrap_pi(brg - wing_heading(q))) < math.radians(3.0)
                                     or self._align_s > grace) \
                    and pos_l[2] - self.hold[2] < CLIMB_FIRST_M:
                self.phase = DEPART
                # the transition holds the height hovered at, not the one it passes on the way up
                # (departing 1.9 m below the hold, still climbing at 3.4 m/s, the tail-sitter
                # cut its rotors for the difference as it pitched over and sank 8 m in a draft)
                self._level_phase, self._level_down = DEPART, float(self.hold[2])
                goal = self.target
                to_goal = [g - p for g, p in zip(goal.tolist(), pos_l)]
                dist_h = math.hypot(to_goal[0], to_goal[1])

        envelope = self.p.guidance_profile == PROFILE_ENVELOPE
        wind = truth.wind_ned_mps
        if self._wind is None:
            self._wind = [float(wind[0]), float(wind[1])]
        else:
            k = dt / WIND_FILTER_S
            self._wind[0] += k * (float(wind[0]) - self._wind[0])
            self._wind[1] += k * (float(wind[1]) - self._wind[1])
        self._airspeed_lp += min(1.0, dt / AIRSPEED_FILTER_S) * (truth.airspeed_mps - self._airspeed_lp)
        arrive_m = self.p.transition_distance_m
        if envelope and self.phase in (DEPART, FORWARD) and dist_h > 0.0:
            # brake in time: the stopping distance from the ground speed towards the target
            vel = truth.velocity_ned_mps
            closing = (float(vel[0]) * to_goal[0] + float(vel[1]) * to_goal[1]) / dist_h
            arrive_m = self.stopping_distance_m(max(closing, 0.0))
        if self.phase in (DEPART, FORWARD) and dist_h <= arrive_m:
            self.phase = ARRIVE
            self._braking_to = self.target
            self._say(6, f"{dist_h:.0f} m from the target: back to axial flight")
        elif envelope and self.phase == FORWARD and self._wing is None:
            # (not on a wing-borne velocity setpoint: its target is a point kept far ahead)
            self._turn_check_s -= dt
            if self._turn_check_s <= 0.0:
                self._turn_check_s = TURN_CHECK_S
                if not self._turn_reaches(to_goal):
                    # the target cannot be turned to (passed abeam, or a cross wind drifted the
                    # track off it): turning on, the plane flew a loop and, at 6 deg/s in a 7.5 m/s
                    # wind, was blown 400 m downwind before its "circling" check stopped it.
                    # Brake, face the target and fly the leg again from there
                    self.phase, self._replan = ARRIVE, True
                    self._say(6, "target out of the turn's reach: stopping to face it")
        if self._replan and self.phase == ARRIVE and self.v_ref < 0.5:
            # braked from the wing for a target the turn could not reach: face it and fly the leg
            # from here (else the axial sets creep to it at the axial speed)
            self.target = None              # a plan anew, not the leg being flown (SAME_TARGET_M)
            self._goto(gn, ge, gd, None)
            if self.phase == ALIGN:
                goal = self.hold
                gn, ge, gd = goal.tolist()
                to_goal = [gn - pos_l[0], ge - pos_l[1], gd - pos_l[2]]
                dist_h = math.hypot(to_goal[0], to_goal[1])
        if (self.phase == DEPART and truth.airspeed_mps > 0.8 * self.speed_cmd
                and (not envelope or self.v_ref > 0.8 * self.speed_cmd)):
            # (envelope: and the reference speed too: hovering in a strong wind is no wing-borne flight)
            self.phase = FORWARD
            self._turned = 0.0
        # stopped over the point (the ground speed: the airspeed, which this asked below 1 m/s, is the
        # wind's hovering in a wind, and an RTL in a steady 4 m/s wind hovered over home for ever)
        if (self.phase == ARRIVE and dist_h < self.p.acceptance_radius_m
                and math.hypot(float(truth.velocity_ned_mps[0]), float(truth.velocity_ned_mps[1])) < 1.0):
            if self.mode == Mode.RTL:
                self.mode = Mode.QLAND
                self.phase = LANDING
                self.hold = goal.copy()
                self.climb_ref_down = float(pos[2])
            elif self.mode == Mode.QLAND:
                self.phase = LANDING
                self.hold = goal.copy()
                self.climb_ref_down = float(pos[2])

        if envelope and self.forward_trip:
            # transitions hold the height they start at: the goal's height is flown in cruise or,
            # arriving, once slow (the tail-sitter descending through its back-transition pitched
            # down and dived in); climbs are made before the departure (_goto_envelope)
            if self.phase != self._level_phase:
                self._level_phase, self._level_down = self.phase, float(pos_l[2])
            if self.phase == DEPART or (self.phase == ARRIVE and self.v_ref > self.p.axial_max_speed_mps):
                to_goal[2] = self._level_down - pos_l[2]
            elif self.phase == FORWARD:
                # not below the wing's floor (GUID_WING_ALT): cruising at 10 m above home the
                # gusts took both vehicles 2-5 m lower; the arrival descends to the target once slow
                to_goal[2] = self._cruise_down() - pos_l[2]
        forward = self.phase in (DEPART, FORWARD)
        if forward:
            v_goal = self.speed_cmd
            if envelope and self.phase == FORWARD and self.p.headwind_speed_gain > 0.0 and dist_h > 0.0 \
                    and self.speed_cmd >= self.p.max_speed_mps - 1e-9:
                # cruising at the cruise speed into a head wind, faster: a gust of 14 m/s against
                # the quadplane's 13 held it still over the ground for 20 s (2.4x the leg's time)
                head = -(self._wind[0] * to_goal[0] + self._wind[1] * to_goal[1]) / dist_h
                v_goal = min(max(self.p.max_airspeed_mps, v_goal), v_goal + self.p.headwind_speed_gain * max(0.0, head))
            if self.phase == FORWARD and self.p.turn_speed_mps > 0.0:
                # turn slower: the radius at a bank grows with V^2, the roll-out's arc with V
                # (on the wing the tail-sitter rolls out at only 8-10 deg/s); the turn is over
                # when the path through the air points at the target (the wing heading lags
                # it by the roll-out's sideslip, the track leads or lags it by the wind)
                # (envelope: at the crab that makes good the track: in a 5 m/s cross wind the path
                # through the air never points at the target, and the tail-sitter flew whole legs
                # at the turn speed, where gusts stalled its wing)
                air = truth.velocity_ned_mps - truth.wind_ned_mps
                want = math.atan2(to_goal[1], to_goal[0])
                if envelope:
                    want = self._crabbed(want, self._plan_airspeed_mps())
                off = wrap_pi(want - math.atan2(air[1], air[0]))
                if abs(off) > math.radians(self.p.turn_heading_deg):
                    v_goal = min(v_goal, self.p.turn_speed_mps)
            self.v_ref = approach(self.v_ref, v_goal, self.p.acceleration_mps2 * dt)
            if envelope and self.phase == DEPART:
                # the reference speed leads the airspeed, or the ground speed along the heading if
                # that is more, by at most GUID_DEP_LEAD: with a low battery in thin air the quadplane
                # accelerated slower than the ramp, its LQRs pitched it up to hold height on a wing
                # too slow for it, and it stalled (the ground speed too: departing down a tail wind
                # the airspeed falls to nothing until the vehicle outruns the air)
                along = (float(truth.velocity_ned_mps[0]) * math.cos(self.heading_ref)
                         + float(truth.velocity_ned_mps[1]) * math.sin(self.heading_ref))
                self.v_ref = min(self.v_ref, max(truth.airspeed_mps, along) + self.p.departure_lead_mps)
            if self.heading_ref is None:
                self.heading_ref = wing_heading(q)
            if envelope:
                # the heading that puts the track on the target against the wind (crab), turned
                # to at a coordinated turn's rate at max_bank_deg; while departing too (a cross
                # wind drifts a straight transition off the line)
                # (the low-passed airspeed: with the instantaneous one, turbulence swung a crab of
                # 35 deg by +-7 deg at the turn rate's limit, and 23 s of that jitter added up to
                # the "circling" full turn below)
                turn = self._turn_to_crab(to_goal, dt)
                if self.phase == FORWARD:
                    self._turned += turn        # the net turn: circling turns one way
                    if abs(self._turned) > 2.0 * math.pi:
                        self.phase = ARRIVE
                        self._replan = True
                        self._say(4, "circling the target on the wing: stopping to face it")
            elif self.phase == FORWARD:
                # the turn towards the target starts once on the wing (thesis 5.1), at a
                # bounded turn rate; the transition itself is flown straight ahead
                bearing = math.atan2(to_goal[1], to_goal[0])
                step = math.radians(self.p.max_turn_rate_degps) * dt
                turn = min(step, max(-step, wrap_pi(bearing - self.heading_ref)))
                self.heading_ref = wrap_pi(self.heading_ref + turn)
                # a target inside the turn circle is circled for ever (the plane, ~130 m turn
                # radius, and a target 150 m abeam): after a full turn, fly to it axially
                self._turned += abs(turn)
                if self._turned > 2.0 * math.pi:
                    self.phase = ARRIVE
                    self._say(4, "circling the target on the wing: back to axial flight")
        else:
            crabbing = False
            if self.phase == ARRIVE and self.forward_trip:
                self.v_ref = approach(self.v_ref, 0.0, self.p.acceleration_mps2 * dt)
                if envelope and self._braking_to is not None and self._braking_to is self.target and dist_h > 0.0:
                    # arriving at a goto's target (not stopping where the vehicle is: a mode chosen
                    # on the wing), at most the airspeed that makes good the ground speed the way
                    # left allows: braking at Q_ACCEL to the axial speed Q_TRANS_DIST short of the
                    # target, the low-passed wind along the way taken off.  The ramp alone brakes
                    # the airspeed, and a gust from behind carried the vehicle on (4 m/s: 17 m past)
                    vg = math.sqrt(self.p.axial_max_speed_mps ** 2 + 2.0 * self.p.acceleration_mps2
                                   * max(0.0, dist_h - self.p.transition_distance_m))
                    along = (self._wind[0] * to_goal[0] + self._wind[1] * to_goal[1]) / dist_h
                    self.v_ref = min(self.v_ref, max(0.0, vg - along))
                    if 0.0 < self.v_ref <= min(self._hover_air_max, math.hypot(self._wind[0], self._wind[1])):
                        # slower than the wind the wing cannot hold the track: a vehicle with hover
                        # sets hovers from here (the position loop on, the hover sets at the air
                        # past the nose).  Braked down the ramp, gusts from the side or behind
                        # carried the quadplane 15-28 m past its target, up to 50 m off its track
                        self.v_ref = 0.0
                    if self.p.weathervane_wind_mps > 0.0 and self.v_ref > self.p.axial_max_speed_mps:
                        # the crab grows as the airspeed falls: held at its cruise value, a 5.6 m/s
                        # cross wind drifted a braking quadplane 19 m off the target and it overshot
                        # by 27 m (turned at the wing's rate, as in FORWARD); below the wind's speed
                        # too (the weathervane's heading into the air, from there, let a gust carry
                        # it 50 m off its track).  Only for a vehicle that weathervanes, one that
                        # brakes level: a tail-sitter's nose pitches up through its back-transition,
                        # and turning its heading there ballooned one 17 m and dived it 9 m below
                        # the target
                        crabbing = True
                        self._turn_to_crab(to_goal, dt)
            else:
                self.v_ref = 0.0
            if self.heading_ref is None:
                self.heading_ref = wing_heading(q)
            wv = self.p.weathervane_wind_mps
            if self._stick_yaw_rate != 0.0 and self.phase == HOLD:
                self.heading_ref = wrap_pi(self.heading_ref + self._stick_yaw_rate * dt)    # the yaw stick
            elif (self._yaw_cmd is not None or self._yaw_rate_cmd is not None) and self.mode == Mode.GUIDED \
                    and self.phase in (HOLD, ARRIVE) \
                    and (not self.forward_trip or self.v_ref <= self.p.axial_max_speed_mps):
                # (hovering, or braked from the wing to the axial speed: the leg's heading until then)
                self._fly_heading(dt)          # a yaw setpoint: the ground station's heading, not the wind's
            elif envelope and self.phase == TAKEOFF and truth.contacts > 0:
                # on its gear the heading follows the vehicle (as ArduPilot's attitude controller
                # resets its yaw target while landed): the ground holds the yaw, and the rotors'
                # differential that fought it is the pitch's.  Holding its heading in a 12 m/s gust
                # from behind at lift-off, the quadplane pitched 16 deg onto its tail
                self.heading_ref = wing_heading(q)
            elif envelope and wv > 0.0 and not self._stick_flying and not crabbing and (self.phase in (HOLD, ARRIVE)
                                           or (self.phase in (TAKEOFF, LANDING) and truth.contacts == 0)):
                # (not while the sticks fly it: turning to the velocity through the air would swing the
                # sticks' axes round with it, and a sideways stick would fly a circle)
                # weathervane: hovering, climbing, descending (off the ground) or braking below the
                # wind's speed, the nose turns into the wind; the quadplane's fin yawed it round and
                # out of control in an 8 m/s tail wind, and in take-offs across a 4-7 m/s wind
                # the heading goes to the horizontal velocity through the air (against the low-passed
                # wind): hovering that is into the wind; braking downwind it turns only once the
                # air comes from behind; arriving into the wind it is already there (a turn to the
                # wind's bearing at 9 m/s of airspeed across it rolled the plane over)
                van = float(truth.velocity_ned_mps[0]) - self._wind[0]
                vae = float(truth.velocity_ned_mps[1]) - self._wind[1]
                if math.hypot(van, vae) > wv and self.v_ref < math.hypot(self._wind[0], self._wind[1]):
                    into = math.atan2(vae, van)
                    # the fin turns it that way faster than the reference: let it (held back, the
                    # LQR rolled the hovering plane over in a cross wind)
                    ahead = wrap_pi(wing_heading(q) - self.heading_ref)
                    left = wrap_pi(into - self.heading_ref)
                    if ahead * left > 0.0 and abs(ahead) < abs(left):
                        self.heading_ref = wrap_pi(self.heading_ref + ahead)
                    self._slew_heading(wrap_pi(into - self.heading_ref), ALIGN_RATE_DEGPS, dt)
            elif envelope and self.p.span_wind_mps > 0.0 and not self._stick_flying and not self.v_ref > 0.0 \
                    and (self.phase in (HOLD, ARRIVE) or (self.phase in (TAKEOFF, LANDING) and self.home[2] - pos_l[2]
                                                          > TAKEOFF_CLEAR_REACHES * self._reach_m)) \
                    and math.hypot(float(truth.velocity_ned_mps[0]), float(truth.velocity_ned_mps[1])) \
                    < self.p.axial_max_speed_mps:
                # span into the wind: hovering, a tail-sitter's wing faces the air broadside (its
                # belly or its back: the section is symmetric), and its axial sets' closed loops
                # are unstable from 7-8 m/s of air there; with the air along the span it leans
                # into it as a quadrotor does.  In 12 m/s of wind and moderate turbulence it held
                # its point within 2.0 m and 0.5 m of height, where broadside it tumbled and fell
                # 20 m (docs/guidance.md).  Only hovering: slower than the axial speed over the
                # ground (turned while still braking from the wing at 7 m/s, one pitched over
                # and fell 27 m) and clear of the ground (turned just after lift-off, one tumbled)
                wn, we = self._wind
                if math.hypot(wn, we) > self.p.span_wind_mps:
                    across = math.atan2(we, wn) + 0.5 * math.pi
                    off = wrap_pi(across - self.heading_ref)
                    if abs(off) > 0.5 * math.pi:                 # the nearer of the two
                        off = wrap_pi(off + math.pi)
                    self._slew_heading(off, ALIGN_RATE_DEGPS, dt)
        # ---------------- the control law (compiled, :func:`_control_law`)
        # The axial carrot: a position reference at most a few metres ahead, a velocity towards
        # it.  The gain sets' weights: by airspeed, and start/stop by distance (departing vs
        # arriving); departing, the blend follows the measured airspeed (the vehicle tilts, then
        # speeds up); arriving, it follows the reference speed as it ramps down, so the stop
        # sets' hover attitude takes over and the vehicle pitches up to brake.  The reference is
        # the trim at the reference speed v_ref (interpolated between the sets' design trims:
        # attitude by slerp), turned to the reference heading and limited to pi/16 from the
        # current attitude; each LQR measures its own error from it, and the LQRs that apply at
        # the measured airspeed act on it.
        if envelope:
            # the envelope profile's attitude reference steps up to GUID_ATT_LIM from the current
            # attitude (the thesis' pi/16 capped the LQRs' attitude error at 11 deg, and in moderate
            # turbulence their velocity and height terms outweighed it: a gust pitched the
            # tail-sitter's wing down and it dived in, in 26 of 500 runs; none at 22.5 deg)
            # (a wing-borne velocity setpoint keeps ATT_REF_LIM: the reference is the level trim, and
            # with the larger step the quadplane's LQRs held its pitch against a commanded 1 m/s
            # climb (0.02 m/s flown) and flew 10.8 of 12 m/s)
            if self._wing is None:
                lim = math.radians(self.p.envelope_attitude_limit_deg)
            self._integrate_hold(to_goal, forward, dist_h, dt)
        stop = self.phase in (ARRIVE, LANDING)
        axial_only = not forward and not (self.phase == ARRIVE and self.forward_trip)
        # (envelope: departing too; in calm air the airspeed lags the reference, but a gust or a tail
        # wind at the start gave the transition sets, designed for air from ahead, a hovering plane
        # with the air from behind, which yawed it round)
        capped = self.phase == ARRIVE or (envelope and self.phase == DEPART)
        v_blend = min(truth.airspeed_mps, self.v_ref) if capped else truth.airspeed_mps
        # (envelope, departing: the lift rotors' feed-forward is the trim's at the airspeed flown, not
        # at the reference speed leading it: a quadplane whose lift rotors were cut back for a wing
        # not yet flying sank, its LQRs pitched it up to 15-25 deg, the wing stalled and it could not
        # accelerate; 12 m lost in turbulence.  A vehicle whose rotors also propel it (a tail-sitter)
        # keeps the reference speed's: see control_law)
        v_ff = min(truth.airspeed_mps, self.v_ref) if envelope and self.phase == DEPART else self.v_ref
        kp = self.p.position_gain_per_s
        h_auth = 1.0
        if envelope and self.phase == TAKEOFF and self._reach_m > 0.0:
            # near the ground the vehicle climbs level and drifts with the air rather than lean
            # against it: in a 14 m/s gust at lift-off the quadplane held its point leaning 27 deg,
            # at 0.47 m, and put a wing tip (1 m from its centre) on the ground
            h_auth = min(1.0, max(0.0, (self.home[2] - pos_l[2]) / (TAKEOFF_CLEAR_REACHES * self._reach_m)))
        braking = self.phase == ARRIVE and self.forward_trip and self.v_ref > self.p.axial_max_speed_mps
        # (departing by the airspeed, not by the reference speed as braking: so gated, the envelope
        # campaigns' legs within every criterion were 996 and 996 of 1000, not 997 and 997)
        departing = self.phase == DEPART and truth.airspeed_mps > self.p.axial_max_speed_mps
        if envelope and (self.phase == FORWARD or braking or departing):
            path = self._wing_path(to_goal[2], truth, dt, climb_only=braking or departing)
        else:
            # (back to level at the path's rate: a step of 11 deg in the reference at the end of a
            # back-transition pitched the slow tail-sitter)
            self._path_i, self._draft = 0.0, None
            step = math.radians(WING_PATH_RATE_DEGPS) * dt
            self._path -= min(step, max(-step, self._path))
            path = self._path
        if not envelope or self.phase != ALIGN:
            # (envelope: the reference's rate fed to the LQRs; with their heading error clipped
            # at 3 deg alone, the quadplane yawed at 3 deg/s and ALIGN ran to its time limit
            # even in calm air, departing up to 60 deg off)
            yaw_rate = 0.0
        carrot = self.p.axial_max_speed_mps / kp
        if envelope and self.phase == ARRIVE and self.target is not None and not braking and dist_h > 0.0:
            carrot = self._downwind_carrot_m(to_goal, dist_h, carrot)
        if envelope and self.phase in (HOLD, ARRIVE) and not braking:
            to_goal[2] = self._height_carrot_m(to_goal, carrot)
        fa, ia = self._tables or self._law_tables()
        v_law, hover_wind = self.v_ref, False
        if envelope and self._hover_air_max > 0.0 and self.phase in (HOLD, ARRIVE) and self.v_ref == 0.0:
            # hovering in a wind: the axial sets blend by the air's speed past the nose that the
            # carrot's velocity over the ground makes in the low-passed wind (to the hover sets',
            # use "hover", each designed at its trim continued from the hover into that air), the
            # reference their trim there.  The still-air hover LQR, on the quadplane linearised
            # hovering in 8 m/s of air, has poles at +0.04 +- 0.68j (+0.18 in 10-14 m/s): gusting
            # to 12-14 m/s it swung +-20 deg and its height 5-9 m about.  (The wind alone is not
            # that air: hovering downwind at the wind's speed, nose into it, the air is still)
            d = math.sqrt(to_goal[0] ** 2 + to_goal[1] ** 2 + to_goal[2] ** 2)
            f = kp * min(1.0, carrot / d) if d > 0.0 else 0.0
            ch, sh = math.cos(self.heading_ref), math.sin(self.heading_ref)
            ahead = ch * (f * to_goal[0] - self._wind[0]) + sh * (f * to_goal[1] - self._wind[1])
            v_law = v_blend = v_ff = min(max(ahead, 0.0), self._hover_air_max)
            axial_only = hover_wind = True
        elif axial_only:
            v_blend = 0.0
        u = _control_law(x, truth.wind_ned_mps, fa, ia, to_goal[0], to_goal[1], to_goal[2],
                         self.heading_ref, v_law, v_blend, v_ff,
                         forward | stop << 1 | axial_only << 2 | hover_wind << 3, lim, kp,
                         carrot, max(truth.battery_V, 0.0), h_auth, path, yaw_rate,
                         self._sink_m(pos_l[2]) if envelope else 0.0)
        nr = self.vehicle.n_rotors
        return ActuatorCommand(u[:nr], u[nr:])

    def _sink_m(self, down_m: float) -> float:
        """Envelope profile: how far (m) the vehicle is below the height it may not sink under
        while it flies a goto or holds a point: the lower of the leg's start and its target, or
        the hold point (0 when above it, and while a velocity setpoint or the sticks move the
        point, taking off or landing).  The control law lets the axial sets see that much more
        of their height error (:func:`autopilot.control_law._control_law`'s ``sink_m``): their
        error is clipped at twice the set's Bryson height (1 m on the quadplane), and hovering at
        10 m in a 3-7 m/s downdraft the quadplane sat 2.4 m below its target on 14-15 V for 1.5 s,
        the LQR seeing 1 m of it, and touched 7.3 m.  A climb or a descent to the target is not
        a sink: the leg's start or the target is the floor, so neither is flown faster."""
        if self._vel is not None or self._stick_flying:
            return 0.0
        if self.phase == HOLD:
            floor = float(self.hold[2])
        elif self.phase in (ALIGN, DEPART, FORWARD, ARRIVE) and self.target is not None:
            # (aligning, the hold is at the leg's start or above it, climbing first: no lower)
            floor = max(self._leg_start_down, float(self.target[2]))
        else:
            return 0.0
        return max(0.0, down_m - floor)

    def _wing_path(self, down_to_goal_m: float, truth, dt: float, climb_only: bool = False) -> float:
        """Envelope profile, on the wing: the flight-path angle through the air (rad, climb
        positive) the control law's reference is trimmed for (its ``gamma``).

        The wing-borne LQRs hold the trim's airspeed with the wind in their velocity reference
        and see the height error only within 3 m, so in a sustained downdraft the vehicle sank
        with the air (the tail-sitter 7-19 m in 1.5-3.5 m/s for 10 s, in moderate turbulence).
        A climb rate over the ground is demanded from the height error (``WING_HEIGHT_GAIN_PER_S``,
        at most the climb rate either way; a wing-borne velocity setpoint's own climb rate added)
        and the path through the air made good for it: the angle that climbs at the demand in
        the low-passed vertical wind (``WING_DRAFT_FILTER_S``) plus the integral of the climb-rate
        error (``WING_CLIMB_I_TIME_S``), within +-``WING_PATH_MAX_DEG`` and moved at most
        ``WING_PATH_RATE_DEGPS``.  The trim's attitude, thrust and surfaces follow the angle
        (``climb_slopes``) with the angle of attack kept, so the wing does not stall for it.
        (The integral alone chased the turbulence: wound 9 deg down in an updraft, it met the
        downdraft behind it, and the tail-sitter sank at 4.8 m/s.)

        Braking from the wing, and departing faster than the axial speed through the air
        (``climb_only``), the path only climbs, against a sink: a descent for the height a
        braking vehicle balloons to lowers its nose and keeps its speed (with descents too, a
        balloon nosed the quadplane down at 14 m/s and it overshot its target by 15-40 m); and
        a transition held level through the air sank with a downdraft (the tail-sitter 5-6 m
        in 1.5-4 m/s as it pitched over onto the wing, the quadplane 5.5 m).
        """
        va = self._plan_airspeed_mps()
        c_max = self.p.climb_rate_mps
        ff = -self._wing[2] if self._wing is not None else 0.0
        demand = min(c_max, max(-c_max, ff - WING_HEIGHT_GAIN_PER_S * down_to_goal_m))
        climb = -float(truth.velocity_ned_mps[2])
        w_down = float(truth.wind_ned_mps[2])
        self._draft = w_down if self._draft is None else self._draft + min(1.0, dt / WING_DRAFT_FILTER_S) * (w_down - self._draft)
        lim = math.radians(WING_PATH_MAX_DEG)
        self._path_i = min(lim, max(-lim, self._path_i + (demand - climb) / va * dt / WING_CLIMB_I_TIME_S))
        want = min(lim, max(-lim, math.asin(max(-1.0, min(1.0, (demand + self._draft) / va))) + self._path_i))
        if climb_only:
            self._path_i, want = max(self._path_i, 0.0), max(want, 0.0)
        step = math.radians(WING_PATH_RATE_DEGPS) * dt
        self._path += min(step, max(-step, want - self._path))
        return self._path

    def _height_carrot_m(self, to_goal: list, carrot_m: float) -> float:
        """Envelope profile, hovering: the height error (down, m) to give the control law so that
        its carrot, cut to ``carrot_m`` along the 3-D way to the goal, keeps at least
        ``HOVER_HEIGHT_CARROT_M`` of a larger height error (all of a smaller one).  Cut along
        the way, a height error far from the goal all but vanished: 3 m below a target 90 m
        away, the LQRs saw 0.2 m, and a downdraft sank the quadplane hovering at 10 m to 6.8 m."""
        dz = float(to_goal[2])
        h = math.hypot(to_goal[0], to_goal[1])
        want = min(abs(dz), HOVER_HEIGHT_CARROT_M)
        d = math.sqrt(h * h + dz * dz)
        if d <= carrot_m or want <= 0.0 or abs(dz) * carrot_m >= want * d or want >= carrot_m:
            return dz
        # the dz whose cut is want: dz carrot / sqrt(h^2 + dz^2) = want
        return math.copysign(want * h / math.sqrt(carrot_m * carrot_m - want * want), dz)

    def _downwind_carrot_m(self, to_goal: list, dist_h: float, carrot_m: float) -> float:
        """Envelope profile, hovering to a goto's target: the carrot's length (m) with the tail wind
        made good (``to_goal`` cut in place to it).

        The axial speed limit is the speed over the ground; down a tail wind it asked a hovering
        vehicle to fly backwards through the air: the quadplane braked from the wing in a 7.4 m/s
        tail wind crawled the last 150 m at 3.8 m/s (30 s).  Here the horizontal limit is the axial
        speed plus the low-passed tail wind along the way (the airspeed within the axial speed),
        at most the speed braking at ``acceleration_mps2`` to the axial speed at the target allows.
        The height's share is the axial carrot's (``to_goal`` scaled in place to the carrot, the
        horizontal to the longer reach), at least ``HOVER_HEIGHT_CARROT_M`` of a larger height
        error as :meth:`_height_carrot_m` keeps it, so the vertical speed is the axial carrot's:
        with the height clamped only (to the carrot's 6 m), a hovering tail-sitter descending 15 m
        down a 3.4 m/s tail wind was asked for 3 m/s instead of 2.4 and sank 10 m below its target.
        """
        tail = (self._wind[0] * to_goal[0] + self._wind[1] * to_goal[1]) / dist_h if self._wind else 0.0
        if tail <= 0.0:
            return carrot_m
        kp = self.p.position_gain_per_s
        va = self.p.axial_max_speed_mps
        v = min(va + tail, math.sqrt(va * va + 2.0 * self.p.acceleration_mps2 * dist_h))
        reach = v / kp
        if reach <= carrot_m:
            return carrot_m
        # the carrot as the axial one would be (its height share kept), its horizontal share
        # lengthened to ``reach``: handed over within its length, so the law does not scale it
        # (the height's share at least HOVER_HEIGHT_CARROT_M of a larger height error, as
        # _height_carrot_m keeps it for the axial carrot)
        dz = to_goal[2]
        f = min(1.0, carrot_m / math.sqrt(dist_h * dist_h + dz * dz))
        h = min(dist_h, max(f * dist_h, reach)) / dist_h
        to_goal[0] *= h
        to_goal[1] *= h
        to_goal[2] = math.copysign(max(abs(dz) * f, min(abs(dz), HOVER_HEIGHT_CARROT_M)), dz)
        return max(carrot_m, math.sqrt((h * dist_h) ** 2 + to_goal[2] ** 2))

    def _integrate_hold(self, to_goal: list, forward: bool, dist_h: float, dt: float):
        """Envelope profile: integral action on the position error while hovering at a point
        (added to ``to_goal`` in place, m).

        The LQRs have no integrator: in a steady wind a hovering vehicle leans into it against
        their attitude term and holds a standing offset (the tail-sitter 1.6 m in 6 m/s, 2.6 m in
        8 m/s with the envelope's attitude step), which the 1 m arrival never closes.  Within
        ``HOLD_I_RADIUS_M`` of the goal the error is integrated (integral time ``hold_integral_time_s``,
        the offset it adds at most ``HOLD_I_MAX_M`` per axis; the height only while not climbing or
        descending to it); on the wing the integral is reset.
        """
        acc = self._hold_i
        if forward or (self.phase == ARRIVE and self.forward_trip and self.v_ref > self.p.axial_max_speed_mps):
            acc[0] = acc[1] = acc[2] = 0.0
            return
        ti = self.p.hold_integral_time_s
        cap = HOLD_I_MAX_M * ti
        axes = (0, 1) if self.phase in (TAKEOFF, LANDING) or abs(to_goal[2]) > 2.0 else (0, 1, 2)
        if dist_h < HOLD_I_RADIUS_M and self._vel is None and not self._stick_flying:
            # (not while a velocity or the sticks move the point: that lag is no standing offset)
            for a in axes:
                acc[a] = min(cap, max(-cap, acc[a] + to_goal[a] * dt))
        for a in axes:
            to_goal[a] += acc[a] / ti

    def active_sets(self) -> list:
        """The gain sets the control law blends: those of the current guidance profile and "any"."""
        prof = PROFILE_NAMES[int(self.p.guidance_profile)]
        return [s for s in self.sets if s.profile in ("any", prof)]

    def warm_up(self):
        """Build now what the first flying update would (the control law's constant tables,
        0.1-0.3 ms): a host calls it before its clock starts, so that the tick of a take-off does
        not pay for it (with a fleet taken off together, every vehicle at once).  The tables are
        those the update builds (the same sets and parameters); nothing else changes."""
        self._law_tables()

    def _law_tables(self):
        """The constant tables of :func:`_control_law` (built once; the sets never change).

        The gain sets stacked: K (sets, nu, ne), error clips (sets, ne), axial flags.  For each
        blend key ``stop + 2 axial_only`` the usable sets (``stop``/``start`` sets and ``any``;
        only the axial ones if ``axial_only``, when there are any) sorted by design airspeed:
        airspeeds, set numbers, counts.  The trims by airspeed (each set's design trim, the first
        at each airspeed, and the reference trims), sorted, with each neighbour pair's relative
        rotation as a rotation vector.  The servo limits, the rotor groups, and each trim's slope
        per radian of flight path (:func:`autopilot.design.schedule.climb_slopes`)."""
        if self._tables is not None:
            return self._tables
        sets = self.active_sets()
        # the largest design airspeed (m/s) of the hover sets (0: none, no hover in a wind)
        self._hover_air_max = max((s.airspeed_mps for s in sets if s.use == "hover"), default=0.0)
        n_sets = len(sets)
        set_speeds = np.zeros((4, n_sets))
        set_idx = -np.ones((4, n_sets), np.int64)
        set_n = np.zeros(4, np.int64)
        for key, (use, axial_only) in enumerate((("start", False), ("stop", False), ("start", True), ("stop", True))):
            # (a "hover" set serves the axial blends only: hovering, never a transition)
            usable = [i for i, s in enumerate(sets) if s.use in (use, "any") or (axial_only and s.use == "hover")]
            if axial_only:
                usable = [i for i in usable if sets[i].regime == "axial"] or usable
            if not usable:
                raise ValueError(f"the gain schedule has no set for use {use!r} (nor 'any')")
            a = np.asarray([sets[i].airspeed_mps for i in usable], float)
            order = np.argsort(a)
            set_n[key] = len(usable)
            set_speeds[key, :len(usable)] = a[order]
            set_idx[key, :len(usable)] = [usable[k] for k in order]
        # the hover trims: the axial sets' (a hover set's continued from the hover into a wind),
        # the reference of a hover in a wind; their own table, as they are not the level trims
        # the wing's references interpolate between
        hover = {}
        for i in set_idx[3, :set_n[3]]:
            if sets[i].regime == "axial":
                hover.setdefault(sets[i].airspeed_mps, (sets[i].x_trim, sets[i].u_trim))
        hover_speeds = sorted(hover)
        hover_trims = [hover[sp] for sp in hover_speeds]
        hover_logs = [quat_log(quat_multiply(quat_conj(a[0][6:10]), b[0][6:10]))
                      for a, b in zip(hover_trims, hover_trims[1:])]
        table = {}
        for s in sets:
            if s.use == "hover":
                continue
            table.setdefault(s.airspeed_mps, (s.x_trim, s.u_trim))
        for speed, x, u in self._trims:
            table.setdefault(speed, (x, u))
        speeds = sorted(table)
        trims = [table[sp] for sp in speeds]
        logs = [quat_log(quat_multiply(quat_conj(a[0][6:10]), b[0][6:10])) for a, b in zip(trims, trims[1:])]
        # each trim's slope per radian of flight path (state, inputs, attitude's rotation vector)
        climb = {sp: (dx, du, rot) for sp, dx, du, rot in self._climb}
        zero = (np.zeros(self.vehicle.nx), np.zeros(self.vehicle.nu), np.zeros(3))
        tab = self._tables = _pack_tables(
            (np.array([s.K for s in sets], float), np.array([s.error_clip for s in sets], float), set_speeds,
             np.array(speeds, float), np.array([t[0] for t in trims], float), np.array([t[1] for t in trims], float),
             np.array(logs, float).reshape(-1, 3) if logs else np.zeros((1, 3)),
             self._servo_lim[0], self._servo_lim[1], self._rotor_spin, self._group_axes,
             *(np.array([climb.get(sp, zero)[c] for sp in speeds], float) for c in range(3)),
             np.array(hover_speeds, float), np.array([t[0] for t in hover_trims], float),
             np.array([t[1] for t in hover_trims], float),
             np.array(hover_logs, float).reshape(-1, 3) if hover_logs else np.zeros((1, 3))),
            (np.array([s.regime == "axial" for s in sets]), set_idx, set_n, self._rotor_group))
        return tab
