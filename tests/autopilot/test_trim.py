"""Trim versus airspeed: equilibrium residuals, open-loop hold, physics of both vehicles, limits, CLI."""
from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from autopilot.design.linearise import error_state, jacobians
from autopilot.design.trim import TRIM_TOLERANCE, TrimPoint, trim, trim_sweep
from sitl.physics.rigid_body import quat_to_dcm
from sitl.physics.vehicle import VEHICLES, load_vehicle

ROOT = Path(__file__).resolve().parents[2]
SPEEDS = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 15.0, 17.5, 20.0, 22.5, 25.0]


@pytest.fixture(scope="module")
def vehicles():
    return {n: load_vehicle(n) for n in VEHICLES}


@pytest.fixture(scope="module")
def sweeps(vehicles):
    return {n: trim_sweep(v, SPEEDS) for n, v in vehicles.items()}


def _at(points, v):
    return next(p for p in points if abs(p.airspeed_mps - v) < 1e-9)


def test_every_sweep_point_trims_with_residual_below_tolerance(sweeps):
    for name, pts in sweeps.items():
        for p in pts:
            assert p.success, f"{name} {p.airspeed_mps} m/s: {p.message}"
            for k, tol in TRIM_TOLERANCE.items():
                assert p.residual[k] <= tol, (name, p.airspeed_mps, k, p.residual[k])
            assert p.max_residual_ratio < 1.0


def test_trim_point_is_an_equilibrium_of_the_full_plant(vehicles, sweeps):
    """Recompute xdot from the reported x, u with the plant itself (no trust in the solver's own numbers)."""
    for name, pts in sweeps.items():
        v = vehicles[name]
        nr, ns = v.n_rotors, v.n_servos
        for p in pts:
            xd = v.derivative(0.0, p.x, p.u)
            assert np.max(np.abs(xd[3:6])) < 1e-7            # m/s^2
            assert np.max(np.abs(xd[10:13])) < 1e-7          # rad/s^2
            assert np.max(np.abs(xd[13:13 + nr])) < 1e-3     # A/s  (L ~ 2e-5 H: 1e-3 A/s is 2e-8 V)
            assert np.max(np.abs(xd[13 + nr:13 + 2 * nr])) < 1e-5
            np.testing.assert_allclose(xd[13 + 2 * nr:13 + 2 * nr + ns], 0.0, atol=1e-12)
            V = p.airspeed_mps
            vned = V * np.array([math.cos(p.gamma_rad), 0.0, -math.sin(p.gamma_rad)])
            np.testing.assert_allclose(xd[0:3], vned, atol=1e-9)
            np.testing.assert_allclose(p.x[10:13], 0.0)
            # servo commands = servo states, voltages within [0, bus]
            np.testing.assert_array_equal(p.u[nr:], p.x[13 + 2 * nr:13 + 2 * nr + ns])
            assert np.all(p.u[:nr] >= 0.0) and np.all(p.u[:nr] <= p.bus_V + 1e-9)
            for j, s in enumerate(v.params.servos):
                assert math.radians(s.min_deg) <= p.u[nr + j] <= math.radians(s.max_deg)


def test_open_loop_simulation_stays_at_the_trim(vehicles, sweeps):
    """Stable or slowly divergent points (max Re(lambda) * 2 s <= 3) are held for 2 s; fast-divergent
    ones (the Hybrid Quadrotor near 13 m/s, see docs/trim.md) over 3/max Re(lambda)."""
    for name in VEHICLES:
        v = vehicles[name]
        for speed in (0.0, 5.0, 13.0, 20.0):
            p = _at(sweeps[name], speed)
            A, _ = jacobians(v, p)
            lam = float(np.max(np.linalg.eigvals(A).real))
            horizon = 2.0 if lam * 2.0 <= 3.0 else 3.0 / lam
            hist = v.simulate(p.x, p.u, round(horizon, 2), 1e-3, 0.01)
            for t, x in zip(hist.t_s, hist.x):
                ref = np.array(p.x)
                ref[0:3] = p.x[0:3] + p.xdot[0:3] * t      # the trim's own moving reference
                dx = error_state(v, x, ref)
                assert np.max(np.abs(dx[0:3])) < 1e-3, (name, speed, t, "position")
                assert np.max(np.abs(dx[3:6])) < 1e-3, (name, speed, t, "velocity")
                assert np.max(np.abs(dx[6:12])) < 1e-3, (name, speed, t, "attitude/rates")
            print(f"{name} {speed:4.1f} m/s: max Re(lambda) {lam:6.2f} 1/s, held {horizon:.2f} s")


