"""Bad input to ``python -m autopilot.fly``, ``autopilot.design.trim`` and ``autopilot.campaign``: one
line naming the option (or the file and key), exit status 2; the options they share with
``python -m sitl`` read the same way."""
from __future__ import annotations

import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from tests.cli_checks import one_line
from tests.cli_checks import run as cli_run

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
QUAD = ROOT / "params" / "vehicles" / "hybrid_quadrotor.toml"


def run(module: str, *args, timeout: float = 300.0):
    return cli_run(*args, module=module, timeout=timeout)


@pytest.mark.parametrize("module", ["autopilot.fly", "autopilot.campaign", "autopilot.design.trim"])
def test_version(module):
    out = run(module, "--version")
    assert out.returncode == 0 and out.stdout.strip() == f"python -m {module} {version('hybrid-vtol-sitl')}"


# ---------------------------------------------------------------------- autopilot.fly
def test_fly_reads_negative_vectors_and_vehicle_files():
    from autopilot.fly import build_parser
    a = build_parser().parse_args(["--vehicle", str(QUAD), "--start", "-10,0,-30", "--target", "-120,60,-50",
                                   "--target", "0,-5.5,-20", "--wind", "-5,0,0", "--gust", "5,2,0,-3,0"])
    assert a.vehicle == str(QUAD)
    assert a.start == (-10.0, 0.0, -30.0) and a.target == [(-120.0, 60.0, -50.0), (0.0, -5.5, -20.0)]
    assert a.wind == (-5.0, 0.0, 0.0) and a.gust == (5.0, 2.0, 0.0, -3.0, 0.0)
    # end to end: the error is the duration given after them, not "expected one argument"
    one_line(run("autopilot.fly", "--start", "-10,0,-30", "--target", "-120,60,-50", "--wind", "-5,0,0",
                 "--duration", "0"), "argument --duration")


def test_the_gust_is_one_format_in_both_tools():
    """``--gust START,DURATION,N,E,D`` gives the same wind in autopilot.fly and python -m sitl."""
    from autopilot.fly import build_parser as fly_parser
    from sitl import cli
    from sitl.__main__ import build_parser as sitl_parser
    argv = ["--wind", "-3,1,0", "--gust", "5,2,0,-4,1", "--gust-shape", "ramp", "--turbulence", "light",
            "--wind-seed", "7"]
    a, b = fly_parser().parse_args(argv), sitl_parser().parse_args(argv)
    wa, wb = cli.wind_from_args(a, 20.0), cli.wind_from_args(b, 20.0)
    assert wa.params == wb.params
    assert wa.params.gust_amplitude_ned_mps == (0.0, -4.0, 1.0) and wa.params.gust_shape == "ramp"
    assert fly_parser().parse_args(["--seed", "7"]).wind_seed == 7          # the old name still works
    assert cli.wind_from_args(fly_parser().parse_args([]), 20.0, calm_as_none=True) is None


@pytest.mark.parametrize("args, parts", [
    (["--vehicle", "hybrid_plan"], ["argument --vehicle", "hybrid_plane, hybrid_quadrotor", "'hybrid_plan'"]),
    (["--gust", "5", "2", "3"], ["argument --gust", "START,DURATION,N,E,D"]),     # the old three-number form
    (["--gust", "5,0,0,3,0"], ["--gust: gust_duration_s: expected a value > 0"]),
    (["--wind", "1e9,0,0"], ["--wind: steady_ned_mps[0]"]),
    (["--target", "1e9,0,-30"], ["argument --target", "N must lie in [-100000, 100000] m"]),
    (["--start", "0,0,nan"], ["argument --start", "finite"]),
    (["--duration", "inf"], ["argument --duration"]),
    (["--sensor-seed", "3"], ["--sensor-seed: needs --estimator on"]),
    (["--sensor-seed", "-1", "--estimator", "on"], ["argument --sensor-seed", "an integer in [0, "]),
    (["--out", str(QUAD)], ["argument --out", "existing file"]),
    (["--out", "/proc/hybrid-fly-test"], ["--out", "written"]),
])
def test_fly_bad_options(args, parts):
    one_line(run("autopilot.fly", *args), *parts)


def test_fly_bad_vehicle_files(tmp_path):
    heavy = tmp_path / "heavy.toml"
    heavy.write_text(QUAD.read_text().replace("mass_kg = 2.6", "mass_kg = 40.0"))
    one_line(run("autopilot.fly", "--vehicle", heavy, "--out", tmp_path / "o"), f"{heavy}: body.mass_kg",
             "hovering needs")
    gains = tmp_path / "gains.toml"
    gains.write_text(QUAD.read_text().replace("max_position_m = 4.0", "max_position_m = 1e300"))
    one_line(run("autopilot.fly", "--vehicle", gains, "--out", tmp_path / "o"),
             f"{gains}: autopilot.gain_sets[0].max_position_m: expected a value in [0.01, 100]")


def test_fly_a_refused_target_names_the_option(tmp_path):
    out = run("autopilot.fly", "--target", "10,0,10", "--duration", "5", "--out", tmp_path / "o")
    one_line(out, "--target", "TGT_MIN_ALT")


# ---------------------------------------------------------------------- autopilot.design.trim
def test_trim_bad_input(tmp_path):
    one_line(run("autopilot.design.trim", "--vehicle", "hybrid_plan", "--out", tmp_path), "--vehicle", "hybrid_quadrotor")
    one_line(run("autopilot.design.trim", "--props", ".", "--out", tmp_path), "--props", "apc_14x10e")
    one_line(run("autopilot.design.trim", "--heading-deg", "-1e9", "--out", tmp_path), "argument --heading-deg")
    heavy = tmp_path / "heavy.toml"
    heavy.write_text(QUAD.read_text().replace("mass_kg = 2.6", "mass_kg = 40.0"))
    one_line(run("autopilot.design.trim", "--vehicle", heavy, "--airspeeds", "0", "--no-plots", "--quiet", "--out", tmp_path),
             f"{heavy}: body.mass_kg", "hovering needs")


# ---------------------------------------------------------------------- autopilot.campaign
def test_campaign_bad_input(tmp_path):
    one_line(run("autopilot.campaign", "thesis_wind_mass", "--out", QUAD), "argument --out", "existing file")
    one_line(run("autopilot.campaign", ".", "--out", tmp_path), "<file>")
    one_line(run("autopilot.campaign", "replay", tmp_path, "-1"), "argument RUN", ">= 0")
    spec = tmp_path / "s.toml"
    spec.write_text((ROOT / "params" / "campaigns" / "thesis_wind_mass.toml").read_text().replace(
        'vehicle = "hybrid_quadrotor"', 'vehicle = "hybrid_plan"'))
    one_line(run("autopilot.campaign", spec, "--out", tmp_path / "o"), f"{spec}: vehicle", "hybrid_quadrotor")
