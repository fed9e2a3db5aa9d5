"""Shared fixtures. Every test process gets a ROS domain of its own (see ros_env)."""

import itertools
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
    # Discovery stays on this host, and Fast DDS uses UDP on loopback only, so no
    # shared-memory files are left in /dev/shm by processes a test kills.
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'


#: Consecutive ROS domains that each test owns from ros_domain on (a benchmark runs its
#: cases on domains of their own: bench_viewer uses four).
DOMAIN_BLOCK = 4
_blocks = itertools.count(os.getpid())


@pytest.fixture
def ros_domain(monkeypatch) -> int:
    """Give each test ROS domains of its own, DOMAIN_BLOCK from this one on.

    The processes it starts inherit it (ROS_DOMAIN_ID). Each pytest-xdist worker draws from
    its own part of domains 1 to 200, so two tests running side by side never share one
    (the fixed domains that benchmarks once took did: bench_viewer's sim time reached
    bench_pipeline's wall-clock pipeline); within its part a worker starts at a place set
    by its process id, so that separate test runs on one machine seldom share one either.
    """
    worker = int(os.environ.get('PYTEST_XDIST_WORKER', 'gw0')[2:])
    workers = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1'))
    blocks = 200 // DOMAIN_BLOCK // workers
    domain = 1 + (worker * blocks + next(_blocks) % blocks) * DOMAIN_BLOCK
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    return domain
