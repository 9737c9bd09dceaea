"""ros/from_node.py: the supervisor's topics from the supervisor only (attribution by GID, held messages)."""
from types import SimpleNamespace

import pytest

from fts_control.ros import from_node
from fts_control.ros.message_info import gid_key

SUP, PEER, LATE = bytes([1] * 16), bytes([2] * 16), bytes([3] * 16)


class FakeTaker:
    available = True

    def __init__(self):
        self.queue, self.gid = [], None

    def take(self):
        if not self.queue:
            return None
        raw, g = self.queue.pop(0)
        self.gid = gid_key(g)
        return raw


class FakeNode:
    def __init__(self):
        self.graph = []             # (namespace, name, gid bytes)
        self.lookups = 0

    def create_subscription(self, msg_type, topic, cb, qos, raw=False, callback_group=None):
        return SimpleNamespace(topic_name=f"/{topic}", raw=raw)

    def create_timer(self, period, cb):
        return None

    def get_publishers_info_by_topic(self, topic):
        self.lookups += 1
        return [SimpleNamespace(node_namespace=ns, node_name=n, endpoint_gid=list(g)) for ns, n, g in self.graph]


@pytest.fixture
def rig(monkeypatch):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    t = FakeTaker()
    monkeypatch.setattr(from_node, "taker", lambda sub: t)
    clock = [0.0]
    node, got = FakeNode(), []
    ready = [True]
    f = from_node.FromNode(node, String, "active_tool_path", None, lambda m: got.append(m.data),
                           clock=lambda: clock[0], ready=lambda: ready[0])
    f.set_source("/cell/supervisor")

    def send(text, gid):
        t.queue.append((serialize_message(String(data=text)), gid))
    return SimpleNamespace(f=f, node=node, got=got, send=send, clock=clock, taker=t, ready=ready)


def test_the_sources_messages_pass_and_another_nodes_are_dropped(rig):
    rig.node.graph = [("/cell", "supervisor", SUP), ("/", "intruder", PEER)]
    rig.send("a", SUP)
    rig.send("{}", PEER)
    rig.send("b", SUP)
    assert rig.f.drain() == 2
    assert rig.got == ["a", "b"] and rig.f.rejected == 1 and not rig.f.held


def test_a_message_the_graph_does_not_name_yet_is_held_then_delivered_in_order(rig):
    rig.send("latched", LATE)
    rig.send("next", LATE)
    assert rig.f.drain() == 0 and len(rig.f.held) == 2 and rig.got == []
    rig.clock[0] += from_node.LOOKUP_PERIOD                   # the graph names it a little later
    rig.node.graph = [("/cell", "supervisor", LATE)]
    assert rig.f.drain() == 2 and rig.got == ["latched", "next"] and not rig.f.held


def test_an_endpoint_the_graph_lists_with_an_unknown_node_is_held_not_dropped(rig):
    """A CI run: the supervisor's latched announcement came while the graph listed its publisher under
    ``_NODE_NAME_UNKNOWN_`` (its node info not there yet); it was dropped as another node's, for good."""
    rig.node.graph = [("_NODE_NAMESPACE_UNKNOWN_", "_NODE_NAME_UNKNOWN_", LATE)]
    rig.send("latched", LATE)
    assert rig.f.drain() == 0 and len(rig.f.held) == 1 and rig.f.rejected == 0
    rig.clock[0] += from_node.LOOKUP_PERIOD
    rig.node.graph = [("/cell", "supervisor", LATE)]
    assert rig.f.drain() == 1 and rig.got == ["latched"] and rig.f.rejected == 0


def test_a_held_message_of_another_node_is_dropped_once_the_graph_names_it(rig):
    rig.send("{}", LATE)
    rig.f.drain()
    rig.clock[0] += from_node.LOOKUP_PERIOD
    rig.node.graph = [("/", "intruder", LATE)]
    assert rig.f.drain() == 0 and rig.got == [] and rig.f.rejected == 1 and not rig.f.held


def test_held_messages_expire_and_overflow_counted(rig):
    for i in range(from_node.HOLD_MAX + 3):
        rig.send(str(i), LATE)
    rig.f.drain()
    assert len(rig.f.held) == from_node.HOLD_MAX and rig.f.overflow == 3
    rig.clock[0] += from_node.HOLD_S + 1.0
    rig.f.drain()
    assert rig.f.expired == from_node.HOLD_MAX and not rig.f.held and rig.got == []
    assert rig.f.values("x") == {"x.taken": 0, "x.expired": from_node.HOLD_MAX, "x.overflow": 3}


def test_nothing_is_taken_while_the_owner_is_not_ready(rig):
    rig.node.graph = [("/cell", "supervisor", SUP)]
    rig.ready[0] = False
    rig.send("latched", SUP)
    assert rig.f.drain() == 0 and len(rig.taker.queue) == 1      # left in the queue, not taken and lost
    rig.ready[0] = True
    assert rig.f.drain() == 1 and rig.got == ["latched"]


def test_without_a_source_every_message_passes(rig):
    rig.f.set_source(None)
    rig.send("{}", PEER)
    assert rig.f.drain() == 1 and rig.got == ["{}"] and rig.node.lookups == 0


def test_a_handler_error_is_counted_by_the_owner_and_the_drain_goes_on(rig, monkeypatch):
    errors = []
    rig.f.on_error = lambda src, exc: errors.append((src, type(exc).__name__))
    rig.f.handler = lambda m: 1 / 0
    rig.node.graph = [("/cell", "supervisor", SUP)]
    rig.send("a", SUP)
    rig.send("b", SUP)
    assert rig.f.drain() == 2 and errors == [("/active_tool_path", "ZeroDivisionError")] * 2
