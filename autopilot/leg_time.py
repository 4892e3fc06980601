"""How long a leg takes hovering and on the wing: the envelope profile's choice between them.

A leg from a hover can be flown hovering (the axial sets creep to the target at the axial speed)
or on the wing (face the target, transition, cruise, brake, and hover the last
``transition_distance_m``).  Which is faster depends on the vehicle's own limits, the target's
bearing and the wind, not on a fixed length: from a hover in calm air the quadplane (1 m/s^2)
hovers faster up to 41 m straight ahead, 72 m abeam and 94 m behind, the tail-sitter (2 m/s^2)
up to 30, 59 and 78 m; down a tail wind the hover's ground speed grows by the wind while the
wing's leg still pays for its alignment and its braking (abeam, 4 m/s: 281 and 152 m).

The model is the guidance's own kinematics, in ground speed along the leg:

- **hovering**: the axial speed along the 3-D way (the axial carrot's), the horizontal ground speed
  raised by the tail wind (the envelope profile lets the air carry a hovering vehicle down the
  wind, ``Autopilot._downwind_carrot_m``) and braked to the axial speed at the target;
- **on the wing**: the alignment (the heading turned at ``ALIGN_RATE_DEGPS`` and the nose's lag;
  for a vehicle whose fin holds its nose into a wind, the departure's grace as well) or the climb
  to the wing's height hovering, whichever is longer; the ground speed ramped at
  ``acceleration_mps2`` from the one flown to the cruise's (the cruise airspeed, raised by the
  head wind as the forward phase raises it, crabbed against the cross wind, plus the wind along
  the leg), braked at the same rate to the hover's ground speed at ``transition_distance_m`` from
  the target, where the last part is hovered (with the descent from the wing's floor).

The autopilot hovers a leg that is faster hovering *and* too short for the wing to reach its
cruise (:func:`cruise_reached`): beyond that every metre is faster on the wing, and a long
hover's time rests on the wind holding for a minute.

Checked against flights (``tests/autopilot/test_leg_time.py``, docs/guidance.md): in calm air the
wing within 10 % and the hover within 25 % of the flown times.  What it does not know: gusts and
lulls (it plans on the guidance's 5 s low-passed wind at the goto), and how a transition in a
strong wind differs from one in calm air; ``hover_leg_max_m`` is a floor for a vehicle where that
matters.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: the nose's lag behind an aligning heading reference, s (``autopilot.core.ALIGN_RATE_TAU_S``)
NOSE_LAG_S = 1.0


@dataclass(frozen=True)
class LegLimits:
    """The guidance limits the model reads (SI units; the autopilot's parameters of the same names).

    ``align_rate_degps`` is the aligning heading reference's rate; ``align_grace_s`` the time a
    vehicle whose fin weathervanes it (``weathervane_wind_mps`` > 0) waits, once the reference faces
    the target, before it departs with its nose held off; ``wing_floor_down_m`` the height (NED
    down, m) a leg is flown on the wing at least as high as (``wing_min_alt_m`` above home).
    """

    axial_speed_mps: float
    acceleration_mps2: float
    cruise_airspeed_mps: float
    max_airspeed_mps: float
    headwind_speed_gain: float
    transition_distance_m: float
    align_heading_deg: float
    align_rate_degps: float
    align_grace_s: float
    weathervane_wind_mps: float
    wing_floor_down_m: float


def hover_time_s(lim: LegLimits, dist_m: float, climb_m: float, tail_mps: float) -> float:
    """Time (s) to hover ``dist_m`` (horizontal) with ``climb_m`` of height gained (negative: lost),
    ``tail_mps`` the wind along the way (negative: a head wind)."""
    va = lim.axial_speed_mps
    # the carrot's way at the axial speed, its horizontal part made good faster down the wind (the
    # air carries the vehicle from the start) and braked at the acceleration to the axial speed
    g = va + max(0.0, tail_mps)
    return math.hypot(_ramp_time_s(lim.acceleration_mps2, dist_m, g, g, va), climb_m / va)


def _ramp_time_s(a: float, dist_m: float, g0: float, g_top: float, g_end: float) -> float:
    """Time (s) over ``dist_m`` with the ground speed ramped at ``a`` from ``g0`` to ``g_top``, held,
    and ramped to ``g_end`` at the end; where the distance is too short, a triangle (the two ramps
    meeting at a lower peak) or, shorter still, the one ramp from ``g0`` towards ``g_end`` cut short."""
    up = abs(g_top * g_top - g0 * g0) / (2.0 * a)
    down = max(0.0, g_top * g_top - g_end * g_end) / (2.0 * a)
    if up + down <= dist_m:
        return abs(g_top - g0) / a + max(0.0, g_top - g_end) / a + (dist_m - up - down) / g_top
    # the ramps meet where (p^2 - g0^2) / 2a + (p^2 - g_end^2) / 2a = dist
    peak = math.sqrt(a * dist_m + 0.5 * (g0 * g0 + g_end * g_end))
    if peak >= max(g0, g_end):
        return (peak - g0) / a + (peak - g_end) / a
    g = math.sqrt(max(0.0, g0 * g0 + math.copysign(2.0 * a * dist_m, g_end - g0)))
    return abs(g - g0) / a


def _ground_speeds(lim: LegLimits, wind_along_mps: float, wind_cross_mps: float) -> tuple[float, float]:
    """The wing's cruise ground speed along the leg and the hover's at its end (m/s): the cruise
    airspeed raised by the head wind as the forward phase raises it, crabbed against the cross
    wind (at most asin 0.9, as the guidance crabs), plus the wind along the leg."""
    cruise = lim.cruise_airspeed_mps
    if lim.headwind_speed_gain > 0.0:
        head = max(0.0, -wind_along_mps)
        cruise = min(max(lim.max_airspeed_mps, cruise), cruise + lim.headwind_speed_gain * head)
    cross = min(abs(wind_cross_mps), 0.9 * cruise)
    return (math.sqrt(cruise * cruise - cross * cross) + wind_along_mps,
            lim.axial_speed_mps + max(0.0, wind_along_mps))


def cruise_reached(lim: LegLimits, dist_m: float, wind_along_mps: float, wind_cross_mps: float,
                   ground_speed_mps: float = 0.0) -> bool:
    """Whether the wing reaches its cruise on the leg (ramped up from ``ground_speed_mps`` and
    braked down again within ``dist_m`` less the hovered ``transition_distance_m``): past that
    length every metre is faster on the wing than hovering."""
    g_cruise, g_end = _ground_speeds(lim, wind_along_mps, wind_cross_mps)
    g0 = min(max(0.0, ground_speed_mps), g_cruise)
    a = lim.acceleration_mps2
    ramps = (g_cruise * g_cruise - g0 * g0) / (2.0 * a) + max(0.0, g_cruise * g_cruise - g_end * g_end) / (2.0 * a)
    return g_cruise > g_end and ramps <= dist_m - lim.transition_distance_m


def wing_time_s(lim: LegLimits, dist_m: float, start_down_m: float, target_down_m: float,
                off_heading_rad: float, wind_along_mps: float, wind_cross_mps: float,
                wind_speed_mps: float, off_wind_rad: float, ground_speed_mps: float = 0.0,
                on_the_wing: bool = False) -> float:
    """Time (s) to fly the leg on the wing (see the module notes); ``math.inf`` where the wing
    makes no ground along it.

    Parameters
    ----------
    dist_m : horizontal length of the leg, m.
    start_down_m, target_down_m : heights (NED down) of the start and the target, m.
    off_heading_rad : the target's bearing off the current heading, rad (no alignment on the wing).
    wind_along_mps, wind_cross_mps : the wind along the leg (a tail wind positive) and across it, m/s.
    wind_speed_mps, off_wind_rad : the wind's speed, and the target's bearing off the heading into
        it (rad): a weathervaning vehicle's fin holds its nose there.
    ground_speed_mps : the ground speed along the leg at the start (on the wing), m/s.
    """
    a = lim.acceleration_mps2
    g_cruise, g_end = _ground_speeds(lim, wind_along_mps, wind_cross_mps)
    if g_cruise <= g_end:
        return math.inf                 # the wing makes no more ground than the hover
    cruise_down = min(target_down_m, lim.wing_floor_down_m)
    before = 0.0
    if not on_the_wing:
        off = abs(off_heading_rad)
        if off > math.radians(lim.align_heading_deg):
            before = math.degrees(off) / lim.align_rate_degps + NOSE_LAG_S
            if (lim.weathervane_wind_mps > 0.0 and wind_speed_mps > lim.weathervane_wind_mps
                    and abs(off_wind_rad) > math.radians(lim.align_heading_deg)):
                before += lim.align_grace_s
        before = max(before, (start_down_m - cruise_down) / lim.axial_speed_mps)
    along = max(0.0, dist_m - lim.transition_distance_m)
    t = before + _ramp_time_s(a, along, max(0.0, ground_speed_mps), g_cruise, g_end)
    last = hover_time_s(lim, min(dist_m, lim.transition_distance_m), cruise_down - target_down_m, wind_along_mps)
    return t + last
