"""The numbers of each report section. Each function returns a JSON-able dict; arrays needed only for
plots are returned under keys starting with ``_`` (dropped from report.json)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from nvsaug.dataset import Camera
from nvsaug.geometry import quat_angle_deg, quat_to_matrix
from nvsaug import metrics as M
from nvsaug.qa.config import FlagConfig, QAConfig
from nvsaug.qa.inputs import QADataset, Recon, find_number, find_value, flatten, render


def even_subsample(n: int, k: int) -> np.ndarray:
    """``k`` indices spread evenly over ``range(n)`` (all of them when ``k <= 0`` or ``k >= n``)."""
    if k <= 0 or k >= n:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, k).round().astype(int))


def _progress(it, total: int, desc: str):
    try:
        from tqdm import tqdm

        return tqdm(it, total=total, desc=desc, leave=False, disable=total < 8)
    except ImportError:  # pragma: no cover
        return it


# --------------------------------------------------------------------------------------------
# Coverage
# --------------------------------------------------------------------------------------------


def view_directions(quats: np.ndarray) -> np.ndarray:
    """Optical axes in the world frame: the third column of ``R_wc`` (OpenCV camera z)."""
    return quat_to_matrix(quats)[..., :, 2] if len(quats) else np.zeros((0, 3))


def zbuffer_visibility(T_wc: np.ndarray, camera: Camera, pts: np.ndarray, grid: int, window: float,
                       max_range: float) -> tuple[np.ndarray, float]:
    """Points a camera sees and its standoff distance, from a coarse z-buffer of the point cloud.

    Points are projected with ``K``; the image is cut into ``grid × grid`` cells, each keeping its nearest
    depth ``z_min``. A point is visible when ``0.05 < z ≤ max_range`` and ``z ≤ 1.15·z_min + 0.05`` of its cell.
    Standoff = median ``z_min`` over the cells in the central ``window`` fraction of the image (NaN if none).
    """
    R, t = T_wc[:3, :3], T_wc[:3, 3]
    pc = (pts - t) @ R  # = (R^T (p - t))^T
    z = pc[:, 2]
    ok = (z > 0.05) & (z <= max_range)
    u = np.full(len(z), -1.0)
    v = np.full(len(z), -1.0)
    u[ok] = camera.fx * pc[ok, 0] / z[ok] + camera.cx
    v[ok] = camera.fy * pc[ok, 1] / z[ok] + camera.cy
    W, H = camera.width, camera.height
    ok &= (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
    vis = np.zeros(len(z), bool)
    if not ok.any():
        return vis, float("nan")
    ci = np.clip(((u[ok] + 0.5) / W * grid).astype(int), 0, grid - 1)
    cj = np.clip(((v[ok] + 0.5) / H * grid).astype(int), 0, grid - 1)
    cell = cj * grid + ci
    zmin = np.full(grid * grid, np.inf)
    np.minimum.at(zmin, cell, z[ok])
    vis[np.flatnonzero(ok)] = z[ok] <= 1.15 * zmin[cell] + 0.05
    centres = (np.arange(grid) + 0.5) / grid
    inner = np.abs(centres - 0.5) <= window / 2
    central = zmin.reshape(grid, grid)[np.ix_(inner, inner)]
    central = central[np.isfinite(central)]
    return vis, float(np.median(central)) if central.size else float("nan")


def coverage(dsets: list[QADataset], recon: Recon | None, renderer, conf: QAConfig) -> dict:
    out: dict[str, Any] = {"datasets": {}, "standoff_source": None, "structure": None, "notes": []}
    pts = recon.points if recon is not None else None
    if pts is not None and len(pts) > conf.visibility_max_points:
        pts = pts[even_subsample(len(pts), conf.visibility_max_points)]
    seen = {"camera": None, "nvs": None}
    if pts is not None and len(pts):
        seen = {"camera": np.zeros(len(pts), bool), "nvs": np.zeros(len(pts), bool)}
    for q in dsets:
        P = q.ds.poses
        pos, dirs = P.positions, view_directions(P.quats)
        az = np.degrees(np.arctan2(dirs[:, 1], dirs[:, 0])) if len(P) else np.zeros(0)
        el = np.degrees(np.arcsin(np.clip(dirs[:, 2], -1, 1))) if len(P) else np.zeros(0)
        standoff = np.full(len(P), np.nan)
        src = None
        if seen["camera"] is not None:
            idx = even_subsample(len(P), conf.visibility_max_cameras)
            T = P.matrices()
            for i in _progress(idx, len(idx), f"coverage {q.label}"):
                vis, s = zbuffer_visibility(T[i], q.ds.meta.camera, pts, conf.standoff_grid, conf.standoff_window,
                                            conf.visibility_max_range_m)
                seen[q.kind] |= vis
                standoff[i] = s
            src = "recon points (z-buffer, central window)"
        if not np.isfinite(standoff).any() and q.stat("standoff") is not None:
            standoff = q.stat("standoff").copy()
            src = f"dataset column '{q.stats_source['standoff']}'"
        if not np.isfinite(standoff).any() and renderer is not None:
            idx = even_subsample(len(P), conf.field_check_max_frames)
            cam = _scaled_camera(q.ds.meta.camera, conf.field_check_width)
            T = P.matrices()
            for i in idx:
                r = render(renderer, T[i], cam)
                standoff[i] = _central_depth(r, conf.standoff_window)
            src = "field depth (central window)"
        out["standoff_source"] = out["standoff_source"] or src
        out["datasets"][q.label] = {
            "kind": q.kind, "count": len(P),
            "x": M.summarize(pos[:, 0]), "y": M.summarize(pos[:, 1]),
            "depth": M.summarize(-pos[:, 2]),
            "standoff": M.summarize(standoff), "standoff_source": src,
            "standoff_per_frame": [None if not np.isfinite(v) else round(float(v), 4) for v in standoff],
            "azimuth_deg": M.summarize(az), "elevation_deg": M.summarize(el),
            "_pos": pos, "_dirs": dirs, "_az": az, "_el": el, "_standoff": standoff,
        }
    if seen["camera"] is not None:
        sr, sg = seen["camera"], seen["nvs"]
        n = len(pts)
        has_gen = any(q.kind == "nvs" for q in dsets)
        out["structure"] = {
            "points": int(n),
            "seen_by_camera": float(sr.mean()),
            "seen_by_generated": float(sg.mean()) if has_gen else None,
            "seen_only_by_generated": float((sg & ~sr).mean()) if has_gen else None,
            "seen_only_by_camera": float((sr & ~sg).mean()) if has_gen else None,
            "unseen": float((~sr & ~sg).mean()),
            "_pts": pts, "_seen_real": sr, "_seen_gen": sg,
        }
    else:
        out["notes"].append("structure coverage not computed: no recon points (--recon RECON with points3D.ply)")
    if out["standoff_source"] is None:
        out["notes"].append("standoff not computed: needs recon points, a standoff column, or a field")
    return out


def _scaled_camera(cam: Camera, width: int) -> Camera:
    w = int(min(width, cam.width)) if width > 0 else cam.width
    h = max(1, int(round(w * cam.height / cam.width)))
    return cam.scaled(w, h)


def _central_depth(r: dict, window: float) -> float:
    d = r.get("depth")
    if d is None:
        return float("nan")
    H, W = d.shape
    a, b = int(H * (0.5 - window / 2)), int(H * (0.5 + window / 2))
    c, e = int(W * (0.5 - window / 2)), int(W * (0.5 + window / 2))
    dd = d[a:b, c:e]
    acc = r.get("accumulation")
    m = np.isfinite(dd) & (dd > 0)
    if acc is not None:
        m &= acc[a:b, c:e] > 0.5
    return float(np.median(dd[m])) if m.any() else float("nan")


# --------------------------------------------------------------------------------------------
# Registration and alignment
# --------------------------------------------------------------------------------------------


def registration(recon: Recon | None, dsets: list[QADataset], conf: QAConfig) -> dict:
    if recon is None:
        return {"available": False, "note": "not computed: no --recon RECON given"}
    rep, ali = recon.report, recon.alignment
    out: dict[str, Any] = {"available": True, "notes": list(recon.notes), "report": flatten(rep or {}),
                           "alignment": flatten(ali or {})}
    n_in = find_number(rep, r"images?_in$", r"num_images$", r"n_images$", r"images?_total", r"images?_input",
                       r"input_images", r"^images$", r"frames?_in$")
    n_reg = find_number(rep, r"images?_registered$", r"num_reg", r"n_registered", r"registered_images",
                        r"^registered$", r"registered$")
    frac = find_number(rep, r"registered_frac", r"registration_rate", r"reg.*ratio", r"fraction_registered")
    reproj = find_number(rep, r"mean_reproj", r"reprojection_error", r"reproj")
    out["images_in"] = n_in[1] if n_in else None
    out["images_registered"] = n_reg[1] if n_reg else None
    if frac:
        out["registered_fraction"] = frac[1]
    elif n_in and n_reg and n_in[1] > 0:
        out["registered_fraction"] = n_reg[1] / n_in[1]
    else:
        out["registered_fraction"] = None
    out["reprojection_error_px"] = reproj[1] if reproj else None
    for key, pats in {"scale": (r"(^|\.)scale$",), "rmse_m": (r"inlier.*rmse", r"residual.*rmse", r"rmse"),
                      "median_m": (r"inlier.*median", r"residual.*median", r"(^|\.)median"),
                      "max_m": (r"inlier.*max", r"residual.*max", r"(^|\.)max"),
                      "inliers": (r"num_inliers", r"inliers$", r"n_inliers")}.items():
        f = find_number(ali, *pats)
        out[f"alignment_{key}"] = f[1] if f else None
    # per-frame residuals: aligned SfM poses (RECON/dataset) vs the source (USBL-based) dataset poses
    res: dict[str, Any] = {"available": False}
    if recon.dataset is not None:
        rp = recon.dataset.poses
        cams = [q for q in dsets if q.kind == "camera"] or dsets
        best = max(cams, key=lambda q: len(set(q.names) & set(rp.images)), default=None)
        common = [] if best is None else [n for n in best.names if n in set(rp.images)]
        if best is not None and common:
            si, ri = best.ds.poses.index(), rp.index()
            a = np.array([si[n] for n in common])
            b = np.array([ri[n] for n in common])
            SP, RP = best.ds.poses, rp
            d = np.linalg.norm(SP.positions[a] - RP.positions[b], axis=1)
            ang = quat_angle_deg(SP.quats[a], RP.quats[b])
            t = (SP.t_ns[a] - SP.t_ns.min()) / 1e9
            med = float(np.median(d))
            mad = float(np.median(np.abs(d - med)))
            thr = max(conf.outlier_min_m, med + 3 * 1.4826 * mad)
            outl = d > thr
            inl_names = find_value(ali, r"inlier_(names|images)$")
            if inl_names and isinstance(inl_names[1], list) and all(isinstance(x, str) for x in inl_names[1]):
                listed = set(inl_names[1])
                outl |= np.array([n not in listed for n in common])
            out_names = find_value(ali, r"^outliers$", r"outlier_(names|images)$")
            if out_names and isinstance(out_names[1], list) and all(isinstance(x, str) for x in out_names[1]):
                listed = set(out_names[1])
                outl |= np.array([n in listed for n in common])
            unreg = [n for n in best.names if n not in set(rp.images)]
            inl = ~outl
            res = {
                "available": True, "source_dataset": best.label, "frames_compared": len(common),
                "unregistered": unreg, "unregistered_count": len(unreg),
                "position_m": M.summarize(d), "angle_deg": M.summarize(ang),
                "rmse_m": float(np.sqrt(np.mean(d ** 2))),
                "rmse_inliers_m": float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else None,
                "outlier_threshold_m": thr, "outlier_count": int(outl.sum()),
                "outlier_fraction": float(outl.mean()),
                "outliers": [{"image": common[i], "residual_m": float(d[i]), "angle_deg": float(ang[i])}
                             for i in np.flatnonzero(outl)],
                "frames": [{"image": n, "t_s": float(ti), "residual_m": float(di), "angle_deg": float(ai)}
                           for n, ti, di, ai in zip(common, t, d, ang)],
                "_t": t, "_d": d, "_ang": ang, "_out": outl,
            }
            if out["registered_fraction"] is None and len(best.names):
                out["registered_fraction"] = len(common) / len(best.names)
                out["notes"].append("registered fraction = frames in RECON/dataset / frames in the source dataset")
        else:
            res["note"] = "no image names shared between RECON/dataset and the given datasets"
    else:
        res["note"] = "not computed: RECON/dataset not found"
    out["residuals"] = res
    return out


# --------------------------------------------------------------------------------------------
# Fidelity
# --------------------------------------------------------------------------------------------


def heldout_frames(q: QADataset) -> tuple[list[str], str]:
    for which in ("test", "val"):
        p = q.ds.root / "splits" / f"{which}.txt"
        if p.is_file():
            names = q.ds.split(which)
            if names:
                return names, f"splits/{which}.txt"
    return list(q.names), "all frames (no splits/test.txt or val.txt: may include training frames)"


def _undistort(img: np.ndarray, cam: Camera) -> np.ndarray:
    """The frame as the same camera without distortion (same K) would see it: each output pixel samples the frame
    at :meth:`Camera.normalized_to_pixel` of its normalised coordinates."""
    if not cam.distorted:
        return img
    import cv2

    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    mu, mv = cam.normalized_to_pixel((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy)
    return cv2.remap(img, mu.astype(np.float32), mv.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def fidelity(renderer, dsets: list[QADataset], conf: QAConfig, lpips_fn: Callable | None,
             lpips_note: str) -> dict:
    if renderer is None:
        return {"available": False, "note": "not computed: no --field FIELD given"}
    out: dict[str, Any] = {"available": True, "datasets": {}, "lpips": lpips_note, "frames": []}
    keep: list[dict] = []
    for q in dsets:
        if q.kind != "camera":
            continue
        names, source = heldout_frames(q)
        trained = set(getattr(renderer, "image_names", None) or [])
        if trained:
            held = [n for n in names if n not in trained]
            if held:
                if len(held) < len(names):
                    source += f", minus {len(names) - len(held)} field training image(s)"
                names = held
            else:
                source += " (all are field training images: optimistic)"
        idx = q.ds.poses.index()
        pick = [names[i] for i in even_subsample(len(names), conf.fidelity_max_frames)]
        cam = _scaled_camera(q.ds.meta.camera, conf.fidelity_width)
        T = q.ds.poses.matrices()
        rows = []
        for name in _progress(pick, len(pick), f"fidelity {q.label}"):
            real = _undistort(q.ds.load_image(name), q.ds.meta.camera)
            real = M.to_float(M.resize(real, cam.width, cam.height))
            r = render(renderer, T[idx[name]], cam)
            rgb = r["rgb"]
            row = {
                "dataset": q.label, "image": name,
                "psnr_db": M.psnr(real, rgb, conf.psnr_cap_db), "ssim": M.ssim(real, rgb),
                "lpips": float(lpips_fn(real, rgb)) if lpips_fn is not None else None,
                "brightness_gap": float((rgb @ M.LUMA).mean() - (real @ M.LUMA).mean()),
                "accumulation": float(r["accumulation"].mean()) if r["accumulation"] is not None else None,
                "floater_fraction": floater_fraction(r, conf),
            }
            rows.append(row)
            keep.append({"row": row, "real": M.to_uint8(real), "rgb": M.to_uint8(rgb)})
        out["datasets"][q.label] = {
            "frames_source": source, "frames": len(rows), "render_size": [cam.width, cam.height],
            "psnr_db": M.summarize(r_["psnr_db"] for r_ in rows), "ssim": M.summarize(r_["ssim"] for r_ in rows),
            "lpips": M.summarize(r_["lpips"] for r_ in rows) if lpips_fn is not None else None,
            "brightness_gap": M.summarize(r_["brightness_gap"] for r_ in rows),
        }
        out["frames"].extend(rows)
    if not out["frames"]:
        return {"available": False, "note": "not computed: no camera dataset to compare renders with"}
    allr = out["frames"]
    out["psnr_db"] = M.summarize(r_["psnr_db"] for r_ in allr)
    out["ssim"] = M.summarize(r_["ssim"] for r_ in allr)
    out["lpips_summary"] = M.summarize(r_["lpips"] for r_ in allr) if lpips_fn is not None else None
    order = np.argsort([r_["psnr_db"] for r_ in allr], kind="stable")
    pick = {"best": int(order[-1]), "median": int(order[len(order) // 2]), "worst": int(order[0])}
    out["examples"] = {k: {"image": allr[i]["image"], "dataset": allr[i]["dataset"], "psnr_db": allr[i]["psnr_db"],
                           "ssim": allr[i]["ssim"]} for k, i in pick.items()}
    out["_keep"] = {k: keep[i] for k, i in pick.items()}
    return out


def floater_fraction(r: dict, conf: QAConfig) -> float | None:
    """Share of confident pixels (accumulation > 0.5) nearer than ``floater_depth_ratio ×`` median depth."""
    d, acc = r.get("depth"), r.get("accumulation")
    if d is None:
        return None
    m = np.isfinite(d) & (d > 0)
    if acc is not None:
        m &= acc > 0.5
    if m.sum() < 10:
        return None
    med = float(np.median(d[m]))
    return float(np.mean(d[m] < conf.flags.floater_depth_ratio * med))


# --------------------------------------------------------------------------------------------
# Image statistics (+ perceptual hashes for duplicates)
# --------------------------------------------------------------------------------------------

STAT_KEYS = ("brightness", "contrast", "cast_a", "cast_b", "cast", "sharpness", "clipped")


def depth_map_floaters(path: Path, conf: QAConfig) -> float:
    """Floater share from a render-views depth map (uint16 mm, 0 = no depth): valid pixels nearer than
    ``floater_depth_ratio ×`` the median depth. NaN when the map is missing or has < 10 valid pixels."""
    import cv2

    from nvsaug.files import ImageError, decode_image

    if not path.is_file():
        return float("nan")
    try:
        d = decode_image(path, cv2.IMREAD_UNCHANGED)
    except ImageError:  # unreadable depth map: no floater measure (counted as NaN)
        return float("nan")
    d = d.astype(np.float32).reshape(d.shape[0], d.shape[1], -1)[..., 0]
    v = d[d > 0]
    if v.size < 10:
        return float("nan")
    return float(np.mean(v < conf.flags.floater_depth_ratio * np.median(v)))


def stats_size(sizes: list[tuple[int, int]], width: int) -> tuple[int, int]:
    """Common size ``(W, H)`` for the image statistics: the first dataset's aspect at ``width``, shrunk so that
    no dataset's images (``sizes``: their ``(w, h)``) are upsampled on either axis.

    Upsampling blurs: a 224² D4 resized to 256×192 beside 320×240 frames measured a sharpness ratio of 0.29, and
    0.50 at 224×168, where both are only downsampled."""
    w0, h0 = sizes[0]
    W, H = float(width), width * h0 / w0
    k = min([1.0] + [min(w / W, h / H) for w, h in sizes])
    return max(8, int(W * k)), max(8, int(H * k))


def image_statistics(dsets: list[QADataset], conf: QAConfig, n_gallery: int = 6) -> dict:
    W, H = stats_size([(q.ds.meta.camera.width, q.ds.meta.camera.height) for q in dsets], conf.stats_width)
    out: dict[str, Any] = {"size": [W, H], "datasets": {}}
    for q in dsets:
        idx = even_subsample(len(q.names), conf.max_images_per_dataset)
        per = {k: np.full(len(q.names), np.nan) for k in STAT_KEYS}
        hashes: dict[int, int] = {}
        thumbs: dict[int, np.ndarray] = {}
        gal_idx = set(even_subsample(len(idx), n_gallery).tolist())
        gallery = []
        depth_dir = q.ds.root / "depth"
        has_depth = q.kind == "nvs" and depth_dir.is_dir()
        if has_depth:
            per["floater_map"] = np.full(len(q.names), np.nan)
        for j, i in enumerate(_progress(idx, len(idx), f"image stats {q.label}")):
            img = M.resize(q.ds.load_image(q.names[i]), W, H)
            s = M.image_stats(img)
            for k in STAT_KEYS:
                per[k][i] = s[k]
            if has_depth:
                per["floater_map"][i] = depth_map_floaters(depth_dir / (Path(q.names[i]).stem + ".png"), conf)
            hashes[int(i)] = M.phash(img)
            thumbs[int(i)] = M.thumbnail(img)
            if j in gal_idx:
                gallery.append((q.names[i], img))
        out["datasets"][q.label] = {
            "kind": q.kind, "images": int(len(idx)), "of": len(q.names),
            **{k: M.summarize(per[k]) for k in STAT_KEYS},
            "floater_map": M.summarize(per["floater_map"]) if "floater_map" in per else None,
            "_per": per, "_hashes": hashes, "_thumbs": thumbs, "_gallery": gallery,
        }
    real = [v for v in out["datasets"].values() if v["kind"] == "camera"]
    gen = [v for v in out["datasets"].values() if v["kind"] == "nvs"]
    if real and gen:
        def pooled(group, k):
            return np.concatenate([g["_per"][k][np.isfinite(g["_per"][k])] for g in group])
        cmp = {}
        for k in STAT_KEYS:
            r_, g_ = pooled(real, k), pooled(gen, k)
            cmp[k] = {"real_mean": float(r_.mean()), "generated_mean": float(g_.mean()),
                      "gap": float(g_.mean() - r_.mean()),
                      "real_median": float(np.median(r_)), "generated_median": float(np.median(g_))}
        ra, rb = cmp["cast_a"]["real_mean"], cmp["cast_b"]["real_mean"]
        ga, gb = cmp["cast_a"]["generated_mean"], cmp["cast_b"]["generated_mean"]
        cmp["cast_gap_lab"] = float(math.hypot(ga - ra, gb - rb))
        rc = cmp["contrast"]["real_mean"]
        cmp["contrast_ratio"] = float(cmp["contrast"]["generated_mean"] / rc) if rc > 0 else None
        rs = cmp["sharpness"]["real_median"]
        cmp["sharpness_ratio"] = float(cmp["sharpness"]["generated_median"] / rs) if rs > 0 else None
        out["real_vs_generated"] = cmp
    else:
        out["real_vs_generated"] = None
    return out


# --------------------------------------------------------------------------------------------
# Flags
# --------------------------------------------------------------------------------------------


def flags(dsets: list[QADataset], stats: dict, fid: dict, renderer, conf: QAConfig) -> dict:
    fc = conf.flags
    items: list[dict] = []
    add = _flag_adder(items)
    field_checked: dict[str, int] = {}
    unconfirmed: dict[str, int] = {}     # per dataset: min_trust ≤ trust < unconfirmed_trust (counted, not flagged)
    for q in dsets:
        st = stats["datasets"][q.label]
        per = st["_per"]
        if q.kind == "nvs":
            n_unconfirmed = _generated_column_flags(q, per, fc, add)
            if n_unconfirmed is not None:
                unconfirmed[q.label] = n_unconfirmed
            if renderer is not None and q.stat("accumulation") is None and q.stat("confidence") is None:
                field_checked[q.label] = _field_rerender_flags(q, renderer, conf, add)
        _image_flags(q, per, fc, add)
        _duplicate_flags(q, st, fc, add)
    if fid.get("available"):
        _fidelity_frame_flags(fid, fc, add)
    items = _merge_flags(items)
    per_ds = {}
    for q in dsets:
        mine = [f for f in items if f["dataset"] == q.label]
        flagged = {f["image"] for f in mine}
        per_ds[q.label] = {"kind": q.kind, "images": len(q.names), "flagged_images": len(flagged),
                           "flagged_fraction": len(flagged) / max(1, len(q.names)),
                           "by_flag": {k: sum(1 for f in mine if f["flag"] == k)
                                       for k in sorted({f["flag"] for f in mine})},
                           "unconfirmed_images": unconfirmed.get(q.label),
                           "stats_columns": dict(q.stats_source)}
    return {"items": items, "count": len(items), "datasets": per_ds, "field_checked": field_checked}


def _flag_adder(items: list[dict]) -> Callable:
    """``add(ds, image, kind, reason, value=None, threshold=None)``: append one flag record to ``items``."""

    def add(ds, image, kind, reason, value=None, threshold=None):
        items.append({"dataset": ds, "image": image, "flag": kind, "reason": reason,
                      "value": None if value is None else float(value),
                      "threshold": None if threshold is None else float(threshold)})

    return add


def _generated_column_flags(q: QADataset, per: dict, fc: FlagConfig, add: Callable) -> int | None:
    """Flag a generated set from its per-image columns (trust, confidence, accumulation, generator marks, depth
    spread, floaters); return how many images are unconfirmed but not flagged (None without a trust column)."""
    names = q.names
    n_unconfirmed = None
    trust = q.stat("trust")
    if trust is not None:
        for i in np.flatnonzero(trust < fc.min_trust):
            add(q.label, names[i], "low_trust",
                f"trust {trust[i]:.3f} < {fc.min_trust} ({q.stats_source['trust']}): likely below 20 dB; "
                "most of the rendered surface was not seen by ≥ 2 training views from as near and a "
                "comparable angle", trust[i], fc.min_trust)
        n_unconfirmed = int(((trust >= fc.min_trust) & (trust < fc.unconfirmed_trust)).sum())
    conf_col = q.stat("confidence") if trust is None or not np.isfinite(trust).any() else None
    if conf_col is not None:
        for i in np.flatnonzero(conf_col < fc.min_confidence):
            add(q.label, names[i], "low_confidence",
                f"confidence {conf_col[i]:.3f} < {fc.min_confidence} ({q.stats_source['confidence']})",
                conf_col[i], fc.min_confidence)
    # the generator's own low-confidence marks (render-views --low-confidence flag: its --min-trust cut) only
    # where there is no trust column: with one, the two trust tiers above decide
    marks = trust is None or not np.isfinite(trust).any()
    if marks:
        for n in sorted(q.low_confidence_listed & set(names)):  # low_confidence.txt / flagged.txt
            add(q.label, n, "low_confidence", "listed by the generator (low_confidence.txt/flagged.txt)")
    acc = q.stat("accumulation")
    if acc is not None:
        for i in np.flatnonzero(acc < fc.min_accumulation):
            add(q.label, names[i], "near_empty",
                f"mean accumulation {acc[i]:.3f} < {fc.min_accumulation}", acc[i], fc.min_accumulation)
    lowc = q.stat("low_confidence")
    if lowc is not None and marks:
        for i in np.flatnonzero(lowc >= 0.5):
            add(q.label, names[i], "low_confidence",
                f"marked low-confidence by the generator (column '{q.stats_source['low_confidence']}')")
    _floater_column_flags(q, per, fc, add)
    return n_unconfirmed


def _floater_column_flags(q: QADataset, per: dict, fc: FlagConfig, add: Callable) -> None:
    """Flag floaters in a generated set: relative depth spread, the depth-map test and the generator's floater share."""
    names = q.names
    rel = q.stat("depth_spread")
    rel_src = q.stats_source.get("depth_spread")
    if rel is None and q.stat("depth_std") is not None:
        ref = q.stat("depth") if q.stat("depth") is not None else q.stat("standoff")
        if ref is not None:
            rel = q.stat("depth_std") / np.where(ref > 0, ref, np.nan)
            rel_src = f"{q.stats_source['depth_std']} / depth"
    if rel is not None:
        for i in np.flatnonzero(rel > fc.max_depth_spread):
            add(q.label, names[i], "floaters", f"relative depth spread {rel[i]:.2f} > "
                f"{fc.max_depth_spread} ({rel_src})", rel[i], fc.max_depth_spread)
    fmap = per.get("floater_map")
    flo = q.stat("floater")
    if fmap is not None:
        # the depth-only test flags real near structure too (a pillar before the seabed); where the
        # generator wrote a per-image floater share (render-views: near AND unsupported by the training
        # views, nvsaug.render.trust) that column decides instead
        depth_only = np.ones(len(fmap), bool) if flo is None else ~np.isfinite(flo)
        for i in np.flatnonzero((fmap > fc.floater_near_fraction) & depth_only):
            add(q.label, names[i], "floaters", f"depth map: {fmap[i]:.1%} of pixels nearer than "
                f"{fc.floater_depth_ratio}× the median depth", fmap[i], fc.floater_near_fraction)
    if flo is not None:
        for i in np.flatnonzero(flo > fc.max_floater_share):
            add(q.label, names[i], "floaters",
                f"floater share {flo[i]:.3f} > {fc.max_floater_share} (column {q.stats_source['floater']}: "
                "near pixels that no training view saw as a surface)",
                flo[i], fc.max_floater_share)


