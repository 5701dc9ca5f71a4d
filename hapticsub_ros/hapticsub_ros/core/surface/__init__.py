"""The surface mesh: its structure and builders (flat patch, icosphere, hemisphere), Loop subdivision, and mesh files (OBJ, PLY).

May import: the core's shared modules (model, springs, laws, choices, errors, jit, limits, user_dirs, local_model) and the rooms below this one (no other room); never rclpy, never a room above (test/test_layout.py checks it).
"""
