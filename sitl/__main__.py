"""``python -m sitl`` (console script ``hybrid-sitl``): the MAVLink SITL emulator.

Runs a vehicle's physics at a fixed rate, hosts a flight controller (by default
the embedded autopilot with its MAVLink face) and paces it in real time, at a
speed-up factor or as fast as possible.  Ctrl-C (SIGINT) or SIGTERM stops it
cleanly and closes its logs.
"""
from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from datetime import datetime
from pathlib import Path

from sitl import cli
from sitl.geodesy import DEFAULT_HOME, parse_home
from sitl.physics.params import ParamError, main_guard

DEFAULT_CONTROLLER = "autopilot.embedded:EmbeddedAutopilot"
DEFAULT_OUTS = ("udp:127.0.0.1:14550", "udp:127.0.0.1:14540")

EPILOG = """\
examples:
  python -m sitl --vehicle hybrid_quadrotor
      real time; telemetry to 127.0.0.1:14550 and :14540 (e.g. mavproxy.py --master udpin:127.0.0.1:14550,
      QGroundControl, or python gcs_scripts/watch.py --connect udpin:127.0.0.1:14550)
  python -m sitl --vehicle hybrid_plane --speedup 5 --wind 3,0,0 --turbulence light --out udp:127.0.0.1:14560
  python -m sitl --listen udp:127.0.0.1:5760 --out none     # clients connect with udpout:127.0.0.1:5760
  python -m sitl --param body.mass_kg=2.8 --param battery.capacity_Ah=4.0 --duration 60 --speedup 0
  python -m sitl --signing-key-file ~/.mavlink-key --gcs-sysid 255     # signed MAVLink, one ground station
  python -m sitl --clock stepped --control 127.0.0.1:5799    # a test steps the clock: 'advance 2' -> 'ok 2000000'

logs (in --log-dir, default runs/sitl/<date-time>): flight.tlog (every MAVLink packet both ways, 8-byte
big-endian unix-us timestamp + packet, readable by mavutil/mavlogdump.py), truth.csv (true state, mode and
inputs each controller tick), run.json (options and run statistics).
"""


