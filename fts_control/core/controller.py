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

import math
from typing import Any, Mapping, NamedTuple, Sequence

from . import laws, reference
from .config import ControllerConfig, IlcGains, ModelConfig, ObserverConfig, OutputLimits, ReentryConfig
from .ilc import IlcMemory
from .observer import DelayPredictor
from .output_stage import CLAMP, NOT_LIMITED, SLEW, OutputStage
from .reentry import LIMIT, REENTRY, ReentryBlend, rebase

PI = math.pi
NAN = math.nan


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


class Controller:
    """The control law of ``p['law']`` on the validated parameters ``p`` (typed views are built once here)."""

    def __init__(self, p: Mapping[str, Any]) -> None:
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
        self.u_request = 0.0
        self.limited = NOT_LIMITED
        self.yd = 0.0
        self.e = 0.0
        self.e_follow = 0.0         # m, y - (z(theta) + r) while a re-entry blend runs, else = e
        self.u_ilc = 0.0
        self.blend.cancel()
        self._reenter_u = None

    def reenter(self, u_out: float, missed: int = 0) -> None:
        """An open-loop interval ends: the output was ``u_out`` (held, ramped) for ``missed`` samples unseen.

        The observer is coasted through the missed samples with the held output
        (:meth:`DelayPredictor.coast`), and the next :meth:`step` re-bases the law's reference
        (:func:`fts_control.core.reentry.rebase`) so that the law re-enters from the measured
        state asking for ``u_out``.  No-op with ``reentry.blend_time`` 0.
        """
        if not self.reentry_enabled:
            return
        if missed > 0:
            self.observer.coast(missed, u_out)
        self._reenter_u = float(u_out)

    def _rebase(self, u_out: float, x1: float, x2: float, yd: float, vd: float, ad: float, u_ilc: float,
                kind: str) -> None:
        self.blend.start(*rebase(self.law, self.b, u_out, x1, x2, yd, vd, ad, u_ilc), kind)
        self._tainted = True

    def restart(self) -> None:
        """After a fault: the feedback state restarts and the partial iteration is not learned from.

        u_ILC and eta_hat are kept; the output stage keeps the output the hardware holds.
        """
        self.reset_state()
        if self.ilc is not None:
            self.ilc.clear_trace()

    def reset_learning(self) -> None:
        """Forget what was learned: u_ILC to zero, eta_hat to its initial value."""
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
        if self.ilc is not None:
            self.ilc.load(u, iterations)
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
        self.law.set_gains(law_gains)
        if self.ilc is not None:
            self.ilc.set_gains(ilc_gains)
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

    def _switch_path(self, path: reference.ToolPath) -> None:
        """The learned signal is kept per tool path: switching back resumes where it was."""
        self._pending_path = None
        ilc = self.ilc
        if ilc is not None:
            self._bank[self.path.fingerprint] = (list(ilc.u), ilc.iterations)
            u, it = self._bank.get(path.fingerprint, ([0.0] * ilc.n, 0))
            ilc.load(u, it)
        self.path = path
        self.path_switches += 1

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
        learned = False
        if allowed and not tainted:       # an iteration with a re-entry or a limited sample: not learned from
            cap = self.ilc_max_authority
            old = (ilc.u, ilc.iterations) if cap > 0.0 else None
            learned = ilc.update()
            if learned and old is not None and max(map(abs, ilc.u)) * self.inv_b > cap:
                ilc.load(old[0], old[1])    # a learned signal needing > ilc.max_authority V: refused
                self.refused_updates += 1
                learned = False
        if learned:
            self.learned += 1
        else:
            ilc.clear_trace()
        if self._pending_path is not None:
            self._switch_path(self._pending_path)
        return learned

    def step(self, y: float, theta: float, omega: float) -> float:
        """Voltage for sample k from the encoder y (m), spindle angle theta (rad) and speed omega (rad/s)."""
        x1, x2 = self.observer.update(y)
        path_eval = self.path.eval
        z, dz, ddz = path_eval(theta + omega * self._preview_ts)
        vd, ad = dz * omega, ddz * omega * omega
        ilc = self.ilc
        if theta < self._theta_prev - PI:
            self.boundary()             # before the re-base: it must use this iteration's learned signal
        self._theta_prev = theta
        j = ilc.bin(theta) if ilc is not None else -1
        ui = ilc.u[j] if ilc is not None else 0.0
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
        yd = path_eval(theta)[0]
        e = y - yd
        self.e = e
        self.yd = yd
        # the following error: against z + r while a blend started by an open-loop interval runs
        self.e_follow = e - blend.eval(0.0)[0] if blending and blend.kind is REENTRY else e
        if ilc is not None:
            self.u_ilc = ui
            u += ui * self.inv_b
        self.u_request = u
        out = self.output
        u, why = out.limit(u)
        self.limited = why
        # anti-windup: the stage's strategy says whether integrators stand still after this verdict
        self._hold = hold = out.holds[why]
        if (why is CLAMP or why is SLEW) and self.reentry_enabled:
            self._rebase(u, x1, x2, z, vd, ad, ui, LIMIT)   # back-calculation of the limiter into the reference
            self.rebases += 1
        elif ilc is not None and not hold and not blending:
            ilc.record(j, e)            # a held sample's error is the limiter's, not the law's: not learned
        blend.advance()
        self.u = u
        self.observer.commit(u)
        return u
