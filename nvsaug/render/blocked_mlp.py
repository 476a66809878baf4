"""The fine pass's MLPs with gradients, on blocks of rows (CPU training, fp32 or bf16).

One autograd function runs the density MLP and the colour MLP of :meth:`nvsaug.render.field.Field.forward`:
    d = MLP_σ(enc)                                  (B, 1 + geo): σ = exp(d₀ − 1), g = d₁..
    c = ReLU([0, W_g]·d + p_r)                      p_r = W_{d,a}·[SH(d_r), a_r] + b, one per ray (K rows each)
    logits = MLP_c'(c)                              the colour MLP after its first layer
Forward and backward run a block of rows through every layer before the next block, so a block's 64-wide
activations and their gradients stay in cache; eager autograd streams each (B, 64) tensor through memory once per
op. The matmuls run in ``dtype`` (bf16 where autocast would use it); d, the logits and every gradient come back in
the parameters' dtype, and the per-block weight gradients are summed in it. In fp32 the result equals eager
autograd up to float rounding (the sums' order); in bf16 it is eager autocast's up to bf16 rounding. The linear
read-outs of d that the caller needs (σ's d₀, the lamp head) are taken inside the blocks, so that no (B, 1 + geo)
output and its gradient's copies cross the autograd boundary. On x86-64 the matmuls go through oneDNN (:func:`linear`).
"""

from __future__ import annotations

import platform

import torch
from torch import nn

#: rows per block (≈ 8192 × 64 floats = 2 MiB per activation; 4,096–8,192 measured best on 2 cores)
TRAIN_ROW_BLOCK = 8192

_relu_grad = torch.ops.aten.threshold_backward
#: oneDNN's linear (the kernel of torch's CPU compiler) on x86-64 where this torch has it; :func:`linear` falls back
#: to addmm (elsewhere, e.g. aarch64, oneDNN's fp32 rate was not measured)
_ONEDNN_LINEAR = (getattr(torch.ops.mkldnn, "_linear_pointwise", None)
                  if torch.backends.mkldnn.is_available() and platform.machine().lower() in ("x86_64", "amd64")
                  else None)
USE_ONEDNN = True
_ONEDNN_DTYPES = (torch.float32, torch.bfloat16)


def onednn_linear(dtype: torch.dtype) -> bool:
    """Whether :func:`linear` runs oneDNN's kernel for operands of ``dtype``."""
    return _ONEDNN_LINEAR is not None and USE_ONEDNN and dtype in _ONEDNN_DTYPES


def linear(h: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None, relu: bool = False,
           add: torch.Tensor | None = None) -> torch.Tensor:
    """``h·wᵀ + b`` (+ ``add``; ReLU'd if ``relu``) for ``w`` (out, in), on the CPU. oneDNN's kernel where torch has
    it: in fp32 on an AVX-512 EPYC, 228 GFLOP/s on the fine pass's (8192 × 64)·(64 × 64) blocks against MKL's 117
    (1.1–1.3× MKL's with oneDNN capped at AVX2); else ``addmm``."""
    if onednn_linear(h.dtype):
        if add is not None:
            return _ONEDNN_LINEAR.binary(h, add, w, b, "add")
        return _ONEDNN_LINEAR(h, w, b, "relu" if relu else "none", [], "")
    base = add if add is not None else b
    out = torch.mm(h, w.t()) if base is None else torch.addmm(base, h, w.t())
    if add is not None and b is not None:
        out.add_(b)
    return out.relu_() if relu else out


def _split(params, n_density: int) -> tuple[list, list]:
    """(density, colour) layers as (weight, bias) pairs from the flat parameters (density layers first)."""
    pairs = [(params[i], params[i + 1]) for i in range(0, len(params), 2)]
    return pairs[:n_density], pairs[n_density:]


def _forward_block(enc: torch.Tensor, per_ray: torch.Tensor, k: int, density: list, w_geo: torch.Tensor,
                   colour: list) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
    """One block: the density output d, the logits and every layer's input (for the backward)."""
    inputs = []
    h = enc
    for i, (w, b) in enumerate(density):
        inputs.append(h)
        h = linear(h, w, b, relu=i < len(density) - 1)
    d = h
    inputs.append(d)
    h = linear(d, w_geo, None)
    width = h.shape[1]
    h = h.view(-1, k, width).add_(per_ray[:, None, :]).relu_().view(-1, width)
    for j, (w, b) in enumerate(colour):
        inputs.append(h)
        h = linear(h, w, b, relu=j < len(colour) - 1)
    return d, h, inputs


