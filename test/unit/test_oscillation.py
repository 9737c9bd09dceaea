"""The oscillation guard (core/oscillation.py) and what the controller does on its verdicts (issue 13)."""
import math

import numpy as np
import pytest

from fts_control.core import params as P
from fts_control.core.closed_loop import ClosedLoop
from fts_control.core.oscillation import BLOCK, HOLDOFF, OscillationGuard, highpass, peak

TS = 1e-4


def response(c, f_hz):
    b0, b1, b2, a1, a2 = c
    z = np.exp(-2j * np.pi * f_hz * TS)
    return abs((b0 + b1 * z + b2 * z * z) / (1 + a1 * z + a2 * z * z))


def test_highpass_is_a_butterworth_at_its_corner():
    c = highpass(500.0, TS)
    assert response(c, 0.0) == pytest.approx(0.0, abs=1e-12)
    assert response(c, 5000.0) == pytest.approx(1.0, abs=1e-12)
    assert response(c, 500.0) == pytest.approx(1 / math.sqrt(2), rel=1e-9)      # prewarped: exact at f_c
    assert response(c, 40.0) < (40 / 500) ** 2 * 1.01                           # the tool path: 40 dB down
    with pytest.raises(ValueError, match="oscillation.highpass_hz"):
        highpass(6000.0, TS)


def test_peak_finds_a_line_and_not_noise():
    t = np.arange(256) * TS
    f, share = peak(np.sin(2 * np.pi * 4023.0 * t + 0.3), TS)
    assert f == pytest.approx(4023.0, abs=8.0) and share > 0.9
    f, share = peak(np.random.default_rng(1).standard_normal(256), TS)
    assert share < 0.2


def feed(guard, u):
    return [(k, v) for k, x in enumerate(u) if (v := guard.step(float(x))) is not None]


def test_a_growing_oscillation_is_caught_before_the_clamp():
    """An e-fold every 50 samples from 1 mV (the 4 kHz mode at zeta 0.01 under the defaults): the verdict comes
    at the third hot block (the first is at ~0.2 V), far below the 10 V clamp, with its frequency."""
    k = np.arange(3000)
    u = 1e-3 * np.exp(k / 50.0) * np.sin(2 * np.pi * 4000.0 * k * TS) + 2.0 * np.sin(2 * np.pi * 40.0 * k * TS)
    g = OscillationGuard(TS, 0.15, 3, 500.0)
    hits = feed(g, u)
    assert hits, "no verdict"
    at, v = hits[0]
    assert v.freq_hz == pytest.approx(4000.0, abs=10.0) and v.narrow > 0.9
    assert 1e-3 * math.exp(at / 50.0) < 2.0, at
    assert v.sample == at + 1 and g.verdicts == len(hits)
    assert all(b - a >= (HOLDOFF + 1) * BLOCK for (a, _), (b, _) in zip(hits, hits[1:]))   # not one per block


def test_transients_and_the_tool_path_are_not_oscillations():
    """The start-up step (one block of ~0.3 V through the high-pass), a decaying ring, the 40 Hz path at 2 V,
    its hysteresis harmonics and encoder-like noise: no verdict in 20 000 samples; NaN is skipped."""
    rng = np.random.default_rng(2)
    k = np.arange(20000)
    u = 2.0 * np.sin(2 * np.pi * 40.0 * k * TS) + 0.05 * np.sin(2 * np.pi * 680.0 * k * TS)
    u += 0.01 * rng.standard_normal(k.size)
    u[:3000] += 1.5                                                         # a step at the start
    u[5000:5400] += 2.0 * np.exp(-(k[:400]) / 30.0) * np.sin(2 * np.pi * 4000.0 * k[:400] * TS)   # a ring
    u[7000] = math.nan
    g = OscillationGuard(TS, 0.15, 3, 500.0)
    assert feed(g, u) == []


def test_parameters_are_checked():
    with pytest.raises(ValueError, match="threshold_v"):
        OscillationGuard(TS, 0.0, 3, 500.0)
    with pytest.raises(ValueError, match="oscillation.threshold_v"):
        P.load("nominal", overrides={"oscillation.threshold_v": 20.0})


def run(over, iterations=3):
    loop = ClosedLoop(P.load("nominal", overrides=over))
    rms = [r.true.e_rms for r in loop.run(iterations)]
    return loop.controller, rms


