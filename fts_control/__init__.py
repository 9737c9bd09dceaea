"""fts_control: ILC-ASMC precision control of a piezo fast tool servo.

Layers: ``core`` (no rclpy), ``ros`` (the nodes), ``tools``, ``bench``, ``campaign`` (see the README's Layout).
"""
