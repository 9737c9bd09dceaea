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
from __future__ import annotations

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
from ..core import persistence, reference
from . import guards, parameters, process, qos, spindle_input, stamps
from ..core.controller import Controller
from ..core.safety import SafeController
from .wire import JointStateWire, decode

ROLES = P.roles("controller")   # its own parameters and the shared ones (core.params)


class ControllerNode(LifecycleNode):
    def __init__(self, name: str = "controller", namespace: str = "", **kw: Any) -> None:
        super().__init__(name, namespace=namespace, **kw)
        guards.refuse_invalid_transitions(self)      # an invalid transition is refused, never raised
        self.callback_errors = guards.CallbackErrors()   # the loop's own, once it runs
        self.bad_boundaries = 0                          # iteration_boundary messages refused
        self.start_errors: list[str] = []
        self.p = parameters.declare_parameters(self, ROLES, errors=self.start_errors)
        self.declare_parameter("autostart", True)
        self.ts_ns = int(round(float(self.p["sample_time"]) * 1e9))

        self.pub_cmd = self.create_publisher(JointState, "command", qos.QOS_SAMPLES)
        self.pub_state = self.create_publisher(JointState, "controller_state", qos.QOS_STATE)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", qos.QOS_DIAG)
        self.sub_enc = self.create_subscription(JointState, "encoder", self.on_encoder, qos.QOS_SAMPLES, raw=True)
        self.sub_spindle = self.create_subscription(JointState, "spindle", self.on_spindle, qos.QOS_PHASE)
        self.sub_boundary = self.create_subscription(JointState, "iteration_boundary", self.on_boundary,
                                                     qos.QOS_LATCHED)
        self.sub_active_path = self.create_subscription(String, "active_tool_path", self.on_active_path,
                                                        qos.QOS_LATCHED)
        self.spindle = spindle_input.SpindleInput(self.sub_spindle, self.context, self.p["max_extrapolation"])
        self.create_service(Trigger, "~/reset_learning", self._srv_reset)
        self.create_service(SetBool, "~/set_learning", self._srv_set_learning)
        self.create_service(Trigger, "~/reset_fault", self._srv_reset_fault)
        parameters.live_parameter_guard(self, self.p, self._apply_live)
        self.create_timer(1.0, self.publish_diagnostics)

        self._enc = JointStateWire(["fts_z", "fts_z_true"], position=2)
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
        self.loaded_iterations = 0
        self.persistence_note = ""
        self.config_error = ""
        self._learned_seen = 0
        self._wall = False
        self._last_t_ns = 0
        self._last_wall = 0.0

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
        self.spindle.max_ns = int(p["max_extrapolation"] * 1e9)
        self._restore(p)
        self.config_error = ""
        self.get_logger().info(f"configured: law {p['law']}, scenario {p['scenario']}"
                               + (f", {self.persistence_note}" if self.persistence_note else ""))
        return TransitionCallbackReturn.SUCCESS

    def _restore(self, p: dict) -> None:
        """Load the learned signal if it was learned under this configuration; keep a refused file."""
        self.saver = None
        path = p["persistence.path"]
        if not path or self.core is None:
            return
        fp = persistence.fingerprint(p, self.core.path.fingerprint)
        persistence.remove_stale_temp_files(path)
        try:
            state = persistence.load(path, fp)
        except persistence.PersistenceError as exc:
            kept = persistence.quarantine(path)
            self.persistence_note = f"learned-signal file refused ({exc}); kept as {kept}, starting fresh"
            self.get_logger().error(self.persistence_note)
            state = None
        if state is not None:
            state.apply(self.core)
            self.loaded_iterations = state.iterations
            self.persistence_note = f"resumed {state.iterations} learned iterations from {path}"
        self._learned_seen = self.core.learned
        self.saver = persistence.BackgroundSaver.from_params(p, fp)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.safe is None:
            return TransitionCallbackReturn.FAILURE
        self.active = True
        self.get_logger().info("active: output on")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False                          # samples now ramp to the safe voltage
        self.get_logger().info(f"inactive: output ramps to {self.p['safety.safe_voltage']} V")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close_saver()
        self.core = self.safe = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._close_saver()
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

    def on_spindle(self, msg: JointState) -> None:
        self.spindle.on_message(msg)

    def on_encoder(self, raw: bytes) -> None:
        got = self._enc.unpack(raw)
        if got is not None:
            t_ns, y = got[0], got[1][0]
        else:                                        # another layout: the general decoder
            msg = decode(raw)
            t_ns = stamps.stamp_ns(msg.header.stamp)
            y = msg.position[0] if len(msg.position) else float("nan")
        safe = self.safe
        if safe is None:                             # not configured: no output of ours
            return
        now = time.monotonic() if self._wall else t_ns * 1e-9
        self._last_t_ns, self._last_wall = t_ns, time.monotonic()
        core = self.core
        if not self.active:                          # inactive: ramp to the safe voltage, hold it
            self._publish(t_ns, core.yd, safe.ramp_to_safe())
            return
        theta = self.spindle.theta_at(t_ns)
        if theta is None:
            # no angle, no reference: the guard rejects it (held output), the watchdog counts time
            self.no_phase += 1
            theta = float("nan")
        u = safe.step(y, theta, self.spindle.omega, t_ns, now)
        self._publish(t_ns, core.yd, u)
        self.samples += 1
        if core.learned != self._learned_seen:       # a boundary learned: save it (worker thread)
            self._learned_seen = core.learned
            if self.saver is not None:
                u_ilc, eta_hat = core.learned_signal()
                self.saver.submit(u_ilc, eta_hat, core.learned + self.loaded_iterations)
        if self.samples % self.state_div == 0:
            self._publish_state(t_ns)

    def tick(self, now: float) -> float | None:
        """Wall time base: drive the watchdog when samples stop, and publish its ramp."""
        safe = self.safe
        if not self._wall or safe is None or not self.active or self.samples == 0:
            return None
        if now - self._last_wall > safe.watchdog_timeout:
            u = safe.tick(now)
            if safe.faulted:
                # stamped with the sample time the simulator is expected to be at
                t_ns = self._last_t_ns + int((now - self._last_wall) * 1e9) // self.ts_ns * self.ts_ns
                self._publish(t_ns, self.core.yd, u)
                self._last_t_ns, self._last_wall = t_ns, now
        return safe.watchdog_timeout

    def _publish(self, t_ns: int, yd: float, u: float) -> None:
        self.pub_cmd.publish(self._cmd.pack(t_ns, (yd, u)))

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
        if values.get("learn", 1.0) > 0.5:
            self.core.arm()

    def on_active_path(self, msg: String) -> None:
        """The supervisor switches a tool path in: it takes effect at our next spindle index."""
        if self.core is None:
            return
        try:
            path, _ = reference.from_spec(msg.data, self.p)
        except ValueError as exc:
            self.get_logger().error(f"tool path refused: {exc}")
            return
        self.core.request_path(path)
        self.get_logger().info(f"tool path {path.fingerprint[:60]} switches in at the next index")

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
        response.success = self.safe.reset_fault()
        response.message = f"fault reset ({reason})" if response.success else "no fault latched"
        self.get_logger().warning(response.message)
        self.publish_diagnostics()
        return response

    def status(self) -> DiagnosticStatus:
        name = self.get_fully_qualified_name()
        if self.safe is None:
            return DiagnosticStatus(level=DiagnosticStatus.ERROR if self.config_error else DiagnosticStatus.WARN,
                                    name=name, hardware_id="fts_control",
                                    message=self.config_error or "not configured")
        c, s = self.core, self.safe.status()
        values = {"law": c.law_name, "active": self.active, "samples": self.samples, "learning": c.learning,
                  "learned_iterations": c.learned + self.loaded_iterations, "boundaries": c.boundaries,
                  "eta_hat": f"{c.eta_hat:.6g}", "samples_without_phase": self.no_phase,
                  "u_V": f"{s['u']:.5f}", "rejected_inputs": s["rejected"], "held": s["held"],
                  "limited": s["limited"], "faults": s["faults"], "state": s["state"],
                  "fault_reason": s["fault_reason"] or "", "persistence": self.persistence_note}
        values.update({f"rejected.{k}": v for k, v in s["rejected_by"].items() if v})
        if self.bad_boundaries:
            values["refused.iteration_boundary"] = self.bad_boundaries
        if self.callback_errors.total:
            values["callback_errors"] = self.callback_errors.summary()
            values["last_callback_error"] = self.callback_errors.last
        if self.saver is not None:
            values["saves"] = self.saver.stats.saved
            if self.saver.last_error is not None:
                values["save_error"] = str(self.saver.last_error)
        if self.safe.faulted:
            level, msg = DiagnosticStatus.ERROR, f"FAULT (latched): {s['fault_reason']}"
        elif self.callback_errors.total:
            level, msg = DiagnosticStatus.WARN, f"{self.callback_errors.total} messages or calls refused by an error"
        elif s["rejected"] or self.no_phase or (self.saver is not None and self.saver.last_error is not None):
            level, msg = DiagnosticStatus.WARN, f"{s['rejected']} bad inputs rejected"
        else:
            level, msg = DiagnosticStatus.OK, "active" if self.active else "inactive (safe voltage)"
        return DiagnosticStatus(level=level, name=name, message=msg, hardware_id="fts_control",
                                values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def publish_diagnostics(self) -> None:
        self.pub_diag.publish(DiagnosticArray(status=[self.status()]))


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
