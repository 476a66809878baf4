"""Model folders and checkpoints.

``MODEL/`` (written by ``nvsaug train-pose``)::

    model.pt            best model: {"format", "config", "normalizer", "state_dict", "epoch", "val_loss"}
    checkpoint_last.pt  last epoch + optimiser/RNG state + history (for --resume)
    history.csv         epoch,train_loss,val_loss,val_L_p,val_L_theta,lr,seconds
    train_summary.json  config, normaliser, best epoch, losses, wall time, data
"""

from __future__ import annotations

from pathlib import Path

import torch

from nvsaug.device import resolve_device  # noqa: F401 - re-exported: the one meaning of --device auto
from nvsaug.files import CheckpointError, torch_load, torch_save_atomic
from nvsaug.trainers.config import PoseTrainConfig, reconcile_name
from nvsaug.trainers.data import PositionNormalizer

FORMAT = "nvsaug-pose/1"
MODEL_FILE = "model.pt"
LAST_FILE = "checkpoint_last.pt"


def save_model(path: Path | str, model, conf: PoseTrainConfig, norm: PositionNormalizer, epoch: int,
               val_loss: float, extra: dict | None = None) -> Path:
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    return torch_save_atomic({"format": FORMAT, "config": conf.to_dict(), "normalizer": norm.to_dict(),
                              "state_dict": state, "epoch": int(epoch), "val_loss": float(val_loss),
                              **(extra or {})}, path)


def model_file(model: Path | str) -> Path:
    """``model.pt`` of a model folder (or the file itself); raises naming it and the fix when it is absent."""
    from nvsaug.errors import NvsaugError

    model = Path(model)
    f = model / MODEL_FILE if model.is_dir() else model
    if not f.is_file():
        raise NvsaugError(f"{f}: model file not found; train one with `nvsaug train-pose ... --out MODEL`")
    return f


def read_checkpoint(path: Path | str) -> dict:
    """Read ``model.pt`` (or a model folder containing it); errors name the file and the fix."""
    path = Path(path)
    if path.is_dir():
        path = path / MODEL_FILE
    ck = torch_load(path, "cpu", "pose model", "train one with `nvsaug train-pose ... --out MODEL`")
    if ck.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an nvsaug pose model (format {ck.get('format')!r}, expected {FORMAT!r}); "
                              "retrain with `nvsaug train-pose`")
    return ck


def load_model(path: Path | str, device: str | torch.device = "cpu"):
    """→ (model in eval mode on ``device``, config, position normaliser)."""
    from nvsaug.trainers.models import PoseRegressor

    ck = read_checkpoint(path)
    conf = reconcile_name(PoseTrainConfig.from_dict({**ck["config"], "pretrained": None}))
    model = PoseRegressor(conf)
    sd = dict(ck["state_dict"])
    sd.setdefault("input_keep", torch.ones_like(model.input_keep))   # models written before the input mask
    model.load_state_dict(sd)
    conf.pretrained = ck["config"].get("pretrained")
    dev = resolve_device(device) if isinstance(device, str) else device
    return model.to(dev).eval(), conf, PositionNormalizer.from_dict(ck["normalizer"])
