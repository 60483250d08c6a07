"""Seeded k-means++ and k-means."""

import torch
from sklearn.cluster import KMeans
from sklearn.metrics import adjusted_rand_score

from torchcgmm.kernels import kmeans, kmeans_plusplus


def test_same_seed_gives_identical_centres(blobs):
    X = torch.tensor(blobs)
    a, ia = kmeans_plusplus(X, 3, torch.Generator().manual_seed(3))
    b, ib = kmeans_plusplus(X, 3, torch.Generator().manual_seed(3))
    assert torch.equal(a, b) and torch.equal(ia, ib)
    assert len(set(ia.tolist())) == 3


def test_kmeans_agrees_with_scikit_learn_on_separated_clusters(blobs):
    X = torch.tensor(blobs)
    _, labels = kmeans(X, 3, torch.Generator().manual_seed(0))
    reference = KMeans(3, n_init=10, random_state=0).fit_predict(blobs)
    assert adjusted_rand_score(reference, labels.numpy()) == 1.0


def test_zero_weight_samples_are_never_chosen(blobs):
    X = torch.tensor(blobs)
    weights = torch.zeros(len(X), dtype=torch.float64)
    weights[:200] = 1.0
    for seed in range(5):
        _, indices = kmeans_plusplus(X, 3, torch.Generator().manual_seed(seed), weights)
        assert bool((indices < 200).all())
