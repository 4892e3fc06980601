"""Propeller aerodynamics: the thesis' "Model 6" blade element + momentum model, in closed form.

The rotor spins **positively about +x_p** (right-hand rule); ``x_p`` is the thrust axis and
``(y_p, z_p)`` complete a right-handed frame.  :func:`prop_loads` takes the hub velocity relative to
the air in that frame and returns the aerodynamic force and moment on the rotor about the hub.
Opposite-handed rotors are handled by the vehicle (mirror image).

Model (see ``docs/propeller.md`` for the derivation and every convention)
---------------------------------------------------------------------------
* Blade element, Model 6 approximations: ``U ~ U_T = Omega R (r + mu sin psi)``,
  ``phi ~ lambda / (r + mu sin psi)``, ``sin phi ~ phi``, ``cos phi ~ 1``, ``dD phi ~ 0`` in thrust;
  quadratic lift ``C_L = C_LM - (C_La alpha - sqrt(C_LD))^2`` and drag ``C_D = C_D0 + C_Da alpha^2``;
  constant chord, linear twist ``theta = theta_0 + theta_tw r``.
* Inflow ``lambda = mu_x + lambda_0 (1 + k_x r cos psi)`` with ``k_x = tan(X/2)``,
  ``X = atan2(mu_yz, |G|)`` and Glauert momentum ``T = 2 rho A v sqrt(V_e^2 + G^2)``, where the
  axial mass-flow velocity ``G = V_x + v`` except in the vortex-ring region, where it is bridged by a
  smooth empirical curve fitted to the standard (Johnson / Leishman) induced-velocity data, so
  that the inflow is unique and continuous.
* The psi- and r-integrals are done in closed form (:func:`model6_coefficients`), including the
  one non-polynomial term ``lambda^3/(r + mu sin psi)`` (principal value inside the reverse-flow
  circle) and an in-plane H-force.
* Outside the range where the quadratic section polars are valid (the angle of attack at the middle
  of each of 4 blade annuli beyond ``[alpha_attached_min, alpha_attached_max]``, or the edgewise
  advance ratio ``mu`` above 1..2) the loads of that annulus blend smoothly (C1) into a
  separated-flow (flat-plate) blade-element model written dimensionally, so a stopped or
  windmilling propeller in any airflow gets a finite, plausible drag.

Everything the vehicle calls is a pure ``@njit`` function of its arguments (no warm-start memory).
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import numpy as np

from sitl._jit import njit
from sitl.physics.params import (ParamError, build, finite, load_toml, main_guard, nonnegative,
                     positive, resolve, strictly_increasing)

__all__ = [
    "SectionParams", "GeometryTable", "PropellerParams", "load_propeller", "pack_propeller",
    "prop_loads", "prop_loads_detail", "model6_coefficients", "model6_coefficients_annulus",
    "mass_flow_velocity", "Propeller", "Coefficients", "hub_velocity", "derived_geometry", "main",
]

# --------------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------------


def _at_least(n: int):
    def check(v):
        return None if len(v) >= n else f"a list of at least {n} numbers"
    return check


@dataclass(frozen=True)
class SectionParams:
    """Blade section polars (``[section]`` table).

    ``cl_max``, ``cl_delta`` and ``cl_alpha_per_rad`` are the thesis' ``C_LM``, ``C_LDelta`` and
    ``C_Lalpha`` in ``C_L = C_LM - (C_Lalpha alpha - sqrt(C_LDelta))^2``: ``C_L(0) = C_LM - C_LDelta``,
    slope at zero ``2 C_Lalpha sqrt(C_LDelta)``, maximum ``C_LM`` at ``alpha = sqrt(C_LDelta)/C_Lalpha``.
    ``cd0`` and ``cd_alpha_per_rad2`` give ``C_D = C_D0 + C_Dalpha alpha^2``.

    Post-stall: the quadratics are used while the 3/4-radius angle of attack lies in
    ``[alpha_attached_min_deg, alpha_attached_max_deg]``; over ``stall_blend_deg`` beyond either edge
    the model blends into a flat plate with normal-force coefficient ``cd90 * sin(alpha)`` (and
    chordwise friction ``cd0``).
    """

    #: plausible physical range of each key (inclusive; see sitl.physics.params, listed in docs/sitl.md)
    BOUNDS = {
        "cl_max": (0.1, 3.0),
        "cl_delta": (1e-4, 5.0),
        "cl_alpha_per_rad": (0.1, 20.0),        # thin-airfoil 2 pi
        "cd0": (1e-4, 0.5),
        "cd_alpha_per_rad2": (0.0, 50.0),
        "cd90": (0.5, 3.0),                     # a flat plate: 1.2 .. 2
        "alpha_attached_min_deg": (-45.0, 0.0),
        "alpha_attached_max_deg": (0.0, 60.0),
        "stall_blend_deg": (0.0, 30.0),
    }
    cl_max: float = field(metadata={"check": finite, "doc": "C_LM, maximum lift coefficient"})
    cl_delta: float = field(metadata={"check": positive, "doc": "C_LDelta, > 0"})
    cl_alpha_per_rad: float = field(metadata={"check": positive, "doc": "C_Lalpha, 1/rad"})
    cd0: float = field(metadata={"check": positive, "doc": "C_D0"})
    cd_alpha_per_rad2: float = field(metadata={"check": nonnegative, "doc": "C_Dalpha, 1/rad^2"})
    cd90: float = field(metadata={"check": positive, "doc": "flat-plate drag coefficient at 90 deg"})
    alpha_attached_min_deg: float
    alpha_attached_max_deg: float
    stall_blend_deg: float = field(metadata={"check": positive})


@dataclass(frozen=True)
class GeometryTable:
    """Blade geometry in the UIUC form (``[geometry]`` table): radius, chord and pitch angle."""

    BOUNDS = {
        "r_over_R": (0.0, 1.0),
        "c_over_R": (0.0, 1.0),
        "beta_deg": (-90.0, 90.0),
    }
    r_over_R: tuple[float, ...] = field(metadata={"check": [_at_least(3), positive, strictly_increasing]})
    c_over_R: tuple[float, ...] = field(metadata={"check": [_at_least(3), positive]})
    beta_deg: tuple[float, ...] = field(metadata={"check": _at_least(3)})

    def validate(self):
        n = len(self.r_over_R)
        if len(self.c_over_R) != n:
            return "c_over_R", f"a list of {n} numbers (as many as r_over_R)"
        if len(self.beta_deg) != n:
            return "beta_deg", f"a list of {n} numbers (as many as r_over_R)"
        if self.r_over_R[-1] < 0.9:
            return "r_over_R", "a table reaching the tip (last value >= 0.9)"
        return None


@dataclass(frozen=True)
class PropellerParams:
    """A propeller file: size, blade geometry (thesis form or UIUC table), section polars.

    Give EITHER ``chord_m``, ``theta0_deg`` and ``theta_tw_deg`` (the thesis' constant chord and
    linear twist, ``theta(r) = theta0 + theta_tw * r`` with ``r`` the radius over R) OR a
    ``[geometry]`` table, from which :func:`derived_geometry` takes a thrust-weighted mean chord and
    a thrust-weighted least-squares linear twist.
    """

    #: plausible physical range of each key (inclusive; see sitl.physics.params, listed in docs/sitl.md)
    BOUNDS = {
        "diameter_m": (0.02, 2.0),              # a 1 in micro propeller to a 80 in lifter
        "blades": (1, 12),
        "hub_radius_ratio": (0.0, 0.6),
        "chord_m": (1e-3, 1.0),
        "theta0_deg": (-90.0, 90.0),
        "theta_tw_deg": (-180.0, 180.0),
    }
    source: str = field(metadata={"doc": "where the numbers come from"})
    diameter_m: float = field(metadata={"check": positive})
    blades: int = field(metadata={"check": positive})
    hub_radius_ratio: float = field(metadata={"check": positive})
    nonuniform_inflow: bool
    section: SectionParams
    name: str = ""
    chord_m: float | None = field(default=None, metadata={"check": positive})
    theta0_deg: float | None = None
    theta_tw_deg: float | None = None
    geometry: GeometryTable | None = None

    def validate(self):
        thesis = (self.chord_m, self.theta0_deg, self.theta_tw_deg)
        given = [v is not None for v in thesis]
        if self.geometry is None:
            for key, g in zip(("chord_m", "theta0_deg", "theta_tw_deg"), given):
                if not g:
                    return key, "this key to be present (or a [geometry] table instead)"
        else:
            for key, g in zip(("chord_m", "theta0_deg", "theta_tw_deg"), given):
                if g:
                    return key, "no such key together with a [geometry] table (give one or the other)"
            r = np.asarray(self.geometry.r_over_R)
            if np.count_nonzero(r >= self.hub_radius_ratio - 1e-9) < 3:
                return "geometry.r_over_R", "at least 3 stations outboard of hub_radius_ratio"
        if self.chord_m is not None and self.chord_m > self.diameter_m / 2:
            return "chord_m", "a chord smaller than the radius"
        s = self.section
        if s.alpha_attached_min_deg >= s.alpha_attached_max_deg:
            return "section.alpha_attached_min_deg", "a value below alpha_attached_max_deg"
        return None

    @property
    def radius_m(self) -> float:
        return 0.5 * self.diameter_m


def derived_geometry(p: PropellerParams) -> tuple[float, float, float]:
    """``(chord_m, theta0_rad, theta_tw_rad)`` of the Model 6 blade.

    With a ``[geometry]`` table the stations outboard of the hub are weighted by ``c r^2`` (section
    thrust scales as chord x dynamic pressure ~ ``c r^2``) with trapezoidal station widths:
    chord = weighted mean of ``c``, twist = weighted least-squares line ``beta ~ theta0 + theta_tw r``.
    """
    if p.geometry is None:
        return p.chord_m, math.radians(p.theta0_deg), math.radians(p.theta_tw_deg)
    R = p.radius_m
    r = np.asarray(p.geometry.r_over_R, float)
    c = np.asarray(p.geometry.c_over_R, float) * R
    b = np.radians(np.asarray(p.geometry.beta_deg, float))
    keep = r >= p.hub_radius_ratio - 1e-9
    r, c, b = r[keep], c[keep], b[keep]
    dr = np.gradient(r) if len(r) > 1 else np.ones(1)     # trapezoid-like station widths
    dr[0] *= 0.5 if len(r) > 2 else 1.0
    dr[-1] *= 0.5 if len(r) > 2 else 1.0
    wgt = c * r ** 2 * dr
    chord = float(np.sum(wgt * c) / np.sum(wgt))
    A = np.vstack([np.ones_like(r), r]).T
    W = np.sqrt(wgt)
    coef, *_ = np.linalg.lstsq(A * W[:, None], b * W, rcond=None)
    return chord, float(coef[0]), float(coef[1])


def load_propeller(path) -> PropellerParams:
    """Read and validate a propeller TOML file (a path, or a name under ``params/propellers``).

    Raises
    ------
    ParamError
        ``FILE: KEY: expected ...`` for a missing, unknown, mistyped or out-of-range key.
    """
    p = resolve(path)
    data = load_toml(p)
    return build(PropellerParams, data, str(p))


# --------------------------------------------------------------------------------------------------
# Packed parameter vector (fixed layout, so several propellers stack into one 2-D array)
# --------------------------------------------------------------------------------------------------
(P_R, P_RI, P_SIGMA, P_TH0, P_THTW, P_A0, P_B, P_A2, P_CD0, P_CDA,
 P_NONUNI, P_CN, P_CF, P_ALO, P_AHI, P_DALPHA, P_M1, P_M2, P_NB, P_CHORD,
 P_AREA, P_QA) = range(22)
# closed-form coefficient groups (geometry x section constants) of model6_coefficients; a block of
# 18 numbers, first for the whole blade [ri, 1] at P_G, then one per annulus
(G_T0, G_TMU, G_TL, G_TLL, G_TKK, G_Q0, G_QMU, G_QL, G_QLL, G_QKK,
 G_H0, G_HL, G_N0, G_NL, G_M0, G_ML, G_MN0, G_MNL) = range(18)
NG = 18
P_G = 22
# annuli: [r_a, r_b], mid radius, blade angle there, attached band as tan(phi) limits, the same
# limits of full separation (beyond the blend), groups,
# two Gauss nodes (r, weight, cos theta, sin theta) of the flat-plate model
A_RA, A_RB, A_RMID, A_THMID, A_TLO, A_THI, A_TSLO, A_TSHI = range(8)
A_G = 8
A_NODES = A_G + NG
NODES_PER_ANNULUS = 1
ANN_STRIDE = A_NODES + 4 * NODES_PER_ANNULUS
N_ANNULI = 4
P_ANN = P_G + NG
# parked rotor (Omega R ~ 0, see _is_parked): every annulus is pure flat plate and U_eff is the same
# at every node, so the node sums collapse to constants (see _parked_loads): thrust (in Lambda and
# in Omega R), torque (the same), Hw, Hn, Mw, Mn factors, and the area-weighted separated-flow
# weight of the whole disk
P_PARK = P_ANN + N_ANNULI * ANN_STRIDE
K_T, K_TO, K_Q, K_QO, K_HW, K_HN, K_MW, K_MN, K_WSUM = range(9)
# groups of every run of consecutive annuli i..j (i <= j), at _run_groups(i, j): the loads of a run
# of annuli with one separated-flow weight (all those in the attached band) take one block
P_RUNS = P_PARK + 9
PACK_SIZE = P_RUNS + NG * N_ANNULI * (N_ANNULI + 1) // 2


@njit(borrow=True)
def _run_groups(i, j):
    """Offset in the packed vector of the groups of the run of annuli ``i..j`` (``i <= j``)."""
    return P_RUNS + NG * (j * (j + 1) // 2 + i)


#: edgewise blend: Model 6 (with its principal-value reverse-flow integrals) is used fully below
#: mu = 1 and not at all above mu = 2, where the flat plate takes over (checked against the
#: element-wise reference, docs/propeller.md)
MU_BLEND = (1.0, 2.0)
MU1 = MU_BLEND[0]
#: cheap Newton steps on the whole-blade inflow equation before the full solve (edgewise/descent),
#: and the relative step below which they stop (measured on the bench flights' rotor states, in
#: descent and transition: stopping at a 1e-6 step, one step later, cost 10-20 % more per solve
#: and saved no full-solve evaluation)
NREF = 3
REF_STOP = 1e-4
#: flat-plate effective speed ``U_eff^2 = (Omega R r)^2 + K_E V_e^2 + Lambda^2``; K_E = (8/(3 pi))^2
#: makes the psi-average <|U| U_T sin psi> of a stopped blade in edgewise flow exact.
K_E = (8.0 / (3.0 * math.pi)) ** 2


def _groups(ra, rb, th0, thtw, A0, B, a2, cd0, cda):
    """The 18 coefficient groups of the Model 6 closed form for r in [ra, rb]."""
    S = [(rb ** (n + 1) - ra ** (n + 1)) / (n + 1) for n in range(8)]
    # Th1(n) = int theta r^n dr, Th2(n) = int theta^2 r^n dr
    T1 = [th0 * S[n] + thtw * S[n + 1] for n in range(4)]
    T2 = [th0 * th0 * S[n] + 2 * th0 * thtw * S[n + 1] + thtw * thtw * S[n + 2] for n in range(4)]
    g = [0.0] * NG
    g[G_T0] = A0 * S[2] + B * T1[2] - a2 * T2[2]
    g[G_TMU] = A0 * S[0] + B * T1[0] - a2 * T2[0]
    g[G_TL] = -B * S[1] + 2 * a2 * T1[1]
    g[G_TLL] = -a2 * S[0]
    g[G_TKK] = -0.5 * a2 * S[2]
    g[G_Q0] = cd0 * S[3] + cda * T2[3]
    g[G_QMU] = cd0 * S[1] + cda * T2[1]
    g[G_QL] = A0 * S[2] + B * T1[2] - a2 * T2[2] - 2 * cda * T1[2]
    g[G_QLL] = -B * S[1] + 2 * a2 * T1[1] + cda * S[1]
    g[G_QKK] = -0.5 * B * S[3] + a2 * T1[3] + 0.5 * cda * S[3]
    g[G_H0] = cd0 * S[1] + cda * T2[1]
    g[G_HL] = 0.5 * A0 * S[0] + 0.5 * B * T1[0] - 0.5 * a2 * T2[0] - cda * T1[0]
    g[G_N0] = 0.5 * A0 * S[2] + 0.5 * B * T1[2] - 0.5 * a2 * T2[2] - cda * T1[2]
    g[G_NL] = -B * S[1] + 2 * a2 * T1[1] + cda * S[1]
    g[G_M0] = A0 * S[2] + B * T1[2] - a2 * T2[2]
    g[G_ML] = -0.5 * B * S[1] + a2 * T1[1]
    g[G_MN0] = -0.5 * B * S[3] + a2 * T1[3]
    g[G_MNL] = -a2 * S[2]
    return g


def pack_propeller(p: PropellerParams) -> np.ndarray:
    """Pack a :class:`PropellerParams` into the float64 vector :func:`prop_loads` reads."""
    chord, th0, thtw = derived_geometry(p)
    s = p.section
    R = p.radius_m
    ri = p.hub_radius_ratio
    pk = np.zeros(PACK_SIZE)
    pk[P_R] = R
    pk[P_RI] = ri
    sigma = pk[P_SIGMA] = p.blades * chord / (math.pi * R)
    pk[P_TH0] = th0
    pk[P_THTW] = thtw
    A0 = pk[P_A0] = s.cl_max - s.cl_delta
    B = pk[P_B] = 2.0 * s.cl_alpha_per_rad * math.sqrt(s.cl_delta)
    a2 = pk[P_A2] = s.cl_alpha_per_rad ** 2
    cd0 = pk[P_CD0] = s.cd0
    cda = pk[P_CDA] = s.cd_alpha_per_rad2
    pk[P_NONUNI] = 1.0 if p.nonuniform_inflow else 0.0
    pk[P_CN] = s.cd90
    pk[P_CF] = s.cd0
    alo = pk[P_ALO] = math.radians(s.alpha_attached_min_deg)
    ahi = pk[P_AHI] = math.radians(s.alpha_attached_max_deg)
    pk[P_DALPHA] = math.radians(s.stall_blend_deg)
    m1, m2 = MU_BLEND
    pk[P_M1] = m1 / math.sqrt(1 + m1 * m1)
    pk[P_M2] = m2 / math.sqrt(1 + m2 * m2)
    pk[P_NB] = p.blades
    pk[P_CHORD] = chord
    pk[P_AREA] = math.pi * R * R
    g = _groups(ri, 1.0, th0, thtw, A0, B, a2, cd0, cda)
    pk[P_G:P_G + NG] = g
    pk[P_QA] = 2.0 - 0.5 * sigma * g[G_TLL]
    edges = np.linspace(ri, 1.0, N_ANNULI + 1)
    x, w = np.polynomial.legendre.leggauss(NODES_PER_ANNULUS)
    lim = math.radians(89.0)
    for k in range(N_ANNULI):
        b = P_ANN + k * ANN_STRIDE
        ra, rb = edges[k], edges[k + 1]
        rm = 0.5 * (ra + rb)
        thm = th0 + thtw * rm
        pk[b + A_RA] = ra
        pk[b + A_RB] = rb
        pk[b + A_RMID] = rm
        pk[b + A_THMID] = thm
        # the band alpha in [alo, ahi] <=> Lambda / (Omega R r_mid) in [tan(thm - ahi), tan(thm - alo)]
        # (clipped to +-89 deg: the fast path is then only taken where the weight is surely 0)
        pk[b + A_TLO] = math.tan(max(-lim, min(lim, thm - ahi)))
        pk[b + A_THI] = math.tan(max(-lim, min(lim, thm - alo)))
        # fully separated <=> alpha >= ahi + dalpha (Lambda / (Omega R r_mid) <= A_TSLO) or
        # alpha <= alo - dalpha (>= A_TSHI); an angle beyond +-89 deg disables that side (+-inf) or
        # is clipped where clipping only narrows the fast path
        up = thm - ahi - pk[P_DALPHA]
        dn = thm - alo + pk[P_DALPHA]
        pk[b + A_TSLO] = math.tan(min(lim, up)) if up > -lim else -math.inf
        pk[b + A_TSHI] = math.tan(max(-lim, dn)) if dn < lim else math.inf
        pk[b + A_G:b + A_G + NG] = _groups(ra, rb, th0, thtw, A0, B, a2, cd0, cda)
        for j in range(NODES_PER_ANNULUS):
            r = 0.5 * (rb - ra) * x[j] + rm
            th = th0 + thtw * r
            pk[b + A_NODES + 4 * j: b + A_NODES + 4 * j + 4] = r, 0.5 * (rb - ra) * w[j], math.cos(th), math.sin(th)
    for j in range(N_ANNULI):
        for i in range(j + 1):
            g0 = _run_groups(i, j)
            pk[g0:g0 + NG] = _groups(edges[i], edges[j + 1], th0, thtw, A0, B, a2, cd0, cda)
    _pack_parked(pk)
    return pk


def _pack_parked(pk):
    """Fill the parked-rotor constants ``pk[P_PARK:]`` from the flat-plate nodes (see :func:`_parked_loads`)."""
    R = pk[P_R]
    cN = pk[P_CN]
    cf = pk[P_CF]
    K = 0.5 * pk[P_CHORD] * R * pk[P_NB]
    a1 = a2 = a3 = a4 = a5 = 0.0
    wsum = 0.0
    for k in range(N_ANNULI):
        b = P_ANN + k * ANN_STRIDE
        for j in range(NODES_PER_ANNULUS):
            r, wq, c, s = pk[b + A_NODES + 4 * j: b + A_NODES + 4 * j + 4]
            a1 += wq * (cN * c * c + cf * s * s)
            a2 += wq * r * s * c * (cf - cN)
            a3 += wq * (cN * s * s + cf * c * c)
            a4 += wq * r * r * (cN * c * c + cf * s * s)
            a5 += wq * r * r * (cN * s * s + cf * c * c)
        wsum += pk[b + A_RB] ** 2 - pk[b + A_RA] ** 2
    pk[P_PARK + K_T] = K * a1
    pk[P_PARK + K_TO] = -K * a2
    pk[P_PARK + K_Q] = K * R * a2
    pk[P_PARK + K_QO] = K * R * a5
    pk[P_PARK + K_HW] = 0.5 * K * a3
    pk[P_PARK + K_HN] = 0.5 * K * a2
    pk[P_PARK + K_MW] = 0.5 * K * R * a2
    pk[P_PARK + K_MN] = 0.5 * K * R * a4
    pk[P_PARK + K_WSUM] = wsum / (1.0 - pk[P_RI] ** 2)


# --------------------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------------------
@njit(borrow=True)
def _smoothstep(x):
    """C1 ramp: 0 for x <= 0, 1 for x >= 1, 3x^2 - 2x^3 between."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    return x * x * (3.0 - 2.0 * x)


