"""External force disturbances of eq. (3), in newtons.

Each term is switchable in the scenario file:

* cutting force F_c(theta): a mean, harmonics of the spindle and a component at
  the tool-path frequency (the depth of cut follows the tool path);
* constant load (§5.3.4: 1 N on the tool end);
* periodic multi-frequency disturbance (§5.3.5, Fig. 10), synchronous with the
  spindle (orders of the revolution), so ILC can learn it;
* a non-synchronous disturbance (a sine at a frequency that is not a spindle
  harmonic plus low-passed random force): ILC cannot learn it, the feedback has to.

Hysteresis H(t) is in :class:`fts_sim.plant.BoucWen` (it acts on the voltage),
model uncertainty Q(t) is the plant's own parameters differing from the model.
"""
from __future__ import annotations

import math
from array import array

import numpy as np

from fts_control.core.config import DisturbanceConfig

TWO_PI = 2.0 * math.pi


class Disturbance:
    def __init__(self, cfg: DisturbanceConfig, rng: np.random.Generator) -> None:
        self.constant = float(cfg.load_force)
        # (order, amplitude, phase) of every synchronous term, as a function of theta.
        sync: list[tuple[float, float, float]] = []
        if cfg.cutting_enabled:
            self.constant += float(cfg.cutting_mean)
            for i, amp in enumerate(cfg.cutting_spindle_amplitudes):
                if amp:
                    sync.append((float(i + 1), float(amp), 0.7 * (i + 1)))
            if cfg.cutting_toolpath_amplitude and cfg.toolpath_cycles:
                sync.append((float(cfg.toolpath_cycles), float(cfg.cutting_toolpath_amplitude), 0.4))
        if cfg.multi_freq_enabled:
            for i, (order, amp) in enumerate(zip(cfg.multi_freq_orders, cfg.multi_freq_amplitudes, strict=True)):
                if amp:
                    sync.append((float(order), float(amp), 1.3 * i))
        self.sync = tuple(sync)
        self.async_on = bool(cfg.async_enabled)
        self.async_w = TWO_PI * float(cfg.async_freq_hz)
        self.async_amp = float(cfg.async_amplitude)
        self.noise = float(cfg.async_noise) if self.async_on else 0.0
        # first-order low-pass at 200 Hz of white noise, scaled to the requested rms
        ts = float(cfg.sample_time)
        self._a = math.exp(-TWO_PI * 200.0 * ts)
        self._g = self.noise * math.sqrt(1.0 - self._a * self._a)
        self._state = 0.0
        self._rng = rng
        self._buf: array | list[float] = []
        self._i = 0

    def synchronous(self, theta: float) -> float:
        f = self.constant
        for order, amp, ph in self.sync:
            f += amp * math.sin(order * theta + ph)
        return f

    def force(self, t: float, theta: float) -> float:
        """Total disturbance force at time t, spindle angle theta; N (opposes the piezo, eq. 3)."""
        f = self.constant
        for order, amp, ph in self.sync:
            f += amp * math.sin(order * theta + ph)
        if self.async_on:
            f += self.async_amp * math.sin(self.async_w * t)
            if self.noise:
                i = self._i
                if i >= len(self._buf):
                    self._buf = array("d", self._rng.standard_normal(8192).tobytes())   # (as plant._refill_noise)
                    i = 0
                self._i = i + 1
                self._state = self._a * self._state + self._g * self._buf[i]
                f += self._state
        return f
