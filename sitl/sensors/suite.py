"""The whole sensor suite of a vehicle: IMU, magnetometer, barometer, GPS and airspeed, each at its rate.

:class:`SensorSuite` holds one of each model, seeded from one seed (``numpy.random.SeedSequence``
spawns a child seed per sensor, so changing one sensor's parameters leaves the others' noise
unchanged), and :meth:`SensorSuite.poll` hands each the truth it needs at a physics step, returning
the readings that were due.  The loop samples it once per controller tick through
:class:`sitl.sensors.tick.TickSensors` (``python -m sitl --sensors modelled``).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from sitl.geodesy import DEFAULT_HOME
from sitl.sensors.airspeed import AirspeedReading, AirspeedSensor
from sitl.sensors.barometer import Barometer, BarometerReading
from sitl.sensors.gps import Gps, GpsReading
from sitl.sensors.imu import Imu, ImuReading
from sitl.sensors.magnetometer import Magnetometer, MagnetometerReading
from sitl.sensors.params import SensorParams, sensor_params

__all__ = ["SensorSuite", "SensorReadings"]


class SensorReadings(NamedTuple):
    """The readings of one physics step; None for a sensor that had no sample due."""
    imu: ImuReading | None
    mag: MagnetometerReading | None
    baro: BarometerReading | None
    gps: GpsReading | None
    airspeed: AirspeedReading | None


def _child_seeds(seed: int) -> list[int]:
    return [int(s.generate_state(1, np.uint64)[0]) for s in np.random.SeedSequence(int(seed)).spawn(5)]


class SensorSuite:
    """One of each sensor model.

    Parameters
    ----------
    params : SensorParams
    seed : int, optional
        Overrides ``params.seed``.
    home : (lat_deg, lon_deg, alt_m)
        Geodetic position of the NED origin (the GPS's reference; ``alt_m`` is also the
        barometer's and the airspeed sensor's home altitude).
    temperature_offset_K : float
        The day's offset from ISA (K).
    rotor_axes_body : array_like (n_rotors, 3), optional
        The rotors' thrust axes (body axes) for the IMU's vibration.
    """

    def __init__(self, params: SensorParams = SensorParams(), seed: int | None = None, home=DEFAULT_HOME,
                 temperature_offset_K: float = 0.0, rotor_axes_body=None):
        self.params = params
        self.seed = int(params.seed if seed is None else seed)
        s = _child_seeds(self.seed)
        alt = float(home[2])
        self.imu = Imu(params.imu, s[0], rotor_axes_body=rotor_axes_body)
        self.mag = Magnetometer(params.mag, s[1])
        self.baro = Barometer(params.baro, s[2], alt, temperature_offset_K)
        self.gps = Gps(params.gps, s[3], home)
        self.airspeed = AirspeedSensor(params.airspeed, s[4], alt, temperature_offset_K)

    @classmethod
    def for_vehicle(cls, vehicle, home=None, seed: int | None = None) -> "SensorSuite":
        """The suite of a loaded vehicle: its ``[sensors]`` table, its rotors' axes, its environment
        (home altitude ``environment.home_altitude_m`` unless ``home`` gives one)."""
        env = vehicle.params.environment
        if home is None:
            home = (DEFAULT_HOME[0], DEFAULT_HOME[1], env.home_altitude_m)
        axes = [r.axis for r in vehicle.params.rotors]
        return cls(sensor_params(vehicle), seed, home, env.temperature_offset_K, axes)

    @property
    def sensors(self) -> tuple:
        return self.imu, self.mag, self.baro, self.gps, self.airspeed

    def reset(self, seed: int | None = None) -> None:
        """Restart every sensor (from ``seed``'s child seeds; default: the suite's seed)."""
        if seed is not None:
            self.seed = int(seed)
        for sensor, s in zip(self.sensors, _child_seeds(self.seed)):
            sensor.reset(s)

    def poll(self, t, specific_force_body_mps2, rates_body_radps, rotor_speeds_radps, quaternion,
             position_ned_m, velocity_ned_mps, air_velocity_body_mps) -> SensorReadings:
        """Give each sensor the truth at ``t`` (float s or integer us): the readings that were due.

        The GPS records the truth at every call (for its latency), so call this every physics step.
        """
        down = float(position_ned_m[2])
        return SensorReadings(
            self.imu.poll(t, specific_force_body_mps2, rates_body_radps, rotor_speeds_radps),
            self.mag.poll(t, quaternion),
            self.baro.poll(t, down),
            self.gps.poll(t, position_ned_m, velocity_ned_mps),
            self.airspeed.poll(t, air_velocity_body_mps, down),
        )
