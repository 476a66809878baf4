"""Volume rendering of rays through the field (with the optional water medium).

For intervals ``[t_i, t_{i+1})`` (metres ``s = t·scale``, ``δ_i = s_{i+1} − s_i``) and ``α_i = 1 − e^{−σ_i δ_i}``,
``T_i = Π_{j<i}(1 − α_j)``, ``w_i = T_i α_i``:

* clear medium:  ``C = Σ w_i c_i + (1 − Σ w_i)·c_bg``
* water (SeaThru-NeRF, per channel): ``C = Σ w_i e^{−σ_attn s̄_i} c_i + c_bs·B`` with the backscatter
  integral to infinity ``B = ∫₀^∞ T_obj(s) σ_bs e^{−σ_bs s} ds``, exact for piecewise-constant object density
  (``σ_i`` per metre on interval i, ``a_i = σ_i + σ_bs``):
  ``B = (1 − e^{−σ_bs s_0}) + Σ T_i e^{−σ_bs s_i} σ_bs (1 − e^{−a_i δ_i}) / a_i + T_K e^{−σ_bs s_K}``.
  SeaThru-NeRF's discrete form ``Σ T_i (e^{−σ_bs s_i} − e^{−σ_bs s_{i+1}})`` (the σ_i = 0 case) also counts the
  water *behind* a surface inside its interval; the exact form stops at the surface, so a render at a new
  standoff gets the haze of that distance.

With the camera lamp (:mod:`nvsaug.render.lamp`) every ``c_i`` is first lit: ``c_i ⊙ L(s̄_i, φ)`` (with a per-point
lamp share, ``L(s̄_i, φ, δ_i)``; the offsets δ are returned as ``lamp_logit``). With per-image
exposure the composite is scaled last, ``C ⊙ exp(e_j)`` (``gain``).

Depth is along the optical axis: ``D = z_scale·Σ w_i s̄_i / Σ w_i`` (``s̄`` the interval midpoint); its std
``√(Σ w_i (z_scale·s̄_i − D)² / Σ w_i)``; accumulation ``Σ w_i``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from nvsaug.render import composite_train
from nvsaug.render.field import Field
from nvsaug.render.sampler import OccupancyGrid, coarse_weights, resample


@dataclass
class RayBundle:
    origins: torch.Tensor    # (R,3) normalised
    dirs: torch.Tensor       # (R,3) unit, world
    z_scale: torch.Tensor    # (R,) depth along the optical axis per unit distance along the ray
    image_idx: torch.Tensor | None  # (R,) long, or None = mean appearance


def compiled(field: Field):
    """The compiled module of the field's kernels where they run (CPU, built), else None (torch)."""
    return field.grid._ext if field.grid.fused_active else None


def composite(sigma, rgb, t0, t1, scale, medium=None, background=None, lamp=None, cos_phi=None, lamp_logit=None,
              ext=None):
    """Composite (R,K) densities (per normalised unit) and (R,K,3) colours; returns rgb, weights, acc, s_mid.

    ``lamp`` (:class:`nvsaug.render.lamp.Lamp`) lights the colours first, ``c ⊙ L(s̄_i, φ)``, with ``cos_phi`` (R,)
    the rays' angle to the optical axis and ``lamp_logit`` (R,K) the per-point share offsets δ (or None).
    ``ext``: the compiled module; through water on the CPU it then composites in C++
    (:mod:`nvsaug.render.composite_train`, gradients included); None: torch throughout (the reference)."""
    s0, s1 = t0 * scale, t1 * scale
    if medium is not None and composite_train.usable(ext, sigma, rgb, t0, t1):
        out, w, acc = composite_train.water_composite(ext, sigma, rgb, t0, t1, scale, medium, lamp, cos_phi,
                                                      lamp_logit)
        return out, w, acc, 0.5 * (s0 + s1)
    delta = (s1 - s0).clamp_min(0)
    if lamp is not None:
        rgb = rgb * lamp.light(0.5 * (s0 + s1), cos_phi, medium[0] if medium is not None else None, lamp_logit)
    sd = sigma * (delta / scale)                       # σ is per normalised unit
    alpha = 1 - torch.exp(-sd)
    logT = torch.cumsum(sd, dim=1)
    T = torch.exp(-torch.cat([torch.zeros_like(logT[:, :1]), logT[:, :-1]], dim=1))
    w = T * alpha
    acc = w.sum(1)
    s_mid = 0.5 * (s0 + s1)
    if medium is None:
        bg = torch.sigmoid(background) if background is not None else torch.zeros(3, device=sigma.device)
        out = (w[..., None] * rgb).sum(1) + (1 - acc)[:, None] * bg
    else:
        attn, bs, c_bs = medium
        direct = (w[..., None] * torch.exp(-attn * s_mid[..., None]) * rgb).sum(1)
        e0 = torch.exp(-bs * s0[..., None])              # (R,K,3)
        e1 = torch.exp(-bs * s1[..., None])
        T_end = torch.exp(-logT[:, -1])[:, None]
        a = (sigma / scale)[..., None] + bs               # σ_i per metre + σ_bs, (R,K,3)
        a_safe = a.clamp_min(1e-12)
        seg = -torch.expm1(-a_safe * delta[..., None]) / a_safe   # ∫_0^δ e^{-a u} du
        back = (1 - e0[:, 0]) + (T[..., None] * e0 * bs * seg).sum(1) + T_end * e1[:, -1]
        out = direct + c_bs * back
    return out, w, acc, s_mid


def interval_weights(sigma: torch.Tensor, dt: torch.Tensor) -> torch.Tensor:
    """``w_i = T_i (1 − e^{−σ_i Δt_i})``, ``T_i = e^{−Σ_{j<i} σ_j Δt_j}`` (R,K) for normalised interval lengths."""
    sd = sigma * dt
    logT = torch.cumsum(sd, dim=1)
    return torch.exp(sd - logT) * -torch.expm1(-sd)


