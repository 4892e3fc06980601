"""Linearisation of the nonlinear plant about a trim point, in an error state regular at every attitude.

Error coordinates
-----------------
The full state ``x`` (:attr:`sitl.physics.vehicle.Vehicle.state_names`) holds a unit
quaternion, so it has one more attitude coordinate than the dynamics have
degrees of freedom, and Euler angles are singular exactly where the
tail-sitter hovers (pitch 90 deg).  We linearise instead in the error state

    dx = [d_north, d_east, d_down, du, dv, dw, dtheta_x, dtheta_y, dtheta_z,
          dp, dq, dr, dI_<rotor>..., dOmega_<rotor>..., ddelta_<servo>...]

where every entry is a plain difference ``x - x_ref`` except the attitude,
a body-frame rotation vector about the reference quaternion::

    q = q_ref (x) exp(dtheta / 2)          (compose_state)
    dtheta = 2 log(q_ref^-1 (x) q)          (error_state)

which is regular at every attitude (singular only for a rotation of pi away
from the reference).  The battery charge is dropped: it only integrates the
current, does not feed back on the trim point's dynamics except through the
slow sag of the bus voltage, and is uncontrollable by construction.  Inputs are
``du = [dV_<rotor>..., ddelta_cmd_<servo>...]``.

The position error is measured from a reference moving at the trim velocity
(a trim point is a relative equilibrium: its position is ``p0 + V_ned t``), so
``d(d_pos)/dt = R(q) v_b - R(q_ref) v_ref``.  With the attitude reference fixed
(trim points have zero body rates) ``d(dtheta)/dt = J_r^-1(dtheta) omega``, with
``J_r`` the right Jacobian of SO(3).

A controller working with ``e = x_ref - x`` in these coordinates uses
``e = error_state(vehicle, x_ref, x)`` (equal to ``-error_state(vehicle, x, x_ref)``
exactly, attitude included: ``log(a^-1) = -log(a)``).

Derivatives
-----------
``A = d(dx_dot)/d(dx)`` and ``B = d(dx_dot)/d(du)`` are taken by finite
differences of the compiled nonlinear plant mapped into error coordinates,
central differences with one Richardson extrapolation
(``(4 D(h/2) - D(h)) / 3``, error O(h^4)), with a step per state chosen from
its scale (:data:`STEP_SCALES`).  Where the trim sits on a non-smooth boundary
of the plant - a motor voltage at 0 (the ESC cannot go negative; a quadplane's
stopped lift motors in cruise) or at the bus voltage, a rotor at or below zero
speed (the propeller model clamps negative speeds), a servo command at its
travel limit - the column is a one-sided (forward/backward) difference into
the admissible side, extrapolated likewise (``2 D(h/2) - D(h)``), so the model
says what a small admissible input change does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl._jit import njit
from sitl.physics.rigid_body import quat_multiply
from sitl.physics.vehicle import _plant

__all__ = [
    "quat_exp", "quat_log", "error_state", "compose_state", "error_state_names", "error_input_names",
    "linearise", "linearize", "jacobians", "controllability", "Controllability", "STEP_SCALES",
]


# ---------------------------------------------------------------- rotations (compiled)
@njit
def _qexp(px, py, pz):
    """Unit quaternion exp(phi/2) of the rotation vector phi (rad)."""
    th = math.sqrt(px * px + py * py + pz * pz)
    if th < 1e-8:
        s = 0.5 - th * th / 48.0
        c = 1.0 - th * th / 8.0
    else:
        s = math.sin(0.5 * th) / th
        c = math.cos(0.5 * th)
    q = np.empty(4)
    q[0] = c
    q[1] = s * px
    q[2] = s * py
    q[3] = s * pz
    n = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    for i in range(4):
        q[i] /= n
    return q


@njit
def _qlog(q):
    """Rotation vector (rad) of a quaternion (the shorter of q and -q)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    v = math.sqrt(x * x + y * y + z * z)
    out = np.empty(3)
    if v < 1e-12:
        k = 2.0 / w          # atan2(v, w) / v -> 1 / w (w ~ 1 here)
    else:
        k = 2.0 * math.atan2(v, w) / v
    out[0] = k * x
    out[1] = k * y
    out[2] = k * z
    return out


