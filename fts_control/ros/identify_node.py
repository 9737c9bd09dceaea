"""Open-loop identification through a running drive's topics (paper §5.2 on the rig).

    ros2 run fts_control identify --ros [--namespace fts_z] [--drive simulator] [--output model.yaml]
    python -m fts_control.identify --ros --namespace fts_z --output model.yaml --plot bode.png

The drive (the simulator node, or a rig's drive node with the same contract) publishes
``encoder`` and takes ``command``.  This tool stands where the controller stands: it answers
every encoder sample k with a command stamped k carrying the stepped-sine voltage of
:func:`fts_control.tools.identify.measure_response` (same sweep, same DFT, same fit as
``--offline``), so the model the controller loads comes from the machine it runs on.

* **Preconditions** (refused with a message otherwise, exit status 2): no *active* controller
  publishes ``command``, nor an inactive one (it still answers every sample with the safe voltage): a
  controller must be cleaned up (``ros2 lifecycle set /fts_z/controller deactivate``, then ``cleanup``);
  no other publisher of ``command`` at all, the drive's
  parameters ``sample_time``, ``dac.range``, ``dac.bits`` readable, offset + amplitude within the
  DAC range and within ``--max-amplitude``.
* **Lockstep** drive: sample k+1 comes only after command k, the measurement is the offline one
  to the last bit (the simulator's plant is the offline plant).  This tool takes part in the
  lockstep credit on ``progress`` like the supervisor, so a drive started alone needs only
  ``-p expect_subscribers:=1`` (it subscribes to ``encoder`` and ``spindle``).
* **Free-running** drive: every sample is still answered in order; a command that reaches the drive
  after its sample's deadline is applied late by the drive (it holds the previous one meanwhile;
  counted on its ``/diagnostics``, reported here).  A drive that reports on ``encoder`` the voltage it
  had on its DAC over the interval before each sample (``effort[0]``, the simulator does) is measured
  with it: the samples queued before the start are skipped, the applied voltage of every sample is
  recorded (the effort of sample k+1's message is the input over interval k), and
  :func:`fts_control.tools.identify.fit_applied` accounts for the late and held commands (an output-error
  model of the whole record corrects the sweep to the commanded input, then the offline fit).  A drive
  without that report is measured as commanded and refused
  when it counted late or missing commands (the input it applied is not the one measured).  A gap
  in the encoder stamps (a lost sample) refuses the measurement.
* At the end the pending sample is answered with the offset voltage (0 V by default) and the tool
  says it leaves (``progress`` -2): the drive holds a safe output until the controller takes over.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable

from ..core import params as P
from ..tools import identify as ident
from . import message_info, qos, stamps
from .wire import JointStateWire, decode

#: command joint name and layout (the contract's ``command``: position=[y_d], effort=[u])
_CMD_NAMES = ("fts_piezo",)


class DriveError(RuntimeError):
    """The drive cannot be identified through its topics (preconditions or a broken stream)."""


@dataclass(frozen=True)
class DriveInfo:
    """What the tool needs from the drive: its sample time and DAC (read from its parameters)."""

    name: str          # fully qualified node name of the drive
    sample_time: float
    dac_range: float
    dac_bits: int
    mode: str          # lockstep / free_running ("" when the drive does not say)


class RosDrive:
    """The drive behind its topics, with the plant's interface: ``ts``, ``dac_range``, ``measure``, ``dac``, ``apply``.

    :func:`fts_control.tools.identify.measure_response` calls, per sample, ``measure()`` (the encoder
    reading of the next sample k: waits for it) and then ``apply(dac(u))`` (the command stamped k).
    """

    def __init__(self, node, info: DriveInfo, timeout: float = 10.0, ack_every: int = 100) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from sensor_msgs.msg import JointState

        self.node, self.info = node, info
        self.ts = info.sample_time
        self.ts_ns = int(round(info.sample_time * 1e9))
        self.dac_range = info.dac_range
        # the drive's DAC (fts_sim.plant.FtsPlant.dac): the U of the DFT is what the DAC puts out
        self.dac_step = 2.0 * info.dac_range / (2 ** info.dac_bits) if info.dac_bits > 0 else 0.0
        self.timeout = timeout
        self.ack_every = max(1, int(ack_every))
        self.sub_enc = node.create_subscription(JointState, "encoder", lambda _m: None, qos.QOS_SAMPLES, raw=True)
        # only counted (a drive started alone waits for `spindle` readers too); never taken
        self.sub_spindle = node.create_subscription(JointState, "spindle", lambda _m: None, qos.QOS_PHASE, raw=True)
        self.pub_cmd = node.create_publisher(JointState, "command", qos.QOS_SAMPLES)
        self.pub_progress = node.create_publisher(JointState, "progress", qos.QOS_PROGRESS)
        self._progress = JointState(name=["taken"], position=[-1.0])
        self._progress.header.frame_id = f"{node.get_fully_qualified_name()}@{os.getpid()}"
        # the simulator's layout (position = [y, y_true], effort = the applied voltage); any other: decoded
        self._enc = JointStateWire(["fts_z", "fts_z_true"], position=2, effort=2)
        self._cmd = JointStateWire(_CMD_NAMES, position=1, effort=1)
        self._peeked: tuple[int, float, float | None] | None = None   # the next sample, taken ahead
        self.with_effort = 0      # samples whose message reported the applied voltage (effort[0])
        self.without_effort = 0   # samples whose message did not (a drive without the report)
        self._ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)
        self.faults: tuple[int, int] | None = None   # (late, missing) commands the free-running drive counted
        self.skipped = 0          # free-running: samples queued before the measurement, not answered
        self.k = -1            # stamp index of the sample being answered
        self.samples = 0       # samples taken
        self.duplicates = 0    # re-sent samples (lockstep heartbeat / resend) dropped
        self.wait_s = 0.0      # wall time spent waiting for the drive
        self._first: bytes | None = None   # the first sample, taken while waiting for the drive
        # the drive's own count of late / missing commands (free-running): the input it applied is the one
        # measured only when it counted none during the measurement
        from diagnostic_msgs.msg import DiagnosticArray
        self.drive_status: dict[str, str] = {}
        self._status_at_start: dict[str, str] | None = None
        self.sub_diag = node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, qos.QOS_DIAG)

    # -- the plant's interface ----------------------------------------------------------
    def measure(self) -> float:
        """The encoder reading of the next sample (waits for it; a gap in the stamps is an error)."""
        got = self._peeked if self._peeked is not None else self._next()
        self._peeked = None
        k, y, _ = got
        self.k = k
        self.samples += 1
        if self.samples % self.ack_every == 0:
            self._ack(k)
        return y

    def applied_voltage(self) -> float | None:
        """The voltage the drive had on its DAC from the sample just answered to the next one: ``effort[0]``
        of the next sample's message (waited for and kept for :meth:`measure`); None when the drive does not
        report it (a message without effort)."""
        if self._peeked is None:
            self._peeked = self._next()
        return self._peeked[2]

    def _next(self) -> tuple[int, float, float | None]:
        """(k, y, applied voltage or None) of the sample after ``self.k``."""
        while True:
            raw = self._take()
            got = self._enc.unpack(raw)
            if got is None:
                msg = decode(raw)
                if len(msg.position) < 1:
                    raise DriveError("an encoder message without position")
                t_ns, y = stamps.stamp_ns(msg.header.stamp), msg.position[0]
                u = float(msg.effort[0]) if len(msg.effort) else None
            else:
                t_ns, (y, _, u, _) = got
            k = t_ns // self.ts_ns
            if self.k >= 0 and k <= self.k:
                self.duplicates += 1       # the drive re-sent a sample already answered
                continue
            if self.k >= 0 and k != self.k + 1:
                raise DriveError(f"encoder samples {self.k + 1}..{k - 1} were lost: the measurement needs every "
                                 "sample (free-running: lower the drive's rate_factor, or use lockstep)")
            if not math.isfinite(y):
                raise DriveError(f"encoder sample {k} is not a number ({y})")
            if u is None:
                self.without_effort += 1
            elif not math.isfinite(u):
                raise DriveError(f"encoder sample {k} reports a non-finite applied voltage ({u})")
            else:
                self.with_effort += 1
            return k, y, u

    def dac(self, u: float) -> float:
        """Quantise and saturate as the drive's DAC does (the same as :meth:`fts_sim.plant.FtsPlant.dac`)."""
        if u != u:
            u = 0.0
        r = self.dac_range
        u = r if u > r else (-r if u < -r else u)
        q = self.dac_step
        return round(u / q) * q if q > 0.0 else u

    def apply(self, u: float) -> None:
        """Send the command for the sample just measured (stamp k, effort u; position y_d = 0: no tool path)."""
        self.pub_cmd.publish(self._cmd.pack(self.k * self.ts_ns, (0.0, u)))

    # -- start, end ---------------------------------------------------------------------
    def wait_for_drive(self, timeout: float) -> None:
        """Say ready on ``progress`` until the drive's first sample is here (kept for :meth:`measure`)."""
        t_end = time.monotonic() + timeout
        handle, mtype, ws = self.sub_enc.handle, self.sub_enc.msg_type, self._ws
        while self._first is None:
            ws.clear_entities()
            ws.add_subscription(handle)
            ws.wait(int(0.05 * 1e9))
            got = handle.take_message(mtype, True)
            if got is not None:
                self._first = got[0]
                return
            if time.monotonic() > t_end:
                raise DriveError(f"no encoder sample from the drive within {timeout:g} s (is it running, in this "
                                 "namespace, and started with -p expect_subscribers:=1 when alone?)")
            self._ack(-1)
            self._spin(0.0)

    def skip_backlog(self) -> int:
        """Free-running: drop the samples queued while the tool got ready and start from the newest (answering
        a backlog would put the commands on the DAC faster than the sine's samples: another frequency).
        Returns the number dropped."""
        handle, mtype = self.sub_enc.handle, self.sub_enc.msg_type
        dropped = 0
        while True:
            got = handle.take_message(mtype, True)
            if got is None:
                return dropped
            self._first = got[0]
            dropped += 1

    def finish(self, u_safe: float) -> None:
        """Answer the pending sample with ``u_safe`` (the drive holds it) and leave the lockstep credit."""
        try:
            self.measure()
            self.apply(self.dac(u_safe))
        except (DriveError, TimeoutError):
            pass
        self._ack(self.k)
        self._ack(-2)

    def _on_diagnostics(self, msg) -> None:
        for st in msg.status:
            if st.name == self.info.name:
                self.drive_status = {kv.key: kv.value for kv in st.values}
                if self._status_at_start is None:     # the counts before (the first status seen)
                    self._status_at_start = self.drive_status

    def command_publishers(self, timeout: float = 3.0) -> list[str] | None:
        """The nodes that command the drive in the drive's own view (its ``command_publishers`` on /diagnostics):
        a process that just started may not have discovered them yet (a CI run on a loaded host identified
        beside an inactive controller that the tool's graph did not list yet).  None: the drive does not say."""
        t_end = time.monotonic() + timeout
        while "command_publishers" not in self.drive_status and time.monotonic() < t_end:
            self._spin(0.05)
        text = self.drive_status.get("command_publishers")
        return None if text is None else [n for n in text.split(",") if n]

    def command_faults(self, timeout: float = 3.0) -> tuple[int, int] | None:
        """(late, missing) commands the drive counted during the measurement, from its ``/diagnostics``
        (a status from after the last sample; None when the drive says nothing within ``timeout``)."""
        def count(st: dict, key: str) -> int:
            try:
                return int(st.get(key, "0"))
            except ValueError:
                return 0
        t_end = time.monotonic() + timeout
        while count(self.drive_status, "samples") < self.k and time.monotonic() < t_end:
            self._spin(0.05)
        if count(self.drive_status, "samples") < self.k:
            return None
        base = self._status_at_start or {}
        return (count(self.drive_status, "late_commands") - count(base, "late_commands"),
                count(self.drive_status, "missing_commands") - count(base, "missing_commands"))

    # -- internals ----------------------------------------------------------------------
    def _take(self) -> bytes:
        if self._first is not None:
            raw, self._first = self._first, None
            return raw
        handle, mtype = self.sub_enc.handle, self.sub_enc.msg_type
        got = handle.take_message(mtype, True)
        if got is not None:
            return got[0]
        t0 = time.monotonic()
        t_end = t0 + self.timeout
        next_spin = t0 + 0.02
        while True:
            now = time.monotonic()
            if now > t_end:
                raise TimeoutError(f"no encoder sample after sample {self.k} for {self.timeout:g} s: the drive "
                                   "stopped, or another node answers it")
            ws = self._ws
            ws.clear_entities()
            ws.add_subscription(handle)
            ws.wait(int(min(0.02, t_end - now) * 1e9))
            got = handle.take_message(mtype, True)
            if got is not None:
                self.wait_s += time.monotonic() - t0
                return got[0]
            if now >= next_spin:           # services and parameters of this node while the drive is slow
                self._spin(0.0)
                next_spin = now + 0.02

    def _spin(self, timeout: float) -> None:
        import rclpy
        rclpy.spin_once(self.node, timeout_sec=timeout)

    def _ack(self, k: int) -> None:
        m = self._progress
        m.position[0] = float(k)
        self.pub_progress.publish(m)


