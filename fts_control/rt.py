"""ROS 2 plumbing shared by the three nodes: QoS, stamps, parameters, and the inline hot loop.

Measured with rclpy 7.1 on the 2-core machine: dispatching one callback through an
executor costs 50-75 us, a ``take_message`` on a subscription handle ~1 us.  At
10 kHz the per-sample topics (encoder, command) are therefore taken *inline*: a
WaitSet over the hot subscriptions, ``take_message``, the handler, in one thread
(:class:`InlineLoop`).  Everything slow (parameters, services, /clock, timers) stays
on an ordinary SingleThreadedExecutor that the loop spins with zero timeout every
``service_period`` seconds of wall time (20 ms), so ``ros2 param set`` and the services keep
working during a run.  The hot subscriptions are ordinary subscriptions with the
same handler as callback: if the executor happens to take a hot message, it is
processed by the same code, once, in order (one thread).  A zero-timeout spin of the
executor costs ~0.3 ms here, hence every 20 ms: parameters and services answer
within that, and the per-sample path loses ~1.5 %.
"""
from __future__ import annotations

import sys
import time
from typing import Any, Callable, Iterable

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from . import params as P

# --- QoS, one per kind of traffic (see README "Topics and services") -------------
#: per-sample data: reliable (lockstep must not lose a sample); 1 s deep at 10 kHz, so a slow reader
#: (supervisor, a recorder on a busy machine) rides out a stall without losing samples
QOS_SAMPLES = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
#: spindle phase: reliable, deeper in time than the samples (5 s at 200 Hz)
QOS_PHASE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: controller state: reliable, shallow
QOS_STATE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: iteration boundaries: reliable and latched (a late or restarted controller gets the last one)
QOS_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: per-iteration metrics: reliable, latched history for late joiners (echo, bag)
QOS_METRICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
QOS_CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
QOS_DIAG = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

NS_PER_S = 1_000_000_000


def stamp_ns(stamp: Any) -> int:
    return stamp.sec * NS_PER_S + stamp.nanosec


def set_stamp(stamp: Any, t_ns: int) -> None:
    stamp.sec = t_ns // NS_PER_S
    stamp.nanosec = t_ns % NS_PER_S


# --- parameters -------------------------------------------------------------------
def _descriptor(spec: P.Spec) -> ParameterDescriptor:
    d = ParameterDescriptor(description=f"{spec.description}; allowed {spec.range_text()}",
                            read_only=not spec.live)
    if spec.kind is float and spec.lo is not None and spec.hi is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi), step=0.0)]
    elif spec.kind is int and spec.lo is not None and spec.hi is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=0)]
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    return d


def declare_parameters(node: Node, roles: Iterable[str], errors: list[str] | None = None) -> dict[str, Any]:
    """Declare every parameter of these roles from the one table (fts_control.params).

    Returns the validated values.  An override (``--params-file``, ``-p``) that is out of
    range or mistyped raises ParameterError naming the parameter and its allowed range;
    with an ``errors`` list, the faults are collected there instead (the parameter keeps its
    default), so that a managed node can refuse to configure and still exist.
    """
    roles = set(roles) | {"all"}
    values: dict[str, Any] = {}
    faults: list[str] = []
    for spec in P.SPECS:
        if spec.node not in roles:
            continue
        try:
            param = node.declare_parameter(spec.name, spec.default, _descriptor(spec))
        except Exception as exc:  # InvalidParameterValueException / InvalidParameterTypeException
            faults.append(f"parameter '{spec.name}': {exc}; allowed {spec.range_text()} ({spec.description})")
            param = node.declare_parameter(spec.name, spec.default, _descriptor(spec), ignore_override=True)
        value = param.value
        values[spec.name] = list(value) if spec.kind is list else value
    node._fts_declared = set(values)   # the rules between parameters apply among these
    if faults:
        if errors is None:
            raise P.ParameterError("; ".join(faults))
        errors.extend(faults)
    try:
        return P.validate(values, source=f"node {node.get_fully_qualified_name()}", declared=set(values))
    except P.ParameterError as exc:
        if errors is None:
            raise
        errors.append(str(exc))
        return values


def current_values(node: Node, roles: Iterable[str]) -> dict[str, Any]:
    """The node's declared parameter values now (after any ros2 param set), validated."""
    roles = set(roles) | {"all"}
    values = {}
    for spec in P.SPECS:
        if spec.node in roles:
            v = node.get_parameter(spec.name).value
            values[spec.name] = list(v) if spec.kind is list else v
    return P.validate(values, source=f"node {node.get_fully_qualified_name()}", declared=set(values))


