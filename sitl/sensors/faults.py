"""Sensor faults injected at run time: the state the sensor suite reads every sample.

:class:`SensorFaults` is a plain settable dataclass of scalars; :class:`sitl.sensors.tick.TickSensors`
holds one (``faults``) and applies it to the readings it makes at each controller tick. Whoever
sets it (the autopilot's ``SIM_*`` parameters, over MAVLink or from a campaign's fault schedule;
a test or a script) writes its attributes; the next sample sees them. With every field at its
default (no fault) the readings are those of the models, bit for bit.

Each field is the state of one of ArduPilot SITL's ``SIM_*`` parameters (the name in brackets;
docs/sensors.md has the table with the units and where ours differ):

* **GPS** (``SIM_GPS_DISABLE``): no fix and no satellites (the receiver's error process runs on,
  as with :attr:`sitl.sensors.gps.Gps.enabled` False). **Glitch** (``SIM_GPS_GLITCH_X/Y/Z``): an
  offset added to the reported position, in ArduPilot's units: latitude and longitude in degrees,
  altitude in metres (up); the NED position reported is that of the offset geodetic position.
  **Extra noise** (``SIM_GPS_NOISE``): white noise of this one-sigma (m) added to each NED axis of
  the position (its own random stream, seeded with the suite: the models' streams are unchanged).
* **Magnetometer** (``SIM_MAG1_FAIL``): no new readings (the last one stays, as a compass that
  stopped answering).
* **Airspeed** (``SIM_ARSPD_FAIL``): the sensor reads the differential pressure
  ``SIM_ARSPD_FAILP`` (Pa; 0, a blocked pitot, by default) whatever the flow.
* **IMU**: a bias added to the accelerometer (``SIM_ACC1_BIAS_X/Y/Z``, m/s^2) and to the gyroscope
  (``SIM_GYR1_BIAS_X/Y/Z``, rad/s), body axes, after the model's own errors (not saturated again);
  a stuck accelerometer (``SIM_ACCEL1_FAIL``): its reading frozen at the last one before the fault
  (with the gyroscope's too).
* **Barometer** (``SIM_BARO_DISABLE``): no new readings; frozen (``SIM_BARO_FREEZE``): new readings
  of the pressure and temperature read when the freeze began.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

__all__ = ["SensorFaults", "FaultState"]


@dataclass
class SensorFaults:
    """The faults in force (see the module notes); every field 0 / False: none.

    Attributes
    ----------
    gps_disable : int
        1: the GPS has no fix (``SIM_GPS_DISABLE``).
    gps_glitch_lat_deg, gps_glitch_lon_deg : float
        Offset of the reported latitude and longitude (deg; ``SIM_GPS_GLITCH_X``, ``_Y``).
    gps_glitch_alt_m : float
        Offset of the reported altitude (m, up; ``SIM_GPS_GLITCH_Z``).
    gps_noise_m : float
        Extra white position noise, one sigma per NED axis (m; ``SIM_GPS_NOISE``).
    mag_fail : int
        1: the magnetometer gives no new readings (``SIM_MAG1_FAIL``).
    arspd_fail : int
        1: the airspeed sensor reads ``arspd_fail_pressure_Pa`` (``SIM_ARSPD_FAIL``).
    arspd_fail_pressure_Pa : float
        What a failed airspeed sensor reads (Pa; ``SIM_ARSPD_FAILP``).
    accel_bias_x_mps2, accel_bias_y_mps2, accel_bias_z_mps2 : float
        Accelerometer bias added, body axes (m/s^2; ``SIM_ACC1_BIAS_X/Y/Z``).
    gyro_bias_x_radps, gyro_bias_y_radps, gyro_bias_z_radps : float
        Gyroscope bias added, body axes (rad/s; ``SIM_GYR1_BIAS_X/Y/Z``).
    accel_fail : int
        1: the IMU's readings stuck at the last one before the fault (``SIM_ACCEL1_FAIL``).
    baro_disable : int
        1: the barometer gives no new readings (``SIM_BARO_DISABLE``).
    baro_freeze : int
        1: the barometer reads what it read when the freeze began (``SIM_BARO_FREEZE``).
    """
    gps_disable: int = 0
    gps_glitch_lat_deg: float = 0.0
    gps_glitch_lon_deg: float = 0.0
    gps_glitch_alt_m: float = 0.0
    gps_noise_m: float = 0.0
    mag_fail: int = 0
    arspd_fail: int = 0
    arspd_fail_pressure_Pa: float = 0.0
    accel_bias_x_mps2: float = 0.0
    accel_bias_y_mps2: float = 0.0
    accel_bias_z_mps2: float = 0.0
    gyro_bias_x_radps: float = 0.0
    gyro_bias_y_radps: float = 0.0
    gyro_bias_z_radps: float = 0.0
    accel_fail: int = 0
    baro_disable: int = 0
    baro_freeze: int = 0

    def active(self) -> bool:
        """Any fault set (a field off its default). (Read every tick: a comparison of the instance's
        dictionary with the defaults', a tenth of the cost of a loop over the fields.)"""
        return self.__dict__ != _NO_FAULT

    def clear(self) -> None:
        """Every fault off."""
        for f in fields(self):
            setattr(self, f.name, f.default)

    @classmethod
    def names(cls) -> tuple:
        """The field names, in order."""
        return tuple(f.name for f in fields(cls))


#: the fields of a SensorFaults with no fault set
_NO_FAULT = dict(SensorFaults().__dict__)


class FaultState:
    """What applying the faults remembers between ticks (the frozen readings, the noise stream).

    Parameters
    ----------
    seed : int
        Seed of the extra GPS noise's stream (its own: the models' streams are not touched).
    """

    def __init__(self, seed: int = 0):
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.seed = int(seed)
        self.rng = np.random.default_rng([int(self.seed), 0x5EED])
        self.stuck_imu = None
        self.frozen_baro = None
        self.last_imu = None

    # ------------------------------------------------------------ per sensor
    def imu(self, faults: SensorFaults, reading):
        """The IMU reading with the faults applied (``reading`` is the model's)."""
        if faults.accel_fail:
            if self.stuck_imu is None:
                self.stuck_imu = self.last_imu if self.last_imu is not None else reading
            s = self.stuck_imu
            return reading._replace(accel_mps2=s.accel_mps2.copy(), gyro_radps=s.gyro_radps.copy())
        self.stuck_imu = None
        ba = (faults.accel_bias_x_mps2, faults.accel_bias_y_mps2, faults.accel_bias_z_mps2)
        bg = (faults.gyro_bias_x_radps, faults.gyro_bias_y_radps, faults.gyro_bias_z_radps)
        if any(ba) or any(bg):
            reading = reading._replace(accel_mps2=reading.accel_mps2 + np.array(ba),
                                       gyro_radps=reading.gyro_radps + np.array(bg))
        self.last_imu = reading
        return reading

    def baro(self, faults: SensorFaults, reading):
        """The barometer reading with the faults applied; None: no new reading (disabled)."""
        if faults.baro_disable:
            return None
        if faults.baro_freeze:
            if self.frozen_baro is None:
                self.frozen_baro = reading
            return reading._replace(pressure_Pa=self.frozen_baro.pressure_Pa,
                                    temperature_K=self.frozen_baro.temperature_K)
        self.frozen_baro = None
        return reading

    def gps(self, faults: SensorFaults, reading, earth):
        """The GPS reading with the faults applied (``earth``: the receiver's
        :class:`sitl.geodesy.FlatEarth`, to go from the offset geodetic position back to NED)."""
        if faults.gps_disable:
            nan3 = np.full(3, math.nan)
            return reading._replace(fix_type=1, satellites_visible=0, lat_deg=math.nan, lon_deg=math.nan,
                                    alt_m=math.nan, position_ned_m=nan3, velocity_ned_mps=nan3.copy(),
                                    hdop=99.99, vdop=99.99, h_acc_m=math.inf, v_acc_m=math.inf,
                                    s_acc_mps=math.inf)
        if reading.fix_type < 3:
            return reading
        glitch = faults.gps_glitch_lat_deg or faults.gps_glitch_lon_deg or faults.gps_glitch_alt_m
        if not glitch and faults.gps_noise_m <= 0.0:
            return reading
        lat = reading.lat_deg + faults.gps_glitch_lat_deg
        lon = reading.lon_deg + faults.gps_glitch_lon_deg
        alt = reading.alt_m + faults.gps_glitch_alt_m
        pos = np.array(earth.to_ned(lat, lon, alt), dtype=float)
        if faults.gps_noise_m > 0.0:
            pos = pos + faults.gps_noise_m * self.rng.standard_normal(3)
            lat, lon, alt = earth.to_geodetic(float(pos[0]), float(pos[1]), float(pos[2]))
        return reading._replace(lat_deg=lat, lon_deg=lon, alt_m=alt, position_ned_m=pos)

    @staticmethod
    def airspeed(faults: SensorFaults, reading, indicated):
        """The airspeed reading with the faults applied (``indicated``: dp -> IAS)."""
        if not faults.arspd_fail:
            return reading
        dp = float(faults.arspd_fail_pressure_Pa)
        return reading._replace(differential_pressure_Pa=dp, indicated_airspeed_mps=indicated(dp))
