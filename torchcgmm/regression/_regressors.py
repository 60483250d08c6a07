"""CGMR, GMR and GMM-GPR: the regressors and their shared base (see the package docstring)."""

from __future__ import annotations

import warnings
from numbers import Integral, Real

import numpy as np
import torch
from sklearn.base import BaseEstimator, RegressorMixin, clone
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
from sklearn.metrics import r2_score
from sklearn.utils.validation import check_is_fitted

from .._arrays import tensor_attributes, wrap_public_methods
from .._validation import (
    BOOLEAN,
    NONE,
    Interval,
    Options,
    check_data,
    check_feature_names,
    to_output,
    user_stacklevel,
    validate_parameters,
)
from ..kernels.regression import RidgeModel, cgmr_predict, gmr_predict, ridge_model
from ..mixture import CurvedGaussianMixture, GaussianMixture


def stack_demonstrations(X):
    """Joint samples from joint data ``(N, d)``, a list of ``(T_i, d)`` demos or an ``(n, T, d)`` array.

    Returns
    -------
    ndarray or torch.Tensor of shape (N, d)
    """
    if isinstance(X, (list, tuple)) and len(X) and np.ndim(X[0]) == 2:
        widths = {np.shape(demo)[1] for demo in X}
        if len(widths) != 1:
            raise ValueError(f"Demonstrations have different widths {sorted(widths)}; every demo must be (T_i, d).")
        if isinstance(X[0], torch.Tensor):
            return torch.cat([torch.as_tensor(demo) for demo in X])
        return np.concatenate([np.asarray(demo, dtype=np.float64) for demo in X])
    if isinstance(X, torch.Tensor) and X.dim() == 3:
        return X.reshape(-1, X.shape[-1])
    if isinstance(X, np.ndarray) and X.ndim == 3:
        return X.reshape(-1, X.shape[-1])
    return X


class _InputDims:
    def is_satisfied_by(self, value) -> bool:
        return isinstance(value, (tuple, list)) and len(value) > 0 and all(
            isinstance(v, Integral) and not isinstance(v, bool) and v >= 0 for v in value
        ) and len(set(value)) == len(value)

    def __str__(self) -> str:
        return "a non-empty tuple of distinct non-negative ints"


class _Estimator:
    def is_satisfied_by(self, value) -> bool:
        return hasattr(value, "fit") and hasattr(value, "get_params")

    def __str__(self) -> str:
        return "an estimator"


MIXTURE = [NONE, _Estimator()]


