"""The discretisation against closed forms (issue 2: DC gain, resonance near 247 Hz, step response)."""
import math

import numpy as np
import pytest

from fts_control.core.model import (
    PAPER_A1,
    PAPER_A2,
    PAPER_B,
    PAPER_MODEL,
    SecondOrderModel,
    continuous_matrices,
    expm,
    zoh,
)


def test_paper_model_in_si():
    m = PAPER_MODEL
    assert m.b == pytest.approx(22.29)                     # 2.229e7 um/V -> m/V
    assert m.dc_gain == pytest.approx(9.2375e-6, rel=1e-4)  # 9.24 um/V
    assert m.natural_frequency_hz == pytest.approx(247.23, abs=0.01)
    assert m.damping_ratio == pytest.approx(70.16 / (2 * math.sqrt(2.413e6)))


def test_expm_matches_eigen_decomposition():
    a, _ = continuous_matrices(PAPER_MODEL)
    w, v = np.linalg.eig(a * 1e-3)
    ref = (v @ np.diag(np.exp(w)) @ np.linalg.inv(v)).real
    assert np.allclose(expm(a * 1e-3), ref, rtol=1e-10, atol=1e-14)


def test_zoh_dc_gain_and_resonance():
    m = PAPER_MODEL
    a, b = continuous_matrices(m)
    ts = 1e-4
    phi, gam = zoh(a, b, ts)
    dc = (np.linalg.solve(np.eye(2) - phi, gam))[0, 0]
    assert dc == pytest.approx(PAPER_B / PAPER_A1, rel=1e-12)
    lam = np.linalg.eigvals(phi)
    s = np.log(lam) / ts                                   # exact: eigenvalues map through e^{sT}
    assert np.abs(s[0]) / (2 * np.pi) == pytest.approx(math.sqrt(PAPER_A1) / (2 * math.pi), rel=1e-9)
    assert -s[0].real == pytest.approx(PAPER_A2 / 2, rel=1e-9)


def test_zoh_step_response_is_exact_at_the_samples():
    m = PAPER_MODEL
    a, b = continuous_matrices(m)
    ts = 1e-4
    phi, gam = zoh(a, b, ts)
    x = np.zeros((2, 1))
    wn, z = math.sqrt(m.a1), m.damping_ratio
    wd = wn * math.sqrt(1 - z * z)
    for k in range(1, 400):
        x = phi @ x + gam * 1.0
        t = k * ts
        y = m.dc_gain * (1 - math.exp(-z * wn * t) * (math.cos(wd * t) + z / math.sqrt(1 - z * z) * math.sin(wd * t)))
        assert x[0, 0] == pytest.approx(y, rel=1e-9, abs=1e-18)


def test_model_rejects_nonsense():
    with pytest.raises(ValueError, match="model.a1"):
        SecondOrderModel(-1.0, PAPER_A2, PAPER_B)
    with pytest.raises(ValueError, match="model.b"):
        SecondOrderModel(PAPER_A1, PAPER_A2, float("nan"))
