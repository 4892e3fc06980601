"""Parameter files refused with one line naming the file and the key: unreadable files, empty
tables, bad file names, and the physical bounds of every numeric key."""
from __future__ import annotations

import copy
import math
import re
import tomllib
from pathlib import Path

import pytest

from autopilot.config import AutopilotParams, GainSetParams, autopilot_params
from sitl.physics.airfoil import AIRFOIL_DIR, load_airfoil
from sitl.physics.motor import MotorParams, load_motor
from sitl.physics.params import (PARAMS_DIR, ParamError, bounds_rows, build, find_param_file, load_toml, resolve_vehicle,
                         unbounded_keys)
from sitl.physics.propeller import PropellerParams, load_propeller
from sitl.physics.vehicle import Vehicle, VehicleParams, load_vehicle
from sitl.physics.wind import WindParams
from sitl.sensors.params import SensorParams, sensor_params

ROOT = Path(__file__).resolve().parents[2]
VEHICLE_FILES = sorted((PARAMS_DIR / "vehicles").glob("*.toml"))
QUAD = PARAMS_DIR / "vehicles" / "hybrid_quadrotor.toml"


def _data(path=QUAD) -> dict:
    return tomllib.loads(path.read_text())


def _write(tmp_path, data: dict, name="v.toml") -> Path:
    """A vehicle file in tmp_path whose propellers and motors are the shipped ones."""
    def val(v):
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\x00", "\\u0000") + '"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("inf" if v == math.inf else ("-inf" if v == -math.inf else repr(v)))
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + "}"
        return repr(v)

    lines = []

    def table(prefix, d):
        lines.extend(f"{k} = {val(v)}" for k, v in d.items()
                     if not isinstance(v, dict) and not (isinstance(v, list) and v and isinstance(v[0], dict)))
        for k, v in d.items():
            if isinstance(v, dict):
                lines.append(f"[{prefix}{k}]")
                table(f"{prefix}{k}.", v)
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    lines.append(f"[[{prefix}{k}]]")
                    table(f"{prefix}{k}.", item)
    table("", data)
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def _refused(fn, *parts):
    with pytest.raises(ParamError) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg
    for part in parts:
        assert part in msg, msg
    return msg


# ---------------------------------------------------------------------- unreadable files
def test_the_writer_round_trips_a_shipped_file(tmp_path):
    assert tomllib.loads(_write(tmp_path, _data()).read_text()) == _data()


def test_a_non_utf8_vehicle_file_is_one_line_naming_it(tmp_path):
    p = tmp_path / "latin1.toml"
    p.write_bytes(QUAD.read_bytes().replace(b'name = "hybrid_quadrotor"', 'name = "h\xe9lico"'.encode("latin-1")))
    _refused(lambda: load_vehicle(p), str(p), "UTF-8")


def test_a_deeply_nested_file_is_one_line_naming_it(tmp_path):
    p = tmp_path / "deep.toml"
    p.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    _refused(lambda: load_vehicle(p), str(p), "nested")


@pytest.mark.parametrize("make", ["folder", "device", "huge"])
def test_what_is_not_a_small_regular_file_is_not_read(tmp_path, make):
    if make == "folder":
        p = tmp_path / "d.toml"
        p.mkdir()
    elif make == "device":
        p = Path("/dev/zero")           # read without limit it would never end
    else:
        p = tmp_path / "huge.toml"
        p.write_text("# " + "x" * 1_100_000 + "\n")
    _refused(lambda: load_toml(p), str(p))


# ---------------------------------------------------------------------- tables and names
@pytest.mark.parametrize("key, expected", [("rotors", "at least one rotor"), ("strips", "at least one wing strip")])
def test_a_vehicle_needs_a_rotor_and_a_strip(tmp_path, key, expected):
    d = _data()
    d[key] = []
    p = _write(tmp_path, d)
    _refused(lambda: load_vehicle(p), str(p), f"{key}: expected {expected}")