@njit
def _jr_inv_times(px, py, pz, wx, wy, wz, out, o):
    """out[o:o+3] = J_r^-1(phi) w (right Jacobian of SO(3), inverse)."""
    th2 = px * px + py * py + pz * pz
    th = math.sqrt(th2)
    if th < 1e-4:
        c2 = 1.0 / 12.0 + th2 / 720.0
    else:
        c2 = 1.0 / th2 - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    # phi x w
    ax = py * wz - pz * wy
    ay = pz * wx - px * wz
    az = px * wy - py * wx
    # phi x (phi x w)
    bx = py * az - pz * ay
    by = pz * ax - px * az
    bz = px * ay - py * ax
    out[o] = wx + 0.5 * ax + c2 * bx
    out[o + 1] = wy + 0.5 * ay + c2 * by
    out[o + 2] = wz + 0.5 * az + c2 * bz


@njit
def _compose(x_ref, dx, out):
    """out = x_ref (+) dx (charge kept from x_ref)."""
    n = x_ref.shape[0]
    for i in range(6):
        out[i] = x_ref[i] + dx[i]
    dq = _qexp(dx[6], dx[7], dx[8])
    q = quat_multiply(x_ref[6:10], dq)
    nq = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    for i in range(4):
        out[6 + i] = q[i] / nq
    for i in range(10, n - 1):
        out[i] = x_ref[i] + dx[i - 1]
    out[n - 1] = x_ref[n - 1]


@njit
def _error(x, x_ref, out):
    """out = x (-) x_ref."""
    n = x_ref.shape[0]
    for i in range(6):
        out[i] = x[i] - x_ref[i]
    qi = np.empty(4)
    qi[0] = x_ref[6]
    qi[1] = -x_ref[7]
    qi[2] = -x_ref[8]
    qi[3] = -x_ref[9]
    nq = math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
    qn = x[6:10] / nq
    nr = math.sqrt(qi[0] ** 2 + qi[1] ** 2 + qi[2] ** 2 + qi[3] ** 2)
    for i in range(4):
        qi[i] /= nr
    phi = _qlog(quat_multiply(qi, qn))
    out[6] = phi[0]
    out[7] = phi[1]
    out[8] = phi[2]
    for i in range(10, n - 1):
        out[i - 1] = x[i] - x_ref[i]


def quat_exp(rotvec) -> np.ndarray:
    """Unit quaternion (scalar first) of a rotation vector (rad): ``exp(phi/2)``."""
    r = np.asarray(rotvec, float)
    return _qexp(float(r[0]), float(r[1]), float(r[2]))


def quat_log(q) -> np.ndarray:
    """Rotation vector (rad) of a unit quaternion, the inverse of :func:`quat_exp` (|phi| <= pi)."""
    return _qlog(np.asarray(q, float))


# ---------------------------------------------------------------- Python face of the coordinates
def error_state_names(vehicle) -> tuple[str, ...]:
    """Labels of the error state (``d<name>``, attitude ``dtheta_x/y/z_rad``; no charge)."""
    s = vehicle.state_names
    return (tuple("d_" + n if n in ("north_m", "east_m", "down_m") else "d" + n for n in s[0:6])
            + ("dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad")
            + tuple("d" + n for n in s[10:-1]))


def error_input_names(vehicle) -> tuple[str, ...]:
    """Labels of the input deviation (``dV_<rotor>_V``, ``ddelta_cmd_<servo>_rad``)."""
    return tuple("d" + n for n in vehicle.input_names)


def error_state(vehicle, x, x_ref) -> np.ndarray:
    """Error coordinates ``dx = x (-) x_ref`` (length ``vehicle.nx - 2``: quaternion -> 3, no charge).

    The attitude entry is the body-frame rotation vector ``2 log(q_ref^-1 (x) q)``.
    ``x`` may be a 2-D array of states (one per row).
    """
    x = np.asarray(x, float)
    x_ref = np.asarray(x_ref, float)
    if x.ndim == 2:
        return np.array([error_state(vehicle, xi, x_ref) for xi in x])
    if x.shape != (vehicle.nx,) or x_ref.shape != (vehicle.nx,):
        raise ValueError(f"states must have {vehicle.nx} entries")
    out = np.empty(vehicle.nx - 2)
    _error(x, x_ref, out)
    return out


def compose_state(vehicle, x_ref, dx) -> np.ndarray:
    """Full state ``x = x_ref (+) dx``: the inverse of :func:`error_state` (charge kept from ``x_ref``)."""
    x_ref = np.asarray(x_ref, float)
    dx = np.asarray(dx, float)
    if x_ref.shape != (vehicle.nx,) or dx.shape != (vehicle.nx - 2,):
        raise ValueError(f"x_ref must have {vehicle.nx} entries and dx {vehicle.nx - 2}")
    out = np.empty(vehicle.nx)
    _compose(x_ref, dx, out)
    return out


