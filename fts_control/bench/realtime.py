"""Benchmark of the real-time loop (issue 12): the composed cell free-running, beside the lockstep cell.

    python -m fts_control.bench_realtime [--iterations 10] [--rate-factor 1.0] [--hog] [--separate 0.05,0.1,0.2]

One run measures, one after the other, each in a fresh worker process of this module on its own
``ROS_DOMAIN_ID`` (``--domain``, default the environment's, then +1, +2 ...) with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``:

``lockstep``      the composed cell, lockstep (the baseline: equal to the offline experiment);
``bare``          the host's own baseline, just before each free-running run: a bare Python loop paced
                  as the real-time loop is (same CPU, SCHED_FIFO, collector off, sleep then spin to each
                  100 us deadline) doing ``BARE_WORK_US`` of busy work a sample for 50 000 samples: its
                  missed deadlines and latency say what the host allowed at that time (the issue's figure
                  on a quiet host: 55 us of work, 0.32 % missed; 25 us, 0.05 %);
``free_running``  the composed cell free-running at ``--rate-factor`` in the real-time loop
                  (:mod:`fts_control.ros.realtime`), ILC-ASMC, ``--iterations``;
``hog``           (``--hog``) the same with a CPU hog (``while True: pass``) pinned to the other core
                  (the hot thread pinned to CPU 0 in both free-running runs then);
``separate``      (``--separate R1,R2,...``) the three nodes as processes, free-running, 2 iterations at
                  each rate factor: late + missing fraction from the simulator's last log line; the highest
                  rate with <= 0.1 % is printed.

Printed: late / missing fraction (the drive's count at the DAC), the controller's own latency
percentiles (sample latch -> command at the drive), the iterations it did not learn from, e_rms
(true) per iteration and at the last one, free-running and lockstep; the machine's load
(``/proc/loadavg``) before each run.  Targets are printed, never asserted (see README "Real time").
The last line is one JSON object: ``late_fraction``, ``missing_fraction``, ``p99_latency_us``,
``max_latency_us``, ``e_rms_nm_it10``, ``lockstep_e_rms_nm_it10`` (+ ``hog_*``, ``separate``, loads).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LATE_TARGET = 0.001          # late + missing, quiet machine
HOG_TARGET = 0.01            # late + missing, with a CPU hog
P99_TARGET_US = 60.0
#: the highest ROS_DOMAIN_ID Fast DDS accepts with the default port mapping
MAX_DOMAIN_ID = 232
E_RMS_RATIO_TARGET = 1.5


def load() -> str:
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])
    except OSError:
        return "?"


def _env(domain: int) -> dict:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


BARE_WORK_US = 40.0          # about the composed cell's per-sample service (p50 38-40 us here)
BARE_SAMPLES = 50000


def bare_loop(cpu: int, work_us: float = BARE_WORK_US, n: int = BARE_SAMPLES) -> dict:
    """The host's baseline (see the module): deadlines missed and the latency percentiles (deadline -> work done)."""
    import gc

    from ..core.params import load as load_params
    from ..ros.realtime import SWITCH_INTERVAL, WAKE_SWITCH_INTERVAL, RealtimeConfig, hot_cpu, os_setup, wait_until
    cfg = RealtimeConfig.from_params(load_params("nominal"))
    cpus = {cpu} if cpu >= 0 else hot_cpu(cfg)
    applied = os_setup(cfg, lambda msg: print(msg, file=sys.stderr), cpus=cpus)
    speed = python_speed_ms()
    period, work = 1e-4, work_us * 1e-6
    mono = time.monotonic
    lat = [0.0] * n
    gc.collect()
    gc.disable()
    old = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL)
    try:
        t0 = mono() + 0.01
        for k in range(n):
            deadline = t0 + k * period
            wait_until(deadline, cfg.spin_time, wake_switch=WAKE_SWITCH_INTERVAL)
            end = mono() + work
            while mono() < end:
                pass
            lat[k] = mono() - deadline
    finally:
        sys.setswitchinterval(old)
        gc.enable()
    lat.sort()
    missed = sum(1 for x in lat if x > period)
    return {"work_us": work_us, "samples": n, "missed_fraction": missed / n,
            "p50_latency_us": lat[n // 2] * 1e6, "p99_latency_us": lat[int(n * 0.99)] * 1e6,
            "max_latency_us": lat[-1] * 1e6, "fifo": applied["fifo"], "cpu": applied["cpu"],
            "python_ms": speed}


#: the reference loop of :func:`python_speed_ms`
SPEED_STEPS = 1_000_000


def python_speed_ms(repeat: int = 3) -> float:
    """How fast Python runs on this core now, as the hot thread is set up (pinned, SCHED_FIFO): ms for a fixed loop
    of :data:`SPEED_STEPS` additions, the best of ``repeat``.  The bare loop waits out wall time, so it does not see
    a slower CPU; the cell's per-sample work does.  Measured 2026-12-24 within minutes of each other, pinned to CPU 0:
    35-40 ms, and 67-70 ms at other moments, with or without a hog on CPU 1 (the host's other tenants: a cell
    run then missed 1-15 % of its latches while the bare loop still missed 0.02 %)."""
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        s = 0
        for i in range(SPEED_STEPS):
            s += i
        best = min(best, time.perf_counter() - t)
    return best * 1e3


def run_bare(domain: int, cpu: int = -1, timeout: float = 120.0) -> dict:
    cmd = [sys.executable, "-m", "fts_control.bench.realtime", "--worker", "bare", "--cpu", str(cpu)]
    p = subprocess.run(cmd, env=_env(domain), cwd=str(ROOT), capture_output=True, text=True, timeout=timeout)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        return {"error": f"bare loop gave no report (exit {p.returncode}): {p.stderr.strip()[-300:]}"}
    return json.loads(lines[-1])


def _print_bare(rep: dict, quiet: dict | None = None) -> None:
    if "error" in rep:
        print(f"  host baseline: {rep['error']}")
        return
    print(f"  host baseline (a bare loop, {rep['work_us']:.0f} us of work a sample, same pacing, SCHED_FIFO "
          f"{rep['fifo'] or 'off'}, cpu {rep['cpu']}): deadlines missed {rep['missed_fraction'] * 100:.3f} %, "
          f"latency p50 {rep['p50_latency_us']:.1f} us, p99 {rep['p99_latency_us']:.1f}, "
          f"max {rep['max_latency_us']:.0f} us; Python's speed: {rep['python_ms']:.0f} ms for the reference loop"
          + (f" ({rep['python_ms'] / quiet['python_ms']:.2f}x the quiet run's)" if quiet and quiet.get("python_ms")
             else ""), flush=True)


def worker(mode: str, iterations: int, rate: float, cpu: int) -> int:
    """One composed cell in this process; prints one JSON line (the report) last."""
    from ..ros import cell
    extra = ["-p", f"rate_factor:={rate}"]
    if cpu >= 0:
        extra += ["-p", f"realtime.cpu:={cpu}"]
    args = cell.ros_args("nominal", "tuned", [], "ilc_asmc", iterations, mode, extra)
    report: dict = {}
    rc = cell.run_composed(args, "bench_rt", report=report)
    report["rc"] = rc
    print(json.dumps(report, default=float), flush=True)
    return rc


def run_worker(mode: str, iterations: int, rate: float, domain: int, cpu: int = -1,
               timeout: float = 600.0) -> dict:
    cmd = [sys.executable, "-m", "fts_control.bench.realtime", "--worker", mode, "--iterations", str(iterations),
           "--rate-factor", str(rate), "--cpu", str(cpu)]
    t0 = time.monotonic()
    p = subprocess.run(cmd, env=_env(domain), cwd=str(ROOT), capture_output=True, text=True, timeout=timeout)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        return {"error": f"worker {mode} gave no report (exit {p.returncode}): {p.stderr.strip()[-400:]}"}
    rep = json.loads(lines[-1])
    rep["table"] = [ln for ln in p.stdout.splitlines() if re.match(r"^\s+\d+\s", ln) or ln.startswith("   !")]
    rep["bench_wall_s"] = time.monotonic() - t0
    return rep


def start_hog(cpu: int) -> subprocess.Popen:
    code = (f"import os\ntry:\n os.sched_setaffinity(0, {{{cpu}}})\nexcept OSError:\n pass\n"
            "while True:\n pass\n")
    return subprocess.Popen([sys.executable, "-c", code])


def separate_fraction(rate: float, domain: int, timeout: float = 300.0) -> dict:
    """The separate-process cell free-running at ``rate`` for 2 iterations: the simulator's late/missing count."""
    cmd = [sys.executable, "-m", "fts_control.cell", "--separate", "--mode", "free_running", "--iterations", "2",
           "--rate-factor", str(rate)]
    p = subprocess.run(cmd, env=_env(domain), cwd=str(ROOT), capture_output=True, text=True, timeout=timeout)
    out = p.stdout + p.stderr
    m = re.search(r"done: (\d+) samples, \d+ samples/s, (\d+) missing, (\d+) late", out)
    if not m:
        return {"rate_factor": rate, "error": f"no simulator summary (exit {p.returncode}): {out.strip()[-300:]}"}
    n, miss, late = (int(x) for x in m.groups())
    return {"rate_factor": rate, "samples": n, "missing": miss, "late": late,
            # a late command was missing at its deadline too (the DAC held): each such sample once
            "fraction": max(miss, late) / n if n else math.nan}


def _last_true(rep: dict) -> float:
    rows = rep.get("e_rms_nm") or []
    if not rows:
        return math.nan
    last = rows[-1]
    return float(last[1] if last[1] is not None else last[0])


def _print_run(name: str, rep: dict, lock_rms: float) -> None:
    if "error" in rep:
        print(f"{name}: {rep['error']}")
        return
    n = rep.get("samples", 0)
    print(f"{name}: {n} samples, missing at their latch (the DAC held) {rep['missing_commands']} "
          f"({rep['missing_fraction'] * 100:.3f} %), of them late (taken at a later latch) {rep['late_commands']} "
          f"({rep['late_fraction'] * 100:.3f} %); the controller's own late marks {rep['controller_late']}; "
          f"samples not handed to the controller (behind: the newest instead) {rep.get('skipped_samples', 0)}; "
          f"spin cut {rep.get('spin_cuts', 0)} times (RT throttle {rep.get('rt_throttle')})")
    print(f"  latency latch -> command at the drive: p50 {rep['p50_latency_us']:.1f} us, "
          f"p99 {rep['p99_latency_us']:.1f}, p99.9 {rep['p999_latency_us']:.1f}, max {rep['max_latency_us']:.1f} us; "
          f"per-sample service p50 "
          f"{rep['service_p50_us']:.1f} us, p99 {rep['service_p99_us']:.1f} us")
    print(f"  SCHED_FIFO {rep['fifo'] or 'refused/off'}, cpu {rep['cpu'] or 'any'}, mlockall {rep['mlock']}; "
          f"iterations not learned from (late): {rep['unlearned_late_iterations']}; ILC swap after "
          f"{rep['ilc_swap_samples_max']} samples at most; slow thread's longest job {rep['slow_job_max_ms']:.1f} ms")
    print(f"  behind with a large error (core/behind.py: the gains lowered): {rep.get('behind_episodes', 0)} "
          f"episodes, {rep.get('samples_lowered', 0)} samples")
    if rep.get("controller_faults"):
        print(f"  controller faults: {rep['controller_faults']}, the first: {rep.get('fault_reason', '')}")
    for ln in rep.get("table", []):
        if ln.startswith("   !"):
            print(f"  {ln.strip()}")          # an iteration not learned from, and why
    rms = _last_true(rep)
    per = " ".join(f"{i + 1}:{(r[1] if r[1] is not None else r[0]):.2f}" for i, r in enumerate(rep.get("e_rms_nm", [])))
    print(f"  true e_rms per iteration (nm): {per}")
    print(f"  e_rms at the last iteration {rms:.2f} nm = {rms / lock_rms:.2f} x lockstep {lock_rms:.2f} nm")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_realtime", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--rate-factor", type=float, default=1.0)
    ap.add_argument("--hog", action="store_true", help="also run free-running with a CPU hog on the other core")
    ap.add_argument("--separate", default="", metavar="R1,R2",
                    help="also the separate-process cell, free-running, at these rate factors")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "42") or 42))
    ap.add_argument("--worker", choices=("lockstep", "free_running", "bare"), help=argparse.SUPPRESS)
    ap.add_argument("--cpu", type=int, default=-1, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker == "bare":
        print(json.dumps(bare_loop(a.cpu)), flush=True)
        return 0
    if a.worker:
        return worker(a.worker, a.iterations, a.rate_factor, a.cpu)
    rates = [float(x) for x in a.separate.split(",") if x.strip()]
    last = a.domain + 3 + len(rates) - 1 if rates else a.domain + (2 if a.hog else 1)
    if a.domain < 0 or last > MAX_DOMAIN_ID:
        # each run takes its own domain (a.domain + 0, 1, 2, 3...): one past 232 failed every run with exit 1
        ap.error(f"--domain (or ROS_DOMAIN_ID) {a.domain}: this run needs domains {a.domain}..{last}, "
                 f"valid ones are 0..{MAX_DOMAIN_ID}")
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(f"# bench_realtime {stamp}, {platform.machine()}, {os.cpu_count()} CPUs, "
          f"CPython {platform.python_version()}, ILC-ASMC, nominal, {a.iterations} iterations, "
          f"rate factor {a.rate_factor}", flush=True)
    loads: dict[str, str] = {}
    loads["lockstep"] = load()
    print(f"# lockstep (baseline), load {loads['lockstep']}", flush=True)
    lock = run_worker("lockstep", a.iterations, 1.0, a.domain)
    lock_rms = _last_true(lock)
    print(f"lockstep: true e_rms at iteration {a.iterations}: {lock_rms:.2f} nm "
          f"({lock.get('samples', 0) / max(lock.get('wall_s', 1e-9), 1e-9):.0f} samples/s)", flush=True)
    loads["free_running"] = load()
    print(f"# free-running, real-time loop, load {loads['free_running']}", flush=True)
    cpu = 0 if a.hog else -1
    bare = run_bare(a.domain + 1, cpu=cpu)
    _print_bare(bare)
    free = run_worker("free_running", a.iterations, a.rate_factor, a.domain + 1, cpu=cpu)
    _print_run("free-running", free, lock_rms)
    out = {"late_fraction": free.get("late_fraction"), "missing_fraction": free.get("missing_fraction"),
           "p99_latency_us": free.get("p99_latency_us"), "max_latency_us": free.get("max_latency_us"),
           "e_rms_nm_it10": _last_true(free), "lockstep_e_rms_nm_it10": lock_rms,
           "p50_latency_us": free.get("p50_latency_us"), "p999_latency_us": free.get("p999_latency_us"),
           "unlearned_late_iterations": free.get("unlearned_late_iterations"), "load": loads,
           "controller_faults": free.get("controller_faults"), "behind_episodes": free.get("behind_episodes"),
           "iterations": a.iterations, "rate_factor": a.rate_factor, "date": stamp,
           "host_baseline_missed_fraction": bare.get("missed_fraction"),
           "host_baseline_p99_latency_us": bare.get("p99_latency_us"),
           "host_python_ms": bare.get("python_ms")}
    # composed, a late command is also a missing one at the latch it missed (the DAC held): each such sample once
    bad = max(free.get("late_fraction") or 0.0, free.get("missing_fraction") or 0.0)
    out["late_or_missing_fraction"] = bad
    print(f"targets (quiet machine): late or missing {bad * 100:.3f} % <= {LATE_TARGET * 100:.1f} %: "
          f"{'met' if bad <= LATE_TARGET else 'NOT met'}; p99 {out['p99_latency_us']:.1f} us <= {P99_TARGET_US:.0f}: "
          f"{'met' if (out['p99_latency_us'] or math.inf) <= P99_TARGET_US else 'NOT met'}; e_rms "
          f"{out['e_rms_nm_it10']:.2f} <= {E_RMS_RATIO_TARGET} x {lock_rms:.2f} nm: "
          f"{'met' if out['e_rms_nm_it10'] <= E_RMS_RATIO_TARGET * lock_rms else 'NOT met'} "
          f"(load {loads['free_running']})")
    if a.hog:
        hog = start_hog(1)
        try:
            time.sleep(0.5)
            loads["hog"] = load()
            print(f"# free-running with a CPU hog on CPU 1 (hot thread on CPU 0), load {loads['hog']}", flush=True)
            hbare = run_bare(a.domain + 2, cpu=0)
            _print_bare(hbare, bare)
            hr = run_worker("free_running", a.iterations, a.rate_factor, a.domain + 2, cpu=0)
        finally:
            hog.kill()
            hog.wait()
        _print_run("free-running + hog", hr, lock_rms)
        hbad = max(hr.get("late_fraction") or 0.0, hr.get("missing_fraction") or 0.0)
        out["hog_late_or_missing_fraction"] = hbad
        print(f"target with a hog: late or missing {hbad * 100:.3f} % <= {HOG_TARGET * 100:.0f} %: "
              f"{'met' if hbad <= HOG_TARGET else 'NOT met'}")
        out.update({f"hog_{k}": hr.get(k) for k in ("late_fraction", "missing_fraction", "p99_latency_us",
                                                    "max_latency_us", "unlearned_late_iterations",
                                                    "controller_faults", "behind_episodes")})
        out["hog_e_rms_nm_it10"] = _last_true(hr)
        out["hog_host_baseline_missed_fraction"] = hbare.get("missed_fraction")
        out["hog_host_python_ms"] = hbare.get("python_ms")
    if a.separate:
        sep = []
        for i, r in enumerate(rates):
            loads[f"separate_{r:g}"] = load()
            res = separate_fraction(r, a.domain + 3 + i)
            sep.append(res)
            print(f"separate processes, free-running, rate factor {r:g}: "
                  + (res["error"] if "error" in res else
                     f"{res['missing']} missing at their deadline ({res['late']} of them or others late) of "
                     f"{res['samples']} "
                     f"({res['fraction'] * 100:.3f} %)") + f" (load {loads[f'separate_{r:g}']})", flush=True)
        ok = [s["rate_factor"] for s in sep if "error" not in s and s["fraction"] <= LATE_TARGET]
        best = max(ok) if ok else None
        print(f"separate processes: highest rate factor with late + missing <= 0.1 %: {best}")
        out["separate"] = sep
        out["separate_best_rate"] = best
    print(json.dumps(out, default=float))
    return 0 if "error" not in free and "error" not in lock else 1


if __name__ == "__main__":
    sys.exit(main())
