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

logs (in --log-dir, default runs/sitl/<date-time>): flight.tlog (every MAVLink packet both ways, 8-byte
big-endian unix-us timestamp + packet, readable by mavutil/mavlogdump.py), truth.csv (true state, mode and
inputs each controller tick), run.json (options and run statistics).
"""


def _vec(text: str, n: int, what: str) -> tuple:
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != n:
        raise argparse.ArgumentTypeError(f"{what} needs {n} comma-separated numbers, got {text!r}")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} needs {n} comma-separated numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{what} must be finite numbers, got {text!r}")
    return vals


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


def parse_udp(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``udp:HOST:PORT`` / ``HOST:PORT`` / ``udp::PORT`` / ``PORT`` -> (host, port)."""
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
    return host, p


def _keyval(text: str) -> tuple[str, str]:
    key, sep, value = str(text).partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key.strip(), value.strip()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m sitl",
        description="MAVLink SITL emulator of a hybrid VTOL: fixed-rate physics hosting an autopilot, "
                    "MAVLink 2 over UDP.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    g = ap.add_argument_group("vehicle and world")
    g.add_argument("--vehicle", default="hybrid_quadrotor", metavar="NAME",
                   help="hybrid_quadrotor (tail-sitter, default), hybrid_plane (quadplane), or a vehicle .toml path")
    g.add_argument("--home", type=_home, default=DEFAULT_HOME, metavar="LAT,LON,ALT",
                   help="geodetic home = local NED origin, degrees and metres AMSL "
                        f"(default {DEFAULT_HOME[0]},{DEFAULT_HOME[1]},{DEFAULT_HOME[2]:g}, ArduPilot's CMAC); "
                        "ALT also sets the air density (environment.home_altitude_m)")
    g.add_argument("--param", type=_keyval, action="append", default=[], metavar="KEY=VALUE",
                   help="override a vehicle-file value by its dotted key (TOML value syntax), e.g. "
                        "body.mass_kg=2.8, rotors[0].spin=-1, ground.crash_speed_mps=4; validated like the file "
                        "(repeatable)")
    g.add_argument("--wind", type=lambda s: _vec(s, 3, "--wind"), default=(0.0, 0.0, 0.0), metavar="N,E,D",
                   help="steady wind, velocity of the air in NED m/s (default calm)")
    g.add_argument("--gust", type=lambda s: _vec(s, 5, "--gust"), default=None, metavar="START,DURATION,N,E,D",
                   help="one discrete 1-cos gust: start s, duration s, amplitude NED m/s")
    g.add_argument("--gust-shape", choices=("full", "ramp"), default="full",
                   help="full: rises and falls within DURATION; ramp: rises and holds (MIL-F-8785C)")
    g.add_argument("--turbulence", choices=("none", "light", "moderate", "severe"), default="none",
                   help="Dryden turbulence intensity (MIL-F-8785C low altitude)")
    g.add_argument("--turbulence-sigma", type=float, default=None, metavar="MPS",
                   help="Dryden turbulence with this rms intensity instead of --turbulence")
    g.add_argument("--wind-seed", type=int, default=0, metavar="N", help="turbulence random seed (default 0)")

    g = ap.add_argument_group("time")
    g.add_argument("--speedup", type=_speedup, default=1.0, metavar="K",
                   help="1 = real time (default), K > 0 = K times real time, 0 = as fast as possible")
    g.add_argument("--physics-hz", type=float, default=1000.0, metavar="HZ",
                   help="physics rate (default 1000); the controller rate must divide it")
    g.add_argument("--physics-thread", choices=("auto", "on", "off"), default="auto",
                   help="run the physics on a second core while the loop sends the tick's telemetry and log "
                        "rows (same flight, bit for bit); auto (default): at --speedup 0 without truth.csv "
                        "(--no-truth-log or --no-logs), when a core is free")
    g.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds of simulated time (default: run until Ctrl-C)")

    g = ap.add_argument_group("MAVLink")
    g.add_argument("--sysid", type=_sysid, default=1, metavar="N", help="MAVLink system id (default 1)")
    g.add_argument("--out", action="append", default=None, metavar="udp:HOST:PORT",
                   help="send telemetry there and answer what comes back (repeatable; default "
                        "udp:127.0.0.1:14550 and udp:127.0.0.1:14540, like PX4 SITL; 'none' for no outputs)")
    g.add_argument("--listen", action="append", default=[], metavar="udp:HOST:PORT",
                   help="also bind this address and answer whoever talks to it (repeatable); a missing HOST "
                        "means the --bind address")
    g.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                   help="local address of the sockets (default 127.0.0.1: loopback only; 0.0.0.0 for all)")
    g.add_argument("--rate", type=_keyval, action="append", default=[], metavar="MSG=HZ",
                   help="default rate of a telemetry stream, e.g. ATTITUDE=50 (0 = off; repeatable)")
    g.add_argument("--takeoff-alt", type=float, default=10.0, metavar="M",
                   help="take-off altitude used when NAV_TAKEOFF gives none (NaN), m above home (default 10)")
    g.add_argument("--persona", choices=("ardupilot", "px4"), default="ardupilot",
                   help="mode numbering shown to ground stations: ardupilot (ArduPlane modes; pymavlink, MAVProxy, "
                        "QGC) or px4 (PX4 modes; MAVSDK) (default ardupilot)")
    g.add_argument("--params", default=None, metavar="FILE",
                   help="load autopilot parameters (NAME VALUE lines, e.g. WPNAV_SPEED 10; ArduPilot .parm "
                        "style) at start; they can also be read and set over MAVLink (PARAM_* messages)")

    g = ap.add_argument_group("controller and logs")
    g.add_argument("--controller", default=DEFAULT_CONTROLLER, metavar="MODULE:FACTORY",
                   help=f"what flies the vehicle: FACTORY(vehicle, config) is called (default {DEFAULT_CONTROLLER})")
    g.add_argument("--log-dir", default=None, metavar="DIR",
                   help="folder for flight.tlog, truth.csv, run.json (default runs/sitl/<date-time>)")
    g.add_argument("--no-logs", action="store_true", help="write no logs")
    g.add_argument("--no-truth-log", action="store_true",
                   help="write flight.tlog and run.json but no truth.csv (the fastest logged run at --speedup 0: "
                        "the truth-log writer process would take the core the physics thread uses)")
    g.add_argument("--truth-every", type=int, default=1, metavar="N",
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
        value = _parse_value(text)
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
    from sitl.physics.params import PARAMS_DIR, build, load_toml, resolve
    from sitl.physics.vehicle import Vehicle, VehicleParams
    path = resolve(name, PARAMS_DIR / "vehicles")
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
    from sitl.physics.params import build
    from sitl.physics.wind import Wind, WindParams
    d = {"steady_ned_mps": list(args.wind), "turbulence": args.turbulence, "seed": args.wind_seed,
         "gust_shape": args.gust_shape}
    if args.gust is not None:
        d.update(gust_start_s=args.gust[0], gust_duration_s=args.gust[1], gust_amplitude_ned_mps=list(args.gust[2:]))
    if args.turbulence_sigma is not None:
        d["sigma_mps"] = args.turbulence_sigma
    p = build(WindParams, d, "wind options")
    return Wind.from_params(p, duration_s)


# ---------------------------------------------------------------------- main
def run(argv=None) -> int:
    args = build_parser().parse_args(argv)
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    t_start = time.perf_counter()
    try:
        outs = [parse_udp(o) for o in (args.out or DEFAULT_OUTS) if o.strip().lower() != "none"]
        listens = [parse_udp(s, args.bind) for s in args.listen]
    except argparse.ArgumentTypeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.bind.startswith("127."):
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
        if not math.isfinite(v) or v < 0:
            print(f"error: --rate {name}={hz}: rate must be >= 0", file=sys.stderr)
            return 2
        rates.append((name.upper(), v))
    if args.truth_every < 1:
        print("error: --truth-every must be >= 1", file=sys.stderr)
        return 2
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        print("error: --duration must be > 0", file=sys.stderr)
        return 2

    from sitl.loop import SimLoop, SitlConfig, load_factory, write_run_info

    log_dir = None
    if not args.no_logs:
        log_dir = Path(args.log_dir) if args.log_dir else Path("runs") / "sitl" / datetime.now().strftime(
            "%Y%m%d-%H%M%S")
        log_dir.mkdir(parents=True, exist_ok=True)
    wind = build_wind(args, args.duration if args.duration else 600.0)
    vehicle = load_vehicle_with(args.vehicle, args.param, args.home[2], wind)
    config = SitlConfig(vehicle=args.vehicle, home=tuple(args.home), sysid=args.sysid, outs=tuple(outs),
                        listens=tuple(listens), bind_address=args.bind, log_dir=log_dir,
                        stream_rates_hz=tuple(rates), options=(("takeoff_alt_m", args.takeoff_alt),
                                                                    ("persona", args.persona)))
    try:
        factory = load_factory(args.controller)
    except (ImportError, ValueError) as exc:
        print(f"error: --controller {args.controller}: {exc}", file=sys.stderr)
        return 2
    try:
        controller = factory(vehicle, config)
    except (ValueError, OSError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.params is not None:
        target = getattr(controller, "autopilot", controller)
        if not hasattr(target, "load_parameters"):
            print(f"error: --params: the controller {args.controller} has no parameters", file=sys.stderr)
            return 2
        try:
            target.load_parameters(args.params)
        except (ValueError, OSError) as exc:
            print(f"error: --params: {exc}", file=sys.stderr)
            return 2
    try:
        loop = SimLoop(vehicle, controller, physics_hz=args.physics_hz, speedup=args.speedup, config=config,
                       truth_csv=None if log_dir is None or args.no_truth_log else log_dir / "truth.csv",
                       truth_every=args.truth_every,
                       physics_thread={"auto": None, "on": True, "off": False}[args.physics_thread])
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    def on_signal(signum, frame):
        if loop._stop:                      # second signal: give up on a clean stop
            raise KeyboardInterrupt
        loop.request_stop(f"signal {signal.Signals(signum).name}")

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            loop.start()
        except OSError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        pace = "as fast as possible" if args.speedup == 0 else (
            "real time" if args.speedup == 1 else f"{args.speedup:g}x real time")
        say(f"hybrid-sitl: {vehicle.params.name} at {args.home[0]:.7f},{args.home[1]:.7f},{args.home[2]:g} m, "
            f"sysid {args.sysid}, physics {loop.physics_hz:g} Hz, controller {loop.physics_hz / loop.divider:g} Hz, "
            f"{pace}{', physics on a second core' if loop.physics_on_thread else ''}; "
            f"started in {time.perf_counter() - t_start:.1f} s")
        for h, p in outs:
            say(f"  MAVLink out    udp:{h}:{p}")
        for h, p in listens:
            say(f"  MAVLink listen udp:{h}:{p}")
        if log_dir is not None:
            say(f"  logs in {log_dir}")
        stats = loop.run(args.duration)
    finally:
        loop.finish()
        for s, h in old.items():
            signal.signal(s, h)
    for t, e in stats.events:
        say(f"  event at {t:.2f} s: {e}")
    say(f"hybrid-sitl: stopped ({stats.stop_reason or 'done'}): {stats.summary()}")
    if log_dir is not None:
        info = {
            "argv": sys.argv if argv is None else list(argv), "vehicle": vehicle.params.name, "home": args.home,
            "sysid": args.sysid, "outs": outs, "listens": listens, "controller": args.controller,
            "physics_hz": loop.physics_hz, "controller_hz": loop.physics_hz / loop.divider,
            "speedup": args.speedup, "physics_thread": loop.physics_on_thread,
            "truth_log": loop.truth_log is not None, "stats": stats.as_dict()}
        extra = getattr(controller, "run_info", None)       # the controller's own figures (MAVLink counters)
        if callable(extra):
            try:
                info.update({k: v for k, v in dict(extra()).items() if k not in info})
            except Exception as exc:
                print(f"warning: the controller's run_info() failed: {exc}", file=sys.stderr)
        write_run_info(log_dir / "run.json", info)
    return 1 if stats.stop_reason == "physics diverged" else 0


def main(argv=None) -> int:
    try:
        return main_guard(lambda: run(argv))
    except KeyboardInterrupt:
        print("hybrid-sitl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
