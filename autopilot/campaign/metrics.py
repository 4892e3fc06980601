"""Leg and run verdicts of a flown run.

Per leg (a row of ``legs.parquet``), over the rows from the moment the leg was sent to its end:

``final_error_m``
    distance (3-D) to the target at the leg's end.
``arrival_time_s``
    from sending the leg to the start of the hold that settled it (the last entry within the
    arrival radius); take-off: to the take-off's completion; landing: to the disarm.
``overshoot_m``
    how far the vehicle went past the target: the largest distance beyond the plane through the
    target perpendicular to the leg's horizontal direction (along that direction, 0 if never
    beyond).  A leg shorter than 1 m horizontally measures it along the 3-D direction instead
    (take-off: how far it climbed past the take-off altitude), and a leg shorter than 1 m in
    every direction as the largest distance from the target after first coming within the
    arrival radius.
``altitude_loss_m``
    how far the vehicle went below the lower of the leg's start and target altitudes (0 if never).
``min_height_m``
    lowest height above the ground (flat, at D = 0).
``max_bank_deg``
    largest wing bank: the angle of the wing's span axis (body y, both vehicles) above or below
    the horizon (0 wings level in hover and in cruise, 90 knife edge).
``max_tilt_deg``
    largest tilt from the hover attitude: the angle between the vertical and the body axis that
    points up in the vehicle's hover trim (the tail-sitter's thrust axis, the quadplane's -z);
    so in cruise the tail-sitter shows about 85 deg, the quadplane its pitch and bank.
``energy_Wh``
    battery energy drawn (bus voltage x battery current, integrated at the controller rate).
``time_budget_s``, ``time_ratio``
    the envelope's time to arrive (:func:`time_budget_s`): the horizontal distance at the ground
    speed that ``cruise_speed_mps`` (13 m/s) makes good along the leg in the run's steady wind,
    the climb or descent at ``climb_rate_mps`` (2 m/s), and ``transition_allowance_s`` (2 x 10
    s); ``arrival_time_s`` over it.

and the envelope criteria of a goto (``[envelope]``; ``pass_*`` booleans, ``passed`` their
conjunction; null for legs not flown, and for take-off and landing, whose ``passed`` is their
arrival): ``pass_arrived`` (within the arrival radius and settled), ``pass_overshoot``
(``overshoot_m <= max_overshoot_m``, 15 m), ``pass_altitude_loss`` (``<= max_altitude_loss_m``,
5 m), ``pass_min_height`` (``min_height_m >= min_height_m``, 8 m; take-off and landing excepted),
``pass_time`` (``time_ratio <= time_factor``, 1.5).

Per run (a row of ``runs.parquet``): the drawn inputs, the ``outcome`` (``arrived``: every leg
arrived; ``crashed``; ``timeout``: a leg's or the run's time limit; ``error``: the run raised,
``error`` holds the message), and over the goto legs the final error of the last one flown, the
largest overshoot, altitude loss and time ratio, the lowest height; over the whole flight the
largest bank and tilt, energy, lowest bus voltage and the final state of charge (clamped to
[0, 1] as the plant's; the plant flies on below empty, see ``energy_Wh``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from autopilot.campaign.draw import input_columns
from autopilot.campaign.spec import CampaignSpec

__all__ = ["RunResult", "evaluate", "run_columns", "LEG_COLUMNS", "TRACK_COLUMNS", "OUTCOMES", "CRITERIA"]

OUTCOMES = ("arrived", "crashed", "timeout", "error")
CRITERIA = ("pass_arrived", "pass_overshoot", "pass_altitude_loss", "pass_min_height", "pass_time")

#: the run table's columns after the drawn inputs
RESULT_COLUMNS = [
    ("outcome", "str"), ("ended_by", "str"), ("error", "str"), ("crash", "str"), ("crash_time_s", "float"),
    ("flight_time_s", "float"), ("legs_total", "int"), ("legs_arrived", "int"), ("legs_passed", "int"),
    ("all_passed", "bool"), ("takeoff_time_s", "float"), ("final_error_m", "float"), ("max_overshoot_m", "float"),
    ("max_altitude_loss_m", "float"), ("min_height_m", "float"), ("max_time_ratio", "float"),
    ("max_bank_deg", "float"), ("max_tilt_deg", "float"), ("max_ground_speed_mps", "float"),
    ("energy_Wh", "float"), ("min_battery_V", "float"), ("final_soc", "float"), ("landing_error_m", "float"),
]

LEG_COLUMNS = [
    ("run", "int"), ("leg", "int"), ("kind", "str"),
    ("start_n_m", "float"), ("start_e_m", "float"), ("start_d_m", "float"),
    ("target_n_m", "float"), ("target_e_m", "float"), ("target_d_m", "float"),
    ("distance_m", "float"), ("bearing_deg", "float"), ("climb_m", "float"), ("straight_m", "float"),
    ("outcome", "str"), ("t_start_s", "float"), ("arrival_time_s", "float"), ("duration_s", "float"),
    ("final_error_m", "float"), ("overshoot_m", "float"), ("altitude_loss_m", "float"), ("min_height_m", "float"),
    ("max_bank_deg", "float"), ("max_tilt_deg", "float"), ("max_ground_speed_mps", "float"), ("energy_Wh", "float"),
    ("time_budget_s", "float"), ("time_ratio", "float"),
] + [(c, "bool") for c in CRITERIA] + [("passed", "bool")]

TRACK_COLUMNS = [("run", "int"), ("t_s", "float"), ("north_m", "float"), ("east_m", "float"), ("down_m", "float"),
                 ("leg", "int")]


def run_columns(spec: CampaignSpec) -> list[tuple[str, str]]:
    """Every column of the run table: the drawn inputs, then the results."""
    return input_columns(spec) + RESULT_COLUMNS


@dataclass
class RunResult:
    """What a run leaves: its row, its legs' rows, its track (columns of ``tracks.parquet``)."""
    row: dict
    legs: list
    track: dict
    flown: object = field(default=None, repr=False)


