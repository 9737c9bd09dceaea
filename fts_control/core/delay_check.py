"""Is an oscillation the rig's computation delay?  The oscillation guard's second question (issue 13).

Why.  A rig with one more sample of computation delay than ``delay_comp_samples`` says is the
grid's one point where the ranking of the laws broke with the defaults (delay 2: PID 319.7 nm,
ASMC 529.1, SMC 685.7 at iteration 10).  Its sliding-mode loops oscillate at ~610 Hz within
130 samples of the start; the guard then lowered the feedback gains to x0.7, the surface with
them, and the sliding laws tracked worse than the PID, which is stable there and left alone.
Lowering gains treats the symptom: the loop is unstable because the predictor predicts across
one sample where the command acts two samples later.  Commissioning from identification
(``ident.delay_samples``) measures the delay and predicts across it (PID 407, SMC 262, ASMC
208, ILC-ASMC 3.4 nm there); this module lets the guard do the same from the oscillation.

How.  The loop the controller runs (its model, predictor, the law linearised inside the
boundary layer, notches: :func:`fts_control.core.learning_filter.loop_matrices`) is put on a
plant with ``d`` samples of delay, for ``d`` = the configured delay + 1 ... + ``search``.  ``d``
*explains* the oscillation when

1. the loop on the delay the controller assumes is clearly stable, spectral radius below :data:`NEAR`
   (else the gains are the problem);
2. on ``d`` its dominant pole is at or past :data:`NEAR` (unstable, or all but: the model is not the rig,
   which has hysteresis and modes it does not) and within :data:`MATCH` of the oscillation's frequency
   (aliased like the guard's: below Nyquist);
3. with the predictor across ``d`` samples, on ``d``, it is clearly stable again (below :data:`NEAR`).

The smallest such ``d`` is taken (both 2 and 3 samples of delay oscillate near 610 Hz on the
nominal rig's loop: the smaller one is the smaller change).  Measured at the grid's delay-2
point, ASMC at its verdict (sample 128, 612 Hz): predictor 1 on plant 1 spectral radius 0.864,
on plant 2 1.0067 at 689 Hz, on plant 3 1.077 at 581 Hz; predictor 2 on plant 2 0.864.  At eta_hat 0
(k = k_n) the model on plant 2 is at 0.990 (674 Hz): short of 1, which is why "near" and not "unstable".

Pure maths on the controller's own model: no state, no rclpy.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .learning_filter import PidLaw, SlidingLaw, loop_matrices
from .model import SecondOrderModel
from .notch import NotchChain
from .observer import DelayPredictor

#: the model's dominant pole and the oscillation agree within this share of the oscillation's frequency
MATCH = 0.25
#: spectral radius at or past which a pole is the oscillation's (0.98: an e-fold decay over 50 samples or slower,
#: where the guard sees a narrow line for three blocks); below it a loop is taken as clearly stable
NEAR = 0.98


class DelayVerdict(NamedTuple):
    """What the check found: the delay that explains the oscillation (None: none does) and the evidence."""

    delay: int | None
    #: (predictor delay, plant delay, spectral radius, frequency of the dominant pole Hz), in the order tried
    tried: tuple[tuple[int, int, float, float], ...]


def dominant(a: np.ndarray, ts: float) -> tuple[float, float]:
    """(spectral radius, frequency of that eigenvalue in Hz, 0 to Nyquist) of the sampled loop ``a``
    (:func:`~fts_control.core.learning_filter.spectral_radius` with the frequency the check needs)."""
    ev = np.linalg.eigvals(a)
    i = int(np.argmax(np.abs(ev)))
    return float(abs(ev[i])), abs(float(np.angle(ev[i]))) / (2.0 * math.pi * ts)


def explaining_delay(model: SecondOrderModel, ts: float, observer: DelayPredictor, law: SlidingLaw | PidLaw,
                     notch: NotchChain | None, freq_hz: float, search: int) -> DelayVerdict:
    """The smallest plant delay in ``observer.delay`` + 1 ... + ``search`` samples that explains an oscillation at
    ``freq_hz`` of the loop with ``law`` and the controller's ``observer`` (the module docstring's three
    conditions).  The predictors across other delays are copies of ``observer`` (its Kalman gain does not depend on
    the delay: computing it again was 10 of the check's 11 ms)."""
    tried: list[tuple[int, int, float, float]] = []
    if search <= 0 or not (freq_hz > 0.0):
        return DelayVerdict(None, ())
    delay_now = int(observer.delay)
    now = observer                                  # (read only: its matrices, gain and delay)

    def probe(obs: DelayPredictor, dp: int) -> tuple[float, float]:
        a, _, _ = loop_matrices(model, ts, obs, law, dp, notch)
        rho, f = dominant(a, ts)
        tried.append((obs.delay, dp, rho, f))
        return rho, f

    if probe(now, delay_now)[0] >= NEAR:
        return DelayVerdict(None, tuple(tried))     # (nearly) unstable on its own delay: the gains, not the delay
    for d in range(delay_now + 1, delay_now + search + 1):
        rho, f = probe(now, d)
        if rho < NEAR or abs(f - freq_hz) > MATCH * freq_hz:
            continue
        fixed = observer.resized(d, 0.0)
        if probe(fixed, d)[0] < NEAR:
            return DelayVerdict(d, tuple(tried))
    return DelayVerdict(None, tuple(tried))
