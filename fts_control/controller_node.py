"""The controller node: encoder + spindle phase in, voltage command out.

    ros2 run fts_control controller --ros-args --params-file config/scenarios/nominal.yaml -p law:=ilc_asmc

A thin shell around :class:`fts_control.controller.Controller` (the same object
the offline experiment runs, so both give the same numbers):

* ``encoder`` (every sample) and ``spindle`` (lower rate; theta is extrapolated to
  each encoder stamp, :mod:`fts_control.spindle_phase`) are taken inline
  (:class:`fts_control.rt.InlineLoop`), each encoder sample answered exactly once,
  in order, by one ``command`` with the sample's stamp;
* the command is a ``sensor_msgs/JointState`` (name ``fts_piezo``): ``effort`` = the
  DAC voltage, ``position`` = the reference y_d at that sample.  JointState is the
  common_interfaces type that carries a header and names its actuator, as
  ros2_control does; carrying y_d makes a recording self-contained;
* ``iteration_boundary`` (from the supervisor) arms learning at the next spindle
  index; without the supervisor, learning stops (the learned signal keeps playing);
* gains are live parameters (``ros2 param set``), validated against the parameter
  table and refused with the reason; services ``~/reset_learning`` (Trigger) and
  ``~/set_learning`` (SetBool: true = learn, false = freeze).
"""
from __future__ import annotations

import sys
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from . import params as P
from . import rt
from .controller import Controller


class ControllerNode(Node):
    def __init__(self, name: str = "controller", namespace: str = "", **kw: Any) -> None:
        super().__init__(name, namespace=namespace, **kw)
        self.p = rt.declare_parameters(self, ["controller"])
        self.core = Controller(self.p)
        self.core.require_arming = self.p["require_arming"]
        self.ts_ns = int(round(self.p["sample_time"] * 1e9))
        self.state_div = 10

        self.pub_cmd = self.create_publisher(JointState, "command", rt.QOS_SAMPLES)
        self.pub_state = self.create_publisher(JointState, "controller_state", rt.QOS_STATE)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", rt.QOS_DIAG)
        self.sub_enc = self.create_subscription(JointState, "encoder", self.on_encoder, rt.QOS_SAMPLES)
        self.sub_spindle = self.create_subscription(JointState, "spindle", self.on_spindle, rt.QOS_STATE)
        self.spindle = rt.SpindleInput(self.sub_spindle, self.context, self.p["max_extrapolation"])
        self.sub_boundary = self.create_subscription(JointState, "iteration_boundary", self.on_boundary,
                                                     rt.QOS_LATCHED)
        self.create_service(Trigger, "~/reset_learning", self._srv_reset)
        self.create_service(SetBool, "~/set_learning", self._srv_set_learning)
        rt.live_parameter_guard(self, self.p, self.core.apply_gains)
        self.create_timer(1.0, self.publish_diagnostics)

        self._cmd = JointState(name=["fts_piezo"], position=[0.0], effort=[0.0])
        self._state = JointState(name=["eta_hat", "sigma", "u_ilc", "x1_hat", "x2_hat"], position=[0.0] * 5)
        self.samples = 0
        self.no_phase = 0          # samples that came before any usable spindle phase
        self.last_boundary = -1
        self._k_last = -1

    # -- per sample -----------------------------------------------------------------
    def on_spindle(self, msg: JointState) -> None:
        self.spindle.on_message(msg)

    def on_encoder(self, msg: JointState) -> None:
        st = msg.header.stamp
        t_ns = st.sec * rt.NS_PER_S + st.nanosec
        sp = self.spindle
        theta = sp.theta_at(t_ns)
        if theta is None:
            # no angle, no reference: hold the last command (lockstep still gets its answer)
            self.no_phase += 1
            self._publish(st, self.core.yd, self.core.u)
            return
        core = self.core
        u = core.step(msg.position[0], theta, sp.omega)
        self._publish(st, core.yd, u)
        self.samples += 1
        if self.samples % self.state_div == 0:
            self._publish_state(st)

    def _publish(self, st, yd: float, u: float) -> None:
        cmd = self._cmd
        cmd.header.stamp = st
        cmd.position[0] = yd
        cmd.effort[0] = u
        self.pub_cmd.publish(cmd)

    def _publish_state(self, st) -> None:
        core = self.core
        s = self._state
        s.header.stamp = st
        pos = s.position
        pos[0] = core.eta_hat
        pos[1] = getattr(core.law, "sigma", 0.0)
        pos[2] = core.u_ilc
        x = core.observer.x
        pos[3] = x[0]
        pos[4] = x[1]
        self.pub_state.publish(s)

    def on_boundary(self, msg: JointState) -> None:
        """The supervisor announced iteration n: arm learning at the next spindle index."""
        values = dict(zip(msg.name, msg.position))
        n = int(values.get("iteration", -1))
        if n <= self.last_boundary:
            return
        self.last_boundary = n
        if values.get("learn", 1.0) > 0.5:
            self.core.arm()

    # -- slow path --------------------------------------------------------------------
    def _srv_reset(self, request, response):
        self.core.reset_learning()
        response.success = True
        response.message = "learned signal and eta_hat reset"
        self.get_logger().info(response.message)
        return response

    def _srv_set_learning(self, request, response):
        self.core.set_learning(bool(request.data))
        response.success = True
        response.message = "learning " + ("resumed" if request.data else "frozen")
        self.get_logger().info(response.message)
        return response

    def status(self) -> DiagnosticStatus:
        c = self.core
        values = {"law": c.law_name, "samples": self.samples, "learning": c.learning,
                  "learned_iterations": c.learned, "boundaries": c.boundaries,
                  "eta_hat": f"{c.eta_hat:.6g}", "samples_without_phase": self.no_phase,
                  "u_last_V": f"{c.u:.5f}"}
        level = DiagnosticStatus.WARN if self.no_phase else DiagnosticStatus.OK
        return DiagnosticStatus(level=level, name=self.get_fully_qualified_name(),
                                message="running" if self.samples else "waiting for encoder samples",
                                hardware_id="fts_control",
                                values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def publish_diagnostics(self) -> None:
        self.pub_diag.publish(DiagnosticArray(status=[self.status()]))


def main(argv: list[str] | None = None) -> int:
    rclpy.init(args=argv if argv is not None else sys.argv)
    try:
        try:
            node = ControllerNode()
        except (P.ParameterError, ValueError) as exc:
            print(f"controller: {exc}", file=sys.stderr)
            return 2
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        loop = rt.InlineLoop(ex)
        loop.add(node.sub_spindle, node.on_spindle)
        loop.add(node.sub_enc, node.on_encoder)
        loop.add(node.sub_boundary, node.on_boundary)
        loop.run_until(lambda: False)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if rclpy.ok():
            rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
