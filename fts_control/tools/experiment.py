"""Offline experiment: the controller core against the simulated plant, no ROS.

    python -m fts_control.tools.experiment --scenario nominal --controller ilc_asmc --iterations 10 [--json]
    python -m fts_control.tools.experiment --scenario nominal --table         # all four laws vs Table 1

One iteration = one spindle revolution (5000 samples at 10 kHz, 120 rpm).  The
plant runs continuously: it is not reset between iterations.  Errors are measured
on the true tool position (the plant state), not on the noisy encoder.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any, Iterator, Mapping

from ..core import params as P
from ..core.closed_loop import ClosedLoop, SampleHook
from ..core.metrics import IterationMetrics, header, row

#: Table 1 (nominal) and Table 2 (1 N load) of the paper, nm.
PAPER_TABLE = {
    "nominal": {"pid": (806.24, 549.84), "smc": (874.85, 366.09), "asmc": (511.84, 228.91),
                "ilc_asmc": (84.95, 56.21)},
    "load_1n": {"asmc": (987.91, 338.77), "ilc_asmc": (268.87, 120.76)},
}


def run(p: Mapping[str, Any], iterations: int, on_sample: SampleHook | None = None) -> Iterator[IterationMetrics]:
    """Yield the metrics of each iteration (1-based) of ``p['law']`` on the scenario ``p``.

    The loop is :class:`fts_control.core.closed_loop.ClosedLoop`; ``on_sample(sample, controller)``
    is its per-sample hook.
    """
    for r in ClosedLoop(p).run(iterations, on_sample):
        yield r.true


def table(scenario: str, iterations: int, profile: str = "tuned", overrides: Mapping[str, Any] | None = None,
          laws: tuple[str, ...] = P.LAWS) -> dict[str, list[IterationMetrics]]:
    out = {}
    for law in laws:
        p = P.load(scenario, profile, overrides={**(overrides or {}), "law": law})
        out[law] = list(run(p, iterations))
    return out


def print_table(scenario: str, results: Mapping[str, list[IterationMetrics]], file=sys.stdout) -> None:
    paper = PAPER_TABLE.get(scenario, {})
    print(f"scenario {scenario}: iteration {max(len(v) for v in results.values())}, ours vs paper "
          f"({'Table 2' if scenario == 'load_1n' else 'Table 1'} where it has the column)", file=file)
    print(f"{'controller':<10} {'e_max nm':>10} {'e_max %':>8} {'e_rms nm':>10} {'e_rms %':>8}   "
          f"{'paper e_max':>11} {'paper e_rms':>11}", file=file)
    for law, ms in results.items():
        m = ms[-1]
        pe = paper.get(law)
        ptxt = f"{pe[0]:>11.2f} {pe[1]:>11.2f}" if pe else f"{'-':>11} {'-':>11}"
        print(f"{law:<10} {m.e_max_nm:>10.2f} {m.e_max_pct:>7.3f}% {m.e_rms_nm:>10.2f} {m.e_rms_pct:>7.3f}%   "
              f"{ptxt}", file=file)


def parse_value(text: str) -> Any:
    """A command-line value as YAML, except that 4e5 is a number (YAML 1.1 would keep it a string)."""
    import yaml
    value = yaml.safe_load(text)
    if isinstance(value, str):
        try:
            return float(text)
        except ValueError:
            return value
    return value


def parse_sets(items: list[str], ap: argparse.ArgumentParser) -> dict[str, Any]:
    """``--set NAME=VALUE`` options as parameter overrides (shared by the command-line tools)."""
    overrides: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--set expects NAME=VALUE, got {item!r}")
        overrides[name] = parse_value(value)
    return overrides


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fts_control.tools.experiment", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="nominal", help="scenario name in config/scenarios, or a YAML path")
    ap.add_argument("--controller", default="ilc_asmc", choices=P.LAWS)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--profile", default="tuned", help="tuned (default) or paper (config/profiles/paper.yaml)")
    ap.add_argument("--params-file", action="append", default=[], help="extra parameter file(s), applied last")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override one parameter (YAML value), e.g. --set smc.lambda1=500")
    ap.add_argument("--json", action="store_true", help="one JSON object per iteration")
    ap.add_argument("--table", action="store_true", help="all four controllers, our numbers beside the paper's")
    a = ap.parse_args(argv)
    if a.iterations < 1:
        ap.error("--iterations must be >= 1")
    overrides = parse_sets(a.set, ap)
    try:
        if a.table:
            t0 = time.perf_counter()
            res = table(a.scenario, a.iterations, a.profile, overrides)
            if a.json:
                for law, ms in res.items():
                    for m in ms:
                        print(json.dumps({"controller": law, **m.as_dict()}))
            else:
                print_table(a.scenario, res)
                print(f"({time.perf_counter() - t0:.2f} s for {len(res)} controllers x {a.iterations} iterations)")
            return 0
        p = P.load(a.scenario, a.profile, a.params_file, {**overrides, "law": a.controller})
    except (P.ParameterError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not a.json:
        print(f"scenario {p['scenario']}, controller {a.controller}, profile {a.profile}")
        print(header())
    for m in run(p, a.iterations):
        if a.json:
            print(json.dumps({"controller": a.controller, "scenario": p["scenario"], **m.as_dict()}), flush=True)
        else:
            print(row(m), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
