"""Robust similarity alignment of an SfM model to the dataset's poses (USBL + altimeter + compass).

Finds ``world_from_model``: ``x_world = s·R·x_model + t`` (camera centres ``c ↦ s·R·c + t``, camera
orientations ``R_wc ↦ R·R_wc``) in three stages:

1. LO-RANSAC Sim3 on the camera centres (``pycolmap.estimate_sim3d_robust``) picks the position inliers.
   The threshold, when not given, comes from the data: a first fit with a loose threshold (20 % of the
   RMS spread of the target centres) gives residuals whose median ``m`` sets ``max(3·1.4826·m, 1e-3·spread)``.
2. With orientations (default), the rotation is re-initialised by chordal rotation averaging,
   ``R₀ = proj_SO(3)(Σ R̃_i·R_iᵀ)``, and images whose orientation disagrees by more than
   ``max(3°, 5·σ_θ)`` are orientation outliers.
3. Weighted nonlinear least squares (Huber, 2σ) over ``(log s, R, t)`` of
   ``Σ‖W_p^½ (s·R·c_i + t − c̃_i)‖² + Σ‖log(R̃_iᵀ·R·R_i)‖² / σ_θ²`` on the inliers, with
   ``W_p = diag(σ_x, σ_y, σ_z)⁻²`` (USBL x, y are noisier than altimeter z); ``sigma_pos`` may be (N, 3),
   one row per image (e.g. the covariance of each PoseWithCovarianceStamped / NavSatFix fix).

Why orientations: a survey track is often thin (a few laps along one line, at near-constant depth);
its centres then leave the rotation about the track axis nearly unobservable (15° off on the 20 s synthetic
basin run from centres alone), while the compass fixes it to about a degree.
Residuals ``r_i = ‖s·R·c_i + t − c̃_i‖`` are reported in target units (metres for ENU datasets).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from nvsaug.errors import NvsaugError
from nvsaug.geometry import Sim3, mean_rotation, quat_angle_deg, quat_to_matrix


class AlignmentError(NvsaugError):
    """The SfM model cannot be aligned to the dataset's camera poses."""


@dataclass
class Alignment:
    sim: Sim3                    # world_from_model
    names: list[str]             # images used (registered and in the dataset)
    residuals: np.ndarray        # (N,) per-image centre residual after the final fit, target units
    inliers: np.ndarray          # (N,) bool, centre inliers
    threshold: float
    angle_residuals_deg: np.ndarray | None = None  # (N,) orientation residual after the fit
    angle_inliers: np.ndarray | None = None
    used_orientations: bool = False

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())

    def stats(self, mask: np.ndarray | None = None, angles: bool = False) -> dict:
        r = self.angle_residuals_deg if angles else self.residuals
        if r is None:
            return {"rmse": None, "median": None, "max": None}
        r = r if mask is None else r[mask]
        if len(r) == 0:
            return {"rmse": None, "median": None, "max": None}
        return {"rmse": float(np.sqrt(np.mean(r ** 2))), "median": float(np.median(r)), "max": float(r.max())}

    def to_json(self) -> dict:
        return {
            "model": "x_world = scale * R @ x_model + t",
            "scale": float(self.sim.scale),
            "rotation": self.sim.R.tolist(),
            "translation": self.sim.t.tolist(),
            "matrix": self.sim.matrix().tolist(),
            "used_orientations": self.used_orientations,
            "num_images": len(self.names),
            "num_inliers": self.num_inliers,
            "inlier_threshold": float(self.threshold),
            "residual_all": self.stats(),
            "residual_inliers": self.stats(self.inliers),
            "orientation_residual_deg": self.stats(None, angles=True),
            "outliers": [n for n, ok in zip(self.names, self.inliers) if not ok],
        }


def _ransac(src: np.ndarray, tgt: np.ndarray, max_error: float, seed: int):
    import pycolmap

    opts = pycolmap.RANSACOptions()
    opts.max_error = float(max_error)
    opts.random_seed = int(seed)
    opts.min_inlier_ratio = 0.01
    res = pycolmap.estimate_sim3d_robust(src, tgt, opts)
    if res is None:
        return None, None
    if isinstance(res, dict):  # pycolmap 4.2.1 returns a dict despite its annotation
        sim, mask = res["tgt_from_src"], np.asarray(res["inlier_mask"], dtype=bool)
    else:
        sim, mask = res, None
    S = Sim3.from_matrix(np.asarray(sim.matrix()))
    if mask is None:
        mask = np.linalg.norm(S.apply(src) - tgt, axis=1) <= max_error
    return S, mask


