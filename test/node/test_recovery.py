"""Recovery over DDS (issue 9): reset_fault refused while the spindle stands, deactivate/activate re-arms the
watchdog (no "missing samples" at once), and the stamp time base's wall-clock liveness ramps and says so."""
import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rosutil import Probe, isolated_env, scenario, start, stop
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from fts_control.ros import qos, stamps

pytestmark = pytest.mark.node
TS_NS = 100_000
W = 2 * math.pi * 2.0            # 120 rpm


def enc_msg(k, y):
    m = JointState(name=["fts_z", "fts_z_true"], position=[y, y])
    stamps.set_stamp(m.header.stamp, k * TS_NS)
    return m


def spindle_msg(k, th, w):
    m = JointState(name=["spindle"], position=[th % (2 * math.pi)], velocity=[w])
    stamps.set_stamp(m.header.stamp, k * TS_NS)
    return m


#: the wall-clock liveness watchdog of this test: long enough that a loaded host never starves the stream that
#: long while the test drives it (at 3 s, two CPU hogs and two other suites beside it latched a fault mid-run)
LIVENESS = 15.0


def test_reset_refused_while_stopped_reactivation_and_liveness():
    env = isolated_env()
    proc = start("fts_control.ros.controller_node", ["--ros-args", "--params-file", scenario(),
                                                     "-p", f"safety.liveness_timeout:={LIVENESS}"], env)
    probe = Probe(env)
    try:
        diag, got = {}, []
        probe.node.create_subscription(
            DiagnosticArray, "/diagnostics",
            lambda m: diag.update({kv.key: kv.value for st in m.status if st.name.endswith("controller")
                                   for kv in st.values}), qos.QOS_DIAG)
        probe.node.create_subscription(JointState, "command", lambda m: got.append(m), qos.QOS_SAMPLES)
        pub_e = probe.node.create_publisher(JointState, "encoder", qos.QOS_SAMPLES)
        pub_s = probe.node.create_publisher(JointState, "spindle", qos.QOS_STATE)
        assert probe.spin_until(lambda: pub_e.get_subscription_count() > 0 and pub_s.get_subscription_count() > 0
                                and probe.node.count_publishers("command") > 0, 30)
        k, th = [0], [0.0]

        def run(n, w=W):
            # a perfect drive: the encoder reads the reference z(theta) = 20 um sin(20 theta) (no following error)
            for _ in range(n):
                kk = k[0]
                if kk % 10 == 0:
                    pub_s.publish(spindle_msg(kk, th[0], w))
                pub_e.publish(enc_msg(kk, 20e-6 * math.sin(20 * th[0])))
                k[0] += 1
                th[0] += w * 1e-4
                if kk % 100 == 99:
                    probe.spin_until(lambda kk=kk: len(got) > kk - 50, 30)
            probe.spin_until(lambda: len(got) >= k[0], 30)

        def state():
            return probe.call(GetState, "/controller/get_state", GetState.Request(), timeout=20).current_state.label

        def change(tid):
            req = ChangeState.Request()
            req.transition.id = tid
            return probe.call(ChangeState, "/controller/change_state", req, timeout=20).success

        run(500)
        assert probe.spin_until(lambda: diag.get("state") == "OK", 60), diag
        # the spindle stops: after safety.spindle_stop_time the fault latches; a reset is refused while it stands
        run(1200, 0.0)
        assert probe.spin_until(lambda: diag.get("fault_reason", "").startswith("spindle stopped"), 60), diag
        r = probe.call(Trigger, "/controller/reset_fault", Trigger.Request())
        assert not r.success and "spindle still stopped" in r.message, r.message
        run(50)                                               # it turns again: the reset is accepted
        r = probe.call(Trigger, "/controller/reset_fault", Trigger.Request())
        assert r.success, r.message
        run(300)
        assert probe.spin_until(lambda: diag.get("state") == "OK" and diag.get("output_on") == "True", 60), diag
        # deactivate, samples go on (ramped to safe), activate: no fault, output on
        assert change(Transition.TRANSITION_DEACTIVATE) and state() == "inactive"
        run(300)
        assert change(Transition.TRANSITION_ACTIVATE) and state() == "active"
        run(300)
        assert probe.spin_until(lambda: diag.get("state") == "OK" and diag.get("output_on") == "True", 60), diag
        assert int(diag["faults"]) == 1, diag
        # the stream stops (stamp time base): after safety.liveness_timeout of wall clock, a fault that says so
        assert probe.spin_until(lambda: diag.get("state") == "FAULT", LIVENESS + 120), diag
        assert "liveness_timeout" in diag["fault_reason"] and diag["output_on"] == "False", diag
        r = probe.call(Trigger, "/controller/reset_fault", Trigger.Request())
        assert not r.success and "stream stale" in r.message, r.message
    finally:
        probe.close()
        codes = stop(proc)
    assert codes == [0], proc.stdout.read()
