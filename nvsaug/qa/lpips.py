"""LPIPS (Zhang et al., CVPR 2018) from a user-given weights file; nothing is downloaded.

``d(x, x̂) = Σ_l mean_hw ‖ w_l ⊙ (φ̂_l(x) − φ̂_l(x̂)) ‖²`` where ``φ̂_l`` are the channel-normalised
(``φ / ‖φ‖₂`` over channels) ReLU activations of layer ``l`` of AlexNet or VGG16 applied to the input
scaled to ``[-1, 1]`` and shifted/scaled by the LPIPS constants, and ``w_l`` are the learnt 1×1 weights.

Weights file: a torch state dict (``torch.save``) in the layout of the reference ``lpips.LPIPS`` module:
backbone convolutions ``net.slice{k}.{i}.weight|bias`` (``i`` = index in torchvision's ``features``) or
``features.{i}.weight|bias``, and linear layers ``lin{l}.model.1.weight`` (or ``lin{l}.weight``) of shape
``(1, C_l, 1, 1)``. The backbone (alex / vgg) is recognised from the linear-layer widths.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from nvsaug.errors import ConfigError, NvsaugError

# layer widths and the index in torchvision's ``features`` after which each LPIPS tap is taken
BACKBONES = {
    "alex": {"channels": [64, 192, 384, 256, 256], "taps": [1, 4, 7, 9, 11]},
    "vgg": {"channels": [64, 128, 256, 512, 512], "taps": [3, 8, 15, 22, 29]},
}
SHIFT = (-0.030, -0.088, -0.188)


def build_features(name: str):
    """The ``features`` stack of torchvision's AlexNet / VGG16 (same layer indices), without the classifier."""
    import torch.nn as nn

    if name == "alex":
        return nn.Sequential(
            nn.Conv2d(3, 64, 11, stride=4, padding=2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(64, 192, 5, padding=2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(192, 384, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(384, 256, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2))
    if name == "vgg":
        layers, c = [], 3
        for v in (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"):
            if v == "M":
                layers.append(nn.MaxPool2d(2, 2))
            else:
                layers += [nn.Conv2d(c, v, 3, padding=1), nn.ReLU(inplace=True)]
                c = v
        return nn.Sequential(*layers)
    raise ConfigError(f"unknown LPIPS backbone {name!r} (alex | vgg)")
SCALE = (0.458, 0.448, 0.450)


class LpipsWeightsError(NvsaugError):
    pass


class LPIPS:
    """Callable ``lpips(a, b) -> float`` on RGB images (uint8 or float [0, 1]), CPU torch."""

    def __init__(self, weights: Path | str):
        import torch

        path = Path(weights)
        if not path.is_file():
            raise LpipsWeightsError(f"{path}: LPIPS weights file not found")
        from nvsaug.files import CheckpointError, torch_load

        try:
            sd = torch_load(path, "cpu", "LPIPS weights file", "give the lpips package's .pth state dict")
        except CheckpointError as e:
            raise LpipsWeightsError(str(e)) from None
        if isinstance(sd, dict) and "state_dict" in sd and isinstance(sd["state_dict"], dict):
            sd = sd["state_dict"]
        lins: dict[int, "torch.Tensor"] = {}
        convs: dict[int, dict[str, "torch.Tensor"]] = {}
        for k, v in sd.items():
            m = re.fullmatch(r"(?:module\.)?lin(\d)(?:\.model\.1)?\.weight", k)
            if m:
                lins[int(m.group(1))] = v.float()
                continue
            m = re.fullmatch(r"(?:module\.)?(?:net\.slice\d\.|net\.features\.|features\.)(\d+)\.(weight|bias)", k)
            if m:
                convs.setdefault(int(m.group(1)), {})[m.group(2)] = v.float()
        if sorted(lins) != [0, 1, 2, 3, 4]:
            raise LpipsWeightsError(f"{path}: expected linear layers lin0..lin4 "
                                    f"('lin{{l}}.model.1.weight'), found {sorted(lins)}")
        widths = [int(lins[i].shape[1]) for i in range(5)]
        name = next((n for n, b in BACKBONES.items() if b["channels"] == widths), None)
        if name is None:
            raise LpipsWeightsError(f"{path}: linear widths {widths} match neither alex "
                                    f"{BACKBONES['alex']['channels']} nor vgg {BACKBONES['vgg']['channels']}")
        feats = build_features(name)
        conv_idx = [i for i, m in enumerate(feats) if isinstance(m, torch.nn.Conv2d)]
        missing = [i for i in conv_idx if i not in convs or set(convs[i]) != {"weight", "bias"}]
        if missing:
            raise LpipsWeightsError(f"{path}: backbone ({name}) convolution(s) {missing} missing "
                                    "('net.slice{k}.{i}.weight/bias' or 'features.{i}.weight/bias')")
        with torch.no_grad():
            for i in conv_idx:
                if feats[i].weight.shape != convs[i]["weight"].shape:
                    raise LpipsWeightsError(f"{path}: conv {i} has shape {tuple(convs[i]['weight'].shape)}, "
                                            f"expected {tuple(feats[i].weight.shape)}")
                feats[i].weight.copy_(convs[i]["weight"])
                feats[i].bias.copy_(convs[i]["bias"])
        self.backbone = name
        self.features = feats.eval()
        self.taps = BACKBONES[name]["taps"]
        self.lins = [lins[i] for i in range(5)]
        self._torch = torch
        self.shift = torch.tensor(SHIFT).view(1, 3, 1, 1)
        self.scale = torch.tensor(SCALE).view(1, 3, 1, 1)

    def _acts(self, x):
        out, h = [], x
        last = self.taps[-1]
        for i, layer in enumerate(self.features):
            h = layer(h)
            if i in self.taps:
                out.append(h)
            if i == last:
                break
        return out

    def __call__(self, a: np.ndarray, b: np.ndarray) -> float:
        from nvsaug.metrics import to_float

        torch = self._torch
        fa, fb = to_float(a), to_float(b)
        if fa.shape != fb.shape:
            raise ValueError(f"images differ in shape: {fa.shape} vs {fb.shape}")
        x = torch.from_numpy(np.stack([fa, fb])).permute(0, 3, 1, 2).float() * 2.0 - 1.0
        x = (x - self.shift) / self.scale
        with torch.no_grad():
            total = 0.0
            for act, w in zip(self._acts(x), self.lins):
                n = act / (act.pow(2).sum(dim=1, keepdim=True).sqrt() + 1e-10)
                diff = (n[0:1] - n[1:2]) ** 2
                total += float(torch.nn.functional.conv2d(diff, w).mean())
        return total


def save_random_weights(path: Path | str, backbone: str = "alex", seed: int = 0) -> Path:
    """Write a randomly initialised LPIPS weights file in the reference layout (for tests only)."""
    import torch

    torch.manual_seed(seed)
    feats = build_features(backbone)
    taps = BACKBONES[backbone]["taps"]
    sd = {}
    k = 0
    for i, m in enumerate(feats):
        if isinstance(m, torch.nn.Conv2d):
            sd[f"net.slice{k + 1}.{i}.weight"] = m.weight.detach().clone()
            sd[f"net.slice{k + 1}.{i}.bias"] = m.bias.detach().clone()
        if i in taps:
            k += 1
    for l, c in enumerate(BACKBONES[backbone]["channels"]):
        sd[f"lin{l}.model.1.weight"] = torch.rand(1, c, 1, 1) / c
    torch.save(sd, path)
    return Path(path)
