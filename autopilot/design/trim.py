"""Trim of a hybrid VTOL vehicle at a given airspeed and flight-path angle, from hover to fast flight.

A trim point is a state ``x`` and an input ``u`` of the plant
(:func:`sitl.physics.vehicle.derivative`) at which every acceleration vanishes: body
accelerations ``du, dv, dw``, angular accelerations ``dp, dq, dr``, every motor's
``dI/dt`` and ``dOmega/dt``, every servo rate; body rates are zero and the
position rate is the commanded velocity

    V_ned = V (cos(gamma) cos(chi), cos(gamma) sin(chi), -sin(gamma)),

wind-free (airspeed = ground speed), at ``altitude_m`` (density from ISA).  The
battery charge only integrates and is left where the guess had it (default: full).

Formulation
-----------
Unknowns ``z = [dtheta (3), Omega_k / Omega_s (each rotor), delta_j / delta_s (each servo)]``:

* **Attitude** ``q = q_ref (x) exp(dtheta / 2)``: a rotation vector about a reference
  quaternion (the guess's attitude, or the vehicle's axial-flight attitude rotated to the
  heading), never Euler angles (the tail-sitter hovers at 90 deg pitch).  After the solve the
  reference is moved to the solution and the solve polished, so ``dtheta`` stays small.
  The body velocity is ``v_b = R(q)^T V_ned`` and the rates are zero.
* **Motors are eliminated exactly.**  For a rotor speed ``Omega`` the propeller's aerodynamic
  torque ``Q`` follows from the plant (its diagnostics); ``dOmega/dt = 0`` gives
  ``I = (Q + Q_friction(Omega)) / K`` and ``dI/dt = 0`` gives ``V = R I + K Omega``
  (eq. 7), so the currents and voltages are outputs, not unknowns, and the full plant is
  evaluated again at them.  The voltage limits ``0 <= V <= bus`` become inequality
  constraints on ``z`` (the bus voltage is the plant's, sagging with the load).
* **Servos**: the command equals the deflection, so servo rates vanish; travel limits are
  bounds on ``z``.
* **Equations** (7): ``dv_b/dt / g`` (3), ``J domega/dt / (W L)`` (3) and the heading condition
  ``y_b . h = 0`` with ``h = (cos chi, sin chi, 0)``: the span axis stays perpendicular to the
  horizontal track, i.e. the heading is fixed to the course (zero sideslip in level flight; bank
  and controls balance any asymmetry).  It is regular at every pitch, hover included.

With as many unknowns as equations (the Hybrid Quadrotor: 3 + 4 = 7) the system is square
and solved by a damped Newton method.  With more (the Hybrid Plane: 3 + 5 + 4 = 12, lift props
and pusher share the work, ailerons also act as flaps) the trim is the **minimum electrical
power** one: SLSQP minimises ``sum_k V_k I_k`` subject to the 7 equations, the voltage limits and
the servo travel, plus a tie-break penalty ``1e-3 P_s (delta/delta_max)^2`` that only decides
where power is indifferent (at hover the surfaces do nothing and are centred); the active set is
then polished by Gauss-Newton to machine precision.  All Jacobians are central finite
differences of the compiled plant.

Several trims can exist at one airspeed (the tail-sitter's stalled-wing and wing-borne branches
overlap near 10-12.5 m/s; the quadplane has a nose-down multicopter branch with the pusher off
and a pusher-driven one).  :func:`trim_sweep` continues every distinct branch of the previous
airspeed (warm start; the best one in halved steps where it fails), also starts afresh from
wing-borne / blended guesses, and reports the successful trim of **least electrical power**
(for the square system too).  Everything is deterministic.

A trim is reported with ``success=False`` and a message (never silently wrong) when the
solver does not converge, the residual is above :data:`TRIM_TOLERANCE`, or a voltage or a
deflection would have to leave its limit (e.g. past the top speed).

``python -m autopilot.design.trim`` is the sweep / propeller-comparison command line
(:func:`autopilot.design.performance.main`, see ``docs/trim.md``).
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np

from sitl._jit import njit
from sitl.physics.atmosphere import isa
from sitl.physics.motor import M_K, M_R, friction_torque
from sitl.physics.rigid_body import quat_multiply, quat_to_dcm
from sitl.physics.vehicle import B_J, D_BATT_A, D_BUS_V, DIAG_GLOBAL, DIAG_PER_ROTOR, DIAG_PER_STRIP, _plant

from autopilot.design.linearise import _qexp

__all__ = ["TrimPoint", "trim", "trim_sweep", "hover_trims", "TRIM_TOLERANCE", "main_wing_strips",
           "reference_attitude"]

N_EQ = 7
#: Success thresholds on the full-plant residual of a trim point (units in the keys).
TRIM_TOLERANCE = {
    "body_accel_mps2": 1e-7,
    "angular_accel_radps2": 1e-7,
    "current_rate_Aps": 1e-3,
    "rotor_accel_radps2": 1e-5,
    "servo_rate_radps": 1e-9,
    "quaternion_rate_1ps": 1e-12,
    "position_rate_error_mps": 1e-9,
}
#: Weight of the surface-deflection tie-break, in units of the power scale per (full travel)^2.
SURFACE_PENALTY = 1e-3
#: Branches whose power exceeds the best one's by this factor are dropped from the continuation.
BRANCH_POWER_RATIO = 1.3
#: A fresh start that only re-found a continued branch is tried again after this airspeed change.
HEURISTIC_EVERY_MPS = 0.0


@dataclass(frozen=True)
class TrimPoint:
    """One trim point (all angles in radians unless the name says deg).

    ``x``, ``u``, ``xdot`` are the plant's full state, input and derivative there (labelled by
    ``vehicle.state_names`` / ``input_names``); ``residual`` holds the largest magnitude of each
    constrained group of ``xdot`` (keys with units, see :data:`TRIM_TOLERANCE`).
    """
    vehicle: str
    airspeed_mps: float
    gamma_rad: float
    heading_rad: float
    altitude_m: float
    x: np.ndarray
    u: np.ndarray
    xdot: np.ndarray
    residual: dict
    success: bool
    message: str
    optimal: bool
    wing_alpha_deg: float
    pitch_deg: float
    electrical_power_W: float
    battery_current_A: float
    bus_V: float
    rotor_names: tuple
    rotor_speeds_radps: tuple
    rotor_currents_A: tuple
    motor_voltages_V: tuple
    thrusts_N: tuple
    servo_names: tuple = ()
    surfaces_rad: tuple = ()
    #: actuators at the top of their range at this point (``V_<rotor>`` at the bus voltage,
    #: ``delta_<servo>`` at a travel limit); motors at 0 V (off) are not listed
    saturated: tuple = ()
    iterations: int = 0
    solver: str = ""

    @property
    def quaternion(self) -> np.ndarray:
        """Attitude quaternion body -> NED (scalar first)."""
        return self.x[6:10].copy()

    @property
    def max_residual_ratio(self) -> float:
        """Largest residual relative to its tolerance (< 1 means within :data:`TRIM_TOLERANCE`)."""
        return max(self.residual[k] / TRIM_TOLERANCE[k] for k in TRIM_TOLERANCE)

    @property
    def rotor_speeds_rpm(self) -> tuple:
        return tuple(w * 30.0 / math.pi for w in self.rotor_speeds_radps)

    def summary(self) -> str:
        s = (f"{self.vehicle} V={self.airspeed_mps:5.2f} m/s gamma={math.degrees(self.gamma_rad):+.1f} deg: "
             f"{'ok ' if self.success else 'NO TRIM'} pitch {self.pitch_deg:6.2f} deg, wing alpha "
             f"{self.wing_alpha_deg:6.2f} deg, P {self.electrical_power_W:7.1f} W")
        return s + ("" if self.success else f" ({self.message})")


# ---------------------------------------------------------------- compiled residual
@njit
def _trim_eval(z, qref, vned, hvec, xbase, ubase, om_scale, dl_scale, eqscale, m, nd, x, u, xdot, res):
    """Build (x, u) from z, eliminate the motors, evaluate the plant.

    res = [F (7), V_k (nr), bus, P] ; x, u, xdot are written.
    """
    (body, rotors, props, motors, strips, strip_servo, knots, nknots, coef, drag, batt, soc_tab, v_tab,
     servos, contacts, env, wrow, turb_t0, turb_dt, turb) = m
    nr = rotors.shape[0]
    ns = servos.shape[0]
    dq = _qexp(z[0], z[1], z[2])
    q = quat_multiply(qref, dq)
    nq = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    for i in range(4):
        q[i] /= nq
    R = quat_to_dcm(q[0], q[1], q[2], q[3])
    for i in range(x.shape[0]):
        x[i] = xbase[i]
    for i in range(u.shape[0]):
        u[i] = ubase[i]
    for i in range(4):
        x[6 + i] = q[i]
    for i in range(3):
        x[3 + i] = R[0, i] * vned[0] + R[1, i] * vned[1] + R[2, i] * vned[2]
        x[10 + i] = 0.0
    for k in range(nr):
        x[13 + nr + k] = z[3 + k] * om_scale[k]
    for j in range(ns):
        d = z[3 + nr + j] * dl_scale[j]
        x[13 + 2 * nr + j] = d
        u[nr + j] = d
    diag = np.empty(nd)
    _plant(0.0, x, u, body, rotors, props, motors, strips, strip_servo, knots, nknots, coef, drag, batt,
           soc_tab, v_tab, servos, contacts, env, wrow, turb_t0, turb_dt, turb, xdot, diag)
    P = 0.0
    for k in range(nr):
        Q = diag[DIAG_GLOBAL + DIAG_PER_ROTOR * k + 1]
        om = x[13 + nr + k]
        mr = motors[k]
        fric = friction_torque(om, mr)
        cur = (Q + fric) / mr[M_K]
        volt = mr[M_R] * cur + mr[M_K] * om
        x[13 + k] = cur
        u[k] = volt
        res[N_EQ + k] = volt
        P += volt * cur
    _plant(0.0, x, u, body, rotors, props, motors, strips, strip_servo, knots, nknots, coef, drag, batt,
           soc_tab, v_tab, servos, contacts, env, wrow, turb_t0, turb_dt, turb, xdot, diag)
    for i in range(3):
        res[i] = xdot[3 + i] * eqscale[0]
        s = 0.0
        for j in range(3):
            s += body[B_J + 3 * i + j] * xdot[10 + j]
        res[3 + i] = s * eqscale[1]
    res[6] = R[0, 1] * hvec[0] + R[1, 1] * hvec[1] + R[2, 1] * hvec[2]
    res[N_EQ + nr] = diag[D_BUS_V]
    res[N_EQ + nr + 1] = P


@njit
def _trim_jac(z, hz, qref, vned, hvec, xbase, ubase, om_scale, dl_scale, eqscale, m, nd, res, jac):
    """res at z and its central-difference Jacobian (rows of res, columns of z)."""
    n = xbase.shape[0]
    x = np.empty(n)
    xdot = np.empty(n)
    u = ubase.copy()
    rp = np.empty(res.shape[0])
    rm = np.empty(res.shape[0])
    _trim_eval(z, qref, vned, hvec, xbase, ubase, om_scale, dl_scale, eqscale, m, nd, x, u, xdot, res)
    zz = z.copy()
    for c in range(z.shape[0]):
        zz[c] = z[c] + hz[c]
        _trim_eval(zz, qref, vned, hvec, xbase, ubase, om_scale, dl_scale, eqscale, m, nd, x, u, xdot, rp)
        zz[c] = z[c] - hz[c]
        _trim_eval(zz, qref, vned, hvec, xbase, ubase, om_scale, dl_scale, eqscale, m, nd, x, u, xdot, rm)
        zz[c] = z[c]
        for i in range(res.shape[0]):
            jac[i, c] = (rp[i] - rm[i]) / (2.0 * hz[c])


# ---------------------------------------------------------------- helpers
def _qz(angle):
    return np.array([math.cos(0.5 * angle), 0.0, 0.0, math.sin(0.5 * angle)])


def _qy(angle):
    return np.array([math.cos(0.5 * angle), 0.0, math.sin(0.5 * angle), 0.0])


def reference_attitude(vehicle, heading_rad: float = 0.0) -> np.ndarray:
    """Axial-flight (hover) attitude: body pitched up by the vehicle's rest pitch about the span
    axis, facing ``heading_rad`` (built from two axis rotations, no Euler-angle solve)."""
    return quat_multiply(_qz(heading_rad), _qy(math.radians(vehicle.params.ground.rest_pitch_deg)))


def main_wing_strips(vehicle) -> list[int]:
    """Indices of the main-wing strips (named ``wing*``; else every near-horizontal strip)."""
    idx = [i for i, s in enumerate(vehicle.params.strips) if s.name.lower().startswith("wing")]
    if not idx:
        idx = [i for i, s in enumerate(vehicle.params.strips) if abs(s.inclination_deg) < 45.0]
    return idx


def _lref(vehicle) -> float:
    pts = [np.linalg.norm(r.position_m) for r in vehicle.params.rotors]
    pts += [np.linalg.norm(s.position_m) for s in vehicle.params.strips]
    return max(0.1, max(pts))


class _Problem:
    """The reduced trim equations of one (vehicle, airspeed, gamma, heading) with a reference attitude."""

    def __init__(self, vehicle, airspeed, gamma, heading, altitude, qref, xbase, ubase):
        self.v = vehicle
        self.nr, self.ns = vehicle.n_rotors, vehicle.n_servos
        self.nz = 3 + self.nr + self.ns
        self.vned = airspeed * np.array([math.cos(gamma) * math.cos(heading),
                                         math.cos(gamma) * math.sin(heading), -math.sin(gamma)])
        self.hvec = np.array([math.cos(heading), math.sin(heading), 0.0])
        self.qref = np.asarray(qref, float) / np.linalg.norm(qref)
        self.xbase = np.asarray(xbase, float).copy()
        self.xbase[0:3] = (0.0, 0.0, -altitude)
        self.ubase = np.asarray(ubase, float).copy()
        p = vehicle.params
        cells = p.battery.cells_series
        ocv_full = cells * p.battery.ocv_V_per_cell[-1]
        self.v_scale = ocv_full
        self.om_scale = np.array([0.5 * ocv_full / m.k_Vs_per_rad for m in vehicle.motors])
        self.om_max = np.array([1.2 * ocv_full / m.k_Vs_per_rad for m in vehicle.motors]) / self.om_scale
        self.dl_scale = np.array([max(abs(s.min_deg), abs(s.max_deg)) for s in p.servos]) * math.pi / 180.0
        self.dl_lo = np.array([math.radians(s.min_deg) for s in p.servos]) / np.maximum(self.dl_scale, 1e-12)
        self.dl_hi = np.array([math.radians(s.max_deg) for s in p.servos]) / np.maximum(self.dl_scale, 1e-12)
        g = p.environment.gravity_mps2
        self.eqscale = np.array([1.0 / g, 1.0 / (vehicle.weight_N * _lref(vehicle))])
        self.p_scale = vehicle.weight_N * 10.0
        self.hz = np.full(self.nz, 1e-6)
        self.nres = N_EQ + self.nr + 2
        self._cache_r = (None, None)
        self._cache_j = (None, None, None)

    # -- evaluation
    def res(self, z):
        z = np.asarray(z, float)
        if self._cache_r[0] is not None and np.array_equal(self._cache_r[0], z):
            return self._cache_r[1]
        x = np.empty(self.v.nx)
        u = self.ubase.copy()
        xd = np.empty(self.v.nx)
        r = np.empty(self.nres)
        _trim_eval(z, self.qref, self.vned, self.hvec, self.xbase, self.ubase, self.om_scale, self.dl_scale,
                   self.eqscale, self.v._model, self.v.nd, x, u, xd, r)
        self._cache_r = (z.copy(), r)
        return r

    def jac(self, z):
        z = np.asarray(z, float)
        if self._cache_j[0] is not None and np.array_equal(self._cache_j[0], z):
            return self._cache_j[1], self._cache_j[2]
        r = np.empty(self.nres)
        J = np.empty((self.nres, self.nz))
        _trim_jac(z, self.hz, self.qref, self.vned, self.hvec, self.xbase, self.ubase, self.om_scale,
                  self.dl_scale, self.eqscale, self.v._model, self.v.nd, r, J)
        self._cache_j = (z.copy(), r, J)
        self._cache_r = (z.copy(), r)
        return r, J

    def state(self, z):
        x = np.empty(self.v.nx)
        u = self.ubase.copy()
        xd = np.empty(self.v.nx)
        r = np.empty(self.nres)
        _trim_eval(np.asarray(z, float), self.qref, self.vned, self.hvec, self.xbase, self.ubase, self.om_scale,
                   self.dl_scale, self.eqscale, self.v._model, self.v.nd, x, u, xd, r)
        return x, u, xd, r

    def recentre(self, z):
        """Move the reference attitude to z's attitude; returns the equivalent z with dtheta = 0."""
        q = quat_multiply(self.qref, _qexp(z[0], z[1], z[2]))
        self.qref = q / np.linalg.norm(q)
        z = np.array(z, float)
        z[0:3] = 0.0
        self._cache_r = (None, None)
        self._cache_j = (None, None, None)
        return z

    def bounds(self):
        lo = np.concatenate([np.full(3, -1.5), np.zeros(self.nr), self.dl_lo])
        hi = np.concatenate([np.full(3, 1.5), self.om_max, self.dl_hi])
        return lo, hi

    # -- index helpers
    @property
    def iV(self):
        return slice(N_EQ, N_EQ + self.nr)

    @property
    def ibus(self):
        return N_EQ + self.nr

    @property
    def iP(self):
        return N_EQ + self.nr + 1


