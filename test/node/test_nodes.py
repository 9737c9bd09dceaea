"""Each node alone, as its own process, against rclpy fakes of its peers (real DDS, isolated domain)."""
import math

import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from fts_control.ros import qos, stamps
from rosutil import Probe, isolated_env, scenario, start, stop

TS_NS = 100_000
W = 2 * math.pi * 2.0            # 120 rpm


def wait_matched(probe, pub, n=1, timeout=20.0):
    assert probe.spin_until(lambda: pub.get_subscription_count() >= n, timeout), "peer did not appear"


def enc_msg(k, y):
    m = JointState(name=["fts_z", "fts_z_true"], position=[y, y])
    stamps.set_stamp(m.header.stamp, k * TS_NS)
    return m


def spindle_msg(k):
    m = JointState(name=["spindle"], position=[(W * k * 1e-4) % (2 * math.pi)], velocity=[W])
    stamps.set_stamp(m.header.stamp, k * TS_NS)
    return m


@pytest.fixture
def env():
    return isolated_env()


def test_controller_answers_every_sample_once_in_order(env):
    proc = start("fts_control.ros.controller_node", ["--ros-args", "--params-file", scenario()], env)
    probe = Probe(env)
    try:
        got = []
        probe.node.create_subscription(JointState, "command", lambda m: got.append(m), qos.QOS_SAMPLES)
        pub_e = probe.node.create_publisher(JointState, "encoder", qos.QOS_SAMPLES)
        pub_s = probe.node.create_publisher(JointState, "spindle", qos.QOS_STATE)
        wait_matched(probe, pub_e)
        wait_matched(probe, pub_s)
        assert probe.spin_until(lambda: probe.node.count_publishers("command") > 0, 10)
        n = 3000
        for start_k in range(0, n, 100):             # windows of 100: well inside the queue depth
            for k in range(start_k, start_k + 100):
                if k % 10 == 0:
                    pub_s.publish(spindle_msg(k))
                pub_e.publish(enc_msg(k, 1e-8 * math.sin(k / 50)))
            assert probe.spin_until(lambda: len(got) >= start_k + 100, 10.0), len(got)
        probe.spin_until(lambda: False, 0.3)          # anything extra would show up now
        ks = [stamps.stamp_ns(m.header.stamp) // TS_NS for m in got]
        assert ks == list(range(n))               # every sample, once, in order
        assert all(math.isfinite(m.effort[0]) and -10 <= m.effort[0] <= 10 for m in got)
        assert got[25].position[0] == pytest.approx(20e-6 * math.sin(20 * W * 25e-4), abs=1e-12)

        # live parameter: accepted in range, refused with a reason out of range, refused if fixed
        def set_param(name, value):
            req = SetParameters.Request(parameters=[Parameter(name=name, value=value)])
            return probe.call(SetParameters, "/controller/set_parameters", req).results[0]
        ok = set_param("smc.k_n", ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=1200.0))
        assert ok.successful, ok.reason
        bad = set_param("smc.k_n", ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=-3.0))
        assert not bad.successful and "smc.k_n" in bad.reason, bad.reason
        fixed = set_param("model.b", ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=20.0))
        assert not fixed.successful
        r = probe.call(SetBool, "/controller/set_learning", SetBool.Request(data=False))
        assert r.success and "frozen" in r.message
        r = probe.call(Trigger, "/controller/reset_learning", Trigger.Request())
        assert r.success
    finally:
        probe.close()
        codes = stop(proc)
    assert codes == [0], proc.stdout.read()


def test_controller_refuses_out_of_range_parameter_at_start(env):
    proc = start("fts_control.ros.controller_node", ["--ros-args", "--params-file", scenario(),
                                                "-p", "smc.lambda1:=-4.0"], env)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert "smc.lambda1" in out and "allowed" in out


