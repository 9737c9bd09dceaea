"""Offline replay of a free-running drive on a virtual clock: what a late controller does to the loop, exactly.

The composed real-time loop (fts_control.ros.realtime) runs on the host's clock, so a stall cannot be
repeated there.  This replays the same latch rules on a virtual clock, with the time each service of
the controller takes given by a script, so that a stall, or a stretch of slow services, gives the same
numbers every run (test/unit/test_behind.py, README Real time):

* the drive latches sample k+1 at (k+1)·Ts whether or not a command came; at a latch it puts out the
  newest command that arrived by then, or what ``dac.on_missing`` makes of its last voltages
  (:class:`fts_control.core.dac_fallback.DacFallback`), as ``SimulatorNode.tick`` does composed;
* a service starts at the next latch (or when the last one ended, if later); it first latches every
  sample whose time has passed, then hands the controller only the newest (the ones between are
  skipped, as the composed simulator does when behind); the command is out ``cost(k)`` seconds after
  the service started;
* the controller judges its own lateness as the node does (``ControllerNode._note_latency``): a command
  out more than one period after its sample's latch is marked late (:meth:`Controller.mark_late`).

Pure (no rclpy).  ``cost(k)`` gets the sample number handed over and returns seconds.
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

from fts_control.core.dac_fallback import DacFallback

from .plant import FtsPlant


class LatchReplay:
    """A plant behind a free-running drive, a :class:`~fts_control.core.safety.SafeController`, a virtual clock."""

    def __init__(self, p: Mapping[str, Any], safe: Any, cost: Callable[[int], float]) -> None:
        self.p = p
        self.ts = float(p["sample_time"])
        self.plant = FtsPlant(p)
        self.safe = safe
        self.dac = DacFallback.from_params(p)
        self.cost = cost
        self.n_it = int(p["samples_per_iteration"])
        self._queue: deque[tuple[float, float]] = deque()
        self._u_dac = 0.0
        self._now = 0.0
        self._cmd_for = -1            # the sample the newest command was for
        self._cmd_at = 0.0
        self.missing = 0              # latches that found no command for the sample before them
        self.skipped = 0              # samples latched but never handed to the controller
        self.handed = 0               # samples handed to the controller
        self.e_sq: list[float] = []   # per iteration: sum of the true error squared (at every latch)
        self.first_fault: tuple[int, str] | None = None

    def run(self, samples: int) -> None:
        """Latch ``samples`` more samples."""
        plant, ts, q = self.plant, self.ts, self._queue
        safe = self.safe
        ctrl = safe.controller
        path = ctrl.path
        stamp_ns = int(round(ts * 1e9))
        end = plant.k + samples
        while plant.k < end:
            now = max(self._now, (plant.k + 1) * ts)
            while now >= (plant.k + 1) * ts and plant.k < end:     # every latch whose time has passed
                k = plant.k
                latch = (k + 1) * ts
                fresh = False
                while q and q[0][0] <= latch:
                    self._u_dac = q.popleft()[1]
                    fresh = True
                if self._cmd_for != k or self._cmd_at > latch:
                    self.missing += 1
                plant.apply(self.dac.put(self._u_dac) if fresh else self.dac.missing())
                e = plant.y_true - path.eval(plant.spindle.theta)[0]
                it = plant.k // self.n_it
                while len(self.e_sq) <= it:
                    self.e_sq.append(0.0)
                self.e_sq[it] += e * e
                if now >= (plant.k + 1) * ts:
                    self.skipped += 1
            if plant.k >= end:
                break
            k = plant.k
            y = plant.measure()
            sp = plant.spindle
            u = safe.step(y, sp.theta, sp.omega, k * stamp_ns, now)
            if safe.watchdog.faulted and self.first_fault is None:
                self.first_fault = (k, safe.fault_reason)
            out = now + self.cost(k)
            q.append((out, u))
            self._cmd_for, self._cmd_at = k, out
            if out - k * ts > ts:
                ctrl.mark_late()
            self._now = out
            self.handed += 1

    def e_rms(self) -> list[float]:
        """True e_rms per finished iteration, m."""
        n = self.n_it
        return [math.sqrt(s / n) for s in self.e_sq[: self.plant.k // n]]
