"""The learned-signal file: round trip, atomic replace, corruption and mismatch refused, crash safety."""
import math
import os
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from fts_control.core import params as P
from fts_control.core import persistence as S
from fts_control.core.controller import Controller

ROOT = Path(__file__).resolve().parents[2]

FP = {"law": "ilc_asmc", "model.a1": 1.5e7, "model.a2": 800.0, "model.b": 2.229e1,
      "samples_per_iteration": 16, "sample_time": 1e-4, "tool_path": "sine:2e-05:20:0.0:0.0"}


def state(i, n=16):
    return [i + 0.001 * k - 1e-9 * k * k for k in range(n)], 0.5 * i + 0.25, i


@pytest.fixture
def saved(tmp_path):
    path = tmp_path / "learned.bin"
    u, eta, it = state(3)
    S.save(path, u, eta, it, FP)
    return path


# -- fingerprint -----------------------------------------------------------------------------
def test_fingerprint_holds_what_the_signal_depends_on_and_not_the_gains():
    p = P.load("nominal", overrides={"law": "ilc_asmc"})
    fp = S.fingerprint(p, Controller(p).path.fingerprint)
    assert set(fp) == {"law", "model.a1", "model.a2", "model.b", "samples_per_iteration", "sample_time",
                       "tool_path"}
    assert fp == S.fingerprint(p)                       # the path is built from p when not given
    retuned = P.load("nominal", overrides={"law": "ilc_asmc", "ilc.kp": 1e6, "ilc.lead_samples": 5,
                                           "smc.k_n": 900.0, "u_max": 8.0})
    assert S.fingerprint(retuned) == fp                 # live retuning keeps the learning
    for ov in ({"law": "asmc"}, {"model.b": 30.0}, {"samples_per_iteration": 4000},
               {"sample_time": 2e-4}, {"reference.amplitude": 10e-6}):
        other = P.load("nominal", overrides={"law": "ilc_asmc", **ov})
        assert S.fingerprint(other) != fp, ov


# -- round trip --------------------------------------------------------------------------------
def test_round_trip_is_exact(saved):
    st = S.load(saved, FP)
    u, eta, it = state(3)
    assert st.u == u and st.eta_hat == eta and st.iterations == it
    assert st.fingerprint == FP and st.path == str(saved)
    assert math.isfinite(st.saved_at)


def test_asmc_state_has_no_signal_only_eta_hat(tmp_path):
    p = P.load("nominal", overrides={"law": "asmc"})
    c = Controller(p)
    fp = S.fingerprint(p)
    S.save(tmp_path / "a.bin", [], 3.5, 0, fp)
    st = S.load(tmp_path / "a.bin", fp)
    assert st.u == [] and st.eta_hat == 3.5
    st.apply(c)
    assert c.law.eta_hat == 3.5


def test_no_file_is_none(tmp_path):
    assert S.load(tmp_path / "absent.bin", FP) is None


def test_round_trip_into_a_controller(tmp_path):
    p = P.load("nominal", overrides={"law": "ilc_asmc", "samples_per_iteration": 100})
    c = Controller(p)
    fp = S.fingerprint(p, c.path.fingerprint)
    u = [1e-3 * math.sin(0.1 * k) for k in range(100)]
    S.save(tmp_path / "l.bin", u, 99.0, 7, fp)       # eta_hat above eta_max: clipped on apply
    S.load(tmp_path / "l.bin", fp).apply(c)
    assert c.ilc.u == u and c.ilc.iterations == 7
    assert c.law.eta_hat == c.law.eta_max


def test_save_refuses_non_finite_and_keeps_the_old_file(saved):
    before = saved.read_bytes()
    with pytest.raises(ValueError):
        S.save(saved, [0.0, math.nan] + [0.0] * 14, 1.0, 1, FP)
    with pytest.raises(ValueError):
        S.save(saved, [0.0] * 16, math.inf, 1, FP)
    assert saved.read_bytes() == before
    assert not list(saved.parent.glob(".*tmp*"))