def _field_rerender_flags(q: QADataset, renderer, conf: QAConfig, add: Callable) -> int:
    """Re-render a generated set without per-image columns through the field and flag near-empty and floater views;
    return how many frames were checked."""
    fc = conf.flags
    names = q.names
    idx = even_subsample(len(names), conf.field_check_max_frames)
    cam = _scaled_camera(q.ds.meta.camera, conf.field_check_width)
    T = q.ds.poses.matrices()
    for i in idx:
        r = render(renderer, T[i], cam)
        if r["accumulation"] is not None and r["accumulation"].mean() < fc.min_accumulation:
            add(q.label, names[i], "near_empty", f"field re-render: mean accumulation "
                f"{r['accumulation'].mean():.3f} < {fc.min_accumulation}",
                r["accumulation"].mean(), fc.min_accumulation)
        ff = floater_fraction(r, conf)
        if ff is not None and ff > fc.floater_near_fraction:
            add(q.label, names[i], "floaters", f"field re-render: {ff:.1%} of pixels nearer than "
                f"{fc.floater_depth_ratio}× median depth", ff, fc.floater_near_fraction)
    return len(idx)


def _image_flags(q: QADataset, per: dict, fc: FlagConfig, add: Callable) -> None:
    """Flag flat images (any set) and blurred ones (camera sets: sharpness against the dataset median)."""
    names = q.names
    flat = per["contrast"] < fc.min_contrast
    for i in np.flatnonzero(flat):
        add(q.label, names[i], "near_empty", f"flat image: luma std {per['contrast'][i]:.4f} < {fc.min_contrast}",
            per["contrast"][i], fc.min_contrast)
    if q.kind == "camera":
        sh = per["sharpness"]
        med = np.nanmedian(sh) if np.isfinite(sh).any() else np.nan
        if np.isfinite(med) and med > 0:
            thr = fc.blur_ratio * med
            for i in np.flatnonzero(sh < thr):
                if flat[i]:
                    continue
                add(q.label, names[i], "blurred",
                    f"sharpness {sh[i]:.1f} < {fc.blur_ratio}× dataset median {med:.1f}", sh[i], thr)


