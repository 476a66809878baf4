"""Water model by hand, turbidity contrast, and render ↔ pose/intrinsics consistency."""

from __future__ import annotations

import numpy as np
import pytest

from nvsaug.geometry import look_at
from nvsaug.synth.water import WATERS, Water, apply_water, range_from_depth, ray_norms

LN2 = float(np.log(2.0))


def test_water_equation_hand_checked_pixel():
    # β_D = ln2 /m and z = 1 m halve the direct signal; β_B = ln2 gives half of B∞ as backscatter.
    w = Water("hand", beta_D=(LN2, 2 * LN2, 0.0), beta_B=(LN2, LN2, 0.0), B_inf=(0.4, 0.2, 0.3), Kd=0.0)
    J = np.array([[[0.6, 0.8, 0.5], [0.6, 0.8, 0.5]]], np.float32)
    z = np.array([[1.0, np.inf]], np.float32)
    I = apply_water(J, z, w)
    # R: 0.6·½ + 0.4·½ = 0.5 ; G: 0.8·¼ + 0.2·½ = 0.3 ; B: no attenuation, no backscatter = 0.5
    np.testing.assert_allclose(I[0, 0], [0.5, 0.3, 0.5], atol=1e-6)
    np.testing.assert_allclose(I[0, 1], [0.4, 0.2, 0.0], atol=1e-6)  # no hit: pure veiling light B∞ (β_B>0)


def test_range_from_depth_uses_ray_length():
    n = ray_norms(3, 3, fx=1.0, fy=1.0, cx=1.0, cy=1.0)
    d = np.array([[2.0, 2.0, 2.0], [2.0, 2.0, 0.0], [2.0, 2.0, 2.0]], np.float32)
    r = range_from_depth(d, n)
    assert r[1, 1] == pytest.approx(2.0)
    assert r[0, 0] == pytest.approx(2.0 * np.sqrt(3.0))  # corner ray (−1, −1, 1)
    assert np.isinf(r[1, 2])


def test_clear_and_sea_coefficients_are_ordered():
    c, s = WATERS["clear"], WATERS["sea"]
    assert np.all(np.array(s.beta_D) > np.array(c.beta_D))
    assert np.all(np.array(s.beta_B) > np.array(c.beta_B))
    assert c.beta_D[0] == max(c.beta_D)  # red is lost first


@pytest.fixture(scope="module")
def basin_views():
    from nvsaug.synth import render_true_views

    T = look_at([-4.5, -0.3, -3.2], [0.0, 0.0, -3.5])
    return T, {w: render_true_views("basin", T[None], 160, 120, turbidity=w)[0] for w in ("clear", "sea")}


def test_sea_is_hazier_than_clear(basin_views):
    _, v = basin_views
    grey = {k: im.astype(np.float64).mean(-1) / 255.0 for k, im in v.items()}
    rms = {k: g.std() for k, g in grey.items()}
    # local contrast (gradient energy) drops too: the structure fades into the veiling light
    grad = {k: np.mean(np.abs(np.diff(g, axis=1))) for k, g in grey.items()}
    assert rms["sea"] < 0.6 * rms["clear"]
    assert grad["sea"] < 0.6 * grad["clear"]
    # the sea image is closer to its veiling light B∞ than the clear image is to its own
    for k in ("clear", "sea"):
        v[k] = v[k].astype(np.float64) / 255.0
    d = {k: np.abs(v[k] - np.array(WATERS[k].B_inf)).mean() for k in ("clear", "sea")}
    assert d["sea"] < 0.7 * d["clear"]


def test_render_depth_lands_on_mesh_at_projected_pixels():
    """Back-project pixels with K, T_wc and the rendered range: the points lie on the scene mesh.

    Pins the renderer to the OpenCV pose/intrinsics conventions (pixel centres at integers)."""
    from nvsaug.synth.render import Renderer, default_camera
    from nvsaug.synth.scene import build_scene, scene_trimesh

    scene = build_scene("basin")
    cam = default_camera(160, 120)
    T = look_at([-4.0, 0.4, -3.0], [0.0, 0.0, -3.4])
    with Renderer(scene, cam) as r:
        J, z = r.render(T)
    assert J.shape == (120, 160, 3) and np.isfinite(z).mean() > 0.5
    rng = np.random.default_rng(0)
    vs, us = np.nonzero(np.isfinite(z))
    pick = rng.choice(len(us), 40, replace=False)
    u, v = us[pick], vs[pick]
    rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones(len(u))], 1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    pts = T[:3, 3] + (rays * z[v, u][:, None]) @ T[:3, :3].T
    import open3d as o3d

    mesh = scene_trimesh(scene)
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    dist = rs.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    # depth buffer precision + silhouette pixels: most points are within 2 cm of the surface
    assert np.median(dist) < 0.01 and np.mean(dist < 0.03) > 0.85


