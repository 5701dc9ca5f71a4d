"""Stylus backends behind one protocol. Nothing here imports rclpy."""