# ---------------------------------------------------------------- solvers
def _newton(prob, z, tol=1e-13, maxit=40, active=None, extra=None):
    """Damped (Gauss-)Newton on the 7 equations (+ ``extra`` rows), over the free variables.

    ``active``: boolean mask of z entries held fixed.  ``extra``: list of (row, target) pairs of
    res that must equal target (motor voltages pinned at a limit).  Minimum-norm steps when the
    system is under-determined.
    """
    lo, hi = prob.bounds()
    free = np.ones(prob.nz, bool) if active is None else ~active
    extra = extra or []

    def eqs(r):
        e = list(r[:N_EQ])
        for row, target in extra:
            e.append((r[row] - (r[prob.ibus] if target == "bus" else 0.0)) / prob.v_scale)
        return np.array(e)

    def eqjac(J):
        rows = [J[:N_EQ]]
        for row, target in extra:
            rows.append(((J[row] - (J[prob.ibus] if target == "bus" else 0.0)) / prob.v_scale)[None, :])
        return np.vstack(rows)

    it = 0
    for it in range(1, maxit + 1):
        r, J = prob.jac(z)
        F = eqs(r)
        nF = np.max(np.abs(F))
        if nF < tol:
            return z, it, True
        Jf = eqjac(J)[:, free]
        dzf = np.linalg.lstsq(Jf, -F, rcond=1e-12)[0]
        dz = np.zeros(prob.nz)
        dz[free] = dzf
        s = max(1.0, np.max(np.abs(dz[:3])) / 0.2, np.max(np.abs(dz[3:])) / 0.3 if prob.nz > 3 else 0.0)
        dz /= s
        t = 1.0
        n0 = np.linalg.norm(F)
        while True:
            zn = np.clip(z + t * dz, lo, hi)
            Fn = eqs(prob.res(zn))
            if np.linalg.norm(Fn) <= (1.0 - 1e-4 * t) * n0 or t < 1.0 / 64.0:
                break
            t *= 0.5
        z = zn
    r = prob.res(z)
    return z, it, bool(np.max(np.abs(eqs(r))) < tol)


