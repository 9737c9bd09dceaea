"""TablePath: a CSV tool path, its interpolation and its load-time validation.

The controller feeds forward z' and z'' of the path, so besides z the tests check
the derivatives and their continuity across the spindle index; every validation
fault must name the file and the line an operator has to fix.
"""
from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from fts_control.core import params, reference, toolpath_table
from fts_control.core.config import PathLimits
from fts_control.core.reference import SinePath, build
from fts_control.core.toolpath_table import MAX_GAP, TablePath, ToolPathError

TWO_PI = 2.0 * math.pi
CONFIG = Path(__file__).resolve().parents[2] / "config"
SINE20 = CONFIG / "toolpaths" / "sine20.csv"
FREEFORM = CONFIG / "toolpaths" / "freeform.csv"

PREFIX = "# a test table\nangle_rad, z_m\n\n"   # 3 lines: row k of a table is on line k + 4
FIRST_LINE = 4
LIM = PathLimits.from_params(params.defaults())     # the table's: 50 um stroke, 120 rpm, +-10 V, eq. (39)


def lim(**kw) -> PathLimits:
    """The table's limits with some changed (stroke, rpm, u_min, u_max, a1, a2, b)."""
    return dataclasses.replace(LIM, **kw)


def rows_of(angles, z) -> list[str]:
    return [f"{a!r},{v!r}" for a, v in zip(angles, z)]


def smooth_rows(n: int = 16, amp: float = 1e-6) -> list[str]:
    th = TWO_PI * np.arange(n) / n
    return rows_of(th.tolist(), (amp * np.sin(th)).tolist())


def write(tmp_path: Path, rows: list[str], name: str = "t.csv") -> Path:
    f = tmp_path / name
    f.write_text(PREFIX + "\n".join(rows) + "\n")
    return f


def fault_line(exc: pytest.ExceptionInfo) -> int:
    m = re.search(r"line (\d+)", str(exc.value))
    assert m, f"no line number in {exc.value}"
    return int(m.group(1))


def refused(f: Path, margin: float | None = None, **kw) -> pytest.ExceptionInfo:
    with pytest.raises(ToolPathError) as exc:
        TablePath.from_csv(f, lim(**kw), **({} if margin is None else {"margin": margin}))
    assert str(f) in str(exc.value), "the message must name the file"
    return exc


# --- exactness, periodicity, continuity ----------------------------------------------

def test_sine_table_matches_analytic_sine():
    tp = TablePath.from_csv(SINE20, LIM)
    sp = SinePath(20e-6, 20, 0.0, 0.0)
    peak = 20e-6
    thetas = np.random.default_rng(3).uniform(-30.0, 30.0, 5000).tolist() + [0.0, 1e-12, TWO_PI - 1e-12, TWO_PI]
    err = np.array([[a - b for a, b in zip(tp.eval(t), sp.eval(t))] for t in thetas])
    assert np.max(np.abs(err[:, 0])) < 1e-4 * peak
    assert np.max(np.abs(err[:, 1])) < 1e-3 * peak * 20          # z' peak = A n
    assert np.max(np.abs(err[:, 2])) < 1e-2 * peak * 20 * 20     # z'' peak = A n^2
    assert tp.peak == pytest.approx(peak, rel=1e-4)


def test_eval_returns_plain_floats():
    z = TablePath.from_csv(SINE20, LIM).eval(1.0)
    assert all(type(v) is float for v in z)


def test_periodic_in_theta():
    tp = TablePath.from_csv(FREEFORM, LIM)
    for t in np.linspace(0.0, TWO_PI, 97).tolist():
        ref = tp.eval(t)
        for k in (-3, -1, 1, 2, 10):
            got = tp.eval(t + k * TWO_PI)
            for g, r, scale in zip(got, ref, (1e-5, 1e-4, 1e-3)):
                assert g == pytest.approx(r, abs=1e-9 * scale)


