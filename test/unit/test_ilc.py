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
                                     q_order=q_order, lead_samples=lead, law="pd", alpha=0.9,
                                     transition_samples=0, alpha_steady=0.9, fast_updates=0, phase_adapt=False,
                                     divergence_guard=False))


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


# -- the model-based learning filter (issue 13) -------------------------------------------------------------
def _loop():
    """A small stable sampled loop (A, B, C) standing in for the closed loop the learning sees."""
    a = np.array([[0.9, 0.05, 0.0], [-0.3, 0.7, 0.1], [0.0, 0.0, 0.5]])
    b = np.array([0.0, 1e-9, 2e-9])
    c = np.array([1.0, 0.0, 0.5])
    return a, b, c


def _run_revolution(a, b, c, x, w, d):
    e = np.zeros(N)
    for k in range(N):
        e[k] = c @ x + d[k]
        x = a @ x + b * w[k]
    return e, x


def model_memory(alpha=0.8, q_cutoff_hz=1500.0, transition_samples=0, alpha_steady=None, fast_updates=0,
                 phase_adapt=False, divergence_guard=False):
    mem = IlcMemory(N, DT, IlcGains(kp=0.0, kd=0.0, ki=0.0, lambda0=0.0, q_cutoff_hz=q_cutoff_hz, q_order=2,
                                    lead_samples=0, law="model", alpha=alpha, transition_samples=transition_samples,
                                    alpha_steady=alpha if alpha_steady is None else alpha_steady,
                                    fast_updates=fast_updates, phase_adapt=phase_adapt,
                                    divergence_guard=divergence_guard))
    from fts_control.core.learning_filter import frequency_response
    a, b, c = _loop()
    mem.set_closed_loop(frequency_response(a, b, c, mem.frequencies(), DT), (a, b, c))
    return mem


def test_model_law_removes_alpha_of_the_error_per_iteration_in_band():
    """In periodic steady state e_next = (1 - alpha Q^2) e bin by bin: the inverse of T inside the Q band."""
    from fts_control.core.learning_filter import frequency_response
    mem = model_memory(alpha=0.8)
    a, b, c = _loop()
    t = np.arange(N) * DT
    e = 1e-7 * np.sin(2 * np.pi * 40 * t) + 3e-8 * np.cos(2 * np.pi * 200 * t)
    fill(mem, e)
    assert mem.update()
    t_resp = frequency_response(a, b, c, mem.frequencies(), DT)
    e_next = e + np.fft.irfft(t_resp * np.fft.rfft(mem.u), n=N)          # the periodic response to u
    q = q_filter_response(N, DT, 1500.0, 2)
    expected = np.fft.irfft(np.fft.rfft(e) * (1 - 0.8 * q * q), n=N)
    assert np.allclose(e_next, expected, atol=1e-13)
    assert np.sqrt(np.mean(e_next ** 2)) < 0.25 * np.sqrt(np.mean(e ** 2))


def test_model_law_converges_through_the_switching_transient():
    """Continuous operation (no reset between iterations) on the loop: geometric convergence, no echo at the index.

    Without the transient taken out, the error of the first samples after each switch is learned as if
    it were repetitive and comes back at every index.
    """
    a, b, c = _loop()
    t = np.arange(N) * DT
    d = 2e-7 * np.sin(2 * np.pi * 20 * t) + 5e-8 * np.sin(2 * np.pi * 60 * t + 1.0)

    def run(mem, iterations=8):
        x = np.zeros(3)
        rms = []
        for _ in range(iterations):
            e, x = _run_revolution(a, b, c, x, np.asarray(mem.u), d)
            rms.append(float(np.sqrt(np.mean(e ** 2))))
            fill(mem, e)
            assert mem.update()
        return rms

    with_comp = run(model_memory(alpha=0.9))
    mem = model_memory(alpha=0.9)
    mem._transient = None                       # the same law without the transient model
    without = run(mem)
    assert with_comp[3] < 0.02 * with_comp[0]
    assert with_comp[-1] < 0.5 * without[-1]


def test_model_law_without_a_closed_loop_falls_back_to_pd():
    mem = IlcMemory(N, DT, IlcGains(kp=1.0, kd=0.0, ki=0.0, lambda0=0.0, q_cutoff_hz=0.0, q_order=2,
                                    lead_samples=0, law="model", alpha=0.9, transition_samples=0,
                                    alpha_steady=0.9, fast_updates=0, phase_adapt=False,
                                     divergence_guard=False))
    e = np.linspace(-1.0, 1.0, N)
    fill(mem, e)
    assert mem.update()
    assert np.allclose(mem.u, -e)


