"""The whole cell: simulator, controller and supervisor, composed in one process or as three.

    ros2 run fts_control cell --scenario nominal --controller ilc_asmc --iterations 10
    python -m fts_control.ros.cell --separate            # three processes, as `ros2 run` of each would
    python -m fts_control.ros.cell --extra-subscribers 1  # wait for a recorder (ros2 bag record) to subscribe
    python -m fts_control.ros.cell --extra-subscribers 1 --ack-recorders 1   # ... that takes part in the credit

Composed, the three nodes share one thread and one inline WaitSet loop
(:class:`fts_control.ros.inline_loop.InlineLoop`); their messages still go over DDS topics, so
``ros2 topic echo`` and ``ros2 bag record`` see the same traffic either way.  The
supervisor prints its per-iteration table as it comes; the run ends after
``--iterations``.

Lockstep (default) is exact at any load: the simulator sends sample k+1 only after the command
for sample k came back and while no acknowledger on ``progress`` (the supervisor, a
``bag_record --ack``) is more than ``lockstep.ack_window`` samples behind.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..core import params as P


def ros_args(scenario: str, profile: str, files: list[str], law: str, iterations: int, mode: str,
             extra: list[str], extra_subscribers: int = 0, ack_recorders: int = 0) -> list[str]:
    args = ["--ros-args", "--params-file", str(P.scenario_path(scenario))]
    if profile != "tuned":
        args += ["--params-file", str(P.profile_path(profile))]
    for f in files:
        args += ["--params-file", f]
    args += ["-p", f"law:={law}", "-p", f"iterations:={iterations}", "-p", f"mode:={mode}"]
    if extra_subscribers or ack_recorders:
        # recorders: the first sample waits for them; those that acknowledge hold the cell too
        args += ["-p", f"extra_subscribers:={max(extra_subscribers, ack_recorders)}",
                 "-p", f"lockstep.acknowledgers:={1 + ack_recorders}"]
    if mode == "free_running":
        # the watchdog runs on the wall clock, with a timeout a non-real-time host can keep; nobody waits; a drive
        # that skipped a few samples (the controller late) stays on the stream: at the lockstep window of 2 samples a
        # 2-sample skip was rejected as stamp_ahead, the output held for safety.stamp_follow samples (2026-12-23)
        args += ["-p", "safety.time_base:=wall", "-p", "safety.watchdog_timeout:=0.05",
                 "-p", "safety.stamp_window:=0.001", "-p", "lockstep.wait:=0.0", "-p", "lockstep.phase_wait:=0.0"]
    return args + extra


def run_composed(args: list[str], namespace: str, loop_class: type | None = None, realtime: bool = True,
                 report: dict | None = None) -> int:
    """The three nodes in this process, one thread, one inline loop; returns the exit code.

    ``loop_class``: the loop to run them in (default :class:`~fts_control.ros.inline_loop.InlineLoop`);
    the transport benchmark passes a subclass that times the samples.  Free-running with ``realtime``
    (default): the real-time loop of :mod:`fts_control.ros.realtime` instead (the drive's sample clock,
    direct hand-over); what it measured goes into ``report``.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from . import inline_loop, process
    from .controller_node import ControllerNode, autostart
    from .simulator_node import SimulatorNode, deliver_clock, wait_for_peers
    from .supervisor_node import SupervisorNode

    rclpy.init(args=["fts_cell"] + args)
    made: list = []
    try:
        try:
            sim = SimulatorNode(namespace=namespace)
            made.append(sim)
            ctl = ControllerNode(namespace=namespace)
            made.append(ctl)
            rt = realtime and not sim.lockstep
            sup = SupervisorNode(namespace=namespace, timing_columns=not sim.lockstep)
            made.append(sup)
        except (P.ParameterError, ValueError) as exc:
            print(f"cell: {exc}", file=sys.stderr)
            return 2
        if not autostart(ctl):
            print(f"cell: controller: {ctl.config_error or 'activation refused'}", file=sys.stderr)
            return 2
        ex = SingleThreadedExecutor()
        made.append(ex)
        for n in (sim, ctl, sup):
            ex.add_node(n)
        loop = (loop_class or inline_loop.InlineLoop)(ex, log=ctl.get_logger().error)
        for n in (sim, ctl, sup):
            n.callback_errors = loop.errors      # one loop, one count, on every node's /diagnostics
        for n in (ctl, sup, sim):             # one loop, one thread: the nodes' own hot subscriptions
            for sub, handler in n.hot():
                loop.add(sub, handler)
        def tick(now: float) -> float | None:
            # (the supervisor's own tick only says ready before the start and acknowledges when idle: in one
            # loop it takes every sample in the same pass, so its every-ack_every acknowledgements suffice)
            a, b = sim.tick(now), ctl.tick(now)
            return b if b is not None and (a is None or b < a) else a
        loop.tick = tick
        if not wait_for_peers(sim, ex, poll=sup.tick):
            print("cell: the nodes (and the recorders asked for) did not discover each other", file=sys.stderr)
            return 1
        t0 = time.monotonic()
        if rt:
            from . import realtime as realtime_loop
            got = realtime_loop.run(sim, ctl, sup, ex, loop.errors, ctl.get_logger().info)
            if report is not None:
                report.update(got)
        else:
            sim.start()
            loop.run_until(lambda: sup.done or sim.done)
        wall = time.monotonic() - t0
        if not rclpy.ok():
            return 0
        for _ in range(10):
            ex.spin_once(timeout_sec=0.005)
        deliver_clock(sim)
        sup.deliver_metrics()
        if report is not None:              # per iteration: (e_rms nm, true e_rms nm) as in the table
            report["e_rms_nm"] = [[m.e_rms_nm, mt.e_rms_nm if mt else None] for m, mt in sup.results]
            report.setdefault("samples", sim.plant.k)
            report.setdefault("wall_s", wall)
        extra = "" if sim.lockstep else (f", {sim.missing_commands} missing and {sim.late_commands} late "
                                         f"commands at rate_factor {sim.p['rate_factor']}"
                                         + (", real-time loop" if rt else ""))
        print(f"# {sim.plant.k} samples in {wall:.2f} s wall: {sim.plant.k / wall:.0f} samples/s "
              f"({sim.p['mode']}, composed{extra})", flush=True)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        process.shutdown_quietly(*made)


