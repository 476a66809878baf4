"""Prior-weighted bundle adjustment in the survey's world frame: the vehicle's measurements as pose priors.

After the Sim3 alignment the model lies in the frame of ``poses.csv``. Every registered image then gets a 6-DoF
prior from the dataset (centre: USBL x, y and altimeter z; orientation: the compass), weighted by their sigmas, and
COLMAP's Ceres bundle adjuster (pycolmap, with pyceres for the extra residuals) minimises

    Σ_ij s²·ρ(‖π(R_i X_j + t_i) − x_ij‖² / s²)  +  Σ_i e_iᵀ Σ_i⁻¹ e_i,
    e_i = [ log(R_i R̄_iᵀ) ;  R_i (c̄_i − c_i) ],   Σ_i = diag(σ_θ² I₃,  R̄_i Σ_c R̄_iᵀ)

over the image poses (R_i, t_i = −R_i c_i, world → camera) and the points X_j, with ρ Cauchy at ``s = loss_px``,
(R̄_i, c̄_i) the dataset's pose, σ_θ the compass sigma and Σ_c = diag(σ_x², σ_y², σ_z²) the centre's
(:class:`pycolmap.cost_functions.AbsolutePosePriorCost` puts the centre error in the camera frame, hence the
rotated Σ_c). The priors fix the gauge: no image is held constant. The intrinsics stay as the mapper left them.

Solved as a continuation: first with every prior sigma scaled by ``stages[0]`` (0.25: the poses are pulled close to
the measurements and the points follow), then at the true sigmas. A single solve at the true sigmas left a frame of
the turbid forward-looking run 27 cm and 5° off (a local minimum it had entered in mapping); the continuation
brought that model to 7.3 cm worst (benchmarks/recon.py, sea-forward).

The priors are Gaussian (ingest gates the USBL's outliers): a Cauchy loss on them at 3 or 5 σ gave 4.3–4.7 cm
median on the same four models instead of 4.0–4.1 (docs/results.md has the table).

Before the solve, observations at under 5 % of the median depth are removed (the turbid models hold points
triangulated at a camera centre, whose Jacobian is singular); after it, points with a reprojection error above
4 px or a triangulation angle under 1.5° are filtered, as the mapper filters its own (without the angle filter, a
low-parallax point of a turbid model drifted 3.7·10⁶ m away in the adjustment).

Without orientations in the dataset's poses (``align_orientations`` off) the step is skipped: position priors alone
leave the model's rotation about a straight track free.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from nvsaug.geometry import colmap_to_pose, matrix_to_quat, pose_to_colmap, quat_angle_deg, quat_to_matrix

MIN_DEPTH_SHARE = 0.05     # observations nearer than this share of the median depth are removed
FILTER_REPROJ_PX = 4.0     # COLMAP's mapper defaults (filter_max_reproj_error, filter_min_tri_angle)
FILTER_TRI_ANGLE_DEG = 1.5


@dataclass
class PriorBAConfig:
    stages: tuple[float, ...] = (0.25, 1.0)   # prior sigmas × these, one solve each (the last should be 1)
    loss_px: float = 1.0                      # Cauchy scale of the reprojection residuals (px)
    max_iterations: int = 100                 # per stage
    # Ceres' own default (COLMAP sets 0, running every iteration): on the turbid models 4× faster, same poses
    function_tolerance: float = 1e-6
    num_threads: int = -1


def _centres_and_quats(rec, image_ids: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres (N, 3) and camera-to-world quaternions (N, 4, w x y z) of ``image_ids``."""
    M = np.array([np.asarray(rec.images[iid].cam_from_world().matrix()) for iid in image_ids]).reshape(-1, 3, 4)
    return colmap_to_pose(matrix_to_quat(M[:, :, :3]), M[:, :, 3])


def _remove_near_observations(rec, image_ids: list[int]) -> int:
    """Remove observations whose point lies nearer than MIN_DEPTH_SHARE × the median depth; → how many."""
    xyz = {pid: np.array(p.xyz, dtype=np.float64) for pid, p in rec.points3D.items()}
    obs = []   # (image id, point2D indices, depths) per image
    for iid in image_ids:
        im = rec.images[iid]
        k = np.asarray(im.get_observation_point2D_idxs(), dtype=np.int64)
        if len(k):
            M = np.asarray(im.cam_from_world().matrix())
            X = np.array([xyz[p.point3D_id] for p in im.get_observation_points2D()])
            obs.append((iid, k, X @ M[2, :3] + M[2, 3]))
    if not obs:
        return 0
    limit = MIN_DEPTH_SHARE * float(np.median(np.concatenate([z for _, _, z in obs])))
    removed = 0
    for iid, k, z in obs:
        for j in k[z < limit]:
            if rec.images[iid].points2D[int(j)].has_point3D():  # a 2-view point goes with its first removal
                rec.delete_observation(iid, int(j))
                removed += 1
    return removed


