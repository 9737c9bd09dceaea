"""The learned signal survives restarts: u_ILC (per angle bin) and eta_hat on disk.

Learning the tool path takes tens of revolutions; throwing it away on every
restart of the node costs that again, on a part.  But a signal learned under
other conditions is worse than none (it is a feed-forward: it pushes the tool
where the *old* path or plant wanted it), so a file is only ever accepted when
its :func:`fingerprint` matches the running configuration, and never when it is
damaged.

File format (version 1), one file, self-describing::

    {"eta_hat":...,"fingerprint":{...},"format":"fts_control.learned_signal",
     "iterations":...,"n":5000,"payload":"float64-le","saved_at":...,"sha256":"...",
     "version":1}\\n
    <n little-endian float64: u_ILC in m/s^2, bin 0 first>

The header is one line of canonical JSON (sorted keys, no spaces).  ``sha256``
is over the canonical header *without* the ``sha256`` key, then the payload:
a flipped bit anywhere, a truncated payload or a hand-edited header is refused.

Writing is atomic (temporary file in the same directory, fsync, ``os.replace``,
fsync of the directory): after a crash at any instant the target holds either
the previous complete state or the new one, never a mix.  :func:`load` never
modifies or deletes the file; a refused file is moved aside only on request
(:func:`quarantine`), never overwritten.

What :func:`load` refuses besides damage and another configuration: a signal that is not
plausible for the plant (``u_max_abs``: |u_ILC| / b beyond the DAC range would be a
feed-forward the output stage can only clamp; a negative eta_hat; a length other than the
configuration's bins), and anything but a regular file (a FIFO or a device is refused
without being opened: :class:`SpecialFileError`, which is *not* moved aside -- it is not
ours to rename, and :func:`save` never replaces it either).  :func:`check_writable` says at
start-up why saves would fail (a missing or unwritable directory), by trying.
"""
# Size: over 500 lines on purpose: the file format, its checks (checksum, fingerprint, plausibility, special files)
# and the atomic writer belong together: a reader must see the whole contract.
from __future__ import annotations

import hashlib
import json
import math
import os
import stat
import sys
import threading
import time
from array import array
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from .config import PersistenceConfig
from .files import FileRefused, NotRegular, directory_problem, kind, read_regular

FORMAT = "fts_control.learned_signal"
VERSION = 1
PAYLOAD = "float64-le"
MAX_HEADER = 1 << 16            # a header longer than this is not ours
MAX_FILE = MAX_HEADER + 8 * 200_000 + 1    # the longest header and samples_per_iteration's upper bound
_TMP_MARK = ".tmp-"


class PersistenceError(Exception):
    """A learned-signal file exists but must not be used: corrupt, truncated, implausible, or learned elsewhere."""


class SpecialFileError(PersistenceError):
    """The path is not a regular file (a FIFO, a device, a directory...): not read, not moved, not replaced."""


@dataclass
class LearnedState:
    """What was learned, as read from the file."""

    u: list[float]                  # u_ILC per angle bin, m/s^2
    eta_hat: float                  # ASMC adaptive gain, m/s^2
    iterations: int                 # learning updates applied
    fingerprint: dict[str, Any]
    saved_at: float = math.nan      # wall-clock time of the save, s since the epoch (diagnostics only)
    path: str = ""

    def apply(self, controller: Any) -> None:
        """Load into a :class:`fts_control.core.controller.Controller` (eta_hat clipped to [0, eta_max]).

        eta_max is a live parameter: it may have been lowered since the save.
        """
        controller.load_learned(self.u, self.eta_hat, self.iterations)


# -- what the learned signal depends on ----------------------------------------------------
FINGERPRINT_KEYS = ("law", "model.a1", "model.a2", "model.b", "samples_per_iteration", "sample_time")


