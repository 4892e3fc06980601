"""Telemetry: the streams, their rates and the message builders of the MAVLink face.

Telemetry rates
---------------
Every stream's interval is a whole number of controller ticks (10 ms at
100 Hz); requested intervals are rounded to the nearest tick (at least one).
Rates change with ``MAV_CMD_SET_MESSAGE_INTERVAL`` (param2 in us, 0 = default,
-1 = off), ``REQUEST_DATA_STREAM`` (ArduPilot's stream groups) and one-shot
``MAV_CMD_REQUEST_MESSAGE``.  HEARTBEAT is also sent at once on every mode or
arming change, EXTENDED_SYS_STATE on every VTOL or landed-state change.

A fleet's vehicle *i* is staggered (``open(stagger_ticks=i)``): its streams run at the ticks ``k``
with ``k % P == i % P`` (``P`` a stream's period in ticks), so that the vehicles' 1 Hz messages do
not all fall on one tick; a rate a client sets starts at the vehicle's next such tick, and after a
message sent out of turn the next comes at such a tick at least half a period later.  Every rate is
the same; vehicle 0 (and a single vehicle) streams from the first tick, as without a fleet.

Geofence
--------
SYS_STATUS carries ``MAV_SYS_STATUS_GEOFENCE``: present with zones uploaded, FENCE_ENABLE 1 or
FENCE_AUTOENABLE set, enabled while the fence is enforced, healthy unless breached (healthy without
a fence too: MAVProxy reads a missing health bit as a breach).  FENCE_STATUS is streamed at 1 Hz
by the ArduPilot persona while the fence is enforced.  The pre-arm bit is the core's
``prearm_failure()`` (the fence among its checks).
"""
from __future__ import annotations

import math
import struct
from collections import OrderedDict
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.api import Mode, VtolState
from autopilot.mavlink.services import (MSG_ID_AVAILABLE_MODES, MSG_ID_AVAILABLE_MODES_MONITOR, MSG_ID_CURRENT_MODE,
                                        MSG_ID_PROTOCOL_VERSION)
from autopilot.mavlink.wire import (ACCEPTED, DENIED, FAILED, INT32_MAX, UINT16_MAX, UNSUPPORTED, _clamp_int, _finite,
                                    _floats, _packer)

FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255   # 0.1.0 official

# ArduPilot's REQUEST_DATA_STREAM groups
_DS = mavlink

#: name -> (default rate Hz, REQUEST_DATA_STREAM group or None)
STREAMS = OrderedDict([
    ("HEARTBEAT", (1.0, None)),
    ("SYS_STATUS", (1.0, _DS.MAV_DATA_STREAM_EXTENDED_STATUS)),
    ("SYSTEM_TIME", (1.0, _DS.MAV_DATA_STREAM_EXTRA3)),
    ("ATTITUDE", (10.0, _DS.MAV_DATA_STREAM_EXTRA1)),
    ("ATTITUDE_QUATERNION", (5.0, _DS.MAV_DATA_STREAM_EXTRA1)),
    ("GLOBAL_POSITION_INT", (5.0, _DS.MAV_DATA_STREAM_POSITION)),
    ("LOCAL_POSITION_NED", (5.0, _DS.MAV_DATA_STREAM_POSITION)),
    ("GPS_RAW_INT", (2.0, _DS.MAV_DATA_STREAM_EXTENDED_STATUS)),
    # the raw sensors (ArduPilot's RAW_SENSORS group: RAW_IMU, SCALED_IMU2, SCALED_PRESSURE; with one
    # IMU, SCALED_IMU is the first IMU scaled, in the same group), VIBRATION in EXTRA3 as ArduPilot's
    ("RAW_IMU", (2.0, _DS.MAV_DATA_STREAM_RAW_SENSORS)),
    ("SCALED_IMU", (2.0, _DS.MAV_DATA_STREAM_RAW_SENSORS)),
    ("SCALED_PRESSURE", (2.0, _DS.MAV_DATA_STREAM_RAW_SENSORS)),
    ("VIBRATION", (1.0, _DS.MAV_DATA_STREAM_EXTRA3)),
    ("VFR_HUD", (4.0, _DS.MAV_DATA_STREAM_EXTRA2)),
    ("BATTERY_STATUS", (1.0, _DS.MAV_DATA_STREAM_EXTRA3)),
    ("HOME_POSITION", (0.2, None)),
    ("EXTENDED_SYS_STATE", (1.0, _DS.MAV_DATA_STREAM_EXTRA3)),
    ("SERVO_OUTPUT_RAW", (2.0, _DS.MAV_DATA_STREAM_RC_CHANNELS)),
    ("RC_CHANNELS", (4.0, _DS.MAV_DATA_STREAM_RC_CHANNELS)),     # the sticks in force (autopilot.mavlink.manual)
    ("POSITION_TARGET_LOCAL_NED", (2.0, _DS.MAV_DATA_STREAM_EXTENDED_STATUS)),
    ("POSITION_TARGET_GLOBAL_INT", (2.0, _DS.MAV_DATA_STREAM_EXTENDED_STATUS)),
    ("MISSION_CURRENT", (1.0, _DS.MAV_DATA_STREAM_EXTENDED_STATUS)),
    # streamed only by the ArduPilot persona with the fence enabled (as ArduPilot); REQUEST_MESSAGE any time
    ("FENCE_STATUS", (1.0, _DS.MAV_DATA_STREAM_EXTENDED_STATUS)),
    ("AUTOPILOT_VERSION", (0.0, None)),
    # off until a ground station asks (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE): what MAVSDK's and
    # QGroundControl's telemetry views ask for by name; no stream group, so REQUEST_DATA_STREAM
    # (MAVProxy's start-up requests) sends what it sent before
    ("ALTITUDE", (0.0, None)),
    ("ODOMETRY", (0.0, None)),
    ("NAV_CONTROLLER_OUTPUT", (0.0, None)),
    ("WIND", (0.0, None)),
    # MAVLink's wind with its accuracy (PX4's, MAVSDK's ``wind`` telemetry reads it): streamed by the
    # PX4 persona at PX4's 0.5 Hz (``PERSONA_STREAM_RATES``), by the ArduPilot persona when asked
    ("WIND_COV", (0.0, None)),
    # the IMU, magnetometer and barometer in SI units (MAVSDK's ``imu`` telemetry asks for it)
    ("HIGHRES_IMU", (0.0, None)),
    # the state estimator's health, with the estimator on only: ArduPilot's (EXTRA3, as ArduPilot
    # streams it) for the ArduPilot persona, PX4's for the PX4 persona
    ("EKF_STATUS_REPORT", (1.0, _DS.MAV_DATA_STREAM_EXTRA3)),
    ("ESTIMATOR_STATUS", (1.0, None)),
])

