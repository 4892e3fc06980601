"""Sensor faults by SIM_* parameters and the estimator's failsafes, on the emulator's loop.

The tail-sitter on the loop ``python -m sitl --estimator on`` builds (SimLoop, EmbeddedAutopilot,
the modelled sensors), stepped as fast as it goes: it arms once the filter has converged (the
GPS's first fix, 26 s), takes off to 10 m and hovers; the faults are set through the autopilot's
parameter interface (what PARAM_SET calls; over MAVLink: tests/integration/test_mavlink_faults.py)
and what the autopilot said is recorded (its STATUSTEXTs). Plus the parameters' checks, and a
campaign run with a fault schedule.
"""
import math

import numpy as np
import pytest

from autopilot.parameters import SIM_BY_NAME, SIM_PARAMS, SimParameters, apply_values, BY_NAME
from sitl.sensors.faults import SensorFaults

HOLD_ALT_M = 10.0
#: the filter converges at the GPS's first fix; armed at the next half second, then 6 s of climb
FAULT_AT_S = 45.0


# ---------------------------------------------------------------- the parameters
def test_every_sim_parameter_names_a_fault_field():
    assert {d.field for d in SIM_PARAMS} == set(SensorFaults.names())
    assert all(d.name.startswith("SIM_") and len(d.name) <= 16 for d in SIM_PARAMS)
    assert not set(SIM_BY_NAME) & set(BY_NAME)


@pytest.mark.parametrize("name,value,why", [
    ("SIM_GPS_DISABLE", math.nan, "finite"), ("SIM_GPS_DISABLE", math.inf, "finite"),
    ("SIM_GPS_DISABLE", 2, "outside 0..1"), ("SIM_GPS_DISABLE", -1, "outside 0..1"),
    ("SIM_GPS_GLITCH_X", 5.0, "outside -1..1"), ("SIM_GYR1_BIAS_Z", -math.inf, "finite"),
    ("SIM_GPS_NOISE", -1.0, "outside 0..100"), ("SIM_GPS_NOISE", "x", "not a number"),
    ("SIM_NO_SUCH", 1, "unknown parameter"),
])
def test_a_hostile_value_is_refused_and_changes_nothing(name, value, why):
    faults = SensorFaults()
    res = SimParameters(faults).set_parameter(name, value)
    assert not res.accepted and why in res.reason
    assert not faults.active()


def test_a_value_reaches_the_fault_state():
    faults = SensorFaults()
    sim = SimParameters(faults)
    assert sim.set_parameter("SIM_GPS_DISABLE", 1).accepted and faults.gps_disable == 1
    assert sim.set_parameter("SIM_GPS_DISABLE", 0.4).accepted and faults.gps_disable == 0     # INT32: rounded
    assert sim.set_parameter("SIM_GPS_GLITCH_X", 1.8e-4).accepted and faults.gps_glitch_lat_deg == 1.8e-4
    assert sim.parameters()["SIM_GPS_GLITCH_X"] == 1.8e-4 and sim.parameters()["SIM_GPS_DISABLE"] == 0
    # not an autopilot parameter: a parameter file or the core refuses it
    with pytest.raises(Exception, match="simulation parameter"):
        apply_values(None, {"SIM_GPS_DISABLE": 1})


