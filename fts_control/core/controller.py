"""The controller core: one sample in, one voltage out.  No rclpy.

Wraps a feedback law (:mod:`fts_control.core.laws`), the tool path
(:mod:`fts_control.core.reference`) and, for ILC-ASMC, the learned signal
(:mod:`fts_control.core.ilc`), and makes explicit what a sampled rig adds to the
paper's continuous-time equations:

* **velocity and delay**: x2 of eq. (4) is not measured, and a command computed
  at t_k acts from t_{k+d}: a Kalman predictor on the controller's model
  (:mod:`fts_control.core.observer`) gives x1, x2 at t_{k+d} from the encoder and the
  commands already sent;
* **preview**: the reference is taken ``preview_samples`` ahead in angle
  (theta + omega p T).  The path is known in advance, and without the preview a
  one-sample lag alone leaves |y_d'| T = 0.5 um at 20 um / 40 Hz, even on an ideal plant;
* **the ILC input** (eq. 22): u = u_law + u_ILC(bin of theta) / b, with the error
  e = y - z(theta) recorded per angle bin and learned at the iteration boundary;
* **the output stage** (:mod:`fts_control.core.output_stage`): clamp to
  [u_min, u_max] and slew limit; its verdict decides, by the anti-windup strategy,
  whether the law's integrators and eta_hat stand still in the next sample and
  whether the sample's error is recorded for learning;
* **bumpless re-entry** (:mod:`fts_control.core.reentry`): on a limited sample and at the
  first sample after an open-loop interval (:meth:`Controller.reenter`: a gap, a reset, a
  reactivation, a live change of gains or limits) the law's reference is re-based on the
  measured state, z(theta) + r(t), so that the law asks for the output actually held and is
  then led back to z(theta) over ``reentry.blend_time``: the output stage never holds state
  the law does not know about (issue 9's limit cycle).  A no-op while nothing limits.

The iteration boundary is the spindle's index (theta wrapping from 2 pi to 0):
it is sample-exact here, in the offline experiment and behind the node alike.
Whether a boundary learns is decided outside (``learning``; and when
``require_arming`` is set, one ``arm()`` per boundary: the supervisor's
announcement).  :meth:`Controller.state` is the snapshot other layers publish and
record.
"""
from __future__ import annotations

import copy
import math
from dataclasses import replace
from typing import Any, Callable, Mapping, NamedTuple, Sequence

from . import commissioning, laws, reference
from .behind import ENTER, BehindGuard
from .config import (
    BehindConfig,
    ControllerConfig,
    IlcGains,
    ModelConfig,
    ObserverConfig,
    OscillationConfig,
    OutputLimits,
    PidGains,
    RealtimeConfig,
    ReentryConfig,
)
from .dac_fallback import DacFallback
from .delay_check import explaining_delay
from .ilc import IlcMemory
from .learning_filter import PidLaw, SlidingLaw, frequency_response, loop_matrices
from .notch import Notch
from .observer import DelayPredictor
from .oscillation import Oscillation, OscillationGuard
from .output_stage import CLAMP, NOT_LIMITED, SLEW, OutputStage
from .reentry import LIMIT, REENTRY, ReentryBlend, rebase

PI = math.pi
#: samples after a (re)start whose error is not learned from (the closed loop's start-up transient: ~60 samples)
START_SKIP = 100
NAN = math.nan
#: the most samples of computation delay the predictor predicts across (``delay_comp_samples``'s range)
MAX_DELAY = 5


class ControllerState(NamedTuple):
    """A frozen snapshot of the controller after its last sample (for publishing and recording)."""

    u: float                # V, the command sent (after the output stage)
    u_request: float        # V, what law + learned signal asked of the output stage
    limited: str            # "" or why the output stage limited: clamp | slew | nonfinite
    yd: float               # m, reference z(theta) at the sample's angle
    e: float                # m, tracking error y - yd (eq. 5) on the encoder
    u_ilc: float            # m/s^2, learned signal played at this sample (eq. 22); 0 without ILC
    eta_hat: float          # m/s^2, adaptive switching gain (eq. 10); NaN without ASMC
    sigma: float            # m/s, sliding variable (eq. 6); NaN for PID
    x1_hat: float           # m, filtered position estimate x_{k|k}
    x2_hat: float           # m/s, filtered velocity estimate x_{k|k}
    learning: bool          # learning and adaptation active
    boundaries: int         # spindle index passes seen
    learned: int            # boundaries that learned
    ilc_iterations: int     # learning updates in the learned signal (0 without ILC)


def _carries_inverse(law: Any) -> bool:
    """The law's output carries the model's inverse on the path (SMC/ASMC's u_eq, the PID's feed-forward when on):
    the oscillation guard takes it out to watch the feedback's part only."""
    return not isinstance(law, laws.Pid) or bool(law.feedforward)