# -- atomicity -----------------------------------------------------------------------------------
def test_crash_before_rename_leaves_the_old_file(saved, monkeypatch):
    before = saved.read_bytes()

    def boom(*a, **k):
        raise OSError(5, "simulated crash between write and rename")

    monkeypatch.setattr(S.os, "replace", boom)
    with pytest.raises(OSError):
        S.save(saved, *state(4), FP)
    monkeypatch.undo()
    assert saved.read_bytes() == before
    assert S.load(saved, FP).iterations == 3
    assert not [f for f in saved.parent.iterdir() if f != saved]     # its temp file was removed


def test_fsync_failure_leaves_the_old_file(saved, monkeypatch):
    before = saved.read_bytes()
    monkeypatch.setattr(S.os, "fsync", lambda fd: (_ for _ in ()).throw(OSError(5, "EIO")))
    with pytest.raises(OSError):
        S.save(saved, *state(4), FP)
    monkeypatch.undo()
    assert saved.read_bytes() == before


def test_save_fsyncs_file_before_rename_then_directory(tmp_path, monkeypatch):
    calls = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(S.os, "fsync", lambda fd: (calls.append(("fsync", os.path.isdir(f"/proc/self/fd/{fd}")
                                                                 if os.path.exists("/proc/self/fd") else None)),
                                                   real_fsync(fd)))
    monkeypatch.setattr(S.os, "replace", lambda a, b: (calls.append(("replace", None)), real_replace(a, b)))
    S.save(tmp_path / "x.bin", *state(1), FP)
    assert [c[0] for c in calls] == ["fsync", "replace", "fsync"]
    if calls[0][1] is not None:
        assert calls[0][1] is False and calls[2][1] is True     # the file, then its directory


def test_leftover_temp_file_is_ignored_and_can_be_cleaned(saved):
    # what a kill -9 between write and rename leaves: a partial temp file of a dead process
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    tmp = saved.with_name(f".{saved.name}.tmp-{dead}-1-1")
    tmp.write_bytes(S.encode(*state(9), FP)[:100])
    assert S.load(saved, FP).iterations == 3
    assert S.stale_temp_files(saved) == [tmp]
    assert S.remove_stale_temp_files(saved) == 1
    assert not tmp.exists() and saved.exists()


# -- corruption --------------------------------------------------------------------------------
def test_truncation_is_refused_and_the_file_kept(saved):
    full = saved.read_bytes()
    header_end = full.index(b"\n")
    for cut in (0, 1, header_end // 2, header_end, header_end + 1, header_end + 9, len(full) - 1):
        saved.write_bytes(full[:cut])
        with pytest.raises(S.PersistenceError, match="truncated") as exc:
            S.load(saved, FP)
        assert str(saved) in str(exc.value)
        assert saved.read_bytes() == full[:cut]


def test_every_single_bit_flip_is_refused(saved):
    full = saved.read_bytes()
    header_end = full.index(b"\n")
    for i in range(len(full)):
        for bit in (0x01, 0x20, 0x80):
            bad = bytearray(full)
            bad[i] ^= bit
            saved.write_bytes(bytes(bad))
            with pytest.raises(S.PersistenceError) as exc:
                S.load(saved, FP)
            msg = str(exc.value)
            assert ("corrupt" in msg or "truncated" in msg or "unsupported" in msg), msg
            if i > header_end:
                assert "corrupt: checksum mismatch" in msg
            assert saved.read_bytes() == bytes(bad)          # load never rewrites


def test_trailing_bytes_and_foreign_files_are_refused(saved):
    full = saved.read_bytes()
    saved.write_bytes(full + b"\0" * 8)
    with pytest.raises(S.PersistenceError, match="trailing"):
        S.load(saved, FP)
    saved.write_bytes(b"PK\x03\x04 not ours\n")
    with pytest.raises(S.PersistenceError, match="corrupt"):
        S.load(saved, FP)


def test_other_format_version_is_refused(saved):
    text = saved.read_bytes().replace(b'"version":1', b'"version":2')
    saved.write_bytes(text)
    with pytest.raises(S.PersistenceError, match="unsupported format version 2"):
        S.load(saved, FP)


# -- mismatch ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("change, message", [
    ({"law": "asmc"}, "learned under law ilc_asmc, running asmc"),
    ({"samples_per_iteration": 4000}, "samples_per_iteration 16 (file) vs 4000 (running)"),
    ({"tool_path": "sine:1e-05:20:0.0:0.0"}, "tool path differs"),
    ({"model.b": 30.0}, "model.b 22.29 (file) vs 30.0 (running)"),
])
def test_mismatch_is_refused_with_what_differs(saved, change, message):
    before = saved.read_bytes()
    with pytest.raises(S.PersistenceError) as exc:
        S.load(saved, {**FP, **change})
    assert message in str(exc.value)
    assert saved.read_bytes() == before