# ---------------------------------------------------------------- compiled Jacobians
@njit
def _err_rate(x_ref, u, dx, pos_rate_ref, m, xb, xdot, diag, g):
    """g = d(dx)/dt at x = x_ref (+) dx with input u."""
    (body, rotors, props, motors, strips, strip_servo, knots, nknots, coef, drag, batt, soc_tab, v_tab,
     servos, contacts, env, wrow, turb_t0, turb_dt, turb) = m
    _compose(x_ref, dx, xb)
    _plant(0.0, xb, u, body, rotors, props, motors, strips, strip_servo, knots, nknots, coef, drag, batt,
           soc_tab, v_tab, servos, contacts, env, wrow, turb_t0, turb_dt, turb, xdot, diag)
    n = x_ref.shape[0]
    for i in range(3):
        g[i] = xdot[i] - pos_rate_ref[i]
    for i in range(3, 6):
        g[i] = xdot[i]
    _jr_inv_times(dx[6], dx[7], dx[8], xb[10], xb[11], xb[12], g, 6)
    for i in range(10, n - 1):
        g[i - 1] = xdot[i]


@njit
def _jacobians(x_ref, u_ref, hx, hu, sx, su, richardson, m, nd, A, B):
    """Finite-difference A (ne x ne) and B (ne x nu) of the error dynamics.

    ``sx``/``su`` per column: 0 central, +1 forward, -1 backward difference.
    """
    n = x_ref.shape[0]
    ne = n - 2
    nu = u_ref.shape[0]
    xb = np.empty(n)
    xdot = np.empty(n)
    diag = np.empty(nd)
    g0 = np.empty(ne)
    gp = np.empty(ne)
    gm = np.empty(ne)
    d1 = np.empty(ne)
    dx = np.zeros(ne)
    uu = u_ref.copy()
    pos_rate = np.zeros(3)
    _err_rate(x_ref, u_ref, dx, pos_rate, m, xb, xdot, diag, g0)
    for i in range(3):
        pos_rate[i] = g0[i]
    _err_rate(x_ref, u_ref, dx, pos_rate, m, xb, xdot, diag, g0)
    ncol = ne + nu
    for c in range(ncol):
        if c < ne:
            h0 = hx[c]
            side = sx[c]
        else:
            h0 = hu[c - ne]
            side = su[c - ne]
        nlev = 2 if richardson else 1
        for lev in range(nlev):
            h = h0 if lev == 0 else 0.5 * h0
            if side == 0:
                hp, hm = h, -h
            elif side > 0:
                hp, hm = h, 0.0
            else:
                hp, hm = 0.0, -h
            if c < ne:
                dx[c] = hp
                _err_rate(x_ref, u_ref, dx, pos_rate, m, xb, xdot, diag, gp)
                if hm != 0.0:
                    dx[c] = hm
                    _err_rate(x_ref, u_ref, dx, pos_rate, m, xb, xdot, diag, gm)
                dx[c] = 0.0
            else:
                k = c - ne
                uu[k] = u_ref[k] + hp
                _err_rate(x_ref, uu, dx, pos_rate, m, xb, xdot, diag, gp)
                if hm != 0.0:
                    uu[k] = u_ref[k] + hm
                    _err_rate(x_ref, uu, dx, pos_rate, m, xb, xdot, diag, gm)
                uu[k] = u_ref[k]
            for i in range(ne):
                lo = gm[i] if hm != 0.0 else g0[i]
                d = (gp[i] - lo) / (hp - hm)
                if lev == 0:
                    d1[i] = d
                else:
                    if side == 0:
                        d1[i] = (4.0 * d - d1[i]) / 3.0
                    else:
                        d1[i] = 2.0 * d - d1[i]
        for i in range(ne):
            if c < ne:
                A[i, c] = d1[i]
            else:
                B[i, c - ne] = d1[i]


#: Finite-difference step per error-state unit class (the step is this times the class scale).
#: Small steps: the propeller model's blends make some derivatives vary on a scale of 1e-3 (m/s,
#: rad/s) near partly loaded rotors, so larger steps (even extrapolated) are biased there; the
#: rounding floor at these steps is ~1e-9 relative.
STEP_SCALES = {
    "m": 1e-4, "mps": 1e-5, "rad_att": 1e-6, "radps": 1e-6, "A": 1e-5, "omega": 1e-4, "delta": 1e-6,
    "V": 1e-5, "delta_cmd": 1e-6,
}


