"""Lockstep under load: the ROS cell against the offline experiment, with CPU hogs beside it.

    python -m fts_control.bench.lockstep_load [--runs 5] [--iterations 10] [--hogs 2] [--only separate,composed]

For each spindle setting (constant speed; ``spindle.ripple`` = 0.05, +-5 %) and each form of the
cell (three processes; composed in one), ``--runs`` runs of ``--iterations`` iterations with
``--hogs`` busy-loop processes (``python -c "while True: pass"``, one per core) running beside
it, started before and killed after each run.  Every run's per-iteration *true* e_max / e_rms
(the supervisor's ``metrics`` topic) must equal the offline experiment's to a relative 1e-9.

The offline reference is :func:`offline_as_cell`: the closed loop exactly as the cell computes
it, i.e. the controller and the supervisor take theta from the spindle phase *messages*
(every ``spindle_divider`` samples, second-order extrapolation, :class:`PhaseTracker`) instead
of the plant's exact angle, and the supervisor splits iterations where that theta wraps.  At
constant speed this is the offline experiment to rounding; with ripple it is the experiment with
the nodes' 200 Hz phase emulated.

Prints one line per run and a summary; the last line is JSON (``ok``, ``runs``: mode, ripple,
run, max relative deviation, samples per iteration, wall seconds).  Exit code 1 if a run
deviated or failed.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Mapping

from ..core import params as P
from ..core.controller import Controller
from ..core.metrics import ErrorAccumulator, IterationMetrics
from ..core.spindle_phase import PhaseTracker

ROOT = Path(__file__).resolve().parents[2]
REL = 1e-9


def offline_as_cell(p: Mapping[str, Any], iterations: int) -> list[IterationMetrics]:
    """Per-iteration true metrics of the cell's computation, offline (see the module docstring)."""
    from fts_sim.plant import FtsPlant

    from ..core import reference
    plant = FtsPlant(p)
    ctrl = Controller(p)
    path = reference.build(p)                     # the supervisor's own copy of the tool path
    div = p["spindle_divider"]
    ts_ns = int(round(p["sample_time"] * 1e9))
    tracker = PhaseTracker()
    acc = ErrorAccumulator()
    out: list[IterationMetrics] = []
    theta_prev = math.nan
    out_index = plant.out_index
    sp = plant.spindle
    while True:
        k = plant.k
        t_ns = k * ts_ns
        if k % div == 0:                          # the simulator's phase message of this stamp
            tracker.update(sp.theta, sp.omega, t_ns)
        tracker.select(t_ns)
        theta = tracker.at(t_ns)
        omega = tracker.omega
        y_true = plant.x[out_index]
        y = plant.measure()
        if theta < theta_prev - math.pi:          # the supervisor's boundary
            out.append(acc.result(len(out) + 1, path.peak))
            acc.reset()
            if len(out) >= iterations:
                return out
        theta_prev = theta
        u = ctrl.step(y, theta, omega)
        yd = path.eval(theta)[0]
        acc.add(y_true - yd, yd)
        plant.apply(u)


def compare(got: Mapping[int, Mapping[str, float]], ref: list[IterationMetrics]) -> tuple[float, list[int]]:
    """(largest relative deviation of true e_max / e_rms over the iterations, samples per iteration)."""
    worst = 0.0
    samples = []
    for m in ref:
        g = got.get(m.iteration)
        if g is None:
            return math.inf, samples
        samples.append(int(g["samples"]))
        for key, want in (("e_max_true_nm", m.e_max_nm), ("e_rms_true_nm", m.e_rms_nm)):
            dev = abs(g[key] - want) / max(abs(want), 1e-300)
            worst = max(worst, dev if math.isfinite(dev) else math.inf)
    return worst, samples


def start_hogs(n: int) -> list[subprocess.Popen]:
    """n busy-loop processes (one per core): the load the cell must be exact under."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def stop_hogs(hogs: list[subprocess.Popen]) -> None:
    for h in hogs:
        h.kill()
    for h in hogs:
        h.wait()


class MetricsProbe:
    """A private rclpy context and node that collects a cell's ``metrics`` (iteration -> named values)."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("lockstep_load_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def metrics(self, namespace: str) -> dict:
        from sensor_msgs.msg import JointState

        from ..ros import qos
        got: dict = {}
        self.node.create_subscription(JointState, f"/{namespace}/metrics",
                                      lambda m: got.setdefault(int(m.position[0]), dict(zip(m.name, m.position))),
                                      qos.QOS_METRICS)
        return got

    def spin_until(self, cond, timeout: float) -> bool:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if cond():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return cond()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def env_for(domain: int) -> dict:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    env.pop("ROS_STATIC_PEERS", None)
    env.setdefault("FTS_CONFIG_DIR", str(ROOT / "config"))
    return env