def test_hover_thrust_equals_weight(vehicles, sweeps):
    for name, pts in sweeps.items():
        v = vehicles[name]
        p = _at(pts, 0.0)
        R = quat_to_dcm(*p.x[6:10])
        up = 0.0
        for k, rot in enumerate(v.params.rotors):
            axis = np.asarray(rot.axis, float) / np.linalg.norm(rot.axis)
            up += -(R @ axis)[2] * p.thrusts_N[k]
        assert up == pytest.approx(v.weight_N, rel=1e-7)
        assert p.pitch_deg == pytest.approx(v.params.ground.rest_pitch_deg, abs=1e-6)
        assert math.isnan(p.wing_alpha_deg)
        assert p.electrical_power_W > 0.0


def test_hybrid_plane_lift_props_idle_in_cruise_and_pusher_idle_in_hover(vehicles, sweeps):
    v = vehicles["hybrid_plane"]
    names = [r.name for r in v.params.rotors]
    ip = names.index("pusher")
    lift = [k for k in range(len(names)) if k != ip]
    for speed in (13.0, 20.0, 25.0):
        p = _at(sweeps["hybrid_plane"], speed)
        assert sum(abs(p.thrusts_N[k]) for k in lift) < 0.01 * v.weight_N, speed
        assert sum(p.motor_voltages_V[k] * p.rotor_currents_A[k] for k in lift) < 0.5       # W
        assert p.thrusts_N[ip] > 0.0
    hover = _at(sweeps["hybrid_plane"], 0.0)
    assert hover.motor_voltages_V[ip] == 0.0
    assert abs(hover.thrusts_N[ip]) < 1e-6 * v.weight_N
    # the ailerons react the pusher's torque in cruise: they deflect differentially
    p = _at(sweeps["hybrid_plane"], 20.0)
    sv = list(p.servo_names)
    diff = p.surfaces_rad[sv.index("aileron_right")] - p.surfaces_rad[sv.index("aileron_left")]
    assert abs(diff) > 1e-4


def test_attitude_moves_from_hover_to_cruise(sweeps):
    # tail-sitter: body x from vertical to a few degrees above the horizon, never rising again
    hq = sweeps["hybrid_quadrotor"]
    pitch = np.array([p.pitch_deg for p in hq])
    assert pitch[0] == pytest.approx(90.0, abs=1e-6)
    assert np.all(np.diff(pitch) < 1e-9)
    steps = np.abs(np.diff(pitch))
    # one branch switch (stalled wing -> wing-borne, where both trims exist), otherwise smooth steps
    assert np.sum(steps > 12.0) <= 1
    c13 = _at(hq, 13.0)
    assert 4.0 <= c13.wing_alpha_deg <= 8.0          # the brief's 5-8 deg (strip theory: 5.3 deg)
    assert 0.0 < _at(hq, 25.0).pitch_deg < 3.0
    # quadplane: level in hover, wing at small positive alpha in cruise, never a steep attitude
    hp = sweeps["hybrid_plane"]
    assert _at(hp, 0.0).pitch_deg == pytest.approx(0.0, abs=1e-6)
    assert all(abs(p.pitch_deg) < 12.0 for p in hp)
    alpha = [p.wing_alpha_deg for p in hp if p.airspeed_mps >= 11.0]
    assert all(0.5 < a < 8.0 for a in alpha) and np.all(np.diff(alpha) < 0.0)


def test_power_drops_from_hover_into_wing_borne_flight(sweeps):
    for name, pts in sweeps.items():
        P = {p.airspeed_mps: p.electrical_power_W for p in pts}
        assert P[13.0] < 0.4 * P[0.0], name
        assert min(P.values()) < 0.25 * P[0.0], name
        assert P[25.0] > P[13.0]


def test_climb_and_descent(vehicles, sweeps):
    for name, v in vehicles.items():
        level = _at(sweeps[name], 13.0)
        pts = {g: trim(v, 13.0, math.radians(g), guess=level) for g in (-4.0, 4.0)}
        for g, p in pts.items():
            assert p.success, (name, g, p.message)
            assert p.max_residual_ratio < 1.0
            xd = v.derivative(0.0, p.x, p.u)
            assert xd[2] == pytest.approx(-13.0 * math.sin(math.radians(g)), abs=1e-9)
        extra = pts[4.0].electrical_power_W - level.electrical_power_W
        climb_power = v.weight_N * 13.0 * math.sin(math.radians(4.0))
        assert pts[-4.0].electrical_power_W < level.electrical_power_W < pts[4.0].electrical_power_W
        assert climb_power < extra < 2.5 * climb_power     # propulsive efficiency between 40 % and 100 %


