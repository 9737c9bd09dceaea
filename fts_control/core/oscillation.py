"""The oscillation guard: a loop that breaks into oscillation is caught within milliseconds (issue 13).

Why.  The defaults are tuned for the nominal rig.  On a rig that differs enough, the sampled
loop itself is unstable: a mode at 4 kHz with zeta 0.01 (spectral radius 1.014-1.026 per
sample, core/learning_filter.py), or one more sample of computation delay than the controller
predicts (1.020-1.046 per sample: an e-fold every 20-50 samples; the command reaches the
+-10 V clamp 233 samples after the start).  Commissioning from identification
(core/commissioning.py) prevents both; this guard is for the rig that was not commissioned,
or that changed since (a tool, a fixture, a loosened mount), and it is what servo drives do
with an unknown resonance: detect it, then notch it or lower the gain.

What it watches.  The feedback's part of the command, u_fb (V): the law's output less the
model's inverse on the previewed path (eq. 8's u_eq on z; the PID's feed-forward) and without
the learned signal, so that a tool path's own demand and what the learning plays are not
mistaken for the loop's (a path may well have content above the high-pass), high-passed
(2nd-order Butterworth at ``oscillation.highpass_hz``: the error correction of a stable loop
lies mostly below it, an oscillation of the loop above).  On the nominal rig that is 3-13 mV
rms a block after the start, 60 mV at the worst with hysteresis x2 and 84 mV in the grid's
worst combination (hysteresis x2 + noise + load + ripple); the start-up gives one block of
~0.3 V.  Every :data:`BLOCK` samples its rms is taken; a
block above ``oscillation.threshold_v`` is *hot*, and the spectrum of the last
:data:`WINDOW` samples (Hann window, parabolic peak) says whether one frequency carries more
than :data:`NARROW` of the energy.  ``oscillation.blocks`` hot, narrow blocks in a row are an
oscillation at that frequency (:class:`Oscillation`).  A transient (the start, a path switch,
a re-entry) decays within a block or two; an unstable loop grows.  After a verdict the guard
waits :data:`HOLDOFF` blocks (the oscillation decays or the verdict comes again).

What is done about it is the controller's (:meth:`fts_control.core.controller.Controller`,
``_on_oscillation``): a structural mode above ``oscillation.notch_above_hz`` gets a notch
there; below it the feedback gains are lowered.  Nothing here changes a command: on a rig
that does not oscillate the guard only looks, and every figure is the same with it or without.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

#: samples per block (3.2 ms at 10 kHz): the rate at which the guard judges
BLOCK = 32
#: samples the spectrum of a hot block is taken over (39 Hz bins at 10 kHz; the peak is interpolated)
WINDOW = 256
#: share of the high-passed energy within +-3 bins of the peak that makes a block narrow (an oscillation)
NARROW = 0.5
#: blocks after a verdict before the next one can come (the window refills)
HOLDOFF = WINDOW // BLOCK


class Oscillation(NamedTuple):
    """The guard's verdict: what oscillates, how strongly, since when."""

    freq_hz: float      # the peak of the high-passed command's spectrum (aliased: below Nyquist)
    rms_v: float        # rms of the high-passed command over the last block, V
    narrow: float       # share of the energy at the peak
    sample: int         # samples the guard had seen at the verdict


def highpass(f_hz: float, ts: float) -> tuple[float, float, float, float, float]:
    """(b0, b1, b2, a1, a2) of the 2nd-order Butterworth high-pass at ``f_hz``, bilinear (prewarped)."""
    if not 0.0 < f_hz < 0.5 / ts:
        raise ValueError(f"oscillation.highpass_hz {f_hz} must lie in (0, {0.5 / ts:g}) Hz")
    k = math.tan(math.pi * f_hz * ts)
    n = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    return n, -2.0 * n, n, 2.0 * (k * k - 1.0) * n, (1.0 - math.sqrt(2.0) * k + k * k) * n


