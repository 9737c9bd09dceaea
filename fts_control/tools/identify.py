"""Open-loop plant identification by stepped sines (paper §5.2, eq. 39).

    python -m fts_control.tools.identify --offline [--scenario NAME] [--set NAME=VALUE ...]
                                   [--points N] [--output FILE.yaml] [--plot FILE.png]

Paper §5.2: the rig drives the piezo open loop with sines of 10 mV amplitude
from 0.1 Hz to 1000 Hz, computes the amplitude- and phase-frequency curves from
input and output, and approximates them by the second-order model of eq. (39),
G(s) = b / (s^2 + a2 s + a1), treating the unmodelled high-frequency modes of
the compliant mechanism (Fig. 5) as disturbance.  This module does the same:

1. **Measure** (:func:`measure_response`).  Log-spaced stepped sines, 10 mV,
   DC offset 0 V, on the offline plant with no controller.  Each frequency is
   moved to the nearest *coherent* one (an integer number of periods in an
   integer number of samples), so correlating with sin/cos over the window is
   an exact single-frequency DFT that rejects DC and the other harmonics.  The
   input phase is continuous from one frequency to the next (no voltage jump);
   each frequency starts from the state the previous one left and its first
   ``settle_s`` seconds are discarded (default 0.25 s: about nine envelope
   decay times 2/a2 = 28 ms of the paper's 247 Hz, zeta 0.023 resonance, so the
   switching transient is down to ~1e-4).  The window is at least
   ``min_periods`` periods and ``min_measure_s`` long, shortened to whole
   periods within ``max_measure_s`` at low frequency, but never below one
   period (one period of 0.1 Hz is 10 s of simulated time, ~1e5 samples).  The
   response is Y/U with U the DFT of the DAC-quantised command and Y that of
   the encoder reading (:meth:`FtsPlant.measure`), as a real rig would see it.
2. **Fit** (:func:`fit_second_order`).  A linear least squares on the complex
   data (Levy), iterated as Sanathanan-Koerner with weights 1/|A_prev(jw) H(jw)|,
   so the converged fit minimises the *relative* complex error of every point.
   Before fitting, the known sample-and-hold of the DAC (half a sample of lag,
   sinc droop) is divided out, and a pure dead time (the rig's computation
   delay) is either given or estimated by a one-dimensional search over the
   residual; the dead time is reported but is not part of the model (the
   controller predicts across it, ``delay_comp_samples``).  Only points up to
   ``band_factor`` (1.5) times the resonance are used, so the unmodelled mode
   (``hf_mode.*``, 4 kHz) does not spoil the fit.
3. **Judge**.  A fit that is not a credible second-order system raises
   :class:`IdentificationError`: a1 <= 0, b <= 0, zero or negative damping
   (a2 <= 0, or zeta below ``MIN_ZETA``), no resonance (overdamped, zeta >= 1),
   resonance sqrt(a1)/2pi outside the measured range, or an rms relative
   complex residual above ``max_residual``.
4. **Report**.  A ROS 2 parameter file with ``model.{a1,a2,b}`` that the
   controller loads (:func:`write_model_yaml`), and a Bode plot (:func:`bode_plot`).

SI units throughout (m, V, s); um and nm appear only in printed tables.
"""
# Size: over 500 lines on purpose: one procedure (§5.2): stepped sines, amplitude/phase estimation, the fit, its
# credibility checks, the Bode plot and the parameter file.
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping, Protocol, Sequence

import numpy as np
import yaml

from ..core import params as P
from ..core.model import SecondOrderModel, continuous_matrices, zoh

if TYPE_CHECKING:  # the plant is the simulator's; imported lazily at run time
    from fts_sim.plant import FtsPlant

TWO_PI = 2.0 * math.pi

#: Disturbances that would corrupt an identification; off unless --set turns them on again.
#: (Model mismatch and the unmodelled mode are properties of the plant and stay as configured.)
IDENTIFICATION_OVERRIDES: dict[str, Any] = {
    "hysteresis.enabled": False,
    "cutting.enabled": False,
    "load.force": 0.0,
    "multi_freq.enabled": False,
    "async.enabled": False,
}


#: Damping ratios below this count as zero damping (a fitted a2 of +1e-9 is round-off, not damping).
MIN_ZETA = 1e-4


class IdentificationError(RuntimeError):
    """The measured response does not give a credible second-order model.

    ``fit`` holds the rejected fit when there is one, ``measurement`` the data it
    was fitted to when known (both for a diagnostic plot).
    """

    def __init__(self, message: str, fit: "Fit | None" = None,
                 measurement: "Measurement | None" = None) -> None:
        super().__init__(message)
        self.fit = fit
        self.measurement = measurement


# ---------------------------------------------------------------------------
# measurement
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class SweepConfig:
    """The stepped-sine excitation (§5.2: 10 mV, 0.1-1000 Hz)."""

    f_min_hz: float = 0.1
    f_max_hz: float = 1000.0
    points: int = 41              # log spaced, 10 per decade over 0.1-1000 Hz
    amplitude_v: float = 0.01     # 10 mV
    offset_v: float = 0.0         # DC offset of the sine
    settle_s: float = 0.25        # discarded at the start of every frequency
    min_periods: int = 2          # measurement window: at least this many periods ...
    min_measure_s: float = 0.1    # ... and at least this long ...
    max_measure_s: float = 1.0    # ... but fewer periods when longer than this (never < 1 period)

    def check(self, sample_time: float, dac_range: float | None = None) -> None:
        """Raise ValueError on a configuration that cannot be run."""
        nyquist = 0.5 / sample_time
        if not (0.0 < self.f_min_hz < self.f_max_hz):
            raise ValueError(f"need 0 < f_min ({self.f_min_hz} Hz) < f_max ({self.f_max_hz} Hz)")
        if self.f_max_hz >= 0.5 * nyquist:
            raise ValueError(f"f_max ({self.f_max_hz} Hz) must be below half the Nyquist frequency "
                             f"({0.5 * nyquist:g} Hz at a sample time of {sample_time:g} s)")
        if self.points < 4:
            raise ValueError(f"need at least 4 frequency points (3 unknowns), got {self.points}")
        if not (self.amplitude_v > 0.0 and math.isfinite(self.amplitude_v)):
            raise ValueError(f"amplitude must be > 0 V, got {self.amplitude_v}")
        if dac_range is not None and abs(self.offset_v) + self.amplitude_v > dac_range:
            raise ValueError(f"offset {self.offset_v} V + amplitude {self.amplitude_v} V exceeds the DAC "
                             f"range +-{dac_range} V")
        if self.settle_s < 0.0 or self.min_measure_s < 0.0 or self.max_measure_s <= 0.0:
            raise ValueError("settle and measurement times must be >= 0 (max_measure_s > 0)")
        if self.min_periods < 1:
            raise ValueError(f"min_periods must be >= 1, got {self.min_periods}")

    def frequencies(self) -> np.ndarray:
        """The nominal (log-spaced) frequencies in Hz."""
        return np.logspace(math.log10(self.f_min_hz), math.log10(self.f_max_hz), self.points)

    def plan(self, freq_hz: float, sample_time: float) -> tuple[int, int, float]:
        """(periods, samples, coherent frequency in Hz) of the window for ``freq_hz``."""
        periods = max(self.min_periods, math.ceil(self.min_measure_s * freq_hz - 1e-9))
        if periods / freq_hz > self.max_measure_s:
            periods = max(1, math.floor(self.max_measure_s * freq_hz))
        samples = max(4 * periods, round(periods / (freq_hz * sample_time)))
        return periods, samples, periods / (samples * sample_time)


