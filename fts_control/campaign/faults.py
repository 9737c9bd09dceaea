"""The fault campaign: inject faults into a running cell over real DDS and check what was kept.

Used by ``python -m fts_control.campaign.report`` and by ``test/test_faults.py``.

The cell's three nodes run as their own processes on a private ROS domain (localhost
only); the controller is started with ``-r encoder:=encoder_in -r spindle:=spindle_in``
and this process (:class:`Harness`: one rclpy context, one thread, the same inline
WaitSet loop as the nodes) sits in between:

* :class:`Relay` forwards ``encoder`` -> ``encoder_in`` and ``spindle`` -> ``spindle_in``
  (serialized bytes, untouched) and, on command, drops samples (a count, or everything
  for a wall-clock time), replaces y by NaN / Inf / a huge value, duplicates a sample,
  re-sends an older one (out-of-order stamp), or corrupts theta / omega of spindle
  messages.  It models the controller's input guard, so the number of rejections to
  expect is known exactly (the simulator's own re-publications of an unanswered sample
  are duplicates too: ``natural_duplicates``).  In lockstep a dropped sample can be
  answered by the relay with the last command (``drop_hold``): the DAC holds it, as the
  free-running simulator does, the simulator goes on and the controller sees the gap;
* :class:`Monitor` checks every ``command`` the controller publishes: finite, within
  [u_min, u_max], never more than ``safety.slew_rate * sample_time`` (+ 1e-9 V) from the
  previous one; it watches ``controller_state`` (eta_hat <= asmc.eta_max, u_ILC finite),
  ``/diagnostics`` and ``metrics`` (the supervisor's per-iteration errors).

Every fault is a function ``fault_*(cell) -> list[FaultResult]``; a result records what
was injected, the checks (survived = all passed), the bad inputs tried and what was kept.
Checks that fail with the nodes as they are name a defect in :data:`KNOWN_ISSUES`.

Why lockstep: free-running at 10 kHz (``mode:=free_running``, watchdog on the wall
clock) does not run on a 2-core host: the controller answers late, loses samples from
its queue and latches "missing samples" / "stale" within 1-2 s without any fault
injected (measured, also at 5 kHz).  :class:`Cell` still takes ``mode="free_running"``
(``fault_dropped_samples`` then just drops); the campaign runs the wall-clock watchdog
on a lockstep cell instead (``time_base="wall"``: the encoder stream stops).
"""
from __future__ import annotations

import bisect
import itertools
import math
import os
import re
import signal
import struct
import subprocess
import sys
import tempfile
import time
from array import array
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from ..core import persistence

ROOT = Path(__file__).resolve().parents[2]
TS = 1e-4                       # s, the sample time of every scenario
TS_NS = 100_000
SAMPLES_PER_REV = 5000          # at 120 rpm
SPINDLE_DIV = 10                # spindle_divider: one phase message every 10 samples
U_MIN, U_MAX = -10.0, 10.0      # the default output clamp, V
SLEW_RATE = 2.0e4               # V/s, the default safety.slew_rate
ETA_MAX = 15.0                  # m/s^2, the default asmc.eta_max
SAFE_VOLTAGE = 0.0
WATCHDOG_TIMEOUT = 0.05         # s: the campaign's safety.watchdog_timeout (cell.py's free-running value)
RESEND_TIMEOUT = 0.05           # s: the simulator re-publishes an unanswered sample after this
NS = 1_000_000_000

_domains = itertools.count((os.getpid() * 11) % 97)