def _optimise(prob, z0, maxiter=150):
    """Minimum-electrical-power trim by SLSQP; returns (z, iterations, converged, message)."""
    from scipy.optimize import minimize

    lo, hi = prob.bounds()
    nr = prob.nr
    idl = slice(3 + nr, prob.nz)
    iV, ib, iP = prob.iV, prob.ibus, prob.iP
    ps, vs, w = prob.p_scale, prob.v_scale, SURFACE_PENALTY

    def f(z):
        r = prob.res(z)
        return r[iP] / ps + w * float(np.sum(z[idl] ** 2))

    def fg(z):
        _, J = prob.jac(z)
        g = J[iP] / ps
        g[idl] += 2.0 * w * z[idl]
        return g

    def ceq(z):
        return prob.res(z)[:N_EQ]

    def ceq_j(z):
        return prob.jac(z)[1][:N_EQ]

    def cin(z):
        r = prob.res(z)
        return np.concatenate([r[iV] / vs, (r[ib] - r[iV]) / vs])

    def cin_j(z):
        J = prob.jac(z)[1]
        return np.vstack([J[iV] / vs, (J[ib][None, :] - J[iV]) / vs])

    res = minimize(f, z0, jac=fg, method="SLSQP", bounds=list(zip(lo, hi)),
                   constraints=[{"type": "eq", "fun": ceq, "jac": ceq_j},
                                {"type": "ineq", "fun": cin, "jac": cin_j}],
                   options={"maxiter": maxiter, "ftol": 1e-9})
    return np.clip(res.x, lo, hi), int(res.nit), bool(res.success), str(res.message)