def _steps(vehicle, x, u, factor=1.0):
    nr = vehicle.n_rotors
    ne = vehicle.nx - 2
    hx = np.empty(ne)
    hx[0:3] = STEP_SCALES["m"]
    hx[3:6] = STEP_SCALES["mps"] * max(1.0, float(np.linalg.norm(x[3:6])))
    hx[6:9] = STEP_SCALES["rad_att"]
    hx[9:12] = STEP_SCALES["radps"]
    hx[12:12 + nr] = STEP_SCALES["A"] * np.maximum(1.0, np.abs(x[13:13 + nr]))
    hx[12 + nr:12 + 2 * nr] = STEP_SCALES["omega"] * np.maximum(1.0, np.abs(x[13 + nr:13 + 2 * nr]) / 100.0)
    hx[12 + 2 * nr:] = STEP_SCALES["delta"]
    hu = np.empty(vehicle.nu)
    hu[:nr] = STEP_SCALES["V"]
    hu[nr:] = STEP_SCALES["delta_cmd"]
    hx *= factor
    hu *= factor
    sx = np.zeros(ne, dtype=np.int64)
    su = np.zeros(vehicle.nu, dtype=np.int64)
    omega = x[13 + nr:13 + 2 * nr]
    for k in range(nr):
        if omega[k] <= 2.0 * hx[12 + nr + k]:
            sx[12 + nr + k] = 1          # the propeller model clamps negative speeds
    # bus voltage at this state (diagnostics) for the ESC's upper clip
    bus = vehicle.diagnostics(0.0, x, u)["bus_V"]
    for k in range(nr):
        if u[k] <= 2.0 * hu[k]:
            su[k] = 1
        elif u[k] >= bus - 2.0 * hu[k]:
            su[k] = -1
    for j, s in enumerate(vehicle.params.servos):
        lo, hi = math.radians(s.min_deg), math.radians(s.max_deg)
        if u[nr + j] <= lo + 2.0 * hu[nr + j]:
            su[nr + j] = 1
        elif u[nr + j] >= hi - 2.0 * hu[nr + j]:
            su[nr + j] = -1
    return hx, hu, sx, su


def _xu(point, u):
    if hasattr(point, "x") and hasattr(point, "u"):
        return np.asarray(point.x, float), np.asarray(point.u, float)
    if u is None:
        raise ValueError("give a TrimPoint, or a state x together with the input u")
    return np.asarray(point, float), np.asarray(u, float)


def jacobians(vehicle, point, u=None, *, step_factor: float = 1.0, richardson: bool = True):
    """``(A, B)`` of the error dynamics about ``point`` (a TrimPoint, or ``x`` with ``u``).

    ``step_factor`` scales every finite-difference step (for convergence checks).
    """
    x, u = _xu(point, u)
    if x.shape != (vehicle.nx,) or u.shape != (vehicle.nu,):
        raise ValueError(f"x must have {vehicle.nx} entries and u {vehicle.nu}")
    hx, hu, sx, su = _steps(vehicle, x, u, step_factor)
    ne = vehicle.nx - 2
    A = np.empty((ne, ne))
    B = np.empty((ne, vehicle.nu))
    _jacobians(x, u, hx, hu, sx, su, bool(richardson), vehicle._model,
               vehicle.nd, A, B)
    return A, B


def linearise(vehicle, point, u=None, *, name: str | None = None, step_factor: float = 1.0,
              richardson: bool = True):
    """Linear model of the plant about a trim point, as a labelled :class:`control.StateSpace`.

    Parameters
    ----------
    vehicle : sitl.physics.vehicle.Vehicle
    point : TrimPoint or array_like
        A trim point (its ``x`` and ``u`` are used), or a full state ``x`` (then give ``u``).
    u : array_like, optional
        Input vector when ``point`` is a state.
    name : str, optional
        System name (default ``<vehicle>@<airspeed>mps``, any ``.`` made ``_``).
    step_factor, richardson :
        Finite-difference controls (see the module docstring).

    Returns
    -------
    control.StateSpace
        ``d(dx)/dt = A dx + B du``, ``y = dx`` (C = I, D = 0), with ``states``, ``inputs`` and
        ``outputs`` labelled by :func:`error_state_names` / :func:`error_input_names`.
    """
    import control

    A, B = jacobians(vehicle, point, u, step_factor=step_factor, richardson=richardson)
    names = list(error_state_names(vehicle))
    if name is None:
        v = getattr(point, "airspeed_mps", None)
        name = f"{vehicle.params.name}@{v:g}mps" if v is not None else f"{vehicle.params.name}_linear"
        name = name.replace(".", "_")       # python-control refuses a '.' in a system name (5.5 m/s, "a.toml")
    ne = A.shape[0]
    return control.StateSpace(A, B, np.eye(ne), np.zeros((ne, B.shape[1])), states=names,
                              inputs=list(error_input_names(vehicle)), outputs=names, name=name)