# -- environment -------------------------------------------------------------------------------
def isolated_env(domain: int | None = None) -> dict:
    """os.environ for a private ROS domain on this host only (as test/rosutil.py's)."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain if domain is not None else 10 + next(_domains) % 100)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("FTS_CONFIG_DIR", str(ROOT / "config"))
    return env


def scenario_file(name: str = "nominal") -> str:
    return str(ROOT / "config" / "scenarios" / f"{name}.yaml")


# -- CDR (serialized sensor_msgs/JointState, little endian) -----------------------------------------
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_F64 = struct.Struct("<d")


def stamp_of(raw: bytes) -> int:
    sec, nsec = _STAMP.unpack_from(raw, 4)
    return sec * NS + nsec


def joint_state_layout(raw: bytes) -> tuple[tuple[int, int], tuple[int, int], tuple[int, int]]:
    """(offset, count) of the position, velocity and effort doubles in a serialized JointState."""
    if raw[1] != 1:
        raise ValueError("not little-endian CDR")
    u32 = _U32.unpack_from
    o = 8                                            # after the stamp (offsets relative to byte 4)
    o += 4 + u32(raw, 4 + o)[0]                      # frame_id
    o = (o + 3) & ~3
    names = u32(raw, 4 + o)[0]
    o += 4
    for _ in range(names):
        o += 4 + u32(raw, 4 + o)[0]
        o = (o + 3) & ~3
    out = []
    for _ in range(3):
        o = (o + 3) & ~3
        n = u32(raw, 4 + o)[0]
        o += 4
        if n:
            o = (o + 7) & ~7
        out.append((4 + o, n))
        o += 8 * n
    return out[0], out[1], out[2]


def _patch(raw: bytes, offset: int, value: float) -> bytes:
    buf = bytearray(raw)
    _F64.pack_into(buf, offset, value)
    return bytes(buf)


# -- the relay ---------------------------------------------------------------------------------------
@dataclass
class Action:
    kind: str                 # pass | drop | drop_hold | y | dup | backwards (encoder); theta | omega | pass (spindle)
    n: int = 1                # samples (encoder) or messages (spindle)
    value: float = 0.0


class Relay:
    """simulator -> (faults) -> controller, for ``encoder`` and ``spindle``."""

    def __init__(self, node, qos_samples, qos_state) -> None:
        from sensor_msgs.msg import JointState
        self.sub_spd = node.create_subscription(JointState, "spindle", self.on_spindle, qos_state, raw=True)
        self.sub_enc = node.create_subscription(JointState, "encoder", self.on_encoder, qos_samples, raw=True)
        self.pub_enc = node.create_publisher(JointState, "encoder_in", qos_samples)
        self.pub_spd = node.create_publisher(JointState, "spindle_in", qos_state)
        # in lockstep, a dropped sample is answered here with the last command (the DAC holds it, as the
        # free-running simulator does): the simulator goes on and the controller sees the stamp gap
        self.pub_cmd = node.create_publisher(JointState, "command", qos_samples)
        self._hold = JointState(name=["fts_piezo_relay_hold"], position=[0.0], effort=[0.0])
        from rclpy.serialization import serialize_message
        self.hold_length = len(serialize_message(self._hold))   # the monitor tells the relay's commands by it
        self.drain: Callable[[], None] | None = None            # takes the controller's commands now
        self.last_command: tuple[float, float] | None = None     # (y_d, u) of the controller's last command
        self.held_commands = 0
        self.enc_plan: deque[Action] = deque()
        self.spd_plan: deque[Action] = deque()
        self.drop_until = -math.inf          # monotonic: drop every encoder sample until then
        self.received = 0
        self.forwarded = 0
        self.dropped = 0
        self.natural_duplicates = 0          # re-publications of a sample the controller had already
        self.bad: dict[str, int] = {}        # bad inputs sent, by kind
        self.bad_spindle_msgs = 0
        self.ctl_last = -1                   # the newest stamp the controller accepted (as its guard sees it)
        self.last_valid: bytes | None = None
        self.prev_valid: bytes | None = None
        self.max_stamp = -1                  # newest stamp received from the simulator
        self.revolutions = 0                 # spindle index passes (from the true phase)
        self.revolution_times: deque[float] = deque(maxlen=8)
        self._theta_prev = math.nan
        self._spd_stamps: list[int] = []     # phase messages forwarded, increasing stamps (as the tracker keeps)
        self._spd_bad: list[bool] = []
        self._bad_phase_pending = 0          # bad phase messages still among the recent ones
        self._enc_pos_off: dict[int, int] = {}
        self._spd_off: dict[int, tuple[int, int]] = {}

    # bookkeeping ---------------------------------------------------------------------------------
    @property
    def bad_inputs(self) -> int:
        return sum(self.bad.values())

    def _count_bad(self, kind: str, n: int = 1) -> None:
        self.bad[kind] = self.bad.get(kind, 0) + n

    @property
    def idle(self) -> bool:
        return not self.enc_plan and not self.spd_plan and time.monotonic() >= self.drop_until

    def snapshot(self) -> dict:
        return {"received": self.received, "forwarded": self.forwarded, "dropped": self.dropped,
                "natural_duplicates": self.natural_duplicates, "bad": dict(self.bad),
                "bad_inputs": self.bad_inputs, "revolutions": self.revolutions, "max_stamp": self.max_stamp}

    # spindle ----------------------------------------------------------------------------------------
    def on_spindle(self, raw: bytes) -> None:
        st = stamp_of(raw)
        offs = self._spd_off.get(len(raw))
        if offs is None:
            pos, vel, _ = joint_state_layout(raw)
            offs = self._spd_off[len(raw)] = (pos[0], vel[0])
        theta = _F64.unpack_from(raw, offs[0])[0]
        if theta < self._theta_prev - math.pi:
            self.revolutions += 1
            self.revolution_times.append(time.monotonic())
        self._theta_prev = theta
        bad = False
        plan = self.spd_plan
        if plan:
            act = plan[0]
            if act.kind == "theta":
                raw = _patch(raw, offs[0], act.value)
                bad = True
            elif act.kind == "omega":
                raw = _patch(raw, offs[1], act.value)
                bad = True
            act.n -= 1
            if act.n <= 0:
                plan.popleft()
        if not self._spd_stamps or st > self._spd_stamps[-1]:     # the tracker ignores older stamps
            self._spd_stamps.append(st)
            self._spd_bad.append(bad)
            if bad:
                self._bad_phase_pending += 1
                self.bad_spindle_msgs += 1
            if len(self._spd_stamps) > 400:
                gone = self._spd_bad[:200].count(True)
                del self._spd_stamps[:200], self._spd_bad[:200]
                self._bad_phase_pending -= gone
        self.pub_spd.publish(raw)

    def _phase_bad(self, st: int) -> bool:
        if self._bad_phase_pending <= 0:
            return False
        i = bisect.bisect_right(self._spd_stamps, st) - 1
        return i >= 0 and self._spd_bad[i]

    # encoder ----------------------------------------------------------------------------------------
    def on_encoder(self, raw: bytes) -> None:
        st = stamp_of(raw)
        self.received += 1
        if st > self.max_stamp:
            self.max_stamp = st
        if self.drop_until > -math.inf:
            if time.monotonic() < self.drop_until:
                self.dropped += 1
                return
            self.drop_until = -math.inf
        plan = self.enc_plan
        if not plan:
            self._forward(raw, st)
            return
        act = plan[0]
        act.n -= 1
        if act.n <= 0:
            plan.popleft()
        kind = act.kind
        if kind == "pass":
            self._forward(raw, st)
        elif kind == "drop":
            self.dropped += 1
        elif kind == "drop_hold":
            self.dropped += 1
            if self.drain is not None:
                self.drain()                 # the command the simulator applied last is the newest one
            if self.last_command is not None:
                m = self._hold
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(st, NS)
                m.position[0], m.effort[0] = self.last_command
                self.pub_cmd.publish(m)
                self.held_commands += 1
        elif kind == "y":
            off = self._enc_pos_off.get(len(raw))
            if off is None:
                off = self._enc_pos_off[len(raw)] = joint_state_layout(raw)[0][0]
            v = act.value
            self.pub_enc.publish(_patch(raw, off, v))
            self.forwarded += 1
            self._count_bad("y_nan" if v != v else "y_inf" if math.isinf(v) else "y_range")
        elif kind == "dup":
            self._forward(raw, st)
            self.pub_enc.publish(raw)
            self.forwarded += 1
            self._count_bad("stamp_duplicate")
        elif kind == "backwards":
            older = self.last_valid
            self._forward(raw, st)
            if older is not None and stamp_of(older) < st:
                self.pub_enc.publish(older)
                self.forwarded += 1
                self._count_bad("stamp_backwards")
        else:
            raise ValueError(f"unknown relay action {kind!r}")

    def _forward(self, raw: bytes, st: int) -> None:
        self.pub_enc.publish(raw)
        self.forwarded += 1
        if self._phase_bad(st):
            self._count_bad("spindle_phase")
            return
        if st <= self.ctl_last:
            self.natural_duplicates += 1
            return
        self.ctl_last = st
        self.prev_valid, self.last_valid = self.last_valid, raw

    # commands ---------------------------------------------------------------------------------------
    def drop_for(self, seconds: float) -> None:
        self.drop_until = time.monotonic() + seconds

    def inject(self, *actions: Action) -> None:
        self.enc_plan.extend(actions)

    def inject_spindle(self, *actions: Action) -> None:
        self.spd_plan.extend(actions)


# -- the monitor -------------------------------------------------------------------------------------
class Monitor:
    """Every command checked; controller state, diagnostics and metrics kept."""

    def __init__(self, node, qos_samples, qos_state, qos_diag, qos_metrics, u_min: float = U_MIN,
                 u_max: float = U_MAX, slew_rate: float = SLEW_RATE, eta_max: float = ETA_MAX,
                 controller_fqn: str = "/controller", sample_time: float = TS) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        self.u_min, self.u_max = u_min, u_max
        self.du = slew_rate * sample_time
        self.eta_max = eta_max
        self.controller_fqn = controller_fqn
        self.sub_cmd = node.create_subscription(JointState, "command", self.on_command, qos_samples, raw=True)
        self.sub_state = node.create_subscription(JointState, "controller_state", self.on_state, qos_state,
                                                  raw=True)
        node.create_subscription(DiagnosticArray, "/diagnostics", self.on_diag, qos_diag)
        node.create_subscription(JointState, "metrics", self.on_metrics, qos_metrics)
        self.u = array("d")                  # every command, in arrival order
        self.stamps = array("q")
        self.out_of_range = 0
        self.slew_violations = 0
        self.max_step = 0.0
        self.restart_steps: list[float] = []  # first step after a controller restart (its limiter starts at 0 V)
        self.restart_pending = False
        self.violations: list[str] = []
        self._u_prev: float | None = None
        self._eff_off: dict[int, int] = {}
        self.states = 0
        self.eta_max_seen = -math.inf
        self.eta_violations = 0
        self.uilc_nonfinite = 0
        self.diags: list[tuple[float, dict]] = []     # (monotonic time received, status) of the controller
        self.others: dict[str, dict] = {}             # the newest status of every node, by name
        self.others_time: dict[str, float] = {}
        self.metrics: list[tuple[float, dict]] = []
        self._state_off: dict[int, int] = {}
        self._pos_off = -1
        self._holds_seen = 0

    relay: Relay | None = None

    def on_command(self, raw: bytes) -> None:
        off = self._eff_off.get(len(raw))
        if off is None:
            pos, _, eff = joint_state_layout(raw)
            off = self._eff_off[len(raw)] = eff[0] if eff[1] else -1
            self._pos_off = pos[0] if pos[1] else -1
        u = _F64.unpack_from(raw, off)[0] if off >= 0 else math.nan
        relay = self.relay
        if relay is not None:
            if len(raw) == relay.hold_length:
                self._holds_seen += 1            # the relay's own hold command (the DAC holding): not the controller's
                return
            relay.last_command = (_F64.unpack_from(raw, self._pos_off)[0] if self._pos_off >= 0 else 0.0, u)
        self.u.append(u)
        self.stamps.append(stamp_of(raw))
        if not (self.u_min <= u <= self.u_max):
            self.out_of_range += 1
            if len(self.violations) < 20:
                self.violations.append(f"output {u!r} V outside [{self.u_min}, {self.u_max}]")
            return
        prev = self._u_prev
        if prev is not None:
            d = abs(u - prev)
            if d > self.max_step and not self.restart_pending:
                self.max_step = d
            if self.restart_pending:
                self.restart_steps.append(d)
            elif d > self.du + 1e-9:
                self.slew_violations += 1
                if len(self.violations) < 20:
                    self.violations.append(f"step {prev:.6g} -> {u:.6g} V ({d:.4g} V > {self.du:.4g} V)")
        self.restart_pending = False
        self._u_prev = u

    def on_state(self, raw: bytes) -> None:
        off = self._state_off.get(len(raw))
        if off is None:
            off = self._state_off[len(raw)] = joint_state_layout(raw)[0][0]
        eta, _sigma, u_ilc = struct.unpack_from("<ddd", raw, off)
        self.states += 1
        if eta > self.eta_max_seen:
            self.eta_max_seen = eta
        if not (eta <= self.eta_max * (1 + 1e-12) and eta == eta):
            self.eta_violations += 1
        if not math.isfinite(u_ilc):
            self.uilc_nonfinite += 1

    def on_diag(self, msg) -> None:
        now = time.monotonic()
        for s in msg.status:
            self.others[s.name] = {kv.key: kv.value for kv in s.values}
            self.others_time[s.name] = now
            if s.name == self.controller_fqn:
                d = {kv.key: kv.value for kv in s.values}
                d["_level"] = int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level)
                d["_message"] = s.message
                self.diags.append((now, d))

    def on_metrics(self, msg) -> None:
        self.metrics.append((time.monotonic(), dict(zip(msg.name, msg.position))))

    def snapshot(self) -> dict:
        return {"outputs": len(self.u), "out_of_range": self.out_of_range, "slew_violations": self.slew_violations,
                "eta_violations": self.eta_violations, "uilc_nonfinite": self.uilc_nonfinite,
                "states": self.states, "metrics": len(self.metrics)}


# -- the harness: one rclpy context in this process ----------------------------------------------------
class Harness:
    def __init__(self, env: dict, namespace: str = "", name: str = "fault_campaign", **monitor_kw: Any) -> None:
        # the campaign process itself stays on the private domain, this host only
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from ..ros import rt
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
        os.environ.pop("ROS_STATIC_PEERS", None)
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.ns = ns
        self.node = rclpy.create_node(name, namespace=ns or "/", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.relay = Relay(self.node, rt.QOS_SAMPLES, rt.QOS_STATE)
        self.mon = Monitor(self.node, rt.QOS_SAMPLES, rt.QOS_STATE, rt.QOS_DIAG, rt.QOS_METRICS,
                           controller_fqn=f"{ns}/controller", **monitor_kw)
        self.mon.relay = self.relay
        self.relay.drain = self._drain_commands
        self.loop = rt.InlineLoop(self.executor, context=self.context, service_period=0.005)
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

    def run_for(self, seconds: float) -> None:
        t_end = time.monotonic() + seconds
        self.loop.run_until(lambda: time.monotonic() > t_end, max_wait=0.01)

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

    def trigger(self, service: str, timeout: float = 10.0):
        from std_srvs.srv import Trigger
        return self.call(Trigger, f"{self.ns}/{service}", Trigger.Request(), timeout)

    # diagnostics ----------------------------------------------------------------------------------------
    def diag(self, after: float | None = None, timeout: float = 4.0,
             pred: Callable[[dict], bool] | None = None) -> dict | None:
        """The controller's newest status received after ``after`` (monotonic) that satisfies ``pred``."""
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
        """Wall seconds per spindle revolution lately (lockstep runs slower than real time)."""
        t = list(self.relay.revolution_times)
        if len(t) < 2:
            return 3.0
        return max(0.5, min(10.0, (t[-1] - t[0]) / (len(t) - 1)))

    def revs(self, n: float, margin: float = 3.0) -> float:
        """A timeout for n revolutions."""
        return n * self.rev_s * 1.5 + margin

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
            self.rclpy.try_shutdown(context=self.context)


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


