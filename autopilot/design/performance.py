"""Range and endurance from trim points, propeller comparisons, figures and the trim command line.

Energy
------
Two ways to turn the pack into flight time at a trim point's electrical power ``P``
(the sum of the motors' ``V I``; the ESCs are lossless in the plant):

* ``"ocv"`` (default): a constant-power discharge of the Thevenin pack of
  :mod:`sitl.physics.battery`.  At state of charge ``s`` the pack current is the smaller root of
  ``P = (OCV(s) - R I) I``, so the internal loss ``R I^2`` is paid, and the flight ends when the
  loaded terminal voltage reaches ``cells * min_cell_V`` (or the pack cannot deliver ``P``):
  ``endurance = integral Q ds / I(s)``.  The usable energy reported is
  ``Q * integral OCV(s) ds`` over the same SOC span (the OCV curve integrated over SOC).
* ``"nominal"``: ``E = capacity x cells x 3.7 V`` and ``endurance = E / P`` (the simple rule).

``range = airspeed x endurance`` (along the flight path; no reserve, no wind).  The power
of a trim is nearly independent of the bus voltage as long as no motor needs more than it
has, so a constant power over the discharge is a fair assumption; a trim that needs a voltage
close to the full-pack bus (the top speed) will not hold to the end of the discharge.

Propellers
----------
:func:`vehicle_with_props` swaps the propeller of the lift rotors (all four of the Hybrid
Quadrotor, the four vertical ones of the Hybrid Plane) or of named rotors, by
``dataclasses.replace`` on the rotors' ``propeller`` field, and builds a new ``Vehicle``.

Command line
------------
``python -m autopilot.design.trim --vehicle hybrid_quadrotor --airspeeds 0:25:1 --props
apc_14x7e,apc_14x10e,apc_14x12e --out DIR`` writes ``DIR/trim_<vehicle>_<prop>.csv`` per
propeller and ``DIR/trim_<vehicle>_attitude.png`` / ``DIR/trim_<vehicle>_range.png`` (one curve
per propeller), and prints a summary (see ``docs/trim.md``).
"""
from __future__ import annotations

import csv
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from sitl import cli
from sitl.physics.params import ParamError, find_param_file, main_guard, resolve_vehicle

from autopilot.design.trim import TrimPoint, trim_sweep

__all__ = ["NOMINAL_CELL_V", "usable_energy_J", "endurance_s", "range_m", "performance_rows",
           "vehicle_with_props", "prop_label", "prop_comparison", "best_props", "CAVEAT",
           "comparison_figures", "plot_comparison", "write_csv", "main"]

#: Nominal LiPo cell voltage of the ``"nominal"`` energy rule, V.
NOMINAL_CELL_V = 3.7


# ---------------------------------------------------------------- battery energy
def _ocv_cell(bp, s):
    return np.interp(s, np.asarray(bp.ocv_soc, float), np.asarray(bp.ocv_V_per_cell, float))


def _soc_grid(bp, n=401):
    s = np.union1d(np.linspace(0.0, 1.0, n), np.asarray(bp.ocv_soc, float))
    return s


def usable_energy_J(vehicle, method: str = "ocv", power_W: float | None = None) -> float:
    """Usable pack energy, J.

    ``"nominal"``: capacity x cells x 3.7 V.  ``"ocv"``: capacity x the OCV curve integrated over
    SOC, from full down to where the loaded voltage at ``power_W`` reaches the cut-off (the whole
    curve if ``power_W`` is None).
    """
    bp = vehicle.params.battery
    Q = bp.capacity_C
    n = bp.cells_series
    if method == "nominal":
        return Q * n * NOMINAL_CELL_V
    if method != "ocv":
        raise ValueError(f"method must be 'ocv' or 'nominal', got {method!r}")
    s = _soc_grid(bp)
    ocv = n * _ocv_cell(bp, s)
    if power_W is not None:
        ok = _deliverable(bp, ocv, power_W)
        s, ocv = s[ok], ocv[ok]
        if s.size < 2:
            return 0.0
    return float(Q * np.trapezoid(ocv, s))


