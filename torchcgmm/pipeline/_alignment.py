"""DTW alignment of demonstrations to a reference demo (thesis Ch. 6.3), with tslearn."""

from __future__ import annotations

from numbers import Integral, Real

import numpy as np
import torch
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted

from .._arrays import wrap_public_methods
from .._validation import BOOLEAN, NONE, Interval, Options, validate_parameters
from ._demonstrations import _as_demos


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
        "reference": [Options(frozenset({"first", "medoid"})), Interval(Integral, 0, None, closed="left")],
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

        # The backend named: tslearn infers it from str() of each input otherwise, which formats
        # every number of an array under 1,000 elements (docs/design_measurements.md, "DTW's backend").
        if self.sakoe_chiba_radius is None:
            return dtw_path(reference, demo, be="numpy")
        return dtw_path(reference, demo, global_constraint="sakoe_chiba", sakoe_chiba_radius=self.sakoe_chiba_radius,
                        be="numpy")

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
        else:  # a demo index (the constraints admit nothing else)
            if self.reference >= len(demos):
                raise ValueError(f"reference={self.reference} is not a demo index; there are {len(demos)} demos.")
            index = int(self.reference)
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


wrap_public_methods(DTWAligner)  # fitted arrays read as tensors inside (torchcgmm/_arrays.py)
