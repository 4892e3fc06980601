"""The estimator's parameters: a frozen dataclass validated from any mapping (a TOML table, a dict).

Every key is optional; the defaults are the noise figures of the project's default sensors
(``sitl.sensors``: the IMU, magnetometer, barometer, GPS and pitot of ``docs/sensors.md``), so the
filter's model matches what the emulator's sensors do, and ArduPilot's EKF3 gate sizes.
:meth:`EstimatorParams.from_mapping` validates a mapping with :func:`sitl.physics.params.build`: a
malformed value is one :class:`~sitl.physics.params.ParamError` line naming the source, the key
and what was expected (``vehicle.toml: estimator.mag_gate_sigma: expected a value > 0, got -1``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from sitl.physics.params import TomlParams, build, finite, length, nonnegative, positive

__all__ = ["EstimatorParams"]


def _unit3(v):
    err = length(3)(v) or finite(v)
    if err:
        return err
    n = math.sqrt(sum(float(a) * float(a) for a in v))
    return None if abs(n - 1.0) < 1e-3 else "a unit vector (length 1)"


@dataclass(frozen=True)
class EstimatorParams(TomlParams):
    """Error-state Kalman filter parameters (every key optional; units in the names).

    Attributes
    ----------
    gravity_mps2 : float
        Gravity, NED down (m/s^2).
    gyro_noise_density_radps_rthz, accel_noise_density_mps2_rthz : float
        White noise of the gyroscope (rad/s/sqrt(Hz)) and accelerometer (m/s^2/sqrt(Hz)): the
        process noise of attitude and velocity.
    gyro_bias_random_walk_radps2_rthz, accel_bias_random_walk_mps3_rthz : float
        Bias random walks (the bias states' process noise).
    accel_bias_init_sigma_mps2 : float
        Prior of the accelerometer bias at alignment, one sigma (m/s^2).
    wind_init_sigma_mps, wind_random_walk_mps_rts : float
        Prior of each horizontal wind component (m/s) and its random walk (m/s/sqrt(s)).
    baro_offset_random_walk_m_rts : float
        Random walk of the barometer's altitude offset (m/sqrt(s)): ``sigma sqrt(2/tau)``
        of the barometer's drift (5 Pa, 600 s: 0.42 m, 0.024 m/sqrt(s)).
    baro_noise_sigma_m : float
        Barometer altitude noise, one sigma (m): 1.5 Pa of noise and the 1 Pa LSB at 12 Pa/m.
    mag_total_intensity_nT, mag_declination_deg, mag_inclination_deg : float
        The Earth's field expected at home (the magnetometer's ``[sensors.mag]`` defaults).
    mag_noise_sigma_nT : float
        Magnetometer noise per axis, one sigma (nT): 150 nT of noise and the 100 nT LSB.
    airspeed_axis : (3,) float
        The pitot's direction, a unit vector in body axes.
    airspeed_noise_sigma_Pa : float
        Differential-pressure noise, one sigma (Pa): 1.5 Pa and the 1 Pa LSB.
    airspeed_min_mps : float
        Indicated airspeeds below this are not fused (the noise through the square root reads
        1-3 m/s in hover).
    airspeed_max_elevation_deg : float
        Readings are fused only while the pitot's axis is within this angle of the horizontal
        (deg). The filter's wind is horizontal, so the reading tells it the wind only through the
        axis's horizontal part, ``cos(elevation)``, and an unmodelled vertical air speed ``w``
        (turbulence, a climb's error) reads as ``w tan(elevation)`` of horizontal wind: a
        tail-sitter climbing nose-up at 6 m/s, its pitot along the thrust axis, made 15 m/s of
        wind out of 1 m/s within 2 s and dived into the ground on it. ArduPilot fuses airspeed
        in fixed-wing flight only.
    sideslip_noise_sigma_rad : float
        The synthetic sideslip measurement's noise, one sigma (rad): in forward flight (the host's
        :meth:`~autopilot.estimation.eskf.Eskf.set_fly_forward`) the filter fuses "no sideslip",
        as ArduPilot's EKF3 does for planes, which makes the wind across the heading observable
        (one pitot measures only the wind along it).
    sideslip_interval_s : float
        The least time between two sideslip fusions (s).
    sideslip_max_turn_radps : float
        "No sideslip" is fused only while the vehicle turns about the vertical slower than this
        (rad/s): the tail-sitter rolls out of its turns partly by yawing, with 15-30 deg of
        sideslip.
    wind_reset_timeout_s : float
        Flying forward, an airspeed rejected by its gate continuously for this long
        (s) resets the wind to the air flowing along the pitot at its reading's speed (ArduPilot's
        wind alignment to the airspeed): a wind estimate the gate locks out (6 m/s wrong after a
        tail-sitter's take-off in gusts) is otherwise never corrected, and the autopilot flies on
        it.
    sample_pitot_wind : bool
        The estimated sample the autopilot flies on takes its wind along the pitot from the last
        reading (:meth:`~autopilot.estimation.eskf.Eskf.pitot_wind`), where the pitot is fused:
        the airspeed along the nose is then the sensor's, gusts and all, as a real autopilot's
        airspeed is, and the filter's wind (slow: it follows the air through the covariance)
        gives the rest.
    vertical_wind_model : bool
        The sample's vertical wind is the one at which the vehicle's model gives the specific force
        the accelerometer measures (:mod:`autopilot.estimation.vertical_wind`, a synthetic angle of
        attack; only with a vehicle model, :meth:`~autopilot.estimation.onboard.OnboardEstimator.for_vehicle`);
        off, it is 0. The wing-borne LQRs hold the angle of attack through the wind in their
        reference: without the vertical gusts the tail-sitter dived in them.
    vertical_wind_min_sensitivity_per_s : float
        Least change of the specific force per m/s of vertical wind, (m/s^2)/(m/s), at which it is
        solved for (the tail-sitter's wing at 13 m/s: 6-7; hovering about 0); below it, it decays to 0.
    vertical_wind_max_mps : float
        The vertical wind's limit either way (m/s).
    vertical_wind_min_airspeed_mps : float
        Least estimated airspeed (m/s) at which the vertical wind is solved for (the wing lifting);
        slower, it decays to 0.
    gps_latency_s : float
        Age of the GPS's position and velocity (s); the filter predicts the measurement back by it.
    gps_use_reported_accuracy : bool
        Use the receiver's ``h_acc_m``, ``v_acc_m``, ``s_acc_mps`` (else the sigmas below).
    gps_horizontal_sigma_m, gps_vertical_sigma_m, gps_velocity_sigma_mps : float
        GPS noise per axis, one sigma, when the reported accuracy is not used.
    gps_use_height : bool
        Fuse the GPS's down position (it makes the barometer's offset observable).
    gps_position_gate_sigma, gps_velocity_gate_sigma, baro_gate_sigma, mag_gate_sigma, airspeed_gate_sigma : float
        Innovation gates in standard deviations (ArduPilot's ``EK3_*_I_GATE`` / 100): a measurement
        whose test ratio (its NIS over the chi-square value of the gate's probability) exceeds 1 is
        rejected.
    alignment_time_s : float
        Time at rest over which the accelerometer, gyroscope and magnetometer are averaged to align.
    alignment_max_rate_radps : float
        The largest mean body rate, less the turn about the vertical fitted from the field, taken
        as the gyro bias at alignment (rad/s); above it the vehicle is moving (rocked, or settling
        into a wind in the air) and the averaging starts again.
    alignment_max_turn_radps : float
        The fastest turn about the vertical (fitted from the field's heading) the alignment takes
        out of the gyro bias (rad/s); faster, the averaging starts again.
    alignment_max_accel_change_mps2 : float
        The largest difference between the specific force averaged over a quarter of the
        alignment's time and over all of it (m/s^2); above it the vehicle is being accelerated
        (a parked vehicle slid and rocked by gusts) and the averaging starts again: the
        alignment's tilt is the mean specific force's direction, so a mean acceleration ``a`` tilts
        it by ``a / g`` (a tail-sitter slid 1 m/s north within its second of averaging was aligned
        6 deg off, the filter then rejected the GPS's velocity and it crashed on take-off). A
        steady acceleration cannot be told from a tilt by the IMU (only its changes can).
    static_velocity_sigma_mps : float
        Before the first GPS fix the vehicle is taken as at rest: a zero velocity fused with this sigma.
    aiding_timeout_s : float
        Without a GPS position fused for this long, the filter reports that it is not aiding position.
    gps_reset_timeout_s : float
        A GPS position or velocity rejected continuously for this long resets the position and
        velocity to it.
    converged_tilt_sigma_deg, converged_yaw_sigma_deg, converged_velocity_sigma_mps, converged_position_sigma_m : float
        ``converged`` holds when every sigma is below these (and the filter is aligned and aiding).
    """

    TOML_TABLE = "estimator"
    #: plausible range of each key (inclusive)
    BOUNDS = {
        "gravity_mps2": (9.7, 9.9),
        "gyro_noise_density_radps_rthz": (1e-6, 0.1),
        "accel_noise_density_mps2_rthz": (1e-5, 1.0),
        "gyro_bias_random_walk_radps2_rthz": (0.0, 0.01),
        "accel_bias_random_walk_mps3_rthz": (0.0, 1.0),
        "accel_bias_init_sigma_mps2": (1e-4, 5.0),
        "wind_init_sigma_mps": (0.01, 50.0),
        "wind_random_walk_mps_rts": (0.0, 10.0),
        "baro_offset_random_walk_m_rts": (0.0, 10.0),
        "baro_noise_sigma_m": (1e-3, 100.0),
        "mag_total_intensity_nT": (20000.0, 70000.0),
        "mag_declination_deg": (-180.0, 180.0),
        "mag_inclination_deg": (-89.0, 89.0),
        "mag_noise_sigma_nT": (1.0, 10000.0),
        "airspeed_axis": (-1.0, 1.0),
        "airspeed_noise_sigma_Pa": (0.01, 100.0),
        "airspeed_min_mps": (0.0, 50.0),
        "airspeed_max_elevation_deg": (0.0, 90.0),
        "sideslip_noise_sigma_rad": (0.001, 1.0),
        "sideslip_interval_s": (0.0, 10.0),
        "sideslip_max_turn_radps": (0.0, 10.0),
        "wind_reset_timeout_s": (0.01, 600.0),
        "vertical_wind_min_sensitivity_per_s": (0.01, 100.0),
        "vertical_wind_max_mps": (0.1, 30.0),
        "vertical_wind_min_airspeed_mps": (0.0, 50.0),
        "gps_latency_s": (0.0, 2.0),
        "gps_horizontal_sigma_m": (0.01, 100.0),
        "gps_vertical_sigma_m": (0.01, 200.0),
        "gps_velocity_sigma_mps": (0.001, 10.0),
        "gps_position_gate_sigma": (1.0, 100.0),
        "gps_velocity_gate_sigma": (1.0, 100.0),
        "baro_gate_sigma": (1.0, 100.0),
        "mag_gate_sigma": (1.0, 100.0),
        "airspeed_gate_sigma": (1.0, 100.0),
        "alignment_time_s": (0.01, 60.0),
        "alignment_max_rate_radps": (1e-4, 1.0),
        "alignment_max_turn_radps": (1e-4, 10.0),
        "alignment_max_accel_change_mps2": (1e-3, 100.0),
        "static_velocity_sigma_mps": (0.01, 10.0),
        "aiding_timeout_s": (0.1, 60.0),
        "gps_reset_timeout_s": (0.1, 600.0),
        "converged_tilt_sigma_deg": (0.01, 90.0),
        "converged_yaw_sigma_deg": (0.01, 180.0),
        "converged_velocity_sigma_mps": (0.001, 100.0),
        "converged_position_sigma_m": (0.001, 1000.0),
    }

    gravity_mps2: float = field(default=9.80665, metadata={"check": positive})
    # the IMU (sitl.sensors.imu defaults)
    gyro_noise_density_radps_rthz: float = field(default=2.5e-4, metadata={"check": positive})
    accel_noise_density_mps2_rthz: float = field(default=2.0e-3, metadata={"check": positive})
    gyro_bias_random_walk_radps2_rthz: float = field(default=3.0e-5, metadata={"check": nonnegative})
    accel_bias_random_walk_mps3_rthz: float = field(default=4.0e-4, metadata={"check": nonnegative})
    accel_bias_init_sigma_mps2: float = field(default=0.1, metadata={"check": positive})
    # wind and barometer offset states
    wind_init_sigma_mps: float = field(default=3.0, metadata={"check": positive})
    wind_random_walk_mps_rts: float = field(default=0.05, metadata={"check": nonnegative})
    baro_offset_random_walk_m_rts: float = field(default=0.025, metadata={"check": nonnegative})
    # measurements
    baro_noise_sigma_m: float = field(default=0.13, metadata={"check": positive})
    mag_total_intensity_nT: float = field(default=57300.0, metadata={"check": positive})
    mag_declination_deg: float = 12.5
    mag_inclination_deg: float = -66.0
    mag_noise_sigma_nT: float = field(default=155.0, metadata={"check": positive})
    airspeed_axis: tuple[float, float, float] = field(default=(1.0, 0.0, 0.0), metadata={"check": _unit3})
    airspeed_noise_sigma_Pa: float = field(default=1.55, metadata={"check": positive})
    airspeed_min_mps: float = field(default=5.0, metadata={"check": nonnegative})
    airspeed_max_elevation_deg: float = field(default=45.0, metadata={"check": nonnegative})
    sideslip_noise_sigma_rad: float = field(default=0.2, metadata={"check": positive})
    sideslip_interval_s: float = field(default=0.1, metadata={"check": nonnegative})
    sideslip_max_turn_radps: float = field(default=0.1, metadata={"check": nonnegative})
    wind_reset_timeout_s: float = field(default=1.0, metadata={"check": positive})
    gps_latency_s: float = field(default=0.1, metadata={"check": nonnegative})
    gps_use_reported_accuracy: bool = True
    gps_horizontal_sigma_m: float = field(default=1.5, metadata={"check": positive})
    gps_vertical_sigma_m: float = field(default=3.0, metadata={"check": positive})
    gps_velocity_sigma_mps: float = field(default=0.1, metadata={"check": positive})
    gps_use_height: bool = True
    sample_pitot_wind: bool = True
    vertical_wind_model: bool = True
    vertical_wind_min_sensitivity_per_s: float = field(default=2.0, metadata={"check": positive})
    vertical_wind_max_mps: float = field(default=10.0, metadata={"check": positive})
    vertical_wind_min_airspeed_mps: float = field(default=8.0, metadata={"check": nonnegative})
    # gates (standard deviations)
    gps_position_gate_sigma: float = field(default=5.0, metadata={"check": positive})
    gps_velocity_gate_sigma: float = field(default=5.0, metadata={"check": positive})
    baro_gate_sigma: float = field(default=5.0, metadata={"check": positive})
    mag_gate_sigma: float = field(default=3.0, metadata={"check": positive})
    airspeed_gate_sigma: float = field(default=3.0, metadata={"check": positive})
    # modes
    alignment_time_s: float = field(default=1.0, metadata={"check": positive})
    alignment_max_rate_radps: float = field(default=0.035, metadata={"check": positive})
    alignment_max_turn_radps: float = field(default=0.1, metadata={"check": positive})
    alignment_max_accel_change_mps2: float = field(default=0.3, metadata={"check": positive})
    static_velocity_sigma_mps: float = field(default=0.3, metadata={"check": positive})
    aiding_timeout_s: float = field(default=5.0, metadata={"check": positive})
    gps_reset_timeout_s: float = field(default=10.0, metadata={"check": positive})
    converged_tilt_sigma_deg: float = field(default=2.0, metadata={"check": positive})
    converged_yaw_sigma_deg: float = field(default=5.0, metadata={"check": positive})
    converged_velocity_sigma_mps: float = field(default=0.5, metadata={"check": positive})
    converged_position_sigma_m: float = field(default=5.0, metadata={"check": positive})

    @classmethod
    def from_mapping(cls, mapping, source: str = "<mapping>") -> "EstimatorParams":
        """Validate a mapping (an ``[estimator]`` table, a dict) into the parameters.

        Parameters
        ----------
        mapping : Mapping
            Keys of this class; absent keys take their defaults.
        source : str
            Where the mapping came from (a file name), named in the error.

        Raises
        ------
        sitl.physics.params.ParamError
            ``SOURCE: estimator.KEY: expected ..., got ...`` for an unknown key, a wrong type or a
            value out of range.
        """
        data = dict(mapping) if hasattr(mapping, "keys") else mapping
        return build(cls, data, source, cls.TOML_TABLE)
