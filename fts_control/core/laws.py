"""The feedback laws of the paper: PID, SMC (eq. 6-9, 13) and ASMC (eq. 10-12).

Sign convention, one for the whole package: the tracking error is
**e = y - y_d** (paper eq. 5).  The paper's ILC section uses the opposite sign
(eq. 21, e = y_d - y); :mod:`fts_control.core.ilc` rewrites eq. (26) in this
convention (its K_P, K_D terms change sign), so the learned signal is the same.

Every law has ``step(x1, x2, yd, vd, ad) -> u``: the position and velocity
estimate (x1, x2 of eq. 4, m and m/s), the reference and its first two time
derivatives (m, m/s, m/s^2); u is the DAC voltage before the output clamp.
``hold`` is set by the caller while the output is clamped: integrators and the
adaptive gain then stand still (anti-windup).  The per-sample path is plain
Python floats: a numpy scalar operation costs ~8 us, float maths < 1 us.
"""
from __future__ import annotations

from typing import Any, Mapping

from .model import SecondOrderModel


class Pid:
    """PID with the model's feed-forward, the paper's baseline (§5.3.1).

    u = u_ff - (kp e + ki int e + kd e'), u_ff = (a1 yd + a2 yd' + yd'') / b.
    e' uses the low-passed velocity estimate (a filtered derivative); the
    integral term is clamped to +-i_clamp volts and stops while the output is
    clamped (``hold``).  Without the feed-forward, no PID gain that this
    resonant plant tolerates tracks a 40 Hz path to better than a few um.
    """

    __slots__ = ("kp", "ki", "kd", "feedforward", "i_clamp", "a1", "a2", "inv_b", "ts", "i_term", "hold", "e")

    def __init__(self, model: SecondOrderModel, ts: float, kp: float, ki: float, kd: float,
                 feedforward: bool = True, i_clamp: float = 5.0) -> None:
        self.a1, self.a2, self.inv_b, self.ts = model.a1, model.a2, 1.0 / model.b, ts
        self.kp, self.ki, self.kd, self.feedforward, self.i_clamp = kp, ki, kd, feedforward, i_clamp
        self.reset()

    def reset(self) -> None:
        self.i_term = 0.0   # ki * int e dt, in volts
        self.hold = False
        self.e = 0.0

    def step(self, x1: float, x2: float, yd: float, vd: float, ad: float) -> float:
        e = x1 - yd
        self.e = e
        if not self.hold:
            i = self.i_term + self.ki * e * self.ts
            c = self.i_clamp
            self.i_term = c if i > c else (-c if i < -c else i)
        u = -(self.kp * e + self.i_term + self.kd * (x2 - vd))
        if self.feedforward:
            u += (self.a1 * yd + self.a2 * vd + ad) * self.inv_b
        return u


class Smc:
    """Sliding mode control with a PID sliding surface.

    sigma = e' + lambda1 e + lambda2 int e            (eq. 6)
    u_eq  = [a1 x1 + a2 x2 + yd'' - lambda1 (x2 - yd') - lambda2 (x1 - yd)] / b   (eq. 8)
    u_sw  = [-eta sat(sigma/Delta) - k_n sigma] / b     (eq. 9 with eq. 13's boundary layer)
    u     = u_eq + u_sw                                 (eq. 7)

    Substituted into eq. (4): sigma' = -k_n sigma - eta sat(sigma/Delta) + f, so
    e = s / ((s + k) (s^2 + lambda1 s + lambda2)) f with k = k_n + eta/Delta in
    the layer.  The surface integral is clamped (``integral_clamp``, m s) and
    stops while the output is clamped.
    """

    __slots__ = ("a1", "a2", "b", "inv_b", "ts", "lambda1", "lambda2", "k_n", "eta", "boundary",
                 "integral_clamp", "integral", "sigma", "hold", "e")

    def __init__(self, model: SecondOrderModel, ts: float, lambda1: float, lambda2: float, k_n: float,
                 eta: float, boundary: float, integral_clamp: float) -> None:
        self.a1, self.a2, self.b, self.inv_b, self.ts = model.a1, model.a2, model.b, 1.0 / model.b, ts
        self.lambda1, self.lambda2, self.k_n, self.eta = lambda1, lambda2, k_n, eta
        self.boundary, self.integral_clamp = boundary, integral_clamp
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0   # int e dt, m s
        self.sigma = 0.0
        self.hold = False
        self.e = 0.0

    def _surface(self, x1: float, x2: float, yd: float, vd: float) -> tuple[float, float, float]:
        e = x1 - yd
        de = x2 - vd
        if not self.hold:
            i = self.integral + e * self.ts
            c = self.integral_clamp
            self.integral = c if i > c else (-c if i < -c else i)
        sigma = de + self.lambda1 * e + self.lambda2 * self.integral
        self.sigma = sigma
        self.e = e
        return e, de, sigma

    def _sat(self, sigma: float) -> float:
        r = sigma / self.boundary
        return 1.0 if r > 1.0 else (-1.0 if r < -1.0 else r)

    def step(self, x1: float, x2: float, yd: float, vd: float, ad: float) -> float:
        e, de, sigma = self._surface(x1, x2, yd, vd)
        acc = self.a1 * x1 + self.a2 * x2 + ad - self.lambda1 * de - self.lambda2 * e
        acc -= self.eta * self._sat(sigma) + self.k_n * sigma
        return acc * self.inv_b


