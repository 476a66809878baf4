"""Fixed transforms of a vehicle from ``tf2_msgs/TFMessage`` (``/tf_static``, ``/tf``) and their chains.

ROS convention: a ``geometry_msgs/TransformStamped`` with ``header.frame_id = P`` and ``child_frame_id = C``
gives ``T_P_C`` (the pose of C in P: ``x_P = R·x_C + t``). Frame names lose a leading ``/`` (tf1 style).

REP-103 camera frames: the optical frame (name containing ``optical``) has OpenCV axes (x right, y down,
z forward) = the axes of ``T_body_camera``; any other camera frame (``camera_link``) is taken as x forward,
y left, z up and the fixed rotation :data:`R_LINK_OPTICAL` is appended (with a warning in the report).

A ``/tf`` edge that moves (more than 1 mm or 0.1° over the run) is no mounting and cannot be part of
the body → camera chain; a ``/tf_static`` edge always wins over the same edge on ``/tf``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from nvsaug.geometry import DEFAULT_T_BODY_CAMERA, invert_T, make_T, quat_to_matrix

#: camera_link (x forward, y left, z up) → optical frame (x right, y down, z forward), REP-103.
R_LINK_OPTICAL = DEFAULT_T_BODY_CAMERA[:3, :3].copy()
MOVING_TOL_M, MOVING_TOL_DEG = 1e-3, 0.1


def frame_name(fid: str) -> str:
    return str(fid).strip().lstrip("/")


def is_optical(frame: str) -> bool:
    return "optical" in frame.lower()


def transform_to_T(tr) -> np.ndarray:
    """4x4 ``T_parent_child`` of a ``geometry_msgs/Transform``."""
    t, q = tr.translation, tr.rotation
    qv = np.array([q.w, q.x, q.y, q.z], dtype=np.float64)
    n = np.linalg.norm(qv)
    if not np.all(np.isfinite(qv)) or n < 1e-9:
        raise ValueError(f"rotation {qv.tolist()} is not a quaternion")
    return make_T(quat_to_matrix(qv / n), [t.x, t.y, t.z])


@dataclass
class _Edge:
    T: np.ndarray
    static: bool
    source: str
    moved_m: float = 0.0
    moved_deg: float = 0.0


@dataclass
class TfTree:
    """Edges ``parent → child`` with ``T_parent_child``; first value kept, later motion measured."""

    edges: dict[tuple[str, str], _Edge] = field(default_factory=dict)

    def add(self, parent: str, child: str, T: np.ndarray, static: bool, source: str) -> None:
        key = (frame_name(parent), frame_name(child))
        old = self.edges.get(key)
        if old is None or (static and not old.static):
            self.edges[key] = _Edge(np.asarray(T, dtype=np.float64), static, source)
            return
        if old.static and not static:
            return
        d = invert_T(old.T) @ T
        old.moved_m = max(old.moved_m, float(np.linalg.norm(d[:3, 3])))
        ang = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
        old.moved_deg = max(old.moved_deg, float(ang))

    def frames(self) -> set[str]:
        return {f for e in self.edges for f in e}

    def is_moving(self, key: tuple[str, str]) -> bool:
        e = self.edges[key]
        return e.moved_m > MOVING_TOL_M or e.moved_deg > MOVING_TOL_DEG

    def chain(self, target: str, source: str) -> tuple[np.ndarray, list[str]] | None:
        """``(T_target_source, frames on the path)`` through fixed edges, or None when not connected.

        Raises ValueError naming the edge when the only path uses a moving ``/tf`` edge.
        """
        target, source = frame_name(target), frame_name(source)
        if target == source:
            return np.eye(4), [target]
        for allow_moving in (False, True):
            adj: dict[str, list[tuple[str, np.ndarray, tuple[str, str]]]] = {}
            for (p, c), e in self.edges.items():
                if self.is_moving((p, c)) and not allow_moving:
                    continue
                adj.setdefault(p, []).append((c, e.T, (p, c)))
                adj.setdefault(c, []).append((p, invert_T(e.T), (p, c)))
            prev: dict[str, tuple[str, np.ndarray, tuple[str, str]] | None] = {target: None}
            q = deque([target])
            while q:
                f = q.popleft()
                for g, T, key in adj.get(f, []):
                    if g not in prev:
                        prev[g] = (f, T, key)
                        q.append(g)
            if source not in prev:
                continue
            T_ts, path, f, keys = np.eye(4), [source], source, []
            while prev[f] is not None:
                g, T, key = prev[f]  # T = T_g_f
                T_ts = T @ T_ts
                keys.append(key)
                f = g
                path.append(f)
            moving = [k for k in keys if self.is_moving(k)]
            if moving:
                p, c = moving[0]
                e = self.edges[moving[0]]
                raise ValueError(f"transform {p} → {c} on {e.source} moves during the run ({e.moved_m * 100:.1f} cm, "
                                 f"{e.moved_deg:.1f}°), so it is not a fixed mounting")
            return T_ts, path[::-1]
        return None

    def to_json(self) -> list[dict]:
        return [{"parent": p, "child": c, "source": e.source, "translation": e.T[:3, 3].tolist(),
                 "moved_m": e.moved_m, "moved_deg": e.moved_deg} for (p, c), e in sorted(self.edges.items())]


def camera_in_body(tree: TfTree, body_frame: str, camera_frame: str) -> tuple[np.ndarray, list[str], list[str]] | None:
    """``(T_body_camera in OpenCV axes, chain, warnings)`` from the tree, or None when not connected."""
    r = tree.chain(body_frame, camera_frame)
    if r is None:
        return None
    T, path = r
    warnings = []
    if not is_optical(frame_name(camera_frame)):
        T = T @ make_T(R_LINK_OPTICAL, np.zeros(3))
        warnings.append(f"camera frame {camera_frame!r} is not an optical frame (REP-103: *_optical_frame, z forward); "
                        "taken as x forward, y left, z up and rotated to optical axes. Pass --body-camera if wrong")
    return T, path, warnings
