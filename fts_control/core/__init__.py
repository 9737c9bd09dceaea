"""The control core and its data; imports no rclpy.

Model, laws, ILC, observer, controller, output stage, closed loop, safety (guard,
watchdog, safe controller), tool paths, spindle phase, metrics, persistence, and the
parameter table with its typed views (params, config).
"""
