"""Per-iteration tracking metrics (paper Table 1): e_max, e_rms and their % of the reference peak.

One place for the metric, used by the offline experiment, the supervisor node
and the report, so that they agree to the last digit on the same samples.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class IterationMetrics:
    iteration: int
    samples: int
    e_max: float        # m
    e_rms: float        # m
    peak: float         # reference peak, m

    @property
    def e_max_nm(self) -> float:
        return self.e_max * 1e9

    @property
    def e_rms_nm(self) -> float:
        return self.e_rms * 1e9

    @property
    def e_max_pct(self) -> float:
        return 100.0 * self.e_max / self.peak if self.peak > 0 else math.nan

    @property
    def e_rms_pct(self) -> float:
        return 100.0 * self.e_rms / self.peak if self.peak > 0 else math.nan

    def as_dict(self) -> dict:
        d = asdict(self)
        d.update(e_max_nm=self.e_max_nm, e_rms_nm=self.e_rms_nm, e_max_pct=self.e_max_pct,
                 e_rms_pct=self.e_rms_pct)
        return d


class ErrorAccumulator:
    """Running max |e| and sum e^2 over one iteration; plain floats (per-sample cost < 0.3 us)."""

    __slots__ = ("n", "sq", "emax", "peak")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self.sq = 0.0
        self.emax = 0.0
        self.peak = 0.0

    def add(self, e: float, yd: float) -> None:
        self.n += 1
        self.sq += e * e
        a = e if e >= 0.0 else -e
        if a > self.emax:
            self.emax = a
        a = yd if yd >= 0.0 else -yd
        if a > self.peak:
            self.peak = a

    def result(self, iteration: int, peak: float | None = None) -> IterationMetrics:
        rms = math.sqrt(self.sq / self.n) if self.n else math.nan
        return IterationMetrics(iteration, self.n, self.emax, rms, self.peak if peak is None else peak)


def header() -> str:
    return f"{'iter':>4} {'e_max nm':>10} {'e_max %':>8} {'e_rms nm':>10} {'e_rms %':>8}"


def row(m: IterationMetrics) -> str:
    return f"{m.iteration:>4d} {m.e_max_nm:>10.2f} {m.e_max_pct:>7.3f}% {m.e_rms_nm:>10.2f} {m.e_rms_pct:>7.3f}%"