def test_mismatch_message_names_law_as_saved():
    msg = "; ".join(S.describe_mismatch({**FP, "law": "asmc"}, FP))
    assert msg == "learned under law asmc, running ilc_asmc"


def test_a_file_of_another_tool_path_is_returned_only_when_asked_and_says_which(saved):
    other = {**FP, "tool_path": "sine:2e-05:20:0.0:1.0"}
    with pytest.raises(S.PersistenceError, match="tool path differs"):
        S.load(saved, other)
    st = S.load(saved, other, other_tool_path=True)                # the file's path, for the caller to bank
    assert st.fingerprint["tool_path"] == FP["tool_path"] and (st.u, st.eta_hat, st.iterations) == state(3)
    for change in ({"law": "asmc"}, {"model.b": 30.0}):              # anything else is still refused
        with pytest.raises(S.PersistenceError):
            S.load(saved, {**other, **change}, other_tool_path=True)


def test_the_saver_labels_a_switched_paths_signal_with_that_path(tmp_path):
    """After a tool-path switch the saved signal is the switched path's: its file must say so (it said the
    configured path's, so a restart took it for that path's signal)."""
    path = tmp_path / "bg.bin"
    switched = "sine:2e-05:20:0.0:1.0"
    bs = S.BackgroundSaver(path, FP, 0.0)
    try:
        bs.submit(*state(4), tool_path=switched)
        assert bs.flush(5.0)
        with pytest.raises(S.PersistenceError, match="tool path differs"):
            S.load(path, FP)
        assert S.load(path, {**FP, "tool_path": switched}).iterations == 4
        bs.submit(*state(5))                                        # no path given: the saver's own
        assert bs.flush(5.0)
        assert S.load(path, FP).iterations == 5
    finally:
        assert bs.close()


# -- quarantine ------------------------------------------------------------------------------------
def test_quarantine_keeps_the_bytes_and_never_overwrites(saved):
    before = saved.read_bytes()
    new = S.quarantine(saved)
    assert not saved.exists() and new.read_bytes() == before
    assert new.name.startswith("learned.bin.rejected-")
    assert S.load(saved, FP) is None                         # a fresh start
    saved.write_bytes(b"second bad file")
    new2 = S.quarantine(saved)                               # same second: a new name
    assert new2 != new and new.read_bytes() == before and new2.read_bytes() == b"second bad file"


# -- background saver ------------------------------------------------------------------------------
def test_background_saver_newest_wins_and_copies(tmp_path):
    path = tmp_path / "bg.bin"
    bs = S.BackgroundSaver(path, FP, 0.0)
    try:
        for i in range(50):
            u, eta, it = state(i)
            bs.submit(u, eta, it)
            u[0] = math.nan                                   # the caller reuses its buffer
        assert bs.flush(5.0)
        st = S.load(path, FP)
        assert (st.u, st.eta_hat, st.iterations) == state(49)
        assert bs.last_error is None
        assert bs.stats.saved + bs.stats.skipped == 50 and bs.stats.last_saved_iterations == 49
    finally:
        assert bs.close()


def test_background_saver_spaces_saves_but_flush_does_not_wait(tmp_path):
    path = tmp_path / "bg.bin"
    bs = S.BackgroundSaver(path, FP, min_interval_s=30.0)
    bs.submit(*state(1))
    assert bs.flush(5.0)                                     # the first save is immediate
    bs.submit(*state(2))
    bs.submit(*state(3))
    time.sleep(0.05)
    assert S.load(path, FP).iterations == 1                  # held back by the interval
    t0 = time.monotonic()
    assert bs.flush(5.0)
    assert time.monotonic() - t0 < 5.0
    assert S.load(path, FP).iterations == 3 and bs.stats.saved == 2
    assert bs.close()


