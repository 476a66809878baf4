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

import contextlib
import hashlib
import io
import json
import os
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from nvsaug.errors import DatasetError, NvsaugError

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


# --------------------------------------------------------------------------------------------
# Confined names: an image name is a relative path inside images/, an output path lies inside --out
# --------------------------------------------------------------------------------------------


def name_problem(name: str) -> str | None:
    """Why ``name`` is not a confined relative path (``None`` if it is): absolute, ``..``/``.``/empty
    components, backslash, NUL or another control character."""
    if not name:
        return "empty name"
    if any(ord(ch) < 32 for ch in name):
        return "contains a NUL or control character"
    if "\\" in name:
        return "contains a backslash (use '/' between folders)"
    if name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        return "is an absolute path"
    parts = name.split("/")
    if ".." in parts:
        return "has a '..' component"
    if any(p in ("", ".") for p in parts):
        return "has an empty or '.' component"
    return None


def _escapes(root: Path, name: str) -> bool:
    """True when ``root/name``'s parent folder resolves (symlinks followed) outside ``root``.

    The file itself may be a link (recon and merge link images), its folders may not."""
    if "/" not in name:
        return False
    base = root.resolve()
    parent = (root / name).parent.resolve()
    return parent != base and base not in parent.parents


def check_name(name: str, path: Path | str, row: int | None = None, column: str = "image",
               root: Path | str | None = None) -> str:
    """The one validator of image names read from a file (``poses.csv``, ``splits/*.txt``, exports).

    Raises :class:`DatasetError` naming ``path``, ``row`` and ``column`` when ``name`` is not a relative
    path inside the images folder (``root`` if given, which also rejects symlinked parents leaving it)."""
    why = name_problem(name)
    if why is None and root is not None and _escapes(Path(root), name):
        why = f"resolves outside {root} (a symlinked folder)"
    if why is not None:
        raise DatasetError(path, f"image name {name!r} {why}; an image name must be a relative path "
                           "inside images/", row=row, column=column)
    return name


def confined_path(root: Path | str, name: str | Path) -> Path:
    """``root / name``, refusing any ``name`` that would leave ``root`` (the check every writer makes)."""
    root = Path(root)
    name = str(name)
    why = name_problem(name)
    if why is None and _escapes(root, name):
        why = "resolves outside it through a symlinked folder"
    if why is not None:
        raise DatasetError(root, f"refusing to write {name!r}: the name {why}; names must stay inside the "
                           "output folder")
    return root / name


# --------------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------------


def file_digest(path: Path | str) -> str:
    """sha256 of a file's bytes (hex): the digest that provenance records name inputs by."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def atomic_write_bytes(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to a temporary file beside ``path`` and rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: Path | str, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_figure(fig, path: Path | str, **savefig_kw) -> Path:
    """Save a matplotlib figure as PNG atomically (``savefig_kw`` e.g. ``dpi``, ``bbox_inches``) and close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", **savefig_kw)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_write_json(path: Path | str, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


@contextlib.contextmanager
def staging_dir(out: Path | str, overwrite: bool = False):
    """Build a folder under a temporary name beside ``out`` and rename it to ``out`` on success.

    On an exception the temporary folder is removed and an existing ``out`` is left untouched.
    """
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists; use a new --out or pass --overwrite")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    swap_in(tmp, out)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")

def swap_in(staged: Path | str, final: Path | str) -> Path:
    """Replace ``final`` by the folder ``staged`` (rename; the previous ``final`` is removed)."""
    staged, final = Path(staged), Path(final)
    old = final.with_name(f".{final.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if final.exists() or final.is_symlink():
        os.replace(final, old)
    os.replace(staged, final)
    shutil.rmtree(old, ignore_errors=True)
    return final