@dataclass(frozen=True)
class FrequencyPoint:
    """One stepped sine: the complex response y/u at a coherent frequency."""

    freq_hz: float
    response: complex    # m/V, encoder over DAC command (includes DAC hold and dead time)
    periods: int
    samples: int         # in the measurement window (the settling samples are extra)

    @property
    def magnitude(self) -> float:
        """|y/u| in m/V."""
        return abs(self.response)

    @property
    def phase_deg(self) -> float:
        """Phase of y/u in degrees, wrapped to (-180, 180]."""
        return math.degrees(math.atan2(self.response.imag, self.response.real))


@dataclass(frozen=True)
class Measurement:
    """The whole sweep: one point per frequency, in the order measured (ascending)."""

    points: tuple[FrequencyPoint, ...]
    sample_time: float
    amplitude_v: float
    total_samples: int   # settling included
    #: every sample when the drive reported the voltage it applied (see :func:`correct_for_applied`)
    record: "AppliedRecord | None" = field(default=None, repr=False, compare=False)


    @property
    def freq_hz(self) -> np.ndarray:
        return np.array([p.freq_hz for p in self.points])

    @property
    def response(self) -> np.ndarray:
        return np.array([p.response for p in self.points])


@dataclass(frozen=True)
class AppliedRecord:
    """The sweep sample by sample, with what the drive applied: for :func:`correct_for_applied`."""

    y: tuple[float, ...]            # encoder, m
    u_command: tuple[float, ...]    # the sine's voltage through the DAC, V (what offline applies)
    u_applied: tuple[float, ...]    # what the drive had on its DAC over the interval after the sample, V
    windows: tuple[tuple[int, int, float, float], ...]   # per point: first sample, samples, phi0, dphi

    @property
    def deviations(self) -> int:
        """Samples whose applied voltage was not the commanded one (late or held commands)."""
        return sum(1 for a, c in zip(self.u_applied, self.u_command) if a != c)


class Drive(Protocol):
    """What :func:`measure_response` drives: the offline :class:`FtsPlant`, or a drive behind its ROS topics
    (:class:`fts_control.ros.identify_node.RosDrive`).

    Optional: ``applied_voltage() -> float | None``, called after ``apply``: the voltage the drive really had
    on its DAC over the interval from sample k to k+1 (a free-running drive holds the previous command when
    the new one comes late), or None when the drive does not report it.  With it the DFT's U is the input
    the plant saw; without it (the offline plant, a drive without the report) U is the commanded input.
    """

    ts: float
    dac_range: float

    def measure(self) -> float: ...          # encoder reading of sample k (m)
    def dac(self, u: float) -> float: ...    # the voltage the DAC puts out for u (V)
    def apply(self, u: float) -> None: ...   # command for sample k; the drive moves to k+1


def measure_response(plant: "FtsPlant | Drive", cfg: SweepConfig = SweepConfig(),
                     on_point: Callable[[int, FrequencyPoint], None] | None = None) -> Measurement:
    """Drive ``plant`` open loop with the stepped sines of ``cfg`` (§5.2) and return y/u per frequency.

    Per sample: read the encoder at t_k, send u_k = offset + A sin(phi_k) through
    the DAC, advance.  The sums of y sin, y cos, u sin, u cos over the window are
    plain floats; the response is Y/U with Y = sum y e^{-j phi}.  When the drive reports
    the voltage it applied over each interval (``applied_voltage``, see :class:`Drive`), that
    is the u of the sums (equal to the commanded one when every command came in time).
    """
    ts = plant.ts
    cfg.check(ts, plant.dac_range)
    measure, dac, apply = plant.measure, plant.dac, plant.apply
    applied = getattr(plant, "applied_voltage", None)
    rec_y: list[float] = []
    rec_c: list[float] = []
    rec_a: list[float] = []
    windows: list[tuple[int, int, float, float]] = []
    reported = [applied is not None]

    def step(y: float, u: float) -> float:
        """Send u; while the drive reports what it applied over t_k..t_{k+1} (from sample k+1's message),
        record (y, u, applied) and return the applied voltage, else u."""
        apply(u)
        if not reported[0]:
            return u
        a = applied()
        if a is None:
            reported[0] = False
            return u
        rec_y.append(y)
        rec_c.append(u)
        rec_a.append(a)
        return a
    sin, cos = math.sin, math.cos
    amp, off = cfg.amplitude_v, cfg.offset_v
    n_settle = round(cfg.settle_s / ts)
    phi = 0.0
    points: list[FrequencyPoint] = []
    total = 0
    for i, f_nominal in enumerate(cfg.frequencies()):
        periods, n, f = cfg.plan(float(f_nominal), ts)
        dphi = TWO_PI * f * ts
        for _ in range(n_settle):
            y = measure()
            step(y, dac(off + amp * sin(phi)))
            phi += dphi
        phi0 = phi
        windows.append((len(rec_y), n, phi0, dphi))
        ys = yc = us = uc = 0.0
        for k in range(n):
            ph = phi0 + k * dphi          # no accumulated round-off inside the window
            s, c = sin(ph), cos(ph)
            y = measure()
            u = step(y, dac(off + amp * s))
            ys += y * s
            yc += y * c
            us += u * s
            uc += u * c
        phi = math.fmod(phi0 + n * dphi, TWO_PI)
        total += n_settle + n
        # sum x e^{-j phi} = sum x cos - j sum x sin
        point = FrequencyPoint(f, complex(yc, -ys) / complex(uc, -us), periods, n)
        points.append(point)
        if on_point is not None:
            on_point(i, point)
    record = AppliedRecord(tuple(rec_y), tuple(rec_c), tuple(rec_a), tuple(windows)) if reported[0] else None
    return Measurement(tuple(points), ts, amp, total, record)


