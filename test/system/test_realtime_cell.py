"""Issue 12: the composed cell free-running in the real-time loop, through the drive seam.

The cell runs as a process (``python -m fts_control.cell --mode free_running``: the simulator is
the drive behind :class:`fts_control.ros.drive.SimulatedDrive`, samples and commands go by call);
the test process is an outside subscriber, as ``ros2 topic echo`` would be.  Checked: the run ends
by itself with its table, every row carrying the timing columns (late, missing, p50 ... max), the
controller's ``/diagnostics`` carry the per-iteration timing, and an outside reader still gets the
``encoder`` and ``command`` streams (each command stamped with a sample time).  No
speed is asserted (a loaded machine only makes late samples, which the columns show); every wait
is for an event under a generous bound.
"""
import math
import re
import time

import pytest
from rosutil import Probe, isolated_env, start, stop

pytestmark = pytest.mark.system

ITER = 3
TIMEOUT = 600.0


def test_free_running_composed_cell_runs_the_realtime_loop_and_keeps_its_topics():
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from fts_control.ros import qos, stamps

    env = isolated_env()
    ns = "rt_cell"
    probe = Probe(env)
    enc, cmd, timing = [], [], {}

    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith(f"/{ns}/controller"):
                v = {kv.key: kv.value for kv in st.values}
                if "timing.iteration" in v:
                    timing[int(v["timing.iteration"])] = v
    probe.node.create_subscription(JointState, f"/{ns}/encoder", lambda m: enc.append(stamps.stamp_ns(m.header.stamp)),
                                   qos.QOS_SAMPLES)
    probe.node.create_subscription(JointState, f"/{ns}/command", lambda m: cmd.append(stamps.stamp_ns(m.header.stamp)),
                                   qos.QOS_SAMPLES)
    spd, state = [], []                     # the phase and the controller's state: published only for a reader
    def on_phase(m):
        spd.append((stamps.stamp_ns(m.header.stamp), m.position[0], m.velocity[0]))
    probe.node.create_subscription(JointState, f"/{ns}/spindle", on_phase, qos.QOS_PHASE)
    probe.node.create_subscription(JointState, f"/{ns}/controller_state",
                                   lambda m: state.append(stamps.stamp_ns(m.header.stamp)), qos.QOS_SAMPLES)
    diag = Probe(env, "diag_probe")         # its own executor: the 2 kHz streams must not starve it
    diag.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos.QOS_DIAG)

    def spin_both(cond, timeout):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end and not cond():
            probe.executor.spin_once(timeout_sec=0.005)
            for _ in range(3):
                diag.executor.spin_once(timeout_sec=0.0)
        return cond()
    cell = start("fts_control.cell", ["--mode", "free_running", "--rate-factor", "0.2", "--iterations", str(ITER),
                                      "--namespace", ns], env)
    try:
        spin_both(lambda: cell.poll() is not None, TIMEOUT)
        spin_both(lambda: len(timing) >= 1, 30.0)     # a status may still be on its way
        out, _ = cell.communicate(timeout=60)
    finally:
        stop(cell)
        probe.close()
        diag.close()
    assert cell.returncode == 0, out
    assert "real-time loop" in out, out
    header = next(ln for ln in out.splitlines() if ln.startswith("iter"))
    assert header.split()[-6:] == ["late", "miss", "p50us", "p99us", "p999us", "max_us"], out
    rows = [ln.split() for ln in out.splitlines() if re.match(r"^\s+\d+\s+\d", ln)]
    assert [int(r[0]) for r in rows] == list(range(1, ITER + 1)), out
    # a row printed before the controller's timing of it arrived shows "-" and gets a "~ iteration n timing" line
    # under it (a loaded machine delays the slow thread's status past the metrics): either way, counted per row
    late_lines = {int(m.group(1)): (m.group(2), m.group(3))
                  for m in re.finditer(r"~ iteration (\d+) timing: (\d+) late, (\d+) missing", out)}
    # an overloaded controller may end the run behind the drive: the rows it never closed say so, after the
    # last one it did (its late and missing commands are counted there)
    unmeasured = {int(m.group(1)) for m in re.finditer(r"~ iteration (\d+) timing: not measured", out)}
    assert not unmeasured or min(unmeasured) > 1 and unmeasured == set(range(min(unmeasured), ITER + 1)), out
    for r in rows:
        assert len(r) == 13, out
        if int(r[0]) in unmeasured:
            assert r[7] == "-", out
            continue
        if r[7] == "-":
            assert int(r[0]) in late_lines, out
            r[7], r[8] = late_lines[int(r[0])]
        assert r[7].isdigit() and r[8].isdigit(), out     # late and missing counted per row
    # /diagnostics at each index (the last ones may leave with the process): the table shows the controller's count
    assert 1 in timing, (sorted(timing), out)
    for r in rows:
        t = timing.get(int(r[0]))
        if t is not None and int(r[0]) not in unmeasured:
            assert int(r[7]) == int(t["timing.late"]) and int(t["timing.samples"]) > 0, (t, out)
    # the outside reader: both streams, in order, each command stamped with a sample's time
    assert len(enc) > 10 and len(cmd) > 10, (len(enc), len(cmd), out)
    assert enc == sorted(enc) and cmd == sorted(cmd)
    assert all(c % 100000 == 0 for c in cmd) and min(enc) <= max(cmd), out    # each answers a sample stamp
    # the phase every spindle_divider (50) samples, its numbers those of the stamp (120 rpm: omega 4 pi rad/s);
    # the controller's state every 10th sample
    assert len(spd) > 10 and len(state) > 10, (len(spd), len(state), out)
    assert all(t % 5_000_000 == 0 for t, _, _ in spd) and [t for t, _, _ in spd] == sorted(t for t, _, _ in spd)
    assert all(0.0 <= th < 2 * math.pi and abs(w - 4 * math.pi) < 0.01 for _, th, w in spd), spd[:5]
    for (t0, th0, w0), (t1, th1, _) in zip(spd, spd[1:]):
        assert abs((th0 + w0 * (t1 - t0) * 1e-9 - th1 + math.pi) % (2 * math.pi) - math.pi) < 1e-6, (t0, t1)
    assert state == sorted(state) and all(t % 100000 == 0 for t in state)
