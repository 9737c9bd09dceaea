"""Helpers for the tests that go over real DDS: an isolated domain per test, node processes, a probe node."""
from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_ids = itertools.count((os.getpid() * 7) % 90)
#: test domains 120-219 (the campaign's cells use 200-230: fts_control.campaign.processes)
DOMAIN_RANGE = range(120, 220)


def isolated_env(domain: int | None = None) -> dict:
    """A copy of os.environ on a private ROS domain of this host: one no other process here holds (two test
    suites at once on one machine took the same ids from the same sequence and talked across: lock files)."""
    from fts_control.campaign.processes import claim_domain
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain if domain is not None else claim_domain(DOMAIN_RANGE, next(_ids)))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["FTS_CONFIG_DIR"] = str(ROOT / "config")
    return env


def scenario(name: str = "nominal") -> str:
    return str(ROOT / "config" / "scenarios" / f"{name}.yaml")


def start(module: str, args: list[str], env: dict) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", module] + args, env=env, cwd=str(ROOT),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop(*procs: subprocess.Popen, timeout: float = 30.0) -> list[int]:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(timeout=timeout))
        except subprocess.TimeoutExpired:
            p.kill()
            codes.append(-9)
    return codes


def metrics_reader(args: list[str], readers: int = 1) -> list[str]:
    """A cell's arguments with its supervisor waiting for ``readers`` metrics subscribers (the probe's): a
    short composed run neither starts before the probe is matched nor ends before it has every iteration."""
    ros = ["-p", f"metrics_readers:={readers}"]
    return args + ros if "--ros-args" in args else args + ["--ros-args"] + ros


class Probe:
    """An rclpy context + node in the test process, on the test's domain."""

    def __init__(self, env: dict, name: str = "probe") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, cond, timeout: float) -> bool:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if cond():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return cond()

    def call(self, srv_type, name: str, request, timeout: float = 10.0):
        """The response (None if none came within ``timeout``)."""
        cli = self.node.create_client(srv_type, name)
        if not self.spin_until(cli.service_is_ready, timeout):
            raise TimeoutError(f"service {name} not available")
        fut = cli.call_async(request)
        self.spin_until(fut.done, timeout)
        return fut.result()

    def stop_node(self, name: str, proc: subprocess.Popen, timeout: float = 30.0) -> int:
        """Stop a node through its ``~/stop`` service (``name``: the service) and return its process's exit code.

        The stop's answer is the process ending: on a loaded machine the response can be lost (the server's
        response writer matched after the request came) while the node has stopped and gone, so a missing
        response is asked again only while the process still runs; a response that came must say success."""
        from std_srvs.srv import Trigger
        for _ in range(3):
            try:
                r = self.call(Trigger, name, Trigger.Request())
            except TimeoutError:          # the service is gone: so, probably, is the node
                r = None
            if r is not None:
                assert r.success, r.message
                break
            if proc.poll() is not None:
                break
        return proc.wait(timeout=timeout)

    def metrics(self, namespace: str) -> dict:
        """Subscribe to a cell's metrics topic; returns the dict it fills: iteration -> named fields."""
        from sensor_msgs.msg import JointState

        from fts_control.ros import qos
        got: dict = {}
        self.node.create_subscription(JointState, f"/{namespace}/metrics",
                                      lambda m: got.setdefault(int(m.position[0]), dict(zip(m.name, m.position))),
                                      qos.QOS_METRICS)
        return got

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)
