"""End to end: a tiny field overfits a tiny analytic scene; load_field renders any pose; CLI; inputs."""

import json

import numpy as np
import pytest

from nvsaug.dataset import DatasetError, read_dataset
from nvsaug.geometry import look_at
from nvsaug.render.api import RenderOutput, load_field
from tests.toys.toyscene import render_pose


def _psnr(a, b):
    return -10 * np.log10(np.mean((a - b) ** 2))


def test_tiny_field_overfits_tiny_scene(tiny_field, toy_scene):
    ds = read_dataset(toy_scene)
    r = load_field(tiny_field, device="cpu")
    assert len(r.digest) == 64 and r.camera.width == 32
    ps, derr = [], []
    for k in (0, 5, 9):
        T = ds.poses.matrices()[k]
        out = r.render(T, ds.meta.camera, appearance=k)
        gt, gd = render_pose(T, ds.meta.camera)
        ps.append(_psnr(out.rgb, gt))
        derr.append(np.median(np.abs(out.depth - gd) / gd))
    # mean colour baseline is ≈ 12 dB on this scene
    assert np.mean(ps) > 24.0, ps
    assert np.mean(derr) < 0.15, derr


def test_render_api_shapes_and_novel_pose(tiny_field, toy_scene):
    ds = read_dataset(toy_scene)
    r = load_field(tiny_field)
    cam = ds.meta.camera.scaled(40, 30)
    T = look_at(np.array([0.9, 0.6, -0.35]), np.array([0.3, -0.2, -1.0]))    # between training poses
    out = r.render(T, cam)
    assert isinstance(out, RenderOutput)
    for a, shape in ((out.rgb, (30, 40, 3)), (out.depth, (30, 40)), (out.accumulation, (30, 40)), (out.depth_std, (30, 40))):
        assert a.shape == shape and a.dtype == np.float32 and np.all(np.isfinite(a))
    assert out.rgb.min() >= 0 and out.rgb.max() <= 1
    assert 0 <= out.accumulation.min() and out.accumulation.max() <= 1 and out.accumulation.mean() > 0.9
    gt, gd = render_pose(T, cam)
    assert _psnr(out.rgb, gt) > 20.0
    assert np.median(np.abs(out.depth - gd)) < 0.25
    assert np.all(out.depth_std >= 0)
    with pytest.raises(ValueError, match="4x4"):
        r.render(np.eye(3), cam)
    with pytest.raises(ValueError, match="appearance"):
        r.render(T, cam, appearance=999)


def test_field_dir_contents(tiny_field):
    cfg = json.loads((tiny_field / "config.json").read_text())
    assert {"config", "box", "source_camera", "images", "train", "eval"} <= set(cfg)
    from tests.render.conftest import TINY_FIELD

    n = TINY_FIELD["max_iters"]
    ev = json.loads((tiny_field / "eval.json").read_text())
    assert ev["step"] == n and ev["eval_psnr"] > 20
    lines = (tiny_field / "train_log.jsonl").read_text().splitlines()
    assert json.loads(lines[-1])["step"] == n


def test_rerun_skips_finished_field(tiny_field, toy_scene):
    from nvsaug.render.api import train_field
    from tests.render.conftest import TINY_FIELD, tiny_conf

    before = (tiny_field / "field.pt").stat().st_mtime_ns
    train_field(tiny_conf(**TINY_FIELD), toy_scene, tiny_field, progress=False)
    assert (tiny_field / "field.pt").stat().st_mtime_ns == before


def test_bad_inputs_name_the_problem(tmp_path):
    from nvsaug.render.api import train_field
    from tests.render.conftest import tiny_conf

    with pytest.raises(DatasetError, match="RECON folder"):
        train_field(tiny_conf(max_iters=1), tmp_path, tmp_path / "F", progress=False)
    with pytest.raises(DatasetError, match="config.json"):
        load_field(tmp_path)
    with pytest.raises(ValueError, match="unknown preset"):
        from nvsaug.render.config import preset

        preset("fast-please")


@pytest.mark.precision
def test_bf16_inference_renders_like_fp32(tiny_field, toy_scene, monkeypatch):
    """The gradient-free bf16 MLP path (oneDNN on CPUs with bf16, else autocast) changes renders by noise only."""
    from nvsaug.render.field import PRECISION_ENV

    monkeypatch.delenv(PRECISION_ENV, raising=False)  # the config decides here, whatever the run forces
    ds = read_dataset(toy_scene)
    r = load_field(tiny_field, device="cpu")
    T = ds.poses.matrices()[4]
    outs = {}
    for dt in ("float32", "bfloat16"):
        r.model.conf.inference_dtype = dt
        outs[dt] = r.render(T, ds.meta.camera, coarse_stride=1)
    a, b = outs["float32"], outs["bfloat16"]
    assert not np.array_equal(a.rgb, b.rgb)          # the bf16 path really ran
    assert _psnr(a.rgb, b.rgb) > 45.0
    assert np.median(np.abs(a.depth - b.depth) / a.depth) < 0.01
    r.model.conf.inference_dtype = "fp16"
    with pytest.raises(ValueError, match="inference_dtype"):
        r.render(T, ds.meta.camera)
    r.model.conf.inference_dtype = "auto"
    for forced, same_as in (("fp32", "float32"), ("bf16", "bfloat16")):  # the switch overrides the config
        monkeypatch.setenv(PRECISION_ENV, forced)
        assert np.array_equal(r.render(T, ds.meta.camera, coarse_stride=1).rgb, outs[same_as].rgb)
    monkeypatch.setenv(PRECISION_ENV, "fp64")
    with pytest.raises(ValueError, match=PRECISION_ENV):
        r.render(T, ds.meta.camera)


def test_shared_coarse_pass_renders_like_per_pixel(tiny_field, toy_scene):
    """coarse_stride 2 (one coarse ray per 2×2 block, 3×3 block max) ≈ the per-pixel coarse pass, on an image
    whose size is not a multiple of the stride (and large enough for the default to pick stride 2)."""
    ds = read_dataset(toy_scene)
    r = load_field(tiny_field, device="cpu")
    cam = ds.meta.camera.scaled(171, 129)
    T = ds.poses.matrices()[2]
    auto = r.render(T, cam)
    assert np.array_equal(auto.rgb, r.render(T, cam, coarse_stride=2).rgb)
    for k in (2, 7):
        T = ds.poses.matrices()[k]
        a = r.render(T, cam, coarse_stride=1)
        b = r.render(T, cam, coarse_stride=2)
        gt, gd = render_pose(T, cam)
        assert _psnr(a.rgb, b.rgb) > 35.0
        assert _psnr(b.rgb, gt) > _psnr(a.rgb, gt) - 0.5
        assert np.median(np.abs(b.depth - a.depth) / a.depth) < 0.03
