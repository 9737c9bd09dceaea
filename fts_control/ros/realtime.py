"""The real-time loop of the composed cell (issue 12): a controller composed with its drive at 10 kHz.

    python -m fts_control.cell --mode free_running            # composed: this loop (--no-realtime: the old one)
    python -m fts_control.bench_realtime [--hog]              # beside the lockstep cell, last line JSON

One **hot thread** does only the per-sample path, paced by the drive's sample clock
(:class:`fts_control.ros.drive.Drive`; here :class:`~fts_control.ros.drive.SimulatedDrive`):

1. wait for the next latch: ``time.sleep`` until ``realtime.spin_time`` before it, then spin
   on ``time.monotonic()`` (a bare sleep overshoots by 50-100 us here);
2. the drive latches the sample (the command it holds goes on the DAC first; a missing one is
   held and counted) and hands it to the controller by a call, the controller's command back
   to the drive by a call (:meth:`SimulatorNode.connect_local`, ``ControllerNode.command_sink``):
   the deadline's part ends there;
3. then the topics are published (``encoder``, ``spindle``, ``command``, ``controller_state``,
   ``clock``, each while it has a reader) and the composed supervisor takes the sample (its per-sample
   sums only; on the slow thread instead, in batches, it cost the loop more than it saved: the slow
   thread then held the GIL at the hot thread's wake-ups, latency p50 31 -> 47-53 us, 2026-12-23).

**Measured** (``python -m fts_control.bench_realtime``; README "Real time"): through DDS, even in
one process, one publish to a subscribed reader and its take cost the loop several times the
control step, so the co-located readers of the per-sample topics (the controller's ``encoder``
and ``spindle``, the supervisor's, the simulator's ``command``) are removed once the cell has
started and the samples go by call; the topics keep their publishers and every outside reader
(``ros2 topic echo``, ``ros2 bag record``, a supervisor in another process) gets every message,
published right after the command reached the drive: the same bytes, stamps and order as before.

Everything slow runs on **one slow thread**: the executor (parameters, services, lifecycle,
``/diagnostics`` timers, ``iteration_boundary``, tool paths) and the jobs the hot path hands over:
the ILC update (taken at the index by :meth:`IlcMemory.take_trace`, computed by
:meth:`IlcMemory.compute`, swapped in at the first sample after it is ready; the samples before
the swap play the previous signal and are not recorded), the timing summary of an iteration and
the controller's ``/diagnostics`` at the index, the supervisor's end of an iteration (metrics,
table, announcement), and a young-generation garbage collection; they are submitted once the service that
handed them over is done (:class:`AfterService`), not in front of its command.  Callbacks that change state
(services, parameter sets, subscriptions) run under the cell lock, which the hot thread holds for
each sample; timers and guard conditions (read-only diagnostics, the jobs) run without it.

On the OS side (each refused with a log line, the loop runs anyway): the hot thread ``SCHED_FIFO``
at ``realtime.priority`` (the slow thread ``SCHED_FIFO`` 10 below it: a slow thread preempted by
other processes while it holds the GIL would stall the hot one), CPU affinity ``realtime.cpu`` (the
slow thread on the same CPU, below the hot one: :func:`hot_cpu`), ``mlockall``; the garbage collector is
frozen after start-up and
disabled in the loop; ``sys.setswitchinterval`` is lowered (:data:`SWITCH_INTERVAL`), and lower still while the hot
thread sleeps (:data:`WAKE_SWITCH_INTERVAL`), so that it gets the GIL back within that of its wake-up.
"""
from __future__ import annotations

import ctypes
import gc
import os
import sys
import threading
import time
from array import array
from collections import deque
from typing import Any, Callable

import rclpy
from rclpy.executors import ConditionReachedException, ExternalShutdownException, ShutdownException, TimeoutException
from rclpy.guard_condition import GuardCondition
from rclpy.timer import Timer

from ..core.config import RealtimeConfig
from .drive import SimulatedDrive
from .lean_executor import give_back, take_over
from .realtime_timing import percentiles_of, summarize

