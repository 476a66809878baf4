"""Accuracy of aligned SfM poses against true poses (synthetic runs' ``gt_camera_poses.csv``).

Errors per image present in both: centre ``‖c − ĉ‖`` (metres) and orientation ``θ = 2·atan2(‖v‖, |r|)``
with ``(r, v) = q ⊗ q̂*`` (degrees, :func:`nvsaug.geometry.quat_angle_deg`).

Alignment floor: the Sim3 is fitted to the dataset's USBL/altimeter centres, so a bias common to them — their
mean error over the registered frames ``‖mean_i(c_i^usbl − c_i^true)‖`` — passes into every aligned centre and
no alignment can remove it; it shrinks like σ_usbl/√(number of fixes), i.e. with the run's length.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nvsaug.errors import NvsaugError
from nvsaug.dataset import Poses, read_poses_csv
from nvsaug.geometry import quat_angle_deg


def pose_errors(est: Poses, truth: Poses) -> dict:
    """Median / RMSE / max centre (m) and orientation (deg) errors over the images both tables share."""
    ti = truth.index()
    common = [i for i, n in enumerate(est.images) if n in ti]
    if not common:
        raise NvsaugError("no image name in common between the estimated and the true poses")
    j = [ti[est.images[i]] for i in common]
    dp = np.linalg.norm(est.positions[common] - truth.positions[j], axis=1)
    da = quat_angle_deg(est.quats[common], truth.quats[j])

    def s(x):
        return {"median": float(np.median(x)), "rmse": float(np.sqrt(np.mean(x ** 2))), "max": float(x.max())}

    return {"num_images": len(common), "position_m": s(dp), "orientation_deg": s(da)}


def recon_errors(recon: Path | str, truth_csv: Path | str) -> dict:
    """:func:`pose_errors` of ``RECON/dataset/poses.csv`` against a true-pose table."""
    return pose_errors(read_poses_csv(Path(recon) / "dataset" / "poses.csv"), read_poses_csv(truth_csv))


def usbl_mean_error(src: Poses, truth: Poses, names: list[str]) -> float:
    """``‖mean(c_src − c_true)‖`` (metres) over ``names``: the translation floor of an alignment fitted to ``src``."""
    si, ti = src.index(), truth.index()
    d = src.positions[[si[n] for n in names]] - truth.positions[[ti[n] for n in names]]
    return float(np.linalg.norm(d.mean(axis=0)))
