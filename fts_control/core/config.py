"""Typed, frozen views of the validated parameters: one struct per consumer, built once.

In the spirit of generate_parameter_library: :mod:`fts_control.core.params` holds the
one table (name, default, range, description, node, live); ``View.from_params(p)``
reads a dict that :func:`fts_control.core.params.validate` returned, once, into a
frozen dataclass whose fields name their parameter (``field metadata "param"``).  So
the name -> attribute mapping is written here once, and no class has a default of
its own: a view has no defaults, every value comes from the table or a parameter file.

The laws own which view they read (``Law.Gains``) and take new gains live from a
view (``set_gains``); :class:`fts_control.core.controller.Controller`, the plant and
the safety layer build the rest.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Mapping

from .model import SecondOrderModel
from .output_stage import AntiWindup
from .params import SPEC_BY_NAME


def _p(name: str) -> Any:
    """A view field read from the parameter ``name`` (which must be in the table)."""
    if name not in SPEC_BY_NAME:
        raise ValueError(f"config view: no parameter '{name}' in the table")
    return field(metadata={"param": name})


class View:
    """Base of the views: ``from_params`` and the parameter names they read."""

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> Any:
        """The view of the validated parameters ``p`` (lists become tuples: the view is frozen)."""
        kw = {}
        for f in fields(cls):
            v = p[f.metadata["param"]]
            kw[f.name] = tuple(v) if isinstance(v, list) else v
        return cls(**kw)

    @classmethod
    def param_names(cls) -> tuple[str, ...]:
        return tuple(f.metadata["param"] for f in fields(cls))


# -- the controller --------------------------------------------------------------------------
@dataclass(frozen=True)
class ControllerConfig(View):
    law: str = _p("law")
    sample_time: float = _p("sample_time")
    samples_per_iteration: int = _p("samples_per_iteration")
    preview_samples: float = _p("preview_samples")


@dataclass(frozen=True)
class ModelConfig(View):
    """The controller's model of eq. (4) / (39)."""

    a1: float = _p("model.a1")
    a2: float = _p("model.a2")
    b: float = _p("model.b")

    @property
    def model(self) -> SecondOrderModel:
        return SecondOrderModel(self.a1, self.a2, self.b)


@dataclass(frozen=True)
class PidGains(View):
    kp: float = _p("pid.kp")
    ki: float = _p("pid.ki")
    kd: float = _p("pid.kd")
    feedforward: bool = _p("pid.feedforward")
    i_clamp: float = _p("pid.i_clamp")


@dataclass(frozen=True)
class SmcGains(View):
    """Sliding surface eq. (6), reaching law eq. (9), boundary layer eq. (13)."""

    lambda1: float = _p("smc.lambda1")
    lambda2: float = _p("smc.lambda2")
    k_n: float = _p("smc.k_n")
    eta: float = _p("smc.eta")
    boundary: float = _p("smc.boundary")
    integral_clamp: float = _p("smc.integral_clamp")


@dataclass(frozen=True)
class AsmcGains(SmcGains):
    """SMC's gains plus the adaptation of eq. (10)-(12)."""

    phi: float = _p("asmc.phi")
    epsilon: float = _p("asmc.epsilon")
    eta_max: float = _p("asmc.eta_max")


@dataclass(frozen=True)
class IlcGains(View):
    """The learning law of eq. (26) with the Q-filter of eq. (24) and the phase lead."""

    kp: float = _p("ilc.kp")
    kd: float = _p("ilc.kd")
    ki: float = _p("ilc.ki")
    lambda0: float = _p("ilc.lambda0")
    q_cutoff_hz: float = _p("ilc.q_cutoff_hz")
    q_order: int = _p("ilc.q_order")
    lead_samples: int = _p("ilc.lead_samples")
    law: str = _p("ilc.law")
    alpha: float = _p("ilc.alpha")
    transition_samples: int = _p("ilc.transition_samples")
    alpha_steady: float = _p("ilc.alpha_steady")
    fast_updates: int = _p("ilc.fast_updates")
    phase_adapt: bool = _p("ilc.phase_adapt")
    divergence_guard: bool = _p("ilc.divergence_guard")


@dataclass(frozen=True)
class CommissionConfig(View):
    """What the identification measured and what is derived from it (core/commissioning.py, issue 13)."""

    delay_samples: float = _p("ident.delay_samples")
    resonance_hz: tuple[float, ...] = _p("ident.resonance_hz")
    resonance_zeta: tuple[float, ...] = _p("ident.resonance_zeta")
    gain_margin: float = _p("commission.gain_margin")
    notch_hz: tuple[float, ...] = _p("notch.freq_hz")
    notch_zeta: tuple[float, ...] = _p("notch.zeta")
    notch_width: float = _p("notch.width")


