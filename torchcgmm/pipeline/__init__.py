"""Skill-learning stages that compose in scikit-learn pipelines (thesis Chs. 6.3, 7.1; SPEC §7).

- :class:`DTWAligner` aligns variable-length demonstrations to a reference demo with tslearn's DTW
  and prepends the reference's time stamps (``x = (t, s_t)``).
- :class:`SkillRecognizer` keeps one mixture per skill and recognises a demo by its total
  log-likelihood (Eqs. 7.1–7.2).
- :class:`LifelongSkillLearner` (Fig. 7.2): a batch phase on labelled demos, then each new demo is
  recognised, aligned to that skill's reference, absorbed with ``partial_fit`` and discarded.
"""

from __future__ import annotations

import json
from numbers import Integral, Real
from pathlib import Path

import numpy as np
import torch
from sklearn.base import BaseEstimator, ClassifierMixin, TransformerMixin, clone
from sklearn.utils.validation import check_is_fitted

from .._validation import BOOLEAN, NONE, Interval, Options, validate_parameters
from ..mixture import CurvedGaussianMixture, select_n_components

__all__ = ["DTWAligner", "LifelongSkillLearner", "SkillRecognizer"]


def _as_demos(demos, name: str = "demos") -> list[np.ndarray]:
    """A list of finite 2-D float arrays (T_i, D) from a list or an (n, T, D) array."""
    if isinstance(demos, torch.Tensor):
        demos = demos.detach().cpu().numpy()
    if isinstance(demos, np.ndarray):
        if demos.ndim != 3:
            raise ValueError(f"{name} must be a list of (T_i, D) arrays or an (n, T, D) array; got an array of "
                             f"shape {demos.shape}.")
        demos = list(demos)
    if not isinstance(demos, (list, tuple)) or len(demos) == 0:
        raise ValueError(f"{name} must be a non-empty list of (T_i, D) arrays.")
    out = []
    for i, demo in enumerate(demos):
        demo = np.asarray(demo.detach().cpu().numpy() if isinstance(demo, torch.Tensor) else demo, dtype=np.float64)
        if demo.ndim != 2 or demo.shape[0] < 2:
            raise ValueError(f"{name}[{i}] must be a (T, D) array with T >= 2; got shape {demo.shape}.")
        if not np.isfinite(demo).all():
            raise ValueError(f"{name}[{i}] contains NaN or infinity; clean or drop that demonstration.")
        out.append(demo)
    widths = {demo.shape[1] for demo in out}
    if len(widths) != 1:
        raise ValueError(f"{name} have different widths {sorted(widths)}; every demo must have the same D.")
    return out


