"""What a peer on the domain sends cannot blind or steer the cell: stamps, sources, limits, files (issue 10, items 2-5).

Each node runs as its own process; the probe is the drive (encoder and spindle publishers) and, with
publishers of its own, the peer.  Every wait is for an event (answers, a /diagnostics status), with a
generous timeout.
"""
import math
import os
import threading
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rosutil import Probe, isolated_env, scenario, start, stop
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from fts_control.core import params as P
from fts_control.core import persistence, reference
from fts_control.ros import qos, stamps

TS_NS = 100_000
W = 2 * math.pi * 2.0            # 120 rpm
PHASE_EVERY = 10                 # the probe's spindle phase: every 10 samples
WAIT = 90.0                      # s: the overall timeout of a wait for an event (a loaded host is slow)
# the probe supervises; the wall-clock liveness watchdog (3 s) is not what this file tests, and a starved host
# stopped the probe for longer between two streams of samples (test_node_mode_takes_the_phase_of_the_named_spindle_
# node_only, CI of 2026-12-24: faults 1, every answer from sample 400 on the held output)
CTL = ["--ros-args", "--params-file", scenario(), "-p", "safety.supervisor_node:=/probe",
       "-p", "safety.liveness_timeout:=60.0"]


@pytest.fixture
def env():
    # a private domain, claimed on this host (the caller's ROS_DOMAIN_ID was shared by every test of this file,
    # and another suite running at the same time could be handed the same id)
    return isolated_env()


def enc_msg(k, stamp_ns=None, y=None):
    """Sample k, on the nominal tool path (no following error: only what the test sends is wrong)."""
    if y is None:
        y = 20e-6 * math.sin(20 * ((W * k * 1e-4) % (2 * math.pi)))
    m = JointState(name=["fts_z", "fts_z_true"], position=[y, y])
    stamps.set_stamp(m.header.stamp, k * TS_NS if stamp_ns is None else stamp_ns)
    return m


def spindle_msg(k, stamp_ns=None):
    m = JointState(name=["spindle"], position=[(W * k * 1e-4) % (2 * math.pi)], velocity=[W])
    stamps.set_stamp(m.header.stamp, k * TS_NS if stamp_ns is None else stamp_ns)
    return m


class Drive:
    """The probe as the cell's drive: encoder + spindle, commands and /diagnostics collected."""

    def __init__(self, env, node_name="/controller"):
        self.probe = p = Probe(env)
        self.cmds, self.diag, self.sent = [], [], set()
        p.node.create_subscription(JointState, "command", self.cmds.append, qos.QOS_SAMPLES)
        p.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos.QOS_DIAG)
        self.pub_e = p.node.create_publisher(JointState, "encoder", qos.QOS_SAMPLES)
        self.pub_s = p.node.create_publisher(JointState, "spindle", qos.QOS_PHASE)
        self.name = node_name
        self.k = 0

    def _on_diag(self, msg):
        for st in msg.status:
            if st.name == self.name:
                self.diag.append((st.level, st.message, {kv.key: kv.value for kv in st.values}))

    def ready(self, subs=1):
        p = self.probe
        assert p.spin_until(lambda: self.pub_e.get_subscription_count() >= subs
                            and self.pub_s.get_subscription_count() >= subs, WAIT), "node did not appear"

    def samples(self, n, window=100, fake=None):
        """n more samples of the stream, each window answered before the next goes out (lockstep-like).

        ``fake(k)``: a stamp (ns) the drive's own publisher sends right after real sample k, or None.
        """
        for start_k in range(self.k, self.k + n, window):
            stop_k = min(start_k + window, self.k + n)
            for k in range(start_k, stop_k):
                if k % PHASE_EVERY == 0:
                    self.pub_s.publish(spindle_msg(k))
                self.pub_e.publish(enc_msg(k))
                self.sent.add(k * TS_NS)
                t = fake(k) if fake is not None else None
                if t is not None:
                    self.pub_e.publish(enc_msg(0, t))
            for _ in range(12):                  # unanswered samples are sent again, as the lockstep simulator does
                if self.probe.spin_until(lambda s=stop_k: self.answered(s), 5.0):
                    break
                got = {stamps.stamp_ns(m.header.stamp) for m in self.cmds}
                phase_sent = -1
                for k in range(start_k, stop_k):
                    if k * TS_NS not in got:
                        # with the phase message that covers it, as the simulator does: one dropped while the
                        # controller's graph did not name its publisher yet left the sample waiting for good
                        kp = k - k % PHASE_EVERY
                        if kp != phase_sent:
                            self.pub_s.publish(spindle_msg(kp))
                            phase_sent = kp
                        self.pub_e.publish(enc_msg(k))
            assert self.answered(stop_k), (len(self.cmds), stop_k)
        self.k += n

    def answered(self, upto):
        """Every real sample below ``upto`` answered."""
        got = {stamps.stamp_ns(m.header.stamp) for m in self.cmds}
        return all(k * TS_NS in got for k in range(max(0, upto - 200), upto) if k * TS_NS in self.sent)

    def status(self, pred, timeout=WAIT):
        """The first /diagnostics status of the node (from now on) for which pred(level, message, values)."""
        start_at = len(self.diag)
        ok = self.probe.spin_until(lambda: any(pred(*d) for d in self.diag[start_at:]), timeout)
        assert ok, self.diag[-1:] if self.diag else "no /diagnostics"
        return next(d for d in self.diag[start_at:] if pred(*d))

    def stream_until(self, pred, max_samples=4000):
        """Keep the stream going (the controller's liveness watchdog) until a new status satisfies pred."""
        start_at = len(self.diag)
        for _ in range(0, max_samples, 50):
            self.samples(50, window=50)
            hit = [d for d in self.diag[start_at:] if pred(*d)]
            if hit:
                return hit[0]
        raise AssertionError(f"no such status within {max_samples} samples: {self.diag[-1:]}")

    def set_param(self, name, value, node="/controller"):
        pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
        req = SetParameters.Request(parameters=[Parameter(name=name, value=pv)])
        return self.probe.call(SetParameters, f"{node}/set_parameters", req, timeout=20.0).results[0]

    def transition(self, tid):
        req = ChangeState.Request()
        req.transition.id = tid
        return self.probe.call(ChangeState, "/controller/change_state", req, timeout=20.0).success

    def close(self):
        self.probe.close()