def test_continuous_across_the_wrap_with_uneven_angles():
    """Angles not starting at 0 and unevenly spaced: z, z', z'' still continuous at 0 = 2 pi and at the rows."""
    rng = np.random.default_rng(7)
    ang = np.sort(0.3 + rng.uniform(0.0, TWO_PI - 0.35, 40))
    ang[0] = 0.3
    z = 5e-6 * np.sin(ang) + 2e-6 * np.cos(3 * ang + 0.2)
    tp = TablePath(ang, z, LIM)
    eps = 1e-11                                          # rad; z' ~ 1e-5 m/rad moves z by 2e-16 m across it
    for t in [0.0] + ang.tolist():
        left, right = tp.eval(t - eps), tp.eval(t + eps)
        assert right[0] == pytest.approx(left[0], abs=1e-15)
        assert right[1] == pytest.approx(left[1], abs=1e-13)
        assert right[2] == pytest.approx(left[2], abs=1e-11)
    # the spline goes through the rows
    for a, v in zip(ang.tolist(), z.tolist()):
        assert tp.eval(a)[0] == pytest.approx(v, abs=1e-11)


def test_derivatives_are_those_of_z():
    tp = TablePath.from_csv(FREEFORM, LIM)
    h = 1e-4
    for t in np.linspace(0.0, TWO_PI, 61).tolist():
        z_m, z_0, z_p = tp.eval(t - h), tp.eval(t), tp.eval(t + h)
        assert (z_p[0] - z_m[0]) / (2 * h) == pytest.approx(z_0[1], abs=1e-3 * 1e-4)
        assert (z_p[1] - z_m[1]) / (2 * h) == pytest.approx(z_0[2], abs=1e-2 * 1e-3)


def test_fingerprint_and_peak():
    a = TablePath.from_csv(SINE20, LIM)
    b = TablePath.from_csv(FREEFORM, LIM)
    assert a.fingerprint != b.fingerprint
    assert a.fingerprint.startswith("table:") and "sha256=" in a.fingerprint
    assert 17.9e-6 < b.peak <= 20e-6
    th = TWO_PI * np.arange(720) / 720
    c = TablePath(th, 20e-6 * np.sin(20 * th), LIM)
    assert c.fingerprint == a.fingerprint           # same values, whatever the file's comments
    d = TablePath(th, 20e-6 * np.sin(20 * th) * (1 + 1e-12), LIM)
    assert d.fingerprint != a.fingerprint


def test_freeform_passes_at_120_rpm_and_build_uses_tables():
    TablePath.from_csv(FREEFORM, lim(rpm=120.0))
    p = params.load("nominal", overrides={"reference.kind": "table", "reference.table_file": str(SINE20)})
    path = build(p)
    assert isinstance(path, TablePath)


def test_the_controller_checks_a_table_at_the_scenarios_speed_not_a_default(tmp_path):
    """Validated per node, the controller sees spindle.rpm of the scenario given to it (shared with the simulator)."""
    n = 720
    th = TWO_PI * np.arange(n) / n
    d = np.angle(np.exp(1j * (th - th[300])))
    f = write(tmp_path, rows_of(th.tolist(), (5e-6 * np.exp(-0.5 * (d / 0.02) ** 2)).tolist()))
    scen = tmp_path / "fast.yaml"
    scen.write_text("/**:\n  ros__parameters:\n    spindle: {rpm: 1500.0}\n    reference: {kind: table, "
                    f"table_file: {f}, table_dirs: {tmp_path}}}\n    plant: {{a1: 2.5e6}}\n")
    ctl = params.load(str(scen), node="controller")
    assert ctl["spindle.rpm"] == 1500.0 and "plant.a1" not in ctl and "seed" not in ctl
    with pytest.raises(ToolPathError, match="1500 rpm"):
        build(ctl)
    slow = params.load(str(scen), overrides={"spindle.rpm": 120.0}, node="controller")
    assert isinstance(build(slow), TablePath)


