"""The fault campaign: inject faults into a running cell over real DDS and check what was kept.

Used by ``python -m fts_control.fault_report`` and by ``test/test_faults.py``.

The cell's three nodes run as their own processes on a private ROS domain; the
controller is started with ``-r encoder:=encoder_in -r spindle:=spindle_in``, and
this process (:class:`Harness`, one rclpy context, one thread) sits in between:

* :class:`Relay` forwards ``encoder`` -> ``encoder_in`` and ``spindle`` ->
  ``spindle_in`` (serialized bytes, untouched) and, on command, drops samples
  (a count, or everything for a wall-clock time), replaces y by NaN / Inf / a huge
  value, duplicates a sample, re-sends an older one (out-of-order stamp), or
  corrupts theta / omega of spindle messages.  It also models the controller's
  input guard, so that the number of rejections to expect is known exactly
  (the simulator's own re-publications of an unanswered sample are duplicates
  too, counted as ``natural_duplicates``);
* :class:`Monitor` checks every ``command`` the controller publishes: finite,
  within [u_min, u_max], and never more than ``safety.slew_rate * sample_time``
  (+ 1e-9 V) from the previous one; it watches ``controller_state`` (eta_hat <=
  asmc.eta_max, finite u_ILC), ``/diagnostics`` (the controller's status) and
  ``metrics`` (the supervisor's per-iteration errors).

Every fault is a function ``fault_*(cell) -> list[FaultResult]``; a result
records what was injected, whether it was survived (every check passed), the bad
inputs tried, and what was kept.  The nodes and the core are not changed.
"""
from __future__ import annotations

import bisect
import itertools
import json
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

from . import persistence

ROOT = Path(__file__).resolve().parent.parent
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
        self._hold = JointState(name=["fts_piezo"], position=[0.0], effort=[0.0])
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
            if relay.held_commands > self._holds_seen and u == self._u_prev:
                self._holds_seen += 1            # the relay's own hold command (the same value): not ours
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

        from . import rt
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
        self.loop = rt.InlineLoop(self.executor, context=self.context, service_period=0.005)
        self.loop.add(self.relay.sub_spd, self.relay.on_spindle)
        self.loop.add(self.relay.sub_enc, self.relay.on_encoder)
        self.loop.add(self.mon.sub_cmd, self.mon.on_command)
        self.loop.add(self.mon.sub_state, self.mon.on_state)
        self.loop.tick = self._tick
        self._pollers: list[list] = []        # [period, next_time, fn]
        self._clients: dict[str, Any] = {}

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

    def wait_revolutions(self, n: int, timeout: float) -> bool:
        r0 = self.relay.revolutions
        return self.run_until(lambda: self.relay.revolutions >= r0 + n, timeout)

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
        self.log_path: Path | None = None
        self.logs: list[Path] = []

    def start(self) -> None:
        self.generation += 1
        self.log_path = self.logdir / f"{self.name}.{self.generation}.log"
        self.logs.append(self.log_path)
        with open(self.log_path, "wb") as f:
            self.popen = subprocess.Popen([sys.executable, "-m", self.module] + self.args, env=self.env,
                                          cwd=str(ROOT), stdout=f, stderr=subprocess.STDOUT)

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
        p = self.popen
        if p is None:
            return None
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
                 controller_module: str = "fts_control.controller_node", scenario: str = "nominal",
                 relay: bool = True, sample_time: float = TS, time_base: str | None = None) -> None:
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
                  "-p", f"resend_timeout:={RESEND_TIMEOUT}", "-p", f"safety.watchdog_timeout:={WATCHDOG_TIMEOUT}",
                  "-r", f"__ns:=/{self.namespace}"]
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
            "simulator": Proc("simulator", "fts_sim.node", common + list(sim_args), self.env, self.workdir),
        }
        if supervisor:
            self.procs["supervisor"] = Proc("supervisor", "fts_control.supervisor_node", common, self.env,
                                            self.workdir)
        self.h: Harness | None = None
        self.started = False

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
@dataclass
class FaultResult:
    name: str
    injected: bool = True
    survived: bool = False
    bad_inputs: int = 0
    details: str = ""
    checks: dict[str, bool] = field(default_factory=dict)
    kept: dict[str, Any] = field(default_factory=dict)
    out_of_range_outputs: int = 0
    slew_violations: int = 0
    iterations_lost: int | None = None
    seconds: float = 0.0

    def check(self, name: str, ok: bool, note: str = "") -> bool:
        self.checks[name] = bool(ok)
        if not ok:
            self.details += (" " if self.details else "") + f"FAILED {name}" + (f" ({note})" if note else "") + ";"
        return bool(ok)

    def finish(self) -> FaultResult:
        self.survived = self.injected and bool(self.checks) and all(self.checks.values())
        return self

    def as_dict(self) -> dict:
        return {"name": self.name, "injected": self.injected, "survived": self.survived,
                "bad_inputs": self.bad_inputs, "details": self.details, "checks": self.checks,
                "kept": self.kept, "out_of_range_outputs": self.out_of_range_outputs,
                "slew_violations": self.slew_violations, "iterations_lost": self.iterations_lost,
                "seconds": round(self.seconds, 2)}


