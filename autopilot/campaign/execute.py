"""Running a campaign: serially, on a local Dask cluster or on any Dask scheduler; resumable.

The output folder holds ``spec.toml`` (the spec as given), ``campaign.json`` (its fingerprint,
the validated spec, the project version) and ``parts/``: every few seconds the finished runs
are written there as one part (``part-NNNNNN/`` with ``runs``, ``legs`` and ``tracks`` Parquet
files, renamed into place when complete, so a part is whole or absent).  Rerunning the same
command reads the parts, skips the runs they hold and flies the rest; Ctrl-C (or a lost
machine) loses only the runs not yet written.  A different spec in the same folder is refused
(the run count may change: ``--runs`` extends or shortens a campaign).  At the end the parts are
merged into ``runs.parquet``, ``legs.parquet`` and ``tracks.parquet`` (:mod:`.report`).

Runs go to Dask in chunks of several runs per task (:func:`.run.fly_chunk`) so that the
scheduler's per-task overhead stays small beside the flights; the default local cluster is
``LocalCluster(n_workers=N, threads_per_worker=1, processes=True)`` (the plant and the autopilot
are single-threaded Python and numba; one process per core).
"""
from __future__ import annotations

import json
import logging
import math
import os
import shutil
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from sitl.physics.params import ParamError

from autopilot.campaign.metrics import LEG_COLUMNS, TRACK_COLUMNS, run_columns
from autopilot.campaign.run import fly_chunk
from autopilot.campaign.spec import CampaignSpec, fingerprint, spec_as_dict, spec_differences

__all__ = ["run_campaign", "Interrupted", "TaskFailed", "finished_runs", "chunks_of", "FLUSH_EVERY_S"]

#: finished runs are written as a part at least this often (s)
FLUSH_EVERY_S = 5.0
#: ... or once this many have been gathered
FLUSH_EVERY_RUNS = 200


class Interrupted(Exception):
    """Ctrl-C: the finished runs are on disk; rerunning resumes."""


class TaskFailed(Exception):
    """A Dask task failed outside the runs (a worker lost, a worker with another project version):
    the finished runs are on disk; rerunning resumes."""


def _pa_type(kind: str):
    import pyarrow as pa
    return {"int": pa.int64(), "float": pa.float64(), "str": pa.string(), "bool": pa.bool_()}[kind]


def schema(columns):
    import pyarrow as pa
    return pa.schema([(c, _pa_type(k)) for c, k in columns])


def project_version() -> str:
    """The installed project's version and, in a git checkout, its commit (``0.1.0+abc1234``, ``-dirty``)."""
    import subprocess
    try:
        from importlib.metadata import version
        v = version("hybrid-vtol-sitl")
    except Exception:
        v = "unknown"
    root = Path(__file__).resolve().parents[2]
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=5).stdout.strip()
        if rev:
            v += f"+{rev}"
    except Exception:
        pass
    return v


# ---------------------------------------------------------------- the output folder
def _prepare_folder(spec: CampaignSpec, out: Path, spec_text: str | None, say) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "parts").mkdir(exist_ok=True)
    for junk in (out / "parts").glob(".tmp-*"):        # a part being written when the process died
        shutil.rmtree(junk, ignore_errors=True)
    meta_path = out / "campaign.json"
    fp = fingerprint(spec)
    d = spec_as_dict(spec)
    version = project_version()
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            raise ParamError(str(meta_path), "<file>", "a campaign.json written by this tool (delete the folder "
                                                       "to start again)") from None
        if meta.get("fingerprint") != fp:
            diff = spec_differences(meta.get("spec", {}), d) or ["the vehicle file"]
            diff = [k for k in diff if k not in ("runs", "description") and
                    (not k.startswith("output") or k == "output.track_hz")] or ["the vehicle file"]
            raise ParamError(str(meta_path), "spec", f"the spec this campaign was started with ({out / 'spec.toml'}); "
                                                     f"this one differs in {', '.join(diff[:6])}: use another --out, "
                                                     f"or delete {out} to start again")
        if meta.get("version") != version:
            say(f"warning: {out} was started with version {meta.get('version')}, this is {version}: "
                "resumed runs may not match the finished ones bit for bit")
        meta["runs"] = max(int(meta.get("runs", 0)), spec.runs)
    else:
        meta = {"fingerprint": fp, "version": version, "runs": spec.runs, "spec": d}
        if spec_text is not None:
            (out / "spec.toml").write_text(spec_text)
    meta["spec"] = d
    tmp = meta_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta, indent=1, sort_keys=True))
    os.replace(tmp, meta_path)


