"""Training, checkpoints, MC dropout and evaluation on a tiny pose-dependent toy dataset."""

import csv
import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from nvsaug.dataset import DatasetError, read_dataset
from nvsaug.geometry import quat_angle_deg, quat_canonical
from nvsaug.trainers import train
from nvsaug.trainers.checkpoint import load_model, save_model
from nvsaug.trainers.config import named_config
from nvsaug.trainers.data import PositionNormalizer, load_images
from nvsaug.trainers.models import PoseRegressor
from nvsaug.trainers.predict import predict, predict_arrays
from tests.toys.toydata import make_toy_dataset

SIZE = 32


def tiny_conf(**kw):
    base = dict(arch="cnn", backbone="resnet18", image_size=SIZE, epochs=30, lr=1e-3, dropout=0.0,
                batch_size=16, patience=100, d=3.0, seed=0)
    base.update(kw)
    return named_config("custom", **base)


@pytest.fixture(scope="session")
def toy_ds(tmp_path_factory):
    torch.set_num_threads(min(2, torch.get_num_threads()))
    return make_toy_dataset(tmp_path_factory.mktemp("pose") / "toy", n=32, depth=1.5, width=64, height=48)


@pytest.fixture(scope="session")
def overfit_model(toy_ds, tmp_path_factory):
    """resnet18 at 32², trained on all 32 images (validated on the same rows)."""
    out = tmp_path_factory.mktemp("pose") / "model"
    train.main(tiny_conf(), [toy_ds], toy_ds, out, device="cpu", progress=False)
    return out


def spread(ds):
    P, Q = ds.poses.positions, ds.poses.quats
    mean_q = quat_canonical(Q.mean(0))
    return (np.median(np.linalg.norm(P - P.mean(0), axis=1)),
            np.median(quat_angle_deg(Q, np.repeat(mean_q[None], len(Q), 0))))


def test_tiny_model_overfits_tiny_dataset(toy_ds, overfit_model):
    ds = read_dataset(toy_ds)
    pos_spread, ang_spread = spread(ds)
    assert pos_spread > 0.5 and ang_spread > 8  # the data really varies
    pred = predict(overfit_model, ds, device="cpu")
    pe = np.linalg.norm(pred.position - ds.poses.positions, axis=1)
    ae = quat_angle_deg(ds.poses.quats, pred.quat)
    assert np.median(pe) < 0.4 * pos_spread, (np.median(pe), pos_spread)
    assert np.median(ae) < 0.4 * ang_spread, (np.median(ae), ang_spread)
    s = json.loads((overfit_model / "train_summary.json").read_text())
    hist = (overfit_model / "history.csv").read_text().splitlines()
    assert len(hist) == 1 + s["epochs_run"] == 31
    first, last = float(hist[1].split(",")[1]), float(hist[-1].split(",")[1])
    assert last < 0.5 * first  # training loss falls


def test_checkpoint_round_trip(toy_ds, overfit_model):
    model, conf, norm = load_model(overfit_model)
    assert conf == tiny_conf()
    s = json.loads((overfit_model / "train_summary.json").read_text())
    np.testing.assert_allclose(norm.center, s["normalizer"]["center"])
    ds = read_dataset(toy_ds)
    imgs = load_images([ds.image_path(n) for n in ds.poses.images], SIZE)
    p1, q1, *_ = predict_arrays(model, conf, norm, imgs)
    # save again → load → identical predictions; the file is the best epoch
    save_model(overfit_model.parent / "copy.pt", model, conf, norm, 3, 0.5)
    m2, c2, n2 = load_model(overfit_model.parent / "copy.pt")
    p2, q2, *_ = predict_arrays(m2, c2, n2, imgs)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(q1, q2)
    assert torch.load(overfit_model / "model.pt", weights_only=False)["epoch"] == s["best_epoch"]
    # rerun with the same inputs: skipped (returns at once, files untouched)
    mtime = (overfit_model / "model.pt").stat().st_mtime_ns
    train.main(tiny_conf(), [toy_ds], toy_ds, overfit_model, device="cpu", progress=False)
    assert (overfit_model / "model.pt").stat().st_mtime_ns == mtime
    with pytest.raises(ValueError, match="not an nvsaug pose model"):
        torch.save({"a": 1}, overfit_model.parent / "junk.pt")
        load_model(overfit_model.parent / "junk.pt")
    with pytest.raises(ValueError, match="model file not found"):
        load_model(overfit_model.parent / "nothing")


