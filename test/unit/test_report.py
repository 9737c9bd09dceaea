"""Recording (fts_control.tools.recording) and report (fts_control.tools.report) of rosbag2 folders, no ROS install."""
import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from fts_control.core import params as P
from fts_control.core.metrics import ErrorAccumulator
from fts_control.ros.topics import NAMES, TYPES
from fts_control.ros.wire import JointStateWire
from fts_control.tools import report as R
from fts_control.tools.experiment import run
from fts_control.tools.recording import BagRecorder, record_offline

ITERATIONS = 4
SPR = 5000                      # samples per revolution: 120 rpm at 10 kHz
TS_NS = 100_000
UNIT = re.compile(r"\((nm|µm|V|m/s²|s)\)")
TS = get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture(scope="module")
def params():
    return P.load("nominal", overrides={"law": "ilc_asmc"})


@pytest.fixture(scope="module")
def recorded(params, tmp_path_factory):
    bag = tmp_path_factory.mktemp("rec") / "run"
    res = record_offline(params, ITERATIONS, bag)
    return bag, res


@pytest.fixture(scope="module")
def reported(recorded, tmp_path_factory):
    bag, _ = recorded
    out = tmp_path_factory.mktemp("fig")
    return bag, out, *_main([str(bag), "--out", str(out), "--json"])


def _main(argv):
    """Run the report CLI in-process; (exit code, JSON rows, summary, stderr)."""
    import contextlib
    import io
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        rc = R.main(argv)
    lines = [json.loads(x) for x in so.getvalue().splitlines() if x.startswith("{")]
    rows = [x for x in lines if not x.get("summary")]
    summ = [x for x in lines if x.get("summary")]
    return rc, rows, (summ[-1] if summ else None), se.getvalue()


def _bag_samples(bag):
    """(k, y_meas, y_true, y_d) from the bag, decoded by rosbags alone."""
    enc, cmd = {}, {}
    with Reader(bag) as r:
        conns = [c for c in r.connections if c.topic in ("/encoder", "/command")]
        for c, _, raw in r.messages(connections=conns):
            m = TS.deserialize_cdr(raw, c.msgtype)
            t = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            (enc if c.topic == "/encoder" else cmd)[t] = m.position
    ks = sorted(set(enc) & set(cmd))
    return ([t // TS_NS for t in ks], [float(enc[t][0]) for t in ks], [float(enc[t][1]) for t in ks],
            [float(cmd[t][0]) for t in ks])


def _synthetic(path, n, omit=(), start=0, boundary=None, **kw):
    """A recorder fed with a synthetic 40 Hz run of samples start..start+n-1 (a boundary at each
    revolution, written by ``boundary(rec, n, t_ns)`` if given)."""
    rec = BagRecorder(path, omit=omit, **kw)
    w = 4.0 * math.pi
    for k in range(start, start + n):
        t = k * 1e-4
        th = (w * t) % (2 * math.pi)
        if k and k % SPR == 0:
            (boundary or (lambda r, i, t_ns: r.boundary(i, i, t_ns)))(rec, k // SPR, k * TS_NS)
        yd = 2e-5 * math.sin(20 * th)
        rec.sample(k, k * TS_NS, yd + 1e-9, yd, th, w, yd, 0.1, 3.0, 0.0, 0.0, yd, 0.0)
    return rec


# -- recording ----------------------------------------------------------------
def test_template_serialization_is_the_typestore_s():
    """The recorder's fixed-layout messages are byte for byte what the typestore writes."""
    t = TS.types
    for names, fields, vals in ((("fts_z", "fts_z_true"), ("position", "effort"), [1.25e-6, -3e-9, 0.5, 0.5]),
                                (("fts_z", "fts_z_true"), ("position",), [1.25e-6, -3e-9]),
                                (("spindle",), ("position", "velocity"), [6.2, 12.566]),
                                (("fts_piezo",), ("position", "effort"), [2e-5, -9.75])):
        lens = [len(names) if f in fields else 0 for f in ("position", "velocity", "effort")]
        tpl = JointStateWire(names, *lens)
        arrays = {f: np.zeros(0) for f in ("position", "velocity", "effort")}
        for i, f in enumerate(fields):
            arrays[f] = np.array(vals[i * len(names):(i + 1) * len(names)])
        msg = t["sensor_msgs/msg/JointState"](
            header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=3, nanosec=123_400_000),
                                            frame_id=""), name=list(names), **arrays)
        ref = bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/JointState", little_endian=True))
        assert tpl.pack(3_123_400_000, vals) == ref
        assert tpl.unpack(ref) == (3_123_400_000, tuple(vals))       # the report's fast path
        other = JointStateWire(tuple(x.upper() for x in names), *lens).pack(3, vals)
        assert tpl.unpack(other) is None


