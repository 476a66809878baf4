"""The training composite through water in C++ (``csrc/composite_train.cpp``) against the torch composite: values and
every gradient (σ, colours, the medium, the lamp before it), float64 and float32, and inside a training render."""

import pytest
import torch

from nvsaug.render import composite_train
from nvsaug.render.field import Field
from nvsaug.render.renderer import RayBundle, composite, render_rays
from tests.render.conftest import tiny_conf
from tests.render.test_composite_fused import _perturb


def _rays(dtype, R=300, K=24, seed=0):
    """Intervals with some of zero length, a surface on most rays (some opaque enough that T underflows), colours."""
    g = torch.Generator().manual_seed(seed)
    edges = torch.sort(torch.rand(R, K + 1, generator=g) * 3.0 + 0.05, dim=1).values
    edges[::7, 5] = edges[::7, 4]                                            # zero-length intervals
    sigma = torch.rand(R, K, generator=g) * 0.2
    hit = torch.randint(0, K, (R,), generator=g)
    sigma[torch.arange(R), hit] += torch.rand(R, generator=g) * 400.0 * (torch.rand(R, generator=g) > 0.2)
    sigma[::11, 3:] = 5e4                                                    # e^{-Σ sd} below float32's range
    rgb = torch.rand(R, K, 3, generator=g)
    cos_phi = torch.rand(R, generator=g) * 0.5 + 0.5
    logit = torch.randn(R, K, generator=g)
    cast = [t.to(dtype) for t in (sigma, rgb, edges[:, :-1].contiguous(), edges[:, 1:].contiguous(), cos_phi, logit)]
    return cast


def _run(field, ext, dtype, upstream_seed=1):
    """The composite's outputs and the gradients of a random linear function of (C, w, acc)."""
    sigma, rgb, t0, t1, cos_phi, logit = _rays(dtype)
    sigma.requires_grad_()
    rgb.requires_grad_()
    logit = logit.requires_grad_() if field.lamp_head is not None else None
    field.zero_grad(set_to_none=True)
    out, w, acc, s_mid = composite(sigma, rgb, t0, t1, 1.8, field.medium(), field.background, field.lamp, cos_phi,
                                   logit, ext=ext)
    g = torch.Generator().manual_seed(upstream_seed)
    loss = sum((t * torch.randn(t.shape, generator=g, dtype=dtype)).sum() for t in (out, w, acc))
    loss.backward()
    params = {n: p.grad for n, p in field.named_parameters() if p.grad is not None}
    return {"C": out, "w": w, "acc": acc, "s_mid": s_mid, "dsigma": sigma.grad, "drgb": rgb.grad,
            "dlogit": None if logit is None else logit.grad, **params}


@pytest.mark.parametrize("dtype,rtol,atol", [(torch.float64, 1e-10, 1e-11), (torch.float32, 2e-5, 2e-6)])
@pytest.mark.parametrize("lamp", ["per-point", "global", None])
def test_training_composite_equals_torch(ext, dtype, rtol, atol, lamp):
    conf = tiny_conf(water_medium=True, lamp=lamp is not None, lamp_local=lamp == "per-point", max_resolution=64)
    field = Field(conf, n_images=2)
    _perturb(field, 1)
    field = field.to(dtype)
    calls = []
    orig = composite_train.water_composite

    def counted(*a, **k):
        calls.append(1)
        return orig(*a, **k)

    composite_train.water_composite = counted
    try:
        got = _run(field, ext, dtype)
        assert calls, "the kernel did not run"
        want = _run(field, None, dtype)
    finally:
        composite_train.water_composite = orig
    assert len(calls) == 1
    assert {"medium_attn", "medium_bs", "medium_colour"} <= set(want)
    assert set(got) == set(want)
    assert (want["dlogit"] is not None) == (lamp == "per-point")             # the per-point share offsets
    assert ("lamp.power" in want) == (lamp is not None)
    for name in want:
        a, b = got[name], want[name]
        if b is None:
            assert a is None, name
            continue
        assert a.dtype == dtype, name
        assert torch.allclose(a, b, rtol=rtol, atol=atol), (name, float((a - b).abs().max()))
    acc = want["acc"].detach()
    assert float(acc.min()) < 0.5 < float(acc.max())                          # transparent and opaque rays both


def test_training_composite_gradcheck(ext):
    g = torch.Generator().manual_seed(3)
    R, K = 6, 5
    t = torch.sort(torch.rand(R, K + 1, generator=g, dtype=torch.float64) * 2 + 0.1, dim=1).values
    t0, t1 = t[:, :-1].contiguous(), t[:, 1:].contiguous()
    sigma = (torch.rand(R, K, generator=g, dtype=torch.float64) * 3).requires_grad_()
    rgb = torch.rand(R, K, 3, generator=g, dtype=torch.float64).requires_grad_()
    med = [(torch.rand(3, generator=g, dtype=torch.float64) * 0.5 + 0.05).requires_grad_() for _ in range(3)]

    def f(s, c, a, b, cb):
        return composite_train.water_composite(ext, s, c, t0, t1, 1.3, (a, b, cb))

    assert torch.autograd.gradcheck(f, (sigma, rgb, *med))


def test_kernel_only_where_it_applies(ext):
    s = torch.rand(4, 8)
    t = torch.rand(4, 8)
    assert composite_train.usable(ext, s, torch.rand(4, 8, 3), t, t)
    assert not composite_train.usable(None, s, torch.rand(4, 8, 3), t, t)                     # no compiled module
    assert not composite_train.usable(ext, s.bfloat16(), torch.rand(4, 8, 3).bfloat16(), t.bfloat16(), t.bfloat16())
    assert not composite_train.usable(ext, s, torch.rand(4, 8, 3), t.requires_grad_(), t)     # intervals with grad
    assert not composite_train.usable(ext, s[:, :0], torch.rand(4, 0, 3), t[:, :0], t[:, :0])  # no samples


def test_training_render_uses_kernel_and_keeps_gradients(ext, monkeypatch):
    """render_rays with gradients (the trainer's call): the field's parameter gradients with the kernel equal the
    torch composite's."""
    conf = tiny_conf(water_medium=True, lamp=True, lamp_local=True, max_resolution=64)
    g = torch.Generator().manual_seed(5)
    o = torch.randn(64, 3, generator=g) * 0.2
    d = torch.nn.functional.normalize(torch.randn(64, 3, generator=g), dim=-1)
    edges = torch.linspace(0.05, 3.0, 49)

    def grads(use_kernel: bool):
        torch.manual_seed(0)
        field = Field(conf, n_images=2)
        _perturb(field, 2)
        monkeypatch.setattr(composite_train, "usable", (lambda *a: True) if use_kernel else (lambda *a: False))
        from nvsaug.render.sampler import OccupancyGrid

        grid = OccupancyGrid(8, 0.01, 0.95)
        grid.occupied.fill_(True)
        rays = RayBundle(o, d, torch.ones(64), torch.zeros(64, dtype=torch.long))
        out = render_rays(field, grid, rays, edges, 1.5, 16, 1e-3, gen=torch.Generator().manual_seed(1))
        (out["rgb"].square().sum() + out["depth"].sum()).backward()
        return {n: p.grad.clone() for n, p in field.named_parameters() if p.grad is not None}

    got, want = grads(True), grads(False)
    assert set(got) == set(want) and len(want) > 8
    for name in want:                  # float32 sums in another order: to 1e-4 of each gradient's largest entry
        err = float((got[name] - want[name]).abs().max())
        assert err <= 1e-4 * float(want[name].abs().max()) + 1e-9, (name, err)
