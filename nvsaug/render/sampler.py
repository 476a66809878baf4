"""Where samples go: an occupancy grid (instant-ngp) + coarse density pass with early termination +
inverse-CDF resampling (the shared-network analogue of nerfacto's proposal sampling).

1. Candidate bin edges, the same for every ray (normalised units): ``n_inner`` equal steps over the box
   diagonal ``[near, 2√3]`` then ``n_outer`` steps uniform in disparity up to ``far``.
2. Occupancy grid: ``G³`` cells over the contracted cube ``[−2, 2]³``; each holds an EMA-max of σ
   (``v ← max(decay·v, σ(random point in cell))``); a cell is occupied if ``v > min(τ/Δt_min, mean v)``.
3. Coarse pass (no gradient): σ at the candidates in occupied cells only, marched in chunks along the ray;
   a ray stops once its transmittance ``T < termination_T``. Weights ``w_i = T_i (1 − e^{−σ_i Δ_i})``.
   When rendering an image, the coarse pass may run once per ``s×s`` pixel block (ray through the block's mean
   direction; :func:`shared_coarse`): a pixel resamples from the max of the weights of its block and the 8
   neighbouring blocks (so a pixel at a silhouette edge keeps both surfaces), ≈ s² fewer coarse samples.
4. ``K+1`` edges drawn from the piecewise-constant pdf ``∝ w + floor`` (stratified, jittered when training);
   the ``K`` intervals between them are the samples that are trained and rendered.
"""

from __future__ import annotations

import math

import torch

from nvsaug.render.contraction import contract, uncontract


def candidate_edges(near: float, far: float, n_inner: int, n_outer: int = 32) -> torch.Tensor:
    t_box = 2.0 * math.sqrt(3.0)
    near = min(near, t_box * 0.5)
    inner = torch.linspace(near, t_box, n_inner + 1, dtype=torch.float64)
    if far <= t_box:
        return inner.clamp(max=far).float()
    s = torch.linspace(0, 1, n_outer + 1, dtype=torch.float64)[1:]
    outer = 1.0 / (1.0 / t_box * (1 - s) + 1.0 / far * s)
    return torch.cat([inner, outer]).float()


