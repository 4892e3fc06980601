"""The error-state Kalman filter against an analytic truth read by the project's sensor models.

Three trajectories (``estimator_truth``): a tail-sitter hovering on its tail, a banked circle at
10 m/s (r = 50 m) and a straight leg accelerating to 13 m/s, each flown by 20 seeds through the
default sensors (the IMU at the 100 Hz tick, no scale errors, no vibration; the GPS's position
error white, the filter's model of it). What is shown:

* consistency: the error state's NEES averaged over the seeds, and the GPS innovations' NIS,
  within their two-sided 95 % chi-square bounds;
* accuracy: position RMS < 1 m, attitude RMS < 2 deg;
* GPS lost for 10 s in hover: bounded dead reckoning, "not aiding" reported, recovery;
* a 20 m GPS glitch: rejected by the gate, the estimate not dragged;
* alignment and convergence, the compiled kernels against numpy, parameter validation.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import chi2

from autopilot.estimation import Eskf, EstimatorParams, eskf
from autopilot.estimation.kernels import JIT_ENABLED
from sitl.physics.params import ParamError, unbounded_keys
from tests.autopilot import estimator_truth as et

SEEDS = range(20)
#: after alignment (1 s) the first seconds are the filter's transient, left out of the statistics
SETTLED_S = 6.0
TRAJECTORIES = {
    "hover": (et.hover, 20.0),
    "circle": (et.circle, 30.0),
    "straight": (et.straight, 25.0),
}
_RUNS: dict = {}


def runs(name: str) -> list:
    """The seeds' flights of one trajectory (flown once per session)."""
    if name not in _RUNS:
        make, duration = TRAJECTORIES[name]
        _RUNS[name] = [et.fly(make(), seed, duration) for seed in SEEDS]
    return _RUNS[name]


def _settled(rs, field: str) -> np.ndarray:
    n = min(len(r.t_s) for r in rs)
    sel = rs[0].t_s[:n] >= SETTLED_S
    return np.array([getattr(r, field)[:n][sel] for r in rs])


def _within(avg: np.ndarray, dof: int, n_runs: int) -> tuple[float, float, float]:
    lo, hi = chi2.ppf([0.025, 0.975], n_runs * dof) / n_runs
    return lo, hi, float(np.mean((avg >= lo) & (avg <= hi)))


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_the_error_states_nees_averaged_over_seeds_lies_within_its_chi_square_bounds(name):
    rs = runs(name)
    nees = _settled(rs, "nees")                        # (runs, times)
    avg = nees.mean(axis=0)
    lo, hi, frac = _within(avg, 18, len(rs))
    print(f"{name}: mean NEES {avg.mean():.2f} (18 states), 95 % bounds [{lo:.2f}, {hi:.2f}], "
          f"{100 * frac:.0f} % of the {len(avg)} times within, range {avg.min():.2f}-{avg.max():.2f}")
    assert lo <= avg.mean() <= hi
    # the times are correlated (a run's error lasts), so the 5 % outside come in runs of times
    assert frac >= 0.85


def test_the_gps_innovations_nis_averaged_over_seeds_lies_within_its_chi_square_bounds():
    for name in sorted(TRAJECTORIES):
        rs = runs(name)
        n = min(len(r.gps_nis) for r in rs)
        nis = np.array([r.gps_nis[5:n] for r in rs])     # (runs, updates, velocity/position)
        for k, what in enumerate(("velocity", "position")):
            avg = nis[:, :, k].mean(axis=0)
            lo, hi, frac = _within(avg, 3, len(rs))
            print(f"{name} GPS {what}: mean NIS {avg.mean():.2f} (3 dof), bounds [{lo:.2f}, {hi:.2f}], "
                  f"{100 * frac:.0f} % of {len(avg)} updates within")
            assert lo <= avg.mean() <= hi
            assert frac >= 0.85


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_position_rms_below_1_m_and_attitude_rms_below_2_deg(name):
    err = _settled(runs(name), "err")                 # (runs, times, 18)
    pos = math.sqrt(np.mean(np.sum(err[..., 6:9] ** 2, axis=-1)))
    att = math.degrees(math.sqrt(np.mean(np.sum(err[..., 0:3] ** 2, axis=-1))))
    vel = math.sqrt(np.mean(np.sum(err[..., 3:6] ** 2, axis=-1)))
    print(f"{name}: position RMS {pos:.2f} m, velocity RMS {vel:.3f} m/s, attitude RMS {att:.2f} deg")
    assert pos < 1.0
    assert att < 2.0


