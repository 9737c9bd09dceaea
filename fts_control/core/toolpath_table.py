"""A tool path read from a table: z(theta) sampled over one revolution (CSV).

File format (one row per point, comma separated, SI units)::

    # comments start with '#', anywhere on a line; blank lines are ignored
    angle_rad, z_m          <- optional header: only as the first row, no field numeric
    0.0, 0.0
    0.00872664626, 3.42e-06
    ...

Why a periodic cubic spline: the controller feeds forward z' omega and
z'' omega^2 (eq. 8 of the paper's law), so the path must be C2 everywhere,
including across the spindle index where the last row meets the first.

Why a dense table at load: the controller evaluates the path twice per 100 us
sample in plain Python, so ``eval`` must be a few float operations.  The spline
is evaluated once (numpy) on ``table_size`` uniform angles and ``eval`` then
interpolates linearly between neighbouring table points; z gets a curvature
correction (below) so the table adds < 1e-11 m to the spline's own error.

Validation (each fault is a :class:`ToolPathError` naming the file and the
1-based line of the fault, or the data row nearest to it):

* syntax: exactly two fields per row, both numbers, both finite;
* angles strictly increasing, first in [0, 2 pi), last < first + 2 pi;
* coverage: at least ``MIN_POINTS`` = 8 rows and no gap (the wrap gap
  last -> first + 2 pi included) larger than ``MAX_GAP`` = pi/4.  Across a
  larger gap the spline would be inventing the part's shape, not interpolating
  it; 8 points is the least that any table with gaps <= pi/4 has;
* stroke: |z| <= ``stroke`` at every row and everywhere on the spline (a spline
  can overshoot between rows);
* plant: at ``rpm`` the feed-forward voltage u = (a1 z + a2 z' w + z'' w^2) / b
  (eq. 8's u_eq on the path) must stay within (1 - margin) * dac_range, the margin being held back for
  the feedback law and the learned signal; and the inertial acceleration
  |z'' w^2| alone must stay within b (1 - margin) dac_range.  The second check
  matters near the resonance (sqrt(a1) = 247 Hz), where the spring and inertia
  terms cancel in u: the voltage looks small but the motion then hangs on the
  model's a1 being exact, which it is not (plant mismatch is ~8 %).

Files (the name may come from a message on the ``tool_path`` topic): only from the
directories of ``reference.table_dirs`` (:func:`table_dirs`; symbolic links resolved), only
a regular file (a FIFO or a device is refused unopened), at most ``MAX_TABLE_BYTES`` and
``MAX_TABLE_ROWS`` data rows.  Faults name the file and the line, never the line's content
(whatever file was named, none of it reaches a log or ``/diagnostics``).

Off the control thread (:func:`cooperative`): a node parses a table handed over on a topic on
a worker thread; inside ``cooperative()`` the parser sleeps briefly every ``CHUNK`` rows, so
the control thread gets the interpreter within a fraction of a millisecond (without it, a
thread that computes holds it for the interpreter's switch interval, 5 ms, at a time).
"""
from __future__ import annotations

import hashlib
import io
import math
import os
import threading
import time
from array import array
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from .config import PathLimits
from .files import FileRefused, inside, read_regular

TWO_PI = 2.0 * math.pi
MIN_POINTS = 8             # rows per revolution, at least
MAX_GAP = math.pi / 4.0    # rad, largest allowed angle step between rows (wrap included)
DEFAULT_TABLE_SIZE = 8192  # uniform points per revolution of the evaluation table
MARGIN = 0.2               # of the output range, kept for the feedback and the learned signal
MAX_TABLE_BYTES = 8 << 20  # a file larger than this is refused unread (200 000 rows of two numbers fit)
MAX_TABLE_ROWS = 200_000   # data rows; the spline's solve is linear in them (~0.5 s here at the limit)
CHUNK = 256                # rows between two pauses of a cooperative parse (~0.3 ms of work)
PAUSE_S = 5e-5             # the pause: long enough for a waiting thread to take the interpreter


class ToolPathError(ValueError):
    """A tool-path table is unreadable, malformed, or asks more than the FTS can do."""


_coop = threading.local()


@contextmanager
def cooperative() -> Iterator[None]:
    """Tables built in this thread inside the block pause every ``CHUNK`` rows (see the module docstring)."""
    before = getattr(_coop, "on", False)
    _coop.on = True
    try:
        yield
    finally:
        _coop.on = before


def _pause() -> None:
    if getattr(_coop, "on", False):
        time.sleep(PAUSE_S)


