"""What every command-line tool of the project shares: option types, one-line errors, ``--version``.

``python -m sitl``, ``python -m sitl.tools.demo``, ``python -m autopilot.fly``, ``python -m autopilot.design.trim``,
``python -m autopilot.campaign`` and the ground-station scripts (``gcs_scripts/``) build their
parsers with :class:`ArgumentParser` and their option values with the types below, so that the
same option means the same thing, in the same format, everywhere:

* **one line, exit status 2**: a bad option or input file gives one line on stderr naming the
  option (or the file and its key) and what was expected; no usage dump, no traceback
  (:class:`InputError`, :func:`sitl.physics.params.main_guard`);
* **negative numbers as values**: ``--target -120,60,-50``, ``--wind -5,0,0``,
  ``--home -35.3,149.1,584`` (argparse alone reads ``-120,60,-50`` as an unknown option);
* ``--version``, from the installed package's metadata;
* vectors (``N,E,D``) with bounds, bounded numbers, the one gust format (:data:`GUST_FORMAT`),
  the wind options, vehicle names or files (:func:`vehicle`), input files of bounded size,
  output folders that can be written.

Standard library only at import (the ground-station scripts import it; the vehicle and wind
helpers import the physics when called).
"""
from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Callable, Sequence

from sitl.physics.files import MAX_INPUT_BYTES, InputError, file_problem, read_limited

__all__ = [
    "InputError", "ArgumentParser", "package_version", "number", "vector", "path_text", "output_dir",
    "make_output_dir", "input_file", "read_limited", "vehicle", "add_wind_options", "wind_from_args",
    "GUST_FORMAT", "MAX_INPUT_BYTES", "DISTANCE_M", "DOWN_M",
]

#: the distribution's name (``pip install hybrid-vtol-sitl``)
DISTRIBUTION = "hybrid-vtol-sitl"

#: ``--gust`` in every tool: start (s), duration (s), amplitude north, east, down (m/s, the air's velocity)
GUST_FORMAT = "START,DURATION,N,E,D"

#: bounds of a horizontal coordinate (north, east) of a start or target, m: farther than 100 km
#: from home is not a flight these vehicles make
DISTANCE_M = (-100_000.0, 100_000.0)
#: bounds of a down coordinate of a start or target, m: 10 km above home to 10 km below it
DOWN_M = (-10_000.0, 10_000.0)


def package_version() -> str:
    """The installed version of the project (``importlib.metadata``), else that of ``pyproject.toml``."""
    try:
        from importlib.metadata import PackageNotFoundError, version
        try:
            return version(DISTRIBUTION)
        except PackageNotFoundError:
            pass
    except ImportError:                 # pragma: no cover - Python < 3.8
        pass
    try:                                # a checkout run without installing it
        import tomllib
        with open(Path(__file__).resolve().parents[1] / "pyproject.toml", "rb") as fh:
            return str(tomllib.load(fh)["project"]["version"]) + " (not installed)"
    except (OSError, KeyError, ValueError):
        return "unknown"


# ---------------------------------------------------------------------- the parser
#: an option value that argparse would take for an option: a negative number or vector, -inf, -nan
_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


class ArgumentParser(argparse.ArgumentParser):
    """:class:`argparse.ArgumentParser` with the project's conventions.

    * An error is one line, ``error: MESSAGE (see PROG --help)``, exit status 2, as the errors
      :func:`sitl.physics.params.main_guard` reports (argparse prints the whole usage first, which for
      ``python -m sitl`` is a dozen lines).
    * A value starting with ``-`` and a digit (``--target -120,60,-50``) is the option's value.
      argparse takes only plain negative numbers (``-5``) as values; a vector such as
      ``-120,60,-50`` it reads as an unknown option ("expected one argument").  Before parsing,
      such a value is joined to its option (``--target=-120,60,-50``), which argparse always reads
      as a value; this covers every option that takes one value, and abbreviated option names.
    * ``--version`` (``version=False`` to leave it out).
    """

    def __init__(self, *args, version: bool = True, **kwargs):
        super().__init__(*args, **kwargs)
        if version:
            self.add_argument("--version", action="version", version=f"%(prog)s {package_version()}",
                              help="print the version and exit")

    def error(self, message):
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")

    def parse_known_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(self._join_negative_values(args), namespace)

    def _takes_one_value(self, token: str) -> bool:
        actions = self._option_string_actions
        action = actions.get(token)
        if action is None and token.startswith("--") and self.allow_abbrev:
            hits = {a for s, a in actions.items() if s.startswith(token)}
            action = hits.pop() if len(hits) == 1 else None
        return action is not None and action.nargs in (None, "?", 1)

    def _join_negative_values(self, args: list[str]) -> list[str]:
        out: list[str] = []
        i = 0
        while i < len(args):
            tok = args[i]
            if tok == "--":
                out.extend(args[i:])
                break
            if (isinstance(tok, str) and tok.startswith("-") and "=" not in tok and i + 1 < len(args)
                    and isinstance(args[i + 1], str) and _NEGATIVE_VALUE.match(args[i + 1])
                    and args[i + 1] not in self._option_string_actions and self._takes_one_value(tok)):
                out.append(f"{tok}={args[i + 1]}" if tok.startswith("--") else tok + args[i + 1])
                i += 2
                continue
            out.append(tok)
            i += 1
        return out