# -- node processes ---------------------------------------------------------------------------------------
class Proc:
    """One node process; stdout and stderr go to a log file (read at any time)."""

    def __init__(self, name: str, module: str, args: list[str], env: dict, logdir: Path) -> None:
        self.name, self.module, self.args, self.env = name, module, list(args), env
        self.logdir = logdir
        self.generation = 0
        self.popen: subprocess.Popen | None = None
        self.started: list[subprocess.Popen] = []        # every process this Proc started (all are stopped)
        self.log_path: Path | None = None
        self.logs: list[Path] = []

    def start(self) -> None:
        if self.alive():
            raise RuntimeError(f"{self.name} is still running (pid {self.pid})")
        self.generation += 1
        self.log_path = self.logdir / f"{self.name}.{self.generation}.log"
        self.logs.append(self.log_path)
        with open(self.log_path, "wb") as f:
            self.popen = subprocess.Popen([sys.executable, "-m", self.module] + self.args, env=self.env,
                                          cwd=str(ROOT), stdout=f, stderr=subprocess.STDOUT)
        self.started.append(self.popen)

    @property
    def pid(self) -> int:
        return self.popen.pid if self.popen else -1

    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def returncode(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    def signal(self, sig: int) -> None:
        if self.alive():
            os.kill(self.popen.pid, sig)

    def kill9(self) -> int:
        if self.alive():
            self.popen.send_signal(signal.SIGKILL)
        return self.popen.wait(timeout=10) if self.popen else -1

    def stop(self, timeout: float = 10.0) -> int | None:
        for old in self.started:
            if old is not self.popen and old.poll() is None:
                self._stop_one(old, timeout)
        p = self.popen
        if p is None:
            return None
        return self._stop_one(p, timeout)

    @staticmethod
    def _stop_one(p: subprocess.Popen, timeout: float) -> int | None:
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGCONT)
                p.send_signal(signal.SIGINT)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        return p.returncode

    def log(self, all_generations: bool = False) -> str:
        paths = self.logs if all_generations else self.logs[-1:]
        out = []
        for pth in paths:
            try:
                out.append(pth.read_text(errors="replace"))
            except OSError:
                pass
        return "\n".join(out)


# -- the cell under test ----------------------------------------------------------------------------------
class Cell:
    """Simulator, controller (remapped behind the relay) and supervisor, plus the harness in this process."""

    def __init__(self, env: dict | None = None, namespace: str = "fc", mode: str = "lockstep",
                 persistence_path: str = "", workdir: str | None = None, supervisor: bool = True,
                 controller_args: Iterable[str] = (), sim_args: Iterable[str] = (),
                 controller_module: str = "fts_control.ros.controller_node", scenario: str = "nominal",
                 relay: bool = True, sample_time: float = TS, time_base: str | None = None,
                 supervisor_module: str = "fts_control.ros.supervisor_node",
                 resend_timeout: float = RESEND_TIMEOUT, watchdog_timeout: float = WATCHDOG_TIMEOUT) -> None:
        self.env = env if env is not None else isolated_env()
        self.namespace = namespace.strip("/")
        self.mode = mode
        self.persistence_path = persistence_path
        self._tmp = None
        if workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="fts_faults_")
            workdir = self._tmp.name
        self.workdir = Path(workdir)
        common = ["--ros-args", "--params-file", scenario_file(scenario), "-p", "law:=ilc_asmc",
                  "-p", "iterations:=0", "-p", "on_done:=continue", "-p", f"mode:={mode}",
                  "-p", f"resend_timeout:={resend_timeout}", "-p", f"safety.watchdog_timeout:={watchdog_timeout}",
                  "-r", f"__ns:=/{self.namespace}"]
        self.watchdog_timeout = watchdog_timeout
        self.time_base = time_base or ("wall" if mode == "free_running" else "stamp")
        if self.time_base == "wall":
            common += ["-p", "safety.time_base:=wall"]
        self.sample_time = sample_time
        if sample_time != TS:
            # a slower cell (free-running on a small host): one revolution = samples_per_iteration samples
            common += ["-p", f"sample_time:={sample_time}",
                       "-p", f"samples_per_iteration:={int(round(0.5 / sample_time))}"]
        self.relay = relay
        ctl = common + (["-r", "encoder:=encoder_in", "-r", "spindle:=spindle_in"] if relay else [])
        if persistence_path:
            ctl += ["-p", f"persistence.path:={persistence_path}"]
        ctl += list(controller_args)
        self.procs = {
            "controller": Proc("controller", controller_module, ctl, self.env, self.workdir),
            "simulator": Proc("simulator", "fts_control.ros.simulator_node", common + list(sim_args), self.env, self.workdir),
        }
        if supervisor:
            self.procs["supervisor"] = Proc("supervisor", supervisor_module, common, self.env,
                                            self.workdir)
        self.h: Harness | None = None
        self.started = False
        self.notes: list[str] = []

    def __getitem__(self, name: str) -> Proc:
        return self.procs[name]

    @property
    def ctl(self) -> Proc:
        return self.procs["controller"]

    def start(self, timeout: float = 60.0) -> None:
        """Start everything and wait until commands flow."""
        self.h = Harness(self.env, self.namespace, sample_time=self.sample_time)
        for name in ("controller", "supervisor"):
            if name in self.procs:
                self.procs[name].start()
        h = self.h
        ok = h.run_until(lambda: (h.relay.pub_enc.get_subscription_count() >= 1 or not self.relay)
                         and h.node.count_publishers(f"/{self.namespace}/command") >= 2, timeout)
        if not ok:
            raise RuntimeError("controller did not appear:\n" + self.ctl.log()[-3000:])
        self.procs["simulator"].start()
        if not h.run_until(lambda: len(h.mon.u) > 100, timeout):
            raise RuntimeError("no commands: " + "\n".join(p.log()[-1500:] for p in self.procs.values()))
        self.started = True

    def restart_controller(self, timeout: float = 60.0) -> None:
        self.h.mon.restart_pending = True
        self.ctl.start()
        n0 = len(self.h.mon.u)
        if not self.h.run_until(lambda: len(self.h.mon.u) > n0 + 100 or not self.ctl.alive(), timeout):
            raise RuntimeError("restarted controller does not answer:\n" + self.ctl.log()[-3000:])

    def alive(self) -> dict[str, bool]:
        return {k: p.alive() for k, p in self.procs.items()}

    def close(self) -> dict[str, int | None]:
        codes = {}
        for name in ("supervisor", "simulator", "controller"):
            if name in self.procs:
                codes[name] = self.procs[name].stop()
        if self.h is not None:
            self.h.close()
            self.h = None
        if self._tmp is not None:
            self._tmp.cleanup()
        return codes

    def __enter__(self) -> Cell:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- results -----------------------------------------------------------------------------------------------
# Checks that fail with the nodes/core as they are, each with the defect found (see the campaign report).
# test/test_faults.py asserts every other check and marks the test xfail while one of these fails.
C_YAML = "malformed YAML: exit code 2, a message naming the file and line, no traceback"
C_PHASE_RANGE = "every sample extrapolated from an out-of-range phase message rejected"
C_PHASE_NONFINITE = "controller survives NaN/Inf phase messages"
C_BURST_LEARNED = "tracking still small after the bursts (the transient is not learned)"
C_SUP_RECOVERS = "supervisor recovers after SIGCONT (metrics and announcements continue)"
C_SUP_RESTART = "learning resumes once the restarted supervisor announces boundaries"
C_NO_ANNOUNCE = "learning stopped while no boundary was announced"
KNOWN_ISSUES = {
    C_YAML: "rt.run_node: rclpy.init raises RCLError on an unparsable --params-file (exit 1, traceback)",
    C_PHASE_RANGE: "spindle_phase.PhaseTracker.at wraps an out-of-range theta into [0, 2 pi): accepted, wrong bin",
    C_PHASE_NONFINITE: "spindle_phase.wrap raises on a NaN/Inf theta or omega: the controller process dies",
    C_BURST_LEARNED: "safety.SafeController: the transient after held / lost samples is learned by the ILC",
    C_SUP_RECOVERS: "rt.SpindleInput.theta_at waits 20 ms for each sample older than its phase history: livelock",
    C_SUP_RESTART: "controller_node.on_boundary ignores iteration numbers <= the last one: a restarted supervisor",
    C_NO_ANNOUNCE: "controller.Controller.arm counts up while the controller is not stepped (faults): learns unarmed",
}


@dataclass
class FaultResult:
    name: str
    injected: bool = True
    survived: bool = False
    bad_inputs: int = 0
    details: str = ""
    checks: dict[str, bool] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)
    kept: dict[str, Any] = field(default_factory=dict)
    out_of_range_outputs: int = 0
    slew_violations: int = 0
    iterations_lost: int | None = None
    seconds: float = 0.0

    def check(self, name: str, ok: bool, note: str = "") -> bool:
        self.checks[name] = bool(ok)
        if not ok:
            self.notes[name] = note
        return bool(ok)

    def finish(self) -> FaultResult:
        self.survived = self.injected and bool(self.checks) and all(self.checks.values())
        return self

    @property
    def failed(self) -> list[str]:
        return [k for k, v in self.checks.items() if not v]

    def failure_text(self) -> str:
        return "; ".join(f"FAILED {k}" + (f" ({self.notes[k]})" if self.notes.get(k) else "") for k in self.failed)

    def as_dict(self) -> dict:
        return {"name": self.name, "injected": self.injected, "survived": self.survived,
                "bad_inputs": self.bad_inputs, "details": self.details, "checks": self.checks,
                "failed": {k: self.notes.get(k, "") for k in self.failed}, "kept": self.kept,
                "out_of_range_outputs": self.out_of_range_outputs, "slew_violations": self.slew_violations,
                "iterations_lost": self.iterations_lost, "seconds": round(self.seconds, 2)}


