"""The nodes' logger (fts_control/ros/node_log.py): rclpy's record, without its source lookup; checked against
rclpy's own logger on /rosout over real DDS in one process."""
from __future__ import annotations

import pytest

from fts_control.ros.node_log import FastLog, NodeLogger

pytestmark = pytest.mark.node


def emit(logger, severity: str, message: str, **kw):
    return getattr(logger, severity)(message, **kw)          # one call site for both loggers


def test_the_record_on_rosout_is_rclpys_own(ctx):
    from rcl_interfaces.msg import Log
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    class Probe(FastLog, Node):
        pass

    node = Probe("log_probe", context=ctx)
    listener = Node("log_listener", context=ctx)
    got: list[Log] = []
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    listener.create_subscription(Log, "/rosout", lambda m: got.append(m) if m.name == "log_probe" else None, qos)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(listener)
    try:
        fast = node.get_logger()
        assert isinstance(fast, NodeLogger) and node.get_logger() is fast and fast.name == "log_probe"
        raw = super(FastLog, node).get_logger()
        assert emit(raw, "warning", "from rclpy") is True
        assert emit(fast, "warning", "from node_log") is True
        assert emit(fast, "debug", "disabled") is False            # below the logger's level: nothing at all
        assert fast.info("once", once=True) is True                 # a filter: rclpy's own, with its state
        assert fast.info("once", once=True) is False
        for _ in range(400):
            if len(got) >= 3:
                break
            ex.spin_once(timeout_sec=0.05)
        assert [m.msg for m in got] == ["from rclpy", "from node_log", "once"]
        a, b = got[0], got[1]
        assert (b.level, b.name, b.file, b.function, b.line) == (a.level, a.name, a.file, a.function, a.line)
        assert b.function == "emit" and b.file == __file__ and b.level == Log.WARN
    finally:
        ex.shutdown()
        node.destroy_node()
        listener.destroy_node()