def fingerprint(p: Mapping[str, Any], tool_path: str | None = None) -> dict[str, Any]:
    """The configuration the learned signal is only valid for.

    * ``law``: only ilc_asmc has a u_ILC, and eta_hat adapted by asmc alone is
      not the eta_hat that the ILC leaves to the feedback;
    * ``model.a1/a2/b``: u_ILC enters as u_ILC / b and corrects what the
      feedback on *this* model leaves; another model, another residual;
    * ``samples_per_iteration`` (the number of bins) and ``sample_time`` (the
      bin's time: the Q-filter, derivative and lead of eq. 26 are in time);
    * ``tool_path``: the :class:`~fts_control.core.reference.ToolPath` ``fingerprint``
      string: the learned signal is the inverse of the tracking error along
      this path.  Built from ``p`` when not given.

    Not in it, on purpose: the ILC gains (ilc.*), the feedback gains and the
    limits.  They change how fast learning converges, not what it converges to
    (near enough), and they are live parameters: retuning them must not throw
    the learning away.
    """
    if tool_path is None:
        from . import reference  # only when the caller has no path at hand (a table is read for it)
        tool_path = reference.build(p).fingerprint
    return {
        "law": str(p["law"]),
        "model.a1": float(p["model.a1"]),
        "model.a2": float(p["model.a2"]),
        "model.b": float(p["model.b"]),
        "samples_per_iteration": int(p["samples_per_iteration"]),
        "sample_time": float(p["sample_time"]),
        "tool_path": str(tool_path),
    }


def describe_mismatch(saved: Mapping[str, Any], running: Mapping[str, Any]) -> list[str]:
    """Human-readable differences, empty when the fingerprints match."""
    out: list[str] = []
    for key in sorted(set(saved) | set(running)):
        a, b = saved.get(key, "<absent>"), running.get(key, "<absent>")
        if a == b:
            continue
        if key == "law":
            out.append(f"learned under law {a}, running {b}")
        elif key == "tool_path":
            out.append(f"tool path differs: learned on {a!r}, running {b!r}")
        elif key == "samples_per_iteration":
            out.append(f"samples_per_iteration {a} (file) vs {b} (running)")
        else:
            out.append(f"{key} {a!r} (file) vs {b!r} (running)")
    return out


# -- encoding --------------------------------------------------------------------------------
def _canonical(obj: Mapping[str, Any]) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("ascii")


def _payload(u: Sequence[float]) -> bytes:
    a = array("d", u)
    if sys.byteorder != "little":
        a.byteswap()
    return a.tobytes()


def encode(u: Sequence[float], eta_hat: float, iterations: int, fp: Mapping[str, Any],
           saved_at: float | None = None) -> bytes:
    """The file's bytes.  ValueError for a state that must not be saved (non-finite)."""
    payload = _payload(u)
    n = len(payload) // 8
    if not all(math.isfinite(v) for v in array("d", payload)):
        raise ValueError("refusing to save a learned signal with non-finite values")
    if not math.isfinite(eta_hat):
        raise ValueError(f"refusing to save a non-finite eta_hat ({eta_hat})")
    header = {"format": FORMAT, "version": VERSION, "payload": PAYLOAD, "n": n,
              "eta_hat": float(eta_hat), "iterations": int(iterations), "fingerprint": dict(fp),
              "saved_at": float(time.time() if saved_at is None else saved_at)}
    digest = hashlib.sha256(_canonical(header) + payload).hexdigest()
    header["sha256"] = digest
    return _canonical(header) + b"\n" + payload