def live_parameter_guard(node: Node, current: dict[str, Any],
                         apply: Callable[[dict[str, Any]], None]) -> None:
    """Validate every ``ros2 param set`` against the table; refuse with the reason, else apply."""

    def on_set(parameters) -> SetParametersResult:
        proposed = dict(current)
        for prm in parameters:
            spec = P.SPEC_BY_NAME.get(prm.name)
            if spec is None:
                continue    # a ROS-side parameter (use_sim_time ...)
            if not spec.live:
                return SetParametersResult(successful=False, reason=f"'{prm.name}' is fixed at start-up "
                                           "(restart the node to change it)")
            value = list(prm.value) if spec.kind is list else prm.value
            try:
                proposed[prm.name] = spec.check(value)
            except P.ParameterError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        try:
            P.check_consistency(proposed, getattr(node, "_fts_declared", None))
            apply(proposed)
        except (P.ParameterError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        current.clear()
        current.update(proposed)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)


# --- the inline loop ----------------------------------------------------------------
class InlineLoop:
    """WaitSet + take_message over the hot subscriptions of one or more nodes, in one thread.

    ``add(sub, handler)``: messages of ``sub`` go to ``handler(msg)``.  ``run_until(done)``
    waits, takes every ready message in subscription order, and every ``service_period``
    seconds spins the executor once with zero timeout (parameters, services, slow timers).
    ``deadline`` hooks (free-running simulator) get called when their time has come.
    """

    def __init__(self, executor: SingleThreadedExecutor, context=None, service_period: float = 0.02) -> None:
        self.executor = executor
        self.context = context or rclpy.get_default_context()
        self.service_period = service_period
        self._subs: list[tuple[Any, Callable[[Any], None]]] = []
        self._ws = None
        self.tick: Callable[[float], float | None] | None = None   # returns seconds until next deadline
        #: a reader off the critical path (the supervisor) wakes at most this often, taking a batch
        #: each time: fewer wake-ups on a machine with fewer cores than processes
        self.min_period = 0.0

    def add(self, sub, handler: Callable[[Any], None]) -> None:
        self._subs.append((sub, handler))
        self._ws = None

    def _waitset(self):
        if self._ws is None:
            self._ws = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, self.context.handle)
        return self._ws

    def poll(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` for hot messages and handle all that are there; returns how many."""
        ws = self._waitset()
        ws.clear_entities()
        for sub, _ in self._subs:
            ws.add_subscription(sub.handle)
        ws.wait(int(timeout_s * 1e9) if timeout_s > 0 else 0)
        n = 0
        for sub, handler in self._subs:
            handle, mtype, raw = sub.handle, sub.msg_type, sub.raw
            while True:
                got = handle.take_message(mtype, raw)
                if got is None:
                    break
                handler(got[0])
                n += 1
        return n

    def run_until(self, done: Callable[[], bool], max_wait: float = 0.05) -> None:
        """Run until ``done()`` or the context shuts down (SIGINT): then return quietly."""
        try:
            self._run(done, max_wait)
        except Exception:
            if self.context.ok():
                raise

    def _run(self, done: Callable[[], bool], max_wait: float) -> None:
        last_service = time.monotonic()
        executor = self.executor
        while not done() and self.context.ok():
            wait = max_wait
            if self.tick is not None:
                nxt = self.tick(time.monotonic())
                if nxt is not None:
                    wait = min(wait, max(nxt, 0.0))
            if self.min_period:
                t_woke = time.monotonic()
                self.poll(wait)
                rest = self.min_period - (time.monotonic() - t_woke)
                if rest > 0:
                    time.sleep(rest)
            else:
                self.poll(wait)
            now = time.monotonic()
            if now - last_service >= self.service_period:
                last_service = now
                executor.spin_once(timeout_sec=0.0)


def wait_for_subscribers(pub_checks: Iterable[tuple[Any, int]], executor, timeout: float = 30.0,
                         done: Callable[[], bool] | None = None) -> bool:
    """Wait until each publisher has at least the given number of matched subscriptions."""
    t_end = time.monotonic() + timeout
    checks = list(pub_checks)
    while time.monotonic() < t_end:
        if all(pub.get_subscription_count() >= n for pub, n in checks):
            return True
        if done is not None and done():
            return False
        executor.spin_once(timeout_sec=0.02)
    return False


def wait_one(sub, context, timeout_s: float) -> None:
    """Block until ``sub`` has a message or ``timeout_s`` passed (a one-entity WaitSet)."""
    ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, context.handle)
    ws.clear_entities()
    ws.add_subscription(sub.handle)
    ws.wait(int(timeout_s * 1e9))


class SpindleInput:
    """The spindle phase subscription + history: theta for each encoder sample.

    The phase message for a sample travels on its own topic and may arrive just
    after the encoder sample; ``theta_at`` then takes it from the subscription
    directly, waiting up to ``catch_up`` seconds, before it gives up (None).
    """

    def __init__(self, sub, context, max_extrapolation: float, catch_up: float = 0.02) -> None:
        from .spindle_phase import PhaseTracker
        self.sub, self.context = sub, context
        self.tracker = PhaseTracker()
        self.max_ns = int(max_extrapolation * 1e9)
        self.waits = max(1, int(catch_up / 0.001))

    def on_message(self, msg) -> None:
        if len(msg.position) and len(msg.velocity):
            self.tracker.update(msg.position[0], msg.velocity[0], stamp_ns(msg.header.stamp))

    def _ok(self, t_ns: int) -> bool:
        tr = self.tracker
        return tr.select(t_ns) and t_ns - tr.t_ns <= self.max_ns

    def theta_at(self, t_ns: int) -> float | None:
        """theta (rad) at t_ns, or None if no phase message within ``max_extrapolation`` before it."""
        if self._ok(t_ns):
            return self.tracker.at(t_ns)
        sub = self.sub
        for _ in range(self.waits):
            while True:
                got = sub.handle.take_message(sub.msg_type, sub.raw)
                if got is None:
                    break
                self.on_message(got[0])
            if self._ok(t_ns):
                return self.tracker.at(t_ns)
            if self.tracker.newest_ns > t_ns:
                return None         # newer phase is here, none for this sample: waiting will not bring it
            wait_one(sub, self.context, 0.001)
        return None

    @property
    def omega(self) -> float:
        return self.tracker.omega


def run_node(label: str, make: Callable[[], Any], argv: list[str] | None = None,
             prepare: Callable[[Any, SingleThreadedExecutor], int | None] | None = None,
             done: Callable[[Any], bool] = lambda node: False,
             finish: Callable[[Any, SingleThreadedExecutor], None] | None = None) -> int:
    """The main of a node process (``ros2 run``): init, build, the inline loop, a clean end.

    ``make()`` builds the node; a start-up fault (ParameterError, ValueError) prints the
    message and gives exit code 2.  The node's ``hot()`` subscriptions are taken inline,
    its ``tick`` (if any) paces the loop.  ``prepare`` may return an exit code to stop
    before the loop; ``finish`` runs after it unless rclpy was shut down (SIGINT).  A SIGINT
    at any moment ends the process with exit code 0.
    """
    args = list(argv if argv is not None else sys.argv)
    try:
        for i, a in enumerate(args[:-1]):       # a malformed file: our message, not rcl's traceback
            if a == "--params-file":
                P.read_yaml(args[i + 1])
        rclpy.init(args=args)
    except (P.ParameterError, Exception) as exc:  # noqa: BLE001 - rcl's RCLError for what it refuses
        print(f"{label}: {exc}", file=sys.stderr)
        return 2
    try:
        try:
            try:
                node = make()
            except (P.ParameterError, ValueError) as exc:
                print(f"{label}: {exc}", file=sys.stderr)
                return 2
            ex = SingleThreadedExecutor()
            ex.add_node(node)
            loop = InlineLoop(ex)
            for sub, handler in node.hot():
                loop.add(sub, handler)
            loop.tick = getattr(node, "tick", None)
            loop.min_period = getattr(node, "min_period", 0.0)
            if prepare is not None:
                rc = prepare(node, ex)
                if rc is not None:
                    return rc
            loop.run_until(lambda: done(node))
            if rclpy.ok() and finish is not None:
                finish(node, ex)
            return 0
        except ExternalShutdownException:
            return 0
        finally:
            shutdown_quietly()
    except KeyboardInterrupt:
        return 0


def shutdown_quietly() -> None:
    """rclpy.try_shutdown, which races with rclpy's own SIGINT handler: 'already called' is fine."""
    try:
        if rclpy.ok():
            rclpy.try_shutdown()
    except Exception:  # noqa: BLE001 - RCLError: rcl_shutdown already called on the given context
        pass
