"""The monitor: every ``command`` of the controller checked; its state, diagnostics and the metrics kept.

A command must be finite, within [u_min, u_max] and never more than ``safety.slew_rate *
sample_time`` (+ 1e-9 V) from the previous one; the limits are those of the parameters the
cell was started with.  ``controller_state`` is checked too (eta_hat <= asmc.eta_max, u_ILC
finite), ``/diagnostics`` and ``metrics`` (the supervisor's per-iteration errors) are kept.

The relay answers dropped samples with hold commands on the same topic (the DAC holding the
last value); :func:`classify_command` tells them apart by their joint name, whatever their
serialized size, so a hold is never checked nor remembered as a controller command.

:meth:`Monitor.silent_runaways` finds the iterations whose error ran away while the
controller kept reporting no fault.

:attr:`Monitor.stalls` bounds, for every controller command, how long the controller can have
gone without a new sample: from the relay's forward of the sample it answered before to this
command's arrival (a stall of the host shows here, whichever process stalled: in lockstep the
next sample is not even sent until the last one is answered).  A wall-clock check judges a
"stale" fault against it instead of assuming the host never stalls.
"""
from __future__ import annotations

import bisect
import math
import time
from array import array
from typing import Any, Mapping, Sequence

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from ..ros.wire import decode_data
from .relay import COMMAND, HOLD, HOLD_NAME, STATE, Relay, qos_of

OK_LEVEL, WARN_LEVEL, ERROR_LEVEL = 0, 1, 2

#: an iteration with e_rms (measured or true) above this ran away: 1 um is 5 % of the 20 um tool path
#: peak and ~8x the first, unlearned iteration of the nominal scenario (~130 nm), far beyond any
#: iteration of a healthy run (a few nm once learned)
RUNAWAY_E_RMS_NM = 1000.0
#: stalls (see the module) longer than this are logged, s
STALL_LOG_S = 0.05


def classify_command(raw: bytes) -> tuple[str, int, float, float]:
    """(``"controller"`` or ``"hold"``, stamp ns, y_d, u) of a serialized ``command``.

    The controller's layout is unpacked directly; anything else is decoded, and a message
    naming :data:`HOLD_NAME` is the relay's hold (its serialized size depends on who
    serialized it: 92 bytes from rclpy's ``serialize_message``, 84 from DDS or :mod:`fts_control.ros.wire`).
    """
    got = COMMAND.wire.unpack(raw)
    if got is not None:
        return "controller", got[0], got[1][0], got[1][1]
    got = HOLD.wire.unpack(raw)
    if got is not None:
        return "hold", got[0], got[1][0], got[1][1]
    d = decode_data(raw)
    kind = "hold" if d.name == (HOLD_NAME,) else "controller"
    return kind, d.stamp_ns, (d.position or (0.0,))[0], (d.effort or (math.nan,))[0]