class DeferredUpdate:
    """An ILC update taken at an index and computed off the hot path (issue 12); swapped in at a later sample.

    ``run()`` is what the worker executes: :meth:`IlcMemory.compute` and the authority figure
    (max |u_ILC| / b, V), so that the hot path's commit is an assignment.
    """

    __slots__ = ("ilc", "taken", "inv_b", "prepare", "result", "authority", "done", "cancelled", "_event")

    def __init__(self, ilc: IlcMemory, taken: tuple, inv_b: float, prepare: Callable[[], None] | None = None) -> None:
        """``prepare``: run first on the worker (the learning filter's redesign: Controller._learning_design)."""
        import threading
        self.ilc, self.taken, self.inv_b, self.prepare = ilc, taken, inv_b, prepare
        self.result: list[float] | None = None
        self.authority = 0.0
        self.done = False
        self.cancelled = False
        self._event = threading.Event()

    def run(self) -> None:
        try:
            if self.prepare is not None:
                self.prepare()
            new = self.ilc.compute(self.taken)
            if new is not None:
                peak = getattr(new, "peak", None)   # (a pass over the list in C held the GIL ~0.2-0.5 ms)
                self.authority = (max(map(abs, new)) if peak is None else peak) * self.inv_b
            self.result = new
        finally:
            self.done = True
            self._event.set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._event.wait(timeout)


