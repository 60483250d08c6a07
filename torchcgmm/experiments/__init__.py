"""Experiment drivers behind the recipes (no Hydra here; configs arrive as plain values)."""
