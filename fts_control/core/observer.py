"""State estimate for the sliding-mode laws: x1, x2 of eq. (4) predicted across the computation delay.

The paper's laws need the velocity x2, which the rig does not measure, at the time
the command will act, which on a sampled rig is one sample after it was computed.
A differentiated, low-passed encoder is noisy and lags by more than a sample;
the lag alone limits how stiff the sliding surface can be.  This is a steady-state
Kalman filter on the controller's own model (eq. 4, discretised exactly like the
plant) augmented with a constant-acceleration disturbance state d, so that model
error, load and hysteresis do not bias x1, x2:

    x = [y, y', d],  x' = [[0, 1, 0], [-a1, -a2, 1], [0, 0, 0]] x + [0, b, 0]^T u

It is a predictor: ``update(y_k)`` returns x_{k+D|k}, with D the computation delay
(``delay_comp_samples``), using the commands already sent (``commit``: the controller
knows them, after its output stage).  d is *not* fed back into the law: the law stays
the paper's.  The filter's bandwidth is set by the process noise (``observer.*``)
against the encoder it assumes, §5.1's 1.2 nm steps with ~1 nm rms noise
(:data:`ENCODER_VARIANCE`: the assumption of the design, not a parameter; the
simulator's sensor.* are the simulated encoder's own).  Per-sample path in plain
floats (~1 us).
"""
from __future__ import annotations

import copy
from collections import deque
from typing import Sequence

import numpy as np

from .config import ObserverConfig
from .model import SecondOrderModel, zoh

#: measurement variance the filter is designed for, m^2: 1 nm rms noise and the 1.2 nm quantum's q^2/12
ENCODER_VARIANCE = (1e-9) ** 2 + (1.2e-9) ** 2 / 12.0


def kalman_gain(phi: np.ndarray, c: np.ndarray, q: np.ndarray, r: float, max_steps: int = 20000) -> np.ndarray:
    """Steady-state (filter-form) Kalman gain by iterating the discrete Riccati equation."""
    p = np.eye(phi.shape[0]) * 1e-12
    for _ in range(max_steps):
        s = float((c @ p @ c.T)[0, 0]) + r
        k = (p @ c.T) / s
        p_post = p - k @ c @ p
        p_next = phi @ p_post @ phi.T + q
        if np.allclose(p_next, p, rtol=1e-12, atol=0):
            p = p_next
            break
        p = p_next
    s = float((c @ p @ c.T)[0, 0]) + r
    return (p @ c.T) / s