class DTWAligner(TransformerMixin, BaseEstimator):
    """Align demonstrations to a reference demo with dynamic time warping (tslearn).

    Parameters
    ----------
    reference : "first", "medoid" or int, default="first"
        The reference demo: the first, the one with the smallest total DTW distance to the others,
        or an index.
    sakoe_chiba_radius : int or None, default=None
        Sakoe–Chiba band of the warping path (None: unconstrained).
    time_step : float or None, default=None
        Seconds between the reference's samples (e.g. 1/60 for 60 Hz); None: normalised time in [0, 1].
    add_time : bool, default=True
        Prepend the reference's time stamps as column 0.

    Attributes
    ----------
    reference_ : ndarray of shape (T_ref, D)
    reference_index_ : int
    time_ : ndarray of shape (T_ref,)
    n_features_in_ : int
    """

    _parameter_constraints = {
        "sakoe_chiba_radius": [NONE, Interval(Integral, 1, None, closed="left")],
        "time_step": [NONE, Interval(Real, 0, None, closed="neither")],
        "add_time": [BOOLEAN],
    }

    def __init__(self, reference="first", *, sakoe_chiba_radius=None, time_step=None, add_time=True):
        self.reference = reference
        self.sakoe_chiba_radius = sakoe_chiba_radius
        self.time_step = time_step
        self.add_time = add_time

    def _path(self, reference, demo):
        from tslearn.metrics import dtw_path

        if self.sakoe_chiba_radius is None:
            return dtw_path(reference, demo)
        return dtw_path(reference, demo, global_constraint="sakoe_chiba", sakoe_chiba_radius=self.sakoe_chiba_radius)

    def fit(self, demos, y=None):
        """Choose the reference demo.

        Parameters
        ----------
        demos : list of (T_i, D) arrays or (n, T, D) array
        y : ignored
        """
        validate_parameters(self)
        demos = _as_demos(demos)
        if self.reference == "first":
            index = 0
        elif self.reference == "medoid":
            distances = np.zeros((len(demos), len(demos)))
            for i in range(len(demos)):
                for j in range(i + 1, len(demos)):
                    distances[i, j] = distances[j, i] = self._path(demos[i], demos[j])[1]
            index = int(distances.sum(axis=1).argmin())
        elif isinstance(self.reference, (int, np.integer)) and not isinstance(self.reference, bool):
            if not 0 <= self.reference < len(demos):
                raise ValueError(f"reference={self.reference} is not a demo index; there are {len(demos)} demos.")
            index = int(self.reference)
        else:
            raise ValueError(f"reference must be 'first', 'medoid' or a demo index; got {self.reference!r}.")
        self.reference_index_ = index
        self.reference_ = demos[index]
        steps = len(self.reference_)
        self.time_ = np.linspace(0.0, 1.0, steps) if self.time_step is None else np.arange(steps) * self.time_step
        self.n_features_in_ = self.reference_.shape[1]
        return self

    def align(self, demo) -> np.ndarray:
        """One demo on the reference's time stamps: the mean of its samples matched to each step.

        Returns
        -------
        ndarray of shape (T_ref, D)
        """
        check_is_fitted(self)
        demo = np.asarray(demo.detach().cpu().numpy() if isinstance(demo, torch.Tensor) else demo, dtype=np.float64)
        if demo.ndim != 2 or demo.shape[0] < 2:
            raise ValueError(f"demo must be a (T, D) array with T >= 2; got shape {demo.shape}.")
        if not np.isfinite(demo).all():
            raise ValueError("demo contains NaN or infinity; clean or drop that demonstration.")
        if demo.shape[1] != self.n_features_in_:
            raise ValueError(f"demo has {demo.shape[1]} features, but DTWAligner was fitted on {self.n_features_in_}.")
        path, _ = self._path(self.reference_, demo)
        path = np.asarray(path)
        sums = np.zeros_like(self.reference_)
        counts = np.zeros(len(self.reference_))
        np.add.at(sums, path[:, 0], demo[path[:, 1]])
        np.add.at(counts, path[:, 0], 1.0)
        return sums / counts[:, None]

    def transform(self, demos):
        """Align every demo; returns an array of shape (n, T_ref, [1 +] D)."""
        check_is_fitted(self)
        demos = _as_demos(demos)
        if demos[0].shape[1] != self.n_features_in_:
            raise ValueError(f"demos have {demos[0].shape[1]} features, but DTWAligner was fitted on "
                             f"{self.n_features_in_}.")
        aligned = np.stack([self.align(demo) for demo in demos])
        if self.add_time:
            time = np.broadcast_to(self.time_[None, :, None], aligned.shape[:2] + (1,))
            aligned = np.concatenate([time, aligned], axis=2)
        return aligned