def test_closed_loop_response_matches_the_controller_in_the_loop():
    """T(f) of core/learning_filter.py equals the response of the real Controller on the model plant."""
    from fts_control.core import params as P
    from fts_control.core.closed_loop import ClosedLoop
    from fts_control.core.learning_filter import SlidingLaw, frequency_response, loop_matrices

    over = {"law": "ilc_asmc", "plant.mismatch_a1": 0.0, "plant.mismatch_a2": 0.0, "plant.mismatch_b": 0.0,
            "hf_mode.enabled": False, "hysteresis.enabled": False, "cutting.enabled": False,
            "sensor.noise_rms": 0.0, "sensor.quantum": 0.0, "dac.bits": 0, "asmc.phi": 0.0,
            "reference.amplitude": 0.0}
    p = P.load("nominal", overrides=over)
    loop = ClosedLoop(p)
    ctrl = loop.controller
    ctrl.set_learning(False)
    n = ctrl.ilc.n
    j = np.arange(n)
    bins = (50, 200, 400)
    ctrl.ilc.u = list(sum(np.sin(2 * np.pi * fb * j / n) for fb in bins))
    errs = []
    list(loop.run(3, lambda s, c: errs.append(s.y_true - s.yd)))
    e = np.fft.rfft(np.array(errs[-n:]))
    law = ctrl.law
    k = law.k_n + law.eta_hat / law.boundary
    a, b, c = loop_matrices(ctrl._model, p["sample_time"], ctrl.observer, SlidingLaw(law.lambda1, law.lambda2, k), 1)
    t = frequency_response(a, b, c, np.fft.rfftfreq(n, p["sample_time"]), p["sample_time"])
    for fb in bins:
        assert abs(e[fb] / (-0.5j * n) - t[fb]) < 1e-6 * abs(t[fb])


def _run_revolution_played(a, b, c, x, mem, d):
    """One revolution as the controller plays it: u_ILC per bin plus the transition input after a swap."""
    e = np.zeros(N)
    u = mem.u
    for k in range(N):
        e[k] = c @ x + d[k]
        w = u[k] + (mem.transition_input(k) if mem.transitioning else 0.0)
        x = a @ x + b * w
    return e, x


def test_transition_input_puts_the_loop_on_the_new_orbit():
    """After a swap the error of the revolution differs from the periodic response to the new signal only by
    the switching transient; the transition input (ilc.transition_samples) removes most of it, and the
    learning, which takes the played input's modelled response out of the trace, converges as well."""
    from fts_control.core.learning_filter import frequency_response
    a, b, c = _loop()
    t = np.arange(N) * DT
    d = 2e-7 * np.sin(2 * np.pi * 20 * t) + 5e-8 * np.sin(2 * np.pi * 60 * t + 1.0)

    def transient_and_series(m):
        mem = model_memory(alpha=0.9, transition_samples=m)
        x = np.zeros(3)
        for _ in range(3):                     # the loop settles on the orbit of u = 0
            e, x = _run_revolution_played(a, b, c, x, mem, d)
        fill(mem, e)
        assert mem.update()
        assert mem.transitioning == (m > 0)
        e, x = _run_revolution_played(a, b, c, x, mem, d)
        periodic = d + np.fft.irfft(frequency_response(a, b, c, mem.frequencies(), DT) * np.fft.rfft(mem.u), n=N)
        transient = float(np.sqrt(np.sum((e - periodic)[:200] ** 2)))
        rms = []
        for _ in range(6):
            fill(mem, e)
            assert mem.update()
            e, x = _run_revolution_played(a, b, c, x, mem, d)
            rms.append(float(np.sqrt(np.mean(e ** 2))))
        assert not mem.transitioning           # played out within its samples
        return transient, rms

    without, rms_without = transient_and_series(0)
    with_input, rms_with = transient_and_series(40)
    assert without > 0.0
    assert with_input < 0.75 * without          # (this loop: 0.67 of the transient energy left)
    assert rms_with[-1] < 1e-5 * float(np.sqrt(np.mean(d ** 2)))
    assert rms_with[-1] <= 1.1 * rms_without[-1]