def test_background_saver_records_errors_instead_of_raising(tmp_path):
    bs = S.BackgroundSaver(tmp_path / "no" / "such" / "dir" / "bg.bin", FP, 0.0)
    bs.submit(*state(1))                                     # never raises on the hot path
    assert bs.flush(5.0)
    assert isinstance(bs.last_error, OSError) and bs.stats.errors == 1
    bs.submit([math.nan] * 16, 0.0, 2)
    assert bs.flush(5.0)
    assert isinstance(bs.last_error, ValueError) and bs.stats.errors == 2
    assert bs.close()


def test_background_saver_from_params(tmp_path):
    assert S.BackgroundSaver.from_params(P.load("nominal"), FP) is None      # no path: no persistence
    bs = S.BackgroundSaver.from_params(P.load("nominal", overrides={"persistence.path": str(tmp_path / "p.bin")}),
                                       FP)
    assert bs.min_interval_s == 0.0                                         # the table's one default
    assert bs.close()
    bs = S.BackgroundSaver.from_params(P.load("nominal", overrides={"persistence.path": str(tmp_path / "p.bin"),
                                                                    "persistence.save_period": 2.0}), FP)
    assert bs.min_interval_s == 2.0
    assert bs.close()


def test_submit_does_not_wait_for_a_slow_disk(tmp_path, monkeypatch):
    gate = threading.Event()
    real_save = S.save
    monkeypatch.setattr(S, "save", lambda *a, **k: (gate.wait(5.0), real_save(*a, **k)))
    bs = S.BackgroundSaver(tmp_path / "slow.bin", FP, 0.0)
    t0 = time.perf_counter()
    for i in range(20):
        bs.submit(*state(i))
    assert time.perf_counter() - t0 < 0.05
    gate.set()
    assert bs.flush(5.0)
    assert S.load(tmp_path / "slow.bin", FP).iterations == 19
    assert bs.close()


# -- kill -9 in a tight save loop ---------------------------------------------------------------------
CHILD = textwrap.dedent("""
    import os, sys
    sys.path.insert(0, sys.argv[3])
    from fts_control.core import persistence as S
    fp = {fp!r}
    path, i, n = sys.argv[1], int(sys.argv[2]), 512
    while True:
        S.save(path, [i + 1e-3 * k for k in range(n)], 0.5 * i, i, fp)
        os.write(1, b"%d\\n" % i)
        i += 1
""").format(fp={**FP, "samples_per_iteration": 512})
FP512 = {**FP, "samples_per_iteration": 512}


def test_kill_9_during_saves_never_leaves_an_unloadable_file(tmp_path):
    path = tmp_path / "learned.bin"
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    rng = random.Random(7)
    start, loads = 0, 0
    for _ in range(25):
        proc = subprocess.Popen([sys.executable, str(script), str(path), str(start), str(ROOT)],
                                stdout=subprocess.PIPE)
        first = proc.stdout.readline()                      # at least one save done
        assert first, "child did not start"
        deadline = time.monotonic() + rng.uniform(0.0, 0.04)
        while time.monotonic() < deadline:                  # a concurrent reader never sees a partial file
            st = S.load(path, FP512)
            assert st.u == [st.iterations + 1e-3 * k for k in range(512)]
            loads += 1
        os.kill(proc.pid, signal.SIGKILL)
        rest = proc.stdout.read()
        proc.wait()
        proc.stdout.close()
        assert proc.returncode == -signal.SIGKILL
        done = int((first + rest).split()[-1])              # the last save that returned
        st = S.load(path, FP512)
        assert st is not None
        assert st.u == [st.iterations + 1e-3 * k for k in range(512)]
        assert st.eta_hat == 0.5 * st.iterations
        assert done <= st.iterations <= done + 1            # a finished save is never lost
        start = st.iterations + 1
    assert loads > 0
    leftovers = S.stale_temp_files(path)
    assert len(leftovers) <= 25                             # at most one per kill, none referenced
    S.remove_stale_temp_files(path)
    assert S.stale_temp_files(path) == []
    assert S.load(path, FP512) is not None


