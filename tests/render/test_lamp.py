"""The camera lamp (nvsaug.render.lamp): closed form in the composite, beam profile, and learned from range."""

import numpy as np
import pytest
import torch

from nvsaug.render.lamp import Lamp
from nvsaug.render.renderer import composite
from tests.render.conftest import tiny_conf


def _surface(at_norm: float):
    """One opaque interval at normalised distance ``at_norm`` (of 8 intervals)."""
    t0 = torch.tensor([[0.05, 0.1, at_norm, at_norm + 0.01, 2.0, 3.0, 4.0, 5.0]])
    t1 = torch.tensor([[0.1, at_norm, at_norm + 0.01, 2.0, 3.0, 4.0, 5.0, 6.0]])
    sig = torch.zeros(1, 8)
    sig[0, 2] = 1e5
    return sig, t0, t1


def test_lamp_composite_closed_form_and_inverse_square():
    lamp = Lamp(gamma=1.0)
    with torch.no_grad():
        lamp.ambient.copy_(torch.log(torch.expm1(torch.tensor([0.2, 0.3, 0.4]))))
        lamp.power.copy_(torch.log(torch.expm1(torch.tensor([0.6, 0.5, 0.4]))))
        lamp.ref_m.fill_(1.5)
    attn, bs, c_bs = torch.tensor([0.3, 0.2, 0.1]), torch.tensor([0.2, 0.1, 0.05]), torch.tensor([0.1, 0.3, 0.4])
    J = torch.tensor([0.8, 0.5, 0.3])
    scale = 2.0
    cos_phi = torch.ones(1)
    sig, t0, t1 = _surface(1.0)                           # surface at s ≈ 2 m
    rgb, w, acc, s_mid = composite(sig, J.expand(1, 8, 3), t0, t1, scale, (attn, bs, c_bs), None, lamp, cos_phi)
    s = float(s_mid[0, 2])
    L = torch.tensor([0.2, 0.3, 0.4]) + torch.tensor([0.6, 0.5, 0.4]) * (1.5 / s) ** 2 * torch.exp(-attn * (s - 1.5))
    expect = J * L * torch.exp(-attn * s) + c_bs * (1 - torch.exp(-bs * float(t0[0, 2] * scale)))
    assert torch.allclose(rgb[0], expect, atol=1e-4)
    # without a medium: the lit colour, and half the range → 4× the lamp's share (no water to attenuate it)
    near = composite(*_surface(0.5)[:1], J.expand(1, 8, 3), *_surface(0.5)[1:], scale, None, None, lamp, cos_phi)
    far = composite(*_surface(1.0)[:1], J.expand(1, 8, 3), *_surface(1.0)[1:], scale, None, None, lamp, cos_phi)
    a = torch.tensor([0.2, 0.3, 0.4])
    lamp_near = near[0][0] / J - a
    lamp_far = far[0][0] / J - a
    s_near, s_far = float(near[3][0, 2]), float(far[3][0, 2])
    assert torch.allclose(lamp_near / lamp_far, torch.full((3,), (s_far / s_near) ** 2), rtol=1e-3)
    # gamma-encoded frames: the same light, in the image's encoding (L^{1/γ})
    enc = Lamp(gamma=2.2)
    enc.load_state_dict(lamp.state_dict())
    s = torch.tensor([[0.7, 1.5, 3.0]])
    assert torch.allclose(enc.light(s, torch.ones(1), None), lamp.light(s, torch.ones(1), None) ** (1 / 2.2))


def test_spot_profile_is_piecewise_linear_in_angle():
    lamp = Lamp()
    with torch.no_grad():
        lamp.spot_knots.copy_(torch.log(torch.expm1(torch.tensor([0.8, 0.6, 0.4, 0.3, 0.2, 0.1]))))
    ang = torch.tensor([0.0, 5.0, 10.0, 25.0, 60.0, 80.0])
    got = lamp.spot(torch.cos(torch.deg2rad(ang)))
    assert torch.allclose(got, torch.tensor([1.0, 0.9, 0.8, 0.5, 0.1, 0.1]), atol=1e-4)


def _psnr(a, b):
    return float(-10 * np.log10(np.mean((np.clip(a, 0, 1) - b) ** 2)))


@pytest.mark.parametrize("n_train", [16])
def test_lamp_learned_from_range_renders_a_nearer_view(tmp_path, n_train):
    """A lamp-lit scene mapped from two standoffs: the lamp field renders a view nearer than any training view
    better than the same field without a lamp (which keeps the mapping run's brightness)."""
    from nvsaug.dataset import Camera
    from nvsaug.render.api import load_field, train_field
    from nvsaug.render.toyscene import orbit_poses, render_pose, write_toy_dataset

    lit = (0.3, 0.25)                                      # colour × (0.3 + 0.25 / r²)
    poses = orbit_poses(n_train // 2, radius=1.3) + orbit_poses(n_train // 2, radius=0.95, phase=0.2)
    ds = write_toy_dataset(tmp_path / "lit", width=32, height=24, lamp=lit, poses=poses)
    cam = Camera(32, 24, 22.85, 22.85, 15.5, 11.5)
    test = orbit_poses(4, radius=0.7, phase=0.5)             # nearer to the sphere and walls than any training view
    truth = [render_pose(T, cam, lit)[0] for T in test]
    scores, share = {}, None
    for lamp in (True, False):
        out = tmp_path / f"field_{lamp}"
        train_field(tiny_conf(max_iters=200, lr=4e-2, lr_final=4e-3, holdout_every=0, lamp=lamp, lamp_ref_m=1.0, lamp_gamma=1.0,
                              medium_start=50), ds, out, progress=False)
        r = load_field(out, device="cpu")
        scores[lamp] = np.mean([_psnr(r.render(T, cam).rgb, gt) for T, gt in zip(test, truth)])
        if lamp:
            share = float(np.mean(r.model.field.lamp.summary()["lamp_share"]))
    print("lamp vs no lamp, PSNR at nearer views", scores, "lamp share", share)
    assert scores[True] > scores[False] + 1.0, scores
    assert share > 0.2, share
