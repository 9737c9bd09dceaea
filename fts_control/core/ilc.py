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

``ilc.law`` model learns through the inverse of the modelled closed loop T (issue 13, :meth:`set_closed_loop`).
Where the rig's response to the learned signal is not the model's, that inverse is off by the model's error;
in phase it costs most: in band the error falls per iteration by |1 - alpha e^{j phi}|, 0.5 for phi = 0 and
alpha 0.5, 0.78 at phi = -50 deg, growth past |phi| = 76 deg (63 deg at alpha 0.9, the fast updates).
A stronger hysteresis (the Bouc-Wen loop x2) lags the model by 25-50 deg at 200-800 Hz (measured from the
updates below; 0-15 deg with the nominal loop).  Off by default (README, Robustness: the figures).
``ilc.phase_adapt`` measures that phase from the learning's own steps: each update dU was predicted to change
the error by T dU, the next trace shows the change it made, and per octave band the phase of
sum conj(T dU) dE, over the updates whose change stands out of the noise, turns T in the next updates.  The
magnitude is not corrected: noise biases it (upward, ~1/alpha at the floor), while its bias on the phase is
toward zero, so a wrong estimate only leaves the learning as the model alone would.

``ilc.divergence_guard`` (default on) is for the magnitude, where the model's error is worst: a closed loop near
its stability limit (two samples of delay where the model has one, with a 2 kHz mode and b -20 %) answers the
learned signal 3-8x the model at 400-800 Hz, with its phase turning by 60-100 deg inside an octave, and the
learning there grows x3-7 in one update whatever alpha (|1 - alpha rho| > 1).  Measuring rho from the updates
does not help (its phase varies too much inside a band for the updates to count as evidence before it has
diverged), so the guard judges by the outcome: per third-octave window, once the error has grown to x3 rms the
lowest it had there (above 1 nm), the signal there goes back to the one of that lowest error, the rig's ratio
to the model there is measured from that growth (the change of the error since its lowest against the model's
prediction for the change of the signal: a measurement with the signal in it), and the window learns through
T times that ratio, with half its gain, from then on.  The figures: README, Robustness.
"""
from __future__ import annotations

import math
from array import array

import numpy as np

from .config import IlcGains

TWO_PI = 2.0 * math.pi
#: samples of the modelled switching transient (the loop's slowest pole, |z| ~ 0.86, is down to 1e-13 by then)
TRANSIENT_SAMPLES = 200
#: Tikhonov weight of the transition input (relative to the mean diagonal of its normal matrix): the input stays
#: of the order of the signal's change
TRANSITION_RHO = 1e-3
#: a run of unrecorded bins longer than this (the start-up transient, controller.START_SKIP) is not bridged by the
#: interpolation at full weight (see gap_weights)
GAP_BINS = 10
#: values per C call where a worker beside the real-time loop's hot thread converts a signal (see to_signal)
GIL_CHUNK = 1000
#: ilc.phase_adapt: the bands (Hz, octaves over the Q band) in which the phase of T is measured and corrected
ADAPT_EDGES = (1.0, 50.0, 100.0, 200.0, 400.0, 800.0, 1600.0)
#: an update's change of the error is evidence in a band only where the model, scaled and turned, explains it:
#: the predicted change's energy at least this many times the energy it leaves unexplained
ADAPT_SNR = 1.5
#: the largest phase correction, rad (a wrong estimate at the bound still converges where the rig is exact: 75 deg
#: is inside the 76 deg alpha 0.5 tolerates; past it the rig, not the estimate, is the problem)
ADAPT_MAX_PHASE = math.radians(75.0)
#: ilc.divergence_guard: the third-octave windows (Hz) in which each update's effect is checked
GUARD_EDGES = tuple(50.0 * 2.0 ** (k / 3.0) for k in range(16))          # 50 Hz .. 1.6 kHz
#: the learning made a window's error grow when its energy is more than this many times the lowest seen there (x3
#: rms: a rig answering the learned signal 3-8x the model at 400-800 Hz grew x2.6-6.7 in one update; at hysteresis
#: x2 windows at the floor move x1.5-2.3 by chance and must not count)
GUARD_GROWTH = 9.0
#: ... the lowest taken as at least this rms (m): a window that held next to nothing (leakage of its neighbours'
#: learning, 0.01 nm) counts as grown only past x3 this
GUARD_FLOOR = 1e-9
#: the learning gain of a window where the learning made the error grow is multiplied by this, down to GUARD_MIN_GAIN
#: (0.25: the combination mode 2 kHz + b -20 % + delay 2 9.24 nm at iteration 10, delay 2 3.43; 0.5: 7.80, 3.18; 1,
#: the measured ratio alone: 14.94, 4.11)
GUARD_CUT = 0.5
GUARD_MIN_GAIN = 1.0 / 64.0
#: the rig's ratio to the model measured in a window where the learning grew is taken within these magnitudes
GUARD_RATIO = (0.25, 16.0)


def gap_weights(seen: np.ndarray) -> np.ndarray:
    """Weights of the interpolated error: 1 on recorded bins, a raised-cosine ramp from 0 to 1 across a gap of
    L > GAP_BINS bins (0.5 - 0.5 cos(pi (i + 1) / (L + 1)), i = 0 .. L - 1).

    A straight line across 100 bins (the start-up transient, not recorded) is not the error there: a 40 Hz
    error turns by 144 deg over them.  Learned as if it were, the line came back as an error of its own at
    the next index.  Measured on the nominal rig (iteration 3, nm rms): full weight 4.3, weight 1 at both
    ends of the gap and 0 in its middle 4.4, this ramp 3.7 (the switch to the new signal happens at the gap's
    start, the index: an increment small there also switches in with a small transient).
    """
    w = np.ones(seen.shape[0])
    if seen.all() or not seen.any():
        return w
    n = seen.shape[0]
    first = int(np.argmax(seen))                     # rotate so that index 0 is a recorded bin
    rs = np.roll(seen, -first)
    i = 0
    while i < n:
        if rs[i]:
            i += 1
            continue
        j = i
        while j < n and not rs[j]:
            j += 1
        length = j - i
        if length > GAP_BINS:
            idx = (np.arange(i, j) + first) % n
            w[idx] = 0.5 - 0.5 * np.cos(np.pi * (np.arange(length) + 1) / (length + 1))
        i = j
    return w


class LearnedSignal(list):
    """A learned signal (a list of floats, per bin) and what its transition input is made from (compute).

    ``transition``: the change of the signal (numpy, per bin); the input played over the first samples after
    the swap, which moves the loop onto the new signal's periodic orbit, is computed from it at the bin of
    the swap (see :meth:`IlcMemory._design_transition`).
    """

    transition: np.ndarray | None = None
    #: ilc.phase_adapt: (T dU, E) of this update (the predicted change of the error and the error it came from)
    evidence: tuple[np.ndarray, np.ndarray] | None = None
    #: ilc.phase_adapt: the per-band sums sum conj(T dU) dE including this update's evidence
    adapt: np.ndarray | None = None
    #: the same values as numpy (read-only; :func:`to_signal`): the worker reads the signal without converting it
    array: np.ndarray | None = None
    #: max |value| (m/s^2): the authority check without a pass over the list
    peak: float | None = None
    #: ilc.divergence_guard: (the lowest error energy per window, the signal's and the error's spectra that gave
    #: it, the per-bin gain and the per-window ratio rig / model this update leaves, the windows it rolled back)
    guard: tuple | None = None


def band_phase(acc: np.ndarray) -> np.ndarray:
    """The measured phase of the rig's T over the model's, per band (rad): angle(sum conj(T dU) dE), bounded.

    A band without evidence (sum 0) is 0.  Noise biases the sum toward the real axis, not away from it: dU
    was computed from the error, which holds iteration k's noise n_k, and dE = e_k+1 - e_k holds -n_k, so
    their correlation adds alpha Q^2 |n_k|^2 > 0 (a real, positive term): the estimate errs toward no
    correction, never toward a larger one.
    """
    ph = np.where(np.abs(acc) > 0.0, np.angle(acc), 0.0)
    return np.clip(ph, -ADAPT_MAX_PHASE, ADAPT_MAX_PHASE)


def phase_correction(freqs: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """e^{j phi(f)} at ``freqs``: :func:`band_phase` interpolated linearly in log f between the bands' centres
    (constant beyond them; DC gets the first band's).  A smooth phase: a step at a band edge would be a long
    ringing filter."""
    lo, hi = np.array(ADAPT_EDGES[:-1]), np.array(ADAPT_EDGES[1:])
    centres = np.log(np.sqrt(lo * hi))
    phi = np.interp(np.log(np.maximum(freqs, lo[0])), centres, band_phase(acc))
    return np.exp(1j * phi)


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


def _flags(flags) -> np.ndarray:
    """Per-bin flags (a bytearray of the trace, or any sequence of truth values) as a bool array."""
    if isinstance(flags, (bytes, bytearray)):
        return np.frombuffer(flags, dtype=np.uint8).astype(bool)
    return np.array(flags, dtype=bool)


def as_array(u) -> np.ndarray:
    """A learned signal as numpy: the array a :class:`LearnedSignal` carries, else converted."""
    a = getattr(u, "array", None)
    return a if a is not None else np.asarray(u, dtype=float)


def to_signal(values: np.ndarray) -> LearnedSignal:
    """``values`` (numpy, per bin) as the list the hot path plays, carrying the array (read-only).

    Converted in chunks: one ``tolist()`` of 5 000 values holds the GIL ~0.1 ms, as long again as the hot
    thread of the real-time loop has for its wake-up; a worker beside it may hold it ~25 us at a time."""
    out = LearnedSignal()
    for i in range(0, values.shape[0], GIL_CHUNK):
        out.extend(values[i:i + GIL_CHUNK].tolist())
    arr = np.array(values, dtype=float)
    arr.flags.writeable = False
    out.array = arr
    return out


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
        # (signal before the last commit, trace generation[, (bin, transition input played from it)])
        self._switch: tuple | None = None
        self._transient: tuple[np.ndarray, np.ndarray] | None = None
        self._transition_gain: np.ndarray | None = None     # K: transition input = K x(s)
        self._impulse: np.ndarray | None = None             # C A^(t-1) B, t = 0 .. TRANSIENT_SAMPLES - 1
        self.transition: list[float] | None = None           # the input still to play after a swap (or None)
        self._transition_k = 0
        self._pending_transition: np.ndarray | None = None
        self.transitioning = False                          # a transition input is due or playing (hot path flag)
        self._gen_taken = -1
        self.iterations = 0                       # learning updates applied
        f = np.fft.rfftfreq(self.n, self.dt)
        self._bands = [(f >= lo) & (f < hi) for lo, hi in zip(ADAPT_EDGES[:-1], ADAPT_EDGES[1:])]
        self._evidence: tuple[np.ndarray, np.ndarray] | None = None   # the last committed update's (T dU, E)
        self._adapt = np.zeros(len(self._bands), dtype=complex)         # sum conj(T dU) dE per band
        # ilc.divergence_guard, per window: the lowest error energy seen since the loop last changed (inf: none
        # yet), the learned signal's spectrum that gave it (per bin), and the learning gain per bin
        self._guard_windows = [np.flatnonzero((f >= lo) & (f < hi))
                               for lo, hi in zip(GUARD_EDGES[:-1], GUARD_EDGES[1:])]
        self._guard_gain = np.ones(f.shape[0])
        self._guard_ratio = np.ones(len(self._guard_windows), dtype=complex)
        self._forget_best()
        self.guard_rollbacks = 0                  # windows rolled back since the start (diagnostics)
        self.set_gains(gains)
        self.clear_trace()

    def set_gains(self, g: IlcGains) -> None:
        """Change the learning law between iterations (live parameters): eq. (26)'s gains, Q, lead."""
        self.gains = g
        self.kp, self.kd, self.ki, self.lambda0 = g.kp, g.kd, g.ki, g.lambda0
        self.q_cutoff_hz, self.q_order, self.lead = g.q_cutoff_hz, g.q_order, int(g.lead_samples)
        self._q = q_filter_response(self.n, self.dt, self.q_cutoff_hz, self.q_order)
        self.law, self.alpha = g.law, float(g.alpha)
        self.transition_samples = int(g.transition_samples)
        self.alpha_steady, self.fast_updates = float(g.alpha_steady), int(g.fast_updates)
        self.phase_adapt = bool(g.phase_adapt)
        self.divergence_guard = bool(g.divergence_guard)
        if not self.divergence_guard and hasattr(self, "_guard_gain"):
            self._guard_gain = np.ones(self._guard_gain.shape[0])     # switched off live: forgotten
            self._guard_ratio = np.ones(len(self._guard_windows), dtype=complex)
            self._forget_best()
        if not self.phase_adapt:
            self._forget_phase()
        if not hasattr(self, "_closed_loop"):
            self._closed_loop: np.ndarray | None = None
        if self._transient is not None:
            self._design_transition()     # ilc.transition_samples or the Q band may have changed (live)
        self._set_filter()
        self._weight = np.exp(self.lambda0 * self.dt * np.arange(self.n))   # e^{lambda0 t}, eq. (26)

    # -- the model-based learning filter (issue 13) ------------------------------
    def frequencies(self) -> np.ndarray:
        """The rfft frequencies of one iteration at nominal speed, Hz (where the learning filter is designed)."""
        return np.fft.rfftfreq(self.n, self.dt)

    def set_closed_loop(self, t: np.ndarray | None, loop: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                        ) -> None:
        """T(f) = e / u_ILC of the loop the learning sees, at :meth:`frequencies` (core/learning_filter.py).

        With ``ilc.law`` model the update is u_ILC,k+1 = Q[u_ILC,k - alpha Q T^{-1} e_k] (bin by bin:
        one iteration is periodic), so inside the Q band the error falls by (1 - alpha) per
        iteration where the model holds; DC is left to the feedback's integrator.  The filter is
        replaced as a whole (one assignment): :meth:`compute` on a worker reads one or the other.

        ``loop`` = (A, B, C) of that closed loop (:func:`~fts_control.core.learning_filter.loop_matrices`):
        with it the *switching transient* is taken out of the trace before learning.  One iteration's
        error is the periodic response to u_ILC only once the loop has left the orbit of the previous
        signal: a new signal starting at a sample s leaves, for ~60 samples, the transient
        -C A^t x(s), x(s) the periodic state of the change of u_ILC there.  It is no error a next
        update may remove (it is gone by itself in the next iteration); learned as if it were, it comes
        back as an echo at every index (measured: 100 nm rms in the first 200 samples after the index).
        """
        self._closed_loop = None if t is None else np.asarray(t, dtype=complex)
        self._transient = None
        if loop is not None:
            a, b, c = loop
            g, h = [], []
            x = np.asarray(b, dtype=float)
            r = np.asarray(c, dtype=float)
            for _ in range(TRANSIENT_SAMPLES):
                g.append(x)
                h.append(r)
                x = a @ x
                r = r @ a
            self._transient = (np.array(g), np.array(h))   # A^m B (m = 0..), C A^t (t = 0..)
            self._design_transition()
        else:
            self._transition_gain = self._impulse = None
        self._set_filter()

    def _design_transition(self) -> None:
        """The transition input v = K x(s) over ``ilc.transition_samples`` samples after a swap at bin s.

        The transient -C A^t x(s) (see :meth:`set_closed_loop`) decays at the loop's own rate (~60 samples):
        it is the error of the old orbit fading into the new one, and it dominated the first learning
        iterations (at iteration 2 on the nominal rig, 214 nm rms over the 100 samples after the index).
        v minimises ||H v - C A^t x(s)||^2 + rho ||v||^2 over the modelled transient (H the loop's
        impulse response, Toeplitz): the model's loop is on the new orbit within a few samples.
        """
        m = self.transition_samples
        g, h = self._transient
        # the input at sample i acts on the output from sample i + 1: impulse[t] = C A^(t-1) B, impulse[0] = 0
        self._impulse = np.concatenate([[0.0], h[:-1] @ g[0]])
        if m <= 0:
            self._transition_gain = None
            return
        t_out = h.shape[0]
        hm = np.zeros((t_out, m))
        for i in range(m):
            hm[i:, i] = self._impulse[:t_out - i]
        # v is smooth: a cosine basis up to the Q band (where the model is trusted), so that it does not
        # excite what the model does not know (a sample-to-sample input rang the 4 kHz mode: 2 um at the index)
        fc = self.q_cutoff_hz if self.q_cutoff_hz > 0.0 else 0.5 / self.dt
        nb = max(1, min(m, int(math.ceil(2.0 * fc * m * self.dt))))
        basis = np.cos(math.pi * (np.arange(m)[:, None] + 0.5) * np.arange(nb)[None, :] / m)
        hb = hm @ basis
        hth = hb.T @ hb
        rho = TRANSITION_RHO * float(np.trace(hth)) / nb
        self._transition_gain = basis @ np.linalg.solve(hth + rho * np.eye(nb), hb.T @ h)   # (m, n states)

    def _transition_at(self, du: np.ndarray, s: int) -> np.ndarray:
        """The transition input for a swap at bin s: K x(s), x(s) = sum_m A^m B du[s - 1 - m] (circular).

        ~20 us (200 x states, then samples x states): it runs at the first sample after the swap.
        """
        g = self._transient[0]                                      # (M, n): A^m B
        back = du[(s - 1 - np.arange(g.shape[0])) % self.n]
        return self._transition_gain @ (back @ g)

    def transition_input(self, j: int) -> float:
        """The transition input at this sample (after a swap; j = the sample's bin); 0.0 when none is left.

        The first call after :meth:`commit` picks the column of the bin the new signal starts at.
        """
        tr = self.transition
        if tr is None:
            du, self._pending_transition = self._pending_transition, None
            if du is None or self._transition_gain is None or self._transient is None:
                self.transitioning = False
                return 0.0
            tr = self.transition = self._transition_at(du, j).tolist()
            self._transition_k = 0
            if self._switch is not None:
                self._switch = (self._switch[0], self._switch[1], (j, np.asarray(tr)))
        k = self._transition_k
        v = tr[k]
        k += 1
        if k >= len(tr):
            self.transition = None
            self.transitioning = False
        self._transition_k = k
        return v

    def _switch_transient(self, du: np.ndarray, start: int) -> np.ndarray:
        """The modelled transient (see :meth:`set_closed_loop`) of the change ``du`` that began at bin ``start``."""
        g, h = self._transient
        m = g.shape[0]
        back = du[(start - 1 - np.arange(m)) % self.n]          # du[s-1], du[s-2], ...
        x = back @ g                                           # periodic state of du at s
        out = np.zeros(self.n)
        resp = -(h @ x)
        sw = self._switch
        played = sw[2] if sw is not None and len(sw) > 2 else None
        if played is not None and self._impulse is not None:
            s0, v = played                      # the transition input played from bin s0: its modelled response
            start = s0
            ir = self._impulse
            resp = resp + np.convolve(v, ir)[:ir.shape[0]]
        out[(start + np.arange(h.shape[0])) % self.n] = resp
        return out

    def _set_filter(self) -> None:
        t = self._closed_loop
        if self.law != "model" or t is None:
            self._lfilter = None
            return
        q = self._q if self._q is not None else np.ones(t.shape[0])
        with np.errstate(divide="ignore", invalid="ignore"):
            lf = np.where(np.abs(t) > 0.0, -self.alpha * q / t, 0.0)
        lf[0] = 0.0                       # the mean: the feedback integrator's business
        lf[~np.isfinite(lf)] = 0.0
        self._lfilter = lf

    # -- per sample ------------------------------------------------------------
    def bin(self, theta: float) -> int:
        j = int(theta * self._scale + 0.5)
        return j - self.n if j >= self.n else j

    def record(self, j: int, e: float) -> None:
        self._trace[j] = e
        self._seen[j] = 1

    def record_before_swap(self, j: int, e: float) -> None:
        """An error played with the signal a deferred update is about to replace (the real-time loop's first
        samples after an index): kept apart, :meth:`compute` carries it over to the new signal by the model."""
        self._trace[j] = e
        self._pre[j] = 1

    def clear_trace(self) -> None:
        self._gen = getattr(self, "_gen", 0) + 1   # the trace's generation: which switch it follows
        # typed buffers, not lists of objects: numpy reads them without a conversion (a 5 000-float list: ~0.1-0.25
        # ms holding the GIL), and the garbage collector has no 5 000 slots to visit at the index
        self._trace = array("d", bytes(8 * self.n))
        self._seen = bytearray(self.n)            # 1: recorded in this iteration
        self._pre = bytearray(self.n)             # 1: recorded before a deferred swap

    # -- at the iteration boundary ---------------------------------------------
    def trace(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self._trace), np.array(self._seen, dtype=bool)

    def learning_gain(self) -> float:
        """ilc.law model: alpha for the first ``ilc.fast_updates`` updates (from zero, a reset, a load), then
        ``ilc.alpha_steady``.  Near the floor every update also learns the encoder noise of its iteration
        (in band it adds alpha / (2 - alpha) of the noise's variance): the lower steady gain halves that
        and the jitter of e_rms from one iteration to the next."""
        return self.alpha if self.iterations < self.fast_updates else self.alpha_steady

    def learning_increment(self, e: np.ndarray, correction: np.ndarray | None = None,
                           weight: np.ndarray | None = None) -> np.ndarray:
        """-e^{lambda0 t} (K_P e + K_D e'), advanced by ``lead`` samples (eq. 26 in e = y - y_d).

        With ``ilc.law`` model and a closed loop set (:meth:`set_closed_loop`): -alpha Q T^{-1} e instead,
        with T turned by ``correction`` (e^{j phi(f)}, :meth:`measured_phase`) when given, times the per-bin
        ``weight`` (ilc.divergence_guard) when given.
        """
        lf = self._lfilter
        if lf is not None:
            if correction is not None:
                lf = lf * np.conj(correction)          # the inverse of T e^{j phi}
            if weight is not None:
                lf = lf * weight
            inc = np.fft.irfft(np.fft.rfft(e) * lf, n=e.shape[0])
            return inc * (self.learning_gain() / self.alpha) if self.alpha > 0.0 else inc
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
        holds a non-finite value, is not learned from.  The same as
        ``commit(compute(take_trace()))``: the real-time loop runs the three apart.
        """
        return self.commit(self.compute(self.take_trace()))

    # -- the update split (issue 12): take at the index, compute on a worker, commit at a sample ---
    def take_trace(self) -> tuple[array, bytearray, list[float], bytearray]:
        """Hand over the iteration's trace, the signal it was played with and the bins recorded before a deferred
        swap; the memory starts a fresh trace.

        Cheap (no copy of the values: the lists change hands), so it runs at the index on the hot path.
        """
        taken = (self._trace, self._seen, self.u, self._pre)
        self._gen_taken = self._gen
        self.clear_trace()
        return taken

    def compute(self, taken: tuple) -> list[float] | None:
        """Pure: the next learned signal (eq. 26 + Q + lead) from a :meth:`take_trace`, or None if unusable.

        Changes nothing, so it may run on another thread while the samples go on playing ``u``.
        """
        trace, seen_list, u = taken[:3]
        e, seen = np.array(trace, dtype=float), _flags(seen_list)
        pre = _flags(taken[3]) & ~seen if len(taken) > 3 else None
        u_arr = as_array(u)
        sw = self._switch
        switched = sw is not None and sw[1] == self._gen_taken
        if pre is not None and pre.any():
            if not switched:
                seen = seen | pre             # the swap never came (refused, failed): played with u after all
            elif self._closed_loop is not None and self._lfilter is not None:
                # played with the replaced signal: the error u would have left there is e + T (u - u_old), the
                # periodic response of the loop to the change (a swap 600 samples after the index, not carried
                # over: a floor of 10 nm against 2.1, offline; these bins never learned)
                du = u_arr - as_array(sw[0])
                carried = np.fft.irfft(self._closed_loop * np.fft.rfft(du), self.n)
                start = int(np.argmax(seen)) if seen.any() else 0    # the swap: the first bin after it
                e = e.copy()
                e[pre] += carried[pre]
                if self._transient is not None:
                    e = e - self._switch_transient(du, start)
                seen = seen | pre
                switched = False              # (its transient is out)
        n_seen = int(seen.sum())
        if n_seen < self.n // 2 or not np.all(np.isfinite(e[seen])):
            return None
        if switched and self._transient is not None and self._lfilter is not None:
            start = 0 if seen[0] else int(np.argmax(seen))     # inline: the index; deferred: the swap
            e = e - self._switch_transient(u_arr - as_array(sw[0]), start)
        if n_seen < self.n:
            idx = np.flatnonzero(seen)
            gaps = np.flatnonzero(~seen)
            # at the gaps only: at a recorded bin the periodic interpolation is the recorded value itself
            e = e.copy()
            e[gaps] = np.interp(gaps, idx, e[idx], period=self.n)
            if self._lfilter is not None:
                e = e * gap_weights(seen)
        adapting = self.phase_adapt and self._lfilter is not None and self._closed_loop is not None
        guarding = self.divergence_guard and self._lfilter is not None
        big_e = np.fft.rfft(e) if adapting or guarding else None
        acc = self._accumulate(big_e) if adapting else None
        corr = phase_correction(self.frequencies(), acc) if adapting else None
        base, weight, guard = u_arr, None, None
        if guarding:
            base, weight, guard = self._guarded(big_e, u_arr)
        new = apply_q(base + self.learning_increment(e, corr, weight), self._q)
        if not np.all(np.isfinite(new)):
            return None
        out = to_signal(new)
        out.guard = guard
        out.peak = float(np.max(np.abs(new)))
        if self._lfilter is not None:
            out.transition = new - u_arr if self._transition_gain is not None else None
        if adapting:
            out.evidence = (self._closed_loop * np.fft.rfft(new - u_arr), big_e)
            out.adapt = acc
        return out

    # -- ilc.phase_adapt: the rig's phase, measured from the learning's own steps (issue 13) ---------------
    def _accumulate(self, big_e: np.ndarray) -> np.ndarray:
        """The per-band sums with this trace's evidence added (pure): the change of the error since the last
        committed update, dE = E - E_prev, against the change the model predicted for it, P = T dU.

        In a band where P's energy is at least ``ADAPT_SNR`` x the energy of dE - c P (c the band's complex
        least-squares ratio of this one update), the update adds sum conj(P) dE; elsewhere (noise, a
        non-repetitive disturbance, a change too small to see) it adds nothing.
        """
        acc = self._adapt.copy()
        ev = self._evidence
        if ev is None:
            return acc
        pred, prev = ev
        d = big_e - prev
        for b, m in enumerate(self._bands):
            pm, dm = pred[m], d[m]
            pp = float(np.sum(np.abs(pm) ** 2))
            if pp <= 0.0:
                continue
            cross = np.sum(np.conj(pm) * dm)
            res = float(np.sum(np.abs(dm - (cross / pp) * pm) ** 2))
            if pp >= ADAPT_SNR * res and np.isfinite(cross):
                acc[b] += cross
        return acc

    def _guarded(self, big_e: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, tuple]:
        """ilc.divergence_guard (pure): (the signal to learn on, the per-bin weight of this update's increment or
        None, the guard's state after this update) for the trace of spectrum ``big_e`` played with ``u``.

        Where the learning made the error grow (:meth:`_grown`), the signal there goes back to the one that gave
        the lowest error there, this update learns nothing there, the rig's response there is measured from that
        growth (:meth:`_window_ratio`) and learned through from then on (T times it, :meth:`_ratio_per_bin`),
        and the learning gain there is cut by ``GUARD_CUT`` (down to ``GUARD_MIN_GAIN``).  Everywhere else the
        update is as computed.
        """
        big_u = np.fft.rfft(u)
        best_e, best_u, best_big_e, grown = self._grown(big_e, big_u)
        gain, ratio = self._guard_gain, self._guard_ratio
        if grown:
            bins = np.concatenate([self._guard_windows[w] for w in grown])
            back = np.zeros(big_u.shape[0], dtype=bool)
            back[bins] = True
            if self._closed_loop is not None:
                ratio = ratio.copy()
                for w in grown:
                    ratio[w] = self._window_ratio(w, big_e, big_u, ratio[w])
            base = np.fft.irfft(np.where(back, best_u, big_u), n=self.n)
            gain = gain.copy()
            gain[bins] = np.maximum(gain[bins] * GUARD_CUT, GUARD_MIN_GAIN)
            weight = np.where(back, 0.0, gain)
        else:
            base, weight = u, (gain if np.any(gain < 1.0) else None)
        if weight is not None and np.any(ratio != 1.0):
            weight = weight / self._ratio_per_bin(ratio)
        return base, weight, (best_e, best_u, best_big_e, gain, ratio, len(grown))

    def _window_ratio(self, w: int, big_e: np.ndarray, big_u: np.ndarray, old: complex) -> complex:
        """The rig's response over the model's in window ``w``, from the change since its lowest error: the signal
        moved by dU = U - U_best, the error by dE = E - E_best, the model predicted T dU (least squares over the
        window's bins).  Grown x3 rms, the change is mostly the learning's own: a measurement with signal in it.
        ``old`` where it cannot be measured."""
        idx = self._guard_windows[w]
        pred = self._closed_loop[idx] * (big_u[idx] - self._guard_best_u[idx])
        d = big_e[idx] - self._guard_best_big_e[idx]
        pp = float(np.sum(np.abs(pred) ** 2))
        if pp <= 0.0:
            return old
        c = complex(np.sum(np.conj(pred) * d) / pp)
        if not np.isfinite(c) or c == 0:
            return old
        lo, hi = GUARD_RATIO
        return c / abs(c) * min(max(abs(c), lo), hi)

    def _ratio_per_bin(self, ratio: np.ndarray) -> np.ndarray:
        """The measured ratios per window as a smooth per-bin correction: log |c| and the phase interpolated
        linearly in log f between the windows' centres (1 outside the windows' span: no correction)."""
        f = self.frequencies()
        lo, hi = np.array(GUARD_EDGES[:-1]), np.array(GUARD_EDGES[1:])
        x = np.log(np.sqrt(lo * hi))
        xf = np.log(np.maximum(f, 1e-9))
        lm = np.interp(xf, x, np.log(np.abs(ratio)), left=0.0, right=0.0)
        ph = np.interp(xf, x, np.unwrap(np.angle(ratio)), left=0.0, right=0.0)
        return np.exp(lm + 1j * ph)

    def _grown(self, big_e: np.ndarray, big_u: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[int]]:
        """ilc.divergence_guard (pure): the windows where the learning made the error grow, with the lowest
        energies and their signal updated by this trace (E, played with the signal U).

        Grown: the energy is more than ``GUARD_GROWTH`` x the lowest seen there since the loop last changed (or
        x the energy of ``GUARD_FLOOR`` rms if the lowest was below it).  The lowest, not the last: a slow
        divergence (x1.1 a revolution) never grows x3 in one update.
        """
        best_e, best_u, best_big_e = self._guard_best_e.copy(), self._guard_best_u.copy(), self._guard_best_big_e.copy()
        floor = 0.5 * (GUARD_FLOOR * self.n) ** 2          # rms^2 = 2 sum |E|^2 / n^2 (one-sided spectrum)
        out = []
        for w, idx in enumerate(self._guard_windows):
            now = float(np.sum(np.abs(big_e[idx]) ** 2))
            if now < best_e[w]:
                best_e[w] = now
                best_u[idx] = big_u[idx]
                best_big_e[idx] = big_e[idx]
            elif now > GUARD_GROWTH * max(best_e[w], floor):
                out.append(w)
        return best_e, best_u, best_big_e, out

    def _forget_best(self) -> None:
        self._guard_best_e = np.full(len(self._guard_windows), np.inf)
        self._guard_best_u = np.zeros(self._guard_gain.shape[0], dtype=complex)
        self._guard_best_big_e = np.zeros(self._guard_gain.shape[0], dtype=complex)

    def forget_step(self) -> None:
        """An iteration was not learned from (the loop may have changed: an oscillation's verdict, a re-entry):
        the next trace does not follow the last update alone.  The phase evidence and the divergence guard's
        lowest errors start again at the next update (the guard's gains stay: they are the rig's)."""
        self._evidence = None
        self._forget_best()

    def guard_cut(self) -> list[tuple[float, float, complex]]:
        """ilc.divergence_guard: (window's lower edge Hz, its learning gain, the rig's ratio to the model measured
        there) of every window learning with less than its full gain (where the learning made the error grow)."""
        return [(GUARD_EDGES[w], float(self._guard_gain[idx[0]]), complex(self._guard_ratio[w]))
                for w, idx in enumerate(self._guard_windows) if idx.size and self._guard_gain[idx[0]] < 1.0]

    def measured_phase(self) -> list[tuple[float, float]]:
        """(band centre Hz, phase of the rig's T over the model's, deg) per band, as the learning uses it."""
        lo, hi = np.array(ADAPT_EDGES[:-1]), np.array(ADAPT_EDGES[1:])
        return [(float(c), float(math.degrees(p))) for c, p in zip(np.sqrt(lo * hi), band_phase(self._adapt))]

    def _forget_phase(self) -> None:
        self._evidence = None
        self._adapt = np.zeros(len(self._bands), dtype=complex)

    def commit(self, new: list[float] | None) -> bool:
        """Play ``new`` (a :meth:`compute` result) from the next sample on; False for None."""
        if new is None:
            self.forget_step()                # the next trace does not follow a known change
            return False
        guard = getattr(new, "guard", None)
        if guard is not None:
            new.guard = None                  # not kept with the signal (persistence, the bank of paths)
            (self._guard_best_e, self._guard_best_u, self._guard_best_big_e, self._guard_gain,
             self._guard_ratio) = guard[:5]
            self.guard_rollbacks += guard[5]
        ev, acc = getattr(new, "evidence", None), getattr(new, "adapt", None)
        if acc is not None:
            new.evidence = new.adapt = None   # not kept with the signal (persistence, the bank of paths)
            self._adapt = acc
        self._evidence = ev
        self._switch = (self.u, self._gen)    # the signal replaced, and the trace that follows the switch
        self._pending_transition = getattr(new, "transition", None)   # played from the next sample on
        if self._pending_transition is not None:
            new.transition = None             # not kept with the signal (persistence, the bank of paths)
        self.transition = None
        self.transitioning = self._pending_transition is not None
        self.u = new
        self.iterations += 1
        return True

    def _drop_transition(self) -> None:
        self.transition = self._pending_transition = None
        self.transitioning = False

    def reset(self) -> None:
        self._switch = None
        self._drop_transition()
        self._forget_phase()                  # start over: what was measured on the way goes too
        self._guard_gain = np.ones(self._guard_gain.shape[0])
        self._guard_ratio = np.ones(len(self._guard_windows), dtype=complex)
        self._forget_best()
        self.u = [0.0] * self.n
        self.iterations = 0
        self.clear_trace()

    def load(self, u: np.ndarray | list[float], iterations: int) -> None:
        u = np.asarray(u, dtype=float)
        if u.shape != (self.n,) or not np.all(np.isfinite(u)):
            raise ValueError(f"learned signal must be {self.n} finite values")
        self._switch = None
        self._drop_transition()
        self.forget_step()                    # the rig's phase and gains stay; the next change starts from this signal
        self.u = to_signal(u)
        self.iterations = int(iterations)
