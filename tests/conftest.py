import os
import sys

import numpy as np
import pytest

os.environ.setdefault("WARP_CACHE_PATH", os.path.expanduser("~/.cache/warp"))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="session")
def character():
    from sim.character import Character

    return Character()


@pytest.fixture(scope="session")
def shirt():
    from sim.garment import load_garment

    return load_garment()


@pytest.fixture(scope="session")
def coarse_shirt(shirt):
    """A ~500-vertex remesh: big enough to be a shirt, small enough for CPU tests."""
    from sim.garment import remesh_isotropic

    return remesh_isotropic(shirt, 4.0)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
