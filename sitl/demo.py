"""Open-loop demo flight of a vehicle, and the steady operating points it uses.

``python -m sitl.demo --vehicle hybrid_quadrotor --out runs/demo`` takes the
vehicle off the ground with a fixed voltage schedule (no feedback: this is the
plant alone, before the autopilot), writes the state history to
``DIR/truth.csv`` and a figure ``DIR/flight.png``, and prints a summary.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from . import cli
from . import motor as _motor
from . import propeller as _prop
from .atmosphere import isa
from .params import ParamError, main_guard
from .rigid_body import euler_from_quat, quat_from_euler, quat_to_dcm
from .vehicle import VEHICLES, Vehicle, load_vehicle


def lift_rotors(vehicle: Vehicle, pitch_deg: float | None = None) -> list[int]:
    """Rotors whose thrust points up (within 25 deg) in the axial-flight (hover) attitude."""
    pitch = vehicle.params.ground.rest_pitch_deg if pitch_deg is None else pitch_deg
    R = quat_to_dcm(*quat_from_euler(0.0, math.radians(pitch), 0.0))
    up = []
    for k, rot in enumerate(vehicle.params.rotors):
        a = R @ (np.asarray(rot.axis, float) / np.linalg.norm(rot.axis))
        if -a[2] > math.cos(math.radians(25)):
            up.append(k)
    return up


#: the rotor speeds searched for a steady operating point, rad/s (3000 rad/s: 29000 rpm)
OMEGA_SEARCH_RADPS = (1.0, 3000.0)


def full_voltage_V(vehicle: Vehicle) -> float:
    """The pack's open-circuit voltage when full (V): no rotor can be driven harder."""
    b = vehicle.params.battery
    return b.cells_series * b.ocv_V_per_cell[-1]


def max_static_thrust_N(vehicle: Vehicle, k: int, rho: float = 1.225) -> float:
    """Thrust of rotor ``k`` in still air at :func:`full_voltage_V` (its motor and propeller at their
    steady state; the pack's sag under load not counted, so no rotor gives more)."""
    pk = vehicle._model[2][k]
    mrow = vehicle._model[3][k]
    omega, _ = _motor.steady_state(full_voltage_V(vehicle),
                                   lambda w: -_prop.prop_loads(w, 0.0, 0.0, 0.0, rho, pk)[3], mrow)
    return float(_prop.prop_loads(omega, 0.0, 0.0, 0.0, rho, pk)[0])


def check_hover(vehicle: Vehicle, rho: float = 1.225) -> None:
    """Refuse a vehicle whose lift rotors (:func:`lift_rotors`) cannot carry its weight.

    Raises
    ------
    sitl.params.ParamError
        Naming the vehicle file and ``body.mass_kg``: the thrust hovering needs and the most the
        lift rotors give at full voltage.  A vehicle without lift rotors is not checked.
    """
    up = lift_rotors(vehicle)
    if not up:
        return
    pitch = math.radians(vehicle.params.ground.rest_pitch_deg)
    R = quat_to_dcm(*quat_from_euler(0.0, pitch, 0.0))
    most = 0.0
    for k in up:
        a = R @ (np.asarray(vehicle.params.rotors[k].axis, float) / np.linalg.norm(vehicle.params.rotors[k].axis))
        most += max_static_thrust_N(vehicle, k, rho) * -a[2]
    need = vehicle.weight_N
    if most < need:
        names = ", ".join(vehicle.params.rotors[k].name for k in up)
        raise ParamError(vehicle.source, "body.mass_kg",
                         f"a vehicle its lift rotors can hover: hovering needs {need:.4g} N, the rotors {names} give "
                         f"at most {most:.4g} N at full voltage ({full_voltage_V(vehicle):.3g} V)",
                         vehicle.params.body.mass_kg)


