"""The learning law eq. (26) on synthetic traces, the Q-filter, the lead, angle indexing."""
import math

import numpy as np
import pytest

from fts_control.core.config import IlcGains
from fts_control.core.ilc import IlcMemory, apply_q, q_filter_response

N, DT = 1000, 1e-4


def memory(kp, kd, lambda0, q_cutoff_hz=0.0, lead=0, ki=0.0, q_order=2):
    """A memory with these gains (identity Q and no lead unless given: eq. 26 as written)."""
    return IlcMemory(N, DT, IlcGains(kp=kp, kd=kd, ki=ki, lambda0=lambda0, q_cutoff_hz=q_cutoff_hz,
                                     q_order=q_order, lead_samples=lead))


def fill(mem, e):
    for j, v in enumerate(e):
        mem.record(j, float(v))


def test_update_is_eq_26_in_this_sign_convention():
    mem = memory(kp=2.0e6, kd=300.0, lambda0=0.5)
    t = np.arange(N) * DT
    e = 1e-7 * np.sin(2 * np.pi * 40 * t) + 3e-8 * np.cos(2 * np.pi * 120 * t)
    fill(mem, e)
    assert mem.update()
    de = (np.roll(e, -1) - np.roll(e, 1)) / (2 * DT)
    expected = -np.exp(0.5 * t) * (2.0e6 * e + 300.0 * de)   # u_0 = 0
    assert np.allclose(mem.u, expected, rtol=1e-12, atol=1e-18)
    fill(mem, e)
    mem.update()                                             # u_2 = u_1 + the same increment
    assert np.allclose(mem.u, 2 * expected, rtol=1e-12, atol=1e-18)
    assert mem.iterations == 2


def test_lead_advances_the_increment():
    mem = memory(kp=1.0, kd=0.0, lambda0=0.0, lead=3)
    e = np.zeros(N)
    e[500] = 1.0
    fill(mem, e)
    mem.update()
    assert mem.u[497] == -1.0 and sum(abs(v) for v in mem.u) == 1.0


def test_q_filter_is_zero_phase_and_low_pass():
    w = q_filter_response(N, DT, 500.0, 2)
    assert np.all(w >= 0) and w[0] == 1.0
    t = np.arange(N) * DT
    x = np.sin(2 * np.pi * 100 * t + 0.3)                    # a whole number of periods
    y = apply_q(x, w)
    # same phase: y is x scaled by the real gain 1/(1+(100/500)^4)
    assert np.allclose(y, x / (1 + (100 / 500) ** 4), atol=1e-12)
    imp = np.zeros(N)
    imp[0] = 1.0
    h = apply_q(imp, w)
    assert np.allclose(h[1:], h[1:][::-1], atol=1e-15)       # symmetric impulse response: zero phase
    hi = np.sin(2 * np.pi * 4000 * t)
    assert np.max(np.abs(apply_q(hi, w))) < 0.001
    assert q_filter_response(N, DT, 0.0, 2) is None          # the paper's Q = identity


def test_angle_bins_and_gap_filling():
    mem = memory(kp=1.0, kd=0.0, lambda0=0.0)
    assert mem.bin(0.0) == 0
    assert mem.bin(2 * math.pi * 999.6 / N) == 0             # rounds to the nearest bin, wraps
    assert mem.bin(2 * math.pi * 10 / N) == 10
    e = np.linspace(0, 1, N)
    for j in range(0, N, 2):                                 # half the bins seen (a faster spindle)
        mem.record(j, float(e[j]))
    assert mem.update()
    assert mem.u[1] == pytest.approx(-(e[0] + e[2]) / 2)


def test_unusable_trace_learns_nothing():
    mem = memory(kp=1.0, kd=0.0, lambda0=0.0)
    for j in range(N // 4):
        mem.record(j, 1.0)
    assert not mem.update() and mem.u == [0.0] * N
    fill(mem, [float("nan")] * N)
    assert not mem.update() and mem.iterations == 0
