"""Campaign results: the merged Parquet tables, the summary (Markdown and CSV) and the figures.

``runs.parquet`` (one row per run), ``legs.parquet`` (one row per leg, take-off and landing
included, ``kind`` tells) and ``tracks.parquet`` (every run's position at ``[output] track_hz``)
are the parts merged, ordered by run (and leg, time) and limited to the campaign's run count.
``summary.md`` / ``summary.csv`` hold the outcome rates, the goto legs' pass rate per envelope
criterion, percentiles of the leg and run figures, and the worst runs with their index and
seeds (``worst_runs.csv``); the figures are ``histograms.png``, ``failure_vs_wind.png``,
``tracks.png`` and ``worst_runs.png`` (the worst runs re-flown for their time histories).
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from autopilot.campaign.execute import part_dirs, schema
from autopilot.campaign.metrics import CRITERIA, LEG_COLUMNS, OUTCOMES, TRACK_COLUMNS, run_columns
from autopilot.campaign.spec import CampaignSpec

__all__ = ["merge", "write_report", "load_tables", "worst_runs", "PERCENTILES"]

PERCENTILES = (5, 50, 90, 95, 99)
_RANK = {"crashed": 4, "timeout": 3, "error": 2, "arrived": 0}


# ---------------------------------------------------------------- tables
def merge(spec: CampaignSpec, out) -> dict:
    """Merge the parts into ``runs.parquet``, ``legs.parquet`` and ``tracks.parquet`` (runs below
    the spec's run count, each once, ordered); returns the three tables by name."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq
    out = Path(out)
    schemas = {"runs": schema(run_columns(spec)), "legs": schema(LEG_COLUMNS), "tracks": schema(TRACK_COLUMNS)}
    pieces = {k: [] for k in schemas}
    seen = np.zeros(0, dtype=np.int64)
    for p in part_dirs(out):
        runs = pq.read_table(p / "runs.parquet")
        r = np.asarray(runs.column("run").to_numpy(zero_copy_only=False), dtype=np.int64)
        keep = set(int(i) for i in r if i < spec.runs) - set(seen.tolist())
        if not keep:
            continue
        seen = np.concatenate([seen, np.fromiter(keep, dtype=np.int64)])
        ks = pa.array(sorted(keep), type=pa.int64())
        for k in schemas:
            t = runs if k == "runs" else pq.read_table(p / f"{k}.parquet")
            t = t.filter(pc.is_in(t.column("run"), value_set=ks))
            for f in schemas[k]:           # a column added since the part was written: null there
                if f.name not in t.column_names:
                    t = t.append_column(f.name, pa.nulls(t.num_rows, type=f.type))
            pieces[k].append(t.select(schemas[k].names).cast(schemas[k]))
    order = {"runs": [("run", "ascending")], "legs": [("run", "ascending"), ("leg", "ascending")],
             "tracks": [("run", "ascending"), ("t_s", "ascending")]}
    tables = {}
    for k, s in schemas.items():
        t = pa.concat_tables(pieces[k]) if pieces[k] else s.empty_table()
        t = t.sort_by(order[k])
        pq.write_table(t, out / f"{k}.parquet")
        tables[k] = t
    return tables


def load_tables(out) -> dict:
    """The merged tables of a campaign folder, as numpy columns by name."""
    import pyarrow.parquet as pq
    return {k: _columns(pq.read_table(Path(out) / f"{k}.parquet")) for k in ("runs", "legs", "tracks")}


def _columns(t) -> dict:
    import pyarrow as pa
    cols = {}
    for name in t.column_names:
        c = t.column(name)
        if pa.types.is_floating(c.type):
            cols[name] = c.to_numpy(zero_copy_only=False).astype(float)
        elif pa.types.is_integer(c.type):
            vals = c.to_pylist()
            cols[name] = np.array([np.nan if v is None else v for v in vals], dtype=float) \
                if any(v is None for v in vals) else np.array(vals, dtype=np.int64)
        else:
            cols[name] = np.array(c.to_pylist(), dtype=object)
    return cols


# ---------------------------------------------------------------- statistics
def _finite(a) -> np.ndarray:
    a = np.asarray([np.nan if v is None else v for v in a], dtype=float)
    return a[np.isfinite(a)]


def _stats(a) -> dict:
    a = _finite(a)
    if not a.size:
        return {}
    d = {"n": a.size, "min": float(a.min())}
    d.update({f"p{p}": float(np.percentile(a, p)) for p in PERCENTILES})
    d["max"] = float(a.max())
    return d


def worst_runs(runs: dict, n: int) -> list[int]:
    """Positions of the ``n`` worst runs: crashed, then timed out, then errors, then by envelope
    legs failed, largest altitude loss and overshoot."""
    if not len(runs["run"]):
        return []

    def val(name, i):
        v = runs[name][i]
        return -math.inf if v is None or (isinstance(v, float) and not math.isfinite(v)) else float(v)

    def key(i):
        failed = val("legs_total", i) - val("legs_passed", i)
        return (_RANK.get(runs["outcome"][i], 1), failed, val("max_altitude_loss_m", i), val("max_overshoot_m", i))
    order = sorted(range(len(runs["run"])), key=key, reverse=True)
    return [i for i in order if key(i)[0] > 0 or key(i)[1] > 0][:n]


def _fmt(v, digits=3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, (float, np.floating)):
        return f"{v:.{digits}g}" if abs(v) < 1e5 else f"{v:.0f}"
    return str(v)


LEG_FIGURES = (("final_error_m", "final error (m)"), ("overshoot_m", "overshoot (m)"),
               ("altitude_loss_m", "altitude loss (m)"), ("min_height_m", "lowest height above ground (m)"),
               ("arrival_time_s", "arrival time (s)"), ("time_ratio", "arrival time / budget"))
RUN_FIGURES = (("flight_time_s", "flight time (s)"), ("energy_Wh", "energy used (Wh)"),
               ("min_battery_V", "lowest bus voltage (V)"), ("max_bank_deg", "largest wing bank (deg)"),
               ("max_tilt_deg", "largest tilt from hover (deg)"), ("final_soc", "final state of charge"))


def summarise(spec: CampaignSpec, runs: dict, legs: dict) -> dict:
    """Every number of the summary: outcome counts, criterion pass rates, percentiles, worst runs."""
    n = len(runs["run"])
    s = {"runs": n, "outcomes": {o: int(np.sum(runs["outcome"] == o)) for o in OUTCOMES}}
    s["all_passed"] = int(np.sum(runs["all_passed"] == True))  # noqa: E712 (object array)
    g = np.nonzero((legs["kind"] == "goto") & (legs["outcome"] != "not_flown") & (legs["outcome"] != "error"))[0] \
        if len(legs["run"]) else np.zeros(0, dtype=int)
    s["goto_legs"] = int(g.size)
    s["goto_outcomes"] = {o: int(np.sum(legs["outcome"][g] == o)) for o in ("arrived", "crashed", "timeout")}
    s["criteria"] = {c: int(np.sum(legs[c][g] == True)) for c in CRITERIA + ("passed",)}  # noqa: E712
    s["leg_stats"] = {c: _stats(legs[c][g]) for c, _ in LEG_FIGURES}
    s["run_stats"] = {c: _stats(runs[c]) for c, _ in RUN_FIGURES}
    tk = np.nonzero(legs["kind"] == "takeoff")[0] if len(legs["run"]) else []
    if len(tk):
        s["takeoff"] = {"legs": len(tk), "arrived": int(np.sum(legs["outcome"][tk] == "arrived")),
                        "time": _stats(legs["arrival_time_s"][tk])}
    ld = np.nonzero(legs["kind"] == "land")[0] if len(legs["run"]) else []
    if len(ld):
        s["land"] = {"legs": len(ld), "arrived": int(np.sum(legs["outcome"][ld] == "arrived")),
                     "error": _stats(runs["landing_error_m"])}
    errs: dict = {}
    for e in runs["error"]:
        if e:
            errs[e] = errs.get(e, 0) + 1
    s["errors"] = sorted(errs.items(), key=lambda kv: -kv[1])
    s["worst"] = worst_runs(runs, spec.output.worst_runs)
    return s


def _failed_criteria(legs: dict, run: int) -> str:
    idx = np.nonzero((legs["run"] == run) & (legs["kind"] == "goto"))[0]
    bad = []
    for c in CRITERIA:
        k = int(np.sum(legs[c][idx] == False))  # noqa: E712
        if k:
            bad.append(f"{c[5:]} x{k}")
    return ", ".join(bad) or "-"


def drawn_inputs(spec: CampaignSpec) -> list[tuple[str, str]]:
    """(key, distribution) of every key of the spec that is drawn per run."""
    import dataclasses
    from autopilot.campaign.spec import Dist
    out = []

    def walk(obj, prefix):
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            key = f"{prefix}{f.name}"
            if isinstance(v, Dist) and v.kind != "fixed":
                out.append((key, v.describe()))
            elif isinstance(v, tuple) and v and all(isinstance(d, Dist) for d in v):
                out.extend((f"{key}[{i}]", d.describe()) for i, d in enumerate(v) if d.kind != "fixed")
            elif isinstance(v, tuple) and v and all(isinstance(p, tuple) and len(p) == 2 for p in v) \
                    and f.name == "param":
                out.extend((f"{key}.{k}", d.describe()) for k, d in v if d.kind != "fixed")
            elif dataclasses.is_dataclass(v):
                walk(v, f"{key}.")
    walk(spec, "")
    return out


def write_summary(spec: CampaignSpec, out: Path, runs: dict, legs: dict, s: dict) -> list[Path]:
    env = spec.envelope
    n = max(s["runs"], 1)
    lines = [f"# Campaign summary: {spec.vehicle.rsplit('/', 1)[-1].removesuffix('.toml')}", ""]
    if spec.description:
        lines += [spec.description.strip(), ""]
    drawn = drawn_inputs(spec)
    if drawn:
        lines += ["Drawn per run: " + "; ".join(f"`{k}` {d}" for k, d in drawn) + ".", ""]
    faults = getattr(spec, "faults", None)
    if faults is not None:
        sched = "; ".join(f"{e.at_s:g} s `{e.param}` {e.value:g}" for e in faults.schedule) or "none"
        lines += ["Flown on the state estimator (from its convergence); sensor faults: " + sched + ".", ""]
    lines += [f"{s['runs']} of {spec.runs} runs, master seed {spec.seed}; runs flown from "
              f"{'the ground' if spec.scenario.on_ground else 'hover at ' + str(list(spec.scenario.start_ned))}; "
              f"{s['goto_legs']} goto legs flown.", "",
              "## Outcomes", "", "| outcome | runs | rate |", "|---|---|---|"]
    csv_rows = [("runs", "count", "", s["runs"])]
    for o in OUTCOMES:
        k = s["outcomes"][o]
        lines.append(f"| {o} | {k} | {k / n:.1%} |")
        csv_rows.append(("outcome", o, "rate", k / n))
    lines.append(f"| every goto within the envelope | {s['all_passed']} | {s['all_passed'] / n:.1%} |")
    csv_rows.append(("outcome", "all_passed", "rate", s["all_passed"] / n))
    if "takeoff" in s:
        t = s["takeoff"]
        lines += ["", f"Take-offs completed: {t['arrived']} of {t['legs']}"
                      + (f", median {t['time']['p50']:.1f} s." if t["time"] else ".")]
    if "land" in s:
        t = s["land"]
        lines += ["", f"Landings completed: {t['arrived']} of {t['legs']}"
                      + (f", touchdown {t['error']['p50']:.2f} m (median) from the point below the last target."
                         if t["error"] else ".")]
    gl = max(s["goto_legs"], 1)
    lines += ["", "## Goto legs against the envelope", "",
              f"Thresholds: arrival within {spec.scenario.arrival_radius_m:g} m held {spec.scenario.settle_s:g} s; "
              f"overshoot <= {env.max_overshoot_m:g} m; altitude loss <= {env.max_altitude_loss_m:g} m below the "
              f"lower of start and target; height >= {env.min_height_m:g} m; arrival time <= {env.time_factor:g} x "
              f"(the line at the ground speed {env.cruise_speed_mps:g} m/s of airspeed makes good in the steady "
              f"wind, the climb at {env.climb_rate_mps:g} m/s, and {env.transition_allowance_s:g} s).", "",
              "| criterion | legs passed | rate |", "|---|---|---|"]
    for c in CRITERIA + ("passed",):
        k = s["criteria"][c]
        name = "all criteria" if c == "passed" else c[5:].replace("_", " ")
        lines.append(f"| {name} | {k} of {s['goto_legs']} | {k / gl:.1%} |")
        csv_rows.append(("goto_legs", c, "rate", k / gl))
    go = s["goto_outcomes"]
    lines += ["", f"Goto legs arrived {go['arrived']}, crashed {go['crashed']}, timed out {go['timeout']}."]
    for title, stats, names in (("Goto legs", s["leg_stats"], LEG_FIGURES), ("Runs", s["run_stats"], RUN_FIGURES)):
        lines += ["", f"## {title}: percentiles", "",
                  "| quantity | n | min | " + " | ".join(f"p{p}" for p in PERCENTILES) + " | max |",
                  "|---|---|---|" + "---|" * len(PERCENTILES) + "---|"]
        for c, label in names:
            st = stats.get(c) or {}
            if not st:
                continue
            lines.append(f"| {label} | {st['n']} | " + " | ".join(_fmt(st[k]) for k in
                                                                  ["min"] + [f"p{p}" for p in PERCENTILES] + ["max"])
                         + " |")
            for k, v in st.items():
                csv_rows.append(("goto_legs" if title == "Goto legs" else "runs", c, k, v))
    worst = s["worst"]
    wrows = []
    if worst:
        lines += ["", "## Worst runs", "",
                  f"Replay one with `python -m autopilot.campaign replay {out} RUN`.", "",
                  "| run | seed | turbulence seed | outcome | goto legs passed | failed criteria | final error (m) | "
                  "overshoot (m) | altitude loss (m) | wind (m/s) | what happened |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for i in worst:
            run = int(runs["run"][i])
            what = runs["crash"][i] or runs["error"][i] or ""
            what = (what[:90] + "...") if len(what) > 93 else what
            fc = _failed_criteria(legs, run)
            lines.append(f"| {run} | {runs['master_seed'][i]} | {_fmt(runs['turbulence_seed'][i])} | "
                         f"{runs['outcome'][i]} | {_fmt(runs['legs_passed'][i])} of {_fmt(runs['legs_total'][i])} | "
                         f"{fc} | {_fmt(runs['final_error_m'][i])} | {_fmt(runs['max_overshoot_m'][i])} | "
                         f"{_fmt(runs['max_altitude_loss_m'][i])} | {_fmt(runs['wind_speed_mps'][i])} | "
                         f"{what.replace('|', '/') or '-'} |")
            wrows.append({"run": run, "master_seed": runs["master_seed"][i],
                          "turbulence_seed": runs["turbulence_seed"][i], "outcome": runs["outcome"][i],
                          "legs_passed": runs["legs_passed"][i], "legs_total": runs["legs_total"][i],
                          "failed_criteria": fc, "final_error_m": runs["final_error_m"][i],
                          "max_overshoot_m": runs["max_overshoot_m"][i],
                          "max_altitude_loss_m": runs["max_altitude_loss_m"][i],
                          "wind_speed_mps": runs["wind_speed_mps"][i], "what": what})
            csv_rows.append(("worst_runs", str(run), "outcome", runs["outcome"][i]))
    if s["errors"]:
        lines += ["", "## Errors", "", "| runs | error |", "|---|---|"]
        for e, k in s["errors"][:10]:
            lines.append(f"| {k} | {e.replace('|', '/')} |")
    lines.append("")
    paths = [out / "summary.md", out / "summary.csv", out / "worst_runs.csv"]
    paths[0].write_text("\n".join(lines))
    with open(paths[1], "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(("section", "quantity", "statistic", "value"))
        for r in csv_rows:
            w.writerow([_fmt(v, 6) if isinstance(v, float) else v for v in r])
    with open(paths[2], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["run", "master_seed", "turbulence_seed", "outcome", "legs_passed",
                                           "legs_total", "failed_criteria", "final_error_m", "max_overshoot_m",
                                           "max_altitude_loss_m", "wind_speed_mps", "what"])
        w.writeheader()
        for r in wrows:
            w.writerow({k: (_fmt(v, 6) if isinstance(v, float) else v) for k, v in r.items()})
    return paths


# ---------------------------------------------------------------- figures
_COLOURS = {"arrived": "tab:blue", "crashed": "tab:red", "timeout": "tab:orange", "error": "tab:gray"}


def _hist(ax, a, label, of="runs"):
    a = _finite(a)
    if a.size:
        ax.hist(a, bins=min(40, max(5, int(math.sqrt(a.size)) + 1)), color="tab:blue", alpha=0.8)
    ax.set(xlabel=label if label.endswith(")") else f"{label} (-)", ylabel=f"count ({of})")


def write_figures(spec: CampaignSpec, out: Path, tables: dict, s: dict) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sitl.tools.figures import now_text, title
    runs, legs, tracks = tables["runs"], tables["legs"], tables["tracks"]
    paths = []
    name = spec.vehicle.rsplit("/", 1)[-1].removesuffix(".toml")
    when, source = now_text(), f"campaign {out}"

    g = np.nonzero((legs["kind"] == "goto") & (legs["outcome"] != "not_flown"))[0] if len(legs["run"]) else []
    fig, axs = plt.subplots(3, 3, figsize=(12, 10), constrained_layout=True)
    for ax, (c, label) in zip(axs.flat[:6], LEG_FIGURES):
        _hist(ax, legs[c][g] if len(g) else [], f"goto leg {label}", "legs")
    for ax, (c, label) in zip(axs.flat[6:], RUN_FIGURES[:3]):
        _hist(ax, runs[c], f"run {label}")
    title(fig, f"{s['runs']} runs, {s['goto_legs']} goto legs", name, when, source)
    paths.append(out / "histograms.png")
    fig.savefig(paths[-1], dpi=80)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    w = np.asarray([np.nan if v is None else v for v in runs["wind_speed_mps"]], float)
    ok = np.isfinite(w)
    if ok.any():
        lo, hi = float(w[ok].min()), float(w[ok].max())
        edges = np.linspace(lo, hi if hi > lo else lo + 1.0, 9)
        idx = np.clip(np.digitize(w, edges) - 1, 0, len(edges) - 2)
        centres = 0.5 * (edges[1:] + edges[:-1])
        fail = runs["outcome"] != "arrived"
        env_fail = runs["all_passed"] != True  # noqa: E712
        rate, rate_env, count = [], [], []
        for b in range(len(centres)):
            m = ok & (idx == b)
            count.append(int(m.sum()))
            rate.append(fail[m].mean() if m.any() else np.nan)
            rate_env.append(env_fail[m].mean() if m.any() else np.nan)
        width = (edges[1] - edges[0]) * 0.4
        ax.bar(centres - width / 2, rate, width, label="run failed (crashed, timeout, error)", color="tab:red")
        ax.bar(centres + width / 2, rate_env, width, label="a goto outside the envelope", color="tab:orange")
        for c, r, k in zip(centres, rate_env, count):
            if k:
                ax.annotate(str(k), (c, 0 if not np.isfinite(r) else r), ha="center", va="bottom", fontsize=7)
        ax.set_ylim(0, 1.05)
        ax.legend(fontsize=8)
    ax.set(xlabel="steady wind speed (m/s)", ylabel="fraction of runs (-)", title="failures against wind "
           "(numbers: runs per bin)")
    title(fig, "failures against wind", name, when, source)
    paths.append(out / "failure_vs_wind.png")
    fig.savefig(paths[-1], dpi=80)
    plt.close(fig)

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 6), constrained_layout=True)
    shown = list(runs["run"][:spec.output.overlay_runs]) if spec.output.overlay_runs else []
    outcome = dict(zip(runs["run"].tolist(), runs["outcome"].tolist()))
    tr = tracks["run"]
    for o in ("arrived", "timeout", "crashed", "error"):
        first = True
        for r in shown:
            if outcome.get(r) != o:
                continue
            m = tr == r
            if not m.any():
                continue
            ax.plot(tracks["east_m"][m], tracks["north_m"][m], color=_COLOURS[o], lw=0.7, alpha=0.6,
                    label=o if first else None)
            ax2.plot(tracks["t_s"][m], -tracks["down_m"][m], color=_COLOURS[o], lw=0.7, alpha=0.6)
            first = False
    ax.set(xlabel="east (m)", ylabel="north (m)", title=f"tracks of {len(shown)} runs", aspect="equal")
    ax.legend(fontsize=8)
    ax2.set(xlabel="time (s)", ylabel="height above ground (m)", title="height")
    title(fig, "tracks", name, when, source)
    paths.append(out / "tracks.png")
    fig.savefig(paths[-1], dpi=80)
    plt.close(fig)

    worst = [int(runs["run"][i]) for i in s["worst"] if runs["outcome"][i] != "error"][:spec.output.replay_worst]
    if worst:
        fig = _worst_figure(spec, out, worst, plt)
        title(fig, f"the worst {len(worst)} runs, re-flown", name, when, source)
        paths.append(out / "worst_runs.png")
        fig.savefig(paths[-1], dpi=80)
        plt.close(fig)
    return paths


def _worst_figure(spec, out, worst, plt):
    from autopilot.campaign.metrics import dcm_rows
    from autopilot.campaign.run import fly_run
    fig, axs = plt.subplots(5, 1, figsize=(10, 13), sharex=True, constrained_layout=True)
    for run in worst:
        f = fly_run(spec, run, keep=True).flown
        if f is None or not len(f.t_s):
            continue
        tgt = np.full((len(f.t_s), 3), np.nan)
        for ev in f.legs:
            if ev.k1 >= ev.k0:
                tgt[ev.k0:ev.k1 + 1] = f.inputs.legs[ev.index].target
        R = dcm_rows(f.x[:, 6:10])
        v = np.einsum("nij,nj->ni", R, f.x[:, 3:6])
        tilt = np.degrees(np.arccos(np.clip(-(R[:, 2, :] @ f.hover_up_body), -1, 1)))
        line, = axs[0].plot(f.t_s, np.linalg.norm(f.x[:, 0:3] - tgt, axis=1), lw=0.9, label=f"run {run}")
        c = line.get_color()
        axs[1].plot(f.t_s, -f.x[:, 2], color=c, lw=0.9)
        axs[1].plot(f.t_s, -tgt[:, 2], color=c, lw=0.6, ls="--")
        axs[2].plot(f.t_s, np.hypot(v[:, 0], v[:, 1]), color=c, lw=0.9)
        axs[3].plot(f.t_s, tilt, color=c, lw=0.9)
        axs[3].plot(f.t_s, np.degrees(np.arcsin(np.clip(R[:, 2, 1], -1, 1))), color=c, lw=0.6, ls=":")
        axs[4].plot(f.t_s, f.battery[:, 0], color=c, lw=0.9)
    axs[0].set(ylabel="distance (m)", title="distance to the current leg's target", yscale="symlog")
    axs[0].legend(fontsize=8)
    axs[1].set(ylabel="height above ground (m)", title="height above ground (dashed: the leg's target)")
    axs[2].set(ylabel="ground speed (m/s)", title="ground speed")
    axs[3].set(ylabel="angle (deg)", title="tilt from the hover attitude (dotted: wing bank)")
    axs[4].set(ylabel="bus voltage (V)", xlabel="time (s)", title="bus voltage")
    return fig


def write_report(spec: CampaignSpec, out, figures: bool = True) -> dict:
    """Merge the parts and write the summary (and figures); returns the summary numbers, with
    ``paths`` the files written."""
    out = Path(out)
    tables = merge(spec, out)
    cols = {k: _columns(t) for k, t in tables.items()}
    s = summarise(spec, cols["runs"], cols["legs"])
    paths = [out / f"{k}.parquet" for k in ("runs", "legs", "tracks")]
    paths += write_summary(spec, out, cols["runs"], cols["legs"], s)
    if figures:
        paths += write_figures(spec, out, cols, s)
    s["paths"] = paths
    return s