def part_dirs(out: Path) -> list[Path]:
    """The complete parts of a campaign folder, oldest first."""
    return sorted(p for p in (Path(out) / "parts").glob("part-*") if p.is_dir())


def finished_runs(out: Path) -> dict:
    """Run index -> outcome of every run in the folder's parts."""
    import pyarrow.parquet as pq
    done = {}
    for p in part_dirs(out):
        t = pq.read_table(p / "runs.parquet", columns=["run", "outcome"])
        done.update(zip(t.column("run").to_pylist(), t.column("outcome").to_pylist()))
    return done


class _Sink:
    """Gathers finished runs and writes them as parts."""

    def __init__(self, spec: CampaignSpec, out: Path):
        self.parts = Path(out) / "parts"
        self.run_schema = schema(run_columns(spec))
        self.leg_schema = schema(LEG_COLUMNS)
        self.track_schema = schema(TRACK_COLUMNS)
        existing = [int(p.name.split("-")[1]) for p in part_dirs(out)]
        self.seq = max(existing, default=0)
        self.rows, self.legs, self.tracks = [], [], []
        self.last = time.monotonic()

    def add(self, results):
        for r in results:
            self.rows.append(r.row)
            self.legs += r.legs
            self.tracks.append(r.track)
        if len(self.rows) >= FLUSH_EVERY_RUNS or time.monotonic() - self.last >= FLUSH_EVERY_S:
            self.flush()

    def flush(self):
        import numpy as np
        import pyarrow as pa
        import pyarrow.parquet as pq
        self.last = time.monotonic()
        if not self.rows:
            return
        self.seq += 1
        name = f"part-{self.seq:06d}"
        tmp = self.parts / f".tmp-{name}-{os.getpid()}"
        tmp.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(self.rows, schema=self.run_schema), tmp / "runs.parquet")
        pq.write_table(pa.Table.from_pylist(self.legs, schema=self.leg_schema), tmp / "legs.parquet")
        cols = {}
        for c, k in TRACK_COLUMNS:
            arrs = [t[c] for t in self.tracks if len(t[c])]
            cols[c] = np.concatenate(arrs) if arrs else np.zeros(0, dtype=np.int64 if k == "int" else float)
        pq.write_table(pa.table({c: pa.array(v, type=self.track_schema.field(c).type) for c, v in cols.items()},
                                schema=self.track_schema), tmp / "tracks.parquet")
        os.replace(tmp, self.parts / name)
        self.rows, self.legs, self.tracks = [], [], []


# ---------------------------------------------------------------- execution
def chunks_of(indices, workers: int, chunk: int | None = None) -> list[list[int]]:
    """Split run indices into tasks: ``chunk`` runs each, by default enough tasks for about eight
    per worker (for balance and a lively progress bar), at most 10 runs each."""
    n = len(indices)
    if chunk is None:
        chunk = max(1, min(10, math.ceil(n / (max(workers, 1) * 8))))
    return [list(indices[i:i + chunk]) for i in range(0, n, chunk)]


@dataclass
class _Progress:
    bar: object
    counts: dict

    def update(self, results):
        for r in results:
            o = r.row["outcome"]
            self.counts[o] = self.counts.get(o, 0) + 1
        failed = sum(v for k, v in self.counts.items() if k != "arrived")
        detail = ", ".join(f"{k} {self.counts[k]}" for k in ("crashed", "timeout", "error") if self.counts.get(k))
        self.bar.set_postfix_str(f"failed {failed}" + (f" ({detail})" if detail else ""), refresh=False)
        self.bar.update(len(results))