class OccupancyGrid(torch.nn.Module):
    def __init__(self, resolution: int, threshold: float, decay: float):
        super().__init__()
        self.G = int(resolution)
        self.threshold = float(threshold)
        self.decay = float(decay)
        self.register_buffer("values", torch.zeros(self.G**3))
        self.register_buffer("occupied", torch.ones(self.G**3, dtype=torch.bool))
        # cells inside at least one training camera's frustum: nothing else was observed, so nothing else may
        # hold density (a camera moved behind the run's cameras must not look into unconstrained hash noise)
        self.register_buffer("seen", torch.ones(self.G**3, dtype=torch.bool))

    def cell_centres(self) -> torch.Tensor:
        """Normalised-world centres (G³,3) of the cells (inverse contraction of the contracted-cube centres)."""
        G, dev = self.G, self.values.device
        idx = torch.arange(G**3, device=dev)
        ijk = torch.stack([idx // (G * G), (idx // G) % G, idx % G], -1).float()
        return uncontract((ijk + 0.5) / G * 4.0 - 2.0)                  # contracted coordinates in (−2, 2)

    @torch.no_grad()
    def mark_seen(self, R_wc: torch.Tensor, centres_n: torch.Tensor, fx: float, fy: float, cx: float, cy: float,
                  width: int, height: int, margin_px: float = 2.0) -> float:
        """``seen`` = cells whose centre projects into at least one camera (camera-to-world ``R_wc`` (N,3,3),
        normalised centres (N,3), pinhole intrinsics), in front of it; returns the seen share."""
        x = self.cell_centres()
        # a cell counts when any part of it may be in view: its bounding-sphere radius (normalised world; a
        # contracted cell is stretched by 1/(2 − n)²) widens the image and the near plane
        n = x.abs().amax(-1).clamp_min(1e-9)
        rad = (2.0 / self.G) * 3 ** 0.5 * n.clamp_min(1.0) ** 2          # ‖x‖∞ = 1/(2 − m): d‖x‖/dm = ‖x‖²
        seen = torch.zeros(self.G**3, dtype=torch.bool, device=x.device)
        for R, c in zip(R_wc, centres_n):
            xc = (x - c) @ R                                              # Rᵀ(x − c) for row vectors
            z = xc[:, 2]
            zc = z.clamp_min(1e-6)
            u = fx * xc[:, 0] / zc + cx
            v = fy * xc[:, 1] / zc + cy
            mu = margin_px + fx * rad / zc
            mv = margin_px + fy * rad / zc
            seen |= (z > -rad) & (u >= -mu) & (u <= width - 1 + mu) & (v >= -mv) & (v <= height - 1 + mv)
        self.seen.copy_(seen)
        self.occupied &= seen
        return float(seen.float().mean())

    def cell_index(self, x: torch.Tensor) -> torch.Tensor:
        """Flat cell index of normalised-world points (…,3)."""
        u = (contract(x) + 2.0) * 0.25
        c = (u * self.G).long().clamp_(0, self.G - 1)
        return (c[..., 0] * self.G + c[..., 1]) * self.G + c[..., 2]

    def query(self, x: torch.Tensor) -> torch.Tensor:
        return self.occupied[self.cell_index(x)]

    @torch.no_grad()
    def update(self, density_u, gen: torch.Generator, all_cells: bool, dt_min: float, chunk: int = 1 << 16):
        """``density_u(u)`` gives σ at encoding coordinates ``u ∈ [0,1]³``."""
        G, dev = self.G, self.values.device
        n = G**3
        if all_cells:
            idx = torch.arange(n, device=dev)
        else:
            idx_rand = torch.randint(0, n, (n // 4,), generator=gen, device=dev)
            occ = torch.nonzero(self.occupied).flatten()
            if len(occ):
                pick = torch.randint(0, len(occ), (n // 4,), generator=gen, device=dev)
                idx = torch.cat([idx_rand, occ[pick]])
            else:
                idx = idx_rand
            idx = torch.unique(idx)
        k = idx % G
        j = (idx // G) % G
        i = idx // (G * G)
        jitter = torch.rand((len(idx), 3), generator=gen, device=dev)
        u = (torch.stack([i, j, k], -1).float() + jitter) / G
        sig = torch.cat([density_u(u[s:s + chunk]) for s in range(0, len(u), chunk)]) if len(u) else u[:, 0]
        self.values.mul_(self.decay)
        self.values[idx] = torch.maximum(self.values[idx], sig.float())
        thr = min(self.threshold / dt_min, float(self.values.mean()))
        self.occupied.copy_((self.values > thr) & self.seen)


def _march_torch(grid: OccupancyGrid, o: torch.Tensor, d: torch.Tensor, mids: torch.Tensor, s0: int, s1: int):
    x = o[:, None, :] + d[:, None, :] * mids[None, s0:s1, None]          # (A,C,3)
    occ = grid.query(x)
    ray, b = torch.nonzero(occ, as_tuple=True)
    return ray, b + s0, x[ray, b]


@torch.no_grad()
def coarse_weights(density, grid: OccupancyGrid, origins: torch.Tensor, dirs: torch.Tensor, edges: torch.Tensor,
                   termination_T: float, chunk: int = 32, ext=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights (R,S) and the alive∧occupied mask (R,S) of the candidate bins; ``density(x)`` → σ.

    ``ext`` (the compiled kernel module, CPU) marches the occupancy grid in C++; else torch.
    """
    R, S = origins.shape[0], edges.numel() - 1
    dev = origins.device
    mids = 0.5 * (edges[1:] + edges[:-1])
    deltas = edges[1:] - edges[:-1]
    w = torch.zeros(R, S, device=dev)
    mask = torch.zeros(R, S, dtype=torch.bool, device=dev)
    logT = torch.zeros(R, device=dev)
    active = torch.arange(R, device=dev)
    use_ext = ext is not None and dev.type == "cpu"
    for s0 in range(0, S, chunk):
        if active.numel() == 0:
            break
        s1 = min(S, s0 + chunk)
        o, d = origins[active], dirs[active]
        if use_ext:
            ray, b, x = ext.march(o, d, edges, grid.occupied, grid.G, s0, s1)
        else:
            ray, b, x = _march_torch(grid, o, d, mids, s0, s1)
        sd = torch.zeros(len(active), s1 - s0, device=dev)
        if len(ray):
            sd[ray, b - s0] = density(x).float() * deltas[b]
        occ = torch.zeros_like(sd, dtype=torch.bool)
        occ[ray, b - s0] = True
        cum = logT[:, None] - torch.cumsum(sd, dim=1)
        T_before = torch.exp(torch.cat([logT[:, None], cum[:, :-1]], dim=1))
        alive = T_before > termination_T
        w[active, s0:s1] = torch.where(alive, T_before * (1 - torch.exp(-sd)), torch.zeros_like(sd))
        mask[active, s0:s1] = alive & occ
        logT = cum[:, -1]
        keep = logT > math.log(termination_T)
        active, logT = active[keep], logT[keep]
    return w, mask


def resample(edges: torch.Tensor, w: torch.Tensor, mask: torch.Tensor, k: int, gen: torch.Generator | None,
             floor: float = 0.01) -> tuple[torch.Tensor, torch.Tensor]:
    """``k`` intervals (t_start, t_end) (R,k) drawn from pdf ∝ w + floor·mask/Σmask (uniform if all zero)."""
    R, S = w.shape
    dev = w.device
    m = mask.float()
    pdf = w + floor * m / m.sum(1, keepdim=True).clamp_min(1.0) * w.sum(1, keepdim=True).clamp_min(1e-3)
    tot = pdf.sum(1, keepdim=True)
    pdf = torch.where(tot > 1e-8, pdf / tot.clamp_min(1e-12), torch.full_like(pdf, 1.0 / S))
    cdf = torch.cat([torch.zeros(R, 1, device=dev), torch.cumsum(pdf, 1)], 1).clamp_(max=1.0)
    cdf[:, -1] = 1.0
    base = torch.arange(k + 1, device=dev, dtype=torch.float32)
    if gen is not None:
        u = (base[None] + torch.rand(R, k + 1, generator=gen, device=dev)) / (k + 1)
    else:
        u = ((base + 0.5) / (k + 1))[None].expand(R, -1)
    u = u.contiguous()
    idx = torch.searchsorted(cdf, u, right=True).clamp_(1, S) - 1
    c0 = torch.gather(cdf, 1, idx)
    p = torch.gather(pdf, 1, idx).clamp_min(1e-12)
    e0, e1 = edges[idx], edges[idx + 1]
    t = e0 + ((u - c0) / p).clamp(0, 1) * (e1 - e0)
    t = torch.sort(t, dim=1).values
    return t[:, :-1], t[:, 1:]


def block_directions(dirs: torch.Tensor, stride: int) -> torch.Tensor:
    """Unit mean direction of each ``stride×stride`` pixel block of (H,W,3) directions → (Hb,Wb,3) (edge blocks
    average the pixels they have)."""
    d = torch.nn.functional.avg_pool2d(dirs.permute(2, 0, 1)[None], stride, stride, ceil_mode=True)[0]
    return torch.nn.functional.normalize(d.permute(1, 2, 0), dim=-1).contiguous()


def shared_coarse(w: torch.Tensor, mask: torch.Tensor, hb: int, wb: int) -> tuple[torch.Tensor, torch.Tensor]:
    """3×3 max of block coarse weights / OR of masks over the (hb, wb) block grid; (hb·wb, S) each."""
    def pool(t: torch.Tensor) -> torch.Tensor:
        t = t.reshape(hb, wb, -1)
        r = t.clone()
        r[1:] = torch.maximum(r[1:], t[:-1])
        r[:-1] = torch.maximum(r[:-1], t[1:])
        c = r.clone()
        c[:, 1:] = torch.maximum(c[:, 1:], r[:, :-1])
        c[:, :-1] = torch.maximum(c[:, :-1], r[:, 1:])
        return c.reshape(hb * wb, -1)

    return pool(w), pool(mask)


def pixel_blocks(h: int, w: int, stride: int, device) -> torch.Tensor:
    """Flat block index (H·W,) of every pixel for ``stride×stride`` blocks."""
    wb = -(-w // stride)
    i = torch.arange(h, device=device) // stride
    j = torch.arange(w, device=device) // stride
    return (i[:, None] * wb + j[None, :]).reshape(-1)
