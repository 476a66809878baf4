"""Sparse-point priors (keypoint depth + free space) and the per-image trust score, on the analytic toy scene."""

import numpy as np
import pytest
import torch

from nvsaug.geometry import look_at
from tests.toys import toyscene
from nvsaug.render.priors import DepthObservations, estimate_veiling_light
from nvsaug.render.scene import camera_dirs
from nvsaug.render.trainer import Trainer, load_data
from tests.render.conftest import TINY_FIELD, tiny_conf


def _keypoints(data, per_image: int, seed: int):
    """Exact keypoint depths of the toy scene at random pixels of the training images (what recon's tracks give)."""
    rng = np.random.default_rng(seed)
    cam = data.camera
    img, us, vs, ts = [], [], [], []
    for j in data.train_idx:
        u = rng.uniform(0, cam.width - 1, per_image)
        v = rng.uniform(0, cam.height - 1, per_image)
        d = camera_dirs(cam, u, v)
        d = d / np.linalg.norm(d, axis=-1, keepdims=True) @ data.T_wc[j, :3, :3].T
        _, t = toyscene.cast(np.broadcast_to(data.T_wc[j, :3, 3], d.shape), d)
        img += [j] * per_image
        us.append(u)
        vs.append(v)
        ts.append(t / data.box.scale)
    f = lambda a, dt=torch.float32: torch.as_tensor(np.concatenate(a) if isinstance(a, list) and  # noqa: E731
                                                     isinstance(a[0], np.ndarray) else np.asarray(a), dtype=dt)
    return DepthObservations(f(img, torch.long), f(us), f(vs), f(ts))


def _attach(data, obs):
    dc = camera_dirs(data.camera, obs.u.numpy(), obs.v.numpy())
    n = np.linalg.norm(dc, axis=-1, keepdims=True)
    data.depth_obs = obs
    data.depth_dirs_cam = torch.from_numpy(dc / n).float()
    data.depth_z_scale = torch.from_numpy(1 / n[:, 0]).float()


def _free_space_opacity(trainer, obs, margin: float = 0.15, step_m: float = 0.05, per_ray: int = 16) -> np.ndarray:
    """Opacity ``1 − e^{−σ δ}`` of 5 cm steps at points on the camera → (1 − margin)·t* segments of ``obs``."""
    d = trainer.data
    near = trainer.conf.near_m / d.box.scale
    dirs = torch.einsum("nij,nj->ni", d.R_wc[obs.image], torch.nn.functional.normalize(
        torch.from_numpy(camera_dirs(d.camera, obs.u.numpy(), obs.v.numpy())).float(), dim=-1))
    s = torch.linspace(0.02, 1.0, per_ray)
    t = near + s[None] * ((1 - margin) * obs.t[:, None] - near)
    x = d.centres_n[obs.image][:, None] + dirs[:, None] * t[..., None]
    with torch.no_grad():
        sig = trainer.model.field.density(x.reshape(-1, 3))
    return (1 - torch.exp(-sig * step_m / d.box.scale)).numpy()


def _train(toy_scene, steps: int, **kw):
    conf = tiny_conf(**{**TINY_FIELD, "max_iters": steps, **kw})
    data = load_data(toy_scene, conf, torch.device("cpu"))
    if kw.get("free_space_weight", 0) > 0 or kw.get("depth_weight", 0) > 0:
        _attach(data, _keypoints(data, 96, seed=1))
    tr = Trainer(conf, data, torch.device("cpu"))
    for _ in range(steps):
        tr.train_step()
    return tr


def test_free_space_segments_hold_no_density(toy_scene):
    """Density sampled between the training cameras and the surfaces they saw stays below 1 % opacity per 5 cm
    (95th percentile) with the priors; without them the same segments hold more."""
    with_priors = _train(toy_scene, 300, depth_weight=0.05, free_space_weight=0.2)
    without = _train(toy_scene, 300, depth_weight=0.0, free_space_weight=0.0)
    probe = _keypoints(with_priors.data, 24, seed=7)     # other pixels than those trained on
    op_p = _free_space_opacity(with_priors, probe)
    op_0 = _free_space_opacity(without, probe)
    assert np.quantile(op_p, 0.95) < 0.01, np.quantile(op_p, 0.95)
    assert op_p.mean() < op_0.mean(), (op_p.mean(), op_0.mean())


