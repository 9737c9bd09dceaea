"""Record the cell's topics into a rosbag2 folder, where ``ros2 bag record`` is not installed.

    python -m fts_control.ros.bag_record OUT [--namespace NS] [--storage sqlite3|mcap] [--iterations N] [--ack]

The serialized CDR bytes the nodes published are written as they are (rclpy raw
subscriptions taken inline, rosbags' Writer), with the QoS each topic is
published with, so the recording is what ``ros2 bag record`` of the same topics
would hold.  Stops on SIGINT, or after the supervisor's metrics of ``--iterations``.
On a machine with ROS 2 installed, ``ros2 bag record`` of the same list is the same.

``--ack``: the recorder takes part in the lockstep credit.  Once its readers of the per-sample
topics have matched their writers it says ready (``-1``) on ``progress``, then acknowledges the
encoder samples it has written, so the simulator (started with ``lockstep.acknowledgers`` one
higher, e.g. ``cell --extra-subscribers 1 --ack-recorders 1``) never runs more than
``lockstep.ack_window`` samples ahead of it: the bag has every sample whatever the load.  It
says ``-2`` (leaving) when it stops.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import topics

#: (relative topic, type, QoS name in fts_control.ros.qos): every topic of the contract
TOPICS = [(t.name, t.type, t.qos) for t in topics.TOPICS]


def _msg_class(typename: str):
    import importlib
    pkg, _, name = typename.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _qos(q):
    """The offered QoS in rosbags' form (rosbag2 metadata), so a replay offers the same."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, q.depth,
               QosReliability.RELIABLE if q.reliability == ReliabilityPolicy.RELIABLE else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if q.durability == DurabilityPolicy.TRANSIENT_LOCAL
               else QosDurability.VOLATILE, zero, zero, QosLiveliness.AUTOMATIC, zero, False)


#: the recorder's own queue per topic: deeper than any publisher's (a /clock of depth 1, a state of 50
#: lost messages whenever the recorder was a moment late); 2 s of samples at 10 kHz
RECORDER_DEPTH = 20000


def _deep(profile):
    """The publisher's reliability and durability, with the recorder's deep queue."""
    from rclpy.qos import QoSProfile
    return QoSProfile(history=profile.history, depth=max(profile.depth, RECORDER_DEPTH),
                      reliability=profile.reliability, durability=profile.durability)


#: the volatile per-sample topics whose writers must be matched before an acknowledging recorder says ready
SAMPLE_TOPICS = ("encoder", "spindle", "command", "controller_state", "clock")
ACK_EVERY = 100


def record(out: str | Path, namespace: str = "", storage: str = "sqlite3", iterations: int = 0,
           timeout: float = 0.0, ready_file: str | None = None, ack: bool = False, sample_time: float = 1e-4) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from . import inline_loop, process, qos

    rclpy.init()
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    writer = Writer(Path(out), version=8, storage_plugin={"sqlite3": StoragePlugin.SQLITE3,
                                                          "mcap": StoragePlugin.MCAP}[storage])
    writer.open()
    typestore = get_typestore(Stores.ROS2_JAZZY)
    node = rclpy.create_node("fts_bag_record", namespace=ns or "/")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    loop = inline_loop.InlineLoop(ex)
    state = {"iteration": 0, "messages": 0}
    credit = _Credit(node, ns, sample_time) if ack else None
    subs = {}
    try:
        for topic, typename, qos_name in TOPICS:
            profile = getattr(qos, qos_name)
            full = topic if topic.startswith("/") else f"{ns}/{topic}"
            conn = writer.add_connection(full, typename, typestore=typestore, serialization_format="cdr",
                                         offered_qos_profiles=[_qos(profile)])
            is_metrics = topic == "metrics"
            on_sample = credit.on_encoder if credit is not None and topic == "encoder" else None
            cls = _msg_class(typename)

            def handler(raw, conn=conn, is_metrics=is_metrics, cls=cls, on_sample=on_sample):
                writer.write(conn, time.time_ns(), bytes(raw))
                state["messages"] += 1
                if on_sample is not None:
                    on_sample(raw)
                if is_metrics:
                    from rclpy.serialization import deserialize_message
                    m = deserialize_message(bytes(raw), cls)
                    state["iteration"] = max(state["iteration"], int(m.position[0]))

            sub = node.create_subscription(cls, full, handler, _deep(profile), raw=True)
            subs[topic] = sub
            loop.add(sub, handler)
        if credit is not None:
            credit.subs = [subs[t] for t in SAMPLE_TOPICS]
            loop.tick = credit.tick
        if ready_file:
            Path(ready_file).write_text("ready\n")
        t_end = time.monotonic() + timeout if timeout > 0 else float("inf")
        loop.run_until(lambda: (iterations and state["iteration"] >= iterations) or time.monotonic() > t_end)
        for _ in range(20):                    # the last metrics / diagnostics in flight
            if not rclpy.ok():
                break
            loop.poll(0.01)
    except KeyboardInterrupt:
        pass
    finally:
        if credit is not None and rclpy.ok():
            credit.leave()
        writer.close()
        process.shutdown_quietly(ex, node)
    print(f"recorded {state['messages']} messages into {out}", file=sys.stderr)
    return 0


