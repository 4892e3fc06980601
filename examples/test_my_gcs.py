"""Integration tests of a ground station against the hybrid-vtol-sitl emulator.

Copy this file anywhere and run it with the package installed (``pip install hybrid-vtol-sitl``
registers the pytest plugin: the ``sitl`` and ``gcs`` fixtures and the ``sitl`` marker)::

    python -m pytest test_my_gcs.py

Each test gets its own emulator on free ports, on a stepped clock: sim time advances only while
a test waits, so a test takes as long as its flight needs to compute, not to fly, and flies the
same flight every time.  Replace the ``gcs`` fixture's calls with your own ground station's.
"""
from __future__ import annotations

import math
import threading

import pytest

from sitl_testing import SimTimeout, mavlink, mavutil

M_PER_DEG = 111_319.5


def offset(lat, lon, north_m, east_m):
    """The lat/lon ``north_m`` and ``east_m`` away (flat earth: fine for a few hundred metres)."""
    return lat + north_m / M_PER_DEG, lon + east_m / (M_PER_DEG * math.cos(math.radians(lat)))


def home(gcs):
    g = gcs.last["GLOBAL_POSITION_INT"]
    return g.lat / 1e7, g.lon / 1e7


def take_off(gcs, alt_m=10.0):
    gcs.arm()
    gcs.takeoff(alt_m)
    gcs.wait_altitude(alt_m, tolerance_m=0.5, sim_timeout_s=60)


def test_connect(gcs):
    """The vehicle's HEARTBEAT came (the fixture waited for it): an ArduPilot VTOL, disarmed."""
    hb = gcs.last["HEARTBEAT"]
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert gcs.armed is False
    assert gcs.landed_state == "ON_GROUND"


def test_arm_take_off_and_land(gcs, sitl):
    take_off(gcs, 10.0)
    assert gcs.mode == "QHOVER"                    # a take-off ends hovering where it climbed
    gcs.land()
    gcs.wait_landed(sim_timeout_s=60)
    truth = sitl.truth()                           # the simulator's true state, not telemetry
    assert math.hypot(truth["north_m"], truth["east_m"]) < 1.0 and not truth["crashed"]


def test_goto(gcs):
    take_off(gcs, 10.0)
    lat, lon = offset(*home(gcs), 25.0, -10.0)
    gcs.goto(lat, lon, 12.0)                       # DO_REPOSITION: GUIDED to that point
    gcs.wait_for_mode("GUIDED")
    gcs.wait_arrival(lat=lat, lon=lon, radius_m=1.0, sim_timeout_s=60)
    gcs.wait_altitude(12.0, tolerance_m=0.5)


def test_goto_by_local_setpoint(gcs):
    take_off(gcs, 10.0)
    gcs.set_mode("GUIDED")
    gcs.goto_ned(-15.0, 8.0, 10.0)                 # SET_POSITION_TARGET_LOCAL_NED, metres from home
    gcs.wait_arrival(-15.0, 8.0, radius_m=1.0, sim_timeout_s=60)


def test_mission(gcs):
    lat0, lon0 = home(gcs)
    wp1, wp2 = offset(lat0, lon0, 20.0, 0.0), offset(lat0, lon0, 20.0, 15.0)
    gcs.upload_mission([
        (mavlink.MAV_CMD_NAV_VTOL_TAKEOFF, 0, 0, 10.0),
        (*wp1, 10.0),
        (*wp2, 12.0),
        (mavlink.MAV_CMD_NAV_VTOL_LAND, *wp2, 0.0),
    ])
    gcs.arm()
    gcs.start_mission()
    gcs.wait_for_mode("AUTO")
    gcs.wait_arrival(lat=wp1[0], lon=wp1[1], radius_m=2.0, sim_timeout_s=90)
    gcs.wait_landed(sim_timeout_s=120)
    g = gcs.last["GLOBAL_POSITION_INT"]
    assert math.hypot((g.lat / 1e7 - wp2[0]) * M_PER_DEG, (g.lon / 1e7 - wp2[1]) * M_PER_DEG
                      * math.cos(math.radians(wp2[0]))) < 2.0


def test_return_to_launch(gcs, sitl):
    take_off(gcs, 10.0)
    lat, lon = offset(*home(gcs), -20.0, 20.0)
    gcs.goto(lat, lon, 10.0)
    gcs.wait_arrival(lat=lat, lon=lon, radius_m=2.0, sim_timeout_s=60)
    gcs.rtl()
    gcs.wait_for_mode("RTL")
    gcs.wait_landed(sim_timeout_s=120)
    truth = sitl.truth()
    assert math.hypot(truth["north_m"], truth["east_m"]) < 2.0


def test_parameters(gcs):
    assert gcs.set_param("WPNAV_SPEED", 6.0).param_value == pytest.approx(6.0)
    take_off(gcs, 6.0)                             # and it still flies


@pytest.mark.sitl(params={"FS_GCS_TIMEOUT": 3, "FS_GCS_ACTION": 1})
def test_gcs_failsafe_returns_home(gcs):
    """Parameters at start by the marker; the ground station goes quiet in flight: RTL."""
    take_off(gcs, 10.0)
    lat, lon = offset(*home(gcs), 30.0, 0.0)
    gcs.goto(lat, lon, 10.0)
    gcs.wait_arrival(lat=lat, lon=lon, radius_m=2.0, sim_timeout_s=60)
    gcs.stop_heartbeats()
    gcs.wait_text("GCS failsafe", sim_timeout_s=10)
    gcs.wait_for_mode("RTL", sim_timeout_s=1)
    gcs.wait_landed(sim_timeout_s=180)


@pytest.mark.sitl("hybrid_plane")
def test_the_quadplane_takes_off(gcs):
    take_off(gcs, 15.0)
    assert gcs.armed


def test_a_timeout_says_what_it_waited_for(gcs):
    with pytest.raises(SimTimeout, match=r"altitude 50 .* within 2 s of sim time.*disarmed"):
        gcs.wait_altitude(50.0, sim_timeout_s=2)


@pytest.mark.sitl(clock="paced", speedup=5)
def test_my_own_ground_station_over_its_own_link(sitl, gcs):
    """Your ground station as it runs: its own connection (the emulator's --listen port), its own
    timing, on a clock that runs by itself (here 5x real time); the test watches through ``gcs``."""
    def my_gcs(url, done):
        link = mavutil.mavlink_connection(url, source_system=250)
        link.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        link.wait_heartbeat(timeout=30)
        link.mav.command_long_send(link.target_system, link.target_component,
                                   mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        link.mav.command_long_send(link.target_system, link.target_component, mavlink.MAV_CMD_NAV_TAKEOFF,
                                   0, 0, 0, 0, math.nan, math.nan, math.nan, 8.0)
        while not done.is_set():              # a ground station keeps sending its HEARTBEAT
            link.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            done.wait(0.2)
        link.close()

    done = threading.Event()
    app = threading.Thread(target=my_gcs, args=(sitl.connect_url, done), daemon=True)
    app.start()
    try:
        gcs.wait_armed(sim_timeout_s=30)
        gcs.wait_altitude(8.0, tolerance_m=0.5, sim_timeout_s=60)
    finally:
        done.set()
        app.join(5)
