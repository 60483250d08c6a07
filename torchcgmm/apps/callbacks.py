"""Hydra callbacks of the main job: a side-by-side summary of a ``-m`` sweep's jobs.

``torchcgmm-skill-transfer -m model=cgmm,gmm`` runs one job per combination, each writing its own
``metrics.json``; at the end :class:`SweepSummary` writes ``summary.md`` and ``summary.csv`` in the
sweep directory: one row per job, its overrides, then the recognition accuracy and the mean errors,
and one column per skill for the reference's hand error against its floor.
"""

from __future__ import annotations

import csv
import json
import logging
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)

#: The per-job numbers of the summary: (column, key in metrics.json's "mean", format).
MEAN_COLUMNS = (("reference hand (mm)", "reference_hand_mm", "{:.1f}"), ("robot hand (mm)", "robot_hand_mm", "{:.1f}"),
                ("tracking (mm)", "tracking_mm", "{:.2f}"), ("elbow (mm)", "robot_elbow_mm", "{:.1f}"),
                ("IK reached", "ik_reached", "{:.0%}"), ("slow-down", "slowdown", "{:.2f}"))


def summarize_sweep(sweep_dir) -> Path | None:
    """Write ``summary.md`` and ``summary.csv`` for the jobs under ``sweep_dir``; returns the
    Markdown file, or None when no job left a ``metrics.json``."""
    sweep_dir = Path(sweep_dir)
    jobs = []
    for metrics_path in sorted(sweep_dir.glob("*/metrics.json"), key=lambda p: (len(p.parent.name), p.parent.name)):
        overrides_path = metrics_path.parent / ".hydra" / "overrides.yaml"
        overrides = list(OmegaConf.load(overrides_path)) if overrides_path.exists() else []
        jobs.append((metrics_path.parent.name, " ".join(map(str, overrides)), json.loads(metrics_path.read_text())))
    if not jobs:
        return None
    skills = sorted({label for _, _, metrics in jobs for label in metrics["skills"]})
    header = ["job", "overrides", "recognised"] + [column for column, _, _ in MEAN_COLUMNS] + \
        [f"{label} reference / floor (mm)" for label in skills]
    rows = []
    for name, overrides, metrics in jobs:
        accuracy = metrics.get("recognition_accuracy")
        row = [name, overrides, "n/a" if accuracy is None else f"{accuracy:.1%}"]
        row += [fmt.format(metrics["mean"][key]) for _, key, fmt in MEAN_COLUMNS]
        for label in skills:
            entry = metrics["skills"].get(label)
            row.append("" if entry is None else f"{entry['reference_hand_mm']:.1f} / {entry['floor_hand_mm']:.1f}")
        rows.append(row)
    with open(sweep_dir / "summary.csv", "w", newline="") as handle:
        csv.writer(handle).writerows([header] + rows)
    lines = ["# Sweep summary", "", f"{len(jobs)} jobs under `{sweep_dir}`; errors are RMS in the robot frame, "
             "against the time-aligned demos (floor: the demos' pointwise mean).", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows]
    path = sweep_dir / "summary.md"
    path.write_text("\n".join(lines) + "\n")
    return path


class SweepSummary(Callback):
    """At the end of a multirun, :func:`summarize_sweep` over its sweep directory."""

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        path = summarize_sweep(config.hydra.sweep.dir)
        if path is None:
            log.warning("No job of the sweep under %s wrote metrics.json; no summary.", config.hydra.sweep.dir)
        else:
            log.info("Sweep summary: %s", path)
