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

Per-point share (``FieldConfig.lamp_local``): one global share cannot hold a structure lit mostly by the lamp in
front of a seabed lit mostly by daylight (the synthetic pillar: ≈ 0.7 of the pillar's light is the lamp's, 0.48 of
the whole frames'). With an offset ``δ(x)`` from the field's geometry features the share becomes
``m(x) = sigmoid(log b − log a + δ(x))`` (δ soft-bounded to ±4, ``4·tanh(δ_raw/4)``) at an unchanged total ``a + b``:
``L_lin = (a + b)·(1 − m(x) + m(x)·spot(φ)·(s_ref/s)²·e^{−σ_attn (s − s_ref)})``, so δ changes only how fast a
point brightens with nearness, and δ = 0 is the global lamp.
"""

from __future__ import annotations

import math

import torch
from torch import nn

KNOT_STEP_DEG = 10.0
N_KNOTS = 7                # 0°, 10°, …, 60°
MIN_RANGE_SHARE = 0.35     # s_min = 0.35·s_ref: ≤ 8× the reference light (a haze blob at the camera must not glow)
# per-point share offset |δ| ≤ 4 (a global share of 0.5 spans 0.02–0.98), and L ≥ 1e-6 before L^{1/γ}: a saturated
# share (m = 1) at a range the lamp no longer reaches gave L = 0, an infinite gradient of the power and NaN at once
# (turbid water, the step the lamp's parameters started to learn)
LOCAL_LOGIT_MAX = 4.0
MIN_LIGHT = 1e-6
#: the lamp's share b/(a+b) at the start (a + b = 1): the tracks' estimate (nvsaug.render.priors.estimate_lamp_share),
#: at most START_SHARE_MAX (every field's start before the estimate; the estimate overstates a lamp that is
#: there) and at least START_SHARE_MIN (no lamp: the pillar with the lamps off gives −0.07)
START_SHARE_MAX = 0.5
START_SHARE_MIN = 0.02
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

    def light(self, s: torch.Tensor, cos_phi: torch.Tensor, attn: torch.Tensor | None,
              share_logit: torch.Tensor | None = None) -> torch.Tensor:
        """``L`` (R,K,3) at sample ranges ``s`` (R,K) in metres on rays with ``cos_phi`` (R,).

        ``share_logit`` δ (R,K): per-point lamp share ``m(x) = sigmoid(log b − log a + 4·tanh(δ/4))`` at an unchanged total
        ``a + b`` (the light at ``s_ref`` on the axis), ``L_lin = (a + b)·(1 − m + m·g)`` with ``g`` the lamp's
        spot × fall-off × attenuation; δ = 0 is the global ``a + b·g``."""
        sp = nn.functional.softplus
        ref = self.ref_m
        fall = (ref / s.clamp_min(MIN_RANGE_SHARE * ref)) ** 2                       # (R,K)
        g = (self.spot(cos_phi)[:, None] * fall)[..., None]                          # (R,K,1)
        if attn is not None:
            g = g * torch.exp(-attn * (s[..., None] - ref))
        a, b = sp(self.ambient), sp(self.power)
        if share_logit is None:
            L = a + b * g
        else:
            delta = LOCAL_LOGIT_MAX * torch.tanh(share_logit.to(s.dtype) / LOCAL_LOGIT_MAX)
            m = torch.sigmoid(torch.log(b) - torch.log(a) + delta[..., None])
            L = ((a + b) * (1 - m + m * g)).clamp_min(MIN_LIGHT)
        return L if self.inv_gamma == 1.0 else L ** self.inv_gamma

    @torch.no_grad()
    def set_share(self, m: float) -> None:
        """Start at share ``m`` with ``a + b = 1`` (``m = 0.5``: the parameters' initial values)."""
        self.ambient.fill_(math.log(math.expm1(1.0 - m)))
        self.power.fill_(math.log(math.expm1(m)))

    def train_kernel_terms(self, cos_phi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, list[float]]:
        """The lamp as the training composite's kernel reads it (``csrc/composite_train.cpp``), with gradients:
        ``(a, b)`` (6,), the rays' beam profile ``spot(φ)`` (R,), and the constants s_ref, 1/γ, MIN_RANGE_SHARE,
        LOCAL_LOGIT_MAX, MIN_LIGHT."""
        sp = nn.functional.softplus
        ab = torch.cat([sp(self.ambient), sp(self.power)])
        return ab, self.spot(cos_phi), [float(self.ref_m), self.inv_gamma, MIN_RANGE_SHARE, LOCAL_LOGIT_MAX, MIN_LIGHT]

    def kernel_params(self) -> torch.Tensor:
        """The lamp as the C++ composite reads it (``csrc/composite.cpp``), float32 (19,): a (3), b (3), the spot
        knots (7, the first 1), s_ref, 1/γ, then this module's constants MIN_RANGE_SHARE, LOCAL_LOGIT_MAX, MIN_LIGHT
        and KNOT_STEP_DEG, so that the kernel holds no copy of them."""
        s = self.summary()
        return torch.tensor(s["ambient"] + s["power"] + s["spot_deg_knots"]
                            + [s["ref_m"], self.inv_gamma, MIN_RANGE_SHARE, LOCAL_LOGIT_MAX, MIN_LIGHT, KNOT_STEP_DEG],
                            dtype=torch.float32)

    def summary(self) -> dict:
        """The learned lamp in numbers (for config.json / reports)."""
        sp = nn.functional.softplus
        a, b = sp(self.ambient).detach().cpu(), sp(self.power).detach().cpu()
        knots = [1.0] + sp(self.spot_knots).detach().cpu().tolist()
        return {"ambient": a.tolist(), "power": b.tolist(), "lamp_share": (b / (a + b)).tolist(),
                "spot_deg_knots": knots, "ref_m": float(self.ref_m)}


def start_share(fixed: float | None, estimate: dict | None) -> float:
    """The lamp's share at the start: ``fixed`` if given (``FieldConfig.lamp_share_init``), else the tracks'
    ``estimate["share"]`` clipped to [START_SHARE_MIN, START_SHARE_MAX], else START_SHARE_MAX."""
    if fixed is not None:
        return float(min(max(fixed, 1e-3), 1 - 1e-3))
    if estimate is None:
        return START_SHARE_MAX
    return float(min(max(estimate["share"], START_SHARE_MIN), START_SHARE_MAX))
