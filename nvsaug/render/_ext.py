"""JIT build of the fused C++/OpenMP kernels: the hash-grid encoding and occupancy marching (``csrc/hashgrid.cpp``),
the gradient-free volume compositing of renders (``csrc/composite.cpp``) and the training composite through
water with its gradients (``csrc/composite_train.cpp``).

Built once with :func:`torch.utils.cpp_extension.load` (ninja) into
``$NVSAUG_EXT_DIR`` or ``~/.cache/nvsaug/torch_ext/<torch version>/``; later imports reuse the cached
build. If the build fails (no compiler), :func:`load_hashgrid_ext` warns once and returns ``None``
so that callers fall back to the pure-torch encoding.
"""

from __future__ import annotations

import os
import threading
import warnings
from pathlib import Path

_LOCK = threading.Lock()
_EXT = None
_TRIED = False
_ERROR: str | None = None

CSRC = Path(__file__).resolve().parent / "csrc"


def ext_build_dir() -> Path:
    import torch

    root = os.environ.get("NVSAUG_EXT_DIR")
    base = Path(root) if root else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "nvsaug" / "torch_ext"
    d = base / f"torch{torch.__version__.replace('+', '_')}"
    d.mkdir(parents=True, exist_ok=True)
    return d


def load_hashgrid_ext(verbose: bool = False):
    """The compiled module (``forward``, ``backward``, ``num_threads``) or ``None`` if it cannot be built."""
    global _EXT, _TRIED, _ERROR
    if _TRIED:
        return _EXT
    with _LOCK:
        if _TRIED:
            return _EXT
        try:
            from torch.utils.cpp_extension import load

            flags = ["-O3", "-fopenmp", "-march=native", "-ffp-contract=off"]
            sources = [str(CSRC / name) for name in ("hashgrid.cpp", "composite.cpp", "composite_train.cpp")]
            _EXT = load(name="nvsaug_hashgrid", sources=sources, extra_cflags=flags,
                        extra_ldflags=["-fopenmp"], build_directory=str(ext_build_dir()), verbose=verbose)
        except Exception as e:  # noqa: BLE001 - any build failure means: fall back to torch
            _ERROR = f"{type(e).__name__}: {e}"
            _EXT = None
            warnings.warn(f"nvsaug: fused hash-grid kernel unavailable, using the pure-torch encoding "
                          f"(slower). Build error: {_ERROR[:500]}", RuntimeWarning, stacklevel=2)
        _TRIED = True
    return _EXT


def build_error() -> str | None:
    """Why the last build failed (``None`` if it succeeded or was not tried)."""
    return _ERROR
