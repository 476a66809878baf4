"""train-pose: pooled validation sets (repeatable --val), jitter ranges on the command line, final training loss."""

import csv
import json

import pytest
import torch
from typer.testing import CliRunner

from tests.toys.toydata import make_toy_dataset


@pytest.fixture(scope="module")
def two_sets(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("opts")
    a = make_toy_dataset(root / "a", n=16, depth=1.5, width=48, height=36, seed=1)
    b = make_toy_dataset(root / "b", n=12, depth=2.5, width=48, height=36, seed=2)
    return a, b


def test_repeatable_val_jitter_ranges_and_final_train_loss(two_sets, tmp_path):
    from nvsaug.cli import app

    a, b = two_sets
    out = tmp_path / "m"
    r = CliRunner().invoke(app, ["train-pose", "--train", f"{a}:train", "--train", f"{b}:train",
                                 "--val", f"{a}:val", "--val", f"{b}:val", "--config", "custom", "--arch", "cnn",
                                 "--backbone", "resnet18", "--image-size", "32", "--batch-size", "8", "--epochs", "2",
                                 "--patience", "5", "--jitter", "--jitter-brightness", "0.15", "--jitter-contrast",
                                 "0.05", "--jitter-saturation", "0.3", "--jitter-hue", "0.02", "--device", "cpu",
                                 "--out", str(out)])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "train_summary.json").read_text())
    n_val = sum(len((d / "splits" / "val.txt").read_text().split()) for d in (a, b))
    assert s["data"]["n_val"] == n_val and len(s["data"]["val"]) == 2  # both val splits pooled
    c = s["config"]
    assert c["jitter"] and (c["jitter_brightness"], c["jitter_contrast"], c["jitter_saturation"],
                            c["jitter_hue"]) == (0.15, 0.05, 0.3, 0.02)
    with open(out / "history.csv") as fh:
        hist = list(csv.DictReader(fh))
    assert s["epochs_run"] == len(hist) == 2
    assert s["final_train_loss"] == pytest.approx(float(hist[-1]["train_loss"]))
    best = next(h for h in hist if int(h["epoch"]) == s["best_epoch"])
    assert s["best_epoch_train_loss"] == pytest.approx(float(best["train_loss"]))


def test_single_val_still_accepted(two_sets, tmp_path):
    from nvsaug.trainers import train
    from nvsaug.trainers.config import named_config

    a, _ = two_sets
    conf = named_config("custom", arch="cnn", backbone="resnet18", image_size=32, epochs=1, batch_size=8, seed=0)
    out = train.main(conf, [f"{a}:train"], f"{a}:val", tmp_path / "one", device="cpu", progress=False)
    s = json.loads((out / "train_summary.json").read_text())
    assert s["data"]["n_val"] == len((a / "splits" / "val.txt").read_text().split())


def test_lr_drop_on_plateau(two_sets, tmp_path):
    """lr ← lr·lr_drop after lr_drop_patience epochs without a new best val loss (history.csv records each epoch's lr)."""
    from nvsaug.errors import ConfigError
    from nvsaug.trainers import train
    from nvsaug.trainers.config import named_config

    a, b = two_sets
    conf = named_config("custom", arch="cnn", backbone="resnet18", image_size=32, epochs=6, batch_size=8, seed=0,
                        lr=1e-3, lr_drop=0.5, lr_drop_patience=1, patience=100)
    out = train.main(conf, [f"{a}:train"], [f"{b}:val"], tmp_path / "drop", device="cpu", progress=False)
    with open(out / "history.csv") as fh:
        hist = list(csv.DictReader(fh))
    best, lr, drops = float("inf"), 1e-3, 0
    for h in hist:
        assert float(h["lr"]) == pytest.approx(lr)
        if float(h["val_loss"]) < best:
            best = float(h["val_loss"])
        else:  # patience 1: every epoch without a new best halves the next epoch's lr
            lr *= 0.5
            drops += 1
    assert len(hist) == 6 and drops >= 1  # this seed's val loss stalls from epoch 2 on
    with pytest.raises(ConfigError, match="lr_drop"):
        named_config("custom", lr_drop=1.5)


