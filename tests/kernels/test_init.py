"""Seeded k-means++ and k-means."""

import torch
from sklearn.cluster import KMeans
from sklearn.metrics import adjusted_rand_score

from torchcgmm.kernels import kmeans, kmeans_blocks, kmeans_plusplus, kmeans_plusplus_blocks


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


def test_blocks_give_the_in_memory_seeding_and_clustering(blobs):
    """One k-means for data in memory and out of core: over uneven blocks of shuffled rows the
    seeding picks the same rows, and Lloyd ends at the same centres and labels."""
    X = torch.tensor(blobs)[torch.randperm(600, generator=torch.Generator().manual_seed(1))]
    weights = torch.rand(600, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    blocks = lambda: (X[:7], X[7:250], X[250:251], X[251:])  # noqa: E731
    for seed in range(3):
        centers, indices = kmeans_plusplus(X, 4, torch.Generator().manual_seed(seed), weights)
        block_centers, block_indices = kmeans_plusplus_blocks(blocks, 4, torch.Generator().manual_seed(seed), weights)
        assert torch.equal(indices, block_indices) and torch.equal(centers, block_centers)
        centers, labels = kmeans(X, 4, torch.Generator().manual_seed(seed), weights)
        block_centers, block_labels = kmeans_blocks(blocks, 4, torch.Generator().manual_seed(seed), weights)
        assert torch.equal(labels, block_labels)
        torch.testing.assert_close(block_centers, centers, rtol=1e-12, atol=1e-12)


def test_an_integer_weight_draws_like_that_many_repeated_rows_in_any_order(blobs):
    """The k-means++ draws run over the rows in an order of their values (canonical_order), so the
    same seed picks the same centres from weighted rows, shuffled, as from the rows repeated."""
    from torchcgmm.kernels.init import canonical_order, weighted_draw

    X = torch.tensor(blobs[::20])  # 30 rows
    counts = torch.randint(0, 4, (len(X),), generator=torch.Generator().manual_seed(0))
    repeated = X.repeat_interleave(counts, dim=0)
    shuffle = torch.randperm(len(X), generator=torch.Generator().manual_seed(1))
    weighted, weights = X[shuffle], counts[shuffle].to(torch.float64)
    for seed in range(5):
        a = weighted_draw(weights, torch.Generator().manual_seed(seed), 50, canonical_order(lambda: (weighted,)))
        b = weighted_draw(torch.ones(len(repeated), dtype=torch.float64), torch.Generator().manual_seed(seed), 50,
                          canonical_order(lambda: (repeated,)))
        assert torch.equal(weighted[a], repeated[b])
        assert bool((weights[a] > 0).all())  # a zero weight is never drawn
        centers, _ = kmeans_plusplus(weighted, 3, torch.Generator().manual_seed(seed), weights)
        centers_repeated, _ = kmeans_plusplus(repeated, 3, torch.Generator().manual_seed(seed))
        assert torch.equal(centers, centers_repeated)


def _reference_lloyd(X, weights, centers, max_iter=100, tol=1e-4):
    """Lloyd's iterations as a plain one-hot GEMM, the textbook form kmeans_blocks computes."""
    from torchcgmm.kernels import squared_distances

    threshold = tol * X.var(dim=0, unbiased=False).mean()
    labels = squared_distances(X, centers).argmin(dim=1)
    for _ in range(max_iter):
        one_hot = torch.nn.functional.one_hot(labels, centers.shape[0]).to(X.dtype) * weights[:, None]
        counts = one_hot.sum(dim=0)
        updated = torch.where(counts[:, None] > 0, (one_hot.T @ X) / counts.clamp_min(1e-300)[:, None], centers)
        shift = (updated - centers).square().sum()
        centers = updated
        labels = squared_distances(X, centers).argmin(dim=1)
        if bool(shift <= threshold):
            break
    return centers, labels


def test_lloyd_matches_the_one_hot_reference_over_blocked_reductions():
    """The centre sums are row reductions over blocks (kernels.blocks.weighted_column_sums, engaged
    from 2,048 rows), not one GEMM: same labels as the textbook one-hot update, centres within the
    sums' rounding."""
    generator = torch.Generator().manual_seed(0)
    means = 4.0 * torch.randn(8, 5, generator=generator, dtype=torch.float64)
    X = means[torch.randint(0, 8, (6000,), generator=generator)] + torch.randn(6000, 5, generator=generator,
                                                                               dtype=torch.float64)
    for weights in (None, torch.rand(6000, generator=generator, dtype=torch.float64) + 0.5):
        for seed in range(3):
            seeds, _ = kmeans_plusplus(X, 8, torch.Generator().manual_seed(seed), weights)
            centers, labels = kmeans(X, 8, torch.Generator().manual_seed(seed), weights)
            reference_centers, reference_labels = _reference_lloyd(
                X, torch.ones(6000, dtype=torch.float64) if weights is None else weights, seeds)
            assert torch.equal(labels, reference_labels)
            # Two summation orders of at most N terms, each below max|x| in magnitude: the worst-case
            # bound of recursive summation (N ε max|x| on a mean), whatever the machine's rounding.
            bound = X.shape[0] * torch.finfo(X.dtype).eps * float(X.abs().max())
            assert float((centers - reference_centers).abs().max()) <= bound


def test_kept_row_norms_give_the_same_distances():
    from torchcgmm.kernels import squared_distances

    generator = torch.Generator().manual_seed(1)
    X = torch.randn(3000, 4, generator=generator, dtype=torch.float64)
    centers = torch.randn(6, 4, generator=generator, dtype=torch.float64)
    kept = X.square().sum(dim=1, keepdim=True)
    assert torch.equal(squared_distances(X, centers, kept), squared_distances(X, centers))
