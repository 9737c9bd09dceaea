"""Iterative learning control: the exponential-gain PD-type law of eq. (26).

Paper, in its own sign (eq. 21, e = y_d - y):
    u_ILC,k+1(t) = Q[ u_ILC,k(t) + K_P e^{lambda0 t} e_k(t) + K_D e^{lambda0 t} e_k'(t) ]   (eq. 23/26)
and the learned signal enters the plant input as (1/b) u_ILC (eq. 22), i.e. it is an
acceleration (m/s^2).  In this package's sign (e = y - y_d, eq. 5) the same law reads

    u_ILC,k+1 = Q[ u_ILC,k - e^{lambda0 t} (K_P e_k + K_D e_k') ]   shifted by ``lead`` samples.

``u_k`` in eq. (26) is read as the learned signal of iteration k (as in eq. 23's Q(u_k)
of the ILC's own input), not the whole control input: adding the feedback's own output
to the feedforward each iteration would count it twice.

The memory is indexed by spindle angle: bin j covers theta in 2 pi [j - 1/2, j + 1/2) / N,
so a speed change does not shift what was learned.  During an iteration the error of
each bin is recorded (``record``); at the iteration boundary ``update`` runs once over
the whole trace (numpy: a batch operation) and the new signal is played back per
sample (``u[bin(theta)]``: a list lookup).

Two settings:
* ``paper``: Q = identity and no lead, as written.  Over many iterations it diverges:
  with the one-sample computation delay and the unmodelled 4 kHz mode the phase of
  the learning loop passes 90 deg at high frequency, so |1 - L P| > 1 there and the
  learned signal grows slowly in a band no reference asks for (benchmark shows it).
* default (tuned): a zero-phase low-pass Q (the Butterworth magnitude squared, applied
  circularly in the frequency domain: exactly zero phase, periodic) and a phase lead
  (the learning signal advanced by ``lead`` samples, the non-causal shift that makes
  up for the delay), which keep |Q (1 - L P)| < 1 at every frequency.
"""
from __future__ import annotations

import math

import numpy as np

from .config import IlcGains

TWO_PI = 2.0 * math.pi


def q_filter_response(n: int, dt: float, cutoff_hz: float, order: int) -> np.ndarray | None:
    """Real, non-negative rfft weights of the zero-phase Q: 1 / (1 + (f/fc)^(2 order)).

    None for the identity (cutoff 0).  Equivalent to a forward-backward (filtfilt)
    Butterworth of ``order`` on a periodic signal.
    """
    if cutoff_hz <= 0.0:
        return None
    f = np.fft.rfftfreq(n, dt)
    return 1.0 / (1.0 + (f / cutoff_hz) ** (2 * order))


def apply_q(signal: np.ndarray, weights: np.ndarray | None) -> np.ndarray:
    if weights is None:
        return signal
    return np.fft.irfft(np.fft.rfft(signal) * weights, n=signal.shape[0])


class IlcMemory:
    """The learned signal u_ILC (m/s^2, per angle bin) and the error trace it learns from."""

    def __init__(self, n_bins: int, dt: float, gains: IlcGains) -> None:
        """``n_bins`` = samples_per_iteration, ``dt`` = sample_time (the time of one bin at nominal speed)."""
        if n_bins < 8:
            raise ValueError(f"samples_per_iteration must be >= 8, got {n_bins}")
        self.n = int(n_bins)
        self.dt = float(dt)          # time per bin at nominal speed, s
        self._scale = self.n / TWO_PI
        self.u: list[float] = [0.0] * self.n      # played back per sample (plain floats)
        self.iterations = 0                       # learning updates applied
        self.set_gains(gains)
        self.clear_trace()

    def set_gains(self, g: IlcGains) -> None:
        """Change the learning law between iterations (live parameters): eq. (26)'s gains, Q, lead."""
        self.gains = g
        self.kp, self.kd, self.ki, self.lambda0 = g.kp, g.kd, g.ki, g.lambda0
        self.q_cutoff_hz, self.q_order, self.lead = g.q_cutoff_hz, g.q_order, int(g.lead_samples)
        self._q = q_filter_response(self.n, self.dt, self.q_cutoff_hz, self.q_order)
        self._weight = np.exp(self.lambda0 * self.dt * np.arange(self.n))   # e^{lambda0 t}, eq. (26)

    # -- per sample ------------------------------------------------------------
    def bin(self, theta: float) -> int:
        j = int(theta * self._scale + 0.5)
        return j - self.n if j >= self.n else j

    def record(self, j: int, e: float) -> None:
        self._trace[j] = e
        self._seen[j] = True

    def clear_trace(self) -> None:
        self._trace = [0.0] * self.n
        self._seen = [False] * self.n

    # -- at the iteration boundary ---------------------------------------------
    def trace(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self._trace), np.array(self._seen, dtype=bool)

    def learning_increment(self, e: np.ndarray) -> np.ndarray:
        """-e^{lambda0 t} (K_P e + K_D e'), advanced by ``lead`` samples (eq. 26 in e = y - y_d)."""
        de = (np.roll(e, -1) - np.roll(e, 1)) / (2.0 * self.dt)   # central difference: zero phase
        le = self.kp * e + self.kd * de
        if self.ki:
            # periodic integral (the mean of e is the feedback integrator's business)
            ie = np.cumsum(e - e.mean()) * self.dt
            le = le + self.ki * (ie - ie.mean())
        inc = -self._weight * le
        if self.lead:
            inc = np.roll(inc, -self.lead)                        # inc'[j] = inc[j + lead]
        return inc

    def update(self) -> bool:
        """Apply eq. (26) over the recorded trace; False (and nothing learned) if it is unusable.

        Bins not visited in the iteration (a speed change skips some) are filled by
        periodic linear interpolation; a trace that saw fewer than half the bins, or
        holds a non-finite value, is not learned from.
        """
        e, seen = self.trace()
        self.clear_trace()
        n_seen = int(seen.sum())
        if n_seen < self.n // 2 or not np.all(np.isfinite(e[seen])):
            return False
        if n_seen < self.n:
            idx = np.flatnonzero(seen)
            e = np.interp(np.arange(self.n), idx, e[idx], period=self.n)
        new = apply_q(np.asarray(self.u) + self.learning_increment(e), self._q)
        if not np.all(np.isfinite(new)):
            return False
        self.u = new.tolist()
        self.iterations += 1
        return True

    def reset(self) -> None:
        self.u = [0.0] * self.n
        self.iterations = 0
        self.clear_trace()

    def load(self, u: np.ndarray | list[float], iterations: int) -> None:
        u = np.asarray(u, dtype=float)
        if u.shape != (self.n,) or not np.all(np.isfinite(u)):
            raise ValueError(f"learned signal must be {self.n} finite values")
        self.u = u.tolist()
        self.iterations = int(iterations)
