"""Eigen-decomposition with continuity of the axes' order and sign (thesis Eq. 3.9; docs/concepts.md, "Estimation").

``R_k`` has the eigenvectors as rows. Without a previous rotation they are sorted by eigenvalue,
largest first, and each row's sign is fixed deterministically (its entry of largest magnitude is
positive). When a rotation is re-estimated, each previous axis is matched to the new eigenvector
it is most aligned with (order continuity) and that eigenvector's sign is flipped to agree with
it (sign continuity), so that a curvature ``a_k`` keeps its meaning between iterations.

Order continuity matters: on a strongly bent cluster the variance across the bend
(``a² Var(u_1²)``) can exceed the variance along the principal axis, and re-sorting by eigenvalue
would swap the curved axis for the bending one (docs/design_measurements.md, "Frame continuity").
"""

from __future__ import annotations

import torch


def sorted_eigh(matrices: torch.Tensor):
    """Eigenvalues (descending) and eigenvectors as rows of symmetric matrices.

    Parameters
    ----------
    matrices : torch.Tensor of shape (K, d, d)

    Returns
    -------
    eigenvalues : torch.Tensor of shape (K, d)
        Largest first.
    rotations : torch.Tensor of shape (K, d, d)
        Row ``j`` is the eigenvector of eigenvalue ``j``; sign canonical (see module docstring).
    """
    eigenvalues, eigenvectors = torch.linalg.eigh(matrices)
    eigenvalues = eigenvalues.flip(-1)
    rotations = eigenvectors.flip(-1).mT
    return eigenvalues, canonical_signs(rotations)


def canonical_signs(rotations: torch.Tensor) -> torch.Tensor:
    """Flip each row so that its entry of largest magnitude is positive.

    Parameters
    ----------
    rotations : torch.Tensor of shape (K, d, d)

    Returns
    -------
    torch.Tensor of shape (K, d, d)
    """
    largest = rotations.abs().argmax(dim=-1, keepdim=True)
    signs = torch.gather(rotations, -1, largest).sign()
    signs = torch.where(signs == 0, torch.ones_like(signs), signs)
    return rotations * signs


def align_signs(rotations: torch.Tensor, previous: torch.Tensor) -> torch.Tensor:
    """Flip each row of ``rotations`` to point the same way as the same row of ``previous``.

    Parameters
    ----------
    rotations, previous : torch.Tensor of shape (K, d, d)

    Returns
    -------
    torch.Tensor of shape (K, d, d)
    """
    agreement = (rotations * previous).sum(dim=-1, keepdim=True)
    return torch.where(agreement < 0, -rotations, rotations)


def match_axes(rotations: torch.Tensor, previous: torch.Tensor, values: torch.Tensor | None = None):
    """Reorder the rows of ``rotations`` to follow ``previous`` and align their signs.

    Greedy matching on ``|cos|``: the best-aligned (previous, new) pair is fixed first, then the
    best among the remaining rows, ``d`` times (a loop over dimensions, batched over components).

    Parameters
    ----------
    rotations, previous : torch.Tensor of shape (K, d, d)
    values : torch.Tensor of shape (K, d), optional
        Per-row values (eigenvalues) permuted alongside.

    Returns
    -------
    rotations : torch.Tensor of shape (K, d, d)
    values : torch.Tensor of shape (K, d) or None
    """
    n_components, n_features, _ = rotations.shape
    similarity = (previous @ rotations.mT).abs()
    order = torch.empty(n_components, n_features, dtype=torch.long, device=rotations.device)
    batch = torch.arange(n_components, device=rotations.device)
    for _ in range(n_features):
        flat = similarity.reshape(n_components, -1).max(dim=1).indices
        previous_index = torch.div(flat, n_features, rounding_mode="floor")
        new_index = flat % n_features
        order[batch, previous_index] = new_index
        similarity[batch, previous_index, :] = -1.0
        similarity[batch, :, new_index] = -1.0
    permuted = torch.gather(rotations, 1, order[:, :, None].expand(-1, -1, n_features))
    if values is not None:
        values = torch.gather(values, 1, order)
    return align_signs(permuted, previous), values


def continuous_rotations(
    covariances: torch.Tensor,
    previous: torch.Tensor | None = None,
    keep: torch.Tensor | None = None,
    match: bool = True,
):
    """Rotations from covariance matrices with axis order and sign continuity.

    Parameters
    ----------
    covariances : torch.Tensor of shape (K, d, d)
    previous : torch.Tensor of shape (K, d, d), optional
        The rotations of the previous iteration.
    keep : torch.Tensor of shape (K,), bool, optional
        Components whose previous rotation is kept as is (e.g. fewer than d + 1 points).
    match : bool
        Follow ``previous``'s axis order and signs; False sorts by eigenvalue (for the first
        update after an initialisation whose frames are not yet component-specific).

    Returns
    -------
    eigenvalues : torch.Tensor of shape (K, d)
        In the order of the returned rows.
    rotations : torch.Tensor of shape (K, d, d)
    """
    eigenvalues, rotations = sorted_eigh(covariances)
    if previous is not None:
        if match:
            rotations, eigenvalues = match_axes(rotations, previous, eigenvalues)
        if keep is not None:
            rotations = torch.where(keep[:, None, None], previous, rotations)
    return eigenvalues, rotations