# ---------------------------------------------------------------------------
# preconditions
# ---------------------------------------------------------------------------
def _call(node, srv_type, name: str, request, timeout: float):
    import rclpy
    cli = node.create_client(srv_type, name)
    try:
        if not cli.wait_for_service(timeout_sec=timeout):
            return None
        fut = cli.call_async(request)
        rclpy.spin_until_future_complete(node, fut, timeout_sec=timeout)
        return fut.result() if fut.done() else None
    finally:
        node.destroy_client(cli)


def read_drive(node, drive_fqn: str, timeout: float) -> DriveInfo:
    """sample_time, dac.range, dac.bits (and mode) from the drive's parameter service."""
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import GetParameters

    names = ["sample_time", "dac.range", "dac.bits", "mode"]
    res = _call(node, GetParameters, f"{drive_fqn}/get_parameters", GetParameters.Request(names=names), timeout)
    if res is None:
        raise DriveError(f"the drive {drive_fqn} does not answer {drive_fqn}/get_parameters within {timeout:g} s "
                         "(is it running? --namespace and --drive name it)")
    got: dict[str, Any] = {}
    for name, v in zip(names, res.values):
        if v.type == ParameterType.PARAMETER_DOUBLE:
            got[name] = v.double_value
        elif v.type == ParameterType.PARAMETER_INTEGER:
            got[name] = v.integer_value
        elif v.type == ParameterType.PARAMETER_STRING:
            got[name] = v.string_value
    missing = [n for n in names[:3] if n not in got]
    if missing:
        raise DriveError(f"the drive {drive_fqn} has no parameter {', '.join(missing)}")
    info = DriveInfo(drive_fqn, float(got["sample_time"]), float(got["dac.range"]), int(got["dac.bits"]),
                     str(got.get("mode", "")))
    if not (info.sample_time > 0.0 and info.dac_range > 0.0):
        raise DriveError(f"the drive {drive_fqn} reports sample_time {info.sample_time}, dac.range {info.dac_range}")
    return info


