"""Reading files that may come from someone else: no code runs, no unbounded decode.

- :func:`torch_load` loads a ``.pt`` file with ``weights_only=True``: tensors and plain containers
  (dict, list, tuple, str, int, float, bool, None) only. A file holding pickled Python objects (an older
  nvsaug file, or a hostile one) is refused with one line; its ``__reduce__`` never runs.
  :func:`torch_save_atomic` is its writer (temporary name, then rename).
- :func:`decode_image` reads an image's header first and refuses it when its decoded size exceeds
  ``max_pixels`` (default :data:`MAX_PIXELS`, 100 megapixels; env ``NVSAUG_MAX_IMAGE_PIXELS``), before
  any pixel is decoded. Truncated or corrupt files raise :class:`ImageError`.
"""

from __future__ import annotations

import io
import os
import warnings
from pathlib import Path

import numpy as np

from nvsaug.dataset import DatasetError
from nvsaug.errors import NvsaugError

#: default decoded-size limit (pixels); ``NVSAUG_MAX_IMAGE_PIXELS`` overrides it
MAX_PIXELS = 100_000_000


class CheckpointError(NvsaugError):
    """A ``.pt`` file that cannot be loaded safely or is not the expected kind."""


class ImageError(DatasetError):
    """An image that is too large (``oversize``), truncated, corrupt or not an image; ``reason`` without the file."""

    def __init__(self, where: Path | str, reason: str, oversize: bool = False):
        self.reason, self.oversize = reason, oversize
        super().__init__(where, reason)


# --------------------------------------------------------------------------------------------
# torch files
# --------------------------------------------------------------------------------------------


def plain(obj):
    """``obj`` as tensors and plain containers (numpy scalars → Python numbers, arrays → tensors, Path → str);
    any other object raises ``TypeError`` (it would not load with ``weights_only=True``)."""
    import torch

    if obj is None or isinstance(obj, (bool, int, float, str, torch.Tensor)):
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, dict):
        return type(obj)((k, plain(v)) for k, v in obj.items()) if type(obj) is not dict else \
            {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(plain(v) for v in obj)
    raise TypeError(f"cannot save a {type(obj).__name__} in a weights-only checkpoint; store it as JSON-able data")


def torch_save_atomic(obj, path: Path | str) -> Path:
    """``torch.save`` of :func:`plain` ``obj`` (tensors and plain containers) to a temporary name, then rename."""
    import torch

    from nvsaug.dataset import atomic_write_bytes

    buf = io.BytesIO()
    torch.save(plain(obj), buf)
    return atomic_write_bytes(path, buf.getvalue())


def torch_load(path: Path | str, map_location="cpu", what: str = "checkpoint",
               fix: str = "re-create it with this nvsaug version") -> dict:
    """Load ``path`` with ``weights_only=True`` (no code runs); → a dict, else :class:`CheckpointError`."""
    import pickle

    import torch

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: {what} file not found; {fix}")
    try:
        obj = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - refused pickle, truncated or not a torch file
        text = str(e).strip()
        if isinstance(e, pickle.UnpicklingError) and "unsupported global" in text.lower():
            raise CheckpointError(f"{path}: refused to load: the {what} holds pickled Python objects (written by an "
                                  f"older nvsaug, or not by nvsaug at all) and loading it could run code; {fix}") from None
        first = text.splitlines()[0][:120] if text and not isinstance(e, pickle.UnpicklingError) else type(e).__name__
        raise CheckpointError(f"{path}: cannot read the {what}: not a torch file, or truncated ({first}); {fix}") from None
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: not an nvsaug {what} (holds a {type(obj).__name__}); {fix}")
    return obj


# --------------------------------------------------------------------------------------------
# images
# --------------------------------------------------------------------------------------------


def max_pixels(limit: int | None = None) -> int:
    """The decoded-size limit in pixels: ``limit``, else ``NVSAUG_MAX_IMAGE_PIXELS``, else 100 MP."""
    if limit is not None:
        return int(limit)
    env = os.environ.get("NVSAUG_MAX_IMAGE_PIXELS")
    if env:
        try:
            return int(float(env))
        except ValueError:
            raise NvsaugError(f"NVSAUG_MAX_IMAGE_PIXELS={env!r}: expected a number of pixels, e.g. 100e6") from None
    return MAX_PIXELS


def image_size(data: bytes, where: Path | str = "image") -> tuple[int, int]:
    """(width, height) from the header only (PIL opens lazily); :class:`ImageError` if not an image."""
    from PIL import Image

    old = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None  # our own limit applies, PIL's bomb check would fire first
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with Image.open(io.BytesIO(data)) as im:
                return int(im.size[0]), int(im.size[1])
    except Exception as e:  # noqa: BLE001 - PIL raises many kinds on garbage
        raise ImageError(where, f"not a readable image ({type(e).__name__}); re-export or remove the file") from None
    finally:
        Image.MAX_IMAGE_PIXELS = old


def check_header(data: bytes, where: Path | str = "image", limit: int | None = None) -> tuple[int, int]:
    """(width, height) from the header; :class:`ImageError` when over the decoded-size limit or not an image."""
    w, h = image_size(data, where)
    cap = max_pixels(limit)
    if w * h > cap:
        raise ImageError(where, f"image is {w}x{h} = {w * h / 1e6:.1f} MP, over the {cap / 1e6:.1f} MP "
                         "decoded-size limit; raise it with --max-image-pixels or NVSAUG_MAX_IMAGE_PIXELS if the "
                         "file is trusted", oversize=True)
    return w, h


def _truncated(data: bytes) -> bool:
    """True for a PNG without its IEND chunk or a JPEG without its end-of-image marker."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return b"IEND" not in data[-64:]
    if data[:2] == b"\xff\xd8":
        return b"\xff\xd9" not in data[-1024:]
    return False


def decode_image(src: Path | str | bytes, flags: int | None = None, where: Path | str | None = None,
                 limit: int | None = None) -> np.ndarray:
    """Decode an image file (or its bytes) with OpenCV after checking its header against the size limit.

    ``flags`` are ``cv2.IMREAD_*`` (default ``IMREAD_COLOR``, BGR as OpenCV returns it). Raises
    :class:`ImageError` naming the file for an oversized, truncated, corrupt or non-image input."""
    import cv2

    if isinstance(src, (bytes, bytearray, memoryview)):
        data, where = bytes(src), where or "image"
    else:
        where = where or src
        try:
            data = Path(src).read_bytes()
        except OSError as e:
            raise ImageError(where, f"cannot read the image ({e.strerror or e}); check the file") from None
    check_header(data, where, limit)
    if _truncated(data):
        raise ImageError(where, "image file is truncated; re-export or remove the file")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR if flags is None else flags)
    if img is None:
        raise ImageError(where, "cannot decode image (corrupt or not an image); re-export or remove the file")
    return img
