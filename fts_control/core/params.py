"""Every parameter of the cell, declared once: name, default, bounds, description.

In the spirit of PickNik's generate_parameter_library: the controller node, the
simulator node, the supervisor and the offline experiment all read this table,
so a parameter has one default, one allowed range and one description.

Values live in ``config/*.yaml`` in the ROS 2 parameter-file format
(``/**: {ros__parameters: {...}}``, nested maps giving dotted names), so the
same file is a ``--params-file`` for ``ros2 run`` and a scenario for
``python -m fts_control.tools.experiment``.

Defaults are the *tuned* settings; ``config/profiles/paper.yaml`` restores the
paper's own constants (lambda1 = 500, lambda2 = 0.3, Q = identity, no lead).
The table holds the *only* default of every value: classes take typed, frozen views
of the validated values (:mod:`fts_control.core.config`), no defaults of their own.

Each node declares and validates only its own parameters and those it shares
(``Spec.node``; :func:`node_names`, :func:`validate` with ``node=``), each from the
files given to *it*.  Shared: ``scenario``, ``sample_time``, ``spindle.rpm`` and
``reference.cycles_per_rev`` by all three (the simulator turns the spindle and cuts at
the tool-path frequency; controller and supervisor check a table tool path at the
scenario's speed); the rest of ``reference.*``, ``model.*``, ``u_min``, ``u_max``,
``max_extrapolation`` and ``safety.stamp_window`` / ``safety.stamp_follow`` by controller and
supervisor (the supervisor measures against the same path and accepts a new one only as the
controller would, and judges the encoder's and the phase's stamps alike).  Offline,
:func:`load` without ``node`` gives every node's values: the experiment runs them all.
"""
# Size: over 500 lines on purpose: one table of every parameter is the point of this module (one place for a default,
# a range, a description); the table is most of its length.
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from .model import PAPER_A1, PAPER_A2, PAPER_B, SAMPLE_TIME
from .output_stage import AntiWindup

LAWS = ("pid", "smc", "asmc", "ilc_asmc")
INF = math.inf
NODES = ("controller", "simulator", "supervisor")
CS = "controller+supervisor"                        # Spec.node of a value both share
ALL3 = "controller+simulator+supervisor"            # shared by all three, named: see spindle.rpm


class ParameterError(ValueError):
    """A parameter is unknown, of the wrong type, or out of its allowed range."""


@dataclass(frozen=True)
class Spec:
    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    node: str = "all"          # who declares it: controller | simulator | supervisor, '+'-joined, or all
    live: bool = False         # may be changed while running (ros2 param set)

    @property
    def nodes(self) -> tuple[str, ...]:
        """The nodes that declare it."""
        return NODES if self.node == "all" else tuple(self.node.split("+"))

    @property
    def kind(self) -> type:
        if isinstance(self.default, bool):
            return bool
        if isinstance(self.default, int):
            return int
        if isinstance(self.default, float):
            return float
        if isinstance(self.default, str):
            return str
        if isinstance(self.default, (list, tuple)):
            return list
        raise TypeError(self.name)

    def range_text(self) -> str:
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.kind is bool:
            return "true or false"
        if self.kind is list:
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            return f"a list of numbers each in [{lo}, {hi}]"
        if self.lo is None and self.hi is None:
            return "any value"
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        return f"[{lo}, {hi}]"

    def check(self, value: Any) -> Any:
        """Return ``value`` coerced to this parameter's type, or raise ParameterError."""
        kind = self.kind
        bad = ParameterError(
            f"parameter '{self.name}' = {value!r} is out of range: allowed {self.range_text()} "
            f"({self.description})")
        if kind is bool:
            if not isinstance(value, bool):
                raise bad
            return value
        if kind is str:
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise bad
            return value
        if kind is list:
            if not isinstance(value, (list, tuple)):
                raise bad
            out = []
            for v in value:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise bad
                if (self.lo is not None and v < self.lo) or (self.hi is not None and v > self.hi):
                    raise bad
                out.append(float(v))
            return out
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        if kind is int:
            if float(value) != int(value):
                raise bad
            value = int(value)
        else:
            value = float(value)
            if not math.isfinite(value):
                raise bad
        if (self.lo is not None and value < self.lo) or (self.hi is not None and value > self.hi):
            raise bad
        return value


def _s(*args, **kw) -> Spec:
    return Spec(*args, **kw)


