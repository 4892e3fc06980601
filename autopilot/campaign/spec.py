"""Campaign specs: a TOML file validated into frozen dataclasses.

A spec names the vehicle, the number of runs, the master seed and the flight-time limit, and
holds the tables ``[scenario]`` (with ``[scenario.legs]`` for random legs), ``[disturbances]``,
``[variations]`` (with ``[variations.param]``), ``[faults]`` (fly on the state estimator, with a
schedule of sensor faults), ``[envelope]`` and ``[output]``;
``docs/campaigns.md`` is the reference of every key.  Anything missing, unknown, mistyped or
out of range is refused with one line naming the file and the key, as the vehicle files are
(:func:`sitl.physics.params.build`), e.g.::

    error: spec.toml: variations.mass_scale.low: expected a clip bound >= 0.2 ..., got ...

Quantities that vary from run to run are *distributions* (:class:`Dist`): a bare value is
fixed, or a table::

    {dist = "uniform", low = 0.0, high = 6.0}
    {dist = "normal", mean = 1.0, std = 0.05, low = 0.9, high = 1.1}   # low/high clip (optional)
    {dist = "choice", values = ["none", "light", "moderate"]}
    {dist = "integers", low = 1, high = 5}                             # inclusive, integer keys

Every distributed key declares the values it may take (its support); a distribution reaching
outside it (an unclipped normal on a bounded key, say) is refused when the spec is read.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl.physics.params import PARAMS_DIR, ParamError, build, in_range, load_toml, nonnegative, positive, resolve_vehicle
from sitl.physics.wind import WindParams

__all__ = ["Dist", "Support", "CampaignSpec", "Scenario", "RandomLegs", "Disturbances", "Variations",
           "Faults", "FaultEvent", "Envelope", "Output", "load_spec", "parse_spec", "fingerprint", "spec_as_dict",
           "CAMPAIGNS_DIR"]

#: the example specs shipped with the project
CAMPAIGNS_DIR = PARAMS_DIR / "campaigns"

DIST_KINDS = ("uniform", "normal", "choice", "integers")
TURBULENCE_LEVELS = ("none", "light", "moderate", "severe")


# ---------------------------------------------------------------- distributions
@dataclass(frozen=True)
class Dist:
    """A quantity drawn once per run: ``fixed`` (no draw), ``uniform``, ``normal`` (clipped to
    ``low``/``high`` when given), ``choice``, ``integers`` (inclusive), or ``run`` (an integer seed
    drawn from the run's own stream)."""
    kind: str
    value: Any = None
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    values: tuple = ()

    @staticmethod
    def fix(value) -> "Dist":
        return Dist("fixed", value)

    @property
    def is_fixed(self) -> bool:
        return self.kind == "fixed"

    def draw(self, rng):
        """One value from ``rng`` (a :class:`numpy.random.Generator`); a fixed value draws nothing."""
        k = self.kind
        if k == "fixed":
            return self.value
        if k == "uniform":
            return float(rng.uniform(self.low, self.high))
        if k == "normal":
            v = float(rng.normal(self.mean, self.std))
            if self.low is not None and v < self.low:
                v = float(self.low)
            if self.high is not None and v > self.high:
                v = float(self.high)
            return v
        if k == "choice":
            return self.values[int(rng.integers(len(self.values)))]
        if k == "integers":
            return int(rng.integers(int(self.low), int(self.high) + 1))
        if k == "run":
            return int(rng.integers(0, 2 ** 31 - 1))
        raise ValueError(k)        # programming error

    def describe(self) -> str:
        """Short text, e.g. ``uniform(0, 6)``."""
        k = self.kind
        if k == "fixed":
            if isinstance(self.value, float):
                return f"{self.value:g}"
            return repr(self.value) if isinstance(self.value, str) else str(self.value)
        if k in ("uniform", "integers"):
            return f"{k}({self.low:g}, {self.high:g})"
        if k == "normal":
            clip = "" if self.low is None and self.high is None else \
                f" clipped to [{'-inf' if self.low is None else f'{self.low:g}'}, " \
                f"{'inf' if self.high is None else f'{self.high:g}'}]"
            return f"normal({self.mean:g}, {self.std:g}){clip}"
        if k == "choice":
            return "choice(" + ", ".join(repr(v) if isinstance(v, str) else f"{v:g}" for v in self.values) + ")"
        return "per-run seed"


@dataclass(frozen=True)
class Support:
    """The values a distributed key may take: numbers in ``[lo, hi]`` (integers if ``integer``),
    or one of ``words``; ``run`` also allows the word ``"run"`` (a seed drawn per run)."""
    lo: float = -math.inf
    hi: float = math.inf
    integer: bool = False
    words: tuple | None = None
    run: bool = False

    def text(self) -> str:
        if self.words is not None:
            return "one of " + ", ".join(repr(w) for w in self.words)
        kind = "an integer" if self.integer else "a number"
        if math.isinf(self.lo) and math.isinf(self.hi):
            return kind
        return f"{kind} in [{self.lo:g}, {self.hi:g}]"


_EXAMPLE = '{dist = "uniform", low = ..., high = ...}'


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(v, source, key, sup: Support, what="a number"):
    if not _is_number(v):
        raise ParamError(source, key, what if not sup.integer else "an integer", v)
    if sup.integer and not isinstance(v, int):
        raise ParamError(source, key, "an integer", v)
    if not math.isfinite(v):
        raise ParamError(source, key, "a finite number", v)
    if not sup.lo <= v <= sup.hi:
        raise ParamError(source, key, sup.text(), v)
    return int(v) if sup.integer else float(v)


def parse_dist(raw, sup: Support, source: str, key: str) -> Dist:
    """A distribution from its TOML value (bare value or ``{dist = ...}`` table), checked against ``sup``."""
    if sup.run and raw == "run":
        return Dist("run")
    if sup.words is not None:
        if isinstance(raw, str):
            if raw not in sup.words:
                raise ParamError(source, key, sup.text(), raw)
            return Dist.fix(raw)
        if isinstance(raw, dict) and raw.get("dist") == "choice":
            _only(raw, ("dist", "values"), source, key)
            vals = raw.get("values")
            if not isinstance(vals, list) or not vals:
                raise ParamError(source, f"{key}.values", "a non-empty list", vals)
            for i, v in enumerate(vals):
                if v not in sup.words:
                    raise ParamError(source, f"{key}.values[{i}]", sup.text(), v)
            return Dist("choice", values=tuple(vals))
        raise ParamError(source, key, f"{sup.text()} or {{dist = \"choice\", values = [...]}}", raw)
    if _is_number(raw):
        return Dist.fix(_number(raw, source, key, sup))
    if not isinstance(raw, dict):
        what = f"{sup.text()} or a distribution table such as {_EXAMPLE}"
        if sup.run:
            what = f"\"run\", {what}"
        raise ParamError(source, key, what, raw)
    kind = raw.get("dist")
    if kind not in DIST_KINDS:
        raise ParamError(source, f"{key}.dist", "one of " + ", ".join(repr(k) for k in DIST_KINDS), kind)
    if sup.integer and kind in ("uniform", "normal"):
        raise ParamError(source, f"{key}.dist", "'integers' or 'choice' (an integer key)", kind)
    if not sup.integer and kind == "integers":
        raise ParamError(source, f"{key}.dist", "'uniform', 'normal' or 'choice' (a real-valued key)", kind)
    free = Support(integer=sup.integer)
    if kind in ("uniform", "integers"):
        _only(raw, ("dist", "low", "high"), source, key)
        lo, hi = (_number(_need(raw, k, source, key), source, f"{key}.{k}", free) for k in ("low", "high"))
        if hi < lo:
            raise ParamError(source, f"{key}.high", f"a value >= low ({lo:g})", raw["high"])
        for k, v in (("low", lo), ("high", hi)):
            if not sup.lo <= v <= sup.hi:
                raise ParamError(source, f"{key}.{k}", f"{sup.text()} (the values of {key})", raw[k])
        return Dist(kind, low=lo, high=hi)
    if kind == "normal":
        _only(raw, ("dist", "mean", "std", "low", "high"), source, key)
        mean = _number(_need(raw, "mean", source, key), source, f"{key}.mean", free)
        std = _number(_need(raw, "std", source, key), source, f"{key}.std", Support(lo=0.0))
        lo = _number(raw["low"], source, f"{key}.low", free) if "low" in raw else None
        hi = _number(raw["high"], source, f"{key}.high", free) if "high" in raw else None
        if lo is not None and hi is not None and hi < lo:
            raise ParamError(source, f"{key}.high", f"a value >= low ({lo:g})", raw["high"])
        for k, v, bound in (("low", lo, sup.lo), ("high", hi, sup.hi)):
            if math.isinf(bound):
                if v is not None and not sup.lo <= v <= sup.hi:
                    raise ParamError(source, f"{key}.{k}", f"{sup.text()} (the values of {key})", raw[k])
                continue
            if v is None:
                raise ParamError(source, f"{key}.{k}", f"a clip bound (a normal distribution is unbounded and "
                                                       f"{key} takes {sup.text()})")
            if not sup.lo <= v <= sup.hi:
                raise ParamError(source, f"{key}.{k}", f"{sup.text()} (the values of {key})", raw[k])
        return Dist("normal", low=lo, high=hi, mean=mean, std=std)
    _only(raw, ("dist", "values"), source, key)
    vals = raw.get("values")
    if not isinstance(vals, list) or not vals:
        raise ParamError(source, f"{key}.values", "a non-empty list of values", vals)
    return Dist("choice", values=tuple(_number(v, source, f"{key}.values[{i}]", sup) for i, v in enumerate(vals)))


def _need(raw, k, source, key):
    if k not in raw:
        raise ParamError(source, f"{key}.{k}", "this key to be present")
    return raw[k]


def _only(raw, keys, source, key):
    for k in raw:
        if k not in keys:
            raise ParamError(source, f"{key}.{k}", f"no such key (known keys: {', '.join(keys)})")


def dist_field(default, lo=-math.inf, hi=math.inf, integer=False, words=None, run=False, doc=""):
    """A dataclass field holding a :class:`Dist` (its TOML value parsed by :func:`parse_dist`)."""
    sup = Support(lo, hi, integer, tuple(words) if words else None, run)
    d = None if default is None else (Dist("run") if default == "run" and run else Dist.fix(default))
    return field(default=d, metadata={"dist": sup, "doc": doc})


def _vec3(v):
    return None if len(v) == 3 else "a list of 3 numbers"


# ---------------------------------------------------------------- the tables
@dataclass(frozen=True)
class RandomLegs:
    """``[scenario.legs]``: chained gotos drawn per run.

    Each leg goes ``distance_m`` horizontally at ``bearing_deg`` (from north, clockwise) from the
    previous target; its altitude above home is the previous one plus ``climb_m``, or is drawn
    from ``altitude_m`` with the change clipped to +-``max_climb_m``; either way it is clipped to
    ``altitude_band_m``.  Neither ``climb_m`` nor ``altitude_m``: level legs.
    """
    count: Any = dist_field(1, lo=1, hi=10000, integer=True)
    distance_m: Any = dist_field(100.0, lo=0.0, hi=1e5)
    bearing_deg: Any = dist_field(0.0)
    climb_m: Any = dist_field(None, lo=-1000.0, hi=1000.0)
    altitude_m: Any = dist_field(None, lo=0.0, hi=10000.0)
    max_climb_m: float | None = field(default=None, metadata={"check": nonnegative})
    altitude_band_m: tuple[float, float] = field(default=(10.0, 120.0), metadata={"check": nonnegative})

    def validate(self):
        if self.climb_m is not None and self.altitude_m is not None:
            return ("altitude_m", "either climb_m or altitude_m, not both")
        if self.max_climb_m is not None and self.altitude_m is None:
            return ("max_climb_m", "altitude_m as well (max_climb_m limits its change)")
        if self.altitude_band_m[1] < self.altitude_band_m[0]:
            return ("altitude_band_m", "[lowest, highest] altitude above home, lowest <= highest")
        return None


def _start_check(v):
    if v == "ground":
        return None
    if isinstance(v, list) and len(v) == 3 and all(_is_number(a) and math.isfinite(a) for a in v):
        return None if v[2] < 0 else "a start above the ground (D < 0) or \"ground\""
    return "\"ground\" or a hover position [N, E, D] in metres"


@dataclass(frozen=True)
class Scenario:
    """``[scenario]``: where the flight starts and which legs it flies."""
    start: Any = field(default="ground", metadata={"check": _start_check})
    takeoff_altitude_m: Any = dist_field(30.0, lo=1.0, hi=500.0)
    hold_after_takeoff_s: float = field(default=0.0, metadata={"check": nonnegative})
    targets: tuple[tuple[float, float, float], ...] = ()
    legs: RandomLegs | None = None
    land: bool = False
    arrival_radius_m: float = field(default=1.0, metadata={"check": positive})
    settle_s: float = field(default=3.0, metadata={"check": nonnegative})
    leg_time_limit_s: float = field(default=120.0, metadata={"check": positive})
    leg_time_limit_per_m_s: float = field(default=0.0, metadata={"check": nonnegative})

    def validate(self):
        if bool(self.targets) == (self.legs is not None):
            return ("targets", "either targets (a fixed route) or a [scenario.legs] table (random legs), "
                               "exactly one of them")
        for i, t in enumerate(self.targets):
            if t[2] >= 0:
                return (f"targets[{i}]", "a target above the ground (D < 0)")
        return None

    @property
    def on_ground(self) -> bool:
        return self.start == "ground"

    @property
    def start_ned(self) -> tuple[float, float, float]:
        """The start position; from the ground, the origin (home)."""
        return (0.0, 0.0, 0.0) if self.on_ground else tuple(float(a) for a in self.start)


#: the bounds of the flown wind (:class:`sitl.physics.wind.WindParams`), so that a valid spec draws valid winds
_WIND = WindParams.BOUNDS


@dataclass(frozen=True)
class Disturbances:
    """``[disturbances]``: steady wind, Dryden turbulence and a 1-cos gust (:mod:`sitl.physics.wind`)."""
    wind_speed_mps: Any = dist_field(0.0, lo=0.0, hi=_WIND["steady_ned_mps"][1])
    wind_from_deg: Any = dist_field(0.0)
    wind_down_mps: Any = dist_field(0.0, lo=-20.0, hi=20.0)
    turbulence: Any = dist_field("none", words=TURBULENCE_LEVELS)
    turbulence_sigma_mps: Any = dist_field(None, lo=0.0, hi=_WIND["sigma_mps"][1])
    turbulence_seed: Any = dist_field("run", lo=0, hi=2 ** 31 - 1, integer=True, run=True)
    turbulence_altitude_m: float = field(default=20.0, metadata={"check": in_range(*_WIND["turbulence_altitude_m"])})
    turbulence_airspeed_mps: float = field(default=13.0, metadata={"check": in_range(*_WIND["airspeed_mps"])})
    gust_amplitude_mps: Any = dist_field(0.0, lo=0.0, hi=_WIND["gust_amplitude_ned_mps"][1])
    gust_from_deg: Any = dist_field(0.0)
    gust_down_mps: Any = dist_field(0.0, lo=_WIND["gust_amplitude_ned_mps"][0], hi=_WIND["gust_amplitude_ned_mps"][1])
    gust_start_s: Any = dist_field(10.0, lo=0.0, hi=_WIND["gust_start_s"][1])
    gust_duration_s: Any = dist_field(3.0, lo=_WIND["gust_duration_s"][0], hi=_WIND["gust_duration_s"][1])
    gust_shape: str = "full"

    def validate(self):
        if self.gust_shape not in ("full", "ramp"):
            return ("gust_shape", "'full' or 'ramp'")
        if self.turbulence_sigma_mps is not None and self.turbulence != Dist.fix("none"):
            return ("turbulence_sigma_mps", "either turbulence (a level) or turbulence_sigma_mps, not both")
        return None


@dataclass(frozen=True)
class Variations:
    """``[variations]``: the plant flown differs from the vehicle file (the autopilot does not know).

    The CG offset moves the centre of gravity by ``cg_offset_m`` (body axes): every airframe point
    (rotors, wing strips, body drag centre, contact points) moves by minus it; the inertia about
    the CG is kept (scaled by ``inertia_scale``).  ``param`` sets any vehicle-file key by its dotted
    name, as ``python -m sitl --param KEY=VALUE`` does (values may be distributions), applied last.
    """
    mass_scale: Any = dist_field(1.0, lo=0.2, hi=5.0)
    inertia_scale: Any = dist_field(1.0, lo=0.2, hi=5.0)
    cg_offset_m: Any = field(default=(Dist.fix(0.0),) * 3, metadata={"dist3": Support(-1.0, 1.0)})
    motor_kv_scale: Any = dist_field(1.0, lo=0.5, hi=2.0)
    motor_resistance_scale: Any = dist_field(1.0, lo=0.1, hi=10.0)
    per_rotor: bool = False
    battery_capacity_scale: Any = dist_field(1.0, lo=0.1, hi=10.0)
    initial_soc: Any = dist_field(1.0, lo=0.0, hi=1.0)
    param: Any = field(default=(), metadata={"params": True})


@dataclass(frozen=True)
class FaultEvent:
    """One entry of ``[faults].schedule``: set the simulation parameter ``param`` (ArduPilot's SIM_*
    names, docs/sensors.md) to ``value`` ``at_s`` seconds after the run starts flying on the estimate."""
    at_s: float
    param: str
    value: float


@dataclass(frozen=True)
class Faults:
    """``[faults]``: the run flies on the state estimator of the modelled sensors (as
    ``autopilot.fly(..., estimator=True)``: it holds on the truth until the filter has converged,
    then the legs start) and ``schedule`` sets sensor faults by their SIM_* parameters, each
    ``{at_s, param, value}``, at times counted from then. ``sensor_seed``: the sensors' seed (default:
    the vehicle file's ``sensors.seed``). ``gps_time_to_fix_s``: the receiver's time to its first
    fix (default: the vehicle file's, a cold start); a hot start's second or so keeps the vehicle
    from waiting parked in the run's wind."""
    schedule: Any = field(default=(), metadata={"faults": True})
    sensor_seed: int | None = field(default=None, metadata={"check": in_range(0, 2 ** 31 - 1)})
    gps_time_to_fix_s: float | None = field(default=None, metadata={"check": in_range(0.0, 3600.0)})


@dataclass(frozen=True)
class Envelope:
    """``[envelope]``: the per-leg criteria of a goto (see :mod:`.metrics`)."""
    max_overshoot_m: float = field(default=15.0, metadata={"check": nonnegative})
    max_altitude_loss_m: float = field(default=5.0, metadata={"check": nonnegative})
    min_height_m: float = field(default=8.0, metadata={"check": nonnegative})
    cruise_speed_mps: float = field(default=13.0, metadata={"check": positive})
    transition_allowance_s: float = field(default=20.0, metadata={"check": nonnegative})
    climb_rate_mps: float = field(default=2.0, metadata={"check": nonnegative})
    time_factor: float = field(default=1.5, metadata={"check": positive})


@dataclass(frozen=True)
class Output:
    """``[output]``: what is recorded and drawn besides the tables."""
    track_hz: float = field(default=1.0, metadata={"check": in_range(0.01, 100.0)})
    worst_runs: int = field(default=10, metadata={"check": in_range(0, 1000)})
    replay_worst: int = field(default=3, metadata={"check": in_range(0, 20)})
    overlay_runs: int = field(default=100, metadata={"check": in_range(0, 10000)})


@dataclass(frozen=True)
class CampaignSpec:
    """A whole campaign (the spec file's top level)."""
    vehicle: str
    runs: int = field(metadata={"check": in_range(1, 10_000_000)})
    seed: int = field(metadata={"check": in_range(0, 2 ** 63 - 1)})
    time_limit_s: float = field(metadata={"check": in_range(1.0, 1e6)})
    scenario: Scenario
    description: str = ""
    disturbances: Disturbances = Disturbances()
    variations: Variations = Variations()
    #: None: the runs fly on the truth (no sensors, no estimator)
    faults: Faults | None = None
    envelope: Envelope = Envelope()
    output: Output = Output()
    #: values replacing keys of the vehicle file's ``[autopilot]`` table, for every run
    autopilot: dict | None = None


# ---------------------------------------------------------------- reading
def _prepare(cls, data, source: str, prefix: str):
    """Parse the distribution keys of ``data`` (a table for ``cls``) in place, recursing into
    sub-tables; :func:`sitl.physics.params.build` checks everything else."""
    if not isinstance(data, dict):
        return data
    data = dict(data)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        key = f"{prefix}.{f.name}" if prefix else f.name
        raw = data[f.name]
        if "dist" in f.metadata:
            data[f.name] = parse_dist(raw, f.metadata["dist"], source, key)
        elif "dist3" in f.metadata:
            if not isinstance(raw, list) or len(raw) != 3:
                raise ParamError(source, key, "a list of 3 numbers or distributions [x, y, z]", raw)
            data[f.name] = tuple(parse_dist(v, f.metadata["dist3"], source, f"{key}[{i}]") for i, v in enumerate(raw))
        elif "params" in f.metadata:
            data[f.name] = _parse_params(raw, source, key)
        elif "faults" in f.metadata:
            data[f.name] = _parse_schedule(raw, source, key)
        else:
            tp = hints[f.name]
            inner = [a for a in typing.get_args(tp) if a is not type(None)] if typing.get_args(tp) else [tp]
            if inner and dataclasses.is_dataclass(inner[0]) and isinstance(raw, dict):
                data[f.name] = _prepare(inner[0], raw, source, key)
    return data


def _parse_params(raw, source, key):
    from sitl.__main__ import _parse_key
    if not isinstance(raw, dict):
        raise ParamError(source, key, "a table of vehicle-file keys, e.g. {\"ground.crash_speed_mps\" = 4.0}", raw)
    out = []
    for k, v in raw.items():
        try:
            _parse_key(k)
        except ValueError:
            raise ParamError(source, f"{key}.{k}", "a dotted vehicle-file key such as body.mass_kg or "
                                                   "rotors[0].spin (quote it: \"rotors[0].spin\" = -1)") from None
        if isinstance(v, dict) and "dist" in v:
            out.append((k, parse_dist(v, Support(), source, f"{key}.{k}")))
        elif isinstance(v, dict):
            raise ParamError(source, f"{key}.{k}", "a value or a distribution table (a nested table here is a "
                                                   "dotted key written unquoted: quote it)", v)
        else:
            out.append((k, Dist.fix(v)))
    return tuple(out)


def _parse_schedule(raw, source, key):
    """``[faults].schedule``: a list of ``{at_s, param, value}`` tables, each checked now (the
    parameter's name and range as PARAM_SET checks them), sorted by time (stable)."""
    from autopilot.parameters import SIM_BY_NAME, ParamRefused, check_value
    if not isinstance(raw, list):
        raise ParamError(source, key, "a list of {at_s = S, param = \"SIM_...\", value = V} tables", raw)
    out = []
    for i, ev in enumerate(raw):
        k = f"{key}[{i}]"
        if not isinstance(ev, dict):
            raise ParamError(source, k, "a table {at_s = S, param = \"SIM_...\", value = V}", ev)
        _only(ev, ("at_s", "param", "value"), source, k)
        for name in ("at_s", "param", "value"):
            _need(ev, name, source, k)
        at = ev["at_s"]
        if not _is_number(at) or not math.isfinite(at) or not 0.0 <= at <= 1e6:
            raise ParamError(source, f"{k}.at_s", "a time in seconds, 0 .. 1e6", at)
        name = ev["param"]
        if not isinstance(name, str) or name not in SIM_BY_NAME:
            raise ParamError(source, f"{k}.param", "a simulation parameter: " + ", ".join(sorted(SIM_BY_NAME)), name)
        value = ev["value"]
        if not _is_number(value):
            raise ParamError(source, f"{k}.value", "a number", value)
        try:
            _, v = check_value(name, value)
        except ParamRefused as exc:
            raise ParamError(source, f"{k}.value", f"a valid value ({exc})", value) from None
        out.append(FaultEvent(float(at), name, float(v)))
    return tuple(sorted(out, key=lambda e: e.at_s))


def _vehicle_ref(name: str, base: Path | None) -> tuple[str, Path]:
    """The vehicle as the workers resolve it (a file under ``params/`` by its path there, so any
    install finds it; any other file by its absolute path) and the file itself."""
    path = None
    if base is not None and "\x00" not in name and Path(name).name not in ("", ".", ".."):
        for cand in (base / name, (base / name).with_suffix(".toml")):
            if cand.is_file():
                path = cand.resolve()
                break
    if path is None:
        path = resolve_vehicle(name).resolve()
    try:
        rel = path.relative_to(PARAMS_DIR.resolve())
        return str(rel), path
    except ValueError:
        return str(path), path


def parse_spec(data: dict, source: str, base: Path | None = None) -> CampaignSpec:
    """Validate a parsed spec table (``source`` names it in errors; a vehicle path is looked up
    relative to ``base`` too)."""
    spec = build(CampaignSpec, _prepare(CampaignSpec, data, source, ""), source)
    try:
        ref, _ = _vehicle_ref(spec.vehicle, base)
    except ParamError as exc:
        raise ParamError(source, "vehicle", exc.expected, spec.vehicle) from None
    spec = dataclasses.replace(spec, vehicle=ref)
    if spec.autopilot:
        autopilot_params_of(spec, source)          # the keys and values are checked now, not in a run
    return spec


def autopilot_params_of(spec: CampaignSpec, source: str | None = None):
    """The autopilot's parameters for a spec: the vehicle file's ``[autopilot]`` table with the
    spec's ``[autopilot]`` values replacing its keys (:class:`autopilot.config.AutopilotParams`)."""
    from autopilot.config import AutopilotParams
    path = vehicle_path(spec)
    table = dict(load_toml(path).get("autopilot") or {})
    table.update(spec.autopilot or {})
    return build(AutopilotParams, table, source or f"{path} (with the campaign's [autopilot])", "autopilot")


def find_spec(path) -> Path:
    """A spec file as given, or by name among the shipped ones (``params/campaigns/``)."""
    p = Path(path)
    if "\x00" in str(path) or p.name in ("", ".", ".."):
        return p                            # no such file: load_spec names it
    for cand in (p, p.with_suffix(".toml"), CAMPAIGNS_DIR / p, (CAMPAIGNS_DIR / p).with_suffix(".toml")):
        if cand.is_file():
            return cand
    return p


def load_spec(path, runs: int | None = None) -> CampaignSpec:
    """Read and validate a spec file (:class:`sitl.physics.params.ParamError` on anything wrong);
    ``runs`` replaces its run count."""
    p = find_spec(path)
    spec = parse_spec(load_toml(p), str(p), p.parent)
    if runs is not None:
        if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
            raise ParamError("--runs", "runs", "a positive integer", runs)
        spec = dataclasses.replace(spec, runs=runs)
    return spec


# ---------------------------------------------------------------- identity
def _plain(v):
    if isinstance(v, Dist):
        return {k: _plain(x) for k, x in dataclasses.asdict(v).items() if x not in (None, ())}
    if dataclasses.is_dataclass(v):
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    return v


def spec_as_dict(spec: CampaignSpec) -> dict:
    """The validated spec as plain JSON-able data (distributions as tables)."""
    return _plain(spec)


def vehicle_path(spec: CampaignSpec) -> Path:
    """The vehicle file of a validated spec."""
    p = Path(spec.vehicle)
    return p if p.is_absolute() else PARAMS_DIR / p


def fingerprint(spec: CampaignSpec) -> str:
    """A hash of everything that decides the runs' results except their number: the validated
    spec (but its description and the figures' settings) and the vehicle file's content (a
    changed run count resumes; a changed spec does not)."""
    d = spec_as_dict(spec)
    d.pop("runs")
    d.pop("description")
    if d.get("faults") is None:
        d.pop("faults", None)            # (a spec without faults keeps the fingerprint it had)
    elif d["faults"].get("gps_time_to_fix_s") is None:
        d["faults"].pop("gps_time_to_fix_s", None)      # (and one without a time to fix, its own)
    d["output"] = {"track_hz": d["output"]["track_hz"]}     # the rest of [output] changes no table
    h = hashlib.sha256(json.dumps(d, sort_keys=True).encode())
    try:
        h.update(vehicle_path(spec).read_bytes())
    except OSError:
        pass
    return h.hexdigest()[:16]


def spec_differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two :func:`spec_as_dict` results."""
    out = []
    for k in sorted(set(a) | set(b)):
        key = f"{prefix}.{k}" if prefix else k
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict) and not ({"kind"} <= set(va) | set(vb)):
            out += spec_differences(va, vb, key)
        elif va != vb:
            out.append(key)
    return out
