"""Benchmark of the cell's transport: lockstep closed-loop rate, each beside its raw rclpy baseline.

    python -m fts_control.bench.transport [--samples N] [--warmup W] [--repeat R] [--json-only]

One run measures, one after the other (never concurrently: the cell is meant for a
2-core host), each on its own ``ROS_DOMAIN_ID`` (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``)
and in its own namespace, in fresh processes:

``composed_rate``
    the cell composed in one process exactly as :func:`fts_control.ros.cell.run_composed`
    builds it (SimulatorNode + ControllerNode + SupervisorNode, one
    :class:`fts_control.ros.inline_loop.InlineLoop`; scenario ``nominal``, law ``ilc_asmc``, lockstep).
    ``run_composed`` itself runs, with its ``loop_class`` seam given a subclass of ``InlineLoop``
    for a subclass that reads the wall clock when the simulator's sample counter
    crosses W and W+N: samples per second over those N samples, warm-up excluded.
``composed_raw``
    the same form with no control maths: three bare rclpy nodes in one process, one
    ``inline_loop.InlineLoop``, ``qos.QOS_SAMPLES``: a simulator-like node publishes the encoder
    JointState (2 joints, the same pre-serialized bytes as the cell: fts_control.ros.wire), a controller-like
    node takes it inline and answers with the command JointState (1 joint, position +
    effort), the simulator-like node takes the answer and sends the next sample; a
    supervisor-like node takes every encoder sample too.  Timed over the same window.
``separate_rate``
    the three real nodes as their own processes (``python -m fts_control.ros.simulator_node``,
    ``fts_control.ros.controller_node``, ``fts_control.ros.supervisor_node`` with the cell's own
    ros-args, ``iterations:=0``, ``max_samples:=W+N+margin``).  No code is added to the
    nodes: a probe process takes the (namespaced) ``spindle`` topic, 1 sample in 10 at
    10 kHz, whose stamp is the sample time, and reads the wall clock at the first
    phase message of sample >= W and of sample >= W+N.  The simulator's own final log
    line (``done: N samples, R samples/s`` since its start(), warm-up included) is
    reported beside it (``separate_rate_sim_log``).  The probe is a 4th process woken
    at 200 Hz (a few us CPU per sample): measured against runs without it, it costs the
    separate cell some 2-4 % of its rate, which is within the noise of a shared host.
``separate_raw``
    the raw ping-pong of ``composed_raw`` as three processes (simulator-like,
    controller-like, supervisor-like); the simulator-like process times the window
    itself (no probe needed: it is our code), and reports its whole-run rate
    since its start too (``separate_raw_whole``, the form of the simulator's log line).

Every window also records the CPU time of each process of the measurement and of the
whole machine (``/proc``): CPU microseconds per sample per process, and the cores the
*rest of the machine* used meanwhile -- on a shared 2-core host another session's load
shows up there, and the figure beside it is low.  ``--repeat`` rounds (default 2) of the
four measurements run one after the other; the best (least disturbed) of each is kept,
every run is in the JSON (``runs``, ``other_load_cores``).

Targets (printed, never asserted): composed >= 10 000 samples/s; separate >= 80 % of
separate_raw.  The last line of stdout is one JSON object with the figures
(``composed_rate``, ``composed_raw``, ``separate_rate``, ``separate_raw`` in samples/s,
the ratios, the machine, the date); exit code 1 if a measurement failed.
"""
# Size: over 500 lines on purpose: one benchmark: each measured form and its raw baseline run as worker processes of
# this module.
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import signal
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[2]
TS_NS = 100_000                  # raw nodes stamp samples at 10 kHz, as the cell does
COMPOSED_TARGET = 10_000.0       # samples/s
SEPARATE_TARGET = 0.80           # of separate_raw
MEASUREMENTS = ("composed_rate", "composed_raw", "separate_rate", "separate_raw")


# ===================================================================================
# the window: wall-clock time of sample W and of sample W+N
# ===================================================================================
_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def proc_cpu_s(pid: int) -> float | None:
    """CPU time (user + system, all threads) of a process so far, from /proc; None if unknown."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _TICK
    except (OSError, IndexError, ValueError):
        return None


def system_busy_s() -> float | None:
    """CPU time all cores spent busy (not idle / iowait) since boot, from /proc/stat."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        return (sum(v[:8]) - v[3] - v[4]) / _TICK
    except (OSError, IndexError, ValueError):
        return None


