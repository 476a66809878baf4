"""The training composite through water in C++ (``csrc/composite_train.cpp``), the lamp included, with gradients.

:func:`nvsaug.render.renderer.composite`'s medium branch: for R rays of K intervals, the colours are lit by the lamp
(:mod:`nvsaug.render.lamp`, when there is one), then ``C = Σ w_i e^{−σ_attn s̄_i} c_i + c_bs·B`` (the module docstring
of :mod:`nvsaug.render.renderer` gives ``B``), the weights ``w`` and ``acc = Σ w_i``. In torch that is about 45
element-wise ops on (R, K, 3) tensors forward and as many backward; the kernel makes one pass per ray forward and two
backward. Gradients reach σ, the colours, the medium's nine parameters and the lamp's (a, b, the beam profile, the
per-point share offsets); the intervals carry none (they come from the resampling, without gradients).
"""

from __future__ import annotations

import torch


class _WaterComposite(torch.autograd.Function):
    @staticmethod
    def forward(ctx, sigma, rgb, t0, t1, scale: float, medium, ab, sp, logit, consts: list[float], ext):
        sigma, rgb, medium = sigma.contiguous(), rgb.contiguous(), medium.contiguous()
        ab, sp, logit = ab.contiguous(), sp.contiguous(), logit.contiguous()
        out, w, acc = ext.composite_train_forward(sigma, rgb, t0, t1, float(scale), medium, ab, sp, logit, consts)
        ctx.save_for_backward(sigma, rgb, t0, t1, medium, ab, sp, logit)
        ctx.scale, ctx.consts, ctx.ext = float(scale), consts, ext
        return out, w, acc

    @staticmethod
    def backward(ctx, g_out, g_w, g_acc):
        sigma, rgb, t0, t1, medium, ab, sp, logit = ctx.saved_tensors
        empty = sigma.new_empty(0)
        g_out = torch.zeros(sigma.shape[0], 3, dtype=sigma.dtype) if g_out is None else g_out.contiguous()
        g_w = empty if g_w is None else g_w.contiguous()
        g_acc = empty if g_acc is None else g_acc.contiguous()
        g_sigma, g_rgb, g_medium, g_ab, g_sp, g_logit = ctx.ext.composite_train_backward(
            sigma, rgb, t0, t1, ctx.scale, medium, ab, sp, logit, ctx.consts, g_out, g_w, g_acc)
        some = (lambda g, t: g.view_as(t) if t.numel() else None)
        return (g_sigma, g_rgb, None, None, None, g_medium, some(g_ab, ab), some(g_sp, sp), some(g_logit, logit),
                None, None)


def usable(ext, sigma: torch.Tensor, rgb: torch.Tensor, t0: torch.Tensor, t1: torch.Tensor) -> bool:
    """Whether the kernel can take this composite: a built module with it, CPU tensors of one float dtype
    (float32 or float64), intervals without gradients."""
    return (ext is not None and hasattr(ext, "composite_train_forward") and sigma.device.type == "cpu"
            and sigma.dtype in (torch.float32, torch.float64) and rgb.dtype == t0.dtype == t1.dtype == sigma.dtype
            and not (t0.requires_grad or t1.requires_grad) and sigma.shape[1] > 0)


def water_composite(ext, sigma: torch.Tensor, rgb: torch.Tensor, t0: torch.Tensor, t1: torch.Tensor, scale: float,
                    medium: tuple[torch.Tensor, torch.Tensor, torch.Tensor], lamp=None,
                    cos_phi: torch.Tensor | None = None, lamp_logit: torch.Tensor | None = None
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(C (R,3), w (R,K), acc (R,)) of σ (R,K) per normalised unit, colours (R,K,3), intervals t0, t1 (R,K)
    (normalised; metres = t·scale) and the medium (σ_attn, σ_bs, c_bs), 3 values each; ``lamp``
    (:class:`nvsaug.render.lamp.Lamp`) lights the colours on rays at ``cos_phi`` (R,) with per-point share offsets
    ``lamp_logit`` (R,K) or None."""
    dt = sigma.dtype
    med = torch.cat([m.reshape(3).to(dt) for m in medium])
    empty = sigma.new_empty(0)
    ab, sp, logit, consts = empty, empty, empty, []
    if lamp is not None:
        ab, sp, consts = lamp.train_kernel_terms(cos_phi)
        ab, sp = ab.to(dt), sp.to(dt)
        logit = empty if lamp_logit is None else lamp_logit.to(dt)
    return _WaterComposite.apply(sigma, rgb, t0.contiguous(), t1.contiguous(), scale, med, ab, sp, logit, consts, ext)
