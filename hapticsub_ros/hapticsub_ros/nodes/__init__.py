"""The ROS 2 shell: nodes that convert messages to arrays and call the core."""
