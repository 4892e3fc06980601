"""``python -m autopilot.campaign replay DIR RUN [--out DIR2]``: re-fly one run of a campaign.

A run is a pure function of (spec, run index), so the replay flies exactly what the campaign
flew (its row is compared with the one in ``DIR/runs.parquet``) and keeps the whole
controller-rate history: ``DIR2/truth.csv`` (as ``python -m autopilot.fly`` writes it),
``path.png``, ``time_histories.png`` (and ``surfaces.png``), ``run.json`` (the run's row and its
legs' rows).  ``DIR`` may also be a spec file (``replay SPEC.toml RUN``).  ``DIR2`` defaults to
``DIR/replay/run-RUN``.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from sitl import cli
from sitl.physics.params import ParamError, load_toml, main_guard

from autopilot.campaign.spec import CampaignSpec, find_spec, load_spec, parse_spec

__all__ = ["campaign_spec", "replay", "main"]


def campaign_spec(path) -> tuple[CampaignSpec, Path | None]:
    """The spec of a campaign folder (its ``spec.toml``, the vehicle as the campaign resolved it)
    or of a spec file; and the folder (None for a spec file)."""
    p = Path(path)
    if p.is_dir():
        meta_path, spec_path = p / "campaign.json", p / "spec.toml"
        if not meta_path.is_file() or not spec_path.is_file():
            raise ParamError(str(p), "<folder>", "a campaign folder (with campaign.json and spec.toml)")
        meta = json.loads(meta_path.read_text())
        data = load_toml(spec_path)
        data["vehicle"] = meta["spec"]["vehicle"]
        data["runs"] = int(meta.get("runs", data.get("runs", 1)))
        return parse_spec(data, str(spec_path), spec_path.parent), p
    return load_spec(find_spec(p)), None


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def replay(path, run: int, out=None, figures: bool = True, say=print) -> dict:
    """Re-fly run ``run`` of a campaign folder (or spec file) into ``out``; returns its row, legs and the paths."""
    from autopilot.fly import plot_flight
    from autopilot.campaign.run import fly_run
    spec, folder = campaign_spec(path)
    if not 0 <= run < 10_000_000:
        raise ParamError("RUN", str(run), "a run index in [0, 10000000)")
    res = fly_run(spec, run, keep=True)
    out = Path(out) if out is not None else (folder or Path("runs") / "campaign-replay") / "replay" / f"run-{run}"
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    if res.flown is not None and len(res.flown.t_s):
        f = res.flown.flight()
        paths.append(f.to_csv(out / "truth.csv"))
        if figures:
            paths += plot_flight(f, out, source=f"campaign {folder or path}, run {run} (replay)")
    (out / "run.json").write_text(json.dumps({"run": res.row, "legs": res.legs}, indent=1))
    paths.append(out / "run.json")
    match = None
    if folder is not None and (folder / "runs.parquet").is_file():
        import pyarrow.parquet as pq
        t = pq.read_table(folder / "runs.parquet")
        rows = [r for r in t.to_pylist() if r["run"] == run]
        if rows:
            stored = rows[0]
            match = [k for k in res.row if not _same(res.row[k], stored.get(k))]
    row = res.row
    say(f"run {run}: {row['outcome']}" + (f" ({row['error'] or row['crash']})" if row["error"] or row["crash"] else "")
        + f", {row['legs_arrived']} of {row['legs_total']} goto legs arrived, {row['legs_passed']} within the envelope")
    for leg in res.legs:
        bits = [f"leg {leg['leg']} {leg['kind']}: {leg['outcome']}"]
        for k, unit in (("distance_m", "m"), ("arrival_time_s", "s"), ("final_error_m", "m error"),
                        ("overshoot_m", "m overshoot"), ("altitude_loss_m", "m altitude loss")):
            if leg.get(k) is not None:
                bits.append(f"{leg[k]:.1f} {unit}" if k != "final_error_m" else f"{leg[k]:.2f} {unit}")
        say("  " + ", ".join(bits))
    if match is not None:
        say("matches the campaign's record" if not match else
            f"differs from the campaign's record in {', '.join(match[:8])} (another project version?)")
    say(f"wrote {', '.join(str(p) for p in paths)}")
    return {"row": res.row, "legs": res.legs, "paths": paths, "differs": match}


def main(argv=None, prog: str = "python -m autopilot.campaign replay") -> int:
    ap = cli.ArgumentParser(prog=prog, description=__doc__.splitlines()[0].split(": ", 1)[1])
    ap.add_argument("campaign", metavar="DIR", type=cli.path_text, help="a campaign folder (or a spec file)")
    ap.add_argument("run", metavar="RUN", type=cli.number(0, integer=True), help="the run index")
    ap.add_argument("--out", type=cli.output_dir, default=None, metavar="DIR2",
                    help="output folder (default DIR/replay/run-RUN)")
    ap.add_argument("--no-figures", action="store_true", help="write truth.csv and run.json only")
    args = ap.parse_args(argv)

    def go():
        if args.out is not None:
            cli.make_output_dir(args.out, "--out")
        return replay(args.campaign, args.run, args.out, not args.no_figures) and 0
    return main_guard(go)


if __name__ == "__main__":
    sys.exit(main(prog="python -m autopilot.campaign.replay"))
