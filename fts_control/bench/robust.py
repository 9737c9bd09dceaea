"""Robustness benchmark (issue 13): every law with the defaults on a grid of plant variants (offline, no ROS).

    python -m fts_control.bench_robust [--quick] [--workers 2] [--laws ...] [--points NAME ...]
                                       [--params-file FILE ...] [--set NAME=VALUE ...]

The nominal scenario (hysteresis, cutting force, model error, the 4 kHz mode) with one
property of the rig changed at a time, then combinations of the worst:

* the unmodelled mode: 2, 3, 4, 6, 8 kHz x zeta 0.01, 0.02, 0.05, 0.1 (6 and 8 kHz lie above
  the 5 kHz Nyquist frequency: the plant is discretised exactly and the mode aliases);
* the plant's a1, a2, b each +-20 % from the controller's model (the others at nominal);
* hysteresis x0 (off) and x2 (Bouc-Wen alpha doubled: loop width about x2);
* encoder noise 0.5 and 2 nm rms; computation delay 0 and 2 samples (the controller keeps its
  default, one sample: the defaults are tested, not a retuned controller);
* the 1 N load of §5.3.4; +-5 % spindle speed ripple;
* combinations of the worst single variations;
* reported apart: the non-synchronous disturbance, which ILC cannot learn.

Every law 10 iterations, ILC-ASMC 50.  A run is **unstable** when the output sits on the
clamp for more than ``CLAMP_LIMIT`` samples, e_rms exceeds 1 um at its last iteration, or
(ILC-ASMC) e_rms grows by more than 20 % from iteration 10 to 50.  The baseline of every
row is the nominal point of the same run.  ``iterations_to_2x_final``: the first iteration
of nominal ILC-ASMC within 2x of its e_rms at iteration 50.  The last line is one JSON
object (``unstable``, ``worst_ilc_asmc_e_rms_nm_it10``, ``nominal_ilc_asmc_e_rms_nm_it10``,
``iterations_to_2x_final``, ...).  ``--quick``: four points, ILC-ASMC 12 iterations
(for a test).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from multiprocessing import Pool
from typing import Any

from ..core import params as P

LAWS = ("pid", "smc", "asmc", "ilc_asmc")
CLAMP_LIMIT = 50            # samples on the clamp in a run before it counts as unstable
RMS_LIMIT = 1e-6            # m
GROWTH_LIMIT = 1.2          # ILC-ASMC: e_rms at 50 over e_rms at 10
ITERATIONS = 10
ILC_ITERATIONS = 50

HYST_ALPHA = 0.27           # the table's default Bouc-Wen alpha (the x1 loop)


def grid() -> list[tuple[str, dict[str, Any]]]:
    """(name, parameter overrides on the nominal scenario) for every point, nominal first."""
    pts: list[tuple[str, dict[str, Any]]] = [("nominal", {})]
    for f in (2000.0, 3000.0, 4000.0, 6000.0, 8000.0):
        for z in (0.01, 0.02, 0.05, 0.1):
            if f == 4000.0 and z == 0.05:
                continue                      # the nominal point
            pts.append((f"mode {f / 1e3:g}k z{z:g}", {"hf_mode.freq_hz": f, "hf_mode.zeta": z}))
    for k in ("a1", "a2", "b"):
        for s in (-0.2, 0.2):
            pts.append((f"{k} {s * 100:+.0f}%", {f"plant.mismatch_{k}": s}))
    pts.append(("hysteresis x0", {"hysteresis.enabled": False}))
    pts.append(("hysteresis x2", {"hysteresis.alpha": 2 * HYST_ALPHA}))
    pts.append(("noise 0.5 nm", {"sensor.noise_rms": 0.5e-9}))
    pts.append(("noise 2 nm", {"sensor.noise_rms": 2e-9}))
    pts.append(("delay 0", {"plant.delay_samples": 0}))
    pts.append(("delay 2", {"plant.delay_samples": 2}))
    pts.append(("load 1 N", {"load.force": 1.0}))
    pts.append(("ripple 5%", {"spindle.ripple": 0.05, "spindle.ripple_hz": 0.7}))
    worst_mode = {"hf_mode.freq_hz": 3000.0, "hf_mode.zeta": 0.01}
    pts.append(("combo mode3k z.01+hyst2+noise2", {**worst_mode, "hysteresis.alpha": 2 * HYST_ALPHA,
                                                    "sensor.noise_rms": 2e-9}))
    pts.append(("combo mode2k z.01+b-20%+delay2", {"hf_mode.freq_hz": 2000.0, "hf_mode.zeta": 0.01,
                                                    "plant.mismatch_b": -0.2, "plant.delay_samples": 2}))
    pts.append(("combo b+20%+a2-20%+mode3k z.01", {**worst_mode, "plant.mismatch_b": 0.2,
                                                    "plant.mismatch_a2": -0.2}))
    pts.append(("combo hyst2+noise2+load+ripple", {"hysteresis.alpha": 2 * HYST_ALPHA, "sensor.noise_rms": 2e-9,
                                                    "load.force": 1.0, "spindle.ripple": 0.05,
                                                    "spindle.ripple_hz": 0.7}))
    pts.append(("combo delay0+mode8k z.01+b+20%", {"plant.delay_samples": 0, "hf_mode.freq_hz": 8000.0,
                                                    "hf_mode.zeta": 0.01, "plant.mismatch_b": 0.2}))
    return pts


QUICK = ("nominal", "mode 3k z0.02", "b +20%", "delay 0")
ASYNC = ("async (non-synchronous)", {"async.enabled": True, "async.freq_hz": 37.7, "async.amplitude": 0.1,
                                     "async.noise": 0.02})


def _nice() -> None:
    """Niceness at least 10 (not 10 more: the parent may already run under nice)."""
    try:
        os.nice(max(0, 10 - os.nice(0)))
    except OSError:
        pass


def identify_point(task: tuple[str, dict[str, Any], tuple[str, ...]]) -> tuple[str, dict[str, Any], float]:
    """``--commission``: identify the rig of one grid point (tools/identify.py) -> the parameter file's values."""
    from ..tools.identify import commission_offline  # noqa: WPS433 - in the worker
    name, over, files = task
    t0 = time.perf_counter()
    values, _, _ = commission_offline(P.load("nominal", files=files, overrides=over))
    return name, values, time.perf_counter() - t0


