"""The vertical wind from the vehicle's model and the accelerometer (autopilot/estimation/vertical_wind.py).

Against the plant in a known wind (the model is the plant, so the answer is exact), past the
stall's peak of the lift curve included; not observable in hover; and on the estimate in the
envelope's turbulence, against the truth's vertical wind.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimation import vertical_wind as vw
from autopilot.estimation.eskf import quat_to_dcm
from autopilot.estimation.onboard import OnboardEstimator
from autopilot.estimation.params import EstimatorParams
from autopilot.estimation.vertical_wind import VerticalWindObserver
from sitl.physics.vehicle import load_vehicle
from sitl.physics.wind import Wind, WindParams

_CACHE = {}


def _trim(vehicle_name: str, airspeed_mps: float):
    key = (vehicle_name, airspeed_mps)
    if key not in _CACHE:
        from autopilot.design.trim import hover_trims, trim
        v = load_vehicle(vehicle_name)
        tp = trim(v, airspeed_mps) if airspeed_mps > 0 else hover_trims(v, [0.0])[0]
        _CACHE[key] = (v, tp)
    return _CACHE[key]


def _plant_specific_force(vehicle, x, u, wind_ned):
    """What a perfect accelerometer reads: the plant's own force per mass in a steady wind."""
    plant = vehicle.with_wind(Wind.from_params(WindParams(steady_ned_mps=tuple(wind_ned)), 1.0))
    xd = plant.derivative(0.0, x, u)
    g = vehicle.params.environment.gravity_mps2
    return xd[3:6] + np.cross(x[10:13], x[3:6]) - g * quat_to_dcm(x[6:10])[2, :]


@pytest.mark.parametrize("vehicle_name", ["hybrid_quadrotor", "hybrid_plane"])
@pytest.mark.parametrize("w_down", [-2.0, -1.0, 1.5, 3.0])
def test_the_model_gives_back_a_known_vertical_wind(vehicle_name, w_down):
    """At the level trim at 13 m/s, in a wind of (2, -1, w) m/s, the observer started from 0 finds
    ``w`` within 0.01 m/s in 30 ticks (an updraft of 2 m/s takes the tail-sitter's wing past its
    stall: the force there is also met at a smaller angle, the scan finds the right one)."""
    v, tp = _trim(vehicle_name, 13.0)
    wind = (2.0, -1.0, w_down)
    f = _plant_specific_force(v, tp.x, tp.u, wind)
    obs = VerticalWindObserver(v)
    for _ in range(30):
        w = obs.update(0.01, tp.x, np.array(wind), f)
    assert abs(w - w_down) < 0.01, (w, w_down, obs.residual_mps2, obs.scans)
    assert obs.residual_mps2 < 0.01
    assert obs.sensitivity_per_s > 2.0


def test_without_the_scan_the_stall_s_peak_stops_it(monkeypatch):
    """The tail-sitter in a 2 m/s updraft at 13 m/s: Gauss-Newton alone from 0 stops at the lift
    curve's peak, more than half a m/s short, with a residual above the scan's threshold left; the
    scan is what finds it."""
    v, tp = _trim("hybrid_quadrotor", 13.0)
    wind = (2.0, -1.0, -2.0)
    f = _plant_specific_force(v, tp.x, tp.u, wind)
    threshold = vw.SCAN_RESIDUAL_MPS2
    monkeypatch.setattr(vw, "SCAN_RESIDUAL_MPS2", math.inf)
    obs = VerticalWindObserver(v)
    for _ in range(30):
        w = obs.update(0.01, tp.x, np.array(wind), f)
    assert abs(w - wind[2]) > 0.5 and obs.residual_mps2 > threshold, (w, obs.residual_mps2)
    assert obs.scans == 0


@pytest.mark.parametrize("vehicle_name", ["hybrid_quadrotor", "hybrid_plane"])
def test_hovering_it_is_not_observable_and_decays(vehicle_name):
    """In the hover trim the force hardly moves with the vertical wind (the wing does not lift):
    below the least sensitivity the solution is not sought and decays to 0 with its 2 s time
    constant (from 2 m/s, 2 e^-1 after 2 s)."""
    v, tp = _trim(vehicle_name, 0.0)
    f = _plant_specific_force(v, tp.x, tp.u, (0.0, 0.0, 2.0))
    obs = VerticalWindObserver(v)
    obs.w_down_mps = 2.0
    for _ in range(200):
        w = obs.update(0.01, tp.x, np.zeros(3), f)
    assert obs.sensitivity_per_s < 2.0
    assert w == pytest.approx(2.0 * math.exp(-1.0), rel=0.02)


