"""The nerfacto-like radiance field.

``σ(x), c(x, d, a)`` with
    u  = (contract(x) + 2) / 4 ∈ [0,1]³,  contract(x) = x if ‖x‖∞ ≤ 1 else (2 − 1/‖x‖∞)·x/‖x‖∞
    h  = MLP_σ(HashGrid(u)),   σ = exp(h₀ − 1) (truncated-exp gradient),   g = h₁..
    c  = sigmoid(MLP_c([g, SH(d), a]))        a = per-image appearance embedding (mean at render time)
Inference precision (``FieldConfig.inference_dtype``): without gradients (rendering, the coarse pass, occupancy
updates) the MLPs run on blocks of rows so the hidden activations stay in cache, and may run in bfloat16 — ``auto``
does so on CPUs whose flags list native bf16 (``avx512_bf16`` / ``amx_bf16``: oneDNN linear+ReLU, measured ≈ 10× the
fp32 eager rate on such a CPU) and on CUDA (autocast). On a CPU without them oneDNN emulates bf16 and is slower than
fp32 (measured on an AVX-512 Xeon without bf16: 0.8–0.9 M samples/s bf16 against 1.9 M/s blocked fp32), so ``auto``
stays fp32 there. The hash-grid encoding, σ = exp(·) and the colour sigmoid stay fp32. bf16 renders differ from
fp32 by ≈ 65 dB PSNR.
Optional water medium (SeaThru-NeRF): per-channel attenuation ``σ_attn``, backscatter density ``σ_bs`` and
colour ``c_bs`` (global, in 1/metre), see :mod:`nvsaug.render.renderer`; optional camera lamp (the colour is lit by
a light at the camera, brighter at shorter range), see :mod:`nvsaug.render.lamp`; optional per-image exposure
``C_j = exp(e_j) ⊙ C`` on the composite (object and water alike).
"""

from __future__ import annotations

import os
from functools import lru_cache

import torch
from torch import nn
from torch.nn import functional as F

from nvsaug.errors import ConfigError
from nvsaug.render.blocked_mlp import blocked_mlps, linear, onednn_linear
from nvsaug.render.config import FieldConfig
from nvsaug.render.contraction import contract  # noqa: F401 - re-exported
from nvsaug.render.encoding import HashGrid, sh_encode
from nvsaug.render.lamp import Lamp


def _cpu_flags() -> set[str]:
    """The CPU's feature flags (Linux ``/proc/cpuinfo``; empty elsewhere)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def _mkldnn_bf16_available() -> bool:
    """oneDNN can run bf16 linear layers here (natively or emulated)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported()) and hasattr(torch.ops.mkldnn, "_linear_pointwise")
    except Exception:  # noqa: BLE001 - older torch / no oneDNN
        return False


@lru_cache(maxsize=None)
def _cpu_has_fast_bf16() -> bool:
    """bf16 is faster than fp32 here: oneDNN is available and the CPU has native bf16 instructions."""
    return _mkldnn_bf16_available() and bool({"avx512_bf16", "amx_bf16"} & _cpu_flags())


PRECISION_ENV = "NVSAUG_MLP_PRECISION"


def forced_precision() -> str | None:
    """``$NVSAUG_MLP_PRECISION``: ``auto`` / unset (the config decides), ``fp32`` or ``bf16`` (forced on any CPU; a
    CPU without native bf16 emulates it: slow, but the same path)."""
    v = os.environ.get(PRECISION_ENV, "auto").strip().lower()
    if v in ("", "auto"):
        return None
    if v not in ("fp32", "bf16"):
        raise ConfigError(f"{PRECISION_ENV} must be auto, fp32 or bf16, got {v!r}; unset it for auto")
    return "float32" if v == "fp32" else "bfloat16"


