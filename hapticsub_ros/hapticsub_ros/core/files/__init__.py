"""What the package reads and writes: scene and tissue files and their keys, look-up tables, the disk cache of derived results, and the one atomic writer.

May import: the core's shared modules (model, springs, laws, choices, errors, jit, limits, user_dirs, local_model) and the rooms below this one (`surface`); never rclpy, never a room above (test/test_layout.py checks it).
"""
