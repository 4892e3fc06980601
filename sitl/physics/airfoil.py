"""Airfoil section tables through -180..180 deg and their smooth periodic interpolant.

The wing model (thesis section 2.6, eq. 9) looks the section coefficients
``C_L(alpha)``, ``C_D(alpha)`` and ``C_M(alpha)`` up in tables that cover the whole
circle (the thesis' ref. [7]; here Sheldahl & Klimas, SAND80-2114, see
``params/airfoils/PROVENANCE.md``).

Table files
-----------
CSV with the header ``alpha_deg,cl,cd,cm`` and one row per angle:

* ``alpha_deg`` strictly increasing, first row exactly -180 and last row exactly
  180 (the same physical angle, so ``cl``, ``cd`` and ``cm`` must agree there);
* ``cl``, ``cd``, ``cm`` finite numbers within :data:`BOUNDS` (``cd >= 0``);
* ``cm`` about the quarter chord, nose-up positive; either given in every row or
  blank in every row.  **A blank cm column is read as cm = 0** and the table says
  so with ``has_cm = False``.  Only the NACA 0021 table has measured cm; a strip can
  borrow it for another section (``cm_airfoil`` in :class:`sitl.physics.wing.StripParams`,
  implemented by :func:`graft_cm`), see ``PROVENANCE.md`` for that decision.

Any violation raises :class:`sitl.physics.params.ParamError` with one line naming the
file, the line and column, and what was expected.

Interpolation
-------------
Sheldahl tables are coarse and kinked near stall.  They are interpolated with a
*periodic* shape-preserving piecewise cubic Hermite (PCHIP) interpolant:

* knot slopes by Fritsch & Carlson / Brodlie's weighted harmonic mean of the two
  neighbouring secants, zero where the secants change sign or one is zero
  (F. N. Fritsch, J. Butland, "A method for constructing local monotone piecewise
  cubic interpolants", SIAM J. Sci. Stat. Comput. 5(2), 1984; the same rule as
  :class:`scipy.interpolate.PchipInterpolator`), additionally limited to
  ``3 min(|d_left|, |d_right|)`` (Fritsch-Carlson's monotonicity bound);
* the knot at -180 deg and the one at +180 deg are one knot: its left secant is
  the last interval's, its right secant the first interval's, and both ends get
  the same slope, so the curve is C1 all round the circle;
* it passes exactly through every table value, is C1 everywhere, and on each
  interval stays between the interval's two end values (no overshoot at the
  kinks; an interval with equal end values is flat).

Per interval ``i`` and coefficient ``j`` (0 = cl, 1 = cd, 2 = cm) the cubic is
``c0 + t (c1 + t (c2 + t c3))`` with ``t = alpha - knot[i]`` in radians, stored as
``coef[i, j, :] = (c0, c1, c2, c3)``.

Kernels
-------
:func:`airfoil_coeffs` evaluates one table, :func:`airfoil_coeffs_k` table ``k``
of a set packed by :func:`pack_airfoils`.  Both wrap any angle to [-pi, pi) and
locate the interval by bisection.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sitl._jit import njit
from sitl.physics.files import InputError, read_limited
from sitl.physics.params import PARAMS_DIR, ParamError

__all__ = [
    "AirfoilTable", "load_airfoil", "resolve_airfoil", "graft_cm", "pchip_periodic_coef",
    "pack_airfoils", "airfoil_coeffs", "airfoil_coeffs_k", "AIRFOIL_DIR", "HEADER",
]

#: Folder of the airfoil tables shipped with the project.
AIRFOIL_DIR = PARAMS_DIR / "airfoils"
#: Required CSV header.
HEADER = ("alpha_deg", "cl", "cd", "cm")
#: Plausible physical range of each column (inclusive; listed in docs/sitl.md): sections stall
#: below |cl| 2, and a flat plate normal to the flow has cd ~2 and |cm| ~0.5.
BOUNDS = {"alpha_deg": (-180.0, 180.0), "cl": (-3.0, 3.0), "cd": (0.0, 3.0), "cm": (-1.5, 1.5)}
#: Largest allowed mismatch between the -180 and +180 rows (the tables carry 4 decimals).
PERIODIC_TOL = 1e-9

_TWO_PI = 2.0 * math.pi


def _ro(a) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class AirfoilTable:
    """One section's coefficients through -180..180 deg and their interpolant.

    Parameters
    ----------
    name : str
        Table name (file stem, e.g. ``naca0015_re360k_sheldahl``).
    alpha_deg, cl, cd, cm : ndarray
        Table columns; ``cm`` is all zeros when the file has none.
    has_cm : bool
        Whether ``cm`` came from the file (or was grafted from another table).
    source : str
        Where the data came from (file path, or a note for grafted tables).

    Attributes
    ----------
    knots_rad : ndarray, shape (n,)
        ``alpha_deg`` in radians, with the ends set to exactly -pi and pi.
    coef : ndarray, shape (n - 1, 3, 4)
        Per-interval cubic coefficients (see module docstring).
    """

    name: str
    alpha_deg: np.ndarray
    cl: np.ndarray
    cd: np.ndarray
    cm: np.ndarray
    has_cm: bool
    source: str = ""
    knots_rad: np.ndarray = field(init=False, repr=False)
    coef: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        for k in ("alpha_deg", "cl", "cd", "cm"):
            object.__setattr__(self, k, _ro(getattr(self, k)))
        knots = np.deg2rad(self.alpha_deg)
        knots[0], knots[-1] = -math.pi, math.pi
        object.__setattr__(self, "knots_rad", _ro(knots))
        coef = pchip_periodic_coef(knots, np.stack([self.cl, self.cd, self.cm]))
        object.__setattr__(self, "coef", _ro(coef))

    @property
    def nknots(self) -> int:
        """Number of table rows (knots), -180 and 180 both counted."""
        return int(self.alpha_deg.size)

    def __call__(self, alpha_rad):
        """``(cl, cd, cm)`` at ``alpha_rad`` (scalar or array; convenience, not for hot loops)."""
        a = np.asarray(alpha_rad, dtype=float)
        out = np.empty((3,) + a.shape)
        flat = a.ravel()
        res = out.reshape(3, -1)
        for i, x in enumerate(flat):
            res[:, i] = airfoil_coeffs(float(x), self.knots_rad, self.nknots, self.coef)
        return out[0], out[1], out[2]


# ---------------------------------------------------------------- interpolant
def pchip_periodic_coef(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Cubic coefficients of the periodic PCHIP interpolant.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Strictly increasing knots; ``x[-1] - x[0]`` is the period and
        ``y[:, 0] == y[:, -1]``.
    y : ndarray, shape (m, n)
        ``m`` curves sampled at the knots.

    Returns
    -------
    ndarray, shape (n - 1, m, 4)
        ``coef[i, j] = (c0, c1, c2, c3)`` of curve ``j`` on ``[x[i], x[i+1]]`` in
        powers of ``t = x - x[i]``.
    """
    x = np.asarray(x, dtype=float)
    y = np.atleast_2d(np.asarray(y, dtype=float))
    h = np.diff(x)                          # (n-1,)
    d = np.diff(y, axis=1) / h              # (m, n-1) secants
    # Slopes at knots 0..n-2; knot n-1 is knot 0.  Left secant of knot 0 is the last one.
    hl = np.concatenate([h[-1:], h[:-1]])   # interval to the left of knot i
    hr = h                                  # interval to the right of knot i
    dl = np.concatenate([d[:, -1:], d[:, :-1]], axis=1)
    dr = d
    w1 = 2.0 * hr + hl
    w2 = hr + 2.0 * hl
    m = np.zeros_like(dr)
    same = (dl * dr) > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        hm = (w1 + w2) / (w1 / dl + w2 / dr)
    m[same] = hm[same]
    lim = 3.0 * np.minimum(np.abs(dl), np.abs(dr))
    m = np.clip(m, -lim, lim)
    m_end = np.concatenate([m, m[:, :1]], axis=1)   # (m, n) slope at every knot
    m0, m1 = m_end[:, :-1], m_end[:, 1:]
    c0 = y[:, :-1]
    c1 = m0
    c2 = (3.0 * d - 2.0 * m0 - m1) / h
    c3 = (m0 + m1 - 2.0 * d) / h**2
    return np.ascontiguousarray(np.stack([c0, c1, c2, c3], axis=-1).transpose(1, 0, 2))