class SkillRecognizer(ClassifierMixin, BaseEstimator):
    """One mixture per skill; a demo is the skill under which it is most likely (Eqs. 7.1–7.2).

    Parameters
    ----------
    mixture : estimator, default=CurvedGaussianMixture(3, random_state=0)
        Cloned for each skill (any torchcgmm mixture).
    reject_threshold : float or None, default=None
        A demo whose best mean log-likelihood per sample is below this is rejected.
    reject_label : default=-1
        The label predicted for rejected demos.

    Attributes
    ----------
    classes_ : ndarray
    models_ : dict of label to fitted mixture
    """

    _parameter_constraints = {"reject_threshold": [NONE, Interval(Real, None, None, closed="neither")]}

    def __init__(self, mixture=None, *, reject_threshold=None, reject_label=-1):
        self.mixture = mixture
        self.reject_threshold = reject_threshold
        self.reject_label = reject_label

    def fit(self, demos, y):
        """Fit one mixture per skill on its stacked demos.

        Parameters
        ----------
        demos : list of (T_i, D) arrays or (n, T, D) array
        y : array-like of shape (n,)
            Skill labels.
        """
        validate_parameters(self)
        demos = _as_demos(demos)
        labels = np.asarray(y)
        if labels.shape != (len(demos),):
            raise ValueError(f"y must hold one label per demo: {len(demos)} demos, labels of shape {labels.shape}.")
        mixture = CurvedGaussianMixture(3, random_state=0) if self.mixture is None else self.mixture
        self.classes_ = np.unique(labels)
        self.models_ = {}
        for label in self.classes_:
            members = [demo for demo, l in zip(demos, labels) if l == label]
            self.models_[label] = clone(mixture).fit(np.concatenate(members))
        self.n_features_in_ = demos[0].shape[1]
        return self

    def score_matrix(self, demos) -> np.ndarray:
        """Total log-likelihood ``Σ_t log G(x_t | Θ_m)`` of every demo under every skill (Eq. 7.1).

        Returns
        -------
        ndarray of shape (n_demos, n_skills)
        """
        check_is_fitted(self)
        demos = _as_demos(demos)
        lengths = np.array([len(demo) for demo in demos])
        stacked = np.concatenate(demos)
        starts = np.concatenate([[0], np.cumsum(lengths)])
        scores = np.empty((len(demos), len(self.classes_)))
        for column, label in enumerate(self.classes_):
            per_sample = np.asarray(self.models_[label].score_samples(stacked))
            scores[:, column] = np.add.reduceat(per_sample, starts[:-1])
        return scores

    def predict_proba(self, demos) -> np.ndarray:
        """Posterior over skills with a uniform prior: softmax of the score matrix rows."""
        scores = self.score_matrix(demos)
        scores = scores - scores.max(axis=1, keepdims=True)
        probabilities = np.exp(scores)
        return probabilities / probabilities.sum(axis=1, keepdims=True)

    def predict(self, demos) -> np.ndarray:
        """The most likely skill of each demo (Eq. 7.2), or ``reject_label`` below the threshold."""
        demos_list = _as_demos(demos)
        scores = self.score_matrix(demos_list)
        labels = self.classes_[scores.argmax(axis=1)]
        if self.reject_threshold is not None:
            mean = scores.max(axis=1) / np.array([len(demo) for demo in demos_list])
            labels = np.where(mean < self.reject_threshold, self.reject_label, labels.astype(object)).astype(object)
        return labels

    def score(self, demos, y, sample_weight=None) -> float:
        """Recognition accuracy (a classifier: cross-validation stratifies by skill)."""
        return float(np.average(self.predict(demos) == np.asarray(y), weights=sample_weight))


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
            if logger is not None and hasattr(logger, "scoped"):  # each skill logs under its own path
                model.set_params(logger=logger.scoped(f"skills/{label}"))
            joint = aligned.reshape(-1, aligned.shape[-1])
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
        from ..io import save

        check_is_fitted(self)
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        manifest = {"skills": [], "history": self.history_}
        for i, (label, (aligner, model)) in enumerate(self.skills_.items()):
            save(model, directory / f"skill_{i}.tcgmm")
            np.save(directory / f"skill_{i}_reference.npy", aligner.reference_)
            entry = {"label": label.item() if hasattr(label, "item") else label, "aligner": aligner.get_params()}
            if label in getattr(self, "bic_", {}):
                entry["bic"] = {str(k): v for k, v in self.bic_[label].items()}
            manifest["skills"].append(entry)
        (directory / "library.json").write_text(json.dumps(manifest, indent=2))
        return directory

    @classmethod
    def load(cls, directory) -> "LifelongSkillLearner":
        """Read a library written by :meth:`save`."""
        from ..io import load

        directory = Path(directory)
        manifest_path = directory / "library.json"
        if not manifest_path.is_file():
            raise ValueError(f"{directory} holds no skill library (no library.json); write one with save().")
        try:
            manifest = json.loads(manifest_path.read_text())
            entries = manifest["skills"]
            if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
                raise TypeError("'skills' must be a list of objects")
            for index, entry in enumerate(entries):
                for key in ("label", "aligner"):
                    if key not in entry:
                        raise KeyError(f"skills[{index}] has no {key!r}")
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
            learner.skills_[entry["label"]] = (aligner, load(model))
        return learner
