"""The simulated fast tool servo: plant, actuator, sensor and spindle.

Paper eq. (3)/(4):  m y'' + k_c y' + k_f y = F_pzt - H - F_c - Q, i.e.
x2' = -a1 x1 - a2 x2 + b u + f with f = -(H + F_c + Q)/m.  Here:

* the LTI part is discretised exactly (zero-order hold through the matrix
  exponential, :func:`fts_control.core.model.zoh`), optionally with an unmodelled
  high-frequency mode in series (§5.2, Fig. 5);
* H(t) is a Bouc-Wen hysteresis acting on the piezo voltage (:class:`BoucWen`);
* F_c(t), the 1 N load of §5.3.4, the multi-frequency disturbance of §5.3.5 and a
  non-synchronous disturbance are forces in N (:mod:`fts_sim.disturbance`);
* model uncertainty is the plant's own a1, a2, b differing from the controller's;
* the rig's 16-bit DAC (saturating at +-10 V), a one-sample computation delay,
  and a 1.2 nm encoder with white noise (§5.1).

Everything is SI (metres, volts, seconds, newtons).  The per-sample path uses
plain floats; numpy only builds matrices and noise blocks.  No rclpy here: the
simulator node and the offline experiment both drive this class.
"""
from __future__ import annotations

import math
from array import array
from collections import deque
from typing import Any, Mapping

import numpy as np

from fts_control.core.config import DisturbanceConfig, HfModeConfig, HysteresisConfig, PlantConfig, SpindleConfig
from fts_control.core.model import zoh

from .disturbance import Disturbance
from .spindle import Spindle


class BoucWen:
    """Rate-independent Bouc-Wen hysteresis (n = 1) in volt units.

    dh = alpha du - beta |du| h - gamma du |h|;  the piezo sees u - h.  The loop
    width for the paper's 20 um / 40 Hz stroke is about 12 % of the stroke with
    the defaults (checked in test_plant.py).
    """

    __slots__ = ("alpha", "beta", "gamma", "h", "u_prev")

    def __init__(self, alpha: float, beta: float, gamma: float) -> None:
        self.alpha, self.beta, self.gamma = alpha, beta, gamma
        self.h = 0.0
        self.u_prev = 0.0

    @classmethod
    def from_config(cls, cfg: HysteresisConfig) -> BoucWen:
        return cls(cfg.alpha, cfg.beta, cfg.gamma)

    def step(self, u: float) -> float:
        out, self.h, self.u_prev = self.next(u)
        return out

    def next(self, u: float) -> tuple[float, float, float]:
        """The step to ``u`` without taking it: (the piezo's voltage u - h, the new h, the new u_prev)."""
        du = u - self.u_prev
        h = self.h
        # explicit update, sub-stepped when a voltage step is large: one step of
        # (beta + |gamma|) |du| > 0.1 would overshoot (and diverge at > 2)
        stiff = (self.beta + abs(self.gamma)) * abs(du)
        n = 1 if stiff <= 0.1 else int(stiff / 0.1) + 1
        d = du / n
        ad = abs(d)
        for _ in range(n):
            h += self.alpha * d - self.beta * ad * h - self.gamma * d * abs(h)
        return u - h, h, u


