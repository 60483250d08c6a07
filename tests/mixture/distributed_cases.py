"""Models and data of the distributed-fit test (imported by the test and by its torchrun worker)."""

import numpy as np

from torchcgmm import CurvedGaussianMixture, GaussianMixture
from torchcgmm.datasets import load_bent_clusters

CASES = {
    "gmm": lambda: GaussianMixture(3, random_state=0, max_iter=40, tol=0.0),
    "gmm_kmeanspp_diag": lambda: GaussianMixture(3, covariance_type="diag", init_params="k-means++", random_state=1,
                                                 max_iter=30),
    "cgmm_profile": lambda: CurvedGaussianMixture(3, random_state=0, max_iter=25),
    "cgmm_thesis": lambda: CurvedGaussianMixture(3, frame_update="thesis", init_covariance="global", random_state=0,
                                                 max_iter=25),
    "gmm_random_init": lambda: GaussianMixture(2, init_params="random", random_state=2, max_iter=20),
    "cgmm_em_opt": lambda: CurvedGaussianMixture(3, algorithm="em_opt", random_state=0, max_iter=30),
    "cgmm_subsampled": lambda: CurvedGaussianMixture(2, random_state=0, max_iter=8),
    # The units (mean and spread of every column) are all-reduced: a rank's own would differ.
    "cgmm_standardized": lambda: CurvedGaussianMixture(3, random_state=0, max_iter=25, standardize=True),
    # The search on samples with its pauses: the frames' noise counts all ranks' rows.
    "cgmm_samples_paused": lambda: CurvedGaussianMixture(3, frame_statistics="samples", random_state=0, max_iter=10,
                                                         tol=0.0, n_iter_no_change=None),
}


def case_data(name: str) -> np.ndarray:
    X, _ = load_bent_clusters()
    if name == "cgmm_subsampled":  # more rows than the profile search's 8192-sample cap
        rng = np.random.default_rng(0)
        return np.concatenate([X + rng.normal(scale=0.05, size=X.shape) for _ in range(10)])
    if name == "cgmm_samples_paused":  # round blobs (settled frames), more rows than the 8192-row subsample
        rng = np.random.default_rng(3)
        return 12.0 * np.eye(3)[rng.integers(0, 3, size=9000)] + rng.normal(size=(9000, 3))
    if name == "cgmm_standardized":
        return X * np.array([100.0, 1.0])
    if name.startswith("gmm"):
        rng = np.random.default_rng(1)
        centers = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 1.0], [0.0, 5.0, -1.0]])
        return np.concatenate([c + rng.standard_normal((300, 3)) for c in centers])
    return X
