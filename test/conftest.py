"""Shared fixtures. Every test process gets a ROS domain of its own (see ros_env)."""

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def rng():
    """Give a seeded generator: random inputs that are the same on every run."""
    return np.random.default_rng(20261212)


@pytest.fixture
def repo() -> Path:
    """Give the repository's root folder."""
    return REPO


def pytest_configure(config):
    # One ROS domain per test process, derived from the pid, so that parallel test runs on
    # the same machine never see each other's topics; discovery stays on this host.
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
