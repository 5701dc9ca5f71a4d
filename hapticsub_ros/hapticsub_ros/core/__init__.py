"""Pure numerics of hapticsub_ros. Nothing under this package imports rclpy."""
