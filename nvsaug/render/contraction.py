"""The scene contraction (mip-NeRF 360, L∞ form) shared by the encoding, the occupancy grid and the losses.

``contract(x) = x`` for ``‖x‖∞ ≤ 1``, else ``(2 − 1/‖x‖∞)·x/‖x‖∞``: the box ``[−1, 1]³`` is kept, infinity maps to
``‖·‖∞ = 2``. Its inverse for ``1 < m = ‖u‖∞ < 2`` is ``x = u / (m (2 − m))``.
"""

from __future__ import annotations

import torch


def contract(x: torch.Tensor) -> torch.Tensor:
    """L∞ scene contraction ([−1,1]³ unchanged, ∞ ↦ ‖·‖∞ = 2)."""
    n = x.abs().amax(dim=-1, keepdim=True).clamp_min(1e-9)
    return torch.where(n <= 1, x, (2 - 1 / n) * x / n)


def uncontract(u: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`contract` for ``‖u‖∞ < 2``."""
    m = u.abs().amax(dim=-1, keepdim=True).clamp_min(1e-9)
    return torch.where(m <= 1, u, u / (m * (2 - m).clamp_min(1e-3)))