def rotor_steady_state(vehicle: Vehicle, k: int, thrust_N: float, v_prop_mps=(0.0, 0.0, 0.0), rho=1.225):
    """Speed, current and voltage of rotor ``k`` giving ``thrust_N`` in a given hub air velocity.

    Returns
    -------
    omega_radps, current_A, voltage_V : float

    Raises
    ------
    sitl.params.ParamError
        (a ValueError) when no rotor speed in :data:`OMEGA_SEARCH_RADPS` gives that thrust.
    """
    pk = vehicle._model[2][k]
    mrow = vehicle._model[3][k]
    vx, vy, vz = v_prop_mps

    def thrust(w):
        return _prop.prop_loads(w, vx, vy, vz, rho, pk)[0] - thrust_N
    lo, hi = OMEGA_SEARCH_RADPS
    if thrust(lo) * thrust(hi) > 0.0:
        raise ParamError(vehicle.source, f"rotors[{k}]",
                         f"a rotor that can give {thrust_N:.4g} N (it gives {thrust(lo) + thrust_N:.4g} to "
                         f"{thrust(hi) + thrust_N:.4g} N at {lo:g} to {hi:g} rad/s)", vehicle.params.rotors[k].name)
    omega = brentq(thrust, lo, hi, xtol=1e-10)
    torque = -_prop.prop_loads(omega, vx, vy, vz, rho, pk)[3]
    # dOmega/dt = 0 and dI/dt = 0 are affine in I and V: two secant evaluations each are exact
    d0 = _motor.motor_rates(0.0, omega, 0.0, torque, mrow)[1]
    d1 = _motor.motor_rates(1.0, omega, 0.0, torque, mrow)[1]
    current = -d0 / (d1 - d0)
    e0 = _motor.motor_rates(current, omega, 0.0, torque, mrow)[0]
    e1 = _motor.motor_rates(current, omega, 1.0, torque, mrow)[0]
    voltage = -e0 / (e1 - e0)
    return omega, current, voltage


def hover_state_and_inputs(vehicle: Vehicle, down_m: float = -30.0):
    """A hover state in the air (axial attitude) and the inputs that hold it, rotors at steady state.

    Thrust is shared equally by the lift rotors; the others stay stopped.  This is the
    static balance only (no moment trim): the trim issue solves the full problem.

    Raises
    ------
    sitl.params.ParamError
        When the lift rotors cannot carry the weight (:func:`check_hover`).
    """
    up = lift_rotors(vehicle)
    x = vehicle.initial_state((0.0, 0.0, down_m),
                              quat_from_euler(0.0, math.radians(vehicle.params.ground.rest_pitch_deg), 0.0))
    u = np.zeros(vehicle.nu)
    rho = isa(vehicle.params.environment.home_altitude_m - down_m, vehicle.params.environment.temperature_offset_K)[0]
    check_hover(vehicle, rho)
    for k in up:
        w, i, v = rotor_steady_state(vehicle, k, vehicle.weight_N / len(up), rho=rho)
        x[13 + k] = i
        x[13 + vehicle.n_rotors + k] = w
        u[k] = v
    return x, u


def cruise_state_and_inputs(vehicle: Vehicle, airspeed_mps: float = 13.0, pitch_deg: float = 6.0,
                            thrust_N: float = 4.0):
    """A representative (not trimmed) forward-flight state: wing level at ``pitch_deg``,
    the rotors along body x giving ``thrust_N`` in total, lift rotors of a quadplane stopped."""
    th = math.radians(pitch_deg)
    q = quat_from_euler(0.0, th, 0.0)
    v_b = (airspeed_mps * math.cos(th), 0.0, airspeed_mps * math.sin(th))
    x = vehicle.initial_state((0.0, 0.0, -30.0), q, v_b)
    u = np.zeros(vehicle.nu)
    rho = isa(vehicle.params.environment.home_altitude_m + 30.0, vehicle.params.environment.temperature_offset_K)[0]
    fwd = [k for k, r in enumerate(vehicle.params.rotors) if np.asarray(r.axis, float)[0] > 0.9]
    for k in fwd:
        a = vehicle._model[1][k, 3:12].reshape(3, 3)
        w, i, v = rotor_steady_state(vehicle, k, thrust_N / len(fwd), a.T @ np.asarray(v_b), rho)
        x[13 + k], x[13 + vehicle.n_rotors + k], u[k] = i, w, v
    return x, u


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
    ap = cli.ArgumentParser(prog="python -m sitl.demo", description=__doc__.splitlines()[0])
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
