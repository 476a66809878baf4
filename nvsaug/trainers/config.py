"""Typed training configuration and the named configurations ``C1``…``C6`` of the paper.

The paper's table of configurations (architecture, backbone, loss, colour) with its protocol's optimizer
(SGD for C1–C3, Adam for C4–C6):

====  ==========  =========  ======  =========  =========
name  arch        backbone   loss    colour     optimizer
====  ==========  =========  ======  =========  =========
C1    cnn         googlenet  beta    rgb        sgd
C2    cnn         googlenet  d       gray       sgd
C3    cnn         googlenet  d       rgb        sgd
C4    cnn         resnet50   d       rgb        adam
C5    lstm        googlenet  d       rgb        adam
C6    lstm        resnet50   d       rgb        adam
====  ==========  =========  ======  =========  =========

Any field can be overridden (``--backbone resnet18`` for a CPU-sized variant, ``--lr`` …); a change of the
loss or colour makes it another model, and the name is only a starting point. Until 2026-12 the names meant
another ladder (C2 cnn/resnet50/β/rgb, C3 lstm/resnet50/β/rgb, C4 lstm/resnet50/d/rgb, C5 lstm/resnet50/β/gray,
C6 lstm/resnet50/d/gray); a model saved under that ladder keeps its stored fields, and
:func:`reconcile_name` renames it ``legacy-Ck`` so it is never reported as today's ``Ck``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from nvsaug.errors import ConfigError

ARCHS = ("cnn", "lstm")
BACKBONES = ("googlenet", "resnet18", "resnet34", "resnet50")
COLOURS = ("rgb", "gray")
OPTIMIZERS = ("adam", "sgd")


@dataclass
class PoseTrainConfig:
    """Everything that defines a pose-regressor training run (stored in the checkpoint)."""

    name: str = "custom"
    arch: str = "cnn"              # "cnn" | "lstm"
    backbone: str = "resnet50"
    colour: str = "rgb"            # "rgb" | "gray"
    loss: str = "d"                # "beta" | "d" | "learned"
    beta: float = 500.0            # β of the β-loss
    d: float = 3.0                 # d of the d-loss (m): mean camera-to-structure distance
    approx_angle: bool = False     # train with θ ≈ (π/2)(1 − |r|) instead of the exact angle
    feature_dim: int = 2048        # FC after the backbone
    lstm_hidden: int = 256
    dropout: float = 0.5
    image_size: int = 224          # inputs rescaled directly to image_size² (no crop)
    optimizer: str = "adam"
    lr: float = 1e-4
    weight_decay: float = 0.0
    momentum: float = 0.9          # SGD only
    batch_size: int = 32
    epochs: int = 100
    patience: int = 10             # early stopping on validation loss (epochs without improvement)
    lr_drop: float = 0.0           # > 0: lr ← lr·lr_drop after lr_drop_patience epochs without a new best val loss
    lr_drop_patience: int = 2
    jitter: bool = False           # colour jitter at training time (nvsaug.augment.jitter)
    jitter_brightness: float = 0.4
    jitter_contrast: float = 0.4
    jitter_saturation: float = 0.4
    jitter_hue: float = 0.1
    # training-time degradation of the rendered rows (nvsaug.augment.degrade, "At training time"): the fitted
    # model's fields, the image width it was fitted at, and the share of rendered rows degraded per epoch
    degrade: dict | None = None
    degrade_width: int = 0
    degrade_prob: float = 0.5
    seed: int = 0
    pretrained: str | None = None  # state-dict file for the backbone (never downloaded)
    grid_lr: list[float] | None = None  # None: GRID_LR of the optimizer
    grid_weight_decay: list[float] = field(default_factory=lambda: [0.0, 1e-4])
    grid_beta: list[float] = field(default_factory=lambda: [100.0, 500.0])

    def validate(self) -> "PoseTrainConfig":
        checks = [("arch", ARCHS), ("backbone", BACKBONES), ("colour", COLOURS), ("optimizer", OPTIMIZERS),
                  ("loss", ("beta", "d", "learned"))]
        for key, allowed in checks:
            if getattr(self, key) not in allowed:
                raise ConfigError(f"config field '{key}' must be one of {allowed}, got {getattr(self, key)!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.image_size < 16:
            raise ConfigError(f"image_size must be >= 16, got {self.image_size}")
        if not 0.0 <= self.lr_drop < 1.0 or self.lr_drop_patience < 1:
            raise ConfigError(f"lr_drop must be in [0, 1) and lr_drop_patience >= 1, got {self.lr_drop}, "
                              f"{self.lr_drop_patience}")
        if self.batch_size < 1 or self.epochs < 0:
            raise ConfigError("batch_size must be >= 1 and epochs >= 0")
        if not 0.0 <= self.degrade_prob <= 1.0 or (self.degrade is not None and self.degrade_width < 1):
            raise ConfigError(f"degrade_prob must be in [0, 1] and degrade_width >= 1 with a degrade model, got "
                              f"{self.degrade_prob}, {self.degrade_width}")
        if self.degrade is not None:
            from nvsaug.augment.degrade import Degradation

            Degradation.from_dict(self.degrade, "config field 'degrade'")
        if self.arch == "lstm" and self.feature_dim != 2048:
            raise ConfigError("the LSTM head reshapes the 2048 feature to 32×64: feature_dim must be 2048")
        return self

    def to_dict(self) -> dict:
        """All fields; without a degradation model its three fields are left out, so the stored config (and the
        key of a finished run) of a model trained without one is what it was before they existed."""
        d = asdict(self)
        if d["degrade"] is None:
            for k in ("degrade", "degrade_width", "degrade_prob"):
                d.pop(k)
        return d

    @staticmethod
    def from_dict(d: dict) -> "PoseTrainConfig":
        known = {f.name for f in fields(PoseTrainConfig)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown config field(s) {sorted(unknown)}; known: {sorted(known)}")
        return PoseTrainConfig(**d).validate()


#: the learning rates ``--grid`` tries by optimizer (unless ``grid_lr`` is given)
GRID_LR = {"sgd": [1e-3, 1e-2], "adam": [1e-4, 1e-3]}
#: the learning rate a named config starts from, by optimizer (the paper grid-searches it: ``--grid``)
DEFAULT_LR = {"sgd": 1e-2, "adam": 1e-4}

NAMED_CONFIGS: dict[str, dict] = {
    "C1": dict(arch="cnn", backbone="googlenet", loss="beta", colour="rgb", optimizer="sgd"),
    "C2": dict(arch="cnn", backbone="googlenet", loss="d", colour="gray", optimizer="sgd"),
    "C3": dict(arch="cnn", backbone="googlenet", loss="d", colour="rgb", optimizer="sgd"),
    "C4": dict(arch="cnn", backbone="resnet50", loss="d", colour="rgb", optimizer="adam"),
    "C5": dict(arch="lstm", backbone="googlenet", loss="d", colour="rgb", optimizer="adam"),
    "C6": dict(arch="lstm", backbone="resnet50", loss="d", colour="rgb", optimizer="adam"),
}
#: what fixes a named config's identity: a model whose stored fields differ here is not that config
IDENTITY_FIELDS = ("arch", "loss", "colour")


def named_config(name: str, **overrides) -> PoseTrainConfig:
    """``C1``…``C6`` (case-insensitive) or ``custom``, with ``None``-valued overrides ignored."""
    key = name.upper()
    if key != "CUSTOM" and key not in NAMED_CONFIGS:
        raise ConfigError(f"unknown config {name!r}; choose one of {sorted(NAMED_CONFIGS)} or 'custom'")
    named = NAMED_CONFIGS.get(key, {})
    base = PoseTrainConfig(name=key if key != "CUSTOM" else "custom", **named,
                           **({"lr": DEFAULT_LR[named["optimizer"]]} if named else {}))
    over = {k: v for k, v in overrides.items() if v is not None}
    if "optimizer" in over and "lr" not in over and named:
        over["lr"] = DEFAULT_LR[over["optimizer"]]
    return replace(base, **over).validate()


def reconcile_name(conf: PoseTrainConfig) -> PoseTrainConfig:
    """A stored config named ``Ck`` whose arch / loss / colour are not today's ``Ck``: renamed ``legacy-Ck``.

    Its stored fields decide what the model is; only the name changes, so no report calls it ``Ck``."""
    named = NAMED_CONFIGS.get(str(conf.name).upper())
    if named and any(getattr(conf, k) != named[k] for k in IDENTITY_FIELDS):
        return replace(conf, name=f"legacy-{str(conf.name).upper()}")
    return conf
