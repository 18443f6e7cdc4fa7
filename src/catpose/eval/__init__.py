"""Evaluation: NOCS pose metrics, shape metrics, baselines, reports."""