def inference_mode(device: torch.device, dtype: str, train_dtype: str = "float32") -> str:
    """How MLPs run: ``onednn`` (CPU bf16, fused linear+ReLU, row blocks), ``blocked`` (fp32 without gradients, row
    blocks), ``autocast`` (bf16 autocast, with or without gradients) or ``fp32`` (eager, with gradients).

    ``dtype``: without gradients, ``auto`` (bf16 where the hardware runs it faster), ``bfloat16`` (force) or
    ``float32``. ``train_dtype``: with gradients, the same choices; ``auto`` is bf16 autocast only on a CPU with native
    bf16 (measured there: the MLPs' forward + backward at 73,728 samples 2.2× faster than fp32).
    """
    for name, v in (("inference_dtype", dtype), ("train_dtype", train_dtype)):
        if v not in ("auto", "bfloat16", "float32"):
            raise ConfigError(f"{name} must be auto, bfloat16 or float32, got {v!r}")
    forced = forced_precision()
    dtype = forced or dtype
    if torch.is_grad_enabled():
        train_dtype = forced or train_dtype
        fast = device.type == "cpu" and _cpu_has_fast_bf16()
        return "autocast" if train_dtype == "bfloat16" or (train_dtype == "auto" and fast) else "fp32"
    if device.type == "cpu":
        if dtype == "bfloat16" or (dtype == "auto" and _cpu_has_fast_bf16()):
            return "onednn" if _mkldnn_bf16_available() else "autocast"
        return "blocked"
    return "fp32" if dtype == "float32" else "autocast"


def _bf16_params(lin: nn.Linear) -> tuple[torch.Tensor, torch.Tensor]:
    """bf16 copies of a layer's weight and bias, recast when the parameters change (``_version``)."""
    key = (lin.weight._version, lin.bias._version, lin.weight.data_ptr())
    cached = getattr(lin, "_bf16_cache", None)
    if cached is None or cached[0] != key:
        cached = (key, lin.weight.detach().to(torch.bfloat16), lin.bias.detach().to(torch.bfloat16))
        lin._bf16_cache = cached
    return cached[1], cached[2]


_ROW_BUCKET = 4096      # oneDNN builds a primitive per shape: bucketed row counts keep its cache warm
_ROW_BLOCK = 16384      # rows per pass through all layers (hidden activations stay in cache: ≈ 3× here)
COLOUR_MIN_WEIGHT = 1e-5  # renders: samples with a compositing weight at most this get no colour (Field.render_forward)


def _chain(linears: list[nn.Linear], h: torch.Tensor) -> torch.Tensor:
    """The layers on ``h`` (bf16 or fp32), ReLU between, through :func:`nvsaug.render.blocked_mlp.linear`. oneDNN
    builds a kernel per shape: rows are padded to a multiple of ``_ROW_BUCKET`` so that its cache stays warm (fp32
    matmuls of varying row counts measured 3× slower unpadded, 0.8× MKL's padded)."""
    n = h.shape[0]
    pad = -n % _ROW_BUCKET if onednn_linear(h.dtype) else 0
    if pad:
        h = torch.nn.functional.pad(h, (0, 0, 0, pad))
    for i, lin in enumerate(linears):
        W, b = _bf16_params(lin) if h.dtype == torch.bfloat16 else (lin.weight, lin.bias)
        h = linear(h, W, b, relu=i < len(linears) - 1)
    return h[:n]


def run_mlp(seq: nn.Sequential, h: torch.Tensor, mode: str) -> torch.Tensor:
    """``seq`` (Linear, ReLU, …, Linear) on ``h``, rows in blocks of ``_ROW_BLOCK`` in the gradient-free modes;
    ``onednn``: bf16 in and out, ReLU fused into the matmul; ``blocked``: fp32."""
    if mode == "fp32":
        return seq(h)
    if mode == "autocast":
        with torch.autocast(h.device.type, dtype=torch.bfloat16):
            return seq(h)
    linears = [m for m in seq if isinstance(m, nn.Linear)]
    if mode == "onednn":
        h, dt = h.to(torch.bfloat16), torch.bfloat16
    elif mode == "blocked":
        h, dt = h.float(), torch.float32
    else:
        raise ValueError(f"run_mlp: unknown mode {mode!r}")
    if h.shape[0] <= _ROW_BLOCK:
        return _chain(linears, h)
    out = torch.empty(h.shape[0], linears[-1].out_features, dtype=dt, device=h.device)
    for s in range(0, h.shape[0], _ROW_BLOCK):
        out[s:s + _ROW_BLOCK] = _chain(linears, h[s:s + _ROW_BLOCK])
    return out