def test_seeded_training_is_deterministic_and_resume_continues(toy_ds, tmp_path):
    conf = tiny_conf(epochs=4, jitter=True)
    train.train_one(conf, *_samples(toy_ds), tmp_path / "full", device="cpu", progress=False, checkpoint_every=1)
    # 2 epochs, then resume to 4: same weights as 4 straight epochs (RNG, shuffling, optimiser restored)
    train.train_one(replace(conf, epochs=2), *_samples(toy_ds), tmp_path / "part", device="cpu", progress=False,
                    checkpoint_every=1)
    ck = torch.load(tmp_path / "part" / "checkpoint_last.pt", weights_only=False)
    ck["config"] = conf.to_dict()  # same run, longer schedule
    torch.save(ck, tmp_path / "part" / "checkpoint_last.pt")
    train.train_one(conf, *_samples(toy_ds), tmp_path / "part", device="cpu", resume=True, progress=False,
                    checkpoint_every=1)
    a = torch.load(tmp_path / "full" / "checkpoint_last.pt", weights_only=False)
    b = torch.load(tmp_path / "part" / "checkpoint_last.pt", weights_only=False)
    assert a["epoch"] == b["epoch"] == 3
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=1e-5, atol=1e-6)
    assert [h["train_loss"] for h in a["history"]] == pytest.approx([h["train_loss"] for h in b["history"]], rel=1e-4)


def _samples(root, n=16):
    from nvsaug.trainers.data import load_samples

    s = load_samples([root])
    keep = slice(0, n)
    s.names, s.images, s.paths = s.names[keep], s.images[keep], s.paths[keep]
    s.t_ns, s.positions, s.quats = s.t_ns[keep], s.positions[keep], s.quats[keep]
    return s, s


def _untrained(tmp_path, dropout, arch="cnn"):
    torch.manual_seed(0)
    conf = tiny_conf(dropout=dropout, arch=arch)
    norm = PositionNormalizer(np.zeros(3), np.ones(3))
    path = tmp_path / f"m_{arch}_{dropout}.pt"
    save_model(path, PoseRegressor(conf), conf, norm, 0, 0.0)
    return path


@pytest.mark.parametrize("arch", ["cnn", "lstm"])
def test_mc_dropout_spread_zero_without_dropout_positive_with(toy_ds, tmp_path, arch):
    ds = read_dataset(toy_ds)
    p0 = predict(_untrained(tmp_path, 0.0, arch), ds, mc_samples=8, device="cpu")
    assert p0.position_std.shape == (32, 3) and p0.rotation_std_rad.shape == (32, 3)
    assert np.all(p0.position_std < 1e-6) and np.all(p0.rotation_std_rad < 1e-6)
    p5 = predict(_untrained(tmp_path, 0.5, arch), ds, mc_samples=8, device="cpu")
    assert np.all(p5.position_std > 0) and np.all(p5.rotation_std_rad > 0)
    assert np.allclose(np.linalg.norm(p5.quat, axis=1), 1) and np.all(p5.quat[:, 0] >= 0)
    assert p5.images == ds.poses.images and np.array_equal(p5.t_ns, ds.poses.t_ns)
    assert p5.seconds_per_image > 0
    plain = predict(_untrained(tmp_path, 0.5, arch), ds, mc_samples=0, device="cpu")
    assert plain.position_std is None and plain.rotation_std_rad is None


def test_mc_dropout_runs_backbone_once_per_image(toy_ds, tmp_path):
    model, conf, norm = load_model(_untrained(tmp_path, 0.5))
    seen = []
    model.backbone.register_forward_hook(lambda mod, inp, out: seen.append(inp[0].shape[0]))
    ds = read_dataset(toy_ds)
    imgs = load_images([ds.image_path(n) for n in ds.poses.images], SIZE)
    predict_arrays(model, conf, norm, imgs, mc_samples=50, batch_size=16)
    assert sum(seen) == 32 and len(seen) == 2


