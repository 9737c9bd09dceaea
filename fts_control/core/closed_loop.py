"""The one plant <-> controller sample loop (offline, no ROS), with a per-sample record hook.

Per sample k: read the true position y_k (the plant state) and the encoder (noisy,
quantised), let the controller compute u_k from the encoder and the spindle's
theta_k, omega_k, accumulate the error against the reference y_d = z(theta_k) on the
true position (the paper's Table 1 numbers) and, if asked, on the encoder, call the
hook, then ``plant.apply(u_k)`` advances to t_{k+1}.  An iteration ends when the
spindle passes its index (one revolution, eq. 26's iteration).  The plant is never
reset between iterations.

Used by :func:`fts_control.tools.experiment.run`, the benchmarks and the offline
recording::

    loop = ClosedLoop(p)                        # FtsPlant(p) and Controller(p), or pass your own
    for it in loop.run(10, on_sample=hook, encoder_metrics=True, max_samples=None):
        it.iteration, it.revolution, it.t_ns, it.true, it.encoder   # IterationResult

    def hook(s: LoopSample, ctrl) -> None:      # after the controller, before plant.apply
        st = ctrl.state()                       # ControllerState: eta_hat, sigma, u_ilc, x1_hat, ...

The hook costs nothing when not given; with one, a :class:`LoopSample` is built per
sample (~0.3 us).
"""
from __future__ import annotations

from typing import Any, Callable, Iterator, Mapping, NamedTuple, Protocol

from . import reference
from .config import ModelConfig
from .metrics import ErrorAccumulator, IterationMetrics


class LoopController(Protocol):
    """What the loop needs of a controller (:class:`~fts_control.core.controller.Controller` is one)."""

    yd: float                   # reference at the last step's angle, m
    path: reference.ToolPath    # its ``peak`` is the base of the % figures

    def step(self, y: float, theta: float, omega: float) -> float: ...


class LoopSample(NamedTuple):
    """One sample as the loop saw it (SI units)."""

    k: int              # sample index: t = k sample_time
    y_meas: float       # encoder reading, m
    y_true: float       # true tool position, m
    theta: float        # spindle angle, rad
    omega: float        # spindle speed, rad/s
    yd: float           # reference z(theta), m
    u: float            # command sent, V


class IterationResult(NamedTuple):
    iteration: int                      # 1-based
    revolution: int                     # spindle revolutions completed
    t_ns: int                           # time of the index (the next iteration's first sample), ns
    true: IterationMetrics              # e = y_true - y_d
    encoder: IterationMetrics | None    # e = y_meas - y_d (``encoder_metrics=True``), else None


SampleHook = Callable[[LoopSample, Any], None]


class ClosedLoop:
    """The simulated plant of ``p`` under ``controller`` (default: ``Controller(p)``)."""

    def __init__(self, p: Mapping[str, Any], controller: LoopController | None = None, plant: Any = None) -> None:
        if plant is None:
            from fts_sim.plant import FtsPlant  # the simulator's plant: fts_sim imports the core, not back
            plant = FtsPlant(p)
        if controller is None:
            from .controller import Controller
            controller = Controller(p)
        self.plant = plant
        self.controller = controller
        self.samples = 0

    def run(self, iterations: int, on_sample: SampleHook | None = None, *, encoder_metrics: bool = False,
            max_samples: int | None = None) -> Iterator[IterationResult]:
        """Run ``iterations`` revolutions (fewer if ``max_samples`` samples come first); yield each one's result.

        ``on_sample(sample, controller)`` is called every sample after the controller's step.
        ``max_samples`` counts the samples of this call; an unfinished iteration is not yielded.
        """
        plant, ctrl = self.plant, self.controller
        step, measure, apply = ctrl.step, plant.measure, plant.apply
        out_index = plant.out_index
        sp = plant.spindle
        acc = ErrorAccumulator()
        acc_enc = ErrorAccumulator() if encoder_metrics else None
        limit = -1 if max_samples is None else int(max_samples)
        n = 0
        rev0 = sp.revolution
        it = 1
        while it <= iterations and n != limit:
            k = plant.k
            theta, omega = sp.theta, sp.omega
            y_true = plant.x[out_index]
            y = measure()
            u = step(y, theta, omega)
            yd = ctrl.yd
            acc.add(y_true - yd, yd)
            if acc_enc is not None:
                acc_enc.add(y - yd, yd)
            if on_sample is not None:
                on_sample(LoopSample(k, y, y_true, theta, omega, yd, u), ctrl)
            apply(u)
            n += 1
            if sp.revolution != rev0:
                rev0 = sp.revolution
                peak = ctrl.path.peak
                enc = acc_enc.result(it, peak) if acc_enc is not None else None
                yield IterationResult(it, rev0, round(plant.k * plant.ts * 1e9), acc.result(it, peak), enc)
                acc.reset()
                if acc_enc is not None:
                    acc_enc.reset()
                it += 1
        self.samples += n


class FeedForward:
    """The inverse model alone, no feedback: u = (a1 z + a2 z' omega + z'' omega^2) / b (eq. 8's u_eq on the path).

    The baseline every feedback law has to beat; the reference is previewed as the
    controller previews it (``preview_samples``).
    """

    def __init__(self, p: Mapping[str, Any]) -> None:
        m = ModelConfig.from_params(p)
        self.a1, self.a2, self.b = m.a1, m.a2, m.b
        self.path = reference.build(p)
        self._preview, self._ts = p["preview_samples"], p["sample_time"]
        self.yd = 0.0

    def step(self, y: float, theta: float, omega: float) -> float:
        ev = self.path.eval
        z, dz, ddz = ev(theta + omega * self._preview * self._ts)
        self.yd = ev(theta)[0]
        return (self.a1 * z + self.a2 * dz * omega + ddz * omega * omega) / self.b