def test_gap_weights_ramp_across_a_long_gap_only():
    from fts_control.core.ilc import GAP_BINS, gap_weights
    seen = np.ones(N, dtype=bool)
    seen[:100] = False                          # the start-up transient (controller.START_SKIP)
    seen[500:500 + GAP_BINS] = False            # a short gap (speed ripple): bridged at full weight
    w = gap_weights(seen)
    assert np.all(w[100:] == 1.0)
    assert 0.0 < w[0] < 0.01 and 0.99 < w[99] < 1.0
    assert np.all(np.diff(w[:100]) > 0.0)
    assert np.all(gap_weights(np.ones(N, dtype=bool)) == 1.0)


def test_model_law_gain_schedule():
    """ilc.alpha for the first ilc.fast_updates updates, ilc.alpha_steady after; a reset starts fast again."""
    mem = model_memory(alpha=0.9, alpha_steady=0.45, fast_updates=2)
    e = 1e-7 * np.sin(2 * np.pi * 40 * np.arange(N) * DT)
    fast = mem.learning_increment(e)
    assert mem.learning_gain() == 0.9
    for _ in range(2):
        fill(mem, e)
        assert mem.update()
    assert mem.learning_gain() == 0.45
    assert np.allclose(mem.learning_increment(e), 0.5 * fast, rtol=0, atol=1e-12 * np.max(np.abs(fast)))
    mem.reset()
    assert mem.learning_gain() == 0.9


# -- ilc.phase_adapt: the rig's phase measured from the learning's own updates (issue 13) ------------------
TONES_HZ = (20.0, 70.0, 140.0, 280.0, 560.0)          # one in each band below 800 Hz


def _learn_on_rig(mem, lag_deg, iterations, noise=0.0, seed=3):
    """Iterations on a rig whose T is the model's turned by ``lag_deg`` (periodic steady state): e_rms per
    iteration (the first: the disturbance alone)."""
    from fts_control.core.learning_filter import frequency_response
    a, b, c = _loop()
    t_rig = frequency_response(a, b, c, mem.frequencies(), DT) * np.exp(1j * np.radians(lag_deg))
    t = np.arange(N) * DT
    d = sum(2e-8 * np.sin(2 * np.pi * f * t + f) for f in TONES_HZ)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(iterations):
        e = d + np.fft.irfft(t_rig * np.fft.rfft(mem.u), n=N) + noise * rng.standard_normal(N)
        out.append(float(np.sqrt(np.mean(e ** 2))))
        fill(mem, e)
        assert mem.update()
    return out


def test_phase_adapt_learns_on_a_rig_the_model_alone_cannot():
    """A rig lagging the model by 70 deg: |1 - alpha e^{-j70deg}| = 1.05 > 1, the model's inverse alone makes the
    error grow; measured from the first update's change, the phase is corrected and the error falls by ~(1 - alpha)
    per iteration."""
    plain = _learn_on_rig(model_memory(alpha=0.8), -70.0, 10)
    assert plain[-1] > plain[0]                                   # diverges without the correction
    mem = model_memory(alpha=0.8, phase_adapt=True)
    adapted = _learn_on_rig(mem, -70.0, 10)
    ideal = _learn_on_rig(model_memory(alpha=0.8), 0.0, 10)        # the model exact: down to the Q floor
    assert adapted[-1] < 0.02 * adapted[0]
    assert adapted[-1] < 1.05 * ideal[-1]
    for centre, deg in mem.measured_phase()[:5]:
        assert deg == pytest.approx(-70.0, abs=3.0), centre


def test_phase_adapt_is_bounded_and_exact_on_an_exact_model():
    """The correction never exceeds 75 deg; on a rig that is the model it is zero and changes nothing."""
    mem = model_memory(alpha=0.8, phase_adapt=True)
    _learn_on_rig(mem, -120.0, 4)
    assert all(deg == pytest.approx(-75.0) for _, deg in mem.measured_phase()[:5])
    exact, plain = model_memory(alpha=0.8, phase_adapt=True), model_memory(alpha=0.8)
    assert np.allclose(_learn_on_rig(exact, 0.0, 6), _learn_on_rig(plain, 0.0, 6), rtol=0.01, atol=0.0)
    # (800-1600 Hz, where this rig has no tone, sees only what the modelled transient's removal leaves: < 10 deg)
    assert all(abs(deg) < 1.0 for _, deg in exact.measured_phase()[:5]) and abs(exact.measured_phase()[5][1]) < 10