#: GIL switch interval in the loop, s: the longest the hot thread waits for the slow thread to let go
SWITCH_INTERVAL = 5e-5
#: GIL switch interval while the hot thread sleeps, s: how long it waits at its wake-up for the slow thread, in
#: Python then, before asking it to let go of the GIL (CPython's take_gil waits one interval, then sets the drop
#: request).  With the run's SWITCH_INTERVAL, each wake-up into the slow thread's work was ~50 us late.  Only the hot
#: thread ever waits then: the slow thread runs alone while it sleeps (the interval matters only to a waiter).
#: Measured 2026-12-24 (two SCHED_FIFO threads on one CPU, a 100 us cycle): the waker's lateness p50 37 us at 50 us,
#: 7.4 at 20, 2.9 at 10; at 5 us and below the waker starved the holder (its timed wait ends before the holder has
#: run to let go, over and over): a livelock.  20 us keeps four times that away
WAKE_SWITCH_INTERVAL = 2e-5
#: the slow thread's executor wait, s (a job wakes it at once through a guard condition; each wait costs
#: ~0.3 ms of Python that competes for the GIL, so it is not shorter)
SLOW_WAIT = 0.1
MCL_CURRENT, MCL_FUTURE = 1, 2
DEBUG: list | None = [] if os.environ.get("FTS_RT_DEBUG") else None   # (kind, what, t, dt): FTS_RT_DEBUG=1
#: the controller's drain of ``iteration_boundary`` / ``active_tool_path`` in the loop (the composed supervisor's
#: announcements are drained as they are made; this serves other publishers: a CNC's tool path), s
FROM_NODE_PERIOD = 0.25
#: the pre-roll serves at most this many samples more while the slow thread is still busy (~3 s)
PREROLL_MORE = 10000
#: how often the slow thread looks whether a gated per-sample topic has readers, s
GATE_PERIOD = 0.1
#: service calls whose duration is logged (the per-sample cost of the hot path), from the start
WORK_LOG = 200000


def os_setup(cfg: RealtimeConfig, log: Callable[[str], None], priority: int | None = None,
             cpus: set[int] | None = None, mlock: bool | None = None) -> dict[str, Any]:
    """Scheduling of the calling thread: CPU affinity, SCHED_FIFO, mlockall; what was applied (refusals logged)."""
    got: dict[str, Any] = {"cpu": None, "fifo": 0, "mlock": False}
    prio = cfg.priority if priority is None else priority
    if cpus is None and cfg.cpu >= 0:
        cpus = {cfg.cpu}
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
            got["cpu"] = sorted(cpus)
        except (OSError, ValueError, AttributeError) as exc:
            log(f"realtime: CPU affinity {sorted(cpus)} refused ({exc}): the thread is not pinned")
    if prio > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            got["fifo"] = prio
            share = rt_throttle()
            if share is not None and priority is None:          # (the hot thread's setup)
                log(f"realtime: the kernel runs SCHED_FIFO threads at most {share:.0%} of each second "
                    f"(kernel.sched_rt_runtime_us): the hot loop's spin is cut to stay below it (a dedicated "
                    f"core: sysctl kernel.sched_rt_runtime_us=-1)")
        except (OSError, AttributeError) as exc:
            log(f"realtime: SCHED_FIFO priority {prio} refused ({exc}; needs CAP_SYS_NICE or an rtprio limit): "
                "ordinary scheduling, expect late samples under load")
    if cfg.mlock if mlock is None else mlock:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                err = ctypes.get_errno()
                log(f"realtime: mlockall refused ({os.strerror(err)}; needs CAP_IPC_LOCK or a memlock limit): "
                    "pages may fault on the hot path")
            else:
                got["mlock"] = True
        except (OSError, AttributeError) as exc:
            log(f"realtime: mlockall unavailable ({exc})")
    return got


RT_SYSCTL = ("/proc/sys/kernel/sched_rt_runtime_us", "/proc/sys/kernel/sched_rt_period_us")


def rt_throttle() -> float | None:
    """The share of each period the kernel lets SCHED_FIFO threads run (``kernel.sched_rt_runtime_us`` /
    ``sched_rt_period_us``: 0.95 by default); None: no throttling (-1) or not readable."""
    try:
        runtime, period = (int(open(f).read()) for f in RT_SYSCTL)
    except (OSError, ValueError):
        return None
    return None if runtime < 0 or period <= 0 else runtime / period


