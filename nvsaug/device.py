"""The one meaning of ``--device``: ``auto`` → CUDA when available, else CPU; anything else as given."""

from __future__ import annotations


def resolve_device(device="auto"):
    """``torch.device`` for ``device`` (``auto``: CUDA if available, else CPU; ``mps`` only when asked)."""
    import torch

    if isinstance(device, torch.device):
        return device
    if device in (None, "", "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        return torch.device(device)
    except RuntimeError:
        from nvsaug.errors import ConfigError

        raise ConfigError(f"--device {device!r} is not a torch device; use auto, cpu, cuda or cuda:N") from None