def test_an_unidentified_lightly_damped_mode_gets_a_notch():
    """The 4 kHz mode at zeta 0.01, defaults not commissioned: without the guard ILC-ASMC oscillates (> 1 um
    rms); with it one notch at the mode, never on the clamp, and the learning goes on."""
    mode = {"hf_mode.freq_hz": 4000.0, "hf_mode.zeta": 0.01, "law": "ilc_asmc"}
    c_off, rms_off = run({**mode, "oscillation.enabled": False})
    assert rms_off[-1] > 1e-6 and c_off.osc is None
    c, rms = run(mode)
    assert len(c.auto_notch_hz) == 1 and 3900.0 < c.auto_notch_hz[0] < 4150.0, c.oscillations
    assert c.gain_scale == 1.0 and c.output.clamped == 0
    assert rms[-1] < 50e-9, rms
    (hit, action), = c.oscillations
    assert action.startswith("notch at") and hit.sample < 1000


@pytest.mark.parametrize("law", ["smc", "asmc", "ilc_asmc"])
def test_more_delay_than_predicted_is_found_and_predicted_across(law):
    """Two samples of delay on a controller that predicts one: the loop oscillates at ~610 Hz, which the loop's
    model on two samples of delay explains (core/delay_check.py): the controller then predicts across two,
    the preview one sample further, gains as configured; never on the clamp, and the sliding laws track better
    than the PID there (the grid's ranking; with the gains lowered instead SMC and ASMC were 686 and 529 nm
    against the PID's 320)."""
    over = {"plant.delay_samples": 2, "law": law}
    c, rms = run(over)
    (hit, action), = c.oscillations
    assert 500.0 < hit.freq_hz < 750.0 and action.startswith("delay compensation 1 -> 2 samples"), c.oscillations
    assert c.observer.delay == 2 and c._plant_delay == 2 and c.delay_found == [(1, 2)]
    assert c._preview_ts == pytest.approx(2.25e-4) and c.gain_scale == 1.0 and c.output.clamped == 0
    _, rms_pid = run({**over, "law": "pid"})
    assert rms[-1] < rms_pid[-1], (rms, rms_pid)
    assert rms[-1] < (50e-9 if law == "ilc_asmc" else 250e-9), rms     # (3 iterations)


def test_more_delay_than_predicted_lowers_the_gains_with_the_delay_search_off():
    """``oscillation.delay_search`` 0: the verdict is not explained, so the gains are scaled (the surface's shape
    kept); a live gain change keeps the scale."""
    over = {"plant.delay_samples": 2, "law": "ilc_asmc", "oscillation.delay_search": 0}
    c, rms = run(over)
    assert c.gain_scale == pytest.approx(0.7) and not c.auto_notch_hz and c.output.clamped == 0
    p = P.load("nominal", overrides=over)
    law = c.law
    assert law.lambda1 == pytest.approx(0.7 * p["smc.lambda1"])
    assert law.lambda2 == pytest.approx(0.49 * p["smc.lambda2"])
    assert law.k_n == pytest.approx(0.7 * p["smc.k_n"]) and law.eta_max == pytest.approx(0.7 * p["asmc.eta_max"])
    assert rms[-1] < 200e-9, rms
    c.apply_gains({**p, "smc.k_n": 1000.0})
    assert law.k_n == pytest.approx(700.0) and law.lambda1 == pytest.approx(0.7 * p["smc.lambda1"])


@pytest.mark.parametrize("law", ["pid", "smc", "asmc", "ilc_asmc"])
def test_on_the_nominal_rig_the_guard_only_looks(law):
    """No verdict, and every figure equal to the last digit with the guard off."""
    c, rms = run({"law": law})
    _, rms_off = run({"law": law, "oscillation.enabled": False})
    assert c.oscillation_count == 0 and rms == rms_off


def test_a_line_at_nyquist_lowers_the_gains_and_never_raises():
    """Sample-to-sample alternation (a peer's garbage samples can make one): no notch can sit at Nyquist (the
    fuzz campaign killed a controller this way); the verdict lowers the gains instead."""
    from fts_control.core.controller import Controller
    from fts_control.core.oscillation import Oscillation
    c = Controller(P.load("nominal", overrides={"law": "smc"}))
    c._on_oscillation(Oscillation(5000.0, 1.0, 0.9, 100), 0.0)
    c._on_oscillation(Oscillation(4900.0, 1.0, 0.9, 400), 0.0)
    assert not c.auto_notch_hz and c.gain_scale == pytest.approx(0.49), c.oscillations