def check_no_active_controller(node, command_topic: str, timeout: float,
                               drive_view: Callable[[], list[str] | None] | None = None) -> list[str]:
    """Refuse (DriveError) while another node publishes ``command_topic`` and is not an unconfigured lifecycle node.

    The publishers are those of this node's graph and, with ``drive_view``, those the drive itself names (its
    view is complete; this process may have joined a moment ago).  Returns the silent lifecycle publishers
    found (e.g. a cleaned-up controller), for the log.
    """
    from lifecycle_msgs.srv import GetState

    me = node.get_fully_qualified_name()
    idle = []
    # the graph may know a publisher before the node it belongs to (this tool's own, just created): ask again
    t_end = time.monotonic() + timeout
    while True:
        infos = node.get_publishers_info_by_topic(command_topic)
        if all(message_info.node_fqn(i) is not None for i in infos) or time.monotonic() > t_end:
            break
        rclpy_spin(node, 0.05)
    names = [message_info.node_fqn(i) or f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos]
    names += [n for n in ((drive_view() if drive_view is not None else None) or []) if n not in names]
    for fqn in names:
        if fqn == me or fqn in [i.split(" ")[0] for i in idle]:
            continue
        # an active controller commands the drive, an inactive one still answers every sample (it ramps to
        # and holds the safe voltage): only an unconfigured (cleaned up) or finalized one is silent; a
        # transition in progress (the CLI returns before the node has run it) is waited for
        label = ""
        while True:
            res = _call(node, GetState, f"{fqn}/get_state", GetState.Request(), timeout)
            if res is None:
                raise DriveError(f"{fqn} publishes {command_topic} and is not a lifecycle node that can be asked "
                                 "for its state: stop it before identifying (two sources of commands would fight)")
            label = res.current_state.label
            if label in ("unconfigured", "finalized") or time.monotonic() > t_end:
                break
            rclpy_spin(node, 0.2)
        if label == "active":
            raise DriveError(f"the controller {fqn} is active and commands the drive: deactivate and clean it up "
                             f"first (ros2 lifecycle set {fqn} deactivate, then cleanup), identify, then configure "
                             "and activate it again")
        if label not in ("unconfigured", "finalized"):
            raise DriveError(f"the controller {fqn} is {label}: it still answers every sample (an inactive "
                             f"controller holds the safe voltage); clean it up first (ros2 lifecycle set {fqn} "
                             "cleanup), identify, then configure and activate it again")
        idle.append(f"{fqn} ({label})")
    return idle


