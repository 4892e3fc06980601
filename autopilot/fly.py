"""Headless flights: a vehicle, its embedded autopilot, a start and targets, optional wind.

``python -m autopilot.fly --vehicle hybrid_quadrotor --start 0,0,-30 --target 10,-150,-30 --out DIR``
flies the thesis' manoeuvre with physics at 1 kHz and the autopilot at its own rate,
writes ``DIR/truth.csv`` (one row per controller step) and the thesis' figures (horizontal
path, speed, attitude, flight mode and actuator use over time) as PNG, and prints the
measured figures (cruise speed, turn radius, overshoot, settle time, final error).

With ``--estimator on`` the autopilot flies on its state estimator's estimate of the vehicle's
modelled sensors (docs/estimator.md). The flight starts in the air, as the thesis' do, and the filter
aligns at rest: the vehicle holds its hover trim on the true state until the filter has converged
(its alignment, then the GPS's first fix, 26 s with the default receiver), then flies on the
estimate from that instant, and only then is the first target sent. The truth log gains the
estimate's columns and the figures its errors over the flight on the estimate, beside the GPS
receiver's own error; ``--sensor-seed N`` seeds the modelled sensors.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sitl import cli
from sitl.physics.params import main_guard
from sitl.physics.vehicle import VEHICLES, load_vehicle

from autopilot.config import autopilot_params
from autopilot.core import PROFILE_ENVELOPE, PROFILE_THESIS, Autopilot

#: guidance profiles by name (``--profile``)
PROFILES = {"envelope": PROFILE_ENVELOPE, "thesis": PROFILE_THESIS}

#: the estimate's columns of ``truth.csv`` (with the estimator on)
ESTIMATE_COLUMNS = ("est_north_m", "est_east_m", "est_down_m", "est_vn_mps", "est_ve_mps", "est_vd_mps",
                    "est_qw", "est_qx", "est_qy", "est_qz", "on_estimate")

TRUTH_COLUMNS = ("t_s", "north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps", "qw", "qx", "qy", "qz",
                 "p_radps", "q_radps", "r_radps", "airspeed_mps", "mode", "phase", "regime", "pitch_deg",
                 "heading_deg", "battery_V", "battery_A")


class GotoRefused(RuntimeError):
    """The autopilot refused a target of :func:`fly` (e.g. below ``TGT_MIN_ALT``)."""


@dataclass
class Flight:
    """A flown history: truth rows, inputs, and the autopilot's phase per row."""
    vehicle_name: str
    t_s: np.ndarray
    x: np.ndarray
    u: np.ndarray
    airspeed_mps: np.ndarray
    modes: list
    phases: list
    regimes: list
    battery: np.ndarray
    targets: list
    crashed: str | None = None
    input_names: tuple = ()
    u_limits: tuple = ()
    metrics: dict = field(default_factory=dict)
    #: with the estimator: per row the estimated position, NED velocity, quaternion (10 numbers) and
    #: whether the autopilot flew on it (1) or still on the truth (0); None without
    estimate: np.ndarray | None = None
    #: with the estimator: per row the GPS receiver's own position error (NED, m; the sensor model's
    #: correlated error, what no filter of that receiver alone can remove); None without
    gps_error_ned_m: np.ndarray | None = None

    @property
    def position(self):
        return self.x[:, 0:3]

    def velocity_ned(self):
        from sitl.physics.rigid_body import quat_to_dcm
        return np.array([quat_to_dcm(*q) @ v for q, v in zip(self.x[:, 6:10], self.x[:, 3:6])])

    def to_csv(self, path) -> Path:
        from autopilot.guidance import wing_heading
        from sitl.physics.rigid_body import quat_to_dcm
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        vned = self.velocity_ned()
        with open(path, "w") as fh:
            est_cols = ESTIMATE_COLUMNS if self.estimate is not None else ()
            fh.write(",".join(TRUTH_COLUMNS + tuple(self.input_names) + est_cols) + "\n")
            for k in range(len(self.t_s)):
                x = self.x[k]
                bx = quat_to_dcm(*x[6:10])[:, 0]
                pitch = math.degrees(math.asin(max(-1.0, min(1.0, -bx[2]))))
                row = [f"{self.t_s[k]:.4f}"] + [f"{v:.6g}" for v in x[0:3]] + [f"{v:.6g}" for v in vned[k]]
                row += [f"{v:.8g}" for v in x[6:10]] + [f"{v:.6g}" for v in x[10:13]]
                row += [f"{self.airspeed_mps[k]:.5g}", self.modes[k], self.phases[k], self.regimes[k],
                        f"{pitch:.4g}", f"{math.degrees(wing_heading(x[6:10])):.4g}",
                        f"{self.battery[k, 0]:.5g}", f"{self.battery[k, 1]:.5g}"]
                row += [f"{v:.6g}" for v in self.u[k]]
                if self.estimate is not None:
                    row += [f"{v:.6g}" for v in self.estimate[k, :10]] + [f"{int(self.estimate[k, 10])}"]
                fh.write(",".join(row) + "\n")
        return path


