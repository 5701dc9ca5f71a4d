"""The running simulation: the simulator and its builder, configurations of the subdivided area and their cache, merged areas of several instruments, the ring choice, the point spread and the force curve of the local force model.

May import: the core's shared modules (model, springs, laws, choices, errors, jit, limits, user_dirs, local_model) and the rooms below this one (`surface`, `files`, `step`, `contact`, `statics`); never rclpy, never a room above (test/test_layout.py checks it).
"""