def run_campaign(spec: CampaignSpec, out, workers: int | None = None, scheduler: str | None = None,
                 chunk: int | None = None, spec_text: str | None = None, progress: bool = True,
                 say=print) -> dict:
    """Fly every run of ``spec`` not yet in ``out`` and write them there (see the module docstring).

    Parameters
    ----------
    workers : int, optional
        Local worker processes (default: the number of CPUs); 0 runs in this process.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``) whose workers fly the runs.
    chunk : int, optional
        Runs per Dask task (default: see :func:`chunks_of`).
    spec_text : str, optional
        The spec file's text, kept as ``out/spec.toml``.

    Returns
    -------
    dict
        ``{"flown": runs flown now, "skipped": runs already finished, "wall_s": seconds}``.

    Raises
    ------
    Interrupted
        On Ctrl-C, after writing the finished runs.
    """
    from tqdm import tqdm
    out = Path(out)
    _prepare_folder(spec, out, spec_text, say)
    done = finished_runs(out)
    todo = [i for i in range(spec.runs) if i not in done]
    prior = [o for i, o in done.items() if i < spec.runs]
    t0 = time.perf_counter()
    if not todo:
        return {"flown": 0, "skipped": len(prior), "wall_s": 0.0}
    if prior:
        say(f"resuming {out}: {len(prior)} of {spec.runs} runs already flown, {len(todo)} to fly")
    if workers is None:
        workers = os.cpu_count() or 1
    sink = _Sink(spec, out)
    counts: dict = {}
    for o in prior:
        counts[o] = counts.get(o, 0) + 1
    bar = tqdm(total=spec.runs, initial=len(prior), unit="run", desc="campaign", dynamic_ncols=True,
               mininterval=0.5, smoothing=0.05, disable=not progress, file=sys.stderr)
    prog = _Progress(bar, counts)
    client = cluster = None
    futures = []
    flown = 0
    try:
        if scheduler is None and workers == 0:
            for i in todo:
                res = fly_chunk(spec, [i])
                sink.add(res)
                prog.update(res)
                flown += len(res)
        else:
            from distributed import Client, LocalCluster, as_completed
            if scheduler is not None:
                try:
                    client = Client(scheduler, timeout="30s")
                except (OSError, TimeoutError, ValueError) as exc:
                    raise ParamError("--scheduler", scheduler, f"the address of a running Dask scheduler, e.g. "
                                                               f"tcp://HOST:8786 ({' '.join(str(exc).split())[:120]})") from None
                n_workers = max(1, sum(client.nthreads().values()))
                if client.nthreads():
                    say(f"scheduler {scheduler}: {len(client.nthreads())} workers, {n_workers} threads")
                else:
                    say(f"scheduler {scheduler} has no workers yet: the runs start when one joins "
                        f"(dask worker {scheduler})")
            else:
                with warnings.catch_warnings():        # its HTTP port taken by another cluster: it takes another
                    warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
                    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=logging.CRITICAL)
                client = Client(cluster)
                n_workers = workers
            futures = [client.submit(fly_chunk, spec, c, pure=False) for c in chunks_of(todo, n_workers, chunk)]
            for fut in as_completed(futures):
                try:
                    res = fut.result()
                except Exception as exc:
                    from autopilot.campaign.run import error_text
                    raise TaskFailed(f"a Dask task failed: {error_text(exc)}; {len(prior) + flown} of {spec.runs} "
                                     f"runs are in {out}; run the same command again to resume") from None
                fut.release()
                sink.add(res)
                prog.update(res)
                flown += len(res)
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted: {len(prior) + flown} of {spec.runs} runs are in {out}; "
                          "run the same command again to resume") from None
    finally:
        sink.flush()
        bar.close()
        if client is not None:
            try:
                client.cancel(futures)
                client.close(timeout=10)
            except Exception:
                pass
        if cluster is not None:
            try:
                cluster.close(timeout=10)
            except Exception:
                pass
    return {"flown": flown, "skipped": len(prior), "wall_s": time.perf_counter() - t0}
