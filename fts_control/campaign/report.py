"""The fault campaign's report: every fault of the list injected into a running cell over real DDS.

    python -m fts_control.fault_report [--quick] [--details FILE] [--domain N]

Runs :func:`fts_control.campaign.run.run_campaign` (simulator, controller and supervisor as
processes on a private ROS domain, this host only; a fault-injecting relay and a
monitor in this process) and prints one line per fault (name, injected, survived,
bad inputs tried, what was kept or what failed), then the totals.  The last line is
one JSON object: faults_injected, faults_survived, bad_inputs, out_of_range_outputs,
iterations_lost, silent_runaways (plus slew_violations, not_survived, seconds).

silent_runaways counts the iterations whose measured or true e_rms exceeded 1 um while the
controller's /diagnostics reported no fault and the output on (a measurement of the controller,
not a verdict of a fault; iterations in which the relay itself opened the loop are the
injection's error and not counted).  Each case of issue 9 (an open-loop gap near a peak, live
``u_max`` and ``smc.k_n``, deactivate / activate, ``reset_fault`` while the spindle stands) is
also judged by the tracking after it.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from .harness import DISCOVERY_VARIABLES
from .processes import isolated_env
from .run import run_campaign


def _reexec_isolated(env: dict, argv: list[str]) -> None:
    """Start this report again in ``env`` (a private domain, this host only), unless already in it.

    rcl takes the discovery range from the process environment only, so the campaign's own node
    is isolated by running the process in the isolated environment, not by changing os.environ.
    """
    if all(os.environ.get(k, "") == env.get(k, "") for k in DISCOVERY_VARIABLES + ("ROS_DOMAIN_ID",)):
        return
    sys.stdout.flush()
    os.execve(sys.executable, [sys.executable, "-m", "fts_control.campaign.report", *argv], env)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m fts_control.fault_report", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="a subset: managed start, killed controller, spindle stop, bad input (about 1 min)")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID to use (default: a private one)")
    ap.add_argument("--details", metavar="FILE", help="write every result record (checks, kept values) as JSON")
    ap.add_argument("--controller-module", default="fts_control.ros.controller_node", help=argparse.SUPPRESS)
    ap.add_argument("--supervisor-module", default="fts_control.ros.supervisor_node", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    env = isolated_env(a.domain)
    if a.domain is None:
        argv += ["--domain", env["ROS_DOMAIN_ID"]]       # the re-started report keeps the domain chosen here
    _reexec_isolated(env, argv)
    c = run_campaign(quick=a.quick, log=lambda line: print(line, flush=True), env=env,
                     controller_module=a.controller_module, supervisor_module=a.supervisor_module)
    t = c.totals()
    print()
    print(f"faults injected        {t['faults_injected']}")
    print(f"faults survived        {t['faults_survived']}")
    print(f"bad inputs tried       {t['bad_inputs']}")
    print(f"out-of-range outputs   {t['out_of_range_outputs']}")
    print(f"slew-limit violations  {t['slew_violations']}")
    print(f"learning lost on restart (iterations)  {t['iterations_lost']}")
    print(f"silent runaways        {t['silent_runaways']}  (iterations with e_rms > {c.runaway_limit_nm:g} nm "
          "while the controller reported no fault)")
    for it in c.runaways[:10]:
        print(f"  cell {it['cell']} iteration {it['iteration']}: e_rms {it['e_rms_nm']} nm, "
              f"true {it['e_rms_true_nm']} nm")
    if t["not_survived"]:
        print("not survived: " + "; ".join(t["not_survived"]))
    print(f"campaign time          {t['seconds']} s")
    if a.details:
        with open(a.details, "w") as f:
            json.dump({"results": [r.as_dict() for r in c.results], "silent_runaways": c.runaways}, f, indent=1,
                      default=str)
    print(json.dumps(t, default=str), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
