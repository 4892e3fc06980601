"""The state estimator on a vehicle standing on its gear in the wind, and taking off from there.

On its gear in a steady wind the quadplane does not stay put: the wind's moment on its fin turns it
on the ground's friction (regularised, so that it creeps: 0.6 deg/s in 3.6 m/s, up to 4 deg/s and
through 90 deg in a 7 m/s crosswind), and its pitot reads the wind when the nose turns into it. What
is shown, on the plant, the vehicle's default sensors (seed 0) and :class:`OnboardEstimator`:

* the alignment takes the rotation it saw (the magnetometer's heading rate) out of the gyro bias, so
  the estimated attitude follows the turning vehicle: over the 30 s after the filter converged the
  attitude error stays below 3.5 deg and the tilt error below 1.5 deg (the calm air's figures on
  seeds 0-2: 0.8-1.7 deg and 0.4-1.1 deg, the accelerometer bias left at rest); before, the same
  runs were 9.6 deg off (3.6 m/s, pitch 5.6 deg) and 104-180 deg off (7 m/s);
* disarmed, the filter is told it is on the ground: the pitot's readings above ``airspeed_min_mps``
  are not fused and the wind states stay as they were aligned (no fusion, no random walk);
* armed and airborne it fuses the airspeed again: from the ground into forward flight the wind
  estimate, held at 0 until the take-off, converges on the wing.
"""
import math

import numpy as np
import pytest

from autopilot.estimation.eskf import quat_to_dcm
from autopilot.estimation.onboard import OnboardEstimator, attitude_error_rad
from sitl.physics.vehicle import load_vehicle
from sitl.physics.wind import Wind, WindParams
from sitl.sensors.tick import TickSensors

PLANT_DT_S = 1e-3
PER = 10                       # plant steps a controller tick (100 Hz)
#: measured over 30 s from convergence (docs/estimator.md; seeds 0-2, five directions in 7 m/s): attitude
#: at most 3.3 deg, tilt 1.4 deg
ATTITUDE_BOUND_DEG = 3.5
TILT_BOUND_DEG = 1.5


def _tilt_deg(q_true, q_est) -> float:
    """The angle between the true and the estimated down direction in body axes (yaw left out)."""
    c = float(quat_to_dcm(q_true)[2, :] @ quat_to_dcm(q_est)[2, :])
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _parked(name: str, wind_ne, seconds: float = 30.0, seed: int | None = 0):
    """The vehicle resting on its gear, disarmed, in a steady wind; the filter on its sensors until
    ``seconds`` after it converged. Returns the figures and the estimator."""
    wind = Wind.from_params(WindParams(steady_ned_mps=(wind_ne[0], wind_ne[1], 0.0)), 0.0)
    v = load_vehicle(name, wind)
    x = v.resting_state(0.0, 0.0, 0.0)
    u = np.zeros(v.nu)
    sens = TickSensors.for_vehicle(v, PER * PLANT_DT_S, seed=seed)
    est = OnboardEstimator.for_vehicle(v)
    t_conv, att, tilt, high_ias, yaw0 = None, [], [], 0, None
    k = 0
    while True:
        t = k * PER * PLANT_DT_S
        truth = sens.attach(v.truth(t, x, u))
        s = est.step(truth, armed=False)
        air = truth.sensors.airspeed
        if air is not None and air.indicated_airspeed_mps >= est.filter.params.airspeed_min_mps:
            high_ias += 1
        if t_conv is None and est.filter.converged:
            t_conv = t
        if t_conv is not None:
            att.append(math.degrees(attitude_error_rad(truth.quaternion, s.quaternion)))
            tilt.append(_tilt_deg(truth.quaternion, s.quaternion))
            if t - t_conv >= seconds:
                break
        q = truth.quaternion
        if yaw0 is None:
            yaw0 = q.copy()
        x = v.advance(x, u, t, PER, PLANT_DT_S)
        k += 1
    turned = math.degrees(attitude_error_rad(yaw0, truth.quaternion))
    return dict(t_conv=t_conv, att=max(att), tilt=max(tilt), high_ias=high_ias, turned=turned,
                final_att=att[-1]), est


