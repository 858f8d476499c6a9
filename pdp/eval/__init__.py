"""Evaluation with the paper's metrics."""
