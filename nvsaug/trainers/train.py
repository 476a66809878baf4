"""Training of the pose regressors (library entry :func:`main`, CLI ``nvsaug train-pose``).

One epoch = one shuffled pass over the training rows in batches of ``batch_size``; the loss
(:class:`nvsaug.trainers.losses.PoseLoss`) is computed on de-normalised positions (metres). After each
epoch the validation rows are predicted without dropout or jitter; the model with the lowest validation
loss is ``MODEL/model.pt``; training stops after ``patience`` epochs without improvement. With ``lr_drop > 0``
the learning rate is multiplied by ``lr_drop`` after every ``lr_drop_patience`` epochs without a new best
validation loss (a plateau schedule; the count restarts after each drop). The validation summary also has ``L_m = median L_p + d·median θ`` (exact θ), used to pick the grid winner
(comparable across β).

Determinism: ``torch.manual_seed(seed)``, numpy seed, per-epoch shuffling generator seeded with
``seed·1000 + epoch`` and the torch RNG state saved in ``checkpoint_last.pt``, so ``--resume`` continues
the same sequence of batches. Training-time degradation (``degrade``) draws from a numpy generator seeded with
``(seed, epoch)``, so a resumed epoch degrades as the first run did.
"""

from __future__ import annotations

import itertools
import json
import random
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from nvsaug.errors import ConfigError
from nvsaug.files import atomic_write_json, atomic_write_text
from nvsaug.files import CheckpointError, torch_load, torch_save_atomic
from nvsaug.trainers.checkpoint import LAST_FILE, MODEL_FILE, resolve_device, save_model
from nvsaug.trainers.config import GRID_LR, PoseTrainConfig
from nvsaug.trainers.data import (PoseSamples, PoseTensorDataset, PositionNormalizer, input_mask, load_images,
                                  load_samples, to_input_tensor)
from nvsaug.trainers.losses import PoseLoss, position_error, quat_angle_rad_torch

SUMMARY_FILE = "train_summary.json"


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)
    if torch.backends.cudnn.is_available():
        torch.backends.cudnn.deterministic = True
        torch.backends.cudnn.benchmark = False


def make_optimizer(conf: PoseTrainConfig, params) -> torch.optim.Optimizer:
    if conf.optimizer == "sgd":
        return torch.optim.SGD(params, lr=conf.lr, momentum=conf.momentum, weight_decay=conf.weight_decay)
    return torch.optim.Adam(params, lr=conf.lr, weight_decay=conf.weight_decay)


@torch.no_grad()
def evaluate_loss(model, loss_fn: PoseLoss, norm: PositionNormalizer, images_u8: np.ndarray, positions,
                  quats, conf: PoseTrainConfig, device) -> dict:
    """Dropout-free validation: mean loss, mean/median L_p (m), mean/median θ (rad), ``L_m``."""
    model.eval()
    losses, lps, ths = [], [], []
    for i in range(0, len(images_u8), max(conf.batch_size, 64)):
        x = to_input_tensor(images_u8[i:i + max(conf.batch_size, 64)], conf.colour).to(device)
        p = torch.as_tensor(positions[i:i + len(x)], dtype=torch.float32, device=device)
        q = torch.as_tensor(quats[i:i + len(x)], dtype=torch.float32, device=device)
        p_n, q_hat = model(x)
        p_hat = norm.denormalize_torch(p_n)
        losses.append(loss_fn.per_sample(p, q, p_hat, q_hat).cpu())
        lps.append(position_error(p, p_hat).cpu())
        ths.append(quat_angle_rad_torch(q, q_hat).cpu())
    L, lp, th = torch.cat(losses), torch.cat(lps).double(), torch.cat(ths).double()
    med_p, med_t = float(lp.median()), float(th.median())
    return {"loss": float(L.mean()), "L_p": float(lp.mean()), "L_theta": float(th.mean()),
            "median_L_p": med_p, "median_L_theta": med_t, "L_m": med_p + conf.d * med_t}