#: weight gradients through oneDNN on a CPU with AVX-512: its layout conversions included, the fp32 training step
#: 5 % shorter than with MKL's; with oneDNN capped at AVX2 (ONEDNN_MAX_CPU_ISA=AVX2), 6 % longer
USE_ONEDNN_WGRAD = torch.backends.cpu.get_cpu_capability() == "AVX512"


def _add_product(acc: torch.Tensor, g: torch.Tensor, a: torch.Tensor, acc_bias: torch.Tensor | None = None) -> None:
    """``acc += gᵀ·a`` (a weight gradient) with ``acc`` in the parameters' dtype, ``g``, ``a`` in the compute dtype;
    ``acc_bias += Σ_rows g`` where given."""
    if USE_ONEDNN_WGRAD and acc.dtype == g.dtype == torch.float32 and onednn_linear(g.dtype):
        gw, gb = torch.ops.aten.mkldnn_linear_backward_weights(g.to_mkldnn(), a.to_mkldnn(), acc, acc_bias is not None)
        acc.add_(gw)
        if acc_bias is not None:
            acc_bias.add_(gb)
        return
    if acc_bias is not None:
        acc_bias.add_(g.sum(0, dtype=acc_bias.dtype))
    if acc.dtype == g.dtype:
        acc.addmm_(g.t(), a)
    else:
        acc.add_(torch.mm(g.t(), a))