def _current(bp, ocv, P):
    R = bp.internal_resistance_ohm
    if R <= 0.0:
        return P / ocv
    disc = ocv * ocv - 4.0 * R * P
    with np.errstate(invalid="ignore"):
        return np.where(disc >= 0.0, (ocv - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * R), np.nan)


def _deliverable(bp, ocv, P):
    I = _current(bp, ocv, P)
    v_term = ocv - bp.internal_resistance_ohm * I
    return np.isfinite(I) & (v_term >= bp.cells_series * bp.min_cell_V)


def endurance_s(vehicle, power_W: float, method: str = "ocv") -> float:
    """Flight time (s) at constant electrical power ``power_W`` from a full pack (inf at P <= 0)."""
    if not np.isfinite(power_W):
        return float("nan")
    if power_W <= 0.0:
        return float("inf")
    bp = vehicle.params.battery
    if method == "nominal":
        return usable_energy_J(vehicle, "nominal") / power_W
    if method != "ocv":
        raise ValueError(f"method must be 'ocv' or 'nominal', got {method!r}")
    s = _soc_grid(bp)
    ocv = bp.cells_series * _ocv_cell(bp, s)
    ok = _deliverable(bp, ocv, power_W)
    if not ok[-1]:
        return 0.0
    # usable span: from full down to the first SOC (going down) where the cut-off is reached
    bad = np.where(~ok)[0]
    lo = bad[-1] + 1 if bad.size else 0
    s, ocv = s[lo:], ocv[lo:]
    if s.size < 2:
        return 0.0
    I = _current(bp, ocv, power_W)
    return float(bp.capacity_C * np.trapezoid(1.0 / I, s))


def range_m(vehicle, point: TrimPoint, method: str = "ocv") -> float:
    """Distance flown along the path at the trim point until the pack is empty, m."""
    if not point.success:
        return float("nan")
    if point.airspeed_mps == 0.0:
        return 0.0
    return point.airspeed_mps * endurance_s(vehicle, point.electrical_power_W, method)


def performance_rows(vehicle, points, method: str = "ocv", prop: str = "") -> list[dict]:
    """One flat, labelled row per trim point (what the CSV holds)."""
    rows = []
    p = vehicle.params
    for pt in points:
        nan = float("nan")
        ok = pt.success
        end = endurance_s(vehicle, pt.electrical_power_W, method) if ok else nan
        row = {
            "vehicle": p.name, "prop": prop, "airspeed_mps": pt.airspeed_mps,
            "gamma_deg": math.degrees(pt.gamma_rad), "heading_deg": math.degrees(pt.heading_rad),
            "success": int(ok), "optimal": int(pt.optimal),
            "qw": pt.x[6], "qx": pt.x[7], "qy": pt.x[8], "qz": pt.x[9],
            "pitch_deg": pt.pitch_deg, "bank_deg": _bank_deg(pt.x[6:10]),
            "wing_alpha_deg": pt.wing_alpha_deg,
        }
        for name, w, v, c, t in zip(pt.rotor_names, pt.rotor_speeds_radps, pt.motor_voltages_V,
                                    pt.rotor_currents_A, pt.thrusts_N):
            row[f"rpm_{name}"] = w * 30.0 / math.pi
            row[f"V_{name}_V"] = v
            row[f"I_{name}_A"] = c
            row[f"thrust_{name}_N"] = t
        for name, d in zip(pt.servo_names, pt.surfaces_rad):
            row[f"delta_{name}_deg"] = math.degrees(d)
        row.update({
            "electrical_power_W": pt.electrical_power_W, "battery_current_A": pt.battery_current_A,
            "bus_V": pt.bus_V, "endurance_min": end / 60.0 if ok else nan,
            "range_km": (pt.airspeed_mps * end / 1000.0) if ok else nan,
        })
        for k, v in pt.residual.items():
            row[f"res_{k}"] = v
        row["saturated"] = " ".join(pt.saturated)
        row["message"] = pt.message
        rows.append(row)
    return rows


