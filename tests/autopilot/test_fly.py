"""The thesis' flights, flown by the embedded autopilot on the nonlinear plant.

Each test prints its measured figures so a reader sees how close the model comes to the
thesis (section 5: quadrotor turn radius ~30 m at ~13 m/s, overshoot and return; plane turn
radius ~120 m mostly on control surfaces, slower acceleration, slight overshoot).
"""
import math

import numpy as np
import pytest

from autopilot.config import autopilot_params
from autopilot.core import Autopilot
from autopilot.fly import fly
from autopilot.design.schedule import design_schedule
from sitl.physics.vehicle import VEHICLES, load_vehicle
from sitl.physics.wind import Wind, WindParams

ALTITUDE_BAND_M = 8.0


def _report(name, f):
    figures = ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in f.metrics.items())
    print(f"\n{name}: {figures}")


def _check_actuators(f):
    nr = len(f.u_limits[0])
    assert np.all(f.u[:, :nr] >= 0.0)
    assert np.all(f.u[:, :nr] <= f.battery[:, 0:1] + 1e-9)          # never above the bus voltage
    if f.u.shape[1] > nr:
        assert np.all(f.u[:, nr:] >= f.u_limits[1] - 1e-12) and np.all(f.u[:, nr:] <= f.u_limits[2] + 1e-12)


@pytest.mark.parametrize("name", VEHICLES)
def test_every_gain_set_is_stable_at_its_design_point(name):
    v = load_vehicle(name)
    for s in design_schedule(v, autopilot_params(v)):
        print(f"{name} {s.name} @ {s.airspeed_mps} m/s: slowest closed-loop pole {s.max_pole_real:.3f} 1/s")
        assert s.max_pole_real < 0
        assert s.K.shape == (v.nu, v.nx - 2)


def test_hybrid_quadrotor_thesis_flight():
    f = fly("hybrid_quadrotor", [0, 0, -30], [[10, -150, -30]], duration_s=120, profile="thesis")
    _report("hybrid_quadrotor 150 m goto", f)
    m = f.metrics
    assert f.crashed is None
    assert {"transition", "forward", "axial"} <= set(m["regimes_visited"])
    assert abs(m["cruise_speed_mps"] - 13.0) <= 1.5
    assert abs(m["turn_radius_m"] - 30.0) <= 0.3 * 30.0        # thesis ~30 m; see docs/autopilot.md, the tail-sitter's turn radius
    assert m["final_error_m"] < 1.0
    assert m["max_altitude_error_m"] < ALTITUDE_BAND_M
    assert f.phases[-1] in ("arrive", "hold") and f.regimes[-1] == "axial"
    _check_actuators(f)


def test_hybrid_plane_thesis_flight():
    f = fly("hybrid_plane", [0, 0, -30], [[10, -400, -30]], duration_s=200, profile="thesis")
    _report("hybrid_plane 400 m goto", f)
    m = f.metrics
    assert f.crashed is None
    assert abs(m["turn_radius_m"] - 120.0) <= 0.3 * 120.0
    assert m["final_error_m"] < 1.0
    assert f.regimes[-1] == "axial" and f.airspeed_mps[-1] < 0.5
    assert m["max_altitude_error_m"] < ALTITUDE_BAND_M
    # mostly on control surfaces: the lift rotors are (nearly) off through the turn
    fwd = np.array([p == "forward" for p in f.phases])
    lift_V = f.u[fwd, :4].mean()
    surf_deg = np.degrees(np.abs(f.u[fwd, 5:]).max())
    print(f"hybrid_plane: mean lift-rotor voltage in forward flight {lift_V:.2f} V, max surface {surf_deg:.1f} deg")
    assert lift_V < 1.0 and surf_deg > 1.0
    _check_actuators(f)


@pytest.mark.parametrize("name,target", [("hybrid_quadrotor", [10, -150, -30]), ("hybrid_plane", [10, -400, -30])])
def test_envelope_profile_faces_the_target_and_brakes_in_time(name, target):
    """The thesis legs under the default (envelope) profile: the target, 86-88 deg off the nose,
    is faced hovering, the leg is flown straight and the arrival starts at the stopping distance:
    no overshoot worth the name (the thesis profile overshoots 23 and 51-69 m)."""
    f = fly(name, [0, 0, -30], [target], duration_s=200)
    _report(f"{name} envelope profile", f)
    m = f.metrics
    assert f.crashed is None and m["final_error_m"] < 1.0
    assert list(dict.fromkeys(f.phases))[:2] == ["align", "depart"] and "forward" in f.phases
    assert m["overshoot_m"] < 5.0
    assert m["max_altitude_error_m"] < 5.0
    # faster than the thesis profile's overshoot and return: the straight line at 13 m/s, the
    # alignment (90 deg at 20 deg/s) and the two transitions at the vehicle's acceleration
    d = np.hypot(target[0], target[1])
    a = autopilot_params(load_vehicle(name)).acceleration_mps2
    assert m["settle_time_s"] < 1.5 * (d / 13.0 + 90.0 / 20.0 + 2 * 13.0 / a)