def _summary_matches(out: Path, conf: PoseTrainConfig, data: dict) -> bool:
    s = out / SUMMARY_FILE
    if not (s.is_file() and (out / MODEL_FILE).is_file()):
        return False
    try:
        d = json.loads(s.read_text())
    except json.JSONDecodeError:
        return False
    return d.get("config") == conf.to_dict() and d.get("data") == data and d.get("finished", False)


def _data_info(train: PoseSamples, val: PoseSamples | None) -> dict:
    """The datasets behind ``train``/``val`` and their row counts, as stored in the summary."""
    return {"train": sorted(set(str(p.parent.parent) for p in train.paths)), "n_train": len(train),
            "val": sorted(set(str(p.parent.parent) for p in val.paths)) if val else None,
            "n_val": len(val) if val else 0}


def _cached_images(cache: dict, split: str, samples: PoseSamples, conf: PoseTrainConfig, progress: bool) -> np.ndarray:
    """The images of ``samples`` at ``conf.image_size``, loaded once into ``cache`` under ``(split, size)``."""
    key = (split, conf.image_size)
    if key not in cache:
        cache[key] = load_images(samples.paths, conf.image_size, progress)
    return cache[key]


def _build_model(conf: PoseTrainConfig, train: PoseSamples, val: PoseSamples | None, dev):
    """``(norm, model, loss_fn, opt, jitter)`` for a fresh run (built in this order: it draws from the torch RNG)."""
    from nvsaug.augment.jitter import JitterConfig, color_jitter
    from nvsaug.trainers.models import PoseRegressor

    norm = PositionNormalizer.fit(train.positions)
    model = PoseRegressor(conf)
    keep = input_mask(train.paths + (val.paths if val is not None else []), conf.image_size)
    model.set_input_mask(keep)
    model = model.to(dev)
    loss_fn = PoseLoss(conf.loss, conf.beta, conf.d, conf.approx_angle).to(dev)
    opt = make_optimizer(conf, list(model.parameters()) + list(loss_fn.parameters()))
    jitter = color_jitter(JitterConfig(conf.jitter_brightness, conf.jitter_contrast, conf.jitter_saturation,
                                       conf.jitter_hue)) if conf.jitter else None
    return norm, model, loss_fn, opt, jitter


@dataclass
class _TrainState:
    """What a run carries from epoch to epoch (and through ``checkpoint_last.pt``)."""
    start_epoch: int = 0
    best: float = float("inf")
    best_epoch: int = -1
    bad: int = 0
    history: list = field(default_factory=list)
    wall0: float = 0.0
    since_drop: int = 0
    best_val: dict = field(default_factory=dict)
    best_state: dict | None = None


def _resume_state(last: Path, conf: PoseTrainConfig, model, loss_fn, opt) -> _TrainState:
    """Load ``checkpoint_last.pt`` into model, loss, optimizer and the torch RNG; returns the run's state."""
    ck = torch_load(last, "cpu", "training checkpoint", "start without --resume or use a new --out")
    if ck.get("config") != conf.to_dict():
        raise CheckpointError(f"{last}: --resume with a different configuration; use a new --out or the same "
                              "options")
    model.load_state_dict({"input_keep": model.input_keep.clone(), **ck["model"]})  # older: no input mask
    loss_fn.load_state_dict(ck["loss"])
    opt.load_state_dict(ck["optimizer"])
    torch.set_rng_state(ck["torch_rng"])
    return _TrainState(start_epoch=ck["epoch"] + 1, best=ck["best"], best_epoch=ck["best_epoch"], bad=ck["bad"],
                       history=ck["history"], wall0=ck["wall_s"], best_val=ck.get("best_val", {}),
                       since_drop=ck.get("since_drop", 0))