# ---------------------------------------------------------------------- value types
def _fmt(v: float) -> str:
    return f"{v:g}"


def _range_text(lo, hi, above=None) -> str:
    if above is not None:
        lo = above if lo is None else max(lo, above)
    left = "(" if above is not None and lo == above else "["
    if lo is not None and hi is not None:
        return f" in {left}{_fmt(lo)}, {_fmt(hi)}]"
    if lo is not None:
        return f" {'>' if left == '(' else '>='} {_fmt(lo)}"
    if hi is not None:
        return f" <= {_fmt(hi)}"
    return ""


def number(lo: float | None = None, hi: float | None = None, *, integer: bool = False, unit: str = "",
           above: float | None = None) -> Callable[[str], float]:
    """An argparse type: a finite number (or integer) in ``[lo, hi]`` (``above``: strictly greater)."""
    kind = "an integer" if integer else "a number"
    want = kind + _range_text(lo, hi, above) + (f" {unit}" if unit else "")

    def parse(text: str):
        try:
            v = int(str(text).strip()) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if not math.isfinite(v) or (lo is not None and v < lo) or (hi is not None and v > hi) or (
                above is not None and not v > above):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return v
    return parse


def vector(n: int, what: str, names: str, bounds: Sequence[tuple[float, float]] | tuple[float, float] | None = None,
           unit: str = "") -> Callable[[str], tuple]:
    """An argparse type: ``n`` comma-separated finite numbers (``names``, e.g. ``N,E,D``), each
    within its ``(lo, hi)`` (one pair for all, or one per element)."""
    if bounds is not None and not isinstance(bounds[0], (tuple, list)):
        bounds = [bounds] * n
    labels = names.split(",")

    def parse(text: str) -> tuple:
        parts = [p.strip() for p in str(text).split(",")]
        if len(parts) != n:
            raise argparse.ArgumentTypeError(f"{what} needs {n} comma-separated numbers {names}"
                                             f"{' (' + unit + ')' if unit else ''}, got {text!r}")
        try:
            vals = tuple(float(p) for p in parts)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} needs {n} comma-separated numbers {names}"
                                             f"{' (' + unit + ')' if unit else ''}, got {text!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f"{what} must be finite numbers, got {text!r}")
        if bounds is not None:
            for lab, v, (lo, hi) in zip(labels, vals, bounds):
                if not lo <= v <= hi:
                    raise argparse.ArgumentTypeError(
                        f"{what} {lab} must lie in [{_fmt(lo)}, {_fmt(hi)}]{' ' + unit if unit else ''}, got {_fmt(v)}")
        return vals
    return parse


def path_text(text: str) -> str:
    """An argparse type: a file or folder name (not empty, no NUL character, which no OS allows)."""
    s = str(text)
    if not s.strip():
        raise argparse.ArgumentTypeError("expected a file name, got an empty string")
    if "\x00" in s:
        raise argparse.ArgumentTypeError(f"a file name cannot contain a NUL character, got {s!r}")
    return s


def output_dir(text: str) -> Path:
    """An argparse type: a folder to write to (created when used, see :func:`make_output_dir`);
    refused at once if it names an existing file."""
    p = Path(path_text(text))
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"expected a folder, but {str(p)!r} is an existing file")
    return p


