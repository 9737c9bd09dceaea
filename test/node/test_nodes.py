"""Each node alone, as its own process, against rclpy fakes of its peers (real DDS, isolated domain)."""
import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rosutil import Probe, isolated_env, scenario, start, stop
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from fts_control.ros import qos, stamps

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
        for start_k in range(0, n + 100, 100):       # windows of 100: well inside the queue depth
            for k in range(start_k, start_k + 100):
                if k % 10 == 0:
                    pub_s.publish(spindle_msg(k))
                pub_e.publish(enc_msg(k, 1e-8 * math.sin(k / 50)))
            assert probe.spin_until(lambda s=start_k: len(got) >= s + 100, 60.0), len(got)
        # the answers come in order: once the last one is here, a duplicate or an extra one would be too
        ks = [stamps.stamp_ns(m.header.stamp) // TS_NS for m in got]
        assert ks == list(range(n + 100))         # every sample, once, in order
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
        taken = [-1]                                  # the supervisor's acknowledgements (lockstep credit)
        probe.node.create_subscription(JointState, "progress", lambda m: taken.append(int(m.position[0])),
                                       qos.QOS_PROGRESS)
        assert probe.spin_until(lambda: len(bounds) >= 1, 30)   # iteration 0: arms the first boundary
        assert probe.spin_until(lambda: len(taken) > 1, 30)     # ready (-1) on `progress`
        n = int(3.5 * 5000)
        err = 50e-9
        for start_k in range(0, n, 250):
            for k in range(start_k, min(start_k + 250, n)):
                if k % 10 == 0:
                    pub_s.publish(spindle_msg(k))               # the phase message before its sample
                th = (W * k * 1e-4) % (2 * math.pi)
                pub_e.publish(enc_msg(k, 20e-6 * math.sin(20 * th) + err))   # a constant 50 nm error
            # paced by the supervisor's own acknowledgements, as the simulator is
            last = min(start_k + 250, n) - 1
            assert probe.spin_until(lambda last=last: max(taken) >= last - 300, 60), (max(taken), last)
        assert probe.spin_until(lambda: max(taken) >= n - 1 and len(bounds) >= 4 and metrics, 60), max(taken)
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
    proc = start("fts_control.ros.simulator_node", ["--ros-args", "--params-file", scenario(), "-p",
                                                   "expect_subscribers:=1", "-p", "lockstep.acknowledgers:=0"], env)
    probe = Probe(env)
    try:
        enc = []
        stale = [0]
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: stale.append(
            max([int(kv.value) for st in m.status for kv in st.values if kv.key == "stale_commands"] or [0])),
            qos.QOS_DIAG)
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
        # a command published before the simulator's reader has matched is lost (volatile): wait for the match
        assert probe.spin_until(lambda: pub_c.get_subscription_count() >= 1, 30)
        pub_c.publish(cmd(7))                                   # wrong sample: ignored (counted stale)
        assert probe.spin_until(lambda: max(stale) >= 1, 30), stale
        assert set(ks()) <= {0}
        for k in range(50):
            pub_c.publish(cmd(k))
            assert probe.spin_until(lambda k=k: k + 1 in ks(), 30.0)
            pub_c.publish(cmd(k))                               # a duplicate: no extra sample
        assert probe.spin_until(lambda: max(stale) >= 51, 30), stale   # every duplicate came and was refused
        assert set(ks()) - {0} == set(range(1, 51))             # advanced exactly once per command
        assert max(ks()) == 50
        assert enc[-1].position[1] > 0.0                        # the voltage moved the tool
        assert probe.stop_node("/simulator/stop", proc) == 0    # a stopped simulator ends by itself
    finally:
        probe.close()
        stop(proc)


