"""LQR gain sets designed on the linearised plant at the thesis' operating points.

For each ``[[autopilot.gain_sets]]`` entry of a vehicle file: trim at the set's
airspeed (level flight, heading north), linearise in the regular error state of
:mod:`autopilot.design.linearise`, discretise it with a zero-order hold at the controller
period and solve the discrete LQR (``control.dlqr``) with Bryson weights.  A
continuous design (``control.lqr``) applied at 100 Hz is not safe here: the rotor
speed and current modes it places are fast enough (tens of 1/s) for the sample-and-hold
delay to destabilise them, which the discrete design accounts for exactly.
Forward and transition sets leave north/east position out (the outer loop steers
by heading there); axial sets hold the full position.  Every closed loop is
checked stable at its design point.

Designs are cached on disk (``CACHE_DIR``: ``$HYBRID_SITL_CACHE``, by default
``~/.cache/hybrid-vtol-sitl``), keyed by a hash of every parameter file the vehicle
is built from, of the vehicle's parameters as built (with any command-line overrides) and of
this package's source, so a change to any invalidates them.  The cache holds data only
(``.npz`` arrays read without pickle, and JSON), in files named by that hash alone.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from sitl.physics.params import ParamError
from sitl.physics.rigid_body import quat_to_dcm
from sitl.physics.wind import Wind

from autopilot.config import AutopilotParams, GainSetParams

CACHE_DIR = Path(os.environ.get("HYBRID_SITL_CACHE", Path.home() / ".cache" / "hybrid-vtol-sitl"))


@dataclass(frozen=True)
class GainSet:
    """A designed LQR: ``u = u_trim - K dx`` with ``dx`` the error state about ``x_trim``."""
    name: str
    regime: str
    use: str
    airspeed_mps: float
    x_trim: np.ndarray
    u_trim: np.ndarray
    K: np.ndarray
    closed_loop_poles: np.ndarray
    error_names: tuple
    #: largest error fed to the LQR per error state (position and velocity errors are
    #: clipped to the set's Bryson excursions, so a far target asks for a bounded action)
    error_clip: np.ndarray
    #: the guidance profile the set serves ("any", "envelope", "thesis")
    profile: str = "any"

    @property
    def max_pole_real(self) -> float:
        return float(np.max(self.closed_loop_poles.real))


def _weights(vehicle, gs: GainSetParams, error_names):
    q = []
    for n in error_names:
        if n in ("d_north_m", "d_east_m"):
            q.append(1.0 / gs.max_position_m ** 2)
        elif n == "d_down_m":
            q.append(1.0 / gs.max_altitude_m ** 2)
        elif n in ("du_mps", "dv_mps", "dw_mps"):
            q.append(1.0 / gs.max_velocity_mps ** 2)
        elif n.startswith("dtheta_"):
            q.append(1.0 / math.radians(gs.max_attitude_deg) ** 2)
        elif n in ("dp_radps", "dq_radps", "dr_radps"):
            q.append(1.0 / math.radians(gs.max_rate_degps) ** 2)
        elif n.startswith("dI_"):
            q.append(1.0 / gs.max_current_A ** 2)
        elif n.startswith("domega_"):
            q.append(1.0 / gs.max_speed_radps ** 2)
        elif n.startswith("ddelta_"):
            q.append(1.0 / math.radians(gs.max_servo_deg) ** 2)
        else:
            raise ValueError(f"no weight rule for error state {n}")
    r = [1.0 / gs.max_voltage_V ** 2] * vehicle.n_rotors + [1.0 / math.radians(gs.max_servo_cmd_deg) ** 2] * vehicle.n_servos
    return np.diag(q), np.diag(r)


def design_gain_set(vehicle, gs: GainSetParams, rate_hz: float) -> GainSet:
    """Trim, linearise, discretise at ``rate_hz`` and solve the LQR for one gain set."""
    import control

    from autopilot.design.linearise import linearise
    from autopilot.design.trim import hover_trims, trim

    if gs.use == "hover" and gs.airspeed_mps > 0.0:
        # a hover in a wind: the trim continued from the hover (lift rotors leaning into the air,
        # the pusher idle), not the least-power one (the quadplane's pitched up 8 deg on its wing,
        # the pusher pushing: a hover designed there climbed 112 m above its target in gusts, the
        # wing's lift beyond what its idle lift rotors could take off)
        tp = hover_trims(vehicle, [gs.airspeed_mps])[0]
    else:
        tp = trim(vehicle, gs.airspeed_mps, 0.0, 0.0)
    if not tp.success:
        # bad input, not a fault: one line naming the vehicle file and the set (sitl.physics.params.main_guard)
        sets = (vehicle.params.autopilot or {}).get("gain_sets") or []
        i = next((i for i, t in enumerate(sets) if isinstance(t, dict) and t.get("name") == gs.name), None)
        key = f"autopilot.gain_sets[{i}].airspeed_mps" if i is not None else f"gain set {gs.name}: airspeed_mps"
        raise ParamError(vehicle.source, key, f"an airspeed the vehicle can be trimmed at in level flight "
                         f"(no trim: {tp.message})", gs.airspeed_mps)
    sys = linearise(vehicle, tp)
    names = tuple(sys.state_labels)
    A, B = np.asarray(sys.A), np.asarray(sys.B)
    keep = np.arange(len(names))
    if gs.regime != "axial":
        keep = np.array([i for i, n in enumerate(names) if n not in ("d_north_m", "d_east_m")])
    Q, R = _weights(vehicle, gs, [names[i] for i in keep])
    Ak, Bk = A[np.ix_(keep, keep)], B[keep, :]
    Ts = 1.0 / rate_hz
    dsys = control.c2d(control.ss(Ak, Bk, np.eye(len(keep)), 0), Ts, method="zoh")
    Kk, _, _ = control.dlqr(np.asarray(dsys.A), np.asarray(dsys.B), Q, R)
    K = np.zeros((B.shape[1], len(names)))
    K[:, keep] = Kk
    z = np.linalg.eigvals(np.asarray(dsys.A) - np.asarray(dsys.B) @ Kk)
    if np.max(np.abs(z)) >= 1.0:
        raise RuntimeError(f"{vehicle.params.name}: gain set {gs.name}: closed loop unstable (max |z| {np.max(np.abs(z)):.4f})")
    poles = np.log(z.astype(complex)) / Ts          # equivalent continuous-time poles
    clip = np.full(len(names), np.inf)
    for i, n in enumerate(names):
        if n in ("d_north_m", "d_east_m"):
            clip[i] = gs.max_position_m
        elif n == "d_down_m":
            clip[i] = gs.max_altitude_m * 2.0
        elif n in ("du_mps", "dv_mps", "dw_mps"):
            clip[i] = gs.max_velocity_mps * 2.0
    if gs.max_heading_error_deg is not None and gs.regime == "axial":
        # the body axis that is vertical in this set's (hover) trim carries the heading error
        up = int(np.argmax(np.abs(quat_to_dcm(*tp.x[6:10])[2, :])))
        clip[names.index(("dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad")[up])] = math.radians(gs.max_heading_error_deg)
        clip[names.index(("dp_radps", "dq_radps", "dr_radps")[up])] = math.radians(gs.max_heading_error_deg) * 4.0
    return GainSet(gs.name, gs.regime, gs.use, gs.airspeed_mps, tp.x.copy(), tp.u.copy(), K, poles, names, clip,
                   gs.profile)


def _fingerprint(vehicle, params: AutopilotParams) -> str:
    h = hashlib.sha256()
    files = [Path(vehicle.source)]
    from sitl.physics.params import PARAMS_DIR
    for sub in ("propellers", "motors", "airfoils"):
        files += sorted((PARAMS_DIR / sub).glob("*"))
    # the code a design depends on: the controller, the design tools and the whole simulator
    root = Path(__file__).resolve().parents[2]
    files += (sorted((root / "autopilot").glob("*.py")) + sorted((root / "autopilot" / "design").glob("*.py"))
              + sorted((root / "sitl").rglob("*.py")))
    for f in files:
        if f.is_file():
            h.update(f.name.encode())
            h.update(f.read_bytes())
    h.update(repr(params).encode())
    # and the parameters as built: ``python -m sitl`` changes them in memory (its default home
    # is 584 m up; --param), the source file unchanged, and whichever ran first, an emulator or
    # a sea-level headless flight, set the designs and trims of both
    h.update(repr(vehicle.params).encode())
    return h.hexdigest()[:20]


# ---------------------------------------------------------------------- the disk cache
# Data only: each entry is one ``.npz`` file (written by numpy, read with ``allow_pickle=False``)
# holding the arrays and, as a 0-d string array, a JSON document that says what they are.  Its
# name is the kind and the fingerprint, nothing of the vehicle file (whose ``name`` could be
# "../../x" or an absolute path).  A file that does not parse, or does not describe what this
# call would compute, is a miss: recomputed and overwritten.
_CACHE_FORMAT = "hybrid-vtol-sitl cache"
_CACHE_VERSION = 1
_GAIN_SET_STRINGS = ("name", "regime", "use", "profile")
#: the arrays of a GainSet and their dtypes
_GAIN_SET_ARRAYS = (("x_trim", np.float64), ("u_trim", np.float64), ("K", np.float64),
                    ("closed_loop_poles", np.complex128), ("error_clip", np.float64))


class _CacheMiss(Exception):
    """A cache file that is absent, unreadable or not what was asked for."""


def _cache_path(kind: str, key: str) -> Path:
    if not (kind.isascii() and kind.isalnum() and key.isascii() and key.isalnum()):   # ours: a literal, a digest
        raise ValueError(f"bad cache name {kind!r}, {key!r}")
    return CACHE_DIR / f"{kind}-{key}.npz"


def _real(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _CacheMiss(f"not a number: {v!r}")
    return v


def _array(arrays, ref, dtype, ndim: int):
    if not isinstance(ref, str) or ref not in arrays:
        raise _CacheMiss(f"no array {ref!r}")
    a = arrays[ref]
    if a.dtype != dtype or a.ndim != ndim:
        raise _CacheMiss(f"array {ref!r} is {a.dtype} {a.shape}")
    return a


def _encode_schedule(sets):
    items, arrays = [], {}
    for i, g in enumerate(sets):
        item = {k: getattr(g, k) for k in _GAIN_SET_STRINGS}
        item["airspeed_mps"] = g.airspeed_mps
        item["error_names"] = list(g.error_names)
        for f, dtype in _GAIN_SET_ARRAYS:
            arrays[f"{i}.{f}"] = np.asarray(getattr(g, f), dtype=dtype)
            item[f] = f"{i}.{f}"
        items.append(item)
    return items, arrays


def _decode_schedule(items, arrays, vehicle, params: AutopilotParams):
    if not isinstance(items, list) or [i.get("name") if isinstance(i, dict) else None for i in items] != [
            gs.name for gs in params.gain_sets]:
        raise _CacheMiss("not this vehicle's gain sets")
    out = []
    for item in items:
        s = {k: item.get(k) for k in _GAIN_SET_STRINGS}
        names = item.get("error_names")
        if not all(isinstance(v, str) for v in s.values()) or not (
                isinstance(names, list) and all(isinstance(n, str) for n in names)):
            raise _CacheMiss("bad gain set fields")
        a = {f: _array(arrays, item.get(f), dtype, 2 if f == "K" else 1) for f, dtype in _GAIN_SET_ARRAYS}
        ne = len(names)
        if (a["x_trim"].shape != (vehicle.nx,) or a["u_trim"].shape != (vehicle.nu,)
                or a["K"].shape != (vehicle.nu, ne) or a["error_clip"].shape != (ne,)
                or a["closed_loop_poles"].shape[0] > ne):
            raise _CacheMiss("gain set arrays of the wrong shape")
        out.append(GainSet(s["name"], s["regime"], s["use"], _real(item.get("airspeed_mps")), a["x_trim"],
                           a["u_trim"], a["K"], a["closed_loop_poles"], tuple(names), a["error_clip"],
                           s["profile"]))
    return out


def _encode_trims(trims):
    items, arrays = [], {}
    for i, (speed, x, u) in enumerate(trims):
        arrays[f"{i}.x"], arrays[f"{i}.u"] = np.asarray(x, np.float64), np.asarray(u, np.float64)
        items.append({"airspeed_mps": speed, "x": f"{i}.x", "u": f"{i}.u"})
    return items, arrays


def _decode_trims(items, arrays, vehicle, params: AutopilotParams):
    if not isinstance(items, list) or len(items) != len(params.trim_speeds_mps) or not all(
            isinstance(i, dict) for i in items):
        raise _CacheMiss("not this vehicle's trims")
    out = []
    for item in items:
        x = _array(arrays, item.get("x"), np.float64, 1)
        u = _array(arrays, item.get("u"), np.float64, 1)
        if x.shape != (vehicle.nx,) or u.shape != (vehicle.nu,):
            raise _CacheMiss("trim arrays of the wrong shape")
        out.append((_real(item.get("airspeed_mps")), x, u))
    return out


def _encode_climb(slopes):
    items, arrays = [], {}
    for i, (speed, dx, du, rot) in enumerate(slopes):
        for f, a in (("dx", dx), ("du", du), ("rot", rot)):
            arrays[f"{i}.{f}"] = np.asarray(a, np.float64)
        items.append({"airspeed_mps": speed, "dx": f"{i}.dx", "du": f"{i}.du", "rot": f"{i}.rot"})
    return items, arrays


def _decode_climb(items, arrays, vehicle, params: AutopilotParams):
    if not isinstance(items, list) or len(items) != len(climb_speeds(params)) or not all(
            isinstance(i, dict) for i in items):
        raise _CacheMiss("not this vehicle's climb slopes")
    out = []
    for item in items:
        dx, du, rot = (_array(arrays, item.get(f), np.float64, 1) for f in ("dx", "du", "rot"))
        if dx.shape != (vehicle.nx,) or du.shape != (vehicle.nu,) or rot.shape != (3,):
            raise _CacheMiss("climb slope arrays of the wrong shape")
        out.append((_real(item.get("airspeed_mps")), dx, du, rot))
    return out


_CODECS = {"schedule": (_encode_schedule, _decode_schedule), "trims": (_encode_trims, _decode_trims),
           "climb": (_encode_climb, _decode_climb)}


def _load(path: Path, kind: str, key: str, vehicle, params: AutopilotParams):
    """The cached result in ``path``; :class:`_CacheMiss` for anything but a well-formed entry of ``kind``/``key``."""
    if not path.is_file():           # (a FIFO or device planted there would block or never end)
        raise _CacheMiss("no file")
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as exc:          # absent, unreadable, not numpy's, a pickle (refused): a miss
        raise _CacheMiss(str(exc)) from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise _CacheMiss("not an .npz archive")
    try:
        arrays = {n: z[n] for n in z.files}       # every member read now: a truncated archive fails here
        head = arrays.pop("structure", None)
        if head is None or head.dtype.kind != "U" or head.ndim != 0:
            raise _CacheMiss("no structure")
        doc = json.loads(str(head[()]))
        if not (isinstance(doc, dict) and doc.get("format") == _CACHE_FORMAT and doc.get("version") == _CACHE_VERSION
                and doc.get("kind") == kind and doc.get("key") == key):
            raise _CacheMiss("another kind, key or version")
        return _CODECS[kind][1](doc.get("items"), arrays, vehicle, params)
    except _CacheMiss:
        raise
    except Exception as exc:          # a corrupt member, bad JSON, ...: still only a miss
        raise _CacheMiss(str(exc)) from None
    finally:
        z.close()


def _store(path: Path, kind: str, key: str, out):
    """Write ``out`` to ``path`` (atomically; a cache that cannot be written is no error)."""
    tmp = None
    try:
        items, arrays = _CODECS[kind][0](out)
        doc = {"format": _CACHE_FORMAT, "version": _CACHE_VERSION, "kind": kind, "key": key, "items": items}
        text = json.dumps(doc, allow_nan=False)       # (a non-finite scalar: not cached, not an error)
        path.parent.mkdir(parents=True, exist_ok=True)
        # a fresh name (O_EXCL): a symlink planted at a predictable temporary name is never followed
        fd, tmp = tempfile.mkstemp(prefix=f".{kind}-", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, structure=np.array(text), **arrays)
        os.replace(tmp, path)
        tmp = None
    except (OSError, TypeError, ValueError):
        pass
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def _single_threaded(make, vehicle):
    """``make(vehicle)`` with the BLAS/OpenMP pools at one thread.  The designs' last bits depend on
    the pool's size (a multithreaded OpenBLAS sums in another order): the campaign runner's workers
    (one thread) and an emulator (the machine's cores) designed gains and trims that differed in
    their last bits, and whichever process ran first wrote the cache the other then used, so the
    same flight on two machines with different histories was not the same bit for bit."""
    with threadpool_limits(limits=1):
        return make(vehicle)


def _cached(vehicle, params: AutopilotParams, kind: str, make, use_cache: bool):
    """``make(calm_vehicle)`` (single-threaded, :func:`_single_threaded`), or its saved result from
    the disk cache, keyed by ``kind`` and the fingerprint."""
    vehicle = vehicle.with_wind(Wind.calm())
    if not use_cache:
        return _single_threaded(make, vehicle)
    key = _fingerprint(vehicle, params)
    path = _cache_path(kind, key)
    try:
        return _load(path, kind, key, vehicle, params)
    except _CacheMiss:
        pass
    out = _single_threaded(make, vehicle)
    _store(path, kind, key, out)
    return out


def design_schedule(vehicle, params: AutopilotParams, use_cache: bool = True) -> list[GainSet]:
    """All gain sets of a vehicle, from the disk cache when nothing they depend on has changed.

    The sets are designed in still air whatever wind ``vehicle`` flies in: the cache key does not
    hold the wind, and a design trimmed in a flight's 5 m/s wind (transition trim at 2.3 instead
    of 5.2 m/s body speed) was cached for every later flight, calm ones included.
    """
    return _cached(vehicle, params, "schedule",
                   lambda v: [design_gain_set(v, gs, params.rate_hz) for gs in params.gain_sets], use_cache)


def reference_trims(vehicle, params: AutopilotParams, use_cache: bool = True) -> list[tuple]:
    """Level trims ``(airspeed_mps, x, u)`` at the vehicle's ``trim_speeds_mps`` (still air,
    heading north, as the gain sets' trims; cached like :func:`design_schedule`)."""
    from autopilot.design.trim import trim

    def make(v):
        out = []
        for speed in params.trim_speeds_mps:
            tp = trim(v, float(speed), 0.0, 0.0)
            if not tp.success:
                raise RuntimeError(f"{v.params.name}: no reference trim at {speed} m/s: {tp.message}")
            out.append((float(speed), tp.x.copy(), tp.u.copy()))
        return out
    return _cached(vehicle, params, "trims", make, use_cache) if params.trim_speeds_mps else []


