"""Tool paths: the reference z(theta) as a function of the spindle angle.

The FTS follows the spindle, so the reference is a function of angle, not time:
y_d(t) = z(theta(t)), y_d' = z'(theta) omega, y_d'' = z''(theta) omega^2 (+ z' omega',
neglected: the spindle's acceleration is tiny against the path's curvature).
Every kind returns (z, dz/dtheta, d2z/dtheta2) in metres per radian^n, SI.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Protocol, Sequence

from .config import PathLimits, ReferenceConfig

TWO_PI = 2.0 * math.pi


class ToolPath(Protocol):
    peak: float          # max |z| over a revolution, m (the "% of reference peak" base)
    fingerprint: str     # identifies the path for the learned-signal file

    def eval(self, theta: float) -> tuple[float, float, float]: ...


class SinePath:
    """The paper's reference (§5.3): z = offset + A sin(n theta + phase); 40 Hz at n = 20, 120 rpm."""

    __slots__ = ("amplitude", "cycles", "offset", "phase", "peak", "fingerprint", "_a1", "_a2")

    def __init__(self, amplitude: float, cycles_per_rev: int, offset: float, phase: float) -> None:
        self.amplitude, self.cycles, self.offset, self.phase = amplitude, int(cycles_per_rev), offset, phase
        self._a1 = amplitude * self.cycles
        self._a2 = -amplitude * self.cycles * self.cycles
        self.peak = abs(offset) + abs(amplitude)
        self.fingerprint = f"sine:{amplitude!r}:{self.cycles}:{offset!r}:{phase!r}"

    def eval(self, theta: float) -> tuple[float, float, float]:
        arg = self.cycles * theta + self.phase
        s = math.sin(arg)
        return self.offset + self.amplitude * s, self._a1 * math.cos(arg), self._a2 * s


class HarmonicPath:
    """A sum of spindle harmonics: z = offset + sum_i A_i sin(n_i theta + phi_i)."""

    def __init__(self, orders: Sequence[float], amplitudes: Sequence[float], phases: Sequence[float],
                 offset: float) -> None:
        if not (len(orders) == len(amplitudes) == len(phases)):
            raise ValueError("harmonic orders, amplitudes and phases must have the same length")
        for n in orders:
            if n != int(n) or n < 0:
                raise ValueError(f"harmonic order {n} must be a non-negative integer (periodic per revolution)")
        self.terms = tuple((float(n), float(a), float(p)) for n, a, p in zip(orders, amplitudes, phases))
        self.offset = offset
        grid = [self.eval(TWO_PI * i / 4096)[0] for i in range(4096)]
        self.peak = max(abs(v) for v in grid)
        self.fingerprint = "harmonics:" + ";".join(f"{n!r},{a!r},{p!r}" for n, a, p in self.terms) + f":{offset!r}"

    def eval(self, theta: float) -> tuple[float, float, float]:
        z, dz, ddz = self.offset, 0.0, 0.0
        for n, a, p in self.terms:
            arg = n * theta + p
            s, c = math.sin(arg), math.cos(arg)
            z += a * s
            dz += a * n * c
            ddz -= a * n * n * s
        return z, dz, ddz


def build(p: Mapping[str, Any]) -> ToolPath:
    """The tool path the parameters describe (``reference.*``; a table is checked against :class:`PathLimits`)."""
    cfg = ReferenceConfig.from_params(p)
    return build_path(cfg, PathLimits.from_params(p) if cfg.kind == "table" else None)


def build_path(cfg: ReferenceConfig, limits: PathLimits | None) -> ToolPath:
    """The tool path of ``cfg``; ``limits`` (needed for a table) are what the plant can follow at the speed."""
    kind = cfg.kind
    if kind == "sine":
        path: ToolPath = SinePath(cfg.amplitude, cfg.cycles_per_rev, cfg.offset, cfg.phase)
    elif kind == "harmonics":
        path = HarmonicPath(cfg.harmonic_orders, cfg.harmonic_amplitudes, cfg.harmonic_phases, cfg.offset)
    elif kind == "table":
        from .toolpath_table import TablePath, table_dirs  # optional: it loads a file, numpy's spline maths
        if limits is None:
            raise ValueError("a table tool path is checked against the plant: PathLimits needed")
        path = TablePath.from_csv(cfg.table_file, limits, dirs=table_dirs(cfg.table_dirs))
    else:  # validated by params already
        raise ValueError(f"unknown reference.kind {kind!r}")
    if path.peak > cfg.stroke:
        raise ValueError(f"tool path peak {path.peak:.3e} m exceeds the FTS stroke "
                         f"reference.stroke = {cfg.stroke:.3e} m")
    return path


MAX_SPEC_CHARS = 1 << 16    # a tool-path message longer than this is not a map of reference.* parameters


def _revolution(value: Any) -> int:
    """``from_revolution`` of a tool-path message: a whole revolution number >= 0, else ValueError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value != int(value) or not 0 <= value < 2**53:
        raise ValueError(f"tool path: from_revolution = {value!r} must be a whole number >= 0")
    return int(value)


def from_spec(text: str, base: Mapping[str, Any]) -> tuple[ToolPath, dict[str, Any]]:
    """A tool path handed over as YAML text (the ``tool_path`` topic of the cell).

    The text is a map of ``reference.*`` parameters, with or without the prefix, e.g.
    ``{kind: table, table_file: toolpaths/freeform.csv}``; keys it does not name keep
    their values from ``base``.  Returns the built path and the map of the keys given
    (``from_revolution``, if present, is passed through).  Raises ValueError (or
    ParameterError, a ValueError) naming the bad key.
    """
    import yaml

    from . import params as P
    if not isinstance(text, str) or len(text) > MAX_SPEC_CHARS:
        raise ValueError(f"tool path: the YAML text must be a string of at most {MAX_SPEC_CHARS} characters")
    try:
        spec = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"tool path: malformed YAML: {str(exc)[:200]}") from None
    except RecursionError:          # nested thousands deep: a hostile message, not a tool path
        raise ValueError("tool path: YAML nested too deep") from None
    if not isinstance(spec, Mapping):
        raise ValueError("tool path: expected a YAML map of reference.* parameters")
    given: dict[str, Any] = {}
    for key, value in spec.items():
        key = str(key)
        if key == "from_revolution":
            given[key] = _revolution(value)
            continue
        name = key if key.startswith("reference.") else f"reference.{key}"
        if not name.startswith("reference.") or name not in P.SPEC_BY_NAME:
            raise ValueError(f"tool path: unknown key '{key[:80]}' (expected reference.* parameters)")
        if name == "reference.table_dirs":      # where files may be read from is the node's, not the sender's
            raise ValueError("tool path: reference.table_dirs cannot be set by a message (a node parameter)")
        given[name] = P.SPEC_BY_NAME[name].check(value)
    merged = {**base, **{k: v for k, v in given.items() if k.startswith("reference.")}}
    P.check_consistency(merged)
    return build(merged), given