class FtsPlant:
    """Plant + DAC + hysteresis + disturbances + encoder + spindle, one sample at a time.

    Usage per sample: the controller computes u from ``plant.measure()`` (the
    encoder), ``plant.spindle.theta`` and ``plant.spindle.omega``; ``plant.apply(u)``
    advances to t_{k+1} (:mod:`fts_control.core.closed_loop` is that loop).  The plant
    is never reset between iterations (continuous operation).
    """

    def __init__(self, p: Mapping[str, Any]) -> None:
        """The rig of the validated ``p``: plant.*, hf_mode.*, hysteresis.*, dac.*, sensor.*, spindle.*, forces."""
        cfg = PlantConfig.from_params(p)
        hf = HfModeConfig.from_params(p)
        hyst = HysteresisConfig.from_params(p)
        self.ts = float(cfg.sample_time)
        self.model = cfg.true_model
        self.mass = float(cfg.moving_mass)
        m = self.model
        # States: [y, y', z, z'] with z the tool tip behind the HF mode, or [y, y'].
        if hf.enabled:
            wh = 2 * math.pi * hf.freq_hz
            zh = hf.zeta
            a = np.array([[0, 1, 0, 0],
                          [-m.a1, -m.a2, 0, 0],
                          [0, 0, 0, 1],
                          [wh * wh, 0, -wh * wh, -2 * zh * wh]], dtype=float)
            b = np.array([[0, 0], [m.b, 1.0], [0, 0], [0, 0]], dtype=float)
            self.out_index = 2
        else:
            a = np.array([[0, 1], [-m.a1, -m.a2]], dtype=float)
            b = np.array([[0, 0], [m.b, 1.0]], dtype=float)
            self.out_index = 0
        phi, gam = zoh(a, b, self.ts)
        self._phi = [[float(v) for v in row] for row in phi]
        self._gu = [float(v) for v in gam[:, 0]]
        self._gd = [float(v) for v in gam[:, 1]]
        self.n = a.shape[0]
        # the same numbers row by row as plain tuples: apply() reads them without nested indexing (the 4-state
        # update was ~6 of the plant's ~13 us a sample in the real-time loop; the arithmetic, and so every
        # figure, is the same to the last bit: the same products summed in the same order)
        self._rows = tuple(tuple(self._phi[i]) + (self._gu[i], self._gd[i]) for i in range(self.n))
        self.x = [0.0] * self.n

        self.hyst = BoucWen.from_config(hyst) if hyst.enabled else None
        self.dac_range = float(cfg.dac_range)
        bits = int(cfg.dac_bits)
        self.dac_step = 2.0 * self.dac_range / (2 ** bits) if bits > 0 else 0.0
        self.quantum = float(cfg.sensor_quantum)
        self.noise_rms = float(cfg.sensor_noise_rms)
        self.delay = int(cfg.delay_samples)
        self._pending: deque[float] = deque([0.0] * self.delay)
        self._ahead: tuple | None = None      # the next interval, computed by prepare()

        self.rng = np.random.default_rng(int(cfg.seed))
        self._noise: array | list[float] = []
        self._noise_i = 0
        self.spindle = Spindle.from_config(SpindleConfig.from_params(p))
        self.disturbance = Disturbance(DisturbanceConfig.from_params(p), self.rng)
        self.k = 0
        self.u_applied = 0.0   # voltage on the amplifier input during the last interval, V

    # -- sensing --------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.k * self.ts

    @property
    def y_true(self) -> float:
        return self.x[self.out_index]

    def _white(self) -> float:
        i = self._noise_i
        if i >= len(self._noise):
            self._refill_noise()
            i = 0
        self._noise_i = i + 1
        return self._noise[i]

    def _refill_noise(self) -> None:
        # a typed copy of the block: indexed as floats like a list, made ~100 us faster than .tolist() here
        self._noise = array("d", self.rng.standard_normal(8192).tobytes())
        self._noise_i = 0

    def measure(self) -> float:
        """Encoder reading at t_k: quantised to sensor.quantum, with white noise."""
        y = self.x[self.out_index]
        if self.noise_rms > 0.0:
            y += self.noise_rms * self._white()
        q = self.quantum
        if q > 0.0:
            y = round(y / q) * q
        return y

    # -- actuation ------------------------------------------------------------
    def dac(self, u: float) -> float:
        """16-bit DAC on +-range: quantise, saturate; NaN becomes 0 V (the DAC holds a number)."""
        if u != u:
            u = 0.0
        r = self.dac_range
        if u > r:
            u = r
        elif u < -r:
            u = -r
        q = self.dac_step
        if q > 0.0:
            u = round(u / q) * q
        return u

    def apply(self, u_cmd: float) -> None:
        """Take the command for sample k and advance the plant to t_{k+1}."""
        ahead, self._ahead = self._ahead, None
        if self.delay:
            self._pending.append(u_cmd)
            u_cmd = self._pending.popleft()
        # prepare() computed it already from the queue's head, which is u_cmd now
        self._take(*(ahead if ahead is not None else self._interval(u_cmd)))

    def prepare(self) -> bool:
        """Compute the next interval (t_k to t_{k+1}) now, ahead of its command; :meth:`apply` then only takes it.

        With a computation delay (``plant.delay_samples`` >= 1) the voltage over that interval is a command that
        came before, the head of the delay queue, so the state at t_{k+1} does not depend on the command
        :meth:`apply` is given next: a drive composed with the controller (the real-time loop) calls this right
        after a command, and the latch that follows has only the sample left to hand out, off the deadline's path
        (its ~7 us of arithmetic, 2026-12-24).  The sensor's next block of noise, when the next sample needs one, is
        drawn here too.  The numbers are the same to the last bit: the same arithmetic, and the noise drawn in the
        same order (after this sample's :meth:`measure` and the force's draws, before the next sample's).
        What may change in between, the spindle's speed (``set_rpm``), is not used: the force is taken at t_k's
        angle, which a speed change keeps, and the spindle advances when the interval is taken.  Returns False
        (nothing computed) without a delay: the interval's voltage is the next command itself."""
        if not self.delay:
            return False
        if self._ahead is None:
            self._ahead = self._interval(self._pending[0])
            if self.noise_rms > 0.0 and self._noise_i >= len(self._noise):
                # the next measure()'s block of sensor noise, drawn now (after the force's draws, as it would be):
                # at the latch it cost that sample 350 us, every 8 192 samples (2026-12-24)
                self._refill_noise()
        return True

    def _interval(self, u_cmd: float) -> tuple:
        """The interval t_k to t_{k+1} under ``u_cmd`` (its DAC voltage, hysteresis state, plant state), not taken."""
        u = self.dac(u_cmd)
        u_applied = u
        hyst = None
        if self.hyst is not None:
            u, h, u_prev = self.hyst.next(u)
            hyst = (h, u_prev)
        sp = self.spindle
        accel = -self.disturbance.force(self.k * self.ts, sp.theta) / self.mass
        if self.n == 4:
            x0, x1, x2, x3 = self.x
            (a0, a1, a2, a3, ag, ad), (b0, b1, b2, b3, bg, bd), (c0, c1, c2, c3, cg, cd), \
                (d0, d1, d2, d3, dg, dd) = self._rows
            x = [a0 * x0 + a1 * x1 + a2 * x2 + a3 * x3 + ag * u + ad * accel,
                 b0 * x0 + b1 * x1 + b2 * x2 + b3 * x3 + bg * u + bd * accel,
                 c0 * x0 + c1 * x1 + c2 * x2 + c3 * x3 + cg * u + cd * accel,
                 d0 * x0 + d1 * x1 + d2 * x2 + d3 * x3 + dg * u + dd * accel]
        else:
            x0, x1 = self.x
            (a0, a1, ag, ad), (b0, b1, bg, bd) = self._rows
            x = [a0 * x0 + a1 * x1 + ag * u + ad * accel,
                 b0 * x0 + b1 * x1 + bg * u + bd * accel]
        return u_applied, hyst, x

    def _take(self, u_applied: float, hyst: tuple | None, x: list) -> None:
        self.u_applied = u_applied
        if hyst is not None:
            self.hyst.h, self.hyst.u_prev = hyst
        self.x = x
        self.k += 1
        self.spindle.advance_to(self.k * self.ts)
