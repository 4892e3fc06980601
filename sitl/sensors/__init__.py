"""Sensor models: what an autopilot would measure of the truth (the loop samples them with ``--sensors modelled``).

Modules, one model each (docs/sensors.md is the manual):

* ``sampling``: what every sensor shares: its rate and schedule, the seeded noise, the verbs
  ``reset(seed)``, ``due(t)``, ``sample(t, ...)``, ``poll(t, ...)``;
* ``frames``: NED vectors into body axes, the specific force;
* ``imu``: accelerometer and gyroscope (noise density, bias random walk, turn-on bias, scale
  factor, range, LSB, rotor vibration);
* ``magnetometer``: the Earth's field at home in body axes (hard and soft iron, noise);
* ``barometer``: ISA pressure and temperature (noise, Gauss-Markov drift, LSB), the ISA altitude;
* ``gps``: delayed position and velocity with a Gauss-Markov error, fix, satellites, DOPs;
* ``airspeed``: a pitot's differential pressure along a body axis, indicated airspeed;
* ``params``: the optional ``[sensors]`` table of a vehicle file;
* ``suite``: one of each, seeded from one seed.
* ``tick``: the suite sampled once per controller tick into the truth sample (``TickSensors``), the
  tick-mean IMU, and noiseless readings of the truth (``IdealSensors``);
* ``faults``: faults injected at run time (``SensorFaults``, ArduPilot's SIM_* parameters' state),
  applied by ``TickSensors`` to its readings.

Inputs are truth quantities passed explicitly (SI units, NED world frame, FRD body frame,
scalar-first body-to-NED quaternions), so the models are independent of the loop.
"""