# ---------------------------------------------------------------- on the loop
class Hover:
    """The tail-sitter armed at convergence, taken off to 10 m, hovering; ``step_until`` runs the loop."""

    def __init__(self, name="hybrid_quadrotor"):
        from autopilot.embedded import EmbeddedAutopilot
        from sitl.loop import SimLoop, SitlConfig
        from sitl.physics.vehicle import load_vehicle
        from sitl.sensors.tick import TickSensors
        v = load_vehicle(name)
        cfg = SitlConfig(vehicle=name, outs=(), options=(("estimator", "on"),))
        self.ctrl = EmbeddedAutopilot(v, cfg)
        self.loop = SimLoop(v, self.ctrl, speedup=0.0, config=cfg)
        self.loop.sensors = TickSensors.for_vehicle(v, self.loop.tick_us / 1e6)
        self.loop.start()          # (hands the sensors' faults to the controller: the SIM_* parameters)
        self.said = []
        core = self.ctrl.autopilot
        say = core._say

        def record(severity, text):
            self.said.append((self.t, text))
            say(severity, text)
        core._say = record
        self.rows = []            # (t, truth NED, estimate NED, phase, armed)
        self.armed_at = None

    @property
    def t(self):
        return self.loop.t_us / 1e6

    def call(self, method, *args):
        return self.ctrl.face._call(method, *args)

    def set(self, name, value):
        """Set a parameter as PARAM_SET does (through the face's target); the MAV_RESULT and reason."""
        return self.call("set_parameter", name, value)

    def step_until(self, t_end, every=None):
        from autopilot.mavlink.wire import ACCEPTED
        while self.t < t_end - 1e-9:
            self.loop.step()
            if self.armed_at is None and self.loop.t_us % 500_000 == 0 and self.call("arm", False)[0] == ACCEPTED:
                self.armed_at = self.t
                assert self.call("takeoff", HOLD_ALT_M)[0] == ACCEPTED
            if self.loop.t_us % 100_000 == 0:
                tr = self.loop._next_truth
                self.rows.append((self.t, tr.position_ned_m.copy(), self.ctrl.estimator.filter.position_ned_m.copy(),
                                  self.ctrl.autopilot.phase, bool(self.ctrl.autopilot.armed)))
            if every is not None:
                every(self)

    def finish(self):
        self.loop.finish()

    def between(self, t0, t1):
        return [r for r in self.rows if t0 <= r[0] < t1]

    def texts(self, t0=0.0):
        return [s for t, s in self.said if t >= t0]

    def first_said(self, t0=0.0) -> dict:
        """text -> when it was first said, from ``t0``."""
        out = {}
        for t, s in self.said:
            if t >= t0:
                out.setdefault(s, t)
        return out


@pytest.fixture
def hover():
    h = Hover()
    try:
        h.step_until(FAULT_AT_S)
        assert h.armed_at is not None and h.armed_at < 30.0
        assert h.ctrl.autopilot.phase == "hold"
        yield h
    finally:
        h.finish()


def test_the_sim_parameters_are_listed_once_the_host_hands_over_the_faults(hover):
    vals = hover.ctrl.face._param_values()
    assert set(SIM_BY_NAME) <= set(vals) and vals["SIM_GPS_DISABLE"] == 0
    from autopilot.mavlink.wire import ACCEPTED, DENIED
    assert hover.set("SIM_GPS_NOISE", 2.5) == (ACCEPTED, "")
    assert hover.loop.sensors.faults.gps_noise_m == 2.5
    assert hover.set("SIM_GPS_NOISE", math.nan)[0] == DENIED
    assert hover.loop.sensors.faults.gps_noise_m == 2.5
    assert hover.set("WP_RADIUS", 2.0) == (ACCEPTED, "")          # the core's own still go to the core
    assert hover.ctrl.autopilot.p.acceptance_radius_m == 2.0