# ---------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    d = ident.SweepConfig()
    ap = argparse.ArgumentParser(prog="identify --ros", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="The last line of stdout is one JSON object (a1, a2, b in SI, residual, the "
                                        "drive, samples, ...).  Exit status 2 on a refusal or a refused fit.")
    ap.add_argument("--ros", action="store_true", help="identify through a running drive's topics (this mode)")
    ap.add_argument("--namespace", default="", help="namespace of the cell / FTS axis (e.g. fts_z)")
    ap.add_argument("--drive", default="simulator", help="node name of the drive in the namespace (simulator)")
    ap.add_argument("--points", type=int, default=d.points, help=f"number of frequencies (default {d.points})")
    ap.add_argument("--f-min", type=float, default=d.f_min_hz, help=f"lowest frequency, Hz (default {d.f_min_hz})")
    ap.add_argument("--f-max", type=float, default=d.f_max_hz, help=f"highest frequency, Hz (default {d.f_max_hz})")
    ap.add_argument("--amplitude", type=float, default=d.amplitude_v, help="sine amplitude, V (default 0.01)")
    ap.add_argument("--offset", type=float, default=d.offset_v, help="DC offset of the sine, V (default 0)")
    ap.add_argument("--settle", type=float, default=d.settle_s,
                    help=f"settling time discarded at each frequency, s (default {d.settle_s})")
    ap.add_argument("--max-measure", type=float, default=d.max_measure_s,
                    help=f"longest measurement window per frequency, s (default {d.max_measure_s})")
    ap.add_argument("--max-amplitude", type=float, default=1.0,
                    help="refuse |offset| + amplitude above this, V (default 1: open loop, a resonance with "
                         "zeta ~0.02 amplifies ~25 times)")
    ap.add_argument("--delay", type=ident._parse_delay, default=None, metavar="SAMPLES|auto",
                    help="dead time besides the DAC hold, samples; 'auto' (default) estimates it")
    ap.add_argument("--band", type=float, default=1.5, help="fit points up to this times the resonance (1.5)")
    ap.add_argument("--max-residual", type=float, default=0.05,
                    help="refuse a fit whose rms relative complex residual exceeds this (default 0.05)")
    ap.add_argument("--timeout", type=float, default=10.0,
                    help="seconds to wait for the drive (its parameters, its first and every next sample)")
    ap.add_argument("--no-resonances", action="store_true",
                    help="skip the sweep above the fitted band up to Nyquist that finds the resonances (as offline)")
    ap.add_argument("--output", metavar="FILE", help="write the model as a ROS 2 parameter file (YAML)")
    ap.add_argument("--plot", metavar="FILE", help="write a Bode plot of measurement vs fit (PNG)")
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros_args = argv[:i], argv[i:]
    ap = build_parser()
    a = ap.parse_args(argv)
    cfg = ident.SweepConfig(f_min_hz=a.f_min, f_max_hz=a.f_max, points=a.points, amplitude_v=a.amplitude,
                            offset_v=a.offset, settle_s=a.settle, max_measure_s=a.max_measure)
    if abs(a.offset) + a.amplitude > a.max_amplitude:
        print(f"error: |offset| {abs(a.offset):g} V + amplitude {a.amplitude:g} V exceeds --max-amplitude "
              f"{a.max_amplitude:g} V", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=["identify"] + ros_args)
    ns = "/" + a.namespace.strip("/") if a.namespace.strip("/") else ""
    try:
        node = rclpy.create_node("identify", namespace=ns or "/")
        try:
            return _run(node, a, cfg, ns)
        finally:
            node.destroy_node()
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        from .process import shutdown_quietly
        shutdown_quietly()


