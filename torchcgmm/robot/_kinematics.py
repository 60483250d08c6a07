"""Batched kernels of the null-space inverse kinematics (thesis Eqs. 7.15–7.20; ``docs/concepts.md``, "Robot motion").

Every function takes leading batch dimensions ``(...)`` first and works on any device and floating
dtype. Forward kinematics and Jacobians are not computed here: they come from pytorch-kinematics
through :class:`torchcgmm.robot.Sawyer`; these kernels turn them into a joint step.
"""

from __future__ import annotations

import torch


def _pytorch_kinematics():
    """pytorch-kinematics, imported when first needed (the ``robot`` extra)."""
    try:
        import pytorch_kinematics
        import pytorch_kinematics.transforms  # noqa: F401 - the conversions below
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "torchcgmm.robot needs pytorch-kinematics: pip install 'torchcgmm[robot]' "
            "(or pip install pytorch-kinematics)."
        ) from exc
    return pytorch_kinematics


def quaternion_to_rotation(quaternions: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of quaternions ``(w, x, y, z)`` (pytorch-kinematics' ``quaternion_to_matrix``).

    Parameters
    ----------
    quaternions : torch.Tensor of shape (..., 4)
        Any non-zero norm (the conversion divides by it); the sign does not matter.

    Returns
    -------
    torch.Tensor of shape (..., 3, 3)
    """
    return _pytorch_kinematics().transforms.quaternion_to_matrix(quaternions)


def rotation_to_quaternion(rotations: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(w, x, y, z)`` with ``w ≥ 0`` of rotation matrices (pytorch-kinematics'
    ``matrix_to_quaternion``, stable for every rotation including half turns, then
    ``standardize_quaternion``).

    Parameters
    ----------
    rotations : torch.Tensor of shape (..., 3, 3)

    Returns
    -------
    torch.Tensor of shape (..., 4)
    """
    transforms = _pytorch_kinematics().transforms
    return transforms.standardize_quaternion(transforms.matrix_to_quaternion(rotations))


def rotation_error(target: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """Axis-angle vector of ``target · rotationᵀ``: the rotation still to do, in the base frame.

    This is the rotational part of the pose error ż of Eq. 7.16 (docs/concepts.md, "Robot motion"). Its components are the
    orientation errors ``(R_x, R_y, R_z)`` reported per time step (thesis Fig. 8.13).

    Parameters
    ----------
    target, rotation : torch.Tensor of shape (..., 3, 3)

    Returns
    -------
    torch.Tensor of shape (..., 3)
        Angle (radians, in [0, π]) times the unit axis.
    """
    quaternion = rotation_to_quaternion(target @ rotation.mT)
    vector = quaternion[..., 1:]
    sine = vector.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(sine, quaternion[..., :1])
    # angle / sin(angle/2) → 2 as the rotation vanishes; the guard keeps the gradient finite.
    tiny = torch.finfo(quaternion.dtype).tiny ** 0.5
    scale = torch.where(sine > tiny, angle / sine.clamp_min(tiny), torch.full_like(sine, 2.0))
    return vector * scale


def damped_pseudo_inverse(jacobian: torch.Tensor, damping: float | torch.Tensor) -> torch.Tensor:
    """Damped least-squares pseudo-inverse ``Jᵀ (J Jᵀ + λ² I)⁻¹`` (the J⁺ of Eqs. 7.17–7.19).

    Parameters
    ----------
    jacobian : torch.Tensor of shape (..., m, n)
    damping : float or torch.Tensor broadcastable to (...)
        λ ≥ 0. With λ = 0 and full row rank this is the Moore–Penrose inverse; a rank-deficient J
        (the elbow task ``J_W (I − J_E⁺ J_E)`` always is) needs λ > 0.

    Returns
    -------
    torch.Tensor of shape (..., n, m)
    """
    m = jacobian.shape[-2]
    gram = jacobian @ jacobian.mT
    damping = torch.as_tensor(damping, dtype=jacobian.dtype, device=jacobian.device)
    eye = torch.eye(m, dtype=jacobian.dtype, device=jacobian.device)
    gram = gram + (damping**2)[..., None, None] * eye
    # Scale-aware floor so that an exactly singular J with λ = 0 still gives a finite answer.
    floor = torch.finfo(jacobian.dtype).eps * gram.diagonal(dim1=-2, dim2=-1).sum(-1).clamp_min(1.0)
    gram = gram + floor[..., None, None] * eye
    factor = torch.linalg.cholesky(gram)
    return torch.cholesky_solve(jacobian, factor).mT


def null_space_projector(jacobian: torch.Tensor) -> torch.Tensor:
    """The exact projector ``I − J⁺J`` onto the null space of ``J`` (J⁺ the Moore–Penrose inverse).

    For one degree of redundancy (``n = m + 1``, the Sawyer's 6 × 7 J_E) the null space is spanned
    by the generalised cross product of J's rows, ``v_i = (−1)^i det(J without column i)``, so the
    projector is ``v vᵀ / ‖v‖²`` with no inversion at all; other shapes use an SVD. Being exact,
    the secondary task cannot leak into the primary one (a damped ``I − J⁺J`` does: see
    docs/design_measurements.md).
    At a singular J (rank < m) the redundant direction is undefined and the projector is 0.

    Parameters
    ----------
    jacobian : torch.Tensor of shape (..., m, n)

    Returns
    -------
    torch.Tensor of shape (..., n, n)
    """
    m, n = jacobian.shape[-2:]
    if n == m + 1:
        keep = torch.tensor([[j for j in range(n) if j != i] for i in range(n)], device=jacobian.device)
        minors = jacobian[..., keep].movedim(-2, -3)  # (..., n, m, m)
        signs = torch.tensor([(-1.0) ** i for i in range(n)], dtype=jacobian.dtype, device=jacobian.device)
        vector = torch.linalg.det(minors) * signs
        # Hadamard's bound: no minor exceeds the product of the row norms; far below it, J is
        # rank deficient to working precision.
        scale = jacobian.norm(dim=-1).prod(dim=-1)
        norm = vector.norm(dim=-1, keepdim=True)
        regular = norm > 100 * torch.finfo(jacobian.dtype).eps * scale[..., None]
        unit = torch.where(regular, vector / norm.clamp_min(torch.finfo(jacobian.dtype).tiny), torch.zeros_like(vector))
        return unit[..., :, None] * unit[..., None, :]
    _, singular, vh = torch.linalg.svd(jacobian, full_matrices=True)
    tolerance = singular.amax(dim=-1, keepdim=True) * max(m, n) * torch.finfo(jacobian.dtype).eps
    rank_mask = torch.zeros(*jacobian.shape[:-2], n, dtype=jacobian.dtype, device=jacobian.device)
    rank_mask[..., : singular.shape[-1]] = (singular > tolerance).to(jacobian.dtype)
    null_rows = vh * (1 - rank_mask)[..., :, None]
    return null_rows.mT @ null_rows


def null_space_step(
    task_jacobian: torch.Tensor,
    elbow_jacobian: torch.Tensor,
    task_error: torch.Tensor,
    elbow_error: torch.Tensor,
    damping: float,
    null_damping: float,
    use_null_space: bool = True,
) -> torch.Tensor:
    """The joint step φ̇* of Eq. 7.19 (the corrected form; docs/concepts.md, "Robot motion").

    φ̇* = J_E⁺ ż + [J_W N]⁺ (ṗ − J_W J_E⁺ ż),  N = I − J_E⁺ J_E

    The first J_E⁺ is damped (λ = ``damping``); N is the exact null-space projector
    (:func:`null_space_projector`), so the elbow term never disturbs the end-effector; the
    rank-deficient ``J_W N`` is inverted with λ = ``null_damping``.

    Parameters
    ----------
    task_jacobian : torch.Tensor of shape (..., 6, n)
        J_E, the end-effector's geometric Jacobian (linear rows first).
    elbow_jacobian : torch.Tensor of shape (..., 3, n)
        J_W, the linear Jacobian of joint 4's origin.
    task_error : torch.Tensor of shape (..., 6)
        ż: position error then rotation error (axis-angle).
    elbow_error : torch.Tensor of shape (..., 3)
        ṗ = p_W,target − f_W(φ).
    damping, null_damping : float
        λ of the primary and of the secondary pseudo-inverse.
    use_null_space : bool
        ``False`` gives plain damped least squares on the end-effector task.

    Returns
    -------
    torch.Tensor of shape (..., n)
    """
    task_pinv = damped_pseudo_inverse(task_jacobian, damping)
    primary = (task_pinv @ task_error[..., None]).squeeze(-1)
    if not use_null_space:
        return primary
    restricted = elbow_jacobian @ null_space_projector(task_jacobian)
    residual = elbow_error - (elbow_jacobian @ primary[..., None]).squeeze(-1)
    secondary = (damped_pseudo_inverse(restricted, null_damping) @ residual[..., None]).squeeze(-1)
    return primary + secondary


def clip_step(step: torch.Tensor, max_norm: float) -> torch.Tensor:
    """Scale each step down to at most ``max_norm`` (Euclidean, radians).

    Parameters
    ----------
    step : torch.Tensor of shape (..., n)
    max_norm : float

    Returns
    -------
    torch.Tensor of shape (..., n)
    """
    if not max_norm > 0:  # a negative bound would reverse every step
        raise ValueError(f"max_norm must be positive (radians); got {max_norm!r}.")
    norm = step.norm(dim=-1, keepdim=True)
    return step * (max_norm / norm.clamp_min(max_norm))


def interpolate_configurations(known: torch.Tensor, known_index: torch.Tensor, n_steps: int) -> torch.Tensor:
    """Linear interpolation in joint space between solved time steps (warm starts of the rest).

    Parameters
    ----------
    known : torch.Tensor of shape (B, M, n)
        Solutions at the time steps ``known_index`` (increasing, first 0, last ``n_steps − 1``).
    known_index : torch.Tensor of shape (M,), integer
    n_steps : int

    Returns
    -------
    torch.Tensor of shape (B, n_steps, n)
    """
    if known_index.numel() < 2 or bool((known_index[1:] <= known_index[:-1]).any()):
        raise ValueError(f"known_index must hold at least 2 strictly increasing time steps; got {known_index.tolist()}.")
    steps = torch.arange(n_steps, device=known.device)
    right = torch.searchsorted(known_index, steps, right=False).clamp(1, known_index.numel() - 1)
    left = right - 1
    span = (known_index[right] - known_index[left]).to(known.dtype)
    weight = ((steps - known_index[left]).to(known.dtype) / span).clamp(0.0, 1.0)[None, :, None]
    return known[:, left] * (1 - weight) + known[:, right] * weight
