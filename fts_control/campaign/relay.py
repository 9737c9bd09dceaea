"""The fault-injecting relay: simulator -> (faults) -> controller, for ``encoder`` and ``spindle``.

The controller of a campaign cell is started with ``-r encoder:=encoder_in -r spindle:=spindle_in``;
:class:`Relay` forwards ``encoder`` -> ``encoder_in`` and ``spindle`` -> ``spindle_in`` (serialized
bytes, untouched) and, on command (:class:`Action`), drops samples (a count, or everything for a
wall-clock time), replaces y by NaN / Inf / a huge value, duplicates a sample, re-sends an older
one (out-of-order stamp), or corrupts theta / omega of spindle messages; ``until_y`` passes samples
until the measured y reaches a value (a fault that must start near a peak of the tool path).

It models the controller's input guard, so the number of rejections to expect is known exactly
(the simulator's own re-publications of an unanswered sample are duplicates too:
``natural_duplicates``).  In lockstep a dropped sample can be answered by the relay with the
last command (``drop_hold``): the DAC holds it, as the free-running simulator does, the
simulator goes on and the controller sees the stamp gap.  Those holds carry their own joint
name (:data:`HOLD_NAME`), so the monitor never takes one for a controller command.

What it delivered is logged so that a check can judge the cell by what really happened rather
than by the speed of the host: the wall time of each new sample forwarded (:meth:`Relay.forward_time`:
the monitor bounds from it how long the controller can have gone without a sample, a stall of the
host included) and the time of every natural duplicate forwarded.  ``absorb_repeats`` keeps the
simulator's re-publications away from the controller while a count must be exact (they are
heartbeats of a sample already forwarded; one still goes through after ``heartbeat_after`` s
without any forward, so the controller's wall-clock liveness never misses the stream).

Messages are read and re-packed with :mod:`fts_control.ros.wire`, in the layouts the nodes use.
"""
from __future__ import annotations

import bisect
import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Sequence

from sensor_msgs.msg import JointState

from ..ros import qos, topics
from ..ros.wire import JointStateWire, decode_data, encode

#: the joint name of the relay's own hold commands; the controller's command is ``fts_piezo``
HOLD_NAME = "fts_piezo_relay_hold"


class Layout:
    """One JointState layout of the cell (as its nodes pack it), read strictly the general way when it differs.

    Values are numbered in position, velocity, effort order, as :class:`JointStateWire` packs them.
    """

    def __init__(self, names: Sequence[str], lengths: tuple[int, int, int]) -> None:
        self.wire = JointStateWire(names, *lengths)
        self.lengths = lengths
        self.foreign = 0                 # messages of another layout seen (decoded the general way)

    @classmethod
    def of(cls, topic: str) -> Layout:
        """The layout of a topic of the contract (:mod:`fts_control.ros.topics`)."""
        return cls(topics.NAMES[topic], topics.lengths(topic))

    def _values(self, raw: bytes) -> tuple[object, list[list[float]]]:
        self.foreign += 1
        d = decode_data(raw)
        return d, [list(f) for f in (d.position, d.velocity, d.effort)]

    def unpack(self, raw: bytes) -> tuple[int, tuple[float, ...]]:
        """(stamp ns, values); a message of another layout is decoded, missing values are NaN."""
        got = self.wire.unpack(raw)
        if got is not None:
            return got
        d, fields = self._values(raw)
        values: list[float] = []
        for f, n in zip(fields, self.lengths, strict=True):
            values.extend((f + [math.nan] * n)[:n])
        return d.stamp_ns, tuple(values)

    def replace(self, raw: bytes, index: int, value: float) -> bytes:
        """The same message with value ``index`` replaced (the stamp and every other field kept)."""
        got = self.wire.unpack(raw)
        if got is not None:
            values = list(got[1])
            values[index] = value
            return self.wire.pack(got[0], values)
        d, fields = self._values(raw)
        for f, n in zip(fields, self.lengths, strict=True):
            if index < n:
                if index < len(f):
                    f[index] = value
                break
            index -= n
        return encode(d.stamp_ns, d.name, *fields, frame_id=d.frame_id)