class DelayPredictor:
    """x1, x2 of eq. (4) at t_{k+D} from the encoder y_k and the commands sent."""

    def __init__(self, model: SecondOrderModel, ts: float, cfg: ObserverConfig) -> None:
        """``cfg.accel_noise`` (m/s^2 per sample) and ``cfg.dist_noise`` (m/s^3) set the filter's bandwidth."""
        a = np.array([[0.0, 1.0, 0.0], [-model.a1, -model.a2, 1.0], [0.0, 0.0, 0.0]])
        b = np.array([[0.0], [model.b], [0.0]])
        phi, gam = zoh(a, b, ts)
        c = np.array([[1.0, 0.0, 0.0]])
        q = np.diag([0.0, (cfg.accel_noise * ts) ** 2, (cfg.dist_noise * ts) ** 2])
        k = kalman_gain(phi, c, q, ENCODER_VARIANCE)
        self.gain = k.ravel()
        self.phi, self.gam = phi, gam.ravel()
        self._phi = [[float(v) for v in row] for row in phi]
        self._gam = [float(v) for v in gam.ravel()]
        self._k = [float(v) for v in k.ravel()]
        self.delay = int(cfg.delay_samples)
        self.reset()

    def reset(self) -> None:
        self.x = [0.0, 0.0, 0.0]            # prior x_{k|k-1}
        self._post = (0.0, 0.0, 0.0)        # posterior x_{k|k}
        self.started = False
        self._sent: deque[float] = deque([0.0] * self.delay)   # commands not yet acting

    def update(self, y: float) -> tuple[float, float]:
        """Correct with y_k and predict to k + delay; returns (x1, x2) there."""
        x0, x1, x2 = self.x
        if not self.started:
            x0, self.started = y, True
        k = self._k
        inn = y - x0
        x0 += k[0] * inn
        x1 += k[1] * inn
        x2 += k[2] * inn
        self._post = (x0, x1, x2)
        phi, g = self._phi, self._gam
        sent = self._sent
        # the command acting during [t_k, t_k+1) was sent ``delay`` samples ago
        for i in range(self.delay):
            u = sent[i]
            x0, x1, x2 = (phi[0][0] * x0 + phi[0][1] * x1 + phi[0][2] * x2 + g[0] * u,
                          phi[1][0] * x0 + phi[1][1] * x1 + phi[1][2] * x2 + g[1] * u,
                          x2)
            if i == 0:
                self._next = (x0, x1, x2)
        return x0, x1

    def hold_last(self, u_held: float) -> None:
        """The command just committed reached the drive after its latch: ``u_held`` (what the DAC had) acted over
        its interval instead (issue 12; the controller's own latency measure says so)."""
        if self.delay:
            self._sent[-1] = u_held
        else:
            self._prior_from_post(u_held)

    def commit(self, u: float) -> None:
        """Record the command sent at sample k (it acts from k + delay); advance the prior."""
        if self.delay:
            self._sent.append(u)
            self.x = list(self._next)
            self._sent.popleft()
        else:
            self._prior_from_post(u)

    def _prior_from_post(self, u: float) -> None:
        """Delay 0: the prior x_{k+1|k} from the posterior with ``u`` acting over [t_k, t_k+1)."""
        x0, x1, x2 = self._post
        phi, g = self._phi, self._gam
        self.x = [phi[0][0] * x0 + phi[0][1] * x1 + phi[0][2] * x2 + g[0] * u,
                  phi[1][0] * x0 + phi[1][1] * x1 + phi[1][2] * x2 + g[1] * u,
                  x2]

    def coast(self, n: int, u: float | Sequence[float]) -> None:
        """n samples without a measurement while the DAC held ``u`` (or put out ``u[i]`` at the i-th of them, a
        drive's ``dac.on_missing`` extrapolate): advance the prior open-loop.

        The model of eq. (4) (the same ZOH as :meth:`commit`) is run through the open-loop interval
        with the commands known to have acted (those still in flight, then ``u``), so the law
        re-enters (:mod:`fts_control.core.reentry`) from a current estimate, not a stale one.
        """
        if n <= 0 or not self.started:
            return
        phi, g = self._phi, self._gam
        x0, x1, x2 = self.x
        sent, delay = self._sent, self.delay
        seq = None if isinstance(u, (int, float)) else u
        for i in range(int(n)):
            ui = u if seq is None else seq[i]
            ua = sent[0] if delay else ui
            x0, x1 = (phi[0][0] * x0 + phi[0][1] * x1 + phi[0][2] * x2 + g[0] * ua,
                      phi[1][0] * x0 + phi[1][1] * x1 + phi[1][2] * x2 + g[1] * ua)
            if delay:
                sent.append(ui)
                sent.popleft()
        self.x = [x0, x1, x2]

    def resized(self, delay: int, u_last: float) -> "DelayPredictor":
        """A copy that predicts across ``delay`` samples, from this one's state after a :meth:`commit`.

        The rig was found to delay its commands by ``delay`` samples (core/delay_check.py): the commands in flight
        are this one's, the oldest repeated in front for a longer delay (``u_last``, the last committed, where this
        one has none), the newest kept for a shorter one.  The prior is kept as it is: the law re-enters from it
        (core/reentry.py), so the small error of the change is the re-entry's, not a bump."""
        new = copy.copy(self)
        new.delay = d = int(delay)
        sent = list(self._sent) if self.delay else [float(u_last)]
        sent = [sent[0]] * max(0, d - len(sent)) + sent
        new._sent = deque(sent[len(sent) - d:] if d else [])
        new.x = list(self.x)
        return new

    @property
    def estimate(self) -> tuple[float, float, float]:
        """The filtered estimate x_{k|k} = (y, y', d) at the last sample: m, m/s, m/s^2."""
        return self._post

    @property
    def disturbance(self) -> float:
        return self.x[2]