def test_keypoint_depth_loss_rewards_the_band():
    from nvsaug.render.losses import keypoint_depth_loss

    edges = torch.linspace(0.1, 3.0, 291, dtype=torch.float64)
    t0, t1 = edges[None, :-1], edges[None, 1:]
    m = 0.5 * (t0 + t1)
    at = torch.where((m - 2.0).abs() < 0.021, 1.0, 0.0).double()
    front = torch.where((m - 1.0).abs() < 0.05, 1.0, 0.0)
    ts = torch.tensor([2.0], dtype=torch.float64)
    assert keypoint_depth_loss(at / at.sum(), t0, t1, ts) < 0.2
    assert keypoint_depth_loss(front / front.sum(), t0, t1, ts) > 0.99
    assert keypoint_depth_loss(torch.zeros_like(at), t0, t1, ts) == 1.0   # no opacity at a seen surface


def test_veiling_light_from_open_water_pixels():
    """Images of open water (colour B) with a textured object where the keypoints are: B∞ is B, not the object."""
    rng = np.random.default_rng(0)
    B = np.array([15, 66, 77], np.uint8)
    imgs = np.tile(B, (4, 48, 64, 1))
    imgs[:, 10:30, 20:44] = rng.integers(100, 255, (4, 20, 24, 3))
    u = torch.tensor([25.0, 30, 38] * 4)
    v = torch.tensor([15.0, 20, 25] * 4)
    obs = DepthObservations(torch.arange(4).repeat_interleave(3), u, v, torch.ones(12))
    est = estimate_veiling_light(torch.from_numpy(imgs), obs)
    assert np.allclose(est, B / 255.0, atol=2 / 255), est


def test_trust_low_for_unobserved_view(tiny_field):
    """A view near a training camera is supported; one looking up at the ceiling, which no training view (all look
    down at the sphere) saw, is not."""
    from nvsaug.render.api import load_field

    r = load_field(tiny_field, device="cpu")
    cam = r.camera
    T_train = r.train_poses
    assert T_train is not None and len(T_train)
    near = T_train[0].copy()
    near[:3, 3] += 0.03
    c = T_train[0][:3, 3]
    away = look_at(c, c + np.array([0.05, 0.0, 1.0]))   # straight up: the ceiling
    t_near = r.trust(near, cam, r.render(near, cam))
    t_away = r.trust(away, cam, r.render(away, cam))
    print("trust near", t_near, "away", t_away)
    # support needs the rendered surface to agree (±12 %) with the depth that ≥ 2 training views rendered, seen
    # from as near; the tiny field's depth is within 10-27 % (test_field.py), so a quarter of the near view's pixels
    # pass (0.24); the view of the ceiling has no confirmed pixel
    assert t_near["observed"] > 0.2 and t_near["support"] > 0.2, t_near
    assert t_away["observed"] < 0.05 and t_away["trust"] < 0.05, t_away
    assert t_near["unsupported"] < t_away["unsupported"] - 0.2


#: the wall tests below count nearness against this limit (the formula, whatever the default r)
WALL_R = 2.5


def _wall_views(lamp_share: float | None = None):
    """A wall 2 m ahead of three training views 10 cm apart (64×48, f 50 px): (the wall renderer class, their
    camera, their poses, their TrainingViews with nearness limit ``WALL_R`` for a lit field). ``lamp_share``: the
    renderer carries a field whose learned lamp share is this (None: no lamp model)."""
    from types import SimpleNamespace

    from nvsaug.dataset import Camera
    from nvsaug.render.trust import TrainingViews, TrustConfig

    class Wall:
        def render(self, T, cam):
            return SimpleNamespace(depth=np.full((cam.height, cam.width), 2.0 - T[2, 3]),
                                   accumulation=np.ones((cam.height, cam.width)))

    cam = Camera(64, 48, 50.0, 50.0, 31.5, 23.5)
    T = np.stack([np.eye(4)] * 3)
    T[:, 0, 3] = [-0.1, 0.0, 0.1]
    renderer = Wall()
    if lamp_share is not None:
        lamp = SimpleNamespace(summary=lambda: {"lamp_share": [lamp_share] * 3})
        renderer.model = SimpleNamespace(field=SimpleNamespace(lamp=lamp))
    return Wall, cam, T, TrainingViews(renderer, T, cam, TrustConfig(max_distance_ratio=WALL_R))


