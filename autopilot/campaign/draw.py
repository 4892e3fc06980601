"""Seeded draws: a run index becomes the concrete inputs of that run.

Run ``i`` of a campaign with master seed ``s`` draws from ``numpy.random.SeedSequence([s, i])``,
spawned into three independent streams: the route (take-off altitude, number of legs, each
leg's distance, bearing and altitude), the disturbances (wind, turbulence, gust) and the
vehicle variations.  Each stream draws its keys in a fixed order and a fixed key draws nothing,
so a run's inputs depend on nothing but (spec, index): not on the other runs, the order they
are flown in or the machine; and changing, say, the number of legs leaves every run's wind
as it was.

The variations become ``--param``-style overrides of the vehicle file (``body.mass_kg=2.73``,
``rotors[0].position_m=[...]``, ``rotors[0].motor_overrides.kv_rpm_per_V=391.2``), applied by
the emulator's own mechanism (:func:`sitl.__main__.apply_overrides`).
"""
from __future__ import annotations

import copy
import functools
import json
import math
from dataclasses import dataclass

import numpy as np

from sitl.physics.params import PARAMS_DIR, load_toml, resolve

from autopilot.campaign.spec import CampaignSpec, Dist, vehicle_path

__all__ = ["Leg", "RunInputs", "draw_run", "input_columns", "vehicle_file"]


@dataclass(frozen=True)
class Leg:
    """One leg of a run: ``takeoff`` (climb from the ground), ``goto`` or ``land`` (vertical descent
    below the previous target), from ``start`` to ``target`` (local NED, m; home on the ground at
    the start's north/east)."""
    kind: str
    start: tuple
    target: tuple

    @property
    def distance_m(self) -> float:
        """Horizontal distance, m."""
        return math.hypot(self.target[0] - self.start[0], self.target[1] - self.start[1])

    @property
    def bearing_deg(self) -> float:
        """Bearing of the target from the start, deg clockwise from north in [0, 360)."""
        if self.distance_m == 0.0:
            return 0.0
        return math.degrees(math.atan2(self.target[1] - self.start[1], self.target[0] - self.start[0])) % 360.0

    @property
    def climb_m(self) -> float:
        """Altitude change, m (positive up)."""
        return -(self.target[2] - self.start[2])

    @property
    def straight_m(self) -> float:
        """Straight-line (3-D) distance, m."""
        return math.dist(self.start, self.target)


@dataclass(frozen=True)
class RunInputs:
    """Everything a run flies with, drawn from its index."""
    run: int
    on_ground: bool
    start_ned: tuple
    legs: tuple
    wind: dict               #: a :class:`sitl.physics.wind.WindParams` table
    overrides: tuple         #: (dotted key, TOML value text) pairs for the vehicle file
    initial_soc: float
    columns: dict            #: the drawn inputs, flat, as the run table's columns

    @property
    def gotos(self) -> list:
        return [leg for leg in self.legs if leg.kind == "goto"]


# ---------------------------------------------------------------- the vehicle file
@functools.lru_cache(maxsize=8)
def _vehicle_file(path: str):
    data = load_toml(path)
    motors = []
    from sitl.physics.motor import load_motor
    for rot in data.get("rotors", []):
        mp = load_motor(resolve(rot["motor"], PARAMS_DIR / "motors"))
        ov = rot.get("motor_overrides") or {}
        motors.append((float(ov.get("kv_rpm_per_V", mp.kv_rpm_per_V)), float(ov.get("resistance_ohm", mp.resistance_ohm))))
    return data, tuple(motors)


def vehicle_file(spec: CampaignSpec) -> tuple[dict, tuple]:
    """The vehicle file of ``spec`` as parsed TOML (a copy) and each rotor's nominal (Kv, R)."""
    data, motors = _vehicle_file(str(vehicle_path(spec)))
    return copy.deepcopy(data), motors


def _rotor_names(data) -> list[str]:
    return [str(r.get("name", f"rotor{i}")) for i, r in enumerate(data.get("rotors", []))]