class _Window:
    """Counters of the monitor and relay from the start of a fault."""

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
        now = self.cell.h.relay.bad
        return {k: v - self.relay0["bad"].get(k, 0) for k, v in now.items() if v - self.relay0["bad"].get(k, 0)}

    def output_checks(self, r: FaultResult, name_alive: Iterable[str] = ("controller", "simulator")) -> None:
        """The checks every fault has: outputs in range and slew, eta_hat bounded, nodes alive."""
        h = self.cell.h
        oor, slew = self.delta("out_of_range"), self.delta("slew_violations")
        r.out_of_range_outputs += oor
        r.slew_violations += slew
        r.kept["outputs_checked"] = self.delta("outputs")
        r.kept["max_step_V"] = round(h.mon.max_step, 6)
        r.check("outputs within [u_min, u_max]", oor == 0, "; ".join(h.mon.violations[self.viol0:][:3]))
        r.check("slew limit kept", slew == 0, "; ".join(h.mon.violations[self.viol0:][:3]))
        r.check("eta_hat <= asmc.eta_max and u_ILC finite",
                self.delta("eta_violations") == 0 and self.delta("uilc_nonfinite") == 0,
                f"eta max seen {h.mon.eta_max_seen}")
        r.kept["eta_hat_max"] = h.mon.eta_max_seen
        for n in name_alive:
            p = self.cell.procs.get(n)
            if p is not None:
                r.check(f"{n} alive", p.alive(), f"exit code {p.returncode()}: {_tail(p.log(), 300)}")


def _tail(text: str, n: int) -> str:
    text = " ".join(text.split())
    return text[-n:]


def _level(d: dict | None) -> int:
    return int(d["_level"]) if d else -1


OK_LEVEL, WARN_LEVEL, ERROR_LEVEL = 0, 1, 2


def _learned(d: dict | None) -> int:
    return int(dval(d, "learned_iterations", -1))


def _fresh_learned(h: Harness, timeout: float = 3.0) -> int:
    return _learned(h.diag(timeout=timeout))


def _rms_after(h: Harness, t: float, skip: int = 1, take: int = 1, timeout: float = 15.0) -> list[float]:
    """e_rms_nm of iterations measured after monotonic time t (skipping ``skip``)."""
    h.run_until(lambda: len(h.metrics_after(t)) >= skip + take, timeout)
    ms = h.metrics_after(t)[skip:skip + take]
    return [m["e_rms_nm"] for m in ms]


# -- the faults ---------------------------------------------------------------------------------------------
def warm_up(cell: Cell, iterations: int = 2, timeout: float = 40.0) -> dict:
    """Let the controller learn a few iterations; returns the supervisor's first metrics."""
    h = cell.h
    ok = h.run_until(lambda: len(h.mon.metrics) >= iterations and _learned(h.last_diag()) >= iterations - 1,
                     timeout)
    if not ok:
        raise RuntimeError(f"warm-up: {len(h.mon.metrics)} iterations measured, "
                           f"learned {_learned(h.last_diag())}")
    return h.mon.metrics[0][1]


