"""Plots, charts and the results report."""
