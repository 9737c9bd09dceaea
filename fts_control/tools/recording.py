"""Record the cell's topics (:mod:`fts_control.ros.topics`) into a rosbag2 folder, without a ROS install.

    python -m fts_control.tools.recording OUT_DIR [--scenario nominal] [--controller ilc_asmc] [--iterations 10]

:class:`BagRecorder` writes sqlite3 (default) or mcap through ``rosbags`` with the
ROS 2 Jazzy typestore.  The per-sample JointState messages have a fixed layout, so
each topic's message is a template of the package's one JointState codec
(:class:`fts_control.ros.wire.JointStateWire`, the bytes the live nodes publish) and only the
stamp and the float64 slots are re-packed (about 1 us instead of about 10 us for building and
serializing a message object).

:func:`record_offline` runs the offline experiment's loop (the same order of
operations and the same classes as :func:`fts_control.tools.experiment.run`, which does
not hand the encoder reading to its callback) and records every sample, plus the
iteration boundary and the metrics at each iteration end.
"""
from __future__ import annotations

import argparse
import math
import struct
import sys
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from ..core.metrics import IterationMetrics
from ..ros.topics import DIAGNOSTIC_ARRAY, NAMES, TYPES, lengths, topic_name
from ..ros.wire import ENCAPSULATION, JointStateWire, encode

#: Bag custom_data key for the reference peak (m) that the % metrics divide by.
PEAK_KEY = "fts_control.reference_peak"
#: Bag custom_data key for the sample time (s).
SAMPLE_TIME_KEY = "fts_control.sample_time"
BAG_VERSION = 8          # rosbag2 metadata version written by ROS 2 Jazzy


def _header(typestore: Any, sec: int, nsec: int) -> Any:
    t = typestore.types
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="")