def test_record_offline_mirrors_experiment_run(params, recorded):
    _, res = recorded
    ref = list(run(params, ITERATIONS))
    assert [m for _, m in res] == ref          # same loop: bit-identical true-position metrics


def test_bag_has_exactly_the_contract_topics(recorded):
    bag, _ = recorded
    with Reader(bag) as r:
        topics = {c.topic: (c.msgtype, c.msgcount) for c in r.connections}
        assert {t: v[0] for t, v in topics.items()} == {("/" + k).replace("//", "/"): v for k, v in TYPES.items()}
        n = ITERATIONS * SPR
        assert topics["/encoder"][1] == topics["/command"][1] == n
        assert topics["/spindle"][1] == topics["/controller_state"][1] == topics["/clock"][1] == n // 10
        assert topics["/iteration_boundary"][1] == topics["/metrics"][1] == ITERATIONS
        seen = set()
        for c, _, raw in r.messages(connections=[c for c in r.connections if c.msgtype.startswith("sensor")]):
            if c.topic not in seen:
                seen.add(c.topic)
                m = TS.deserialize_cdr(raw, c.msgtype)
                assert tuple(m.name) == NAMES[c.topic[1:]]
                assert len(m.position) == len(m.name)
                if c.topic == "/spindle":
                    assert len(m.velocity) == 1
                if c.topic == "/command":
                    assert len(m.effort) == 1
        assert len(seen) == len(NAMES)


# -- report on a full recording -----------------------------------------------
def test_report_metrics_equal_the_accumulator_and_experiment_run(params, recorded, reported):
    bag, res = recorded
    _, _, rc, rows, summ, err = reported
    assert rc == 0, err
    assert [r["iteration"] for r in rows] == list(range(1, ITERATIONS + 1))
    assert all(r["status"] == "complete" and r["samples"] == SPR for r in rows)
    ks, y, y_true, yd = _bag_samples(bag)
    peak = params["reference.amplitude"]
    ref = list(run(params, ITERATIONS))
    for it, r in enumerate(rows, start=1):
        acc = ErrorAccumulator()
        for k, a, b in zip(ks, y, yd):
            if k // SPR == it - 1:
                acc.add(a - b, b)
        m = acc.result(it, peak)
        assert r["e_max_nm"] == pytest.approx(m.e_max_nm, rel=1e-12)
        assert r["e_rms_nm"] == pytest.approx(m.e_rms_nm, rel=1e-12)
        assert r["e_max_pct"] == pytest.approx(m.e_max_pct, rel=1e-12)
        assert r["e_rms_pct"] == pytest.approx(m.e_rms_pct, rel=1e-12)
        assert r["e_max_nm"] == pytest.approx(res[it - 1][0].e_max_nm, rel=1e-12)
        t = ref[it - 1]
        assert r["e_max_true_nm"] == pytest.approx(t.e_max_nm, rel=1e-9)
        assert r["e_rms_true_nm"] == pytest.approx(t.e_rms_nm, rel=1e-9)
        assert r["e_rms_true_pct"] == pytest.approx(t.e_rms_pct, rel=1e-9)
        assert r["diff_e_rms_nm"] == 0.0 and r["diff_e_max_true_nm"] == 0.0    # the recorded supervisor metrics
    assert summ["complete"] == [1, 2, 3, 4] and summ["partial"] == [] and summ["problems"] == []


