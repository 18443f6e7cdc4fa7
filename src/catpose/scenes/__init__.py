"""Synthetic tabletop scenes: specs, sampling, rendering with sensor models, dataset generation."""
