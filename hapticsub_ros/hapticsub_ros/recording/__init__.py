"""Recording: rosbag2 bags through rosbags, and offline sessions (make, replay, summarise)."""
