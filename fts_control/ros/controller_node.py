"""The controller node: encoder + spindle phase in, voltage command out.  A managed (lifecycle) node.

    ros2 run fts_control controller --ros-args --params-file config/scenarios/nominal.yaml -p law:=ilc_asmc

A thin shell around :class:`fts_control.core.safety.SafeController` wrapping
:class:`fts_control.core.controller.Controller` (the same objects the offline experiment
runs, so both give the same numbers):

* lifecycle: **configure** reads and validates every parameter, the tool path and the
  learned-signal file, and builds the core, or fails naming the parameter and its
  allowed range (the node never runs half-configured); **activate** starts the
  output; **deactivate** ramps the output to ``safety.safe_voltage`` at
  ``safety.slew_rate`` and holds it there.  With ``autostart`` (default) the node
  configures and activates itself, so plain ``ros2 run`` works; a start-up fault
  then ends the process with exit code 2;
* ``encoder`` (every sample) and ``spindle`` (lower rate; theta is extrapolated to
  each encoder stamp, :mod:`fts_control.core.spindle_phase`) are taken inline
  (:class:`fts_control.ros.inline_loop.InlineLoop`); every encoder sample is answered exactly once,
  in order, by one ``command`` with the sample's stamp;
* the command is a ``sensor_msgs/JointState`` (name ``fts_piezo``): ``effort`` = the
  DAC voltage, ``position`` = the reference y_d at that sample.  JointState is the
  common_interfaces type that carries a header and names its actuator, as
  ros2_control does; carrying y_d makes a recording self-contained;
* bad input (NaN, Inf, out of range, duplicate or out-of-order stamps) is rejected,
  counted and answered with the held output; a watchdog fault (samples missing or
  stale, spindle stopped, non-finite output) ramps to the safe voltage, freezes
  learning and eta_hat, reports ERROR on ``/diagnostics`` and stays latched until
  ``~/reset_fault``;
* ``iteration_boundary`` (from the supervisor) arms learning at the next spindle
  index; without the supervisor, learning stops (the learned signal keeps playing);
* the learned signal is saved atomically at iteration boundaries
  (``persistence.path``) and loaded at configure if it matches;
* gains are live parameters (``ros2 param set``), validated against the parameter
  table and refused with the reason; services ``~/reset_learning`` (Trigger),
  ``~/set_learning`` (SetBool: true = learn, false = freeze), ``~/reset_fault`` (Trigger).
"""
# Size: over 500 lines on purpose: the controller's lifecycle, services, live parameters, tool-path hand-over and
# diagnostics; each callback is short, the maths is in core/ (to be split into a lifecycle shell and a diagnostics
# room).
from __future__ import annotations

import cmath
import math
import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

from ..core import params as P
from ..core import persistence
from ..core.config import RealtimeConfig
from ..core.controller import Controller
from ..core.guard import SourceFilter
from ..core.safety import SafeController
from . import from_node, guards, inline_loop, message_info, parameters, path_worker, process, qos, spindle_input, stamps
from .node_log import FastLog
from .realtime_timing import TIMING_KEYS, ClockLine, TimingLog, summarize
from .wire import JointStateWire, decode

ROLES = P.roles("controller")   # its own parameters and the shared ones (core.params)
#: an active controller without a single sample for longer than this says so (WARN on /diagnostics, one log line), s
NO_SAMPLE_WARN_S = 5.0


