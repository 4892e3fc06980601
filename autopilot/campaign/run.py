"""One run: a pure function of (spec, run index), flown headless.

:func:`fly_run` draws the run's inputs (:func:`.draw.draw_run`), builds the plant (the vehicle
file with the run's overrides, applied by the emulator's ``--param`` mechanism, flying in the
run's wind), and flies it with the embedded autopilot (:class:`autopilot.core.Autopilot`)
*designed for the vehicle file as written*: the variations are what the autopilot does not
know; the spec's ``[autopilot]`` table may change its parameters for the whole campaign).  Home
is on the ground below the start.  The loop is :func:`autopilot.fly.fly`'s (physics
at 1 kHz, the controller at its rate, the same truth samples, the same hover start), with the
legs chained as a campaign needs them:

* from the ground: arm (the real pre-arm checks) and take off to the run's altitude; the first
  goto is sent when the take-off is complete (and ``hold_after_takeoff_s`` has passed);
* a goto has *arrived* when the autopilot holds (or arrives) within ``arrival_radius_m`` of it
  for ``settle_s`` without a break (fly.py's settle rule); then the next leg is sent;
* a leg that has not arrived within its time limit (``leg_time_limit_s`` +
  ``leg_time_limit_per_m_s`` x its straight-line length) is a *timeout* and ends the run, as
  does the run's ``time_limit_s``;
* a crash (:meth:`sitl.physics.vehicle.Vehicle.ground_event`) or a non-finite state ends the run, as
  does the autopilot disarming during a take-off or a goto (its crash check: a crash; a failsafe
  landing: the leg is a timeout);
* a landing leg (``land = true``) has arrived when the autopilot has touched down and disarmed.

With a ``[faults]`` table the run flies on the state estimator of the modelled sensors, as
``autopilot.fly(..., estimator=True)`` does: it holds on the truth until the filter has converged
(the GPS's first fix), then flies on the estimate, with the estimator's failsafes
(:mod:`autopilot.estimation.failsafe`); the legs, the fault schedule's times and the run's
``time_limit_s`` count from then. Each scheduled SIM_* value is written to the sensors' fault state
as PARAM_SET writes it (:class:`autopilot.parameters.SimParameters`). ``extra`` records when the
filter converged (``estimator_converged_at_s``) and the autopilot's messages (``messages``).

A run that raises (a refused command, a vehicle the overrides make invalid, ...) is recorded
with its error (outcome ``error``), never fatal: :func:`fly_run` returns a result either way.
"""
from __future__ import annotations

import dataclasses

import json
import math
import traceback
from dataclasses import dataclass, field

import numpy as np

from sitl.physics.params import build

from autopilot.campaign.draw import RunInputs, draw_run, vehicle_file
from autopilot.campaign.spec import CampaignSpec, vehicle_path

__all__ = ["FlownRun", "LegEvent", "fly_run", "fly_chunk", "fly_inputs", "build_plant"]

DT_S = 1e-3                 # physics step (fly.py's default)

#: per process: vehicle file -> (nominal vehicle, autopilot parameters, gain schedule, hover up-axis)
_NOMINAL: dict = {}


@dataclass
class LegEvent:
    """How one leg went: rows ``k0..k1`` of the flight (inclusive) belong to it."""
    index: int
    outcome: str                 #: arrived, crashed, timeout, error, not_flown
    k0: int = 0
    k1: int = -1
    t_sent_s: float | None = None
    t_arrived_s: float | None = None


@dataclass
class FlownRun:
    """A flown run: the controller-rate history (as :class:`autopilot.fly.Flight` holds it) and the legs."""
    inputs: RunInputs
    vehicle_name: str
    tick_s: float
    t_s: np.ndarray
    x: np.ndarray
    u: np.ndarray
    airspeed_mps: np.ndarray
    battery: np.ndarray                 #: (bus V, battery A) per row
    modes: list
    phases: list
    regimes: list
    legs: list
    capacity_C: float
    hover_up_body: np.ndarray           #: the body axis that points up in the hover trim
    input_names: tuple = ()
    u_limits: tuple = ()
    crashed: str | None = None
    crash_time_s: float | None = None
    error: str | None = None
    ended: str | None = None            #: why the run stopped: "arrived", or a limit, a crash, a disarm, an error
    extra: dict = field(default_factory=dict)

    def flight(self):
        """The run as an :class:`autopilot.fly.Flight` (for ``to_csv`` and ``plot_flight``)."""
        from autopilot.fly import Flight, flight_metrics
        f = Flight(self.vehicle_name, self.t_s, self.x, self.u, self.airspeed_mps, self.modes, self.phases,
                   self.regimes, self.battery, [np.asarray(g.target, float) for g in self.inputs.gotos],
                   self.crashed, self.input_names, self.u_limits)
        f.metrics = flight_metrics(f)
        return f