def test_the_airspeed_is_fused_only_above_its_threshold_and_the_circle_finds_the_wind():
    hover, circle = runs("hover"), runs("circle")
    assert all(r.status.fused["airspeed"] == 0 and r.status.rejected["airspeed"] == 0 for r in hover)
    assert all(r.status.fused["airspeed"] > 500 for r in circle)
    err = _settled(circle, "err")
    last = err[:, -50:, 15:17]                          # the last 5 s: the circle flown round once
    rms = math.sqrt(np.mean(np.sum(last ** 2, axis=-1)))
    prior = EstimatorParams().wind_init_sigma_mps * math.sqrt(2.0)
    print(f"circle: wind error RMS over the last 5 s {rms:.2f} m/s (prior {prior:.2f} m/s); "
          f"airspeed fused {np.mean([r.status.fused['airspeed'] for r in circle]):.0f}, "
          f"rejected {np.mean([r.status.rejected['airspeed'] for r in circle]):.1f} a flight")
    assert rms < 0.5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_pitot_pointing_up_is_not_fused_and_the_wind_holds(seed):
    """A tail-sitter's take-off: its pitot along the thrust axis, 84 deg above the horizon, reads the
    7 m/s climb, and 1.5 m/s of downdraft the filter does not model (its wind is horizontal). With
    the axis over ``airspeed_max_elevation_deg`` (45) above the horizon nothing is fused and the
    wind estimate stays within its prior; fused anyway (the limit at 90 deg, the filter before the
    limit) the reading's 1.5 m/s of unmodelled air is explained as ``1.5 tan(84 deg)`` = 14 m/s of
    horizontal wind, which the campaigns' tail-sitters took off into and flew on until they dived
    into the ground."""
    kw = dict(wind_ne_mps=(1.0, -0.5), wind_walk=False, wind_down_mps=1.5)
    gated = et.fly(et.climb(), seed, 12.0, **kw)
    fused = et.fly(et.climb(), seed, 12.0, params=EstimatorParams(airspeed_max_elevation_deg=90.0), **kw)
    w_gated = float(np.max(np.linalg.norm(gated.err[:, 15:17], axis=1)))
    w_fused = float(np.max(np.linalg.norm(fused.err[:, 15:17], axis=1)))
    print(f"seed {seed}: wind error at most {w_gated:.2f} m/s with the limit, {w_fused:.1f} m/s fused "
          f"({fused.status.fused['airspeed']} readings)")
    assert gated.status.fused["airspeed"] == 0 and gated.status.rejected["airspeed"] == 0
    assert fused.status.fused["airspeed"] > 100
    assert w_gated < 2.0 < 3.0 < w_fused


def _crabbed(seed: int, params: EstimatorParams, on_tick):
    """A straight leg at 13 m/s in a 5 m/s cross wind, the nose along the air's velocity (no
    sideslip), the airspeed fused only at full speed (``airspeed_min_mps`` 12.5 m/s) so that the
    heading does not change while it is: the wind across it is not seen by the pitot."""
    return et.fly(et.straight(heading_deg=30.0, crab_wind_ne_mps=(-3.0, 4.0)), seed, 40.0,
                  params=dataclasses.replace(params, airspeed_min_mps=12.5), wind_ne_mps=(-3.0, 4.0),
                  wind_walk=False, on_tick=on_tick)


def test_flying_forward_no_sideslip_makes_the_wind_across_the_heading_observable():
    """One pitot measures the wind along the nose only; flying forward (``set_fly_forward``) the
    filter also fuses "no sideslip", as ArduPilot's EKF3 does for planes, and finds the wind across
    it: the wind error at the end 0.01-0.06 m/s, against 0.3-1.2 m/s without."""
    err = {}
    for forward in (False, True):
        for seed in range(3):
            r = _crabbed(seed, EstimatorParams(), lambda t, f, fw=forward: f.set_fly_forward(fw))
            err[forward, seed] = float(np.linalg.norm(r.err[-1, 15:17]))
            assert (r.status.fused["sideslip"] > 200) == forward and r.status.rejected["sideslip"] == 0
    print("wind error at the end without / with sideslip: "
          + ", ".join(f"{err[False, s]:.2f} / {err[True, s]:.2f}" for s in range(3)) + " m/s")
    assert max(err[True, s] for s in range(3)) < 0.15
    assert min(err[False, s] for s in range(3)) > 2.0 * max(err[True, s] for s in range(3))


