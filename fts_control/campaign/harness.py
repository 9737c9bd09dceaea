"""The rclpy harness: one context and one node in the campaign's process, with the relay and the monitor.

Everything runs in one thread, in the same inline WaitSet loop as the nodes
(:class:`fts_control.ros.inline_loop.InlineLoop`): the relay and the monitor take their messages
inline, services, parameters, ``/diagnostics`` and ``metrics`` go through the executor, and
pollers (a file watch) run between messages.  Waiting is always for an event (a count, a status, a
message) under an overall timeout.

The harness joins the cell's private domain by its context (``rclpy.init(domain_id=...)``) and
never touches ``os.environ``; the discovery range, which rcl reads from the process environment
only, must already be the cell's (:func:`check_process_env`).
"""
from __future__ import annotations

import math
import os
import time
from typing import Any, Callable, Mapping

import rclpy
from rclpy.executors import SingleThreadedExecutor

from ..ros.inline_loop import InlineLoop
from .monitor import Monitor
from .relay import Relay

#: the discovery settings rcl takes from the process environment (rclpy has no init option for them)
DISCOVERY_VARIABLES = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY")


def check_process_env(env: Mapping[str, str]) -> None:
    """Raise unless this process discovers as ``env`` says (a harness must not leave the private host)."""
    wrong = [k for k in DISCOVERY_VARIABLES if os.environ.get(k, "") != env.get(k, "")]
    if wrong:
        raise RuntimeError("the campaign's process must run with the cell's discovery settings (rcl reads them "
                           "from the process environment): " + ", ".join(
                               f"{k}={os.environ.get(k, '')!r}, cell {env.get(k, '')!r}" for k in wrong))


