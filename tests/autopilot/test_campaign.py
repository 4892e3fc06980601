"""Campaigns (autopilot.campaign): specs, seeded draws, runs, Dask execution, resume, reports.

The flights here are short hops (a few metres, a few seconds simulated) so that the whole file
runs in well under a minute of CPU; what is checked is the runner (determinism, equality of
serial and distributed results, resume, recorded failures), not the autopilot's envelope.
"""
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from autopilot.campaign import execute
from autopilot.campaign.draw import draw_run
from autopilot.campaign.execute import Interrupted, finished_runs, part_dirs, run_campaign
from autopilot.campaign.report import write_report
from autopilot.campaign.run import build_plant, fly_run
from autopilot.campaign.spec import load_spec
from sitl.physics.params import ParamError

ROOT = Path(__file__).resolve().parents[2]

SHORT = """\
vehicle = "hybrid_quadrotor"
runs = 20
seed = 4242
time_limit_s = 25.0

[scenario]
start = [0.0, 0.0, -20.0]
settle_s = 1.0
leg_time_limit_s = 20.0

[scenario.legs]
count = 1
distance_m = {dist = "uniform", low = 3.0, high = 8.0}
bearing_deg = {dist = "uniform", low = 0.0, high = 360.0}
climb_m = {dist = "uniform", low = -2.0, high = 2.0}

[disturbances]
wind_speed_mps = {dist = "uniform", low = 0.0, high = 3.0}
wind_from_deg = {dist = "uniform", low = 0.0, high = 360.0}
turbulence = {dist = "choice", values = ["none", "light"]}

[variations]
mass_scale = {dist = "normal", mean = 1.0, std = 0.03, low = 0.9, high = 1.1}
cg_offset_m = [{dist = "uniform", low = -0.005, high = 0.005}, 0.0, 0.0]
motor_kv_scale = {dist = "uniform", low = 0.98, high = 1.02}
per_rotor = true
initial_soc = {dist = "uniform", low = 0.6, high = 1.0}

[output]
replay_worst = 0
"""


def _write(tmp_path, text, name="spec.toml"):
    p = Path(tmp_path) / name
    p.write_text(textwrap.dedent(text))
    return p


def _tables(folder):
    return {k: pq.read_table(Path(folder) / f"{k}.parquet") for k in ("runs", "legs", "tracks")}


