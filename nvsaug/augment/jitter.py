"""Colour jitter as a training-time transform (brightness, contrast, saturation, hue).

A thin, typed wrapper over :class:`torchvision.transforms.ColorJitter`: each factor is drawn uniformly
per image from ``[max(0, 1 − a), 1 + a]`` (hue from ``[−h, h]``) using torch's global RNG, so a run
seeded with ``torch.manual_seed`` is repeatable. Input: float tensor (3, H, W) in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass
from nvsaug.errors import ConfigError


@dataclass
class JitterConfig:
    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.4
    hue: float = 0.1

    def validate(self) -> "JitterConfig":
        for k in ("brightness", "contrast", "saturation"):
            if getattr(self, k) < 0:
                raise ConfigError(f"jitter {k} must be >= 0, got {getattr(self, k)}")
        if not 0 <= self.hue <= 0.5:
            raise ConfigError(f"jitter hue must be in [0, 0.5], got {self.hue}")
        return self


def color_jitter(conf: JitterConfig | None = None):
    """The torchvision ``ColorJitter`` for ``conf`` (defaults: 0.4, 0.4, 0.4, 0.1)."""
    from torchvision.transforms import ColorJitter

    conf = (conf or JitterConfig()).validate()
    return ColorJitter(brightness=conf.brightness, contrast=conf.contrast, saturation=conf.saturation,
                       hue=conf.hue)
