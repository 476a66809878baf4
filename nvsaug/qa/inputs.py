"""Tolerant readers for what QA looks at: datasets (+ per-image render statistics), a RECON folder,
a point cloud PLY, and a field renderer. Each optional input that is absent or unreadable becomes a
note in the report, never a crash — except a DATASET argument that is not a dataset (clear error)."""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nvsaug.dataset import Dataset, DatasetError, POSE_COLUMNS, read_dataset, read_poses_csv

# per-image render statistics recognised by name (case-insensitive, first match wins)
STAT_PATTERNS = {
    "confidence": r"^(?!low_)(.*_)?(conf|confidence)(_mean)?$",
    "low_confidence": r"^(low_confidence|low_conf|flagged|is_low_confidence)$",
    "trust": r"^(trust|trust_score)$",                               # 0–1 per-image trust (render-views)
    "accumulation": r"^(.*_)?(acc|accumulation|opacity|alpha)(_mean)?$",
    "depth_spread": r"depth_?spread|rel(ative)?_depth_std",        # relative σ_d / d (render-views)
    "depth_std": r"^(?!rel)(.*_)?depth_?std$",                      # metres; relative to 'depth'
    "depth": r"^(depth|depth_mean|depth_median|mean_depth|median_depth)$",
    "floater": r"floater",
    "standoff": r"standoff|distance_to_structure|structure_distance",
}


@dataclass
class QADataset:
    ds: Dataset
    label: str
    extra: dict[str, np.ndarray] = field(default_factory=dict)   # numeric per-image columns (NaN = blank)
    stats_source: dict[str, str] = field(default_factory=dict)    # canonical stat → source column/file
    low_confidence_listed: set[str] = field(default_factory=set)  # names flagged by the generator itself

    @property
    def kind(self) -> str:
        return self.ds.meta.kind

    @property
    def names(self) -> list[str]:
        return self.ds.poses.images

    def stat(self, key: str) -> np.ndarray | None:
        col = self.stats_source.get(key)
        return None if col is None else self.extra[col]


def _numeric(values: list[str]) -> np.ndarray | None:
    out = np.full(len(values), np.nan)
    any_num = False
    for i, v in enumerate(values):
        v = (v or "").strip()
        if not v:
            continue
        if v.lower() in ("true", "false"):
            out[i] = 1.0 if v.lower() == "true" else 0.0
            any_num = True
            continue
        try:
            out[i] = float(v)
            any_num = True
        except ValueError:
            return None
    return out if any_num else None


def _side_tables(root: Path) -> list[Path]:
    """CSV files beside poses.csv (or in a stats/ folder) that have an ``image`` column."""
    cands = sorted(list(root.glob("*.csv")) + list((root / "stats").glob("*.csv")))
    out = []
    for p in cands:
        if p.name in ("poses.csv", "sensors.csv"):
            continue
        try:
            with open(p, newline="") as f:
                header = next(csv.reader(f), [])
        except OSError:
            continue
        if "image" in [h.strip() for h in header]:
            out.append(p)
    return out


def load_qa_dataset(path: Path | str, label: str | None = None) -> QADataset:
    ds = read_dataset(path)
    label = label or ds.meta.name or Path(path).name
    _, extra_raw = read_poses_csv(ds.root / "poses.csv", keep_extra=True)
    n = len(ds.poses)
    extra: dict[str, np.ndarray] = {}
    for col, vals in extra_raw.items():
        num = _numeric(vals)
        if num is not None:
            extra[col] = num
    idx = ds.poses.index()
    for tab in _side_tables(ds.root):
        with open(tab, newline="") as f:
            rows = list(csv.DictReader(f))
        cols = [c for c in (rows[0].keys() if rows else []) if c and c.strip() != "image"]
        for c in cols:
            num = _numeric([r.get(c, "") for r in rows])
            if num is None:
                continue
            arr = np.full(n, np.nan)
            for r, v in zip(rows, num):
                i = idx.get((r.get("image") or "").strip())
                if i is not None:
                    arr[i] = v
            extra[f"{tab.name}:{c.strip()}"] = arr
    stats_source = {}
    for key, pat in STAT_PATTERNS.items():
        for col in extra:
            short = col.split(":")[-1]
            if re.search(pat, short, flags=re.IGNORECASE) and key not in stats_source:
                stats_source[key] = col
    low = set()
    for fname in ("low_confidence.txt", "flagged.txt"):
        p = ds.root / fname
        if p.is_file():
            low |= {ln.strip() for ln in p.read_text().splitlines() if ln.strip()}
    return QADataset(ds, label, extra, stats_source, low)


# --------------------------------------------------------------------------------------------
# RECON folder
# --------------------------------------------------------------------------------------------


@dataclass
class Recon:
    root: Path
    report: dict | None
    alignment: dict | None
    dataset: Dataset | None
    points: np.ndarray | None
    notes: list[str]


def _read_json(path: Path, notes: list[str]) -> dict | None:
    if not path.is_file():
        notes.append(f"{path.name}: not found")
        return None
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        notes.append(f"{path.name}: invalid JSON (line {e.lineno}: {e.msg})")
        return None
    return d if isinstance(d, dict) else {"value": d}