class _MixtureRegressor(RegressorMixin, BaseEstimator):
    """Shared fit / validation / score of the regressors."""

    _mixture_types: tuple = ()
    _default_mixture = None

    def __init_subclass__(cls, **kwargs):
        # The mixture's fitted arrays read as tensors inside the regressor's methods (torchcgmm/_arrays.py).
        super().__init_subclass__(**kwargs)
        wrap_public_methods(cls, ("location_", "scale_"))

    def _check_mixture(self, mixture):
        if not isinstance(mixture, self._mixture_types):
            names = " or ".join(t.__name__ for t in self._mixture_types)
            raise TypeError(
                f"{type(self).__name__} needs a {names} as mixture; got {type(mixture).__name__}. "
                f"Pass e.g. mixture={self._mixture_types[0].__name__}(n_components=3)."
            )

    def fit(self, X, y=None):
        """Fit the mixture on joint data (or take it as is with ``prefit=True``).

        Two forms. ``fit(X, y)``, scikit-learn's regressor contract: ``X (N, d_in)`` are the inputs,
        ``y (N,)`` or ``(N, d_out)`` the outputs, and the mixture is fitted on ``[X, y]``
        (``input_dims`` is then ignored: the inputs are X's columns). ``fit(X)``: ``X`` is joint
        data, the rows of ``(N, d)`` or a list of ``(T_i, d)`` demonstrations (or an ``(n, T, d)``
        array), and ``input_dims`` names the conditioning columns (time by default).

        Parameters
        ----------
        X : array-like of shape (N, d_in) with ``y``; else (N, d), a list of (T_i, d) arrays, or (n, T, d)
        y : array-like of shape (N,) or (N, d_out), optional

        Returns
        -------
        self
        """
        validate_parameters(self)
        self._single_output = False
        self._joint_form = y is None  # fit(X) on joint data, not fit(X_inputs, y_outputs)
        if not self._joint_form:  # in the regressor form a DataFrame's column names become feature_names_in_
            check_feature_names(self, X, reset=True)
        elif hasattr(self, "feature_names_in_"):  # joint data name no inputs (a refit drops fit(X, y)'s names)
            del self.feature_names_in_
        if y is not None:
            X, y = self._inputs_and_outputs(X, y)
            self.input_dims_ = tuple(range(X.shape[1]))
            X = torch.cat([X, y], dim=1) if isinstance(X, torch.Tensor) else np.concatenate([X, y], axis=1)
        else:
            self.input_dims_ = tuple(self.input_dims)
        mixture = self._default_mixture() if self.mixture is None else self.mixture
        self._check_mixture(mixture)
        if self.prefit:
            check_is_fitted(mixture, msg=(f"prefit=True needs a fitted mixture; {type(mixture).__name__} is not "
                                          "fitted yet. Fit it first or set prefit=False."))
            width = None if X is None else stack_demonstrations(X).shape[-1]
            if width is not None and width != mixture.n_features_in_:  # the data would be ignored, the dimensions wrong
                raise ValueError(f"prefit=True: the mixture was fitted on {mixture.n_features_in_} features but the "
                                 f"data passed to fit have {width} (inputs and outputs together); pass the data the "
                                 "mixture was fitted on, or set prefit=False to fit it on these.")
            self.mixture_ = mixture
            self.location_ = self.scale_ = None
            self._fitted_on_tensor = vars(mixture).get("_fitted_on_tensor", True)
        else:
            joint = stack_demonstrations(X)
            self._fitted_on_tensor = isinstance(joint, torch.Tensor)
            array = joint.detach().cpu().numpy() if isinstance(joint, torch.Tensor) else np.asarray(joint, dtype=np.float64)
            if self.standardize and array.ndim == 2 and len(array) > 1:
                location, scale = array.mean(axis=0), array.std(axis=0)
                scale = np.where(scale > 0, scale, 1.0)
                array = (array - location) / scale
                # Kept as tensors, read in the namespace of fit's input (torchcgmm/_arrays.py).
                self.location_, self.scale_ = torch.as_tensor(location), torch.as_tensor(scale)
                joint = torch.as_tensor(array) if isinstance(joint, torch.Tensor) else array
            else:
                self.location_ = self.scale_ = None
            self.mixture_ = clone(mixture).fit(joint)
        self._fold_mixture_units()
        n_features = self.mixture_.n_features_in_
        if max(self.input_dims_) >= n_features or len(self.input_dims_) >= n_features:
            raise ValueError(
                f"input_dims={tuple(self.input_dims_)} do not fit data with {n_features} features: every index "
                f"must be below {n_features} and at least one dimension must remain as output."
            )
        self.n_joint_features_ = n_features
        self.n_features_in_ = len(self.input_dims_)  # the columns predict takes
        self.n_outputs_ = n_features - len(self.input_dims_)
        self.n_iter_ = int(getattr(self.mixture_, "n_iter_", 1))  # the mixture's EM iterations
        return self

    def _fold_mixture_units(self) -> None:
        """A mixture fitted with ``standardize=True`` works on its data standardised: fold its units
        into the regressor's (``location_``, ``scale_``), through which queries and predictions map."""
        mean = getattr(self.mixture_, "feature_mean_", None)
        scale = getattr(self.mixture_, "feature_scale_", None)
        if mean is None or scale is None or (not bool((mean != 0).any()) and not bool((scale != 1).any())):
            return
        mean, scale = (torch.as_tensor(value).detach().to("cpu", torch.float64) for value in (mean, scale))
        if self.location_ is None:
            self.location_, self.scale_ = mean, scale
        else:
            self.location_, self.scale_ = self.location_ + self.scale_ * mean, self.scale_ * scale

    def _inputs_and_outputs(self, X, y):
        """``fit(X, y)``'s inputs ``(N, d_in)`` and outputs ``(N, d_out)``, checked like any data."""
        name = type(self).__name__
        as_tensor = isinstance(X, torch.Tensor)
        dtype = X.dtype if as_tensor and X.is_floating_point() else torch.float64
        device = X.device if as_tensor else torch.device("cpu")
        X, _ = check_data(X, estimator_name=name, device=device, dtype=dtype, min_samples=2)
        if not isinstance(y, torch.Tensor) and not hasattr(y, "toarray"):
            y = np.asarray(y)
        if getattr(y, "ndim", 2) == 1:
            self._single_output = True
            y = y[:, None] if isinstance(y, torch.Tensor) else np.asarray(y)[:, None]
        y, _ = check_data(y, estimator_name=name, device=device, dtype=dtype, name="y")
        if len(y) != len(X):
            raise ValueError(f"{name}.fit: X has {len(X)} rows but y has {len(y)}; pass one output row per input row.")
        if as_tensor:
            return X, y
        return X.cpu().numpy(), y.cpu().numpy()

    def _queries(self, T):
        check_is_fitted(self)
        reference = getattr(self.mixture_, "weights_")
        dtype = reference.dtype if isinstance(reference, torch.Tensor) else torch.float64
        device = reference.device if isinstance(reference, torch.Tensor) else torch.device("cpu")
        one_input = len(self.input_dims_) == 1 and getattr(self, "_joint_form", True)
        if isinstance(T, (list, tuple)):
            T = np.asarray(T)  # check_data names what is wrong with it (complex, ragged, ...)
        if one_input and isinstance(T, (np.ndarray, torch.Tensor)) and T.ndim == 1:
            # The joint form with one conditioning column (time): a 1-D T is n queries.
            T = T[:, None] if isinstance(T, torch.Tensor) else np.asarray(T, dtype=np.float64)[:, None]
        check_feature_names(self, T, reset=False)
        T, info = check_data(T, estimator_name=type(self).__name__, device=device, dtype=dtype,
                             n_features=len(self.input_dims_), name="X")
        if self.location_ is not None:
            inputs = list(self.input_dims_)
            T = (T - torch.as_tensor(self.location_[inputs], dtype=dtype, device=device)) / torch.as_tensor(
                self.scale_[inputs], dtype=dtype, device=device)
        return T, info

    def _outputs(self, T, mean, cov, info, return_cov: bool):
        """Checked predictions in the data's units and the caller's type: ``mean`` (and ``cov``)."""
        self._check_predictions(T, mean)
        mean, cov = self._unscale(mean, cov)
        if getattr(self, "_single_output", False):  # fitted with a 1-D y: predictions are 1-D too
            mean, cov = mean[:, 0], None if cov is None else cov[:, 0, 0]
        if return_cov:
            return to_output(mean, info), to_output(cov, info)
        return to_output(mean, info)

    def _check_predictions(self, T, mean) -> None:
        """Refuse queries so far from the training inputs that the component weights overflow."""
        bad = ~torch.isfinite(mean).all(dim=-1)
        if bool(bad.any()):
            row = int(bad.nonzero()[0])
            raise ValueError(
                f"{type(self).__name__}.predict: query row {row} (T = {T[row].tolist()} in the fitted units) is too far "
                f"outside the training inputs for any component to keep a finite weight ({int(bad.sum())} such rows). "
                "Query within (or near) the range the mixture was fitted on.")

    def _unscale(self, mean, cov=None):
        """Map standardised outputs (and covariances) back to the data's units."""
        if self.location_ is None:
            return mean, cov
        outputs = [i for i in range(self.n_joint_features_) if i not in set(self.input_dims_)]
        location = torch.as_tensor(self.location_[outputs], dtype=mean.dtype, device=mean.device)
        scale = torch.as_tensor(self.scale_[outputs], dtype=mean.dtype, device=mean.device)
        mean = mean * scale + location
        if cov is not None:
            cov = cov * (scale[:, None] * scale[None, :])
        return mean, cov

    def _split(self, X, y):
        if y is not None:
            return X, y
        X = stack_demonstrations(X)
        X = X.detach().cpu().numpy() if isinstance(X, torch.Tensor) else np.asarray(X, dtype=np.float64)
        outputs = [i for i in range(X.shape[1]) if i not in set(self.input_dims_)]
        return X[:, list(self.input_dims_)], X[:, outputs]

    def score(self, X, y=None):
        """R² of the predicted outputs: on joint data ``X`` (``y=None``) or on ``(T=X, S=y)``."""
        check_is_fitted(self)
        T, S = self._split(X, y)
        prediction = self.predict(T)
        prediction = prediction.detach().cpu().numpy() if isinstance(prediction, torch.Tensor) else prediction
        S = S.detach().cpu().numpy() if isinstance(S, torch.Tensor) else np.asarray(S)
        return float(r2_score(S, prediction))

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.target_tags.required = False  # fit(X) takes joint data
        tags.target_tags.single_output = True
        tags.target_tags.multi_output = True
        tags.input_tags.allow_nan = False
        return tags


