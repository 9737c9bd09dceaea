"""The simulated plant: hysteresis loop width, quantisation, determinism, continuity, spindle."""
import math

import numpy as np
import pytest

from fts_control.core import params as P
from fts_sim.plant import BoucWen, FtsPlant
from fts_sim.spindle import Spindle


def loop_width(bw: BoucWen, amplitude: float) -> float:
    t = np.arange(0, 0.2, 1e-4)
    u = amplitude * np.sin(2 * np.pi * 40 * t)
    out = np.array([bw.step(float(x)) for x in u])
    keep = t > 0.1
    u, out = u[keep], out[keep]
    up = np.gradient(u) > 0
    grid = np.linspace(-0.8 * amplitude, 0.8 * amplitude, 50)
    asc = np.interp(grid, *zip(*sorted(zip(u[up], out[up]))))
    desc = np.interp(grid, *zip(*sorted(zip(u[~up], out[~up]))))
    return float(np.max(np.abs(asc - desc)) / (out.max() - out.min()))


def test_hysteresis_loop_is_about_12_percent_of_stroke():
    p = P.load("nominal")
    bw = BoucWen(p["hysteresis.alpha"], p["hysteresis.beta"], p["hysteresis.gamma"])
    # 20 um peak needs about 2.2 V through 9.24 um/V
    width = loop_width(bw, 2.2)
    assert 0.10 <= width <= 0.14


def test_bouc_wen_survives_full_scale_steps():
    bw = BoucWen(0.27, 0.5, 0.1)
    for u in [10.0, -10.0] * 50:
        assert math.isfinite(bw.step(u))
    assert abs(bw.h) < 1.0


def test_quantisation_of_encoder_and_dac():
    p = P.load("nominal")
    plant = FtsPlant(p)
    for _ in range(200):
        plant.apply(1.0)
        y = plant.measure()
        assert abs(y / 1.2e-9 - round(y / 1.2e-9)) < 1e-6
    step = 20.0 / 2 ** 16
    for u in [0.00001, 1.23456, -3.3, 9.99999]:
        v = plant.dac(u)
        assert abs(v / step - round(v / step)) < 1e-9 and abs(v - u) <= step / 2 + 1e-12
    assert plant.dac(25.0) == pytest.approx(10.0) and plant.dac(-25.0) == pytest.approx(-10.0)
    assert plant.dac(float("nan")) == 0.0


def test_deterministic_for_a_seed_and_different_for_another():
    def run(seed):
        p = P.load("async_disturbance", overrides={"seed": seed})
        plant = FtsPlant(p)
        out = []
        for _ in range(3000):
            out.append(plant.measure())
            plant.apply(0.5)
        return out
    assert run(3) == run(3)
    assert run(3) != run(4)


def test_one_sample_computation_delay():
    p = P.load("nominal", overrides={"hysteresis.enabled": False, "cutting.enabled": False,
                                     "sensor.noise_rms": 0.0, "hf_mode.enabled": False})
    plant = FtsPlant(p)
    plant.apply(1.0)                         # acts one sample late
    assert plant.y_true == 0.0
    plant.apply(0.0)
    assert plant.y_true > 0.0


def test_spindle_angle_closed_form_and_revolutions():
    sp = Spindle(120.0, 0.0, 0.0)
    sp.advance_to(0.5 * 3 + 0.125)           # 3.25 revolutions at 2 rev/s
    assert sp.revolution == 3 and sp.theta == pytest.approx(math.pi / 2)
    rip = Spindle(120.0, 0.05, 0.7)
    rip.advance_to(10.0)
    # mean speed is unchanged by a sinusoidal ripple: after whole ripple periods the angle is exact
    rip2 = Spindle(120.0, 0.05, 0.5)
    rip2.advance_to(10.0)
    assert rip2.total_angle == pytest.approx(4 * math.pi * 10.0, rel=1e-12)
    sp.set_rpm(60.0, 2.0)
    a = sp.total_angle
    sp.advance_to(3.0)
    assert sp.total_angle - a == pytest.approx(2 * math.pi)


def test_plant_is_not_reset_between_iterations():
    p = P.load("nominal")
    plant = FtsPlant(p)
    while plant.spindle.revolution < 1:
        plant.apply(1.0)
    assert plant.k == 5000 and plant.y_true != 0.0   # the state carries over the boundary


def test_phase_extrapolation_with_speed_ripple_is_sub_nanometre():
    """200 Hz phase messages, second-order extrapolation, +-5 % ripple: theta error < 1e-6 rad."""
    from fts_control.core.spindle_phase import PhaseTracker
    sp, tr, worst = Spindle(120.0, 0.05, 0.7), PhaseTracker(), 0.0
    for k in range(40000):
        sp.advance_to(k * 1e-4)
        if k % 50 == 0:
            tr.update(sp.theta, sp.omega, k * 100_000)
        assert tr.select(k * 100_000)
        d = (tr.at(k * 100_000) - sp.theta + math.pi) % (2 * math.pi) - math.pi
        if k > 100:
            worst = max(worst, abs(d))
    assert worst < 1e-6


@pytest.mark.parametrize("delay", [1, 2])
def test_an_interval_prepared_ahead_gives_the_same_numbers_to_the_bit(delay):
    """FtsPlant.prepare (the composed drive's: the next interval right after a command) changes no number: the
    same arithmetic, the noise of the sensor and of the force drawn in the same order, a speed change in between
    (set_rpm: the force at t_k's angle, which it keeps) included; a plant without a delay computes nothing."""
    over = {"plant.delay_samples": delay, "seed": 7, "sensor.noise_rms": 2e-9, "spindle.ripple": 0.05}
    plain = FtsPlant(P.load("async_disturbance", overrides=over))
    ahead = FtsPlant(P.load("async_disturbance", overrides=over))
    assert plain.hyst is not None and plain.n == 4 and plain.disturbance.noise
    u = 0.0
    for k in range(20000):                       # ~10 000 draws each: both noise buffers refilled
        out = []
        for plant in (plain, ahead):
            y = plant.measure()
            if plant is ahead:
                assert plant.prepare()
                assert plant.prepare()           # once computed, not again (no second draw)
            if k == 9000:
                plant.spindle.set_rpm(2600.0, plant.t)
            plant.apply(u)
            out.append((y, plant.u_applied, plant.hyst.h, plant.spindle.theta, plant.spindle.omega, *plant.x))
        assert out[0] == out[1], k
        u = 3.0 * math.sin(2e-3 * k) + (8.0 if k % 997 == 0 else 0.0)   # with steps the hysteresis sub-steps
    none = FtsPlant(P.load("nominal", overrides={"plant.delay_samples": 0}))
    assert not none.prepare() and none._ahead is None
