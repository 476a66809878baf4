"""Benchmark of the field (``nvsaug.render``): encoding + MLP throughput and novel-view quality.

Cases
    throughput   samples/s of the hash-grid encoding + density/colour MLPs (``Field.forward``), forward only
                 (rendering, no gradient) and forward + backward + Adam step (training), fused C++/OpenMP kernel
                 vs the pure-torch fallback, per preset. Wall time and process CPU time are both measured: on a
                 shared machine ``samples per CPU-second × threads`` estimates the rate on idle cores.
    basin        synthetic 20 s clear basin run (320x240, seed 0; ``nvsaug.synth``) → ``nvsaug.ingest`` (5 Hz,
                 100 frames) → ``nvsaug.recon`` (sequential matching) → ``train_field`` on RECON for
                 ``--minutes`` of training time (a snapshot at half time). Held-out frames (every 8th) are
                 rendered at their RECON poses and compared with noise-free true renders at their true poses
                 (``nvsaug.synth.render_true_views``) at ``--eval-width`` (PSNR, SSIM from skimage); the
                 similarity fitted to all camera centres is reported with its residual.
    fox          the real instant-ngp fox (50 of 67 frames present; ``nvsaug.exports.import_transforms``),
                 trained on its transforms.json poses at 1/``--fox-downscale`` resolution; held-out real views
                 (every 8th) at that resolution. Scene box = the cameras' bounding box (the fox sits inside the
                 camera ring; what lies beyond is contracted).
    seeds        "no lottery": the demo's scene and run length (30 s clear basin, 150 frames) and its field settings
                 (``cpu-fast``, ``--seed-minutes`` of training, default 3 as in ``make demo``, or ``--seed-iters``
                 steps each: the same work per seed on a loaded machine) trained with ``--seeds`` seeds; per
                 seed the held-out PSNR against truth, the median relative depth spread σ_d/d of the held-out
                 renders and the share of them that QA would flag as floaters (σ_d/d above QA's
                 ``max_depth_spread``); reported: the PSNR range over seeds and the foggy seeds.
    moved-*      poses moved out of the mapped volume (``moved_poses``: depth U(−0.75, 0.75) m, standoff
                 U(−0.6, 0.6) m, orientation kept) on a basin (clear), pillar (clear), turbid (basin in sea
                 water) and transients (clear basin with ``synth --transients`` in the mapping frames) run. Each
                 moved pose is kept relative to its source camera in RECON, its offset scaled like the depth
                 of the sparse points that camera sees (``via_source_camera``), and scored against a noise-free
                 true render; every variant in ``--variants`` (``VARIANTS``) is
                 trained on the same RECON. Reported: held-out PSNR, moved mean / median / min / share < 20 dB,
                 fog walls, the trust score's Spearman ρ against PSNR, the precision / recall of
                 ``trust ≥ 0.5`` and the share the QA report flags (``trust < FlagConfig.min_trust`` or a
                 floater share above ``FlagConfig.max_floater_share``), beside the share really < 20 dB;
                 beside them the moved mean / min with the older mapping through the source
                 frame's pose and the similarity fitted to all camera centres (``via_source``, until 2026-12-17),
                 and the SfM deformation that separates the two (the source frames' rotation and depth scale
                 against that similarity). Each moved view's true surface is checked against the training
                 views' true depth maps (``unseen_pixels``): "seen views" are those with at most 5 % of their
                 pixels seen by no training view; their count, mean and worst PSNR separate what the field got wrong
                 from what the run never showed it.
                 ``--field-seeds 0,1,2`` trains each variant with several seeds and adds their spread (min–max).

Usage: ``python benchmarks/field.py [--cases throughput,basin,fox] [--minutes 10] [--threads 2]``;
a smoke run: ``--cases throughput,basin --minutes 0.5 --quick``. Prints a table and writes
``benchmarks/out/field.json``; synthetic runs, RECON and fields are cached under ``benchmarks/out/field_cache``
(fields are retrained on every run unless ``--reuse`` scores finished ones again; ``--fresh`` also redoes
synth/ingest/recon).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent
OUT = ROOT / "out"
CACHE = OUT / "field_cache"
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
FOX = DATA / "fox" / "transforms.json"
CASES = ["throughput", "basin", "fox", "moved-basin", "moved-pillar", "moved-turbid", "moved-transients", "moved-daylight",
         "moved-basin-daylight", "seeds"]


# ----------------------------------------------------------------------------------------------------------
# (a) throughput
# ----------------------------------------------------------------------------------------------------------


def _time_loop(fn, min_reps: int, min_s: float) -> tuple[float, float, int]:
    """(wall s, CPU s) per call, median over at least ``min_reps`` calls / ``min_s`` seconds, after a warm-up."""
    fn()
    walls, cpus = [], []
    t_start = time.perf_counter()
    while len(walls) < min_reps or time.perf_counter() - t_start < min_s:
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
        if len(walls) >= 50:
            break
    return float(np.median(walls)), float(np.median(cpus)), len(walls)


def throughput(presets: list[str], threads: int, quick: bool) -> list[dict]:
    import torch

    from nvsaug.render.config import preset
    from nvsaug.render.field import Field, inference_mode
    from nvsaug.render.trainer import FINEST_RESOLUTION_DEFAULT

    torch.set_num_threads(threads)
    rows = []
    for name in presets:
        for fused in (True, False):
            conf = replace(preset(name), use_fused=fused)
            if conf.max_resolution is None:   # set from the data when training; speed barely depends on it
                conf = replace(conf, max_resolution=FINEST_RESOLUTION_DEFAULT)
            field = Field(conf, n_images=100)
            if fused and not field.grid.fused_active:
                rows.append({"preset": name, "impl": "fused", "status": "kernel unavailable"})
                continue
            # fused: 8192 rays x 32 samples; torch is ~20x slower, so a smaller batch keeps the case short
            n_rays = (2048 if quick else 8192) if fused else (512 if quick else 2048)
            K = 32
            g = torch.Generator().manual_seed(0)
            x = torch.rand(n_rays, K, 3, generator=g) * 2 - 1           # inside the scene box (normalised)
            d = torch.nn.functional.normalize(torch.randn(n_rays, 3, generator=g), dim=-1)
            img = torch.randint(0, 100, (n_rays,), generator=g)
            opt = torch.optim.Adam(field.parameters(), lr=1e-3, eps=1e-15)
            n = n_rays * K

            def encode():
                with torch.no_grad():
                    field.encode(x.reshape(-1, 3))

            def forward():
                with torch.no_grad():
                    field(x, d, field.appearance(img))

            def forward_fp32():
                conf.inference_dtype = "float32"
                try:
                    forward()
                finally:
                    conf.inference_dtype = "auto"

            def train():
                sigma, rgb, _ = field(x, d, field.appearance(img))
                loss = sigma.mean() + ((rgb - 0.5) ** 2).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()

            min_s = 1.0 if quick else 3.0
            with torch.no_grad():
                mode = inference_mode(torch.device("cpu"), "auto")
            for what, fn in (("encoding fwd", encode), (f"encoding+MLP fwd ({mode} MLPs)", forward),
                             ("encoding+MLP fwd (fp32 MLPs)", forward_fp32),
                             ("encoding+MLP fwd+bwd+Adam", train)):
                w, c, reps = _time_loop(fn, 2 if quick else 3, min_s)
                rows.append({"preset": name, "impl": "fused" if fused else "torch", "what": what, "samples": n,
                             "reps": reps, "wall_s": w, "cpu_s": c, "samples_per_s": n / w,
                             "samples_per_cpu_s": n / max(c, 1e-9), "threads": threads,
                             "levels": conf.levels, "log2_table": conf.log2_table_size,
                             "status": "ok"})
                print(f"   {name:12s} {rows[-1]['impl']:5s} {what:26s} {n / w / 1e3:8.0f} k/s wall, "
                      f"{n / max(c, 1e-9) * threads / 1e3:8.0f} k/s per {threads} CPU-s", flush=True)
    return rows


# ----------------------------------------------------------------------------------------------------------
# helpers shared by the quality cases
# ----------------------------------------------------------------------------------------------------------


def _ssim(a: np.ndarray, b: np.ndarray) -> float:
    from skimage.metrics import structural_similarity

    return float(structural_similarity(a, b, channel_axis=2, data_range=1.0))


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    from nvsaug.metrics import psnr

    return psnr(a, b)


def _train_stats(field_dir: Path, rays_per_batch: int) -> dict:
    """Steps, training time, rays/s and samples/s (coarse + fine) from train_log.jsonl."""
    recs = [json.loads(l) for l in (field_dir / "train_log.jsonl").read_text().splitlines() if l.strip()]
    ev = json.loads((field_dir / "eval.json").read_text())
    steps, el = int(ev["step"]), float(ev["elapsed_s"])
    coarse = float(np.mean([r["n_coarse"] for r in recs])) if recs else 0.0
    fine = float(np.mean([r["n_fine"] for r in recs])) if recs else 0.0
    return {"steps": steps, "train_s": el, "it_s": steps / max(el, 1e-9), "rays_per_s": steps * rays_per_batch / max(el, 1e-9),
            "samples_per_s": steps * (coarse + fine) / max(el, 1e-9), "coarse_per_ray": coarse / rays_per_batch,
            "fine_per_ray": fine / rays_per_batch, "trainer_eval": {k: ev.get(k) for k in ("eval_psnr", "eval_ssim", "eval_width")}}


def _train(conf, inputs: Path, out: Path, minutes: float, iters: int | None = None) -> tuple[Path, float]:
    """Train a field for ``minutes`` (a snapshot at half time) or, given ``iters``, for that many steps."""
    from nvsaug.render.api import train_field

    if out.exists():
        shutil.rmtree(out)
    budget = (dict(max_iters=iters, minutes=None, snapshot_minutes=()) if iters
              else dict(minutes=minutes, snapshot_minutes=(minutes / 2,)))
    conf = replace(conf, **budget, checkpoint_every=0, eval_every=0)
    t0 = time.perf_counter()
    train_field(conf, inputs, out, progress=False)
    return out, time.perf_counter() - t0


def _trained_minutes(field_dir: Path) -> float | None:
    """The ``minutes`` budget a finished field was trained with (None: a step-count run)."""
    return json.loads((field_dir / "config.json").read_text())["config"].get("minutes")


def _evaluate(field_dir: Path, ckpt: Path | None, poses: np.ndarray, camera, truth: np.ndarray) -> dict:
    """PSNR/SSIM of renders at ``poses`` (field frame) against ``truth`` (N,H,W,3 float) + render speed."""
    from nvsaug.render.api import load_field

    r = load_field(field_dir, device="cpu", checkpoint=ckpt)
    ps, ss, t_render = [], [], 0.0
    for T, gt in zip(poses, truth):
        t0 = time.perf_counter()
        out = r.render(T, camera)
        t_render += time.perf_counter() - t0
        ps.append(_psnr(out.rgb, gt))
        ss.append(_ssim(out.rgb, gt))
    n_px = len(poses) * camera.width * camera.height
    return {"psnr": float(np.mean(ps)), "ssim": float(np.mean(ss)), "psnr_min": float(np.min(ps)),
            "views": len(ps), "render_rays_per_s": n_px / max(t_render, 1e-9)}


def _umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity ``dst ≈ s R src + t`` (least squares, Umeyama 1991)."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (a**2).sum(1).mean())
    return s, R, md - s * R @ ms


def via_source(T_target: np.ndarray, src: np.ndarray, T_gt: np.ndarray, T_rec: np.ndarray, s: float,
               R: np.ndarray) -> np.ndarray:
    """True-frame poses ``T_target`` as the field sees them, through each one's source frame ``src``:
    ``R_f = R_rec,k R_gt,kᵀ R_target`` and ``p_f = p_rec,k + s R (p_target − p_gt,k)``.

    A pose generated from frame k keeps k's reconstructed orientation (and any small error SfM left in it, which
    the field was trained with), and its offset is carried by the world → RECON similarity (s, R). Mapping every
    pose through one global similarity instead charges the field for SfM's per-frame rotation error (0.4–0.7°
    median on the pillar run, 3–4 px), which no field can remove."""
    from nvsaug.geometry import make_T

    out = []
    for T, k in zip(T_target, src):
        Rf = T_rec[k, :3, :3] @ T_gt[k, :3, :3].T @ T[:3, :3]
        out.append(make_T(Rf, T_rec[k, :3, 3] + s * R @ (T[:3, 3] - T_gt[k, :3, 3])))
    return np.stack(out)


def source_depth_scales(rec_dir: Path, names: list[str], T_rec: np.ndarray, frames: list[int],
                        true_depths: np.ndarray) -> dict[int, float]:
    """Per frame k, the ratio of the RECON's depth to the true depth of the sparse points that k observes.

    The RECON depth is the z of the sparse point in k's reconstructed camera, the true one the z-depth under the
    keypoint in k's true view (``true_depths[i]``, 0 = no hit); the median over k's points after dropping ratios
    more than 3 MADs from it (keypoints on a depth edge). SfM leaves low-frequency modes that the images hardly
    constrain: on the pillar run the true and the reconstructed poses reproject the sparse points equally well
    (0.26 px median) although the frames turn 0.42° median against the truth and the structure is 0.8 % larger
    than the fit to the camera centres says."""
    import pycolmap

    from nvsaug.geometry import invert_T

    model = pycolmap.Reconstruction(str(rec_dir / "sparse"))
    by_name = {im.name: im for im in model.images.values()}
    out = {}
    for k, dep in zip(frames, true_depths):
        T_cw = invert_T(T_rec[k])
        H, W = dep.shape
        ratios = []
        for p in by_name[names[k]].points2D:
            u, v = int(p.xy[0]), int(p.xy[1])          # COLMAP: pixel (u, v) spans [u, u+1)
            if p.has_point3D() and 0 <= u < W and 0 <= v < H and dep[v, u] > 0:
                z_rec = (T_cw[:3, :3] @ model.points3D[p.point3D_id].xyz + T_cw[:3, 3])[2]
                ratios.append(z_rec / dep[v, u])
        r = np.asarray(ratios)
        if len(r) < 10:
            raise RuntimeError(f"frame {names[k]}: {len(r)} sparse points on the true surface, need ≥ 10")
        med = float(np.median(r))
        mad = float(np.median(np.abs(r - med))) + 1e-12
        out[k] = float(np.median(r[np.abs(r - med) <= 3 * 1.4826 * mad]))
    return out


def via_source_camera(T_target: np.ndarray, src: np.ndarray, T_gt: np.ndarray, T_rec: np.ndarray,
                      scales: dict[int, float]) -> np.ndarray:
    """True-frame poses ``T_target`` in RECON, kept relative to their source camera k:
    ``T_f = T_rec,k · [R_rel | s_k p_rel]`` with ``[R_rel | p_rel] = T_gt,k⁻¹ T_target`` and ``s_k`` k's depth
    scale (``source_depth_scales``). The orientation is ``via_source``'s; the offset turns with frame k's own
    orientation and is scaled like the structure k sees, not by the similarity fitted to all camera centres. At zero
    offset it is k's reconstructed pose, the pose the field was trained at. Through ``via_source`` the moved pillar
    views landed 1–3 px off the truth (phase correlation): horizontally for standoff moves, from k's 0.4–0.9° of
    rotation against that fit, and vertically for depth moves, from the 0.8 % of scale."""
    from nvsaug.geometry import invert_T

    out = []
    for T, k in zip(T_target, src):
        rel = invert_T(T_gt[k]) @ T
        rel[:3, 3] *= scales[k]
        out.append(T_rec[k] @ rel)
    return np.stack(out)


def sfm_deformation(T_gt: np.ndarray, T_rec: np.ndarray, scales: dict[int, float], s: float, R: np.ndarray) -> dict:
    """How far the source frames' own rotation and depth scale stray from the similarity fitted to all camera
    centres (s, R)."""
    from nvsaug.geometry import matrix_to_quat, quat_angle_deg

    ks = list(scales)
    ang = quat_angle_deg(matrix_to_quat(T_rec[ks, :3, :3] @ np.swapaxes(T_gt[ks, :3, :3], -1, -2)),
                         matrix_to_quat(R)[None]).tolist()
    ratio = [v / s for v in scales.values()]
    return {"frames": len(scales), "local_rotation_deg_median": float(np.median(ang)), "local_rotation_deg_max": max(ang),
            "local_scale_ratio_median": float(np.median(ratio)), "local_scale_ratio_range": [min(ratio), max(ratio)]}


# ----------------------------------------------------------------------------------------------------------
# (b) synthetic basin
# ----------------------------------------------------------------------------------------------------------


def basin_recon(threads: int, fresh: bool, seconds: float = 20.0) -> tuple[Path, Path, dict]:
    """(RECON folder, synth run folder, timings) of the clear basin run; cached."""
    from nvsaug.ingest import IngestConfig
    from nvsaug.ingest import main as ingest
    from nvsaug.recon import ReconConfig
    from nvsaug.recon import main as recon
    from nvsaug.synth import SynthConfig
    from nvsaug.synth import main as synth

    run_dir, ds_dir, rec_dir = (CACHE / f"basin_clear_{seconds:g}s_{k}" for k in ("run", "ds", "recon"))
    if fresh:
        for p in (run_dir, ds_dir, rec_dir):
            shutil.rmtree(p, ignore_errors=True)
    times = {}
    t0 = time.perf_counter()
    synth(SynthConfig(scene="basin", seconds=seconds, turbidity="clear", seed=0, width=320, height=240, format="ros1"),
          run_dir, progress=False)
    times["synth_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ingest(IngestConfig(), run_dir, ds_dir, quiet=True, overwrite=True)
    times["ingest_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if not ((rec_dir / "points3D.ply").is_file() and (rec_dir / "dataset" / "dataset.json").is_file()):
        shutil.rmtree(rec_dir, ignore_errors=True)
        recon(ReconConfig(matcher="sequential", num_threads=threads), ds_dir, rec_dir)
    times["recon_s"] = time.perf_counter() - t0
    return rec_dir, run_dir, times


def basin_truth_frame(rec_dir: Path, run_dir: Path):
    """(RECON dataset, names in both, T_rec, T_gt, (s, R, t)): the frames the RECON and the true poses share and
    the world → RECON similarity fitted to all their camera centres (removes the USBL alignment error)."""
    from nvsaug.dataset import read_dataset, read_poses_csv

    rec = read_dataset(rec_dir / "dataset")
    gt = read_poses_csv(run_dir / "gt_camera_poses.csv")
    gi = gt.index()
    names = [n for n in rec.poses.images if n in gi]
    T_rec = rec.poses.matrices()[[rec.poses.index()[n] for n in names]]
    T_gt = gt.matrices()[[gi[n] for n in names]]
    return rec, names, T_rec, T_gt, _umeyama(T_gt[:, :3, 3], T_rec[:, :3, 3])


def basin_case(minutes: float, threads: int, fresh: bool, eval_width: int, preset_name: str) -> dict:
    from nvsaug.render.config import preset
    from nvsaug.synth import render_true_views

    rec_dir, run_dir, times = basin_recon(threads, fresh)
    rec, names, T_rec, T_gt, (s, R, t) = basin_truth_frame(rec_dir, run_dir)
    res = np.linalg.norm((s * T_gt[:, :3, 3] @ R.T + t) - T_rec[:, :3, 3], axis=1)
    R_res = np.einsum("nji,njk->nik", R @ T_gt[:, :3, :3], T_rec[:, :3, :3])    # (R R_gt)ᵀ R_rec
    ang = np.degrees(np.arccos(np.clip((np.trace(R_res, axis1=1, axis2=2) - 1) / 2, -1, 1)))

    conf = preset(preset_name, threads=threads)
    field_dir, wall = _train(conf, rec_dir, CACHE / "basin_field", minutes)
    cfg = json.loads((field_dir / "config.json").read_text())
    held = [names.index(n) for n in cfg["eval"] if n in names]
    W = eval_width
    H = int(round(W * rec.meta.camera.height / rec.meta.camera.width))
    cam = rec.meta.camera.scaled(W, H)
    truth = render_true_views("basin", T_gt[held], W, H, "clear").astype(np.float32) / 255.0
    poses = T_rec[held]     # the poses the field was trained in; truth at the true poses (see ``via_source``)
    row = {"case": "basin", "status": "ok", "images": len(rec.poses), "train_images": len(cfg["train"]),
           "heldout": len(held), "eval_size": f"{W}x{H}", "train_size": f"{cfg['train_camera']['width']}x"
           f"{cfg['train_camera']['height']}", "preset": preset_name, "minutes": minutes,
           "sim3_fit": {"scale": s, "pos_residual_median_m": float(np.median(res)),
                        "rot_residual_median_deg": float(np.median(ang))}, **times, "train_wall_s": wall,
           "train": _train_stats(field_dir, conf.rays_per_batch), "fused_kernel": cfg.get("fused_kernel")}
    snap = field_dir / "snapshots" / f"min_{minutes / 2:g}.pt"
    row["at"] = {}
    if snap.is_file():
        row["at"][f"{minutes / 2:g}"] = _evaluate(field_dir, snap, poses, cam, truth)
    row["at"][f"{minutes:g}"] = _evaluate(field_dir, None, poses, cam, truth)
    return row


# ----------------------------------------------------------------------------------------------------------
# (e) seeds: the demo's training, several seeds
# ----------------------------------------------------------------------------------------------------------


def seeds_case(minutes: float, threads: int, fresh: bool, eval_width: int, preset_name: str, seeds: int,
               iters: int | None = None) -> dict:
    """The demo's field trained with ``seeds`` seeds for ``minutes`` each, or for ``iters`` steps each (the same work
    per seed whatever the machine's load: the seed alone varies)."""
    from nvsaug.qa.config import QAConfig
    from nvsaug.render.api import load_field
    from nvsaug.render.config import preset
    from nvsaug.render.trust import image_confidence
    from nvsaug.synth import render_true_views

    rec_dir, run_dir, times = basin_recon(threads, fresh, seconds=30.0)
    rec, names, T_rec, T_gt, _ = basin_truth_frame(rec_dir, run_dir)
    W = eval_width
    H = int(round(W * rec.meta.camera.height / rec.meta.camera.width))
    cam = rec.meta.camera.scaled(W, H)
    max_spread = QAConfig().flags.max_depth_spread
    row = {"case": "seeds", "status": "ok", "images": len(rec.poses), "preset": preset_name,
           "minutes": None if iters else minutes, "iters": iters, "eval_size": f"{W}x{H}",
           "max_depth_spread": max_spread, **times, "seeds": []}
    truth = None
    for seed in range(seeds):
        conf = preset(preset_name, threads=threads, seed=seed)
        field_dir, wall = _train(conf, rec_dir, CACHE / f"seeds_{seed}_field", minutes, iters)
        cfg = json.loads((field_dir / "config.json").read_text())
        held = [names.index(n) for n in cfg["eval"] if n in names]
        if truth is None:     # the held-out split does not depend on the seed (every 8th frame)
            truth = render_true_views("basin", T_gt[held], W, H, "clear").astype(np.float32) / 255.0
        r = load_field(field_dir, device="cpu")
        ps, spread = [], []
        for T, gt in zip(T_rec[held], truth):
            out = r.render(T, cam)
            ps.append(_psnr(out.rgb, gt))
            spread.append(image_confidence(out)["depth_spread"])
        spread = np.asarray(spread, float)
        rec_s = {"seed": seed, "train_wall_s": wall, "steps": _train_stats(field_dir, conf.rays_per_batch)["steps"],
                 "psnr": float(np.mean(ps)), "psnr_min": float(np.min(ps)),
                 "depth_spread_median": float(np.nanmedian(spread)),
                 "foggy_share": float(np.mean(~(spread <= max_spread)))}
        row["seeds"].append(rec_s)
        print(f"   seed {seed}: {json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in rec_s.items()})}",
              flush=True)
    p = [q["psnr"] for q in row["seeds"]]
    row["psnr_range_db"] = float(max(p) - min(p))
    row["foggy_seeds"] = int(sum(q["depth_spread_median"] > max_spread for q in row["seeds"]))
    return row


