"""Tiny task distributions for tests and examples (each follows the task-distribution protocol)."""