def test_split_at_spindle_wraps_equals_split_at_boundaries(recorded):
    bag, _ = recorded
    data = R.load_bag(bag)
    by_boundary = R.analyse(data)
    del data.topics["iteration_boundary"]
    by_spindle = R.analyse(data)
    assert by_spindle.split == "spindle"
    assert [(s.iteration, s.i0, s.i1, s.status, s.enc) for s in by_spindle.segments] == \
           [(s.iteration, s.i0, s.i1, s.status, s.enc) for s in by_boundary.segments]


def test_human_table_and_summary_line(recorded, tmp_path, capsys):
    bag, _ = recorded
    assert R.main([str(bag), "--no-figures"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "e_max nm" in out[2] and "sup e_rms" in out[2]
    assert re.match(r"\s+4\s+\d+\.\d\d\s+\d+\.\d{3}%", out[6])
    assert json.loads(out[-1])["summary"] is True


def test_figures_exist_with_units_titles_and_legends(recorded, reported):
    bag, out, *_ = reported
    names = {"tracking", "error_iterations", "metrics_vs_iteration", "control_voltage", "eta_hat"}
    for name in names:
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert png.stat().st_size > 15_000, name
    figs, skipped = R.build_figures(R.analyse(R.load_bag(bag)))
    assert set(figs) == names and not skipped
    for name, fig in figs.items():
        assert fig._suptitle is not None and fig._suptitle.get_text(), name
        for ax in fig.axes:
            assert UNIT.search(ax.get_ylabel()), (name, ax.get_ylabel())
            assert UNIT.search(ax.get_xlabel()) or ax.get_xlabel() == "iteration", (name, ax.get_xlabel())
            assert ax.get_legend() is not None, name
    labels = [t.get_text() for t in figs["error_iterations"].axes[0].get_legend().get_texts()]
    assert labels == ["iteration 2", "iteration 4"]


# -- robustness ---------------------------------------------------------------
def test_truncated_recording_reports_the_partial_iteration(params, tmp_path):
    bag = tmp_path / "trunc"
    record_offline(params, 2, bag, storage="mcap", namespace="fts_x", max_samples=SPR + 2500)
    rc, rows, summ, err = _main([str(bag), "--json", "--out", str(tmp_path / "fig")])
    assert rc == 0, err
    assert summ["namespace"] == "fts_x" and summ["storage"] == "mcap"
    assert [(r["iteration"], r["status"], r["samples"]) for r in rows] == [(1, "complete", SPR), (2, "partial", 2500)]
    assert "iteration 2 is partial (2500 samples: the recording ends inside it)" in err
    assert rows[1]["e_rms_nm"] > 0 and "supervisor_e_rms_nm" not in rows[1]
    assert summ["partial"] == [2] and (tmp_path / "fig" / "metrics_vs_iteration.png").exists()


def test_recording_without_metadata_is_read_from_its_storage_file(tmp_path):
    bag = tmp_path / "crashed"
    _synthetic(bag, 2 * SPR).close()
    (bag / "metadata.yaml").unlink()
    rc, rows, summ, err = _main([str(bag), "--json", "--no-figures"])
    assert rc == 0, err
    assert "has no metadata.yaml" in err and "crashed.db3" in err
    assert [r["status"] for r in rows] == ["complete", "complete"]


@pytest.mark.parametrize("omit, rc_expected, message, split", [
    (("spindle",), 0, "topic /spindle is missing: no theta: iterations are split at the iteration_boundary",
     "iteration_boundary"),
    (("iteration_boundary",), 0, "topic /iteration_boundary is missing: iterations are split at the spindle",
     "spindle"),
    (("spindle", "iteration_boundary"), 1, "cannot split the samples into iterations", "none"),
])
def test_missing_split_topics(params, recorded, tmp_path, omit, rc_expected, message, split):
    bag = tmp_path / "bag"
    record_offline(params, 2, bag, omit=omit)
    rc, rows, summ, err = _main([str(bag), "--json", "--no-figures"])
    assert rc == rc_expected and message in err and summ["split"] == split
    full = _main([str(recorded[0]), "--json", "--no-figures"])[1]
    if split == "none":
        assert rows[0]["status"] == "unsplit" and rows[0]["samples"] == 2 * SPR
        assert rows[0]["e_max_nm"] == pytest.approx(max(r["e_max_nm"] for r in full[:2]), rel=1e-12)
        assert [r["status"] for r in rows[1:]] == ["no samples", "no samples"]   # the supervisor's rows remain
    else:
        for a, b in zip(rows, full[:2]):
            assert (a["iteration"], a["status"], a["e_rms_nm"], a["e_max_true_nm"]) == \
                   (b["iteration"], b["status"], b["e_rms_nm"], b["e_max_true_nm"])


def test_missing_command_topic(params, tmp_path):
    bag = tmp_path / "nocmd"
    record_offline(params, 2, bag, omit=("command",))
    rc, rows, summ, err = _main([str(bag), "--json", "--out", str(tmp_path / "fig")])
    assert rc == 1
    assert "problem: topic /command is missing: no reference y_d and no voltage u: no tracking metrics" in err
    assert "figure tracking: needs encoder and command samples" in err
    assert [r["iteration"] for r in rows] == [1, 2] and rows[0]["e_rms_nm"] is None
    assert rows[1]["supervisor_e_rms_nm"] > 0                          # the rest is still reported
    assert {p.stem for p in (tmp_path / "fig").iterdir()} == {"metrics_vs_iteration", "eta_hat"}


def test_unknown_message_types(tmp_path):
    bag = tmp_path / "weird"
    rec = BagRecorder(bag, omit=("command", "spindle"))
    cmd = rec.writer.add_connection("/command", "std_msgs/msg/String", typestore=rec.typestore)
    sp = rec.writer.add_connection("/spindle", "my_msgs/msg/Weird", msgdef="int32 a", rihs01="RIHS01_" + "0" * 64)
    s = rec.typestore.serialize_cdr(rec.typestore.types["std_msgs/msg/String"](data="hello"), "std_msgs/msg/String")
    for k in range(SPR + 100):
        if k == SPR:
            rec.boundary(1, 1, k * TS_NS)
        rec.sample(k, k * TS_NS, 1e-9, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0)
        rec.writer.write(cmd, k * TS_NS, s)
    rec.writer.write(sp, 0, b"\x00\x01\x00\x00\x07\x00\x00\x00")
    rec.close()
    rc, rows, summ, err = _main([str(bag), "--json", "--out", str(tmp_path / "fig")])
    assert rc == 1
    assert ("topic /command has message type std_msgs/msg/String, expected sensor_msgs/msg/JointState: ignored "
            "(no reference y_d and no voltage u") in err
    assert "topic /spindle has message type my_msgs/msg/Weird, expected sensor_msgs/msg/JointState" in err
    assert [(r["iteration"], r["samples"]) for r in rows] == [(1, SPR), (2, 100)]   # split by the boundary
    assert rows[1]["status"] == "partial" and (tmp_path / "fig" / "eta_hat.png").exists()


def test_supervisor_style_boundaries_and_a_late_start(tmp_path):
    """The supervisor node announces iteration 0 at start and adds a 'learn' joint; a recording that
    starts late gets the latched boundary stamped before its first sample."""
    t = TS.types

    def announce(rec, n, t_ns):
        msg = t["sensor_msgs/msg/JointState"](
            header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=t_ns // 10**9,
                                                                                   nanosec=t_ns % 10**9),
                                            frame_id=""),
            name=["iteration", "revolution", "learn"], position=np.array([n, n, 1.0]),
            velocity=np.zeros(0), effort=np.zeros(0))
        rec.writer.write(rec.conn["iteration_boundary"], t_ns,
                         TS.serialize_cdr(msg, "sensor_msgs/msg/JointState"))

    for name, start, first in (("early", 0, "complete"), ("late", 1234, "partial")):
        bag = tmp_path / name
        rec = _synthetic(bag, 2 * SPR + 300 - start, start=start, boundary=announce)
        announce(rec, 0, 0)
        rec.close()
        rc, rows, summ, err = _main([str(bag), "--json", "--no-figures"])
        assert rc == 0, err
        assert [(r["iteration"], r["status"]) for r in rows] == [(1, first), (2, "complete"), (3, "partial")]
        assert rows[0]["samples"] == SPR - start and rows[2]["samples"] == 300
        if start:
            assert "iteration 1 is partial (3766 samples: the recording starts inside it)" in err


