"""The prior-weighted bundle adjustment (nvsaug.recon.prior_ba) on pycolmap's synthetic scenes.

pycolmap.synthesize_dataset places 20 cameras around a cube of 200 points, every point seen by every camera, with
exact observations. The tests move that model or its priors and check where the adjustment puts the poses.
"""

from __future__ import annotations

import numpy as np
import pytest

from nvsaug.geometry import quat_angle_deg, quat_multiply
from nvsaug.recon.align import align_centres
from nvsaug.recon.prior_ba import PriorBAConfig, _centres_and_quats, refine_with_priors

pycolmap = pytest.importorskip("pycolmap")


def _scene(seed: int = 0):
    o = pycolmap.SyntheticDatasetOptions()
    o.num_rigs, o.num_cameras_per_rig, o.num_frames_per_rig, o.num_points3D = 1, 1, 20, 200
    o.camera_model_id = pycolmap.CameraModelId.PINHOLE
    o.camera_width, o.camera_height, o.camera_params = 640, 480, [300.0, 300.0, 320.0, 240.0]
    o.sensor_from_rig_translation_stddev = o.sensor_from_rig_rotation_stddev = 0.0
    o.num_points2D_without_point3D = 0
    pycolmap.set_random_seed(seed)
    rec = pycolmap.synthesize_dataset(o)
    ids = sorted(rec.reg_image_ids())
    return rec, ids, [rec.images[i].name for i in ids]


def _rotation_quat(axis, deg: float) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    h = np.radians(deg) / 2
    return np.array([np.cos(h), *(np.sin(h) * a)])


def test_the_priors_pull_a_misaligned_model_onto_the_track():
    """A model left 3° / 0.3 m / 3 % off by its alignment comes onto noisy priors (σ 5 cm, depth 5 mm, 0.2°): the priors enter
    in the world frame with the right conventions (a camera-to-world quaternion taken as world-to-camera, or the
    centre's sigmas left in the world frame, would turn or shift the model instead)."""
    rec, ids, names = _scene()
    c_true, q_true = _centres_and_quats(rec, ids)
    rng = np.random.default_rng(0)
    q_err = _rotation_quat([0.3, 1.0, 0.2], 3.0)
    rec.transform(pycolmap.Sim3d(1.03, pycolmap.Rotation3d(np.r_[q_err[1:], q_err[0]]),
                                 np.array([0.3, -0.2, 0.1]).reshape(3, 1)))
    c_model, q_model = _centres_and_quats(rec, ids)
    assert np.median(np.linalg.norm(c_model - c_true, axis=1)) > 0.25
    assert np.median(quat_angle_deg(q_model, q_true)) == pytest.approx(3.0, abs=0.01)

    sigma = np.array([0.05, 0.05, 0.005])       # USBL x, y and a much better depth, as at sea
    noise_q = np.array([_rotation_quat(rng.normal(size=3), abs(rng.normal(0, 0.2))) for _ in ids])
    q_prior = quat_multiply(q_true, noise_q)
    c_prior = c_true + rng.normal(0, 1, size=c_true.shape) * sigma
    info = refine_with_priors(rec, names, c_prior, q_prior, sigma, 0.2, PriorBAConfig())
    c, q = _centres_and_quats(rec, ids)
    err_c = np.linalg.norm(c - c_true, axis=1)
    err_q = quat_angle_deg(q, q_true)
    assert np.median(err_c) < 0.03 and err_c.max() < 0.06, err_c      # from 0.3 m; priors σ 5 cm, 20 images
    # depth as good as its sigma: the centre sigmas are rotated into the camera frame, where the cost measures
    assert np.median(np.abs(c - c_true)[:, 2]) < 0.004, np.abs(c - c_true)[:, 2]
    assert np.median(err_q) < 0.15 and err_q.max() < 0.3, err_q        # from 3°; priors σ 0.2°
    assert info["reprojection_px"][1] < 0.05                          # the model's shape is kept: exact again
    assert [s["sigma_scale"] for s in info["stages"]] == [0.25, 1.0]
    assert info["centre_moved_m"]["median"] > 0.25 and info["orientation_turned_deg"]["median"] > 2.5


def test_one_wrong_prior_does_not_bend_a_well_measured_model():
    """The priors are weighted, not imposed: on an exact model, a USBL fix 1 m off and a compass reading 5° off
    (σ 0.15 m, 1°) do not bend it. The model moves as a whole by the wrong fix's share (1 m / 20 images), the two
    images no more than the others, and its shape stays exact. A point put at a camera's centre (as the turbid
    models hold) is removed before the solve instead of breaking it."""
    rec, ids, names = _scene(1)
    c_true, q_true = _centres_and_quats(rec, ids)
    c_prior, q_prior = c_true.copy(), q_true.copy()
    c_prior[3] += [1.0, 0.0, 0.0]
    q_prior[7] = quat_multiply(q_true[7:8], _rotation_quat([0, 0, 1], 5.0)[None])[0]
    pid = next(p for p in rec.points3D if any(e.image_id == ids[0] for e in rec.points3D[p].track.elements))
    rec.points3D[pid].xyz = c_true[0] + 1e-9
    info = refine_with_priors(rec, names, c_prior, q_prior, (0.15, 0.15, 0.15), 1.0)
    c, q = _centres_and_quats(rec, ids)
    err_c = np.linalg.norm(c - c_true, axis=1)
    err_q = quat_angle_deg(q, q_true)
    assert info["removed_near_observations"] >= 1
    # a rigid shift of about 1 m / 20 and a turn of about 5° / 20, nothing like the 1 m and 5° of the two priors
    assert np.all(np.isfinite(c)) and err_c.max() < 0.12 and 0.15 < np.median(err_q) < 0.35, (err_c, err_q)
    bend = np.linalg.norm(align_centres(names, c, c_true).sim.apply(c) - c_true, axis=1)   # after a Sim3 fit
    assert bend.max() < 0.005 and err_q[7] - np.median(err_q) < 0.05, (bend, err_q)
    assert info["reprojection_px"][1] < 0.05
    assert info["after"]["position_z_max"] > 5.0    # the wrong fix is left standing out, ≈ 0.95 m / 0.15 m
