"""Offline, deterministic gap x phase x law map of lock-ins after an open-loop gap (issue 9).

    python -m fts_control.bench_reentry [--laws ...] [--gaps ...] [--workers 2] [--baseline [--baseline-gaps ...]]

Scenario nominal, the simulated plant (:class:`fts_sim.plant.FtsPlant`) under the node's
:class:`~fts_control.core.safety.SafeController` (guard, watchdog, output stage; the
watchdog timeout raised to 1 s so that every gap stays below it, and the following-error
and saturation alarms off: this map measures the loop, not the alarms).  K = 5 learning
iterations, then 1000 samples into iteration 6 a gap starts at one of 64 phases of one
period of the 20 um sine (250 samples).  Gap of G samples: the controller gets no sample,
the DAC holds the last output (what the node does for lost samples, and for rejected ones).
Then the rest of that iteration and N (``--after``, 4) whole ones.  Lock-in: e_rms of the
last iteration > 1 um, or more than 20 % of its samples limited.  Recovered: e_rms of the
2nd whole iteration after the gap <= 2x e_rms of iteration K.

With the fix (the default, ``reentry.blend_time`` 3 ms, ``ilc.max_authority`` 5 V) and,
with ``--baseline``, the same map without it (``reentry.blend_time`` 0, ``ilc.max_authority``
0) on ``--baseline-gaps``, in the same run.  Last line: JSON with ``lock_ins`` per law and total.
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import time
from multiprocessing import Pool
from typing import Any

from fts_control.core import params as P
from fts_control.core.safety import SafeController

GAPS = [10, 20, 40, 60, 70, 80, 100, 110, 120, 150, 200, 300]
LAWS = ["pid", "smc", "asmc", "ilc_asmc"]
K, OFF, N_PHASES, PERIOD = 5, 1000, 64, 250


class Rig:
    """Plant + SafeController stepped sample by sample; ``step(gap=True)``: no sample reaches the controller."""

    def __init__(self, p: dict[str, Any]) -> None:
        from fts_sim.plant import FtsPlant
        self.p = p
        self.plant = FtsPlant(p)
        self.safe = SafeController.from_params(p)
        self.ctrl = self.safe.controller
        self.ts = p["sample_time"]
        self.ts_ns = int(round(self.ts * 1e9))
        self.u = 0.0
        self.rev0 = self.plant.spindle.revolution

    def step(self, gap: bool = False) -> tuple[float, bool, bool]:
        """One sample: (true error, limited, new revolution)."""
        pl = self.plant
        sp = pl.spindle
        theta = sp.theta
        y_true = pl.x[pl.out_index]
        y = pl.measure()
        lim = False
        if not gap:
            k = pl.k + 1
            self.u = self.safe.step(y, theta, sp.omega, k * self.ts_ns, k * self.ts)
            lim = bool(self.ctrl.limited)
        yd = self.ctrl.path.eval(theta)[0]
        pl.apply(self.u)
        new = sp.revolution != self.rev0
        if new:
            self.rev0 = sp.revolution
        return y_true - yd, lim, new


def run_iterations(rig: Rig, n: int) -> list[tuple[float, float, float]]:
    """n revolutions: (e_rms, e_max, fraction of samples limited) each."""
    out = []
    s2 = em = 0.0
    nl = c = 0
    while len(out) < n:
        e, lim, new = rig.step()
        s2 += e * e
        c += 1
        nl += lim
        em = max(em, abs(e))
        if new:
            out.append((math.sqrt(s2 / c), em, nl / c))
            s2 = em = 0.0
            nl = c = 0
    return out


def params_for(law: str, fix: bool) -> dict[str, Any]:
    over = {"law": law, "safety.watchdog_timeout": 1.0, "safety.stamp_window": 1.0,
            "safety.following_error_max": 0.0, "safety.saturation_fraction": 0.0}
    if not fix:
        over.update({"reentry.blend_time": 0.0, "ilc.max_authority": 0.0})
    return P.load("nominal", overrides=over)


def snapshots(law: str, fix: bool) -> tuple[float, list[Rig]]:
    r = Rig(params_for(law, fix))
    pre = run_iterations(r, K)
    for _ in range(OFF):
        r.step()
    out = []
    for i in range(N_PHASES):
        out.append(copy.deepcopy(r))
        for _ in range(round((i + 1) * PERIOD / N_PHASES) - round(i * PERIOD / N_PHASES)):
            r.step()
    return pre[-1][0], out


def trial(args: tuple) -> dict[str, Any]:
    fix, law, i, G, snap, pre_rms, after = args
    s = copy.deepcopy(snap)
    for _ in range(G):
        s.step(gap=True)
    res = run_iterations(s, 1 + after)
    last = res[-1]
    return dict(fix=fix, law=law, phase=i, gap=G, lock=last[0] > 1e-6 or last[2] > 0.2,
                e_rms_nm=[round(x[0] * 1e9, 3) for x in res], pre_rms_nm=pre_rms * 1e9,
                recovered=res[2][0] <= 2 * pre_rms if len(res) > 2 else None,
                faults=s.safe.faults)


def summarise(rows: list[dict], laws: list[str], gaps: list[int]) -> dict[str, Any]:
    counts = {law: {G: 0 for G in gaps} for law in laws}
    unrec = {law: 0 for law in laws}
    worst = {law: 0.0 for law in laws}
    for r in rows:
        counts[r["law"]][r["gap"]] += r["lock"]
        if r["recovered"] is False:
            unrec[r["law"]] += 1
        if len(r["e_rms_nm"]) > 2:
            worst[r["law"]] = max(worst[r["law"]], r["e_rms_nm"][2] / r["pre_rms_nm"])
    lock = {law: sum(counts[law].values()) for law in laws}
    lock["total"] = sum(lock.values())
    return dict(lock_ins=lock, by_gap=counts, not_recovered=unrec,
                worst_ratio={k: round(v, 3) for k, v in worst.items()}, trials=len(rows))


def table(title: str, summ: dict, laws: list[str], gaps: list[int]) -> None:
    print(title)
    print(f"{'G':>5} " + " ".join(f"{law:>9}" for law in laws))
    for G in gaps:
        print(f"{G:>5} " + " ".join(f"{summ['by_gap'][law][G]:>9}" for law in laws))
    print("lock-ins:", summ["lock_ins"], " not recovered (2nd iteration after > 2x before):", summ["not_recovered"])
    print("worst e_rms(2nd after)/e_rms(before):", summ["worst_ratio"], flush=True)


ALARM_CASES = [("nominal", "tuned"), ("load_1n", "tuned"), ("multi_freq", "tuned"), ("async_disturbance", "tuned"),
               ("nominal", "paper")]


def alarm_case(args: tuple) -> dict[str, Any]:
    """One scenario run through the SafeController with the table's alarms on: margins and trips."""
    scn, prof, law, iters = args
    p = P.load(scn, prof, overrides={"law": law})
    r = Rig(p)
    res = run_iterations(r, iters)
    st = r.safe.status()
    return dict(scenario=scn, profile=prof, law=law, faults=st["faults"], fault_reason=st["fault_reason"],
                max_following_error_um=round(st["max_following_error"] * 1e6, 3), limited=st["limited"],
                e_rms_last_nm=round(res[-1][0] * 1e9, 3))


