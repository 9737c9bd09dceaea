"""Report of a recorded run: per-iteration metrics and the paper's figures from a rosbag2 folder.

    python -m fts_control.report BAG_DIR [--out DIR] [--namespace NS] [--json] [--window S] [--peak M]
                                 [--no-figures]

Reads a sqlite3 or mcap rosbag2 folder (the topics of :mod:`fts_control.ros.topics`) with rosbags and the
ROS 2 Jazzy typestore; no ROS install needed.  The samples are the encoder messages
joined by stamp with the command messages (y_d, u).  Iterations are split at the
``iteration_boundary`` stamps when recorded, else at the spindle's theta wraps
(theta extrapolated per sample as theta + omega dt).  Metrics use
:class:`fts_control.core.metrics.ErrorAccumulator`, as the experiment and the supervisor do.

Prints the per-iteration table (encoder, the supervisor's recorded ``metrics`` and the
difference, the true position when ``fts_z_true`` is recorded) and, as its last line,
a JSON summary; ``--json`` prints one JSON object per iteration instead of the table.
Figures (PNG, in ``--out``, default ``<BAG_DIR>_report``): tracking over a short window
of the last iteration (Figs. 6-7), the error at iterations 2, 4, 6, 8, 10 (Fig. 8),
e_max and e_rms against iteration (Fig. 12), the control voltage and eta_hat.

Exit code 0: full report; 1: report with problems (a topic missing or of the wrong
type, iterations not separable, ...; each says what could not be computed);
2: not a usable bag (no such path, empty or non-bag directory, no contract topic).
"""
# Size: over 500 lines on purpose: reading a bag leniently (every problem named), splitting it into iterations, the
# table and the figures of one report.
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..core.metrics import ErrorAccumulator, IterationMetrics, header, row
from ..ros.topics import JOINT_STATE, NAMES, TOPICS, TYPES, topic_name
from ..ros.wire import JointStateWire
from .recording import PEAK_KEY, SAMPLE_TIME_KEY

TWO_PI = 2.0 * math.pi
DEFAULT_TS = 1e-4                           # contract: t_k = k * 1e-4 s
FIG8_ITERATIONS = (2, 4, 6, 8, 10)

#: Columns read from each JointState topic: (column, field, joint name).
COLUMNS: dict[str, list[tuple[str, str, str]]] = {
    "encoder": [("y", "position", "fts_z"), ("y_true", "position", "fts_z_true")],
    "spindle": [("theta", "position", "spindle"), ("omega", "velocity", "spindle")],
    "command": [("y_d", "position", "fts_piezo"), ("u", "effort", "fts_piezo")],
    **{k: [(n, "position", n) for n in NAMES[k]] for k in ("controller_state", "iteration_boundary", "metrics")},
}

#: What the report cannot do without a topic.
CONSEQUENCE = {
    "encoder": "no measured position: no tracking metrics (e_max, e_rms), no tracking or error figures",
    "command": "no reference y_d and no voltage u: no tracking metrics (e_max, e_rms), "
               "no tracking, error or control-voltage figures",
    "spindle": "no theta: iterations are split at the iteration_boundary stamps only",
    "spindle+iteration_boundary": "cannot split the samples into iterations: the whole recording is "
                                  "reported as one segment",
    "controller_state": "no eta_hat: no eta_hat figure",
    "iteration_boundary": "iterations are split at the spindle's theta wraps; "
                          "numbers count from the start of the recording",
    "metrics": "no supervisor metrics to compare with",
    "clock": "not needed by the report",
    "/diagnostics": "not needed by the report",
}
#: Topics whose absence degrades the report (exit code 1); the others are optional.
REQUIRED = ("encoder", "command", "controller_state")


class BagError(Exception):
    """The path is not a usable rosbag2 recording of the cell (exit code 2)."""


@dataclass
class Topic:
    name: str                       # absolute topic name
    t: np.ndarray                   # header stamps, int64 ns
    cols: dict[str, np.ndarray]     # SI values, NaN where a joint or field was absent


@dataclass
class BagData:
    path: Path
    storage: str
    namespace: str
    topics: dict[str, Topic]        # by contract name ('encoder', ..., 'clock')
    counts: dict[str, int]          # message count of every contract topic found with its type
    custom: dict[str, str]
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass
class Segment:
    """One iteration (or a part of one) of the sample timeline, samples [i0, i1)."""

    iteration: int
    i0: int
    i1: int
    status: str                     # complete | partial | unsplit | no samples
    reason: str = ""
    enc: IterationMetrics | None = None
    true: IterationMetrics | None = None
    sup: dict[str, float] | None = None

    @property
    def samples(self) -> int:
        return self.i1 - self.i0


