"""Open-loop demo flight of a vehicle (from the steady operating points of :mod:`sitl.physics.equilibrium`).

``python -m sitl.tools.demo --vehicle hybrid_quadrotor --out runs/demo`` takes the
vehicle off the ground with a fixed voltage schedule (no feedback: this is the
plant alone, before the autopilot), writes the state history to
``DIR/truth.csv`` and a figure ``DIR/flight.png``, and prints a summary that says what
happened and why: lift-off, the highest point, whether and when it tipped over, the crash and
the speed it hit the ground at (the quadplane tips over nose-up within seconds; the symmetric
tail-sitter stays upright but holds no height).
"""
from __future__ import annotations

import math
import sys
import textwrap
from pathlib import Path

import numpy as np

from sitl import cli
from sitl.physics.equilibrium import hover_state_and_inputs
from sitl.physics.params import main_guard
from sitl.physics.rigid_body import quat_to_dcm
from sitl.physics.vehicle import VEHICLES, Vehicle, load_vehicle


#: the voltage schedule of :func:`demo_flight`, as the figure and the summary tell it
SCHEDULE_TEXT = ("open loop: a fixed voltage schedule (spool-up to 106 % of the hover voltages over 1 s, held to "
                 "2.5 s, then the hover voltages, 97 % from 6 s), no attitude or position feedback: the plant "
                 "alone, without the autopilot")
#: how far from upright (deg) counts as tipped over
TIPPED_DEG = 30.0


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


def demo_story(vehicle: Vehicle, hist) -> dict:
    """What the open-loop flight did, from its history: lift-off, highest point, when it tipped
    more than :data:`TIPPED_DEG` from upright (its resting attitude) and which way, the first
    crash event and the speed it hit the ground at; ``lines`` tells it in words."""
    from sitl.tools.figures import attitude_deg, tilt_deg
    t = hist.t_s
    q = hist.x[:, 6:10]
    up_body = -quat_to_dcm(*q[0])[2, :]             # the body axis that points up at rest
    tilt = tilt_deg(q, up_body)
    elev, bank, _ = attitude_deg(q)
    alt = -hist.column("down_m")
    v_ned = np.array([quat_to_dcm(*qq) @ vb for qq, vb in zip(q, hist.x[:, 3:6])])
    speed = np.linalg.norm(v_ned, axis=1)
    s: dict = {"name": vehicle.params.name, "tilt_deg": tilt, "speed_mps": speed, "climb_mps": -v_ned[:, 2]}
    off = np.nonzero(alt > alt[0] + 0.05)[0]
    s["liftoff_s"] = float(t[off[0]]) if off.size else None
    s["max_alt_m"], s["max_alt_t_s"] = float(alt.max()), float(t[alt.argmax()])
    s["max_tilt_deg"] = float(tilt.max())
    tip = np.nonzero(tilt > TIPPED_DEG)[0]
    s["tip_s"] = float(t[tip[0]]) if tip.size else None
    crash = next(((te, e) for te, e in hist.events if "crash" in str(e)), None)
    s["crash"] = crash
    if crash is not None:
        k = max(0, int(np.searchsorted(t, crash[0], side="right")) - 1)
        s["impact_speed_mps"], s["impact_sink_mps"] = float(speed[k]), float(v_ned[k, 2])
    name = s["name"]
    lines = [SCHEDULE_TEXT + "."]
    story = (f"The {name} lifts off at {s['liftoff_s']:.1f} s" if s["liftoff_s"] is not None
             else f"The {name} does not lift off")
    story += f", reaches {s['max_alt_m']:.1f} m at {s['max_alt_t_s']:.1f} s"
    if s["tip_s"] is not None:
        k = tip[0]
        d_el, d_bank = elev[k] - elev[0], bank[k] - bank[0]
        way = (("nose-up" if d_el > 0 else "nose-down") if abs(d_el) >= abs(d_bank)
               else ("rolling right" if d_bank > 0 else "rolling left"))
        story += f" and tips over ({way}, past {TIPPED_DEG:g} deg from upright) at {s['tip_s']:.1f} s"
    else:
        story += f" and stays upright (at most {s['max_tilt_deg']:.1f} deg from it)"
    if crash is not None:
        story += (f"; it hits the ground at {crash[0]:.2f} s at {s['impact_speed_mps']:.1f} m/s "
                  f"({crash[1]}).")
    else:
        vz = float(v_ned[-1, 2])
        story += (f"; at the end ({t[-1]:.1f} s) it is at {alt[-1]:.1f} m, "
                  + (f"sinking at {vz:.2f} m/s, and nothing will stop it hitting the ground." if vz > 0.05 else
                     f"climbing at {-vz:.2f} m/s, and nothing holds the height." if vz < -0.05 else
                     "and nothing holds the height."))
    lines.append(story)
    if s["tip_s"] is not None:
        lines.append("Why: the hover voltages balance the moments only hovering still; climbing or sinking, the "
                     "airflow over the wing and tail (and the rotors' changed inflow) makes a moment, and with no "
                     "attitude feedback nothing corrects it, so the tilt grows until the vehicle falls.")
    else:
        lines.append("Why it stays upright: its straight-up climb makes no pitching or rolling moment (the vehicle "
                     "is symmetric about its thrust axis and there is no wind), but nothing would correct one: "
                     "a disturbance would tip it over, and the height is not held.")
    lines.append(f"Fly it with the autopilot: python -m autopilot.fly --vehicle {name} --start 0,0,-30 "
                 "--target 10,-150,-30 --out runs/fly (or the SITL, python -m sitl, with a ground station).")
    s["lines"] = lines
    return s


