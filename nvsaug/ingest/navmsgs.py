"""Marine navigation messages → positions, depth and orientations in the ENU world / FLU body.

Position rows are ``(x, y, std_x, std_y)`` in metres, ``std = -1`` when the message has no covariance:

==========================================  ==========================================  ====================
message                                     position                                    std (√ of variance)
==========================================  ==========================================  ====================
``geometry_msgs/PointStamped``              ``point.x, .y``                             —
``geometry_msgs/PoseStamped``               ``pose.position``                           —
``geometry_msgs/PoseWithCovarianceStamped`` ``pose.pose.position``                      ``pose.covariance[0], [7]``
``nav_msgs/Odometry``                       ``pose.pose.position`` (of ``child_frame_id``)  ``pose.covariance[0], [7]``
``sensor_msgs/NavSatFix``                   lat/lon/alt → local ENU (pymap3d, WGS-84)   ``position_covariance[0], [4]``
==========================================  ==========================================  ====================

With ``--nav-frame ned`` the first four are (north, east, down) and become ENU ``(x, y) = (east, north)``;
NavSatFix covariance is ENU by definition. A NavSatFix with ``status.status < 0`` (no fix) is skipped.

Depth (metres below the surface, world ``z = −depth``): ``sensor_msgs/FluidPressure``
``(fluid_pressure − surface_pressure) / (ρ·g)`` with ``fluid_pressure`` in Pa (absolute), g = 9.80665;
``std_msgs/Float64`` / ``Float32`` ``data`` = depth in metres (no header: bag receive time).

Orientation with ``--nav-frame ned``: the quaternion is an FRD body in NED (heading clockwise from north);
``R_enu_flu = R_enu_ned · R_ned_frd · R_frd_flu`` with ``R_enu_ned = [[0,1,0],[1,0,0],[0,0,−1]]`` and
``R_frd_flu = diag(1, −1, −1)``.
"""

from __future__ import annotations

import numpy as np

from nvsaug.geometry import matrix_to_quat, quat_to_matrix

G = 9.80665
POSITION_TYPES = ("geometry_msgs/msg/PointStamped", "geometry_msgs/msg/PoseStamped",
                  "geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry", "sensor_msgs/msg/NavSatFix")
DEPTH_TYPES = ("sensor_msgs/msg/FluidPressure", "std_msgs/msg/Float64", "std_msgs/msg/Float32")
R_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
R_FRD_FLU = np.diag([1.0, -1.0, -1.0])


def _std(var: float) -> float:
    v = float(var)
    return float(np.sqrt(v)) if np.isfinite(v) and v > 0 else -1.0


def position_row(msg, msgtype: str) -> tuple[tuple[float, float, float, float], str | None, bool]:
    """``((x|lat, y|lon, std_x, std_y), frame of the fix or None, valid)`` of one position message.

    NavSatFix rows are ``(lat, lon, std_e, std_n)`` plus ``alt`` via :func:`navsat_alt`; convert with
    :func:`geodetic_to_enu`. The frame is the Odometry ``child_frame_id`` / the NavSatFix ``frame_id``.
    """
    if msgtype.endswith("NavSatFix"):
        cov = msg.position_covariance
        known = int(msg.position_covariance_type) > 0
        ok = int(msg.status.status) >= 0
        return ((float(msg.latitude), float(msg.longitude), _std(cov[0]) if known else -1.0,
                 _std(cov[4]) if known else -1.0), msg.header.frame_id or None, ok)
    if msgtype.endswith("PointStamped"):
        p = msg.point
        return (p.x, p.y, -1.0, -1.0), None, True
    if msgtype.endswith("/PoseStamped"):
        p = msg.pose.position
        return (p.x, p.y, -1.0, -1.0), None, True
    p, c = msg.pose.pose.position, msg.pose.covariance
    frame = (msg.child_frame_id or None) if msgtype.endswith("Odometry") else None
    return (p.x, p.y, _std(c[0]), _std(c[7])), frame, True


def navsat_alt(msg) -> float:
    return float(msg.altitude) if np.isfinite(float(msg.altitude)) else 0.0


def geodetic_to_enu(lat, lon, alt, origin: tuple[float, float, float]) -> np.ndarray:
    """(N,3) local ENU metres of WGS-84 geodetic points relative to ``origin`` (lat, lon deg, alt m)."""
    import pymap3d

    e, n, u = pymap3d.geodetic2enu(np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float),
                                   float(origin[0]), float(origin[1]), float(origin[2]))
    return np.column_stack([np.atleast_1d(e), np.atleast_1d(n), np.atleast_1d(u)])


def depth_value(msg, msgtype: str, surface_pa: float, density: float) -> float:
    """Depth (m, positive down) of one depth message."""
    if msgtype.endswith("FluidPressure"):
        return (float(msg.fluid_pressure) - surface_pa) / (density * G)
    return float(msg.data)


def ned_positions_to_enu(rows: np.ndarray) -> np.ndarray:
    """``(north, east, std_n, std_e)`` rows → ``(east, north, std_e, std_n)``."""
    rows = np.asarray(rows, dtype=np.float64)
    return rows[:, [1, 0, 3, 2]] if rows.shape[1] >= 4 else rows[:, [1, 0]]


def ned_quats_to_enu(q_ned_frd: np.ndarray) -> np.ndarray:
    """Orientations of an FRD body in NED → FLU body in ENU (Hamilton, scalar first)."""
    R = quat_to_matrix(np.asarray(q_ned_frd, dtype=np.float64))
    return matrix_to_quat(np.einsum("ij,njk,kl->nil", R_ENU_NED, R.reshape(-1, 3, 3), R_FRD_FLU))