def _toml(v) -> str:
    """A TOML value literal (the ``--param`` value syntax)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


# ---------------------------------------------------------------- columns
def _param_kind(d: Dist) -> str:
    if not d.is_fixed:
        return "int" if d.kind == "integers" or (d.kind == "choice" and all(isinstance(v, int) for v in d.values)) \
            else "float"
    v = d.value
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int):
        return "int"
    if isinstance(v, float):
        return "float"
    return "str"


def input_columns(spec: CampaignSpec) -> list[tuple[str, str]]:
    """The drawn-input columns of the run table, in order, with their kind (``int``, ``float``,
    ``str``, ``bool``): the same for every run of a spec, whatever it draws."""
    data, _ = _vehicle_file(str(vehicle_path(spec)))
    cols = [("run", "int"), ("master_seed", "int"), ("takeoff_altitude_m", "float"), ("n_legs", "int"),
            ("wind_speed_mps", "float"), ("wind_from_deg", "float"), ("wind_down_mps", "float"),
            ("turbulence", "str"), ("turbulence_sigma_mps", "float"), ("turbulence_seed", "int"),
            ("gust_amplitude_mps", "float"), ("gust_from_deg", "float"), ("gust_down_mps", "float"),
            ("gust_start_s", "float"), ("gust_duration_s", "float"),
            ("mass_scale", "float"), ("inertia_scale", "float"),
            ("cg_offset_x_m", "float"), ("cg_offset_y_m", "float"), ("cg_offset_z_m", "float")]
    if spec.variations.per_rotor:
        names = _rotor_names(data)
        cols += [(f"motor_kv_scale_{n}", "float") for n in names]
        cols += [(f"motor_resistance_scale_{n}", "float") for n in names]
    else:
        cols += [("motor_kv_scale", "float"), ("motor_resistance_scale", "float")]
    cols += [("battery_capacity_scale", "float"), ("initial_soc", "float")]
    cols += [(f"param.{k}", _param_kind(d)) for k, d in spec.variations.param]
    return cols


# ---------------------------------------------------------------- the draw
def _air_from(speed: float, from_deg: float, down: float) -> list:
    """The air's velocity (NED) of a wind of ``speed`` blowing from ``from_deg``, plus ``down``."""
    b = math.radians(from_deg)
    return [-speed * math.cos(b), -speed * math.sin(b), float(down)]


def _draw_route(spec: CampaignSpec, rng, cols: dict):
    sc = spec.scenario
    n0, e0, d0 = sc.start_ned
    legs = []
    if sc.on_ground:
        alt = float(sc.takeoff_altitude_m.draw(rng))
        cols["takeoff_altitude_m"] = alt
        legs.append(Leg("takeoff", (n0, e0, 0.0), (n0, e0, -alt)))
        pos = (n0, e0, -alt)
    else:
        cols["takeoff_altitude_m"] = None
        pos = (n0, e0, d0)
    if sc.targets:
        for t in sc.targets:
            t = tuple(float(a) for a in t)
            legs.append(Leg("goto", pos, t))
            pos = t
    else:
        g = sc.legs
        lo, hi = g.altitude_band_m
        for _ in range(int(g.count.draw(rng))):
            d = float(g.distance_m.draw(rng))
            b = math.radians(float(g.bearing_deg.draw(rng)))
            alt0 = -pos[2]
            if g.climb_m is not None:
                alt = alt0 + float(g.climb_m.draw(rng))
            elif g.altitude_m is not None:
                alt = float(g.altitude_m.draw(rng))
                if g.max_climb_m is not None:
                    alt = min(max(alt, alt0 - g.max_climb_m), alt0 + g.max_climb_m)
            else:
                alt = alt0
            alt = min(max(alt, lo), hi)
            t = (pos[0] + d * math.cos(b), pos[1] + d * math.sin(b), -alt)
            legs.append(Leg("goto", pos, t))
            pos = t
    cols["n_legs"] = sum(1 for leg in legs if leg.kind == "goto")
    if sc.land:
        legs.append(Leg("land", pos, (pos[0], pos[1], 0.0)))
    return tuple(legs)


def _draw_wind(spec: CampaignSpec, rng, cols: dict) -> dict:
    d = spec.disturbances
    speed = float(d.wind_speed_mps.draw(rng))
    frm = float(d.wind_from_deg.draw(rng))
    down = float(d.wind_down_mps.draw(rng))
    level = str(d.turbulence.draw(rng))
    sigma = None if d.turbulence_sigma_mps is None else float(d.turbulence_sigma_mps.draw(rng))
    seed = int(d.turbulence_seed.draw(rng))
    g_amp = float(d.gust_amplitude_mps.draw(rng))
    g_from = float(d.gust_from_deg.draw(rng))
    g_down = float(d.gust_down_mps.draw(rng))
    g_start = float(d.gust_start_s.draw(rng))
    g_dur = float(d.gust_duration_s.draw(rng))
    cols.update(wind_speed_mps=speed, wind_from_deg=frm, wind_down_mps=down, turbulence=level,
                turbulence_sigma_mps=sigma, turbulence_seed=seed, gust_amplitude_mps=g_amp, gust_from_deg=g_from,
                gust_down_mps=g_down, gust_start_s=g_start, gust_duration_s=g_dur)
    table = {"steady_ned_mps": _air_from(speed, frm, down), "turbulence": level, "seed": seed,
             "turbulence_altitude_m": d.turbulence_altitude_m, "airspeed_mps": d.turbulence_airspeed_mps,
             "gust_start_s": g_start, "gust_duration_s": g_dur,
             "gust_amplitude_ned_mps": _air_from(g_amp, g_from, g_down), "gust_shape": d.gust_shape}
    if sigma is not None:
        table["sigma_mps"] = sigma
    return table