@dataclass(frozen=True)
class OscillationConfig(View):
    """The oscillation guard (:mod:`fts_control.core.oscillation`) and what the controller does on a verdict."""

    enabled: bool = _p("oscillation.enabled")
    threshold_v: float = _p("oscillation.threshold_v")
    blocks: int = _p("oscillation.blocks")
    highpass_hz: float = _p("oscillation.highpass_hz")
    notch_above_hz: float = _p("oscillation.notch_above_hz")
    notch_zeta: float = _p("oscillation.notch_zeta")
    max_notches: int = _p("oscillation.max_notches")
    gain_step: float = _p("oscillation.gain_step")
    min_gain_scale: float = _p("oscillation.min_gain_scale")
    delay_search: int = _p("oscillation.delay_search")


@dataclass(frozen=True)
class BehindConfig(View):
    """The behind guard (:mod:`fts_control.core.behind`): lower gains while a free-running drive's samples go by."""

    window: int = _p("timing.behind_window")
    missed: int = _p("timing.behind_missed")
    error: float = _p("timing.behind_error")
    gain_scale: float = _p("timing.behind_gain_scale")
    hold: int = _p("timing.behind_hold")


@dataclass(frozen=True)
class ReentryConfig(View):
    """Bumpless re-entry (:mod:`fts_control.core.reentry`) and the ILC's authority check."""

    blend_time: float = _p("reentry.blend_time")
    ilc_max_authority: float = _p("ilc.max_authority")


@dataclass(frozen=True)
class RealtimeConfig(View):
    """The real-time loop and the per-sample marks (issue 12: ``realtime.*``, ``ilc.max_bad_fraction``)."""

    deadline: float = _p("realtime.deadline")
    max_bad_fraction: float = _p("ilc.max_bad_fraction")
    bad_window: int = _p("ilc.bad_window")
    warn_late_fraction: float = _p("realtime.warn_late_fraction")
    spin_time: float = _p("realtime.spin_time")
    priority: int = _p("realtime.priority")
    cpu: int = _p("realtime.cpu")
    mlock: bool = _p("realtime.mlock")
    preroll_samples: int = _p("realtime.preroll_samples")
    ilc_worker: bool = _p("realtime.ilc_worker")


@dataclass(frozen=True)
class ObserverConfig(View):
    delay_samples: int = _p("delay_comp_samples")
    accel_noise: float = _p("observer.accel_noise")
    dist_noise: float = _p("observer.dist_noise")


@dataclass(frozen=True)
class OutputLimits(View):
    """The output stage (:mod:`fts_control.core.output_stage`)."""

    u_min: float = _p("u_min")
    u_max: float = _p("u_max")
    slew_rate: float = _p("safety.slew_rate")
    anti_windup: AntiWindup = _p("anti_windup")

    def __post_init__(self) -> None:
        object.__setattr__(self, "anti_windup", AntiWindup(self.anti_windup))


@dataclass(frozen=True)
class SafetyLimits(View):
    """Input guard, watchdog and fault output (:mod:`fts_control.core.safety`)."""

    safe_voltage: float = _p("safety.safe_voltage")
    watchdog_timeout: float = _p("safety.watchdog_timeout")
    time_base: str = _p("safety.time_base")
    spindle_stop_omega: float = _p("safety.spindle_stop_omega")
    spindle_stop_time: float = _p("safety.spindle_stop_time")
    y_max: float = _p("safety.y_max")
    omega_max: float = _p("safety.omega_max")
    stamp_window: float = _p("safety.stamp_window")
    stamp_follow: int = _p("safety.stamp_follow")
    following_error_max: float = _p("safety.following_error_max")
    saturation_fraction: float = _p("safety.saturation_fraction")
    saturation_window: int = _p("safety.saturation_window")
    liveness_timeout: float = _p("safety.liveness_timeout")
    short_gap: int = _p("safety.short_gap")


@dataclass(frozen=True)
class PersistenceConfig(View):
    path: str = _p("persistence.path")
    save_period: float = _p("persistence.save_period")


# -- the tool path -------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReferenceConfig(View):
    kind: str = _p("reference.kind")
    amplitude: float = _p("reference.amplitude")
    cycles_per_rev: int = _p("reference.cycles_per_rev")
    offset: float = _p("reference.offset")
    phase: float = _p("reference.phase")
    harmonic_orders: tuple[float, ...] = _p("reference.harmonic_orders")
    harmonic_amplitudes: tuple[float, ...] = _p("reference.harmonic_amplitudes")
    harmonic_phases: tuple[float, ...] = _p("reference.harmonic_phases")
    table_file: str = _p("reference.table_file")
    table_dirs: str = _p("reference.table_dirs")
    stroke: float = _p("reference.stroke")