@pytest.mark.parametrize("table", ["rotors", "strips"])
def test_names_are_unique(tmp_path, table):
    d = _data()
    d[table][1]["name"] = d[table][0]["name"]
    p = _write(tmp_path, d)
    _refused(lambda: load_vehicle(p), str(p), f"{table}[1].name", "used twice")


@pytest.mark.parametrize("key, value, kind", [
    ("propeller", ".", "propellers"), ("propeller", "", "propellers"), ("propeller", "apc_14x10", "propellers"),
    ("propeller", "apc\x00.toml", "propellers"), ("propeller", "..", "propellers"),
    ("motor", "", "motors"), ("motor", ".", "motors"), ("motor", "quadrotor_motr", "motors"),
])
def test_a_bad_propeller_or_motor_name_lists_the_shipped_ones(tmp_path, key, value, kind):
    d = _data()
    d["rotors"][2][key] = value
    p = _write(tmp_path, d)
    names = sorted(f.stem for f in (PARAMS_DIR / kind).glob("*.toml"))
    _refused(lambda: load_vehicle(p), str(p), f"rotors[2].{key}: expected", *names)


def test_a_misspelt_vehicle_lists_the_vehicles():
    _refused(lambda: load_vehicle("hybrid_plan"), "hybrid_plane, hybrid_quadrotor", "'hybrid_plan'")
    for bad in ("", ".", "params/vehicles", "x\x00y"):
        _refused(lambda: resolve_vehicle(bad, "--vehicle"), "--vehicle: expected a vehicle name")


def test_a_vehicle_is_a_name_or_a_path_the_same_way():
    for text in ("hybrid_plane", "hybrid_plane.toml", str(PARAMS_DIR / "vehicles" / "hybrid_plane.toml"),
                 "params/vehicles/hybrid_plane.toml"):
        assert resolve_vehicle(text).resolve() == (PARAMS_DIR / "vehicles" / "hybrid_plane.toml").resolve(), text


def test_a_propeller_next_to_the_vehicle_file_is_found(tmp_path):
    (tmp_path / "my_prop.toml").write_text((PARAMS_DIR / "propellers" / "apc_14x10e.toml").read_text())
    assert find_param_file("my_prop", "propellers", tmp_path) == tmp_path / "my_prop.toml"
    d = _data()
    for r in d["rotors"]:
        r["propeller"] = "my_prop.toml"
    v = load_vehicle(_write(tmp_path, d))
    assert v.propellers[0] == load_propeller("apc_14x10e")


# ---------------------------------------------------------------------- bounds
def test_every_numeric_key_has_a_bound():
    for cls in (VehicleParams, PropellerParams, MotorParams, WindParams, AutopilotParams, SensorParams):
        assert unbounded_keys(cls) == [], cls.__name__


def test_the_docs_list_every_bound():
    """docs/parameters.md's table has a row per bound, as the code has it."""
    text = (ROOT / "docs" / "parameters.md").read_text()
    for cls, prefix in ((VehicleParams, ""), (PropellerParams, ""), (MotorParams, "motor."),
                        (GainSetParams, "autopilot.gain_sets[i]."), (WindParams, ""), (SensorParams, "sensors.")):
        for key, lo, hi in bounds_rows(cls, prefix):
            row = rf"\| `{re.escape(key)}` \| {re.escape(f'{lo:g}')} \| {re.escape(f'{hi:g}')} \|"
            assert re.search(row, text), f"docs/parameters.md has no row | `{key}` | {lo:g} | {hi:g} |"
    from sitl.physics.airfoil import BOUNDS
    for col, (lo, hi) in BOUNDS.items():
        assert re.search(rf"\| `{col}` \| {re.escape(f'{lo:g}')} \| {re.escape(f'{hi:g}')} \|", text), col


@pytest.mark.parametrize("path", VEHICLE_FILES, ids=lambda p: p.stem)
def test_every_shipped_vehicle_passes(path):
    v = load_vehicle(path)
    autopilot_params(v)
    sensor_params(v)


