"""Record the cell's topics into a rosbag2 folder, where ``ros2 bag record`` is not installed.

    python -m fts_control.ros.bag_record OUT [--namespace NS] [--storage sqlite3|mcap] [--iterations N]

The serialized CDR bytes the nodes published are written as they are (rclpy raw
subscriptions taken inline, rosbags' Writer), with the QoS each topic is
published with, so the recording is what ``ros2 bag record`` of the same topics
would hold.  Stops on SIGINT, or after the supervisor's metrics of ``--iterations``.
On a machine with ROS 2 installed, ``ros2 bag record`` of the same list is the same.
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


def record(out: str | Path, namespace: str = "", storage: str = "sqlite3", iterations: int = 0,
           timeout: float = 0.0, ready_file: str | None = None) -> int:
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
    try:
        for topic, typename, qos_name in TOPICS:
            profile = getattr(qos, qos_name)
            full = topic if topic.startswith("/") else f"{ns}/{topic}"
            conn = writer.add_connection(full, typename, typestore=typestore, serialization_format="cdr",
                                         offered_qos_profiles=[_qos(profile)])
            is_metrics = topic == "metrics"

            def handler(raw, conn=conn, is_metrics=is_metrics, cls=_msg_class(typename)):
                writer.write(conn, time.time_ns(), bytes(raw))
                state["messages"] += 1
                if is_metrics:
                    from rclpy.serialization import deserialize_message
                    m = deserialize_message(bytes(raw), cls)
                    state["iteration"] = max(state["iteration"], int(m.position[0]))

            sub = node.create_subscription(_msg_class(typename), full, handler, _deep(profile), raw=True)
            loop.add(sub, handler)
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
        writer.close()
        process.shutdown_quietly()
    print(f"recorded {state['messages']} messages into {out}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fts_control.ros.bag_record", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="rosbag2 folder to create (must not exist)")
    ap.add_argument("--namespace", default="")
    ap.add_argument("--storage", default="sqlite3", choices=("sqlite3", "mcap"))
    ap.add_argument("--iterations", type=int, default=0, help="stop after the metrics of this iteration")
    ap.add_argument("--timeout", type=float, default=0.0, help="stop after this many seconds (0: never)")
    ap.add_argument("--ready-file", help="written once the subscriptions exist (for scripts)")
    a = ap.parse_args(argv)
    if Path(a.out).exists():
        print(f"bag_record: {a.out} exists", file=sys.stderr)
        return 2
    try:
        return record(a.out, a.namespace, a.storage, a.iterations, a.timeout, a.ready_file)
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
