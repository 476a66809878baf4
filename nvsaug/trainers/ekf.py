"""Error-state (multiplicative) EKF fusing the pose regressor with compass and altimeter.

State (nominal)  ``x = (p, v, q, ω)``: camera centre ``p`` (world ENU, m), velocity ``v`` (m/s), camera
orientation ``q = q_wc`` (unit Hamilton quaternion, scalar first) and angular velocity ``ω`` (rad/s, camera
frame). Error state ``δx = (δp, δv, δθ, δω)`` (12) with the local (right) perturbation
``q_true = q̂ ⊗ Exp(δθ)``.

Motion model (constant velocity, constant angular velocity; ``dt`` from the frame stamps ``t_ns``)::

    p' = p + v·dt      v' = v      q' = q ⊗ Exp(ω·dt)      ω' = ω

Error-state transition ``F``: ``∂δp'/∂δv = I·dt``, ``∂δθ'/∂δθ = Exp(ω̂dt)ᵀ``, ``∂δθ'/∂δω = J_r(ω̂dt)·dt``.
Process noise is white acceleration (``accel_psd``, (m/s²)²·s) and white angular acceleration
(``ang_accel_psd``, (rad/s²)²·s); per axis the discrete block is ``psd·[[dt³/3, dt²/2], [dt²/2, dt]]``.

Measurements (each processed sequentially with a Joseph-form update and a χ² gate):

* regressor position   ``z = p + n``,                        ``H = [I 0 0 0]``   (``H = [I₂ₓ₃ 0 0 0]``, x and y
  only, at frames with an altimeter reading when ``regressor_z_with_altimeter`` is off: from images, height at
  a depth the regressor was never trained at is its weakest output, and the altimeter measures it directly)
* orientation          ``r = Log(q̂* ⊗ z_q)``,               ``H = [0 0 I 0]``   (regressor or compass;
  the compass gives the body orientation, converted to the camera with ``q_wc = q_wb ⊗ q_bc``)
* altimeter (body z)   ``z = p_z + (R̂ t_cb)_z``,            ``H = [e_zᵀ, 0, -(R̂[t_cb]×)_z, 0]``
  where ``t_cb`` is the body origin in the camera frame (translation of ``T_body_camera⁻¹``).

Gate: a measurement with Mahalanobis distance ``d² = rᵀS⁻¹r > χ²_k(gate_prob)`` (k = its dimension)
is rejected and counted. After ``max_consecutive_rejects`` rejections in a row of the regressor (with no
other source holding that part of the state), of the compass or of the altimeter, the filter re-initialises
that part from the measurement (a "gate reset", counted), so one bad start or a long outlier burst cannot
lock it out. Per frame the sensors are applied first, then the regressor (see :func:`run_filter`); the filter
starts at the regressor's x, y and, where the first frame has one, the altimeter's height.
After each update the error is injected (``q ← q ⊗ Exp(δθ)``, renormalised) and the covariance is
reset with ``G = diag(I, I, I − ½[δθ]×, I)``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from typing import Callable, Iterable

import numpy as np
from scipy.stats import chi2

from nvsaug.errors import ConfigError
from nvsaug.geometry import (
    quat_canonical,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_to_matrix,
    quat_to_rotvec,
    skew,
)

P_ = slice(0, 3)
V_ = slice(3, 6)
TH_ = slice(6, 9)
W_ = slice(9, 12)
N_STATE = 12
_I12 = np.eye(N_STATE)
_I3 = np.eye(3)

#: Measurement channels, in the order they are applied at each frame.
CHANNELS = ("position", "orientation", "compass", "altimeter")
MISSING, REJECTED, ACCEPTED, RESET = -1, 0, 1, 2


@dataclass
class EKFConfig:
    """Filter tuning. Regressor noise per frame: ``σ = max(scale·σ_MC, floor)`` (or the default σ where
    the regressor gives no spread)."""

    accel_psd: float = 1e-2          # white-noise acceleration spectral density, (m/s²)²·s
    ang_accel_psd: float = 1e-2      # white-noise angular acceleration spectral density, (rad/s²)²·s
    init_vel_std: float = 0.5        # m/s, prior std of v at initialisation (v0 = 0)
    init_angvel_std: float = 0.5     # rad/s, prior std of ω at initialisation (ω0 = 0)
    pos_std_scale: float = 1.0       # multiplies the MC-dropout position std
    rot_std_scale: float = 1.0       # multiplies the MC-dropout rotation std
    min_pos_std: float = 0.02        # m, floor on the regressor position std
    min_rot_std_deg: float = 0.5     # deg, floor on the regressor rotation std
    default_pos_std: float = 0.5     # m, used when the regressor gives no spread
    default_rot_std_deg: float = 5.0  # deg, used when the regressor gives no spread
    gate_prob: float | None = 0.999  # χ² gate probability; None or >= 1 disables gating
    max_consecutive_rejects: int = 10
    regressor_z_with_altimeter: bool = False  # also fuse the regressor's z where the altimeter has a reading

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class FrameMeasurements:
    """Per-frame measurements in time order; a NaN row means "no reading at this frame".

    position (N,3) m and position_std (N,3) m; quat (N,4) camera-to-world and rotation_std (N,3) rad
    (None: use the config's defaults); compass_quat (N,4) *camera* orientation and compass_std_rad (N,);
    altitude (N,) body z in the world (m) and altitude_std (N,) m; t_cb (3,) body origin in the camera frame.
    """

    t_ns: np.ndarray
    position: np.ndarray
    position_std: np.ndarray | None = None
    quat: np.ndarray | None = None
    rotation_std: np.ndarray | None = None
    compass_quat: np.ndarray | None = None
    compass_std_rad: np.ndarray | float | None = None
    altitude: np.ndarray | None = None
    altitude_std: np.ndarray | float | None = None
    t_cb: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64).reshape(-1)
        n = len(self.t_ns)
        if n and np.any(np.diff(self.t_ns) < 0):
            raise ValueError("FrameMeasurements: t_ns must be non-decreasing (sort the frames by time)")

        def arr(a, width, name):
            if a is None:
                return None
            a = np.asarray(a, dtype=np.float64)
            if width and a.ndim == 1 and a.shape[0] == width and n != width:
                a = np.broadcast_to(a, (n, width))
            a = a.reshape(n, width) if width else np.broadcast_to(a, (n,)).astype(np.float64)
            if a.shape[0] != n:
                raise ValueError(f"FrameMeasurements: {name} has {a.shape[0]} rows, t_ns has {n}")
            return np.array(a, dtype=np.float64)

        self.position = arr(self.position, 3, "position")
        self.position_std = arr(self.position_std, 3, "position_std")
        self.quat = arr(self.quat, 4, "quat")
        self.rotation_std = arr(self.rotation_std, 3, "rotation_std")
        self.compass_quat = arr(self.compass_quat, 4, "compass_quat")
        self.compass_std_rad = arr(self.compass_std_rad, 0, "compass_std_rad")
        self.altitude = arr(self.altitude, 0, "altitude")
        self.altitude_std = arr(self.altitude_std, 0, "altitude_std")
        self.t_cb = np.asarray(self.t_cb, dtype=np.float64).reshape(3)
        if self.compass_quat is not None and self.compass_std_rad is None:
            raise ValueError("FrameMeasurements: compass_quat given without compass_std_rad")
        if self.altitude is not None and self.altitude_std is None:
            raise ValueError("FrameMeasurements: altitude given without altitude_std")

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass
class FilterResult:
    """Posterior after all updates at each frame (causal filter). NaN before initialisation."""

    t_ns: np.ndarray
    position: np.ndarray      # (N,3)
    velocity: np.ndarray      # (N,3)
    quat: np.ndarray          # (N,4)
    angvel: np.ndarray        # (N,3)
    P: np.ndarray             # (N,12,12) error-state covariance
    status: dict[str, np.ndarray]  # channel -> (N,) int8: -1 missing, 0 rejected, 1 accepted, 2 reset
    d2: dict[str, np.ndarray]      # channel -> (N,) Mahalanobis d² (NaN where missing)
    seconds: float                 # wall time of the filter loop

    def counts(self) -> dict[str, dict[str, int]]:
        out = {}
        for ch, s in self.status.items():
            out[ch] = {"used": int(np.sum(s >= ACCEPTED)), "rejected": int(np.sum(s == REJECTED)),
                       "reset": int(np.sum(s == RESET)), "missing": int(np.sum(s == MISSING))}
        return out

    @property
    def seconds_per_frame(self) -> float:
        return self.seconds / max(len(self.t_ns), 1)

    def std(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame position std (N,3) m and rotation std (N,3) rad from the diagonal of P."""
        d = np.sqrt(np.clip(np.diagonal(self.P, axis1=1, axis2=2), 0, None))
        return d[:, P_], d[:, TH_]


def so3_right_jacobian(phi: np.ndarray) -> np.ndarray:
    """``J_r(φ) = I − (1−cos θ)/θ²·[φ]× + (θ − sin θ)/θ³·[φ]×²``, θ = ‖φ‖ (series below 1e-6)."""
    phi = np.asarray(phi, dtype=np.float64)
    th = float(np.linalg.norm(phi))
    K = skew(phi)
    if th < 1e-6:
        return np.eye(3) - 0.5 * K + K @ K / 6.0
    return np.eye(3) - (1 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * (K @ K)


def process_noise(dt: float, accel_psd: float, ang_accel_psd: float) -> np.ndarray:
    """Discrete white-noise-acceleration covariance ``Q`` (12×12) for one step of ``dt`` seconds."""
    Q = np.zeros((N_STATE, N_STATE))
    blk = np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
    I3 = np.eye(3)
    for (a, b), psd in (((P_, V_), accel_psd), ((TH_, W_), ang_accel_psd)):
        Q[a, a] = psd * blk[0, 0] * I3
        Q[a, b] = Q[b, a] = psd * blk[0, 1] * I3
        Q[b, b] = psd * blk[1, 1] * I3
    return Q


def gate_threshold(prob: float | None, dof: int) -> float:
    """χ² quantile ``χ²_dof(prob)``; ``inf`` when gating is off."""
    if prob is None or prob >= 1.0:
        return float("inf")
    return float(chi2.ppf(prob, dof))


def quat_residual(q_hat: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Local rotation error ``Log(q̂* ⊗ z)`` (3,) in radians, shortest way round."""
    return quat_to_rotvec(quat_canonical(quat_multiply(quat_conjugate(q_hat), z)))


class PoseEKF:
    """The filter; see the module docstring for the model. ``t_cb``: body origin in the camera frame."""

    def __init__(self, conf: EKFConfig | None = None, t_cb: np.ndarray | None = None):
        self.conf = conf or EKFConfig()
        self.t_cb = np.zeros(3) if t_cb is None else np.asarray(t_cb, dtype=np.float64).reshape(3)
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.w = np.zeros(3)
        self.P = np.eye(N_STATE)
        self.initialized = False
        self._thr = {k: gate_threshold(self.conf.gate_prob, k) for k in (1, 2, 3)}
        self._q_cache: dict[float, np.ndarray] = {}

    # ---------------------------------------------------------------- initialisation
    def initialize(self, p, R_p, q=None, R_q=None, v=None, w=None) -> None:
        c = self.conf
        self.p = np.asarray(p, dtype=np.float64).copy()
        self.v = np.zeros(3) if v is None else np.asarray(v, dtype=np.float64).copy()
        self.q = np.array([1.0, 0, 0, 0]) if q is None else quat_canonical(q)
        self.w = np.zeros(3) if w is None else np.asarray(w, dtype=np.float64).copy()
        self.P = np.zeros((N_STATE, N_STATE))
        self.P[P_, P_] = R_p
        self.P[V_, V_] = c.init_vel_std**2 * np.eye(3)
        self.P[TH_, TH_] = (np.pi**2) * np.eye(3) if R_q is None else R_q
        self.P[W_, W_] = c.init_angvel_std**2 * np.eye(3)
        self.initialized = True

    def reset_position(self, z, R) -> None:
        """Re-initialise position/velocity from a position measurement (drop their correlations)."""
        self.P[P_, :] = 0.0
        self.P[:, P_] = 0.0
        self.P[V_, :] = 0.0
        self.P[:, V_] = 0.0
        self.p = np.asarray(z, dtype=np.float64).copy()
        self.v = np.zeros(3)
        self.P[P_, P_] = R
        self.P[V_, V_] = self.conf.init_vel_std**2 * np.eye(3)

    def reset_height(self, z: float, var: float) -> None:
        """Re-initialise the camera height from an altimeter reading (body z): ``p_z = z − (R̂ t_cb)_z``,
        ``P_zz = var``, its correlations dropped (as :meth:`reset_orientation` does for the compass)."""
        self.p = self.p.copy()
        self.p[2] = float(z) - (quat_to_matrix(self.q) @ self.t_cb)[2]
        self.P[2, :] = 0.0
        self.P[:, 2] = 0.0
        self.P[2, 2] = float(var)

    def reset_orientation(self, zq, R) -> None:
        """Re-initialise orientation/angular velocity from an orientation measurement."""
        for s in (TH_, W_):
            self.P[s, :] = 0.0
            self.P[:, s] = 0.0
        self.q = quat_canonical(zq)
        self.w = np.zeros(3)
        self.P[TH_, TH_] = R
        self.P[W_, W_] = self.conf.init_angvel_std**2 * np.eye(3)

    # ---------------------------------------------------------------- prediction
    def predict(self, dt: float) -> None:
        if dt < 0:
            raise ValueError(f"PoseEKF.predict: negative dt {dt}")
        if dt == 0:
            return
        phi = self.w * dt
        dq = quat_from_rotvec(phi)
        F = _I12.copy()
        F[P_, V_] = dt * _I3
        F[TH_, TH_] = quat_to_matrix(dq).T
        F[TH_, W_] = so3_right_jacobian(phi) * dt
        Q = self._q_cache.get(dt)
        if Q is None:
            Q = self._q_cache[dt] = process_noise(dt, self.conf.accel_psd, self.conf.ang_accel_psd)
            if len(self._q_cache) > 256:
                self._q_cache.clear()
        self.p = self.p + self.v * dt
        self.q = quat_canonical(quat_multiply(self.q, dq))
        P = F @ self.P @ F.T + Q
        self.P = 0.5 * (P + P.T)

    # ---------------------------------------------------------------- updates
    def _update(self, r: np.ndarray, H: np.ndarray | slice, R: np.ndarray, force: bool = False
                ) -> tuple[bool, float]:
        """Joseph-form update ``P' = (I−KH)P(I−KH)ᵀ + KRKᵀ``; ``H`` dense or a slice (``H = [0 I 0]``)."""
        P = self.P
        if isinstance(H, slice):
            PHt = P[:, H]
            S = P[H, H] + R
        else:
            PHt = P @ H.T
            S = H @ PHt + R
        S = 0.5 * (S + S.T)
        d2 = float(r @ np.linalg.solve(S, r))
        if not force and d2 > self._thr[len(r)]:
            return False, d2
        K = np.linalg.solve(S, PHt.T).T
        dx = K @ r
        if isinstance(H, slice):
            A = P - K @ P[H, :]                 # (I − KH) P
            self.P = A - A[:, H] @ K.T + K @ R @ K.T
        else:
            IKH = _I12 - K @ H
            self.P = IKH @ P @ IKH.T + K @ R @ K.T
        self._inject(dx)
        return True, d2

    def _inject(self, dx: np.ndarray) -> None:
        self.p = self.p + dx[P_]
        self.v = self.v + dx[V_]
        dth = dx[TH_]
        self.q = quat_canonical(quat_multiply(self.q, quat_from_rotvec(dth)))
        self.w = self.w + dx[W_]
        P = self.P
        if np.any(dth != 0):                  # P ← G P Gᵀ, G = I except G_θθ = I − ½[δθ]×
            Gt = _I3 - 0.5 * skew(dth)
            P = P.copy()
            P[TH_, :] = Gt @ P[TH_, :]
            P[:, TH_] = P[:, TH_] @ Gt.T
        self.P = 0.5 * (P + P.T)

    def update_position(self, z, R, force: bool = False) -> tuple[bool, float]:
        return self._update(np.asarray(z, float) - self.p, P_, np.asarray(R, float), force)

    def update_horizontal(self, z, R, force: bool = False) -> tuple[bool, float]:
        """Position update from x, y of ``z`` only (``R`` the 3×3 or 2×2 covariance)."""
        R = np.asarray(R, float)
        return self._update(np.asarray(z, float)[:2] - self.p[:2], slice(0, 2), R[:2, :2], force)

    def update_orientation(self, zq, R, force: bool = False) -> tuple[bool, float]:
        return self._update(quat_residual(self.q, zq), TH_, np.asarray(R, float), force)

    def update_altitude(self, z: float, var: float, force: bool = False) -> tuple[bool, float]:
        Rwc = quat_to_matrix(self.q)
        H = np.zeros((1, N_STATE))
        H[0, 2] = 1.0
        H[0, TH_] = -(Rwc @ skew(self.t_cb))[2]
        h = self.p[2] + (Rwc @ self.t_cb)[2]
        return self._update(np.array([float(z) - h]), H, np.array([[float(var)]]), force)


def _regressor_noise(meas: FrameMeasurements, conf: EKFConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame regressor variances (N,3) for position (m²) and rotation (rad²)."""
    n = len(meas)
    if meas.position_std is None:
        sp = np.full((n, 3), conf.default_pos_std)
    else:
        sp = np.maximum(conf.pos_std_scale * np.nan_to_num(meas.position_std, nan=conf.default_pos_std),
                        conf.min_pos_std)
    if meas.rotation_std is None:
        sr = np.full((n, 3), np.radians(conf.default_rot_std_deg))
    else:
        sr = np.maximum(conf.rot_std_scale * np.nan_to_num(meas.rotation_std,
                                                          nan=np.radians(conf.default_rot_std_deg)),
                        np.radians(conf.min_rot_std_deg))
    return sp**2, sr**2


def _valid_rows(a: np.ndarray | None, n: int) -> np.ndarray:
    if a is None:
        return np.zeros(n, dtype=bool)
    return np.all(np.isfinite(a.reshape(n, -1)), axis=1)


def _channel_rows(meas: FrameMeasurements) -> dict[str, np.ndarray]:
    """Per channel, the frames (bool (N,)) with a complete reading (and, for the sensors, its noise)."""
    n = len(meas)
    return {
        "position": _valid_rows(meas.position, n),
        "orientation": _valid_rows(meas.quat, n),
        "compass": _valid_rows(meas.compass_quat, n) & (_valid_rows(meas.compass_std_rad, n)
                                                        if meas.compass_std_rad is not None else False),
        "altimeter": _valid_rows(meas.altitude, n) & (_valid_rows(meas.altitude_std, n)
                                                      if meas.altitude_std is not None else False),
    }


def _initialize_at(ekf: PoseEKF, meas: FrameMeasurements, i: int, has: dict, var_p: np.ndarray,
                   var_r: np.ndarray, status: dict) -> set[str]:
    """Initialise the filter at frame ``i`` (see :func:`run_filter`); returns the channels it used there."""
    skip = {"position"}
    q0, Rq0 = None, None
    if has["compass"][i]:
        q0, Rq0 = meas.compass_quat[i], meas.compass_std_rad[i] ** 2 * np.eye(3)
        skip.add("compass")
    elif has["orientation"][i]:
        q0, Rq0 = meas.quat[i], np.diag(var_r[i])
        skip.add("orientation")
    ekf.initialize(meas.position[i], np.diag(var_p[i]), q0, Rq0)
    if has["altimeter"][i]:          # height from the sensor, not from the image regressor
        ekf.reset_height(meas.altitude[i], meas.altitude_std[i] ** 2)
        skip.add("altimeter")
    for ch in skip:
        status[ch][i] = ACCEPTED
    return skip


def _apply_sensors(ekf: PoseEKF, meas: FrameMeasurements, i: int, has: dict, skip: set[str], status: dict,
                   d2: dict, streak: dict, max_rejects: int) -> bool:
    """Compass and altimeter updates (with gate resets) at frame ``i``; True if the compass was accepted or reset."""
    compass_ok = False
    # --- compass (camera orientation)
    if has["compass"][i] and "compass" not in skip:
        Rc = meas.compass_std_rad[i] ** 2 * np.eye(3)
        ok, d2["compass"][i] = ekf.update_orientation(meas.compass_quat[i], Rc)
        status["compass"][i] = ACCEPTED if ok else REJECTED
        streak["compass"] = 0 if ok else streak["compass"] + 1
        if streak["compass"] >= max_rejects:   # locked out: trust the sensor again
            ekf.reset_orientation(meas.compass_quat[i], Rc)
            status["compass"][i], streak["compass"], ok = RESET, 0, True
        compass_ok = ok
    # --- altimeter (body z)
    if has["altimeter"][i] and "altimeter" not in skip:
        ok, d2["altimeter"][i] = ekf.update_altitude(meas.altitude[i], meas.altitude_std[i] ** 2)
        status["altimeter"][i] = ACCEPTED if ok else REJECTED
        streak["altimeter"] = 0 if ok else streak["altimeter"] + 1
        if streak["altimeter"] >= max_rejects:
            ekf.reset_height(meas.altitude[i], meas.altitude_std[i] ** 2)
            status["altimeter"][i], streak["altimeter"] = RESET, 0
    return compass_ok


def _apply_regressor(ekf: PoseEKF, meas: FrameMeasurements, i: int, has: dict, skip: set[str], status: dict,
                     d2: dict, streak: dict, conf: EKFConfig, var_p: np.ndarray, var_r: np.ndarray,
                     orient_other_ok: bool) -> bool:
    """Regressor position and orientation updates (with gate resets) at frame ``i``; returns the new
    ``orient_other_ok``."""
    # --- regressor position
    if has["position"][i] and "position" not in skip:
        if has["altimeter"][i] and not conf.regressor_z_with_altimeter:
            ok, d2["position"][i] = ekf.update_horizontal(meas.position[i], np.diag(var_p[i]))
        else:
            ok, d2["position"][i] = ekf.update_position(meas.position[i], np.diag(var_p[i]))
        if ok:
            streak["position"] = 0
            status["position"][i] = ACCEPTED
        else:
            streak["position"] += 1
            status["position"][i] = REJECTED
            if streak["position"] >= conf.max_consecutive_rejects:
                ekf.reset_position(meas.position[i], np.diag(var_p[i]))
                status["position"][i] = RESET
                streak["position"] = 0
                if status["altimeter"][i] >= ACCEPTED:  # the reset dropped it: z from the altimeter again
                    ekf.reset_height(meas.altitude[i], meas.altitude_std[i] ** 2)
    # --- regressor orientation
    if has["orientation"][i] and "orientation" not in skip:
        ok, d2["orientation"][i] = ekf.update_orientation(meas.quat[i], np.diag(var_r[i]))
        if ok:
            streak["orientation"] = 0
            orient_other_ok = False
            status["orientation"][i] = ACCEPTED
        else:
            streak["orientation"] += 1
            status["orientation"][i] = REJECTED
            if streak["orientation"] >= conf.max_consecutive_rejects:
                if not orient_other_ok:
                    ekf.reset_orientation(meas.quat[i], np.diag(var_r[i]))
                    status["orientation"][i] = RESET
                streak["orientation"] = 0
                orient_other_ok = False
    return orient_other_ok


def run_filter(meas: FrameMeasurements, conf: EKFConfig | None = None) -> FilterResult:
    """Filter a whole sequence; returns the posterior at every frame and what each gate did.

    Initialisation at the first frame with a regressor position: ``p0 = z_p``, ``P_pp = R_p``, ``v0 = 0``;
    orientation from the compass if it has a reading there, else from the regressor (identity with
    std π if neither). The readings not used to initialise are then applied as updates at that frame.
    At every frame the sensors (compass, altimeter: noise from their specification) are applied before the
    regressor, so the gate judges the regressor against the sensor-anchored state: a regressor that is
    confident but wrong (MC-dropout spread far below its error, as out of distribution) is rejected instead
    of pulling the state onto itself and gating out the sensors. A sensor rejected ``max_consecutive_rejects``
    times in a row re-initialises its part of the state (orientation / height), as the regressor does.
    """
    conf = conf or EKFConfig()
    n = len(meas)
    t0 = time.perf_counter()
    ekf = PoseEKF(conf, meas.t_cb)
    var_p, var_r = _regressor_noise(meas, conf)
    has = _channel_rows(meas)
    status = {ch: np.full(n, MISSING, dtype=np.int8) for ch in CHANNELS}
    d2 = {ch: np.full(n, np.nan) for ch in CHANNELS}
    out_p = np.full((n, 3), np.nan)
    out_v = np.full((n, 3), np.nan)
    out_q = np.full((n, 4), np.nan)
    out_w = np.full((n, 3), np.nan)
    out_P = np.full((n, N_STATE, N_STATE), np.nan)
    streak = {"position": 0, "orientation": 0, "compass": 0, "altimeter": 0}
    orient_other_ok = False  # compass accepted during the current regressor-orientation reject streak
    t_prev = None
    for i in range(n):
        if not ekf.initialized:
            if not has["position"][i]:
                continue
            skip = _initialize_at(ekf, meas, i, has, var_p, var_r, status)
            t_prev = meas.t_ns[i]
        else:
            skip = set()
            ekf.predict((int(meas.t_ns[i]) - int(t_prev)) * 1e-9)
            t_prev = meas.t_ns[i]
        # sensors first: they have specified noise and anchor the state the regressor is gated against
        orient_other_ok |= _apply_sensors(ekf, meas, i, has, skip, status, d2, streak, conf.max_consecutive_rejects)
        orient_other_ok = _apply_regressor(ekf, meas, i, has, skip, status, d2, streak, conf, var_p, var_r,
                                           orient_other_ok)
        out_p[i], out_v[i], out_q[i], out_w[i], out_P[i] = ekf.p, ekf.v, ekf.q, ekf.w, ekf.P
    return FilterResult(meas.t_ns.copy(), out_p, out_v, out_q, out_w, out_P, status, d2,
                        time.perf_counter() - t0)


def error_state(res: FilterResult, p, v, q, w) -> np.ndarray:
    """True-minus-estimate error state (N,12): ``(p−p̂, v−v̂, Log(q̂*⊗q), ω−ω̂)``."""
    q = np.asarray(q, dtype=np.float64)
    dth = quat_to_rotvec(quat_canonical(quat_multiply(quat_conjugate(res.quat), q)))
    return np.concatenate([np.asarray(p) - res.position, np.asarray(v) - res.velocity, dth,
                           np.asarray(w) - res.angvel], axis=1)


def nees(res: FilterResult, p, v, q, w, idx: np.ndarray | slice | None = None) -> np.ndarray:
    """Normalised estimation error squared ``eᵀP⁻¹e`` per frame (N,), optionally on a sub-state ``idx``."""
    e = error_state(res, p, v, q, w)
    P = res.P
    if idx is not None:
        sel = np.arange(N_STATE)[idx]
        e = e[:, sel]
        P = P[:, sel][:, :, sel]
    return np.einsum("ni,ni->n", e, np.linalg.solve(P, e[..., None])[..., 0])


def grid_search(meas: FrameMeasurements, base: EKFConfig, grid: dict[str, Iterable[float]],
                score: Callable[[FilterResult], float]) -> tuple[EKFConfig, list[dict]]:
    """Try every combination of ``grid`` (EKFConfig field -> values); return the lowest-``score`` config
    and a table ``[{**params, "score": s}, ...]``."""
    keys = list(grid)
    for k in keys:
        if not hasattr(base, k):
            raise ConfigError(f"grid_search: EKFConfig has no field {k!r}")
    combos: list[dict] = [{}]
    for k in keys:
        combos = [{**c, k: float(v)} for c in combos for v in grid[k]]
    table, best, best_s = [], base, float("inf")
    for c in combos:
        conf = replace(base, **c)
        s = float(score(run_filter(meas, conf)))
        table.append({**c, "score": s})
        if s < best_s:
            best, best_s = conf, s
    return best, table


@dataclass
class SimTrajectory:
    t_ns: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    quat: np.ndarray
    angvel: np.ndarray


def simulate_constant_velocity(n: int, dt_s: float | np.ndarray, accel_psd: float, ang_accel_psd: float,
                               rng: np.random.Generator, p0=(0.0, 0.0, -5.0), v0=(0.1, 0.05, 0.0),
                               q0=(1.0, 0.0, 0.0, 0.0), w0=(0.0, 0.0, 0.05), t0_ns: int = 0) -> SimTrajectory:
    """Truth drawn from the filter's own motion model: per step ``x' = f(x) ⊕ w`` with ``w ~ N(0, Q(dt))``
    applied in error-state coordinates (``q' = q ⊗ Exp(ω·dt) ⊗ Exp(w_θ)``). ``dt_s`` scalar or (n-1,)."""
    dts = np.broadcast_to(np.asarray(dt_s, dtype=np.float64), (n - 1,))
    t = np.concatenate([[0], np.cumsum(np.round(dts * 1e9).astype(np.int64))]) + int(t0_ns)
    p = np.zeros((n, 3))
    v = np.zeros((n, 3))
    q = np.zeros((n, 4))
    w = np.zeros((n, 3))
    p[0], v[0], q[0], w[0] = p0, v0, quat_canonical(np.asarray(q0, float)), w0
    for k in range(n - 1):
        dt = (t[k + 1] - t[k]) * 1e-9
        noise = rng.multivariate_normal(np.zeros(N_STATE), process_noise(dt, accel_psd, ang_accel_psd),
                                        method="cholesky") if dt > 0 else np.zeros(N_STATE)
        p[k + 1] = p[k] + v[k] * dt + noise[P_]
        v[k + 1] = v[k] + noise[V_]
        q[k + 1] = quat_canonical(quat_multiply(quat_multiply(q[k], quat_from_rotvec(w[k] * dt)),
                                                quat_from_rotvec(noise[TH_])))
        w[k + 1] = w[k] + noise[W_]
    return SimTrajectory(t, p, v, q, w)


def perturb_quats(q: np.ndarray, std_rad: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``q ⊗ Exp(n)``, ``n ~ N(0, diag(std²))`` per row (a noisy orientation measurement)."""
    q = np.asarray(q, dtype=np.float64)
    n = rng.standard_normal((len(q), 3)) * np.broadcast_to(std_rad, (len(q), 3))
    return quat_canonical(quat_multiply(q, quat_from_rotvec(n)))
