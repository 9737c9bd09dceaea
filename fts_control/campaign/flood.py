"""Floods: a peer publishes encoder-like or spindle messages as fast as it can at a running lockstep cell.

    python -m fts_control.campaign.flood [--separate] [--iterations 4] [--topic encoder|spindle|both]
                                         [--stamps random|ahead|behind] [--domain N] [--json]

The cell (``python -m fts_control.ros.cell``, composed or ``--separate``) runs its iterations; once
it has measured the first one, flooder processes (``--flooders``, each a publisher of its own,
``flood_worker``) publish as fast as they can on the cell's topics until the run ends.  The
flood's messages are what the nodes reject (another publisher, stamps off the stream):

``--topic sink`` is the control: the same flooder on a topic no node subscribes to (what the
flooder's CPU alone costs a 2-core host).

* ``random``: stamps anywhere in [0, 2000) s; ``ahead``: 1000 s ahead and going on consistently
  sample by sample (a stream a naive "follow the jump" rule would take); ``behind``: from 0 s on.

Measured: whether the cell finished its iterations, whether their numbers equal the offline
experiment's (the true e_max / e_rms to 1e-9, as ``test/system/test_cell.py`` checks them), the
wall time of the flooded iterations against the same iterations of an unflooded run, the
messages the flooders sent, and what the controller's ``/diagnostics`` says it dropped.  The last
line is JSON.  Every wait is for an event (a metrics message, a process ending) under an overall
timeout.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any

from .processes import ROOT, isolated_env

#: what a flooder publishes on: ``sink`` is the control (the same busy publisher, a topic nobody takes)
TOPICS = ("encoder", "spindle", "both", "sink")
#: overall bound of one run (only a failure waits this long)
RUN_TIMEOUT = 600.0


# -- the flooder process ---------------------------------------------------------------------------------------
def flood_worker(argv: list[str]) -> int:
    """Publish on ``--topic`` as fast as possible until SIGTERM; print ``{"sent": n, "seconds": s}``."""
    ap = argparse.ArgumentParser(prog="flood_worker")
    ap.add_argument("--namespace", required=True)
    ap.add_argument("--topic", choices=TOPICS, default="encoder")
    ap.add_argument("--stamps", choices=("random", "ahead", "behind"), default="random")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    import rclpy
    from sensor_msgs.msg import JointState

    from ..ros import qos
    from ..ros.wire import JointStateWire
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    node = rclpy.create_node(f"flooder_{os.getpid()}", namespace="/" + a.namespace.strip("/"), context=ctx)
    pubs = []
    if a.topic in ("encoder", "both"):
        pubs.append((node.create_publisher(JointState, "encoder", qos.QOS_SAMPLES),
                     JointStateWire(["fts_z", "fts_z_true"], position=2, effort=2), (1e-6, 1e-6, 0.0, 0.0)))
    if a.topic in ("spindle", "both"):
        pubs.append((node.create_publisher(JointState, "spindle", qos.QOS_PHASE),
                     JointStateWire(["spindle"], position=1, velocity=1), (1.0, 4.0 * math.pi)))
    if a.topic == "sink":           # the control: the same busy publisher, on a topic no node takes
        pubs.append((node.create_publisher(JointState, "flood_sink", qos.QOS_SAMPLES),
                     JointStateWire(["fts_z", "fts_z_true"], position=2, effort=2), (1e-6, 1e-6, 0.0, 0.0)))
    rng = random.Random(a.seed)
    ts = 100_000
    n, k, t0 = 0, 0, time.monotonic()
    while not stop:
        k += 1
        if a.stamps == "random":
            t = rng.randrange(0, 2000 * 10**9)
        elif a.stamps == "ahead":
            t = 1000 * 10**9 + k * ts
        else:
            t = k * ts
        for pub, wire, values in pubs:
            pub.publish(wire.pack(t, values))
            n += 1
    dt = time.monotonic() - t0
    print(json.dumps({"sent": n, "seconds": round(dt, 3)}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    return 0


# -- one run ---------------------------------------------------------------------------------------------------
class _Probe:
    """The metrics and the controller's status of one cell, in this process (its own context)."""

    def __init__(self, env: dict, namespace: str) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        from ..ros import qos
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("flood_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.metrics: dict[int, dict] = {}
        self.metric_times: dict[int, float] = {}
        self.status: dict[str, dict] = {}
        ns = "/" + namespace.strip("/")

        def on_metrics(m) -> None:
            it = int(m.position[0])
            if it not in self.metrics:
                self.metrics[it] = dict(zip(m.name, m.position, strict=False))
                self.metric_times[it] = time.monotonic()

        def on_diag(msg) -> None:
            for s in msg.status:
                if s.name.startswith(ns + "/"):
                    d = {kv.key: kv.value for kv in s.values}
                    d["_message"] = s.message
                    self.status[s.name[len(ns) + 1:]] = d
        self.node.create_subscription(JointState, f"{ns}/metrics", on_metrics, qos.QOS_METRICS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos.QOS_DIAG)

    def spin_until(self, cond, timeout: float) -> bool:
        t_end = time.monotonic() + timeout
        while not cond() and time.monotonic() < t_end:
            self.executor.spin_once(timeout_sec=0.05)
        return bool(cond())

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def _start(args: list[str], env: dict) -> subprocess.Popen:
    """A process whose output goes to a temporary file (a pipe nobody reads could block it)."""
    log = tempfile.TemporaryFile(prefix="fts_flood_")
    p = subprocess.Popen([sys.executable, "-m"] + args, env=env, cwd=str(ROOT), stdout=log, stderr=subprocess.STDOUT)
    p.log = log            # type: ignore[attr-defined]
    return p


def _stop(p: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 15.0) -> str:
    """Stop ``p`` (if still running) and return its output."""
    if p.poll() is None:
        p.send_signal(sig)
    try:
        p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
    log = p.log            # type: ignore[attr-defined]
    log.seek(0)
    text = log.read().decode(errors="replace")
    log.close()
    return text


def offline_reference(iterations: int, law: str = "ilc_asmc") -> list[dict]:
    """The offline experiment's true e_max / e_rms per iteration (what the lockstep cell must give)."""
    from ..core import params as P
    from ..tools.experiment import run
    return [{"iteration": m.iteration, "e_max_nm": m.e_max_nm, "e_rms_nm": m.e_rms_nm}
            for m in run(P.load("nominal", overrides={"law": law}), iterations)]


def run_case(env: dict, iterations: int = 4, separate: bool = False, topic: str | None = "encoder",
             stamps: str = "random", flooders: int = 1, namespace: str | None = None) -> dict:
    """One lockstep cell run, flooded from the first measured iteration on (``topic`` None: no flood)."""
    ns = namespace or f"flood_{os.getpid()}_{random.randrange(10**6)}"
    probe = _Probe(env, ns)
    cell = _start(["fts_control.ros.cell", "--iterations", str(iterations), "--namespace", ns]
                  + (["--separate"] if separate else []), env)
    workers: list[subprocess.Popen] = []
    out: dict[str, Any] = {"separate": separate, "topic": topic, "stamps": stamps, "flooders": flooders if topic
                           else 0, "iterations": iterations}
    try:
        # the event: the first iteration measured (the cell is running), then the flood starts
        probe.spin_until(lambda: 1 in probe.metrics or cell.poll() is not None, RUN_TIMEOUT)
        t_flood = time.monotonic()
        if topic and cell.poll() is None:
            for i in range(flooders):
                workers.append(_start(["fts_control.campaign.flood", "--worker", "--namespace", ns, "--topic", topic,
                                       "--stamps", stamps, "--seed", str(i + 1)], env))
        probe.spin_until(lambda: len(probe.metrics) >= iterations or cell.poll() is not None, RUN_TIMEOUT)
        probe.spin_until(lambda: len(probe.metrics) >= iterations, 30.0)     # (latched: they come after the end)
        t_end = probe.metric_times.get(iterations, time.monotonic())
        probe.spin_until(lambda: "controller" in probe.status, 3.0)
        sent = 0
        for w in workers:
            text = _stop(w, signal.SIGTERM)
            for line in reversed(text.splitlines()):
                if line.startswith("{"):
                    sent += json.loads(line).get("sent", 0)
                    break
        workers = []
        cell_out = _stop(cell)
        out.update(finished=len(probe.metrics) >= iterations, sent=sent,
                   flooded_seconds=round(t_end - t_flood, 2),
                   flood_rate=round(sent / max(t_end - t_flood, 1e-9)),
                   metrics={it: {k: probe.metrics[it].get(k) for k in ("e_max_true_nm", "e_rms_true_nm", "samples")}
                            for it in sorted(probe.metrics)},
                   controller={k: v for k, v in probe.status.get("controller", {}).items()
                               if k.startswith(("rejected", "dropped", "door", "callback", "_message", "intake"))},
                   simulator={k: v for k, v in probe.status.get("simulator", {}).items()
                              if k in ("credit_waits", "credit_wait_s", "resent_samples", "stale_commands")},
                   supervisor={k: v for k, v in probe.status.get("supervisor", {}).items()
                               if k.startswith(("rejected", "dropped", "door", "callback", "missed", "_message"))},
                   warnings=[ln for ln in cell_out.splitlines() if ln.strip().startswith("!")][:10])
    finally:
        for w in workers:
            _stop(w, signal.SIGTERM)
        if cell.poll() is None:
            _stop(cell)
        probe.close()
    return out


def equal_numbers(run: dict, ref: list[dict], rel: float = 1e-9) -> bool:
    """Every iteration's true e_max and e_rms equal the offline experiment's."""
    m = run.get("metrics", {})
    for r in ref:
        g = m.get(r["iteration"])
        if g is None or g["e_rms_true_nm"] is None:
            return False
        if not (math.isclose(g["e_rms_true_nm"], r["e_rms_nm"], rel_tol=rel)
                and math.isclose(g["e_max_true_nm"], r["e_max_nm"], rel_tol=rel)):
            return False
    return True


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--worker"]:
        return flood_worker(argv[1:])
    ap = argparse.ArgumentParser(prog="python -m fts_control.campaign.flood", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--separate", action="store_true", help="the three nodes as processes (default: composed)")
    ap.add_argument("--topic", default="encoder", choices=TOPICS)
    ap.add_argument("--stamps", default="random", choices=("random", "ahead", "behind"))
    ap.add_argument("--flooders", type=int, default=1, help="flooder processes (each publishes as fast as it can)")
    ap.add_argument("--no-reference", action="store_true", help="skip the unflooded run")
    ap.add_argument("--domain", type=int, default=None)
    a = ap.parse_args(argv)
    env = isolated_env(a.domain)
    ref = offline_reference(a.iterations)
    runs = []
    if not a.no_reference:
        runs.append(run_case(env, a.iterations, a.separate, None))
    runs.append(run_case(env, a.iterations, a.separate, a.topic, a.stamps, a.flooders))
    for r in runs:
        r["equal_to_offline"] = equal_numbers(r, ref)
        label = f"flood {r['topic']} ({r['stamps']}, {r['flooders']} flooders)" if r["topic"] else "no flood"
        print(f"{label:<40} finished {r['finished']}, equal to offline {r['equal_to_offline']}, "
              f"iterations 2..{a.iterations} in {r['flooded_seconds']} s, {r['sent']} messages "
              f"({r['flood_rate']}/s); controller {r['controller']}; simulator {r['simulator']}; "
              f"supervisor {r['supervisor']}", flush=True)
    flooded = runs[-1]
    summary = {"finished": flooded["finished"], "equal_to_offline": flooded["equal_to_offline"],
               "flood_messages": flooded["sent"], "flood_rate": flooded["flood_rate"],
               "flooded_seconds": flooded["flooded_seconds"],
               "reference_seconds": runs[0]["flooded_seconds"] if len(runs) > 1 else None,
               "separate": a.separate, "topic": a.topic, "stamps": a.stamps, "controller": flooded["controller"]}
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
