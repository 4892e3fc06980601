"""LQR gain sets designed on the linearised plant at the thesis' operating points.

For each ``[[autopilot.gain_sets]]`` entry of a vehicle file: trim at the set's
airspeed (level flight, heading north), linearise in the regular error state of
:mod:`autopilot.linearise`, discretise it with a zero-order hold at the controller
period and solve the discrete LQR (``control.dlqr``) with Bryson weights.  A
continuous design (``control.lqr``) applied at 100 Hz is not safe here: the rotor
speed and current modes it places are fast enough (tens of 1/s) for the sample-and-hold
delay to destabilise them, which the discrete design accounts for exactly.
Forward and transition sets leave north/east position out (the outer loop steers
by heading there); axial sets hold the full position.  Every closed loop is
checked stable at its design point.

Designs are cached on disk, keyed by a hash of every parameter file the vehicle
is built from, of the vehicle's parameters as built (with any command-line overrides) and of
this package's source, so a change to any invalidates them.
"""
from __future__ import annotations

import hashlib
import math
import os
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitl.params import ParamError
from sitl.rigid_body import quat_to_dcm
from sitl.wind import Wind

from .config import AutopilotParams, GainSetParams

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

    from .linearise import linearise
    from .trim import trim

    tp = trim(vehicle, gs.airspeed_mps, 0.0, 0.0)
    if not tp.success:
        # bad input, not a fault: one line naming the vehicle file and the set (sitl.params.main_guard)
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
    from sitl.params import PARAMS_DIR
    for sub in ("propellers", "motors", "airfoils"):
        files += sorted((PARAMS_DIR / sub).glob("*"))
    here = Path(__file__).resolve().parent
    files += sorted(here.glob("*.py")) + sorted((here.parent / "sitl").glob("*.py"))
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


def _cached(vehicle, params: AutopilotParams, kind: str, make, use_cache: bool):
    """``make(calm_vehicle)``, or its pickle from the disk cache keyed by the fingerprint (and ``kind``)."""
    vehicle = vehicle.with_wind(Wind.calm())
    key = _fingerprint(vehicle, params)
    path = CACHE_DIR / f"{vehicle.params.name}-{kind}{key}.pkl"
    if use_cache and path.is_file():
        try:
            with open(path, "rb") as fh:
                return pickle.load(fh)
        except Exception:
            pass
    out = make(vehicle)
    if use_cache:
        try:
            CACHE_DIR.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            with open(tmp, "wb") as fh:
                pickle.dump(out, fh)
            os.replace(tmp, path)
        except OSError:
            pass
    return out


def design_schedule(vehicle, params: AutopilotParams, use_cache: bool = True) -> list[GainSet]:
    """All gain sets of a vehicle, from the disk cache when nothing they depend on has changed.

    The sets are designed in still air whatever wind ``vehicle`` flies in: the cache key does not
    hold the wind, and a design trimmed in a flight's 5 m/s wind (transition trim at 2.3 instead
    of 5.2 m/s body speed) was cached for every later flight, calm ones included.
    """
    return _cached(vehicle, params, "", lambda v: [design_gain_set(v, gs, params.rate_hz) for gs in params.gain_sets],
                   use_cache)


def reference_trims(vehicle, params: AutopilotParams, use_cache: bool = True) -> list[tuple]:
    """Level trims ``(airspeed_mps, x, u)`` at the vehicle's ``trim_speeds_mps`` (still air,
    heading north, as the gain sets' trims; cached like :func:`design_schedule`)."""
    from .trim import trim

    def make(v):
        out = []
        for speed in params.trim_speeds_mps:
            tp = trim(v, float(speed), 0.0, 0.0)
            if not tp.success:
                raise RuntimeError(f"{v.params.name}: no reference trim at {speed} m/s: {tp.message}")
            out.append((float(speed), tp.x.copy(), tp.u.copy()))
        return out
    return _cached(vehicle, params, "trims-", make, use_cache) if params.trim_speeds_mps else []