def decode(data: bytes, name: str = "learned-signal file") -> LearnedState:
    """Parse and verify; PersistenceError says what is wrong."""
    if not data:
        raise PersistenceError(f"{name}: truncated: empty file")
    nl = data.find(b"\n", 0, MAX_HEADER)
    if nl < 0:
        if len(data) < MAX_HEADER and data.startswith(b"{"):
            raise PersistenceError(f"{name}: truncated: no complete header ({len(data)} bytes)")
        raise PersistenceError(f"{name}: corrupt: not a learned-signal file (no header line)")
    raw = data[:nl]
    try:
        header = json.loads(raw.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        raise PersistenceError(f"{name}: corrupt: header is not valid JSON") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise PersistenceError(f"{name}: corrupt: not a learned-signal file (format "
                               f"{header.get('format') if isinstance(header, dict) else None!r})")
    version = header.get("version")
    if version != VERSION:
        raise PersistenceError(f"{name}: unsupported format version {version!r} (this build reads {VERSION})")
    try:
        n = int(header["n"])
        digest = header.pop("sha256")
        if header.get("payload") != PAYLOAD:
            raise PersistenceError(f"{name}: unsupported payload encoding {header.get('payload')!r}")
        canonical = _canonical(header)
    except (KeyError, TypeError, ValueError):
        raise PersistenceError(f"{name}: corrupt: header incomplete") from None
    if not isinstance(digest, str) or _canonical({**header, "sha256": digest}) != raw:
        raise PersistenceError(f"{name}: corrupt: header altered (not in canonical form)")
    payload = data[nl + 1:]
    if len(payload) < 8 * n:
        raise PersistenceError(f"{name}: truncated: payload {len(payload)} of {8 * n} bytes")
    if len(payload) > 8 * n:
        raise PersistenceError(f"{name}: corrupt: {len(payload) - 8 * n} trailing bytes after the payload")
    if hashlib.sha256(canonical + payload).hexdigest() != digest:
        raise PersistenceError(f"{name}: corrupt: checksum mismatch")
    a = array("d")
    a.frombytes(payload)
    if sys.byteorder != "little":
        a.byteswap()
    u = a.tolist()
    try:
        eta_hat = float(header["eta_hat"])
        iterations = int(header["iterations"])
        fp = dict(header["fingerprint"])
    except (KeyError, TypeError, ValueError):
        raise PersistenceError(f"{name}: corrupt: header incomplete") from None
    if not all(math.isfinite(v) for v in u) or not math.isfinite(eta_hat):
        raise PersistenceError(f"{name}: corrupt: non-finite values")
    return LearnedState(u, eta_hat, iterations, fp, float(header.get("saved_at", math.nan)))


# -- files -------------------------------------------------------------------------------------
_tmp_counter = 0
_tmp_lock = threading.Lock()


def _tmp_name(path: Path) -> Path:
    global _tmp_counter
    with _tmp_lock:
        _tmp_counter += 1
        k = _tmp_counter
    return path.with_name(f".{path.name}{_TMP_MARK}{os.getpid()}-{threading.get_ident()}-{k}")


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:          # not supported (Windows): the rename is all we can do
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def save(path: str | os.PathLike, u: Sequence[float], eta_hat: float, iterations: int,
         fp: Mapping[str, Any]) -> None:
    """Write the state atomically: the target is the old file or the new one, whatever happens.

    ValueError for a non-finite state (a good file is never replaced by a useless one);
    OSError from the file system.
    """
    path = Path(path)
    data = encode(u, eta_hat, iterations, fp)
    what = special_file(path)
    if what:                         # os.replace would put a regular file where a FIFO or a device was
        raise SpecialFileError(f"{path} is {what}, not a regular file: not replaced")
    tmp = _tmp_name(path)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o644)
    try:
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)             # the data is on disk before the name points at it
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)          # the rename itself is durable


def u_limit(p: Mapping[str, Any]) -> float:
    """The largest plausible |u_ILC|, m/s^2: b times the DAC range, b * max(|u_min|, |u_max|).

    u_ILC enters the command as u_ILC / b volts (eq. 22): beyond this it alone asks more than the
    output can give, which no learning on this plant converges to.
    """
    return float(p["model.b"]) * max(abs(float(p["u_min"])), abs(float(p["u_max"])))


def load(path: str | os.PathLike, fp: Mapping[str, Any], u_max_abs: float = math.inf,
         other_tool_path: bool = False) -> LearnedState | None:
    """The saved state, None if there is no file; PersistenceError if it must not be used.

    ``u_max_abs``: the largest plausible |u_ILC| (:func:`u_limit`), m/s^2.  ``other_tool_path``: a
    file that differs from ``fp`` only in ``tool_path`` is returned, not refused: the state's own
    ``fingerprint["tool_path"]`` says which path it was learned on (a controller restarted after the
    supervisor switched the path keeps it for that path, see :meth:`Controller.bank_learned`).  A path that is not a
    regular file raises :class:`SpecialFileError` without being opened.  Read-only: a refused
    file stays exactly as it is (see :func:`quarantine`).  Leftover temporary files of an
    interrupted save are not looked at.
    """
    path = Path(path)
    try:
        data = read_regular(path, MAX_FILE)
    except FileNotFoundError:
        return None
    except NotRegular as exc:
        raise SpecialFileError(f"learned-signal file {exc}") from None
    except FileRefused as exc:
        raise PersistenceError(f"learned-signal file {exc}") from None
    except OSError as exc:
        raise PersistenceError(f"{path}: cannot read: {exc.strerror or type(exc).__name__}") from None
    state = decode(data, str(path))
    running = dict(fp)
    if other_tool_path and "tool_path" in state.fingerprint:
        running["tool_path"] = state.fingerprint["tool_path"]
    diff = describe_mismatch(state.fingerprint, running)
    if diff:
        raise PersistenceError(f"{path}: learned under another configuration: " + "; ".join(diff))
    _check_plausible(state, fp, u_max_abs, str(path))
    state.path = str(path)
    return state


