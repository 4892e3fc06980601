"""Fixtures shared by the loop's tests: the tail-sitter and its hover state and inputs."""
import pytest

from sitl.physics.vehicle import load_vehicle


@pytest.fixture(scope="module")
def quad():
    return load_vehicle("hybrid_quadrotor")


@pytest.fixture(scope="module")
def hover(quad):
    from sitl.physics.equilibrium import hover_state_and_inputs
    return hover_state_and_inputs(quad)
