"""Hydra configurations of the recipes and of the main job (a package, so Hydra finds them installed)."""
