"""Pose prediction with optional MC dropout (the API the EKF consumes; keep it stable).

MC dropout (Kendall & Cipolla 2016): the backbone (+FC, +LSTM) runs once per image; only dropout + the
two regressors are resampled ``mc_samples`` times on that feature. With ``mc_samples = N > 0``:

- ``position``         = mean of the N de-normalised positions (world metres);
- ``position_std``     = their per-axis standard deviation (ddof 0, metres);
- ``quat``             = normalised mean of the N unit quaternions, each sign-aligned with the
                         dropout-free prediction, canonical (``qw ≥ 0``);
- ``rotation_std_rad`` = per-axis std of ``δ_i = rotvec(q̄* ⊗ q_i)`` (right/body-frame perturbation,
                         ``q_i = q̄ ⊗ exp(δ_i)``), radians.

With ``mc_samples = 0`` the dropout-free prediction is returned and both stds are ``None``.
``seconds_per_image`` = wall time of preprocessing + forward passes (images already decoded) / N.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from nvsaug.errors import ConfigError
from nvsaug.dataset import Dataset
from nvsaug.geometry import quat_canonical, quat_conjugate, quat_multiply, quat_to_rotvec


@dataclass
class PosePrediction:
    images: list[str]
    t_ns: np.ndarray                      # (N,)
    position: np.ndarray                  # (N,3) mean prediction, world metres
    quat: np.ndarray                      # (N,4) mean (canonical, scalar-first)
    position_std: np.ndarray | None       # (N,3) MC-dropout std (None if mc_samples == 0)
    rotation_std_rad: np.ndarray | None   # (N,3) std of the rotation-vector deviations about the mean
    seconds_per_image: float


def _mc_summary(p_s: np.ndarray, q_s: np.ndarray, q_ref: np.ndarray):
    """p_s (S,B,3), q_s (S,B,4) unit, q_ref (B,4) → means and stds as documented above."""
    sign = np.sign(np.einsum("sbk,bk->sb", q_s, q_ref))
    sign[sign == 0] = 1.0
    q_al = q_s * sign[..., None]
    q_mean = quat_canonical(q_al.mean(0))
    dev = quat_multiply(quat_conjugate(q_mean)[None], q_al)          # q̄* ⊗ q_i
    rv = quat_to_rotvec(quat_canonical(dev))
    return p_s.mean(0), p_s.std(0), q_mean, rv.std(0)


@torch.no_grad()
def predict_arrays(model, conf, norm, images_u8: np.ndarray, mc_samples: int = 0, batch_size: int = 32,
                   device: torch.device | None = None):
    """Core loop on decoded images (N,S,S,3) uint8 → (position, quat, position_std, rotation_std, seconds)."""
    from nvsaug.trainers.data import to_input_tensor

    device = device or next(model.parameters()).device
    model.eval()
    P, Q, PS, RS = [], [], [], []
    t0 = time.perf_counter()
    for i in range(0, len(images_u8), batch_size):
        x = to_input_tensor(images_u8[i:i + batch_size], conf.colour).to(device)
        z = model.encode(x)
        p_n, q = model.head(z, mc=False)
        p = norm.denormalize(p_n.double().cpu().numpy())
        q = quat_canonical(q.double().cpu().numpy())
        if mc_samples > 0:
            b = z.shape[0]
            zz = z.unsqueeze(0).expand(mc_samples, *z.shape).reshape(mc_samples * b, *z.shape[1:])
            ps_n, qs = model.head(zz, mc=True)
            ps = norm.denormalize(ps_n.double().cpu().numpy().reshape(mc_samples, b, 3))
            qs = qs.double().cpu().numpy().reshape(mc_samples, b, 4)
            qs = qs / np.linalg.norm(qs, axis=-1, keepdims=True)
            p, pstd, q, rstd = _mc_summary(ps, qs, q)
            PS.append(pstd)
            RS.append(rstd)
        P.append(p)
        Q.append(q)
    if device.type == "cuda":
        torch.cuda.synchronize()
    secs = time.perf_counter() - t0
    cat = lambda xs: np.concatenate(xs) if xs else None  # noqa: E731
    return cat(P), cat(Q), cat(PS), cat(RS), secs


def predict(model_dir: Path, dataset: Dataset, mc_samples: int = 0, device: str = "auto",
            batch_size: int = 32) -> PosePrediction:
    """Predict every row of ``dataset.poses`` with the model in ``model_dir`` (folder or ``model.pt``)."""
    from nvsaug.trainers.checkpoint import load_model, resolve_device
    from nvsaug.trainers.data import load_images

    if mc_samples < 0:
        raise ConfigError(f"mc_samples must be >= 0, got {mc_samples}")
    dev = resolve_device(device)
    model, conf, norm = load_model(model_dir, dev)
    poses = dataset.poses
    imgs = load_images([dataset.image_path(n) for n in poses.images], conf.image_size, progress=True)
    p, q, ps, rs, secs = predict_arrays(model, conf, norm, imgs, mc_samples, batch_size, dev)
    return PosePrediction(list(poses.images), poses.t_ns.copy(), p, q, ps, rs, secs / max(len(imgs), 1))
