"""The distortion loss against its O(K²) definition, and what it prefers."""

import torch

from nvsaug.render.losses import _contract_t, distortion_loss


def _brute(w, t0, t1):
    g0, g1 = _contract_t(t0), _contract_t(t1)
    m, d = 0.5 * (g0 + g1), g1 - g0
    inter = (w[:, :, None] * w[:, None, :] * (m[:, :, None] - m[:, None, :]).abs()).sum((1, 2))
    return (inter + (w ** 2 * d).sum(1) / 3).mean()


def test_distortion_loss_matches_the_pairwise_sum():
    g = torch.Generator().manual_seed(0)
    edges = torch.sort(torch.rand(5, 17, generator=g) * 3.0, dim=1).values      # spans the t > 1 branch too
    w = torch.rand(5, 16, generator=g) / 16
    got = distortion_loss(w, edges[:, :-1], edges[:, 1:])
    assert torch.allclose(got, _brute(w, edges[:, :-1], edges[:, 1:]), rtol=1e-5)


def test_distortion_loss_prefers_one_compact_surface_and_has_gradients():
    edges = torch.linspace(0.1, 0.9, 33)[None]
    t0, t1 = edges[:, :-1], edges[:, 1:]
    one = torch.zeros(1, 32)
    one[0, 10] = 1.0
    two = torch.zeros(1, 32)
    two[0, 3] = two[0, 25] = 0.5
    fog = torch.full((1, 32), 1.0 / 32)
    l1, l2, lf = (float(distortion_loss(w, t0, t1)) for w in (one, two, fog))
    assert l1 < lf < l2 or l1 < l2 < lf
    assert l1 < 0.2 * min(l2, lf)
    w = fog.clone().requires_grad_(True)
    distortion_loss(w, t0, t1).backward()
    assert torch.isfinite(w.grad).all() and w.grad.abs().sum() > 0