# Vortex-ring bridge, in s = V_x / v (axial hub speed over mean induced velocity).  The axial mass
# flow velocity through the disk is v*h(s): h = 1 + s (normal/climb, s >= 0), h = -(1 + s)
# (windmill brake, s <= -2.2), and between them a C1 cubic Hermite through knots fitted to the
# empirical induced-velocity curve v/v_h = 1 - 1.125x - 1.372x^2 - 1.718x^3 - 0.655x^4, x = V/v_h
# (Leishman, Principles of Helicopter Aerodynamics, 2nd ed., sec. 2.14, a fit to the measurements
# compiled by Johnson): the knots were fitted to that curve (3 % RMS, 7 % max on v/v_h over
# -1.9 < x < 0) under the constraint 2h - s h' >= 0.2, which makes the momentum mass flow m(v)
# strictly increasing in v with a margin, so that together with the blade thrust the inflow
# equation keeps a single root (no hysteresis fold) -- checked in tests/sitl/test_propeller.py.
VRS_KNOTS_S = (0.0, -0.72, -1.45, -2.2)
VRS_KNOTS_H = (1.0, 0.2311, 0.5782, 1.2)
VRS_KNOTS_DH = (1.0, -0.2633, -0.6574, -1.0)
VRS_S_WINDMILL = -2.2


