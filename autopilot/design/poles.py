"""The axial gain sets' closed loops hovering in a wind: their poles at the hover's trims.

A vehicle hovering in a wind leans into the air on its lift rotors; the still-air hover LQR
was designed at 0 m/s, and the wing's lift, drag and moments grow with the air's speed.  This
module linearises the vehicle at the trim continued from the hover into each airspeed (the
hover branch, :func:`autopilot.design.trim.hover_trims`, the trim the *hover* gain sets are
designed at) and gives the largest real part of the poles of ``A - B K``
(continuous time, the error state) for each axial or hover gain set's ``K``: negative is stable.

``python -m autopilot.design.poles --vehicle hybrid_plane --airspeeds 0:14:2`` prints the table
of docs/autopilot.md (the quadplane's still-air axial set goes unstable at 8 m/s of air; its
hover sets, designed at 4 and 8 m/s, are stable from 0 to 14).
"""
from __future__ import annotations

import sys

import numpy as np

from sitl import cli
from sitl.physics.params import ParamError, main_guard, resolve_vehicle

__all__ = ["closed_loop_max_real", "hover_pole_table", "main"]


def closed_loop_max_real(vehicle, point, K, u=None) -> float:
    """The largest real part (1/s) of the poles of the vehicle linearised at ``point`` (a trim
    point, or a state with its input ``u``) under the LQR gain ``K`` (continuous time, ``A - B K``
    of the error state)."""
    from autopilot.design.linearise import linearise
    sys_ = linearise(vehicle, point, u)
    A, B = np.asarray(sys_.A), np.asarray(sys_.B)
    return float(np.linalg.eigvals(A - B @ K).real.max())


def hover_pole_table(vehicle, sets, airspeeds_mps) -> list[tuple[str, list]]:
    """For each axial or hover gain set of ``sets`` (:class:`autopilot.design.schedule.GainSet`),
    its closed loop's largest real part (1/s) at each hover trim of ``airspeeds_mps``:
    ``[(label, [value or None, ...]), ...]`` (None where there is no trim)."""
    from autopilot.design.trim import hover_trims
    trims = hover_trims(vehicle, airspeeds_mps)
    rows = []
    for s in sets:
        if s.regime != "axial" and s.use != "hover":
            continue
        label = f"{s.name} ({s.use}, designed at {s.airspeed_mps:g} m/s)"
        rows.append((label, [closed_loop_max_real(vehicle, tp, s.K) if tp.success else None for tp in trims]))
    return rows


def main(argv=None) -> int:
    from autopilot.config import PROFILE_NAMES
    from autopilot.design.performance import parse_airspeeds
    ap = cli.ArgumentParser(
        prog="python -m autopilot.design.poles",
        description="The axial and hover gain sets' closed-loop poles at the hover's trims in a wind "
                    "(largest real part, 1/s; docs/autopilot.md).")
    ap.add_argument("--vehicle", default="hybrid_plane", help="vehicle name or parameter file")
    ap.add_argument("--airspeeds", default="0:14:2", help="start:stop:step (stop included) or a comma list, m/s")
    ap.add_argument("--profile", choices=PROFILE_NAMES, default="envelope",
                    help="the guidance profile whose gain sets are shown (default envelope)")
    args = ap.parse_args(argv)

    def run():
        import dataclasses

        from autopilot.core import Autopilot
        from sitl.physics.vehicle import load_vehicle
        speeds = parse_airspeeds(args.airspeeds)
        if not speeds or min(speeds) < 0.0:
            raise ParamError("--airspeeds", args.airspeeds, "airspeeds of 0 m/s or more")
        v = load_vehicle(resolve_vehicle(args.vehicle, "--vehicle"))
        pilot = Autopilot(v)
        pilot.p = dataclasses.replace(pilot.p, guidance_profile=PROFILE_NAMES.index(args.profile))
        rows = hover_pole_table(v, pilot.active_sets(), speeds)
        print(f"{v.params.name}, {args.profile} profile: largest real part (1/s) of the closed loop "
              f"at the hover's trim in each airspeed (negative: stable)")
        print("| air past the nose (m/s) | " + " | ".join(f"{s:g}" for s in speeds) + " |")
        print("|---|" + "---|" * len(speeds))
        for label, vals in rows:
            print(f"| {label} | " + " | ".join("no trim" if x is None else f"{x:+.2f}" for x in vals) + " |")
        return 0
    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