def _answered_stamps(drive):
    return [stamps.stamp_ns(m.header.stamp) for m in drive.cmds]


def _out(proc):
    return proc.stdout.read() if proc.stdout else ""


# -- item 2: stamps ----------------------------------------------------------------------------------------------
def test_one_message_stamped_off_blinds_nothing(env):
    """One spindle message stamped +1000 s, one encoder sample +1 s and one -1 s, fakes 3 ms ahead: no fault."""
    proc = start("fts_control.ros.controller_node", CTL, env)
    d = Drive(env)
    try:
        d.ready()
        d.samples(300)
        d.pub_s.publish(spindle_msg(0, 10**12 + 300 * TS_NS))               # +1000 s
        d.samples(300)
        for off in (10**9, -10**9):                                         # +1 s, -1 s, from the drive itself
            d.pub_e.publish(enc_msg(0, (d.k - 1) * TS_NS + off))
        d.samples(20, fake=lambda k: (k + 30) * TS_NS)                      # a fake 3 ms ahead after each sample
        d.samples(300)
        total = d.k + 22
        lvl, msg, v = d.status(lambda lvl, msg, v: int(v.get("samples", 0)) >= total)
        assert v["state"] == "OK" and v["fault_reason"] == "", v
        assert v["rejected.stamp_ahead"] == "21" and v["rejected.stamp_backwards"] == "1", v
        assert v["rejected_inputs"] == "22" and v["samples_without_phase"] == "0", v
        assert v["phase_rejected_implausible"] == "1" and v["stamp_jumps_followed"] == "0", v
        answered = {stamps.stamp_ns(m.header.stamp) for m in d.cmds}
        assert d.sent <= answered                                           # every real sample answered
        assert all(abs(m.effort[0]) <= 10 and math.isfinite(m.effort[0]) for m in d.cmds)
    finally:
        d.close()
        assert stop(proc) == [0], _out(proc)


def test_a_restarted_drive_is_followed(env):
    """Stamps back to 0, then on consistently (a restarted simulator): followed, reported as a restarted clock."""
    proc = start("fts_control.ros.controller_node", CTL, env)
    d = Drive(env)
    try:
        d.ready()
        d.k = 50_000
        d.samples(300)
        d.k = 0
        d.samples(300)
        lvl, msg, v = d.status(lambda lvl, msg, v: int(v.get("samples", 0)) >= 600)
        assert int(v["stamp_jumps_followed"]) == 1 and int(v["phase_jumps_followed"]) == 1, v
        assert v["state"] == "FAULT" and "clock went backwards" in v["fault_reason"], v
    finally:
        d.close()
        assert stop(proc) == [0], _out(proc)


def test_the_supervisor_keeps_measuring_after_stamps_off_the_stream(env):
    proc = start("fts_control.ros.supervisor_node", ["--ros-args", "--params-file", scenario(), "-p",
                                                     "iterations:=0", "-p", "lockstep.phase_wait:=0.0"], env)
    d = Drive(env, "/supervisor")
    try:
        bounds, metrics = [], []
        d.probe.node.create_subscription(JointState, "iteration_boundary", bounds.append, qos.QOS_LATCHED)
        d.probe.node.create_subscription(JointState, "metrics", metrics.append, qos.QOS_METRICS)
        d.ready()
        taken = [-1]                                                        # its acknowledgements (credit)
        d.probe.node.create_subscription(JointState, "progress", lambda m: taken.append(int(m.position[0])),
                                         qos.QOS_PROGRESS)
        assert d.probe.spin_until(lambda: bounds and len(taken) > 1, WAIT)
        for k in range(0, 11_000):
            if k % PHASE_EVERY == 0:
                d.pub_s.publish(spindle_msg(k))
            if k == 2000:
                d.pub_s.publish(spindle_msg(0, 10**12))                         # +1000 s phase
                d.pub_e.publish(enc_msg(0, 10**12))                             # +1000 s sample
            th = (W * k * 1e-4) % (2 * math.pi)
            d.pub_e.publish(enc_msg(k, y=20e-6 * math.sin(20 * th) + 50e-9))
            if k % 250 == 249:                                              # paced as the simulator is
                assert d.probe.spin_until(lambda k=k: max(taken) >= k - 300, 60), (max(taken), k)
        assert d.probe.spin_until(lambda: len(metrics) >= 2, 90), (len(bounds), len(metrics))
        m = [dict(zip(x.name, x.position)) for x in metrics]
        assert m[0]["samples"] == 5000 and m[1]["samples"] == 5000            # nothing lost, nothing stopped
        assert m[1]["e_rms_nm"] == pytest.approx(50.0, rel=1e-6)
        lvl, msg, v = d.status(lambda lvl, msg, v: "rejected.stamp_ahead" in v)
        assert v["rejected.stamp_ahead"] == "1" and v["samples_without_phase"] == "0", v
    finally:
        d.close()
        stop(proc)


