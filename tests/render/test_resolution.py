"""The hash grid's finest level is set from the data: half a training pixel at the median keypoint range."""

import json

import pytest
import torch

from nvsaug.errors import ConfigError
from nvsaug.render.trainer import FINEST_RESOLUTION_DEFAULT, FINEST_RESOLUTION_RANGE, finest_resolution

from .conftest import tiny_conf


def test_finest_cell_is_half_a_training_pixel_at_the_median_range():
    fx = 228.5
    t = torch.tensor([0.40, 0.54, 0.60, 0.54, 2.0])        # normalised ranges, median 0.54
    n = finest_resolution(fx, t)
    assert n == round(8 * fx / 0.54)                        # 3385: 4 units across the grid / (0.54 / fx / 2)
    cell_px = (4.0 / n) / (0.54 / fx)                       # the finest cell in training pixels at that range
    assert cell_px == pytest.approx(0.5, rel=1e-3)
    assert abs(finest_resolution(fx, 2 * t) - n / 2) <= 1    # twice as far: half the resolution
    lo, hi = FINEST_RESOLUTION_RANGE
    assert finest_resolution(fx, torch.tensor([100.0])) == lo
    assert finest_resolution(fx, torch.tensor([1e-4])) == hi
    assert finest_resolution(fx, None) == FINEST_RESOLUTION_DEFAULT


def test_a_field_trained_with_auto_resolution_stores_it_and_reruns_as_done(toy_scene, tmp_path):
    from nvsaug.render.api import load_field, train_field
    from nvsaug.render.field import Field

    conf = tiny_conf(max_resolution=None, max_iters=3)
    out = tmp_path / "F"
    final = train_field(conf, toy_scene, out, progress=False)
    stored = json.loads((out / "config.json").read_text())["config"]["max_resolution"]
    assert stored == FINEST_RESOLUTION_DEFAULT              # the toy dataset has no keypoints: the default
    r = load_field(out, device="cpu")
    assert int(r.model.field.grid.res[-1]) == stored
    before = final.stat().st_mtime_ns
    assert train_field(conf, toy_scene, out, progress=False) == final   # unchanged inputs: nothing to do
    assert final.stat().st_mtime_ns == before
    with pytest.raises(ConfigError, match="max_resolution"):
        Field(conf, n_images=3)


def test_resume_keeps_the_resolution_the_grid_was_built_with(toy_scene, tmp_path):

    from nvsaug.render.api import load_field, train_field

    out = tmp_path / "F"
    train_field(tiny_conf(max_resolution=200, max_iters=2), toy_scene, out, progress=False)
    train_field(tiny_conf(max_resolution=None, max_iters=4), toy_scene, out, resume=True, progress=False)
    assert json.loads((out / "config.json").read_text())["config"]["max_resolution"] == 200
    assert torch.load(out / "field.pt", weights_only=True)["step"] == 4
    assert int(load_field(out, device="cpu").model.field.grid.res[-1]) == 200


def test_a_field_built_at_a_given_level_is_retrained_when_the_level_is_left_to_the_data(toy_scene, tmp_path):
    from nvsaug.render.api import train_field

    out = tmp_path / "F"
    train_field(tiny_conf(max_resolution=200, max_iters=2), toy_scene, out, progress=False)
    assert torch.load(out / "field.pt", weights_only=True)["max_resolution_from_data"] is False
    train_field(tiny_conf(max_resolution=None, max_iters=2), toy_scene, out, progress=False)   # not "done": retrain
    st = torch.load(out / "field.pt", weights_only=True)
    assert st["config"]["max_resolution"] == FINEST_RESOLUTION_DEFAULT and st["max_resolution_from_data"] is True
    before = (out / "field.pt").stat().st_mtime_ns
    train_field(tiny_conf(max_resolution=None, max_iters=2), toy_scene, out, progress=False)   # now it is done
    assert (out / "field.pt").stat().st_mtime_ns == before