def hover_start_state(vehicle, autopilot: Autopilot, position_ned, heading_rad: float = 0.0):
    """The axial (hover) trim of the autopilot's first axial set, placed at ``position_ned``
    with the belly (tail-sitter) or nose (quadplane) towards ``heading_rad``."""
    from sitl.physics.rigid_body import quat_multiply
    from autopilot.guidance import quat_yaw
    s = next(s for s in autopilot.sets if s.regime == "axial")
    x = s.x_trim.copy()
    x[0:3] = position_ned
    x[6:10] = quat_multiply(quat_yaw(heading_rad), s.x_trim[6:10])
    x[-1] = 0.0
    return x, s.u_trim.copy()


def fly(vehicle_name: str, start_ned, targets, wind=None, duration_s: float = 90.0, dt_s: float = 1e-3,
        on_ground: bool = False, settle_s: float = 3.0, autopilot: Autopilot | None = None,
        script=None, profile: str | None = None, estimator: bool = False, sensors=None,
        sensor_seed: int | None = None) -> Flight:
    """Fly ``vehicle_name`` from ``start_ned`` through ``targets`` (local NED, m).

    Parameters
    ----------
    start_ned : (3,)
        Start position. In the air the vehicle starts in axial-flight trim, armed and holding;
        with ``on_ground`` it starts resting there, disarmed (use ``script`` to arm and take off).
        Home (unless ``autopilot`` is given) is on the ground below it.
    targets : list of (3,)
        Goto targets flown in turn; the next is sent once the vehicle has held the previous
        one within the acceptance radius for ``settle_s``.
    wind : sitl.physics.wind.Wind, optional
    duration_s : float
        Upper bound on the flight time.
    script : callable, optional
        ``script(t, autopilot, truth)`` called every controller step before the update, for
        scripted commands (take-off, land ...); return True to end the flight.
    profile : {"envelope", "thesis"}, optional
        The guidance profile (``guidance_profile``) when no ``autopilot`` is given; default: the
        vehicle file's (envelope unless it says otherwise).
    estimator : bool
        Fly on the state estimate (see the module notes): the targets are sent, and ``duration_s``
        counts, from the filter's convergence; ``metrics`` gains the estimate's errors
        (``est_position_rms_m``, ``est_velocity_rms_mps``, ``est_attitude_rms_deg``, over the flight on
        the estimate).
    sensors : sitl.sensors.tick.TickSensors, optional
        The sensors to sample (with ``estimator``; default the vehicle's ``[sensors]`` at the controller
        tick, seed ``sensor_seed`` or the file's): a caller that keeps it can inject faults from
        ``script`` (``sensors.faults.gps_disable = 1``, :mod:`sitl.sensors.faults`). Flying on the
        estimate, the estimator's failsafes are checked (:mod:`autopilot.estimation.failsafe`).
    """
    vehicle = load_vehicle(vehicle_name, wind)
    # home on the ground below the start (the simulated ground is flat at down 0): target altitudes
    # are above it (TGT_MIN_ALT)
    params = None
    if profile is not None and autopilot is None:
        params = dataclasses.replace(autopilot_params(vehicle), guidance_profile=PROFILES[profile])
    ap = autopilot or Autopilot(vehicle, home_ned_m=(start_ned[0], start_ned[1], 0.0), params=params)
    if on_ground:
        x = vehicle.resting_state(start_ned[0], start_ned[1])
        u = np.zeros(vehicle.nu)
    else:
        x, u = hover_start_state(vehicle, ap, start_ned)
    per = int(round(1.0 / (ap.rate_hz * dt_s)))
    onboard = failsafe = None
    if estimator:
        from autopilot.estimation.failsafe import EstimatorFailsafe
        from autopilot.estimation.onboard import OnboardEstimator
        failsafe = EstimatorFailsafe()
        if sensors is None:
            from sitl.sensors.tick import TickSensors
            sensors = TickSensors.for_vehicle(vehicle, per * dt_s, seed=sensor_seed)
        onboard = OnboardEstimator.for_vehicle(vehicle)
    on_estimate = onboard is None          # the autopilot flies on the estimate (from its convergence)
    t_est = None                           # when it started to
    rows_e, rows_g = [], []
    truth = vehicle.truth(0.0, x, u)
    ap.update(truth)
    if not on_ground:
        ap.arm(force=True)
    pending = [np.asarray(t_, float) for t_ in targets]
    rows_t, rows_x, rows_u, rows_a, modes, phases, regimes, batt = [], [], [], [], [], [], [], []
    crashed = None
    held = 0.0
    active = None
    n = int(round(duration_s * ap.rate_hz))
    if onboard is not None:
        # the wait for the filter is not flight time: up to a GPS fix's time and a minute more
        n += int(round((sensors.suite.gps.params.time_to_fix_s + 60.0) * ap.rate_hz))
        end_k = None
    # no contact point is farther than this from the CG: higher than it, no ground event can happen
    reach_m = vehicle.params.ground.reach_m
    for k in range(n + 1):
        t = k * per * dt_s
        truth = vehicle.truth(t, x, u, crashed is not None)
        if onboard is not None:
            truth = sensors.attach(truth)
        flown = truth
        if onboard is not None:
            est = onboard.step(truth, armed=ap.armed, fly_forward=ap.flies_forward())
            if not on_estimate and onboard.filter.converged:
                on_estimate, t_est = True, t
                end_k = k + int(round(duration_s * ap.rate_hz))
            if on_estimate:
                flown = est
                failsafe.check(t, onboard, ap)
            if end_k is not None and k > end_k:
                break
        if script is not None and script(t, ap, flown):
            break
        if active is None and pending and on_estimate and ap.armed and ap.phase not in ("ground", "takeoff", "landing"):
            active = pending.pop(0)
            res = ap.goto(*active)
            if not res.accepted:
                raise GotoRefused(f"goto refused: {res.reason}")
            held = 0.0
        cmd = ap.update(flown)
        u = cmd.as_input()
        rows_t.append(t)
        if onboard is not None:
            rows_e.append(est.position_ned_m.tolist() + est.velocity_ned_mps.tolist() + est.quaternion.tolist()
                          + [1.0 if on_estimate else 0.0])
            rows_g.append(sensors.suite.gps.error_ned_m.tolist())
        rows_x.append(x)
        rows_u.append(u)
        rows_a.append(truth.airspeed_mps)            # (the truth's: the flight's figures are the truth's)
        modes.append(ap.mode.name)
        phases.append(ap.phase)
        regimes.append(ap.flight_regime())
        batt.append((truth.battery_V, truth.battery_A))
        if active is not None:
            # arrived as a ground station sees it: by the position the autopilot reports (the estimate's
            # with the estimator; the truth is then off by the estimate's error)
            here = flown.position_ned_m.tolist() if onboard is not None else x[0:3]
            if ap.phase in ("hold", "arrive") and math.dist(here, active) < ap.p.acceptance_radius_m:
                held += per * dt_s
                if held >= settle_s:
                    active = None
                    if not pending and script is None:
                        break
            else:
                held = 0.0
        ev = vehicle.ground_event(x) if x[2] > -reach_m else None
        if ev and crashed is None:
            crashed = f"t={t:.2f} s: {ev}"
            note = getattr(ap, "simulation_event", None)
            if callable(note):          # the autopilot's crash check reports it (and disarms) next step
                note(ev)
        if not np.isfinite(x).all():
            crashed = crashed or f"t={t:.2f} s: state not finite"
            break
        x = vehicle.advance(x, u, t, per, dt_s)
    lims = (np.zeros(vehicle.n_rotors), np.radians([s.min_deg for s in vehicle.params.servos]),
            np.radians([s.max_deg for s in vehicle.params.servos]))
    f = Flight(vehicle.params.name, np.array(rows_t), np.array(rows_x), np.array(rows_u), np.array(rows_a),
               modes, phases, regimes, np.array(batt), [np.asarray(t_, float) for t_ in targets], crashed,
               vehicle.input_names, lims)
    if onboard is not None:
        f.estimate = np.array(rows_e)
        f.gps_error_ned_m = np.array(rows_g)
    f.metrics = flight_metrics(f)
    if onboard is not None:
        f.metrics.update(estimate_metrics(f))
        f.metrics["estimator_converged_at_s"] = t_est if t_est is not None else math.nan
    return f