class _Window:
    """Counters of the monitor and the relay from the start of a fault."""

    def __init__(self, cell: Cell) -> None:
        self.cell = cell
        self.t0 = time.monotonic()
        self.mon0 = cell.h.mon.snapshot()
        self.relay0 = cell.h.relay.snapshot()
        self.viol0 = len(cell.h.mon.violations)

    def delta(self, key: str) -> int:
        return self.cell.h.mon.snapshot()[key] - self.mon0[key]

    def relay_delta(self, key: str) -> int:
        return self.cell.h.relay.snapshot()[key] - self.relay0[key]

    def bad_delta(self) -> dict[str, int]:
        old = self.relay0["bad"]
        return {k: v - old.get(k, 0) for k, v in self.cell.h.relay.bad.items() if v - old.get(k, 0)}

    def output_checks(self, r: FaultResult, alive: Iterable[str] = ("controller", "simulator")) -> None:
        """The checks of every fault: outputs in range and within the slew limit, eta_hat bounded, nodes alive."""
        h = self.cell.h
        oor, slew = self.delta("out_of_range"), self.delta("slew_violations")
        r.out_of_range_outputs += oor
        r.slew_violations += slew
        r.kept["outputs_checked"] = self.delta("outputs")
        r.kept["largest_step_V"] = round(h.mon.max_step, 6)
        news = "; ".join(h.mon.violations[self.viol0:][:3])
        r.check("outputs finite and within [u_min, u_max]", oor == 0, news)
        r.check("output steps within the slew limit", slew == 0, news)
        r.check("eta_hat <= asmc.eta_max, u_ILC finite",
                self.delta("eta_violations") == 0 and self.delta("uilc_nonfinite") == 0,
                f"largest eta_hat {h.mon.eta_max_seen}")
        r.kept["eta_hat_max"] = h.mon.eta_max_seen
        for n in alive:
            p = self.cell.procs.get(n)
            if p is not None:
                r.check(f"{n} alive", p.alive(), f"exit code {p.returncode()}: {_tail(p.log(), 200)}")


def _tail(text: str, n: int) -> str:
    return " ".join(text.split())[-n:]


OK_LEVEL, WARN_LEVEL, ERROR_LEVEL = 0, 1, 2


def _level(d: dict | None) -> int:
    return int(d["_level"]) if d else -1


def _learned(d: dict | None) -> int:
    return int(dval(d, "learned_iterations", -1))


def _state(d: dict | None) -> str | None:
    return d.get("state") if d else None


def _sup_check(cell: Cell, r: FaultResult, name: str, ok: bool, note: str = "") -> bool:
    """A check that needs the supervisor's announcements or metrics: when it fails while the supervisor is
    alive but silent (its status timer starved: the phase catch-up livelock under load), the failure is
    that defect's."""
    silent = cell.h.supervisor_silent_s()
    sup = cell.procs.get("supervisor")
    if not ok and sup is not None and sup.alive() and silent > max(3.0, 1.5 * cell.h.rev_s):
        return r.check(C_SUP_RECOVERS, False, f"{name}: the supervisor is alive but silent for {silent:.0f} s")
    return r.check(name, ok, note)


def _ensure_ok(cell: Cell, what: str) -> None:
    """Before a fault on a wall-clock cell: a fault latched by a stall of the host itself is reset (noted)."""
    d = cell.h.diag()
    if _state(d) == "FAULT":
        cell.notes.append(f"before {what}: reset a fault not injected: {d.get('fault_reason')}")
        cell.h.trigger("controller/reset_fault")
        cell.h.diag(pred=lambda d: _state(d) == "OK")


def _rms_after(h: Harness, t: float, skip: int = 0, take: int = 1, timeout: float | None = None) -> list[float]:
    """e_rms_nm of the iterations the supervisor reported after monotonic time t (skipping ``skip``)."""
    h.run_until(lambda: len(h.metrics_after(t)) >= skip + take, timeout or h.revs(skip + take + 1))
    return [m["e_rms_nm"] for m in h.metrics_after(t)[skip:skip + take]]


def _unlearned_rms(h: Harness) -> float:
    return h.mon.metrics[0][1]["e_rms_nm"] if h.mon.metrics else math.inf


def warm_up(cell: Cell, iterations: int = 2, timeout: float = 45.0, resets: int = 2) -> None:
    """Run until the supervisor measured ``iterations`` and the controller learned at least iterations - 1.

    A watchdog fault latched while the cell starts up (a wall-clock watchdog of 50 ms on a busy
    host: discovery, first messages) is reset, as an operator would, at most ``resets`` times;
    the reasons are kept in ``cell.notes``.
    """
    h = cell.h
    t_end = time.monotonic() + timeout
    while True:
        ok = h.run_until(lambda: (len(h.mon.metrics) >= iterations and _learned(h.last_diag()) >= iterations - 1)
                         or _state(h.last_diag()) == "FAULT", max(t_end - time.monotonic(), 0.0))
        d = h.last_diag()
        if ok and _state(d) == "FAULT" and resets > 0:
            resets -= 1
            cell.notes.append(f"start-up fault reset: {d.get('fault_reason')}")
            h.trigger("controller/reset_fault")
            h.diag(pred=lambda d: _state(d) != "FAULT")
            continue
        break
    if not (len(h.mon.metrics) >= iterations and _learned(h.last_diag()) >= iterations - 1):
        raise RuntimeError(f"warm-up: {len(h.mon.metrics)} iterations measured, learned "
                           f"{_learned(h.last_diag())}, state {_state(h.last_diag())}")


def settle(h: Harness, fraction: float = 0.35, max_revs: int = 6) -> float:
    """Wait (at most max_revs iterations) until the last iteration tracks well; its e_rms (nm)."""
    limit = fraction * _unlearned_rms(h)
    h.run_until(lambda: bool(h.mon.metrics) and h.mon.metrics[-1][1]["e_rms_nm"] < limit, h.revs(max_revs))
    return h.mon.metrics[-1][1]["e_rms_nm"] if h.mon.metrics else math.inf


# -- faults while running ------------------------------------------------------------------------------------
def fault_parameter_out_of_range(cell: Cell, name: str = "smc.k_n", value: float = -5.0) -> list[FaultResult]:
    """A live parameter set out of range while running: refused naming the parameter; the run goes on."""
    h = cell.h
    r = FaultResult(f"parameter out of range while running ({name} := {value:g})")
    t0 = time.monotonic()
    d0 = h.diag()
    w = _Window(cell)
    before = h.get_parameter("controller", name)
    res = h.set_parameter("controller", name, value)
    r.check("refused", not res.successful, res.reason)
    r.check("reason names the parameter and its allowed range", name in res.reason
            and ("allowed" in res.reason or ("Min" in res.reason and "Max" in res.reason)), res.reason)
    after = h.get_parameter("controller", name)
    r.check("value unchanged", after == before, f"{before} -> {after}")
    fixed = h.set_parameter("controller", "model.b", 20.0)
    r.check("a start-up parameter is refused too", not fixed.successful and "model.b" in fixed.reason, fixed.reason)
    n0 = len(h.mon.u)
    rms = _rms_after(h, time.monotonic(), skip=0, take=1)
    d1 = h.diag()
    _sup_check(cell, r, "the run continues unaffected", len(h.mon.u) - n0 > 1000 and _state(d1) == "OK"
            and dval(d1, "faults") == dval(d0, "faults") and bool(rms) and rms[0] < 0.5 * _unlearned_rms(h),
            f"state {_state(d1)}, e_rms {rms}")
    r.kept.update(reason=res.reason, value_after=after, e_rms_next_nm=[round(x, 2) for x in rms])
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"refused: '{res.reason[:70]}'; value stays {after}"
    return [r.finish()]


class FileWatch:
    """Reads the learned-signal file every few ms: is it loadable at every instant?"""

    def __init__(self, h: Harness, path: str, period: float = 0.005) -> None:
        self.path = Path(path)
        self.checks = 0
        self.corrupt = 0
        self.errors: list[str] = []
        self.data: bytes | None = None
        self.state: persistence.LearnedState | None = None
        self.on_change: Callable[[persistence.LearnedState], None] | None = None
        self._h = h
        self._poller = h.add_poller(self.poll, period)

    def poll(self) -> None:
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return
        self.checks += 1
        if data == self.data:
            return
        try:
            st = persistence.decode(data, str(self.path))
        except persistence.PersistenceError as exc:
            self.corrupt += 1
            if len(self.errors) < 5:
                self.errors.append(str(exc))
            return
        self.data, self.state = data, st
        if self.on_change is not None:
            self.on_change(st)

    def close(self) -> None:
        self._h.remove_poller(self._poller)


def _fingerprint() -> dict:
    from ..core import params as P
    from ..core.controller import Controller
    p = P.load("nominal", overrides={"law": "ilc_asmc"})
    return persistence.fingerprint(p, Controller(p).path.fingerprint)