@njit(borrow=True)
def _vrs_bridge(s):
    """h(s), dh/ds on the vortex-ring bridge ``VRS_S_WINDMILL < s < 0`` (C1 cubic Hermite)."""
    S0, S1, S2, S3 = VRS_KNOTS_S
    H0, H1, H2, H3 = VRS_KNOTS_H
    D0, D1, D2, D3 = VRS_KNOTS_DH
    if s > S1:
        a, L, ha, hb, da, db = S0, S1 - S0, H0, H1, D0, D1
    elif s > S2:
        a, L, ha, hb, da, db = S1, S2 - S1, H1, H2, D1, D2
    else:
        a, L, ha, hb, da, db = S2, S3 - S2, H2, H3, D2, D3
    iL = 1.0 / L
    t = (s - a) * iL
    t2 = t * t
    t3 = t2 * t
    h = (2 * t3 - 3 * t2 + 1) * ha + (t3 - 2 * t2 + t) * L * da + (-2 * t3 + 3 * t2) * hb \
        + (t3 - t2) * L * db
    dh = ((6 * t2 - 6 * t) * ha + (-6 * t2 + 6 * t) * hb) * iL + (3 * t2 - 4 * t + 1) * da \
        + (3 * t2 - 2 * t) * db
    return h, dh


@njit(borrow=True)
def mass_flow_velocity(vx, v):
    """Signed axial mass-flow velocity ``G`` through the disk and ``dG/dv``.

    ``G = vx + v`` (momentum theory) except in the vortex-ring / turbulent-wake region
    (``vx`` and ``v`` of opposite sign, ``|vx| < 2.2 |v|``) where ``G = v h(vx/v)``.  The Glauert
    mass-flow speed is then ``U_m = sqrt(V_e^2 + G^2)`` and the momentum thrust ``2 rho A v U_m``.
    """
    if vx * v < 0.0 and abs(vx) < -VRS_S_WINDMILL * abs(v):
        s = vx / v
        h, dh = _vrs_bridge(s)
        return v * h, h - s * dh
    return vx + v, 1.0