def test_trust_of_exact_renders_keeps_the_seen_wall_and_rejects_blank_unseen_and_near_views():
    """Training views see a wall 2 m ahead. A neighbour that renders the wall is trusted (1); the same view
    rendered empty (the field missed the wall the views saw), a view of the sky that no training view looked into
    (rendered empty: right or wrong, nothing confirms it), and a view 4× nearer to the wall than any training view
    (it needs 4× their resolution) are not."""
    from types import SimpleNamespace

    from nvsaug.render.trust import TrainingViews, TrustConfig, trust_score, view_trust

    Wall, cam, T, views = _wall_views()
    assert views.median_depth == pytest.approx(2.0)
    judged = np.eye(4)
    judged[0, 3] = 0.03
    seen = view_trust(views, judged, cam, Wall().render(judged, cam))
    assert seen["trust"] == pytest.approx(1.0, abs=0.02) and seen["observed"] > 0.95, seen
    empty = SimpleNamespace(depth=np.zeros((48, 64)), accumulation=np.zeros((48, 64)))
    blank = view_trust(views, judged, cam, empty)
    assert blank["observed"] < 0.05 and blank["trust"] == 0.0, blank
    sky = look_at(np.zeros(3), np.array([0.0, 0.0, -1.0]), up=(0.0, 1.0, 0.0))   # looking away from the wall
    assert view_trust(views, sky, cam, empty)["trust"] == 0.0
    close = np.eye(4)
    close[2, 3] = 1.5                                                      # 0.5 m from the wall, the views 2 m
    near = view_trust(views, close, cam, Wall().render(close, cam))
    assert near["unsupported"] > 0.95 and near["trust"] < 0.05, near
    # graded nearness: 1.6 m from the wall, 1.25× nearer than the views on the axis (less off it), a surface point
    # weighs at most w = (1.25 − 1)/(r − 1) = 1/6 as unconfirmed (r = WALL_R = 2.5): 0.11 < u ≤ 1/6, trust ≥ 2^(−(1/6)/0.2)
    closer = np.eye(4)
    closer[2, 3] = 0.4
    half = view_trust(views, closer, cam, Wall().render(closer, cam))
    assert 0.11 < half["unsupported"] <= 1 / 6 and 0.56 <= half["trust"] < 0.7, half
    strict = TrainingViews(Wall(), T, cam, TrustConfig(max_distance_ratio=1.5))   # the same view, r = 1.5: w ≤ 0.5
    assert 3 * half["unsupported"] == pytest.approx(view_trust(strict, closer, cam, Wall().render(closer, cam))
                                                    ["unsupported"], rel=1e-6)
    # a strip of wall (x < −0.7 m) beside open water that every training view saw through: the water is confirmed,
    # so the view is trusted though only a fifth of it is surface (the multi-view support alone gives 0.41)
    class Strip:
        def render(self, T, cam):
            x = T[0, 3] + 2.0 * (np.arange(cam.width)[None, :].repeat(cam.height, 0) - cam.cx) / cam.fx
            wall = x < -0.7
            return SimpleNamespace(depth=np.where(wall, 2.0, 0.0), accumulation=wall.astype(float))

    strip_views = TrainingViews(Strip(), T, cam, TrustConfig(max_distance_ratio=WALL_R))
    strip = view_trust(strip_views, judged, cam, Strip().render(judged, cam))
    assert 0.15 < strip["opaque_share"] < 0.25 and strip["support"] < 0.5, strip
    assert strip["observed"] > 0.95 and strip["trust"] == pytest.approx(1.0, abs=0.02), strip
    # the score itself: 0.5 at u = u_half, and a view with little confirmed content is scaled down
    assert trust_score(0.2, 1.0) == pytest.approx(0.5) and trust_score(0.4, 1.0) == pytest.approx(0.25)
    assert trust_score(0.0, 0.05) == pytest.approx(0.5) and trust_score(0.0, 0.0) == 0.0