class Controller:
    """The control law of ``p['law']`` on the validated parameters ``p`` (typed views are built once here)."""

    def __init__(self, p: Mapping[str, Any]) -> None:
        p = commissioning.commissioned(p)   # delay, preview, notches, gain bound from an identification (issue 13)
        self.commissioned = p
        cfg = ControllerConfig.from_params(p)
        self.law_name = cfg.law
        self.ts = ts = float(cfg.sample_time)
        self.law = laws.build(cfg.law, p)
        model = ModelConfig.from_params(p).model
        self.inv_b = 1.0 / model.b
        self.b = model.b
        self.path = reference.build(p)
        self.ilc: IlcMemory | None = None
        if cfg.law == "ilc_asmc":
            self.ilc = IlcMemory(cfg.samples_per_iteration, ts, IlcGains.from_params(p))
        self.observer = DelayPredictor(model, ts, ObserverConfig.from_params(p))
        self.notch = commissioning.notches(p)        # in the command path, before the output stage
        self._model, self._plant_delay = model, int(p["delay_comp_samples"])
        self._designed_k = math.nan                  # loop gain the learning filter was computed at
        self._design_learning()
        self.output = OutputStage(OutputLimits.from_params(p), ts)
        self._preview_ts = cfg.preview_samples * ts
        rc = ReentryConfig.from_params(p)
        self.reentry_enabled = rc.blend_time > 0.0          # reentry.blend_time 0: off (the old behaviour)
        self.blend = ReentryBlend(ts, rc.blend_time if rc.blend_time > 0.0 else ts)
        self.ilc_max_authority = float(rc.ilc_max_authority)
        self.reentries = 0          # re-entries after an open-loop interval
        self.rebases = 0            # re-bases on a limited sample
        self.refused_updates = 0    # ILC updates refused by ilc.max_authority
        self._reenter_u: float | None = None
        self._tainted = False       # this iteration had a re-entry or a limited sample: not learned from
        self.learning = True        # ILC updates at boundaries, eta_hat adapts
        self.require_arming = False
        self._armed = 0
        self.boundaries = 0         # index wraps seen
        self.learned = 0            # boundaries that learned
        self._pending_path: reference.ToolPath | None = None
        self._bank: dict[str, tuple[list[float], int]] = {}   # learned signal per tool path
        self.path_switches = 0
        # issue 12: per-sample marks (a late command, the controller's own measure) and the deferred update
        rt = RealtimeConfig.from_params(p)
        # what the drive's DAC does at a latch without a new command (dac.on_missing), mirrored for the predictor
        self.dac = DacFallback.from_params(p)
        self.max_bad_fraction = float(rt.max_bad_fraction)
        self.bad_window = int(rt.bad_window)
        #: ``defer(fn)`` runs ``fn`` off the hot path (the real-time loop's worker); None: the update runs inline
        self.defer: Any = None
        self._pending: DeferredUpdate | None = None
        self._skip_record = 0       # samples whose error is not recorded (after a late command)
        self.it_samples = 0         # samples stepped in this iteration
        self.it_late = 0            # of them with a late command
        self.late_marks = 0         # late commands marked, in all
        self.unlearned_late = 0     # iterations not learned from: more than ilc.max_bad_fraction late
        self.deferred_failed = 0    # deferred updates that gave nothing usable (or were refused)
        self.swap_samples = 0       # samples the last deferred update took to be swapped in
        self.swap_samples_max = 0
        self.last_marks = (0, 0)    # (samples, late) of the iteration that ended last
        # issue 13: the oscillation guard and what it changed (kept across restarts: a property of the rig)
        oc = OscillationConfig.from_params(p)
        self.osc_cfg = oc
        self.osc = OscillationGuard(ts, oc.threshold_v, oc.blocks, oc.highpass_hz) if oc.enabled else None
        self.gain_scale = 1.0       # the feedback gains as configured, times this
        self.auto_notch_hz: list[float] = []
        self.oscillations: list[tuple[Oscillation, str]] = []     # verdicts and what was done (the last 20)
        self.oscillation_count = 0
        self.unlearned_oscillation = 0      # iterations not learned from because the loop oscillated in them
        self._osc_taint = False
        self._delay_pending: int | None = None      # a delay the guard found: predicted across after this sample
        self.delay_found: list[tuple[int, int]] = []    # (from, to) samples of delay compensation, each change
        self._notch_width = float(p["notch.width"])
        self._base_gains = self.law.gains            # the configured (live) gains, before gain_scale
        self._osc_ff = _carries_inverse(self.law)
        # issue 12: the behind guard (core/behind.py): lower gains while a free-running drive's samples go by
        self.behind = BehindGuard(BehindConfig.from_params(p))
        self.behind_scale = 1.0     # the feedback gains times this while behind (with gain_scale)
        self._behind_eta = NAN      # eta_hat when the episode began: given back at its end
        self.reset_state()

    @property
    def u_min(self) -> float:
        return self.output.u_min

    @property
    def u_max(self) -> float:
        return self.output.u_max

    def reset_state(self) -> None:
        """Forget the feedback state (not the learned signal, not eta_hat)."""
        law = self.law
        law.reset()
        if isinstance(law, laws.Asmc) and not math.isfinite(law.eta_hat):
            law.reset_adaptation()
        self.observer.reset()
        self._theta_prev = NAN
        self._hold = False
        self.u = 0.0
        self._u_dac_before = 0.0          # the command before the last (what a drive has when the last is late)
        self._dac_before = self.dac.state()
        self._late_now = self._late_prev = False
        self.u_request = 0.0
        self.limited = NOT_LIMITED
        self.yd = 0.0
        self.e = 0.0
        self.e_follow = 0.0         # m, y - (z(theta) + r) while a re-entry blend runs, else = e
        self.u_ilc = 0.0
        self.blend.cancel()
        self.notch.reset()
        if self.behind.lowered:           # a restart ends an episode: the gains as configured
            self._leave_behind()
        self.behind.reset()
        if self.osc is not None:
            self.osc.reset()
        # the loop starts off its periodic orbit: that start-up transient is not repetitive, not learned from
        # (ilc.law model would echo it at every index; the update interpolates these bins)
        self._skip_record = START_SKIP if self.ilc is not None and self.ilc.law == "model" else 0
        self._reenter_u = None

    def reenter(self, u_out: float, missed: int = 0, unanswered: bool = False) -> None:
        """An open-loop interval ends: the output was ``u_out`` (held, ramped) for ``missed`` samples unseen.

        The observer is coasted through the missed samples with the held output
        (:meth:`DelayPredictor.coast`), and the next :meth:`step` re-bases the law's reference
        (:func:`fts_control.core.reentry.rebase`) so that the law re-enters from the measured
        state asking for ``u_out``.  No-op with ``reentry.blend_time`` 0.

        ``unanswered``: no command went out for those samples (a free-running drive's latches while this
        controller was late, not samples answered with the held output): the drive put out what
        ``dac.on_missing`` makes of its last voltages, so the observer is coasted through those (as :meth:`coast`
        does) and the law re-enters asking for the last of them, the voltage on the DAC now.  Coasted with the
        held output instead, after a 2-3 ms stall (the drive extrapolating for ``dac.extrapolate_max`` latches
        first) the predicted state was off and the re-entry tripped the following-error alarm (composed real-time
        loop beside a CPU hog, 2026-12-24).
        """
        if not self.reentry_enabled:
            return
        if missed > 0:
            if unanswered and self.dac.extrapolate:
                u_out = self._coast_on_dac_rule(missed)
            else:
                self.observer.coast(missed, u_out)
        self._reenter_u = float(u_out)

    def _coast_on_dac_rule(self, missed: int) -> float:
        """The observer through ``missed`` latches without a command, with what ``dac.on_missing`` put out at each;
        returns the last of those voltages (the one on the DAC now)."""
        volts = [self.dac.missing() for _ in range(missed)]
        self.observer.coast(missed, volts)
        return volts[-1]

    def coast(self, u_out: float, missed: int) -> None:
        """A short gap (``safety.short_gap``): ``missed`` samples unseen while the DAC held ``u_out``.

        The observer is coasted through them and the law goes on (no re-entry: at a 1-2 sample skip it
        asked the law to follow a re-based reference, and skips every few tens of samples grew into a
        following-error fault); the samples count as not the law's, like late commands
        (``ilc.max_bad_fraction``), and the errors of the next ``ilc.bad_window`` samples are not learned.
        """
        if self.dac.extrapolate:          # the drive's first-order hold over the latches it found no command at
            self._coast_on_dac_rule(missed)
        else:
            self.dac.missing()
            self.observer.coast(missed, u_out)
        self.it_late += missed
        self.it_samples += missed
        if self.bad_window > self._skip_record:
            self._skip_record = self.bad_window

    def gone_by(self, missed: int) -> None:
        """``missed`` sample slots went by without reaching this controller (not rejected: never handed over, or
        lost): counted by the behind guard (core/behind.py).  Called before the gap's coast or re-entry."""
        self.behind.gap(missed)

    def _enter_behind(self) -> None:
        """Behind, with a large error (core/behind.py): the feedback gains go to ``timing.behind_gain_scale``
        times, from the next sample on; the samples until they come back are not the law's."""
        law = self.law
        self._behind_eta = getattr(law, "eta_hat", NAN)
        self.behind_scale = self.behind.limits.gain_scale
        law.set_gains(self._scaled(self._base_gains))

    def _leave_behind(self) -> None:
        """Caught up: the gains as before the episode, eta_hat as it was then.  No re-entry (a re-base at each
        change of gains measured no better, offline and in the loop, and each is a blend of 3 ms)."""
        self.behind_scale = 1.0
        self.law.set_gains(self._scaled(self._base_gains))
        if math.isfinite(self._behind_eta):
            self._load_eta_hat(self._behind_eta)
        self._behind_eta = NAN

    def _rebase(self, u_out: float, x1: float, x2: float, yd: float, vd: float, ad: float, u_ilc: float,
                kind: str) -> None:
        self.blend.start(*rebase(self.law, self.b, u_out, x1, x2, yd, vd, ad, u_ilc), kind)
        self.notch.reset(u_out)                      # the notch passes the re-based request as it is
        self._tainted = True

    def restart(self) -> None:
        """After a fault: the feedback state restarts and the partial iteration is not learned from.

        u_ILC and eta_hat are kept; the output stage keeps the output the hardware holds.
        """
        self.reset_state()
        if self.ilc is not None:
            self._cancel_pending()
            self.ilc.clear_trace()

    def reset_learning(self) -> None:
        """Forget what was learned: u_ILC to zero, eta_hat to its initial value."""
        self._cancel_pending()
        if self.ilc is not None:
            self.ilc.reset()
        if isinstance(self.law, laws.Asmc):
            self.law.reset_adaptation()

    def set_learning(self, active: bool) -> None:
        self.learning = active
        if isinstance(self.law, laws.Asmc):
            self.law.adapt = active

    def arm(self) -> None:
        """Allow the next boundary to learn (the supervisor announced it).

        Arming does not accumulate: announcements that came while nothing learned (a fault,
        a stall) must not let later, unannounced boundaries learn.
        """
        self._armed = 1

    @property
    def eta_hat(self) -> float:
        return getattr(self.law, "eta_hat", NAN)

    def learned_signal(self) -> tuple[Sequence[float], float]:
        """(u_ILC per bin, m/s^2, not to be modified; empty without ILC) and eta_hat: what persistence saves."""
        return (self.ilc.u if self.ilc is not None else []), self.eta_hat

    def load_learned(self, u: Sequence[float], eta_hat: float, iterations: int) -> None:
        """Resume a learned state (eta_hat clipped to [0, asmc.eta_max]: eta_max may have been lowered since)."""
        self._cancel_pending()
        if self.ilc is not None:
            self.ilc.load(u, iterations)
        self._load_eta_hat(eta_hat)

    def bank_learned(self, tool_path: str, u: Sequence[float], eta_hat: float, iterations: int) -> None:
        """Resume a state learned on another tool path (fingerprint ``tool_path``): kept until that path is
        switched in (:meth:`switch_path_now` / :meth:`request_path`), which takes it up as a switch back does.

        A controller restarted after the supervisor switched the path starts on its configured path; its
        file holds the switched path's signal (issue 10's restarts: ~130 nm instead of the learned floor when
        that signal was lost).  eta_hat belongs to the law, not to a path: it is resumed now.
        """
        if tool_path == self.path.fingerprint:
            self.load_learned(u, eta_hat, iterations)
            return
        if self.ilc is not None:
            if len(u) != self.ilc.n:
                raise ValueError(f"learned signal of {len(u)} bins, the configuration has {self.ilc.n}")
            self._bank[tool_path] = (list(u), int(iterations))
        self._load_eta_hat(eta_hat)

    def _load_eta_hat(self, eta_hat: float) -> None:
        law = self.law
        if isinstance(law, laws.Asmc) and math.isfinite(eta_hat):
            law.eta_hat = min(max(eta_hat, 0.0), law.eta_max)

    def apply_gains(self, p: Mapping[str, Any]) -> None:
        """Take new live values (validated by the caller against the table) between samples.

        The law's gains, the ILC's, and the output stage's limits; each reads its own view.
        Every view is built first, so a refused value changes nothing.
        """
        law_gains = type(self.law).Gains.from_params(p)
        ilc_gains = IlcGains.from_params(p) if self.ilc is not None else None
        self.output.configure(OutputLimits.from_params(p))      # checks the range: raises before any change
        self._base_gains = law_gains
        self.law.set_gains(self._scaled(law_gains))          # what the oscillation guard lowered stays lowered
        self._osc_ff = _carries_inverse(self.law)
        if self.ilc is not None:
            self.ilc.set_gains(ilc_gains)
            self._designed_k = math.nan
            self._design_learning()
        if self.observer.started:
            self.reenter(self.output.u)     # the law re-enters bumplessly under its new gains and limits

    def state(self) -> ControllerState:
        """The snapshot after the last sample."""
        law, ilc = self.law, self.ilc
        x = self.observer.estimate
        return ControllerState(self.u, self.u_request, self.limited, self.yd, self.e, self.u_ilc, self.eta_hat,
                               getattr(law, "sigma", NAN), x[0], x[1], bool(self.learning), self.boundaries,
                               self.learned, ilc.iterations if ilc is not None else 0)

    # -- tool paths ------------------------------------------------------------------------------
    def request_path(self, path: reference.ToolPath) -> None:
        """Switch to ``path`` at the next spindle index (learning of the finishing iteration goes to the old one)."""
        self._pending_path = path

    @property
    def pending_path(self) -> reference.ToolPath | None:
        """The path requested for the next index (None: none)."""
        return self._pending_path

    def switch_path_now(self, path: reference.ToolPath) -> None:
        """Switch to ``path`` at this sample, mid-revolution: it is already in effect where the error is measured.

        A controller that (re)started after the supervisor switched the path gets that switch's announcement
        late (latched): waiting for the next index, it tracked its configured path for a revolution while
        the supervisor measured against the other (13 um rms for a 1 rad phase change, every status OK;
        issue 10, fuzz). The reference jumps here, so the law re-enters bumplessly from the present output
        (:meth:`reenter`: the blend leads back to the new z(theta)), and the partial iteration is not learned.
        """
        self._pending_path = None
        self._switch_path(path)
        if self.it_samples or self.boundaries:      # it has been tracking: re-enter; before its first step: nothing to
            self.reenter(self.u)
            self._tainted = True

    def _switch_path(self, path: reference.ToolPath) -> None:
        """The learned signal is kept per tool path: switching back resumes where it was."""
        self._pending_path = None
        ilc = self.ilc
        if ilc is not None:
            self._finish_pending()
            self._bank[self.path.fingerprint] = (list(ilc.u), ilc.iterations)
            u, it = self._bank.get(path.fingerprint, ([0.0] * ilc.n, 0))
            ilc.load(u, it)
            if ilc.law == "model":      # the switch's transient is not repetitive: not learned from (see reset_state)
                self._skip_record = max(self._skip_record, START_SKIP)
        self.path = path
        self.path_switches += 1

    # -- issue 12: marks and the deferred update -------------------------------------------------
    @property
    def update_pending(self) -> bool:
        """An update taken at the last index is being computed off the hot path."""
        return self._pending is not None

    def mark_late(self) -> None:
        """The command of the sample just stepped left late (the node's measure against its stamp).

        The plant was driven by the held command meanwhile: the errors of the next
        ``ilc.bad_window`` samples are not the law's and are not recorded (the update interpolates
        them); the iteration counts it against ``ilc.max_bad_fraction``.
        """
        self.it_late += 1
        self.late_marks += 1
        self.behind.late()
        if self.bad_window > self._skip_record:
            self._skip_record = self.bad_window
        # over the interval this command was for, the drive had the command before if that one was late too (it
        # came within that interval), else what dac.on_missing makes of its last voltages (hold: the command
        # before); it puts this one on at its next latch.  The predictor propagates that voltage over the
        # interval (offline, 10 % of commands late, hold: 148 nm against 151.5 without)
        self.dac.restore(self._dac_before)
        held = self.dac.put(self._u_dac_before) if self._late_prev else self.dac.missing()
        self._late_now = True
        self.observer.hold_last(held)

    def _submit_update(self) -> None:
        job = DeferredUpdate(self.ilc, self.ilc.take_trace(), self.inv_b, self._learning_design())
        self._pending = job
        self.swap_samples = 0
        self.defer(job.run)

    def _commit_pending(self) -> bool:
        job, self._pending = self._pending, None
        if job is None or job.cancelled:
            return False
        cap = self.ilc_max_authority
        if job.result is not None and cap > 0.0 and job.authority > cap:
            self.refused_updates += 1       # a learned signal needing > ilc.max_authority V: refused
            self.deferred_failed += 1
            return False
        if not self.ilc.commit(job.result):
            self.deferred_failed += 1
            return False
        self.learned += 1
        if self.swap_samples > self.swap_samples_max:
            self.swap_samples_max = self.swap_samples
        return True

    def _finish_pending(self) -> None:
        """Wait for a pending update and swap it in now (the next index, a path switch)."""
        job = self._pending
        if job is not None:
            job.wait()
            self._commit_pending()

    def _cancel_pending(self) -> None:
        if self._pending is not None:
            self._pending.cancelled = True
            self._pending = None

    def _design_learning(self) -> None:
        """ilc.law model: T(f) of the loop the learning sees at the law's present gain (core/learning_filter.py).

        Recomputed when the loop gain k_n + eta_hat/Delta has moved by more than 2 % (~2 ms of numpy).
        """
        design = self._learning_design()
        if design is not None:
            design()

    def _learning_design(self) -> Callable[[], None] | None:
        """The redesign :meth:`_design_learning` would run now, as a call (None: none needed), the gains read
        now: a deferred update (:class:`DeferredUpdate`) runs it on the worker before its compute."""
        ilc, law = self.ilc, self.law
        if ilc is None or ilc.law != "model" or not isinstance(law, laws.Smc):
            return None
        sliding = self._linear_law()
        k = sliding.k
        if abs(k - self._designed_k) <= 0.02 * k:
            return None

        def design() -> None:
            a, b, c = loop_matrices(self._model, self.ts, self.observer, sliding, self._plant_delay, self.notch)
            ilc.set_closed_loop(frequency_response(a, b, c, ilc.frequencies(), self.ts), (a, b, c))
            self._designed_k = k
        return design

    def warm_up(self) -> None:
        """Run the worker's update once on a copy of the learning, before a real-time loop starts its clock.

        The first update pays numpy's first calls (FFT plans for one iteration's length, the batched solves of
        the learning filter's design): 20 ms on the worker, against 1.4 ms later.  That was beside the hot
        thread in the loop's first learned iteration (2026-12-23).  Changes nothing here: the copy is dropped.
        """
        ilc, law = self.ilc, self.law
        if ilc is None:
            return
        twin = copy.deepcopy(ilc)
        if ilc.law == "model" and isinstance(law, laws.Smc):
            a, b, c = loop_matrices(self._model, self.ts, self.observer, self._linear_law(), self._plant_delay,
                                    self.notch)
            twin.set_closed_loop(frequency_response(a, b, c, twin.frequencies(), self.ts), (a, b, c))
        for j in range(twin.n):
            twin.record(j, 0.0)
        twin.commit(twin.compute(twin.take_trace()))
        twin.transition_input(0)

    # -- issue 13: the oscillation guard's verdicts ----------------------------------------------
    def _scaled(self, g: Any) -> Any:
        """The law's gains ``g`` times :attr:`gain_scale` and :attr:`behind_scale`: the surface's shape kept
        (lambda1 s, lambda2 s^2), its reaching gain with it (k_n, eta, eta_max by s: the loop gain
        k_n + eta_hat/Delta by s), or the PID's gains by s."""
        s = self.gain_scale * self.behind_scale
        if s == 1.0:
            return g
        if isinstance(g, PidGains):
            return replace(g, kp=g.kp * s, ki=g.ki * s, kd=g.kd * s)
        kw = {"lambda1": g.lambda1 * s, "lambda2": g.lambda2 * s * s, "k_n": g.k_n * s, "eta": g.eta * s}
        if hasattr(g, "eta_max"):
            kw["eta_max"] = g.eta_max * s
        return replace(g, **kw)

    def _on_oscillation(self, hit: Oscillation, u: float) -> None:
        """The loop oscillates (core/oscillation.py): above ``oscillation.notch_above_hz`` a structural mode gets
        a notch at ``hit.freq_hz`` (its state set to pass the present command ``u`` as it is: no bump); below
        it, or with ``oscillation.max_notches`` placed, the feedback gains are scaled by
        ``oscillation.gain_step`` (down to ``oscillation.min_gain_scale``) and the law re-enters bumplessly.
        Either way the iteration is not learned from (its error is the oscillation's) and the learning filter
        is recomputed on the new loop."""
        oc = self.osc_cfg
        self.oscillation_count += 1
        # a line at (or next to) Nyquist, sample-to-sample (a peer's garbage samples make one too), is not notched:
        # a notch there has no room; the gains are lowered instead
        notchable = oc.notch_above_hz <= hit.freq_hz < 0.95 * 0.5 / self.ts
        if notchable and len(self.auto_notch_hz) < oc.max_notches:
            notch = Notch(hit.freq_hz, oc.notch_zeta, max(self._notch_width, 2.0 * oc.notch_zeta), self.ts)
            notch.reset(u)
            self.notch.sections.append(notch)
            self.auto_notch_hz.append(hit.freq_hz)
            action = f"notch at {hit.freq_hz:.0f} Hz"
        elif (d := self._delay_explaining(hit)) is not None:
            self._delay_pending = d
            action = (f"delay compensation {self.observer.delay} -> {d} samples (the loop's model on {d} samples "
                      f"of delay oscillates there)")
        elif self.gain_scale * oc.gain_step >= oc.min_gain_scale * (1.0 - 1e-9):
            self.gain_scale *= oc.gain_step
            self.law.set_gains(self._scaled(self._base_gains))
            if self.observer.started:
                self.reenter(self.u)
            action = f"feedback gains x{self.gain_scale:.3g}"
        else:
            action = f"none: the gains are at oscillation.min_gain_scale {oc.min_gain_scale:g}"
        self.oscillations = (self.oscillations + [(hit, action)])[-20:]
        self._tainted = self._osc_taint = True
        self._designed_k = math.nan
        self._design_learning()

    def _linear_law(self) -> SlidingLaw | PidLaw:
        """The law as it runs now, linearised (inside the boundary layer: k = k_n + eta_hat/Delta)."""
        law = self.law
        if isinstance(law, laws.Smc):
            return SlidingLaw(law.lambda1, law.lambda2, law.k_n + getattr(law, "eta_hat", law.eta) / law.boundary)
        return PidLaw(law.kp, law.ki, law.kd)

    def _delay_explaining(self, hit: Oscillation) -> int | None:
        """The computation delay that explains ``hit`` (core/delay_check.py), or None."""
        search = min(int(self.osc_cfg.delay_search), MAX_DELAY - self.observer.delay)
        if search <= 0:
            return None
        return explaining_delay(self._model, self.ts, self.observer, self._linear_law(), self.notch,
                                hit.freq_hz, search).delay

    def _apply_delay(self) -> None:
        """Predict across the delay the guard found, from the next sample: the predictor carries its state over
        (:meth:`DelayPredictor.resized`), the preview moves with it, the law re-enters, the learning filter is
        recomputed on the loop that results."""
        d, self._delay_pending = self._delay_pending, None
        old = self.observer
        self.delay_found.append((old.delay, d))
        self.observer = old.resized(d, self.u)
        self._preview_ts += (d - old.delay) * self.ts
        self._plant_delay = d
        if old.started:
            self.reenter(self.u)
        self._designed_k = math.nan
        self._design_learning()

    # -- per sample --------------------------------------------------------------------------------
    def boundary(self) -> bool:
        """The spindle passed its index: learn from the finished iteration if allowed."""
        self.boundaries += 1
        ilc = self.ilc
        if ilc is None:
            if self._pending_path is not None:
                self._switch_path(self._pending_path)
            return False
        allowed = self.learning and (not self.require_arming or self._armed > 0)
        if self.require_arming and self._armed > 0:
            self._armed -= 1
        tainted, self._tainted = self._tainted, False
        osc_taint, self._osc_taint = self._osc_taint, False
        if allowed and osc_taint:
            self.unlearned_oscillation += 1     # the oscillation's iteration: not learned from (said why)
        self._finish_pending()            # (computed within the revolution: never waits in practice)
        if self.defer is None:
            self._design_learning()       # the learning filter at the loop gain of now (eta_hat moves)
        # (deferred, the real-time loop: designed on the worker before its update, ~2 ms of numpy off the hot path)
        n_it, n_late = self.it_samples, self.it_late
        self.last_marks = (n_it, n_late)
        self.it_samples = self.it_late = 0
        if allowed and not tainted and n_late and n_late > self.max_bad_fraction * n_it:
            self.unlearned_late += 1      # too many commands not the law's: not learned from
            tainted = True
        learned = False
        if allowed and not tainted and self.defer is not None and self._pending_path is None:
            self._submit_update()         # computed on the worker, swapped in at a later sample
        elif allowed and not tainted:     # an iteration with a re-entry or a limited sample: not learned from
            cap = self.ilc_max_authority
            old = (ilc.u, ilc.iterations) if cap > 0.0 else None
            learned = ilc.update()
            if learned and old is not None and max(map(abs, ilc.u)) * self.inv_b > cap:
                ilc.load(old[0], old[1])    # a learned signal needing > ilc.max_authority V: refused
                self.refused_updates += 1
                learned = False
        if learned:
            self.learned += 1
        elif self._pending is None:
            ilc.clear_trace()
            ilc.forget_step()             # the next update does not follow this iteration's signal alone
        if self._pending_path is not None:
            self._switch_path(self._pending_path)
        return learned

    def step(self, y: float, theta: float, omega: float) -> float:
        """Voltage for sample k from the encoder y (m), spindle angle theta (rad) and speed omega (rad/s)."""
        if self.behind.lowered:           # a sample at the lowered gains: not the law's (not learned, counted)
            self.it_late += 1
            if self._skip_record < self.bad_window:
                self._skip_record = self.bad_window
        x1, x2 = self.observer.update(y)
        path_eval = self.path.eval
        z, dz, ddz = path_eval(theta + omega * self._preview_ts)
        vd, ad = dz * omega, ddz * omega * omega
        ilc = self.ilc
        if theta < self._theta_prev - PI:
            self.boundary()             # before the re-base: it must use this iteration's learned signal
        self._theta_prev = theta
        self.it_samples += 1
        pend = self._pending
        if pend is not None:            # a deferred update: swap it in at the first sample it is ready
            if pend.done:
                self._commit_pending()
            else:
                self.swap_samples += 1
        j = ilc.bin(theta) if ilc is not None else -1
        ui = ilc.u[j] if ilc is not None else 0.0
        if ilc is not None and ilc.transitioning:   # after a swap: onto the new signal's orbit (ilc.py, issue 13)
            ui += ilc.transition_input(j)
        if self._reenter_u is not None:  # first sample after an open-loop interval: re-base (reentry.py)
            self._rebase(self._reenter_u, x1, x2, z, vd, ad, ui, REENTRY)
            self._reenter_u = None
            self.reentries += 1
        blend = self.blend
        blending = blend.active
        if blending:                    # the law tracks z + r: eq. (5)-(8) with the re-based reference
            r, dr, ddr = blend.eval(self._preview_ts)
            u = self.law.step(x1, x2, z + r, vd + dr, ad + ddr, self._hold)
        else:
            u = self.law.step(x1, x2, z, vd, ad, self._hold)
        u_law = u
        yd = path_eval(theta)[0]
        e = y - yd
        self.e = e
        self.yd = yd
        # the following error: against z + r while a blend started by an open-loop interval runs
        self.e_follow = ef = e - blend.eval(0.0)[0] if blending and blend.kind is REENTRY else e
        turn = self.behind.seen(ef if ef >= 0.0 else -ef)
        if turn is not None:              # from the next sample on (core/behind.py)
            if turn is ENTER:
                self._enter_behind()
            else:
                self._leave_behind()
        if ilc is not None:
            self.u_ilc = ui
            u += ui * self.inv_b
        if self.notch:
            u = self.notch.step(u)
        osc = self.osc
        if osc is not None:
            # the feedback's part of the command: the law's output less the model's inverse on the previewed path
            # (eq. 8's u_eq on z). A loop's oscillation is there; a tool path's own demand (content above the
            # guard's high-pass is legitimate) and the learned signal are not
            if self._osc_ff:
                u_law -= (self._model.a1 * z + self._model.a2 * vd + ad) * self.inv_b
            hit = osc.step(u_law)
            if hit is not None:
                self._on_oscillation(hit, u)    # from the next sample on
        self.u_request = u
        out = self.output
        u, why = out.limit(u)
        self.limited = why
        # anti-windup: the stage's strategy says whether integrators stand still after this verdict
        self._hold = hold = out.holds[why]
        if (why is CLAMP or why is SLEW) and self.reentry_enabled:
            # back-calculation of the limiter into the reference. Within a re-entry's blend it stays the re-entry's:
            # the tool is on its way back and is judged against that way, not the path (against the path, a 5 ms
            # stall at an index then a 1.2 ms one tripped the following-error alarm at 25 um on the re-entry's own
            # offset, free-running, replayed offline); a limit cycle is the saturation watchdog's either way
            self._rebase(u, x1, x2, z, vd, ad, ui, REENTRY if blending and blend.kind is REENTRY else LIMIT)
            self.rebases += 1
        elif ilc is not None and not hold and not blending:
            # a held sample's error is the limiter's, not the law's: not learned; nor one after a late command,
            # nor one played with the previous signal while a deferred update is computed
            if self._skip_record:
                self._skip_record -= 1
            elif self._pending is None:
                ilc.record(j, e)
            else:                         # played with the signal about to be replaced: carried over by the model
                ilc.record_before_swap(j, e)
        blend.advance()
        self._u_dac_before, self.u = self.u, u
        self._late_prev, self._late_now = self._late_now, False
        self._dac_before = self.dac.state()
        self.dac.put(u)                   # on at the next latch (unless mark_late says it came after it)
        self.observer.commit(u)
        if self._delay_pending is not None:
            self._apply_delay()
        return u
