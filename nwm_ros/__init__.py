"""nwm_ros: the rclpy node over nwm_core, message conversions and bag tools."""