def test_no_sideslip_is_not_fused_while_turning():
    """Round the 10 m/s circle (0.2 rad/s about the vertical) flying forward, "no sideslip" is not
    fused: the tail-sitter rolls out of its turns partly by yawing, with 15-30 deg of sideslip;
    with the turn limit above the circle's rate it is."""
    forward = lambda t, f: f.set_fly_forward(True)          # noqa: E731
    turning = et.fly(et.circle(), 0, 30.0, on_tick=forward)
    allowed = et.fly(et.circle(), 0, 30.0, params=EstimatorParams(sideslip_max_turn_radps=1.0), on_tick=forward)
    print(f"circle: sideslip fused {turning.status.fused['sideslip']} times with the turn limit, "
          f"{allowed.status.fused['sideslip']} without")
    assert turning.status.fused["sideslip"] == 0 and turning.status.rejected["sideslip"] == 0
    assert allowed.status.fused["sideslip"] > 100


def test_a_wind_the_gate_locks_out_is_reset_to_the_airspeed():
    """At 20 s of the crabbed leg the wind estimate is put 7 m/s wrong with a small covariance (as a
    tail-sitter's take-off in gusts left it): every airspeed and sideslip is rejected by its gate.
    After ``wind_reset_timeout_s`` (1 s) the wind is reset to the air along the pitot and the
    fusions find it again; with the reset off the estimate stays wrong, and the autopilot would fly
    on it."""
    def corrupt(t, f):
        f.set_fly_forward(True)
        if abs(t - 20.0) < 1e-6:
            f.x[16:18] += (6.0, -3.5)
            f.P[15:17, :] = f.P[:, 15:17] = 0.0
            f.P[15:17, 15:17] = 0.05 ** 2 * np.eye(2)
    reset = _crabbed(1, EstimatorParams(), corrupt)
    stuck = _crabbed(1, EstimatorParams(wind_reset_timeout_s=600.0), corrupt)
    e_reset, e_stuck = (float(np.linalg.norm(r.err[-1, 15:17])) for r in (reset, stuck))
    print(f"wind error at the end: {e_reset:.2f} m/s with the reset ({reset.filt.wind_resets} resets), "
          f"{e_stuck:.2f} m/s without")
    assert reset.filt.wind_resets >= 1 and stuck.filt.wind_resets == 0
    assert e_reset < 0.3 and e_stuck > 5.0


def test_a_parked_vehicle_pushed_by_a_gust_is_aligned_once_still():
    """A tail-sitter on its tail pushed north by a gust and back (1.5 m/s^2 peak, 2 s): the mean
    specific force over the alignment's second tilts it by the push's mean acceleration. The
    alignment waits while the specific force changes (``alignment_max_accel_change_mps2``) and
    aligns once the vehicle is still: tilt error at most 0.3-0.9 deg; taken at once, 5.5-5.8 deg,
    and the velocity 6 m/s off by the first fix's reset."""
    for limit, aligned_after_s, tilt_max_deg in ((0.3, 3.0, 1.2), (100.0, 0.0, None)):
        for seed in range(3):
            seen = {}

            def on_tick(t, f):
                if f.aligned and "t" not in seen:
                    seen["t"] = t
            r = et.fly(et.pushed(), seed, 8.0, params=EstimatorParams(alignment_max_accel_change_mps2=limit),
                       on_tick=on_tick)
            tilt = float(np.degrees(np.max(np.linalg.norm(r.err[:, 1:3], axis=1))))  # body y, z: horizontal
            print(f"limit {limit:g} m/s^2, seed {seed}: aligned at {seen['t']:.2f} s, "
                  f"{r.filt.alignment_restarts} restarts, tilt error at most {tilt:.2f} deg")
            if tilt_max_deg is not None:
                assert seen["t"] >= aligned_after_s and r.filt.alignment_restarts >= 2
                assert tilt < tilt_max_deg
            else:
                assert seen["t"] < 1.1 and tilt > 4.0


