"""The object the simulation loop hosts: an autopilot core plus its MAVLink face.

``python -m sitl`` builds it as ``EmbeddedAutopilot(vehicle, config)`` (the
default ``--controller autopilot.embedded:EmbeddedAutopilot``).  It is a
:class:`sitl.controller.FlightController` (``rate_hz``, ``update``) and a loop
participant:

* ``start(host)`` opens the face's sockets and tlog with the loop's tick, sim-clock calendar
  and stagger (``host.stagger_ticks``: a fleet's vehicle *i* streams *i* ticks after vehicle 0);
* ``service_io(t_us)`` reads MAVLink input (the loop calls it every tick and
  whenever a socket becomes readable while it waits) within the face's input budget, and
  returns False once this tick's budget is used (the loop then stops watching the sockets
  until the next tick);
* ``update(truth)`` runs the autopilot core;
* ``after_update(t_us, truth, command)`` publishes telemetry;
* ``on_event`` hands simulation events to the core (``simulation_event``: a crash is reported
  by its crash check, once) or else sends them as STATUSTEXT;
* a reboot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) also resets the vehicle through the loop's
  ``reset_vehicle`` (at rest at home), as ArduPilot's SITL restarts its physics;
* ``log_fields()`` gives the truth log its ``mode``/``armed`` columns (and, with the estimator on,
  the estimate's: :data:`autopilot.estimation.onboard.ESTIMATE_LOG_COLUMNS`);
* ``stop()`` closes sockets and the tlog;
* ``log_errors()`` tells the loop of a tlog that stopped on an error (``run.json``).
* ``run_info()`` gives ``run.json`` the face's counters (``mavlink``).

With the option ``estimator`` "on" (``python -m sitl --estimator on``) the host runs the state
estimator (:class:`autopilot.estimation.onboard.OnboardEstimator`) on the truth sample's sensor
readings each tick and hands the core, and the face's telemetry, the estimated sample instead of
the truth; arming waits for the filter (:class:`PreArmGate`).

Who calls whom::

    sitl.loop.SimLoop --update(truth)--> EmbeddedAutopilot --update--> Autopilot (core, no I/O)
         |                                  |  after_update / service_io
         |                                  v
         |                               MavlinkFace --arm/goto/...--> Autopilot
         |                                  |  status() each tick
         +-- vehicle.advance (physics)      +-- UDP sockets, flight.tlog
"""
from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

from autopilot.mavlink.face import MavlinkFace, VehicleInfo
from autopilot.mavlink.signing import read_key_file
from autopilot.mavlink.trust import parse_gcs_sysids

__all__ = ["EmbeddedAutopilot", "PreArmGate", "SimParamGate", "vehicle_info"]


def vehicle_info(vehicle) -> VehicleInfo:
    """The airframe facts the MAVLink face needs, from a :class:`sitl.physics.vehicle.Vehicle`."""
    p = vehicle.params
    rest = float(p.ground.rest_pitch_deg)
    servos = tuple((math.radians(s.min_deg), math.radians(s.max_deg)) for s in p.servos)
    b = p.battery
    return VehicleInfo(name=p.name, tailsitter=abs(rest) > 45.0, n_rotors=vehicle.n_rotors,
                       servo_limits_rad=servos, battery_cells=int(getattr(b, "cells_series", 4)),
                       battery_capacity_Ah=float(getattr(b, "capacity_Ah", 5.0)),
                       battery_min_cell_V=float(getattr(b, "min_cell_V", 3.3)))


def _ideal_sensors(vehicle):
    """The noiseless readings of the vehicle's sensors (its ``[sensors]`` table and environment) that
    the face's raw-sensor messages report when the truth carries no sensor readings (``--sensors ideal``)."""
    from sitl.sensors.tick import IdealSensors
    return IdealSensors.for_vehicle(vehicle)


class _CoreView:
    """The core as the MAVLink face sees it: every attribute read and written through to the core
    (a subclass puts its own methods in front of some of them)."""

    def __init__(self, core):
        object.__setattr__(self, "_core", core)

    def __getattr__(self, name):
        return getattr(self._core, name)

    def __setattr__(self, name, value):
        setattr(self._core, name, value)


