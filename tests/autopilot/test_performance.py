"""Range and endurance from trim points, propeller swaps and the thesis' propeller comparison."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.design.performance import (NOMINAL_CELL_V, best_props, endurance_s, parse_airspeeds, performance_rows,
                                   prop_comparison, range_m, usable_energy_J, vehicle_with_props)
from sitl.physics.params import ParamError
from sitl.physics.vehicle import VEHICLES, load_vehicle

SPEEDS = [0.0, 5.0, 10.0, 11.0, 13.0, 16.0, 20.0]


@pytest.fixture(scope="module")
def vehicles():
    return {n: load_vehicle(n) for n in VEHICLES}


@pytest.fixture(scope="module")
def quad_props(vehicles):
    return prop_comparison(vehicles["hybrid_quadrotor"], ["apc_14x7e", "apc_14x10e", "apc_14x12e"], SPEEDS)


@pytest.fixture(scope="module")
def plane_lift_props(vehicles):
    return prop_comparison(vehicles["hybrid_plane"], ["apc_17x8e", "apc_14x7e", "apc_14x10e"], [0.0, 5.0, 8.0, 13.0])


@pytest.fixture(scope="module")
def plane_pusher_props(vehicles):
    return prop_comparison(vehicles["hybrid_plane"], ["apc_14x7e", "apc_14x10e", "apc_14x12e"], [0.0, 13.0, 20.0],
                           rotors=["pusher"])


# ---------------------------------------------------------------- energy
def test_usable_energy_rules(vehicles):
    for v in vehicles.values():
        b = v.params.battery
        assert usable_energy_J(v, "nominal") == pytest.approx(b.capacity_C * b.cells_series * NOMINAL_CELL_V)
        e = usable_energy_J(v, "ocv")
        # the OCV curve lies between its empty and full values
        assert b.capacity_C * b.cells_series * b.ocv_V_per_cell[0] < e < b.capacity_C * b.cells_series * 4.2
        # exact integral of the piecewise-linear OCV table
        s, ocv = np.array(b.ocv_soc), np.array(b.ocv_V_per_cell)
        assert e == pytest.approx(b.capacity_C * b.cells_series * np.trapezoid(ocv, s), rel=1e-12)
        with pytest.raises(ValueError):
            usable_energy_J(v, "magic")


def test_endurance_is_energy_over_power_for_light_loads(vehicles):
    v = vehicles["hybrid_quadrotor"]
    b = v.params.battery
    P = 5.0          # W: internal loss and cut-off negligible
    e_ocv = usable_energy_J(v, "ocv")
    t = endurance_s(v, P)
    # the light load stops only at the OCV table's low end (loaded voltage ~ OCV > cells * min_cell_V)
    s = np.linspace(0, 1, 100001)
    ocv = b.cells_series * np.interp(s, b.ocv_soc, b.ocv_V_per_cell)
    usable = s >= s[np.argmax(ocv - b.internal_resistance_ohm * P / ocv >= b.cells_series * b.min_cell_V)]
    e_usable = b.capacity_C * np.trapezoid(ocv[usable], s[usable])
    assert t == pytest.approx(e_usable / P, rel=2e-3)
    assert t < e_ocv / P
    assert endurance_s(v, P, "nominal") == pytest.approx(usable_energy_J(v, "nominal") / P)


def test_endurance_falls_faster_than_one_over_power(vehicles):
    v = vehicles["hybrid_quadrotor"]
    P = np.array([50.0, 200.0, 800.0, 2000.0])
    t = np.array([endurance_s(v, p) for p in P])
    assert np.all(np.diff(t) < 0)
    assert np.all(np.diff(t * P) < 0)           # internal loss R I^2 grows with the load
    assert endurance_s(v, 0.0) == math.inf
    assert endurance_s(v, 1e7) == 0.0           # the pack cannot deliver it


def test_range_is_speed_times_endurance(vehicles, quad_props):
    v, pts = quad_props["apc_14x10e"]
    for p in pts:
        if p.airspeed_mps == 0.0:
            assert range_m(v, p) == 0.0
        else:
            assert range_m(v, p) == pytest.approx(p.airspeed_mps * endurance_s(v, p.electrical_power_W))
    rows = performance_rows(v, pts, prop="apc_14x10e")
    r = rows[4]
    assert r["airspeed_mps"] == 13.0 and r["success"] == 1
    assert r["range_km"] == pytest.approx(range_m(v, pts[4]) / 1000.0)
    assert r["endurance_min"] == pytest.approx(endurance_s(v, pts[4].electrical_power_W) / 60.0)


def test_range_rises_from_hover_into_forward_flight(quad_props, plane_lift_props):
    """Thesis section 4: the range grows from axial into forward flight; the tail-sitter's range peaks
    where its wing first carries the weight (the stalled wing gives way to the wing-borne trim)."""
    v, pts = quad_props["apc_14x10e"]
    R = {p.airspeed_mps: range_m(v, p) for p in pts}
    assert R[0.0] == 0.0 < R[5.0] < R[10.0] < R[13.0]
    peak = max(R, key=R.get)
    assert peak in (10.0, 11.0)                      # the lowest wing-borne speed of this sweep
    assert R[11.0] > 3.0 * R[10.0]                   # the sharp peak
    alpha_peak = next(p.wing_alpha_deg for p in pts if p.airspeed_mps == peak)
    assert 6.0 < alpha_peak < 12.0
    v, pts = plane_lift_props["apc_17x8e"]
    R = {p.airspeed_mps: range_m(v, p) for p in pts}
    assert R[0.0] == 0.0 < R[5.0] < R[8.0] < R[13.0]


# ---------------------------------------------------------------- propellers
def test_vehicle_with_props_swaps_only_the_lift_rotors(vehicles):
    v = vehicles["hybrid_plane"]
    w = vehicle_with_props(v, "apc_14x7e")
    for r0, r1 in zip(v.params.rotors, w.params.rotors):
        if r0.name == "pusher":
            assert r1.propeller == r0.propeller
        else:
            assert r1.propeller.endswith("apc_14x7e.toml")
    assert v.params.rotors[0].propeller == "apc_17x8e.toml"          # the original is untouched
    assert w.propellers[0].diameter_m == pytest.approx(0.3556)
    p = vehicle_with_props(v, "apc_14x12e", rotors=["pusher"])
    assert p.params.rotors[4].propeller.endswith("apc_14x12e.toml")
    with pytest.raises(ParamError):
        vehicle_with_props(v, "apc_99x99e")
    with pytest.raises(ParamError):
        vehicle_with_props(v, "apc_14x7e", rotors=["no_such_rotor"])


def test_hybrid_quadrotor_low_pitch_best_in_hover_high_pitch_best_in_cruise(quad_props):
    """Thesis: low pitch props are most efficient in axial flight, medium and high pitch give the best
    range in forward flight; the 14x10 is close to the best range."""
    best = best_props(quad_props)
    assert best["axial"] == "apc_14x7e"
    assert best["forward"] in ("apc_14x10e", "apc_14x12e")
    assert best["cruise"] in ("apc_14x10e", "apc_14x12e")
    t = best["table"]
    assert t["apc_14x7e"]["hover_power_W"] < t["apc_14x10e"]["hover_power_W"] < t["apc_14x12e"]["hover_power_W"]
    assert t["apc_14x10e"]["max_range_km"] > 0.85 * t[best["forward"]]["max_range_km"]
    assert t["apc_14x7e"]["range_at_cruise_km"] < 0.8 * t["apc_14x10e"]["range_at_cruise_km"]


def test_hybrid_plane_17x8_lift_props_best_in_hover_and_transition(plane_lift_props):
    """Thesis: 17x8 lift props for axial flight and the transition.  In cruise they are stopped, so the
    lift prop hardly matters there (only its stopped-disc drag)."""
    best = best_props(plane_lift_props)
    assert best["axial"] == "apc_17x8e"
    P5 = {k: next(p.electrical_power_W for p in pts if p.airspeed_mps == 5.0) for k, (v, pts) in plane_lift_props.items()}
    assert min(P5, key=P5.get) == "apc_17x8e"
    cruise = [best["table"][k]["range_at_cruise_km"] for k in plane_lift_props]
    assert max(cruise) < 1.05 * min(cruise)


def test_hybrid_plane_pusher_medium_or_high_pitch_best_in_cruise(plane_pusher_props):
    best = best_props(plane_pusher_props)
    assert best["axial"].startswith("tie")          # the pusher is off in hover
    assert best["forward"] in ("apc_14x10e", "apc_14x12e")
    t = best["table"]
    assert t["apc_14x7e"]["range_at_cruise_km"] < t["apc_14x10e"]["range_at_cruise_km"]


def test_parse_airspeeds():
    assert parse_airspeeds("0:25:1") == [float(i) for i in range(26)]
    assert parse_airspeeds("0:1:0.5") == [0.0, 0.5, 1.0]
    assert parse_airspeeds("3,1.5, 13") == [3.0, 1.5, 13.0]
    for bad in ("", "0:1", "1:0:1", "0:5:0", "a,b", "-1,2", "nan", "0:1:1:1"):
        with pytest.raises(ParamError):
            parse_airspeeds(bad)


# ---------------------------------------------------------------- figures
def test_comparison_figures_carry_units_vehicle_and_the_caveat(quad_props, tmp_path):
    """Both trim figures: every axis with a unit, the vehicle in the title, the 2-D section caveat
    as a footnote; the range curve is the range of the trim points."""
    import matplotlib.pyplot as plt
    from autopilot.design.performance import CAVEAT, comparison_figures, plot_comparison
    from tests.figure_checks import axes_without_units, axis_titled, figure_texts, line, suptitle
    figs = comparison_figures(quad_props, "hybrid_quadrotor", source="test")
    assert set(figs) == {"trim_hybrid_quadrotor_attitude.png", "trim_hybrid_quadrotor_range.png"}
    for name, fig in figs.items():
        assert not axes_without_units(fig), (name, axes_without_units(fig))
        assert "hybrid_quadrotor" in suptitle(fig)
        assert CAVEAT.split(":")[0] in figure_texts(fig)
        note = " ".join(figure_texts(fig).split())
        assert "2-D section data" in note and "no induced drag" in note and "optimistic" in note
        assert "biased low" in note
    v, pts = quad_props["apc_14x10e"]
    V, rng = line(axis_titled(figs["trim_hybrid_quadrotor_range.png"], "range"), "apc_14x10e")
    assert np.allclose(V, SPEEDS)
    assert np.allclose(rng, [range_m(v, p) / 1000.0 for p in pts], equal_nan=True)
    for fig in figs.values():
        plt.close(fig)
    paths = plot_comparison(quad_props, tmp_path, "hybrid_quadrotor")
    assert all(p.stat().st_size > 10_000 for p in paths)
