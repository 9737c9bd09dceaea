"""The one output stage: clamp, slew limit, non-finite hold, and the anti-windup strategies against hand calculation."""
import dataclasses
import math

import pytest

from fts_control.core import params as P
from fts_control.core.config import OutputLimits
from fts_control.core.controller import Controller
from fts_control.core.output_stage import (
    CLAMP,
    NONFINITE,
    NOT_LIMITED,
    SLEW,
    AntiWindup,
    OutputStage,
    holds_integrators,
)

TS = 1e-4
TWO_PI = 2.0 * math.pi


def stage(u_min=-10.0, u_max=10.0, slew=1.0e4, anti_windup="conditional_integration", u0=0.0):
    """1 V per sample at the default slew rate."""
    return OutputStage(OutputLimits(u_min, u_max, slew, anti_windup), TS, u0)


def test_slew_limit_and_clamp_with_their_reasons():
    st = stage()
    assert st.limit(0.5) == (0.5, NOT_LIMITED)
    assert st.limit(5.0) == (1.5, SLEW)                          # 0.5 + 1 V
    assert st.limit(-5.0) == (0.5, SLEW)                         # 1.5 - 1 V
    for _ in range(9):
        st.limit(50.0)
    assert st.u == 9.5
    assert st.limit(50.0) == (10.0, CLAMP)                       # 9.5 + 1 > 10: the range binds
    assert st.limit(10.0) == (10.0, NOT_LIMITED)                 # at the bound exactly: not limited
    assert st.limit(8.9) == (9.0, SLEW)
    assert (st.clamped, st.slewed, st.nonfinite, st.limited) == (1, 12, 0, 13)


def test_clamp_low_side_and_a_request_within_the_slew_but_outside_the_range():
    st = stage(u_min=-1.0, u_max=1.0, u0=-0.5)
    assert st.limit(-1.2) == (-1.0, CLAMP)                       # within one step of -0.5, beyond u_min
    assert st.limit(1.2) == (0.0, SLEW)                          # -1 + 1 V: the slew binds before the range


def test_nonfinite_request_holds_the_last_output():
    st = stage(u0=3.0)
    for bad in (math.nan, math.inf, -math.inf):
        assert st.limit(bad) == (3.0, NONFINITE)
    assert st.nonfinite == 3 and st.u == 3.0
    assert st.limit(3.5) == (3.5, NOT_LIMITED)


def test_narrowed_range_wins_at_once_and_ramp():
    st = stage(u0=8.0)
    st.configure(OutputLimits(-5.0, 5.0, 1.0e4, AntiWindup.CONDITIONAL_INTEGRATION))
    assert st.u == 5.0 and st.limit(9.0) == (5.0, CLAMP)
    assert st.ramp(0.0, 1.0) == 4.0
    assert st.ramp(0.0, 0.25) == 3.75
    assert st.ramp(0.0, 99.0) == 2.75                            # never more than one sample's step
    assert st.ramp(-99.0, 99.0) == 1.75 and st.ramp(math.nan, 1.0) == 1.75


def test_limits_are_validated():
    with pytest.raises(ValueError):
        stage(u_min=1.0, u_max=-1.0)
    with pytest.raises(ValueError):
        stage(slew=0.0)
    with pytest.raises(ValueError):
        stage(anti_windup="back_calculation")                    # not offered (see the module docstring)
    with pytest.raises(P.ParameterError, match="anti_windup"):
        P.load("nominal", overrides={"anti_windup": "clamping"})


def test_the_strategies_as_control_toolbox_names_them():
    assert [a.value for a in AntiWindup] == ["none", "conditional_integration"]
    assert P.SPEC_BY_NAME["anti_windup"].default == "conditional_integration"   # today's behaviour
    assert holds_integrators(AntiWindup.CONDITIONAL_INTEGRATION) == {NOT_LIMITED: False, CLAMP: True, SLEW: True,
                                                                     NONFINITE: True}
    assert holds_integrators(AntiWindup.NONE) == {NOT_LIMITED: False, CLAMP: False, SLEW: False, NONFINITE: True}


def pid_controller(strategy: str) -> Controller:
    """An integral-only PID on a 20 um path, whose output soon reaches u_max = 0.05 V."""
    return Controller(P.load("nominal", overrides={
        "law": "pid", "anti_windup": strategy, "u_max": 0.05, "pid.kp": 0.0, "pid.kd": 0.0, "pid.ki": 2e7,
        "pid.feedforward": False, "pid.i_clamp": 10.0}))


@pytest.mark.parametrize("strategy", ["conditional_integration", "none"])
def test_pid_integral_under_each_strategy_by_hand(strategy):
    """i_k = clamp(i_{k-1} + ki e_k T) unless the sample before was limited and the strategy holds."""
    c = pid_controller(strategy)
    ki, clamp = 2e7, 10.0
    i, hold, held = 0.0, False, 0
    w = 4.0 * math.pi
    for k in range(600):
        theta = (w * k * TS) % TWO_PI
        u = c.step(0.0, theta, w)
        e = c.law.e                                              # the law's e = x1_hat - yd this sample
        if not hold:
            i = max(-clamp, min(clamp, i + ki * e * TS))
        held += hold
        assert c.law.i_term == i, k
        assert u == min(max(-i, -10.0), 0.05)                   # u = -i_term, clamped (no slew: 2 V/sample)
        hold = c.state().limited != NOT_LIMITED and strategy == "conditional_integration"
    assert (held > 0) == (strategy == "conditional_integration")
    assert c.output.clamped > 0


def test_ilc_records_a_limited_sample_only_without_anti_windup():
    got = {}
    for strategy in ("conditional_integration", "none"):
        # the strategy alone: without the bumpless re-entry, which re-bases the reference on a limited sample
        c = Controller(P.load("nominal", overrides={"anti_windup": strategy, "u_max": 0.01,
                                                    "samples_per_iteration": 100, "reference.amplitude": 2e-8,
                                                    "reentry.blend_time": 0.0,
                                                    # eq. 26's law: the model law skips the start-up's samples
                                                    "ilc.law": "pd"}))
        for k in range(50):
            theta = (k * TWO_PI / 100 + 1e-3) % TWO_PI
            c.step(-1e-6, theta, TWO_PI / (100 * TS))            # 1 um short: the law asks for more than 0.01 V
        got[strategy] = (c.output.limited, int(c.ilc.trace()[1].sum()))
    assert got["conditional_integration"] == (50, 0)
    assert got["none"] == (50, 50)


def test_asmc_eta_hat_adapts_while_limited_only_without_anti_windup():
    eta = {}
    for strategy in ("conditional_integration", "none"):
        c = Controller(P.load("nominal", overrides={"law": "asmc", "anti_windup": strategy, "u_max": 0.01}))
        w = 4.0 * math.pi
        for k in range(20):
            c.step(-1e-6, (w * k * TS) % TWO_PI, w)
        eta[strategy] = c.eta_hat
    assert eta["conditional_integration"] < eta["none"]
    assert dataclasses.replace(OutputLimits.from_params(P.defaults()), u_max=0.01).anti_windup \
        is AntiWindup.CONDITIONAL_INTEGRATION
