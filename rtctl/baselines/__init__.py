"""Baselines to compare rtctl against: controllers a user would otherwise build."""
