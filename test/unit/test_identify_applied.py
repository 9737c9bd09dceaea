"""Identification through a drive that reports the voltage it applied (the encoder's effort, issue 14).

A free-running drive holds the previous command when the next one comes late; the sweep's input is then not
the sine.  ``measure_response`` records what the drive applied, ``fit_applied`` models the whole record
(output error) and corrects the sweep to the commanded input, so the fit is the offline one.  Here the drive is
the offline plant behind a fake transport that delays the commands (seeded: the same lags every run).
"""
import random

import pytest

from fts_control.ros.identify_node import DriveError, check_applied
from fts_control.tools import identify as ident
from fts_sim.plant import FtsPlant

CFG = ident.SweepConfig(f_min_hz=20.0, points=10, settle_s=0.05, max_measure_s=0.05)


@pytest.fixture(scope="module")
def params():
    return ident.identification_params("nominal")


@pytest.fixture(scope="module")
def offline(params):
    return ident.identify_offline(params, CFG)


class LateDrive:
    """The plant behind a free-running drive: command k arrives ``lag`` samples after sample k (random, with
    stalls of 10-100 samples); at each sample the drive puts the newest command that has arrived on the DAC
    and reports it with the next sample (``report=False``: a drive without the report)."""

    def __init__(self, p, seed: int, mean_lag: float = 0.3, stalls: float = 0.004, report: bool = True) -> None:
        self.plant = FtsPlant(p)
        self.ts, self.dac_range = self.plant.ts, self.plant.dac_range
        self.rng, self.mean_lag, self.stalls, self.report = random.Random(seed), mean_lag, stalls, report
        self.k = 0
        self.arrival = 0.0
        self.pending: list[tuple[float, float]] = []
        self.on_dac = 0.0
        self.late = 0

    def measure(self) -> float:
        return self.plant.measure()

    def dac(self, u: float) -> float:
        return self.plant.dac(u)

    def apply(self, u: float) -> None:
        lag = self.rng.expovariate(1.0 / self.mean_lag) if self.mean_lag else 0.0
        if self.rng.random() < self.stalls:
            lag += self.rng.uniform(10.0, 100.0)
        self.arrival = max(self.arrival, self.k + lag)     # in order, as over one reliable topic
        self.pending.append((self.arrival, u))
        while self.pending and self.pending[0][0] < self.k + 1:   # arrived before the next sample's latch
            self.on_dac = self.plant.dac(self.pending.pop(0)[1])
        self.late += bool(self.pending)
        self.plant.apply(self.on_dac)
        self.k += 1

    def applied_voltage(self):
        return self.on_dac if self.report else None


def _rel(fit, ref):
    return {k: getattr(fit, k) / getattr(ref, k) - 1.0 for k in ("a1", "a2", "b")}


def test_in_time_the_record_changes_nothing(params, offline):
    """Every command in time (a lockstep drive): applied == commanded, the measurement is offline's bit for bit."""
    meas0, fit0 = offline
    drive = LateDrive(params, 0, mean_lag=0.0, stalls=0.0)
    meas = ident.measure_response(drive, CFG)
    assert drive.late == 0 and meas.record is not None and meas.record.deviations == 0
    assert meas.response.tolist() == meas0.response.tolist()
    got, fit = ident.fit_applied(meas)
    assert got is meas and (fit.a1, fit.a2, fit.b, fit.delay_s) == (fit0.a1, fit0.a2, fit0.b, fit0.delay_s)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_late_and_held_commands_are_accounted_for(params, offline, seed):
    _, fit0 = offline
    drive = LateDrive(params, seed)
    meas = ident.measure_response(drive, CFG)
    assert meas.record.deviations > 1000                     # the input was far from the sine
    _, fit = ident.fit_applied(meas)
    err = _rel(fit, fit0)
    assert all(abs(v) < 5e-3 for v in err.values()), err


def test_the_applied_voltage_alone_in_the_sums_is_not_enough(params, offline):
    """Why the correction: with held steps in the input the plain DFT of the applied voltage is off by far
    more than 0.5 % on the damping (stalls ring the resonance into the windows)."""
    _, fit0 = offline
    meas = ident.measure_response(LateDrive(params, 1), CFG)
    naive = ident.fit_second_order(meas.freq_hz, meas.response, meas.sample_time, None, max_residual=1.0)
    assert abs(_rel(naive, fit0)["a2"]) > 0.02


def test_a_drive_without_the_report_is_measured_as_commanded(params):
    drive = LateDrive(params, 1, mean_lag=0.0, stalls=0.0, report=False)
    meas = ident.measure_response(drive, CFG)
    assert meas.record is None
    meas0, _ = ident.identify_offline(params, CFG)
    assert meas.response.tolist() == meas0.response.tolist()


def test_refused_only_without_the_applied_voltage_and_with_late_commands():
    check_applied("/d/simulator", "free_running", 0, (120, 300), 9494)     # reported: measured, late or not
    check_applied("/d/simulator", "free_running", 0, None, 9494)
    check_applied("/d/simulator", "free_running", 9494, (0, 0), 9494)     # not reported, every command in time
    with pytest.raises(DriveError, match="120 commands late .* no applied voltage"):
        check_applied("/d/simulator", "free_running", 9494, (120, 300), 9494)
    with pytest.raises(DriveError, match="did not report on /diagnostics"):
        check_applied("/d/simulator", "free_running", 9494, None, 9494)


def test_a_commander_only_the_drive_names_is_asked_too(monkeypatch):
    """A CI run on a loaded host: identify's own graph did not list the inactive controller yet, so it
    identified beside it.  The drive's view (its ``command_publishers``) names it: it is asked and refused."""
    from types import SimpleNamespace

    from fts_control.ros import identify_node

    class Graphless:
        def get_fully_qualified_name(self):
            return "/idi/identify"

        def get_publishers_info_by_topic(self, topic):
            return [SimpleNamespace(node_namespace="/idi", node_name="identify", endpoint_gid=[0] * 16)]

    asked = []

    def call(node, srv, name, req, timeout):
        asked.append(name)
        return SimpleNamespace(current_state=SimpleNamespace(label="inactive"))
    monkeypatch.setattr(identify_node, "_call", call)
    monkeypatch.setattr(identify_node, "rclpy_spin", lambda node, timeout: None)
    with pytest.raises(DriveError, match="/idi/controller is inactive"):        # (timeout 0: asked once)
        identify_node.check_no_active_controller(Graphless(), "/idi/command", 0.0,
                                                 drive_view=lambda: ["/idi/controller", "/idi/identify"])
    assert asked == ["/idi/controller/get_state"]
    # without the drive's view (a drive that does not say): this tool's own graph only, nothing to refuse
    assert identify_node.check_no_active_controller(Graphless(), "/idi/command", 0.0, drive_view=lambda: None) == []
