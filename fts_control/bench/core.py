"""Benchmark of the control core (offline, no ROS): accuracy targets and speed, with baselines.

    python -m fts_control.bench.core [--quick]

Every figure is printed beside a baseline measured in the same run (or, for the
accuracy, the paper's own number):

* Table 1 / Table 2: the four laws at iteration 10 on ``nominal`` and ``load_1n``,
  beside the paper and beside the feed-forward alone (no feedback);
* learning stays put: ILC-ASMC (tuned) at iteration 100 vs iteration 10, and the
  ``paper`` setting (Q = identity, no lead) over 300 iterations, which diverges;
* spindle speed ripple +-5 % vs constant speed (learning indexed by angle);
* speed: one control step (``Controller.step``) beside the cost of calling an empty
  function with the same arguments; the 4-law, 10-iteration table in seconds.

The last line is one JSON object with the figures.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from datetime import datetime, timezone

from ..core import params as P
from ..core.closed_loop import ClosedLoop, FeedForward
from ..core.controller import Controller
from ..tools.experiment import PAPER_TABLE, run, table


def feedforward_only(scenario: str, iterations: int) -> float:
    """e_rms (m) of the inverse-model feed-forward alone at the last iteration: the no-feedback baseline."""
    p = P.load(scenario)
    return list(ClosedLoop(p, FeedForward(p)).run(iterations))[-1].true.e_rms


def step_cost(law: str, n: int = 100_000, repeat: int = 5) -> tuple[float, float]:
    """Best-of-``repeat`` seconds per Controller.step, and per call of an empty function (the harness)."""
    ctrl = Controller(P.load("nominal", overrides={"law": law}))
    step = ctrl.step
    w = 4 * math.pi
    thetas = [(w * k * 1e-4) % (2 * math.pi) for k in range(n)]
    ys = [20e-6 * math.sin(20 * t) for t in thetas]

    def empty(y, th, om):
        return 0.0

    def loop(fn):
        t0 = time.perf_counter()
        for y, th in zip(ys, thetas):
            fn(y, th, w)
        return (time.perf_counter() - t0) / n

    best = min(loop(step) for _ in range(repeat))
    base = min(loop(empty) for _ in range(repeat))
    return best, base


def series(profile: str, iterations: int, **overrides) -> list[float]:
    p = P.load("nominal", profile, overrides={"law": "ilc_asmc", **overrides})
    return [m.e_rms for m in run(p, iterations)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fts_control.bench.core", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter long runs (30 / 60 iterations)")
    a = ap.parse_args(argv)
    long_default, long_paper = (30, 60) if a.quick else (100, 300)
    out: dict = {}
    print(f"# fts_control core benchmark, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
          f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}")

    for scen in ("nominal", "load_1n"):
        t0 = time.perf_counter()
        res = table(scen, 10)
        secs = time.perf_counter() - t0
        ff = feedforward_only(scen, 3)
        paper = PAPER_TABLE.get(scen, {})
        print(f"\n## {scen}: iteration 10 (nm)   [baseline: feed-forward alone, no feedback: e_rms {ff * 1e9:.0f} nm]")
        print(f"{'law':<9} {'e_max':>9} {'e_rms':>9} {'e_rms %':>8} {'paper e_max':>12} {'paper e_rms':>12}")
        for law, ms in res.items():
            m = ms[-1]
            pe = paper.get(law)
            ptxt = f"{pe[0]:>12.2f} {pe[1]:>12.2f}" if pe else f"{'-':>12} {'-':>12}"
            print(f"{law:<9} {m.e_max_nm:>9.2f} {m.e_rms_nm:>9.2f} {m.e_rms_pct:>7.3f}% {ptxt}")
            out[f"{scen}.{law}.e_rms_nm"] = round(m.e_rms_nm, 3)
            out[f"{scen}.{law}.e_max_nm"] = round(m.e_max_nm, 3)
        out[f"{scen}.feedforward_only_e_rms_nm"] = round(ff * 1e9, 1)
        out[f"{scen}.table_seconds"] = round(secs, 2)
        print(f"(4 laws x 10 iterations in {secs:.2f} s; target <= 5 s)")
    n = out
    ranking = n["nominal.pid.e_rms_nm"] > n["nominal.smc.e_rms_nm"] > n["nominal.asmc.e_rms_nm"] > \
        n["nominal.ilc_asmc.e_rms_nm"]
    out["ranking_kept"] = ranking
    print(f"\ntargets, nominal it. 10: ILC-ASMC rms <= 10 nm, max <= 60 nm; ASMC <= 250, SMC <= 300, PID <= 400 nm rms;"
          f" ranking PID > SMC > ASMC > ILC-ASMC: {'kept' if ranking else 'NOT kept'}; load_1n ILC-ASMC <= 20 nm rms")

    res = table("nominal", 10, profile="paper")
    print("paper setting (lambda1 = 500, lambda2 = 0.3, Q = I, no lead), nominal, iteration 10: "
          + ", ".join(f"{law} {ms[-1].e_rms_nm:.1f} nm rms" for law, ms in res.items()))
    out.update({f"paper_profile.{law}.e_rms_nm": round(ms[-1].e_rms_nm, 2) for law, ms in res.items()})

    for scen in ("multi_freq", "async_disturbance"):
        res = table(scen, 10, laws=("asmc", "ilc_asmc"))
        print(f"{scen}: ASMC {res['asmc'][-1].e_rms_nm:.2f} nm rms, ILC-ASMC {res['ilc_asmc'][-1].e_rms_nm:.2f} nm rms "
              "(iteration 10)")
        out[f"{scen}.ilc_asmc.e_rms_nm"] = round(res["ilc_asmc"][-1].e_rms_nm, 3)
        out[f"{scen}.asmc.e_rms_nm"] = round(res["asmc"][-1].e_rms_nm, 3)

    print("\n## learning over many iterations (ILC-ASMC, nominal, e_rms nm)")
    tuned = series("tuned", long_default)
    ratio = tuned[-1] / tuned[9]
    marks = [i for i in (1, 2, 5, 10, 20, 30, 50, 75, 100, 150, 200, 250, 300) if i <= long_default]
    print("tuned  " + "  ".join(f"{i}:{tuned[i - 1] * 1e9:.2f}" for i in marks))
    to_2x = next(i + 1 for i, v in enumerate(tuned) if v <= 2.0 * tuned[-1])
    print(f"tuned: iteration {long_default} / iteration 10 = {ratio:.3f} (target <= 1.1); within 2x of iteration "
          f"{long_default} from revolution {to_2x} (target 3)")
    paper = series("paper", long_paper)
    pmarks = [i for i in (1, 2, 5, 10, 20, 50, 100, 120, 150, 200, 250, 300) if i <= long_paper]
    print("paper  " + "  ".join(f"{i}:{paper[i - 1] * 1e9:.2f}" for i in pmarks))
    best_i = min(range(len(paper)), key=lambda i: paper[i])
    print(f"paper setting: best {paper[best_i] * 1e9:.2f} nm at iteration {best_i + 1}, "
          f"then {paper[-1] * 1e9:.2f} nm at iteration {long_paper}: "
          f"{'diverges' if paper[-1] > 1.5 * paper[best_i] else 'no divergence seen in this run'}")
    out.update(tuned_iterations_to_2x=to_2x)
    out.update(tuned_rms_10_nm=round(tuned[9] * 1e9, 3), tuned_rms_last_nm=round(tuned[-1] * 1e9, 3),
               tuned_ratio_last_over_10=round(ratio, 3), tuned_iterations=long_default,
               paper_best_nm=round(paper[best_i] * 1e9, 3), paper_best_iteration=best_i + 1,
               paper_last_nm=round(paper[-1] * 1e9, 3), paper_iterations=long_paper)

    const = series("tuned", 10)
    rip = series("tuned", 10, **{"spindle.ripple": 0.05, "spindle.ripple_hz": 0.7})
    print(f"\n## spindle speed ripple +-5 % (0.7 Hz): ILC-ASMC e_rms at iteration 10 {rip[-1] * 1e9:.2f} nm "
          f"vs constant speed {const[-1] * 1e9:.2f} nm: x{rip[-1] / const[-1]:.2f} (target <= 1.5)")
    out.update(ripple_rms_nm=round(rip[-1] * 1e9, 3), constant_rms_nm=round(const[-1] * 1e9, 3),
               ripple_ratio=round(rip[-1] / const[-1], 3))

    print("\n## speed: one control step (Controller.step, plain floats) [baseline: empty call, same loop]")
    for law in P.LAWS:
        cost, base = step_cost(law)
        print(f"{law:<9} {cost * 1e6:6.2f} us per step   [empty call {base * 1e6:5.2f} us]   "
              f"net {max(cost - base, 0) * 1e6:5.2f} us (target <= 3 us; budget at 10 kHz: 100 us)")
        out[f"step_us.{law}"] = round(cost * 1e6, 3)
        out[f"step_net_us.{law}"] = round(max(cost - base, 0) * 1e6, 3)
    out["empty_call_us"] = round(base * 1e6, 3)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
