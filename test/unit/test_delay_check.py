"""Is an oscillation the rig's computation delay (core/delay_check.py), and the predictor resized across it."""
import pytest

from fts_control.core import params as P
from fts_control.core.config import ModelConfig, ObserverConfig
from fts_control.core.delay_check import MATCH, NEAR, explaining_delay
from fts_control.core.learning_filter import SlidingLaw
from fts_control.core.observer import DelayPredictor

TS = 1e-4


@pytest.fixture
def rig():
    p = P.load("nominal")
    law = SlidingLaw(p["smc.lambda1"], p["smc.lambda2"], p["smc.k_n"])     # eta_hat 0: the start of a run
    model = ModelConfig.from_params(p).model
    return model, DelayPredictor(model, TS, ObserverConfig.from_params(p)), law


def test_two_samples_explain_the_610_hz_oscillation(rig):
    """The grid's delay-2 point oscillated at 612 Hz under a predictor for one sample: the model on two samples
    of delay is all but unstable near there (0.990 at 674 Hz at eta_hat 0; 1.007 at 689 Hz at the verdict's),
    on one it is clearly stable, predicting across two it is clearly stable again."""
    model, obs, law = rig
    v = explaining_delay(model, TS, obs, law, None, 612.0, 2)
    assert v.delay == 2, v
    (dc0, dp0, rho0, _), (dc1, dp1, rho1, f1), (dc2, dp2, rho2, _) = v.tried
    assert (dc0, dp0) == (1, 1) and rho0 < NEAR
    assert (dc1, dp1) == (1, 2) and NEAR <= rho1 < 1.0 and abs(f1 - 612.0) <= MATCH * 612.0
    assert (dc2, dp2) == (2, 2) and rho2 < NEAR


def test_an_oscillation_elsewhere_or_of_the_gains_is_not_the_delay(rig):
    model, obs, law = rig
    assert explaining_delay(model, TS, obs, law, None, 200.0, 2).delay is None       # no pole near 200 Hz
    assert explaining_delay(model, TS, obs, law, None, 612.0, 0) == (None, ())        # the search off
    hot = law._replace(k=law.k * 20.0)                                                # unstable on its own delay
    v = explaining_delay(model, TS, obs, hot, None, 612.0, 2)
    assert v.delay is None and len(v.tried) == 1 and v.tried[0][2] >= NEAR


@pytest.mark.parametrize("d_from, d_to, sent, want", [
    (1, 2, [3.0], [3.0, 3.0]),          # longer: the oldest in flight repeated in front
    (2, 3, [1.0, 2.0], [1.0, 1.0, 2.0]),
    (2, 1, [1.0, 2.0], [2.0]),          # shorter: the newest kept
    (0, 2, [], [7.0, 7.0]),             # none in flight: the last committed
    (1, 0, [3.0], []),
])
def test_the_predictor_resized_keeps_its_state_and_the_commands_in_flight(rig, d_from, d_to, sent, want):
    model, base, _ = rig
    obs = base.resized(d_from, 0.0)
    obs.update(1e-6)
    for u in (sent or [7.0]):
        obs.commit(u)
    before = list(obs._sent)
    new = obs.resized(d_to, 7.0)
    assert new.delay == d_to and list(new._sent) == want and list(obs._sent) == before     # the old one unchanged
    assert new.x == obs.x and new.x is not obs.x and new.estimate == obs.estimate and new.started


def test_resized_to_its_own_delay_it_predicts_as_before(rig):
    _, a, _ = rig
    for k in range(20):
        a.update(1e-7 * k)
        a.commit(0.01 * k)
    b = a.resized(a.delay, 0.19)
    for k in range(20, 40):
        assert a.update(1e-7 * k) == b.update(1e-7 * k)
        a.commit(0.01 * k)
        b.commit(0.01 * k)
