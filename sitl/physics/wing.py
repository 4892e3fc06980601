r"""Wing strips (thesis section 2.6, eq. 9-13) and body drag.

Each lifting surface is cut into strips.  A strip is a flat, straight piece of
wing with one airfoil table; its loads are computed at one point, its
aerodynamic centre (the quarter-chord point at mid-span, about which the
table's cm is given), from the local air velocity there.

Frames and inputs
-----------------
FRD body axes, SI units, radians.  ``(vax, vay, vaz)`` is the velocity of the
CG relative to the air in body axes (thesis V_a_b; flying forward gives
``vax > 0``), ``(p, q, r)`` the body rates.

Strip geometry (derived from vectors)
-------------------------------------
Start from a horizontal strip whose axes coincide with the body's: chord axis
``x_s`` forward (trailing edge to leading edge), span axis ``s_s`` along +y,
normal axis ``n_s`` along +z (down); ``(x_s, s_s, n_s)`` is right-handed.

1. **Incidence** ``i_w``: rotate the strip about its own span axis, positive
   leading edge up (nose up): ``x_s = (cos i, 0, -sin i)``, ``n_s = (sin i, 0, cos i)``.
2. **Lateral inclination** ``zeta``: rotate the strip, with its incidence, about
   body x by ``-zeta``.  Without incidence ``n_s = (0, sin zeta, cos zeta)``
   and ``s_s = (0, cos zeta, -sin zeta)``, which is the thesis' eq. 11
   combination ``V_z cos zeta + V_y sin zeta``.  So:

   * ``zeta = +Gamma`` is dihedral Gamma for a strip on the **right** wing (its +y
     end goes up), ``zeta = -Gamma`` is the same dihedral on the **left** wing;
   * ``zeta = +90 deg`` is a vertical fin whose span axis points up (-z) and whose
     normal is +y; ``zeta = -90 deg`` is the same plane with the normal along -y
     (only the sign of a control-surface deflection differs).

   In full: ``x_s = (ci, -sz si, -cz si)``, ``n_s = (si, sz ci, cz ci)``,
   ``s_s = (0, cz, -sz)`` with ``ci = cos i_w``, ``sz = sin zeta`` etc.

Loads of one strip
------------------
* eq. 10: ``V_ef = V_a + omega x r`` at the strip's centre ``r`` (the printed
  matrix is exactly that cross product);
* in-plane flow: ``u = V_ef . x_s``, ``w = V_ef . n_s``; the spanwise component
  ``V_ef . s_s`` is **ignored** (simplification: no sweep/spanwise-flow
  correction, no induced downwash, no stall delay); ``V_a,i = sqrt(u^2 + w^2)``;
* geometric flow angle ``alpha = atan2(w, u)`` (eq. 11); the coefficients are
  looked up at ``alpha + Delta_alpha`` (control surface, below);
* drag along the air's velocity relative to the strip, ``d = -(u x_s + w n_s)/V``;
  lift perpendicular to it in the chord-normal plane, ``l = (w x_s - u n_s)/V``
  (for a horizontal wing at alpha = 0, ``l = -z``: up);
* ``F = q A (C_L l + C_D d)``, ``q = rho V_a,i^2 / 2``;
* moment about the CG: ``M = r x F + q A c C_M s_s`` (nose-up C_M is a
  positive rotation about the span axis; for a horizontal strip that is +pitch).
* ``V_a,i < VA_MIN`` returns zero loads (no NaN).

Control surfaces (thesis ref. [8])
----------------------------------
A plain trailing-edge flap of chord ratio ``E = c_f / c`` deflected by ``delta``
changes the section's effective angle of attack by ``Delta_alpha = tau(E) delta``
with the thin-airfoil flap effectiveness

    tau = 1 - (theta_f - sin theta_f) / pi,    theta_f = acos(2 E - 1)

(thin-airfoil theory: the zero-lift angle of a flapped flat plate is
``alpha_L0 = -(delta/pi)(pi - theta_f + sin theta_f)``; e.g. W. F. Phillips,
*Mechanics of Flight*, 2nd ed., Wiley 2010, sec. 1.7, "ideal section flap
effectiveness"; Abbott & von Doenhoff, *Theory of Wing Sections*, 1959, sec. 8.)
tau(0) = 0, tau(0.25) = 0.609, tau(1) = 1.

**Sign:** ``delta > 0`` moves the trailing edge towards ``+n_s`` (trailing edge
DOWN on a horizontal strip) and *increases* lift.  The notes' form
``Delta_alpha = -tau delta`` is the same with the opposite sign of delta.  On a
``zeta = +90`` fin, ``delta > 0`` moves the trailing edge towards +y (rudder to
the right as seen from behind), giving a side force towards -y.

``delta`` passed to :func:`strip_loads` is the angle of the servo named by
``surface``; ``surface_gain`` (default 1; -1 for a reversed linkage) and an
optional constant ``flap_efficiency`` (default 1; viscous/gap losses, typically
0.7-0.9 for real flaps) multiply it:
``Delta_alpha = surface_gain * flap_efficiency * tau * delta``.  No further
reduction at large deflection is modelled: the table's own stall bounds the
lift; the effectiveness is applied the same way at all alpha (approximate in
reversed flow), and the flap's own C_M increment is not modelled beyond the
shifted table lookup.

Differences from the printed equations (seed text, eq. 9-13)
------------------------------------------------------------
* eq. 9: ``M_i = 1/2 rho V^2 A C_M`` lacks the chord; a moment needs
  ``1/2 rho V^2 A c C_M`` (dimensionally N m).  The chord is used here.
* eq. 11 and eq. 12 disagree on the sign of zeta: eq. 11 measures alpha with
  the normal ``(0, sin zeta, cos zeta)``, eq. 12 rotates the forces back with
  ``R_x(+zeta)``, i.e. with the normal ``(0, -sin zeta, cos zeta)``.  With
  zeta = 90 deg the printed pair gives a fin side force *along* the sideslip.
  Here one set of axes serves both, with eq. 11's sign.
* Order of the rotations: eq. 11 applies the incidence about *body* y and then
  the inclination; eq. 12 applies the inclination outside the incidence.  Here
  the incidence is about the strip's own span axis (eq. 12's order), so a fin's
  incidence (toe) changes its angle of attack.  Identical for zeta = 0.
* eq. 12 builds the force directions from ``i_w - alpha_i`` with ``alpha_i``
  including the control-surface ``Delta_alpha``; a flap changes the coefficients,
  not the direction of the flow, so the geometric flow angle is used for the
  directions and ``alpha + Delta_alpha`` only for the table lookup.
* eq. 12's moment ``(0, -M_i, 0)`` is about body y with a minus sign; here the
  section moment is about the strip's span axis, nose-up positive (the sign of
  the Sheldahl NACA 0021 cm: about -0.5 at +90 deg, centre of pressure aft of
  the quarter chord).  For a horizontal strip it is ``+M`` about body y.
* eq. 13 (``r x F`` summed) is used as printed.

Body drag
---------
:func:`body_drag`: ``F_i = -1/2 rho |V| V_i CdA_i`` per body axis, with ``V`` the
air velocity at the centre of pressure (``V_a + omega x r_cp``) and ``M = r_cp x F``.
Simplification: three independent drag areas, no body lift or cross-flow
coupling, no added mass.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sitl._jit import njit
from sitl.physics.airfoil import AirfoilTable, airfoil_coeffs_k, graft_cm, load_airfoil, resolve_airfoil
from sitl.physics.params import ParamError, build, nonnegative, positive

__all__ = [
    "StripParams", "BodyDragParams", "flap_effectiveness", "strip_axes", "strip_table_key",
    "load_strip_airfoils", "pack_strips", "pack_body_drag", "strip_loads", "strips_total",
    "body_drag", "strips_from_toml",
    "COL_POS", "COL_CHORD_AXIS", "COL_NORMAL_AXIS", "COL_SPAN_AXIS", "COL_AREA", "COL_CHORD",
    "COL_AIRFOIL", "COL_DALPHA_DDELTA", "NCOL_STRIP",
    "COL_CDA", "COL_CP", "NCOL_BODY", "VA_MIN",
]

# ------------------------------------------------------------- packed strip row
#: Columns 0..2: strip centre (aerodynamic centre) in body axes, m.
COL_POS = 0
#: Columns 3..5: chord axis x_s (trailing edge to leading edge), unit vector, body axes.
COL_CHORD_AXIS = 3
#: Columns 6..8: normal axis n_s (down for a horizontal strip), unit vector, body axes.
COL_NORMAL_AXIS = 6
#: Columns 9..11: span axis s_s (+y for a horizontal strip), unit vector, body axes.
COL_SPAN_AXIS = 9
#: Column 12: planform area A, m^2.
COL_AREA = 12
#: Column 13: chord c, m.
COL_CHORD = 13
#: Column 14: index k of the strip's table in the packed airfoil set (stored as float).
COL_AIRFOIL = 14
#: Column 15: d(Delta_alpha)/d(delta) = surface_gain * flap_efficiency * tau (0 without a surface).
COL_DALPHA_DDELTA = 15
#: Number of columns of a packed strip row.
NCOL_STRIP = 16

# ------------------------------------------------------------- packed body-drag row
#: Columns 0..2: drag areas CdA along body x, y, z, m^2.
COL_CDA = 0
#: Columns 3..5: centre of pressure in body axes, m.
COL_CP = 3
#: Number of columns of a packed body-drag row.
NCOL_BODY = 6

#: Below this in-plane airspeed (m/s) a strip returns zero loads.
VA_MIN = 1e-6


def flap_effectiveness(flap_chord_ratio: float) -> float:
    """Thin-airfoil flap effectiveness tau = d(alpha_eff)/d(delta) of a plain flap.

    ``tau = 1 - (theta_f - sin theta_f)/pi``, ``theta_f = acos(2 c_f/c - 1)``.
    """
    e = float(flap_chord_ratio)
    if not 0.0 <= e <= 1.0:
        raise ValueError(f"flap chord ratio {e} outside [0, 1]")
    th = math.acos(2.0 * e - 1.0)
    return 1.0 - (th - math.sin(th)) / math.pi


@dataclass(frozen=True)
class StripParams:
    """One wing strip (a TOML table).

    Keys
    ----
    name : str
        Label used in messages and telemetry.
    position_m : [x, y, z]
        Aerodynamic centre (quarter chord, mid-span) in body axes, m.
    area_m2, chord_m : float
        Planform area and chord, > 0.
    incidence_deg : float
        Incidence i_w about the strip's span axis, leading edge up positive, [-90, 90].
    inclination_deg : float
        Lateral inclination zeta: 0 horizontal, +Gamma dihedral on the right wing,
        -Gamma on the left, +/-90 vertical fin (see module docstring), [-180, 180].
    airfoil : str
        Table file in ``params/airfoils`` (e.g. ``naca0015_re360k_sheldahl.csv``).
    cm_airfoil : str, optional
        Table whose cm replaces the airfoil's (e.g. the NACA 0021 table for a
        section without cm).  Default "" keeps the airfoil's own cm (0 if blank).
    surface : str, optional
        Servo name of the strip's control surface, "" (default) for none.
    flap_chord_ratio : float, optional
        c_f/c of the surface, in (0, 1] when ``surface`` is set (1 = all-moving),
        0 (default) without one.
    surface_gain : float, optional
        Multiplies the servo angle (default 1; -1 for a reversed linkage), non-zero.
    flap_efficiency : float, optional
        Constant factor on tau, in (0, 1] (default 1, ideal thin-airfoil value).
    """

    #: plausible physical range of each key (inclusive; see sitl.physics.params, listed in docs/sitl.md)
    BOUNDS = {
        "position_m": (-10.0, 10.0),            # within 10 m of the CG
        "area_m2": (1e-6, 100.0),               # chord x span, each 1 mm .. 10 m
        "chord_m": (1e-3, 10.0),
        "incidence_deg": (-90.0, 90.0),
        "inclination_deg": (-180.0, 180.0),
        "flap_chord_ratio": (0.0, 1.0),
        "surface_gain": (-10.0, 10.0),
        "flap_efficiency": (0.0, 1.0),
    }
    #: the strip's span, area / chord, m
    SPAN_BOUNDS_M = (1e-3, 10.0)

    name: str
    position_m: tuple[float, float, float]
    area_m2: float = field(metadata={"check": positive, "doc": "m^2"})
    chord_m: float = field(metadata={"check": positive, "doc": "m"})
    incidence_deg: float = field(metadata={"doc": "deg"})
    inclination_deg: float = field(metadata={"doc": "deg"})
    airfoil: str = field(metadata={"doc": "file in params/airfoils"})
    cm_airfoil: str = ""
    surface: str = ""
    flap_chord_ratio: float = 0.0
    surface_gain: float = 1.0
    flap_efficiency: float = 1.0

    def validate(self):
        """Cross-field checks; returns ``(key, expected)`` or None."""
        if not self.name.strip():
            return "name", "a non-empty string"
        lo, hi = self.SPAN_BOUNDS_M
        if not lo <= self.area_m2 / self.chord_m <= hi:
            return "area_m2", (f"an area giving a span (area / chord) in [{lo:g}, {hi:g}] m, got "
                               f"{self.area_m2 / self.chord_m:.6g} m")
        for key in ("airfoil", "cm_airfoil"):
            val = getattr(self, key)
            if key == "cm_airfoil" and val == "":
                continue
            try:
                resolve_airfoil(val)
            except ParamError:
                return key, f"an airfoil table in params/airfoils ({val!r} not found)"
        if self.surface:
            if not 0.0 < self.flap_chord_ratio <= 1.0:
                return "flap_chord_ratio", "a value in (0, 1] when surface is set"
        elif self.flap_chord_ratio != 0.0:
            return "flap_chord_ratio", "0 (or no key) when surface is empty"
        if self.surface_gain == 0.0:
            return "surface_gain", "a non-zero number"
        if self.flap_efficiency <= 0.0:
            return "flap_efficiency", "a value in (0, 1]"
        return None

    @property
    def tau(self) -> float:
        """Flap effectiveness of the surface (0 without one)."""
        return flap_effectiveness(self.flap_chord_ratio) if self.surface else 0.0


@dataclass(frozen=True)
class BodyDragParams:
    """Fuselage drag (a TOML table).

    Keys
    ----
    cd_area_m2 : [CdA_x, CdA_y, CdA_z]
        Drag area along each body axis, m^2, >= 0.
    centre_m : [x, y, z]
        Centre of pressure in body axes, m.
    """

    BOUNDS = {
        "cd_area_m2": (0.0, 10.0),
        "centre_m": (-10.0, 10.0),
    }
    cd_area_m2: tuple[float, float, float] = field(metadata={"check": nonnegative, "doc": "m^2"})
    centre_m: tuple[float, float, float] = field(metadata={"doc": "m"})


def strips_from_toml(tables, source: str, prefix: str = "strip") -> tuple[StripParams, ...]:
    """Build a list of TOML tables (``[[strip]]``) into :class:`StripParams`.

    Error keys read ``prefix[i].key``.
    """
    if not isinstance(tables, (list, tuple)) or not tables:
        raise ParamError(source, prefix, "a non-empty array of tables ([[...]])", tables)
    return tuple(build(StripParams, t, source, f"{prefix}[{i}]") for i, t in enumerate(tables))


# ------------------------------------------------------------- packing
def strip_axes(incidence_rad: float, inclination_rad: float) -> np.ndarray:
    """Rows: chord axis x_s, normal axis n_s, span axis s_s, in body axes."""
    ci, si = math.cos(incidence_rad), math.sin(incidence_rad)
    cz, sz = math.cos(inclination_rad), math.sin(inclination_rad)
    return np.array([
        [ci, -sz * si, -cz * si],
        [si, sz * ci, cz * ci],
        [0.0, cz, -sz],
    ])


def strip_table_key(strip: StripParams) -> str:
    """Key of the strip's table in the ``airfoil_index`` dict of :func:`pack_strips`."""
    return strip.airfoil if not strip.cm_airfoil else f"{strip.airfoil}+cm:{strip.cm_airfoil}"