@pytest.mark.parametrize("name,wind_ne", [
    ("hybrid_plane", (3.0, -2.0)),          # the MAVSDK telemetry test's wind, 3.6 m/s
    ("hybrid_plane", (5.82, -3.88)),        # 7 m/s from the same side
    ("hybrid_plane", (0.0, 7.0)),           # 7 m/s across the nose: it turns 90 deg into it
    ("hybrid_quadrotor", (0.0, 7.0)),       # the tail-sitter on its tail (its pitot points up)
])
def test_a_parked_vehicle_in_the_wind_keeps_its_attitude_estimate(name, wind_ne):
    m, est = _parked(name, wind_ne)
    f = est.filter
    st = f.status()
    print(f"\n{name} parked in {wind_ne} m/s: converged at {m['t_conv']:.1f} s, turned {m['turned']:.1f} deg; "
          f"over 30 s from then: attitude error at most {m['att']:.2f} deg (last {m['final_att']:.2f}), "
          f"tilt {m['tilt']:.2f} deg; pitot readings above the threshold {m['high_ias']}, airspeeds fused "
          f"{st.fused['airspeed']}")
    assert 20.0 < m["t_conv"] < 35.0
    assert m["att"] < ATTITUDE_BOUND_DEG
    assert m["tilt"] < TILT_BOUND_DEG
    # on the ground: the pitot is not fused and the wind states are held where the alignment put them
    assert f.on_ground
    assert st.fused["airspeed"] == 0 and st.rejected["airspeed"] == 0
    assert np.array_equal(f.wind_ne_mps, np.zeros(2))
    assert np.array_equal(st.wind_sigma_mps, np.full(2, f.params.wind_init_sigma_mps))
    if name == "hybrid_plane" and wind_ne == (0.0, 7.0):
        assert m["turned"] > 60.0 and m["high_ias"] > 1000      # it did turn, and its pitot read the wind


def test_the_vehicle_is_on_the_ground_while_disarmed_or_touching_it():
    v = load_vehicle("hybrid_plane")
    x = v.resting_state()
    sens = TickSensors.for_vehicle(v, PER * PLANT_DT_S, seed=0)
    est = OnboardEstimator.for_vehicle(v)
    truth = sens.attach(v.truth(0.0, x, np.zeros(v.nu)))
    assert truth.contacts > 0
    for armed, contacts, on_ground in ((False, None, True), (True, None, True), (None, None, True),
                                       (False, 0, True), (True, 0, False), (None, 0, False)):
        tr = truth if contacts is None else truth._replace(contacts=contacts)
        est.step(tr, armed=armed)
        assert est.filter.on_ground is on_ground, (armed, contacts)


def test_from_the_ground_into_forward_flight_the_wind_is_held_then_found():
    """The quadplane on its gear in a 5 m/s wind, disarmed until the filter converges, then armed,
    taken off and sent 400 m away (the flight on the wing): the estimated wind is the alignment's
    (0) on the ground and converges to the true wind once the airspeed is fused in flight."""
    from autopilot.fly import fly
    wind_ne = (-3.0, 4.0)
    wind = Wind.from_params(WindParams(steady_ned_mps=(wind_ne[0], wind_ne[1], 0.0)), 0.0)
    seen = {"ground": [], "forward": []}
    state = {"armed_at": None, "sent": False}

    def script(t, ap, flown):
        if not ap.armed and state["armed_at"] is None and t >= 30.0:      # (the filter converged at 26 s)
            assert ap.arm().accepted and ap.takeoff(20.0).accepted
            state["armed_at"] = t
        if state["armed_at"] is None and t >= 27.0:          # (before, the flown sample is the truth)
            seen["ground"].append(flown.wind_ned_mps[:2].copy())
        if ap.phase == "hold" and not state["sent"]:
            state["sent"] = ap.goto(10.0, -400.0, -20.0).accepted
        if ap.phase == "forward":
            seen["forward"].append((t, flown.wind_ned_mps[:2].copy()))
        return len(seen["forward"]) > 1000 and ap.phase != "forward"

    f = fly("hybrid_plane", [0.0, 0.0, 0.0], [], wind=wind, duration_s=120.0, on_ground=True, script=script,
            estimator=True)
    assert f.crashed is None
    assert state["armed_at"] is not None and state["sent"]
    ground = np.array(seen["ground"])
    assert len(ground) > 250 and np.array_equal(ground, np.zeros_like(ground))
    fwd = seen["forward"]
    assert len(fwd) > 1000
    t_end = fwd[-1][0]
    late = np.array([w for t, w in fwd if t > t_end - 5.0])
    err = np.linalg.norm(late - np.array(wind_ne), axis=1)
    print(f"\nwind on the ground {ground[-1]}, on the wing at the end {late[-1]} (true {wind_ne}); "
          f"error over the last 5 s of forward flight at most {err.max():.2f} m/s")
    assert err.max() < 1.0