class Asmc(Smc):
    """Adaptive SMC: eq. (11) with eta replaced by eta_hat, adapted by eq. (10)
    with the dead zone of eq. (12):

        eta_hat' = phi |sigma|  if |e| > epsilon,  else 0,

    and bounded: 0 <= eta_hat <= eta_max.  Without the bound, eq. (10) integrates
    sensor noise for ever (the paper's own remark before eq. 12 is only half of
    the cure), eta_hat/Delta grows past what the sampled loop tolerates and the
    loop chatters.  eta_hat stands still while the output is clamped.
    """

    __slots__ = ("phi", "epsilon", "eta_max", "eta0", "eta_hat", "adapt")

    def __init__(self, model: SecondOrderModel, ts: float, lambda1: float, lambda2: float, k_n: float,
                 eta: float, boundary: float, integral_clamp: float, phi: float, epsilon: float,
                 eta_max: float) -> None:
        self.phi, self.epsilon, self.eta_max, self.eta0 = phi, epsilon, eta_max, min(eta, eta_max)
        self.adapt = True
        super().__init__(model, ts, lambda1, lambda2, k_n, eta, boundary, integral_clamp)

    def reset(self) -> None:
        super().reset()
        self.eta_hat = self.eta0

    def step(self, x1: float, x2: float, yd: float, vd: float, ad: float) -> float:
        e, de, sigma = self._surface(x1, x2, yd, vd)
        if self.adapt and not self.hold and (e > self.epsilon or e < -self.epsilon):
            eh = self.eta_hat + self.phi * (sigma if sigma > 0.0 else -sigma) * self.ts
            self.eta_hat = eh if eh < self.eta_max else self.eta_max
        acc = self.a1 * x1 + self.a2 * x2 + ad - self.lambda1 * de - self.lambda2 * e
        acc -= self.eta_hat * self._sat(sigma) + self.k_n * sigma
        return acc * self.inv_b


def build(law: str, p: Mapping[str, Any]) -> Pid | Smc | Asmc:
    """The feedback law named ``law`` with the gains in ``p`` (ILC-ASMC uses ASMC)."""
    model = SecondOrderModel(p["model.a1"], p["model.a2"], p["model.b"])
    ts = p["sample_time"]
    if law == "pid":
        return Pid(model, ts, p["pid.kp"], p["pid.ki"], p["pid.kd"], p["pid.feedforward"], p["pid.i_clamp"])
    smc = dict(lambda1=p["smc.lambda1"], lambda2=p["smc.lambda2"], k_n=p["smc.k_n"], eta=p["smc.eta"],
               boundary=p["smc.boundary"], integral_clamp=p["smc.integral_clamp"])
    if law == "smc":
        return Smc(model, ts, **smc)
    if law in ("asmc", "ilc_asmc"):
        return Asmc(model, ts, **smc, phi=p["asmc.phi"], epsilon=p["asmc.epsilon"], eta_max=p["asmc.eta_max"])
    raise ValueError(f"unknown law {law!r}: expected pid, smc, asmc or ilc_asmc")
