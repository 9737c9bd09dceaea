"""Process control: the isolated environment, one node process (:class:`Proc`), the cell under test (:class:`Cell`).

A :class:`Cell` is the simulator, the controller (remapped behind the relay: ``-r
encoder:=encoder_in -r spindle:=spindle_in``) and the supervisor, each its own process on a
private ROS domain of this host only, plus the :class:`~fts_control.campaign.harness.Harness` in
this process.  Every process gets its environment explicitly; this module never changes
``os.environ``.  The cell's parameters (``Cell.params``) are the parameter table's
(:func:`fts_control.core.params.load`): the scenario plus exactly the overrides given to
the nodes on their command line, so every limit the campaign checks is the nodes' own.
"""
from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Iterable, Sequence

import yaml

from ..core import params as P
from .harness import Harness

ROOT = Path(__file__).resolve().parents[2]
#: the campaign's safety.watchdog_timeout, s: the default (2 samples) is for a real-time host; a lockstep
#: round trip over DDS on a 2-core host takes longer than that now and then (cell.py's free-running value)
WATCHDOG_TIMEOUT = 0.05
#: the wall-clock watchdog of the campaign's wall time-base cell, s (see run.py)
WALL_WATCHDOG = 0.3
#: the campaign's resend_timeout, s: a restarted controller picks the run up within it (the default, 0.5 s,
#: would make the killed-controller fault slower)
RESEND_TIMEOUT = 0.05
#: the campaign's safety.liveness_timeout (stamp time base: no sample for this long of wall clock latches
#: "stale"), s: the default, 3 s, is for a machine tool's PC; on this shared 2-core host a lockstep cell was
#: measured standing 4.4 s (load 38, other work beside it), a verdict on the host, not on the cell.  The
#: stamp-time cells judge stamps; wall-clock verdicts are cell B's, judged against the measured stalls
#: (Monitor.stalls).  (The liveness check itself is tested by the node tests.)
LIVENESS_TIMEOUT = 20.0
#: the private ROS domains of the campaign (one per cell or test; this host only)
DOMAINS = range(200, 231)

_domains = itertools.count(os.getpid() % len(DOMAINS))


#: the lock files of the domain ids this process holds (:func:`claim_domain`), until :func:`release_domains`
_claimed: list = []


