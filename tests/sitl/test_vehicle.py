"""Whole-vehicle checks: labels, hover, resting on the ground, crash detection, wind, convergence."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sitl.physics.equilibrium import cruise_state_and_inputs, hover_state_and_inputs, lift_rotors
from sitl.physics.params import ParamError
from sitl.physics.rigid_body import quat_to_dcm
from sitl.physics.vehicle import VEHICLES, derivative, load_vehicle

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module", params=VEHICLES)
def vehicle(request):
    return load_vehicle(request.param)


def test_labels_and_plant_contract(vehicle):
    x, u = hover_state_and_inputs(vehicle)
    assert len(vehicle.state_names) == vehicle.nx == x.size
    assert len(vehicle.input_names) == vehicle.nu == u.size
    assert len(set(vehicle.state_names)) == vehicle.nx
    xdot = derivative(0.0, x, u, vehicle)
    assert xdot.shape == (vehicle.nx,) and np.all(np.isfinite(xdot))
    # a pure function: same call, same answer
    np.testing.assert_array_equal(xdot, derivative(0.0, x, u, vehicle))


def test_hover_inputs_balance_weight(vehicle):
    x, u = hover_state_and_inputs(vehicle)
    xdot = vehicle.derivative(0.0, x, u)
    d = vehicle.diagnostics(0.0, x, u)
    thrust = sum(d[f"thrust_N_{vehicle.params.rotors[k].name}"] for k in lift_rotors(vehicle))
    assert thrust == pytest.approx(vehicle.weight_N, rel=1e-6)
    # motors at steady state, vertical acceleration nil (NED)
    nr = vehicle.n_rotors
    np.testing.assert_allclose(xdot[13:13 + 2 * nr], 0.0, atol=1e-6)
    acc_ned = quat_to_dcm(*x[6:10]) @ xdot[3:6]
    assert abs(acc_ned[2]) < 1e-6


def test_hover_voltage_holds_near_hover_open_loop(vehicle):
    x, u = hover_state_and_inputs(vehicle)
    hist = vehicle.simulate(x, u, 2.0, 1e-3, 0.01)
    drift = np.linalg.norm(hist.x[:, 0:3] - x[0:3], axis=1).max()
    print(f"{vehicle.params.name}: open-loop hover drift over 2 s = {drift * 100:.2f} cm")
    assert drift < 0.05
    assert np.linalg.norm(hist.x[-1, 10:13]) < 0.05


def test_rests_still_on_the_ground(vehicle):
    x = vehicle.resting_state(heading_rad=0.7)
    hist = vehicle.simulate(x, np.zeros(vehicle.nu), 5.0, 1e-3, 0.05)
    pos = hist.x[:, 0:3]
    print(f"{vehicle.params.name}: on the ground, max displacement {np.abs(pos - pos[0]).max() * 1000:.3f} mm")
    assert np.abs(pos - pos[0]).max() < 1e-3          # neither bounce nor sink
    assert np.abs(hist.x[-1, 3:6]).max() < 1e-4 and np.abs(hist.x[-1, 10:13]).max() < 1e-3
    np.testing.assert_allclose(hist.x[-1, 6:10], x[6:10], atol=1e-4)
    assert not hist.events


def test_soft_touchdown_is_fine_and_hard_one_is_a_crash(vehicle):
    rest = vehicle.resting_state()
    for height, crash in ((0.1, False), (1.5, True)):
        x = rest.copy()
        x[2] -= height
        hist = vehicle.simulate(x, np.zeros(vehicle.nu), 1.5, 1e-3, 0.005)
        assert bool(hist.events) is crash, (height, hist.events)
        if not crash:
            # settles on the gear without bouncing back above the touchdown point
            after = hist.x[hist.t_s > 0.3, 2]
            assert after.min() > rest[2] - 0.02
            assert abs(hist.x[-1, 2] - rest[2]) < 2e-3


def test_wind_acts_through_air_relative_velocity(vehicle):
    from sitl.physics.wind import Wind, WindParams
    x, u = cruise_state_and_inputs(vehicle)
    R = quat_to_dcm(*x[6:10])
    w_ned = np.array([4.0, -3.0, 1.0])
    windy = vehicle.with_wind(Wind.from_params(WindParams(steady_ned_mps=tuple(w_ned))))
    # vehicle moving with v + R^T w in wind w sees the same air as v in calm air
    xw = x.copy()
    xw[3:6] = x[3:6] + R.T @ w_ned
    a = vehicle.derivative(0.0, x, u)
    b = windy.derivative(0.0, xw, u)
    np.testing.assert_allclose(b[10:], a[10:], rtol=1e-9, atol=1e-9)
    # body-axis accelerations differ only by the -omega x V term (rates are zero here)
    np.testing.assert_allclose(b[3:6], a[3:6], atol=1e-9)


def _manoeuvre(vehicle, dt, duration_s=0.5):
    """A manoeuvre with varying inputs and a rotating body, inputs changed every 10 ms."""
    x, u0 = cruise_state_and_inputs(vehicle)
    x[10:13] = [0.4, -0.3, 0.2]
    per = int(round(0.01 / dt))
    for i in range(0, int(round(duration_s / dt)), per):
        x = vehicle.advance(x, u0 * (1.0 + 0.2 * math.sin(6.0 * i * dt)), i * dt, per, dt)
    return x


RIGID = [0, 1, 2, 3, 4, 5, 10, 11, 12]


def test_rk4_converges_at_fourth_order_on_a_manoeuvre():
    """Plain RK4 on every state (no exponential split; stable here since no ESC saturates):
    halving the step divides the rigid-body error by ~16.  The manoeuvre is mild on purpose:
    the airfoil tables and the propeller's stall blends are C1, and a trajectory that sweeps
    through many of their knots loses order whatever the integrator."""
    for name in VEHICLES:
        vehicle = load_vehicle(name)
        vehicle.explicit_limit = np.inf
        ref = _manoeuvre(vehicle, 1.25e-4)
        errs = [np.abs(_manoeuvre(vehicle, dt)[RIGID] - ref[RIGID]).max() for dt in (1e-3, 5e-4)]
        order = math.log2(errs[0] / errs[1])
        print(f"{name}: RK4 rigid-body errors at 1 and 0.5 ms {errs}, observed order {order:.2f}")
        assert errs[0] < 1e-6 and order > 3.6


def test_exponential_step_is_stable_and_convergent_at_the_physics_rate(vehicle):
    """At the default split the currents are advanced exponentially (ETDRK4) from 1 ms up:
    stable at 4 ms and convergent.  The split rate is the worst case (all ESCs saturated,
    R + n R_pack), so in unsaturated flight part of the decay is explicit again and the
    observed order is about 2 at 1-2 ms (exponential integrators also lose order on stiff
    terms); the 1 ms error over the manoeuvre is tens of micrometres."""
    cur = slice(13, 13 + vehicle.n_rotors)
    assert vehicle._coefficients(1e-3)[6, cur].min() > 0
    ref = _manoeuvre(vehicle, 5e-5)
    errs = [np.abs(_manoeuvre(vehicle, dt)[RIGID] - ref[RIGID]).max() for dt in (4e-3, 2e-3, 1e-3)]
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    print(f"{vehicle.params.name}: ETDRK4 errors at 4, 2, 1 ms {errs}, observed orders {orders}")
    assert errs[-1] < 1e-4 and min(orders) > 1.2


def test_step_is_stable_at_4ms(vehicle):
    x, u = hover_state_and_inputs(vehicle)
    xa = vehicle.advance(x, u, 0.0, 500, 4e-3)
    xb = vehicle.advance(x, u, 0.0, 2000, 1e-3)
    assert np.all(np.isfinite(xa))
    nr = vehicle.n_rotors
    # currents agree with the fine run (the stiff current is advanced exactly)
    np.testing.assert_allclose(xa[13:13 + nr], xb[13:13 + nr], rtol=1e-3, atol=1e-3)


BAD = {
    "missing key": ("mass_kg = 2.6\n", "", "body.mass_kg"),
    "unknown key": ("mass_kg = 2.6\n", "mass_kg = 2.6\nmas_kg = 2.6\n", "body.mas_kg"),
    "wrong type": ("mass_kg = 2.6\n", 'mass_kg = "heavy"\n', "body.mass_kg"),
    "negative mass": ("mass_kg = 2.6\n", "mass_kg = -2.6\n", "body.mass_kg"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_vehicle_file_gives_one_line_error(tmp_path, case):
    old, new, key = BAD[case]
    text = (ROOT / "params/vehicles/hybrid_quadrotor.toml").read_text()
    assert old in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(ParamError) as err:
        load_vehicle(bad)
    assert str(bad) in str(err.value) and key in str(err.value)
    proc = subprocess.run([sys.executable, "-m", "sitl.tools.demo", "--vehicle", str(bad), "--out", str(tmp_path)],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in proc.stderr


def test_demo_command_writes_history(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "sitl.tools.demo", "--vehicle", "hybrid_quadrotor", "--duration", "3",
                           "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    data = np.genfromtxt(tmp_path / "truth.csv", delimiter=",", names=True)
    assert data.size == 301 and (tmp_path / "flight.png").stat().st_size > 1000
    assert -data["down_m"].min() > 0.05      # it left the ground
    assert "open loop" in proc.stdout and "python -m autopilot.fly --vehicle hybrid_quadrotor" in proc.stdout


@pytest.mark.parametrize("name", VEHICLES)
def test_demo_story_and_figure_tell_what_the_open_loop_flight_did(name):
    """The quadplane tips over nose-up in its climb and hits the ground; the tail-sitter stays
    upright and sinks at the end.  The figure says so in its footnote, marks it, has a unit on
    every axis and the vehicle in its title."""
    import matplotlib.pyplot as plt
    from sitl.tools.demo import TIPPED_DEG, demo_flight, demo_story, history_figure
    from tests.figure_checks import axes_without_units, axis_titled, figure_texts, line, suptitle
    v = load_vehicle(name)
    hist = demo_flight(v)
    s = demo_story(v, hist)
    text = " ".join(s["lines"])
    assert text.startswith("open loop") and "no attitude or position feedback" in text
    assert f"python -m autopilot.fly --vehicle {name}" in text
    assert s["liftoff_s"] is not None and 0.5 < s["liftoff_s"] < 2.5
    if name == "hybrid_plane":
        assert s["tip_s"] is not None and s["crash"] is not None and s["tip_s"] < s["crash"][0] < 12.0
        k = int(np.searchsorted(hist.t_s, s["tip_s"]))
        assert s["tilt_deg"][k] > TIPPED_DEG and s["tilt_deg"][k - 1] <= TIPPED_DEG
        assert s["impact_speed_mps"] > 1.0
        assert "tips over (nose-up" in text and f"hits the ground at {s['crash'][0]:.2f} s" in text
        assert f"{s['impact_speed_mps']:.1f} m/s" in text
    else:
        assert s["tip_s"] is None and s["crash"] is None and s["max_tilt_deg"] < 1.0
        assert "stays upright" in text and "sinking" in text
    fig = history_figure(hist, "open-loop take-off (no autopilot)", s, v.params.name)
    assert not axes_without_units(fig), axes_without_units(fig)
    assert name in suptitle(fig) and "open-loop" in suptitle(fig)
    note = " ".join(figure_texts(fig).split())
    assert s["lines"][1].split(";")[0] in note
    _, tilt = line(axis_titled(fig, "attitude"), "tilt from upright")
    assert np.allclose(tilt, s["tilt_deg"])
    for label in ("body-x elevation", "wing bank"):
        assert np.abs(np.diff(line(axis_titled(fig, "attitude"), label)[1])).max() < 30.0
    plt.close(fig)


def _truth_check_states(vehicle):
    """States covering the truth numbers: hover, cruise, a turning body in gusty wind, resting on
    the gear, touching down at 1 m/s and 5 m/s, and lying on its structure."""
    from sitl.physics.rigid_body import quat_from_euler
    from sitl.physics.wind import Wind, WindParams
    windy = vehicle.with_wind(Wind.from_params(WindParams(steady_ned_mps=(3.0, -2.0, 0.5), turbulence="moderate"),
                                               duration_s=5.0))
    xh, uh = hover_state_and_inputs(vehicle)
    xc, uc = cruise_state_and_inputs(vehicle)
    xt = xc.copy()
    xt[10:13] = [0.4, -0.3, 0.2]
    rest = vehicle.resting_state()
    sinking = [rest.copy(), rest.copy()]
    for x, w in zip(sinking, (1.0, 5.0)):
        R = quat_to_dcm(*x[6:10])
        x[3:6] = R.T @ np.array([0.0, 0.0, w])          # body-axis velocity of a 1 and 5 m/s sink
        x[2] += 0.01
    lying = vehicle.initial_state((0.0, 0.0, 0.0), quat_from_euler(math.radians(90.0), 0.0, 0.0))
    zero = np.zeros(vehicle.nu)
    return [(vehicle, 0.0, xh, uh), (vehicle, 1.0, xc, uc), (windy, 2.3, xt, uc), (vehicle, 0.0, rest, zero),
            (vehicle, 0.0, sinking[0], zero), (vehicle, 0.0, sinking[1], zero), (vehicle, 0.0, lying, zero)]


def test_truth_numbers_are_the_plant_diagnostics(vehicle):
    """The truth sample computes its wind, airspeed, bus voltage, battery current and contact count
    without a plant evaluation: they are the plant's diagnostics of those names, bit for bit."""
    for v, t, x, u in _truth_check_states(vehicle):
        tr = v.truth(t, x, u)
        d = v.diagnostics(t, x, u)
        assert tr.airspeed_mps == d["airspeed_mps"] and tr.battery_V == d["bus_V"]
        assert tr.battery_A == d["battery_A"] and tr.contacts == d["contacts"]
        assert tuple(tr.wind_ned_mps) == (d["wind_n_mps"], d["wind_e_mps"], d["wind_d_mps"])


def test_crash_check_from_the_truth_numbers_is_ground_event(vehicle):
    """The loop's crash check reads touchdown numbers the compiled physics call wrote; they give
    :meth:`Vehicle.ground_event`'s verdict, crash or not, with the same text."""
    verdicts = []
    for v, t, x, u in _truth_check_states(vehicle):
        x_end, numbers = v.advance_sampled(x, u, t, 1, 1e-3, t + 1e-3)
        verdicts.append(v.ground_event(x_end))
        assert v.ground_event_from(numbers) == verdicts[-1]
    assert verdicts[:5] == [None] * 5
    assert verdicts[5].startswith("crash: touchdown at") and verdicts[6] == "crash: structure touched the ground"