def load_strip_airfoils(strips) -> tuple[list[AirfoilTable], dict[str, int]]:
    """Load each distinct table the strips use (grafting cm where asked).

    Returns
    -------
    tables : list of AirfoilTable
        In first-use order; pass to :func:`sitl.physics.airfoil.pack_airfoils`.
    airfoil_index : dict
        ``strip_table_key(strip) -> k``; pass to :func:`pack_strips`.
    """
    tables: list[AirfoilTable] = []
    index: dict[str, int] = {}
    for s in strips:
        key = strip_table_key(s)
        if key in index:
            continue
        t = load_airfoil(s.airfoil)
        if s.cm_airfoil:
            t = graft_cm(t, load_airfoil(s.cm_airfoil))
        index[key] = len(tables)
        tables.append(t)
    return tables, index


def pack_strips(strips, airfoil_index: dict[str, int]) -> np.ndarray:
    """Pack strips into rows for :func:`strip_loads` (columns ``COL_*``).

    Parameters
    ----------
    strips : sequence of StripParams
    airfoil_index : dict
        ``strip_table_key(strip)`` (the ``airfoil`` file name when no
        ``cm_airfoil`` is set) -> index k into the packed airfoil set.

    Returns
    -------
    ndarray, shape (nstrip, NCOL_STRIP)
    """
    strips = list(strips)
    rows = np.zeros((len(strips), NCOL_STRIP))
    for j, s in enumerate(strips):
        key = strip_table_key(s)
        if key not in airfoil_index:
            raise KeyError(f"strip {s.name!r}: table {key!r} not in airfoil_index")
        ax = strip_axes(math.radians(s.incidence_deg), math.radians(s.inclination_deg))
        rows[j, COL_POS:COL_POS + 3] = s.position_m
        rows[j, COL_CHORD_AXIS:COL_CHORD_AXIS + 3] = ax[0]
        rows[j, COL_NORMAL_AXIS:COL_NORMAL_AXIS + 3] = ax[1]
        rows[j, COL_SPAN_AXIS:COL_SPAN_AXIS + 3] = ax[2]
        rows[j, COL_AREA] = s.area_m2
        rows[j, COL_CHORD] = s.chord_m
        rows[j, COL_AIRFOIL] = airfoil_index[key]
        rows[j, COL_DALPHA_DDELTA] = s.surface_gain * s.flap_efficiency * s.tau
    return rows


