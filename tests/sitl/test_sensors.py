"""The sensor models (sitl/sensors/): their statistics are their parameters, their geometry is the
truth's, their rates and seeds hold.  Every series is seeded; tolerances are a few standard errors
of the estimate."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sitl.geodesy import FlatEarth
from sitl.physics.atmosphere import RHO0, isa
from sitl.physics.rigid_body import quat_from_euler
from sitl.sensors.airspeed import AirspeedParams, AirspeedSensor
from sitl.sensors.barometer import Barometer, BarometerParams, pressure_altitude_m
from sitl.sensors.frames import specific_force_body
from sitl.sensors.gps import FIX_3D, FIX_NONE, Gps, GpsParams
from sitl.sensors.imu import Imu, ImuParams
from sitl.sensors.magnetometer import Magnetometer, MagnetometerParams
from sitl.sensors.params import SensorParams
from sitl.sensors.sampling import time_us
from sitl.sensors.suite import SensorSuite

G = 9.80665
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
#: an IMU without the terms a statistic is not about
QUIET_IMU = ImuParams(gyro_bias_random_walk_radps2_rthz=0.0, accel_bias_random_walk_mps3_rthz=0.0,
                      gyro_turn_on_bias_sigma_radps=0.0, accel_turn_on_bias_sigma_mps2=0.0,
                      gyro_scale_error_sigma_pct=0.0, accel_scale_error_sigma_pct=0.0,
                      gyro_lsb_radps=0.0, accel_lsb_mps2=0.0)


def _times_us(rate_hz: float, n: int) -> list[int]:
    return [math.ceil(k * 1e6 / rate_hz - 1e-6) for k in range(n)]


def _imu_series(imu: Imu, seconds: float, f=(0.0, 0.0, -G), w=(0.0, 0.0, 0.0), rotors=None):
    f, w = np.asarray(f, float), np.asarray(w, float)
    acc, gyr = [], []
    for t in _times_us(imu.rate_hz, int(seconds * imu.rate_hz)):
        r = imu.sample(t, f, w, rotors)
        acc.append(r.accel_mps2.copy())
        gyr.append(r.gyro_radps.copy())
    return np.array(acc), np.array(gyr)


def _adev(y, rate_hz: float, tau_s: float) -> float:
    """Overlapping Allan deviation of a rate series ``y`` sampled at ``rate_hz`` at ``tau_s``."""
    m = int(round(tau_s * rate_hz))
    theta = np.concatenate([[0.0], np.cumsum(y)]) / rate_hz
    d = theta[2 * m:] - 2.0 * theta[m:-m] + theta[:-2 * m]
    return math.sqrt(np.mean(d * d) / (2.0 * tau_s ** 2))


def _autocorrelation(x, lag: int) -> float:
    x = np.asarray(x) - np.mean(x)
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x) * len(x) / (len(x) - lag))


# ---------------------------------------------------------------------- IMU noise
def test_gyro_and_accelerometer_allan_deviation_at_one_second_is_the_noise_density():
    p = dataclasses.replace(QUIET_IMU, rate_hz=100.0, gyro_noise_density_radps_rthz=2.5e-4,
                            accel_noise_density_mps2_rthz=2.0e-3)
    acc, gyr = _imu_series(Imu(p, seed=11), 1000.0)
    for axis in range(3):
        assert _adev(gyr[:, axis], 100.0, 1.0) == pytest.approx(2.5e-4, rel=0.1), axis
        assert _adev(acc[:, axis], 100.0, 1.0) == pytest.approx(2.0e-3, rel=0.1), axis
    # white noise: the Allan deviation falls as 1/sqrt(tau)
    assert _adev(gyr[:, 0], 100.0, 16.0) == pytest.approx(2.5e-4 / 4.0, rel=0.3)


def test_the_bias_random_walk_shows_in_the_long_tau_slope():
    n_w, k_rw = 2.5e-4, 1.0e-3
    p = dataclasses.replace(QUIET_IMU, rate_hz=50.0, gyro_noise_density_radps_rthz=n_w,
                            gyro_bias_random_walk_radps2_rthz=k_rw)
    _, gyr = _imu_series(Imu(p, seed=5), 1000.0)
    short = np.mean([_adev(gyr[:, a], 50.0, 12.5) for a in range(3)])
    long = np.mean([_adev(gyr[:, a], 50.0, 50.0) for a in range(3)])
    # rate random walk: sigma(tau) = K sqrt(tau / 3), slope +1/2 (white noise alone: -1/2, a ratio of 0.5)
    assert 1.5 < long / short < 2.6
    assert long == pytest.approx(k_rw * math.sqrt(50.0 / 3.0), rel=0.35)
    # the bias random walk really is the bias: what the reading's mean drifts by
    imu = Imu(p, seed=5)
    _imu_series(imu, 100.0)
    assert np.all(np.abs(imu.gyro_bias_radps) < 5 * k_rw * math.sqrt(100.0))
    assert np.any(np.abs(imu.gyro_bias_radps) > 0.1 * k_rw * math.sqrt(100.0))


def test_turn_on_bias_and_scale_error_are_drawn_once_per_seed_within_their_sigmas():
    p = ImuParams(gyro_turn_on_bias_sigma_radps=0.01, accel_scale_error_sigma_pct=2.0)
    biases = np.array([Imu(p, seed=s).gyro_bias_radps for s in range(300)])
    scales = np.array([Imu(p, seed=s).scale[:3] for s in range(300)])
    assert np.std(biases) == pytest.approx(0.01, rel=0.1)
    assert np.std(scales - 1.0) == pytest.approx(0.02, rel=0.1)
    assert np.array_equal(Imu(p, seed=7).gyro_bias_radps, Imu(p, seed=7).gyro_bias_radps)
    imu = Imu(p, seed=7)
    b = imu.gyro_bias_radps.copy()
    _imu_series(imu, 0.05)
    imu.reset(8)
    assert not np.array_equal(imu.gyro_bias_radps, b)
    imu.reset(7)
    assert np.array_equal(imu.gyro_bias_radps, b)
    # the scale error scales the truth: a noiseless accelerometer reads (1 + s) f + b0
    q = dataclasses.replace(QUIET_IMU, accel_noise_density_mps2_rthz=0.0, accel_scale_error_sigma_pct=2.0,
                            accel_turn_on_bias_sigma_mps2=0.3)
    imu = Imu(q, seed=3)
    f = np.array([1.0, -2.0, -G])
    r = imu.sample(0, f, np.zeros(3))
    assert np.allclose(r.accel_mps2, imu.scale[:3] * f + imu.accel_bias_mps2, atol=1e-12)
    assert not np.allclose(r.accel_mps2, f, atol=0.01)


# ---------------------------------------------------------------------- IMU geometry
@pytest.mark.parametrize("euler_deg, expected", [
    ((0.0, 0.0, 0.0), (0.0, 0.0, -G)),                 # level: -g on body z (FRD: z down, the up axis is -z)
    ((0.0, 90.0, 0.0), (G, 0.0, 0.0)),                 # a tail-sitter on its tail: body x points up, reads +g
    ((30.0, 0.0, 45.0), (0.0, -G * math.sin(math.radians(30)), -G * math.cos(math.radians(30)))),
    ((0.0, -20.0, 0.0), (-G * math.sin(math.radians(20)), 0.0, -G * math.cos(math.radians(20)))),
])
def test_the_accelerometer_at_rest_reads_minus_g_on_the_up_axis(euler_deg, expected):
    q = np.array(quat_from_euler(*(math.radians(a) for a in euler_deg)))
    f = specific_force_body(np.zeros(3), q, G)
    assert np.allclose(f, expected, atol=1e-9)
    p = dataclasses.replace(QUIET_IMU, rate_hz=400.0)
    acc, gyr = _imu_series(Imu(p, seed=2), 5.0, f=f)
    sem = p.accel_noise_density_mps2_rthz * math.sqrt(p.rate_hz) / math.sqrt(len(acc))
    assert np.all(np.abs(acc.mean(axis=0) - expected) < 5 * sem)
    assert np.all(np.abs(gyr.mean(axis=0)) < 5 * p.gyro_noise_density_radps_rthz)


def test_range_saturation_and_quantisation():
    p = ImuParams()
    imu = Imu(p, seed=1)
    big = imu.sample(0, [500.0, -500.0, 3.0], [50.0, -50.0, 0.3])
    assert big.gyro_radps[0] == p.gyro_range_radps and big.gyro_radps[1] == -p.gyro_range_radps
    assert big.accel_mps2[0] == p.accel_range_mps2 and big.accel_mps2[1] == -p.accel_range_mps2
    acc, gyr = _imu_series(imu, 0.5, f=(0.1, 0.2, -G), w=(0.01, 0.02, 0.03))
    assert np.allclose(gyr / p.gyro_lsb_radps, np.rint(gyr / p.gyro_lsb_radps), atol=1e-6, rtol=0)
    assert np.allclose(acc / p.accel_lsb_mps2, np.rint(acc / p.accel_lsb_mps2), atol=1e-6, rtol=0)
    assert len(np.unique(gyr[:, 0])) > 3                 # the noise spans several LSBs
    # without an LSB the values are not on a grid
    _, raw = _imu_series(Imu(dataclasses.replace(p, gyro_lsb_radps=0.0), seed=1), 0.1)
    assert not np.allclose(raw / p.gyro_lsb_radps, np.rint(raw / p.gyro_lsb_radps), atol=1e-3, rtol=0)


def _sinc(x: float) -> float:
    return math.sin(x) / x if x else 1.0


def test_vibration_is_at_the_rotor_frequency_in_the_disc_plane_and_grows_with_speed_squared():
    p = dataclasses.replace(QUIET_IMU, rate_hz=1000.0, accel_noise_density_mps2_rthz=0.0,
                            gyro_noise_density_radps_rthz=0.0)
    axes = [[1.0, 0.0, 0.0]] * 4                          # the tail-sitter's rotors along body x
    rms = []
    omegas = (2 * math.pi * 50.0, 2 * math.pi * 100.0)
    for omega in omegas:
        imu = Imu(p, seed=4, rotor_axes_body=axes)
        acc, gyr = _imu_series(imu, 1.0, rotors=np.full(4, omega))
        vib = acc - np.array([0.0, 0.0, -G])
        assert np.max(np.abs(vib[:, 0])) < 1e-9             # nothing along the rotor axis
        rms.append(np.sqrt(np.mean(vib[1:, 1:] ** 2)))      # (the first sample: a point value)
        spectrum = np.abs(np.fft.rfft(vib[:, 1]))
        assert np.argmax(spectrum) == round(omega / (2 * math.pi))   # 1 Hz bins: the rotor frequency
        assert np.sqrt(np.mean(gyr[:, 1:] ** 2)) > 0.0
    # the imbalance grows with the speed squared; each sample its mean over the 1 ms interval
    ratio = 4.0 * _sinc(omegas[1] / p.rate_hz / 2) / _sinc(omegas[0] / p.rate_hz / 2)
    assert rms[1] / rms[0] == pytest.approx(ratio, rel=1e-6)
    assert abs(ratio - 4.0) > 0.04                        # (a point sample's 4.0 would fail)
    # at rest no vibration; at the default coefficient a 3900 rpm rotor's imbalance is ~2 m/s^2,
    # read at 1 kHz as 0.993 of it (the mean over the 1 ms interval)
    still = Imu(p, seed=4, rotor_axes_body=axes).sample(0, [0.0, 0.0, -G], np.zeros(3), np.zeros(4))
    assert np.allclose(still.accel_mps2, [0.0, 0.0, -G])
    hover = 3900 * 2 * math.pi / 60
    assert ImuParams().accel_vibration_mps2_per_radps2 * hover ** 2 == pytest.approx(2.0, rel=0.02)
    one = Imu(p, seed=4, rotor_axes_body=axes[:1])
    acc, _ = _imu_series(one, 0.5, rotors=[hover])
    shake = np.linalg.norm(acc - np.array([0.0, 0.0, -G]), axis=1)[1:]            # (the first: a point sample)
    read = p.accel_vibration_mps2_per_radps2 * hover ** 2 * _sinc(hover / p.rate_hz / 2)
    assert np.max(shake) == pytest.approx(read, rel=1e-9)
    assert np.min(shake) == pytest.approx(read, rel=1e-9)    # rotating, not oscillating


def _vibration_series(omega, rate_hz=100.0, n=300, seed=4):
    """A quiet, noiseless IMU at rest with one rotor along body -z at ``omega`` (rad/s): per sample the
    phases before and after and the accelerometer's and gyroscope's vibration (the reading minus the
    truth; in the disc plane, x and y, the truth is zero: no round-off from g)."""
    p = dataclasses.replace(QUIET_IMU, rate_hz=rate_hz, accel_noise_density_mps2_rthz=0.0,
                            gyro_noise_density_radps_rthz=0.0)
    imu = Imu(p, seed=seed, rotor_axes_body=[[0.0, 0.0, -1.0]])
    rows = []
    for t in _times_us(rate_hz, n):
        ph0 = float(imu.phase_rad[0])
        r = imu.sample(t, [0.0, 0.0, -G], [0.0, 0.0, 0.0], [omega])
        rows.append((ph0, float(imu.phase_rad[0]), r.accel_mps2 - [0.0, 0.0, -G], r.gyro_radps.copy()))
    return imu, rows


def test_a_rotor_turning_once_per_sample_reads_no_vibration():
    """At omega T = 2 pi the vibration's mean over the sample interval is zero: no alias (a point
    sample would read the full c omega^2 as a constant, or near it a slow, large error)."""
    omega = 2 * math.pi * 100.0                            # 100 Hz, the loop's IMU rate
    imu, rows = _vibration_series(omega)
    c_acc, c_gyr = imu.params.accel_vibration_mps2_per_radps2, imu.params.gyro_vibration_radps_per_radps2
    amplitude = c_acc * omega ** 2                         # 4.7 m/s^2: the pusher's at 100 Hz
    assert amplitude > 4.0
    # the first sample (no interval yet) is the point value
    ph0, _, acc, gyr = rows[0]
    np.testing.assert_allclose(acc, amplitude * (math.cos(ph0) * imu.e1[0] + math.sin(ph0) * imu.e2[0]), atol=1e-12)
    np.testing.assert_allclose(gyr, c_gyr * omega ** 2 * (math.cos(ph0) * imu.e1[0] + math.sin(ph0) * imu.e2[0]),
                               atol=1e-15)
    assert np.linalg.norm(acc) == pytest.approx(amplitude)
    # then nothing, to round-off, on either instrument
    assert max(np.abs(r[2]).max() for r in rows[1:]) < 1e-9 * amplitude
    assert max(np.abs(r[3]).max() for r in rows[1:]) < 1e-9 * c_gyr * omega ** 2
    # near it the error is small and fast rather than large and slow: 2 % off one turn per sample
    _, near = _vibration_series(1.02 * omega)
    assert max(np.linalg.norm(r[2]) for r in near[1:]) < 0.02 * 1.02 ** 2 * amplitude


@pytest.mark.parametrize("hz", [0.001, 7.0, 50.0, 150.0])
def test_the_vibration_sample_is_the_mean_over_its_interval(hz):
    """Each sample is the rotating vector at mid-interval scaled by sinc(omega T / 2): the mean over
    the interval, exact for a constant speed; at low speed (the series branch included) that is
    the point value."""
    omega = 2 * math.pi * hz
    imu, rows = _vibration_series(omega, n=120)
    T = 1.0 / imu.params.rate_hz
    k = _sinc(omega * T / 2)
    c = imu.params.accel_vibration_mps2_per_radps2 * omega ** 2
    e1, e2 = imu.e1[0], imu.e2[0]
    for ph0, ph1, acc, _ in rows[1:]:
        assert ph1 - ph0 == pytest.approx(omega * T, rel=1e-9, abs=1e-15)
        mid = 0.5 * (ph0 + ph1)
        np.testing.assert_allclose(acc, c * k * (math.cos(mid) * e1 + math.sin(mid) * e2), rtol=0, atol=1e-12 + 1e-9 * c)
        # the textbook form, (sin phi1 - sin phi0, cos phi0 - cos phi1) / (phi1 - phi0)
        if omega * T > 1e-3:
            mean = ((math.sin(ph1) - math.sin(ph0)) * e1 + (math.cos(ph0) - math.cos(ph1)) * e2) / (ph1 - ph0)
            np.testing.assert_allclose(acc, c * mean, rtol=0, atol=1e-12 + 1e-9 * c)
    amplitude = np.array([np.linalg.norm(r[2]) for r in rows[1:]])
    assert amplitude == pytest.approx(c * abs(k), rel=1e-9)
    if hz >= 50.0:
        assert abs(k) < 0.7                              # attenuated, not the point sample's c omega^2


# ---------------------------------------------------------------------- magnetometer
def test_the_magnetometer_reads_the_rotated_field():
    p = MagnetometerParams(total_intensity_nT=50000.0, declination_deg=10.0, inclination_deg=60.0,
                           noise_sigma_nT=0.0, lsb_nT=0.0)
    mag = Magnetometer(p, seed=0)
    f, d, i = 50000.0, math.radians(10.0), math.radians(60.0)
    level = mag.sample(0.0, LEVEL).field_body_nT
    assert np.allclose(level, [f * math.cos(i) * math.cos(d), f * math.cos(i) * math.sin(d), f * math.sin(i)])
    # heading: level at yaw psi, the body reads F cos I (cos(D - psi), sin(D - psi), tan I)
    for psi_deg in (10.0, 100.0, -135.0):
        psi = math.radians(psi_deg)
        b = mag.sample(0.01, np.array(quat_from_euler(0.0, 0.0, psi))).field_body_nT
        assert np.allclose(b, [f * math.cos(i) * math.cos(d - psi), f * math.cos(i) * math.sin(d - psi),
                               f * math.sin(i)], atol=1e-6)
    assert abs(mag.sample(0.02, np.array(quat_from_euler(0.0, 0.0, d))).field_body_nT[1]) < 1e-6
    # upside down (roll 180 deg): y and z flip
    b = mag.sample(0.03, np.array(quat_from_euler(math.pi, 0.0, 0.0))).field_body_nT
    assert np.allclose(b, level * [1.0, -1.0, -1.0], atol=1e-6)
    # the default field (southern hemisphere): points up, 57 300 nT in total
    b = Magnetometer(dataclasses.replace(MagnetometerParams(), noise_sigma_nT=0.0, lsb_nT=0.0)).sample(0, LEVEL)
    assert b.field_body_nT[2] < 0 and np.linalg.norm(b.field_body_nT) == pytest.approx(57300.0)


def test_magnetometer_hard_iron_soft_iron_and_noise():
    p = MagnetometerParams(noise_sigma_nT=0.0, lsb_nT=0.0, hard_iron_nT=(100.0, -200.0, 300.0),
                           soft_iron=((1.1, 0.0, 0.0), (0.0, 1.0, 0.05), (0.0, 0.05, 0.9)))
    clean = Magnetometer(MagnetometerParams(noise_sigma_nT=0.0, lsb_nT=0.0)).sample(0, LEVEL).field_body_nT
    b = Magnetometer(p).sample(0, LEVEL).field_body_nT
    assert np.allclose(b, np.asarray(p.soft_iron) @ clean + [100.0, -200.0, 300.0])
    mag = Magnetometer(MagnetometerParams(noise_sigma_nT=150.0, lsb_nT=0.0), seed=9)
    reads = np.array([mag.sample(k * 10_000, LEVEL).field_body_nT for k in range(3000)])
    assert np.std(reads, axis=0) == pytest.approx([150.0] * 3, rel=0.07)
    assert np.allclose(reads.mean(axis=0), clean, atol=5 * 150.0 / math.sqrt(3000))


# ---------------------------------------------------------------------- barometer
@pytest.mark.parametrize("altitude_m", [-300.0, 0.0, 584.0, 4000.0, 10999.0, 15000.0])
def test_the_isa_altitude_inverts_the_isa_pressure(altitude_m):
    assert pressure_altitude_m(isa(altitude_m)[2]) == pytest.approx(altitude_m, abs=1e-6)


def test_barometer_noise_sigma_and_altitude():
    p = BarometerParams(noise_sigma_Pa=1.5, drift_sigma_Pa=0.0, lsb_Pa=0.0)
    baro = Barometer(p, seed=3, home_altitude_m=500.0)
    reads = [baro.sample(k * 20_000, -100.0) for k in range(5000)]      # 100 m above a home at 500 m
    pres = np.array([r.pressure_Pa for r in reads])
    assert np.std(pres) == pytest.approx(1.5, rel=0.05)
    assert np.mean(pres) == pytest.approx(isa(600.0)[2], abs=5 * 1.5 / math.sqrt(5000))
    alts = np.array([r.pressure_altitude_m for r in reads])
    assert np.mean(alts) == pytest.approx(600.0, abs=0.02)
    assert 0.1 < np.std(alts) < 0.16                    # 1.5 Pa at ~11.6 Pa/m
    assert reads[0].temperature_K == pytest.approx(isa(600.0)[1], abs=0.006)
    # the day's offset changes the temperature read, not the pressure
    warm = Barometer(p, seed=3, home_altitude_m=500.0, temperature_offset_K=15.0).sample(0, -100.0)
    assert warm.pressure_Pa == reads[0].pressure_Pa
    assert warm.temperature_K == pytest.approx(reads[0].temperature_K + 15.0, abs=0.006)
    # quantised to the LSB
    q = Barometer(BarometerParams(), seed=3).sample(0, 0.0)
    assert q.pressure_Pa == round(q.pressure_Pa)


def test_barometer_drift_is_a_gauss_markov_process():
    p = BarometerParams(noise_sigma_Pa=0.0, drift_sigma_Pa=5.0, drift_time_constant_s=2.0, lsb_Pa=0.0, rate_hz=10.0)
    baro = Barometer(p, seed=8)
    p0 = isa(0.0)[2]
    drift = np.array([baro.sample(k * 100_000, 0.0).pressure_Pa - p0 for k in range(30000)])
    assert np.std(drift) == pytest.approx(5.0, rel=0.08)
    assert _autocorrelation(drift, 20) == pytest.approx(math.exp(-1.0), abs=0.06)


# ---------------------------------------------------------------------- GPS
def test_gps_error_has_its_sigmas_and_its_time_constant():
    p = GpsParams(rate_hz=10.0, latency_s=0.0, time_to_fix_s=0.0, horizontal_sigma_m=1.5, vertical_sigma_m=3.0,
                  time_constant_s=2.0, velocity_sigma_mps=0.1)
    gps = Gps(p, seed=21)
    zero = np.zeros(3)
    reads = [gps.sample(t, zero, zero) for t in _times_us(10.0, 50000)]
    err = np.array([r.position_ned_m for r in reads])
    vel = np.array([r.velocity_ned_mps for r in reads])
    assert np.std(err, axis=0) == pytest.approx([1.5, 1.5, 3.0], rel=0.07)
    for axis in range(3):
        assert _autocorrelation(err[:, axis], 20) == pytest.approx(math.exp(-1.0), abs=0.06), axis
        assert abs(_autocorrelation(vel[:, axis], 1)) < 0.03           # white
    assert np.std(vel, axis=0) == pytest.approx([0.1] * 3, rel=0.05)
    # the DOPs are those of the sigmas: HDOP x UERE is the horizontal accuracy
    r = reads[-1]
    assert r.hdop * p.uere_m == pytest.approx(math.sqrt(2.0) * 1.5) and r.vdop * p.uere_m == pytest.approx(3.0)
    assert r.h_acc_m == pytest.approx(math.sqrt(2.0) * 1.5) and r.v_acc_m == 3.0 and 0.5 < r.hdop < 2.0


@pytest.mark.parametrize("latency_s", [0.1, 0.0375, 0.0])
def test_gps_latency_shifts_the_position_by_exactly_the_delay(latency_s):
    p = GpsParams(rate_hz=5.0, latency_s=latency_s, time_to_fix_s=0.0, horizontal_sigma_m=0.0,
                  vertical_sigma_m=0.0, velocity_sigma_mps=0.0)
    home = (-35.363261, 149.165230, 584.0)
    gps = Gps(p, seed=0, home=home)
    v = np.array([12.0, -3.0, -1.5])
    reads = []
    for k in range(3000):                                  # a 1 kHz loop calls it every step
        t = k * 0.001
        r = gps.poll(k * 1000, v * t, v + 0.5 * t)
        if r is not None:
            reads.append(r)
    assert len(reads) == 15
    earth = FlatEarth(*home)
    for r in reads[2:]:
        ts = r.t_s - latency_s
        assert np.allclose(r.position_ned_m, v * ts, atol=1e-9)
        assert np.allclose(r.velocity_ned_mps, v + 0.5 * ts, atol=1e-9)
        assert np.allclose(earth.to_ned(r.lat_deg, r.lon_deg, r.alt_m), r.position_ned_m, atol=1e-6)
        assert r.alt_m == pytest.approx(584.0 - v[2] * ts)


def test_gps_fix_after_its_cold_start_time():
    gps = Gps(GpsParams(rate_hz=5.0, time_to_fix_s=26.0, satellites=12), seed=1)
    reads = [gps.sample(t, np.zeros(3), np.zeros(3)) for t in _times_us(5.0, 200)]
    before = [r for r in reads if r.t_s < 26.0]
    after = [r for r in reads if r.t_s >= 26.0]
    assert all(r.fix_type == FIX_NONE and math.isnan(r.lat_deg) and np.isnan(r.position_ned_m).all() for r in before)
    assert all(r.fix_type == FIX_3D and math.isfinite(r.lat_deg) and r.satellites_visible == 12 for r in after)
    sats = [r.satellites_visible for r in before]
    assert sats[0] == 0 and sats == sorted(sats) and sats[-1] < 12
    assert len(before) == 130 and len(after) == 70


# ---------------------------------------------------------------------- rates
@pytest.mark.parametrize("make, rate_hz", [
    (lambda: Gps(GpsParams(rate_hz=10.0)), 10.0), (lambda: Gps(GpsParams(rate_hz=7.0)), 7.0),
    (lambda: Imu(ImuParams(rate_hz=400.0)), 400.0), (lambda: Barometer(BarometerParams(rate_hz=50.0)), 50.0),
    (lambda: Magnetometer(MagnetometerParams(rate_hz=75.0)), 75.0),
    (lambda: AirspeedSensor(AirspeedParams(rate_hz=33.0)), 33.0),
])
def test_a_sensor_samples_at_its_rate_whatever_the_rate_of_the_calls(make, rate_hz):
    sensor = make()
    args = {Gps: (np.zeros(3), np.zeros(3)), Imu: (np.zeros(3), np.zeros(3)), Barometer: (0.0,),
            Magnetometer: (LEVEL,), AirspeedSensor: (np.zeros(3),)}[type(sensor)]
    for seconds in (1, 3):
        sensor.reset()
        n = sum(sensor.poll(k, *args) is not None for k in range(0, seconds * 1_000_000, 1000))   # 1 kHz, us
        assert n == round(rate_hz * seconds)
        sensor.reset()
        times = [k * 0.001 for k in range(seconds * 1000)]                                      # float s
        got = [sensor.poll(t, *args) for t in times]
        assert sum(r is not None for r in got) == round(rate_hz * seconds)
    # an irregular, slower caller still gets at most one sample per call, on the due instants
    sensor.reset()
    taken = [t for t in np.cumsum(np.full(500, 0.0037)) if sensor.poll(float(t), *args) is not None]
    expected = 500 if rate_hz * 0.0037 >= 1.0 else math.floor(rate_hz * 0.0037 * 500) + 1   # instants k / rate <= 1.85 s
    assert len(taken) == expected
    assert time_us(5) == 5 and time_us(5.0) == 5_000_000


# ---------------------------------------------------------------------- airspeed
def test_the_pitot_reads_the_airspeed_in_forward_flight():
    quiet = AirspeedParams(noise_sigma_Pa=0.0, lsb_Pa=0.0)
    assert AirspeedSensor(quiet).sample(0, [13.0, 0.0, 1.0]).indicated_airspeed_mps == pytest.approx(13.0)
    # at altitude the indicated airspeed is the equivalent airspeed: TAS sqrt(rho / rho0)
    high = AirspeedSensor(quiet, home_altitude_m=1500.0).sample(0, [20.0, 0.0, 0.0], down_m=-500.0)
    assert high.indicated_airspeed_mps == pytest.approx(20.0 * math.sqrt(isa(2000.0)[0] / RHO0))
    # the component along the probe: a 60 deg sideslip reads half the speed; reversed flow reads 0
    s = AirspeedSensor(quiet)
    assert s.sample(0, [10.0 * math.cos(math.pi / 3), 10.0 * math.sin(math.pi / 3), 0.0]).indicated_airspeed_mps \
        == pytest.approx(5.0)
    back = s.sample(1, [-10.0, 0.0, 0.0])
    assert back.differential_pressure_Pa < 0 and back.indicated_airspeed_mps == 0.0
    # with the default noise: the mean is the airspeed, the scatter dp_sigma / (rho V)
    sensor = AirspeedSensor(AirspeedParams(), seed=4)
    ias = np.array([sensor.sample(k * 20_000, [13.0, 0.0, 0.0]).indicated_airspeed_mps for k in range(2000)])
    assert np.mean(ias) == pytest.approx(13.0, abs=0.02)
    assert np.std(ias) == pytest.approx(math.hypot(1.5, 1.0 / math.sqrt(12)) / (RHO0 * 13.0), rel=0.1)


def test_the_pitot_in_hover_reads_about_zero_never_negative_or_nan():
    sensor = AirspeedSensor(AirspeedParams(noise_sigma_Pa=1.5, lsb_Pa=0.0), seed=6)
    ias = np.array([sensor.sample(k * 20_000, [0.0, 0.0, 0.0]).indicated_airspeed_mps for k in range(4000)])
    assert np.all(np.isfinite(ias)) and np.all(ias >= 0.0)
    assert np.mean(ias == 0.0) == pytest.approx(0.5, abs=0.03)          # half the noise is negative: clamped
    assert 0.5 < np.mean(ias) < 1.5 and np.max(ias) < 4.0            # the square root amplifies 1.5 Pa
    # the tail-sitter hovering (body x up): a horizontal wind is across the probe, a climb along it
    ts = AirspeedSensor(AirspeedParams(noise_sigma_Pa=0.0, lsb_Pa=0.0))
    assert ts.sample(0, [0.0, 5.0, 3.0]).indicated_airspeed_mps == 0.0
    assert ts.sample(1, [2.0, 0.0, 0.0]).indicated_airspeed_mps == pytest.approx(2.0)


# ---------------------------------------------------------------------- seeds
def _suite_series(seed: int, steps: int = 1200):
    suite = SensorSuite(SensorParams(gps=GpsParams(time_to_fix_s=0.5)), seed=seed, rotor_axes_body=[[0, 0, -1]] * 4)
    out = []
    for k in range(steps):
        t = k * 0.001
        r = suite.poll(k * 1000, [0.0, 0.0, -G], [0.01, 0.0, 0.0], np.full(4, 400.0), LEVEL,
                       [t, 0.0, -1.0], [1.0, 0.0, 0.0], [8.0, 0.0, 0.0])
        out.append(tuple(None if x is None else tuple(np.atleast_1d(np.asarray(v, float)).tolist() for v in x)
                         for x in r))
    return suite, out


def test_equal_seeds_give_equal_series_and_reset_replays():
    s1, a = _suite_series(3)
    _, b = _suite_series(3)
    _, c = _suite_series(4)
    assert repr(a) == repr(b)                               # (repr: NaN positions before the GPS fix compare equal)
    assert repr(a) != repr(c)
    kinds = [sum(x[i] is not None for x in a) for i in range(5)]
    assert kinds == [480, 120, 60, 6, 60]                   # IMU 400 Hz, mag 100, baro 50, GPS 5, airspeed 50
    assert any(x[3] is not None and x[3][1][0] == FIX_3D for x in a)
    s1.reset(3)
    again = []
    for k in range(1200):
        t = k * 0.001
        r = s1.poll(k * 1000, [0.0, 0.0, -G], [0.01, 0.0, 0.0], np.full(4, 400.0), LEVEL,
                    [t, 0.0, -1.0], [1.0, 0.0, 0.0], [8.0, 0.0, 0.0])
        again.append(tuple(None if x is None else tuple(np.atleast_1d(np.asarray(v, float)).tolist() for v in x)
                           for x in r))
    assert repr(again) == repr(a)


def test_a_sensor_does_not_keep_or_change_the_callers_arrays():
    imu = Imu(ImuParams(), seed=1)
    f, w, om = np.array([0.0, 0.0, -G]), np.zeros(3), np.full(4, 400.0)
    r1 = imu.sample(0, f, w, om)
    r2 = imu.sample(2500, f, w, om)
    assert np.array_equal(om, np.full(4, 400.0)) and np.array_equal(f, [0.0, 0.0, -G])
    assert not np.shares_memory(r1.accel_mps2, r2.accel_mps2)


# ---------------------------------------------------------------------- the manual
@pytest.mark.parametrize("table, title", [("imu", "IMU"), ("mag", "Magnetometer"), ("baro", "Barometer"),
                                          ("gps", "GPS"), ("airspeed", "Airspeed")])
def test_the_manual_lists_every_key_with_its_default(table, title):
    """docs/sensors.md's table of each sensor has a row per key, with the code's default."""
    import re
    from pathlib import Path
    text = (Path(__file__).resolve().parents[2] / "docs" / "sensors.md").read_text(encoding="utf-8")
    section = re.search(rf"^## {title}\n(.*?)(?=^## |\Z)", text, re.S | re.M).group(1)
    params = getattr(SensorParams(), table)
    rows = {m.group(1): m.group(2).strip() for m in re.finditer(r"^\| `(\w+)` \| ([^|]+) \|", section, re.M)}
    assert sorted(rows) == sorted(f.name for f in dataclasses.fields(params))
    for f in dataclasses.fields(params):
        v = getattr(params, f.name)
        if isinstance(v, tuple) and isinstance(v[0], tuple):
            want = "identity" if np.array_equal(v, np.eye(3)) else None
        elif isinstance(v, tuple):
            want = "[" + ", ".join(f"{x:g}" for x in v) + "]"
        else:
            want = f"{v:g}"
        assert rows[f.name] == want, f"{table}.{f.name}: the manual says {rows[f.name]}, the code {want}"


def test_the_suite_of_a_vehicle_takes_its_table_rotors_and_home():
    from sitl.physics.vehicle import load_vehicle
    v = load_vehicle("hybrid_quadrotor")
    suite = SensorSuite.for_vehicle(v, home=(47.0, 8.0, 450.0), seed=2)
    assert suite.params == SensorParams()                     # the shipped table holds the defaults
    assert suite.imu.n_rotors == 4
    assert np.allclose(suite.imu.e1[:, 0], 0.0) and np.allclose(suite.imu.e2[:, 0], 0.0)   # rotors along body x
    assert suite.baro.home_altitude_m == 450.0 and suite.gps.earth.home == (47.0, 8.0, 450.0)
    r = suite.baro.sample(0, -50.0)
    assert r.pressure_altitude_m == pytest.approx(500.0, abs=1.5)        # noise and drift: ~0.5 m
    plane = SensorSuite.for_vehicle(load_vehicle("hybrid_plane"))
    assert plane.imu.n_rotors == 5 and plane.baro.home_altitude_m == 0.0 and plane.seed == 0
