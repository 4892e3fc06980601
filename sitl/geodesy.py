"""Local NED <-> geodetic (latitude, longitude, altitude) about a home point.

The simulation flies in a flat local NED frame whose origin is *home* (the
ground is the plane ``down = 0``).  Ground stations speak latitude, longitude
and altitude, so the MAVLink edge converts.  Two mappings are offered:

:class:`FlatEarth` (the one the SITL uses)
    Consistent with the flat simulated world: altitude is exactly
    ``home_alt - down``, and horizontal offsets map to latitude/longitude with
    the WGS-84 meridian and prime-vertical radii of curvature at home
    (``M`` and ``N``)::

        lat = lat0 + north / (M + h0)
        lon = lon0 + east  / ((N + h0) cos lat0)

    It is exact at home, inverts exactly, and within 2 km of home differs from
    the true ellipsoid geometry by less than a few decimetres horizontally
    (the convergence of meridians) and not at all vertically (the simulated
    ground is flat, so an ellipsoidal mapping would make a parked vehicle
    2 km away report 0.3 m of altitude).

:class:`TangentPlane`
    The exact WGS-84 local tangent plane (geodetic -> ECEF -> NED about home and
    back), for comparisons with tools that use it.  Points on the tangent plane
    far from home lie above the ellipsoid (7.8 cm at 1 km).

Altitudes are treated as heights above the WGS-84 ellipsoid and as AMSL at the
same time (the geoid undulation is taken as zero): MAVLink's ``alt`` fields are
AMSL and there is no geoid model here.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["WGS84_A", "WGS84_F", "WGS84_E2", "radii_of_curvature", "geodetic_to_ecef", "ecef_to_geodetic",
           "FlatEarth", "TangentPlane", "parse_home", "DEFAULT_HOME"]

WGS84_A = 6378137.0                  #: semi-major axis (m)
WGS84_F = 1.0 / 298.257223563        #: flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  #: first eccentricity squared

#: ArduPilot SITL's default home (CMAC, Canberra): latitude, longitude (deg), altitude AMSL (m).
DEFAULT_HOME = (-35.363261, 149.165230, 584.0)


def radii_of_curvature(lat_deg: float) -> tuple[float, float]:
    """Meridian (``M``) and prime-vertical (``N``) radii of curvature of WGS-84 at a latitude (m)."""
    s = math.sin(math.radians(lat_deg))
    w = 1.0 - WGS84_E2 * s * s
    n = WGS84_A / math.sqrt(w)
    m = WGS84_A * (1.0 - WGS84_E2) / (w * math.sqrt(w))
    return m, n


def geodetic_to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
    """Earth-centred, earth-fixed coordinates (m) of a geodetic point."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    _, n = radii_of_curvature(lat_deg)
    cl = math.cos(lat)
    return np.array([(n + alt_m) * cl * math.cos(lon), (n + alt_m) * cl * math.sin(lon),
                     (n * (1.0 - WGS84_E2) + alt_m) * math.sin(lat)])


def ecef_to_geodetic(xyz) -> tuple[float, float, float]:
    """Geodetic latitude, longitude (deg) and ellipsoidal height (m) of an ECEF point.

    Bowring's initial value refined by Newton iterations on the latitude; converges to
    below 1e-12 rad in a handful of iterations anywhere off the polar axis.
    """
    x, y, z = (float(v) for v in xyz)
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    if p < 1e-9:  # on the polar axis
        b = WGS84_A * math.sqrt(1.0 - WGS84_E2)
        return math.copysign(90.0, z), 0.0, abs(z) - b
    lat = math.atan2(z, p * (1.0 - WGS84_E2))
    for _ in range(10):
        s = math.sin(lat)
        n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s * s)
        h = p / math.cos(lat) - n
        new = math.atan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
        if abs(new - lat) < 1e-14:
            lat = new
            break
        lat = new
    s = math.sin(lat)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s * s)
    h = p / math.cos(lat) - n
    return math.degrees(lat), math.degrees(lon), h


#: home altitudes, m AMSL: the Dead Sea shore to above any airfield (the vehicle files'
#: ``environment.home_altitude_m``, which ``--home`` sets, has the same range)
HOME_ALTITUDE_M = (-400.0, 10000.0)


def _check_home(lat_deg, lon_deg, alt_m):
    vals = (float(lat_deg), float(lon_deg), float(alt_m))
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"home must be finite numbers, got {vals}")
    if not -89.0 <= vals[0] <= 89.0:
        raise ValueError(f"home latitude must lie in [-89, 89] deg, got {vals[0]}")
    if not -180.0 <= vals[1] <= 180.0:
        raise ValueError(f"home longitude must lie in [-180, 180] deg, got {vals[1]}")
    lo, hi = HOME_ALTITUDE_M
    if not lo <= vals[2] <= hi:
        raise ValueError(f"home altitude must lie in [{lo:g}, {hi:g}] m AMSL, got {vals[2]:g}")
    return vals


class FlatEarth:
    """Flat-earth mapping about home with WGS-84 radii of curvature (see the module notes)."""

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float):
        self.lat_deg, self.lon_deg, self.alt_m = _check_home(lat_deg, lon_deg, alt_m)
        m, n = radii_of_curvature(self.lat_deg)
        #: metres per radian of latitude and of longitude at home
        self.m_per_rad_lat = m + self.alt_m
        self.m_per_rad_lon = (n + self.alt_m) * math.cos(math.radians(self.lat_deg))

    @property
    def home(self) -> tuple[float, float, float]:
        return self.lat_deg, self.lon_deg, self.alt_m

    def to_geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """Latitude, longitude (deg) and altitude (m) of a local NED point."""
        lat = self.lat_deg + math.degrees(north_m / self.m_per_rad_lat)
        lon = self.lon_deg + math.degrees(east_m / self.m_per_rad_lon)
        lon = (lon + 180.0) % 360.0 - 180.0
        return lat, lon, self.alt_m - down_m

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """Local NED (m) of a geodetic point (longitude differences wrap across +-180 deg)."""
        dlon = (lon_deg - self.lon_deg + 180.0) % 360.0 - 180.0
        return (math.radians(lat_deg - self.lat_deg) * self.m_per_rad_lat,
                math.radians(dlon) * self.m_per_rad_lon,
                self.alt_m - alt_m)


class TangentPlane:
    """Exact WGS-84 local tangent plane (NED) about home."""

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float):
        self.lat_deg, self.lon_deg, self.alt_m = _check_home(lat_deg, lon_deg, alt_m)
        self.origin = geodetic_to_ecef(self.lat_deg, self.lon_deg, self.alt_m)
        la, lo = math.radians(self.lat_deg), math.radians(self.lon_deg)
        sl, cl, so, co = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)
        #: rows: north, east, down unit vectors in ECEF
        self.R = np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])

    @property
    def home(self) -> tuple[float, float, float]:
        return self.lat_deg, self.lon_deg, self.alt_m

    def to_geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        return ecef_to_geodetic(self.origin + self.R.T @ np.array([north_m, east_m, down_m], float))

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        d = self.R @ (geodetic_to_ecef(lat_deg, lon_deg, alt_m) - self.origin)
        return float(d[0]), float(d[1]), float(d[2])


def parse_home(text: str) -> tuple[float, float, float]:
    """``"LAT,LON,ALT"`` (deg, deg, m AMSL) -> tuple; raises ValueError with a readable message."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise ValueError(f"home must be LAT,LON,ALT (three numbers), got {text!r}")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"home must be LAT,LON,ALT (three numbers), got {text!r}") from None
    return _check_home(*vals)
