"""Missions: the items the autopilot core flies in AUTO, and the executor that flies them.

A mission is a list of :class:`MissionItem` in the core's own terms (local NED
metres relative to home, seconds, m/s); the MAVLink face translates uploaded
MAVLink items into these (:mod:`autopilot.mavlink.mission_protocol`) and keeps the
originals for download.  No I/O and no pymavlink here.

How each kind is flown (``AUTO`` mode only; leaving AUTO pauses the mission,
re-entering it restarts the current item):

``takeoff``
    On the ground: vertical take-off to ``altitude_m`` above home.  In the air:
    a vertical climb or descent to that altitude where the vehicle is.  Done
    when the altitude is reached.
``waypoint``
    A goto (:meth:`Autopilot.goto` semantics, so the 20 m rule decides whether the
    leg is flown in forward flight), done within ``radius_m`` (0: WP_RADIUS) of
    the point once stopped (below 0.5 m/s: every leg ends in axial flight, and a
    hovering VTOL that passed its waypoint at speed would have to reverse), then
    ``hold_s`` of hovering there.
``loiter_time`` / ``loiter_unlim``
    Fly to the point, then hover there ``hold_s`` seconds / until the mission is
    changed.
``delay``
    Hover where the vehicle is for ``hold_s`` seconds.
``land``
    Fly to the point (if given), then land vertically; done at touchdown, when
    the autopilot disarms.
``rtl``
    Fly home (or to the nearest rally point) at the current altitude (at least TGT_MIN_ALT above
    home; a rally point's own altitude if it has one) and land there; done at touchdown.
``transition``
    ``value`` 4 (MAV_VTOL_STATE_FW): later legs may be flown in forward flight
    (the default); 3 (MC): later legs are flown in axial flight whatever their
    length, and a leg being flown forward is brought back to axial flight.
``change_speed``
    ``value`` m/s becomes the commanded speed (capped by WPNAV_SPEED).

A mission started on the ground whose first flying item is not a take-off
takes off vertically first, to the altitude of that item (as PX4 does).
Items whose target lies lower than TGT_MIN_ALT above home (landing excepted), or, with the
fence enabled, less than FENCE_MARGIN inside it, refuse the whole mission at
:meth:`MissionRunner.load`.  ``rtl`` flies to the nearest rally point when there are any
(:meth:`Autopilot.rtl_target`).
Every item is reported *reached* once, when it is done (DO items at once), so a
ground station can follow the progress with MISSION_ITEM_REACHED.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MissionItem", "MissionRunner", "KINDS", "NAV_KINDS"]

KINDS = ("takeoff", "waypoint", "loiter_time", "loiter_unlim", "delay", "land", "rtl", "transition",
         "change_speed")
#: kinds that move the vehicle (the rest act at once)
NAV_KINDS = ("takeoff", "waypoint", "loiter_time", "loiter_unlim", "delay", "land", "rtl")


@dataclass(frozen=True)
class MissionItem:
    """One mission item in local NED terms.

    Attributes
    ----------
    seq : int
        Its sequence number as the ground station knows it (reported back in progress).
    kind : str
        One of :data:`KINDS`.
    north_m, east_m : float or None
        Horizontal position (m, local NED from home); None: where the vehicle is when the item starts.
    down_m : float or None
        Down coordinate (m); None: the current altitude.
    altitude_m : float
        Take-off altitude above home (``takeoff``), m.
    hold_s : float
        Hover time at the point (``waypoint``, ``loiter_time``, ``delay``), s.
    radius_m : float
        Acceptance radius (0: the autopilot's WP_RADIUS), m.
    value : float
        ``change_speed``: speed (m/s); ``transition``: 3 (MC) or 4 (FW).
    """
    seq: int
    kind: str
    north_m: float | None = None
    east_m: float | None = None
    down_m: float | None = None
    altitude_m: float = float("nan")
    hold_s: float = 0.0
    radius_m: float = 0.0
    value: float = float("nan")

    def check(self) -> str | None:
        """Why the item cannot be flown, or None."""
        if self.kind not in KINDS:
            return f"unknown kind {self.kind!r}"
        if (self.north_m is None) != (self.east_m is None):
            return "give both north and east, or neither"
        for name in ("north_m", "east_m", "down_m"):
            v = getattr(self, name)
            if v is not None and (not math.isfinite(v) or abs(v) > 1e5):
                return f"{name} must be finite and within 100 km of home"
        if not (math.isfinite(self.hold_s) and 0.0 <= self.hold_s <= 86400.0):
            return "hold time must be 0..86400 s"
        if not (math.isfinite(self.radius_m) and 0.0 <= self.radius_m <= 1000.0):
            return "acceptance radius must be 0..1000 m"
        if self.kind == "takeoff" and not (math.isfinite(self.altitude_m) and 1.0 <= self.altitude_m <= 500.0):
            return "take-off altitude must be 1..500 m above home"
        if self.kind == "change_speed" and not (math.isfinite(self.value) and self.value > 0.0):
            return "speed must be > 0 m/s"
        if self.kind == "transition" and self.value not in (3.0, 4.0):
            return "transition state must be 3 (MC) or 4 (FW)"
        return None

    def target_down_m(self, home_down_m: float) -> float | None:
        """The down coordinate (m, local NED) of the target this item flies to, checked against the
        lowest target altitude at upload; None when there is none to check (landing, RTL, DO items,
        the vehicle's current altitude)."""
        if self.kind == "takeoff":
            return float(home_down_m - self.altitude_m)
        if self.kind in ("waypoint", "loiter_time", "loiter_unlim"):
            return self.down_m
        return None


class MissionRunner:
    """Flies a list of :class:`MissionItem` through an :class:`autopilot.core.Autopilot`.

    The runner only decides *what* to fly next; the autopilot's own goto, take-off
    and landing logic fly it.  ``reached`` collects the sequence numbers of the
    items done since the autopilot's last status read.
    """

    #: ground speed below which the vehicle counts as stopped at a point, m/s
    STOPPED_MPS = 0.5

    def __init__(self, autopilot):
        self.ap = autopilot
        self.items: list[MissionItem] = []
        self.index = 0               #: position in ``items`` of the current item
        self.started = False         #: the current item has been begun
        self.complete = False
        self.reached: list[int] = []
        self._timer = 0.0            #: hover time accumulated at the current point, s
        self._at_point = False
        self._implicit_takeoff = False   #: the take-off begun is for an item that is not one

    # ------------------------------------------------------------------ editing
    def load(self, items) -> str | None:
        """Replace the mission (all or nothing); returns why not, or None."""
        items = list(items)
        allowed = getattr(self.ap, "target_allowed", None)
        for k, it in enumerate(items):
            why = it.check()
            if why:
                return f"item {it.seq}: {why}"
            down = it.target_down_m(float(self.ap.home[2]))
            if down is not None and allowed is not None:
                res = allowed(down, f"item {it.seq}")
                if not res.accepted:
                    return res.reason
            fenced = getattr(self.ap, "fence_allows", None)
            if fenced is not None and it.north_m is not None and it.kind != "land":
                res = fenced(it.north_m, it.east_m, down, f"item {it.seq}")
                if not res.accepted:
                    return res.reason
        self.items = items
        self.index = 0
        self.complete = False
        self.started = False
        self.reached.clear()
        return None

    def clear(self):
        self.load([])

    def set_current(self, seq: int) -> bool:
        """Make the item with sequence number ``seq`` (or the first one after it) current."""
        for k, it in enumerate(self.items):
            if it.seq >= seq:
                self.index = k
                self.started = False
                self.complete = False
                return True
        return False

    @property
    def current_seq(self) -> int:
        """Sequence number of the current item; one past the last when complete; -1 without a mission."""
        if not self.items:
            return -1
        if self.index >= len(self.items):
            return self.items[-1].seq + 1
        return self.items[self.index].seq

    def restart_item(self):
        """Begin the current item again at the next step (after a pause, a mode change)."""
        self.started = False

    # ------------------------------------------------------------------ flying
    def step(self, truth):
        """Called by the autopilot each update in AUTO, before its own phase logic."""
        ap = self.ap
        # a few DO items may follow each other: run them all in this step
        for _ in range(len(self.items) + 1):
            if self.index >= len(self.items):
                if not self.complete:
                    self.complete = True
                    ap._say(6, "mission complete")
                    if ap.armed and ap.phase not in ("ground", "landing"):
                        ap._hold_point(truth.position_ned_m)
                return
            it = self.items[self.index]
            if not self.started:
                if not self._begin(it, truth):
                    return
                self.started = True
            if not self._done(it, truth):
                return
            self.reached.append(it.seq)
            self.index += 1
            self.started = False

    def _point(self, it: MissionItem, truth):
        pos = truth.position_ned_m
        n = float(pos[0]) if it.north_m is None else it.north_m
        e = float(pos[1]) if it.east_m is None else it.east_m
        d = float(pos[2]) if it.down_m is None else it.down_m
        return n, e, d

    def _begin(self, it: MissionItem, truth) -> bool:
        """Start flying ``it``; False when it must wait (e.g. disarmed on the ground)."""
        ap = self.ap
        self._timer = 0.0
        self._at_point = False
        on_ground = ap.phase == "ground"
        if it.kind in ("transition", "change_speed"):
            if it.kind == "change_speed":
                ap.speed_cmd = min(float(it.value), ap.p.max_speed_mps)
            else:
                ap._allow_forward(it.value == 4.0)
            return True
        if not ap.armed:
            return False
        if on_ground:
            if it.kind in ("land", "rtl", "delay"):
                return True                      # nothing to do on the ground: done at once
            alt = it.altitude_m if it.kind == "takeoff" else self._altitude_of(it)
            ap._start_takeoff(alt)
            self._implicit_takeoff = it.kind != "takeoff"
            if self._implicit_takeoff:
                ap._say(6, f"mission: taking off to {alt:.0f} m first")
            return True
        self._implicit_takeoff = False
        if it.kind == "takeoff":
            pos = truth.position_ned_m
            ap._goto(float(pos[0]), float(pos[1]), float(ap.home[2] - it.altitude_m), None)
        elif it.kind == "rtl":
            n, e, d, _ = ap.rtl_target()
            ap._goto(n, e, d, None)
        elif it.kind == "delay":
            ap._hold_point(truth.position_ned_m)
        else:
            n, e, d = self._point(it, truth)
            ap._goto(n, e, d, None)
        return True

    def _altitude_of(self, it: MissionItem) -> float:
        if it.down_m is not None:
            return max(1.0, float(self.ap.home[2] - it.down_m))
        return float(self.ap.takeoff_alt)

    def _done(self, it: MissionItem, truth) -> bool:
        ap = self.ap
        kind = it.kind
        if kind in ("transition", "change_speed"):
            return True
        if ap.phase == "ground":
            if kind in ("land", "rtl"):
                return True                      # touched down (disarmed), or never flew
            if kind == "delay":
                return True
            return False                         # waiting for the take-off to start
        if ap.phase == "takeoff":
            return False
        if self._implicit_takeoff:
            # the take-off that was flown first is finished: now fly the item itself
            self._implicit_takeoff = False
            self.started = False
            return False
        if kind == "takeoff":
            return abs(float(truth.position_ned_m[2]) - (ap.home[2] - it.altitude_m)) < max(
                0.5, self._radius(it))
        if ap.phase == "landing":
            return False                         # done once disarmed on the ground (above)
        if kind == "delay":
            self._timer += ap.dt
            return self._timer >= it.hold_s
        if not self._at_point:
            tgt = ap.target if ap.target is not None else ap.hold
            if ap.phase in ("align", "depart", "forward") or np.linalg.norm(tgt - truth.position_ned_m) > self._radius(it):
                return False
            # a hovering VTOL stops at its waypoints: the next leg starts from rest, not from a
            # pass at speed that it would have to reverse
            if float(np.linalg.norm(truth.velocity_ned_mps)) > self.STOPPED_MPS:
                return False
            self._at_point = True
            if kind in ("land", "rtl"):
                ap._start_land(tgt)
                return False
            ap._hold_point(tgt)
        if kind == "loiter_unlim":
            return False
        self._timer += ap.dt
        return self._timer >= it.hold_s

    def _radius(self, it: MissionItem) -> float:
        return it.radius_m if it.radius_m > 0.0 else float(self.ap.p.acceptance_radius_m)
