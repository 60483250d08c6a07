"""Thesis Chs. 7–8 recognition and lifelong-learning experiments (Figs. 8.5, 8.8)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning

from ..datasets import SKILLS, lasa_names, load_lasa, make_skill_demonstrations, time_indexed
from ..pipeline import DTWAligner, LifelongSkillLearner, SkillRecognizer
from .density import pyplot


def lasa_split(n_train: int = 4, n_steps: int = 100, subsample: int = 10):
    """LASA demos per shape: raw (subsampled) for DTW alignment and time-indexed for the direct protocol."""
    raw_train, raw_test, timed_train, timed_test, y_train, y_test = [], [], [], [], [], []
    for name in lasa_names():
        demos = load_lasa(name)
        timed = time_indexed(demos, n_steps)
        raw = [demo[::subsample] for demo in demos]
        raw_train += raw[:n_train]
        raw_test += raw[n_train:]
        timed_train += timed[:n_train]
        timed_test += timed[n_train:]
        y_train += [name] * n_train
        y_test += [name] * (len(demos) - n_train)
    return (raw_train, raw_test), (timed_train, timed_test), np.array(y_train), np.array(y_test)


def recognise(train, y_train, test, y_test, mixture, align: bool):
    """Fit a recogniser (with DTW to each skill's own reference, or on time-indexed demos);
    accuracy and score matrix."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        recognizer = SkillRecognizer(clone(mixture), aligner=DTWAligner() if align else None).fit(train, y_train)
        scores = recognizer.score_matrix(test)
    predicted = recognizer.classes_[scores.argmax(axis=1)]
    return predicted == y_test, scores, recognizer.classes_


def lifelong_curve(mixture, n_batch: int = 10, n_incremental: int = 10, random_state: int = 0) -> dict:
    """Fig. 8.8: each skill's mean log-likelihood on all its demos after the batch phase and after
    every incremental cycle (one new demo per skill per cycle, recognised then absorbed)."""
    demos = make_skill_demonstrations(n_batch + n_incremental, random_state=random_state)
    batch = [d for s in SKILLS for d in demos[s][:n_batch]]
    labels = np.repeat(SKILLS, n_batch)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        learner = LifelongSkillLearner(clone(mixture)).fit(batch, labels)

    def evaluate():
        return {s: float(np.mean([learner.scores(d)[s] for d in demos[s]])) for s in SKILLS}

    curve, recognised = [evaluate()], []
    for cycle in range(n_incremental):
        for s in SKILLS:
            recognised.append(learner.observe(demos[s][n_batch + cycle]) == s)
        curve.append(evaluate())
    return {"curve": curve, "recognition_accuracy": float(np.mean(recognised))}


def plot_score_matrix(scores, classes, y_test, path: Path, title: str) -> Path:
    plt = pyplot()
    from matplotlib.colors import SymLogNorm

    order = np.argsort(y_test, kind="stable")
    truth = np.asarray(y_test)[order]
    fig, ax = plt.subplots(figsize=(9, 8))
    normalised = scores[order] - scores[order].max(axis=1, keepdims=True)
    # The whole range on a symmetric-log scale (linear within 1 nat of the row's best), nothing clipped.
    lowest = float(min(normalised.min(), -10.0))
    image = ax.imshow(normalised, aspect="auto", cmap="viridis", interpolation="nearest",
                      norm=SymLogNorm(linthresh=1.0, vmin=lowest, vmax=0.0))
    best = normalised.argmax(axis=1)
    ax.scatter(best, np.arange(len(order)), marker="o", s=10, color="white", edgecolors="black", linewidths=0.4,
               label="each demo's best model")
    ax.set_xticks(range(len(classes)), classes, rotation=90, fontsize=9)
    # One label per true skill at the middle of its rows, with a line between skills.
    starts = [0] + [i for i in range(1, len(truth)) if truth[i] != truth[i - 1]]
    ends = starts[1:] + [len(truth)]
    ax.set_yticks([(a + b - 1) / 2 for a, b in zip(starts, ends)], [truth[a] for a in starts], fontsize=9)
    for boundary in starts[1:]:
        ax.axhline(boundary - 0.5, color="white", lw=0.8)
    ax.set_xlabel("skill model", fontsize=10)
    ax.set_ylabel("held-out demos, by true skill", fontsize=10)
    ax.set_title(title, fontsize=11)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    fig.colorbar(image, label="log-likelihood − row max (nats, symmetric-log scale)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_lifelong(curves: dict, path: Path) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(1, len(curves), figsize=(6 * len(curves), 4), squeeze=False)
    for ax, (name, result) in zip(axes.flat, curves.items()):
        for s in SKILLS:
            ax.plot([c[s] for c in result["curve"]], label=s)
        ax.set_title(f"{name}: mean log-likelihood on all demos of the skill")
        ax.set_xlabel("incremental cycle (0 = batch phase)")
        ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