def test_phase_adapt_takes_no_evidence_from_noise():
    """Non-repetitive noise only (no disturbance the learning can remove): the changes it causes are mostly not
    explained by the model, and what a band takes as evidence turns it by less than 2 deg."""
    mem = model_memory(alpha=0.5, phase_adapt=True)
    from fts_control.core.learning_filter import frequency_response
    a, b, c = _loop()
    t_model = frequency_response(a, b, c, mem.frequencies(), DT)
    rng = np.random.default_rng(7)
    for _ in range(20):
        e = np.fft.irfft(t_model * np.fft.rfft(mem.u), n=N) + 1e-9 * rng.standard_normal(N)
        fill(mem, e)
        assert mem.update()
    assert all(abs(deg) < 2.0 for _, deg in mem.measured_phase())


def test_phase_adapt_state_follows_the_signal_it_was_measured_on():
    """The evidence is the last committed update's: a refused update, a load or a reset drops it; a load keeps
    the measured phase (the rig's), a reset forgets it; the signal itself carries none of it."""
    mem = model_memory(alpha=0.8, phase_adapt=True)
    _learn_on_rig(mem, -40.0, 3)
    assert mem._evidence is not None
    assert getattr(mem.u, "evidence", None) is None and getattr(mem.u, "adapt", None) is None
    measured = mem.measured_phase()
    assert measured[2][1] == pytest.approx(-40.0, abs=3.0)
    assert not mem.commit(None) and mem._evidence is None
    _learn_on_rig(mem, -40.0, 1)
    mem.load(np.zeros(N), 0)
    assert mem._evidence is None and mem.measured_phase() == measured
    mem.reset()
    assert all(deg == 0.0 for _, deg in mem.measured_phase())
    mem.set_gains(mem.gains)
    _learn_on_rig(mem, -40.0, 3)
    from dataclasses import replace
    mem.set_gains(replace(mem.gains, phase_adapt=False))       # switched off live: forgotten, not applied
    assert all(deg == 0.0 for _, deg in mem.measured_phase()) and mem._evidence is None


# -- ilc.divergence_guard: the learning never keeps what made a window grow (issue 13) --------------------------
GUARD_TONES_HZ = (140.0, 560.0)


def _learn_on_band_rig(mem, ratio, iterations, lo=400.0, hi=700.0, noise=0.0, seed=5):
    """Iterations on a rig whose T is the model's times ``ratio`` in [lo, hi) Hz (a loop near its stability limit
    answers 3-8x the model there): e_rms per iteration and the 560 Hz tone's amplitude per iteration."""
    from fts_control.core.learning_filter import frequency_response
    a, b, c = _loop()
    f = mem.frequencies()
    t_rig = frequency_response(a, b, c, f, DT) * np.where((f >= lo) & (f < hi), ratio, 1.0)
    t = np.arange(N) * DT
    d = sum(2e-8 * np.sin(2 * np.pi * fr * t + fr) for fr in GUARD_TONES_HZ)
    rng = np.random.default_rng(seed)
    rms, tone = [], []
    k560 = int(round(560.0 * N * DT))
    for _ in range(iterations):
        e = d + np.fft.irfft(t_rig * np.fft.rfft(mem.u), n=N) + noise * rng.standard_normal(N)
        rms.append(float(np.sqrt(np.mean(e ** 2))))
        tone.append(2.0 * abs(np.fft.rfft(e)[k560]) / N)
        fill(mem, e)
        assert mem.update()
    return rms, tone


def test_divergence_guard_takes_back_what_made_a_window_grow():
    """A rig answering the learned signal 6x the model at 400-700 Hz: |1 - 0.8 x 6| = 3.8, the learning there grows
    x3.8 per update without the guard; with it the window goes back to its best signal and learns through the ratio
    measured from that growth, at half the gain, while 140 Hz learns as on an exact rig
    (to the switching transient's removal, which spans the bins)."""
    plain_rms, plain_tone = _learn_on_band_rig(model_memory(alpha=0.8), 6.0, 12)
    assert plain_tone[-1] > 100 * plain_tone[0]                   # diverges without the guard
    mem = model_memory(alpha=0.8, divergence_guard=True)
    rms, tone = _learn_on_band_rig(mem, 6.0, 12)
    assert mem.guard_rollbacks >= 1
    assert max(tone) < 4.0 * tone[0]                              # caught at x3 rms of the lowest, not later
    assert tone[-1] < 0.5 * tone[0]                               # and learned there after all, slowly
    k140 = int(round(140.0 * N * DT))
    exact = model_memory(alpha=0.8)
    _learn_on_band_rig(exact, 1.0, 12)
    assert abs(np.fft.rfft(mem.u)[k140]) == pytest.approx(abs(np.fft.rfft(exact.u)[k140]), rel=1e-3)
    assert min(mem._guard_gain) < 1.0 and mem._guard_gain[k140] == 1.0


