"""Accuracy against truth: per-axis errors and the paper's tables."""
