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
    better than the same field without a lamp (which keeps the mapping run's brightness). This toy's lamp lights
    everything alike, which one global share models exactly: the per-point share (the default) gains less here
    (measured: no lamp 12.7 dB, per-point 13.5, global 15.1 at 200 steps), but must still beat no lamp."""
    from nvsaug.dataset import Camera
    from nvsaug.render.api import load_field, train_field
    from tests.toys.toyscene import orbit_poses, render_pose, write_toy_dataset

    lit = (0.3, 0.25)                                      # colour × (0.3 + 0.25 / r²)
    poses = orbit_poses(n_train // 2, radius=1.3) + orbit_poses(n_train // 2, radius=0.95, phase=0.2)
    ds = write_toy_dataset(tmp_path / "lit", width=32, height=24, lamp=lit, poses=poses)
    cam = Camera(32, 24, 22.85, 22.85, 15.5, 11.5)
    test = orbit_poses(4, radius=0.7, phase=0.5)             # nearer to the sphere and walls than any training view
    truth = [render_pose(T, cam, lit)[0] for T in test]
    scores, share = {}, None
    for name, kw in (("global", dict(lamp=True, lamp_local=False)), ("per-point", dict(lamp=True, lamp_local=True)),
                     ("none", dict(lamp=False))):
        out = tmp_path / f"field_{name}"
        train_field(tiny_conf(max_iters=200, lr=4e-2, lr_final=4e-3, holdout_every=0, lamp_ref_m=1.0, lamp_gamma=1.0,
                              medium_start=50, **kw), ds, out, progress=False)
        r = load_field(out, device="cpu")
        scores[name] = np.mean([_psnr(r.render(T, cam).rgb, gt) for T, gt in zip(test, truth)])
        if name == "global":
            share = float(np.mean(r.model.field.lamp.summary()["lamp_share"]))
    print("PSNR at nearer views", scores, "global lamp share", share)
    assert scores["global"] > scores["none"] + 1.0, scores
    assert scores["per-point"] > scores["none"] + 0.3, scores
    assert share > 0.2, share


def _set_lamp(lamp: Lamp, a, b, ref=1.0):
    with torch.no_grad():
        lamp.ambient.copy_(torch.log(torch.expm1(torch.as_tensor(a, dtype=torch.float32))))
        lamp.power.copy_(torch.log(torch.expm1(torch.as_tensor(b, dtype=torch.float32))))
        lamp.ref_m.fill_(ref)


def test_per_point_share_keeps_the_light_at_the_reference_and_changes_its_fall_off():
    lamp = Lamp(gamma=1.0)
    _set_lamp(lamp, [0.2, 0.3, 0.4], [0.6, 0.5, 0.4])
    s = torch.tensor([[0.6, 1.0, 2.0]])
    one = torch.ones(1)
    glob = lamp.light(s, one, None)
    assert torch.allclose(lamp.light(s, one, None, torch.zeros(1, 3)), glob)          # δ = 0: the global share
    more = lamp.light(s, one, None, torch.full((1, 3), 2.0))                            # more lamp-lit point
    less = lamp.light(s, one, None, torch.full((1, 3), -2.0))
    assert torch.allclose(more[0, 1], glob[0, 1]) and torch.allclose(less[0, 1], glob[0, 1])   # same at s_ref
    ratio = lambda L: L[0, 0] / L[0, 2]                                                 # 0.6 m against 2 m
    assert bool((ratio(more) > ratio(glob)).all()) and bool((ratio(glob) > ratio(less)).all())
    # the share itself: m = sigmoid(log b − log a + 4 tanh(δ/4)), L = (a + b)(1 − m + m (s_ref/s)²)
    m = torch.sigmoid(torch.log(torch.tensor([0.6, 0.5, 0.4]) / torch.tensor([0.2, 0.3, 0.4])) + 4 * np.tanh(0.5))
    assert torch.allclose(more[0, 2], torch.tensor([0.8, 0.8, 0.8]) * (1 - m + m * 0.25), atol=1e-5)
    # a saturated share where the lamp no longer reaches: the light stays positive and its gradient finite
    enc = Lamp(gamma=2.2)
    enc.load_state_dict(lamp.state_dict())
    delta = torch.full((1, 2), 50.0, requires_grad=True)
    far = torch.tensor([[0.5, 400.0]])
    L = enc.light(far, one, torch.full((3,), 0.5), delta)
    L.sum().backward()
    assert bool((L > 0).all()) and bool(torch.isfinite(delta.grad).all()) and bool(torch.isfinite(enc.power.grad).all())


def test_per_point_shares_are_recovered_from_ranges():
    """Two surfaces, one lit 90 % by the lamp and one 30 %, each seen from 0.7–1.6 m with unknown albedo: the fitted
    per-point shares separate them (one global share cannot: it fits neither)."""
    torch.manual_seed(0)
    s = torch.linspace(0.7, 1.6, 10)[None].expand(2, 10)                                # (points, views)
    true_m = torch.tensor([0.9, 0.3])
    albedo = torch.tensor([[0.5, 0.4, 0.3], [0.3, 0.5, 0.6]])
    obs = albedo[:, None, :] * ((1 - true_m[:, None]) + true_m[:, None] * (1.0 / s) ** 2)[..., None]
    lamp = Lamp(gamma=1.0)
    delta = torch.zeros(2, 1, requires_grad=True)
    colour = torch.full((2, 1, 3), 0.0, requires_grad=True)
    opt = torch.optim.Adam([delta, colour, lamp.ambient, lamp.power], lr=0.05)
    for _ in range(1500):
        pred = torch.sigmoid(colour) * lamp.light(s, torch.ones(2), None, delta.expand(2, 10))
        loss = ((pred - obs) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    a, b = torch.nn.functional.softplus(lamp.ambient), torch.nn.functional.softplus(lamp.power)
    got = torch.sigmoid(torch.log(b / a)[None] + delta.detach())                       # (points, channels)
    assert torch.allclose(got, true_m[:, None].expand(2, 3), atol=0.05), got
    assert float(loss.detach()) < 1e-6


@pytest.mark.precision
def test_field_per_point_share_starts_at_zero_and_matches_in_both_paths():
    from nvsaug.render.field import Field, inference_mode

    conf = tiny_conf(lamp=True, lamp_local=True, max_resolution=96)
    f = Field(conf, n_images=3)
    x = torch.rand(4, 5, 3) * 2 - 1
    d = torch.nn.functional.normalize(torch.randn(4, 3), dim=-1)
    app = f.appearance_code(None, 4, "cpu")
    assert torch.equal(f(x, d, app)[2], torch.zeros(4, 5))
    with torch.no_grad():
        f.lamp_head.weight.normal_()
        f.lamp_head.bias.fill_(0.3)
    sig, rgb, delta = f(x, d, app)                                                    # autograd path
    with torch.no_grad():
        sig_b, rgb_b, delta_b = f(x, d, app)                                          # blocked inference path
        mode = inference_mode(torch.device("cpu"), conf.inference_dtype)
    # the tolerance of the path taken: fp32 blocks agree to float rounding; bf16 (native, forced or emulated) keeps
    # 8 bits of mantissa, ≈ 0.4 % per layer
    atol = 1e-4 if mode == "blocked" else 2e-2
    assert delta.shape == (4, 5) and torch.allclose(delta, delta_b, atol=atol)
    assert Field(tiny_conf(lamp=True, lamp_local=False, max_resolution=96), 3)(x, d, app)[2] is None   # one share


def _tracks(share: float, n_img: int = 12, side: int = 14, spread: float = 0.15, seed: int = 0):
    """Frames of 3×3 patches: point p in image j has grey ``255·α_p·g_j·(1 − m + m(1/r_pj)²)^{1/2.2}`` at a range
    ``r_pj`` within ±``spread`` of its own; every image sees every point (observations and images)."""
    from nvsaug.render.priors import DepthObservations

    rng = np.random.default_rng(seed)
    n_pt = side * side
    H = W = 6 * side
    vv, uu = np.divmod(np.arange(n_pt), side)
    u, v = 3 + 6 * uu, 3 + 6 * vv
    albedo, gain = rng.uniform(0.25, 0.6, n_pt), rng.uniform(0.8, 1.2, n_img)
    r = rng.uniform(0.8, 1.6, n_pt)[None, :] * (1 + spread * rng.uniform(-1, 1, (n_img, n_pt)))
    light = (1 - share + share / r**2) ** (1 / 2.2)
    grey = np.clip(255 * albedo[None] * gain[:, None] * light, 0, 255)
    images = np.zeros((n_img, H, W, 3), np.uint8)
    for j in range(n_img):
        for p in range(n_pt):
            images[j, v[p] - 1:v[p] + 2, u[p] - 1:u[p] + 2] = round(grey[j, p])
    f = lambda a, dt=torch.float32: torch.as_tensor(np.asarray(a), dtype=dt)  # noqa: E731
    obs = DepthObservations(f(np.repeat(np.arange(n_img), n_pt), torch.long), f(np.tile(u, n_img)),
                            f(np.tile(v, n_img)), f(r.ravel() / 2.0), f(np.tile(np.arange(n_pt), n_img), torch.long))
    g = 1.0 / np.median(r) ** 2
    return torch.from_numpy(images), obs, share * g / (1 - share + share * g)     # the share at the median range


@pytest.mark.parametrize("share", [0.0, 0.6])
def test_lamp_share_estimated_from_tracks(share):
    """The fixed-effects fit of brightness against range along tracks gives the lamp's share at the tracks' median
    range back (albedo and exposure differ per point and per image; ranges normalised by a box scale of 2 m)."""
    from nvsaug.render.priors import estimate_lamp_share

    images, obs, at_median = _tracks(share)
    est = estimate_lamp_share(images, obs, scale=2.0)
    assert est is not None and est["tracks"] == 14 * 14
    assert abs(est["share"] - at_median) < 0.05


def test_lamp_share_estimate_needs_range_spread_and_sets_the_start():
    """Tracks seen from one range say nothing (None, start 0.5); the start share is the estimate within
    0.02–0.5, and a fixed share wins; ``Lamp.set_share`` keeps a + b = 1."""
    from nvsaug.render.lamp import START_SHARE_MAX, START_SHARE_MIN, start_share
    from nvsaug.render.priors import estimate_lamp_share

    images, obs, _ = _tracks(0.6, spread=0.0)
    assert estimate_lamp_share(images, obs, scale=2.0) is None
    assert start_share(None, None) == START_SHARE_MAX
    assert start_share(None, {"share": -0.1}) == START_SHARE_MIN
    assert start_share(None, {"share": 2.6}) == START_SHARE_MAX
    assert start_share(None, {"share": 0.3}) == pytest.approx(0.3)
    assert start_share(0.8, {"share": 0.3}) == pytest.approx(0.8)
    lamp = Lamp()
    lamp.set_share(0.1)
    s = lamp.summary()
    assert np.allclose(s["lamp_share"], 0.1, atol=1e-6) and np.allclose(np.add(s["ambient"], s["power"]), 1.0, atol=1e-6)