# ---------------------------------------------------------------- attitude and speed
def dcm_rows(q: np.ndarray) -> np.ndarray:
    """Body-to-NED rotation matrices (n, 3, 3) of unit quaternions (n, 4), scalar first."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def _clean(v):
    """A table value: plain Python, non-finite floats as null."""
    if v is None:
        return None
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return v if math.isfinite(v) else None
    return v


def _max(a):
    return float(np.max(a)) if len(a) else None


def _min(a):
    return float(np.min(a)) if len(a) else None


# ---------------------------------------------------------------- evaluation
def cruise_ground_speed_mps(airspeed_mps: float, wind_ne, direction_ne) -> float:
    """Ground speed (m/s) along the unit horizontal ``direction_ne`` of a vehicle flying at
    ``airspeed_mps`` crabbed against the steady ``wind_ne`` (the air's velocity, N and E):
    ``w_along + sqrt(V^2 - w_cross^2)``; at least 1 m/s (a wind it cannot make good against)."""
    dn, de = direction_ne
    along = wind_ne[0] * dn + wind_ne[1] * de
    cross = -wind_ne[0] * de + wind_ne[1] * dn
    if abs(cross) >= airspeed_mps:
        return 1.0
    return max(1.0, along + math.sqrt(airspeed_mps ** 2 - cross ** 2))


def time_budget_s(env, leg, wind_ned) -> float:
    """The envelope's time to arrive for ``leg`` before the factor: the horizontal line at the
    ground speed that ``cruise_speed_mps`` makes good along it in the run's steady wind, the
    climb or descent at ``climb_rate_mps`` (the envelope profile climbs hovering before it
    departs), and ``transition_allowance_s``."""
    d = np.asarray(leg.target[:2], float) - np.asarray(leg.start[:2], float)
    horiz = float(np.hypot(*d))
    v = env.cruise_speed_mps
    if horiz > 1e-6:
        v = cruise_ground_speed_mps(env.cruise_speed_mps, wind_ned, d / horiz)
    vertical = abs(float(leg.target[2]) - float(leg.start[2]))
    return horiz / v + (vertical / env.climb_rate_mps if env.climb_rate_mps > 0 else 0.0) + env.transition_allowance_s


def _leg_row(spec: CampaignSpec, run: int, j: int, leg, ev, flown, series) -> dict:
    env = spec.envelope
    row = {"run": run, "leg": j, "kind": leg.kind,
           "start_n_m": leg.start[0], "start_e_m": leg.start[1], "start_d_m": leg.start[2],
           "target_n_m": leg.target[0], "target_e_m": leg.target[1], "target_d_m": leg.target[2],
           "distance_m": leg.distance_m, "bearing_deg": leg.bearing_deg, "climb_m": leg.climb_m,
           "straight_m": leg.straight_m, "outcome": ev.outcome if ev is not None else "error"}
    if ev is None or ev.outcome == "not_flown" or flown is None or ev.k1 < ev.k0:
        return row
    sl = slice(ev.k0, ev.k1 + 1)
    pos = flown.x[sl, 0:3]
    tgt = np.asarray(leg.target, float)
    start = np.asarray(leg.start, float)
    bank, tilt, gs, power = series
    row["t_start_s"] = ev.t_sent_s
    row["duration_s"] = float(flown.t_s[ev.k1] - flown.t_s[ev.k0]) + flown.tick_s
    if ev.t_arrived_s is not None:
        row["arrival_time_s"] = ev.t_arrived_s - ev.t_sent_s
    row["final_error_m"] = float(np.linalg.norm(pos[-1] - tgt))
    d = tgt[:2] - start[:2]
    dn = float(np.hypot(*d))
    if dn < 1.0 and abs(tgt[2] - start[2]) >= 1.0:       # a vertical leg: past the target altitude
        d, dn, pos_d, tgt_d = tgt - start, float(np.linalg.norm(tgt - start)), pos, tgt
    else:
        pos_d, tgt_d = pos[:, :2], tgt[:2]
    if dn >= 1.0:
        along = (pos_d - tgt_d) @ (d / dn)
        row["overshoot_m"] = max(0.0, float(along.max()))
    else:
        err = np.linalg.norm(pos - tgt, axis=1)
        inside = np.nonzero(err < spec.scenario.arrival_radius_m)[0]
        row["overshoot_m"] = float(err[inside[0]:].max()) if inside.size else 0.0
    row["altitude_loss_m"] = max(0.0, float(pos[:, 2].max()) - max(start[2], tgt[2]))
    row["min_height_m"] = -float(pos[:, 2].max())
    row["max_bank_deg"] = _max(bank[sl])
    row["max_tilt_deg"] = _max(tilt[sl])
    row["max_ground_speed_mps"] = _max(gs[sl])
    row["energy_Wh"] = float(power[sl].sum()) * flown.tick_s / 3600.0
    budget = time_budget_s(env, leg, (flown.inputs.wind or {}).get("steady_ned_mps", (0.0, 0.0, 0.0)))
    row["time_budget_s"] = budget
    arrived = ev.outcome == "arrived"
    if arrived and budget > 0:
        row["time_ratio"] = row["arrival_time_s"] / budget
    row["pass_arrived"] = arrived
    if leg.kind == "goto":
        row["pass_overshoot"] = row["overshoot_m"] <= env.max_overshoot_m
        row["pass_altitude_loss"] = row["altitude_loss_m"] <= env.max_altitude_loss_m
        row["pass_min_height"] = row["min_height_m"] >= env.min_height_m
        row["pass_time"] = bool(arrived and row.get("time_ratio") is not None and row["time_ratio"] <= env.time_factor)
        row["passed"] = all(row[c] for c in CRITERIA)
    else:
        row["passed"] = arrived
    return row


def evaluate(spec: CampaignSpec, run: int, inputs, flown, error: str | None) -> RunResult:
    """The run's row, its legs' rows and its track, from its inputs and its flight (either may be
    missing when the run failed early; ``error`` is then its message)."""
    cols = [c for c, _ in run_columns(spec)]
    row = dict.fromkeys(cols)
    if inputs is not None:
        row.update(inputs.columns)
    row["run"], row["master_seed"] = run, spec.seed
    if flown is not None and flown.error:
        error = flown.error
    row["ended_by"] = error
    legs_rows: list = []
    track = {c: np.zeros(0, dtype=np.int64 if k == "int" else float) for c, k in TRACK_COLUMNS}
    if flown is not None and len(flown.t_s):
        R = dcm_rows(flown.x[:, 6:10])
        bank = np.degrees(np.abs(np.arcsin(np.clip(R[:, 2, 1], -1.0, 1.0))))
        up_z = R[:, 2, :] @ flown.hover_up_body
        tilt = np.degrees(np.arccos(np.clip(-up_z, -1.0, 1.0)))
        v_ned = np.einsum("nij,nj->ni", R, flown.x[:, 3:6])
        gs = np.hypot(v_ned[:, 0], v_ned[:, 1])
        power = flown.battery[:, 0] * flown.battery[:, 1]
        series = (bank, tilt, gs, power)
    else:
        series = None
    if inputs is not None:
        events = {ev.index: ev for ev in flown.legs} if flown is not None else {}
        for j, leg in enumerate(inputs.legs):
            legs_rows.append(_leg_row(spec, run, j, leg, events.get(j), flown, series))
    legs_rows = [{c: _clean(r.get(c)) for c, _ in LEG_COLUMNS} for r in legs_rows]

    gotos = [r for r in legs_rows if r["kind"] == "goto"]
    flown_gotos = [r for r in gotos if r["final_error_m"] is not None]
    if error:
        outcome = "error"
    elif flown is not None and flown.crashed:
        outcome = "crashed"
    elif any(r["outcome"] != "arrived" for r in legs_rows):
        outcome = "timeout"
    else:
        outcome = "arrived"
    row.update(outcome=outcome, error=error, legs_total=len(gotos),
               legs_arrived=sum(r["outcome"] == "arrived" for r in gotos),
               legs_passed=sum(bool(r["passed"]) for r in gotos))
    row["all_passed"] = outcome == "arrived" and row["legs_passed"] == row["legs_total"]
    if flown is not None:
        row["crash"] = flown.crashed
        row["ended_by"] = flown.ended
        row["crash_time_s"] = flown.crash_time_s
        takeoff = [r for r in legs_rows if r["kind"] == "takeoff" and r["arrival_time_s"] is not None]
        row["takeoff_time_s"] = takeoff[0]["arrival_time_s"] if takeoff else None
        if flown_gotos:
            row["final_error_m"] = flown_gotos[-1]["final_error_m"]
            row["max_overshoot_m"] = max(r["overshoot_m"] for r in flown_gotos)
            row["max_altitude_loss_m"] = max(r["altitude_loss_m"] for r in flown_gotos)
            row["min_height_m"] = min(r["min_height_m"] for r in flown_gotos)
            ratios = [r["time_ratio"] for r in flown_gotos if r["time_ratio"] is not None]
            row["max_time_ratio"] = max(ratios) if ratios else None
        land = [r for r in legs_rows if r["kind"] == "land" and r["outcome"] == "arrived"]
        if land:
            row["landing_error_m"] = math.hypot(float(flown.x[-1, 0]) - land[0]["target_n_m"],
                                                float(flown.x[-1, 1]) - land[0]["target_e_m"])
        if series is not None:
            bank, tilt, gs, power = series
            row["flight_time_s"] = float(flown.t_s[-1])
            row["max_bank_deg"] = _max(bank)
            row["max_tilt_deg"] = _max(tilt)
            row["max_ground_speed_mps"] = _max(gs)
            row["energy_Wh"] = float(power.sum()) * flown.tick_s / 3600.0
            row["min_battery_V"] = _min(flown.battery[:, 0])
            row["final_soc"] = min(1.0, max(0.0, 1.0 - float(flown.x[-1, -1]) / flown.capacity_C))
            step = max(1, int(round(1.0 / (flown.tick_s * spec.output.track_hz))))
            idx = np.arange(0, len(flown.t_s), step)
            leg_of = np.full(len(flown.t_s), -1, dtype=np.int64)
            for ev in flown.legs:
                if ev.k1 >= ev.k0:
                    leg_of[ev.k0:ev.k1 + 1] = ev.index
            track = {"run": np.full(len(idx), run, dtype=np.int64), "t_s": flown.t_s[idx],
                     "north_m": flown.x[idx, 0], "east_m": flown.x[idx, 1], "down_m": flown.x[idx, 2],
                     "leg": leg_of[idx]}
    row = {c: _clean(row.get(c)) for c in cols}
    return RunResult(row, legs_rows, track)