def estimate_metrics(f: Flight) -> dict:
    """The estimate's errors over the part of a flight flown on it: position, NED velocity and
    attitude RMS (m, m/s, deg), the largest position error (m); at the end, the estimate's distance
    to the last target (what the autopilot knows of its final error) and its position error (m); and
    the GPS receiver's own position error RMS over the same rows (``gps_error_rms_m``, the floor that
    the receiver's correlated error sets under the estimate's). The position figures also split into
    horizontal and vertical (``est_horizontal_rms_m``, ``est_vertical_rms_m``,
    ``gps_error_horizontal_rms_m``, ``gps_error_vertical_rms_m``)."""
    from autopilot.estimation.onboard import attitude_error_rad
    if f.estimate is None:
        return {}
    on = f.estimate[:, 10] > 0.5
    if not on.any():
        return {}
    e = f.estimate[on]
    dp_ned = e[:, 0:3] - f.x[on, 0:3]
    dp = np.linalg.norm(dp_ned, axis=1)
    dv = np.linalg.norm(e[:, 3:6] - f.velocity_ned()[on], axis=1)
    da = np.degrees([attitude_error_rad(qt, qe) for qt, qe in zip(f.x[on, 6:10], e[:, 6:10])])
    rms = lambda a: float(np.sqrt(np.mean(np.square(a))))      # noqa: E731
    out = {"est_position_rms_m": rms(dp), "est_position_max_m": float(dp.max()),
           "est_velocity_rms_mps": rms(dv), "est_attitude_rms_deg": rms(da),
           "est_final_position_error_m": float(dp[-1]),
           "est_horizontal_rms_m": rms(np.linalg.norm(dp_ned[:, :2], axis=1)), "est_vertical_rms_m": rms(dp_ned[:, 2])}
    if f.gps_error_ned_m is not None and len(f.gps_error_ned_m) == len(on):
        g = f.gps_error_ned_m[on]
        out.update(gps_error_rms_m=rms(np.linalg.norm(g, axis=1)),
                   gps_error_horizontal_rms_m=rms(np.linalg.norm(g[:, :2], axis=1)),
                   gps_error_vertical_rms_m=rms(g[:, 2]))
    if f.targets:
        out["est_final_target_error_m"] = float(np.linalg.norm(e[-1, 0:3] - f.targets[-1]))
    return out


