"""The emulator in this process: what ``python -m sitl`` builds from the same options, run on a thread."""
from __future__ import annotations

import socket

__all__ = ["build_loop"]


def build_loop(argv):
    """A :class:`sitl.loop.SimLoop` built from ``python -m sitl`` options as :func:`sitl.__main__.run`
    builds it (vehicle, wind, home, ports, persona, logs, ``--params``), and the emulator's end of a
    socketpair as its step control (the kit's end is ``loop._kit_client``)."""
    from sitl import __main__ as main
    from sitl import cli
    from sitl.loop import load_factory

    args = main.build_parser().parse_args(list(argv))
    outs = [main.parse_udp(o, resolve=True) for o in (args.out or main.DEFAULT_OUTS) if o.strip().lower() != "none"]
    listens = [main.parse_udp(o, args.bind) for o in args.listen]
    wind = main.build_wind(args, args.duration if args.duration else 600.0)
    vehicle = main.load_vehicle_with(args.vehicle, args.param, args.home[2], wind)
    log_dir = None if args.no_logs else cli.make_output_dir(args.log_dir, "--log-dir")
    built = main._build_loop(args, load_factory(args.controller), vehicle,
                             [(n.upper(), float(v)) for n, v in args.rate], name=args.vehicle, home=args.home,
                             sysid=args.sysid, outs=outs, listens=listens, persona=args.persona,
                             params_file=args.params, log_dir=log_dir,
                             physics_thread={"auto": None, "on": True, "off": False}[args.physics_thread],
                             clock=args.clock)
    if isinstance(built, str):
        raise ValueError(built)
    loop = built[1]
    ours, theirs = socket.socketpair()
    loop._kit_client = theirs
    loop.start()          # sockets open (and kernels loaded) before the caller connects a ground station
    return loop, ours
