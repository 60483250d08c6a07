"""Skill recognition by total log-likelihood under one mixture per skill (thesis Eqs. 7.1–7.2)."""

from __future__ import annotations

import warnings
from numbers import Real

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.utils.validation import check_is_fitted

from .._arrays import wrap_public_methods
from .._validation import NONE, InstanceOf, Interval, validate_parameters
from ..mixture import CurvedGaussianMixture, MixedScaleWarning
from ._alignment import DTWAligner
from ._demonstrations import _as_demos


class SkillRecognizer(ClassifierMixin, BaseEstimator):
    """One mixture per skill; a demo is the skill under which it is most likely (Eqs. 7.1–7.2).

    Parameters
    ----------
    mixture : estimator, default=CurvedGaussianMixture(3, random_state=0)
        Cloned for each skill (any torchcgmm mixture).
    aligner : DTWAligner or None, default=None
        Cloned for each skill and fitted on that skill's demos, so that each skill keeps its own
        reference (thesis §6.3: "for individual skill, ... an instance of human demonstration as
        the reference template"); a demo is aligned to every skill's reference before it is scored
        under that skill. None: the demos come aligned (for example from a ``DTWAligner`` before it
        in a pipeline, which aligns every skill to one shared reference: a reference of another
        shape warps a demo into plateaus, docs/design_measurements.md, "Recognition with one
        reference per skill").
    reject_threshold : float or None, default=None
        A demo whose best mean log-likelihood per sample is below this is rejected.
    reject_label : default=-1
        The label predicted for rejected demos.

    Attributes
    ----------
    classes_ : ndarray
    models_ : dict of label to fitted mixture
    aligners_ : dict of label to fitted DTWAligner
        With ``aligner``: each skill's aligner (empty without).
    """

    _parameter_constraints = {"aligner": [NONE, InstanceOf(DTWAligner, "torchcgmm.pipeline.DTWAligner")],
                              "reject_threshold": [NONE, Interval(Real, None, None, closed="neither")]}

    def __init__(self, mixture=None, *, aligner=None, reject_threshold=None, reject_label=-1):
        self.mixture = mixture
        self.aligner = aligner
        self.reject_threshold = reject_threshold
        self.reject_label = reject_label

    def fit(self, demos, y):
        """Fit one mixture per skill on its stacked demos.

        Parameters
        ----------
        demos : list of (T_i, D) arrays or (n, T, D) array
            Aligned demos, or raw ones with ``aligner``.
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
        self.models_, self.aligners_ = {}, {}
        for label in self.classes_:
            members = [demo for demo, l in zip(demos, labels) if l == label]
            if self.aligner is not None:
                self.aligners_[label] = clone(self.aligner).fit(members)
                members = list(self.aligners_[label].transform(members))
            with warnings.catch_warnings():
                # Skills are fitted in their states' own units, as LifelongSkillLearner fits them
                # (standardising turns near-constant columns into unit-variance noise; pass a mixture
                # with standardize=True to standardise): the mixture's advice does not apply here.
                warnings.simplefilter("ignore", MixedScaleWarning)
                self.models_[label] = clone(mixture).fit(np.concatenate(members))
        self.n_features_in_ = demos[0].shape[1]
        return self

    def score_matrix(self, demos) -> np.ndarray:
        """Total log-likelihood ``Σ_t log G(x_t | Θ_m)`` of every demo under every skill (Eq. 7.1).

        With ``aligner``, a demo is first aligned to skill m's reference (``T_m`` steps), and its
        total there is counted in the demo's own length ``T``: ``(T / T_m) Σ_t log G(x_t | Θ_m)``,
        so that skills whose references differ in length compare per sample.

        Returns
        -------
        ndarray of shape (n_demos, n_skills)
        """
        check_is_fitted(self)
        demos = _as_demos(demos)
        lengths = np.array([len(demo) for demo in demos])
        scores = np.empty((len(demos), len(self.classes_)))
        if self.aligners_:  # each skill's own reference
            for column, label in enumerate(self.classes_):
                aligned = self.aligners_[label].transform(demos)
                per_sample = np.asarray(self.models_[label].score_samples(aligned.reshape(-1, aligned.shape[-1])))
                scores[:, column] = per_sample.reshape(len(demos), -1).mean(axis=1) * lengths
            return scores
        stacked = np.concatenate(demos)
        starts = np.concatenate([[0], np.cumsum(lengths)])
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


wrap_public_methods(SkillRecognizer)  # fitted arrays read as tensors inside (torchcgmm/_arrays.py)