def _polish(prob, z, vtol=1e-6):
    """Gauss-Newton on the equations with the active set of the optimum held."""
    lo, hi = prob.bounds()
    r = prob.res(z)
    active = np.zeros(prob.nz, bool)
    span = hi - lo
    active[3:] = (z[3:] <= lo[3:] + 1e-9 * span[3:]) | (z[3:] >= hi[3:] - 1e-9 * span[3:])
    active[:3] = False
    extra = []
    V = r[prob.iV]
    for k in range(prob.nr):
        if active[3 + k]:
            continue
        if V[k] <= vtol * prob.v_scale:
            extra.append((N_EQ + k, "zero"))
        elif V[k] >= r[prob.ibus] - vtol * prob.v_scale:
            extra.append((N_EQ + k, "bus"))
    z, it, ok = _newton(prob, z, active=active, extra=extra, maxit=20)
    return z, it, ok


# ---------------------------------------------------------------- public API
def _guess_arrays(vehicle, guess, heading):
    """(qref, xbase, ubase) from a TrimPoint guess, or the hover balance of sitl.tools.demo."""
    if guess is not None:
        x = np.asarray(guess.x, float)
        u = np.asarray(guess.u, float)
        q = quat_multiply(_qz(heading - guess.heading_rad), x[6:10])
        return q / np.linalg.norm(q), x.copy(), u.copy()
    from sitl.physics.equilibrium import hover_state_and_inputs
    x, u = hover_state_and_inputs(vehicle)
    q = reference_attitude(vehicle, heading)
    x[6:10] = q
    return q, x, u