def run_separate(args: list[str], namespace: str, env: dict | None = None) -> int:
    """The three nodes as their own processes; ends when the supervisor ends."""
    ns = ["-r", f"__ns:=/{namespace.strip('/')}"] if namespace.strip("/") else []
    py = sys.executable
    env = dict(os.environ if env is None else env)
    procs = {}
    try:
        for name, module in (("controller", "fts_control.ros.controller_node"),
                             ("simulator", "fts_control.ros.simulator_node")):
            procs[name] = subprocess.Popen([py, "-m", module] + args + ns, env=env)
        sup = subprocess.Popen([py, "-m", "fts_control.ros.supervisor_node"] + args + ns, env=env)
        procs["supervisor"] = sup
        while sup.poll() is None:
            for name in ("controller", "simulator"):
                rc = procs[name].poll()
                if rc not in (None, 0):
                    print(f"cell: {name} exited with {rc}", file=sys.stderr)
                    return rc
            time.sleep(0.05)
        return sup.returncode
    except KeyboardInterrupt:
        return 0
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def main(argv: list[str] | None = None) -> int:
    """Entry point: a SIGINT at any moment ends the run with exit code 0."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        return 0


def _main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if "--ros-args" in argv:                 # ros2 run ... --ros-args ...: passed on to every node
        i = argv.index("--ros-args")
        argv, extra = argv[:i], argv[i + 1:]
        extra = [a for a in extra if a != "--ros-args"]
    ap = argparse.ArgumentParser(prog="cell", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="nominal")
    ap.add_argument("--controller", default="ilc_asmc", choices=P.LAWS)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--profile", default="tuned")
    ap.add_argument("--params-file", action="append", default=[])
    ap.add_argument("--namespace", default="", help="namespace of the cell (one per FTS axis)")
    ap.add_argument("--mode", default="lockstep", choices=("lockstep", "free_running"))
    ap.add_argument("--separate", action="store_true", help="three processes instead of one")
    ap.add_argument("--rate-factor", type=float, default=1.0, help="free_running: pace as a fraction of real time")
    ap.add_argument("--no-realtime", action="store_true",
                    help="free_running, composed: the inline loop over DDS instead of the real-time loop")
    ap.add_argument("--extra-subscribers", type=int, default=0, metavar="N",
                    help="the first sample waits for N more subscribers (recorders: ros2 bag record, bag_record)")
    ap.add_argument("--ack-recorders", type=int, default=0, metavar="M",
                    help="M of them acknowledge on `progress` (python -m fts_control.ros.bag_record --ack): "
                         "the cell never runs more than lockstep.ack_window samples ahead of them")
    a = ap.parse_args(argv)
    try:
        args = ros_args(a.scenario, a.profile, [str(Path(f).resolve()) for f in a.params_file], a.controller,
                        a.iterations, a.mode, ["-p", f"rate_factor:={a.rate_factor}"] + extra,
                        a.extra_subscribers, a.ack_recorders)
    except P.ParameterError as exc:
        print(f"cell: {exc}", file=sys.stderr)
        return 2
    print(f"# cell: scenario {a.scenario}, controller {a.controller}, {a.iterations} iterations, "
          f"{'separate processes' if a.separate else 'composed'}, {a.mode}", flush=True)
    if a.separate:
        return run_separate(args, a.namespace)
    return run_composed(args, a.namespace, realtime=not a.no_realtime)


if __name__ == "__main__":
    sys.exit(main())
