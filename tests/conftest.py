import jax
import numpy as np
import pytest

from dubins_jax import Orbit, Vehicle  # noqa: E402

PAPER_X0 = (10.0, 1.0, np.pi - 0.2)
EXACT_TIME = 8.6895  # exact minimum time to join C from PAPER_X0 (r = R = 2, v = 1)


@pytest.fixture
def x64():
    """Run a test in float64."""
    with jax.enable_x64(True):
        yield


@pytest.fixture
def paper_model():
    return Vehicle(1.0, 2.0), Orbit((0.0, 0.0), 2.0)


@pytest.fixture(scope="session")
def paper_plan():
    """The shooting plan from the paper's start (computed once per session)."""
    from dubins_jax.config import Config
    from dubins_jax.study import nominal_plan
    return nominal_plan(Config())


def rk4(f, s, u, dt, substeps):
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(s, u)
        k2 = f(s + 0.5 * h * k1, u)
        k3 = f(s + 0.5 * h * k2, u)
        k4 = f(s + h * k3, u)
        s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s