def _bank_deg(q) -> float:
    """Angle of the body y axis (right wing) below the horizon, deg: regular at every pitch."""
    from sitl.physics.rigid_body import quat_to_dcm
    R = quat_to_dcm(*np.asarray(q, float))
    return math.degrees(math.asin(max(-1.0, min(1.0, R[2, 1]))))


def write_csv(rows: list[dict], path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0].keys()) if rows else []
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in r.items()})
    return path


# ---------------------------------------------------------------- propellers
def prop_label(prop: str) -> str:
    """``apc_14x10e`` for ``apc_14x10e``, ``apc_14x10e.toml`` or a path."""
    return Path(str(prop)).stem


def vehicle_with_props(vehicle, prop: str, rotors=None):
    """A copy of ``vehicle`` with propeller file ``prop`` on the lift rotors (or the named ``rotors``)."""
    from sitl.physics.equilibrium import lift_rotors
    from sitl.physics.vehicle import Vehicle

    path = find_param_file(prop, "propellers", source="--props")
    names = [r.name for r in vehicle.params.rotors]
    if rotors is None:
        idx = lift_rotors(vehicle)
    else:
        idx = []
        for n in rotors:
            if n not in names:
                raise ParamError(vehicle.source, "rotors", f"one of {names}", n)
            idx.append(names.index(n))
    new = tuple(dataclasses.replace(r, propeller=str(path)) if k in idx else r
                for k, r in enumerate(vehicle.params.rotors))
    return Vehicle(dataclasses.replace(vehicle.params, rotors=new), vehicle.source, vehicle.wind)


def prop_comparison(vehicle, props, airspeeds, gamma_rad: float = 0.0, rotors=None, progress=None,
                    **kw) -> dict:
    """``{prop label: (vehicle copy, [TrimPoint...])}`` for each propeller on the lift (or named) rotors."""
    out = {}
    for prop in props:
        v = vehicle_with_props(vehicle, prop, rotors)
        cb = None if progress is None else (lambda i, n, _l=prop_label(prop): progress(_l, i, n))
        out[prop_label(prop)] = (v, trim_sweep(v, airspeeds, gamma_rad, progress=cb, **kw))
    return out


def best_props(results: dict, method: str = "ocv", cruise_mps: float = 13.0) -> dict:
    """Which propeller is best where.

    Returns ``{"axial": label of least hover power, "forward": label of greatest range over the
    sweep, "cruise": label of greatest range at ``cruise_mps``, "table": {...}}``.
    """
    table = {}
    for label, (v, pts) in results.items():
        hover = [p for p in pts if p.success and p.airspeed_mps == 0.0]
        ranges = [(range_m(v, p, method), p.airspeed_mps) for p in pts if p.success and p.airspeed_mps > 0]
        at = [range_m(v, p, method) for p in pts if p.success and abs(p.airspeed_mps - cruise_mps) < 1e-9]
        best_r = max(ranges) if ranges else (float("nan"), float("nan"))
        table[label] = {
            "hover_power_W": hover[0].electrical_power_W if hover else float("nan"),
            "hover_endurance_min": (endurance_s(v, hover[0].electrical_power_W, method) / 60.0
                                    if hover else float("nan")),
            "max_range_km": best_r[0] / 1000.0, "max_range_at_mps": best_r[1],
            "range_at_cruise_km": at[0] / 1000.0 if at else float("nan"),
        }

    def pick(key, largest):
        vals = [(t[key], k) for k, t in table.items() if np.isfinite(t[key])]
        if not vals:
            return None
        best = (max if largest else min)(vals)
        ties = [k for v, k in vals if abs(v - best[0]) <= 1e-3 * abs(best[0])]
        return best[1] if len(ties) == 1 else "tie: " + "/".join(ties)
    return {"axial": pick("hover_power_W", False), "forward": pick("max_range_km", True),
            "cruise": pick("range_at_cruise_km", True), "table": table}