def run_cell(mode: str, ripple: float, iterations: int, namespace: str, domain: int, hogs: int,
             timeout: float, law: str = "ilc_asmc") -> dict[str, Any]:
    """One run of the cell with ``hogs`` busy loops beside it; the metrics it published and its output."""
    env = env_for(domain)
    args = ["--iterations", str(iterations), "--namespace", namespace, "--controller", law]
    if mode == "separate":
        args.append("--separate")
    if ripple:
        args += ["--ros-args", "-p", f"spindle.ripple:={ripple}"]
    probe = MetricsProbe(domain)
    got = probe.metrics(namespace)
    hog = start_hogs(hogs)
    t0 = time.monotonic()
    cell = subprocess.Popen([sys.executable, "-m", "fts_control.ros.cell"] + args, env=env, cwd=str(ROOT),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # the event: the last iteration's metrics (or the cell ending); the timeout only bounds a failure
        probe.spin_until(lambda: len(got) >= iterations or cell.poll() is not None, timeout)
        probe.spin_until(lambda: len(got) >= iterations, 10.0)
        wall = time.monotonic() - t0
        try:
            out, _ = cell.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            cell.kill()
            out, _ = cell.communicate()
    finally:
        stop_hogs(hog)
        if cell.poll() is None:
            cell.kill()
            cell.wait()
        probe.close()
    return {"metrics": dict(got), "output": out, "wall_s": wall, "rc": cell.returncode}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fts_control.bench.lockstep_load", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--hogs", type=int, default=2, help="busy-loop processes beside the cell (default 2)")
    ap.add_argument("--only", default="separate,composed", help="separate, composed or both (default)")
    ap.add_argument("--ripple", default="0,0.05", help="spindle.ripple values (default 0,0.05)")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default $ROS_DOMAIN_ID or 229)")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per run before it counts as failed")
    a = ap.parse_args(argv)
    env_domain = os.environ.get("ROS_DOMAIN_ID", "")
    domain = a.domain if a.domain is not None else (int(env_domain) if env_domain.isdigit() else 229)
    modes = [m for m in a.only.split(",") if m]
    ripples = [float(r) for r in a.ripple.split(",") if r]
    runs = []
    for ripple in ripples:
        p = P.load("nominal", overrides={"law": "ilc_asmc", "spindle.ripple": ripple})
        ref = offline_as_cell(p, a.iterations)
        for mode in modes:
            for i in range(1, a.runs + 1):
                ns = f"load_{mode[0]}_{int(ripple * 100)}_{i}_{os.getpid()}"
                r = run_cell(mode, ripple, a.iterations, ns, domain, a.hogs, a.timeout)
                dev, samples = compare(r["metrics"], ref)
                ok = dev <= REL and r["rc"] == 0
                runs.append({"mode": mode, "ripple": ripple, "run": i, "ok": ok, "max_rel_dev": dev,
                             "iterations": len(r["metrics"]), "samples": samples, "wall_s": round(r["wall_s"], 1),
                             "rc": r["rc"]})
                print(f"{mode:<9} ripple {ripple:4.2f} run {i}: {'OK ' if ok else 'BAD'} max rel dev {dev:.2e} "
                      f"over {len(r['metrics'])} iterations, samples {min(samples, default=0)}-"
                      f"{max(samples, default=0)}, {r['wall_s']:.1f} s with {a.hogs} hogs", flush=True)
                if not ok:
                    print("\n".join(r["output"].splitlines()[-15:]), flush=True)
    good = sum(r["ok"] for r in runs)
    print(f"# {good} of {len(runs)} runs equal the offline experiment to {REL:g} (true e_max, e_rms per iteration)")
    print(json.dumps({"ok": good == len(runs), "good": good, "total": len(runs), "rel": REL, "hogs": a.hogs,
                      "iterations": a.iterations, "runs": runs}))
    return 0 if good == len(runs) else 1


if __name__ == "__main__":
    sys.exit(main())