def fused_composite_ext(field: Field, sigma: torch.Tensor):
    """The compiled module when :func:`composite_fused` can replace :func:`composite` here (CPU, no gradients,
    float32), else None (training, CUDA, no compiler: the torch path)."""
    if torch.is_grad_enabled() or sigma.device.type != "cpu" or sigma.dtype != torch.float32:
        return None
    ext = compiled(field)
    return ext if ext is not None and hasattr(ext, "composite") else None


def composite_fused(ext, field: Field, sigma, rgb, t0, t1, scale, z_scale, lamp_logit, gain):
    """:func:`composite`, the exposure ``gain`` and render_rays' depth statistics in one C++ pass per ray
    (``csrc/composite.cpp``, no gradients, no per-sample weights): rgb (R,3), acc, depth, depth_std (R,)."""
    empty = torch.empty(0)
    med = field.medium()
    medium = empty if med is None else torch.cat([m.detach().float().reshape(3) for m in med])
    bg = torch.sigmoid(field.background.detach().float())
    lamp = empty if field.lamp is None else field.lamp.kernel_params()
    g = empty if gain is None else gain.detach().float().reshape(-1, 3).contiguous()
    ll = empty if lamp_logit is None else lamp_logit.float().contiguous()
    out, acc, depth, std = ext.composite(sigma.contiguous(), rgb.contiguous(), t0.contiguous(), t1.contiguous(),
                                         z_scale.float().contiguous(), float(scale), medium, bg, lamp, ll, g)
    return out, acc, depth, std


def coarse_pass(field: Field, grid: OccupancyGrid, origins: torch.Tensor, dirs: torch.Tensor, edges: torch.Tensor,
                termination_T: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Coarse weights and mask (R,S) of the candidate bins (:func:`nvsaug.render.sampler.coarse_weights`)."""
    ext = compiled(field)
    return coarse_weights(field.density, grid, origins, dirs, edges, termination_T, ext=ext)


def render_rays(field: Field, grid: OccupancyGrid, rays: RayBundle, edges: torch.Tensor, scale: float,
                fine_samples: int, termination_T: float, gen: torch.Generator | None = None,
                app: torch.Tensor | None = None,
                coarse: tuple[torch.Tensor, torch.Tensor] | None = None, gain: torch.Tensor | None = None,
                intervals: tuple[torch.Tensor, torch.Tensor] | None = None, image: bool = False) -> dict:
    """Render a bundle: coarse pass (no grad) → resampled intervals → field → composite.

    ``app`` (R,A) overrides the per-ray appearance codes (else ``field.appearance(rays.image_idx)``).
    ``gen`` jitters the resampling (training); ``None`` = deterministic midpoints (rendering).
    ``coarse`` = precomputed (weights, mask) (R,S) to resample from (shared coarse pass of an image).
    ``gain`` (R,3) or (1,3) overrides the per-ray exposure (else ``field.exposure_gain(rays.image_idx)``; none without
    an image). ``intervals`` = precomputed (t_start, t_end) (R,K) skip the coarse pass and the resampling.
    ``image``: a render of pixels only (rgb, acc, depth, depth_std): on the CPU without gradients the colour MLP runs
    where a sample contributes (:meth:`Field.render_forward`) and the composite in C++ (:func:`composite_fused`);
    ``weights`` is then None.
    """
    n_coarse = 0
    if intervals is not None:
        t0, t1 = intervals
    else:
        if coarse is None:
            coarse = coarse_pass(field, grid, rays.origins, rays.dirs, edges, termination_T)
        w_c, mask = coarse
        n_coarse = int(mask.sum())
        t0, t1 = resample(edges, w_c, mask, fine_samples, gen)
    tm = 0.5 * (t0 + t1)
    R, K = tm.shape
    x = rays.origins[:, None, :] + rays.dirs[:, None, :] * tm[..., None]
    if app is None:
        app = field.appearance_code(rays.image_idx, R, x.device)
    ext = fused_composite_ext(field, tm) if image else None
    fwd = None
    if ext is not None:
        dt = t1 - t0                                   # σ is per normalised unit
        fwd = field.render_forward(x, rays.dirs, app, lambda sig: interval_weights(sig, dt))
    sigma, rgb, lamp_logit = fwd if fwd is not None else field(x, rays.dirs, app)
    if gain is None:
        gain = field.exposure_gain(rays.image_idx)
    if ext is not None:
        out, acc, depth, std = composite_fused(ext, field, sigma, rgb, t0, t1, scale, rays.z_scale, lamp_logit, gain)
        return {"rgb": out, "acc": acc, "depth": depth, "depth_std": std, "weights": None, "t0": t0, "t1": t1,
                "n_coarse": n_coarse, "n_fine": R * K, "lamp_logit": lamp_logit}
    out, w, acc, s_mid = composite(sigma, rgb, t0, t1, scale, field.medium(), field.background, field.lamp,
                                   rays.z_scale, lamp_logit, ext=compiled(field))
    if gain is not None:
        out = out * gain
    z = rays.z_scale[:, None] * s_mid
    accc = acc.clamp_min(1e-6)
    depth = (w * z).sum(1) / accc
    var = (w * (z - depth[:, None]) ** 2).sum(1) / accc
    return {"rgb": out, "acc": acc, "depth": depth, "depth_std": var.clamp_min(0).sqrt(), "weights": w,
            "t0": t0, "t1": t1,
            "n_coarse": n_coarse, "n_fine": R * K,
            "lamp_logit": lamp_logit}

