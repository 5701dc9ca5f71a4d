"""Static presses: equilibrium solves of a press (Newton, with its LDL), the ball's press, and the look-up table's calibration solves.

May import: the core's shared modules (model, springs, laws, choices, errors, jit, limits, user_dirs, local_model) and the rooms below this one (`surface`, `files`, `step`, `contact`); never rclpy, never a room above (test/test_layout.py checks it).
"""
