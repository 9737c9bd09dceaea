"""Two cells in one domain: two FTS axes on one spindle, and a clock per cell.

Every wait is for an event (an iteration's metrics, a process ending, a clock reading) under a
generous overall bound; nothing waits for a window of wall time.
"""
import os

import pytest
from rosutil import Probe, isolated_env, start, stop

from fts_control.core import params as P
from fts_control.ros import two_axes
from fts_control.tools.experiment import run

ITER = 3
TIMEOUT = 900.0          # overall bound of a run: only a failure waits this long
#: the x axis's own tool path (another tool on the same spindle): half the stroke, 10 undulations per revolution
X_PATH = {"reference.amplitude": 1.0e-5, "reference.cycles_per_rev": 10}


def _domain():
    d = os.environ.get("FTS_TEST_DOMAIN")
    return int(d) if d else None


def _yaml(path, values):
    lines = ["/**:", "  ros__parameters:"] + [f"    {k}: {v!r}" for k, v in values.items()]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def offline(overrides):
    return list(run(P.load("nominal", overrides={"law": "ilc_asmc", **overrides}), ITER))


def test_two_axes_on_one_spindle_track_as_offline(tmp_path):
    """One spindle source (the z drive), two controllers with their own tool paths and learned signals:
    each axis's per-iteration numbers are the offline experiment's for its own path."""
    refs = {"fts_z": offline({}), "fts_x": offline(X_PATH)}
    env = isolated_env(_domain())
    x_file = _yaml(tmp_path / "x_axis.yaml", X_PATH)
    # a starved test host (2 cores shared with other runs) can hold one process for seconds while the other
    # axis starts: the liveness watchdog is not what this test is about
    # axis; and each supervisor waits for the probe's metrics subscription (a short run neither starts before
    # the probe is matched nor ends before it has every iteration)
    slow = _yaml(tmp_path / "slow_host.yaml", {"safety.liveness_timeout": 60.0, "metrics_readers": 1})
    probe = Probe(env)
    got = {ns: probe.metrics(ns) for ns in two_axes.AXES}
    machine = start("fts_control.ros.two_axes", ["--iterations", str(ITER), "--params-file", slow,
                                                 "--x-params-file", x_file], env)
    spindle_publishers = [0, 0]          # the most the probe's graph showed while the machine ran
    try:
        def both_done():
            if machine.poll() is None:      # who publishes the phase: the machine's, and per axis
                seen = [probe.node.count_publishers(two_axes.SPINDLE_TOPIC),
                        sum(probe.node.count_publishers(f"/{ns}/spindle") for ns in two_axes.AXES)]
                spindle_publishers[:] = [max(a, b) for a, b in zip(spindle_publishers, seen)]
            return all(len(g) >= ITER for g in got.values()) or machine.poll() is not None
        probe.spin_until(both_done, TIMEOUT)
        probe.spin_until(lambda: all(len(g) >= ITER for g in got.values()), 60.0)
        out, _ = machine.communicate(timeout=TIMEOUT)
    finally:
        stop(machine)
        probe.close()
    assert machine.returncode == 0, out
    assert spindle_publishers == [1, 0], (spindle_publishers, out)   # one machine-wide phase, no per-axis one
    for ns, ref in refs.items():
        assert len(got[ns]) >= ITER, (ns, out)
        for m in ref:
            g = got[ns][m.iteration]
            assert g["samples"] == 5000, (ns, g)
            assert g["e_rms_true_nm"] == pytest.approx(m.e_rms_nm, rel=1e-9), (ns, out)
            assert g["e_max_true_nm"] == pytest.approx(m.e_max_nm, rel=1e-9), (ns, out)
    # their own learned signals: different paths, different errors, both learning
    for ns in two_axes.AXES:
        assert got[ns][ITER]["e_rms_true_nm"] < 0.5 * got[ns][1]["e_rms_true_nm"], (ns, got[ns])
    assert got["fts_x"][ITER]["e_rms_true_nm"] != pytest.approx(got["fts_z"][ITER]["e_rms_true_nm"], rel=0.05)
    assert "   ! " not in out, out


def _sim_time_node(probe, namespace):
    """A use_sim_time node of the cell in ``namespace``, with the remap the README gives: -r /clock:=clock."""
    import rclpy
    from rclpy.parameter import Parameter
    node = rclpy.create_node("sim_time_user", namespace=f"/{namespace}", context=probe.context,
                             cli_args=["--ros-args", "-r", "/clock:=clock"],
                             parameter_overrides=[Parameter("use_sim_time", value=True)])
    probe.executor.add_node(node)
    return node


def test_each_cell_has_its_own_clock_and_a_sim_time_node_sees_only_its_own():
    """Two namespaced cells: /clock has no publisher, /c_long/clock and /c_short/clock one each; a use_sim_time
    node in each namespace follows its own cell's sim time only (never steps back, ends at its own cell's end)."""
    env = isolated_env(_domain())
    probe = Probe(env)
    nodes = {ns: _sim_time_node(probe, ns) for ns in ("c_long", "c_short")}
    iters = {"c_long": 3, "c_short": 1}
    readings = {ns: [] for ns in nodes}
    # each simulator waits for its sim-time node's clock subscription and leaves once it has the last clock
    cells = [start("fts_control.ros.cell", ["--iterations", str(n), "--namespace", ns, "--controller", "pid",
                                            "--ros-args", "-p", "clock_readers:=1"], env)
             for ns, n in iters.items()]
    counts = {t: 0 for t in ("/clock", "/c_long/clock", "/c_short/clock")}   # the most the graph showed
    try:
        def read():
            for ns, n in nodes.items():
                t = n.get_clock().now().nanoseconds
                if t and (not readings[ns] or readings[ns][-1] != t):
                    readings[ns].append(t)
            for t in counts:
                counts[t] = max(counts[t], probe.node.count_publishers(t))
            return all(c.poll() is not None for c in cells)
        assert probe.spin_until(read, TIMEOUT)
        outs = [c.communicate(timeout=60)[0] for c in cells]
        for _ in range(50):                       # the last clock messages still in the queues
            probe.executor.spin_once(timeout_sec=0.01)
        read()
    finally:
        stop(*cells)
        for n in nodes.values():
            n.destroy_node()
        probe.close()
    assert all(c.returncode == 0 for c in cells), outs
    assert counts == {"/clock": 0, "/c_long/clock": 1, "/c_short/clock": 1}, counts
    for ns, r in readings.items():
        assert r == sorted(r), (ns, "sim time stepped back: two clocks interleaved")
    # each ends at its own cell's end: n revolutions of 0.5 s, and at most the lockstep window (1000 samples,
    # 0.1 s) the drive ran ahead of its supervisor when that ended the run
    for ns, n in iters.items():
        assert n * 0.5e9 <= readings[ns][-1] <= n * 0.5e9 + 0.1e9 + 1e6, (ns, readings[ns][-5:])