def test_heading_only_rotates_the_trim(vehicles, sweeps):
    v = vehicles["hybrid_quadrotor"]
    p0 = _at(sweeps["hybrid_quadrotor"], 13.0)
    p1 = trim(v, 13.0, 0.0, math.radians(120.0), guess=p0)
    assert p1.success
    assert p1.electrical_power_W == pytest.approx(p0.electrical_power_W, rel=1e-8)
    assert p1.pitch_deg == pytest.approx(p0.pitch_deg, abs=1e-7)
    np.testing.assert_allclose(p1.x[3:6], p0.x[3:6], atol=1e-8)          # same body velocity
    R = quat_to_dcm(*p1.x[6:10])
    assert math.degrees(math.atan2(R[1, 0], R[0, 0])) == pytest.approx(120.0, abs=1e-6)


def test_hover_trim_without_guess_is_the_sweep_start_and_deterministic(vehicles, sweeps):
    for name, v in vehicles.items():
        a = trim(v, 0.0)
        b = trim(v, 0.0)
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_allclose(a.x, _at(sweeps[name], 0.0).x)


def test_no_trim_past_the_top_speed_is_reported(vehicles):
    v = vehicles["hybrid_quadrotor"]
    p = trim_sweep(v, [20.0, 30.0, 40.0], guess=None)
    assert p[0].success
    assert not p[1].success and not p[2].success
    for q in p[1:]:
        assert q.message.startswith("no trim found")
        assert not q.optimal


def test_voltage_limit_is_reported(vehicles):
    from autopilot.design.performance import vehicle_with_props
    v = vehicle_with_props(vehicles["hybrid_quadrotor"], "apc_14x7e")
    p = trim_sweep(v, [20.0, 21.0, 22.0, 23.0, 24.0, 25.0])
    assert p[0].success
    assert not p[-1].success
    assert "voltage limit" in p[-1].message


def test_trim_point_is_frozen_and_labelled(vehicles, sweeps):
    p = _at(sweeps["hybrid_plane"], 13.0)
    assert isinstance(p, TrimPoint)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.success = False
    with pytest.raises(ValueError):
        p.x[0] = 1.0
    v = vehicles["hybrid_plane"]
    assert len(p.x) == v.nx and len(p.u) == v.nu
    assert p.rotor_names == tuple(r.name for r in v.params.rotors)
    assert p.servo_names == tuple(s.name for s in v.params.servos)
    assert "SLSQP" in p.message and p.optimal
    q = _at(sweeps["hybrid_quadrotor"], 13.0)
    assert q.solver == "newton"


def test_bad_arguments_raise(vehicles):
    v = vehicles["hybrid_quadrotor"]
    with pytest.raises(ValueError):
        trim(v, -1.0)
    with pytest.raises(ValueError):
        trim(v, float("nan"))
    with pytest.raises(ValueError):
        trim(v, 5.0, gamma_rad=2.0)


def test_command_line_writes_csv_and_figures(tmp_path):
    out = tmp_path / "trim"
    r = subprocess.run([sys.executable, "-m", "autopilot.design.trim", "--vehicle", "hybrid_quadrotor",
                        "--airspeeds", "0:13:6.5", "--props", "apc_14x7e,apc_14x10e", "--out", str(out),
                        "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    for prop in ("apc_14x7e", "apc_14x10e"):
        f = out / f"trim_hybrid_quadrotor_{prop}.csv"
        lines = f.read_text().splitlines()
        header = lines[0].split(",")
        assert len(lines) == 4
        for col in ("airspeed_mps", "gamma_deg", "qw", "qx", "qy", "qz", "pitch_deg", "wing_alpha_deg",
                    "rpm_r1", "V_r1_V", "electrical_power_W", "range_km", "endurance_min",
                    "res_body_accel_mps2", "success"):
            assert col in header
    for fig in ("attitude", "range"):
        assert (out / f"trim_hybrid_quadrotor_{fig}.png").stat().st_size > 1000
    assert "best in axial flight" in r.stdout
    assert "2-D section data" in r.stdout and "optimistic" in r.stdout and "biased" in r.stdout


@pytest.mark.parametrize("args", [["--airspeeds", "0:x:1"], ["--airspeeds", "5:0:1"], ["--props", "apc_99x99"],
                                  ["--vehicle", "no_such_vehicle"], ["--gamma-deg", "120"]])
def test_command_line_bad_input_is_one_line_exit_2(args, tmp_path):
    r = subprocess.run([sys.executable, "-m", "autopilot.design.trim", "--out", str(tmp_path), "--quiet", *args],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("error:")