SPECS: tuple[Spec, ...] = (
    # --- shared -----------------------------------------------------------
    _s("scenario", "nominal", "scenario name (a label for logs and reports)"),
    _s("sample_time", SAMPLE_TIME, "control period in s (paper §5.1: 10 kHz)", 1e-5, 1e-2),
    _s("samples_per_iteration", 5000, "ILC memory length: samples (angle bins) in one iteration = "
       "one spindle revolution (paper §5.3: 0.5 s at 10 kHz)", 100, 200000, node="controller"),
    _s("seed", 1, "random seed of the simulated noise and disturbances", 0, 2**31 - 1, node="simulator"),
    # --- reference (tool path z(theta)) -------------------------------------
    _s("reference.kind", "sine", "tool path: sine (the paper's), harmonics, or table (CSV file)",
       choices=("sine", "harmonics", "table"), node=CS),
    _s("reference.amplitude", 20e-6, "sine peak in m (paper §5.3: 20 um)", 0.0, 50e-6, node=CS),
    _s("reference.cycles_per_rev", 20, "undulations per spindle revolution (40 Hz at 120 rpm)", 0, 1000),
    _s("reference.offset", 0.0, "constant offset of the tool path in m", -50e-6, 50e-6, node=CS),
    _s("reference.phase", 0.0, "phase of the sine in rad", -2 * math.pi, 2 * math.pi, node=CS),
    _s("reference.harmonic_orders", [20.0], "harmonics kind: orders (per revolution)", 0.0, 1000.0, node=CS),
    _s("reference.harmonic_amplitudes", [20e-6], "harmonics kind: amplitudes in m", 0.0, 50e-6, node=CS),
    _s("reference.harmonic_phases", [0.0], "harmonics kind: phases in rad", -2 * math.pi, 2 * math.pi, node=CS),
    _s("reference.table_file", "", "table kind: CSV file of (angle rad, z m) rows, found in reference.table_dirs",
       node=CS),
    _s("reference.table_dirs", "{config}/toolpaths" + os.pathsep + "toolpaths", "table kind: the only "
       f"directories a table is read from, '{os.pathsep}'-separated ({{config}}: the package's config "
       "directory; a relative entry is taken from the node's working directory); a file outside them, "
       "also through a symbolic link, is refused", node=CS),
    _s("reference.stroke", 50e-6, "FTS stroke: |z| allowed in m", 1e-6, 1e-3, node=CS),
    # --- controller ---------------------------------------------------------
    _s("law", "ilc_asmc", "control law", choices=LAWS, node="controller"),
    _s("model.a1", PAPER_A1, "controller model a1 = k_f/m in 1/s^2 (eq. 39)", 1.0, 1e10,
       node=CS),
    _s("model.a2", PAPER_A2, "controller model a2 = k_c/m in 1/s (eq. 39)", 0.0, 1e6, node=CS),
    _s("model.b", PAPER_B, "controller model b in m/(V s^2) (eq. 39, 2.229e7 um/V -> SI)", 1e-3, 1e6,
       node=CS),
    _s("delay_comp_samples", 1, "computation delay the controller predicts across, samples", 0, 5,
       node="controller"),
    _s("preview_samples", 1.25, "reference preview in samples (tool path is known ahead in angle)", 0.0, 20.0,
       node="controller"),
    _s("observer.accel_noise", 0.02, "state predictor: process noise on acceleration, m/s^2 per sample "
       "(higher = faster, noisier velocity)", 1e-6, 1e6, node="controller"),
    _s("observer.dist_noise", 200.0, "state predictor: drift rate of the disturbance state, m/s^3",
       1e-6, 1e9, node="controller"),
    _s("u_min", -10.0, "output clamp, lower, V (DAC range); not live: a safety limit", -10.0, 0.0, node=CS),
    _s("u_max", 10.0, "output clamp, upper, V (DAC range); not live: a safety limit", 0.0, 10.0, node=CS),
    _s("anti_windup", AntiWindup.CONDITIONAL_INTEGRATION.value, "what the integrators (surface and PID "
       "integral, eta_hat, the ILC trace) do while the output stage limits, control_toolbox's names: "
       "conditional_integration (stand still) or none (go on)", choices=tuple(a.value for a in AntiWindup),
       node="controller"),
    _s("pid.kp", 3.445e5, "PID proportional gain, V/m", 0.0, 1e8, node="controller", live=True),
    _s("pid.ki", 2.3e8, "PID integral gain, V/(m s) (1.838e8 before 2026-12-23: at b -20 % the PID tracked past 1 um, "
       "1 000 nm; 2.3e8: 839 nm, and every grid point better but hysteresis x0, 91.4 -> 93.1; the gain margin on the "
       "nominal rig stays x2.44, set by kp and kd)", 0.0, 1e12, node="controller", live=True),
    _s("pid.kd", 215.3, "PID derivative gain, V s/m", 0.0, 1e4, node="controller", live=True),
    _s("pid.feedforward", True, "add the model's inverse (a1 yd + a2 yd' + yd'')/b, as eq. (8) does",
       node="controller", live=True),
    _s("pid.i_clamp", 5.0, "anti-windup clamp of the integral term, V", 0.0, 10.0, node="controller", live=True),
    _s("smc.lambda1", 4000.0, "sliding surface eq. (6) lambda1, 1/s (paper: 500)", 1e-3, 1e5,
       node="controller", live=True),
    _s("smc.lambda2", 4.0e6, "sliding surface eq. (6) lambda2, 1/s^2 (paper: 0.3)", 0.0, 1e9,
       node="controller", live=True),
    _s("smc.k_n", 1500.0, "reaching gain k_n of eq. (9), 1/s", 0.0, 1e5, node="controller", live=True),
    _s("smc.eta", 2.5, "switching gain eta of eq. (9), m/s^2 (fixed in SMC, initial eta_hat in ASMC)",
       0.0, 1e4, node="controller", live=True),
    _s("smc.boundary", 5e-3, "boundary layer Delta of eq. (13), m/s", 1e-9, 10.0, node="controller", live=True),
    _s("smc.integral_clamp", 1e-5, "anti-windup clamp of the surface integral int e dt, m s", 0.0, 1.0,
       node="controller", live=True),
    _s("asmc.phi", 1.0e4, "adaptation rate phi of eq. (10), 1/m", 0.0, 1e9, node="controller", live=True),
    _s("asmc.epsilon", 20e-9, "dead zone epsilon of eq. (12), m", 0.0, 1e-3, node="controller", live=True),
    _s("asmc.eta_max", 5.0, "upper bound of eta_hat (its projection, eq. 10), m/s^2: the loop gain k_n + "
       "eta_hat/Delta stays <= 2500 1/s (eq. 10 alone grows without limit under noise; 15 = 4500 1/s lost the "
       "4 kHz mode at zeta 0.02, issue 13); with an identification commission.gain_margin may lower it", 0.0, 1e4,
       node="controller", live=True),
    _s("ilc.kp", 8.0e6, "learning gain K_P of eq. (26), 1/s^2", 0.0, 1e12, node="controller", live=True),
    _s("ilc.kd", 2000.0, "learning gain K_D of eq. (26), 1/s", 0.0, 1e8, node="controller", live=True),
    _s("ilc.ki", 8.0e9, "integral learning gain K_I, 1/s^3 (an extension of eq. 26; see ilc.py)", 0.0, 1e14,
       node="controller", live=True),
    _s("ilc.lambda0", 0.2, "exponential gain correction lambda0 of eq. (26), 1/s", 0.0, 20.0,
       node="controller", live=True),
    _s("ilc.q_cutoff_hz", 800.0, "zero-phase Q-filter cut-off, Hz; 0 = identity (the paper's Q, eq. 24)",
       0.0, 5000.0, node="controller", live=True),
    _s("ilc.q_order", 2, "order of the Butterworth magnitude of the Q-filter", 1, 8, node="controller", live=True),
    _s("ilc.lead_samples", 3, "phase lead: the learning signal is advanced by this many samples", 0, 100,
       node="controller", live=True),
    _s("ilc.max_authority", 5.0, "an ILC update whose learned signal needs more than this, max |u_ILC|/b, V, is "
       "refused (the old signal kept: a gain that learns garbage); 0 = no check", 0.0, 20.0, node="controller"),
    # --- issue 13: model-based learning, notches, commissioning from identification ---------------------
    _s("ilc.law", "model", "learning law: model (the inverse of the closed loop the learning sees, computed "
       "from the controller's model, predictor, law and notches, inside the Q-filter band; core/"
       "learning_filter.py) or pd (eq. 26 with ilc.kp, ilc.kd, ilc.ki, ilc.lambda0 and ilc.lead_samples)",
       choices=("model", "pd"), node="controller", live=True),
    _s("ilc.alpha", 0.9, "ilc.law model: the fraction of the error removed per iteration inside the band "
       "(1 = dead-beat on the model)", 0.0, 1.5, node="controller", live=True),
    _s("ilc.transition_samples", 150, "ilc.law model: after a new learned signal is swapped in, a transition input "
       "over this many samples moves the loop onto its periodic orbit (the model's switching transient, ilc.py); "
       "0 = none", 0, 200, node="controller", live=True),
    _s("ilc.fast_updates", 3, "ilc.law model: the first this many learning updates (from zero, a reset or a "
       "loaded signal's count) use ilc.alpha, the later ones ilc.alpha_steady", 0, 1000000, node="controller",
       live=True),
    _s("ilc.alpha_steady", 0.5, "ilc.law model: the learning gain after ilc.fast_updates updates (near the floor "
       "each update also learns its iteration's encoder noise: a lower gain learns less of it)", 0.0, 1.5,
       node="controller", live=True),
    _s("ilc.phase_adapt", False, "ilc.law model: measure the rig's phase against the model's T per octave band "
       "from the learning's own updates (the change of the error each update caused) and learn through T turned "
       "by it (ilc.py; a stronger hysteresis lags the model by 25-50 deg at 200-800 Hz; needed where the rig lags "
       "by more than ~60 deg in band); false = the model's T as is (README: why not the default)",
       node="controller", live=True),
    _s("ilc.divergence_guard", True, "ilc.law model: check the learning's effect per third-octave window (50 Hz - "
       "1.6 kHz) at every update; where the error grew to more than x3 rms the lowest seen there (and above 1 nm), "
       "the learned signal there goes back to the one of that lowest error, the rig's ratio to the model there is "
       "measured from that growth and learned through, with x0.5 the gain (down to 1/64): a loop that answers "
       "the learned signal several times more than the model (near its stability limit: two samples of delay "
       "where the model has one) diverges there otherwise (ilc.py; false = every update kept as computed)",
       node="controller", live=True),
    _s("notch.freq_hz", [0.0], "notches in the command path at these frequencies, Hz (below Nyquist: a mode above "
       "it is notched where it aliases; 0 = none); all 0: from ident.resonance_hz", 0.0, 1e5, node="controller"),
    _s("notch.zeta", [0.0], "damping of each notch's zeros (the mode's own zeta: the notch cancels its peak)",
       0.0, 1.0, node="controller"),
    _s("notch.width", 0.3, "damping of the notches' poles (wider: tolerates more frequency error, more phase "
       "lag below)", 0.01, 2.0, node="controller"),
    _s("ident.delay_samples", -1.0, "computation delay measured by the identification, samples (-1: not "
       "identified; else delay_comp_samples = its rounding and preview_samples = that + 0.25)", -1.0, 5.0,
       node="controller"),
    _s("ident.resonance_hz", [0.0], "resonances the identification found above the second-order fit, Hz (as "
       "the sampled loop sees them: aliased below Nyquist; 0 = none)", 0.0, 1e5, node="controller"),
    _s("ident.resonance_zeta", [0.0], "their damping ratios", 0.0, 1.0, node="controller"),
    _s("commission.gain_margin", 2.0, "with an identified model (ident.delay_samples >= 0): the sliding "
       "laws' loop gain k_n + eta_hat/Delta (and the PID's gains) are bounded so that the sampled loop on the "
       "identified plant stays stable up to this factor more gain; 0 = no bound derived", 0.0, 10.0,
       node="controller"),
    _s("oscillation.enabled", True, "the oscillation guard (core/oscillation.py): a loop that breaks into "
       "oscillation (an unidentified lightly damped mode, more delay than predicted) is caught from the "
       "high-passed command and made stable: a notch at it, or lower feedback gains; false = no guard",
       node="controller"),
    _s("oscillation.threshold_v", 0.15, "a block (3.2 ms) of the high-passed feedback command above this rms, V, "
       "with one frequency carrying most of it, is hot (nominal rig: 3-13 mV; the grid's worst: 84 mV)",
       1e-3, 10.0, node="controller"),
    _s("oscillation.blocks", 3, "hot blocks in a row that are an oscillation (a transient decays within 1-2)",
       1, 50, node="controller"),
    _s("oscillation.highpass_hz", 500.0, "corner of the guard's high-pass, Hz (the tool path and the learned "
       "signal below it)", 50.0, 4000.0, node="controller"),
    _s("oscillation.notch_above_hz", 1500.0, "an oscillation above this frequency is a structural mode: a notch "
       "is placed at it; below it (the feedback bandwidth) the feedback gains are lowered", 100.0, 5000.0,
       node="controller"),
    _s("oscillation.notch_zeta", 0.02, "damping of an automatic notch's zeros (the mode's own is not known: "
       "0.02 with notch.width 0.3 takes its peak down by x15)", 0.001, 0.5, node="controller"),
    _s("oscillation.max_notches", 2, "automatic notches at most; an oscillation above the split once they are "
       "placed lowers the gains", 0, 8, node="controller"),
    _s("oscillation.gain_step", 0.7, "each oscillation below the split scales the feedback by this: lambda1, "
       "k_n, eta, eta_max by s, lambda2 by s^2 (the surface's shape kept), the PID gains by s", 0.1, 0.95,
       node="controller"),
    _s("oscillation.delay_search", 2, "an oscillation below the split: first asked whether the rig has up to "
       "this many samples more computation delay than delay_comp_samples (core/delay_check.py: the loop's model "
       "on that delay oscillates at its frequency, and is stable predicting across it); if so the controller "
       "predicts across that delay (preview_samples with it) instead of lowering the gains; 0 = off",
       0, 4, node="controller"),
    _s("oscillation.min_gain_scale", 0.1, "the feedback is not scaled below this; an oscillation after it is "
       "left to the safety layer (saturation trip)", 0.01, 1.0, node="controller"),
    _s("reentry.blend_time", 3e-3, "bumpless re-entry (core/reentry.py): after an open-loop interval or a "
       "limited sample the law's reference is blended from the measured state back to z(theta) over this "
       "long, s; 0 = off (the limiter then holds state the law does not know: issue 9's limit cycle)",
       0.0, 0.1, node="controller"),
    # --- real time (issue 12): the free-running loop, per-sample marks, timing --------------------------
    _s("safety.short_gap", 5, "a stamp gap of at most this many samples (a free-running drive that skipped the "
       "sample(s) it latched while the controller was late) is coasted through: the law goes on, the samples are "
       "marked like late commands (ilc.max_bad_fraction); a longer gap re-enters the law and pauses learning for "
       "the iteration. Re-entering at every 1-2 sample skip grew into a following-error fault (README Real time); "
       "0 = every gap re-enters", 0, 100, node="controller"),
    _s("timing.behind_window", 100, "the behind guard (core/behind.py): sample slots the controller did not "
       "answer in time (a gap's missed samples, a late command) are counted over this many samples", 1, 100000,
       node="controller"),
    _s("timing.behind_missed", 10, "this many slots within timing.behind_window make the controller behind (a "
       "stall, a drive handing it every second sample, commands a latch late in a row)", 1, 100000,
       node="controller"),
    _s("timing.behind_error", 1e-6, "behind, and |e_follow| at least this, m: the feedback gains are lowered "
       "(the loop late but tracking, e ~0.1 um, keeps its gains: lowered there, e_rms went from ~0.15-0.7 to "
       "0.3-1.4 um in the loop, README Real time)", 1e-9, 1e-3, node="controller"),
    _s("timing.behind_gain_scale", 0.5, "the feedback gains then, times (lambda1, k_n, eta, eta_max by s, "
       "lambda2 by s^2, the PID's by s): stable at half the rate and a latch more delay, where the full gains ran "
       "into a following-error fault after a 2.6 ms stall; 1 = the guard off", 0.05, 1.0, node="controller"),
    _s("timing.behind_hold", 200, "samples seen in a row on time before the gains come back (eta_hat as it was)",
       1, 1000000, node="controller"),
    _s("realtime.deadline", 1e-4, "a command that leaves the controller later than this after its sample was "
       "latched (its stamp) misses the drive's next latch: marked late, per sample, s (one sample period); "
       "0 = no marks (a cell whose pace is not its stamps': lockstep with the wall-clock watchdog)",
       0.0, 1.0, node="controller"),
    _s("ilc.max_bad_fraction", 0.02, "an iteration in which more than this fraction of the samples had a late "
       "command (the controller's own measure) or were skipped (safety.short_gap) is not learned from (counted, "
       "WARN); below it those samples' errors are left out of the trace (interpolated). Offline, nominal, "
       "ILC-ASMC at iteration 10 with commands held at random: 1 % -> 3.6 nm, 1.5 % -> 4.0 nm (2.26 with none; "
       "146 when not learned from); it was 0.002, under which the free-running cell here never learned",
       0.0, 1.0, node="controller"),
    _s("ilc.bad_window", 5, "errors of this many samples after a late command are not learned from (the plant "
       "was driven by the held command; the closed loop settles in ~0.5 ms)", 0, 1000, node="controller"),
    _s("realtime.warn_late_fraction", 0.001, "the controller's /diagnostics say WARN when an iteration had more "
       "than this fraction of late commands", 0.0, 1.0, node="controller"),
    _s("realtime.spin_time", 4e-5, "real-time loop: sleep until this long before a sample's latch, then spin, s",
       0.0, 1e-2, node="controller"),
    _s("realtime.priority", 50, "real-time loop: SCHED_FIFO priority of the hot thread (0: ordinary scheduling; "
       "refused without CAP_SYS_NICE: logged)", 0, 99, node="controller"),
    _s("realtime.cpu", -1, "real-time loop: pin the hot thread, and the slow thread beside it at a lower priority, "
       "to this CPU (-1: the last CPU the process may use; -2: no affinity, both threads float: measured 3x "
       "the missing samples, README Real time)", -2, 1023, node="controller"),
    _s("realtime.preroll_samples", 300, "real-time loop with the simulator: its first this many samples are paced "
       "by the controller's answers, then the sample clock runs (the hot path's first calls are cold: 100-400 us; "
       "README Real time); 0 = the clock from sample 0", 0, 100000, node="controller"),
    _s("realtime.mlock", True, "real-time loop: mlockall(MCL_CURRENT | MCL_FUTURE) (no page faults on the hot "
       "path; refused without CAP_IPC_LOCK: logged)", node="controller"),
    _s("realtime.ilc_worker", True, "real-time loop: compute the ILC update on a worker from the trace taken at "
       "the index and swap it in when ready (the samples before the swap play the previous signal and are not "
       "learned from); false: inline at the index (lockstep always inline)", node="controller"),
    # --- nodes ----------------------------------------------------------------
    _s("mode", "lockstep", "simulator pacing: lockstep (sample k+1 only after command k) or free_running "
       "(wall clock at 1/sample_time)", choices=("lockstep", "free_running"), node="simulator"),
    _s("rate_factor", 1.0, "free_running: wall-clock pace as a fraction of real time (1 = 10 kHz at "
       "sample_time 1e-4; lower it where the transport cannot keep the real rate)", 0.001, 10.0,
       node="simulator"),
    _s("spindle_divider", 50, "publish the spindle phase every this many samples (200 Hz at 50; receivers "
       "extrapolate to second order: < 1e-6 rad with +-5 % speed ripple)", 1, 10000,
       node="simulator"),
    _s("clock_divider", 10, "publish /clock every this many samples (1 kHz at 10)", 1, 10000, node="simulator"),
    _s("max_samples", 0, "stop after this many samples (0: run until stopped)", 0, 2**62, node="simulator"),
    _s("resend_timeout", 0.5, "lockstep: re-publish the pending sample when its command has not come back "
       "within this many seconds (a restarted controller picks the run up), s (0 = never)", 0.0, 60.0,
       node="simulator"),
    _s("expect_subscribers", 2, "lockstep start waits for this many encoder subscribers "
       "(controller + supervisor)", 0, 100, node="simulator"),
    _s("start_timeout", 60.0, "seconds to wait for the peers before giving up", 0.1, 3600.0, node="simulator"),
    _s("extra_subscribers", 0, "start waits for this many more subscribers of the cell's per-sample topics "
       "(a recorder: ros2 bag record, fts_control.ros.bag_record) beyond expect_subscribers", 0, 100,
       node="simulator"),
    _s("clock_readers", 0, "start waits for this many subscribers of `clock` (use_sim_time nodes that must follow "
       "the cell from its first sample), and the simulator leaves only once they have its last clock", 0, 100,
       node="simulator"),
    _s("lockstep.ack_window", 1000, "lockstep: the simulator runs at most this many samples ahead of the slowest "
       "acknowledger on `progress` (below the sample queues' depth and one revolution); 0 = no credit "
       "(a lagging reader may lose samples)", 0, 9000, node="simulator"),
    _s("lockstep.acknowledgers", 1, "lockstep: acknowledgers on `progress` the simulator waits for and never "
       "runs ahead of (1 = the supervisor; + 1 per recorder started with --ack)", 0, 100, node="simulator"),
    _s("lockstep.acknowledger_nodes", "supervisor fts_bag_record identify", "lockstep: the nodes whose "
       "`progress` acknowledgements count (names relative to the simulator's namespace or absolute, space or "
       "comma separated; * = any node): a message counts only if its publisher (GID in the message info, looked "
       "up in the graph) belongs to such a node and its frame_id names that node; others are dropped (counted)",
       node="simulator"),
    _s("lockstep.ack_timeout", 10.0, "lockstep: an acknowledger that holds the cell and has not advanced for "
       "this long no longer holds it (counted acknowledgers_timed_out, WARN, logged; its next acknowledgement "
       "counts again), s; 0 = never", 0.0, 3600.0, node="simulator"),
    _s("lockstep.ack_every", 100, "supervisor: acknowledge on `progress` every this many samples taken (and "
       "whenever it has caught up)", 1, 10000, node="supervisor"),
    _s("lockstep.phase_wait", 5.0, "supervisor: longest it waits for a spindle phase message that is due at an "
       "encoder sample (by the stream's own period) before it extrapolates from the previous one (counted, WARN), "
       "s; 0 = never wait (free-running)", 0.0, 3600.0, node="supervisor"),
    _s("lockstep.wait", 5.0, "controller, safety.time_base stamp only: longest it waits for a spindle phase "
       "message that is due (by the stream's own period) and, at a spindle index, for the supervisor's "
       "announcement of the previous boundary; then it extrapolates / does not learn (counted, WARN), s; "
       "0 = never wait (free-running)", 0.0, 3600.0, node="controller"),
    _s("require_arming", True, "learn at a boundary only if the supervisor announced it (learning stops when "
       "the supervisor is gone)", node="controller"),
    _s("max_extrapolation", 0.01, "longest the spindle phase is extrapolated before it counts as missing, s",
       1e-4, 10.0, node=CS),
    _s("safety.phase_tolerance", 0.05, "a spindle phase message within max_extrapolation of the stream is taken "
       "only on the stream's grid (newest + whole periods) and with its angle within this of where the tracked "
       "speed (between the newest message's and its own) puts it; else dropped, counted "
       "(phase_rejected_inconsistent), rad", 1e-9, 3.14, node=CS),
    _s("iterations", 10, "supervisor: iterations in the run (0 = unlimited)", 0, 10**9, node="supervisor"),
    _s("metrics_readers", 0, "supervisor: the run starts only once this many subscribers of `metrics` are "
       "matched, and the supervisor leaves only once they have every iteration's metrics (a CNC coordinator, "
       "a test probe: none misses an iteration of a short run); the wait is bounded by the simulator's "
       "start_timeout", 0, 100, node="supervisor"),
    _s("on_done", "stop", "supervisor after the last iteration or on convergence: stop the run, freeze "
       "learning, or continue", choices=("stop", "freeze", "continue"), node="supervisor"),
    _s("convergence_rms_nm", 0.0, "supervisor: converged when e_rms changes by less than this over "
       "convergence_window iterations, nm (0 = off)", 0.0, 1e6, node="supervisor"),
    _s("convergence_window", 3, "supervisor: iterations for the convergence test", 1, 1000, node="supervisor"),
    # --- safety / persistence (controller) -----------------------------------
    _s("safety.safe_voltage", 0.0, "output on a fault, ramped to at safety.slew_rate, V; not live: a safety "
       "limit", -10.0, 10.0, node="controller"),
    _s("safety.slew_rate", 2.0e4, "output slew-rate limit, V/s (nominal runs reach 7e3 V/s: 0.7 V per sample); "
       "not live: a safety limit", 1.0, 1e7, node="controller"),
    _s("safety.watchdog_timeout", 2e-4, "fault when no valid sample for this long, or the stamps jump by more, s "
       "(2 sample periods; raise it on a non-real-time host)", 1e-5, 10.0, node="controller"),
    _s("safety.time_base", "stamp", "watchdog clock: stamp (sample time: lockstep, bag replay) or wall "
       "(monotonic clock: free-running, a real rig; also detects samples that stop)",
       choices=("stamp", "wall"), node="controller"),
    _s("safety.spindle_stop_omega", 1.0, "spindle counts as stopped below this speed, rad/s", 0.0, 1000.0,
       node="controller"),
    _s("safety.spindle_stop_time", 0.1, "fault when the spindle is stopped for longer than this, s", 0.0, 60.0,
       node="controller"),
    _s("safety.y_max", 1e-3, "encoder sample rejected when |y| exceeds this, m", 1e-6, 0.1, node="controller"),
    _s("safety.omega_max", 1200.0, "spindle sample rejected when omega exceeds this, rad/s", 1.0, 1e4,
       node="controller"),
    _s("safety.stamp_window", 2e-4, "an encoder sample stamped more than this ahead of the stream (the last "
       "accepted stamp) is rejected (stamp_ahead) and is not the watchdog's time, s; at most "
       "safety.watchdog_timeout (2 sample periods: one lost sample is still on the stream)", 1e-5, 10.0, node=CS),
    _s("safety.stamp_follow", 10, "a stream that jumps (ahead by more than safety.stamp_window, or back: a "
       "restarted simulator) is followed after this many consecutive samples that go on consistently from "
       "the jump; spindle phase messages likewise (window: max_extrapolation)", 2, 1000000, node=CS),
    _s("safety.following_error_max", 25e-6, "following-error alarm: fault when |y - z(theta)| exceeds this, m "
       "(against the re-entry blend's reference while one started by an open-loop interval runs; worst normal "
       "run 8.1 um: paper profile, SMC; re-entries after a rejected burst in the fault campaign up to ~8 um; a "
       "lock-in runs at 100 um); 0 = off; not live: a safety limit", 0.0, 1e-3, node="controller"),
    _s("safety.saturation_fraction", 0.2, "saturation watchdog: fault when at least this fraction of the last "
       "safety.saturation_window controller samples were on the clamp or the slew limit (normal runs: none; "
       "a limit cycle: > 90 %); 0 = off; not live: a safety limit", 0.0, 1.0, node="controller"),
    _s("safety.saturation_window", 100, "saturation watchdog window, samples", 1, 1000000, node="controller"),
    _s("safety.liveness_timeout", 3.0, "with safety.time_base stamp: fault (ramp to safe_voltage) when no "
       "encoder sample has arrived for this long on the wall clock, s (above the 2 s a stalled supervisor holds a "
       "lockstep cell in the campaign); 0 = off", 0.0, 60.0, node="controller"),
    _s("safety.source_check", "learn", "encoder samples from a publisher other than the drive, and spindle "
       "phase messages from one other than the spindle source, are dropped (not answered, counted): learn (the "
       "publisher of the first accepted sample or phase message; another one only once that one has left the "
       "graph), node (the publishers of the node safety.drive_node, safety.spindle_node), off",
       choices=("learn", "node", "off"), node="controller"),
    _s("safety.drive_node", "simulator", "safety.source_check node: the drive's node name, relative to the "
       "controller's namespace or absolute", node="controller"),
    _s("safety.supervisor_node", "supervisor", "iteration_boundary and active_tool_path are taken only from "
       "this node's publishers (name relative to the controller's namespace, or absolute; empty = from any, as "
       "with safety.source_check off): a peer's tool-path switch would make the controller track another path "
       "than the supervisor measures", node="controller"),
    _s("safety.spindle_node", "", "safety.source_check node: the spindle phase source's node name (relative "
       "or absolute; two axes on one spindle: the other axis's drive); empty = safety.drive_node",
       node="controller"),
    _s("persistence.path", "", "file of the learned signal (u_ILC, eta_hat); empty = not persisted",
       node="controller"),
    _s("persistence.save_period", 0.0, "minimum time between saves of the learned signal, s (0: every "
       "iteration boundary)", 0.0, 3600.0, node="controller", live=True),
    # --- plant / simulator --------------------------------------------------
    _s("plant.a1", PAPER_A1, "identified plant a1, 1/s^2 (eq. 39)", 1.0, 1e10, node="simulator"),
    _s("plant.a2", PAPER_A2, "identified plant a2, 1/s (eq. 39)", 0.0, 1e6, node="simulator"),
    _s("plant.b", PAPER_B, "identified plant b, m/(V s^2) (eq. 39)", 1e-3, 1e6, node="simulator"),
    _s("plant.mismatch_a1", 0.08, "model uncertainty: true a1 = a1 (1 + this)", -0.9, 10.0, node="simulator"),
    _s("plant.mismatch_a2", 0.30, "model uncertainty: true a2 = a2 (1 + this)", -0.9, 10.0, node="simulator"),
    _s("plant.mismatch_b", 0.10, "model uncertainty: true b = b (1 + this)", -0.9, 10.0, node="simulator"),
    _s("plant.moving_mass", 0.1, "moving mass m in kg (forces enter as F/m, eq. 3-4)", 1e-4, 100.0,
       node="simulator"),
    _s("plant.delay_samples", 1, "computation delay of the rig: a command acts this many samples late", 0, 5,
       node="simulator"),
    _s("hf_mode.enabled", True, "unmodelled high-frequency mode in series with G (§5.2, Fig. 5)",
       node="simulator"),
    _s("hf_mode.freq_hz", 4000.0, "unmodelled mode frequency, Hz (above the 5 kHz Nyquist frequency too: the "
       "plant is discretised exactly, the mode aliases as on a rig)", 300.0, 20000.0, node="simulator"),
    _s("hf_mode.zeta", 0.05, "unmodelled mode damping ratio", 0.001, 2.0, node="simulator"),
    _s("hysteresis.enabled", True, "Bouc-Wen piezo hysteresis H(t) of eq. (3)", node="simulator"),
    _s("hysteresis.alpha", 0.27, "Bouc-Wen alpha (dimensionless, h in V)", 0.0, 5.0, node="simulator"),
    _s("hysteresis.beta", 0.5, "Bouc-Wen beta, 1/V", 0.0, 100.0, node="simulator"),
    _s("hysteresis.gamma", 0.1, "Bouc-Wen gamma, 1/V", -100.0, 100.0, node="simulator"),
    _s("cutting.enabled", True, "cutting force F_c(t) of eq. (3), periodic with the spindle", node="simulator"),
    _s("cutting.mean", 0.05, "mean cutting force, N", -100.0, 100.0, node="simulator"),
    _s("cutting.spindle_amplitudes", [0.03, 0.02, 0.01], "amplitudes of spindle harmonics 1, 2, 3... N",
       0.0, 100.0, node="simulator"),
    _s("cutting.toolpath_amplitude", 0.05, "force at the tool-path frequency (depth of cut varies), N",
       0.0, 100.0, node="simulator"),
    _s("load.force", 0.0, "constant load on the tool, N (§5.3.4 uses 1 N)", -100.0, 100.0, node="simulator"),
    _s("multi_freq.enabled", False, "periodic multi-frequency disturbance of §5.3.5", node="simulator"),
    _s("multi_freq.orders", [5.0, 30.0, 75.0], "its frequencies as spindle orders (10, 60, 150 Hz at 120 rpm)",
       0.0, 2000.0, node="simulator"),
    _s("multi_freq.amplitudes", [0.3, 0.2, 0.1], "its amplitudes, N", 0.0, 100.0, node="simulator"),
    _s("async.enabled", False, "non-synchronous disturbance (ILC cannot learn it)", node="simulator"),
    _s("async.freq_hz", 37.7, "its frequency, Hz (not a spindle harmonic)", 0.0, 5000.0, node="simulator"),
    _s("async.amplitude", 0.1, "its amplitude, N", 0.0, 100.0, node="simulator"),
    _s("async.noise", 0.02, "random force, N rms, low-pass at 200 Hz", 0.0, 100.0, node="simulator"),
    _s("sensor.quantum", 1.2e-9, "encoder resolution, m (§5.1: 1.2 nm)", 0.0, 1e-6, node="simulator"),
    _s("sensor.noise_rms", 1e-9, "encoder white noise, m rms", 0.0, 1e-6, node="simulator"),
    _s("dac.bits", 16, "DAC resolution, bits (§5.1: NI PCI-6259)", 0, 32, node="simulator"),
    _s("dac.range", 10.0, "DAC range +-V; also the saturation", 0.1, 100.0, node="simulator"),
    _s("dac.on_missing", "extrapolate", "what a free-running drive puts on the DAC at a latch that found no new "
       "command: hold (the last voltage) or extrapolate (a first-order hold: the last voltage plus its last step, "
       "for at most dac.extrapolate_max latches in a row, then held). The controller's predictor assumes the same. "
       "Offline, ILC-ASMC, iteration 8, 1 % of the samples in stalls of 6 / 15 samples: hold 101 / 512 nm, "
       "extrapolate 34 / 142 nm (README Real time)", choices=("hold", "extrapolate"), node="controller+simulator"),
    _s("dac.extrapolate_max", 10, "dac.on_missing extrapolate: latches in a row it extrapolates before it holds "
       "(a stalled controller's last slope is not continued into the clamp; over 1 ms a tangent stays nearer a "
       "tool path's content up to ~200 Hz than the held voltage)", 0, 1000, node="controller+simulator"),
    _s("dac.extrapolate_slew", 0.1, "dac.on_missing extrapolate: the largest step it continues, V per sample (the "
       "nominal command's steps: at most 0.07-0.1 V); a larger last step (a swap, a re-entry) is continued at this",
       0.0, 10.0, node="controller+simulator"),
    _s("spindle.rpm", 120.0, "spindle speed, rpm (one revolution = one ILC iteration, 0.5 s); live: a CNC "
       "speed change (0 stops the spindle)", 0.0, 10000.0, node=ALL3,
       live=True),
    _s("spindle.ripple", 0.0, "relative speed ripple amplitude (0.05 = +-5 %)", 0.0, 0.5, node="simulator"),
    _s("spindle.ripple_hz", 0.7, "speed ripple frequency, Hz", 0.0, 100.0, node="simulator"),
    # two axes on one spindle (launch/two_axes.launch.py): one drive publishes the machine's phase
    _s("spindle.publish", True, "this drive publishes the spindle phase (`spindle`); false: the phase is the "
       "machine's, published by another axis's drive: this one starts after that phase stream has begun",
       node="simulator"),
    _s("spindle.readers", 0, "spindle source: the first sample waits for this many readers of `spindle` (two axes: "
       "2 per axis); 0 = expect_subscribers + extra_subscribers", 0, 100, node="simulator"),
)