#: a persona's default rates (Hz) that differ from ``STREAMS``' (PX4's normal-link WIND_COV rate,
#: PX4-Autopilot's mavlink_main.cpp)
PERSONA_STREAM_RATES = {"px4": {"WIND_COV": 0.5}}

#: the streams sent only with the estimator on, and the persona that streams each (True: PX4)
_ESTIMATOR_STREAMS = {"EKF_STATUS_REPORT": False, "ESTIMATOR_STATUS": True}

_MSG_ID = {name: getattr(mavlink, "MAVLINK_MSG_ID_" + name) for name in STREAMS}

_MSG_NAME = {v: k for k, v in _MSG_ID.items()}

_CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
#: MAVLink messages the face defines itself (pymavlink's ardupilotmega dialect lacks them)
_FACE_MESSAGE_IDS = (MSG_ID_PROTOCOL_VERSION, MSG_ID_AVAILABLE_MODES, MSG_ID_CURRENT_MODE, MSG_ID_AVAILABLE_MODES_MONITOR)
#: with an autopilot that keeps a geofence and rally points (``set_fence``)
_FENCE_CAPABILITIES = mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY

_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_GPS
            | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)

_CONTROL = (mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)

#: a modelled magnetometer or barometer whose last reading is older than this is unhealthy (s)
_SENSOR_STALE_S = 0.5

#: m/s^2 -> milli-g (ArduPilot's RAW_IMU and SCALED_IMU units)
_MG_PER_MPS2 = 1000.0 / 9.80665

#: HIGHRES_IMU's fields_updated bits of the IMU, the magnetometer and the barometer
_HIGHRES_IMU_FIELDS = (mavlink.HIGHRES_IMU_UPDATED_XACC | mavlink.HIGHRES_IMU_UPDATED_YACC
                       | mavlink.HIGHRES_IMU_UPDATED_ZACC | mavlink.HIGHRES_IMU_UPDATED_XGYRO
                       | mavlink.HIGHRES_IMU_UPDATED_YGYRO | mavlink.HIGHRES_IMU_UPDATED_ZGYRO)
_HIGHRES_MAG_FIELDS = (mavlink.HIGHRES_IMU_UPDATED_XMAG | mavlink.HIGHRES_IMU_UPDATED_YMAG
                       | mavlink.HIGHRES_IMU_UPDATED_ZMAG)
_HIGHRES_BARO_FIELDS = (mavlink.HIGHRES_IMU_UPDATED_ABS_PRESSURE | mavlink.HIGHRES_IMU_UPDATED_PRESSURE_ALT
                        | mavlink.HIGHRES_IMU_UPDATED_TEMPERATURE)

#: type_mask of the POSITION_TARGET_* feedback: position only
_TM_POSITION_ONLY = 0b110111111000

_GUIDED_FLAG_MODES = (Mode.GUIDED, Mode.AUTO, Mode.RTL)


def mav_type_for(vehicle_name: str, tailsitter: bool) -> int:
    """HEARTBEAT type of a vehicle.

    The tail-sitter is ``MAV_TYPE_VTOL_TAILSITTER_QUADROTOR`` (20, spelt
    ``MAV_TYPE_VTOL_QUADROTOR`` in pymavlink 2.4); the quadplane is
    ``MAV_TYPE_FIXED_WING`` (1), which is what ArduPlane itself reports for a
    quadplane (``Q_MAV_TYPE`` = 0) and which every client (pymavlink, MAVProxy,
    QGroundControl) names ArduPlane modes for.  ``MAV_TYPE_VTOL_FIXEDROTOR`` (22)
    would describe it better but pymavlink maps no mode names for it.  Both send
    the VTOL state in EXTENDED_SYS_STATE.
    """
    return 20 if tailsitter else mavlink.MAV_TYPE_FIXED_WING


@dataclass(frozen=True)
class VehicleInfo:
    """What the face needs to know about the airframe (built by :mod:`autopilot.embedded`)."""
    name: str
    tailsitter: bool
    n_rotors: int
    servo_limits_rad: tuple = ()          #: (min, max) per servo
    battery_cells: int = 4
    battery_capacity_Ah: float = 5.0
    battery_min_cell_V: float = 3.3
    battery_max_cell_V: float = 4.2

    @property
    def mav_type(self) -> int:
        return mav_type_for(self.name, self.tailsitter)


def _euler(q):
    """Aerospace 3-2-1 Euler angles of a scalar-first quaternion, with the gimbal-lock case handled."""
    w, x, y, z = _floats(q)
    sinp = 2.0 * (w * y - z * x)
    if abs(sinp) >= 1.0 - 1e-12:
        pitch = math.copysign(math.pi / 2, sinp)
        return 0.0, pitch, math.atan2(2.0 * (w * z - x * y), 1.0 - 2.0 * (x * x + z * z))
    return (math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)), math.asin(sinp),
            math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def _hover_view(q):
    """The quaternion of the tail-sitter's hover view: the body frame pitched down 90 deg (q (x) q_y(-90))."""
    w, x, y, z = _floats(q)
    c = math.sqrt(0.5)
    return (c * (w + y), c * (x + z), c * (y - w), c * (z - x))


#: the periodic streams' encoders, by message name (None: pymavlink's own)
_PACK = {n: _packer(getattr(mavlink, f"MAVLink_{n.lower()}_message")) for n in STREAMS}


def _next_in_phase(now: int, period: int, phase: int) -> int:
    """The first tick ``k`` with ``k % period == phase % period`` at least ``period / 2`` ticks after
    ``now`` (a staggered stream's next message after one sent out of turn at ``now``)."""
    k = now + (phase - now) % period
    while 2 * (k - now) < period:
        k += period
    return k


