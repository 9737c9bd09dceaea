"""The supervisor node: iteration boundaries, per-iteration metrics, the end of the run.

    ros2 run fts_control supervisor --ros-args --params-file config/scenarios/nominal.yaml -p iterations:=10

* Watches the spindle phase; every index (theta wrapping 2 pi -> 0, i.e. one
  revolution; ``samples_per_iteration`` defines the ILC memory, not the boundary)
  closes iteration n and announces it on ``iteration_boundary`` (reliable,
  latched): name = [iteration, revolution, learn].  The announcement of iteration n
  arms the controller's learning at the *next* index, so a learning update always
  falls on the exact sample of the index whatever the transport delay; it starts by
  announcing iteration 0 (arming the first boundary).
* Computes e_max, e_rms and % of the reference peak of every iteration from the
  encoder and the reference z(theta) (the same tool path and metric code as the
  controller and the offline experiment), and from the simulator's ground truth
  when the encoder message carries it; publishes them on ``metrics`` (JointState:
  named numeric fields that plot in PlotJuggler / rqt_plot) and ``/diagnostics``;
  prints and logs one line per iteration.
* Lockstep credit: it acknowledges on ``progress`` the last encoder sample it has taken
  (every ``lockstep.ack_every`` samples, and whenever it has caught up), so the simulator
  never runs more than ``lockstep.ack_window`` samples ahead of it: a lagging supervisor
  slows the cell instead of losing samples.  It says ``-1`` (ready) until its first sample
  (only once ``metrics_readers`` subscribers of ``metrics`` are matched: they see the whole run, and it
  leaves only once they acknowledged the last metrics) and ``-2`` when it leaves.
* Nothing is lost silently: an iteration with lost samples, samples without phase or late
  phase messages, and a boundary the controller reports it did not learn (its
  ``/diagnostics``) get a ``!`` line under their row of the table, a WARN log line and WARN
  on ``/diagnostics``.
* After ``iterations`` (or on convergence) it stops the run (calls the simulator's
  ``~/stop`` and exits), freezes learning, or continues (``on_done``).
"""
from __future__ import annotations

import math
import os
import sys
import time
from typing import Any

import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

from ..core import params as P
from ..core import reference
from ..core.guard import StampFilter
from ..core.metrics import ErrorAccumulator, IterationMetrics, header, row
from . import parameters, path_worker, process, qos, spindle_input, stamps
from .node_log import FastLog
from .realtime_timing import TIMING_HEADER, TIMING_KEYS, format_timing
from .wire import JointStateWire, decode

PI = math.pi
METRIC_FIELDS = ["iteration", "samples", "e_max_nm", "e_rms_nm", "e_max_pct", "e_rms_pct", "e_max_true_nm",
                 "e_rms_true_nm"]