def _duplicate_flags(q: QADataset, st: dict, fc: FlagConfig, add: Callable) -> None:
    """Flag near-duplicates: close perceptual hashes and a small mean thumbnail difference (first of a pair kept)."""
    names = q.names
    hk = sorted(st["_hashes"])
    pairs = M.near_duplicates([st["_hashes"][k] for k in hk], fc.duplicate_max_hamming)
    dup_of: dict[int, tuple[int, int]] = {}
    th = st["_thumbs"]
    for a, b, d in pairs:
        ia, ib = hk[a], hk[b]
        mad = float(np.abs(th[ia].astype(np.float32) - th[ib]).mean())
        if ib not in dup_of and mad <= fc.duplicate_max_mad:
            dup_of[ib] = (ia, d, mad)
    for ib, (ia, d, mad) in sorted(dup_of.items()):
        add(q.label, names[ib], "duplicate", f"near-duplicate of {names[ia]} (pHash distance {d} ≤ "
            f"{fc.duplicate_max_hamming}, mean |Δ| {mad:.2f} ≤ {fc.duplicate_max_mad} grey levels)", mad,
            fc.duplicate_max_mad)


def _fidelity_frame_flags(fid: dict, fc: FlagConfig, add: Callable) -> None:
    """Flag the field's renders at the real frames (fidelity section) that are near-empty or hold floaters."""
    for r in fid["frames"]:
        lab = f"field@{r['dataset']}"
        if r["accumulation"] is not None and r["accumulation"] < fc.min_accumulation:
            add(lab, r["image"], "near_empty", f"render at this real frame: mean accumulation "
                f"{r['accumulation']:.3f} < {fc.min_accumulation}", r["accumulation"], fc.min_accumulation)
        if r["floater_fraction"] is not None and r["floater_fraction"] > fc.floater_near_fraction:
            add(lab, r["image"], "floaters", f"render at this real frame: {r['floater_fraction']:.1%} of pixels "
                f"nearer than {fc.floater_depth_ratio}× median depth", r["floater_fraction"],
                fc.floater_near_fraction)


