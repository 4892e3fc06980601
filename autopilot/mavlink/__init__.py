"""The autopilot's MAVLink edge: the only part of ``autopilot/`` that imports pymavlink.

``face`` (links, the tick, the tlog), ``telemetry`` (streams and message builders), ``commands``
(COMMAND_LONG/INT and modes), ``setpoints`` (SET_POSITION_TARGET_*), ``parameters`` (the parameter
protocol), ``mission_protocol`` (mission upload/download), ``persona`` (ArduPilot or PX4 as a
ground station sees them: mode numbers, parameter encoding, standard modes), ``services``
(PROTOCOL_VERSION, PING, TIMESYNC, the standard modes' messages), ``signing`` (MAVLink 2 signatures) and ``trust`` (which packets are
obeyed: signing, the trusted ground stations' system ids).  MAVLink units (PWM, degE7, centidegrees) live here only.
"""