def _write_checkpoints(out: Path, conf: PoseTrainConfig, model, loss_fn, opt, norm: PositionNormalizer,
                       st: _TrainState, epoch: int, t_start: float) -> None:
    """Write the best weights (``model.pt``, when there are any) and ``checkpoint_last.pt``."""
    if st.best_state is not None:
        cur = model.state_dict()
        model.load_state_dict(st.best_state)
        save_model(out / MODEL_FILE, model, conf, norm, st.best_epoch, st.best,
                   {"pretrained_info": model.pretrained_info})
        model.load_state_dict(cur)
    torch_save_atomic({"config": conf.to_dict(), "model": model.state_dict(), "loss": loss_fn.state_dict(),
                       "optimizer": opt.state_dict(), "torch_rng": torch.get_rng_state(), "epoch": epoch,
                       "best": st.best, "best_epoch": st.best_epoch, "bad": st.bad, "history": st.history,
                       "since_drop": st.since_drop,
                       "best_val": st.best_val, "wall_s": st.wall0 + time.perf_counter() - t_start}, out / LAST_FILE)


def degradation_for(conf: PoseTrainConfig):
    """The training-time degradation at the input size (``None`` without one): the stored model scaled from
    ``degrade_width`` to ``image_size`` (:meth:`nvsaug.augment.degrade.Degradation.at_scale`)."""
    if conf.degrade is None:
        return None
    from nvsaug.augment.degrade import Degradation

    return Degradation.from_dict(conf.degrade).at_scale(conf.image_size / conf.degrade_width)


def _train_epoch(model, loss_fn, opt, norm: PositionNormalizer, ds, conf: PoseTrainConfig, jitter, dev,
                 epoch: int) -> float:
    """One shuffled pass over ``ds`` (generator seeded ``seed·1000 + epoch``); returns the mean batch loss."""
    from nvsaug.augment.degrade import degrade_batch

    model.train()
    gen = torch.Generator().manual_seed(conf.seed * 1000 + epoch)
    loader = torch.utils.data.DataLoader(ds, batch_size=conf.batch_size, shuffle=True, generator=gen,
                                         drop_last=len(ds) > conf.batch_size and len(ds) % conf.batch_size == 1)
    degradation = degradation_for(conf)
    rng = np.random.default_rng([conf.seed, epoch])
    tot, nb = 0.0, 0
    for img, p, q, rendered in loader:
        if degradation is not None and bool(rendered.any()):
            img = torch.from_numpy(degrade_batch(img.numpy(), rendered.numpy(), degradation, conf.degrade_prob, rng))
        x = to_input_tensor(img, conf.colour, jitter).to(dev)
        p, q = p.to(dev), q.to(dev)
        p_n, q_hat = model(x)
        loss, _ = loss_fn(p, q, norm.denormalize_torch(p_n), q_hat)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        tot += float(loss.detach())
        nb += 1
    return tot / max(nb, 1)


def _update_best(st: _TrainState, v: dict, epoch: int, model, opt, conf: PoseTrainConfig) -> None:
    """Keep a new best validation loss (and its weights), else count the epoch as bad and apply the plateau drop."""
    if v["loss"] < st.best:
        st.best, st.best_epoch, st.bad, st.best_val, st.since_drop = v["loss"], epoch, 0, v, 0
        st.best_state = {k: t.detach().clone() for k, t in model.state_dict().items()}
    else:
        st.bad += 1
        st.since_drop += 1
        if conf.lr_drop > 0 and st.since_drop >= conf.lr_drop_patience:
            for g in opt.param_groups:
                g["lr"] *= conf.lr_drop
            st.since_drop = 0


