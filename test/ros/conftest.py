"""Shared ROS fixtures: each test gets its own rclpy Context on this process's domain."""
import pytest
import rclpy
from ros_testing import DOMAIN_ID


@pytest.fixture
def context(monkeypatch):
    """An initialised rclpy Context, discovery limited to this machine; shut down after."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN_ID)
    yield ctx
    rclpy.try_shutdown(context=ctx)
