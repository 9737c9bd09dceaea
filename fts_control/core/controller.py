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
* **output clamp** to [u_min, u_max]; while clamped, the law's integrators and
  eta_hat stand still (anti-windup).

The iteration boundary is the spindle's index (theta wrapping from 2 pi to 0):
it is sample-exact here, in the offline experiment and behind the node alike.
Whether a boundary learns is decided outside (``learning``; and when
``require_arming`` is set, one ``arm()`` per boundary: the supervisor's
announcement).
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from . import laws, reference
from .ilc import IlcMemory
from .model import SecondOrderModel
from .observer import DelayPredictor

PI = math.pi


class Controller:
    def __init__(self, p: Mapping[str, Any]) -> None:
        self.params = dict(p)
        self.law_name = p["law"]
        self.ts = ts = float(p["sample_time"])
        self.law = laws.build(self.law_name, p)
        self.inv_b = 1.0 / p["model.b"]
        self.path = reference.build(p)
        self.ilc: IlcMemory | None = None
        if self.law_name == "ilc_asmc":
            self.ilc = IlcMemory(p["samples_per_iteration"], ts, p["ilc.kp"], p["ilc.kd"], p["ilc.lambda0"],
                                 p["ilc.q_cutoff_hz"], p["ilc.q_order"], p["ilc.lead_samples"], p["ilc.ki"])
        self.observer = DelayPredictor(SecondOrderModel(p["model.a1"], p["model.a2"], p["model.b"]), ts,
                                       p["delay_comp_samples"], accel_noise=p["observer.accel_noise"],
                                       dist_noise=p["observer.dist_noise"])
        self._preview_ts = p["preview_samples"] * ts
        self.u_min, self.u_max = float(p["u_min"]), float(p["u_max"])
        self.learning = True        # ILC updates at boundaries, eta_hat adapts
        self.require_arming = False
        self._armed = 0
        self.boundaries = 0         # index wraps seen
        self.learned = 0            # boundaries that learned
        self._pending_path: reference.ToolPath | None = None
        self._bank: dict[str, tuple[list[float], int]] = {}   # learned signal per tool path
        self.path_switches = 0
        self.reset_state()

    def reset_state(self) -> None:
        """Forget the feedback state (not the learned signal, not eta_hat)."""
        eta = getattr(self.law, "eta_hat", None)
        self.law.reset()
        if eta is not None and math.isfinite(eta):
            self.law.eta_hat = eta
        self.observer.reset()
        self._theta_prev = math.nan
        self.u = 0.0
        self.yd = 0.0
        self.e = 0.0
        self.u_ilc = 0.0
        self._j = -1

    def amend_output(self, u: float) -> None:
        """An outer limiter (fts_control.core.safety) sent ``u`` instead of this sample's command."""
        self.observer.amend(self.u, u)
        self.u = u
        self.law.hold = True
        if self.ilc is not None and self._j >= 0:
            self.ilc.unrecord(self._j)  # its error is the limiter's, not the law's

    def reset_learning(self) -> None:
        if self.ilc is not None:
            self.ilc.reset()
        if isinstance(self.law, laws.Asmc):
            self.law.eta_hat = self.law.eta0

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
        return getattr(self.law, "eta_hat", math.nan)

    def apply_gains(self, p: Mapping[str, Any]) -> None:
        """Take new live gains (validated by the caller against fts_control.core.params) between samples."""
        law = self.law
        if isinstance(law, laws.Pid):
            law.kp, law.ki, law.kd = p["pid.kp"], p["pid.ki"], p["pid.kd"]
            law.feedforward, law.i_clamp = p["pid.feedforward"], p["pid.i_clamp"]
        else:
            law.lambda1, law.lambda2, law.k_n = p["smc.lambda1"], p["smc.lambda2"], p["smc.k_n"]
            law.eta, law.boundary, law.integral_clamp = p["smc.eta"], p["smc.boundary"], p["smc.integral_clamp"]
            if isinstance(law, laws.Asmc):
                law.phi, law.epsilon, law.eta_max = p["asmc.phi"], p["asmc.epsilon"], p["asmc.eta_max"]
                law.eta_hat = min(law.eta_hat, law.eta_max)
        if self.ilc is not None:
            self.ilc.set_gains(p["ilc.kp"], p["ilc.kd"], p["ilc.lambda0"], p["ilc.q_cutoff_hz"], p["ilc.q_order"],
                               p["ilc.lead_samples"], p["ilc.ki"])
        self.u_min, self.u_max = float(p["u_min"]), float(p["u_max"])
        self.params.update(p)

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
        learned = allowed and ilc.update()
        if learned:
            self.learned += 1
        else:
            ilc.clear_trace()
        if self._pending_path is not None:
            self._switch_path(self._pending_path)
        return learned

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

    def step(self, y: float, theta: float, omega: float) -> float:
        """Voltage for sample k from the encoder y (m), spindle angle theta (rad) and speed omega (rad/s)."""
        x1, x2 = self.observer.update(y)
        path_eval = self.path.eval
        z, dz, ddz = path_eval(theta + omega * self._preview_ts)
        u = self.law.step(x1, x2, z, dz * omega, ddz * omega * omega)
        yd = path_eval(theta)[0]
        e = y - yd
        self.e = e
        self.yd = yd
        ilc = self.ilc
        if theta < self._theta_prev - PI:
            self.boundary()
        if ilc is not None:
            j = ilc.bin(theta)
            ui = ilc.u[j]
            self.u_ilc = ui
            u += ui * self.inv_b
        self._theta_prev = theta
        if u > self.u_max:
            u = self.u_max
            self.law.hold = True
        elif u < self.u_min:
            u = self.u_min
            self.law.hold = True
        else:
            self.law.hold = False
            if ilc is not None:
                ilc.record(j, e)        # a clamped sample's error is not the law's: not learned from
                self._j = j
        self.u = u
        self.observer.commit(u)
        return u