@dataclass
class _Stream:
    name: str
    msg_id: int
    default_ticks: int
    ticks: int = 0          #: 0 = off
    next_tick: int = 0


class TelemetryMixin:
    """The face's telemetry: periodic streams, one-shot messages and their rate commands."""

    # ================================================================== rates (whole ticks)
    def _ticks_for_hz(self, hz: float) -> int:
        if not hz or hz <= 0:
            return 0
        return max(1, int(round(1e6 / hz / self.tick_us)))

    def _ticks_for_interval_us(self, us: float) -> int:
        return max(1, int(round(us / self.tick_us)))

    def _first_tick(self, period: int) -> int:
        """The first message of a stream whose rate a client has just set: now, or staggered (a
        fleet's vehicle) at its own tick of the period from now on."""
        now = self.t_us // self.tick_us
        if not self.stagger_ticks or period <= 0:
            return now
        return now + (self.stagger_ticks - now) % period

    # ================================================================== periodic output
    def publish(self, t_us: int, truth, command=None):
        """Called after every controller update: refresh the status and send the streams that are due."""
        self.t_us = int(t_us)
        self._prev_truth, self.truth, self.command = self.truth, truth, command
        self._snap = self._sens = None
        self._refresh_status()
        self._check_gcs_link()
        self._check_rc_link()
        self._check_setpoint_stream()
        self._hold_sticks()
        self.missions.poll()
        tick = self.t_us // self.tick_us
        if tick >= self._next_due:          # most ticks nothing is due: skip the walk over the streams
            for s in self._streams.values():
                if s.ticks and tick >= s.next_tick:
                    s.next_tick = tick + s.ticks
                    if s.name == "FENCE_STATUS" and not self._fence_streamed():
                        continue
                    if s.name in _ESTIMATOR_STREAMS and (
                            self.estimator is None or _ESTIMATOR_STREAMS[s.name] != self.persona.px4):
                        continue
                    self._send_named(s.name)
            self._next_due = min((s.next_tick for s in self._streams.values() if s.ticks), default=tick + 1)
        if self._pending:
            pending, self._pending = self._pending, []
            for name in pending:
                self._send_named(name)
        self._send_param_lists()
        if self._tlog is not None:
            self._tlog.maybe_flush()

    def _refresh_status(self):
        """Read the autopilot's status; send its messages, and HEARTBEAT/EXTENDED_SYS_STATE on change."""
        try:
            st = self.ap.status()
        except Exception:
            self._internal_error("status()")
            return
        self.status = st
        for item in st.messages or ():
            try:
                sev, text = item
            except (TypeError, ValueError):
                sev, text = mavlink.MAV_SEVERITY_INFO, str(item)
            self.statustext(sev, text)
        self.missions.on_status(st)
        if self.truth is None:
            return
        key = (self.persona.custom_mode(st.mode), bool(st.armed), self._crashed())
        if key != self._last_hb_key:
            self._last_hb_key = key
            self._send_now("HEARTBEAT")
        ext = (int(st.vtol_state), int(st.landed_state))
        if ext != self._last_ext_key:
            self._last_ext_key = ext
            self._send_now("EXTENDED_SYS_STATE")

    def _send_now(self, name: str):
        """Send a stream's message out of turn and restart its period from now.

        Staggered (a fleet's vehicle, ``stagger_ticks`` > 0) the stream keeps its phase instead: the
        next message comes at the vehicle's own tick of the period (``k % P == stagger_ticks % P``),
        at least half a period from now, so that vehicles armed or switched together do not send
        their HEARTBEATs in step from then on."""
        self._send_named(name)
        s = self._streams.get(name)
        if s is not None and s.ticks:
            now = self.t_us // self.tick_us
            if self.stagger_ticks:
                s.next_tick = _next_in_phase(now, s.ticks, self.stagger_ticks)
                self._next_due = min(self._next_due, s.next_tick)
            else:
                s.next_tick = now + s.ticks

    # ------------------------------------------------------------------ snapshot of derived values
    def _snapshot(self):
        if self._snap is None:
            tr = self.truth
            n, e, d = tr.position_ned_m.tolist()
            lat, lon, alt = self.geo.to_geodetic(n, e, d)
            rates = tuple(tr.rates_radps.tolist())
            if self.info.tailsitter and self.status is not None and self.status.vtol_state in (
                    VtolState.MC, VtolState.UNDEFINED):
                # like ArduPilot's tail-sitter VTOL view: hovering nose-up reads level
                roll, pitch, yaw = _euler(_hover_view(tr.quaternion))
                rates = (rates[2], rates[1], -rates[0])
            else:
                roll, pitch, yaw = _euler(tr.quaternion)
            v = tr.velocity_ned_mps.tolist()
            self._snap = dict(lat=lat, lon=lon, alt=alt, rel=-d, roll=roll, pitch=pitch, yaw=yaw, rates=rates,
                              hdg=yaw % (2.0 * math.pi), gs=math.hypot(v[0], v[1]), ms=self.t_us // 1000, v=v)
        return self._snap

    def _send_named(self, name: str, to=None):
        """Send a stream's message now, to every peer or only to ``to`` = (endpoint, address)."""
        if name == "AUTOPILOT_VERSION":
            self._send(self._autopilot_version(), to)
            return
        if self.truth is None or self.status is None:
            if name not in self._pending:
                self._pending.append(name)
            return
        build = getattr(self, "_msg_" + name.lower())
        try:
            msg = build()
        except struct.error:                 # a field out of its type's range (packed by the builder)
            self.stats.tx_encode_errors += 1
            return
        if msg is not None:
            self._send(msg, to)
            if name == "HEARTBEAT" and to is None:
                self._send_current_mode()        # the standard modes' CURRENT_MODE goes with every HEARTBEAT

    # ------------------------------------------------------------------ message builders
    def _base_mode(self) -> int:
        st = self.status
        m = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if st.armed:
            m |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if st.mode in _GUIDED_FLAG_MODES:
            m |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if st.mode == Mode.AUTO:
            m |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        return m

    def _msg_heartbeat(self):
        st = self.status
        if self._crashed():
            state = mavlink.MAV_STATE_EMERGENCY
        else:
            state = mavlink.MAV_STATE_ACTIVE if st.armed else mavlink.MAV_STATE_STANDBY
        return self._enc.heartbeat(self.persona.mav_type(self.info.tailsitter), self.persona.autopilot,
                                   self._base_mode(), self.persona.custom_mode(st.mode), state, 3)

    def _msg_attitude(self):
        s = self._snapshot()
        w = s["rates"]
        return self._enc.attitude(s["ms"], s["roll"], s["pitch"], s["yaw"], w[0], w[1], w[2])

    def _msg_attitude_quaternion(self):
        q, w = self.truth.quaternion.tolist(), self.truth.rates_radps.tolist()
        return self._enc.attitude_quaternion(self._snapshot()["ms"], q[0], q[1], q[2], q[3], w[0], w[1], w[2],
                                             (0.0, 0.0, 0.0, 0.0))

    def _msg_global_position_int(self):
        s = self._snapshot()
        v = s["v"]
        return self._enc.global_position_int(
            s["ms"], _clamp_int(s["lat"] * 1e7, -900000000, 900000000),
            _clamp_int(s["lon"] * 1e7, -1800000000, 1800000000),
            _clamp_int(s["alt"] * 1000, -INT32_MAX, INT32_MAX), _clamp_int(s["rel"] * 1000, -INT32_MAX, INT32_MAX),
            _clamp_int(v[0] * 100, -32767, 32767), _clamp_int(v[1] * 100, -32767, 32767),
            _clamp_int(v[2] * 100, -32767, 32767), _clamp_int(math.degrees(s["hdg"]) * 100, 0, 35999))

    def _msg_local_position_ned(self):
        s, p = self._snapshot(), self.truth.position_ned_m.tolist()
        v = s["v"]
        return self._enc.local_position_ned(s["ms"], p[0], p[1], p[2], v[0], v[1], v[2])

    def _sensor_sample(self):
        """The sensor readings of this tick: the truth's (``--sensors modelled``), else the ideal
        readings of the truth (:class:`sitl.sensors.tick.IdealSensors`)."""
        if self._sens is None:
            sens = getattr(self.truth, "sensors", None)
            self._sens = sens if sens is not None else self.ideal_sensors.sample(self._prev_truth, self.truth)
        return self._sens

    def _imu_temperature_cdegC(self) -> int:
        """The IMU's temperature for RAW_IMU and SCALED_IMU (cdegC): the air's at the vehicle, as the
        barometer reads it (the IMU model has no temperature of its own, nor self-heating); MAVLink's 0
        is "not provided", so 0 degC is sent as 1; 0 without a barometer reading."""
        baro = self._sensor_sample().baro
        if baro is None:
            return 0
        t = _clamp_int((baro.temperature_K - 273.15) * 100.0, -32767, 32767)
        return t if t != 0 else 1

    def _imu_fields(self):
        """Accelerometer (mG), gyroscope (mrad/s), magnetometer (mGauss) as MAVLink's int16 fields."""
        sens = self._sensor_sample()
        out = []
        imu = sens.imu
        if imu is None:
            out += [0] * 6
        else:
            out += [_clamp_int(a * _MG_PER_MPS2, -32767, 32767) for a in imu.accel_mps2.tolist()]
            out += [_clamp_int(w * 1000.0, -32767, 32767) for w in imu.gyro_radps.tolist()]
        mag = sens.mag
        out += [0] * 3 if mag is None else [_clamp_int(b * 0.01, -32767, 32767) for b in mag.field_body_nT.tolist()]
        return out

    def _msg_raw_imu(self):
        """RAW_IMU as ArduPilot sends it: the first IMU in mG, mrad/s and mGauss (not ADC counts), and
        its temperature (cdegC, :meth:`_imu_temperature_cdegC`)."""
        return self._enc.raw_imu(self.t_us, *self._imu_fields(), 0, self._imu_temperature_cdegC())

    def _msg_scaled_imu(self):
        """SCALED_IMU: the IMU in mG, mrad/s and mGauss, body FRD, and its temperature (cdegC)."""
        return self._enc.scaled_imu(self._snapshot()["ms"] % (1 << 32), *self._imu_fields(),
                                    self._imu_temperature_cdegC())

    def _msg_scaled_pressure(self):
        """SCALED_PRESSURE: the barometer (hPa, cdegC) and the pitot's differential pressure (hPa)."""
        sens = self._sensor_sample()
        baro, air = sens.baro, sens.airspeed
        if baro is None:
            p_hpa, temp = 0.0, 0
        else:
            p_hpa, temp = baro.pressure_Pa * 0.01, _clamp_int((baro.temperature_K - 273.15) * 100.0, -32767, 32767)
        diff = 0.0 if air is None else air.differential_pressure_Pa * 0.01
        return self._enc.scaled_pressure(self._snapshot()["ms"] % (1 << 32), p_hpa, diff, temp, 0)

    def _msg_highres_imu(self):
        """HIGHRES_IMU: the IMU (m/s^2, rad/s, body FRD), the magnetometer (gauss), the barometer (hPa,
        its ISA altitude in m, degC) and the pitot (hPa); ``fields_updated`` marks what was read."""
        sens = self._sensor_sample()
        imu, mag, baro, air = sens.imu, sens.mag, sens.baro, sens.airspeed
        v, fields = [0.0] * 13, 0
        if imu is not None:
            v[0:3], v[3:6] = imu.accel_mps2.tolist(), imu.gyro_radps.tolist()
            fields |= _HIGHRES_IMU_FIELDS
        if mag is not None:
            v[6:9] = [b * 1e-5 for b in mag.field_body_nT.tolist()]
            fields |= _HIGHRES_MAG_FIELDS
        if baro is not None:
            v[9], v[11], v[12] = baro.pressure_Pa * 0.01, baro.pressure_altitude_m, baro.temperature_K - 273.15
            fields |= _HIGHRES_BARO_FIELDS
        if air is not None:
            v[10] = air.differential_pressure_Pa * 0.01
            fields |= mavlink.HIGHRES_IMU_UPDATED_DIFF_PRESSURE
        return self._enc.highres_imu(self.t_us, *v, fields, 0)

    def _msg_vibration(self):
        """VIBRATION: the accelerometer's high-frequency content per axis (m/s^2 RMS) and its clipping
        count (one IMU: clipping_1 and _2 zero); zero with ideal sensors."""
        sens = self._sensor_sample()
        vx, vy, vz = sens.vibration_mps2
        return self._enc.vibration(self.t_us, vx, vy, vz, _clamp_int(sens.accel_clipping, 0, 2**32 - 1), 0, 0)

    def _msg_gps_raw_int(self):
        sens = getattr(self.truth, "sensors", None)
        if sens is not None:
            return self._gps_raw_int_modelled(sens.gps)
        s = self._snapshot()
        v = s["v"]
        cog = UINT16_MAX if s["gs"] < 0.2 else _clamp_int(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100, 0, 35999)
        alt_mm = _clamp_int(s["alt"] * 1000, -INT32_MAX, INT32_MAX)
        return self._enc.gps_raw_int(
            self.t_us, mavlink.GPS_FIX_TYPE_3D_FIX, _clamp_int(s["lat"] * 1e7, -900000000, 900000000),
            _clamp_int(s["lon"] * 1e7, -1800000000, 1800000000), alt_mm, 80, 120,
            _clamp_int(s["gs"] * 100, 0, UINT16_MAX - 1), cog, 14, alt_mm, 300, 500, 100, 0, 0)

    def _gps_raw_int_modelled(self, g):
        """GPS_RAW_INT of the GPS model's reading (``--sensors modelled``): its position with its error,
        its fix (1 during the cold start, no position), satellites, DOPs (eph/epv = HDOP/VDOP x 100)
        and accuracies."""
        if g is None:
            return self._enc.gps_raw_int(self.t_us, mavlink.GPS_FIX_TYPE_NO_GPS, 0, 0, 0, UINT16_MAX, UINT16_MAX,
                                         UINT16_MAX, UINT16_MAX, 0, 0, 0, 0, 0, 0, 0)
        t_us = _clamp_int(g.t_s * 1e6, 0, 2**63)
        if g.fix_type < mavlink.GPS_FIX_TYPE_2D_FIX or not math.isfinite(g.lat_deg):
            return self._enc.gps_raw_int(t_us, int(g.fix_type), 0, 0, 0, UINT16_MAX, UINT16_MAX, UINT16_MAX,
                                         UINT16_MAX, _clamp_int(g.satellites_visible, 0, 255), 0, 0, 0, 0, 0, 0)
        vn, ve, _ = g.velocity_ned_mps.tolist()
        gs = math.hypot(vn, ve)
        cog = UINT16_MAX if gs < 0.2 else _clamp_int(math.degrees(math.atan2(ve, vn)) % 360.0 * 100, 0, 35999)
        alt_mm = _clamp_int(g.alt_m * 1000, -INT32_MAX, INT32_MAX)
        return self._enc.gps_raw_int(
            t_us, int(g.fix_type), _clamp_int(g.lat_deg * 1e7, -900000000, 900000000),
            _clamp_int(g.lon_deg * 1e7, -1800000000, 1800000000), alt_mm, _clamp_int(g.hdop * 100, 0, UINT16_MAX - 1),
            _clamp_int(g.vdop * 100, 0, UINT16_MAX - 1), _clamp_int(gs * 100, 0, UINT16_MAX - 1), cog,
            _clamp_int(g.satellites_visible, 0, 255), alt_mm, _clamp_int(g.h_acc_m * 1000, 0, 2**32 - 1),
            _clamp_int(g.v_acc_m * 1000, 0, 2**32 - 1), _clamp_int(g.s_acc_mps * 1000, 0, 2**32 - 1), 0, 0)

    def _throttle_pct(self) -> int:
        cmd, tr = self.command, self.truth
        if cmd is None or self.info.n_rotors == 0 or not tr.battery_V > 0:
            return 0
        duty = [min(1.0, max(0.0, v / tr.battery_V)) for v in _floats(cmd.motor_voltage_V)]
        return _clamp_int(100.0 * sum(duty) / len(duty), 0, 100)

    def _msg_vfr_hud(self):
        s = self._snapshot()
        v = s["v"]
        return self._enc.vfr_hud(float(self.truth.airspeed_mps), s["gs"],
                                 _clamp_int(math.degrees(s["hdg"]), 0, 359), self._throttle_pct(),
                                 s["alt"], -float(v[2]))

    def _battery_fields(self):
        tr = self.truth
        mv = _clamp_int(tr.battery_V * 1000, 0, UINT16_MAX - 1, UINT16_MAX)
        ca = _clamp_int(tr.battery_A * 100, -32767, 32767, -1)
        pct = _clamp_int(tr.battery_soc * 100, 0, 100, -1)
        return mv, ca, pct

    def _msg_sys_status(self):
        st, tr, info = self.status, self.truth, self.info
        mv, ca, pct = self._battery_fields()
        present = _SENSORS | _CONTROL | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        enabled = _SENSORS | (_CONTROL if st.armed else 0) | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        fence = self._fence_status()
        if fence is not None and fence.present:
            present |= mavlink.MAV_SYS_STATUS_GEOFENCE
            if fence.enabled:
                enabled |= mavlink.MAV_SYS_STATUS_GEOFENCE
        health = present | mavlink.MAV_SYS_STATUS_GEOFENCE
        if fence is not None and fence.breached:
            health &= ~mavlink.MAV_SYS_STATUS_GEOFENCE
        if not self._prearm_ok():
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        est = self.estimator
        if est is not None:
            # the estimator's health (ArduPilot's AHRS bit is its EKF's), the GPS's fix
            if not est.ahrs_healthy():
                health &= ~mavlink.MAV_SYS_STATUS_AHRS
            if not est.gps_healthy():
                health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        sens = getattr(tr, "sensors", None)
        if sens is not None:
            # modelled sensors: one that has given no reading for half a second (a SIM_MAG1_FAIL, a
            # SIM_BARO_DISABLE) is unhealthy, as ArduPilot's compass and barometer checks have it
            for r, bit in ((sens.mag, mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG),
                           (sens.baro, mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)):
                if r is None or sens.t_s - r.t_s > _SENSOR_STALE_S:
                    health &= ~bit
        if tr.battery_V < info.battery_min_cell_V * info.battery_cells:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        if self._crashed():
            health &= ~_CONTROL
        load = int(getattr(self, "load_permille", 0) or 0)
        return self._enc.sys_status(present, enabled, health, _clamp_int(load, 0, 1000), mv, ca, pct,
                                    0, 0, self.stats.rx_bad % 65536, 0, 0, 0)

    def _fence_status(self):
        """The autopilot's :class:`autopilot.api.FenceStatus`, or None (an autopilot without a fence)."""
        fn = getattr(self.ap, "fence_status", None)
        if fn is None:
            return None
        try:
            return fn()
        except Exception:
            self._internal_error("fence_status()")
            return None

    def _fence_streamed(self) -> bool:
        """FENCE_STATUS is due by its stream: the ArduPilot persona with the fence enabled."""
        if self.persona.px4:
            return False
        fence = self._fence_status()
        return fence is not None and fence.enabled

    def _msg_fence_status(self):
        fence = self._fence_status()
        if fence is None:
            return self._enc.fence_status(0, 0, mavlink.FENCE_BREACH_NONE, 0, mavlink.FENCE_MITIGATE_NONE)
        return self._enc.fence_status(1 if fence.breached else 0, _clamp_int(fence.breach_count, 0, UINT16_MAX),
                                      int(fence.breach_type), _clamp_int(fence.breach_time_s * 1000.0, 0, 2**32 - 1),
                                      mavlink.FENCE_MITIGATE_NONE)

    def _prearm_ok(self) -> bool:
        """The pre-arm checks the core makes (MAVSDK's ``is_armable``): not crashed and the core's
        ``prearm_failure()`` None (upright, battery above BATT_LOW_PCT, on the ground, inside an
        enabled fence); an autopilot without it: the battery only.  With the estimator on, also the
        filter converged and a GPS 3-D fix."""
        tr = self.truth
        if self.estimator is not None and self.estimator.prearm_failure() is not None:
            return False
        if self._crashed():
            return False
        check = getattr(self.ap, "prearm_failure", None)
        if check is not None:              # the core's own pre-arm checks (the fence among them)
            try:
                return check() is None
            except Exception:
                self._internal_error("prearm_failure()")
                return False
        low = float(getattr(getattr(self.ap, "p", None), "batt_low_pct", 0.0))
        return tr.battery_soc * 100.0 >= low

    def _crashed(self) -> bool:
        """A crash is shown: the autopilot's latch (cleared by a reboot), or for an autopilot that
        keeps none, the simulator's crash flag."""
        if self._core_crash_latch:
            return getattr(self.ap, "crash_reason", None) is not None
        return self.truth is not None and bool(self.truth.crashed)

    def _msg_mission_current(self):
        return self.missions.current_message()

    def _msg_battery_status(self):
        tr, info = self.truth, self.info
        mv, ca, pct = self._battery_fields()
        cells = max(1, int(info.battery_cells))
        cell_mv = _clamp_int(tr.battery_V / cells * 1000, 0, UINT16_MAX - 1, UINT16_MAX)
        volts = [cell_mv if i < min(cells, 10) else UINT16_MAX for i in range(10)]
        ext = [0] * 4
        used_mah = _clamp_int((1.0 - tr.battery_soc) * info.battery_capacity_Ah * 1000, 0, INT32_MAX, -1)
        return self._enc.battery_status(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                        32767, volts, ca, used_mah, -1, pct, 0,
                                        mavlink.MAV_BATTERY_CHARGE_STATE_OK, ext, 0, 0)

    def _msg_home_position(self):
        lat, lon, alt = self.home
        return self._enc.home_position(_clamp_int(lat * 1e7, -900000000, 900000000),
                                       _clamp_int(lon * 1e7, -1800000000, 1800000000),
                                       _clamp_int(alt * 1000, -INT32_MAX, INT32_MAX), 0.0, 0.0, 0.0,
                                       (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, self.t_us)

    def _msg_extended_sys_state(self):
        st = self.status
        return self._enc.extended_sys_state(int(st.vtol_state), int(st.landed_state))

    def _msg_servo_output_raw(self):
        cmd, tr, info = self.command, self.truth, self.info
        pwm = [0] * 16
        if cmd is not None:
            bus = float(tr.battery_V)
            k = 0
            for v in _floats(cmd.motor_voltage_V):
                duty = min(1.0, max(0.0, v / bus)) if bus > 0 and math.isfinite(v) else 0.0
                if k < 16:
                    pwm[k] = int(round(1000 + 1000 * duty))
                k += 1
            for j, d in enumerate(_floats(cmd.servo_rad)):
                lo, hi = info.servo_limits_rad[j] if j < len(info.servo_limits_rad) else (-0.5, 0.5)
                d = d if math.isfinite(d) else 0.0
                frac = d / hi if d >= 0 else -d / lo if lo < 0 else 0.0
                if k < 16:
                    pwm[k] = _clamp_int(1500 + 500 * frac, 1000, 2000)
                k += 1
        return self._enc.servo_output_raw(self.t_us % (1 << 32), 0, *pwm)

    def _msg_system_time(self):
        return self._enc.system_time(self._clock(self.t_us), self._snapshot()["ms"] % (1 << 32))

    def _msg_position_target_local_ned(self):
        tgt = self.status.target_ned_m
        if tgt is None:
            return None
        return self._enc.position_target_local_ned(self._snapshot()["ms"], mavlink.MAV_FRAME_LOCAL_NED,
                                                   _TM_POSITION_ONLY, float(tgt[0]), float(tgt[1]),
                                                   float(tgt[2]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _msg_altitude(self):
        """ALTITUDE: AMSL, local (up, from home) and above the ground, which is flat at home altitude."""
        s = self._snapshot()
        rel = float(s["rel"])
        return self._enc.altitude(self.t_us, float(s["alt"]), float(s["alt"]), rel, rel, rel, rel)

    def _msg_odometry(self):
        """ODOMETRY of the state flown on (the truth, or with the estimator on the estimate): position in LOCAL_NED (from home), attitude body->NED, velocity
        and rates in BODY_FRD; covariances unknown (NaN first element, as the message asks)."""
        tr = self.truth
        p, q = tr.position_ned_m.tolist(), tr.quaternion.tolist()
        vb, w = tr.velocity_body_mps.tolist(), tr.rates_radps.tolist()
        unknown = (math.nan,) + (0.0,) * 20
        return self._enc.odometry(self.t_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                  p[0], p[1], p[2], q, vb[0], vb[1], vb[2], w[0], w[1], w[2], unknown, unknown,
                                  0, mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN, 100)

    def _msg_nav_controller_output(self):
        """NAV_CONTROLLER_OUTPUT: the attitude flown (this autopilot has no separate attitude demand
        to report), the bearing and distance to the target, the altitude error (target above the
        vehicle positive) and the airspeed error; zeros without a target."""
        s, st = self._snapshot(), self.status
        roll, pitch = math.degrees(s["roll"]), math.degrees(s["pitch"])
        tgt = st.target_ned_m
        if tgt is None:
            return self._enc.nav_controller_output(roll, pitch, 0, 0, 0, 0.0, 0.0, 0.0)
        p = self.truth.position_ned_m.tolist()
        dn, de, dd = float(tgt[0]) - p[0], float(tgt[1]) - p[1], float(tgt[2]) - p[2]
        bearing = _clamp_int(math.degrees(math.atan2(de, dn)), -180, 180)
        speed = float(st.commanded_speed_mps)
        aspd_err = speed - float(self.truth.airspeed_mps) if math.isfinite(speed) else 0.0
        return self._enc.nav_controller_output(roll, pitch, bearing, bearing,
                                               _clamp_int(math.hypot(dn, de), 0, UINT16_MAX), -dd, aspd_err, 0.0)

    def _msg_wind(self):
        """ArduPilot's WIND: the direction the wind comes from (deg), its horizontal speed and its
        vertical speed (up positive), from the true wind (the air's velocity, NED), or with the
        estimator on from the estimated wind (its vertical part the vehicle model's,
        :mod:`autopilot.estimation.vertical_wind`)."""
        wn, we, wd = self.truth.wind_ned_mps.tolist()
        return self._enc.wind(math.degrees(math.atan2(-we, -wn)) % 360.0, math.hypot(wn, we), -wd)

    def _msg_wind_cov(self):
        """WIND_COV (PX4's wind): the air's velocity NED (m/s, where it blows to), at the vehicle's
        altitude AMSL. From the true wind: exact (accuracies 0); with the estimator on the estimated
        wind, its horizontal one-sigma accuracy (m/s) and its variability the sum of the north and east
        variances (m^2/s^2, as PX4 fills it); the vertical part the vehicle model's (0 where it is
        not observable; its accuracy unknown)."""
        wn, we, wd = self.truth.wind_ned_mps.tolist()
        alt = float(self._snapshot()["alt"])
        if self.estimator is None:
            return self._enc.wind_cov(self.t_us, wn, we, wd, 0.0, 0.0, alt, 0.0, 0.0)
        sn, se = self.estimator.status().wind_sigma_mps.tolist()
        return self._enc.wind_cov(self.t_us, wn, we, wd, sn * sn + se * se, 0.0, alt, math.hypot(sn, se), math.nan)

    def _ekf_flags(self) -> int:
        """EKF_STATUS_REPORT's / ESTIMATOR_STATUS's flags (the two enums have the same bits) from the filter's state."""
        st = self.estimator.status()
        if not st.aligned:
            # (PX4's ESTIMATOR_STATUS has no such bit: its 1024 is ESTIMATOR_ACCEL_ERROR)
            return 0 if self.persona.px4 else mavlink.EKF_UNINITIALIZED
        flags = mavlink.EKF_ATTITUDE
        if st.position_initialised:
            flags |= mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_VELOCITY_VERT | mavlink.EKF_POS_VERT_ABS
            if st.aiding_position:
                flags |= (mavlink.EKF_POS_HORIZ_REL | mavlink.EKF_POS_HORIZ_ABS
                          | mavlink.EKF_PRED_POS_HORIZ_REL | mavlink.EKF_PRED_POS_HORIZ_ABS)
        else:
            flags |= mavlink.EKF_CONST_POS_MODE     # aligned, no position yet: held at rest, as ArduPilot's
        return flags

    def _msg_ekf_status_report(self):
        """ArduPilot's EKF_STATUS_REPORT: its "variances" are the square roots of the test ratios (as
        ArduPilot's EKF3 reports them: below 0.5 good, above 1 rejected)."""
        if self.estimator is None:
            return None
        st = self.estimator.status()
        r = lambda v: math.sqrt(max(0.0, float(v)))          # noqa: E731
        return self._enc.ekf_status_report(self._ekf_flags(), r(st.velocity_test_ratio), r(st.position_test_ratio),
                                           r(st.height_test_ratio), r(st.mag_test_ratio), 0.0,
                                           r(st.airspeed_test_ratio))

    def _msg_estimator_status(self):
        """PX4's ESTIMATOR_STATUS: the test ratios and the position's one-sigma accuracies (m)."""
        if self.estimator is None:
            return None
        st = self.estimator.status()
        ps = st.position_sigma_m.tolist()
        return self._enc.estimator_status(self.t_us, self._ekf_flags(), float(st.velocity_test_ratio),
                                          float(st.position_test_ratio), float(st.height_test_ratio),
                                          float(st.mag_test_ratio), 0.0, float(st.airspeed_test_ratio),
                                          math.hypot(ps[0], ps[1]), ps[2])

    def _msg_position_target_global_int(self):
        tgt = self.status.target_ned_m
        if tgt is None:
            return None
        lat, lon, alt = self.geo.to_geodetic(float(tgt[0]), float(tgt[1]), float(tgt[2]))
        return self._enc.position_target_global_int(
            self._snapshot()["ms"], mavlink.MAV_FRAME_GLOBAL_INT, _TM_POSITION_ONLY,
            _clamp_int(lat * 1e7, -900000000, 900000000), _clamp_int(lon * 1e7, -1800000000, 1800000000),
            alt, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _autopilot_version(self):
        name = self.info.name.encode()[:8].ljust(8, b"\0")
        caps = _CAPABILITIES | self.persona.param_capability | self._ftp_capability()     # FTP: autopilot.mavlink.ftp
        if hasattr(self.ap, "set_fence"):
            caps |= _FENCE_CAPABILITIES
        return self.mav.autopilot_version_encode(caps, FLIGHT_SW_VERSION, 0, 0, 0, list(name),
                                                 [0] * 8, [0] * 8, 0, 0, 0x5155_4144_0000 + self.sysid)

    def _stream_of_id(self, msg_id):
        if not _finite(msg_id) or float(msg_id) != int(msg_id):
            return None
        return _MSG_NAME.get(int(msg_id))

    def _not_a_message_id(self, v) -> bool:
        """``v`` is no MAVLink message id (not a whole number, or no message has it: neither
        pymavlink's dialect nor the face's own PROTOCOL_VERSION and standard-modes messages): DENIED."""
        if not _finite(v) or float(v) != int(v):
            return True
        return int(v) not in mavlink.mavlink_map and int(v) not in _FACE_MESSAGE_IDS

    def _cmd_set_message_interval(self, p, frame, is_int):
        """A stream's interval (us; 0 default, -1 off).  A MAVLink message that is no stream here is
        FAILED, as ArduPilot answers it (with its STATUSTEXT ``No ap_message for mavlink id (N)``) and
        PX4 (its stream lookup fails); DENIED is kept for values that are invalid (an id no message
        has, an interval that is not finite or below -1, switching HEARTBEAT off)."""
        name = self._stream_of_id(p[0])
        if name is None:
            if self._not_a_message_id(p[0]):
                return DENIED, f"{p[0]} is not a MAVLink message id"
            if not self.persona.px4:
                self.statustext(mavlink.MAV_SEVERITY_INFO, f"No ap_message for mavlink id ({int(p[0])})")
            return FAILED, ""
        us = p[1]
        if not _finite(us):
            return DENIED, "interval must be finite"
        s = self._streams[name]
        if us == -1:
            if name == "HEARTBEAT":
                return DENIED, "HEARTBEAT cannot be switched off"
            s.ticks = 0
        elif us == 0:
            s.ticks = s.default_ticks
            s.next_tick = self._first_tick(s.ticks)
        elif us > 0:
            s.ticks = self._ticks_for_interval_us(us)
            s.next_tick = self._first_tick(s.ticks)
        else:
            return DENIED, "interval must be > 0 us, 0 (default) or -1 (off)"
        self._next_due = 0
        return ACCEPTED, ""

    def _cmd_get_message_interval(self, p, frame, is_int):
        """MESSAGE_INTERVAL after the ACK: a stream's interval (us; -1 off), or 0, "not available",
        for a MAVLink message that is no stream here (as the message's definition says), ACKed
        FAILED by the ArduPilot persona (ArduPilot sends the 0, then FAILED) and ACCEPTED by the PX4
        persona (PX4 answers 0); an id no message has is DENIED."""
        name = self._stream_of_id(p[0])
        result = ACCEPTED
        if name is None:
            if self._not_a_message_id(p[0]):
                return DENIED, f"{p[0]} is not a MAVLink message id"
            msg_id, interval, key = int(p[0]), 0, ("MESSAGE_INTERVAL", int(p[0]))
            if not self.persona.px4:
                result = FAILED
        else:
            s = self._streams[name]
            msg_id, interval, key = s.msg_id, (s.ticks * self.tick_us if s.ticks else -1), ("MESSAGE_INTERVAL", name)
        self._after_ack.append(lambda to=self._rx_from: self._reply_allowed(key) and self._send(
            self.mav.message_interval_encode(msg_id, interval), to))
        return result, ""

    # one-shot answers go to the requester, within the face's reply budget (a repeat in one datagram once)
    def _cmd_request_message(self, p, frame, is_int):
        """One message, sent after the ACK: a stream's, or a one-shot (:meth:`_one_shot`); a message
        id we cannot send is UNSUPPORTED, as the command protocol asks (QGroundControl moves on at once)."""
        if not _finite(p[0]) or float(p[0]) != int(p[0]) or p[0] < 0:
            return DENIED, f"message id {p[0]} is not a message id"
        name = self._stream_of_id(p[0])
        if name is None:
            what = self._one_shot(int(p[0]), p)
            if what is None:
                return UNSUPPORTED, ""
            if isinstance(what, tuple):
                return what
            self._after_ack.append(lambda: self._reply_allowed(int(p[0])) and what())
            return ACCEPTED, ""
        if name.startswith("POSITION_TARGET") and (self.status is None or self.status.target_ned_m is None):
            return FAILED, "no position target to report"
        if name in _ESTIMATOR_STREAMS and self.estimator is None:
            return UNSUPPORTED, ""              # no estimator flown on: nothing to report
        self._after_ack.append(lambda to=self._rx_from: self._reply_allowed(name) and self._send_named(name, to))
        return ACCEPTED, ""

    def _cmd_get_home_position(self, p, frame, is_int):
        self._after_ack.append(lambda: self._send_named("HOME_POSITION"))
        return ACCEPTED, ""

    def _cmd_request_capabilities(self, p, frame, is_int):
        self._after_ack.append(lambda to=self._rx_from: self._reply_allowed("AUTOPILOT_VERSION")
                               and self._send_named("AUTOPILOT_VERSION", to))
        return ACCEPTED, ""

    # ------------------------------------------------------------------ data streams
    def _on_request_data_stream(self, m):
        if not self._for_us(m.target_system, m.target_component):
            return
        group, rate, start = m.req_stream_id, m.req_message_rate, m.start_stop
        for name, (_hz, g) in STREAMS.items():
            if g is None or not (group == mavlink.MAV_DATA_STREAM_ALL or group == g):
                continue
            s = self._streams[name]
            if start and rate > 0:
                s.ticks = self._ticks_for_hz(rate)
                s.next_tick = self._first_tick(s.ticks)
            elif start:
                s.ticks = s.default_ticks
            else:
                s.ticks = 0
        self._next_due = 0