class PreArmGate(_CoreView):
    """The core as the MAVLink face sees it, with the estimator's pre-arm check in front of ``arm``.

    Every attribute is the core's; ``arm(force)`` is refused (FAILED, the reason as ArduPilot words
    it, ``"PreArm: GPS 1: Bad fix"``) while ``estimator.prearm_failure()`` gives one. A forced arm
    skips it, as ArduPilot's force skips its pre-arm checks. The core is left as it is: its own
    checks follow.
    """

    def __init__(self, core, estimator):
        super().__init__(core)
        object.__setattr__(self, "_estimator", estimator)

    def arm(self, force: bool = False):
        from autopilot.api import CommandResult
        if not force and not self._core.armed:
            why = self._estimator.prearm_failure()
            if why is not None:
                return CommandResult(False, why)
        return self._core.arm(force)


class SimParamGate(_CoreView):
    """The core as the MAVLink face sees it, with the simulation's SIM_* parameters beside its own.

    ``parameters()`` lists the core's and the SIM_* ones (:class:`autopilot.parameters.SimParameters`,
    which writes them to the sensors' fault state the host handed over); ``set_parameter`` of a
    SIM_* name goes there, checked like every parameter; everything else is the core's.
    """

    def __init__(self, core, sim):
        super().__init__(core)
        object.__setattr__(self, "_sim", sim)

    def parameters(self) -> dict:
        get = getattr(self._core, "parameters", None)        # (a core may have none of its own)
        out = dict(get()) if callable(get) else {}
        out.update(self._sim.parameters())
        return out

    def set_parameter(self, name: str, value):
        from autopilot.api import CommandResult
        from autopilot.parameters import SIM_BY_NAME
        if str(name) in SIM_BY_NAME:
            return self._sim.set_parameter(name, value)
        fn = getattr(self._core, "set_parameter", None)
        if not callable(fn):
            return CommandResult(False, f"unknown parameter {name}", denied=True)
        return fn(name, value)


