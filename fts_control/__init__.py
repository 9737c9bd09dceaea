"""fts_control: ILC-ASMC precision control of a piezo fast tool servo (core without rclpy; ROS 2 shells in *_node.py, cell.py)."""