def flight_metrics(f: Flight) -> dict:
    """Cruise speed, turn radius, overshoot, settle time and final error of a flight."""
    m: dict = {}
    if len(f.t_s) < 3:
        return m
    pos = f.position
    v = f.velocity_ned()
    gs = np.hypot(v[:, 0], v[:, 1])
    fwd = np.array([p == "forward" for p in f.phases])
    if fwd.any():
        m["cruise_speed_mps"] = float(np.median(gs[fwd]))
        m["forward_time_s"] = float(fwd.sum() * (f.t_s[1] - f.t_s[0]))
        # turn radius from track curvature: R = V / |d chi / dt| over the turning part
        chi = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
        dt = f.t_s[1] - f.t_s[0]
        chidot = np.gradient(chi, dt)
        # the turn: the longest stretch of forward flight whose track turns faster than
        # 2 deg/s; its radius is the arc length over the heading change (a geometric mean radius)
        turning = fwd & (np.abs(chidot) > math.radians(2.0)) & (gs > 3.0)
        best, start = (0, 0), None
        for k, on in enumerate(np.append(turning, False)):
            if on and start is None:
                start = k
            elif not on and start is not None:
                if k - start > best[1] - best[0]:
                    best = (start, k)
                start = None
        a, b = best
        if b - a > 5:
            arc = float(np.sum(gs[a:b]) * dt)
            m["turn_radius_m"] = arc / abs(float(chi[b - 1] - chi[a]))
            m["turn_heading_change_deg"] = math.degrees(abs(float(chi[b - 1] - chi[a])))
    if f.targets:
        tgt = f.targets[-1]
        err = np.linalg.norm(pos - tgt, axis=1)
        m["final_error_m"] = float(err[-1])
        # overshoot: largest distance past the target along the final approach direction
        start = pos[0]
        d = tgt[:2] - start[:2]
        if np.linalg.norm(d) > 1e-6:
            along = (pos[:, :2] - tgt[:2]) @ (d / np.linalg.norm(d))
            m["overshoot_m"] = float(max(0.0, along.max()))
        inside = err < 1.0
        if inside[-1]:
            last_out = np.where(~inside)[0]
            m["settle_time_s"] = float(f.t_s[last_out[-1] + 1]) if last_out.size else 0.0
        m["max_altitude_error_m"] = float(np.abs(pos[:, 2] - tgt[2]).max())
    m["flight_time_s"] = float(f.t_s[-1])
    m["regimes_visited"] = sorted(set(f.regimes))
    return m


