"""Parameter files: TOML data validated into frozen dataclasses.

Every component declares its parameters as a frozen dataclass whose field names
carry their unit (``mass_kg``, ``chord_m``).  :func:`build` turns a TOML table
into such a dataclass and refuses, with one line naming the file, the key and
what was expected, anything that is missing, unknown, of the wrong type or out
of range.  Checks are attached to fields through ``metadata={"check": ...}``.

Examples
--------
>>> from dataclasses import dataclass, field
>>> @dataclass(frozen=True)
... class Body:
...     mass_kg: float = field(metadata={"check": positive})
>>> build(Body, {"mass_kg": 2.0}, "demo.toml", "body")
Body(mass_kg=2.0)
"""
from __future__ import annotations

import dataclasses
import math
import sys
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Callable

import numpy as np

from sitl.physics.files import MAX_INPUT_BYTES, InputError, read_limited

__all__ = [
    "ParamError", "build", "load_toml", "positive", "nonnegative", "in_range",
    "length", "strictly_increasing", "finite", "main_guard", "PARAMS_DIR", "resolve", "TomlParams",
    "resolve_vehicle", "find_param_file", "param_names", "unbounded_keys", "bounds_rows",
]

#: The repository's ``params/`` folder (vehicles, propellers, airfoils).
def _params_dir() -> Path:
    """The shipped parameter files: next to the packages in a checkout (or an editable install),
    else where a wheel installs them (``<prefix>/share/hybrid-vtol-sitl/params``)."""
    here = Path(__file__).resolve().parents[2] / "params"
    if (here / "vehicles").is_dir():
        return here
    import sys
    for prefix in (sys.prefix, sys.base_prefix):
        installed = Path(prefix) / "share" / "hybrid-vtol-sitl" / "params"
        if (installed / "vehicles").is_dir():
            return installed
    return here


PARAMS_DIR = _params_dir()


class ParamError(InputError):
    """A parameter file (or an option) is malformed: ``SOURCE: KEY: expected ..., got ...``.

    Parameters
    ----------
    source : str
        File (or other origin, e.g. an option ``--vehicle``) of the data.
    key : str
        Dotted key path inside the file, e.g. ``motor.resistance_ohm``; "" for none.
    expected : str
        What the key should have held.
    got : object, optional
        What it held.
    """

    def __init__(self, source: str, key: str, expected: str, got: Any = dataclasses.MISSING):
        self.source, self.key, self.expected, self.got = str(source), key, expected, got
        msg = f"{source}: {key}: expected {expected}" if key else f"{source}: expected {expected}"
        if got is not dataclasses.MISSING:
            text = repr(got)
            msg += f", got {text[:60] + '...' if len(text) > 60 else text}"
        super().__init__(msg)


# ---------------------------------------------------------------- field checks
def positive(v):
    """Value (or every element) must be > 0."""
    return None if np.all(np.asarray(v) > 0) else "a value > 0"


def nonnegative(v):
    """Value (or every element) must be >= 0."""
    return None if np.all(np.asarray(v) >= 0) else "a value >= 0"


def finite(v):
    """Value (or every element) must be finite."""
    return None if np.all(np.isfinite(np.asarray(v, dtype=float))) else "finite numbers"


def in_range(lo: float, hi: float) -> Callable:
    """Value (or every element) must lie in ``[lo, hi]``."""
    def check(v):
        a = np.asarray(v)
        return None if np.all((a >= lo) & (a <= hi)) else f"a value in [{lo}, {hi}]"
    check.bounds = (lo, hi)          # readable by tables built on the same limits
    return check


def length(n: int) -> Callable:
    """Sequence must have exactly ``n`` elements."""
    def check(v):
        return None if len(v) == n else f"a list of {n} numbers"
    return check


def strictly_increasing(v):
    """Sequence must be strictly increasing."""
    a = np.asarray(v, dtype=float)
    return None if a.size < 2 or np.all(np.diff(a) > 0) else "strictly increasing values"