def _finish(vehicle, prob, z, airspeed, gamma, heading, altitude, solved, optimal, iters, solver, msg):
    x, u, xdot, r = prob.state(z)
    nr, ns = vehicle.n_rotors, vehicle.n_servos
    d = np.empty(vehicle.nd)
    from sitl.physics.vehicle import _plant as plant
    out = np.empty(vehicle.nx)
    plant(0.0, x, u, *vehicle._model, out, d)
    resid = {
        "body_accel_mps2": float(np.max(np.abs(xdot[3:6]))),
        "angular_accel_radps2": float(np.max(np.abs(xdot[10:13]))),
        "current_rate_Aps": float(np.max(np.abs(xdot[13:13 + nr]))),
        "rotor_accel_radps2": float(np.max(np.abs(xdot[13 + nr:13 + 2 * nr]))),
        "servo_rate_radps": float(np.max(np.abs(xdot[13 + 2 * nr:13 + 2 * nr + ns]))) if ns else 0.0,
        "quaternion_rate_1ps": float(np.max(np.abs(xdot[6:10]))),
        "position_rate_error_mps": float(np.max(np.abs(xdot[0:3] - prob.vned))),
    }
    problems = []
    bus = float(d[D_BUS_V])
    V = r[prob.iV]
    tolv = 1e-7 * prob.v_scale
    names = [rt.name for rt in vehicle.params.rotors]
    limits = []
    for k in range(nr):
        if V[k] < -tolv:
            problems.append(f"motor {names[k]} would need {V[k]:.3f} V (< 0: braking, not available)")
        elif V[k] > bus + tolv:
            problems.append(f"motor {names[k]} at its voltage limit (needs {V[k]:.3f} V, bus {bus:.3f} V)")
        if V[k] >= bus - tolv:
            limits.append(f"V_{names[k]}")
    for j, s in enumerate(vehicle.params.servos):
        dj = x[13 + 2 * nr + j]
        lo, hi = math.radians(s.min_deg), math.radians(s.max_deg)
        if not lo - 1e-9 <= dj <= hi + 1e-9:
            problems.append(f"surface {s.name} would need {math.degrees(dj):.1f} deg")
        if dj <= lo + 1e-9 or dj >= hi - 1e-9:
            limits.append(f"delta_{s.name}")
    bad = [k for k in TRIM_TOLERANCE if not resid[k] <= TRIM_TOLERANCE[k]]
    if bad:
        problems.append("residual above tolerance: " + ", ".join(f"{k}={resid[k]:.2e}" for k in bad))
    success = solved and not problems
    if success:
        message = msg
        cur = x[13:13 + nr]
        over = [f"{names[k]} {cur[k]:.1f} A > {vehicle.motors[k].max_current_A:g} A rated"
                for k in range(nr) if cur[k] > vehicle.motors[k].max_current_A]
        if over:
            message += "; note: " + ", ".join(over)
    else:
        message = "no trim found: " + "; ".join(problems or [msg])
    R = quat_to_dcm(*x[6:10])
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, -R[2, 0]))))
    wing = main_wing_strips(vehicle)
    js = DIAG_GLOBAL + DIAG_PER_ROTOR * nr
    if airspeed > 1e-3 and wing:
        alpha = float(np.degrees(np.mean([d[js + DIAG_PER_STRIP * i] for i in wing])))
    else:
        alpha = float("nan")
    thr = tuple(float(d[DIAG_GLOBAL + DIAG_PER_ROTOR * k]) for k in range(nr))
    power = float(sum(d[DIAG_GLOBAL + DIAG_PER_ROTOR * k + 3] for k in range(nr)))
    for a in (x, u, xdot):
        a.setflags(write=False)
    return TrimPoint(
        vehicle=vehicle.params.name, airspeed_mps=float(airspeed), gamma_rad=float(gamma),
        heading_rad=float(heading), altitude_m=float(altitude), x=x, u=u, xdot=xdot, residual=resid,
        success=bool(success), message=message, optimal=bool(optimal and success), wing_alpha_deg=alpha,
        pitch_deg=pitch, electrical_power_W=power, battery_current_A=float(d[D_BATT_A]), bus_V=bus,
        rotor_names=tuple(names), rotor_speeds_radps=tuple(float(w) for w in x[13 + nr:13 + 2 * nr]),
        rotor_currents_A=tuple(float(c) for c in x[13:13 + nr]),
        motor_voltages_V=tuple(float(v) for v in u[:nr]), thrusts_N=thr,
        servo_names=tuple(s.name for s in vehicle.params.servos),
        surfaces_rad=tuple(float(v) for v in x[13 + 2 * nr:13 + 2 * nr + ns]), saturated=tuple(limits),
        iterations=int(iters), solver=solver)