@dataclass(frozen=True)
class PathLimits(View):
    """What a table tool path is checked against: stroke, spindle speed, output range, model (eq. 8's u_eq)."""

    stroke: float = _p("reference.stroke")
    rpm: float = _p("spindle.rpm")
    u_min: float = _p("u_min")
    u_max: float = _p("u_max")
    a1: float = _p("model.a1")
    a2: float = _p("model.a2")
    b: float = _p("model.b")

    @property
    def dac_range(self) -> float:
        """The voltage usable in either direction, V."""
        return min(abs(self.u_min), abs(self.u_max))


# -- the simulated plant ---------------------------------------------------------------------------
@dataclass(frozen=True)
class PlantConfig(View):
    """The simulated rig (fts_sim.plant): the true eq. (4) with its mismatch, DAC, encoder, delay."""

    sample_time: float = _p("sample_time")
    seed: int = _p("seed")
    a1: float = _p("plant.a1")
    a2: float = _p("plant.a2")
    b: float = _p("plant.b")
    mismatch_a1: float = _p("plant.mismatch_a1")
    mismatch_a2: float = _p("plant.mismatch_a2")
    mismatch_b: float = _p("plant.mismatch_b")
    moving_mass: float = _p("plant.moving_mass")
    delay_samples: int = _p("plant.delay_samples")
    dac_bits: int = _p("dac.bits")
    dac_range: float = _p("dac.range")
    sensor_quantum: float = _p("sensor.quantum")
    sensor_noise_rms: float = _p("sensor.noise_rms")

    @property
    def true_model(self) -> SecondOrderModel:
        """The plant's own a1, a2, b: the identified ones with the model uncertainty applied."""
        nominal = SecondOrderModel(self.a1, self.a2, self.b)
        return nominal.scaled(self.mismatch_a1, self.mismatch_a2, self.mismatch_b)


@dataclass(frozen=True)
class HfModeConfig(View):
    """The unmodelled high-frequency mode (§5.2, Fig. 5)."""

    enabled: bool = _p("hf_mode.enabled")
    freq_hz: float = _p("hf_mode.freq_hz")
    zeta: float = _p("hf_mode.zeta")


@dataclass(frozen=True)
class HysteresisConfig(View):
    """Bouc-Wen hysteresis, H(t) of eq. (3)."""

    enabled: bool = _p("hysteresis.enabled")
    alpha: float = _p("hysteresis.alpha")
    beta: float = _p("hysteresis.beta")
    gamma: float = _p("hysteresis.gamma")


@dataclass(frozen=True)
class DisturbanceConfig(View):
    """The forces of eq. (3): cutting, load (§5.3.4), multi-frequency (§5.3.5), non-synchronous."""

    sample_time: float = _p("sample_time")
    toolpath_cycles: int = _p("reference.cycles_per_rev")
    load_force: float = _p("load.force")
    cutting_enabled: bool = _p("cutting.enabled")
    cutting_mean: float = _p("cutting.mean")
    cutting_spindle_amplitudes: tuple[float, ...] = _p("cutting.spindle_amplitudes")
    cutting_toolpath_amplitude: float = _p("cutting.toolpath_amplitude")
    multi_freq_enabled: bool = _p("multi_freq.enabled")
    multi_freq_orders: tuple[float, ...] = _p("multi_freq.orders")
    multi_freq_amplitudes: tuple[float, ...] = _p("multi_freq.amplitudes")
    async_enabled: bool = _p("async.enabled")
    async_freq_hz: float = _p("async.freq_hz")
    async_amplitude: float = _p("async.amplitude")
    async_noise: float = _p("async.noise")


@dataclass(frozen=True)
class SpindleConfig(View):
    rpm: float = _p("spindle.rpm")
    ripple: float = _p("spindle.ripple")
    ripple_hz: float = _p("spindle.ripple_hz")


VIEWS: tuple[type[View], ...] = (ControllerConfig, ModelConfig, PidGains, SmcGains, AsmcGains, IlcGains,
                                 CommissionConfig, RealtimeConfig, ObserverConfig, OutputLimits, SafetyLimits,
                                 PersistenceConfig, ReferenceConfig,
                                 PathLimits, PlantConfig, HfModeConfig, HysteresisConfig, DisturbanceConfig,
                                 SpindleConfig)