def _lsq(src: np.ndarray, tgt: np.ndarray) -> Sim3 | None:
    import pycolmap

    sim = pycolmap.estimate_sim3d(src, tgt)
    return None if sim is None else Sim3.from_matrix(np.asarray(sim.matrix()))


def _scale_translation(R: np.ndarray, src: np.ndarray, tgt: np.ndarray) -> tuple[float, np.ndarray]:
    """Least-squares ``s, t`` of ``s·R·c + t ≈ c̃`` for a fixed rotation."""
    a, b = src - src.mean(0), tgt - tgt.mean(0)
    Ra = a @ R.T
    s = float((Ra * b).sum() / max((Ra * Ra).sum(), 1e-300))
    return s, tgt.mean(0) - s * (src.mean(0) @ R.T)


def _refine(S: Sim3, src, tgt, pmask, Rs, Rt, rmask, w_pos: np.ndarray, sigma_rot: float) -> Sim3:
    """Huber-robust weighted least squares over (log s, rotation vector, t); see the module docstring."""
    scale0 = max(float(np.abs(src - src.mean(0)).max()), 1e-9)  # condition the unknowns

    def unpack(x):
        return float(np.exp(x[0])), Rotation.from_rotvec(x[1:4]).as_matrix(), x[4:7] * scale0 * S.scale

    def fun(x):
        s, R, t = unpack(x)
        w = w_pos[pmask] if w_pos.ndim == 2 else w_pos  # per-image sigmas (message covariance) or one for all
        parts = [((s * src[pmask] @ R.T + t - tgt[pmask]) * w).ravel()]
        if Rs is not None and rmask.any():
            E = np.einsum("nji,jk,nkl->nil", Rt[rmask], R, Rs[rmask])  # R̃ᵀ·R·R_i
            parts.append(Rotation.from_matrix(E).as_rotvec().ravel() / sigma_rot)
        return np.concatenate(parts)

    x0 = np.concatenate([[np.log(S.scale)], Rotation.from_matrix(S.R).as_rotvec(), S.t / (scale0 * S.scale)])
    sol = least_squares(fun, x0, loss="huber", f_scale=2.0, x_scale="jac")
    s, R, t = unpack(sol.x)
    return Sim3(s, R, np.asarray(t, dtype=np.float64))


