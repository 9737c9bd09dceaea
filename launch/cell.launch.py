"""Launch the FTS cell on a real ROS 2 Jazzy install.

    ros2 launch fts_control cell.launch.py scenario:=nominal controller:=ilc_asmc iterations:=10 \
        namespace:=fts_z composed:=true

composed:=true runs the three nodes in one process (the `cell` executable, real time at
10 kHz); composed:=false starts `simulator`, `controller` and `supervisor` as three
processes.  Either way the run ends when the supervisor ends (after `iterations`).

To record from the first sample, start the recorder first and tell the cell to wait for it:

    ros2 launch fts_control cell.launch.py namespace:=fts_z extra_subscribers:=1
    ros2 launch ... extra_subscribers:=1 ack_recorders:=1   # with `python -m fts_control.ros.bag_record --ack`
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

ARGS = {
    "scenario": ("nominal", "scenario in share/fts_control/config/scenarios (nominal, load_1n, multi_freq, "
                            "async_disturbance) or a YAML path"),
    "controller": ("ilc_asmc", "control law: pid, smc, asmc or ilc_asmc"),
    "iterations": ("10", "iterations (spindle revolutions) before the supervisor ends the run"),
    "namespace": ("", "namespace of this FTS axis (two cells in one domain must not cross)"),
    "composed": ("true", "true: one process (real time); false: three processes"),
    "profile": ("tuned", "tuned (default) or paper (the paper's constants)"),
    "mode": ("lockstep", "simulator pacing: lockstep or free_running"),
    "extra_subscribers": ("0", "the first sample waits for this many more subscribers (recorders: ros2 bag record)"),
    "ack_recorders": ("0", "of them, how many acknowledge on `progress` (bag_record --ack): the cell never runs "
                           "more than lockstep.ack_window samples ahead of them"),
}


def _nodes(context):
    get = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    share = get_package_share_directory("fts_control")
    scenario = get("scenario")
    scenario_file = scenario if scenario.endswith(".yaml") else os.path.join(share, "config", "scenarios",
                                                                            f"{scenario}.yaml")
    files = [scenario_file]
    if get("profile") != "tuned":
        files.append(os.path.join(share, "config", "profiles", f"{get('profile')}.yaml"))
    overrides = {"law": get("controller"), "iterations": int(get("iterations")), "mode": get("mode")}
    extra, acks = int(get("extra_subscribers")), int(get("ack_recorders"))
    if extra or acks:
        overrides.update({"extra_subscribers": max(extra, acks), "lockstep.acknowledgers": 1 + acks})
    if get("mode") == "free_running":
        overrides.update({"safety.time_base": "wall", "safety.watchdog_timeout": 0.05, "lockstep.wait": 0.0,
                          "lockstep.phase_wait": 0.0})
    ns = get("namespace")
    if get("composed").lower() in ("true", "1", "yes"):
        cell = Node(package="fts_control", executable="cell", output="screen",
                    arguments=["--scenario", scenario_file, "--controller", get("controller"),
                               "--iterations", get("iterations"), "--namespace", ns, "--profile", get("profile"),
                               "--mode", get("mode"), "--extra-subscribers", str(extra),
                               "--ack-recorders", str(acks)])
        return [cell, RegisterEventHandler(OnProcessExit(target_action=cell, on_exit=[EmitEvent(event=Shutdown())]))]
    params = files + [overrides]
    sim = Node(package="fts_control", executable="simulator", name="simulator", namespace=ns,
               parameters=params, output="screen")
    ctl = Node(package="fts_control", executable="controller", name="controller", namespace=ns,
               parameters=params, output="screen")
    sup = Node(package="fts_control", executable="supervisor", name="supervisor", namespace=ns,
               parameters=params, output="screen")
    return [ctl, sim, sup,
            RegisterEventHandler(OnProcessExit(target_action=sup, on_exit=[EmitEvent(event=Shutdown())]))]


def generate_launch_description():
    return LaunchDescription([DeclareLaunchArgument(k, default_value=v, description=d) for k, (v, d) in ARGS.items()]
                             + [OpaqueFunction(function=_nodes)])