def identify_ros(node, drive_fqn: str, cfg: ident.SweepConfig, *, timeout: float = 10.0,
                 delay_s: float | None = None, band_factor: float = 1.5, max_residual: float = 0.05,
                 on_point=None, on_drive=None, resonances: bool = False,
                 ) -> tuple[ident.Measurement, ident.Fit, RosDrive, list | None]:
    """Check the preconditions, measure through the drive's topics, fit (as :func:`identify_offline`);
    with ``resonances``, then the sweep above the fitted band (:func:`fts_control.tools.identify.find_resonances`).

    ``node`` lives in the cell's namespace.  Raises DriveError / TimeoutError (preconditions, stream),
    ValueError (a sweep the drive cannot run), IdentificationError (a refused fit, with ``measurement``).
    """
    info = read_drive(node, drive_fqn, timeout)
    cfg.check(info.sample_time, info.dac_range)
    drive = RosDrive(node, info, timeout)
    if on_drive is not None:
        on_drive(drive)
    command = node.resolve_topic_name("command")
    # the graph needs a moment to show the publishers of a topic this node just joined
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end and node.count_subscribers(command) < 1:
        rclpy_spin(node, 0.05)
    check_no_active_controller(node, command, timeout, drive_view=lambda: drive.command_publishers(min(timeout, 3.0)))
    drive.wait_for_drive(timeout)
    if info.mode != "lockstep":
        drive.skipped = drive.skip_backlog()
    modes = None
    refused: ident.IdentificationError | None = None
    try:
        meas = ident.measure_response(drive, cfg, on_point)
        try:
            # a free-running drive that reported late or held commands: the sweep as commanded (offline's sums)
            meas, fit = ident.fit_applied(meas, delay_s, band_factor=band_factor, max_residual=max_residual)
        except ident.IdentificationError as exc:
            exc.measurement = meas
            refused = exc
        if refused is None and resonances:
            ident.HighBandSweep().check(info.sample_time, info.dac_range)
            modes, _ = ident.find_resonances(drive, fit)
    finally:
        drive.finish(cfg.offset_v)
    if info.mode != "lockstep":       # first: a fit of an input the drive did not apply says nothing
        drive.faults = drive.command_faults()
        check_applied(drive_fqn, info.mode, drive.without_effort, drive.faults, meas.total_samples)
    if refused is not None:
        raise refused
    return meas, fit, drive, modes