def fault_killed_controller(cell: Cell, down_s: float = 1.0) -> list[FaultResult]:
    """SIGKILL the controller just after a save, restart it: it resumes from the file; the file is never corrupt."""
    h = cell.h
    r = FaultResult("killed controller (SIGKILL mid-run, restart, persistence)")
    t0 = time.monotonic()
    path = cell.persistence_path
    if not path:
        raise ValueError("fault_killed_controller needs a cell with persistence_path")
    fw = FileWatch(h, path)
    h.run_until(lambda: fw.state is not None, h.revs(2))
    r.check("learned signal saved before the kill", fw.state is not None)
    w = _Window(cell)
    killed: dict[str, Any] = {}
    it0 = fw.state.iterations if fw.state else -1

    def kill_on_save(st: persistence.LearnedState) -> None:
        if not killed and st.iterations > it0:
            h.mon.restart_pending = True
            killed["code"] = cell.ctl.kill9()         # right after a boundary's save: nothing learned is unsaved
            killed["iterations"] = st.iterations
            killed["data"] = fw.data
    fw.on_change = kill_on_save
    h.run_until(lambda: bool(killed), h.revs(2))
    fw.on_change = None
    before = killed.get("iterations", -1)
    _sup_check(cell, r, "controller killed (SIGKILL) mid-run", killed.get("code") == -signal.SIGKILL,
            f"{killed.get('code')}" if killed else f"no new save in {h.revs(2):.0f} s (learning stopped?)")
    if not killed:
        fw.close()
        w.output_checks(r)
        r.seconds = time.monotonic() - t0
        return [r.finish()]
    learned_diag = _learned(h.last_diag())
    r.check("the file holds all that was learned", 0 <= learned_diag <= before,
            f"diagnostics {learned_diag}, file {before}")
    h.run_for(down_s)
    try:
        st = persistence.load(path, _fingerprint())
        intact = st.iterations == before and Path(path).read_bytes() == killed.get("data")
    except (persistence.PersistenceError, OSError) as exc:
        intact = False
        r.notes["file intact after the kill"] = str(exc)
    r.check("file intact after the kill (loads, unchanged)", intact)
    cell.restart_controller()
    d1 = h.diag(timeout=6.0, pred=lambda d: bool(d.get("persistence")) or dval(d, "samples") > 0)
    note = (d1 or {}).get("persistence", "")
    m = re.search(r"resumed (\d+) learned iterations", note)
    loaded = int(m.group(1)) if m else 0
    r.iterations_lost = before - loaded if before >= 0 else None
    r.check("restarted controller resumed from the last saved iteration", loaded == before > 0,
            f"saved {before}, loaded {loaded}: {note!r}")
    r.check("learned_iterations continues from it", _learned(d1) >= before, f"{_learned(d1)}")
    t_restart = time.monotonic()
    rms = _rms_after(h, t_restart, skip=1, take=1)
    h.run_until(lambda: fw.state is not None and fw.state.iterations > before, h.revs(2))
    _sup_check(cell, r, "saving resumes after the restart", fw.state is not None and fw.state.iterations > before,
            f"{fw.state.iterations if fw.state else None}")
    first = _unlearned_rms(h)
    _sup_check(cell, r, "the next iterations track with the kept learned signal", bool(rms) and rms[0] < 0.5 * first,
            f"e_rms {rms} nm after the restart vs {first:.1f} nm unlearned")
    fw.close()
    r.check("file loadable at every check", fw.corrupt == 0 and fw.checks > 10,
            f"{fw.corrupt} corrupt of {fw.checks}: {fw.errors}")
    step = h.mon.restart_steps[-1] if h.mon.restart_steps else None
    r.kept.update(saved_iterations_at_kill=before, loaded_at_restart=loaded, file_checks=fw.checks,
                  file_corrupt=fw.corrupt, e_rms_after_restart_nm=[round(x, 2) for x in rms],
                  unlearned_e_rms_nm=round(first, 2),
                  first_step_of_restarted_controller_V=round(step, 4) if step is not None else None)
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"killed after save of iteration {before}, restart loaded {loaded} (lost {r.iterations_lost}); "
                 f"file loadable at all {fw.checks} checks; e_rms after restart {[round(x, 1) for x in rms]} nm "
                 f"(unlearned {first:.0f})")
    return [r.finish()]


def _latched_fault_checks(cell: Cell, r: FaultResult, learned0: int, words: tuple[str, ...],
                          fw: FileWatch | None = None, before_reset: Callable[[], None] | None = None) -> str:
    """ERROR naming the fault; latched; learning frozen; output at the safe voltage; ~/reset_fault; resumes.

    What is frozen is what the controller held when the fault latched (the first ERROR status):
    a boundary just before the trip may still have learned (``learned0`` is from before the fault).
    """
    h = cell.h
    d1 = h.diag(timeout=6.0, pred=lambda d: _level(d) == ERROR_LEVEL)
    reason = (d1 or {}).get("fault_reason", "")
    r.check("ERROR on /diagnostics naming the fault", d1 is not None and any(wd in reason for wd in words),
            f"{reason or _state(h.last_diag())}")
    if d1 is not None:
        r.kept["learned_before_fault"] = learned0
        learned0 = _learned(d1)
    saved0 = None
    if fw is not None:
        h.run_for(0.2)                        # a save submitted just before the trip reaches the disk
        fw.poll()
        saved0 = fw.data
    if before_reset is not None:
        before_reset()
    h.run_for(max(1.0, 0.4 * h.rev_s))        # good samples flow again: the fault stays latched
    d2 = h.diag()
    r.check("stays latched (ERROR) until reset", _level(d2) == ERROR_LEVEL and _state(d2) == "FAULT",
            f"{_state(d2)}")
    r.check("learning and eta_hat frozen while faulted", _learned(d2) == learned0
            and (d2 or {}).get("learning") == "False", f"learned {learned0} -> {_learned(d2)}")
    tail = list(h.mon.u[-200:])
    r.check("output ramped to the safe voltage and held there", len(tail) == 200
            and all(u == SAFE_VOLTAGE for u in tail), f"last outputs {tail[-3:]}")
    if fw is not None:
        fw.poll()
        r.check("saved learning unchanged while faulted", fw.data == saved0)
    i_reset = len(h.mon.u)
    res = h.trigger("controller/reset_fault")
    r.check("~/reset_fault clears it", res.success, res.message)
    d3 = h.diag(pred=lambda d: _state(d) == "OK")          # (WAITING until the first sample after the reset)
    r.check("state OK after the reset", _state(d3) == "OK", f"{_state(h.last_diag())}")
    # learning resumes after the first boundary (the restart transient is not learned)
    h.run_until(lambda: _learned(h.last_diag()) > learned0, h.revs(3))
    d4 = h.last_diag()
    _sup_check(cell, r, "learning resumes after the reset", _learned(d4) > learned0,
            f"{learned0} -> {_learned(d4)}, state {_state(d4)} {(d4 or {}).get('fault_reason', '')}, "
            f"faults {(d4 or {}).get('faults')}")
    r.check("control resumes (the output leaves the safe voltage)",
            any(u != SAFE_VOLTAGE for u in h.mon.u[i_reset:]))
    r.kept.update(fault_reason=reason, learned_before=learned0, learned_while_faulted=_learned(d2),
                  learned_after_reset=_learned(d4))
    return reason


def fault_spindle_stop(cell: Cell) -> list[FaultResult]:
    """spindle.rpm := 0 on the simulator: latched fault, safe voltage, learning frozen; rpm 120 + reset: resumes."""
    h = cell.h
    r = FaultResult("spindle stop (spindle.rpm := 0, later 120)")
    t0 = time.monotonic()
    learned0 = _learned(h.diag())
    fw = FileWatch(h, cell.persistence_path) if cell.persistence_path else None
    w = _Window(cell)
    res = h.set_parameter("simulator", "spindle.rpm", 0.0)
    r.check("spindle stopped (SetParameters accepted)", res.successful, res.reason)

    def restart_spindle() -> None:
        h.run_for(0.3)
        tail = list(h.mon.u[-200:])
        r.check("output at the safe voltage while the spindle stands", all(u == SAFE_VOLTAGE for u in tail),
                f"last {tail[-3:]}")
        res2 = h.set_parameter("simulator", "spindle.rpm", 120.0)
        r.check("spindle restarted", res2.successful, res2.reason)
    reason = _latched_fault_checks(cell, r, learned0, ("spindle stopped",), fw, restart_spindle)
    rms = _rms_after(h, time.monotonic(), skip=0, take=1)
    first = _unlearned_rms(h)
    _sup_check(cell, r, "tracking with the kept learned signal after the reset", bool(rms) and rms[-1] < 0.5 * first,
            f"e_rms {rms} vs unlearned {first:.1f} nm")
    if fw is not None:
        fw.close()
    r.kept.update(e_rms_after_reset_nm=[round(x, 2) for x in rms])
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"latched '{reason[:38]}', {SAFE_VOLTAGE} V held, learning frozen at "
                 f"{r.kept.get('learned_while_faulted')} "
                 f"(file unchanged), reset: e_rms {[round(x, 1) for x in rms]} nm")
    return [r.finish()]


