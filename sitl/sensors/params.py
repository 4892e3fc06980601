"""The ``[sensors]`` table of a vehicle file, validated.

The table is optional, and so is each of its sub-tables (``[sensors.imu]``, ``[sensors.mag]``,
``[sensors.baro]``, ``[sensors.gps]``, ``[sensors.airspeed]``) and each of their keys: what is
absent takes the defaults of :mod:`sitl.sensors.imu`, ``magnetometer``, ``barometer``, ``gps``
and ``airspeed``.  The vehicle file keeps the table as it is (``VehicleParams.sensors``, like
``[autopilot]``, is owned by the package that reads it); :func:`sensor_params` validates it with
:func:`sitl.physics.params.build`, so a malformed value is one line naming the file, the key and
what was expected, e.g. ``hybrid_plane.toml: sensors.gps.rate_hz: expected a value > 0, got -5``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from sitl.physics.params import TomlParams, build, load_toml
from sitl.sensors.airspeed import AirspeedParams
from sitl.sensors.barometer import BarometerParams
from sitl.sensors.gps import GpsParams
from sitl.sensors.imu import ImuParams
from sitl.sensors.magnetometer import MagnetometerParams

__all__ = ["SensorParams", "sensor_params", "sensor_params_from_toml"]


@dataclass(frozen=True)
class SensorParams(TomlParams):
    """Every sensor's parameters, with a seed for the suite (every key optional)."""

    TOML_TABLE = "sensors"
    BOUNDS = {"seed": (0, 2 ** 63 - 1)}

    seed: int = 0
    imu: ImuParams = field(default_factory=ImuParams)
    mag: MagnetometerParams = field(default_factory=MagnetometerParams)
    baro: BarometerParams = field(default_factory=BarometerParams)
    gps: GpsParams = field(default_factory=GpsParams)
    airspeed: AirspeedParams = field(default_factory=AirspeedParams)


def sensor_params(vehicle) -> SensorParams:
    """Validate the ``[sensors]`` table of a loaded vehicle (``sitl.physics.vehicle.Vehicle``; the
    defaults without one); a malformed value raises :class:`sitl.physics.params.ParamError` naming
    the vehicle file and the key."""
    table = vehicle.params.sensors
    return build(SensorParams, {} if table is None else table, vehicle.source, "sensors")


def sensor_params_from_toml(path: str | Path) -> SensorParams:
    """The ``[sensors]`` table of a TOML file (a vehicle file or any other; the defaults without one)."""
    data = load_toml(path)
    return build(SensorParams, data.get("sensors", {}), str(path), "sensors")
