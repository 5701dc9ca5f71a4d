"""The time step: the integrators (implicit, symplectic), the held set, the active set, the whole-mesh path and the divergence guard.

May import: the core's shared modules (model, springs, laws, choices, errors, jit, limits, user_dirs, local_model) and the rooms below this one (`surface`, `files`); never rclpy, never a room above (test/test_layout.py checks it).
"""
