"""Two FTS axes on one spindle: two cells in their own namespaces sharing one spindle-phase source.

    python -m fts_control.ros.two_axes [--iterations 10] [--x-controller ilc_asmc] [--z-controller ilc_asmc]
                                       [--x-params-file X.yaml] [--z-params-file Z.yaml] [--separate]
    ros2 launch fts_control two_axes.launch.py                          # the same with ROS 2 installed

A CNC lathe with one spindle and two tools: each axis (``fts_x``, ``fts_z``) is a whole cell (drive,
controller, supervisor) with its own encoder, command, tool path, learned signal, metrics and clock; the
spindle phase is the machine's, one topic (:data:`SPINDLE_TOPIC`) that every node of both axes reads.  The
z drive is the spindle source (it publishes the phase and starts once all :data:`SPINDLE_READERS` readers
are there); the x drive publishes none (``spindle.publish: false``) and starts once the phase stream has
begun.  Each axis runs in lockstep with its own drive; the x axis also waits for the machine's phase
messages (``lockstep.wait``), so both give the offline experiment's numbers for their own tool path.

Only the arguments are made here (:func:`axis_args`); the launch file and this runner use the same.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

#: the machine's spindle phase, one topic for both axes (absolute: outside the axes' namespaces)
SPINDLE_TOPIC = "/spindle"
#: the axes, in start order; the first is the spindle source
AXES = ("fts_z", "fts_x")
#: readers of the phase the source waits for: controller + supervisor of each axis, and the other drive
SPINDLE_READERS = 2 * len(AXES) + (len(AXES) - 1)


def axis_parameters(axis: str) -> dict:
    """The parameters that make ``axis`` the spindle source (the first of :data:`AXES`) or a follower."""
    if axis == AXES[0]:
        return {"spindle.readers": SPINDLE_READERS}
    return {"spindle.publish": False}


def axis_args(axis: str) -> list[str]:
    """ROS arguments of one axis's nodes (after ``--ros-args``): the shared spindle topic, who publishes it."""
    args = ["-r", f"spindle:={SPINDLE_TOPIC}"]
    for k, v in axis_parameters(axis).items():
        args += ["-p", f"{k}:={str(v).lower()}"]
    return args


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="two_axes", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--scenario", default="nominal")
    ap.add_argument("--params-file", action="append", default=[], help="parameter file(s) of both axes")
    for axis in ("x", "z"):
        ap.add_argument(f"--{axis}-controller", default="ilc_asmc", help=f"control law of the {axis} axis")
        ap.add_argument(f"--{axis}-params-file", action="append", default=[],
                        help=f"parameter file(s) of the {axis} axis only (its tool path, gains ...)")
    ap.add_argument("--separate", action="store_true", help="three processes per axis instead of one")
    a = ap.parse_args(argv)
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    procs = []
    try:
        for ns in AXES:
            axis = ns[-1]
            cmd = [sys.executable, "-m", "fts_control.ros.cell", "--namespace", ns, "--scenario", a.scenario,
                   "--iterations", str(a.iterations), "--controller", getattr(a, f"{axis}_controller")]
            for f in a.params_file + getattr(a, f"{axis}_params_file"):
                cmd += ["--params-file", f]
            if a.separate:
                cmd.append("--separate")
            procs.append(subprocess.Popen(cmd + ["--ros-args"] + axis_args(ns), env=env))
        while any(p.poll() is None for p in procs):
            for p in procs:
                if p.poll() not in (None, 0):
                    print(f"two_axes: an axis exited with {p.returncode}", file=sys.stderr)
                    return p.returncode
            time.sleep(0.05)
        return max(p.returncode for p in procs)
    except KeyboardInterrupt:
        return 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


if __name__ == "__main__":
    sys.exit(main())