def _merge_flags(items: list[dict]) -> list[dict]:
    """One record per (dataset, image, flag), reasons joined with "; ", in first-seen order."""
    merged: dict[tuple, dict] = {}
    for f in items:
        key = (f["dataset"], f["image"], f["flag"])
        if key in merged:
            merged[key]["reason"] += "; " + f["reason"]
        else:
            merged[key] = f
    return list(merged.values())


# --------------------------------------------------------------------------------------------
# Verdict
# --------------------------------------------------------------------------------------------


def verdict(cov: dict, reg: dict, fid: dict, stats: dict, fl: dict, conf: QAConfig) -> dict:
    th = conf.thresholds
    checks: list[dict] = []

    def check(section, name, value, op, threshold, severity, unit="", skip_note=None):
        if value is None:
            checks.append({"section": section, "check": name, "value": None, "op": op, "threshold": threshold,
                           "unit": unit, "status": "not computed", "severity": severity,
                           "note": skip_note or "input not given"})
            return
        ok = value >= threshold if op == ">=" else value <= threshold
        checks.append({"section": section, "check": name, "value": float(value), "op": op, "threshold": threshold,
                       "unit": unit, "status": "pass" if ok else severity, "severity": severity, "note": ""})

    recon_note = "no --recon" if not reg.get("available") else "not in RECON"
    check("registration", "registered fraction", reg.get("registered_fraction"), ">=",
          th.min_registered_fraction, "fail", "", recon_note)
    check("registration", "reprojection error", reg.get("reprojection_error_px"), "<=",
          th.max_reprojection_error_px, "warn", "px", recon_note)
    res = reg.get("residuals", {}) if reg.get("available") else {}
    rmse = reg.get("alignment_rmse_m")
    if rmse is None and res.get("available"):
        rmse = res.get("rmse_inliers_m")
    check("registration", "USBL-to-SfM residual RMSE", rmse, "<=", th.max_alignment_rmse_m, "fail", "m", recon_note)
    check("registration", "residual outlier fraction", res.get("outlier_fraction") if res.get("available") else None,
          "<=", th.max_outlier_fraction, "warn", "", recon_note)
    fnote = "no --field" if not fid.get("available") else ""
    check("fidelity", "median PSNR", (fid.get("psnr_db") or {}).get("median"), ">=", th.min_median_psnr_db,
          "fail", "dB", fnote)
    check("fidelity", "median SSIM", (fid.get("ssim") or {}).get("median"), ">=", th.min_median_ssim, "warn", "",
          fnote)
    lp = (fid.get("lpips_summary") or {}).get("median") if fid.get("available") else None
    check("fidelity", "median LPIPS", lp, "<=", th.max_median_lpips, "warn", "",
          fid.get("lpips", fnote) if fid.get("available") else fnote)
    cmp = stats.get("real_vs_generated")
    snote = "needs a camera and a generated dataset"
    check("image statistics", "|brightness gap| generated − real",
          abs(cmp["brightness"]["gap"]) if cmp else None, "<=", th.max_brightness_gap, "warn", "", snote)
    check("image statistics", "|contrast ratio − 1|",
          abs(cmp["contrast_ratio"] - 1) if cmp and cmp["contrast_ratio"] is not None else None, "<=",
          th.max_contrast_ratio_gap, "warn", "", snote)
    check("image statistics", "sharpness ratio generated / real",
          cmp["sharpness_ratio"] if cmp else None, ">=", th.min_sharpness_ratio, "warn", "", snote)
    check("image statistics", "colour cast gap (Lab a*b*)", cmp["cast_gap_lab"] if cmp else None, "<=",
          th.max_cast_gap, "warn", "", snote)
    gen = [v for v in fl["datasets"].values() if v["kind"] == "nvs"]
    cam = [v for v in fl["datasets"].values() if v["kind"] == "camera"]
    gfrac = (sum(v["flagged_images"] for v in gen) / max(1, sum(v["images"] for v in gen))) if gen else None
    check("flags", "flagged fraction of generated images", gfrac, "<=", th.max_flagged_fraction_generated, "fail",
          "", "no generated dataset")
    if cam:
        blurred = sum(v["by_flag"].get("blurred", 0) for v in cam) / max(1, sum(v["images"] for v in cam))
    else:
        blurred = None
    check("flags", "blurred fraction of camera frames", blurred, "<=", th.max_blurred_fraction_camera, "warn", "",
          "no camera dataset")
    statuses = [c["status"] for c in checks]
    computed = [s for s in statuses if s != "not computed"]
    if "fail" in statuses:
        overall, text = "fail", "NOT fit to train on: at least one failing check"
    elif "warn" in statuses:
        overall, text = "warn", "usable with care: look at the warnings and the flagged frames"
    elif computed:
        overall, text = "pass", "fit to train on: every computed check passes"
    else:
        overall, text = "not computed", "nothing to judge"
    n_nc = statuses.count("not computed")
    if n_nc and computed:
        text += f" ({n_nc} check(s) not computed for lack of input)"
    return {"overall": overall, "summary": text, "checks": checks,
            "counts": {s: statuses.count(s) for s in ("pass", "warn", "fail", "not computed")}}