def test_trust_counts_nearness_in_pixel_footprints_of_the_render():
    """A view 4× nearer to the wall than the training views needs 4× their resolution at its own size, but not when
    it is rendered at a quarter of their focal length: its pixels are then as coarse on the wall as theirs. At half
    the focal length it still needs 2× their detail; a render finer than the frames counts as at their size."""
    from nvsaug.render.trust import TrainingViews, TrustConfig, view_trust

    Wall, frames, T, views = _wall_views()
    close = np.eye(4)
    close[2, 3] = 1.5                                    # 0.5 m from the wall; the views were 2 m from it

    def judged(cam, pose: np.ndarray) -> dict:
        return view_trust(views, pose, cam, Wall().render(pose, cam))

    assert views.footprint_scale(frames.scaled(16, 12)) == pytest.approx(0.25)
    assert judged(frames.scaled(16, 12), close)["trust"] == pytest.approx(1.0, abs=0.02)
    half = judged(frames.scaled(32, 24), close)     # ρ·s = 2 on the axis, less off it: w ≤ (2 − 1)/(2.5 − 1)
    assert 0.5 < half["unsupported"] <= 2 / 3 and half["trust"] < 0.2, half
    assert judged(frames, close)["trust"] < 0.05
    # finer than the frames: judged as at their size, so a neighbour of the training views stays trusted
    near_training = np.eye(4)
    near_training[0, 3] = 0.03
    assert views.footprint_scale(frames.scaled(128, 96)) == 1.0
    assert judged(frames.scaled(128, 96), near_training)["trust"] == pytest.approx(1.0, abs=0.02)
    # the frames the field was trained at set the scale, not the camera the views are rendered with
    coarse_field = TrainingViews(Wall(), T, frames, TrustConfig(max_distance_ratio=WALL_R),
                                 train_camera=frames.scaled(16, 12))
    assert coarse_field.footprint_scale(frames.scaled(16, 12)) == 1.0


def test_nearness_limit_follows_the_learned_lamp_share():
    """A lamp-lit field (or one without a lamp model) is judged with r_lit; with a weaker lamp the unseen light of a
    nearer view is smaller, so the limit grows as √(1 + (r_lit² − 1)·m_lit/m), up to r_unlit without a lamp. The
    same view 4× nearer to the wall than the training views is then partly confirmed instead of not at all."""
    from nvsaug.render.trust import TrustConfig, nearness_limit, view_trust

    conf = TrustConfig()
    r, r_unlit, m_lit = conf.max_distance_ratio, conf.unlit_distance_ratio, conf.lit_share
    assert r_unlit > r
    assert nearness_limit(conf, None) == r and nearness_limit(conf, m_lit) == r and nearness_limit(conf, 0.9) == r
    assert nearness_limit(conf, 0.0) == r_unlit and nearness_limit(conf, 0.02) == r_unlit
    m = 0.3
    assert nearness_limit(conf, m) == pytest.approx(min(r_unlit, np.sqrt(1 + (r * r - 1) * m_lit / m)))
    limits = [nearness_limit(conf, x) for x in (0.44, 0.3, 0.2, 0.1, 0.05)]
    assert all(a <= b for a, b in zip(limits, limits[1:])) and r < limits[1] < r_unlit

    close = np.eye(4)
    close[2, 3] = 1.5                                                  # 0.5 m from the wall, the views 2 m
    u = {}
    for share in (None, 0.5, 0.02):
        Wall, cam, T, views = _wall_views(share)
        assert views.lamp_share == share
        u[share] = view_trust(views, close, cam, Wall().render(close, cam))["unsupported"]
    assert u[None] == u[0.5] > 0.95                                    # lit: (ρ − 1)/(r − 1) ≥ 1 nearly everywhere
    # unlit: r = r_unlit caps the wall test's r: w ≈ (4 − 1)/(r_unlit − 1) on the axis and less off it
    assert 0.3 < u[0.02] <= min(1.0, 3.0 / (r_unlit - 1.0)) + 1e-9, u


