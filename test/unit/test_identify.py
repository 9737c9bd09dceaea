"""Plant identification by stepped sines (paper §5.2, eq. 39): measurement, fit, refusal, outputs, CLI."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fts_control.core import params as P
from fts_control.core.model import SecondOrderModel
from fts_control.tools import identify as I
from fts_sim.plant import FtsPlant

REPO = Path(__file__).resolve().parents[2]
TS = 1e-4
NO_MISMATCH = {"plant.mismatch_a1": 0.0, "plant.mismatch_a2": 0.0, "plant.mismatch_b": 0.0}
#: few points keep the test short (about 1 s of plant simulation per sweep)
SWEEP = I.SweepConfig(points=25)


def _rel(x: float, ref: float) -> float:
    return abs(x / ref - 1.0)


@pytest.fixture(scope="module")
def clean_run() -> tuple[dict, I.Measurement, I.Fit]:
    """No model mismatch, no unmodelled mode: the fit must give back plant.a1, a2, b."""
    p = I.identification_params("nominal", overrides={**NO_MISMATCH, "hf_mode.enabled": False})
    meas, fit = I.identify_offline(p, SWEEP)
    return p, meas, fit


@pytest.fixture(scope="module")
def nominal_run() -> tuple[dict, I.Measurement, I.Fit]:
    """The nominal plant: mismatch as configured and the 4 kHz unmodelled mode present."""
    p = I.identification_params("nominal")
    assert p["hf_mode.enabled"]
    meas, fit = I.identify_offline(p, SWEEP)
    return p, meas, fit


def _synthetic(a1: float, a2: float, b: float, f: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    f = np.logspace(-1, 3, 25) if f is None else f
    s = 2j * np.pi * f
    return f, b / (s * s + a2 * s + a1)


# --- excitation -----------------------------------------------------------
def test_sweep_is_coherent_and_short() -> None:
    cfg = I.SweepConfig()
    for f in cfg.frequencies():
        periods, n, fc = cfg.plan(float(f), TS)
        assert periods >= 1
        assert math.isclose(fc * n * TS, periods, rel_tol=1e-12)     # whole periods in whole samples
        assert _rel(fc, f) < 2e-3
        assert n * TS <= max(cfg.max_measure_s, 1.0 / f + TS)       # capped, but never below one period
    assert cfg.plan(0.1, TS)[:2] == (1, 100000)
    assert cfg.plan(1000.0, TS)[:2] == (100, 1000)
    with pytest.raises(ValueError, match="Nyquist"):
        I.SweepConfig(f_max_hz=4000.0).check(TS)
    with pytest.raises(ValueError, match="DAC"):
        I.SweepConfig(amplitude_v=20.0).check(TS, 10.0)


def test_identification_scenario_turns_disturbances_off() -> None:
    p = I.identification_params("load_1n")
    assert p["load.force"] == 0.0
    assert not p["hysteresis.enabled"] and not p["cutting.enabled"]
    assert not p["multi_freq.enabled"] and not p["async.enabled"]
    assert p["plant.mismatch_a1"] == pytest.approx(0.08)     # a property of the plant: kept
    assert I.identification_params("nominal", overrides={"hysteresis.enabled": True})["hysteresis.enabled"]


def test_measured_points_match_the_sampled_plant(clean_run) -> None:
    """Each single-frequency DFT equals G(jw) through the DAC hold and the one-sample delay."""
    p, meas, _ = clean_run
    assert len(meas.points) == SWEEP.points
    true = SecondOrderModel(p["plant.a1"], p["plant.a2"], p["plant.b"])
    f = meas.freq_hz
    expected = true.frequency_response(f) * np.exp(-2j * np.pi * f * (p["plant.delay_samples"] + 0.5) * TS) \
        * np.sinc(f * TS)
    low = f <= 400.0
    err = np.abs(meas.response[low] / expected[low] - 1.0)
    assert err.max() < 5e-3, err


# --- fit --------------------------------------------------------------------
def test_recovers_plant_parameters_without_mismatch(clean_run) -> None:
    p, _, fit = clean_run
    for name in ("a1", "a2", "b"):
        assert _rel(getattr(fit, name), p[f"plant.{name}"]) < 0.02, (name, getattr(fit, name))
    assert fit.residual < 0.01
    assert fit.delay_samples == pytest.approx(p["plant.delay_samples"], abs=0.1)
    assert fit.band_hz[1] <= 1.5 * fit.f_n_hz
    assert fit.range_hz == pytest.approx((0.1, 1000.0), rel=2e-3)


def test_resonance_with_unmodelled_mode(nominal_run) -> None:
    p, meas, fit = nominal_run
    true = FtsPlant(p).model                   # includes the scenario's mismatch
    assert _rel(fit.f_n_hz, true.natural_frequency_hz) < 0.01
    for name in ("a1", "a2", "b"):
        assert _rel(getattr(fit, name), getattr(true, name)) < 0.02, name
    assert fit.residual < 0.01
    assert not any(u for u, f in zip(fit.used, meas.freq_hz) if f > 1.5 * fit.f_n_hz)   # the 4 kHz mode
    assert sum(fit.used) == fit.points_used


def test_fit_exact_on_synthetic_data_and_estimates_dead_time() -> None:
    f, h = _synthetic(2.0e6, 50.0, 20.0)
    fit = I.fit_second_order(f, h, delay_s=0.0)
    assert _rel(fit.a1, 2.0e6) < 1e-8 and _rel(fit.a2, 50.0) < 1e-6 and _rel(fit.b, 20.0) < 1e-8
    assert fit.residual < 1e-8
    # sampled through a DAC hold with a 2.5-sample dead time: estimated, then removed
    h_rig = h * np.exp(-2j * np.pi * f * (2.5 + 0.5) * TS) * np.sinc(f * TS)
    fit = I.fit_second_order(f, h_rig, sample_time=TS)
    assert fit.delay_estimated and fit.delay_samples == pytest.approx(2.5, abs=1e-3)
    assert _rel(fit.a2, 50.0) < 1e-3 and _rel(fit.a1, 2.0e6) < 1e-6
    assert np.allclose(fit.response(f), h_rig, rtol=1e-4)


@pytest.mark.parametrize("a1, a2, b, match", [
    (2.413e6, -70.16, 22.29, "negative damping"),
    (2.413e6, 0.0, 22.29, "zero or negative damping"),
    (-2.0e4, 70.16, 22.29, "a1 <= 0"),
    (2.413e6, 70.16, -22.29, "b <= 0"),
    ((2 * math.pi * 3000.0) ** 2, 2 * 0.05 * 2 * math.pi * 3000.0, 1e3, "outside the measured range"),
    ((2 * math.pi * 10.0) * (2 * math.pi * 100.0), 2 * math.pi * 110.0, 10.0, "overdamped"),
])
def test_refuses_systems_that_are_not_credible(a1: float, a2: float, b: float, match: str) -> None:
    f, h = _synthetic(a1, a2, b)
    with pytest.raises(I.IdentificationError, match=match) as info:
        I.fit_second_order(f, h)
    assert info.value.fit is not None


def test_refuses_a_poor_fit() -> None:
    f, h1 = _synthetic((2 * math.pi * 100.0) ** 2, 2 * 0.02 * 2 * math.pi * 100.0, 3.0)
    _, h2 = _synthetic((2 * math.pi * 160.0) ** 2, 2 * 0.02 * 2 * math.pi * 160.0, 8.0)
    with pytest.raises(I.IdentificationError, match="residual"):
        I.fit_second_order(f, h1 + h2, delay_s=0.0)
    with pytest.raises(ValueError):
        I.fit_second_order(f[:3], h1[:3])


# --- outputs ------------------------------------------------------------------
def test_model_yaml_loads_through_params(clean_run, tmp_path: Path) -> None:
    p, meas, fit = clean_run
    path = I.write_model_yaml(tmp_path / "model.yaml", fit, meas, source="test")
    text = path.read_text()
    assert "# date: " in text and "# residual: " in text and "# frequency range: 0.1-1000 Hz" in text
    flat = P.read_yaml(path)
    assert set(flat) == {"model.a1", "model.a2", "model.b"}
    v = P.validate(flat, source=str(path))
    assert (v["model.a1"], v["model.a2"], v["model.b"]) == (fit.a1, fit.a2, fit.b)
    loaded = P.load("nominal", files=[str(path)])
    assert loaded["model.a2"] == fit.a2


def test_bode_plot_png(nominal_run, tmp_path: Path) -> None:
    _, meas, fit = nominal_run
    path = I.bode_plot(tmp_path / "bode.png", meas, fit)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10000


# --- command line -------------------------------------------------------------
def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fts_control.tools.identify", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


def test_cli_offline_json_last_line_yaml_and_plot(tmp_path: Path) -> None:
    out, png = tmp_path / "id.yaml", tmp_path / "id.png"
    sets = [x for k, v in NO_MISMATCH.items() for x in ("--set", f"{k}={v}")]
    r = _cli("--offline", "--points", "25", "--settle", "0.15", *sets, "--output", str(out), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert "f [Hz]" in r.stdout and len(lines) > 25
    result = json.loads(lines[-1])
    for key in ("a1", "a2", "b", "residual"):
        assert isinstance(result[key], float), key
    assert _rel(result["a1"], 2.413e6) < 0.02 and _rel(result["a2"], 70.16) < 0.02
    assert _rel(result["b"], 22.29) < 0.02
    assert result["residual"] < 0.01
    model = P.validate(P.read_yaml(out))
    assert model["model.a1"] == result["a1"] and model["model.b"] == result["b"]
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_cli_refusal_exits_2_with_message() -> None:
    r = _cli("--offline", "--points", "8", "--f-min", "20", "--settle", "0.05", "--max-residual", "1e-9")
    assert r.returncode == 2
    assert "refused" in r.stderr and "residual" in r.stderr
    assert not r.stdout.strip().splitlines()[-1].startswith("{")


def test_cli_without_offline_exits_2() -> None:
    r = _cli("--points", "5")
    assert r.returncode == 2
    assert "only offline identification" in r.stderr


def test_cli_help_states_identification_scenario(capsys) -> None:
    with pytest.raises(SystemExit) as info:
        I.main(["--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    for item in ("hysteresis.enabled=false", "cutting.enabled=false", "load.force=0.0"):
        assert item in text


# --- resonances above the fit and the commissioning file (issue 13) -------------------------------------
@pytest.fixture(scope="module")
def commissioned_3k() -> tuple[dict, I.Fit, list]:
    """The grid point of a 3 kHz mode at zeta 0.02: identified as python -m fts_control.identify does."""
    p = P.load("nominal", overrides={"hf_mode.freq_hz": 3000.0, "hf_mode.zeta": 0.02})
    return I.commission_offline(p)


def test_finds_the_mode_above_the_fit_and_the_delay(commissioned_3k) -> None:
    values, fit, res = commissioned_3k
    assert len(res) == 1
    assert _rel(res[0].freq_hz, 3000.0) < 0.01 and _rel(res[0].zeta, 0.02) < 0.2
    assert abs(values["ident.delay_samples"] - 1.0) < 0.1
    true = FtsPlant(P.load("nominal")).model               # mismatch as configured: the rig's own a1, a2, b
    assert _rel(fit.a1, true.a1) < 0.01 and _rel(fit.b, true.b) < 0.01


def test_no_resonance_without_the_mode() -> None:
    p = I.identification_params("nominal", overrides={"hf_mode.enabled": False})
    meas, fit = I.identify_offline(p, SWEEP)
    res, _ = I.find_resonances(FtsPlant(p), fit, I.HighBandSweep(points=30))
    assert res == []


def test_commissioning_file_loads_and_the_controller_derives_from_it(commissioned_3k, tmp_path: Path) -> None:
    from fts_control.core.controller import Controller
    _, fit, res = commissioned_3k
    path = I.write_model_yaml(tmp_path / "rig.yaml", fit, None, source="test", resonances=res)
    flat = P.read_yaml(path)
    assert {"ident.delay_samples", "ident.resonance_hz", "ident.resonance_zeta"} <= set(flat)
    p = P.load("nominal", files=[str(path)], overrides={"law": "ilc_asmc"})
    c = Controller(p)
    assert c.observer.delay == 1 and [round(s.f0_hz) for s in c.notch.sections] == [round(res[0].freq_hz)]