def _shifted(points, off):
    return [[float(p[0]) - off[0], float(p[1]) - off[1], float(p[2]) - off[2]] for p in points]


def _draw_variations(spec: CampaignSpec, rng, cols: dict):
    v = spec.variations
    data, motors = _vehicle_file(str(vehicle_path(spec)))
    names = _rotor_names(data)
    mass = float(v.mass_scale.draw(rng))
    inertia = float(v.inertia_scale.draw(rng))
    cg = [float(c.draw(rng)) for c in v.cg_offset_m]
    if v.per_rotor:
        kv = [float(v.motor_kv_scale.draw(rng)) for _ in names]
        res = [float(v.motor_resistance_scale.draw(rng)) for _ in names]
    else:
        kv = [float(v.motor_kv_scale.draw(rng))] * len(names)
        res = [float(v.motor_resistance_scale.draw(rng))] * len(names)
    cap = float(v.battery_capacity_scale.draw(rng))
    soc = float(v.initial_soc.draw(rng))
    params = [(k, d.draw(rng)) for k, d in v.param]
    cols.update(mass_scale=mass, inertia_scale=inertia, cg_offset_x_m=cg[0], cg_offset_y_m=cg[1], cg_offset_z_m=cg[2])
    if v.per_rotor:
        cols.update({f"motor_kv_scale_{n}": s for n, s in zip(names, kv)})
        cols.update({f"motor_resistance_scale_{n}": s for n, s in zip(names, res)})
    else:
        cols.update(motor_kv_scale=kv[0] if kv else 1.0, motor_resistance_scale=res[0] if res else 1.0)
    cols.update(battery_capacity_scale=cap, initial_soc=soc)
    for k, val in params:
        cols[f"param.{k}"] = val if isinstance(val, (bool, int, float, str)) else _toml(val)

    ov = []
    if mass != 1.0:
        ov.append(("body.mass_kg", _toml(float(data["body"]["mass_kg"]) * mass)))
    if inertia != 1.0:
        ov.append(("body.inertia_kgm2", _toml([[float(a) * inertia for a in row] for row in data["body"]["inertia_kgm2"]])))
    if any(cg):
        for i, rot in enumerate(data.get("rotors", [])):
            ov.append((f"rotors[{i}].position_m", _toml(_shifted([rot["position_m"]], cg)[0])))
        for i, strip in enumerate(data.get("strips", [])):
            ov.append((f"strips[{i}].position_m", _toml(_shifted([strip["position_m"]], cg)[0])))
        if "body_drag" in data and "centre_m" in data["body_drag"]:
            ov.append(("body_drag.centre_m", _toml(_shifted([data["body_drag"]["centre_m"]], cg)[0])))
        gr = data.get("ground", {})
        for key in ("gear_points_m", "structure_points_m"):
            if gr.get(key):
                ov.append((f"ground.{key}", _toml(_shifted(gr[key], cg))))
    for i, ((kv0, r0), ks, rs) in enumerate(zip(motors, kv, res)):
        if ks != 1.0:
            ov.append((f"rotors[{i}].motor_overrides.kv_rpm_per_V", _toml(kv0 * ks)))
        if rs != 1.0:
            ov.append((f"rotors[{i}].motor_overrides.resistance_ohm", _toml(r0 * rs)))
    if cap != 1.0:
        ov.append(("battery.capacity_Ah", _toml(float(data["battery"]["capacity_Ah"]) * cap)))
    ov += [(k, _toml(val)) for k, val in params]
    return tuple(ov), soc


def draw_run(spec: CampaignSpec, index: int) -> RunInputs:
    """The inputs of run ``index`` (a pure function of the spec, the vehicle file and the index)."""
    index = int(index)
    route, dist, var = (np.random.default_rng(s) for s in np.random.SeedSequence([spec.seed, index]).spawn(3))
    cols: dict = {"run": index, "master_seed": spec.seed}
    legs = _draw_route(spec, route, cols)
    wind = _draw_wind(spec, dist, cols)
    overrides, soc = _draw_variations(spec, var, cols)
    order = [c for c, _ in input_columns(spec)]
    return RunInputs(index, spec.scenario.on_ground, spec.scenario.start_ned, legs, wind, overrides, soc,
                     {c: cols.get(c) for c in order})