wrap_public_methods(_MixtureRegressor, ("location_", "scale_"))


class GMR(_MixtureRegressor):
    """Gaussian mixture regression (Calinon 2007; ``docs/concepts.md``, "Regression") on a flat mixture.

    Parameters
    ----------
    mixture : torchcgmm.GaussianMixture, optional
        Default ``GaussianMixture(3, random_state=0)``. Full covariances are needed (a diagonal
        mixture is converted).
    input_dims : tuple of int, default=(0,)
        The conditioning dimensions (time by default); the others are predicted.
    prefit : bool, default=False
        Use ``mixture`` as it was fitted: ``fit(None)``, or ``fit`` on data of the mixture's width
        (not refitted; another width is an error).
    standardize : bool, default=True
        Fit the mixture on z-scored joint data and map predictions back (ignored with
        ``prefit=True``). GMR's EM is affine-equivariant but its k-means initialisation is not, so
        the fit can differ; see :class:`CGMR` for when z-scoring hurts.
    covariance : {"exact", "calinon"}, default="exact"
        Which predictive covariance ``predict(..., return_cov=True)`` returns.

    Attributes
    ----------
    mixture_ : the fitted mixture (on standardised data when ``standardize``)
    location_, scale_ : ndarray or torch.Tensor of shape (d,), or None
        The standardisation of the joint data (in the namespace of ``fit``'s input), composed with
        the mixture's own units where it was fitted with ``standardize=True``.
    input_dims_ : tuple of int
        The joint data's input columns (``input_dims``, or X's columns with ``fit(X, y)``).
    n_features_in_ : int
        The columns ``predict`` takes (the inputs).
    feature_names_in_ : ndarray of shape (n_features_in_,), object
        With ``fit(X, y)`` on a DataFrame ``X``, its column names (checked by ``predict``, as in
        scikit-learn); absent otherwise, and for joint data.
    n_joint_features_ : int
        The joint dimension d the mixture was fitted on.
    n_outputs_ : int
    n_iter_ : int
        The mixture's EM iterations.
    """

    _parameter_constraints = {
        "mixture": MIXTURE,
        "input_dims": [_InputDims()],
        "prefit": [BOOLEAN],
        "standardize": [BOOLEAN],
        "covariance": [Options(frozenset({"exact", "calinon"}))],
    }
    _mixture_types = (GaussianMixture,)

    @staticmethod
    def _default_mixture():
        return GaussianMixture(3, random_state=0)

    def __init__(self, mixture=None, *, input_dims=(0,), prefit=False, standardize=True, covariance="exact"):
        self.mixture = mixture
        self.input_dims = input_dims
        self.prefit = prefit
        self.standardize = standardize
        self.covariance = covariance

    def predict(self, X, return_cov=False):
        """Conditional mean (and covariance) of the outputs given the inputs.

        Parameters
        ----------
        X : array-like or torch.Tensor of shape (n, n_features_in_)
            The inputs (with ``fit(X)`` on joint data: the ``input_dims`` columns, e.g. time).
        return_cov : bool

        Returns
        -------
        mean : (n, d_out)
        covariance : (n, d_out, d_out), if ``return_cov``
        """
        T, info = self._queries(X)
        m = self.mixture_
        mean, cov, _ = gmr_predict(T, m.weights_, m.means_, m._full_covariances(), self.input_dims_,
                                   self.covariance if return_cov else None)
        return self._outputs(T, mean, cov, info, return_cov)