class _TruncExp(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return torch.exp(x)

    @staticmethod
    def backward(ctx, g):
        (x,) = ctx.saved_tensors
        return g * torch.exp(x.clamp(max=15))


def trunc_exp(x: torch.Tensor) -> torch.Tensor:
    return _TruncExp.apply(x)


def mlp(din: int, hidden: int, dout: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = din
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.ReLU(inplace=True)]
        d = hidden
    mods.append(nn.Linear(d, dout))
    return nn.Sequential(*mods)


class Field(nn.Module):
    def __init__(self, conf: FieldConfig, n_images: int):
        super().__init__()
        self.conf = conf
        if conf.max_resolution is None:
            raise ConfigError("FieldConfig.max_resolution is None: the trainer sets it from the data "
                              "(nvsaug.render.trainer.finest_resolution); give a number to build a field without data")
        self.grid = HashGrid(conf.levels, conf.features_per_level, conf.log2_table_size, conf.base_resolution,
                             conf.max_resolution, use_fused=conf.use_fused)
        self.density_mlp = mlp(self.grid.out_dim, conf.hidden_dim, 1 + conf.geo_feat_dim, 1)
        self.sh_degree = conf.sh_degree
        self.colour_mlp = mlp(conf.geo_feat_dim + conf.sh_degree**2 + conf.appearance_dim, conf.colour_hidden_dim, 3,
                              conf.colour_layers)
        self.appearance = nn.Embedding(max(n_images, 1), conf.appearance_dim)
        nn.init.normal_(self.appearance.weight, 0.0, 0.01)
        self.background = nn.Parameter(torch.zeros(3))
        self.water_medium = conf.water_medium
        if conf.water_medium:
            # softplus parameters: σ_attn, σ_bs in 1/m; c_bs via sigmoid
            self.medium_attn = nn.Parameter(torch.full((3,), -2.0))
            self.medium_bs = nn.Parameter(torch.full((3,), -2.0))
            self.medium_colour = nn.Parameter(torch.zeros(3))
        self.lamp = Lamp(conf.lamp_gamma) if conf.lamp else None
        # per-point lamp-share offset δ(x) = w·g + b from the geometry features (0 at the start: the global share)
        self.lamp_head = nn.Linear(conf.geo_feat_dim, 1) if conf.lamp and conf.lamp_local else None
        if self.lamp_head is not None:
            nn.init.zeros_(self.lamp_head.weight)
            nn.init.zeros_(self.lamp_head.bias)
        self.exposure = nn.Embedding(max(n_images, 1), 3) if conf.exposure else None   # log-gain e_j per image
        if self.exposure is not None:
            nn.init.zeros_(self.exposure.weight)

    # -- density ------------------------------------------------------------------------------------------
    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.grid(x.contiguous(), contract=True)

    def density_head(self, enc: torch.Tensor, mode: str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """σ (B,) fp32 and the geometry features (B, geo) from encodings (bf16 when the MLPs run in bf16);
        ``mode`` as :func:`inference_mode` (default: from the config)."""
        h = self.density_out(enc, mode)
        return trunc_exp(h[:, 0].float() - 1.0), h[:, 1:]

    def density_out(self, enc: torch.Tensor, mode: str | None = None) -> torch.Tensor:
        """The density MLP's output ``h`` (B, 1 + geo) from encodings: σ = exp(h₀ − 1), the geometry features
        h₁..; ``mode`` as :func:`inference_mode` (default: from the config)."""
        mode = mode or inference_mode(enc.device, self.conf.inference_dtype, self.conf.train_dtype)
        return run_mlp(self.density_mlp, enc, mode)

    def density_and_geo(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.density_head(self.encode(x))

    def density(self, x: torch.Tensor) -> torch.Tensor:
        return self.density_and_geo(x)[0]

    # -- colour -------------------------------------------------------------------------------------------------
    def appearance_code(self, image_idx: torch.Tensor | None, n: int, device) -> torch.Tensor:
        if image_idx is None:
            return self.appearance.weight.mean(0, keepdim=True).expand(n, -1)
        return self.appearance(image_idx)

    def lamp_logit(self, geo: torch.Tensor) -> torch.Tensor | None:
        """Per-point lamp-share offset δ (B,) fp32 from geometry features (B, geo), or None (no per-point share)."""
        if self.lamp_head is None:
            return None
        return F.linear(geo.to(self.lamp_head.weight.dtype), self.lamp_head.weight, self.lamp_head.bias)[:, 0]

    def _read_outs(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The linear read-outs of the density MLP's output d = [d₀, g] that :meth:`forward` needs, as one
        (M, 1 + geo) matrix and (M,) bias: row 0 picks d₀ (σ = exp(d₀ − 1)); row 1, with a per-point lamp share, is
        the lamp head [0, w]·d + b = δ (:meth:`lamp_logit`). Gradients reach the lamp head through it."""
        w = self.density_mlp[-1].weight
        pick = torch.zeros(1, w.shape[0], dtype=w.dtype, device=w.device)
        pick[0, 0] = 1.0
        if self.lamp_head is None:
            return pick, pick.new_zeros(1)
        return (torch.cat([pick, F.pad(self.lamp_head.weight.to(w.dtype), (1, 0))]),
                torch.cat([pick.new_zeros(1), self.lamp_head.bias.to(w.dtype)]))

    def forward(self, x: torch.Tensor, d: torch.Tensor, app: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """σ (R,K), rgb (R,K,3) and the lamp-share offsets δ (R,K) (None without a per-point share,
        :meth:`lamp_logit`) at points ``x`` (R,K,3) (normalised world) on rays with unit directions ``d`` (R,3)
        and appearance codes ``app`` (R,A).

        The colour MLP's first layer ``W·[g, SH(d), a] + b`` is split into a per-sample part ``W_g·g`` and a
        per-ray part ``W_{d,a}·[SH(d), a] + b`` (the same for the K samples of a ray). With gradients on the CPU both
        MLPs run on blocks of rows, in fp32 or bf16 (:mod:`nvsaug.render.blocked_mlp`).
        """
        R, K = x.shape[:2]
        per_ray_in = torch.cat([sh_encode(d, self.sh_degree), app], dim=-1)
        mode = inference_mode(x.device, self.conf.inference_dtype, self.conf.train_dtype)
        if mode in ("onednn", "blocked"):
            return self._forward_blocks(x, per_ray_in, mode)
        first = self.colour_mlp[0]
        g = self.conf.geo_feat_dim
        enc = self.encode(x.reshape(R * K, 3))
        # W_g·g as [0, W_g]·[d₀, g] on the density MLP's whole output d: a contiguous operand with 16 columns,
        # not a 15-column view (measured: the layer's forward + backward matmuls 10.8 → 5.8 ms at 73,728 rows)
        w_geo = F.pad(first.weight[:, :g], (1, 0))
        w_head, b_head = self._read_outs()
        if x.device.type == "cpu":                     # fp32 or bf16 (where autocast would be): blocks of rows
            per_ray = F.linear(per_ray_in, first.weight[:, g:], first.bias)
            heads, logits = blocked_mlps(enc, per_ray, w_geo, w_head, b_head, K, self.density_mlp,
                                         [m for m in self.colour_mlp[2:] if isinstance(m, nn.Linear)],
                                         dtype=torch.bfloat16 if mode == "autocast" else first.weight.dtype)
        else:
            with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=mode == "autocast"):
                per_ray = F.linear(per_ray_in, first.weight[:, g:], first.bias)
                h_density = self.density_out(enc, mode)
                h = F.linear(h_density, w_geo).reshape(R, K, -1) + per_ray[:, None, :]
                logits = self.colour_mlp[2:](torch.relu(h).reshape(R * K, -1))
            heads = F.linear(h_density.to(w_head.dtype), w_head, b_head)
        sigma = trunc_exp(heads[:, 0].to(x.dtype) - 1.0)
        rgb = torch.sigmoid(logits.to(x.dtype))
        delta = heads[:, 1].to(x.dtype).reshape(R, K) if self.lamp_head is not None else None
        return sigma.reshape(R, K), rgb.reshape(R, K, 3), delta

    def _forward_blocks(self, x: torch.Tensor, per_ray_in: torch.Tensor, mode: str
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Gradient-free CPU path (``mode`` onednn = bf16 or blocked = fp32): encoding → density MLP → colour MLP on
        blocks of rays, so the activations stay in cache; the colour MLP's input is the concatenation
        ``[g, SH(d), a]``."""
        R, K = x.shape[:2]
        sigma = torch.empty(R, K, device=x.device)
        rgb = torch.empty(R, K, 3, device=x.device)
        delta = torch.empty(R, K, device=x.device) if self.lamp_head is not None else None
        per_ray_in = per_ray_in.to(torch.bfloat16 if mode == "onednn" else torch.float32)
        step = max(1, _ROW_BLOCK // K)
        for r0 in range(0, R, step):
            r1 = min(R, r0 + step)
            n = r1 - r0
            sig, geo = self.density_head(self.encode(x[r0:r1].reshape(n * K, 3)), mode)
            sigma[r0:r1] = sig.reshape(n, K)
            if delta is not None:
                delta[r0:r1] = self.lamp_logit(geo).reshape(n, K)
            inp = torch.cat([geo.reshape(n, K, -1), per_ray_in[r0:r1, None, :].expand(n, K, -1)], dim=-1)
            rgb[r0:r1] = torch.sigmoid(run_mlp(self.colour_mlp, inp.reshape(n * K, -1), mode).float()).reshape(n, K, 3)
        return sigma, rgb, delta

    def render_forward(self, x: torch.Tensor, d: torch.Tensor, app: torch.Tensor, weights_of
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None] | None:
        """:meth:`forward` for renders on the CPU without gradients, with the colour MLP run only where a sample
        contributes: ``weights_of(σ)`` (R,K) gives the compositing weights, and samples with ``w ≤ COLOUR_MIN_WEIGHT``
        keep colour 0 (their share of a pixel is at most K·1e-5, against 1/255 for one 8-bit step). None where this
        path does not apply (gradients, another device: use :meth:`forward`)."""
        mode = inference_mode(x.device, self.conf.inference_dtype, self.conf.train_dtype)
        if mode not in ("onednn", "blocked"):
            return None
        R, K = x.shape[:2]
        per_ray_in = torch.cat([sh_encode(d, self.sh_degree), app], dim=-1)
        per_ray_in = per_ray_in.to(torch.bfloat16 if mode == "onednn" else torch.float32)
        sigma = torch.empty(R, K, device=x.device)
        geo = None
        step = max(1, _ROW_BLOCK // K)
        for r0 in range(0, R, step):
            r1 = min(R, r0 + step)
            sig, g = self.density_head(self.encode(x[r0:r1].reshape((r1 - r0) * K, 3)), mode)
            if geo is None:
                geo = torch.empty(R * K, g.shape[-1], dtype=g.dtype, device=x.device)
            sigma[r0:r1] = sig.reshape(r1 - r0, K)
            geo[r0 * K:r1 * K] = g
        need = torch.nonzero((weights_of(sigma) > COLOUR_MIN_WEIGHT).reshape(-1)).squeeze(1)
        rgb = torch.zeros(R * K, 3, device=x.device)
        for a in range(0, need.numel(), _ROW_BLOCK):
            idx = need[a:a + _ROW_BLOCK]
            inp = torch.cat([geo[idx], per_ray_in[idx // K]], dim=-1)
            rgb[idx] = torch.sigmoid(run_mlp(self.colour_mlp, inp, mode).float())
        delta = None if self.lamp_head is None else self.lamp_logit(geo).reshape(R, K)
        return sigma, rgb.reshape(R, K, 3), delta

    def exposure_gain(self, image_idx: torch.Tensor | None) -> torch.Tensor | None:
        """Per-ray gain ``exp(e_j)`` (R,3) of the rays' images, or None (no exposure model / no image)."""
        if self.exposure is None or image_idx is None:
            return None
        return torch.exp(self.log_gain(self.exposure(image_idx)))

    def log_gain(self, e: torch.Tensor) -> torch.Tensor:
        """Log-gains (…,3) from exposure parameters ``e`` (…,3): as they are, or their channel mean on all three
        (``FieldConfig.exposure_colour`` off: one gain per frame)."""
        return e if self.conf.exposure_colour else e.mean(-1, keepdim=True).expand_as(e)

    def medium(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
        if not self.water_medium:
            return None
        sp = nn.functional.softplus
        return sp(self.medium_attn), sp(self.medium_bs), torch.sigmoid(self.medium_colour)
