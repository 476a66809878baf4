"""The renderable model: field + occupancy grid + scene box (shared by the trainer and :func:`nvsaug.render.api.load_field`)."""

from __future__ import annotations

import math

import torch

from nvsaug.render.config import FieldConfig
from nvsaug.render.field import Field
from nvsaug.render.renderer import RayBundle, coarse_pass, render_rays
from nvsaug.render.sampler import (OccupancyGrid, block_directions, candidate_edges, pixel_blocks, resample,
                                   shared_coarse)
from nvsaug.render.scene import SceneBox




class FieldModel(torch.nn.Module):
    """Field + occupancy grid + scene box: everything needed to render."""

    def __init__(self, conf: FieldConfig, n_images: int, box: SceneBox):
        super().__init__()
        self.conf = conf
        self.box = box
        self.field = Field(conf, n_images)
        dt_min = (2 * math.sqrt(3)) / conf.coarse_steps_inner
        self.dt_min = dt_min
        self.grid = OccupancyGrid(conf.grid_resolution, conf.grid_density_threshold, conf.grid_decay)
        self.register_buffer("edges", candidate_edges(conf.near_m / box.scale, conf.far_normalised, conf.coarse_steps_inner))
        self.register_buffer("trained_images", torch.zeros(max(n_images, 1), dtype=torch.bool))

    def mean_appearance(self) -> torch.Tensor:
        w = self.field.appearance.weight
        m = self.trained_images
        return (w[m].mean(0) if m.any() else w.mean(0)).detach()

    def gain_for(self, image_idx: int | None) -> torch.Tensor | None:
        """Exposure gain (1,3) of a training image, or the trained images' geometric mean for None; None without
        an exposure model."""
        e = self.field.exposure
        if e is None:
            return None
        w = self.field.log_gain(e.weight)
        if image_idx is not None:
            return torch.exp(w[int(image_idx)])[None].detach()
        m = self.trained_images
        return torch.exp((w[m] if m.any() else w).mean(0))[None].detach()

    def appearance_for(self, image_idx: int | None, n: int) -> torch.Tensor:
        if image_idx is None:
            return self.mean_appearance()[None].expand(n, -1)
        return self.field.appearance.weight[int(image_idx)][None].expand(n, -1)

    def density_u(self, u: torch.Tensor) -> torch.Tensor:
        return self.field.density_head(self.field.grid(u.contiguous()))[0]

    def render(self, rays: RayBundle, gen: torch.Generator | None = None, app: torch.Tensor | None = None) -> dict:
        c = self.conf
        return render_rays(self.field, self.grid, rays, self.edges, self.box.scale, c.fine_samples, c.termination_T,
                           gen, app)

    @torch.no_grad()
    def render_image(self, R_wc: torch.Tensor, centre_n: torch.Tensor, dirs_cam: torch.Tensor, z_scale: torch.Tensor,
                     image_idx: int | None = None, chunk: int = 8192, coarse_stride: int = 1,
                     fine_samples: int | None = None) -> dict:
        """Full image (H,W) from camera-frame unit directions; returns tensors rgb/depth/acc/depth_std.

        ``coarse_stride`` s > 1 runs the coarse pass and the resampling once per s×s pixel block (see
        :mod:`nvsaug.render.sampler`);
        ``fine_samples`` overrides ``conf.fine_samples``.
        """
        H, W = dirs_cam.shape[:2]
        d = (dirs_cam.reshape(-1, 3) @ R_wc.T).contiguous()
        zs = z_scale.reshape(-1)
        o = centre_n[None].expand(d.shape[0], 3)
        c = self.conf
        k = fine_samples or c.fine_samples
        shared = None
        if coarse_stride > 1:
            db = block_directions(d.reshape(H, W, 3), coarse_stride)
            hb, wb = db.shape[:2]
            db = db.reshape(-1, 3)
            ob = centre_n[None].expand(db.shape[0], 3).contiguous()
            parts = [coarse_pass(self.field, self.grid, ob[s:s + chunk], db[s:s + chunk], self.edges, c.termination_T)
                     for s in range(0, db.shape[0], chunk)]
            w_b, m_b = shared_coarse(torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts]), hb, wb)
            # rendering resamples deterministically, so every pixel of a block draws the same intervals from the
            # block's shared weights: resample once per block (s² fewer rows, and no per-pixel copy of the weights)
            iv = [resample(self.edges, w_b[s:s + chunk], m_b[s:s + chunk], k, None) for s in range(0, w_b.shape[0], chunk)]
            shared = (torch.cat([t[0] for t in iv]), torch.cat([t[1] for t in iv]))
            block_of = pixel_blocks(H, W, coarse_stride, d.device)
        outs = {key: [] for key in ("rgb", "depth", "acc", "depth_std")}
        gain = self.gain_for(image_idx)
        for s in range(0, d.shape[0], chunk):
            n = min(chunk, d.shape[0] - s)
            app = self.appearance_for(image_idx, n)
            intervals = None
            if shared is not None:
                b = block_of[s:s + n]
                intervals = (shared[0][b], shared[1][b])
            r = render_rays(self.field, self.grid, RayBundle(o[s:s + n].contiguous(), d[s:s + n], zs[s:s + n], None),
                            self.edges, self.box.scale, k, c.termination_T, None, app,
                            gain=gain, intervals=intervals, image=True)
            for key in outs:
                outs[key].append(r[key])
        return {key: torch.cat(v).reshape(H, W, -1).squeeze(-1) for key, v in outs.items()}
