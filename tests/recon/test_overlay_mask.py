"""``nvsaug recon`` on a run with a burned-in clock and a fixed occluder: SIFT runs with the dataset's
static-overlay mask (COLMAP ``camera_mask_path``), so no keypoint lies in the masked region."""

from __future__ import annotations

import cv2
import numpy as np

from nvsaug.mask import MASK_NAME, read_dataset_mask
from nvsaug.recon.pipeline import ReconConfig, load_report, main


def test_recon_extracts_no_features_in_the_mask(overlay_dataset, tmp_path):
    import pycolmap

    keep = read_dataset_mask(overlay_dataset, 320, 240)
    assert keep is not None and (~keep).mean() > 0.05
    out = main(ReconConfig(num_threads=2, min_registered=0.5), overlay_dataset, tmp_path / "recon")
    rep = load_report(out)
    assert rep["steps"]["features"]["mask"] == MASK_NAME
    assert rep["registered"] >= 0.8 * rep["images_used"]
    n_kp = n_in_mask = 0
    with pycolmap.Database.open(out / "work" / "database.db") as db:
        for im in db.read_all_images():
            kp = db.read_keypoints(im.image_id)[:, :2]
            u = np.clip(np.floor(kp[:, 0]).astype(int), 0, 319)
            v = np.clip(np.floor(kp[:, 1]).astype(int), 0, 239)
            n_kp += len(kp)
            n_in_mask += int((~keep[v, u]).sum())
    assert n_kp > 1000 and n_in_mask == 0, (n_kp, n_in_mask)
    # the recon's dataset carries the mask on to train-field
    assert np.array_equal(cv2.imread(str(out / "dataset" / MASK_NAME), 0),
                          cv2.imread(str(overlay_dataset / MASK_NAME), 0))