def _all(*checks: Callable) -> Callable:
    def check(v):
        for c in checks:
            err = c(v)
            if err:
                return err
        return None
    return check


# ---------------------------------------------------------------- conversion
def _convert(tp, value, source: str, key: str):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], value, source, key)
    if dataclasses.is_dataclass(tp):
        return build(tp, value, source, key)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(source, key, "a number", value)
        v = float(value)
        if not math.isfinite(v):
            raise ParamError(source, key, "a finite number", value)
        return v
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamError(source, key, "an integer", value)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ParamError(source, key, "true or false", value)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ParamError(source, key, "a string", value)
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ParamError(source, key, "a list", value)
        elem = args[0] if args else Any
        if len(args) == 2 and args[1] is Ellipsis or len(args) == 1:
            return tuple(_convert(elem, v, source, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ParamError(source, key, f"a list of {len(args)} values", value)
        return tuple(_convert(a, v, source, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is dict:
        if not isinstance(value, dict):
            raise ParamError(source, key, "a table", value)
        return value
    if tp is Any:
        return value
    raise TypeError(f"unsupported parameter type {tp!r} for {key}")  # programming error


# ---------------------------------------------------------------- physical bounds
# A parameter dataclass lists the plausible physical range of each of its numeric keys in a class
# attribute ``BOUNDS = {"key": (lo, hi), ...}`` (inclusive; a tuple-valued key: every element),
# checked by :func:`build` after the key's own checks.  The ranges are those of the vehicles this
# simulator is for (0.05-50 kg multirotors, tail-sitters and quadplanes), wide enough for any of
# them and narrow enough to refuse a typo (1e300 ohm, a 2600 kg quadrotor) with the file and key.
# docs/sitl.md lists them (tests/sitl/test_params.py keeps the two in step).
def _check_bound(value, bound, source: str, key: str):
    if isinstance(value, tuple):
        for i, v in enumerate(value):
            _check_bound(v, bound, source, f"{key}[{i}]")
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    lo, hi = bound
    if not lo <= value <= hi:
        raise ParamError(source, key, f"a value in [{lo:g}, {hi:g}]", value)


def _numeric(tp) -> bool:
    """True for ``float``, ``int`` and tuples (of tuples) of them, optional or not."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return any(_numeric(a) for a in args if a is not type(None))
    if origin is tuple:
        return any(_numeric(a) for a in args if a is not Ellipsis)
    return tp in (float, int)


def _nested(tp) -> list:
    """The dataclasses a field type holds (``X``, ``X | None``, ``tuple[X, ...]``)."""
    if dataclasses.is_dataclass(tp):
        return [tp]
    return [c for a in typing.get_args(tp) if a is not Ellipsis and a is not type(None) for c in _nested(a)]


def unbounded_keys(cls, prefix: str = "") -> list[str]:
    """Numeric keys of ``cls`` and of the dataclasses it holds that have no physical bound (no
    ``BOUNDS`` entry and no :func:`in_range` check), and ``BOUNDS`` entries naming no field; [] when
    every number of the file is bounded."""
    hints = typing.get_type_hints(cls)
    bounds = getattr(cls, "BOUNDS", None) or {}
    out = [f"{prefix}{k} (no such field)" for k in bounds if k not in hints]
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        tp = hints[f.name]
        for sub in _nested(tp):
            out += unbounded_keys(sub, key + ".")
        if _numeric(tp):
            checks = f.metadata.get("check", ())
            checks = checks if isinstance(checks, (list, tuple)) else (checks,)
            if f.name not in bounds and not any(hasattr(c, "bounds") for c in checks):
                out.append(key)
    return out


def bounds_rows(cls, prefix: str = "") -> list[tuple[str, float, float]]:
    """``(key, lo, hi)`` of every ``BOUNDS`` entry of ``cls`` and the dataclasses it holds, in
    field order (the table of docs/sitl.md)."""
    hints = typing.get_type_hints(cls)
    bounds = getattr(cls, "BOUNDS", None) or {}
    rows = []
    for f in dataclasses.fields(cls):
        if f.name in bounds:
            rows.append((f"{prefix}{f.name}", *bounds[f.name]))
        many = typing.get_origin(hints[f.name]) is tuple
        for sub in _nested(hints[f.name]):
            rows += bounds_rows(sub, f"{prefix}{f.name}{'[i]' if many else ''}.")
    return rows


def build(cls, data: Any, source: str, prefix: str = ""):
    """Validate ``data`` (a TOML table) into the frozen dataclass ``cls``.

    Parameters
    ----------
    cls : type
        A dataclass type. Fields may be ``float``, ``int``, ``bool``, ``str``,
        ``tuple[float, ...]``, nested dataclasses, tuples of dataclasses, or
        optional (``X | None``) versions of these.
    data : dict
        The table read from the file.
    source : str
        File name used in error messages.
    prefix : str
        Dotted key path of this table inside the file.

    Raises
    ------
    ParamError
        On the first missing, unknown, mistyped or out-of-range key.
    """
    where = prefix or "<top level>"
    if not isinstance(data, dict):
        raise ParamError(source, where, "a table", data)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    bounds = getattr(cls, "BOUNDS", None) or {}
    for k in data:
        if k not in fields:
            known = ", ".join(sorted(fields))
            raise ParamError(source, f"{prefix}.{k}" if prefix else k, f"no such key (known keys: {known})")
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in data:
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            unit = f.metadata.get("doc", "")
            raise ParamError(source, key, f"this key to be present{(' (' + unit + ')') if unit else ''}")
        value = _convert(hints[name], data[name], source, key)
        check = f.metadata.get("check")
        if check is not None and value is not None:
            checks = check if isinstance(check, (list, tuple)) else (check,)
            for c in checks:
                err = c(value)
                if err:
                    raise ParamError(source, key, err, data[name])
        if value is not None and name in bounds:
            _check_bound(value, bounds[name], source, key)
        kwargs[name] = value
    obj = cls(**kwargs)
    post = getattr(obj, "validate", None)
    if callable(post):
        err = post()
        if err:
            k, expected = err
            raise ParamError(source, f"{prefix}.{k}" if prefix else k, expected)
    return obj


def _file_name(text, source: str, key: str, what: str) -> Path:
    """``text`` as a path, refusing what no file can be named (empty, ``.``, a NUL character)."""
    if not isinstance(text, (str, Path)) or "\x00" in str(text) or not str(text).strip() \
            or Path(str(text)).name in ("", ".", ".."):
        raise ParamError(source, key, what, text)
    return Path(text)


def param_names(kind: str) -> list[str]:
    """Names of the shipped files of a kind (``vehicles``, ``propellers``, ``motors``)."""
    return sorted(p.stem for p in (PARAMS_DIR / kind).glob("*.toml"))


def find_param_file(name, kind: str, relative_to: Path | None = None, source: str | None = None,
                    key: str = "") -> Path:
    """A parameter file named in another file: as given, relative to ``relative_to`` (the naming
    file's folder), or among the shipped ones in ``params/<kind>/`` (``.toml`` optional).

    Raises
    ------
    ParamError
        Naming ``source`` and ``key`` (e.g. the vehicle file and ``rotors[2].propeller``) and
        listing the shipped names of that kind.
    """
    names = param_names(kind)
    singular = kind[:-1]
    what = f"a {singular} file: one of {', '.join(names)} (params/{kind}/) or a path to a .toml file"
    src = str(name) if source is None else source
    p = _file_name(name, src, key, what)
    candidates = [p]
    if relative_to is not None:
        candidates.append(Path(relative_to) / p)
    candidates += [PARAMS_DIR / p, PARAMS_DIR / kind / p]
    for c in candidates:
        for cand in (c, c.with_name(c.name + ".toml")):
            if cand.is_file():
                return cand
    raise ParamError(src, key, what, str(name))


def resolve_vehicle(name_or_path, source: str = "vehicle") -> Path:
    """The vehicle file of a name (``hybrid_plane``: ``params/vehicles/hybrid_plane.toml``) or a
    path to a vehicle .toml file: the one resolver of every tool's ``--vehicle``.

    Raises
    ------
    ParamError
        ``SOURCE: expected a vehicle name (...) or a vehicle .toml file, got ...``, listing the
        shipped vehicles.
    """
    what = f"a vehicle name ({', '.join(param_names('vehicles'))}) or a vehicle .toml file"
    p = _file_name(name_or_path, source, "", what)
    shipped = PARAMS_DIR / "vehicles"
    # as given, a shipped name, or a path under params/ (as campaign records keep it)
    for c in (p, shipped / p, PARAMS_DIR / p):
        for cand in (c, c.with_name(c.name + ".toml")):
            if cand.is_file():
                return cand
    raise ParamError(source, "", what, str(name_or_path))


def resolve(path: str | Path, relative_to: Path | None = None) -> Path:
    """Find a parameter file: as given, relative to ``relative_to``, or under ``params/``."""
    p = _file_name(path, str(path), "<file>", "an existing parameter file")
    candidates = [p]
    if relative_to is not None:
        candidates.append(relative_to / p)
    candidates += [PARAMS_DIR / p, PARAMS_DIR / "propellers" / p, PARAMS_DIR / "vehicles" / p]
    for c in candidates:
        for cand in (c, c.with_suffix(".toml")):
            if cand.is_file():
                return cand
    raise ParamError(str(path), "<file>", "an existing parameter file")


def load_toml(path: str | Path, max_bytes: int = MAX_INPUT_BYTES) -> dict:
    """Read a TOML file (a regular UTF-8 file of at most ``max_bytes``), turning every way it can
    be unreadable into :class:`ParamError` naming the file."""
    p = Path(path)
    try:
        raw = read_limited(p, max_bytes)
    except InputError as exc:
        if str(exc) == "no such file":
            raise ParamError(str(p), "<file>", "an existing file") from None
        raise ParamError(str(p), "<file>", f"a readable TOML file ({exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParamError(str(p), "<file>", f"a UTF-8 text file (byte {exc.start} is not UTF-8)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParamError(str(p), "<syntax>", f"valid TOML ({exc})") from None
    except RecursionError:
        raise ParamError(str(p), "<syntax>", "TOML nested less deeply (arrays or tables inside each other "
                                             "hundreds of levels deep)") from None


class TomlParams:
    """Mixin for parameter dataclasses: ``from_dict`` and ``from_toml`` constructors.

    A subclass names its usual table in the class attribute ``TOML_TABLE``.
    """
    TOML_TABLE: str | None = None

    @classmethod
    def from_dict(cls, data: dict, source: str = "<dict>", prefix: str = ""):
        """Validate a TOML table (raises :class:`ParamError`)."""
        return build(cls, data, source, prefix)

    @classmethod
    def from_toml(cls, path: str | Path, table: str | None = ...):
        """Read ``[table]`` (default ``TOML_TABLE``; the top level if None) of a TOML file."""
        table = cls.TOML_TABLE if table is ... else table
        data = load_toml(path)
        if table is not None:
            if table not in data:
                raise ParamError(str(path), table, "this table to be present")
            data = data[table]
        return build(cls, data, str(path), table or "")


def main_guard(fn: Callable[[], int | None]) -> int:
    """Run a command-line entry point; bad input (:class:`ParamError`, any
    :class:`InputError`) becomes one line on stderr and exit code 2."""
    try:
        return int(fn() or 0)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
