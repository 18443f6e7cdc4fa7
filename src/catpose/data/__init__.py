"""Datasets and derived data (coarse point clouds)."""
