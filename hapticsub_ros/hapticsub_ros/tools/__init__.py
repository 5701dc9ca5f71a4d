"""Applications: the hapticsub CLI, the demo (main job), bring-up, the teleoperation chain
offline."""