def test_the_pitot_wind_gives_the_readings_airspeed_along_the_nose():
    """:meth:`Eskf.pitot_wind`: the wind that makes the estimate's air velocity along the pitot the
    reading's true airspeed, changed along the pitot's horizontal direction only; None for a
    reading the filter would not fuse (too slow, too old)."""
    from types import SimpleNamespace as Reading
    r = _crabbed(0, EstimatorParams(), lambda t, f: f.set_fly_forward(True))
    f = r.filt
    x = f.x
    R = eskf.quat_to_dcm(x[0:4])
    a = R @ np.array(f.params.airspeed_axis)
    w0 = np.array([x[16], x[17], 0.0])
    rho = f._last_baro[2] / (eskf._R_AIR * f._last_baro[3])
    for ias in (12.6, 14.0, 16.0):                       # a gust along the nose
        wn, we = f.pitot_wind(Reading(t_s=f.t_s, indicated_airspeed_mps=ias))
        w = np.array([wn, we, 0.0])
        assert float(a @ (x[4:7] - w)) == pytest.approx(ias / math.sqrt(rho / eskf._RHO0), abs=1e-9)
        assert float(np.cross(w - w0, a)[2]) == pytest.approx(0.0, abs=1e-9)
    assert f.pitot_wind(Reading(t_s=f.t_s, indicated_airspeed_mps=4.0)) is None
    assert f.pitot_wind(Reading(t_s=f.t_s - 0.5, indicated_airspeed_mps=14.0)) is None


def test_on_the_ground_the_airspeed_is_not_fused_and_the_wind_is_held():
    """Told it is on the ground (``set_on_ground``, from 13 to 19 s of the circle: the pitot reads
    above 5 m/s all along), the filter fuses no airspeed and holds the wind states: their estimate
    and covariance do not move, and nothing else is correlated with them; in flight again it fuses
    the airspeed at once."""
    seen = {}

    def on_tick(t, f):
        f.set_on_ground(13.0 <= t < 19.0)
        for mark in (13.0, 19.0, 25.0):
            if mark not in seen and t >= mark - 1e-9:
                seen[mark] = (f.fused["airspeed"] + f.rejected["airspeed"], f.x[16:18].copy(), f.P.copy())

    r = et.fly(et.circle(), 3, 25.0, on_tick=on_tick)
    (n8, w8, P8), (n14, w14, P14), (n20, _, _) = seen[13.0], seen[19.0], seen[25.0]
    assert n8 > 50 and n14 == n8 and n20 > n14 + 250
    assert np.array_equal(w14, w8)
    wind = slice(15, 17)
    other = np.r_[0:15, 17:18]
    assert np.all(P14[wind][:, other] == 0.0) and np.all(P14[other][:, wind] == 0.0)
    assert np.array_equal(P14[wind, wind], P8[wind, wind])
    assert r.status.fused["airspeed"] > 500


def test_the_alignment_takes_a_slow_turn_out_of_the_gyro_bias():
    """A vehicle turning at 1 deg/s about the vertical while the filter aligns (a parked quadplane
    turned on its gear by the wind does): the gyro bias is the mean rate less the turn the
    magnetometer's heading saw, so the estimate follows the turn. Taken as still, the vehicle's turn
    would be a 1 deg/s bias error that the filter believes known to 0.015 deg/s."""
    rate = math.radians(1.0)

    def traj(t):
        return np.array([0.0, 0.0, -10.0]), np.zeros(3), et.quat_from_euler(0.02, -0.03, 0.3 + rate * t)

    worst_bias, worst_att = [], []
    for seed in range(5):
        r = et.fly(traj, seed, 20.0, wind_walk=False)
        e0, sig0 = r.err[0, 9:12], np.sqrt(r.P_diag[0, 9:12])
        assert np.all(np.abs(e0) < 4.0 * sig0), (seed, e0, sig0)
        worst_bias.append(float(np.degrees(np.max(np.abs(e0)))))
        worst_att.append(float(np.degrees(np.max(np.linalg.norm(r.err[:, 0:3], axis=1)))))
    print(f"turning at 1 deg/s while aligning: gyro bias error after the alignment at most {max(worst_bias):.3f} "
          f"deg/s, attitude error over 20 s at most {max(worst_att):.2f} deg (5 seeds)")
    assert max(worst_bias) < 0.4
    assert max(worst_att) < 3.0


