"""Commissioning from identification: what the controller derives from an identified rig (issue 13).

``python -m fts_control.identify --output rig.yaml`` writes the model of eq. (39)
(``model.a1``, ``a2``, ``b``), the measured computation delay (``ident.delay_samples``) and
the resonances it found above the second-order fit (``ident.resonance_hz``, ``_zeta``).
From those, :func:`commissioned` derives, once at the controller's start:

* **delay compensation and preview**: ``delay_comp_samples`` = the delay rounded, the
  predictor (core/observer.py) predicts across it; ``preview_samples`` = that + 0.25
  (the 0.25 is the half sample of the DAC's hold less the predictor's lag, measured on
  the nominal rig: 1.25 at one sample of delay);
* **notches** at the resonances (core/notch.py), unless ``notch.freq_hz`` is set by hand;
* **a loop-gain bound**: the sampled loop on the identified plant (model + resonances +
  delay, with the predictor, the law and the notches: core/learning_filter.py) must stay
  stable (spectral radius < 1) up to ``commission.gain_margin`` times the largest gain the
  law can reach: k_n + eta_max/Delta for ASMC (eta_hat's projection bound, eq. 10), k_n +
  eta/Delta for SMC, the gains for PID.  Where it is not, eta_max (then eta) is lowered; where
  k_n alone has not the margin, the surface (lambda1, lambda2 as s, s^2) and k_n are scaled
  down by s, the PID gains by s, the first s of :data:`SCALES` that keeps the margin;
* the model-based learning filter follows by itself (ilc.law model: it is computed
  from the model, predictor, law and notches that result).

Without an identification (``ident.delay_samples`` -1) the parameters are used as given.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .config import CommissionConfig, ModelConfig, ObserverConfig
from .learning_filter import PidLaw, SlidingLaw, loop_matrices, mode_plant, spectral_radius
from .notch import NotchChain
from .observer import DelayPredictor

#: surface / gain scales tried, largest first
SCALES = (1.0, 0.85, 0.7, 0.6, 0.5, 0.4, 0.3, 0.25, 0.2, 0.15, 0.1)
#: the gain grid of the stability scan: 4 % steps
STEP = 1.04
#: preview beyond the delay: the DAC's half-sample hold less the predictor's lag (tuned at one sample)
PREVIEW_EXTRA = 0.25


def notches(p: Mapping[str, Any]) -> NotchChain:
    """The command-path notches of ``p`` (after :func:`commissioned`)."""
    f, z = p["notch.freq_hz"], p["notch.zeta"]
    if len(f) != len(z):
        raise ValueError(f"notch.freq_hz ({len(f)} values) and notch.zeta ({len(z)}) must have the same length")
    return NotchChain(f, z, p["notch.width"], p["sample_time"])


class _Loop:
    """The identified rig under the controller of ``p`` (predictor and notches built once), law by law."""

    def __init__(self, p: Mapping[str, Any], plant: tuple, delay: int) -> None:
        self.model = ModelConfig.from_params(p).model
        self.ts = p["sample_time"]
        self.obs = DelayPredictor(self.model, self.ts, ObserverConfig.from_params(p))
        self.notch = notches(p)
        self.plant, self.delay = plant, delay

    def stable(self, law: SlidingLaw | PidLaw) -> bool:
        a, _, _ = loop_matrices(self.model, self.ts, self.obs, law, self.delay, self.notch, plant=self.plant)
        return spectral_radius(a) < 1.0


def tolerated_gain(loop: _Loop, lambda1: float, lambda2: float, k_lo: float, k_hi: float) -> float:
    """Largest k in [k_lo, k_hi] (4 % grid) up to which the sliding loop is stable all the way; 0: not at k_lo."""
    k, ok = max(k_lo, 1.0), 0.0
    while k <= k_hi * STEP:
        if not loop.stable(SlidingLaw(lambda1, lambda2, k)):
            break
        ok = k
        k *= STEP
    return ok


def identified_plant(p: Mapping[str, Any]) -> tuple[tuple, int]:
    """(phi, gam, c) of the identified rig (model + resonances) and its delay in samples."""
    cc = CommissionConfig.from_params(p)
    model = ModelConfig.from_params(p).model
    modes = [(f, z) for f, z in zip(cc.resonance_hz, cc.resonance_zeta) if f > 0.0]
    return mode_plant(model, p["sample_time"], modes), int(round(cc.delay_samples))


def bound_gains(p: dict[str, Any]) -> dict[str, Any]:
    """The gain bound of the module docstring, in place; returns what changed (name -> (old, new))."""
    gm = float(p["commission.gain_margin"])
    loop = _Loop(p, *identified_plant(p))
    changed: dict[str, Any] = {}
    law = p["law"]
    if law == "pid":
        kp, ki, kd = p["pid.kp"], p["pid.ki"], p["pid.kd"]
        for s in SCALES:
            if all(loop.stable(PidLaw(kp * s * g, ki * s * g, kd * s * g)) for g in np.geomspace(1.0, gm, 6)):
                break
        if s < 1.0:
            for name in ("pid.kp", "pid.ki", "pid.kd"):
                changed[name] = (p[name], p[name] * s)
                p[name] *= s
        return changed
    delta = p["smc.boundary"]
    adaptive = law in ("asmc", "ilc_asmc")
    eta_top = p["asmc.eta_max"] if adaptive else p["smc.eta"]
    for s in SCALES:
        l1, l2, kn = p["smc.lambda1"] * s, p["smc.lambda2"] * s * s, p["smc.k_n"] * s
        k_tol = tolerated_gain(loop, l1, l2, kn, gm * (kn + eta_top / delta))
        if k_tol >= gm * kn:
            break
    else:
        k_tol = gm * kn          # the smallest scale: take it with what margin it has
    if s < 1.0:
        for name, f in (("smc.lambda1", s), ("smc.lambda2", s * s), ("smc.k_n", s)):
            changed[name] = (p[name], p[name] * f)
            p[name] *= f
    eta_ok = max(0.0, delta * (k_tol / gm - p["smc.k_n"]))
    if adaptive and p["asmc.eta_max"] > eta_ok:
        changed["asmc.eta_max"] = (p["asmc.eta_max"], eta_ok)
        p["asmc.eta_max"] = eta_ok
    if p["smc.eta"] > eta_ok:
        changed["smc.eta"] = (p["smc.eta"], eta_ok)
        p["smc.eta"] = eta_ok
    return changed


def commissioned(p: Mapping[str, Any]) -> dict[str, Any]:
    """``p`` with the values derived from an identification (the module docstring); ``p`` itself unchanged."""
    q = dict(p)
    cc = CommissionConfig.from_params(p)
    if all(f <= 0.0 for f in cc.notch_hz) and any(f > 0.0 for f in cc.resonance_hz):
        if len(cc.resonance_hz) != len(cc.resonance_zeta):
            raise ValueError("ident.resonance_hz and ident.resonance_zeta must have the same length")
        nyq = 0.5 / p["sample_time"]
        q["notch.freq_hz"] = [f for f in cc.resonance_hz if 0.0 < f < nyq]
        q["notch.zeta"] = [z for f, z in zip(cc.resonance_hz, cc.resonance_zeta) if 0.0 < f < nyq]
    if cc.delay_samples < 0.0:
        return q
    d = int(round(cc.delay_samples))
    q["delay_comp_samples"] = d
    q["preview_samples"] = d + PREVIEW_EXTRA
    if cc.gain_margin > 0.0:
        q["commission.changed"] = bound_gains(q)
    return q
