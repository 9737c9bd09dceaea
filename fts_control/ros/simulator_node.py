"""The simulator node: the FTS plant and spindle of fts_sim behind ROS 2 topics.

    ros2 run fts_control simulator --ros-args --params-file config/scenarios/nominal.yaml

Publishes ``encoder`` (every sample; ``effort`` = the voltage on the DAC over the interval before
the sample, held or late commands included), ``spindle`` (every ``spindle_divider``),
``clock`` (every ``clock_divider``; stamps carry the exact sample time; in the cell's namespace:
``/clock`` without one) and ``/diagnostics``; takes ``command``.  Modes:

* ``lockstep`` (default): sample k+1 goes out only after the command for sample k
  came back *and* no acknowledger on ``progress`` (the supervisor; a recorder started
  with ``--ack``) is more than ``lockstep.ack_window`` samples behind: the result does
  not depend on transport speed or load and equals the offline experiment's, and a
  lagging reader slows the cell instead of losing samples.  An acknowledger that
  leaves (``-2``) or whose process is gone from the graph no longer holds the cell;
  one that joins (``-1``) is counted from the sample it can first take;
* ``free_running``: paced by the wall clock at 1/sample_time; a command that is not
  there at its sample's deadline is counted missing (the last one is held, as a
  DAC does), one arriving after it counted late; the achieved rate is reported.

The node is a thin shell: the maths is :class:`fts_sim.plant.FtsPlant`.
"""
from __future__ import annotations

import math
import sys
import time
from collections import deque
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from fts_sim.plant import FtsPlant

from ..core import params as P
from ..core.dac_fallback import DacFallback
from . import inline_loop, message_info, parameters, process, qos, stamps
from .node_log import FastLog
from .wire import JointStateWire, decode