SPEC_BY_NAME: dict[str, Spec] = {s.name: s for s in SPECS}
for _spec in SPECS:
    if not set(_spec.nodes) <= set(NODES):
        raise ValueError(f"parameter table: {_spec.name} has an unknown node label {_spec.node!r}")


def roles(node: str) -> list[str]:
    """The ``Spec.node`` labels that ``node`` declares: its own, ``all`` and every shared label naming it.

    What :func:`fts_control.ros.parameters.declare_parameters` takes as ``roles``.
    """
    if node not in NODES:
        raise ValueError(f"unknown node {node!r}: expected one of {', '.join(NODES)}")
    return sorted({s.node for s in SPECS if node in s.nodes})


def node_names(node: str) -> set[str]:
    """The parameters ``node`` declares (its own and the shared ones)."""
    return {s.name for s in SPECS if node in s.nodes}


def shared_names() -> set[str]:
    """The parameters more than one node declares (listed in the module docstring)."""
    return {s.name for s in SPECS if len(s.nodes) > 1}


def defaults(names: Iterable[str] | None = None) -> dict[str, Any]:
    """The table's defaults (of ``names`` only, if given)."""
    keep = None if names is None else set(names)
    return {s.name: (list(s.default) if isinstance(s.default, list) else s.default) for s in SPECS
            if keep is None or s.name in keep}


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in tree.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, name + "."))
        else:
            out[name] = v
    return out