class EmbeddedAutopilot:
    """An :class:`autopilot.core.Autopilot` (or any object with its contract) behind a :class:`MavlinkFace`.

    Parameters
    ----------
    vehicle : sitl.physics.vehicle.Vehicle
    config : sitl.loop.SitlConfig, optional
        Home, sysid, endpoints, log folder, stream rates (defaults if None); options
        ``signing_key_file`` (a key file, :func:`autopilot.mavlink.signing.read_key_file`) and
        ``gcs_sysids`` (the trusted ground stations, :mod:`autopilot.mavlink.trust`);
        ``estimator`` "on" (fly on the state estimate, see the module notes) or "off" (default).
    autopilot : object, optional
        The core to host; by default ``autopilot.core.Autopilot(vehicle)``.
    """

    def __init__(self, vehicle, config=None, autopilot=None):
        if config is None:
            from sitl.loop import SitlConfig
            config = SitlConfig()
        key_file = config.option("signing_key_file")
        # before the core is built: a bad key file is refused at once, not after a design
        signing_key = None if key_file is None else read_key_file(key_file)
        try:
            gcs_sysids = parse_gcs_sysids(config.option("gcs_sysids"))
        except ValueError as exc:
            raise ValueError(f"--gcs-sysid: {exc}") from None
        if autopilot is None:
            try:
                from autopilot.core import Autopilot
            except ImportError as exc:
                raise RuntimeError("autopilot.core is not available (" + str(exc) + "); host another controller "
                                   "with --controller MODULE:FACTORY") from exc
            autopilot = Autopilot(vehicle, home_ned_m=(0.0, 0.0, 0.0))
        self.vehicle = vehicle
        self.autopilot = autopilot
        self.config = config
        self.rate_hz = float(autopilot.rate_hz)
        est = str(config.option("estimator", "off"))
        if est not in ("on", "off"):
            raise ValueError(f"--estimator: expected on or off, got {est!r}")
        #: the state estimator flown on (None: the core reads the truth)
        self.estimator = None
        #: its failsafes (:mod:`autopilot.estimation.failsafe`; None without the estimator)
        self.estimator_failsafe = None
        #: the SIM_* parameters (None until the host hands over the sensors' faults)
        self.sim_parameters = None
        #: SIM_* values of a parameter file, written when the host hands over the faults
        self.pending_sim_parameters = {}
        face_target = autopilot
        if est == "on":
            from autopilot.estimation.failsafe import EstimatorFailsafe
            from autopilot.estimation.onboard import OnboardEstimator
            self.estimator = OnboardEstimator.for_vehicle(vehicle)
            self.estimator_failsafe = EstimatorFailsafe()
            face_target = PreArmGate(autopilot, self.estimator)
        log_dir = Path(config.log_dir) if config.log_dir is not None else None
        self.face = MavlinkFace(
            face_target, vehicle_info(vehicle), sysid=config.sysid, home=config.home, outs=config.outs,
            listens=config.listens, bind_address=config.bind_address,
            tlog_path=None if log_dir is None else log_dir / "flight.tlog",
            stream_rates_hz=dict(config.stream_rates_hz),
            default_takeoff_alt_m=float(config.option("takeoff_alt_m", 10.0)),
            persona=str(config.option("persona", "ardupilot")), signing_key=signing_key,
            gcs_sysids=gcs_sysids, ideal_sensors=_ideal_sensors(vehicle))
        self.face.estimator = self.estimator
        self._host = None

    #: ``python -m sitl --estimator on`` may host it
    flies_on_estimate = True

    def attach_sensor_faults(self, faults):
        """The host hands over the sensors' fault state (:class:`sitl.sensors.faults.SensorFaults`, or
        any object with its attributes): the SIM_* parameters (docs/sensors.md) appear in the
        parameter list and PARAM_SET writes them to it (dependency injection: the autopilot does not
        import the sensors)."""
        from autopilot.parameters import SimParameters
        self.sim_parameters = SimParameters(faults)
        if not isinstance(self.face.ap, SimParamGate):
            self.face.ap = SimParamGate(self.face.ap, self.sim_parameters)
        for name, value in self.pending_sim_parameters.items():        # from a --params file
            self.sim_parameters.set_parameter(name, value)
        self.pending_sim_parameters = {}

    def load_parameters(self, path) -> list:
        """A parameter file (``python -m sitl --params FILE``; :func:`autopilot.parameters.read_entries`
        reads its formats) for the face's persona: ours and the persona's own names, translated as a
        PARAM_SET is (:meth:`autopilot.mavlink.param_protocol.ParamProtocolMixin.param_file_changes`)
        and applied now, all together or nothing; its SIM_* entries checked now and written to the
        sensors' faults when the host hands them over (the loop's start), as ArduPilot SITL reads SIM_*
        parameters from its defaults file. ValueError ``file:line: why``. Returns the warnings (one
        line summing up the lines skipped: parameters of the persona's autopilot that are not modelled,
        other components'), [] if none."""
        from autopilot import parameters as P
        entries = P.read_entries(path)
        core = self.autopilot
        if callable(getattr(core, "set_parameters", None)) and callable(getattr(core, "parameters", None)):
            changes, sim, warning = self.face.param_file_changes(entries, path)
            if changes:
                res = core.set_parameters(changes)
                if not getattr(res, "accepted", True):
                    raise ValueError(f"{path}: {getattr(res, 'reason', res)}")
            self.pending_sim_parameters = sim
            return [warning] if warning else []
        # a core without the parameter table's API (another --controller's): its own loader, if any
        sim, other = {}, False
        for e in entries:
            if e.name in P.SIM_BY_NAME:
                try:
                    P.check_value(e.name, e.value)
                except P.ParamRefused as exc:
                    raise ValueError(f"{path}:{e.line}: {exc}") from None
                sim[e.name] = e.value
            elif not (e.name in P.BY_NAME and P.BY_NAME[e.name].readonly):
                other = True
        load = getattr(core, "load_parameters", None)
        if other and not callable(load):
            raise ValueError(f"{path}: the autopilot has no parameters (only SIM_* entries can be set)")
        if callable(load):
            load(path, skip_sim=True) if sim else load(path)
        self.pending_sim_parameters = sim
        return []

    @property
    def mavlink_signing(self) -> bool:
        """True while MAVLink packets are signed (the host checks that a key it gave is used)."""
        return self.face.signing

    @property
    def gcs_sysids(self):
        """The system ids obeyed as ground stations (None: all)."""
        return self.face.gcs_sysids

    # ------------------------------------------------------------------ FlightController
    def update(self, truth):
        if self.estimator is not None:
            # the core flies on what the sensors tell the filter, not on the truth
            forward = getattr(self.autopilot, "flies_forward", None)
            est = self.estimator.step(truth, armed=bool(getattr(self.autopilot, "armed", True)),
                                      fly_forward=None if forward is None else forward())
            self.estimator_failsafe.check(float(truth.t_s), self.estimator, self.autopilot)
            return self.autopilot.update(est)
        return self.autopilot.update(truth)

    # ------------------------------------------------------------------ loop participant
    def start(self, host):
        self._host = host
        if callable(getattr(host, "reset_vehicle", None)):
            self.face.plant_reset = host.reset_vehicle
            if self.estimator is not None:
                def reset():          # the vehicle back at rest: the filter aligns again
                    host.reset_vehicle()
                    self.estimator.reset()
                    self.estimator_failsafe.reset()
                self.face.plant_reset = reset
        self._warm_up(host)
        speedup = float(getattr(host, "speedup", 1.0) or 0.0)
        # the input budget is a share of a tick's wall-clock period (as fast as possible: as at real time);
        # a stepped clock (sitl.stepping) reads input between steps only, the face's timers on sim time
        # a fleet's vehicle i (the host's stagger_ticks) sends its streams i ticks after vehicle 0
        self.face.open(tick_us=host.tick_us, clock=host.unix_time_us,
                       tick_wall_s=host.tick_us * 1e-6 / speedup if speedup > 0 else None,
                       stepped=bool(getattr(host, "stepped", False)),
                       stagger_ticks=int(getattr(host, "stagger_ticks", 0) or 0))

    def _warm_up(self, host):
        """Fly one controller step on a copy of the core (armed, taking off), so that its compiled
        kernels are loaded, or on a fresh machine compiled, before the loop's clock starts, not
        at the first take-off of a paced run (seconds of lost real time).  The core itself is untouched
        but for its control-law tables, built now (:meth:`autopilot.core.Autopilot.warm_up`), and the
        estimator's kernels and those of the telemetry's ideal sensor readings are loaded too."""
        import copy
        try:
            ap = copy.deepcopy(self.autopilot)
            truth = host.vehicle.truth(host.t_s, host.x, host.u)
            if ap.arm(force=True).accepted and ap.takeoff(10.0).accepted:
                ap.update(truth)
        except Exception:          # a core that cannot be copied or flown like this just warms up later
            pass
        warm = getattr(self.autopilot, "warm_up", None)      # the core's own tables, built once
        if callable(warm):
            try:
                warm()
            except Exception:      # built at the first flying update instead, as without it
                pass
        if self.estimator is not None:
            self.estimator.warm_up()
        warm = getattr(self.face.ideal_sensors, "warm_up", None)      # the raw-sensor messages' readings
        if callable(warm):
            warm()

    def io_handles(self):
        return self.face.sockets()

    def service_io(self, t_us):
        self.face.receive(t_us)
        return not self.face.input_saturated

    def after_update(self, t_us, truth, command):
        if self._host is not None:
            self.face.load_permille = self._host.load_permille
        if self.estimator is not None and self.estimator.sample is not None:
            truth = self.estimator.sample          # telemetry reports the estimate, as a real autopilot's
        self.face.publish(t_us, truth, command)

    def on_event(self, t_us, text):
        note = getattr(self.autopilot, "simulation_event", None)
        if callable(note) and note(text):
            return                 # the core reports it (a crash: with what it did, at the next update)
        self.face.event(t_us, text)

    def log_fields(self) -> dict:
        st = self.face.status
        out = {"mode": "", "armed": 0} if st is None else {"mode": st.mode.name, "armed": int(bool(st.armed))}
        if self.estimator is not None:
            out.update(self.estimator.log_fields())
        return out

    def stop(self):
        self.face.close()

    def log_errors(self) -> list:
        err = self.face.tlog_error
        return [err] if err else []

    def run_info(self) -> dict:
        """For ``run.json``: the MAVLink face's counters (received, shed, sent)."""
        return {"mavlink": asdict(self.face.stats)}