@pytest.mark.parametrize("path", sorted((PARAMS_DIR / "propellers").glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_propeller_passes(path):
    load_propeller(path)


@pytest.mark.parametrize("path", sorted((PARAMS_DIR / "motors").glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_motor_passes(path):
    load_motor(path)


@pytest.mark.parametrize("path", sorted(AIRFOIL_DIR.glob("*.csv")), ids=lambda p: p.stem)
def test_every_shipped_airfoil_passes(path):
    load_airfoil(path)


def _set(d: dict, dotted: str, value):
    cur = d
    parts = re.findall(r"[^.\[\]]+", dotted)
    for part in parts[:-1]:
        cur = cur[int(part)] if part.isdigit() else cur[part]
    last = parts[-1]
    if last.isdigit():
        cur[int(last)] = value
    else:
        cur[last] = value


@pytest.mark.parametrize("key, value, expected", [
    ("body.mass_kg", -2.6, "body.mass_kg: expected a value > 0"),
    ("body.mass_kg", 2600.0, "body.mass_kg: expected a value in [0.05, 50]"),
    ("body.mass_kg", math.nan, "body.mass_kg: expected a finite number"),
    ("body.mass_kg", math.inf, "body.mass_kg: expected a finite number"),
    ("body.inertia_kgm2", [[1e300, 0, 0], [0, 1e300, 0], [0, 0, 1e300]],
     "body.inertia_kgm2[0][0]: expected a value in [-100, 100]"),
    ("body.inertia_kgm2", [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.05]], "body.inertia_kgm2: expected principal moments "
                                                                      "satisfying the triangle inequality"),
    ("battery.cells_series", 30, "battery.cells_series: expected a value in [1, 14]"),
    ("battery.capacity_Ah", 1e300, "battery.capacity_Ah: expected a value in [0.05, 100]"),
    ("battery.capacity_Ah", -5.0, "battery.capacity_Ah: expected a value > 0"),
    ("environment.gravity_mps2", 1e300, "environment.gravity_mps2: expected a value in [9.7, 9.9]"),
    ("environment.temperature_offset_K", -math.inf, "environment.temperature_offset_K: expected a finite number"),
    ("rotors[0].position_m[1]", 1e300, "rotors[0].position_m[1]: expected a value in [-10, 10]"),
    ("rotors[0].axis", [1e300, 0.0, 0.0], "rotors[0].axis[0]: expected a value in [-10, 10]"),
    ("rotors[0].propeller_inertia_kgm2", 5.0, "rotors[0].propeller_inertia_kgm2: expected a value in [1e-08, 1]"),
    ("rotors[0].motor_overrides", {"resistance_ohm": 1e300},
     "rotors[0].motor_overrides.resistance_ohm: expected a value in [0.0001, 10]"),
    ("strips[0].chord_m", 1e-5, "strips[0].chord_m: expected a value in [0.001, 10]"),
    ("strips[0].area_m2", 50.0, "strips[0].area_m2: expected an area giving a span (area / chord) in [0.001, 10] m"),
    ("strips[1].position_m", [0.0, math.nan, 0.0], "strips[1].position_m[1]: expected a finite number"),
    ("body_drag.cd_area_m2", [0.0, 0.0, 1e300], "body_drag.cd_area_m2[2]: expected a value in [0, 10]"),
    ("ground.static_deflection_m", 2.0, "ground.static_deflection_m: expected a value in [1e-05, 0.5]"),
    ("ground.gear_points_m[0][2]", -1e300, "ground.gear_points_m[0][2]: expected a value in [-10, 10]"),
    ("ground.rest_pitch_deg", 135.0, "ground.rest_pitch_deg: expected a value in [-90, 90]"),
    ("ground.crash_speed_mps", -1.0, "ground.crash_speed_mps: expected a value > 0"),
])
def test_vehicle_values_outside_their_bounds_name_the_file_and_key(tmp_path, key, value, expected):
    d = _data()
    _set(d, key, value)
    p = _write(tmp_path, d)
    _refused(lambda: load_vehicle(p), f"{p}: {expected}")


@pytest.mark.parametrize("key, value, expected", [
    ("resistance_ohm", 1e300, "motor.resistance_ohm: expected a value in [0.0001, 10]"),
    ("resistance_ohm", -0.03, "motor.resistance_ohm: expected a value > 0"),
    ("kv_rpm_per_V", 1e6, "motor.kv_rpm_per_V: expected a value in [10, 30000]"),
    ("inductance_H", math.nan, "motor.inductance_H: expected a finite number"),
    ("max_current_A", math.inf, "motor.max_current_A: expected a finite number"),
    ("friction_Nms", 5.0, "motor.friction_Nms: expected a value in [0, 0.01]"),
])
def test_motor_values_outside_their_bounds(tmp_path, key, value, expected):
    d = _data(PARAMS_DIR / "motors" / "quadrotor_motor.toml")
    d["motor"][key] = value
    p = _write(tmp_path, d, "m.toml")
    _refused(lambda: load_motor(p), str(p), expected)


@pytest.mark.parametrize("key, value, expected", [
    ("diameter_m", 5.0, "diameter_m: expected a value in [0.02, 2]"),
    ("diameter_m", 1e-3, "diameter_m: expected a value in [0.02, 2]"),
    ("blades", 40, "blades: expected a value in [1, 12]"),
    ("section.cd90", 1e300, "section.cd90: expected a value in [0.5, 3]"),
    ("section.cl_alpha_per_rad", math.inf, "section.cl_alpha_per_rad: expected a finite number"),
    ("geometry.beta_deg[3]", 120.0, "geometry.beta_deg[3]: expected a value in [-90, 90]"),
])
def test_propeller_values_outside_their_bounds(tmp_path, key, value, expected):
    d = _data(PARAMS_DIR / "propellers" / "apc_14x10e.toml")
    _set(d, key, value)
    p = _write(tmp_path, d, "p.toml")
    _refused(lambda: load_propeller(p), str(p), expected)


@pytest.mark.parametrize("row, expected", [
    ("0,1e300,0.01,", "line 4 column cl: expected a value in [-3, 3]"),
    ("0,0.0,7,", "line 4 column cd: expected a value in [0, 3]"),
    ("0,0.0,nan,", "line 4 column cd: expected a finite number"),
])
def test_airfoil_values_outside_their_bounds(tmp_path, row, expected):
    lines = ["alpha_deg,cl,cd,cm", "-180,0.0,0.02,", "-90,0.1,1.8,", row, "90,-0.1,1.8,", "180,0.0,0.02,"]
    p = tmp_path / "foil.csv"
    p.write_text("\n".join(lines) + "\n")
    _refused(lambda: load_airfoil(p), str(p), expected)


@pytest.mark.parametrize("key, value", [("max_position_m", 1e300), ("max_voltage_V", 1e300),
                                        ("max_rate_degps", 1e-300), ("airspeed_mps", 1e300)])
def test_gain_set_values_outside_their_bounds_name_the_file_and_key(tmp_path, key, value):
    d = _data()
    d["autopilot"]["gain_sets"][1][key] = value
    p = _write(tmp_path, d)
    v = load_vehicle(p)
    lo, hi = GainSetParams.BOUNDS[key]
    _refused(lambda: autopilot_params(v), str(p), f"autopilot.gain_sets[1].{key}: expected a value in [{lo:g}, {hi:g}]")


@pytest.mark.parametrize("key, value, expected", [
    ("sensors.gps.rate_hz", -5.0, "sensors.gps.rate_hz: expected a value > 0, got -5.0"),
    ("sensors.gps.satellites", 12.5, "sensors.gps.satellites: expected an integer"),
    ("sensors.imu.gyro_noise_density_radps_rthz", 5.0, "sensors.imu.gyro_noise_density_radps_rthz: expected a value in [0, 0.1]"),
    ("sensors.imu.accel_range_mps2", math.nan, "sensors.imu.accel_range_mps2: expected a finite number"),
    ("sensors.imu.rate_hz", "fast", "sensors.imu.rate_hz: expected a number, got 'fast'"),
    ("sensors.mag.inclination_deg", 120.0, "sensors.mag.inclination_deg: expected a value in [-90, 90]"),
    ("sensors.mag.soft_iron", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]],
     "sensors.mag.soft_iron: expected an invertible 3x3 matrix"),
    ("sensors.mag.hard_iron_nT", [0.0, 0.0], "sensors.mag.hard_iron_nT: expected a list of 3 values"),
    ("sensors.baro.drift_time_constant_s", 0.0, "sensors.baro.drift_time_constant_s: expected a value > 0"),
    ("sensors.baro.noise_Pa", 1.0, "sensors.baro.noise_Pa: expected no such key (known keys: drift_sigma_Pa"),
    ("sensors.airspeed.axis", [0.0, 0.0, 2.0], "sensors.airspeed.axis: expected a unit vector"),
    ("sensors.airspeed.axis", [0.0, 0.0, 1e300], "sensors.airspeed.axis: expected a unit vector"),
    ("sensors.seed", -1, "sensors.seed: expected a value in [0, "),
    ("sensors.gps", 5.0, "sensors.gps: expected a table, got 5.0"),
])
def test_sensor_values_outside_their_bounds_name_the_file_and_key(tmp_path, key, value, expected):
    d = _data()
    _set(d, key, value)
    p = _write(tmp_path, d)
    v = load_vehicle(p)                    # the plant does not read the table; the sensors do
    _refused(lambda: sensor_params(v), f"{p}: {expected}")


def test_a_vehicle_without_a_sensors_table_gets_the_defaults(tmp_path):
    d = _data()
    del d["sensors"]
    v = load_vehicle(_write(tmp_path, d))
    assert v.params.sensors is None and sensor_params(v) == SensorParams()
    d = _data()
    d["sensors"] = {"gps": {"rate_hz": 10.0}}     # one key: the others keep their defaults
    got = sensor_params(load_vehicle(_write(tmp_path, d)))
    assert got.gps.rate_hz == 10.0 and got.gps.latency_s == SensorParams().gps.latency_s and got.imu == SensorParams().imu


def test_wind_values_outside_their_bounds():
    for d, key in (({"steady_ned_mps": [1e9, 0.0, 0.0]}, "steady_ned_mps[0]"),
                   ({"gust_duration_s": 0.0}, "gust_duration_s"),
                   ({"gust_amplitude_ned_mps": [0.0, 0.0, -80.0]}, "gust_amplitude_ned_mps[2]"),
                   ({"sigma_mps": 1e9}, "sigma_mps")):
        _refused(lambda: build(WindParams, d, "w"), f"w: {key}: expected")


# ---------------------------------------------------------------------- can it fly at all
def test_a_vehicle_that_cannot_hover_is_one_line_naming_the_file(tmp_path):
    from sitl.physics.equilibrium import hover_state_and_inputs
    d = _data()
    d["body"]["mass_kg"] = 40.0           # within the mass bound, four 14 in props give at most ~75 N
    p = _write(tmp_path, d)
    v = load_vehicle(p)
    msg = _refused(lambda: hover_state_and_inputs(v), str(p), "body.mass_kg", "hovering needs 392.3 N",
                   "at full voltage (16.8 V)")
    most = float(re.search(r"at most ([\d.]+) N", msg).group(1))
    assert 60.0 < most < 90.0             # 4 x ~18.6 N (the motor file: 19.2 N per prop at 16.8 V)


def test_the_shipped_vehicles_can_hover():
    from sitl.physics.equilibrium import check_hover
    for path in VEHICLE_FILES:
        check_hover(load_vehicle(path))


def test_the_gain_schedule_of_a_vehicle_that_cannot_hover_names_the_file(tmp_path):
    from autopilot.design.schedule import design_schedule
    d = _data()
    d["body"]["mass_kg"] = 40.0
    p = _write(tmp_path, d)
    v = load_vehicle(p)
    _refused(lambda: design_schedule(v, autopilot_params(v), use_cache=False), str(p), "hovering needs")


def test_a_vehicle_built_in_memory_keeps_working():
    """Vehicle(params) from a dict (the campaign's and the emulator's path) is validated the same way."""
    d = copy.deepcopy(_data())
    v = Vehicle(build(VehicleParams, d, str(QUAD)), str(QUAD))
    assert v.n_rotors == 4
