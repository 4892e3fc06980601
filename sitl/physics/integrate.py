"""Fixed-step RK4 whose stiff linear decay terms are advanced exactly.

The plant is written ``xdot = f(t, x, u)``.  A few states (the motor currents,
with L/R of a fraction of a millisecond) carry a stiff linear decay
``-a_i x_i``.  We split ``f = -a x + N(t, x)`` and use the fourth-order
exponential time-differencing Runge-Kutta scheme of Cox & Matthews (2002),
ETDRK4.  For every state with ``a_i = 0`` its coefficients reduce *exactly* to
the classical RK4 weights, so the rigid body, rotor speeds and servos are
integrated by plain RK4; the stiff states are stable at any step and keep the
quasi-steady value ``N/a`` when ``a h`` is large.

The phi-function coefficients are evaluated once per (a, h) with the contour
integral of Kassam & Trefethen (2005), which avoids the cancellation of the
closed forms at small ``a h``.

ETDRK4 suffers the known order reduction of exponential integrators on stiff
problems (Hochbruck & Ostermann 2005): measured on our vehicles it converges at
order 3.3-3.7 with a larger error constant than RK4.  So a decay term is split
off only where classical RK4 would be near or past its stability limit
(``a h > explicit_limit``, 2.5 by default; RK4's real-axis limit is 2.785,
and at 2.5 its amplification factor is still 0.65).
Below it the state is integrated by plain RK4, fourth order; above it the
scheme stays stable at any step.
"""
import numpy as np

from sitl._jit import njit


def etdrk4_coefficients(decay_rates, dt_s, explicit_limit=2.5):
    """Coefficients of one ETDRK4 step.

    Parameters
    ----------
    decay_rates : array_like
        Non-negative decay rate ``a_i`` (1/s) of each state; 0 for non-stiff states.
    dt_s : float
        Step (s).
    explicit_limit : float
        States with ``a_i * dt_s`` at or below this are integrated by plain RK4.

    Returns
    -------
    ndarray (7, n)
        Rows ``E, E2, Q, f1, f2, f3`` (see Cox & Matthews 2002, eq. 26) and the decay
        rates actually split off (0 where plain RK4 is used).
    """
    h = float(dt_s)
    a = np.asarray(decay_rates, dtype=float).copy()
    a[a * h <= explicit_limit] = 0.0
    L = -a
    z = L * h
    # Kassam-Trefethen: average over a circle of radius 1 around each z
    M = 32
    roots = np.exp(1j * np.pi * (np.arange(1, M + 1) - 0.5) / M)
    LR = z[:, None] + roots[None, :]
    E = np.exp(z)
    E2 = np.exp(z / 2)
    Q = h * np.real(np.mean((np.exp(LR / 2) - 1) / LR, axis=1))
    f1 = h * np.real(np.mean((-4 - LR + np.exp(LR) * (4 - 3 * LR + LR ** 2)) / LR ** 3, axis=1))
    f2 = h * np.real(np.mean((2 + LR + np.exp(LR) * (-2 + LR)) / LR ** 3, axis=1))
    f3 = h * np.real(np.mean((-4 - 3 * LR - LR ** 2 + np.exp(LR) * (4 - LR)) / LR ** 3, axis=1))
    # exact classical RK4 weights where there is no stiff term
    zero = a == 0.0
    Q[zero], f1[zero], f2[zero], f3[zero] = h / 2, h / 6, h / 6, h / 6
    return np.vstack([E, E2, Q, f1, f2, f3, a])


@njit(borrow=True)
def normalise_quaternion(x, i0):
    """Renormalise the quaternion ``x[i0:i0+4]`` in place."""
    n = np.sqrt(x[i0] ** 2 + x[i0 + 1] ** 2 + x[i0 + 2] ** 2 + x[i0 + 3] ** 2)
    for k in range(4):
        x[i0 + k] /= n