def _nominal(spec: CampaignSpec):
    key = (spec.vehicle, json.dumps(spec.autopilot, sort_keys=True))
    if key not in _NOMINAL:
        from autopilot.design.schedule import design_schedule
        from sitl.physics.rigid_body import quat_to_dcm
        from sitl.physics.vehicle import load_vehicle
        from autopilot.campaign.spec import autopilot_params_of
        v = load_vehicle(vehicle_path(spec))
        p = autopilot_params_of(spec)
        sets = design_schedule(v, p)
        axial = next(s for s in sets if s.regime == "axial")
        up = quat_to_dcm(*axial.x_trim[6:10]).T @ np.array([0.0, 0.0, -1.0])
        _NOMINAL[key] = (v, p, sets, up, {})
    return _NOMINAL[key]


def _autopilot(spec: CampaignSpec, home_ned):
    """A fresh autopilot for the nominal vehicle with this home: a copy of one built once per
    process (building one solves or loads its reference trims and rebuilds the vehicle, ~30 ms;
    the copy shares the vehicle and the gain schedule, which it only reads)."""
    import copy
    from autopilot.core import Autopilot
    nominal, ap_params, sets, _, protos = _nominal(spec)
    key = tuple(float(a) for a in home_ned)
    proto = protos.get(key)
    if proto is None:
        proto = protos[key] = Autopilot(nominal, home_ned_m=key, params=ap_params, schedule=sets)
    memo = {id(nominal): nominal, id(sets): sets, id(ap_params): ap_params}
    memo.update({id(s): s for s in sets})
    return copy.deepcopy(proto, memo)


def build_plant(spec: CampaignSpec, inputs: RunInputs):
    """The vehicle the run flies: the vehicle file with the run's overrides (validated like the
    file: :class:`sitl.physics.params.ParamError` names the key), in the run's wind."""
    from sitl.__main__ import apply_overrides
    from sitl.physics.vehicle import Vehicle, VehicleParams
    from sitl.physics.wind import Wind, WindParams
    path = vehicle_path(spec)
    data, _ = vehicle_file(spec)
    source = f"{path} (run {inputs.run}'s variations)" if inputs.overrides else str(path)
    apply_overrides(data, inputs.overrides, source)
    params = build(VehicleParams, data, source)
    wind = Wind.from_params(build(WindParams, inputs.wind, f"run {inputs.run}'s wind"), spec.time_limit_s + 10.0)
    return Vehicle(params, str(path), wind)


