"""hapticsub_ros: teleoperated soft-tissue simulation with haptic subdivision."""

__version__ = '0.1.0'