def table_dirs(spec: str) -> list[Path]:
    """The directories of ``reference.table_dirs``: '{config}' replaced, relative ones from the working directory."""
    out = []
    for entry in str(spec).split(os.pathsep):
        entry = entry.strip()
        if not entry:
            continue
        if "{config}" in entry:
            from .params import config_dir  # lazy: only when the setting names it
            entry = entry.replace("{config}", str(config_dir()))
        out.append(Path(entry) if os.path.isabs(entry) else Path.cwd() / entry)
    return out


def _short(name: object) -> str:
    text = str(name)
    return text if len(text) <= 200 else text[:200] + "..."


def locate(name: str | os.PathLike, dirs: Sequence[Path]) -> Path:
    """The table file ``name`` inside ``dirs`` (else ToolPathError, with no hint of what exists outside).

    A relative name is tried in each directory, then (as before the directories existed) from the
    working directory and the config directory; only candidates whose real path lies in one of
    ``dirs`` count, so ``../../etc/passwd`` and a link out of a directory are refused alike.
    """
    p = Path(name)
    if p.is_absolute():
        candidates = [p]
    else:
        candidates = [d / p for d in dirs] + [Path.cwd() / p]
        try:
            from .params import config_dir  # lazy: only for relative names
            candidates.append(config_dir() / p)
        except ValueError:
            pass
    allowed = [c for c in candidates if inside(c, dirs)]
    if not allowed:
        where = os.pathsep.join(str(d) for d in dirs) or "none"
        raise ToolPathError(f"tool-path table {_short(name)!r} is outside the table directories "
                            f"(reference.table_dirs: {where}): refused, not read")
    for c in allowed:
        if os.path.lexists(c):
            return c
    return allowed[0]


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _floats(a: np.ndarray) -> array:
    """The values of a float array as a Python ``array('d')`` (one copy of the bytes)."""
    out = array("d")
    out.frombytes(np.ascontiguousarray(a, dtype=float).tobytes())
    return out