# -- item 2: sources ---------------------------------------------------------------------------------------------
def test_samples_from_another_publisher_are_dropped(env):
    proc = start("fts_control.ros.controller_node", CTL, env)
    d = Drive(env)
    try:
        peer = d.probe.node.create_publisher(JointState, "encoder", qos.QOS_SAMPLES)   # another GID
        d.ready()
        assert d.probe.spin_until(lambda: peer.get_subscription_count() >= 1, WAIT)
        d.samples(200)                                                     # the drive is learned
        fakes = 0
        for _ in range(5):
            for k in range(d.k, d.k + 40):
                peer.publish(enc_msg(0, (k + 30) * TS_NS, y=5e-5))          # plausible values, 3 ms ahead
                peer.publish(enc_msg(0, k * TS_NS, y=5e-5))                 # and on the stream's own stamps
                fakes += 2
            d.samples(40)
        lvl, msg, v = d.status(lambda lvl, msg, v: int(v.get("rejected.source", 0)) >= fakes)
        assert v["rejected.source"] == str(fakes) and v["source_check"] == "learn" and v["drive_publishers"] == "1"
        assert v["state"] == "OK" and v["rejected_inputs"] == "0", v
        assert lvl == DiagnosticStatus.WARN        # (the message names the first of the warnings: may be another)
        got = _answered_stamps(d)
        assert got == [k * TS_NS for k in range(d.k)]                       # fakes unanswered: one per real sample
        assert all(abs(m.position[0] - 20e-6 * math.sin(20 * W * k * 1e-4)) < 1e-12
                   for k, m in enumerate(d.cmds) if k % 97 == 0)
    finally:
        d.close()
        assert stop(proc) == [0], _out(proc)


def test_node_mode_takes_the_named_drive_only(env):
    """safety.source_check node: only publishers of the node named safety.drive_node (here the probe) count."""
    proc = start("fts_control.ros.controller_node", CTL + ["-p", "safety.source_check:=node",
                                                           "-p", "safety.drive_node:=/probe"], env)
    d = Drive(env)
    other = Probe(env, name="intruder")
    try:
        pub = other.node.create_publisher(JointState, "encoder", qos.QOS_SAMPLES)
        d.ready()
        assert other.spin_until(lambda: pub.get_subscription_count() >= 1, WAIT)
        for k in range(20):
            pub.publish(enc_msg(k, y=5e-5))                                 # first, before the drive: still dropped
        other.spin_until(lambda: False, 0.3)
        d.samples(200)
        lvl, msg, v = d.status(lambda lvl, msg, v: int(v.get("samples", 0)) >= 200)
        # the intruder's 20, and the drive's own until the graph named its node (then sent again)
        assert v["source_check"] == "node /probe" and int(v["rejected.source"]) >= 20, v
        assert _answered_stamps(d) == [k * TS_NS for k in range(200)]
    finally:
        other.close()
        d.close()
        assert stop(proc) == [0], _out(proc)


