"""State estimate for the sliding-mode laws: x1, x2 of eq. (4) predicted across the computation delay.

The paper's laws need the velocity x2, which the rig does not measure, at the time
the command will act, which on a sampled rig is one sample after it was computed.
A differentiated, low-passed encoder is noisy and lags by more than a sample;
the lag alone limits how stiff the sliding surface can be.  This is a steady-state
Kalman filter on the controller's own model (eq. 4, discretised exactly like the
plant) augmented with a constant-acceleration disturbance state d, so that model
error, load and hysteresis do not bias x1, x2:

    x = [y, y', d],  x' = [[0, 1, 0], [-a1, -a2, 1], [0, 0, 0]] x + [0, b, 0]^T u

It is a predictor: ``update(y_k, u_applied_k)`` returns x_{k+D|k}, with D the
computation delay, using the commands already sent (which the controller knows).
d is *not* fed back into the law: the law stays the paper's.  Per-sample path in
plain floats (~1 us).
"""
from __future__ import annotations

from collections import deque

import numpy as np

from .model import SecondOrderModel, zoh


def kalman_gain(phi: np.ndarray, c: np.ndarray, q: np.ndarray, r: float, iterations: int = 20000) -> np.ndarray:
    """Steady-state (filter-form) Kalman gain by iterating the discrete Riccati equation."""
    p = np.eye(phi.shape[0]) * 1e-12
    for _ in range(iterations):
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
    def __init__(self, model: SecondOrderModel, ts: float, delay: int, noise_rms: float = 1e-9,
                 accel_noise: float = 2.0, dist_noise: float = 2.0e3) -> None:
        """``accel_noise`` (m/s^2 per sample) and ``dist_noise`` (m/s^2/s) set the filter's bandwidth."""
        a = np.array([[0.0, 1.0, 0.0], [-model.a1, -model.a2, 1.0], [0.0, 0.0, 0.0]])
        b = np.array([[0.0], [model.b], [0.0]])
        phi, gam = zoh(a, b, ts)
        c = np.array([[1.0, 0.0, 0.0]])
        q = np.diag([0.0, (accel_noise * ts) ** 2, (dist_noise * ts) ** 2])
        r = max(noise_rms, 1e-12) ** 2 + (1.2e-9) ** 2 / 12.0
        k = kalman_gain(phi, c, q, r)
        self.gain = k.ravel()
        self.phi, self.gam = phi, gam.ravel()
        self._phi = [[float(v) for v in row] for row in phi]
        self._gam = [float(v) for v in gam.ravel()]
        self._k = [float(v) for v in k.ravel()]
        self.delay = int(delay)
        self.reset()

    def reset(self) -> None:
        self.x = [0.0, 0.0, 0.0]            # prior x_{k|k-1}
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

    def commit(self, u: float) -> None:
        """Record the command sent at sample k (it acts from k + delay); advance the prior."""
        if self.delay:
            self._sent.append(u)
            self.x = list(self._next)
            self._sent.popleft()
        else:
            x0, x1, x2 = self._post
            phi, g = self._phi, self._gam
            self.x = [phi[0][0] * x0 + phi[0][1] * x1 + phi[0][2] * x2 + g[0] * u,
                      phi[1][0] * x0 + phi[1][1] * x1 + phi[1][2] * x2 + g[1] * u,
                      x2]

    def amend(self, u_old: float, u_new: float) -> None:
        """The command sent at this sample was ``u_new``, not ``u_old`` (an outer limiter changed it)."""
        if self.delay:
            self._sent[-1] = u_new
        elif u_old == u_old:
            d = u_new - u_old
            g = self._gam
            self.x[0] += g[0] * d
            self.x[1] += g[1] * d

    @property
    def disturbance(self) -> float:
        return self.x[2]