class SimulatorNode(FastLog, Node):
    def __init__(self, name: str = "simulator", namespace: str = "", **kw: Any) -> None:
        super().__init__(name, namespace=namespace, **kw)
        self.p = parameters.declare_parameters(self, P.roles("simulator"))
        self.plant = FtsPlant(self.p)
        self.ts_ns = int(round(self.p["sample_time"] * 1e9))
        self.lockstep = self.p["mode"] == "lockstep"
        self.spindle_div = self.p["spindle_divider"]
        self.clock_div = self.p["clock_divider"]
        self.max_samples = self.p["max_samples"]
        self.ack_window = self.p["lockstep.ack_window"] if self.lockstep else 0
        self.n_ackers = self.p["lockstep.acknowledgers"] if self.ack_window else 0

        self.pub_enc = self.create_publisher(JointState, "encoder", qos.QOS_SAMPLES)
        self.pub_spindle = (self.create_publisher(JointState, "spindle", qos.QOS_PHASE)
                            if self.p["spindle.publish"] else None)
        self.pub_clock = self.create_publisher(Clock, "clock", qos.QOS_CLOCK)   # per cell: see topics.py
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", qos.QOS_DIAG)
        self.sub_cmd = self.create_subscription(JointState, "command", self.on_command, qos.QOS_SAMPLES, raw=True)
        # raw and taken with its message info only (the publisher's GID: who may acknowledge, issue 10)
        self.sub_progress = self.create_subscription(JointState, "progress", self.on_progress, qos.QOS_PROGRESS,
                                                     raw=True, callback_group=inline_loop.InlineOnly())
        # two axes on one spindle: the phase is the machine's (another drive publishes it); this drive only
        # watches it to start after it has begun (its own spindle model runs the same motion, unpublished)
        self.spindle_source = self.p["spindle.publish"]
        self.sub_machine_spindle = None if self.spindle_source else self.create_subscription(
            JointState, "spindle", self._on_machine_spindle, qos.QOS_PHASE)
        self.machine_spindle_seen = 0      # phase messages of the machine's stream seen before the start
        self.create_service(Trigger, "~/stop", self._srv_stop)
        self.create_timer(1.0, self.publish_diagnostics)
        parameters.live_parameter_guard(self, self.p, self._apply_live)

        # messages are built once and mutated per sample (a JointState costs ~5 us to build)
        # position = [y_meas, y_true], effort = the DAC voltage over the interval before the sample (both joints)
        self._enc = JointStateWire(["fts_z", "fts_z_true"], position=2, effort=2)
        self._enc_bytes = b""
        self._u_on_dac = 0.0       # DAC output (V) over the interval that ends at the next sample
        self._cmd = JointStateWire(["fts_piezo"], position=1, effort=1)
        self._spd = JointState(name=["spindle"], position=[0.0], velocity=[0.0])
        self._clk = Clock()
        self.k = -1                # last sample published
        self.u_last = 0.0
        self.started = False
        self.stopped = False
        self.stale_commands = 0    # wrong stamp in lockstep (duplicate / out of order)
        self.late_commands = 0
        self.missing_commands = 0
        self.skipped_samples = 0       # composed, behind: samples the controller was not handed (the newest was)
        self._got_command_for = -1
        self._newest_cmd = -1
        self._t0 = 0.0
        self._wall_start = 0.0
        self._sent_at = 0.0
        self.resent = 0            # lockstep re-publications of an unanswered sample
        # lockstep credit: acknowledger -> last sample it took (every earlier one too)
        self.acked: dict[str, int] = {}
        self._min_acked = -1
        self._held = False         # command k applied, sample k+1 held back for credit
        self._held_since = 0.0
        self.credit_waits = 0      # times the cell waited for an acknowledger
        self.credit_wait_s = 0.0   # wall time spent waiting for them
        self.ackers_lost = 0       # acknowledgers dropped: gone from the graph without saying so
        self._last_graph_check = 0.0
        # who may acknowledge (lockstep.acknowledger_nodes): the node of the message's publisher, from its GID
        self._ack_nodes = self._acknowledger_nodes(self.p["lockstep.acknowledger_nodes"])
        self._ack_taker = message_info.taker(self.sub_progress)
        self._ack_owner: dict[int, str] = {}       # progress publisher GID -> its node (the graph, cached)
        self._ack_lookup_at = -1.0
        self._ack_gid: dict[str, int | None] = {}  # acknowledger -> its publisher's GID
        self._ack_moved: dict[str, float] = {}     # acknowledger -> when it last joined or advanced (monotonic)
        self.progress_rejected = 0    # acknowledgements of a publisher that is no acknowledger node (dropped)
        self.ackers_timed_out = 0     # acknowledgers that held the cell lockstep.ack_timeout without advancing
        self._refused_logged: set[str] = set()
        self._local: tuple | None = None   # composed with its controller: direct sinks (connect_local)
        self._cmd_at = 0.0                 # composed: host time the newest command came
        self._u_dac = 0.0                  # composed: the command on the DAC
        # composed: (host time it came, volts) of the commands not on the DAC yet; at a latch the DAC takes the
        # newest that had come by then (a late command is applied at the next latch, not dropped when the one
        # after it is late too: that left the DAC open-loop for many samples, 2026-12-23)
        self._cmd_queue: deque[tuple[float, float]] = deque(maxlen=8)
        self._period = self.p["sample_time"] / self.p["rate_factor"]
        # free-running: the DAC at a latch that found no new command (dac.on_missing: hold or a first-order hold)
        self._dac = DacFallback.from_params(self.p)
        self._fresh = False                # separate processes: a command came since the last latch

    # -- per sample ---------------------------------------------------------------
    def publish_sample(self) -> None:
        if self._local is not None:          # composed with its controller (real-time loop): hand over first
            self._publish_local()
            return
        plant = self.plant
        k = plant.k
        self.k = k
        t_ns = k * self.ts_ns
        if k % self.spindle_div == 0 and self.spindle_source:
            # the phase message of this stamp goes just before its encoder sample: a receiver that
            # drains the spindle subscription before deciding sample k has it (and waits for it in
            # lockstep when the stream's period says it is due)
            sp = plant.spindle
            m = self._spd
            stamps.set_stamp(m.header.stamp, t_ns)
            m.position[0] = sp.theta
            m.velocity[0] = sp.omega
            self.pub_spindle.publish(m)
        u = self._u_on_dac
        self._enc_bytes = self._enc.pack(t_ns, (plant.measure(), plant.x[plant.out_index], u, u))
        self.pub_enc.publish(self._enc_bytes)
        self._sent_at = time.monotonic()
        if k % self.clock_div == 0:
            stamps.set_stamp(self._clk.clock, t_ns)
            self.pub_clock.publish(self._clk)

    def _apply(self, u: float) -> None:
        """Put ``u`` on the DAC for the interval to the next sample (its message reports it) and advance."""
        self._u_on_dac = self.plant.dac(u)
        self.plant.apply(u)

    def on_command(self, raw: bytes) -> None:
        got = self._cmd.unpack(raw)
        if got is None:                      # another layout: the general decoder
            msg = decode(raw)
            if len(msg.effort) < 1:
                self.stale_commands += 1
                return
            t_ns, u = stamps.stamp_ns(msg.header.stamp), msg.effort[0]
        else:
            t_ns, u = got[0], got[1][1]
        self.on_command_value(t_ns, u)

    def on_command_value(self, t_ns: int, u: float) -> None:
        """The command for the sample stamped ``t_ns``: ``u`` volts (composed in the real-time loop: by call)."""
        k = t_ns // self.ts_ns
        if self.stopped:
            return
        if self.lockstep:
            if k != self.k or k == self._got_command_for:
                self.stale_commands += 1
                return
            self._got_command_for = k
            self.u_last = u
            self._apply(self.u_last)
            if self.max_samples and self.plant.k >= self.max_samples:
                self.stopped = True
                return
            if self.ack_window and self.acked and self.plant.k - self._min_acked > self.ack_window:
                self._hold()                 # an acknowledger is a window behind: wait for its credit
                return
            self.publish_sample()
        else:
            if k <= self._newest_cmd or k > self.k:
                self.stale_commands += 1     # older than one already applied, or from the future
                return
            if k < self.k:                   # after its sample's deadline: a DAC takes it when it comes
                self.late_commands += 1
            elif self._local is not None:    # composed: judged on the host clock against the next latch
                self._cmd_at = time.monotonic()
                self._cmd_queue.append((self._cmd_at, u))
                if self._cmd_at > self._t0 + (k + 1) * self._period:
                    self.late_commands += 1
            self._newest_cmd = k
            self._got_command_for = k
            self.u_last = u
            self._fresh = True

    # -- lockstep credit ------------------------------------------------------------
    @inline_loop.with_message_info
    def on_progress(self, raw: bytes, info: Any = None) -> None:
        """An acknowledgement: ``frame_id`` has taken every encoder sample up to ``position[0]``.

        It counts only if its publisher belongs to an acknowledger node that the frame_id names
        (:meth:`_counts`): a peer's message neither joins, replaces nor holds an acknowledger.
        """
        try:
            msg = decode(raw)
        except Exception:                         # bytes that are no JointState: a peer's
            self.progress_rejected += 1
            return
        who = msg.header.frame_id
        if not who or not len(msg.position):
            return
        k = msg.position[0]
        if not math.isfinite(k):
            return
        if not self._counts(who, info.gid if info is not None else None):
            return
        k = int(k)
        now = time.monotonic()
        if k == -2:                               # leaving: it no longer holds the cell
            if self._forget(who):
                self.get_logger().info(f"acknowledger {who} left")
        elif k < 0:                               # ready: counted from the next sample it can take
            if who not in self.acked:
                # a restarted node (same name, another pid) takes its predecessor's place: the dead one
                # would hold the cell until DDS drops its participant (Fast DDS's lease, ~20 s)
                name = who.rsplit("@", 1)[0]
                for old in [w for w in self.acked if w.rsplit("@", 1)[0] == name]:
                    self._forget(old)
                    self.ackers_lost += 1
                    self.get_logger().warning(f"acknowledger {old} replaced by {who} (restarted)")
                self.acked[who] = self.k
                self._ack_moved[who] = now
                if self.started:
                    self.get_logger().info(f"acknowledger {who} joined at sample {self.k + 1}")
        elif who in self.acked:
            if k > self.acked[who]:
                self.acked[who] = k
                self._ack_moved[who] = now
        else:
            self.acked[who] = k
            self._ack_moved[who] = now
        self._update_credit()

    def _acknowledger_nodes(self, text: str) -> set[str] | None:
        """lockstep.acknowledger_nodes as fully qualified node names (None: any node)."""
        names = text.replace(",", " ").split()
        if "*" in names:
            return None
        ns = self.get_namespace().rstrip("/")
        return {n if n.startswith("/") else f"{ns}/{n}" for n in names}

    def _command_publishers(self) -> list[str]:
        """The nodes that publish ``command`` to this drive, as its graph names them (not yet named: left out)."""
        try:
            infos = self.get_publishers_info_by_topic(self.sub_cmd.topic_name)
        except Exception:                   # (a graph query during shutdown)
            return []
        return sorted({n for n in (message_info.node_fqn(i) for i in infos) if n is not None})

    def _progress_publishers(self) -> dict[int, str | None]:
        """GID -> fully qualified node of every publisher of ``progress`` in the graph (None: not named yet)."""
        return {message_info.gid_key(i.endpoint_gid): message_info.node_fqn(i)
                for i in self.get_publishers_info_by_topic(self.sub_progress.topic_name)}

    def _counts(self, who: str, gid: int | None) -> bool:
        """An acknowledgement counts if ``who`` (node@process) names an acknowledger node and, with the
        message info, the publisher ``gid`` belongs to that very node (the graph; looked up again for an
        unknown GID at most every 50 ms, so a flood of strangers costs little).  Else dropped, counted."""
        name = who.rsplit("@", 1)[0]
        if self._ack_nodes is not None and name not in self._ack_nodes:
            return self._refuse(who, "not one of lockstep.acknowledger_nodes")
        if gid is not None:
            owner = self._ack_owner.get(gid)
            if owner is None:
                # not yet named in the graph (the endpoint is discovered before its node's info): look again
                now = time.monotonic()
                if now - self._ack_lookup_at >= 0.05:
                    self._ack_lookup_at = now
                    self._ack_owner = self._progress_publishers()
                    owner = self._ack_owner.get(gid)
            if owner is None:
                return False        # not named in the graph yet: not counted as a refusal (an acknowledger repeats)
            if owner != name:
                # (an acknowledger's first message may come before the graph names it: it repeats -1)
                return self._refuse(who, f"its publisher is {'node ' + owner if owner else 'not in the graph'}")
        self._ack_gid[who] = gid
        return True

    def _refuse(self, who: str, why: str) -> bool:
        self.progress_rejected += 1
        if len(self._refused_logged) < 20 and who not in self._refused_logged:
            self._refused_logged.add(who)
            self.get_logger().warning(f"progress from {who[:80]!r} does not count ({why}): dropped")
        return False

    def _forget(self, who: str) -> bool:
        """``who`` no longer holds the cell; False if it was not an acknowledger."""
        self._ack_gid.pop(who, None)
        self._ack_moved.pop(who, None)
        return self.acked.pop(who, None) is not None

    def take_progress(self) -> None:
        """Take the acknowledgements waiting (before the start, when the inline loop does not run yet)."""
        t = self._ack_taker
        while (raw := t.take()) is not None:
            self.on_progress(raw, t)

    def _update_credit(self) -> None:
        self._min_acked = min(self.acked.values()) if self.acked else -1
        if self._held and (not self.acked or self.plant.k - self._min_acked <= self.ack_window):
            self._held = False
            self.credit_wait_s += time.monotonic() - self._held_since
            if not self.stopped:
                self.publish_sample()

    def _hold(self) -> None:
        self._held = True
        self._held_since = time.monotonic()
        self.credit_waits += 1

    def _drop_vanished_acknowledgers(self, now: float) -> None:
        """Held for long: an acknowledger whose process left the graph (killed) no longer holds the cell."""
        if now - self._last_graph_check < 1.0:
            return
        self._last_graph_check = now
        owners = self._ack_owner = self._progress_publishers()
        gone = [w for w in self.acked if self._ack_gid.get(w) is not None and self._ack_gid[w] not in owners]
        while True:                 # without message info (no GID): by count, the slowest first
            blind = [w for w in self.acked if self._ack_gid.get(w) is None and w not in gone]
            if not blind or len(self.acked) - len(gone) <= len(owners):
                break
            gone.append(min(blind, key=self.acked.get))
        for who in gone:
            self._forget(who)
            self.ackers_lost += 1
            self.get_logger().warning(f"acknowledger {who} is gone (no progress publisher left for it): "
                                      "the cell no longer waits for it")
        self._update_credit()

    def _drop_stuck_acknowledgers(self, now: float) -> None:
        """Held ``lockstep.ack_timeout`` by acknowledgers that have not advanced for as long: they no longer
        hold the cell (a hung process; one that advances again counts again)."""
        limit = self.p["lockstep.ack_timeout"]
        if not limit or not self._held or now - self._held_since < limit:
            return
        k = self.plant.k
        stuck = [w for w, a in self.acked.items()
                 if k - a > self.ack_window and now - self._ack_moved.get(w, 0.0) >= limit]
        for who in stuck:
            self._forget(who)
            self.ackers_timed_out += 1
            self.get_logger().warning(f"acknowledger {who} held the cell {limit:g} s without advancing "
                                      "(lockstep.ack_timeout): the cell no longer waits for it")
        if stuck:
            self._update_credit()

    def ready(self) -> bool:
        """The acknowledgers the run waits for have said they are ready."""
        return len(self.acked) >= self.n_ackers

    def tick(self, now: float) -> float | None:
        """Free-running pacing: publish every sample whose wall time has come; seconds to the next.

        In lockstep: re-publish the pending sample (and the spindle phase at it) when its
        command is overdue, so a controller restarted after a crash picks the run up.
        """
        if not self.started or self.stopped:
            return None
        if self.lockstep:
            if self._held:
                if now - self._held_since >= 1.0:
                    self._drop_vanished_acknowledgers(now)
                    self._drop_stuck_acknowledgers(now)
                rs = self.p["resend_timeout"]
                if rs and now - self._sent_at >= rs:
                    # held for credit: the last sample again, a heartbeat (same stamp, already answered):
                    # the sample clock is paused, the drive is alive, so the controller's liveness check
                    # (safety.liveness_timeout) does not take a waiting cell for a dead one
                    if self.spindle_source:
                        self.pub_spindle.publish(self._spd)
                    self.pub_enc.publish(self._enc_bytes)
                    self.resent += 1
                    self._sent_at = now
                return 0.05
            rs = self.p["resend_timeout"]
            if not rs:
                return None
            if now - self._sent_at >= rs:
                # the last phase message as it was (same stamp: a receiver that has it drops the copy; a
                # restarted controller extrapolates from it as from the original), then the same sample
                if self.spindle_source:
                    self.pub_spindle.publish(self._spd)
                self.pub_enc.publish(self._enc_bytes)  # the same sample, the same reading
                self.resent += 1
                self._sent_at = now
            return max(self._sent_at + rs - now, 0.0)
        ts = self.p["sample_time"] / self.p["rate_factor"]
        while now >= self._t0 + (self.plant.k + 1) * ts:
            if self._local is not None:
                # composed, latches served late after a stall: the DAC holds what it had at the latch's host time
                latch = self._t0 + (self.plant.k + 1) * ts
                q = self._cmd_queue
                fresh = False
                while q and q[0][0] <= latch:
                    self._u_dac = q.popleft()[1]
                    fresh = True
                if self._got_command_for != self.k or self._cmd_at > latch:
                    self.missing_commands += 1
                # a late command that came since the last latch goes on; none at all: dac.on_missing
                self._apply(self._dac.put(self._u_dac) if fresh else self._dac.missing())
            else:
                if self._got_command_for != self.k:
                    self.missing_commands += 1
                self._apply(self._dac.put(self.u_last) if self._fresh else self._dac.missing())
                self._fresh = False
            if self.max_samples and self.plant.k >= self.max_samples:
                self.stopped = True
                return None
            if self._local is not None and now >= self._t0 + (self.plant.k + 1) * ts:
                # composed, behind after a stall: this sample is already a latch old.  A rig's drive hands
                # the controller its newest sample, so does this one: the plant, the topics and the
                # supervisor get every sample, the controller only the newest (it sees a stamp gap, counted
                # missing, the commands for the skipped ones held); serving the backlog in order kept every
                # later command late once the per-sample work had once fallen behind
                self.skipped_samples += 1
                self._publish_local(control=False)
            else:
                self.publish_sample()
        return self._t0 + (self.plant.k + 1) * ts - now

    def _on_machine_spindle(self, _msg: JointState) -> None:
        self.machine_spindle_seen += 1

    def start(self) -> None:
        if self.sub_machine_spindle is not None:       # only needed to start: the readers of this axis have it
            self.destroy_subscription(self.sub_machine_spindle)
            self.sub_machine_spindle = None
        self.started = True
        self._wall_start = time.monotonic()
        self._t0 = self._wall_start
        self.publish_sample()
        if self._local is not None:
            # composed: the sample clock runs from the first command on the DAC.  Sample 0's one-off costs (first
            # calls, ~1.5 ms here: its command is marked late) would otherwise make the next ten or so latches
            # find no command, a start-up kick the loop answered with a following-error fault (2026-12-23)
            self._t0 = self._cmd_at = time.monotonic()

    @property
    def done(self) -> bool:
        return self.stopped

    # -- the drive seam (fts_control.ros.drive): direct hand-over in one process --------------------
    def connect_local(self, on_spindle, on_encoder, after, set_latched) -> None:
        """Deliver each sample by call (:class:`fts_control.ros.drive.SimulatedDrive`): the controller's
        ``on_encoder`` first (its command comes back through :meth:`on_command` within the call), then the
        topics are published, then ``after`` (a composed supervisor).  The host time of each latch goes to
        ``set_latched`` first."""
        self._local = (list(on_spindle), on_encoder, list(after), set_latched)

    def _publish_local(self, control: bool = True) -> None:
        on_spindle, on_encoder, after, set_latched = self._local
        plant = self.plant
        k = plant.k
        self.k = k
        t_ns = k * self.ts_ns
        if control:
            set_latched(self._t0 + k * self.p["sample_time"] / self.p["rate_factor"])
        phase = k % self.spindle_div == 0 and self.spindle_source
        if phase:
            sp = plant.spindle
            theta, omega = sp.theta, sp.omega
            for sink in on_spindle:
                sink(theta, omega, t_ns)     # numbers (the message's fields cost ~5 us a reader to read back)
        u = self._u_on_dac
        values = (plant.measure(), plant.x[plant.out_index], u, u)
        if control:
            on_encoder(t_ns, values)         # -> controller -> on_command: the deadline's part ends here
        if phase:
            pub = self.pub_spindle
            if getattr(pub, "open", True):   # the message only for a reader (see realtime.GatedPublisher)
                m = self._spd
                stamps.set_stamp(m.header.stamp, t_ns)
                m.position[0] = theta
                m.velocity[0] = omega
                pub.publish(m)
        pub = self.pub_enc
        if getattr(pub, "open", True):       # the bytes only for a reader (the gate: see realtime.GatedPublisher)
            pub.publish(self._enc.pack(t_ns, values))
        self._sent_at = time.monotonic()
        for sink in after:
            sink(t_ns, values)
        if k % self.clock_div == 0 and getattr(self.pub_clock, "open", True):
            stamps.set_stamp(self._clk.clock, t_ns)
            self.pub_clock.publish(self._clk)
        plant.prepare()                      # the next interval now, not at its latch (FtsPlant.prepare)

    def hot(self) -> list:
        """Subscriptions taken inline, every sample (the acknowledgements release a held sample)."""
        return [(self.sub_cmd, self.on_command)] + ([(self.sub_progress, self.on_progress)] if self.ack_window else [])

    # -- slow path ----------------------------------------------------------------
    def rate(self) -> float:
        wall = time.monotonic() - self._wall_start if self.started else 0.0
        return self.plant.k / wall if wall > 0 else 0.0

    def status(self) -> DiagnosticStatus:
        level = DiagnosticStatus.OK
        msg = "running" if self.started and not self.stopped else ("stopped" if self.stopped else "waiting for peers")
        if self._held:
            msg += f", waiting for an acknowledger ({time.monotonic() - self._held_since:.1f} s)"
        if self.ackers_lost:
            level = DiagnosticStatus.WARN
            msg += f", {self.ackers_lost} acknowledgers lost"
        if self.ackers_timed_out or self.progress_rejected:
            level = DiagnosticStatus.WARN
            msg += (f", {self.ackers_timed_out} acknowledgers timed out, {self.progress_rejected} progress "
                    "messages of no acknowledger dropped")
        if not self.lockstep and (self.missing_commands or self.late_commands):
            level = DiagnosticStatus.WARN
            msg += f", {self.missing_commands} missing / {self.late_commands} late commands"
        values = {"mode": self.p["mode"], "scenario": self.p["scenario"], "samples": self.plant.k,
                  "sim_time_s": f"{self.plant.t:.4f}", "rate_samples_per_s": f"{self.rate():.0f}",
                  "late_commands": self.late_commands, "missing_commands": self.missing_commands,
                  "skipped_samples": self.skipped_samples,
                  "stale_commands": self.stale_commands, "resent_samples": self.resent,
                  "ack_window": self.ack_window, "acknowledgers": ",".join(sorted(self.acked)),
                  "slowest_acknowledged": self._min_acked, "credit_waits": self.credit_waits,
                  "credit_wait_s": f"{self.credit_wait_s:.3f}", "acknowledgers_lost": self.ackers_lost,
                  "acknowledgers_timed_out": self.ackers_timed_out, "rejected.progress": self.progress_rejected,
                  "progress_source_check": "gid" if self._ack_taker.available else self._ack_taker.reason,
                  # who commands this drive, in its own (long-established) view of the graph: a tool that just
                  # joined (identify) may not have discovered them yet
                  "command_publishers": ",".join(self._command_publishers())}
        return DiagnosticStatus(level=level, name=f"{self.get_fully_qualified_name()}", message=msg,
                                hardware_id="fts_sim",
                                values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def publish_diagnostics(self) -> None:
        arr = DiagnosticArray(status=[self.status()])
        stamps.set_stamp(arr.header.stamp, max(self.k, 0) * self.ts_ns)
        self.pub_diag.publish(arr)

    def _apply_live(self, p: dict) -> None:
        if p["spindle.rpm"] != self.p["spindle.rpm"]:
            self.plant.spindle.set_rpm(p["spindle.rpm"], self.plant.t)   # angle stays continuous
            self.get_logger().info(f"spindle speed {p['spindle.rpm']} rpm from t = {self.plant.t:.4f} s")

    def _srv_stop(self, request, response):
        self.stopped = True
        response.success = True
        response.message = f"stopped after {self.plant.k} samples"
        return response


def settle(ex, seconds: float = 1.0) -> None:
    """Free-running starts the wall clock at once: give the reliable readers just matched time to
    finish their handshake first (their first samples otherwise come tens of ms late)."""
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end and rclpy.ok():
        ex.spin_once(timeout_sec=0.02)


def peers_ready(node: SimulatorNode, others: int = 0) -> bool:
    """Everyone the first sample waits for is there: subscribers of the per-sample topics (the cell's
    ``expect_subscribers`` plus ``extra_subscribers``, e.g. a recorder), in lockstep a command publisher
    and the ready acknowledgers.  ``others``: subscribers of the cell in this process (composed)."""
    extra = node.p["extra_subscribers"]
    n = node.p["expect_subscribers"] + extra
    if node.ack_window:
        node.take_progress()                 # the ready (-1) acknowledgers: the inline loop takes them from the start
    if node.pub_enc.get_subscription_count() < n:
        return False
    if node.pub_clock.get_subscription_count() < node.p["clock_readers"]:
        return False
    if node.spindle_source:
        if node.pub_spindle.get_subscription_count() < (node.p["spindle.readers"] or n):
            return False
    elif node.machine_spindle_seen < 3:
        # the machine's phase stream has not begun yet; three messages: this axis's readers know the stream's
        # period (the time the next one is due) before this axis's first sample, so they wait for a due
        # message even when this axis runs ahead of the spindle source
        return False
    if extra:
        # a recorder records the controller's topics too: it must be there before the first command
        if (node.pub_clock.get_subscription_count() < extra or node.count_subscribers("command") < 1 + extra
                or node.count_subscribers("controller_state") < extra):
            return False
    if node.lockstep and (node.sub_cmd.get_publisher_count() < 1 or not node.ready()):
        return False
    return True


def wait_for_peers(node: SimulatorNode, ex, poll=None) -> bool:
    """Spin ``ex`` until :func:`peers_ready` (``poll(now)`` is called each round: a composed supervisor's
    hello); then, with a recorder, a short settle so its readers finish matching the other writers."""
    t_end = time.monotonic() + node.p["start_timeout"]
    while not peers_ready(node):
        if time.monotonic() > t_end or not rclpy.ok():
            return False
        ex.spin_once(timeout_sec=0.02)
        if poll is not None:
            poll(time.monotonic())
    if node.p["extra_subscribers"] or not node.lockstep:
        # the graph shows a recorder's readers before the controller's writers have matched them: give
        # them time (an acknowledging recorder says ready only once matched: bag_record --ack)
        settle(ex, 2.0 if node.p["extra_subscribers"] else 1.0)
    return True


def _wait_for_peers(node: SimulatorNode, ex) -> int | None:
    if not wait_for_peers(node, ex):
        node.get_logger().error(f"peers did not appear within start_timeout: no start "
                                f"({node.pub_enc.get_subscription_count()} encoder subscribers, "
                                f"{len(node.acked)} of {node.n_ackers} acknowledgers)")
        return 1
    node.start()
    return None


def deliver_clock(node: SimulatorNode, timeout: float = 10.0) -> bool:
    """Before leaving: the ``clock_readers`` asked for have the last clock (reliable, acknowledged)."""
    if not node.p["clock_readers"]:
        return True
    ok = node.pub_clock.wait_for_all_acked(Duration(seconds=timeout))
    if not ok:
        node.get_logger().warning(f"the last clock not acknowledged by every reader within {timeout:g} s")
    return ok


def _report(node: SimulatorNode, ex) -> None:
    deliver_clock(node)
    node.publish_diagnostics()
    node.get_logger().info(f"done: {node.plant.k} samples, {node.rate():.0f} samples/s, "
                           f"{node.missing_commands} missing, {node.late_commands} late, "
                           f"{node.stale_commands} stale commands, waited {node.credit_wait_s:.2f} s "
                           f"for acknowledgers ({node.credit_waits} times)")


def main(argv: list[str] | None = None) -> int:
    """Entry point (ros2 run fts_control simulator)."""
    inline_loop.use_cell_dds_profile()       # its writers' heartbeat: a restarted controller's first sample
    return process.run_node("simulator", SimulatorNode, argv, prepare=_wait_for_peers, done=lambda n: n.done,
                       finish=_report)


if __name__ == "__main__":
    sys.exit(main())