@njit(borrow=True, inline="always")
def _antider(r, mu):
    """Continuous antiderivatives G1..G6 at r of the non-polynomial psi-averages, so that
    ``N_j = int_a^b ... dr = G_j(b) - G_j(a)``:

    N1 = int r <1/u>,  N2 = int r^3 <c^2/u>, N3 = int <s/u>, N4 = int r^2 <s c^2/u>,
    N5 = int r <c^2/u>, N6 = int r^3 <c^4/u>   (u = r + mu sin psi, s = sin psi, c = cos psi,
    <.> = psi-average, principal value inside the reverse-flow circle r < mu).

    For r >= mu they are Laurent polynomials in p = 1/(r + sqrt(r^2 - mu^2)) (no cancellation as
    mu -> 0); for r < mu, polynomials in q = r/mu; both forms agree at r = mu.
    """
    m2 = mu * mu
    if mu == 0.0:                         # axial flow: p = 1/(2r)
        r3 = r * r * r
        return r, r3 / 6.0, 0.0, 0.0, 0.5 * r, r3 / 8.0
    if r < mu:
        q = r / mu
        q2 = q * q
        q3 = q2 * q
        q5 = q3 * q2
        return (0.0, m2 * mu * q5 / 5.0, q, m2 * (q3 / 6.0 - q5 / 5.0), mu * q3 / 3.0,
                m2 * mu * (0.3 * q5 - q5 * q2 / 7.0))
    d = r * r - m2
    w = math.sqrt(d) if d > 0.0 else 0.0
    ip = r + w                            # = 1/p
    p = 1.0 / ip
    x = m2 * p * p                        # = mu^2 p^2 <= 1
    ip3 = ip * ip * ip
    m2p = m2 * p
    g1 = w
    g2 = (ip3 / 3.0 + 2.0 * m2 * ip + x * x * x * ip3 * (2.0 / 3.0 + 0.2 * x)) / 16.0
    g3 = mu * p
    g4 = -0.5 * mu * (ip / 8.0 + m2p * (-1.0 / 8.0 + x / 24.0 + x * x / 40.0))
    g5 = 0.25 * ip + m2p * x / 12.0
    g6 = (ip3 + 5.0 * m2 * ip + m2 * m2p * (2.0 + x * (2.0 + x * (0.2 - x / 7.0)))) / 64.0
    return g1, g2, g3, g4, g5, g6


@njit(borrow=True, inline="always")
def _m6_block(mu, lam, kap, pk, g, n1, n2, n3, n4, n5, n6):
    """Model 6 coefficients from a block of groups at ``pk[g:]`` and the non-polynomial integrals."""
    h = 0.5 * pk[P_SIGMA]
    m2h = 0.5 * mu * mu
    k2 = kap * kap
    lam2 = lam * lam
    a2 = pk[P_A2]
    ct = pk[g + G_T0] + m2h * pk[g + G_TMU] + lam * pk[g + G_TL] + lam2 * pk[g + G_TLL] + k2 * pk[g + G_TKK]
    cq = (pk[g + G_Q0] + m2h * pk[g + G_QMU] + lam * pk[g + G_QL] + lam2 * pk[g + G_QLL]
          + k2 * pk[g + G_QKK] - a2 * lam * (lam2 * n1 + 3.0 * k2 * n2))
    chw = -mu * (pk[g + G_H0] + lam * pk[g + G_HL]) + a2 * lam * (lam2 * n3 + 3.0 * k2 * n4)
    chn = kap * (pk[g + G_N0] + lam * pk[g + G_NL] - a2 * (3.0 * lam2 * n5 + k2 * n6))
    cmw = -mu * (pk[g + G_M0] + lam * pk[g + G_ML])
    cmn = kap * (pk[g + G_MN0] + lam * pk[g + G_MNL])
    return h * ct, h * cq, h * chw, h * chn, h * cmw, h * cmn


@njit(borrow=True, inline="always")
def model6_coefficients(mu, lam, kap, pk):
    """Closed-form Model 6 coefficients at edgewise advance ratio ``mu``, mean inflow ``lam`` and
    inflow-skew amplitude ``kap = k_x lambda_0``, whole blade ``r in [r_i, 1]``.

    Returns ``(CT, CQ, CHw, CHn, CMw, CMn)``: thrust ``T/(rho pi R^2 (Omega R)^2)``, torque
    ``Q/(rho pi R^3 (Omega R)^2)`` (= the thesis' C_P), in-plane force along the edgewise flow
    direction ``e_w`` (the direction the hub moves in the disk plane) and along ``e_n = x_p x e_w``,
    and the moments about ``e_w`` and ``e_n`` (normalised by ``rho pi R^3 (Omega R)^2``).
    The psi-averaged integrands and their r-integrals are listed in ``docs/propeller.md``.
    """
    u1, u2, u3, u4, u5, u6 = _antider(1.0, mu)
    l1, l2, l3, l4, l5, l6 = _antider(pk[P_RI], mu)
    return _m6_block(mu, lam, kap, pk, P_G, u1 - l1, u2 - l2, u3 - l3, u4 - l4, u5 - l5, u6 - l6)


@njit(borrow=True)
def model6_coefficients_annulus(mu, lam, kap, pk, k):
    """As :func:`model6_coefficients` over annulus ``k`` only (the annuli sum to the whole blade)."""
    b = P_ANN + k * ANN_STRIDE
    u1, u2, u3, u4, u5, u6 = _antider(pk[b + A_RB], mu)
    l1, l2, l3, l4, l5, l6 = _antider(pk[b + A_RA], mu)
    return _m6_block(mu, lam, kap, pk, b + A_G, u1 - l1, u2 - l2, u3 - l3, u4 - l4, u5 - l5, u6 - l6)


@njit(borrow=True, inline="always")
def _flat_plate(OR, ve, Lam, v, kx, pk, b, full):
    """Separated-flow blade element over annulus block ``b`` (flat plate: normal force
    ``cd90 |U| U_n``, chordwise friction ``cd0 |U| U_c``), dimensional (per unit rho).

    The psi-integrals are exact with ``|U|`` replaced by ``U_eff(r)``, the r-integral is
    ``NODES_PER_ANNULUS``-point Gauss-Legendre.  Returns ``(T, Q, Hw, Hn, Mw, Mn, dT/dLambda)``; with ``full = False`` only the
    thrust and its derivative.
    """
    R = pk[P_R]
    cN = pk[P_CN]
    cf = pk[P_CF]
    K = 0.5 * pk[P_CHORD] * R * pk[P_NB]
    ke = K_E * ve * ve + Lam * Lam
    T = 0.0
    dT = 0.0
    Q = 0.0
    Hw = 0.0
    Hn = 0.0
    Mw = 0.0
    Mn = 0.0
    vkx = v * kx
    for k in range(NODES_PER_ANNULUS):
        j = b + A_NODES + 4 * k
        r = pk[j]
        wq = pk[j + 1]
        c = pk[j + 2]
        s = pk[j + 3]
        Ut = OR * r
        ue = math.sqrt(Ut * Ut + ke)
        un = Ut * s - Lam * c           # <U_n>, normal to the chord
        uc = Ut * c + Lam * s           # <U_c>, along the chord
        g = wq * ue
        tk = cN * un * c - cf * uc * s
        T += g * tk
        dT -= g * (cN * c * c + cf * s * s) - (wq * Lam / ue * tk if ue > 0.0 else 0.0)
        if full:
            Q += g * r * (cN * un * s + cf * uc * c)
            Hw -= g * 0.5 * ve * (cN * s * s + cf * c * c)
            Hn += g * 0.5 * vkx * r * s * c * (cf - cN)
            Mw -= g * r * 0.5 * ve * s * c * (cN - cf)
            Mn -= g * r * 0.5 * vkx * r * (cN * c * c + cf * s * s)
    return K * T, K * R * Q, K * Hw, K * Hn, K * R * Mw, K * R * Mn, K * dT


@njit(borrow=True)
def _is_parked(OR, ve, Lam):
    """Whether :func:`_parked_loads` applies: the rotor is stopped, or turns so slowly that every
    annulus has separated-flow weight 1 (the first test of :func:`_annulus_weight`) and
    ``(Omega R)^2 <= 1e-14 U_eff^2``, so that ``U_eff`` is the same at every node to 5e-15."""
    return OR == 0.0 or (not OR > 1e-9 * (1.0 + ve + abs(Lam))
                         and OR * OR <= 1e-14 * (K_E * ve * ve + Lam * Lam))


