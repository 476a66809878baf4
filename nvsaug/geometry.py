"""The one implementation of the project's geometric conventions (``docs/conventions.md``).

Frames
    world  ENU (x east, y north, z up), metres; depth below the surface is ``-z``.
    body   FLU (x forward, y left, z up).
    camera OpenCV (x right, y down, z optical axis).
Pose
    camera-to-world ``T_wc = [R_wc | t_wc]``; ``t_wc`` is the camera centre.
Quaternions
    Hamilton, scalar first ``(qw, qx, qy, qz)``, unit norm, canonical sign ``qw >= 0``.
    Arrays of quaternions have shape ``(..., 4)``.

Matrix/quaternion conversion and slerp use :mod:`scipy.spatial.transform` (scalar-last inside scipy);
the wrappers here are the only place where the component order is swapped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

# --------------------------------------------------------------------------------------------
# Quaternions
# --------------------------------------------------------------------------------------------


def quat_canonical(q: np.ndarray) -> np.ndarray:
    """Normalise to unit length and flip the sign so that ``qw >= 0``."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0) or not np.all(np.isfinite(q)):
        raise ValueError("quaternion with zero norm or non-finite components")
    q = q / n
    return np.where(q[..., :1] < 0, -q, q)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` (scalar first)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """``q* = (w, -x, -y, -z)``."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of unit quaternions (..., 4), scalar first."""
    q = np.asarray(q, dtype=np.float64)
    flat = q.reshape(-1, 4)
    m = Rotation.from_quat(flat[:, [1, 2, 3, 0]]).as_matrix()
    return m.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Canonical unit quaternion (..., 4) of rotation matrices (..., 3, 3)."""
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    xyzw = Rotation.from_matrix(flat).as_quat()
    q = quat_canonical(xyzw[:, [3, 0, 1, 2]])
    return q.reshape(R.shape[:-2] + (4,))


def quat_angle_rad(q: np.ndarray, q_hat: np.ndarray) -> np.ndarray:
    """Angle between unit quaternions: ``θ = 2·atan2(‖v‖, |r|)`` with ``(r, v) = q ⊗ q̂*``."""
    d = quat_multiply(quat_canonical(q), quat_conjugate(quat_canonical(q_hat)))
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def quat_angle_deg(q: np.ndarray, q_hat: np.ndarray) -> np.ndarray:
    """:func:`quat_angle_rad` in degrees (the unit every report uses)."""
    return np.degrees(quat_angle_rad(q, q_hat))


def quat_from_axis_angle(axis, angle_rad: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    return quat_canonical(np.concatenate([[np.cos(angle_rad / 2)], np.sin(angle_rad / 2) * axis]))


def quat_from_rotvec(rv: np.ndarray) -> np.ndarray:
    rv = np.asarray(rv, dtype=np.float64)
    xyzw = Rotation.from_rotvec(rv.reshape(-1, 3)).as_quat()
    return quat_canonical(xyzw[:, [3, 0, 1, 2]]).reshape(rv.shape[:-1] + (4,))


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    rv = Rotation.from_quat(q.reshape(-1, 4)[:, [1, 2, 3, 0]]).as_rotvec()
    return rv.reshape(q.shape[:-1] + (3,))


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]×`` (..., 3, 3) with ``[v]× u = v × u``."""
    v = np.asarray(v, dtype=np.float64)
    x, y, z = np.moveaxis(v, -1, 0)
    o = np.zeros_like(x)
    return np.stack([np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], -2)


# --------------------------------------------------------------------------------------------
# Interpolation in time (linear for positions, slerp for orientations; never extrapolate)
# --------------------------------------------------------------------------------------------


def interp_positions(t_query: np.ndarray, t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Linear interpolation of positions ``p`` (N, D) sampled at increasing integer-ns ``t``."""
    t = np.asarray(t, dtype=np.int64)
    tq = np.asarray(t_query, dtype=np.int64)
    p = np.asarray(p, dtype=np.float64)
    x = (t - t[0]).astype(np.float64)
    xq = (tq - t[0]).astype(np.float64)
    return np.stack([np.interp(xq, x, p[:, k]) for k in range(p.shape[1])], axis=-1)


def interp_quats(t_query: np.ndarray, t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Slerp of unit quaternions ``q`` (N, 4) sampled at increasing integer-ns ``t``.

    Queries outside ``[t[0], t[-1]]`` are clamped to the end samples (callers gate on the gap).
    """
    t = np.asarray(t, dtype=np.int64)
    tq = np.clip(np.asarray(t_query, dtype=np.int64), t[0], t[-1])
    q = quat_canonical(q)
    if len(t) == 1:
        return np.repeat(q[:1], len(tq), axis=0)
    x = (t - t[0]).astype(np.float64)
    xq = (tq - t[0]).astype(np.float64)
    slerp = Slerp(x, Rotation.from_quat(q[:, [1, 2, 3, 0]]))
    xyzw = slerp(xq).as_quat()
    return quat_canonical(xyzw[:, [3, 0, 1, 2]])


def nearest_gap_ns(t_query: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Distance in ns from each query to the nearest sample of ``t`` (sorted); used for gap gating.

    A query outside the sampled span always gets the distance to the end sample, so it is dropped
    by any gap limit smaller than that distance (no extrapolation).
    """
    t = np.asarray(t, dtype=np.int64)
    tq = np.asarray(t_query, dtype=np.int64)
    idx = np.searchsorted(t, tq)
    lo = np.clip(idx - 1, 0, len(t) - 1)
    hi = np.clip(idx, 0, len(t) - 1)
    return np.minimum(np.abs(tq - t[lo]), np.abs(t[hi] - tq))


def bracket_gap_ns(t_query: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Largest distance in ns from a query to its two bracketing samples (inf outside the span)."""
    t = np.asarray(t, dtype=np.int64)
    tq = np.asarray(t_query, dtype=np.int64)
    idx = np.searchsorted(t, tq, side="left")
    out = np.full(tq.shape, np.iinfo(np.int64).max, dtype=np.int64)
    exact = (idx < len(t)) & (t[np.clip(idx, 0, len(t) - 1)] == tq)
    out[exact] = 0
    inside = (idx > 0) & (idx < len(t)) & ~exact
    lo = t[np.clip(idx - 1, 0, len(t) - 1)]
    hi = t[np.clip(idx, 0, len(t) - 1)]
    out[inside] = np.maximum(tq - lo, hi - tq)[inside]
    return out


# --------------------------------------------------------------------------------------------
# Rigid and similarity transforms
# --------------------------------------------------------------------------------------------


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform(s) from rotation(s) (...,3,3) and translation(s) (...,3)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def project_so3(M: np.ndarray) -> np.ndarray:
    """The rotation nearest a 3x3 matrix in Frobenius norm: ``U·diag(1, 1, det(UVᵀ))·Vᵀ`` of ``M = UΣVᵀ``."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def mean_rotation(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """The rotation ``R`` minimising ``Σ‖R·Ra_i − Rb_i‖²_F`` over (N,3,3) pairs: ``project_so3(Σ Rb_i Ra_iᵀ)``
    (the chordal mean of ``Rb_i Ra_iᵀ``)."""
    return project_so3(np.einsum("nij,nkj->ik", Rb, Ra))


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transform(s): ``[R|t]^-1 = [Rᵀ | -Rᵀt]``."""
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def pose_to_T(position: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Camera-to-world 4x4 from centre ``t_wc`` and quaternion of ``R_wc``."""
    return make_T(quat_to_matrix(quat), position)


def T_to_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre, canonical quaternion) of camera-to-world 4x4 transform(s)."""
    T = np.asarray(T, dtype=np.float64)
    return T[..., :3, 3].copy(), matrix_to_quat(T[..., :3, :3])


@dataclass(frozen=True)
class Sim3:
    """Similarity ``x' = s·R·x + t`` (maps source coordinates to target coordinates)."""

    scale: float
    R: np.ndarray
    t: np.ndarray

    @staticmethod
    def identity() -> "Sim3":
        return Sim3(1.0, np.eye(3), np.zeros(3))

    @staticmethod
    def from_matrix(M: np.ndarray) -> "Sim3":
        """From a 3x4 or 4x4 matrix ``[s·R | t]``."""
        M = np.asarray(M, dtype=np.float64)
        sR = M[:3, :3]
        s = float(np.cbrt(np.linalg.det(sR)))
        return Sim3(s, sR / s, M[:3, 3].copy())

    def matrix(self) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3] = self.scale * self.R
        M[:3, 3] = self.t
        return M

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Transform points (..., 3)."""
        return self.scale * np.asarray(x, dtype=np.float64) @ self.R.T + self.t

    def apply_pose(self, T_wc: np.ndarray) -> np.ndarray:
        """Transform camera-to-world pose(s): rotation ``R·R_wc``, centre ``s·R·c + t``."""
        T_wc = np.asarray(T_wc, dtype=np.float64)
        return make_T(self.R @ T_wc[..., :3, :3], self.apply(T_wc[..., :3, 3]))

    def inverse(self) -> "Sim3":
        Ri = self.R.T
        return Sim3(1.0 / self.scale, Ri, -(Ri @ self.t) / self.scale)

    def compose(self, other: "Sim3") -> "Sim3":
        """``self ∘ other`` (apply ``other`` first)."""
        return Sim3(self.scale * other.scale, self.R @ other.R, self.scale * self.R @ other.t + self.t)


# --------------------------------------------------------------------------------------------
# Camera conventions: body/camera, OpenGL (nerfstudio) and COLMAP
# --------------------------------------------------------------------------------------------

#: Default forward-looking camera: camera z = body x, camera x = -body y, camera y = -body z.
#: Columns of R_body_camera are the camera axes expressed in the body frame.
DEFAULT_T_BODY_CAMERA = make_T(
    np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]),
    np.zeros(3),
)

_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def opencv_to_opengl(T_wc: np.ndarray) -> np.ndarray:
    """Camera-to-world in OpenCV axes → OpenGL/nerfstudio axes (negate columns 1 and 2 of R_wc)."""
    return np.asarray(T_wc, dtype=np.float64) @ _CV_TO_GL


def opengl_to_opencv(T_wc_gl: np.ndarray) -> np.ndarray:
    """Inverse of :func:`opencv_to_opengl` (the same column flip)."""
    return np.asarray(T_wc_gl, dtype=np.float64) @ _CV_TO_GL


def pose_to_colmap(position: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-world (centre, q_wc) → COLMAP world-to-camera ``(q_cw, t_cw)``, ``t_cw = -R_cwc``."""
    R_cw = quat_to_matrix(quat_conjugate(quat))
    t_cw = -np.einsum("...ij,...j->...i", R_cw, np.asarray(position, dtype=np.float64))
    return quat_canonical(quat_conjugate(quat)), t_cw


def colmap_to_pose(q_cw: np.ndarray, t_cw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """COLMAP world-to-camera ``(q_cw, t_cw)`` → camera-to-world (centre, q_wc)."""
    q_wc = quat_canonical(quat_conjugate(q_cw))
    R_wc = quat_to_matrix(q_wc)
    c = -np.einsum("...ij,...j->...i", R_wc, np.asarray(t_cw, dtype=np.float64))
    return c, q_wc


def body_to_camera_pose(T_world_body: np.ndarray, T_body_camera: np.ndarray = DEFAULT_T_BODY_CAMERA) -> np.ndarray:
    """Camera-to-world pose(s) ``T_wc = T_wb · T_bc``."""
    return np.asarray(T_world_body, dtype=np.float64) @ np.asarray(T_body_camera, dtype=np.float64)


def camera_to_body_pose(T_wc: np.ndarray, T_body_camera: np.ndarray = DEFAULT_T_BODY_CAMERA) -> np.ndarray:
    """Body-to-world pose(s) ``T_wb = T_wc · T_bc⁻¹``."""
    return np.asarray(T_wc, dtype=np.float64) @ invert_T(T_body_camera)


def yaw_pitch_roll_to_quat(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Body orientation in ENU from intrinsic Z-Y-X angles (yaw about z up, then pitch, then roll), radians.

    Yaw 0 faces east (+x), yaw π/2 faces north (+y); positive pitch points the nose down (FLU, y left).
    """
    y, p, r = np.broadcast_arrays(np.asarray(yaw, float), np.asarray(pitch, float), np.asarray(roll, float))
    xyzw = Rotation.from_euler("ZYX", np.stack([y, p, r], axis=-1).reshape(-1, 3)).as_quat()
    return quat_canonical(xyzw[:, [3, 0, 1, 2]]).reshape(y.shape + (4,))


def look_at(position: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world 4x4 (OpenCV axes) at ``position`` looking at ``target`` with world ``up``."""
    position = np.asarray(position, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - position
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction parallel to up")
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), position)
