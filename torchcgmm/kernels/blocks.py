"""Scratch memory and reductions for the blocks of a pass over the samples.

The passes of the EM (:mod:`torchcgmm.kernels.em`, :mod:`torchcgmm.kernels.frame_statistics`,
:func:`torchcgmm.kernels.curved.curved_log_prob_expanded`) walk the rows in blocks and reduce
``(m, rows)`` products to a few numbers per component. Why each helper exists, with its timings,
is in docs/design_measurements.md, "Reused block buffers".
"""

from __future__ import annotations

import threading

import torch

_BLOCK_BUFFERS = threading.local()


def block_buffer(like: torch.Tensor, n_rows: int, n_columns: int, role: str) -> torch.Tensor:
    """A contiguous ``(n_rows, n_columns)`` scratch tensor for one block of a pass over the samples.

    The blocks of every pass write their large temporaries into the same memory (``out=`` and
    in-place operations), one buffer per ``role`` (the call site), dtype and device, per thread,
    grown to the largest block asked for: a fresh buffer of a few MiB is page-faulted in on
    first touch, at a cost that can exceed the arithmetic done on it
    (docs/design_measurements.md, "Reused block buffers"). The buffers kept are bounded by the
    blocks' size (:data:`torchcgmm.kernels.em.BLOCK_ELEMENTS` numbers each). Its values are
    whatever was left: the caller overwrites them, and must not hold the view past the block
    (nor nest two uses of one role).
    """
    buffers = getattr(_BLOCK_BUFFERS, "buffers", None)
    if buffers is None:
        buffers = _BLOCK_BUFFERS.buffers = {}
    key = (role, like.dtype, like.device)
    size = n_rows * n_columns
    memory = buffers.get(key)
    if memory is None or memory.numel() < size:
        memory = buffers[key] = like.new_empty(size)
    return memory[:size].view(n_rows, n_columns)


#: Rows per batch of :func:`weighted_column_sums`.
REDUCTION_BATCH_ROWS = 1024


def weighted_column_sums(weights: torch.Tensor, columns: torch.Tensor) -> torch.Tensor:
    """``weights @ columns`` for ``(m, n)`` weights and ``(n, c)`` columns with ``n ≫ m, c``.

    On the CPU, as a batched product over blocks of :data:`REDUCTION_BATCH_ROWS` rows summed
    afterwards: one GEMM with a long inner dimension and an output of a few numbers (the passes'
    ``Σ_n w_kn x_n``) uses the cores poorly (docs/design_measurements.md, "Reused block
    buffers"). Other devices take the plain product.

    Parameters
    ----------
    weights : torch.Tensor of shape (m, n)
        Unit stride along ``n``.
    columns : torch.Tensor of shape (n, c)
        Unit stride along ``n`` or along ``c``.

    Returns
    -------
    torch.Tensor of shape (m, c)
    """
    n = weights.shape[1]
    batches = n // REDUCTION_BATCH_ROWS
    if batches < 2 or weights.device.type != "cpu":
        return weights @ columns
    head = batches * REDUCTION_BATCH_ROWS
    total = torch.bmm(weights[:, :head].unflatten(1, (batches, REDUCTION_BATCH_ROWS)).transpose(0, 1),
                      columns[:head].unflatten(0, (batches, REDUCTION_BATCH_ROWS))).sum(dim=0)
    if head < n:
        total.addmm_(weights[:, head:], columns[head:])
    return total


def row_dots(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``Σ_n a_mn b_mn`` of two ``(m, n)`` tensors: the products into a reused block buffer, then
    their row sums; one row as a ``(1, n) × (n, 1)`` product (a dot product, which uses the cores
    better there). Both avoid ``torch.linalg.vecdot``'s fresh ``(m, n)`` temporary, and the
    product-then-sum beats the batched ``(1, n) × (n, 1)`` products at two rows and more
    (docs/design_measurements.md, "Reused block buffers").

    Returns
    -------
    torch.Tensor of shape (m,)
    """
    if a.shape[0] == 1:
        return torch.bmm(a[:, None, :], b[:, :, None]).view(-1)
    return torch.mul(a, b, out=block_buffer(a, a.shape[0], a.shape[1], "row dots")).sum(dim=1)