def test_padded_and_corrupt_messages(tmp_path):
    """Extra bytes after the CDR payload (as rclpy's serialize_message leaves) are read; garbage is counted."""
    bag = tmp_path / "padded"
    rec = _synthetic(bag, 0, omit=("encoder",))
    enc = rec.writer.add_connection("/encoder", "sensor_msgs/msg/JointState", typestore=rec.typestore)
    tpl = JointStateWire(NAMES["encoder"], 2)
    for k in range(SPR + 10):
        th = (4.0 * math.pi * k * 1e-4) % (2 * math.pi)
        if k == SPR:
            rec.boundary(1, 1, k * TS_NS)
        rec.sample(k, k * TS_NS, 0.0, 0.0, th, 4.0 * math.pi, 1e-6, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0)
        raw = tpl.pack(k * TS_NS, (1e-6 + 1e-9 * (k % 7), 1e-6)) + b"\xd3\x7f\x00\x00\xb0\x1a\xbf\x22"
        rec.writer.write(enc, k * TS_NS, raw if k != 3 else b"\x00\x01\x00\x00garbage")
    rec.close()
    rc, rows, summ, err = _main([str(bag), "--json", "--no-figures"])
    assert "topic /encoder: 1 message(s) could not be deserialized as sensor_msgs/msg/JointState" in err
    assert rc == 1
    assert rows[0]["samples"] == SPR - 1 and rows[0]["e_max_nm"] == pytest.approx(6.0)
    assert "1 sample(s) missing" in rows[0]["reason"]