def test_divergence_guard_catches_a_slow_divergence():
    """2.6x the model: the 560 Hz tone grows ~x1.05 per update (x38 over 40 without the guard), never x3 in one;
    the lowest error seen is the reference, so it is caught at x3 of that, and learned with half the gain
    after."""
    plain = _learn_on_band_rig(model_memory(alpha=0.8), 2.6, 40)[1]
    assert plain[-1] > 30 * plain[0]
    mem = model_memory(alpha=0.8, divergence_guard=True)
    tone = _learn_on_band_rig(mem, 2.6, 40)[1]
    assert mem.guard_rollbacks >= 1
    assert max(tone) < 3.0 * tone[0] and tone[-1] < 0.2 * tone[0]


def test_divergence_guard_changes_nothing_where_the_learning_converges():
    """On a rig that is the model, with and without noise at the floor, the guard never acts: bit for bit the same
    learning."""
    for noise in (0.0, 2e-10, 2e-9):
        on, off = model_memory(alpha=0.8, divergence_guard=True), model_memory(alpha=0.8)
        a = _learn_on_band_rig(on, 1.0, 25, noise=noise)
        b = _learn_on_band_rig(off, 1.0, 25, noise=noise)
        assert a == b and on.guard_rollbacks == 0 and np.array_equal(on.u, off.u), noise


def test_divergence_guard_state_follows_the_rig_and_the_signal():
    """The cut gains are the rig's: a load keeps them and forgets the lowest errors (another signal), a refused
    update forgets the lowest errors, a reset or switching the guard off forgets both."""
    mem = model_memory(alpha=0.8, divergence_guard=True)
    _learn_on_band_rig(mem, 6.0, 4)
    cut = mem._guard_gain.copy()
    assert min(cut) < 1.0 and np.isfinite(mem._guard_best_e).all()
    assert getattr(mem.u, "guard", None) is None                 # not kept with the signal
    mem.load(np.zeros(N), 0)
    assert np.array_equal(mem._guard_gain, cut) and np.isinf(mem._guard_best_e).all()
    _learn_on_band_rig(mem, 6.0, 2)
    assert not mem.commit(None) and np.isinf(mem._guard_best_e).all()
    mem.reset()
    assert (mem._guard_gain == 1.0).all() and np.isinf(mem._guard_best_e).all() and (mem._guard_ratio == 1).all()
    _learn_on_band_rig(mem, 6.0, 4)
    from dataclasses import replace
    mem.set_gains(replace(mem.gains, divergence_guard=False))
    assert (mem._guard_gain == 1.0).all()


def test_divergence_guard_measures_the_rig_where_it_grew_and_learns_through_it():
    """6x the model and turned by -100 deg at 400-700 Hz: no gain converges through the model's T there (the phase is
    past 90 deg). Measured from the growth (the error's change against the model's prediction for the signal's), the
    ratio is the rig's, and the tone is learned (without the measurement it is not)."""
    mem = model_memory(alpha=0.8, divergence_guard=True)
    tone = _learn_on_band_rig(mem, 6.0 * np.exp(-1j * np.radians(100.0)), 30)[1]
    w = next(i for i, idx in enumerate(mem._guard_windows) if 56 in idx)     # the window of 560 Hz (bin 56)
    assert abs(mem._guard_ratio[w]) == pytest.approx(6.0, rel=0.1)
    assert np.degrees(np.angle(mem._guard_ratio[w])) == pytest.approx(-100.0, abs=10.0)
    # the first update grows it x4.9 (nothing is measured before), the next takes it back; then down to the floor
    # that Q leaves at half the gain: (1 - Q) / (1 - Q + Q alpha / 2) = 0.049
    assert tone[1] > 3 * tone[0] and max(tone[2:]) <= 1.001 * tone[0] and tone[-1] < 0.06 * tone[0]
    cut_only = model_memory(alpha=0.8, divergence_guard=True)
    cut_only._window_ratio = lambda w, e, u, old: old                       # the guard without the measurement
    assert _learn_on_band_rig(cut_only, 6.0 * np.exp(-1j * np.radians(100.0)), 30)[1][-1] > 0.3 * tone[0]