def test_trust_support_needs_the_surface_a_training_view_saw():
    """A point on the surface that two training views saw is supported; a floater in the space they saw through,
    and a point hidden behind that surface, are not."""
    from types import SimpleNamespace

    from nvsaug.dataset import Camera
    from nvsaug.render.trust import TrainingViews, TrustConfig

    class Wall:                         # every training view sees a wall 2 m ahead (z-depth 2 everywhere)
        def render(self, T, cam):
            return SimpleNamespace(depth=np.full((cam.height, cam.width), 2.0), accumulation=np.ones((cam.height, cam.width)))

    cam = Camera(64, 48, 50.0, 50.0, 31.5, 23.5)
    T = np.stack([np.eye(4), np.eye(4)])
    T[1, 0, 3] = 0.1                    # two views 10 cm apart, both looking along +z
    views = TrainingViews(Wall(), T, cam, TrustConfig())
    X = np.array([[0.05, 0.0, 2.0], [0.05, 0.0, 1.2], [0.05, 0.0, 2.6]])   # on the wall, floater, behind it
    rho = views.nearness(X, np.array([0.05, 0.0, 0.0]))
    assert rho[0] == pytest.approx(1.0, abs=0.01) and np.isinf(rho[1:]).all(), rho
    assert views.unconfirmed(X, np.array([0.05, 0.0, 0.0])).tolist() == pytest.approx([0.0, 1.0, 1.0], abs=0.02)


def test_floater_share_counts_near_unsupported_pixels_not_near_structure():
    """A slab 0.8 m ahead of the left quarter of every view, before a wall at 2 m: rendered where the training views
    saw it, it is supported and no floater, though it is nearer than ½ the median depth; a blob at the same depth
    in front of the wall, where the training views saw through to the wall, is a floater."""
    from types import SimpleNamespace

    from nvsaug.dataset import Camera
    from nvsaug.render.trust import TrainingViews, TrustConfig, view_support

    cam = Camera(64, 48, 50.0, 50.0, 31.5, 23.5)

    def scene_depth(T, c):             # z-depth of the slab (world x < −0.2 at z = 0.8) or the wall (z = 2)
        u = np.arange(c.width)[None, :].repeat(c.height, 0)
        x_at_slab = T[0, 3] + 0.8 * (u - c.cx) / c.fx
        return np.where(x_at_slab < -0.2, 0.8, 2.0)

    class Scene:
        def render(self, T, c):
            return SimpleNamespace(depth=scene_depth(T, c), accumulation=np.ones((c.height, c.width)))

    T = np.stack([np.eye(4)] * 3)
    T[:, 0, 3] = [-0.1, 0.0, 0.1]                              # three views side by side, all looking along +z
    views = TrainingViews(Scene(), T, cam, TrustConfig())
    judged = np.eye(4)
    judged[0, 3] = 0.02
    depth = scene_depth(judged, cam)
    near_share = float(np.mean(depth < 1.0))
    assert 0.15 < near_share < 0.35                            # the depth-only test would call this a floater
    clean = view_support(views, judged, cam, SimpleNamespace(depth=depth, accumulation=np.ones_like(depth)))
    assert clean["floater"] < 0.02 and clean["support"] > 0.9, clean
    blob = depth.copy()
    blob[10:30, 40:56] = 0.8                                   # in front of the wall: space the views saw through
    dirty = view_support(views, judged, cam, SimpleNamespace(depth=blob, accumulation=np.ones_like(blob)))
    assert dirty["floater"] == pytest.approx(20 * 16 / blob.size, abs=0.04), dirty


TURBID = (0.8, (0.1, 0.35, 0.3))      # β (1/m) and B∞ of the open-water toy: the sphere fades to B∞ within a few m
GAINS = [1.0, 0.9, 1.1, 0.95, 1.05, 0.92, 1.08, 1.0, 0.9, 1.1, 0.97, 1.03]   # per-frame exposure, ±10 %


@pytest.fixture(scope="module")
def open_water_fields(tmp_path_factory):
    """The sphere alone in turbid water, each frame scaled by its own gain (as a camera's auto-exposure does), and
    two water fields trained on it: the defaults (exposure, open-water term) and without the open-water term."""
    ds = toyscene.write_toy_dataset(tmp_path_factory.mktemp("open") / "ds", n=12, width=32, height=24, water=TURBID,
                                    gains=GAINS)
    kw = dict(water_medium=True, lamp=False, medium_start=0, holdout_every=0)
    return {"defaults": _train(ds, 300, exposure=True, open_water_weight=3e-4, **kw),
            "no_open": _train(ds, 300, exposure=True, open_water_weight=0.0, **kw)}


def _open_water_rays(trainer):
    """(image, origins, dirs, z_scale, target colours) of the training pixels that see open water."""
    d = trainer.data
    for j in d.train_idx:
        miss = torch.from_numpy(toyscene.render_pose(d.T_wc[j], d.camera, water=TURBID)[1].reshape(-1) == 0)
        dirs = (d.dirs_cam.reshape(-1, 3) @ d.R_wc[j].T)[miss].contiguous()
        o = d.centres_n[j][None].expand(dirs.shape[0], 3).contiguous()
        yield j, o, dirs, d.z_scale.reshape(-1)[miss], d.images[j].reshape(-1, 3)[miss].float() / 255.0