def _clock(t_ns: int) -> bytes:
    """rosgraph_msgs/Clock in CDR: the encapsulation header, then sec (int32) and nanosec (uint32)."""
    return ENCAPSULATION + _STAMP.pack(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


_STAMP = struct.Struct("<iI")


class BagRecorder:
    """Write the cell's topics (the topic table, :mod:`fts_control.ros.topics`) into a new rosbag2 folder ``path``.

    ``sample()`` once per 10 kHz sample: encoder and command every sample, spindle every
    ``spindle_divider``, controller_state every ``state_divider``, /clock every
    ``clock_divider`` samples, /diagnostics every ``diagnostics_divider`` samples and at
    each ``boundary()``.  ``omit`` names topics not to record (as in the contract).
    Stamps are integer nanoseconds of sim time; header.stamp = the bag's log time.
    """

    def __init__(self, path: str | Path, namespace: str = "", spindle_divider: int = 10, state_divider: int = 10,
                 *, clock_divider: int = 10, diagnostics_divider: int = 10_000, storage: str = "sqlite3",
                 omit: Iterable[str] = (), custom_data: Mapping[str, str] | None = None,
                 node_name: str = "offline_experiment") -> None:
        for name, d in (("spindle_divider", spindle_divider), ("state_divider", state_divider),
                        ("clock_divider", clock_divider), ("diagnostics_divider", diagnostics_divider)):
            if int(d) < 1:
                raise ValueError(f"{name} must be >= 1, got {d!r}")
        omit = set(omit)
        unknown = omit - set(TYPES)
        if unknown:
            raise ValueError(f"unknown topic(s) to omit: {sorted(unknown)}; the contract has {sorted(TYPES)}")
        plugins = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
        if storage not in plugins:
            raise ValueError(f"storage must be one of {sorted(plugins)}, got {storage!r}")
        self.path = Path(path)
        self.namespace = namespace
        self.spindle_divider, self.state_divider = int(spindle_divider), int(state_divider)
        self.clock_divider, self.diagnostics_divider = int(clock_divider), int(diagnostics_divider)
        self.node_name = node_name
        self.typestore = ts = get_typestore(Stores.ROS2_JAZZY)
        self.writer = Writer(self.path, version=BAG_VERSION, storage_plugin=plugins[storage])
        for key, value in (custom_data or {}).items():
            self.writer.set_custom_data(key, str(value))
        self.writer.open()
        self.conn: dict[str, Any] = {}
        for topic, typ in TYPES.items():
            if topic not in omit:
                self.conn[topic] = self.writer.add_connection(topic_name(namespace, topic), typ, typestore=ts)
        hot = ("encoder", "command", "spindle", "controller_state")
        self._tpl = {topic: JointStateWire(NAMES[topic], *lengths(topic)) for topic in hot}
        self._write = self.writer.write
        self._c = [self.conn.get(x) for x in hot + ("clock",)]
        self._p = [self._tpl[x].pack for x in hot] + [lambda t_ns, _values: _clock(t_ns)]
        self.samples = 0
        self.iteration = 0
        self.closed = False
        self._u_prev = 0.0         # the command of the sample before: on the DAC until this sample (lockstep)

    # -- per sample -----------------------------------------------------------
    def sample(self, k: int, t_ns: int, y_meas: float, y_true: float, theta: float, omega: float, y_d: float,
               u: float, eta_hat: float, sigma: float, u_ilc: float, x1_hat: float, x2_hat: float,
               u_applied: float | None = None) -> None:
        """Record sample k at sim time t_ns (SI values).

        ``u_applied``: the voltage on the DAC over the interval before sample k (the encoder's effort, as the
        drive reports it); None: the previous sample's ``u`` (a lockstep drive applies every command in turn).
        """
        if u_applied is None:
            u_applied = self._u_prev
        self._u_prev = u
        write = self._write
        c_enc, c_cmd, c_sp, c_st, c_clk = self._c
        p_enc, p_cmd, p_sp, p_st, p_clk = self._p
        if c_enc is not None:
            write(c_enc, t_ns, p_enc(t_ns, (y_meas, y_true, u_applied, u_applied)))
        if c_sp is not None and k % self.spindle_divider == 0:
            write(c_sp, t_ns, p_sp(t_ns, (theta, omega)))
        if c_cmd is not None:
            write(c_cmd, t_ns, p_cmd(t_ns, (y_d, u)))
        if c_st is not None and k % self.state_divider == 0:
            write(c_st, t_ns, p_st(t_ns, (eta_hat, sigma, u_ilc, x1_hat, x2_hat)))
        if c_clk is not None and k % self.clock_divider == 0:
            write(c_clk, t_ns, p_clk(t_ns, ()))
        if k % self.diagnostics_divider == 0:
            self.diagnostics(t_ns, "running", [("sample", str(k)), ("iteration", str(self.iteration + 1))])
        self.samples += 1

    # -- events ---------------------------------------------------------------
    def _joint_state(self, topic: str, t_ns: int, values: list[float]) -> None:
        conn = self.conn.get(topic)
        if conn is None:
            return
        self.writer.write(conn, t_ns, encode(t_ns, NAMES[topic], values))

    def boundary(self, iteration: int, revolution: int, t_ns: int, learn: bool = True) -> None:
        """Iteration ``iteration`` (1-based) ended; revolution ``revolution`` starts at t_ns (as the supervisor)."""
        # path_from -1: the offline run keeps its configured tool path
        self._joint_state("iteration_boundary", t_ns,
                          [float(iteration), float(revolution), 1.0 if learn else 0.0, -1.0])
        self.iteration = iteration
        self.diagnostics(t_ns, f"iteration {iteration} ended", [("iteration", str(iteration)),
                                                                 ("revolution", str(revolution))])

    def metrics(self, enc: IterationMetrics | None, true: IterationMetrics | None, t_ns: int) -> None:
        """The metrics of one iteration, from the encoder (``enc``) and the true position (``true``)."""
        ref = enc if enc is not None else true
        if ref is None:
            raise ValueError("metrics() needs at least one of enc, true")
        nan = math.nan
        self._joint_state("metrics", t_ns, [
            float(ref.iteration), float(ref.samples),
            enc.e_max_nm if enc else nan, enc.e_rms_nm if enc else nan,
            enc.e_max_pct if enc else nan, enc.e_rms_pct if enc else nan,
            true.e_max_nm if true else nan, true.e_rms_nm if true else nan])

    def diagnostics(self, t_ns: int, message: str, values: Iterable[tuple[str, str]] = (), level: int = 0) -> None:
        """One /diagnostics DiagnosticArray with this recorder's status (level 0 OK, 1 WARN, 2 ERROR)."""
        conn = self.conn.get("/diagnostics")
        if conn is None:
            return
        t = self.typestore.types
        sec, nsec = divmod(t_ns, 1_000_000_000)
        status = t["diagnostic_msgs/msg/DiagnosticStatus"](
            level=level, name=f"{self.namespace.strip('/') or 'fts'}: {self.node_name}", message=message,
            hardware_id="fts_sim", values=[t["diagnostic_msgs/msg/KeyValue"](key=k, value=v) for k, v in values])
        msg = t[DIAGNOSTIC_ARRAY](header=_header(self.typestore, sec, nsec), status=[status])
        self.writer.write(conn, t_ns, self.typestore.serialize_cdr(msg, DIAGNOSTIC_ARRAY, little_endian=True))

    def close(self) -> None:
        """Finish the bag (writes metadata.yaml); idempotent."""
        if not self.closed:
            self.closed = True
            self.writer.close()

    def __enter__(self) -> "BagRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def record_offline(p: Mapping[str, Any], iterations: int, path: str | Path, *, namespace: str = "",
                   storage: str = "sqlite3", spindle_divider: int = 10, state_divider: int = 10,
                   max_samples: int | None = None, omit: Iterable[str] = (),
                   ) -> list[tuple[IterationMetrics, IterationMetrics]]:
    """Run ``p['law']`` on the scenario ``p`` for ``iterations`` and record it into the bag ``path``.

    The loop is the one closed loop (:class:`fts_control.core.closed_loop.ClosedLoop`, the
    offline experiment's), so the true-position metrics are the experiment's to the last
    digit.  ``max_samples`` stops early (a truncated recording).  Returns, per completed
    iteration, (encoder metrics, true-position metrics).
    """
    from ..core.closed_loop import ClosedLoop

    loop = ClosedLoop(p)
    ts = float(p["sample_time"])
    out: list[tuple[IterationMetrics, IterationMetrics]] = []
    custom = {PEAK_KEY: repr(loop.controller.path.peak), SAMPLE_TIME_KEY: repr(ts),
              "fts_control.law": str(p["law"]), "fts_control.scenario": str(p.get("scenario", ""))}
    dac = loop.plant.dac
    with BagRecorder(path, namespace, spindle_divider, state_divider, storage=storage, omit=omit,
                     custom_data=custom) as rec:
        on_dac = [0.0]                # what the simulator node reports: the DAC's output of the previous command

        def on_sample(s, ctrl) -> None:
            st = ctrl.state()
            rec.sample(s.k, round(s.k * ts * 1e9), s.y_meas, s.y_true, s.theta, s.omega, s.yd, s.u,
                       st.eta_hat, st.sigma, st.u_ilc, st.x1_hat, st.x2_hat, on_dac[0])
            on_dac[0] = dac(s.u)

        for r in loop.run(iterations, on_sample, encoder_metrics=True, max_samples=max_samples):
            rec.boundary(r.iteration, r.revolution, r.t_ns)
            rec.metrics(r.encoder, r.true, r.t_ns)
            out.append((r.encoder, r.true))
    return out


def main(argv: list[str] | None = None) -> int:
    from ..core import params as P
    from ..core.metrics import header, row

    ap = argparse.ArgumentParser(prog="python -m fts_control.tools.recording", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="new rosbag2 folder (must not exist)")
    ap.add_argument("--scenario", default="nominal")
    ap.add_argument("--controller", default="ilc_asmc", choices=P.LAWS)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--profile", default="tuned")
    ap.add_argument("--namespace", default="")
    ap.add_argument("--storage", default="sqlite3", choices=("sqlite3", "mcap"))
    ap.add_argument("--max-samples", type=int, default=None, help="stop after this many samples (truncated bag)")
    a = ap.parse_args(argv)
    if Path(a.out).exists():
        print(f"error: {a.out} exists already; rosbag2 folders are never overwritten", file=sys.stderr)
        return 2
    try:
        p = P.load(a.scenario, a.profile, overrides={"law": a.controller})
    except (P.ParameterError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    res = record_offline(p, a.iterations, a.out, namespace=a.namespace, storage=a.storage,
                         max_samples=a.max_samples)
    dt = time.perf_counter() - t0
    print("true position:")
    print(header())
    for _, m in res:
        print(row(m))
    print(f"recorded {a.out} ({a.storage}) in {dt:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
