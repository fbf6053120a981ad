"""Trajectory alignment, accuracy statistics and reports."""