def _check_plausible(state: LearnedState, fp: Mapping[str, Any], u_max_abs: float, name: str) -> None:
    bins = fp.get("samples_per_iteration")
    if state.u and bins is not None and len(state.u) != int(bins):
        raise PersistenceError(f"{name}: implausible: {len(state.u)} bins, the configuration has {bins}")
    if not state.eta_hat >= 0.0:
        raise PersistenceError(f"{name}: implausible: eta_hat = {state.eta_hat!r} < 0")
    if state.iterations < 0:
        raise PersistenceError(f"{name}: implausible: {state.iterations} iterations")
    peak = max((abs(v) for v in state.u), default=0.0)
    if peak > u_max_abs:
        b = fp.get("model.b")
        volts = f" = {peak / float(b):.4g} V at b = {float(b):g}" if b else ""
        raise PersistenceError(f"{name}: implausible for the plant: |u_ILC| reaches {peak:.4g} m/s^2{volts}, "
                               f"beyond the DAC range (at most {u_max_abs:.4g} m/s^2)")


def special_file(path: str | os.PathLike) -> str:
    """What the path is when it exists and is not a regular file ("a FIFO", ...), else ""."""
    try:
        st = os.stat(path)
    except OSError:
        return ""
    return "" if stat.S_ISREG(st.st_mode) else kind(st.st_mode)


def check_writable(path: str | os.PathLike) -> str:
    """Why saving to ``path`` would fail ("" when it would not): a special file there, or its directory."""
    what = special_file(path)
    if what:
        return f"{path} is {what}, not a regular file: the learned signal is not saved there"
    why = directory_problem(path)
    return f"{why}: the learned signal is not saved" if why else ""


def quarantine(path: str | os.PathLike) -> Path:
    """Rename a refused file to ``<name>.rejected-<UTC time>`` (never overwriting one) and return it.

    The bytes are kept for a post-mortem; the caller can start learning afresh.
    """
    path = Path(path)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    for k in range(1000):
        new = path.with_name(f"{path.name}.rejected-{stamp}" + (f"-{k}" if k else ""))
        try:
            # link + unlink: unlike rename, link refuses an existing target
            os.link(path, new, follow_symlinks=False)    # a link is moved aside, not what it points to
        except FileExistsError:
            continue
        except OSError:
            if new.exists():
                continue
            os.rename(path, new)     # no hard links on this file system; the name was free just now
            _fsync_dir(path.parent)
            return new
        os.unlink(path)
        _fsync_dir(path.parent)
        return new
    raise PersistenceError(f"{path}: cannot find a free quarantine name")


def stale_temp_files(path: str | os.PathLike) -> list[Path]:
    """Temporary files of saves interrupted by a crash (their process is gone)."""
    path = Path(path)
    prefix = f".{path.name}{_TMP_MARK}"
    out = []
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return out
    for f in entries:
        if not f.name.startswith(prefix):
            continue
        try:
            pid = int(f.name[len(prefix):].split("-", 1)[0])
        except ValueError:
            continue
        if pid == os.getpid() or _alive(pid):
            continue
        out.append(f)
    return out


def remove_stale_temp_files(path: str | os.PathLike) -> int:
    """Delete what :func:`stale_temp_files` finds (call at start-up); the count removed."""
    k = 0
    for f in stale_temp_files(path):
        try:
            f.unlink()
            k += 1
        except OSError:
            pass
    return k


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


# -- off the hot path ----------------------------------------------------------------------------
@dataclass
class _Job:
    u: list[float]
    eta_hat: float
    iterations: int
    tool_path: str | None = None     # the path the signal was learned on (None: the saver's fingerprint's)