def load_recon(root: Path | str) -> Recon:
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: RECON folder not found (expected the output of `nvsaug recon`)")
    notes: list[str] = []
    report = _read_json(root / "report.json", notes)
    alignment = _read_json(root / "alignment.json", notes)
    ds = None
    if (root / "dataset" / "dataset.json").is_file():
        try:
            ds = read_dataset(root / "dataset", check_images=False)
        except DatasetError as e:
            notes.append(f"dataset/: {e}")
    else:
        notes.append("dataset/: not found (no aligned poses to compare)")
    pts = None
    ply = root / "points3D.ply"
    if ply.is_file():
        try:
            pts = read_ply_points(ply)
        except ValueError as e:
            notes.append(f"points3D.ply: {e}")
    else:
        notes.append("points3D.ply: not found")
    return Recon(root, report, alignment, ds, pts, notes)


def flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dict → ``{"a.b.c": value}``; lists of ≤ 16 scalars kept, longer lists summarised."""
    out: dict[str, Any] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}."))
        return out
    key = prefix[:-1]
    if isinstance(d, list):
        if len(d) <= 16 and all(not isinstance(x, (dict, list)) for x in d):
            out[key] = d
        elif all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in d) and d:
            out[key] = f"[{len(d)} numbers, mean {float(np.mean(d)):.4g}]"
        elif len(d) <= 16 and all(isinstance(x, list) and len(x) <= 4 for x in d):
            out[key] = d
        else:
            out[key] = f"[{len(d)} items]"
        return out
    out[key] = d
    return out


def find_number(d: dict | None, *patterns: str) -> tuple[str, float] | None:
    """First ``(key, value)`` in the flattened dict whose key matches one of the regexes, in order."""
    if not d:
        return None
    flat = flatten(d)
    for pat in patterns:
        for k, v in flat.items():
            if re.search(pat, k, flags=re.IGNORECASE) and isinstance(v, (int, float)) and not isinstance(v, bool):
                return k, float(v)
    return None


def find_value(d: dict | None, *patterns: str) -> tuple[str, Any] | None:
    if not d:
        return None
    flat_keys = _walk(d)
    for pat in patterns:
        for k, v in flat_keys:
            if re.search(pat, k, flags=re.IGNORECASE):
                return k, v
    return None


def _walk(d: Any, prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    if isinstance(d, dict):
        for k, v in d.items():
            out.append((f"{prefix}{k}", v))
            out.extend(_walk(v, f"{prefix}{k}."))
    return out


# --------------------------------------------------------------------------------------------
# PLY (vertices only)
# --------------------------------------------------------------------------------------------

def read_ply_points(path: Path | str) -> np.ndarray:
    """``(N, 3)`` float64 vertex positions of a PLY (:func:`nvsaug.ply.read_ply`)."""
    from nvsaug.ply import read_ply

    return read_ply(path)[0]


def write_ply_points(path: Path | str, pts: np.ndarray) -> Path:
    """Binary little-endian PLY of ``(N, 3)`` points (used by tests and the screenshot benchmark)."""
    from nvsaug.ply import write_ply

    return write_ply(path, pts)


# --------------------------------------------------------------------------------------------
# Field
# --------------------------------------------------------------------------------------------


def load_renderer(field_arg: Any):
    """A path → ``nvsaug.render.api.load_field(path)``; an object with ``.render`` is used as is."""
    if field_arg is None:
        return None
    if hasattr(field_arg, "render"):
        return field_arg
    from nvsaug.render.api import load_field  # heavy (torch); only when a field is given

    return load_field(Path(field_arg))


def render(renderer, T_wc: np.ndarray, camera) -> dict[str, np.ndarray | None]:
    """Call ``renderer.render(T_wc, camera)``; return rgb float32 [0, 1] and optional depth/accumulation.

    A field renders with render-views' default options (``RenderViewsConfig.fine_samples`` / ``coarse_stride``), so
    QA measures the images it judges."""
    opts = {}
    if getattr(renderer, "accepts_render_options", False):
        from nvsaug.augment.render_views import RenderViewsConfig

        d = RenderViewsConfig()
        opts = {"fine_samples": d.fine_samples, "coarse_stride": d.coarse_stride}
    out = renderer.render(np.asarray(T_wc, dtype=np.float64), camera, **opts)
    get = (lambda k: out.get(k)) if isinstance(out, dict) else (lambda k: getattr(out, k, None))
    rgb = get("rgb")
    if rgb is None:
        raise ValueError("field render returned no 'rgb'")
    rgb = np.asarray(_to_numpy(rgb), dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[:2] != (camera.height, camera.width):
        raise ValueError(f"field render rgb has shape {rgb.shape}, expected ({camera.height}, {camera.width}, 3)")
    res = {"rgb": np.clip(rgb[..., :3], 0, 1)}
    for k in ("depth", "accumulation", "depth_std"):
        v = get(k)
        res[k] = None if v is None else np.asarray(_to_numpy(v), dtype=np.float32).reshape(camera.height, camera.width)
    return res


def _to_numpy(x):
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()
    return np.asarray(x)


__all__ = ["QADataset", "Recon", "load_qa_dataset", "load_recon", "read_ply_points", "write_ply_points",
           "load_renderer", "render", "flatten", "find_number", "find_value", "POSE_COLUMNS"]
