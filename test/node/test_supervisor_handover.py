"""The composed supervisor (the real-time loop hands each iteration's end to the slow thread): the run's last
iteration is handed over once, whenever the slow thread gets to it, and no sample after it is measured."""
from __future__ import annotations

import math

import pytest

pytestmark = pytest.mark.node

TS_NS = 100_000
W = 120 * 2 * math.pi / 60                     # rad/s: 120 rpm, 5 000 samples a revolution


def test_the_last_iteration_is_handed_over_once_however_late_its_end_runs(ctx, capsys):
    from rclpy.parameter import Parameter

    from fts_control.ros.supervisor_node import SupervisorNode
    sup = SupervisorNode(context=ctx, namespace="handover", timing_columns=False, parameter_overrides=[
        Parameter("iterations", value=3), Parameter("lockstep.phase_wait", value=0.0)])
    handed: list = []
    sup.defer = handed.append                  # a slow thread that runs nothing until the end
    try:
        for k in range(6 * 5000 + 10):         # six revolutions: three more indexes than the run has
            theta = (W * k * 1e-4) % (2 * math.pi)
            if k % 50 == 0:
                sup.spindle.on_phase(theta, W, k * TS_NS)
            sup.on_sample(k * TS_NS, (50e-9 + 20e-6 * math.sin(20 * theta),) * 2)
        assert len(handed) == 3 and sup.finished and not sup.done
        assert sup.iteration == 1              # nothing closed yet: the ends have not run
        for job in handed:
            job()
        rows = [ln.split() for ln in capsys.readouterr().out.splitlines() if ln.strip()[:1].isdigit()]
        assert [int(r[0]) for r in rows] == [1, 2, 3]
        assert [m.samples for m, _ in sup.results] == [5000, 5000, 5000]
        assert sup.done                        # no simulator to stop: done at once
    finally:
        sup.destroy_node()
