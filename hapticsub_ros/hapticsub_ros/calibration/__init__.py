"""Calibration orchestration: the job the node and the CLI call, its tables and its report."""
