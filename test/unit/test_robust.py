"""Robustness (issue 13): command-path notch, the loop-gain bound from an identification, the robust bench."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fts_control.core import commissioning as CM
from fts_control.core import params as P
from fts_control.core.config import ModelConfig, ObserverConfig
from fts_control.core.controller import Controller
from fts_control.core.learning_filter import SlidingLaw, loop_matrices, mode_plant, spectral_radius
from fts_control.core.notch import Notch, NotchChain
from fts_control.core.observer import DelayPredictor

TS = 1e-4


def test_notch_unit_dc_deep_at_f0_and_bumpless_reset() -> None:
    n = Notch(3000.0, 0.01, 0.3, TS)
    dc, at, below = n.response([0.0, 3000.0, 300.0], TS)
    assert abs(dc - 1.0) < 1e-12
    assert abs(at) < 0.05                       # zeros damped like the mode: |N| = zeta_z / zeta_p there
    assert abs(abs(below) - 1.0) < 0.02
    n.reset(1.7)                                # steady state at 1.7 V: the output is 1.7 V from the first sample
    assert all(abs(n.step(1.7) - 1.7) < 1e-12 for _ in range(5))
    with pytest.raises(ValueError):
        Notch(6000.0, 0.01, 0.3, TS)            # above Nyquist: the aliased frequency is to be given
    assert not NotchChain([0.0], [0.0], 0.3, TS)


def test_notch_step_follows_its_response() -> None:
    n = Notch(2000.0, 0.02, 0.3, TS)
    k = np.arange(4000)
    f = 500.0
    y = np.array([n.step(math.sin(2 * math.pi * f * i * TS)) for i in k])
    h = n.response([f], TS)[0]
    tail = slice(2000, 4000)
    expected = abs(h) * np.sin(2 * math.pi * f * k[tail] * TS + np.angle(h))
    assert np.max(np.abs(y[tail] - expected)) < 1e-6


def _rig(freq_hz: float, zeta: float, law: str = "asmc", delay: float = 1.0) -> dict:
    return P.load("nominal", overrides={"law": law, "ident.delay_samples": delay, "ident.resonance_hz": [freq_hz],
                                        "ident.resonance_zeta": [zeta]})


def test_commissioning_derives_delay_preview_and_notch() -> None:
    q = CM.commissioned(P.load("nominal", overrides={"ident.delay_samples": 0.04, "ident.resonance_hz": [3000.0],
                                                     "ident.resonance_zeta": [0.02]}))
    assert q["delay_comp_samples"] == 0 and q["preview_samples"] == pytest.approx(0.25)
    assert q["notch.freq_hz"] == [3000.0] and q["notch.zeta"] == [0.02]
    plain = CM.commissioned(P.load("nominal"))
    assert plain["delay_comp_samples"] == 1 and plain["preview_samples"] == 1.25 and "commission.changed" not in plain


def test_gain_bound_keeps_the_margin_on_the_identified_plant() -> None:
    """A 4 kHz mode at zeta 0.01 (no notch given by hand, so the derived one): the sampled loop on the identified
    plant stays stable up to commission.gain_margin x the largest gain ASMC can reach."""
    q = CM.commissioned(_rig(4000.0, 0.01))
    gm = q["commission.gain_margin"]
    k_top = q["smc.k_n"] + q["asmc.eta_max"] / q["smc.boundary"]
    model = ModelConfig.from_params(q).model
    obs = DelayPredictor(model, TS, ObserverConfig.from_params(q))
    plant = mode_plant(model, TS, [(4000.0, 0.01)])
    for k in np.geomspace(q["smc.k_n"], gm * k_top, 8):
        a, _, _ = loop_matrices(model, TS, obs, SlidingLaw(q["smc.lambda1"], q["smc.lambda2"], k), 1,
                                CM.notches(q), plant=plant)
        assert spectral_radius(a) < 1.0, k


def test_gain_bound_lowers_gains_where_the_mode_is_near_the_loop() -> None:
    """A 2 kHz mode with two samples of delay: eta_max, and the surface, come down; without a bound it is unstable."""
    p = _rig(2000.0, 0.01, delay=2.0)
    q = CM.commissioned(p)
    changed = q["commission.changed"]
    assert "asmc.eta_max" in changed and q["asmc.eta_max"] < p["asmc.eta_max"]
    assert q["smc.lambda1"] <= p["smc.lambda1"]
    model = ModelConfig.from_params(q).model
    obs = DelayPredictor(model, TS, ObserverConfig.from_params(q))
    plant = mode_plant(model, TS, [(2000.0, 0.01)])
    k_raw = p["smc.k_n"] + p["asmc.eta_max"] / p["smc.boundary"]
    a, _, _ = loop_matrices(model, TS, obs, SlidingLaw(p["smc.lambda1"], p["smc.lambda2"], k_raw), 2,
                            CM.notches(q), plant=plant)
    assert spectral_radius(a) > 1.0             # the defaults as they are would not hold this rig


def test_controller_uses_the_derived_values() -> None:
    c = Controller(_rig(3000.0, 0.02, law="ilc_asmc", delay=0.0))
    assert c.observer.delay == 0
    assert c._preview_ts == pytest.approx(0.25 * TS)
    assert [s.f0_hz for s in c.notch.sections] == [3000.0]
    assert c.ilc._lfilter is not None           # ilc.law model: the learning filter of that loop


def test_paper_profile_keeps_the_pd_law_and_its_bound() -> None:
    p = P.load("nominal", "paper")
    assert p["ilc.law"] == "pd" and p["asmc.eta_max"] == 15.0
    c = Controller({**p, "law": "ilc_asmc"})
    assert c.ilc._lfilter is None


def test_bench_robust_quick_subset(capsys) -> None:
    from fts_control.bench.robust import main
    assert main(["--quick", "--workers", "1", "--laws", "asmc", "ilc_asmc", "--points", "mode 3k z0.02"]) == 0
    out = capsys.readouterr().out
    result = json.loads(out.strip().splitlines()[-1])
    assert result["unstable"] == 0
    assert result["points"] == 2
    for key in ("worst_ilc_asmc_e_rms_nm_it10", "nominal_ilc_asmc_e_rms_nm_it10", "iterations_to_2x_final"):
        assert key in result
    assert result["worst_ilc_asmc_e_rms_nm_it10"] < result["worst_asmc_e_rms_nm_it10"]
    assert "mode 3k z0.02" in out


def test_bench_robust_help_exits_0(capsys) -> None:
    """argparse %-formats help strings: a grid point name with '%' in it ("b +20%") crashed --help."""
    from fts_control.bench.robust import main
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--quick" in out and "b +20%" in out
