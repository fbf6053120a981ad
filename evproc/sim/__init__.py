"""Simulated flights of LED-marked UAVs with ground truth (see docs/simulator.md)."""