class _Credit:
    """The recorder as an acknowledger on ``progress`` (see the module docstring)."""

    def __init__(self, node, ns: str, sample_time: float) -> None:
        import os

        from sensor_msgs.msg import JointState

        from . import qos
        from .wire import JointStateWire
        self.pub = node.create_publisher(JointState, f"{ns}/progress", qos.QOS_PROGRESS)
        self.msg = JointState(name=["taken"], position=[-1.0])
        self.msg.header.frame_id = f"{node.get_fully_qualified_name()}@{os.getpid()}"
        self.enc = JointStateWire(list(topics.NAMES["encoder"]), *topics.lengths("encoder"))
        self.ts_ns = int(round(sample_time * 1e9))
        self.subs: list = []
        self.k = -1
        self.acked = -1
        self.wall = 0.0

    def _send(self, k: int) -> None:
        self.msg.position[0] = float(k)
        self.pub.publish(self.msg)
        self.wall = time.monotonic()
        if k >= 0:
            self.acked = k

    def on_encoder(self, raw) -> None:
        got = self.enc.unpack(bytes(raw))
        if got is None:                     # another layout (a drive without effort): the general decoder
            from .wire import WireError, decode_data
            try:
                t_ns = decode_data(raw).stamp_ns
            except WireError:
                return
        else:
            t_ns = got[0]
        self.k = max(self.k, t_ns // self.ts_ns)
        if self.k - self.acked >= ACK_EVERY:
            self._send(self.k)

    def tick(self, now: float) -> float:
        if self.k < 0:
            # ready once every per-sample reader has matched its writer (then nothing of the run is missed)
            if now - self.wall >= 0.1 and all(s.get_publisher_count() >= 1 for s in self.subs):
                self._send(-1)
            return 0.1
        if self.k > self.acked and now - self.wall >= 0.02:
            self._send(self.k)
        return 0.02

    def leave(self) -> None:
        self._send(-2)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fts_control.ros.bag_record", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="rosbag2 folder to create (must not exist)")
    ap.add_argument("--namespace", default="")
    ap.add_argument("--storage", default="sqlite3", choices=("sqlite3", "mcap"))
    ap.add_argument("--iterations", type=int, default=0, help="stop after the metrics of this iteration")
    ap.add_argument("--timeout", type=float, default=0.0, help="stop after this many seconds (0: never)")
    ap.add_argument("--ready-file", help="written once the subscriptions exist (for scripts)")
    ap.add_argument("--ack", action="store_true",
                    help="take part in the lockstep credit (the cell then waits for this recorder: "
                         "cell --extra-subscribers 1 --ack-recorders 1)")
    ap.add_argument("--sample-time", type=float, default=1e-4, help="the cell's sample_time, s (--ack: sample index)")
    a = ap.parse_args(argv)
    if Path(a.out).exists():
        print(f"bag_record: {a.out} exists", file=sys.stderr)
        return 2
    try:
        return record(a.out, a.namespace, a.storage, a.iterations, a.timeout, a.ready_file, a.ack, a.sample_time)
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
