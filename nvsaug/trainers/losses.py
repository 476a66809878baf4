"""Pose-regression losses (torch) and the torch twin of the angular error.

Notation (docs/conventions.md): ground truth position ``p`` (m) and unit quaternion ``q`` (scalar first);
prediction ``p̂`` and raw quaternion output ``q̂`` (normalised inside the losses).

- ``L_p = ‖p − p̂‖₂`` (metres; positions are de-normalised before the loss, so ``d`` and ``β`` act on metres).
- exact angle ``θ = 2·atan2(‖v‖, |r|)`` with ``(r, v) = q ⊗ (q̂/‖q̂‖)*``; note ``r = q·q̂/‖q̂‖``.
- approximate angle (training option) ``θ ≈ (π/2)(1 − |r|)``.
- β-loss ``L_p + β·‖q − q̂/‖q̂‖‖`` (Kendall et al. 2015, PoseNet).
- d-loss ``L_p + d·L_θ`` (``d`` = mean camera-to-structure distance in metres).
- learned weighting ``L_p·e^{−s_p} + s_p + L_q·e^{−s_q} + s_q`` (Kendall & Cipolla 2017), ``L_q`` the β-loss term.

Evaluation never uses these: it uses :func:`nvsaug.geometry.quat_angle_deg`; :func:`quat_angle_rad_torch`
is tested against it.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from nvsaug.errors import ConfigError

_EPS = 1e-30
LOSSES = ("beta", "d", "learned")


def _safe_norm(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """``‖x‖`` with a finite (zero) gradient at 0: ``sqrt(max(Σx², ε))``, ε = 1e-30."""
    return torch.sqrt((x * x).sum(dim=dim).clamp_min(_EPS))


def quat_normalize(q: torch.Tensor) -> torch.Tensor:
    return q / _safe_norm(q)[..., None]


def quat_multiply_torch(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a ⊗ b`` (scalar first), batched over leading dims."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], dim=-1)


def quat_angle_rad_torch(q: torch.Tensor, q_hat: torch.Tensor) -> torch.Tensor:
    """Exact ``θ = 2·atan2(‖v‖, |r|)``, ``(r, v) = q ⊗ q̂*`` (both normalised first); radians, shape (...)."""
    conj = torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=q_hat.dtype, device=q_hat.device)
    d = quat_multiply_torch(quat_normalize(q), quat_normalize(q_hat) * conj)
    return 2.0 * torch.atan2(_safe_norm(d[..., 1:]), d[..., 0].abs())


def quat_angle_approx_torch(q: torch.Tensor, q_hat: torch.Tensor) -> torch.Tensor:
    """The paper's approximation ``θ ≈ (π/2)(1 − |r|)``, ``r = q·q̂`` (normalised)."""
    r = (quat_normalize(q) * quat_normalize(q_hat)).sum(-1)
    return (math.pi / 2.0) * (1.0 - r.abs())


def position_error(p: torch.Tensor, p_hat: torch.Tensor) -> torch.Tensor:
    """``L_p = ‖p − p̂‖₂`` per sample."""
    return _safe_norm(p - p_hat)


def quat_distance(q: torch.Tensor, q_hat: torch.Tensor) -> torch.Tensor:
    """PoseNet term ``‖q − q̂/‖q̂‖‖`` per sample (q is the canonical ground truth)."""
    return _safe_norm(q - quat_normalize(q_hat))


class PoseLoss(nn.Module):
    """Batch-mean pose loss. ``kind`` ∈ {"beta", "d", "learned"}.

    ``forward(p, q, p_hat, q_hat)`` returns ``(loss, parts)`` with ``parts`` = detached batch means of
    ``L_p`` (m) and exact ``L_θ`` (rad) for logging.
    """

    def __init__(self, kind: str = "d", beta: float = 500.0, d: float = 3.0, approx_angle: bool = False,
                 s_p_init: float = 0.0, s_q_init: float = -3.0):
        super().__init__()
        if kind not in LOSSES:
            raise ConfigError(f"loss must be one of {LOSSES}, got {kind!r}")
        self.kind, self.beta, self.d, self.approx_angle = kind, float(beta), float(d), bool(approx_angle)
        if kind == "learned":
            self.s_p = nn.Parameter(torch.tensor(float(s_p_init)))
            self.s_q = nn.Parameter(torch.tensor(float(s_q_init)))

    def per_sample(self, p, q, p_hat, q_hat) -> torch.Tensor:
        lp = position_error(p, p_hat)
        if self.kind == "beta":
            return lp + self.beta * quat_distance(q, q_hat)
        if self.kind == "d":
            th = quat_angle_approx_torch(q, q_hat) if self.approx_angle else quat_angle_rad_torch(q, q_hat)
            return lp + self.d * th
        lq = quat_distance(q, q_hat)
        return lp * torch.exp(-self.s_p) + self.s_p + lq * torch.exp(-self.s_q) + self.s_q

    def forward(self, p, q, p_hat, q_hat):
        loss = self.per_sample(p, q, p_hat, q_hat).mean()
        with torch.no_grad():
            parts = {"L_p": float(position_error(p, p_hat).mean()),
                     "L_theta": float(quat_angle_rad_torch(q, q_hat).mean())}
        return loss, parts