def _assert_same(a, b):
    ta, tb = _tables(a), _tables(b)
    for k in ta:
        assert ta[k].schema == tb[k].schema, k
        assert ta[k].num_rows == tb[k].num_rows, k
        assert ta[k].equals(tb[k]), f"{k}.parquet differs"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The 20-run short campaign flown serially: (spec path, folder)."""
    d = tmp_path_factory.mktemp("campaign")
    spec_path = _write(d, SHORT)
    out = d / "serial"
    spec = load_spec(spec_path)
    res = run_campaign(spec, out, workers=0, spec_text=spec_path.read_text(), progress=False, say=lambda *a: None)
    assert res["flown"] == 20
    write_report(spec, out, figures=False)
    return spec_path, out


# ---------------------------------------------------------------- spec and draws
def test_draws_are_deterministic_and_within_their_distributions(tmp_path):
    spec = load_spec(_write(tmp_path, SHORT.replace("count = 1", "count = {dist = \"integers\", low = 1, high = 3}")))
    draws = [draw_run(spec, i) for i in range(200)]
    assert [d.columns for d in draws] == [draw_run(spec, i).columns for i in range(200)]     # deterministic
    assert draws[0].columns != draws[1].columns
    for d in draws:
        c = d.columns
        assert 0.0 <= c["wind_speed_mps"] <= 3.0 and 0.0 <= c["wind_from_deg"] <= 360.0
        assert c["turbulence"] in ("none", "light")
        assert 0.9 <= c["mass_scale"] <= 1.1 and -0.005 <= c["cg_offset_x_m"] <= 0.005
        assert c["cg_offset_y_m"] == 0.0 and 0.6 <= c["initial_soc"] <= 1.0
        kv = [c[f"motor_kv_scale_r{i}"] for i in range(1, 5)]
        assert all(0.98 <= k <= 1.02 for k in kv) and len(set(kv)) == 4          # drawn per rotor
        assert 1 <= c["n_legs"] <= 3 and len(d.legs) == c["n_legs"]
        pos = (0.0, 0.0, -20.0)
        for leg in d.legs:
            assert leg.start == pos
            assert 3.0 - 1e-9 <= leg.distance_m <= 8.0 + 1e-9
            assert -2.0 - 1e-9 <= leg.climb_m <= 2.0 + 1e-9 and 10.0 <= -leg.target[2] <= 120.0
            pos = leg.target
        assert ("body.mass_kg", repr(2.6 * c["mass_scale"])) in d.overrides
    # the streams are independent: more legs leave each run's wind and vehicle as they were
    other = load_spec(_write(tmp_path, SHORT.replace("count = 1", "count = 3"), "other.toml"))
    for i in range(5):
        a, b = draw_run(spec, i).columns, draw_run(other, i).columns
        assert {k: v for k, v in a.items() if k != "n_legs"} == {k: v for k, v in b.items() if k != "n_legs"}
    # the normal is clipped, the choice covers its values, the uniform its range
    ms = np.array([d.columns["mass_scale"] for d in draws])
    assert abs(ms.mean() - 1.0) < 0.01 and 0.02 < ms.std() < 0.04
    assert {d.columns["turbulence"] for d in draws} == {"none", "light"}
    ws = np.array([d.columns["wind_speed_mps"] for d in draws])
    assert ws.min() < 0.2 and ws.max() > 2.8


@pytest.mark.parametrize("name,wind", [("envelope_hybrid_quadrotor", 6.0), ("envelope_hybrid_plane", 8.0)])
def test_envelope_specs_cover_the_envelope(name, wind):
    spec = load_spec(name)
    assert spec.scenario.on_ground and spec.runs * spec.scenario.legs.count.value >= 1000
    for i in range(100):
        d = draw_run(spec, i)
        c = d.columns
        assert 10.0 <= c["takeoff_altitude_m"] <= 120.0 and d.legs[0].kind == "takeoff"
        assert 0.0 <= c["wind_speed_mps"] <= wind and c["turbulence"] == "moderate"
        for leg in d.gotos:
            assert 5.0 <= leg.distance_m <= 500.0 + 1e-9 and abs(leg.climb_m) <= 30.0 + 1e-9
            assert 10.0 <= -leg.target[2] <= 120.0
    thesis = load_spec("thesis_wind_mass")
    assert thesis.scenario.start_ned == (0.0, 0.0, -30.0) and thesis.scenario.targets == ((10.0, -150.0, -30.0),)


def test_autopilot_table_replaces_the_vehicle_files_values(tmp_path):
    from autopilot.campaign.spec import autopilot_params_of
    spec = load_spec(_write(tmp_path, SHORT + "[autopilot]\nmax_speed_mps = 8.0\n"))
    p = autopilot_params_of(spec)
    from autopilot.config import autopilot_params
    from sitl.physics.vehicle import load_vehicle
    file_params = autopilot_params(load_vehicle(spec.vehicle))
    assert p.max_speed_mps == 8.0 and p.acceptance_radius_m == file_params.acceptance_radius_m
    assert p.gain_sets == file_params.gain_sets


def test_variations_build_the_plant_by_the_param_mechanism(tmp_path):
    spec = load_spec(_write(tmp_path, SHORT.replace("per_rotor = true\n", "per_rotor = true\nbattery_capacity_scale = 0.8\n"
                                                    "inertia_scale = 1.2\nmotor_resistance_scale = 1.5\n")
                            + "[variations.param]\n\"ground.crash_speed_mps\" = 4.5\n"))
    inputs = draw_run(spec, 3)
    c = inputs.columns
    plant = build_plant(spec, inputs)
    p = plant.params
    assert p.body.mass_kg == 2.6 * c["mass_scale"]
    assert p.body.inertia_kgm2[1][1] == 0.062 * 1.2
    assert p.rotors[0].position_m == (0.12 - c["cg_offset_x_m"], 0.33, -0.22)
    assert p.ground.gear_points_m[0][0] == -0.25 - c["cg_offset_x_m"]
    assert p.strips[0].position_m[0] == -0.01 - c["cg_offset_x_m"]
    assert p.battery.capacity_Ah == 5.0 * 0.8 and p.ground.crash_speed_mps == 4.5
    assert plant.motors[1].kv_rpm_per_V == 380.0 * c["motor_kv_scale_r2"]
    assert plant.motors[1].resistance_ohm == 0.04 * 1.5
    assert c["param.ground.crash_speed_mps"] == 4.5
    assert plant.wind.params.steady_ned_mps[0] == pytest.approx(
        -c["wind_speed_mps"] * math.cos(math.radians(c["wind_from_deg"])))
    res = fly_run(spec, 3, keep=True)                                  # starts at the drawn state of charge
    assert res.flown.x[0, -1] == pytest.approx((1 - c["initial_soc"]) * 0.8 * 5.0 * 3600.0)


def test_motor_overrides_in_the_vehicle_file():
    from sitl.__main__ import load_vehicle_with
    v = load_vehicle_with("hybrid_quadrotor", [("rotors[2].motor_overrides.kv_rpm_per_V", "400.0")], None, None)
    assert [m.kv_rpm_per_V for m in v.motors] == [380.0, 380.0, 400.0, 380.0]
    with pytest.raises(ParamError, match=r"rotors\[0\]\.motor_overrides\.kv: expected no such key"):
        load_vehicle_with("hybrid_quadrotor", [("rotors[0].motor_overrides.kv", "400.0")], None, None)
    with pytest.raises(ParamError, match=r"rotors\[0\]\.motor_overrides\.resistance_ohm: expected a value > 0"):
        load_vehicle_with("hybrid_quadrotor", [("rotors[0].motor_overrides.resistance_ohm", "-1.0")], None, None)


BAD_SPECS = [
    ("runs = 0", r"runs: expected a value in \[1, 10000000\], got 0"),
    ("runs = 20\nwings = 2", r"wings: expected no such key"),
    ("[variations]\nmass_scale = {dist = \"normal\", mean = 1.0, std = 0.1}",
     r"variations.mass_scale.low: expected a clip bound"),
    ("[variations]\nmass_scale = {dist = \"uniform\", low = 0.1, high = 1.2}",
     r"variations.mass_scale.low: expected a number in \[0.2, 5\]"),
    ("[disturbances]\nturbulence = \"stormy\"", r"disturbances.turbulence: expected one of 'none'"),
    ("[disturbances]\nwind_speed_mps = {dist = \"gauss\"}", r"disturbances.wind_speed_mps.dist: expected one of"),
    ("[scenario]\nstart = \"ground\"\ntargets = [[0.0, 0.0, -10.0]]\n[scenario.legs]\ncount = 2",
     r"scenario.targets: expected either targets"),
    ("[scenario]\ntargets = [[0.0, 0.0]]", r"scenario.targets\[0\]: expected a list of 3 values"),
    ("[autopilot]\nmax_sped_mps = 10.0", r"autopilot.max_sped_mps: expected no such key"),
    ("[variations.param]\nbody = {mass_kg = 3.0}", r"variations.param.body: expected a value or a distribution"),
]


def _bad_spec(tmp_path, change):
    """The short spec with one table or key replaced by ``change``."""
    base = {"top": 'vehicle = "hybrid_quadrotor"\nruns = 20\nseed = 1\ntime_limit_s = 20.0\n',
            "scenario": "[scenario]\nstart = [0.0, 0.0, -20.0]\ntargets = [[5.0, 0.0, -20.0]]\n"}
    if change.startswith("runs"):
        base["top"] = base["top"].replace("runs = 20\n", change + "\n")
    elif change.startswith("[scenario]"):
        base["scenario"] = change + "\n"
    else:
        base["extra"] = change + "\n"
    return _write(tmp_path, "".join(base.values()), "bad.toml")


@pytest.mark.parametrize("change,message", BAD_SPECS)
def test_bad_spec_is_refused_naming_file_and_key(tmp_path, change, message):
    p = _bad_spec(tmp_path, change)
    with pytest.raises(ParamError, match=message) as exc:
        load_spec(p)
    assert str(exc.value).startswith(f"{p}: ")


@pytest.mark.parametrize("change", [BAD_SPECS[1][0], BAD_SPECS[2][0]])
def test_bad_spec_gives_one_line_and_exit_2(tmp_path, change):
    p = _bad_spec(tmp_path, change)
    r = subprocess.run([sys.executable, "-m", "autopilot.campaign", str(p), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {p}: ") and "expected" in lines[0], r.stderr
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- runs
def test_a_run_flies_what_autopilot_fly_flies(tmp_path):
    """The campaign's loop is fly()'s: the same start, physics, truth samples and settle rule."""
    from autopilot.core import Autopilot
    from autopilot.fly import fly
    from sitl.physics.vehicle import load_vehicle
    spec = load_spec(_write(tmp_path, """\
        vehicle = "hybrid_quadrotor"
        runs = 1
        seed = 0
        time_limit_s = 40.0
        [scenario]
        start = [0.0, 0.0, -20.0]
        targets = [[9.0, -12.0, -20.0]]
        """))
    res = fly_run(spec, 0, keep=True)
    ap = Autopilot(load_vehicle("hybrid_quadrotor"), home_ned_m=(0.0, 0.0, 0.0))
    f = fly("hybrid_quadrotor", [0.0, 0.0, -20.0], [[9.0, -12.0, -20.0]], duration_s=40.0, autopilot=ap)
    g = res.flown
    assert res.row["outcome"] == "arrived" and len(g.t_s) == len(f.t_s)
    assert np.array_equal(g.x, f.x) and np.array_equal(g.u, f.u) and g.phases == f.phases
    assert res.row["final_error_m"] == pytest.approx(f.metrics["final_error_m"], abs=0.0)


def test_ground_start_takes_off_and_lands(tmp_path):
    spec = load_spec(_write(tmp_path, """\
        vehicle = "hybrid_quadrotor"
        runs = 1
        seed = 3
        time_limit_s = 90.0
        [scenario]
        start = "ground"
        takeoff_altitude_m = 12.0
        targets = [[6.0, 0.0, -12.0]]
        land = true
        settle_s = 1.0
        """))
    res = fly_run(spec, 0, keep=True)
    kinds = [(leg["kind"], leg["outcome"]) for leg in res.legs]
    print(kinds, res.row["outcome"], res.row["crash"], res.row["error"])
    assert [k for k, _ in kinds] == ["takeoff", "goto", "land"]
    assert kinds[0][1] == "arrived" and res.legs[0]["arrival_time_s"] > 5.0
    assert res.row["takeoff_time_s"] == res.legs[0]["arrival_time_s"] and res.row["error"] is None
    assert res.row["ended_by"] == ("arrived" if res.row["outcome"] == "arrived" else res.row["ended_by"])
    if res.row["outcome"] == "arrived":
        assert res.row["landing_error_m"] < 1.0 and res.flown.phases[-1] == "ground"
    assert res.legs[0]["pass_overshoot"] is None and res.legs[0]["passed"] is True


def test_a_failing_run_is_recorded_not_fatal(tmp_path):
    spec_path = _write(tmp_path, SHORT + '[variations.param]\n"ground.crash_speed_mps" = '
                                         '{dist = "choice", values = [3.0, -1.0]}\n')
    spec = load_spec(spec_path, runs=8)
    out = tmp_path / "out"
    run_campaign(spec, out, workers=0, spec_text=spec_path.read_text(), progress=False, say=lambda *a: None)
    write_report(spec, out, figures=False)
    runs = pq.read_table(out / "runs.parquet").to_pylist()
    legs = pq.read_table(out / "legs.parquet").to_pylist()
    bad = [r for r in runs if r["param.ground.crash_speed_mps"] == -1.0]
    good = [r for r in runs if r["param.ground.crash_speed_mps"] == 3.0]
    assert bad and good and len(runs) == 8
    for r in bad:
        assert r["outcome"] == "error" and r["final_error_m"] is None
        assert "ground.crash_speed_mps: expected a value > 0, got -1.0" in r["error"]
        assert [leg["outcome"] for leg in legs if leg["run"] == r["run"]] == ["error"]
    assert all(r["outcome"] != "error" and r["error"] is None for r in good)
    assert "## Errors" in (out / "summary.md").read_text()


def test_an_error_during_the_flight_keeps_the_flown_part(tmp_path, monkeypatch):
    """A command refused in flight (here: the autopilot refuses the goto) ends the run as an error."""
    from autopilot.api import CommandResult
    from autopilot.core import Autopilot
    spec = load_spec(_write(tmp_path, SHORT), runs=1)
    monkeypatch.setattr(Autopilot, "goto", lambda self, *a, **k: CommandResult(False, "no gotos today"))
    res = fly_run(spec, 0)
    assert res.row["outcome"] == "error" and "refused: no gotos today" in res.row["error"]
    assert res.legs[0]["outcome"] == "error"


# ---------------------------------------------------------------- execution
def test_local_cluster_equals_serial(reference, tmp_path):
    spec_path, serial = reference
    spec = load_spec(spec_path)
    out = tmp_path / "cluster"
    res = run_campaign(spec, out, workers=2, spec_text=spec_path.read_text(), progress=False, say=lambda *a: None)
    assert res["flown"] == 20
    write_report(spec, out, figures=False)
    _assert_same(serial, out)


@pytest.mark.filterwarnings("ignore:Port .* is already in use")       # another cluster's HTTP port
def test_scheduler_address_equals_serial(reference, tmp_path):
    from distributed import LocalCluster
    from autopilot.campaign.__main__ import main
    spec_path, serial = reference
    out = tmp_path / "remote"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        code = main([str(spec_path), "--out", str(out), "--scheduler", cluster.scheduler_address, "--quiet",
                     "--no-figures"])
    assert code == 0
    _assert_same(serial, out)


def test_resume_skips_finished_runs(reference, tmp_path):
    spec_path, serial = reference
    out = tmp_path / "resumed"
    quiet = dict(spec_text=spec_path.read_text(), progress=False, say=lambda *a: None)
    first = run_campaign(load_spec(spec_path, runs=10), out, workers=0, **quiet)
    assert first["flown"] == 10 and sorted(finished_runs(out)) == list(range(10))
    parts = {p.name: (p / "runs.parquet").read_bytes() for p in part_dirs(out)}
    second = run_campaign(load_spec(spec_path), out, workers=0, **quiet)
    assert second == {**second, "flown": 10, "skipped": 10}          # only the 10 new runs flew
    assert all((out / "parts" / n / "runs.parquet").read_bytes() == b for n, b in parts.items())
    assert run_campaign(load_spec(spec_path), out, workers=0, **quiet)["flown"] == 0
    write_report(load_spec(spec_path), out, figures=False)
    _assert_same(serial, out)
    # a different spec in the same folder is refused, naming what differs
    other = _write(tmp_path, spec_path.read_text().replace("high = 3.0", "high = 4.0"), "other.toml")
    with pytest.raises(ParamError, match="differs in disturbances.wind_speed_mps"):
        run_campaign(load_spec(other), out, workers=0, **quiet)


def test_ctrl_c_keeps_finished_runs(reference, tmp_path, monkeypatch):
    spec_path, serial = reference
    spec = load_spec(spec_path)
    out = tmp_path / "interrupted"
    calls = []
    real = execute.fly_chunk

    def flaky(spec, indices):
        calls.append(indices)
        if len(calls) == 6:
            raise KeyboardInterrupt
        return real(spec, indices)
    monkeypatch.setattr(execute, "fly_chunk", flaky)
    quiet = dict(spec_text=spec_path.read_text(), progress=False, say=lambda *a: None)
    with pytest.raises(Interrupted, match="5 of 20 runs"):
        run_campaign(spec, out, workers=0, **quiet)
    assert sorted(finished_runs(out)) == list(range(5))
    monkeypatch.setattr(execute, "fly_chunk", real)
    assert run_campaign(spec, out, workers=0, **quiet)["flown"] == 15
    write_report(spec, out, figures=False)
    _assert_same(serial, out)


# ---------------------------------------------------------------- outputs
def test_tables_summary_figures_and_replay(reference, tmp_path):
    from autopilot.campaign.replay import replay
    spec_path, serial = reference
    spec = load_spec(spec_path)
    runs = pq.read_table(serial / "runs.parquet")
    legs = pq.read_table(serial / "legs.parquet")
    assert runs.column("run").to_pylist() == list(range(20))
    assert {"wind_speed_mps", "mass_scale", "outcome", "final_error_m", "max_overshoot_m", "flight_time_s",
            "min_height_m", "max_altitude_loss_m", "max_bank_deg", "max_tilt_deg", "energy_Wh",
            "min_battery_V", "error"} <= set(runs.column_names)
    assert {"pass_arrived", "pass_overshoot", "pass_altitude_loss", "pass_min_height", "pass_time", "passed",
            "time_ratio", "overshoot_m", "arrival_time_s"} <= set(legs.column_names)
    assert legs.num_rows == 20 and set(runs.column("outcome").to_pylist()) <= {"arrived", "crashed", "timeout"}
    s = write_report(spec, serial, figures=True)
    for name in ("summary.md", "summary.csv", "worst_runs.csv", "histograms.png", "failure_vs_wind.png",
                 "tracks.png"):
        assert (serial / name).is_file() and serial / name in s["paths"], name
    text = (serial / "summary.md").read_text()
    assert "## Outcomes" in text and "## Goto legs against the envelope" in text
    r = replay(serial, 7, tmp_path / "replay", say=lambda *a: None)
    assert r["differs"] == []                                        # the same run, bit for bit
    for name in ("truth.csv", "path.png", "time_histories.png", "run.json"):
        assert (tmp_path / "replay" / name).is_file()
    header = (tmp_path / "replay" / "truth.csv").read_text().splitlines()[0]
    assert header.startswith("t_s,north_m,east_m,down_m")


@pytest.mark.filterwarnings("ignore:Port .* is already in use")
def test_a_failed_dask_task_keeps_the_finished_runs(tmp_path, monkeypatch):
    from distributed import LocalCluster
    from autopilot.campaign.execute import TaskFailed
    spec_path = _write(tmp_path, SHORT)
    spec = load_spec(spec_path, runs=4)
    real = execute.fly_chunk

    def lost(spec, indices):
        if 2 in indices:
            raise OSError("worker lost")
        return real(spec, indices)
    monkeypatch.setattr(execute, "fly_chunk", lost)
    out = tmp_path / "out"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        with pytest.raises(TaskFailed, match="OSError: worker lost"):
            run_campaign(spec, out, scheduler=cluster.scheduler_address, chunk=2, spec_text=spec_path.read_text(),
                         progress=False, say=lambda *a: None)
    assert sorted(finished_runs(out)) in ([], [0, 1])            # whatever finished first is kept