class DutyGovernor:
    """Keeps the hot thread's CPU share under the kernel's RT throttle by shortening its spin.

    Measured here (kernel.sched_rt_runtime_us 950000): a SCHED_FIFO thread busy more than 95 % of each
    second is stopped for 48-54 ms once a second (500 samples missed at 10 kHz); at 70 % it never is.
    The hot loop sleeps until ``spin`` before each latch and spins the rest; with ~55 us of work a
    sample, a 40 us spin is 95 %.  Every ``window`` s the governor compares the thread's CPU time with
    the wall time: above ``budget`` it halves the spin (a sample may then wake a few tens of us late:
    a late command, marked, not a 50 ms blackout); below ``budget`` - 0.05 it restores it gradually.
    ``budget`` None (no throttle): the spin is left alone.

    ``yield_slow`` (the slow thread's :meth:`SlowThread.set_fifo`): the spin is not all.  The slow thread, FIFO
    beside the hot one, fills every microsecond the hot one leaves while it has work, so a long job (the
    supervisor's end of an iteration, the first update: 20-170 ms of wall time) kept both at 98-100 % of the CPU
    with the spin cut to 0, and the kernel stopped both for 45 ms (traced 2026-12-24: 0.66 s at a duty of
    0.98-1.0 before the stop).  Over budget with the spin already cut below a tenth, the slow thread leaves
    SCHED_FIFO (``yield_slow(False)``: its time then no longer counts against the throttle, and ``cpu_clock``
    must count only what does); below ``budget`` - 0.05 it comes back (``yield_slow(True)``).
    """

    __slots__ = ("spin_max", "spin", "budget", "window", "_t", "_cpu", "_clock", "_cpu_clock", "cuts",
                 "_yield_slow", "slow_fifo", "slow_yields")

    def __init__(self, spin: float, budget: float | None, window: float = 0.1,
                 clock: Callable[[], float] = time.monotonic,
                 cpu_clock: Callable[[], float] = time.thread_time,
                 yield_slow: Callable[[bool], bool] | None = None) -> None:
        self.spin_max = self.spin = float(spin)
        self.budget, self.window = budget, float(window)
        self._clock, self._cpu_clock = clock, cpu_clock
        self._t, self._cpu = clock(), cpu_clock()
        self.cuts = 0
        self._yield_slow = yield_slow
        self.slow_fifo = True            # the slow thread is SCHED_FIFO (its time counts: see cpu_clock)
        self.slow_yields = 0             # windows in which the slow thread was taken off SCHED_FIFO

    def update(self) -> float:
        """The spin to use now (call once a sample; looks at the clocks once a window)."""
        if self.budget is None:
            return self.spin
        t = self._clock()
        dt = t - self._t
        if dt < self.window:
            return self.spin
        cpu = self._cpu_clock()
        duty = (cpu - self._cpu) / dt
        self._t, self._cpu = t, cpu
        if duty > self.budget:
            if self.spin < 0.1 * self.spin_max and self.slow_fifo and self._yield_slow is not None:
                if self._yield_slow(False):
                    self.slow_fifo = False
                    self.slow_yields += 1
            self.spin *= 0.5
            self.cuts += 1
        elif duty < self.budget - 0.05:
            if not self.slow_fifo and self._yield_slow is not None and self._yield_slow(True):
                self.slow_fifo = True
            elif self.spin < self.spin_max:
                self.spin = min(self.spin_max, self.spin + 0.1 * self.spin_max)
        return self.spin


def trust_drive_stamps(safe) -> None:
    """The drive is in this process: its stamps are its own sample clock's, never a stranger's, and its clock goes on
    whether this controller answered or not.  So:

    * the input guard takes a jump ahead up to the watchdog's timeout (``safety.watchdog_timeout``) instead of
      ``safety.stamp_window``: a jump ahead is always this controller's own lateness (the drive hands it the newest
      sample), and the gap is then coasted through or re-entered at once (``safety.short_gap``).  Judged as a jump,
      it was held for ``safety.stamp_follow`` more samples: traced 2026-12-24 (composed, a CPU hog), a 2.1 ms stall
      became 3.6 ms of held output while the lightly damped plant (247 Hz, zeta 0.023) swung 11 um;
    * a gap no command answered re-enters from what the drive put out at those latches (``dac.on_missing``), not
      from the held output (``SafeController.drive_latches``, :meth:`Controller.reenter`).

    The topics' readers elsewhere keep their own guards."""
    if safe is not None:
        safe.guard.set_window(safe.watchdog.timeout_s)
        safe.drive_latches = True