def alarm_check(workers: int, iters: int = 10) -> dict[str, Any]:
    """Every scenario (and the paper profile), all four laws, ``iters`` iterations: no alarm may trip."""
    tasks = [(scn, prof, law, iters) for scn, prof in ALARM_CASES for law in LAWS]
    if workers > 1:
        with Pool(workers) as pool:
            rows = pool.map(alarm_case, tasks)
    else:
        rows = [alarm_case(t) for t in tasks]
    for r in rows:
        print(f"  {r['scenario']:>17} {r['profile']:>5} {r['law']:>8}: faults {r['faults']} "
              f"max|e| {r['max_following_error_um']:.3f} um  limited {r['limited']}  e_rms {r['e_rms_last_nm']} nm "
              f"{r['fault_reason']}", flush=True)
    worst = max(rows, key=lambda r: r["max_following_error_um"])
    return dict(cases=len(rows), faults=sum(r["faults"] for r in rows), limited=sum(r["limited"] for r in rows),
                worst_following_error_um=worst["max_following_error_um"],
                worst_case=f"{worst['scenario']}/{worst['profile']}/{worst['law']}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fts_control.bench_reentry", description=__doc__.split("\n")[0])
    ap.add_argument("--laws", nargs="*", default=LAWS, choices=LAWS)
    ap.add_argument("--gaps", nargs="*", type=int, default=GAPS)
    ap.add_argument("--phases", type=int, default=N_PHASES, help="start phases used of the 64 (the first n)")
    ap.add_argument("--after", type=int, default=4, help="whole iterations after the gap's (>= 2)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline", action="store_true", help="also the map without the fix")
    ap.add_argument("--baseline-gaps", nargs="*", type=int, default=[60, 100, 110])
    ap.add_argument("--alarms", action="store_true", help="only the normal-run alarm check (no alarm may trip)")
    a = ap.parse_args(argv)
    if a.alarms:
        res = alarm_check(a.workers)
        print(json.dumps({"alarms": res}))
        return 0 if res["faults"] == 0 else 1
    t0 = time.time()
    tasks = []
    runs = [(True, a.gaps)] + ([(False, a.baseline_gaps)] if a.baseline else [])
    for fix, gaps in runs:
        for law in a.laws:
            pre, snaps = snapshots(law, fix)
            tasks += [(fix, law, i, G, snaps[i], pre, max(2, a.after)) for G in gaps for i in range(a.phases)]
    if a.workers > 1:
        with Pool(a.workers) as pool:
            rows = pool.map(trial, tasks, chunksize=4)
    else:
        rows = [trial(t) for t in tasks]
    out: dict[str, Any] = {}
    for fix, gaps in runs:
        summ = summarise([r for r in rows if r["fix"] is fix], a.laws, gaps)
        table("with bumpless re-entry" if fix else "baseline (reentry.blend_time 0, ilc.max_authority 0)",
              summ, a.laws, gaps)
        out["fix" if fix else "baseline"] = summ
    print(f"({len(rows)} trials, {time.time() - t0:.0f} s)")
    res = {"lock_ins": out["fix"]["lock_ins"], "not_recovered": out["fix"]["not_recovered"],
           "trials": out["fix"]["trials"], "phases": a.phases, "gaps": a.gaps}
    if a.baseline:
        res["baseline"] = {"lock_ins": out["baseline"]["lock_ins"], "gaps": a.baseline_gaps,
                           "not_recovered": out["baseline"]["not_recovered"]}
    print(json.dumps(res))
    return 0 if out["fix"]["lock_ins"]["total"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