@njit(borrow=True)
def _parked_loads(OR, ve, Lam, vkx, pk):
    """:func:`_flat_plate` summed over all annuli for a parked rotor (:func:`_is_parked`), in closed form.

    Every annulus has separated-flow weight 1 and the effective speed
    ``U_eff = sqrt(K_E V_e^2 + Lambda^2)`` is the same at every node, so with
    ``<U_n> = Omega R r sin theta - Lambda cos theta`` and ``<U_c> = Omega R r cos theta + Lambda sin theta``
    each node sum is a constant of the blade (``pk[P_PARK:]``) times a product of ``U_eff``,
    ``Lambda``, ``Omega R``, ``V_e`` and ``v k_x``: the same loads as the node-by-node sum up to
    round-off, at a fraction of the cost.  Returns ``(T, Q, Hw, Hn, Mw, Mn, dT/dLambda)`` per unit rho.
    """
    ue = math.sqrt(K_E * ve * ve + Lam * Lam)
    kt = pk[P_PARK + K_T]
    tsum = pk[P_PARK + K_TO] * OR - kt * Lam
    dT = -kt * ue + Lam / ue * tsum if ue > 0.0 else 0.0
    return (ue * tsum, ue * (pk[P_PARK + K_QO] * OR + pk[P_PARK + K_Q] * Lam), -pk[P_PARK + K_HW] * ue * ve,
            pk[P_PARK + K_HN] * ue * vkx, pk[P_PARK + K_MW] * ue * ve, -pk[P_PARK + K_MN] * ue * vkx, dT)


@njit(borrow=True)
def _edge_weight(OR, ve, pk):
    """Separated-flow weight from the edgewise advance ratio: 0 below mu = 1, 1 above mu = 2."""
    if ve <= MU1 * OR:
        return 0.0
    den = math.sqrt(ve * ve + OR * OR)
    return _smoothstep((ve / den - pk[P_M1]) / (pk[P_M2] - pk[P_M1]))


@njit(borrow=True, inline="always")
def _annulus_weight(OR, ve, Lam, wm, pk, b):
    """Separated-flow weight of annulus block ``b``, ``w = 1 - (1 - w_alpha)(1 - w_mu)``, and
    ``dw/dLambda`` (only ``w_alpha`` depends on the inflow).

    ``w_alpha`` ramps (C1) from 0 to 1 as the annulus' mid-radius angle of attack
    ``theta(r_m) - atan2(Lambda, Omega R r_m)`` leaves ``[alpha_attached_min, alpha_attached_max]``
    by ``stall_blend_deg``.
    """
    if not OR > 1e-9 * (1.0 + ve + abs(Lam)):
        return 1.0, 0.0
    q = OR * pk[b + A_RMID]
    if q * pk[b + A_TLO] <= Lam <= q * pk[b + A_THI]:
        return wm, 0.0                    # fast path: inside the attached band
    if Lam <= q * pk[b + A_TSLO] or Lam >= q * pk[b + A_TSHI]:
        return 1.0, 0.0                   # fast path: beyond the blend, fully separated (w_alpha = 1)
    a = pk[b + A_THMID] - math.atan(Lam / q)   # = atan2(Lam, q) as q > 0; atan is the cheaper libm call
    da = pk[P_DALPHA]
    dadL = -q / (Lam * Lam + q * q)
    x1 = (pk[P_ALO] - a) / da
    x2 = (a - pk[P_AHI]) / da
    wa = _smoothstep(x1) + _smoothstep(x2)
    dwa = 0.0
    if 0.0 < x1 < 1.0:
        dwa -= 6.0 * x1 * (1.0 - x1) / da * dadL
    if 0.0 < x2 < 1.0:
        dwa += 6.0 * x2 * (1.0 - x2) / da * dadL
    if wa >= 1.0:
        wa = 1.0
        dwa = 0.0
    return 1.0 - (1.0 - wa) * (1.0 - wm), (1.0 - wm) * dwa


@njit(borrow=True, inline="always")
def _run_end(OR, ve, Lam, wm, pk, i, w, dw):
    """The last annulus ``j`` of the run ``i..j`` of consecutive annuli sharing annulus ``i``'s
    weight ``w`` and derivative ``dw`` (:func:`_annulus_weight`; the annuli in the attached band all
    have ``(wm, 0)``), and the weight and derivative of annulus ``j + 1`` (zeros past the tip).

    Model 6 is linear in the groups, so over a run it is one block of the run's groups
    (:func:`_run_groups`) instead of one per annulus.
    """
    j = i
    while j + 1 < N_ANNULI:
        wn, dwn = _annulus_weight(OR, ve, Lam, wm, pk, P_ANN + (j + 1) * ANN_STRIDE)
        if wn != w or dwn != dw:
            return j, wn, dwn
        j += 1
    return j, 0.0, 0.0


@njit(borrow=True)
def _skew(ve, G, pk):
    """k_x = tan(X/2), X = atan2(V_e, |G|), written without trigonometry.

    ``G`` is the axial mass-flow velocity (:func:`mass_flow_velocity`): ``V_x + v`` outside the
    vortex-ring region, so this is the thesis' ``X = atan(mu_y / (mu_x + lambda_0))``; inside it
    ``G`` stays of the order of ``v``, so the skew does not jump to 90 deg when ``V_x + v`` crosses 0.
    """
    if pk[P_NONUNI] == 0.0 or ve == 0.0:
        return 0.0
    return ve / (abs(G) + math.sqrt(ve * ve + G * G))


@njit(borrow=True, inline="always")
def _thrust6(pk, g, OR, ve, Lam, vk):
    """Model 6 thrust of a group block, dimensional per unit rho, and its partials in Lambda, vk."""
    hA = 0.5 * pk[P_SIGMA] * pk[P_AREA]
    t = hA * (pk[g + G_T0] * OR * OR + 0.5 * pk[g + G_TMU] * ve * ve + pk[g + G_TL] * Lam * OR
              + pk[g + G_TLL] * Lam * Lam + pk[g + G_TKK] * vk * vk)
    dL = hA * (pk[g + G_TL] * OR + 2.0 * pk[g + G_TLL] * Lam)
    dk = hA * 2.0 * pk[g + G_TKK] * vk
    return t, dL, dk


@njit(borrow=True, inline="always")
def _residual(v, OR, vx, ve, pk):
    """f(v) = momentum thrust - blade thrust (both per unit rho), df/dv, and whether df is exact."""
    area = pk[P_AREA]
    Lam = vx + v
    # momentum: 2 A v U_m, U_m = sqrt(V_e^2 + G^2)
    if vx * v < 0.0 and abs(vx) < -VRS_S_WINDMILL * abs(v):
        sv = vx / v
        hh, dh = _vrs_bridge(sv)
        G = v * hh
        dG = hh - sv * dh
    else:
        G = Lam
        dG = 1.0
    Um = math.sqrt(ve * ve + G * G)
    iUm = 1.0 / Um if Um > 0.0 else 0.0
    m = 2.0 * area * v * Um
    dm = 2.0 * area * (Um + v * G * dG * iUm)
    if _is_parked(OR, ve, Lam):           # parked: all flat plate, closed form (its thrust has no skew)
        r = _parked_loads(OR, ve, Lam, 0.0, pk)
        return m - r[0], dm - r[6], True
    # inflow skew k_x = V_e / (|G| + U_m) = (U_m - |G|) / V_e and d(k_x v)/dv
    kx = 0.0
    dvk = 0.0
    if pk[P_NONUNI] != 0.0 and ve > 0.0:
        aG = abs(G)
        sg = 1.0 if G > 0.0 else (-1.0 if G < 0.0 else 0.0)
        if ve > 1e-4 * aG:
            ive = 1.0 / ve                # (the division does not depend on the iterate)
            kx = (Um - aG) * ive
            dkx = (G * iUm - sg) * ive * dG
        else:                             # tiny edgewise speed: avoid the cancellation
            kx = ve / (aG + Um)
            dkx = -kx * (sg + G * iUm) / (aG + Um) * dG
        dvk = kx + v * dkx
    vk = kx * v
    wm = _edge_weight(OR, ve, pk)
    exact = True
    T = 0.0
    dT = 0.0
    allzero = wm == 0.0
    if allzero:
        for k in range(N_ANNULI):
            b = P_ANN + k * ANN_STRIDE
            q = OR * pk[b + A_RMID]
            if not (q * pk[b + A_TLO] <= Lam <= q * pk[b + A_THI]) or not OR > 0.0:
                allzero = False
                break
    if allzero:
        t, dL, dk = _thrust6(pk, P_G, OR, ve, Lam, vk)
        T = t
        dT = dL + dk * dvk
    else:
        for k in range(N_ANNULI):
            b = P_ANN + k * ANN_STRIDE
            w, dw = _annulus_weight(OR, ve, Lam, wm, pk, b)
            t6 = 0.0
            tf = 0.0
            if w < 1.0:
                t6, dL, dk = _thrust6(pk, b + A_G, OR, ve, Lam, vk)
                T += (1.0 - w) * t6
                dT += (1.0 - w) * (dL + dk * dvk)
            if w > 0.0:
                r = _flat_plate(OR, ve, Lam, v, kx, pk, b, False)
                tf = r[0]
                T += w * tf
                dT += w * r[6]
            dT += dw * (tf - t6)          # the blend weight moves with the inflow angle
    return m - T, dm - dT, exact