class Window:
    """Called once per loop turn with the current sample count; records (k, t) at W and at W+N.

    With ``pids`` (name -> pid) it also reads their CPU time and the whole machine's at both
    marks: CPU per sample of each process, and the load of everything else during the window
    (other sessions on a shared host), which says whether a figure can be trusted.
    """

    __slots__ = ("w", "end", "k0", "t0", "k1", "t1", "pids", "c0", "c1")

    def __init__(self, warmup: int, samples: int, pids: dict[str, int] | None = None) -> None:
        self.w, self.end = warmup, warmup + samples
        self.k0 = self.k1 = -1
        self.t0 = self.t1 = 0.0
        self.pids = pids
        self.c0: dict[str, float | None] = {}
        self.c1: dict[str, float | None] = {}

    def _cpu(self) -> dict[str, float | None]:
        if self.pids is None:
            return {}
        c = {name: proc_cpu_s(pid) for name, pid in self.pids.items()}
        c["_system"] = system_busy_s()
        return c

    def see(self, k: int) -> bool:
        """True once the window is complete."""
        if self.k1 >= 0:
            return True
        if self.k0 < 0:
            if k >= self.w:
                self.c0 = self._cpu()
                self.t0, self.k0 = time.perf_counter(), k
            return False
        if k >= self.end:
            self.t1, self.k1 = time.perf_counter(), k
            self.c1 = self._cpu()
            return True
        return False

    def result(self) -> dict[str, Any]:
        if self.k1 < 0 or self.t1 <= self.t0:
            return {"rate": None, "error": f"window not completed (k0={self.k0}, k1={self.k1})"}
        n, wall = self.k1 - self.k0, self.t1 - self.t0
        res: dict[str, Any] = {"rate": n / wall, "k0": self.k0, "k1": self.k1, "window_s": wall}
        if self.pids is not None:
            per = {}
            ours = 0.0
            for name in self.pids:
                a, b = self.c0.get(name), self.c1.get(name)
                if a is not None and b is not None:
                    per[name] = round(1e6 * (b - a) / n, 1)
                    ours += b - a
            res["cpu_us_per_sample"] = per
            a, b = self.c0.get("_system"), self.c1.get("_system")
            if a is not None and b is not None:
                # everything else on the machine, in cores (clock-tick resolution: +-0.01 s / window)
                res["other_load_cores"] = round(max(b - a - ours, 0.0) / wall, 2)
        return res


def _emit(result: dict[str, Any]) -> None:
    print(json.dumps(result), flush=True)


