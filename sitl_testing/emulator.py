"""The emulator under test: ``python -m sitl`` as a subprocess (or in this process), its ports, clock and logs."""
from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

__all__ = ["Sitl", "SitlError", "free_udp_port", "free_tcp_port"]


class SitlError(RuntimeError):
    """The emulator would not start, or its control connection failed."""


def free_udp_port() -> int:
    """A UDP port of 127.0.0.1 that was free a moment ago."""
    return _free_port(socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    """A TCP port of 127.0.0.1 that was free a moment ago."""
    return _free_port(socket.SOCK_STREAM)


def _free_port(kind) -> int:
    s = socket.socket(socket.AF_INET, kind)
    try:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
    finally:
        s.close()


def _wind_args(wind, gust, turbulence, wind_seed) -> list:
    out = []
    if wind is not None:
        out += ["--wind", ",".join(repr(float(v)) for v in wind)]
    if gust is not None:
        out += ["--gust", ",".join(repr(float(v)) for v in gust)]
    if turbulence is not None:
        out += ["--turbulence", str(turbulence)]
    if wind_seed is not None:
        out += ["--wind-seed", str(int(wind_seed))]
    return out


def _die_with_parent():
    """On Linux, a ``preexec_fn`` that has the kernel send the emulator SIGTERM (a clean stop, logs
    closed) when the thread that started it ends: a paced emulator has no control connection whose
    closing would stop it, and a test process that is killed must leave none behind.  None elsewhere."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def prctl():
        libc.prctl(1, signal.SIGTERM)         # PR_SET_PDEATHSIG
        if os.getppid() != parent:            # the parent died before this ran
            os.kill(os.getpid(), signal.SIGTERM)
    return prctl


class Sitl:
    """One emulator for a test: ``with Sitl("hybrid_plane") as sim: ...``.

    Parameters
    ----------
    vehicle : str
        ``hybrid_quadrotor`` (tail-sitter), ``hybrid_plane`` (quadplane) or a vehicle ``.toml`` path.
    clock : {"stepped", "paced"}
        ``stepped`` (default): sim time advances only in :meth:`advance` (MAVLink is served
        between steps, the same script gives the same flight bit for bit); ``paced``: it runs
        by itself at ``speedup`` times real time.
    speedup : float
        With ``clock="paced"``: 1 = real time, 0 = as fast as possible.
    persona : {"ardupilot", "px4"}
        Mode numbering shown to ground stations.
    wind, gust, turbulence, wind_seed
        ``--wind N,E,D``, ``--gust START,DURATION,N,E,D``, ``--turbulence LEVEL``, ``--wind-seed N``.
    params : dict, optional
        Autopilot parameters at start (``{"WPNAV_SPEED": 8}``: written to a ``--params`` file).
    vehicle_params : dict, optional
        Vehicle-file overrides (``{"body.mass_kg": 2.8}``: ``--param KEY=VALUE``).
    home : (lat, lon, alt), optional
    args : sequence of str
        More command-line options of ``python -m sitl``.
    log_dir : path, optional
        Where the logs go (default: a fresh temporary folder, kept).  The emulator's console
        output is beside them, in ``emulator.out`` and ``emulator.err``.
    in_process : bool
        Run the loop in a thread of this process instead of a subprocess (the same loop, options
        and control protocol; quicker to start after the first, but one process's GIL for both).
    step_s : float
        The chunk :meth:`advance` steps in (s of sim time): before each, the ``on_step``
        callbacks run (the :class:`~sitl_testing.Gcs` sends its HEARTBEAT there).
    start_timeout_s : float
        Wall-clock limit of the start (a first start compiles kernels: a minute or two).
    python : str
        The interpreter of the subprocess (default: this one).

    Attributes
    ----------
    gcs_url : str
        Where a ground station listens for the vehicle (pymavlink/MAVProxy ``udpin:127.0.0.1:PORT``;
        the emulator's ``--out``).
    connect_url : str
        Where a ground station that connects to the vehicle sends (``udpout:127.0.0.1:PORT``;
        the emulator's ``--listen``).
    mavsdk_url : str
        ``gcs_url`` as MAVSDK spells it (``udpin://127.0.0.1:PORT``; with ``persona="px4"``).
    log_dir, tlog, truth_csv, run_json : Path
    """

    def __init__(self, vehicle: str = "hybrid_quadrotor", *, clock: str = "stepped", speedup: float = 5.0,
                 persona: str = "ardupilot", wind=None, gust=None, turbulence=None, wind_seed=None,
                 params: dict | None = None, vehicle_params: dict | None = None, home=None, args=(),
                 log_dir=None, in_process: bool = False, step_s: float = 0.1, sysid: int = 1,
                 start_timeout_s: float = 600.0, python: str | None = None, env: dict | None = None):
        if clock not in ("stepped", "paced"):
            raise ValueError(f"clock must be 'stepped' or 'paced', got {clock!r}")
        if not step_s > 0:
            raise ValueError(f"step_s must be > 0, got {step_s}")
        self.vehicle, self.clock, self.speedup = str(vehicle), clock, float(speedup)
        self.persona, self.sysid, self.in_process = persona, int(sysid), bool(in_process)
        self.step_s = float(step_s)
        self.start_timeout_s = float(start_timeout_s)
        self.python = python or sys.executable
        self.env = env
        self.log_dir = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="hybrid-sitl-"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.out_port, self.listen_port = free_udp_port(), free_udp_port()
        self.gcs_url = f"udpin:127.0.0.1:{self.out_port}"
        self.connect_url = f"udpout:127.0.0.1:{self.listen_port}"
        self.mavsdk_url = f"udpin://127.0.0.1:{self.out_port}"
        self.tlog, self.truth_csv = self.log_dir / "flight.tlog", self.log_dir / "truth.csv"
        self.run_json = self.log_dir / "run.json"
        self.stdout_path, self.stderr_path = self.log_dir / "emulator.out", self.log_dir / "emulator.err"
        argv = ["--vehicle", self.vehicle, "--persona", persona, "--sysid", str(self.sysid),
                "--out", f"udp:127.0.0.1:{self.out_port}", "--listen", f"udp:127.0.0.1:{self.listen_port}",
                "--log-dir", str(self.log_dir)]
        argv += ["--clock", "stepped", "--control", "127.0.0.1:0"] if clock == "stepped" else [
            "--speedup", repr(self.speedup)]
        argv += _wind_args(wind, gust, turbulence, wind_seed)
        if home is not None:
            argv += ["--home", ",".join(repr(float(v)) for v in home)]
        for k, v in (vehicle_params or {}).items():
            argv += ["--param", f"{k}={v}"]
        if params:
            pfile = self.log_dir / "start.parm"
            pfile.write_text("".join(f"{k} {v}\n" for k, v in params.items()))
            argv += ["--params", str(pfile)]
        self.argv = argv + [str(a) for a in args]
        #: called with the sim time (s) before each chunk of :meth:`advance`
        self.on_step: list = []
        self.proc: subprocess.Popen | None = None
        self.returncode: int | None = None
        self._ctl = None
        self._ctl_file = None
        self._thread = None
        self._loop = None
        self._t_us = 0
        self._started = self._stopped = False

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    def start(self) -> "Sitl":
        """Start the emulator and wait until its sockets are open (and, stepped, its control connected)."""
        if self._started:
            return self
        self._started = True
        if self.in_process:
            self._start_in_process()
        else:
            self._start_subprocess()
        return self

    def _start_subprocess(self):
        env = dict(os.environ if self.env is None else self.env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        out, err = open(self.stdout_path, "w"), open(self.stderr_path, "w")
        try:
            self.proc = subprocess.Popen([self.python, "-m", "sitl"] + self.argv, stdout=out, stderr=err,
                                         stdin=subprocess.DEVNULL, env=env, preexec_fn=_die_with_parent())
        finally:
            out.close()
            err.close()
        want = "  step control   tcp:" if self.clock == "stepped" else "hybrid-sitl: "
        end = time.monotonic() + self.start_timeout_s
        line = None
        while line is None:
            code = self.proc.poll()
            text = self.stdout_path.read_text(errors="replace")
            line = next((ln for ln in text.splitlines()
                         if ln.startswith(want) and (self.clock == "stepped" or "started in" in ln)), None)
            if line is not None:
                break
            if code is not None:
                self.returncode = code
                raise SitlError(f"python -m sitl exited with status {code} at start:\n{self.console_tail()}")
            if time.monotonic() > end:
                self._kill()
                raise SitlError(f"python -m sitl did not start within {self.start_timeout_s:g} s:\n"
                                f"{self.console_tail()}")
            time.sleep(0.05)
        if self.clock == "stepped":
            host, port = line.split("tcp:", 1)[1].strip().rsplit(":", 1)
            self._connect(socket.create_connection((host, int(port)), timeout=30.0))

    def _start_in_process(self):
        from sitl_testing._inprocess import build_loop
        self._loop, control = build_loop(self.argv)
        self._error = None

        def run():
            try:
                stats = self._loop.run_stepped(control) if self.clock == "stepped" else self._loop.run()
                from sitl.loop import write_run_info
                info = {"argv": self.argv, "in_process": True, "vehicle": self.vehicle, "clock": self.clock,
                        "log_errors": self._loop.log_errors(), "stats": stats.as_dict()}
                extra = getattr(self._loop.controller, "run_info", None)      # the MAVLink counters
                if callable(extra):
                    info.update({k: v for k, v in dict(extra()).items() if k not in info})
                write_run_info(self.run_json, info)
            except BaseException as exc:        # reported by stop()
                self._error = exc
        self._thread = threading.Thread(target=run, name="hybrid-sitl", daemon=True)
        self._thread.start()
        if self.clock == "stepped":
            self._connect(self._loop._kit_client)

    def _connect(self, sock):
        sock.settimeout(None)
        self._ctl = sock
        self._ctl_file = sock.makefile("rwb", buffering=0)
        self._t_us = self._request("time")

    def stop(self, timeout_s: float = 30.0) -> int:
        """Stop the emulator (``stop`` on the control connection, or SIGINT) and wait for it: its logs
        are closed and its ports free when this returns.  Returns its exit status (0 in process)."""
        if self._stopped or not self._started:
            return self.returncode if self.returncode is not None else 0
        self._stopped = True
        if self._ctl is not None:
            try:
                self._request("stop")
            except (OSError, SitlError):
                pass
            self._close_control()
        if self.in_process:
            if self.clock == "paced":
                self._loop.request_stop("test done")
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise SitlError(f"the in-process emulator did not stop within {timeout_s:g} s")
            self.returncode = 0
            if self._error is not None:
                raise self._error
            return 0
        if self.proc.poll() is None and self.clock == "paced":
            self.proc.send_signal(signal.SIGINT)
        try:
            self.returncode = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._kill()
            raise SitlError(f"python -m sitl did not stop within {timeout_s:g} s (killed):\n{self.console_tail()}")
        return self.returncode

    def _close_control(self):
        """Close the control connection (a stepped emulator then stops by itself)."""
        for f in (self._ctl_file, self._ctl):
            try:
                if f is not None:
                    f.close()
            except OSError:
                pass
        self._ctl = self._ctl_file = None

    def _kill(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.returncode = self.proc.wait()

    @property
    def running(self) -> bool:
        if self.in_process:
            return self._thread is not None and self._thread.is_alive()
        return self.proc is not None and self.proc.poll() is None

    # ------------------------------------------------------------------ the clock
    @property
    def stepped(self) -> bool:
        return self.clock == "stepped"

    @property
    def time_s(self) -> float:
        """Sim time (s) of a stepped emulator, as of its last answer."""
        return self._t_us / 1e6

    def advance(self, seconds: float) -> float:
        """Advance a stepped emulator's sim time by ``seconds`` (whole ticks; in chunks of ``step_s``,
        the ``on_step`` callbacks before each); returns the new sim time (s).  Packets sent before
        are handled before the first tick."""
        if not self.stepped:
            raise SitlError("advance() needs clock='stepped' (this emulator runs paced)")
        end_us = self._t_us + int(round(float(seconds) * 1e6))
        while True:
            for fn in list(self.on_step):
                fn(self._t_us / 1e6)
            left = end_us - self._t_us
            if left <= 0:
                break
            self._t_us = self._request(f"advance {min(left, int(round(self.step_s * 1e6))) / 1e6!r}")
            if self._t_us >= end_us:
                break
        return self._t_us / 1e6

    def truth(self) -> dict:
        """The true state now (stepped: from the emulator; paced: the last row of truth.csv written so far)."""
        if self.stepped:
            line = self._call("truth")
            return json.loads(line)
        rows = self.truth_rows()
        return rows[-1] if rows else {}

    def truth_rows(self) -> list[dict]:
        """The rows of ``truth.csv`` (complete once stopped), numbers as floats."""
        if not self.truth_csv.exists():
            return []
        out = []
        with open(self.truth_csv, newline="") as f:
            for row in csv.DictReader(f):
                r = {}
                for k, v in row.items():
                    try:
                        r[k] = float(v)
                    except (TypeError, ValueError):
                        r[k] = v
                out.append(r)
        return out

    # ------------------------------------------------------------------ control connection
    def _call(self, line: str) -> str:
        if self._ctl is None:
            raise SitlError("no control connection (the emulator is stopped or not stepped)")
        try:
            self._ctl_file.write(line.encode("ascii") + b"\n")
            reply = self._ctl_file.readline().decode("ascii", "replace").strip()
        except OSError as exc:
            raise SitlError(f"the control connection failed ({exc}):\n{self.console_tail()}") from None
        if not reply:
            raise SitlError(f"the emulator closed its control connection:\n{self.console_tail()}")
        word, _, rest = reply.partition(" ")
        if word != "ok":
            raise SitlError(f"{line!r}: {reply}")
        return rest

    def _request(self, line: str) -> int:
        return int(self._call(line))

    # ------------------------------------------------------------------ reports
    def console_tail(self, lines: int = 30) -> str:
        """The last lines of the emulator's console output (stdout and stderr)."""
        out = []
        for p in (self.stdout_path, self.stderr_path):
            if p.exists():
                out += p.read_text(errors="replace").splitlines()[-lines:]
        return "\n".join(out)

    def describe(self) -> str:
        """Where this emulator's logs are (for a failure report)."""
        return (f"hybrid-sitl {self.vehicle} ({self.clock} clock{'' if self.stepped else f', {self.speedup:g}x'}"
                f"{', in process' if self.in_process else ''}), logs kept in {self.log_dir}:\n"
                f"  flight.tlog  {self.tlog}\n  truth.csv    {self.truth_csv}\n  run.json     {self.run_json}"
                + ("" if self.in_process else f"\n  console      {self.stdout_path}, {self.stderr_path}"))