def test_supervisor_announces_one_boundary_per_revolution(env):
    proc = start("fts_control.ros.supervisor_node", ["--ros-args", "--params-file", scenario(),
                                                "-p", "iterations:=0"], env)
    probe = Probe(env)
    try:
        bounds, metrics = [], []
        probe.node.create_subscription(JointState, "iteration_boundary", lambda m: bounds.append(m),
                                       qos.QOS_LATCHED)
        probe.node.create_subscription(JointState, "metrics", lambda m: metrics.append(m), qos.QOS_METRICS)
        pub_e = probe.node.create_publisher(JointState, "encoder", qos.QOS_SAMPLES)
        pub_s = probe.node.create_publisher(JointState, "spindle", qos.QOS_STATE)
        wait_matched(probe, pub_e)
        wait_matched(probe, pub_s)
        assert probe.spin_until(lambda: len(bounds) >= 1, 10)   # iteration 0: arms the first boundary
        n = int(3.5 * 5000)
        err = 50e-9
        for start_k in range(0, n, 250):
            for k in range(start_k, min(start_k + 250, n)):
                if k % 10 == 0:
                    pub_s.publish(spindle_msg(k))
                th = (W * k * 1e-4) % (2 * math.pi)
                pub_e.publish(enc_msg(k, 20e-6 * math.sin(20 * th) + err))   # a constant 50 nm error
            probe.spin_until(lambda: False, 0.02)
        probe.spin_until(lambda: len(bounds) >= 4, 60)
        probe.spin_until(lambda: False, 0.5)
        its = [int(dict(zip(b.name, b.position))["iteration"]) for b in bounds]
        assert its == [0, 1, 2, 3]                              # exactly one per revolution
        revs = [stamps.stamp_ns(b.header.stamp) // TS_NS for b in bounds[1:]]
        assert revs == [5000, 10000, 15000]                     # at the index sample
        m = dict(zip(metrics[0].name, metrics[0].position))
        assert m["samples"] == 5000
        assert m["e_rms_nm"] == pytest.approx(50.0, rel=1e-6) and m["e_max_nm"] == pytest.approx(50.0, rel=1e-6)
        assert m["e_rms_pct"] == pytest.approx(0.25, rel=1e-6)
    finally:
        probe.close()
        stop(proc)


def test_simulator_in_lockstep_never_advances_without_a_command(env):
    proc = start("fts_control.ros.simulator_node", ["--ros-args", "--params-file", scenario(), "-p", "expect_subscribers:=1"], env)
    probe = Probe(env)
    try:
        enc = []
        probe.node.create_subscription(JointState, "encoder", lambda m: enc.append(m), qos.QOS_SAMPLES)
        probe.node.create_subscription(JointState, "spindle", lambda m: None, qos.QOS_STATE)
        pub_c = probe.node.create_publisher(JointState, "command", qos.QOS_SAMPLES)
        def ks():
            return [stamps.stamp_ns(m.header.stamp) // TS_NS for m in enc]
        assert probe.spin_until(lambda: len(enc) >= 2, 20)     # the pending sample is re-published...
        assert set(ks()) == {0}                                 # ...but never advanced without command 0
        assert enc[0].position[0] == enc[-1].position[0]        # the same reading
        enc.clear()

        def cmd(k, u=0.5):
            m = JointState(name=["fts_piezo"], position=[0.0], effort=[u])
            stamps.set_stamp(m.header.stamp, k * TS_NS)
            return m
        pub_c.publish(cmd(7))                                   # wrong sample: ignored
        probe.spin_until(lambda: False, 0.3)
        assert set(ks()) <= {0}
        for k in range(50):
            pub_c.publish(cmd(k))
            assert probe.spin_until(lambda: k + 1 in ks(), 5.0)
            pub_c.publish(cmd(k))                               # a duplicate: no extra sample
        probe.spin_until(lambda: False, 0.3)
        assert set(ks()) - {0} == set(range(1, 51))             # advanced exactly once per command
        assert max(ks()) == 50
        assert enc[-1].position[1] > 0.0                        # the voltage moved the tool
        r = probe.call(Trigger, "/simulator/stop", Trigger.Request())
        assert r.success
        assert proc.wait(timeout=15) == 0                       # a stopped simulator ends by itself
    finally:
        probe.close()
        stop(proc)