def _home(text):
    try:
        return parse_home(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _speedup(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"speed-up must be a number, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError("speed-up must be >= 0 (0 = as fast as possible)")
    return v


def _sysid(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"sysid must be an integer, got {text!r}") from None
    if not 1 <= v <= 255:
        raise argparse.ArgumentTypeError("sysid must be 1..255")
    return v


#: physics rates the loop runs (Hz): a step of at most 4 ms (the integration is stable there, see
#: README *Integration*) and at least 10 us
PHYSICS_HZ = (250.0, 100_000.0)


def _physics_hz(text):
    """The loop needs a rate > 0 with a whole-microsecond period (its clock counts microseconds)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a physics rate in Hz, got {text!r}") from None
    lo, hi = PHYSICS_HZ
    if not (math.isfinite(v) and lo <= v <= hi):
        raise argparse.ArgumentTypeError(f"expected a physics rate in [{lo:g}, {hi:g}] Hz, got {text!r}")
    period = 1e6 / v
    if abs(period - round(period)) > 1e-9:
        raise argparse.ArgumentTypeError(f"physics rate {v:g} Hz has no whole-microsecond period "
                                         f"({period:.4g} us; e.g. 250, 500, 1000, 2000, 5000 Hz)")
    return v


def _bind(text):
    s = str(text).strip()
    if not s:
        raise argparse.ArgumentTypeError("expected a local address, got an empty string (for all interfaces "
                                         "say 0.0.0.0)")
    return "127.0.0.1" if s == "localhost" else _resolve_host(s)


def _resolve_host(host: str) -> str:
    """The IPv4 address of ``host`` (the sockets are IPv4), resolved once: not per packet."""
    import socket
    try:
        return socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
    except (socket.gaierror, UnicodeError, ValueError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        raise argparse.ArgumentTypeError(f"cannot resolve host {host!r} ({why})") from None


def parse_udp(text: str, default_host: str = "127.0.0.1", resolve: bool = False) -> tuple[str, int]:
    """``udp:HOST:PORT`` / ``HOST:PORT`` / ``udp::PORT`` / ``PORT`` -> (host, port); with
    ``resolve`` a host name becomes its IPv4 address (argparse.ArgumentTypeError if it has none)."""
    s = str(text).strip()
    low = s.lower()
    if low.startswith("udp:"):
        s = s[4:]
    elif low.split(":", 1)[0] in ("tcp", "tcpin", "serial", "udpin", "udpout", "udpbcast"):
        raise argparse.ArgumentTypeError(f"only udp:HOST:PORT endpoints are supported, got {text!r}")
    host, sep, port = s.rpartition(":")
    if not sep:
        host, port = "", s
    host = host.strip("[]")
    host = default_host if host == "" else ("127.0.0.1" if host == "localhost" else host)
    try:
        p = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"endpoint must be udp:HOST:PORT, got {text!r}") from None
    if not 0 < p < 65536:
        raise argparse.ArgumentTypeError(f"port must be 1..65535, got {p}")
    if resolve and host:
        host = _resolve_host(host)
    return host, p


def _keyval(text: str) -> tuple[str, str]:
    key, sep, value = str(text).partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key.strip(), value.strip()


def build_parser() -> argparse.ArgumentParser:
    ap = cli.ArgumentParser(
        prog="python -m sitl",
        description="MAVLink SITL emulator of a hybrid VTOL: fixed-rate physics hosting an autopilot, "
                    "MAVLink 2 over UDP.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    g = ap.add_argument_group("vehicle and world")
    g.add_argument("--vehicle", type=cli.vehicle, default="hybrid_quadrotor", metavar="NAME",
                   help="hybrid_quadrotor (tail-sitter, default), hybrid_plane (quadplane), or a vehicle .toml path")
    g.add_argument("--home", type=_home, default=DEFAULT_HOME, metavar="LAT,LON,ALT",
                   help="geodetic home = local NED origin, degrees and metres AMSL "
                        f"(default {DEFAULT_HOME[0]},{DEFAULT_HOME[1]},{DEFAULT_HOME[2]:g}, ArduPilot's CMAC); "
                        "ALT also sets the air density (environment.home_altitude_m)")
    g.add_argument("--param", type=_keyval, action="append", default=[], metavar="KEY=VALUE",
                   help="override a vehicle-file value by its dotted key (TOML value syntax), e.g. "
                        "body.mass_kg=2.8, rotors[0].spin=-1, ground.crash_speed_mps=4; validated like the file "
                        "(repeatable)")
    g.add_argument("--sensors", choices=("ideal", "modelled"), default="ideal",
                   help="ideal (default): the autopilot and the raw-sensor telemetry see the truth; modelled: the "
                        "sensor models (docs/sensors.md) are sampled every controller tick, their readings go to "
                        "the controller and to RAW_IMU, SCALED_IMU, SCALED_PRESSURE, VIBRATION and GPS_RAW_INT "
                        "(seed: the vehicle file's sensors.seed, default 0; --param sensors.seed=N)")
    g.add_argument("--estimator", choices=("off", "on"), default="off",
                   help="off (default): the autopilot flies on the true state; on: it flies on its state "
                        "estimator's estimate of the modelled sensors (implies --sensors modelled): ATTITUDE, "
                        "GLOBAL_POSITION_INT, LOCAL_POSITION_NED, VFR_HUD and WIND report the estimate, arming waits "
                        "for the filter to converge and a GPS 3-D fix, EKF_STATUS_REPORT / ESTIMATOR_STATUS are "
                        "sent, truth.csv gains the estimate's columns (docs/estimator.md)")
    cli.add_wind_options(ap)

    g = ap.add_argument_group("time")
    g.add_argument("--speedup", type=_speedup, default=1.0, metavar="K",
                   help="1 = real time (default), K > 0 = K times real time, 0 = as fast as possible")
    g.add_argument("--clock", choices=("paced", "stepped"), default="paced",
                   help="paced (default): sim time runs by itself at --speedup; stepped: it advances only when a test "
                        "asks over --control (ticks as fast as possible, MAVLink served between steps; --speedup "
                        "ignored; docs/testing-your-ground-station.md)")
    g.add_argument("--control", default="127.0.0.1:0", metavar="HOST:PORT",
                   help="with --clock stepped: the TCP address of the step control (one line each way: advance S, "
                        "time, truth, stop; default 127.0.0.1:0, a free port, printed at start); the emulator "
                        "stops when the connection closes")
    g.add_argument("--physics-hz", type=_physics_hz, default=1000.0, metavar="HZ",
                   help=f"physics rate (default 1000; {PHYSICS_HZ[0]:g}..{PHYSICS_HZ[1]:g} Hz with a whole-microsecond "
                        "period); the controller rate must divide it")
    g.add_argument("--physics-thread", choices=("auto", "on", "off"), default="auto",
                   help="run the physics on a second core while the loop sends the tick's telemetry and log "
                        "rows (same flight, bit for bit); auto (default): at --speedup 0 without truth.csv "
                        "(--no-truth-log or --no-logs), when a core is free")
    g.add_argument("--duration", type=cli.number(hi=1e7, above=0.0, unit="s"), default=None, metavar="S",
                   help="stop after S seconds of simulated time (default: run until Ctrl-C)")

    g = ap.add_argument_group("MAVLink")
    g.add_argument("--sysid", type=_sysid, default=1, metavar="N", help="MAVLink system id (default 1)")
    g.add_argument("--out", action="append", default=None, metavar="udp:HOST:PORT",
                   help="send telemetry there and answer what comes back (repeatable; default "
                        "udp:127.0.0.1:14550 and udp:127.0.0.1:14540, like PX4 SITL; 'none' for no outputs); "
                        "a host name is resolved once, at start")
    g.add_argument("--listen", action="append", default=[], metavar="udp:HOST:PORT",
                   help="also bind this address and answer whoever talks to it (repeatable); a missing HOST "
                        "means the --bind address")
    g.add_argument("--bind", type=_bind, default="127.0.0.1", metavar="ADDR",
                   help="local address of the sockets (default 127.0.0.1: loopback only; 0.0.0.0 for all "
                        "interfaces, with a warning)")
    g.add_argument("--rate", type=_keyval, action="append", default=[], metavar="MSG=HZ",
                   help="default rate of a telemetry stream, e.g. ATTITUDE=50 (0 = off; repeatable)")
    g.add_argument("--takeoff-alt", type=cli.number(1.0, 500.0, unit="m"), default=10.0, metavar="M",
                   help="take-off altitude used when NAV_TAKEOFF gives none (NaN), m above home (default 10; "
                        "1..500, the range of TKOFF_ALT)")
    g.add_argument("--persona", choices=("ardupilot", "px4"), default="ardupilot",
                   help="mode numbering shown to ground stations: ardupilot (ArduPlane modes; pymavlink, MAVProxy, "
                        "QGC) or px4 (PX4 modes; MAVSDK) (default ardupilot)")
    g.add_argument("--signing-key-file", default=None, metavar="PATH",
                   help="MAVLink 2 signing: PATH holds the 32-byte secret key as 64 hexadecimal characters "
                        "(MAVProxy's 'signing setup PASSPHRASE' key is sha256(PASSPHRASE)); packets sent are signed, "
                        "unsigned or badly signed ones refused (RADIO_STATUS excepted). Read at start, never written; "
                        "a SETUP_SIGNING may change the key until the emulator stops (default: no key)")
    g.add_argument("--gcs-sysid", default=None, metavar="IDS",
                   help="the ground stations' system ids, e.g. 255,250 or 250-255: commands, mode changes, "
                        "setpoints, parameter sets and mission uploads from others are refused and only their "
                        "HEARTBEATs feed the GCS failsafe (default: every sender is obeyed)")
    g.add_argument("--params", type=cli.input_file, default=None, metavar="FILE",
                   help="load autopilot parameters at start: ours and the persona's own names (PX4's with "
                        "--persona px4), as NAME VALUE or NAME,VALUE lines (MAVProxy, ArduPilot .parm, e.g. "
                        "WPNAV_SPEED 10) or QGroundControl's .params lines; all or nothing. They can also be read "
                        "and set over MAVLink (PARAM_* messages)")

    g = ap.add_argument_group("fleet (several vehicles in one process: docs/emulator.md, Fleets)")
    g.add_argument("--count", type=cli.number(1, 255, integer=True), default=None, metavar="N",
                   help="run N vehicles: vehicle i (0-based) has system id --sysid + i, home --home moved "
                        "i * --fleet-spacing m east, and the ports of vehicle 0 (--out, --listen, default 14550 "
                        "and 14540) + --port-stride * i; vehicle 0 is the vehicle of a run without --count")
    g.add_argument("--fleet", type=cli.input_file, default=None, metavar="FILE.toml",
                   help="run the vehicles of a fleet file ([[vehicle]] tables: vehicle, sysid, home or offset_m, "
                        "out, listen, persona, params, param; each optional, defaulting as --count does)")
    g.add_argument("--fleet-spacing", type=cli.number(0.0, 10_000.0, unit="m"), default=None, metavar="M",
                   help="distance between the homes of the vehicles, east (default 10 m)")
    g.add_argument("--port-stride", type=cli.number(1, 1000, integer=True), default=None, metavar="K",
                   help="vehicle i's ports are vehicle 0's + K * i (default 20: the default ports are 10 apart)")

    g = ap.add_argument_group("controller and logs")
    g.add_argument("--controller", default=DEFAULT_CONTROLLER, metavar="MODULE:FACTORY",
                   help=f"what flies the vehicle: FACTORY(vehicle, config) is called (default {DEFAULT_CONTROLLER}); "
                        "FACTORY is a class with an update method or a function marked "
                        "@sitl.controller.controller_factory")
    g.add_argument("--log-dir", type=cli.output_dir, default=None, metavar="DIR",
                   help="folder for flight.tlog, truth.csv, run.json (default runs/sitl/<date-time>)")
    g.add_argument("--no-logs", action="store_true", help="write no logs")
    g.add_argument("--no-truth-log", action="store_true",
                   help="write flight.tlog and run.json but no truth.csv (the fastest logged run at --speedup 0: "
                        "the truth-log writer process would take the core the physics thread uses)")
    g.add_argument("--truth-every", type=cli.number(1, 1_000_000, integer=True), default=1, metavar="N",
                   help="one truth.csv row every N controller ticks (default 1)")
    g.add_argument("--quiet", action="store_true", help="print only errors")
    return ap


# ---------------------------------------------------------------------- vehicle with overrides
def _parse_key(key: str) -> list:
    tokens = []
    for part in key.replace("]", "").split("."):
        name, *idx = part.split("[")
        if name:
            tokens.append(int(name) if name.isdigit() else name)
        for i in idx:
            if not i.isdigit():
                raise ValueError(key)
            tokens.append(int(i))
    if not tokens or isinstance(tokens[0], int):
        raise ValueError(key)
    return tokens


def _parse_value(text: str):
    import tomllib
    try:
        return tomllib.loads("v = " + text)["v"]
    except tomllib.TOMLDecodeError:
        return text            # a bare word: a string


def apply_overrides(data: dict, overrides, source: str) -> dict:
    """Set dotted keys (``a.b[2].c``) in a parsed vehicle file; :class:`ParamError` on a bad path."""
    for key, text in overrides:
        try:
            tokens = _parse_key(key)
        except ValueError:
            raise ParamError(source, key, "a dotted key such as body.mass_kg or rotors[0].spin") from None
        cur = data
        for i, tok in enumerate(tokens[:-1]):
            nxt = tokens[i + 1]
            if isinstance(tok, int):
                if not isinstance(cur, list) or not 0 <= tok < len(cur):
                    raise ParamError(source, key, f"an index below {len(cur) if isinstance(cur, list) else 0}")
                cur = cur[tok]
            else:
                if not isinstance(cur, dict):
                    raise ParamError(source, key, "a table key")
                if tok not in cur:
                    cur[tok] = [] if isinstance(nxt, int) else {}
                cur = cur[tok]
        last = tokens[-1]
        try:
            value = _parse_value(text)
        except RecursionError:
            raise ParamError(source, key, "a TOML value nested less deeply") from None
        if isinstance(last, int):
            if not isinstance(cur, list) or not 0 <= last < len(cur):
                raise ParamError(source, key, "an existing list element")
            cur[last] = value
        else:
            if not isinstance(cur, dict):
                raise ParamError(source, key, "a table key")
            cur[last] = value
    return data


def load_vehicle_with(name: str, overrides, home_alt_m: float | None, wind):
    """Load a vehicle file, apply ``--param`` overrides and the home altitude, validate, build."""
    from sitl.physics.params import build, load_toml, resolve_vehicle
    from sitl.physics.vehicle import Vehicle, VehicleParams
    path = resolve_vehicle(name)
    data = load_toml(path)
    keys = {k for k, _ in overrides}
    ov = list(overrides)
    if home_alt_m is not None and "environment.home_altitude_m" not in keys:
        ov.insert(0, ("environment.home_altitude_m", repr(float(home_alt_m))))
    source = f"{path} (with --param/--home)" if ov else str(path)
    apply_overrides(data, ov, source)
    params = build(VehicleParams, data, source)
    return Vehicle(params, str(path), wind)


def build_wind(args, duration_s: float):
    """The wind of the options (:func:`sitl.cli.wind_from_args`)."""
    return cli.wind_from_args(args, duration_s)


def _check_controller_options(args, controller, params_file) -> str | None:
    """What is wrong with the options the controller must act on (None: nothing); loads ``params_file``."""
    # a security option the controller does not act on must not pass unnoticed
    if args.signing_key_file is not None and not getattr(controller, "mavlink_signing", False):
        return f"--signing-key-file: the controller {args.controller} does not sign MAVLink"
    if args.gcs_sysid is not None and getattr(controller, "gcs_sysids", None) is None:
        return f"--gcs-sysid: the controller {args.controller} does not filter ground stations"
    if getattr(args, "estimator", "off") == "on" and not getattr(controller, "flies_on_estimate", False):
        return f"--estimator on: the controller {args.controller} has no state estimator"
    if params_file is not None:
        # the controller's own loader (the embedded autopilot's also takes the SIM_* entries), else its core's
        load = getattr(controller, "load_parameters", None)
        if not callable(load):
            load = getattr(getattr(controller, "autopilot", controller), "load_parameters", None)
        if not callable(load):
            return f"--params: the controller {args.controller} has no parameters"
        try:
            warnings = load(params_file)
        except (ValueError, OSError) as exc:
            return f"--params: {exc}"
        for w in warnings if isinstance(warnings, (list, tuple)) else ():
            print(f"warning: --params: {w}", file=sys.stderr, flush=True)
    return None


# ---------------------------------------------------------------------- main
def _build_loop(args, factory, vehicle, rates, *, name: str, home, sysid: int, outs, listens, persona: str,
                params_file, log_dir, physics_thread, clock: str = "paced", sensor_seed_offset: int = 0):
    """One vehicle's controller and loop (the single run's and each fleet vehicle's): ``(controller,
    loop)``, or the one-line reason they could not be built (a str)."""
    from sitl.loop import SimLoop, SitlConfig, check_controller
    options = [("takeoff_alt_m", args.takeoff_alt), ("persona", persona),
               ("estimator", getattr(args, "estimator", "off"))]
    if args.signing_key_file is not None:
        options.append(("signing_key_file", args.signing_key_file))
    if args.gcs_sysid is not None:
        options.append(("gcs_sysids", args.gcs_sysid))
    config = SitlConfig(vehicle=name, home=tuple(home), sysid=sysid, outs=tuple(outs), listens=tuple(listens),
                        bind_address=args.bind, log_dir=log_dir, stream_rates_hz=tuple(rates),
                        options=tuple(options))
    try:
        controller = check_controller(factory(vehicle, config))
    except (ValueError, OSError, RuntimeError) as exc:
        return str(exc)
    problem = _check_controller_options(args, controller, params_file)
    if problem:
        return problem
    try:
        loop = SimLoop(vehicle, controller, physics_hz=args.physics_hz, speedup=args.speedup, config=config,
                       truth_csv=None if log_dir is None or args.no_truth_log else log_dir / "truth.csv",
                       truth_every=args.truth_every, physics_thread=physics_thread, clock=clock)
    except ValueError as exc:
        return str(exc)
    # (--estimator on implies the modelled sensors: run() sets args.sensors so, the kit's in-process
    # build calls this directly)
    if getattr(args, "sensors", "ideal") == "modelled" or getattr(args, "estimator", "off") == "on":
        from sitl.sensors.tick import TickSensors
        from sitl.sensors.params import sensor_params
        try:
            seed = sensor_params(vehicle).seed + int(sensor_seed_offset)
        except ParamError as exc:
            return str(exc)
        loop.sensors = TickSensors.for_vehicle(vehicle, loop.tick_us / 1_000_000, home=tuple(home), seed=seed)
    pending = getattr(controller, "pending_sim_parameters", None)
    if pending and loop.sensors is None:
        return (f"--params: {', '.join(sorted(pending))}: the simulation's fault parameters need the modelled "
                f"sensors (--sensors modelled or --estimator on)")
    return controller, loop


def _claim_sysid(sysid: int, description: str, advice: str):
    """Claim ``sysid`` for this process (:func:`sitl.instance.claim_sysid`), warning on stderr, with
    ``advice``, when another running emulator holds it; the claim (or None)."""
    from sitl.instance import claim_sysid
    claim, holder = claim_sysid(sysid, description)
    if holder is not None:
        print(f"warning: another emulator runs as system id {sysid} on this machine ({holder}); ground "
              f"stations will see two vehicles with one id and both obey them: stop it, or {advice}",
              file=sys.stderr, flush=True)
    return claim


def run(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.estimator == "on":
        args.sensors = "modelled"            # the estimator needs the sensor models' readings
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    t_start = time.perf_counter()
    outs, listens = [], []
    for option, texts, into in (("--out", args.out or DEFAULT_OUTS, outs), ("--listen", args.listen, listens)):
        for o in texts:
            if option == "--out" and o.strip().lower() == "none":
                continue
            try:
                into.append(parse_udp(o, resolve=True) if option == "--out" else parse_udp(o, args.bind))
            except argparse.ArgumentTypeError as exc:
                raise cli.InputError(f"{option} {o}: {exc}") from None     # one line (main_guard)
    if args.bind == "0.0.0.0":
        print("warning: --bind 0.0.0.0: the MAVLink sockets accept packets from any interface (other machines "
              "can command the vehicle)", file=sys.stderr)
    elif args.bind.startswith("127."):
        for h, p in outs:
            if not h.startswith("127."):
                print(f"warning: --out udp:{h}:{p} is not on loopback but the sockets are bound to {args.bind}; "
                      "use --bind 0.0.0.0 (or an interface address) to reach it", file=sys.stderr)
    rates = []
    for name, hz in args.rate:
        try:
            v = float(hz)
        except ValueError:
            print(f"error: --rate {name}={hz}: rate must be a number", file=sys.stderr)
            return 2
        if not math.isfinite(v) or v < 0 or v > 1000.0:
            print(f"error: --rate {name}={hz}: rate must be in [0, 1000] Hz", file=sys.stderr)
            return 2
        rates.append((name.upper(), v))

    from sitl._jit import kernel_cache_is_warm
    if not kernel_cache_is_warm():
        say("hybrid-sitl: first start of this version: compiling the physics and control kernels (about a "
            "minute; cached, later starts take seconds) ...")
    progress = _StartProgress(say)
    _PROGRESS.append(progress)
    from sitl.loop import load_factory, write_run_info

    # the controller named before anything is built or written (a bad one fails in a second)
    try:
        factory = load_factory(args.controller)
    except (ImportError, ValueError) as exc:
        print(f"error: --controller {args.controller}: {exc}", file=sys.stderr)
        return 2
    if args.count is not None or args.fleet is not None:
        if args.clock == "stepped":
            raise cli.InputError("--clock stepped: one vehicle per emulator (a fleet's vehicles keep real time "
                                 "together); start one stepped emulator per vehicle")
        return _run_fleet(args, argv, factory, outs, listens, rates, say, t_start, progress)
    for option in ("--fleet-spacing", "--port-stride"):
        if getattr(args, option[2:].replace("-", "_")) is not None:
            raise cli.InputError(f"{option}: only with --count or --fleet")
    wind = build_wind(args, args.duration if args.duration else 600.0)
    vehicle = load_vehicle_with(args.vehicle, args.param, args.home[2], wind)
    log_dir = None
    if not args.no_logs:
        log_dir = cli.make_output_dir(args.log_dir if args.log_dir else Path("runs") / "sitl" / datetime.now().strftime(
            "%Y%m%d-%H%M%S"), "--log-dir")
    built = _build_loop(args, factory, vehicle, rates, name=args.vehicle, home=args.home, sysid=args.sysid,
                        outs=outs, listens=listens, persona=args.persona, params_file=args.params,
                        log_dir=log_dir, physics_thread={"auto": None, "on": True, "off": False}[args.physics_thread],
                        clock=args.clock)
    if isinstance(built, str):
        print(f"error: {built}", file=sys.stderr)
        return 2
    controller, loop = built
    control = None
    if args.clock == "stepped":
        control = _control_listener(args.control)
        if isinstance(control, str):
            print(f"error: --control {args.control}: {control}", file=sys.stderr)
            return 2

    progress.cancel()

    def on_signal(signum, frame):
        if loop._stop:                      # second signal: give up on a clean stop
            raise KeyboardInterrupt
        loop.request_stop(f"signal {signal.Signals(signum).name}")

    ports = ", ".join([f"out udp:{h}:{p}" for h, p in outs] + [f"listen udp:{h}:{p}" for h, p in listens])
    claim = _claim_sysid(args.sysid, f"{vehicle.params.name}, {ports or 'no MAVLink'}",
                         "start this one with another --sysid (and its own --out ports)")
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            loop.start()
        except OSError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        pace = "as fast as possible" if args.speedup == 0 else (
            "real time" if args.speedup == 1 else f"{args.speedup:g}x real time")
        if control is not None:
            pace = "stepped clock"
        say(f"hybrid-sitl: {vehicle.params.name} at {args.home[0]:.7f},{args.home[1]:.7f},{args.home[2]:g} m, "
            f"sysid {args.sysid}, physics {loop.physics_hz:g} Hz, controller {loop.physics_hz / loop.divider:g} Hz, "
            f"{pace}{', physics on a second core' if loop.physics_on_thread else ''}; "
            f"started in {time.perf_counter() - t_start:.1f} s")
        for h, p in outs:
            say(f"  MAVLink out    udp:{h}:{p}")
        for h, p in listens:
            say(f"  MAVLink listen udp:{h}:{p}")
        if args.signing_key_file is not None:
            say(f"  MAVLink 2 signing on (key from {args.signing_key_file}): unsigned packets refused")
        if args.gcs_sysid is not None:
            say(f"  commands obeyed from GCS system ids {args.gcs_sysid} only")
        if control is not None:
            h, p = control.getsockname()[:2]
            say(f"  step control   tcp:{h}:{p}")
        if log_dir is not None:
            say(f"  logs in {log_dir}")
        stats = loop.run(args.duration) if control is None else loop.run_stepped(control, args.duration)
    finally:
        if control is not None:
            control.close()
        loop.finish()
        if claim is not None:
            claim.release()
        for s, h in old.items():
            signal.signal(s, h)
    for t, e in stats.events:
        say(f"  event at {t:.2f} s: {e}")
    say(f"hybrid-sitl: stopped ({stats.stop_reason or 'done'}): {stats.summary()}")
    if log_dir is not None:
        info = {
            "argv": sys.argv if argv is None else list(argv), "vehicle": vehicle.params.name, "home": args.home,
            "sysid": args.sysid, "outs": outs, "listens": listens, "controller": args.controller,
            "signing": args.signing_key_file is not None, "gcs_sysids": args.gcs_sysid,
            "physics_hz": loop.physics_hz, "controller_hz": loop.physics_hz / loop.divider,
            "speedup": args.speedup, "clock": args.clock, "physics_thread": loop.physics_on_thread,
            "sensors": args.sensors, "estimator": args.estimator,
            "truth_log": loop.truth_log is not None, "log_errors": loop.log_errors(), "stats": stats.as_dict()}
        extra = getattr(controller, "run_info", None)       # the controller's own figures (MAVLink counters)
        if callable(extra):
            try:
                info.update({k: v for k, v in dict(extra()).items() if k not in info})
            except Exception as exc:
                print(f"warning: the controller's run_info() failed: {exc}", file=sys.stderr)
        try:       # (a log that failed does not change the exit status, run.json included)
            write_run_info(log_dir / "run.json", info)
        except OSError as exc:
            print(f"hybrid-sitl: run.json not written: {exc}", file=sys.stderr)
    return 1 if stats.stop_reason == "physics diverged" else 0


def _control_listener(text: str):
    """The listening TCP socket of ``--control``, or why not (a str)."""
    import socket

    from sitl.stepping import parse_control
    try:
        host, port = parse_control(text)
        host = _resolve_host(host)
    except (ValueError, argparse.ArgumentTypeError) as exc:
        return str(exc)
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        s.listen(1)
    except OSError as exc:
        s.close()
        return f"cannot listen on tcp:{host}:{port}: {exc.strerror or exc}"
    if not host.startswith("127."):
        print(f"warning: --control {text}: the step control is not on loopback (whoever reaches it can stop "
              "the emulator)", file=sys.stderr)
    return s
# ---------------------------------------------------------------------- fleets
def _fleet_members(args, outs, listens):
    """The vehicles ``--count`` or ``--fleet`` asks for (:mod:`sitl.fleet`)."""
    from sitl import fleet
    if args.count is not None and args.fleet is not None:
        raise cli.InputError("--count and --fleet: one or the other (a fleet file says how many vehicles)")
    spacing = fleet.FLEET_SPACING_M if args.fleet_spacing is None else args.fleet_spacing
    stride = fleet.PORT_STRIDE if args.port_stride is None else int(args.port_stride)
    if args.count is not None:
        return fleet.count_members(int(args.count), sysid=args.sysid, vehicle=args.vehicle, home=args.home,
                                   outs=outs, listens=listens, persona=args.persona, params=args.params,
                                   spacing_m=spacing, stride=stride)

    def endpoint(text, option):
        try:
            return parse_udp(text, resolve=True) if option == "--out" else parse_udp(text, args.bind)
        except argparse.ArgumentTypeError as exc:
            raise ValueError(str(exc)) from None
    defaults = fleet.FleetMember(index=0, sysid=args.sysid, vehicle=args.vehicle, home=tuple(args.home),
                                 outs=tuple(outs), listens=tuple(listens), persona=args.persona,
                                 params=args.params, param=tuple(args.param))
    return fleet.load_fleet_file(args.fleet, defaults=defaults, spacing_m=spacing, stride=stride,
                                 parse_endpoint=endpoint, base_sysid=args.sysid)


def _run_fleet(args, argv, factory, outs, listens, rates, say, t_start, progress) -> int:
    """``--count N`` / ``--fleet FILE``: every vehicle a SimLoop of its own, all stepped on this thread by
    :class:`sitl.fleet.Fleet` (earliest deadline first)."""
    from sitl.fleet import Fleet, lateness_figures
    from sitl.loop import write_run_info
    if args.physics_thread == "on":
        raise cli.InputError("--physics-thread on: the vehicles of a fleet share one thread (their physics "
                             "steps inline); leave it auto or off")
    members = _fleet_members(args, outs, listens)
    log_root = None
    if not args.no_logs:
        log_root = cli.make_output_dir(args.log_dir if args.log_dir else Path("runs") / "sitl" / datetime.now().strftime(
            "%Y%m%d-%H%M%S"), "--log-dir")
    # nothing is opened before the loops start (sockets, logs): an error here just returns
    built = []                     # (member, vehicle, controller, loop, log_dir)
    duration = args.duration if args.duration else 600.0
    wind_args = argparse.Namespace(**vars(args))
    for m in members:
        wind_args.wind_seed = args.wind_seed + m.index      # each vehicle its own turbulence
        wind = build_wind(wind_args, duration)
        overrides = list(args.param) if args.count is not None else list(m.param)
        try:
            vehicle = load_vehicle_with(m.vehicle, overrides, m.home[2], wind)
        except ParamError as exc:
            raise cli.InputError(f"vehicle {m.index} (sysid {m.sysid}): {exc}") from None
        log_dir = None if log_root is None else cli.make_output_dir(log_root / f"vehicle-{m.sysid}", "--log-dir")
        one = _build_loop(args, factory, vehicle, rates, name=m.vehicle, home=m.home, sysid=m.sysid, outs=m.outs,
                          listens=m.listens, persona=m.persona, params_file=m.params, log_dir=log_dir,
                          physics_thread=False, sensor_seed_offset=m.index)
        if isinstance(one, str):
            print(f"error: vehicle {m.index} (sysid {m.sysid}): {one}", file=sys.stderr)
            return 2
        built.append((m, vehicle, *one, log_dir))
    import os
    trace_path = os.environ.get("SITL_FLEET_TRACE", "")      # a timing record of every tick (bench.fleet --trace)
    fleet = Fleet([b[3] for b in built], trace=bool(trace_path))
    progress.cancel()

    def on_signal(signum, frame):
        if fleet._stop:                      # second signal: give up on a clean stop
            raise KeyboardInterrupt
        fleet.request_stop(f"signal {signal.Signals(signum).name}")

    claims = [_claim_sysid(m.sysid, f"{vehicle.params.name} (fleet vehicle {m.index}), {m.describe()}",
                           "give this fleet other system ids (--sysid, the fleet file's sysid) and ports")
              for m, vehicle, *_ in built]
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    stats = []
    try:
        try:
            fleet.start()
        except OSError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        pace = "as fast as possible" if args.speedup == 0 else (
            "real time" if args.speedup == 1 else f"{args.speedup:g}x real time")
        lp0 = built[0][3]
        say(f"hybrid-sitl: fleet of {len(built)} vehicles, physics {lp0.physics_hz:g} Hz, {pace}, one thread; "
            f"started in {time.perf_counter() - t_start:.1f} s")
        for m, vehicle, controller, loop, log_dir in built:
            say(f"  vehicle {m.index}: sysid {m.sysid} {vehicle.params.name} at {m.home[0]:.7f},{m.home[1]:.7f},"
                f"{m.home[2]:g} m, {m.describe()}, {m.persona}" + (f", logs in {log_dir}" if log_dir else ""))
        if args.signing_key_file is not None:
            say(f"  MAVLink 2 signing on (key from {args.signing_key_file}): unsigned packets refused")
        if args.gcs_sysid is not None:
            say(f"  commands obeyed from GCS system ids {args.gcs_sysid} only")
        stats = fleet.run(args.duration)
    finally:
        for b in built:
            b[3].finish()
        for c in claims:
            if c is not None:
                c.release()
        for s, h in old.items():
            signal.signal(s, h)
    diverged = False
    for (m, vehicle, controller, loop, log_dir), st in zip(built, stats):
        for t, e in st.events:
            say(f"  vehicle {m.index} (sysid {m.sysid}) event at {t:.2f} s: {e}")
        say(f"hybrid-sitl: vehicle {m.index} sysid {m.sysid} ({vehicle.params.name}) stopped "
            f"({st.stop_reason or 'done'}): {st.summary()}")
        diverged |= st.stop_reason == "physics diverged"
        if log_dir is not None:
            info = {
                "argv": sys.argv if argv is None else list(argv), "fleet_index": m.index,
                "vehicle": vehicle.params.name, "home": list(m.home), "sysid": m.sysid, "outs": list(m.outs),
                "listens": list(m.listens), "controller": args.controller, "persona": m.persona,
                "signing": args.signing_key_file is not None, "gcs_sysids": args.gcs_sysid,
                "physics_hz": loop.physics_hz, "controller_hz": loop.physics_hz / loop.divider,
                "speedup": args.speedup, "sensors": args.sensors,
                "estimator": args.estimator, "physics_thread": False,
                "truth_log": loop.truth_log is not None,
                "log_errors": loop.log_errors(), "stats": st.as_dict()}
            extra = getattr(controller, "run_info", None)
            if callable(extra):
                try:
                    info.update({k: v for k, v in dict(extra()).items() if k not in info})
                except Exception as exc:
                    print(f"warning: vehicle {m.index}: the controller's run_info() failed: {exc}", file=sys.stderr)
            try:
                write_run_info(log_dir / "run.json", info)
            except OSError as exc:
                print(f"hybrid-sitl: {log_dir / 'run.json'} not written: {exc}", file=sys.stderr)
    if fleet.trace is not None:
        import numpy as np
        try:
            np.savez(trace_path, **fleet.trace.arrays())
        except OSError as exc:
            print(f"hybrid-sitl: the fleet trace {trace_path} not written: {exc}", file=sys.stderr)
    figs = lateness_figures([b[3] for b in built])
    say(f"hybrid-sitl: fleet stopped ({fleet.stop_reason or 'done'}): {len(built)} vehicles, {figs['ticks']} ticks "
        f"in {fleet.wall_s:.2f} s wall, CPU {100 * fleet.cpu_s / max(fleet.wall_s, 1e-9):.0f} % of a core" + (f"; tick lateness p50 {figs['p50_ms']:.3f} ms, p99 {figs['p99_ms']:.3f} ms, "
                                           f"max {figs['max_ms']:.3f} ms; slips {figs['slips']}"
                                           if args.speedup > 0 and figs["ticks"] else ""))
    if log_root is not None:
        try:
            write_run_info(log_root / "fleet.json", {
                "argv": sys.argv if argv is None else list(argv), "vehicles": [
                    {"index": m.index, "sysid": m.sysid, "vehicle": vehicle.params.name, "home": list(m.home),
                     "outs": list(m.outs), "listens": list(m.listens), "persona": m.persona,
                     "log_dir": str(log_dir) if log_dir else None} for m, vehicle, _, _, log_dir in built],
                "speedup": args.speedup, "wall_s": fleet.wall_s, "cpu_s": fleet.cpu_s, "stop_reason": fleet.stop_reason,
                "lateness": figs})
        except OSError as exc:
            print(f"hybrid-sitl: fleet.json not written: {exc}", file=sys.stderr)
    return 1 if diverged else 0


#: start-progress reporters of the runs in progress (stopped however a run ends)
_PROGRESS: list = []


class _StartProgress:
    """Lines on stdout while the start takes long (a cold cache: kernels compiled, the gain schedule
    designed), so that a first start is not a minute of silence; nothing when the start is quick."""

    def __init__(self, say, first_s: float = 5.0, every_s: float = 30.0):
        import threading
        self._say, self._every_s, self._t0 = say, every_s, time.perf_counter()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(first_s,), daemon=True, name="start-progress")
        self._thread.start()

    def _run(self, first_s):
        wait, n = first_s, 0
        while not self._done.wait(wait):
            el = time.perf_counter() - self._t0
            self._say(f"hybrid-sitl: still starting ({el:.0f} s): compiling kernels and designing the gain "
                      f"schedule for this vehicle and home (first start only: the results are cached)" if n == 0
                      else f"hybrid-sitl: still starting ({el:.0f} s) ...")
            wait, n = self._every_s, n + 1

    def cancel(self):
        self._done.set()


def main(argv=None) -> int:
    try:
        return main_guard(lambda: run(argv))
    except KeyboardInterrupt:
        print("hybrid-sitl: interrupted", file=sys.stderr)
        return 130
    finally:
        while _PROGRESS:
            _PROGRESS.pop().cancel()


def _exit_now(code: int):
    """Exit without the interpreter's teardown of its modules (about half a second with the compiled
    kernels loaded, paid by every test that starts an emulator): the logs and sockets are closed by
    then; the exit handlers still run (coverage, say) and the console is flushed."""
    import atexit
    import os
    try:
        atexit._run_exitfuncs()
    finally:
        for f in (sys.stdout, sys.stderr):
            try:
                f.flush()
            except (OSError, ValueError):
                pass
        os._exit(code if isinstance(code, int) else 1)


if __name__ == "__main__":
    _exit_now(main())
