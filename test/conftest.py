"""Fixtures of the node-level tests: a private ROS domain per test, loopback middleware."""
from __future__ import annotations

import os

import pytest

from tse_bringup.middleware import configure_middleware
from tse_bringup.testing.ros_processes import TestNode, claim_domain_id

configure_middleware()


@pytest.fixture
def domain_id():
    """A ROS_DOMAIN_ID no other test (of this or a concurrent run) is using."""
    with claim_domain_id() as lease:
        old = os.environ.get('ROS_DOMAIN_ID')
        os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
        try:
            yield lease.domain_id
        finally:
            if old is None:
                os.environ.pop('ROS_DOMAIN_ID', None)
            else:
                os.environ['ROS_DOMAIN_ID'] = old


@pytest.fixture
def test_node(domain_id):
    """A client node in a private context on the test's domain."""
    with TestNode(domain_id) as node:
        yield node