def _delayed(d: np.ndarray, tau: float) -> np.ndarray:
    """``d`` delayed by ``tau`` samples (fractional: linear between the neighbouring samples), zeros before."""
    tau = max(tau, 0.0) if math.isfinite(tau) else 0.0
    whole, frac = int(tau), tau - int(tau)
    out = np.zeros_like(d)
    if whole < len(d):
        out[whole:] = d[:len(d) - whole] * (1.0 - frac)
    if whole + 1 < len(d) and frac:
        out[whole + 1:] += d[:len(d) - whole - 1] * frac
    return out


def _response(a1: float, a2: float, b: float, tau: float, u: np.ndarray, ts: float) -> np.ndarray:
    """y_k of b / (s^2 + a2 s + a1) behind the DAC's zero-order hold and ``tau`` samples of dead time, from
    rest, to the voltages ``u`` (u_k over t_k..t_{k+1}; y_k depends on u up to k-1): the exact ZOH model's
    impulse response (its two modes in closed form) convolved with u by FFT."""
    phi, gam = zoh(*continuous_matrices(SecondOrderModel(a1, a2, b)), ts)
    lam, vec = np.linalg.eig(phi)
    weights = vec[0, :] * np.linalg.solve(vec, gam[:, 0])         # h_m = sum_i w_i lam_i^(m-1), m >= 1
    n = len(u)
    h = np.zeros(n)
    if n > 1:
        h[1:] = np.real(np.power.outer(lam, np.arange(n - 1)).T @ weights)
    size = 1 << (2 * n - 1).bit_length()
    return np.fft.irfft(np.fft.rfft(h, size) * np.fft.rfft(_delayed(u, tau), size), size)[:n]


def output_error_fit(rec: "AppliedRecord", ts: float, start: "Fit | None", range_hz: tuple[float, float],
                     iterations: int = 12) -> tuple[tuple[float, float, float, float], float]:
    """(a1, a2, b, delay_s) minimising sum (y - G u_applied)^2 over the whole sweep (Gauss-Newton; b and an
    offset solved linearly at each step).  The input is the one the drive applied, whatever its shape: the
    model for :func:`correct_for_applied` (a fit to the windows of a distorted input is biased).  Starts
    from the best of ``start`` and a grid of resonances over ``range_hz`` (zeta 0.05, one sample of dead time).
    Returns the model and the rms of the residual relative to the rms of y (about the mean).
    """
    y = np.asarray(rec.y)
    u = np.asarray(rec.u_applied)
    ones = np.ones_like(y)

    def resid(a1: float, a2: float, tau: float) -> tuple[np.ndarray, float]:
        g = _response(a1, a2, 1.0, tau, u, ts)
        m = np.column_stack((g, ones))
        coef, *_ = np.linalg.lstsq(m, y, rcond=None)
        return y - m @ coef, float(coef[0])

    cands = [np.array([(TWO_PI * f) ** 2, 2.0 * 0.05 * TWO_PI * f, 1.0])
             for f in np.geomspace(range_hz[0], range_hz[1], 24)]
    if start is not None and start.a1 > 0.0 and start.a2 > 0.0 and math.isfinite(start.delay_s):
        cands.insert(0, np.array([start.a1, start.a2, max(start.delay_s / ts, 0.0)]))
    th, r, b, cost = None, None, 0.0, math.inf
    for cand in cands:
        rc, bc = resid(*cand)
        if float(rc @ rc) < cost:
            th, r, b, cost = cand, rc, bc, float(rc @ rc)
    for _ in range(iterations):
        steps = np.maximum(np.abs(th) * 1e-4, (1e-3, 1e-3, 1e-3))
        jac = np.column_stack([(resid(*(th + np.eye(3)[i] * steps[i]))[0] - r) / steps[i] for i in range(3)])
        delta, *_ = np.linalg.lstsq(jac, -r, rcond=None)
        lam = 1.0
        while lam > 1e-3:                      # a step that lowers the cost (halved until it does)
            cand = th + lam * delta
            if cand[0] > 0.0 and cand[1] > 0.0 and cand[2] >= 0.0:
                rc, bc = resid(*cand)
                if float(rc @ rc) < cost:
                    break
            lam *= 0.5
        else:
            break
        done = np.all(np.abs(lam * delta) <= np.abs(th) * 1e-7 + 1e-9)
        th, r, b, cost = cand, rc, bc, float(rc @ rc)
        if done:
            break
    spread = float(np.std(y)) * math.sqrt(len(y))
    return (float(th[0]), float(th[1]), b, float(th[2]) * ts), math.sqrt(cost) / spread if spread > 0 else math.inf


def correct_for_applied(meas: Measurement, model: tuple[float, float, float, float]) -> Measurement:
    """The sweep as the commanded input would have given it: y minus the response of ``model`` (a1, a2, b,
    delay_s; :func:`output_error_fit`) to the deviation (applied - commanded), then Y/U with the commanded
    U: the offline sums, and the offline fit's biases (hold, dead time, unmodelled modes) with them.

    The applied voltage as U alone leaves a sine with held steps: its broadband part rings the resonance
    and leaks into the windows (a1 and b 1 % off, a2 up to 20 % with stalls of ~100 samples).
    Unchanged without a record or deviation (a lockstep drive: bit for bit the offline measurement).
    """
    rec = meas.record
    if rec is None or not rec.deviations:
        return meas
    ts = meas.sample_time
    a1, a2, b, delay_s = model
    d = np.asarray(rec.u_applied) - np.asarray(rec.u_command)
    y = np.asarray(rec.y) - _response(a1, a2, b, delay_s / ts, d, ts)
    uc = np.asarray(rec.u_command)
    points = []
    for (start, n, phi0, dphi), pt in zip(rec.windows, meas.points):
        ph = phi0 + np.arange(n) * dphi
        s, c = np.sin(ph), np.cos(ph)
        yw, uw = y[start:start + n], uc[start:start + n]
        resp = complex(float(yw @ c), -float(yw @ s)) / complex(float(uw @ c), -float(uw @ s))
        points.append(FrequencyPoint(pt.freq_hz, resp, pt.periods, pt.samples))
    return Measurement(tuple(points), ts, meas.amplitude_v, meas.total_samples, rec)