def _periodic_spline_m(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Second derivatives M_i of the periodic cubic spline through (x_i, y_i), period 2 pi.

    The cyclic tridiagonal system
        h_{i-1} M_{i-1} + 2 (h_{i-1} + h_i) M_i + h_i M_{i+1} = 6 (d_i - d_{i-1}),
    d_i = (y_{i+1} - y_i) / h_i, indices mod N, is solved by the Thomas algorithm
    with a Sherman-Morrison correction for the corner terms: O(N), and strictly
    diagonally dominant, so no pivoting is needed.  (No scipy in this package.)
    """
    n = x.shape[0]
    h = np.diff(np.append(x, x[0] + TWO_PI))                  # h_i = x_{i+1} - x_i, wrap included
    d = (np.roll(y, -1) - y) / h
    rhs = 6.0 * (d - np.roll(d, 1))
    h_prev = np.roll(h, 1)
    diag = 2.0 * (h_prev + h)
    lower = h_prev.copy()                                     # coefficient of M_{i-1}
    upper = h.copy()                                          # coefficient of M_{i+1}
    # A = T + u v^T with T tridiagonal: u = (gamma, 0.., 0, upper[-1]), v = (1, 0.., 0, lower[0]/gamma)
    gamma = -diag[0]
    alpha, beta = upper[-1], lower[0]                         # A[n-1, 0], A[0, n-1]
    tdiag = diag.copy()
    tdiag[0] -= gamma
    tdiag[-1] -= alpha * beta / gamma
    u = np.zeros(n)
    u[0], u[-1] = gamma, alpha

    # plain floats in arrays: a fast scalar loop, and no conversion of all rows in one call
    lo_l, up_l, td_l = _floats(lower), _floats(upper), _floats(tdiag)

    def thomas(r: np.ndarray) -> np.ndarray:
        r_l = _floats(r)
        c = array("d", bytes(8 * n))
        g = array("d", bytes(8 * n))
        c[0] = up_l[0] / td_l[0]
        g[0] = r_l[0] / td_l[0]
        for start in range(1, n, CHUNK):
            for i in range(start, min(start + CHUNK, n)):
                den = td_l[i] - lo_l[i] * c[i - 1]
                c[i] = up_l[i] / den
                g[i] = (r_l[i] - lo_l[i] * g[i - 1]) / den
            _pause()
        out = array("d", bytes(8 * n))
        out[-1] = g[-1]
        for stop in range(n - 2, -1, -CHUNK):
            for i in range(stop, max(stop - CHUNK, -1), -1):
                out[i] = g[i] - c[i] * out[i + 1]
            _pause()
        return np.frombuffer(out, dtype=float).copy()

    ys = thomas(rhs)
    q = thomas(u)
    vy = ys[0] + beta / gamma * ys[-1]
    vq = q[0] + beta / gamma * q[-1]
    return ys - q * (vy / (1.0 + vq))


def _spline_eval(x: np.ndarray, y: np.ndarray, m: np.ndarray, t: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """z, z', z'' of the periodic spline at angles t (any real values)."""
    n = x.shape[0]
    xe = np.append(x, x[0] + TWO_PI)
    ye = np.append(y, y[0])
    me = np.append(m, m[0])
    tt = x[0] + np.mod(t - x[0], TWO_PI)                      # into [x0, x0 + 2 pi)
    k = np.clip(np.searchsorted(xe, tt, side="right") - 1, 0, n - 1)
    h = xe[k + 1] - xe[k]
    a = (xe[k + 1] - tt) / h
    b = (tt - xe[k]) / h
    mk, mk1 = me[k], me[k + 1]
    z = a * ye[k] + b * ye[k + 1] + ((a ** 3 - a) * mk + (b ** 3 - b) * mk1) * h * h / 6.0
    dz = (ye[k + 1] - ye[k]) / h - (3.0 * a * a - 1.0) / 6.0 * h * mk + (3.0 * b * b - 1.0) / 6.0 * h * mk1
    ddz = a * mk + b * mk1
    return z, dz, ddz


class TablePath:
    """A periodic tool path from (angle, z) points: ``eval(theta) -> (z, z', z'')`` in m, m/rad, m/rad^2.

    Build it with :meth:`from_csv` (a file) or directly from arrays (tests, CAM
    code).  ``limits`` (stroke, spindle speed, output range, model: a
    :class:`~fts_control.core.config.PathLimits` view of the parameters) is what
    it is checked against; ``margin`` of the output range is kept for the feedback
    and the learned signal.
    """

    __slots__ = ("angles", "z", "source", "stroke", "rpm", "peak", "fingerprint", "table_size",
                 "max_voltage", "max_accel", "_rows", "_scale", "_h2")

    def __init__(self, angles: Sequence[float], z: Sequence[float], limits: PathLimits, *,
                 margin: float = MARGIN, table_size: int = DEFAULT_TABLE_SIZE, source: str = "<arrays>",
                 lines: Sequence[int] | None = None) -> None:
        """``lines``: the file line of each point, for messages (default: row numbers 1..N)."""
        stroke, rpm, dac_range = limits.stroke, limits.rpm, limits.dac_range
        a1, a2, b = limits.a1, limits.a2, limits.b
        self.source = source
        ang = np.asarray(angles, dtype=float).ravel()
        zz = np.asarray(z, dtype=float).ravel()
        if ang.shape != zz.shape:
            raise ToolPathError(f"{source}: {ang.size} angles but {zz.size} z values")
        n = ang.size
        line_no = list(range(1, n + 1)) if lines is None else [int(v) for v in lines]
        if len(line_no) != n:
            raise ToolPathError(f"{source}: {len(line_no)} line numbers for {n} points")
        for name, v, positive in (("stroke", stroke, True), ("dac_range", dac_range, True), ("a1", a1, True),
                                  ("b", b, True), ("a2", a2, False), ("rpm", rpm, False)):
            if not (math.isfinite(v) and (v > 0.0 if positive else v >= 0.0)):
                raise ValueError(f"TablePath: {name} = {v!r} must be finite and {'>' if positive else '>='} 0")
        if not (0.0 <= margin < 1.0):
            raise ValueError(f"TablePath: margin = {margin!r} must be in [0, 1)")
        if int(table_size) < 64:
            raise ValueError(f"TablePath: table_size = {table_size!r} must be >= 64")
        self._check_rows(ang, zz, line_no, stroke)

        m = _periodic_spline_m(ang, zz)
        size = int(table_size)
        grid = TWO_PI * np.arange(size) / size
        tz, tdz, tddz = _spline_eval(ang, zz, m, grid)

        def nearest_line(theta: float) -> int:
            dist = np.abs(np.mod(ang - theta + math.pi, TWO_PI) - math.pi)
            return line_no[int(np.argmin(dist))]

        def fault(i: int, text: str) -> ToolPathError:
            th = float(grid[i])
            return ToolPathError(f"{source}, line {nearest_line(th)} (nearest row to theta = {th:.6f} rad): "
                                 f"{text}")

        # the spline may overshoot between rows: check it, not just the rows
        i = int(np.argmax(np.abs(tz)))
        if abs(tz[i]) > stroke:
            raise fault(i, f"interpolated |z| = {abs(tz[i]):.4e} m exceeds the FTS stroke {stroke:.4e} m "
                           "(the spline overshoots between rows; add points)")
        w = rpm * TWO_PI / 60.0
        u_lim = (1.0 - margin) * dac_range
        volt = (a1 * tz + a2 * tdz * w + tddz * w * w) / b
        i = int(np.argmax(np.abs(volt)))
        if abs(volt[i]) > u_lim:
            raise fault(i, f"feed-forward voltage {volt[i]:+.3f} V at {rpm:g} rpm exceeds the usable DAC range "
                           f"±{u_lim:.3f} V (±{dac_range:g} V less a {margin:g} margin): the plant cannot "
                           "follow this path at this speed")
        acc = tddz * w * w
        a_lim = b * u_lim
        i = int(np.argmax(np.abs(acc)))
        if abs(acc[i]) > a_lim:
            raise fault(i, f"tool acceleration z'' w^2 = {acc[i]:+.4g} m/s^2 at {rpm:g} rpm exceeds "
                           f"b x usable DAC range = {a_lim:.4g} m/s^2: implausible for this FTS")

        self.angles, self.z = ang, zz
        self.stroke, self.rpm, self.table_size = float(stroke), float(rpm), size
        self.peak = float(max(np.max(np.abs(tz)), np.max(np.abs(zz))))
        self.max_voltage = float(abs(volt[int(np.argmax(np.abs(volt)))]))
        self.max_accel = float(np.max(np.abs(acc)))
        digest = hashlib.sha256(np.ascontiguousarray(np.stack([ang, zz]), dtype="<f8").tobytes()).hexdigest()
        self.fingerprint = f"table:{n}:sha256={digest}"
        # rows[i] = (z_i, z'_i, z''_i, and the steps to point i+1); two extra rows so that
        # theta % 2 pi rounding up to 2 pi (index == size) needs no branch in eval
        ez = np.concatenate([tz, tz[:2]])
        edz = np.concatenate([tdz, tdz[:2]])
        eddz = np.concatenate([tddz, tddz[:2]])
        self._rows = tuple(zip(ez[:-1].tolist(), edz[:-1].tolist(), eddz[:-1].tolist(),
                               np.diff(ez).tolist(), np.diff(edz).tolist(), np.diff(eddz).tolist()))
        self._scale = size / TWO_PI
        hstep = TWO_PI / size
        self._h2 = 0.5 * hstep * hstep

    def _check_rows(self, ang: np.ndarray, zz: np.ndarray, line_no: list[int], stroke: float) -> None:
        # vectorised: a long Python loop over rows would hold the interpreter on a worker thread
        src = self.source
        n = ang.size
        if n == 0:
            raise ToolPathError(f"{src}: no data rows (empty table)")
        bad = np.flatnonzero(~(np.isfinite(ang) & np.isfinite(zz)))
        if bad.size:
            k = int(bad[0])
            raise ToolPathError(f"{src}, line {line_no[k]}: non-finite value ({ang[k]!r}, {zz[k]!r})")
        if not (0.0 <= ang[0] < TWO_PI):
            raise ToolPathError(f"{src}, line {line_no[0]}: first angle {ang[0]!r} rad must be in [0, 2 pi)")
        bad = np.flatnonzero(~(ang[1:] > ang[:-1]))
        if bad.size:
            k = int(bad[0]) + 1
            raise ToolPathError(f"{src}, line {line_no[k]}: angle {ang[k]!r} rad is not greater than the "
                                f"previous row's {ang[k - 1]!r} (line {line_no[k - 1]}): angles must be "
                                "strictly increasing")
        if not ang[-1] < ang[0] + TWO_PI:
            raise ToolPathError(f"{src}, line {line_no[-1]}: last angle {ang[-1]!r} rad is not below first + 2 pi "
                                f"= {ang[0] + TWO_PI!r}: the table must cover one revolution, without the "
                                "repeated end point")
        if n < MIN_POINTS:
            raise ToolPathError(f"{src}, line {line_no[-1]}: only {n} rows, a revolution needs at least "
                                f"{MIN_POINTS}")
        gaps = np.diff(np.append(ang, ang[0] + TWO_PI))
        k = int(np.argmax(gaps))
        if gaps[k] > MAX_GAP:
            nxt = (k + 1) % n
            wrap = " (across the wrap to the first row)" if nxt == 0 else ""
            raise ToolPathError(f"{src}, line {line_no[k]}: gap of {gaps[k]:.4f} rad to the next row (line "
                                f"{line_no[nxt]}){wrap} exceeds the largest allowed {MAX_GAP:.4f} rad (pi/4)")
        bad = np.flatnonzero(np.abs(zz) > stroke)
        if bad.size:
            k = int(bad[0])
            raise ToolPathError(f"{src}, line {line_no[k]}: |z| = {abs(zz[k]):.4e} m exceeds the FTS stroke "
                                f"{stroke:.4e} m")

    @classmethod
    def from_csv(cls, path: str | os.PathLike, limits: PathLimits, *, margin: float = MARGIN,
                 table_size: int = DEFAULT_TABLE_SIZE, dirs: Sequence[str | os.PathLike] | None = None
                 ) -> "TablePath":
        """Load and validate a table file.

        ``dirs`` (``reference.table_dirs``, see :func:`table_dirs` and :func:`locate`): the file must
        be in one of them.  Without ``dirs`` (tools, tests), a relative path that does not exist
        from the working directory is also looked up under the package's config directory (so a
        scenario can say ``toolpaths/sine20.csv`` whichever directory a node starts in).
        """
        p = Path(path)
        if str(path) == "":
            raise ToolPathError("reference.table_file is empty: a table tool path needs a CSV file")
        if dirs is not None:
            p = locate(path, [Path(d) for d in dirs])
        elif not p.is_absolute() and not p.exists():
            try:
                from .params import config_dir  # lazy: only for relative names
                alt = config_dir() / p
                if alt.exists():
                    p = alt
            except ValueError:
                pass
        try:
            data = read_regular(p, MAX_TABLE_BYTES)
        except FileRefused as exc:
            raise ToolPathError(f"cannot read tool-path table {exc}") from None
        except OSError as exc:
            raise ToolPathError(f"cannot read tool-path table {p}: {exc.strerror or type(exc).__name__}") from None
        angles, zs, lines = array("d"), array("d"), []
        first_content = True
        text = io.TextIOWrapper(io.BytesIO(data), encoding="utf-8", newline=None)
        no = 0
        try:
            for no, raw in enumerate(text, start=1):
                if not no % CHUNK:
                    _pause()
                body = raw.split("#", 1)[0].strip()
                if not body:
                    continue
                fields = [f.strip() for f in body.split(",")]
                was_first, first_content = first_content, False
                if was_first and not any(_is_number(f) for f in fields):
                    continue                                   # header row
                # the row's text is never quoted: the file may be anything the sender named
                if len(fields) != 2:
                    raise ToolPathError(f"{p}, line {no}: expected 2 comma-separated fields (angle_rad, z_m), "
                                        f"got {len(fields)}")
                try:
                    a, z = float(fields[0]), float(fields[1])
                except ValueError:
                    raise ToolPathError(f"{p}, line {no}: not a number in field "
                                        f"{1 if not _is_number(fields[0]) else 2}") from None
                if not (math.isfinite(a) and math.isfinite(z)):
                    raise ToolPathError(f"{p}, line {no}: non-finite value") from None
                if len(lines) >= MAX_TABLE_ROWS:
                    raise ToolPathError(f"{p}, line {no}: more than {MAX_TABLE_ROWS} data rows")
                angles.append(a)
                zs.append(z)
                lines.append(no)
        except UnicodeDecodeError:
            raise ToolPathError(f"{p}, after line {no}: not UTF-8 text") from None
        if not lines:
            raise ToolPathError(f"{p}: no data rows (the file is empty or holds only comments/a header)")
        return cls(np.frombuffer(angles, dtype=float).copy(), np.frombuffer(zs, dtype=float).copy(), limits,
                   margin=margin, table_size=table_size, source=str(p), lines=lines)

    def eval(self, theta: float) -> tuple[float, float, float]:
        """(z, dz/dtheta, d2z/dtheta2) at any finite angle theta (rad), wrapped into [0, 2 pi).

        Linear interpolation between table points, with z corrected by the
        interpolated curvature (-f (1 - f) h^2 z''/2): exact for a quadratic,
        continuous at the table points, one multiply more than plain linear.
        """
        x = (theta % TWO_PI) * self._scale
        i = int(x)
        f = x - i
        z0, d0, c0, zs, ds, cs = self._rows[i]
        c = c0 + f * cs
        return z0 + f * zs - self._h2 * f * (1.0 - f) * c, d0 + f * ds, c

    def __repr__(self) -> str:
        return (f"TablePath({self.source!r}, {self.angles.size} rows, peak {self.peak:.3e} m, "
                f"{self.fingerprint[:30]}...)")
