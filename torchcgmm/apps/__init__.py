"""Command-line applications installed with the package (the main job: ``torchcgmm-skill-transfer``).

Top layer: an application may import every other layer; nothing in the library imports it.
"""
