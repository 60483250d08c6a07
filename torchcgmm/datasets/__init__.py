"""Datasets: seeded synthetic generators and small bundled data (nothing downloads)."""

from ._chunks import chunks
from ._density import (
    DENSITY_DATASETS,
    dequantize,
    load_density_dataset,
    load_sensory,
    make_gaussian_data,
    make_glyph,
    make_spring,
    make_stacked_r,
)
from ._lasa import lasa_names, load_lasa, time_indexed
from ._skills import SKILL_NAMES, SKILLS, lasa_recording, make_skill_demonstrations, skill_recording
from ._synthetic import load_bent_clusters, make_bent_clusters, rotation_2d, sample_curved_mixture

__all__ = [
    "chunks",
    "DENSITY_DATASETS",
    "dequantize",
    "SKILL_NAMES",
    "SKILLS",
    "make_skill_demonstrations",
    "skill_recording",
    "load_bent_clusters",
    "lasa_names",
    "lasa_recording",
    "load_density_dataset",
    "load_lasa",
    "load_sensory",
    "make_bent_clusters",
    "make_gaussian_data",
    "make_glyph",
    "make_spring",
    "make_stacked_r",
    "rotation_2d",
    "sample_curved_mixture",
    "time_indexed",
]

