"""PNG plots of the QA report (matplotlib, Agg backend). Each function writes one file and returns its path."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nvsaug.dataset import write_image
from nvsaug.files import atomic_write_figure

KIND_MARKER = {"camera": "o", "nvs": "^"}
ERROR_SCALE = 0.25  # |Δ| mapped to the top of the error colour map


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, dpi: int) -> Path:
    return atomic_write_figure(fig, path, dpi=dpi, bbox_inches="tight")


def colours(labels: list[str]) -> dict[str, tuple]:
    plt = _plt()
    cmap = plt.get_cmap("tab10")
    return {lab: cmap(i % 10) for i, lab in enumerate(labels)}


def coverage_views(cov: dict, path: Path, dpi: int) -> Path:
    """Top (x–y) and side (x–z, y–z) views of camera centres with their optical axes."""
    plt = _plt()
    ds = cov["datasets"]
    col = colours(list(ds))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    views = [(0, 1, "top view (x east, y north)"), (0, 2, "side view (x east, z up)"),
             (1, 2, "side view (y north, z up)")]
    allpos = np.concatenate([d["_pos"] for d in ds.values()]) if ds else np.zeros((0, 3))
    span = float(np.ptp(allpos, axis=0).max()) if len(allpos) > 1 else 1.0
    L = 0.06 * max(span, 1e-3)
    for ax, (a, b, title) in zip(axes, views):
        for lab, d in ds.items():
            p, v = d["_pos"], d["_dirs"]
            ax.scatter(p[:, a], p[:, b], s=8, color=col[lab], marker=KIND_MARKER.get(d["kind"], "o"),
                       label=f"{lab} ({d['kind']}, {len(p)})", alpha=0.8)
            step = max(1, len(p) // 60)
            ax.quiver(p[::step, a], p[::step, b], v[::step, a] * L, v[::step, b] * L, color=col[lab],
                      angles="xy", scale_units="xy", scale=1, width=0.003, alpha=0.7)
        st = cov.get("structure")
        if st is not None:
            pts = st["_pts"]
            sub = pts[:: max(1, len(pts) // 4000)]
            ax.scatter(sub[:, a], sub[:, b], s=1, color="0.6", alpha=0.3, zorder=0)
        ax.set_title(title)
        ax.set_xlabel("xyz"[a] + " (m)")
        ax.set_ylabel("xyz"[b] + " (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    return _save(fig, path, dpi)


def view_directions(cov: dict, path: Path, dpi: int) -> Path:
    plt = _plt()
    ds = cov["datasets"]
    col = colours(list(ds))
    fig, ax = plt.subplots(figsize=(7, 4))
    for lab, d in ds.items():
        ax.scatter(d["_az"], d["_el"], s=8, color=col[lab], marker=KIND_MARKER.get(d["kind"], "o"), label=lab,
                   alpha=0.7)
    ax.set_xlabel("azimuth of optical axis (deg, from east, counter-clockwise)")
    ax.set_ylabel("elevation (deg, up +)")
    ax.set_xlim(-180, 180)
    ax.set_ylim(-90, 90)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("viewing directions")
    return _save(fig, path, dpi)


def histograms(series: dict[str, tuple[np.ndarray, str]], xlabel: str, title: str, path: Path, dpi: int,
               log: bool = False) -> Path:
    """Overlaid step histograms of ``{label: (values, kind)}``."""
    plt = _plt()
    col = colours(list(series))
    fig, ax = plt.subplots(figsize=(7, 3.6))
    vals = [v[np.isfinite(v)] for v, _ in series.values()]
    allv = np.concatenate(vals) if vals else np.zeros(0)
    if log:
        allv = allv[allv > 0]
    if allv.size:
        lo, hi = float(allv.min()), float(allv.max())
        if hi <= lo:
            hi = lo + 1e-6
        bins = np.geomspace(lo, hi, 30) if log else np.linspace(lo, hi, 30)
        for lab, (v, kind) in series.items():
            v = v[np.isfinite(v)]
            if log:
                v = v[v > 0]
            if v.size:
                ax.hist(v, bins=bins, histtype="step", lw=1.8, color=col[lab], label=f"{lab} ({kind}, n={v.size})",
                        density=True)
        if log:
            ax.set_xscale("log")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no values", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("density")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return _save(fig, path, dpi)


def structure_seen(st: dict, path: Path, dpi: int) -> Path:
    plt = _plt()
    pts, sr, sg = st["_pts"], st["_seen_real"], st["_seen_gen"]
    cats = [("seen by camera frames", sr, "tab:blue"), ("seen only by generated views", sg & ~sr, "tab:red"),
            ("unseen", ~sr & ~sg, "0.75")]
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    for ax, (a, b, title) in zip(axes, [(0, 1, "top view"), (0, 2, "side view (x, z)")]):
        for name, m, c in cats:
            sub = np.flatnonzero(m)[:: max(1, int(m.sum()) // 6000)]
            ax.scatter(pts[sub, a], pts[sub, b], s=2, color=c, label=f"{name} ({m.mean():.1%})", alpha=0.7)
        ax.set_title(f"structure points: {title}")
        ax.set_xlabel("xyz"[a] + " (m)")
        ax.set_ylabel("xyz"[b] + " (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, markerscale=4)
    return _save(fig, path, dpi)


def residuals(res: dict, path: Path, dpi: int) -> Path:
    plt = _plt()
    t, d, ang, out = res["_t"], res["_d"], res["_ang"], res["_out"]
    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    axes[0].plot(t, d, ".-", lw=0.8, ms=3, label="position residual")
    axes[0].scatter(t[out], d[out], color="red", zorder=3, label=f"outliers ({int(out.sum())})")
    axes[0].axhline(res["outlier_threshold_m"], color="red", ls="--", lw=0.8,
                    label=f"outlier threshold {res['outlier_threshold_m']:.2f} m")
    axes[0].set_ylabel("‖p_SfM − p_USBL‖ (m)")
    axes[0].legend(fontsize=8)
    axes[1].plot(t, ang, ".-", lw=0.8, ms=3, color="tab:green")
    axes[1].scatter(t[out], ang[out], color="red", zorder=3)
    axes[1].set_ylabel("angle (deg)")
    axes[1].set_xlabel("time since first frame (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title(f"USBL-to-SfM residuals per frame ({res['source_dataset']})")
    return _save(fig, path, dpi)


def fidelity_plot(fid: dict, path: Path, dpi: int) -> Path:
    plt = _plt()
    rows = fid["frames"]
    has_lp = any(r["lpips"] is not None for r in rows)
    n = 3 if has_lp else 2
    fig, axes = plt.subplots(2, n, figsize=(4.5 * n, 6))
    for k, (key, lab) in enumerate([("psnr_db", "PSNR (dB)"), ("ssim", "SSIM"), ("lpips", "LPIPS")][:n]):
        v = np.array([r[key] for r in rows], dtype=float)
        axes[0, k].plot(np.arange(len(v)), v, "o-", ms=3, lw=0.8)
        axes[0, k].set_title(f"{lab} per held-out frame")
        axes[0, k].set_xlabel("frame (evaluation order)")
        axes[1, k].hist(v[np.isfinite(v)], bins=15, color="tab:purple", alpha=0.8)
        axes[1, k].axvline(np.nanmedian(v), color="k", ls="--", lw=1, label=f"median {np.nanmedian(v):.3g}")
        axes[1, k].set_xlabel(lab)
        axes[1, k].legend(fontsize=8)
        for ax in axes[:, k]:
            ax.grid(alpha=0.3)
    return _save(fig, path, dpi)


def image_stats_plot(stats: dict, path: Path, dpi: int) -> Path:
    plt = _plt()
    ds = stats["datasets"]
    col = colours(list(ds))
    fig, axes = plt.subplots(1, 4, figsize=(18, 3.8))
    for k, (key, lab, log) in enumerate([("brightness", "brightness (mean luma)", False),
                                         ("contrast", "contrast (std luma)", False),
                                         ("sharpness", "sharpness (var. of Laplacian)", True)]):
        ax = axes[k]
        vals = [d["_per"][key][np.isfinite(d["_per"][key])] for d in ds.values()]
        allv = np.concatenate(vals) if vals else np.zeros(0)
        if log:
            allv = allv[allv > 0]
        if allv.size:
            lo, hi = float(allv.min()), float(allv.max())
            hi = hi if hi > lo else lo + 1e-6
            bins = np.geomspace(lo, hi, 25) if log else np.linspace(lo, hi, 25)
            for lab_, d in ds.items():
                v = d["_per"][key]
                v = v[np.isfinite(v) & ((v > 0) if log else True)]
                ax.hist(v, bins=bins, histtype="step", lw=1.8, color=col[lab_], density=True,
                        label=f"{lab_} ({d['kind']})")
            if log:
                import matplotlib.ticker as mt

                ax.set_xscale("log")
                ax.xaxis.set_minor_formatter(mt.NullFormatter())
        ax.set_xlabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    ax = axes[3]
    for lab_, d in ds.items():
        ax.scatter(d["_per"]["cast_a"], d["_per"]["cast_b"], s=6, color=col[lab_], alpha=0.6, label=lab_)
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlabel("colour cast a* (green − / red +)")
    ax.set_ylabel("b* (blue − / yellow +)")
    ax.grid(alpha=0.3)
    return _save(fig, path, dpi)


def triptych(real: np.ndarray, rgb: np.ndarray, path: Path, width: int) -> Path:
    """real | rendered | error (mean |Δ| over channels, 'inferno' colour map, 0 → ERROR_SCALE) side by side."""
    import cv2
    import matplotlib

    from nvsaug import metrics as M

    h, w = real.shape[:2]
    tw = max(16, int(width))
    th = max(8, int(round(tw * h / w)))
    err = M.error_map(real, rgb)
    cmap = matplotlib.colormaps["inferno"]
    err_rgb = (cmap(np.clip(err / ERROR_SCALE, 0, 1))[..., :3] * 255).astype(np.uint8)
    tiles = [cv2.resize(M.to_uint8(x), (tw, th), interpolation=cv2.INTER_AREA) for x in (real, rgb, err_rgb)]
    gap = np.full((th, 4, 3), 255, np.uint8)
    img = np.concatenate([tiles[0], gap, tiles[1], gap, tiles[2]], axis=1)
    return write_image(path, img)


def gallery(images: list[tuple[str, np.ndarray]], path: Path, width: int) -> Path:
    import cv2

    tiles = []
    for _, img in images:
        h, w = img.shape[:2]
        th = max(8, int(round(width * h / w)))
        tiles.append(cv2.resize(img, (width, th), interpolation=cv2.INTER_AREA))
    H = max(t.shape[0] for t in tiles)
    row = []
    for t in tiles:
        pad = np.full((H, t.shape[1] + 4, 3), 255, np.uint8)
        pad[: t.shape[0], : t.shape[1]] = t
        row.append(pad)
    return write_image(path, np.concatenate(row, axis=1))



def mask_overlay(img: np.ndarray, keep: np.ndarray, path: Path, width: int) -> Path:
    """A frame with its static-overlay mask (``keep`` False) tinted red, beside the mask itself (white = used)."""
    import cv2

    h, w = img.shape[:2]
    tw = max(16, int(width))
    th = max(8, int(round(tw * h / w)))
    tint = img.copy()
    tint[~keep] = (0.35 * tint[~keep] + 0.65 * np.array([255, 0, 0])).astype(np.uint8)
    m = np.repeat(np.where(keep, 255, 0).astype(np.uint8)[..., None], 3, -1)
    tiles = [cv2.resize(x, (tw, th), interpolation=cv2.INTER_AREA) for x in (tint, m)]
    gap = np.full((th, 4, 3), 128, np.uint8)
    return write_image(path, np.concatenate([tiles[0], gap, tiles[1]], axis=1))