def make_output_dir(path, option: str) -> Path:
    """Create the folder ``path`` (and its parents) and check that a file can be written in it.

    Raises
    ------
    InputError
        ``OPTION PATH: cannot ...`` (an existing file, no permission, a read-only or pseudo
        file system such as /proc).
    """
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        # the only reliable test (root passes every permission check, /proc refuses at write time)
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=p)
        os.close(fd)
        os.unlink(probe)
    except FileExistsError:
        raise InputError(f"{option} {str(p)!r}: expected a folder, but it is an existing file") from None
    except (OSError, ValueError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        raise InputError(f"{option} {str(p)!r}: expected a folder that can be written ({why})") from None
    return p


def input_file(text: str, max_bytes: int = MAX_INPUT_BYTES) -> Path:
    """An argparse type: an existing regular file of at most ``max_bytes`` (not a device or FIFO)."""
    p = Path(path_text(text))
    why = file_problem(p, max_bytes)
    if why:
        raise argparse.ArgumentTypeError(f"expected a readable file of at most {max_bytes} bytes, got {str(p)!r} "
                                         f"({why})")
    return p


def vehicle(text: str) -> str:
    """An argparse type: a vehicle name (``params/vehicles/<name>.toml``) or a vehicle .toml file,
    found by :func:`sitl.physics.params.resolve_vehicle` (the one resolver of every tool); the text is
    kept as given."""
    from sitl.physics.params import ParamError, resolve_vehicle
    try:
        resolve_vehicle(text, source="")
    except ParamError as exc:
        raise argparse.ArgumentTypeError(f"expected {exc.expected}, got {text!r}") from None
    return str(text)


# ---------------------------------------------------------------------- wind
#: the wind options (:func:`add_wind_options`) and the WindParams keys they set
_WIND_OPTION_OF = {"steady_ned_mps": "--wind", "gust_start_s": "--gust", "gust_duration_s": "--gust",
                   "gust_amplitude_ned_mps": "--gust", "gust_shape": "--gust-shape",
                   "turbulence": "--turbulence", "sigma_mps": "--turbulence-sigma", "seed": "--wind-seed"}


def add_wind_options(ap: argparse.ArgumentParser, seed_aliases: Sequence[str] = ()) -> None:
    """The wind options of every tool that flies the plant: ``--wind N,E,D``, ``--gust``
    (:data:`GUST_FORMAT`), ``--gust-shape``, ``--turbulence``, ``--turbulence-sigma``,
    ``--wind-seed``; their bounds are those of :class:`sitl.physics.wind.WindParams` (checked by
    :func:`wind_from_args`)."""
    g = ap.add_argument_group("wind")
    g.add_argument("--wind", type=vector(3, "--wind", "N,E,D", unit="m/s"), default=None, metavar="N,E,D",
                   help="steady wind, the velocity of the air in NED m/s (default calm; each component within "
                        "+-50 m/s)")
    g.add_argument("--gust", type=vector(5, "--gust", GUST_FORMAT), default=None, metavar=GUST_FORMAT,
                   help="one discrete 1-cos gust: start s, duration s (0.1..3600), amplitude NED m/s (the air's "
                        "velocity, each component within +-50 m/s)")
    g.add_argument("--gust-shape", choices=("full", "ramp"), default="full",
                   help="full: rises and falls within DURATION; ramp: rises and holds (MIL-F-8785C)")
    g.add_argument("--turbulence", choices=("none", "light", "moderate", "severe"), default="none",
                   help="Dryden turbulence intensity (MIL-F-8785C low altitude)")
    g.add_argument("--turbulence-sigma", type=number(), default=None, metavar="MPS",
                   help="Dryden turbulence with this rms intensity (0..10 m/s) instead of --turbulence")
    g.add_argument("--wind-seed", *seed_aliases, dest="wind_seed", type=number(integer=True), default=0,
                   metavar="N", help="turbulence random seed (default 0)")


def wind_from_args(args, duration_s: float, calm_as_none: bool = False):
    """The :class:`sitl.physics.wind.Wind` of the wind options (:func:`add_wind_options`) for a flight of
    ``duration_s``; None with ``calm_as_none`` when no option asks for any wind.

    Raises
    ------
    sitl.physics.params.ParamError
        ``OPTION: KEY: expected ...`` for a value outside the bounds of :class:`sitl.physics.wind.WindParams`.
    """
    if calm_as_none and args.wind is None and args.gust is None and args.turbulence == "none" \
            and args.turbulence_sigma is None:
        return None
    from sitl.physics.params import ParamError, build
    from sitl.physics.wind import Wind, WindParams
    d = {"steady_ned_mps": list(args.wind or (0.0, 0.0, 0.0)), "turbulence": args.turbulence,
         "seed": args.wind_seed, "gust_shape": args.gust_shape}
    if args.gust is not None:
        d.update(gust_start_s=args.gust[0], gust_duration_s=args.gust[1], gust_amplitude_ned_mps=list(args.gust[2:]))
    if args.turbulence_sigma is not None:
        d["sigma_mps"] = args.turbulence_sigma
    try:
        p = build(WindParams, d, "wind options")
    except ParamError as exc:
        key = exc.key.split("[", 1)[0]
        raise ParamError(_WIND_OPTION_OF.get(key, "wind options"), exc.key, exc.expected, exc.got) from None
    return Wind.from_params(p, duration_s)
