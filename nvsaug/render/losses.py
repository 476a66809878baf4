"""Photometric losses: plain MSE and the RobustNeRF trimmed loss (Sabour et al. 2023).

RobustNeRF on a batch of ``P`` patches of ``p×p`` rays, residual ``ε = ‖Ĉ − C‖² / 3`` per pixel:

1. ``W̃ = [ε ≤ τ]`` where ``τ`` is a running (EMA, momentum ``m``) ``q``-quantile of ``ε``;
2. 3×3 smoothing: ``W₃ = [(W̃ ⊛ B₃ₓ₃) ≥ ½]`` (replicate padding inside each patch) — isolated
   high-residual pixels (fine texture) become inliers, coherent blobs stay outliers;
3. blob rims (beyond the paper): the smoothing alone keeps a blob's convex corners (a corner pixel of a
   square blob sees only 4 outliers in its 3×3 window, 5/9 ≥ ½), so transient colour would leak into the
   field there. A raw outlier that touches (8-neighbourhood) a smoothed outlier is an outlier too:
   ``W₃' = W₃ ∧ ¬(¬W̃ ∧ dilate₃ₓ₃(¬W₃))``. Isolated residuals touch no smoothed outlier and stay inliers;
4. patch inlier test: a patch is an inlier if ``mean(W₃') ≥ T_R``; otherwise all its pixels are dropped;
5. weight ``ω = W₃' ∧ patch_inlier``; loss ``Σ ω ε / Σ ω``.

Distortion loss (mip-NeRF 360, Barron et al. 2022; weight ``FieldConfig.distortion_weight``): for a ray's intervals with
weights ``w_i``, midpoints ``m_i`` and widths ``δ_i`` in the contracted distance ``g(t) = t`` (t ≤ 1), ``2 − 1/t``
(t > 1) (normalised units), ``L_dist = Σ_{i,j} w_i w_j |m_i − m_j| + ⅓ Σ_i w_i² δ_i``, computed in O(K) with
prefix sums ``Σ_{i,j} w_i w_j |m_i − m_j| = 2 Σ_i w_i (m_i W_{<i} − S_{<i})``, ``W_{<i} = Σ_{j<i} w_j``,
``S_{<i} = Σ_{j<i} w_j m_j`` (midpoints sorted). It pulls each ray's weight into one compact interval: surfaces
instead of fog.

Open water (``beyond_box_weight``, weight ``FieldConfig.open_water_weight``, with a water medium): the object weight
that a ray puts beyond the scene box. In turbid water a surface 5 m away and open water look the same (the haze
hides both), so without it the field fills the open water beyond the structure with opaque density
(benchmarks/field.py moved-turbid: 76–96 % of the opaque pixels where the truth sees open water lay in the shell).
For a ray whose pixel a far surface explains with contrast ``c`` against the water, the term's optimum keeps an
opacity ``1 − λ / (2c²)`` (0.94 at ``c = 0.05`` with λ = 3·10⁻⁴); density that the images do not need goes.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from nvsaug.render.contraction import contract


def mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return ((pred - target) ** 2).mean()


def _contract_t(t: torch.Tensor) -> torch.Tensor:
    """The scene contraction (:func:`nvsaug.render.field.contract`) of distances t ≥ 0: t ≤ 1 kept, else 2 − 1/t."""
    return contract(t[..., None])[..., 0]


def distortion_loss(weights: torch.Tensor, t0: torch.Tensor, t1: torch.Tensor) -> torch.Tensor:
    """Mean over rays of ``L_dist`` for (R,K) weights on sorted intervals ``[t0, t1)`` (normalised units)."""
    g0, g1 = _contract_t(t0), _contract_t(t1)
    m, delta = 0.5 * (g0 + g1), (g1 - g0).clamp_min(0)
    wm = weights * m
    W_before = torch.cumsum(weights, dim=1) - weights
    S_before = torch.cumsum(wm, dim=1) - wm
    inter = 2.0 * (weights * (m * W_before - S_before)).sum(1)
    intra = (weights ** 2 * delta).sum(1) / 3.0
    return (inter + intra).mean()


def keypoint_depth_loss(weights: torch.Tensor, t0: torch.Tensor, t1: torch.Tensor, t_star: torch.Tensor,
                        band_rel: float = 0.05) -> torch.Tensor:
    """Mean over keypoint rays of ``1 − Σ_i w_i (1 − φ_i)``, ``φ_i = min(((m_i − t*)/(b·t*))², 1)``: the share of
    the ray's object weight that is not in the band ``t* (1 ± b)`` around the keypoint's range (weight in front
    of it, behind it, or missing opacity). ``weights`` (R,K) on intervals ``[t0, t1)``, ``t_star`` (R,)."""
    m = 0.5 * (t0 + t1)
    ts = t_star[:, None]
    phi = (((m - ts) / (band_rel * ts).clamp_min(1e-6)) ** 2).clamp(max=1.0)
    return (1.0 - (weights * (1.0 - phi)).sum(1)).mean()


def free_space_loss(sigma: torch.Tensor, delta: float) -> torch.Tensor:
    """Mean opacity ``1 − e^{−σ δ}`` of object density ``σ`` (per normalised unit) sampled on segments that a
    training view saw through (camera → just before its keypoint), for a step ``δ`` (normalised units)."""
    return (-torch.expm1(-sigma.float() * delta)).mean()


def beyond_box_weight(weights: torch.Tensor, t0: torch.Tensor, t1: torch.Tensor, origins: torch.Tensor,
                      dirs: torch.Tensor) -> torch.Tensor:
    """Mean over rays of ``Σ_i w_i [‖o + m_i d‖∞ > 1]``: the object weight that a ray puts beyond the scene box (the
    contracted shell), for (R,K) weights on intervals ``[t0, t1)`` (midpoints ``m_i``) of rays ``o + t d`` (normalised
    world). With a water medium the open water there is the medium's: this term lets the shell hold object density
    only where the images need it (``open_water_weight``)."""
    m = 0.5 * (t0 + t1)
    x = origins[:, None, :] + dirs[:, None, :] * m[..., None]
    return (weights * (x.abs().amax(-1) > 1.0).to(weights.dtype)).sum(1).mean()


def lamp_share_prior(weights: torch.Tensor, lamp_logit: torch.Tensor) -> torch.Tensor:
    """Mean over rays of ``Σ_i w_i δ_i²``: the per-point lamp-share offsets ``δ`` (R,K) where the (R,K) weights put
    the surface; with weight ``lamp_local_weight`` it keeps δ at 0 (the global share) where nothing else moves it."""
    return (weights * lamp_logit.float() ** 2).sum(1).mean()




class RobustLoss(torch.nn.Module):
    def __init__(self, patch_size: int, quantile: float = 0.8, patch_inlier: float = 0.6, momentum: float = 0.9):
        super().__init__()
        self.p, self.q, self.t_r, self.m = int(patch_size), float(quantile), float(patch_inlier), float(momentum)
        self.register_buffer("tau", torch.tensor(-1.0))  # < 0: not initialised yet

    @torch.no_grad()
    def weights(self, eps: torch.Tensor, update: bool = True) -> torch.Tensor:
        """Inlier weights (P,p,p) ∈ {0,1} for per-pixel residuals ``eps`` (P,p,p)."""
        qv = torch.quantile(eps.flatten().float(), self.q)
        if update:
            self.tau.copy_(qv if self.tau < 0 else self.m * self.tau + (1 - self.m) * qv)
        tau = self.tau if self.tau >= 0 else qv
        w = (eps <= tau).float()[:, None]                                   # (P,1,p,p)
        sm = F.avg_pool2d(F.pad(w, (1, 1, 1, 1), mode="replicate"), 3, stride=1)
        w3 = (sm >= 0.5 - 1e-6).float()                                     # (P,1,p,p)
        near_blob = F.max_pool2d(1 - w3, 3, stride=1, padding=1)           # touches a smoothed outlier
        w3 = (w3 * (1 - (1 - w) * near_blob))[:, 0]
        patch_ok = w3.mean(dim=(1, 2), keepdim=True) >= self.t_r
        return w3 * patch_ok

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``pred``, ``target`` (P·p·p, 3) in patch-major order → (loss, weights (P,p,p))."""
        eps = ((pred - target) ** 2).mean(-1).reshape(-1, self.p, self.p)
        w = self.weights(eps.detach())
        return (w * eps).sum() / w.sum().clamp_min(1.0), w
