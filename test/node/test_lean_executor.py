"""The real-time loop's slow-thread executor (fts_control/ros/lean_executor.py): rclpy's semantics, its wait set
cached; checked against the stock SingleThreadedExecutor on the same node, over real DDS in one process."""
from __future__ import annotations

import pytest
from std_msgs.msg import String
from std_srvs.srv import Trigger

from fts_control.ros.inline_loop import InlineOnly
from fts_control.ros.lean_executor import LeanExecutor, give_back, take_over

pytestmark = pytest.mark.node


def _spin_until(ex, done, passes: int = 4000) -> None:
    for _ in range(passes):
        if done():
            return
        ex.spin_once(timeout_sec=0.05)
    raise AssertionError("the executor did not serve what was asked within its passes")


def test_it_serves_timers_subscriptions_services_and_clients_as_the_stock_executor(ctx):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    node = Node("lean_probe", context=ctx)
    got: list[str] = []
    ticks: list[int] = []
    never: list[str] = []
    node.create_subscription(String, "lean_topic", lambda m: got.append(m.data), 10)
    node.create_subscription(String, "lean_topic", lambda m: never.append(m.data), 10, callback_group=InlineOnly())
    node.create_timer(0.01, lambda: ticks.append(1))
    node.create_service(Trigger, "lean_srv", lambda rq, rs: (setattr(rs, "success", True), rs)[1])
    pub = node.create_publisher(String, "lean_topic", 10)
    cli = node.create_client(Trigger, "lean_srv")
    stock = SingleThreadedExecutor(context=ctx)
    stock.add_node(node)
    ex = take_over(stock, print)
    try:
        assert isinstance(ex, LeanExecutor) and node.executor is ex and not stock.get_nodes()
        _spin_until(ex, lambda: pub.get_subscription_count() >= 2 and cli.service_is_ready())
        pub.publish(String(data="a"))
        fut = cli.call_async(Trigger.Request())
        _spin_until(ex, lambda: got == ["a"] and fut.done() and len(ticks) >= 3)
        assert fut.result().success is True
        assert never == []                        # an InlineOnly entity is never taken (as with the stock one)
        # an entity made or destroyed rebuilds the cache; the destroyed one is served no more
        before = ex.rebuilds
        extra: list[str] = []
        sub = node.create_subscription(String, "lean_topic", lambda m: extra.append(m.data), 10)
        _spin_until(ex, lambda: pub.get_subscription_count() >= 3)
        pub.publish(String(data="b"))
        _spin_until(ex, lambda: extra == ["b"] and got == ["a", "b"])
        node.destroy_subscription(sub)
        pub.publish(String(data="c"))
        _spin_until(ex, lambda: got == ["a", "b", "c"])
        assert extra == ["b"] and ex.rebuilds >= before + 2
        # an idle pass times out as the stock one does
        ex.spin_once(timeout_sec=0.0)
    finally:
        give_back(ex, stock)
    assert node.executor is stock and stock.get_nodes() == [node]
    pub.publish(String(data="d"))
    _spin_until(stock, lambda: got[-1:] == ["d"])  # the stock executor serves the node again
    stock.shutdown()
    node.destroy_node()


def test_a_rclpy_without_the_helpers_keeps_the_stock_executor(ctx, monkeypatch):
    from rclpy.executors import SingleThreadedExecutor

    from fts_control.ros import lean_executor
    monkeypatch.setattr(lean_executor, "supported", lambda: False)
    said: list[str] = []
    stock = SingleThreadedExecutor(context=ctx)
    assert take_over(stock, said.append) is stock and "stock executor" in said[0]
    give_back(stock, stock)                       # nothing to give back
    stock.shutdown()