def test_relative_name_found_under_config(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    tp = TablePath.from_csv("toolpaths/sine20.csv", LIM)
    assert tp.fingerprint == TablePath.from_csv(SINE20, LIM).fingerprint


def test_header_comments_and_blank_lines_ignored(tmp_path):
    rows = smooth_rows()
    rows[3] += "   # an inline comment"
    rows.insert(5, "")
    rows.insert(6, "# a comment between rows")
    tp = TablePath.from_csv(write(tmp_path, rows), LIM)
    assert tp.angles.size == 16


# --- validation: each fault, with its line ---------------------------------------------

@pytest.mark.parametrize("bad, what", [
    ("0.1,abc", "not a number"),
    ("0.1", "fields"),
    ("0.1,1e-6,2", "fields"),
    ("0.1,1e-6,", "fields"),
    ("0.1 1e-6", "fields"),
    ("angle,z", "not a number"),          # a header is only allowed as the first row
    ("0.1,nan", "non-finite"),
    ("inf,1e-6", "non-finite"),
])
def test_row_syntax_faults(tmp_path, bad, what):
    rows = smooth_rows()
    rows[5] = bad
    exc = refused(write(tmp_path, rows))
    assert fault_line(exc) == FIRST_LINE + 5
    assert what in str(exc.value)


@pytest.mark.parametrize("k, angle", [(6, None), (9, 0.5)])   # equal to the previous one; decreasing
def test_angles_not_increasing(tmp_path, k, angle):
    rows = smooth_rows()
    prev = rows[k - 1].split(",")[0]
    rows[k] = f"{prev if angle is None else angle},0.0"
    exc = refused(write(tmp_path, rows))
    assert fault_line(exc) == FIRST_LINE + k
    assert "strictly increasing" in str(exc.value)


@pytest.mark.parametrize("first", [-0.01, TWO_PI, 7.0])
def test_first_angle_outside_one_revolution(tmp_path, first):
    n = 16
    th = first + TWO_PI * np.arange(n) / (n + 1)
    exc = refused(write(tmp_path, rows_of(th.tolist(), [0.0] * n)))
    assert fault_line(exc) == FIRST_LINE
    assert "first angle" in str(exc.value)


def test_repeated_end_point_refused(tmp_path):
    rows = smooth_rows() + ["6.283185307179586,0.0"]     # 2 pi = first + 2 pi
    exc = refused(write(tmp_path, rows))
    assert fault_line(exc) == FIRST_LINE + 16
    assert "last angle" in str(exc.value)


def test_too_few_points(tmp_path):
    th = TWO_PI * np.arange(7) / 7.5
    exc = refused(write(tmp_path, rows_of(th.tolist(), [0.0] * 7)))
    assert fault_line(exc) == FIRST_LINE + 6
    assert "at least 8" in str(exc.value)


def test_gap_too_large_inside(tmp_path):
    th = np.linspace(0.0, TWO_PI, 41)[:-1].tolist()
    del th[11:18]                                       # rows 10 -> 11 now span 8 steps = 1.26 rad
    exc = refused(write(tmp_path, rows_of(th, [0.0] * len(th))))
    assert fault_line(exc) == FIRST_LINE + 10
    assert "gap" in str(exc.value) and f"line {FIRST_LINE + 11}" in str(exc.value)


def test_gap_too_large_across_the_wrap(tmp_path):
    th = np.linspace(0.0, TWO_PI - 1.0, 40).tolist()     # last row 1 rad short of the first + 2 pi
    exc = refused(write(tmp_path, rows_of(th, [0.0] * 40)))
    assert fault_line(exc) == FIRST_LINE + 39
    assert "wrap" in str(exc.value)


def test_gap_at_the_limit_accepted(tmp_path):
    th = MAX_GAP * np.arange(8)                          # 8 rows exactly pi/4 apart
    TablePath.from_csv(write(tmp_path, rows_of(th.tolist(), (1e-6 * np.sin(th)).tolist())), LIM)


def test_row_beyond_stroke(tmp_path):
    rows = smooth_rows()
    rows[12] = rows[12].split(",")[0] + ",-30e-6"
    exc = refused(write(tmp_path, rows), stroke=25e-6)
    assert fault_line(exc) == FIRST_LINE + 12
    assert "stroke" in str(exc.value)


def test_spline_overshoot_beyond_stroke(tmp_path):
    n = 32
    th = TWO_PI * np.arange(n) / n
    z = np.zeros(n)
    z[20] = z[21] = 10e-6                                 # a plateau: the spline bulges above it
    exc = refused(write(tmp_path, rows_of(th.tolist(), z.tolist())), stroke=10e-6)
    assert fault_line(exc) in (FIRST_LINE + 20, FIRST_LINE + 21)
    assert "interpolated" in str(exc.value)


def test_feedforward_voltage_beyond_dac(tmp_path):
    """A narrow 5 um bump at row 300: at 1500 rpm its inertia needs ~13 V."""
    n = 720
    th = TWO_PI * np.arange(n) / n
    d = np.angle(np.exp(1j * (th - th[300])))
    z = 5e-6 * np.exp(-0.5 * (d / 0.02) ** 2)
    f = write(tmp_path, rows_of(th.tolist(), z.tolist()))
    TablePath.from_csv(f, lim(rpm=120.0))                # fine at the paper's speed
    exc = refused(f, rpm=1500.0)
    assert fault_line(exc) == FIRST_LINE + 300
    assert "voltage" in str(exc.value) and "DAC" in str(exc.value)
    # the margin is honoured: at 1100 rpm the bump needs ~7 V
    TablePath.from_csv(f, lim(rpm=1100.0), margin=0.0)
    refused(f, rpm=1100.0, margin=0.5)


def test_acceleration_implausible_near_resonance(tmp_path):
    """Near sqrt(a1) the spring cancels the inertia in u: the voltage looks fine, the acceleration is not."""
    n = 720
    th = TWO_PI * np.arange(n) / n
    z = 80e-6 * np.sin(20 * th)
    f = write(tmp_path, rows_of(th.tolist(), z.tolist()))
    w = math.sqrt(2.413e6) / 20                          # 20 undulations at the resonance
    rpm = w * 60 / TWO_PI
    exc = refused(f, stroke=100e-6, rpm=rpm)
    assert "acceleration" in str(exc.value)
    k = fault_line(exc) - FIRST_LINE
    assert abs(math.sin(20 * th[k])) > 0.99               # reported at a crest of the sine


def test_unreadable_and_empty_files(tmp_path):
    with pytest.raises(ToolPathError, match="cannot read"):
        TablePath.from_csv(tmp_path / "missing.csv", LIM)
    with pytest.raises(ToolPathError, match="cannot read"):
        TablePath.from_csv(tmp_path, LIM)                      # a directory
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(ToolPathError, match="no data rows"):
        TablePath.from_csv(tmp_path / "empty.csv", LIM)
    (tmp_path / "header.csv").write_text("# only a header\nangle_rad,z_m\n\n")
    with pytest.raises(ToolPathError, match="no data rows"):
        TablePath.from_csv(tmp_path / "header.csv", LIM)
    with pytest.raises(ToolPathError, match="empty"):
        TablePath.from_csv("", LIM)


def test_array_constructor_faults_use_row_numbers():
    th = (TWO_PI * np.arange(16) / 16).tolist()
    th[4] = th[3]
    with pytest.raises(ToolPathError, match=r"<arrays>, line 5"):
        TablePath(th, [0.0] * 16, LIM)
    with pytest.raises(ToolPathError):
        TablePath(th[:10], [0.0] * 16, LIM)


# --- closed loop: ILC-ASMC on the table vs on the analytic sine -------------------------

def test_ilc_asmc_tracks_the_table_like_the_analytic_sine():
    from fts_control.tools import experiment
    iters = 6
    analytic = list(experiment.run(params.load("nominal"), iters))
    table = list(experiment.run(params.load("nominal", overrides={
        "reference.kind": "table", "reference.table_file": str(SINE20)}), iters))
    assert table[-1].e_rms < 3.0 * analytic[-1].e_rms
    assert table[-1].e_rms < 0.5 * table[0].e_rms          # and it does learn


# --- issue 10, item 4: files named in messages ------------------------------------------------------------------
SECRET = "root:x:0:0:the-secret-line:/root:/bin/bash"


def dirs_params(tmp_path, **ov):
    return params.load("nominal", overrides={"reference.table_dirs": str(tmp_path), **ov})


def test_only_the_table_directories_are_read(tmp_path):
    (tmp_path / "tables").mkdir()
    good = write(tmp_path / "tables", smooth_rows(), "ok.csv")
    outside = write(tmp_path, smooth_rows(), "outside.csv")
    base = params.load("nominal", overrides={"reference.table_dirs": str(tmp_path / "tables")})
    path, _ = reference.from_spec("kind: table\ntable_file: ok.csv", base)          # found in the directory
    assert isinstance(path, TablePath) and path.source == str(good)
    for name in (str(outside), "../outside.csv", "../../../../etc/hostname", "/etc/passwd", "/dev/zero"):
        with pytest.raises(ValueError, match="outside the table directories") as exc:
            reference.from_spec(f"kind: table\ntable_file: {name}", base)
        assert "refused, not read" in str(exc.value)
    (tmp_path / "tables" / "link.csv").symlink_to(outside)                       # a link out is refused too
    with pytest.raises(ValueError, match="outside the table directories"):
        reference.from_spec("kind: table\ntable_file: link.csv", base)


def test_the_default_directories_are_the_packages_and_the_working_directorys(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert toolpath_table.table_dirs(params.defaults()["reference.table_dirs"]) == [CONFIG / "toolpaths",
                                                                                   tmp_path / "toolpaths"]
    p = params.load("nominal", overrides={"reference.kind": "table", "reference.table_file": "toolpaths/sine20.csv"})
    assert build(p).fingerprint == TablePath.from_csv(SINE20, LIM).fingerprint     # scenarios as before
    (tmp_path / "toolpaths").mkdir()
    write(tmp_path / "toolpaths", smooth_rows(), "mine.csv")
    assert isinstance(build({**p, "reference.table_file": "toolpaths/mine.csv"}), TablePath)


def test_a_message_cannot_widen_the_directories():
    with pytest.raises(ValueError, match="table_dirs cannot be set by a message"):
        reference.from_spec("kind: table\ntable_dirs: /\ntable_file: /etc/passwd", params.defaults())


def test_no_line_of_the_file_reaches_the_message(tmp_path):
    f = tmp_path / "passwd"
    f.write_text(SECRET + "\n" + SECRET.replace("root", "daemon") + "\n0.1,abc:def\n")
    for text in ("", "angle,z\n"):
        f.write_text(text + SECRET + "\n" + SECRET.replace("root", "daemon") + "\n")
        with pytest.raises(ToolPathError) as exc:
            reference.from_spec(f"kind: table\ntable_file: {f}", dirs_params(tmp_path))
        msg = str(exc.value)
        assert "line" in msg and "secret" not in msg and "daemon" not in msg and "root:" not in msg, msg
    f.write_text("0.0,1e-6\n0.1,the-secret\n")
    with pytest.raises(ToolPathError) as exc:
        TablePath.from_csv(f, LIM)
    assert "not a number in field 2" in str(exc.value) and "secret" not in str(exc.value)
    f.write_bytes(b"0.0,1e-6\n\xff\xfe secret\n")
    with pytest.raises(ToolPathError, match="not UTF-8") as exc:
        TablePath.from_csv(f, LIM)
    assert "secret" not in str(exc.value)


def test_size_and_row_limits(tmp_path, monkeypatch):
    f = write(tmp_path, smooth_rows(64))
    monkeypatch.setattr(toolpath_table, "MAX_TABLE_ROWS", 32)
    with pytest.raises(ToolPathError, match="more than 32 data rows"):
        TablePath.from_csv(f, LIM)
    monkeypatch.setattr(toolpath_table, "MAX_TABLE_BYTES", 1000)
    with pytest.raises(ToolPathError, match="more than the 1000 allowed"):
        TablePath.from_csv(f, LIM)
    assert toolpath_table.MAX_TABLE_ROWS < 10**6 and toolpath_table.MAX_TABLE_BYTES < 10 * 2**20   # 10^6 rows


def test_a_fifo_is_refused_without_opening_it(tmp_path):
    import os
    import threading
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    out = {}

    def load():
        with pytest.raises(ToolPathError) as exc:
            TablePath.from_csv(fifo, LIM)
        out["msg"] = str(exc.value)
    t = threading.Thread(target=load, daemon=True)
    t.start()
    t.join(10.0)
    assert not t.is_alive(), "from_csv hung on a FIFO"
    assert "a FIFO, not a regular file" in out["msg"]


def test_a_cooperative_parse_pauses_and_gives_the_same_path(tmp_path, monkeypatch):
    f = write(tmp_path, smooth_rows(2000))
    plain = TablePath.from_csv(f, LIM)
    pauses = []
    monkeypatch.setattr(toolpath_table.time, "sleep", lambda s: pauses.append(s))
    with toolpath_table.cooperative():
        coop = TablePath.from_csv(f, LIM)
    assert len(pauses) >= 3 * 2000 // toolpath_table.CHUNK                     # rows, and both spline sweeps
    assert coop.fingerprint == plain.fingerprint and coop._rows == plain._rows
    pauses.clear()
    TablePath.from_csv(f, LIM)
    assert pauses == []                                                          # outside the block: no pause
