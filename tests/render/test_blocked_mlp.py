"""The training path's blocked MLPs give eager autograd's outputs and gradients (fp32), or autocast's (bf16)."""

import pytest
import torch
from torch.nn import functional as F

from nvsaug.render import blocked_mlp
from nvsaug.render.config import FieldConfig
from nvsaug.render.encoding import sh_encode
from nvsaug.render.field import Field, trunc_exp


def _eager(field: Field, x: torch.Tensor, d: torch.Tensor, app: torch.Tensor, bf16: bool = False):
    """The reference: the same maths as Field.forward, one op at a time on all rows (bf16: under autocast), the
    geometry features a view."""
    R, K = x.shape[:2]
    enc = field.encode(x.reshape(R * K, 3))
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        h = field.density_mlp(enc)
        geo = h[:, 1:]
        first = field.colour_mlp[0]
        g = geo.shape[1]
        per_ray_in = torch.cat([sh_encode(d, field.sh_degree), app], dim=-1)
        per_ray = F.linear(per_ray_in, first.weight[:, g:], first.bias)
        c = F.linear(geo, first.weight[:, :g]).reshape(R, K, -1) + per_ray[:, None]
        logits = field.colour_mlp[2:](torch.relu(c).reshape(R * K, -1))
    rgb = torch.sigmoid(logits.to(x.dtype))
    sigma = trunc_exp(h[:, 0].to(x.dtype) - 1.0)
    return sigma.reshape(R, K), rgb.reshape(R, K, 3), field.lamp_logit(geo).reshape(R, K)


def _outputs_and_grads(fn, field, x, d, idx):
    field.zero_grad()
    sigma, rgb, delta = fn(field, x, d, field.appearance(idx))
    w = torch.linspace(0.1, 1.0, x.shape[1], dtype=x.dtype)
    loss = (sigma * w).sum() + (rgb ** 2 * torch.tensor([1.0, 2.0, 3.0], dtype=x.dtype)).sum() + (delta ** 2).sum()
    loss.backward()
    grads = {n: p.grad.clone() for n, p in field.named_parameters() if p.grad is not None}
    return [sigma.detach(), rgb.detach(), delta.detach()], grads


@pytest.mark.parametrize("dtype,mlp,tol,matmuls", [
    (torch.float64, "fp32", 1e-11, "auto"), (torch.float32, "fp32", 2e-5, "onednn"),
    (torch.float32, "fp32", 2e-5, "onednn+mkl-wgrad"), (torch.float32, "fp32", 2e-5, "mkl"),
    (torch.float32, "bf16", 2e-2, "auto")])
def test_blocked_training_mlps_match_eager_autograd(monkeypatch, dtype, mlp, tol, matmuls):
    """fp32 (float64 parameters too) against eager autograd; bf16 against eager autocast, to bf16 rounding. fp32
    with each matmul route: oneDNN throughout, oneDNN with MKL's weight gradients (the AVX2 rule), MKL throughout."""
    monkeypatch.setenv("NVSAUG_MLP_PRECISION", mlp)     # this MLP path on any CPU (bf16 emulated where not native)
    if matmuls != "auto":
        if matmuls != "mkl" and not blocked_mlp.onednn_linear(torch.float32):
            pytest.skip("torch without oneDNN's linear")
        monkeypatch.setattr(blocked_mlp, "USE_ONEDNN", matmuls != "mkl")
        monkeypatch.setattr(blocked_mlp, "USE_ONEDNN_WGRAD", matmuls == "onednn")
    torch.manual_seed(0)
    conf = FieldConfig(max_resolution=256, lamp=True, water_medium=True, appearance_dim=4, train_dtype="float32")
    field = Field(conf, n_images=5).to(dtype)
    with torch.no_grad():                      # a trained-looking field: lamp head and appearance codes not zero
        field.lamp_head.weight.normal_(0, 0.3)
        field.appearance.weight.normal_(0, 0.5)
        field.grid.table.normal_(0, 0.5)
    R, K = 23, 9                               # 207 rows
    x = (torch.rand(R, K, 3, dtype=dtype) - 0.5) * 3.0
    d = F.normalize(torch.randn(R, 3, dtype=dtype), dim=-1)
    idx = torch.randint(0, 5, (R,))
    calls = []
    real = blocked_mlp._forward_block
    monkeypatch.setattr(blocked_mlp, "_forward_block", lambda *a: calls.append(a[0].shape[0]) or real(*a))
    monkeypatch.setattr(blocked_mlp, "TRAIN_ROW_BLOCK", 5 * K)   # 5 rays a block: 4 full blocks and one of 3 rays

    out, grads = _outputs_and_grads(lambda f, *a: f(*a), field, x, d, idx)
    ref_out, ref_grads = _outputs_and_grads(lambda *a: _eager(*a, bf16=mlp == "bf16"), field, x, d, idx)

    assert calls == [5 * K] * 4 + [3 * K]     # Field.forward took the blocked path, on the blocks expected
    for a, b in zip(out, ref_out):
        assert (a - b).abs().max() <= tol * b.abs().max()
    if mlp == "bf16":                          # the matmuls really ran in bf16: off fp32 by bf16 rounding
        fp32_rgb = _eager(field, x, d, field.appearance(idx))[1].detach()
        assert (out[1] - fp32_rgb).abs().max() > 1e-4 * fp32_rgb.abs().max()
    assert set(grads) == set(ref_grads)
    assert {"grid.table", "density_mlp.0.weight", "density_mlp.2.bias", "colour_mlp.0.weight", "colour_mlp.2.weight",
            "colour_mlp.4.bias", "lamp_head.weight", "appearance.weight"} <= set(grads)
    for name, g in ref_grads.items():
        scale = g.abs().max().item() + 1e-12
        assert (grads[name] - g).abs().max().item() <= tol * scale, name
        assert g.abs().max() > 0, name            # every compared gradient carries signal


def test_blocked_mlps_pass_gradcheck():
    torch.manual_seed(1)
    dens = torch.nn.Sequential(torch.nn.Linear(4, 6), torch.nn.ReLU(), torch.nn.Linear(6, 3)).double()
    col = [torch.nn.Linear(5, 5).double(), torch.nn.Linear(5, 2).double()]
    k = 3
    enc = torch.randn(4 * k, 4, dtype=torch.float64, requires_grad=True)
    per_ray = torch.randn(4, 5, dtype=torch.float64, requires_grad=True)
    w_geo = torch.randn(5, 3, dtype=torch.float64, requires_grad=True)
    w_head = torch.randn(2, 3, dtype=torch.float64, requires_grad=True)
    b_head = torch.randn(2, dtype=torch.float64, requires_grad=True)

    def f(enc, per_ray, w_geo, w_head, b_head):
        return blocked_mlp.blocked_mlps(enc, per_ray, w_geo, w_head, b_head, k, dens, col, row_block=2 * k)

    assert torch.autograd.gradcheck(f, (enc, per_ray, w_geo, w_head, b_head))