def seeds_table(r: dict) -> str:
    work = f"{r['iters']} steps" if r.get("iters") else f"{r['minutes']:g} min"
    lines = [f"Seeds (the demo's training: {r['images']} frames, {r['preset']}, {work}; held-out vs "
             f"truth at {r['eval_size']}; foggy = σ_d/d > {r['max_depth_spread']})", "",
             "| seed | steps | held-out PSNR | min | median σ_d/d | foggy renders |", "|---|---|---|---|---|---|"]
    for q in r["seeds"]:
        lines.append(f"| {q['seed']} | {q['steps']} | {q['psnr']:.2f} | {q['psnr_min']:.2f} | "
                     f"{q['depth_spread_median']:.3f} | {q['foggy_share'] * 100:.0f} % |")
    lines.append(f"\nPSNR range over seeds {r['psnr_range_db']:.2f} dB; foggy seeds {r['foggy_seeds']}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------
# (c) fox
# ----------------------------------------------------------------------------------------------------------


def fox_case(minutes: float, threads: int, downscale: int, preset_name: str) -> dict:
    import cv2

    from nvsaug.dataset import read_dataset
    from nvsaug.exports import import_transforms
    from nvsaug.render.config import preset

    if not FOX.is_file():
        return {"case": "fox", "status": "skipped", "error": f"{FOX} not found"}
    ds_dir = CACHE / "fox_ds"
    _, missing = import_transforms(FOX, ds_dir, overwrite=True)
    ds = read_dataset(ds_dir)
    src = ds.meta.camera
    W = src.width // downscale
    conf = preset(preset_name, threads=threads, image_max_width=W, default_far_m=0.0)
    field_dir, wall = _train(conf, ds_dir, CACHE / "fox_field", minutes)
    cfg = json.loads((field_dir / "config.json").read_text())
    tc = cfg["train_camera"]
    cam = src.scaled(tc["width"], tc["height"])
    idx = ds.poses.index()
    held = [idx[n] for n in cfg["eval"]]
    truth = np.stack([cv2.resize(ds.load_image(ds.poses.images[i]), (cam.width, cam.height),
                                 interpolation=cv2.INTER_AREA) for i in held]).astype(np.float32) / 255.0
    poses = ds.poses.matrices()[held]
    row = {"case": "fox", "status": "ok", "images": len(ds.poses), "frames_missing_image": missing,
           "train_images": len(cfg["train"]), "heldout": len(held), "eval_size": f"{cam.width}x{cam.height}",
           "train_size": f"{cam.width}x{cam.height}", "downscale": downscale, "preset": preset_name,
           "minutes": minutes, "train_wall_s": wall, "train": _train_stats(field_dir, conf.rays_per_batch),
           "fused_kernel": cfg.get("fused_kernel"), "at": {}}
    snap = field_dir / "snapshots" / f"min_{minutes / 2:g}.pt"
    if snap.is_file():
        row["at"][f"{minutes / 2:g}"] = _evaluate(field_dir, snap, poses, cam, truth)
    row["at"][f"{minutes:g}"] = _evaluate(field_dir, None, poses, cam, truth)
    # mean-colour baseline (what a field that learnt nothing scores)
    mean = truth.reshape(-1, 3).mean(0)
    row["mean_colour_psnr"] = float(np.mean([_psnr(np.broadcast_to(mean, t.shape), t) for t in truth]))
    return row


# ----------------------------------------------------------------------------------------------------------
# (d) moved poses: out of the mapped volume (issue "Views a survey can trust")
# ----------------------------------------------------------------------------------------------------------

#: scene, water and recon enhancement of each moved-pose case
MOVED_SCENES = {
    "moved-basin": dict(scene="basin", turbidity="clear", enhance="none"),
    "moved-pillar": dict(scene="pillar", turbidity="clear", enhance="none"),
    "moved-turbid": dict(scene="basin", turbidity="sea", enhance="clahe"),
    # fish, marine snow and a tether in the mapping frames (``synth --transients``); truth stays clean
    "moved-transients": dict(scene="basin", turbidity="clear", enhance="none", transients=True),
    # the pillar with the lamps off (a shallow daylight survey): a lamp model must not brighten what no lamp lights
    "moved-daylight": dict(scene="pillar", turbidity="clear", enhance="none", lamp=0.0),
    # the basin with the lamps off: a second lamp-less case, held out from what the daylight pillar set
    "moved-basin-daylight": dict(scene="basin", turbidity="clear", enhance="none", lamp=0.0),
}
#: the photometric choices of the 2026-12-17 defaults: RGB exposure gains and an 8-d appearance code
_S12_GAINS = dict(water_medium=True, lamp=True, exposure_colour=True, appearance_dim=8)
#: field variants compared on every moved case (FieldConfig overrides)
VARIANTS = {
    "plain": dict(water_medium=False, depth_weight=0.0, free_space_weight=0.0, lamp=False),
    "water": dict(water_medium=True, depth_weight=0.0, free_space_weight=0.0, lamp=False),
    "water-fs": dict(water_medium=True, lamp=False),
    "water-fs-lamp": dict(water_medium=True, lamp=True),                 # the defaults (since 2026-12-18)
    # the defaults of 2026-12-17: one lamp share, RGB exposure gains, an 8-d appearance code
    "water-fs-lamp-s12": dict(_S12_GAINS, lamp_local=False),
    "water-fs-lamp-r512": dict(water_medium=True, lamp=True, max_resolution=512),   # finest level before the data set it
    "water-fs-lamp-no-open": dict(water_medium=True, lamp=True, open_water_weight=0.0),  # before exposure gains + open water
    "water-fs-lamp-robust": dict(water_medium=True, lamp=True, robust=True),
    "water-fs-lamp-sh1": dict(water_medium=True, lamp=True, sh_degree=1),    # colour independent of view direction
    "water-fs-lamp-c1": dict(water_medium=True, lamp=True, colour_layers=1),  # faster, worse moved views
    # the defaults with fp32 MLPs in training and renders (the path of a CPU without native bf16)
    "water-fs-lamp-fp32": dict(water_medium=True, lamp=True, train_dtype="float32", inference_dtype="float32"),
    "water-fs-lamp-t17": dict(water_medium=True, lamp=True, log2_table_size=17),   # 4× the hash table
    # the steps from the water-fs-lamp-s12 defaults to today's: per-point lamp share (prior 1e-4 / 1e-6 / 0),
    # then one exposure gain per frame, then no appearance code (= the defaults)
    "water-fs-lamp-local-w4": dict(_S12_GAINS, lamp_local_weight=1e-4),
    "water-fs-lamp-local": dict(_S12_GAINS),
    "water-fs-lamp-local-w0": dict(_S12_GAINS, lamp_local_weight=0.0),
    "water-fs-lamp-local-grey": dict(_S12_GAINS, exposure_colour=False),
    # colour with view-direction degrees 0..1 instead of 0..3 (linear in the direction: a level camera's
    # elevation, which is the image elevation, cannot carry the lamp's beam, which is even in it)
    "water-fs-lamp-sh2": dict(water_medium=True, lamp=True, sh_degree=2),
    # the medium's, lamp's and exposure's parameters at 10× the learning rate (their values barely leave the start)
    "water-fs-lamp-mlr1": dict(water_medium=True, lamp=True, medium_lr=0.1),
}


def scene_recon(name: str, threads: int, fresh: bool, seconds: float = 20.0) -> tuple[Path, Path]:
    """(RECON, run) of a moved-pose case's synthetic run (320x240, seed 0); cached."""
    from nvsaug.ingest import IngestConfig
    from nvsaug.ingest import main as ingest
    from nvsaug.recon import ReconConfig
    from nvsaug.recon import main as recon
    from nvsaug.synth import SynthConfig
    from nvsaug.synth import main as synth

    sc = MOVED_SCENES[name]
    tag = (f"{sc['scene']}_{sc['turbidity']}_{seconds:g}s" + ("_transients" if sc.get("transients") else "")
           + ("" if sc.get("lamp") is None else f"_lamp{sc['lamp']:g}"))
    run_dir, ds_dir, rec_dir = (CACHE / f"{tag}_{k}" for k in ("run", "ds", "recon"))
    if fresh:
        for p in (run_dir, ds_dir, rec_dir):
            shutil.rmtree(p, ignore_errors=True)
    done = (rec_dir / "points3D.ply").is_file() and (rec_dir / "dataset" / "dataset.json").is_file()
    if done and (run_dir / "gt_camera_poses.csv").is_file() and (run_dir / "scene.ply").is_file():
        return rec_dir, run_dir      # cached (a newer synth version may describe the same run differently)
    synth(SynthConfig(scene=sc["scene"], seconds=seconds, turbidity=sc["turbidity"], seed=0, width=320, height=240,
                      format="ros1", transients=sc.get("transients", False), lamp=sc.get("lamp")), run_dir,
          progress=False)
    ingest(IngestConfig(), run_dir, ds_dir, quiet=True, overwrite=True)
    if not done:
        shutil.rmtree(rec_dir, ignore_errors=True)
        recon(ReconConfig(matcher="sequential", num_threads=threads, enhance=sc["enhance"]), ds_dir, rec_dir)
    return rec_dir, run_dir


def moved_poses(run_dir: Path, T_gt: np.ndarray, names: list[str], camera, n: int, seed: int = 1) -> np.ndarray:
    """``n`` true-frame poses moved from the run's poses by a depth offset U(−0.75, 0.75) m and a standoff shift
    U(−0.6, 0.6) m (posegen's random mode, orientation kept), checked against the true mesh (clearance 0.3 m,
    ≥ half the probe rays on the structure)."""
    from nvsaug.dataset import Poses
    from nvsaug.geometry import T_to_pose
    from nvsaug.posegen.core import PosegenConfig, generate_poses
    from nvsaug.posegen.structure import Structure

    pos, q = zip(*[T_to_pose(T) for T in T_gt])
    poses = Poses(list(names), np.zeros(len(names), np.int64), np.array(pos), np.array(q))
    conf = PosegenConfig(depth_offsets=(-0.75, 0.75), standoff_offsets=(-0.6, 0.6), mode="random", per_pose=2,
                         count=n, seed=seed)
    res = generate_poses(conf, poses, camera, Structure.from_mesh_file(run_dir / "scene.ply"))
    return res.poses.matrices(), {k: np.asarray(v) for k, v in res.extra.items()}


def true_views(scene: str, turbidity: str, T_wc: np.ndarray, width: int, height: int,
               lamp: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free true images (N,H,W,3 float) and z-depths (N,H,W; 0 = no hit) at world poses (``lamp``: the lamp's
    intensity, None = the scene's)."""
    from nvsaug.synth.pipeline import form_image
    from nvsaug.synth.render import Renderer, default_camera
    from nvsaug.synth.scene import build_scene
    from nvsaug.synth.water import get_water

    water = get_water(turbidity)
    cam = default_camera(width, height)
    imgs, depths = [], []
    with Renderer(build_scene(scene), cam, water_Kd=water.Kd, lamp_intensity=lamp) as r:
        for T in T_wc:
            J, z = r.render(T)
            imgs.append(form_image(J, z, water, 1.0, 0.0, None).astype(np.float32) / 255.0)
            depths.append(np.where(np.isfinite(z), z / r.norms, 0.0))
    return np.stack(imgs), np.stack(depths)


def unseen_pixels(T_view: np.ndarray, depth_view: np.ndarray, T_train: np.ndarray, depth_train: np.ndarray,
                  camera, stride: int = 2, tol_rel: float = 0.02) -> np.ndarray:
    """(H,W) bool: pixels of a true view (world pose ``T_view``, z-depth ``depth_view``, 0 = no hit) whose surface
    point no training view saw: it projects outside every training image (true poses ``T_train``, z-depths
    ``depth_train``, same ``camera``) or lies behind what that view saw (z more than ``tol_rel`` + 1 cm beyond
    its depth). Evaluated on every ``stride``-th pixel and spread to its block; open water is never unseen."""
    H, W = depth_view.shape
    v, u = np.mgrid[0:H:stride, 0:W:stride]
    z = depth_view[v, u]
    hit = z > 0
    x, y = camera.pixel_to_normalized(u[hit], v[hit])
    Xc = np.stack([x * z[hit], y * z[hit], z[hit]], -1)
    Xw = Xc @ T_view[:3, :3].T + T_view[:3, 3]
    seen = np.zeros(len(Xw), bool)
    for T, D in zip(T_train, depth_train):
        if seen.all():
            break
        p = (Xw - T[:3, 3]) @ T[:3, :3]                       # camera frame of the training view
        zc = p[:, 2]
        ok = zc > 1e-3
        uu = np.full(len(p), -1)
        vv = np.full(len(p), -1)
        pu, pv = camera.normalized_to_pixel(p[ok, 0] / zc[ok], p[ok, 1] / zc[ok])
        uu[ok], vv[ok] = np.round(pu).astype(int), np.round(pv).astype(int)
        ok &= (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
        d = np.zeros(len(p))
        d[ok] = D[vv[ok], uu[ok]]
        seen |= ok & (d > 0) & (zc <= d * (1 + tol_rel) + 0.01)
    coarse = np.zeros(hit.shape, bool)
    coarse[hit] = ~seen
    return np.repeat(np.repeat(coarse, stride, 0), stride, 1)[:H, :W]


def footprint_bound(truth: np.ndarray, truth_depth: np.ndarray, run_depth: float) -> float:
    """PSNR of a true view (H,W,3) against itself seen at the mapping run's pixel footprint: a view at median
    z-depth ``z`` (``truth_depth``, 0 = no hit) nearer than the run's median ``run_depth`` is box-filtered down by
    ``f = run_depth / z`` and back up (bilinear). What a field can reach from the run's detail, not a guarantee
    (surfaces that no frame saw are not in it); inf for views at or beyond the run's range."""
    import cv2

    hit = truth_depth > 0
    if not hit.any():
        return float("inf")
    f = run_depth / float(np.median(truth_depth[hit]))
    if f <= 1.0:
        return float("inf")
    H, W = truth.shape[:2]
    lo = cv2.resize(truth.astype(np.float32), (max(1, int(W / f)), max(1, int(H / f))), interpolation=cv2.INTER_AREA)
    return _psnr(cv2.resize(lo, (W, H), interpolation=cv2.INTER_LINEAR), truth)


def _spearman(a, b) -> float:
    from scipy.stats import spearmanr

    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.std(a[ok]) == 0 or np.std(b[ok]) == 0:
        return float("nan")
    return float(spearmanr(a[ok], b[ok]).statistic)


def fog_wall(depth: np.ndarray, acc: np.ndarray, true_depth: np.ndarray, ref_depth: float) -> dict:
    """Per-pixel fog-wall test of a render (z-depth ``depth``, accumulation ``acc``) against the true z-depth
    (0 = no hit). ``near_wall``: the render is opaque (a ≥ 0.5) in front of half the true depth (or where the
    truth sees nothing) on > 30 % of the image. ``blank``: the truth has a surface nearer than ``2·ref_depth`` (the
    mapping run's median depth) on > 30 % of the image and the render is opaque on < ⅓ of those pixels. A far
    surface that the water hides in the render (seabed metres behind a pillar) is neither."""
    op = acc >= 0.5
    hit = true_depth > 0
    front = op & (~hit | (depth < 0.5 * np.where(hit, true_depth, np.inf)))
    near = hit & (true_depth < 2.0 * ref_depth)
    near_wall = bool(front.mean() > 0.3)
    blank = bool(near.mean() > 0.3 and op[near].mean() < 1 / 3)
    return {"fog_wall": near_wall or blank, "near_wall": near_wall, "blank": blank,
            "front_share": float(front.mean())}


#: a moved view counts as "seen" when at most this share of its pixels was seen by no training view
UNSEEN_MAX = 0.05


def score_views(r, poses: np.ndarray, camera, truth: np.ndarray, truth_depth: np.ndarray,
                ref_depth: float | None = None, unseen: np.ndarray | None = None,
                bounds: np.ndarray | None = None) -> dict:
    """Per-view PSNR / SSIM / cues of renders by field renderer ``r`` at field-frame ``poses`` against the truth,
    and their summary. ``ref_depth``: the run's median true depth (fog-wall test; default: these views').
    ``unseen`` (N,H,W) bool, from :func:`unseen_pixels`: also the share of each view that no training view saw, the
    PSNR of the rest (``psnr_seen``), and the summary over the views of which at most ``UNSEEN_MAX`` was unseen.
    ``bounds`` (N,), each view's :func:`footprint_bound`: also, over the views nearer than the run (finite bound),
    the mean bound beside their mean PSNR."""
    from nvsaug.qa.config import FlagConfig
    from nvsaug.render.trust import image_confidence

    if ref_depth is None:
        ref_depth = float(np.median(truth_depth[truth_depth > 0]))
    views = []
    for k, (T, gt, gd) in enumerate(zip(poses, truth, truth_depth)):
        out = r.render(T, camera)
        conf = image_confidence(out)
        tr = r.trust(T, camera, out)
        if r.training_views() is not None:  # the same render's trust under other parameters (trust_grid.py)
            from trust_grid import grid_trust

            tr["trust_grid"] = grid_trust(r.training_views(), T, camera, out)
        hit = gd > 0
        true_med = float(np.median(gd[hit])) if hit.any() else float("nan")
        op = out.accumulation > 0.5
        ren_med = float(np.median(out.depth[op])) if op.any() else float("inf")
        views.append({"psnr": _psnr(out.rgb, gt), "ssim": _ssim(out.rgb, gt), **conf, **tr,
                      "true_depth_median": true_med, "render_depth_median": ren_med,
                      **fog_wall(np.asarray(out.depth), np.asarray(out.accumulation), gd, ref_depth)})
        if unseen is not None:
            keep = ~unseen[k]
            views[-1].update(unseen_share=float(unseen[k].mean()),
                             psnr_seen=_psnr(out.rgb[keep][None], gt[keep][None]) if keep.any() else float("nan"))
        if bounds is not None:
            views[-1]["footprint_bound"] = float(bounds[k])
    p = np.array([v["psnr"] for v in views])
    t = np.array([v["trust"] for v in views])
    good, kept = p >= 20.0, t >= 0.5
    # what the QA report flags from these columns: low_trust, or a floater share above its rule
    fc = FlagConfig()
    flagged = (t < fc.min_trust) | (np.array([v.get("floater", np.nan) for v in views]) > fc.max_floater_share)
    summ = {"views": len(views), "psnr_mean": float(p.mean()), "psnr_median": float(np.median(p)),
            "psnr_min": float(p.min()), "share_below_20": float((~good).mean()),
            "ssim_mean": float(np.mean([v["ssim"] for v in views])),
            "fog_walls": int(sum(v["fog_wall"] for v in views)),
            "spearman": {k: _spearman([v[k] for v in views], p) for k in
                         ("trust", "support", "confidence", "accumulation", "neg_depth_spread")},
            "kept_share": float(kept.mean()),
            "kept_min_psnr": float(p[kept].min()) if kept.any() else float("nan"),
            "kept_below_20": int((kept & ~good).sum()),
            "precision": float((kept & good).sum() / max(kept.sum(), 1)),
            "recall": float((kept & good).sum() / max(good.sum(), 1)),
            "flag_share": float(flagged.mean()),
            "unconfirmed_share": float(((t >= fc.min_trust) & ~kept).mean())}
    if unseen is not None:
        u = np.array([v["unseen_share"] for v in views])
        ps = np.array([v["psnr_seen"] for v in views])
        sv = u <= UNSEEN_MAX
        summ.update(unseen_share_mean=float(u.mean()), seen_views=int(sv.sum()),
                    seen_views_psnr_mean=float(p[sv].mean()) if sv.any() else float("nan"),
                    seen_views_psnr_min=float(p[sv].min()) if sv.any() else float("nan"),
                    seen_views_below_20=int((sv & ~good).sum()),
                    seen_pixels_psnr_mean=float(np.nanmean(ps)), seen_pixels_psnr_min=float(np.nanmin(ps)),
                    unseen_views_kept=int((~sv & kept).sum()))
    if bounds is not None:
        b = np.asarray(bounds, float)
        near = np.isfinite(b)
        summ.update(near_views=int(near.sum()),
                    near_views_psnr_mean=float(p[near].mean()) if near.any() else float("nan"),
                    near_views_bound_mean=float(b[near].mean()) if near.any() else float("nan"),
                    near_views_bound_min=float(b[near].min()) if near.any() else float("nan"))
    return {"summary": summ, "views": views}


def moved_case(name: str, minutes: float, threads: int, fresh: bool, eval_width: int, preset_name: str,
               variants: list[str], n_views: int, iters: int | None = None, reuse: bool = False,
               field_seeds: tuple[int, ...] = (0,)) -> dict:
    """Train each variant on the case's RECON; score held-out on-path views and ``n_views`` moved views.

    ``iters``: train a fixed number of steps instead of ``minutes`` (equal work for every variant on a shared
    machine; the step rate on idle cores converts it to minutes), scored once at the end. ``reuse``: score a
    variant's finished field of the same step count or minutes again instead of training it (a scoring change).
    ``field_seeds``: train each variant with these seeds (seed s > 0 is reported as variant ``<v>@seed<s>``)."""
    from nvsaug.geometry import mean_rotation
    from nvsaug.render.config import preset

    sc = MOVED_SCENES[name]
    rec_dir, run_dir = scene_recon(name, threads, fresh)
    rec, names, T_rec, T_gt, (s, R, t) = basin_truth_frame(rec_dir, run_dir)
    W = eval_width
    H = int(round(W * rec.meta.camera.height / rec.meta.camera.width))
    cam = rec.meta.camera.scaled(W, H)
    T_mv, extra = moved_poses(run_dir, T_gt, names, rec.meta.camera, n_views)
    R = mean_rotation(T_gt[:, :3, :3], T_rec[:, :3, :3])     # offsets rotate like the frames, not the centres
    src = np.array([names.index(n) for n in extra["source_image"]])
    T_mv_pose = via_source(T_mv, src, T_gt, T_rec, s, R)
    frames = sorted(set(src.tolist()))
    _, src_depth = true_views(sc["scene"], sc["turbidity"], T_gt[frames], rec.meta.camera.width, rec.meta.camera.height,
                              sc.get("lamp"))
    scales = source_depth_scales(rec_dir, names, T_rec, frames, src_depth)
    T_mv_field = via_source_camera(T_mv, src, T_gt, T_rec, scales)
    truth, truth_d = true_views(sc["scene"], sc["turbidity"], T_mv, W, H, sc.get("lamp"))
    truth_d = truth_d * s
    run_depth = float(np.median(src_depth[src_depth > 0]) * s)     # the source frames' median true depth
    bounds = np.array([footprint_bound(gt, gd, run_depth) for gt, gd in zip(truth, truth_d)])
    z_run = T_gt[:, 2, 3]
    row = {"case": name, "status": "ok", **sc, "images": len(rec.poses), "eval_size": f"{W}x{H}",
           "preset": preset_name, "minutes": minutes, "moved_views": len(T_mv),
           "run_depth_range_m": [float(-z_run.max()), float(-z_run.min())],
           "moved_depth_beyond_m": float(np.max(np.maximum(-T_mv[:, 2, 3] + z_run.max(), 0) +
                                                 np.maximum(-z_run.min() + T_mv[:, 2, 3], 0))),
           "depth_offsets": extra["depth_offset"].tolist(), "standoff_shifts": extra["standoff_shift"].tolist(),
           "mapping": "via_source_camera", "sfm_deformation": sfm_deformation(T_gt, T_rec, scales, s, R), "variants": {}}
    unseen = None
    for v, seed in [(v, seed) for v in variants for seed in field_seeds]:
        conf = preset(preset_name, threads=threads, seed=seed, **VARIANTS[v])
        key, tag = (v, v) if seed == 0 else (f"{v}@seed{seed}", f"{v}_s{seed}")
        field_dir = CACHE / f"{name}_{tag}_field"
        done = field_dir / "eval.json"
        if iters and reuse and done.is_file() and json.loads(done.read_text()).get("step") == iters:
            wall = float(json.loads(done.read_text())["elapsed_s"])
        elif iters:
            field_dir, wall = _train(conf, rec_dir, field_dir, minutes, iters)
        elif reuse and done.is_file() and (field_dir / "field.pt").is_file() and _trained_minutes(field_dir) == minutes:
            wall = float(json.loads(done.read_text())["elapsed_s"])
        else:
            field_dir, wall = _train(conf, rec_dir, field_dir, minutes)
        cfg = json.loads((field_dir / "config.json").read_text())
        held = [names.index(n) for n in cfg["eval"] if n in names]
        truth_h, truth_hd = true_views(sc["scene"], sc["turbidity"], T_gt[held], W, H, sc.get("lamp"))
        if unseen is None:
            held_set = set(held)
            train = [j for j in range(len(names)) if j not in held_set]
            _, train_d = true_views(sc["scene"], sc["turbidity"], T_gt[train], W, H, sc.get("lamp"))
            from nvsaug.synth.render import default_camera

            true_cam = default_camera(W, H)
            unseen = np.stack([unseen_pixels(T, d, T_gt[train], train_d, true_cam) for T, d in zip(T_mv, truth_d / s)])
        res = {"train": _train_stats(field_dir, conf.rays_per_batch), "train_wall_s": wall, "at": {}}
        marks = [(f"{iters} it", None)] if iters else [(minutes / 2, field_dir / "snapshots" / f"min_{minutes / 2:g}.pt"),
                                                       (minutes, None)]
        for m, ck in marks:
            if ck is not None and not ck.is_file():
                continue
            from nvsaug.render.api import load_field

            r = load_field(field_dir, device="cpu", checkpoint=ck)
            hv = score_views(r, T_rec[held], cam, truth_h, truth_hd * s)
            ref = float(np.median(truth_hd[truth_hd > 0]) * s)
            mv = score_views(r, T_mv_field, cam, truth, truth_d, ref, unseen, bounds)
            p_pose = np.array([_psnr(r.render(T, cam).rgb, gt) for T, gt in zip(T_mv_pose, truth)])
            res["at"][m if isinstance(m, str) else f"{m:g}"] = {
                "heldout_psnr": hv["summary"]["psnr_mean"], "moved": mv["summary"], "moved_views": mv["views"],
                "moved_via_source": {"psnr_mean": float(p_pose.mean()), "psnr_min": float(p_pose.min()),
                                     "psnr": p_pose.tolist()}}
        row["variants"][key] = res
        print(f"   {name} {key}: " + json.dumps({m: {"heldout": round(a["heldout_psnr"], 2),
              **{k: (round(x, 3) if isinstance(x, float) else x) for k, x in a["moved"].items() if k != "spearman"},
              "spearman_trust": round(a["moved"]["spearman"]["trust"], 3)} for m, a in res["at"].items()}), flush=True)
    return row


def moved_tables(rows: list[dict]) -> str:
    lines = ["Moved poses (depth offset ±0.75 m, standoff ±0.6 m; true renders; trust kept = trust ≥ 0.5)", "",
             "| case | variant | min | steps | held-out | moved mean | median | min | < 20 dB | QA flagged | fog walls | "
             "ρ(trust) | ρ(conf) | kept | kept min | precision | recall | via pose: mean / min | "
             "seen views: n / mean / min | nearer than the run: n / mean / footprint bound |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("status") != "ok":
            lines.append(f"| {r['case']} | {r.get('status')}: {r.get('error', '')} |")
            continue
        for v, res in r["variants"].items():
            for m, a in res["at"].items():
                mv = a["moved"]
                vs = a.get("moved_via_source")
                vp = f"{vs['psnr_mean']:.2f} / {vs['psnr_min']:.2f}" if vs else "–"
                sv = (f"{mv['seen_views']} / {mv['seen_views_psnr_mean']:.2f} / {mv['seen_views_psnr_min']:.2f}"
                      if "seen_views" in mv else "–")
                nv = (f"{mv['near_views']} / {mv['near_views_psnr_mean']:.2f} / {mv['near_views_bound_mean']:.2f}"
                      if "near_views" in mv else "–")
                lines.append(f"| {r['case']} | {v} | {m} | {res['train']['steps']} | {a['heldout_psnr']:.2f} | "
                             f"{mv['psnr_mean']:.2f} | {mv['psnr_median']:.2f} | {mv['psnr_min']:.2f} | "
                             f"{mv['share_below_20'] * 100:.0f} % | {mv['flag_share'] * 100:.0f} % | {mv['fog_walls']} | "
                             f"{mv['spearman']['trust']:.2f} | "
                             f"{mv['spearman']['confidence']:.2f} | {mv['kept_share'] * 100:.0f} % | "
                             f"{mv['kept_min_psnr']:.2f} | {mv['precision']:.2f} | {mv['recall']:.2f} | {vp} | {sv} | {nv} |")
    for r in rows:
        d = r.get("sfm_deformation")
        if d:
            lines.append(f"\n{r['case']}: moved poses mapped {r.get('mapping', 'via_source')}; SfM's local frames against "
                         f"the fit to all camera centres: rotation {d['local_rotation_deg_median']:.2f}° median "
                         f"({d['local_rotation_deg_max']:.2f}° max), depth scale ×{d['local_scale_ratio_median']:.4f} "
                         f"({d['frames']} source frames)")
    spread = []
    for r in rows:                   # variants trained with several seeds (--field-seeds): range at each time mark
        by_base: dict = {}
        for v, res in r.get("variants", {}).items():
            for m, a in res["at"].items():
                by_base.setdefault((v.split("@")[0], m), []).append(a["moved"])
        for (v, m), mvs in by_base.items():
            if len(mvs) > 1:
                rng = lambda k: f"{min(x[k] for x in mvs):.2f}–{max(x[k] for x in mvs):.2f}"   # noqa: E731
                spread.append(f"| {r['case']} | {v} | {m} | {len(mvs)} | {rng('psnr_mean')} | {rng('psnr_min')} | "
                              f"{rng('kept_share')} | {rng('kept_min_psnr')} | "
                              f"{sum(x['kept_below_20'] for x in mvs)} | {rng('recall')} |")
    if spread:
        lines += ["", "Spread over field seeds (min–max)", "",
                  "| case | variant | min | seeds | moved mean | worst | kept share | kept worst | kept < 20 dB (sum) | "
                  "recall |", "|---|---|---|---|---|---|---|---|---|---|", *spread]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------------------


def tables(res: dict) -> str:
    lines = []
    tp = [r for r in res.get("throughput", []) if r.get("status") == "ok"]
    if tp:
        thr = tp[0]["threads"]
        lines += ["Throughput of Field encoding + MLP (samples/s; 'idle est.' = samples per CPU-second × "
                  f"{thr} threads)", "",
                  "| preset | impl | what | batch | wall k/s | idle est. k/s |", "|---|---|---|---|---|---|"]
        for r in tp:
            lines.append(f"| {r['preset']} ({r['levels']}L, 2^{r['log2_table']}) | {r['impl']} | {r['what']} | "
                         f"{r['samples']} | {r['samples_per_s'] / 1e3:.0f} | "
                         f"{r['samples_per_cpu_s'] * r['threads'] / 1e3:.0f} |")
        lines.append("")
    q = [r for r in res.get("quality", []) if not r["case"].startswith("moved-") and r["case"] != "seeds"]
    if q:
        lines += ["Novel-view quality (held-out views; mean appearance embedding)", "",
                  "| case | train imgs | held-out | train size | eval size | train min | steps | rays/s | "
                  "samples/s | PSNR @half | SSIM @half | PSNR @full | SSIM @full | render rays/s |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in q:
            if r["status"] != "ok":
                lines.append(f"| {r['case']} | {r['status']}: {r.get('error', '')} |")
                continue
            m = r["minutes"]
            half, full = r["at"].get(f"{m / 2:g}", {}), r["at"][f"{m:g}"]
            tr = r["train"]
            f = lambda d, k, sp: format(d[k], sp) if k in d else "-"  # noqa: E731
            lines.append(f"| {r['case']} | {r['train_images']} | {r['heldout']} | {r['train_size']} | {r['eval_size']} | "
                         f"{tr['train_s'] / 60:.1f} | {tr['steps']} | {tr['rays_per_s'] / 1e3:.1f} k | "
                         f"{tr['samples_per_s'] / 1e3:.0f} k | {f(half, 'psnr', '.2f')} | {f(half, 'ssim', '.3f')} | "
                         f"{full['psnr']:.2f} | {full['ssim']:.3f} | {full['render_rays_per_s'] / 1e3:.1f} k |")
        for r in q:
            if r["status"] == "ok" and r["case"] == "basin":
                f3 = r["sim3_fit"]
                lines.append(f"\nbasin: truth = noise-free renders at the true poses, mapped into RECON by a similarity "
                             f"(scale {f3['scale']:.4f}; per-frame residual median {f3['pos_residual_median_m'] * 100:.1f} cm, "
                             f"{f3['rot_residual_median_deg']:.2f}°); recon {r['recon_s']:.0f} s, synth {r['synth_s']:.0f} s, "
                             f"ingest {r['ingest_s']:.0f} s (0 = cached)")
            if r["status"] == "ok" and r["case"] == "fox":
                lines.append(f"fox: 1/{r['downscale']} resolution, {r['frames_missing_image']} listed frames without image; "
                             f"mean-colour baseline {r['mean_colour_psnr']:.2f} dB")
    mv = [r for r in res.get("quality", []) if r["case"].startswith("moved-")]
    if mv:
        lines += ["", moved_tables(mv)]
    for r in res.get("quality", []):
        if r["case"] == "seeds" and r.get("status") == "ok":
            lines += ["", seeds_table(r)]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--minutes", type=float, default=10.0, help="training time per quality case (snapshot at half)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--presets", default="cpu-fast,cpu-quality", help="throughput presets")
    ap.add_argument("--preset", default="cpu-fast", help="preset of the quality cases")
    ap.add_argument("--eval-width", type=int, default=320, help="basin evaluation width (true renders)")
    ap.add_argument("--fox-downscale", type=int, default=4)
    ap.add_argument("--quick", action="store_true", help="smaller throughput batches (smoke run)")
    ap.add_argument("--fresh", action="store_true", help="redo synth / ingest / recon")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="field variants of the moved-* cases")
    ap.add_argument("--views", type=int, default=40, help="moved views per moved-* case")
    ap.add_argument("--iters", type=int, default=None, help="moved-* cases: train this many steps instead of "
                    "--minutes (equal work per variant on a loaded machine)")
    ap.add_argument("--seeds", type=int, default=5, help="seeds case: number of seeds")
    ap.add_argument("--field-seeds", default="0", help="moved-* cases: train every variant with each of these seeds "
                    "(comma list; the spread of kept share and worst view over seeds)")
    ap.add_argument("--seed-minutes", type=float, default=3.0, help="seeds case: training minutes per seed")
    ap.add_argument("--seed-iters", type=int, default=None, help="seeds case: train this many steps per seed instead "
                    "of --seed-minutes (the same work per seed on a loaded machine)")
    ap.add_argument("--reuse", action="store_true", help="moved-* cases: score finished fields of the same "
                    "step count (--iters) or minutes again instead of retraining them (a scoring change)")
    a = ap.parse_args()
    cases = a.cases.split(",")
    for c in cases:
        if c not in CASES:
            raise SystemExit(f"unknown case {c!r}; cases: {', '.join(CASES)}")
    CACHE.mkdir(parents=True, exist_ok=True)
    res: dict = {"threads": a.threads, "minutes": a.minutes, "cases": cases, "loadavg_start": os.getloadavg(),
                 "cpu_count": os.cpu_count()}
    if "throughput" in cases:
        print("== throughput", flush=True)
        res["throughput"] = throughput(a.presets.split(","), a.threads, a.quick)
    res["quality"] = []
    for c in cases:
        if c == "throughput":
            continue
        print(f"== {c} ({a.minutes:g} min of training)", flush=True)
        t0 = time.perf_counter()
        try:
            if c.startswith("moved-"):
                row = moved_case(c, a.minutes, a.threads, a.fresh, a.eval_width, a.preset, a.variants.split(","),
                                 a.views, a.iters, a.reuse, tuple(int(x) for x in a.field_seeds.split(",")))
            elif c == "seeds":
                row = seeds_case(a.seed_minutes, a.threads, a.fresh, a.eval_width, a.preset, a.seeds, a.seed_iters)
            elif c == "basin":
                row = basin_case(a.minutes, a.threads, a.fresh, a.eval_width, a.preset)
            else:
                row = fox_case(a.minutes, a.threads, a.fox_downscale, a.preset)
        except Exception as e:  # noqa: BLE001 - a failed case is reported, the others still run
            row = {"case": c, "status": "failed", "error": f"{type(e).__name__}: {e}"}
        row["case_wall_s"] = time.perf_counter() - t0
        row["loadavg_end"] = os.getloadavg()
        res["quality"].append(row)
        if not c.startswith("moved-"):
            print(f"   {json.dumps({k: v for k, v in row.items() if k in ('status', 'at', 'error')})}", flush=True)
    from nvsaug.files import atomic_write_json

    out_json = OUT / "field.json"
    if out_json.is_file():   # a run of some cases keeps the other cases' earlier results
        old = json.loads(out_json.read_text())
        if "throughput" not in cases and "throughput" in old:
            res["throughput"] = old["throughput"]
            res["throughput_loadavg_start"] = old.get("throughput_loadavg_start", old.get("loadavg_start"))
        ran = {r["case"] for r in res["quality"]}
        res["quality"] = [r for r in old.get("quality", []) if r.get("case") not in ran] + res["quality"]
    if "throughput" in cases:
        res["throughput_loadavg_start"] = res["loadavg_start"]
    atomic_write_json(out_json, res)
    res["loadavg_end"] = os.getloadavg()
    print(tables(res))
    print(f"load average (1/5/15 min) at start {res['loadavg_start']}, at end {res['loadavg_end']} on "
          f"{res['cpu_count']} CPUs")
    print(f"wrote {OUT / 'field.json'}")


if __name__ == "__main__":
    main()