linearize = linearise


# ---------------------------------------------------------------- controllability
def _scales(state_names, input_names):
    """Characteristic sizes for a scale-aware rank test (m, m/s, 0.1 rad, rad/s, 10 A, 100 rad/s...)."""
    def s(n):
        if n.startswith("dtheta"):
            return 0.1
        if n.startswith("domega"):
            return 100.0
        if n.startswith("dI_"):
            return 10.0
        if n.startswith("ddelta"):
            return 0.1
        if n.endswith("_radps"):
            return 1.0
        if n.endswith("_V"):
            return 1.0
        return 1.0
    return np.array([s(n) for n in state_names]), np.array([s(n) for n in input_names])


@dataclass(frozen=True)
class Controllability:
    """Result of :func:`controllability`.

    ``pbh_rank_deficient`` lists the eigenvalues ``lambda`` of ``A`` for which the PBH matrix
    ``[lambda I - A, B]`` loses rank (relative smallest singular value below ``tol``), with the
    state most involved in the mode; ``ctrb_rank`` is the dimension of the controllable subspace
    from an orthogonal staircase (Krylov) iteration on the scaled model.  The plain rank of
    ``[B, AB, ...]`` is meaningless here (motor currents at ~-2000 1/s next to integrators at 0
    make its columns differ by ~2000^n); both tests are done on states scaled to characteristic
    sizes (m, m/s, 0.1 rad, rad/s, 10 A, 100 rad/s, 0.1 rad; inputs 1 V, 0.1 rad).
    """
    n_states: int
    ctrb_rank: int
    pbh_rank_deficient: tuple
    min_pbh_margin: float
    eigenvalues: np.ndarray
    tol: float

    @property
    def controllable(self) -> bool:
        return not self.pbh_rank_deficient


def controllability(sys, tol: float = 1e-8) -> Controllability:
    """PBH test (and controllability-matrix rank) of a linear model, on scaled states and inputs."""
    A, B = np.asarray(sys.A, float), np.asarray(sys.B, float)
    sn = [sys.state_labels[i] for i in range(sys.nstates)]
    un = [sys.input_labels[i] for i in range(sys.ninputs)]
    xs, us = _scales(sn, un)
    As = A * xs[None, :] / xs[:, None]
    Bs = B * us[None, :] / xs[:, None]
    n = As.shape[0]
    eig, vecs = np.linalg.eig(As)
    norm = max(np.linalg.norm(As, 2), np.linalg.norm(Bs, 2))
    bad = []
    margin = np.inf
    for k, lam in enumerate(eig):
        M = np.hstack([lam * np.eye(n) - As, Bs.astype(complex)])
        smin = np.linalg.svd(M, compute_uv=False)[-1] / max(norm, abs(lam))
        margin = min(margin, smin)
        if smin < tol:
            i = int(np.argmax(np.abs(vecs[:, k])))
            bad.append((complex(lam), sn[i], float(smin)))
    rank = _staircase_rank(As, Bs, 1e-10)
    return Controllability(n, rank, tuple(bad), float(margin), np.linalg.eigvals(A), tol)


def _staircase_rank(A, B, tol):
    """Dimension of the controllable subspace by orthogonal Krylov (staircase) iteration.

    Unlike the rank of ``[B, AB, A^2 B, ...]`` (whose columns span ~2000^n in size here) this
    orthonormalises each new block against the subspace found so far.
    """
    n = A.shape[0]
    nrm = max(np.linalg.norm(A, 2), np.linalg.norm(B, 2), 1e-300)
    U, s, _ = np.linalg.svd(B, full_matrices=False)
    r = int(np.sum(s > tol * nrm))
    V = U[:, :r]
    new = V
    while V.shape[1] < n and new.shape[1] > 0:
        W = A @ new
        for _ in range(2):
            W = W - V @ (V.T @ W)
        U, s, _ = np.linalg.svd(W, full_matrices=False)
        r = int(np.sum(s > tol * nrm))
        new = U[:, :r]
        V = np.hstack([V, new])
    return int(V.shape[1])
