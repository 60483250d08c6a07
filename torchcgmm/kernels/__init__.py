"""Pure, batched torch kernels: no state, no Python loops over samples or components.

Import torch alone. Every function documents its shapes and the thesis equation it implements.

**The one ambient input: the distributed context.** The kernels that sum over samples (moments
and their passes in ``em``, the frame statistics, the profile search's line search, k-means and
k-means++ in ``init``) pass every such sum through ``torchcgmm._distributed.reduce_sum`` (and the
k-means++ draws through ``gather_values``). This is by design: it lets one kernel serve the
single-process fit and the data-parallel one, in which every rank holds a shard of the rows and
the estimators run the same code inside ``torchcgmm.distributed``'s ``collective`` context. Outside
that context (the default, and always out of core) each of these calls is the identity and costs
nothing, so the kernels stay pure functions of their arguments. No kernel reads any other
ambient state.
"""

from .curved import (
    CurvedParameters,
    LocalCoordinateMap,
    bend,
    curved_log_prob,
    curved_log_prob_expanded,
    curved_log_prob_local,
    curved_map,
    curved_map_inverse,
    curved_mean_and_covariance,
    local_coordinate_map,
    local_coordinates,
    mapped_local_coordinates,
    unbend,
)
from .curved_em import (
    CurvedMStep,
    FrameSearch,
    fit_curved_gaussians,
    fixed_frame_update,
    frame_closed_form,
    frame_noise,
    full_em_m_step,
    moment_m_step,
    optimization_step,
    optimize_frames,
    profile_log_likelihood,
    reduced_profile,
    refit_minor_axes,
    search_frames,
)
from .em import (
    CurvedMoments,
    FrameMomentSums,
    Moments,
    Passes,
    curved_center,
    curved_curvatures,
    curved_moments,
    curved_space_covariance,
    curved_variances,
    frame_moment_sums,
    gaussian_parameters,
    hard_memberships,
    partition_rotations,
    sample_frame_moments,
    weighted_moments,
)
from .frame_statistics import (
    LocalFrameStatistics,
    MomentFrameStatistics,
    SampleFrameStatistics,
    local_frame_moments,
    local_frame_statistics,
)
from .gaussian import (
    covariances_from_precisions_cholesky,
    gaussian_log_prob,
    precisions_cholesky_from_covariances,
    precisions_cholesky_from_precisions,
)
from .init import RowBlocks, kmeans, kmeans_blocks, kmeans_plusplus, kmeans_plusplus_blocks, squared_distances
from .linalg import align_signs, canonical_signs, continuous_rotations, match_axes, sorted_eigh
from .memberships import log_fuzzy_memberships, log_posterior, log_sum_exp, memberships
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
    "curved_log_prob_local",
    "curved_mean_and_covariance",
    "curved_map",
    "curved_map_inverse",
    "curved_moments",
    "CurvedMStep",
    "curved_space_covariance",
    "curved_variances",
    "CurvedMoments",
    "CurvedParameters",
    "fit_curved_gaussians",
    "fixed_frame_update",
    "frame_closed_form",
    "frame_moment_sums",
    "FrameMomentSums",
    "frame_noise",
    "FrameSearch",
    "full_em_m_step",
    "gaussian_log_prob",
    "gaussian_parameters",
    "hard_memberships",
    "kmeans",
    "kmeans_blocks",
    "kmeans_plusplus",
    "kmeans_plusplus_blocks",
    "local_coordinate_map",
    "local_coordinates",
    "LocalCoordinateMap",
    "mapped_local_coordinates",
    "local_frame_moments",
    "local_frame_statistics",
    "LocalFrameStatistics",
    "log_fuzzy_memberships",
    "log_posterior",
    "log_sum_exp",
    "match_axes",
    "memberships",
    "moment_m_step",
    "MomentFrameStatistics",
    "Moments",
    "RowBlocks",
    "optimization_step",
    "optimize_frames",
    "pack_symmetric",
    "partition_rotations",
    "Passes",
    "precisions_cholesky_from_covariances",
    "precisions_cholesky_from_precisions",
    "profile_log_likelihood",
    "quadratic_coefficients",
    "quadratic_features",
    "quadratic_forms",
    "reduced_profile",
    "refit_minor_axes",
    "sample_frame_moments",
    "SampleFrameStatistics",
    "search_frames",
    "sorted_eigh",
    "squared_distances",
    "unbend",
    "unpack_symmetric",
    "use_quadratic_features",
    "weighted_moments",
]
