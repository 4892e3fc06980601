"""Sensor-suite cost: CPU time of one simulated second of every sensor model at a 1 kHz physics rate.

Run ``python -m bench.sensors``.  A 1 kHz loop hands the truth of a hovering vehicle (four
rotors at 410 rad/s) to the whole suite (``sitl.sensors.suite.SensorSuite.poll``: the IMU at its
rate, the magnetometer, barometer, GPS and airspeed sensor at theirs) every step; the figure is
the time of one simulated second, best of ``--repeats`` rounds, with the IMU at its default rate
(400 Hz) and at the physics rate (1000 Hz), and each sensor alone.  Nothing is compiled (the
models are numpy and plain floats).  It times the calling thread's CPU time by default, which
other processes on a shared machine do not inflate; ``--clock wall`` times wall-clock instead.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

CLOCKS = {"cpu": time.thread_time, "wall": time.perf_counter}
PHYSICS_HZ = 1000


def _truth():
    import numpy as np
    g = 9.80665
    return dict(f=np.array([0.0, 0.0, -g]), w=np.array([0.01, -0.02, 0.005]), rotors=np.full(4, 410.0),
                q=np.array([1.0, 0.0, 0.0, 0.0]), pos=np.array([0.0, 0.0, -10.0]), vel=np.zeros(3),
                air=np.array([0.3, 0.1, 0.0]))


def runners(imu_rate_hz: float | None = None) -> dict:
    """``{label: run(seconds)}``: the suite and each sensor alone, polled at 1 kHz."""
    from sitl.sensors.params import SensorParams
    from sitl.sensors.suite import SensorSuite

    p = SensorParams()
    if imu_rate_hz is not None:
        p = dataclasses.replace(p, imu=dataclasses.replace(p.imu, rate_hz=float(imu_rate_hz)))
    suite = SensorSuite(p, seed=1)
    x = _truth()
    steps = lambda seconds: range(int(seconds * PHYSICS_HZ))     # noqa: E731
    us = 1_000_000 // PHYSICS_HZ

    def whole(seconds):
        suite.reset()
        for k in steps(seconds):
            suite.poll(k * us, x["f"], x["w"], x["rotors"], x["q"], x["pos"], x["vel"], x["air"])

    def alone(sensor, *args):
        def run(seconds):
            sensor.reset()
            for k in steps(seconds):
                sensor.poll(k * us, *args)
        return run

    return {
        "suite": whole,
        f"imu ({suite.imu.rate_hz:g} Hz)": alone(suite.imu, x["f"], x["w"], x["rotors"]),
        f"mag ({suite.mag.rate_hz:g} Hz)": alone(suite.mag, x["q"]),
        f"baro ({suite.baro.rate_hz:g} Hz)": alone(suite.baro, float(x["pos"][2])),
        f"gps ({suite.gps.rate_hz:g} Hz, records every step)": alone(suite.gps, x["pos"], x["vel"]),
        f"airspeed ({suite.airspeed.rate_hz:g} Hz)": alone(suite.airspeed, x["air"], float(x["pos"][2])),
    }


def timed(run, seconds: float, repeats: int, clock) -> float:
    """Best CPU (or wall) time of ``run(seconds)`` over ``repeats`` rounds, per simulated second."""
    run(0.05)                                                   # warm-up: first calls, numba's isa loaded
    best = float("inf")
    for _ in range(repeats):
        t0 = clock()
        run(seconds)
        best = min(best, clock() - t0)
    return best / seconds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.sensors", description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per timing (default 5)")
    ap.add_argument("--repeats", type=int, default=3, help="timings per figure, the best is kept (default 3)")
    ap.add_argument("--clock", choices=sorted(CLOCKS), default="cpu",
                    help="cpu: CPU time of this thread (default); wall: wall-clock")
    args = ap.parse_args(argv)
    clock = CLOCKS[args.clock]
    print(f"best of {args.repeats} x {args.seconds:g} simulated s, polled at {PHYSICS_HZ} Hz, {args.clock} clock")
    print(f"{'':44s} {'ms per simulated s':>19s} {'us per step':>12s}")
    for imu_rate in (None, PHYSICS_HZ):
        label = "default rates" if imu_rate is None else f"IMU at {imu_rate} Hz"
        for name, run in runners(imu_rate).items():
            if imu_rate is not None and not (name == "suite" or name.startswith("imu")):
                continue
            t = timed(run, args.seconds, args.repeats, clock)
            print(f"{label + ': ' + name:44s} {t * 1e3:19.2f} {t * 1e6 / PHYSICS_HZ:12.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
