"""How far a rendered view can be trusted: per-image cues and the ``trust`` score (0–1, higher is better).

Cues of one render (depth ``d`` along the optical axis, accumulation ``a``, depth spread ``σ_d``):

* ``confidence`` = ``mean_p[a(p) · 1(a(p) ≥ a_min ∧ σ_d(p) ≤ ρ·d(p))]``: the opaque, sharply localised share of
  the image (``a_min = 0.5``, ``ρ = 0.1``); ``accumulation`` = mean ``a``; ``neg_depth_spread`` = −median
  ``σ_d/d`` over opaque pixels.
* multi-view confirmation: on a grid of pixels, the surface point ``X = c + R·(K⁻¹[u,v,1]ᵀ·d)`` of every opaque
  pixel is *seen* by training camera j when it projects into image j in front of the camera and lies on the surface
  that view j saw there (``|z_j(X) − D_j(u_j, v_j)| ≤ τ·D_j`` with ``D_j`` the field's own depth map of training view
  j, which must be opaque: behind it X was occluded, in front of it X sits in space that view j saw through, so a
  floater is not seen), from within ``θ_max`` of the judged ray (``∠(X − c, X − c_j) ≤ θ_max``). Its *nearness*
  ``ρ`` is the ``min_views``-th smallest range ratio ``‖X − c_j‖ / ‖X − c‖`` over the views that saw it (∞ when
  fewer did), and its unconfirmed weight is ``w = clip((ρ − 1)/(r − 1), 0, 1)``: 0 when two training views were at
  least as near, 1 when the judged view is ``r``× nearer than the second-nearest of them or they did not see
  it. The nearness limit ``r`` depends on the field's learned lamp share ``m`` (the mean over the channels of
  ``b/(a+b)``, :mod:`nvsaug.render.lamp`; a field without a lamp model counts as lit): a nearer view of a lamp-lit
  surface is brighter than any training view saw it, by ``≈ m(ρ² − 1)`` of its light, while without a lamp it only
  needs finer detail. So ``r = r_lit`` (4) for ``m ≥ m_lit`` (0.45; the lit fields here learn 0.50–0.52), and below
  it the ratio at which the unseen light equals the lit case's, ``√(1 + (r_lit² − 1)·m_lit/m)``, capped at
  ``r_unlit`` (6), the detail limit. The ranges are counted in pixel footprints when the render is coarser than the training frames: ρ is multiplied
  by ``min(1, f / f_train)`` (``f = √(f_x f_y)`` in pixels of the judged render, ``f_train`` of the frames), since a
  pixel of the judged view covers ``‖X − c‖ / f`` and one of view j ``‖X − c_j‖ / f_train``; a nearer view rendered
  at a coarser size needs no finer detail than the frames recorded (a render finer than the frames counts as at
  their size). On the paper benchmark's aimed D4 (96² renders of 320×240 frames, factor 0.35) the views 1 m below
  D2, 27–33 dB, had trust 0.37 median with ranges alone and 0.98 with footprints, while the views 2 m below it (25 cm
  above the floor, 55 of 63 below 20 dB) stay at 0.32. Nearer than its views, a render needs detail they did not
  record and (with a lamp) light they never saw: on
  benchmarks/field.py's pillar (40 moved views, 10-min field) the squared error of seen pixels is 0.0019 at
  ρ 0.8–1, 0.0056 at 1–1.25, 0.0084 at 1.25–1.5 and 0.018 at 1.5–2; farther views (ρ < 1) stay good (0.0031 at
  0.5–0.67), so they are not penalised. A fog wall (a camera inside density that the training views saw from metres
  away) and surfaces that no training view saw get w = 1. ``support`` = Σ(1 − w) / max(opaque pixels,
  ``min_opaque``·pixels): a view that renders little structure cannot be confirmed either.
* ``unsupported`` ``u`` = Σ w / sampled pixels: the share of the image where the render shows a surface that the
  training views do not confirm. Its error dominates a view's. On the pillar the Spearman correlation of ``trust``
  with the true PSNR is 0.93 with the graded w, 0.81 with a hard cut at ``1/r ≤ ρ ≤ r`` (0.41 for ``support``
  alone); on basin 0.66 vs 0.35, on turbid water 0.86 vs 0.02.
* ``observed`` ``o``: the share of sampled pixels that the training views confirm, i.e. Σ(1 − w) over opaque pixels plus
  transparent pixels whose ray, sampled at ``ray_samples`` depths on [0.1, ``ray_range``]·(median training depth),
  lies everywhere in space that a training view saw through (in front of its rendered surface, or where it
  rendered none) and crosses no surface that ``min_views`` training views saw (a render that misses a surface).
* ``trust`` = ``2^(−u / u_half) · min(1, o / o_min)``: 1 for a fully confirmed view, 0.5 where ``u_half`` (0.2) of
  the image is unconfirmed surface, 0.25 at 0.4; never flat, so bad views stay ranked too. ``r`` and ``u_half`` were
  chosen so that one cut, ``trust ≥ 0.5``, keeps ≥ 95 % good views (≥ 20 dB against true renders) and ≥ 75 % of
  the good views (benchmarks/trust_grid.py, numbers in docs/results.md). On benchmarks/field.py's moved pillar (two
  field seeds; the fit) r = 2.5 kept 97 % good views but only 78–81 % of them, r_lit = 4 keeps 97 % and 95 %; r = 6
  keeps 95 % and r = 10 92–95 % (the light a nearer view needs and the runs never saw). With ``r_lit`` alone the pillar
  with the lamps off kept 75 % of its views (all of them good), with ``r_unlit`` 82 %. Held out: the paper
  benchmark's D4 of both kinds (672 renders at 96²), the turbid, basin, transients and lamp-less basin moved cases,
  100 % and 100 %. A larger ``u_half`` (0.3) keeps more pillar views but lets all 9 bad D4 views of the aimed run pass. The factor ``o / o_min``
  (``o_min`` = 0.1) scales down a view that sees almost nothing the training views saw, e.g. open water that no
  training view looked into: an empty render there cannot be confirmed. Transparent pixels do not enter ``u``:
  unobserved water renders as medium colour and is right there (basin: 20–30 % of the pixels of good moved views,
  squared error < 0.001), and the crossed-surface test is noisy in haze (turbid: 20–30 % of the pixels of views at
  33–43 dB), so it only decides ``o``.
* ``floater``: the share of the opaque sampled pixels that are nearer than ``floater_depth_ratio`` × their median
  depth *and* unconfirmed (w = 1): a near blob that no training view saw as a surface. A near structure that the
  training views saw (a pillar in front of the seabed) is confirmed and is not a floater; the depth-only test
  (share nearer than ½ the median, the QA report's fallback for datasets without this column) flags it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nvsaug.dataset import Camera


#: the per-image trust cues that render-views writes as poses.csv columns
TRUST_COLUMNS = ("trust", "support", "unsupported", "observed", "floater")


@dataclass(frozen=True)
class TrustConfig:
    grid_w: int = 32                 #: sampled pixels per row of the judged view
    grid_h: int = 24
    train_width: int = 64            #: width of the training views' depth maps
    min_accumulation: float = 0.5    #: a_min: a pixel carries a surface
    spread_rel: float = 0.1          #: ρ of ``confidence``
    occlusion_tol: float = 0.12      #: τ: relative depth tolerance of the on-the-surface test
    # r_lit, the nearness limit of a lamp-lit field in the unconfirmed weight w = clip((ρ − 1)/(r − 1), 0, 1), chosen
    # with u_half by benchmarks/trust_grid.py (module doc): at trust ≥ 0.5 on the moved pillar (40 views, 3 below
    # 20 dB), precision / recall with u_half 0.2: r 1.5 100 / 68 %, r 2.5 97 / 78 %, r 3 97 / 86 %, r 4 97 / 95 %,
    # r 6 95 / 97 %, r 10 92–95 / 97–100 %
    max_distance_ratio: float = 4.0
    #: r_unlit: the nearness limit without a lamp (detail only). The lit pillar holds 95 % precision up to r = 6 with
    #: its light error added, so detail alone is safe there; on the lamp-less pillar (no view below 20 dB) recall is
    #: 75 % at r 4, 82 % at 6, 85 % at 10
    unlit_distance_ratio: float = 6.0
    #: m_lit: a field whose learned lamp share is at least this counts as lamp-lit (r = r_lit)
    lit_share: float = 0.45
    max_angle_deg: float = 40.0      #: θ_max
    min_views: int = 2
    min_opaque: float = 0.5          #: support's denominator is at least this share of the sampled pixels
    max_views: int = 300             #: training views used (evenly spaced over the run)
    floater_depth_ratio: float = 0.5  #: ``floater``: nearer than this × the median opaque depth (as the QA report)
    unsupported_half: float = 0.2    #: u_half: the unsupported share at which ``trust`` = 0.5
    min_observed: float = 0.1        #: o_min
    ray_samples: int = 12            #: depths per transparent ray for ``observed``
    ray_range: float = 2.0           #: … up to this × the median depth of the training views


def image_confidence(out, min_accumulation: float = 0.5, spread_rel: float = 0.1) -> dict:
    """``confidence``, ``accumulation``, ``depth_spread`` and ``neg_depth_spread`` of a render (see module doc)."""
    depth = np.asarray(out.depth, np.float32)
    acc = np.clip(np.asarray(out.accumulation, np.float32), 0.0, 1.0)
    std = np.asarray(out.depth_std, np.float32)
    valid = (acc >= min_accumulation) & np.isfinite(depth) & (depth > 0)
    rel = np.where(valid, np.nan_to_num(std, nan=np.inf) / np.where(valid, depth, 1.0), np.inf)
    sharp = valid & (rel <= spread_rel)
    spread = float(np.median(rel[valid])) if valid.any() else float("nan")
    return {"confidence": float(np.mean(acc * sharp)), "accumulation": float(acc.mean()), "depth_spread": spread,
            "neg_depth_spread": -spread if np.isfinite(spread) else float("nan")}


def nearness_limit(conf: TrustConfig, lamp_share: float | None) -> float:
    """``r`` for a field with learned lamp share ``m`` (module doc): ``r_lit`` when ``m ≥ m_lit`` or unknown (None),
    else ``min(r_unlit, √(1 + (r_lit² − 1)·m_lit/m))``, never below ``r_lit``."""
    r = conf.max_distance_ratio
    if lamp_share is None or not np.isfinite(lamp_share) or lamp_share >= conf.lit_share:
        return r
    light = np.sqrt(1.0 + (r * r - 1.0) * conf.lit_share / max(float(lamp_share), 1e-9))
    return float(max(r, min(conf.unlit_distance_ratio, light)))


def lamp_share(renderer) -> float | None:
    """The learned lamp share ``b/(a+b)`` of a field renderer (mean over the channels), or None (no lamp model)."""
    lamp = getattr(getattr(getattr(renderer, "model", None), "field", None), "lamp", None)
    if lamp is None:
        return None
    return float(np.mean(lamp.summary()["lamp_share"]))


def _focal_px(camera: Camera) -> float:
    """``√(f_x f_y)``: a camera's focal length in pixels, the angular size of its pixel (footprint scale)."""
    return float(np.sqrt(camera.fx * camera.fy))


