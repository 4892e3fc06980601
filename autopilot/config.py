"""Autopilot parameters: the ``[autopilot]`` table of a vehicle file.

Controller weights live in the vehicle's parameter file, not in code.  The
LQR weights are given Bryson-style as the largest acceptable excursion of each
error-state group (the weight is its inverse square), which keeps them
readable in physical units.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from sitl.physics.params import ParamError, build, in_range, positive

REGIMES = ("axial", "transition", "forward")
USES = ("start", "stop", "any", "hover")
#: guidance profiles by name (``guidance_profile`` numbers them 0, 1); a gain set serves "any" or one
PROFILE_NAMES = ("envelope", "thesis")


@dataclass(frozen=True)
class GainSetParams:
    """One LQR gain set, designed at the level trim of ``airspeed_mps``.

    Attributes
    ----------
    name : str
    regime : str
        ``axial`` (position held), ``transition`` or ``forward`` (north/east not regulated).
    use : str
        ``start`` (departing), ``stop`` (arriving), ``any``, or ``hover``: an axial set designed
        at the trim continued from the hover into ``airspeed_mps`` of air (leaning on the lift
        rotors, not the least-power trim), that serves only the envelope profile's hover in a
        wind, blended by the air's speed past the nose (docs/guidance.md), never a transition.
    airspeed_mps : float
        Operating point.
    max_position_m, max_altitude_m, max_velocity_mps, max_attitude_deg, max_rate_degps,
    max_current_A, max_speed_radps, max_servo_deg : float
        Acceptable excursions of the state error (Bryson's rule: Q = 1/max^2).
    max_voltage_V, max_servo_cmd_deg : float
        Acceptable input excursions (R = 1/max^2).
    profile : str
        ``any`` (default), or the one guidance profile (``envelope``, ``thesis``) the set serves:
        a vehicle may fly the thesis' flights with the thesis' weights and the envelope with others.
    max_heading_error_deg : float, optional
        Axial sets: the heading error (the attitude error about the body axis that is vertical
        in the set's trim) fed to the LQR is clipped to this; none by default.  A quadplane's fin
        yaws it in hover gusts harder than its lift rotors' reaction torque can hold: chasing the
        heading to saturation took their roll and pitch authority, and it tumbled.
    """
    #: plausible range of each key (inclusive; see sitl.physics.params, listed in docs/sitl.md): Bryson
    #: excursions far outside them make weights of ~0 or ~1e12 and an LQR that is no design
    BOUNDS = {
        "airspeed_mps": (0.0, 40.0),
        "max_position_m": (0.01, 100.0),
        "max_altitude_m": (0.01, 100.0),
        "max_velocity_mps": (0.01, 50.0),
        "max_attitude_deg": (0.1, 180.0),
        "max_rate_degps": (0.1, 2000.0),
        "max_current_A": (0.01, 500.0),
        "max_speed_radps": (0.1, 10000.0),
        "max_servo_deg": (0.1, 180.0),
        "max_voltage_V": (0.01, 100.0),
        "max_servo_cmd_deg": (0.1, 180.0),
        "max_heading_error_deg": (0.1, 180.0),
    }
    name: str
    regime: str
    airspeed_mps: float
    use: str = "any"
    max_position_m: float = field(default=2.0, metadata={"check": positive})
    max_altitude_m: float = field(default=1.0, metadata={"check": positive})
    max_velocity_mps: float = field(default=1.0, metadata={"check": positive})
    max_attitude_deg: float = field(default=10.0, metadata={"check": positive})
    max_rate_degps: float = field(default=60.0, metadata={"check": positive})
    max_current_A: float = field(default=50.0, metadata={"check": positive})
    max_speed_radps: float = field(default=300.0, metadata={"check": positive})
    max_servo_deg: float = field(default=30.0, metadata={"check": positive})
    max_voltage_V: float = field(default=4.0, metadata={"check": positive})
    max_servo_cmd_deg: float = field(default=20.0, metadata={"check": positive})
    max_heading_error_deg: float | None = field(default=None, metadata={"check": positive})
    profile: str = "any"

    def validate(self):
        if self.regime not in REGIMES:
            return ("regime", f"one of {REGIMES}")
        if self.use not in USES:
            return ("use", f"one of {USES}")
        if self.use == "hover" and self.regime != "axial":
            return ("use", "'hover' only for a set of regime 'axial'")
        if self.profile not in ("any",) + PROFILE_NAMES:
            return ("profile", f"one of {('any',) + PROFILE_NAMES}")
        return None


@dataclass(frozen=True)
class AutopilotParams:
    """Guidance limits and the gain schedule.

    Attributes
    ----------
    rate_hz : float
        Controller rate.
    max_speed_mps : float
        Largest commanded speed (thesis: 13 m/s).
    transition_distance_m : float
        Farther than this from the target the vehicle transitions to forward flight;
        within it, it flies (or returns to) axial flight (thesis: 20 m).
    attitude_ref_limit_deg : float
        The attitude reference moves at most this far from the current attitude (thesis: pi/16).
    axial_max_speed_mps, climb_rate_mps, descent_rate_mps : float
        Speed limits in axial flight, take-off climb and landing descent.
    acceleration_mps2 : float
        Rate at which the reference speed changes.
    takeoff_altitude_m, acceptance_radius_m : float
    position_gain_per_s : float
        Axial flight: desired speed per metre of position error.
    max_turn_rate_degps : float
        Rate at which the heading reference turns towards the target in forward flight.
    turn_speed_mps : float
        Forward flight: reference speed (at most the commanded one) while the velocity through
        the air is more than ``turn_heading_deg`` off the target's bearing (the envelope profile:
        off the heading crabbed against the wind that makes good that bearing); 0: no slower turns.
    turn_heading_deg : float
        See ``turn_speed_mps``.
    trim_speeds_mps : tuple of float
        Airspeeds, besides the gain sets' ones, at which the reference trim is solved (level
        flight); the reference is interpolated between all of them.
    fs_gcs_timeout_s : float
        GCS failsafe: a ground station's HEARTBEAT missing this long (sim time) is a lost link.
    fs_gcs_action : int
        GCS failsafe action while armed and flying: 0 none, 1 RTL, 2 land, 3 hold.
    fs_sp_timeout_s, fs_sp_action : float, int
        Setpoint-stream failsafe (GUIDED / PX4 offboard): a stream of setpoints that stops for
        this long (sim time) triggers the action (0 none, 1 RTL, 2 land, 3 hold).
    fs_ekf_action : int
        Estimator failsafe (flying on the state estimate, docs/estimator.md), ArduCopter's
        FS_EKF_ACTION: when two of the estimator's test-ratio figures (the square roots of the test
        ratios of the magnetometer, the GPS velocity counted twice at twice the threshold, the GPS
        position) are at or above ``fs_ekf_thresh`` for 1 s: 0 report only, 1 land (vertically,
        where the estimate says the vehicle is).
    fs_ekf_thresh : float
        Its threshold (ArduCopter's FS_EKF_THRESH: 0.6 strict, 0.8 default, 1 relaxed; 0 disables the
        check).
    fs_dr_enable : int
        Dead-reckoning failsafe (ArduCopter's FS_DR_ENABLE, numbered here 0 none, 1 land): flying on
        the estimate with no GPS position (no 3-D fix, or none fused within the estimator's
        ``aiding_timeout_s``), the vehicle holds on the dead-reckoned estimate ("Dead Reckoning
        started"); after ``fs_dr_timeout_s`` of it, this action.
    fs_dr_timeout_s : float
        Dead reckoning allowed this long (s) before ``fs_dr_enable``'s action (ArduCopter's FS_DR_TIMEOUT).
    batt_low_pct, batt_crt_pct : float
        Battery failsafes: state of charge (percent) below which the low / critical action is
        taken (0 disables); arming is refused below the low level.
    batt_fs_low_act, batt_fs_crt_act : int
        Their actions: 0 none, 1 RTL, 2 land, 3 hold.
    batt_low_timer_s : float
        The state of charge must stay below a level this long (s) before its action is taken.
    target_min_alt_m : float
        Targets (gotos, setpoints, repositions, take-offs, mission items; landing excepted) lower
        than this above home are refused; RTL flies home no lower than this (m).
    fence_enable : int
        Geofence (:mod:`autopilot.fence`): 1 enforces the uploaded zones and the altitude limits, 0
        ignores them (default).
    fence_action : int
        What a breach does, numbered as ArduPilot's FENCE_ACTION: 0 report only, 1 RTL (land if
        RTL cannot be flown), 2 land, 3 RTL (ArduPilot's SmartRTL, flown as RTL), 4 hold (brake),
        5 land (Copter's SmartRTL-or-land), 6 and 7 fly to the fence return point in GUIDED and
        hover there (ArduPlane's guided actions; 7's throttle pass-through is not modelled).
    fence_type : int
        Which limits are enforced, ArduPilot's FENCE_TYPE bits: 1 the ceiling (``fence_alt_max_m``),
        2 the circle of ``fence_radius_m`` about home, 4 the uploaded zones (polygons and circles),
        8 the floor (``fence_alt_min_m``).  Default 13: ceiling, zones and floor.
    fence_radius_m : float
        Radius of the home-centred circle (FENCE_TYPE bit 2), m.
    fence_autoenable : int
        ArduPlane's FENCE_AUTOENABLE: 0 off; 1 the fence is enforced from the end of a take-off
        until a landing starts; 2 likewise, but a landing only drops the floor; 3 enforced
        whenever armed.  FENCE_ENABLE 1 enforces it always.
    fence_ret_alt_m : float
        Altitude of the guided breach action's return point, m above home (0: midway between
        the floor and the ceiling, as ArduPlane).
    fence_ret_rally : int
        ArduPlane's FENCE_RET_RALLY: 1 the guided breach action flies to the nearest rally point
        instead (at its altitude, if it has one), 0 to the return point.
    fence_margin_m : float
        Targets (gotos, setpoints, repositions, mission items) must lie at least this far (m)
        inside the fence.
    fence_alt_max_m, fence_alt_min_m : float
        Ceiling and floor of the fence, m above home (floor 0: none).  The floor counts once the
        vehicle has climbed above it since arming.
    guidance_profile : int
        How legs are flown: 0 *envelope* (default: a leg from hover whose target is more than
        ``align_heading_deg`` off the heading first faces it hovering; the arrival starts at the
        stopping distance ``v^2 / (2 acceleration_mps2)`` plus ``transition_distance_m``; the
        heading crabs into the wind; a new target inside the turning circle is reached by
        stopping and facing it), 1 *thesis* (the thesis' rules as published: arrival at
        ``transition_distance_m``, alignment only for short or turn-back legs).
    align_heading_deg : float
        Envelope profile: a leg started in axial flight whose target lies farther off the
        heading than this is faced hovering first.
    max_bank_deg : float
        Envelope profile: the bank angle the turn on the wing is planned with; the heading
        reference turns at most at the rate of a level turn at this bank (``g tan(bank) / V``).
    weathervane_wind_mps : float
        Envelope profile: hovering, or braking below the wind's speed, in a wind stronger than
        this the heading turns into the wind (0: never; ArduPilot's Q_WVANE).
    span_wind_mps : float
        Envelope profile: hovering in a wind stronger than this, the heading turns so that the
        wind blows along the span (the nearer of the two headings across the wind); for a
        tail-sitter, whose wing faces the air broadside in hover (0: never).
    envelope_attitude_limit_deg : float
        Envelope profile: the attitude reference moves at most this far from the current
        attitude (the thesis profile: ``attitude_ref_limit_deg``).
    wing_min_alt_m : float
        Envelope profile: forward legs are flown on the wing at least this high above home (the
        arrival descends to a lower target once braked to the axial speed), m.
    leg_choice : int
        Envelope profile: how a leg beyond ``transition_distance_m`` is flown from a hover: 0 (the
        default) hovered or on the wing as the leg-time model finds faster
        (:mod:`autopilot.leg_time`), 1 every leg hovered, 2 every leg on the wing.
    hover_leg_max_m : float
        Envelope profile: a floor under the leg-time model's choice (:mod:`autopilot.leg_time`):
        a leg at most this long (m, horizontally) is always flown hovering (0, the default: the
        model alone decides); down a tail wind ``w`` (m/s) the length is
        ``1 + w / axial_max_speed_mps`` times this, hovering making good the tail wind too.
    hold_integral_time_s : float
        Envelope profile: hovering within 3 m of its point, the integral time of the position
        error (the LQRs have no integrator: leaning into a wind a vehicle holds a standing offset), s.
    departure_lead_mps : float
        Envelope profile: departing, the reference speed leads the airspeed (or the ground speed
        along the heading, if more) by at most this, m/s.
    headwind_speed_gain : float
        Envelope profile: cruising on the wing to a target at the cruise speed, the airspeed
        flown is ``max_speed_mps`` plus this times the low-passed head wind along the way (0:
        never), at most ``max_airspeed_mps``: into a head wind near the cruise speed the ground
        speed, and so the time to arrive, otherwise goes to nothing (the speed for best range
        rises by about half the head wind).
    max_airspeed_mps : float
        Envelope profile: the largest airspeed the head wind raises the cruise to, m/s (at least
        ``max_speed_mps``; ArduPlane's AIRSPEED_MAX).
    pilot_speed_mps : float
        Manual input (:meth:`autopilot.core.Autopilot.set_sticks`): horizontal speed at full
        roll or pitch stick, m/s (at most ``axial_max_speed_mps``; ArduPilot's Q_LOIT_SPEED).
    pilot_climb_mps, pilot_descent_mps : float
        Manual input: climb and descent rates at full throttle up and down, m/s (ArduPilot's
        Q_VELZ_MAX and Q_VELZ_MAX_DN).
    rc_fs_enable : int
        RC failsafe (manual input that stops while it flies QHOVER / QLOITER / LOITER), ArduPlane's
        THR_FAILSAFE: 0 off, 1 on, 2 detected and reported, no action.
    rc_fs_short_s, rc_fs_short_act : float, int
        ArduPlane's FS_SHORT_TIMEOUT and FS_SHORT_ACTN: after this long without manual input the
        short failsafe lands (QLAND, ArduPlane's action in its Q modes) unless the action is 3
        (disabled); 0, 1, 2 and 4 all land.
    rc_fs_long_s, rc_fs_long_act : float, int
        ArduPlane's FS_LONG_TIMEOUT and FS_LONG_ACTN: after this long, still in a manual mode
        (the short failsafe disabled), 0 or 1 RTL, 2 land (ArduPlane glides; a hovering vehicle lands).
    gain_sets : tuple of GainSetParams
    """
    gain_sets: tuple[GainSetParams, ...]
    rate_hz: float = field(default=100.0, metadata={"check": in_range(10.0, 1000.0)})
    max_speed_mps: float = field(default=13.0, metadata={"check": in_range(1.0, 40.0)})
    transition_distance_m: float = field(default=20.0, metadata={"check": in_range(1.0, 1000.0)})
    attitude_ref_limit_deg: float = field(default=math.degrees(math.pi / 16), metadata={"check": in_range(0.5, 90.0)})
    axial_max_speed_mps: float = field(default=3.0, metadata={"check": in_range(0.2, 10.0)})
    climb_rate_mps: float = field(default=2.0, metadata={"check": in_range(0.1, 10.0)})
    descent_rate_mps: float = field(default=0.8, metadata={"check": in_range(0.1, 5.0)})
    acceleration_mps2: float = field(default=1.5, metadata={"check": in_range(0.1, 10.0)})
    takeoff_altitude_m: float = field(default=30.0, metadata={"check": in_range(1.0, 500.0)})
    acceptance_radius_m: float = field(default=1.0, metadata={"check": in_range(0.1, 100.0)})
    position_gain_per_s: float = field(default=0.5, metadata={"check": in_range(0.01, 10.0)})
    max_turn_rate_degps: float = field(default=25.0, metadata={"check": in_range(1.0, 180.0)})
    turn_speed_mps: float = field(default=0.0, metadata={"check": in_range(0.0, 40.0)})
    turn_heading_deg: float = field(default=10.0, metadata={"check": in_range(0.0, 180.0)})
    trim_speeds_mps: tuple[float, ...] = field(default=(), metadata={"check": in_range(0.0, 40.0)})
    fs_gcs_timeout_s: float = field(default=5.0, metadata={"check": in_range(0.5, 120.0)})
    fs_gcs_action: int = field(default=1, metadata={"check": in_range(0, 3)})
    fs_sp_timeout_s: float = field(default=1.0, metadata={"check": in_range(0.1, 60.0)})
    fs_sp_action: int = field(default=3, metadata={"check": in_range(0, 3)})
    fs_ekf_action: int = field(default=1, metadata={"check": in_range(0, 1)})
    fs_ekf_thresh: float = field(default=0.8, metadata={"check": in_range(0.0, 1.5)})
    fs_dr_enable: int = field(default=1, metadata={"check": in_range(0, 1)})
    fs_dr_timeout_s: float = field(default=30.0, metadata={"check": in_range(1.0, 600.0)})
    batt_low_pct: float = field(default=20.0, metadata={"check": in_range(0.0, 100.0)})
    batt_crt_pct: float = field(default=10.0, metadata={"check": in_range(0.0, 100.0)})
    batt_fs_low_act: int = field(default=1, metadata={"check": in_range(0, 3)})
    batt_fs_crt_act: int = field(default=2, metadata={"check": in_range(0, 3)})
    batt_low_timer_s: float = field(default=5.0, metadata={"check": in_range(0.0, 120.0)})
    guidance_profile: int = field(default=0, metadata={"check": in_range(0, 1)})
    align_heading_deg: float = field(default=10.0, metadata={"check": in_range(1.0, 180.0)})
    max_bank_deg: float = field(default=30.0, metadata={"check": in_range(5.0, 60.0)})
    weathervane_wind_mps: float = field(default=0.0, metadata={"check": in_range(0.0, 30.0)})
    span_wind_mps: float = field(default=0.0, metadata={"check": in_range(0.0, 30.0)})
    envelope_attitude_limit_deg: float = field(default=22.5, metadata={"check": in_range(0.5, 90.0)})
    wing_min_alt_m: float = field(default=15.0, metadata={"check": in_range(0.0, 500.0)})
    leg_choice: int = field(default=0, metadata={"check": in_range(0, 2)})
    hover_leg_max_m: float = field(default=0.0, metadata={"check": in_range(0.0, 1000.0)})
    hold_integral_time_s: float = field(default=10.0, metadata={"check": in_range(1.0, 100.0)})
    departure_lead_mps: float = field(default=2.0, metadata={"check": in_range(0.5, 10.0)})
    headwind_speed_gain: float = field(default=0.0, metadata={"check": in_range(0.0, 2.0)})
    max_airspeed_mps: float = field(default=13.0, metadata={"check": in_range(1.0, 40.0)})
    target_min_alt_m: float = field(default=5.0, metadata={"check": in_range(0.0, 100.0)})
    fence_enable: int = field(default=0, metadata={"check": in_range(0, 1)})
    fence_action: int = field(default=1, metadata={"check": in_range(0, 7)})
    fence_type: int = field(default=13, metadata={"check": in_range(0, 15)})
    fence_radius_m: float = field(default=300.0, metadata={"check": in_range(1.0, 10000.0)})
    fence_autoenable: int = field(default=0, metadata={"check": in_range(0, 3)})
    fence_ret_alt_m: float = field(default=0.0, metadata={"check": in_range(0.0, 1000.0)})
    fence_ret_rally: int = field(default=0, metadata={"check": in_range(0, 1)})
    fence_margin_m: float = field(default=2.0, metadata={"check": in_range(0.0, 100.0)})
    fence_alt_max_m: float = field(default=100.0, metadata={"check": in_range(1.0, 1000.0)})
    fence_alt_min_m: float = field(default=0.0, metadata={"check": in_range(0.0, 500.0)})
    pilot_speed_mps: float = field(default=3.0, metadata={"check": in_range(0.2, 10.0)})
    pilot_climb_mps: float = field(default=2.0, metadata={"check": in_range(0.1, 10.0)})
    pilot_descent_mps: float = field(default=1.0, metadata={"check": in_range(0.1, 5.0)})
    rc_fs_enable: int = field(default=1, metadata={"check": in_range(0, 2)})
    rc_fs_short_s: float = field(default=1.5, metadata={"check": in_range(0.1, 100.0)})
    rc_fs_short_act: int = field(default=0, metadata={"check": in_range(0, 4)})
    rc_fs_long_s: float = field(default=5.0, metadata={"check": in_range(0.1, 300.0)})
    rc_fs_long_act: int = field(default=0, metadata={"check": in_range(0, 2)})

    def validate(self):
        names = [g.name for g in self.gain_sets]
        if len(set(names)) != len(names):
            return ("gain_sets", "unique gain-set names")
        for prof in PROFILE_NAMES:
            if not any(g.regime == "axial" and g.profile in ("any", prof) for g in self.gain_sets):
                return ("gain_sets", f"at least one axial gain set for the {prof} profile")
        return None


def autopilot_params(vehicle) -> AutopilotParams:
    """Validate the ``[autopilot]`` table of a loaded vehicle (file and key named on error)."""
    table = vehicle.params.autopilot
    if table is None:
        raise ParamError(vehicle.source, "autopilot", "an [autopilot] table with [[autopilot.gain_sets]]")
    return build(AutopilotParams, table, vehicle.source, "autopilot")