def validate(values: Mapping[str, Any], source: str = "parameters",
             declared: set[str] | None = None, node: str | None = None) -> dict[str, Any]:
    """Check names and ranges; return a complete, typed parameter dict.

    Without ``declared`` and ``node``: every parameter of the table (the offline
    experiment, which runs every node in one loop).  ``node``: that node's own and shared
    parameters only (:func:`node_names`); values of other nodes' parameters in ``values``
    (a scenario file holds them all) are left out unchecked: they are not this node's.
    ``declared``: the names a node has (the ROS bridge passes what it declared); the result
    holds those only, and the rules between parameters apply only among them.
    """
    names: set[str] | None = None
    if node is not None:
        names = node_names(node)
    if declared is not None:
        names = set(declared) if names is None else names & set(declared)
    out = defaults(names)
    for name, value in values.items():
        spec = SPEC_BY_NAME.get(name)
        if spec is None:
            raise ParameterError(f"{source}: unknown parameter '{name}'")
        if names is not None and name not in names:
            continue
        try:
            out[name] = spec.check(value)
        except ParameterError as exc:
            raise ParameterError(f"{source}: {exc}") from None
    try:
        check_consistency(out, names)
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from None
    return out


def check_consistency(p: Mapping[str, Any], declared: set[str] | None = None) -> None:
    """Rules that tie parameters together, among those present in ``p`` (and ``declared``, if given)."""

    def has(*names: str) -> bool:
        return all(n in p and (declared is None or n in declared) for n in names)
    if has("u_min", "u_max") and p["u_min"] >= p["u_max"]:
        raise ParameterError(f"parameter 'u_min' ({p['u_min']}) must be below 'u_max' ({p['u_max']})")
    harmonics = ("reference.harmonic_orders", "reference.harmonic_amplitudes", "reference.harmonic_phases")
    if has(*harmonics) and len({len(p[n]) for n in harmonics}) != 1:
        raise ParameterError("parameters 'reference.harmonic_orders', 'reference.harmonic_amplitudes' and "
                             "'reference.harmonic_phases' must have the same length")
    if has("safety.safe_voltage", "u_min", "u_max") and not p["u_min"] <= p["safety.safe_voltage"] <= p["u_max"]:
        raise ParameterError(f"parameter 'safety.safe_voltage' ({p['safety.safe_voltage']}) must lie in "
                             f"[u_min, u_max] = [{p['u_min']}, {p['u_max']}]")
    if has("safety.watchdog_timeout", "sample_time") and p["safety.watchdog_timeout"] < p["sample_time"]:
        raise ParameterError(f"parameter 'safety.watchdog_timeout' ({p['safety.watchdog_timeout']}) must be at "
                             f"least one sample_time ({p['sample_time']})")
    if has("safety.stamp_window", "sample_time") and p["safety.stamp_window"] < p["sample_time"]:
        raise ParameterError(f"parameter 'safety.stamp_window' ({p['safety.stamp_window']}) must be at least one "
                             f"sample_time ({p['sample_time']}): the next sample is that far ahead")
    if has("safety.stamp_window", "safety.watchdog_timeout") and \
            p["safety.stamp_window"] > p["safety.watchdog_timeout"] * (1 + 1e-9):
        raise ParameterError(f"parameter 'safety.stamp_window' ({p['safety.stamp_window']}) must not exceed "
                             f"'safety.watchdog_timeout' ({p['safety.watchdog_timeout']}): one sample stamped "
                             "between the two would be accepted and latch 'missing samples'")
    if has("multi_freq.orders", "multi_freq.amplitudes") and \
            len(p["multi_freq.orders"]) != len(p["multi_freq.amplitudes"]):
        raise ParameterError("parameters 'multi_freq.orders' and 'multi_freq.amplitudes' must have the "
                             "same length")