def test_static_overlay_mask_hides_the_clock_from_the_regressor(two_sets, tmp_path):
    """A dataset with ``images_mask.png`` (a burned-in clock's box): the trained model stores the mask at its input
    size, and its predictions do not change whatever the masked pixels hold (eval-pose / fuse load the same model)."""
    import shutil

    import cv2
    import numpy as np

    from nvsaug.dataset import read_dataset
    from nvsaug.trainers import train
    from nvsaug.trainers.checkpoint import load_model
    from nvsaug.trainers.config import named_config
    from nvsaug.trainers.data import load_images
    from nvsaug.trainers.predict import predict_arrays

    a, _ = two_sets
    ds_dir = tmp_path / "clocked"
    shutil.copytree(a, ds_dir)
    cam = read_dataset(ds_dir).meta.camera
    keep = np.full((cam.height, cam.width), 255, np.uint8)
    keep[:9, :18] = 0                                           # top-left clock box (a quarter of the width)
    cv2.imwrite(str(ds_dir / "images_mask.png"), keep)
    conf = named_config("custom", arch="cnn", backbone="resnet18", image_size=32, epochs=1, batch_size=8, seed=0)
    out = train.main(conf, [f"{ds_dir}:train"], f"{ds_dir}:val", tmp_path / "m", device="cpu", progress=False)
    model, mconf, norm = load_model(out, "cpu")
    k = model.input_keep[0, 0].numpy()
    assert k[:8, :12].max() == 0 and k[12:, 16:].min() == 1   # 9/36 rows, 18/48 cols → 8, 12 of 32 (area-resized)
    ds = read_dataset(ds_dir)
    imgs = load_images([ds.image_path(n) for n in ds.poses.images[:6]], 32)
    p0, q0 = predict_arrays(model, mconf, norm, imgs, 0, 8, torch.device("cpu"))[:2]
    tampered = imgs.copy()
    tampered[:, :8, :12] = np.random.default_rng(0).integers(0, 256, tampered[:, :8, :12].shape)
    p1, q1 = predict_arrays(model, mconf, norm, tampered, 0, 8, torch.device("cpu"))[:2]
    np.testing.assert_allclose(p1, p0, atol=1e-5)
    np.testing.assert_allclose(q1, q0, atol=1e-5)
    visible = imgs.copy()
    visible[:, 20:, 20:] = 255 - visible[:, 20:, 20:]         # an unmasked change does move the prediction
    p2 = predict_arrays(model, mconf, norm, visible, 0, 8, torch.device("cpu"))[0]
    assert np.abs(p2 - p0).max() > 1e-4


def test_degradation_at_training_time_reaches_rendered_rows_only(two_sets, tmp_path):
    """``--degrade-model``: stored in the config; repeatable under a seed; it changes what a model learns only
    through the rendered rows (camera-only training is the same with and without it). A bad file: exit 2, one line."""
    import shutil

    import numpy as np

    from nvsaug.augment.degrade import Degradation
    from nvsaug.cli import app
    from nvsaug.trainers.data import load_samples

    a, b = two_sets
    nvs = tmp_path / "rendered"
    shutil.copytree(b, nvs)
    meta = json.loads((nvs / "dataset.json").read_text())
    (nvs / "dataset.json").write_text(json.dumps({**meta, "kind": "nvs"}))
    model = tmp_path / "degradation.json"
    model.write_text(json.dumps({"model": Degradation(blur_sigma=1.0, noise_sigma=8.0).to_dict(), "size": 32,
                                 "fitted_width": 48}))
    s = load_samples([f"{a}:train", f"{nvs}:train"])
    assert not s.rendered[:len(load_samples([f"{a}:train"]))].any() and s.rendered[-1]
    merged = tmp_path / "merged"
    assert CliRunner().invoke(app, ["merge", str(a), str(nvs), "--out", str(merged)]).exit_code == 0
    m = load_samples([merged])
    assert m.rendered.sum() == len(load_samples([nvs])) and len(m) == len(load_samples([a])) + len(load_samples([nvs]))

    def train(out, sets, deg=True):
        args = ["train-pose", *[x for d in sets for x in ("--train", f"{d}:train")], "--val", f"{a}:val",
                "--config", "custom", "--arch", "cnn", "--backbone", "resnet18", "--image-size", "32", "--batch-size",
                "8", "--epochs", "2", "--device", "cpu", "--threads", "1", "--out", str(out)]
        r = CliRunner().invoke(app, args + (["--degrade-model", str(model), "--degrade-prob", "1"] if deg else []))
        assert r.exit_code == 0, r.output
        return torch.load(out / "model.pt", weights_only=True)["state_dict"]

    def same(x, y):
        return all(torch.equal(x[k], y[k]) for k in x)

    w1, w2 = train(tmp_path / "d1", [a, nvs]), train(tmp_path / "d2", [a, nvs])
    assert same(w1, w2)                                                   # seeded: the same degradations
    assert not same(w1, train(tmp_path / "clean", [a, nvs], deg=False))   # the renders were degraded
    assert same(train(tmp_path / "cam_d", [a]), train(tmp_path / "cam", [a], deg=False))  # camera rows: never
    c = json.loads((tmp_path / "d1" / "train_summary.json").read_text())["config"]
    assert c["degrade"]["noise_sigma"] == 8.0 and c["degrade_width"] == 48 and c["degrade_prob"] == 1.0
    assert "degrade" not in json.loads((tmp_path / "clean" / "train_summary.json").read_text())["config"]
    model.write_text(json.dumps({"model": {"gain": [1, 1, 1]}, "fitted_width": 48}))
    r = CliRunner().invoke(app, ["train-pose", "--train", f"{nvs}:train", "--out", str(tmp_path / "bad"),
                                 "--degrade-model", str(model)])
    assert r.exit_code == 2 and str(model) in r.output and len(r.output.strip().splitlines()) == 1, r.output
    del np