def check_applied(drive_fqn: str, mode: str, without_effort: int, faults: tuple[int, int] | None,
                  samples: int) -> None:
    """Refuse (DriveError) a free-running measurement whose input is unknown: the drive did not report the
    voltage it applied (``without_effort`` samples without ``effort`` on ``encoder``) and counted late or
    missing commands (``faults`` from its ``/diagnostics``; None: it did not say).  A drive that reports
    the applied voltage is measured with it, late commands or not."""
    if not without_effort:
        return
    if faults is None:
        raise DriveError(f"the drive {drive_fqn} ({mode or 'mode unknown'}) reports no applied voltage on encoder "
                         "(effort) and did not report on /diagnostics after the measurement: cannot tell whether "
                         "it applied every command on time")
    late, missing = faults
    if late or missing:
        raise DriveError(f"the drive applied {late} commands late and held the previous one for {missing} samples "
                         f"of {samples} and reports no applied voltage on encoder (effort): the input it applied "
                         "is not the one measured (report the DAC voltage as the encoder's effort, lower the "
                         "drive's rate_factor, run this tool on a real-time host, or use lockstep)")


def rclpy_spin(node, timeout: float) -> None:
    import rclpy
    rclpy.spin_once(node, timeout_sec=timeout)


def _run(node, a: argparse.Namespace, cfg: ident.SweepConfig, ns: str) -> int:
    drive_fqn = f"{ns}/{a.drive.strip('/')}"
    print(f"open-loop identification (paper §5.2) through the topics of {drive_fqn}: {cfg.points} stepped sines of "
          f"{cfg.amplitude_v * 1e3:g} mV, {cfg.f_min_hz:g}-{cfg.f_max_hz:g} Hz", flush=True)
    t0 = time.perf_counter()
    shown = {}

    def on_drive(drive: RosDrive) -> None:
        shown["drive"] = drive
        print(f"drive: sample time {drive.ts:g} s, DAC +-{drive.dac_range:g} V {drive.info.dac_bits} bits, "
              f"mode {drive.info.mode or '?'}", flush=True)
        print(ident.TABLE_HEADER, flush=True)

    delay_s = None
    try:
        if a.delay is not None:
            delay_s = a.delay * read_drive(node, drive_fqn, a.timeout).sample_time
        meas, fit, drive, modes = identify_ros(node, drive_fqn, cfg, timeout=a.timeout, delay_s=delay_s,
                                               band_factor=a.band, max_residual=a.max_residual,
                                               on_point=ident._TablePrinter(), on_drive=on_drive,
                                               resonances=not a.no_resonances)
    except ident.IdentificationError as exc:
        if a.plot and exc.measurement is not None:
            ident.bode_plot(a.plot, exc.measurement, exc.fit, title=ident._wrap(f"REFUSED: {exc}"))
        print(f"error: identification refused: {exc}", file=sys.stderr)
        return 2
    except (DriveError, TimeoutError, ValueError, P.ParameterError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    elapsed = time.perf_counter() - t0
    ident.print_fit(fit)
    if modes is not None:
        print("resonances above the fit: " + (", ".join(f"{r.freq_hz:.1f} Hz (zeta {r.zeta:.4f})" for r in modes)
                                              or "none"))
    if a.output:
        ident.write_model_yaml(a.output, fit, meas, source=f"ROS drive {drive_fqn} ({drive.info.mode or 'drive'})",
                               resonances=modes)
        print(f"model written to {a.output}: load it with --params-file (controller), see the README's commissioning")
    if a.plot:
        ident.bode_plot(a.plot, meas, fit)
        print(f"Bode plot written to {a.plot}")
    print(f"({elapsed:.2f} s, {meas.total_samples} samples, {meas.total_samples / elapsed:.0f} samples/s, "
          f"{drive.duplicates} re-sent samples dropped)")
    late, missing = drive.faults if drive.faults is not None else (None, None)
    applied = "every sample" if not drive.without_effort else ("none" if not drive.with_effort else "some samples")
    if drive.info.mode != "lockstep":
        print(f"free-running drive: {drive.skipped} samples queued before the start skipped, "
              f"{late if late is not None else '?'} commands late, {missing if missing is not None else '?'} "
              f"samples held; applied voltage reported for {applied}"
              + (f" ({meas.record.deviations} samples not as commanded: accounted for)"
                 if meas.record is not None else ""))
    result = {**fit.as_dict(), "drive": drive_fqn, "mode": drive.info.mode, "elapsed_s": elapsed,
              "samples": meas.total_samples, "duplicates": drive.duplicates,
              "late_commands": late, "missing_commands": missing, "applied_reported": not drive.without_effort,
              "resonances": None if modes is None else [[r.freq_hz, r.zeta] for r in modes]}
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
