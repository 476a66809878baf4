"""In-memory form of a mapping run, and the per-sample cleaning every reader applies.

A reader (:mod:`.bag`, :mod:`.csvrun`) turns its input into a :class:`RunInput`: three sensor
:class:`Stream` s (time-sorted, finite, unit quaternions), the camera frame stamps and a
:class:`FrameSource` that fetches frame payloads by index on demand (frames are not held in memory).

Cleaning rules (counted per stream in ``skipped``, reported in ``ingest_report.json``):

* a sample with a NaN/inf field is skipped (``non_finite``);
* compass: a zero quaternion (ROS "no orientation") or ``orientation_covariance[0] == -1`` is skipped
  (``no_orientation``); a non-unit one is normalised (``normalised``, kept) when
  ``| |q| − 1 | > max_quat_norm_error``; the sign is made canonical (``qw >= 0``);
* altimeter: a range outside ``[min_range, max_range]`` of the message, or negative, is skipped
  (``out_of_range``);
* stamps: CSV logs must be strictly increasing (an error names the file and row); bag messages are
  ordered by receive time, so header stamps out of order are sorted (``reordered``, kept) and a
  repeated stamp keeps the first sample (``duplicate_stamp``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from nvsaug.dataset import Camera
from nvsaug.geometry import quat_canonical

from .config import IngestError


@dataclass
class Stream:
    """One sensor: ``t_ns`` (N,) int64 increasing, ``values`` (N, D) float64."""

    name: str
    source: str
    t_ns: np.ndarray
    values: np.ndarray
    read: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    notes: dict[str, int] = field(default_factory=dict)
    flags: dict[str, np.ndarray] = field(default_factory=dict)  # per kept sample, e.g. "normalised"

    def rate_hz(self) -> float:
        if len(self.t_ns) < 2:
            return 0.0
        dt = np.median(np.diff(self.t_ns)) / 1e9
        return float(1.0 / dt) if dt > 0 else 0.0

    def subset(self, keep: np.ndarray) -> None:
        """Keep only samples where ``keep`` is true (in place, flags too)."""
        self.t_ns, self.values = self.t_ns[keep], self.values[keep]
        self.flags = {k: v[keep] for k, v in self.flags.items()}


@dataclass
class FramePayload:
    """One camera frame: ``fmt`` "jpg" | "png" (``data`` = encoded bytes) or "raw" (``data`` = RGB uint8)."""

    fmt: str
    data: bytes | np.ndarray
    where: str  # for messages: "topic /x, message #i (t_ns=...)" or a file path


@dataclass
class FrameSource:
    """Frame stamps (sorted) and a loader ``fetch(indices) -> iterator of (index, payload)``.

    Indices refer to positions in ``t_ns``. ``fetch`` yields them in any order.
    """

    source: str
    t_ns: np.ndarray
    fetch: Callable[[set[int]], Iterator[tuple[int, FramePayload]]]
    read: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    notes: dict[str, int] = field(default_factory=dict)

    def rate_hz(self) -> float:
        if len(self.t_ns) < 2:
            return 0.0
        dt = np.median(np.diff(self.t_ns)) / 1e9
        return float(1.0 / dt) if dt > 0 else 0.0


@dataclass
class RunInput:
    kind: str  # "ros1" | "ros2-sqlite3" | "ros2-mcap" | "csv"
    path: str
    frames: FrameSource
    camera: Camera | None
    usbl: Stream
    altimeter: Stream
    compass: Stream
    run_meta: dict
    topics: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    z_kind: str = "altimeter"            # what ``altimeter`` holds: "altimeter" (range) | "depth" (m, down)
    position_type: str = ""              # message type of the position fixes ("" for CSV logs)
    position_frame: str | None = None    # vehicle frame the fixes locate (Odometry child / NavSatFix frame)
    camera_frame: str | None = None      # header.frame_id of the images (bags)
    tf: object | None = None             # :class:`nvsaug.ingest.tf.TfTree` of the bag, if it has tf topics
    geo_origin: tuple[float, float, float] | None = None  # NavSatFix → ENU origin (lat, lon, alt)
    geo_origin_source: str | None = None


def _bump(d: dict[str, int], key: str, n: int) -> None:
    if n:
        d[key] = d.get(key, 0) + int(n)


def order_stamps(t_ns: np.ndarray, where: str, strict: bool, row_offset: int = 1,
                 counts: dict[str, int] | None = None) -> np.ndarray:
    """Index array that sorts ``t_ns`` and drops repeated stamps (keeps the first).

    ``strict`` (CSV logs): any stamp not greater than the previous one raises :class:`IngestError`
    naming ``where`` and the 1-based data row (``row_offset`` = row number of the first sample).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    counts = counts if counts is not None else {}
    if len(t) < 2:
        return np.arange(len(t))
    bad = np.flatnonzero(np.diff(t) <= 0)
    if strict and len(bad):
        i = int(bad[0]) + 1
        raise IngestError(f"{where}, row {i + row_offset}: t_ns {t[i]} is not after the previous row's "
                          f"{t[i - 1]}; rows must be in strictly increasing time (sort the log by t_ns and "
                          "remove repeated rows)")
    _bump(counts, "reordered", int(np.sum(np.diff(t) < 0)))
    order = np.argsort(t, kind="stable")
    ts = t[order]
    keep = np.ones(len(ts), dtype=bool)
    keep[1:] = ts[1:] != ts[:-1]
    _bump(counts, "duplicate_stamp", int(np.sum(~keep)))
    return order[keep]


def make_stream(name: str, source: str, t_ns, values, *, strict: bool, invalid: dict[str, np.ndarray] | None = None,
                quat_tol: float = 1e-3, row_offset: int = 1) -> Stream:
    """Clean raw samples into a :class:`Stream` (rules in the module docstring).

    ``invalid`` maps a skip reason to a boolean mask of samples the reader already knows are invalid.
    For ``name == "compass"`` the values are quaternions (qw, qx, qy, qz).
    """
    t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    v = np.asarray(values, dtype=np.float64).reshape(len(t), -1)
    st = Stream(name, source, np.zeros(0, np.int64), np.zeros((0, v.shape[1])), read=len(t))
    # Order is checked on all rows (a CSV row error must name the row as written).
    order = order_stamps(t, source, strict, row_offset, st.notes)
    t, v = t[order], v[order]
    keep = np.ones(len(t), dtype=bool)
    for reason, mask in (invalid or {}).items():
        m = np.asarray(mask, dtype=bool)[order] & keep
        _bump(st.skipped, reason, int(m.sum()))
        keep &= ~m
    fin = np.all(np.isfinite(v), axis=1)
    _bump(st.skipped, "non_finite", int(np.sum(~fin & keep)))
    keep &= fin
    if name == "compass":
        n = np.linalg.norm(np.where(np.isfinite(v), v, 0.0), axis=1)
        zero = n < 1e-9
        _bump(st.skipped, "no_orientation", int(np.sum(zero & keep)))
        keep &= ~zero
        normed = (np.abs(n - 1.0) > quat_tol) & keep
        _bump(st.notes, "normalised", int(normed.sum()))
        st.flags["normalised"] = normed
        v = v.copy()
        if keep.any():
            v[keep] = quat_canonical(v[keep])
    if name == "altimeter":
        neg = v[:, 0] < 0
        _bump(st.skipped, "out_of_range", int(np.sum(neg & keep)))
        keep &= ~neg
    st.t_ns, st.values = t, v
    st.subset(keep)
    return st