def fit_applied(meas: Measurement, delay_s: float | None = None, *, band_factor: float = 1.5,
                max_residual: float = 0.05) -> tuple[Measurement, "Fit"]:
    """Fit eq. (39) to a sweep whose drive reported deviations from the commanded input (late or held
    commands): a start from the applied-voltage DFT, the output-error model of the whole record
    (:func:`output_error_fit`), the sweep corrected by it (:func:`correct_for_applied`), and the fit of that.
    Without deviations: the plain fit of ``meas`` (lockstep: the offline one, bit for bit)."""
    rec = meas.record
    if rec is None or not rec.deviations:
        return meas, fit_second_order(meas.freq_hz, meas.response, meas.sample_time, delay_s,
                                      band_factor=band_factor, max_residual=max_residual)
    try:
        start: Fit | None = fit_second_order(meas.freq_hz, meas.response, meas.sample_time, delay_s,
                                             band_factor=band_factor, max_residual=math.inf)
    except (IdentificationError, ValueError, np.linalg.LinAlgError) as exc:
        start = getattr(exc, "fit", None)
    f = meas.freq_hz
    model, rel = output_error_fit(rec, meas.sample_time, start, (float(f.min()), float(f.max())))
    if not rel <= max_residual:
        raise IdentificationError(f"the second-order model does not explain the encoder for the voltage the drive "
                                  f"applied: rms relative residual {rel:.3g} > {max_residual:.3g} (late or held "
                                  "commands cannot be accounted for)", start)
    out = correct_for_applied(meas, model)
    return out, fit_second_order(out.freq_hz, out.response, out.sample_time, delay_s,
                                 band_factor=band_factor, max_residual=max_residual)


# ---------------------------------------------------------------------------
# fit
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Fit:
    """b / (s^2 + a2 s + a1) in series with a dead time, fitted to a frequency response."""

    a1: float                  # 1/s^2
    a2: float                  # 1/s
    b: float                   # m/(V s^2)
    delay_s: float             # dead time besides the DAC hold (not part of the model)
    residual: float            # rms relative complex error over the points used
    band_hz: tuple[float, float]         # frequencies of the points used
    points_used: int
    range_hz: tuple[float, float]        # measured range
    sample_time: float | None  # DAC hold compensated when set
    delay_estimated: bool = True
    used: tuple[bool, ...] = field(default=(), repr=False)

    @property
    def f_n_hz(self) -> float:
        return math.sqrt(self.a1) / TWO_PI if self.a1 > 0 else math.nan

    @property
    def zeta(self) -> float:
        return self.a2 / (2.0 * math.sqrt(self.a1)) if self.a1 > 0 else math.nan

    @property
    def dc_gain(self) -> float:
        """b/a1 in m/V."""
        return self.b / self.a1 if self.a1 != 0 else math.nan

    @property
    def delay_samples(self) -> float:
        return self.delay_s / self.sample_time if self.sample_time else math.nan

    def model(self) -> SecondOrderModel:
        """The controller's model (raises ValueError on non-positive parameters)."""
        return SecondOrderModel(self.a1, self.a2, self.b)

    def model_response(self, freq_hz: np.ndarray) -> np.ndarray:
        """G(j w) = b / (a1 - w^2 + j a2 w) in m/V (the model alone)."""
        w = TWO_PI * np.asarray(freq_hz, dtype=float)
        return self.b / (self.a1 - w * w + 1j * self.a2 * w)

    def response(self, freq_hz: np.ndarray) -> np.ndarray:
        """What the rig sees: G(j w) times the dead time and, when sampled, the DAC hold."""
        f = np.asarray(freq_hz, dtype=float)
        return self.model_response(f) * _io_factor(f, self.delay_s, self.sample_time)

    def as_dict(self) -> dict[str, Any]:
        return {"a1": self.a1, "a2": self.a2, "b": self.b, "residual": self.residual,
                "f_n_hz": self.f_n_hz, "zeta": self.zeta, "dc_gain_m_per_v": self.dc_gain,
                "delay_s": self.delay_s, "delay_samples": self.delay_samples,
                "delay_estimated": self.delay_estimated,
                "band_hz": list(self.band_hz), "points_used": self.points_used,
                "range_hz": list(self.range_hz)}


def _io_factor(freq_hz: np.ndarray, delay_s: float, sample_time: float | None) -> np.ndarray:
    """Dead time e^{-j w tau} and zero-order hold e^{-j w T/2} sinc(f T) of the DAC."""
    w = TWO_PI * freq_hz
    if sample_time:
        return np.exp(-1j * w * (delay_s + 0.5 * sample_time)) * np.sinc(freq_hz * sample_time)
    return np.exp(-1j * w * delay_s)


def _levy_sk(w: np.ndarray, h: np.ndarray, iterations: int) -> tuple[float, float, float]:
    """a1, a2, b minimising sum |(A(jw) h - b) / (A_prev(jw) h)|^2, A(s) = s^2 + a2 s + a1.

    The equation error A h - b = 0 is linear in (a1, a2, b):
    a1 h + a2 (jw h) - b = w^2 h.  The first pass (A_prev = 1) is Levy's method
    with weights 1/|h|; the Sanathanan-Koerner iterations then divide by the
    previous denominator so the error becomes (h - b/A)/h, the relative error.
    """
    cols = np.column_stack([h, 1j * w * h, -np.ones_like(h)])
    rhs = w * w * h
    a_prev = np.ones_like(h)
    x = np.zeros(3)
    for _ in range(iterations):
        wt = 1.0 / np.abs(a_prev * h)
        m = cols * wt[:, None]
        r = rhs * wt
        mm = np.vstack([m.real, m.imag])
        rr = np.concatenate([r.real, r.imag])
        scale = np.linalg.norm(mm, axis=0)
        scale[scale == 0.0] = 1.0
        x_new = np.linalg.lstsq(mm / scale, rr, rcond=None)[0] / scale
        converged = np.all(np.abs(x_new - x) <= 1e-12 * np.abs(x_new))
        x = x_new
        a_prev = x[0] - w * w + 1j * x[1] * w
        if converged or not np.all(np.isfinite(a_prev)) or np.any(a_prev == 0):
            break
    return float(x[0]), float(x[1]), float(x[2])


def _residual(w: np.ndarray, h: np.ndarray, x: tuple[float, float, float]) -> float:
    g = x[2] / (x[0] - w * w + 1j * x[1] * w)
    return float(np.sqrt(np.mean(np.abs((h - g) / h) ** 2)))


