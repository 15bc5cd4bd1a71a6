import numpy as np
import pytest

from onboard.estimation.geometry import Geometry, PathLossModel
from onboard.estimation.samples import UavSamples
from sim.scenario import ScenarioConfig, generate


@pytest.fixture
def paper_set():
    """The paper's default scenario, five UAVs on turning legs."""
    return generate(ScenarioConfig(), seed=7)


def make_uav(uid, positions, rss, gamma=3.0, var=6.0):
    positions = np.asarray(positions, dtype=float)
    return UavSamples(uid, np.arange(len(positions), dtype=float), positions, np.asarray(rss, float), gamma, var)


@pytest.fixture
def model():
    return PathLossModel(p0_dbm=-10.0, d0_m=1.0)


@pytest.fixture
def geometry2():
    return Geometry((0.0, 0.0), (12000.0, 12000.0), 0.0)


@pytest.fixture
def geometry3():
    return Geometry((0.0, 0.0, 0.0), (12000.0, 12000.0, 400.0))