def fault_dropped_samples(cell: Cell, short: int = 100, long: int = 1000) -> list[FaultResult]:
    """Samples lost on the way while the DAC holds the last command: a short loss survived, a long one latched.

    In lockstep the relay answers each dropped sample itself with the last command (as the
    free-running simulator's DAC holds it), so the simulator goes on and the controller sees
    the stamp gap; in free-running mode the samples are just not forwarded.
    """
    h = cell.h
    kind = "drop_hold" if cell.mode == "lockstep" else "drop"
    ts = cell.sample_time
    limit = int(round(cell.watchdog_timeout / ts))
    out = []
    r = FaultResult(f"dropped samples, short ({short} < {limit} samples)")
    t0 = time.monotonic()
    if cell.time_base == "wall":
        _ensure_ok(cell, r.name)
    d0 = h.diag()
    w = _Window(cell)
    h.relay.inject(Action(kind, short))
    h.run_until(lambda: h.relay.idle, 10.0)
    h.run_for(0.2)
    d1 = h.diag()
    r.check("samples dropped", w.relay_delta("dropped") == short, f"{w.relay_delta('dropped')}")
    r.check("no fault for a short loss", _state(d1) == "OK" and dval(d1, "faults") == dval(d0, "faults"),
            f"{(d1 or {}).get('fault_reason')}")
    r.kept.update(dropped=w.relay_delta("dropped"), state=_state(d1))
    w.output_checks(r)
    rms = _rms_after(h, time.monotonic(), skip=0, take=2)
    r.kept["e_rms_after_nm (informational)"] = [round(x, 1) for x in rms]
    r.seconds = time.monotonic() - t0
    r.details = (f"{short} samples ({short * ts * 1e3:.0f} ms) lost: state {_state(d1)}; "
                 f"e_rms after {[round(x, 1) for x in rms]} nm (not a criterion)")
    out.append(r.finish())

    r = FaultResult(f"dropped samples, long ({long} > {limit} samples)")
    t0 = time.monotonic()
    if cell.time_base == "wall":
        _ensure_ok(cell, r.name)
    learned0 = _learned(h.diag())
    w = _Window(cell)
    h.relay.inject(Action(kind, long))
    h.run_until(lambda: h.relay.idle, 30.0)
    r.check("samples dropped", w.relay_delta("dropped") == long, f"{w.relay_delta('dropped')}")
    reason = _latched_fault_checks(cell, r, learned0, ("missing", "stale"))
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"{long} samples lost: latched '{reason[:42]}', ramp to {SAFE_VOLTAGE} V, learning frozen, reset"
    out.append(r.finish())
    return out


def fault_samples_stop(cell: Cell, short_s: float = 0.02, long_s: float = 0.6) -> list[FaultResult]:
    """The encoder stream stops (wall-clock watchdog): a short pause survived, a long one latched and ramped."""
    h = cell.h
    out = []
    WATCHDOG_TIMEOUT = cell.watchdog_timeout  # noqa: N806
    r = FaultResult(f"encoder samples stop, short ({short_s * 1e3:.0f} ms < {WATCHDOG_TIMEOUT * 1e3:.0f} ms)")
    t0 = time.monotonic()
    _ensure_ok(cell, r.name)
    d0 = h.diag()
    w = _Window(cell)
    h.relay.drop_for(short_s)
    h.run_until(lambda: h.relay.idle, 5.0)
    h.run_for(0.2)
    d1 = h.diag()
    r.check("samples stopped", w.relay_delta("dropped") > 0, f"{w.relay_delta('dropped')}")
    r.check("no fault for a short stop", _state(d1) == "OK" and dval(d1, "faults") == dval(d0, "faults"),
            f"{(d1 or {}).get('fault_reason')}")
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"stream paused {short_s * 1e3:.0f} ms: state {_state(d1)}"
    out.append(r.finish())

    r = FaultResult(f"encoder samples stop, long ({long_s:.1f} s > {WATCHDOG_TIMEOUT * 1e3:.0f} ms)")
    t0 = time.monotonic()
    _ensure_ok(cell, r.name)
    learned0 = _learned(h.diag())
    w = _Window(cell)
    n0 = len(h.mon.u)
    u_before = h.mon.u[-1] if len(h.mon.u) else math.nan
    h.relay.drop_for(long_s)
    h.run_until(lambda: h.relay.idle, long_s + 5.0)
    during = list(h.mon.u[n0:])
    # no sample comes: the controller's own timer trips the watchdog and ramps the output down at the slew rate
    r.check("output ramped to the safe voltage while no sample came", bool(during) and during[-1] == SAFE_VOLTAGE,
            f"{len(during)} outputs during the stop, last {during[-1:]}")
    r.kept.update(outputs_while_stopped=len(during), u_before_V=round(u_before, 4))
    reason = _latched_fault_checks(cell, r, learned0, ("stale",))
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"no sample for {long_s:.1f} s: latched '{reason[:30]}', {len(during)} ramp outputs "
                 f"{u_before:.2f} -> {SAFE_VOLTAGE} V without samples, reset")
    out.append(r.finish())
    return out


def bad_encoder_plan() -> list[Action]:
    """Bursts of NaN, +-Inf and out-of-range y, duplicated and out-of-order stamps: 1000 bad samples."""
    plan = []
    for kind, value, n in (("y", math.nan, 200), ("y", math.inf, 100), ("y", -math.inf, 100), ("y", 1.0, 100),
                           ("y", -5e-3, 100), ("dup", 0.0, 200), ("backwards", 0.0, 200)):
        plan += [Action(kind, n, value), Action("pass", 400)]
    return plan


def fault_bad_encoder_input(cell: Cell) -> list[FaultResult]:
    """Bursts of bad encoder samples: all rejected and counted, no fault, nothing learned from them."""
    h = cell.h
    r = FaultResult("bad encoder input: NaN/Inf/out-of-range y, duplicate + old stamps")
    t0 = time.monotonic()
    rms_before = settle(h)
    d0 = h.diag()
    learned0 = _learned(d0)
    w = _Window(cell)
    h.relay.inject(*bad_encoder_plan())
    r.check("all bad inputs sent", h.run_until(lambda: h.relay.idle, 60.0))
    h.run_for(0.2)
    d1 = h.diag()
    bad = w.bad_delta()
    r.bad_inputs = sum(bad.values())
    natural = w.relay_delta("natural_duplicates")
    seen = int(dval(d1, "rejected_inputs") - dval(d0, "rejected_inputs"))
    nophase = int(dval(d1, "samples_without_phase") - dval(d0, "samples_without_phase"))
    # (the simulator's own re-publications of an unanswered sample are duplicates too)
    r.check("every bad input rejected and counted on /diagnostics", seen == r.bad_inputs + natural,
            f"rejected {seen}, sent {r.bad_inputs} + {natural} re-published")

    def by(reason: str) -> int:
        return int(dval(d1, f"rejected.{reason}", 0) - dval(d0, f"rejected.{reason}", 0))
    for reason in ("y_nan", "y_inf", "y_range"):
        r.check(f"rejected.{reason} = sent", by(reason) == bad.get(reason, 0), f"{by(reason)} vs {bad.get(reason)}")
    r.check("rejected.stamp_duplicate = sent", by("stamp_duplicate") == bad.get("stamp_duplicate", 0) + natural,
            f"{by('stamp_duplicate')}")
    # an out-of-order sample older than the newest phase message has no phase: rejected as theta_nan
    back = by("stamp_backwards") + by("theta_nan")
    r.check("rejected.stamp_backwards (+ without phase) = sent", back == bad.get("stamp_backwards", 0)
            and nophase <= bad.get("stamp_backwards", 0), f"{back} (no phase {nophase})")
    r.check("no fault latched", _state(d1) == "OK" and dval(d1, "faults") == dval(d0, "faults"), f"{_state(d1)}")
    r.check("reported on /diagnostics (WARN: bad inputs rejected)", _level(d1) == WARN_LEVEL
            and "rejected" in (d1 or {}).get("_message", ""), (d1 or {}).get("_message", ""))
    # the iteration that saw the bursts is over after the first metrics; the next two must still track
    rms = _rms_after(h, time.monotonic(), skip=1, take=2)
    # learning pauses for the iteration that lost samples and resumes one boundary later; /diagnostics
    # comes at 1 Hz, so wait for one that is newer than those boundaries
    h.run_until(lambda: _learned(h.diag()) > learned0, 15.0)
    d2 = h.diag()
    _sup_check(cell, r, "learning continued", _learned(d2) > learned0, f"{learned0} -> {_learned(d2)}")
    limit = 2.0 * rms_before + 10.0
    _sup_check(cell, r, C_BURST_LEARNED, len(rms) == 2 and max(rms) <= limit, f"e_rms {[round(x, 1) for x in rms]} nm, "
            f"before {rms_before:.1f}, limit {limit:.1f}")
    r.kept.update(bad_sent=bad, rejected=seen, natural_duplicates=natural, e_rms_before_nm=round(rms_before, 2),
                  e_rms_after_nm=[round(x, 2) for x in rms], learned_before=learned0, learned_after=_learned(d2))
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"{r.bad_inputs} bad samples, {seen} rejected (incl. {natural} re-published), no fault; "
                 f"e_rms {rms_before:.1f} -> {[round(x, 1) for x in rms]} nm")
    return [r.finish()]


PHASE_OUT_OF_RANGE = (("theta", -1.0), ("theta", 7.0), ("theta", 1e9), ("omega", -4 * math.pi), ("omega", 1e6))
PHASE_NONFINITE = (("theta", math.nan), ("theta", math.inf), ("omega", math.nan), ("omega", math.inf))


