"""Bumpless re-entry: the law's reference is re-based on the measured state after an open-loop interval.

Why (issue 9).  The output stage (:mod:`fts_control.core.output_stage`) is inside the
feedback loop, and its held output ``u_{k-1}`` is state the laws do not know about.
After 60-120 samples without feedback (a gap, a burst of rejected samples answered
with the held output) the reference has moved on, e jumps by tens of um, and the
sliding law of eq. (7) with k = k_n + eta_hat/Delta (eq. 9, 13) asks for tens of
volts: the slew limiter turns into a relay driving the plant's integrator, and the
loop locks into a permanent limit cycle at the slew limit.

The fix, each piece a no-op while nothing limits (nominal figures are unchanged):

* :class:`ReentryBlend`: the law is given the reference y_d + r, y_d' + r', y_d'' + r''
  (eq. 5-8 with z(theta) shifted), r(t) a quintic from (r0, r0', r0'') to (0, 0, 0)
  over ``T_b`` (``reentry.blend_time``): an achievable path back to z(theta);
* :func:`rebase`: r0, r0', r0'' chosen so that *at this sample*, in the law's own frame,
  e = 0, e' = 0 and the law's request (eq. 7 plus u_ILC/b of eq. 22) equals the output
  actually on the DAC, u_out.  For SMC/ASMC, with sigma_r = lambda2 int e (eq. 6 at e = e' = 0):

      r0 = x1 - y_d,  r0' = x2 - y_d',
      r0'' = b u_out - u_ILC - a1 x1 - a2 x2 - y_d'' + eta sat(sigma_r / Delta) + k_n sigma_r

  (eq. 7-9 solved for y_d''; eta_hat of eq. 10 for ASMC); for the PID with the model's
  feed-forward r0'' = b (u_out + i_term) - a1 x1 - a2 x2 - y_d'' - u_ILC, without it the
  proportional term absorbs the offset (r0 += (u_out + i_term - u_ILC/b) / kp);
* the controller re-bases (a) on every sample whose output was limited (clamp or slew:
  back-calculation of the limiter into the law's reference, so that the limiter never
  holds memory the law does not know about; this also ends a lock already under way),
  (b) at the first sample after any open-loop interval (gap, rejected burst, reset_fault,
  reactivation, live change of a gain or limit), the observer having been coasted through
  the missed samples with the held output (:meth:`DelayPredictor.coast`).

An iteration with a re-entry or a limited sample is not learned from (its error is a
transient, not the plant's repeatable behaviour), and an ILC update whose learned signal
would need more than ``ilc.max_authority`` volts (max |u_ILC| / b) is refused.
"""
from __future__ import annotations

from . import laws

#: why a blend was started: after an open-loop interval, or by a limited sample
REENTRY, LIMIT = "reentry", "limit"


class ReentryBlend:
    """r(t) = sum c_i t^i, i = 0..5, from (r0, r0', r0'') at t = 0 to (0, 0, 0) at t = T (C2 at both ends)."""

    __slots__ = ("ts", "T", "n", "k", "active", "c", "kind", "starts")

    def __init__(self, ts: float, T: float) -> None:
        if not (ts > 0.0 and T > 0.0):
            raise ValueError(f"ReentryBlend: need ts > 0 and T > 0, got {ts}, {T}")
        self.ts, self.T = float(ts), float(T)
        self.n = max(1, int(round(T / ts)))     # samples until the blend is over
        self.k = 0
        self.active = False
        self.c = (0.0,) * 6
        self.kind = ""
        self.starts = 0

    def start(self, r0: float, dr0: float, ddr0: float, kind: str = REENTRY) -> None:
        """The quintic with r(0) = r0, r'(0) = dr0, r''(0) = ddr0 and r, r', r'' = 0 at T."""
        T = self.T
        c3 = (-20.0 * r0 - 12.0 * dr0 * T - 3.0 * ddr0 * T * T) / (2.0 * T ** 3)
        c4 = (30.0 * r0 + 16.0 * dr0 * T + 3.0 * ddr0 * T * T) / (2.0 * T ** 4)
        c5 = (-12.0 * r0 - 6.0 * dr0 * T - ddr0 * T * T) / (2.0 * T ** 5)
        self.c = (r0, dr0, 0.5 * ddr0, c3, c4, c5)
        self.k = 0
        self.active = True
        self.kind = kind
        self.starts += 1

    def cancel(self) -> None:
        self.active = False
        self.kind = ""

    def eval(self, dt: float = 0.0) -> tuple[float, float, float]:
        """(r, r', r'') at ``dt`` after the current sample (m, m/s, m/s^2); zero once past T."""
        t = self.k * self.ts + dt
        if not self.active or t >= self.T:
            return 0.0, 0.0, 0.0
        c0, c1, c2, c3, c4, c5 = self.c
        r = c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * c5))))
        dr = c1 + t * (2.0 * c2 + t * (3.0 * c3 + t * (4.0 * c4 + t * 5.0 * c5)))
        ddr = 2.0 * c2 + t * (6.0 * c3 + t * (12.0 * c4 + t * 20.0 * c5))
        return r, dr, ddr

    def advance(self) -> None:
        """One sample on; the blend ends after ``n`` samples."""
        if self.active:
            self.k += 1
            if self.k >= self.n:
                self.active = False
                self.kind = ""


def rebase(law: laws.Pid | laws.Smc | laws.Asmc, b: float, u_out: float, x1: float, x2: float,
           yd: float, vd: float, ad: float, u_ilc: float) -> tuple[float, float, float]:
    """(r0, r0', r0'') such that, at this sample, e = e' = 0 and the law's request would be ``u_out``.

    ``x1, x2``: the observer's estimate the law used; ``yd, vd, ad``: the (previewed) reference
    the law was given without the blend; ``u_ilc``: the learned signal of this sample (m/s^2,
    eq. 22); ``b``: the model's input gain (eq. 4).  Uses the law's integrator state as it is
    now (the surface integral of eq. 6, the PID integral term).
    """
    r0, dr0 = x1 - yd, x2 - vd
    if isinstance(law, laws.Pid):
        if law.feedforward:
            # u = -i_term + (a1 (yd+r) + a2 (vd+r') + (ad+r''))/b with e = e' = 0, i.e. yd + r = x1, vd + r' = x2
            ddr0 = b * (u_out + law.i_term) - law.a1 * x1 - law.a2 * x2 - ad - u_ilc
        else:
            kp = law.kp
            if kp > 0.0:
                r0 += (u_out + law.i_term - u_ilc / b) / kp
            ddr0 = 0.0
        return r0, dr0, ddr0
    # eq. (6) with e = e' = 0: sigma_r = lambda2 int e; eq. (7)-(9) solved for the reference's y_d''
    sig = law.lambda2 * law.integral
    eta = law.eta_hat if isinstance(law, laws.Asmc) else law.eta
    ddr0 = b * u_out - u_ilc - law.a1 * x1 - law.a2 * x2 - ad + eta * law._sat(sig) + law.k_n * sig
    return r0, dr0, ddr0
