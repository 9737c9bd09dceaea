"""ROS time stamps as integer nanoseconds (the core's time unit for stamps)."""
from typing import Any

NS_PER_S = 1_000_000_000


def stamp_ns(stamp: Any) -> int:
    return stamp.sec * NS_PER_S + stamp.nanosec


def set_stamp(stamp: Any, t_ns: int) -> None:
    stamp.sec = t_ns // NS_PER_S
    stamp.nanosec = t_ns % NS_PER_S