@pytest.mark.parametrize("name", VEHICLES)
def test_start_within_transition_distance_never_leaves_axial_flight(name):
    f = fly(name, [0, 0, -30], [[9, -12, -30]], duration_s=60)        # 15 m away
    _report(f"{name} 15 m goto", f)
    assert set(f.regimes) == {"axial"}
    assert f.metrics["final_error_m"] < 1.0 and f.crashed is None


@pytest.mark.parametrize("name,target,duration", [("hybrid_quadrotor", [10, -150, -30], 150),
                                                  ("hybrid_plane", [10, -400, -30], 250)])
def test_steady_wind_and_gust(name, target, duration):
    wind = Wind.from_params(WindParams(steady_ned_mps=(3.0, 4.0, 0.0), gust_start_s=10.0, gust_duration_s=3.0,
                                       gust_amplitude_ned_mps=(0.0, 3.0, 0.0)), duration + 10)
    f = fly(name, [0, 0, -30], [target], wind=wind, duration_s=duration)
    _report(f"{name} in a 5 m/s wind with a 1-cos gust", f)
    assert f.crashed is None
    assert f.metrics["final_error_m"] < 2.0


@pytest.mark.parametrize("name", VEHICLES)
def test_take_off_to_30_m_and_land(name):
    log = {}

    def script(t, ap, truth):
        if t == 0.0:
            assert ap.arm().accepted and ap.takeoff(30.0).accepted
        if ap.phase == "hold" and "hold" not in log:
            log["hold"] = (t, -truth.position_ned_m[2])
        if "hold" in log and t > log["hold"][0] + 2.0 and "land" not in log:
            assert ap.land().accepted
            log["land"] = t
        if "land" in log and not ap.armed:
            log["down"] = (t, truth.position_ned_m.copy(), truth.velocity_ned_mps.copy())
            return True
        return False

    f = fly(name, [0, 0, 0], [], on_ground=True, duration_s=150, script=script)
    assert "down" in log, "never landed and disarmed"
    t_up, alt = log["hold"]
    t_down, pos, vel = log["down"]
    print(f"\n{name}: reached {alt:.2f} m at {t_up:.1f} s, landed and disarmed at {t_down:.1f} s, "
          f"{np.hypot(pos[0], pos[1]):.2f} m from the take-off point")
    assert abs(alt - 30.0) < 0.5 and f.crashed is None
    assert np.hypot(pos[0], pos[1]) < 1.0 and np.abs(vel).max() < 0.1


def test_commands_are_validated():
    v = load_vehicle("hybrid_quadrotor")
    ap = Autopilot(v)
    assert not ap.takeoff(30.0).accepted                       # not armed
    assert not ap.goto(1.0, 2.0, -10.0).accepted               # not flying
    assert ap.takeoff(float("nan")).denied and ap.set_speed(-1).denied
    assert ap.set_mode(99).denied
    assert ap.arm(force=True).accepted and ap.takeoff(30.0).accepted
    assert ap.goto(float("inf"), 0, 0).denied
    assert not ap.disarm().accepted                            # in the air (no ground contact seen)
    assert ap.disarm(force=True).accepted


def _synthetic_flight(name, n=300):
    """A made-up history (no flying): a climb and a turn through a heading of 180 deg, the
    tail-sitter pitching from hover (body x up) to the wing; surfaces swinging +-0.2 rad."""
    import math
    from autopilot.fly import Flight
    from sitl.physics.rigid_body import quat_from_euler, quat_multiply
    v = load_vehicle(name)
    t = np.arange(n) * 0.1
    x = np.zeros((n, 14))
    x[:, 0], x[:, 1], x[:, 2] = 2.0 * t, -1.0 * t, -30.0 - 0.05 * t
    x[:, 3] = 5.0
    tail = name == "hybrid_quadrotor"
    for k, tk in enumerate(t):
        pitch = math.radians(90.0 - 85.0 * min(1.0, tk / 10.0)) if tail else 0.05
        x[k, 6:10] = quat_multiply(quat_from_euler(0.0, 0.0, math.radians(150.0 + 2.0 * tk)),
                                   quat_from_euler(0.02 * math.sin(tk), pitch, 0.0))
    nr, nu = v.n_rotors, v.nu
    u = np.zeros((n, nu))
    u[:, :nr] = 10.0
    u[:, nr:] = 0.2 * np.sin(t)[:, None]
    phases = ["hold"] * 50 + ["depart"] * 100 + ["forward"] * (n - 150)
    lims = (np.zeros(nr), -np.ones(nu - nr), np.ones(nu - nr))
    return Flight(v.params.name, t, x, u, np.full(n, 5.0), ["GUIDED"] * n, phases, ["axial"] * n,
                  np.column_stack([np.full(n, 16.0), np.full(n, 10.0)]), [np.array([60.0, -30.0, -31.5])],
                  None, v.input_names, lims)