@njit(borrow=True)
def _wrap_pi(a):
    """Wrap an angle to [-pi, pi)."""
    if a < -math.pi or a >= math.pi:
        a = a - _TWO_PI * math.floor((a + math.pi) / _TWO_PI)
        if a >= math.pi:          # rounding at the upper end
            a -= _TWO_PI
        if a < -math.pi:
            a = -math.pi
    return a


@njit(borrow=True)
def airfoil_coeffs(alpha_rad, knots_rad, nknots, coef):
    """Interpolated ``(cl, cd, cm)`` of one table at any angle.

    Parameters
    ----------
    alpha_rad : float
        Angle of attack, any value (wrapped to [-pi, pi)).
    knots_rad : ndarray, shape (>= nknots,)
        The table's knots, -pi..pi (:attr:`AirfoilTable.knots_rad`).
    nknots : int
        Number of valid knots.
    coef : ndarray, shape (>= nknots - 1, 3, 4)
        Interval coefficients (:attr:`AirfoilTable.coef`).

    Returns
    -------
    cl, cd, cm : float
    """
    a = _wrap_pi(alpha_rad)
    lo = 0
    hi = nknots - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if knots_rad[mid] <= a:
            lo = mid
        else:
            hi = mid
    t = a - knots_rad[lo]
    cl = coef[lo, 0, 0] + t * (coef[lo, 0, 1] + t * (coef[lo, 0, 2] + t * coef[lo, 0, 3]))
    cd = coef[lo, 1, 0] + t * (coef[lo, 1, 1] + t * (coef[lo, 1, 2] + t * coef[lo, 1, 3]))
    cm = coef[lo, 2, 0] + t * (coef[lo, 2, 1] + t * (coef[lo, 2, 2] + t * coef[lo, 2, 3]))
    return cl, cd, cm


