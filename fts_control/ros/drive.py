"""The drive seam: what an FTS drive node provides to a controller composed with it (issue 12).

The simulator node is one implementation of the FTS drive; a machine's drive node (an FPGA
or EtherCAT encoder/DAC interface) is another.  A drive owns the **sample clock**: it latches
the tool encoder (and the spindle angle) every ``sample_time`` of host time, whether or not the
controller has answered, and at each latch it puts the newest command that came since the last latch
on the DAC.  When none came (the answer is missing: counted) it does what ``dac.on_missing`` says, and
the controller's predictor assumes the same rule (:class:`fts_control.core.dac_fallback.DacFallback`, the
parameters are shared): ``hold`` the last voltage, or ``extrapolate`` (default), a first-order hold that
continues the last step (bounded by ``dac.extrapolate_slew``) for up to ``dac.extrapolate_max`` latches,
then holds.  A rig's drive that can only hold runs with ``dac.on_missing: hold``.  What it exchanges with
the controller is exactly the topic contract of :mod:`fts_control.ros.topics`, in the same bytes:

==================  ==========================================================================
``encoder``         the encoder JointState (:class:`fts_control.ros.wire.JointStateWire`, joints
                    ``fts_z`` and, simulated only, ``fts_z_true``), stamp = the sample's time;
                    optional ``effort[0]`` = the voltage the DAC put out over the interval
                    *before* this sample (k-1 to k), a held or late command included
``spindle``         the spindle JointState (theta, omega at that stamp), every ``spindle_divider``
                    samples, *before* the encoder sample of the same stamp
``command``         the controller's answer, stamp = the sample it answers, effort = volts
==================  ==========================================================================

Composed in one process for 10 kHz (:class:`fts_control.ros.realtime.RealtimeCell`), the drive
hands samples to the controller by a function call and the controller hands its command back
the same way, in the loop's one hot thread; the drive still publishes ``encoder`` and
``spindle`` and the controller ``command`` on their topics (after the hand-over), so ``ros2
topic echo``, ``ros2 bag record`` and a supervisor in another process see the same stream.

**The applied voltage** (optional for a rig's drive, the simulator reports it): the drive knows what
its DAC really put out (the command that was there at the latch, or the previous one held), and says so
with the next sample, ``effort`` of ``encoder`` (one value per joint, the same value; ``effort[0]`` is
read).  Open-loop identification through the topics (:mod:`fts_control.ros.identify_node`) then
accounts for late and held commands instead of refusing a free-running measurement that had them; a
drive without ``effort`` is measured as commanded and refused when it counted late or missing
commands.  Every other reader takes ``position`` only (the controller, the supervisor, recorders).

A drive implements :class:`Drive`.  Its node keeps ``/diagnostics`` (late and missing commands
counted at the DAC), ``~/stop`` and its parameters on the ordinary executor.  The hot part:

* :meth:`Drive.next_latch` - host ``time.monotonic()`` of the next latch (the loop waits for it);
* :meth:`Drive.service` - at or after a latch: apply the command (or hold the last one), latch
  the sample(s) whose time has come and deliver each to the sinks (:meth:`Drive.connect`);
* the sinks: ``on_spindle(theta, omega, t_ns)`` and ``on_sample(t_ns, values)`` of the controller (and of a
  composed supervisor, called after the controller's answer), and the ``latched_at`` time of the sample; by call
  the numbers go, not the topic's bytes or messages (packing and unpacking them cost the loop ~10 us a sample,
  2026-12-23; a phase message read back by two readers ~10 us more every 50th sample, 2026-12-24); the topics
  get the bytes while they have a reader;
* :meth:`Drive.on_command` - the controller's command, ``(t_ns, u)`` (the ``command`` topic's numbers).

:class:`SimulatedDrive` is the simulator node behind this seam (``test/system/test_realtime_cell.py``
runs the composed cell through it and checks that an outside reader still gets both streams).
"""
from __future__ import annotations

import time
from typing import Callable, Protocol


class Drive(Protocol):
    """The hot interface of an FTS drive composed with the controller (see the module)."""

    #: host seconds between two latches (sample_time / rate_factor for a slowed simulator)
    period: float

    def connect(self, on_spindle: list[Callable], on_encoder: Callable[[int, tuple], None],
                after: list[Callable[[int, tuple], None]], set_latched: Callable[[float], None]) -> None:
        """Deliver every latched sample: ``set_latched(t)`` (host time of the latch), the spindle phase
        ``(theta rad, omega rad/s, stamp ns)`` to each of ``on_spindle`` when one is due (the ``spindle`` message's
        numbers), the encoder sample ``(stamp ns, values)`` to ``on_encoder``
        (the controller's ``on_sample``: its command comes back through :meth:`on_command` within the call),
        then to each of ``after``.  ``values`` are the ``encoder`` message's numbers (position, then effort)."""

    def start(self) -> None:
        """Start the sample clock: the first sample is latched now."""

    def next_latch(self) -> float | None:
        """Host time (``time.monotonic()``) of the next latch; None once the drive has stopped."""

    def service(self, now: float) -> None:
        """Latch and deliver every sample whose time has come by ``now`` (the command on the DAC first)."""

    def on_command(self, t_ns: int, u: float) -> None:
        """The controller's command: ``u`` volts for the sample stamped ``t_ns`` (the ``command`` topic's numbers)."""

    @property
    def done(self) -> bool:
        """The drive has stopped (its ``~/stop``, ``max_samples``)."""


class SimulatedDrive:
    """:class:`fts_control.ros.simulator_node.SimulatorNode` (free-running) behind the :class:`Drive` seam."""

    def __init__(self, sim) -> None:
        if sim.lockstep:
            raise ValueError("SimulatedDrive: the real-time loop paces a free-running simulator "
                             "(mode free_running); lockstep has no sample clock")
        self.sim = sim
        self.period = float(sim.p["sample_time"]) / float(sim.p["rate_factor"])

    def connect(self, on_spindle, on_encoder, after, set_latched) -> None:
        self.sim.connect_local(on_spindle, on_encoder, after, set_latched)

    def start(self) -> None:
        self.sim.start()

    def preroll(self, n: int) -> int:
        """Serve the next ``n`` samples as fast as the controller answers (each latched when the last command is on
        the DAC); returns how many were served.  :meth:`resume` then starts the sample clock from there.

        Simulator only: the plant's time is its sample count, so pacing the first samples by the answer changes no
        number.  It lets the hot path's first calls (cold code and caches: 100-400 us each here, against ~50 us
        warm) pass before the deadline counts; without it the first ~30 latches find no command and the loop,
        kicked at its start, latched a following-error fault in iteration 1 (2026-12-23).  A rig's drive starts its
        clock at once; its controller is warm from holding the tool before the cut."""
        sim = self.sim
        served = 0
        while served < n and not sim.stopped:
            now = time.monotonic()
            sim._t0 = now - (sim.plant.k + 1) * self.period        # the next latch is due now
            sim.tick(now)
            served += 1
        return served

    def resume(self) -> None:
        """The sample clock runs from now: the next latch one period ahead (after :meth:`preroll`, a pause)."""
        sim = self.sim
        sim._t0 = time.monotonic() - sim.plant.k * self.period

    def next_latch(self) -> float | None:
        sim = self.sim
        if not sim.started or sim.stopped:
            return None
        return sim._t0 + (sim.plant.k + 1) * self.period

    def service(self, now: float) -> None:
        self.sim.tick(now)

    def on_command(self, t_ns: int, u: float) -> None:
        self.sim.on_command_value(t_ns, u)

    @property
    def done(self) -> bool:
        return self.sim.done