def fit_second_order(freq_hz: Sequence[float] | np.ndarray, response: Sequence[complex] | np.ndarray,
                     sample_time: float | None = None, delay_s: float | None = None, *,
                     max_delay_s: float | None = None, band_factor: float = 1.5,
                     max_residual: float = 0.05, iterations: int = 20) -> Fit:
    """Fit b/(s^2 + a2 s + a1) (eq. 39) to a measured complex response y/u in m/V.

    ``sample_time``: when given, the data were sampled through a DAC hold, whose
    e^{-j w T/2} sinc(f T) is divided out.  ``delay_s``: a known dead time; None
    estimates it in [0, max_delay_s] (default 10 samples, or 1 ms unsampled) by
    minimising the residual.  Only points up to ``band_factor`` times the
    resonance are used (all points when that leaves fewer than four).

    Raises IdentificationError when the fit is not a credible second-order
    system (see the module docstring) and ValueError on malformed input.
    """
    f = np.asarray(freq_hz, dtype=float)
    h = np.asarray(response, dtype=complex)
    if f.ndim != 1 or f.shape != h.shape:
        raise ValueError("freq_hz and response must be 1-D arrays of the same length")
    if f.size < 4:
        raise ValueError(f"need at least 4 frequency points, got {f.size}")
    if not (np.all(np.isfinite(f)) and np.all(f > 0) and np.all(np.isfinite(h)) and np.all(h != 0)):
        raise ValueError("frequencies must be finite and > 0, responses finite and non-zero")
    if band_factor <= 1.0:
        raise ValueError(f"band_factor must be > 1, got {band_factor}")
    order = np.argsort(f)
    f, h = f[order], h[order]
    w = TWO_PI * f
    if max_delay_s is None:
        max_delay_s = 10.0 * sample_time if sample_time else 1e-3

    def corrected(tau: float) -> np.ndarray:
        return h / _io_factor(f, tau, sample_time)

    def fit_at(tau: float, sel: np.ndarray) -> tuple[tuple[float, float, float], float]:
        hc = corrected(tau)[sel]
        x = _levy_sk(w[sel], hc, iterations)
        return x, _residual(w[sel], hc, x)

    def best_delay(sel: np.ndarray) -> float:
        if delay_s is not None:
            return float(delay_s)
        grid = np.linspace(0.0, max_delay_s, 41)
        res = [fit_at(float(t), sel)[1] for t in grid]
        i = int(np.nanargmin(res))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
        g = (math.sqrt(5.0) - 1.0) / 2.0          # golden-section refinement in the bracket
        c, d = hi - g * (hi - lo), lo + g * (hi - lo)
        rc, rd = fit_at(c, sel)[1], fit_at(d, sel)[1]
        for _ in range(40):
            if rc < rd:
                hi, d, rd = d, c, rc
                c = hi - g * (hi - lo)
                rc = fit_at(c, sel)[1]
            else:
                lo, c, rc = c, d, rd
                d = lo + g * (hi - lo)
                rd = fit_at(d, sel)[1]
        return 0.5 * (lo + hi)

    def band(f_res: float) -> np.ndarray:
        sel = f <= band_factor * f_res
        return sel if sel.sum() >= 4 else np.ones_like(f, dtype=bool)

    # start from the measured peak (after removing a mid-range dead time guess), then
    # re-select on the fitted resonance until the set of points stops changing
    tau0 = 0.5 * max_delay_s if delay_s is None else float(delay_s)
    sel = band(float(f[np.argmax(np.abs(corrected(tau0)))]))
    for _ in range(5):
        tau = best_delay(sel)
        x, res = fit_at(tau, sel)
        new = band(math.sqrt(x[0]) / TWO_PI) if x[0] > 0 else np.ones_like(f, dtype=bool)
        if np.array_equal(new, sel):
            break
        sel = new
    else:  # the selection kept changing: settle for a fit on the last one
        tau = best_delay(sel)
        x, res = fit_at(tau, sel)
    a1, a2, b = x
    used = np.zeros(f.size, dtype=bool)
    used[order[sel]] = True
    fit = Fit(a1=a1, a2=a2, b=b, delay_s=float(tau), residual=res,
              band_hz=(float(f[sel].min()), float(f[sel].max())), points_used=int(sel.sum()),
              range_hz=(float(f[0]), float(f[-1])), sample_time=sample_time,
              delay_estimated=delay_s is None, used=tuple(bool(u) for u in used))
    check_credible(fit, max_residual)
    return fit


def check_credible(fit: Fit, max_residual: float = 0.05) -> None:
    """Raise IdentificationError unless ``fit`` is a credible second-order plant."""
    what = (f"fitted a1 = {fit.a1:.6g} 1/s^2, a2 = {fit.a2:.6g} 1/s, b = {fit.b:.6g} m/(V s^2), "
            f"residual {fit.residual:.3g}")
    if not all(math.isfinite(v) for v in (fit.a1, fit.a2, fit.b, fit.residual)):
        raise IdentificationError(f"the fit did not converge ({what})", fit)
    if fit.a1 <= 0.0:
        raise IdentificationError(f"not a second-order resonant system: a1 <= 0 (no stiffness; {what})", fit)
    if fit.b <= 0.0:
        raise IdentificationError(f"not credible: b <= 0 (the gain has the wrong sign or is zero; {what})", fit)
    if fit.a2 <= 0.0 or fit.zeta < MIN_ZETA:
        raise IdentificationError(f"not credible: zero or negative damping, a2 <= 0 or zeta < {MIN_ZETA:g} "
                                  f"(an unstable or undamped plant; {what})", fit)
    if fit.zeta >= 1.0:
        raise IdentificationError(f"no resonance: the fit is overdamped (zeta = {fit.zeta:.3g} >= 1, two real "
                                  f"poles), not the lightly damped flexure of eq. (39) ({what})", fit)
    lo, hi = fit.range_hz
    if not lo <= fit.f_n_hz <= hi:
        raise IdentificationError(f"the resonance sqrt(a1)/2pi = {fit.f_n_hz:.4g} Hz lies outside the measured "
                                  f"range {lo:.4g}-{hi:.4g} Hz ({what})", fit)
    if fit.residual > max_residual:
        raise IdentificationError(f"the second-order model does not fit the measurement: rms relative residual "
                                  f"{fit.residual:.3g} > {max_residual:.3g} ({what})", fit)