def _open_water_stats(trainer) -> dict:
    """Over the open-water pixels: mean object weight beyond the scene box, mean opacity, PSNR (own exposure)."""
    from nvsaug.render.losses import beyond_box_weight
    from nvsaug.render.renderer import RayBundle

    beyond, acc, err, n = 0.0, 0.0, 0.0, 0
    for j, o, dirs, zs, target in _open_water_rays(trainer):
        idx = torch.full((len(dirs),), int(j), dtype=torch.long)
        with torch.no_grad():
            out = trainer.model.render(RayBundle(o, dirs, zs, idx))
        beyond += float(beyond_box_weight(out["weights"], out["t0"], out["t1"], o, dirs)) * len(dirs)
        acc += float(out["acc"].sum())
        err += float(((out["rgb"] - target) ** 2).sum()) / 3
        n += len(dirs)
    return {"beyond": beyond / n, "acc": acc / n, "psnr": -10 * np.log10(err / n)}


def test_open_water_beyond_the_box_stays_the_mediums(open_water_fields):
    """Most of each view is open water, which the medium explains exactly. The open-water term keeps the object
    weight that those rays put beyond the scene box below 5 % (and below the field without it), and those pixels
    still fit to within 35 dB (2 % of the range)."""
    on = _open_water_stats(open_water_fields["defaults"])
    off = _open_water_stats(open_water_fields["no_open"])
    print("open water with / without the term:", on, off)
    assert on["beyond"] < 0.05, on
    assert on["beyond"] < off["beyond"], (on, off)
    assert on["psnr"] > 35.0, on


def test_exposure_follows_the_frames_gain_and_keeps_open_water_empty(open_water_fields):
    """With the per-image exposure (and no open-water term) the learned gains follow the true ones (ratios to their
    geometric mean within 3 %) and the rays through open water stay nearly transparent (opacity < 0.1). Without it
    the field followed the gain with opaque density in the water, since the appearance code reaches only the
    object's colour: measured once on this scene, opacity 0.376 without the exposure against 0.053 with it."""
    tr = open_water_fields["no_open"]
    e = tr.model.field.exposure.weight.detach().mean(1).numpy()     # log-gain per image (RGB mean)
    learned = np.exp(e - e.mean())
    true = np.asarray(GAINS) / np.exp(np.log(GAINS).mean())
    with_exp = _open_water_stats(tr)
    print("learned / true gain", np.round(learned / true, 3), "open water", with_exp)
    assert np.abs(learned / true - 1).max() < 0.03, learned / true
    assert with_exp["acc"] < 0.1, with_exp


def test_grey_exposure_is_one_gain_per_frame():
    """``exposure_colour=False``: a frame's three log-gain parameters act as their mean on every channel, in training
    rays and in the renderer's gain (the water's colour cast with range is then left to the medium)."""
    from nvsaug.render.field import Field
    from nvsaug.render.model import FieldModel
    from nvsaug.render.scene import SceneBox
    from tests.render.conftest import tiny_conf

    for colour in (True, False):
        conf = tiny_conf(max_resolution=96, exposure_colour=colour)
        model = FieldModel(conf, 3, SceneBox(np.zeros(3), 1.0))
        with torch.no_grad():
            model.field.exposure.weight[1] = torch.tensor([0.3, 0.0, -0.15])
        model.trained_images[:] = True
        ray_gain = model.field.exposure_gain(torch.tensor([1, 0]))
        want = torch.exp(torch.tensor([0.3, 0.0, -0.15])) if colour else torch.full((3,), float(np.exp(0.05)))
        assert torch.allclose(ray_gain[0], want, atol=1e-6) and torch.allclose(ray_gain[1], torch.ones(3))
        assert torch.allclose(model.gain_for(1)[0], want, atol=1e-6)
        assert torch.allclose(model.gain_for(None)[0], want ** (1 / 3), atol=1e-6)   # geometric mean of 3 frames
    assert isinstance(Field(tiny_conf(max_resolution=96), 2).exposure, torch.nn.Embedding)