class CGMR(_MixtureRegressor):
    """Curved Gaussian mixture regression (thesis Alg. 5, Eqs. 7.3–7.14; ``docs/concepts.md``, "Regression").

    For each query and component, the conditional maximum of the curved component (its ridge
    point) is found in closed form by default (``solver="exact"``); the prediction is their
    weighted sum.

    Parameters
    ----------
    mixture : torchcgmm.CurvedGaussianMixture, optional
        Default ``CurvedGaussianMixture(3, random_state=0)``.
    input_dims : tuple of int, default=(0,)
    prefit : bool, default=False
        Use ``mixture`` as it was fitted: ``fit(None)``, or ``fit`` on data of the mixture's width
        (not refitted; another width is an error).
    standardize : bool, default=True
        Fit the mixture on z-scored joint data and map predictions back (ignored with
        ``prefit=True``). A CGMM is not invariant to anisotropic scaling: on LASA (time in [0, 1],
        positions in mm) the curved axes otherwise follow space rather than time
        (docs/design_measurements.md). Z-scoring hurts where a column is nearly constant: its noise becomes a unit-variance
        direction that the mixture spends components on. Arm states (a hand coordinate or a
        quaternion component that barely moves) are such data: fit them in their own units, as
        the skill-transfer learner does (``docs/results/robot.md``).
    weighting : {"laplace", "moments", "prior", "thesis"}, default="laplace"
        ``"thesis"``: ω ∝ N_c(x̂) (Eq. 7.13); ``"prior"``: ω ∝ π N_c(x̂); ``"laplace"``:
        ω ∝ π N_c(x̂) |H|^(-½) (2π)^(d_out/2), which equals GMR exactly when the curvatures are
        0 (tested); ``"moments"``: ω ∝ π N(t | μ_k,t, Σ_k,tt) with each component's exact mean
        and covariance (:func:`~torchcgmm.kernels.curved_mean_and_covariance`), GMR's weight of
        the moment-matched Gaussian, smoother in t than the Laplace weight of a bent component.
        Why the default departs from the thesis, and when "moments" helps: ``docs/concepts.md``,
        "Regression".
    solver : {"exact", "newton"}, default="exact"
        ``"exact"``: the ridge point in closed form (:func:`~torchcgmm.kernels.regression.curved_ridge_exact`:
        for a fixed principal coordinate the problem is a constrained quadratic, and the profiled
        cost is a quartic whose stationary points are a cubic's roots), the global optimum for every
        query. ``"newton"``: a batched damped Newton search
        (:func:`~torchcgmm.kernels.regression.curved_ridge`), which can stop in a local minimum.
    max_iter : int, default=50
        Newton iterations (``solver="newton"``).
    tol : float, default=1e-10

    Attributes
    ----------
    mixture_, input_dims_, n_features_in_, n_joint_features_, n_outputs_ : as for :class:`GMR`
    n_iter_ : int
        EM iterations of the fitted mixture (``max_iter`` bounds the Newton solver's iterations per
        query; ``predict`` warns, with a ``ConvergenceWarning``, when some hit it).
    """

    _parameter_constraints = {
        "mixture": MIXTURE,
        "input_dims": [_InputDims()],
        "prefit": [BOOLEAN],
        "standardize": [BOOLEAN],
        "weighting": [Options(frozenset({"laplace", "moments", "prior", "thesis"}))],
        "solver": [Options(frozenset({"exact", "newton"}))],
        "max_iter": [Interval(Integral, 1, None, closed="left")],
        "tol": [Interval(Real, 0.0, None, closed="left")],
    }
    _mixture_types = (CurvedGaussianMixture,)

    @staticmethod
    def _default_mixture():
        return CurvedGaussianMixture(3, random_state=0)

    def __init__(self, mixture=None, *, input_dims=(0,), prefit=False, standardize=True, weighting="laplace",
                 solver="exact", max_iter=50, tol=1e-10):
        self.mixture = mixture
        self.input_dims = input_dims
        self.prefit = prefit
        self.standardize = standardize
        self.weighting = weighting
        self.solver = solver
        self.max_iter = max_iter
        self.tol = tol

    def predict(self, X, return_cov=False):
        """Reference outputs for the inputs ``T`` (Alg. 5).

        Parameters
        ----------
        X : array-like or torch.Tensor of shape (n, n_features_in_)
            The inputs (with ``fit(X)`` on joint data: the ``input_dims`` columns, e.g. time).
        return_cov : bool
            Also return the Laplace covariance mixture.

        Returns
        -------
        mean : (n, d_out)
        covariance : (n, d_out, d_out), if ``return_cov``
        """
        T, info = self._queries(X)
        m = self.mixture_
        # The ridge points are ~150 small elementwise operations (computed in place, so never
        # differentiable): inference mode spares their autograd bookkeeping; the outputs are copied
        # out of it, so they are ordinary tensors.
        with torch.inference_mode():
            mean, cov, _, converged = cgmr_predict(
                T, m.weights_, m.centers_, m.rotations_, m.variances_, m.curvatures_, self.input_dims_,
                weighting=self.weighting, solver=self.solver, max_iter=self.max_iter, tol=self.tol,
                return_cov=return_cov, model=self._ridge_model() if self.solver == "exact" else None,
            )
        mean, cov = mean.clone(), None if cov is None else cov.clone()
        unconverged = int((~converged).sum()) if self.solver == "newton" else 0  # the closed form always converges
        if unconverged:
            warnings.warn(f"CGMR.predict: {unconverged} (query, component) ridge searches hit max_iter={self.max_iter} "
                          f"before tol={self.tol:g}; their last iterate is used. Raise max_iter or use "
                          "solver='exact' (closed form).", ConvergenceWarning, stacklevel=user_stacklevel())
        return self._outputs(T, mean, cov, info, return_cov)


    def fit(self, X, y=None):
        super().fit(X, y)
        self._ridge_cache = self._ridge_entry()
        return self

    def __setstate__(self, state):
        # An unpickled (or deep-copied) mixture has new tensors with restarted versions: the kept
        # ridge model would never match them again, and every predict would recompute it.
        super().__setstate__(state)
        if "_ridge_cache" in self.__dict__ and hasattr(self, "mixture_"):
            with tensor_attributes():
                self._ridge_cache = self._ridge_entry()

    def _ridge_entry(self) -> tuple:
        """The mixture's parameter tensors, their versions, and :func:`~torchcgmm.kernels.regression.ridge_model`."""
        m = self.mixture_
        parameters = (m.centers_, m.rotations_, m.variances_, m.curvatures_)
        with torch.no_grad():
            model = ridge_model(*parameters, self.input_dims_)
        return parameters, tuple(value._version for value in parameters), model

    def _ridge_model(self) -> RidgeModel:
        """The query-independent part of the ridge, as ``fit`` kept it while the mixture's parameters
        are the same tensors, unmodified (the entry holds the tensors themselves, so no other tensor
        can take their identity); recomputed, and not kept, after a ``partial_fit`` of the mixture
        or an assignment to one of its parameters or into one."""
        m = self.mixture_
        parameters = (m.centers_, m.rotations_, m.variances_, m.curvatures_)
        cached = getattr(self, "_ridge_cache", None)
        if (cached is not None and all(old is new for old, new in zip(cached[0], parameters))
                and cached[1] == tuple(value._version for value in parameters)):
            return cached[2]
        return self._ridge_entry()[2]