def history_figure(hist, title_text: str, story: dict | None = None, vehicle_name: str | None = None,
                   source: str = "python -m sitl.tools.demo", when: str | None = None):
    """The figure of an open-loop history: position, attitude (angles regular at every pitch, and
    the tilt from upright), rotor speeds and the battery; with ``story`` (:func:`demo_story`) the
    tip-over and the crash are marked and the story is the footnote."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sitl.tools.figures import attitude_deg, footnote, label, now_text, title

    t = hist.t_s
    fig, ax = plt.subplots(2, 2, figsize=(12, 8.5), sharex=True, constrained_layout=True)
    ax[0, 0].plot(t, -hist.column("down_m"), label="altitude")
    ax[0, 0].plot(t, hist.column("north_m"), label="north")
    ax[0, 0].plot(t, hist.column("east_m"), label="east")
    ax[0, 0].set(ylabel=label("position", "m"), title="position (NED origin at the start; altitude up)")
    ax[0, 0].legend(fontsize=8)
    elev, bank, head = attitude_deg(hist.x[:, 6:10])
    ax[0, 1].plot(t, elev, label="body-x elevation (pitch)")
    ax[0, 1].plot(t, bank, label="wing bank (body y below horizon)")
    ax[0, 1].plot(t, head, label="wing heading (unwrapped)", lw=0.8)
    if story is not None:
        ax[0, 1].plot(t, story["tilt_deg"], "k--", lw=1.0, label="tilt from upright (the resting attitude)")
        ax[0, 1].axhline(TIPPED_DEG, color="0.5", lw=0.6, ls=":")
    ax[0, 1].set(ylabel=label("angle", "deg"), title="attitude (angles regular at every pitch; no Euler angles)")
    ax[0, 1].legend(fontsize=7)
    for name in hist.state_names:
        if name.startswith("omega_"):
            ax[1, 0].plot(t, hist.column(name) * 60 / (2 * math.pi), label=name[6:-6])
    ax[1, 0].set(xlabel=label("time", "s"), ylabel=label("rotor speed", "rpm"), title="rotor speeds")
    ax[1, 0].legend(fontsize=7)
    ax[1, 1].plot(t, hist.column("bus_V"), label="bus voltage")
    ax2 = ax[1, 1].twinx()
    ax2.plot(t, hist.column("battery_A"), "C1", lw=0.8, label="battery current")
    ax[1, 1].set(xlabel=label("time", "s"), ylabel=label("bus voltage", "V"), title="battery")
    ax2.set_ylabel(label("battery current", "A"))
    h1, l1 = ax[1, 1].get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax[1, 1].legend(h1 + h2, l1 + l2, fontsize=8)
    for a in ax.flat:
        a.grid(True, alpha=0.4)
    if story is not None:
        for a in ax.flat:
            if story["tip_s"] is not None:
                a.axvline(story["tip_s"], color="tab:orange", lw=0.9, ls="--")
            if story["crash"] is not None:
                a.axvline(story["crash"][0], color="tab:red", lw=0.9)
        marks = []
        if story["tip_s"] is not None:
            marks.append(f"orange dashed: tipped past {TIPPED_DEG:g} deg")
        if story["crash"] is not None:
            marks.append("red: hits the ground")
        footnote(fig, " ".join(story["lines"]) + (f" Lines: {'; '.join(marks)}." if marks else ""), fontsize=8)
    title(fig, title_text, vehicle_name, when or now_text(), source)
    return fig


def plot_history(hist, path: Path, title: str, story: dict | None = None, vehicle_name: str | None = None) -> Path:
    """Write :func:`history_figure` to ``path`` (PNG)."""
    import matplotlib.pyplot as plt
    fig = history_figure(hist, title, story, vehicle_name)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog="python -m sitl.tools.demo", description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", type=cli.vehicle, default="hybrid_quadrotor", metavar="NAME",
                    help=f"vehicle name ({', '.join(VEHICLES)}) or a vehicle .toml file (default hybrid_quadrotor)")
    ap.add_argument("--duration", type=cli.number(hi=3600.0, above=0.0, unit="s"), default=12.0,
                    help="flight length in seconds (default 12)")
    ap.add_argument("--out", type=cli.output_dir, default=Path("runs/demo"), metavar="DIR",
                    help="output folder for truth.csv and flight.png")
    args = ap.parse_args(argv)

    def run():
        v = load_vehicle(args.vehicle)
        out = cli.make_output_dir(args.out, "--out")
        hist = demo_flight(v, args.duration)
        csv = hist.to_csv(out / "truth.csv")
        story = demo_story(v, hist)
        png = plot_history(hist, out / "flight.png", "open-loop take-off (no autopilot)", story, v.params.name)
        alt = -hist.column("down_m")
        print(f"vehicle {v.params.name}: mass {v.mass_kg} kg, {v.n_rotors} rotors, {len(v.params.strips)} wing strips")
        for line in story["lines"]:
            print(textwrap.fill(line, 100))
        print(f"max altitude {alt.max():.2f} m at t = {hist.t_s[alt.argmax()]:.2f} s; "
              f"final position N {hist.x[-1, 0]:.2f} E {hist.x[-1, 1]:.2f} alt {alt[-1]:.2f} m")
        print(f"battery used {hist.x[-1, -1] / 3.6:.1f} mAh; events: {hist.events or 'none'}")
        print(f"wrote {csv} and {png}")
        return 0
    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
