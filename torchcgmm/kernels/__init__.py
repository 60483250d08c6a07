"""Pure, batched torch kernels: no state, no Python loops over samples or components.

Import torch alone. Every function documents its shapes and the thesis equation it implements.
"""

from .curved import (
    bend,
    curved_log_prob,
    curved_log_prob_expanded,
    curved_map,
    curved_map_inverse,
    local_coordinates,
    unbend,
)
from .curved_em import (
    fit_curved_gaussians,
    full_em_m_step,
    optimization_step,
    optimize_frames,
    profile_log_likelihood,
)
from .em import (
    CurvedMoments,
    Moments,
    curved_center,
    curved_curvatures,
    curved_moments,
    curved_space_covariance,
    curved_variances,
    gaussian_parameters,
    hard_memberships,
    partition_rotations,
    weighted_moments,
)
from .gaussian import (
    covariances_from_precisions_cholesky,
    gaussian_log_prob,
    precisions_cholesky_from_covariances,
    precisions_cholesky_from_precisions,
)
from .init import kmeans, kmeans_plusplus, squared_distances
from .linalg import align_signs, canonical_signs, continuous_rotations, match_axes, sorted_eigh
from .memberships import log_fuzzy_memberships, log_posterior, memberships
from .quadratic import (
    pack_symmetric,
    quadratic_coefficients,
    quadratic_features,
    quadratic_forms,
    unpack_symmetric,
    use_quadratic_features,
)

__all__ = [
    "align_signs",
    "bend",
    "canonical_signs",
    "continuous_rotations",
    "covariances_from_precisions_cholesky",
    "curved_center",
    "curved_curvatures",
    "curved_log_prob",
    "curved_log_prob_expanded",
    "curved_map",
    "curved_map_inverse",
    "curved_moments",
    "curved_space_covariance",
    "curved_variances",
    "CurvedMoments",
    "fit_curved_gaussians",
    "full_em_m_step",
    "gaussian_log_prob",
    "gaussian_parameters",
    "hard_memberships",
    "kmeans",
    "kmeans_plusplus",
    "match_axes",
    "local_coordinates",
    "log_fuzzy_memberships",
    "log_posterior",
    "memberships",
    "Moments",
    "optimization_step",
    "optimize_frames",
    "pack_symmetric",
    "partition_rotations",
    "precisions_cholesky_from_covariances",
    "precisions_cholesky_from_precisions",
    "profile_log_likelihood",
    "quadratic_coefficients",
    "quadratic_features",
    "quadratic_forms",
    "sorted_eigh",
    "squared_distances",
    "unbend",
    "unpack_symmetric",
    "use_quadratic_features",
    "weighted_moments",
]