class GMMGPR(_MixtureRegressor):
    """The GMM-GPR baseline of thesis Ch. 8.3: a Gaussian process on the flat mixture's centres.

    The GP (scikit-learn's ``GaussianProcessRegressor``, constant × RBF + white-noise kernel,
    normalised targets) is fitted on the component means: inputs their ``input_dims`` parts,
    targets the rest.

    Parameters
    ----------
    mixture : torchcgmm.GaussianMixture, optional
    input_dims : tuple of int, default=(0,)
    prefit : bool, default=False
        Use ``mixture`` as it was fitted: ``fit(None)``, or ``fit`` on data of the mixture's width
        (not refitted; another width is an error).
    standardize : bool, default=True
        As for :class:`GMR`.
    """

    _parameter_constraints = {"mixture": MIXTURE, "input_dims": [_InputDims()], "prefit": [BOOLEAN],
                              "standardize": [BOOLEAN]}
    _mixture_types = (GaussianMixture,)

    @staticmethod
    def _default_mixture():
        return GaussianMixture(3, random_state=0)

    def __init__(self, mixture=None, *, input_dims=(0,), prefit=False, standardize=True):
        self.mixture = mixture
        self.input_dims = input_dims
        self.prefit = prefit
        self.standardize = standardize

    def fit(self, X, y=None):
        super().fit(X, y)
        means = self.mixture_.means_.detach().cpu().numpy()
        outputs = [i for i in range(means.shape[1]) if i not in set(self.input_dims_)]
        kernel = ConstantKernel() * RBF() + WhiteKernel(noise_level=1e-3)
        self.gpr_ = GaussianProcessRegressor(kernel=kernel, normalize_y=True, n_restarts_optimizer=2, random_state=0)
        self.gpr_.fit(means[:, list(self.input_dims_)], means[:, outputs])
        return self

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        # A GP through the K component means: it cannot fit generic data well (scikit-learn's R² > 0.5
        # check does not apply), only the trajectories it was built for.
        tags.regressor_tags.poor_score = True
        return tags

    def predict(self, X):
        """GP posterior mean at the inputs ``X (n, n_features_in_)``; returns (n, d_out)."""
        T_tensor, info = self._queries(X)
        mean = torch.as_tensor(np.asarray(self.gpr_.predict(T_tensor.cpu().numpy())), dtype=T_tensor.dtype)
        mean, _ = self._unscale(mean.reshape(len(T_tensor), -1))
        return to_output(mean[:, 0] if getattr(self, "_single_output", False) else mean, info)
