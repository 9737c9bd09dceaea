"""The cell's topic contract, declared once: nodes, the live recorder, the offline recorder and the
report all read this table, and the README's topic table is generated from it
(``python -m fts_control.ros.topics`` prints it; ``test/unit/test_topics.py`` checks the README).

Names are relative (they live in the cell's namespace, e.g. ``/fts_x/encoder``) except
``/diagnostics`` (machine-wide, as diagnostic aggregators expect; each status is named by its node's
fully qualified name, so two cells' statuses stay apart).  ``clock`` is relative too: each cell has its
own sim time (``/clock`` without a namespace, ``/fts_x/clock`` in one), because two cells in lockstep run
their samples at their own pace and one ``/clock`` with two publishers would interleave two times.  Every
``header.stamp`` is the sample time t_k = k * sample_time (sim time; ``clock`` carries it too).  SI units
in every field.  Imports no rclpy: the QoS is named here (a profile of :mod:`fts_control.ros.qos`), not built.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
CLOCK = "rosgraph_msgs/msg/Clock"


@dataclass(frozen=True)
class Topic:
    """One topic of the contract."""

    name: str                     # relative, or absolute for the machine-wide ones
    type: str
    qos: str                      # name of the profile in fts_control.ros.qos
    publisher: str
    rate: str
    content: str
    names: tuple[str, ...] = ()   # JointState joint names, in order
    fields: tuple[str, ...] = ()  # JointState arrays that carry one value per name
    recorded: bool = True         # written by the recorders (live and offline)


TOPICS: tuple[Topic, ...] = (
    Topic("encoder", JOINT_STATE, "QOS_SAMPLES", "simulator (the drive)", "10 kHz",
          "position=[y_meas (m, encoder: 1.2 nm quantised + noise), y_true (m, simulator ground truth)], "
          "effort=[u_applied (V), the same]: the voltage the drive had on its DAC over the interval before this "
          "sample, late or held commands included (optional for a rig's drive: without it the applied input "
          "is taken to be the commanded one)",
          ("fts_z", "fts_z_true"), ("position", "effort")),
    Topic("spindle", JOINT_STATE, "QOS_PHASE", "simulator (the drive)",
          "200 Hz (every `spindle_divider` = 50 samples)",
          "position=[theta (rad, [0, 2pi))], velocity=[omega (rad/s)]; published just before the encoder sample "
          "of the same stamp; receivers take the message covering each encoder stamp (lockstep: they wait for "
          "one that is due) and extrapolate to second order",
          ("spindle",), ("position", "velocity")),
    Topic("command", JOINT_STATE, "QOS_SAMPLES", "controller", "10 kHz",
          "position=[y_d (m): z(theta) at the sample time], effort=[u (V): DAC command]; "
          "stamp = the encoder sample it answers", ("fts_piezo",), ("position", "effort")),
    Topic("controller_state", JOINT_STATE, "QOS_STATE", "controller", "1 kHz",
          "position=[eta_hat m/s^2, sigma m/s, u_ilc m/s^2, x1_hat m, x2_hat m/s]",
          ("eta_hat", "sigma", "u_ilc", "x1_hat", "x2_hat"), ("position",)),
    Topic("iteration_boundary", JOINT_STATE, "QOS_LATCHED", "supervisor", "once per revolution",
          "position=[n (iteration that just ended, 1-based), R (revolution that starts), "
          "learn (1: arms the controller's learning at its next spindle index, 0: learning frozen), "
          "path_from (from_revolution of the newest `active_tool_path`, -1: none; a restarted controller waits "
          "for that path before its first command in lockstep)]",
          ("iteration", "revolution", "learn", "path_from"), ("position",)),
    Topic("metrics", JOINT_STATE, "QOS_METRICS", "supervisor", "once per iteration",
          "position=[iteration, samples, e_max nm, e_rms nm, e_max %, e_rms % (of the reference peak), "
          "true e_max nm, true e_rms nm]",
          ("iteration", "samples", "e_max_nm", "e_rms_nm", "e_max_pct", "e_rms_pct", "e_max_true_nm",
           "e_rms_true_nm"), ("position",)),
    Topic("progress", JOINT_STATE, "QOS_PROGRESS", "supervisor; `bag_record --ack`",
          "every `lockstep.ack_every` = 100 samples taken, and when caught up",
          "lockstep credit: header.frame_id = the acknowledger (node name + process), position=[k: index of the "
          "last encoder sample taken, every earlier one taken too (-1: ready, -2: leaving)]; the simulator runs at "
          "most `lockstep.ack_window` = 1000 samples ahead of the slowest of `lockstep.acknowledgers`",
          ("taken",), ("position",), recorded=False),
    Topic("tool_path", STRING, "QOS_LATCHED", "the CNC / an operator", "on request",
          "YAML: the next tool path (`kind`, its parameters, `from_revolution`)", recorded=False),
    Topic("active_tool_path", STRING, "QOS_LATCHED", "supervisor", "on a switch",
          "YAML: the tool path in use and the revolution it started", recorded=False),
    Topic("/diagnostics", DIAGNOSTIC_ARRAY, "QOS_DIAG", "every node", "1 Hz + on events",
          "one status per node (level, message, key values)"),
    Topic("clock", CLOCK, "QOS_CLOCK", "simulator", "1 kHz (every `clock_divider` samples)",
          "sim time of this cell (`/clock` without a namespace); a `use_sim_time` node of the cell remaps "
          "`-r /clock:=clock`"),
)

#: each profile of :mod:`fts_control.ros.qos` in words (``test/unit/test_topics.py`` checks they agree)
QOS_TEXT: dict[str, str] = {
    "QOS_SAMPLES": "reliable, volatile, keep last 10000",
    "QOS_PHASE": "reliable, volatile, keep last 1000",
    "QOS_STATE": "reliable, volatile, keep last 50",
    "QOS_LATCHED": "reliable, transient local, keep last 1",
    "QOS_METRICS": "reliable, transient local, keep last 100",
    "QOS_PROGRESS": "reliable, volatile, keep last 100",
    "QOS_CLOCK": "reliable, volatile, keep last 1",
    "QOS_DIAG": "reliable, volatile, keep last 10",
}

BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}
#: joint names of every recorded JointState topic (not the lockstep acknowledgements on ``progress``)
NAMES: dict[str, tuple[str, ...]] = {t.name: t.names for t in TOPICS if t.type == JOINT_STATE and t.recorded}
#: type of every recorded topic
TYPES: dict[str, str] = {t.name: t.type for t in TOPICS if t.recorded}


def lengths(topic: str) -> tuple[int, int, int]:
    """(position, velocity, effort) lengths of a JointState topic: for :class:`fts_control.ros.wire.JointStateWire`."""
    t = BY_NAME[topic]
    n = len(t.names)
    return tuple(n if f in t.fields else 0 for f in ("position", "velocity", "effort"))


def topic_name(namespace: str, topic: str) -> str:
    """Absolute topic name: relative contract names go under ``namespace``; /diagnostics stays."""
    if topic.startswith("/"):
        return topic
    ns = namespace.strip("/")
    return f"/{ns}/{topic}" if ns else f"/{topic}"


def markdown() -> str:
    """The README's topic table."""
    rows = ["| topic | type | publisher | content | rate | QoS |",
            "|---|---|---|---|---|---|"]
    for t in TOPICS:
        names = f"name={list(t.names)}, " if t.names else ""
        rows.append(f"| `{t.name}` | {t.type} | {t.publisher} | {names}{t.content} | {t.rate} | "
                    f"{QOS_TEXT[t.qos]} (`{t.qos}`) |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    sys.stdout.write(markdown())