def test_eval_pose_cli_writes_predictions_metrics_plots(toy_ds, overfit_model, tmp_path):
    from nvsaug.cli import app

    out = tmp_path / "eval"
    r = CliRunner().invoke(app, ["eval-pose", str(overfit_model), f"{toy_ds}:test", "--out", str(out),
                                 "--mc-samples", "4", "--device", "cpu", "--d", "2.0"])
    assert r.exit_code == 0, r.output
    with open(out / "predictions.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ("image,x,y,z,qw,qx,qy,qz,px,py,pz,pqw,pqx,pqy,pqz,pos_err_m,ang_err_deg").split(",")
    test_names = (toy_ds / "splits" / "test.txt").read_text().split()
    assert [r_[0] for r_ in rows[1:]] == test_names
    a = np.array([[float(v) for v in r_[1:]] for r_ in rows[1:]])
    np.testing.assert_allclose(a[:, 14], np.linalg.norm(a[:, 0:3] - a[:, 7:10], axis=1), rtol=1e-9)
    np.testing.assert_allclose(a[:, 15], quat_angle_deg(a[:, 3:7], a[:, 10:14]), rtol=1e-7, atol=1e-9)
    m = json.loads((out / "metrics.json").read_text())
    assert m["median_pos_err_m"] == pytest.approx(np.median(a[:, 14]))
    assert m["median_ang_err_deg"] == pytest.approx(np.median(a[:, 15]))
    assert m["d_m"] == 2.0
    assert m["L_m"] == pytest.approx(m["median_pos_err_m"] + 2.0 * np.radians(m["median_ang_err_deg"]))
    for k in ("mean_pos_err_m", "p95_pos_err_m", "mean_ang_err_deg", "p95_ang_err_deg",
              "inference_ms_per_image_batch1", "inference_ms_per_image_batched", "inference_device"):
        assert k in m
    assert m["n_images"] == len(test_names) and m["mc_samples"] == 4
    for png in ("cdf_position.png", "cdf_orientation.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "predictions_mc.csv").read_text().splitlines()[0] == "image,t_ns,sx,sy,sz,srx,sry,srz"
    bad = CliRunner().invoke(app, ["eval-pose", str(tmp_path / "none"), str(toy_ds), "--out", str(out)])
    assert bad.exit_code == 2 and "model file not found" in bad.output
    # the stage rule: the same run is skipped; other options replace --out only with --overwrite
    args = ["eval-pose", str(overfit_model), f"{toy_ds}:test", "--out", str(out), "--mc-samples", "4", "--device", "cpu"]
    mtime = (out / "metrics.json").stat().st_mtime_ns
    assert CliRunner().invoke(app, [*args, "--d", "2.0"]).exit_code == 0
    assert (out / "metrics.json").stat().st_mtime_ns == mtime
    other = CliRunner().invoke(app, [*args, "--d", "3.0"])
    assert other.exit_code == 2 and "--overwrite" in other.output
    assert CliRunner().invoke(app, [*args, "--d", "3.0", "--overwrite"]).exit_code == 0
    assert json.loads((out / "metrics.json").read_text())["d_m"] == 3.0


def test_train_pose_cli_and_grid(toy_ds, tmp_path):
    from nvsaug.cli import app

    out = tmp_path / "cli_model"
    r = CliRunner().invoke(app, ["train-pose", "--train", f"{toy_ds}:train", "--val", f"{toy_ds}:val",
                                 "--config", "C6", "--backbone", "resnet18", "--d", "3.0", "--epochs", "1",
                                 "--image-size", "32", "--batch-size", "8", "--lr", "1e-3", "--device", "cpu",
                                 "--out", str(out)])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "train_summary.json").read_text())
    c = s["config"]
    assert (c["name"], c["arch"], c["loss"], c["colour"], c["optimizer"]) == ("C6", "lstm", "d", "rgb", "adam")
    # the grid of a named config: lr by its optimizer × weight decay (× β for C1's β-loss)
    from nvsaug.trainers.config import named_config

    g1 = train.grid_configs(named_config("C1"))
    assert {x.lr for x in g1} == {1e-3, 1e-2} and {x.beta for x in g1} == {100.0, 500.0} and len(g1) == 8
    assert {x.lr for x in train.grid_configs(named_config("C6"))} == {1e-4, 1e-3}
    assert s["data"]["n_train"] == len((toy_ds / "splits" / "train.txt").read_text().split())
    # grid: lr × wd × β for the β-loss; the winner's files are copied to OUT
    conf = tiny_conf(loss="beta", epochs=1, grid_lr=[1e-3, 1e-2], grid_weight_decay=[0.0], grid_beta=[10.0, 100.0])
    g = train.main(conf, [f"{toy_ds}:train"], f"{toy_ds}:val", tmp_path / "grid", device="cpu", progress=False,
                   grid=True)
    res = json.loads((g / "grid.json").read_text())
    assert len(res["results"]) == 4
    assert res["best"]["val_L_m"] == min(r_["val_L_m"] for r_ in res["results"])
    assert (g / "model.pt").is_file()
    with pytest.raises(DatasetError, match="dataset.json"):
        train.main(conf, [tmp_path / "nowhere"], None, tmp_path / "x", device="cpu", progress=False)