def test_node_mode_takes_the_phase_of_the_named_spindle_node_only(env):
    """safety.spindle_node (two axes on one spindle): the phase of that node counts, not the drive's own."""
    proc = start("fts_control.ros.controller_node", CTL + ["-p", "safety.source_check:=node",
                                                           "-p", "safety.drive_node:=/probe",
                                                           "-p", "safety.spindle_node:=/machine"], env)
    d = Drive(env)
    machine = Probe(env, name="machine")
    try:
        own, d.pub_s = d.pub_s, machine.node.create_publisher(JointState, "spindle", qos.QOS_PHASE)
        d.ready()
        assert d.probe.spin_until(lambda: own.get_subscription_count() >= 1, WAIT)
        d.samples(400)
        # (the machine's own first messages may be dropped too, until the graph names its node: counted before)
        _, _, v0 = d.status(lambda lvl, msg, v: int(v.get("samples", 0)) >= 400)
        for k in range(d.k, d.k + 200, PHASE_EVERY):      # the drive's node, first on each stamp, 1 rad off: dropped
            m = spindle_msg(k)
            m.position[0] = (m.position[0] + 1.0) % (2 * math.pi)
            own.publish(m)
        d.probe.spin_until(lambda: False, 0.3)
        d.samples(200)
        lvl, msg, v = d.status(lambda lvl, msg, v: int(v.get("samples", 0)) >= 600)
        assert v["source_check"] == "node /probe, spindle /machine", v
        assert int(v["rejected.spindle_source"]) - int(v0["rejected.spindle_source"]) == 20, (v0, v)
        assert v["phase_rejected_inconsistent"] == "0", v
        # each answer by its stamp (under load an answer may be missing or come twice: counted elsewhere)
        by_k = {stamps.stamp_ns(m.header.stamp) // TS_NS: m for m in d.cmds}
        after = [k for k in by_k if k >= 400]
        assert len(after) >= 190, sorted(after)[:10]
        off = [k for k in after
               if abs(by_k[k].position[0] - 20e-6 * math.sin(20 * ((W * k * 1e-4) % (2 * math.pi)))) > 1e-12]
        # (failed twice in full suites on 2026-12-23, every answer from 400 on off, never alone: say what it saw)
        keys = ("state", "samples", "rejected_inputs", "faults", "fault_reason")
        assert not off, ([(k, by_k[k].position[0], 20e-6 * math.sin(20 * ((W * k * 1e-4) % (2 * math.pi))))
                          for k in off[:5]], len(off), {k: v[k] for k in sorted(v) if "phase" in k or "spindle" in k
                                                        or k in keys})
    finally:
        machine.close()
        d.close()
        assert stop(proc) == [0], _out(proc)


def test_tool_path_switches_and_boundaries_come_from_the_supervisor_only(env):
    """A peer's active_tool_path ``{}`` (fuzz seed 6: the controller then tracked another path than the supervisor
    measured, 28 um rms for ten revolutions with every status OK) and its iteration_boundary are dropped; the
    supervisor's (here the probe, safety.supervisor_node), latched before the controller started, is taken."""
    d = Drive(env)
    intruder = Probe(env, name="intruder")
    try:
        sup_b = d.probe.node.create_publisher(JointState, "iteration_boundary", qos.QOS_LATCHED)
        sup_b.publish(JointState(name=["iteration", "revolution", "learn"], position=[0.0, 0.0, 1.0]))
        proc = start("fts_control.ros.controller_node", CTL, env)       # after the latched announcement
        pub_a = intruder.node.create_publisher(String, "active_tool_path", qos.QOS_LATCHED)
        pub_b = intruder.node.create_publisher(JointState, "iteration_boundary", qos.QOS_LATCHED)
        d.ready()
        assert intruder.spin_until(lambda: pub_a.get_subscription_count() >= 1
                                   and pub_b.get_subscription_count() >= 1, WAIT)
        d.samples(200)
        pub_a.publish(String(data="{}\n"))
        pub_b.publish(JointState(name=["iteration", "revolution", "learn"], position=[7.0, 7.0, 0.0]))
        # (the latched announcement comes when DDS repairs the late joiner's history: up to a heartbeat later)
        lvl, msg, v = d.stream_until(lambda lvl, msg, v: int(v.get("active_tool_path_source.rejected", 0)) >= 1
                                     and int(v.get("iteration_boundary_source.rejected", 0)) >= 1
                                     and v.get("announced_iteration") != "-1")
        assert v["supervisor_check"] == "/probe" and v.get("tool_paths_parsed") == "0", v
        assert v["announced_iteration"] == "0", str(v)          # the supervisor's 0, not the intruder's 7
        assert lvl == DiagnosticStatus.WARN and "or the supervisor dropped" in msg, msg
        d.samples(5200)                                          # past an index: the reference never moved
        off = [k for k, m in enumerate(d.cmds)
               if abs(m.position[0] - 20e-6 * math.sin(20 * ((W * k * 1e-4) % (2 * math.pi)))) > 1e-12]
        assert not off, off[:10]
    finally:
        intruder.close()
        d.close()
        assert stop(proc) == [0], _out(proc)


# -- item 3: safety limits only through a reconfigure ----------------------------------------------------------------
def test_safety_limits_change_only_through_a_reconfigure(env):
    proc = start("fts_control.ros.controller_node", CTL, env)
    d = Drive(env)
    try:
        d.ready()
        d.samples(100)
        for name, value in (("safety.slew_rate", 1e7), ("safety.safe_voltage", 10.0), ("u_max", 10.0),
                            ("u_min", -10.0), ("safety.watchdog_timeout", 1.0)):
            r = d.set_param(name, value)
            assert not r.successful and name in r.reason and "reconfigure" in r.reason, (name, r.reason)
        assert d.set_param("smc.k_n", 1400.0).successful                    # a gain is live
        assert d.transition(Transition.TRANSITION_DEACTIVATE) and d.transition(Transition.TRANSITION_CLEANUP)
        r = d.set_param("safety.safe_voltage", 0.5)
        assert r.successful, r.reason
        bad = d.set_param("safety.safe_voltage", 11.0)
        assert not bad.successful and "safety.safe_voltage" in bad.reason   # still range-checked
        assert d.transition(Transition.TRANSITION_CONFIGURE)                # configure reads it
        assert not d.set_param("safety.safe_voltage", 0.2).successful       # configured: fixed again
        assert d.transition(Transition.TRANSITION_ACTIVATE)
        d.samples(100)
        assert d.transition(Transition.TRANSITION_DEACTIVATE)               # inactive: ramps to the safe voltage
        d.samples(20)
        assert d.cmds[-1].effort[0] == pytest.approx(0.5)
    finally:
        d.close()
        assert stop(proc) == [0], _out(proc)


# -- item 4: files named in messages ---------------------------------------------------------------------------------
def _secrets():
    lines = [ln for ln in Path("/etc/passwd").read_text().splitlines() if ln.strip()]
    host = Path("/etc/hostname").read_text().strip() if Path("/etc/hostname").exists() else ""
    return lines, host


def test_no_file_outside_the_table_directories_is_read_or_echoed(env):
    lines, host = _secrets()
    ctl = start("fts_control.ros.controller_node", CTL, env)
    sup = start("fts_control.ros.supervisor_node", ["--ros-args", "--params-file", scenario(), "-p",
                                                    "iterations:=0"], env)
    d = Drive(env)
    sup_diag = []
    try:
        d.probe.node.create_subscription(
            DiagnosticArray, "/diagnostics",
            lambda m: sup_diag.extend(s for s in m.status if s.name == "/supervisor"), qos.QOS_DIAG)
        pub_a = d.probe.node.create_publisher(String, "active_tool_path", qos.QOS_LATCHED)
        pub_t = d.probe.node.create_publisher(String, "tool_path", qos.QOS_LATCHED)
        d.ready(subs=2)
        assert d.probe.spin_until(lambda: pub_a.get_subscription_count() >= 1 and pub_t.get_subscription_count() >= 1,
                                  30)
        d.samples(50)
        for name in ("/etc/passwd", "../../../../etc/hostname"):
            text = f"kind: table\ntable_file: {name}\nfrom_revolution: 3\n"
            pub_a.publish(String(data=text))
            pub_t.publish(String(data=text))
            lvl, msg, v = d.status(lambda lvl, msg, v, n=name: n in v.get("tool_path_error", ""))
            assert "outside the table directories" in v["tool_path_error"]
            assert d.probe.spin_until(lambda n=name: any(n in kv.value for s in sup_diag[-3:] for kv in s.values),
                                      30)
        everything = [kv.value for s in sup_diag for kv in s.values] + [x for *_, v in d.diag for x in v.values()]
        for ln in lines:
            assert not any(ln in x for x in everything), "a line of /etc/passwd on /diagnostics"
        d.samples(50)
    finally:
        d.close()
        codes = stop(ctl, sup)
    out = _out(ctl) + _out(sup)
    assert codes[0] == 0, out
    assert not any(ln in out for ln in lines), "a line of /etc/passwd in a log"
    assert "outside the table directories" in out
    if host:
        assert not any(host == line.strip() for line in out.splitlines())


def test_a_large_table_is_parsed_off_the_control_loop_and_a_huge_one_refused(env, tmp_path):
    n = 150_000                                                             # within the row limit
    th = [2 * math.pi * i / n for i in range(n)]
    # the nominal sine 2 um higher: the probe's samples stay within the following-error alarm after the switch
    (tmp_path / "big.csv").write_text("".join(f"{a!r},{20e-6 * math.sin(20 * a) + 2e-6!r}\n" for a in th))
    (tmp_path / "huge.csv").write_text("0.0,0.0\n" * (10**6))             # 10^6 rows: refused
    proc = start("fts_control.ros.controller_node", CTL + ["-p", f"reference.table_dirs:={tmp_path}"], env)
    d = Drive(env)
    try:
        pub_a = d.probe.node.create_publisher(String, "active_tool_path", qos.QOS_LATCHED)
        d.ready()
        assert d.probe.spin_until(lambda: pub_a.get_subscription_count() >= 1, WAIT)
        d.samples(100)
        pub_a.publish(String(data="kind: table\ntable_file: huge.csv\nfrom_revolution: 1\n"))
        lvl, msg, v = d.stream_until(lambda lvl, msg, v: "huge.csv" in v.get("tool_path_error", ""))
        assert "more than" in v["tool_path_error"]                         # rows or bytes
        pub_a.publish(String(data="kind: table\ntable_file: big.csv\nfrom_revolution: 1\n"))
        # answered while it is parsed; done within the revolution (the index at sample 5000)
        d.stream_until(lambda lvl, msg, v: v.get("tool_paths_parsed") == "2" and "tool_path_parsing" not in v
                       and "tool_path_error" not in v, max_samples=4900 - d.k)
        d.samples(5100 - d.k + 100)                                         # crosses the index: the switch
        lvl, msg, v = d.status(lambda lvl, msg, v: int(v.get("samples", 0)) >= d.k)
        # (the stream must stop here: the probe's samples do not follow the commands, so past the switch the +2 um
        # error winds the law up to the clamp. Stopped, a test process starved for 3 s lets the liveness watchdog
        # latch "stale" before the status comes (a hog run at load 12): that alarm is the stopped stream's)
        assert v["state"] == "OK" or "no encoder sample" in v["fault_reason"], v["fault_reason"]
        after = [m for m in d.cmds if stamps.stamp_ns(m.header.stamp) == 5050 * TS_NS]
        th = (W * 5050 * 1e-4) % (2 * math.pi)
        assert after and after[0].position[0] == pytest.approx(20e-6 * math.sin(20 * th) + 2e-6, abs=1e-9)
        before = [m for m in d.cmds if stamps.stamp_ns(m.header.stamp) == 4950 * TS_NS]
        th = (W * 4950 * 1e-4) % (2 * math.pi)
        assert before[0].position[0] == pytest.approx(20e-6 * math.sin(20 * th), abs=1e-12)   # the sine until then
    finally:
        d.close()
        codes = stop(proc)
    out = _out(proc)
    assert codes == [0], out
    assert "switches in at the next index" in out


# -- item 5: persistence ----------------------------------------------------------------------------------------------
def _fingerprint():
    p = P.load("nominal", node="controller")
    return p, persistence.fingerprint(p, reference.build(p).fingerprint)


def test_an_implausible_learned_signal_is_refused_and_moved_aside(env, tmp_path):
    p, fp = _fingerprint()
    path = tmp_path / "learned.bin"
    n = p["samples_per_iteration"]
    persistence.save(path, [2e5 if i % 2 else -2e5 for i in range(n)], 1.0, 50, fp)   # valid checksum
    assert persistence.load(path, fp) is not None                                     # well formed...
    proc = start("fts_control.ros.controller_node", CTL + ["-p", f"persistence.path:={path}"], env)
    d = Drive(env)
    try:
        d.ready()
        d.samples(200)
        lvl, msg, v = d.stream_until(lambda lvl, msg, v: "persistence" in v)     # (the stream on: no liveness fault)
        assert "implausible for the plant" in v["persistence"] and v["learned_iterations"] == "0", v
        assert lvl == DiagnosticStatus.WARN and msg.startswith("persistence:")
    finally:
        d.close()
        assert stop(proc) == [0], _out(proc)
    assert list(tmp_path.glob("learned.bin.rejected-*"))


@pytest.mark.parametrize("case", ["fifo", "missing_directory"])
def test_persistence_faults_are_reported_with_the_true_reason(env, tmp_path, case):
    path = tmp_path / "learned.bin"
    if case == "fifo":
        os.mkfifo(path)
        want = "a FIFO"
    else:
        path = tmp_path / "absent" / "learned.bin"      # as root no mode bit stops a write: a missing directory
        want = "No such file or directory"
    proc = start("fts_control.ros.controller_node", CTL + ["-p", f"persistence.path:={path}"], env)
    d = Drive(env)
    try:
        d.ready()                                        # configure did not hang
        d.samples(5100)                                  # an index: a save is tried
        # the stream goes on meanwhile: stopped, a starved host let the liveness watchdog latch "stale" first
        lvl, msg, v = d.stream_until(lambda lvl, msg, v: want in v.get("persistence", ""))
        assert lvl == DiagnosticStatus.WARN and msg.startswith("persistence:") and want in msg, (msg, v)
        assert "bad inputs rejected" not in msg
    finally:
        d.close()
        assert stop(proc) == [0], _out(proc)
    if case == "fifo":
        assert path.exists() and not path.is_file() and not list(tmp_path.glob("*.rejected-*"))


def test_a_file_saved_after_a_path_switch_is_kept_for_that_path(env, tmp_path):
    """A controller restarted after the supervisor switched the path starts on its configured path; its file
    holds the switched path's signal (labelled with it by the saver): banked, taken up at the switch, not lost."""
    import rclpy
    from rclpy.parameter import Parameter

    from fts_control.ros import controller_node

    p, fp = _fingerprint()
    shifted = reference.build({**p, "reference.phase": 1.0})
    path = tmp_path / "learned.bin"
    n = p["samples_per_iteration"]
    u = [1e-3 * math.sin(2 * math.pi * k / n) for k in range(n)]
    persistence.save(path, u, 2.0, 12, {**fp, "tool_path": shifted.fingerprint})
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    node = controller_node.ControllerNode(context=ctx, cli_args=CTL[1:],
                                          parameter_overrides=[Parameter("persistence.path", value=str(path))])
    try:
        assert node.trigger_configure() == controller_node.TransitionCallbackReturn.SUCCESS
        assert "learned on tool path" in node.persistence_note and not node._persistence_warn, node.persistence_note
        assert not list(tmp_path.glob("learned.bin.rejected-*"))          # not refused, not moved aside
        core = node.core
        assert not any(core.ilc.u) and core.eta_hat == 2.0               # eta_hat is the law's: resumed now
        core.switch_path_now(shifted)
        assert list(core.ilc.u) == u and core.ilc.iterations == 12
    finally:
        node._close_saver()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_the_tool_path_callback_does_not_parse(env, monkeypatch):
    """The callback hands the text to the worker and returns; the switch is requested once parsing is done."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from fts_control.ros import controller_node, path_worker

    gate, entered = threading.Event(), threading.Event()
    real = reference.from_spec

    def slow(text, base):
        entered.set()
        assert gate.wait(60.0)
        return real(text, base)
    monkeypatch.setattr(path_worker.reference, "from_spec", slow)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    node = controller_node.ControllerNode(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        assert node.trigger_configure() == controller_node.TransitionCallbackReturn.SUCCESS
        node.on_active_path(String(data="kind: sine\namplitude: 1.0e-5\nfrom_revolution: 1\n"))
        assert entered.wait(60.0)                    # parsing has started, on the worker...
        assert node.paths.pending and node.core._pending_path is None      # ...and the callback has returned
        for _ in range(20):
            ex.spin_once(timeout_sec=0.01)
        assert node.core._pending_path is None       # nothing until parsing is done
        gate.set()
        t_end = time.monotonic() + 60.0
        while node.core._pending_path is None and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        assert node.core._pending_path is not None and node.core._pending_path.amplitude == 1.0e-5
        assert not node.paths.pending                # switched in at the next index (Controller.request_path)
    finally:
        gate.set()
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


# -- the lockstep credit: a peer's progress message holds nothing ---------------------------------------------
class Acker:
    """The probe as the controller (every sample answered at once) and as an acknowledger (/probe@test) of a
    lockstep simulator; ``peer``: a second node in the same process, whose publishers have other GIDs."""

    WINDOW = 50

    def __init__(self, env, *params):
        import rclpy
        args = ["--ros-args", "--params-file", scenario(), "-p", "expect_subscribers:=1",
                "-p", f"lockstep.ack_window:={self.WINDOW}", "-p", "lockstep.acknowledger_nodes:=probe"]
        for p in params:
            args += ["-p", p]
        self.proc = start("fts_control.ros.simulator_node", args, env)
        self.probe = p = Probe(env)
        self.enc, self.diag, self.acking = [-1], [], True
        self.pub_c = p.node.create_publisher(JointState, "command", qos.QOS_SAMPLES)
        self.pub_p = p.node.create_publisher(JointState, "progress", qos.QOS_PROGRESS)
        p.node.create_subscription(JointState, "encoder", self._answer, qos.QOS_SAMPLES)
        p.node.create_subscription(JointState, "spindle", lambda m: None, qos.QOS_PHASE)
        p.node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: self.diag.extend(
            (st.level, st.message, {kv.key: kv.value for kv in st.values})
            for st in m.status if st.name == "/simulator"), qos.QOS_DIAG)
        self.peer = rclpy.create_node("peer", context=p.context)
        p.executor.add_node(self.peer)
        self.peer_p = self.peer.create_publisher(JointState, "progress", qos.QOS_PROGRESS)

    def _answer(self, m):
        k = stamps.stamp_ns(m.header.stamp) // TS_NS
        c = JointState(name=["fts_piezo"], position=[0.0], effort=[0.1])
        c.header.stamp = m.header.stamp
        self.pub_c.publish(c)
        if k > self.enc[-1] and self.acking and k % 10 == 0:
            self.ack(k)
        self.enc.append(k)

    @staticmethod
    def msg(who, k):
        m = JointState(name=["taken"], position=[float(k)])
        m.header.frame_id = who
        return m

    def ack(self, k):
        self.pub_p.publish(self.msg("/probe@test", k))

    def run(self, upto, timeout=60.0):
        return self.probe.spin_until(lambda: max(self.enc) >= upto, timeout)

    def start(self):
        p = self.probe
        assert p.spin_until(lambda: self.pub_p.get_subscription_count() >= 1
                            and self.peer_p.get_subscription_count() >= 1, WAIT)
        assert p.spin_until(lambda: (self.ack(-1) or True) and max(self.enc) >= 0, WAIT)   # ready: the run starts
        assert self.run(300), max(self.enc)

    def status(self, pred, timeout=WAIT):
        start_at = len(self.diag)
        assert self.probe.spin_until(lambda: any(pred(*d) for d in self.diag[start_at:]), timeout), self.diag[-1:]
        return next(d for d in self.diag[start_at:] if pred(*d))

    def close(self):
        self.peer.destroy_node()
        self.probe.close()
        return stop(self.proc)


def test_a_peers_progress_message_holds_no_lockstep_cell(env):
    """One progress message of a peer with a new frame_id (the fuzz campaign's fake acknowledger), or with the real
    acknowledger's node name and another process (an impersonation): neither joins nor replaces; the cell runs on."""
    a = Acker(env)
    try:
        a.start()
        a.peer_p.publish(a.msg("fuzz_ack_probe", 0))                  # a stranger that would never advance
        a.peer_p.publish(a.msg("/probe@999", 0))                      # "the probe, restarted": not its publisher
        at = max(a.enc)
        assert a.run(at + 20 * a.WINDOW), (at, max(a.enc))            # not held: far more than a window on
        lvl, msg, v = a.status(lambda lvl, msg, v: int(v.get("rejected.progress", 0)) >= 2)
        assert v["acknowledgers"] == "/probe@test" and v["rejected.progress"] == "2", v
        assert v["acknowledgers_lost"] == "0" and v["progress_source_check"] == "gid", v
        assert lvl == DiagnosticStatus.WARN and "progress messages of no acknowledger dropped" in msg
    finally:
        assert a.close() == [0], _out(a.proc)


def test_an_acknowledger_that_never_advances_holds_the_cell_for_a_bounded_time(env):
    """lockstep.ack_timeout: a real acknowledger that stops advancing holds the cell that long, then no more
    (counted, WARN); when it acknowledges again it counts again."""
    a = Acker(env, "lockstep.ack_timeout:=1.0")
    try:
        a.start()
        # (on a starved host the probe itself can be late by more than the 1 s before the hang: counted from here)
        before = int(a.diag[-1][2].get("acknowledgers_timed_out", "0")) if a.diag else 0
        a.acking = False                                              # hung: it takes samples, says nothing
        at = max(a.enc)
        assert a.run(at + 20 * a.WINDOW), (at, max(a.enc))            # held ~1 s, then released
        lvl, msg, v = a.status(lambda lvl, msg, v: int(v.get("acknowledgers_timed_out", "0")) > before)
        assert lvl == DiagnosticStatus.WARN and f"{v['acknowledgers_timed_out']} acknowledgers timed out" in msg, msg
        assert v["acknowledgers_lost"] == "0" and v["rejected.progress"] == "0", v
        a.acking = True                                               # it advances again: it counts again
        lvl, msg, v = a.status(lambda lvl, msg, v: v.get("acknowledgers") == "/probe@test")
    finally:
        assert a.close() == [0], _out(a.proc)


# -- the spindle phase: one peer's message moves neither the phase nor the period -----------------------------
@pytest.mark.parametrize("sender", ["peer", "drive"])
def test_one_spindle_message_ahead_slows_nothing_and_steers_nothing(env, sender):
    """The fuzz campaign's 'spindle ahead' (one message a few samples ahead, within max_extrapolation): the
    controller took its period from it and then waited lockstep.wait for phase messages that a lockstep drive
    sends only after the answer.  Here the drive is lockstep-like (each sample after the previous answer): no
    wait times out, no message comes late, and every answer is on the reference of the drive's own phase.
    From a peer (another GID) the three are dropped by the spindle source check before the tracker sees
    them; from the spindle source's own publisher (a glitch of the drive) the tracker drops them."""
    proc = start("fts_control.ros.controller_node", CTL + ["-p", "lockstep.wait:=1.0"], env)
    d = Drive(env)
    try:
        peer = (d.probe.node.create_publisher(JointState, "spindle", qos.QOS_PHASE) if sender == "peer"
                else d.pub_s)                                                          # another GID, or the same
        d.ready()
        assert d.probe.spin_until(lambda: peer.get_subscription_count() >= 1, WAIT)
        d.samples(300)
        fakes = [spindle_msg(d.k + 5),                                # off the grid, the right angle there
                 JointState(name=["spindle"], position=[1.0], velocity=[W])]  # off the grid, any angle (fuzz)
        stamps.set_stamp(fakes[1].header.stamp, (d.k + 6) * TS_NS)
        for m in fakes:
            peer.publish(m)
        d.samples(40, window=1)
        wrong = spindle_msg(d.k)                                      # on the grid (the drive's next), 1 rad off
        wrong.position[0] = (wrong.position[0] + 1.0) % (2 * math.pi)
        peer.publish(wrong)
        d.samples(40, window=1)
        d.samples(100)
        lvl, msg, v = d.status(lambda lvl, msg, v: int(v.get("samples", 0)) >= d.k)
        assert _answered_stamps(d) == [k * TS_NS for k in range(d.k)]
        off = [k for k, m in enumerate(d.cmds)
               if abs(m.position[0] - 20e-6 * math.sin(20 * ((W * k * 1e-4) % (2 * math.pi)))) > 1e-12]
        assert v["phase_wait_timeouts"] == "0" and v["phase_late"] == "0" and not off, (v, off[:10])
        assert v["samples_without_phase"] == "0" and v["state"] == "OK", v
        assert float(v["phase_period_ms"]) == pytest.approx(PHASE_EVERY * TS_NS * 1e-6), v
        if sender == "peer":
            assert v["rejected.spindle_source"] == "3" and v["phase_rejected_inconsistent"] == "0", v
            assert v["spindle_publishers"] == "1", v
            assert lvl == DiagnosticStatus.WARN and "3 messages from another publisher" in msg, msg
        else:
            assert v["rejected.spindle_source"] == "0", v
            assert v["phase_rejected_inconsistent"] == "3", v             # every y_d from the drive's phase
            assert lvl == DiagnosticStatus.WARN and "3 phase messages off the stream dropped" in msg, msg
    finally:
        d.close()
        assert stop(proc) == [0], _out(proc)