# ===================================================================================
# bare nodes of the raw baselines (no control maths; same messages, QoS, loop)
# ===================================================================================
def _raw_node_classes():
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from ..ros import qos
    from ..ros.wire import JointStateWire

    # the same bytes as the cell: fixed-layout templates, raw subscriptions (fts_control.ros.wire)
    class RawSim(Node):
        """Publishes encoder sample k+1 when the command for sample k came back (lockstep)."""

        def __init__(self, namespace: str, max_samples: int = 0, resend: float = 0.5) -> None:
            super().__init__("raw_simulator", namespace=namespace)
            self.pub_enc = self.create_publisher(JointState, "encoder", qos.QOS_SAMPLES)
            self.sub_cmd = self.create_subscription(JointState, "command", self.on_command, qos.QOS_SAMPLES,
                                                    raw=True)
            self._enc = JointStateWire(["fts_z", "fts_z_true"], position=2, effort=2)
            self._cmd = JointStateWire(["fts_piezo"], position=1, effort=1)
            self._enc_bytes = b""
            self.max_samples, self.resend = max_samples, resend
            self.k = -1              # last sample published
            self.n = 0               # commands applied (= the simulator's plant.k)
            self.stale = 0
            self.resent = 0
            self.stopped = False
            self.started = False
            self._sent_at = 0.0
            self.t_start = 0.0

        def publish_sample(self) -> None:
            k = self.n
            self.k = k
            self._enc_bytes = self._enc.pack(k * TS_NS, (k * 1e-9, -k * 1e-9, 0.0, 0.0))
            self.pub_enc.publish(self._enc_bytes)
            self._sent_at = time.monotonic()

        def on_command(self, raw) -> None:
            got = self._cmd.unpack(raw)
            if self.stopped:
                return
            k = got[0] // TS_NS if got is not None else -1
            if k != self.k:
                self.stale += 1
                return
            self.n += 1
            if self.max_samples and self.n >= self.max_samples:
                self.stopped = True
                return
            self.publish_sample()

        def tick(self, now: float) -> float | None:
            """Re-publish an unanswered sample after ``resend`` s, as the simulator does."""
            if not self.started or self.stopped:
                return None
            if now - self._sent_at >= self.resend:
                self.pub_enc.publish(self._enc_bytes)
                self.resent += 1
                self._sent_at = now
            return max(self._sent_at + self.resend - now, 0.0)

        def start(self) -> None:
            self.started = True
            self.t_start = time.perf_counter()
            self.publish_sample()

    class RawCtl(Node):
        """Answers each encoder sample with a command carrying its stamp."""

        def __init__(self, namespace: str) -> None:
            super().__init__("raw_controller", namespace=namespace)
            self.pub_cmd = self.create_publisher(JointState, "command", qos.QOS_SAMPLES)
            self.sub_enc = self.create_subscription(JointState, "encoder", self.on_encoder, qos.QOS_SAMPLES,
                                                    raw=True)
            self._enc = JointStateWire(["fts_z", "fts_z_true"], position=2, effort=2)
            self._cmd = JointStateWire(["fts_piezo"], position=1, effort=1)
            self.samples = 0

        def on_encoder(self, raw) -> None:
            t_ns, pos = self._enc.unpack(raw)
            self.pub_cmd.publish(self._cmd.pack(t_ns, (pos[0], 0.0)))
            self.samples += 1

    class RawSup(Node):
        """Takes every encoder sample (as the supervisor does), does nothing with it."""

        def __init__(self, namespace: str) -> None:
            super().__init__("raw_supervisor", namespace=namespace)
            self.sub_enc = self.create_subscription(JointState, "encoder", self.on_encoder, qos.QOS_SAMPLES,
                                                    raw=True)
            self._enc = JointStateWire(["fts_z", "fts_z_true"], position=2, effort=2)
            self.samples = 0
            self.last_ns = 0

        def on_encoder(self, raw) -> None:
            self.last_ns = self._enc.unpack(raw)[0]
            self.samples += 1

    return RawSim, RawCtl, RawSup


# ===================================================================================
# workers (each runs in its own process, started by the orchestrator)
# ===================================================================================
def worker_composed_rate(a: argparse.Namespace) -> int:
    """cell.run_composed itself, with a timing InlineLoop."""
    from ..ros import cell, inline_loop

    window = Window(a.warmup, a.samples, {"cell": os.getpid()})
    found: dict[str, Any] = {}
    base = inline_loop.InlineLoop

    class TimedLoop(base):
        def add(self, sub, handler):
            owner = getattr(handler, "__self__", None)
            if owner is not None and hasattr(owner, "plant"):
                found["sim"] = owner
            super().add(sub, handler)

        def run_until(self, done, max_wait: float = 0.05):
            sim = found.get("sim")
            if sim is None:
                raise RuntimeError("bench: run_composed added no simulator handler to the loop")
            plant, see = sim.plant, window.see
            found["t_start"] = time.perf_counter()
            super().run_until(lambda: (see(plant.k) and False) or done(), max_wait)
            found["t_end"] = time.perf_counter()

    total = a.warmup + a.samples + a.margin
    args = cell.ros_args("nominal", "tuned", [], "ilc_asmc", 0, "lockstep", ["-p", f"max_samples:={total}"])
    rc = cell.run_composed(args, a.namespace, loop_class=TimedLoop)
    res = window.result()
    sim = found.get("sim")
    res.update(rc=rc, total_samples=sim.plant.k if sim else None)
    if sim is not None and "t_end" in found:
        res["whole_run_rate"] = sim.plant.k / (found["t_end"] - found["t_start"])
    _emit(res)
    return 0 if res["rate"] else 1


def _spin_bare(nodes, loop_subs, tick=None):
    from rclpy.executors import SingleThreadedExecutor

    from ..ros import inline_loop
    ex = SingleThreadedExecutor()
    for n in nodes:
        ex.add_node(n)
    loop = inline_loop.InlineLoop(ex)
    for sub, handler in loop_subs:
        loop.add(sub, handler)
    loop.tick = tick
    return ex, loop