def pack_body_drag(body: BodyDragParams) -> np.ndarray:
    """Pack body drag into a row for :func:`body_drag`: ``[CdA_x, CdA_y, CdA_z, x_cp, y_cp, z_cp]``."""
    row = np.zeros(NCOL_BODY)
    row[COL_CDA:COL_CDA + 3] = body.cd_area_m2
    row[COL_CP:COL_CP + 3] = body.centre_m
    return row


# ------------------------------------------------------------- kernels
@njit(borrow=True, inline="always")
def strip_loads(vax, vay, vaz, p, q, r, rho, row, delta_rad, knots, nknots, coef):
    """Force (body axes) and moment about the CG of one strip.

    Parameters
    ----------
    vax, vay, vaz : float
        Velocity of the CG relative to the air, body axes, m/s.
    p, q, r : float
        Body rates, rad/s.
    rho : float
        Air density, kg/m^3.
    row : ndarray, shape (NCOL_STRIP,)
        Packed strip (:func:`pack_strips`).
    delta_rad : float
        Angle of the strip's servo (ignored when the strip has no surface).
    knots, nknots, coef
        Packed airfoil set (:func:`sitl.physics.airfoil.pack_airfoils`).

    Returns
    -------
    Fx, Fy, Fz, Mx, My, Mz : float
        N and N m.
    alpha_rad : float
        Geometric in-plane flow angle ``atan2(w, u)`` in (-pi, pi] (includes
        incidence and rotation, excludes the control-surface Delta_alpha).
    va_mps : float
        In-plane airspeed of the strip.
    """
    x = row[0]
    y = row[1]
    z = row[2]
    # eq. 10: V_ef = V_a + omega x r
    vx = vax + q * z - r * y
    vy = vay + r * x - p * z
    vz = vaz + p * y - q * x
    u = vx * row[3] + vy * row[4] + vz * row[5]
    w = vx * row[6] + vy * row[7] + vz * row[8]
    va2 = u * u + w * w
    va = math.sqrt(va2)
    if not va >= VA_MIN:   # also catches NaN
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, va
    # atan2(w, u) in (-pi, pi]; for u > 0 it is atan(w / u), the cheaper libm call
    alpha = math.atan(w / u) if u > 0.0 else math.atan2(w, u)
    k = int(row[14])
    cl, cd, cm = airfoil_coeffs_k(k, alpha + row[15] * delta_rad, knots, nknots, coef)
    qa = 0.5 * rho * va2 * row[12]
    qv = 0.5 * rho * va * row[12]         # = qa / va, without two divisions
    fl = qv * cl
    fd = qv * cd
    # F = fl (w x_s - u n_s) - fd (u x_s + w n_s)
    ax = fl * w - fd * u
    an = -(fl * u + fd * w)
    fx = ax * row[3] + an * row[6]
    fy = ax * row[4] + an * row[7]
    fz = ax * row[5] + an * row[8]
    mc = qa * row[13] * cm
    mx = y * fz - z * fy + mc * row[9]
    my = z * fx - x * fz + mc * row[10]
    mz = x * fy - y * fx + mc * row[11]
    return fx, fy, fz, mx, my, mz, alpha, va


