"""Two FTS axes on one spindle (a CNC with one spindle and two tools): two cells, one spindle-phase source.

    ros2 launch fts_control two_axes.launch.py iterations:=10 x_params_file:=/path/x_axis.yaml

Each axis is a whole cell in its own namespace (fts_x, fts_z: drive, controller, supervisor, its own
encoder, command, tool path, learned signal, metrics and clock).  The spindle phase is the machine's:
one topic, /spindle, published by the z drive and read by every node of both axes (the x drive
publishes none: spindle.publish false).  The arguments come from fts_control.ros.two_axes, which also
runs the same two cells without ROS 2 installed (python -m fts_control.ros.two_axes).  The launch
ends when both axes have ended.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from fts_control.ros import two_axes
from launch import LaunchDescription

ARGS = {
    "scenario": ("nominal", "scenario in share/fts_control/config/scenarios or a YAML path (both axes)"),
    "iterations": ("10", "iterations (spindle revolutions) before each axis's supervisor ends its run"),
    "x_controller": ("ilc_asmc", "control law of the x axis: pid, smc, asmc or ilc_asmc"),
    "z_controller": ("ilc_asmc", "control law of the z axis"),
    "x_params_file": ("", "parameter file of the x axis only (its tool path, gains ...); empty: none"),
    "z_params_file": ("", "parameter file of the z axis only"),
    "composed": ("true", "true: one process per axis (real time); false: three processes per axis"),
}


def _axes(context):
    get = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    share = get_package_share_directory("fts_control")
    scenario = get("scenario")
    scenario_file = scenario if scenario.endswith(".yaml") else os.path.join(share, "config", "scenarios",
                                                                            f"{scenario}.yaml")
    composed = get("composed").lower() in ("true", "1", "yes")
    actions, ends = [], []
    for ns in two_axes.AXES:
        axis = ns[-1]
        law, own = get(f"{axis}_controller"), get(f"{axis}_params_file")
        rosargs = two_axes.axis_args(ns)
        if composed:
            args = ["--scenario", scenario_file, "--controller", law, "--iterations", get("iterations"),
                    "--namespace", ns] + (["--params-file", own] if own else [])
            cell = Node(package="fts_control", executable="cell", output="screen",
                        arguments=args + ["--ros-args"] + rosargs)
            actions.append(cell)
            ends.append(cell)
            continue
        overrides = {"law": law, "iterations": int(get("iterations"))}
        params = [scenario_file] + ([own] if own else []) + [overrides, two_axes.axis_parameters(ns)]
        remap = [("spindle", two_axes.SPINDLE_TOPIC)]
        nodes = [Node(package="fts_control", executable=name, name=name, namespace=ns, parameters=params,
                      remappings=remap, output="screen") for name in ("controller", "simulator", "supervisor")]
        actions += nodes
        ends.append(nodes[-1])
    left = {"n": len(ends)}

    def one_ended(_event, _context):
        left["n"] -= 1
        return [EmitEvent(event=Shutdown())] if left["n"] == 0 else []
    return actions + [RegisterEventHandler(OnProcessExit(target_action=e, on_exit=one_ended)) for e in ends]


def generate_launch_description():
    return LaunchDescription([DeclareLaunchArgument(k, default_value=v, description=d) for k, (v, d) in ARGS.items()]
                             + [OpaqueFunction(function=_axes)])