def flight_figures(f: Flight, source: str | None = None, when: str | None = None) -> dict:
    """The thesis' figures as matplotlib Figures, by file name: ``path.png`` (plan view and
    altitude profile), ``time_histories.png`` (speed, attitude, flight phase, motor voltages) and,
    with control surfaces, ``surfaces.png``.  ``source`` and ``when`` go in the titles (default:
    ``python -m autopilot.fly`` and now)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sitl.tools.figures import attitude_deg, label, now_text, strip_unit, title
    source = source or "python -m autopilot.fly"
    when = when or now_text()
    figs = {}
    pos = f.position
    fig = plt.figure(figsize=(10, 10), constrained_layout=True)
    gs = fig.add_gridspec(2, 1, height_ratios=(3.0, 1.2))
    ax = fig.add_subplot(gs[0])
    ax.plot(pos[:, 1], pos[:, 0], lw=1.4, label="path")
    ax.plot(pos[0, 1], pos[0, 0], "go", ms=9, label="start")
    ax.plot(pos[-1, 1], pos[-1, 0], "ks", ms=6, mfc="none", label="end")
    for i, t_ in enumerate(f.targets):
        ax.plot(t_[1], t_[0], "rx", ms=11, mew=2, label="target" if i == 0 else None)
        if len(f.targets) > 1:
            ax.annotate(f" {i + 1}", (t_[1], t_[0]), color="r", fontsize=9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel=label("east", "m"), ylabel=label("north", "m"), title="plan view (north up, equal scales)")
    ax.grid(True, alpha=0.4)
    ax.legend(fontsize=9)
    ax2 = fig.add_subplot(gs[1])
    ax2.plot(f.t_s, -pos[:, 2], lw=1.2, label="height above ground")
    for i, h in enumerate(sorted({float(-t_[2]) for t_ in f.targets})):
        ax2.axhline(h, color="r", ls="--", lw=0.8, label="target height" if i == 0 else None)
    ax2.set(xlabel=label("time", "s"), ylabel=label("height above ground", "m"), title="altitude profile")
    ax2.grid(True, alpha=0.4)
    ax2.legend(fontsize=8)
    title(fig, "horizontal path and altitude", f.vehicle_name, when, source)
    figs["path.png"] = fig

    v = f.velocity_ned()
    elev, bank, head = attitude_deg(f.x[:, 6:10])
    fig, axs = plt.subplots(4, 1, figsize=(9, 11), sharex=True, constrained_layout=True)
    axs[0].plot(f.t_s, np.hypot(v[:, 0], v[:, 1]), label="ground speed")
    axs[0].plot(f.t_s, f.airspeed_mps, label="airspeed")
    axs[0].plot(f.t_s, -v[:, 2], label="climb rate")
    axs[0].set(ylabel=label("speed", "m/s"), title="speed")
    axs[0].legend()
    axs[1].plot(f.t_s, elev, label="body-x elevation (pitch)")
    axs[1].plot(f.t_s, bank, label="wing bank (body y below horizon)")
    axs[1].plot(f.t_s, head, label="wing heading (unwrapped)")
    axs[1].set(ylabel=label("angle", "deg"), title="attitude (angles regular at every pitch; no Euler angles)")
    axs[1].legend(fontsize=8)
    names = sorted(set(f.phases), key=f.phases.index)
    axs[2].plot(f.t_s, [names.index(p) for p in f.phases])
    axs[2].set_yticks(range(len(names)), names)
    axs[2].set(ylabel="phase (-)", title="flight phase")
    nr = len(f.u_limits[0])
    for i, n in enumerate(f.input_names):
        if i < nr:
            axs[3].plot(f.t_s, f.u[:, i], label=strip_unit(n).removeprefix("V_"))
    axs[3].plot(f.t_s, f.battery[:, 0], "k--", lw=0.8, label="bus")
    axs[3].set(ylabel=label("voltage", "V"), xlabel=label("time", "s"), title="motor voltages")
    axs[3].legend(fontsize=7, ncol=3)
    title(fig, "time histories", f.vehicle_name, when, source)
    figs["time_histories.png"] = fig
    if len(f.input_names) > nr:
        fig, ax = plt.subplots(figsize=(9, 3.8), constrained_layout=True)
        for i in range(nr, len(f.input_names)):
            ax.plot(f.t_s, np.degrees(f.u[:, i]), label=strip_unit(f.input_names[i]).removeprefix("delta_cmd_"))
        ax.set(xlabel=label("time", "s"), ylabel=label("commanded deflection", "deg"), title="control surfaces")
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize=7)
        title(fig, "control surfaces", f.vehicle_name, when, source)
        figs["surfaces.png"] = fig
    return figs


def plot_flight(f: Flight, out: Path, source: str | None = None) -> list[Path]:
    """Write :func:`flight_figures` into ``out`` as PNG; returns the paths."""
    import matplotlib.pyplot as plt
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in flight_figures(f, source).items():
        paths.append(out / name)
        fig.savefig(paths[-1], dpi=90)
        plt.close(fig)
    return paths


#: ``--start`` / ``--target``: local NED position, m
_POSITION = cli.vector(3, "position", "N,E,D", bounds=(cli.DISTANCE_M, cli.DISTANCE_M, cli.DOWN_M), unit="m")


def build_parser() -> cli.ArgumentParser:
    """The options of ``python -m autopilot.fly``."""
    ap = cli.ArgumentParser(prog="python -m autopilot.fly", description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", type=cli.vehicle, default="hybrid_quadrotor", metavar="NAME",
                    help=f"vehicle name ({', '.join(VEHICLES)}) or a vehicle .toml file (default hybrid_quadrotor)")
    ap.add_argument("--start", type=_POSITION, default=[0.0, 0.0, -30.0], metavar="N,E,D",
                    help="start (m, local NED; negative D is up), default 0,0,-30")
    ap.add_argument("--target", type=_POSITION, action="append", metavar="N,E,D",
                    help="target (m, local NED); repeat for a route (default 10,-150,-30)")
    cli.add_wind_options(ap, seed_aliases=("--seed",))
    ap.add_argument("--profile", choices=tuple(PROFILES), default=None,
                    help="guidance profile: envelope (stop, face, fly straight, braked arrival) or thesis "
                         "(the thesis' 20 m rule); default: the vehicle file's")
    ap.add_argument("--estimator", choices=("off", "on"), default="off",
                    help="off (default): the autopilot flies on the true state; on: on its state estimator's "
                         "estimate of the vehicle's modelled sensors, from the filter's convergence (it holds "
                         "its hover on the truth until then; docs/estimator.md)")
    ap.add_argument("--sensor-seed", type=cli.number(0, 2 ** 31 - 1, integer=True), default=None, metavar="N",
                    help="with --estimator on: the modelled sensors' seed (default: the vehicle file's sensors.seed)")
    ap.add_argument("--duration", type=cli.number(hi=36000.0, above=0.0, unit="s"), default=120.0,
                    help="upper bound on flight time (s, default 120)")
    ap.add_argument("--out", type=cli.output_dir, default=Path("runs/fly"), metavar="DIR",
                    help="output folder (default runs/fly)")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)

    def run():
        wind = cli.wind_from_args(args, args.duration + 10, calm_as_none=True)
        if args.sensor_seed is not None and args.estimator != "on":
            raise cli.InputError("--sensor-seed: needs --estimator on (the truth-flown flight models no sensors)")
        targets = args.target or [[10.0, -150.0, -30.0]]
        out = cli.make_output_dir(args.out, "--out")
        try:
            f = fly(args.vehicle, list(args.start), [list(t) for t in targets], wind, args.duration,
                    profile=args.profile, estimator=args.estimator == "on", sensor_seed=args.sensor_seed)
        except GotoRefused as exc:
            raise cli.InputError(f"--target: {exc}") from None
        csv = f.to_csv(out / "truth.csv")
        pt = lambda p: ",".join(f"{c:g}" for c in p)  # noqa: E731
        figs = plot_flight(f, out, source=f"python -m autopilot.fly, start {pt(args.start)}, "
                                          f"target {' > '.join(pt(t_) for t_ in targets)} (N,E,D m)"
                                          + (", wind/gust/turbulence" if wind is not None else ""))
        for k, v in f.metrics.items():
            print(f"{k}: {v:.2f}" if isinstance(v, float) else f"{k}: {v}")
        print(f"crash: {f.crashed}" if f.crashed else "no crash")
        print(f"wrote {csv} and {', '.join(str(p) for p in figs)}")
        return 0 if not f.crashed else 1
    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