# -- issue 10, item 5: bounds -------------------------------------------------------------------------------------
P_NOMINAL = P.load("nominal", overrides={"law": "ilc_asmc"})
U_LIMIT = S.u_limit(P_NOMINAL)                          # b * max(|u_min|, |u_max|)


def test_the_plausible_amplitude_is_the_dac_range_through_b():
    assert U_LIMIT == pytest.approx(P_NOMINAL["model.b"] * 10.0)


@pytest.mark.parametrize("u, eta, what", [
    ([2e5] * 8 + [-2e5] * 8, 0.5, "beyond the DAC range"),   # the crafted file: +-2e5 m/s^2 with a valid checksum
    ([0.0] * 16, -1.0, "eta_hat"),
    ([0.0] * 15, 0.5, "bins"),
])
def test_an_implausible_signal_with_a_valid_checksum_is_refused(tmp_path, u, eta, what):
    path = tmp_path / "crafted.bin"
    S.save(path, u, eta, 50, FP)
    with pytest.raises(S.PersistenceError, match=what):
        S.load(path, FP, U_LIMIT)
    kept = S.quarantine(path)                            # the node moves it aside
    assert not path.exists() and kept.exists()


def test_a_signal_at_the_range_loads(tmp_path):
    S.save(tmp_path / "ok.bin", [U_LIMIT, -U_LIMIT] + [0.0] * 14, 0.5, 3, FP)
    assert S.load(tmp_path / "ok.bin", FP, U_LIMIT).iterations == 3


def _fifo(tmp_path):
    path = tmp_path / "learned.bin"
    os.mkfifo(path)
    return path


def test_a_fifo_is_refused_without_opening_it(tmp_path):
    path = _fifo(tmp_path)
    done = {}
    t = threading.Thread(target=lambda: done.update(r=pytest.raises(S.SpecialFileError, S.load, path, FP)),
                         daemon=True)
    t.start()
    t.join(10.0)
    assert not t.is_alive(), "load hung on a FIFO"
    assert "FIFO" in str(done["r"].value)
    assert S.special_file(path) == "a FIFO"
    assert "FIFO" in S.check_writable(path)
    with pytest.raises(S.SpecialFileError):
        S.save(path, *state(1), FP)                      # never replaced by a regular file either
    assert S.special_file(path) == "a FIFO"


def test_a_device_is_refused_without_opening_it():
    with pytest.raises(S.SpecialFileError, match="character device"):
        S.load("/dev/zero", FP)


def test_a_directory_that_takes_no_files_is_named_with_the_reason(tmp_path):
    assert S.check_writable(tmp_path / "learned.bin") == ""
    assert "No such file or directory" in S.check_writable(tmp_path / "absent" / "learned.bin")
    (tmp_path / "afile").write_text("x")
    assert "Not a directory" in S.check_writable(tmp_path / "afile" / "learned.bin")
    if os.geteuid() != 0:                                # root writes anywhere; the probe tells the truth
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            assert "Permission denied" in S.check_writable(ro / "learned.bin")
        finally:
            ro.chmod(0o700)


def test_an_oversized_file_is_refused_unread(tmp_path, monkeypatch):
    monkeypatch.setattr(S, "MAX_FILE", 100)
    S.save(tmp_path / "big.bin", *state(1), FP)
    with pytest.raises(S.PersistenceError, match="more than the 100 allowed"):
        S.load(tmp_path / "big.bin", FP)


def test_a_symlinked_file_is_moved_aside_not_its_target(tmp_path):
    target = tmp_path / "elsewhere.txt"
    target.write_text("not ours\n")
    link = tmp_path / "learned.bin"
    link.symlink_to(target)
    with pytest.raises(S.PersistenceError):
        S.load(link, FP)
    kept = S.quarantine(link)
    assert kept.is_symlink() and target.read_text() == "not ours\n" and target.stat().st_nlink == 1