def test_not_a_bag(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("hello")
    rc, _, _, err = _main([str(empty)])
    assert rc == 2 and "is an empty directory: no metadata.yaml and no .db3 or .mcap storage file" in err
    rc, _, _, err = _main([str(other)])
    assert rc == 2 and "is not a rosbag2 folder" in err
    rc, _, _, err = _main([str(tmp_path / "nothing")])
    assert rc == 2 and "no such file or directory" in err
    p = subprocess.run([sys.executable, "-m", "fts_control.tools.report", str(other)], capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.startswith("error: ") and p.stdout == ""


def test_bag_without_contract_topics(tmp_path):
    bag = tmp_path / "foreign"
    rec = BagRecorder(bag, omit=[k for k in TYPES if k != "clock"])
    rec.sample(0, 0, *[0.0] * 11)
    rec.close()
    rc, _, _, err = _main([str(bag)])
    assert rc == 2 and "no topic of the cell's contract" in err and "/clock" in err


def test_report_without_matplotlib_writes_the_table_and_says_so(recorded, tmp_path):
    """No matplotlib on the machine: the table and the JSON are complete, the figures are named as skipped."""
    bag, _ = recorded
    code = ("import sys; sys.modules['matplotlib'] = None\n"       # as if not installed
            "from fts_control.tools.report import main\n"
            f"sys.exit(main([{str(bag)!r}, '--out', {str(tmp_path / 'fig')!r}]))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "figures skipped: matplotlib is not installed" in r.stderr
    assert "Traceback" not in r.stderr
    summ = json.loads(r.stdout.strip().splitlines()[-1])
    assert summ["complete"] == list(range(1, ITERATIONS + 1)) and summ["figures"] == []
    assert not (tmp_path / "fig").exists()
