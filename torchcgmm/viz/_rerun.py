"""Rerun logging of every stage (estimators, demonstrations, mixtures, references, the robot) and reading .rrd files back."""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import numpy as np
import torch
from sklearn.utils.validation import check_is_fitted

from .._arrays import tensor_view, wrap_public_methods
from ..kernels.curved import curved_map_inverse

log = logging.getLogger(__name__)


def _rerun():
    try:
        import rerun
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError("Rerun logging needs rerun-sdk: pip install 'torchcgmm[viz]' (or pip install rerun-sdk).") from exc
    return rerun


def _numpy(value) -> np.ndarray:
    return value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value, dtype=float)


@tensor_view
def component_curves(mixture, n_points: int = 48, width: float = 2.0):
    """Each component's curved principal axis and its ``width``-σ outline in the plane of its first two
    axes, mapped back to data space with f⁻¹ (Eq. 3.11); a Gaussian component is the flat case a = 0.

    Parameters
    ----------
    mixture : fitted CurvedGaussianMixture, GaussianMixture or FuzzyGaussianMixture
    n_points : int
    width : float

    Returns
    -------
    axes : ndarray of shape (K, n_points, d)
    outlines : ndarray of shape (K, n_points, d)
    """
    check_is_fitted(mixture)  # (an unfitted CGMM has no curvatures_ and read as a flat mixture)
    if not (isinstance(n_points, (int, np.integer)) and n_points >= 2):
        raise ValueError(f"n_points must be an int >= 2; got {n_points!r}.")
    if hasattr(mixture, "curvatures_"):
        centers, rotations = _numpy(mixture.centers_), _numpy(mixture.rotations_)
        variances, curvatures = _numpy(mixture.variances_), _numpy(mixture.curvatures_)
    else:
        covariances = _numpy(mixture._full_covariances()) if hasattr(mixture, "_full_covariances") \
            else _numpy(mixture.covariances_)
        values, vectors = np.linalg.eigh(covariances)
        variances, rotations = values[:, ::-1], np.swapaxes(vectors[:, :, ::-1], 1, 2)
        centers, curvatures = _numpy(mixture.means_), np.zeros_like(variances)
    K, d = centers.shape
    sd = np.sqrt(np.maximum(variances, 0.0))
    t = np.linspace(-width, width, n_points)
    theta = np.linspace(0, 2 * np.pi, n_points)

    def inverse(z):  # z (K, n, d) → x (K, n, d): the kernel's f⁻¹ on (n, K, d)
        parameters = (torch.as_tensor(np.ascontiguousarray(value)) for value in (centers, rotations, curvatures))
        return curved_map_inverse(torch.as_tensor(z).transpose(0, 1), *parameters).transpose(0, 1).numpy()

    z_axis = np.zeros((K, n_points, d))
    z_axis[..., 0] = t[None] * sd[:, :1]
    z_outline = np.zeros((K, n_points, d))
    z_outline[..., 0] = width * np.cos(theta)[None] * sd[:, :1]
    if d > 1:
        z_outline[..., 1] = width * np.sin(theta)[None] * sd[:, 1:2]
    axes, outlines = inverse(z_axis), inverse(z_outline)
    if getattr(mixture, "feature_scale_", None) is not None:  # a model fitted with standardize=True
        mean, scale = _numpy(mixture.feature_mean_), _numpy(mixture.feature_scale_)
        axes, outlines = axes * scale + mean, outlines * scale + mean
    return axes, outlines


#: The entity-path root of one skill's stages (see the table in :mod:`torchcgmm.viz`).
SKILL_ROOT = "skills/{label}"


def skill_entity(label, *parts: str) -> str:
    """The entity path of a skill's stage, e.g. ``skill_entity("BO", "em", "log_likelihood")`` is
    ``"skills/BO/em/log_likelihood"`` (the paths of the table in :mod:`torchcgmm.viz`)."""
    return "/".join([SKILL_ROOT.format(label=label), *(part.strip("/") for part in parts)])