def _solve(vehicle, airspeed, gamma, heading, altitude, start, label=""):
    """One solve from a start ``(qref, xbase, ubase)``."""
    qref, xbase, ubase = start
    prob = _Problem(vehicle, airspeed, gamma, heading, altitude, qref, xbase, ubase)
    nr = vehicle.n_rotors
    z0 = np.concatenate([np.zeros(3), xbase[13 + nr:13 + 2 * nr] / prob.om_scale,
                         xbase[13 + 2 * nr:13 + 2 * nr + vehicle.n_servos] / np.maximum(prob.dl_scale, 1e-12)])
    lo, hi = prob.bounds()
    z0 = np.clip(z0, lo, hi)
    tag = f" [start: {label}]" if label else ""
    if prob.nz == N_EQ:
        z, it, ok = _newton(prob, z0)
        if ok:
            z = prob.recentre(z)
            z, it2, ok = _newton(prob, z, maxit=5)
            it += it2
        msg = ("square system solved by Newton" if ok else "Newton did not converge") + tag
        return _finish(vehicle, prob, z, airspeed, gamma, heading, altitude, ok, ok, it, "newton", msg)
    z, it, conv, smsg = _optimise(prob, z0)
    z = prob.recentre(z)
    z, it2, ok = _polish(prob, z)
    if ok:
        z = prob.recentre(z)
        z, it3, ok = _polish(prob, z)
        it2 += it3
    if conv and ok:
        msg = "minimum electrical power (SLSQP converged, active set polished)"
    elif ok:
        msg = f"feasible, minimum power not confirmed (SLSQP: {smsg})"
    else:
        msg = f"SLSQP: {smsg}; polish did not converge"
    return _finish(vehicle, prob, z, airspeed, gamma, heading, altitude, ok, conv, it + it2, "slsqp", msg + tag)


def _forward_rotors(vehicle) -> list[int]:
    """Rotors whose thrust axis is (nearly) body x: the propulsion rotors in wing-borne flight."""
    return [k for k, r in enumerate(vehicle.params.rotors)
            if np.asarray(r.axis, float)[0] / np.linalg.norm(r.axis) > 0.9]


def _rotor_speed_for(vehicle, k, thrust, v_body, rho):
    """Rotor speed giving ``thrust`` in the body air velocity ``v_body`` (a start value only)."""
    from sitl.physics.equilibrium import rotor_steady_state
    a = vehicle._model[1][k, 3:12].reshape(3, 3)
    try:
        return rotor_steady_state(vehicle, k, thrust, a.T @ np.asarray(v_body, float), rho)
    except ValueError:
        return None