def fly_inputs(spec: CampaignSpec, inputs: RunInputs, full: bool = True) -> FlownRun:
    """Fly a run's inputs (see the module docstring); errors during the flight end it and are
    recorded in the result, errors before it (building the plant) are raised.  Without ``full``
    only what the verdicts read is recorded per step (times, states, battery), not the inputs,
    airspeed, modes, phases and regimes a replay's ``truth.csv`` and figures show; the flight is
    the same."""
    from autopilot.fly import hover_start_state
    from sitl.physics.vehicle import _advance_truth
    up = _nominal(spec)[3]
    plant = build_plant(spec, inputs)
    sc = spec.scenario
    n0, e0, _ = inputs.start_ned
    ap = _autopilot(spec, (n0, e0, 0.0))
    dt_s = DT_S
    per = int(round(1.0 / (ap.rate_hz * dt_s)))
    tick = per * dt_s
    if inputs.on_ground:
        x = plant.resting_state(n0, e0)
        u = np.zeros(plant.nu)
    else:
        x, u = hover_start_state(plant, ap, inputs.start_ned)
    capacity_C = plant.params.battery.capacity_Ah * 3600.0
    x[plant.index("charge_used_C")] = (1.0 - inputs.initial_soc) * capacity_C
    truth = plant.truth(0.0, x, u)
    ap.update(truth)
    if not inputs.on_ground:
        ap.arm(force=True)

    # [faults]: the modelled sensors, the estimator and its failsafes (see the module notes)
    onboard = sensors = failsafe = sim = None
    schedule = []
    on_est, t_est = True, 0.0
    said = []
    if spec.faults is not None:
        from autopilot.estimation.failsafe import EstimatorFailsafe
        from autopilot.estimation.onboard import OnboardEstimator
        from autopilot.parameters import SimParameters
        from sitl.sensors.tick import TickSensors
        sensors = TickSensors.for_vehicle(plant, tick, seed=spec.faults.sensor_seed)
        if spec.faults.gps_time_to_fix_s is not None:
            gps = sensors.suite.gps
            gps.params = dataclasses.replace(gps.params, time_to_fix_s=spec.faults.gps_time_to_fix_s)
        onboard = OnboardEstimator.for_vehicle(_nominal(spec)[0])
        failsafe = EstimatorFailsafe()
        sim = SimParameters(sensors.faults)
        schedule = list(spec.faults.schedule)
        on_est, t_est = False, None
        say = ap._say

        def _say(severity, text):           # the run's messages kept (a ground station's log)
            said.append((round(k * tick, 3), text))
            say(severity, text)
        ap._say = _say

    legs = inputs.legs
    nl = len(legs)
    limits = [sc.leg_time_limit_s + sc.leg_time_limit_per_m_s * leg.straight_m for leg in legs]
    radius, settle = sc.arrival_radius_m, sc.settle_s
    events: list[LegEvent] = []
    rows_t, rows_x, rows_u, rows_a, modes, phases, regimes, batt = [], [], [], [], [], [], [], []
    crashed = crash_t = error = ended = None
    reach_m = plant.params.ground.reach_m
    li, sent, k_sent, held, t_in, ready_t = 0, None, 0, 0.0, 0.0, 0.0
    leg = legs[0] if legs else None
    n = int(round(spec.time_limit_s * ap.rate_hz))
    if sensors is not None:
        # the wait for the filter is not flight time: up to a GPS fix's time and a minute more
        n += int(round((sensors.suite.gps.params.time_to_fix_s + 60.0) * ap.rate_hz))
    buf = None
    k = 0
    # Vehicle.advance_sampled's compiled call, with its scratch kept across ticks (as the SITL's
    # physics thread calls it): the same numbers, a few microseconds less per tick.  The state
    # and the truth buffer are fresh each tick (the rows keep the one, the autopilot the other).
    kern = plant.sampled_kernel(dt_s)
    ws, pw = np.empty(kern.scratch_size), np.empty(kern.plant_scratch_shape)
    co, model, cap_C, nbuf, nx = kern.coefficients, kern.model, kern.capacity_C, kern.numbers_size, plant.nx
    n_steps = np.int64(per)
    truth_from, update = plant.truth_from, ap.update
    try:
        for k in range(n + 1):
            t = k * per * dt_s
            truth = plant.truth(t, x, u) if buf is None else truth_from(t, buf)
            flown = truth
            if sensors is not None:
                truth = sensors.attach(truth)
                est = onboard.step(truth, armed=ap.armed, fly_forward=ap.flies_forward())
                if not on_est and onboard.filter.converged:
                    on_est, t_est = True, t
                if on_est:
                    if t - t_est > spec.time_limit_s:
                        ended = f"the run's time limit ({spec.time_limit_s:g} s)"
                        break
                    while schedule and t - t_est >= schedule[0].at_s - 1e-9:
                        ev = schedule.pop(0)
                        res = sim.set_parameter(ev.param, ev.value)
                        if not res.accepted:
                            raise RuntimeError(f"fault at {ev.at_s:g} s: {res.reason}")
                    failsafe.check(t, onboard, ap)
                    flown = est
                else:
                    flown = truth
            if leg is not None and on_est:
                if sent is None:
                    if leg.kind == "takeoff":
                        res = ap.arm()
                        if res.accepted:
                            res = ap.takeoff(-leg.target[2])
                        if not res.accepted:
                            raise RuntimeError(f"leg {li} (take-off): {res.reason}")
                        sent = t
                    elif leg.kind == "goto":
                        if ap.armed and ap.phase not in ("ground", "takeoff", "landing") and t >= ready_t:
                            res = ap.goto(*leg.target)
                            if not res.accepted:
                                raise RuntimeError(f"leg {li} (goto {tuple(round(a, 2) for a in leg.target)}): "
                                                   f"refused: {res.reason}")
                            sent = t
                    else:
                        res = ap.land()
                        if not res.accepted:
                            raise RuntimeError(f"leg {li} (land): refused: {res.reason}")
                        sent = t
                    if sent is not None:
                        k_sent, held = k, 0.0
                elif t - sent > limits[li]:
                    events.append(LegEvent(li, "timeout", k_sent, k - 1, sent))
                    ended = f"t={t:.2f} s: leg {li}'s time limit ({limits[li]:.0f} s)"
                    li += 1
                    leg = None
                    break
            cmd = update(flown)
            u = cmd.as_input()
            rows_t.append(t)
            rows_x.append(x)
            if full:
                rows_u.append(u)
                rows_a.append(truth.airspeed_mps)
                modes.append(ap.mode.name)
                phases.append(ap.phase)
                regimes.append(ap.flight_regime())
            batt.append((truth.battery_V, truth.battery_A))
            if sent is not None:
                done = False
                if leg.kind == "goto":
                    tg = leg.target
                    # flying on the estimate: arrived as a ground station sees it, by the estimate
                    here = (x[0], x[1], x[2]) if sensors is None else flown.position_ned_m.tolist()
                    if ap.phase in ("hold", "arrive") and math.dist(here, tg) < radius:
                        if held == 0.0:
                            t_in = t
                        held += tick
                        done = held >= settle
                    else:
                        held = 0.0
                elif leg.kind == "takeoff":
                    if ap.phase not in ("takeoff", "ground"):
                        done, t_in = True, t
                        ready_t = t + sc.hold_after_takeoff_s
                else:
                    if not ap.armed:
                        done, t_in = True, t
                if done:
                    events.append(LegEvent(li, "arrived", k_sent, k, sent, t_in))
                    li += 1
                    sent = None
                    leg = legs[li] if li < nl else None
                    if leg is None:
                        ended = "arrived"
                        break
                elif leg.kind != "land" and not ap.armed:
                    # the autopilot gave up: its crash check, or a failsafe landing (flying on the
                    # estimate, the messages said are in the run's log)
                    msgs = [m for _, m in said] + [m for _, m in ap.status().messages]
                    ended = f"t={t:.2f} s: disarmed by the autopilot ({msgs[-1] if msgs else 'no message'})"
                    if "crash" in ended.lower():
                        crashed, crash_t = ended, t
                    break
            ev = None
            if x[2] > -reach_m:        # no contact point can reach the ground from higher up
                ev = plant.ground_event(x) if buf is None else plant.ground_event_from(buf)
            if ev:
                crashed, crash_t = f"t={t:.2f} s: {ev}", t
                break
            if not math.isfinite(truth.airspeed_mps + x[2]):
                # a NaN or inf anywhere in the state reaches the airspeed (or the position) within a
                # physics step: cheaper than testing every state each tick
                crashed, crash_t = f"t={t:.2f} s: state not finite", t
                break
            xn, buf = np.empty(nx), np.empty(nbuf)
            _advance_truth(t, x, u, dt_s, n_steps, co, model, xn, ws, pw, (k + 1) * per * dt_s, cap_C, buf)
            x = xn
        else:
            ended = f"the run's time limit ({spec.time_limit_s:g} s)"
    except Exception as exc:
        error = error_text(exc)
    ended = error if error else crashed if crashed and not ended else ended
    if leg is not None:
        outcome = "error" if error else "crashed" if crashed else "timeout"
        k1 = len(rows_t) - 1
        events.append(LegEvent(li, outcome, k_sent if sent is not None else k1 + 1, k1, sent))
        li += 1
    events += [LegEvent(j, "not_flown") for j in range(li, nl)]
    lims = (np.zeros(plant.n_rotors), np.radians([s.min_deg for s in plant.params.servos]),
            np.radians([s.max_deg for s in plant.params.servos]))
    run = FlownRun(inputs, plant.params.name, tick, np.array(rows_t), np.array(rows_x).reshape(len(rows_t), plant.nx),
                   np.array(rows_u).reshape(len(rows_u), plant.nu), np.array(rows_a), np.array(batt).reshape(-1, 2),
                   modes, phases, regimes, events, capacity_C, up, plant.input_names, lims, crashed, crash_t, error,
                   ended)
    if sensors is not None:
        run.extra["estimator_converged_at_s"] = t_est
        run.extra["messages"] = said
    return run


def error_text(exc: BaseException) -> str:
    """``Type: message (at file:line)`` of an exception: one line, enough to find it."""
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" (at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg}{where}"


def fly_run(spec: CampaignSpec, index: int, keep: bool = False):
    """Run ``index`` of ``spec``: a :class:`.metrics.RunResult` (its row, its legs' rows, its
    track); with ``keep`` the :class:`FlownRun` too (``result.flown``)."""
    from autopilot.campaign.metrics import evaluate
    inputs = flown = None
    error = None
    try:
        inputs = draw_run(spec, index)
        flown = fly_inputs(spec, inputs, full=keep)
    except Exception as exc:
        error = error_text(exc)
    res = evaluate(spec, index, inputs, flown, error)
    if keep:
        res.flown = flown
    return res


def fly_chunk(spec: CampaignSpec, indices) -> list:
    """Runs ``indices`` of ``spec`` in turn (a Dask task); their results, in order."""
    return [fly_run(spec, i) for i in indices]