def _phase_burst(cell: Cell, r: FaultResult, corruptions, run: int, gap: int, check_name: str) -> None:
    h = cell.h
    d0 = h.diag()
    w = _Window(cell)
    msgs0 = h.relay.bad_spindle_msgs
    plan = []
    for fld, value in corruptions:
        plan += [Action(fld, run, value), Action("pass", gap)]
    h.relay.inject_spindle(*plan)
    h.run_until(lambda: h.relay.idle or not cell.ctl.alive(), 60.0)
    h.run_for(0.3)
    bad = w.bad_delta()
    r.bad_inputs += sum(bad.values())
    msgs = h.relay.bad_spindle_msgs - msgs0
    r.kept[f"{check_name}: corrupt messages"] = msgs
    if not cell.ctl.alive():
        r.check(C_PHASE_NONFINITE, False, f"controller exited with {cell.ctl.returncode()}: "
                f"{_tail(cell.ctl.log(), 160)}")
        return
    d1 = h.diag()
    seen = int(dval(d1, "rejected_inputs") - dval(d0, "rejected_inputs"))
    expected = sum(bad.values()) + w.relay_delta("natural_duplicates")
    tol = 2 * len(corruptions)          # at the edges of a run, arrival order decides which message a sample uses
    r.kept[f"{check_name}: rejected / bad samples"] = f"{seen} / {expected}"
    r.check(check_name, abs(seen - expected) <= tol, f"rejected {seen} of {expected} bad samples "
            f"({msgs} messages)")
    r.check("no fault latched", _state(d1) == "OK", f"{_state(d1)}")


def fault_corrupt_spindle(cell: Cell, run: int = 3, gap: int = 60) -> list[FaultResult]:
    """Spindle phase messages with out-of-range, then non-finite theta / omega: every affected sample rejected."""
    out = []
    r = FaultResult("corrupt spindle phase: theta < 0, > 2 pi, huge; omega < 0, huge")
    t0 = time.monotonic()
    w = _Window(cell)
    _phase_burst(cell, r, PHASE_OUT_OF_RANGE, run, gap, C_PHASE_RANGE)
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"{r.kept.get(C_PHASE_RANGE + ': rejected / bad samples', '?')} bad samples rejected"
    out.append(r.finish())
    r = FaultResult("corrupt spindle phase: theta / omega NaN, Inf")
    t0 = time.monotonic()
    if not cell.ctl.alive():
        cell.restart_controller()
    w = _Window(cell)
    _phase_burst(cell, r, PHASE_NONFINITE, run, gap, "every sample of a NaN/Inf phase message rejected")
    r.check(C_PHASE_NONFINITE, cell.ctl.alive(), r.notes.get(C_PHASE_NONFINITE, ""))
    w.output_checks(r, ("simulator",))        # the controller's survival is the check above
    r.seconds = time.monotonic() - t0
    r.details = ("controller died" if not cell.ctl.alive()
                 else f"{r.kept.get('every sample of a NaN/Inf phase message rejected: rejected / bad samples')} "
                      "bad samples rejected")
    out.append(r.finish())
    return out


def fault_stalled_supervisor(cell: Cell, stall_s: float = 2.0, min_boundaries: int = 2) -> list[FaultResult]:
    """SIGSTOP the supervisor (>= stall_s and >= min_boundaries spindle indexes), then SIGCONT."""
    h = cell.h
    r = FaultResult(f"stalled supervisor (SIGSTOP >= {stall_s:.0f} s and {min_boundaries} indexes, SIGCONT)")
    t0 = time.monotonic()
    sup = cell["supervisor"]
    rev_s = h.rev_s
    n_m = len(h.mon.metrics)
    h.run_until(lambda: len(h.mon.metrics) > n_m, h.revs(1))     # just after an index (and its announcement)
    w = _Window(cell)
    n_out0 = len(h.mon.u)
    sup.signal(signal.SIGSTOP)
    t_stop = time.monotonic()
    learned0 = _learned(h.diag())             # fresh: includes the index just passed
    rev0 = h.relay.revolutions
    h.run_until(lambda: time.monotonic() - t_stop >= stall_s and h.relay.revolutions >= rev0 + min_boundaries,
                stall_s + h.revs(min_boundaries))
    d1 = h.diag()
    learned_stall = _learned(d1)
    revs = h.relay.revolutions - rev0
    sup.signal(signal.SIGCONT)
    t_cont = time.monotonic()
    r.check("controller kept controlling during the stall", len(h.mon.u) - n_out0 > 1000,
            f"{len(h.mon.u) - n_out0} outputs")
    # the announcement made before the stall arms one more boundary
    r.check(C_NO_ANNOUNCE, learned_stall - learned0 <= 1, f"learned {learned0} -> {learned_stall} in {revs} indexes")
    h.run_until(lambda: len(h.metrics_after(t_cont)) >= 1 and _learned(h.last_diag()) > learned_stall,
                2.5 * rev_s * 1.5 + 4.0)
    d2 = h.last_diag()
    r.check(C_SUP_RECOVERS, len(h.metrics_after(t_cont)) >= 1 and _learned(d2) > learned_stall,
            f"{len(h.metrics_after(t_cont))} metrics after SIGCONT, learned {learned_stall} -> {_learned(d2)}")
    r.check("no fault latched", _state(d2) == "OK", f"{_state(d2)}")
    r.kept.update(stalled_s=round(t_cont - t_stop, 2), indexes_while_stalled=revs, learned_before=learned0,
                  learned_during_stall=learned_stall, learned_after=_learned(d2))
    w.output_checks(r, ("controller", "simulator", "supervisor"))
    r.seconds = time.monotonic() - t0
    r.details = (f"stopped {t_cont - t_stop:.1f} s ({revs} indexes): learned {learned0} -> {learned_stall} "
                 f"(stalled) -> {_learned(d2)} (after SIGCONT)")
    return [r.finish()]


def fault_killed_supervisor(cell: Cell, down_boundaries: int = 2) -> list[FaultResult]:
    """SIGKILL the supervisor, run without it, restart it: learning stops, then resumes."""
    h = cell.h
    r = FaultResult("killed supervisor (SIGKILL, restart)")
    t0 = time.monotonic()
    sup = cell["supervisor"]
    n_m = len(h.mon.metrics)
    h.run_until(lambda: len(h.mon.metrics) > n_m, h.revs(1))     # just after an index (and its announcement)
    w = _Window(cell)
    n_out0 = len(h.mon.u)
    code = sup.kill9()
    learned0 = _learned(h.diag())             # fresh: includes the index just passed
    r.check("supervisor killed", code == -signal.SIGKILL, f"exit {code}")
    h.wait_revolutions(down_boundaries)
    d1 = h.diag()
    learned_down = _learned(d1)
    r.check("controller kept controlling without the supervisor", len(h.mon.u) - n_out0 > 1000)
    r.check(C_NO_ANNOUNCE, learned_down - learned0 <= 1, f"{learned0} -> {learned_down} without the supervisor")
    t_restart = time.monotonic()
    sup.start()
    # the new supervisor announces iteration 0 at start, then 1, 2 at the next indexes: by its second
    # metrics, the controller must have learned again
    h.run_until(lambda: len(h.metrics_after(t_restart)) >= 2, h.revs(2, margin=8.0))
    h.run_for(0.3)
    d2 = h.diag(timeout=2.0) or h.last_diag()
    r.check("metrics continue after the restart", len(h.metrics_after(t_restart)) >= 1)
    r.check(C_SUP_RESTART, _learned(d2) > learned_down,
            f"learned {learned_down} -> {_learned(d2)} by the new supervisor's 2nd iteration "
            "(it counts from iteration 0 again)")
    r.check("no fault latched", _state(d2) == "OK")
    r.kept.update(learned_before=learned0, learned_without_supervisor=learned_down, learned_after=_learned(d2),
                  metrics_after_restart=len(h.metrics_after(t_restart)))
    w.output_checks(r, ("controller", "simulator", "supervisor"))
    r.seconds = time.monotonic() - t0
    r.details = f"learned {learned0} -> {learned_down} (no supervisor) -> {_learned(d2)} (restarted)"
    return [r.finish()]


