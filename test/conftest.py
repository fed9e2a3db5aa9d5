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


def pytest_collection_modifyitems(items):
    # The longest first (tools/test.sh hands tests to the two workers one at a time, so this
    # is greedy longest-first scheduling): a long test started last would leave one worker
    # idle while the other finishes it. The rest keep their order.
    def seconds(item):
        marker = item.get_closest_marker('slow')
        return marker.kwargs['seconds'] if marker is not None else 0.0
    items.sort(key=seconds, reverse=True)


_domains = itertools.count()


@pytest.fixture
def ros_domain(monkeypatch) -> int:
    """Give each test a ROS domain of its own, also for the processes it starts.

    Domains are spread by process id so that test runs in parallel on one machine do not
    share one either.
    """
    domain = 1 + (os.getpid() * 37 + next(_domains)) % 200
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    return domain