class Harness:
    """The campaign's own node: relay, monitor, services, parameters, waits."""

    def __init__(self, env: Mapping[str, str], params: Mapping[str, Any], namespace: str = "",
                 name: str = "fault_campaign") -> None:
        check_process_env(env)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.ns = ns
        self.node = rclpy.create_node(name, namespace=ns or "/", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.relay = Relay(self.node)
        self.mon = Monitor(self.node, params, controller_fqn=f"{ns}/controller")
        self.samples_per_revolution = int(params["samples_per_iteration"])
        self.mon.relay = self.relay
        self.relay.drain = self._drain_commands
        self.loop = InlineLoop(self.executor, context=self.context, service_period=0.005)
        self.loop.add(self.relay.sub_spd, self.relay.on_spindle)
        self.loop.add(self.relay.sub_enc, self.relay.on_encoder)
        self.loop.add(self.mon.sub_cmd, self.mon.on_command)
        self.loop.add(self.mon.sub_state, self.mon.on_state)
        self.loop.tick = self._tick
        self._pollers: list[list] = []        # [period, next_time, fn]
        self._clients: dict[str, Any] = {}

    def _drain_commands(self) -> None:
        sub = self.mon.sub_cmd
        while True:
            got = sub.handle.take_message(sub.msg_type, sub.raw)
            if got is None:
                return
            self.mon.on_command(got[0])

    # spinning --------------------------------------------------------------------------------------
    def add_poller(self, fn: Callable[[], None], period: float) -> list:
        p = [period, 0.0, fn]
        self._pollers.append(p)
        return p

    def remove_poller(self, p: list) -> None:
        if p in self._pollers:
            self._pollers.remove(p)

    def _tick(self, now: float) -> float:
        nxt = 0.01
        for p in list(self._pollers):
            if now >= p[1]:
                p[1] = now + p[0]
                p[2]()
            nxt = min(nxt, max(p[1] - now, 0.0))
        return nxt

    def run_until(self, cond: Callable[[], bool], timeout: float) -> bool:
        t_end = time.monotonic() + timeout
        if cond():
            return True
        self.loop.run_until(lambda: cond() or time.monotonic() > t_end, max_wait=0.01)
        return bool(cond())

    def run_while_advancing(self, cond: Callable[[], bool], timeout: float, stall: float = 30.0,
                            cap: float = 1800.0) -> bool:
        """Run until ``cond()``; past ``timeout`` go on while the cell still advances (a sample within the last
        ``stall`` s), at most ``cap`` s in all: a wait for the cell's next iteration ends at that event, and
        a host that slows the cell four-fold mid-run (load 5 -> 20, measured) is not a failure of the cell."""
        t0 = time.monotonic()
        if self.run_until(cond, timeout):
            return True
        def progress() -> int:             # samples through the relay, commands seen (a cell without relay)
            return self.relay.received + len(self.mon.u)
        seen, t_seen = progress(), time.monotonic()
        while time.monotonic() - t0 < cap:
            if self.run_until(cond, min(stall, 5.0)):
                return True
            now = time.monotonic()
            if progress() != seen:
                seen, t_seen = progress(), now
            elif now - t_seen > stall:
                return False              # the cell stands: the event will not come
        return bool(cond())

    def run_samples(self, n: int, timeout: float = 30.0, also: Callable[[], bool] | None = None) -> bool:
        """Run until the simulator sent ``n`` more encoder samples (or ``also()``)."""
        r0 = self.relay.received
        return self.run_until(lambda: self.relay.received >= r0 + n or (also is not None and also()), timeout)

    def caught_up(self, timeout: float = 10.0, also: Callable[[], bool] | None = None) -> bool:
        """Run until the controller answered the newest sample the simulator has sent (or ``also()``)."""
        target = self.relay.max_stamp
        stamps = self.mon.stamps
        return self.run_until(lambda: (len(stamps) > 0 and stamps[-1] >= target)
                              or (also is not None and also()), timeout)

    # services and parameters ---------------------------------------------------------------------------
    def call(self, srv_type, name: str, request, timeout: float = 10.0):
        cli = self._clients.get(name)
        if cli is None:
            cli = self._clients[name] = self.node.create_client(srv_type, name)
        if not self.run_until(cli.service_is_ready, timeout):
            raise TimeoutError(f"service {name} not available")
        fut = cli.call_async(request)
        if not self.run_until(fut.done, timeout):
            raise TimeoutError(f"service {name} did not answer")
        return fut.result()

    def set_parameter(self, node_name: str, name: str, value: Any, timeout: float = 10.0):
        """SetParameters on ``<ns>/<node_name>``: the ``ros2 param set`` equivalent; the SetParametersResult."""
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters
        if isinstance(value, bool):
            pv = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
        elif isinstance(value, int):
            pv = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
        elif isinstance(value, float):
            pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        else:
            pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=str(value))
        req = SetParameters.Request(parameters=[Parameter(name=name, value=pv)])
        return self.call(SetParameters, f"{self.ns}/{node_name}/set_parameters", req, timeout).results[0]

    def get_parameter(self, node_name: str, name: str, timeout: float = 10.0):
        from rcl_interfaces.srv import GetParameters
        res = self.call(GetParameters, f"{self.ns}/{node_name}/get_parameters", GetParameters.Request(names=[name]),
                        timeout)
        v = res.values[0]
        return {1: v.bool_value, 2: v.integer_value, 3: v.double_value, 4: v.string_value}.get(v.type)

    def lifecycle(self, node_name: str, transition: str, timeout: float = 10.0) -> bool:
        """ChangeState by label (``configure``, ``activate``, ``deactivate``, ...): the ``ros2 lifecycle set``
        equivalent; whether the node accepted it."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        ids = {"configure": Transition.TRANSITION_CONFIGURE, "activate": Transition.TRANSITION_ACTIVATE,
               "deactivate": Transition.TRANSITION_DEACTIVATE, "cleanup": Transition.TRANSITION_CLEANUP}
        req = ChangeState.Request(transition=Transition(id=ids[transition], label=transition))
        return bool(self.call(ChangeState, f"{self.ns}/{node_name}/change_state", req, timeout).success)

    def lifecycle_state(self, node_name: str, timeout: float = 10.0) -> str:
        """The node's lifecycle state label (``ros2 lifecycle get``): ``active``, ``inactive``, ..."""
        from lifecycle_msgs.srv import GetState
        return self.call(GetState, f"{self.ns}/{node_name}/get_state", GetState.Request(), timeout).current_state.label

    def trigger(self, service: str, timeout: float = 10.0):
        from std_srvs.srv import Trigger
        return self.call(Trigger, f"{self.ns}/{service}", Trigger.Request(), timeout)

    # diagnostics ----------------------------------------------------------------------------------------
    def diag(self, after: float | None = None, timeout: float = 10.0,
             pred: Callable[[dict], bool] | None = None) -> dict | None:
        """The controller's newest status received after ``after`` (monotonic) that satisfies ``pred``.

        (The controller reports at 1 Hz; with CPU hogs beside the cell its status timer was seen several
        seconds late, hence the 10 s: a wait that ends at the status, it costs time only when none comes.)"""
        after = time.monotonic() if after is None else after
        found: list[dict] = []

        def ok() -> bool:
            for t, d in reversed(self.mon.diags):
                if t < after:
                    return False
                if pred is None or pred(d):
                    found.append(d)
                    return True
            return False
        self.run_until(ok, timeout)
        return found[0] if found else None

    def last_diag(self) -> dict | None:
        return self.mon.diags[-1][1] if self.mon.diags else None

    def metrics_after(self, t: float) -> list[dict]:
        return [m for tt, m in self.mon.metrics if tt >= t]

    @property
    def rev_s(self) -> float:
        """Wall seconds per spindle revolution lately (lockstep runs slower than real time, and much slower on
        a busy host: up to a minute, measured, before anything is called late).  Before two revolutions:
        from the samples forwarded so far."""
        t = list(self.relay.revolution_times)
        if len(t) < 2:
            first, n = self.relay.first_sample_time, self.relay.received
            if n < 500:
                return 3.0
            return max(3.0, min(60.0, (time.monotonic() - first) / n * self.samples_per_revolution))
        return max(0.5, min(60.0, (t[-1] - t[0]) / (len(t) - 1)))

    def revs(self, n: float, margin: float = 3.0) -> float:
        """A timeout for n revolutions.

        Every wait given one ends at its event; the factor 3 only bounds a wait that fails: on a host with
        CPU hogs beside the cell one revolution took more than twice the average of the last eight (a wait
        of 1.5 x ran out before the supervisor's metrics came)."""
        return n * self.rev_s * 3.0 + margin

    def wait_revolutions(self, n: int, timeout: float | None = None) -> bool:
        r0 = self.relay.revolutions
        return self.run_until(lambda: self.relay.revolutions >= r0 + n, timeout or self.revs(n))

    def supervisor_silent_s(self) -> float:
        """Seconds since the supervisor was last heard of (status or metrics); it publishes both >= 1 Hz."""
        t = [self.mon.others_time.get(f"{self.ns}/supervisor", -math.inf)]
        if self.mon.metrics:
            t.append(self.mon.metrics[-1][0])
        return time.monotonic() - max(t)

    def close(self) -> None:
        try:
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.context)


def dval(d: dict | None, key: str, default: float = math.nan) -> float:
    """A numeric diagnostic value (they are strings on the wire)."""
    if d is None or key not in d:
        return default
    v = d[key]
    if v in ("True", "False"):
        return 1.0 if v == "True" else 0.0
    try:
        return float(v)
    except ValueError:
        return default
