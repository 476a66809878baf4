"""``train-field`` with a dataset's static-overlay mask (``images_mask.png``): no training ray goes through a
masked pixel, for single rays and for the robust loss's patches."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from nvsaug.dataset import DatasetError, read_dataset
from nvsaug.mask import MASK_NAME, write_mask
from nvsaug.render.trainer import Trainer, _step_gen, load_data

from .conftest import tiny_conf


@pytest.mark.parametrize("robust", [False, True])
def test_sample_batch_never_draws_masked_pixels(toy_scene, tmp_path, robust):
    ds = tmp_path / "ds"
    shutil.copytree(toy_scene, ds)
    cam = read_dataset(ds).meta.camera
    keep = np.ones((cam.height, cam.width), bool)
    keep[:6, :12] = False             # a clock box
    keep[-9:, -10:] = False           # a vehicle part
    write_mask(ds / MASK_NAME, keep)
    conf = tiny_conf(robust=robust, patch_size=4)
    data = load_data(ds, conf, torch.device("cpu"))
    assert data.valid_pix is not None and len(data.valid_pix) == keep.sum()
    tr = Trainer(conf, data, torch.device("cpu"))
    marker = torch.zeros_like(tr.images_f)
    marker[:, torch.from_numpy(~keep)] = 255      # masked pixels are white, every other one black
    tr.images_f = marker
    for step in range(20):
        _, target = tr.sample_batch(_step_gen(0, step, torch.device("cpu")), patches=robust)
        assert float(target.max()) == 0.0


def test_mask_that_leaves_nothing_is_refused(toy_scene, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(toy_scene, ds)
    cam = read_dataset(ds).meta.camera
    keep = np.zeros((cam.height, cam.width), bool)
    keep[::4, ::4] = True              # no 8x8 patch is clear
    write_mask(ds / MASK_NAME, keep)
    with pytest.raises(DatasetError, match=MASK_NAME):
        load_data(ds, tiny_conf(robust=True, patch_size=8), torch.device("cpu"))
