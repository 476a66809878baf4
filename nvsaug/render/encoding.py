"""Multi-resolution hash-grid encoding (Müller et al. 2022) and the spherical-harmonic view encoding.

Level ``l`` of ``L`` has ``N_l = floor(N_min · b^l)`` cells per axis, ``b = exp((ln N_max − ln N_min)/(L−1))``,
and a table of ``T = 2^log2_table_size`` feature vectors (``F`` each). For ``x ∈ [0,1]³``:
``p = x·N_l``, ``c₀ = min(⌊p⌋, N_l − 1)``, ``w = p − c₀``; the output is the trilinear blend of the 8 corner
features. A corner's index is dense ``i + j(N+1) + k(N+1)²`` when ``(N+1)³ ≤ T``, else the spatial hash
``(i ⊕ 2654435761·j ⊕ 805459861·k) mod T`` (uint32 arithmetic). Output ``(B, L·F)`` (level-major).

Two implementations with identical values: :func:`hash_encode_torch` (pure torch, any device,
autograd w.r.t. table and x) and the fused C++/OpenMP kernel (CPU, gradient w.r.t. the table only).
"""

from __future__ import annotations

import math

import torch
from torch import nn
from nvsaug.errors import ConfigError

PRIMES = (1, 2654435761, 805459861)


def level_resolutions(levels: int, base: int, finest: int) -> list[int]:
    if levels == 1:
        return [int(base)]
    b = math.exp((math.log(finest) - math.log(base)) / (levels - 1))
    return [int(math.floor(base * b**l + 1e-6)) for l in range(levels)]


def hash_encode_torch(x: torch.Tensor, table: torch.Tensor, res: torch.Tensor) -> torch.Tensor:
    """Reference hash-grid encoding. ``x`` (B,3) in [0,1], ``table`` (L,T,F), ``res`` (L,) int64 → (B, L·F)."""
    L, T, F = table.shape
    res = res.to(x.device)
    stride = res + 1
    dense = (stride**3) <= T                                  # (L,)
    p = x.clamp(0, 1)[:, None, :] * res[None, :, None].to(x.dtype)   # (B,L,3)
    c0 = torch.minimum(p.detach().floor().long(), (res - 1)[None, :, None])
    w = p - c0.to(x.dtype)
    flat = table.reshape(L * T, F)
    level_off = (torch.arange(L, device=x.device) * T)[None, :]
    out = None
    for corner in range(8):
        d = [(corner >> k) & 1 for k in range(3)]
        ci = c0 + torch.tensor(d, device=x.device)[None, None, :]
        i, j, k = ci.unbind(-1)
        idx_dense = i + j * stride[None] + k * (stride * stride)[None]
        idx_hash = (i ^ (j * PRIMES[1]) ^ (k * PRIMES[2])) & (T - 1)
        idx = torch.where(dense[None], idx_dense, idx_hash) + level_off
        wt = ((w[..., 0] if d[0] else 1 - w[..., 0]) * (w[..., 1] if d[1] else 1 - w[..., 1])
              * (w[..., 2] if d[2] else 1 - w[..., 2]))
        term = flat[idx] * wt[..., None]                       # (B,L,F)
        out = term if out is None else out + term
    return out.reshape(x.shape[0], L * F)


class _FusedHashEncode(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, table, res, ext, contract):
        ctx.save_for_backward(x, res)
        ctx.shape = table.shape
        ctx.ext = ext
        ctx.contract = contract
        return ext.forward(x, table, res, contract)

    @staticmethod
    def backward(ctx, grad_out):
        x, res = ctx.saved_tensors
        _, T, F = ctx.shape
        gtab = ctx.ext.backward(grad_out, x, res, T, F, ctx.contract) if ctx.needs_input_grad[1] else None
        return None, gtab, None, None, None


def hash_encode_fused(x: torch.Tensor, table: torch.Tensor, res: torch.Tensor, ext=None,
                      contract: bool = False) -> torch.Tensor:
    """Fused CPU kernel (raises if the extension cannot be built); no gradient w.r.t. ``x``.

    ``contract=True`` takes normalised-world points and applies ``u = (contract(x) + 2)/4`` inside the kernel.
    """
    if ext is None:
        from nvsaug.render._ext import load_hashgrid_ext

        ext = load_hashgrid_ext()
        if ext is None:
            raise RuntimeError("fused hash-grid kernel unavailable (see the build warning)")
    return _FusedHashEncode.apply(x.contiguous(), table, res.cpu(), ext, contract)


class HashGrid(nn.Module):
    """Learnable hash-grid encoding; uses the fused kernel on the CPU when ``use_fused`` and available."""

    def __init__(self, levels: int = 12, features_per_level: int = 2, log2_table_size: int = 15,
                 base_resolution: int = 16, max_resolution: int = 512, use_fused: bool = True,
                 init_scale: float = 1e-4):
        super().__init__()
        self.levels, self.features = levels, features_per_level
        self.table_size = 2**log2_table_size
        self.register_buffer("res", torch.tensor(level_resolutions(levels, base_resolution, max_resolution),
                                                 dtype=torch.int64), persistent=False)
        self.table = nn.Parameter(torch.empty(levels, self.table_size, features_per_level).uniform_(-init_scale, init_scale))
        self.use_fused = use_fused
        self._ext = None
        if use_fused:
            from nvsaug.render._ext import load_hashgrid_ext

            self._ext = load_hashgrid_ext()

    @property
    def out_dim(self) -> int:
        return self.levels * self.features

    @property
    def fused_active(self) -> bool:
        return self._ext is not None and self.table.device.type == "cpu"

    def forward(self, x: torch.Tensor, contract: bool = False) -> torch.Tensor:
        """Encode ``x ∈ [0,1]³`` or, with ``contract``, normalised-world points (``u = (contract(x)+2)/4``)."""
        if self.fused_active and x.dtype == self.table.dtype and not (x.requires_grad and torch.is_grad_enabled()):
            return _FusedHashEncode.apply(x.contiguous(), self.table, self.res, self._ext, contract)
        if contract:
            from nvsaug.render.contraction import contract as _contract

            x = (_contract(x) + 2.0) * 0.25
        return hash_encode_torch(x, self.table, self.res)


def sh_encode(d: torch.Tensor, degree: int = 4) -> torch.Tensor:
    """Real spherical harmonics of unit directions ``d`` (…,3), degrees ``0..degree−1`` → ``degree²`` values."""
    if not 1 <= degree <= 4:
        raise ConfigError(f"sh_degree must be 1..4, got {degree}")
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    out = [torch.full_like(x, 0.28209479177387814)]
    if degree > 1:
        out += [-0.48860251190291987 * y, 0.48860251190291987 * z, -0.48860251190291987 * x]
    if degree > 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [1.0925484305920792 * x * y, -1.0925484305920792 * y * z, 0.94617469575755997 * zz - 0.31539156525251999,
                -1.0925484305920792 * x * z, 0.54627421529603959 * (xx - yy)]
    if degree > 3:
        out += [0.59004358992664352 * y * (-3 * xx + yy), 2.8906114426405538 * x * y * z,
                0.45704579946446572 * y * (1 - 5 * zz), 0.3731763325901154 * z * (5 * zz - 3),
                0.45704579946446572 * x * (1 - 5 * zz), 1.4453057213202769 * z * (xx - yy),
                0.59004358992664352 * x * (-xx + 3 * yy)]
    return torch.stack(out, dim=-1)
