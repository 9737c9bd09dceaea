"""The second-order FTS model of the paper and its exact discretisation.

Paper eq. (4): x1' = x2, x2' = -a1 x1 - a2 x2 + b u + f, identified in §5.2 as
eq. (39): G(s) = 2.229e7 / (s^2 + 70.16 s + 2.413e6) in micrometres per DAC volt
(the x20 amplifier is inside G).  In SI units (metres) the numerator is
b = 2.229e7 * 1e-6 = 22.29 m/(V s^2); the DC gain b/a1 is 9.24 um/V.

This module is pure numpy (no rclpy); the per-sample paths that use these
matrices unpack them into plain floats.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: eq. (39), converted to SI (b from um/V to m/V).
PAPER_A1 = 2.413e6       # 1/s^2   (k_f / m)
PAPER_A2 = 70.16         # 1/s     (k_c / m)
PAPER_B = 2.229e7 * 1e-6  # m/(V s^2)  (k_b T_em / m)
SAMPLE_TIME = 1e-4       # s, the rig's 10 kHz (§5.1)


@dataclass(frozen=True)
class SecondOrderModel:
    """b / (s^2 + a2 s + a1), SI units: a1 [1/s^2], a2 [1/s], b [m/(V s^2)].

    No defaults: the parameter table's model.* / plant.* are the only ones (they are
    the paper's :data:`PAPER_MODEL`).
    """

    a1: float
    a2: float
    b: float

    def __post_init__(self) -> None:
        for name in ("a1", "a2", "b"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"model.{name} must be finite and > 0, got {v!r}")

    @property
    def dc_gain(self) -> float:
        """Static gain b/a1 in m/V."""
        return self.b / self.a1

    @property
    def natural_frequency_hz(self) -> float:
        return math.sqrt(self.a1) / (2.0 * math.pi)

    @property
    def damping_ratio(self) -> float:
        return self.a2 / (2.0 * math.sqrt(self.a1))

    def frequency_response(self, freq_hz: np.ndarray) -> np.ndarray:
        """Complex G(j w) in m/V."""
        s = 2j * np.pi * np.asarray(freq_hz, dtype=float)
        return self.b / (s * s + self.a2 * s + self.a1)

    def scaled(self, a1_rel: float = 0.0, a2_rel: float = 0.0, b_rel: float = 0.0) -> "SecondOrderModel":
        """The same model with relative deviations (model uncertainty, §2.2 Q(t))."""
        return SecondOrderModel(self.a1 * (1 + a1_rel), self.a2 * (1 + a2_rel), self.b * (1 + b_rel))


#: the model identified in §5.2, eq. (39), in SI units.
PAPER_MODEL = SecondOrderModel(PAPER_A1, PAPER_A2, PAPER_B)


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a Taylor series.

    Small matrices only (the plant is 2 or 4 states); accurate to machine
    precision for the norms met here.  Kept local so the package needs numpy
    only, not scipy.
    """
    a = np.asarray(a, dtype=float)
    norm = np.linalg.norm(a, ord=1)
    squarings = max(0, int(math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0)
    x = a / (2.0 ** squarings)
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 30):
        term = term @ x / k
        result = result + term
        if np.linalg.norm(term, ord=1) < 1e-18 * np.linalg.norm(result, ord=1):
            break
    for _ in range(squarings):
        result = result @ result
    return result


def zoh(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: Phi = e^{A T}, Gamma = int_0^T e^{A s} ds B.

    Uses the block-matrix identity expm([[A, B], [0, 0]] T) = [[Phi, Gamma], [0, I]].
    """
    a = np.atleast_2d(np.asarray(a, dtype=float))
    b = np.asarray(b, dtype=float)
    if b.ndim == 1:
        b = b.reshape(-1, 1)
    n, m = a.shape[0], b.shape[1]
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a
    big[:n, n:] = b
    e = expm(big * ts)
    return e[:n, :n], e[:n, n:]


def continuous_matrices(model: SecondOrderModel) -> tuple[np.ndarray, np.ndarray]:
    """A and B of eq. (20): A = [[0, 1], [-a1, -a2]], B = [0, b]^T."""
    a = np.array([[0.0, 1.0], [-model.a1, -model.a2]])
    b = np.array([[0.0], [model.b]])
    return a, b
