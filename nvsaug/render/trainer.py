"""Training of the field: data loading, ray batches, the optimisation loop, checkpoints and resume.

Input: a RECON folder (``RECON/dataset/`` + ``RECON/points3D.ply``) or a plain dataset folder.
Output ``FIELD/``::

    config.json          FieldConfig, scene box (centre, scale), source camera, image names, train/eval split
    checkpoints/         step_XXXXXXX.pt — full state (model, occupancy grid, optimiser, robust τ, step)
    snapshots/           min_<m>.pt — the state when training time first passed m minutes (``snapshot_minutes``)
    field.pt             final state (same content as a checkpoint); its sha256 is the field digest
    train_log.jsonl      one JSON line per log step (step, loss, psnr, it/s, samples, elapsed, eval_psnr)
    eval.json            held-out PSNR/SSIM of the final field (mean appearance embedding)

Determinism: all randomness of step ``k`` comes from a generator seeded with ``seed·1000003 + k``, so a run
resumed from a checkpoint (``--resume``) equals the uninterrupted run (with ``--iters``; ``--minutes``
schedules the learning rate by elapsed time instead).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from nvsaug.dataset import Camera, DatasetError, read_dataset
from nvsaug.files import atomic_write_json
from nvsaug.metrics import psnr_from_mse
from nvsaug.render.config import FieldConfig
from nvsaug.render.losses import (RobustLoss, beyond_box_weight, distortion_loss, free_space_loss, keypoint_depth_loss,
                                  lamp_share_prior)
from nvsaug.render.model import FieldModel  # noqa: F401 - re-exported (older imports)
from nvsaug.render.lamp import start_share
from nvsaug.render.priors import DepthObservations, estimate_lamp_share, estimate_veiling_light, read_keypoint_depths
from nvsaug.render.renderer import RayBundle
from nvsaug.render.scene import SceneBox, camera_dirs, camera_dirs_grid, read_ply_points, scene_box

CKPT_DIR = "checkpoints"
SNAP_DIR = "snapshots"
FINAL = "field.pt"


from nvsaug.device import resolve_device  # noqa: E402,F401 - the one meaning of --device auto (re-exported)


def find_inputs(path: Path) -> tuple[Path, Path | None]:
    """(dataset folder, points3D.ply or None) of a RECON or plain dataset folder."""
    path = Path(path)
    if (path / "dataset" / "dataset.json").is_file():
        ply = path / "points3D.ply"
        return path / "dataset", (ply if ply.is_file() else None)
    if (path / "dataset.json").is_file():
        ply = path / "points3D.ply"
        return path, (ply if ply.is_file() else None)
    raise DatasetError(path, "neither a RECON folder (dataset/dataset.json) nor a dataset folder (dataset.json); "
                       "pass the output of `nvsaug recon` or a dataset")


# ----------------------------------------------------------------------------------------------------------
# Data
# ----------------------------------------------------------------------------------------------------------


@dataclass
class TrainData:
    names: list[str]
    images: torch.Tensor        # (N,H,W,3) uint8 at training resolution
    camera: Camera              # training-resolution intrinsics
    source_camera: Camera       # intrinsics of the dataset
    R_wc: torch.Tensor          # (N,3,3)
    centres_n: torch.Tensor     # (N,3) normalised
    T_wc: np.ndarray            # (N,4,4) world
    dirs_cam: torch.Tensor      # (H,W,3) unit camera-frame directions
    z_scale: torch.Tensor       # (H,W)
    train_idx: np.ndarray
    eval_idx: np.ndarray
    box: SceneBox
    depth_obs: DepthObservations | None = None   # keypoint depths of the training images (RECON inputs)
    depth_dirs_cam: torch.Tensor | None = None    # (M,3) unit camera-frame directions of their pixels
    depth_z_scale: torch.Tensor | None = None     # (M,)
    valid_pix: torch.Tensor | None = None         # static-overlay mask (nvsaug.mask): flat v·W + u of the pixels
    valid_patch: torch.Tensor | None = None       # that may be sampled, and of patch corners whose patch is clear


def choose_split(ds, conf: FieldConfig) -> tuple[np.ndarray, np.ndarray]:
    names = ds.poses.images
    index = {n: i for i, n in enumerate(names)}
    sp = ds.root / "splits"
    if (sp / "train.txt").is_file():
        train = [index[n] for n in ds.split("train")]
        ev = [index[n] for n in ds.split("val")] if (sp / "val.txt").is_file() else (
            [index[n] for n in ds.split("test")] if (sp / "test.txt").is_file() else [])
        if not ev:
            ev = train[:: max(1, len(train) // 4)][:4]
        return np.array(sorted(train)), np.array(sorted(ev))
    n = len(names)
    if conf.holdout_every and n >= 3:
        ev = np.arange(n)[conf.holdout_every // 2:: conf.holdout_every] if n >= conf.holdout_every else np.array([n // 2])
        tr = np.setdiff1d(np.arange(n), ev)
        return tr, ev
    return np.arange(n), np.arange(n)[:: max(1, n // 4)][:4]


def load_data(recon_or_dataset: Path, conf: FieldConfig, device: torch.device, box: SceneBox | None = None) -> TrainData:
    import cv2

    ds_root, ply = find_inputs(recon_or_dataset)
    ds = read_dataset(ds_root)
    if len(ds.poses) == 0:
        raise DatasetError(ds_root / "poses.csv", "no images to train on")
    src = ds.meta.camera
    W = min(src.width, conf.image_max_width)
    H = max(1, int(round(src.height * W / src.width)))
    cam = src.scaled(W, H)
    imgs = []
    for name in ds.poses.images:
        im = ds.load_image(name)
        if im.shape[0] != src.height or im.shape[1] != src.width:
            raise DatasetError(ds.image_path(name), f"image is {im.shape[1]}x{im.shape[0]} but dataset.json says "
                               f"{src.width}x{src.height}")
        if (W, H) != (src.width, src.height):
            im = cv2.resize(im, (W, H), interpolation=cv2.INTER_AREA)
        imgs.append(im)
    T = ds.poses.matrices()
    if box is None:
        pts = read_ply_points(ply) if ply is not None else None
        box = scene_box(T[:, :3, 3], pts, conf.bounds_percentile, conf.bounds_margin, conf.default_far_m,
                        conf.camera_margin_m)
    dirs = camera_dirs_grid(cam)
    norm = np.linalg.norm(dirs, axis=-1, keepdims=True)
    tr, ev = choose_split(ds, conf)
    valid_pix = valid_patch = None
    from nvsaug.mask import MASK_NAME, read_dataset_mask

    keep = read_dataset_mask(ds_root, src.width, src.height)
    if keep is not None:  # a training pixel is used only when none of its source pixels is masked
        if (W, H) != (src.width, src.height):
            keep = cv2.resize(keep.astype(np.float32), (W, H), interpolation=cv2.INTER_AREA) > 0.999
        p = min(conf.patch_size, H, W)
        c = np.pad((~keep).astype(np.int64).cumsum(0).cumsum(1), ((1, 0), (1, 0)))
        vv, uu = np.nonzero((c[p:, p:] - c[:-p, p:] - c[p:, :-p] + c[:-p, :-p]) == 0)
        if not keep.any() or (conf.robust and len(vv) == 0):
            raise DatasetError(ds_root / MASK_NAME, f"leaves no {'pixel' if not keep.any() else f'{p}x{p} patch'} "
                               "to train on; fix the mask (0 = masked, 255 = use) or delete it")
        valid_pix = torch.from_numpy(np.flatnonzero(keep.ravel())).to(device)
        valid_patch = torch.from_numpy(vv * W + uu).to(device)
    obs, obs_dirs, obs_zs = None, None, None
    sparse = Path(recon_or_dataset) / "sparse"
    if (conf.depth_weight > 0 or conf.free_space_weight > 0) and sparse.is_dir():
        obs = read_keypoint_depths(sparse, list(ds.poses.images), T, cam, box.centre, box.scale, device=device)
        if obs is not None:
            keep = torch.as_tensor(np.isin(obs.image.cpu().numpy(), tr), device=obs.image.device)
            obs = obs.select(keep)
            dc = camera_dirs(cam, obs.u.cpu().numpy(), obs.v.cpu().numpy())
            nrm = np.linalg.norm(dc, axis=-1, keepdims=True)
            obs_dirs = torch.from_numpy(dc / nrm).float().to(device)
            obs_zs = torch.from_numpy(1.0 / nrm[:, 0]).float().to(device)
            if len(obs) == 0:
                obs = obs_dirs = obs_zs = None
    return TrainData(
        names=list(ds.poses.images), images=torch.from_numpy(np.stack(imgs)), camera=cam, source_camera=src,
        R_wc=torch.from_numpy(T[:, :3, :3]).float().to(device),
        centres_n=torch.from_numpy((T[:, :3, 3] - box.centre) / box.scale).float().to(device), T_wc=T,
        dirs_cam=torch.from_numpy(dirs / norm).float().to(device), z_scale=torch.from_numpy(1.0 / norm[..., 0]).float().to(device),
        train_idx=tr, eval_idx=ev, box=box, depth_obs=obs, depth_dirs_cam=obs_dirs, depth_z_scale=obs_zs,
        valid_pix=valid_pix, valid_patch=valid_patch)


# ----------------------------------------------------------------------------------------------------------
# Trainer
# ----------------------------------------------------------------------------------------------------------


def _step_gen(seed: int, step: int, device) -> torch.Generator:
    g = torch.Generator(device=device)
    g.manual_seed(int(seed) * 1_000_003 + int(step))
    return g


def _save(path: Path, obj: dict) -> None:
    from nvsaug.files import torch_save_atomic

    torch_save_atomic(obj, path)


#: finest-level bounds (cells across the contracted grid) and the value without keypoint depths
FINEST_RESOLUTION_RANGE = (512, 8192)
FINEST_RESOLUTION_DEFAULT = 4096


def finest_resolution(fx: float, ranges_n: torch.Tensor | None) -> int:
    """The hash grid's finest resolution ``N = 8·f_x / t̃``, clipped to :data:`FINEST_RESOLUTION_RANGE`.

    The grid spans the contracted cube, 4 normalised units (``u = (contract(x) + 2)/4``), and a training pixel at
    the median keypoint range ``t̃`` (normalised) is ``t̃/f_x`` wide: the finest cell is half a training pixel there
    (two samples per pixel). A fixed 512 made the cell 2–3 training pixels on the synthetic basin and pillar: 3-min
    demo fields rendered held-out views at 0.22× the truth's sharpness (variance of the Laplacian), and 0.35× at
    4096, with the same PSNR.
    """
    lo, hi = FINEST_RESOLUTION_RANGE
    if ranges_n is None or len(ranges_n) == 0:
        return FINEST_RESOLUTION_DEFAULT
    t = float(ranges_n.float().median())
    return int(np.clip(round(8.0 * fx / max(t, 1e-6)), lo, hi))


class Trainer:
    def __init__(self, conf: FieldConfig, data: TrainData, device: torch.device, resolution_from_data: bool = False):
        #: the finest level was derived from the data (``max_resolution=None``), not given; stored in the checkpoint
        self.resolution_from_data = resolution_from_data or conf.max_resolution is None
        if conf.max_resolution is None:
            obs = data.depth_obs
            conf = replace(conf, max_resolution=finest_resolution(data.camera.fx, obs.t if obs is not None else None))
        self.conf, self.data, self.device = conf, data, device
        torch.manual_seed(conf.seed)
        self.model = FieldModel(conf, len(data.names), data.box).to(device)
        self.model.trained_images[torch.as_tensor(data.train_idx, dtype=torch.long)] = True
        tr = torch.as_tensor(data.train_idx, dtype=torch.long, device=device)
        cam = data.camera.covering_pinhole()       # a distorted lens sees more than its K: frustum of all its rays
        self.seen_share = self.model.grid.mark_seen(data.R_wc[tr], data.centres_n[tr], cam.fx, cam.fy, cam.cx, cam.cy,
                                                    cam.width, cam.height)
        f = self.model.field
        medium = [f.medium_attn, f.medium_bs, f.medium_colour] if conf.water_medium else []
        if conf.water_medium:
            with torch.no_grad():
                b_inf = torch.as_tensor(estimate_veiling_light(data.images, data.depth_obs), device=device)
                f.medium_colour.copy_(torch.logit(b_inf.float().clamp(0.02, 0.98)))
                s0 = torch.tensor(float(conf.medium_init_sigma), device=device)
                f.medium_attn.fill_(float(torch.log(torch.expm1(s0))))
                f.medium_bs.fill_(float(torch.log(torch.expm1(s0))))
        if f.exposure is not None:
            medium = medium + [f.exposure.weight]
        if f.lamp is not None:
            medium = medium + [f.lamp.ambient, f.lamp.power, f.lamp.spot_knots]
            with torch.no_grad():
                ref = conf.lamp_ref_m
                if ref is None and data.depth_obs is not None and len(data.depth_obs):
                    ref = float(data.depth_obs.t.median()) * data.box.scale
                f.lamp.ref_m.fill_(float(ref) if ref and ref > 0 else 1.0)
                self.lamp_estimate = (estimate_lamp_share(data.images, data.depth_obs, data.box.scale, conf.lamp_gamma)
                                      if conf.lamp_share_init is None else None)
                self.lamp_start = start_share(conf.lamp_share_init, self.lamp_estimate)
                f.lamp.set_share(self.lamp_start)
        ids = {id(p) for p in medium}
        groups = [{"params": [p for p in self.model.parameters() if id(p) not in ids], "lr": conf.lr, "base_lr": conf.lr}]
        if medium:
            groups.append({"params": medium, "lr": conf.medium_lr, "base_lr": conf.medium_lr, "medium": True})
        self.opt = torch.optim.Adam(groups, lr=conf.lr, eps=1e-15, betas=(0.9, 0.99))
        self.robust = RobustLoss(conf.patch_size, conf.robust_quantile, conf.robust_patch_inlier).to(device)
        self.step = 0
        self.elapsed = 0.0
        self.images_f = data.images.to(device)   # uint8, converted per batch

    # -- state ---------------------------------------------------------------------------------------------
    def state(self) -> dict:
        return {"step": self.step, "elapsed": self.elapsed, "model": self.model.state_dict(),
                "opt": self.opt.state_dict(), "robust": self.robust.state_dict(), "config": self.conf.to_dict(),
                "box": self.data.box.to_dict(), "n_images": len(self.data.names),
                "max_resolution_from_data": self.resolution_from_data}

    def load_state(self, st: dict) -> None:
        self.model.load_state_dict(st["model"])
        self.opt.load_state_dict(st["opt"])
        self.robust.load_state_dict(st["robust"])
        self.step, self.elapsed = int(st["step"]), float(st["elapsed"])

    # -- batches -------------------------------------------------------------------------------------------
    def sample_batch(self, gen: torch.Generator, patches: bool):
        c, d = self.conf, self.data
        H, W = d.images.shape[1:3]
        tr = torch.as_tensor(d.train_idx, dtype=torch.long, device=self.device)
        if patches:
            p = min(c.patch_size, H, W)
            n = max(1, c.rays_per_batch // (p * p))
            img = tr[torch.randint(0, len(tr), (n,), generator=gen, device=self.device)]
            if d.valid_patch is not None:  # static-overlay mask: only patches without a masked pixel
                k = d.valid_patch[torch.randint(0, len(d.valid_patch), (n,), generator=gen, device=self.device)]
                v0, u0 = k // W, k % W
            else:
                v0 = torch.randint(0, H - p + 1, (n,), generator=gen, device=self.device)
                u0 = torch.randint(0, W - p + 1, (n,), generator=gen, device=self.device)
            dv, du = torch.meshgrid(torch.arange(p, device=self.device), torch.arange(p, device=self.device), indexing="ij")
            v = (v0[:, None, None] + dv[None]).reshape(-1)
            u = (u0[:, None, None] + du[None]).reshape(-1)
            img = img[:, None].expand(n, p * p).reshape(-1)
        else:
            n = c.rays_per_batch
            img = tr[torch.randint(0, len(tr), (n,), generator=gen, device=self.device)]
            if d.valid_pix is not None:  # static-overlay mask: only unmasked pixels
                k = d.valid_pix[torch.randint(0, len(d.valid_pix), (n,), generator=gen, device=self.device)]
                v, u = k // W, k % W
            else:
                v = torch.randint(0, H, (n,), generator=gen, device=self.device)
                u = torch.randint(0, W, (n,), generator=gen, device=self.device)
        dirs = torch.einsum("nij,nj->ni", d.R_wc[img], d.dirs_cam[v, u])
        rays = RayBundle(d.centres_n[img], dirs.contiguous(), d.z_scale[v, u], img)
        target = self.images_f[img, v, u].float() / 255.0
        return rays, target

    def sample_depth_rays(self, gen: torch.Generator) -> tuple[RayBundle, torch.Tensor, torch.Tensor] | None:
        """Rays through ``depth_rays_share·rays_per_batch`` random keypoints: (rays, target rgb, t*)."""
        c, d = self.conf, self.data
        if d.depth_obs is None:
            return None
        n = max(1, int(c.rays_per_batch * c.depth_rays_share))
        k = torch.randint(0, len(d.depth_obs), (n,), generator=gen, device=self.device)
        img = d.depth_obs.image[k]
        dirs = torch.einsum("nij,nj->ni", d.R_wc[img], d.depth_dirs_cam[k])
        rays = RayBundle(d.centres_n[img], dirs.contiguous(), d.depth_z_scale[k], img)
        H, W = d.images.shape[1:3]
        vi = d.depth_obs.v[k].round().long().clamp(0, H - 1)
        ui = d.depth_obs.u[k].round().long().clamp(0, W - 1)
        return rays, self.images_f[img, vi, ui].float() / 255.0, d.depth_obs.t[k]

    def free_space_points(self, rays: RayBundle, t_star: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """One uniform point per keypoint ray on ``[near, (1 − margin)·t*]`` (normalised world)."""
        c = self.conf
        near = c.near_m / self.data.box.scale
        hi = ((1 - c.free_space_margin) * t_star).clamp_min(near)
        t = near + torch.rand(t_star.shape, generator=gen, device=self.device) * (hi - near)
        return rays.origins + rays.dirs * t[:, None]

    def lr_at(self, frac: float) -> float:
        c = self.conf
        return c.lr * (c.lr_final / c.lr) ** min(max(frac, 0.0), 1.0)

    # -- one step ----------------------------------------------------------------------------------------------
    def train_step(self) -> dict:
        c = self.conf
        gen = _step_gen(c.seed, self.step, self.device)
        warm = self.step < c.grid_warmup_steps
        every = max(1, c.grid_update_every // 2) if warm else c.grid_update_every
        if self.step % every == 0:
            self.model.grid.update(self.model.density_u, gen, all_cells=warm, dt_min=self.model.dt_min)
        use_robust = c.robust and self.step >= c.robust_start
        rays, target = self.sample_batch(gen, patches=c.robust)
        dep = self.sample_depth_rays(gen) if (c.depth_weight > 0 or c.free_space_weight > 0) else None
        n_main = rays.origins.shape[0]
        if dep is not None:
            drays, dtarget, t_star = dep
            rays = RayBundle(torch.cat([rays.origins, drays.origins]), torch.cat([rays.dirs, drays.dirs]),
                             torch.cat([rays.z_scale, drays.z_scale]), torch.cat([rays.image_idx, drays.image_idx]))
        full = self.model.render(rays, gen)
        out = {k: (v[:n_main] if torch.is_tensor(v) and v.dim() and v.shape[0] == rays.origins.shape[0] else v)
               for k, v in full.items()}
        if use_robust:
            loss, w = self.robust(out["rgb"], target)
            inlier = float(w.mean())
        else:
            loss = ((out["rgb"] - target) ** 2).mean()
            inlier = 1.0
        if c.distortion_weight > 0:
            loss = loss + c.distortion_weight * distortion_loss(out["weights"], out["t0"], out["t1"])
        depth_l = free_l = open_l = 0.0
        if c.water_medium and c.open_water_weight > 0:
            ol = beyond_box_weight(out["weights"], out["t0"], out["t1"], rays.origins[:n_main], rays.dirs[:n_main])
            loss, open_l = loss + c.open_water_weight * ol, float(ol.detach())
        if full["lamp_logit"] is not None and c.lamp_local_weight > 0:
            loss = loss + c.lamp_local_weight * lamp_share_prior(full["weights"], full["lamp_logit"])
        if dep is not None:
            loss = loss + ((full["rgb"][n_main:] - dtarget) ** 2).mean() * (len(t_star) / n_main)
            if c.depth_weight > 0:
                dl = keypoint_depth_loss(full["weights"][n_main:], full["t0"][n_main:], full["t1"][n_main:], t_star,
                                         c.depth_band_rel)
                loss, depth_l = loss + c.depth_weight * dl, float(dl.detach())
            if c.free_space_weight > 0:
                sig = self.model.field.density(self.free_space_points(drays, t_star, gen))
                fl = free_space_loss(sig, c.free_space_step_m / self.data.box.scale)
                loss, free_l = loss + c.free_space_weight * fl, float(fl.detach())
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        with torch.no_grad():
            mse_v = float(((out["rgb"] - target) ** 2).mean())
        self.step += 1
        return {"loss": float(loss.detach()), "psnr": psnr_from_mse(mse_v), "n_coarse": full["n_coarse"],
                "n_fine": full["n_fine"], "inlier": inlier, "depth_loss": depth_l, "free_space_loss": free_l,
                "open_water_weight": open_l}

    @torch.no_grad()
    def evaluate(self, max_width: int | None = None, metrics=("psnr",)) -> dict:
        import cv2

        d = self.data
        if len(d.eval_idx) == 0:
            return {}
        cam = d.camera
        if max_width and cam.width > max_width:
            h = max(1, int(round(cam.height * max_width / cam.width)))
            cam = cam.scaled(max_width, h)
        dirs = camera_dirs_grid(cam)
        norm = np.linalg.norm(dirs, axis=-1, keepdims=True)
        dc = torch.from_numpy(dirs / norm).float().to(self.device)
        zs = torch.from_numpy(1 / norm[..., 0]).float().to(self.device)
        ps, ss = [], []
        for i in d.eval_idx:
            gt = d.images[i].numpy()
            if gt.shape[1] != cam.width:
                gt = cv2.resize(gt, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
            r = self.model.render_image(d.R_wc[i], d.centres_n[i], dc, zs, None)
            pred = r["rgb"].clamp(0, 1).cpu().numpy()
            gtf = gt.astype(np.float32) / 255
            ps.append(psnr_from_mse(float(((pred - gtf) ** 2).mean())))
            if "ssim" in metrics:
                from skimage.metrics import structural_similarity

                ss.append(float(structural_similarity(gtf, pred, channel_axis=2, data_range=1.0)))
        out = {"eval_psnr": float(np.mean(ps)), "eval_images": int(len(ps)), "eval_width": cam.width}
        if ss:
            out["eval_ssim"] = float(np.mean(ss))
        return out


def _latest_checkpoint(out: Path) -> Path | None:
    cks = sorted((out / CKPT_DIR).glob("step_*.pt"))
    return cks[-1] if cks else None


def train_field(conf: FieldConfig, recon_or_dataset: Path, out: Path, resume: bool = False,
                progress: bool = True) -> Path:
    """Train a field on a RECON (or dataset) folder into ``out``; returns ``out/field.pt``.

    Skips the work if ``out/field.pt`` exists and has reached ``conf.max_iters`` (with ``--iters``);
    ``resume`` continues from the latest checkpoint (or the final one, to train further).
    """
    from nvsaug.files import torch_load

    out = Path(out)
    final = out / FINAL
    out.mkdir(parents=True, exist_ok=True)
    device = resolve_device(conf.device)
    if device.type == "cpu":
        torch.set_num_threads(max(1, conf.threads))
    start_state = None
    if resume:
        ck = _latest_checkpoint(out)
        cands = [p for p in (ck, final if final.is_file() else None) if p is not None]
        if cands:
            states = [torch_load(p, device, "field checkpoint", "start without --resume") for p in cands]
            start_state = max(states, key=lambda s: s["step"])
    elif final.is_file() and conf.minutes is None:
        st = torch_load(final, "cpu", "field checkpoint", "remove it or pick another --out")
        # max_resolution=None asks for the level derived from the data: a field built at a given level is not that
        auto = {"max_resolution": st["config"].get("max_resolution")} if conf.max_resolution is None else {}
        derived_ok = conf.max_resolution is not None or bool(st.get("max_resolution_from_data", False))
        if (st["step"] >= conf.max_iters and derived_ok
                and st["config"] == {**conf.to_dict(), "device": st["config"]["device"], **auto}):
            return final
    box = SceneBox.from_dict(start_state["box"]) if start_state else None
    from_data = False
    if start_state is not None and "exposure" not in start_state["config"]:   # written before the exposure model
        conf = replace(conf, exposure=False)
    if start_state is not None and conf.max_resolution is None:   # resume the grid it was built with
        from_data = bool(start_state.get("max_resolution_from_data", False))
        conf = replace(conf, max_resolution=start_state["config"].get("max_resolution"))
    data = load_data(recon_or_dataset, conf, device, box)
    trainer = Trainer(conf, data, device, resolution_from_data=from_data)
    if start_state is not None:
        trainer.load_state(start_state)
    if not resume:
        for old in [*(out / CKPT_DIR).glob("step_*.pt"), *(out / SNAP_DIR).glob("min_*.pt")]:
            old.unlink()
        (out / "train_log.jsonl").unlink(missing_ok=True)
    atomic_write_json(out / "config.json", {
        "config": trainer.conf.to_dict(), "box": data.box.to_dict(), "source_camera": data.source_camera.__dict__,
        "train_camera": data.camera.__dict__, "images": data.names, "train": [data.names[i] for i in data.train_idx],
        "eval": [data.names[i] for i in data.eval_idx],
        "train_poses": [np.round(data.T_wc[i], 9).tolist() for i in data.train_idx],
        "input": str(recon_or_dataset), "fused_kernel":
        bool(trainer.model.field.grid.fused_active)})
    _run(trainer, out, progress)
    return final


def _run(trainer: Trainer, out: Path, progress: bool) -> None:
    from tqdm import tqdm

    c = trainer.conf
    budget = c.minutes * 60.0 if c.minutes is not None else None
    total = None if budget is not None else c.max_iters
    bar = tqdm(total=total, initial=trainer.step, disable=not progress, unit="it", dynamic_ncols=True,
               desc="train-field")
    log = open(out / "train_log.jsonl", "a")
    last_eval = {}
    marks = sorted(float(m) for m in c.snapshot_minutes)
    t_last, s_last = time.perf_counter(), trainer.step
    try:
        while True:
            if budget is not None and trainer.elapsed >= budget:
                break
            if budget is None and trainer.step >= c.max_iters:
                break
            frac = trainer.elapsed / budget if budget is not None else trainer.step / max(1, c.max_iters)
            for g in trainer.opt.param_groups:
                frozen = g.get("medium") and trainer.step < c.medium_start
                g["lr"] = 0.0 if frozen else trainer.lr_at(frac) * g.get("base_lr", c.lr) / c.lr
            t0 = time.perf_counter()
            stats = trainer.train_step()
            trainer.elapsed += time.perf_counter() - t0
            s = trainer.step
            if c.eval_every and (s % c.eval_every == 0):
                last_eval = trainer.evaluate(c.eval_max_width)
            if s % 10 == 0 or s == 1 or last_eval:
                now = time.perf_counter()
                rate = (s - s_last) / max(now - t_last, 1e-9)
                t_last, s_last = now, s
                rec = {"step": s, **stats, "it_s": rate, "elapsed": trainer.elapsed, **last_eval}
                log.write(json.dumps(rec) + "\n")
                log.flush()
                post = {"loss": f"{stats['loss']:.4f}", "psnr": f"{stats['psnr']:.1f}"}
                if "eval_psnr" in last_eval:
                    post["eval"] = f"{last_eval['eval_psnr']:.1f}"
                bar.set_postfix(post)
                last_eval = {}
            bar.update(1)
            while marks and trainer.elapsed >= marks[0] * 60.0:
                snap = out / SNAP_DIR / f"min_{marks.pop(0):g}.pt"
                if not snap.is_file():
                    _save(snap, trainer.state())
            if c.checkpoint_every and s % c.checkpoint_every == 0:
                _save(out / CKPT_DIR / f"step_{s:07d}.pt", trainer.state())
                cks = sorted((out / CKPT_DIR).glob("step_*.pt"))
                for old in cks[: max(0, len(cks) - c.keep_checkpoints)]:
                    old.unlink()
    finally:
        bar.close()
        log.close()
    _save(out / FINAL, trainer.state())
    ev = trainer.evaluate(c.final_eval_width, metrics=("psnr", "ssim"))
    f = trainer.model.field
    learned = {"lamp": {**f.lamp.summary(), "start_share": trainer.lamp_start,
                        "track_estimate": trainer.lamp_estimate}} if f.lamp is not None else {}
    if f.water_medium:
        learned["medium"] = {k: v.detach().cpu().tolist() for k, v in zip(("attn_per_m", "backscatter_per_m", "colour"),
                                                                          f.medium())}
    atomic_write_json(out / "eval.json", {"step": trainer.step, "elapsed_s": trainer.elapsed, **ev, **learned})


def run(conf, recon: Path | str, out: Path | str, resume: bool = False, overwrite: bool = False,
                progress: bool = True) -> Path:
    """Train a field on RECON (or a dataset) into ``out``; → ``out``. Skips when ``out`` is this run.

    ``resume`` continues training in ``out`` itself (from its latest checkpoint)."""
    from nvsaug import stage

    ds_root, ply = find_inputs(Path(recon))
    config = {k: v for k, v in conf.to_dict().items() if k not in ("threads",)}
    inputs = {"dataset": ds_root, "points": ply}
    out = Path(out)
    if resume:
        fp = stage.fingerprint(config, inputs)
        if not stage.is_finished(out, fp):
            (out / stage.MARKER).unlink(missing_ok=True)
            train_field(conf, Path(recon), out, resume=True, progress=progress)
            stage.mark(out, "train-field", fp, config, inputs)
        return out
    return stage.run("train-field", out, config, inputs,
                     lambda dst: train_field(conf, Path(recon), dst, progress=progress), overwrite=overwrite)
