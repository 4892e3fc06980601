"""Open-loop demo flight of a vehicle (from the steady operating points of :mod:`sitl.physics.equilibrium`).

``python -m sitl.tools.demo --vehicle hybrid_quadrotor --out runs/demo`` takes the
vehicle off the ground with a fixed voltage schedule (no feedback: this is the
plant alone, before the autopilot), writes the state history to
``DIR/truth.csv`` and a figure ``DIR/flight.png``, and prints a summary.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from sitl.physics.equilibrium import hover_state_and_inputs, lift_rotors, rotor_steady_state
from sitl.physics.params import main_guard
from sitl.physics.rigid_body import euler_from_quat, quat_from_euler, quat_to_dcm
from sitl.physics.vehicle import VEHICLES, Vehicle, load_vehicle


def demo_flight(vehicle: Vehicle, duration_s: float = 12.0, dt_s: float = 1e-3):
    """Take off from the ground on a fixed voltage schedule: spool up over 1 s to 106 % of the
    hover voltage, hold it until 2.5 s, then the hover voltage, and 97 % from 6 s (a slow sink).
    Open loop, so the vehicle drifts and, given time, tips over: that is the plant alone."""
    _, u_hover = hover_state_and_inputs(vehicle)
    x0 = vehicle.resting_state()

    def schedule(t, x):
        if t < 1.0:
            f = 1.06 * t
        elif t < 2.5:
            f = 1.06
        elif t < 6.0:
            f = 1.0
        else:
            f = 0.97
        return u_hover * f
    return vehicle.simulate(x0, schedule, duration_s, dt_s, control_dt_s=0.01)


def plot_history(hist, path: Path, title: str) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = hist.t_s
    fig, ax = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    ax[0, 0].plot(t, -hist.column("down_m"), label="altitude")
    ax[0, 0].plot(t, hist.column("north_m"), label="north")
    ax[0, 0].plot(t, hist.column("east_m"), label="east")
    ax[0, 0].set(xlabel="t (s)", ylabel="m", title="position")
    ax[0, 0].legend()
    eul = np.degrees(np.array([euler_from_quat(q) for q in hist.x[:, 6:10]]))
    for i, n in enumerate(("roll", "pitch", "yaw")):
        ax[0, 1].plot(t, eul[:, i], label=n)
    ax[0, 1].set(xlabel="t (s)", ylabel="deg", title="attitude (3-2-1 Euler, display only)")
    ax[0, 1].legend()
    for name in hist.state_names:
        if name.startswith("omega_"):
            ax[1, 0].plot(t, hist.column(name) * 60 / (2 * math.pi), label=name[6:-6])
    ax[1, 0].set(xlabel="t (s)", ylabel="rpm", title="rotor speeds")
    ax[1, 0].legend(fontsize=7)
    ax[1, 1].plot(t, hist.column("bus_V"), label="bus V")
    ax2 = ax[1, 1].twinx()
    ax2.plot(t, hist.column("battery_A"), "C1", label="battery A")
    ax[1, 1].set(xlabel="t (s)", ylabel="V", title="battery")
    ax2.set_ylabel("A")
    fig.suptitle(title)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.tools.demo", description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default="hybrid_quadrotor",
                    help=f"vehicle name {VEHICLES} or a vehicle parameter file (default hybrid_quadrotor)")
    ap.add_argument("--duration", type=float, default=12.0, help="flight length in seconds (default 12)")
    ap.add_argument("--out", default="runs/demo", help="output folder for truth.csv and flight.png")
    args = ap.parse_args(argv)

    def run():
        v = load_vehicle(args.vehicle)
        hist = demo_flight(v, args.duration)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        csv = hist.to_csv(out / "truth.csv")
        png = plot_history(hist, out / "flight.png", f"{v.params.name}: open-loop take-off (no autopilot)")
        alt = -hist.column("down_m")
        print(f"vehicle {v.params.name}: mass {v.mass_kg} kg, {v.n_rotors} rotors, {len(v.params.strips)} wing strips")
        print(f"max altitude {alt.max():.2f} m at t = {hist.t_s[alt.argmax()]:.2f} s; "
              f"final position N {hist.x[-1, 0]:.2f} E {hist.x[-1, 1]:.2f} alt {alt[-1]:.2f} m")
        print(f"battery used {hist.x[-1, -1] / 3.6:.1f} mAh; events: {hist.events or 'none'}")
        print(f"wrote {csv} and {png}")
        return 0
    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