def run_one(task: tuple[str, dict[str, Any], str, int, tuple[str, ...], dict[str, Any]]) -> dict[str, Any]:
    """One law on one grid point: per-iteration e_rms / e_max (nm), samples on the clamp, seconds."""
    from ..core.closed_loop import ClosedLoop  # noqa: WPS433 - in the worker
    name, over, law, iters, files, extra = task[:6]
    ident = task[6] if len(task) > 6 else {}
    t0 = time.perf_counter()
    p = P.load("nominal", files=files, overrides={**over, **ident, **extra, "law": law})
    loop = ClosedLoop(p)
    rms, mx = [], []
    for r in loop.run(iters):
        rms.append(r.true.e_rms * 1e9)
        mx.append(r.true.e_max * 1e9)
        if not math.isfinite(r.true.e_rms) or r.true.e_rms > 1e-3:
            break                               # diverged: no need to go on
    ctrl = loop.controller
    return {"point": name, "law": law, "rms": rms, "max": mx, "clamped": ctrl.output.clamped,
            "eta_hat": getattr(ctrl.law, "eta_hat", None), "seconds": time.perf_counter() - t0}


def verdict(r: dict[str, Any]) -> list[str]:
    """Why a run counts as unstable (empty: stable)."""
    why = []
    rms = r["rms"]
    if r["clamped"] > CLAMP_LIMIT:
        why.append(f"clamp {r['clamped']}")
    if not rms or not math.isfinite(rms[-1]) or rms[-1] > RMS_LIMIT * 1e9:
        why.append("rms > 1 um")
    if len(rms) >= ILC_ITERATIONS and rms[-1] > GROWTH_LIMIT * rms[ITERATIONS - 1]:
        why.append(f"grows x{rms[-1] / rms[ITERATIONS - 1]:.2f}")
    return why


def it_to_2x(rms: list[float]) -> int:
    final = rms[-1]
    return next(i + 1 for i, v in enumerate(rms) if v <= 2.0 * final)


