"""Short forward legs: arrivals from forward flight for any leg beyond the transition distance.

The tail-sitter used to depart along its wing heading and turn on the wing near the target:
it entered the arrival banked at cruise speed, drove two rotors to 0 V and spiralled into the
ground (legs of 45-60 m); the plane's ~125 m turn circle held a target 90 m abeam inside it,
and it circled.  Legs shorter than five transition distances whose target is more than 20 deg
off the heading, and any leg whose target is more than 100 deg off, now face the target
hovering first ("align"), then fly straight at it; a forward leg whose heading reference has
turned a full circle finishes in axial flight.

The leg-time model (autopilot/leg_time.py) hovers many of these legs by default; the tests that
check the wing's short legs fly them on the wing whatever it chooses (``on_the_wing``), as a
leg the model misjudges in wind is flown.
"""
import math

import pytest

from autopilot.core import Autopilot
from autopilot.fly import fly
from sitl.physics.wind import Wind, WindParams


@pytest.fixture
def on_the_wing(monkeypatch):
    """Every leg beyond the transition distance flown on the wing (the leg-time model overruled)."""
    monkeypatch.setattr(Autopilot, "_hover_faster", lambda self, pos, dist: False)

# (distance m, bearing deg relative to the initial wing heading, north)
QUADROTOR_LEGS = [(d, b) for d in (45, 60, 90) for b in (0, -45, -90, 135, 180)] + [(120, 180)]
PLANE_LEGS = [(60, -90), (90, -90), (90, 180), (150, -90)]


def _fly_leg(name, dist, bearing, alt=30.0, wind=None, duration_s=120.0):
    b = math.radians(bearing)
    target = [dist * math.cos(b), dist * math.sin(b), -alt]
    f = fly(name, [0, 0, -alt], [target], wind=wind, duration_s=duration_s)
    m = f.metrics
    print(f"\n{name} {dist} m at {bearing} deg{' in wind' if wind else ''}: crashed {f.crashed}, "
          f"final error {m['final_error_m']:.2f} m, "
          f"altitude error {m['max_altitude_error_m']:.1f} m, overshoot {m.get('overshoot_m', 0):.1f} m, "
          f"flight {m['flight_time_s']:.1f} s, phases {sorted(set(f.phases))}")
    return f


@pytest.mark.slow
@pytest.mark.parametrize("dist,bearing", QUADROTOR_LEGS)
def test_hybrid_quadrotor_short_leg(dist, bearing, on_the_wing):
    f = _fly_leg("hybrid_quadrotor", dist, bearing)
    assert f.crashed is None
    assert f.metrics["final_error_m"] < 1.0
    assert "depart" in f.phases                       # flown on the wing, not hovered across


@pytest.mark.slow
@pytest.mark.parametrize("dist,bearing", [(60, 0), (60, 90), (60, -90), (120, 180)])
def test_hybrid_quadrotor_short_leg_in_wind_and_gust(dist, bearing):
    # the wind and gust of test_fly's wind test; the 120 m turn-back used to roll inverted, and the
    # 60 m leg north (the wind across it) crashed before the true reference trims
    wind = Wind.from_params(WindParams(steady_ned_mps=(3.0, 4.0, 0.0), gust_start_s=10.0, gust_duration_s=3.0,
                                       gust_amplitude_ned_mps=(0.0, 3.0, 0.0)), 160)
    f = _fly_leg("hybrid_quadrotor", dist, bearing, wind=wind, duration_s=150)
    assert f.crashed is None and f.metrics["final_error_m"] < 1.0


def test_hybrid_quadrotor_short_leg_from_20_m():
    f = _fly_leg("hybrid_quadrotor", 60, 180, alt=20.0)
    assert f.crashed is None and f.metrics["final_error_m"] < 1.0


@pytest.mark.slow
@pytest.mark.parametrize("dist,bearing", PLANE_LEGS)
def test_hybrid_plane_short_leg(dist, bearing, on_the_wing):
    f = _fly_leg("hybrid_plane", dist, bearing, duration_s=200)
    assert f.crashed is None
    assert f.metrics["final_error_m"] < 1.0