def test_simulator_never_runs_more_than_the_window_ahead_of_an_acknowledger(env):
    """The lockstep credit: a slow acknowledger on `progress` holds the cell; its acknowledgement releases it."""
    window = 50
    proc = start("fts_control.ros.simulator_node", ["--ros-args", "--params-file", scenario(), "-p",
                                                   "expect_subscribers:=1", "-p", f"lockstep.ack_window:={window}",
                                                   "-p", "lockstep.acknowledger_nodes:=probe"],   # the probe acks
                 env)
    probe = Probe(env)
    try:
        enc, waiting = [], []
        pub_c = probe.node.create_publisher(JointState, "command", qos.QOS_SAMPLES)

        def answer(m):                                          # the controller: every sample answered at once
            enc.append(stamps.stamp_ns(m.header.stamp) // TS_NS)
            c = JointState(name=["fts_piezo"], position=[0.0], effort=[0.1])
            c.header.stamp = m.header.stamp
            pub_c.publish(c)
        probe.node.create_subscription(JointState, "encoder", answer, qos.QOS_SAMPLES)
        probe.node.create_subscription(JointState, "spindle", lambda m: None, qos.QOS_PHASE)
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: waiting.extend(
            st.message for st in m.status if "waiting for an acknowledger" in st.message), qos.QOS_DIAG)
        pub_p = probe.node.create_publisher(JointState, "progress", qos.QOS_PROGRESS)

        def ack(k):
            m = JointState(name=["taken"], position=[float(k)])
            m.header.frame_id = "/probe@test"
            pub_p.publish(m)
        assert probe.spin_until(lambda: pub_p.get_subscription_count() >= 1, 30)
        assert probe.spin_until(lambda: (ack(-1) or True) and len(enc) > 0, 30)     # ready: the run starts
        assert probe.spin_until(lambda: bool(waiting), 30)      # held: the simulator says so
        assert max(enc) == window - 1                           # nothing beyond the window of the ready (-1)
        ack(10)
        assert probe.spin_until(lambda: max(enc) >= 10 + window, 30)
        waiting.clear()
        assert probe.spin_until(lambda: bool(waiting), 30)
        # every sample in order; while held the simulator re-sends its last sample as a heartbeat (same stamp)
        firsts = [k for i, k in enumerate(enc) if i == 0 or k != enc[i - 1]]
        assert max(enc) == 10 + window and firsts == list(range(11 + window))
        ack(-2)                                                 # leaving: the cell runs on without it
        assert probe.spin_until(lambda: max(enc) >= 500, 30)
        assert probe.stop_node("/simulator/stop", proc) == 0
    finally:
        probe.close()
        stop(proc)