def test_gps_lost_for_10_s_in_hover_holds_reports_and_recovers(hover):
    """SIM_GPS_DISABLE for 10 s: "Dead Reckoning started" at once, the vehicle holds on the
    dead-reckoned estimate (bounded drift), "Dead Reckoning stopped" when the fix is back, no failsafe."""
    t0 = FAULT_AT_S
    before = np.array([r[1] for r in hover.between(t0 - 5.0, t0)])
    hold = before.mean(axis=0)
    assert hover.set("SIM_GPS_DISABLE", 1)[0] == 0
    hover.step_until(t0 + 10.0)
    assert hover.ctrl.estimator.gps_fix_type() == 1
    assert hover.set("SIM_GPS_DISABLE", 0)[0] == 0
    hover.step_until(t0 + 25.0)
    during = hover.between(t0, t0 + 10.0)
    drift = max(float(np.linalg.norm(r[1] - hold)) for r in during)
    err = max(float(np.linalg.norm(r[1] - r[2])) for r in during)
    after = hover.between(t0 + 15.0, t0 + 25.0)
    drift_after = max(float(np.linalg.norm(r[1] - hold)) for r in after)
    print(f"\nGPS lost 10 s in hover (SIM_GPS_DISABLE): largest distance from the hold point {drift:.2f} m "
          f"during, estimate error at most {err:.2f} m; {drift_after:.2f} m from 5 s after the fix returned; "
          f"said {hover.texts(t0)}")
    assert drift < 5.0 and err < 5.0 and drift_after < 5.0
    texts = hover.texts(t0)
    assert texts[:2] == ["Dead Reckoning started", "Dead Reckoning stopped"]
    said = hover.first_said(t0)
    assert said["Dead Reckoning started"] < t0 + 0.5 and t0 + 10.0 <= said["Dead Reckoning stopped"] < t0 + 11.0
    assert not any("failsafe" in s for s in texts)
    assert all(r[3] == "hold" and r[4] for r in during + after)
    assert hover.ctrl.estimator.status().aiding_position


def test_a_20_m_gps_glitch_is_rejected(hover):
    """SIM_GPS_GLITCH_X of 20 m north for 5 s: the gate rejects the glitched positions, the estimate
    stays within a few metres of the truth and the vehicle holds."""
    t0 = FAULT_AT_S
    f = hover.ctrl.estimator.filter
    rejected0 = f.rejected.get("gps_pos", 0)
    assert hover.set("SIM_GPS_GLITCH_X", 20.0 / 111_195.0)[0] == 0
    hover.step_until(t0 + 5.0)
    assert hover.set("SIM_GPS_GLITCH_X", 0.0)[0] == 0
    hover.step_until(t0 + 15.0)
    during = hover.between(t0, t0 + 5.0)
    err = max(float(np.linalg.norm(r[1] - r[2])) for r in during)
    moved = max(float(np.linalg.norm(r[2] - during[0][2])) for r in during)
    n_rej = f.rejected.get("gps_pos", 0) - rejected0
    print(f"\n20 m GPS glitch for 5 s: {n_rej} positions rejected, estimate error at most {err:.2f} m, the "
          f"estimate moved at most {moved:.2f} m; said {hover.texts(t0)}")
    assert n_rej >= 20                  # (5 Hz for 5 s: 25 glitched positions)
    assert err < 3.0 and moved < 2.0
    assert all(r[3] == "hold" for r in hover.between(t0, t0 + 15.0))
    assert not any("failsafe" in s for s in hover.texts(t0))


def test_the_gps_lost_past_fs_dr_timeout_lands_the_vehicle(hover):
    """GPS off for longer than FS_DR_TIMEOUT (set to 15 s): the dead-reckoning failsafe lands the
    vehicle vertically on its dead-reckoned estimate; it touches down, disarms, does not crash."""
    t0 = FAULT_AT_S
    assert hover.set("FS_DR_TIMEOUT", 15.0)[0] == 0
    hold = hover.rows[-1][1]
    assert hover.set("SIM_GPS_DISABLE", 1)[0] == 0
    hover.step_until(t0 + 45.0)
    texts = hover.texts(t0)
    said = hover.first_said(t0)
    landed = [r for r in hover.rows if r[0] >= t0 and not r[4]]
    assert landed, texts
    where = landed[0][1]
    print(f"\nGPS lost past FS_DR_TIMEOUT 15 s: said {hover.said[-4:]}; touched down "
          f"{float(np.linalg.norm(where[:2] - hold[:2])):.2f} m from the hold point")
    assert "EKF failsafe: dead reckoning for 15 s, land" in said
    assert t0 + 15.0 <= said["EKF failsafe: dead reckoning for 15 s, land"] < t0 + 15.2
    assert "landed, disarmed" in texts and not any("rash" in s for s in texts)
    assert float(np.linalg.norm(where[:2] - hold[:2])) < 15.0 and where[2] > -0.5


