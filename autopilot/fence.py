"""Geofence and rally points in the core's own terms (local NED metres from the origin of home).

A :class:`Fence` is a set of zones - inclusion and exclusion polygons and circles (north/east,
m) - plus an altitude ceiling and an optional floor (m above home).  The vehicle must be inside
every inclusion zone and outside every exclusion zone (ArduPilot's rule: inclusion zones
intersect), no higher than the ceiling and, where there is one, no lower than the floor.
Distances are signed: positive inside the allowed space, negative beyond its edge, so
``distance < margin`` says "within ``margin`` of the edge, or past it".

Rally points are places an RTL may go instead of home (:func:`nearest_rally`).  No I/O, no
pymavlink: the MAVLink face translates FENCE and RALLY mission items into these
(:mod:`autopilot.mavlink.mission_protocol`) and the autopilot core enforces them
(:meth:`autopilot.core.Autopilot.fence_status`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

__all__ = ["Polygon", "Circle", "Fence", "RallyPoint", "nearest_rally", "BREACH_NONE", "BREACH_MINALT",
           "BREACH_MAXALT", "BREACH_BOUNDARY"]

#: what was breached, numbered as MAVLink's FENCE_BREACH
BREACH_NONE, BREACH_MINALT, BREACH_MAXALT, BREACH_BOUNDARY = 0, 1, 2, 3


def _segment_distance(pn: float, pe: float, an: float, ae: float, bn: float, be: float) -> float:
    """Distance (m) from point p to the segment a-b."""
    dn, de = bn - an, be - ae
    ll = dn * dn + de * de
    t = 0.0 if ll == 0.0 else max(0.0, min(1.0, ((pn - an) * dn + (pe - ae) * de) / ll))
    return math.hypot(pn - an - t * dn, pe - ae - t * de)


@dataclass(frozen=True)
class Polygon:
    """A polygon zone.

    Attributes
    ----------
    vertices : tuple of (float, float)
        (north, east) of each vertex, m; at least three, either winding, not closed (the last
        vertex joins the first).  Concave polygons are fine; self-intersecting ones are read by
        the even-odd rule.
    inclusion : bool
        True: the vehicle must stay inside; False: it must stay out.
    """
    vertices: tuple
    inclusion: bool = True

    def __post_init__(self):
        v = tuple((float(n), float(e)) for n, e in self.vertices)
        if len(v) < 3:
            raise ValueError(f"a polygon needs at least 3 vertices, got {len(v)}")
        if not all(math.isfinite(c) for p in v for c in p):
            raise ValueError("polygon vertices must be finite")
        object.__setattr__(self, "vertices", v)

    def contains(self, north: float, east: float) -> bool:
        """Whether (north, east) (m) is inside (even-odd ray cast along +east)."""
        inside = False
        v = self.vertices
        an, ae = v[-1]
        for bn, be in v:
            if (an > north) != (bn > north):
                # east of the crossing of the edge with the line of constant north
                if east < ae + (north - an) * (be - ae) / (bn - an):
                    inside = not inside
            an, ae = bn, be
        return inside

    def signed_distance(self, north: float, east: float) -> float:
        """Distance (m) to the nearest edge: positive inside, negative outside."""
        v = self.vertices
        d = min(_segment_distance(north, east, *v[k - 1], *v[k]) for k in range(len(v)))
        return d if self.contains(north, east) else -d


@dataclass(frozen=True)
class Circle:
    """A circular zone: centre (north, east) and radius, m; ``inclusion`` as :class:`Polygon`'s."""
    north: float
    east: float
    radius: float
    inclusion: bool = True

    def __post_init__(self):
        if not (math.isfinite(self.north) and math.isfinite(self.east)):
            raise ValueError("circle centre must be finite")
        if not (math.isfinite(self.radius) and self.radius > 0.0):
            raise ValueError(f"circle radius must be > 0 m, got {self.radius}")

    def contains(self, north: float, east: float) -> bool:
        return self.signed_distance(north, east) > 0.0

    def signed_distance(self, north: float, east: float) -> float:
        """Distance (m) to the circle: positive inside, negative outside."""
        return self.radius - math.hypot(north - self.north, east - self.east)


@dataclass(frozen=True)
class RallyPoint:
    """A rally point: (north, east) m, and its altitude above home (m; None: the RTL's own altitude)."""
    north: float
    east: float
    altitude_m: float | None = None


@dataclass(frozen=True)
class Fence:
    """Zones and altitude limits (see the module notes).

    Attributes
    ----------
    zones : tuple of Polygon or Circle
    return_point : tuple of (float, float) or None
        The fence return point (north, east), m, as uploaded: where the guided breach action flies
        (:meth:`autopilot.core.Autopilot.fence_return_point`).
    alt_max_m : float or None
        Ceiling, m above home (None: none).
    alt_min_m : float or None
        Floor, m above home (None: none).
    home_down_m : float
        Down coordinate of home, m (altitudes are measured from it).
    """
    zones: tuple = ()
    return_point: tuple | None = None
    alt_max_m: float | None = None
    alt_min_m: float | None = None
    home_down_m: float = 0.0

    def with_limits(self, alt_max_m: float | None, alt_min_m: float | None, home_down_m: float) -> "Fence":
        """The same zones with other altitude limits."""
        return replace(self, alt_max_m=alt_max_m, alt_min_m=alt_min_m, home_down_m=float(home_down_m))

    def distances(self, pos_ned) -> list:
        """``(distance m, FENCE_BREACH kind, what)`` for every limit: positive inside the allowed space."""
        n, e, d = float(pos_ned[0]), float(pos_ned[1]), float(pos_ned[2])
        out = []
        for z in self.zones:
            s = z.signed_distance(n, e)
            shape = "polygon" if isinstance(z, Polygon) else "circle"
            if z.inclusion:
                out.append((s, BREACH_BOUNDARY, f"outside the inclusion {shape}"))
            else:
                out.append((-s, BREACH_BOUNDARY, f"inside the exclusion {shape}"))
        alt = self.home_down_m - d
        if self.alt_max_m is not None:
            out.append((self.alt_max_m - alt, BREACH_MAXALT, f"above the ceiling {self.alt_max_m:g} m"))
        if self.alt_min_m is not None:
            out.append((alt - self.alt_min_m, BREACH_MINALT, f"below the floor {self.alt_min_m:g} m"))
        return out

    def distance_to_breach(self, pos_ned) -> float:
        """Distance (m) from ``pos_ned`` to the nearest fence limit: negative when breached; inf without limits."""
        return min((s for s, _, _ in self.distances(pos_ned)), default=math.inf)

    def breaches(self, pos_ned, margin: float = 0.0) -> list:
        """``(FENCE_BREACH kind, what)`` of every limit ``pos_ned`` is past or within ``margin`` (m) of."""
        return [(kind, what) for s, kind, what in self.distances(pos_ned) if s < margin]

    def breached(self, pos_ned, margin: float = 0.0) -> bool:
        """Whether ``pos_ned`` (m, local NED) is past a limit, or within ``margin`` m of one."""
        return self.distance_to_breach(pos_ned) < margin


def nearest_rally(points, pos_ned):
    """The rally point nearest (horizontally) to ``pos_ned``, or None without any."""
    n, e = float(pos_ned[0]), float(pos_ned[1])
    return min(points, key=lambda r: math.hypot(r.north - n, r.east - e), default=None)