# the layouts of the cell's topics, from the topic contract (as the nodes pack them)
ENCODER = Layout.of("encoder")                  # y, true y
SPINDLE = Layout.of("spindle")                  # theta, omega
COMMAND = Layout.of("command")                  # y_d, u
STATE = Layout.of("controller_state")           # eta_hat, sigma, u_ilc, x1_hat, x2_hat
HOLD = Layout([HOLD_NAME], topics.lengths("command"))     # y_d, u of the controller's last command


def qos_of(topic: str):
    """The QoS profile the contract gives a topic."""
    return getattr(qos, topics.BY_NAME[topic].qos)


@dataclass
class Action:
    kind: str                 # pass | until_y | drop | drop_hold | y | dup | backwards (encoder); theta | omega | pass
    n: int = 1                # samples (encoder) or messages (spindle)
    value: float = 0.0


class Relay:
    """simulator -> (faults) -> controller, for ``encoder`` and ``spindle``."""

    def __init__(self, node) -> None:
        self.sub_spd = node.create_subscription(JointState, "spindle", self.on_spindle, qos_of("spindle"), raw=True)
        self.sub_enc = node.create_subscription(JointState, "encoder", self.on_encoder, qos_of("encoder"), raw=True)
        self.pub_enc = node.create_publisher(JointState, "encoder_in", qos_of("encoder"))
        self.pub_spd = node.create_publisher(JointState, "spindle_in", qos_of("spindle"))
        # in lockstep, a dropped sample is answered here with the last command (the DAC holds it, as the
        # free-running simulator does): the simulator goes on and the controller sees the stamp gap
        self.pub_cmd = node.create_publisher(JointState, "command", qos_of("command"))
        self.drain: Callable[[], None] | None = None            # takes the controller's commands now
        self.last_command: tuple[float, float] | None = None     # (y_d, u) of the controller's last command
        self.held_commands = 0
        self.enc_plan: deque[Action] = deque()
        self.spd_plan: deque[Action] = deque()
        self.drop_until = -math.inf          # monotonic: drop every encoder sample until then
        self.received = 0
        self.first_sample_time = math.inf
        self.forwarded = 0
        self.dropped = 0
        self.natural_duplicates = 0          # re-publications of a sample the controller had already
        self.natural_times: list[float] = []  # monotonic time of each natural duplicate forwarded
        self.absorb_repeats = False          # keep re-publications from the controller (see the module)
        self.heartbeat_after = 1.0           # s without any forward: a re-publication still goes through
        self.absorbed = 0
        self._fwd_stamps: deque[int] = deque(maxlen=32)     # the newest new stamps forwarded ...
        self._fwd_times: deque[float] = deque(maxlen=32)    # ... and when (monotonic)
        self._t_forward = -math.inf          # the last forward of any kind
        #: stamp intervals [first, last] (ns) the relay opened the loop in: samples dropped, or made bad so that
        #: the controller held its output; the error there is the injection's, not a runaway (Monitor)
        self.open_loop: list[list[int]] = []
        self.bad: dict[str, int] = {}        # bad inputs sent, by kind
        self.bad_spindle_msgs = 0
        self.ctl_last = -1                   # the newest stamp the controller accepted (as its guard sees it)
        self.last_valid: tuple[int, bytes] | None = None     # (stamp, bytes) of the last sample accepted
        self.max_stamp = -1                  # newest stamp received from the simulator
        self.revolutions = 0                 # spindle index passes (from the true phase)
        self.revolution_times: deque[float] = deque(maxlen=8)
        self._theta_prev = math.nan
        self._spd_stamps: list[int] = []     # phase messages forwarded, increasing stamps (as the tracker keeps)
        self._spd_bad: list[bool] = []
        self._bad_phase_pending = 0          # bad phase messages still among the recent ones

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
                "bad_inputs": self.bad_inputs, "revolutions": self.revolutions, "max_stamp": self.max_stamp,
                "held_commands": self.held_commands, "absorbed": self.absorbed}

    def natural_between(self, t0: float, t1: float) -> int:
        """Natural duplicates forwarded in [t0, t1) (monotonic)."""
        ts = self.natural_times
        return bisect.bisect_left(ts, t1) - bisect.bisect_left(ts, t0)

    def forward_time(self, stamp: int) -> float | None:
        """When the sample of ``stamp`` was first forwarded (monotonic; None if not among the newest)."""
        st = self._fwd_stamps
        for i in range(len(st) - 1, -1, -1):
            if st[i] == stamp:
                return self._fwd_times[i]
            if st[i] < stamp:
                return None
        return None

    # spindle ----------------------------------------------------------------------------------------
    def on_spindle(self, raw: bytes) -> None:
        st, (theta, _omega) = SPINDLE.unpack(raw)
        if theta < self._theta_prev - math.pi:
            self.revolutions += 1
            self.revolution_times.append(time.monotonic())
        self._theta_prev = theta
        bad = False
        plan = self.spd_plan
        if plan:
            act = plan[0]
            if act.kind in ("theta", "omega"):
                raw = SPINDLE.replace(raw, 0 if act.kind == "theta" else 1, act.value)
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

    def _opened(self, st: int) -> None:
        ol = self.open_loop
        if ol and ol[-1][0] - 1_000_000 <= st <= ol[-1][1] + 1_000_000:     # (within 1 ms: the same interval)
            if st > ol[-1][1]:
                ol[-1][1] = st
        else:
            ol.append([st, st])

    # encoder ----------------------------------------------------------------------------------------
    def on_encoder(self, raw: bytes) -> None:
        st = ENCODER.unpack(raw)[0]
        self.received += 1
        if self.received == 1:
            self.first_sample_time = time.monotonic()
        if st > self.max_stamp:
            self.max_stamp = st
        if self.drop_until > -math.inf:
            if time.monotonic() < self.drop_until:
                self.dropped += 1
                self._opened(st)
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
        elif kind == "until_y":
            self._forward(raw, st)
            if ENCODER.unpack(raw)[1][0] < act.value:
                act.n = max(act.n, 1)        # not there yet: this action stays
                if not plan or plan[0] is not act:
                    plan.appendleft(act)
        elif kind == "drop":
            self.dropped += 1
            self._opened(st)
        elif kind == "drop_hold":
            self.dropped += 1
            self._opened(st)
            self.hold(st)
        elif kind == "y":
            self._opened(st)
            v = act.value
            self.pub_enc.publish(ENCODER.replace(raw, 0, v))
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
            if older is not None and older[0] < st:
                self.pub_enc.publish(older[1])
                self.forwarded += 1
                self._count_bad("stamp_backwards")
        else:
            raise ValueError(f"unknown relay action {kind!r}")

    def hold(self, st: int) -> None:
        """Answer sample ``st`` for the controller with its last command (the DAC holding it)."""
        if self.drain is not None:
            self.drain()                     # the command the simulator applied last is the newest one
        if self.last_command is not None:
            self.pub_cmd.publish(HOLD.wire.pack(st, self.last_command))
            self.held_commands += 1

    def _forward(self, raw: bytes, st: int) -> None:
        now = time.monotonic()
        if st <= self.ctl_last and self.absorb_repeats and now - self._t_forward < self.heartbeat_after \
                and not self._phase_bad(st):
            self.absorbed += 1               # a re-publication kept back (heartbeats go through, see the module)
            return
        self.pub_enc.publish(raw)
        self.forwarded += 1
        self._t_forward = now
        if self._phase_bad(st):
            self._count_bad("spindle_phase")
            self._opened(st)
            return
        if st <= self.ctl_last:
            self.natural_duplicates += 1
            self.natural_times.append(now)
            return
        self.ctl_last = st
        self.last_valid = (st, raw)
        self._fwd_stamps.append(st)
        self._fwd_times.append(now)

    # commands ---------------------------------------------------------------------------------------
    def drop_for(self, seconds: float) -> None:
        self.drop_until = time.monotonic() + seconds

    def inject(self, *actions: Action) -> None:
        self.enc_plan.extend(actions)

    def inject_spindle(self, *actions: Action) -> None:
        self.spd_plan.extend(actions)
