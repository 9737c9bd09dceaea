"""Fixtures of the node tests."""
import pytest
from rosutil import isolated_env


@pytest.fixture
def ctx():
    """A private rclpy context, on a domain id no other process holds (``isolated_env``), shut down at the end."""
    import rclpy
    env = isolated_env()
    c = rclpy.Context()
    rclpy.init(context=c, domain_id=int(env["ROS_DOMAIN_ID"]))
    yield c
    rclpy.shutdown(context=c)