# ---------------------------------------------------------------------------
# offline identification, output
# ---------------------------------------------------------------------------
def identification_params(scenario: str = "nominal", profile: str = "tuned", files: Iterable[str] = (),
                          overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Parameters of the scenario with IDENTIFICATION_OVERRIDES applied, then ``overrides``."""
    return P.load(scenario, profile, files, {**IDENTIFICATION_OVERRIDES, **(overrides or {})})


def identify_offline(p: Mapping[str, Any], cfg: SweepConfig = SweepConfig(), *,
                     delay_s: float | None = None, band_factor: float = 1.5, max_residual: float = 0.05,
                     on_point: Callable[[int, FrequencyPoint], None] | None = None,
                     ) -> tuple[Measurement, Fit]:
    """Measure the simulated plant built from ``p`` and fit eq. (39) to it.

    On refusal the IdentificationError carries ``measurement`` as well as ``fit``.
    """
    from fts_sim.plant import FtsPlant  # noqa: WPS433 - the plant is the simulator's

    plant = FtsPlant(p)
    meas = measure_response(plant, cfg, on_point)
    try:
        fit = fit_second_order(meas.freq_hz, meas.response, meas.sample_time, delay_s,
                               band_factor=band_factor, max_residual=max_residual)
    except IdentificationError as exc:
        exc.measurement = meas
        raise
    return meas, fit


def write_model_yaml(path: str | Path, fit: Fit, meas: Measurement | None = None, source: str = "",
                     resonances: Sequence[Resonance] | None = None) -> Path:
    """ROS 2 parameter file ``/**: {ros__parameters: {model: {a1, a2, b}}}`` with a comment header."""
    path = Path(path)
    now = _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")
    lo, hi = fit.range_hz
    lines = [
        "# Plant model identified by python -m fts_control.tools.identify (paper §5.2, eq. 39):",
        "#   G(s) = b / (s^2 + a2 s + a1); SI units: a1 1/s^2, a2 1/s, b m/(V s^2)",
        f"# date: {now}",
    ]
    if source:
        lines.append(f"# source: {source}")
    if meas is not None:
        lines.append(f"# excitation: {len(meas.points)} stepped sines of {meas.amplitude_v * 1e3:g} mV, "
                     f"{lo:.4g}-{hi:.4g} Hz")
    lines += [
        f"# frequency range: {lo:.4g}-{hi:.4g} Hz measured, {fit.band_hz[0]:.4g}-{fit.band_hz[1]:.4g} Hz "
        f"fitted ({fit.points_used} points)",
        f"# residual: {fit.residual:.4g} (rms relative complex error of the fit)",
        f"# f_n = {fit.f_n_hz:.5g} Hz, zeta = {fit.zeta:.4g}, dc gain = {fit.dc_gain * 1e6:.5g} um/V, "
        f"dead time {fit.delay_s * 1e6:.4g} us ({'estimated' if fit.delay_estimated else 'given'}; "
        "not part of the model, see delay_comp_samples)",
    ]
    body = {"/**": {"ros__parameters": {"model": {"a1": float(fit.a1), "a2": float(fit.a2),
                                                   "b": float(fit.b)}}}}
    if resonances is not None:
        # issue 13: the controller derives delay compensation, preview, notches, gain bound and learning filter
        v = commissioning_values(fit, resonances)
        lines.append("# ident.*: measured delay and the resonances above the fit (core/commissioning.py derives "
                     "delay_comp_samples, preview_samples, notch.*, the gain bound and the learning filter)")
        lines += [f"#   resonance {r.freq_hz:.1f} Hz, zeta {r.zeta:.4f}, |measured/fit| {r.peak:.1f}"
                  for r in resonances]
        body["/**"]["ros__parameters"]["ident"] = {"delay_samples": v["ident.delay_samples"],
                                                   "resonance_hz": v["ident.resonance_hz"],
                                                   "resonance_zeta": v["ident.resonance_zeta"]}
    path.write_text("\n".join(lines) + "\n" + yaml.safe_dump(body, default_flow_style=False, sort_keys=False))
    return path


def bode_plot(path: str | Path, meas: Measurement, fit: Fit | None = None, title: str = "") -> Path:
    """Bode plot (PNG) of the measurement vs the fit: |y/u| in dB re 1 um/V, phase in degrees."""
    import matplotlib  # noqa: WPS433 - optional, only for --plot
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: WPS433

    f = meas.freq_hz
    h = meas.response
    fd = np.logspace(math.log10(f.min()), math.log10(f.max()), 2000)
    db = lambda x: 20.0 * np.log10(np.abs(x) / 1e-6)  # noqa: E731 - dB re 1 um/V
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(8.0, 7.0))
    ax_m.semilogx(f, db(h), "o", ms=4, color="tab:blue", label="measured (encoder / DAC)")
    ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(h))), "o", ms=4, color="tab:blue", label="measured")
    if fit is not None:
        seen = fit.response(fd)
        ax_m.semilogx(fd, db(seen), "-", color="tab:red", label="fit incl. dead time and DAC hold")
        ax_m.semilogx(fd, db(fit.model_response(fd)), "--", color="tab:gray", lw=1,
                      label="model b/(s²+a2 s+a1)")
        ax_p.semilogx(fd, np.degrees(np.unwrap(np.angle(seen))), "-", color="tab:red", label="fit")
        ax_p.semilogx(fd, np.degrees(np.unwrap(np.angle(fit.model_response(fd)))), "--", color="tab:gray",
                      lw=1, label="model")
        for ax in (ax_m, ax_p):
            ax.axvspan(fit.band_hz[0], fit.band_hz[1], color="tab:green", alpha=0.07, label="fitted band")
            if math.isfinite(fit.f_n_hz) and fit.f_n_hz > 0:
                ax.axvline(fit.f_n_hz, color="tab:red", lw=0.6, ls=":")
        if not title:
            title = (f"a1 = {fit.a1:.4g} 1/s², a2 = {fit.a2:.4g} 1/s, b = {fit.b:.4g} m/(V s²); "
                     f"f_n = {fit.f_n_hz:.4g} Hz, ζ = {fit.zeta:.3g}, residual {fit.residual:.2g}")
    ax_m.set_ylabel("magnitude [dB re 1 µm/V]")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="lower left")
    fig.suptitle(title or "open-loop frequency response (paper §5.2, Fig. 5)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------
# resonances above the fit and the commissioning file (issue 13)
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class HighBandSweep(SweepConfig):
    """Stepped sines above the fitted band, up to just below Nyquist, to find the unmodelled modes.

    Larger amplitude (the response falls as 1/f^2 up there) and short windows (a mode of
    zeta 0.01 at 2 kHz settles in 1/(zeta w) = 8 ms).
    """

    f_min_hz: float = 800.0
    f_max_hz: float = 4900.0
    points: int = 60
    amplitude_v: float = 0.2
    settle_s: float = 0.04
    min_periods: int = 20
    min_measure_s: float = 0.02
    max_measure_s: float = 0.1

    def plan(self, freq_hz: float, sample_time: float) -> tuple[int, int, float]:
        """As :meth:`SweepConfig.plan`, but up to Nyquist (at least 2.05 samples a period, not 4)."""
        periods = max(self.min_periods, math.ceil(self.min_measure_s * freq_hz - 1e-9))
        samples = max(math.ceil(2.05 * periods), round(periods / (freq_hz * sample_time)))
        return periods, samples, periods / (samples * sample_time)

    def check(self, sample_time: float, dac_range: float | None = None) -> None:
        if not (0.0 < self.f_min_hz < self.f_max_hz < 0.5 / sample_time):
            raise ValueError(f"high band {self.f_min_hz}-{self.f_max_hz} Hz must lie below Nyquist "
                             f"({0.5 / sample_time:g} Hz)")
        if dac_range is not None and abs(self.offset_v) + self.amplitude_v > dac_range:
            raise ValueError(f"amplitude {self.amplitude_v} V exceeds the DAC range +-{dac_range} V")


#: a point counts as part of a resonance when |measured / fit| exceeds this (about 3.5 dB)
RESONANCE_RATIO = 1.5
#: the commissioning sweep: from 2 Hz (the DC gain is flat there; 0.1 Hz costs 10 s a period) to 1 kHz
COMMISSION_SWEEP = SweepConfig(f_min_hz=2.0, f_max_hz=1000.0, points=30, settle_s=0.15, max_measure_s=0.5)


@dataclass(frozen=True)
class Resonance:
    """A mode above the second-order fit, as the sampled loop sees it (aliased below Nyquist)."""

    freq_hz: float
    zeta: float
    peak: float          # |measured / fit| at the peak


def _fit_mode(freq_hz: np.ndarray, ratio: np.ndarray) -> tuple[float, float]:
    """f0, zeta of w0^2 / (s^2 + 2 zeta w0 s + w0^2) fitted to the ratio near its peak (Levy / SK)."""
    w = TWO_PI * freq_hz
    a1, a2, _ = _levy_sk(w, ratio, 20)
    if not (a1 > 0.0 and a2 > 0.0):
        i = int(np.argmax(np.abs(ratio)))
        return float(freq_hz[i]), float(1.0 / (2.0 * abs(ratio[i])))
    return math.sqrt(a1) / TWO_PI, a2 / (2.0 * math.sqrt(a1))


def find_resonances(plant: "FtsPlant | Drive", fit: Fit, cfg: HighBandSweep = HighBandSweep(),
                    max_modes: int = 3) -> tuple[list[Resonance], Measurement]:
    """Measure above the fitted band and return the resonances where |measured / fit| > RESONANCE_RATIO.

    Each peak of the coarse sweep is measured again on 25 points within +-8 % and fitted by a
    unit-DC second-order mode (its frequency and damping as the sampled loop sees them).
    """
    meas = measure_response(plant, cfg)
    f, h = meas.freq_hz, meas.response
    ratio = h / fit.response(f)
    mag = np.abs(ratio)
    found: list[Resonance] = []
    peaks = [i for i in range(len(f)) if mag[i] > RESONANCE_RATIO and mag[i] >= mag[max(i - 1, 0)]
             and mag[i] >= mag[min(i + 1, len(f) - 1)]]
    peaks.sort(key=lambda i: -mag[i])
    for i in peaks[:max_modes]:
        f0 = float(f[i])
        lo, hi = f0 * 0.92, min(f0 * 1.08, 0.49 / plant.ts)
        fine = measure_response(plant, HighBandSweep(f_min_hz=lo, f_max_hz=hi, points=25,
                                                     amplitude_v=cfg.amplitude_v, settle_s=2 * cfg.settle_s,
                                                     min_periods=cfg.min_periods, min_measure_s=2 * cfg.min_measure_s,
                                                     max_measure_s=cfg.max_measure_s))
        fr = fine.response / fit.response(fine.freq_hz)
        sel = np.abs(fr) >= 0.5 * np.abs(fr).max()
        if sel.sum() < 4:
            sel = np.ones_like(sel)
        fm, zm = _fit_mode(fine.freq_hz[sel], fr[sel])
        if not (lo * 0.9 <= fm <= hi * 1.1) or not (0.0 < zm < 0.5):
            k = int(np.argmax(np.abs(fr)))
            fm, zm = float(fine.freq_hz[k]), float(1.0 / (2.0 * abs(fr[k])))
        if all(abs(fm - r.freq_hz) > 0.05 * fm for r in found):
            found.append(Resonance(fm, zm, float(np.abs(fr).max())))
    found.sort(key=lambda r: r.freq_hz)
    return found, meas


def commissioning_values(fit: Fit, resonances: Sequence[Resonance]) -> dict[str, Any]:
    """The parameters an identification hands to the controller (core/commissioning.py derives the rest)."""
    return {"model.a1": float(fit.a1), "model.a2": float(fit.a2), "model.b": float(fit.b),
            "ident.delay_samples": round(float(fit.delay_samples), 3),
            "ident.resonance_hz": [round(r.freq_hz, 1) for r in resonances] or [0.0],
            "ident.resonance_zeta": [round(r.zeta, 4) for r in resonances] or [0.0]}


def commission_offline(p: Mapping[str, Any], low: SweepConfig = COMMISSION_SWEEP,
                       high: HighBandSweep = HighBandSweep()) -> tuple[dict[str, Any], Fit, list[Resonance]]:
    """Identify the simulated rig of ``p`` (disturbances off, IDENTIFICATION_OVERRIDES) and return the file's values."""
    from fts_sim.plant import FtsPlant  # noqa: WPS433 - the plant is the simulator's

    q = {**p, **IDENTIFICATION_OVERRIDES}
    plant = FtsPlant(q)
    meas = measure_response(plant, low)
    fit = fit_second_order(meas.freq_hz, meas.response, meas.sample_time)
    res, _ = find_resonances(plant, fit, high)
    return commissioning_values(fit, res), fit, res


# ---------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------
def print_fit(fit: "Fit") -> None:
    """The fitted model on two console lines (offline and over ROS alike)."""
    print(f"fit ({fit.points_used} points, {fit.band_hz[0]:.4g}-{fit.band_hz[1]:.4g} Hz): "
          f"a1 = {fit.a1:.6g} 1/s^2, a2 = {fit.a2:.6g} 1/s, b = {fit.b:.6g} m/(V s^2) "
          f"[{fit.b * 1e6:.6g} um/(V s^2)]")
    print(f"    f_n = {fit.f_n_hz:.5g} Hz, zeta = {fit.zeta:.4g}, dc gain = {fit.dc_gain * 1e6:.5g} um/V, "
          f"dead time = {fit.delay_samples:.3f} samples ({'estimated' if fit.delay_estimated else 'given'}), "
          f"residual = {fit.residual:.3g}")


def _wrap(text: str, width: int = 110) -> str:
    import textwrap  # noqa: WPS433
    return "\n".join(textwrap.wrap(text, width))


TABLE_HEADER = (f"{'#':>3} {'f [Hz]':>10} {'|G| [um/V]':>11} {'|G| [dB]':>9} {'phase [deg]':>11} "
                f"{'periods':>7} {'samples':>7}")


class _TablePrinter:
    """Rows of frequency / amplitude / phase as they are measured (phase unwrapped along the sweep)."""

    def __init__(self, file: Any = None) -> None:
        self.file = file  # None: sys.stdout at the time of printing
        self.prev = 0.0

    def __call__(self, i: int, pt: FrequencyPoint) -> None:
        ph = pt.phase_deg
        ph += 360.0 * round((self.prev - ph) / 360.0)
        self.prev = ph
        mag_um = pt.magnitude * 1e6
        print(f"{i + 1:>3} {pt.freq_hz:>10.4g} {mag_um:>11.5g} {20 * math.log10(mag_um):>9.3f} {ph:>11.3f} "
              f"{pt.periods:>7d} {pt.samples:>7d}", file=self.file, flush=True)


def _parse_delay(text: str) -> float | None:
    if text == "auto":
        return None
    value = float(text)
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"expected 'auto' or samples >= 0, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    from .experiment import parse_sets  # noqa: WPS433 - same --set syntax as the experiment

    overridden = ", ".join(f"{k}={str(v).lower()}" for k, v in IDENTIFICATION_OVERRIDES.items())
    ap = argparse.ArgumentParser(
        prog="python -m fts_control.tools.identify", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"Identification scenario: the parameters of --scenario with the disturbances that would "
               f"corrupt an identification turned off: {overridden} (turn one on again with --set, e.g. "
               f"--set hysteresis.enabled=true).  Model mismatch (plant.mismatch_*) and the unmodelled mode "
               f"(hf_mode.*) belong to the plant and stay as the scenario sets them.  The last line of "
               f"stdout is one JSON object (a1, a2, b in SI, residual, ...).  Exit status 2 on a refused "
               f"fit or bad arguments.")
    ap.add_argument("--offline", action="store_true", help="identify the simulated plant (the only mode for now)")
    ap.add_argument("--scenario", default="nominal", help="scenario name in config/scenarios, or a YAML path")
    ap.add_argument("--profile", default="tuned", help="parameter profile (tuned or paper)")
    ap.add_argument("--params-file", action="append", default=[], help="extra parameter file(s), applied last")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override one parameter (YAML value), e.g. --set plant.mismatch_a1=0")
    d = SweepConfig()
    ap.add_argument("--points", type=int, default=d.points, help=f"number of frequencies (default {d.points})")
    ap.add_argument("--f-min", type=float, default=d.f_min_hz, help=f"lowest frequency, Hz (default {d.f_min_hz})")
    ap.add_argument("--f-max", type=float, default=d.f_max_hz, help=f"highest frequency, Hz (default {d.f_max_hz})")
    ap.add_argument("--amplitude", type=float, default=d.amplitude_v, help="sine amplitude, V (default 0.01)")
    ap.add_argument("--settle", type=float, default=d.settle_s,
                    help=f"settling time discarded at each frequency, s (default {d.settle_s})")
    ap.add_argument("--delay", type=_parse_delay, default=None, metavar="SAMPLES|auto",
                    help="dead time besides the DAC hold, samples; 'auto' (default) estimates it")
    ap.add_argument("--band", type=float, default=1.5, help="fit points up to this times the resonance (1.5)")
    ap.add_argument("--max-residual", type=float, default=0.05,
                    help="refuse a fit whose rms relative complex residual exceeds this (default 0.05)")
    ap.add_argument("--output", metavar="FILE", help="write the model as a ROS 2 parameter file (YAML): model.*, "
                    "and ident.* (the measured delay and the resonances) from which the controller derives its "
                    "delay compensation, preview, notches, gain bound and learning filter (core/commissioning.py)")
    ap.add_argument("--no-resonances", action="store_true",
                    help="skip the sweep above the fitted band up to Nyquist that finds the resonances")
    ap.add_argument("--plot", metavar="FILE", help="write a Bode plot of measurement vs fit (PNG)")
    a = ap.parse_args(argv)
    if not a.offline:
        print("error: only offline identification (--offline, on the simulated plant) is available yet; "
              "the ROS mode will come later", file=sys.stderr)
        return 2
    overrides = parse_sets(a.set, ap)
    cfg = SweepConfig(f_min_hz=a.f_min, f_max_hz=a.f_max, points=a.points, amplitude_v=a.amplitude,
                      settle_s=a.settle)
    try:
        p = identification_params(a.scenario, a.profile, a.params_file, overrides)
        cfg.check(p["sample_time"], p["dac.range"])
    except (P.ParameterError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    delay_s = None if a.delay is None else a.delay * p["sample_time"]
    print(f"open-loop identification (paper §5.2), offline plant, scenario {p['scenario']}: {cfg.points} "
          f"stepped sines of {cfg.amplitude_v * 1e3:g} mV, {cfg.f_min_hz:g}-{cfg.f_max_hz:g} Hz", flush=True)
    print(TABLE_HEADER, flush=True)
    t0 = time.perf_counter()
    try:
        meas, fit = identify_offline(p, cfg, delay_s=delay_s, band_factor=a.band, max_residual=a.max_residual,
                                     on_point=_TablePrinter())
    except IdentificationError as exc:
        if a.plot and exc.measurement is not None:
            bode_plot(a.plot, exc.measurement, exc.fit, title=_wrap(f"REFUSED: {exc}"))
        print(f"error: identification refused: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    elapsed = time.perf_counter() - t0

    from fts_sim.plant import FtsPlant  # noqa: WPS433 - the true plant, known offline only
    true = FtsPlant(p).model
    err = {k: 100.0 * (getattr(fit, k) / getattr(true, k) - 1.0) for k in ("a1", "a2", "b")}
    print_fit(fit)
    print(f"true plant: a1 = {true.a1:.6g}, a2 = {true.a2:.6g}, b = {true.b:.6g}, "
          f"f_n = {true.natural_frequency_hz:.5g} Hz; error a1 {err['a1']:+.3f} %, a2 {err['a2']:+.3f} %, "
          f"b {err['b']:+.3f} %")
    if cfg.settle_s < 6.0 * 2.0 / fit.a2:
        print(f"warning: --settle {cfg.settle_s:g} s is shorter than 6 decay times 2/a2 = {12.0 / fit.a2:.3g} s "
              f"of the identified resonance; the switching transient may bias the points near it",
              file=sys.stderr)
    resonances: list[Resonance] | None = None
    if not a.no_resonances:      # issue 13: the modes above the fit, for the controller's notches and gain bound
        resonances, _ = find_resonances(FtsPlant(p), fit)
        print("resonances above the fit: " + (", ".join(f"{r.freq_hz:.1f} Hz (zeta {r.zeta:.4f}, x{r.peak:.1f})"
                                                        for r in resonances) or "none"))
    if a.output:
        write_model_yaml(a.output, fit, meas, source=f"offline simulated plant, scenario {p['scenario']}",
                         resonances=resonances)
        print(f"model written to {a.output}")
    if a.plot:
        bode_plot(a.plot, meas, fit)
        print(f"Bode plot written to {a.plot}")
    print(f"({elapsed:.2f} s, {meas.total_samples} samples)")
    result = {**fit.as_dict(), "scenario": p["scenario"], "elapsed_s": elapsed, "samples": meas.total_samples,
              "true": {"a1": true.a1, "a2": true.a2, "b": true.b}, "error_pct": err}
    if resonances is not None:
        result["resonances"] = [{"freq_hz": r.freq_hz, "zeta": r.zeta, "peak": r.peak} for r in resonances]
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
