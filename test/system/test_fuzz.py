"""The fuzz campaign, short: 1 000 random and malformed messages and calls from a peer, 2 kill -9 restarts.

``python -m fts_control.fuzz_report`` (:mod:`fts_control.campaign.fuzz`) runs against a cell of three
processes on a private domain of this host; its last line is JSON.  Whatever a peer sends, no node
process ends by itself, and every command of the controller stays finite, within [u_min, u_max] and
within the slew limit.  The wait is for the campaign's process to end (its own waits are for events:
a command, an answer, a metrics message), under a generous overall bound.
"""
import json
import os
import signal
import subprocess
import sys

from rosutil import ROOT, isolated_env

TIMEOUT = 1500.0          # overall bound: only a failure waits this long


def test_short_fuzz_campaign_kills_nothing_and_keeps_the_outputs_in_bounds(tmp_path):
    env = isolated_env()
    details = tmp_path / "fuzz.json"
    # its own process group: past the bound the campaign's cell goes with it (killed alone, its three node
    # processes ran on for the rest of the suite: a run beside two busy loops, 2026-12-24)
    p = subprocess.Popen([sys.executable, "-m", "fts_control.fuzz_report", "--messages", "1000", "--restarts", "2",
                          "--seed", "7", "--no-probes", "--domain", env["ROS_DOMAIN_ID"], "--details", str(details)],
                         env=env, cwd=str(ROOT), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        stdout, stderr = p.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        stdout, stderr = p.communicate()
        raise AssertionError(f"the campaign did not end within {TIMEOUT:.0f} s: {(stdout + stderr)[-3000:]}") from None
    finally:
        try:
            os.killpg(p.pid, signal.SIGKILL)  # anything of it still running (it stops its cell itself)
        except ProcessLookupError:
            pass
    out = stdout + stderr
    assert p.returncode == 0, out[-3000:]
    t = json.loads(stdout.strip().splitlines()[-1])
    found = json.loads(details.read_text())
    assert t["messages"] >= 1000 and t["calls"] > 0, t
    assert t["node_deaths"] == 0, found["node_deaths"]
    assert t["out_of_range_outputs"] == 0, found["violations"]
    assert t["slew_violations"] == 0, found["violations"]
    assert t["outputs_checked"] > 1000, t
    # both restarts done (how long each took is the campaign's measurement, not a test: README, Restart)
    assert t["restarts"] == 2, found["restarts"]
    assert t["eta_violations"] == 0, t


def test_the_inline_loop_takes_a_bounded_batch_per_wake_up_and_loses_nothing():
    """A flooded hot subscription gets at most ``max_take`` messages per wake-up (the others and the executor
    come in between); every message is still taken, once, in order."""
    from rosutil import Probe
    from sensor_msgs.msg import JointState

    from fts_control.ros import qos
    from fts_control.ros.inline_loop import InlineLoop, InlineOnly, intake, intake_values
    env = isolated_env()
    probe, peer = Probe(env, name="loop_probe"), Probe(env, name="loop_peer")
    try:
        got = []
        sub = probe.node.create_subscription(JointState, "fz_hot", got.append, qos.QOS_SAMPLES,
                                             callback_group=InlineOnly())      # the loop's alone
        pub = peer.node.create_publisher(JointState, "fz_hot", qos.QOS_SAMPLES)
        loop = InlineLoop(probe.executor, context=probe.context)
        loop.add(sub, got.append)
        assert probe.spin_until(lambda: pub.get_subscription_count() >= 1, 20.0)
        assert peer.spin_until(lambda: pub.get_subscription_count() >= 1, 20.0)
        for i in range(600):
            pub.publish(JointState(name=["fts_z"], position=[float(i)]))
        sizes: list[int] = []
        assert probe.spin_until(lambda: sizes.append(loop.poll(0.01)) or len(got) >= 600, 60.0), len(got)
        assert [m.position[0] for m in got] == [float(i) for i in range(600)]       # none lost, none twice, in order
        assert max(sizes) <= loop.max_take, max(sizes)
        assert intake(sub).taken == 600
        assert "intake.fz_hot.peak_rate" in intake_values(sub)
    finally:
        probe.close()
        peer.close()


def test_the_inline_loop_counts_a_message_that_cannot_be_taken_instead_of_raising():
    """A take that raises (bytes rmw cannot convert) is counted per topic and the loop goes on: an exception
    there used to leave the loop, and the node with it."""
    from fts_control.ros.inline_loop import InlineLoop, Intake

    class Handle:
        def __init__(self):
            self.calls = 0

        def take_message(self, mtype, raw):
            self.calls += 1
            if self.calls == 1:
                raise RuntimeError("failed to deserialize ROS message")
            return (f"msg{self.calls}", None) if self.calls <= 3 else None

    class Sub:
        topic_name, msg_type, raw = "/fz/spindle", object, False

        def __init__(self):
            self.handle = Handle()

    class Context:
        handle = None

        def ok(self):
            return True

    loop = InlineLoop(None, context=Context())             # (no executor: only the take is exercised)
    got: list = []
    stats = Intake("spindle")
    sub = Sub()
    assert loop._take(sub, got.append, loop.max_take, stats) == 3
    assert got == ["msg2", "msg3"] and stats.malformed == 1
    assert loop.errors.total == 1 and "RuntimeError" in loop.errors.summary()
