"""Bad input to the command-line tools: one line naming the option (or the file and key), exit 2.

``python -m sitl``, ``python -m sitl.tools.demo`` and the ground-station scripts as subprocesses (they
fail before any kernel is compiled or gain designed), and the shared parser (``sitl/cli.py``).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pytest

from sitl import cli
from tests.cli_checks import one_line, run

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
FAKE = "tests.integration.fake_autopilot:FakeEmbedded"
QUAD = ROOT / "params" / "vehicles" / "hybrid_quadrotor.toml"
GCS = ROOT / "gcs_scripts"


def sitl(*args):
    """``python -m sitl`` with the test double as controller, no logs, no outputs."""
    return run("--no-logs", "--out", "none", "--duration", "0.01", "--speedup", "0", "--controller", FAKE, *args)


# ---------------------------------------------------------------------- vehicle files
def test_a_non_utf8_vehicle_file(tmp_path):
    p = tmp_path / "latin1.toml"
    p.write_bytes(QUAD.read_bytes().replace(b"Quadrotor tail-sitter", "Quadrotor tail-sitter \xe0 4".encode("latin-1")))
    one_line(sitl("--vehicle", p), str(p), "UTF-8")


def test_a_deeply_nested_vehicle_file(tmp_path):
    p = tmp_path / "deep.toml"
    p.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    one_line(sitl("--vehicle", p), str(p), "nested")


@pytest.mark.parametrize("override, parts", [
    ("rotors=[]", ["rotors: expected at least one rotor"]),
    ("strips=[]", ["strips: expected at least one wing strip"]),
    ('rotors[2].propeller="."', ["rotors[2].propeller: expected a propeller file", "apc_14x10e", "apc_17x8e"]),
    ('rotors[1].motor=""', ["rotors[1].motor: expected a motor file", "quadrotor_motor", "plane_lift_motor"]),
    ('rotors[0].propeller="apc\\u0000.toml"', ["rotors[0].propeller: expected a propeller file"]),   # a NUL
    ("body.mass_kg=-2.6", ["body.mass_kg: expected a value > 0, got -2.6"]),
    ("body.mass_kg=nan", ["body.mass_kg: expected a finite number"]),
    ("body.mass_kg=2600", ["body.mass_kg: expected a value in [0.05, 50]"]),
    ("battery.cells_series=40", ["battery.cells_series: expected a value in [1, 14]"]),
    ("rotors[0].motor_overrides.resistance_ohm=1e300",
     ["rotors[0].motor_overrides.resistance_ohm: expected a value in [0.0001, 10]"]),
    ("ground.crash_speed_mps=inf", ["ground.crash_speed_mps: expected a finite number"]),
])
def test_bad_vehicle_values_name_the_file_and_key(override, parts):
    one_line(sitl("--param", override), "hybrid_quadrotor.toml", *parts)


def test_a_deeply_nested_param_value():
    one_line(sitl("--param", "body.mass_kg=" + "[" * 30_000 + "]" * 30_000), "body.mass_kg", "nested")   # argv < 128 kB


def test_a_misspelt_vehicle_lists_the_names():
    one_line(sitl("--vehicle", "hybrid_plan"), "--vehicle", "hybrid_plane, hybrid_quadrotor", "'hybrid_plan'")


def test_gain_set_bounds_with_the_real_autopilot():
    """Refused when the autopilot reads its table, before any gain is designed."""
    out = run("--no-logs", "--out", "none", "--duration", "0.01", "--param",
              "autopilot.gain_sets[1].max_position_m=1e300")
    one_line(out, "hybrid_quadrotor.toml", "autopilot.gain_sets[1].max_position_m: expected a value in [0.01, 100]")


def test_a_vehicle_that_cannot_hover(tmp_path):
    """40 kg on four 14 in props: the autopilot's gain design and sitl.tools.demo say so in one line
    (not brentq's 'f(a) and f(b) must have different signs')."""
    out = run("--no-logs", "--out", "none", "--duration", "0.01", "--param", "body.mass_kg=40")
    one_line(out, "hybrid_quadrotor.toml", "body.mass_kg", "hovering needs 392.3 N", "at full voltage")
    p = tmp_path / "heavy.toml"
    p.write_text(QUAD.read_text().replace("mass_kg = 2.6", "mass_kg = 40.0"))
    out = run("--vehicle", p, "--duration", "1", "--out", tmp_path / "demo", module="sitl.tools.demo")
    one_line(out, f"{p}: body.mass_kg", "hovering needs 392.3 N")


# ---------------------------------------------------------------------- options
@pytest.mark.parametrize("args, parts", [
    (["--physics-hz", "0"], ["argument --physics-hz", "[250, 100000] Hz"]),
    (["--physics-hz", "-1000"], ["argument --physics-hz", "[250, 100000] Hz"]),
    (["--physics-hz", "nan"], ["argument --physics-hz"]),
    (["--physics-hz", "3000"], ["argument --physics-hz", "no whole-microsecond period"]),
    (["--physics-hz", "1250"], ["must divide the physics rate"]),          # the 100 Hz controller
    (["--gust", "5,0,1,0,0"], ["--gust: gust_duration_s: expected a value > 0"]),
    (["--gust", "5,0.01,1,0,0"], ["--gust: gust_duration_s: expected a value in [0.1, 3600]"]),
    (["--gust", "5,2,0,1e9,0"], ["--gust: gust_amplitude_ned_mps[1]: expected a value in [-50, 50]"]),
    (["--wind=1e9,0,0"], ["--wind: steady_ned_mps[0]: expected a value in [-50, 50]"]),
    (["--wind", "-1e9,0,0"], ["--wind: steady_ned_mps[0]: expected a value in [-50, 50]"]),
    (["--turbulence-sigma", "1e9"], ["--turbulence-sigma: sigma_mps: expected a value in [0, 10]"]),
    (["--wind-seed", "-3"], ["--wind-seed: seed: expected a value >= 0"]),
    (["--controller", "os:system"], ["--controller os:system", "standard library"]),
    (["--controller", "builtins:eval"], ["--controller builtins:eval", "standard library"]),
    (["--controller", "sitl.loop:SimLoop"], ["without an update"]),
    (["--controller", "sitl.loop:write_run_info"], ["not a controller factory"]),
    (["--params", "/dev/zero"], ["argument --params", "not a regular file"]),
    (["--out", "udp:no-such-host.invalid:14550"], ["--out udp:no-such-host.invalid:14550", "cannot resolve host"]),
    (["--bind", ""], ["argument --bind", "empty", "0.0.0.0"]),
    (["--takeoff-alt", "inf"], ["argument --takeoff-alt", "[1, 500] m"]),
    (["--takeoff-alt", "-5"], ["argument --takeoff-alt", "[1, 500] m"]),
    (["--home", "-35.3,149.1,1e9"], ["argument --home", "altitude"]),
    (["--duration", "0"], ["argument --duration"]),
    (["--rate", "ATTITUDE=1e9"], ["--rate ATTITUDE=1e9", "[0, 1000]"]),
    (["--wind", "-5,0"], ["argument --wind", "--wind needs 3"]),
])
def test_bad_options_are_one_line(args, parts):
    one_line(sitl(*args), *parts)


def test_log_dir_must_be_a_writable_folder(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    for d, parts in ((f, ["argument --log-dir", "existing file"]), ("/proc/hybrid-sitl-test", ["--log-dir", "written"])):
        one_line(run("--out", "none", "--duration", "0.01", "--controller", FAKE, "--log-dir", d), *parts)


def test_bind_all_interfaces_is_warned():
    """0.0.0.0 is allowed with a warning line (the run then stops at a bad mass: no flight needed)."""
    out = sitl("--bind", "0.0.0.0", "--param", "body.mass_kg=-1")
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 2, out.stderr
    assert lines[0].startswith("warning: --bind 0.0.0.0") and "body.mass_kg" in lines[1]


def test_negative_vectors_are_values():
    from sitl.__main__ import build_parser
    a = build_parser().parse_args(["--wind", "-5,0,0", "--home", "-35.3,149.1,584", "--gust", "-0,2,-3,0,0",
                                   "--vehicle", "hybrid_plane", "--wind-seed", "-0"])
    assert a.wind == (-5.0, 0.0, 0.0) and a.home == (-35.3, 149.1, 584.0) and a.gust == (0.0, 2.0, -3.0, 0.0, 0.0)
    a = build_parser().parse_args(["--hom", "-5,-1,-2"])           # an abbreviated option as well
    assert a.home == (-5.0, -1.0, -2.0)
    # and end to end: the error is the mass given after them, not "expected one argument"
    one_line(sitl("--wind", "-5,0,0", "--home", "-35.3,149.1,584", "--param", "body.mass_kg=-1"), "body.mass_kg")


def test_a_nul_in_a_file_name_is_refused():
    for t in (cli.path_text, cli.output_dir, cli.input_file):
        with pytest.raises(argparse.ArgumentTypeError, match="NUL"):
            t("runs/a\x00b")
    with pytest.raises(argparse.ArgumentTypeError, match="vehicle name"):
        cli.vehicle("hybrid\x00plane")


@pytest.mark.parametrize("module", ["sitl", "sitl.tools.demo"])
def test_version(module):
    from importlib.metadata import version
    out = run("--version", module=module)
    assert out.returncode == 0 and out.stdout.strip() == f"python -m {module} {version('hybrid-vtol-sitl')}"


def test_demo_options():
    one_line(run("--vehicle", "hybrid_plan", module="sitl.tools.demo"), "argument --vehicle", "hybrid_quadrotor")
    one_line(run("--duration", "-1", module="sitl.tools.demo"), "argument --duration")
    one_line(run("--out", QUAD, module="sitl.tools.demo"), "argument --out", "existing file")


def test_the_parser_joins_only_values():
    ap = cli.ArgumentParser(prog="t", version=False)
    ap.add_argument("--v", type=cli.vector(3, "--v", "N,E,D"))
    ap.add_argument("--flag", action="store_true")
    ap.add_argument("pos", nargs="*")
    a = ap.parse_args(["--v", "-1,-2,-3", "--flag", "--", "-4,5,6"])
    assert a.v == (-1.0, -2.0, -3.0) and a.flag and a.pos == ["-4,5,6"]


def test_the_parser_error_is_one_line(capsys):
    ap = cli.ArgumentParser(prog="tool", version=False)
    ap.add_argument("--n", type=cli.number(0.0, 1.0))
    with pytest.raises(SystemExit) as info:
        ap.parse_args(["--n", "7"])
    assert info.value.code == 2
    assert capsys.readouterr().err == "error: argument --n: expected a number in [0, 1], got '7' (see tool --help)\n"


def test_make_output_dir(tmp_path):
    assert cli.make_output_dir(tmp_path / "a" / "b", "--out").is_dir()
    with pytest.raises(cli.InputError, match="--out .*existing file"):
        cli.make_output_dir(QUAD, "--out")


def test_read_limited(tmp_path):
    p = tmp_path / "f"
    p.write_bytes(b"x" * 11)
    assert cli.read_limited(p, 11) == b"x" * 11
    with pytest.raises(cli.InputError, match="larger"):
        cli.read_limited(p, 10)
    with pytest.raises(cli.InputError, match="not a regular file"):
        cli.read_limited("/dev/zero")


# ---------------------------------------------------------------------- ground-station scripts
SCRIPTS = ["watch.py", "takeoff_goto_land.py", "goto_local.py", "goto_global.py", "fly_mission.py", "plot_tlog.py"]


@pytest.mark.parametrize("name", SCRIPTS)
def test_gcs_script_version(name):
    from importlib.metadata import version
    out = run("--version", script=GCS / name)
    assert out.returncode == 0 and out.stdout.strip() == f"{name} {version('hybrid-vtol-sitl')}", out.stderr


@pytest.mark.parametrize("name, args, parts", [
    # the negative values are read as values: the error is the later, bad option
    ("goto_local.py", ["--velocity", "-1,0,-0.5", "--north", "-30", "--timeout", "nan"], ["argument --timeout"]),
    ("goto_local.py", ["--velocity", "-1,0"], ["argument --velocity", "--velocity needs 3"]),
    ("takeoff_goto_land.py", ["--north", "-30", "--lat", "-35.36", "--lon", "149.16", "--alt", "-5"],
     ["argument --alt", "[1, 500]"]),
    ("goto_global.py", ["--lat", "-95", "--lon", "149", "--alt", "10"], ["argument --lat", "[-90, 90]"]),
    ("fly_mission.py", ["--file", "/dev/zero"], ["argument --file", "not a regular file"]),
    ("watch.py", ["--sysid", "300"], ["argument --sysid", "[1, 255]"]),
])
def test_gcs_script_options(name, args, parts):
    one_line(run(*args, script=GCS / name), *parts)