class Monitor:
    """Every command checked; controller state, diagnostics and metrics kept."""

    def __init__(self, node, params: Mapping[str, Any], controller_fqn: str = "/controller") -> None:
        self.u_min, self.u_max = params["u_min"], params["u_max"]
        self.du = params["safety.slew_rate"] * params["sample_time"]
        self.eta_max = params["asmc.eta_max"]
        self.controller_fqn = controller_fqn
        self.sub_cmd = node.create_subscription(JointState, "command", self.on_command, qos_of("command"), raw=True)
        self.sub_state = node.create_subscription(JointState, "controller_state", self.on_state,
                                                  qos_of("controller_state"), raw=True)
        node.create_subscription(DiagnosticArray, "/diagnostics", self.on_diag, qos_of("/diagnostics"))
        node.create_subscription(JointState, "metrics", self.on_metrics, qos_of("metrics"))
        self.relay: Relay | None = None
        self.u = array("d")                  # every controller command, in arrival order
        self.stamps = array("q")
        self.out_of_range = 0
        self.slew_violations = 0
        self.max_step = 0.0
        self.restart_steps: list[float] = []  # first step after a controller restart (its limiter starts at 0 V)
        self.restart_pending = False
        self.violations: list[str] = []
        self._u_prev: float | None = None
        self.holds_seen = 0                  # the relay's hold commands (never checked as the controller's)
        self.states = 0
        self.eta_max_seen = -math.inf
        self.eta_violations = 0
        self.uilc_nonfinite = 0
        self.diags: list[tuple[float, dict]] = []     # (monotonic time received, status) of the controller
        self.others: dict[str, dict] = {}             # the newest status of every node, by name
        self.others_time: dict[str, float] = {}
        self.metrics: list[tuple[float, dict]] = []
        self.stalls: list[tuple[float, float]] = []   # (monotonic arrival, s without a new sample at most)
        #: [kill, first command again] (monotonic) of every controller the campaign killed (silent_runaways)
        self.dead: list[tuple[float, float]] = []
        self._t_answered = math.nan                   # relay's forward time of the last sample answered

    def on_command(self, raw: bytes) -> None:
        kind, st, y_d, u = classify_command(raw)
        if kind == "hold":
            self.holds_seen += 1             # the relay's own hold command (the DAC holding): not the controller's
            return
        if self.relay is not None:
            self.relay.last_command = (y_d, u)
            now = time.monotonic()
            stall = now - self._t_answered
            if stall > STALL_LOG_S:
                self.stalls.append((now, stall))
            t_fwd = self.relay.forward_time(st)
            if t_fwd is not None:
                self._t_answered = t_fwd
        self.u.append(u)
        self.stamps.append(st)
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
        _, (eta, _sigma, u_ilc, _x1, _x2) = STATE.unpack(raw)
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
        m = dict(zip(msg.name, msg.position, strict=False))
        m["_stamp_ns"] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec   # the iteration's end
        self.metrics.append((time.monotonic(), m))

    def snapshot(self) -> dict:
        return {"outputs": len(self.u), "out_of_range": self.out_of_range, "slew_violations": self.slew_violations,
                "eta_violations": self.eta_violations, "uilc_nonfinite": self.uilc_nonfinite,
                "states": self.states, "metrics": len(self.metrics), "holds_seen": self.holds_seen}

    def statuses_between(self, t0: float, t1: float) -> list[dict]:
        """The controller's statuses that judge [t0, t1] (the one in effect at t0, those in it, the first after):
        seconds from t0, level, message and what says whether the output is on."""
        times = [t for t, _ in self.diags]
        lo = max(bisect.bisect_right(times, t0) - 1, 0)
        hi = min(bisect.bisect_right(times, t1), len(times) - 1)
        keys = ("active", "output_on", "state", "fault_reason", "samples", "learning")
        return [{"t": round(t - t0, 2), "level": d["_level"], "message": d.get("_message", ""),
                 **{k: d[k] for k in keys if k in d}} for t, d in self.diags[lo:hi + 1]]

    def longest_stall(self, t0: float, t1: float = math.inf) -> float:
        """The longest stall (see the module) of a command that arrived in [t0, t1), s (0 if none logged)."""
        return max((d for t, d in self.stalls if t0 <= t < t1), default=0.0)

    def silent_runaways(self, limit_nm: float = RUNAWAY_E_RMS_NM, dead: bool = True) -> list[dict]:
        """The iterations of this run that ran away while the controller said OK (:func:`silent_runaways`);
        those in which the relay opened the loop itself are the injection's (``Relay.open_loop``), those in
        which the campaign had killed the controller (``dead``, :attr:`dead`: it said nothing then) are not judged
        unless ``dead`` is False."""
        return silent_runaways(self.metrics, self.diags, limit_nm,
                               self.relay.open_loop if self.relay is not None else (),
                               self.dead if dead else ())


def silent_runaways(metrics: list[tuple[float, dict]], diags: list[tuple[float, dict]],
                    limit_nm: float = RUNAWAY_E_RMS_NM, injected: Sequence[Sequence[int]] = (),
                    dead: Sequence[Sequence[float]] = ()) -> list[dict]:
    """The iterations whose measured or true e_rms exceeded ``limit_nm`` while the controller said OK.

    ``metrics`` and ``diags`` are (arrival time, fields) in arrival order, as the monitor keeps them.
    An iteration spans the arrival of the previous metrics to that of its own; the statuses in
    effect then are the last one before it, those during it and the first one after it (the
    controller reports at 1 Hz: a fault latched late in the iteration shows there).  It counts
    when none of them is an ERROR (a latched fault: the controller's only alarm of being off track;
    a WARN about rejected inputs, late phase messages or a skipped boundary does not say the tool is
    off the path) and all say the output is on (``output_on``: an inactive controller holding the safe
    voltage says so, it does not claim to track); an iteration without a status on both sides is not judged.
    Neither is one whose stamps (``_stamp_ns`` of the metrics before it and its own) hold an interval
    of ``injected`` ([first, last] stamp, ns): the loop was opened there by the injection itself (samples
    dropped while the DAC held, bad samples answered with the held output), its error is the fault's.
    Nor one that overlaps a ``dead`` interval ([kill, first command again], arrival times): the controller
    did not run, so it said nothing; its last status is stale, not an OK about that iteration (a diagnostics
    aggregator shows it stale).
    """
    out = []
    times = [t for t, _ in diags]
    t_prev = -math.inf
    st_prev = -1
    for t, m in metrics:
        st = m.get("_stamp_ns")
        opened = st is not None and any(a <= st and b > st_prev for a, b in injected)
        st_prev = st if st is not None else st_prev
        if opened:
            t_prev = t
            continue
        errs = [m.get("e_rms_nm", math.nan), m.get("e_rms_true_nm", math.nan)]
        worst = max((e for e in errs if e == e), default=math.nan)
        lo = bisect.bisect_right(times, t_prev) - 1      # the status in effect at the start
        hi = bisect.bisect_right(times, t)               # the first status after the end
        start, t_prev = t_prev, t
        if not worst > limit_nm or lo < 0 or hi >= len(times):
            continue
        if any(a <= t and b >= start for a, b in dead):
            continue
        if all(diags[i][1]["_level"] < ERROR_LEVEL and diags[i][1].get("output_on", "True") == "True"
               for i in range(lo, hi + 1)):
            out.append({"iteration": int(m.get("iteration", -1)), "e_rms_nm": round(errs[0], 1),
                        "e_rms_true_nm": round(errs[1], 1), "seconds": round(t - start, 2), "t": t})
    return out
