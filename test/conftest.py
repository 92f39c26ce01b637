"""Shared test set-up: every test process talks DDS on loopback only, on a domain of its own."""
import itertools
import os

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# A distinct domain per pytest process; ros_domain below gives each test its own one.
_BASE = 1 + os.getpid() % 50
_COUNTER = itertools.count()


def next_domain_id() -> int:
    """A domain id not used yet by this pytest process (1 to 100)."""
    return 1 + (_BASE + next(_COUNTER)) % 100


@pytest.fixture
def ros_domain(monkeypatch):
    """Set a fresh ROS_DOMAIN_ID (and local-only discovery) for this test and its children."""
    domain = next_domain_id()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return domain


@pytest.fixture
def rclpy_context(ros_domain):
    """An initialised rclpy context on the test's own domain, shut down afterwards."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    yield ctx
    rclpy.try_shutdown(context=ctx)