class RerunLogger:
    """Log torchcgmm stages to Rerun.

    Parameters
    ----------
    path : str or path, optional
        Write a ``.rrd`` file there (parents created).
    spawn : bool
        Also stream to a Rerun viewer started for this recording.
    application_id : str
    prefix : str
        Entity-path prefix for what the estimator hooks log (see :meth:`scoped`).

    Examples
    --------
    >>> logger = RerunLogger("run.rrd")                                   # doctest: +SKIP
    >>> CurvedGaussianMixture(3, logger=logger.scoped("skills/BO")).fit(X)  # doctest: +SKIP
    """

    def __init__(self, path=None, *, spawn: bool = False, application_id: str = "torchcgmm", prefix: str = ""):
        rr = _rerun()
        self.path = None if path is None else Path(path)
        self.prefix = prefix.strip("/")
        self._rr = rr
        self._stream = rr.RecordingStream(application_id)
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        if spawn and sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            log.warning("No display for a Rerun viewer (DISPLAY is not set): logging to %s only.", self.path)
            spawn = False
        if spawn:
            # Start a viewer, then stream to it and (when a path is given) to the file as well.
            self._stream.spawn(connect=False)
            sinks = [rr.GrpcSink()] + ([rr.FileSink(str(self.path))] if self.path is not None else [])
            self._stream.set_sinks(*sinks)
        elif self.path is not None:
            self._stream.save(str(self.path))
        self._counters: dict = {}

    # Loggers are shared, never copied (sklearn.clone deep-copies parameters).
    def __deepcopy__(self, memo):
        return self

    def __repr__(self) -> str:
        return f"RerunLogger(path={str(self.path) if self.path else None!r}, prefix={self.prefix!r})"

    def scoped(self, prefix: str) -> "RerunLogger":
        """A view of the same recording whose estimator hooks log under ``prefix``."""
        view = object.__new__(RerunLogger)
        view.__dict__.update(self.__dict__)
        view.prefix = "/".join(p for p in (self.prefix, prefix.strip("/")) if p)
        return view

    def for_skill(self, label) -> "RerunLogger":
        """:meth:`scoped` to the skill's entity root (:data:`SKILL_ROOT`): what a pipeline stage
        hands each skill's estimator, so that the stage builds no entity path itself."""
        return self.scoped(skill_entity(label))

    def _entity(self, *parts) -> str:
        return "/".join(p.strip("/") for p in (self.prefix, *parts) if p)

    def _time(self, timeline: str, value: int) -> None:
        self._stream.set_time(timeline, sequence=int(value))

    def _untimed(self) -> None:
        for timeline in ("em_iteration", "incremental_sample", "robot_step"):
            self._stream.disable_timeline(timeline)

    def log(self, entity: str, archetype) -> None:
        """Log any Rerun archetype at ``prefix/entity``."""
        self._stream.log(self._entity(entity), archetype)

    # ------------------------------------------------------------------ estimator hooks
    def log_em_iteration(self, estimator, iteration: int, log_likelihood: float) -> None:
        """Called by the mixtures' fit loop after every E-step."""
        key = ("em", self.prefix)
        step = self._counters.get(key, 0)
        self._counters[key] = step + 1
        self._time("em_iteration", step)
        self._stream.log(self._entity("em/log_likelihood"), self._rr.Scalars(float(log_likelihood)))

    def log_partial_fit(self, estimator, n_samples_seen: int, log_likelihood: float) -> None:
        """Called by ``partial_fit`` with the batch's mean log-likelihood under the updated model."""
        self._time("incremental_sample", n_samples_seen)
        self._stream.log(self._entity("incremental/log_likelihood"), self._rr.Scalars(float(log_likelihood)))

    # ------------------------------------------------------------------ stages
    def log_demos(self, kind: str, demos, dims=(0, 1, 2)) -> None:
        """Hand paths of demos ``[(T_i, D)]`` under ``demos/{kind}/{i}`` (columns ``dims``)."""
        self._untimed()
        for i, demo in enumerate(demos):
            self.log(f"demos/{kind}/{i}", self._rr.LineStrips3D([_numpy(demo)[:, list(dims)]]))

    def log_mixture(self, mixture, dims=(0, 1, 2)) -> None:
        """Each component's curved axis and iso-density outline, projected on ``dims``."""
        self._untimed()
        axes, outlines = component_curves(mixture)
        self.log("model/axes", self._rr.LineStrips3D(list(axes[..., list(dims)])))
        self.log("model/outlines", self._rr.LineStrips3D(list(outlines[..., list(dims)])))

    def log_score_matrix(self, scores, row_labels, column_labels) -> None:
        """The recognition score matrix ``(n_demos, n_skills)`` and its labels."""
        self._untimed()
        scores = _numpy(scores)
        self.log("recognition/scores", self._rr.Tensor(scores, dim_names=["demo", "skill"]))
        text = "demo labels: " + ", ".join(map(str, row_labels)) + "\n\nskills: " + ", ".join(map(str, column_labels))
        self.log("recognition/labels", self._rr.TextDocument(text))

    def log_reference(self, hand, elbow=None) -> None:
        """The regressed (CGMR) hand path ``(T, 3)`` and optionally the elbow path."""
        self._untimed()
        self.log("reference/hand", self._rr.LineStrips3D([_numpy(hand)]))
        if elbow is not None:
            self.log("reference/elbow", self._rr.LineStrips3D([_numpy(elbow)]))

    def log_robot(self, skeleton, ee_target, ee_achieved, elbow_target, elbow_achieved, errors: dict) -> None:
        """Per time step on the ``robot_step`` timeline: the skeleton ``(T, J, 3)``, targets vs
        achieved points ``(T, 3)`` and the IK errors ``{name: (T,)}``."""
        skeleton, ee_target, ee_achieved = _numpy(skeleton), _numpy(ee_target), _numpy(ee_achieved)
        elbow_target, elbow_achieved = _numpy(elbow_target), _numpy(elbow_achieved)
        errors = {name: _numpy(value) for name, value in errors.items()}
        rr = self._rr
        for step in range(len(skeleton)):
            self._time("robot_step", step)
            self.log("robot/skeleton", rr.LineStrips3D([skeleton[step]]))
            self.log("robot/ee_target", rr.Points3D(ee_target[step][None], colors=[[255, 80, 80]]))
            self.log("robot/ee_achieved", rr.Points3D(ee_achieved[step][None], colors=[[80, 255, 80]]))
            self.log("robot/elbow_target", rr.Points3D(elbow_target[step][None], colors=[[255, 160, 0]]))
            self.log("robot/elbow_achieved", rr.Points3D(elbow_achieved[step][None], colors=[[0, 160, 255]]))
            for name, value in errors.items():
                self.log(f"robot/errors/{name}", rr.Scalars(float(value[step])))

    def flush(self) -> None:
        self._stream.flush()

    def close(self) -> None:
        """Flush and finish the file (a viewer that cannot be reached is reported, not raised)."""
        try:
            self._stream.flush()
        except RuntimeError as exc:
            log.warning("Rerun could not deliver to every sink (%s); the file sink is kept.", exc)
        self._stream.disconnect()


def read_rrd_entities(path) -> dict:
    """``{entity path: number of rows}`` of a ``.rrd`` file (Rerun's RrdReader)."""
    from rerun.chunk import RrdReader

    counts: dict = {}
    for chunk in RrdReader(str(path)).stream():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts


wrap_public_methods(RerunLogger)  # fitted arrays read as tensors inside (torchcgmm/_arrays.py)