def test_controller_reports_a_boundary_it_could_not_learn(env):
    """No silent loss: the supervisor announced iteration 0 only; at the second index the controller waits
    (lockstep.wait) for the announcement of the first, then counts, logs and reports the unlearned boundary."""
    proc = start("fts_control.ros.controller_node", ["--ros-args", "--params-file", scenario(),
                                                     "-p", "lockstep.wait:=0.2", "-p", "ilc.phase_adapt:=true",
                                                     "-p", "safety.supervisor_node:=/probe"], env)
    probe = Probe(env)
    try:
        got, diags = [], []
        probe.node.create_subscription(JointState, "command", lambda m: got.append(m), qos.QOS_SAMPLES)
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diags.extend(
            {kv.key: kv.value for kv in st.values} | {"_level": st.level, "_msg": st.message}
            for st in m.status if st.name == "/controller"), qos.QOS_DIAG)
        pub_e = probe.node.create_publisher(JointState, "encoder", qos.QOS_SAMPLES)
        pub_s = probe.node.create_publisher(JointState, "spindle", qos.QOS_STATE)
        pub_b = probe.node.create_publisher(JointState, "iteration_boundary", qos.QOS_LATCHED)
        wait_matched(probe, pub_e)
        wait_matched(probe, pub_s)
        wait_matched(probe, pub_b)
        pub_b.publish(JointState(name=["iteration", "revolution", "learn"], position=[0.0, 0.0, 1.0]))
        n = 10_100                                      # two indexes: at 5000 (armed) and 10000 (not announced)
        for start_k in range(0, n, 100):
            for k in range(start_k, start_k + 100):
                if k % 50 == 0:
                    pub_s.publish(spindle_msg(k))
                pub_e.publish(enc_msg(k, 20e-6 * math.sin(20 * W * k * 1e-4)))
            assert probe.spin_until(lambda s=start_k: len(got) >= s + 100, 60.0), len(got)
        assert probe.spin_until(lambda: any(d.get("skipped_boundaries") == "1" for d in diags), 30), diags[-1:]
        d = next(d for d in diags if d.get("skipped_boundaries") == "1")
        assert d["_level"] == b"\x01" or d["_level"] == 1, d         # WARN
        assert d["learned_iterations"] == "1" and d["late_announcements"] == "1", d
        assert "announcement" in d["last_skip"], d
        # ilc.phase_adapt on: the measured phase per band, none yet (one update, no change measured after it)
        assert d["ilc_phase_deg"].split() == ["7Hz:+0", "71Hz:+0", "141Hz:+0", "283Hz:+0", "566Hz:+0",
                                              "1131Hz:+0"], d
        assert d["ilc_rollbacks"] == "0" and d["ilc_gain_cut"] == "-", d    # ilc.divergence_guard: nothing taken back
    finally:
        probe.close()
        stop(proc)
    assert "learning skipped" in proc.stdout.read()


def test_an_active_controller_without_samples_says_so(env):
    """Active 5 s without a sample (the fuzz campaign's failed restarts: every status OK): WARN naming what is
    missing, logged once; the first samples end it."""
    proc = start("fts_control.ros.controller_node", ["--ros-args", "--params-file", scenario()], env)
    probe = Probe(env)
    try:
        diags, got = [], []
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diags.extend(
            (st.level, st.message, {kv.key: kv.value for kv in st.values})
            for st in m.status if st.name == "/controller"), qos.QOS_DIAG)
        probe.node.create_subscription(JointState, "command", got.append, qos.QOS_SAMPLES)
        assert probe.spin_until(lambda: any("no_sample_for_s" in v for _, _, v in diags), 60), diags[-1:]
        lvl, msg, v = next(d for d in diags if "no_sample_for_s" in d[2])
        assert lvl in (b"\x01", 1) and "no publisher of /encoder discovered" in msg, (lvl, msg)
        assert v["encoder_publishers_in_graph"] == "0" and float(v["no_sample_for_s"]) > 5.0, v
        pub_e = probe.node.create_publisher(JointState, "encoder", qos.QOS_SAMPLES)
        pub_s = probe.node.create_publisher(JointState, "spindle", qos.QOS_PHASE)
        wait_matched(probe, pub_e)
        wait_matched(probe, pub_s)
        def send(k):
            pub_e.publish(enc_msg(k, 20e-6 * math.sin(20 * W * k * 1e-4)))

        def unanswered():
            done = {stamps.stamp_ns(m.header.stamp) for m in got}
            return [k for k in range(100) if k * TS_NS not in done]
        for k in range(0, 100):
            if k % 10 == 0:
                pub_s.publish(spindle_msg(k))
            send(k)
        for _ in range(12):         # what a loaded host lost is sent again, with its phase, as the simulator does
            if probe.spin_until(lambda: not unanswered(), 5.0):
                break
            for k in unanswered():
                pub_s.publish(spindle_msg(k - k % 10))
                send(k)
        assert not unanswered(), unanswered()[:10]
        n = len(diags)
        assert probe.spin_until(lambda: len(diags) > n + 1, 30)
        assert "no_sample_for_s" not in diags[-1][2], diags[-1]
    finally:
        probe.close()
        stop(proc)
    assert proc.stdout.read().count("no encoder sample and no publisher") == 1
