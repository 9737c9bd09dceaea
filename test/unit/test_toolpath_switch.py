"""Tool paths switched at an iteration boundary; the learned signal is kept per tool path (offline core)."""

import pytest

from fts_control.core import params as P
from fts_control.core import reference
from fts_control.core.controller import Controller
from fts_sim.plant import FtsPlant


def run_revs(plant, ctrl, n, switch_at=None, new_path=None):
    """n revolutions; returns the true e_rms of each, switching path when revolution switch_at starts."""
    from fts_control.core.metrics import ErrorAccumulator
    sp = plant.spindle
    out, acc = [], ErrorAccumulator()
    rev0 = sp.revolution
    while len(out) < n:
        th = sp.theta
        yd = ctrl.path.eval(th)[0]
        u = ctrl.step(plant.measure(), th, sp.omega)
        acc.add(plant.y_true - yd, yd)
        plant.apply(u)
        if sp.revolution != rev0:
            rev0 = sp.revolution
            out.append(acc.result(len(out) + 1).e_rms)
            acc.reset()
            if switch_at is not None and len(out) == switch_at:
                ctrl.request_path(new_path)
    return out


def test_switching_back_resumes_the_learned_signal():
    p = P.load("nominal", overrides={"law": "ilc_asmc"})
    plant, ctrl = FtsPlant(p), Controller(p)
    sine = ctrl.path
    other = reference.build({**p, "reference.kind": "harmonics", "reference.harmonic_orders": [10.0, 30.0],
                             "reference.harmonic_amplitudes": [10e-6, 5e-6], "reference.harmonic_phases": [0.0, 0.0]})
    a = run_revs(plant, ctrl, 6)                                   # learn the sine
    learned_sine = list(ctrl.ilc.u)
    ctrl.request_path(other)                                       # takes effect at the next index
    assert ctrl.path is sine
    b = run_revs(plant, ctrl, 4)
    assert ctrl.path is other and ctrl.path_switches == 1
    assert b[0] > 5 * a[-1]                                        # a new path starts from no learning
    assert b[-1] < 0.5 * b[0]                                      # ...and learns
    ctrl.request_path(sine)
    c = run_revs(plant, ctrl, 2)
    # back on the sine: it starts from what was learned for it, not from zero
    # (both paths start at z = 0 at the index, so the switch itself is smooth)
    assert c[0] < 0.25 * a[0]
    assert c[1] < 2 * a[-1] + 5e-9
    assert ctrl.ilc.iterations >= 6
    assert learned_sine != list(ctrl.ilc.u)                        # and goes on learning


def test_pending_switch_waits_for_the_index():
    p = P.load("nominal", overrides={"law": "asmc"})
    ctrl = Controller(p)
    other = reference.SinePath(10e-6, 10, 0.0, 0.0)
    ctrl.request_path(other)
    for k in range(100):
        ctrl.step(0.0, k * 2e-4 * 2 * 3.14159, 12.566)
    assert ctrl.path is not other
    ctrl.step(0.0, 6.28, 12.566)
    ctrl.step(0.0, 0.001, 12.566)                                  # the index
    assert ctrl.path is other


def test_a_path_already_in_effect_switches_mid_revolution_bumplessly():
    """A controller restarted after a switch takes the latched path at once (issue 10): the reference is the
    new path from the next sample, the output does not jump, and that partial revolution is not learned."""
    p = P.load("nominal", overrides={"law": "ilc_asmc"})
    plant, ctrl = FtsPlant(p), Controller(p)
    shifted = reference.build({**p, "reference.phase": 1.0})
    run_revs(plant, ctrl, 3)
    sp = plant.spindle
    for _ in range(1200):                                          # a quarter revolution into the fourth
        u = ctrl.step(plant.measure(), sp.theta, sp.omega)
        plant.apply(u)
    learned = ctrl.learned
    ctrl.request_path(shifted)
    ctrl.switch_path_now(shifted)
    assert ctrl.path is shifted and ctrl.pending_path is None
    u_before = ctrl.u
    th = sp.theta
    u = ctrl.step(plant.measure(), th, sp.omega)
    assert ctrl.yd == shifted.eval(th)[0]                          # measured against the new path now
    assert abs(u - u_before) <= p["safety.slew_rate"] * p["sample_time"] + 1e-12
    assert ctrl.reentries == 1                                     # re-based from the output it had
    plant.apply(u)
    run_revs(plant, ctrl, 1)
    assert ctrl.learned == learned                                 # the switched revolution taught nothing
    after = run_revs(plant, ctrl, 4)
    assert ctrl.learned > learned
    assert after[-1] < 20e-9, after                                # and the new path is then learned


def test_a_path_switched_before_the_first_step_needs_no_reentry():
    p = P.load("nominal", overrides={"law": "ilc_asmc"})
    ctrl = Controller(p)
    shifted = reference.build({**p, "reference.phase": 1.0})
    ctrl.switch_path_now(shifted)
    assert ctrl.path is shifted and ctrl._reenter_u is None


def test_a_signal_learned_on_another_path_is_banked_and_taken_up_at_its_switch():
    """A restarted controller's file may hold the switched path's signal (saved after the switch): it waits in
    the bank for that path, and the switch takes it up; eta_hat is resumed at once (it is the law's)."""
    p = P.load("nominal", overrides={"law": "ilc_asmc"})
    shifted = reference.build({**p, "reference.phase": 1.0})
    a = Controller(p)
    a.switch_path_now(shifted)
    plant = FtsPlant(p)
    run_revs(plant, a, 4)
    u, eta_hat = a.learned_signal()
    b = Controller(p)                                              # restarted: on its configured path
    b.bank_learned(shifted.fingerprint, list(u), eta_hat, a.ilc.iterations)
    assert not any(b.ilc.u) and b.eta_hat == eta_hat
    b.switch_path_now(shifted)
    assert list(b.ilc.u) == list(u) and b.ilc.iterations == a.ilc.iterations
    with pytest.raises(ValueError, match="bins"):
        b.bank_learned("sine:other", [0.0] * 10, 0.0, 1)
    c = Controller(p)                                              # a file of the configured path: loaded now
    c.bank_learned(c.path.fingerprint, list(u), eta_hat, 3)
    assert list(c.ilc.u) == list(u)