def _write_results(out: Path, conf: PoseTrainConfig, data: dict, norm: PositionNormalizer, model,
                   st: _TrainState, stopped_early: bool, dev, t_start: float) -> dict:
    """Write ``model.pt`` if no epoch did, ``history.csv`` and ``train_summary.json``; returns the summary."""
    history, best_epoch = st.history, st.best_epoch
    if not (out / MODEL_FILE).is_file():  # epochs == 0: store the initial model
        save_model(out / MODEL_FILE, model, conf, norm, -1, float("nan"))
    cols = ["epoch", "train_loss", "val_loss", "val_L_p", "val_L_theta", "val_L_m", "lr", "seconds"]
    atomic_write_text(out / "history.csv", ",".join(cols) + "\n" + "".join(
        ",".join(repr(h[c]) if isinstance(h[c], float) else str(h[c]) for c in cols) + "\n" for h in history))
    summary = {"config": conf.to_dict(), "data": data, "normalizer": norm.to_dict(), "best_epoch": best_epoch,
               "best_val_loss": st.best, "best_val": st.best_val, "epochs_run": len(history),
               "final_train_loss": history[-1]["train_loss"] if history else None,
               "best_epoch_train_loss": next((h["train_loss"] for h in history if h["epoch"] == best_epoch), None),
               "stopped_early": stopped_early or st.bad >= conf.patience, "device": str(dev),
               "wall_s": st.wall0 + time.perf_counter() - t_start, "torch": torch.__version__,
               "pretrained_info": model.pretrained_info, "finished": True}
    atomic_write_json(out / SUMMARY_FILE, summary)
    return summary


def train_one(conf: PoseTrainConfig, train: PoseSamples, val: PoseSamples | None, out: Path,
              device: str = "auto", resume: bool = False, progress: bool = True,
              cache: dict | None = None, checkpoint_every: int = 5) -> dict:
    """Train one configuration into ``out``; returns the summary dict (also ``out/train_summary.json``).

    The best weights are kept in memory and written (with ``checkpoint_last.pt``) every
    ``checkpoint_every`` epochs and at the end, so ``--resume`` loses at most that many epochs.
    """
    conf.validate()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = _data_info(train, val)
    if not resume and _summary_matches(out, conf, data):
        return json.loads((out / SUMMARY_FILE).read_text())
    dev = resolve_device(device)
    seed_everything(conf.seed)
    cache = cache if cache is not None else {}
    tr_img = _cached_images(cache, "train", train, conf, progress)
    va_img = _cached_images(cache, "val", val, conf, progress) if val is not None else None

    norm, model, loss_fn, opt, jitter = _build_model(conf, train, val, dev)
    ds = PoseTensorDataset(tr_img, train.positions, train.quats, train.rendered_flags())

    last = out / LAST_FILE
    st = _resume_state(last, conf, model, loss_fn, opt) if resume and last.is_file() else _TrainState()
    t_start = time.perf_counter()
    stopped_early = False
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=conf.epochs, initial=st.start_epoch, desc=f"train {conf.name}", unit="epoch")
    for epoch in range(st.start_epoch, conf.epochs):
        if st.bad >= conf.patience:
            stopped_early = True
            break
        te = time.perf_counter()
        train_loss = _train_epoch(model, loss_fn, opt, norm, ds, conf, jitter, dev, epoch)
        if va_img is not None:
            v = evaluate_loss(model, loss_fn, norm, va_img, val.positions, val.quats, conf, dev)
        else:
            v = {"loss": train_loss, "L_p": float("nan"), "L_theta": float("nan"), "L_m": float("nan")}
        st.history.append({"epoch": epoch, "train_loss": train_loss, "val_loss": v["loss"], "val_L_p": v["L_p"],
                           "val_L_theta": v["L_theta"], "val_L_m": v.get("L_m", float("nan")),
                           "lr": opt.param_groups[0]["lr"], "seconds": time.perf_counter() - te})
        _update_best(st, v, epoch, model, opt, conf)
        if (epoch + 1) % max(checkpoint_every, 1) == 0 or epoch + 1 == conf.epochs or st.bad >= conf.patience:
            _write_checkpoints(out, conf, model, loss_fn, opt, norm, st, epoch, t_start)
        if bar is not None:
            bar.set_postfix(train=f"{train_loss:.3f}", val=f"{v['loss']:.3f}", best=st.best_epoch)
            bar.update(1)
    if bar is not None:
        bar.close()
    return _write_results(out, conf, data, norm, model, st, stopped_early, dev, t_start)