#: the flight-path angles (deg, either side of level) of the trims the climb slopes are taken from
#: (2 deg: continued from the level trim at 5 deg, the tail-sitter's descent trim at 11-12 m/s jumped to
#: its stalled-wing branch, 8-15 deg nose-up)
CLIMB_TRIM_DEG = 2.0
#: below this airspeed (m/s) no climb slope: a flight-path angle means nothing hovering
CLIMB_MIN_SPEED_MPS = 1.0


def climb_speeds(params: AutopilotParams) -> list[float]:
    """The airspeeds (m/s) of every trim the control law interpolates: the gain sets' design
    airspeeds and the reference trims', sorted, each once."""
    return sorted({float(gs.airspeed_mps) for gs in params.gain_sets} | {float(v) for v in params.trim_speeds_mps})


def climb_slopes(vehicle, params: AutopilotParams, use_cache: bool = True) -> list[tuple]:
    """The level trim's change per radian of flight-path angle, at each of :func:`climb_speeds`.

    Returns ``(airspeed_mps, dx, du, rot)``: ``dx`` the state's change per radian (attitude
    entries zero), ``du`` the inputs', ``rot`` the attitude's as a body-axes rotation vector per
    radian (``log(q_down^-1 q_up) / (2 gamma)``).  A central difference of the trims at
    +-``CLIMB_TRIM_DEG``, each continued from the level trim (its branch: a tail-sitter has a
    stalled-wing and a wing-borne trim at the same airspeed).  Zero where there is no such pair,
    below ``CLIMB_MIN_SPEED_MPS``, or where the attitude does not pitch up with the flight path (by
    0.5-1.5 times the angle, about the horizontal axis across the track): the wing-borne climb reference (:func:`control_law._control_law`'s
    ``gamma``) then adds nothing there.  Still air, heading north; cached like :func:`design_schedule`.
    """
    from sitl.physics.rigid_body import quat_multiply
    from autopilot.design.trim import trim
    from autopilot.guidance import quat_conj, quat_log

    g1 = math.radians(CLIMB_TRIM_DEG)

    def make(v):
        out = []
        for speed in climb_speeds(params):
            dx, du, rot = np.zeros(v.nx), np.zeros(v.nu), np.zeros(3)
            if speed >= CLIMB_MIN_SPEED_MPS:
                level = trim(v, speed, 0.0, 0.0)
                if level.success:
                    up = trim(v, speed, g1, 0.0, guess=level, multistart=False)
                    down = trim(v, speed, -g1, 0.0, guess=level, multistart=False)
                    if up.success and down.success:
                        r = np.asarray(quat_log(quat_multiply(quat_conj(down.x[6:10]), up.x[6:10])), float) / (2.0 * g1)
                        pitch_per_rad = float((quat_to_dcm(*level.x[6:10]) @ r)[1])   # east: across a northward track
                        if 0.5 <= pitch_per_rad <= 1.5 and float(np.linalg.norm(r)) <= 1.5:
                            dx = (up.x - down.x) / (2.0 * g1)
                            dx[6:10] = 0.0
                            du, rot = (up.u - down.u) / (2.0 * g1), r
            out.append((speed, dx, du, rot))
        return out
    return _cached(vehicle, params, "climb", make, use_cache)
