"""Headless OpenGL for pyrender: the one place that imports it.

- ``PYOPENGL_PLATFORM`` defaults to ``osmesa`` (Mesa llvmpipe; see docs/setup.md), ``egl`` also works.
- torch/torchvision are imported *before* pyrender: torchvision pulls in triton, whose LLVM clashes with
  the LLVM that Mesa's llvmpipe has already loaded — ``import pyrender`` (and a render) followed by
  ``import torchvision`` segfaults the process, while the reverse order is fine.
"""

from __future__ import annotations

import os


def load_pyrender():
    """Return the ``pyrender`` module, safely importable beside torch in one process."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    try:
        import torch  # noqa: F401
        import torchvision  # noqa: F401
    except ImportError:  # pragma: no cover - torch is a dependency; rendering alone still works
        pass
    import pyrender

    return pyrender
