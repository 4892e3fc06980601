"""Independent numerical checks of the propeller model (plain numpy, not used by the vehicle).

* :func:`model6_quadrature` integrates **exactly the Model 6 integrand** numerically (Gauss-Legendre
  in r, trapezoid in psi, which is spectrally accurate for the smooth periodic integrand when
  ``mu < r_i``), so :func:`sitl.physics.propeller.model6_coefficients` can be checked to ~1e-12.
* :func:`reference_loads` is a fuller blade-element/momentum model without the small-angle
  approximations: exact inflow angle ``phi = atan2(U_P, U_T)``, ``U = sqrt(U_T^2 + U_P^2)``,
  ``dT = dL cos phi - dD sin phi``, ``dQ = r (dL sin phi + dD cos phi)``, the section polars blended
  **element by element** into the flat plate beyond ``[alpha_attached_min, alpha_attached_max]``
  (so reverse flow and stopped blades are handled), every force built from the 3-D velocity of the
  blade element in the propeller frame and every moment as ``r x F``.  It uses the same momentum
  inflow (Glauert + vortex-ring bridge + ``k_x`` skew) as the kernel, so the comparison isolates the
  blade-element approximations and the disk-level stall blend.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from sitl.physics import propeller as P

__all__ = ["model6_quadrature", "reference_loads", "section_polar"]


def _geom(pk):
    return dict(R=pk[P.P_R], ri=pk[P.P_RI], th0=pk[P.P_TH0], thtw=pk[P.P_THTW], sigma=pk[P.P_SIGMA],
                A0=pk[P.P_A0], B=pk[P.P_B], a2=pk[P.P_A2], cd0=pk[P.P_CD0], cda=pk[P.P_CDA],
                chord=pk[P.P_CHORD], Nb=pk[P.P_NB], cN=pk[P.P_CN], cf=pk[P.P_CF],
                alo=pk[P.P_ALO], ahi=pk[P.P_AHI], da=pk[P.P_DALPHA], area=pk[P.P_AREA])


def model6_quadrature(mu, lam, kap, pk, nr: int = 48, npsi: int = 256):
    """Numerical psi/r integral of the Model 6 integrand; same outputs as ``model6_coefficients``.

    The integrand is evaluated in its unexpanded form ``u^2 C_L(theta - lambda/u)`` etc., with
    ``u = r + mu sin psi`` and ``lambda = lam + kap r cos psi``.  Valid (smooth) for ``mu < r_i``.
    """
    g = _geom(pk)
    x, w = np.polynomial.legendre.leggauss(nr)
    r = 0.5 * (1 - g["ri"]) * x + 0.5 * (1 + g["ri"])
    wr = 0.5 * (1 - g["ri"]) * w
    psi = 2 * np.pi * np.arange(npsi) / npsi
    rr, pp = np.meshgrid(r, psi, indexing="ij")
    s, c = np.sin(pp), np.cos(pp)
    u = rr + mu * s
    lm = lam + kap * rr * c
    th = g["th0"] + g["thtw"] * rr
    alpha = th - lm / u
    CL = g["A0"] + g["B"] * alpha - g["a2"] * alpha ** 2
    CD = g["cd0"] + g["cda"] * alpha ** 2
    t = u * u * CL
    E = lm * u * CL + u * u * CD

    def integ(f):
        return 0.5 * g["sigma"] * float(np.sum(wr * f.mean(axis=1)))

    return (integ(t), integ(rr * E), -integ(E * s), integ(E * c), -integ(rr * s * t), integ(rr * c * t))


def section_polar(alpha, pk):
    """Reference section ``(C_L, C_D)`` on the full circle: quadratic polars inside the attached
    band, flat plate (``C_N = cd90 sin a`` normal, ``cd0`` chordwise friction) outside, blended with
    the same C1 ramp of width ``stall_blend_deg`` as the kernel."""
    g = _geom(pk)
    a = (np.asarray(alpha, float) + np.pi) % (2 * np.pi) - np.pi
    f = np.clip((g["alo"] - a) / g["da"], 0, 1)
    f = f * f * (3 - 2 * f)
    f2 = np.clip((a - g["ahi"]) / g["da"], 0, 1)
    f = np.minimum(f + f2 * f2 * (3 - 2 * f2), 1.0)
    aq = np.clip(a, g["alo"] - g["da"], g["ahi"] + g["da"])      # quadratics never used beyond
    cl_q = g["A0"] + g["B"] * aq - g["a2"] * aq ** 2
    cd_q = g["cd0"] + g["cda"] * aq ** 2
    sa, ca = np.sin(a), np.cos(a)
    cl_f = (g["cN"] - g["cf"]) * sa * ca
    cd_f = g["cN"] * sa * sa + g["cf"] * ca * ca
    return (1 - f) * cl_q + f * cl_f, (1 - f) * cd_q + f * cd_f


def _element_loads(omega, vhub, v, kx, pk, nr, npsi, rho):
    g = _geom(pk)
    R = g["R"]
    x, w = np.polynomial.legendre.leggauss(nr)
    r = 0.5 * (1 - g["ri"]) * x + 0.5 * (1 + g["ri"])
    wr = 0.5 * (1 - g["ri"]) * w
    psi = 2 * np.pi * (np.arange(npsi) + 0.5) / npsi
    rr, pp = np.meshgrid(r, psi, indexing="ij")
    er = np.stack([np.zeros_like(pp), np.cos(pp), np.sin(pp)], -1)
    et = np.stack([np.zeros_like(pp), -np.sin(pp), np.cos(pp)], -1)
    xh = np.array([1.0, 0.0, 0.0])
    vh = np.asarray(vhub, float)
    ve = math.hypot(vh[1], vh[2])
    ew = np.array([0.0, vh[1] / ve, vh[2] / ve]) if ve > 0 else np.array([0.0, 1.0, 0.0])
    cos_psih = -(er @ ew)                      # helicopter azimuth: 0 = downstream
    vloc = v * (1.0 + kx * rr * cos_psih)      # local induced velocity (air moves towards -x_p)
    # velocity of the blade element relative to the air (radial component dropped: independence)
    vrel = vh + omega * R * rr[..., None] * et + vloc[..., None] * xh
    UT = np.einsum("ijk,ijk->ij", vrel, et)
    UP = vrel[..., 0]
    U = np.hypot(UT, UP)
    phi = np.arctan2(UP, UT)
    th = g["th0"] + g["thtw"] * rr
    CL, CD = section_polar(th - phi, pk)
    q = 0.5 * rho * U * U * g["chord"]
    with np.errstate(invalid="ignore", divide="ignore"):
        cphi = np.where(U > 0, UT / U, 1.0)
        sphi = np.where(U > 0, UP / U, 0.0)
    dFx = q * (CL * cphi - CD * sphi)          # dT  = dL cos phi - dD sin phi
    dFt = -q * (CL * sphi + CD * cphi)         # -dQ/r: dL sin phi + dD cos phi opposes the motion
    F = dFx[..., None] * xh + dFt[..., None] * et
    pos = R * rr[..., None] * er
    M = np.cross(pos, F)
    scale = g["Nb"] * R * wr[:, None] / npsi
    return (F * scale[..., None]).sum((0, 1)), (M * scale[..., None]).sum((0, 1))


def reference_loads(omega_radps, v_hub, pk, rho: float = 1.225, nr: int = 40, npsi: int = 72):
    """Fuller blade-element/momentum loads ``(F[3], M[3], v_induced)`` in the propeller frame.

    Same conventions as :func:`sitl.physics.propeller.prop_loads`: positive spin about +x_p, ``v_hub`` the
    hub velocity relative to the air, loads on the rotor about the hub.
    """
    omega = max(float(omega_radps), 0.0)
    vh = np.asarray(v_hub, float)
    vx = vh[0]
    ve = math.hypot(vh[1], vh[2])
    area = pk[P.P_AREA]

    def skew(v):                       # same wake-skew rule as the kernel (mass-flow velocity G)
        if pk[P.P_NONUNI] == 0.0:
            return 0.0
        G, _ = P.mass_flow_velocity(vx, v)
        den = abs(G) + math.hypot(ve, G)
        return ve / den if den > 0 else 0.0

    def resid(v):
        kx = skew(v)
        F, _ = _element_loads(omega, vh, v, kx, pk, nr, npsi, rho)
        G, _ = P.mass_flow_velocity(vx, v)
        return 2 * rho * area * v * math.hypot(ve, G) - F[0]

    scale = 1.0 + abs(vx) + ve + 0.05 * omega * pk[P.P_R]
    lo, hi = -scale, scale
    flo, fhi = resid(lo), resid(hi)
    k = 0
    while flo > 0 and k < 60:
        lo *= 2
        flo = resid(lo)
        k += 1
    while fhi < 0 and k < 120:
        hi *= 2
        fhi = resid(hi)
        k += 1
    v = brentq(resid, lo, hi, xtol=1e-12, rtol=1e-12)
    F, M = _element_loads(omega, vh, v, skew(v), pk, nr, npsi, rho)
    return F, M, v
