"""Timing of the per-sample path, measured by the controller itself (issue 12).  No rclpy.

A real rig has no simulator to count late commands for it, so the controller measures how late
each command leaves relative to the latch of its sample:

* composed with its drive (:mod:`fts_control.ros.drive`) the drive hands over the host-clock time
  it latched the sample at, and the latency is ``t_out - latched``;
* over a topic (separate processes) only the stamp is known: :class:`ClockLine` maps stamps to the
  host clock by the earliest arrivals (the scale from the stream's own pace, the offset the running
  minimum of arrival - stamp), so a latency is measured against the fastest delivery seen: the
  transport's fixed part is not counted, its jitter is.

:class:`TimingLog` keeps the latencies of one iteration in a preallocated buffer (no allocation on
the hot path); :func:`summarize` turns a taken iteration into the figures for ``/diagnostics`` and the
supervisor's table (p50, p99, p99.9, max in us, late and missing counts), off the hot path.
"""
from __future__ import annotations

import math
from array import array
from typing import Any

#: samples of one iteration the log holds (two revolutions at 10 kHz / 120 rpm; beyond, only counted)
CAPACITY = 20000
TIMING_KEYS = ("iteration", "samples", "late", "missing", "p50_us", "p99_us", "p999_us", "max_us")


class TimingLog:
    """Latencies (s) of the samples of the running iteration, late and missing counts; two buffers swapped."""

    __slots__ = ("capacity", "_buf", "_spare", "n", "late", "missing", "overflow")

    def __init__(self, capacity: int = CAPACITY) -> None:
        self.capacity = int(capacity)
        self._buf = array("d", bytes(8 * self.capacity))
        self._spare = array("d", bytes(8 * self.capacity))
        self.n = 0
        self.late = 0
        self.missing = 0
        self.overflow = 0

    def add(self, latency_s: float) -> None:
        i = self.n
        if i < self.capacity:
            self._buf[i] = latency_s
            self.n = i + 1
        else:
            self.overflow += 1

    def take(self) -> tuple[array, int, int, int]:
        """(buffer, n, late, missing) of the iteration that ended; the log starts the next one (no allocation).

        The buffer handed out is valid until the next :meth:`take` (it becomes the spare then).
        """
        buf, n, late, missing = self._buf, self.n, self.late, self.missing
        self._buf, self._spare = self._spare, buf
        self.n = self.late = self.missing = self.overflow = 0
        return buf, n, late, missing


def summarize(iteration: int, buf: Any, n: int, late: int, missing: int) -> dict[str, Any]:
    """The figures of one iteration: latency percentiles in us (NaN without samples), counts."""
    out: dict[str, Any] = {"iteration": iteration, "samples": n, "late": late, "missing": missing}
    if n:
        import numpy as np
        v = np.frombuffer(buf, dtype=float, count=n) * 1e6
        p50, p99, p999 = np.percentile(v, (50.0, 99.0, 99.9))
        out.update(p50_us=float(p50), p99_us=float(p99), p999_us=float(p999), max_us=float(v.max()))
    else:
        out.update(p50_us=math.nan, p99_us=math.nan, p999_us=math.nan, max_us=math.nan)
    return out


def percentiles_of(chunks: list, qs: tuple[float, ...] = (50.0, 99.0, 99.9)) -> tuple[list[float], float]:
    """Percentiles (us) and max over several taken iterations (numpy arrays of s); ([nan...], nan) if empty."""
    import numpy as np
    if not chunks:
        return [math.nan] * len(qs), math.nan
    v = np.concatenate(chunks) * 1e6
    if not v.size:
        return [math.nan] * len(qs), math.nan
    return [float(x) for x in np.percentile(v, qs)], float(v.max())


def format_timing(t: dict[str, Any] | None) -> str:
    """The supervisor's table columns for one iteration's timing ('-' where unknown)."""
    if not t:
        return f" {'-':>5} {'-':>5} {'-':>6} {'-':>6} {'-':>6} {'-':>7}"

    def us(x: Any) -> str:
        try:
            x = float(x)
        except (TypeError, ValueError):
            return "-"
        return f"{x:.0f}" if math.isfinite(x) else "-"
    return (f" {t.get('late', '-'):>5} {t.get('missing', '-'):>5} {us(t.get('p50_us')):>6} {us(t.get('p99_us')):>6} "
            f"{us(t.get('p999_us')):>6} {us(t.get('max_us')):>7}")


TIMING_HEADER = f" {'late':>5} {'miss':>5} {'p50us':>6} {'p99us':>6} {'p999us':>6} {'max_us':>7}"


class ClockLine:
    """Host-clock time a sample stamp was latched at, from the arrivals alone (no drive at hand).

    The first ``learn`` samples give the scale (host seconds per stamp second: 1 on a rig, 1 /
    rate_factor for a slowed simulator); from then on the offset is the running minimum of
    ``arrival - scale * stamp``.  None until the scale is known.

    The line holds for one unbroken stream only: a stamp that goes back (a restarted drive) and
    :meth:`reset` (the controller's fault reset: the stream stood for the fault's length, and a
    cell paced by its transport, lockstep, does not keep its stamps on the host clock) start it
    again; without that, every later command measured seconds late and no iteration was learned
    from again (counted in ``restarts``).
    """

    __slots__ = ("learn", "_n", "_t0", "_s0", "_last", "scale", "offset", "restarts")

    def __init__(self, learn: int = 2000) -> None:
        self.learn = learn
        self.restarts = 0
        self._start()

    def _start(self) -> None:
        self._n = 0
        self._t0 = self._s0 = 0.0
        self._last = -math.inf
        self.scale = 0.0
        self.offset = math.inf

    def reset(self) -> None:
        """Learn the line again from the next sample on."""
        self.restarts += 1
        self._start()

    def latched(self, stamp_s: float, arrival_s: float) -> float | None:
        if stamp_s < self._last:
            self.reset()                 # a new stream: its own line
        self._last = stamp_s
        n = self._n
        if n == 0:
            self._t0, self._s0 = arrival_s, stamp_s
        self._n = n + 1
        if not self.scale:
            if n < self.learn or stamp_s <= self._s0:
                return None
            self.scale = (arrival_s - self._t0) / (stamp_s - self._s0)
        off = arrival_s - self.scale * stamp_s
        if off < self.offset:
            self.offset = off
        return self.offset + self.scale * stamp_s