def _start_heuristics(vehicle, airspeed, gamma, heading, altitude):
    """Starts far from hover: wing-borne (forward rotors only, wing at the C_L the weight needs)
    and, for vehicles with separate lift rotors, blended (wing at 5 deg, lift rotors carry the rest).

    The wing angle is estimated with a 2 pi lift slope (at most 10 deg; tried up to a required
    C_L of 1.2, the sections' C_L,max being about 0.96); these are start values only, the solve decides.
    """
    out = []
    p = vehicle.params
    wing = main_wing_strips(vehicle)
    fwd = _forward_rotors(vehicle)
    if airspeed < 3.0 or not wing or not fwd:
        return out
    rho = isa(p.environment.home_altitude_m + altitude, p.environment.temperature_offset_K)[0]
    qdyn = 0.5 * rho * airspeed ** 2
    area = sum(p.strips[i].area_m2 for i in wing)
    incidence = math.radians(float(np.mean([p.strips[i].incidence_deg for i in wing])))
    W = vehicle.weight_N
    cl_req = W * math.cos(gamma) / (qdyn * area)
    lift_rotors = [k for k in range(vehicle.n_rotors) if k not in fwd]
    variants = []
    if cl_req <= 1.2:
        # up to C_L,max (~0.96) and a little beyond: near the stall the thrust's lift share helps
        variants.append(("wing-borne", min(cl_req / (2.0 * math.pi), math.radians(10.0)), 0.0))
    if lift_rotors:
        a = math.radians(5.0)
        share = max(0.0, W * math.cos(gamma) - qdyn * area * 2.0 * math.pi * a)
        if share > 0.05 * W:
            variants.append(("blended", a, share))
    from sitl.physics.equilibrium import hover_state_and_inputs
    x0, u0 = hover_state_and_inputs(vehicle)
    nr = vehicle.n_rotors
    for label, alpha, lift_share in variants:
        theta = alpha - incidence + gamma
        q = quat_multiply(_qz(heading), _qy(theta))
        R = quat_to_dcm(*q)
        vned = airspeed * np.array([math.cos(gamma) * math.cos(heading), math.cos(gamma) * math.sin(heading),
                                    -math.sin(gamma)])
        vb = R.T @ vned
        x = x0.copy()
        u = u0.copy()
        x[6:10] = q
        x[3:6] = vb
        x[13:13 + 2 * nr] = 0.0
        u[:nr] = 0.0
        thrust = W * (max(0.0, math.sin(gamma)) + 0.12) / len(fwd)
        ok = True
        for k in fwd:
            r = _rotor_speed_for(vehicle, k, thrust, vb, rho)
            if r is None:
                ok = False
                break
            x[13 + nr + k], x[13 + k], u[k] = r
        for k in lift_rotors:
            if lift_share > 0.0:
                r = _rotor_speed_for(vehicle, k, lift_share / len(lift_rotors), vb, rho)
                if r is not None:
                    x[13 + nr + k], x[13 + k], u[k] = r
        if ok:
            out.append((label, (q, x, u)))
    return out


def _same(a: TrimPoint, b: TrimPoint) -> bool:
    wa, wb = np.asarray(a.rotor_speeds_radps), np.asarray(b.rotor_speeds_radps)
    scale = max(1.0, float(np.max(np.abs(wa))), float(np.max(np.abs(wb))))
    return (abs(a.pitch_deg - b.pitch_deg) < 0.2 and float(np.max(np.abs(wa - wb))) < 0.01 * scale
            and abs(a.electrical_power_W - b.electrical_power_W) <= 2e-3 * max(1.0, abs(a.electrical_power_W)))


def _best(cands):
    good = [c for c in cands if c.success]
    if good:
        return min(good, key=lambda c: c.electrical_power_W)
    return min(cands, key=lambda c: c.max_residual_ratio)


def _distinct(points, limit=3):
    out = []
    for p in sorted((p for p in points if p.success), key=lambda c: c.electrical_power_W):
        if not any(_same(p, q) for q in out):
            out.append(p)
    return out[:limit]


def trim(vehicle, airspeed_mps: float, gamma_rad: float = 0.0, heading_rad: float = 0.0,
         guess: TrimPoint | None = None, altitude_m: float = 30.0, *, multistart: bool = True) -> TrimPoint:
    """Trim ``vehicle`` in straight flight at ``airspeed_mps`` and flight-path angle ``gamma_rad``.

    Parameters
    ----------
    vehicle : sitl.physics.vehicle.Vehicle
    airspeed_mps : float
        Airspeed = ground speed (no wind), >= 0.
    gamma_rad : float
        Flight-path angle, climb positive (``|gamma| <= pi/2``).
    heading_rad : float
        Course; the heading is held to it (span axis perpendicular to the horizontal track).
    guess : TrimPoint, optional
        Warm start (attitude, rotor speeds, surfaces, charge state), continued towards the
        target in halved steps if it fails.  Without one the solve starts from the hover
        balance and, above 2 m/s, continues in airspeed from hover (:func:`trim_sweep`).
    altitude_m : float
        Height above the home altitude (sets the ISA density), m.
    multistart : bool
        Also start from wing-borne (and, for a quadplane, blended) guesses and return the
        successful trim of least electrical power.  Several trims can exist at one airspeed
        (a tail-sitter's stalled-wing branch and its wing-borne one overlap near 10-12 m/s).

    Returns
    -------
    TrimPoint
        ``success`` is False (with a ``message``) when no trim was found within the limits.
    """
    _check_args(airspeed_mps, gamma_rad)
    if guess is None and airspeed_mps > 2.0:
        n = int(math.ceil(airspeed_mps / 2.0))
        return trim_sweep(vehicle, list(np.linspace(0.0, airspeed_mps, n + 1)), gamma_rad, heading_rad,
                          altitude_m=altitude_m, multistart=multistart)[-1]
    cands = [_trim_adaptive(vehicle, airspeed_mps, gamma_rad, heading_rad, altitude_m, guess)]
    if multistart:
        cands += [_solve(vehicle, airspeed_mps, gamma_rad, heading_rad, altitude_m, st, lab)
                  for lab, st in _start_heuristics(vehicle, airspeed_mps, gamma_rad, heading_rad, altitude_m)]
    return _best(cands)