def _grid(camera: Camera, nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    u = (np.arange(nx) + 0.5) * camera.width / nx - 0.5
    v = (np.arange(ny) + 0.5) * camera.height / ny - 0.5
    return np.meshgrid(u, v)


class TrainingViews:
    """Depth maps of the training cameras, rendered once by the field at ``train_width``, for the visibility test,
    and the focal length of the frames the field was trained on (``train_camera``), for the footprint scale."""

    def __init__(self, renderer, T_wc: np.ndarray, camera: Camera, conf: TrustConfig,
                 train_camera: Camera | None = None):
        self.conf = conf
        #: f_train: the focal length (px) of the frames the field was trained at (default: ``camera``'s)
        self.focal_px = _focal_px(train_camera or camera)
        #: the field's learned lamp share (None: no lamp model), which sets the nearness limit (:func:`nearness_limit`)
        self.lamp_share = lamp_share(renderer)
        w = min(conf.train_width, camera.width)
        h = max(1, int(round(camera.height * w / camera.width)))
        self.camera = camera.scaled(w, h)
        T_wc = np.asarray(T_wc, np.float64).reshape(-1, 4, 4)
        self.T_wc = T_wc[np.unique(np.linspace(0, len(T_wc) - 1, min(len(T_wc), conf.max_views)).round().astype(int))]
        R = self.T_wc[:, :3, :3]
        self._R_rows = R.transpose(1, 0, 2).reshape(3, -1)                            # [j, 3n + i] = R_n[j, i]
        self._C_rows = np.einsum("nj,nji->ni", self.T_wc[:, :3, 3], R)                # c_n·R_n
        depths = []
        for T in self.T_wc:
            r = renderer.render(T, self.camera)
            d = np.where(np.asarray(r.accumulation) >= conf.min_accumulation, np.asarray(r.depth), 0.0)
            depths.append(d.astype(np.float32))
        self.depth = np.stack(depths) if depths else np.zeros((0, h, w), np.float32)
        seen = self.depth[self.depth > 0]
        self.median_depth = float(np.median(seen)) if seen.size else float("nan")

    def _project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(z, D, inside, on), each (N,P): the z-depth of world points ``X`` (P,3) in every training view, that
        view's rendered depth at their pixel (0 = no surface), whether they project into it in front of the camera,
        and whether they lie on the surface it saw there (``|z − D| ≤ τ·D``): not behind it (occluded) and not in
        front of it (in the free space that view saw through, where a floater or a haze blob of a render sits)."""
        cam = self.camera
        C = self.T_wc[:, :3, 3]
        N = len(C)
        # Rᵀ(X − c_j) = X·R_j − c_j·R_j for row vectors, as one (P,3)·(3,3N) product: (N,P,3)
        xc = (X @ self._R_rows).reshape(len(X), N, 3).transpose(1, 0, 2) - self._C_rows[:, None, :]
        z = xc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            zs = np.where(z > 1e-3, z, 1.0)
            u, v = cam.normalized_to_pixel(xc[..., 0] / zs, xc[..., 1] / zs)   # the lens model of the views
        ui, vi = np.round(u), np.round(v)
        inside = (z > 1e-3) & (ui >= 0) & (ui < cam.width) & (vi >= 0) & (vi < cam.height)
        ui = np.where(inside, ui, 0).astype(np.int64)
        vi = np.where(inside, vi, 0).astype(np.int64)
        D = self.depth[np.arange(len(C))[:, None], vi, ui]
        return z, D, inside, inside & (D > 0) & (np.abs(z - D) <= self.conf.occlusion_tol * D)

    def nearness(self, X: np.ndarray, c_new: np.ndarray) -> np.ndarray:
        """``ρ`` of each world point ``X`` (P,3) seen from the judged camera centre ``c_new``: the ``min_views``-th
        smallest range ratio ``‖X − c_j‖ / ‖X − c_new‖`` over the training views j that saw X unoccluded (on their
        surface) from within ``θ_max`` of the judged ray. ρ ≤ 1: ``min_views`` training views were at least as near
        as the judged one; ρ = 2.5: the judged view is 2.5× nearer than the second-nearest of them; ``inf``: fewer
        than ``min_views`` views saw X."""
        conf = self.conf
        C = self.T_wc[:, :3, 3]
        k = conf.min_views
        if len(C) < k:
            return np.full(len(X), np.inf)
        _, _, _, visible = self._project(X)
        r_new = np.linalg.norm(X - c_new, axis=-1)                                # (P,)
        to_j = X[None] - C[:, None]                                               # (N,P,3)
        r_j = np.linalg.norm(to_j, axis=-1)
        cosang = (to_j * (X - c_new)[None]).sum(-1) / np.maximum(r_j * r_new[None], 1e-12)
        seen = visible & (cosang >= np.cos(np.radians(conf.max_angle_deg)))
        ratio = np.where(seen, r_j / np.maximum(r_new, 1e-9)[None], np.inf)
        return np.partition(ratio, k - 1, axis=0)[k - 1]

    def footprint_scale(self, camera: Camera) -> float:
        """``min(1, f / f_train)``: how much coarser a pixel of a render with ``camera`` is than a training frame's
        at the same range (module doc)."""
        return min(1.0, _focal_px(camera) / self.focal_px)

    def unconfirmed(self, X: np.ndarray, c_new: np.ndarray, footprint_scale: float = 1.0) -> np.ndarray:
        """Weight ``w = clip((s·ρ − 1)/(r − 1), 0, 1)`` (``r`` = :func:`nearness_limit`, ``s`` =
        ``footprint_scale``) of each surface point: 0 when ``min_views`` training views saw it with pixels as fine as
        the judged view's, 1 when it needs ``r``× finer ones than they had or fewer saw it."""
        r = nearness_limit(self.conf, self.lamp_share)
        rho = self.nearness(X, c_new) * footprint_scale
        return np.where(np.isfinite(rho), np.clip((rho - 1.0) / (r - 1.0), 0.0, 1.0), 1.0)

    def free_rays(self, origin: np.ndarray, dirs: np.ndarray, chunk: int = 4096) -> np.ndarray:
        """Whether each ray ``origin + z·dirs`` (dirs (P,3) with unit optical-axis component) is confirmed empty: at
        every sampled z on [0.1, ``ray_range``]·``median_depth`` some training view saw the point as free space, and
        fewer than ``min_views`` saw a surface there."""
        conf = self.conf
        if not np.isfinite(self.median_depth) or not len(dirs):
            return np.zeros(len(dirs), bool)
        zk = np.geomspace(0.1, conf.ray_range, conf.ray_samples) * self.median_depth
        X = (origin[None, None, :] + dirs[:, None, :] * zk[None, :, None]).reshape(-1, 3)
        free = np.empty(len(X), bool)
        for a in range(0, len(X), chunk):
            z, D, inside, on = self._project(X[a:a + chunk])
            seen_free = inside & ((D == 0) | (z < (1.0 - conf.occlusion_tol) * D))
            free[a:a + chunk] = (seen_free.sum(0) >= 1) & (on.sum(0) < conf.min_views)
        return free.reshape(len(dirs), conf.ray_samples).all(1)


def view_support(views: TrainingViews, T_wc: np.ndarray, camera: Camera, out) -> dict:
    """``support``, ``unsupported`` and ``observed`` of a render at ``T_wc`` (see module doc), with ``opaque_share``
    of the sampled pixels and the ``floater`` share (unsupported near pixels of the opaque ones)."""
    conf = views.conf
    uu, vv = _grid(camera, conf.grid_w, conf.grid_h)
    H, W = camera.height, camera.width
    ui = np.clip(np.round(uu).astype(int), 0, W - 1)
    vi = np.clip(np.round(vv).astype(int), 0, H - 1)
    depth = np.asarray(out.depth, np.float64)[vi, ui]
    acc = np.asarray(out.accumulation, np.float64)[vi, ui]
    opaque = (acc >= conf.min_accumulation) & np.isfinite(depth) & (depth > 0)
    n = opaque.size
    from nvsaug.render.scene import camera_dirs

    T_wc = np.asarray(T_wc, np.float64)
    rays = camera_dirs(camera, uu, vv) @ T_wc[:3, :3].T     # z = 1 directions in the world: X = c + ray·depth
    c = T_wc[:3, 3]
    empty = views.free_rays(c, rays[~opaque])
    if not opaque.any():
        return {"support": 0.0, "unsupported": 0.0, "observed": float(empty.sum()) / n, "opaque_share": 0.0,
                "floater": 0.0}
    X = rays[opaque] * depth[opaque][:, None] + c
    w = views.unconfirmed(X, c, views.footprint_scale(camera))  # 0 = confirmed … 1 = unconfirmed surface point
    d = depth[opaque]
    near = d < conf.floater_depth_ratio * np.median(d)
    return {"support": float((1.0 - w).sum()) / max(int(opaque.sum()), conf.min_opaque * n),
            "unsupported": float(w.sum()) / n, "observed": float((1.0 - w).sum() + empty.sum()) / n,
            "opaque_share": float(opaque.mean()), "floater": float(np.mean(near & (w >= 1.0)))}


def trust_score(unsupported: float, observed: float, conf: TrustConfig = TrustConfig()) -> float:
    """``trust = 2^(−u / u_half) · min(1, o / o_min)`` (module doc)."""
    return float(2.0 ** (-unsupported / conf.unsupported_half) * min(1.0, observed / conf.min_observed))


def view_trust(views: TrainingViews | None, T_wc: np.ndarray, camera: Camera, out) -> dict:
    """``trust`` and the cues it is made of; ``trust`` is NaN when the field has no training poses."""
    if views is None:
        return {k: float("nan") for k in TRUST_COLUMNS + ("opaque_share",)}
    s = view_support(views, T_wc, camera, out)
    return {"trust": trust_score(s["unsupported"], s["observed"], views.conf), **s}
