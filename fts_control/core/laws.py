"""The feedback laws of the paper: PID, SMC (eq. 6-9, 13) and ASMC (eq. 10-12).

Sign convention, one for the whole package: the tracking error is
**e = y - y_d** (paper eq. 5).  The paper's ILC section uses the opposite sign
(eq. 21, e = y_d - y); :mod:`fts_control.core.ilc` rewrites eq. (26) in this
convention (its K_P, K_D terms change sign), so the learned signal is the same.

Every law has ``step(x1, x2, yd, vd, ad, hold) -> u``: the position and velocity
estimate (x1, x2 of eq. 4, m and m/s), the reference and its first two time
derivatives (m, m/s, m/s^2); u is the voltage requested of the output stage
(:mod:`fts_control.core.output_stage`).  ``hold``: the integrators and the adaptive
gain stand still this sample (the anti-windup verdict of the stage on the last one).

Each law owns its gains: ``Law.Gains`` is the typed view it reads
(:mod:`fts_control.core.config`), ``Law.from_params(p)`` builds it from the validated
parameters and ``set_gains(g)`` takes new ones live, so the name -> attribute mapping
is written once.  The per-sample path is plain Python floats: a numpy scalar
operation costs ~8 us, float maths < 1 us.
"""
from __future__ import annotations

from typing import Any, Mapping

from .config import AsmcGains, ModelConfig, PidGains, SmcGains
from .model import SecondOrderModel


class Pid:
    """PID with the model's feed-forward, the paper's baseline (§5.3.1).

    u = u_ff - (kp e + ki int e + kd e'), u_ff = (a1 yd + a2 yd' + yd'') / b.
    e' uses the low-passed velocity estimate (a filtered derivative); the
    integral term is clamped to +-i_clamp volts and stands still on ``hold``.
    Without the feed-forward, no PID gain that this resonant plant tolerates
    tracks a 40 Hz path to better than a few um.
    """

    __slots__ = ("kp", "ki", "kd", "feedforward", "i_clamp", "a1", "a2", "inv_b", "ts", "i_term", "e", "gains")

    Gains = PidGains

    def __init__(self, model: SecondOrderModel, ts: float, gains: PidGains) -> None:
        self.a1, self.a2, self.inv_b, self.ts = model.a1, model.a2, 1.0 / model.b, ts
        self.set_gains(gains)
        self.reset()

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> Pid:
        return cls(ModelConfig.from_params(p).model, p["sample_time"], cls.Gains.from_params(p))

    def set_gains(self, g: PidGains) -> None:
        """New gains, between samples (live parameters); the integral term is kept."""
        self.gains = g
        self.kp, self.ki, self.kd, self.feedforward, self.i_clamp = g.kp, g.ki, g.kd, g.feedforward, g.i_clamp

    def reset(self) -> None:
        self.i_term = 0.0   # ki * int e dt, in volts
        self.e = 0.0

    def step(self, x1: float, x2: float, yd: float, vd: float, ad: float, hold: bool = False) -> float:
        e = x1 - yd
        self.e = e
        if not hold:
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
    stands still on ``hold``.
    """

    __slots__ = ("a1", "a2", "b", "inv_b", "ts", "lambda1", "lambda2", "k_n", "eta", "boundary",
                 "integral_clamp", "integral", "sigma", "e", "gains")

    Gains = SmcGains

    def __init__(self, model: SecondOrderModel, ts: float, gains: SmcGains) -> None:
        self.a1, self.a2, self.b, self.inv_b, self.ts = model.a1, model.a2, model.b, 1.0 / model.b, ts
        self.set_gains(gains)
        self.reset()

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> Smc:
        return cls(ModelConfig.from_params(p).model, p["sample_time"], cls.Gains.from_params(p))

    def set_gains(self, g: SmcGains) -> None:
        """New gains, between samples (live parameters); the surface integral is kept."""
        self.gains = g
        self.lambda1, self.lambda2, self.k_n, self.eta = g.lambda1, g.lambda2, g.k_n, g.eta
        self.boundary, self.integral_clamp = g.boundary, g.integral_clamp

    def reset(self) -> None:
        """Forget the feedback state (the surface integral)."""
        self.integral = 0.0   # int e dt, m s
        self.sigma = 0.0
        self.e = 0.0

    def _surface(self, x1: float, x2: float, yd: float, vd: float, hold: bool) -> tuple[float, float, float]:
        e = x1 - yd
        de = x2 - vd
        if not hold:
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

    def step(self, x1: float, x2: float, yd: float, vd: float, ad: float, hold: bool = False) -> float:
        e, de, sigma = self._surface(x1, x2, yd, vd, hold)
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
    loop chatters.  eta_hat stands still on ``hold``; :meth:`reset` (the feedback state)
    keeps it, :meth:`reset_adaptation` restarts it.
    """

    __slots__ = ("phi", "epsilon", "eta_max", "eta0", "eta_hat", "adapt")

    Gains = AsmcGains

    def __init__(self, model: SecondOrderModel, ts: float, gains: AsmcGains) -> None:
        self.adapt = True
        super().__init__(model, ts, gains)
        self.reset_adaptation()

    def set_gains(self, g: AsmcGains) -> None:
        """New gains live; eta_hat is kept, within the new eta_max (eta0 = min(eta, eta_max) for a reset)."""
        super().set_gains(g)
        self.phi, self.epsilon, self.eta_max = g.phi, g.epsilon, g.eta_max
        self.eta0 = min(g.eta, g.eta_max)
        eta_hat = getattr(self, "eta_hat", self.eta0)
        self.eta_hat = eta_hat if eta_hat < self.eta_max else self.eta_max

    def reset_adaptation(self) -> None:
        """eta_hat back to its initial value, smc.eta (bounded by eta_max)."""
        self.eta_hat = self.eta0

    def step(self, x1: float, x2: float, yd: float, vd: float, ad: float, hold: bool = False) -> float:
        e, de, sigma = self._surface(x1, x2, yd, vd, hold)
        if self.adapt and not hold and (e > self.epsilon or e < -self.epsilon):
            eh = self.eta_hat + self.phi * (sigma if sigma > 0.0 else -sigma) * self.ts
            self.eta_hat = eh if eh < self.eta_max else self.eta_max
        acc = self.a1 * x1 + self.a2 * x2 + ad - self.lambda1 * de - self.lambda2 * e
        acc -= self.eta_hat * self._sat(sigma) + self.k_n * sigma
        return acc * self.inv_b


LAWS: dict[str, type[Pid] | type[Smc] | type[Asmc]] = {"pid": Pid, "smc": Smc, "asmc": Asmc, "ilc_asmc": Asmc}


def build(law: str, p: Mapping[str, Any]) -> Pid | Smc | Asmc:
    """The feedback law named ``law`` with the gains in ``p`` (ILC-ASMC uses ASMC)."""
    try:
        cls = LAWS[law]
    except KeyError:
        raise ValueError(f"unknown law {law!r}: expected pid, smc, asmc or ilc_asmc") from None
    return cls.from_params(p)
