"""The C++ composite of renders (``csrc/composite.cpp``) against the torch composite it replaces without gradients:
water or clear, with and without the lamp and its per-point shares, one or per-ray exposure gains."""

import pytest
import torch

from nvsaug.render.field import Field
from nvsaug.render.renderer import composite, composite_fused, fused_composite_ext
from tests.render.conftest import tiny_conf


def _rays(R=300, K=24, seed=0):
    """Sorted intervals along R rays, densities with a surface somewhere on most rays, colours, z_scale."""
    g = torch.Generator().manual_seed(seed)
    edges = torch.sort(torch.rand(R, K + 1, generator=g) * 3.0 + 0.05, dim=1).values
    t0, t1 = edges[:, :-1].contiguous(), edges[:, 1:].contiguous()
    sigma = torch.rand(R, K, generator=g) * 0.2
    hit = torch.randint(0, K, (R,), generator=g)
    sigma[torch.arange(R), hit] += torch.rand(R, generator=g) * 400.0 * (torch.rand(R, generator=g) > 0.2)
    rgb = torch.rand(R, K, 3, generator=g)
    z_scale = torch.rand(R, generator=g) * 0.5 + 0.5
    return sigma, rgb, t0, t1, z_scale, torch.randn(R, K, generator=g)


def _reference(field, sigma, rgb, t0, t1, scale, z_scale, logit, gain):
    out, w, acc, s_mid = composite(sigma, rgb, t0, t1, scale, field.medium(), field.background, field.lamp,
                                   z_scale, logit)
    if gain is not None:
        out = out * gain
    z = z_scale[:, None] * s_mid
    accc = acc.clamp_min(1e-6)
    depth = (w * z).sum(1) / accc
    std = ((w * (z - depth[:, None]) ** 2).sum(1) / accc).clamp_min(0).sqrt()
    return out, acc, depth, std


def _perturb(field: Field, seed: int) -> None:
    """Move every photometric parameter away from its start, so that each term counts."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in [field.background] + ([field.medium_attn, field.medium_bs, field.medium_colour]
                                       if field.water_medium else []):
            p.add_(torch.randn(p.shape, generator=g))
        if field.lamp is not None:
            for p in (field.lamp.ambient, field.lamp.power, field.lamp.spot_knots):
                p.add_(0.5 * torch.randn(p.shape, generator=g))
            field.lamp.ref_m.fill_(1.7)


@pytest.mark.parametrize("water,lamp,local,gain", [(True, True, True, "ray"), (True, True, False, "one"),
                                                   (False, True, True, None), (False, False, False, "one"),
                                                   (True, False, False, None)])
def test_fused_composite_equals_the_torch_composite(ext, water, lamp, local, gain):
    field = Field(tiny_conf(water_medium=water, lamp=lamp, lamp_local=local, max_resolution=64), n_images=2)
    _perturb(field, 1)
    sigma, rgb, t0, t1, z_scale, logit = _rays()
    logit = logit if local else None
    g = {"ray": torch.rand(len(sigma), 3) + 0.5, "one": torch.tensor([[1.3, 0.8, 1.1]]), None: None}[gain]
    scale = 1.8
    with torch.no_grad():
        assert fused_composite_ext(field, sigma) is ext
        got = composite_fused(ext, field, sigma, rgb, t0, t1, scale, z_scale, logit, g)
        want = _reference(field, sigma, rgb, t0, t1, scale, z_scale, logit, g)
    for name, a, b in zip(("rgb", "acc", "depth", "depth_std"), got, want):
        assert a.shape == b.shape, name
        assert torch.allclose(a, b, rtol=2e-5, atol=2e-6), (name, float((a - b).abs().max()))
    assert float(want[1].min()) < 0.5 < float(want[1].max())          # transparent and opaque rays both tested


def test_fused_composite_only_without_gradients(ext):
    field = Field(tiny_conf(water_medium=True, lamp=True, max_resolution=64), n_images=2)
    sigma = torch.rand(4, 8)
    assert fused_composite_ext(field, sigma) is None                  # training: the torch path (autograd)
    with torch.no_grad():
        assert fused_composite_ext(field, sigma.double()) is None     # float32 only
        assert fused_composite_ext(field, sigma) is ext
