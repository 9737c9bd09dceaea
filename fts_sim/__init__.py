"""Simulated FTS plant, disturbances and spindle (no rclpy; see fts_control.ros.simulator_node for the ROS shell)."""
from .plant import BoucWen, FtsPlant
from .spindle import Spindle

__all__ = ["BoucWen", "FtsPlant", "Spindle"]