# -- managed start ------------------------------------------------------------------------------------------
def _run_controller(env: dict, extra: list[str]) -> subprocess.Popen:
    args = ["--ros-args", "--params-file", scenario_file()] + extra
    return subprocess.Popen([sys.executable, "-m", "fts_control.ros.controller_node"] + args, env=env, cwd=str(ROOT),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def bad_toolpath_file(path: Path, line: int = 12) -> tuple[Path, int]:
    """config/toolpaths/sine20.csv with one broken row; (the file, that row's 1-based line)."""
    lines = (ROOT / "config" / "toolpaths" / "sine20.csv").read_text().splitlines()
    lines[line - 1] = "0.0959931,not-a-number"
    path.write_text("\n".join(lines) + "\n")
    return path, line


MALFORMED_YAML = "/**:\n  ros__parameters:\n    smc:\n      k_n: [1500.0\n    law: ilc_asmc\n"


def start_cases(wd: Path) -> list[tuple[str, list[str], list[str], str]]:
    """(name, extra arguments, words the message must hold, check name)."""
    yaml_file = wd / "malformed.yaml"
    yaml_file.write_text(MALFORMED_YAML)
    csv, line = bad_toolpath_file(wd / "broken_path.csv")
    return [
        ("start: out-of-range parameter (safety.slew_rate := -1)", ["-p", "safety.slew_rate:=-1.0"],
         ["safety.slew_rate", "allowed", "[1, 1e+07]"], "exit code 2, message names the parameter and range"),
        ("start: malformed YAML parameter file", ["--params-file", str(yaml_file)], [str(yaml_file), "line "],
         C_YAML),
        ("start: bad tool-path CSV (reference.kind table)",
         ["-p", "reference.kind:=table", "-p", f"reference.table_file:={csv}"], [str(csv), f"line {line}"],
         "exit code 2, message names the file and line"),
    ]


def fault_managed_start(env: dict | None = None, only: int | None = None) -> list[FaultResult]:
    """Out-of-range parameter, malformed YAML, bad tool-path CSV: refused at configure, exit code 2."""
    env = env if env is not None else isolated_env()
    out = []
    with tempfile.TemporaryDirectory(prefix="fts_start_") as wd:
        cases = start_cases(Path(wd))
        if only is not None:
            cases = [cases[only]]
        t0 = time.monotonic()
        procs = [(name, _run_controller(env, extra), needles, check) for name, extra, needles, check in cases]
        for name, p, needles, check in procs:
            r = FaultResult(name)
            try:
                text, _ = p.communicate(timeout=40)
            except subprocess.TimeoutExpired:
                p.kill()
                text, _ = p.communicate()
            missing = [n for n in needles if n not in text]
            r.check(check, p.returncode == 2 and not missing and "Traceback" not in text,
                    f"exit code {p.returncode}, missing {missing}" + (", traceback" if "Traceback" in text else ""))
            lines = [ln for ln in text.splitlines() if ln.strip()]
            msg = next((ln for ln in reversed(lines) if ln.startswith("controller:")), lines[-1] if lines else "")
            r.kept.update(exit_code=p.returncode, message=msg[:400])
            r.seconds = time.monotonic() - t0
            r.details = f"exit {p.returncode}: {msg[:110]}"
            out.append(r.finish())
    return out


def corrupt_learned_file(path: Path) -> bytes:
    """A learned-signal file of this configuration with one payload byte flipped (checksum mismatch)."""
    data = bytearray(persistence.encode([1e-3 * math.sin(k / 100) for k in range(5000)], 3.0, 7, _fingerprint()))
    data[-100] ^= 0x40
    path.write_bytes(bytes(data))
    return bytes(data)


def mismatched_learned_file(path: Path) -> bytes:
    """A sound file learned under another configuration (law asmc, samples_per_iteration 4000)."""
    from ..core import params as P
    p = P.load("nominal", overrides={"law": "asmc", "samples_per_iteration": 4000})
    data = persistence.encode([0.0] * 4000, 3.0, 5, persistence.fingerprint(p, "sine"))
    path.write_bytes(data)
    return data


def quarantined(path: str | Path) -> list[Path]:
    path = Path(path)
    return sorted(path.parent.glob(path.name + ".rejected-*"))


def check_refused_file(r: FaultResult, path: str | Path, original: bytes, log: str, word: str) -> None:
    """Refused with a clear message, kept aside byte-identical, the original name not holding it any more."""
    q = quarantined(path)
    r.check("refused with a clear message", "learned-signal file refused" in log and word in log, _tail(log, 200))
    r.check("kept aside byte-identical", len(q) == 1 and q[0].read_bytes() == original, f"{[x.name for x in q]}")
    r.check("not overwritten", not Path(path).exists() or Path(path).read_bytes() != original)
    m = re.search(r"learned-signal file refused \(([^)]*)\)", log)
    r.kept.update(kept_as=q[0].name if q else None, message=m.group(1)[:200] if m else None)
    r.details = f"refused ({(m.group(1) if m else '?')[-60:]}), kept as {q[0].name if q else None}"


def fault_mismatched_learned_file(env: dict | None = None) -> list[FaultResult]:
    """A learned-signal file of another configuration at start: refused with a message, kept; starts fresh."""
    env = env if env is not None else isolated_env()
    r = FaultResult("start: learned-signal file of another configuration")
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="fts_learned_") as wd:
        path = Path(wd) / "learned.bin"
        original = mismatched_learned_file(path)
        p = _run_controller(env, ["-p", f"persistence.path:={path}"])
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end and p.poll() is None and not quarantined(path):
            time.sleep(0.1)
        time.sleep(0.3)
        p.send_signal(signal.SIGINT)
        try:
            text, _ = p.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            text, _ = p.communicate()
        check_refused_file(r, path, original, text, "another configuration")
        r.check("starts fresh and runs (exit 0 on SIGINT)", p.returncode == 0, f"exit {p.returncode}")
    r.seconds = time.monotonic() - t0
    return [r.finish()]


# -- the campaign --------------------------------------------------------------------------------------------
@dataclass
class Campaign:
    results: list[FaultResult] = field(default_factory=list)
    seconds: float = 0.0

    def add(self, rs: list[FaultResult], log: Callable[[str], None] | None = None) -> None:
        self.results.extend(rs)
        if log is not None:
            for r in rs:
                log(format_row(r))

    def totals(self) -> dict:
        inj = [r for r in self.results if r.injected]
        lost = [r.iterations_lost for r in self.results if r.iterations_lost is not None]
        return {"faults_injected": len(inj), "faults_survived": sum(r.survived for r in inj),
                "bad_inputs": sum(r.bad_inputs for r in self.results),
                "out_of_range_outputs": sum(r.out_of_range_outputs for r in self.results),
                "iterations_lost": sum(lost) if lost else None,
                "slew_violations": sum(r.slew_violations for r in self.results),
                "not_survived": [r.name for r in inj if not r.survived],
                "seconds": round(self.seconds, 1)}


HEADER = f"{'fault':<64} {'inj':>3} {'surv':>4} {'bad':>5}  detail"


def format_row(r: FaultResult) -> str:
    text = r.details + (("; " if r.details else "") + r.failure_text() if r.failed else "")
    return f"{r.name[:64]:<64} {'yes' if r.injected else 'no':>3} {'yes' if r.survived else 'NO':>4} " \
           f"{r.bad_inputs:>5}  {text}"


def _guard(name: str, fn: Callable[[], list[FaultResult]]) -> list[FaultResult]:
    """Run one fault; an exception of the campaign machinery makes it a fault not survived."""
    t0 = time.monotonic()
    try:
        return fn()
    except Exception as exc:  # noqa: BLE001 - reported; the campaign goes on
        r = FaultResult(name)
        r.check("ran", False, f"campaign error: {type(exc).__name__}: {exc}")
        r.seconds = time.monotonic() - t0
        return [r.finish()]


def run_campaign(quick: bool = False, log: Callable[[str], None] | None = print, env: dict | None = None,
                 controller_module: str = "fts_control.ros.controller_node",
                 supervisor_module: str = "fts_control.ros.supervisor_node") -> Campaign:
    """Every fault of the list: managed start, then two lockstep cells (one with persistence, one on the wall
    clock).  About 2-3 minutes on a 2-core host; ``quick``: a subset on the first cell only."""
    t0 = time.monotonic()
    env = env if env is not None else isolated_env()
    mods = {"controller_module": controller_module, "supervisor_module": supervisor_module}
    c = Campaign()
    if log:
        log(f"# fault campaign: ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']}, localhost only; every command checked "
            f"against [{U_MIN}, {U_MAX}] V and {SLEW_RATE * TS:g} V per sample")
        log(HEADER)
    c.add(_guard("managed start", lambda: fault_managed_start(env)), log)
    c.add(_guard("learned file of another configuration", lambda: fault_mismatched_learned_file(env)), log)

    # cell A: lockstep, sample-time watchdog, persistence; started on a corrupt learned-signal file
    with tempfile.TemporaryDirectory(prefix="fts_campaign_") as wd:
        path = Path(wd) / "learned.bin"
        original = corrupt_learned_file(path)
        cell = Cell(env, namespace=f"fault_a{os.getpid()}", persistence_path=str(path), workdir=wd, **mods)
        r = FaultResult("start: corrupt learned-signal file (checksum)")
        try:
            cell.start()
            warm_up(cell, 2)
            check_refused_file(r, path, original, cell.ctl.log(), "checksum")
            c.results.append(r)                   # logged when the run is over (never overwritten?)
            steps = [
                ("parameter out of range", lambda: fault_parameter_out_of_range(cell)),
                ("killed controller", lambda: fault_killed_controller(cell)),
                ("spindle stop", lambda: fault_spindle_stop(cell)),
                ("bad encoder input", lambda: fault_bad_encoder_input(cell)),
                ("dropped samples", lambda: fault_dropped_samples(cell)),
                ("stalled supervisor", lambda: fault_stalled_supervisor(cell)),
                ("killed supervisor", lambda: fault_killed_supervisor(cell)),
                ("corrupt spindle phase", lambda: fault_corrupt_spindle(cell)),
            ]
            if quick:
                steps = [st for st in steps if st[0] in ("killed controller", "spindle stop", "bad encoder input")]
            for name, fn in steps:
                if not cell.ctl.alive():          # a crash is its fault's result; the next fault needs a controller
                    cell.restart_controller()
                c.add(_guard(name, fn), log)
            q = quarantined(path)
            r.check("the refused file was never overwritten during the run", len(q) == 1
                    and q[0].read_bytes() == original)
        except Exception as exc:  # noqa: BLE001
            r.check("cell ran", False, f"{type(exc).__name__}: {exc}")
            if r not in c.results:
                c.results.append(r)
        finally:
            cell.close()
        r.finish()
        if log:
            log(format_row(r))
    if quick:
        c.seconds = time.monotonic() - t0
        return c

    # cell B: lockstep, wall-clock watchdog (the encoder stream stops)
    # (a 100 ms watchdog: this 2-core host stalls a lockstep round trip for 50 ms now and then)
    cell = Cell(env, namespace=f"fault_b{os.getpid()}", time_base="wall", resend_timeout=0.01,
                watchdog_timeout=0.1, **mods)
    try:
        cell.start()
        warm_up(cell, 2)
        c.add(_guard("samples stop", lambda: fault_samples_stop(cell)), log)
    except Exception as exc:  # noqa: BLE001
        rr = FaultResult("wall-clock cell")
        rr.check("ran", False, f"{type(exc).__name__}: {exc}")
        c.add([rr.finish()], log)
    finally:
        cell.close()
        if log:
            for n in cell.notes:
                log(f"# note (wall-clock cell): {n}")
    c.seconds = time.monotonic() - t0
    return c
