"""Each law's step against values computed by hand from the paper's equations."""
import math

import pytest

from fts_control.core import params as P
from fts_control.core.config import AsmcGains, PidGains, SmcGains
from fts_control.core.laws import Asmc, Pid, Smc, build
from fts_control.core.model import PAPER_MODEL

M = PAPER_MODEL
TS = 1e-4
# an arbitrary state and reference (m, m/s, m/s^2)
X1, X2, YD, VD, AD = 1.0e-6, 2.0e-3, 1.2e-6, 1.5e-3, -3.0


def test_smc_equations_6_to_9_and_13():
    law = Smc(M, TS, SmcGains(lambda1=4000.0, lambda2=4.0e6, k_n=1500.0, eta=2.5, boundary=5e-3,
                              integral_clamp=1.0))
    u = law.step(X1, X2, YD, VD, AD)
    e, de = X1 - YD, X2 - VD
    integral = e * TS                                        # first step of int e dt
    sigma = de + 4000.0 * e + 4.0e6 * integral               # eq. (6)
    u_eq = (M.a1 * X1 + M.a2 * X2 + AD - 4000.0 * (X2 - VD) - 4.0e6 * (X1 - YD)) / M.b   # eq. (8)
    sat = max(-1.0, min(1.0, sigma / 5e-3))                  # eq. (13)
    u_sw = (-2.5 * sat - 1500.0 * sigma) / M.b               # eq. (9)
    assert law.sigma == pytest.approx(sigma, rel=1e-12)
    assert u == pytest.approx(u_eq + u_sw, rel=1e-12)        # eq. (7)


def test_smc_sign_switch_outside_boundary_layer():
    law = Smc(M, TS, SmcGains(lambda1=500.0, lambda2=0.3, k_n=0.0, eta=1.0, boundary=1e-9, integral_clamp=1.0))
    u_pos = law.step(1e-6, 0.0, 0.0, 0.0, 0.0)               # sigma > 0: -eta sgn(sigma)
    law.reset()
    u_ref = (M.a1 * 1e-6 - 500.0 * 0.0 - 0.3 * 1e-6) / M.b
    assert u_pos == pytest.approx(u_ref - 1.0 / M.b, rel=1e-9)


def test_asmc_adaptation_eq_10_with_dead_zone_eq_12_and_bound():
    law = Asmc(M, TS, AsmcGains(lambda1=4000.0, lambda2=0.0, k_n=0.0, eta=1.0, boundary=5e-3, integral_clamp=1.0,
                                phi=1e4, epsilon=20e-9, eta_max=1.2))
    law.step(1e-6, 0.0, 0.0, 0.0, 0.0)                      # |e| = 1 um > eps: adapts
    sigma = 4000.0 * 1e-6
    assert law.eta_hat == pytest.approx(1.0 + 1e4 * abs(sigma) * TS)
    before = law.eta_hat
    law.step(1e-8, 0.0, 0.0, 0.0, 0.0)                      # |e| = 10 nm < eps: eta_hat stands still
    assert law.eta_hat == before
    for _ in range(10000):
        law.step(1e-3, 0.0, 0.0, 0.0, 0.0)
    assert law.eta_hat == 1.2                               # bounded


def test_asmc_holds_while_saturated():
    law = Asmc(M, TS, AsmcGains(lambda1=4000.0, lambda2=4e6, k_n=0.0, eta=1.0, boundary=5e-3, integral_clamp=1.0,
                                phi=1e4, epsilon=0.0, eta_max=100.0))
    law.step(1e-6, 0.0, 0.0, 0.0, 0.0, hold=True)
    assert law.eta_hat == 1.0 and law.integral == 0.0
    law.step(1e-6, 0.0, 0.0, 0.0, 0.0)
    assert law.eta_hat > 1.0 and law.integral == 1e-6 * TS


def test_pid_with_feedforward_and_clamped_integral():
    pid = Pid(M, TS, PidGains(kp=3e5, ki=2e8, kd=200.0, feedforward=True, i_clamp=1e-3))
    u = pid.step(X1, X2, YD, VD, AD)
    e = X1 - YD
    i_term = max(-1e-3, min(1e-3, 2e8 * e * TS))
    ff = (M.a1 * YD + M.a2 * VD + AD) / M.b
    assert u == pytest.approx(ff - (3e5 * e + i_term + 200.0 * (X2 - VD)), rel=1e-12)
    for _ in range(1000):
        pid.step(1e-3, 0.0, 0.0, 0.0, 0.0)
    assert pid.i_term == pytest.approx(1e-3)                # anti-windup clamp


def test_every_law_pushes_against_the_error():
    """e = y - y_d > 0 (tool too far out) must lower the voltage, for every law (one sign convention)."""
    laws = [Pid(M, TS, PidGains(3e5, 2e8, 200.0, True, 5.0)),
            Smc(M, TS, SmcGains(4000.0, 4e6, 1500.0, 2.5, 5e-3, 1e-5)),
            Asmc(M, TS, AsmcGains(4000.0, 4e6, 1500.0, 2.5, 5e-3, 1e-5, 1e4, 2e-8, 15.0))]
    for law in laws:
        u0 = law.step(0.0, 0.0, 0.0, 0.0, 0.0)
        law.reset()
        u1 = law.step(1e-7, 0.0, 0.0, 0.0, 0.0)
        assert u1 < u0, type(law).__name__
        assert math.isfinite(u1)


@pytest.mark.parametrize("law", P.LAWS)
def test_live_set_gains_equals_a_fresh_build(law):
    """Gains taken live (set_gains from the view) leave the law as a fresh build with those gains would be."""
    old = P.load("nominal", overrides={"law": law})
    new = P.load("nominal", overrides={"law": law, "pid.kp": 2e5, "pid.feedforward": False, "smc.lambda1": 3000.0,
                                       "smc.eta": 3.0, "asmc.phi": 5e3, "asmc.eta_max": 10.0})
    live, fresh = build(law, old), build(law, new)
    live.set_gains(type(live).Gains.from_params(new))
    assert live.gains == fresh.gains == type(fresh).Gains.from_params(new)
    # every attribute alike but the adapted eta_hat: learned state, kept across a retune (within eta_max)
    slots = [n for cls in type(live).__mro__ for n in getattr(cls, "__slots__", ()) if n != "eta_hat"]
    assert {n: getattr(live, n) for n in slots} == {n: getattr(fresh, n) for n in slots}
    if isinstance(live, Asmc):
        live.reset_adaptation()
        fresh.reset_adaptation()
    for k in range(50):                                          # and they step alike
        x = 1e-7 * math.sin(0.3 * k)
        assert live.step(x, 1e-3, 0.0, 0.0, 0.0) == fresh.step(x, 1e-3, 0.0, 0.0, 0.0)


def test_live_eta_max_lowered_clips_eta_hat():
    p = P.load("nominal", overrides={"law": "asmc"})
    law = build("asmc", p)
    law.eta_hat = 14.0
    law.set_gains(AsmcGains.from_params(P.load("nominal", overrides={"law": "asmc", "asmc.eta_max": 5.0})))
    assert law.eta_hat == 5.0 and law.eta0 == 2.5
