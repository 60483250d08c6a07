"""Lifelong skill learning (thesis Fig. 7.2): batch phase, then recognise → align → absorb."""

from __future__ import annotations

import io
import json
import warnings
from numbers import Integral
from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator, clone
from sklearn.utils.validation import check_is_fitted

from .._arrays import wrap_public_methods
from .._files import write_atomically
from .._validation import BOOLEAN, Options, validate_parameters
from ..io import load, save
from ..mixture import CurvedGaussianMixture, MixedScaleWarning, select_n_components
from ._alignment import DTWAligner
from ._demonstrations import _as_demos


class _SizeRange:
    def is_satisfied_by(self, value) -> bool:
        return (isinstance(value, (tuple, list)) and len(value) == 2
                and all(isinstance(k, Integral) and not isinstance(k, bool) for k in value) and 1 <= value[0] <= value[1])

    def __str__(self) -> str:
        return "a (smallest, largest) pair of ints with 1 <= smallest <= largest"


class LifelongSkillLearner(BaseEstimator):
    """Lifelong skill learning (thesis Fig. 7.2): batch phase, then recognise → align → absorb.

    Parameters
    ----------
    mixture : estimator with partial_fit, default=CurvedGaussianMixture(3, random_state=0)
    aligner : DTWAligner, default=DTWAligner()
        Cloned per skill; each skill keeps its own reference demo.
    batch_per_demo : bool, default=True
        Absorb each demo as one batch (memberships computed once for the whole demo) when the
        mixture has a ``batch_size`` parameter: a demo arrives whole, and feeding its time-ordered
        samples one by one makes the sequential update drift.
    n_components : "mixture" or "bic", default="mixture"
        Each skill's model size: the mixture's own ``n_components``, or the size of lowest BIC in
        ``n_components_range``, chosen per skill in the batch phase (thesis Ch. 4). A skill of
        three strokes needs more components than a single reach.
    n_components_range : tuple of int, default=(2, 10)
        Smallest and largest size tried with ``n_components="bic"`` (both included).

    Attributes
    ----------
    skills_ : dict of label to (fitted DTWAligner, fitted mixture)
    history_ : list of dict
        One entry per observed demo: its recognised label and its score per skill.
    bic_ : dict of label to dict of int to float
        With ``n_components="bic"``: each skill's BIC per candidate size.
    """

    _parameter_constraints = {
        "batch_per_demo": [BOOLEAN],
        "n_components": [Options(frozenset({"mixture", "bic"}))],
        "n_components_range": [_SizeRange()],
    }

    def __init__(self, mixture=None, *, aligner=None, batch_per_demo=True, n_components="mixture",
                 n_components_range=(2, 10)):
        self.mixture = mixture
        self.aligner = aligner
        self.batch_per_demo = batch_per_demo
        self.n_components = n_components
        self.n_components_range = n_components_range

    def fit(self, demos, y):
        """Batch phase: align each skill's demos to its reference and fit its mixture."""
        demos = _as_demos(demos)
        labels = np.asarray(y)
        if labels.shape != (len(demos),):
            raise ValueError(f"y must hold one label per demo: {len(demos)} demos, labels of shape {labels.shape}.")
        validate_parameters(self)
        mixture = CurvedGaussianMixture(3, random_state=0) if self.mixture is None else self.mixture
        aligner = DTWAligner() if self.aligner is None else self.aligner
        self.skills_, self.bic_ = {}, {}
        for label in np.unique(labels):
            members = [demo for demo, l in zip(demos, labels) if l == label]
            skill_aligner = clone(aligner).fit(members)
            aligned = skill_aligner.transform(members)
            model = clone(mixture)
            logger = model.get_params().get("logger")
            if logger is not None and hasattr(logger, "for_skill"):  # each skill logs under its own path
                model.set_params(logger=logger.for_skill(label))
            joint = aligned.reshape(-1, aligned.shape[-1])
            with warnings.catch_warnings():
                # A skill is fitted in its states' own units on purpose: standardising would turn
                # near-constant columns (a steady quaternion component, a hand coordinate the skill
                # does not move) into unit-variance noise (docs/design_measurements.md, "Mixed column
                # scales"), so the mixture's advice to standardise does not apply here.
                warnings.simplefilter("ignore", MixedScaleWarning)
                if self.n_components == "bic":
                    low, high = self.n_components_range
                    selection = select_n_components(model, joint, range(low, high + 1))
                    model, self.bic_[label] = selection.model, selection.bic
                else:
                    model.fit(joint)
            self.skills_[label] = (skill_aligner, model)
        self.history_ = []
        return self

    def scores(self, demo) -> dict:
        """Mean log-likelihood per sample of ``demo`` aligned to each skill, under that skill."""
        check_is_fitted(self)
        demo = _as_demos([demo], "demo")[0]
        return {label: float(model.score(aligner.transform([demo])[0])) for label, (aligner, model) in self.skills_.items()}

    def observe(self, demo):
        """Recognise a new unlabelled demo, absorb it into that skill's model, and discard it.

        Returns
        -------
        label
            The recognised skill.
        """
        scores = self.scores(demo)
        label = max(scores, key=scores.get)
        aligner, model = self.skills_[label]
        aligned = aligner.transform([demo])[0]
        if self.batch_per_demo and "batch_size" in model.get_params():
            batch_size = model.batch_size
            model.set_params(batch_size=len(aligned)).partial_fit(aligned)
            model.set_params(batch_size=batch_size)
        else:
            model.partial_fit(aligned)
        self.history_.append({"label": label.item() if hasattr(label, "item") else label, "scores": {
            str(k): v for k, v in scores.items()}})
        return label

    def save(self, directory) -> Path:
        """Write the skill library (one model file and one reference per skill, plus a manifest)."""
        check_is_fitted(self)
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        manifest = {"skills": [], "history": self.history_}
        for i, (label, (aligner, model)) in enumerate(self.skills_.items()):
            save(model, directory / f"skill_{i}.tcgmm")
            reference = io.BytesIO()
            np.save(reference, aligner.reference_)
            write_atomically(directory / f"skill_{i}_reference.npy", reference.getvalue())
            entry = {"label": label.item() if hasattr(label, "item") else label, "aligner": aligner.get_params()}
            if label in getattr(self, "bic_", {}):
                entry["bic"] = {str(k): v for k, v in self.bic_[label].items()}
            manifest["skills"].append(entry)
        # Last, and whole or not at all: a save that fails before this point leaves the previous
        # manifest, which still reads its skills.
        write_atomically(directory / "library.json", json.dumps(manifest, indent=2))
        return directory

    @classmethod
    def load(cls, directory) -> "LifelongSkillLearner":
        """Read a library written by :meth:`save`."""
        directory = Path(directory)
        manifest_path = directory / "library.json"
        if not manifest_path.is_file():
            raise ValueError(f"{directory} holds no skill library (no library.json); write one with save().")
        try:
            manifest = json.loads(manifest_path.read_text())
            entries = manifest["skills"]
            if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
                raise TypeError("'skills' must be a list of objects")
            if not entries:
                raise ValueError("its 'skills' list is empty")
            for index, entry in enumerate(entries):
                for key in ("label", "aligner"):
                    if key not in entry:
                        raise KeyError(f"skills[{index}] has no {key!r}")
                if not isinstance(entry["label"], (str, int, float)):
                    raise TypeError(f"skills[{index}] has the label {entry['label']!r}, not a string or a number")
            labels = [entry["label"] for entry in entries]
            if len(set(labels)) != len(labels):  # one skill would silently replace another
                raise ValueError(f"it lists the labels {labels}, some more than once")
        except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{manifest_path} is not a skill library manifest written by LifelongSkillLearner.save "
                             f"({type(exc).__name__}: {exc}); restore it from the library's copy or save again.") from exc
        learner = cls()
        learner.skills_, learner.history_, learner.bic_ = {}, manifest.get("history", []), {}
        for i, entry in enumerate(entries):
            if "bic" in entry:
                learner.bic_[entry["label"]] = {int(k): v for k, v in entry["bic"].items()}
            reference = directory / f"skill_{i}_reference.npy"
            model = directory / f"skill_{i}.tcgmm"
            for needed in (reference, model):
                if not needed.is_file():
                    raise ValueError(f"{manifest_path} lists skill {entry['label']!r}, but {needed} is missing.")
            try:
                aligner = DTWAligner(**entry["aligner"])
                aligner.fit([np.load(reference)])
            except (ValueError, TypeError, OSError) as exc:
                raise ValueError(f"Skill {entry['label']!r} of {manifest_path}: its aligner cannot be restored from "
                                 f"{reference} ({exc}).") from exc
            mixture = load(model)
            width = aligner.n_features_in_ + (1 if aligner.add_time else 0)
            if getattr(mixture, "n_features_in_", width) != width:
                raise ValueError(f"Skill {entry['label']!r} of {manifest_path}: its model {model} has "
                                 f"{mixture.n_features_in_} features but its reference {reference} gives {width}; "
                                 "the two files come from different libraries. Restore them together or save again.")
            learner.skills_[entry["label"]] = (aligner, mixture)
        return learner


wrap_public_methods(LifelongSkillLearner)  # fitted arrays read as tensors inside (torchcgmm/_arrays.py)