# ---------------------------------------------------------------- figures
#: what the trim and performance figures rest on, printed under them and in the summary
CAVEAT = ("Caveat: the wing strips use 2-D section data (airfoil tables): no induced drag, no finite-wing "
          "lift slope. Wing-borne power is therefore low, so range and endurance are optimistic and the speed "
          "of best range is biased low (the missing induced drag grows as the speed falls); trim angles of "
          "attack are low. No reserve, no wind.")


def comparison_figures(results: dict, vehicle_name: str, method: str = "ocv", source: str | None = None,
                       when: str | None = None) -> dict:
    """Thesis-style figures (figs. 18-19) as matplotlib Figures by file name: attitude, wing angle
    of attack and power versus airspeed (``trim_<vehicle>_attitude.png``), range and endurance
    (``trim_<vehicle>_range.png``), one curve per propeller; failed points are gaps.  Each carries
    :data:`CAVEAT` as a footnote."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sitl.tools.figures import footnote, label, now_text, title

    source = source or "python -m autopilot.design.trim"
    when = when or now_text()

    def series(pts, f):
        return np.array([f(p) if p.success else np.nan for p in pts])
    figs = {}
    fig, ax = plt.subplots(3, 1, figsize=(7.5, 10), sharex=True, constrained_layout=True)
    for i, (lab, (v, pts)) in enumerate(results.items()):
        V = np.array([p.airspeed_mps for p in pts])
        c = f"C{i}"
        ax[0].plot(V, series(pts, lambda p: p.pitch_deg), c, marker=".", label=lab)
        ax[1].plot(V, series(pts, lambda p: p.wing_alpha_deg), c, marker=".", label=lab)
        ax[2].plot(V, series(pts, lambda p: p.electrical_power_W), c, marker=".", label=lab)
    ax[0].set(ylabel=label("pitch of body x above horizon", "deg"), title="attitude")
    ax[1].set(ylabel=label("main-wing angle of attack", "deg"), title="main-wing angle of attack")
    ax[2].set(ylabel=label("electrical power", "W"), xlabel=label("airspeed", "m/s"), title="electrical power")
    for a in ax:
        a.grid(True, alpha=0.4)
        a.legend(fontsize=8)
    title(fig, "trim vs airspeed", vehicle_name, when, source)
    footnote(fig, CAVEAT)
    figs[f"trim_{vehicle_name}_attitude.png"] = fig

    fig, ax = plt.subplots(2, 1, figsize=(7.5, 7.5), sharex=True, constrained_layout=True)
    for i, (lab, (v, pts)) in enumerate(results.items()):
        V = np.array([p.airspeed_mps for p in pts])
        c = f"C{i}"
        ax[0].plot(V, series(pts, lambda p: range_m(v, p, method) / 1000.0), c, marker=".", label=lab)
        ax[1].plot(V, series(pts, lambda p: endurance_s(v, p.electrical_power_W, method) / 60.0), c,
                   marker=".", label=lab)
    ax[0].set(ylabel=label("range", "km"), title="range (along the flight path)")
    ax[1].set(ylabel=label("endurance", "min"), xlabel=label("airspeed", "m/s"), title="endurance")
    for a in ax:
        a.grid(True, alpha=0.4)
        a.legend(fontsize=8)
    title(fig, f"range and endurance ({method} energy)", vehicle_name, when, source)
    footnote(fig, CAVEAT)
    figs[f"trim_{vehicle_name}_range.png"] = fig
    return figs


def plot_comparison(results: dict, out_dir, vehicle_name: str, method: str = "ocv",
                    source: str | None = None) -> list[Path]:
    """Write :func:`comparison_figures` into ``out_dir`` as PNG; returns the paths."""
    import matplotlib.pyplot as plt
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in comparison_figures(results, vehicle_name, method, source).items():
        paths.append(out_dir / name)
        fig.savefig(paths[-1], dpi=90)
        plt.close(fig)
    return paths


# ---------------------------------------------------------------- command line
def parse_airspeeds(text: str) -> list[float]:
    """``start:stop:step`` (stop included) or a comma list; every speed finite and >= 0."""
    def bad():
        return ParamError("--airspeeds", text, "start:stop:step or a comma list of airspeeds >= 0 (m/s)")
    try:
        if ":" in text:
            parts = [float(t) for t in text.split(":")]
            if len(parts) != 3:
                raise bad()
            a, b, h = parts
            if not (h > 0 and b >= a):
                raise bad()
            n = int(math.floor((b - a) / h + 1e-9))
            speeds = [a + i * h for i in range(n + 1)]
        else:
            speeds = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise bad() from None
    if not speeds or any(not (math.isfinite(v) and v >= 0.0) for v in speeds) or len(speeds) > 10000:
        raise bad()
    return speeds


class _Progress:
    """tqdm if installed, else a one-line bar on stderr."""

    def __init__(self, total: int, enabled: bool = True):
        self.total, self.done, self.enabled = total, 0, enabled
        self.t0 = time.perf_counter()
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm
                self.bar = tqdm(total=total, unit="pt", file=sys.stderr)
            except ImportError:
                pass

    def __call__(self, label, i, n):
        if not self.enabled:
            return
        self.done += 1
        if self.bar is not None:
            self.bar.set_description(label)
            self.bar.update(1)
            return
        if not sys.stderr.isatty():
            if i == n:
                sys.stderr.write(f"{label}: {n} points done ({self.done}/{self.total}, "
                                 f"{time.perf_counter() - self.t0:.1f} s)\n")
            return
        w = 30
        f = self.done / max(1, self.total)
        sys.stderr.write(f"\r[{'#' * int(w * f):{w}s}] {self.done}/{self.total} {label:28s} "
                         f"{time.perf_counter() - self.t0:6.1f} s")
        if self.done == self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _summary(results, method, speeds=(0.0, 5.0, 10.0, 13.0, 20.0, 25.0)) -> list[str]:
    lines = []
    for label, (v, pts) in results.items():
        lines.append(f"  {label}:")
        for s in speeds:
            for p in pts:
                if abs(p.airspeed_mps - s) < 1e-9:
                    if p.success:
                        r = range_m(v, p, method) / 1000.0
                        lines.append(f"    {s:5.1f} m/s  pitch {p.pitch_deg:6.2f} deg  alpha {p.wing_alpha_deg:6.2f} deg"
                                     f"  P {p.electrical_power_W:7.1f} W  range {r:6.2f} km")
                    else:
                        lines.append(f"    {s:5.1f} m/s  {p.message}")
    return lines


def main(argv=None) -> int:
    from sitl.physics.vehicle import VEHICLES, load_vehicle

    ap = cli.ArgumentParser(
        prog="python -m autopilot.design.trim",
        description="Trim sweep versus airspeed, range/endurance and propeller comparison (docs/trim.md).")
    ap.add_argument("--vehicle", default="hybrid_quadrotor",
                    help=f"vehicle name {VEHICLES} (comma list allowed) or a vehicle parameter file")
    ap.add_argument("--airspeeds", default="0:25:1", help="start:stop:step (stop included) or a comma list, m/s")
    ap.add_argument("--gamma-deg", type=cli.number(-90.0, 90.0, unit="deg"), default=0.0,
                    help="flight-path angle, climb positive (deg)")
    ap.add_argument("--heading-deg", type=cli.number(-360.0, 360.0, unit="deg"), default=0.0, help="course (deg)")
    ap.add_argument("--altitude", type=cli.number(-400.0, 10000.0, unit="m"), default=30.0,
                    help="height above home for the density (m)")
    ap.add_argument("--props", default="",
                    help="comma list of propeller files for the lift rotors (default: the vehicle's own)")
    ap.add_argument("--rotors", default="", help="comma list of rotor names to swap instead of the lift rotors")
    ap.add_argument("--energy", choices=("ocv", "nominal"), default="ocv",
                    help="battery energy rule: OCV curve with internal loss and cut-off (default), or 3.7 V/cell")
    ap.add_argument("--no-multistart", action="store_true",
                    help="continuation only (no wing-borne / blended starts at each airspeed)")
    ap.add_argument("--out", type=cli.output_dir, default=Path("runs/trim"), metavar="DIR",
                    help="output folder (default runs/trim)")
    ap.add_argument("--no-plots", action="store_true", help="CSV only")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)

    def run():
        speeds = parse_airspeeds(args.airspeeds)
        vehicles = [load_vehicle(resolve_vehicle(n.strip(), "--vehicle")) for n in args.vehicle.split(",") if n.strip()]
        if not vehicles:
            raise ParamError("--vehicle", args.vehicle, "at least one vehicle")
        rot = [r.strip() for r in args.rotors.split(",") if r.strip()] or None
        props_arg = [p.strip() for p in args.props.split(",") if p.strip()]
        for p in props_arg:
            find_param_file(p, "propellers", source="--props")          # fail early, one line
        out = cli.make_output_dir(args.out, "--out")
        total = len(speeds) * sum(max(1, len(props_arg)) for _ in vehicles)
        bar = _Progress(total, not args.quiet)
        t0 = time.perf_counter()
        report = []
        for v in vehicles:
            if props_arg:
                props = props_arg
            else:
                from sitl.physics.equilibrium import lift_rotors
                k = lift_rotors(v)[0] if rot is None else [r.name for r in v.params.rotors].index(rot[0])
                props = [v.params.rotors[k].propeller]
            results = prop_comparison(v, props, speeds, math.radians(args.gamma_deg), rotors=rot,
                                      progress=lambda lab, i, n, _v=v.params.name: bar(f"{_v} {lab}", i, n),
                                      heading_rad=math.radians(args.heading_deg), altitude_m=args.altitude,
                                      multistart=not args.no_multistart)
            files = []
            for label, (vv, pts) in results.items():
                files.append(write_csv(performance_rows(vv, pts, args.energy, label),
                                       out / f"trim_{v.params.name}_{label}.csv"))
            if not args.no_plots:
                files += plot_comparison(results, out, v.params.name, args.energy,
                                         source=f"python -m autopilot.design.trim, gamma {args.gamma_deg:g} deg, "
                                                f"altitude {args.altitude:g} m")
            best = best_props(results, args.energy)
            report.append(f"{v.params.name} (gamma {args.gamma_deg:g} deg, {args.energy} energy "
                          f"{usable_energy_J(v, args.energy) / 3600.0:.0f} Wh):")
            report += _summary(results, args.energy)
            n_ok = sum(p.success for _, pts in results.values() for p in pts)
            n_all = sum(len(pts) for _, pts in results.values())
            report.append(f"  trimmed {n_ok}/{n_all} points; best in axial flight (least hover power): "
                          f"{best['axial']}; best range in forward flight: {best['forward']} "
                          f"(at 13 m/s: {best['cruise']})")
            for label, t in best["table"].items():
                report.append(f"    {label:14s} hover {t['hover_power_W']:7.1f} W ({t['hover_endurance_min']:5.1f} min)"
                              f"  max range {t['max_range_km']:6.2f} km at {t['max_range_at_mps']:g} m/s"
                              f"  range at 13 m/s {t['range_at_cruise_km']:6.2f} km")
            report.append("  wrote " + ", ".join(str(f) for f in files))
        bar.close()
        import textwrap
        report += textwrap.wrap(CAVEAT, 100)
        print("\n".join(report))
        print(f"{total} trim points in {time.perf_counter() - t0:.2f} s")
        return 0
    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