@dataclass
class Report:
    data: BagData
    t: np.ndarray                   # sample stamps, int64 ns
    y: np.ndarray | None            # encoder, m
    y_true: np.ndarray | None       # true position, m
    y_d: np.ndarray | None          # reference, m
    u: np.ndarray | None            # command, V
    ts: float                       # sample time, s
    split: str                      # iteration_boundary | spindle | none
    segments: list[Segment]
    peak_source: str
    problems: list[str]
    notes: list[str]

    @property
    def exit_code(self) -> int:
        return 1 if self.problems else 0


# -- reading ------------------------------------------------------------------
def _storage_target(path: Path, notes: list[str]) -> Path:
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_file():
        if path.suffix in (".db3", ".mcap"):
            return path
        raise BagError(f"{path} is not a rosbag2 folder (nor a .db3 or .mcap storage file)")
    if (path / "metadata.yaml").exists():
        return path
    files = sorted([*path.glob("*.db3"), *path.glob("*.mcap")])
    if len(files) == 1:
        notes.append(f"{path} has no metadata.yaml (a recording that was not closed?): "
                     f"reading {files[0].name} directly")
        return files[0]
    if files:
        raise BagError(f"{path} has no metadata.yaml and several storage files "
                       f"({', '.join(f.name for f in files)}): cannot tell their order")
    empty = not any(path.iterdir())
    raise BagError(f"{path} is {'an empty directory' if empty else 'not a rosbag2 folder'}: "
                   "no metadata.yaml and no .db3 or .mcap storage file")


def _detect_namespace(topics: Sequence[str], namespace: str | None) -> str:
    if namespace is not None:
        return namespace.strip("/")
    found = set()
    for name in topics:
        for rel in NAMES:
            if name == f"/{rel}":
                found.add("")
            elif name.endswith(f"/{rel}"):
                found.add(name[1:-len(rel) - 1])
    if not found:
        raise BagError(f"no topic of the cell's contract ({', '.join(NAMES)}) in any namespace; "
                       f"the bag has: {', '.join(sorted(topics)) or 'no topics'}")
    if len(found) > 1:
        raise BagError(f"topics of several cells ({', '.join(repr(f) for f in sorted(found))}): "
                       "choose one with --namespace")
    return found.pop()


