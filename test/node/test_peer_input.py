"""Nothing a peer on the domain sends kills a node: each message or call that used to, one at a time.

The controller and the supervisor run as their own processes; a probe on the same isolated
domain sends what a careless or hostile peer would.  After each, the node must still be
alive and answering (a lifecycle get_state, a parameter), and an invalid lifecycle request
must be answered ``success: false`` as rclcpp answers it.
"""
import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rosutil import Probe, isolated_env, scenario, start, stop
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from fts_control.ros import qos


@pytest.fixture
def env():
    return isolated_env()


def _alive(probe, proc, name="controller"):
    assert proc.poll() is None, f"{name} died: " + (proc.stdout.read() if proc.stdout else "")
    st = probe.call(GetState, f"/{name}/get_state", GetState.Request(), timeout=20.0)
    assert st is not None
    return st.current_state.label


def _publish(probe, pub, msg, n_subs=1):
    assert probe.spin_until(lambda: pub.get_subscription_count() >= n_subs, 20.0), "node did not appear"
    pub.publish(msg)
    probe.spin_until(lambda: False, 0.3)


def test_invalid_lifecycle_requests_are_refused_not_raised(env):
    proc = start("fts_control.ros.controller_node", ["--ros-args", "--params-file", scenario()], env)
    probe = Probe(env)
    try:
        assert probe.spin_until(lambda: probe.node.count_publishers("command") > 0, 30)
        assert _alive(probe, proc) == "active"
        for tid, label in ((Transition.TRANSITION_CONFIGURE, ""), (Transition.TRANSITION_CLEANUP, ""),
                           (Transition.TRANSITION_ACTIVATE, ""), (99, ""), (0, "no_such_transition")):
            req = ChangeState.Request()
            req.transition.id, req.transition.label = tid, label
            resp = probe.call(ChangeState, "/controller/change_state", req, timeout=20.0)
            assert resp is not None and resp.success is False, (tid, label)
            assert _alive(probe, proc) == "active"
        # a valid sequence still works after the refusals
        for tid, state in ((Transition.TRANSITION_DEACTIVATE, "inactive"), (Transition.TRANSITION_ACTIVATE, "active")):
            req = ChangeState.Request()
            req.transition.id = tid
            assert probe.call(ChangeState, "/controller/change_state", req, timeout=20.0).success
            assert _alive(probe, proc) == state
    finally:
        probe.close()
        assert stop(proc) == [0]


def test_malformed_messages_do_not_kill_the_controller(env):
    proc = start("fts_control.ros.controller_node", ["--ros-args", "--params-file", scenario(),
                                                     "-p", "safety.supervisor_node:=/probe"], env)
    probe = Probe(env)
    try:
        assert probe.spin_until(lambda: probe.node.count_publishers("command") > 0, 30)
        diag = {}
        probe.node.create_subscription(
            DiagnosticArray, "/diagnostics",
            lambda m: diag.update({kv.key: kv.value for st in m.status if st.name.endswith("controller")
                                   for kv in st.values}), qos.QOS_DIAG)
        pub_b = probe.node.create_publisher(JointState, "iteration_boundary", qos.QOS_LATCHED)
        for i, it in enumerate((math.nan, math.inf, -math.inf, 1e300)):
            _publish(probe, pub_b, JointState(name=["iteration", "revolution", "learn"], position=[it, 1.0, 1.0]))
            # the event: the controller counted this refusal (on its 1 Hz /diagnostics)
            assert probe.spin_until(lambda i=i: int(diag.get("refused.iteration_boundary", 0)) >= i + 1, 60.0), diag
            assert _alive(probe, proc) == "active"
        pub_p = probe.node.create_publisher(String, "active_tool_path", qos.QOS_LATCHED)
        for text in ("kind: sine\nfrom_revolution: [1]\n", "from_revolution: .inf\n", "null", "[" * 5000,
                     "kind: table\ntable_file: /etc/passwd\nfrom_revolution: 3\n"):
            _publish(probe, pub_p, String(data=text))
            assert _alive(probe, proc) == "active"
    finally:
        probe.close()
        assert stop(proc) == [0]


def test_malformed_tool_paths_do_not_kill_the_supervisor(env):
    proc = start("fts_control.ros.supervisor_node", ["--ros-args", "--params-file", scenario()], env)
    probe = Probe(env)
    try:
        pub = probe.node.create_publisher(String, "tool_path", qos.QOS_LATCHED)
        assert probe.spin_until(lambda: pub.get_subscription_count() >= 1, 30)
        for text in ("kind: sine\nfrom_revolution: [1]\n", "[" * 5000 + "]" * 5000, "null", ".inf",
                     "kind: table\ntable_file: ../../../../etc/hostname\n", "{a: [" * 3000):
            pub.publish(String(data=text))
            probe.spin_until(lambda: False, 0.3)
            assert proc.poll() is None, "supervisor died on " + repr(text[:40])
        assert probe.spin_until(lambda: probe.node.count_publishers("metrics") > 0, 10)
    finally:
        probe.close()
        assert stop(proc) == [0]