def claim_domain(ids: Sequence[int], start: int = 0) -> int:
    """A ROS domain id of ``ids`` that no other process on this host holds, from ``start`` on; held (a lock
    file under the temp directory, ``flock``: the kernel drops it when the process ends) until
    :func:`release_domains`.  Two test suites or campaigns at once on one machine otherwise took the same
    ids from the same sequence and their cells talked across."""
    import fcntl
    lock_dir = Path(tempfile.gettempdir()) / "fts_ros_domains"
    lock_dir.mkdir(exist_ok=True)
    for i in range(len(ids)):
        d = ids[(start + i) % len(ids)]
        f = open(lock_dir / f"{d}.lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _claimed.append(f)
        return d
    raise RuntimeError(f"no ROS domain id in {ids[0]}-{ids[-1]} is free on this host")


def release_domains() -> None:
    """Give back every domain id this process claimed (a test's, at its end)."""
    while _claimed:
        _claimed.pop().close()


def isolated_env(domain: int | None = None) -> dict:
    """A copy of os.environ for a private ROS domain on this host only (as test/rosutil.py's)."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain if domain is not None else claim_domain(DOMAINS, next(_domains)))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("FTS_CONFIG_DIR", str(ROOT / "config"))
    return env


def scenario_file(name: str = "nominal") -> str:
    return str(P.scenario_path(name))


def ros_overrides(args: Iterable[str]) -> dict[str, Any]:
    """The ``-p name:=value`` pairs of a ROS command line, with their values parsed as ROS does (YAML)."""
    out: dict[str, Any] = {}
    for flag, arg in itertools.pairwise(args):
        if flag in ("-p", "--param") and ":=" in arg:
            name, value = arg.split(":=", 1)
            out[name] = yaml.safe_load(value)
    return out


class Proc:
    """One node process; stdout and stderr go to a log file (read at any time)."""

    def __init__(self, name: str, module: str, args: list[str], env: dict, logdir: Path) -> None:
        self.name, self.module, self.args, self.env = name, module, list(args), env
        self.logdir = logdir
        self.generation = 0
        self.popen: subprocess.Popen | None = None
        self.started: list[subprocess.Popen] = []        # every process this Proc started (all are stopped)
        self.log_path: Path | None = None
        self.logs: list[Path] = []

    def start(self) -> None:
        if self.alive():
            raise RuntimeError(f"{self.name} is still running (pid {self.pid})")
        self.generation += 1
        self.log_path = self.logdir / f"{self.name}.{self.generation}.log"
        self.logs.append(self.log_path)
        with open(self.log_path, "wb") as f:
            self.popen = subprocess.Popen([sys.executable, "-m", self.module] + self.args, env=self.env,
                                          cwd=str(ROOT), stdout=f, stderr=subprocess.STDOUT)
        self.started.append(self.popen)

    @property
    def pid(self) -> int:
        return self.popen.pid if self.popen else -1

    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def returncode(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    def signal(self, sig: int) -> None:
        if self.alive():
            os.kill(self.popen.pid, sig)

    def kill9(self) -> int:
        if self.alive():
            self.popen.send_signal(signal.SIGKILL)
        return self.popen.wait(timeout=10) if self.popen else -1

    def stop(self, timeout: float = 10.0) -> int | None:
        for old in self.started:
            if old is not self.popen and old.poll() is None:
                self._stop_one(old, timeout)
        p = self.popen
        if p is None:
            return None
        return self._stop_one(p, timeout)

    @staticmethod
    def _stop_one(p: subprocess.Popen, timeout: float) -> int | None:
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGCONT)        # a stalled (SIGSTOP) process must run to take SIGINT
                p.send_signal(signal.SIGINT)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        return p.returncode

    def log(self, all_generations: bool = False) -> str:
        paths = self.logs if all_generations else self.logs[-1:]
        out = []
        for pth in paths:
            try:
                out.append(pth.read_text(errors="replace"))
            except OSError:
                pass
        return "\n".join(out)


def start_controller(env: dict, extra: list[str], log: Path) -> subprocess.Popen:
    """A lone controller on the nominal scenario (managed-start faults); its output goes to ``log``."""
    args = ["--ros-args", "--params-file", scenario_file()] + extra
    with open(log, "wb") as f:
        return subprocess.Popen([sys.executable, "-m", "fts_control.ros.controller_node"] + args, env=env,
                                cwd=str(ROOT), stdout=f, stderr=subprocess.STDOUT)


class Cell:
    """Simulator, controller (remapped behind the relay) and supervisor, plus the harness in this process."""

    def __init__(self, env: dict | None = None, namespace: str = "fc", mode: str = "lockstep",
                 persistence_path: str = "", workdir: str | None = None, supervisor: bool = True,
                 controller_args: Iterable[str] = (), sim_args: Iterable[str] = (),
                 controller_module: str = "fts_control.ros.controller_node", scenario: str = "nominal",
                 relay: bool = True, sample_time: float | None = None, time_base: str | None = None,
                 supervisor_module: str = "fts_control.ros.supervisor_node",
                 resend_timeout: float = RESEND_TIMEOUT, watchdog_timeout: float = WATCHDOG_TIMEOUT,
                 liveness_timeout: float = LIVENESS_TIMEOUT) -> None:
        self.env = env if env is not None else isolated_env()
        self.namespace = namespace.strip("/")
        self.mode = mode
        self.persistence_path = persistence_path
        self._tmp = None
        if workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="fts_faults_")
            workdir = self._tmp.name
        self.workdir = Path(workdir)
        self.time_base = time_base or ("wall" if mode == "free_running" else "stamp")
        common: dict[str, Any] = {"law": "ilc_asmc", "iterations": 0, "on_done": "continue", "mode": mode,
                                  "resend_timeout": resend_timeout, "safety.watchdog_timeout": watchdog_timeout}
        if self.time_base == "wall":
            common["safety.time_base"] = "wall"
            if "realtime.deadline" in P.SPEC_BY_NAME:
                # a lockstep cell runs at its transport's pace, not its stamps': a command's lateness against
                # them means nothing (with the largest deadline, 1 s, the 1 s stop made every later command
                # "late" and learning never resumed); this cell is about the watchdog: no marks
                common["realtime.deadline"] = 0.0
        else:
            common["safety.liveness_timeout"] = liveness_timeout
        scenario_p = P.load(scenario)
        if sample_time is not None and sample_time != scenario_p["sample_time"]:
            # a slower cell (free-running on a small host): one revolution = samples_per_iteration samples
            common["sample_time"] = sample_time
            common["samples_per_iteration"] = int(round(60.0 / scenario_p["spindle.rpm"] / sample_time))
        ctl_extra = {"persistence.path": persistence_path} if persistence_path else {}
        #: the parameters the controller runs with: every limit the monitor checks comes from here
        self.params = P.load(scenario, overrides={**common, **ctl_extra, **ros_overrides(controller_args)})
        self.sample_time = self.params["sample_time"]
        self.watchdog_timeout = self.params["safety.watchdog_timeout"]
        args = ["--ros-args", "--params-file", scenario_file(scenario)]
        for k, v in common.items():
            args += ["-p", f"{k}:={v}"]
        args += ["-r", f"__ns:=/{self.namespace}"]
        self.relay = relay
        ctl = args + (["-r", "encoder:=encoder_in", "-r", "spindle:=spindle_in"] if relay else [])
        if persistence_path:
            ctl += ["-p", f"persistence.path:={persistence_path}"]
        ctl += list(controller_args)
        self.procs = {
            "controller": Proc("controller", controller_module, ctl, self.env, self.workdir),
            "simulator": Proc("simulator", "fts_control.ros.simulator_node", args + list(sim_args), self.env,
                              self.workdir),
        }
        if supervisor:
            self.procs["supervisor"] = Proc("supervisor", supervisor_module, args, self.env, self.workdir)
        self.h: Harness | None = None
        self.started = False
        self.notes: list[str] = []

    def __getitem__(self, name: str) -> Proc:
        return self.procs[name]

    @property
    def ctl(self) -> Proc:
        return self.procs["controller"]

    def start(self, timeout: float = 120.0) -> None:
        """Start everything and wait until commands flow (``timeout`` for each of the two events: a node
        process importing rclpy and numpy on a host at load 20 took more than 60 s to appear, measured)."""
        self.h = Harness(self.env, self.params, self.namespace)
        for name in ("controller", "supervisor"):
            if name in self.procs:
                self.procs[name].start()
        h = self.h
        ok = h.run_until(lambda: (h.relay.pub_enc.get_subscription_count() >= 1 or not self.relay)
                         and h.node.count_publishers(f"/{self.namespace}/command") >= 2, timeout)
        if not ok:
            raise RuntimeError("controller did not appear:\n" + self.ctl.log()[-3000:])
        self.procs["simulator"].start()
        if not h.run_until(lambda: len(h.mon.u) > 100, timeout):
            raise RuntimeError("no commands: " + "\n".join(p.log()[-1500:] for p in self.procs.values()))
        self.started = True

    def restart_controller(self, timeout: float = 60.0) -> None:
        self.h.mon.restart_pending = True
        self.ctl.start()
        n0 = len(self.h.mon.u)
        if not self.h.run_until(lambda: len(self.h.mon.u) > n0 + 100 or not self.ctl.alive(), timeout):
            raise RuntimeError("restarted controller does not answer:\n" + self.ctl.log()[-3000:])

    def alive(self) -> dict[str, bool]:
        return {k: p.alive() for k, p in self.procs.items()}

    def close(self) -> dict[str, int | None]:
        codes = {}
        for name in ("supervisor", "simulator", "controller"):
            if name in self.procs:
                codes[name] = self.procs[name].stop()
        if self.h is not None:
            self.h.close()
            self.h = None
        if self._tmp is not None:
            self._tmp.cleanup()
        return codes

    def __enter__(self) -> Cell:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
