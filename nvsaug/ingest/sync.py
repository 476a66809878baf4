"""Sync camera frames to the sensors, and pick frames at the requested rate.

Gap rule (per sensor, on its accepted samples): a frame at ``t`` is usable when
``t_first <= t <= t_last`` (bracketed: never extrapolated) **and** the nearest sample is at most
``max_gap`` away. With USBL at 1 Hz and the default 0.5 s every bracketed frame passes; a dropout or
a rejected fix that leaves an interval ``Δ > 2·max_gap`` loses the frames in its middle
``Δ − 2·max_gap`` seconds, so no pose is further than ``max_gap`` from a real measurement.
Values: positions / ranges linearly interpolated, orientations slerped, between the bracketing samples.

Rate sampling: targets lie on the grid ``t_k = t0 + k/rate`` (``t0`` = first camera stamp). Frame ``i``
belongs to the window of its nearest target, ``k = ⌈(t_i − t0)·rate − ½⌉`` (a frame exactly halfway goes
to the earlier one); each window keeps the usable frame nearest to its target, falling back to the
next-nearest when a frame turns out corrupt. Finally, of two kept frames closer than ``0.75/rate``
the one farther from its target is let go (happens only at the end of a run, around camera dropouts
and after a corrupt-frame fallback). Result:
kept stamps ≈ ``1/rate`` apart on average and never closer than ``0.75/rate``; a camera slower than
``rate`` keeps every usable frame.
"""

from __future__ import annotations

import numpy as np

from nvsaug.geometry import interp_positions, interp_quats, nearest_gap_ns

from .streams import Stream

SENSORS = ("usbl", "altimeter", "compass")


def gate(t_frames: np.ndarray, streams: dict[str, Stream], max_gap_ns: int) -> tuple[list[str | None], dict]:
    """Per frame: None (usable) or the first failing reason ``<sensor>_not_bracketed`` / ``<sensor>_gap``.

    Also returns the distance to the nearest sample per sensor (ns).
    """
    t = np.asarray(t_frames, dtype=np.int64)
    reasons: list[str | None] = [None] * len(t)
    gaps = {}
    for name in SENSORS:
        s = streams[name]
        g = nearest_gap_ns(t, s.t_ns)
        gaps[name] = g
        outside = (t < s.t_ns[0]) | (t > s.t_ns[-1])
        for i in np.flatnonzero(outside | (g > max_gap_ns)):
            if reasons[i] is None:
                reasons[i] = f"{s.name}_not_bracketed" if outside[i] else f"{s.name}_gap"
    return reasons, gaps


def interpolate(t_frames: np.ndarray, streams: dict[str, Stream]) -> dict[str, np.ndarray]:
    """Sensor values at frame times: usbl (N,2), altimeter (N,), compass (N,4)."""
    u, a, c = (streams[n] for n in SENSORS)
    return {
        "usbl": interp_positions(t_frames, u.t_ns, u.values[:, :2]),
        "altimeter": interp_positions(t_frames, a.t_ns, a.values[:, :1])[:, 0],
        "compass": interp_quats(t_frames, c.t_ns, c.values),
    }


def bracket_flag(t_frames: np.ndarray, t_samples: np.ndarray, flagged_t: np.ndarray) -> np.ndarray:
    """True where a flagged instant lies strictly between the frame's bracketing samples (or at them)."""
    t = np.asarray(t_frames, dtype=np.int64)
    ts = np.asarray(t_samples, dtype=np.int64)
    ft = np.sort(np.asarray(flagged_t, dtype=np.int64))
    if len(ft) == 0 or len(ts) == 0:
        return np.zeros(len(t), dtype=bool)
    idx = np.searchsorted(ts, t, side="right")
    lo = ts[np.clip(idx - 1, 0, len(ts) - 1)]
    hi = ts[np.clip(idx, 0, len(ts) - 1)]
    return np.searchsorted(ft, hi, side="right") > np.searchsorted(ft, lo, side="left")


def rate_windows(t_frames: np.ndarray, usable: np.ndarray, rate: float) -> list[list[int]]:
    """For each grid window that has usable frames, their indices ordered by distance to the target."""
    t = np.asarray(t_frames, dtype=np.int64)
    if len(t) == 0:
        return []
    period = 1e9 / rate
    rel = (t - t[0]).astype(np.float64)
    k = np.ceil(rel / period - 0.5 - 1e-9).astype(np.int64)
    dist = np.abs(rel - k * period)
    out: list[list[int]] = []
    idx = np.flatnonzero(usable)
    if len(idx) == 0:
        return out
    order = idx[np.lexsort((t[idx], dist[idx], k[idx]))]
    ks = k[order]
    cuts = np.flatnonzero(np.diff(ks)) + 1
    for grp in np.split(order, cuts):
        out.append([int(i) for i in grp])
    return out


def target_distance(t_frames: np.ndarray, t0: int, rate: float) -> np.ndarray:
    """Distance (ns) of each frame to its grid target ``t0 + k/rate``."""
    period = 1e9 / rate
    rel = (np.asarray(t_frames, dtype=np.int64) - np.int64(t0)).astype(np.float64)
    k = np.ceil(rel / period - 0.5 - 1e-9)
    return np.abs(rel - k * period)


def enforce_spacing(t_kept: np.ndarray, dist: np.ndarray, rate: float, min_fraction: float = 0.75) -> np.ndarray:
    """Mask over sorted kept stamps so that no two kept ones are closer than ``min_fraction/rate``;
    of a close pair the one farther from its target (``dist``) goes (ties: the later one)."""
    t = np.asarray(t_kept, dtype=np.int64)
    keep = np.ones(len(t), dtype=bool)
    min_ns = min_fraction * 1e9 / rate
    last = None
    for i in range(len(t)):
        if last is not None and t[i] - t[last] < min_ns:
            if dist[i] < dist[last]:
                keep[last] = False
                last = i
            else:
                keep[i] = False
        else:
            last = i
    return keep
