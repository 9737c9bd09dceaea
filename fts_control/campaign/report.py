"""The fault campaign's report: every fault of the list injected into a running cell over real DDS.

    python -m fts_control.campaign.report [--quick] [--details FILE] [--domain N]

Runs :func:`fts_control.campaign.faults.run_campaign` (simulator, controller and supervisor as
processes on a private ROS domain, this host only; a fault-injecting relay and a
monitor in this process) and prints one line per fault (name, injected, survived,
bad inputs tried, what was kept or what failed), then the totals.  The last line is
one JSON object: faults_injected, faults_survived, bad_inputs, out_of_range_outputs,
iterations_lost (plus slew_violations, not_survived, seconds).
"""
from __future__ import annotations

import argparse
import json
import sys

from . import faults


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fts_control.campaign.report", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="a subset: managed start, killed controller, spindle stop, bad input (about 1 min)")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID to use (default: a private one)")
    ap.add_argument("--details", metavar="FILE", help="write every result record (checks, kept values) as JSON")
    ap.add_argument("--controller-module", default="fts_control.ros.controller_node", help=argparse.SUPPRESS)
    ap.add_argument("--supervisor-module", default="fts_control.ros.supervisor_node", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    env = faults.isolated_env(a.domain)
    c = faults.run_campaign(quick=a.quick, log=lambda line: print(line, flush=True), env=env,
                            controller_module=a.controller_module, supervisor_module=a.supervisor_module)
    t = c.totals()
    print()
    print(f"faults injected        {t['faults_injected']}")
    print(f"faults survived        {t['faults_survived']}")
    print(f"bad inputs tried       {t['bad_inputs']}")
    print(f"out-of-range outputs   {t['out_of_range_outputs']}")
    print(f"slew-limit violations  {t['slew_violations']}")
    print(f"learning lost on restart (iterations)  {t['iterations_lost']}")
    if t["not_survived"]:
        print("not survived: " + "; ".join(t["not_survived"]))
        known = sorted({k for r in c.results for k in r.failed if k in faults.KNOWN_ISSUES})
        for k in known:
            print(f"  defect: {faults.KNOWN_ISSUES[k]}")
    print(f"campaign time          {t['seconds']} s")
    if a.details:
        with open(a.details, "w") as f:
            json.dump([r.as_dict() for r in c.results], f, indent=1, default=str)
    print(json.dumps(t, default=str), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