class SupervisorNode(FastLog, Node):
    def __init__(self, name: str = "supervisor", namespace: str = "", print_table: bool = True,
                 controller_name: str = "controller", simulator_name: str = "simulator",
                 timing_columns: bool = False, **kw: Any) -> None:
        super().__init__(name, namespace=namespace, **kw)
        # issue 12: the controller's per-iteration timing (late, missing, latency percentiles) in the table:
        # composed, ``timing_source(n)`` gives it; otherwise it comes on the controller's /diagnostics
        self.timing_columns = timing_columns
        self.timing_source: Any = None
        #: composed real time: () -> (skipped boundaries, last skip) of the controller, read at each index
        self.controller_source: Any = None
        self.timing: dict[int, dict] = {}
        self.defer: Any = None        # composed real-time loop: the end of an iteration runs off the hot path
        self._printed = 0
        self.p = parameters.declare_parameters(self, P.roles("supervisor"))
        self.path = reference.build(self.p)
        self.print_table = print_table
        # off the lockstep path: as its own process it takes the encoder in batches (fewer wake-ups)
        self.min_period = 0.002
        self.pub_boundary = self.create_publisher(JointState, "iteration_boundary", qos.QOS_LATCHED)
        self.pub_metrics = self.create_publisher(JointState, "metrics", qos.QOS_METRICS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", qos.QOS_DIAG)
        self.sub_enc = self.create_subscription(JointState, "encoder", self.on_encoder, qos.QOS_SAMPLES, raw=True)
        self._enc = JointStateWire(["fts_z", "fts_z_true"], position=2, effort=2)
        self.sub_spindle = self.create_subscription(JointState, "spindle", self.on_spindle, qos.QOS_PHASE)
        self.spindle = spindle_input.SpindleInput(self.sub_spindle, self.context, self.p["max_extrapolation"],
                                                  wait=self.p["lockstep.phase_wait"])
        # one message stamped far off must not become the stream's phase or sample count (safety.stamp_*)
        self.spindle.tracker.set_plausibility(self.spindle.max_ns, self.p["safety.stamp_follow"],
                                              self.p["safety.phase_tolerance"])
        self.enc_stamps = StampFilter(int(round(self.p["safety.stamp_window"] * 1e9)), self.p["safety.stamp_follow"])
        # lockstep credit: the last sample taken, acknowledged on `progress`
        self.pub_progress = self.create_publisher(JointState, "progress", qos.QOS_PROGRESS)
        self._progress = JointState(name=["taken"], position=[-1.0])
        self._progress.header.frame_id = f"{self.get_fully_qualified_name()}@{os.getpid()}"
        self.ack_every = self.p["lockstep.ack_every"]
        #: per-sample acknowledgements on; off in the composed real-time loop: a free-running drive takes no credit
        #: (``lockstep.ack_window`` is lockstep's), and each one cost that loop ~170 us (2026-12-23)
        self.acks = True
        self._acked_k = -1
        self._ack_wall = 0.0
        # what the controller reports on /diagnostics: boundaries it did not learn
        self._controller_fqn = (self.get_namespace().rstrip("/") + "/" + controller_name.strip("/"))
        self.sub_diag = self.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, qos.QOS_DIAG)
        self.controller_skipped = 0
        self._notes: list[str] = []        # for the next row of the table
        self._it_missed = self._it_no_phase = self._it_late = 0
        # tool paths handed over by the CNC, switched in at an index for controller and supervisor alike
        self.sub_tool_path = self.create_subscription(String, "tool_path", self.on_tool_path, qos.QOS_LATCHED)
        self.pub_active_path = self.create_publisher(String, "active_tool_path", qos.QOS_LATCHED)
        self._requested_path: tuple[str, Any] | None = None
        self._scheduled_path: tuple[int, Any] | None = None
        self.path_error = ""
        self.paths = path_worker.PathWorker(self, self._tool_path_parsed)    # parsed off the loop
        self.cli_stop = self.create_client(Trigger, f"{simulator_name}/stop")
        self.cli_learning = self.create_client(SetBool, f"{controller_name}/set_learning")
        self.create_timer(1.0, self.publish_diagnostics)

        self.acc = ErrorAccumulator()
        self.acc_true = ErrorAccumulator()
        self.iteration = 1            # the iteration being measured
        self._handed_over = 0         # composed real time: the last iteration whose end the hot path handed over
        self.revolution = 0
        self.results: list[tuple[IterationMetrics, IterationMetrics | None]] = []
        self.learn = True
        self.finished = False
        self.done = False             # the node's own work is over (on_done = stop)
        self.missed_samples = 0
        self.duplicates = 0
        self.no_phase = 0
        self._theta_prev = math.nan
        self._k_prev = -1
        self.ts_ns = int(round(self.p["sample_time"] * 1e9))
        # path_from: from_revolution of the newest tool path announced on active_tool_path (-1: the configured
        # one): a controller that (re)starts knows whether a latched path is still to come (issue 10)
        self._boundary = JointState(name=["iteration", "revolution", "learn", "path_from"],
                                    position=[0.0, 0.0, 1.0, -1.0])
        self._metrics = JointState(name=list(METRIC_FIELDS), position=[0.0] * len(METRIC_FIELDS))
        self.announce(0, 0, 0)        # arms the first boundary
        self.metrics_readers = self.p["metrics_readers"]
        self.say_ready()              # (repeated until the first sample: see tick)
        if self.print_table:
            print(header() + f" {'true e_max':>10} {'true e_rms':>10}" + (TIMING_HEADER if timing_columns else ""),
                  flush=True)

    # -- per sample -------------------------------------------------------------------
    def hot(self) -> list:
        """Subscriptions taken inline, every sample (spindle first: its phase serves the encoder sample)."""
        return [(self.sub_spindle, self.on_spindle), (self.sub_enc, self.on_encoder)]

    def on_spindle(self, msg: JointState) -> None:
        self.spindle.on_message(msg)

    def ack(self, k: int) -> None:
        """Acknowledge on `progress`: every encoder sample up to k is taken (-1: ready, -2: leaving)."""
        m = self._progress
        stamps.set_stamp(m.header.stamp, max(k, 0) * self.ts_ns)
        m.position[0] = float(k)
        self.pub_progress.publish(m)
        self._ack_wall = time.monotonic()
        if k >= 0:
            self._acked_k = k

    def say_ready(self) -> None:
        """Ready (-1) on `progress` once the ``metrics_readers`` asked for are matched (the run waits)."""
        if self.pub_metrics.get_subscription_count() >= self.metrics_readers:
            self.ack(-1)

    def deliver_metrics(self, timeout: float = 10.0) -> bool:
        """Before leaving: the ``metrics_readers`` have every iteration's metrics (reliable, acknowledged)."""
        if not self.metrics_readers:
            return True
        ok = self.pub_metrics.wait_for_all_acked(Duration(seconds=timeout))
        if not ok:
            self.get_logger().warning(f"metrics not acknowledged by every reader within {timeout:g} s")
        return ok

    def tick(self, now: float) -> float | None:
        """Acknowledge what was taken since the last acknowledgement once the loop is idle (or say ready)."""
        if self.finished:
            return None
        k = self._k_prev
        if k < 0:
            if now - self._ack_wall >= 0.1:
                self.say_ready()
                self._ack_wall = now
            return 0.1
        if k > self._acked_k and now - self._ack_wall >= 0.02:
            self.ack(k)
        return None

    def on_encoder(self, raw: bytes) -> None:
        if self.finished:
            return
        got = self._enc.unpack(raw)
        if got is not None:
            t_ns, pos = got
        else:                                        # another layout: the general decoder
            msg = decode(raw)
            t_ns, pos = stamps.stamp_ns(msg.header.stamp), tuple(msg.position)
            if not pos:
                return
        self.on_sample(t_ns, pos)

    def on_sample(self, t_ns: int, pos: tuple) -> None:
        """One encoder sample: stamp (ns) and positions (fts_z, and fts_z_true when simulated), m.  Composed with
        the drive in the real-time loop the numbers come by call (the topic's bytes are not made for it)."""
        if self.finished:
            return
        verdict = self.enc_stamps.check(t_ns)
        if verdict == StampFilter.REJECTED:
            self.duplicates += 1             # a copy, an old sample or one stamped off the stream (by reason)
            return
        if verdict == StampFilter.FOLLOWED and t_ns // self.ts_ns <= self._k_prev:
            self._k_prev = -1                # the stream started again (a restarted simulator): so does the count
        theta = self.spindle.theta_at(t_ns)
        if theta is None or not 0.0 <= theta < 2 * PI:
            self.no_phase += 1
            self._it_no_phase += 1
            return
        k = t_ns // self.ts_ns
        if k <= self._k_prev:
            self.duplicates += 1             # a re-published or out-of-order sample: counted once
            return
        if self._k_prev >= 0 and k != self._k_prev + 1:
            self.missed_samples += max(k - self._k_prev - 1, 0)
            self._it_missed += max(k - self._k_prev - 1, 0)
        self._k_prev = k
        if k - self._acked_k >= self.ack_every and self.acks:
            self.ack(k)
        if theta < self._theta_prev - PI:
            if self.defer is not None:       # composed real time: metrics, table and announcement off the hot path
                acc, acc_true = self.acc, self.acc_true
                self.acc, self.acc_true = ErrorAccumulator(), ErrorAccumulator()
                self.defer(lambda: self.end_iteration(t_ns, acc, acc_true))
                n = self._handed_over = max(self._handed_over, self.iteration - 1) + 1
                if self._is_last(n) and self.p["on_done"] == "stop":
                    # the run's last iteration is handed over: no sample after it is measured, whenever its end
                    # runs.  (A slow thread held up for minutes by a same-priority process on its CPU once left
                    # 155 more indexes queued: 157 rows and announcements for a run of 3, 2026-12-24)
                    self.finished = True
                    return
            else:
                self.end_iteration(t_ns)
            if self.finished:
                return
        self._theta_prev = theta
        yd = self.path.eval(theta)[0]
        self.acc.add(pos[0] - yd, yd)
        if len(pos) > 1:
            self.acc_true.add(pos[1] - yd, yd)

    def on_tool_path(self, msg: String) -> None:
        """A new tool path (YAML map of reference.* parameters): parsed on a worker, switched at an index after."""
        self.paths.submit(msg.data, self.p)

    def _tool_path_parsed(self, result, error: str) -> None:
        """The worker is done (in the executor's thread): schedule the switch (next index + 1)."""
        if error:
            self.path_error = error
            self.get_logger().error(f"tool path refused: {error}")
            return
        path, given = result
        self.path_error = ""
        self._requested_path = ({k: v for k, v in given.items() if k.startswith("reference.")}, path)
        self.get_logger().info(f"tool path accepted ({path.fingerprint[:60]}), switching in at the next-but-one index")

    # -- per iteration ----------------------------------------------------------------
    def announce(self, iteration: int, revolution: int, t_ns: int) -> None:
        b = self._boundary
        stamps.set_stamp(b.header.stamp, t_ns)
        b.position[0] = float(iteration)
        b.position[1] = float(revolution)
        b.position[2] = 1.0 if self.learn else 0.0
        self.pub_boundary.publish(b)

    def end_iteration(self, t_ns: int, acc: ErrorAccumulator | None = None,
                      acc_true: ErrorAccumulator | None = None) -> None:
        """Close iteration n (its accumulators: ``acc``/``acc_true`` when handed over by the hot path)."""
        acc = self.acc if acc is None else acc
        acc_true = self.acc_true if acc_true is None else acc_true
        n = self.iteration
        peak = self.path.peak
        m = acc.result(n, peak)
        mt = acc_true.result(n, peak) if acc_true.n else None
        acc.reset()
        acc_true.reset()
        self.results.append((m, mt))
        self.revolution += 1
        self.iteration += 1
        sched = self._scheduled_path
        if sched is not None and self.revolution >= sched[0]:
            self.path = sched[1]                  # the controller switches at this same index
            self._scheduled_path = None
        if self._requested_path is not None:
            # announced one revolution ahead, so the controller has it before that index
            given, path = self._requested_path
            self._requested_path = None
            self._scheduled_path = (self.revolution + 1, path)
            self._boundary.position[3] = float(self.revolution + 1)
            text = yaml.safe_dump({**given, "from_revolution": self.revolution + 1}, default_flow_style=False)
            self.pub_active_path.publish(String(data=text))
        last = self._is_last(n)
        converged = self._converged()
        if (last or converged) and self.p["on_done"] == "freeze" and self.learn:
            self.learn = False
            if self.cli_learning.service_is_ready():
                self.cli_learning.call_async(SetBool.Request(data=False))
        self.announce(n, self.revolution, t_ns)
        mm = self._metrics
        stamps.set_stamp(mm.header.stamp, t_ns)
        vals = [float(n), float(m.samples), m.e_max_nm, m.e_rms_nm, m.e_max_pct, m.e_rms_pct,
                mt.e_max_nm if mt else math.nan, mt.e_rms_nm if mt else math.nan]
        for i, v in enumerate(vals):
            mm.position[i] = v
        self.pub_metrics.publish(mm)
        line = row(m) + (f" {mt.e_max_nm:>10.2f} {mt.e_rms_nm:>10.2f}" if mt else "")
        if self.timing_columns:
            t = self.timing_source(n) if self.timing_source is not None else self.timing.get(n)
            if t:
                self.timing[n] = t
            line += ("" if mt else f" {'':>10} {'':>10}") + format_timing(t)
        self._printed = n
        if self.controller_source is not None:
            self.read_controller(*self.controller_source())
        notes = self._iteration_notes(n)
        if self.print_table:
            print(line, flush=True)     # the table is the console's one line per iteration
            for note in notes:
                print(f"   ! {note}", flush=True)
        else:
            self.get_logger().info(f"iteration {n}: e_max {m.e_max_nm:.2f} nm, e_rms {m.e_rms_nm:.2f} nm "
                                   f"({m.e_rms_pct:.3f} % of peak), {m.samples} samples")
        for note in notes:
            self.get_logger().warning(note)
        self.publish_diagnostics()
        if (last or converged) and self.p["on_done"] == "stop":
            self.finished = True
            if self.cli_stop.service_is_ready():
                fut = self.cli_stop.call_async(Trigger.Request())
                fut.add_done_callback(lambda _f: setattr(self, "done", True))
            else:
                self.done = True

    def _is_last(self, n: int) -> bool:
        """Iteration n is the run's last (``iterations``; 0: none is)."""
        return bool(self.p["iterations"]) and n >= self.p["iterations"]

    def _iteration_notes(self, n: int) -> list[str]:
        """What went wrong in iteration n (lost samples, no phase, late phase, an unlearned boundary)."""
        notes, self._notes = self._notes, []
        if self._it_missed:
            notes.append(f"iteration {n}: {self._it_missed} encoder samples lost: its metrics are incomplete")
        if self._it_no_phase:
            notes.append(f"iteration {n}: {self._it_no_phase} samples without spindle phase (not measured)")
        late = self.spindle.late - self._it_late
        if late:
            notes.append(f"iteration {n}: {late} spindle phase messages came after the samples they cover")
        self._it_missed = self._it_no_phase = 0
        self._it_late = self.spindle.late
        return notes

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        """The controller's status: a boundary it did not learn goes into the table."""
        for st in msg.status:
            if st.name != self._controller_fqn:
                continue
            values = {kv.key: kv.value for kv in st.values}
            self._take_timing(values)
            try:
                skipped = int(values.get("skipped_boundaries", "0"))
            except ValueError:
                continue
            self._note_skipped(skipped, values.get("last_skip", "?"))

    def _note_skipped(self, skipped: int, last: str) -> None:
        if skipped > self.controller_skipped:
            self._notes.append(f"controller: {skipped - self.controller_skipped} boundaries did not learn "
                               f"(last: {last})")
            self.controller_skipped = skipped

    def read_controller(self, skipped: int, last: str) -> None:
        """Composed in the real-time loop: the controller's skipped boundaries by call, not from its /diagnostics
        (each of those messages, taken and made Python, held the GIL ~0.5 ms beside the hot thread)."""
        self._note_skipped(skipped, last)

    def _take_timing(self, values: dict) -> None:
        """The controller's figures of its last iteration (``timing.*`` on its /diagnostics)."""
        if "timing.iteration" not in values:
            return
        try:
            t = {k: float(values[f"timing.{k}"]) for k in TIMING_KEYS}
        except (KeyError, ValueError):
            return
        n = int(t["iteration"])
        for k in ("iteration", "samples", "late", "missing"):
            t[k] = int(t[k])
        if n in self.timing:
            return
        self._late_timing(n, t)

    def _late_timing(self, n: int, t: dict) -> None:
        """Iteration n's timing, come after its row was printed: a line under the table (separate processes, or a
        controller that saw the index a sample later than the supervisor because the drive skipped samples)."""
        self.timing[n] = t
        if n <= self._printed and self.print_table:
            print(f"   ~ iteration {n} timing: {t['late']} late, {t['missing']} missing commands, latency p50 "
                  f"{t['p50_us']:.0f} us, p99 {t['p99_us']:.0f}, p99.9 {t['p999_us']:.0f}, max {t['max_us']:.0f}",
                  flush=True)

    def flush_timing(self) -> None:
        """Composed, at the end of the run: the timing of printed rows that went out without it, from the source."""
        if self.timing_source is None or not self.timing_columns:
            return
        for n in range(1, self._printed + 1):
            if n not in self.timing:
                t = self.timing_source(n)
                if t:
                    self._late_timing(n, t)
        closed = max(self.timing, default=0)
        for n in range(closed + 1, self._printed + 1):
            # an overloaded controller can end the run iterations behind the drive (its indexes never came to
            # it): said, not left as a bare "-" (its late and missing commands are in the last measured row)
            if self.print_table:
                print(f"   ~ iteration {n} timing: not measured (the controller closed {closed} of "
                      f"{self._printed} iterations)", flush=True)

    def _converged(self) -> bool:
        tol, w = self.p["convergence_rms_nm"], self.p["convergence_window"]
        if tol <= 0 or len(self.results) <= w:
            return False
        recent = [m.e_rms_nm for m, _ in self.results[-(w + 1):]]
        return max(recent) - min(recent) < tol

    def status(self) -> DiagnosticStatus:
        values: dict[str, Any] = {"iteration": self.iteration, "learning": self.learn,
                                  "missed_samples": self.missed_samples, "duplicate_samples": self.duplicates,
                                  "samples_without_phase": self.no_phase,
                                  "tool_path": self.path.fingerprint[:80], "tool_path_error": self.path_error,
                                  "acknowledged": self._acked_k,
                                  "controller_skipped_boundaries": self.controller_skipped, **self.spindle.summary()}
        values.update({f"rejected.{k}": v for k, v in self.enc_stamps.counts.items() if v},
                      phase_jumps_followed=self.spindle.tracker.followed,
                      stamp_jumps_followed=self.enc_stamps.jumps.followed)
        if self.results:
            m, mt = self.results[-1]
            values.update(last_iteration=m.iteration, e_max_nm=f"{m.e_max_nm:.3f}", e_rms_nm=f"{m.e_rms_nm:.3f}",
                          e_rms_pct=f"{m.e_rms_pct:.4f}")
        warn = self.missed_samples or self.no_phase or self.spindle.late or self.controller_skipped
        level = DiagnosticStatus.WARN if warn else DiagnosticStatus.OK
        msg = "finished" if self.finished else f"measuring iteration {self.iteration}"
        if warn:
            msg += (f": {self.missed_samples} samples lost, {self.no_phase} without phase, {self.spindle.late} late "
                    f"phase messages, {self.controller_skipped} boundaries the controller did not learn")
        return DiagnosticStatus(level=level, name=self.get_fully_qualified_name(), message=msg,
                                hardware_id="fts_control",
                                values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def publish_diagnostics(self) -> None:
        self.pub_diag.publish(DiagnosticArray(status=[self.status()]))


def _flush(node: SupervisorNode, ex) -> None:
    node.deliver_metrics()
    node.ack(-2)                  # leaving: the simulator no longer waits for this one
    for _ in range(20):           # let the last messages go out
        if not rclpy.ok():
            break
        ex.spin_once(timeout_sec=0.01)


def main(argv: list[str] | None = None) -> int:
    """Entry point (ros2 run fts_control supervisor)."""
    return process.run_node("supervisor", SupervisorNode, argv, done=lambda n: n.done, finish=_flush)


if __name__ == "__main__":
    sys.exit(main())
