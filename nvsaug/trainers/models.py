"""PoseNet-style regressors on torchvision backbones (``weights=None``; never downloaded).

- CNN:       backbone → FC ``feature_dim`` (ReLU) → dropout → position (3) | quaternion (4).
- CNN+LSTM:  backbone → FC 2048 (ReLU) → reshape 32×64 → four LSTMs (hidden 256): rows top→bottom and
             bottom→top (64-d inputs, 32 steps), columns left→right and right→left (32-d inputs, 64 steps);
             last hidden states concatenated (4·256) → dropout → position | quaternion (Walch et al. 2017).
- Grayscale: the first convolution takes one channel; its weights are the sum of the RGB weights, so a
             gray image ``g`` gives the response the RGB network gives to ``(g, g, g)``.

:meth:`PoseRegressor.encode` is the deterministic part (run once per image); :meth:`PoseRegressor.head`
is dropout + regressors (resampled for MC dropout). The quaternion output is raw (normalise before use);
:meth:`forward` returns ``(position in [−1, 1] units, raw quaternion)``.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torchvision
from torch import nn

from nvsaug.errors import ConfigError, NvsaugError
from nvsaug.trainers.config import PoseTrainConfig

#: ImageNet statistics; grayscale uses their channel means.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
GRAY_MEAN = (sum(IMAGENET_MEAN) / 3,)
GRAY_STD = (sum(IMAGENET_STD) / 3,)


def _first_conv_owner(net: nn.Module, backbone: str) -> tuple[nn.Module, str]:
    if backbone == "googlenet":
        return net.conv1, "conv"
    return net, "conv1"


def build_backbone(name: str) -> tuple[nn.Module, int]:
    """A torchvision backbone with its classifier replaced by identity, and its feature size."""
    if name == "googlenet":
        net = torchvision.models.googlenet(weights=None, aux_logits=False, init_weights=True)
    elif name in ("resnet18", "resnet34", "resnet50"):
        net = getattr(torchvision.models, name)(weights=None)
    else:
        raise ConfigError(f"unknown backbone {name!r}")
    dim = net.fc.in_features
    net.fc = nn.Identity()
    return net, dim


def load_backbone_weights(net: nn.Module, path: Path | str) -> dict:
    """Load a (torchvision-keyed) state dict from a user file into ``net``; the classifier is skipped.

    Accepts a plain state dict or a dict with a ``state_dict``/``model`` entry. Raises ``ValueError``
    naming the file when no backbone weight matches.
    """
    path = Path(path)
    if not path.is_file():
        raise NvsaugError(f"{path}: pretrained weights file not found (give a torchvision state dict .pth)")
    from nvsaug.files import torch_load

    sd = torch_load(path, "cpu", "pretrained weights file", "give a torchvision state dict .pth")
    if isinstance(sd, dict) and not any(isinstance(v, torch.Tensor) for v in sd.values()):
        for key in ("state_dict", "model"):
            if key in sd:
                sd = sd[key]
                break
    sd = {k.removeprefix("module."): v for k, v in sd.items()}
    head = sorted(k for k in sd if k.startswith("fc."))
    sd = {k: v for k, v in sd.items() if k not in head}
    own = net.state_dict()
    matched = {k: v for k, v in sd.items() if k in own and own[k].shape == v.shape}
    if not matched:
        raise NvsaugError(f"{path}: no tensor matches the backbone's keys/shapes; is it the right architecture?")
    net.load_state_dict(matched, strict=False)
    return {"loaded": len(matched), "skipped": head + sorted(set(sd) - set(matched)),
            "missing": sorted(set(own) - set(matched))}


def to_grayscale_input(net: nn.Module, backbone: str) -> None:
    """Replace the first convolution by a 1-channel one whose kernel is the sum over the RGB kernels."""
    owner, attr = _first_conv_owner(net, backbone)
    old: nn.Conv2d = getattr(owner, attr)
    new = nn.Conv2d(1, old.out_channels, old.kernel_size, old.stride, old.padding, old.dilation,
                    old.groups, old.bias is not None, old.padding_mode)
    with torch.no_grad():
        new.weight.copy_(old.weight.sum(dim=1, keepdim=True))
        if old.bias is not None:
            new.bias.copy_(old.bias)
    setattr(owner, attr, new)


def first_conv(net: nn.Module, backbone: str) -> nn.Conv2d:
    owner, attr = _first_conv_owner(net, backbone)
    return getattr(owner, attr)


class LSTMReduction(nn.Module):
    """Four directional LSTMs over the 2048 feature reshaped to 32×64 → (B, 4·hidden)."""

    def __init__(self, hidden: int = 256, rows: int = 32, cols: int = 64):
        super().__init__()
        self.rows, self.cols = rows, cols
        self.lstm_rows = nn.LSTM(cols, hidden, batch_first=True, bidirectional=True)  # up→down, down→up
        self.lstm_cols = nn.LSTM(rows, hidden, batch_first=True, bidirectional=True)  # left→right, right→left
        self.out_dim = 4 * hidden

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        m = f.reshape(f.shape[0], self.rows, self.cols)
        _, (h_r, _) = self.lstm_rows(m)                  # (2, B, H)
        _, (h_c, _) = self.lstm_cols(m.transpose(1, 2))  # (2, B, H)
        return torch.cat([h_r[0], h_r[1], h_c[0], h_c[1]], dim=1)


class PoseRegressor(nn.Module):
    def __init__(self, conf: PoseTrainConfig):
        super().__init__()
        self.conf = conf
        self.backbone, bdim = build_backbone(conf.backbone)
        self.pretrained_info: dict | None = None
        if conf.pretrained:
            self.pretrained_info = load_backbone_weights(self.backbone, conf.pretrained)
        if conf.colour == "gray":
            to_grayscale_input(self.backbone, conf.backbone)
        self.fc = nn.Sequential(nn.Linear(bdim, conf.feature_dim), nn.ReLU(inplace=True))
        if conf.arch == "lstm":
            self.reduce: nn.Module = LSTMReduction(conf.lstm_hidden)
            hdim = self.reduce.out_dim
        else:
            self.reduce = nn.Identity()
            hdim = conf.feature_dim
        self.dropout = nn.Dropout(conf.dropout)
        self.fc_pos = nn.Linear(hdim, 3)
        self.fc_quat = nn.Linear(hdim, 4)
        with torch.no_grad():  # start near the identity rotation, positions near the centre
            self.fc_quat.bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0]))
        # static-overlay mask of the input (1 = use, 0 = a burned-in clock, a tether: set to the normalised mean, 0,
        # in every image, real or rendered, at training and at test time); saved in the state dict
        self.register_buffer("input_keep", torch.ones(1, 1, conf.image_size, conf.image_size))

    def set_input_mask(self, keep) -> None:
        """``keep`` (S, S) bool/0-1 array at the input size, or None (use every pixel)."""
        k = torch.ones_like(self.input_keep) if keep is None else torch.as_tensor(keep, dtype=torch.float32)
        self.input_keep.copy_(k.reshape(self.input_keep.shape))

    @property
    def in_channels(self) -> int:
        return 1 if self.conf.colour == "gray" else 3

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Deterministic features before dropout (run once per image for MC dropout); masked input pixels are 0."""
        return self.reduce(self.fc(self.backbone(x * self.input_keep)))

    def head(self, z: torch.Tensor, mc: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Dropout + regressors → (normalised position, raw quaternion). ``mc`` forces dropout on."""
        z = nn.functional.dropout(z, self.conf.dropout, training=self.training or mc)
        return self.fc_pos(z), self.fc_quat(z)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.head(self.encode(x))