def peak(x: np.ndarray, ts: float) -> tuple[float, float]:
    """(frequency Hz, share of the energy within +-3 bins) of the strongest line of ``x`` (Hann window)."""
    n = len(x)
    sp = np.abs(np.fft.rfft(x * np.hanning(n))) ** 2
    sp[0] = 0.0
    total = float(sp.sum())
    if total <= 0.0:
        return 0.0, 0.0
    j = int(np.argmax(sp))
    share = float(sp[max(0, j - 3):j + 4].sum()) / total
    delta = 0.0
    if 0 < j < len(sp) - 1:          # parabolic interpolation on the log spectrum
        a, b, c = (math.log(max(sp[i], 1e-300)) for i in (j - 1, j, j + 1))
        den = a - 2.0 * b + c
        if den < 0.0:
            delta = 0.5 * (a - c) / den
    return (j + delta) / (n * ts), share


class OscillationGuard:
    """Per sample ``step(u_fb)``; returns an :class:`Oscillation` on the block that decides one, else None.

    ``threshold_v``: a block's high-passed rms above it is hot; ``blocks``: hot, narrow blocks in a
    row that make a verdict; ``highpass_hz``: the high-pass corner.  A non-finite u (the output
    stage refuses it) is skipped and restarts the filter.
    """

    __slots__ = ("ts", "threshold", "blocks", "c", "z1", "z2", "buf", "i", "acc", "n", "hot", "hold", "seen",
                 "verdicts", "last")

    def __init__(self, ts: float, threshold_v: float, blocks: int, highpass_hz: float) -> None:
        if not threshold_v > 0.0:
            raise ValueError(f"oscillation.threshold_v {threshold_v} must be > 0 V")
        if blocks < 1:
            raise ValueError(f"oscillation.blocks {blocks} must be >= 1")
        self.ts, self.threshold, self.blocks = float(ts), float(threshold_v), int(blocks)
        self.c = highpass(highpass_hz, ts)
        self.buf = [0.0] * WINDOW
        self.verdicts = 0
        self.last: Oscillation | None = None
        self.seen = 0
        self.reset()

    def reset(self) -> None:
        """Forget the filter and the blocks (not the verdicts counted)."""
        self.z1 = self.z2 = 0.0
        self.buf = [0.0] * WINDOW
        self.i = 0
        self.acc = 0.0
        self.n = 0
        self.hot = 0
        self.hold = 0

    def step(self, u: float) -> Oscillation | None:
        # plain floats and a list: 0.43 us a sample on a quiet host (a numpy element write alone costs ~0.1 us)
        if not -1e300 < u < 1e300:               # NaN or infinite: not a command the stage passes
            self.z1 = self.z2 = 0.0
            return None
        b0, b1, b2, a1, a2 = self.c
        y = b0 * u + self.z1
        self.z1 = b1 * u - a1 * y + self.z2
        self.z2 = b2 * u - a2 * y
        i = self.i
        self.buf[i] = y
        self.i = i + 1 if i < WINDOW - 1 else 0
        self.acc += y * y
        n = self.n + 1
        self.n = n
        return self._block() if n >= BLOCK else None

    def _block(self) -> Oscillation | None:
        rms = math.sqrt(self.acc / self.n)
        self.seen += self.n
        self.acc, self.n = 0.0, 0
        if self.hold:
            self.hold -= 1
            return None
        if rms <= self.threshold:
            self.hot = 0
            return None
        f, share = peak(np.array(self.buf[self.i:] + self.buf[:self.i]), self.ts)     # oldest first
        if share < NARROW:
            self.hot = 0
            return None
        self.hot += 1
        if self.hot < self.blocks:
            return None
        self.hot = 0
        self.hold = HOLDOFF
        self.verdicts += 1
        self.last = Oscillation(f, rms, share, self.seen)
        return self.last
