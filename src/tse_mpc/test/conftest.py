"""Shared fixtures of the tse_mpc node tests."""
from __future__ import annotations

import pytest

from tse_bringup.testing.ros_processes import claim_domain_id


@pytest.fixture(scope='module')
def domain():
    """A ROS_DOMAIN_ID of its own for one test module's node processes."""
    lease = claim_domain_id(50, 59)
    yield lease.domain_id
    lease.release()
