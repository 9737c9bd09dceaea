"""The ROS 2 layer: QoS, parameter bridge, inline loop, wire codec, the three nodes, the composed cell, the recorder.

Only this layer (and campaign/bench, which drive processes) imports rclpy.
"""
