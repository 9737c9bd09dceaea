"""The control core and its data: model, laws, ILC, observer, controller, output stage, safety, tool paths, spindle phase, metrics, persistence, parameters.  Imports no rclpy."""
