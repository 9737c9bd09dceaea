"""Notch filters in the command path, at the resonances the identification finds above eq. (39)'s fit.

The paper treats the compliant mechanism's high-frequency modes (§5.2, Fig. 5) as a
disturbance.  On the sampled loop a lightly damped mode (zeta 0.01-0.02) is where the
sliding-mode laws' high gain k_n + eta_hat/Delta (eq. 9, 13) loses its margin: the
mode's peak of 1/(2 zeta) multiplies the loop gain there, and one sample of delay is
~150 deg of phase at 4 kHz.  A notch

    N(s) = (s^2 + 2 zeta_z w0 s + w0^2) / (s^2 + 2 zeta_p w0 s + w0^2)

at the mode (zeros damped like the mode, zeta_z = its zeta: the notch cancels its peak
and no more; poles at ``notch.width``: wide enough for a few per cent of frequency error)
takes the peak out of the command.  Discretised by the bilinear transform prewarped at
w0, so the notch sits exactly at f0 up to Nyquist; a mode above Nyquist is notched at the
frequency it aliases to, where the sampled identification sees it.  Unit DC gain: the
feed-forward and the learned signal below the notch pass as they are.  The state-space
observer gets the command after the notch (what is sent), so it predicts from what acts.
Per sample: plain floats, direct form II transposed.
"""
from __future__ import annotations

import math
from typing import Sequence

PI = math.pi


def notch_coefficients(f0_hz: float, zeta_z: float, zeta_p: float, ts: float) -> tuple[float, ...]:
    """(b0, b1, b2, a1, a2) of the discrete notch (a0 = 1), bilinear with prewarping at f0."""
    nyq = 0.5 / ts
    if not (0.0 < f0_hz < nyq):
        raise ValueError(f"notch frequency {f0_hz} Hz must lie in (0, {nyq:g}) Hz (Nyquist)")
    if not (0.0 <= zeta_z < zeta_p):
        raise ValueError(f"notch: need 0 <= zeta_z ({zeta_z}) < zeta_p ({zeta_p})")
    w0 = 2.0 * PI * f0_hz
    c = w0 / math.tan(w0 * ts / 2.0)          # s = c (z - 1)/(z + 1) maps j w0 to e^{j w0 ts}
    w2 = w0 * w0
    def quad(zeta: float) -> tuple[float, float, float]:
        # c^2 (z-1)^2 + 2 zeta w0 c (z-1)(z+1) + w0^2 (z+1)^2, in powers z^2, z, 1
        return (c * c + 2 * zeta * w0 * c + w2, 2 * (w2 - c * c), c * c - 2 * zeta * w0 * c + w2)
    n0, n1, n2 = quad(zeta_z)
    d0, d1, d2 = quad(zeta_p)
    return (n0 / d0, n1 / d0, n2 / d0, d1 / d0, d2 / d0)


class Notch:
    """One biquad section, direct form II transposed, plain floats."""

    __slots__ = ("b0", "b1", "b2", "a1", "a2", "s1", "s2", "f0_hz")

    def __init__(self, f0_hz: float, zeta_z: float, zeta_p: float, ts: float) -> None:
        self.f0_hz = float(f0_hz)
        self.b0, self.b1, self.b2, self.a1, self.a2 = notch_coefficients(f0_hz, zeta_z, zeta_p, ts)
        self.reset()

    def reset(self, u: float = 0.0) -> None:
        """Steady state at the constant input ``u`` (unit DC gain: the output is u too)."""
        # y = u in steady state: s1 = y - b0 u, s2 = b2 u - a2 y
        self.s2 = (self.b2 - self.a2) * u
        self.s1 = (1.0 - self.b0) * u

    def step(self, u: float) -> float:
        y = self.b0 * u + self.s1
        self.s1 = self.b1 * u - self.a1 * y + self.s2
        self.s2 = self.b2 * u - self.a2 * y
        return y

    def response(self, freq_hz: Sequence[float], ts: float) -> list[complex]:
        """Frequency response at ``freq_hz`` (z = e^{j 2 pi f ts})."""
        out = []
        for f in freq_hz:
            z1 = complex(math.cos(2 * PI * f * ts), -math.sin(2 * PI * f * ts))   # z^-1
            out.append((self.b0 + self.b1 * z1 + self.b2 * z1 * z1) / (1.0 + self.a1 * z1 + self.a2 * z1 * z1))
        return out


class NotchChain:
    """The notches in series (empty: the identity)."""

    __slots__ = ("sections",)

    def __init__(self, freqs_hz: Sequence[float], zetas: Sequence[float], width: float, ts: float) -> None:
        self.sections = [Notch(f, z, max(width, 2.0 * z), ts) for f, z in zip(freqs_hz, zetas) if f > 0.0]

    def __bool__(self) -> bool:
        return bool(self.sections)

    def reset(self, u: float = 0.0) -> None:
        for s in self.sections:
            s.reset(u)

    def step(self, u: float) -> float:
        for s in self.sections:
            u = s.step(u)
        return u

    def response(self, freq_hz: Sequence[float], ts: float) -> list[complex]:
        out = [1.0 + 0j] * len(freq_hz)
        for s in self.sections:
            out = [a * b for a, b in zip(out, s.response(freq_hz, ts))]
        return out
