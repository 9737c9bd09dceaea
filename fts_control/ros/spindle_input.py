"""The spindle-phase input of a node: theta at each encoder sample's stamp."""
from __future__ import annotations

from ..core.spindle_phase import PhaseTracker
from .inline_loop import wait_one
from .stamps import stamp_ns


class SpindleInput:
    """The spindle phase subscription + history: theta for each encoder sample.

    The phase message for a sample travels on its own topic and may arrive just
    after the encoder sample; ``theta_at`` then takes it from the subscription
    directly, waiting up to ``catch_up`` seconds, before it gives up (None).
    """

    def __init__(self, sub, context, max_extrapolation: float, catch_up: float = 0.02) -> None:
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
