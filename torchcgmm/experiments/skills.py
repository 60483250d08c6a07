"""Thesis Chs. 7–8 recognition and lifelong-learning experiments (Figs. 8.5, 8.8)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning
from sklearn.pipeline import make_pipeline

from ..datasets import SKILLS, lasa_names, load_lasa, make_skill_demonstrations, time_indexed
from ..pipeline import DTWAligner, LifelongSkillLearner, SkillRecognizer
from .density import pyplot


def lasa_split(n_train: int = 4, n_steps: int = 100, subsample: int = 10):
    """LASA demos per shape: raw (subsampled) for the DTW pipeline and time-indexed for the direct one."""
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
    """Fit a recogniser (after DTW or on time-indexed demos); accuracy and score matrix."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model = make_pipeline(DTWAligner(), SkillRecognizer(clone(mixture))) if align else SkillRecognizer(clone(mixture))
        model.fit(train, y_train)
        recognizer = model[-1] if align else model
        inputs = model[0].transform(test) if align else test
        scores = recognizer.score_matrix(inputs)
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
    order = np.argsort(y_test, kind="stable")
    fig, ax = plt.subplots(figsize=(9, 8))
    normalised = scores[order] - scores[order].max(axis=1, keepdims=True)
    image = ax.imshow(np.maximum(normalised, -200), aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(classes)), classes, rotation=90, fontsize=6)
    ax.set_yticks(range(len(order)), y_test[order], fontsize=4)
    ax.set_xlabel("skill model")
    ax.set_ylabel("held-out demo")
    ax.set_title(title)
    fig.colorbar(image, label="log-likelihood − row max (clipped at −200)")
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
