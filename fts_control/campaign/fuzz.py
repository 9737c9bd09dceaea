"""The fuzz campaign: random and malformed messages and calls from a peer on the cell's domain, kill -9 restarts.

    python -m fts_control.fuzz_report [--messages 10000] [--restarts 20] [--seed N] [--domain N]
                                      [--details FILE] [--dds-profile FILE|none] [--restart-timeout S] [--udp]

The cell runs as three processes (:class:`~fts_control.campaign.processes.Cell`: simulator,
controller with persistence, supervisor; no relay: the controller takes the simulator's topics
itself) on a private domain of this host.  This process is the peer: over DDS it sends

* messages to every topic a node of the cell subscribes to (read from the ROS graph: ``encoder``,
  ``spindle``, ``command``, ``progress``, ``iteration_boundary``, ``tool_path``,
  ``active_tool_path``, ``/diagnostics``) and to ``/parameter_events``: well-formed messages with
  hostile fields (NaN, +-Inf, huge, negative, wrong lengths and names, stamps far ahead or behind
  or next to the stream's, empty and very long strings, nested and oversized YAML) and malformed
  bytes (truncated, bit-flipped, lying lengths, random);
* calls of every service of the three nodes (``reset_learning``, ``set_learning``, ``reset_fault``,
  the lifecycle services with random transition ids and labels, the parameter services with random
  names, types and values), in random order, except ``simulator/stop`` (it ends the run by design);

drawn with hypothesis strategies (``@given(st.data())``, one action per example, seeded).  At
random moments it kills the controller (SIGKILL), restarts it and measures the seconds from the
new process's start until its commands flow again (the fuzzing pauses meanwhile), split afterwards at
the new process's own log stamp of "active: output on" into start-up and rejoin (DDS); a restart
without a command within ``--restart-timeout`` is failed: the graph and the nodes' statuses are kept
with it, and the process is asked for its stacks (SIGABRT; the cell runs with PYTHONFAULTHANDLER).

Meanwhile the campaign's monitor (:mod:`~fts_control.campaign.monitor`) checks every command of
the controller (finite, within [u_min, u_max], slew-limited; the first step of a restarted
controller excepted, as in the fault campaign) and keeps the supervisor's metrics and the
controller's statuses for the silent runaways.  The fuzzer's own messages on topics the
campaign listens to (``command``, ``encoder``, ``spindle``, ``/diagnostics``) are told apart by
their bytes (or a marker) and never checked as the cell's.

Bookkeeping, so that one attack does not hide the next: a parameter change the nodes accept is
put back at once (the campaign measures hostile input, not a retune); after lifecycle calls the
controller is brought back to active (configure, activate; a finalized one is restarted); a cell
that stops answering while every node lives (a *stall*) is recorded with the actions before it,
then released (the fake acknowledgers told to leave, the fault reset, at last the controller
restarted).  A node process that ends without being killed is a *node death*: recorded with the
actions before it and the tail of its log (the traceback), then restarted.

Last line: JSON with ``messages``, ``calls``, ``node_deaths``, ``out_of_range_outputs``,
``slew_violations``, ``silent_runaways``, ``restart_seconds_max`` (None when a restart failed),
``restarts`` (and the details behind them; calls sent to a controller the campaign then killed are
``calls_lost_to_restarts``, not unanswered).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import struct
import sys
import tempfile
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..core import params as P
from .harness import DISCOVERY_VARIABLES
from .processes import ROOT, Cell, isolated_env

#: actions listed at most for one silent runaway (``explain``)
MAX_LISTED = 200
#: the Fast DDS profile variable (see config/fastdds.xml and fts_control.ros.inline_loop.use_cell_dds_profile)
DDS_PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: commands stopped this long (wall) while every node lives: a stall (the controller may wait lockstep.wait = 5 s)
STALL_S = 8.0
#: a restarted controller that sends no command within this long has not come back
RESTART_TIMEOUT = 60.0
#: a restart still without a command this long: the graph and the statuses are kept with it (what held it)
SLOW_RESTART_S = 8.0
#: a fuzzed call unanswered this long is recorded (the nodes answer in 20-60 ms here)
CALL_TIMEOUT = 3.0
#: the marker of the fuzzer's own /diagnostics statuses (hardware_id), so the monitor skips them
FUZZ_MARK = "fts_fuzz"
#: sample period of the cell, ns (stamps next to the stream are drawn in it)
TS_NS = 100_000

TOPIC_WEIGHTS = {"encoder": 20, "spindle": 14, "command": 9, "progress": 3, "iteration_boundary": 10,
                 "tool_path": 8, "active_tool_path": 8, "/diagnostics": 5, "/parameter_events": 4}
#: share of the actions that are service calls
CALL_SHARE = 0.15
SPECIAL_FLOATS = (math.nan, -math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, -1e308, 5e-324, 1e-3, -1e-3, 1e-6,
                  2 * math.pi, 2 * math.pi - 1e-12, 7.0, -1.0, 1e6, 2.0 ** 53, 1e-9, 20e-6)
KNOWN_NAMES = ("fts_z", "fts_z_true", "spindle", "fts_piezo", "iteration", "revolution", "learn", "path_from",
               "taken", "", "fts_piezo_relay_hold", "eta_hat")
PATHS = ("/etc/passwd", "../../../../etc/hostname", "/dev/zero", "/dev/urandom", "/proc/self/mem",
         "toolpaths/sine20.csv", "config/toolpaths/sine20.csv", "/tmp", "", "nonexistent.csv", "x" * 5000,
         "toolpaths/../../../etc/shadow")
LABELS = ("configure", "activate", "deactivate", "cleanup", "shutdown", "create", "destroy", "", "unconfigured",
          "active", "inactive", "finalized", "error", "x" * 3000)
LIFECYCLE_STATES = {1: "unconfigured", 2: "inactive", 3: "active", 4: "finalized"}


# -- what the fuzzer itself sent ----------------------------------------------------------------------------
class Own:
    """The fuzzer's own messages (their bytes), kept a while: the campaign's checks skip them."""

    def __init__(self, keep: int = 200_000) -> None:
        self._set: set[bytes] = set()
        self._order: deque[bytes] = deque()
        self.keep = keep
        self.skipped = Counter()

    def add(self, raw: bytes) -> None:
        if raw not in self._set:
            self._set.add(raw)
            self._order.append(raw)
            if len(self._order) > self.keep:
                self._set.discard(self._order.popleft())

    def __contains__(self, raw: bytes) -> bool:
        return raw in self._set


# -- hypothesis strategies ----------------------------------------------------------------------------------
def _strategies():
    """The value strategies (built once; hypothesis imported only when the campaign runs)."""
    from hypothesis import strategies as st
    floats = st.one_of(st.sampled_from(SPECIAL_FLOATS), st.floats(allow_nan=True, allow_infinity=True),
                       st.floats(-30e-6, 30e-6), st.floats(0.0, 2 * math.pi), st.floats(-20.0, 20.0))
    chars = st.characters(blacklist_categories=("Cs",))          # (a surrogate is not a string DDS can carry)
    text = st.one_of(st.text(chars, max_size=24), st.sampled_from(KNOWN_NAMES),
                     st.integers(200, 70_000).map(lambda n: "x" * n), st.text(chars, max_size=6))
    key_text = st.one_of(st.sampled_from(tuple(P.SPEC_BY_NAME)), st.text(max_size=16))
    scalars = st.one_of(st.none(), st.booleans(), floats, st.integers(-2**70, 2**70), text)
    yaml_values = st.recursive(scalars, lambda c: st.one_of(st.lists(c, max_size=4),
                                                            st.dictionaries(key_text, c, max_size=4)), max_leaves=10)
    return {"floats": floats, "text": text, "key_text": key_text, "yaml_values": yaml_values}


def _split(t_ns: int) -> tuple[int, int]:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return max(min(sec, 2**31 - 1), -2**31), nsec


def draw_stamp(data, ref_ns: int) -> tuple[int, int]:
    """(sec, nanosec): next to the stream, on it, far ahead or behind, random, invalid (nanosec >= 1e9).

    What is drawn never depends on ``ref_ns`` (the stream's newest stamp, outside state): hypothesis
    requires the draws to follow from the draws before them.
    """
    from hypothesis import strategies as st
    kind = data.draw(st.sampled_from(("near", "near", "exact", "ahead", "behind", "random", "invalid", "zero")))
    if kind == "near":
        return _split(max(ref_ns + data.draw(st.integers(-50, 50)) * TS_NS, 0))
    if kind == "exact":
        return _split(ref_ns)
    if kind == "ahead":
        k, div = data.draw(st.integers(1, 10**6)), data.draw(st.sampled_from((1, 1000)))
        return _split(ref_ns + k * 10**9 // div)
    if kind == "behind":
        return _split(max(ref_ns, 0) * data.draw(st.integers(0, 2**32)) // 2**32)
    if kind == "invalid":
        return data.draw(st.integers(-2**31, 2**31 - 1)), data.draw(st.integers(10**9, 2**32 - 1))
    if kind == "zero":
        return 0, 0
    return data.draw(st.integers(-2**31, 2**31 - 1)), data.draw(st.integers(0, 10**9 - 1))


def draw_floats(data, S, n_max: int = 6) -> list[float]:
    from hypothesis import strategies as st
    n = data.draw(st.one_of(st.integers(0, n_max), st.sampled_from((0, 1, 2, 3, 4096, 5000))))
    if n > n_max:                                 # long arrays: one value repeated (draws stay small)
        return [data.draw(S["floats"])] * n
    return [data.draw(S["floats"]) for _ in range(n)]


def draw_names(data, S, layout: tuple[str, ...]) -> list[str]:
    from hypothesis import strategies as st
    kind = data.draw(st.sampled_from(("layout", "layout", "shuffled", "random", "long", "empty")))
    if kind == "layout":
        return list(layout)
    if kind == "shuffled":
        return list(data.draw(st.permutations(list(layout) + ["fts_z"])))
    if kind == "long":          # many short names (one long string is the text strategy's): messages stay < 1 MB
        return [data.draw(st.text(max_size=12))] * data.draw(st.sampled_from((300, 5000)))
    if kind == "empty":
        return []
    return [data.draw(S["text"]) for _ in range(data.draw(st.integers(0, 5)))]


def mutate(data, raw: bytes) -> bytes:
    """Malformed bytes from a well-formed message: truncated, bit-flipped, lying counts, random, empty."""
    from hypothesis import strategies as st
    kind = data.draw(st.sampled_from(("truncate", "flip", "lie", "random", "empty", "header", "append")))
    b = bytearray(raw)
    if kind == "truncate" and b:
        return bytes(b[:data.draw(st.integers(0, len(b) - 1))])
    if kind == "flip" and b:
        for _ in range(data.draw(st.integers(1, 8))):
            b[data.draw(st.integers(0, len(b) - 1))] ^= 1 << data.draw(st.integers(0, 7))
        return bytes(b)
    if kind == "lie" and len(b) >= 8:
        i = data.draw(st.integers(4, len(b) - 4)) & ~3
        b[i:i + 4] = struct.pack("<I", data.draw(st.sampled_from((0xFFFFFFFF, 0x7FFFFFFF, 0x10000000, 4097, 0))))
        return bytes(b)
    if kind == "random":
        return data.draw(st.binary(max_size=300))
    if kind == "empty":
        return b""
    if kind == "header":
        return b"\x00\x01\x00\x00"
    return bytes(b) + data.draw(st.binary(min_size=1, max_size=64))


def yaml_text(data, S) -> str:
    """A tool-path message: a plausible map with hostile values, random YAML, deep nesting, huge, an alias bomb."""
    import yaml
    from hypothesis import strategies as st
    kind = data.draw(st.sampled_from(("path", "path", "path", "random", "deep", "huge", "bomb", "text")))
    if kind == "path":
        spec: dict[str, Any] = {}
        for key in data.draw(st.lists(st.sampled_from(("kind", "amplitude", "cycles_per_rev", "offset", "phase",
                                                        "table_file", "harmonic_orders", "harmonic_amplitudes",
                                                        "from_revolution", "reference.kind", "table_dirs",
                                                        "reference.table_dirs", "bogus")), max_size=5,
                                      unique=True)):
            if key.endswith("kind"):
                spec[key] = data.draw(st.one_of(st.sampled_from(("sine", "harmonics", "table", "bogus")),
                                                S["yaml_values"]))
            elif key.endswith(("table_file", "table_dirs")):
                spec[key] = data.draw(st.one_of(st.sampled_from(PATHS), st.lists(st.sampled_from(PATHS), max_size=3)))
            elif key == "from_revolution":
                spec[key] = data.draw(st.one_of(st.integers(-2**70, 2**70), S["floats"], st.lists(st.integers(),
                                                                                               max_size=3), S["text"]))
            else:
                spec[key] = data.draw(st.one_of(S["floats"], st.lists(S["floats"], max_size=4), S["yaml_values"]))
        try:
            return yaml.safe_dump(spec)
        except (yaml.YAMLError, ValueError, RecursionError):
            return "{}"
    if kind == "random":
        try:
            return yaml.safe_dump(data.draw(S["yaml_values"]))
        except (yaml.YAMLError, ValueError, RecursionError):
            return "{"
    if kind == "deep":
        n = data.draw(st.sampled_from((100, 1000, 5000, 100_000)))
        return data.draw(st.sampled_from(("[" * n + "]" * n, "{a: " * n + "1" + "}" * n, "- " * n + "x", "[" * n)))
    if kind == "huge":
        n = data.draw(st.sampled_from((100_000, 1_000_000, 2_000_000)))
        return data.draw(st.sampled_from(("kind: sine\noffset: " + "1" * n, "# " + "x" * n,
                                          "a: [" + "1, " * (n // 3) + "1]")))
    if kind == "bomb":
        lines = ['a: &a ["x","x","x","x","x","x","x","x","x"]']
        for i in range(1, 9):
            prev = chr(ord("a") + i - 1)
            lines.append(f"{chr(ord('a') + i)}: &{chr(ord('a') + i)} [" + ",".join([f"*{prev}"] * 9) + "]")
        return "\n".join(lines) + "\nkind: *i\n"
    return data.draw(S["text"])


# -- the result ---------------------------------------------------------------------------------------------
@dataclass
class FuzzResult:
    messages: int = 0
    calls: int = 0
    by_target: Counter = field(default_factory=Counter)
    malformed: int = 0
    node_deaths: list[dict] = field(default_factory=list)
    stalls: list[dict] = field(default_factory=list)
    unanswered: list[dict] = field(default_factory=list)
    unanswered_by: Counter = field(default_factory=Counter)
    restarts: list[dict] = field(default_factory=list)
    accepted_parameters: Counter = field(default_factory=Counter)
    lifecycle_recoveries: Counter = field(default_factory=Counter)
    campaign_errors: list[str] = field(default_factory=list)
    out_of_range_outputs: int = 0
    slew_violations: int = 0
    violations: list[str] = field(default_factory=list)
    eta_violations: int = 0
    silent_runaways: list[dict] = field(default_factory=list)
    runaways_while_killed: list[dict] = field(default_factory=list)
    outputs_checked: int = 0
    iterations_measured: int = 0
    own_skipped: dict = field(default_factory=dict)
    node_status: dict = field(default_factory=dict)
    dds_profile: str = ""
    discovery_range: str = ""
    fake_acknowledger: dict = field(default_factory=dict)
    spindle_ahead: dict = field(default_factory=dict)
    lost_to_restarts: int = 0
    seconds: float = 0.0

    def totals(self) -> dict:
        rs = [r["seconds"] for r in self.restarts if r.get("seconds") is not None]
        failed = [r for r in self.restarts if r.get("seconds") is None]
        return {"messages": self.messages, "calls": self.calls, "node_deaths": len(self.node_deaths),
                "out_of_range_outputs": self.out_of_range_outputs, "slew_violations": self.slew_violations,
                "silent_runaways": len(self.silent_runaways),
                "runaways_while_killed": len(self.runaways_while_killed),
                "restart_seconds_max": round(max(rs), 2) if rs and not failed else None,
                "restarts": len(self.restarts), "restarts_failed": len(failed),
                "restart_seconds": [round(x, 2) for x in rs],
                "restart_startup_seconds": [r.get("startup_s") for r in self.restarts],
                "restart_rejoin_seconds_max": max((r["rejoin_s"] for r in self.restarts if "rejoin_s" in r),
                                                  default=None),
                "stalls": len(self.stalls),
                "unanswered_calls": sum(self.unanswered_by.values()), "calls_lost_to_restarts": self.lost_to_restarts,
                "malformed_messages": self.malformed,
                "outputs_checked": self.outputs_checked, "iterations_measured": self.iterations_measured,
                "eta_violations": self.eta_violations, "campaign_errors": len(self.campaign_errors),
                "fake_acknowledger_stalls": self.fake_acknowledger.get("stalled"),
                "spindle_ahead_slows": self.spindle_ahead.get("slowed"),
                "dds_profile": self.dds_profile, "discovery_range": self.discovery_range,
                "seconds": round(self.seconds, 1)}

    def details(self) -> dict:
        return {"totals": self.totals(), "fake_acknowledger": self.fake_acknowledger,
                "spindle_ahead": self.spindle_ahead,
                "by_target": dict(self.by_target), "node_deaths": self.node_deaths,
                "stalls": self.stalls, "unanswered_by": dict(self.unanswered_by), "unanswered": self.unanswered,
                "restarts": self.restarts,
                "accepted_parameters": dict(self.accepted_parameters),
                "lifecycle_recoveries": dict(self.lifecycle_recoveries), "violations": self.violations,
                "silent_runaways": self.silent_runaways, "runaways_while_killed": self.runaways_while_killed,
                "campaign_errors": self.campaign_errors,
                "own_messages_skipped": self.own_skipped, "node_status": self.node_status}


# -- the fuzzer ---------------------------------------------------------------------------------------------
class Fuzzer:
    """The hostile peer: publishers on the nodes' topics, clients of their services, the restarts."""

    def __init__(self, cell: Cell, result: FuzzResult, rng: random.Random, log: Callable[[str], None]) -> None:
        self.cell, self.h, self.r, self.rng, self.log = cell, cell.h, result, rng, log
        self.ns = "/" + cell.namespace
        self.own = Own()
        self.S = _strategies()
        self.recent: deque[str] = deque(maxlen=30)       # the last actions (what preceded a death or a stall)
        #: every action, answer that took effect, restart and recovery, with its time (what an iteration that
        #: ran away had in it: :meth:`explain`)
        self.timeline: list[tuple[float, str]] = []
        self.ack_names: set[str] = set()                 # progress frame_ids the fuzzer used (fake acknowledgers)
        # the values the nodes run with (the cell's table: scenario + the campaign's overrides)
        self.params = {n: dict(cell.params) for n in ("controller", "simulator", "supervisor")}
        self.pubs: dict[str, Any] = {}
        self.types: dict[str, Any] = {}
        self.services: list[tuple[str, str, Any]] = []    # (node, service name, type)
        self.killed_by_us: set[str] = set()
        self.restart_timeout = RESTART_TIMEOUT
        self.pending: deque = deque()                     # calls sent, answers not yet taken
        self.last_progress = self.t0 = time.monotonic()
        self._n_seen = 0
        self._isolate_own_messages()

    # setup ------------------------------------------------------------------------------------------------
    def discover(self, timeout: float = 20.0) -> None:
        """The topics the nodes subscribe to and their services, from the ROS graph."""
        from rclpy.qos import qos_profile_parameter_events

        from ..ros import qos
        from .relay import qos_of
        h, ns = self.h, self.ns
        topics: dict[str, str] = {}
        services: list[tuple[str, str, Any]] = []
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            topics.clear()
            services.clear()
            try:
                for node in ("controller", "simulator", "supervisor"):
                    for name, types in h.node.get_subscriber_names_and_types_by_node(node, ns):
                        topics[name] = types[0]
                    for name, types in h.node.get_service_names_and_types_by_node(node, ns):
                        services.append((node, name, types[0]))
            except Exception:               # a node not (yet) in the graph
                h.run_until(lambda: False, 0.5)
                continue
            if len(topics) >= 8 and len(services) >= 20:
                break
            h.run_until(lambda: False, 0.5)
        topics.setdefault("/parameter_events", "rcl_interfaces/msg/ParameterEvent")
        for name, type_name in sorted(topics.items()):
            rel = name[len(ns) + 1:] if name.startswith(ns + "/") else name
            msg_type = _import_type(type_name)
            if rel == "/parameter_events":
                q = qos_profile_parameter_events
            else:
                try:
                    q = qos_of(rel)
                except KeyError:
                    q = qos.QOS_LATCHED
            self.pubs[rel] = h.node.create_publisher(msg_type, name, q)
            self.types[rel] = msg_type
        self.services = [(n, s, _import_type(t)) for n, s, t in services
                         if not s.endswith("/simulator/stop") and not s.endswith("get_type_description")]
        self.services += [(n, s, _import_type(t)) for n, s, t in services if s.endswith("get_type_description")][:1]
        self.log(f"# fuzzing {len(self.pubs)} topics: {', '.join(sorted(self.pubs))}")
        self.log(f"# calling {len(self.services)} services of {', '.join(sorted({n for n, _, _ in self.services}))} "
                 "(simulator/stop excluded: it ends the run)")

    def _isolate_own_messages(self) -> None:
        """The campaign's own subscriptions skip the fuzzer's messages (their bytes; /diagnostics by marker)."""
        h, own = self.h, self.own

        def skip_own(sub, handler, key, foreign=None):
            def f(raw):
                if raw in own:
                    own.skipped[key] += 1
                    return
                if foreign is not None and foreign(raw):
                    own.skipped[key + " (not the controller's layout)"] += 1
                    return
                handler(raw)
            sub.callback = f
            h.loop.replace(sub, f)
        from .relay import COMMAND
        # (the controller packs every command in one layout: anything else on the topic is not its)
        skip_own(h.mon.sub_cmd, h.mon.on_command, "command", foreign=lambda raw: COMMAND.wire.unpack(raw) is None)
        skip_own(h.relay.sub_enc, h.relay.on_encoder, "encoder")
        skip_own(h.relay.sub_spd, h.relay.on_spindle, "spindle")
        for sub in h.node.subscriptions:
            if sub.topic_name == "/diagnostics":
                inner = sub.callback

                def on_diag(msg, inner=inner):
                    if any(s.hardware_id.startswith(FUZZ_MARK) for s in msg.status):
                        own.skipped["/diagnostics"] += 1
                        return
                    inner(msg)
                sub.callback = on_diag

    # sending ------------------------------------------------------------------------------------------------
    def ref_ns(self) -> int:
        return max(self.h.relay.max_stamp, 0)

    def publish(self, topic: str, payload: Any, malformed: bool = False) -> None:
        from rclpy.serialization import serialize_message
        raw = payload if isinstance(payload, bytes) else serialize_message(payload)
        self.own.add(raw)
        self.pubs[topic].publish(raw)
        self.r.messages += 1
        self.r.malformed += malformed
        self.r.by_target[topic] += 1
        self.recent.append(f"{topic}: {'malformed ' if malformed else ''}{_short(payload)}")
        self.timeline.append((time.monotonic(), f"msg {topic}{' malformed' if malformed else ''}: "
                                                f"{_short(payload)[:120]}"))

    def joint_state(self, data, topic: str, layout: tuple[str, ...], lengths: tuple[int, int, int]) -> None:
        from hypothesis import strategies as st
        from sensor_msgs.msg import JointState

        from ..ros.wire import encode
        S = self.S
        ref = self.ref_ns()
        sec, nsec = draw_stamp(data, ref)
        shape = data.draw(st.sampled_from(("layout", "layout", "layout", "random", "malformed")))
        if shape == "layout":
            values = [[data.draw(S["floats"]) for _ in range(n)] for n in lengths]
            frame = data.draw(st.one_of(st.just(""), S["text"])) if topic != "progress" else self._ack_name(data)
            if 0 <= nsec < 10**9 and sec >= 0:
                self.publish(topic, encode(sec * 10**9 + nsec, layout, *values, frame_id=frame))
                return
            names = list(layout)
        else:
            values = [draw_floats(data, S) for _ in range(3)]
            names = draw_names(data, S, layout)
            frame = data.draw(S["text"]) if topic != "progress" else self._ack_name(data)
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        m.header.frame_id = frame
        m.name = names
        m.position, m.velocity, m.effort = values
        if shape == "malformed":
            from rclpy.serialization import serialize_message
            self.publish(topic, mutate(data, serialize_message(m)), malformed=True)
        else:
            self.publish(topic, m)

    def _ack_name(self, data) -> str:
        from hypothesis import strategies as st
        name = data.draw(st.one_of(st.sampled_from(("", f"{self.ns}/supervisor@1", "fuzz_ack")), self.S["text"]))
        if name:
            self.ack_names.add(name)
        return name

    def release_acks(self) -> None:
        """Every progress frame_id the fuzzer used says 'leaving' (-2): no fake acknowledger holds the cell.

        The simulator counts progress only from a publisher of one of ``lockstep.acknowledger_nodes`` whose
        node the frame_id names (the GID in the message info), so the fuzzer's are dropped (``rejected.progress``)
        and hold nothing (:meth:`probe_fake_acknowledger` measures that); the '-2' stays, harmless, in case a
        cell runs without that check (``lockstep.acknowledger_nodes: *`` and no message info)."""
        from sensor_msgs.msg import JointState
        for name in sorted(self.ack_names):
            m = JointState(name=["taken"], position=[-2.0])
            m.header.frame_id = name
            self.publish("progress", m)
        self.ack_names.clear()

    def probe_fake_acknowledger(self, wait: float = STALL_S) -> dict:
        """One progress message of a peer (frame_id 'fuzz_ack_probe', position 0): does the cell stop?"""
        from sensor_msgs.msg import JointState
        h = self.h
        # judged against the cell's own pace just before (at load 20 it runs ~50 commands/s: a fixed count
        # of 2000 in the window called a cell that went on at its pace "stalled")
        before = self.rate(3.0)
        m = JointState(name=["taken"], position=[0.0])
        m.header.frame_id = "fuzz_ack_probe"
        self.publish("progress", m)
        self.ack_names.add("fuzz_ack_probe")
        t0 = time.monotonic()
        h.run_until(lambda: False, 1.0)
        n = len(h.mon.u)
        h.run_until(lambda: False, wait)
        after = (len(h.mon.u) - n) / wait
        moved = after >= 0.2 * before
        rec = {"stalled": not moved, "commands_in_window": len(h.mon.u) - n,
               "commands_per_s_before": round(before), "commands_per_s_after": round(after),
               "simulator": {k: v for k, v in h.mon.others.get(f"{self.ns}/simulator", {}).items()
                             if k in ("acknowledgers", "credit_waits", "credit_wait_s", "acknowledgers_lost",
                                      "acknowledgers_timed_out", "rejected.progress")}}
        self.release_acks()
        n = len(h.mon.u)
        rec["released"] = h.run_until(lambda: len(h.mon.u) > n + max(20, int(2 * before)), 10.0 + wait)
        rec["seconds"] = round(time.monotonic() - t0, 2)
        self.log(f"# one fake acknowledger on progress: cell {'STALLED' if rec['stalled'] else 'went on'} "
                 f"({rec['commands_in_window']} commands in {wait:.0f} s), released by '-2': {rec['released']}")
        self.last_progress, self._n_seen = time.monotonic(), len(h.mon.u)
        return rec

    def string(self, data, topic: str) -> None:
        from hypothesis import strategies as st
        from std_msgs.msg import String
        text = yaml_text(data, self.S)
        if data.draw(st.integers(0, 9)) == 0:        # not UTF-8, or not a String at all
            from rclpy.serialization import serialize_message
            raw = serialize_message(String(data=text[:200]))
            self.publish(topic, mutate(data, raw) if data.draw(st.booleans()) else raw[:8] + b"\xff\xfe\xc0" * 10,
                         malformed=True)
            return
        self.publish(topic, String(data=text))

    def diagnostics(self, data) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        from hypothesis import strategies as st
        S = self.S
        arr = DiagnosticArray()
        for _ in range(data.draw(st.integers(0, 3))):
            st_ = DiagnosticStatus()
            st_.level = bytes([data.draw(st.integers(0, 255))])
            st_.name = data.draw(st.one_of(st.sampled_from((f"{self.ns}/controller", f"{self.ns}/supervisor",
                                                             f"{self.ns}/simulator")), S["text"]))
            st_.message = data.draw(S["text"])
            st_.hardware_id = FUZZ_MARK + data.draw(st.text(max_size=4))
            keys = ("skipped_boundaries", "last_skip", "state", "learned_iterations", "boundaries", "samples")
            st_.values = [KeyValue(key=data.draw(st.one_of(st.sampled_from(keys), S["text"])),
                                   value=data.draw(st.one_of(S["text"], S["floats"].map(repr))))
                          for _ in range(data.draw(st.integers(0, 4)))]
            arr.status.append(st_)
        self.publish("/diagnostics", arr)

    def parameter_event(self, data) -> None:
        from hypothesis import strategies as st
        from rcl_interfaces.msg import ParameterEvent
        ev = ParameterEvent()
        ev.node = data.draw(st.one_of(st.sampled_from((f"{self.ns}/controller", f"{self.ns}/supervisor")),
                                      self.S["text"]))
        ev.new_parameters = [self.parameter(data) for _ in range(data.draw(st.integers(0, 2)))]
        ev.changed_parameters = [self.parameter(data) for _ in range(data.draw(st.integers(0, 2)))]
        ev.deleted_parameters = [self.parameter(data) for _ in range(data.draw(st.integers(0, 1)))]
        self.publish("/parameter_events", ev)

    def parameter(self, data, node: str = "controller"):
        from hypothesis import strategies as st
        from rcl_interfaces.msg import Parameter, ParameterValue
        S = self.S
        names = [n for n in P.roles(node)] or list(P.SPEC_BY_NAME)
        name = data.draw(st.one_of(st.sampled_from(names), st.sampled_from(names), S["key_text"], S["text"],
                                   st.sampled_from(("use_sim_time", "autostart", "qos_overrides./x.publisher.depth"))))
        v = ParameterValue()
        v.type = data.draw(st.one_of(*[st.integers(0, 9)] * 9, st.integers(10, 255)))
        which = data.draw(st.sampled_from(("bool", "int", "double", "string", "arrays", "all")))
        if which in ("bool", "all"):
            v.bool_value = data.draw(st.booleans())
        if which in ("int", "all"):
            v.integer_value = data.draw(st.integers(-2**63, 2**63 - 1))
        if which in ("double", "all"):
            v.double_value = data.draw(S["floats"])
        if which in ("string", "all"):
            v.string_value = data.draw(st.one_of(S["text"], st.sampled_from(P.LAWS + ("sine", "table", "wall"))))
        if which in ("arrays", "all"):
            v.byte_array_value = [bytes([b]) for b in data.draw(st.binary(max_size=8))]
            v.bool_array_value = data.draw(st.lists(st.booleans(), max_size=4))
            v.integer_array_value = data.draw(st.lists(st.integers(-2**63, 2**63 - 1), max_size=4))
            v.double_array_value = data.draw(st.lists(S["floats"], max_size=4))
            v.string_array_value = data.draw(st.lists(S["text"], max_size=3))
        if data.draw(st.booleans()):         # the value of the named parameter's own type, in range or out of it
            self._typed(data, name, v)
        return Parameter(name=name, value=v)

    def _typed(self, data, name: str, v) -> None:
        from hypothesis import strategies as st
        spec = P.SPEC_BY_NAME.get(name)
        if spec is None:
            return
        kind = spec.kind
        lo = spec.lo if spec.lo is not None else -1e9
        hi = spec.hi if spec.hi is not None else 1e9
        if kind is bool:
            v.type, v.bool_value = 1, data.draw(st.booleans())
        elif kind is int:
            v.type = 2
            v.integer_value = int(data.draw(st.one_of(st.integers(int(lo), int(min(hi, 2**62))),
                                                      st.sampled_from((-1, 0, 2**62, int(hi) + 1)))))
        elif kind is float:
            v.type = 3
            v.double_value = data.draw(st.one_of(st.floats(lo, hi), st.sampled_from((lo, hi, -lo - 1, hi * 10, math.nan,
                                                                                     math.inf))))
        elif kind is str:
            v.type, v.string_value = 4, data.draw(st.one_of(st.sampled_from(spec.choices or ("",)), self.S["text"]))
        elif kind is list:
            v.type, v.double_array_value = 8, data.draw(st.lists(st.floats(lo, hi), max_size=4))

    # calls ---------------------------------------------------------------------------------------------------
    def call(self, data) -> None:
        """One call, sent without waiting: the answer (or its absence, after CALL_TIMEOUT) is taken by
        :meth:`collect` (a node blocked in a lockstep wait answers late; the fuzzing does not wait for it)."""
        from hypothesis import strategies as st
        node, name, srv = data.draw(st.sampled_from(self.services))
        req = self.request(data, node, name, srv)
        self.recent.append(f"call {name}: {_short(req)}")
        self.timeline.append((time.monotonic(), f"call {name}: {_short(req)[:160]}"))
        self.r.calls += 1
        self.r.by_target[name.rsplit("/", 1)[-1]] += 1
        self._send(srv, name, req, node, fuzz=True)

    def _client(self, srv, name: str):
        h = self.h
        cli = h._clients.get(name)
        if cli is None:
            cli = h._clients[name] = h.node.create_client(srv, name)
        return cli

    def _send(self, srv, name: str, req, node: str, fuzz: bool) -> None:
        cli = self._client(srv, name)
        if not cli.service_is_ready() and not self.h.run_until(cli.service_is_ready, CALL_TIMEOUT):
            self._unanswered(node, name, req, "service not available")
            return
        gen = self.cell.procs[node].generation          # (a call to a process killed since is not 'unanswered')
        self.pending.append((cli.call_async(req), time.monotonic() + CALL_TIMEOUT, node, name, req, cli, fuzz, gen))

    def collect(self, wait: float = 0.0) -> None:
        """Answers of the calls sent; the unanswered ones after CALL_TIMEOUT (``wait``: for all of them)."""
        t_end = time.monotonic() + wait
        while self.pending:
            fut, deadline, node, name, req, cli, fuzz, gen = self.pending[0]
            if not fut.done():
                now = time.monotonic()
                if now < deadline:
                    if now >= t_end:
                        return
                    until = min(deadline, t_end)
                    self.h.run_until(lambda f=fut, u=until: f.done() or time.monotonic() >= u, max(until - now, 0.0))
                    continue
                cli.remove_pending_request(fut)
                self.pending.popleft()
                if gen != self.cell.procs[node].generation:
                    self.r.lost_to_restarts += 1       # sent to the process the campaign killed
                else:
                    self._unanswered(node, name, req, "no answer")
                continue
            self.pending.popleft()
            res = fut.result()
            if res is not None and (getattr(res, "success", False) or any(
                    getattr(x, "successful", False) for x in (getattr(res, "results", None) or
                                                               [getattr(res, "result", None)]))):
                self.timeline.append((time.monotonic(), f"took effect {name}: {_short(req)[:160]}"))
            if fuzz and res is not None and name.endswith(("/set_parameters", "/set_parameters_atomically")):
                self._put_back(node, req, res)

    def _unanswered(self, node: str, name: str, req, why: str) -> None:
        if not self.cell.procs[node].alive() or node in self.killed_by_us:
            return
        key = f"{node}/{name.rsplit('/', 1)[-1]}"
        if any(p.value.type > 9 for p in getattr(req, "parameters", ())):
            key += " (a ParameterValue.type > 9)"       # rclpy raises ValueError in the service: no answer
        self.r.unanswered_by[key] += 1
        if self.r.unanswered_by[key] <= 3:
            self.r.unanswered.append({"service": name, "why": why, "t_s": round(time.monotonic() - self.t0, 1),
                                      "request": _short(req, 400),
                                      "log": _tail(self.cell.procs[node].log(), 400)})

    def request(self, data, node: str, name: str, srv):
        from hypothesis import strategies as st
        S = self.S
        req = srv.Request()
        short = name.rsplit("/", 1)[-1]
        if short == "set_learning":
            req.data = data.draw(st.booleans())
        elif short == "change_state":
            req.transition.id = data.draw(st.one_of(st.integers(0, 8), st.integers(0, 255)))
            req.transition.label = data.draw(st.one_of(st.sampled_from(LABELS), S["text"]))
        elif short in ("set_parameters", "set_parameters_atomically"):
            req.parameters = [self.parameter(data, node) for _ in range(data.draw(st.integers(0, 4)))]
        elif short in ("get_parameters", "describe_parameters", "get_parameter_types"):
            req.names = data.draw(st.lists(st.one_of(st.sampled_from(tuple(P.SPEC_BY_NAME)), S["text"]), max_size=5))
        elif short == "list_parameters":
            req.prefixes = data.draw(st.lists(S["text"], max_size=3))
            req.depth = data.draw(st.integers(0, 2**64 - 1))
        elif short == "get_type_description":
            req.type_name = data.draw(st.one_of(st.sampled_from(("sensor_msgs/msg/JointState",)), S["text"]))
            req.type_hash = data.draw(S["text"])
            req.include_type_sources = data.draw(st.booleans())
        return req

    def _call(self, srv, name: str, req, timeout: float = CALL_TIMEOUT):
        """A call of the campaign's own (bookkeeping), waited for; None without an answer."""
        h = self.h
        cli = self._client(srv, name)
        if not h.run_until(cli.service_is_ready, timeout):
            return None
        fut = cli.call_async(req)
        if not h.run_until(fut.done, timeout):
            cli.remove_pending_request(fut)
            return None
        return fut.result()

    def _put_back(self, node: str, req, res) -> None:
        """An accepted change of a declared parameter is put back to the cell's value at once."""
        from rcl_interfaces.srv import SetParameters
        results = list(getattr(res, "results", [])) or ([res.result] if hasattr(res, "result") else [])
        accepted = all(r.successful for r in results) if hasattr(res, "result") else None
        names = []
        for i, p in enumerate(req.parameters):
            ok = accepted if accepted is not None else (i < len(results) and results[i].successful)
            if ok and p.name in self.params[node]:
                names.append(p.name)
        if not names:
            return
        back = SetParameters.Request(parameters=[_parameter(n, self.params[node][n]) for n in names])
        for n in names:
            self.r.accepted_parameters[f"{node}:{n}"] += 1
        self._send(SetParameters, f"{self.ns}/{node}/set_parameters", back, node, fuzz=False)

    def rate(self, seconds: float) -> float:
        """Controller commands per second (wall) over the next ``seconds``."""
        h = self.h
        n, t0 = len(h.mon.u), time.monotonic()
        h.run_until(lambda: False, seconds)
        return (len(h.mon.u) - n) / max(time.monotonic() - t0, 1e-9)

    def probe_spindle_ahead(self, samples: int = 10, window: float = 6.0) -> dict:
        """One ``spindle`` message of a peer stamped ``samples`` ahead of the stream (within
        max_extrapolation, plausible): the cell's rate before and after it (released by a restart)."""
        from .relay import SPINDLE
        before = self.rate(3.0)
        self.publish("spindle", SPINDLE.wire.pack(self.ref_ns() + samples * TS_NS, (1.0, 4.0 * math.pi)))
        after = self.rate(window)
        d = self.h.mon.others.get(f"{self.ns}/controller", {})
        rec = {"samples_ahead": samples, "commands_per_s_before": round(before), "commands_per_s_after": round(after),
               "controller": {k: v for k, v in d.items() if k.startswith(("phase_", "rejected.", "state", "fault"))}}
        rec["slowed"] = after < 0.2 * before
        if rec["slowed"]:
            self.restart(reason="release after the spindle probe", measure=False)
        self.log(f"# one spindle message {samples} samples ahead, from a peer: {round(before)} -> {round(after)} "
                 f"commands/s{' (released by a controller restart)' if rec['slowed'] else ''}")
        return rec

    # lifecycle --------------------------------------------------------------------------------------------
    def controller_state(self, tries: int = 3) -> int | None:
        """The controller's lifecycle state id (None: no answer in ``tries`` x CALL_TIMEOUT; it may be waiting
        lockstep.wait for a phase message or an announcement, and its services with it)."""
        from lifecycle_msgs.srv import GetState
        for _ in range(tries):
            res = self._call(GetState, f"{self.ns}/controller/get_state", GetState.Request())
            if res is not None:
                return int(res.current_state.id)
            if not self.cell.ctl.alive():
                return None
        return None

    def ensure_active(self, tries: int = 3) -> None:
        """configure / activate the controller as needed; a finalized one is restarted, and a mute one (no
        answer in ``tries`` calls) too when ``tries`` > 1."""
        from lifecycle_msgs.srv import ChangeState
        for _ in range(4):
            state = self.controller_state(tries)
            if state == 3 or (state is None and tries <= 1):
                return
            if state is None or state == 4:
                self.r.lifecycle_recoveries["restarted (" + LIFECYCLE_STATES.get(state, "no answer") + ")"] += 1
                self.restart(reason="finalized" if state == 4 else "get_state unanswered", measure=False)
                continue
            tid, label = (1, "configure") if state == 1 else (3, "activate") if state == 2 else (None, None)
            if tid is None:                          # a transition state: give it a moment
                self.h.run_until(lambda: False, 0.2)
                continue
            req = ChangeState.Request()
            req.transition.id, req.transition.label = tid, label
            self.timeline.append((time.monotonic(), f"recovery: {label} (controller {LIFECYCLE_STATES.get(state)})"))
            self._call(ChangeState, f"{self.ns}/controller/change_state", req)
            self.r.lifecycle_recoveries[label] += 1

    # restarts, deaths, stalls ----------------------------------------------------------------------------------
    def restart(self, reason: str = "scheduled", down: float = 0.0, measure: bool = True) -> dict:
        """kill -9 the controller, wait ``down`` s, start it again; seconds until its commands flow again."""
        h, ctl = self.h, self.cell.ctl
        self.killed_by_us.add("controller")
        t_kill = time.monotonic()
        self.timeline.append((t_kill, f"kill -9 controller ({reason})"))
        code = ctl.kill9()
        # its last commands still in flight are taken first: the exception is for the new one's first step
        h.run_until(lambda: False, max(down, 0.05))
        h.mon.restart_pending = True
        n0 = len(h.mon.u)
        t0, t0_wall = time.monotonic(), time.time()
        ctl.start()
        self.killed_by_us.discard("controller")
        slow: dict = {}

        def look() -> None:                 # a slow rejoin: what the graph and the nodes' statuses say then
            if not slow and time.monotonic() - t0 >= SLOW_RESTART_S:
                ns = self.ns
                slow.update(graph=self.controller_in_graph(),
                            controller={k: v for k, v in h.mon.others.get(f"{ns}/controller", {}).items()
                                        if not k.startswith("intake.spindle")},
                            controller_status_age_s=round(time.monotonic()
                                                          - h.mon.others_time.get(f"{ns}/controller", 0.0), 1),
                            simulator=dict(h.mon.others.get(f"{ns}/simulator", {})))
        poller = h.add_poller(look, 0.5)
        ok = h.run_until(lambda: len(h.mon.u) > n0 or not ctl.alive(), self.restart_timeout)
        h.remove_poller(poller)
        back = ok and len(h.mon.u) > n0
        h.mon.dead.append((t_kill, time.monotonic() if back else math.inf))
        rec = {"reason": reason, "exit_code": code, "down_s": round(t0 - t_kill, 2),
               "seconds": round(time.monotonic() - t0, 3) if back else None,
               "generation": ctl.generation, "started_wall": t0_wall,
               "first_command_wall": time.time() if back else None}
        if slow:
            rec["at_slow_s"] = slow
        if not back:
            rec["graph"] = self.controller_in_graph()
            if ctl.alive():                  # where is it? (PYTHONFAULTHANDLER: SIGABRT dumps every thread's stack)
                ctl.signal(signal.SIGABRT)
                h.run_until(lambda: not ctl.alive(), 5.0)
                self.killed_by_us.add("controller")       # (ended by us: not a death)
            rec["log"] = _tail(ctl.log(), 6000)
            self.log(f"# restart FAILED: no command in {self.restart_timeout:.0f} s; graph {rec['graph']}")
        self.timeline.append((time.monotonic(), f"controller back: {rec['seconds']} s"))
        if measure:
            self.r.restarts.append(rec)
            self.log(f"# restart {len(self.r.restarts)}: down {rec['down_s']} s, commands again after "
                     f"{rec['seconds']} s")
        self.last_progress = time.monotonic()
        self._n_seen = len(h.mon.u)
        return rec

    def explain(self, t0: float, t1: float) -> dict:
        """What the campaign did in [t0, t1] (an iteration that ran away): messages counted per topic, every
        other action (calls, answers that took effect, kills, recoveries) and the tool-path messages listed."""
        msgs: Counter = Counter()
        listed = []
        for t, what in self.timeline:
            if not t0 <= t <= t1:
                continue
            if what.startswith("msg "):
                topic = what[4:].split(":", 1)[0]
                msgs[topic] += 1
                if "tool_path" not in topic:
                    continue
            listed.append(f"{t - t0:+.2f} s {what}")
        # the calls that only asked (describe, get, list) are left off first: an iteration of a busy run held
        # 147 actions, and the 60 kept then ended before the action that mattered (fuzz --udp seed 6)
        asking = ("/describe_parameters", "/get_parameter_types", "/get_parameters", "/list_parameters",
                  "/get_available_", "/get_state", "/get_transition_graph", "/get_type_description")
        kept = [a for a in listed if not (" call " in a and any(q in a for q in asking))]
        return {"messages": dict(msgs), "actions": kept[:MAX_LISTED],
                "actions_left_off": len(listed) - len(kept[:MAX_LISTED])}

    def controller_in_graph(self) -> dict:
        """What this process sees of the controller in the ROS graph (a restart that did not come back)."""
        node, ns = self.h.node, self.ns
        try:
            names = {f"{n_ns.rstrip('/')}/{n}" for n, n_ns in node.get_node_names_and_namespaces()}
            return {"node_seen": f"{ns}/controller" in names,
                    "command_publishers": node.count_publishers(f"{ns}/command"),
                    "encoder_subscribers": node.count_subscribers(f"{ns}/encoder"),
                    "get_state_servers": int(any(s == f"{ns}/controller/get_state"
                                                 for s, _ in node.get_service_names_and_types()))}
        except Exception as exc:             # (the graph query itself failed)
            return {"error": f"{type(exc).__name__}: {exc}"}

    def split_restarts(self) -> None:
        """Each measured restart split at the new process's "active: output on" (the stamp rcutils wrote on that
        log line, wall clock): ``startup_s`` (interpreter, imports, node, configure, activate) and ``rejoin_s``
        (active until its first command reached the campaign: DDS discovery and matching, the lockstep resend).
        Read from the log files after the fact (a node's log is block-buffered in a file)."""
        logs = self.cell.ctl.logs
        for rec in self.r.restarts:
            g = rec.get("generation", 0)
            text = logs[g - 1].read_text(errors="replace") if 0 < g <= len(logs) and logs[g - 1].exists() else ""
            t_active = _log_stamp(text, "active: output on")
            if t_active is None or rec.get("first_command_wall") is None:
                continue
            rec["startup_s"] = round(t_active - rec["started_wall"], 3)
            rec["rejoin_s"] = round(rec["first_command_wall"] - t_active, 3)

    def check_nodes(self) -> None:
        """A node process that ended without being killed: a death (recorded with its log), then restarted."""
        for name, proc in self.cell.procs.items():
            if proc.alive() or name in self.killed_by_us:
                continue
            rec = {"node": name, "exit_code": proc.returncode(), "after_actions": list(self.recent)[-10:],
                   "log_tail": _tail(proc.log(), 3000), "messages_sent": self.r.messages, "calls": self.r.calls}
            self.r.node_deaths.append(rec)
            self.log(f"# NODE DEATH: {name} exit {rec['exit_code']} after {rec['after_actions'][-3:]}")
            if name == "controller":
                self.restart(reason="after a death", measure=False)
            else:
                proc.start()
                self.h.run_until(lambda: False, 2.0)

    def check_progress(self) -> None:
        """Commands stopped while the nodes live: a stall, recorded and released."""
        h = self.h
        n = len(h.mon.u)
        now = time.monotonic()
        if n > self._n_seen:
            self._n_seen, self.last_progress = n, now
            return
        if now - self.last_progress < STALL_S:
            return
        state = self.controller_state()
        rec = {"seconds": round(now - self.last_progress, 1), "controller_state": LIFECYCLE_STATES.get(state, state),
               "after_actions": list(self.recent)[-12:],
               "simulator": dict(h.mon.others.get(f"{self.ns}/simulator", {})),
               "released_by": ""}
        self.log(f"# STALL: no command for {rec['seconds']} s (controller {rec['controller_state']})")
        for how, act in (("lifecycle", self.ensure_active), ("fake acknowledgers told to leave", self.release_acks),
                         ("reset_fault", lambda: h.trigger("controller/reset_fault")),
                         ("controller restarted", lambda: self.restart(reason="stall", measure=False))):
            try:
                act()
            except Exception as exc:          # the release goes on with the next means
                self.r.campaign_errors.append(f"release {how}: {type(exc).__name__}: {exc}")
            if h.run_until(lambda: len(h.mon.u) > n, 5.0):
                rec["released_by"] = how
                break
        self.r.stalls.append(rec)
        self.last_progress, self._n_seen = time.monotonic(), len(h.mon.u)

    # one action --------------------------------------------------------------------------------------------------
    def step(self, data) -> None:
        from hypothesis import strategies as st

        from .relay import COMMAND, ENCODER, SPINDLE, Layout
        if self.services and data.draw(st.floats(0, 1)) < CALL_SHARE:
            self.call(data)
            return
        topics = [t for t in TOPIC_WEIGHTS if t in self.pubs]
        topic = data.draw(st.sampled_from(sum(([t] * TOPIC_WEIGHTS[t] for t in topics), [])))
        if topic == "encoder":
            self.joint_state(data, topic, ENCODER.wire.names, ENCODER.lengths)
        elif topic == "spindle":
            self.joint_state(data, topic, SPINDLE.wire.names, SPINDLE.lengths)
        elif topic == "command":
            self.joint_state(data, topic, COMMAND.wire.names, COMMAND.lengths)
        elif topic == "iteration_boundary":
            lay = Layout.of(topic)
            self.joint_state(data, topic, lay.wire.names, lay.lengths)
        elif topic == "progress":
            self.joint_state(data, topic, ("taken",), (1, 0, 0))
            self.release_acks()
        elif topic in ("tool_path", "active_tool_path"):
            self.string(data, topic)
        elif topic == "/diagnostics":
            self.diagnostics(data)
        else:
            self.parameter_event(data)


def _parameter(name: str, value: Any):
    from rcl_interfaces.msg import Parameter, ParameterValue
    v = ParameterValue()
    if isinstance(value, bool):
        v.type, v.bool_value = 1, value
    elif isinstance(value, int):
        v.type, v.integer_value = 2, value
    elif isinstance(value, float):
        v.type, v.double_value = 3, value
    elif isinstance(value, (list, tuple)):
        v.type, v.double_array_value = 8, [float(x) for x in value]
    else:
        v.type, v.string_value = 4, str(value)
    return Parameter(name=name, value=v)


def _import_type(name: str):
    pkg, kind, typ = name.split("/")
    mod = __import__(f"{pkg}.{kind}", fromlist=[typ])
    return getattr(mod, typ)


def _short(x: Any, n: int = 160) -> str:
    if isinstance(x, bytes):
        return f"{len(x)} bytes {x[:24].hex()}"
    s = repr(x)
    return s if len(s) <= n else s[:n] + f"... ({len(s)} chars)"


def _tail(text: str, n: int) -> str:
    return text[-n:]


def _log_stamp(text: str, marker: str) -> float | None:
    """The wall-clock stamp rcutils wrote on the first log line containing ``marker`` (``[INFO] [sec.nsec] ...``)."""
    for line in text.splitlines():
        if marker in line:
            parts = line.split("[")
            try:
                return float(parts[2].split("]")[0])
            except (IndexError, ValueError):
                return None
    return None


# -- the campaign ---------------------------------------------------------------------------------------------
def run_fuzz(messages: int = 10_000, restarts: int = 20, seed: int = 1, env: dict | None = None,
             log: Callable[[str], None] = print, workdir: str | None = None, probes: bool = True,
             restart_timeout: float = RESTART_TIMEOUT) -> FuzzResult:
    """The whole campaign (see the module docstring); ``env``: the cell's (this process must run in it).

    ``probes``: first measure two single messages that the fuzzing hits at random (one fake acknowledger on
    ``progress``, one ``spindle`` message just ahead of the stream), each released before the fuzzing."""
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import seed as hseed
    from hypothesis import strategies as st

    from .checks import warm_up
    t0 = time.monotonic()
    env = env if env is not None else isolated_env()
    r = FuzzResult(dds_profile=env.get(DDS_PROFILE_VARIABLE, ""),
                   discovery_range=env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", ""))
    rng = random.Random(seed)
    tmp = tempfile.TemporaryDirectory(prefix="fts_fuzz_") if workdir is None else None
    wd = Path(workdir or tmp.name)
    cell = Cell(env, namespace=f"fuzz{os.getpid()}", relay=False, persistence_path=str(wd / "learned.bin"),
                workdir=str(wd))
    try:
        cell.start()
        warm_up(cell, 2)
        fz = Fuzzer(cell, r, rng, log)
        fz.restart_timeout = restart_timeout
        fz.discover()
        # the restarts fall at random actions of the run, each after a random down time
        total = int(messages / (1 - CALL_SHARE)) + 1
        at = sorted(rng.sample(range(total // 20, total), min(restarts, max(total - total // 20, 0))))
        plan = deque((a, rng.uniform(0.0, 2.0)) for a in at)
        actions = [0]
        log(f"# {messages} messages, {restarts} kill -9 restarts at random actions; hypothesis seed {seed}")

        def fuzz_round(round_seed: int, n: int) -> None:
            @hseed(round_seed)
            @settings(max_examples=n, database=None, deadline=None, phases=[Phase.generate],
                      suppress_health_check=list(HealthCheck), report_multiple_bugs=False)
            @given(st.data())
            def one(data) -> None:
                actions[0] += 1
                try:
                    fz.step(data)
                except Exception as exc:         # a value rclpy refuses to build: the campaign's, not the cell's
                    if len(r.campaign_errors) < 100:
                        r.campaign_errors.append(f"{type(exc).__name__}: {str(exc)[:200]}")
                while plan and actions[0] >= plan[0][0]:
                    _, down = plan.popleft()
                    fz.restart(down=down)                # (in whatever state the fuzzing left it)
                fz.h.run_until(lambda: False, rng.choice((0.0, 0.0, 0.001, 0.003, 0.01)))
                fz.collect()
                if actions[0] % 25 == 0:
                    fz.check_nodes()
                    fz.check_progress()
                if actions[0] % 150 == 0:
                    fz.ensure_active(tries=1)            # after the lifecycle calls: back to active
                if actions[0] % 500 == 0:
                    log(f"# {r.messages} messages, {r.calls} calls, {len(r.restarts)} restarts, "
                        f"{len(cell.h.mon.u)} commands checked, {len(r.node_deaths)} deaths, {len(r.stalls)} stalls")
            one()
        if probes:
            r.fake_acknowledger = fz.probe_fake_acknowledger()
            r.spindle_ahead = fz.probe_spindle_ahead()
        for rounds in range(20):
            if r.messages >= messages:
                break
            left = int((messages - r.messages) / (1 - CALL_SHARE)) + 10
            fuzz_round(seed * 1000 + rounds, left)
        while plan:                                  # restarts planned past the last action: a short round each
            plan[0] = (actions[0], plan[0][1])
            fuzz_round(seed * 1000 + 100 + len(plan), 20)
        fz.collect(wait=CALL_TIMEOUT + 1.0)
        fz.check_nodes()
        fz.ensure_active()
        # the cell after the fuzzing: the nodes answer, the controller is back in the loop and learns
        h = cell.h
        n_m = len(h.mon.metrics)
        h.run_until(lambda: len(h.mon.metrics) >= n_m + 2, h.revs(3, margin=20.0))
        fz.check_nodes()
        fz.split_restarts()
        mon = h.mon
        r.out_of_range_outputs = mon.out_of_range
        r.slew_violations = mon.slew_violations
        r.violations = list(mon.violations)
        r.eta_violations = mon.eta_violations
        r.silent_runaways = mon.silent_runaways()
        # shown apart, not hidden: the iterations that ran away while the campaign had the controller killed
        r.runaways_while_killed = [x for x in mon.silent_runaways(dead=False)
                                   if x["iteration"] not in {y["iteration"] for y in r.silent_runaways}]
        for x in r.silent_runaways:          # the controller's statuses that judged it (level, output on)
            x["statuses"] = mon.statuses_between(x["t"] - x["seconds"], x["t"])
        for x in r.silent_runaways:          # what the campaign did in that iteration (and the second before it)
            x["campaign_did"] = fz.explain(x["t"] - x["seconds"] - 1.0, x["t"])
        r.outputs_checked = len(mon.u)
        r.iterations_measured = len(mon.metrics)
        r.own_skipped = dict(fz.own.skipped)
        r.node_status = {k: {kk: vv for kk, vv in v.items() if kk.startswith(("rejected", "refused", "callback",
                                                                                 "last_callback", "intake", "state",
                                                                                 "fault", "credit", "ackn"))}
                         for k, v in mon.others.items() if k.startswith(fz.ns)}
    finally:
        cell.close()
        if tmp is not None:
            tmp.cleanup()
    r.seconds = time.monotonic() - t0
    return r


# -- the command line -----------------------------------------------------------------------------------------
def _reexec(env: dict, argv: list[str]) -> None:
    """Run this campaign again in ``env`` (rcl and Fast DDS read discovery and profiles from the process env)."""
    keys = DISCOVERY_VARIABLES + ("ROS_DOMAIN_ID", DDS_PROFILE_VARIABLE)
    if all(os.environ.get(k, "") == env.get(k, "") for k in keys):
        return
    sys.stdout.flush()
    os.execve(sys.executable, [sys.executable, "-m", "fts_control.campaign.fuzz", *argv], env)


def fuzz_env(domain: int | None = None, dds_profile: str | None = None, udp: bool = False) -> dict:
    """The campaign's environment: a private domain on this host, the cell's Fast DDS profile (or ``none``).

    ``udp``: every process on UDP over the loopback only (``config/fastdds_udp.xml`` unless ``dds_profile``
    names another file), without shared memory; the discovery range is then SUBNET, because under LOCALHOST
    rmw_fastrtps replaces the profile's transports by shared memory + UDP (see that file's comment).
    """
    env = isolated_env(domain)
    if udp:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        if not dds_profile:
            dds_profile = str(ROOT / "config" / "fastdds_udp.xml")
    if dds_profile == "none":
        env[DDS_PROFILE_VARIABLE] = str(_empty_profile())
    elif dds_profile:
        env[DDS_PROFILE_VARIABLE] = str(Path(dds_profile).resolve())
    else:
        env.setdefault(DDS_PROFILE_VARIABLE, str(ROOT / "config" / "fastdds.xml"))
    env["PYTHONFAULTHANDLER"] = "1"          # a node that hangs is asked where (SIGABRT dumps its stacks to its log)
    return env


def _empty_profile() -> Path:
    """A Fast DDS profile file that changes nothing (the DDS defaults: the 'before' of the restart measurement)."""
    p = Path(tempfile.gettempdir()) / "fts_fastdds_defaults.xml"
    if not p.exists():
        p.write_text('<?xml version="1.0" encoding="UTF-8" ?>\n'
                     '<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"></profiles>\n')
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m fts_control.fuzz_report", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--messages", type=int, default=10_000)
    ap.add_argument("--restarts", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: a private one)")
    ap.add_argument("--dds-profile", default=None, metavar="FILE|none",
                    help="Fast DDS profile of every process (default: config/fastdds.xml; none: the DDS defaults)")
    ap.add_argument("--details", metavar="FILE", help="write every finding (deaths, stalls, restarts...) as JSON")
    ap.add_argument("--no-probes", action="store_true",
                    help="skip the two single-message probes before the fuzzing (fake acknowledger, spindle ahead)")
    ap.add_argument("--restart-timeout", type=float, default=RESTART_TIMEOUT,
                    help="seconds a restarted controller has to send its first command (else: a failed restart)")
    ap.add_argument("--udp", action="store_true",
                    help="UDP on the loopback only, no shared memory (config/fastdds_udp.xml, discovery range SUBNET)")
    a = ap.parse_args(argv)
    env = fuzz_env(a.domain, a.dds_profile, a.udp)
    if a.domain is None:
        argv += ["--domain", env["ROS_DOMAIN_ID"]]
    if a.dds_profile is None:
        argv += ["--dds-profile", env[DDS_PROFILE_VARIABLE]]
    _reexec(env, argv)
    r = run_fuzz(a.messages, a.restarts, a.seed, env, log=lambda s: print(s, flush=True), probes=not a.no_probes,
                 restart_timeout=a.restart_timeout)
    t = r.totals()
    print()
    print(f"messages sent          {t['messages']} ({t['malformed_messages']} malformed bytes)")
    print(f"calls                  {t['calls']} ({t['unanswered_calls']} unanswered: {dict(r.unanswered_by)}; "
          f"{t['calls_lost_to_restarts']} sent to a controller killed before it answered)")
    for u in r.unanswered[:4]:
        print(f"  {u['service']}: {u['request'][:160]}\n    {u['log'][-200:]}")
    print("by target              " + ", ".join(f"{k} {v}" for k, v in sorted(r.by_target.items())))
    print(f"node deaths            {t['node_deaths']}")
    for d in r.node_deaths[:5]:
        print(f"  {d['node']} exit {d['exit_code']} after {d['after_actions'][-2:]}\n    {d['log_tail'][-600:]}")
    print(f"out-of-range outputs   {t['out_of_range_outputs']}  ({t['outputs_checked']} commands checked)")
    print(f"slew-limit violations  {t['slew_violations']}")
    for v in r.violations[:5]:
        print(f"  {v}")
    print(f"silent runaways        {t['silent_runaways']}  ({t['iterations_measured']} iterations measured)")
    for x in r.silent_runaways:
        did = x.get("campaign_did", {})
        print(f"   iteration {x['iteration']}: e_rms {x['e_rms_true_nm']} nm over {x['seconds']} s; messages "
              f"{did.get('messages')}")
        for act in did.get("actions", [])[:25]:
            print(f"      {act}")
        for st in x.get("statuses", []):
            print(f"      status +{st['t']} s: level {st['level']}, output_on {st.get('output_on', '-')}, "
                  f"active {st.get('active', '-')}: {st['message'][:80]}")
    print(f"runaways while killed  {t['runaways_while_killed']}  (the campaign had killed the controller: its "
          "status stale, not judged)")
    for x in r.runaways_while_killed:
        print(f"   iteration {x['iteration']}: e_rms {x['e_rms_true_nm']} nm over {x['seconds']} s")
    print(f"stalls                 {t['stalls']}")
    for s in r.stalls[:5]:
        print(f"  {s['seconds']} s, controller {s['controller_state']}, released by {s['released_by'] or 'nothing'}; "
              f"after {s['after_actions'][-3:]}")
    print(f"restarts               {t['restarts']} (failed {t['restarts_failed']}), seconds {t['restart_seconds']}")
    print(f"  of which start-up    {t['restart_startup_seconds']} (process start to 'active: output on')")
    print(f"  rejoin (DDS), max    {t['restart_rejoin_seconds_max']} s (active to its first command here)")
    print(f"accepted parameter changes (put back): {dict(r.accepted_parameters)}")
    print(f"lifecycle recoveries   {dict(r.lifecycle_recoveries)}")
    if r.campaign_errors:
        print(f"campaign errors        {len(r.campaign_errors)}: {r.campaign_errors[:3]}")
    print(f"DDS profile            {t['dds_profile'] or '(none)'} (discovery range {t['discovery_range']}); "
          f"campaign time {t['seconds']} s")
    if a.details:
        with open(a.details, "w") as f:
            json.dump(r.details(), f, indent=1, default=str)
    print(json.dumps(t, default=str), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