def _solve_stage(rec, image_ids: list[int], centres: np.ndarray, quats: np.ndarray, sigmas: np.ndarray,
                 sigma_rot_rad: float, conf: PriorBAConfig):
    """One bundle adjustment with 6-DoF pose priors (module doc); → pycolmap's summary."""
    import pycolmap
    import pycolmap.cost_functions as costs
    import pyceres

    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = opts.refine_principal_point = opts.refine_extra_params = False
    opts.print_summary = False
    opts.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    opts.ceres.loss_function_scale = conf.loss_px
    opts.ceres.solver_options.max_num_iterations = conf.max_iterations
    opts.ceres.solver_options.function_tolerance = conf.function_tolerance
    opts.ceres.solver_options.num_threads = conf.num_threads
    # iterative Schur with a Schur-Jacobi preconditioner: 300 frames of a clear run 12.6 → 5.3 s (the sparse and
    # dense Schur solvers COLMAP picks below 1,000 images spent 10–14 s in the linear solves), the same poses
    opts.ceres.auto_select_solver_type = False
    opts.ceres.solver_options.linear_solver_type = pyceres.LinearSolverType.ITERATIVE_SCHUR
    opts.ceres.solver_options.preconditioner_type = pyceres.PreconditionerType.SCHUR_JACOBI
    config = pycolmap.BundleAdjustmentConfig()
    for iid in image_ids:
        config.add_image(iid)
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(opts, config, rec)
    problem = adjuster.problem  # held: a residual added through a temporary handle crashed the solve
    q_cw, t_cw = pose_to_colmap(centres, quats)
    R_cw_all = quat_to_matrix(q_cw)
    for k, iid in enumerate(image_ids):
        R_cw = R_cw_all[k]
        prior = pycolmap.Rigid3d(pycolmap.Rotation3d(R_cw), t_cw[k])
        cov = np.zeros((6, 6))
        cov[:3, :3] = np.eye(3) * sigma_rot_rad ** 2
        cov[3:, 3:] = R_cw @ np.diag(sigmas[k] ** 2) @ R_cw.T
        frame = rec.frames[rec.images[iid].frame_id]
        problem.add_residual_block(costs.AbsolutePosePriorCost(cov, prior), None, [frame.rig_from_world.params])
    return adjuster.solve()


def refine_with_priors(rec, names: list[str], centres: np.ndarray, quats: np.ndarray, sigmas,
                       sigma_rot_deg: float, conf: PriorBAConfig | None = None) -> dict:
    """Adjust ``rec`` (in the world frame) in place with pose priors ``centres`` (N, 3), ``quats`` (N, 4,
    camera-to-world, w x y z) of the images ``names`` and their centre sigmas (N, 3) or (3,) (module doc).
    Returns a summary for ``report.json``: the stages (Ceres steps, cost), how far the centres moved and the orientations
    turned, and the poses' agreement with the priors after the adjustment."""
    import pycolmap

    conf = conf or PriorBAConfig()
    t0 = time.perf_counter()
    by_name = {rec.images[i].name: i for i in rec.reg_image_ids()}
    image_ids = [by_name[n] for n in names]
    sigmas = np.broadcast_to(np.asarray(sigmas, dtype=np.float64), (len(names), 3))
    c0, q0 = _centres_and_quats(rec, image_ids)
    rec.update_point_3d_errors()
    reproj0 = float(rec.compute_mean_reprojection_error())
    removed = _remove_near_observations(rec, image_ids)
    stages = []
    for mult in conf.stages:
        s = _solve_stage(rec, image_ids, centres, quats, sigmas * mult, np.radians(sigma_rot_deg) * mult, conf)
        cs = s.ceres_summary
        stages.append({"sigma_scale": mult, "steps": int(cs.num_successful_steps + cs.num_unsuccessful_steps),
                       "termination": str(s.termination_type).split(".")[-1],
                       "cost": [float(cs.initial_cost), float(cs.final_cost)]})
    rec.update_point_3d_errors()
    filtered = int(pycolmap.ObservationManager(rec).filter_all_points3D(FILTER_REPROJ_PX, FILTER_TRI_ANGLE_DEG))
    c1, q1 = _centres_and_quats(rec, image_ids)
    moved = np.linalg.norm(c1 - c0, axis=1)
    turned = quat_angle_deg(q1, q0)
    z = np.abs(c1 - centres) / sigmas
    vs_compass = quat_angle_deg(q1, quats)
    return {"stages": stages, "seconds": round(time.perf_counter() - t0, 3), "images": len(names),
            "removed_near_observations": removed, "filtered_observations": filtered,
            "reprojection_px": [reproj0, float(rec.compute_mean_reprojection_error())],
            "centre_moved_m": {"median": float(np.median(moved)), "max": float(moved.max())},
            "orientation_turned_deg": {"median": float(np.median(turned)), "max": float(turned.max())},
            "after": {"position_z_median": float(np.median(z)), "position_z_max": float(z.max()),
                      "vs_compass_deg": {"median": float(np.median(vs_compass)), "max": float(vs_compass.max())}}}