def load_bag(path: str | Path, namespace: str | None = None) -> BagData:
    """Read the contract topics of the cell in ``namespace`` (auto-detected when None)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    notes: list[str] = []
    problems: list[str] = []
    target = _storage_target(path, notes)
    try:
        reader = Reader(target)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - any failure to open is "not a usable bag"
        raise BagError(f"cannot open {path} as a rosbag2 bag: {exc}") from None
    try:
        if reader.message_count == 0:
            raise BagError(f"{path}: the bag contains no messages")
        by_topic: dict[str, list[Any]] = {}
        for c in reader.connections:
            by_topic.setdefault(c.topic, []).append(c)
        ns = _detect_namespace(list(by_topic), namespace)
        if target.is_file():
            storage = target.suffix.lstrip(".").replace("db3", "sqlite3")
        else:
            storage = "mcap" if any(target.glob("*.mcap")) else "sqlite3"
        wanted, counts, missing = {}, {}, {}
        for key, typ in TYPES.items():
            name = topic_name(ns, key)
            conns = by_topic.pop(name, [])
            good = [c for c in conns if c.msgtype == typ]
            for c in conns:
                if c.msgtype != typ:
                    problems.append(f"topic {name} has message type {c.msgtype}, expected {typ}: ignored"
                                    + ("" if good else f" ({CONSEQUENCE[key]})"))
            if not conns:
                missing[key] = f"topic {name} is missing"
            elif good:
                counts[key] = sum(c.msgcount for c in good)
                if counts[key] == 0:
                    missing[key] = f"topic {name} has no messages"
                if key in COLUMNS:
                    for c in good:
                        wanted[c.id] = key
        split_keys = ("spindle", "iteration_boundary")
        both = all(k in missing or k not in counts for k in split_keys)
        for key, what in missing.items():
            if key in split_keys and both:
                continue
            (problems if key in REQUIRED else notes).append(f"{what}: {CONSEQUENCE[key]}")
        if both:
            what = " and ".join(missing.get(k, f"topic {topic_name(ns, k)} is unusable") for k in split_keys)
            problems.append(f"{what}: {CONSEQUENCE['spindle+iteration_boundary']}")
        unused = {topic_name(ns, t.name) for t in TOPICS if t.name not in TYPES}   # in the contract, not read
        for name, conns in sorted(by_topic.items()):
            if name in unused:
                continue
            notes.append(f"topic {name} ({', '.join(c.msgtype for c in conns)}) is not in the contract: ignored")
        if not wanted:
            raise BagError(f"{path}: no usable topic of the cell's contract in namespace "
                           f"{('/' + ns) if ns else '/'}" + (f" ({'; '.join(problems)})" if problems else ""))
        typestore = get_typestore(Stores.ROS2_JAZZY)
        try:
            topics = _read_joint_states(reader, typestore, wanted, ns, problems, notes)
        except Exception as exc:  # noqa: BLE001 - a damaged storage file
            raise BagError(f"cannot read the messages of {path}: {exc}") from None
        custom = getattr(getattr(reader.storage, "metadata", None), "custom", None) or {}
    finally:
        reader.close()
    return BagData(path, storage, ns, topics, counts, {str(k): str(v) for k, v in custom.items()},
                   problems, notes)


def _fast_reader(typestore: Any, key: str, msg: Any) -> tuple[Any, list[int | None]] | None:
    """A template for messages laid out like ``msg`` (the recorder's layout) and the slot of each column."""
    names = tuple(msg.name)
    n = len(names)
    lens = {f: len(getattr(msg, f)) for f in ("position", "velocity", "effort")}
    if msg.header.frame_id or any(v not in (0, n) for v in lens.values()):
        return None
    fields = [f for f in ("position", "velocity", "effort") if lens[f] == n and n]
    tpl = JointStateWire(names, *(lens[f] for f in ("position", "velocity", "effort")))
    slots = [fields.index(fld) * n + names.index(joint) if fld in fields and joint in names else None
             for _, fld, joint in COLUMNS[key]]
    return tpl, slots


def _lenient(typestore: Any, raw: bytes | memoryview) -> Any:
    """A JointState from CDR followed by extra bytes (rosbags' own check refuses those), or None."""
    raw = bytes(raw)
    if len(raw) < 4 or raw[:2] not in (b"\x00\x00", b"\x00\x01"):
        return None
    msgdef = typestore.get_msgdef(JOINT_STATE)
    func = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
    try:
        return func(raw[4:], 0, msgdef.cls, typestore)[0]
    except Exception:  # noqa: BLE001 - really corrupt
        return None


def _read_joint_states(reader: Any, typestore: Any, wanted: dict[int, str], ns: str,
                       problems: list[str], notes: list[str]) -> dict[str, Topic]:
    """Stamps and columns of the JointState topics; messages of the recorder's fixed layout are
    unpacked by a template (checked byte for byte), any other layout goes through the typestore."""
    conns = [c for c in reader.connections if c.id in wanted]
    stamps: dict[str, list[int]] = {k: [] for k in set(wanted.values())}
    values: dict[str, list[list[float]]] = {k: [] for k in stamps}
    index_cache: dict[tuple[str, tuple[str, ...]], list[tuple[str, int | None]]] = {}
    fast: dict[int, Any] = {}
    bad: dict[str, int] = {}
    padded: dict[str, int] = {}
    nan = math.nan
    deserialize = typestore.deserialize_cdr
    for conn, _, raw in reader.messages(connections=conns):
        key = wanted[conn.id]
        f = fast.get(conn.id)
        if f is not None:
            got = f[0].unpack(raw)
            if got is not None:
                stamps[key].append(got[0])
                vals = got[1]
                values[key].append([nan if j is None else vals[j] for j in f[1]])
                continue
        try:
            msg = deserialize(raw, JOINT_STATE)
        except Exception:  # noqa: BLE001 - a corrupt message: count it, go on
            msg = _lenient(typestore, raw)
            if msg is None:
                bad[key] = bad.get(key, 0) + 1
                continue
            padded[key] = padded.get(key, 0) + 1
        if conn.id not in fast:
            fast[conn.id] = _fast_reader(typestore, key, msg)
        names = tuple(msg.name)
        idx = index_cache.get((key, names))
        if idx is None:
            idx = [(fld, names.index(joint) if joint in names else None) for _, fld, joint in COLUMNS[key]]
            index_cache[(key, names)] = idx
        row_: list[float] = []
        for fld, i in idx:
            arr = getattr(msg, fld)
            if i is None or i >= len(arr):
                row_.append(nan)
            else:
                row_.append(float(arr[i]))
        st = msg.header.stamp
        stamps[key].append(st.sec * 1_000_000_000 + st.nanosec)
        values[key].append(row_)
    for key, n in bad.items():
        problems.append(f"topic {topic_name(ns, key)}: {n} message(s) could not be deserialized as {JOINT_STATE}")
    for key, n in padded.items():
        notes.append(f"topic {topic_name(ns, key)}: {n} message(s) with extra bytes after the CDR payload: read anyway")
    out = {}
    for key in stamps:
        t = np.asarray(stamps[key], dtype=np.int64)
        v = np.asarray(values[key], dtype=np.float64).reshape(len(t), len(COLUMNS[key]))
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        t, first = np.unique(t, return_index=True)
        if len(first) < len(order):
            notes.append(f"topic {topic_name(ns, key)}: {len(order) - len(first)} duplicate stamp(s), "
                         "first message kept")
        v = v[first]
        for j, (_, fld, joint) in enumerate(COLUMNS[key]):
            n_absent = int(np.isnan(v[:, j]).sum())
            if n_absent and key not in ("controller_state", "metrics"):      # NaN is a value there
                notes.append(f"topic {topic_name(ns, key)}: {n_absent} message(s) without {fld} of '{joint}'")
        out[key] = Topic(topic_name(ns, key), t, {c: v[:, j] for j, (c, _, _) in enumerate(COLUMNS[key])})
    return out


# -- analysis -----------------------------------------------------------------
def _accumulate(e: np.ndarray, yd: np.ndarray, iteration: int, peak: float | None) -> IterationMetrics:
    acc = ErrorAccumulator()
    add = acc.add
    for a, b in zip(e.tolist(), yd.tolist()):
        add(a, b)
    return acc.result(iteration, peak)


def _wrap(theta: np.ndarray) -> np.ndarray:
    """Angles into [0, 2 pi); within 1e-9 rev of the index counts as past it (fts_control.core.spindle_phase.wrap)."""
    r = np.floor(theta / TWO_PI + 1e-9)
    theta = theta - r * TWO_PI
    return np.where(theta > 0.0, theta, 0.0)


def _col(topic: Topic | None, name: str) -> np.ndarray | None:
    if topic is None or len(topic.t) == 0:
        return None
    v = topic.cols[name]
    return v if np.isfinite(v).any() else None


def analyse(data: BagData, peak: float | None = None) -> Report:
    """Join the samples, split them into iterations and compute each iteration's metrics.

    The % metrics divide by ``peak`` (m) if given, else by the reference peak the
    recorder stored in the bag, else by max |y_d| of each iteration."""
    problems, notes = list(data.problems), list(data.notes)
    ns = data.namespace
    enc, cmd = data.topics.get("encoder"), data.topics.get("command")
    if enc is not None and len(enc.t) and _col(enc, "y") is None:
        problems.append(f"topic {enc.name} has no joint 'fts_z': no measured position, no tracking metrics")
    if enc is not None and cmd is not None and len(enc.t) and len(cmd.t):
        t, ie, ic = np.intersect1d(enc.t, cmd.t, assume_unique=True, return_indices=True)
        for tp, n in ((enc, len(enc.t) - len(t)), (cmd, len(cmd.t) - len(t))):
            if n:
                notes.append(f"{n} message(s) of {tp.name} have no partner of the same stamp: left out")
        y, y_true = enc.cols["y"][ie], enc.cols["y_true"][ie]
        y_d, u = cmd.cols["y_d"][ic], cmd.cols["u"][ic]
    elif enc is not None and len(enc.t):
        t, y, y_true, y_d, u = enc.t, enc.cols["y"], enc.cols["y_true"], None, None
    elif cmd is not None and len(cmd.t):
        t, y, y_true, y_d, u = cmd.t, None, None, cmd.cols["y_d"], cmd.cols["u"]
    else:
        t, y, y_true, y_d, u = np.zeros(0, dtype=np.int64), None, None, None, None
    y = y if y is not None and np.isfinite(y).any() else None
    if y_true is not None and not np.isfinite(y_true).any():
        notes.append(f"topic {topic_name(ns, 'encoder')} has no joint 'fts_z_true': no true-position metrics")
        y_true = None
    n = len(t)

    if SAMPLE_TIME_KEY in data.custom:
        ts = float(data.custom[SAMPLE_TIME_KEY])
    elif n > 1:
        ts = float(np.median(np.diff(t))) * 1e-9
    else:
        ts = DEFAULT_TS
    if peak is not None:
        peak_source = f"reference peak {peak * 1e6:g} um (--peak)"
    elif PEAK_KEY in data.custom:
        peak = float(data.custom[PEAK_KEY])
        peak_source = "recorded reference peak"
    else:
        peak_source = "max |y_d| of each iteration"

    # theta per sample, extrapolated from the last spindle message
    sp = data.topics.get("spindle")
    theta = omega = None
    theta_next = 0.0
    if sp is not None and n and _col(sp, "theta") is not None and _col(sp, "omega") is not None:
        j = np.clip(np.searchsorted(sp.t, t, side="right") - 1, 0, len(sp.t) - 1)
        omega = sp.cols["omega"][j]
        dt = (t - sp.t[j]) * 1e-9
        theta = np.where(dt == 0.0, sp.cols["theta"][j], _wrap(sp.cols["theta"][j] + omega * dt))
        # the sample after the last one: does the spindle pass its index there?
        theta_next = float(_wrap(np.array([theta[-1] + omega[-1] * ts]))[0])
    wraps = np.nonzero(theta[1:] < theta[:-1] - math.pi)[0] + 1 if theta is not None else None

    # does the first sample start an iteration (the spindle just wrapped, or sim time 0)?
    starts_at_wrap = bool(theta[0] < omega[0] * ts) if theta is not None else bool(n and t[0] == 0)
    first_number = 1 if starts_at_wrap else 0
    cuts: list[tuple[int, int]] = []           # (first sample of the next iteration, iteration that ended)
    start_cut = False                          # a boundary stamped at the first sample
    bnd = data.topics.get("iteration_boundary")
    if bnd is not None and len(bnd.t):
        split = "iteration_boundary"
        idx = np.searchsorted(t, bnd.t, side="left")
        cuts = [(int(i), int(k)) for i, k in zip(idx, bnd.cols["iteration"]) if math.isfinite(k)]
        # a boundary at or before the first sample (e.g. latched): the first sample starts the
        # iteration only if the boundary is stamped with it
        start_cut = bool(n) and bool(np.any(np.abs(bnd.t - t[0]) * 1e-9 < 0.5 * ts))
        for (_, a), (_, b) in zip(cuts, cuts[1:]):
            if b != a + 1:
                problems.append(f"iteration_boundary numbers jump from {a} to {b}")
        if wraps is not None:
            inner = {i for i, _ in cuts if 0 < i < n}
            if inner != set(wraps.tolist()):
                problems.append(f"iteration_boundary stamps and spindle wraps disagree "
                                f"({len(inner)} vs {len(wraps)} inside the recording): using iteration_boundary")
    elif wraps is not None:
        split = "spindle"
        cuts = [(int(i), first_number + k) for k, i in enumerate(wraps.tolist())]
    else:
        split = "none"
        if n and not any("cannot split" in m for m in problems):
            problems.append(f"neither {topic_name(ns, 'spindle')} (theta, omega) nor "
                            f"{topic_name(ns, 'iteration_boundary')} is usable: "
                            f"{CONSEQUENCE['spindle+iteration_boundary']}")

    segments: list[Segment] = []
    if n and split == "none":
        segments.append(Segment(0, 0, n, "unsplit", "the whole recording, not split into iterations"))
    elif n:
        bounds = [(0, None), *cuts, (n, None)]
        for (a, _), (b, ended) in zip(bounds, bounds[1:]):
            if b <= a:
                continue
            if ended is None:           # after the last cut
                ended = cuts[-1][1] + 1 if cuts else first_number
            start_ok = a > 0 or start_cut or starts_at_wrap
            end_ok = b < n or any(i >= n for i, _ in cuts) or (
                theta is not None and theta_next < theta[-1] - math.pi)
            reasons = []
            if not start_ok:
                reasons.append("the recording starts inside it")
            if not end_ok:
                reasons.append("the recording ends inside it")
            missing = int(round((t[b - 1] - t[a]) * 1e-9 / ts)) + 1 - (b - a)
            if missing > 0:
                reasons.append(f"{missing} sample(s) missing")
            segments.append(Segment(ended, a, b, "partial" if reasons else "complete", "; ".join(reasons)))

    for s in segments:
        sl = slice(s.i0, s.i1)
        if y_d is not None and y is not None:
            s.enc = _accumulate(y[sl] - y_d[sl], y_d[sl], s.iteration, peak)
        if y_d is not None and y_true is not None and np.isfinite(y_true[sl]).all():
            s.true = _accumulate(y_true[sl] - y_d[sl], y_d[sl], s.iteration, peak)
        if s.status == "partial":
            notes.append(f"iteration {s.iteration} is partial ({s.samples} samples: {s.reason})")

    met = data.topics.get("metrics")
    if met is not None and len(met.t):
        by_it = {}
        for j in range(len(met.t)):
            rec = {k: float(v[j]) for k, v in met.cols.items()}
            if math.isfinite(rec["iteration"]):
                by_it[int(rec["iteration"])] = rec
        seen = {s.iteration for s in segments if s.status != "unsplit"}
        for s in segments:
            if s.status != "unsplit":
                s.sup = by_it.get(s.iteration)
        for it in sorted(set(by_it) - seen):
            segments.append(Segment(it, 0, 0, "no samples", "only the supervisor's metrics", sup=by_it[it]))
        segments.sort(key=lambda s: (s.iteration, s.i0))
    return Report(data, t, y, y_true, y_d, u, ts, split, segments, peak_source, problems, notes)


# -- output -------------------------------------------------------------------
def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else x


def segment_dict(s: Segment, rep: Report) -> dict[str, Any]:
    """One iteration as a flat JSON-able dict (SI stamps, metrics in nm and %; None when not available)."""
    d: dict[str, Any] = {"iteration": s.iteration, "samples": s.samples, "status": s.status}
    if s.reason:
        d["reason"] = s.reason
    if s.samples:
        d["start_s"] = float(rep.t[s.i0]) * 1e-9
        d["end_s"] = float(rep.t[s.i1 - 1]) * 1e-9
    for tag, m in (("", s.enc), ("_true", s.true)):
        for k in ("e_max_nm", "e_rms_nm", "e_max_pct", "e_rms_pct"):
            d[k.replace("_nm", f"{tag}_nm").replace("_pct", f"{tag}_pct")] = _num(getattr(m, k)) if m else None
    if s.sup is not None:
        for k, v in s.sup.items():
            if k != "iteration":
                d[f"supervisor_{k}"] = _num(v)
        for k in ("e_max_nm", "e_rms_nm", "e_max_true_nm", "e_rms_true_nm"):
            a, b = d.get(k), d.get(f"supervisor_{k}")
            d[f"diff_{k}"] = a - b if a is not None and b is not None else None
    return d


def _f(x: float | None, w: int, p: int = 2, pct: bool = False) -> str:
    if x is None or not math.isfinite(x):
        return f"{'-':>{w}}"
    return f"{x:>{w - 1}.{p}f}%" if pct else f"{x:>{w}.{p}f}"


def print_table(rep: Report, file: Any = None) -> None:
    file = file or sys.stdout
    d = rep.data
    n_complete = sum(s.status == "complete" for s in rep.segments)
    n_seg = sum(s.samples > 0 for s in rep.segments)
    print(f"bag {d.path} ({d.storage}), namespace {('/' + d.namespace) if d.namespace else '/ (none)'}: "
          f"{len(rep.t)} samples, Ts {rep.ts * 1e6:g} us, {n_seg} iteration(s) ({n_complete} complete), "
          f"split by {rep.split}; % of the {rep.peak_source}", file=file)
    have_sup = any(s.sup is not None for s in rep.segments)
    blocks = [("encoder (fts_z) - y_d", "enc", ("e_max_nm", "e_rms_nm"))]
    if any(s.true is not None for s in rep.segments):
        blocks.append(("true position (fts_z_true) - y_d", "true", ("e_max_true_nm", "e_rms_true_nm")))
    if not any(s.enc is not None for s in rep.segments):
        print("no tracking metrics from the samples (see the problems below)", file=file)
        blocks = blocks[1:]
    for title, attr, sup_keys in blocks:
        print(f"{title}:", file=file)
        extra = f" {'samples':>7} {'status':<10}"
        if have_sup:
            extra += f" | {'sup e_max':>9} {'sup e_rms':>9} {'d e_max':>8} {'d e_rms':>8}"
        print(header() + extra, file=file)
        for s in rep.segments:
            m = getattr(s, attr)
            base = row(m) if m is not None else f"{s.iteration:>4d} {'-':>10} {'-':>8} {'-':>10} {'-':>8}"
            line = base + f" {s.samples:>7d} {s.status:<10}"
            if have_sup:
                sup = s.sup or {}
                a, b = (sup.get(k) for k in sup_keys)
                da = m.e_max_nm - a if m is not None and a is not None else None
                db = m.e_rms_nm - b if m is not None and b is not None else None
                line += f" | {_f(a, 9)} {_f(b, 9)} {_f(da, 8, 3)} {_f(db, 8, 3)}"
            print(line, file=file)
    if not blocks and have_sup:
        print("supervisor metrics (metrics topic):", file=file)
        print(f"{'iter':>4} {'e_max nm':>10} {'e_max %':>8} {'e_rms nm':>10} {'e_rms %':>8} "
              f"{'e_max_true':>10} {'e_rms_true':>10}", file=file)
        for s in rep.segments:
            if s.sup:
                g = s.sup.get
                print(f"{s.iteration:>4d} {_f(g('e_max_nm'), 10)} {_f(g('e_max_pct'), 8, 3, True)} "
                      f"{_f(g('e_rms_nm'), 10)} {_f(g('e_rms_pct'), 8, 3, True)} "
                      f"{_f(g('e_max_true_nm'), 10)} {_f(g('e_rms_true_nm'), 10)}", file=file)


# -- figures ------------------------------------------------------------------
def _figure(title: str, rows: int = 1, sharex: bool = True) -> tuple[Any, Any]:
    from matplotlib.figure import Figure
    fig = Figure(figsize=(8.0, 4.5 if rows == 1 else 6.0), layout="constrained")
    axes = fig.subplots(rows, 1, sharex=sharex and rows > 1, squeeze=False)[:, 0]
    fig.suptitle(title)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, axes


def _label(s: Segment) -> str:
    return f"iteration {s.iteration}" + (" (partial)" if s.status == "partial" else "")


def build_figures(rep: Report, window: float = 0.05) -> tuple[dict[str, Any], list[str]]:
    """matplotlib Figures by file stem, and why any figure was left out."""
    figs: dict[str, Any] = {}
    skipped: list[str] = []
    segs = [s for s in rep.segments if s.samples]
    t = rep.t * 1e-9 if len(rep.t) else rep.t.astype(float)
    y_meas = rep.y if rep.y is not None else rep.y_true

    if rep.y_d is not None and y_meas is not None and segs:
        done = [s for s in segs if s.status in ("complete", "unsplit")]
        s = (done or segs)[-1]
        i1 = s.i0 + max(2, min(s.samples, int(round(window / rep.ts))))
        i1 = min(i1, s.i1)
        sl = slice(s.i0, i1)
        fig, (ax, ax_e) = _figure(f"Tracking of the reference, {_label(s)}: first {(i1 - s.i0) * rep.ts * 1e3:.0f} ms",
                                  rows=2, sharex=False)
        ax.plot(t[sl], rep.y_d[sl] * 1e6, "k--", lw=1.2, label="reference y_d")
        if rep.y is not None:
            ax.plot(t[sl], rep.y[sl] * 1e6, lw=0.9, label="encoder y (fts_z)")
            ax_e.plot(t[sl], (rep.y[sl] - rep.y_d[sl]) * 1e9, lw=0.8, label="encoder y - y_d")
        if rep.y_true is not None:
            ax.plot(t[sl], rep.y_true[sl] * 1e6, lw=0.9, alpha=0.8, label="true position (fts_z_true)")
            ax_e.plot(t[sl], (rep.y_true[sl] - rep.y_d[sl]) * 1e9, lw=0.8, label="true position - y_d")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("position (µm)")
        ax.legend(loc="upper right", fontsize=8)
        ax_e.set_xlabel("time (s)")
        ax_e.set_ylabel("tracking error (nm)")
        ax_e.legend(loc="upper right", fontsize=8)
        figs["tracking"] = fig
    else:
        skipped.append("tracking: needs encoder and command samples")

    if rep.y_d is not None and y_meas is not None and segs:
        chosen = [s for s in segs if s.iteration in FIG8_ITERATIONS]
        if not chosen:
            step = max(1, len(segs) // 5)
            chosen = segs[::step][:5]
        src = "encoder" if rep.y is not None else "true position"
        fig, (ax,) = _figure(f"Tracking error at iteration{'s' if len(chosen) > 1 else ''} "
                             f"{', '.join(str(s.iteration) for s in chosen)} ({src})")
        for s in chosen:
            sl = slice(s.i0, s.i1)
            ax.plot(t[sl] - t[s.i0], (y_meas[sl] - rep.y_d[sl]) * 1e9, lw=0.6, label=_label(s))
        ax.set_xlabel("time within the iteration (s)")
        ax.set_ylabel("tracking error (nm)")
        ax.legend(loc="upper right", fontsize=8)
        figs["error_iterations"] = fig
    else:
        skipped.append("error_iterations: needs encoder and command samples")

    done = [s for s in rep.segments if s.status == "complete"]
    sup = [s for s in rep.segments if s.sup is not None]
    if any(s.enc or s.true for s in done) or sup:
        fig, (ax,) = _figure("Tracking error against the iteration number")
        for attr, style, colours, name in (("enc", "-", ("C3", "C0"), "encoder"),
                                           ("true", "--", ("C1", "C2"), "true position")):
            pts = [(s.iteration, getattr(s, attr)) for s in done if getattr(s, attr) is not None]
            if pts:
                it = [p[0] for p in pts]
                ax.plot(it, [p[1].e_max_nm for p in pts], "o" + style, color=colours[0], ms=5,
                        label=f"e_max, {name}")
                ax.plot(it, [p[1].e_rms_nm for p in pts], "s" + style, color=colours[1], ms=5,
                        label=f"e_rms, {name}")
        part = [s for s in rep.segments if s.status == "partial" and s.enc is not None]
        if part:
            ax.plot([s.iteration for s in part], [s.enc.e_max_nm for s in part], "o", mfc="none", color="C3",
                    label="e_max, partial iteration")
            ax.plot([s.iteration for s in part], [s.enc.e_rms_nm for s in part], "s", mfc="none", color="C0",
                    label="e_rms, partial iteration")
        if sup:
            ax.plot([s.iteration for s in sup], [s.sup["e_max_nm"] for s in sup], "x", color="k", ms=8,
                    label="e_max, supervisor")
            ax.plot([s.iteration for s in sup], [s.sup["e_rms_nm"] for s in sup], "+", color="k", ms=8,
                    label="e_rms, supervisor")
        from matplotlib.ticker import MaxNLocator
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("iteration")
        ax.set_ylabel("error (nm)")
        ax.set_yscale("log")
        ax.legend(loc="upper right", fontsize=8)
        figs["metrics_vs_iteration"] = fig
    else:
        skipped.append("metrics_vs_iteration: no complete iteration with metrics and no supervisor metrics")

    if rep.u is not None and len(t):
        fig, (ax, ax_w) = _figure("Control voltage (DAC command)", rows=2, sharex=False)
        ax.plot(t, rep.u, lw=0.4, label="u, whole recording")
        for s in segs[1:]:
            ax.axvline(t[s.i0], color="0.5", lw=0.6, ls=":")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("control voltage u (V)")
        ax.legend(loc="upper right", fontsize=8)
        s = ([s for s in segs if s.status in ("complete", "unsplit")] or segs or [None])[-1]
        i0 = s.i0 if s is not None else 0
        i1 = min(len(t), i0 + max(2, int(round(window / rep.ts))))
        ax_w.plot(t[i0:i1], rep.u[i0:i1], lw=0.9, label=f"u, {_label(s) if s else 'start'}: first "
                  f"{(i1 - i0) * rep.ts * 1e3:.0f} ms")
        ax_w.set_xlabel("time (s)")
        ax_w.set_ylabel("control voltage u (V)")
        ax_w.legend(loc="upper right", fontsize=8)
        figs["control_voltage"] = fig
    else:
        skipped.append("control_voltage: needs the command topic")

    st = rep.data.topics.get("controller_state")
    if st is not None and len(st.t):
        fig, (ax,) = _figure("Adaptive switching gain eta_hat")
        eta = st.cols["eta_hat"]
        ax.plot(st.t * 1e-9, eta, lw=0.9, label="eta_hat")
        if not np.isfinite(eta).any():
            ax.text(0.5, 0.5, "eta_hat not defined for this law", transform=ax.transAxes, ha="center")
            if st.t[-1] > st.t[0]:
                ax.set_xlim(st.t[0] * 1e-9, st.t[-1] * 1e-9)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("eta_hat (m/s²)")
        ax.legend(loc="lower right", fontsize=8)
        figs["eta_hat"] = fig
    else:
        skipped.append("eta_hat: needs the controller_state topic")
    return figs, skipped


def save_figures(figs: dict[str, Any], out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in figs.items():
        p = out / f"{name}.png"
        fig.savefig(p, dpi=110)
        paths.append(p)
    return paths


def summary(rep: Report, figures: Sequence[Path] = ()) -> dict[str, Any]:
    done = [s for s in rep.segments if s.status == "complete"]
    last = segment_dict(done[-1], rep) if done else None
    return {"summary": True, "bag": str(rep.data.path), "storage": rep.data.storage,
            "namespace": rep.data.namespace, "samples": int(len(rep.t)), "sample_time": rep.ts,
            "split": rep.split, "iterations": sum(s.samples > 0 for s in rep.segments),
            "complete": [s.iteration for s in done],
            "partial": [s.iteration for s in rep.segments if s.status == "partial"],
            "last_complete": last, "figures": [str(p) for p in figures],
            "problems": rep.problems, "notes": rep.notes, "exit_code": rep.exit_code}


def _have_matplotlib() -> bool:
    """Figures are optional: without matplotlib the report still writes its table."""
    import importlib.util
    return importlib.util.find_spec("matplotlib") is not None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fts_control.tools.report", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag", help="rosbag2 folder (sqlite3 or mcap)")
    ap.add_argument("--out", help="directory for the PNG figures (default: <BAG_DIR>_report)")
    ap.add_argument("--namespace", help="the cell's namespace (default: detected from the topics)")
    ap.add_argument("--json", action="store_true", help="one JSON object per iteration, then the summary")
    ap.add_argument("--window", type=float, default=0.05, help="tracking figure window, s (default 0.05)")
    ap.add_argument("--peak", type=float, help="reference peak, m, for the %% metrics (default: the one "
                    "recorded in the bag's custom_data, else max |y_d| of each iteration)")
    ap.add_argument("--no-figures", action="store_true")
    a = ap.parse_args(argv)
    if a.peak is not None and not (math.isfinite(a.peak) and a.peak > 0):
        ap.error("--peak must be a positive length in m")
    try:
        data = load_bag(a.bag, a.namespace)
    except BagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rep = analyse(data, a.peak)
    for msg in rep.problems:
        print(f"problem: {msg}", file=sys.stderr)
    for msg in rep.notes:
        print(f"note: {msg}", file=sys.stderr)
    paths: list[Path] = []
    if not a.no_figures and not _have_matplotlib():
        print("note: figures skipped: matplotlib is not installed (pip install matplotlib, or "
              "apt install python3-matplotlib); the table is complete", file=sys.stderr)
    elif not a.no_figures:
        figs, skipped = build_figures(rep, a.window)
        bag = Path(a.bag.rstrip("/"))
        out = Path(a.out) if a.out else bag.with_name(bag.stem + "_report")
        paths = save_figures(figs, out)
        for msg in skipped:
            print(f"note: figure {msg}", file=sys.stderr)
    if a.json:
        for s in rep.segments:
            print(json.dumps(segment_dict(s, rep)))
    else:
        print_table(rep)
        if paths:
            print(f"figures: {', '.join(str(p) for p in paths)}")
    print(json.dumps(summary(rep, paths)))
    return rep.exit_code


if __name__ == "__main__":
    sys.exit(main())