@njit(borrow=True, inline="always")
def _weight_estimate(OR, ve, Lam, pk, b):
    """:func:`_annulus_weight` of annulus block ``b`` at ``w_mu = 0`` without the arctangent, for a
    starting guess: inside a blend the angle beyond the band's edge is
    ``atan((y - x) / (1 + x y))`` (``x = Lambda / (Omega R r_mid)``, ``y`` the edge's tangent), at
    most ``stall_blend_deg`` there, and its arctangent is taken to the fifth power (1e-8 rad at 5 deg)."""
    if not OR > 1e-9 * (1.0 + ve + abs(Lam)):
        return 1.0, 0.0
    q = OR * pk[b + A_RMID]
    if q * pk[b + A_TLO] <= Lam <= q * pk[b + A_THI]:
        return 0.0, 0.0
    if Lam <= q * pk[b + A_TSLO] or Lam >= q * pk[b + A_TSHI]:
        return 1.0, 0.0
    da = pk[P_DALPHA]
    x = Lam / q
    # past the upper edge (alpha > alpha_max, Lambda below q tan(theta - alpha_max)) or the lower one
    y = pk[b + A_TLO] if Lam < q * pk[b + A_TLO] else pk[b + A_THI]
    den = 1.0 + x * y
    if not den > 0.0 or not abs(y) < 57.0:      # an edge clipped at 89 deg: take the exact weight
        return _annulus_weight(OR, ve, Lam, 0.0, pk, b)
    z = (y - x) / den if Lam < q * pk[b + A_TLO] else (x - y) / den
    z2 = z * z
    t = z * (1.0 - z2 * (1.0 / 3.0 - 0.2 * z2)) / da
    dt = (1.0 - z2 * (1.0 - z2)) * (1.0 + y * y) / (den * den) / (q * da)   # d t / d Lambda, magnitude
    if t <= 0.0:
        return 0.0, 0.0
    if t >= 1.0:
        return 1.0, 0.0
    w = t * t * (3.0 - 2.0 * t)
    return w, (-1.0 if Lam < q * pk[b + A_TLO] else 1.0) * 6.0 * t * (1.0 - t) * dt


@njit(borrow=True, inline="always")
def _separated_share(OR, ve, L, v, vk, pk, ia):
    """The blade's thrust coefficients with the annuli out of the attached band taken out at their
    estimated weights (:func:`_weight_estimate` at the inflow ``L``), and those annuli's weighted
    flat-plate thrust over the disc area (``ia = 1 / A``) with its derivative in ``v`` (the weights'
    slope included): ``(c0, cmu, c1, c2, ckk, t_sep, dt_sep, blend)``, ``blend`` when an annulus is
    inside its blend (its weight moves with the inflow)."""
    c0 = pk[P_G + G_T0]
    cmu = pk[P_G + G_TMU]
    c1 = pk[P_G + G_TL]
    c2 = pk[P_G + G_TLL]
    ck = pk[P_G + G_TKK]
    ts = 0.0
    dts = 0.0
    blend = False
    for k in range(N_ANNULI):
        b = P_ANN + k * ANN_STRIDE
        w, dw = _weight_estimate(OR, ve, L, pk, b)
        if w > 0.0:
            c0 -= w * pk[b + A_G + G_T0]
            cmu -= w * pk[b + A_G + G_TMU]
            c1 -= w * pk[b + A_G + G_TL]
            c2 -= w * pk[b + A_G + G_TLL]
            ck -= w * pk[b + A_G + G_TKK]
            r = _flat_plate(OR, ve, L, v, 0.0, pk, b, False)
            ts += w * r[0] * ia
            dts += w * r[6] * ia
            if dw != 0.0:
                blend = True
                t6, _, _ = _thrust6(pk, b + A_G, OR, ve, L, vk)
                dts += dw * (r[0] - t6) * ia
    return c0, cmu, c1, c2, ck, ts, dts, blend


@njit(borrow=True, inline="always")
def _stalled_start(OR, vx, ve, La, pk):
    """Starting ``v`` of a rotor some of whose annuli are out of the attached band at the inflow
    ``La``: the quadratic of the attached start with those annuli's weights taken at ``La``, Model 6
    over the rest of the blade, their flat plate (and the weights' slope) linearised at ``La``, and
    ``U_m`` linearised and the skew frozen there.  Returns ``(v, blend, ok)``: ``blend`` when an
    annulus is inside a blend (its weight moves with the inflow), ``ok`` when the quadratic has a root."""
    h = 0.5 * pk[P_SIGMA]
    va = La - vx
    c0, cmu, c1, c2, _, tf, dtf, blend = _separated_share(OR, ve, La, va, 0.0, pk, 1.0 / pk[P_AREA])
    # momentum 2 (L - vx) U_m with U_m ~ U_a + (La / U_a) (L - La) (exact at ve = 0) when the
    # mass flow is L (no vortex-ring bridge), the skew term h c3 (k_x (L - vx))^2 with k_x at La
    sl = 1.0
    e = 0.0
    s2 = 0.0
    if La > 0.0 and ve > 0.0 and not (vx * va < 0.0 and abs(vx) < -VRS_S_WINDMILL * abs(va)):
        ua = math.sqrt(ve * ve + La * La)
        sl = La / ua
        e = ve * ve / ua
        if pk[P_NONUNI] != 0.0:
            kx = ve / (La + ua)
            s2 = h * pk[P_G + G_TKK] * kx * kx
    a2 = 2.0 * sl - h * c2 - s2
    bb = 2.0 * (sl * vx - e) + h * c1 * OR - 2.0 * s2 * vx + dtf
    cc = 2.0 * vx * e + h * (c0 * OR * OR + 0.5 * cmu * ve * ve) + s2 * vx * vx + tf - dtf * La
    disc = bb * bb + 4.0 * a2 * cc
    if disc >= 0.0 and a2 > 0.0:
        return (bb + math.sqrt(disc)) / (2.0 * a2) - vx, blend, True
    return va, blend, False