def test_the_estimator_of_a_vehicle_has_it_unless_turned_off():
    """``OnboardEstimator.for_vehicle`` gives the sample a model's vertical wind; without a vehicle
    (no model) or with ``vertical_wind_model = false`` (the quadplane's file) there is none (the
    sample's down wind 0)."""
    v = load_vehicle("hybrid_quadrotor")
    assert isinstance(OnboardEstimator.for_vehicle(v).vertical_wind, VerticalWindObserver)
    assert OnboardEstimator().vertical_wind is None
    # the quadplane's file turns it off (docs/estimator.md, The envelope on the estimate)
    assert OnboardEstimator.for_vehicle(load_vehicle("hybrid_plane")).vertical_wind is None
    import dataclasses
    off = dataclasses.replace(v.params, estimator={"vertical_wind_model": False})
    from sitl.physics.vehicle import Vehicle
    assert OnboardEstimator.for_vehicle(Vehicle(off, v.source)).vertical_wind is None
    with pytest.raises(Exception, match="vertical_wind_max_mps"):
        EstimatorParams.from_mapping({"vertical_wind_max_mps": -1.0}, "my.toml")


def test_slower_than_the_wing_lifts_it_is_not_sought():
    """Below ``min_airspeed_mps`` (8 m/s) the solution decays to 0 whatever the force (hovering, the
    lift rotors' inflow alone moves the force, and with the estimate's errors the model's
    solution was metres per second off)."""
    v, tp = _trim("hybrid_quadrotor", 13.0)
    f = _plant_specific_force(v, tp.x, tp.u, (0.0, 0.0, 1.0))
    obs = VerticalWindObserver(v)
    obs.w_down_mps = 2.0
    w = obs.update(0.5, tp.x, np.zeros(3), f, airspeed_mps=7.9)
    assert w == pytest.approx(2.0 * (1.0 - 0.25)) and obs.scans == 0
    assert obs.update(0.01, tp.x, np.zeros(3), f, airspeed_mps=13.0) == pytest.approx(1.0, abs=0.01)


def _estimate_run(run: int, model: bool):
    """Run ``run`` of the tail-sitter's envelope campaign on the estimate, with or without the
    model's vertical wind; returns (result, [(truth's w, sample's w, airspeed)] per tick on the wing)."""
    from autopilot.campaign.run import fly_run
    from autopilot.campaign.spec import find_spec, load_spec
    spec = load_spec(find_spec("envelope_estimate_hybrid_quadrotor.toml"))
    seen = []
    step = OnboardEstimator.step

    def spy(self, truth, armed=None, fly_forward=None):
        if not model:
            self.vertical_wind = None
        s = step(self, truth, armed, fly_forward)
        if self.vertical_wind is not None and fly_forward and s.airspeed_mps > 9.0:
            seen.append((float(truth.wind_ned_mps[2]), float(s.wind_ned_mps[2])))
        return s

    import unittest.mock
    with unittest.mock.patch.object(OnboardEstimator, "step", spy):
        res = fly_run(spec, run)
    return res, np.array(seen)


def test_on_the_estimate_the_tail_sitter_no_longer_dives_in_the_gusts():
    """Run 60 of the tail-sitter's envelope campaign on the estimate (take-off to 59 m, a 25 m leg,
    then 246 m, in a 3.7 m/s wind with moderate turbulence): without the vertical wind its
    wing-borne LQRs take the gusts for the angle of attack, and on its second leg it dives into the
    ground (51 s); with the model's it flies both legs, its vertical wind on the wing within
    0.35 m/s of the truth's (1.85 m/s rms of gusts) half the time and within 0.6 times the gusts'
    rms error (the tail, 0.9 m/s rms, is where the force is the same at two angles)."""
    res, _ = _estimate_run(60, model=False)
    assert res.row["outcome"] == "crashed", res.row["ended_by"]
    res, seen = _estimate_run(60, model=True)
    assert res.row["outcome"] == "arrived", res.row["ended_by"]
    err = seen[:, 1] - seen[:, 0]
    rms, med = float(np.sqrt(np.mean(err ** 2))), float(np.median(np.abs(err)))
    gusts = float(np.sqrt(np.mean(seen[:, 0] ** 2)))
    print(f"run 60 on the wing: {len(seen)} ticks, the truth's vertical wind {gusts:.2f} m/s rms, "
          f"the model's error {med:.2f} m/s median, {rms:.2f} m/s rms")
    assert gusts > 1.0 and med < 0.35 and rms < 0.6 * gusts
