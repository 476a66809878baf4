"""Build the dataset in a temporary folder beside ``--out`` and rename it into place at the end.

Nothing half-written is ever at ``--out``: a failure removes the temporary folder; an existing
``--out`` is replaced only if it is an earlier ingest output (has ``ingest_report.json``) or empty.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

from nvsaug.dataset import confined_path, write_image

from .config import IngestError
from .streams import FramePayload

REPORT = "ingest_report.json"


def temp_dir_for(out: Path) -> Path:
    tmp = out.parent / f".{out.name}.ingest-tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "images").mkdir(parents=True)
    return tmp


def write_frame(tmp: Path, t_ns: int, p: FramePayload) -> str:
    """Write a frame as ``images/<t_ns>.jpg`` / ``.png``; encoded input is copied byte for byte.

    Plain writes (no per-file fsync): the whole folder is the unit of atomicity (renamed at the end).
    """
    if p.fmt in ("jpg", "png"):
        name = f"{int(t_ns)}.{p.fmt}"
        confined_path(tmp / "images", name).write_bytes(bytes(p.data))
    else:
        name = f"{int(t_ns)}.png"
        write_image(confined_path(tmp / "images", name), p.data)
    return name


def check_out(out: Path) -> None:
    if out.exists() and not (out.is_dir() and ((out / REPORT).is_file() or not any(out.iterdir()))):
        raise IngestError(f"{out}: exists and is not an ingest output (no {REPORT}); choose another --out or "
                          "remove it")


def finalize(tmp: Path, out: Path) -> Path:
    """Rename ``tmp`` to ``out`` (replacing an earlier ingest output)."""
    from nvsaug.stage import swap_in

    check_out(out)
    return swap_in(tmp, out)


def fingerprint(paths: list[Path]) -> str:
    """Digest of (relative name, size, mtime_ns) of every file under ``paths``: changes when the run does."""
    h = hashlib.sha256()
    for root in paths:
        root = Path(root).resolve()
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        for p in files:
            st = p.stat()
            h.update(f"{p}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:16]


def is_complete(out: Path, config: dict, fp: str) -> bool:
    """True if ``out`` is a finished ingest of the same input with the same config."""
    rp = out / REPORT
    if not rp.is_file() or not (out / "dataset.json").is_file() or not (out / "poses.csv").is_file():
        return False
    try:
        rep = json.loads(rp.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    if not (rep.get("complete") and rep.get("config") == json.loads(json.dumps(config))
            and rep.get("source", {}).get("fingerprint") == fp):
        return False
    from nvsaug.dataset import DatasetError, read_dataset

    try:
        read_dataset(out)
    except DatasetError:
        return False
    return True


def to_jsonable(o):
    if isinstance(o, dict):
        return {str(k): to_jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [to_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    return o