_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _numbers(value: Any) -> Any:
    """YAML 1.1 reads 4.0e5 (no exponent sign) as a string; ROS 2's parameter parser reads a double."""
    if isinstance(value, str) and _NUMBER.match(value.strip()):
        return float(value)
    if isinstance(value, list):
        return [_numbers(v) for v in value]
    return value


def read_yaml(path: str | os.PathLike) -> dict[str, Any]:
    """Flat dotted parameters from a ROS 2 parameter file (or a plain nested map)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ParameterError(f"cannot read parameter file {path}: {exc.strerror}") from None
    try:
        tree = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ParameterError(f"malformed YAML in {path}: {exc}") from None
    if tree is None:
        return {}
    if not isinstance(tree, Mapping):
        raise ParameterError(f"{path}: expected a map at the top level")
    merged: dict[str, Any] = {}
    ros_style = any(isinstance(v, Mapping) and "ros__parameters" in v for v in tree.values())
    if ros_style:
        for node, body in tree.items():
            if not isinstance(body, Mapping) or not isinstance(body.get("ros__parameters"), Mapping):
                raise ParameterError(f"{path}: section '{node}' has no 'ros__parameters' map")
            merged.update(flatten(body["ros__parameters"]))
    else:
        merged = flatten(tree)
    return {k: _numbers(v) for k, v in merged.items()}


def config_dir() -> Path:
    """config/ of the source tree, or share/fts_control/config of an install."""
    env = os.environ.get("FTS_CONFIG_DIR")
    candidates = [Path(env)] if env else []
    candidates.append(Path(__file__).resolve().parents[2] / "config")
    try:  # an ament install (colcon build or ros2 run); imported here: only then is it there
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory("fts_control")) / "config")
    except (ImportError, LookupError, OSError):  # no ament, package unknown to it, AMENT_PREFIX_PATH unset
        pass
    import sys
    candidates.append(Path(sys.prefix) / "share" / "fts_control" / "config")
    for c in candidates:
        if (c / "scenarios").is_dir():
            return c
    raise ParameterError("cannot find the fts_control config directory (set FTS_CONFIG_DIR)")


def scenario_path(name: str) -> Path:
    p = Path(name)
    if p.suffix in (".yaml", ".yml") and p.exists():
        return p
    path = config_dir() / "scenarios" / f"{name}.yaml"
    if not path.exists():
        known = sorted(x.stem for x in (config_dir() / "scenarios").glob("*.yaml"))
        raise ParameterError(f"unknown scenario '{name}': known are {', '.join(known)}")
    return path


def profile_path(name: str) -> Path:
    path = config_dir() / "profiles" / f"{name}.yaml"
    if not path.exists():
        known = sorted(x.stem for x in (config_dir() / "profiles").glob("*.yaml"))
        raise ParameterError(f"unknown profile '{name}': known are tuned, {', '.join(known)}")
    return path


def load(scenario: str = "nominal", profile: str = "tuned", files: Iterable[str] = (),
         overrides: Mapping[str, Any] | None = None, node: str | None = None) -> dict[str, Any]:
    """Defaults, then the scenario file, then a profile, then extra files, then overrides.

    ``node``: only what that node sees (see :func:`validate`); default: every node's parameters.
    """
    values: dict[str, Any] = {}
    spath = scenario_path(scenario)
    values.update(read_yaml(spath))
    values.setdefault("scenario", Path(scenario).stem)
    sources = [str(spath)]
    if profile != "tuned":
        ppath = profile_path(profile)
        values.update(read_yaml(ppath))
        sources.append(str(ppath))
    for f in files:
        values.update(read_yaml(f))
        sources.append(str(f))
    if overrides:
        values.update(overrides)
    return validate(values, source=" + ".join(sources), node=node)