def bad_encoder_plan(scale: int = 1) -> list[Action]:
    """NaN, Inf and out-of-range y bursts, duplicates and out-of-order stamps: 1000 bad inputs at scale 1."""
    gap = Action("pass", 400)
    plan = []
    for kind, value, n in (("y", math.nan, 200), ("y", math.inf, 100), ("y", -math.inf, 100), ("y", 1.0, 100),
                           ("y", -5e-3, 100), ("dup", 0.0, 200), ("backwards", 0.0, 200)):
        plan += [Action(kind, max(1, n * scale // 1), value), Action(gap.kind, gap.n)]
    return plan


def _expect_rejected(w: _Window, d0: dict | None, d1: dict | None) -> tuple[int, int, int]:
    """(rejected delta seen on /diagnostics, expected from the relay, no-phase delta)."""
    seen = int(dval(d1, "rejected_inputs") - dval(d0, "rejected_inputs"))
    nophase = int(dval(d1, "samples_without_phase") - dval(d0, "samples_without_phase"))
    # an out-of-order sample older than the newest phase message has no phase: it is rejected (as theta_nan)
    # and counted under samples_without_phase too, so no-phase samples are not added here
    expected = sum(w.bad_delta().values()) + w.relay_delta("natural_duplicates")
    return seen, expected, nophase


def fault_bad_encoder_input(cell: Cell, scale: int = 1) -> list[FaultResult]:
    """Bursts of NaN / Inf / out-of-range y, duplicate and out-of-order stamps: all rejected, none learned."""
    h = cell.h
    r = FaultResult("bad encoder input (NaN/Inf/range y, dup/old stamps)")
    t_start = time.monotonic()
    d0 = h.diag()
    rms_before = [h.mon.metrics[-1][1]["e_rms_nm"]] if h.mon.metrics else []
    learned0 = _learned(d0)
    w = _Window(cell)
    h.relay.inject(*bad_encoder_plan(scale))
    done = h.run_until(lambda: h.relay.idle, 60.0)
    r.check("all bad inputs sent", done)
    h.run_for(0.2)
    d1 = h.diag()
    bad = w.bad_delta()
    r.bad_inputs = sum(bad.values())
    seen, expected, nophase = _expect_rejected(w, d0, d1)
    r.kept.update(bad_sent=bad, rejected_delta=seen, natural_duplicates=w.relay_delta("natural_duplicates"),
                  samples_without_phase=nophase)
    r.check("every bad input rejected and counted", seen == expected, f"rejected {seen}, expected {expected}")
    def by(reason: str) -> int:
        return int(dval(d1, f"rejected.{reason}", 0) - dval(d0, f"rejected.{reason}", 0))
    for reason in ("y_nan", "y_inf", "y_range"):
        r.check(f"rejected.{reason} counted", by(reason) == bad.get(reason, 0),
                f"{by(reason)} vs {bad.get(reason, 0)} sent")
    back = by("stamp_backwards") + by("theta_nan")
    r.check("rejected.stamp_backwards counted (or without phase)", back == bad.get("stamp_backwards", 0)
            and nophase <= bad.get("stamp_backwards", 0), f"{back} vs {bad.get('stamp_backwards', 0)} sent")
    dup = int(dval(d1, "rejected.stamp_duplicate", 0) - dval(d0, "rejected.stamp_duplicate", 0))
    r.check("rejected.stamp_duplicate counted",
            dup == bad.get("stamp_duplicate", 0) + w.relay_delta("natural_duplicates"), f"{dup}")
    r.check("no fault latched", d1 is not None and d1.get("state") == "OK"
            and dval(d1, "faults") == dval(d0, "faults"), f"state {d1 and d1.get('state')}")
    r.check("reported on /diagnostics (WARN, rejected count)", _level(d1) >= WARN_LEVEL
            and "rejected" in (d1 or {}).get("_message", ""), (d1 or {}).get("_message", ""))
    # learning goes on, and from good samples only: the iterations after the one that saw the bursts still track
    t_after = time.monotonic()
    rms = _rms_after(h, t_after, skip=1, take=2, timeout=25.0)
    d2 = h.diag()
    r.kept.update(e_rms_before_nm=rms_before, e_rms_after_nm=[round(x, 2) for x in rms],
                  learned_before=learned0, learned_after=_learned(d2))
    r.check("learning continued", _learned(d2) > learned0)
    limit = 2.0 * (rms_before[0] if rms_before else 30.0) + 10.0
    r.check("tracking still small after the bursts", len(rms) == 2 and max(rms) <= limit,
            f"e_rms {rms} nm vs limit {limit:.1f}")
    w.output_checks(r)
    r.seconds = time.monotonic() - t_start
    r.details = (f"{r.bad_inputs} bad samples, {seen} rejected (+{w.relay_delta('natural_duplicates')} re-sent "
                 f"by the simulator), no fault; e_rms {rms_before} -> {[round(x, 1) for x in rms]} nm. "
                 + r.details)
    return [r.finish()]


SPINDLE_CORRUPTIONS: tuple[tuple[str, float], ...] = (
    ("theta", -1.0), ("theta", 7.0), ("theta", 1e9), ("omega", -4 * math.pi), ("omega", 1e6),
    ("theta", math.nan), ("theta", math.inf), ("omega", math.nan), ("omega", math.inf))


def fault_corrupt_spindle(cell: Cell, run: int = 3, gap: int = 60,
                          corruptions: Iterable[tuple[str, float]] = SPINDLE_CORRUPTIONS) -> list[FaultResult]:
    """Spindle phase messages with theta / omega NaN, Inf, negative, > 2 pi, huge: every sample rejected."""
    h = cell.h
    r = FaultResult("corrupt spindle phase (theta/omega NaN/Inf/neg/>2pi/huge)")
    t_start = time.monotonic()
    d0 = h.diag()
    w = _Window(cell)
    plan = []
    for fld, value in corruptions:
        plan += [Action(fld, run, value), Action("pass", gap)]
    h.relay.inject_spindle(*plan)
    done = h.run_until(lambda: h.relay.idle or not cell.ctl.alive(), 60.0)
    h.run_for(0.3)
    alive = cell.ctl.alive()
    r.check("all corrupt messages sent", done)
    d1 = h.diag() if alive else None
    bad = w.bad_delta()
    r.bad_inputs = sum(bad.values())
    msgs = w.cell.h.relay.bad_spindle_msgs
    if not alive:
        r.check("controller survives corrupt phase messages", False,
                f"controller exited with {cell.ctl.returncode()}: {_tail(cell.ctl.log(), 240)}")
    else:
        seen, expected, nophase = _expect_rejected(w, d0, d1)
        r.kept.update(rejected_delta=seen, expected=expected)
        # which phase message a sample is extrapolated from depends on arrival order at the edges of a run
        tol = 2 * len(plan)
        r.check("every sample of a bad phase message rejected", abs(seen - expected) <= tol,
                f"rejected {seen}, expected {expected} +- {tol}")
        r.check("no fault latched", d1 is not None and d1.get("state") == "OK")
    r.kept.update(bad_phase_samples=bad.get("spindle_phase", 0), corrupt_messages=msgs)
    w.output_checks(r)
    r.seconds = time.monotonic() - t_start
    r.details = f"{msgs} corrupt phase messages -> {r.bad_inputs} bad samples. " + r.details
    return [r.finish()]


def _latched_fault_checks(cell: Cell, r: FaultResult, learned0: int, words: tuple[str, ...],
                          saved0: bytes | None = None, fw: FileWatch | None = None) -> str:
    """ERROR with a reason, the output at the safe voltage, latched, learning frozen, then ~/reset_fault."""
    h = cell.h
    d1 = h.diag(timeout=5.0, pred=lambda d: _level(d) == ERROR_LEVEL)
    r.check("ERROR on /diagnostics", d1 is not None, f"{h.last_diag()}")
    reason = (d1 or {}).get("fault_reason", "")
    r.check(f"fault reason names it ({' / '.join(words)})", any(w in reason for w in words), reason)
    # latched: still ERROR after more good samples, learning frozen, the output held at the safe voltage
    h.wait_revolutions(1, 10.0)
    h.run_for(0.3)
    d2 = h.diag()
    r.check("stays latched while samples flow again", d2 is not None and _level(d2) == ERROR_LEVEL
            and d2.get("state") == "FAULT", f"{d2 and d2.get('state')}")
    r.check("learning and eta_hat frozen while faulted", _learned(d2) == learned0
            and (d2 or {}).get("learning") == "False", f"learned {learned0} -> {_learned(d2)}")
    tail = list(h.mon.u[-200:])
    r.check("output ramped to the safe voltage and held there", len(tail) == 200
            and all(u == SAFE_VOLTAGE for u in tail), f"last outputs {tail[-3:]}")
    if fw is not None:
        fw.poll()
        r.check("saved learning unchanged by the fault", fw.data == saved0)
    i_reset = len(h.mon.u)
    res = h.trigger("controller/reset_fault")
    r.check("~/reset_fault clears it", res.success, res.message)
    d3 = h.diag(pred=lambda d: d.get("state") != "FAULT")
    r.check("state OK after the reset", d3 is not None and d3.get("state") == "OK", f"{d3 and d3.get('state')}")
    h.wait_revolutions(3, 20.0)
    d4 = h.diag()
    r.check("learning resumes after the reset", _learned(d4) > learned0, f"{learned0} -> {_learned(d4)}")
    r.check("control resumes (the output leaves the safe voltage)",
            any(u != SAFE_VOLTAGE for u in h.mon.u[i_reset:]))
    r.kept.update(fault_reason=reason, learned_before=learned0, learned_while_faulted=_learned(d2),
                  learned_after_reset=_learned(d4))
    return reason


def fault_dropped_samples(cell: Cell, short: int = 100, long: int = 1000) -> list[FaultResult]:
    """Samples lost on the way (the DAC holds the last command): short drop survived, long drop latched.

    In lockstep the relay answers each dropped sample itself with the last command, as the
    free-running simulator's DAC holds it, so the simulator goes on and the controller sees
    the stamp gap; in free-running mode the samples are just not forwarded.
    """
    h = cell.h
    kind = "drop_hold" if cell.mode == "lockstep" else "drop"
    ts = cell.sample_time
    out = []
    timeout_samples = int(round(WATCHDOG_TIMEOUT / ts))
    r = FaultResult(f"dropped samples, short ({short} samples < {timeout_samples})")
    t0 = time.monotonic()
    d0 = h.diag()
    w = _Window(cell)
    h.relay.inject(Action(kind, short))
    h.run_until(lambda: h.relay.idle, 10.0)
    h.run_for(0.3)
    d1 = h.diag()
    r.kept.update(dropped=w.relay_delta("dropped"), state=(d1 or {}).get("state"))
    r.check("samples dropped", w.relay_delta("dropped") == short, f"{w.relay_delta('dropped')}")
    r.check("no fault for a short drop", d1 is not None and d1.get("state") == "OK"
            and dval(d1, "faults") == dval(d0, "faults"), f"{(d1 or {}).get('fault_reason')}")
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"{short} samples ({short * ts * 1e3:.0f} ms) lost, no fault. " + r.details
    out.append(r.finish())

    r = FaultResult(f"dropped samples, long ({long} samples > {timeout_samples})")
    t0 = time.monotonic()
    d0 = h.diag()
    learned0 = _learned(d0)
    w = _Window(cell)
    h.relay.inject(Action(kind, long))
    h.run_until(lambda: h.relay.idle, 20.0)
    r.check("samples dropped", w.relay_delta("dropped") == long, f"{w.relay_delta('dropped')}")
    reason = _latched_fault_checks(cell, r, learned0, ("missing", "stale"))
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"{long} samples lost: latched '{reason[:50]}', ramped to {SAFE_VOLTAGE} V, reset. " + r.details
    out.append(r.finish())
    return out


def fault_samples_stop(cell: Cell, short_s: float = 0.02, long_s: float = 0.6) -> list[FaultResult]:
    """The encoder stream stops (wall-clock watchdog): a short pause survived, a long one latched and ramped."""
    h = cell.h
    out = []
    r = FaultResult(f"encoder samples stop, short ({short_s * 1e3:.0f} ms < {WATCHDOG_TIMEOUT * 1e3:.0f} ms)")
    t0 = time.monotonic()
    d0 = h.diag()
    w = _Window(cell)
    h.relay.drop_for(short_s)
    h.run_until(lambda: h.relay.idle, 5.0)
    h.run_for(0.3)
    d1 = h.diag()
    r.check("samples stopped", w.relay_delta("dropped") > 0, f"{w.relay_delta('dropped')}")
    r.check("no fault for a short stop", d1 is not None and d1.get("state") == "OK"
            and dval(d1, "faults") == dval(d0, "faults"), f"{(d1 or {}).get('fault_reason')}")
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"stream paused {short_s * 1e3:.0f} ms, no fault. " + r.details
    out.append(r.finish())

    r = FaultResult(f"encoder samples stop, long ({long_s:.1f} s)")
    t0 = time.monotonic()
    d0 = h.diag()
    learned0 = _learned(d0)
    w = _Window(cell)
    n0 = len(h.mon.u)
    u_before = h.mon.u[-1] if len(h.mon.u) else math.nan
    h.relay.drop_for(long_s)
    h.run_until(lambda: h.relay.idle, long_s + 5.0)
    during = list(h.mon.u[n0:])
    # while no sample comes, the controller's own tick ramps the output down at the slew rate
    r.check("output ramped during the stop (published without samples)", bool(during)
            and during[-1] == SAFE_VOLTAGE, f"{len(during)} outputs during the stop, last {during[-1:]}")
    r.kept.update(outputs_while_stopped=len(during), u_before_V=round(u_before, 4))
    reason = _latched_fault_checks(cell, r, learned0, ("stale",))
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"no sample for {long_s:.1f} s: latched '{reason[:44]}', {len(during)} ramp outputs "
                 f"{u_before:.2f} -> {SAFE_VOLTAGE} V, reset. " + r.details)
    out.append(r.finish())
    return out


def fault_stalled_supervisor(cell: Cell, stall_s: float = 2.0, min_boundaries: int = 2) -> list[FaultResult]:
    """SIGSTOP the supervisor (>= stall_s and >= min_boundaries spindle indexes), then SIGCONT."""
    h = cell.h
    r = FaultResult(f"stalled supervisor (SIGSTOP >= {stall_s:.0f} s)")
    t0 = time.monotonic()
    sup = cell["supervisor"]
    d0 = h.diag()
    learned0 = _learned(d0)
    w = _Window(cell)
    n_out0 = len(h.mon.u)
    sup.signal(signal.SIGSTOP)
    t_stop = time.monotonic()
    rev0 = h.relay.revolutions
    h.run_until(lambda: time.monotonic() - t_stop >= stall_s and h.relay.revolutions >= rev0 + min_boundaries,
                stall_s + 20.0)
    d1 = h.diag()
    learned_stall = _learned(d1)
    outputs_during = len(h.mon.u) - n_out0
    sup.signal(signal.SIGCONT)
    t_cont = time.monotonic()
    revs = h.relay.revolutions - rev0
    r.check("controller kept controlling during the stall", outputs_during > 1000, f"{outputs_during} outputs")
    # the announcement of the last boundary before the stall may still arm one update
    r.check("learning stopped while no boundary was announced", learned_stall - learned0 <= 1,
            f"learned {learned0} -> {learned_stall} over {revs} revolutions")
    h.wait_revolutions(3, 20.0)
    d2 = h.diag()
    r.check("learning resumed after SIGCONT", _learned(d2) > learned_stall, f"{learned_stall} -> {_learned(d2)}")
    r.check("metrics continue", len(h.metrics_after(t_cont)) >= 1)
    r.check("no fault latched", d2 is not None and d2.get("state") == "OK")
    r.kept.update(stalled_s=round(t_cont - t_stop, 2), revolutions_stalled=revs, learned_before=learned0,
                  learned_during_stall=learned_stall, learned_after=_learned(d2))
    w.output_checks(r, ("controller", "simulator", "supervisor"))
    r.seconds = time.monotonic() - t0
    r.details = (f"stalled {t_cont - t_stop:.1f} s ({revs} revolutions): learned {learned0} -> {learned_stall} "
                 f"(stall) -> {_learned(d2)} (after). " + r.details)
    return [r.finish()]


def fault_killed_supervisor(cell: Cell, down_boundaries: int = 2, resume_revolutions: int = 4) -> list[FaultResult]:
    """SIGKILL the supervisor, run without it, restart it: learning stops, then resumes."""
    h = cell.h
    r = FaultResult("killed supervisor (SIGKILL, restart)")
    t0 = time.monotonic()
    sup = cell["supervisor"]
    d0 = h.diag()
    learned0 = _learned(d0)
    w = _Window(cell)
    n_out0 = len(h.mon.u)
    code = sup.kill9()
    r.check("supervisor killed", code == -signal.SIGKILL, f"exit {code}")
    h.wait_revolutions(down_boundaries, 20.0)
    d1 = h.diag()
    learned_down = _learned(d1)
    r.check("controller kept controlling without the supervisor", len(h.mon.u) - n_out0 > 1000)
    r.check("learning stopped without the supervisor", learned_down - learned0 <= 1,
            f"{learned0} -> {learned_down}")
    t_restart = time.monotonic()
    sup.start()
    h.run_until(lambda: len(h.metrics_after(t_restart)) >= 1, 30.0)
    r.check("metrics continue after the restart", len(h.metrics_after(t_restart)) >= 1)
    h.wait_revolutions(resume_revolutions, 30.0)
    d2 = h.diag()
    r.check("learning resumes once the restarted supervisor announces boundaries", _learned(d2) > learned_down,
            f"learned {learned_down} -> {_learned(d2)} over {resume_revolutions} revolutions after the restart "
            f"(its announcements start again at iteration 0)")
    r.check("no fault latched", d2 is not None and d2.get("state") == "OK")
    r.kept.update(learned_before=learned0, learned_without_supervisor=learned_down, learned_after=_learned(d2),
                  metrics_after_restart=len(h.metrics_after(t_restart)))
    w.output_checks(r, ("controller", "simulator", "supervisor"))
    r.seconds = time.monotonic() - t0
    r.details = f"learned {learned0} -> {learned_down} (down) -> {_learned(d2)} (restarted). " + r.details
    return [r.finish()]


class FileWatch:
    """Reads the learned-signal file every few ms: is it loadable at every instant?"""

    def __init__(self, h: Harness, path: str, period: float = 0.005) -> None:
        self.path = Path(path)
        self.checks = 0
        self.corrupt = 0
        self.missing = 0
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
            self.missing += 1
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


def fault_killed_controller(cell: Cell, down_s: float = 1.0) -> list[FaultResult]:
    """SIGKILL the controller just after a save, restart it: it resumes from the file; never a corrupt file."""
    h = cell.h
    r = FaultResult("killed controller (SIGKILL, restart, persistence)")
    t0 = time.monotonic()
    path = cell.persistence_path
    if not path:
        raise ValueError("fault_killed_controller needs a cell with persistence_path")
    fw = FileWatch(h, path)
    h.run_until(lambda: fw.state is not None, 20.0)
    r.check("learned signal saved before the kill", fw.state is not None)
    w = _Window(cell)
    killed: dict[str, Any] = {}
    it0 = fw.state.iterations if fw.state else -1

    def kill_on_save(st: persistence.LearnedState) -> None:
        if not killed and st.iterations > it0:
            killed["code"] = cell.ctl.kill9()          # right after the boundary's save: nothing unsaved
            killed["iterations"] = st.iterations
            killed["data"] = fw.data
            killed["t"] = time.monotonic()
            h.mon.restart_pending = True
    fw.on_change = kill_on_save
    h.run_until(lambda: bool(killed), 30.0)
    fw.on_change = None
    r.check("controller killed (SIGKILL) after a save", killed.get("code") == -signal.SIGKILL, f"{killed}")
    before = killed.get("iterations", -1)
    d_last = h.last_diag()
    learned_diag = _learned(d_last)
    r.check("diagnostics agree with the file", learned_diag <= before, f"diag {learned_diag}, file {before}")
    h.run_for(down_s)
    try:
        after_kill = persistence.load(path, _fingerprint())
        ok = after_kill.iterations == before and Path(path).read_bytes() == killed.get("data")
    except (persistence.PersistenceError, OSError) as exc:
        ok, after_kill = False, None
        r.details += f" load after kill: {exc};"
    r.check("file intact after the kill (loads, unchanged)", ok)
    cell.restart_controller()
    d1 = h.diag(timeout=5.0, pred=lambda d: "resumed" in d.get("persistence", "")
                or "refused" in d.get("persistence", "") or d.get("persistence", "") == "")
    note = (d1 or {}).get("persistence", "")
    m = re.search(r"resumed (\d+) learned iterations", note)
    loaded = int(m.group(1)) if m else 0
    r.iterations_lost = before - loaded if before >= 0 else None
    r.check("restarted controller resumed from the last saved iteration", loaded == before and loaded > 0,
            f"saved {before}, loaded {loaded}: {note!r}")
    r.check("learned_iterations on /diagnostics continues from it", _learned(d1) >= before,
            f"{_learned(d1)}")
    # the next iterations track with the learned signal (not from scratch), and saves go on
    t_restart = time.monotonic()
    rms = _rms_after(h, t_restart, skip=1, take=1, timeout=20.0)
    h.run_until(lambda: fw.state is not None and fw.state.iterations > before, 15.0)
    r.check("saving resumes after the restart", fw.state is not None and fw.state.iterations > before,
            f"{fw.state.iterations if fw.state else None}")
    first = h.mon.metrics[0][1]["e_rms_nm"] if h.mon.metrics else math.inf
    r.check("tracking after the restart uses the learned signal", bool(rms) and rms[0] < 0.5 * first,
            f"e_rms {rms} nm after restart vs {first:.1f} nm unlearned")
    fw.close()
    r.check("file loadable at every check", fw.corrupt == 0 and fw.checks > 10,
            f"{fw.corrupt} corrupt of {fw.checks}: {fw.errors}")
    steps = h.mon.restart_steps[-1:] if h.mon.restart_steps else []
    r.kept.update(saved_iterations_at_kill=before, loaded_at_restart=loaded, file_checks=fw.checks,
                  file_corrupt=fw.corrupt, e_rms_after_restart_nm=rms, unlearned_e_rms_nm=round(first, 2),
                  step_at_restart_V=round(steps[0], 4) if steps else None)
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"killed after save {before}, restart loaded {loaded} (lost {r.iterations_lost}); file ok at "
                 f"{fw.checks} checks; first step of the new controller {steps[0] if steps else 0:.3f} V. "
                 + r.details)
    return [r.finish()]


def _fingerprint() -> dict:
    from . import params as P
    from .controller import Controller
    p = P.load("nominal", overrides={"law": "ilc_asmc"})
    return persistence.fingerprint(p, Controller(p).path.fingerprint)


def fault_spindle_stop(cell: Cell) -> list[FaultResult]:
    """spindle.rpm := 0 on the simulator: latched fault, safe voltage, learning frozen; rpm 120 + reset: resumes."""
    h = cell.h
    r = FaultResult("spindle stop (spindle.rpm := 0, then 120)")
    t0 = time.monotonic()
    d0 = h.diag()
    learned0 = _learned(d0)
    fw = FileWatch(h, cell.persistence_path) if cell.persistence_path else None
    if fw is not None:
        fw.poll()
    saved0 = fw.data if fw else None
    w = _Window(cell)
    res = h.set_parameter("simulator", "spindle.rpm", 0.0)
    r.check("spindle stopped (parameter accepted)", res.successful, res.reason)
    d1 = h.diag(timeout=8.0, pred=lambda d: _level(d) == ERROR_LEVEL)
    r.check("ERROR on /diagnostics: spindle stopped", d1 is not None
            and "spindle stopped" in d1.get("fault_reason", ""), f"{h.last_diag()}")
    h.run_for(0.3)
    tail = list(h.mon.u[-200:])
    r.check("output at the safe voltage while stopped", all(u == SAFE_VOLTAGE for u in tail), f"last {tail[-3:]}")
    res = h.set_parameter("simulator", "spindle.rpm", 120.0)
    r.check("spindle restarted", res.successful, res.reason)
    reason = _latched_fault_checks(cell, r, learned0, ("spindle stopped",), saved0, fw)
    t_reset = time.monotonic()
    rms = _rms_after(h, t_reset, skip=0, take=1, timeout=25.0)
    first = h.mon.metrics[0][1]["e_rms_nm"] if h.mon.metrics else math.inf
    r.check("tracking with the kept learned signal", bool(rms) and rms[-1] < 0.5 * first,
            f"e_rms {rms} vs unlearned {first:.1f} nm")
    if fw is not None:
        fw.close()
    r.kept.update(e_rms_after_reset_nm=[round(x, 2) for x in rms])
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"latched '{reason[:40]}', safe voltage held, learned kept at {learned0}, reset. " + r.details
    return [r.finish()]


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
    r.check("reason names the parameter and the allowed range", name in res.reason and "allowed" in res.reason,
            res.reason)
    after = h.get_parameter("controller", name)
    r.check("value unchanged", after == before, f"{before} -> {after}")
    fixed = h.set_parameter("controller", "model.b", 20.0)
    r.check("a start-up-only parameter is refused too", not fixed.successful and "model.b" in fixed.reason,
            fixed.reason)
    n0 = len(h.mon.u)
    t_set = time.monotonic()
    rms = _rms_after(h, t_set, skip=1, take=1, timeout=15.0)
    d1 = h.diag()
    r.check("run continues unaffected", len(h.mon.u) - n0 > 1000 and d1 is not None and d1.get("state") == "OK"
            and dval(d1, "faults") == dval(d0, "faults"))
    r.kept.update(reason=res.reason, value=after, e_rms_next_nm=rms)
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"refused: {res.reason[:90]}. " + r.details
    return [r.finish()]


# -- managed start ------------------------------------------------------------------------------------------
def _run_controller(env: dict, extra: list[str], timeout: float = 40.0) -> subprocess.Popen:
    args = ["--ros-args", "--params-file", scenario_file()] + extra
    return subprocess.Popen([sys.executable, "-m", "fts_control.controller_node"] + args, env=env, cwd=str(ROOT),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def bad_toolpath_file(path: Path) -> tuple[Path, int]:
    """A copy of config/toolpaths/sine20.csv with a broken row; (file, its 1-based line)."""
    lines = (ROOT / "config" / "toolpaths" / "sine20.csv").read_text().splitlines()
    k = 12
    lines[k - 1] = "0.0959931,not-a-number"
    path.write_text("\n".join(lines) + "\n")
    return path, k


MALFORMED_YAML = "/**:\n  ros__parameters:\n    smc:\n      k_n: [1500.0\n    law: ilc_asmc\n"


def fault_managed_start(env: dict | None = None, workdir: str | None = None) -> list[FaultResult]:
    """Out-of-range parameter, malformed YAML, bad tool-path CSV: exit code 2 naming the parameter / line."""
    env = env if env is not None else isolated_env()
    tmp = tempfile.TemporaryDirectory(prefix="fts_start_") if workdir is None else None
    wd = Path(workdir or tmp.name)
    yaml_file = wd / "malformed.yaml"
    yaml_file.write_text(MALFORMED_YAML)
    csv, line = bad_toolpath_file(wd / "broken_path.csv")
    cases = [
        ("start: out-of-range parameter (safety.slew_rate := -1)", ["-p", "safety.slew_rate:=-1.0"],
         ["safety.slew_rate", "allowed", "[1, 1e+07]"]),
        ("start: malformed YAML params file", ["--params-file", str(yaml_file)],
         [str(yaml_file), "line 4"]),
        ("start: bad tool-path CSV", ["-p", "reference.kind:=table", "-p", f"reference.table_file:={csv}"],
         [str(csv), f"line {line}"]),
    ]
    t0 = time.monotonic()
    procs = [(name, _run_controller(env, extra), needles) for name, extra, needles in cases]
    out = []
    for name, p, needles in procs:
        r = FaultResult(name)
        try:
            text, _ = p.communicate(timeout=40)
        except subprocess.TimeoutExpired:
            p.kill()
            text, _ = p.communicate()
        r.check("exit code 2", p.returncode == 2, f"exit code {p.returncode}")
        missing = [n for n in needles if n not in text]
        r.check("message names the parameter / file and line", not missing, f"missing {missing}")
        r.check("no traceback", "Traceback" not in text)
        msg = [ln for ln in text.splitlines() if "controller:" in ln or "Error" in ln or "refused" in ln]
        r.kept.update(exit_code=p.returncode, message=(msg[-1] if msg else _tail(text, 200))[:300])
        r.details = f"exit {p.returncode}: {r.kept['message'][:120]}. " + r.details
        r.seconds = time.monotonic() - t0
        out.append(r.finish())
    if tmp is not None:
        tmp.cleanup()
    return out


def corrupt_learned_file(path: Path) -> bytes:
    """A learned-signal file with one payload byte flipped (checksum mismatch); its bytes."""
    from . import params as P
    from .controller import Controller
    p = P.load("nominal", overrides={"law": "ilc_asmc"})
    fp = persistence.fingerprint(p, Controller(p).path.fingerprint)
    data = bytearray(persistence.encode([1e-3 * math.sin(k / 100) for k in range(5000)], 3.0, 7, fp))
    data[-100] ^= 0x40
    path.write_bytes(bytes(data))
    return bytes(data)


def mismatched_learned_file(path: Path) -> bytes:
    """A valid file learned under another configuration (samples_per_iteration 4000, law asmc)."""
    from . import params as P
    p = P.load("nominal", overrides={"law": "asmc", "samples_per_iteration": 4000})
    fp = persistence.fingerprint(p, "sine")
    data = persistence.encode([0.0] * 4000, 3.0, 5, fp)
    path.write_bytes(data)
    return data


def quarantined(path: str | Path) -> list[Path]:
    path = Path(path)
    return sorted(path.parent.glob(path.name + ".rejected-*"))


def check_refused_file(r: FaultResult, path: str | Path, original: bytes, log: str, word: str) -> None:
    """The file was refused with a clear message, kept byte-identical aside, never overwritten."""
    q = quarantined(path)
    r.check("refused with a clear message", "learned-signal file refused" in log and word in log,
            _tail(log, 200))
    r.check("kept aside byte-identical", len(q) == 1 and q[0].read_bytes() == original,
            f"{[str(x) for x in q]}")
    r.kept.update(kept_as=str(q[0]) if q else None)


def fault_refused_learned_file(env: dict | None = None) -> list[FaultResult]:
    """A mismatching learned-signal file at start (no peers needed): refused with a message, kept."""
    env = env if env is not None else isolated_env()
    out = []
    with tempfile.TemporaryDirectory(prefix="fts_learned_") as wd:
        path = Path(wd) / "learned.bin"
        original = mismatched_learned_file(path)
        t0 = time.monotonic()
        r = FaultResult("start: mismatching learned-signal file")
        p = _run_controller(env, ["-p", f"persistence.path:={path}"])
        text = ""
        t_end = time.monotonic() + 30
        try:
            while time.monotonic() < t_end and p.poll() is None:
                time.sleep(0.2)
                if quarantined(path):
                    time.sleep(0.5)
                    break
        finally:
            p.send_signal(signal.SIGINT)
            try:
                text, _ = p.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                text, _ = p.communicate()
        check_refused_file(r, path, original, text, "another configuration")
        r.check("starts fresh instead (runs, exits cleanly)", p.returncode == 0, f"exit {p.returncode}")
        r.check("original name not overwritten at start", not path.exists() or path.read_bytes() != original)
        r.seconds = time.monotonic() - t0
        r.details = f"kept as {Path(r.kept.get('kept_as') or '-').name}. " + r.details
        out.append(r.finish())
    return out


# -- the campaign --------------------------------------------------------------------------------------------
@dataclass
class Campaign:
    results: list[FaultResult] = field(default_factory=list)
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)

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
                "failed": [r.name for r in inj if not r.survived],
                "seconds": round(self.seconds, 1)}