def _backward_block(g_d: torch.Tensor, g_logits: torch.Tensor, inputs: list[torch.Tensor], k: int, density: list,
                    w_geo: torch.Tensor, colour: list, grads: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """Back-propagate one block: adds the weight gradients to ``grads``; returns (∂enc, ∂p_r) of the block.
    ``density``, ``colour`` hold (Wᵀ, b) pairs and ``w_geo`` is transposed: ∂input = ∂out·W = linear(∂out, Wᵀ)."""
    nd = len(density)
    g = g_logits
    for j in range(len(colour) - 1, -1, -1):
        a = inputs[nd + 1 + j]                         # a ReLU output (the first: ReLU([0, W_g]·d + p_r))
        _add_product(grads["colour"][j][0], g, a, grads["colour"][j][1])
        g = _relu_grad(linear(g, colour[j][0], None), a, 0)
    d = inputs[nd]
    _add_product(grads["w_geo"], g, d)
    g_per_ray = g.view(-1, k, g.shape[1]).sum(1, dtype=grads["w_geo"].dtype)
    g = linear(g, w_geo, None, add=g_d)
    for i in range(nd - 1, -1, -1):
        a = inputs[i]
        _add_product(grads["density"][i][0], g, a, grads["density"][i][1])
        g = linear(g, density[i][0], None)
        if i > 0:
            g = _relu_grad(g, a, 0)
    return g, g_per_ray


class _BlockedMLPs(torch.autograd.Function):
    @staticmethod
    def forward(ctx, enc, per_ray, w_geo, w_head, b_head, k: int, rays_per_block: int, dtype, n_density: int, *params):
        ctx.out_dtype = params[0].dtype
        w_geo, per_ray = w_geo.to(dtype), per_ray.to(dtype)
        params = tuple(p.to(dtype) for p in params)         # no copy where dtype is theirs
        density, colour = _split(params, n_density)
        n, r = enc.shape[0], per_ray.shape[0]
        heads = enc.new_empty(n, w_head.shape[0], dtype=ctx.out_dtype)
        logits = enc.new_empty(n, colour[-1][0].shape[0], dtype=ctx.out_dtype)
        blocks = []
        for r0 in range(0, r, rays_per_block):
            r1 = min(r, r0 + rays_per_block)
            d, lg, inputs = _forward_block(enc[r0 * k:r1 * k].to(dtype), per_ray[r0:r1], k, density, w_geo, colour)
            heads[r0 * k:r1 * k] = linear(d.to(w_head.dtype), w_head, b_head)
            logits[r0 * k:r1 * k] = lg
            blocks.append(inputs)
        ctx.k, ctx.rays_per_block, ctx.n_density, ctx.n_params = k, rays_per_block, n_density, len(params)
        ctx.save_for_backward(w_geo, w_head, *params, *(t for inputs in blocks for t in inputs))   # freed after
        return heads, logits

    @staticmethod
    def backward(ctx, g_heads, g_logits):
        w_geo, w_head, *saved = ctx.saved_tensors
        params, saved_inputs = saved[:ctx.n_params], saved[ctx.n_params:]
        nd, k, step = ctx.n_density, ctx.k, ctx.rays_per_block
        density, colour = _split(params, nd)
        dt = ctx.out_dtype
        grads = {"w_geo": torch.zeros_like(w_geo, dtype=dt), "w_head": torch.zeros_like(w_head),
                 "b_head": w_head.new_zeros(w_head.shape[0]),
                 "density": [(torch.zeros_like(w, dtype=dt), torch.zeros_like(b, dtype=dt)) for w, b in density],
                 "colour": [(torch.zeros_like(w, dtype=dt), torch.zeros_like(b, dtype=dt)) for w, b in colour]}
        g_heads, g_logits = g_heads.to(w_head.dtype).contiguous(), g_logits.to(w_geo.dtype).contiguous()
        n = g_heads.shape[0]
        r = n // k
        g_enc = g_logits.new_empty(n, density[0][0].shape[1], dtype=dt)
        g_per_ray = g_logits.new_empty(r, w_geo.shape[0], dtype=dt)
        per_block = nd + 1 + len(colour)                # inputs saved per block: each layer's, and d
        density_t = [(w.t().contiguous(), b) for w, b in density]
        colour_t = [(w.t().contiguous(), b) for w, b in colour]
        w_geo_t = w_geo.t().contiguous()
        for b, r0 in enumerate(range(0, r, step)):
            r1 = min(r, r0 + step)
            s0, s1 = r0 * k, r1 * k
            inputs = saved_inputs[b * per_block:(b + 1) * per_block]
            g_h = g_heads[s0:s1]
            _add_product(grads["w_head"], g_h, inputs[nd].to(w_head.dtype), grads["b_head"])
            g_d = torch.mm(g_h, w_head).to(w_geo.dtype)
            g_enc[s0:s1], g_per_ray[r0:r1] = _backward_block(g_d, g_logits[s0:s1], inputs, k, density_t,
                                                             w_geo_t, colour_t, grads)
        flat = [t for pair in grads["density"] + grads["colour"] for t in pair]
        return (g_enc, g_per_ray, grads["w_geo"], grads["w_head"], grads["b_head"], None, None, None, None, *flat)


def blocked_mlps(enc: torch.Tensor, per_ray: torch.Tensor, w_geo: torch.Tensor, w_head: torch.Tensor,
                 b_head: torch.Tensor, k: int, density_mlp: nn.Sequential, colour_layers: list[nn.Linear],
                 dtype: torch.dtype | None = None, row_block: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(heads, logits) for ``enc`` (R·K, E) on R rays of K samples: ``density_mlp`` (Linear, ReLU, …, Linear) gives
    d (R·K, 1 + geo); ``heads = d·w_headᵀ + b_head`` (R·K, M) are the linear read-outs of d that the caller needs
    (σ's d₀, the lamp head), in the parameters' dtype; ``w_geo`` (H, 1 + geo) the colour MLP's first layer on d
    (column 0, for d₀, zero); ``per_ray`` (R, H) its per-ray part with the bias; ``colour_layers`` the colour MLP's
    later linear layers (ReLU between); ``dtype`` the matmuls' dtype (default: the parameters'); ``row_block`` rows
    per block (default :data:`TRAIN_ROW_BLOCK`)."""
    density = [m for m in density_mlp if isinstance(m, nn.Linear)]
    params = [t for m in density + list(colour_layers) for t in (m.weight, m.bias)]
    rays_per_block = max(1, (row_block or TRAIN_ROW_BLOCK) // k)
    return _BlockedMLPs.apply(enc, per_ray, w_geo, w_head, b_head, k, rays_per_block, dtype or params[0].dtype,
                              len(density), *params)