def worker_composed_raw(a: argparse.Namespace) -> int:
    import rclpy

    from ..ros import inline_loop
    RawSim, RawCtl, RawSup = _raw_node_classes()
    rclpy.init(args=["bench_composed_raw"])
    try:
        sim = RawSim(a.namespace, max_samples=a.warmup + a.samples + a.margin)
        ctl, sup = RawCtl(a.namespace), RawSup(a.namespace)
        ex, loop = _spin_bare((sim, ctl, sup), [(ctl.sub_enc, ctl.on_encoder), (sup.sub_enc, sup.on_encoder),
                                                (sim.sub_cmd, sim.on_command)], sim.tick)
        if not inline_loop.wait_for_subscribers([(sim.pub_enc, 2), (ctl.pub_cmd, 1)], ex, 30.0):
            _emit({"rate": None, "error": "bare nodes did not discover each other"})
            return 1
        window = Window(a.warmup, a.samples, {"raw_cell": os.getpid()})
        see = window.see
        sim.start()
        loop.run_until(lambda: see(sim.n) or sim.stopped)
        res = window.result()
        res.update(stale=sim.stale, resent=sim.resent, supervisor_samples=sup.samples)
        _emit(res)
        return 0 if res["rate"] else 1
    finally:
        rclpy.try_shutdown()


def worker_raw_sim(a: argparse.Namespace) -> int:
    import rclpy

    from ..ros import inline_loop
    RawSim, _, _ = _raw_node_classes()
    rclpy.init(args=["bench_raw_sim"])
    try:
        sim = RawSim(a.namespace, max_samples=a.warmup + a.samples + a.margin)
        ex, loop = _spin_bare((sim,), [(sim.sub_cmd, sim.on_command)], sim.tick)
        if not inline_loop.wait_for_subscribers([(sim.pub_enc, 2)], ex, 60.0):
            _emit({"rate": None, "error": "raw peers did not appear"})
            return 1
        t_end = time.monotonic() + 60.0
        while sim.sub_cmd.get_publisher_count() < 1 and rclpy.ok() and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.02)
        pids = {"raw_simulator": os.getpid()}
        pids.update(_parse_pids(a.pids))
        window = Window(a.warmup, a.samples, pids)
        see = window.see
        sim.start()
        loop.run_until(lambda: see(sim.n) or sim.stopped)
        wall = time.perf_counter() - sim.t_start
        res = window.result()
        res.update(stale=sim.stale, resent=sim.resent, total_samples=sim.n,
                   whole_run_rate=sim.n / wall if wall > 0 else None)
        _emit(res)
        return 0 if res["rate"] else 1
    finally:
        rclpy.try_shutdown()


def worker_raw_peer(a: argparse.Namespace) -> int:
    """raw_ctl / raw_sup: answer (or just take) every encoder sample until SIGINT."""
    import rclpy
    _, RawCtl, RawSup = _raw_node_classes()
    rclpy.init(args=[f"bench_{a.worker}"])
    try:
        node = RawCtl(a.namespace) if a.worker == "raw_ctl" else RawSup(a.namespace)
        ex, loop = _spin_bare((node,), [(node.sub_enc, node.on_encoder)])
        loop.run_until(lambda: False)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        rclpy.try_shutdown()