def format_row(r: FaultResult) -> str:
    return (f"{r.name[:58]:<58} {'yes' if r.injected else 'no':>4} {'yes' if r.survived else 'NO':>5} "
            f"{r.bad_inputs:>6}  {r.details.strip()}")


HEADER = f"{'fault':<58} {'inj':>4} {'surv':>5} {'bad':>6}  detail"


def _guard(name: str, fn: Callable[[], list[FaultResult]]) -> list[FaultResult]:
    """Run one fault; an exception in the campaign machinery is a failed (not survived) fault."""
    t0 = time.monotonic()
    try:
        return fn()
    except Exception as exc:  # noqa: BLE001 - reported, the campaign goes on
        r = FaultResult(name, details=f"campaign error: {type(exc).__name__}: {exc}")
        r.check("ran", False)
        r.seconds = time.monotonic() - t0
        return [r.finish()]


def run_campaign(quick: bool = False, log: Callable[[str], None] | None = print,
                 env: dict | None = None) -> Campaign:
    """Every fault of the list on two lockstep cells (one with persistence, one on the wall clock)."""
    t0 = time.monotonic()
    env = env if env is not None else isolated_env()
    c = Campaign()
    if log:
        log(f"# fault campaign on ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']} (localhost only)")
        log(HEADER)
    c.add(_guard("managed start", lambda: fault_managed_start(env)), log)
    c.add(_guard("mismatching learned file", lambda: fault_refused_learned_file(env)), log)

    # cell A: lockstep, sample-time watchdog, persistence, started on a corrupt learned-signal file
    with tempfile.TemporaryDirectory(prefix="fts_campaign_") as wd:
        path = Path(wd) / "learned.bin"
        original = corrupt_learned_file(path)
        cell = Cell(env, namespace=f"fault_a{os.getpid()}", persistence_path=str(path), workdir=wd)
        r = FaultResult("start: corrupt learned-signal file")
        try:
            cell.start()
            warm_up(cell, 2)
            check_refused_file(r, path, original, cell.ctl.log(), "checksum")
            steps = [
                ("parameter out of range", lambda: fault_parameter_out_of_range(cell)),
                ("killed controller", lambda: fault_killed_controller(cell)),
                ("spindle stop", lambda: fault_spindle_stop(cell)),
                ("dropped samples", lambda: fault_dropped_samples(cell)),
                ("stalled supervisor", lambda: fault_stalled_supervisor(cell)),
                ("bad encoder input", lambda: fault_bad_encoder_input(cell)),
                ("killed supervisor", lambda: fault_killed_supervisor(cell)),
                ("corrupt spindle", lambda: fault_corrupt_spindle(cell)),
            ]
            for name, fn in steps:
                if not cell.ctl.alive():          # a crash is reported by its fault; the next one needs a controller
                    cell.restart_controller()
                c.add(_guard(name, fn), log)
            q = quarantined(path)
            r.check("quarantined file never overwritten during the run", bool(q) and q[0].read_bytes() == original)
        except Exception as exc:  # noqa: BLE001
            r.check("cell ran", False, f"{type(exc).__name__}: {exc}")
        finally:
            cell.close()
        c.add([r.finish()], log)

    # cell B: lockstep, wall-clock watchdog: the encoder stream stops
    cell = Cell(env, namespace=f"fault_b{os.getpid()}", time_base="wall")
    try:
        cell.start()
        warm_up(cell, 2)
        c.add(_guard("samples stop", lambda: fault_samples_stop(cell)), log)
    except Exception as exc:  # noqa: BLE001
        rr = FaultResult("wall-clock cell", details=f"campaign error: {type(exc).__name__}: {exc}")
        rr.check("ran", False)
        c.add([rr.finish()], log)
    finally:
        cell.close()
    c.seconds = time.monotonic() - t0
    return c


def summary_json(c: Campaign) -> str:
    return json.dumps(c.totals(), sort_keys=False)