def hot_cpu(cfg: RealtimeConfig) -> set[int] | None:
    """The CPU of the hot thread and of the slow thread beside it (``realtime.cpu``; -1: the last the process may
    use, -2: none).

    Both threads on one CPU, the slow one at a lower SCHED_FIFO priority: it runs only while the hot thread
    sleeps, so it can never ask the running hot thread for the GIL; the hot thread waits for the GIL at most
    once a sample, at its wake-up, inside its spin.  On two CPUs the threads run at once and trade the GIL every
    switch interval while the slow thread has work.  Measured (composed, rate 1.0, quiet, 2026-12-23): samples
    missing their latch 33-39 % with the slow thread elsewhere or floating, 5-13 % beside the hot thread.
    """
    if cfg.cpu >= 0:
        return {cfg.cpu}
    if cfg.cpu == -2:
        return None
    try:
        return {max(os.sched_getaffinity(0))}
    except (OSError, AttributeError, ValueError):
        return None


def ordinary_scheduling() -> None:
    """Back to SCHED_OTHER for the calling thread (after the loop)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


def wait_until(deadline: float, spin: float, clock: Callable[[], float] = time.monotonic,
               wake_switch: float | None = None, run_switch: float = SWITCH_INTERVAL) -> None:
    """Sleep until ``spin`` before ``deadline``, then spin on the clock until it has come.

    ``wake_switch``: the GIL switch interval while asleep, ``run_switch`` once awake.  The waker
    asks the GIL's holder to let go only after one switch interval: woken with the slow thread in Python, the hot
    thread waited ~50 us for it at every wake-up (see :data:`WAKE_SWITCH_INTERVAL`)."""
    rest = deadline - clock() - spin
    if rest > 0.0:
        if wake_switch is None:
            time.sleep(rest)
        else:
            sys.setswitchinterval(wake_switch)
            time.sleep(rest)
            sys.setswitchinterval(run_switch)
    while clock() < deadline:
        pass


class _NoTake:
    """A subscription handle replaced by direct delivery: there is never a message to take."""

    @staticmethod
    def take_message(*_a):
        return None


class DirectSubscription:
    """Stands for a removed co-located subscription in :class:`SpindleInput` (its messages come by call)."""

    handle = _NoTake()
    msg_type = None
    raw = False

    @staticmethod
    def get_publisher_count() -> int:
        return 1                          # the drive, in this process


class AfterCommand:
    """The composed supervisor's two sinks, both served after the controller's command: the phase that came with
    a sample is kept (:meth:`phase`) and given to the supervisor just before that sample (:meth:`sample`).

    The supervisor sees the same phase, then the same sample, as before; only the controller's phase update stays
    in front of the command.  Both trackers' updates in front of it made every 50th sample (the phase period)
    ~50 us longer, ~100 us in all: a late command each time, 2 % of the samples (2026-12-24).
    """

    __slots__ = ("_pending", "_on_phase", "_on_sample")

    def __init__(self, on_phase: Callable[[float, float, int], Any], on_sample: Callable[[int, tuple], Any]) -> None:
        self._pending: tuple[float, float, int] | None = None
        self._on_phase, self._on_sample = on_phase, on_sample

    def phase(self, theta: float, omega: float, t_ns: int) -> None:
        self._pending = (theta, omega, t_ns)

    def sample(self, t_ns: int, values: tuple) -> None:
        p = self._pending
        if p is not None:
            self._pending = None
            self._on_phase(*p)
        self._on_sample(t_ns, values)


class AfterService:
    """The jobs the hot path hands over within a service, submitted to the slow thread once the service is over.

    A submit triggers the slow thread's guard condition (an rcl call and a futex wake-up) and the index sample
    hands over three or four jobs (the ILC update, the timing summary, the supervisor's end of the iteration):
    in front of that sample's command they made its service ~200 us long, a latch or two missed every revolution
    (2026-12-24).  Held here, they go at once after the service, with one wake-up."""

    __slots__ = ("_jobs", "_submit_all")

    def __init__(self, submit_all: Callable[[list], None]) -> None:
        self._jobs: list[Callable[[], None]] = []
        self._submit_all = submit_all

    def __call__(self, fn: Callable[[], None]) -> None:
        self._jobs.append(fn)

    def flush(self) -> None:
        if self._jobs:
            jobs, self._jobs = self._jobs, []
            self._submit_all(jobs)


class GatedPublisher:
    """A per-sample publisher that publishes only while the topic has a reader (the slow thread looks every
    :data:`GATE_PERIOD`): a publish to no reader still costs the hot path ~10 us here.  An outside reader that
    subscribes (``ros2 topic echo``, ``ros2 bag record``) gets the stream from the next look on."""

    __slots__ = ("pub", "open")

    def __init__(self, pub) -> None:
        self.pub = pub
        self.open = True

    def publish(self, msg) -> None:
        if self.open:
            self.pub.publish(msg)

    def refresh(self) -> None:
        self.open = self.pub.get_subscription_count() > 0

    def __getattr__(self, name: str):
        return getattr(self.pub, name)


class SlowThread(threading.Thread):
    """The executor and the hot path's jobs, off the hot thread (see the module)."""

    def __init__(self, executor, lock: threading.Lock, errors, wake_node, priority: int = 0,
                 cpus: set[int] | None = None, log: Callable[[str], None] = print) -> None:
        super().__init__(name="fts_slow", daemon=True)
        self.executor, self.lock, self.errors = executor, lock, errors
        self.priority, self.cpus, self.log = priority, cpus, log
        self._jobs: deque = deque()
        self._stop_flag = False
        self._wake = wake_node.create_guard_condition(lambda: None)
        self.gates: list[GatedPublisher] = []
        self._gate_t = 0.0
        self.jobs_run = 0
        self.job_max_s = 0.0
        self.job_max_name = ""
        self.applied: dict[str, Any] = {}
        #: set after the first executor pass (the loop starts the drive then: that pass's Python is not on a sample)
        self.settled = threading.Event()
        self.in_wait = False                 # inside the executor's wait (idle() looks)
        self.fifo_now = True                 # (set_fifo: whether its time counts against the RT throttle)

    def submit(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on this thread soon (from the hot thread: an append and a trigger)."""
        self._jobs.append(fn)
        self._wake.trigger()

    def submit_all(self, fns: list) -> None:
        """Run each of ``fns`` on this thread soon, in order (one trigger)."""
        self._jobs.extend(fns)
        self._wake.trigger()

    def idle(self) -> bool:
        """No job queued and the thread in its executor wait (the pre-roll goes on until this holds)."""
        return not self._jobs and self.in_wait

    def stop(self, timeout: float = 5.0) -> None:
        self._stop_flag = True
        self._wake.trigger()
        self.join(timeout)

    def set_fifo(self, on: bool) -> bool:
        """SCHED_FIFO at its priority (``on``) or SCHED_OTHER (from another thread: the governor's); True if done."""
        tid = self.native_id
        if tid is None or self.priority <= 0 or not self.applied.get("fifo"):
            return False
        try:
            if on:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(self.priority))
            else:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except (OSError, AttributeError):
            return False
        self.fifo_now = on
        return True

    def run(self) -> None:
        cfg_prio = self.priority
        if cfg_prio > 0 or self.cpus:
            from types import SimpleNamespace
            self.applied = os_setup(SimpleNamespace(priority=cfg_prio, cpu=-1, mlock=False), self.log,
                                    priority=cfg_prio, cpus=self.cpus, mlock=False)
        try:
            while not self._stop_flag and self.executor.context.ok():
                self._run_jobs()
                self._spin_once(SLOW_WAIT if self.settled.is_set() else 0.0)
                self.settled.set()
                now = time.monotonic()
                if now - self._gate_t >= GATE_PERIOD:
                    self._gate_t = now
                    for g in self.gates:
                        g.refresh()
            self._run_jobs()
        except (ExternalShutdownException, ShutdownException):
            pass
        finally:
            self.settled.set()
            ordinary_scheduling()

    def _run_jobs(self) -> None:
        jobs = self._jobs
        while jobs:
            fn = jobs.popleft()
            t0 = time.monotonic()
            try:
                fn()
            except Exception as exc:      # a job's error must not end the cell: counted, logged
                self.errors.record("realtime job", exc)
            dt = time.monotonic() - t0
            if DEBUG is not None:
                DEBUG.append(("job", getattr(fn, "__qualname__", "?"), t0, dt))
            self.jobs_run += 1
            if dt > self.job_max_s:
                self.job_max_s = dt
                self.job_max_name = getattr(fn, "__qualname__", repr(fn))

    def _spin_once(self, timeout: float = SLOW_WAIT) -> None:
        self.in_wait = True
        try:
            handler, entity, _node = self.executor.wait_for_ready_callbacks(timeout_sec=timeout)
        except (TimeoutException, ConditionReachedException):
            return
        finally:
            self.in_wait = False
        t0 = time.monotonic()
        try:
            if isinstance(entity, (Timer, GuardCondition)):
                handler()                 # diagnostics timers read; the wake-up runs no code of its own
            else:
                with self.lock:           # services, parameters, subscriptions change state: between samples
                    handler()
            exc = handler.exception()
            if exc is not None:
                raise exc
        except (ExternalShutdownException, ShutdownException):
            raise
        except Exception as exc:
            self.errors.record("executor", exc)
        if DEBUG is not None and time.monotonic() - t0 > 0.002:
            name = getattr(entity, "topic_name", None) or getattr(entity, "srv_name", None) or type(entity).__name__
            DEBUG.append(("executor", str(name), t0, time.monotonic() - t0))


def _both_threads_cpu(slow: threading.Thread) -> Callable[[], float]:
    """CPU seconds of the calling (hot) thread plus the slow thread's (its clock from ``pthread_getcpuclockid``)
    while that one is SCHED_FIFO (``slow.fifo_now``): the time the kernel's RT throttle counts."""
    try:
        clk = time.pthread_getcpuclockid(slow.ident)
        time.clock_gettime(clk)
    except (OSError, AttributeError, TypeError):
        return time.thread_time
    acc = [0.0, time.clock_gettime(clk)]         # slow thread's FIFO seconds so far, its clock at the last read

    def cpu() -> float:
        now = time.clock_gettime(clk)
        if getattr(slow, "fifo_now", True):
            acc[0] += now - acc[1]
        acc[1] = now
        return time.thread_time() + acc[0]
    return cpu


def _collect_young() -> None:
    gc.collect(1)                         # young generations only: the frozen start-up objects are not scanned


def _warm_up(ctl, sup) -> None:
    """First calls of what the index runs (numpy's percentile, the status messages, the collector): their
    one-off costs (lazy imports, caches) would otherwise fall on the first index, tens of ms here."""
    summarize(0, array("d", [1e-5] * 64), 64, 0, 0)
    if ctl.core is not None:
        ctl.core.warm_up()                # the ILC update's first numpy calls (a copy: nothing changes)
    ctl.status()
    sup.status()
    gc.collect(1)


def run(sim, ctl, sup, executor, errors, log: Callable[[str], None]) -> dict[str, Any]:
    """Run the composed, free-running cell in the real-time loop until the supervisor or the drive ends it.

    Returns what was measured: samples, the drive's late and missing commands, the controller's
    latency percentiles over the run (us), the OS settings applied, the slow thread's longest job.
    """
    drive = SimulatedDrive(sim)
    cfg = RealtimeConfig.from_params(ctl.p)
    lock = threading.Lock()
    # direct hand-over: the co-located readers of the per-sample topics go, the publishers stay (see the module)
    for node, sub in ((ctl, ctl.sub_enc), (ctl, ctl.sub_spindle), (sup, sup.sub_enc), (sup, sup.sub_spindle),
                      (sim, sim.sub_cmd)):
        node.destroy_subscription(sub)
    ctl.spindle.sub = sup.spindle.sub = DirectSubscription()
    ctl.spindle.reader = None             # (its take was of the removed subscription)

    def set_latched(t: float) -> None:
        ctl.latched_at = t
    def ctl_sample(t_ns: int, values: tuple) -> None:
        ctl.on_sample(t_ns, values[0])
    sup_after = AfterCommand(sup.spindle.on_phase, sup.on_sample)
    drive.connect([ctl.spindle.on_phase, sup_after.phase], ctl_sample, [sup_after.sample], set_latched)
    ctl.command_sink = drive.on_command
    ctl._deadline = drive.period          # composed: the command must be at the drive before its next latch
    trust_drive_stamps(ctl.safe)
    hot_cpus = hot_cpu(cfg)
    stock, executor = executor, take_over(executor, log)    # its wait pass: little Python (lean_executor.py)
    # the slow thread on the hot thread's CPU, below it: it runs only while the hot one sleeps (see hot_cpu)
    slow = SlowThread(executor, lock, errors, ctl, priority=max(cfg.priority - 10, 1) if cfg.priority else 0,
                      cpus=hot_cpus, log=log)
    for node, attr in ((sim, "pub_enc"), (sim, "pub_spindle"), (sim, "pub_clock"), (ctl, "pub_cmd"),
                       (ctl, "pub_state")):
        pub = getattr(node, attr, None)
        if pub is not None:
            gate = GatedPublisher(pub)
            gate.refresh()
            setattr(node, attr, gate)
            slow.gates.append(gate)
    # the supervisor reads the controller (skipped boundaries, timing) by call: each /diagnostics message taken and
    # made Python held the GIL ~0.5 ms (under the cell lock: 4-5 latches missed each, 2026-12-23); the topic stays
    sup.controller_source = lambda: (ctl.skipped_boundaries, ctl.last_skip)
    sup.destroy_subscription(sup.sub_diag)
    after = AfterService(slow.submit_all)     # the hot path's hand-overs, submitted after its service
    ctl.defer = after
    sup.acks = False                      # no credit to give a free-running drive (a publish here: ~170 us)

    def sup_defer(fn: Callable[[], None]) -> None:
        """The supervisor's end of an iteration, then the controller takes the boundary it announced at once."""
        def end_of_iteration() -> None:
            fn()
            with lock:
                ctl.boundary_in.drain()
                ctl.path_in.drain()
        end_of_iteration.__qualname__ = getattr(fn, "__qualname__", "end_of_iteration")
        after(end_of_iteration)
    sup.defer = sup_defer
    # every wake of the slow thread is ~0.3 ms of Python that the co-located hot thread waits for at its wake-ups
    # (the GIL): the announcements come through sup_defer, the timers only serve what other nodes publish
    for taker in (ctl.boundary_in, ctl.path_in):
        taker.timer.timer_period_ns = int(FROM_NODE_PERIOD * 1e9)
    sup.timing_source = ctl.timing_done.get
    core = ctl.core
    if core is not None and cfg.ilc_worker and core.ilc is not None:
        core.defer = after
    _warm_up(ctl, sup)
    old_si = sys.getswitchinterval()
    gc.collect()
    gc.freeze()                           # start-up objects: never scanned again
    gc.disable()
    sys.setswitchinterval(SWITCH_INTERVAL)
    applied = os_setup(cfg, log, cpus=hot_cpus)
    log(f"realtime: hot thread {'SCHED_FIFO ' + str(applied['fifo']) if applied['fifo'] else 'SCHED_OTHER'}, "
        f"cpu {applied['cpu'] or 'any'}, mlockall {'on' if applied['mlock'] else 'off'}, "
        f"ILC update {'on the slow thread' if core is not None and core.defer else 'inline'}")
    slow.start()
    slow.settled.wait(5.0)                # its first executor pass (tens of ms of Python) before the first latch
    share = rt_throttle()
    # the kernel's RT throttle (per CPU) minus a margin, against the FIFO time of both threads on the hot CPU: with
    # the hot thread's alone, the slow one's share beside it took the CPU past the throttle (a 50 ms stop, 2026-12-23)
    governor = DutyGovernor(cfg.spin_time, None if share is None or not applied["fifo"] else share - 0.1,
                            cpu_clock=_both_threads_cpu(slow) if hot_cpus else time.thread_time,
                            yield_slow=slow.set_fifo if hot_cpus else None)
    loop_errors = 0
    seen_boundaries = core.boundaries if core is not None else 0
    work = array("d", bytes(8 * WORK_LOG))   # host time of each service call (the per-sample cost), first samples
    n_work = 0
    t_start = time.monotonic()
    try:
        with lock:
            drive.start()
            after.flush()
        preroll = getattr(drive, "preroll", None)         # (the simulator's: see SimulatedDrive.preroll)
        if preroll is not None and cfg.preroll_samples:
            # paced by the answers (none is late), sample by sample so that the slow thread runs in between: the
            # clock starts once it is idle too (what the pre-roll's index queued there, run while the hot thread
            # served latches, held the GIL at its wake-ups: every other sample skipped, 2026-12-23)
            deadline, ctl._deadline = ctl._deadline, 0.0
            try:
                served = 0
                while not drive.done and (served < cfg.preroll_samples
                                          or not slow.idle() and served < cfg.preroll_samples + PREROLL_MORE):
                    if served >= cfg.preroll_samples:
                        time.sleep(2e-4)  # (the slow thread, below this one on its CPU, runs only while it sleeps)
                    with lock:
                        served += preroll(1)
                        after.flush()
            finally:
                ctl._deadline = deadline
            with lock:
                drive.resume()
        while not (sup.done or drive.done) and rclpy.ok():
            nxt = drive.next_latch()
            if nxt is None:
                break
            wait_until(nxt, governor.update(), wake_switch=WAKE_SWITCH_INTERVAL)
            if DEBUG is not None and time.monotonic() - nxt > 0.002:
                DEBUG.append(("late wake", "", nxt, time.monotonic() - nxt))
            with lock:
                try:
                    t_w = time.monotonic()
                    try:
                        drive.service(t_w)
                    finally:
                        after.flush()     # what the service handed over, now that its command is out
                    if DEBUG is not None and time.monotonic() - t_w > 0.002:
                        DEBUG.append(("long service", "", t_w, time.monotonic() - t_w))
                    if n_work < WORK_LOG:
                        work[n_work] = time.monotonic() - t_w
                        n_work += 1
                except (ExternalShutdownException, ShutdownException):
                    raise
                except Exception as exc:  # a sink's error: counted on every node's /diagnostics, the loop goes on
                    loop_errors += 1
                    errors.record("realtime loop", exc)
            c = ctl.core
            if c is not None and c.boundaries != seen_boundaries:
                seen_boundaries = c.boundaries
                slow.submit(_collect_young)
    except (KeyboardInterrupt, ExternalShutdownException, ShutdownException):
        pass
    finally:
        wall = time.monotonic() - t_start
        ordinary_scheduling()
        sys.setswitchinterval(old_si)
        with lock:
            after.flush()
        slow.stop()
        give_back(executor, stock)
        if sup.timing_source(sup._printed) is None:
            ctl.finish_timing()           # the last row's iteration, which the controller had not closed
        sup.flush_timing()                # rows printed before the slow thread summarized their timing
        gc.enable()
        ctl.command_sink = None
        for g in slow.gates:
            g.open = True
    (p50, p99, p999), lat_max = percentiles_of(list(ctl.timing_chunks))
    import numpy as np
    (w50, w99, _), w_max = percentiles_of([np.frombuffer(work, dtype=float, count=n_work)])
    n = sim.plant.k
    return {"samples": n, "wall_s": wall, "late_commands": sim.late_commands,
            "missing_commands": sim.missing_commands, "controller_late": ctl.late_commands,
            "skipped_samples": sim.skipped_samples,
            "late_fraction": sim.late_commands / n if n else float("nan"),
            "missing_fraction": sim.missing_commands / n if n else float("nan"),
            "p50_latency_us": p50, "p99_latency_us": p99, "p999_latency_us": p999, "max_latency_us": lat_max,
            "fifo": applied["fifo"], "cpu": applied["cpu"], "mlock": applied["mlock"],
            "slow_job_max_ms": slow.job_max_s * 1e3, "slow_job_max": slow.job_max_name,
            "service_p50_us": w50, "service_p99_us": w99, "loop_errors": loop_errors,
            "unlearned_late_iterations": core.unlearned_late if core is not None else 0,
            "controller_faults": ctl.safe.faults if ctl.safe is not None else 0,
            "fault_reason": ctl.safe.fault_reason if ctl.safe is not None else "",
            "ilc_swap_samples_max": core.swap_samples_max if core is not None else 0,
            "rt_throttle": share, "spin_cuts": governor.cuts, "spin_us_end": governor.spin * 1e6,
            "slow_yields": governor.slow_yields,
            "behind_episodes": core.behind.episodes if core is not None else 0,
            "samples_lowered": core.behind.samples_lowered if core is not None else 0}