def grid_configs(conf: PoseTrainConfig) -> list[PoseTrainConfig]:
    """lr × weight decay (× β for the β-loss) from ``conf.grid_*`` (lr: by optimizer unless ``grid_lr``)."""
    betas = conf.grid_beta if conf.loss == "beta" else [conf.beta]
    lrs = conf.grid_lr if conf.grid_lr else GRID_LR[conf.optimizer]
    return [replace(conf, lr=lr, weight_decay=wd, beta=b)
            for lr, wd, b in itertools.product(lrs, conf.grid_weight_decay, betas)]


def _dataset_files(args: list[str | Path]) -> list[Path]:
    """The files of ``PATH[:SPLIT]`` datasets that training reads (the stage fingerprints their content)."""
    from nvsaug.dataset import dataset_files
    from nvsaug.trainers.data import parse_dataset_arg

    return [f for r in sorted({Path(parse_dataset_arg(a)[0]) for a in args}) for f in dataset_files(r)]


def main(conf: PoseTrainConfig, train: list[str | Path], val: str | Path | list[str | Path] | None, out: Path | str,
         device: str = "auto", resume: bool = False, grid: bool = False, progress: bool = True,
         overwrite: bool = False) -> Path:
    """The train-pose stage: train into ``out`` (see :mod:`nvsaug.trainers.checkpoint` for the folder). ``train``/
    ``val`` are ``PATH`` or ``PATH:SPLIT`` (``val`` may be a list: its rows are pooled into one validation set).
    With ``grid``, every :func:`grid_configs` run goes to ``out/grid/<tag>/`` and the one with the lowest
    validation ``L_m`` is copied to ``out``. Returns ``out``.

    The stage rule of :mod:`nvsaug.stage` for an in-place build: a finished run with the same config and data
    returns at once; an ``out`` made from others is used only with ``overwrite`` (or ``resume``, which continues
    its ``checkpoint_last.pt``); an unfinished run's folder is reused."""
    from nvsaug import stage

    out = Path(out)
    if not train:
        raise ConfigError("no training dataset given (--train PATH[:split] ...)")
    tr = load_samples(list(train))
    vals = list(val) if isinstance(val, (list, tuple)) else ([val] if val else [])
    va = load_samples(vals) if vals else None
    config = {"conf": conf.to_dict(), "train": [str(t) for t in train], "val": [str(v) for v in vals], "grid": grid}
    inputs = {"train": _dataset_files(list(train)), "val": _dataset_files(vals)}
    fp = stage.fingerprint(config, inputs)
    if not resume and stage.is_finished(out, fp) and (out / MODEL_FILE).is_file():
        return out
    stage.claim(out, fp, overwrite or resume, partial=lambda o: (o / LAST_FILE).is_file())
    (out / stage.MARKER).unlink(missing_ok=True)
    _train_into(conf, tr, va, out, device, resume, grid, progress)
    stage.mark(out, "train-pose", fp, config, inputs)
    return out


def _train_into(conf: PoseTrainConfig, tr: PoseSamples, va: PoseSamples | None, out: Path, device: str,
                resume: bool, grid: bool, progress: bool) -> None:
    """One run, or the grid's runs under ``out/grid/<tag>/`` with the best copied to ``out``."""
    cache: dict = {}
    if not grid:
        train_one(conf, tr, va, out, device, resume, progress, cache)
        return
    if va is None:
        raise ConfigError("--grid needs a validation set (--val PATH[:split])")
    results = []
    for c in grid_configs(conf):
        tag = f"lr{c.lr:g}_wd{c.weight_decay:g}" + (f"_beta{c.beta:g}" if c.loss == "beta" else "")
        s = train_one(c, tr, va, out / "grid" / tag, device, resume, progress, cache)
        results.append({"tag": tag, "lr": c.lr, "weight_decay": c.weight_decay, "beta": c.beta,
                        "val_L_m": s["best_val"].get("L_m", float("inf")), "best_val_loss": s["best_val_loss"]})
    win = min(results, key=lambda r: r["val_L_m"])
    for f in (MODEL_FILE, LAST_FILE, "history.csv", SUMMARY_FILE):
        shutil.copyfile(out / "grid" / win["tag"] / f, out / f)
    atomic_write_json(out / "grid.json", {"results": results, "best": win})