class ControllerNode(FastLog, LifecycleNode):
    def __init__(self, name: str = "controller", namespace: str = "", **kw: Any) -> None:
        super().__init__(name, namespace=namespace, **kw)
        guards.refuse_invalid_transitions(self)      # an invalid transition is refused, never raised
        self.callback_errors = guards.CallbackErrors()   # the loop's own, once it runs
        self.bad_boundaries = 0                          # iteration_boundary messages refused
        self._active_since = 0.0                         # monotonic time of the last activation
        self._no_sample_logged = True                    # the no-sample WARN logged for this activation
        self.start_errors: list[str] = []
        # reconfigurable: the non-live parameters (safety limits...) are set while unconfigured, read at configure
        self.p = parameters.declare_parameters(self, ROLES, errors=self.start_errors, reconfigurable=True)
        self.declare_parameter("autostart", True)
        self.ts_ns = int(round(float(self.p["sample_time"]) * 1e9))

        self.pub_cmd = self.create_publisher(JointState, "command", qos.QOS_SAMPLES)
        self.pub_state = self.create_publisher(JointState, "controller_state", qos.QOS_STATE)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", qos.QOS_DIAG)
        # taken by the inline loop only, with the publisher's GID (the source check)
        self.sub_enc = self.create_subscription(JointState, "encoder", self.on_encoder, qos.QOS_SAMPLES, raw=True,
                                                callback_group=inline_loop.InlineOnly())
        self.sub_spindle = self.create_subscription(JointState, "spindle", self.on_spindle, qos.QOS_PHASE,
                                                    raw=True, callback_group=inline_loop.InlineOnly())
        # the supervisor's announcements and tool-path switches: from the supervisor only (from_node)
        self.boundary_in = from_node.FromNode(self, JointState, "iteration_boundary", qos.QOS_LATCHED_READER,
                                              self.on_boundary, on_error=self._control_topic_error,
                                              ready=self._configured)
        self.path_in = from_node.FromNode(self, String, "active_tool_path", qos.QOS_LATCHED_READER, self.on_active_path,
                                          on_error=self._control_topic_error, ready=self._configured)
        self.sub_boundary, self.sub_active_path = self.boundary_in.sub, self.path_in.sub
        self.spindle = spindle_input.SpindleInput(self.sub_spindle, self.context, self.p["max_extrapolation"])
        self._spd_taker = message_info.taker(self.sub_spindle)
        self.spindle.reader = self._take_spindle         # its drains and waits take with the publisher's GID
        self.create_service(Trigger, "~/reset_learning", self._srv_reset)
        self.create_service(SetBool, "~/set_learning", self._srv_set_learning)
        self.create_service(Trigger, "~/reset_fault", self._srv_reset_fault)
        parameters.live_parameter_guard(self, self.p, self._apply_live, unconfigured=lambda: self.safe is None)
        self.create_timer(1.0, self.publish_diagnostics)
        self.paths = path_worker.PathWorker(self, self._path_parsed)    # tool paths parsed off the loop
        self.path_error = ""
        self.src_enc: SourceFilter | None = None                        # set at configure
        self.src_spd: SourceFilter | None = None                        # the spindle phase source, likewise
        self.source_note = ""

        self._enc = JointStateWire(["fts_z", "fts_z_true"], position=2, effort=2)
        self._phase = JointStateWire(["spindle"], position=1, velocity=1)
        self._cmd = JointStateWire(["fts_piezo"], position=1, effort=1)
        self._state = JointState(name=["eta_hat", "sigma", "u_ilc", "x1_hat", "x2_hat"], position=[0.0] * 5)
        self.state_div = 10
        self.core: Controller | None = None
        self.safe: SafeController | None = None
        self.saver: persistence.BackgroundSaver | None = None
        self.active = False
        self.samples = 0
        self.no_phase = 0
        self.last_boundary = -1
        self._last_boundary_key: tuple[int, int] | None = None
        # the supervisor's revolution count (its announcements) and a parsed path waiting for its from_revolution:
        # a path announced for a revolution the supervisor has already reached is switched in at once
        self.announced_revolution = -1
        self.announced_path_from = -1    # from_revolution of the supervisor's newest path (-1: the configured one)
        self._path_taken_from = -1       # from_revolution of the newest path parsed here
        self._path_waiting: tuple[Any, int] | None = None
        self.start_waits = 0             # lockstep: first samples that waited for the supervisor's latched state
        self.paths_switched_at_once = 0
        self.loaded_iterations = 0
        self.persistence_note = ""
        self._persistence_warn = False
        self.config_error = ""
        self._learned_seen = 0
        self._wall = False
        self._last_t_ns = 0
        self._last_wall = 0.0
        # lockstep at the index: the announcement of the previous boundary must be here (lockstep.wait)
        self._boundary_wait = 0.0
        self._announced_ns = -1          # stamp of the newest announcement taken
        self._announced_learn = True
        self._index_ns = -1              # stamp of the previous index this node saw
        self._theta_seen = math.nan
        self._announcement_missing = False
        self.late_announcements = 0      # indexes reached before the announcement (waited past lockstep.wait)
        self.skipped_boundaries = 0      # boundaries that should have learned and did not
        self.last_skip = ""
        # issue 12: own timing (wall time base only), the drive seam's direct hand-over
        self.timing = TimingLog()
        self.timing_done: dict[int, dict] = {}     # iteration -> figures (realtime_timing.summarize)
        self.timing_chunks: list = []              # every iteration's latencies (s), for the run's percentiles
        self.latched_at: float | None = None       # host time the drive latched the sample (composed)
        self.command_sink = None                   # composed with the drive: its on_command(t_ns, u), called first
        self.defer = None                          # composed real-time loop: runs a callable off the hot path
        self._clock_line = ClockLine()
        self._deadline = 1e-4
        self._warn_late = 0.001
        self.late_commands = 0
        self.late_iterations = 0                   # iterations above realtime.warn_late_fraction
        self._k_seen = -1
        self._deferred_failed_seen = 0
        self._unlearned_seen = 0
        self._osc_unlearned_seen = 0
        self.indexes = 0                           # spindle indexes seen = iterations ended (the supervisor's count)

    # -- lifecycle ---------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            if self.start_errors:
                raise P.ParameterError("; ".join(self.start_errors))
            p = parameters.current_values(self, ROLES)
            core = Controller(p)                       # builds and checks the tool path too
            core.require_arming = p["require_arming"]
            safe = SafeController.from_params(p, core)
        except (P.ParameterError, ValueError, OSError) as exc:
            self.config_error = str(exc)
            self.get_logger().error(f"configure refused: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.p.clear()
        self.p.update(p)
        self.core, self.safe = core, safe
        self._wall = p["safety.time_base"] == "wall"
        self._liveness = float(p["safety.liveness_timeout"])     # stamp time base: wall-clock liveness, s
        self._reactivate = False
        self.ts_ns = int(round(float(p["sample_time"]) * 1e9))
        self.spindle.max_ns = int(p["max_extrapolation"] * 1e9)
        self.spindle.tracker.set_plausibility(self.spindle.max_ns, p["safety.stamp_follow"],
                                              p["safety.phase_tolerance"])
        self._source_check(p)
        rt = RealtimeConfig.from_params(p)
        self._deadline, self._warn_late = float(rt.deadline), float(rt.warn_late_fraction)
        lockstep_wait = p["lockstep.wait"] if not self._wall else 0.0     # free-running: never wait
        self.spindle.wait = self._boundary_wait = lockstep_wait
        self._restore(p)
        self.config_error = ""
        self.get_logger().info(f"configured: law {p['law']}, scenario {p['scenario']}"
                               + (f", {self.persistence_note}" if self.persistence_note else ""))
        return TransitionCallbackReturn.SUCCESS

    def _source_check(self, p: dict) -> None:
        """Encoder samples from the drive only, phase messages from the spindle source only
        (safety.source_check): the publisher GID in each message's info, learned or looked up by node."""
        self.src_enc = self.src_spd = None
        self.source_note = ""
        mode = p["safety.source_check"]
        sup = self._drive_name(p["safety.supervisor_node"]) if p["safety.supervisor_node"] and mode != "off" else None
        self.boundary_in.set_source(sup)
        self.path_in.set_source(sup)
        if mode == "off":
            self.source_note = "off"
            return
        taker = message_info.taker(self.sub_enc)
        if not (taker.available and self._spd_taker.available):
            self.source_note = f"unavailable: {taker.reason or self._spd_taker.reason}"
            self.get_logger().warning(f"encoder and spindle source check {self.source_note}")
            return
        drive = self._drive_name(p["safety.drive_node"])
        spindle = self._drive_name(p["safety.spindle_node"]) if p["safety.spindle_node"] else drive

        def publishers(topic: str, node: str):
            def look() -> set:
                infos = self.get_publishers_info_by_topic(topic)
                if mode == "node":
                    infos = [i for i in infos if message_info.node_fqn(i) == node]
                return {message_info.gid_key(i.endpoint_gid) for i in infos}
            return look
        self.src_enc = SourceFilter(mode, publishers(self.sub_enc.topic_name, drive))
        self.src_spd = SourceFilter(mode, publishers(self.sub_spindle.topic_name, spindle))
        self.source_note = mode if mode == "learn" else f"node {drive}" + (f", spindle {spindle}"
                                                                           if spindle != drive else "")

    def _configured(self) -> bool:
        return self.core is not None

    def _control_topic_error(self, source: str, exc: Exception) -> None:
        self.callback_errors.record(source, exc)

    def _drive_name(self, name: str) -> str:
        if name.startswith("/"):
            return name
        return f"{self.get_namespace().rstrip('/')}/{name}"

    def _restore(self, p: dict) -> None:
        """Load the learned signal if it was learned under this configuration; keep a refused file.

        A special file at the path (a FIFO, a device) is neither opened nor moved, and nothing is
        saved there; a directory that does not take files is reported with the reason, now.
        """
        self.saver = None
        self.persistence_note = ""
        self._persistence_warn = False
        path = p["persistence.path"]
        if not path or self.core is None:
            return
        fp = persistence.fingerprint(p, self.core.path.fingerprint)
        persistence.remove_stale_temp_files(path)
        try:
            state = persistence.load(path, fp, persistence.u_limit(p), other_tool_path=True)
        except persistence.SpecialFileError as exc:
            self.persistence_note = f"learned-signal file refused ({exc}); not persisted"
            self._persistence_warn = True
            self.get_logger().error(self.persistence_note)
            self._learned_seen = self.core.learned
            return
        except persistence.PersistenceError as exc:
            try:
                kept = f"kept as {persistence.quarantine(path)}"
            except (OSError, persistence.PersistenceError) as qexc:    # e.g. the directory takes no renames
                kept = f"not moved aside ({getattr(qexc, 'strerror', None) or qexc})"
            self.persistence_note = f"learned-signal file refused ({exc}); {kept}, starting fresh"
            self._persistence_warn = True
            self.get_logger().error(self.persistence_note)
            state = None
        if state is not None:
            learned_on = str(state.fingerprint.get("tool_path", fp["tool_path"]))
            self.loaded_iterations = state.iterations
            # the active path's signal is loaded now; one saved after a path switch waits for that path's switch-in
            self.core.bank_learned(learned_on, state.u, state.eta_hat, state.iterations)
            self.persistence_note = f"resumed {state.iterations} learned iterations from {path}"
            if learned_on != fp["tool_path"]:
                self.persistence_note += (f", learned on tool path {learned_on[:60]}: taken up when that path is "
                                          "switched in")
        why = persistence.check_writable(path)
        if why:
            self.persistence_note = "; ".join(x for x in (self.persistence_note, why) if x)
            self._persistence_warn = True
            self.get_logger().error(why)
        self._learned_seen = self.core.learned
        self.saver = persistence.BackgroundSaver.from_params(p, fp)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.safe is None:
            return TransitionCallbackReturn.FAILURE
        if self._reactivate:                         # the stamps went on while off: re-arm, re-enter bumplessly
            self.safe.reactivate()
            # ... and the wall-clock liveness counts from now: while inactive the samples were not judged (their
            # stamps ran past the plausibility window), so its clock had stopped (issue 9: a stale fault at once)
            self._last_wall = time.monotonic()
        self._reactivate = False
        self.active = True
        self._active_since = time.monotonic()
        self._no_sample_logged = False
        if self.safe.faulted:                        # lifecycle active, output held at the safe voltage
            self.get_logger().error(f"active, but the output stays at the safe voltage: fault latched "
                                    f"({self.safe.fault_reason}); ~/reset_fault")
        else:
            self.get_logger().info("active: output on")
        self.publish_diagnostics()
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False                          # samples now ramp to the safe voltage
        self._reactivate = True
        self.get_logger().info(f"inactive: output ramps to {self.p['safety.safe_voltage']} V")
        # at once, not at the next 1 s status: a peer's deactivate 0.3 s before a kill left an iteration of
        # safe-voltage samples (3.7 um rms) under statuses that all said output on (fuzz, --udp seed 11)
        self.publish_diagnostics()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close_saver()
        self.core = self.safe = None
        self.publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._close_saver()
        self.publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def _close_saver(self) -> None:
        if self.saver is not None:
            self.saver.close(timeout=5.0)
            self.saver = None

    # -- per sample -----------------------------------------------------------------------
    def hot(self) -> list:
        """Subscriptions taken inline (spindle first: its phase serves the encoder sample).

        The iteration boundary is not among them: it arms the index half a revolution or more
        ahead, so the executor's spin (every 20 ms) serves it, one entity fewer in every wait.
        """
        return [(self.sub_spindle, self.on_spindle), (self.sub_enc, self.on_encoder)]

    @inline_loop.with_message_info
    def on_spindle(self, raw: bytes, info: Any = None) -> None:
        """A phase message: from the spindle source only (``safety.source_check``), into the phase input;
        in ``learn`` mode the publisher of the first message the tracker takes is the source."""
        src = self.src_spd
        if src is not None and info is not None and not src.allows(info.gid):
            return                                   # not the spindle source: dropped (counted)
        got = self._phase.unpack(raw)
        if got is not None:
            t_ns, (theta, omega) = got[0], got[1]
        else:                                        # another layout: the general decoder
            msg = decode(raw)
            if not (len(msg.position) and len(msg.velocity)):
                return
            t_ns, theta, omega = stamps.stamp_ns(msg.header.stamp), msg.position[0], msg.velocity[0]
        if self.spindle.on_phase(theta, omega, t_ns) and src is not None and src.pending and info is not None:
            src.learn(info.gid)

    def _take_spindle(self) -> bool:
        """One phase message off the subscription into :meth:`on_spindle` (the phase input's drains and
        waits); False when none is left.  A message that does not decode is counted, never raised into
        the encoder sample that drained it."""
        taker = self._spd_taker
        raw = taker.take()
        if raw is None:
            return False
        try:
            self.on_spindle(raw, taker)
        except Exception as exc:
            self.callback_errors.record(self.sub_spindle.topic_name, exc)
        return True

    @inline_loop.with_message_info
    def on_encoder(self, raw: bytes, info: Any = None) -> None:
        src = self.src_enc
        if src is not None and info is not None and not src.allows(info.gid):
            return                                   # not the drive: dropped unanswered (counted)
        got = self._enc.unpack(raw)
        if got is not None:
            t_ns, y = got[0], got[1][0]
        else:                                        # another layout: the general decoder
            msg = decode(raw)
            t_ns = stamps.stamp_ns(msg.header.stamp)
            y = msg.position[0] if len(msg.position) else float("nan")
        self.on_sample(t_ns, y, info)

    def on_sample(self, t_ns: int, y: float, info: Any = None) -> None:
        """One encoder sample: stamp (ns), position (m); its command goes out (``command``, and the drive's
        ``command_sink`` first).  Composed with the drive in the real-time loop it comes by call, as numbers."""
        src = self.src_enc
        safe = self.safe
        if safe is None:                             # not configured: no output of ours
            return
        now = time.monotonic() if self._wall else t_ns * 1e-9
        # a stamp off the stream (safety.stamp_window) waits for no phase and moves no index: the guard judges it
        plausible = safe.guard.plausible(t_ns)
        if plausible:
            self._last_t_ns, self._last_wall = t_ns, time.monotonic()
        elif t_ns == self._last_t_ns:
            self._last_wall = time.monotonic()      # the drive re-sent its last sample: alive, its clock paused
        core = self.core
        if not self.active:                          # inactive: ramp to the safe voltage, hold it
            self._publish(t_ns, core.yd, safe.ramp_to_safe())
            return
        if self.samples == 0 and self._boundary_wait > 0.0:
            self._await_supervisor()
        theta = self.spindle.theta_at(t_ns) if plausible else self.spindle.tracker.peek(t_ns, self.spindle.max_ns)
        index = False
        if theta is None:
            # no angle, no reference: the guard rejects it (held output), the watchdog counts time
            self.no_phase += plausible               # (one stamped off the stream is counted for its stamp)
            theta = float("nan")
        elif plausible:
            index = theta < self._theta_seen - math.pi
            self._theta_seen = theta
            if index:
                self._at_index(t_ns)
        learned_before, expect = core.learned, index and self._should_learn()
        accepted = safe.guard.accepted
        u = safe.step(y, theta, self.spindle.omega, t_ns, now)
        if src is not None and src.pending and info is not None and safe.guard.accepted > accepted:
            src.learn(info.gid)                      # the first accepted sample's publisher is the drive
        self._publish(t_ns, core.yd, u)
        self.samples += 1
        if self._wall:                               # free-running, a rig: how late did this command leave?
            self._note_latency(t_ns, now)
        if expect and core.learned == learned_before and not core.update_pending:
            self._skipped(t_ns)
        elif core.deferred_failed != self._deferred_failed_seen:
            self._deferred_failed_seen = core.deferred_failed
            self._skipped(t_ns)
        if core.learned != self._learned_seen:       # a boundary learned: save it (worker thread)
            self._learned_seen = core.learned
            if self.saver is not None:
                u_ilc, eta_hat = core.learned_signal()
                self.saver.submit(u_ilc, eta_hat, core.learned + self.loaded_iterations, core.path.fingerprint)
        if self.samples % self.state_div == 0 and getattr(self.pub_state, "open", True):
            self._publish_state(t_ns)                # (built only for a reader: ~30 us, see realtime.GatedPublisher)

    def _note_latency(self, t_ns: int, t_in: float) -> None:
        """Issue 12: the command's latency from its sample's latch (the drive's, or the clock line's estimate);
        later than ``realtime.deadline``: marked late (the core leaves the next errors out of learning)."""
        t_out = time.monotonic()
        tl = self.timing
        k = t_ns // self.ts_ns
        if k > self._k_seen + 1 and self._k_seen >= 0:
            tl.missing += k - self._k_seen - 1       # samples that never came (lost on the way)
        if k > self._k_seen:
            self._k_seen = k
        latched = self.latched_at
        if latched is None:
            latched = self._clock_line.latched(t_ns * 1e-9, t_in)
            if latched is None:
                return
        lat = t_out - latched
        tl.add(lat)
        if lat > self._deadline > 0.0:
            tl.late += 1
            self.late_commands += 1
            self.core.mark_late()

    def _close_timing(self) -> None:
        """At the index: the finished iteration's timing, summarized off the hot path when composed."""
        self.indexes += 1                             # (the core stops counting boundaries while faulted)
        n_it = self.indexes
        buf, n, late, missing = self.timing.take()
        if not n and not missing:
            return
        if late > self._warn_late * max(n, 1):
            self.late_iterations += 1
        if self.defer is not None:
            import numpy as np
            chunk = np.frombuffer(buf, dtype=float, count=n)
            self.defer(lambda: self._timing_summary(n_it, chunk, n, late, missing))
        else:
            import numpy as np
            self._timing_summary(n_it, np.frombuffer(buf, dtype=float, count=n), n, late, missing)

    def finish_timing(self) -> None:
        """The composed run ended: the open iteration's timing, summarized now (the index that would close it
        may never come: the drive stops at the supervisor's last boundary, which this node, handed the newest
        sample when behind, can see a sample later)."""
        buf, n, late, missing = self.timing.take()
        if n or missing:
            import numpy as np
            self._timing_summary(self.indexes + 1, np.frombuffer(buf, dtype=float, count=n), n, late, missing)

    def _timing_summary(self, iteration: int, chunk, n: int, late: int, missing: int) -> None:
        chunk = chunk.copy()                          # the log's buffer is reused at the next index
        self.timing_chunks.append(chunk)
        self.timing_done[iteration] = summarize(iteration, chunk, n, late, missing)
        self.publish_diagnostics()                    # on /diagnostics (and in a bag) at each iteration

    def _at_index(self, t_ns: int) -> None:
        """A spindle index: in lockstep, the announcement of the previous boundary is taken before it."""
        if self._wall:
            self._close_timing()
        need, self._index_ns = self._index_ns, t_ns
        self._announcement_missing = self._announced_ns < need
        if self._boundary_wait <= 0.0 or not self._announcement_missing:
            return
        sub = self.sub_boundary
        deadline = time.monotonic() + self._boundary_wait
        while self._announced_ns < need:
            if self.boundary_in.drain():                              # (its timer serves it every 20 ms)
                self._announcement_missing = self._announced_ns < need
                continue
            left = deadline - time.monotonic()
            if left <= 0.0 or sub.get_publisher_count() == 0:        # too late, or no supervisor at all
                self.late_announcements += 1
                return
            spindle_input.wait_one(sub, self.context, min(left, 0.01))

    def _supervisor_state_here(self) -> bool:
        """The supervisor's latched announcement is taken, and the tool path it says is in effect with it."""
        if self._announced_ns < 0:
            return False
        return self.announced_path_from < 0 or self._path_taken_from >= self.announced_path_from

    def _await_supervisor(self) -> None:
        """Lockstep, the first sample of this process: take the supervisor's latched announcement and tool path
        before answering it (at most ``lockstep.wait``; no supervisor in the graph after
        :data:`START_DISCOVERY_S`: no longer).

        A controller restarted after a tool-path switch otherwise tracked its configured path until the latched
        switch came (discovery, 0.3-1 s: 5-8 um rms in that iteration, issue 10); in lockstep the drive waits
        for this answer, so nothing runs on the wrong path.  Free-running, the switch comes at once when it
        arrives (:meth:`_switch_if_in_effect`)."""
        sub = self.sub_boundary
        if self.boundary_in.source is None or self._supervisor_state_here():
            return
        self.start_waits += 1
        t0 = time.monotonic()
        deadline = t0 + self._boundary_wait
        while not self._supervisor_state_here():
            got = self.boundary_in.drain() + self.path_in.drain()
            self.paths.deliver()
            if got:
                continue
            now = time.monotonic()
            # no supervisor discovered yet: a lone controller (a node test, a rig without one) waits a little only
            unseen = now - t0 > START_DISCOVERY_S and self._announced_ns < 0 and not self._supervisor_in_graph(sub)
            if now >= deadline or unseen:
                what = "no supervisor discovered" if unseen else "its announcement or tool path did not come"
                self.get_logger().warning(f"lockstep start: {what} within {now - t0:.1f} s; going on")
                return
            time.sleep(min(deadline - now, 0.005))

    def _supervisor_in_graph(self, sub) -> bool:
        """The graph lists a publisher of ``sub``'s topic by the supervisor node (or one it cannot name yet)."""
        try:
            infos = self.get_publishers_info_by_topic(sub.topic_name)
        except Exception:                   # (a graph query during shutdown)
            return False
        names = [message_info.node_fqn(i) for i in infos]
        return any(n is None or n == self.boundary_in.source for n in names)

    def _should_learn(self) -> bool:
        """The next boundary should learn: a learning law, learning on (or paused by the safety layer for
        lost samples), no fault, and the supervisor has announced boundaries with learn = 1."""
        core, safe = self.core, self.safe
        on = core.learning or bool(getattr(safe, "_learning_before", None))
        return core.ilc is not None and on and not safe.faulted and self._announced_learn and self._announced_ns >= 0

    def _skipped(self, t_ns: int) -> None:
        core = self.core
        if self._announcement_missing:
            why = "the supervisor's announcement of the previous boundary had not come"
        elif core.unlearned_oscillation != self._osc_unlearned_seen:
            hit, action = core.oscillations[-1]
            why = f"the loop oscillated in the iteration ({hit.freq_hz:.0f} Hz: {action}), not the law's error"
        elif core.unlearned_late != self._unlearned_seen:
            n, late = core.last_marks
            why = (f"{late} of {n} commands late (more than ilc.max_bad_fraction {core.max_bad_fraction:g}): "
                   "not the law's")
        else:
            why = "samples lost or rejected in the iteration, or the trace was unusable"
        self._unlearned_seen = core.unlearned_late
        self._osc_unlearned_seen = core.unlearned_oscillation
        self.skipped_boundaries += 1
        self.last_skip = f"boundary {core.boundaries} at t = {t_ns * 1e-9:.4f} s: {why}"
        if self.defer is not None:                   # composed real time: log and publish off the hot path
            note = self.last_skip
            self.defer(lambda: (self.get_logger().warning(f"learning skipped at {note}"), self.publish_diagnostics()))
            return
        self.get_logger().warning(f"learning skipped at {self.last_skip}")
        self.publish_diagnostics()

    def tick(self, now: float) -> float | None:
        """Wall time base: drive the watchdog when samples stop, and publish its ramp."""
        safe = self.safe
        if safe is None or not self.active or self.samples == 0:
            return None
        if not self._wall:
            return self._liveness_tick(now, safe)
        if now - self._last_wall > safe.watchdog_timeout:
            u = safe.tick(now)
            if safe.faulted:
                # stamped with the sample time the simulator is expected to be at
                t_ns = self._last_t_ns + int((now - self._last_wall) * 1e9) // self.ts_ns * self.ts_ns
                self._publish(t_ns, self.core.yd, u)
                self._last_t_ns, self._last_wall = t_ns, now
        return safe.watchdog_timeout

    def _liveness_tick(self, now: float, safe: Any) -> float | None:
        """Stamp time base: no encoder sample for ``safety.liveness_timeout`` of wall clock latches a fault
        (the stamps cannot tell: none come) and the output ramps to the safe voltage in real time."""
        lt = self._liveness
        if lt <= 0.0:
            return None
        idle = now - self._last_wall
        if idle <= lt:
            return lt - idle
        t_s = self._last_t_ns * 1e-9 + idle          # where the stream's clock would be
        if not safe.faulted:
            safe.watchdog.trip(f"stale: no encoder sample for {idle:.3g} s of wall clock (safety.liveness_timeout "
                               f"{lt:g} s, time base stamp)", t_s)
            self.get_logger().error(f"FAULT: {safe.fault_reason}; output ramps to {safe.safe_voltage} V")
            self.publish_diagnostics()
        if abs(safe.u - safe.safe_voltage) > 0.0:
            u = safe.tick(t_s)
            self._publish(self._last_t_ns + int(idle * 1e9) // self.ts_ns * self.ts_ns, self.core.yd, u)
            return self.ts_ns * 1e-9
        return lt

    def _publish(self, t_ns: int, yd: float, u: float) -> None:
        if self.command_sink is not None:            # composed with the drive: the DAC gets it first, as numbers
            self.command_sink(t_ns, u)
        pub = self.pub_cmd
        if getattr(pub, "open", True):               # (the real-time loop's gate: only while it has a reader)
            pub.publish(self._cmd.pack(t_ns, (yd, u)))

    def _publish_state(self, t_ns: int) -> None:
        st = self.core.state()
        s = self._state
        stamps.set_stamp(s.header.stamp, t_ns)
        pos = s.position                             # mutated in place: no new message per publish
        pos[0], pos[1], pos[2], pos[3], pos[4] = st.eta_hat, st.sigma, st.u_ilc, st.x1_hat, st.x2_hat
        self.pub_state.publish(s)

    def on_boundary(self, msg: JointState) -> None:
        """The supervisor announced iteration n: arm learning at the next spindle index."""
        values = dict(zip(msg.name, msg.position))
        it = values.get("iteration", -1.0)
        if not (math.isfinite(it) and it == int(it) and -1 <= it < 2**53):
            self.get_logger().warning(f"iteration_boundary refused: iteration {it!r} is not a whole number")
            self.bad_boundaries += 1
            return
        n = int(it)
        key = (n, stamps.stamp_ns(msg.header.stamp))
        if key == self._last_boundary_key or self.core is None:
            return                                   # the same announcement again (latched re-delivery)
        if n <= self.last_boundary:
            self.get_logger().warning(f"iteration boundary {n} after {self.last_boundary}: "
                                      "the supervisor restarted, following it")
        self._last_boundary_key = key
        self.last_boundary = n
        rev = values.get("revolution", -1.0)
        if math.isfinite(rev) and rev == int(rev) and 0 <= rev < 2**53:
            self.announced_revolution = int(rev)
            self._switch_if_in_effect()
        pf = values.get("path_from", -1.0)
        if math.isfinite(pf) and pf == int(pf) and -1 <= pf < 2**53:
            self.announced_path_from = int(pf)
        self._announced_ns = key[1]
        self._announced_learn = values.get("learn", 1.0) > 0.5
        if values.get("learn", 1.0) > 0.5:
            self.core.arm()

    def on_active_path(self, msg: String) -> None:
        """The supervisor switches a tool path in: parsed on a worker, it takes effect at the index after that."""
        if self.core is None:
            return
        self.paths.submit(msg.data, self.p)

    def _path_parsed(self, result, error: str) -> None:
        """The worker is done (in the executor's thread): request the switch at the next spindle index."""
        self.path_error = error
        if error:
            self.get_logger().error(f"tool path refused: {error}")
            return
        if self.core is None:
            return
        path, given = result
        self.core.request_path(path)
        self._path_waiting = (path, int(given.get("from_revolution", -1)))
        self._path_taken_from = max(self._path_taken_from, self._path_waiting[1])
        if not self._switch_if_in_effect():
            self.get_logger().info(f"tool path {path.fingerprint[:60]} switches in at the next index")

    def _switch_if_in_effect(self) -> bool:
        """The waiting path is in effect at the supervisor already: switch now, not a revolution late (issue 10).

        That is a controller (re)started after the switch, whose latched announcement came late: it has passed
        no index yet and the supervisor is at from_revolution or past it; or any controller once the supervisor
        is past from_revolution (the index it was for went by without the switch).  A running controller whose
        announcement of revolution from_revolution comes just before its own index switches at that index.
        """
        waiting, core = self._path_waiting, self.core
        if waiting is None or core is None:
            return False
        path, from_rev = waiting
        if core.pending_path is not path:           # switched at an index meanwhile, or another path asked
            self._path_waiting = None
            return False
        rev = self.announced_revolution
        if from_rev < 0 or rev < from_rev or (rev == from_rev and core.boundaries > 0):
            return False
        self._path_waiting = None
        core.switch_path_now(path)
        self.paths_switched_at_once += 1
        self.get_logger().warning(f"tool path {path.fingerprint[:60]} switched in at once: in effect since "
                                  f"revolution {from_rev}, the supervisor is at {self.announced_revolution}")
        return True

    # -- slow path ---------------------------------------------------------------------------
    def _apply_live(self, p: dict) -> None:
        if self.safe is not None:
            self.safe.apply_live(p)                  # gains, output limits, safe voltage

    def _srv_reset(self, request, response):
        if self.core is None:
            response.success, response.message = False, "not configured"
            return response
        self.core.reset_learning()
        self.loaded_iterations = 0
        response.success = True
        response.message = "learned signal and eta_hat reset"
        self.get_logger().info(response.message)
        return response

    def _srv_set_learning(self, request, response):
        if self.core is None:
            response.success, response.message = False, "not configured"
            return response
        if self.safe.faulted and request.data:
            response.success, response.message = False, "faulted: reset the fault first (~/reset_fault)"
            return response
        self.core.set_learning(bool(request.data))
        response.success = True
        response.message = "learning " + ("resumed" if request.data else "frozen")
        self.get_logger().info(response.message)
        return response

    def _srv_reset_fault(self, request, response):
        if self.safe is None:
            response.success, response.message = False, "not configured"
            return response
        reason = self.safe.fault_reason
        mono = time.monotonic()
        now = mono if self._wall else (self._last_t_ns * 1e-9 + mono - self._last_wall if self.samples else None)
        response.success = self.safe.reset_fault(now)
        if response.success:
            self._clock_line.reset()         # the stream stood: the latch times are learned again
        response.message = (f"fault reset ({reason})" if response.success
                            else f"refused: {self.safe.last_refusal}" + (f" (fault: {reason})" if reason else ""))
        self.get_logger().warning(response.message)
        self.publish_diagnostics()
        return response

    def status(self) -> DiagnosticStatus:
        name = self.get_fully_qualified_name()
        if self.safe is None:
            # no law, no command: the drive holds its last output; say so, or a monitor reads the output as on
            return DiagnosticStatus(level=DiagnosticStatus.ERROR if self.config_error else DiagnosticStatus.WARN,
                                    name=name, hardware_id="fts_control",
                                    message=self.config_error or "not configured",
                                    values=[KeyValue(key="output_on", value="False"),
                                            KeyValue(key="active", value="False")])
        c, s = self.core, self.safe.status()
        values = {"law": c.law_name, "active": self.active, "samples": self.samples, "learning": c.learning,
                  "learned_iterations": c.learned + self.loaded_iterations, "boundaries": c.boundaries,
                  "eta_hat": f"{c.eta_hat:.6g}", "samples_without_phase": self.no_phase,
                  "u_V": f"{s['u']:.5f}", "rejected_inputs": s["rejected"], "held": s["held"],
                  "limited": s["limited"], "faults": s["faults"], "state": s["state"],
                  "fault_reason": s["fault_reason"] or "", "persistence": self.persistence_note,
                  "output_on": self.active and not self.safe.faulted,
                  "following_error_trips": s["following_error_trips"], "saturation_trips": s["saturation_trips"],
                  "max_following_error_um": f"{s['max_following_error'] * 1e6:.4g}", "reentries": s["reentries"],
                  "rebases_on_limit": s["rebases_on_limit"], "refused_ilc_updates": s["refused_ilc_updates"],
                  # issue 12: episodes of the behind guard (core/behind.py), and whether one runs now
                  "behind_episodes": c.behind.episodes, "behind_lowered": c.behind.lowered,
                  "samples_lowered": c.behind.samples_lowered}
        values.update({f"rejected.{k}": v for k, v in s["rejected_by"].items() if v})
        ilc = c.ilc
        if ilc is not None and ilc.law == "model" and ilc.phase_adapt:
            # the rig's phase against the model's T per band (ilc.phase_adapt): what the learning corrects by
            values["ilc_phase_deg"] = " ".join(f"{hz:.0f}Hz:{deg:+.0f}" for hz, deg in ilc.measured_phase())
        if ilc is not None and ilc.law == "model" and ilc.divergence_guard:
            # ilc.divergence_guard: where the learning made the error grow, and the gain it learns with there since
            values["ilc_rollbacks"] = ilc.guard_rollbacks
            values["ilc_gain_cut"] = " ".join(
                f"{hz:.0f}Hz:x{g:.3g}(rig {abs(r):.2g}x{math.degrees(cmath.phase(r)):+.0f}deg)"
                for hz, g, r in ilc.guard_cut()) or "-"
        self._log_oscillations(c)
        if c.osc is not None:       # issue 13: the oscillation guard, and what it changed on this rig
            values.update(oscillations=c.oscillation_count, gain_scale=f"{c.gain_scale:.4g}",
                          auto_notch_hz=" ".join(f"{f:.0f}" for f in c.auto_notch_hz) or "-",
                          delay_comp_samples=c.observer.delay)       # (the guard may have found more delay)
            if c.oscillations:
                hit, action = c.oscillations[-1]
                values["last_oscillation"] = f"{hit.freq_hz:.0f} Hz, {hit.rms_v:.3g} V rms: {action}"
        if self.bad_boundaries:
            values["refused.iteration_boundary"] = self.bad_boundaries
        values.update(self._input_values())
        values.update(inline_loop.intake_values(self.sub_enc, self.sub_spindle))    # floods show here
        values.update(skipped_boundaries=self.skipped_boundaries, late_announcements=self.late_announcements,
                      last_skip=self.last_skip, **self.spindle.summary())
        values.update(self._timing_values())
        if self.callback_errors.total:
            values["callback_errors"] = self.callback_errors.summary()
            values["last_callback_error"] = self.callback_errors.last
        if self.saver is not None:
            values["saves"] = self.saver.stats.saved
            if self.saver.last_error is not None:
                values["save_error"] = str(self.saver.last_error)
        idle = self._no_sample_for()
        if idle is not None:
            values["no_sample_for_s"] = f"{idle:.1f}"
            values["encoder_publishers_in_graph"] = self.sub_enc.get_publisher_count()
        if self.safe.faulted:
            level, msg = DiagnosticStatus.ERROR, f"FAULT (latched): {s['fault_reason']}"
        elif idle is not None:
            level, msg = DiagnosticStatus.WARN, self._no_sample_message(idle, values["encoder_publishers_in_graph"])
        elif self.callback_errors.total:
            level, msg = DiagnosticStatus.WARN, f"{self.callback_errors.total} messages or calls refused by an error"
        elif c.oscillation_count:
            level, msg = DiagnosticStatus.WARN, (f"the loop oscillated {c.oscillation_count} times (last: "
                                                 f"{values['last_oscillation']}): identify the rig and load its "
                                                 "file (README, Commissioning)")
        elif ilc is not None and ilc.guard_rollbacks:
            level, msg = DiagnosticStatus.WARN, (f"the learning made the error grow and was taken back in "
                                                 f"{ilc.guard_rollbacks} windows (learning there at a lower gain: "
                                                 f"{values.get('ilc_gain_cut', '-')}): the rig answers it far more "
                                                 "than the model there; identify the rig and load its file (README, "
                                                 "Commissioning)")
        elif self.skipped_boundaries:
            level, msg = DiagnosticStatus.WARN, (f"{self.skipped_boundaries} boundaries did not learn "
                                                 f"(last: {self.last_skip})")
        elif c.unlearned_late or self.late_iterations:
            level, msg = DiagnosticStatus.WARN, (f"deadline missed: {self.late_commands} late commands, "
                                                 f"{self.late_iterations} iterations above realtime.warn_late_fraction "
                                                 f"{self._warn_late:g}, {c.unlearned_late} not learned from "
                                                 f"(ilc.max_bad_fraction {c.max_bad_fraction:g})")
        elif c.behind.episodes:
            level, msg = DiagnosticStatus.WARN, (f"behind the drive with a large error {c.behind.episodes} times: "
                                                 f"feedback gains lowered for {c.behind.samples_lowered} samples "
                                                 "(core/behind.py; the host does not give the loop its time)")
        elif self.spindle.late or self.spindle.timeouts:
            level, msg = DiagnosticStatus.WARN, (f"{self.spindle.late} phase messages came after the sample they "
                                                 f"cover, {self.spindle.timeouts} waits timed out")
        elif self._persistence_problem():
            level, msg = DiagnosticStatus.WARN, f"persistence: {self._persistence_problem()}"
        elif (s["rejected"] or self.no_phase or self._foreign() or self.spindle.tracker.rejected_inconsistent):
            odd = self.spindle.tracker.rejected_inconsistent
            level, msg = DiagnosticStatus.WARN, (f"{s['rejected']} bad inputs rejected"
                                                 + (f", {self._foreign()} messages from another publisher than "
                                                    "the drive, the spindle source or the supervisor dropped"
                                                    if self._foreign() else "")
                                                 + (f", {odd} phase messages off the stream dropped" if odd else ""))
        else:
            level, msg = DiagnosticStatus.OK, "active" if self.active else "inactive (safe voltage)"
        return DiagnosticStatus(level=level, name=name, message=msg, hardware_id="fts_control",
                                values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def _log_oscillations(self, c: Any) -> None:
        """Each verdict of the core's oscillation guard, logged once (here, at the status rate: off the hot path)."""
        key, done = getattr(self, "_osc_logged", (None, 0))
        if key is not c:
            done = 0
        new = c.oscillation_count - done
        if new > 0:
            for hit, action in c.oscillations[-min(new, len(c.oscillations)):]:
                self.get_logger().warning(f"the loop oscillated at {hit.freq_hz:.0f} Hz ({hit.rms_v:.3g} V rms of "
                                          f"the high-passed command, sample {hit.sample}): {action}")
        self._osc_logged = (c, c.oscillation_count)

    def _no_sample_for(self) -> float | None:
        """Seconds active without a single encoder sample, once that is more than :data:`NO_SAMPLE_WARN_S`."""
        if not self.active or self.samples:
            return None
        idle = time.monotonic() - self._active_since
        return idle if idle > NO_SAMPLE_WARN_S else None

    def _no_sample_message(self, idle: float, publishers: int) -> str:
        """WARN text (logged once per activation): a controller that waits is not silent about it.

        The fuzz campaign's failed restarts had this state with every status OK: active, in the graph, yet no
        sample and no drive publisher discovered, because the process received nothing at all (Fast DDS's
        shared-memory port of the killed predecessor: README, Restart)."""
        topic = self.sub_enc.topic_name
        if publishers:
            msg = f"active {idle:.0f} s, no encoder sample yet ({publishers} publishers of {topic} matched)"
        else:
            msg = (f"active {idle:.0f} s, no encoder sample and no publisher of {topic} discovered: the drive is "
                   "not running, or this process receives nothing (after a kill -9 of its predecessor: "
                   "README, Restart; config/fastdds_udp.xml)")
        if not self._no_sample_logged:
            self._no_sample_logged = True
            self.get_logger().warning(msg)
        return msg

    def _timing_values(self) -> dict:
        """Issue 12: late commands (own measure), the last iteration's latency figures, the deferred update."""
        c = self.core
        out: dict = {"late_commands": self.late_commands, "late_iterations": self.late_iterations,
                     "unlearned_late_iterations": c.unlearned_late, "ilc_swap_samples_max": c.swap_samples_max,
                     "ilc_deferred": c.defer is not None, "clock_line_restarts": self._clock_line.restarts}
        if self.timing_done:
            t = self.timing_done[max(self.timing_done)]
            out.update({f"timing.{k}": (f"{t[k]:.1f}" if isinstance(t[k], float) else t[k])
                        for k in TIMING_KEYS})
        return out

    def _foreign(self) -> int:
        """Messages dropped because they came from another publisher than the drive, the spindle source or
        (iteration_boundary, active_tool_path) the supervisor."""
        return (sum(f.rejected for f in (self.src_enc, self.src_spd) if f is not None)
                + self.boundary_in.rejected + self.path_in.rejected)

    def _input_values(self) -> dict:
        """What was refused on the way in besides the guard's reasons: source, stamp jumps, tool paths."""
        out: dict = {"source_check": self.source_note}
        src, spd = self.src_enc, self.src_spd
        if src is not None:
            out.update({"rejected.source": src.rejected, "drive_publishers": len(src.known),
                        "drive_relearned": src.relearned})
        if spd is not None:
            out.update({"rejected.spindle_source": spd.rejected, "spindle_publishers": len(spd.known),
                        "spindle_relearned": spd.relearned})
        out["supervisor_check"] = self.boundary_in.source or "off"
        out["announced_iteration"] = self.last_boundary       # the supervisor's last announcement (-1: none)
        out.update(self.boundary_in.values("iteration_boundary_source"))
        out.update(self.path_in.values("active_tool_path_source"))
        g, tr = self.safe.guard, self.spindle.tracker
        out.update(stamp_jumps_followed=g.jumps.followed, phase_jumps_followed=tr.followed,
                   phase_rejected_old=tr.rejected_old, phase_rejected_implausible=tr.rejected_jump)
        out["tool_paths_parsed"] = self.paths.parsed
        out["announced_revolution"] = self.announced_revolution
        out["announced_path_from"] = self.announced_path_from
        if self.start_waits:
            out["start_waits"] = self.start_waits
        if self.paths_switched_at_once:
            out["tool_paths_switched_at_once"] = self.paths_switched_at_once
        if self.path_error:
            out["tool_path_error"] = self.path_error
        if self.paths.pending:
            out["tool_path_parsing"] = True
        return out

    def _persistence_problem(self) -> str:
        """Why the learned signal is not (being) persisted as configured, "" if it is."""
        if self.saver is not None and self.saver.last_error is not None:
            return f"save failed: {self.saver.last_error}"
        return self.persistence_note if self._persistence_warn else ""

    def publish_diagnostics(self) -> None:
        self.pub_diag.publish(DiagnosticArray(status=[self.status()]))


#: lockstep, first sample: how long to wait for the supervisor's endpoints to be discovered at all, s
START_DISCOVERY_S = 2.0


def autostart(node: ControllerNode) -> bool:
    """configure + activate, as a lifecycle manager with autostart would; False if refused."""
    if not node.get_parameter("autostart").value:
        return True
    if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
        return False
    return node.trigger_activate() == TransitionCallbackReturn.SUCCESS


def _autostart_or_exit(node: ControllerNode, ex) -> int | None:
    if autostart(node):
        return None
    print(f"controller: {node.config_error or 'activation refused'}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Entry point (ros2 run fts_control controller)."""
    inline_loop.use_cell_dds_profile()       # a restarted controller is back within seconds (config/fastdds.xml)
    nodes: list[ControllerNode] = []

    def make() -> ControllerNode:
        nodes.append(ControllerNode())
        return nodes[-1]
    try:
        return process.run_node("controller", make, argv, prepare=_autostart_or_exit)
    finally:
        for node in nodes:
            node._close_saver()              # the last learned state reaches the disk


if __name__ == "__main__":
    sys.exit(main())