@dataclass
class SaverStats:
    submitted: int = 0
    saved: int = 0
    skipped: int = 0          # superseded by a newer state before they were written
    errors: int = 0
    last_saved_iterations: int = -1
    last_save_duration_s: float = math.nan


class BackgroundSaver:
    """Saves on a worker thread: the 10 kHz loop never waits on fsync.

    ``submit`` copies the state (a list copy: ~10 us for 5000 bins, once per
    iteration) and returns; the newest submitted state wins, older unsaved ones
    are dropped.  ``min_interval_s`` spaces the saves (SSD wear: 40 kB per
    revolution is 7 GB a day), ``flush`` bypasses it.  Errors are recorded in
    ``last_error`` and counted, never raised into the caller's loop.
    """

    def __init__(self, path: str | os.PathLike, fp: Mapping[str, Any], min_interval_s: float) -> None:
        """``min_interval_s``: persistence.save_period (0: save every boundary's state)."""
        self.path = Path(path)
        self.fp = dict(fp)
        self.min_interval_s = float(min_interval_s)
        self.last_error: BaseException | None = None
        self.stats = SaverStats()
        self._cv = threading.Condition()
        self._pending: _Job | None = None
        self._busy = False
        self._closed = False
        self._urgent = False
        self._last_start = -math.inf
        self._thread = threading.Thread(target=self._run, name="fts-learned-saver", daemon=True)
        self._thread.start()

    @classmethod
    def from_params(cls, p: Mapping[str, Any], fp: Mapping[str, Any]) -> BackgroundSaver | None:
        """From ``persistence.path`` (empty: no persistence, None) and ``persistence.save_period``."""
        cfg = PersistenceConfig.from_params(p)
        if not cfg.path:
            return None
        return cls(cfg.path, fp, cfg.save_period)

    def submit(self, u: Sequence[float], eta_hat: float, iterations: int, tool_path: str | None = None) -> None:
        """Queue a state for saving.  ``tool_path``: the fingerprint of the path ``u`` was learned on, when the
        controller has switched away from the one the saver was made with (else its file would carry the
        switched path's signal under the configured path's label: refused, or worse, taken for it, at restart)."""
        job = _Job(list(u), float(eta_hat), int(iterations), None if tool_path is None else str(tool_path))
        with self._cv:
            if self._closed:
                return
            if self._pending is not None:
                self.stats.skipped += 1
            self._pending = job
            self.stats.submitted += 1
            self._cv.notify()

    def flush(self, timeout: float | None = None) -> bool:
        """Save what is pending now; True when nothing is pending or being written anymore."""
        with self._cv:
            self._urgent = True
            self._cv.notify_all()
            ok = self._cv.wait_for(lambda: self._pending is None and not self._busy, timeout)
            self._urgent = False
            return ok

    def close(self, timeout: float | None = 5.0) -> bool:
        """Write what is pending, then stop the worker; True if it finished in time."""
        done = self.flush(timeout)
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._thread.join(timeout)
        return done and not self._thread.is_alive()

    @property
    def pending(self) -> bool:
        with self._cv:
            return self._pending is not None or self._busy

    def _run(self) -> None:
        cv = self._cv
        while True:
            with cv:
                while True:
                    if self._pending is not None:
                        wait = self._last_start + self.min_interval_s - time.monotonic()
                        if wait <= 0.0 or self._urgent or self._closed:
                            break
                        cv.wait(wait)
                    elif self._closed:
                        return
                    else:
                        cv.wait()
                job, self._pending = self._pending, None
                self._busy = True
            t0 = time.monotonic()
            self._last_start = t0
            try:
                fp = self.fp if job.tool_path is None else {**self.fp, "tool_path": job.tool_path}
                save(self.path, job.u, job.eta_hat, job.iterations, fp)
            except BaseException as exc:  # recorded, never raised: the control loop must go on
                with cv:
                    self.last_error = exc
                    self.stats.errors += 1
            else:
                with cv:
                    self.stats.saved += 1
                    self.stats.last_saved_iterations = job.iterations
            finally:
                with cv:
                    self.stats.last_save_duration_s = time.monotonic() - t0
                    self._busy = False
                    cv.notify_all()
