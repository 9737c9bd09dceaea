"""The behind guard: lower feedback gains while a free-running drive's samples go by unanswered (issue 12).

Why.  A free-running drive latches every sample whether or not the controller answered.  When the
controller falls behind (the host stalled it, a CPU hog took the core), the drive hands it only its
newest sample: the controller sees a gap, the commands it does send come a latch late, and the loop it
closes runs at half the rate or less with one to three samples more delay than its predictor
compensates.  Under the defaults that sampled loop is unstable (two samples of delay where one is
predicted: spectral radius 1.020-1.046 a sample, core/oscillation.py), and after a stall the law
re-enters from an error of microns.  Traced in the composed real-time loop on a quiet host
(2026-12-24): a 2.6 ms stall, then the controller saw every second sample for 3 ms; 26 samples after
the re-entry the following error passed 25 um and the cell faulted.  The offline replay of the drive's
latches (test/unit/test_behind.py) gave the same: a 2.6 ms stall followed by 80 services of 120-250 us,
or 400 services of 190 us without a stall, faulted with the full gains; with them at x0.5 none did,
and the next iteration is back at its figure.  (Fifth session: the stall cases' faults were the
following-error alarm judging the re-entry's limited samples against the path, since mended in the
controller; with the full gains they no longer fault, but their revolution is off by 1.9-3.0 um rms
against 0.8-1.2 with the guard, and the sustained case still ends in a limit cycle without it.)

What it counts.  The sample slots the controller did not answer in time within the last
``timing.behind_window`` samples: a gap's missed samples (the input guard measures them from the stamps)
and each command that left after the drive's next latch (the controller's own late mark).  A gap counts only
when none of its samples reached the controller (the drive went on without it, or they were lost): samples the
input guard rejected are held, not late, and a peer's burst of garbage must not lower the gains (the fault
campaign's bad-input case had 5 episodes before this rule).  When they reach
``timing.behind_missed`` the controller is *behind*: the feedback gains go to
``timing.behind_gain_scale`` times their value (the oscillation guard's shape: lambda1, k_n, eta,
eta_max by s, lambda2 by s^2; the PID's gains by s), with a bumpless re-entry.  After
``timing.behind_hold`` samples seen in a row without a gap the gains come back (eta_hat as it was when
the episode began), again through a re-entry.  The samples of an episode are not the law's: they are
not recorded for learning and count against ``ilc.max_bad_fraction`` (an episode of ``timing.behind_hold``
samples is more than its 2 %: that iteration is not learned from).  The re-entries themselves do not
mark the iteration: that count decides.  A single burst is not an episode: at every burst of three late
commands the gains switched, offline, gave e_rms 150-540 nm against 3-14 (the learned signal is the
full-gain loop's).  Consecutive late commands are: a command a latch late every sample is two samples
of delay, and one such run after an index (2026-12-24, 10 in a row, then gaps of 1-3) ended in a
following-error fault while gaps alone were still below the threshold.

Pure (no rclpy): the controller calls :meth:`BehindGuard.gap` for every gap and :meth:`BehindGuard.seen`
for every sample it steps; each returns the transition, if any.
"""
from __future__ import annotations

from collections import deque

from .config import BehindConfig

ENTER = "enter"
EXIT = "exit"


class BehindGuard:
    """Counts the sample slots not answered in time over a sliding window of samples; says when the gains must
    come down (behind, and the error large) and when they may go back up (caught up)."""

    def __init__(self, limits: BehindConfig) -> None:
        """``limits``: the ``timing.behind_*`` parameters (validated in the table: core/params.py)."""
        self.limits = limits
        self.k = 0                     # samples stepped (the window's clock)
        self._gaps: deque[tuple[int, int]] = deque()   # (k at the gap, slots missed)
        self.missed = 0                # slots not answered in time within the window
        # timing.behind_gain_scale 1: the guard is off (never behind)
        self._threshold = limits.missed if limits.gain_scale < 1.0 else 1 << 62
        self.lowered = False           # the gains are down (an episode runs)
        self._clean = 0                # samples seen in a row without a gap or a late command, while lowered
        self.episodes = 0              # episodes: times the gains came down
        self.samples_lowered = 0       # samples stepped at the lowered gains

    def reset(self) -> None:
        """Forget the window (a restart); an episode in progress ends with the caller's own restore."""
        self._gaps.clear()
        self.missed = 0
        self.lowered = False
        self._clean = 0

    def _expire(self) -> None:
        w = self.limits.window
        gaps = self._gaps
        while gaps and self.k - gaps[0][0] >= w:
            self.missed -= gaps.popleft()[1]

    def gap(self, missed: int) -> None:
        """``missed`` sample slots went by unseen before the sample about to be stepped."""
        if missed <= 0:
            return
        self._gaps.append((self.k, missed))
        self.missed += missed
        self._expire()
        self._clean = 0

    def late(self) -> None:
        """The command of the sample just stepped left after the drive's next latch: one slot not answered in
        time (the drive put out ``dac.on_missing`` there)."""
        self.gap(1)

    @property
    def behind(self) -> bool:
        """At least ``timing.behind_missed`` slots of the window not answered in time."""
        return self.missed >= self._threshold

    def seen(self, e_abs: float) -> str | None:
        """One sample stepped, with its following error ``e_abs`` (m): ENTER when the controller is behind and
        the error is at ``timing.behind_error`` or more; EXIT when, lowered, it has seen ``timing.behind_hold``
        samples in a row on time."""
        self.k += 1
        if self._gaps:
            self._expire()
        if not self.lowered:
            if self.missed >= self._threshold and e_abs >= self.limits.error:
                self.lowered = True
                self.episodes += 1
                return ENTER
            return None
        self.samples_lowered += 1
        self._clean += 1
        if self._clean >= self.limits.hold:
            self.lowered = False
            return EXIT
        return None
