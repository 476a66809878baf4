"""``nvsaug train-pose`` and ``nvsaug eval-pose`` (heavy imports stay inside the commands)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def _degradation(path: Path | None) -> tuple[dict | None, int | None]:
    """``(model fields as JSON stores them, fitted width)`` of a ``degradation.json``; ``(None, None)`` without one."""
    if path is None:
        return None, None
    from nvsaug.augment.degrade import load_model

    model, width = load_model(path)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in model.to_dict().items()}, width


def train_pose(
    train: list[str] = typer.Option(..., "--train", help="training dataset(s): PATH or PATH:SPLIT (repeatable)"),
    val: Optional[list[str]] = typer.Option(None, "--val", help="validation dataset PATH or PATH:SPLIT (early "
                                            "stopping; repeatable: the rows of all are pooled)"),
    out: Path = typer.Option(..., "--out", help="model folder to write"),
    config: str = typer.Option("C6", "--config", help="C1..C6 (the paper's table, above; changed 2026-12-22) or "
                               "'custom'"),
    arch: Optional[str] = typer.Option(None, "--arch", help="cnn | lstm"),
    backbone: Optional[str] = typer.Option(None, "--backbone", help="googlenet | resnet18 | resnet34 | resnet50"),
    colour: Optional[str] = typer.Option(None, "--colour", help="rgb | gray"),
    loss: Optional[str] = typer.Option(None, "--loss", help="beta | d | learned"),
    beta: Optional[float] = typer.Option(None, "--beta", help="β of the β-loss"),
    d: Optional[float] = typer.Option(None, "--d", help="d of the d-loss (m): mean camera-to-structure distance"),
    approx_angle: Optional[bool] = typer.Option(None, "--approx-angle/--exact-angle",
                                                help="train with θ ≈ (π/2)(1−|r|) instead of the exact angle"),
    epochs: Optional[int] = typer.Option(None, "--epochs"),
    batch_size: Optional[int] = typer.Option(None, "--batch-size"),
    image_size: Optional[int] = typer.Option(None, "--image-size", help="inputs rescaled to SIZE×SIZE (no crop)"),
    lr: Optional[float] = typer.Option(None, "--lr"),
    weight_decay: Optional[float] = typer.Option(None, "--weight-decay"),
    optimizer: Optional[str] = typer.Option(None, "--optimizer", help="adam | sgd"),
    dropout: Optional[float] = typer.Option(None, "--dropout"),
    patience: Optional[int] = typer.Option(None, "--patience", help="early-stopping patience (epochs)"),
    lr_drop: Optional[float] = typer.Option(None, "--lr-drop", help="plateau schedule: lr ← lr·F after "
                                            "--lr-drop-patience epochs without a new best val loss (0 = off)"),
    lr_drop_patience: Optional[int] = typer.Option(None, "--lr-drop-patience", help="epochs (default 2)"),
    jitter: Optional[bool] = typer.Option(None, "--jitter/--no-jitter", help="colour jitter at training time"),
    jitter_brightness: Optional[float] = typer.Option(None, "--jitter-brightness",
                                                      help="jitter: brightness factor drawn from [1−a, 1+a]"),
    jitter_contrast: Optional[float] = typer.Option(None, "--jitter-contrast",
                                                    help="jitter: contrast factor drawn from [1−a, 1+a]"),
    jitter_saturation: Optional[float] = typer.Option(None, "--jitter-saturation",
                                                      help="jitter: saturation factor drawn from [1−a, 1+a]"),
    jitter_hue: Optional[float] = typer.Option(None, "--jitter-hue", help="jitter: hue shift drawn from [−h, h]"),
    degrade_model: Optional[Path] = typer.Option(None, "--degrade-model", help="degradation.json of `nvsaug degrade`: "
                                                 "the rendered rows get it afresh each epoch, at a random strength"),
    degrade_prob: Optional[float] = typer.Option(None, "--degrade-prob", help="share of rendered rows degraded per "
                                                 "epoch (default 0.5)"),
    pretrained: Optional[Path] = typer.Option(None, "--pretrained", help="backbone state-dict file (never downloaded)"),
    seed: Optional[int] = typer.Option(None, "--seed"),
    grid: bool = typer.Option(False, "--grid", help="search lr × weight decay (× β for the β-loss) on the "
                              "validation L; lr grid by optimizer (sgd 1e-3,1e-2; adam 1e-4,1e-3)"),
    resume: bool = typer.Option(False, "--resume", help="continue from OUT/checkpoint_last.pt"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an --out trained from other data/options"),
    device: str = typer.Option("auto", "--device", help="auto | cpu | cuda | cuda:N | mps"),
    threads: Optional[int] = typer.Option(None, "--threads", help="torch CPU threads"),
) -> None:
    """Train a PoseNet-style regressor (CNN or CNN+LSTM) on one or more datasets.

    --config follows the paper's table (arch / backbone / loss / colour / optimizer): C1 cnn googlenet β rgb sgd,
    C2 cnn googlenet d gray sgd, C3 cnn googlenet d rgb sgd, C4 cnn resnet50 d rgb adam, C5 lstm googlenet d rgb
    adam, C6 lstm resnet50 d rgb adam. Changed 2026-12-22: C2–C6 meant another ladder before (the old C6 was
    grayscale); a model saved under the old names loads with its stored fields as legacy-Ck."""
    import torch

    from nvsaug.trainers import train as train_mod
    from nvsaug.trainers.config import named_config

    if threads:
        torch.set_num_threads(threads)
    deg, deg_width = _degradation(degrade_model)
    conf = named_config(config, arch=arch, backbone=backbone, colour=colour, loss=loss, beta=beta, d=d,
                        approx_angle=approx_angle, epochs=epochs, batch_size=batch_size, image_size=image_size,
                        lr=lr, weight_decay=weight_decay, optimizer=optimizer, dropout=dropout,
                        patience=patience, lr_drop=lr_drop, lr_drop_patience=lr_drop_patience, jitter=jitter, jitter_brightness=jitter_brightness,
                        jitter_contrast=jitter_contrast, jitter_saturation=jitter_saturation, jitter_hue=jitter_hue,
                        seed=seed, degrade=deg, degrade_width=deg_width, degrade_prob=degrade_prob,
                        pretrained=str(pretrained) if pretrained else None)
    path = train_mod.main(conf, train, list(val) if val else None, out, device=device, resume=resume, grid=grid,
                          overwrite=overwrite)
    import json

    s = json.loads((path / train_mod.SUMMARY_FILE).read_text())
    bv = s.get("best_val", {})
    typer.echo(f"model: {path / 'model.pt'}  best epoch {s['best_epoch']}  val loss {s['best_val_loss']:.4f}"
               + (f"  val median L_p {bv['median_L_p']:.3f} m, θ {bv['median_L_theta'] * 57.29578:.2f}°"
                  if "median_L_p" in bv else "") + f"  ({s['wall_s']:.0f} s on {s['device']})")


def eval_pose(
    model: Path = typer.Argument(..., help="model folder (or model.pt) from train-pose"),
    dataset: str = typer.Argument(..., help="dataset PATH or PATH:SPLIT"),
    out: Path = typer.Option(..., "--out", help="evaluation folder to write"),
    mc_samples: int = typer.Option(0, "--mc-samples", help="MC-dropout samples (backbone once, head N times)"),
    split: Optional[str] = typer.Option(None, "--split", help="train | val | test (instead of PATH:SPLIT)"),
    d: Optional[float] = typer.Option(None, "--d", help="d for L = L_p + d·θ (default: the model's)"),
    batch_size: int = typer.Option(32, "--batch-size"),
    device: str = typer.Option("auto", "--device"),
    threads: Optional[int] = typer.Option(None, "--threads", help="torch CPU threads"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an --out made from other inputs/options"),
) -> None:
    """Evaluate a pose model: predictions.csv, metrics.json, CDF plots."""
    import torch

    from nvsaug.trainers import evaluate

    if threads:
        torch.set_num_threads(threads)
    path = evaluate.main(model, dataset, out, mc_samples=mc_samples, device=device, batch_size=batch_size,
                         d=d, split=split, overwrite=overwrite)
    m = evaluate.read_metrics(path)
    typer.echo(f"{m['n_images']} images: median {m['median_pos_err_m']:.3f} m, {m['median_ang_err_deg']:.2f}°, "
               f"L = {m['L_m']:.3f} m (d = {m['d_m']:g} m); {m.get('inference_ms_per_image_batch1', float('nan')):.1f} "
               f"ms/image at batch 1 on {m.get('inference_device', '?')} → {path}")


def register(app: typer.Typer) -> None:
    app.command("train-pose")(train_pose)
    app.command("eval-pose")(eval_pose)
