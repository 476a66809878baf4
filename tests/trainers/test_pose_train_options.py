"""train-pose: pooled validation sets (repeatable --val), jitter ranges on the command line, final training loss."""

import csv
import json

import pytest
import torch
from typer.testing import CliRunner

from nvsaug.trainers.toydata import make_toy_dataset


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