@njit(borrow=True)
def _solve_inflow(OR, vx, ve, pk):
    """Mean induced velocity v (m/s) solving 2 A v U_m(v) = T(v)/rho; returns (v, iterations).

    Safeguarded Newton: each evaluation narrows a bracket [lo, hi] (the residual is increasing in
    v), a Newton step that leaves the bracket is replaced by bisection (or by a growing step while
    one side is still open).  At most 60 evaluations.  Starting guess: the exact uniform-inflow
    momentum solution of the quadratic Model 6 thrust in the normal working state, refined by up to
    three cheap Newton steps on the whole-blade Glauert equation (edgewise flow, vortex-ring bridge,
    skew; no stall blend; stopped once a step is below ``REF_STOP`` of the scale: Newton's quadratic
    convergence then leaves an error ~REF_STOP^2, inside the full solve's first-step tolerance, so
    one more step to confirm it would be wasted; skipped where the edgewise and axial speeds are
    below 1e-4 v, as near hover: this changes the converged root only at the 1e-12 level of that
    tolerance); zero
    where the separated-flow model dominates.  Where an annulus is outside the attached band at that
    start (the hub annulus of a lightly loaded rotor in fast axial flow, as the tail-sitter's in
    cruise), the start is taken again with the separated-flow weights (:func:`_stalled_start`),
    and the refinement, if still needed (descent), steps on the blended blade; in axial and
    edgewise flow outside the vortex-ring bridge that start is close enough for the full solve to
    finish in one step, where the attached start needed three.  The derivative is exact (blend
    weights included), so a returned step of relative size 1e-6 leaves an error ~1e-12 (quadratic
    convergence).
    """
    h = 0.5 * pk[P_SIGMA]
    qa = pk[P_QA]
    qb = 2.0 * vx + h * pk[P_G + G_TL] * OR
    qc = h * (pk[P_G + G_T0] * OR * OR + 0.5 * pk[P_G + G_TMU] * ve * ve)
    disc = qb * qb + 4.0 * qa * qc
    vscale = math.sqrt(abs(qc) / qa) + abs(vx) + ve + 1e-3 * OR + 1e-6
    v = 0.0
    if ve < MU1 * OR and disc >= 0.0:
        L = (qb + math.sqrt(disc)) / (2.0 * qa)
        v = L - vx
        # the start is exact in axial climb/hover; with edgewise or descent speeds that small
        # beside v (the refinement would move v by ~(V/v)^2 <= 1e-8 relative, below the full
        # solve's first-step tolerance) the refinement is skipped as well
        nref = 0 if (ve == 0.0 and vx >= 0.0) or ve * ve + vx * vx <= 1e-8 * v * v else NREF
        # an annulus outside the attached band at the start: the start again with the annuli's
        # separated-flow weights (twice where one is inside a blend, whose weight moves with the
        # inflow); outside the vortex-ring bridge it leaves the full solve one step, elsewhere the
        # refinement steps on the blended blade (Model 6 over the blade less the weighted annuli's
        # groups, the flat plate over them).  With every annulus attached at the start nothing
        # changes: the attached blade's steps, bit for bit
        stalled = False
        for k in range(N_ANNULI):
            b = P_ANN + k * ANN_STRIDE
            q = OR * pk[b + A_RMID]
            if not (q * pk[b + A_TLO] <= L <= q * pk[b + A_THI]):
                stalled = True
                nref = NREF
                break
        ia = 0.0
        if stalled:
            ia = 1.0 / pk[P_AREA]
            vs, blend, ok = _stalled_start(OR, vx, ve, L, pk)
            if blend and ok:
                vs, blend, ok = _stalled_start(OR, vx, ve, vx + vs, pk)
            if ok:
                v = vs
                if vx + v > 0.0 and not (vx * v < 0.0 and abs(vx) < -VRS_S_WINDMILL * abs(v)):
                    nref = 0
        ive = 1.0 / ve if ve > 0.0 else 0.0
        skew = pk[P_NONUNI] != 0.0
        for _ in range(nref):
            # Newton steps on 2 v U_m(v) = h (c0 + c1 L + c2 L^2 + c3 (k_x v)^2), L = vx + v
            L = vx + v
            G, dG = mass_flow_velocity(vx, v)
            Um = math.sqrt(ve * ve + G * G)
            vk = 0.0
            if skew and ve > 1e-4 * abs(G):
                vk = (Um - abs(G)) * ive * v
            if stalled:
                # the separated share's thrust over A, and its derivative
                c0, cmu, c1, c2, ck, ts, dts, _ = _separated_share(OR, ve, L, v, vk, pk, ia)
                g = (2.0 * v * Um - h * (c0 * OR * OR + 0.5 * cmu * ve * ve) - h * c1 * OR * L
                     - h * c2 * L * L - h * ck * vk * vk - ts)
                dg = (2.0 * Um + (2.0 * v * G * dG / Um if Um > 0.0 else 0.0)
                      - h * c1 * OR - 2.0 * h * c2 * L - dts)
            else:
                g = (2.0 * v * Um - qc - h * pk[P_G + G_TL] * OR * L - h * pk[P_G + G_TLL] * L * L
                     - h * pk[P_G + G_TKK] * vk * vk)
                dg = (2.0 * Um + (2.0 * v * G * dG / Um if Um > 0.0 else 0.0)
                      - h * pk[P_G + G_TL] * OR - 2.0 * h * pk[P_G + G_TLL] * L)
            if dg > 0.0:
                dv = g / dg
                v -= dv
                if abs(dv) <= REF_STOP * (abs(v) + vscale):
                    break                 # close enough for the full solve to finish in one step
    lo = -1e300
    hi = 1e300
    it = 0
    for it in range(1, 61):
        f, df, exact = _residual(v, OR, vx, ve, pk)
        if f == 0.0:
            return v, it
        if f > 0.0:
            hi = v
        else:
            lo = v
        if df > 0.0:
            vn = v - f / df
            tol = 1e-6 if exact else 1e-11
            if abs(vn - v) <= tol * (abs(v) + vscale):
                return vn, it
        else:
            vn = v - (vscale if f > 0.0 else -vscale)
        if not (lo < vn < hi):
            if lo > -1e300 and hi < 1e300:
                vn = 0.5 * (lo + hi)
            elif f > 0.0:
                vn = v - 2.0 * max(abs(v - vn), vscale)
            else:
                vn = v + 2.0 * max(abs(v - vn), vscale)
            if not (lo < vn < hi):
                vn = 0.5 * (lo + hi)
        if abs(vn - v) <= 1e-13 * (abs(v) + vscale):
            return vn, it
        v = vn
    return v, it


@njit(borrow=True)
def _blended_loads(OR, ve, Lam, v, kx, wm, mu, lam, kap, f2, f3, pk):
    """Loads per unit rho of a turning rotor whose annuli are not all attached: each annulus blends
    Model 6 (weight ``1 - w``) with the flat plate (weight ``w``, :func:`_annulus_weight`).

    Model 6 is taken run by run (:func:`_run_end`).  ``mu``, ``lam``, ``kap`` are
    ``V_e``, ``Lambda`` and ``v k_x`` over ``Omega R``; ``f2 = A (Omega R)^2`` (m^4/s^2) and
    ``f3 = f2 R`` turn coefficients into loads.  Returns ``(T, Q, Hw, Hn, Mw, Mn, w_separated)``.
    """
    T = 0.0
    Q = 0.0
    Hw = 0.0
    Hn = 0.0
    Mw = 0.0
    Mn = 0.0
    wsum = 0.0
    l1 = l2 = l3 = l4 = l5 = l6 = 0.0
    have_l = False                        # antiderivatives at the current run's inner edge known?
    i = 0
    w, dw = _annulus_weight(OR, ve, Lam, wm, pk, P_ANN)
    while i < N_ANNULI:
        j, wn, dwn = _run_end(OR, ve, Lam, wm, pk, i, w, dw)
        if w < 1.0:
            if not have_l:
                l1, l2, l3, l4, l5, l6 = _antider(pk[P_ANN + i * ANN_STRIDE + A_RA], mu)
            u1, u2, u3, u4, u5, u6 = _antider(pk[P_ANN + j * ANN_STRIDE + A_RB], mu)
            ct, cq, chw, chn, cmw, cmn = _m6_block(mu, lam, kap, pk, _run_groups(i, j), u1 - l1, u2 - l2,
                                                   u3 - l3, u4 - l4, u5 - l5, u6 - l6)
            l1, l2, l3, l4, l5, l6 = u1, u2, u3, u4, u5, u6
            have_l = True
            c = 1.0 - w
            T += c * f2 * ct
            Hw += c * f2 * chw
            Hn += c * f2 * chn
            Q += c * f3 * cq
            Mw += c * f3 * cmw
            Mn += c * f3 * cmn
        else:
            have_l = False
        if w > 0.0:
            for k in range(i, j + 1):
                b = P_ANN + k * ANN_STRIDE
                t, q, hw, hn, mw, mn, _ = _flat_plate(OR, ve, Lam, v, kx, pk, b, True)
                T += w * t
                Q += w * q
                Hw += w * hw
                Hn += w * hn
                Mw += w * mw
                Mn += w * mn
                wsum += w * (pk[b + A_RB] ** 2 - pk[b + A_RA] ** 2)
        i = j + 1
        w = wn
        dw = dwn
    return T, Q, Hw, Hn, Mw, Mn, wsum / (1.0 - pk[P_RI] ** 2)


@njit(borrow=True)
def prop_loads_detail(omega_radps, vx, vy, vz, rho, pk):
    """:func:`prop_loads` plus diagnostics.

    Returns ``(Fx, Fy, Fz, Mx, My, Mz, v_induced, k_x, w_separated, iterations)``; ``w_separated``
    is the disk-area-weighted separated-flow weight (0 = pure Model 6, 1 = pure flat plate).
    """
    om = omega_radps if omega_radps > 0.0 else 0.0     # a negative speed is clamped to 0
    R = pk[P_R]
    OR = om * R
    ve = math.sqrt(vy * vy + vz * vz)
    if ve > 0.0:
        cb = vy / ve
        sb = vz / ve
    else:
        cb = 1.0
        sb = 0.0
    v, it = _solve_inflow(OR, vx, ve, pk)
    Lam = vx + v
    kx = _skew(ve, mass_flow_velocity(vx, v)[0], pk)
    wsum = 0.0
    if _is_parked(OR, ve, Lam):           # parked: every annulus is flat plate (weight 1)
        T, Q, Hw, Hn, Mw, Mn, _ = _parked_loads(OR, ve, Lam, kx * v, pk)
        wsum = pk[P_PARK + K_WSUM]
    else:
        wm = _edge_weight(OR, ve, pk)
        f2 = pk[P_AREA] * OR * OR
        f3 = f2 * R
        mu = ve / OR                      # OR > 0: not parked
        lam = Lam / OR
        kap = kx * v / OR
        allzero = wm == 0.0
        if allzero:
            for k in range(N_ANNULI):
                b = P_ANN + k * ANN_STRIDE
                q = OR * pk[b + A_RMID]
                if not (q * pk[b + A_TLO] <= Lam <= q * pk[b + A_THI]):
                    allzero = False
                    break
        if allzero:                       # the whole blade attached
            ct, cq, chw, chn, cmw, cmn = model6_coefficients(mu, lam, kap, pk)
            T = f2 * ct
            Hw = f2 * chw
            Hn = f2 * chn
            Q = f3 * cq
            Mw = f3 * cmw
            Mn = f3 * cmn
        else:
            T, Q, Hw, Hn, Mw, Mn, wsum = _blended_loads(OR, ve, Lam, v, kx, wm, mu, lam, kap, f2, f3, pk)
    # wind axes (e_w = (0, cb, sb), e_n = (0, -sb, cb)) -> propeller frame
    Fy = Hw * cb - Hn * sb
    Fz = Hw * sb + Hn * cb
    My = Mw * cb - Mn * sb
    Mz = Mw * sb + Mn * cb
    return (rho * T, rho * Fy, rho * Fz, -rho * Q, rho * My, rho * Mz, v, kx, wsum, it)


