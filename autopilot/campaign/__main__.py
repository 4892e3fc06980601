"""``python -m autopilot.campaign SPEC.toml --out DIR``: Monte Carlo flights, on Dask.

Flies every run of the spec (serially, on a local Dask cluster, or on a Dask scheduler given by
address), writes them to DIR as they finish (Ctrl-C keeps them; the same command resumes), then
merges the tables and writes the summary and figures.  ``python -m autopilot.campaign replay DIR
RUN`` re-flies one run.  ``docs/campaigns.md`` is the manual.
"""
from __future__ import annotations

import os

# One BLAS thread (unless the environment says otherwise), set before numpy is first imported:
# a flight's many small matrix products run 25-35 % slower with OpenBLAS's thread pool, which
# also competes with the other worker processes for the cores.  Dask's worker processes get
# the same setting from the nanny.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from sitl import cli  # noqa: E402
from sitl.physics.params import main_guard  # noqa: E402

EPILOG = """\
examples:
  python -m autopilot.campaign thesis_wind_mass --out runs/campaigns/thesis --runs 200
      the shipped spec params/campaigns/thesis_wind_mass.toml, 200 runs on a local cluster (one worker per CPU)
  python -m autopilot.campaign params/campaigns/envelope_hybrid_plane.toml --out runs/campaigns/plane --workers 2
  python -m autopilot.campaign my_spec.toml --out runs/c1 --scheduler tcp://10.0.0.5:8786
      on a running Dask cluster (dask scheduler / dask worker tcp://10.0.0.5:8786 on the machines)
  python -m autopilot.campaign my_spec.toml --out runs/c1 --serial
  python -m autopilot.campaign replay runs/c1 17
      re-fly run 17: truth.csv and the usual figures in runs/c1/replay/run-17

output (DIR): runs.parquet (one row per run), legs.parquet (one row per leg), tracks.parquet,
summary.md, summary.csv, worst_runs.csv, figures (*.png), spec.toml, campaign.json, parts/.
exit status: 0 done, 1 a Dask task failed (a worker lost...), 2 bad spec or arguments, 130 interrupted
(rerun the same command to resume).
"""


def _workers(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--workers needs a number of processes, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError("--workers must be >= 0 (0: in this process)")
    return v


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = cli.ArgumentParser(prog="python -m autopilot.campaign", description=__doc__.splitlines()[0].split(": ", 1)[1],
                            epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("spec", metavar="SPEC.toml", type=cli.path_text,
                    help="the campaign spec (a file, or the name of one in params/campaigns/)")
    ap.add_argument("--out", metavar="DIR", type=cli.output_dir, default=None,
                    help="output folder (default runs/campaigns/<spec name>); rerun with the same folder to resume")
    ap.add_argument("--workers", type=_workers, default=None, metavar="N",
                    help=f"local worker processes (default: one per CPU, here {os.cpu_count()}); 0 = in this process")
    ap.add_argument("--serial", action="store_true", help="fly in this process (as --workers 0)")
    ap.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="a running Dask scheduler (tcp://HOST:8786) whose workers fly the runs; every worker needs "
                         "the same project version installed")
    ap.add_argument("--runs", type=_positive, default=None, metavar="N", help="fly N runs instead of the spec's number")
    ap.add_argument("--chunk", type=_positive, default=None, metavar="K",
                    help="runs per Dask task (default: about 8 tasks per worker, at most 10 runs each)")
    ap.add_argument("--no-figures", action="store_true", help="write the tables and the summary, no figures")
    ap.add_argument("--quiet", action="store_true", help="no progress bar, only errors and the result")
    return ap


def _report(spec, out, figures: bool, say) -> dict:
    from autopilot.campaign.report import write_report
    s = write_report(spec, out, figures=figures)
    n = max(s["runs"], 1)
    o = s["outcomes"]
    say(f"{s['runs']} runs: " + ", ".join(f"{k} {v} ({v / n:.0%})" for k, v in o.items() if v or k == "arrived"))
    if s["goto_legs"]:
        c = s["criteria"]
        say(f"goto legs within the envelope: {c['passed']} of {s['goto_legs']} ({c['passed'] / s['goto_legs']:.0%}); "
            + ", ".join(f"{k[5:]} {v / s['goto_legs']:.0%}" for k, v in c.items() if k != "passed"))
    say(f"wrote {out}/summary.md and {len(s['paths'])} files in {out}")
    return s


def run(argv=None) -> int:
    args = build_parser().parse_args(argv)
    say = print

    def go():
        from autopilot.campaign.execute import Interrupted, TaskFailed, run_campaign
        from autopilot.campaign.spec import find_spec, load_spec
        path = find_spec(args.spec)
        spec = load_spec(path, runs=args.runs)
        out = cli.make_output_dir(args.out if args.out else Path("runs") / "campaigns" / path.stem, "--out")
        workers = 0 if args.serial else args.workers
        try:
            res = run_campaign(spec, out, workers=workers, scheduler=args.scheduler, chunk=args.chunk,
                               spec_text=path.read_text(), progress=not args.quiet, say=say)
        except Interrupted as exc:
            print(exc, file=sys.stderr)
            try:
                _report(spec, out, False, say)
            except Exception:            # a second Ctrl-C, a half-written file: the parts are safe
                pass
            return 130
        except TaskFailed as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        if res["flown"]:
            rate = res["flown"] / res["wall_s"] * 60.0 if res["wall_s"] > 0 else float("inf")
            say(f"flew {res['flown']} runs in {res['wall_s']:.1f} s ({rate:.0f} flights per minute)"
                + (f"; {res['skipped']} were already done" if res["skipped"] else ""))
        elif res["skipped"]:
            say(f"all {res['skipped']} runs already in {out}")
        _report(spec, out, not args.no_figures, say)
        return 0
    try:
        return main_guard(go)
    except KeyboardInterrupt:             # while writing the report
        print("interrupted", file=sys.stderr)
        return 130


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "replay":
        from autopilot.campaign.replay import main as replay_main
        return replay_main(argv[1:])
    return run(argv)


if __name__ == "__main__":
    sys.exit(main())