@njit(borrow=True)
def airfoil_coeffs_k(k, alpha_rad, knots, nknots, coef):
    """Interpolated ``(cl, cd, cm)`` of table ``k`` of a packed set (:func:`pack_airfoils`)."""
    a = _wrap_pi(alpha_rad)
    lo = 0
    hi = nknots[k] - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if knots[k, mid] <= a:
            lo = mid
        else:
            hi = mid
    t = a - knots[k, lo]
    cl = coef[k, lo, 0, 0] + t * (coef[k, lo, 0, 1] + t * (coef[k, lo, 0, 2] + t * coef[k, lo, 0, 3]))
    cd = coef[k, lo, 1, 0] + t * (coef[k, lo, 1, 1] + t * (coef[k, lo, 1, 2] + t * coef[k, lo, 1, 3]))
    cm = coef[k, lo, 2, 0] + t * (coef[k, lo, 2, 1] + t * (coef[k, lo, 2, 2] + t * coef[k, lo, 2, 3]))
    return cl, cd, cm


def pack_airfoils(tables) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pack several tables into arrays for :func:`airfoil_coeffs_k`.

    Parameters
    ----------
    tables : sequence of AirfoilTable
        Table ``k`` of the result is ``tables[k]``.

    Returns
    -------
    knots : ndarray, shape (ntab, nmax)
        Knots in radians; unused tail entries are padded with pi.
    nknots : ndarray of int64, shape (ntab,)
    coef : ndarray, shape (ntab, nmax, 3, 4)
        Interval coefficients; rows ``>= nknots[k] - 1`` are zero padding.
    """
    tables = list(tables)
    if not tables:
        raise ValueError("pack_airfoils needs at least one table")
    nmax = max(t.nknots for t in tables)
    knots = np.full((len(tables), nmax), math.pi)
    nknots = np.zeros(len(tables), dtype=np.int64)
    coef = np.zeros((len(tables), nmax, 3, 4))
    for k, t in enumerate(tables):
        n = t.nknots
        knots[k, :n] = t.knots_rad
        nknots[k] = n
        coef[k, : n - 1] = t.coef
    return knots, nknots, coef


# ---------------------------------------------------------------- loading
def resolve_airfoil(name: str | Path) -> Path:
    """Find an airfoil file: as given, or in ``params/airfoils`` (``.csv`` optional)."""
    if "\x00" not in str(name) and str(name).strip() and Path(str(name)).name not in ("", ".", ".."):
        p = Path(name)
        for c in (p, AIRFOIL_DIR / p):
            for cand in (c, c.with_name(c.name + ".csv")):
                if cand.is_file():
                    return cand
    names = ", ".join(sorted(f.stem for f in AIRFOIL_DIR.glob("*.csv")))
    raise ParamError(str(name), "<file>", f"an existing airfoil table (one of {names} in {AIRFOIL_DIR})")


def _num(text: str, src: str, where: str, column: str):
    try:
        v = float(text)
    except ValueError:
        raise ParamError(src, where, "a number", text) from None
    if not math.isfinite(v):
        raise ParamError(src, where, "a finite number", text)
    lo, hi = BOUNDS[column]
    if not lo <= v <= hi:
        raise ParamError(src, where, f"a value in [{lo:g}, {hi:g}]", text)
    return v


def load_airfoil(path: str | Path) -> AirfoilTable:
    """Read and validate an airfoil table (see the module docstring for the format).

    Parameters
    ----------
    path : str or Path
        CSV file; a bare name is looked up in ``params/airfoils``.

    Raises
    ------
    ParamError
        One line naming the file, the line/column and what was expected.
    """
    p = resolve_airfoil(path)
    src = str(p)
    try:
        rows = list(csv.reader(read_limited(p).decode("utf-8-sig").splitlines()))
    except (InputError, UnicodeDecodeError) as exc:
        raise ParamError(src, "<file>", f"a readable UTF-8 CSV file ({exc})") from None
    if not rows:
        raise ParamError(src, "line 1", "the header " + ",".join(HEADER), "<empty file>")
    header = tuple(c.strip() for c in rows[0])
    if header != HEADER:
        raise ParamError(src, "line 1 (header)", ",".join(HEADER), ",".join(rows[0]))
    data = []
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue  # blank line
        if len(row) != 4:
            raise ParamError(src, f"line {lineno}", "4 comma-separated fields alpha_deg,cl,cd,cm "
                             "(cm may be empty)", ",".join(row))
        a = _num(row[0].strip(), src, f"line {lineno} column alpha_deg", "alpha_deg")
        cl = _num(row[1].strip(), src, f"line {lineno} column cl", "cl")
        cd = _num(row[2].strip(), src, f"line {lineno} column cd", "cd")
        cm_text = row[3].strip()
        cm = None if cm_text == "" else _num(cm_text, src, f"line {lineno} column cm", "cm")
        data.append((lineno, a, cl, cd, cm))
    if len(data) < 4:
        raise ParamError(src, "<rows>", "at least 4 data rows spanning -180..180 deg", len(data))
    blank = [d[4] is None for d in data]
    if any(blank) and not all(blank):
        ln = data[blank.index(not blank[0])][0]
        raise ParamError(src, f"line {ln} column cm",
                         "cm given in every row or blank in every row (blank reads as 0)")
    for (l0, a0, *_), (l1, a1, *_) in zip(data, data[1:]):
        if not a1 > a0:
            raise ParamError(src, f"line {l1} column alpha_deg",
                             f"strictly increasing angles (previous line {l0} has {a0:g})", a1)
    if data[0][1] != -180.0:
        raise ParamError(src, f"line {data[0][0]} column alpha_deg", "the first angle to be -180", data[0][1])
    if data[-1][1] != 180.0:
        raise ParamError(src, f"line {data[-1][0]} column alpha_deg", "the last angle to be 180", data[-1][1])
    alpha = np.array([d[1] for d in data])
    cl = np.array([d[2] for d in data])
    cd = np.array([d[3] for d in data])
    has_cm = not blank[0]
    cm = np.array([d[4] for d in data]) if has_cm else np.zeros_like(alpha)
    for col, v in (("cl", cl), ("cd", cd), ("cm", cm)):
        if abs(v[0] - v[-1]) > PERIODIC_TOL:
            raise ParamError(src, f"line {data[-1][0]} column {col}",
                             f"the value at -180 deg (line {data[0][0]}: {v[0]:g}), since -180 and 180 "
                             "are the same angle", v[-1])
    return AirfoilTable(name=p.stem, alpha_deg=alpha, cl=cl, cd=cd, cm=cm, has_cm=has_cm, source=src)


def graft_cm(table: AirfoilTable, donor: AirfoilTable) -> AirfoilTable:
    """``table``'s cl and cd with the cm of ``donor``, sampled at ``table``'s angles.

    The donor's cm interpolant is evaluated at the recipient's knots, so the result
    keeps the recipient's cl/cd curves exactly.  Where the recipient's grid contains
    all of the donor's angles (the NACA 0012 and 0015 tables against 0021) the
    grafted cm passes through every donor value; elsewhere (NACA 0018, which lacks
    some odd angles near stall) it is the donor curve sampled on a coarser grid.
    """
    if not donor.has_cm:
        raise ParamError(donor.source or donor.name, "column cm", "a table with cm values to graft from")
    cm = np.array([airfoil_coeffs(float(a), donor.knots_rad, donor.nknots, donor.coef)[2]
                   for a in table.knots_rad])
    cm[-1] = cm[0]
    return AirfoilTable(name=f"{table.name}+cm:{donor.name}", alpha_deg=table.alpha_deg,
                        cl=table.cl, cd=table.cd, cm=cm, has_cm=True,
                        source=f"{table.source} (cm from {donor.source})")