def align_poses(names: list[str], src: np.ndarray, tgt: np.ndarray, src_quats: np.ndarray | None = None,
                tgt_quats: np.ndarray | None = None, max_error: float | None = None,
                sigma_pos: tuple[float, float, float] | np.ndarray = (0.15, 0.15, 0.05), sigma_rot_deg: float = 1.0,
                min_inliers: int = 3, min_inlier_fraction: float = 0.5, seed: int = 0) -> Alignment:
    """Align model centres ``src`` (N,3) [and orientations ``src_quats``, camera-to-world] to the target
    ``tgt`` [``tgt_quats``]; raises :class:`AlignmentError` when it cannot."""
    src = np.asarray(src, dtype=np.float64).reshape(-1, 3)
    tgt = np.asarray(tgt, dtype=np.float64).reshape(-1, 3)
    use_rot = src_quats is not None and tgt_quats is not None
    n = len(src)
    if n < 3:
        raise AlignmentError(f"only {n} registered image(s) have a dataset position; a similarity "
                             "alignment needs at least 3 (register more images)")
    centred = tgt - tgt.mean(axis=0)
    spread = float(np.sqrt((centred ** 2).sum(axis=1).mean()))
    sv = np.linalg.svd(centred, compute_uv=False)
    if spread == 0 or (not use_rot and sv[1] < 1e-3 * sv[0]):
        raise AlignmentError(
            "the dataset camera centres are (nearly) on one line, so the rotation about that line is "
            "undetermined from centres alone; align with orientations, or record a run that turns")
    if max_error is None:
        S0, m0 = _ransac(src, tgt, 0.2 * spread, seed)
        if S0 is None:
            raise AlignmentError("RANSAC found no similarity between the model and the dataset centres")
        r0 = np.linalg.norm(S0.apply(src) - tgt, axis=1)[m0]
        thr = max(3.0 * 1.4826 * float(np.median(r0)), 1e-3 * spread)
    else:
        thr = float(max_error)
    S, mask = _ransac(src, tgt, thr, seed)
    if S is None or mask.sum() < 3:
        raise AlignmentError(f"RANSAC found no similarity with at least 3 inliers within {thr:.4g} "
                             "(target units); raise --align-max-error or check that poses.csv matches the images")
    S_ref = _lsq(src[mask], tgt[mask])
    if S_ref is not None:
        S = S_ref
    Rs = Rt = rmask = None
    ang = ang_ok = None
    if use_rot:
        Rs, Rt = quat_to_matrix(src_quats), quat_to_matrix(tgt_quats)
        R0 = mean_rotation(Rs[mask], Rt[mask])  # project_so3(Σ R̃_i R_iᵀ)
        s0, t0 = _scale_translation(R0, src[mask], tgt[mask])
        if not (np.isfinite(s0) and s0 > 0):
            raise AlignmentError(
                f"rotated as the orientations say, the model's centres fit poses.csv only with scale {s0:.3g}: the "
                "model runs against the track (folded or mirrored, a weak model) or the orientations disagree with "
                "the camera; check T_body_camera and the compass, or align without them (--no-align-orientations)")
        S = Sim3(s0, R0, t0)
        ang0 = np.degrees(np.linalg.norm(Rotation.from_matrix(
            np.einsum("nji,jk,nkl->nil", Rt, R0, Rs)).as_rotvec(), axis=1))
        rmask = ang0 <= max(3.0, 5.0 * sigma_rot_deg)
        if rmask.sum() < 3:
            raise AlignmentError(f"only {int(rmask.sum())}/{n} SfM orientations agree with poses.csv within "
                                 f"{max(3.0, 5.0 * sigma_rot_deg):.1f} deg: check T_body_camera and the compass, or "
                                 "align without orientations (--no-align-orientations)")
    w_pos = 1.0 / np.asarray(sigma_pos, dtype=np.float64)
    S = _refine(S, src, tgt, mask, Rs, Rt, rmask if use_rot else None, w_pos, np.radians(sigma_rot_deg))
    res = np.linalg.norm(S.apply(src) - tgt, axis=1)
    mask = res <= thr
    if use_rot:
        ang = quat_angle_deg(np.asarray(tgt_quats), _rotate_quats(S.R, src_quats))
        ang_ok = ang <= max(3.0, 5.0 * sigma_rot_deg)
    ali = Alignment(S, list(names), res, mask, thr, ang, ang_ok, use_rot)
    need = max(int(min_inliers), int(np.ceil(min_inlier_fraction * n)))
    if ali.num_inliers < need:
        raise AlignmentError(
            f"only {ali.num_inliers}/{n} camera centres agree with the dataset positions within {thr:.4g} "
            f"(need {need}): the model may be folded or mis-scaled, or poses.csv may be wrong/unsynchronised. "
            "Try --use-priors (position priors stop folding), --matcher exhaustive, or --align-max-error")
    return ali


def _rotate_quats(R: np.ndarray, quats: np.ndarray) -> np.ndarray:
    from nvsaug.geometry import matrix_to_quat

    return matrix_to_quat(np.einsum("ij,njk->nik", R, quat_to_matrix(quats)))


def align_centres(names: list[str], src: np.ndarray, tgt: np.ndarray, max_error: float | None = None,
                  min_inliers: int = 3, min_inlier_fraction: float = 0.5, seed: int = 0,
                  sigma_pos: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> Alignment:
    """Centres-only alignment (:func:`align_poses` without orientations, isotropic weights by default)."""
    return align_poses(names, src, tgt, None, None, max_error, sigma_pos, 1.0, min_inliers, min_inlier_fraction,
                       seed)


def track_agreement(fitted: np.ndarray, target: np.ndarray,
                    sigma: tuple[float, float, float] | np.ndarray) -> dict:
    """How well the aligned model follows the vehicle's track, in the track's own sigmas.

    Per image ``z_i = √(mean_a ((ĉ_ia − c̃_ia) / σ_ia)²)`` over the axes a = x, y, z (``ĉ`` the aligned model
    centre, ``c̃`` the dataset's, σ per axis or per image and axis): ≈ 1 where the model is as right as the USBL and
    altimeter, far above where its shape is not (a bent or stretched model). Returns ``median_z``, ``p90_z``,
    ``max_z`` and the RMS residual per axis (target units)."""
    r = np.asarray(fitted, np.float64) - np.asarray(target, np.float64)
    if not len(r):
        return {"median_z": None, "p90_z": None, "max_z": None, "rms_m": [None, None, None]}
    z = np.sqrt(np.mean((r / np.asarray(sigma, np.float64)) ** 2, axis=-1))
    return {"median_z": float(np.median(z)), "p90_z": float(np.percentile(z, 90)), "max_z": float(z.max()),
            "rms_m": [float(v) for v in np.sqrt(np.mean(r ** 2, axis=0))]}