def worker_probe(a: argparse.Namespace) -> int:
    """Observer of the separate cell: wall time of the spindle phase of sample >= W and >= W+N."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from ..ros import inline_loop, qos, stamps
    rclpy.init(args=["bench_probe"])
    try:
        node = Node("bench_probe", namespace=a.namespace)
        sub = node.create_subscription(JointState, "spindle", lambda _m: None, qos.QOS_STATE)
        ctx = rclpy.get_default_context()
        print("probe ready", flush=True)
        t_give_up = time.monotonic() + a.timeout
        while sub.get_publisher_count() < 1 and ctx.ok() and time.monotonic() < t_give_up:
            inline_loop.wait_one(sub, ctx, 0.02)         # (nothing to take yet: just a short sleep)
        print("probe matched", flush=True)
        pids = _parse_pids(a.pids)
        if a.pids_file:                          # the nodes' pids, written once they are started
            path = Path(a.pids_file)
            while not path.exists() and ctx.ok() and time.monotonic() < t_give_up:
                time.sleep(0.01)
            if path.exists():
                pids.update(_parse_pids(path.read_text().strip()))
        pids["probe"] = os.getpid()
        window = Window(a.warmup, a.samples, pids)
        handle, mtype = sub.handle, sub.msg_type
        first_k = None
        messages = 0
        while not window.k1 >= 0 and ctx.ok() and time.monotonic() < t_give_up:
            inline_loop.wait_one(sub, ctx, 0.1)
            while True:
                got = handle.take_message(mtype, False)
                if got is None:
                    break
                messages += 1
                k = stamps.stamp_ns(got[0].header.stamp) // a.ts_ns
                if first_k is None:
                    first_k = k
                if window.see(k):
                    break
        res = window.result()
        res.update(first_k_seen=first_k, phase_messages=messages)
        _emit(res)
        return 0 if res["rate"] else 1
    except KeyboardInterrupt:
        return 0
    finally:
        rclpy.try_shutdown()


def _parse_pids(text: str) -> dict[str, int]:
    out = {}
    for item in filter(None, (text or "").split(",")):
        name, _, pid = item.partition("=")
        out[name] = int(pid)
    return out


WORKERS = {"composed_rate": worker_composed_rate, "composed_raw": worker_composed_raw,
           "raw_sim": worker_raw_sim, "raw_ctl": worker_raw_peer, "raw_sup": worker_raw_peer,
           "probe": worker_probe}


# ===================================================================================
# the orchestrator: processes, environment, clean-up
# ===================================================================================
class Procs:
    """Every process of one measurement; stopped (SIGINT, then kill) whatever happens."""

    def __init__(self, env: dict[str, str], tmp: Path) -> None:
        self.env, self.tmp = env, tmp
        self.items: list[tuple[str, subprocess.Popen, Path]] = []

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        log = self.tmp / f"{name}.log"
        f = open(log, "w")
        try:
            p = subprocess.Popen(cmd, env=self.env, cwd=str(ROOT), stdout=f, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL)
        finally:
            f.close()
        self.items.append((name, p, log))
        return p

    def output(self, name: str) -> str:
        for n, _, log in self.items:
            if n == name:
                try:
                    return log.read_text(errors="replace")
                except OSError:
                    return ""
        return ""

    def stop(self, timeout: float = 10.0) -> None:
        for _, p, _ in self.items:
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGINT)
                except OSError:
                    pass
        t_end = time.monotonic() + timeout
        for _, p, _ in self.items:
            try:
                p.wait(timeout=max(t_end - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                p.kill()
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    pass

    def __enter__(self) -> "Procs":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("FTS_CONFIG_DIR", str(ROOT / "config"))
    pp = env.get("PYTHONPATH", "")
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + pp if pp else "")
    return env


def _last_json(text: str) -> dict[str, Any] | None:
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{") and line.endswith("}"):
            try:
                return json.loads(line)
            except ValueError:
                continue
    return None


def _wait(procs: list[subprocess.Popen], deadline: float, watch: list[subprocess.Popen] = ()) -> str | None:
    """Wait until every process of ``procs`` exited; None, or why not (timeout, a watched one died)."""
    while any(p.poll() is None for p in procs):
        if time.monotonic() > deadline:
            return "timed out"
        for w in watch:
            rc = w.poll()
            if rc not in (None, 0):
                return f"a peer exited with {rc}"
        time.sleep(0.05)
    return None


def _worker_cmd(a: argparse.Namespace, worker: str, ns: str, **extra: Any) -> list[str]:
    cmd = [sys.executable, "-m", "fts_control.bench.transport", "--worker", worker, "--samples", str(a.samples),
           "--warmup", str(a.warmup), "--margin", str(a.margin), "--namespace", ns]
    for k, v in extra.items():
        cmd += [f"--{k.replace('_', '-')}", str(v)]
    return cmd


def _tail(text: str, n: int = 15) -> str:
    return "\n".join(text.splitlines()[-n:])


def measure_single(a, name: str, worker: str, domain: int, tmp: Path) -> dict[str, Any]:
    """composed_rate / composed_raw: one worker process."""
    ns = f"bench_{name}_{os.getpid()}_{a.round}"
    with Procs(_env(domain), tmp) as procs:
        p = procs.start(name, _worker_cmd(a, worker, ns))
        why = _wait([p], time.monotonic() + a.timeout)
        procs.stop()
        out = procs.output(name)
    res = _last_json(out) or {"rate": None}
    if why or not res.get("rate"):
        res["error"] = (why or res.get("error") or "no result") + "\n" + _tail(out)
    return res


def measure_separate(a, domain: int, tmp: Path, ts_ns: int) -> dict[str, Any]:
    """The three real nodes as processes, timed by a probe on the spindle topic."""
    from ..ros import cell
    ns = f"bench_sep_{os.getpid()}_{a.round}"
    total = a.warmup + a.samples + a.margin
    args = cell.ros_args("nominal", "tuned", [], "ilc_asmc", 0, "lockstep", ["-p", f"max_samples:={total}"])
    args += ["-r", f"__ns:=/{ns}"]
    py = sys.executable
    with Procs(_env(domain), tmp) as procs:
        # the probe, then the simulator; controller and supervisor only once the probe sees the
        # simulator's spindle publisher (the simulator starts when they are there): the probe is
        # then in time for sample W whatever the discovery order
        pids_file = tmp / f"separate_{a.round}.pids"
        probe = procs.start("probe", _worker_cmd(a, "probe", ns, ts_ns=ts_ns, timeout=a.timeout,
                                                 pids_file=pids_file))
        sim = procs.start("simulator", [py, "-m", "fts_control.ros.simulator_node"] + args)
        t_end = time.monotonic() + 30.0
        while ("probe matched" not in procs.output("probe") and probe.poll() is None and sim.poll() is None
               and time.monotonic() < t_end):
            time.sleep(0.05)
        ctl = procs.start("controller", [py, "-m", "fts_control.ros.controller_node"] + args)
        sup = procs.start("supervisor", [py, "-m", "fts_control.ros.supervisor_node"] + args)
        tmp_pids = pids_file.with_suffix(".tmp")
        tmp_pids.write_text(f"simulator={sim.pid},controller={ctl.pid},supervisor={sup.pid}")
        tmp_pids.replace(pids_file)
        deadline = time.monotonic() + a.timeout
        why = _wait([probe, sim], deadline, watch=[ctl, sup, sim, probe])
        procs.stop()
        out_probe, out_sim = procs.output("probe"), procs.output("simulator")
        out_peers = procs.output("controller") + procs.output("supervisor")
    res = _last_json(out_probe) or {"rate": None}
    m = re.search(r"done: (\d+) samples, (\d+) samples/s, (\d+) missing, (\d+) late, (\d+) stale", out_sim)
    if m:
        res["sim_log_samples"] = int(m.group(1))
        res["sim_log_rate"] = float(m.group(2))
        res["sim_log_stale"] = int(m.group(5))
    if why or not res.get("rate"):
        res["error"] = ((why or res.get("error") or "no result") + "\n" + _tail(out_probe, 5) + "\n"
                        + _tail(out_sim, 10) + "\n" + _tail(out_peers, 10))
    return res


def measure_separate_raw(a, domain: int, tmp: Path) -> dict[str, Any]:
    ns = f"bench_sepraw_{os.getpid()}_{a.round}"
    with Procs(_env(domain), tmp) as procs:
        ctl = procs.start("raw_ctl", _worker_cmd(a, "raw_ctl", ns))
        sup = procs.start("raw_sup", _worker_cmd(a, "raw_sup", ns))
        sim = procs.start("raw_sim", _worker_cmd(a, "raw_sim", ns,
                                                 pids=f"raw_controller={ctl.pid},raw_supervisor={sup.pid}"))
        why = _wait([sim], time.monotonic() + a.timeout, watch=[ctl, sup])
        procs.stop()
        out = procs.output("raw_sim")
        out_peers = procs.output("raw_ctl") + procs.output("raw_sup")
    res = _last_json(out) or {"rate": None}
    if why or not res.get("rate"):
        res["error"] = (why or res.get("error") or "no result") + "\n" + _tail(out) + "\n" + _tail(out_peers)
    return res


def _version(dist: str) -> str | None:
    from importlib import metadata
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def machine() -> dict[str, Any]:
    try:
        ncpu = len(os.sched_getaffinity(0))
    except AttributeError:
        ncpu = os.cpu_count()
    info: dict[str, Any] = {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                            "machine": platform.machine(), "nproc": ncpu,
                            "python": platform.python_version()}
    for dist in ("ros-jazzy-rclpy", "ros-fastrtps", "ros-rmw-fastrtps-cpp"):
        info[dist] = _version(dist)
    info["rmw"] = os.environ.get("RMW_IMPLEMENTATION") or "rmw_fastrtps_cpp (default)"
    try:
        info["loadavg"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    return info


def _domain_base(a) -> int:
    if a.domain_base is not None:
        return a.domain_base
    env = os.environ.get("ROS_DOMAIN_ID", "")
    if env.isdigit() and 0 < int(env) <= 229:
        return int(env)
    return 150 + (os.getpid() % 12) * 4            # 150..197, 4 consecutive domains


def _terminate(signum, frame):
    raise KeyboardInterrupt          # SIGTERM: the same clean-up as Ctrl-C


def orchestrate(a: argparse.Namespace) -> int:
    from ..core import params as P
    signal.signal(signal.SIGTERM, _terminate)
    ts_ns = int(round(float(P.load("nominal")["sample_time"]) * 1e9))
    info = machine()
    base = _domain_base(a)
    only = [m for m in MEASUREMENTS if not a.only or m in a.only.split(",")]
    bad = set(filter(None, a.only.split(","))) - set(MEASUREMENTS)
    if bad:
        print(f"bench_transport: unknown measurement(s) {', '.join(sorted(bad))}", file=sys.stderr)
        return 2
    say: Callable[[str], None] = (lambda s: None) if a.json_only else (lambda s: print(s, flush=True))
    say(f"# bench_transport {info['date']}: {info['machine']}, {info['nproc']} CPUs, Python {info['python']}, "
        f"ros-jazzy-rclpy {info['ros-jazzy-rclpy']}, ros-fastrtps {info['ros-fastrtps']}, "
        f"ros-rmw-fastrtps-cpp {info['ros-rmw-fastrtps-cpp']}, load average {info.get('loadavg')}")
    say(f"# lockstep, scenario nominal, law ilc_asmc; {a.samples} samples timed after {a.warmup} warm-up samples; "
        f"{a.repeat} round(s), best of each kept; domains {base}..{base + 3}")
    runs: dict[str, list[dict[str, Any]]] = {m: [] for m in only}
    t_all = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="bench_transport_") as tmpdir:
        tmp = Path(tmpdir)
        for rnd in range(a.repeat):
            a.round = rnd
            for name in only:
                domain = base + MEASUREMENTS.index(name)
                t0 = time.monotonic()
                try:
                    if name in ("composed_rate", "composed_raw"):
                        r = measure_single(a, name, name, domain, tmp)
                    elif name == "separate_rate":
                        r = measure_separate(a, domain, tmp, ts_ns)
                    else:
                        r = measure_separate_raw(a, domain, tmp)
                except KeyboardInterrupt:
                    print("bench_transport: interrupted", file=sys.stderr)
                    return 130
                r["elapsed_s"] = round(time.monotonic() - t0, 2)
                r["domain"] = domain
                runs[name].append(r)
                rate = r.get("rate")
                if rate:
                    cpu = ", ".join(f"{k} {v:.0f}" for k, v in r.get("cpu_us_per_sample", {}).items())
                    say(f"#   {name:<14} {rate:>7.0f} samples/s  ({r['elapsed_s']:4.1f} s; CPU us/sample: {cpu}; "
                        f"rest of the machine {r.get('other_load_cores', '-')} cores)")
                else:
                    say(f"#   {name:<14}  FAILED: {r.get('error', '')}")
    elapsed = time.monotonic() - t_all

    best: dict[str, dict[str, Any]] = {}
    for name, rs in runs.items():
        ok = [r for r in rs if r.get("rate")]
        best[name] = max(ok, key=lambda r: r["rate"]) if ok else (rs[-1] if rs else {})

    def rate(name: str) -> float | None:
        v = best.get(name, {}).get("rate")
        return float(v) if v else None

    cr, craw, sr, sraw = (rate(n) for n in MEASUREMENTS)
    ratio_c = cr / craw if cr and craw else None
    ratio_s = sr / sraw if sr and sraw else None
    ok_c = cr >= COMPOSED_TARGET if cr else None
    ok_s = ratio_s >= SEPARATE_TARGET if ratio_s else None

    def f(v, fmt="{:.0f}"):
        return fmt.format(v) if v is not None else "-"

    def verdict(ok):
        return "-" if ok is None else ("met" if ok else "NOT met")

    def us(v):
        return f(1e6 / v if v else None, "{:.1f}")

    cmp_, sep, srw = best.get("composed_rate", {}), best.get("separate_rate", {}), best.get("separate_raw", {})
    if not a.json_only:
        print()
        print(f"{'[samples/s]':<12} {'cell':>8} {'raw':>8} {'cell/raw':>9}   target")
        print(f"{'composed':<12} {f(cr):>8} {f(craw):>8} {f(ratio_c, '{:.3f}'):>9}   "
              f"composed_rate >= {COMPOSED_TARGET:.0f} samples/s: {verdict(ok_c)}")
        print(f"{'separate':<12} {f(sr):>8} {f(sraw):>8} {f(ratio_s, '{:.3f}'):>9}   "
              f"separate_rate >= {SEPARATE_TARGET:.0%} of separate_raw: {verdict(ok_s)}")
        print(f"# per sample: composed {us(cr)} us vs raw {us(craw)} us; separate {us(sr)} us vs raw {us(sraw)} us")
        print(f"# whole runs, warm-up included (the form of the cell's last line / the simulator's log line): "
              f"composed {f(cmp_.get('whole_run_rate'))}, separate {f(sep.get('sim_log_rate'))}, "
              f"separate raw {f(srw.get('whole_run_rate'))} samples/s")
        print("# separate_rate is timed by a probe on the spindle topic (200 Hz) in a 4th process; separate_raw "
              "inside the raw simulator; composed ones inside the process")
        loaded = [f"{n} {r.get('other_load_cores')}" for n, r in best.items()
                  if (r.get("other_load_cores") or 0) >= 0.25]
        if loaded:
            print(f"# WARNING: other processes used >= 0.25 cores during: {', '.join(loaded)} "
                  "(a shared host: those figures are low)")
        print(f"# date {info['date']}, {elapsed:.1f} s in all")
        for name, rs in runs.items():
            for r in rs:
                if not r.get("rate"):
                    print(f"# {name} failed: {r.get('error')}")
    summary: dict[str, Any] = {
        "composed_rate": cr, "composed_raw": craw, "separate_rate": sr, "separate_raw": sraw,
        "composed_ratio": ratio_c, "separate_ratio": ratio_s,
        "composed_target": COMPOSED_TARGET, "separate_target_ratio": SEPARATE_TARGET,
        "composed_target_met": ok_c, "separate_target_met": ok_s,
        "composed_rate_whole": cmp_.get("whole_run_rate"),
        "separate_rate_sim_log": sep.get("sim_log_rate"),
        "separate_raw_whole": srw.get("whole_run_rate"),
        "runs": {n: [r.get("rate") for r in rs] for n, rs in runs.items()},
        "other_load_cores": {n: [r.get("other_load_cores") for r in rs] for n, rs in runs.items()},
        "samples": a.samples, "warmup": a.warmup, "repeat": a.repeat, "elapsed_s": round(elapsed, 2),
        "details": {n: {k: v for k, v in r.items() if k != "error"} for n, r in best.items()},
        "errors": {n: [r["error"].splitlines()[0] for r in rs if r.get("error")] for n, rs in runs.items()
                   if any(r.get("error") for r in rs)},
    }
    summary.update(info)
    print(json.dumps(summary), flush=True)
    return 0 if all(rate(n) for n in only) else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_transport", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=20_000, help="samples timed per measurement (default 20000)")
    ap.add_argument("--warmup", type=int, default=None,
                    help="samples before the timed window (default: min(2000, samples))")
    ap.add_argument("--repeat", type=int, default=2,
                    help="rounds of the four measurements; the best (least disturbed) of each is kept (default 2)")
    ap.add_argument("--json-only", action="store_true", help="print only the JSON line")
    ap.add_argument("--only", default="", help="comma-separated subset of " + ", ".join(MEASUREMENTS))
    ap.add_argument("--domain-base", type=int, default=None,
                    help="ROS_DOMAIN_ID of the first measurement (+1, +2, +3 for the others); default: "
                         "$ROS_DOMAIN_ID if set, else one in 150..197")
    ap.add_argument("--timeout", type=float, default=None, help="seconds per measurement before giving up")
    ap.add_argument("--worker", choices=sorted(WORKERS), help=argparse.SUPPRESS)
    ap.add_argument("--namespace", default="bench", help=argparse.SUPPRESS)
    ap.add_argument("--margin", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--ts-ns", type=int, default=TS_NS, help=argparse.SUPPRESS)
    ap.add_argument("--pids", default="", help=argparse.SUPPRESS)
    ap.add_argument("--pids-file", default="", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.samples < 1 or a.repeat < 1:
        ap.error("--samples and --repeat must be >= 1")
    a.round = 0
    if a.warmup is None:
        a.warmup = min(2000, a.samples)
    if a.margin is None:
        a.margin = 200 + a.samples // 50
    if a.timeout is None:
        a.timeout = 60.0 + a.samples / 500.0
    if a.worker:
        return WORKERS[a.worker](a)
    return orchestrate(a)


if __name__ == "__main__":
    sys.exit(main())