@njit(borrow=True)
def prop_loads(omega_radps, vx, vy, vz, rho, pk):
    """-> (Fx, Fy, Fz, Mx, My, Mz): aerodynamic force (N) and moment (N m) ON THE ROTOR about the hub,
    in the propeller frame: x_p = thrust axis, (y_p, z_p) complete a right-handed frame. The rotor spins
    POSITIVELY about +x_p (right-hand rule). (vx, vy, vz) = hub velocity relative to the air in that frame (m/s).
    Fx = thrust T, Mx = -Q (aerodynamic torque opposes rotation), My, Mz transverse moments, Fy, Fz in-plane (H) force.
    pk = packed float64 1-D parameter array (from pack_propeller).  A negative omega is treated as 0."""
    r = prop_loads_detail(omega_radps, vx, vy, vz, rho, pk)
    return r[0], r[1], r[2], r[3], r[4], r[5]


# --------------------------------------------------------------------------------------------------
# Python conveniences
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Coefficients:
    """Performance at one operating point (UIUC/APC conventions: n in rev/s, D diameter)."""

    V_mps: np.ndarray
    J: np.ndarray          # V / (n D), V = total airspeed
    CT: np.ndarray         # T / (rho n^2 D^4)
    CP: np.ndarray         # P / (rho n^3 D^5), P = Q Omega
    thrust_N: np.ndarray
    torque_Nm: np.ndarray
    My_Nm: np.ndarray
    Mz_Nm: np.ndarray
    Fy_N: np.ndarray
    Fz_N: np.ndarray


def hub_velocity(V_mps, edgewise_deg: float = 0.0):
    """Hub velocity in the propeller frame for airspeed ``V`` at ``edgewise_deg`` from the thrust axis.

    ``edgewise_deg`` is the angle between the direction the propeller moves through the air (the
    reversed freestream) and its thrust axis ``x_p``: 0 = purely axial (the air comes straight at the
    disk from ahead), 90 = purely edgewise.  The edgewise component is put along ``+y_p``.
    """
    V = np.asarray(V_mps, float)
    a = math.radians(edgewise_deg)
    return V * math.cos(a), V * math.sin(a), np.zeros_like(V)


class Propeller:
    """A propeller loaded from a TOML file (or given :class:`PropellerParams`).

    Examples
    --------
    >>> prop = Propeller("apc_14x12e")
    >>> F, M = prop.loads(500.0, (5.0, 0.0, 0.0))
    >>> c = prop.coefficients(3000, [0.0, 5.0])
    """

    def __init__(self, params):
        if not isinstance(params, PropellerParams):
            params = load_propeller(params)
        self.params = params
        self.pk = pack_propeller(params)

    @property
    def diameter_m(self) -> float:
        return self.params.diameter_m

    def loads(self, omega_radps: float, v_prop_mps, rho: float = 1.225):
        """Force (N) and moment (N m) on the rotor, propeller frame, as two arrays of 3."""
        vx, vy, vz = (float(c) for c in v_prop_mps)
        r = prop_loads(float(omega_radps), vx, vy, vz, float(rho), self.pk)
        return np.array(r[:3]), np.array(r[3:])

    def detail(self, omega_radps: float, v_prop_mps, rho: float = 1.225) -> dict:
        """Loads plus inflow diagnostics (induced velocity, skew, separated-flow weight, iterations)."""
        vx, vy, vz = (float(c) for c in v_prop_mps)
        r = prop_loads_detail(float(omega_radps), vx, vy, vz, float(rho), self.pk)
        keys = ("Fx", "Fy", "Fz", "Mx", "My", "Mz", "v_induced", "k_x", "w_separated", "iterations")
        return dict(zip(keys, r))

    def coefficients(self, rpm: float, V_mps, edgewise_deg: float = 0.0, rho: float = 1.225) -> Coefficients:
        """CT, CP and loads at ``rpm`` for airspeeds ``V_mps`` (see :func:`hub_velocity`)."""
        V = np.atleast_1d(np.asarray(V_mps, float))
        vx, vy, vz = hub_velocity(V, edgewise_deg)
        n = rpm / 60.0
        omega = 2.0 * math.pi * n
        D = self.params.diameter_m
        out = np.array([prop_loads(omega, float(a), float(b), float(c), float(rho), self.pk)
                        for a, b, c in zip(vx, vy, vz)]).reshape(-1, 6)
        T = out[:, 0]
        Q = -out[:, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            J = np.where(n > 0, V / (n * D), np.inf)
            CT = np.where(n > 0, T / (rho * n * n * D ** 4), np.nan)
            CP = np.where(n > 0, Q * omega / (rho * n ** 3 * D ** 5), np.nan)
        return Coefficients(V, J, CT, CP, T, Q, out[:, 4], out[:, 5], out[:, 1], out[:, 2])


# --------------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------------
def _parse_speeds(text: str) -> np.ndarray:
    try:
        parts = [float(t) for t in text.split(":")]
    except ValueError:
        raise ParamError("--speeds", "<argument>", "START:STOP:STEP or a single speed in m/s") from None
    if len(parts) == 1:
        return np.array(parts)
    if len(parts) != 3 or parts[2] <= 0 or parts[1] < parts[0]:
        raise ParamError("--speeds", "<argument>", "START:STOP:STEP with STEP > 0 and STOP >= START")
    a, b, d = parts
    n = int(math.floor((b - a) / d + 1e-9)) + 1
    return a + d * np.arange(n)


def main(argv=None) -> int:
    """``python -m sitl.physics.propeller PROPFILE --rpm N --speeds 0:20:0.5 [--edgewise-deg A] [--rho R]``."""
    from sitl import cli
    ap = cli.ArgumentParser(
        prog="python -m sitl.physics.propeller",
        description="Propeller performance table (CSV) from the Model 6 blade-element/momentum model. "
                    "CT = T/(rho n^2 D^4), CP = P/(rho n^3 D^5), J = V/(n D) with V the total airspeed. "
                    "--edgewise-deg is the angle between the flight direction and the thrust axis "
                    "(0 = axial, 90 = edgewise).")
    ap.add_argument("propfile", type=cli.path_text, help="propeller TOML (path, or name under params/propellers)")
    ap.add_argument("--rpm", type=cli.number(hi=100_000.0, above=0.0, unit="rpm"), required=True)
    ap.add_argument("--speeds", default="0:20:0.5", help="START:STOP:STEP in m/s, STOP included")
    ap.add_argument("--edgewise-deg", type=cli.number(-180.0, 180.0, unit="deg"), default=0.0)
    ap.add_argument("--rho", type=cli.number(0.01, 2.0, unit="kg/m^3"), default=1.225, help="air density, kg/m^3")
    args = ap.parse_args(argv)

    def run():
        prop = Propeller(args.propfile)
        c = prop.coefficients(args.rpm, _parse_speeds(args.speeds), args.edgewise_deg, args.rho)
        out = sys.stdout
        out.write("V_mps,J,CT,CP,thrust_N,torque_Nm,My_Nm,Mz_Nm\n")
        def fmt(x, nd):
            t = f"{x:.{nd}f}"
            return t[1:] if t.startswith("-") and float(t) == 0.0 else t     # no "-0.000000"

        for i in range(len(c.V_mps)):
            row = ((c.V_mps[i], 4), (c.J[i], 5), (c.CT[i], 6), (c.CP[i], 6), (c.thrust_N[i], 6),
                   (c.torque_Nm[i], 6), (c.My_Nm[i], 6), (c.Mz_Nm[i], 6))
            out.write(",".join(fmt(x, nd) for x, nd in row) + "\n")
        return 0

    return main_guard(run)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