def _check_args(airspeed, gamma):
    if not (math.isfinite(airspeed) and airspeed >= 0.0):
        raise ValueError(f"airspeed_mps must be finite and >= 0, got {airspeed}")
    if not abs(gamma) <= math.pi / 2:
        raise ValueError(f"gamma_rad must be within +-pi/2, got {gamma}")


def _start_of(vehicle, guess, heading):
    return _guess_arrays(vehicle, guess, heading)


def _trim_adaptive(vehicle, airspeed, gamma, heading, altitude, guess, depth=3):
    label = "hover" if guess is None else f"continued from {guess.airspeed_mps:g} m/s"
    p = _solve(vehicle, airspeed, gamma, heading, altitude, _start_of(vehicle, guess, heading), label)
    # a motor that needs more than the bus is not cured by a closer start: no halving then
    if p.success or guess is None or depth == 0 or any(n.startswith("V_") for n in p.saturated):
        return p
    v0 = guess.airspeed_mps
    if abs(airspeed - v0) < 0.05:
        return p
    mid = _trim_adaptive(vehicle, 0.5 * (v0 + airspeed), gamma, heading, altitude, guess, depth - 1)
    if not mid.success:
        return p
    q = _trim_adaptive(vehicle, airspeed, gamma, heading, altitude, mid, depth - 1)
    return q if q.success else p


def trim_sweep(vehicle, airspeeds, gamma_rad: float = 0.0, heading_rad: float = 0.0, *,
               altitude_m: float = 30.0, guess: TrimPoint | None = None, multistart: bool = True,
               progress=None) -> list[TrimPoint]:
    """Trim at each airspeed in turn, by continuation.

    Each point is solved from every distinct trim found at the previous airspeed (up to three
    branches, the best one continued in halved steps where it fails) and, with ``multistart``,
    from the wing-borne/blended starts; the successful trim of least electrical power is
    reported.  ``progress(i, n)`` is called after each point.
    """
    speeds = [float(v) for v in airspeeds]
    for v in speeds:
        _check_args(v, gamma_rad)
    out = []
    heads = [guess] if guess is not None else []
    last_run = {}            # heuristic label -> airspeed where it last ran and found a new branch
    for i, v in enumerate(speeds):
        cands = []
        if not heads:
            if v <= 2.0:
                cands.append(_trim_adaptive(vehicle, v, gamma_rad, heading_rad, altitude_m, None))
            else:
                cands.append(trim(vehicle, v, gamma_rad, heading_rad, None, altitude_m, multistart=multistart))
        for j, h in enumerate(heads):
            if j == 0:
                cands.append(_trim_adaptive(vehicle, v, gamma_rad, heading_rad, altitude_m, h))
            else:
                cands.append(_solve(vehicle, v, gamma_rad, heading_rad, altitude_m, _start_of(vehicle, h, heading_rad),
                                    f"branch from {h.airspeed_mps:g} m/s"))
        n_cont = len(cands)
        if multistart:
            for lab, st in _start_heuristics(vehicle, v, gamma_rad, heading_rad, altitude_m):
                # a start that only re-found a continued branch is re-tried every HEURISTIC_EVERY_MPS
                if lab in last_run and abs(v - last_run[lab]) < HEURISTIC_EVERY_MPS - 1e-9:
                    continue
                c = _solve(vehicle, v, gamma_rad, heading_rad, altitude_m, st, lab)
                cands.append(c)
                if c.success and any(_same(c, d) for d in cands[:n_cont] if d.success):
                    last_run[lab] = v
                else:
                    last_run.pop(lab, None)
        best = _best(cands)
        out.append(best)
        new_heads = _distinct(cands)
        if new_heads:
            # branches far costlier than the best are not followed further
            p0 = new_heads[0].electrical_power_W
            heads = [h for h in new_heads if h.electrical_power_W <= BRANCH_POWER_RATIO * max(p0, 1.0)]
        if progress is not None:
            progress(i + 1, len(speeds))
    return out



def hover_trims(vehicle, airspeeds_mps, step_mps: float = 2.0) -> list[TrimPoint]:
    """The trims continued from the hover into each airspeed (m/s, sorted ascending): the hover
    branch (the vehicle leaning into the air on its lift rotors, the pusher idle), by continuation
    without multistart from 0 m/s in steps of at most ``step_mps``, not the least-power trim
    (:func:`trim_sweep`'s pick with its wing-borne starts).  One per airspeed asked (``success``
    False where the branch has no trim)."""
    want = sorted(float(v) for v in airspeeds_mps)
    top = want[-1] if want else 0.0
    n = max(1, int(math.ceil(top / step_mps)))
    grid = sorted(set(np.linspace(0.0, top, n + 1).tolist()) | set(want))
    pts = trim_sweep(vehicle, grid, multistart=False)
    return [pts[grid.index(v)] for v in want]

if __name__ == "__main__":
    # ``python -m autopilot.design.trim`` is the sweep tool of the performance module, which builds on
    # this one (imported only when run as a program, so the modules do not import each other)
    from autopilot.design.performance import main
    sys.exit(main())
