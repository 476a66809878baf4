"""Fused C++ hash-grid kernel vs the pure-torch reference: values, table gradients, contraction, march."""

import pytest
import torch

from nvsaug.render.encoding import HashGrid, hash_encode_fused, hash_encode_torch, level_resolutions, sh_encode
from nvsaug.render.field import contract


def _table(L, T, F, dtype=torch.float32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(L, T, F, generator=g, dtype=dtype) - 0.5)


def test_level_resolutions_geometric():
    r = level_resolutions(5, 16, 256)
    assert r[0] == 16 and r[-1] == 256 and all(a < b for a, b in zip(r, r[1:]))


def test_torch_reference_hand_case():
    # one dense level with 2 cells per axis: corner (i,j,k) has index i + 3j + 9k; feature = index
    table = torch.arange(32, dtype=torch.float64).reshape(1, 32, 1)
    res = torch.tensor([2])
    x = torch.tensor([[0.25, 0.0, 0.0], [0.5, 0.5, 0.5], [1.0, 1.0, 1.0]], dtype=torch.float64)
    out = hash_encode_torch(x, table, res)[:, 0]
    # p = x·2: (0.5,0,0) → 0.5·0 + 0.5·1; (1,1,1) → index 1+3+9 = 13; (2,2,2) → 2+6+18 = 26
    assert torch.allclose(out, torch.tensor([0.5, 13.0, 26.0], dtype=torch.float64))


@pytest.mark.parametrize("F", [2, 4])
def test_fused_forward_matches_torch(ext, F):
    L, T = 6, 2**12
    table = _table(L, T, F)
    res = torch.tensor(level_resolutions(L, 4, 200))      # coarse levels dense, fine ones hashed
    assert ((res + 1) ** 3 <= T).any() and ((res + 1) ** 3 > T).any()
    x = torch.rand(5000, 3, generator=torch.Generator().manual_seed(1))
    x[:10] = torch.tensor([0.0, 1.0, 0.5])                 # faces of the cube
    ref = hash_encode_torch(x, table, res)
    out = hash_encode_fused(x, table, res, ext)
    assert out.shape == (5000, L * F)
    assert torch.allclose(out, ref, atol=1e-6, rtol=1e-5)


def test_fused_contraction_matches_torch(ext):
    L, T, F = 4, 2**10, 2
    table = _table(L, T, F)
    res = torch.tensor(level_resolutions(L, 4, 64))
    x = torch.randn(3000, 3, generator=torch.Generator().manual_seed(2)) * 3   # inside and outside the box
    ref = hash_encode_torch((contract(x) + 2) / 4, table, res)
    out = hash_encode_fused(x, table, res, ext, contract=True)
    assert torch.allclose(out, ref, atol=1e-5)


def test_fused_table_gradient_matches_torch(ext):
    L, T, F = 5, 2**11, 2
    res = torch.tensor(level_resolutions(L, 4, 150))
    x = torch.rand(4000, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    g_out = torch.randn(4000, L * F, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    t1 = _table(L, T, F, torch.float64).requires_grad_(True)
    t2 = t1.detach().clone().requires_grad_(True)
    (hash_encode_torch(x, t1, res) * g_out).sum().backward()
    (hash_encode_fused(x, t2, res, ext) * g_out).sum().backward()
    assert t1.grad.abs().sum() > 0
    assert torch.allclose(t2.grad, t1.grad, atol=1e-10)


def test_fused_gradcheck(ext):
    L, T, F = 2, 2**4, 2
    res = torch.tensor([1, 3])                       # a dense and a hashed level
    x = torch.rand(20, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    table = _table(L, T, F, torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: hash_encode_fused(x, t, res, ext), (table,), eps=1e-6, atol=1e-6)


def test_hashgrid_module_uses_fused_and_matches(ext):
    g = HashGrid(levels=4, log2_table_size=10, base_resolution=4, max_resolution=64, use_fused=True, init_scale=0.5)
    assert g.fused_active
    x = torch.rand(1000, 3) * 4 - 2
    ref = hash_encode_torch((contract(x) + 2) / 4, g.table, g.res)
    assert torch.allclose(g(x, contract=True), ref, atol=1e-5)


def test_march_matches_torch(ext):
    from nvsaug.render.sampler import OccupancyGrid, _march_torch, candidate_edges

    grid = OccupancyGrid(16, 0.01, 0.95)
    gen = torch.Generator().manual_seed(6)
    grid.occupied.copy_(torch.rand(16**3, generator=gen) < 0.3)
    o = torch.randn(50, 3, generator=gen) * 0.5
    d = torch.nn.functional.normalize(torch.randn(50, 3, generator=gen), dim=-1)
    edges = candidate_edges(0.01, 100.0, 32, 8)
    mids = 0.5 * (edges[1:] + edges[:-1])
    r1, b1, x1 = ext.march(o, d, edges, grid.occupied, 16, 4, 30)
    r2, b2, x2 = _march_torch(grid, o, d, mids, 4, 30)
    # the same candidates up to float rounding at cell borders
    s1 = set(zip(r1.tolist(), b1.tolist()))
    s2 = set(zip(r2.tolist(), b2.tolist()))
    assert len(s1 ^ s2) <= 0.01 * max(len(s1), 1) and len(s1) > 0


def test_sh_encode_orthonormal():
    # Monte-Carlo: ∫ Y_i Y_j dΩ = δ_ij for the real SH basis
    d = torch.nn.functional.normalize(torch.randn(100_000, 3, dtype=torch.float64,
                                                  generator=torch.Generator().manual_seed(7)), dim=-1)
    Y = sh_encode(d, 4)
    gram = (Y.T @ Y) * (4 * torch.pi / len(d))
    assert torch.allclose(gram, torch.eye(16, dtype=torch.float64), atol=0.05)
