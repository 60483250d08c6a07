"""Data-parallel fitting on ``torch.distributed`` (gloo on the CPU, NCCL on GPUs).

When a process group is initialised, :meth:`BaseMixture.fit` runs inside :func:`collective`:
every sum over samples in the kernels (membership sums, moments, curved-space moments, hard
partition counts, the log-likelihood) goes through :func:`reduce_sum`, an all-reduce, so each
rank holding a shard of the rows computes the EM of the union of the shards. Initialisation is
agreed too: k-means++ draws from the same generator on every rank over the all-gathered
per-sample weights (one scalar per sample), candidate rows are shared by all-reduce, and Lloyd's
steps are all-reduced sums, so the result equals the single-process fit on the rows concatenated
in rank order (up to the order of floating-point summation).

Outside :func:`collective` every helper is the identity and costs nothing.
"""

from __future__ import annotations

import contextlib
import contextvars

import torch
import torch.distributed as dist

_ACTIVE: contextvars.ContextVar = contextvars.ContextVar("torchcgmm_collective", default=None)


class _AllReduceSum(torch.autograd.Function):
    """All-reduce (sum) whose backward all-reduces the incoming gradient (see ``Collective.sum``)."""

    @staticmethod
    def forward(ctx, tensor, group):
        ctx.group = group
        out = tensor.detach().clone().contiguous()
        torch.distributed.all_reduce(out, group=group)
        return out

    @staticmethod
    def backward(ctx, grad):
        grad = grad.detach().clone().contiguous()
        torch.distributed.all_reduce(grad, group=ctx.group)
        return grad, None


class Collective:
    """The process group a fit runs on, with the reductions the kernels need."""

    def __init__(self, group=None):
        self.group = group
        self.rank = dist.get_rank(group)
        self.world_size = dist.get_world_size(group)
        # NCCL moves only CUDA tensors; gloo works on the CPU.
        backend = str(dist.get_backend(group)).lower()
        self.device = torch.device("cuda", torch.cuda.current_device()) if backend == "nccl" else torch.device("cpu")

    def sum(self, tensor: torch.Tensor) -> torch.Tensor:
        """Sum over ranks. Differentiable: a loss computed identically on every rank from sums
        must be backpropagated divided by ``world_size`` and the parameter gradients then summed
        with :meth:`sum_gradients` (this makes direct and reduced paths both count once)."""
        if tensor.requires_grad:
            return _AllReduceSum.apply(tensor, self.group)
        out = tensor.clone().contiguous()
        torch.distributed.all_reduce(out, group=self.group)
        return out

    def sum_gradients(self, parameters) -> None:
        for parameter in parameters:
            if parameter.grad is not None:
                torch.distributed.all_reduce(parameter.grad, group=self.group)

    def extreme(self, tensor: torch.Tensor, op: str) -> torch.Tensor:
        out = tensor.detach().to(self.device, copy=True).contiguous()
        reduce_op = torch.distributed.ReduceOp.MAX if op == "max" else torch.distributed.ReduceOp.MIN
        torch.distributed.all_reduce(out, op=reduce_op, group=self.group)
        return out.to(tensor.device)

    def sizes(self, n_local: int, device=None) -> list:
        """Row counts of every rank, in rank order."""
        local = torch.tensor([n_local], dtype=torch.long, device=self.device)
        gathered = [torch.zeros_like(local) for _ in range(self.world_size)]
        torch.distributed.all_gather(gathered, local, group=self.group)
        return [int(g.item()) for g in gathered]

    def gather(self, values: torch.Tensor) -> torch.Tensor:
        """Concatenate a per-row vector ``(n_local,)`` over ranks (rank order)."""
        sizes = self.sizes(values.shape[0])
        padded = torch.zeros(max(sizes), dtype=values.dtype, device=self.device)
        padded[: values.shape[0]] = values.to(self.device)
        gathered = [torch.zeros_like(padded) for _ in range(self.world_size)]
        torch.distributed.all_gather(gathered, padded, group=self.group)
        return torch.cat([g[:n] for g, n in zip(gathered, sizes)]).to(values.device)


def active() -> Collective | None:
    """The collective of the fit in progress, or None."""
    return _ACTIVE.get() or None


@contextlib.contextmanager
def collective(group=None):
    """Run the enclosed fit data-parallel on ``group`` (default: the world)."""
    token = _ACTIVE.set(Collective(group))
    try:
        yield _ACTIVE.get()
    finally:
        _ACTIVE.reset(token)


@contextlib.contextmanager
def local():
    """Fit on this process's data only, even when a ``torch.distributed`` group is initialised."""
    token = _ACTIVE.set(False)
    try:
        yield
    finally:
        _ACTIVE.reset(token)


def distributed_requested() -> bool:
    """Whether a fit should start a collective: a process group is initialised, no collective is
    running and :func:`local` is not in force."""
    return (_ACTIVE.get() is None and torch.distributed.is_available() and torch.distributed.is_initialized()
            and torch.distributed.get_world_size() > 1)


def agree(error: BaseException | None) -> None:
    """Raise on every rank if any rank failed (so that no rank waits forever in a collective)."""
    c = active()
    if c is None:
        if error is not None:
            raise error
        return
    flag = torch.tensor([0.0 if error is None else 1.0])
    flags = c.gather(flag)
    if error is not None:
        raise error
    if bool((flags > 0).any()):
        ranks = [i for i, v in enumerate(flags.tolist()) if v > 0]
        raise ValueError(f"The distributed fit stopped: the data on rank(s) {ranks} failed validation "
                         "(see the error raised there).")


def reduce_sum(tensor: torch.Tensor) -> torch.Tensor:
    """Sum over ranks inside a distributed fit; the identity otherwise."""
    c = _ACTIVE.get()
    return c.sum(tensor) if c else tensor


def row_offset(n_local: int, device) -> tuple[int, int]:
    """(global index of this rank's first row, total rows); ``(0, n_local)`` outside a distributed fit."""
    c = _ACTIVE.get()
    if not c:
        return 0, n_local
    sizes = c.sizes(n_local, device)
    return sum(sizes[: c.rank]), sum(sizes)


def global_rows(X: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """Rows ``X_global[indices]`` of the union of the shards (each rank contributes the ones it owns)."""
    c = _ACTIVE.get()
    if not c:
        return X[indices]
    offset, _ = row_offset(X.shape[0], X.device)
    local = indices - offset
    owned = (local >= 0) & (local < X.shape[0])
    rows = X.new_zeros(indices.shape[0], X.shape[1])
    rows[owned] = X[local[owned]]
    return c.sum(rows)


def gather_values(values: torch.Tensor) -> torch.Tensor:
    """A per-row vector of the union of the shards (identity outside a distributed fit)."""
    c = _ACTIVE.get()
    return c.gather(values) if c else values