def main(argv: list[str] | None = None) -> int:
    from ..tools.experiment import parse_sets  # noqa: WPS433 - the same --set syntax
    ap = argparse.ArgumentParser(prog="python -m fts_control.bench_robust", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    # argparse %-formats every help string: a literal '%' (the point names "b +20%") must be '%%'
    ap.add_argument("--quick", action="store_true",
                    help=f"only {', '.join(QUICK)}; ILC-ASMC 12 iterations".replace("%", "%%"))
    ap.add_argument("--workers", type=int, default=2, help="processes (at most 2 on this machine; niced)")
    ap.add_argument("--laws", nargs="+", default=list(LAWS), choices=LAWS)
    ap.add_argument("--points", nargs="+", help="only these grid points (names as printed)")
    ap.add_argument("--params-file", action="append", default=[], help="parameter file(s) for every run")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override for every run")
    ap.add_argument("--no-async", action="store_true", help="skip the non-synchronous disturbance row")
    ap.add_argument("--ilc-iterations", type=int, default=0, help=f"ILC-ASMC iterations (default {ILC_ITERATIONS})")
    ap.add_argument("--commission", action="store_true",
                    help="identify every grid point first (python -m fts_control.identify's procedure) and run the "
                         "laws on the values it writes (model, delay, resonances: core/commissioning.py derives "
                         "delay compensation, preview, notches, gain bound, learning filter)")
    a = ap.parse_args(argv)
    extra = parse_sets(a.set, ap)
    pts = grid()
    if a.quick:
        pts = [pt for pt in pts if pt[0] in QUICK]
    if a.points:
        pts = [pt for pt in pts if pt[0] in a.points or pt[0] == "nominal"]
    ilc_iters = a.ilc_iterations or (12 if a.quick else ILC_ITERATIONS)
    files = tuple(a.params_file)
    tasks = [(name, over, law, ilc_iters if law == "ilc_asmc" else ITERATIONS, files, extra)
             for name, over in pts for law in a.laws]
    if not a.no_async and not a.quick:
        tasks += [(ASYNC[0], ASYNC[1], law, ITERATIONS, files, extra) for law in ("asmc", "ilc_asmc")
                  if law in a.laws]
    t0 = time.perf_counter()
    workers = max(1, min(2, a.workers))
    pool = Pool(workers, initializer=_nice) if workers > 1 else None
    if pool is None:
        _nice()
    mapper = pool.map if pool is not None else (lambda fn, xs, chunksize=1: list(map(fn, xs)))
    idents: dict[str, dict[str, Any]] = {}
    if a.commission:
        for name, values, secs_i in mapper(identify_point, [(n, o, files) for n, o in pts], chunksize=1):
            idents[name] = values
            print(f"# identified {name:<34} delay {values['ident.delay_samples']:.2f}, resonances "
                  + ", ".join(f"{f:.0f} Hz z{z:.3f}" for f, z in zip(values["ident.resonance_hz"],
                                                                   values["ident.resonance_zeta"]) if f > 0)
                  + f" ({secs_i:.1f} s)", flush=True)
        tasks = [t + (idents.get(t[0], idents.get("nominal", {})),) for t in tasks]
    results = []
    it = pool.imap_unordered(run_one, tasks) if pool is not None else map(run_one, tasks)
    for r in it:                     # as they come: a long grid shows its progress
        results.append(r)
        print(f"# {r['point']:<34} {r['law']:<9} it10 {r['rms'][min(ITERATIONS, len(r['rms'])) - 1]:9.2f} nm"
              f"{'  UNSTABLE: ' + ', '.join(verdict(r)) if verdict(r) else ''} ({r['seconds']:.0f} s)", flush=True)
    if pool is not None:
        pool.close()
        pool.join()
    secs = time.perf_counter() - t0
    by = {(r["point"], r["law"]): r for r in results}

    print(f"# {'commissioned from identification' if a.commission else 'defaults, no identification'}; "
          f"robustness grid: {len(pts)} points x {len(a.laws)} laws, e_rms at iteration {ITERATIONS} (nm); "
          f"ILC-ASMC also e_max and e_rms at {ilc_iters}; '!' = unstable; {secs:.0f} s, {workers} workers")
    head = f"{'point':<34}" + "".join(f"{law:>10}" for law in a.laws)
    if "ilc_asmc" in a.laws:
        head += f"{'ilc max':>9}{'ilc @' + str(ilc_iters):>9}{'rank':>6}"
    print(head)
    unstable: list[str] = []
    rank_broken: list[str] = []
    rows = [name for name, _ in pts] + ([ASYNC[0]] if not a.no_async and not a.quick else [])
    for name in rows:
        line = f"{name:<34}"
        stable_all = True
        vals = {}
        for law in a.laws:
            r = by.get((name, law))
            if r is None:
                line += f"{'':>10}"
                continue
            why = verdict(r)
            v = r["rms"][min(ITERATIONS, len(r["rms"])) - 1]
            vals[law] = v
            if why:
                stable_all = False
                if name != ASYNC[0]:
                    unstable.append(f"{name} / {law}: {', '.join(why)}")
            line += f"{v:>9.2f}{'!' if why else ' '}"
        r = by.get((name, "ilc_asmc"))
        if r is not None:
            line += f"{r['max'][min(ITERATIONS, len(r['max'])) - 1]:>9.1f}{r['rms'][-1]:>9.2f}"
            if name != ASYNC[0] and len(vals) == len(LAWS):
                ok = vals["ilc_asmc"] < vals["asmc"] < vals["smc"] < vals["pid"]
                line += f"{('ok' if ok else 'NO') if stable_all else '-':>6}"
                if stable_all and not ok:
                    rank_broken.append(name)
        print(line)

    def it10(name: str, law: str) -> float:
        r = by[(name, law)]
        return r["rms"][min(ITERATIONS, len(r["rms"])) - 1]

    out: dict[str, Any] = {"unstable": len(unstable), "commissioned": a.commission, "points": len(pts),
                           "laws": list(a.laws),
                           "seconds": round(secs, 1)}
    print(f"\nunstable runs: {len(unstable)}" + "".join(f"\n  {u}" for u in unstable))
    for law in a.laws:
        cands = [(it10(n, law), n) for n, _ in pts if verdict(by[(n, law)]) == []] or [(math.nan, "-")]
        worst = max(cands)
        out[f"worst_{law}_e_rms_nm_it10"] = round(worst[0], 3)
        out[f"worst_{law}_point"] = worst[1]
        out[f"nominal_{law}_e_rms_nm_it10"] = round(it10("nominal", law), 3)
        print(f"worst stable {law:<9} {worst[0]:9.2f} nm at {worst[1]}   (nominal {it10('nominal', law):.2f})")
    if "ilc_asmc" in a.laws:
        nom = by[("nominal", "ilc_asmc")]
        out["nominal_ilc_asmc_e_max_nm_it10"] = round(nom["max"][ITERATIONS - 1], 3)
        out[f"nominal_ilc_asmc_e_rms_nm_it{ilc_iters}"] = round(nom["rms"][-1], 3)
        out["iterations_to_2x_final"] = it_to_2x(nom["rms"])
        worst_it = max(((it_to_2x(by[(n, "ilc_asmc")]["rms"]), n) for n, _ in pts
                        if not verdict(by[(n, "ilc_asmc")])), default=(0, "-"))
        out["worst_iterations_to_2x_final"], out["worst_iterations_to_2x_point"] = worst_it
        print("nominal ILC-ASMC e_rms: " + "  ".join(f"{i + 1}:{v:.2f}" for i, v in enumerate(nom["rms"][:10]))
              + f"  ... {ilc_iters}:{nom['rms'][-1]:.2f}; within 2x of final at iteration "
              f"{out['iterations_to_2x_final']} (worst over the grid {worst_it[0]}, {worst_it[1]})")
        r = by.get((ASYNC[0], "ilc_asmc"))
        if r is not None:
            out["async_ilc_asmc_e_rms_nm_it10"] = round(r["rms"][ITERATIONS - 1], 3)
            ra = by.get((ASYNC[0], "asmc"))           # absent with --laws ilc_asmc
            if ra is not None:
                out["async_asmc_e_rms_nm_it10"] = round(ra["rms"][ITERATIONS - 1], 3)
            asmc = f"ASMC {out['async_asmc_e_rms_nm_it10']:.2f}, " if ra is not None else ""
            print(f"non-synchronous disturbance (apart: ILC cannot learn it): {asmc}"
                  f"ILC-ASMC {out['async_ilc_asmc_e_rms_nm_it10']:.2f} nm")
    out["ranking_broken"] = rank_broken
    print(f"ranking ILC-ASMC < ASMC < SMC < PID broken at: {', '.join(rank_broken) or 'none'} "
          "(points where every law is stable)")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
