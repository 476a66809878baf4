"""The vehicle's lamp: a light at the camera that makes a surface brighter the nearer the camera is.

ROVs light the scene with lamps mounted beside the camera. A surface point at range ``s`` (m) seen at angle φ off
the optical axis receives ambient light (daylight, other lamps: constant in the rendering) plus the camera lamp's
light, which falls with the inverse square of the range, with the lamp's beam profile and with the water's
attenuation on the way out. The observed colour of a sample with field colour ``c`` is

    c_obs = c ⊙ L(s, φ),   L = (a + b ⊙ spot(φ) · (s_ref / max(s, s_min))² · e^{−σ_attn (s − s_ref)})^{1/γ}

with per-channel ``a, b ≥ 0`` (softplus, both 0.5 at the start), ``spot`` piecewise linear in φ on knots every
10° from 0 to 60° (``spot(0) = 1``; softplus knots, all 1 at the start), ``σ_attn`` the water medium's
attenuation (0 without a medium: the way back is attenuated by the medium's composite), ``s_ref`` a reference
range (the RECON's median keypoint range) and ``s_min = 0.35·s_ref`` (at most 8.2× the reference light in linear
terms, 2.6× encoded: with 0.2, haze that the field left in unobserved space near a moved camera glowed 4.3×
brighter than the run saw it). Light adds up in linear radiance, but cameras write gamma-encoded images (sRGB,
γ ≈ 2.2; ``lamp_gamma``, 1 for linear/raw frames); the field's colours live in the image's encoding, so an albedo
lit in linear light, ``(c^γ·L_lin)^{1/γ}``, is ``c·L_lin^{1/γ}``. On the synthetic pillar the lamp-lit colour
grows 1.55× from 1.6 to 1.0 m and 1.24× from 1.0 to 0.8 m; the linear inverse square says 2.56× and 1.56×, its
1/2.2 power 1.53× and 1.22×. ``cos φ`` is the ray's ``z_scale`` (depth along the optical axis per unit of range). The lamp's share ``b / (a + b)`` is learned from the brightness of the
same surface seen from different ranges in the mapping run; a view nearer than any training view then renders the
brighter surface it sees, and a farther one the darker, instead of the mapping run's brightness. Without a lamp
in the data ``b`` stays small.
"""

from __future__ import annotations

import math

import torch
from torch import nn

KNOT_STEP_DEG = 10.0
N_KNOTS = 7                # 0°, 10°, …, 60°
MIN_RANGE_SHARE = 0.35     # s_min = 0.35·s_ref: ≤ 8× the reference light (a haze blob at the camera must not glow)
_SP_INV_HALF = math.log(math.expm1(0.5))
_SP_INV_ONE = math.log(math.expm1(1.0))


class Lamp(nn.Module):
    """Parameters of ``L(s, φ)`` (module doc); ``ref_m`` is a buffer (saved with the field)."""

    def __init__(self, gamma: float = 2.2):
        super().__init__()
        self.inv_gamma = 1.0 / float(gamma)
        self.ambient = nn.Parameter(torch.full((3,), _SP_INV_HALF))
        self.power = nn.Parameter(torch.full((3,), _SP_INV_HALF))
        self.spot_knots = nn.Parameter(torch.full((N_KNOTS - 1,), _SP_INV_ONE))   # φ = 10°…60°
        self.register_buffer("ref_m", torch.tensor(1.0))

    def spot(self, cos_phi: torch.Tensor) -> torch.Tensor:
        """Beam profile at ``cos φ`` (any shape), piecewise linear in φ, 1 on the axis."""
        knots = torch.cat([torch.ones(1, device=cos_phi.device), nn.functional.softplus(self.spot_knots)])
        x = torch.rad2deg(torch.arccos(cos_phi.clamp(-1.0, 1.0))) / KNOT_STEP_DEG
        x = x.clamp(0.0, N_KNOTS - 1.0)
        i0 = x.floor().long().clamp(max=N_KNOTS - 2)
        f = x - i0
        return knots[i0] * (1 - f) + knots[i0 + 1] * f

    def light(self, s: torch.Tensor, cos_phi: torch.Tensor, attn: torch.Tensor | None) -> torch.Tensor:
        """``L`` (R,K,3) at sample ranges ``s`` (R,K) in metres on rays with ``cos_phi`` (R,)."""
        sp = nn.functional.softplus
        ref = self.ref_m
        fall = (ref / s.clamp_min(MIN_RANGE_SHARE * ref)) ** 2                       # (R,K)
        lit = (self.spot(cos_phi)[:, None] * fall)[..., None] * sp(self.power)      # (R,K,3)
        if attn is not None:
            lit = lit * torch.exp(-attn * (s[..., None] - ref))
        L = sp(self.ambient) + lit
        return L if self.inv_gamma == 1.0 else L ** self.inv_gamma

    def summary(self) -> dict:
        """The learned lamp in numbers (for config.json / reports)."""
        sp = nn.functional.softplus
        a, b = sp(self.ambient).detach().cpu(), sp(self.power).detach().cpu()
        knots = [1.0] + sp(self.spot_knots).detach().cpu().tolist()
        return {"ambient": a.tolist(), "power": b.tolist(), "lamp_share": (b / (a + b)).tolist(),
                "spot_deg_knots": knots, "ref_m": float(self.ref_m)}
