"""Tool paths switched at an iteration boundary; the learned signal is kept per tool path (offline core)."""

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
