"""Sampling helpers: the shared (block) coarse pass and the bf16 MLP runner."""

import pytest
import torch

from nvsaug.render.field import _mkldnn_bf16_available, inference_mode, mlp, run_mlp
from nvsaug.render.sampler import block_directions, pixel_blocks, shared_coarse
from nvsaug.errors import ConfigError


def test_pixel_blocks_and_block_directions_cover_partial_blocks():
    h, w, s = 5, 3, 2
    b = pixel_blocks(h, w, s, "cpu").reshape(h, w)
    # blocks are 2x2, the last row/column partial: 3 rows x 2 columns of blocks
    assert b.tolist() == [[0, 0, 1], [0, 0, 1], [2, 2, 3], [2, 2, 3], [4, 4, 5]]
    g = torch.Generator().manual_seed(0)
    d = torch.nn.functional.normalize(torch.randn(h, w, 3, generator=g) + torch.tensor([0.0, 0.0, 3.0]), dim=-1)
    db = block_directions(d, s)
    assert db.shape == (3, 2, 3)
    assert torch.allclose(db.norm(dim=-1), torch.ones(3, 2))
    # a full block: the normalised mean of its 4 pixels; a partial one: of the pixels it has
    assert torch.allclose(db[0, 0], torch.nn.functional.normalize(d[:2, :2].reshape(-1, 3).mean(0), dim=0), atol=1e-6)
    assert torch.allclose(db[2, 1], d[4, 2], atol=1e-6)


def test_shared_coarse_is_a_3x3_block_max():
    hb, wb, S = 3, 4, 5
    w = torch.zeros(hb * wb, S)
    mask = torch.zeros(hb * wb, S, dtype=torch.bool)
    w[0, 2] = 0.7                 # block (0, 0)
    mask[0, 2] = True
    w[11, 4] = 0.3                # block (2, 3)
    mask[11, 4] = True
    pw, pm = shared_coarse(w, mask, hb, wb)
    got = (pw[:, 2] > 0).reshape(hb, wb)
    assert got.tolist() == [[True, True, False, False], [True, True, False, False], [False] * 4]
    assert torch.equal(pw[:, 2] > 0, pm[:, 2])
    assert float(pw[5, 2]) == pytest.approx(0.7) and float(pw[6, 4]) == pytest.approx(0.3)
    assert (pw[:, 4] > 0).reshape(hb, wb).tolist() == [[False] * 4, [False, False, True, True], [False, False, True, True]]
    assert torch.equal(w[0], torch.zeros(S).index_fill_(0, torch.tensor([2]), 0.7))   # input untouched


@pytest.mark.skipif(not _mkldnn_bf16_available(), reason="torch without oneDNN bf16 linear layers")
def test_onednn_mlp_matches_fp32_in_blocks_and_odd_row_counts():
    torch.manual_seed(0)
    net = mlp(39, 64, 3, 2)
    for n in (1, 4097, 40000):         # below a bucket, just above one, several row blocks with a remainder
        x = torch.randn(n, 39)
        with torch.no_grad():
            ref = net(x)
            got = run_mlp(net, x, "onednn")
        assert got.dtype == torch.bfloat16 and got.shape == ref.shape
        assert torch.allclose(got.float(), ref, atol=0.05 * float(ref.abs().max()) + 1e-3)
    # the cached bf16 weights follow parameter updates
    with torch.no_grad():
        net[0].weight.mul_(2.0)
        x = torch.randn(100, 39)
        assert torch.allclose(run_mlp(net, x, "onednn").float(), net(x), atol=0.05 * float(net(x).abs().max()) + 1e-3)


def test_blocked_fp32_mlp_matches_eager_and_auto_mode_follows_the_cpu(monkeypatch):
    """The gradient-free fp32 path (row blocks, in-place ReLU) equals the eager MLP; ``auto`` picks bf16 only where
    the CPU flags list native bf16, and gradients always get the eager fp32 MLP; ``$NVSAUG_MLP_PRECISION`` overrides
    the rule on any CPU (this test sets it itself, so it checks the same under a forced make test)."""
    import nvsaug.render.field as fld

    monkeypatch.delenv(fld.PRECISION_ENV, raising=False)
    torch.manual_seed(0)
    net = mlp(39, 64, 3, 2)
    for n in (1, 16385, 40000):
        x = torch.randn(n, 39)
        with torch.no_grad():
            got = run_mlp(net, x, "blocked")
            ref = net(x)
        assert got.dtype == torch.float32 and torch.allclose(got, ref, atol=1e-5, rtol=1e-5)
    cpu = torch.device("cpu")
    for flags, want in (({"avx512f", "avx512bw"}, "blocked"), ({"avx512f", "avx512_bf16"}, "onednn")):
        fld._cpu_has_fast_bf16.cache_clear()
        monkeypatch.setattr(fld, "_cpu_flags", lambda flags=flags: flags)
        monkeypatch.setattr(fld, "_mkldnn_bf16_available", lambda: True)
        with torch.no_grad():
            assert inference_mode(cpu, "auto") == want
            assert inference_mode(cpu, "float32") == "blocked"
            assert inference_mode(cpu, "bfloat16") == "onednn"
        # with gradients (training): bf16 autocast only where the CPU has native bf16, unless asked
        assert inference_mode(cpu, "auto") == "fp32"          # train_dtype float32 (the argument's default)
        assert inference_mode(cpu, "auto", "auto") == ("autocast" if want == "onednn" else "fp32")
        assert inference_mode(cpu, "auto", "bfloat16") == "autocast"
        assert inference_mode(torch.device("cuda"), "auto", "auto") == "fp32"
        for forced, mode, train in (("bf16", "onednn", "autocast"), ("fp32", "blocked", "fp32")):
            monkeypatch.setenv(fld.PRECISION_ENV, forced)
            with torch.no_grad():
                assert inference_mode(cpu, "auto") == inference_mode(cpu, "float32") == mode
            assert inference_mode(cpu, "auto", "auto") == inference_mode(cpu, "auto", "float32") == train
            monkeypatch.delenv(fld.PRECISION_ENV)
    with pytest.raises(ConfigError, match="train_dtype"):
        inference_mode(cpu, "auto", "fp16")
    fld._cpu_has_fast_bf16.cache_clear()