@pytest.mark.parametrize("action", [1, 0])
def test_an_imu_bias_trips_the_estimator_failsafe(hover, action):
    """A 1 m/s^2 accelerometer bias step (body y, horizontal in the tail-sitter's hover; ten times the
    turn-on sigma): the GPS velocity's test ratio passes twice the threshold, "EKF variance" within
    3 s, then FS_EKF_ACTION: 1 land, 0 report only. (What the landing then does: docs/estimator.md.)"""
    t0 = FAULT_AT_S
    assert hover.set("FS_EKF_ACTION", action)[0] == 0
    assert hover.set("SIM_ACC1_BIAS_Y", 1.0)[0] == 0
    hover.step_until(t0 + 4.0)
    said = hover.first_said(t0)
    print(f"\nSIM_ACC1_BIAS_Y 1 m/s^2, FS_EKF_ACTION {action}: said {hover.texts(t0)}")
    assert "EKF variance" in said and said["EKF variance"] < t0 + 3.0
    fs = [s for s in said if s.startswith("EKF failsafe: variances too high")]
    assert len(fs) == 1
    if action == 1:
        assert fs[0].endswith(", land") and hover.ctrl.autopilot.phase == "landing"
    else:
        assert "FS_EKF_ACTION 0: no action" in fs[0] and hover.ctrl.autopilot.phase == "hold"


def test_an_accelerometer_bias_lands_the_vehicle_by_the_estimator_failsafe(hover):
    """A 0.5 m/s^2 accelerometer bias step (body y, horizontal in the hover; 5 times the turn-on
    sigma): "EKF variance", a vertical landing on the estimate, touchdown and disarm, no crash (the
    estimate, reset to the GPS once on the way down, was off by metres: the touchdown is not at the
    hold point)."""
    t0 = FAULT_AT_S
    hold = hover.rows[-1][1]
    assert hover.set("SIM_ACC1_BIAS_Y", 0.5)[0] == 0
    hover.step_until(t0 + 30.0)
    said = hover.first_said(t0)
    texts = hover.texts(t0)
    landed = [r for r in hover.rows if r[0] >= t0 and not r[4]]
    assert landed, texts
    where = landed[0][1]
    away = float(np.linalg.norm(where[:2] - hold[:2]))
    print(f"\nSIM_ACC1_BIAS_Y 0.5 m/s^2: said {[(round(t - t0, 1), s) for t, s in hover.said if t >= t0]}; "
          f"touched down {away:.1f} m from the hold point")
    assert said["EKF variance"] < t0 + 5.0
    assert any(s.startswith("EKF failsafe: variances too high") and s.endswith(", land") for s in texts)
    assert "landed, disarmed" in texts and not any("rash" in s for s in texts)
    assert away < 25.0 and where[2] > -0.5


# ---------------------------------------------------------------- a campaign with faults
def test_a_campaign_run_with_a_fault_schedule():
    from autopilot.campaign.run import fly_run
    from autopilot.campaign.spec import parse_spec
    data = {"vehicle": "hybrid_quadrotor", "runs": 1, "seed": 1, "time_limit_s": 60.0,
            "scenario": {"start": [0.0, 0.0, -20.0], "targets": [[0.0, 10.0, -20.0]]},
            "faults": {"schedule": [{"at_s": 12.0, "param": "SIM_GPS_DISABLE", "value": 0},
                                    {"at_s": 1.0, "param": "SIM_GPS_DISABLE", "value": 1}]}}
    spec = parse_spec(data, "faults.toml")
    assert [e.at_s for e in spec.faults.schedule] == [1.0, 12.0]
    res = fly_run(spec, 0, keep=True)
    run = res.flown
    print(f"\ncampaign run with the GPS off 1-12 s: {run.ended}, {run.extra}")
    assert res.row["outcome"] == "arrived" and run.crashed is None
    assert 20.0 < run.extra["estimator_converged_at_s"] < 40.0
    t_est = run.extra["estimator_converged_at_s"]
    first = run.extra["messages"][0]
    assert first[1] == "Dead Reckoning started" and 1.0 <= first[0] - t_est < 1.5