@njit(borrow=True)
def strips_total(vax, vay, vaz, p, q, r, rho, rows, deltas, knots, nknots, coef):
    """Sum of :func:`strip_loads` over all rows (eq. 13); ``deltas[j]`` is strip j's servo angle.

    Returns ``(Fx, Fy, Fz, Mx, My, Mz)``.
    """
    fx = fy = fz = mx = my = mz = 0.0
    for j in range(rows.shape[0]):
        a, b, c, d, e, f, _, _ = strip_loads(vax, vay, vaz, p, q, r, rho, rows[j], deltas[j],
                                             knots, nknots, coef)
        fx += a
        fy += b
        fz += c
        mx += d
        my += e
        mz += f
    return fx, fy, fz, mx, my, mz


@njit(borrow=True)
def body_drag(vax, vay, vaz, p, q, r, rho, row):
    """Body drag force (body axes) and moment about the CG.

    ``F_i = -1/2 rho |V| V_i CdA_i`` with ``V = V_a + omega x r_cp``; ``M = r_cp x F``.
    ``row`` from :func:`pack_body_drag`.  Returns ``(Fx, Fy, Fz, Mx, My, Mz)``.
    """
    cx = row[3]
    cy = row[4]
    cz = row[5]
    vx = vax + q * cz - r * cy
    vy = vay + r * cx - p * cz
    vz = vaz + p * cy - q * cx
    k = -0.5 * rho * math.sqrt(vx * vx + vy * vy + vz * vz)
    fx = k * row[0] * vx
    fy = k * row[1] * vy
    fz = k * row[2] * vz
    return fx, fy, fz, cy * fz - cz * fy, cz * fx - cx * fz, cx * fy - cy * fx
