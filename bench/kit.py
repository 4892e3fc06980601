"""Test-kit benchmark: the example suite of docs/testing-your-ground-station.md, stepped and paced.

Run ``python -m bench.kit`` (``--speedup 5`` the paced run's speed-up, ``--repeats 1`` runs of
each).  It copies ``examples/test_my_gcs.py`` to a temporary folder outside the repository and
runs its ten tests that follow the clock option (the eleventh, paced by its own marker, is left
out) with pytest, once on the stepped clock (``--sitl-clock stepped``) and once paced at the
speed-up (``--sitl-clock paced --sitl-speedup 5``), each test starting its own emulator, and
prints the wall time of each suite and the ratio.  The figures are printed, never asserted.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sitl import cli

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "test_my_gcs.py"
#: the example's test that sets its own clock (a marker), left out of both runs
OWN_CLOCK = "own_ground_station"


def run_suite(folder: Path, clock_args: list[str]) -> tuple[float, dict, str]:
    """Wall time (s) of one pytest run of the example, the seconds of its tests' phases (``setup``:
    the emulators' starts, ``call``: the flights, ``teardown``: the stops) and pytest's summary line."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "pytest", "-p", "sitl_testing.plugin", "-p", "no:cacheprovider",
                        "-q", "--durations=0", "--durations-min=0", str(folder), "-k", f"not {OWN_CLOCK}",
                        *clock_args],
                       cwd=folder, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    lines = [ln for ln in p.stdout.splitlines() if re.search(r"\b(passed|failed|error)", ln)]
    summary = lines[-1].strip("= ") if lines else p.stdout[-300:]
    if p.returncode != 0:
        print(p.stdout[-3000:], p.stderr[-2000:], file=sys.stderr)
    phases = {"setup": 0.0, "call": 0.0, "teardown": 0.0}
    for m in re.finditer(r"^([\d.]+)s (setup|call|teardown) ", p.stdout, re.M):
        phases[m.group(2)] += float(m.group(1))
    return wall, phases, summary


def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog="python -m bench.kit", description=__doc__.split("\n\n")[0])
    ap.add_argument("--speedup", type=cli.number(above=0.0, hi=1000.0), default=5.0, metavar="K",
                    help="speed-up of the paced run (default 5)")
    ap.add_argument("--repeats", type=cli.number(1, 20, integer=True), default=1, metavar="N",
                    help="runs of each suite; the best is reported (default 1)")
    args = ap.parse_args(argv)
    folder = Path(tempfile.mkdtemp(prefix="bench-kit-"))
    try:
        shutil.copy(EXAMPLE, folder / EXAMPLE.name)
        n = sum(1 for ln in EXAMPLE.read_text().splitlines() if ln.startswith("def test_")) - 1
        print(f"bench.kit: {n} tests of {EXAMPLE.relative_to(ROOT)} run from {folder}, each with its own emulator")
        # one unmeasured start first: the kernels and designs cached, as in a test suite's second run
        run_suite(folder, ["--sitl-clock", "stepped", "-k", "connect"])
        results = {}
        paced = f"paced {args.speedup:g}x"
        for name, clock in (("stepped", ["--sitl-clock", "stepped"]),
                            ("stepped, in process", ["--sitl-clock", "stepped", "--sitl-in-process"]),
                            (paced, ["--sitl-clock", "paced", "--sitl-speedup", repr(args.speedup)])):
            best = None
            for _ in range(args.repeats):
                wall, phases, summary = run_suite(folder, clock)
                if best is None or wall < best[0]:
                    best = (wall, phases, summary)
            wall, phases, summary = best
            results[name] = wall
            print(f"  {name:<20} {wall:6.1f} s wall: starts {phases['setup']:5.1f} s, flights {phases['call']:5.1f} s, "
                  f"stops {phases['teardown']:4.1f} s   ({summary})", flush=True)
        for name in ("stepped", "stepped, in process"):
            print(f"  {name}: {results[paced] / results[name]:.1f}x faster than {paced}")
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
