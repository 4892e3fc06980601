"""hybrid-vtol-sitl's test kit: the emulator as a pytest fixture, for your own integration tests.

``pip install hybrid-vtol-sitl`` registers the pytest plugin (:mod:`sitl_testing.plugin`): a test
asks for ``sitl`` (a running emulator) and ``gcs`` (a connected pymavlink ground station), and
waits on sim time.  The same classes work without pytest::

    from sitl_testing import Sitl, Gcs
    with Sitl("hybrid_quadrotor") as sim, Gcs(sim.gcs_url, sim) as gcs:
        gcs.connect()
        gcs.arm()
        ...

See docs/testing-your-ground-station.md.
"""
from sitl_testing.emulator import Sitl, SitlError, free_tcp_port, free_udp_port
from sitl_testing.gcs import Gcs, SimTimeout, mavlink, mavutil, wait_until

__all__ = ["Sitl", "SitlError", "Gcs", "SimTimeout", "wait_until", "free_udp_port", "free_tcp_port", "mavlink", "mavutil"]
