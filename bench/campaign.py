"""Campaign throughput: flights per minute of the thesis-length leg with 1 and 2 Dask workers.

``python -m bench.campaign [--runs N] [--workers 1,2] [--chunk K]`` flies the first N runs of
``params/campaigns/thesis_wind_mass.toml`` (the tail-sitter's 150 m thesis leg from hover under
wind, turbulence and mass variation, about 30-40 s simulated each) in this process and on a
``LocalCluster`` of each worker count, and prints flights per minute, the speed-up over one
worker, and the time 1000 such legs would take (the target: under 5 minutes on 2 cores).
Cluster start-up (worker processes importing the project and loading the cached kernels, a
few seconds) is timed apart: each worker first flies one warm-up run.  Each configuration also
prints the CPU time per flight of the threads that flew them, and the load average: on a shared
machine the wall-clock figures are only as good as the cores left free.  The results of every
worker count are compared with the serial ones (they must be equal, bit for bit).
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):    # as the campaign runner
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import logging  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

from autopilot.campaign.execute import chunks_of  # noqa: E402
from autopilot.campaign.run import fly_chunk, fly_run  # noqa: E402
from autopilot.campaign.spec import CAMPAIGNS_DIR, load_spec  # noqa: E402


def _warm(spec):
    fly_run(spec, 0)
    return True


def _timed_chunk(spec, indices):
    """:func:`fly_chunk`'s rows and the CPU time of the thread that flew them (s)."""
    t0 = time.thread_time()
    rows = [r.row for r in fly_chunk(spec, indices)]
    return rows, time.thread_time() - t0


def _load() -> str:
    try:
        return f"load average {os.getloadavg()[0]:.2f}"
    except OSError:
        return "load average unknown"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.campaign", description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=60, help="runs per configuration (default 60)")
    ap.add_argument("--workers", default="1,2", help="worker counts, comma-separated (default 1,2)")
    ap.add_argument("--chunk", type=int, default=None, help="runs per task (default: as the campaign runner)")
    ap.add_argument("--no-serial", action="store_true", help="skip the in-process reference")
    args = ap.parse_args(argv)
    from distributed import Client, LocalCluster

    spec = load_spec(CAMPAIGNS_DIR / "thesis_wind_mass.toml", runs=args.runs)
    n = spec.runs
    print(f"bench.campaign: {n} runs of {CAMPAIGNS_DIR.name}/thesis_wind_mass.toml (tail-sitter, 150 m from hover)")
    rows = {}
    reference = None
    cpu = {}
    if not args.no_serial:
        _warm(spec)
        t0 = time.perf_counter()
        reference, cpu[0] = _timed_chunk(spec, range(n))
        wall = time.perf_counter() - t0
        sim = sum(r["flight_time_s"] or 0.0 for r in reference) / n
        rows[0] = n / wall * 60.0
        print(f"  in-process: {wall:6.1f} s, {rows[0]:6.1f} flights/min, {cpu[0] / n:.3f} s CPU per flight "
              f"({sim:.1f} s simulated per flight, {sim * n / wall:.0f}x real time; {_load()})")
    for w in [int(s) for s in args.workers.split(",") if s.strip()]:
        t0 = time.perf_counter()
        warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
        with LocalCluster(n_workers=w, threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=logging.CRITICAL) as cluster, Client(cluster) as client:
            client.run(_warm, spec)
            start = time.perf_counter() - t0
            t1 = time.perf_counter()
            futs = [client.submit(_timed_chunk, spec, c, pure=False) for c in chunks_of(list(range(n)), w, args.chunk)]
            done = [f.result() for f in futs]
            wall = time.perf_counter() - t1
        got = [r for rows_, _ in done for r in rows_]
        cpu[w] = sum(c for _, c in done)
        rows[w] = n / wall * 60.0
        same = "" if reference is None else ("; results equal the in-process ones" if got == reference
                                             else "; RESULTS DIFFER from the in-process ones (another code version?)")
        print(f"  {w} worker{'s' if w > 1 else ' '}: {wall:6.1f} s, {rows[w]:6.1f} flights/min, {cpu[w] / n:.3f} s CPU "
              f"per flight (cluster start and warm-up {start:.1f} s; {_load()}){same}")
    ws = sorted(k for k in rows if k > 0)
    if ws:
        best = ws[-1]
        if 1 in rows and best > 1:
            print(f"  speed-up {best} workers / 1 worker: {rows[best] / rows[1]:.2f}x "
                  f"({rows[best] / rows[1] / best:.0%} of linear)")
        print(f"  1000 such legs on {best} worker{'s' if best > 1 else ''}: {1000 / rows[best]:.1f} min "
              f"(target: under 5 min on 2 cores); at its CPU time per flight, {best} free cores would take "
              f"{1000 * cpu[best] / n / best / 60:.1f} min")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