def test_the_alignment_waits_for_a_vehicle_that_is_rotating():
    """A vehicle pitching at 8 deg/s for the first 2.5 s (started in the air, settling into a wind:
    the tail-sitter's first second did) and still afterwards: the mean rate is no gyro bias (taken as
    one, the estimate span round at 8 deg/s and the vehicle flown on it crashed), so the alignment
    averages again until the rate is within ``alignment_max_rate_radps``; then the bias is right."""
    rate = math.radians(8.0)

    def traj(t):
        pitch = 0.2 + rate * min(t, 2.5)
        return np.array([0.0, 0.0, -10.0]), np.zeros(3), et.quat_from_euler(0.02, pitch, 0.3)

    for seed in range(3):
        seen = {}

        def on_tick(t, filt):
            if filt.aligned and "t" not in seen:
                seen["t"] = t

        r = et.fly(traj, seed, 10.0, wind_walk=False, on_tick=on_tick)
        assert r.filt.alignment_restarts >= 2 and seen["t"] > 2.5, (seed, r.filt.alignment_restarts, seen)
        assert np.degrees(np.max(np.abs(r.err[0, 9:12]))) < 0.4, (seed, r.err[0, 9:12])
        assert np.degrees(np.max(np.linalg.norm(r.err[:, 0:3], axis=1))) < 3.0
    still = et.fly(lambda t: traj(0.0), 0, 3.0, wind_walk=False)
    assert still.filt.alignment_restarts == 0                   # at rest: aligned at the first try


