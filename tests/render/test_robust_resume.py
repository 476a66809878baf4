"""RobustNeRF masks injected transients; checkpoint + --resume equals an uninterrupted run; water medium."""

import math

import numpy as np
import pytest
import torch

from nvsaug.render.losses import RobustLoss
from nvsaug.render.renderer import composite


def test_robust_mask_rejects_transient_blobs_keeps_texture():
    g = torch.Generator().manual_seed(0)
    P, p = 64, 8
    eps = torch.rand(P, p, p, generator=g) * 1e-3               # well-fit pixels
    # fine texture the field has not fit yet: isolated high residuals (must stay inliers)
    tex = torch.rand(P, p, p, generator=g) < 0.06
    eps[tex] = 0.05
    # transients: a 4x4 blob in 12 patches and whole-patch occluders in 4 patches
    trans = torch.zeros(P, p, p, dtype=torch.bool)
    for i in range(12):
        trans[i, 2:6, 3:7] = True
    trans[12:16] = True
    eps[trans] = 0.3
    loss = RobustLoss(p, quantile=0.8, patch_inlier=0.6)
    w = loss.weights(eps)
    assert w[trans].sum() == 0, "transient pixels must get zero weight"
    clean = ~trans
    clean_patches = torch.arange(P) >= 16
    assert w[clean & clean_patches[:, None, None]].float().mean() > 0.95
    assert w[tex & clean_patches[:, None, None]].float().mean() > 0.9, "isolated residuals stay inliers"
    assert w[12:16].sum() == 0
    # the running threshold is an EMA of the batch quantile
    q1 = float(loss.tau)
    loss.weights(eps * 2)
    assert math.isclose(float(loss.tau), 0.9 * q1 + 0.1 * float(torch.quantile(eps.flatten() * 2, 0.8)), rel_tol=1e-5)


def test_robust_loss_ignores_transients_in_training(toy_scene, tmp_path):
    """Train on images with magenta squares: the robust field renders the clean scene better than L2."""
    from nvsaug.dataset import read_dataset
    from nvsaug.render.api import load_field, train_field
    from tests.toys.toyscene import render_pose, write_toy_dataset
    from tests.render.conftest import tiny_conf

    scene = write_toy_dataset(tmp_path / "dirty", n=12, width=32, height=24, transients=True, seed=3)
    ds = read_dataset(scene)
    errs = {}
    for robust in (False, True):
        out = tmp_path / f"F{int(robust)}"
        train_field(tiny_conf(max_iters=200, robust=robust, robust_start=60, patch_size=8, robust_quantile=0.8),
                    scene, out, progress=False)
        r = load_field(out)
        e_tr = []
        for k in range(0, 12, 2):
            T = ds.poses.matrices()[k]
            m = np.load(scene / "masks" / f"{ds.poses.images[k]}.npy")
            gt, _ = render_pose(T, ds.meta.camera)
            pred = r.render(T, ds.meta.camera, appearance=k).rgb
            e_tr.append(np.mean((pred[m] - gt[m]) ** 2))            # error where the transient was
        errs[robust] = float(np.mean(e_tr))
    assert errs[True] < 0.6 * errs[False], errs


class _Interrupted(Exception):
    pass


def test_resume_equals_uninterrupted(toy_scene, tmp_path, monkeypatch):
    """A run killed after its step-12 checkpoint and resumed with ``--resume`` is bit-identical to an
    uninterrupted run of the *same* configuration (the learning-rate schedule depends on ``max_iters``, so
    the interrupted run must not be a shorter run with a different ``max_iters``)."""
    from nvsaug.render import trainer as trainer_mod
    from nvsaug.render.api import train_field
    from tests.render.conftest import tiny_conf

    full, part = tmp_path / "full", tmp_path / "part"
    # robust loss from step 6 so that the running threshold τ is part of the resumed state
    conf = tiny_conf(max_iters=24, checkpoint_every=12, grid_update_every=4, grid_warmup_steps=8, rays_per_batch=256,
                     robust=True, robust_start=6)
    train_field(conf, toy_scene, full, progress=False)
    # the interrupted run: dies at step 12, right after its checkpoint was written
    step = trainer_mod.Trainer.train_step

    def dies_at_12(self):
        if self.step == 12:
            raise _Interrupted
        return step(self)

    monkeypatch.setattr(trainer_mod.Trainer, "train_step", dies_at_12)
    with pytest.raises(_Interrupted):
        train_field(conf, toy_scene, part, progress=False)
    monkeypatch.undo()
    assert not (part / "field.pt").exists()
    assert (part / "checkpoints" / "step_0000012.pt").is_file()
    train_field(conf, toy_scene, part, resume=True, progress=False)
    a = torch.load(full / "field.pt", weights_only=False)
    b = torch.load(part / "field.pt", weights_only=False)
    assert a["step"] == b["step"] == 24
    assert a["model"].keys() == b["model"].keys()
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    assert torch.equal(a["robust"]["tau"], b["robust"]["tau"]) and float(a["robust"]["tau"]) > 0
    for i, st in a["opt"]["state"].items():
        for k, v in st.items():
            assert torch.equal(v, b["opt"]["state"][i][k]), (i, k)


def test_water_medium_composite_closed_form():
    attn = torch.tensor([0.3, 0.2, 0.1])
    bs = torch.tensor([0.25, 0.15, 0.05])
    c_bs = torch.tensor([0.1, 0.4, 0.5])
    scale = 2.0
    # empty water: the backscatter integral to infinity is c_bs
    t0 = torch.linspace(0.1, 5, 9)[None, :-1]
    t1 = torch.linspace(0.1, 5, 9)[None, 1:]
    rgb, w, acc, _ = composite(torch.zeros(1, 8), torch.rand(1, 8, 3), t0, t1, scale, (attn, bs, c_bs))
    assert torch.allclose(rgb[0], c_bs, atol=1e-6) and float(acc) == 0
    # an opaque surface at s = 3 m (interval [1.5, 1.6] normalised): J e^{-σ_attn s̄} + c_bs (1 - e^{-σ_bs s})
    sig = torch.zeros(1, 8)
    t0 = torch.tensor([[0.5, 1.0, 1.5, 1.6, 2, 3, 4, 5]])
    t1 = torch.tensor([[1.0, 1.5, 1.6, 2, 3, 4, 5, 6]])
    sig[0, 2] = 1e4
    J = torch.tensor([0.9, 0.6, 0.3])
    col = J.expand(1, 8, 3)
    rgb, w, acc, s_mid = composite(sig, col, t0, t1, scale, (attn, bs, c_bs))
    s_hit = 3.0
    expect = J * torch.exp(-attn * s_mid[0, 2]) + c_bs * (1 - torch.exp(-bs * s_hit))
    assert torch.allclose(rgb[0], expect, atol=1e-4)
    # farther standoff → more haze: the same surface at 6 m is closer to c_bs
    rgb2, *_ = composite(sig, col, t0 * 2, t1 * 2, scale, (attn, bs, c_bs))
    assert torch.all((rgb2[0] - c_bs).abs() < (rgb[0] - c_bs).abs())