def test_renderer_memory_stays_bounded_over_many_frames():
    """One OSMesa context keeps ≈ 15 MB per lit 320×240 frame; the renderer recycles its context every
    RECYCLE_EVERY frames, so 60 frames grow the process by far less than 60 × 15 MB, and the frames are unchanged."""
    from nvsaug.synth.render import RECYCLE_EVERY, Renderer, default_camera
    from nvsaug.synth.scene import build_scene

    rss_mb = lambda: int(open("/proc/self/statm").read().split()[1]) * 4096 / 2 ** 20  # noqa: E731
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]   # looking along +x, level
    T[2, 3] = -1.5
    with Renderer(build_scene("basin"), default_camera(320, 240)) as r:
        first, _ = r.render(T)
        before = rss_mb()
        for _ in range(2 * RECYCLE_EVERY + 10):
            J, _ = r.render(T)
        grown = rss_mb() - before
    assert grown < 8.0 * (2 * RECYCLE_EVERY + 10), grown
    np.testing.assert_array_equal(J, first)          # a recycled context renders the same image


def test_lamp_off_leaves_only_daylight():
    """``SynthConfig.lamp`` = 0 (``synth --lamp 0``): the pillar seen from 0.6 m keeps its daylight and loses the lamp's
    light, most at the image centre (the beam's axis); a negative intensity is refused."""
    from nvsaug.errors import ConfigError
    from nvsaug.synth import SynthConfig, render_true_views

    T = look_at([0.0, -0.85, -3.0], [0.0, 0.0, -3.0])
    lit, dark = (render_true_views("pillar", T[None], 80, 60, lamp=lamp)[0].astype(float) for lamp in (None, 0.0))
    centre = (slice(25, 35), slice(35, 45))
    assert dark[centre].mean() > 10                                 # daylight still reaches the pillar
    assert lit[centre].mean() > dark[centre].mean() + 40             # the lamp is the pillar's main light up close
    with pytest.raises(ConfigError, match="lamp"):
        SynthConfig(scene="pillar", lamp=-1.0)


def test_true_views_through_the_runs_camera():
    """``render_true_views(camera=SynthConfig)``: the frames a run would record at those poses — the noise-free
    truth plus the config's sensor noise (σ 0.012·√(0.5 + I) of full scale: ≈ 3–4 grey levels), its brightness drift
    and JPEG; the same seed gives the same frames, another seed other noise."""
    from nvsaug.synth import SynthConfig, render_true_views

    T = np.stack([look_at([0.0, -3.0 + 0.1 * k, -2.0], [0.0, 0.0, -3.5]) for k in range(4)])
    clean = render_true_views("basin", T, 96, 72).astype(float)
    cam = SynthConfig(noise_sigma=0.012, drift=0.0, jpeg_quality=95)
    a = render_true_views("basin", T, 96, 72, camera=cam).astype(float)
    b = render_true_views("basin", T, 96, 72, camera=cam).astype(float)
    c = render_true_views("basin", T, 96, 72, camera=SynthConfig(noise_sigma=0.012, drift=0.0, jpeg_quality=95,
                                                                   seed=1)).astype(float)
    resid = (a - clean).std()
    assert 2.0 < resid < 6.0, resid
    assert abs((a - clean).mean()) < 0.5                     # no drift asked: no gain change
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).mean() > 1.0
    drift = render_true_views("basin", T, 96, 72, camera=SynthConfig(noise_sigma=0.0, drift=0.3, jpeg_quality=95))
    gains = drift.reshape(4, -1).mean(1) / clean.reshape(4, -1).mean(1)
    assert np.ptp(gains) > 0.05, gains                       # the brightness changes from frame to frame