@pytest.mark.parametrize("name", VEHICLES)
def test_flight_figures_show_what_they_say(name, tmp_path):
    """path.png: an equal-scale plan view with start, end and target plus the altitude profile;
    time_histories.png: attitude without jumps (heading unwrapped through 180 deg); surfaces.png
    (the quadplane): degrees, labels without ``_rad``; every axis with a unit, the vehicle in every title."""
    import matplotlib.pyplot as plt
    from autopilot.fly import flight_figures, plot_flight
    from tests.figure_checks import axes_without_units, axis_titled, line, suptitle
    f = _synthetic_flight(name)
    figs = flight_figures(f, source="test source", when="2025-01-01 12:00 UTC")
    assert set(figs) == ({"path.png", "time_histories.png", "surfaces.png"} if name == "hybrid_plane"
                         else {"path.png", "time_histories.png"})
    for fname, fig in figs.items():
        assert not axes_without_units(fig), (fname, axes_without_units(fig))
        assert f.vehicle_name in suptitle(fig) and "test source" in suptitle(fig) and "2025-01-01" in suptitle(fig)
    plan = axis_titled(figs["path.png"], "plan view")
    assert plan.get_aspect() == 1.0
    e, n_ = line(plan, "path")
    assert np.allclose(e, f.x[:, 1]) and np.allclose(n_, f.x[:, 0])
    assert line(plan, "start")[0][0] == f.x[0, 1] and line(plan, "target")[1][0] == 60.0
    prof = axis_titled(figs["path.png"], "altitude profile")
    t, h = line(prof, "height above ground")
    assert np.allclose(h, -f.x[:, 2]) and "(m)" in prof.get_ylabel()
    att = axis_titled(figs["time_histories.png"], "attitude")
    for label in ("body-x elevation", "wing bank", "wing heading"):
        assert np.abs(np.diff(line(att, label)[1])).max() < 5.0, label
    _, head = line(att, "wing heading")
    assert head[-1] - head[0] == pytest.approx(2.0 * f.t_s[-1], abs=1.0)
    if name == "hybrid_quadrotor":
        assert line(att, "body-x elevation")[1][0] == pytest.approx(90.0, abs=1.0)
    else:
        ax = axis_titled(figs["surfaces.png"], "control surfaces")
        labels = [ln.get_label() for ln in ax.get_lines()]
        assert labels == ["aileron_right", "aileron_left", "elevator", "rudder"]
        assert "deg" in ax.get_ylabel() and np.allclose(line(ax, "elevator")[1], np.degrees(f.u[:, 7]))
    for fig in figs.values():
        plt.close(fig)
    paths = plot_flight(f, tmp_path)
    assert [p.name for p in paths] == list(figs) and all(p.stat().st_size > 10_000 for p in paths)


def test_an_rtl_in_a_steady_wind_lands():
    """RTL switches to its landing once stopped over home: by the ground speed, not the airspeed,
    which hovering in a wind is the wind's (asked below 1 m/s, an RTL in a steady 4 m/s wind
    hovered over home for ever)."""
    sent = []

    def script(t, ap, truth):
        if not sent and math.dist(truth.position_ned_m[:2], (40.0, 10.0)) < 1.0:
            assert ap.return_to_launch().accepted
            sent.append(t)
        return ap.phase == "ground" and ap.mode.name == "QLAND"
    w = Wind.from_params(WindParams(steady_ned_mps=(0.0, 4.0, 0.0)), 200)
    f = fly("hybrid_plane", (0, 0, -15), [(40.0, 10.0, -15.0)], wind=w, duration_s=150, script=script)
    assert sent and f.crashed is None
    assert f.phases[-1] == "ground" and "landing" in f.phases
    assert math.hypot(*f.x[-1, 0:2]) < 2.0