def test_with_the_receivers_correlated_error_the_position_follows_the_gps():
    """The default receiver's error is correlated over 60 s: the filter cannot average it away and
    the position error is the receiver's own (1.5 m per horizontal axis, 3 m vertical, the
    barometer holding the height); the attitude is unaffected."""
    errs = [et.fly(et.hover(), seed, 20.0, sensors=et.sensor_params(white_gps=False)).err for seed in range(3)]
    err = np.concatenate([e[e.shape[0] // 4:] for e in errs])
    horiz = math.sqrt(np.mean(np.sum(err[:, 6:8] ** 2, axis=1)))
    att = math.degrees(math.sqrt(np.mean(np.sum(err[:, 0:3] ** 2, axis=1))))
    print(f"correlated GPS: horizontal position RMS {horiz:.2f} m, attitude RMS {att:.2f} deg")
    assert horiz < 4.0
    assert att < 2.0


def test_with_every_error_of_the_default_sensors_the_attitude_and_velocity_hold():
    """The sensors as the emulator has them: IMU scale errors, four rotors' vibration (410 rad/s,
    the tail-sitter's hover; not in the filter's noise model), the correlated GPS."""
    sensors = et.sensor_params(white_gps=False, scale_errors=True)
    for name in ("hover", "circle"):
        make, duration = TRAJECTORIES[name]
        rs = [et.fly(make(), seed, duration, sensors=sensors, rotor_speeds_radps=np.full(4, 410.0))
              for seed in range(3)]
        err = np.concatenate([r.err[r.t_s >= SETTLED_S] for r in rs])
        att = math.degrees(math.sqrt(np.mean(np.sum(err[:, 0:3] ** 2, axis=1))))
        vel = math.sqrt(np.mean(np.sum(err[:, 3:6] ** 2, axis=1)))
        pos = math.sqrt(np.mean(np.sum(err[:, 6:9] ** 2, axis=1)))
        print(f"{name}, every sensor error: attitude RMS {att:.2f} deg, velocity RMS {vel:.3f} m/s, "
              f"position RMS {pos:.2f} m (the receiver's)")
        assert att < 2.0
        assert vel < 0.2


def test_gps_lost_for_10_s_in_hover_dead_reckons_reports_not_aiding_and_recovers():
    lost = (12.0, 22.0)
    worst, after = [], []
    for seed in range(3):
        log = []
        r = et.fly(et.hover(), seed, 32.0, gps_filter=lambda t, g: None if lost[0] <= t < lost[1] else g,
                   on_tick=lambda t, f: log.append((round(t, 2), f.aiding_position)), record_every=5)
        e = np.linalg.norm(r.err[:, 6:9], axis=1)
        during = (r.t_s >= lost[0]) & (r.t_s < lost[1])
        worst.append(e[during].max())
        after.append(e[r.t_s >= lost[1] + 3.0].max())
        aiding = dict(log)
        timeout = EstimatorParams().aiding_timeout_s
        assert aiding[lost[0] - 0.5]
        assert not aiding[round(lost[0] + timeout + 0.3, 2)]        # last fix before the loss + timeout
        assert not aiding[round(lost[1] - 0.01, 2)]
        assert aiding[round(lost[1] + 0.5, 2)]
        assert r.status.aiding_position and r.status.position_resets == 0
    print(f"GPS lost 10 s in hover: worst position error during the loss {max(worst):.2f} m "
          f"(per seed {np.round(worst, 2).tolist()}), after 3 s back {max(after):.2f} m")
    assert max(worst) < 5.0
    assert max(after) < 1.5


def test_a_20_m_gps_glitch_is_rejected_and_does_not_drag_the_estimate():
    glitch = (12.0, 17.0)                   # 5 s: shorter than gps_reset_timeout_s
    offset = np.array([20.0, 0.0, 0.0])

    def gps(t, g):
        return g._replace(position_ned_m=g.position_ned_m + offset) if glitch[0] <= t < glitch[1] else g

    for name in ("hover", "circle"):
        counts = []
        r = et.fly(TRAJECTORIES[name][0](), 3, 25.0, gps_filter=gps,
                   on_tick=lambda t, f: counts.append((t, f.rejected["gps_pos"], f.status().position_test_ratio)),
                   record_every=1)
        c = {round(t, 2): (n, ratio) for t, n, ratio in counts}
        e = np.linalg.norm(r.err[:, 6:9], axis=1)
        during = (r.t_s >= glitch[0]) & (r.t_s < glitch[1] + 1.0)
        print(f"{name}: 20 m glitch for 5 s: {r.status.rejected['gps_pos']} GPS positions rejected, "
              f"test ratio {c[13.0][1]:.0f}, worst position error {e[during].max():.2f} m")
        assert c[round(glitch[0] - 0.2, 2)][0] == 0
        assert r.status.rejected["gps_pos"] == 25          # 5 Hz x 5 s, every one
        assert c[13.0][1] > 1.0
        assert e[during].max() < 1.5
        assert r.status.position_resets == 0 and r.status.aiding_position


def test_a_gps_that_stays_offset_is_trusted_after_the_reset_timeout():
    """A jump that does not go away (a new satellite set, say) is rejected for
    ``gps_reset_timeout_s``, then position and velocity are reset to the GPS, once."""
    jump = 12.0
    offset = np.array([0.0, 20.0, 0.0])
    r = et.fly(et.hover(), 2, 30.0, record_every=1,
               gps_filter=lambda t, g: g._replace(position_ned_m=g.position_ned_m + offset) if t >= jump else g)
    timeout = EstimatorParams().gps_reset_timeout_s
    e = r.err[:, 6:9] + offset                      # the error against the GPS's new frame
    before = r.t_s < jump + timeout - 0.2
    assert r.status.position_resets == 1
    assert r.status.rejected["gps_pos"] == pytest.approx(5 * timeout, abs=1)
    assert np.all(np.abs(r.err[before & (r.t_s > jump), 7]) < 2.0)      # held while rejecting
    assert np.all(np.linalg.norm(e[r.t_s > jump + timeout + 1.0], axis=1) < 2.0)
    assert r.status.aiding_position


def test_not_converged_before_alignment_and_the_first_fix_converged_after():
    log = []
    et.fly(et.hover(), 1, 8.0, sensors=et.sensor_params(time_to_fix_s=3.0),
           on_tick=lambda t, f: log.append((round(t, 2), f.aligned, f.position_initialised, f.converged)))
    s = {t: tuple(rest) for t, *rest in log}
    assert s[0.0] == (False, False, False)
    assert s[0.5] == (False, False, False)             # averaging for the alignment (1 s)
    assert s[2.0][0] and not s[2.0][1] and not s[2.0][2]   # aligned, no fix yet
    first = min(t for t, (a, p, c) in s.items() if c)
    print(f"aligned at {min(t for t, (a, p, c) in s.items() if a):.2f} s, the first fix at 3 s, converged at {first:.2f} s")
    assert 3.0 <= first <= 4.0
    assert all(c for t, (a, p, c) in s.items() if t >= first)


def test_the_tail_sitter_on_its_tail_aligns_to_its_attitude():
    """Standing on its tail the accelerometer reads +g along body x: the alignment (gravity and
    the field, no Euler angles) finds the 90 deg pitch."""
    r = et.fly(et.hover(pitch_deg=90.0, yaw_deg=-120.0), 4, 2.0, record_every=1)
    first = np.degrees(np.linalg.norm(r.err[0, 0:3]))
    print(f"attitude error after alignment: {first:.2f} deg")
    assert first < 2.0


@pytest.mark.skipif(not JIT_ENABLED, reason="numba is off")
def test_the_compiled_kernels_give_the_numpy_filters_numbers():
    out = {}
    for jit in (False, True):       # (with a stretch on the ground: the airspeed not fused, the wind held)
        r = et.fly(et.circle(), 5, 15.0, use_jit=jit, on_tick=lambda t, f: f.set_on_ground(8.0 <= t < 11.0))
        out[jit] = (r.filt.x.copy(), r.filt.P.copy(), r.status.rejected, r.status.fused)
    assert np.allclose(out[True][0], out[False][0], rtol=0, atol=1e-9)
    assert np.allclose(out[True][1], out[False][1], rtol=1e-9, atol=1e-15)
    assert out[True][2:] == out[False][2:]


def test_process_takes_a_tick_sample_as_the_separate_updates_do():
    from sitl.sensors.tick import SensorSample
    a, b = Eskf(), Eskf()
    suite = et.SensorSuite(et.sensor_params(), seed=2, home=et.HOME)
    q = et.quat_from_euler(0.0, 0.0, 0.4)
    f = et.ned_to_body(q, [0.0, 0.0, -et.G])
    latest = [None] * 5
    for k in range(300):
        r = suite.poll(k * 10_000, f, np.zeros(3), None, q, np.zeros(3), np.zeros(3), np.zeros(3))
        latest = [n if n is not None else o for n, o in zip(r, latest)]
        a.process(SensorSample(k * 0.01, *latest))
        b.predict(r.imu.t_s, r.imu.accel_mps2, r.imu.gyro_radps)
        for reading, fuse in zip(r[1:], (b.update_mag, b.update_baro, b.update_gps, b.update_airspeed)):
            if reading is not None:
                fuse(reading)
    assert a.converged and np.array_equal(a.x, b.x)


@pytest.mark.skipif(not JIT_ENABLED, reason="numba is off")
@pytest.mark.parametrize("traj", [et.circle(), et.straight()], ids=["circle", "straight"])
def test_the_one_call_tick_gives_the_separate_updates_numbers_bit_for_bit(traj):
    """Aligned and positioned, process() runs the prediction and the magnetometer, barometer and
    airspeed updates in one compiled call: the same state, covariance, innovations and counters as
    the separate updates, bit for bit, GPS ticks included (the airspeed fused after the GPS), and on
    the ground (the prediction with the wind held, no airspeed) for 4 s of the flight."""
    from sitl.sensors.tick import SensorSample, tick_mean_rates, tick_mean_specific_force
    a, b = Eskf(), Eskf()
    suite = et.SensorSuite(et.sensor_params(), seed=4, home=et.HOME)
    latest, prev, fast = [None] * 5, None, 0
    wind = np.array([2.0, -1.0, 0.0])
    for k in range(2500):
        p, v, q = traj(k * 0.01)
        fb = et.ned_to_body(q, [0.0, 0.0, -et.G]) if prev is None else np.array(
            tick_mean_specific_force(prev[1], v, prev[2], q, 0.01, et.G))
        wb = np.zeros(3) if prev is None else np.array(tick_mean_rates(prev[2], q, 0.01))
        prev = (p, v, q)
        r = suite.poll(k * 10_000, fb, wb, None, q, p, v, et.ned_to_body(q, v - wind))
        latest = [n if n is not None else o for n, o in zip(r, latest)]
        fast += a.aligned and a.position_initialised
        ground = 1200 <= k < 1600            # a stretch on the ground: no airspeed, the wind held
        a.set_on_ground(ground)
        b.set_on_ground(ground)
        a.process(SensorSample(k * 0.01, *latest))
        b.predict(r.imu.t_s, r.imu.accel_mps2, r.imu.gyro_radps)
        for reading, fuse in zip(r[1:], (b.update_mag, b.update_baro, b.update_gps, b.update_airspeed)):
            if reading is not None:
                fuse(reading)
        assert a.x.tobytes() == b.x.tobytes() and a.P.tobytes() == b.P.tobytes(), k
    assert fast > 2000 and a.fused["airspeed"] > 500 and a.fused["gps_pos"] > 50
    assert a.fused == b.fused and a.rejected == b.rejected and a.innovations.keys() == b.innovations.keys()
    for name, inn in a.innovations.items():
        other = b.innovations[name]
        assert inn.t_s == other.t_s and inn.nis == other.nis and inn.accepted == other.accepted
        assert inn.innovation.tobytes() == other.innovation.tobytes()
        assert inn.variance.tobytes() == other.variance.tobytes()


def test_parameters_validate_with_the_source_and_key_in_the_error():
    assert EstimatorParams.from_mapping({}, "v.toml") == EstimatorParams()
    p = EstimatorParams.from_mapping({"mag_gate_sigma": 4, "gps_use_height": False}, "v.toml")
    assert p.mag_gate_sigma == 4.0 and p.gps_use_height is False
    with pytest.raises(ParamError, match=r"^v\.toml: estimator\.mag_gate_sigma: expected a value > 0, got -1"):
        EstimatorParams.from_mapping({"mag_gate_sigma": -1}, "v.toml")
    with pytest.raises(ParamError, match=r"^v\.toml: estimator\.gps_latency: expected no such key"):
        EstimatorParams.from_mapping({"gps_latency": 0.1}, "v.toml")
    with pytest.raises(ParamError, match=r"^v\.toml: estimator\.gps_use_height: expected true or false"):
        EstimatorParams.from_mapping({"gps_use_height": 1}, "v.toml")
    with pytest.raises(ParamError, match=r"^v\.toml: estimator\.airspeed_axis: expected a unit vector"):
        EstimatorParams.from_mapping({"airspeed_axis": [1, 1, 0]}, "v.toml")
    with pytest.raises(ParamError, match=r"estimator\.baro_noise_sigma_m: expected a number, got 'x'"):
        EstimatorParams.from_mapping({"baro_noise_sigma_m": "x"}, "v.toml")
    assert dataclasses.is_dataclass(p) and p.__dataclass_params__.frozen
    assert unbounded_keys(EstimatorParams) == []          # every number has a plausible range


@pytest.mark.parametrize("compiled", [False, True] if JIT_ENABLED else [False])
def test_the_magnetometer_and_airspeed_jacobians_are_the_derivatives_of_their_measurements(compiled):
    """Each Jacobian against finite differences: the truth perturbed from the estimate by a small
    error state, the innovation against ``H dx``."""
    from autopilot.estimation import eskf, kernels
    rng = np.random.default_rng(3)
    B = np.array([20000.0, 5000.0, -50000.0])
    axis = np.array([1.0, 0.0, 0.0])
    for _ in range(20):
        x = np.zeros(19)
        x[0:4] = rng.normal(size=4)
        x[0:4] /= np.linalg.norm(x[0:4])
        x[4:7] = rng.normal(0.0, 8.0, 3)
        x[16:18] = rng.normal(0.0, 3.0, 2)
        dx = np.zeros(18)
        dx[0:3] = rng.normal(0.0, 1e-6, 3)
        dx[3:6] = rng.normal(0.0, 1e-6, 3)
        dx[15:17] = rng.normal(0.0, 1e-6, 2)
        xt = x.copy()
        xt[0:4] = eskf.quat_multiply(x[0:4], eskf.quat_exp(dx[0:3]))
        xt[4:7] += dx[3:6]
        xt[16:18] += dx[15:17]
        m_body = eskf.quat_to_dcm(xt[0:4]).T @ B              # what the truth's magnetometer reads
        if compiled:
            H, R = np.zeros((3, 18)), np.zeros((3, 3))
            nu = kernels.mag_heading_row(x, B, 0.3, m_body, H, R)
            Hm = H[:1].copy()
            pred = kernels.airspeed_row(x, axis, 0.97, H, R)
            Ha = H[:1].copy()
            truth = kernels.airspeed_row(xt, axis, 0.97, H, R)
        else:
            nu, Hm = eskf.mag_heading_numpy(x, B, 0.3, m_body)
            pred, Ha = eskf.airspeed_numpy(x, axis, 0.97)
            truth = eskf.airspeed_numpy(xt, axis, 0.97)[0]
        wrap = (math.atan2(B[1], B[0]) - 0.3 + math.pi) % (2 * math.pi) - math.pi
        assert nu - wrap == pytest.approx(float((Hm @ dx)[0]), rel=1e-3, abs=1e-12)
        assert truth - pred == pytest.approx(float((Ha @ dx)[0]), rel=1e-3, abs=1e-12)
