"""Simulation: MJCF construction, physics backends and rendering."""