def test_the_shipped_gps_loss_campaign_flies():
    """params/campaigns/gps_loss_hybrid_quadrotor.toml, run 0: a take-off from the ground once the
    filter has converged, the thesis leg and back on the estimate, the GPS off for 10 s and a 20 m
    glitch for 5 s: every leg arrives, no crash, and the autopilot reported the dead reckoning."""
    from autopilot.campaign.run import fly_run
    from autopilot.campaign.spec import load_spec
    spec = load_spec("gps_loss_hybrid_quadrotor")
    assert [e.param for e in spec.faults.schedule] == ["SIM_GPS_DISABLE"] * 2 + ["SIM_GPS_GLITCH_X"] * 2
    res = fly_run(spec, 0, keep=True)
    run = res.flown
    msgs = [s for _, s in run.extra["messages"]]
    print(f"\n{spec.vehicle} GPS-loss campaign, run 0: {res.row['outcome']}, final error "
          f"{res.row['final_error_m']:.2f} m; {run.extra['messages']}")
    assert res.row["outcome"] == "arrived" and run.crashed is None
    assert [leg.outcome for leg in run.legs] == ["arrived"] * 3
    assert msgs.count("Dead Reckoning started") >= 1 and "Dead Reckoning stopped" in msgs
    assert not any("failsafe" in m for m in msgs)


@pytest.mark.parametrize("faults,key", [
    ({"schedule": [{"at_s": 1.0, "param": "SIM_NOPE", "value": 1}]}, "faults.schedule[0].param"),
    ({"schedule": [{"at_s": 1.0, "param": "SIM_GPS_DISABLE", "value": 3}]}, "faults.schedule[0].value"),
    ({"schedule": [{"at_s": -1.0, "param": "SIM_GPS_DISABLE", "value": 1}]}, "faults.schedule[0].at_s"),
    ({"schedule": [{"at_s": 1.0, "param": "SIM_GPS_DISABLE"}]}, "faults.schedule[0].value"),
    ({"schedule": [{"at_s": 1.0, "param": "SIM_GPS_DISABLE", "value": 1, "when": 2}]}, "faults.schedule[0].when"),
    ({"schedule": "soon"}, "faults.schedule"),
    ({"sensor_seed": -3}, "faults.sensor_seed"),
    ({"scedule": []}, "faults.scedule"),
])
def test_a_bad_fault_schedule_is_one_line_naming_the_key(faults, key):
    from autopilot.campaign.spec import parse_spec
    from sitl.physics.params import ParamError
    data = {"vehicle": "hybrid_quadrotor", "runs": 1, "seed": 1, "time_limit_s": 60.0,
            "scenario": {"start": [0.0, 0.0, -20.0], "targets": [[0.0, 10.0, -20.0]]}, "faults": faults}
    with pytest.raises(ParamError) as exc:
        parse_spec(data, "faults.toml")
    text = str(exc.value)
    assert text.startswith(f"faults.toml: {key}: expected") and "\n" not in text, text


def test_the_kits_in_process_build_with_the_estimator_has_the_modelled_sensors_and_their_faults():
    """``--estimator on`` implies the modelled sensors in every build of the loop, the test kit's
    in-process one too (it calls the builder directly): the filter gets readings, the SIM_*
    parameters are listed."""
    from sitl_testing._inprocess import build_loop
    loop, ours = build_loop(["--vehicle", "hybrid_quadrotor", "--estimator", "on", "--out", "none", "--no-logs",
                             "--speedup", "0"])
    try:
        assert loop.sensors is not None
        assert "SIM_GPS_DISABLE" in loop.controller.face._param_values()
    finally:
        loop.finish()
        ours.close()
