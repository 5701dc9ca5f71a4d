"""Contact with the tissue: the contact kinds (node, point, ball), their geometry on the surface, and the input filter of the tip.

May import: the core's shared modules (model, springs, laws, choices, errors, jit, limits, user_dirs, local_model) and the rooms below this one (`surface`, `files`, `step`); never rclpy, never a room above (test/test_layout.py checks it).
"""
